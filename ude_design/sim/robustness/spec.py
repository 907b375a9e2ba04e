"""The ``[robustness]`` table of a plant file: what a campaign varies.

::

    [robustness]
    seed = 1                  # random numbers are drawn per sample index from this seed
    samples = 500             # Monte Carlo draws (a grid ignores it)
    case = "main"             # the [simulation] scenario perturbed: "main" or a case name
    [robustness.parameters]   # Monte Carlo: true-plant parameters (and b_ratio)
    c6 = { min = 0.3, max = 1.5 }          # uniform
    c2 = { mean = -26.7, std = 3.0 }       # normal, truncated at 4 std
    # { min = 0.0, max = 0.003, step = 0.001 }: uniform on min, min + step, ..., max
    [robustness.grid]         # or a 1-D / 2-D grid instead
    c6 = { min = 0.3, max = 2.4, points = 36 }     # scale = "log" for geometric spacing
    [robustness.effects]      # each a value, a range (Monte Carlo) or a grid axis
    delay = { min = 0.0, max = 0.003 }     # delay of u (s)
    noise = 0.001                          # measurement noise std, output units
    resolution = 0.0015                    # measurement step, output units

Grid axes may be plant parameters, ``b_ratio`` (the true input gain over ``b0``),
the effects, and the design knobs ``tau``, ``observer_bandwidth`` (the observer's
poles all at ``-observer_bandwidth``) and ``sample_time``, and the categorical knobs
``discretization``, ``observer_form`` and ``computation_delay``, given by their
values (``discretization = { values = ["euler", "zoh", "exact"] }``); a grid has one
or two axes. A campaign is either Monte Carlo (parameter distributions, effect ranges)
or a grid (grid axes, effect grid axes), not both. Every mistake is a
:class:`~ude_design.errors.SimulationError` naming the entry and what is valid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from ...errors import SimulationError


def _shown(value) -> str:
    """A table as the user wrote it (``{ min = 1.0, std = 0.1 }``), anything else as repr."""
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{k} = {_shown(v)}" for k, v in value.items()) + " }"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_shown(v) for v in value) + "]"
    return repr(value)

__all__ = ["Uniform", "Normal", "Axis", "CampaignSpec", "campaign_from_table", "EFFECTS", "KNOBS",
           "CATEGORICAL", "knob_value"]

EFFECTS = ("delay", "noise", "resolution")
#: Categorical design knobs: a grid axis of named values, stored as the index of each
#: value in this canonical order (so a knob value decodes without the spec).
CATEGORICAL = {"discretization": ("euler", "tustin", "zoh", "rk4", "exact"),
               "observer_form": ("current", "predictive"),
               "computation_delay": (0, 1)}
KNOBS = ("tau", "observer_bandwidth", "sample_time", *CATEGORICAL)


def knob_value(name: str, code):
    """The design value of a knob's grid coordinate (a categorical knob's code decoded)."""
    if name in CATEGORICAL:
        return CATEGORICAL[name][int(round(float(code)))]
    return float(code)
_TOP = {"seed", "samples", "case", "parameters", "grid", "effects"}
MAX_POINTS = 100_000
#: Largest Monte Carlo ``samples``: bounds the memory and time a campaign may take.
MAX_SAMPLES = 1_000_000
#: Largest ``seed``: the draws hash it as an unsigned 64-bit key.
MAX_SEED = 2 ** 64 - 1


@dataclass(frozen=True)
class Uniform:
    """Uniform on ``[low, high]``, or on the lattice ``low, low + step, ...`` up to ``high``."""

    name: str
    low: float
    high: float
    step: float | None = None

    def to_dict(self) -> dict:
        out = {"name": self.name, "distribution": "uniform", "min": self.low, "max": self.high}
        if self.step is not None:
            out["step"] = self.step
        return out


@dataclass(frozen=True)
class Normal:
    """Normal, truncated at ``mean +- 4 std``."""

    name: str
    mean: float
    std: float

    def to_dict(self) -> dict:
        return {"name": self.name, "distribution": "normal", "mean": self.mean, "std": self.std,
                "truncated_at_std": 4}


@dataclass(frozen=True)
class Axis:
    """A grid axis; ``scale = "categorical"``: ``values`` are the codes of
    :data:`CATEGORICAL` and ``labels`` the named values, in the order given."""

    name: str
    values: tuple
    scale: str = "linear"
    labels: tuple = ()

    def to_dict(self) -> dict:
        out = {"name": self.name, "min": self.values[0], "max": self.values[-1],
               "points": len(self.values), "scale": self.scale}
        if self.labels:
            out["labels"] = list(self.labels)
        return out


@dataclass(frozen=True)
class CampaignSpec:
    """A parsed ``[robustness]`` table (see the module docstring).

    Attributes
    ----------
    kind : {"monte_carlo", "grid"}
    seed : int
    samples : int
        Number of samples (Monte Carlo draws, or the grid's points).
    case : str
    distributions : tuple of Uniform or Normal
        Monte Carlo draws, in table order (parameters, then effects).
    axes : tuple of Axis
        Grid axes (first axis varies slowest).
    fixed : dict
        Effects with one value for every sample.
    """

    kind: str
    seed: int
    samples: int
    case: str
    distributions: tuple = ()
    axes: tuple = ()
    fixed: dict = field(default_factory=dict)

    @property
    def varied(self) -> tuple:
        """Names that change from sample to sample."""
        return tuple(d.name for d in self.distributions) + tuple(a.name for a in self.axes)

    @property
    def names(self) -> tuple:
        """Every name a sample record lists (varied, then fixed effects)."""
        return self.varied + tuple(k for k in EFFECTS if k in self.fixed)

    @property
    def knobs(self) -> tuple:
        return tuple(a.name for a in self.axes if a.name in KNOBS)

    def plant_parameters(self, parameter_names) -> tuple:
        return tuple(n for n in self.varied if n in set(parameter_names))

    def to_dict(self) -> dict:
        return {"kind": self.kind, "seed": self.seed, "samples": self.samples, "case": self.case,
                "distributions": [d.to_dict() for d in self.distributions],
                "axes": [a.to_dict() for a in self.axes], "fixed": dict(self.fixed)}


def _num(v, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SimulationError(f"{where} must be a finite number, got {v!r}")
    return float(v)


def _int(v, where: str, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise SimulationError(f"{where} must be an integer >= {lo}, got {v!r}")
    if v > hi:
        raise SimulationError(f"{where} must be at most {hi}, got {v}")
    return v


def _positive_names():
    return {"b_ratio", *(k for k in KNOBS if k not in CATEGORICAL)}


def _check_sign(name: str, lo: float, where: str) -> None:
    if name in EFFECTS and lo < 0:
        raise SimulationError(f"{where}: {name} must be >= 0, got {lo:g}")
    if name in _positive_names() and lo <= 0:
        raise SimulationError(f"{where}: {name} must be > 0, got {lo:g}")


def _range(name: str, spec: Mapping, where: str) -> tuple:
    lo, hi = _num(spec["min"], f"{where}.min"), _num(spec["max"], f"{where}.max")
    if lo > hi:
        raise SimulationError(f"{where}: min {lo:g} > max {hi:g}")
    if lo == hi:
        raise SimulationError(f"{where}: min = max = {lo:g} does not vary; give min < max")
    _check_sign(name, lo, where)
    return lo, hi


def _categorical_axis(name: str, spec, where: str) -> Axis:
    valid = CATEGORICAL[name]
    shown = ", ".join(_shown(v) for v in valid)
    if not isinstance(spec, Mapping) or set(spec) != {"values"} or \
            not isinstance(spec["values"], (list, tuple)):
        raise SimulationError(f"{where} is a categorical knob: give {{ values = [...] }} with two "
                              f"or more of {shown}, got {_shown(spec)}")
    vals = spec["values"]
    for v in vals:
        if isinstance(v, bool) or v not in valid or type(v) is not type(valid[0]):
            raise SimulationError(f"{where}.values: {_shown(v)} is not one of {shown}")
    if len(vals) < 2 or len(set(vals)) != len(vals):
        raise SimulationError(f"{where}.values needs two or more distinct values of {shown}, "
                              f"got {_shown(vals)}")
    return Axis(name, tuple(float(valid.index(v)) for v in vals), "categorical", tuple(vals))


def _axis(name: str, spec, where: str) -> Axis:
    if name in CATEGORICAL:
        return _categorical_axis(name, spec, where)
    if not isinstance(spec, Mapping) or set(spec) - {"min", "max", "points", "scale"} \
            or not {"min", "max", "points"} <= set(spec):
        raise SimulationError(f"{where} must be {{ min = ..., max = ..., points = N }} "
                              f"(optionally scale = \"log\"), got {_shown(spec)}")
    lo, hi = _range(name, spec, where)
    pts = spec["points"]
    if isinstance(pts, bool) or not isinstance(pts, int) or pts < 2:
        raise SimulationError(f"{where}.points must be an integer >= 2, got {pts!r}")
    if pts > MAX_POINTS:
        raise SimulationError(f"{where}.points must be at most {MAX_POINTS}, got {pts}")
    if not lo < hi:
        raise SimulationError(f"{where}: a grid axis needs min < max, got {lo:g} and {hi:g}")
    scale = spec.get("scale", "linear")
    if scale not in ("linear", "log"):
        raise SimulationError(f"{where}.scale must be \"linear\" or \"log\", got {scale!r}")
    if scale == "log":
        if lo <= 0:
            raise SimulationError(f"{where}: scale = \"log\" needs min > 0, got {lo:g}")
        vals = np.geomspace(lo, hi, pts)
    else:
        vals = np.linspace(lo, hi, pts)
    vals[0], vals[-1] = lo, hi
    return Axis(name, tuple(float(v) for v in vals), scale)


def _uniform(name: str, spec, where: str) -> Uniform:
    lo, hi = _range(name, spec, where)
    step = None
    if "step" in spec:
        step = _num(spec["step"], f"{where}.step")
        if step <= 0:
            raise SimulationError(f"{where}.step must be > 0, got {step:g}")
        if step > hi - lo:
            raise SimulationError(f"{where}.step = {step:g} is more than max - min = {hi - lo:g}: "
                                  f"the lattice would hold min alone (nothing varies)")
    return Uniform(name, lo, hi, step)


def _distribution(name: str, spec, where: str):
    if isinstance(spec, Mapping) and set(spec) in ({"min", "max"}, {"min", "max", "step"}):
        return _uniform(name, spec, where)
    if isinstance(spec, Mapping) and set(spec) == {"mean", "std"}:
        mean, std = _num(spec["mean"], f"{where}.mean"), _num(spec["std"], f"{where}.std")
        if std <= 0:
            raise SimulationError(f"{where}.std must be > 0 (std = 0 does not vary), got {std:g}")
        _check_sign(name, mean - 4 * std, f"{where} (mean - 4 std, the truncation)")
        return Normal(name, mean, std)
    if isinstance(spec, Mapping) and "points" in spec:
        raise SimulationError(f"{where} has points: grid axes go in [robustness.grid]")
    raise SimulationError(f"{where} must be {{ min = ..., max = ... }} (uniform) or "
                          f"{{ mean = ..., std = ... }} (normal), got {_shown(spec)}")


def _observer_structures() -> list:
    from ...design import structures
    return [n for n in structures.names() if structures.get(n).observer]


def _has_observer(name) -> bool:
    return name in _observer_structures()


def _ude_structures() -> list:
    from ...design import structures
    return [n for n in structures.names() if structures.get(n).ude_filter]


def _has_ude_filter(name) -> bool:
    return name in _ude_structures()


def largest(spec: CampaignSpec, name: str) -> float | None:
    """The largest value ``name`` takes in the campaign (None: it is not given)."""
    for d in spec.distributions:
        if d.name == name:
            return d.high if isinstance(d, Uniform) else d.mean + 4 * d.std
    for a in spec.axes:
        if a.name == name:
            return max(a.values)
    return spec.fixed.get(name)


def check_delay(spec: CampaignSpec, duration: float, time_unit: str = "s") -> None:
    """Refuse a ``delay`` longer than the case's run (the input would never arrive);
    ``time_unit``: the plant's, for the message."""
    d = largest(spec, "delay")
    if d is not None and d > duration:
        where = "[robustness.grid]" if any(a.name == "delay" for a in spec.axes) \
            else "[robustness.effects]"
        raise SimulationError(f"{where}.delay reaches {d:g} {time_unit}, longer than case "
                              f"{spec.case!r} runs ({duration:g} {time_unit}): the delayed input would never reach the plant; "
                              "give a delay of at most the duration")


def campaign_from_table(table: Mapping | None, plant_file, *, samples: int | None = None,
                        seed: int | None = None) -> CampaignSpec:
    """Parse and check ``[robustness]`` of ``plant_file`` (command-line overrides applied).

    Parameters
    ----------
    table : mapping or None
        The raw table.
    plant_file : PlantFile
        For the parameter names, the ``[simulation]`` cases and the design structure.
    samples, seed : int, optional
        ``--samples`` and ``--seed``.

    Raises
    ------
    SimulationError
        For every malformed or meaningless entry (one line naming it).
    """
    if not table:
        raise SimulationError(f"{plant_file.plant.name}: the plant file has no [robustness] table "
                              "(see docs/robustness.md)")
    t = {k: v for k, v in table.items()}
    bad = set(t) - _TOP
    if bad:
        raise SimulationError(f"[robustness]: unknown key(s) {sorted(bad)}; valid: {sorted(_TOP)}")
    plant = plant_file.plant
    pnames = [s.name for s in plant.parameters]
    # the table's values are checked even when an option overrides them: a mistake in
    # the file stays a mistake
    s = _int(t.get("seed", 1), "[robustness].seed", 0, MAX_SEED)
    s = s if seed is None else _int(seed, "--seed", 0, MAX_SEED)
    n = _int(t.get("samples", 200), "[robustness].samples", 1, MAX_SAMPLES)
    n = n if samples is None else _int(samples, "--samples", 1, MAX_SAMPLES)
    case = t.get("case", "main")
    if not isinstance(case, str):
        raise SimulationError(f"[robustness].case must be a case name, got {case!r}")
    sim = plant_file.simulation
    cases = {c.get("name"): c for c in sim.get("cases", ()) if isinstance(c, Mapping)}
    if case != "main" and case not in cases:
        raise SimulationError(f"[robustness].case {case!r} is not a [simulation] case; valid: "
                              + ", ".join(["main", *[str(k) for k in cases]]))
    case_t = cases.get(case, {})
    case_plant = case_t.get("plant", sim.get("plant", "true"))
    structure = case_t.get("structure", plant_file.design.get("structure", "observer_iol_udem"))

    dists, axes, fixed = [], [], {}
    seen: dict = {}

    def claim(name, where):
        if name in seen:
            raise SimulationError(f"{where}: {name!r} is already given in {seen[name]}")
        seen[name] = where.rsplit(".", 1)[0]

    for section in ("parameters", "grid", "effects"):
        sec = t.get(section, {})
        if not isinstance(sec, Mapping):
            raise SimulationError(f"[robustness.{section}] must be a table")
    for name, spec in t.get("parameters", {}).items():
        where = f"[robustness.parameters].{name}"
        if name not in pnames and name != "b_ratio":
            what = "a design knob (a grid axis)" if name in KNOBS else \
                "an effect ([robustness.effects])" if name in EFFECTS else "not a parameter"
            raise SimulationError(f"{where}: {name!r} is {what}; valid: "
                                  + ", ".join(pnames + ["b_ratio"]))
        claim(name, where)
        dists.append(_distribution(name, spec, where))
    valid_axes = pnames + ["b_ratio", *EFFECTS, *KNOBS]
    for name, spec in t.get("grid", {}).items():
        where = f"[robustness.grid].{name}"
        if name not in valid_axes:
            raise SimulationError(f"{where}: {name!r} is not a parameter, b_ratio, effect or design "
                                  f"knob; valid: {', '.join(valid_axes)}")
        claim(name, where)
        axes.append(_axis(name, spec, where))
    for name, spec in t.get("effects", {}).items():
        where = f"[robustness.effects].{name}"
        if name not in EFFECTS:
            raise SimulationError(f"{where}: unknown effect {name!r}; valid: {', '.join(EFFECTS)}")
        claim(name, where)
        if isinstance(spec, Mapping) and "points" in spec:
            axes.append(_axis(name, spec, where))
        elif isinstance(spec, Mapping):
            if set(spec) not in ({"min", "max"}, {"min", "max", "step"}):
                raise SimulationError(f"{where} must be a value, {{ min = ..., max = ... }} "
                                      f"(optionally step = ...) or {{ min = ..., max = ..., "
                                      f"points = N }}, got {_shown(spec)}")
            dists.append(_uniform(name, spec, where))
        else:
            v = _num(spec, where)
            _check_sign(name, v, where)
            fixed[name] = v
    if len(axes) > 2:
        raise SimulationError(f"[robustness]: a grid has one or two axes, got {len(axes)} "
                              f"({', '.join(a.name for a in axes)})")
    if axes and dists:
        raise SimulationError(
            "[robustness]: a campaign is Monte Carlo (distributions: "
            + ", ".join(d.name for d in dists) + ") or a grid (axes: "
            + ", ".join(a.name for a in axes) + "), not both")
    if not axes and not dists:
        raise SimulationError("[robustness]: nothing varies; give [robustness.parameters], "
                              "[robustness.grid] or an effect range")
    varied = [d.name for d in dists] + [a.name for a in axes]
    perturbs = [v for v in varied if v in pnames or v == "b_ratio"]
    if case_plant == "nominal" and perturbs:
        raise SimulationError(f"[robustness].case {case!r} runs the nominal plant, which cannot be "
                              f"perturbed ({', '.join(perturbs)}); choose a case with plant = \"true\"")
    if "observer_bandwidth" in varied and not _has_observer(structure):
        raise SimulationError(f"[robustness.grid].observer_bandwidth needs a structure with an "
                              f"observer ({', '.join(_observer_structures())}); case {case!r} uses "
                              f"{structure}")
    if "observer_form" in varied and not _has_observer(structure):
        raise SimulationError(f"[robustness.grid].observer_form needs a structure with an "
                              f"observer ({', '.join(_observer_structures())}); case {case!r} uses "
                              f"{structure}")
    if "tau" in varied and not _has_ude_filter(structure):
        raise SimulationError(f"[robustness.grid].tau needs a structure with a UDE filter "
                              f"({', '.join(_ude_structures())}); case {case!r} uses {structure}, "
                              "which has no tau")
    if axes:
        count = int(np.prod([len(a.values) for a in axes]))
        if count > MAX_POINTS:
            raise SimulationError(f"[robustness.grid] has {count} points; at most {MAX_POINTS}")
        kind = "grid"
    else:
        count, kind = n, "monte_carlo"
    return CampaignSpec(kind=kind, seed=s, samples=count, case=case, distributions=tuple(dists),
                        axes=tuple(axes), fixed=fixed)
