"""Benchmark: the analysis stage on the chain plant of growing relative degree.

The chain plant (n states, relative degree n)::

    x_i' = x_{i+1} + sin(x_i) x_{i+1}**2     (i < n)
    x_n' = -x_1 x_n + (1 + x_1**2) u
    y    = x_1

Its Lie derivatives share most of their subexpressions; written out as trees
they grow roughly tenfold per order (see ``inline_ops``), while the programs of
:mod:`ude_design.model.program` grow far more slowly (``assignments``).

For each n the script times :func:`ude_design.model.analysis.analyze` and
``Analysis.to_dict()`` (the JSON of ``ude-design analyze --json``), keeps the
best of ``--repeat`` runs, prints a table and writes JSON
(``benchmarks/results/lie_chain.json`` unless ``--out`` says otherwise).

Note: for small n, ``b(x) = 0`` is handed to SymPy's solver in a subprocess,
which is given at most ``SOLVE_TIME_LIMIT`` seconds; that limit, not the Lie
derivatives, dominates the time there (column ``zero_set``).

Benchmarks are not tests: this file is never collected by pytest.

Usage::

    python benchmarks/lie_chain.py [--min-n 2] [--max-n 12] [--repeat 3] [--out FILE]
"""
from __future__ import annotations

import argparse
import platform
import sys
import time
import warnings
from pathlib import Path

import casadi
import sympy

from ude_design.jsonout import dumps
from ude_design.model.analysis import SOLVE_TIME_LIMIT, UdeDesignWarning, analyze
from ude_design.model.plant import make_plant

#: The "benchmark" key of the result (docs/schemas/benchmark.schema.json).
BENCHMARK = Path(__file__).stem

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "lie_chain.json"


def chain_plant(n: int):
    """The chain plant with ``n`` states (relative degree ``n``)."""
    if n < 2:
        raise ValueError("the chain plant needs n >= 2")
    states = [f"x{i}" for i in range(1, n + 1)]
    dynamics = {f"x{i}": f"x{i + 1} + sin(x{i})*x{i + 1}**2" for i in range(1, n)}
    dynamics[f"x{n}"] = f"-x1*x{n} + (1 + x1**2)*u"
    return make_plant(f"chain{n}", states=states, inputs=["u"], outputs=["x1"], dynamics=dynamics)


def measure(n: int, repeat: int) -> dict:
    plant = chain_plant(n)
    best_analyze = best_dict = float("inf")
    analysis = None
    for _ in range(repeat):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UdeDesignWarning)
            start = time.perf_counter()
            analysis = analyze(plant)
            mid = time.perf_counter()
        analysis.to_dict()
        end = time.perf_counter()
        best_analyze = min(best_analyze, mid - start)
        best_dict = min(best_dict, end - mid)
    if analysis.relative_degree != (n,):
        raise SystemExit(f"chain{n}: relative degree {analysis.relative_degree}, expected ({n},)")
    return {
        "n": n,
        "relative_degree": list(analysis.relative_degree),
        "analyze_s": best_analyze,
        "to_dict_s": best_dict,
        "total_s": best_analyze + best_dict,
        "assignments": len(analysis.a_symbolic.assignments),
        "inline_ops": analysis.a_symbolic.inline_size(),
        "zero_set_solved": analysis.b_zero_set.solved,
    }


def table(rows: list[dict]) -> str:
    head = (f"{'n':>3} {'analyze [s]':>12} {'to_dict [s]':>12} {'total [s]':>10} "
            f"{'assignments':>11} {'inline_ops':>14} {'zero_set':>9}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['n']:>3} {r['analyze_s']:>12.4f} {r['to_dict_s']:>12.4f} {r['total_s']:>10.4f} "
                     f"{r['assignments']:>11} {r['inline_ops']:>14} "
                     f"{'solved' if r['zero_set_solved'] else 'not':>9}")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--min-n", type=int, default=2)
    parser.add_argument("--max-n", type=int, default=12)
    parser.add_argument("--repeat", type=int, default=3, help="runs per n; the best is kept")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"JSON file (default {DEFAULT_OUT})")
    args = parser.parse_args(argv)
    if args.min_n < 2 or args.max_n < args.min_n or args.repeat < 1:
        parser.error("need 2 <= --min-n <= --max-n and --repeat >= 1")

    rows = []
    for n in range(args.min_n, args.max_n + 1):
        rows.append(measure(n, args.repeat))
        print(f"n = {n:2d}: {rows[-1]['total_s']:.4f} s", file=sys.stderr, flush=True)
    print(table(rows))

    result = {
        "benchmark": "lie_chain",
        "description": "analyze() and Analysis.to_dict() on the chain plant, best of `repeat` runs",
        "repeat": args.repeat,
        "solve_time_limit_s": SOLVE_TIME_LIMIT,
        "environment": {
            "python": platform.python_version(),
            "platform": platform.platform(),
            "sympy": sympy.__version__,
            "casadi": casadi.__version__,
        },
        "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(dumps("benchmark", {"benchmark": BENCHMARK, **result}), encoding="utf-8")
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
