"""From a plant file to a design: plant file -> analysis -> design -> stability.

Each function is a thin composition of the stage APIs, shared by the command
line and by users' scripts::

    from ude_design.design.load import load_design
    pf, design, stability = load_design("wing-rock", tau=0.005)
"""

from __future__ import annotations

import warnings
from typing import Any

from ..model.plantfile import PlantFile, load_plant_file
from ..model.settings import analysis_options
from .spec import Design, DesignSpec, design
from .stability import Stability, analyze_stability

__all__ = ["analysis_of", "design_of", "load_design"]


def analysis_of(pf: PlantFile, *, quiet: bool = True):
    """The analysis of a plant file, honouring its ``[design]`` choices of a_bar and b0
    (from the per-user cache when the same plant was analysed before:
    :mod:`ude_design.model.analysis_cache`)."""
    from ..model.analysis_cache import cached_analysis
    with warnings.catch_warnings():
        if quiet:
            warnings.simplefilter("ignore")
        return cached_analysis(pf.plant, **analysis_options(pf.design))


def design_of(pf: PlantFile, *, quiet: bool = True, origin: str | None = None,
              **overrides) -> Design:
    """The design of a plant file's ``[design]`` table with command-line style overrides.

    ``overrides``: ``observer_poles``, ``outer_poles`` (lists of poles), ``tau``,
    ``sample_time``, ``discretization``, ``structure``; ``origin``: where they come
    from, for messages (:meth:`DesignSpec.with_overrides`).
    """
    spec = DesignSpec.from_table(pf.design).with_overrides(origin=origin, **overrides)
    an = analysis_of(pf, quiet=quiet)
    with warnings.catch_warnings():
        if quiet:
            warnings.simplefilter("ignore")
        return design(an, spec)


def load_design(plant: str, *, quiet: bool = True,
                **overrides: Any) -> tuple[PlantFile, Design, Stability]:
    """Plant file (built-in name or path) to design and stability analysis.

    Parameters
    ----------
    plant : str or pathlib.Path
        A built-in name (``wing-rock``, ``srv02``) or a plant file.
    quiet : bool, default True
        Silence the design warnings (they stay in ``Design.warnings`` and
        ``Stability.warnings``).
    **overrides
        As the command line's: ``observer_poles``, ``outer_poles``, ``tau``,
        ``sample_time``, ``discretization``, ``structure``, ``allow_unstable``.

    Returns
    -------
    tuple
        ``(PlantFile, Design, Stability)``.

    Raises
    ------
    UdeDesignError
        Any error of the stages: :class:`~ude_design.errors.PlantFileError`,
        :class:`~ude_design.errors.AnalysisError`, :class:`~ude_design.errors.DesignError`.
    """
    pf = load_plant_file(plant)
    d = design_of(pf, quiet=quiet, **overrides)
    with warnings.catch_warnings():
        if quiet:
            warnings.simplefilter("ignore")
        st = analyze_stability(d)
    return pf, d, st
