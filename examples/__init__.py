"""Package marker: the example plant files, installed as ude_design._examples."""
