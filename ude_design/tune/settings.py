"""The ``[tune]`` table of a plant file (``docs/tune.md``, ``docs/plant-file.md``)::

    [tune]
    goal = "tracking"                 # tracking | noise | balanced
    noise_gain_max = 2.3e4            # default: the starting design's noise gain
    sample_times = [0.001, 0.0005]    # candidates: the sample time joins the knobs
    discretizations = ["euler", "exact"]      # candidates of [design].discretization
    observer_forms = ["current", "predictive"]  # candidates (observer structures)

Every key is optional; an absent list keeps the ``[design]`` value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

from ..errors import TuneError
from ..model.plantfile import thaw

__all__ = ["TuneSettings", "tune_settings", "GOALS", "OBSERVER_FORMS"]

#: The objectives of ``--goal`` / ``[tune].goal``.
GOALS = ("tracking", "noise", "balanced")
OBSERVER_FORMS = ("current", "predictive")
_KEYS = {"goal", "noise_gain_max", "sample_times", "discretizations", "observer_forms"}
#: At most this many candidates in one list (each multiplies the search).
MAX_CANDIDATES = 8


@dataclass(frozen=True)
class TuneSettings:
    """A validated ``[tune]`` table (None / empty: keep the ``[design]`` value)."""

    goal: str = "tracking"
    noise_gain_max: float | None = None
    sample_times: tuple = ()
    discretizations: tuple = ()
    observer_forms: tuple = ()


def _list(t: dict, key: str) -> list:
    v = t.get(key, [])
    if not isinstance(v, list) or (key in t and not v):
        raise TuneError(f"[tune].{key} must be a non-empty list, got {v!r}")
    if len(v) > MAX_CANDIDATES:
        raise TuneError(f"[tune].{key} lists {len(v)} candidates; give at most {MAX_CANDIDATES}")
    if len(set(map(repr, v))) != len(v):
        raise TuneError(f"[tune].{key} lists a candidate twice: {v!r}")
    return v


def tune_settings(table: Mapping | None) -> TuneSettings:
    """Parse and check a ``[tune]`` table.

    Raises
    ------
    TuneError
        For an unknown key or a value outside what the key takes (one line naming it).
    """
    from ..design.discretize import METHODS
    from ..design.limits import MAX_TIME as MAX_SAMPLE_TIME, MIN_TIME as MIN_SAMPLE_TIME
    if table is not None and not isinstance(table, Mapping):
        raise TuneError(f"[tune] must be a table, got {table!r}")
    t = thaw(table or {})
    bad = set(t) - _KEYS
    if bad:
        raise TuneError(f"[tune]: unknown key(s) {sorted(bad)}; valid: {sorted(_KEYS)}")
    goal = t.get("goal", "tracking")
    if goal not in GOALS:
        raise TuneError(f"[tune].goal must be one of {', '.join(GOALS)}, got {goal!r}")
    ng = t.get("noise_gain_max")
    if ng is not None:
        if isinstance(ng, bool) or not isinstance(ng, (int, float)) or not math.isfinite(ng) or ng <= 0:
            raise TuneError(f"[tune].noise_gain_max must be a positive finite number, got {ng!r}")
        ng = float(ng)
    Ts = []
    for v in _list(t, "sample_times"):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or not MIN_SAMPLE_TIME <= v <= MAX_SAMPLE_TIME:
            raise TuneError(f"[tune].sample_times: {v!r} is not a sample time; give seconds from "
                            f"{MIN_SAMPLE_TIME:g} to {MAX_SAMPLE_TIME:g}")
        Ts.append(float(v))
    methods = _list(t, "discretizations")
    for v in methods:
        if v not in METHODS:
            raise TuneError(f"[tune].discretizations: {v!r} is not a method; valid: "
                            + ", ".join(METHODS))
    forms = _list(t, "observer_forms")
    for v in forms:
        if v not in OBSERVER_FORMS:
            raise TuneError(f"[tune].observer_forms: {v!r} is not a form; valid: "
                            + ", ".join(OBSERVER_FORMS))
    return TuneSettings(goal=goal, noise_gain_max=ng, sample_times=tuple(Ts),
                        discretizations=tuple(methods), observer_forms=tuple(forms))
