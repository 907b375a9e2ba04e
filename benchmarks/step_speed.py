"""Host time per `step`: generated wing-rock library against the hand-written baseline.

Both libraries are built in double precision with the same flags (-O2, strict
warnings), each in its own translation unit, and timed side by side in one
process, alternating rounds so that machine noise hits both alike. Prints a
table and writes JSON (default benchmarks/results/step_speed.json).

    python benchmarks/step_speed.py [--rounds 15] [--steps 2000000] [--out FILE]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
         "-Wconversion", "-Wshadow", "-O2"]

DRIVER = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "wing_rock.h"
#include "wing_rock_hand.h"

static double now(void) {
    struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int main(int argc, char **argv) {
    long n = argc > 1 ? atol(argv[1]) : 1000000L;
    int rounds = argc > 2 ? atoi(argv[2]) : 10;
    int r;
    double sink = 0.0;
    for (r = 0; r < rounds; ++r) {
        long k;
        double t0, t1, t2;
        wing_rock_state a; wing_rock_hand_state b;
        double m[1] = {0.1}, ref[3] = {0.0, 0.0, 0.0}, u[1], d[1];
        wing_rock_init(&a, m);
        wing_rock_hand_init(&b, m);
        t0 = now();
        for (k = 0; k < n; ++k) {
            m[0] = 0.1 + 1e-9 * (double)(k & 1023);
            wing_rock_step(&a, m, ref, u, d);
            sink += u[0];
        }
        t1 = now();
        for (k = 0; k < n; ++k) {
            m[0] = 0.1 + 1e-9 * (double)(k & 1023);
            wing_rock_hand_step(&b, m, ref, u, d);
            sink += u[0];
        }
        t2 = now();
        printf("%.6e %.6e\n", (t1 - t0) / (double)n, (t2 - t1) / (double)n);
    }
    fprintf(stderr, "%g\n", sink);
    return 0;
}
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--steps", type=int, default=2_000_000)
    ap.add_argument("--library", default=str(ROOT / "generated" / "wing_rock" / "double"))
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "step_speed.json"))
    args = ap.parse_args()
    lib = Path(args.library)
    base = ROOT / "benchmarks" / "baseline"
    with tempfile.TemporaryDirectory() as tmp:
        drv = Path(tmp) / "driver.c"
        drv.write_text(DRIVER)
        exe = Path(tmp) / "bench"
        objs = []
        for src, extra in ((lib / "wing_rock.c", []), (base / "wing_rock_hand.c", ["-DWING_ROCK_HAND_DOUBLE"])):
            obj = Path(tmp) / (src.stem + ".o")
            subprocess.run(["gcc", *FLAGS, *extra, "-I", str(lib), "-I", str(base), "-c", str(src),
                            "-o", str(obj)], check=True)
            objs.append(str(obj))
        subprocess.run(["gcc", "-std=c99", "-O2", "-DWING_ROCK_HAND_DOUBLE", "-I", str(lib), "-I",
                        str(base), str(drv), *objs, "-o", str(exe), "-lm"], check=True)
        out = subprocess.run([str(exe), str(args.steps), str(args.rounds)], capture_output=True,
                             text=True, check=True).stdout
    rows = [tuple(float(v) for v in line.split()) for line in out.strip().splitlines()]
    gen = [r[0] for r in rows]
    hand = [r[1] for r in rows]
    ratios = [g / h for g, h in rows]
    result = {
        "generated_ns_per_step_median": statistics.median(gen) * 1e9,
        "hand_ns_per_step_median": statistics.median(hand) * 1e9,
        "ratio_median": statistics.median(ratios),
        "ratio_min": min(ratios),
        "rounds": len(rows),
        "steps_per_round": args.steps,
        "goal": "ratio <= 1.1",
    }
    print(f"{'library':<22} {'ns/step (median)':>18}")
    print(f"{'generated (double)':<22} {result['generated_ns_per_step_median']:18.2f}")
    print(f"{'hand-written (double)':<22} {result['hand_ns_per_step_median']:18.2f}")
    print(f"ratio generated/hand: median {result['ratio_median']:.3f}, min {result['ratio_min']:.3f} "
          f"over {len(rows)} rounds (goal <= 1.1)")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    from ude_design.jsonout import dumps
    Path(args.out).write_text(dumps("benchmark", {"benchmark": Path(__file__).stem, **result}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
