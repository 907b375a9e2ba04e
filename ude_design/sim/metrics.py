"""Tracking metrics and a verdict judged from one simulated trajectory.

* ``max_abs_error_after_transient``: ``max |r - y|`` over the samples at least
  ``transient`` seconds after the start and after every step of the reference
  (a jump of more than 10 % of ``max |r|`` between samples, as in a square wave);
  the window is reported with the number;
* ``rms_error``: over the whole run;
* ``peak_abs_u``;
* ``rms_d_error``: ``RMS(d - d_hat)`` over the samples after ``transient`` (the
  window of ``max_abs_error_after_transient`` without the reference steps; None for a
  structure without an estimator, ``iol``, or an empty window);
* ``verdict``:
  ``unstable`` when the run blew up (non-finite, or a state beyond 1e6) or, for
  some output, the error envelope of the last quarter exceeds twice that of the
  third quarter and 10 % of the output's scale; ``converged`` when every output's
  last-quarter ``max |e|`` is within ``settling_percent`` (``[simulation.checks]``,
  default 5 %) of its scale; ``bounded`` otherwise. Each output has its own scale
  (``output_scales``: ``max(travel, |y(0) - r(0)|, floor)``, :mod:`ude_design.sim.checks`).

All values are in the plant's own units.
"""

from __future__ import annotations

import numpy as np

from ..design import structures
from .checks import Checks, output_scales, reference_columns

__all__ = ["case_metrics"]


def case_metrics(res, case_name: str, plant_name: str, *, output_units=None,
                 time_unit: str = "s") -> dict:
    """The metrics of one simulated case (module docstring); ``output_units`` are recorded
    so that tables convert to degrees only what is in radians; ``time_unit`` (the
    plant's ``[plant].time_unit``) labels the window."""
    n = res.completed
    t = res.t[:n]
    m = res.y.shape[1]
    r = reference_columns(res)
    y = res.y[:n]
    e = r - y
    sc = res.scenario
    jumps = bool(n > 1 and np.any(_jumps(r)))
    after = _after_transient(t, r, sc.transient)
    scales = output_scales(r, y, getattr(sc, "scale_floors", ()))
    band = getattr(sc, "checks", Checks()).settling_percent / 100
    diverged = res.diverged or not np.all(np.isfinite(y))
    q = max(1, n // 4)
    ea = np.where(after[:, None], np.abs(e), 0.0) if n else np.abs(e)
    last = np.max(ea[-q:], axis=0) if n else np.full(m, np.inf)
    third = np.max(ea[-2 * q:-q], axis=0) if n >= 2 * q else last
    with np.errstate(invalid="ignore"):
        growing = bool(np.any((last > 2 * third) & (last > 0.1 * scales)))
        settled = bool(np.all(last <= band * scales))
    if diverged or growing:
        verdict = "unstable"
    elif settled:
        verdict = "converged"
    else:
        verdict = "bounded"
    dmask = t >= sc.transient
    rms_d = None
    if structures.get(res.structure).estimates_d and np.any(dmask):
        dd = res.d[:n][dmask] - res.d_hat[:n][dmask]
        rms_d = float(np.sqrt(np.mean(dd ** 2))) if np.all(np.isfinite(dd)) else None

    def fin(v):
        return float(v) if np.isfinite(v) else None
    return {
        "case": case_name,
        "plant": plant_name,
        "structure": res.structure,
        "max_abs_error_after_transient": fin(np.max(np.abs(e[after]))) if np.any(after) else None,
        "output_scales": [float(v) for v in scales],
        "transient_window_s": [sc.transient, sc.duration],
        "window": (f"t >= {sc.transient:g} {time_unit} after the start and after each reference step"
                   if jumps else f"t >= {sc.transient:g} {time_unit}"),
        "rms_error": fin(np.sqrt(np.mean(e ** 2))) if n else None,
        "peak_abs_u": fin(np.max(np.abs(res.u[:n]))) if n else None,
        "rms_d_error": rms_d,
        "verdict": verdict,
        "diverged_at_s": float(res.t[n - 1]) if res.diverged and n else None,
        "samples": int(n),
        "faults": int(np.count_nonzero(res.rc[:n])),
        "output_units": list(output_units) if output_units is not None else None,
        "expect": getattr(sc, "expect", None),
        "settings": sc.to_dict(),
    }


def _jumps(r: np.ndarray) -> np.ndarray:
    """Sample indices (k >= 1) where some reference jumps by more than 10 % of its range."""
    if len(r) < 2:
        return np.zeros(len(r), bool)
    scale = np.maximum(np.max(np.abs(r), axis=0), 1e-12)
    jump = np.any(np.abs(np.diff(r, axis=0)) > 0.1 * scale, axis=1)
    return np.concatenate([[False], jump])


def _after_transient(t: np.ndarray, r: np.ndarray, transient: float) -> np.ndarray:
    if len(t) == 0:
        return np.zeros(0, bool)
    start = np.where(_jumps(r), t, -np.inf)
    start[0] = t[0]
    last = np.maximum.accumulate(start)
    return t - last >= transient - 1e-12
