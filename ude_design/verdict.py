"""One verdict per run: PASS, WARN or FAIL, with its reasons (docs/design.md,
"What the verdict means").

FAIL when
  * a verdict set is unstable: the loop with the nominal plant, continuous or
    sampled, and the loop with the true plant at its own equilibrium (a true plant
    that varies with time is frozen at ``t = 0`` and only warns; so does one without
    an equilibrium near the operating point);
  * a verification fails (host double or float, target), or ran on a diverged
    trajectory;
  * float is not enough for the design (when the caller says so);
  * a simulation case diverges or is judged ``unstable``, unless the case says
    ``expect = "unstable"`` (then FAIL when it is not);
  * ``step`` does not finish within the sample time even by the target's low cycle
    estimate (the CPU load at the board's clock, when the target ran).

WARN for the fragility checks of ``[design.checks]`` (gain margin in either
direction, phase margin, delay margin, damping; on the sampled loop as it runs),
for non-minimum-phase zero dynamics under a structure that inverts the plant (all four structures do), for
true-plant sets that can only warn, for a CPU load above 100 % by the high cycle
estimate alone, and for every failed transient check of a simulated case
(``[simulation.checks]``, :mod:`ude_design.sim.checks`: overshoot, undershoot and
settling per output against the output's own scale, an input on a saturation limit
for ``saturated_percent`` of the last quarter). Each reason carries the numbers; a
settling failure also names what can be seen: the saturation (the reference is out
of the actuator's reach), or an input gain ``b(x)`` of the real plant that fell near
zero along the run (:func:`input_gain_dip`). When the linear sets say stable and the
simulation does not, the reasons say so, with how far the states went from the
operating point and, when it can be seen, the likely cause: a linear part
``a_bar`` taken from the slope of a saturating term (``tanh``, ``atan``, ``sign``,
``Abs``, ``atan2``) at the operating point.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from .model.plant import TIME
from .design.stability import SET_LABELS, VERDICT_SETS
from .sim.checks import Checks, case_checks

__all__ = ["RunVerdict", "run_verdict", "saturating_slopes", "excursion_text", "input_gain_dip",
           "check_reasons"]

_SATURATING = (sp.tanh, sp.atan, sp.sign, sp.Abs, sp.atan2)


@dataclass(frozen=True)
class RunVerdict:
    """``verdict`` is ``"PASS"``, ``"WARN"`` or ``"FAIL"``; ``reasons`` say why (FAIL first)."""

    verdict: str
    reasons: tuple = ()
    fail: tuple = field(default=(), repr=False)
    warn: tuple = field(default=(), repr=False)
    simulation_checks: tuple = field(default=(), repr=False)   # CheckResult, every case
    notes: tuple = ()

    def to_dict(self) -> dict:
        return {"verdict": self.verdict, "reasons": list(self.reasons), "notes": list(self.notes),
                "simulation_checks": [c.to_dict() for c in self.simulation_checks]}


def saturating_slopes(design) -> list[str]:
    """Saturating terms of the nominal ``y^(lambda)`` whose slope at ``x0`` enters ``a_bar``.

    Only for ``known_linear = "jacobian"``: a term ``tanh(k qd)`` has slope ``k`` at
    0, which ``a_bar`` keeps for every velocity while the term itself saturates.
    """
    an = design.analysis
    if an.ude_form.known_linear != "jacobian":
        return []
    plant = an.plant
    x0 = dict(zip(plant.states, plant.operating_point))
    found = []
    for expr in an.a.inline():
        expr = sp.sympify(expr)
        for node in sorted(expr.atoms(*_SATURATING), key=sp.default_sort_key):
            args = node.args
            moving = [a for a in args if any(s in a.free_symbols for s in plant.states)]
            if not moving:
                continue
            slope = max(abs(float(sp.diff(a, s).xreplace(x0))) for a in moving for s in plant.states
                        if s in a.free_symbols)
            if slope > 0:
                found.append(sp.sstr(node))
    return sorted(set(found))


def excursion_text(design, res) -> str:
    """How far the simulated states went from the operating point (largest relative excursion)."""
    plant = design.plant
    n = max(res.completed, 1)
    x = np.asarray(res.x[:n + 1], float)
    x0 = np.array([float(v) for v in plant.operating_point])
    with np.errstate(invalid="ignore"):
        dev = np.nanmax(np.abs(x - x0), axis=0)
    scale = np.maximum(np.abs(x0), 1.0)
    i = int(np.nanargmax(dev / scale)) if np.any(np.isfinite(dev)) else 0
    unit = plant.unit(plant.states[i].name)
    return (f"the states left the operating point: max |{plant.states[i].name} - "
            f"{x0[i]:.4g}| = {dev[i]:.3g}{(' ' + unit) if unit else ''}")


def input_gain_dip(design, res, threshold: float = 0.05) -> str:
    """``""``, or how far the real plant's input gain fell along the run ``res``: ``|b(x)|``
    (``|det B(x)|`` for MIMO) below ``threshold`` times its value at the operating point,
    with where ``b`` vanishes when the analysis solved it."""
    an = design.analysis
    plant = design.plant
    n = res.completed
    if n < 1:
        return ""
    states = list(plant.states)
    entries = an.b_true.inline()
    m = plant.m
    B = sp.Matrix(m, m, list(entries))
    det = sp.lambdify([TIME, *states], B.det() if m > 1 else B[0, 0], modules="numpy")
    x = np.asarray(res.x[:n], float)
    t = np.asarray(res.t[:n], float)
    with np.errstate(all="ignore"):
        vals = np.abs(np.broadcast_to(np.asarray(det(t, *x.T), float), t.shape))
        x0 = [float(v) for v in plant.operating_point]
        ref = abs(float(det(0.0, *x0)))
    if not (ref > 0 and np.all(np.isfinite(vals))):
        return ""
    low = float(np.min(vals)) / ref
    if low >= threshold:
        return ""
    zs = an.b_zero_set
    where = f" (b(x) = 0 where {' | '.join(map(str, zs.solutions))})" if zs.solved and zs.solutions else ""
    word = "det B(x)" if m > 1 else "b(x)"
    return (f"the real plant's input gain |{word}| fell to {low:.2g} times its value at the "
            f"operating point{where}")


def _failed_host_checks(r) -> str:
    """The checks of a host verification that failed, each with its number and bound
    (the float replay's are reported as "float is not enough" instead)."""
    return ", ".join(f for f in r.failed if not f.startswith("replay ")) or "see verification.json"


def _remedy_with_tracking(reason: str, cases) -> str:
    """The remedy's reason with the simulated tracking of the case that ran (the cost the
    remedy's slower estimator puts at risk); other reasons unchanged."""
    if not reason.startswith("remedy: "):
        return reason
    ran = [(met["case"], met.get("max_abs_error_after_transient"), met.get("output_units"))
           for sc, met, res in cases if getattr(sc, "expect", None) != "unstable"
           and met.get("max_abs_error_after_transient") is not None]
    if not ran:
        return reason
    name, e, units = ran[0]
    unit = f" {units[0]}" if units and units[0] else ""
    return reason + (f"; with this design case {name} tracks to max|e| {e:.3g}{unit} after the "
                     "transient (simulated), which a slower estimator puts at risk")


def run_verdict(design, stability, *, host=None, target=None, target_diverged: bool = False,
                cases=(), float_ok=None, float_reason: str = "", timing=None,
                timing_board: str = "", notes=()) -> RunVerdict:
    """The verdict of one run (module docstring).

    Parameters
    ----------
    design : Design
    stability : Stability
    host : mapping of str to VerificationReport, optional
        Host verification per precision.
    target : PilVerification, optional
    target_diverged : bool
        The trajectory the target replayed diverged.
    cases : sequence of (Scenario, metrics dict, SimResult)
        The simulated cases.
    float_ok : bool, optional
        Whether float is enough for the design (None: not judged).
    float_reason : str
    timing : StepTiming, optional
        The target's cycle estimates of ``step`` (the CPU load is judged when given).
    timing_board : str
    notes : sequence of str
        Said beside the verdict, judging nothing (a target that could not run).

    Returns
    -------
    RunVerdict
    """
    level, lin_reasons = stability.verdict()
    notes = list(notes)
    checks_out = []
    lin_reasons = [_remedy_with_tracking(r, cases) for r in lin_reasons]
    fail = list(lin_reasons) if level == "FAIL" else []
    warn = list(lin_reasons) if level == "WARN" else []
    zd = design.analysis.zero_dynamics
    if zd.minimum_phase is False:
        warn.append(f"the zero dynamics are not minimum phase ({zd.note}); {design.structure} "
                    "inverts the plant and makes them unstable")
    for prec, r in (host or {}).items():
        if any(not f.startswith("replay ") for f in r.failed):
            fail.append(f"host verification ({prec}) failed: {_failed_host_checks(r)}")
    if target is not None:
        if target_diverged:
            fail.append("target verification ran on a diverged trajectory: not a pass")
        elif not target.passed:
            fail.append("target verification failed: " + "; ".join(target.failed))
    if float_ok is False:
        fail.append(f"float is not enough for this design: {float_reason} (for a double target: "
                    "run --precision double)")
    linear_stable = all(stability.stable.get(k, True) for k in stability.verdict_sets)
    for sc, met, res in cases:
        expect = getattr(sc, "expect", None)
        unstable = met["verdict"] == "unstable"
        name = met["case"]
        results = [] if res is None else case_checks(
            res, design, name, getattr(sc, "checks", None) or Checks(),
            floors=getattr(sc, "scale_floors", ()))
        checks_out.extend(results)
        if expect == "unstable":
            if not unstable:
                fail.append(f"case {name}: expected unstable, simulated {met['verdict']}")
            continue
        if unstable:
            where = (f" (diverged at t = {met['diverged_at_s']:.3g} {design.plant.time_unit})"
                     if met.get("diverged_at_s") else "")
            text = f"case {name}: the simulation is unstable{where}"
            if linear_stable:
                others = [SET_LABELS[k] for k in VERDICT_SETS
                          if k not in stability.verdict_sets and stability.stable.get(k) is False]
                pt = stability.true_plant_point
                why = "frozen at t = 0" if pt is not None and pt.frozen else "no equilibrium found"
                said = ("the linear sets say stable" if not others else
                        "the sets the linear verdict rests on say stable (" + " and ".join(others)
                        + f": unstable, but {why}, so not part of it)")
                text += f"; {said}: " + excursion_text(design, res)
                sat = saturating_slopes(design)
                if sat:
                    text += (f"; likely cause: a_bar takes the slope of {', '.join(sat)} at the "
                             "operating point, which holds only while its argument is small "
                             "(try known_linear = \"none\")")
            fail.append(text)
        else:
            warn.extend(check_reasons(design, res, results))
    if timing is not None:
        budget = timing.clock_hz * timing.sample_time
        low, high = 100 * timing.cycles_low / budget, 100 * timing.cycles_high / budget
        where = (f"at {timing.clock_hz / 1e6:g} MHz and T = {timing.sample_time:g} s "
                 f"({timing_board or 'the board'})")
        if low > 100:
            fail.append(f"CPU load {low:.4g} % {where} with the low cycle estimate "
                        f"({timing.cycles_low:.0f} cycles per step): the step does not finish "
                        "within the sample time")
        elif high > 100:
            warn.append(f"CPU load {low:.4g}-{high:.4g} % {where}: the high cycle estimate "
                        f"({timing.cycles_high:.0f} cycles, the dearest step) does not finish "
                        "within the sample time")
    notes = tuple(notes)
    checks_out = tuple(checks_out)
    if fail:
        return RunVerdict("FAIL", tuple(fail + warn), tuple(fail), tuple(warn), checks_out, notes)
    return RunVerdict("WARN" if warn else "PASS", tuple(warn), (), tuple(warn), checks_out, notes)


def check_reasons(design, res, results) -> list:
    """The reasons of the failed transient checks of one case (:mod:`ude_design.sim.checks`):
    one per failed output check; a failed saturation check joins the first failed
    settling reason (with "the reference may be out of the actuator's reach"), or stands
    alone; a settling failure also names a dip of the real plant's input gain."""
    failed = [c for c in results if not c.passed]
    if not failed:
        return []
    sat = [c.reason for c in failed if c.check == "saturated"]
    out = []
    joined = False
    for c in failed:
        if c.check == "saturated":
            continue
        text = c.reason
        if c.check == "settling":
            if sat and not joined:
                text += f"; {'; '.join(sat)}: the reference may be out of the actuator's reach"
                joined = True
            dip = input_gain_dip(design, res)
            if dip:
                text += f"; {dip}"
        out.append(text)
    if sat and not joined:
        case = failed[0].case
        thr = next(c.threshold for c in failed if c.check == "saturated")
        out.append(f"case {case}: {'; '.join(sat)} (saturated_percent = {thr:g})")
    return out
