"""Closed-loop throughput: generated C in the loop against python-control.

A 10 s simulation at 1 kHz of wing-rock (true plant, eq. 55), RK4 with 4 plant
substeps per sample, with the controller:

* ``c_harness``: the generated C library stepped inside the generated C harness
  (:class:`ude_design.sim.simulate.Simulator`; the one-off build is not timed);
* ``python_control``: the same loop as one discrete-time python-control
  ``NonlinearIOSystem`` (dt = the sample time; :func:`ude_design.sim.interop.closed_loop_iosystem`)
  run with ``input_output_response``; the update integrates the plant with the same RK4
  substeps and applies the Python reference controller.

Both are timed side by side in one run; prints the ratio (goal >= 100) and
writes JSON (default benchmarks/results/closed_loop_speed.json).

    python benchmarks/closed_loop_speed.py [--duration 10] [--repeat 3] [--out FILE]
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import control
import numpy as np

from ude_design.jsonout import dumps
from ude_design.sim.interop import closed_loop_iosystem, initial_state
from ude_design.pipeline import load_design
from ude_design.sim.scenario import scenario_from_table, with_duration
from ude_design.sim.simulate import Simulator

#: The "benchmark" key of the result (docs/schemas/benchmark.schema.json).
BENCHMARK = Path(__file__).stem

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "closed_loop_speed.json"))
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    pf, d, _ = load_design("wing-rock")
    sc = with_duration(scenario_from_table(pf.simulation, pf.plant), args.duration)
    sim = Simulator(d, sc.plant)  # build once (not timed)
    sys_ = closed_loop_iosystem(d, which=sc.plant, substeps=sc.substeps)
    N = int(round(args.duration / d.sample_time))
    t = np.arange(N) * d.sample_time
    ref = np.zeros((len(sys_.input_labels), N))
    off = 0
    for i, lam in enumerate(d.analysis.relative_degree):
        ref[off:off + lam + 1] = sc.references[i].values(t, lam)
        off += lam + 1
    z0 = initial_state(d, sc.initial_state, sc.plant)
    c_times, pc_times = [], []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = sim.run(sc, with_d=False)
        c_times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        resp = control.input_output_response(sys_, t, ref, z0)
        pc_times.append(time.perf_counter() - t0)
    y_pc = np.asarray(resp.outputs)[0]
    agree = float(np.max(np.abs(y_pc - res.y[:, 0])))
    result = {
        "duration_s": args.duration, "samples": N, "substeps": sc.substeps,
        "c_harness_s_min": min(c_times), "python_control_s_min": min(pc_times),
        "ratio": min(pc_times) / min(c_times), "goal": "ratio >= 100",
        "max_abs_y_difference": agree,
        "note": "both timings exclude building; the C side includes reference generation and "
                "the ctypes call, not the evaluation of the actual d for plots",
    }
    print(f"{'loop':<18} {'seconds (min of %d)' % args.repeat:>22}")
    print(f"{'C harness':<18} {result['c_harness_s_min']:22.4f}")
    print(f"{'python-control':<18} {result['python_control_s_min']:22.4f}")
    print(f"ratio python-control / C: {result['ratio']:.1f} (goal >= 100); "
          f"max |y_pc - y_C| = {agree:.2e} rad")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(dumps("benchmark", {"benchmark": BENCHMARK, **result}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
