"""The search of ``ude-design tune``: a coarse grid, then a compass search (``docs/tune.md``).

1. **Grid**, per combination of the categorical knobs: every continuous knob on
   :data:`GRID_POINTS` points of its range (a MIMO design's channels share the grid
   coordinate), judged by the linear constraints only.
2. **Simulation** of up to :data:`SIMULATED_FROM_GRID` of the grid's feasible
   points: spread evenly over their noise gains (the extremes included); for the
   ``tracking`` goal half of them are the noisiest (a faster estimator tracks
   better), for ``noise`` the quietest. Tracking is what costs (a C build per design).
3. **Compass search** from the best simulated point by the goal: each continuous
   knob (every channel on its own) moved by ``+-h`` in its unit coordinate, the
   first improvement taken, ``h`` halved when none improves, until ``h`` is below
   :data:`MIN_STEP` or :data:`MAX_REFINE` candidates were judged. When no candidate
   is feasible yet, the same search minimises the summed shortfall
   (:meth:`~ude_design.tune.evaluator.Evaluation.badness`) from the least bad
   candidate, for up to :data:`MAX_REFINE_INFEASIBLE` candidates per continuous knob
   (at least :data:`MAX_REFINE_INFEASIBLE_MIN`: a poll of ``n`` knobs costs up to
   ``2 n`` candidates, and a MIMO design whose channels must part from the shared
   grid needs several), and turns to the goal once a feasible one appears, for at
   most :data:`MAX_REFINE` more.

The front is every simulated feasible candidate that no other beats on both
tracking and noise gain (:func:`pareto_front`).
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["SearchResult", "search", "pareto_front", "GRID_POINTS"]

#: Grid points of a log knob and of a linear one (damping, spread).
GRID_POINTS = {"log": 5, "linear": 3}
SIMULATED_FROM_GRID = 10
MAX_REFINE = 16
MAX_REFINE_INFEASIBLE = 16          # per continuous knob
MAX_REFINE_INFEASIBLE_MIN = 24
MIN_STEP = 1.0 / 32


@dataclass(frozen=True)
class SearchResult:
    evaluations: tuple          # every Evaluation judged, in order
    chosen: Any                 # the best feasible Evaluation, or the least bad one
    front: tuple                # the Pareto front (Evaluations)
    feasible: bool


def pareto_front(evals) -> list:
    """The simulated feasible candidates no other is at least as good as on tracking and
    noise gain and better on one (sorted by noise gain)."""
    pts = [e for e in evals if e.feasible and e.simulated and e.tracking is not None
           and math.isfinite(e.tracking)]
    out = []
    for e in pts:
        dominated = any((o.tracking <= e.tracking and o.noise_gain <= e.noise_gain)
                        and (o.tracking < e.tracking or o.noise_gain < e.noise_gain) for o in pts)
        if not dominated:
            out.append(e)
    seen, uniq = set(), []
    for e in sorted(out, key=lambda e: (e.noise_gain, e.tracking)):
        key = (e.noise_gain, e.tracking)
        if key not in seen:
            seen.add(key)
            uniq.append(e)
    return uniq


def _grid(space) -> list:
    """Unit-coordinate points of the shared grid (one coordinate per knob name)."""
    names = list(dict.fromkeys(k.name for k in space.continuous))
    scale = {k.name: k.scale for k in space.continuous}
    axes = [np.linspace(0.0, 1.0, GRID_POINTS[scale[n]]) for n in names]
    return names, [dict(zip(names, p)) for p in itertools.product(*axes)]


def _point(space, unit: dict, combo: dict) -> dict:
    """Knob values from unit coordinates (by label, or by name for every channel)."""
    out = dict(combo)
    for k in space.continuous:
        u = unit.get(k.label, unit.get(k.name))
        out[k.label] = k.start if u is None else k.from_unit(u)
    return out


def search(space, evaluator, goal: str, start, *, progress=None) -> SearchResult:
    """Grid, simulation and compass search of the module docstring.

    Parameters
    ----------
    space : KnobSpace
    evaluator : Evaluator
    goal : {"tracking", "noise", "balanced"}
    start : Evaluation
        The starting design, judged (the objective of ``balanced`` divides by it).
    progress : callable, optional
        ``progress(stage, done, total, best)`` after each candidate.
    """
    cache: dict = {json.dumps(start.table, sort_keys=True): start}

    def judge(point, simulate):
        table = space.table(point)
        key = json.dumps(table, sort_keys=True)
        e = cache.get(key)
        if e is None:
            e = cache[key] = evaluator.evaluate(point, table, simulate=simulate)
        elif simulate and not e.simulated and e.feasible:
            e = cache[key] = evaluator.add_tracking(e)
        return e

    def best_so_far():
        f = [e for e in cache.values() if e.feasible and e.simulated]
        return min(f, key=lambda e: e.objective(goal, start)) if f else None

    def tell(stage, done, total):
        if progress is not None:
            progress(stage, done, total, best_so_far())

    names, grid = _grid(space)
    combos = space.combos()
    total = len(grid) * len(combos)
    done = 0
    grid_evals = []
    for combo in combos:
        for u in grid:
            grid_evals.append(judge(_point(space, u, combo), simulate=False))
            done += 1
            tell("grid", done, total)
    # simulate a spread of the feasible grid points
    feas = sorted((e for e in grid_evals if e.feasible), key=lambda e: e.noise_gain)
    n = SIMULATED_FROM_GRID
    if goal == "noise":
        pick = feas[:n]
    elif len(feas) <= n:
        pick = feas
    else:
        # a faster estimator tracks better and costs noise: for the tracking goal half the
        # picks are the noisiest feasible points, the rest spread over the others
        top = feas[-(n // 2):] if goal == "tracking" else []
        rest = feas[:len(feas) - len(top)]
        k = n - len(top)
        idx = np.unique(np.round(np.linspace(0, len(rest) - 1, k)).astype(int))
        pick = [rest[i] for i in idx] + top
    for i, e in enumerate(pick):
        judge(e.point, simulate=True)
        tell("simulate", i + 1, len(pick))
    # compass search from the best: by the goal from a feasible point, else by the
    # shortfall (badness) from the least bad one until a feasible point turns up
    def score(e):
        if e.feasible and e.simulated:
            return e.objective(goal, start)
        return 1e300 if not e.designed else 1e200 * (1.0 + e.badness())
    pool = [e for e in cache.values() if e.designed]
    best = min(pool, key=score) if pool else None
    refined = 0
    feasible_found = best is not None and best.feasible
    limit = MAX_REFINE if feasible_found else \
        max(MAX_REFINE_INFEASIBLE_MIN, MAX_REFINE_INFEASIBLE * len(space.continuous))
    if best is not None and space.continuous:
        combo = {k.label: best.point.get(k.label, k.start) for k in space.categorical}
        unit = {k.label: k.to_unit(best.point.get(k.label, k.start)) for k in space.continuous}
        h = 0.5 / (GRID_POINTS["log"] - 1)
        f_best = score(best)
        while h >= MIN_STEP and refined < limit:
            improved = False
            for k in space.continuous:
                for sgn in (1.0, -1.0):
                    u = dict(unit)
                    u[k.label] = min(max(u[k.label] + sgn * h, 0.0), 1.0)
                    if u[k.label] == unit[k.label]:
                        continue
                    e = judge(_point(space, u, combo), simulate=True)
                    refined += 1
                    tell("refine", refined, limit)
                    f = score(e)
                    if not feasible_found and e.feasible and e.simulated:
                        # the first feasible point: the goal's search from here, as from a
                        # feasible grid point
                        feasible_found = True
                        limit = min(limit, refined + MAX_REFINE)
                    if f < f_best:
                        f_best, unit, improved = f, u, True
                        break
                    if refined >= limit:
                        break
                if improved or refined >= limit:
                    break
            if not improved:
                h /= 2.0
    chosen = best_so_far()
    feasible = chosen is not None
    if chosen is None:
        designed = [e for e in cache.values() if e.designed]
        chosen = min(designed, key=lambda e: e.badness()) if designed else start
    return SearchResult(evaluations=tuple(cache.values()), chosen=chosen,
                        front=tuple(pareto_front(cache.values())), feasible=feasible)
