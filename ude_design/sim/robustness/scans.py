"""The answers a campaign states, the linear boundary of its figures, its worst sample.

:func:`answers` (``summary["answers"]``), around the case's plant (its own
parameter values, time variation included, and the table's fixed effects):

* ``b_ratio``: the interval of the true input gain over ``b0`` that contains 1
  in which the loop is stable: linear (continuous loop alone, and continuous
  with the sampled loop), each edge located to 1e-6 relative by repeated
  refinement of a 601-point log grid over ``[1e-3, 1e3]``; simulated, on a
  41-point log grid around the linear interval (plus 1), as the stable run of
  grid points around 1, each edge then bisected (:data:`SIM_EDGE_STEPS`) between
  its last stable and first unstable grid point;
* ``delay``: the largest delay of ``u``: linear, the largest whole number of
  samples before the sampled loop with ``z^-k`` loses stability (other delays
  are not judged linearly); simulated, on a grid of quarter samples up to two
  samples past the linear limit, the largest delay below the first unstable one;
* ``stable_probability`` (Monte Carlo): P(stable) with its 95 % interval.

:func:`linear_boundary`: for 1-D and 2-D grids over plant parameters and
``b_ratio``, the linear verdict on a fine grid (801 points, or 101 x 101) for
drawing the boundary; over other axes (delay, design knobs) the grid's own
records.

:func:`worst_trajectory`: the worst sample simulated again with its
trajectories, for the four-panel figure; the actual ``d`` is computed from the
sample's true plant (``y^(lambda)`` minus what the controller's model predicts).
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from ...design import structures
from ...model.plant import TIME
from .context import STABLE_CLASSES, DesignContext
from .spec import Axis, CampaignSpec

__all__ = ["answers", "linear_boundary", "worst_trajectory"]

SCAN_INDEX = 1 << 40        # noise keys of the scans' simulations (apart from the samples')


def _scan_context(prep, axes) -> DesignContext:
    spec = prep.spec
    if not prep.base.varied:            # the base harness already runs the case's own plant
        return prep.base
    fixed = {k: v for k, v in spec.fixed.items()}
    sc_spec = CampaignSpec(kind="grid", seed=spec.seed, samples=1, case=spec.case,
                           axes=tuple(Axis(a, (1.0, 2.0)) for a in axes), fixed=fixed)
    return DesignContext(prep.pf, prep.scenario, sc_spec, {}, analysis=prep.base.design.analysis)


def _values(ctx, n, **arrays):
    vals = {k: np.full(n, float(v)) for k, v in ctx.spec.fixed.items()}
    for k, v in arrays.items():
        vals[k] = np.asarray(v, float) * np.ones(n)
    return vals


def _linear(ctx, **arrays):
    n = max(len(np.atleast_1d(v)) for v in arrays.values())
    vals = _values(ctx, n, **arrays)
    lin = ctx.linear_verdicts(vals, n)
    whole = lin["whole"]
    cont = lin["continuous"] & lin["found"]
    both = cont & lin["sampled"] & whole
    return cont, both


def _sim_stable(ctx, indices=None, **arrays):
    """Simulated verdicts of the points ``arrays``; ``indices`` (offsets from
    ``SCAN_INDEX``, default ``0..n-1``) pick each run's noise stream."""
    n = max(len(np.atleast_1d(v)) for v in arrays.values())
    vals = _values(ctx, n, **arrays)
    offsets = np.arange(n) if indices is None else np.asarray(indices)
    raw = ctx.simulate(SCAN_INDEX + offsets, vals)
    return ctx.outcomes(raw, vals)["verdict"]


def _stable_of(verdicts) -> np.ndarray:
    """The simulated classes counted stable (``converged``, ``bounded``)."""
    return np.isin(np.asarray(verdicts), STABLE_CLASSES)


#: The linear b_ratio scan's range.
SCAN_LO, SCAN_HI = 1e-3, 1e3


def _edges(pred, lo=SCAN_LO, hi=SCAN_HI, n=601, rounds=4):
    """The stable run of ``pred`` (vectorised) around 1 on a log grid, edges refined."""
    grid = np.geomspace(lo, hi, n)
    i1 = int(np.argmin(np.abs(np.log(grid))))
    grid[i1] = 1.0
    ok = pred(grid)
    if not ok[i1]:
        return None

    a = i1
    while a > 0 and ok[a - 1]:
        a -= 1
    b = i1
    while b < n - 1 and ok[b + 1]:
        b += 1

    def refine(bad, good):
        for _ in range(rounds):
            pts = np.geomspace(min(bad, good), max(bad, good), 64)
            v = pred(pts)
            if bad < good:
                idx = np.nonzero(v)[0]
                j = int(idx[0]) if len(idx) else 63
                bad, good = (pts[j - 1] if j > 0 else bad), pts[j]
            else:
                idx = np.nonzero(~v)[0]
                j = int(idx[0]) if len(idx) else 63
                good, bad = (pts[j - 1] if j > 0 else good), pts[j]
        return float(good)

    low = None if a == 0 else refine(grid[a - 1], grid[a])
    high = None if b == n - 1 else refine(grid[b + 1], grid[b])
    return [low, high]


#: Bisection steps of a simulated b_ratio edge: a grid step of at most 1.41 (41 points
#: over [1e-3, 1e3]) narrowed 2^8 times, to 0.14 %.
SIM_EDGE_STEPS = 8


def _bisect_sim_edges(ctx, brackets, indices=None) -> list:
    """Each ``(stable, unstable)`` grid pair narrowed by geometric bisection (both edges
    simulated together, one batch per step); the last stable point of each, or None.
    ``indices``: the noise stream of each edge (its stable grid point's)."""
    live = [k for k, br in enumerate(brackets) if br is not None]
    streams = [(indices[k] if indices is not None else k) for k in live]
    good = {k: float(brackets[k][0]) for k in live}
    bad = {k: float(brackets[k][1]) for k in live}
    for _ in range(SIM_EDGE_STEPS if live else 0):
        mids = np.array([np.sqrt(good[k] * bad[k]) for k in live])
        ok = _stable_of(_sim_stable(ctx, indices=streams, b_ratio=mids))
        for k, mid, v in zip(live, mids, ok):
            if v:
                good[k] = float(mid)
            else:
                bad[k] = float(mid)
    return [good.get(k) for k in range(len(brackets))]


def _b_ratio_answer(ctx) -> dict:
    cont_edges = _edges(lambda g: _linear(ctx, b_ratio=g)[0]) if ctx.linear.continuous_defined \
        else None
    both_edges = _edges(lambda g: _linear(ctx, b_ratio=g)[1])
    ref = both_edges or cont_edges
    lo = (ref[0] if ref and ref[0] else 1e-3)
    hi = (ref[1] if ref and ref[1] else 1e3)
    grid = np.unique(np.concatenate([np.geomspace(max(lo / 1.5, 1e-3), min(hi * 1.5, 1e3), 41), [1.0]]))
    verdicts = _sim_stable(ctx, b_ratio=grid)
    stable = _stable_of(verdicts)
    i1 = int(np.nonzero(grid == 1.0)[0][0])
    sim = None
    if stable[i1]:
        a = b = i1
        while a > 0 and stable[a - 1]:
            a -= 1
        while b < len(grid) - 1 and stable[b + 1]:
            b += 1
        sim = _bisect_sim_edges(ctx, [(grid[a], grid[a - 1]) if a > 0 else None,
                                      (grid[b], grid[b + 1]) if b < len(grid) - 1 else None],
                                indices=[a, b])
        # an end at the grid's edge is that edge: what was tried, never beyond it
        sim_edge = [a == 0, b == len(grid) - 1]
        sim = [float(grid[0]) if sim_edge[0] else sim[0], float(grid[-1]) if sim_edge[1] else sim[1]]
    else:
        sim_edge = [False, False]

    def at_edge(edges):
        if edges is None:
            return None, [False, False]
        flags = [edges[0] is None, edges[1] is None]
        return [SCAN_LO if flags[0] else edges[0], SCAN_HI if flags[1] else edges[1]], flags
    both_edges, both_flags = at_edge(both_edges)
    cont_edges, cont_flags = at_edge(cont_edges)
    return {"linear": both_edges, "linear_continuous": cont_edges,
            "linear_grid_edge": both_flags, "linear_continuous_grid_edge": cont_flags,
            "simulated_grid_edge": sim_edge,
            "continuous_defined": bool(ctx.linear.continuous_defined), "simulated": sim,
            "simulated_grid": [float(v) for v in grid], "simulated_verdicts": [str(v) for v in verdicts],
            "note": "true input gain over b0, other parameters as in the case; linear edges to 1e-6 "
                    "relative, simulated edges bisected to 0.14 % between the stable (converged or "
                    "bounded) and the first other point of a 41-point log grid; an end at the edge "
                    "of its grid ([1e-3, 1e3] linear, simulated_grid's ends) is that edge, flagged "
                    "in *_grid_edge; simulated null: not stable at 1"}


def _delay_answer(ctx) -> dict:
    T = ctx.design.sample_time
    first = None
    kmax = 1000
    for start in range(0, kmax + 1, 16):
        ks = np.arange(start, min(start + 16, kmax + 1))
        _, both = _linear(ctx, delay=ks * T)
        bad = np.nonzero(~both)[0]
        if len(bad):
            first = int(ks[bad[0]])
            break
    top = (first if first is not None else 8) + 2
    grid = np.arange(0, 4 * top + 1) * (T / 4)
    verdicts = _sim_stable(ctx, delay=grid)
    bad = np.nonzero(~_stable_of(verdicts))[0]
    if len(bad) == 0:
        largest_sim = float(grid[-1])        # the grid's edge: what was tried
    else:
        largest_sim = float(grid[bad[0] - 1]) if bad[0] > 0 else None
    return {"linear_samples": None if first is None or first == 0 else first - 1,
            "linear_s": None if first is None or first == 0 else (first - 1) * T,
            "first_unstable_samples": first,
            "simulated_s": largest_sim, "simulated_grid_step_s": T / 4,
            "simulated_grid_edge": bool(len(bad) == 0),
            "simulated_grid": [float(v) for v in grid], "simulated_verdicts": [str(v) for v in verdicts],
            "note": "linear: whole samples as z^-k in the sampled loop (searched up to "
                    f"{kmax} samples); simulated: quarter-sample grid, the largest delay below the "
                    "first one not stable (null at 0; the grid's edge, flagged, when none)"}


def answers(prep, summary: dict, say=None) -> dict:
    """``summary["answers"]`` (module docstring); ``say(line)`` before each scan."""
    say = say or (lambda _line: None)
    out: dict = {}
    ctx = _scan_context(prep, ["b_ratio"]) if prep.base.S1 is not None else None
    if ctx is not None:
        say("scan b_ratio: the linear verdict on a fine grid, then simulations at its edges")
        out["b_ratio"] = _b_ratio_answer(ctx)
    else:
        out["b_ratio"] = {"note": "the case plant's input gain B(x0) is singular: no b_ratio"}
        ctx = _scan_context(prep, [])
    say("scan delay: whole samples in the linear verdict, a quarter-sample grid simulated")
    out["delay"] = _delay_answer(ctx)
    if prep.spec.kind == "monte_carlo":
        out["stable_probability"] = {"value": summary["stable_fraction"],
                                     "ci95": summary["stable_ci95"], "method": "wilson",
                                     "ci95_clopper_pearson": summary["stable_ci95_clopper_pearson"],
                                     "samples": summary["samples"]}
    return out


# ---------------------------------------------------------------- boundaries
def _fine_axis(a: Axis, n: int) -> np.ndarray:
    lo, hi = a.values[0], a.values[-1]
    return np.geomspace(lo, hi, n) if a.scale == "log" else np.linspace(lo, hi, n)


def linear_boundary(prep, records: list) -> dict | None:
    """Linear verdicts for drawing the boundary of a grid's figures (module docstring)."""
    spec = prep.spec
    if spec.kind != "grid":
        return None
    pnames = {s.name for s in prep.base.design.plant.parameters} | {"b_ratio"}
    axes = spec.axes
    ctx = prep.base
    fixed = {k: v for k, v in spec.fixed.items()}
    if all(a.name in pnames for a in axes):
        if len(axes) == 1:
            g = _fine_axis(axes[0], 801)
            vals = {axes[0].name: g}
            shape = (len(g),)
        else:
            g1, g2 = _fine_axis(axes[0], 101), _fine_axis(axes[1], 101)
            G1, G2 = np.meshgrid(g1, g2, indexing="ij")
            vals = {axes[0].name: G1.ravel(), axes[1].name: G2.ravel()}
            shape = (len(g1), len(g2))
        n = int(np.prod(shape))
        for k, v in fixed.items():
            vals[k] = np.full(n, v)
        lin = ctx.linear_verdicts(vals, n)
        found = lin["found"]
        cont = lin["continuous"] & found
        both = cont & lin["sampled"] & lin["whole"]
        judged = found & lin["whole"]
        stable = [bool(s) if j else None for s, j in zip(both, judged)]
        out = {"axes": [a.name for a in axes], "source": "fine linear grid",
               "values": [list(map(float, _fine_axis(a, shape[i]))) for i, a in enumerate(axes)],
               "shape": list(shape), "stable": stable,
               "continuous": [bool(c) if f and lin["continuous_defined"] else None
                              for c, f in zip(cont, found)]}
    else:
        vals = [list(a.values) for a in axes]
        stable = [r["linear_stable"] for r in records]
        out = {"axes": [a.name for a in axes], "source": "the grid's samples",
               "values": vals, "shape": [len(v) for v in vals], "stable": stable,
               "continuous": [r["linear"]["continuous"] for r in records]}
        if spec.knobs:
            out["eq37_stable"] = [r.get("eq37_stable") for r in records]
    if len(axes) == 1:
        xs, st = out["values"][0], out["stable"]
        out["crossings"] = [0.5 * (xs[i] + xs[i + 1]) for i in range(len(xs) - 1)
                            if st[i] is not None and st[i + 1] is not None and st[i] != st[i + 1]]
    return out


# ---------------------------------------------------------------- worst sample
def worst_trajectory(prep, records: list, worst: dict | None) -> dict | None:
    """Trajectories of the worst sample (arrays for the four-panel figure)."""
    if worst is None:
        return None
    spec = prep.spec
    idx = worst["index"]
    params = records[idx]["parameters"]
    knobs = {k: params[k] for k in spec.knobs}
    ctx = prep.base if not knobs else DesignContext(prep.pf, prep.scenario, spec, knobs,
                                                    analysis=prep.base.design.analysis)
    values = {k: np.array([v]) for k, v in params.items()}
    raw = ctx.simulate(np.array([idx]), values, trajectories=True)
    d = ctx.design
    plant = d.plant
    n, m, ns = plant.n, plant.m, d.controller.nstate
    nm = len(d.controller.meas)
    N = int(raw["completed"][0])
    tr = raw["traj"][0][:N]
    y, u, dh = tr[:, :m], tr[:, m:2 * m], tr[:, 2 * m:3 * m]
    s = tr[:, 3 * m:3 * m + ns]
    x = tr[:, 3 * m + ns:3 * m + ns + n]
    meas = tr[:, 3 * m + ns + n:3 * m + ns + n + nm]
    t = np.arange(N) * d.sample_time
    lams = d.analysis.relative_degree
    offs, off = [], 0
    for lam in lams:
        offs.append(off)
        off += lam + 1
    r = ctx.sa.ref[:N][:, offs]
    inp = ctx.inputs(values, 1)
    pvec = inp["P"][0]
    k_, f_ = divmod(float(inp["delay"][0]) / d.sample_time, 1.0)
    K = int(k_) + (1 if f_ > 1e-9 else 0)
    u0 = ctx.sa.u0
    u_pl = np.vstack([np.tile(u0, (K, 1)), u])[:N] if K else u
    spl = ctx.sp_plant
    args = [*plant.states, *plant.inputs, *spl.p, TIME]
    cols = [*x.T, *u_pl.T, *[np.full(N, v) for v in pvec], t]
    with np.errstate(all="ignore"):
        ydl = np.column_stack([np.broadcast_to(np.asarray(
            sp.lambdify(args, e, modules="numpy", dummify=True)(*cols), float), (N,)) for e in spl.ydot_lam]) \
            if N else np.zeros((0, m))
        ybar = [np.broadcast_to(np.asarray(sp.lambdify(args, e, modules="numpy", dummify=True)(*cols), float), (N,))
                for e in spl.ybar]
        an = d.analysis
        if structures.of(d).model == "iol":
            xargs = [*plant.states]
            a_n = [np.broadcast_to(np.asarray(sp.lambdify(xargs, e, modules="numpy", dummify=True)(*x.T), float), (N,))
                   for e in an.a.inline()]
            b_n = [np.broadcast_to(np.asarray(sp.lambdify(xargs, e, modules="numpy", dummify=True)(*x.T), float), (N,))
                   for e in an.b.inline()]
            pred = np.column_stack([a_n[i] + sum(b_n[i * m + j] * u[:, j] for j in range(m))
                                    for i in range(m)])
        else:
            B0 = np.array(an.ude_form.b0, float)
            cols_pred = []
            o = 0
            for i, lam in enumerate(lams):
                lin = sum(float(c) * ybar[o + k] for k, c in enumerate(an.ude_form.a_bar[i]))
                cols_pred.append(lin + u @ B0[i])
                o += lam
            pred = np.column_stack(cols_pred)
        dact = ydl - pred
    rates, rate_est = [], []
    o = 0
    for i, lam in enumerate(lams):
        rates.append(ybar[o + 1] if lam > 1 else None)
        src = structures.of(d).rate_source(d, i)
        rate_est.append(None if src is None else (s[:, src[1]] if src[0] == "state" else meas[:, src[1]]))
        o += lam
    return {"index": idx, "parameters": params, "t": t, "y": y, "r": r, "u": u, "d_hat": dh,
            "d": dact, "rates": rates, "rate_estimates": rate_est, "completed": N,
            "diverged": bool(raw["diverged"][0]), "sim_verdict": records[idx]["sim_verdict"],
            "structure": d.structure, "knobs": knobs}

