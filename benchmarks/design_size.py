"""Benchmark: size. A 50-state plant through ``generate``; high relative degree refused at once.

1. ``big50``: 50 states of low relative degree (``y = x1``, relative degree 2) with 48
   stable internal states driven by ``x1``::

       x1' = x2
       x2' = -sin(x1) - 0.5 x2 + (2 + cos(x1)) u
       z_i' = -(1 + i/10) z_i + x1 + 0.1 sin(x1) z_i        (i = 1..48)

   Timed stage by stage in this process (load, analysis, design, C text, writing,
   compiling with the strict flags) and as a user runs it: ``ude-design generate``
   in a subprocess (imports included). Goal: at most 10 s.
2. The integrator chain ``x_i' = x_(i+1)``, ``x_n' = u``, ``y = x1`` (relative degree
   ``n``) with the default design: the time until ``design`` answers, and what it
   answers. From relative degree 12 on, the gains are beyond what double precision
   holds and the design is refused (docs/design.md, "Numeric limits"); the goal is an
   answer within 5 s at every size, never a hang.

Wall-clock and CPU times are both reported: on a loaded machine the wall clock of the
subprocess is dominated by waiting for a core. Benchmarks are not tests: this file is
never collected by pytest.

Usage::

    python benchmarks/design_size.py [--chains 4,8,10,12,16,24,32,50] [--out FILE]
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ude_design.jsonout import dumps  # noqa: E402
from ude_design.errors import UdeDesignError  # noqa: E402

#: The "benchmark" key of the result (docs/schemas/benchmark.schema.json).
BENCHMARK = Path(__file__).stem

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "design_size.json"


def big_plant_text(n: int = 50) -> str:
    """The plant file of item 1 (``n`` states, relative degree 2)."""
    states = ["x1", "x2"] + [f"z{i}" for i in range(1, n - 1)]
    dyn = {"x1": "x2", "x2": "-sin(x1) - 0.5*x2 + (2 + cos(x1))*u"}
    for i in range(1, n - 1):
        dyn[f"z{i}"] = f"-{1 + i / 10:g}*z{i} + x1 + 0.1*sin(x1)*z{i}"
    lines = [f'name = "big{n}"', "[plant]", "states = [" + ", ".join(f'"{s}"' for s in states) + "]",
             'inputs = ["u"]', 'outputs = ["x1"]', "[plant.dynamics]"]
    lines += [f'{k} = "{v}"' for k, v in dyn.items()]
    return "\n".join(lines) + "\n"


def chain_text(n: int) -> str:
    xs = [f"x{i}" for i in range(1, n + 1)]
    dyn = "\n".join(f'{a} = "{b}"' for a, b in zip(xs, xs[1:] + ["u"]))
    return (f'name = "chain{n}"\n[plant]\nstates = [' + ", ".join(f'"{x}"' for x in xs) + "]\n"
            'inputs = ["u"]\noutputs = ["x1"]\n[plant.dynamics]\n' + dyn + "\n")


class Clock:
    def __init__(self):
        self.rows = []

    def __call__(self, label, fn):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        self.rows.append({"stage": label, "wall_s": time.perf_counter() - w0,
                          "cpu_s": time.process_time() - c0})
        return out


def big_in_process(folder: Path) -> dict:
    from ude_design.codegen.clib import compile_shared
    from ude_design.codegen.export import generate_library, write_library
    from ude_design.design.load import analysis_of
    from ude_design.design.spec import DesignSpec, design
    from ude_design.model.plantfile import load_plant_file

    path = folder / "big50.toml"
    path.write_text(big_plant_text())
    clock = Clock()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pf = clock("load plant file", lambda: load_plant_file(str(path)))
        an = clock("analysis", lambda: analysis_of(pf))
        d = clock("design", lambda: design(an, DesignSpec.from_table(pf.design)))
        lib = clock("C text (double)", lambda: generate_library(d, "double"))
        clock("write", lambda: write_library(lib, folder / "lib"))
        clock("compile (strict flags)", lambda: compile_shared(folder / "lib", cache_dir=folder / "build"))
    total = {"wall_s": sum(r["wall_s"] for r in clock.rows), "cpu_s": sum(r["cpu_s"] for r in clock.rows)}
    return {"n": pf.plant.n, "relative_degree": list(an.relative_degree), "stages": clock.rows,
            "total": total}


def big_subprocess(folder: Path) -> dict:
    path = folder / "big50.toml"
    path.write_text(big_plant_text())
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "ude_design.cli", "generate", str(path), "-o", str(folder / "cli")]
    w0 = time.perf_counter()
    r0 = os.times()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    r1 = os.times()
    return {"command": "ude-design generate big50.toml -o DIR", "returncode": proc.returncode,
            "wall_s": time.perf_counter() - w0,
            "cpu_s": (r1.children_user - r0.children_user) + (r1.children_system - r0.children_system)}


def chain_design(n: int, folder: Path) -> dict:
    from ude_design.design.load import design_of
    from ude_design.model.plantfile import load_plant_file

    path = folder / f"chain{n}.toml"
    path.write_text(chain_text(n))
    w0, c0 = time.perf_counter(), time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            d = design_of(load_plant_file(str(path)))
            answer = f"designed (largest observer gain {max(abs(float(v)) for v in d.L[0]):.3g})"
            refused = False
        except UdeDesignError as exc:
            answer = str(exc)
            refused = True
    return {"n": n, "wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0,
            "refused": refused, "answer": answer}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chains", default="4,8,10,12,16,24,32,50")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    chains = [int(v) for v in args.chains.split(",") if v.strip()]
    with tempfile.TemporaryDirectory(prefix="ude_size_") as tmp:
        tmp = Path(tmp)
        (tmp / "a").mkdir()
        (tmp / "b").mkdir()
        big = big_in_process(tmp / "a")
        sub = big_subprocess(tmp / "b")
        rows = [chain_design(n, tmp) for n in chains]

    print(f"1. big50: {big['n']} states, relative degree {big['relative_degree']}, in process")
    print(f"   {'stage':<24} {'wall s':>8} {'cpu s':>8}")
    for r in big["stages"]:
        print(f"   {r['stage']:<24} {r['wall_s']:8.3f} {r['cpu_s']:8.3f}")
    print(f"   {'total':<24} {big['total']['wall_s']:8.3f} {big['total']['cpu_s']:8.3f}")
    print(f"   {sub['command']} (subprocess, imports included): wall {sub['wall_s']:.2f} s, "
          f"cpu {sub['cpu_s']:.2f} s, exit {sub['returncode']}  (goal: <= 10 s)")
    print("2. integrator chain, default design")
    print(f"   {'n':>3} {'wall s':>8} {'cpu s':>8}  answer")
    for r in rows:
        text = r["answer"] if len(r["answer"]) < 90 else r["answer"][:87] + "..."
        print(f"   {r['n']:>3} {r['wall_s']:8.3f} {r['cpu_s']:8.3f}  {text}")
    result = {"benchmark": "design_size", "python": platform.python_version(),
              "machine": platform.machine(), "cpus": os.cpu_count(),
              "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
              "big50_in_process": big, "big50_subprocess": sub, "chains": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(dumps("benchmark", {"benchmark": BENCHMARK, **result}))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
