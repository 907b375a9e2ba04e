"""One design of a campaign: its harness, its linear verdicts and its sample records.

A :class:`DesignContext` holds what every sample of one design shares (the
design, the campaign plant of :mod:`.model`, the compiled harness, the batched
linear verdicts, the scenario arrays) and turns sample values (name -> array)
into the harness inputs, the linear verdicts and, with the harness outputs, the
sample records of ``robustness.json``.

How the effects enter:

* ``delay`` (s) delays the control applied to the plant; a whole number ``k`` of
  samples is also in the linear verdict (``z^-k``); any other delay is judged by
  simulation only, and the record says so;
* ``noise``: Gaussian measurement noise with this standard deviation on every
  measured output (replacing ``[simulation]``'s ``noise``);
* ``resolution``: measurements rounded to this step, in the output's units
  (replacing ``[simulation]``'s ``quantization``, which counts per revolution);
* ``b_ratio``: the plant input ``S u`` with ``S = b_ratio diag(B0_jj / B_case,jj(x0))``;
* design knobs are applied when the context's design is made (:func:`design_for`).
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import sympy as sp

from ...design import structures
from ...design.load import analysis_of
from ...errors import SimulationError
from ...model.plant import TIME
from ...design.spec import DesignSpec, design as make_design
from ..metrics import _after_transient
from ..simulate import meas_output_map
from .harness import build_harness
from .linear import LinearBatch, eq37_stable
from .model import input_matrix_case, sample_plant
from .runner import ScenarioArrays, load_harness
from .spec import KNOBS, knob_value

__all__ = ["DesignContext", "design_for", "scenario_arrays", "sim_outcomes", "noise_seed", "CLASSES",
           "STABLE_CLASSES", "constant_reference"]

WHOLE_TOL = 1e-9


def design_for(pf, case_overrides: dict, knobs: dict, *, analysis=None, origin=None):
    """The design of ``pf``'s ``[design]`` with the case's overrides and the knob values."""
    spec = DesignSpec.from_table(pf.design).with_overrides(origin=origin or "[[simulation.cases]]",
                                                           **case_overrides)
    an = analysis if analysis is not None else analysis_of(pf)
    if "tau" in knobs:
        spec = spec.with_overrides(tau=float(knobs["tau"]))
    if "sample_time" in knobs:
        spec = spec.with_overrides(sample_time=float(knobs["sample_time"]))
    if "observer_bandwidth" in knobs:
        w = float(knobs["observer_bandwidth"])
        st = structures.get(spec.structure)
        spec = replace(spec, observer=[st.bandwidth_observer(w, lam) for lam in an.relative_degree])
    # the categorical knobs (codes of spec.CATEGORICAL)
    if "discretization" in knobs:
        method = knob_value("discretization", knobs["discretization"])
        # the current form needs exact: another method takes its own (predictive) form
        form = spec.observer_form if method == "exact" or spec.observer_form != "current" \
            else None
        spec = replace(spec, discretization=method, observer_form=form)
    if "observer_form" in knobs:
        spec = replace(spec, observer_form=knob_value("observer_form", knobs["observer_form"]))
    if "computation_delay" in knobs:
        spec = replace(spec, computation_delay=knob_value("computation_delay",
                                                          knobs["computation_delay"]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return make_design(an, spec)


def scenario_arrays(design, scenario) -> ScenarioArrays:
    """Time grid, reference, metric window of ``scenario`` at ``design``'s sample time."""
    T = design.sample_time
    N = int(round(scenario.duration / T))
    t = np.arange(N) * T
    lams = design.analysis.relative_degree
    nref = sum(lam + 1 for lam in lams)
    ref = np.zeros((N, nref))
    offs, off = [], 0
    for i, lam in enumerate(lams):
        ref[:, off:off + lam + 1] = scenario.references[i].values(t, lam).T
        offs.append(off)
        off += lam + 1
    r_out = ref[:, offs]
    after = _after_transient(t, r_out, scenario.transient).astype(np.uint8)
    plant = design.plant
    travel = float(np.max(np.max(r_out, axis=0) - np.min(r_out, axis=0))) if N else 0.0
    return ScenarioArrays(N=N, substeps=scenario.substeps, T=T,
                          x0=np.array(scenario.initial_state, float), ref=ref, after=after,
                          u0=np.array([float(v) for v in plant.operating_input]),
                          ref_scale=travel, ref_max=float(np.max(np.abs(r_out))) if N else 0.0)


def constant_reference(sa: ScenarioArrays) -> bool:
    """Every output's reference constant over the run's second half (a final setpoint)."""
    if sa.N < 2:
        return True
    tail = sa.ref[sa.N // 2:]
    span = np.max(tail, axis=0) - np.min(tail, axis=0)
    return bool(np.all(span <= 1e-12 * np.maximum(np.max(np.abs(tail), axis=0), 1.0)))


#: The classes of a simulated sample (docs/robustness.md), and those counted stable.
CLASSES = ("converged", "bounded", "limit_cycle", "saturated", "unstable", "infeasible")
STABLE_CLASSES = ("converged", "bounded")

#: A limit cycle turns at least this often in the last quarter (two periods) and keeps
#: at least this share of the third quarter's error envelope (no decay).
CYCLE_TURNS = 4
CYCLE_KEEP = 0.8


def sim_outcomes(raw: dict, sa: ScenarioArrays, m: int, *, checks=None, cycle_possible=None) -> dict:
    """The per-sample metrics and classes from the C outputs (docs/robustness.md):

    * ``unstable``: diverged, or a growing error (as :mod:`ude_design.sim.metrics`);
    * ``converged``: the last quarter within ``settling_percent`` of the scale;
    * ``limit_cycle``: where ``cycle_possible`` (a constant reference, a time-invariant
      true plant, no measurement noise), an error that turns at least
      :data:`CYCLE_TURNS` times in the last quarter and keeps :data:`CYCLE_KEEP` of the
      third quarter's envelope (a relay oscillation on the saturation limits among them);
    * ``saturated``: otherwise, an input on a saturation limit for ``saturated_percent``
      of the last quarter or more;
    * ``bounded``: otherwise (a persistent disturbance).

    The scale is ``max(travel, |e(0)|, 1e-6 max |r|)`` over the outputs together."""
    from ..checks import Checks
    checks = checks or Checks()
    completed = raw["completed"].astype(int)
    diverged = raw["diverged"] != 0
    N = sa.N
    q = max(1, N // 4)
    last = raw["last_quarter"]
    third = raw["third_quarter"] if N >= 2 * q else last
    scale = np.maximum(np.maximum(sa.ref_scale, raw["e0"]), max(1e-6 * sa.ref_max, 1e-300))
    B = len(completed)
    sat_share = (raw["sat_last"] / q) if "sat_last" in raw else np.zeros(B)
    turns = raw["turns_last"] if "turns_last" in raw else np.zeros(B)
    possible = np.zeros(B, bool) if cycle_possible is None else np.broadcast_to(cycle_possible, (B,))
    with np.errstate(invalid="ignore"):
        unstable = diverged | ((last > 2 * third) & (last > 0.1 * scale))
        converged = ~unstable & (last <= checks.settling_percent / 100 * scale)
        cycle = (~unstable & ~converged & possible & (turns >= CYCLE_TURNS)
                 & (last >= CYCLE_KEEP * third))
        saturated = ~unstable & ~converged & ~cycle & (100 * sat_share >= checks.saturated_percent)
    verdict = np.where(unstable, "unstable", np.where(converged, "converged", np.where(
        saturated, "saturated", np.where(cycle, "limit_cycle", "bounded"))))
    with np.errstate(all="ignore"):
        rms = np.sqrt(raw["sumsq_err"] / np.maximum(completed * m, 1))
    return {"verdict": verdict, "completed": completed, "diverged": diverged,
            "saturated_share": 100 * sat_share, "turns": turns,
            "max_err": np.where(raw["max_err_after"] >= 0, raw["max_err_after"], np.nan),
            "rms": np.where(completed > 0, rms, np.nan),
            "peak_u": np.where(completed > 0, raw["peak_u"], np.nan),
            "diverged_at": np.where(diverged & (completed > 0), (completed - 1) * sa.T, np.nan)}


def _fin(v):
    v = float(v)
    return v if np.isfinite(v) else None


class DesignContext:
    """Everything one design's samples share (module docstring)."""

    def __init__(self, pf, scenario, spec, knobs: dict | None = None, *, analysis=None,
                 cache_dir=None, build: bool = True):
        self.pf = pf
        self.scenario = scenario
        self.spec = spec
        self.knobs = dict(knobs or {})
        self.design = design_for(pf, scenario.overrides, self.knobs, analysis=analysis,
                                 origin=f"[[simulation.cases]] {scenario.name!r}")
        plant = self.design.plant
        self.which = scenario.plant
        pnames = [s.name for s in plant.parameters]
        self.varied = spec.plant_parameters(pnames)
        self.sp_plant = sample_plant(self.design, self.which, self.varied)
        self.m = plant.m
        try:
            Bc = input_matrix_case(self.design, self.which)
            B0 = np.array(self.design.analysis.ude_form.b0, float)
            if np.any(np.diag(Bc) == 0):
                raise SimulationError(f"b_ratio: the case plant's input gain B(x0) = {Bc.tolist()} "
                                      "has a zero on its diagonal")
            self.S1 = np.diag(np.diag(B0) / np.diag(Bc))
        except (SimulationError, np.linalg.LinAlgError):
            if "b_ratio" in spec.varied:
                raise
            self.S1 = None          # b_ratio is undefined for this case plant
        self.sa = scenario_arrays(self.design, scenario)
        self.time_invariant = not any(sp.sympify(e).has(TIME) for e in self.sp_plant.rhs)
        self.constant_reference = constant_reference(self.sa)
        self._equilibria = None
        self.linear = LinearBatch(self.design, self.sp_plant)
        self.eq37 = eq37_stable(self.design)
        self.map = meas_output_map(self.design)
        self.build = (build_harness(self.design, self.sp_plant, cache_dir=cache_dir,
                                    start=scenario.start) if build else None)
        self._cache_dir = cache_dir

    # ----------------------------------------------------------------- inputs
    def inputs(self, values: dict, B: int) -> dict:
        """Harness inputs for ``B`` samples from name -> value arrays."""
        m = self.m
        P = np.zeros((B, self.sp_plant.np))
        for j, name in enumerate(self.varied):
            P[:, j] = values[name]
        if "b_ratio" in values:
            S = np.asarray(values["b_ratio"], float)[:, None, None] * self.S1[None]
        else:
            S = np.broadcast_to(np.eye(m), (B, m, m))
        P[:, len(self.varied):] = S.reshape(B, m * m)
        # the design's computation delay (whole samples) comes before any drawn delay
        delay = np.asarray(values.get("delay", np.zeros(B)), float) \
            + self.design.computation_delay * self.design.sample_time
        sc = self.scenario
        nm = len(self.map)
        noise = np.zeros((B, nm))
        qstep = np.zeros((B, nm))
        for j, oi in enumerate(self.map):
            if oi < 0:
                continue
            noise[:, j] = values["noise"] if "noise" in values else sc.noise[oi]
            if "resolution" in values:
                qstep[:, j] = values["resolution"]
            elif sc.quantization[oi] > 0:
                qstep[:, j] = 2 * np.pi / sc.quantization[oi]
        return {"P": P, "delay": delay, "noise": noise, "qstep": qstep}

    def delay_samples(self, delay: np.ndarray):
        """``(k, whole)``: the delay in samples, rounded, and whether it is a whole number."""
        ks = np.asarray(delay, float) / self.design.sample_time
        k = np.round(ks).astype(int)
        whole = np.abs(ks - k) <= WHOLE_TOL * np.maximum(1.0, np.abs(ks))
        return k, whole

    # ----------------------------------------------------------------- verdicts
    def linear_verdicts(self, values: dict, B: int) -> dict:
        """Per-sample linear verdicts (arrays; ``None`` encoded as -1 in int8 arrays)."""
        inp = self.inputs(values, B)
        k, whole = self.delay_samples(inp["delay"])
        v = self.linear.verdicts(inp["P"], np.where(whole, k, 0))
        return {"continuous": v.continuous, "continuous_defined": v.continuous_defined,
                "sampled": v.discrete, "found": v.equilibrium_found,
                "whole": whole, "k": k, "frozen": v.frozen}

    def sim_payload(self, indices, values: dict, *, with_bytes: bool = False) -> dict:
        """What a worker needs to simulate these samples (plain data, picklable)."""
        B = len(indices)
        inp = self.inputs(values, B)
        hb = self.build
        return {"sha256": hb.sha256, "meta": hb.meta,
                "path": str(hb.to_path(_cache(self._cache_dir))),
                "so_bytes": hb.so_bytes if with_bytes else None,
                "scenario": self.sa, "indices": np.asarray(indices, np.int64),
                "seed": int(self.spec.seed), **inp}

    def simulate(self, indices, values: dict, *, trajectories: bool = False) -> dict:
        """Run the harness here (no worker)."""
        pay = self.sim_payload(indices, values)
        h = load_harness(pay["sha256"], pay["meta"], path=pay["path"], so_bytes=self.build.so_bytes)
        return h.run(self.sa, pay["P"], pay["delay"], pay["noise"], pay["qstep"], pay["indices"],
                     noise_seed(self.spec.seed), trajectories=trajectories)

    # ----------------------------------------------------------------- classes
    def outcomes(self, raw: dict, values: dict) -> dict:
        """:func:`sim_outcomes` with the case's ``[simulation.checks]`` and, per sample,
        whether a limit cycle can be told from a forced response (a constant reference, a
        time-invariant true plant, no measurement noise)."""
        B = len(raw["completed"])
        noise = self.inputs(values, B)["noise"]
        quiet = np.all(noise == 0, axis=1) if noise.size else np.ones(B, bool)
        possible = quiet & self.constant_reference & self.time_invariant
        return sim_outcomes(raw, self.sa, self.m, checks=getattr(self.scenario, "checks", None),
                            cycle_possible=possible)

    def equilibrium_inputs(self, values: dict, B: int):
        """``(U (B, m), infeasible (B,))`` at the final setpoint (:mod:`.feasible`), or
        ``(None, all False)`` where not judged: no saturation limits, a reference that
        does not end constant, or a true plant that varies with time."""
        sat = self.design.saturation
        if not (sat and self.constant_reference and self.time_invariant) or self.sa.N == 0:
            return None, np.zeros(B, bool)
        if self._equilibria is None:
            from .feasible import EquilibriumInputs
            self._equilibria = EquilibriumInputs(self.design, self.sp_plant)
        offs, off = [], 0
        for lam in self.design.analysis.relative_degree:
            offs.append(off)
            off += lam + 1
        U, found = self._equilibria.solve(self.inputs(values, B)["P"], self.sa.ref[-1, offs])
        lo = np.array([v[0] for v in sat], float)
        hi = np.array([v[1] for v in sat], float)
        tol = 1e-9 * np.maximum(1.0, np.maximum(np.abs(lo), np.abs(hi)))
        with np.errstate(invalid="ignore"):
            outside = np.any((U < lo - tol) | (U > hi + tol), axis=1)
        U = np.where(found[:, None], U, np.nan)
        return U, found & outside

    # ----------------------------------------------------------------- records
    def records(self, indices, values: dict, lin: dict, raw: dict) -> list:
        """The sample records of ``robustness.json`` (see docs/robustness.md)."""
        out = self.outcomes(raw, values)
        U, infeasible = self.equilibrium_inputs(values, len(np.asarray(indices)))
        names = self.spec.names
        recs = []
        T = self.design.sample_time
        for b, idx in enumerate(np.asarray(indices)):
            notes = []
            found = bool(lin["found"][b])
            whole = bool(lin["whole"][b])
            defined = lin.get("continuous_defined", True)
            cont = bool(lin["continuous"][b]) if found and defined else None
            if whole:
                samp = bool(lin["sampled"][b]) if found else None
                if lin["k"][b] > 0:
                    notes.append(f"delay of {int(lin['k'][b])} samples as z^-{int(lin['k'][b])} "
                                 "in the sampled loop")
            else:
                samp = None
                d = float(values["delay"][b])
                notes.append(f"delay {d:g} {self.design.plant.time_unit} ({d / T:.4g} samples) is not "
                             "a whole number of samples: "
                             "judged by simulation only")
            if not found:
                notes.append("no closed-loop equilibrium found near the operating point")
            if lin["frozen"]:
                notes.append("true plant frozen at t = 0")
            if not defined:
                notes.append(f"{self.design.structure} is discrete-time: the sampled verdict alone")
                lin_stable = None if (not found or samp is None) else bool(samp)
            else:
                lin_stable = None if (cont is None or samp is None) else bool(cont and samp)
            rec = {
                "index": int(idx),
                "parameters": {n: float(values[n][b]) for n in names},
                "linear_stable": lin_stable,
                "linear": {"continuous": cont, "sampled": samp, "equilibrium_found": found,
                           "note": "; ".join(notes)},
                "sim_verdict": "infeasible" if infeasible[b] else str(out["verdict"][b]),
                "equilibrium_input": (None if U is None or not np.all(np.isfinite(U[b]))
                                      else [float(v) for v in U[b]]),
                "saturated_percent": _fin(out["saturated_share"][b]),
                "max_abs_error_after_transient": _fin(out["max_err"][b]),
                "rms_error": _fin(out["rms"][b]),
                "peak_abs_u": _fin(out["peak_u"][b]),
                "diverged_at_s": _fin(out["diverged_at"][b]),
            }
            if self.spec.knobs:
                rec["eq37_stable"] = None if self.eq37 is None else bool(self.eq37)
            recs.append(rec)
        return recs

    def knob_overrides(self) -> dict:
        return {k: v for k, v in self.knobs.items() if k in KNOBS}


def noise_seed(seed: int) -> int:
    from .draws import NOISE_TAG
    return (int(seed) ^ NOISE_TAG) & (2 ** 64 - 1)


def _cache(cache_dir):
    from ...cache import cache_dir as guarded_cache_dir
    return guarded_cache_dir(cache_dir)

