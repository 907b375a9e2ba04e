"""``ude-design tune``: its time on wing-rock, the goals of its issue, and plants beyond the paper.

* **wing-rock** (the paper's case, goal ``tracking``, the noise gain held at the paper
  design's sampled noise gain): wall clock and CPU time of ``tune`` (the CPU time of
  this process and of its compiler children: on a shared machine the wall clock grows
  with the load average, which is recorded); whether the result meets every default
  check on the sampled loop, its Fig. 4 tracking (max |e| after 2 s; goal <= 0.018
  rad), and the rows of the issue's table recomputed with the tool's own numbers
  (sampled and continuous margins, sampled noise gain, Fig. 4 tracking), each with
  whether it dominates the result (at least as good on the sampled gain and phase
  margins, the noise gain and the tracking, better on one);
* **beyond the paper**: ``tune`` on examples whose default design is not PASS
  (dc_motor, maglev, arm_friction, two_link_arm by default): the linear verdict before
  and after, whether every constraint holds, else what binds and by how much.

Prints a summary and writes JSON (default benchmarks/results/tune_goals.json)::

    python benchmarks/tune_goals.py [--plants dc_motor maglev ...] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import time
import warnings
from dataclasses import replace
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

#: The issue's table: the implemented estimator of each row.
ROWS = [("paper (observer -100 x2, tau 0.01)", None),
        ("-100 x3 (the remedy)", [-100.0] * 3),
        ("-150 x3", [-150.0] * 3),
        ("-250 x3", [-250.0] * 3),
        ("-400 x3", [-400.0] * 3)]


def _cpu() -> float:
    a = resource.getrusage(resource.RUSAGE_SELF)
    b = resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def _fig4(pf, evaluator, table) -> float:
    from ude_design.sim.metrics import case_metrics
    from ude_design.sim.scenario import cases_from_table
    from ude_design.sim.simulate import Simulator
    sc = next(c for c in cases_from_table(pf.simulation, pf.plant) if c.name == "fig4_tracking")
    d = evaluator.design(table)
    res = Simulator(d, sc.plant).run(sc, with_d=False)
    return case_metrics(res, sc.name, d.plant.name)["max_abs_error_after_transient"]


def _row(pf, evaluator, table) -> dict:
    from ude_design.design import stability as S
    d = evaluator.design(table)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        st = S.analyze_stability(d)
    ctrl, plant = st.matrices["controller_nominal"], st.matrices["plant_nominal"]
    sm = S._margins_sampled(ctrl, plant, d.sample_time, d.discretization)
    cm = S._margins(ctrl, plant)
    return {"sampled_gain_db": sm["gain_db"], "sampled_phase_deg": sm["phase_deg"],
            "continuous_gain_db": cm["gain_db"], "continuous_phase_deg": cm["phase_deg"],
            "noise_gain_sampled": sm["noise_gain"], "noise_gain_continuous": cm["noise_gain"],
            "fig4_tracking": _fig4(pf, evaluator, table)}


def _dominates(row: dict, res: dict) -> bool:
    """``row`` at least as good as ``res`` on every measure and better on one."""
    def inf(v):
        return math.inf if v is None else abs(v)
    pairs = [(inf(row["sampled_gain_db"]), inf(res["sampled_gain_db"]), +1),
             (inf(row["sampled_phase_deg"]), inf(res["sampled_phase_deg"]), +1),
             (row["noise_gain_sampled"], res["noise_gain_sampled"], -1),
             (row["fig4_tracking"], res["fig4_tracking"], -1)]
    ge = all((a >= b) if s > 0 else (a <= b) for a, b, s in pairs)
    gt = any((a > b) if s > 0 else (a < b) for a, b, s in pairs)
    return ge and gt


def wing_rock() -> dict:
    from ude_design.design.load import analysis_of
    from ude_design.model.plantfile import load_plant_file, thaw
    from ude_design.tune import tune
    from ude_design.tune.evaluator import Evaluator
    load = os.getloadavg()
    t0, c0 = time.monotonic(), _cpu()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = tune("wing-rock", goal="tracking")
    wall, cpu = time.monotonic() - t0, _cpu() - c0
    pf = load_plant_file("wing-rock")
    ev = Evaluator(pf, analysis_of(pf), robustness=False)
    base = thaw(pf.design)
    rows = []
    for name, poles in ROWS:
        t = dict(base)
        if poles is not None:
            t["observer"] = {"implemented_poles": poles}
            t["ude"] = {k: v for k, v in base["ude"].items() if k != "tau"}
        rows.append({"row": name, **_row(pf, ev, t)})
    tuned = {"row": "tune", **_row(pf, ev, res.design)}
    for r in rows:
        r["dominates_the_result"] = _dominates(r, tuned)
    return {"plant": "wing_rock", "seconds_wall": wall, "seconds_cpu": cpu,
            "load_average_at_start": list(load), "evaluations": res.evaluations,
            "simulations": res.simulations, "design": res.design, "feasible": res.feasible,
            "binding": list(res.binding),
            "sampled_checks_met": not {k for k in res.after["violations"]
                                       if not k.startswith("robustness")},
            "noise_gain_max": res.noise_gain_max, "tuned": tuned, "rows": rows,
            "fig4_goal_met": tuned["fig4_tracking"] <= 0.018,
            "dominated_by_a_row": any(r["dominates_the_result"] for r in rows)}


def beyond(plants) -> list:
    from ude_design.tune import tune
    out = []
    for name in plants:
        t0, c0 = time.monotonic(), _cpu()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = tune(str(ROOT / "examples" / f"{name}.toml"))
        out.append({"plant": name, "seconds_wall": time.monotonic() - t0,
                    "seconds_cpu": _cpu() - c0, "before": res.before["linear_verdict"],
                    "after": res.after["linear_verdict"], "feasible": res.feasible,
                    "binding": list(res.binding), "design": res.design,
                    "noise_gain": [res.before["noise_gain"], res.after["noise_gain"]],
                    "tracking": [res.before["tracking"], res.after["tracking"]],
                    "sampled_margins": [res.before["margins"], res.after["margins"]],
                    "notes": list(res.notes)})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plants", nargs="*", default=["dc_motor", "maglev", "arm_friction",
                                                     "two_link_arm"])
    ap.add_argument("--out", default=str(HERE / "results" / "tune_goals.json"))
    args = ap.parse_args(argv)
    wr = wing_rock()
    print(f"wing-rock: {wr['seconds_wall']:.1f} s wall, {wr['seconds_cpu']:.1f} s CPU (load "
          f"{wr['load_average_at_start'][0]:.1f}); {wr['evaluations']} candidates, "
          f"{wr['simulations']} simulations")
    t = wr["tuned"]
    print(f"  tuned: sampled {t['sampled_gain_db']:.3g} dB / {t['sampled_phase_deg']:.3g} deg, "
          f"noise gain {t['noise_gain_sampled']:.4g} (limit {wr['noise_gain_max']:.4g}), Fig. 4 "
          f"{t['fig4_tracking']:.4g} rad; sampled checks met: {wr['sampled_checks_met']}")
    for r in wr["rows"]:
        print(f"  {r['row']:<36} sampled {r['sampled_gain_db']:.3g} dB / "
              f"{r['sampled_phase_deg']:.3g} deg (continuous {r['continuous_gain_db']:.3g} dB / "
              f"{r['continuous_phase_deg']:.3g} deg), noise {r['noise_gain_sampled']:.4g}, "
              f"Fig. 4 {r['fig4_tracking']:.4g}; dominates: {r['dominates_the_result']}")
    others = beyond(args.plants)
    for o in others:
        print(f"{o['plant']}: {o['before']} -> {o['after']}, constraints "
              f"{'met' if o['feasible'] else 'not met: ' + '; '.join(o['binding'])} "
              f"({o['seconds_cpu']:.1f} s CPU)")
    from ude_design.jsonout import dumps
    def finite(v):      # a diverged case's tracking (inf) is written as null
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: finite(x) for k, x in v.items()}
        if isinstance(v, list):
            return [finite(x) for x in v]
        return v
    body = finite(json.loads(json.dumps({"wing_rock": wr, "beyond_the_paper": others}, default=float)))
    Path(args.out).write_text(dumps("benchmark", {"benchmark": "tune_goals", **body}))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
