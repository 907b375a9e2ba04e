"""Options of the analysis taken from a plant file's ``[design]`` table.

The choice of ``a_bar`` (``known_linear``) and ``b0`` is a design decision
written in ``[design]``; the analysis owns the computation (see
:func:`ude_design.model.analysis.analyze`). The rest of the table belongs to
:mod:`ude_design.design`.
"""

from __future__ import annotations

from typing import Mapping

from .plantfile import thaw

__all__ = ["analysis_options"]


def analysis_options(design: Mapping) -> dict:
    """``{"known_linear": ..., "b0": ...}`` from a ``[design]`` table (defaults filled in)."""
    return {
        "known_linear": thaw(design.get("known_linear", "jacobian")),
        "b0": thaw(design.get("b0", "nominal")),
    }
