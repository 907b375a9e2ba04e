"""``python -m ude_design``: the ``ude-design`` command (same verbs, same exit codes)."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
