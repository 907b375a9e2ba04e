"""Package marker: C-side templates and board support installed as ude_design._codegen."""
