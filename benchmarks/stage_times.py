"""Benchmark: where the time goes, stage by stage (issue "any units, any speed", section 3).

Measures, on this machine, each in a fresh interpreter where the import cost counts:

- ``import``: ``python -c "import ude_design.cli"`` and ``ude-design --version``;
- ``analyze`` and ``design`` of wing-rock: the command's wall time, with the analysis
  cache off (cold) and on (the second of two runs: a hit);
- ``analyze`` of the 100-state plant of ``tests/test_large_plants.py`` (relative
  degree 2, 98 internal states), cache off;
- the stages of :func:`ude_design.run.run_main` on wing-rock (``--no-target``), from
  ``summary.json``'s ``timings``, and the command's wall time, also with the emulated
  board when its toolchain is installed (the default run);
- ``report``: the 13 cases of the two paper plants (``--skip-report`` leaves it out);
- the lean check :func:`ude_design.design.lean.linear_fail` against the whole
  :func:`~ude_design.design.stability.analyze_stability` (in process).

Commands run as an installed package runs them, with its bytecode: the environment's
``PYTHONDONTWRITEBYTECODE`` is dropped for them and a first import writes the bytecode
(an editable install without it compiles every module of the package on every
command, 0.2 s here). Each command runs ``--repeat`` times (default 3; ``report`` once):
the table shows the
best and the median wall time, and the goal of the issue beside it (:data:`GOALS`; the
best is what the machine can do, the median what a loaded machine gave). It prints one
line per measurement and writes JSON (``benchmarks/results/stage_times.json`` unless
``--out`` says otherwise). Timings belong here, never in a test.

Usage::

    python benchmarks/stage_times.py [--repeat N] [--skip-run] [--skip-report] [--out FILE]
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

#: Wall-time goals, seconds (issue "any units, any speed", section 3).
GOALS = {"analyze_cold": 1.5, "analyze_hit": 1.5, "design_cold": 1.5, "design_hit": 1.5,
         "analyze_n100": 5.0, "run_wing_rock": 5.0, "report": 40.0}


def _wide_toml(n: int) -> str:
    states = ["x1", "x2"] + [f"z{i}" for i in range(1, n - 1)]
    lines = [f'name = "wide{n}"', "[plant]", "states = [" + ", ".join(f'"{s}"' for s in states) + "]",
             'inputs = ["u"]', 'outputs = ["x1"]', "[plant.dynamics]", 'x1 = "x2"',
             'x2 = "-x1 - x2 + 0.1*sin(x1) + z1 + u"']
    for i in range(1, n - 1):
        lines.append(f'z{i} = "-{i}*z{i} + x1' + (f" + 0.1*z{i + 1}" if i < n - 2 else "") + '"')
    lines += ["[design]", "outer = { poles = [-2.0, -3.0] }"]
    return "\n".join(lines) + "\n"


#: The commands' environment: this one, with bytecode written and read as an installed
#: package has it.
BASE_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}


def wall(cmd, env=None, cwd=None) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   env=BASE_ENV if env is None else env, cwd=cwd)
    return time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs of each command (default 3)")
    ap.add_argument("--skip-run", action="store_true", help="leave out the runs of wing-rock")
    ap.add_argument("--skip-report", action="store_true", help="leave out the report")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat must be at least 1, not {args.repeat}")
    off = {**BASE_ENV, "UDE_DESIGN_ANALYSIS_CACHE": "0"}
    # the bytecode of every module a command imports, written before anything is timed
    wall([sys.executable, "-c", "import ude_design.cli, ude_design.run, ude_design.report.cases"])
    res: dict = {"machine": platform.platform(), "python": platform.python_version(),
                 "load": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
                 "repeat": args.repeat, "goals": GOALS}
    print(f"{'':<58} {'best':>8}   {'median':>8}   goal")

    def record(key, cmd, what, env=None, cwd=None, repeat=None):
        times = sorted(wall(cmd, env=env, cwd=cwd) for _ in range(repeat or args.repeat))
        best, median = times[0], times[len(times) // 2]
        res[key] = best
        res[f"{key}_median"] = median
        goal = GOALS.get(key)
        mark = "" if goal is None else f"{goal:5.1f} s {'met' if best <= goal else 'over'}"
        print(f"{what:<58} {best:8.2f} s {median:8.2f} s   {mark}", flush=True)

    record("import_cli", [sys.executable, "-c", "import ude_design.cli"], "import ude_design.cli")
    record("version", EXE + ["--version"], "ude-design --version")
    record("analyze_cold", EXE + ["analyze", "wing-rock"], "analyze wing-rock (cache off)", env=off)
    wall(EXE + ["analyze", "wing-rock"])
    record("analyze_hit", EXE + ["analyze", "wing-rock"], "analyze wing-rock (cache hit)")
    record("design_cold", EXE + ["design", "wing-rock"], "design wing-rock (cache off)", env=off)
    record("design_hit", EXE + ["design", "wing-rock"], "design wing-rock (cache hit)")
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "wide100.toml").write_text(_wide_toml(100))
        record("analyze_n100", EXE + ["analyze", "wide100.toml"],
               "analyze, 100 states, relative degree 2 (cache off)", env=off, cwd=tmp)
        if not args.skip_run:
            out = Path(tmp) / "run"
            record("run_wing_rock_no_target", EXE + ["run", "wing-rock", "--no-target", "-o", str(out)],
                   "run wing-rock --no-target (command wall time)")
            summary = json.loads((out / "summary.json").read_text())
            res["run_stages"] = summary["timings"]
            for k, v in summary["timings"].items():
                print(f"  run stage {k:<47} {v:8.2f} s")
            from ude_design.target.cross import find_toolchain
            if find_toolchain() is not None:
                record("run_wing_rock", EXE + ["run", "wing-rock", "-o", str(Path(tmp) / "board")],
                       "run wing-rock, with the emulated board (command wall time)")
        if not args.skip_report:
            record("report", EXE + ["report", "-o", str(Path(tmp) / "report")],
                   "report: the 13 cases of the paper plants", repeat=1)

    import warnings
    warnings.simplefilter("ignore")
    from ude_design.design.lean import linear_fail
    from ude_design.design.load import design_of
    from ude_design.design.stability import analyze_stability
    from ude_design.model.plantfile import load_plant_file
    d = design_of(load_plant_file("wing-rock"))
    for key, fn, what in (("lean_check", linear_fail, "generate's lean check (in process)"),
                          ("full_stability", analyze_stability,
                           "the whole stability analysis (in process)")):
        t = time.perf_counter()
        fn(d)
        res[key] = time.perf_counter() - t
        print(f"{what:<58} {res[key]:8.2f} s")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from ude_design.jsonout import dumps
    args.out.write_text(dumps("benchmark", {"benchmark": "stage_times", **res}))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
