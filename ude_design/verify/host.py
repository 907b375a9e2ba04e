"""Verification of a generated library against the symbolic design.

1. Step equivalence: the compiled C (host gcc) against
   :class:`~ude_design.codegen.reference.ReferenceController` (lambdify, independent of
   CasADi) on random states and inputs. Per output entry ``j`` (every entry of
   ``u``, ``d_hat`` and the next state, from ``output``, ``update`` and ``step``)
   the error is ``|c - r| / (|r| + S_j)``, ``S_j = max |r_j|`` over the samples,
   with an absolute floor: ``S_j`` is at least the ``[verify]`` sampling
   half-width of that entry (:func:`sampling_ranges`: ``u`` for ``u``, ``dhat`` for
   ``d_hat``, ``state`` for a next state), the scale the samples are drawn at, in
   the entry's own units.
   Bounds: 1e-12 (double), 1e-5 (float; the inputs are rounded to float first).
2. Closed loop (software in the loop): the C controller driving the true plant,
   RK4 with the control held, against the same loop with the reference
   controller on the plant in Python. Bound on ``max |u_C - u_ref|``:
   ``max(rho max|u|, 1000 eps max|d_hat| / sigma)`` with ``rho`` = 1e-9 (double),
   1e-3 (float), ``eps`` the precision's unit roundoff and ``sigma`` the control
   authority (the floor of
   :func:`~ude_design.verify.pil.pil_bounds`). Run only when the design's sampled
   loop is stable.
3. Float replay (float libraries only), the check that float is enough: the
   scenario of the PIL run (:func:`~ude_design.verify.pil.pil_sequence`: the same
   scenario, duration and initial state) run again on the host in closed loop
   with the float library (built with the target's float semantics,
   ``-ffp-contract=off``), its ``u`` and ``d_hat`` compared sample by sample with
   the double run's, passing within the PIL bounds (:data:`REPLAY_MARGIN` = 1;
   no margin is kept for maths-library differences between host and board, since
   the PIL run compares the board with this host float library itself). Closed
   loop, because every UDE controller integrates: fed a recorded sequence
   open-loop, a float library drifts from the double one
   without bound (a tank level loop, whose float loop stays within 4e-5 of the
   double loop, drifts by 3e-3 in 2000 open-loop samples), while in the loop the
   feedback corrects what rounding adds, as it does on the board. The PIL run then
   checks that the board computes what this host float library computes on the
   same samples. :func:`float_adequacy` is this check as a yes/no with a reason.

The C side of items 1 and 2 runs batched (:mod:`ude_design.verify.batch`): step
equivalence in one call, the closed loop with the plant integrated in C in one
call; the reference side stays in Python, and its closed-loop run is kept for the
next library of the same design (the double and the float one share it).

The ``[verify]`` table of a plant file sets the sampling box. Each half-width,
when not given, follows the plant's scales (:func:`sampling_ranges`:
:data:`RANGE_FACTORS` times the scale of each entry, from
:mod:`ude_design.model.scales`), so the box maps with the plant's units; a
half-width given is in plant units, the same for every entry of its kind::

    [verify]
    samples = 10000      # random samples
    seed = 1
    # meas_range = 1.0   # meas = operating point +- meas_range (default: 1 x each entry's scale)
    # state_range = 1.0  # controller states estimating y and its derivatives (1 x their scale)
    # dhat_range = 10.0  # controller states that hold d_hat (10 x the scale of y^(lambda))
    # ref_range = 1.0    # reference entries (1 x the scale of y, y', ..., y^(lambda))
    # u_range = 5.0      # u_applied for update (5 x each input's scale)
    closed_loop_samples = 5000   # closed loop: this many samples (duration = samples x T)
    # duration = 2.0     # closed loop (s); when given, it replaces closed_loop_samples
    substeps = 4         # RK4 steps per sample
    initial_state = { phi = 0.1 }   # default: [simulation]'s initial state
    start = "bumpless"   # or "cold"; default: [simulation]'s start (docs/simulation.md)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from ..design.limits import check_sample_count
from ..errors import CodegenError, VerificationError
from ..model.plantfile import thaw
from ..design.linear import _operating_subs, operating_measurement, operating_reference
from ..sim.plantsim import PlantModel
from ..codegen.reference import ReferenceController
from .batch import loop_run, step_outputs
from .pil import MIN_SAMPLES, pil_bounds, pil_scenario, pil_sequence, worst_channel, worst_text

if TYPE_CHECKING:
    from ..codegen.clib import Controller
    from ..design.spec import Design
    from ..sim.scenario import Scenario

__all__ = ["VerifySettings", "StepResult", "ClosedLoopResult", "FloatReplay", "VerificationReport",
           "step_equivalence", "closed_loop", "float_replay", "float_adequacy", "verify_library",
           "SamplingRanges", "sampling_ranges", "RANGE_FACTORS",
           "STEP_BOUND", "LOOP_BOUND", "REPLAY_MARGIN"]

STEP_BOUND = {"double": 1e-12, "float": 1e-5}
#: A state beyond this many times its scale (and its operating value) counts as a
#: diverged closed loop.
_BLOWUP = 1e6
#: Default half-widths of the sampling box, in multiples of each entry's scale
#: (:func:`sampling_ranges`).
RANGE_FACTORS = {"meas": 1.0, "state": 1.0, "dhat": 10.0, "ref": 1.0, "u": 5.0}
LOOP_BOUND = {"double": 1e-9, "float": 1e-3}
#: The host float replay passes within this multiple of the PIL bounds.
REPLAY_MARGIN = 1.0
_KEYS = {"samples", "seed", "meas_range", "state_range", "dhat_range", "ref_range", "u_range",
         "duration", "substeps", "initial_state", "closed_loop_samples", "start"}


@dataclass(frozen=True)
class VerifySettings:
    samples: int = 10000
    seed: int = 1
    meas_range: float | None = None      # None: from the plant's scales (sampling_ranges)
    state_range: float | None = None
    dhat_range: float | None = None
    ref_range: float | None = None
    u_range: float | None = None
    duration: float | None = None
    substeps: int = 4
    closed_loop_samples: int = 5000
    initial_state: tuple = ()
    start: str = "bumpless"

    @staticmethod
    def from_plant_file(pf) -> "VerifySettings":
        """``[verify]`` of a plant file, its initial state defaulting to ``[simulation]``'s."""
        from ..sim.scenario import scenario_from_table
        scenario = scenario_from_table(pf.simulation, pf.plant)
        return VerifySettings.from_table(pf.verify, pf.plant,
                                         simulation_initial_state=scenario.initial_state,
                                         simulation_start=scenario.start)

    @staticmethod
    def from_table(table: Mapping | None, plant, *, simulation_initial_state=None,
                   simulation_start: str | None = None) -> "VerifySettings":
        """Read ``[verify]``; ``initial_state`` defaults to ``simulation_initial_state``
        (the ``[simulation]`` scenario's) when given, else to the operating point with
        the default perturbation of :func:`ude_design.sim.scenario.default_perturbation`."""
        t = thaw(table or {})
        bad = set(t) - _KEYS
        if bad:
            raise VerificationError(f"[verify]: unknown key(s) {sorted(bad)}; valid: {sorted(_KEYS)}")
        kw: dict[str, Any] = {}
        for k in ("samples", "seed", "substeps", "closed_loop_samples"):
            if k in t:
                v = t[k]
                if isinstance(v, bool) or not isinstance(v, int) or v < (0 if k == "seed" else 1):
                    raise VerificationError(f"[verify].{k} must be a positive integer, got {v!r}")
                kw[k] = v
        for k in ("meas_range", "state_range", "dhat_range", "ref_range", "u_range", "duration"):
            if k in t:
                v = t[k]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf:
                    raise VerificationError(f"[verify].{k} must be a positive number, got {v!r}")
                kw[k] = float(v)
        x0 = [float(v) for v in plant.operating_point]
        if "initial_state" in t:
            init = t["initial_state"]
            names = [str(s) for s in plant.states]
            if not isinstance(init, Mapping) or set(init) - set(names):
                raise VerificationError(f"[verify].initial_state must map state names {names} to numbers")
            for k, v in init.items():
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise VerificationError(f"[verify].initial_state.{k} must be a number, got {v!r}")
                x0[names.index(k)] = float(v)
        elif simulation_initial_state is not None:
            x0 = [float(v) for v in simulation_initial_state]
        else:
            from ..sim.scenario import default_perturbation
            x0[0] += default_perturbation(plant)
        kw["initial_state"] = tuple(x0)
        from ..sim.scenario import STARTS
        start = t.get("start", simulation_start or "bumpless")
        if start not in STARTS:
            raise VerificationError(f"[verify].start must be one of {', '.join(STARTS)}, got {start!r}")
        kw["start"] = start
        return VerifySettings(**kw)


@dataclass(frozen=True)
class StepResult:
    max_rel_err: float
    samples: int
    bound: float
    worst: str
    skipped_samples: int = 0

    @property
    def passed(self) -> bool:
        return bool(self.max_rel_err <= self.bound)


@dataclass(frozen=True)
class ClosedLoopResult:
    """Item 2 of the module docstring; ``bound`` is relative, ``bound_abs`` the
    absolute bound on ``max_abs_u_diff`` (floor applied)."""

    max_abs_u_diff: float
    max_abs_y_diff: float
    max_abs_u: float
    duration: float
    bound: float
    ran: bool = True
    note: str = ""
    bound_abs: float = 0.0
    diverged: bool = False       # the reference run blew up: a comparison there is no pass

    @property
    def passed(self) -> bool:
        return (not self.ran) or (not self.diverged and bool(self.max_abs_u_diff <= self.bound_abs))


@dataclass(frozen=True)
class FloatReplay:
    """Item 3 of the module docstring.

    Attributes
    ----------
    samples : int
        Samples of the double run compared.
    max_abs_u_diff, max_abs_dhat_diff : float
        Largest differences float closed loop (host) - double closed loop.
    bound_u, bound_dhat : float
        The PIL bounds times :data:`REPLAY_MARGIN`.
    rcs_ok : bool
        Every ``step`` of the float loop returned the double run's return code.
    scenario : str
        The scenario run (title, duration).
    ran : bool
        False when the double run diverged (nothing to judge); see ``note``.
    note : str
    float_diverged : bool
        The float closed loop diverged (a failure), after ``float_completed`` samples.
    float_completed : int or None
    """

    samples: int
    max_abs_u_diff: float
    max_abs_dhat_diff: float
    bound_u: float
    bound_dhat: float
    rcs_ok: bool
    scenario: str
    ran: bool = True
    note: str = ""
    float_diverged: bool = False
    float_completed: int | None = None
    u_worst: str = ""
    dhat_worst: str = ""

    @property
    def failed(self) -> tuple:
        """Names of the metrics that failed (empty when passed or not run)."""
        if not self.ran:
            return ()
        out = []
        if self.samples < MIN_SAMPLES:
            out.append(f"replay samples {self.samples} < {MIN_SAMPLES}")
        if self.float_diverged:
            out.append(f"replay: the float closed loop diverged after {self.float_completed} of "
                       f"{self.samples} samples")
        if not self.rcs_ok:
            out.append("replay return codes differ from the double run's")
        if not self.max_abs_u_diff <= self.bound_u:
            out.append(f"replay max|du| {self.max_abs_u_diff:.3g} > {self.bound_u:.3g}"
                       + worst_text(self.u_worst, "input"))
        if not self.max_abs_dhat_diff <= self.bound_dhat:
            out.append(f"replay max|d_hat diff| {self.max_abs_dhat_diff:.3g} > {self.bound_dhat:.3g}"
                       + worst_text(self.dhat_worst, "output"))
        return tuple(out)

    @property
    def passed(self) -> bool:
        return not self.failed

    def to_dict(self) -> dict:
        return {"passed": self.passed, "ran": self.ran, "samples": self.samples,
                "max_abs_u_diff": self.max_abs_u_diff, "max_abs_dhat_diff": self.max_abs_dhat_diff,
                "bound": self.bound_u, "bound_dhat": self.bound_dhat, "rcs_ok": self.rcs_ok,
                "margin": REPLAY_MARGIN, "scenario": self.scenario, "note": self.note,
                "loop": "closed", "float_diverged": self.float_diverged,
                "failed": list(self.failed)}


@dataclass(frozen=True)
class VerificationReport:
    """The checks of one library (module docstring); ``replay`` only for float."""

    precision: str
    step: StepResult
    closed_loop: ClosedLoopResult
    extra: dict = field(default_factory=dict)
    replay: FloatReplay | None = None

    @property
    def failed(self) -> tuple:
        """Names (with measured value and bound) of the checks that failed."""
        out = []
        if not self.step.passed:
            out.append(f"step equivalence {self.step.max_rel_err:.3g} > {self.step.bound:.3g}"
                       + (f" ({self.step.worst})" if self.step.worst else ""))
        c = self.closed_loop
        if not c.passed:
            out.append("closed loop diverged" if c.diverged else
                       f"closed loop max|du| {c.max_abs_u_diff:.3g} > {c.bound_abs:.3g}")
        if self.replay is not None:
            out.extend(self.replay.failed)
        return tuple(out)

    @property
    def passed(self) -> bool:
        return not self.failed

    def summary(self) -> str:
        """``"pass (...)"`` or ``"FAIL: <the metrics that failed>"``, one line."""
        if not self.passed:
            return "FAIL: " + "; ".join(self.failed)
        parts = [f"step {self.step.max_rel_err:.2g} <= {self.step.bound:.0e}"]
        if self.closed_loop.ran:
            parts.append(f"closed loop {self.closed_loop.max_abs_u_diff:.2g} <= "
                         f"{self.closed_loop.bound_abs:.2g}")
        if self.replay is not None and self.replay.ran:
            parts.append(f"replay max|du| {self.replay.max_abs_u_diff:.2g} <= {self.replay.bound_u:.2g}, "
                         f"max|d_hat diff| {self.replay.max_abs_dhat_diff:.2g} <= "
                         f"{self.replay.bound_dhat:.2g}")
        return "pass (" + ", ".join(parts) + ")"

    def to_dict(self) -> dict:
        return {
            "passed": self.passed,
            "precision": self.precision,
            "failed": list(self.failed),
            "step": {"max_rel_err": self.step.max_rel_err, "samples": self.step.samples,
                     "bound": self.step.bound, "worst": self.step.worst,
                     "skipped_samples": self.step.skipped_samples, "passed": self.step.passed},
            "closed_loop": {"max_abs_u_diff": self.closed_loop.max_abs_u_diff,
                            "max_abs_y_diff": self.closed_loop.max_abs_y_diff,
                            "max_abs_u": self.closed_loop.max_abs_u,
                            "duration": self.closed_loop.duration,
                            "bound": self.closed_loop.bound_abs,
                            "relative_bound": self.closed_loop.bound,
                            "ran": self.closed_loop.ran, "note": self.closed_loop.note,
                            "diverged": self.closed_loop.diverged,
                            "passed": self.closed_loop.passed},
            "replay": None if self.replay is None else self.replay.to_dict(),
            **self.extra,
        }


@dataclass(frozen=True)
class SamplingRanges:
    """The half-widths of the step-equivalence sampling box, one per entry, in the
    entry's own units: ``meas``, ``state`` (controller states), ``ref``, ``u`` (the
    applied input of ``update``) and ``dhat`` (per output)."""

    meas: tuple
    state: tuple
    ref: tuple
    u: tuple
    dhat: tuple


def _d_output(c, j: int) -> int | None:
    """The output whose ``d_hat`` the controller state ``j`` feeds (None: none)."""
    from ..model.program import Program
    exprs = Program(c.base.assignments, tuple(c.d_hat)).pruned().inline()
    for i, e in enumerate(exprs):
        if c.s[j] in getattr(e, "free_symbols", ()):
            return i
    return None


def sampling_ranges(design, settings: VerifySettings | None = None) -> SamplingRanges:
    """Per entry, the sampling half-width: the ``[verify]`` value when given (plant
    units, every entry of its kind), else :data:`RANGE_FACTORS` times the entry's scale.

    The scales (:mod:`ude_design.model.scales`): a measured state's
    :func:`~ude_design.model.scales.state_scales`; a measured output or output
    derivative, a reference entry ``y_i^(k)`` and a controller state estimating it,
    :func:`~ude_design.model.scales.output_scales`; ``d_hat_i`` and a controller state
    holding it, the scale of ``y_i^(lambda_i)``; an input,
    :func:`~ude_design.model.scales.input_scales`. Any other controller state (a UDE
    integrator) takes the scale its initial value has as a function of ``meas``
    (the Jacobian's absolute values times the measurement scales).
    """
    import sympy as sp

    from ..design import structures
    from ..model.scales import input_scales, output_scales, state_scales
    settings = settings or VerifySettings()
    an = design.analysis
    plant = design.plant
    c = design.controller
    lams = an.relative_degree
    chains = output_scales(plant, lams, an.linearization)
    st = structures.of(design)
    if st.measures == "states":
        meas = [float(v) for v in state_scales(plant)]
    elif st.measures == "output_derivatives":
        meas = [chains[i][k] for i, lam in enumerate(lams) for k in range(lam)]
    else:
        meas = [chains[i][0] for i in range(len(lams))]
    ref = [v for ch in chains for v in ch]
    dsc = [ch[-1] for ch in chains]
    state = [math.nan] * c.nstate
    for i, lam in enumerate(lams):
        for k in range(lam):
            j = st.estimate_index(design, i, k)
            if j is not None and 0 <= j < c.nstate:
                state[j] = RANGE_FACTORS["state"] * chains[i][k]
    d_states = set(getattr(c, "d_states", ()))
    init = c.init_expressions() if c.nstate else ()
    meas_op = dict(zip(c.meas, [sp.Float(w) for w in operating_measurement(design)]))
    for j in range(c.nstate):
        if not math.isnan(state[j]):
            continue
        if j in d_states:
            owner = _d_output(c, j)
            state[j] = RANGE_FACTORS["dhat"] * (dsc[owner] if owner is not None else max(dsc))
            continue
        v = 0.0
        if j < len(init):
            e = sp.sympify(init[j])
            for k, sym in enumerate(c.meas):
                if sym in e.free_symbols:
                    try:
                        g = abs(float(sp.diff(e, sym).xreplace(meas_op)))
                    except (TypeError, ValueError):
                        g = 0.0
                    if math.isfinite(g):
                        v += g * meas[k]
        state[j] = RANGE_FACTORS["state"] * (v if v > 0 else max(meas, default=1.0))

    def pick(given, default, factor):
        if given is not None:
            return tuple(float(given) for _ in default)
        return tuple(factor * float(v) for v in default)

    for j in range(c.nstate):
        given = settings.dhat_range if j in d_states else settings.state_range
        if given is not None:
            state[j] = float(given)
    return SamplingRanges(
        meas=pick(settings.meas_range, meas, RANGE_FACTORS["meas"]),
        state=tuple(float(v) for v in state),
        ref=pick(settings.ref_range, ref, RANGE_FACTORS["ref"]),
        u=pick(settings.u_range, [float(v) for v in input_scales(plant)], RANGE_FACTORS["u"]),
        dhat=pick(settings.dhat_range, dsc, RANGE_FACTORS["dhat"]))


def _samples(design, ref_ctl: ReferenceController, settings: VerifySettings, dtype, ranges=None):
    rng = np.random.default_rng(settings.seed)
    N = settings.samples
    c = design.controller
    meas0 = np.array(operating_measurement(design))
    subs = _operating_subs(design)
    x_op = np.array([float(subs[s]) for s in c.s]) if c.nstate else np.zeros(0)
    ref_op = np.array([float(subs[r]) for r in c.ref])
    u_op = np.array([float(v) for v in design.plant.operating_input])
    ranges = ranges or sampling_ranges(design, settings)

    def box(center, width, n):
        w = np.asarray(width, float).reshape(-1, 1)
        return (center[:, None] + w * rng.uniform(-1, 1, size=(len(center), n))).astype(dtype)

    X = box(x_op, ranges.state, N) if c.nstate else np.zeros((0, N), dtype)
    M = box(meas0, ranges.meas, N)
    Rf = box(ref_op, ranges.ref, N)
    UA = box(u_op, ranges.u, N)
    return X, M, Rf, UA


def _rel_err(c: np.ndarray, r: np.ndarray, floor) -> np.ndarray:
    """Per row: max over samples of ``|c - r| / (|r| + S_j)``, ``S_j`` at least ``floor[j]``."""
    if r.size == 0:
        return np.zeros(0)
    S = np.maximum(np.max(np.abs(r), axis=1), np.broadcast_to(floor, r.shape[:1]))[:, None]
    denom = np.abs(r) + S
    denom = np.where(denom > 0, denom, 1.0)
    return np.max(np.abs(c - r) / denom, axis=1)


def _check_arguments(design, ctl, settings) -> None:
    """Refuse wrong objects with a VerificationError (not an AttributeError from below)."""
    from ..codegen.clib import Controller
    from ..design.spec import Design
    from ..errors import require
    require(design, Design, "design", VerificationError, "Design (from ude_design.design.design)")
    require(ctl, Controller, "ctl", VerificationError, "Controller (from load_controller)")
    if settings is not None:
        require(settings, VerifySettings, "settings", VerificationError, "VerifySettings")
    if ctl.name != design.name:
        raise VerificationError(f"the library is for the plant {ctl.name!r}, the design for "
                                f"{design.name!r}")


def step_equivalence(design, ctl, settings: VerifySettings | None = None) -> StepResult:
    """Item 1 of the module docstring for a loaded library ``ctl`` (:mod:`ude_design.codegen.clib`)."""
    _check_arguments(design, ctl, settings)
    settings = settings or VerifySettings.from_table({}, design.plant)
    ref = ReferenceController(design)
    precision = ctl.manifest["precision"]
    dtype = np.float32 if precision == "float" else np.float64
    ranges = sampling_ranges(design, settings)
    X, M, Rf, UA = _samples(design, ref, settings, dtype, ranges)
    N = settings.samples
    X64, M64, R64, UA64 = (a.astype(np.float64) for a in (X, M, Rf, UA))
    r_u, r_d, det = ref.output_raw(X64, M64, R64)
    r_us = ref.saturate(r_u)
    r_xn, _ = ref.update(X64, M64, R64, UA64)
    r_xs, _ = ref.update(X64, M64, R64, r_us)
    ok: np.ndarray = np.ones(N, bool)
    if det is not None:
        ok &= np.abs(det) >= ref.singular_threshold * 10
    c_u, c_d, c_xn, s_u_c, s_d_c, s_xn, ok = step_outputs(design, ctl, X, M, Rf, UA, ok,
                                                          start=settings.start)
    # absolute floors of S_j: the sampling half-widths (module docstring)
    floor_u, floor_d = np.array(ranges.u), np.array(ranges.dhat)
    floor_x = np.array(ranges.state)
    pairs = [("output u", c_u, r_us, floor_u), ("output d_hat", c_d, r_d, floor_d),
             ("update x", c_xn, r_xn, floor_x), ("step u", s_u_c, r_us, floor_u),
             ("step d_hat", s_d_c, r_d, floor_d), ("step x", s_xn, r_xs, floor_x)]
    worst, worst_name = 0.0, ""
    for name, cv, rv, floor in pairs:
        if np.size(rv) == 0:
            continue
        e = _rel_err(cv[:, ok], np.asarray(rv)[:, ok], floor)
        if e.size and (not np.all(np.isfinite(e)) or e.max() > worst):
            j = int(np.nanargmax(np.where(np.isfinite(e), e, np.inf)))
            worst = float(e[j]) if np.isfinite(e[j]) else math.inf
            worst_name = f"{name}[{j}]"
    return StepResult(max_rel_err=worst, samples=int(ok.sum()), bound=STEP_BOUND[precision],
                      worst=worst_name, skipped_samples=int(N - ok.sum()))


def closed_loop(design, ctl, settings: VerifySettings | None = None, *, stable: bool = True) -> ClosedLoopResult:
    """Item 2 of the module docstring.

    Parameters
    ----------
    design : Design
    ctl : Controller
        The loaded library (:func:`ude_design.codegen.clib.load_controller`).
    settings : VerifySettings, optional
    stable : bool
        Whether the design's sampled loop is stable; when not, nothing is run.

    Returns
    -------
    ClosedLoopResult

    Raises
    ------
    VerificationError
        Wrong arguments, a run longer than the sample limit, or a library that
        refuses the initial measurement.
    """
    _check_arguments(design, ctl, settings)
    settings = settings or VerifySettings.from_table({}, design.plant)
    precision = ctl.manifest["precision"]
    bound = LOOP_BOUND[precision]
    T = design.sample_time
    if settings.duration is None:
        N = check_sample_count(settings.closed_loop_samples * T, T, "[verify].closed_loop_samples",
                               VerificationError, design.plant.time_unit)
    else:
        N = check_sample_count(settings.duration, T, "[verify].duration", VerificationError,
                               design.plant.time_unit)
    duration = N * T
    if not stable:
        return ClosedLoopResult(0.0, 0.0, 0.0, duration, bound, ran=False,
                                note="the design's sampled loop is unstable; no closed-loop comparison")
    plant, ref = "true", None              # built on a miss of the reference run's memo
    x0 = np.array(settings.initial_state, float)
    r = np.array(operating_reference(design))
    runs, diverged = _closed_loop_runs(design, ctl, plant, ref, x0, r, N, settings.substeps,
                                       settings.start)
    note = ""
    if not diverged and _at_rest(runs[1]):
        # started at an equilibrium the loop never leaves (u constant, often 0): the two
        # runs would agree on nothing. From the operating point with the first state
        # disturbed instead, the rule of [simulation]'s default initial state
        from ..sim.scenario import default_perturbation
        x1 = np.array([float(v) for v in design.plant.operating_point], float)
        x1[0] += default_perturbation(design.plant)
        runs, diverged = _closed_loop_runs(design, ctl, plant, ref, x1, r, N, settings.substeps,
                                           settings.start)
        note = ("[verify].initial_state is an equilibrium the loop stays at (u constant): run "
                "from the operating point with the first state disturbed (as [simulation]'s "
                "default) instead")
    (Uc, Yc, _), (Ur, Yr, Dr) = runs
    bound_abs, _ = pil_bounds(design, Ur, Dr, rel=bound, precision=precision)
    return ClosedLoopResult(
        max_abs_u_diff=float(np.max(np.abs(Uc - Ur))), max_abs_y_diff=float(np.max(np.abs(Yc - Yr))),
        max_abs_u=float(np.max(np.abs(Ur))), duration=duration, bound=bound,
        bound_abs=bound_abs, diverged=diverged,
        note="the closed loop diverged: a comparison on a diverged trajectory is not a pass"
        if diverged else note)


def _at_rest(run) -> bool:
    """Whether a run's u, y and d_hat never leave their first sample's values."""
    return all(np.max(np.abs(a - a[:1]), initial=0.0) <= 1e-12 * (1.0 + np.max(np.abs(a), initial=0.0))
               for a in run)


def _closed_loop_runs(design, ctl, plant, ref, x0, r, N, substeps, start="cold"):
    """``([(U, Y, D) of the C, (U, Y, D) of the reference], reference diverged)``;
    ``start = "bumpless"`` starts both at the operating input (a design without a
    controller state, iol, has nothing to set: init).

    The C runs in the batched harness (:func:`ude_design.verify.batch.loop_run`: the
    plant in C, the whole run in one call), the reference controller on the plant in
    Python (:func:`_python_run`; the same run for the double and the float library,
    so it is kept for the next call: :func:`_reference_run`). ``plant`` is a
    :class:`~ude_design.sim.plantsim.PlantModel` or its ``which`` (``"true"``,
    ``"nominal"``); ``ref`` the design's :class:`ReferenceController` or None."""
    which = plant if isinstance(plant, str) else plant.which
    bumpless = start == "bumpless" and bool(ctl.manifest.get("init_bumpless"))
    c = loop_run(design, ctl, which, x0, r, N, substeps, start)
    U, Y, D = (_cut(a, c.u, c.x, c.completed, _blowup(design)) for a in (c.u, c.y, c.d_hat))
    runs_ref, diverged = _reference_run(design, plant, ref, x0, r, N, substeps, bumpless)
    return [(U, Y, D), runs_ref], diverged


def _blowup(design) -> np.ndarray:
    from ..model.scales import state_scales
    return _BLOWUP * state_scales(design.plant)


def _cut(a, U, X, completed, blowup) -> np.ndarray:
    """``a`` with its rows zeroed from the first sample at which the run stops, as
    :func:`_python_run` stops: ``u`` or the plant's state not finite, or a state beyond
    ``blowup`` (or the C's end, ``completed``)."""
    k = int(completed)
    bad = ~np.all(np.isfinite(U[:k]), axis=1) | ~np.all(np.isfinite(X[:k]), axis=1) \
        | np.any(np.abs(X[:k]) > blowup, axis=1)
    if bad.any():
        k = int(np.argmax(bad))
    out = np.array(a, float)
    out[k:] = 0.0
    return out


#: The last reference runs: key -> (design, runs, diverged) (:func:`_reference_run`).
_REFERENCE_RUNS: dict = {}


def _reference_run(design, plant, ref, x0, r, N, substeps, bumpless):
    """:func:`_python_run` of the reference controller, kept for the next call with the
    same design (the same object), plant, start and run (the double and the float
    library's checks share it). Its arrays are read-only."""
    which = plant if isinstance(plant, str) else plant.which
    key = (id(design), which, np.asarray(x0, float).tobytes(), np.asarray(r, float).tobytes(),
           int(N), int(substeps), bool(bumpless))
    hit = _REFERENCE_RUNS.get(key)
    if hit is not None and hit[0] is design:
        return hit[1], hit[2]
    if isinstance(plant, str):
        plant = PlantModel(design, plant)
    run, diverged = _python_run(design, plant, ref or ReferenceController(design), x0, r, N,
                                substeps, bumpless)
    for a in run:
        a.setflags(write=False)
    while len(_REFERENCE_RUNS) >= 4:
        _REFERENCE_RUNS.pop(next(iter(_REFERENCE_RUNS)))
    _REFERENCE_RUNS[key] = (design, run, diverged)
    return run, diverged


def _python_closed_loop_runs(design, ctl, plant, ref, x0, r, N, substeps, start="cold"):
    """:func:`_closed_loop_runs` as it was before the batched harness: the C stepped
    through ctypes sample by sample on the plant in Python. The reference of
    ``tests/test_verify_batch.py``, which compares the two paths, and of
    ``benchmarks/verify_host.py``."""
    bumpless = start == "bumpless" and bool(ctl.manifest.get("init_bumpless"))
    plant = PlantModel(design, plant) if isinstance(plant, str) else plant
    ref = ref or ReferenceController(design)
    c, _ = _python_run(design, plant, ctl, x0, r, N, substeps, bumpless)
    rr, diverged = _python_run(design, plant, ref, x0, r, N, substeps, bumpless)
    return [c, rr], diverged


def _per_sample_step_outputs(ctl, X, M, R, UA, ok):
    """:func:`ude_design.verify.batch.step_outputs` as it was before the batched harness:
    one ctypes call per function and sample, on ``ctl``'s state struct (the reference
    of ``tests/test_verify_batch.py`` and ``benchmarks/verify_host.py``)."""
    N = len(ok)
    ok = np.array(ok, bool)
    nu, ny, ns = ctl.nu, ctl.ny, ctl.nstate
    out = [np.zeros((k, N)) for k in (nu, ny, ns, nu, ny, ns)]
    for k in range(N):
        if not ok[k]:
            continue
        if ns:
            ctl.set_x(X[:, k])
        rc, u, d = ctl.output(M[:, k], R[:, k])
        if rc != 0:
            ok[k] = False
            continue
        out[0][:, k], out[1][:, k] = u, d
        if ctl.update(M[:, k], R[:, k], UA[:, k]) != 0:
            ok[k] = False
            continue
        out[2][:, k] = ctl.x
        if ns:
            ctl.set_x(X[:, k])
        rc, u, d = ctl.step(M[:, k], R[:, k])
        if rc != 0:
            ok[k] = False
            continue
        out[3][:, k], out[4][:, k], out[5][:, k] = u, d, ctl.x
    return (*out, ok)


def _python_run(design, plant, controller, x0, r, N, substeps, bumpless):
    """``((U, Y, D), diverged)``: ``controller`` (a :class:`ReferenceController`, or a
    loaded library stepped through ctypes) in closed loop with ``plant``
    (:class:`~ude_design.sim.plantsim.PlantModel`, RK4 in Python); the run stops at the
    first sample whose ``u`` or state is not finite or whose state is beyond
    :data:`_BLOWUP` times its scale (its rows and those after stay 0)."""
    T = design.sample_time
    blowup = _blowup(design)
    is_ref = isinstance(controller, ReferenceController)
    diverged = False
    u0 = np.array([float(v) for v in design.plant.operating_input], float)
    x = np.array(x0, float)
    u_prev = u0.copy() if bumpless else np.zeros(design.plant.m)
    # a computation delay of K samples: the plant gets, over sample k, the u of k - K
    # (the start's input before the first); the measurement, that of the sample before
    K = design.computation_delay
    held = [u_prev.copy()] * K
    meas = plant.measure(x, 0.0, u_prev)
    if not is_ref:
        rc = controller.init_bumpless(meas, u0) & ~32 if bumpless else controller.init(meas)
        if rc != 0:
            raise VerificationError("the C library refused the initial measurement")
    else:
        s = controller.init_bumpless(meas, u0) if bumpless else controller.init(meas)
    U = np.zeros((N, design.plant.m))
    Y = np.zeros((N, design.plant.m))
    D = np.zeros((N, design.plant.m))
    for k in range(N):
        t = k * T
        meas = plant.measure(x, t, u_prev)
        if not is_ref:
            rc, u, d = controller.step(meas, r)
            u = np.asarray(u, float)
        else:
            u, d = controller.output(s, meas, r)
            s, _ = controller.update(s, meas, r, u)
            u = np.asarray(u, float)
        if not np.all(np.isfinite(u)) or not np.all(np.isfinite(x)) \
                or np.any(np.abs(x) > blowup):
            diverged = True
            break
        U[k] = u
        D[k] = np.asarray(d, float).reshape(-1)
        Y[k] = plant.outputs(x, t)
        if K:
            held.append(u)
            u = held.pop(0)
        x = plant.advance(x, u, t, T, substeps)
        u_prev = u
    return (U, Y, D), diverged


def _default_scenario(design):
    from ..sim.scenario import scenario_from_table
    return scenario_from_table({}, design.plant)


def float_replay(design, scenario=None, ctl=None, *, samples: int | None = None) -> FloatReplay:
    """Item 3 of the module docstring: the PIL run's scenario in closed loop with the float library on the host.

    Parameters
    ----------
    design : Design
    scenario : Scenario, optional
        The scenario the PIL run replays (default: the defaults of ``[simulation]``).
    ctl : Controller, optional
        The loaded float library (default: generated and compiled here).
    samples : int, optional
        As for :func:`~ude_design.verify.pil.pil_verify`.

    Returns
    -------
    FloatReplay

    Raises
    ------
    CodegenError
        The design cannot be generated in float (a constant out of range).
    VerificationError
        ``ctl`` is not a float library.
    """
    import tempfile
    from pathlib import Path

    from ..codegen.export import generate_library, write_library
    from ..sim.simulate import simulate

    scenario = scenario or _default_scenario(design)
    host, n = pil_sequence(design, scenario, samples)
    T = design.sample_time
    label = f"{scenario.title or 'simulation'}, {n * T:g} {design.plant.time_unit}"
    if host.diverged:
        return FloatReplay(samples=n, max_abs_u_diff=0.0, max_abs_dhat_diff=0.0, bound_u=0.0,
                           bound_dhat=0.0, rcs_ok=True, scenario=label, ran=False,
                           note=f"the double closed loop diverges after {n} samples; nothing to replay")
    if ctl is not None and ctl.manifest["precision"] != "float":
        raise VerificationError("the float replay needs a float library")
    sc = pil_scenario(design, scenario, samples)      # the double run's, exactly
    with tempfile.TemporaryDirectory(prefix="ude_replay_") as tmp:
        if ctl is not None and ctl.directory is not None:
            lib = ctl.directory
        else:
            lib = Path(tmp) / "float"
            write_library(generate_library(design, "float"), lib)
        flt = simulate(design, sc, precision="float", lib_dir=lib)
    m = min(n, int(flt.completed))
    bu, bd = (REPLAY_MARGIN * b for b in pil_bounds(design, host.u[:n], host.d_hat[:n]))
    du = np.abs(flt.u[:m] - host.u[:m])
    dd = np.abs(flt.d_hat[:m] - host.d_hat[:m])
    return FloatReplay(samples=n, max_abs_u_diff=float(du.max()) if m else 0.0,
                       max_abs_dhat_diff=float(dd.max()) if m else 0.0,
                       bound_u=bu, bound_dhat=bd,
                       u_worst=worst_channel(du, design.plant.inputs),
                       dhat_worst=worst_channel(dd, design.plant.output_names),
                       rcs_ok=bool(np.array_equal(flt.rc[:m], host.rc[:m])),
                       scenario=label, float_diverged=bool(flt.diverged),
                       float_completed=int(flt.completed))


def float_adequacy(design, scenario=None) -> tuple[bool, str]:
    """Whether float is enough for ``design``: the float replay (item 3) passes.

    Parameters
    ----------
    design : Design
    scenario : Scenario, optional
        The scenario of the PIL run (default: the defaults of ``[simulation]``).

    Returns
    -------
    (bool, str)
        ``(True, "")`` when float is enough (or cannot be judged because the double
        closed loop diverges; the reason says so), else ``(False, reason)`` with a
        reason that names float and the metric that failed.
    """
    try:
        r = float_replay(design, scenario)
    except CodegenError as exc:
        return False, f"float is not enough for this design: {exc}"
    if not r.ran:
        return True, f"float adequacy not judged: {r.note}"
    if r.passed:
        return True, ""
    return False, (f"float is not enough for this design: replaying the PIL sequence ({r.samples} "
                   f"samples, {r.scenario}) through the float library on the host, "
                   + "; ".join(f.replace("replay ", "") for f in r.failed)
                   + f" (bounds: {REPLAY_MARGIN:g} x the PIL bounds); use double")


def verify_library(design: Design, ctl: Controller, settings: VerifySettings | None = None, *,
                   stable: bool = True, scenario: Scenario | None = None) -> VerificationReport:
    """Every check of the module docstring for one loaded library: step equivalence,
    the closed loop and, for a float library, the replay of the PIL sequence.

    Parameters
    ----------
    design : Design
        The symbolic design the library was generated from.
    ctl : Controller
        The compiled library (:func:`ude_design.codegen.clib.load_controller`).
    settings : VerifySettings, optional
        The sampling box and the closed-loop run; the defaults of an empty
        ``[verify]`` table when None.
    stable : bool, default True
        Whether the design's sampled loop is stable; the closed loop is compared
        only then.
    scenario : Scenario, optional
        The scenario of the PIL run, replayed for a float library (default: the
        defaults of ``[simulation]``).

    Returns
    -------
    VerificationReport
        Measured errors against the bounds and the verdict ``passed``; ``failed``
        names the checks that failed.

    Raises
    ------
    VerificationError
        For wrong arguments (a library of another plant included), a closed-loop run
        longer than the sample limit, or a library that refuses the initial
        measurement. A verification that runs and fails is not an error: it is
        ``passed = False``.
    CodegenError
        A float library whose design cannot be generated in float (for the replay).
    """
    _check_arguments(design, ctl, settings)
    step = step_equivalence(design, ctl, settings)
    loop = closed_loop(design, ctl, settings, stable=stable)
    replay = float_replay(design, scenario, ctl) if ctl.manifest["precision"] == "float" else None
    return VerificationReport(precision=ctl.manifest["precision"], step=step, closed_loop=loop,
                              replay=replay)
