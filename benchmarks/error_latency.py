"""Benchmark: how long a user's mistake takes to be refused.

The error rule (docs/errors.md) asks for one line ``error: ...`` and exit code 2;
the tests check the rule, never the time (a test reads no clock: timings belong
here). This script times, in this process after a warm-up (SymPy and CasADi
imported, one design made), a few refusals that must not compute what they refuse:

1. huge exact powers in a plant expression (``10**10**8``, ...): the parser refuses
   them without evaluating them; goal well under 1 s each;
2. plant files the rule refuses (``ude-design design FILE``): a relative degree 50
   chain (beyond double precision), a non-affine input, invalid TOML; goal under 5 s.

Each is reported as the median of ``--repeat`` runs, in wall-clock and CPU seconds
(on a loaded machine the wall clock is dominated by waiting for a core: compare CPU
times, or ratios measured side by side). Benchmarks are not tests: this file is never
collected by pytest.

Usage::

    python benchmarks/error_latency.py [--repeat 3] [--out FILE]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "error_latency.json"
POWERS = ["10**10**8", "10**-10**8", "(3/2)**(10**9)", "7**(10**8/3)"]


def chain_text(n: int) -> str:
    states = [f"x{i}" for i in range(1, n + 1)]
    dyn = "\n".join(f'{s} = "{states[i + 1]}"' for i, s in enumerate(states[:-1]))
    return (f'name = "chain{n}"\n[plant]\nstates = {json.dumps(states)}\ninputs = ["u"]\n'
            f'outputs = ["x1"]\n[plant.dynamics]\n{dyn}\n{states[-1]} = "u"\n')


def plant_cases() -> dict:
    wing = (ROOT / "examples" / "wing_rock.toml").read_text()
    return {
        "chain_50_conditioning": chain_text(50),
        "not_affine": wing.replace('c6*u"', 'c6*sin(u)"'),
        "invalid_toml": "name = \n",
    }


def timed(fn, repeat: int) -> dict:
    wall, cpu = [], []
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return {"wall_s": statistics.median(wall), "cpu_s": statistics.median(cpu), "result": out}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)

    import sympy

    from ude_design.cli import main as cli_main
    from ude_design.errors import UdeDesignError
    from ude_design.model.expressions import parse_expression
    from ude_design.pipeline import load_design

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        load_design("wing-rock")                      # the warm-up

    def refuse_power(text):
        try:
            parse_expression(text, "x", {"x": sympy.Symbol("x")})
        except UdeDesignError as e:
            return str(e).splitlines()[0]
        return "accepted"

    rows = []
    for text in POWERS:
        r = timed(lambda: refuse_power(text), args.repeat)
        rows.append({"kind": "expression", "case": text, **r})
    with tempfile.TemporaryDirectory() as tmp:
        for name, body in plant_cases().items():
            path = Path(tmp) / f"{name}.toml"
            path.write_text(body)

            def run_cli():
                err = io.StringIO()
                with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()), \
                        warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    rc = cli_main(["design", str(path)])
                return f"exit {rc}: {err.getvalue().strip()[:70]}"
            r = timed(run_cli, args.repeat)
            rows.append({"kind": "plant file", "case": name, **r})

    print(f"{'kind':<11} {'case':<24} {'wall s':>8} {'cpu s':>8}  answer")
    for r in rows:
        print(f"{r['kind']:<11} {r['case']:<24} {r['wall_s']:8.3f} {r['cpu_s']:8.3f}  {r['result'][:60]}")
    result = {"benchmark": "error_latency", "repeat": args.repeat, "python": sys.version.split()[0],
              "machine": platform.machine(), "cpus": os.cpu_count(), "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from ude_design.jsonout import dumps      # light (json only); after the measurements
    args.out.write_text(dumps("benchmark", result))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
