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

from ...design import structures
from ...design.load import analysis_of
from ...errors import SimulationError
from ...design.spec import DesignSpec, design as make_design
from ..metrics import _after_transient
from ..simulate import meas_output_map
from .harness import build_harness
from .linear import LinearBatch, eq37_stable
from .model import input_matrix_case, sample_plant
from .runner import ScenarioArrays, load_harness
from .spec import KNOBS

__all__ = ["DesignContext", "design_for", "scenario_arrays", "sim_outcomes", "noise_seed"]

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
    return ScenarioArrays(N=N, substeps=scenario.substeps, T=T,
                          x0=np.array(scenario.initial_state, float), ref=ref, after=after,
                          u0=np.array([float(v) for v in plant.operating_input]),
                          ref_scale=float(np.max(np.abs(r_out))) if N else 0.0)


def sim_outcomes(raw: dict, sa: ScenarioArrays, m: int) -> dict:
    """The per-sample metrics and verdicts of :mod:`ude_design.sim.metrics` from the C outputs."""
    completed = raw["completed"].astype(int)
    diverged = raw["diverged"] != 0
    N = sa.N
    q = max(1, N // 4)
    last = raw["last_quarter"]
    third = raw["third_quarter"] if N >= 2 * q else last
    scale = np.maximum(np.maximum(sa.ref_scale, raw["e0"]), 1e-6)
    with np.errstate(invalid="ignore"):
        unstable = diverged | ((last > 2 * third) & (last > 0.1 * scale))
        converged = ~unstable & (last <= 0.02 * scale)
    verdict = np.where(unstable, "unstable", np.where(converged, "converged", "bounded"))
    with np.errstate(all="ignore"):
        rms = np.sqrt(raw["sumsq_err"] / np.maximum(completed * m, 1))
    return {"verdict": verdict, "completed": completed, "diverged": diverged,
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
        delay = np.asarray(values.get("delay", np.zeros(B)), float)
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

    # ----------------------------------------------------------------- records
    def records(self, indices, values: dict, lin: dict, raw: dict) -> list:
        """The sample records of ``robustness.json`` (see docs/robustness.md)."""
        out = sim_outcomes(raw, self.sa, self.m)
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
                notes.append(f"delay {d:g} s ({d / T:.4g} samples) is not a whole number of samples: "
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
                "sim_verdict": str(out["verdict"][b]),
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

