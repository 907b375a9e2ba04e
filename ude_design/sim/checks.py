"""The transient checks of a simulated case: ``[simulation.checks]`` (docs/simulation.md).

Every output ``i`` has its own scale for the simulated verdict::

    scale_i = max(travel_i, |y_i(0) - r_i(0)|, floor_i)

``travel_i`` is ``max r_i - min r_i`` over the run; ``floor_i`` is the output's own
``[plant.scales]`` entry (its state's, when the output is a state), else ``1e-6 max
|r_i|`` (else the smallest positive double: a reference and an output that are both
0 throughout). Against it, per output:

``overshoot_percent`` (default 25)
    for a reference that settles at a constant (its last quarter within ``1e-6``
    of the scale of its final value ``r_f``): how far the output goes beyond
    ``r_f``, in the direction the output approaches it (the direction the reference
    moves, ``sign(r_f - r(0))``; for a held setpoint ``sign(r_f - y(0))``), and beyond
    ``y(0)`` when the output starts past ``r_f``.
``undershoot_percent`` (default 25)
    how far the output moves against that direction: below the lowest of ``y(0)``
    and the reference so far (for a reference that rises; mirrored for one that
    falls). At a held setpoint with ``y(0) = r`` either side counts. For a
    reference that does not settle (a sine, a square wave): outside the band spanned
    by ``y(0)`` and the reference so far.
``settling_percent`` (default 5; Fig. 3 of the paper settles to 4.27 % under the
    persistent disturbance of eq. 55)
    for a reference that settles at a constant: ``max |r - y|`` after the transient
    (the window of ``max_abs_error_after_transient``).
``saturated_percent`` (default 50), per input
    the share of the run's last quarter the input spends on a saturation limit; it
    fails at or above the threshold.

A check fails when its value (in percent) is above its threshold; each check is a
:class:`CheckResult` with the numbers its reason quotes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Mapping

import numpy as np

from ..errors import SimulationError

__all__ = ["Checks", "CheckResult", "checks_from_table", "output_scales", "case_checks",
           "time_text", "reference_columns"]

#: How close to its final value a reference's last quarter must stay to "settle at a
#: constant", as a share of the output's scale.
SETTLED = 1e-6


@dataclass(frozen=True)
class Checks:
    """The thresholds of ``[simulation.checks]``, in percent (module docstring)."""

    overshoot_percent: float = 25.0
    undershoot_percent: float = 25.0
    settling_percent: float = 5.0
    saturated_percent: float = 50.0

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


CHECK_KEYS = tuple(f.name for f in fields(Checks))


def checks_from_table(table, where: str, base: Checks | None = None) -> Checks:
    """``[simulation.checks]`` (or a case's ``checks``) over ``base`` (the defaults)."""
    base = base or Checks()
    if table is None:
        return base
    if not isinstance(table, Mapping):
        raise SimulationError(f"{where}.checks must be a table of {', '.join(CHECK_KEYS)}, "
                              f"got {table!r}")
    bad = set(table) - set(CHECK_KEYS)
    if bad:
        raise SimulationError(f"{where}.checks: unknown key(s) {sorted(bad)}; valid: "
                              f"{', '.join(CHECK_KEYS)}")
    values = base.to_dict()
    for key, v in table.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                or not v > 0:
            raise SimulationError(f"{where}.checks.{key} must be a positive number of percent, "
                                  f"got {v!r}")
        if key == "saturated_percent" and v > 100:
            raise SimulationError(f"{where}.checks.saturated_percent must be at most 100 (a share "
                                  f"of the run's last quarter), got {v!r}")
        values[key] = float(v)
    return Checks(**values)


@dataclass(frozen=True)
class CheckResult:
    """One check of one case and output (or input): ``value`` and ``threshold`` in percent
    (``value`` None: not applicable, then ``passed`` is True); ``reason`` when it fails."""

    case: str
    check: str
    signal: str
    value: float | None
    threshold: float
    passed: bool
    at_s: float | None = None
    amount: float | None = None
    scale: float | None = None
    reason: str = ""

    def to_dict(self) -> dict:
        def fin(v):
            return None if v is None or not math.isfinite(v) else float(v)
        return {"case": self.case, "check": self.check, "signal": self.signal,
                "value": fin(self.value), "threshold": self.threshold, "passed": self.passed,
                "at_s": fin(self.at_s), "amount": fin(self.amount), "scale": fin(self.scale),
                "reason": self.reason}


def reference_columns(res) -> np.ndarray:
    """``(n, m)``: each output's reference ``r_i`` of the completed samples of ``res``."""
    n = res.completed
    offs, off = [], 0
    for lam in res.lams:
        offs.append(off)
        off += lam + 1
    if not n:
        return np.zeros((0, res.y.shape[1]))
    return np.column_stack([res.ref[:n, o] for o in offs])


def output_scales(r: np.ndarray, y: np.ndarray, floors=()) -> np.ndarray:
    """Per output: ``max(travel, |y(0) - r(0)|, floor)`` (module docstring); ``floors[i]``
    is the output's ``[plant.scales]`` entry or None."""
    m = r.shape[1] if r.ndim == 2 else 0
    out = np.zeros(m)
    for i in range(m):
        ri, yi = r[:, i], y[:, i]
        given = floors[i] if i < len(floors) else None
        if len(ri):
            travel = float(np.max(ri) - np.min(ri))
            first = float(abs(yi[0] - ri[0])) if np.isfinite(yi[0]) else 0.0
            rmax = float(np.max(np.abs(ri)))
        else:
            travel = first = rmax = 0.0
        floor = float(given) if given else 1e-6 * rmax
        out[i] = max(travel, first, floor, np.finfo(float).tiny)
    return out


def time_text(t: float, time_unit: str = "s") -> str:
    """``t`` with an SI prefix when in seconds (``0.12 ms``), else in ``time_unit``."""
    if time_unit == "s" and t != 0:
        for unit, f in (("s", 1.0), ("ms", 1e-3), ("us", 1e-6)):
            if abs(t) >= f or unit == "us":
                return f"{t / f:.3g} {unit}"
    return f"{t:.3g} {time_unit}"


def _amount(v: float, unit: str) -> str:
    return f"{v:#.3g}".rstrip(".") + (f" {unit}" if unit else "")


def _plain(v: float, unit: str) -> str:
    return f"{v:.4g}" + (f" {unit}" if unit else "")


def settles(r: np.ndarray, scale: float) -> bool:
    """The reference ``r`` settles at a constant: its last quarter within ``SETTLED`` of
    the scale of its final value."""
    n = len(r)
    if n < 2:
        return True
    q = max(1, n // 4)
    return bool(np.max(np.abs(r[-q:] - r[-1])) <= SETTLED * scale)


def _direction(r: np.ndarray, y0: float, scale: float) -> int:
    """The way the output must go: the reference's move ``sign(r_f - r(0))``, else (a held
    setpoint) ``sign(r_f - y(0))``, 0 when the output starts on a held setpoint."""
    move = r[-1] - r[0]
    if abs(move) > SETTLED * scale:
        return 1 if move > 0 else -1
    gap = r[-1] - y0
    if abs(gap) > SETTLED * scale:
        return 1 if gap > 0 else -1
    return 0


def case_checks(res, design, case: str, checks: Checks, *, floors=(), after=None) -> list:
    """Every check of the simulated case ``res`` (module docstring): a list of
    :class:`CheckResult`, the outputs' checks in order, then the inputs' saturation.

    ``after``: the samples after the transient (``metrics._after_transient``); computed
    when None."""
    from .metrics import _after_transient
    from ..design.structures.base import output_unit
    plant = design.plant
    n = res.completed
    t = np.asarray(res.t[:n], float)
    r = reference_columns(res)
    y = np.asarray(res.y[:n], float)
    scales = output_scales(r, y, floors)
    if after is None:
        after = _after_transient(t, r, res.scenario.transient)
    tu = getattr(plant, "time_unit", "s")
    out = []
    for i, name in enumerate(plant.output_names):
        name = str(name)
        unit = output_unit(plant, i)
        sc = float(scales[i])
        ri, yi = r[:, i], y[:, i]
        if not n or not np.all(np.isfinite(yi)):
            for key in ("overshoot", "undershoot", "settling"):
                out.append(CheckResult(case, key, name, None, getattr(checks, f"{key}_percent"),
                                       True, scale=sc))
            continue
        settled = settles(ri, sc)
        y0 = float(yi[0])
        D = _direction(ri, y0, sc) if settled else None
        # overshoot: beyond the final value, in the direction of approach
        thr = checks.overshoot_percent
        if settled and D:
            rf = float(ri[-1])
            b = rf if D * (y0 - rf) <= 0 else y0
            dev = D * (yi - b)
            k = int(np.argmax(dev))
            amt = max(0.0, float(dev[k]))
            val = 100 * amt / sc
            ok = val <= thr
            why = "" if ok else (
                f"case {case}: {name} overshoots its final value {_plain(rf, unit)} by "
                f"{_amount(amt, unit)} ({val:.0f} % of its {_plain(sc, unit)} scale) at "
                f"{time_text(float(t[k]), tu)}; overshoot_percent = {thr:g}")
            out.append(CheckResult(case, "overshoot", name, val, thr, ok, float(t[k]), amt, sc, why))
        else:
            out.append(CheckResult(case, "overshoot", name, None, thr, True, scale=sc))
        # undershoot: against the direction the output must go
        thr = checks.undershoot_percent
        lo = np.minimum(np.minimum.accumulate(ri), y0)
        hi = np.maximum(np.maximum.accumulate(ri), y0)
        below, above = lo - yi, yi - hi
        if D == 0:
            dev = np.abs(yi - ri)
        elif D == 1:
            dev = below
        elif D == -1:
            dev = above
        else:
            dev = np.maximum(below, above)
        k = int(np.argmax(dev))
        amt = max(0.0, float(dev[k]))
        if D == 0:
            what = "moves {a} away from its held setpoint"
        elif D in (1, -1):
            bound = lo[k] if D == 1 else hi[k]
            what = ("dips {a} below its " if D == 1 else "rises {a} above its ") + (
                "starting value" if bound == y0 else "setpoint" if ri[k] == bound else "reference")
        else:
            what = ("dips {a} below " if below[k] >= above[k] else "rises {a} above ") + \
                "the band of its reference and starting value"
        val = 100 * amt / sc
        ok = val <= thr
        why = "" if ok else (
            f"case {case}: {name} " + what.format(a=_amount(amt, unit))
            + f" ({val:.0f} % of its {_plain(sc, unit)} scale) at {time_text(float(t[k]), tu)}; "
            f"undershoot_percent = {thr:g}")
        out.append(CheckResult(case, "undershoot", name, val, thr, ok, float(t[k]), amt, sc, why))
        # settling: the error after the transient, for a reference that settles
        thr = checks.settling_percent
        if settled and np.any(after):
            e = np.where(after, np.abs(ri - yi), -np.inf)
            k = int(np.argmax(e))
            amt = float(e[k])
            val = 100 * amt / sc
            ok = val <= thr
            start = float(t[int(np.argmax(after))])
            why = "" if ok else (
                f"case {case}: {name} does not follow the reference (max |e| = "
                f"{_amount(amt, unit)} after t >= {time_text(start, tu)}, {val:.3g} % of its "
                f"{_plain(sc, unit)} scale; settling_percent = {thr:g})")
            out.append(CheckResult(case, "settling", name, val, thr, ok, float(t[k]), amt, sc, why))
        else:
            out.append(CheckResult(case, "settling", name, None, thr, True, scale=sc))
    out += _saturation_checks(res, design, case, checks.saturated_percent, tu)
    return out


def _saturation_checks(res, design, case: str, thr: float, tu: str) -> list:
    """Per input with saturation limits: its share of the last quarter on a limit."""
    sat = design.saturation
    n = res.completed
    if not sat:
        return []
    plant = design.plant
    out = []
    q = n // 4
    for j, (lo, hi) in enumerate(sat):
        name = str(plant.inputs[j])
        if n < 4:
            out.append(CheckResult(case, "saturated", name, None, thr, True))
            continue
        u = np.asarray(res.u[n - q:n, j], float)
        best, word, value = 0.0, "upper", float(hi)
        for v, w in ((float(hi), "upper"), (float(lo), "lower")):
            if not math.isfinite(v):
                continue
            tol = 1e-9 * max(1.0, abs(v))
            share = float(np.mean(np.abs(u - v) <= tol))
            if share > best:
                best, word, value = share, w, v
        val = 100 * best
        ok = val < thr
        unit = plant.unit(name)
        start = float(res.t[n - q])
        why = "" if ok else (f"{name} = {value:g}{(' ' + unit) if unit else ''} (the {word} limit) "
                             f"for {val:.0f} % of t >= {time_text(start, tu)}")
        out.append(CheckResult(case, "saturated", name, val, thr, ok, start, value, None, why))
    return out
