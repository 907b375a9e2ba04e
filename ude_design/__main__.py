"""``python -m ude_design``: the ``ude-design`` command (same verbs, same exit codes)."""

from .cli import entry

if __name__ == "__main__":
    entry()
