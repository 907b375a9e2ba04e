"""Host verification: the batched C harness against the per-sample path, side by side.

For each plant (default: wing-rock, srv02 and the magnetic levitation of
``examples/maglev.toml``), in one process, the double and the float library are
verified twice with :func:`ude_design.verify.host.verify_library` and the plant
file's ``[verify]`` settings:

* ``batched`` (what verification runs): step equivalence in one C call, the closed
  loop with the plant in C in one call (:mod:`ude_design.verify.batch`), the
  reference controller's run kept from the double library's check for the float one;
* ``per_sample`` (the path before): one ctypes call per function and sample
  (``host._per_sample_step_outputs``), the C stepped through ctypes on the plant in
  Python and the reference run again for every library
  (``host._python_closed_loop_runs``). It runs on today's ``PlantModel`` and
  ``ReferenceController``, whose per-sample costs also dropped, so it is a lower bound
  of the old cost; ``benchmarks/stage_times.py`` measures the whole command.

The harnesses are built (and the libraries compiled) before the timing, once, as the
build cache holds them on a second run. Both paths' results are printed beside the
times (they agree: ``tests/test_verify_batch.py``). Writes JSON (default
``benchmarks/results/verify_host.json``).

Usage::

    python benchmarks/verify_host.py [--plants wing-rock srv02 ...] [--out FILE]
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
import warnings
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "verify_host.json"
DEFAULT_PLANTS = ("wing-rock", "srv02", str(ROOT / "examples" / "maglev.toml"))


@contextmanager
def per_sample_path(host):
    """The per-sample path in place of the batched one (restored on exit)."""
    saved = host.step_outputs, host._closed_loop_runs

    def step(design, ctl, X, M, R, UA, ok, *, start="cold"):
        return host._per_sample_step_outputs(ctl, X, M, R, UA, ok)
    host.step_outputs, host._closed_loop_runs = step, host._python_closed_loop_runs
    try:
        yield
    finally:
        host.step_outputs, host._closed_loop_runs = saved


def verify_both(host, d, ctls, settings, scenario) -> tuple[float, dict]:
    """Seconds for the double and the float library's checks, and their numbers."""
    host._REFERENCE_RUNS.clear()
    t = time.perf_counter()
    out = {}
    for prec, ctl in ctls.items():
        r = host.verify_library(d, ctl, settings, stable=True, scenario=scenario)
        out[prec] = {"passed": r.passed, "step_max_rel_err": r.step.max_rel_err,
                     "closed_loop_max_abs_u_diff": r.closed_loop.max_abs_u_diff,
                     "closed_loop_bound": r.closed_loop.bound_abs}
    return time.perf_counter() - t, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", nargs="+", default=list(DEFAULT_PLANTS))
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    from ude_design.codegen.clib import load_controller
    from ude_design.codegen.export import generate_library, write_library
    from ude_design.jsonout import dumps
    from ude_design.model.plantfile import load_plant_file
    from ude_design.pipeline import design_of
    from ude_design.sim.scenario import scenario_from_table
    from ude_design.verify import host

    res: dict = {"machine": platform.platform(), "python": platform.python_version(),
                 "load": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
                 "plants": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for plant in args.plants:
            pf = load_plant_file(plant)
            d = design_of(pf)
            settings = host.VerifySettings.from_plant_file(pf)
            scenario = scenario_from_table(pf.simulation, pf.plant)
            ctls = {}
            for prec in ("double", "float"):
                lib = Path(tmp) / d.name / prec
                write_library(generate_library(d, prec), lib)
                ctls[prec] = load_controller(lib)
            verify_both(host, d, ctls, settings, scenario)        # builds the harnesses
            t_new, r_new = verify_both(host, d, ctls, settings, scenario)
            with per_sample_path(host):
                t_old, r_old = verify_both(host, d, ctls, settings, scenario)
            n_loop = (settings.closed_loop_samples if settings.duration is None
                      else int(round(settings.duration / d.sample_time)))
            res["plants"][d.name] = {
                "step_samples": settings.samples, "closed_loop_samples": n_loop,
                "batched_s": t_new, "per_sample_s": t_old, "ratio": t_old / t_new,
                "batched": r_new, "per_sample": r_old}
            print(f"{d.name:<12} double + float: batched {t_new:6.2f} s, per sample {t_old:6.2f} s "
                  f"({t_old / t_new:4.1f}x)", flush=True)
            for prec in ("double", "float"):
                a, b = r_new[prec], r_old[prec]
                print(f"  {prec:<6} step {a['step_max_rel_err']:.3g} / {b['step_max_rel_err']:.3g}, "
                      f"closed loop max|du| {a['closed_loop_max_abs_u_diff']:.3g} / "
                      f"{b['closed_loop_max_abs_u_diff']:.3g} (bound {a['closed_loop_bound']:.3g}), "
                      f"passed {a['passed']} / {b['passed']}")
    res["note"] = ("per_sample runs on today's PlantModel and ReferenceController (faster than "
                   "before); harness builds and library compiles are outside the timing")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(dumps("benchmark", {"benchmark": "verify_host", **res}))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
