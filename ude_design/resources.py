"""Where the installed data lives: C-side files (``codegen/``) and plant files (``examples/``).

Both directories sit at the top of the repository and are installed as the data
packages ``ude_design._codegen`` and ``ude_design._examples``; from a source
checkout they are found next to the package.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

__all__ = ["codegen_dir", "examples_dir", "baseline_dir"]

_REPO = Path(__file__).resolve().parents[1]


def _data_dir(package: str, folder: str) -> Path:
    try:
        path = Path(str(importlib.resources.files(package)))
        if path.is_dir():
            return path
    except (ModuleNotFoundError, TypeError):
        pass
    return _REPO / folder


def codegen_dir() -> Path:
    """The ``codegen/`` directory (templates, board support)."""
    return _data_dir("ude_design._codegen", "codegen")


def examples_dir() -> Path:
    """The ``examples/`` directory (plant files, built-in plants among them)."""
    return _data_dir("ude_design._examples", "examples")


def baseline_dir() -> Path:
    """``benchmarks/baseline/``: the hand-written wing-rock controller (size and speed reference)."""
    return _data_dir("ude_design._baseline", "benchmarks/baseline")
