"""Robustness campaign throughput: batched C simulations, linear verdicts, design points.

The campaign of wing-rock's tracking case (Fig. 4: 10 s at 1 kHz, RK4 with 4
substeps, eq. 55's time-varying true plant) with Monte Carlo draws of c2, c3 and
b_ratio, the generated C controller in the loop:

* ``sims_per_second`` with 1 and with 2 local worker processes (wall clock of the
  simulation phase of ``run_campaign``; the goal is 500/s on 2 cores) and the
  speed-up from 1 to 2 workers (goal 1.7x);
* ``harness_sims_per_cpu_second``: one batch in this process, CPU time (what one
  core does, less sensitive to other load on the machine), and
  ``two_worker_sims_per_worker_cpu_second``: the 2-worker run's samples over the CPU
  time its worker processes used;
* ``linear_verdicts_per_second``: the batched linear verdicts (goal 1e4/s), and
  ``loop_verdict_per_second``: ude_design.design.stability.loop_verdict called per
  sample, for comparison;
* ``design_points_per_second``: a 3 x 3 grid over observer_bandwidth x tau (a design,
  a library and a compile per point), with 2 workers.

Prints a table and writes JSON (default benchmarks/results/robustness_speed.json).
The machine's load average is recorded: on a shared machine the wall-clock rates
fall with it.

    python benchmarks/robustness_speed.py [--samples 2000] [--out FILE]
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from ude_design.jsonout import dumps
from ude_design.design.stability import ControllerFunctions, loop_verdict
from ude_design.model.plantfile import resolve_plant_source
from ude_design.sim.robustness.campaign import prepare_campaign, run_campaign
from ude_design.sim.robustness.draws import sample_values

#: The "benchmark" key of the result (docs/schemas/benchmark.schema.json).
BENCHMARK = Path(__file__).stem

ROOT = Path(__file__).resolve().parents[1]

MC = """
[robustness]
seed = 1
samples = {samples}
case = "main"
[robustness.parameters]
c2 = {{ min = -30.0, max = -17.0 }}
c3 = {{ min = 0.5, max = 1.5 }}
b_ratio = {{ min = 0.5, max = 1.5 }}
"""

MAP = """
[robustness]
case = "fig2_nominal"
[robustness.grid]
observer_bandwidth = { min = 50.0, max = 200.0, points = 3, scale = "log" }
tau = { min = 0.005, max = 0.02, points = 3, scale = "log" }
"""


def _plant_text() -> str:
    text = resolve_plant_source("wing-rock").read_text()
    return text[:text.index("[robustness]")] if "[robustness]" in text else text


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "robustness_speed.json"))
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="ude_rb_bench_") as tmp:
        tmp = Path(tmp)
        mc = tmp / "wr_mc.toml"
        mc.write_text(_plant_text() + MC.format(samples=args.samples))
        prep = prepare_campaign(str(mc))
        # one batch in this process, CPU time
        spec = prep.spec
        idx = np.arange(128)
        vals = sample_values(spec, idx)
        prep.base.simulate(idx[:8], {k: v[:8] for k, v in vals.items()})   # warm up
        c0 = time.process_time()
        prep.base.simulate(idx, vals)
        cpu = time.process_time() - c0
        # linear verdicts
        vals_l = sample_values(spec, np.arange(20000))
        prep.base.linear_verdicts({k: v[:256] for k, v in vals_l.items()}, 256)
        t0 = time.perf_counter()
        prep.base.linear_verdicts(vals_l, 20000)
        lin_rate = 20000 / (time.perf_counter() - t0)
        d = prep.base.design
        fns = ControllerFunctions(d)
        S1 = float(prep.base.S1[0, 0])
        t0 = time.perf_counter()
        for i in range(30):
            loop_verdict(d, values={"c2": vals_l["c2"][i], "c3": vals_l["c3"][i]},
                         input_scale=vals_l["b_ratio"][i] * S1, ctrl_fns=fns)
        lv_rate = 30 / (time.perf_counter() - t0)
        rates = {}
        cpu_rates = {}
        for w in (1, 2):
            ch0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            p0 = time.process_time()
            r = run_campaign(str(mc), tmp / f"o{w}", workers=w, prepared=prep)
            ch1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            rates[w] = r.summary["sims_per_second"]
            worker_cpu = (ch1.ru_utime + ch1.ru_stime) - (ch0.ru_utime + ch0.ru_stime)
            cpu_rates[w] = {"worker_cpu_s": worker_cpu, "parent_cpu_s": time.process_time() - p0}
        dm = tmp / "wr_map.toml"
        dm.write_text(_plant_text() + MAP)
        r = run_campaign(str(dm), tmp / "map", workers=2)
        dp_rate = r.summary["design_points_per_second"]
    result = {
        "samples": args.samples, "duration_s": 10.0, "sample_time_s": 0.001, "substeps": 4,
        "sims_per_second_1_worker": rates[1], "sims_per_second_2_workers": rates[2],
        "speedup_1_to_2": rates[2] / rates[1],
        "harness_sims_per_cpu_second": 128 / cpu,
        "two_worker_run_cpu_seconds": cpu_rates[2],
        "two_worker_sims_per_worker_cpu_second": (args.samples / cpu_rates[2]["worker_cpu_s"]
                                                  if cpu_rates[2]["worker_cpu_s"] > 0 else None),
        "linear_verdicts_per_second": lin_rate, "loop_verdict_per_second": lv_rate,
        "design_points_per_second_2_workers": dp_rate,
        "goals": {"sims_per_second_2_workers": 500, "speedup_1_to_2": 1.7,
                  "linear_verdicts_per_second": 1e4},
        "load_average_before": list(load0), "load_average_after": list(os.getloadavg()),
        "cores": os.cpu_count(),
    }
    print(f"{'quantity':<44} {'measured':>12} {'goal':>10}")
    print(f"{'10 s wing-rock sims/s, 1 worker':<44} {rates[1]:12.1f}")
    print(f"{'10 s wing-rock sims/s, 2 workers':<44} {rates[2]:12.1f} {500:>10}")
    print(f"{'speed-up 1 -> 2 workers':<44} {rates[2] / rates[1]:12.2f} {1.7:>10}")
    print(f"{'harness sims per CPU second (one core)':<44} {128 / cpu:12.1f}")
    wc = cpu_rates[2]["worker_cpu_s"]
    if wc > 0:
        print(f"{'2-worker run: sims per worker CPU second':<44} {args.samples / wc:12.1f}")
    print(f"{'linear verdicts/s (batched)':<44} {lin_rate:12.0f} {10000:>10}")
    print(f"{'loop_verdict calls/s (one at a time)':<44} {lv_rate:12.1f}")
    print(f"{'design points/s (3 x 3 knob grid, 2 workers)':<44} {dp_rate:12.2f}")
    print(f"load average before {load0[0]:.2f}, after {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(dumps("benchmark", {"benchmark": BENCHMARK, **result}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
