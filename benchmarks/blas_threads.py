"""BLAS threads on the small matrices of the analysis: one thread against the default.

Runs the same work (``scipy.linalg.expm`` of a 9 x 9 matrix, the size of a sampled
wing-rock loop, and the stability analysis of wing-rock) in two child processes side
by side, one with ``OPENBLAS_NUM_THREADS=1`` (what the command line sets) and one with
the library's default, and prints the ratio. Writes benchmarks/results/blas_threads.json.

    python benchmarks/blas_threads.py
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from ude_design.jsonout import dumps

CHILD = r'''
import time, warnings, json
import numpy as np, scipy.linalg
A = np.random.default_rng(0).normal(size=(9, 9))
t = time.perf_counter()
for _ in range(300):
    scipy.linalg.expm(A)
expm_ms = (time.perf_counter() - t) / 300 * 1e3
warnings.simplefilter("ignore")
from ude_design.design.load import load_design
from ude_design.design.stability import analyze_stability
_, d, _ = load_design("wing-rock")
t = time.perf_counter()
analyze_stability(d)
print(json.dumps({"expm_ms": expm_ms, "stability_s": time.perf_counter() - t}))
'''


def run(threads: str | None) -> dict:
    env = dict(os.environ)
    for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.pop(v, None)
        if threads is not None:
            env[v] = threads
    out = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    one, default = run("1"), run(None)
    rows = {"one thread": one, "default threads": default}
    print(f"{'BLAS':<16}{'expm 9x9 (ms)':>16}{'wing-rock stability (s)':>26}")
    for k, r in rows.items():
        print(f"{k:<16}{r['expm_ms']:>16.4f}{r['stability_s']:>26.3f}")
    ratio = {"expm": default["expm_ms"] / one["expm_ms"],
             "stability": default["stability_s"] / one["stability_s"]}
    print(f"default / one thread: expm {ratio['expm']:.1f}x, stability {ratio['stability']:.2f}x "
          f"(load average {os.getloadavg()[0]:.2f})")
    res = Path(__file__).resolve().parent / "results"
    res.mkdir(exist_ok=True)
    (res / "blas_threads.json").write_text(dumps("benchmark", {
        "benchmark": Path(__file__).stem, "cpus": os.cpu_count(),
        "load_average": list(os.getloadavg()), "rows": rows, "ratio": ratio}))


if __name__ == "__main__":
    main()
