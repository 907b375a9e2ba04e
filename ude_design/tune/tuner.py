"""``ude-design tune``: the estimator tuned against the sampled loop, a robustness set and a
CPU budget (``docs/tune.md``)::

    from ude_design.tune import tune
    result = tune("wing-rock", goal="tracking")
    print(result.text())                 # the tuned [design] table, before/after, the front
    result.write_plant("wing_rock_tuned.toml")

The search (:mod:`.search`) judges candidates with the lean evaluator
(:mod:`.evaluator`). The candidate it returns is checked again by the full
pipeline (:func:`full_check`: the design, the stability stage's analysis, the
generated C in the simulation, and on the board with ``budget_cpu``); when that
check disagrees, the next best candidate is checked, up to :data:`RECHECKS`.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import TuneError, UdeDesignError
from ..model.plantfile import load_plant_file, resolve_plant_source, thaw
from .evaluator import CHECK_UNITS, NOISE_RTOL, Evaluator
from .knobs import knob_space
from .search import search
from .settings import GOALS, tune_settings

__all__ = ["TuneResult", "tune", "tune_design", "full_check", "SCHEMA", "CpuBudget"]

SCHEMA = "ude-design/tune/1"       # jsonout.schema_id("tune")
RECHECKS = 3


@dataclass(frozen=True)
class CpuBudget:
    """``--budget-cpu PERCENT --board B --clock-hz F``."""

    percent: float
    board: str
    clock_hz: float | None = None


@dataclass(frozen=True)
class TuneResult:
    """What :func:`tune` found (``docs/tune.md``, "Output").

    Parameters
    ----------
    plant, source : str
        The plant's name and its file.
    goal : str
        ``tracking``, ``noise`` or ``balanced``.
    knobs : tuple of str
        The knobs searched (``name[channel]`` for a MIMO design).
    design, start_design : dict
        The tuned and the starting ``[design]`` table.
    feasible : bool
        Whether a candidate met every constraint in the full check.
    binding : tuple of str
        When none did: each constraint the least bad candidate misses, and by how much.
    before, after : dict
        :func:`full_check` of the starting and of the tuned design.
    front : tuple of dict
        The Pareto front (lean numbers): ``tracking``, ``noise_gain``, ``gain_db``,
        ``phase_deg``, ``knobs``, ``design``.
    evaluations, simulations : int
        Candidates judged, cases simulated.
    seconds : float
        Wall time of the whole tune.
    noise_gain_max : float
        The noise gain constraint (``[tune].noise_gain_max``, else the start's).
    notes : tuple of str
    points : tuple
        ``(tracking, noise gain, phase margin, feasible)`` of every simulated candidate.
    time_unit : str
        The plant's ``[plant].time_unit``: the unit of its times and rates.

    Raises
    ------
    OutputError
        From :meth:`write_plant` (an existing file without ``force``).
    """

    plant: str
    source: str
    goal: str
    knobs: tuple
    design: dict
    start_design: dict
    feasible: bool
    binding: tuple
    before: dict
    after: dict
    front: tuple
    evaluations: int
    simulations: int
    seconds: float
    noise_gain_max: float
    notes: tuple = ()
    points: tuple = field(default=(), repr=False)    # every judged candidate, for the figure
    time_unit: str = "s"

    def to_dict(self) -> dict:
        """The ``--json`` object (``docs/tune.md``); inf and NaN (a diverged case's
        tracking) become null."""
        return _finite({"schema": SCHEMA, "plant": self.plant, "goal": self.goal,
                "knobs": list(self.knobs), "design": self.design,
                "feasible": self.feasible, "binding": list(self.binding),
                "noise_gain_max": self.noise_gain_max,
                "before": self.before, "after": self.after, "front": list(self.front),
                "evaluations": self.evaluations, "simulations": self.simulations,
                "seconds": self.seconds, "notes": list(self.notes)})

    def text(self) -> str:
        from .output import result_text
        return result_text(self)

    def write_plant(self, path, *, force: bool = False):
        from .output import write_plant
        return write_plant(self, path, force=force)


def _finite(v):
    if isinstance(v, dict):
        return {str(k): _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def _spec_table(table: dict, structure: str | None) -> dict:
    """The ``[design]`` table with ``--structure`` applied as the design stage applies it."""
    if structure is None:
        return table
    from ..design.spec import DesignSpec
    spec = DesignSpec.from_table(table).with_overrides(structure=structure)
    out = {k: v for k, v in table.items() if k in ("known_linear", "b0")}
    for key in ("structure", "outer", "observer", "ude", "sample_time", "discretization",
                "saturation", "checks", "allow_unstable", "reference", "observer_form"):
        v = getattr(spec, key)
        if v is not None and not (key == "allow_unstable" and v is False):
            out[key] = thaw(v)
    return out


def _cpu(design, scenario, budget: CpuBudget, cache: dict, key) -> dict:
    """The step's instruction count measured on the board (``target``'s PIL replay), cached
    per categorical combination (the gains do not change the instructions executed)."""
    from ..verify.pil import pil_verify
    t: Any = cache.get(key)
    if t is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t = cache[key] = pil_verify(design, scenario, samples=64, board=budget.board,
                                        clock_hz=budget.clock_hz).timing
    load = 100.0 * t.cycles_high / (t.clock_hz * design.plant.seconds(design.sample_time))
    return {"board": t.board, "instructions_per_step_max": int(t.step["max"]),
            "cycles_high": float(t.cycles_high), "clock_hz": float(t.clock_hz),
            "cpu_load_percent": load, "source": "instruction count measured by the PIL replay "
                                                "on the emulated board (ude-design target)"}


def full_check(pf, table: dict, evaluator: Evaluator, *, budget: CpuBudget | None = None,
               cpu_cache: dict | None = None) -> dict:
    """The full pipeline on one ``[design]`` table: the design, the stability stage
    (sampled and continuous margins at their full resolution, its checks and its linear
    verdict), every tracking case with the generated C, the robustness constraints with
    located edges, and the CPU load on the board with ``budget``.

    Returns
    -------
    dict
        ``margins`` (sampled), ``margins_continuous`` (None for a discrete-time
        controller), ``noise_gain`` (sampled), ``tracking`` and ``cases``,
        ``linear_verdict``, ``violations`` (name -> shortfall), ``feasible``, ``cpu``.
    """
    from ..design import stability as S
    design = evaluator.design(table)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        st = S.analyze_stability(design)
    mats = st.matrices
    ctrl, plant, T = mats["controller_nominal"], mats["plant_nominal"], design.sample_time
    sampled = None
    if st.stable.get("discrete_nominal_plant"):
        sampled = S._margins_sampled(ctrl, plant, T, design.discretization,
                                     design.computation_delay)
    cont = None
    if not mats.get("sampled_only") and st.stable.get("implemented_nominal_plant"):
        cont = S._margins(ctrl, plant)
    lean = evaluator.evaluate({}, table, simulate=False, full=True)
    viol = dict(lean.violations)
    # the checks again, on the full-resolution sampled margins
    for k in [k for k in viol if k in CHECK_UNITS or k in ("noise_gain", "cpu_load")]:
        viol.pop(k)
    if sampled is not None:
        disc = st.discrete_nominal_plant
        for c in S._checks(design, sampled, S.s_plane(disc, T)):
            if not c["passed"]:
                v, lim = c["value"], c["threshold"]
                short = lim - (abs(v) if c["name"] == "phase_margin_deg" else v)
                viol[c["name"]] = {"value": v, "limit": lim, "short": float(short),
                                   "unit": CHECK_UNITS.get(c["name"], "")}
        ng = sampled["noise_gain"]
        cap = evaluator.noise_gain_max
        if cap is not None and ng > cap * (1 + NOISE_RTOL):
            viol["noise_gain"] = {"value": ng, "limit": cap, "short": ng - cap, "unit": ""}
    tracking, cases = None, {}
    if evaluator.cases:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            worst, cases, bad = evaluator.track(design)
        tracking = worst
        if bad:
            viol["simulation"] = {"value": None, "limit": None, "short": math.inf,
                                  "unit": f"case {bad} unstable"}
    cpu = None
    if budget is not None:
        sc = evaluator.cases[0] if evaluator.cases else None
        key = (design.structure, tuple(design.order), design.discretization, design.observer_form)
        cpu = _cpu(design, sc, budget, cpu_cache if cpu_cache is not None else {}, key)
        if cpu["cpu_load_percent"] > budget.percent:
            viol["cpu_load"] = {"value": cpu["cpu_load_percent"], "limit": budget.percent,
                                "short": cpu["cpu_load_percent"] - budget.percent, "unit": "%"}
    level, reasons = st.verdict()
    return {"margins": sampled, "margins_continuous": cont,
            "noise_gain": None if sampled is None else sampled["noise_gain"],
            "tracking": tracking, "cases": cases, "cpu": cpu,
            "linear_verdict": level, "violations": viol, "feasible": not viol,
            "sample_time": T, "discretization": design.discretization,
            "remedy_observer": None if st.remedy is None else st.remedy["observer"]}


def _fallback_cap(table: dict, before: dict, evaluator) -> tuple:
    """``(noise gain, what)`` of the remedy's table, else of the default placement's."""
    tries = []
    if before.get("remedy_observer") is not None:
        t = dict(table, observer=before["remedy_observer"])
        ude = t.get("ude")
        if isinstance(ude, dict):
            t["ude"] = {k: v for k, v in ude.items() if k != "tau"}
        elif isinstance(ude, list):
            t["ude"] = [{k: v for k, v in (u or {}).items() if k != "tau"} for u in ude]
        tries.append((t, "the remedy the stability stage proposes (the implemented estimator at "
                         "the requested bandwidth)"))
    default = {k: v for k, v in table.items() if k not in ("observer", "ude")}
    ude = table.get("ude")
    if isinstance(ude, dict) and "order" in ude:
        default["ude"] = {"order": ude["order"]}
    tries.append((default, "the default estimator placement"))
    for t, what in tries:
        ng = evaluator.evaluate({}, t, simulate=False).noise_gain
        if ng is not None:
            return ng, what
    return None, ""


def noise_alone(evaluations, cap: float) -> str:
    """The line that says the noise limit binds on its own: the quietest candidate every
    other linear constraint admits, and its noise gain against ``cap``; empty when a
    candidate meets every linear constraint within the limit (then the limit is not what
    stops the search: a simulation is) or when none misses the noise limit alone."""
    linear_ok = any(x.designed and not set(x.violations) - {"simulation"} for x in evaluations)
    only = [x.noise_gain for x in evaluations
            if x.designed and x.noise_gain is not None and set(x.violations) == {"noise_gain"}]
    if linear_ok or not only:
        return ""
    q = min(only)
    return (f"noise gain limit: the quietest candidate that meets every other linear "
            f"constraint has {q:.4g}, {q / cap:.3g}x the limit {cap:.4g} "
            "([tune].noise_gain_max sets another)")


def _binding(viol: dict) -> list:
    from .output import violation_text
    return [violation_text(k, v) for k, v in viol.items()]


def tune(plant: str | Path, *, goal: str | None = None, structure: str | None = None,
         budget_cpu: float | None = None, board: str | None = None,
         clock_hz: float | None = None,
         progress: Callable[[str, int, int, Any], None] | None = None) -> TuneResult:
    """Tune a plant file's estimator (module docstring; ``docs/tune.md``).

    Parameters
    ----------
    plant : str or pathlib.Path
        A built-in name or a plant file.
    goal : {"tracking", "noise", "balanced"}, optional
        Default ``[tune].goal``, else ``tracking``.
    structure : str, optional
        Tune another structure than ``[design].structure`` (``--structure``).
    budget_cpu : float, optional
        The largest CPU load of the step on ``board`` (percent of the sample time).
    board : str, optional
        Needed with ``budget_cpu``.
    clock_hz : float, optional
        The board's clock (its default when None).
    progress : callable, optional
        ``progress(stage, done, total, best)`` while the search runs.

    Returns
    -------
    TuneResult

    Raises
    ------
    TuneError
        Nothing to tune (``iol``), a bad ``[tune]`` table or goal, ``budget_cpu``
        without a board or without the cross toolchain.
    UdeDesignError
        The errors of the stages (a bad plant file or ``[design]`` table).
    """
    t0 = time.monotonic()
    pf = load_plant_file(plant)
    settings = tune_settings(pf.tune)
    goal = goal or settings.goal
    if goal not in GOALS:
        raise TuneError(f"--goal must be one of {', '.join(GOALS)}, got {goal!r}")
    budget = None
    if budget_cpu is not None:
        if not (isinstance(budget_cpu, (int, float)) and math.isfinite(budget_cpu)
                and 0 < budget_cpu <= 100):
            raise TuneError(f"--budget-cpu must be a percentage in (0, 100], got {budget_cpu!r}")
        if board is None:
            raise TuneError("--budget-cpu needs --board (the board whose CPU load is bounded); "
                            "see ude-design target --help for the boards")
        from ..target.boards import get_board
        from ..target.cross import find_toolchain, install_hint
        try:
            get_board(board)
        except UdeDesignError as exc:
            raise TuneError(f"--board: {exc}") from None
        if find_toolchain() is None:
            raise TuneError("--budget-cpu measures the step's instructions on the emulated board, "
                            "which needs arm-none-eabi-gcc, arm-none-eabi-size and qemu-system-arm "
                            f"(none found on PATH); install them with: {install_hint()}")
        if clock_hz is not None and not (math.isfinite(clock_hz) and clock_hz > 0):
            raise TuneError(f"--clock-hz must be a positive number, got {clock_hz!r}")
        budget = CpuBudget(float(budget_cpu), board, clock_hz)
    elif board is not None or clock_hz is not None:
        raise TuneError("--board and --clock-hz go with --budget-cpu PERCENT")
    table = _spec_table(thaw(pf.design), structure)
    pf = replace(pf, design=table)
    from ..design.load import analysis_of
    an = analysis_of(pf)
    evaluator = Evaluator(pf, an)
    start_design = evaluator.design(table)
    space = knob_space(start_design, table, settings)
    if progress:
        progress("start", 0, 1, None)
    cpu_cache: dict = {}
    if budget is not None:
        sc0 = evaluator.cases[0] if evaluator.cases else None

        def load_of(design):
            key = (design.structure, tuple(design.order), design.discretization,
                   design.observer_form)
            return _cpu(design, sc0, budget, cpu_cache, key)["cpu_load_percent"]
        evaluator.cpu = (budget.percent, load_of)
    evaluator.noise_gain_max = settings.noise_gain_max
    before = full_check(pf, table, evaluator, budget=budget, cpu_cache=cpu_cache)
    cap = settings.noise_gain_max
    notes: list = []
    if cap is None:
        cap = before["noise_gain"]
    if cap is None:
        # an unstable start has no noise gain: hold that of the stability stage's remedy
        # (the implemented estimator at the requested bandwidth), else that of the design
        # stage's default placement for the same outer loop (docs/design.md)
        cap, what = _fallback_cap(table, before, evaluator)
        if cap is None:
            raise TuneError(f"{pf.plant.name}: the starting design's sampled loop is unstable, and so "
                            "are its remedy's and the default estimator placement's: there is no "
                            "noise gain to hold; give [tune].noise_gain_max")
        notes.append(f"the starting design's sampled loop is unstable: the noise gain is held at "
                     f"that of {what}, {cap:.4g} ([tune].noise_gain_max sets another limit)")
    evaluator.noise_gain_max = float(cap)
    start = evaluator.evaluate({}, table, simulate=False)
    if start.feasible and before["tracking"] is not None:
        # the full check simulated it already
        start = replace(start, tracking=before["tracking"], cases=dict(before["cases"]),
                        simulated=True, feasible=math.isfinite(before["tracking"]))
    res = search(space, evaluator, goal, start, progress=progress)
    # the full pipeline judges the result, never the search's own numbers
    ranked = sorted((e for e in res.evaluations if e.feasible and e.simulated),
                    key=lambda e: e.objective(goal, start))
    chosen: Any = None
    after: dict = {}
    for e in ranked[:RECHECKS]:
        if progress:
            progress("check", 1, 1, e)
        chk = full_check(pf, e.table, evaluator, budget=budget, cpu_cache={})
        if chk["feasible"]:
            chosen, after = e, chk
            break
        notes.append("a candidate the search judged feasible failed the full check: "
                     + "; ".join(_binding(chk["violations"])))
    binding: list = []
    if chosen is None:
        e = res.chosen if not res.feasible else (ranked[0] if ranked else res.chosen)
        chosen = e
        after = full_check(pf, e.table, evaluator, budget=budget, cpu_cache={})
        binding = _binding(after["violations"])
        line = noise_alone(res.evaluations, cap)
        if line:
            binding.append(line)
    front = [{"tracking": e.tracking, "noise_gain": e.noise_gain,
              "gain_db": e.margins.get("gain_db") if e.margins else None,
              "phase_deg": e.margins.get("phase_deg") if e.margins else None,
              "knobs": {k: v for k, v in e.point.items()}, "design": e.table}
             for e in res.front]
    points = tuple((e.tracking, e.noise_gain, (e.margins or {}).get("phase_deg"), e.feasible)
                   for e in res.evaluations if e.simulated)
    return TuneResult(
        plant=pf.plant.name, source=str(resolve_plant_source(plant)), goal=goal,
        knobs=tuple(k.label for k in space.continuous + space.categorical),
        design=chosen.table, start_design=table, feasible=not binding, binding=tuple(binding),
        before=before, after=after, front=tuple(front), evaluations=evaluator.count,
        simulations=evaluator.simulations, seconds=time.monotonic() - t0,
        noise_gain_max=float(cap), notes=tuple(notes) + space.notes, points=points,
        time_unit=pf.plant.time_unit)


#: :func:`tune` under the name ``ude_design`` exports (``ude_design.tune`` is the subpackage).
tune_design = tune
