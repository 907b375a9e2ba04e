"""Benchmark: where the time goes, stage by stage (issue "any units, any speed", section 3).

Measures, on this machine, each in a fresh interpreter where the import cost counts:

- ``import``: ``python -c "import ude_design.cli"`` and ``ude-design --version``;
- ``analyze`` and ``design`` of wing-rock: the command's wall time, with the analysis
  cache off (cold) and on (the second of two runs: a hit);
- ``analyze`` of the 100-state plant of ``tests/test_large_plants.py`` (relative
  degree 2, 98 internal states), cache off;
- the stages of :func:`ude_design.run.run_main` on wing-rock (``--no-target``), from
  ``summary.json``'s ``timings``, and the command's wall time;
- the lean check :func:`ude_design.design.lean.linear_fail` against the whole
  :func:`~ude_design.design.stability.analyze_stability` (in process).

It prints one line per measurement and writes JSON (``benchmarks/results/stage_times.json``
unless ``--out`` says otherwise). Timings belong here, never in a test.

Usage::

    python benchmarks/stage_times.py [--skip-run] [--out FILE]
"""
from __future__ import annotations

import argparse
import json
import os

# the in-process measurements with BLAS on one thread, as the command line runs it
# (ude_design/cli.py; benchmarks/blas_threads.py): before numpy is imported
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "stage_times.json"
EXE = [sys.executable, "-m", "ude_design"]


def _wide_toml(n: int) -> str:
    states = ["x1", "x2"] + [f"z{i}" for i in range(1, n - 1)]
    lines = [f'name = "wide{n}"', "[plant]", "states = [" + ", ".join(f'"{s}"' for s in states) + "]",
             'inputs = ["u"]', 'outputs = ["x1"]', "[plant.dynamics]", 'x1 = "x2"',
             'x2 = "-x1 - x2 + 0.1*sin(x1) + z1 + u"']
    for i in range(1, n - 1):
        lines.append(f'z{i} = "-{i}*z{i} + x1' + (f" + 0.1*z{i + 1}" if i < n - 2 else "") + '"')
    lines += ["[design]", "outer = { poles = [-2.0, -3.0] }"]
    return "\n".join(lines) + "\n"


def wall(cmd, env=None, cwd=None) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   env=env, cwd=cwd)
    return time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-run", action="store_true", help="leave out the run of wing-rock")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    off = {**os.environ, "UDE_DESIGN_ANALYSIS_CACHE": "0"}
    res: dict = {"machine": platform.platform(), "python": platform.python_version(),
                 "load": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}

    def record(key, value, what):
        res[key] = value
        print(f"{what:<58} {value:8.2f} s", flush=True)

    record("import_cli", wall([sys.executable, "-c", "import ude_design.cli"]), "import ude_design.cli")
    record("version", wall(EXE + ["--version"]), "ude-design --version")
    record("analyze_cold", wall(EXE + ["analyze", "wing-rock"], env=off), "analyze wing-rock (cache off)")
    wall(EXE + ["analyze", "wing-rock"])
    record("analyze_hit", wall(EXE + ["analyze", "wing-rock"]), "analyze wing-rock (cache hit)")
    record("design_cold", wall(EXE + ["design", "wing-rock"], env=off), "design wing-rock (cache off)")
    record("design_hit", wall(EXE + ["design", "wing-rock"]), "design wing-rock (cache hit)")
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "wide100.toml").write_text(_wide_toml(100))
        record("analyze_n100", wall(EXE + ["analyze", "wide100.toml"], env=off, cwd=tmp),
               "analyze, 100 states, relative degree 2 (cache off)")
        if not args.skip_run:
            out = Path(tmp) / "run"
            record("run_wing_rock", wall(EXE + ["run", "wing-rock", "--no-target", "-o", str(out)]),
                   "run wing-rock --no-target (command wall time)")
            summary = json.loads((out / "summary.json").read_text())
            res["run_stages"] = summary["timings"]
            for k, v in summary["timings"].items():
                print(f"  run stage {k:<47} {v:8.2f} s")

    import warnings
    warnings.simplefilter("ignore")
    from ude_design.design.lean import linear_fail
    from ude_design.design.load import design_of
    from ude_design.design.stability import analyze_stability
    from ude_design.model.plantfile import load_plant_file
    d = design_of(load_plant_file("wing-rock"))
    t = time.perf_counter()
    linear_fail(d)
    record("lean_check", time.perf_counter() - t, "generate's lean check (in process)")
    t = time.perf_counter()
    analyze_stability(d)
    record("full_stability", time.perf_counter() - t, "the whole stability analysis (in process)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from ude_design.jsonout import dumps
    args.out.write_text(dumps("benchmark", {"benchmark": "stage_times", **res}))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
