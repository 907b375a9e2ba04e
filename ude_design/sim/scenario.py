"""Simulation settings: the ``[simulation]`` table of a plant file.

::

    [simulation]
    duration = 10.0                 # s
    substeps = 4                    # RK4 steps of the plant per sample
    plant = "true"                  # "true" (default) or "nominal" parameters
    initial_state = { phi = 0.2 }   # default: the operating point with the first state
                                    # moved by 10 % of its value (0.1 when it is 0)
    reference = "0"                 # expression of t (may use deg = pi/180), or a preset:
    #   { preset = "sine",   amplitude = 30.0, frequency = 2.0, unit = "deg" }
    #   { preset = "square", amplitude = 30.0, frequency = 2.0, unit = "deg" }
    #   { preset = "step",   amplitude = 0.5 }
    #   { preset = "setpoint_filter", setpoint = 0.5, bandwidth = 2.0 }  (sim/setpoint.py)
    reference_derivatives = "symbolic"   # or "zero" (square: always zero)
    transient = 2.0                 # s; metrics "after the transient" start here
    noise = { theta = 0.0 }         # seeded Gaussian noise, sigma per output
    quantization = { theta = 4096 } # encoder counts per revolution, per output
    seed = 1
    expect = "unstable"             # optional: the case is meant to diverge (run FAILs if not)
    start = "bumpless"              # or "cold": init_bumpless at the operating input u0
                                    # (default), or init (d_hat(0) = 0, u_last = 0)

    [simulation.checks]             # the transient checks of the verdict (sim/checks.py), in %
    overshoot_percent = 25          # beyond the final value, of the output's scale
    undershoot_percent = 25         # against the direction the output must go
    settling_percent = 5            # max |e| after the transient
    saturated_percent = 50          # an input on a limit, share of the last quarter

    [[simulation.cases]]            # named cases for `ude-design report`
    name = "fig3_uncertain"
    title = "stabilisation under eq. 55 (Fig. 3)"
    # any key above, plus design overrides:
    structure = "iol"               # any structure (docs/design.md), e.g. iol_tdc
    observer_poles = [-50.0, -50.0]
    tau = 0.01
    implemented_poles = [-100.0, -100.0, -100.0]   # instead of observer_poles and tau
    checks = { settling_percent = 5 }   # over [simulation.checks], key by key

A case inherits the top-level keys it does not set. ``frequency`` is in rad/s;
``unit = "deg"`` scales the amplitude by pi/180. For MIMO plants ``reference``,
``noise`` and ``quantization`` are tables keyed by output name.
"""

from __future__ import annotations

import re

from dataclasses import dataclass, field, replace
from typing import Mapping

import numpy as np
import sympy as sp

from ..errors import SimulationError
from ..inert import check_label
from ..model.expressions import parse_expression
from ..model.plantfile import thaw
from ..model.program import _drop_dirac
from .checks import Checks, checks_from_table
from .setpoint import setpoint_filter_reference, unit_text

__all__ = ["Scenario", "scenario_from_table", "cases_from_table", "Reference", "default_perturbation",
           "EXPECT", "STARTS"]

T_SYM = sp.Symbol("t", real=True)
DEG = sp.Symbol("deg", real=True)
_SIM_KEYS = {"duration", "substeps", "plant", "initial_state", "reference", "reference_derivatives",
             "transient", "noise", "quantization", "seed", "cases", "expect", "start",
             "checks"}

#: ``expect`` values: what the case's simulation is meant to show.
EXPECT = ("stable", "unstable")
#: ``start`` values: how the controller starts (docs/simulation.md, "The start").
STARTS = ("bumpless", "cold")
_CASE_KEYS = (_SIM_KEYS - {"cases"}) | {"name", "title", "structure", "observer_poles",
                                         "outer_poles", "tau", "sample_time", "discretization",
                                         "implemented_poles", "observer_form",
                                         "computation_delay"}


@dataclass(frozen=True)
class Reference:
    """One output's reference ``r(t)`` and the derivatives the controller gets."""

    expr: sp.Expr
    derivatives: str          # "symbolic" or "zero"
    text: str

    def values(self, t: np.ndarray, lam: int) -> np.ndarray:
        """``(lam + 1, len(t))``: ``r, r', ..., r^(lam)``."""
        out = np.zeros((lam + 1, len(t)))
        e = self.expr
        for k in range(lam + 1):
            if k > 0:
                if self.derivatives == "zero":
                    break
                e = _drop_dirac(sp.diff(e, T_SYM))
            f = sp.lambdify(T_SYM, e, modules="numpy")
            with np.errstate(all="ignore"):
                vals = np.asarray(f(t), dtype=complex if e.has(sp.I) else float)
            if np.iscomplexobj(vals):
                vals = np.where(np.abs(vals.imag) == 0, vals.real, np.nan)
            out[k] = np.broadcast_to(vals, t.shape)
            bad = ~np.isfinite(out[k])
            if bad.any():
                j = int(np.argmax(bad))
                what = "" if k == 0 else f"its derivative {k} (the controller's feedforward), "
                raise SimulationError(
                    f"the reference {self.text!r}: {what}not a finite real number at t = "
                    f"{t[j]:g}; write one that is finite over the whole run")
        return out


@dataclass(frozen=True)
class Scenario:
    name: str
    title: str
    duration: float
    substeps: int
    plant: str
    initial_state: tuple
    references: tuple
    transient: float
    noise: tuple
    quantization: tuple
    seed: int
    overrides: dict = field(default_factory=dict)
    expect: str | None = None
    start: str = "bumpless"
    checks: Checks = field(default_factory=Checks)
    scale_floors: tuple = ()      # per output: its [plant.scales] entry, or None

    def to_dict(self) -> dict:
        return {
            "name": self.name, "title": self.title, "duration": self.duration,
            "substeps": self.substeps, "plant": self.plant,
            "initial_state": list(self.initial_state),
            "reference": [r.text for r in self.references],
            "reference_derivatives": [r.derivatives for r in self.references],
            "transient": self.transient, "noise": list(self.noise),
            "quantization": list(self.quantization), "seed": self.seed,
            "overrides": {k: v for k, v in self.overrides.items()},
            "expect": self.expect, "start": self.start, "checks": self.checks.to_dict(),
        }


#: A state beyond this magnitude is read as a divergence (``simulate.BLOWUP``).
MAX_STATE = 1e6

#: Most RK4 steps of the plant per sample: a plant that needs more wants a shorter
#: sample time (and 1e9 substeps would run for hours with no way to stop them).
MAX_SUBSTEPS = 1000

#: The largest integer a [simulation] key takes (a seed, substeps: the C harness's int64).
MAX_INT = 2 ** 63 - 1


def _num(v, what, positive=True, integer=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
        raise SimulationError(f"{what} must be a {'positive integer' if integer else 'number'}, got {v!r}")
    if integer and not -MAX_INT - 1 <= v <= MAX_INT:
        raise SimulationError(f"{what} must be an integer of at most {MAX_INT}, got {v!r}")
    if not np.isfinite(v):
        raise SimulationError(f"{what} must be finite, got {v!r}")
    if positive and not v > 0:
        raise SimulationError(f"{what} must be positive, got {v!r}")
    return v


def _reference(spec, derivs: str, where: str, y0: float = 0.0, out_unit: str = "",
               time_unit: str = "s") -> Reference:
    if isinstance(spec, Mapping) and spec.get("preset") == "setpoint_filter":
        return setpoint_filter_reference(spec, y0, where, T_SYM, DEG, out_unit)
    if isinstance(spec, (int, float)) and not isinstance(spec, bool):
        spec = str(spec)
    if isinstance(spec, str):
        expr = parse_expression(spec, where, {"t": T_SYM, "deg": DEG})
        expr = expr.xreplace({DEG: sp.pi / 180})
        return Reference(expr, derivs, spec)
    if not isinstance(spec, Mapping):
        raise SimulationError(f"{where} must be an expression string or a preset table, got {spec!r}")
    bad = set(spec) - {"preset", "amplitude", "frequency", "unit", "offset"}
    if bad:
        raise SimulationError(f"{where}: unknown key(s) {sorted(bad)}")
    preset = spec.get("preset")
    if preset not in ("sine", "square", "step"):
        raise SimulationError(f"{where}.preset must be sine, square or step, got {preset!r}")
    unit = spec.get("unit", "rad")
    if unit not in ("rad", "deg", "1"):
        raise SimulationError(f"{where}.unit must be rad, deg or 1, got {unit!r}")
    scale = sp.pi / 180 if unit == "deg" else sp.Integer(1)
    A = sp.Float(_num(spec.get("amplitude", 1.0), f"{where}.amplitude", positive=False)) * scale
    off = sp.Float(_num(spec.get("offset", 0.0), f"{where}.offset", positive=False)) * scale
    u_text = unit_text(spec, out_unit)
    on = f" on {spec.get('offset')}" if spec.get("offset", 0.0) else ""
    if preset == "step":
        return Reference(A + off, "zero", f"step {spec.get('amplitude', 1.0)}{u_text}{on}")
    w = sp.Float(_num(spec.get("frequency", 1.0), f"{where}.frequency"))
    text = f"{preset} {spec.get('amplitude', 1.0)}{u_text}{on}, {float(w):g} rad/{time_unit}"
    if preset == "sine":
        return Reference(off + A * sp.sin(w * T_SYM), derivs, text)
    return Reference(off + A * sp.sign(sp.sin(w * T_SYM)), "zero", text)


def _per_output(value, plant, what, default):
    names = list(plant.output_names)
    if value is None:
        return tuple(default for _ in names)
    if isinstance(value, Mapping) and set(value) <= set(names) and value and plant.m >= 1 \
            and not ({"preset"} & set(value)):
        return tuple(value.get(n, default) for n in names)
    if plant.m == 1:
        return (value,)
    if isinstance(value, Mapping) and "preset" not in value and set(value) - set(names):
        raise SimulationError(f"{what}: {', '.join(sorted(map(repr, set(value) - set(names))))} "
                              f"is not an output; the outputs are {names}")
    raise SimulationError(f"{what} must be a table keyed by output names {names}")


def _build(t: Mapping, plant, name: str, title: str, overrides: dict,
           checks: Checks | None = None) -> Scenario:
    where = "[simulation]" + (f" case {name!r}" if name != "main" else "")
    if checks is None:
        checks = checks_from_table(t.get("checks"), where)
    dur = float(_num(t.get("duration", 10.0), f"{where}.duration"))
    sub = int(_num(t.get("substeps", 4), f"{where}.substeps", integer=True))
    if sub > MAX_SUBSTEPS:
        raise SimulationError(f"{where}.substeps must be at most {MAX_SUBSTEPS} (RK4 steps of the "
                              f"plant per sample; a plant that needs more wants a shorter sample "
                              f"time), got {sub}")
    which = t.get("plant", "true")
    if which not in ("true", "nominal"):
        raise SimulationError(f"{where}.plant must be 'true' or 'nominal', got {which!r}")
    x0 = [float(v) for v in plant.operating_point]
    names = [str(s) for s in plant.states]
    if "initial_state" not in t:
        x0[0] += default_perturbation(plant)   # a small initial disturbance of the first state
    init = t.get("initial_state", {})
    if not isinstance(init, Mapping) or set(init) - set(names):
        raise SimulationError(f"{where}.initial_state must map state names {names} to numbers, got {init!r}")
    for k, v in init.items():
        x0[names.index(k)] = float(_num(v, f"{where}.initial_state.{k}", positive=False))
        if abs(x0[names.index(k)]) > MAX_STATE:
            raise SimulationError(f"{where}.initial_state.{k} = {v!r} is beyond +-{MAX_STATE:g}, "
                                  "where the simulation reads a state as diverged")
    derivs = t.get("reference_derivatives", "symbolic")
    if derivs not in ("symbolic", "zero"):
        raise SimulationError(f"{where}.reference_derivatives must be symbolic or zero, got {derivs!r}")
    ops = plant.operating_point
    y_op = [sp.sympify(o).xreplace(dict(zip(plant.states, ops))).xreplace(dict(plant.nominal))
            for o in plant.outputs]
    refs_raw = _per_output(t.get("reference"), plant, f"{where}.reference", None)
    at_x0 = {st: sp.Float(v) for st, v in zip(plant.states, x0)}
    y_x0 = [float(sp.sympify(o).xreplace(at_x0).xreplace(dict(plant.nominal)))
            for o in plant.outputs]   # where a setpoint filter starts (at rest)
    from ..design.structures.base import output_unit
    refs = tuple(_reference(r if r is not None else str(float(y_op[i])), derivs,
                            f"{where}.reference", y_x0[i], output_unit(plant, i),
                            plant.time_unit)
                 for i, r in enumerate(refs_raw))
    noise = tuple(float(_num(v, f"{where}.noise", positive=False))
                  for v in _per_output(t.get("noise"), plant, f"{where}.noise", 0.0))
    quant = tuple(float(_num(v, f"{where}.quantization", positive=False))
                  for v in _per_output(t.get("quantization"), plant, f"{where}.quantization", 0.0))
    if any(v < 0 for v in noise):
        raise SimulationError(f"{where}.noise: sigma must be >= 0")
    if any(v < 0 for v in quant):
        raise SimulationError(f"{where}.quantization: counts per revolution must be >= 0 (0: none)")
    transient = float(_num(t.get("transient", 0.25 * dur), f"{where}.transient", positive=False))
    if not 0 <= transient < dur:
        raise SimulationError(f"{where}.transient must be in [0, duration), got {transient}")
    expect = t.get("expect")
    if expect is not None and expect not in EXPECT:
        raise SimulationError(f"{where}.expect must be one of {', '.join(EXPECT)}, got {expect!r}")
    start = t.get("start", "bumpless")
    if start not in STARTS:
        raise SimulationError(f"{where}.start must be one of {', '.join(STARTS)}, got {start!r}")
    seed = int(_num(t.get("seed", 1), f"{where}.seed", positive=False, integer=True))
    if seed < 0:
        raise SimulationError(f"{where}.seed must be a non-negative integer, got {seed}")
    return Scenario(name=name, title=title, duration=dur, substeps=sub, plant=which,
                    initial_state=tuple(x0), references=refs, transient=transient, noise=noise,
                    quantization=quant, seed=seed, overrides=overrides, expect=expect,
                    start=start, checks=checks, scale_floors=scale_floors(plant))


def scale_floors(plant) -> tuple:
    """Per output: its ``[plant.scales]`` entry (its state's, when the output is a state),
    or None: the floor of the output's scale in the transient checks (sim/checks.py)."""
    given = dict(plant.scales)
    out = []
    for name, expr in zip(plant.output_names, plant.outputs):
        v = given.get(str(name))
        if v is None and getattr(expr, "is_Symbol", False):
            v = given.get(str(expr))
        out.append(float(v) if v is not None else None)
    return tuple(out)


def default_perturbation(plant) -> float:
    """The default initial disturbance of the first state: 10 % of its scale
    (:func:`ude_design.model.scales.state_scales`: its ``[plant.scales]`` entry, else
    ``|x0|``, else a scale carried over from the other states, else 1). A fixed 0.1
    would send a ball levitated at 1 cm to 11 cm, and a MEMS plate at 0.5 um to 0.1 m."""
    from ..model.scales import state_scales
    return 0.1 * float(state_scales(plant)[0])


def _overrides(case: Mapping, where: str) -> dict:
    out = {}
    for key in ("structure", "tau", "sample_time", "discretization", "observer_form",
                "computation_delay"):
        if key in case:
            out[key] = case[key]
    for key in ("observer_poles", "outer_poles", "implemented_poles"):
        if key in case:
            v = case[key]
            if not isinstance(v, list):
                raise SimulationError(f"{where}.{key} must be a list of poles")
            out[key] = v
    return out


def scenario_from_table(table: Mapping | None, plant) -> Scenario:
    """The main scenario (top-level keys of ``[simulation]``)."""
    t = thaw(table or {})
    bad = set(t) - _SIM_KEYS
    if bad:
        raise SimulationError(f"[simulation]: unknown key(s) {sorted(bad)}; valid: {sorted(_SIM_KEYS)}")
    return _build(t, plant, "main", "main simulation", {})


_CASE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


def cases_from_table(table: Mapping | None, plant) -> list[Scenario]:
    """The named cases (``[[simulation.cases]]``), each inheriting the top-level keys."""
    t = thaw(table or {})
    scenario_from_table(t, plant)  # validates the top level
    base = {k: v for k, v in t.items() if k != "cases"}
    out, seen = [], set()
    for i, case in enumerate(t.get("cases", [])):
        where = f"[[simulation.cases]] #{i + 1}"
        if not isinstance(case, Mapping) or not isinstance(case.get("name"), str):
            raise SimulationError(f"{where} needs a name")
        bad = set(case) - _CASE_KEYS
        if bad:
            raise SimulationError(f"{where} ({case['name']}): unknown key(s) {sorted(bad)}")
        if not _CASE_NAME.fullmatch(case["name"]):
            raise SimulationError(
                f"{where}: name {case['name']!r} must be letters, digits, '_' or '-' (at most 64, "
                "starting with a letter or digit): it names the case's figures and table rows")
        if case["name"] in seen:
            raise SimulationError(f"{where}: duplicate case name {case['name']!r}")
        seen.add(case["name"])
        merged = {**base, **{k: v for k, v in case.items() if k in _SIM_KEYS}}
        title = check_label(case.get("title", case["name"]), f"{where} ({case['name']}): title",
                            error=SimulationError)
        checks = checks_from_table(case.get("checks"), f"{where} ({case['name']})",
                                   checks_from_table(base.get("checks"), "[simulation]"))
        out.append(_build(merged, plant, case["name"], title,
                          _overrides(case, where), checks))
    return out


def with_duration(s: Scenario, duration: float) -> Scenario:
    """The same scenario, shortened (transient window scaled to stay inside)."""
    return replace(s, duration=duration, transient=min(s.transient, 0.5 * duration))
