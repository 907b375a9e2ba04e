"""Instructions per call on the emulated boards: generated wing-rock library against the hand-written baseline.

Both libraries replay the same sequence on each board: the measurements and
references of a host closed-loop run of the wing-rock plant file (double
library in the loop), 1000 samples, with the fault samples appended
(``ude_design.target.timing.fault_records``: a NaN measurement and, under the
restart rule, a burst of absurd measurements and the recovery from it). Each is built
with the same flags and PIL program and counted the same way (SysTick under
QEMU -icount, ``ude_design.target.timing.count_library``). Prints a table and
writes JSON (default benchmarks/results/target_timing.json).

Goal: the generated ``step`` costs at most 1.1 times the instructions of the
hand-written one (maximum over the replay, fault path included).

    python benchmarks/target_timing.py [--boards mps2-an386,...] [--opts=-Os,-O2] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ude_design.jsonout import dumps  # noqa: E402
from ude_design.codegen.export import generate_library, write_library  # noqa: E402
from ude_design.model.plantfile import load_plant_file  # noqa: E402
from ude_design.pipeline import design_of  # noqa: E402
from ude_design.resources import baseline_dir  # noqa: E402
from ude_design.sim.scenario import scenario_from_table, with_duration  # noqa: E402
from ude_design.sim.simulate import simulate  # noqa: E402
from ude_design.target.boards import board_names, get_board  # noqa: E402
from ude_design.target.timing import count_library, fault_records, restart_at  # noqa: E402

#: The "benchmark" key of the result (docs/schemas/benchmark.schema.json).
BENCHMARK = Path(__file__).stem

GOAL = 1.1
SAMPLES = 1000


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boards", default=",".join(board_names()))
    ap.add_argument("--opts", default="-Os,-O2")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "target_timing.json"))
    args = ap.parse_args()
    pf = load_plant_file("wing-rock")
    d = design_of(pf)
    sc = scenario_from_table(pf.simulation, pf.plant)
    host = simulate(d, with_duration(sc, SAMPLES * d.sample_time), precision="double")
    n = host.completed
    rows = []
    with tempfile.TemporaryDirectory(prefix="ude_bench_") as tmp:
        for board in args.boards.split(","):
            b = get_board(board)
            lib = Path(tmp) / b.precision
            if not lib.is_dir():
                write_library(generate_library(d, b.precision), lib)
            # the same samples for both: the generated library's fault sequence
            f_meas, f_ref = fault_records(host.meas[:n], host.ref[:n], restart=restart_at(lib, d.name),
                                          precision=b.precision)
            meas, ref = np.vstack([host.meas[:n], f_meas]), np.vstack([host.ref[:n], f_ref])
            extra = ("-DWING_ROCK_HAND_DOUBLE",) if b.precision == "double" else ()
            for opt in args.opts.split(","):
                kw = dict(nu=1, ny=1, board=b, precision=b.precision, opt=opt)
                gen = count_library(lib, d.name, host.meas[0], meas, ref, **kw)
                hand = count_library(baseline_dir(), "wing_rock_hand", host.meas[0], meas, ref,
                                     extra_cflags=extra, **kw)
                row = {"board": b.name, "core": b.core, "precision": b.precision, "opt": opt}
                for label, c in (("generated", gen), ("hand", hand)):
                    for fn in ("step", "output", "update"):
                        a = getattr(c, fn)
                        row[f"{label}_{fn}_mean"] = float(np.mean(a[:n]))
                        row[f"{label}_{fn}_max"] = int(np.max(a))
                row["ratio_step_max"] = row["generated_step_max"] / row["hand_step_max"]
                row["goal_met"] = bool(row["ratio_step_max"] <= GOAL)
                rows.append(row)
    print(f"wing-rock, {n} samples + {len(meas) - n} fault samples; instructions per call (mean / max)")
    print(f"{'board':<11} {'precision':<9} {'opt':<4} {'generated step':>15} {'hand step':>11} "
          f"{'gen output':>11} {'gen update':>11} {'ratio max':>9}  goal <= {GOAL}")
    for r in rows:
        print(f"{r['board']:<11} {r['precision']:<9} {r['opt']:<4} "
              f"{r['generated_step_mean']:>8.0f} / {r['generated_step_max']:<4} "
              f"{r['hand_step_mean']:>5.0f} / {r['hand_step_max']:<4} "
              f"{r['generated_output_max']:>11} {r['generated_update_max']:>11} "
              f"{r['ratio_step_max']:>9.3f}  {'met' if r['goal_met'] else 'NOT met'}")
    result = {"plant": "wing-rock", "samples": int(n), "fault_samples": int(len(meas) - n),
              "goal": f"ratio <= {GOAL}",
              "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(dumps("benchmark", {"benchmark": BENCHMARK, **result}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
