"""The lean evaluator of the search: one candidate ``[design]`` table judged.

Per candidate (``docs/tune.md``, "Constraints"):

1. the design (:func:`ude_design.design.spec.design`); a table the design stage
   refuses is a candidate that does not exist;
2. the sampled loop with the nominal plant at its equilibrium
   (:func:`ude_design.design.stability._loop_sets`, the loop linearisation of the
   stability stage): stable, and the checks of ``[design.checks]``
   (:func:`ude_design.design.stability._checks`) on its margins
   (:func:`sampled_margins`: the stability stage's crossing and peak searches on a
   coarser grid) and its eigenvalues mapped by ``ln z / T``; the same with the true
   plant where it is time-invariant and has an equilibrium;
3. with ``[robustness]``: the sampled loop stable over the ``b_ratio`` interval
   (17 points, log spaced, the ends included) and at the largest delay (whole
   samples), each alone, as the campaign's scans judge them (a
   :class:`~ude_design.sim.robustness.context.DesignContext` without its harness);
4. the noise gain of the sampled loop at most ``noise_gain_max``; with a CPU budget,
   the step's CPU load on the board (:attr:`Evaluator.cpu`: the instruction count
   measured once per categorical combination, over the candidate's sample time);
5. only when 2-4 hold: the ``[simulation]`` cases that keep the design (no
   override, no ``expect = "unstable"``), with the generated C in the loop; the
   tracking is the largest error after the transient over them.

A violated constraint is recorded with its shortfall, in the units of its limit.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace

import numpy as np

from ..design import stability as S
from ..design.equilibrium import ControllerFunctions, loop_equilibrium
from ..design.spec import DesignSpec, design as make_design
from ..errors import UdeDesignError

__all__ = ["Evaluation", "Evaluator", "sampled_margins", "tracking_cases", "CHECK_UNITS"]

#: The unit of each check's shortfall.
CHECK_UNITS = {"gain_margin_db": "dB", "gain_reduction_margin_db": "dB", "phase_margin_deg": "deg",
               "delay_margin_samples": "samples", "min_damping": ""}

#: Grid of the lean margins (the stability stage uses 4000 and 2000 points).
LEAN_POINTS = 500
B_RATIO_POINTS = 17
NOISE_RTOL = 1e-6


@dataclass(frozen=True)
class Evaluation:
    """One candidate judged by :class:`Evaluator` (module docstring)."""

    point: dict
    table: dict
    designed: bool
    feasible: bool
    violations: dict = field(default_factory=dict)   # name -> {"value", "limit", "short", "unit"}
    margins: dict | None = None                       # sampled loop, nominal plant
    noise_gain: float | None = None
    tracking: float | None = None
    cases: dict = field(default_factory=dict)         # case name -> max |e| after the transient
    error: str = ""
    simulated: bool = False

    def objective(self, goal: str, start) -> float:
        """The goal's value (lower is better); inf when not simulated or infeasible."""
        if not self.feasible or self.noise_gain is None:
            return math.inf
        if goal == "noise":
            return self.noise_gain
        if self.tracking is None or not math.isfinite(self.tracking):
            return math.inf
        if goal == "tracking":
            return self.tracking
        t0 = start.tracking if start is not None and start.tracking else 1.0
        n0 = start.noise_gain if start is not None and start.noise_gain else 1.0
        return self.tracking / t0 + self.noise_gain / n0

    def badness(self) -> float:
        """The sum of the relative shortfalls (0: feasible), for the least-bad candidate; an
        unstable loop counts 1e3 and an unstable simulation 1e6 beside them."""
        if not self.designed:
            return math.inf
        total = 0.0
        for k, v in self.violations.items():
            if k == "simulation" or not math.isfinite(v["short"]):
                total += 1e6
            elif k.endswith("stable"):          # an unstable loop ranks below any stable one
                total += 1e3 + v["short"]
            else:
                lim = abs(v["limit"]) if isinstance(v["limit"], (int, float)) and v["limit"] else 1.0
                total += v["short"] / lim
        return total


def _freq_z_batch(A, B, C, D, w, T):
    z = np.exp(1j * np.asarray(w) * T)
    n = A.shape[0]
    if not n:
        return np.broadcast_to(D, (len(w),) + D.shape).astype(complex)
    M = z[:, None, None] * np.eye(n)[None] - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B, (len(w),) + B.shape).astype(complex))
    return C[None] @ X + D[None]


def sampled_margins(ctrl, plant, T: float, method: str, points: int = LEAN_POINTS,
                    delay: int = 0) -> dict:
    """The margins of :func:`ude_design.design.stability._margins_sampled` on a
    ``points`` grid (the crossings refined by the same bisection, the peaks by the
    same bounded search)."""
    nu = plant.B.shape[1]
    w_lo = S.loop_rates(ctrl, plant)[0] / 1e3
    wn = math.pi / T
    w = np.concatenate([np.logspace(np.log10(min(w_lo, wn / 10)), np.log10(wn), points)[:-1], [wn]])
    gm, gr, pm, dm, ms, mt = [], [], [], [], [], []
    for j in range(nu):
        L = S.discrete_loop_at_input(ctrl, plant, T, method, j, delay, raw=True)
        A, B, C, D = L.A, L.B, L.C, L.D
        Hs = _freq_z_batch(A, B, C, D, w, T)[:, 0, 0]

        def H(x, A=A, B=B, C=C, D=D):
            return complex(_freq_z_batch(A, B, C, D, [x], T)[0, 0, 0])
        rise, fall, p, d = S._crossings(H, w, Hs, ends=(S._at_dc(A, B, C, D, 1.0), Hs[-1]))
        gm.append(rise)
        gr.append(fall)
        pm.append(p)
        dm.append(d)
        a, b = S._s_t_peaks(H, w, Hs)
        ms.append(a)
        mt.append(b)
    N = S.discrete_noise_to_u(ctrl, plant, T, method, delay, raw=True)
    Hn = _freq_z_batch(N.A, N.B, N.C, N.D, w, T)
    sig = np.linalg.svd(Hn, compute_uv=False)[:, 0]
    noise = S._peak(lambda x: S._sigma_max(_freq_z_batch(N.A, N.B, N.C, N.D, [x], T)[0]), w, sig)

    def fin(v):
        return float(v) if np.isfinite(v) else None
    return {"gain_db": fin(min(gm)), "gain_reduction_db": fin(min(gr)),
            "phase_deg": fin(min(pm, key=abs)), "delay_s": fin(min(dm)),
            "peak_sensitivity": max(ms), "peak_complementary_sensitivity": max(mt),
            "noise_gain": float(noise)}


def tracking_cases(pf) -> list:
    """The scenarios of the tracking objective: the ``[[simulation.cases]]`` that keep
    the design and do not expect instability (the main scenario when there are none)."""
    from ..sim.scenario import cases_from_table, scenario_from_table
    cases = [c for c in cases_from_table(pf.simulation, pf.plant)
             if not c.overrides and c.expect != "unstable"]
    return cases or [scenario_from_table(pf.simulation, pf.plant)]


def _violation(value, limit, short, unit="") -> dict:
    return {"value": value, "limit": limit, "short": float(short), "unit": unit}


class Evaluator:
    """Judges candidate tables of one plant file (module docstring)."""

    def __init__(self, pf, analysis, *, noise_gain_max: float | None = None, cases=None,
                 robustness: bool = True):
        self.pf = pf
        self.analysis = analysis
        self.noise_gain_max = noise_gain_max
        self.cases = tracking_cases(pf) if cases is None else list(cases)
        self.count = 0
        self.simulations = 0
        self.true_frozen = False
        #: with --budget-cpu: ``(limit percent, design -> CPU load percent)``
        self.cpu: tuple | None = None
        self.rob = None
        if robustness and pf.robustness:
            from ..sim.robustness.campaign import _scenario_of
            from ..sim.robustness.spec import Axis, CampaignSpec, campaign_from_table, largest
            spec = campaign_from_table(pf.robustness, pf)
            sc = _scenario_of(pf, spec.case)
            lo = hi = None
            for d in spec.distributions:
                if d.name == "b_ratio":
                    lo, hi = (d.low, d.high) if hasattr(d, "low") else \
                        (max(d.mean - 4 * d.std, 1e-3), d.mean + 4 * d.std)
            for a in spec.axes:
                if a.name == "b_ratio":
                    lo, hi = min(a.values), max(a.values)
            if "b_ratio" in spec.fixed:
                lo = hi = float(spec.fixed["b_ratio"])
            delay = largest(spec, "delay")
            # the scans' context: the case's own plant, only b_ratio and delay varied
            scan = CampaignSpec(kind="grid", seed=spec.seed, samples=1, case=spec.case,
                                axes=(Axis("b_ratio", (1.0, 2.0)), Axis("delay", (0.0, 1.0))),
                                fixed={k: v for k, v in spec.fixed.items()
                                       if k not in ("b_ratio", "delay")})
            self.rob = {"scenario": sc, "spec": scan, "b_ratio": None if lo is None else (lo, hi),
                        "delay": delay}

    # ------------------------------------------------------------------ design
    def design(self, table: dict):
        spec = DesignSpec.from_table(table)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return make_design(self.analysis, spec)

    def _loop(self, design, which: str, fns, tag: str, viol: dict):
        """Sampled margins and checks of one loop; None when it has no equilibrium or is
        frozen (true plant varying in time)."""
        if which == "true" and self.true_frozen:
            return None
        point = loop_equilibrium(design, which, ctrl=fns)
        if which == "true" and (point.frozen or not point.found):
            self.true_frozen = bool(point.frozen)      # a time-varying plant stays one
            return None
        dly = design.computation_delay
        ctrl, plant, _, disc = S._loop_sets(design, point, fns)   # with its computation delay
        rho = max((abs(z) for z in disc), default=0.0)
        if rho >= 1.0 - 1e-12:
            viol[f"{tag}stable"] = _violation(rho, 1.0, rho - 1.0 + 1e-12, "|z| over 1")
            return None
        T = design.sample_time
        m = sampled_margins(ctrl, plant, T, design.discretization, delay=dly)
        for c in S._checks(design, m, S.s_plane(disc, T)):
            if not c["passed"]:
                v, lim = c["value"], c["threshold"]
                short = lim - (abs(v) if c["name"] == "phase_margin_deg" else v)
                viol[tag + c["name"]] = _violation(v, lim, short, CHECK_UNITS.get(c["name"], ""))
        return m

    def _robust(self, table: dict, design, viol: dict, full: bool) -> None:
        if self.rob is None:
            return
        from ..sim.robustness import scans
        from ..sim.robustness.context import DesignContext
        r = self.rob
        pf = replace(self.pf, design=table)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ctx = DesignContext(pf, r["scenario"], r["spec"], {}, analysis=self.analysis,
                                build=False)
        T = design.sample_time
        if r["b_ratio"] is not None and ctx.S1 is not None:
            lo, hi = r["b_ratio"]
            g = np.unique(np.concatenate([np.geomspace(lo, hi, B_RATIO_POINTS), [1.0]])) \
                if hi > lo else np.array([lo])
            _, both = scans._linear(ctx, b_ratio=g, delay=np.zeros(len(g)))
            if not np.all(both):
                bad = g[~both]
                # the stable run around 1 as the campaign states it (a search leaves it out)
                edges = scans._edges(lambda x: scans._linear(ctx, b_ratio=x,
                                                             delay=np.zeros(len(x)))[1]) \
                    if full else [float(g[both].min()) if both.any() else None,
                                  float(g[both].max()) if both.any() else None]
                short = 0.0
                if edges is None or edges[0] is None:
                    short = hi - lo
                else:
                    if edges[0] is not None and edges[0] > lo:
                        short = max(short, edges[0] - lo)
                    if edges[1] is not None and edges[1] < hi:
                        short = max(short, hi - edges[1])
                viol["robustness_b_ratio"] = _violation(
                    edges, [lo, hi], max(short, 1e-9),
                    f"of b_ratio (unstable at {', '.join(f'{b:.3g}' for b in bad[:3])})")
        if r["delay"]:
            k = int(math.floor(r["delay"] / T + 1e-9))
            if k >= 1:
                ks = np.arange(0, k + 1)
                _, both = scans._linear(ctx, delay=ks * T, b_ratio=np.ones(len(ks)))
                if not np.all(both):
                    first = int(ks[np.nonzero(~both)[0][0]])
                    viol["robustness_delay"] = _violation(max(first - 1, 0), k, k - first + 1,
                                                          "samples of delay")

    # ------------------------------------------------------------------ simulation
    def track(self, design) -> tuple:
        """``(worst max |e| after the transient, {case: value}, unstable case or None)``."""
        from ..sim.metrics import case_metrics
        from ..sim.simulate import Simulator
        sims: dict = {}
        out: dict = {}
        worst = 0.0
        bad = None
        for sc in self.cases:
            sim = sims.get(sc.plant)
            if sim is None:
                sim = sims[sc.plant] = Simulator(design, sc.plant)
            res = sim.run(sc, with_d=False)
            met = case_metrics(res, sc.name, design.plant.name)
            v = met["max_abs_error_after_transient"]
            if met["verdict"] == "unstable" or v is None:
                v = math.inf
                at = met.get("diverged_at_s")
                tu = design.plant.time_unit
                bad = bad or (sc.name + (f" (diverged at t = {at:.3g} {tu} of {sc.duration:g} {tu})"
                                         if at is not None else " (its error grows)"))
            out[sc.name] = v
            worst = max(worst, v)
        self.simulations += len(self.cases)
        return worst, out, bad

    # ------------------------------------------------------------------ all
    def evaluate(self, point: dict, table: dict, *, simulate: bool = True,
                 full: bool = False) -> Evaluation:
        """``full``: locate the b_ratio edges of a violated interval (the report's
        shortfall), which the search does not need."""
        self.count += 1
        try:
            design = self.design(table)
        except UdeDesignError as exc:
            return Evaluation(point, table, False, False, error=str(exc))
        viol: dict = {}
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fns = ControllerFunctions(design)
                m = self._loop(design, "nominal", fns, "", viol)
                self._loop(design, "true", fns, "true_plant_", viol)
                if full or not viol:         # the search stops at the first failed loop
                    self._robust(table, design, viol, full)
        except (UdeDesignError, np.linalg.LinAlgError, ValueError) as exc:
            return Evaluation(point, table, False, False, error=str(exc))
        noise = None if m is None else m["noise_gain"]
        if noise is not None and self.noise_gain_max is not None \
                and noise > self.noise_gain_max * (1 + NOISE_RTOL):
            viol["noise_gain"] = _violation(noise, self.noise_gain_max,
                                            noise - self.noise_gain_max, "")
        if self.cpu is not None and not viol:
            limit, load_of = self.cpu
            load = load_of(design)
            if load > limit:
                viol["cpu_load"] = _violation(load, limit, load - limit, "%")
        ev = Evaluation(point, table, True, not viol, viol, m, noise)
        if simulate:
            ev = self.add_tracking(ev, design)
        return ev

    def add_tracking(self, ev: Evaluation, design=None) -> Evaluation:
        """``ev`` with its simulated tracking (only a feasible, unsimulated candidate)."""
        if ev.simulated or not ev.feasible or not self.cases:
            return ev
        design = design if design is not None else self.design(ev.table)
        try:
            worst, cases, bad = self.track(design)
        except UdeDesignError as exc:
            return replace(ev, feasible=False, error=str(exc))
        viol = dict(ev.violations)
        if bad:
            viol["simulation"] = _violation(None, None, math.inf, f"case {bad} unstable")
        return replace(ev, tracking=worst, cases=cases, simulated=True, feasible=not viol,
                       violations=viol)

