"""The ``ude-design`` command line: argument parsing only.

Each verb calls one stage function and prints its result; the logic lives in
the stages. Errors a user can cause print one line ``error: ...`` on stderr and
exit with code 2, without a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from typing import Sequence

# BLAS on one thread, unless the user says otherwise: every matrix here is small (a
# loop of tens of states), and OpenBLAS's threads on a 9 x 9 expm cost 300 times the
# work itself on a busy machine (6.8 ms against 0.02 ms, benchmarks/blas_threads.py).
# Set before numpy is imported (nothing above imports it), inherited by the workers.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from . import __version__  # noqa: E402
from .errors import UdeDesignError  # noqa: E402

__all__ = ["main"]


def _print_json(name: str, obj) -> None:
    """Print the document ``name`` (:mod:`ude_design.jsonout`: its ``"schema"`` first)."""
    from .jsonout import dumps
    sys.stdout.write(dumps(name, obj))


def _positive_float(text: str, option: str, error=None) -> float:
    """``text`` as a finite positive number, else ``error`` (a UdeDesignError type) naming ``option``."""
    from .errors import SimulationError
    error = error or SimulationError
    try:
        v = float(text)
    except ValueError:
        raise error(f"{option}: {text!r} is not a number") from None
    if not v > 0 or v == float("inf"):
        raise error(f"{option} must be a positive number, got {text}")
    return v


#: ``target --clock-hz`` bounds: a 1 kHz to 100 GHz CPU clock (beyond them the CPU load
#: printed is meaningless: 2e180 % at 1e-300 Hz).
MIN_CLOCK_HZ, MAX_CLOCK_HZ = 1e3, 1e11

#: Largest ``--samples`` (verify, target): bounds the memory and time a run may take.
MAX_SAMPLES = 10_000_000


def _sample_count(value, option: str, error, lo: int = 1) -> int | None:
    """``value`` (an int from argparse, or None) as a sample count in lo..MAX_SAMPLES."""
    if value is None:
        return None
    if not lo <= value <= MAX_SAMPLES:
        why = " (fewer PIL samples never pass the replay)" if lo > 1 else ""
        raise error(f"{option} must be an integer from {lo} to {MAX_SAMPLES}, got {value}{why}")
    return value


class _ArgumentError(Exception):
    """A command line argparse refuses (printed as one ``error:`` line, exit 2)."""


class _Parser(argparse.ArgumentParser):
    """argparse with the project's rule for mistakes: one line ``error: ...``, exit 2."""

    def error(self, message):  # noqa: D102 - argparse's hook
        raise _ArgumentError(f"{self.prog}: {message} (see {self.prog} --help)")


class _Clock:
    """``-v``: the time of each stage, on stderr, as the stage ends
    (``[   1.23 s] design: 0.84 s``: the time since the command started, then the stage's)."""

    def __init__(self, verbose: bool = False) -> None:
        self.verbose = verbose
        self.start = self.last = time.perf_counter()

    def lap(self, label: str) -> None:
        """The stage ``label`` ends now."""
        now = time.perf_counter()
        if self.verbose:
            print(f"[{now - self.start:8.2f} s] {label}: {now - self.last:.2f} s", file=sys.stderr)
        self.last = now


def _quiet(args) -> bool:
    """``-q``: stdout carries only the verdict (errors and warnings on stderr are unchanged)."""
    return bool(getattr(args, "quiet", False))


def _clock(args) -> _Clock:
    clock = getattr(args, "clock", None)
    if clock is None:
        clock = args.clock = _Clock(bool(getattr(args, "verbose", False)))
    return clock


def _exit_code(level: str, args) -> int:
    """The exit code of a verb that judges (docs/errors.md, "Exit codes"): 1 on FAIL, 1 on
    WARN with ``--strict``, else 0."""
    if level == "FAIL" or (level == "WARN" and getattr(args, "strict", False)):
        return 1
    return 0


def _written_code(levels, args, what: str) -> int:
    """The exit code of a verb that writes what was asked (generate, report, compare,
    robustness): 0, with one stderr line naming the FAIL designs among ``levels`` (a
    mapping of design name to verdict); 1 with ``--strict`` on a WARN or a FAIL."""
    failed = [name for name, level in levels.items() if level == "FAIL"]
    if failed:
        print(f"warning: {what} holds a design whose verdict is FAIL ({', '.join(failed)}); "
              "written as asked", file=sys.stderr)
    worst = "FAIL" if failed else "WARN" if "WARN" in levels.values() else "PASS"
    return 1 if getattr(args, "strict", False) and worst != "PASS" else 0


def _fail_warning(d, failing: str) -> None:
    """The stderr line of ``generate`` and ``target`` on a design whose linear verdict is FAIL."""
    if failing:
        print(f"warning: the design's linear verdict is FAIL ({failing}); the library is written "
              "as asked (ude-design design shows the eigenvalues)", file=sys.stderr)


class _Steps:
    """The ``progress`` callable of a verb that reports its steps (``report``, ``compare``):
    prints each line unless ``-q``; with ``-v`` each line starts a stage that the next ends."""

    def __init__(self, args, show: bool = True) -> None:
        self.clock, self.show, self.current = _clock(args), show and not _quiet(args), None
        self.started = False

    def __call__(self, line: str) -> None:
        if not self.started:
            self.clock.lap("imports and plant files")
            self.started = True
        self.end()
        self.current = line.strip() or None
        if self.show:
            print(line)

    def end(self) -> None:
        if self.current is not None:
            self.clock.lap(self.current)
        self.current = None


# --------------------------------------------------------------------- verbs
def _cmd_analyze(args) -> int:
    from .model.plantfile import load_plant_file
    from .report.text import analysis_text

    pf = load_plant_file(args.plant)
    _clock(args).lap("load the plant file")
    analysis = _analyze(pf)
    _clock(args).lap("analysis")
    if args.json:
        _print_json("analyze", analysis.to_dict())
    elif not _quiet(args):          # no verdict: -q prints nothing, the exit code answers
        print(analysis_text(analysis))
    return 0


def _analyze(pf):
    from .model.analysis_cache import cached_analysis
    from .model.settings import analysis_options

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return cached_analysis(pf.plant, **analysis_options(pf.design))


def _design_overrides(args) -> dict:
    from .design.spec import parse_pole_list
    from .errors import DesignError

    out = {}
    if getattr(args, "observer_poles", None) is not None:
        out["observer_poles"] = parse_pole_list(args.observer_poles, "--observer-poles")
    if getattr(args, "outer_poles", None) is not None:
        out["outer_poles"] = parse_pole_list(args.outer_poles, "--outer-poles")
    if getattr(args, "implemented_poles", None) is not None:
        out["implemented_poles"] = parse_pole_list(args.implemented_poles, "--implemented-poles")
    if getattr(args, "allow_unstable", False):
        out["allow_unstable"] = True
    for key in ("tau", "sample_time"):
        text = getattr(args, key, None)
        if text is not None:
            out[key] = _positive_float(text, f"--{key.replace('_', '-')}", DesignError)
    if getattr(args, "discretization", None) is not None:
        from .design.discretize import METHODS
        if args.discretization not in METHODS:
            raise DesignError(f"--discretization must be one of {', '.join(METHODS)}, got "
                              f"{args.discretization!r}")
        out["discretization"] = args.discretization
    if getattr(args, "observer_form", None) is not None:
        from .design.exact import FORMS
        if args.observer_form not in FORMS:
            raise DesignError(f"--observer-form must be one of {', '.join(FORMS)}, got "
                              f"{args.observer_form!r}")
        out["observer_form"] = args.observer_form
    if getattr(args, "computation_delay", None) is not None:
        if args.computation_delay not in ("0", "1"):
            raise DesignError(f"--computation-delay must be 0 or 1 (samples), got "
                              f"{args.computation_delay!r}")
        out["computation_delay"] = int(args.computation_delay)
    if getattr(args, "structure", None) is not None:
        from .design.structures import names as structure_names
        if args.structure not in structure_names():
            raise DesignError(f"--structure must be one of {', '.join(structure_names())}, got "
                              f"{args.structure!r}")
        out["structure"] = args.structure
    return out


#: The built-in structures, for ``--help`` only: the parser is built without importing
#: the design stage (sympy, casadi), so that ``--help``, ``--version`` and a mistake in the
#: arguments answer at once. ``--structure`` itself is checked against the registry
#: (``ude_design.design.structures.names()``); tests/test_conventions.py keeps the two equal.
STRUCTURE_NAMES = ("iol", "iol_ude", "iol_udem", "observer_iol_udem", "observer_iol_eso", "iol_tdc")


def _add_design_options(p) -> None:
    p.add_argument("--observer-poles", metavar="P1,P2,...",
                   help="observer poles, comma-separated, Python complex syntax (-50,-50); "
                        "for a MIMO plant one list for every output or one per output "
                        "separated by ';' (-50,-50;-60)")
    p.add_argument("--outer-poles", metavar="P1,P2,...",
                   help="outer-loop poles, e.g. --outer-poles=-2+1.5j,-2-1.5j "
                        "(per output: --outer-poles='-1,-2;-5')")
    p.add_argument("--implemented-poles", metavar="P1,P2,...",
                   help="the implemented estimator's lambda+1 poles (observer and UDE together; "
                        "sets tau), e.g. --implemented-poles=-100,-100,-100 (per output: "
                        "separated by ';')")
    p.add_argument("--tau", metavar="SECONDS", help="UDE filter time constant")
    p.add_argument("--sample-time", metavar="SECONDS", help="controller sample time")
    p.add_argument("--discretization", metavar="METHOD",
                   help="euler | tustin | zoh | rk4 (a continuous design emulated) | exact "
                        "(designed on the sampled model)")
    p.add_argument("--observer-form", metavar="FORM",
                   help="current (u_k from the estimate corrected with y_k; exact only) | "
                        "predictive (observer structures)")
    p.add_argument("--computation-delay", metavar="SAMPLES",
                   help="0 (u_k applied at k) | 1 (u_k applied at k+1, the step ending after "
                        "the tick; exact designs place its pole at z = 0)")
    p.add_argument("--structure", metavar="NAME", help=" | ".join(STRUCTURE_NAMES))
    p.add_argument("--allow-unstable", action="store_true",
                   help="accept unstable or zero poles (as allow_unstable = true in [design])")


def _add_figure_format(p) -> None:
    p.add_argument("--figure-format", choices=["png", "svg"], default="png",
                   help="figure files: png (default) or svg")


def _cmd_design(args) -> int:
    from .pipeline import load_design
    from .report.summary import design_dict, design_text

    if args.plot:
        from .outdir import check_output_target
        check_output_target(args.plot, verb="design", force=args.force)
    _, d, st = load_design(args.plant, **_design_overrides(args))
    _clock(args).lap("analysis, design and stability analysis")
    figures = _design_plots(d, st, args)
    if figures is not None:
        _clock(args).lap("figures")
    level, reasons = st.verdict()
    if args.json:
        body = design_dict(d, st)
        if figures is not None:
            body["figures"] = [str(f) for f in figures]
        _print_json("design", body)
    elif _quiet(args):
        print("\n".join([f"linear verdict: {level}", *(f"  - {r}" for r in reasons)]))
    else:
        print(design_text(d, st))
        if figures is not None:
            print(f"figures in {args.plot}/: " + ", ".join(f.name for f in figures))
    return _exit_code(level, args)


def _design_plots(d, st, args):
    """``design --plot DIR``: the pole maps and loop figures, or None without the option."""
    if not args.plot:
        return None
    from pathlib import Path

    from .outdir import output_folder
    from .report.design_figures import design_figures
    with output_folder(args.plot, verb="design", force=args.force) as tmp:
        names = [f.name for f in design_figures(d, st, tmp, fmt=args.figure_format)]
    return [Path(args.plot) / n for n in names]


def _cmd_generate(args) -> int:

    from .codegen.export import generate_library, write_library
    from .pipeline import design_of
    from .model.plantfile import load_plant_file

    from .outdir import check_output_target, output_folder

    out = check_output_target(args.output, verb="generate", force=args.force)
    pf = load_plant_file(args.plant)
    d = design_of(pf, **_design_overrides(args))
    _clock(args).lap("analysis and design")
    lib = generate_library(d, args.precision)
    _clock(args).lap(f"generate C ({args.precision})")
    # the library's name and files are known now: a folder of another library, or a
    # foreign entry where one of its files goes (even with --force), is refused here
    check_output_target(out, verb="generate", name=lib.name, force=args.force,
                        files=list(lib.files))
    if args.precision == "float":
        _refuse_inadequate_float(d, pf, quiet=_quiet(args))
        _clock(args).lap("float adequacy (host replay)")
    level, failing = _linear_verdict(d, warn=bool(getattr(args, "strict", False)))
    _clock(args).lap("linear verdict")
    with output_folder(out, verb="generate", name=lib.name, force=args.force) as tmp:
        written = write_library(lib, tmp)
    _clock(args).lap("write the files")
    if args.json:
        from .report.written import library_summary
        _print_json("generate", library_summary(lib, out, [p.name for p in written]))
    elif not _quiet(args):
        print(f"wrote {len(written)} files to {out}/: " + ", ".join(p.name for p in written))
    _fail_warning(d, failing)
    for text in d.analysis.warnings:        # the likely wrong output (docs/design.md, Warnings)
        if " only integrates the output " in text:
            print(f"warning: {text}", file=sys.stderr)
    return 1 if getattr(args, "strict", False) and level != "PASS" else 0


def _linear_verdict(d, st=None, warn: bool = True) -> tuple:
    """``(level, text)``: the linear verdict of ``d`` (docs/design.md) and, when it is FAIL,
    its first reasons (a library is written for an unstable loop only with a warning).

    With ``warn`` false only FAIL matters (no ``--strict``): the lean check of
    :func:`ude_design.design.lean.linear_fail` (the four verdict sets, no margins or
    searches) answers instead of the whole stability analysis, and any other level reads
    ``"PASS"``."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if st is None and not warn:
            from .design.lean import linear_fail

            reasons = linear_fail(d)
            verdict = "FAIL" if reasons else "PASS"
        else:
            if st is None:
                from .design.stability import analyze_stability

                st = analyze_stability(d)
            verdict, reasons = st.verdict()
    text = "; ".join(reasons[:3]) + ("; ..." if len(reasons) > 3 else "") if verdict == "FAIL" else ""
    return verdict, text


def _refuse_inadequate_float(d, pf, quiet: bool = False) -> None:
    """CodegenError when float is not enough for ``d`` (the host replay of the PIL
    sequence of ``pf``'s [simulation] fails its margin); a note when it cannot be judged
    (none with ``quiet``)."""
    from .errors import BuildError, CodegenError
    from .sim.scenario import scenario_from_table
    from .verify.host import float_adequacy

    try:
        ok, reason = float_adequacy(d, scenario_from_table(pf.simulation, pf.plant))
    except BuildError as exc:
        if not quiet:
            print(f"note: float adequacy not checked ({exc})")
        return
    if not ok:
        raise CodegenError(reason)
    if reason and not quiet:
        print(f"note: {reason}")


def _cmd_verify(args) -> int:
    import tempfile

    from .codegen.clib import load_controller
    from .codegen.export import generate_library, write_library
    from .errors import VerificationError
    from .pipeline import design_of
    from .model.plantfile import load_plant_file
    from .design.stability import analyze_stability
    from .verify.host import VerifySettings, verify_library
    from .verify.library import check_library, read_manifest

    samples = _sample_count(args.samples, "--samples", VerificationError)
    if args.library:
        read_manifest(args.library)          # a missing folder is refused before any work
    pf = load_plant_file(args.plant)
    d = design_of(pf, **_design_overrides(args))
    _clock(args).lap("analysis and design")
    from .sim.scenario import scenario_from_table
    scenario = scenario_from_table(pf.simulation, pf.plant)
    settings = VerifySettings.from_plant_file(pf)
    if samples is not None:
        from dataclasses import replace
        settings = replace(settings, samples=samples)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        st = analyze_stability(d)
    _clock(args).lap("stability analysis")
    results = []
    if args.library:
        asked = None if args.precision == "both" else args.precision
        manifest = check_library(args.library, d, asked)
        jobs = [(manifest["precision"], args.library)]
    else:
        jobs = [(prec, None) for prec in
                (["double", "float"] if args.precision == "both" else [args.precision])]
    with tempfile.TemporaryDirectory(prefix="ude_verify_") as tmp:
        for prec, lib_dir in jobs:
            if lib_dir is None:
                lib_dir = f"{tmp}/{prec}"
                write_library(generate_library(d, prec), lib_dir)
            ctl = load_controller(lib_dir)
            _clock(args).lap(f"generate and build C ({prec})")
            results.append(verify_library(d, ctl, settings, stable=st.stable["discrete"],
                                          scenario=scenario))
            _clock(args).lap(f"verify ({prec})")
    passed = all(r.passed for r in results)
    failed = [f"{r.precision}: {f}" for r in results for f in r.failed]
    if args.json:
        if len(results) == 1:
            body = results[0].to_dict()
        else:
            # both precisions: the top level carries, per check, the result nearest its bound
            dicts = [r.to_dict() for r in results]

            def worst(key, ratio):
                best = max(dicts, key=lambda r: ratio(r[key]))
                return {**best[key], "precision": best["precision"]}
            body = {
                "passed": passed, "precision": "both", "failed": failed,
                "step": worst("step", lambda s: s["max_rel_err"] / s["bound"]),
                "closed_loop": worst("closed_loop", lambda c: c["max_abs_u_diff"] / c["bound"]
                                     if c["bound"] > 0 else 0.0),
                "replay": next((r["replay"] for r in dicts if r["replay"] is not None), None),
                "results": dicts,
            }
        _print_json("verify", body)
    elif _quiet(args):
        print("verdict: " + ("PASS" if passed else "FAIL (" + "; ".join(failed) + ")"))
    else:
        print(f"verification of {d.name} ({d.structure}):")
        print(f"  {'check':<34} {'precision':<9} {'measured':>12} {'bound':>12}  verdict")
        for r in results:
            s, c = r.step, r.closed_loop
            print(f"  {'step equivalence (' + str(s.samples) + ' samples)':<34} {r.precision:<9} "
                  f"{s.max_rel_err:12.3e} {s.bound:12.1e}  {'pass' if s.passed else 'FAIL'}")
            if c.ran:
                print(f"  {f'closed loop, {c.duration:g} {d.plant.time_unit}, max|du|':<34} {r.precision:<9} "
                      f"{c.max_abs_u_diff:12.3e} {c.bound_abs:12.3e}  "
                      f"{'pass' if c.passed else 'FAIL'}")
                if c.note:
                    print(f"    ({c.note})")
            else:
                print(f"  closed loop: skipped ({c.note})")
            p = r.replay
            if p is not None and p.ran:
                for what, val, bnd in (("max|du|", p.max_abs_u_diff, p.bound_u),
                                       ("max|d_hat diff|", p.max_abs_dhat_diff, p.bound_dhat)):
                    print(f"  {f'host replay, {what}':<34} {r.precision:<9} "
                          f"{val:12.3e} {bnd:12.3e}  {'pass' if val <= bnd else 'FAIL'}")
            elif p is not None:
                print(f"  host replay of the PIL sequence: skipped ({p.note})")
        print("verdict: " + ("PASS" if passed else "FAIL (" + "; ".join(failed) + ")"))
    return 0 if passed else 1


def _cmd_run(args) -> int:
    from .run import run_main

    from .outdir import check_output_target

    duration = _positive_float(args.duration, "--duration") if args.duration is not None else None
    if args.output:
        check_output_target(args.output, verb="run", force=args.force)
    overrides = _design_overrides(args)
    if duration is not None:
        _check_duration(args.plant, duration, overrides)
    clock = _clock_hz(args.clock_hz)
    summary = run_main(args.plant, args.output, duration=duration, target=not args.no_target,
                       precision=args.precision, progress=_run_progress(args), force=args.force,
                       clock_hz=clock, **overrides)
    if _clock(args).verbose:
        print("timings: " + ", ".join(f"{k.replace('_', ' ')} {v:.2f} s"
                                      for k, v in summary.get("timings", {}).items())
              + f"; total {summary.get('seconds', 0.0):.2f} s", file=sys.stderr)
    return _exit_code(summary["verdict"], args)


def _clock_hz(text):
    """``--clock-hz``: None, or a CPU clock within MIN_CLOCK_HZ..MAX_CLOCK_HZ."""
    from .errors import BuildError
    if text is None:
        return None
    clock = _positive_float(text, "--clock-hz", BuildError)
    if not MIN_CLOCK_HZ <= clock <= MAX_CLOCK_HZ:
        raise BuildError(f"--clock-hz must be a CPU clock from {MIN_CLOCK_HZ:g} to "
                         f"{MAX_CLOCK_HZ:g} Hz, got {text}")
    return clock


def _run_progress(args):
    """``run``'s progress lines: all of them, or with ``-q`` only the verdict and its reasons
    (the last lines ``run`` prints)."""
    if not _quiet(args):
        return print
    seen = []

    def progress(line: str) -> None:
        if line.startswith("verdict:"):
            seen.append(True)
        if seen:
            print(line)
    return progress


def _check_duration(plant, duration: float, overrides: dict) -> None:
    """Refuse a ``--duration`` of more samples than a run simulates, before any work."""
    from .design.limits import check_sample_count
    from .errors import SimulationError
    from .model.plantfile import load_plant_file
    from .pipeline import design_of

    d = design_of(load_plant_file(plant), **overrides)
    check_sample_count(duration, d.sample_time, "--duration", SimulationError, d.plant.time_unit)


def _cmd_report(args) -> int:
    import time

    from .report.cases import paper_report, plants_report

    from .outdir import check_output_target, output_folder

    duration = _positive_float(args.duration, "--duration") if args.duration is not None else None
    t0 = time.perf_counter()
    out = check_output_target(args.output, verb="report", force=args.force)
    steps = _Steps(args)
    with output_folder(out, verb="report", force=args.force) as tmp:
        if args.plants:
            outcomes = plants_report(tmp, args.plants, duration=duration, progress=steps,
                                     fmt=args.figure_format)
        else:
            outcomes = paper_report(tmp, duration=duration, progress=steps, fmt=args.figure_format)
        steps.end()
    _clock(args).lap("write the report")
    from .verdict import run_verdict
    code = _written_code({f"{o.plant}/{o.scenario.name}": run_verdict(
        o.design, o.stability, cases=[(o.scenario, o.metrics, o.result)]).verdict
        for o in outcomes}, args, "the report")
    if _quiet(args):            # each case's verdict
        for o in outcomes:
            m = o.metrics
            print(f"{m['plant']}/{m['case']} ({m['structure']}): {m['verdict']}")
        return code
    print(f"{'case':<32} {'structure':<18} {'max|e| after transient':>24} {'peak|u|':>10} verdict")
    for o in outcomes:
        m = o.metrics
        e = m["max_abs_error_after_transient"]
        print(f"{m['plant'] + '/' + m['case']:<32} {m['structure']:<18} "
              f"{('%.4g' % e) if e is not None else '-':>24} {m['peak_abs_u']:>10.4g} {m['verdict']}")
    from .outdir import MANIFEST
    # the figures it wrote (its manifest lists them), not pictures of the user's beside them
    figures = [f for f in json.loads((out / MANIFEST).read_text())["files"]
               if f.endswith(f".{args.figure_format}")]
    print(f"wrote {out}/report.md, report.html, metrics.json and {len(figures)} figures ({len(outcomes)} cases) in "
          f"{time.perf_counter() - t0:.1f} s")
    return code


def _cmd_compare(args) -> int:
    from .compare import compare_main, parse_rows, result_text

    duration = _positive_float(args.duration, "--duration") if args.duration is not None else None
    rows = parse_rows(args.structures)
    steps = _Steps(args, show=not args.json)
    res, body, out = compare_main(args.plant, args.output, rows=rows, duration=duration,
                                  progress=steps, target=not args.no_target, fmt=args.figure_format,
                                  force=args.force)
    steps.end()
    _clock(args).lap("write the comparison")
    from .compare import row_verdict
    code = _written_code({f"{r.structure}:{r.tuning}": row_verdict(r, res.scenarios)
                          for r in res.rows if r.error is None}, args, "the comparison")
    if args.json:
        _print_json("compare", body)
    elif _quiet(args):          # each row's verdict
        from .compare import row_dict
        for r in res.rows:
            print(f"{r.structure}:{r.tuning}: " + (f"refused: {r.error}" if r.error is not None else
                  "{verdict} (linear {linear_verdict})".format(**row_dict(r))))
    else:
        print(result_text(res))
        print(f"wrote {out}/compare.md, compare.json and {len(res.scenarios)} figures")
    return code


def _cmd_target(args) -> int:
    import tempfile
    from pathlib import Path

    from .errors import BuildError
    from .model.plantfile import load_plant_file
    from .pipeline import design_of
    from .sim.scenario import scenario_from_table
    from .target.cross import find_toolchain, install_hint
    from .verify.target_check import boards_table, check_board, check_boards, resolve_boards

    boards = resolve_boards(args.board)
    clock = _clock_hz(args.clock_hz)
    if find_toolchain() is None:
        raise BuildError(install_hint())
    from contextlib import ExitStack

    from .outdir import check_output_target, output_folder

    if args.output:
        check_output_target(args.output, verb="target", force=args.force)
    from .verify.pil import MIN_SAMPLES
    samples = _sample_count(args.samples, "--samples", BuildError, lo=MIN_SAMPLES)
    pf = load_plant_file(args.plant)
    d = design_of(pf, **_design_overrides(args))
    scenario = scenario_from_table(pf.simulation, pf.plant)
    _clock(args).lap("analysis and design")
    kw = dict(precision=args.precision, opt=args.opt, samples=samples, clock_hz=clock)
    with ExitStack() as stack:
        if args.output:
            out = Path(args.output)
            work = stack.enter_context(output_folder(out, verb="target", force=args.force))
        else:
            out = work = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="ude_target_")))
        if args.board == "all":
            checks = check_boards(d, scenario, boards, out_dir=work, **kw)
        else:
            checks = [check_board(d, scenario, boards[0], out_dir=work, **kw)]
    _clock(args).lap("cross builds, PIL, size and timing")
    passed = all(c.passed for c in checks)
    if args.json:
        _print_json("target", {"boards": [c.to_dict() for c in checks]} if args.board == "all"
                    else checks[0].to_dict())
    elif _quiet(args):
        print("verdict: " + ("PASS" if passed else
                             "FAIL (" + ", ".join(c.board for c in checks if not c.passed) + ")"))
    else:
        print(boards_table(d.name, checks) if args.board == "all" else checks[0].text(d.name))
        if args.output:
            print(f"  files in {out}/")
    from .target.timing import percent
    level = "PASS" if passed else "FAIL"
    for c in checks:
        tm = c.pil.timing
        if tm is not None and tm.cpu_load_percent > 100.0:
            level = "WARN" if level == "PASS" else level
            print(f"warning: {c.board}: CPU load {percent(tm.cpu_load_percent)} % at "
                  f"{tm.clock_hz / 1e6:g} MHz: the dearest step (fault path included, high cycle "
                  f"estimate) may not finish within T = {tm.sample_time:g} s", file=sys.stderr)
    linear, _ = _linear_verdict(d)
    # as generate, in its words (the lean check's reasons): the board checks judge the library
    failing = _linear_verdict(d, warn=False)[1] if linear == "FAIL" else ""
    _fail_warning(d, failing)
    if level == "PASS" and linear != "PASS":
        level = "WARN"
    return _exit_code(level, args)


def _default_workers() -> int:
    """The cores this process may run on (``--workers`` by default)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _cmd_robustness(args) -> int:
    from .errors import SimulationError
    from .report.robustness import answer_lines
    from .sim.robustness.campaign import CampaignInterrupted, run_campaign

    def count(text, option, lo):
        if text is None:
            return None
        try:
            v = int(text)
        except ValueError:
            raise SimulationError(f"{option}: {text!r} is not an integer") from None
        if v < lo:
            raise SimulationError(f"{option} must be an integer >= {lo}, got {v}")
        return v
    workers = count(args.workers, "--workers", 1) or _default_workers()
    try:
        res = run_campaign(args.plant, args.output, samples=count(args.samples, "--samples", 1),
                           seed=count(args.seed, "--seed", 0), workers=workers,
                           scheduler=args.scheduler, resume=args.resume, force=args.force,
                           progress=not args.json and not _quiet(args), report=True)
    except CampaignInterrupted as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 130 if exc.signal_interrupt else 1
    _clock(args).lap("campaign, report and figures")
    files = res.report_files
    sm = res.summary
    d = res.prepared.base.design
    code = _written_code({d.name: _linear_verdict(d, warn=bool(getattr(args, "strict", False)))[0]},
                         args, "the campaign")
    if args.json:
        _print_json("robustness", sm)
        return code
    ci = sm["stable_ci95"]
    if _quiet(args):        # a campaign's verdict: P(stable) in simulation
        print(f"stable in simulation: {sm['stable']} ({sm['stable_fraction']:.4g}"
              + (f", 95 % CI [{ci[0]:.4g}, {ci[1]:.4g}] Wilson" if ci else "") + ")")
        return code
    print(f"{sm['plant']} robustness ({sm['kind'].replace('_', ' ')}, {sm['samples']} samples, "
          f"case {sm['case']}, {sm['structure']}):")
    print(f"  stable in simulation: {sm['stable']} ({sm['stable_fraction']:.4g}"
          + (f", 95 % CI [{ci[0]:.4g}, {ci[1]:.4g}] Wilson" if ci else "") + ")")
    lf = sm["linear_stable_fraction"]
    if sm["linear_judged"]:
        print(f"  linear verdict: stable {format(lf, '.4g')} of {sm['linear_judged']} judged; "
              f"disagreements {sm['disagreements']['count']}")
    else:
        print("  linear verdict: no sample judged (a delay that is not a whole number of samples, "
              "or no closed-loop equilibrium, leaves a sample to the simulation; each record's "
              "linear.note says which)")
    for line in answer_lines(res):
        if line.startswith("- "):
            print("  " + line[2:].replace("**", ""))
    rate = sm["sims_per_second"]
    print(f"  simulated {sm['simulated_this_run']} samples this run"
          + (f" at {rate:.1f}/s" if rate else ""))
    print(f"  files: {res.out_dir}/ (" + ", ".join(p.name for p in [res.out_dir / 'robustness.json',
                                                                     *files]) + ")")
    return code


def _cmd_tune(args) -> int:
    from pathlib import Path
    from .errors import OutputError, TuneError
    from .model.plantfile import load_plant_file
    budget = None if args.budget_cpu is None else _positive_float(args.budget_cpu, "--budget-cpu",
                                                                   TuneError)
    clock = None if args.clock_hz is None else _positive_float(args.clock_hz, "--clock-hz",
                                                               TuneError)
    name = load_plant_file(args.plant).plant.name
    figure = Path(args.figure or f"{name}_tune.png")
    for path, option in ((figure, "--figure"), (args.write_plant, "--write-plant")):
        if path is not None and Path(path).exists() and not args.force:
            raise OutputError(f"{option} {path}: the file exists; give another name or --force")
    if figure.suffix.lower() not in (".png", ".svg"):
        raise OutputError(f"--figure {figure}: give a .png or .svg file")
    from .tune import tune
    from .tune.output import front_figure
    tty = sys.stderr.isatty()
    shown = {"stage": None}

    def progress(stage, done, total, best):
        if args.json or _quiet(args):
            return
        best_t = "" if best is None else (f"; best: tracking {best.tracking:.4g}, "
                                          f"noise gain {best.noise_gain:.4g}")
        line = f"tune {name}: {stage} {done}/{total}{best_t}"
        if tty:
            print("\r" + line[:110].ljust(110), end="", file=sys.stderr, flush=True)
        elif stage != shown["stage"] or done == total:
            print(line, file=sys.stderr, flush=True)
        shown["stage"] = stage
    res = tune(args.plant, goal=args.goal, structure=args.structure, budget_cpu=budget,
               board=args.board, clock_hz=clock, progress=progress)
    if tty and not args.json and not _quiet(args):
        print(file=sys.stderr)
    _clock(args).lap("tune")
    front_figure(res, figure)
    written = res.write_plant(args.write_plant, force=args.force) if args.write_plant else None
    if args.json:
        out = res.to_dict()
        out["figure"] = str(figure)
        out["written_plant"] = None if written is None else str(written)
        _print_json("tune", out)
        return 0
    if _quiet(args):
        print(f"tune {name}: {'PASS' if res.feasible else 'no design meets every constraint'}")
        return 0
    print(res.text())
    print(f"figure: {figure}" + (f"; plant file: {written}" if written else ""))
    return 0


# ---------------------------------------------------------------------- main
def _parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="ude-design",
        description="From a symbolic plant to a verified UDE-based controller in embedded C.",
    )
    parser.add_argument("--version", action="version", version=f"ude-design {__version__}")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    sub.required = True

    p = sub.add_parser("analyze", help="Lie derivatives, relative degree, zero dynamics, UDE form")
    p.add_argument("plant", metavar="PLANT", help="built-in name (wing-rock, srv02) or plant file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_cmd_analyze)

    p = sub.add_parser("design", help="gains, poles, eigenvalue sets (eq. 37 and the loop as implemented), margins, verdict")
    p.add_argument("plant", metavar="PLANT", help="built-in name (wing-rock, srv02) or plant file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("-o", "--plot", metavar="DIR",
                   help="write the pole maps and the loop figures (Bode, Nyquist, sensitivity) here")
    p.add_argument("--force", action="store_true",
                   help="write into a folder holding other files (they stay; none is replaced)")
    _add_figure_format(p)
    _add_design_options(p)
    p.set_defaults(func=_cmd_design)

    p = sub.add_parser("generate", help="write the C library of the design")
    p.add_argument("plant", metavar="PLANT", help="built-in name (wing-rock, srv02) or plant file")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    p.add_argument("--precision", choices=["float", "double"], default="double")
    p.add_argument("--force", action="store_true",
                   help="write into a folder holding other files (they stay; none is replaced)")
    p.add_argument("--json", action="store_true",
                   help="print what was written (files, sizes, SHA-256, content hash) as one JSON object")
    _add_design_options(p)
    p.set_defaults(func=_cmd_generate)

    p = sub.add_parser("verify", help="generated C against the symbolic model (host)")
    p.add_argument("plant", metavar="PLANT", help="built-in name (wing-rock, srv02) or plant file")
    p.add_argument("--precision", choices=["float", "double", "both"], default="both")
    p.add_argument("--library", metavar="DIR", help="verify this generated folder instead")
    p.add_argument("--samples", type=int, metavar="N", help="random samples (default [verify])")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    _add_design_options(p)
    p.set_defaults(func=_cmd_verify)

    p = sub.add_parser("run", help="the whole pipeline on one plant, with report")
    p.add_argument("plant", metavar="PLANT", help="built-in name (wing-rock, srv02) or plant file")
    p.add_argument("-o", "--output", metavar="DIR", help="output folder (default out/<name>/)")
    p.add_argument("--duration", metavar="SECONDS", help="simulation length (default [simulation])")
    p.add_argument("--no-target", action="store_true", help="skip the emulated-board verification")
    p.add_argument("--precision", choices=("both", "double", "float"), default="both",
                   help="the C libraries generated, verified and judged (default both: the "
                        "verdict also says whether float is enough)")
    p.add_argument("--clock-hz", metavar="HZ",
                   help="CPU clock the CPU load is judged at (default: the board's, 168e6)")
    p.add_argument("--force", action="store_true",
                   help="write into a folder holding other files (they stay; none is replaced)")
    _add_design_options(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("report", help="the simulated cases of plant files, with tables and figures "
                                      "(no plant: the paper's, sections 7 and 8.2)")
    p.add_argument("plants", metavar="PLANT", nargs="*",
                   help="built-in names or plant files (default: wing-rock srv02)")
    p.add_argument("-o", "--output", metavar="DIR", default="out/report", help="output folder")
    p.add_argument("--duration", metavar="SECONDS", help="shorten every case (default: as in the files)")
    p.add_argument("--force", action="store_true",
                   help="write into a folder holding other files (they stay; none is replaced)")
    _add_figure_format(p)
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("compare", help="the same plant and outer loop with several estimators "
                                       "(UDE, ESO, TDC), side by side")
    p.add_argument("plant", metavar="PLANT", help="built-in name (wing-rock, srv02) or plant file")
    p.add_argument("--structures", metavar="A,B:TUNING,...",
                   help="structures to compare, each optionally with a tuning (default: "
                        "observer_iol_udem:paper,observer_iol_udem:implemented,observer_iol_eso,iol_tdc)")
    p.add_argument("-o", "--output", metavar="DIR", help="output folder (default out/<name>_compare/)")
    p.add_argument("--duration", metavar="SECONDS", help="shorten every scenario")
    p.add_argument("--no-target", action="store_true", help="skip the Cortex-M4F size build")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--force", action="store_true",
                   help="write into a folder holding other files (they stay; none is replaced)")
    _add_figure_format(p)
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("target", help="cross build, PIL on QEMU, instructions, size and stack per board")
    p.add_argument("plant", metavar="PLANT", help="built-in name (wing-rock, srv02) or plant file")
    p.add_argument("--board", default="mps2-an386", metavar="BOARD",
                   help="mps2-an386 (M4F), mps2-an500 (M7), mps2-an385 (M3), microbit (M0) or all")
    p.add_argument("--precision", choices=["float", "double"],
                   help="library precision (default per board: double on the M7, float elsewhere)")
    p.add_argument("--clock-hz", metavar="HZ",
                   help="CPU clock for the CPU load (default per board: 168e6, 216e6, 72e6, 16e6)")
    p.add_argument("-o", "--output", metavar="DIR", help="keep the library, images and build files here")
    p.add_argument("--opt", default="-Os", choices=["-Os", "-O1", "-O2", "-O3"],
                   help="optimisation of every build (PIL, timing, size)")
    p.add_argument("--samples", type=int, metavar="N", help="PIL samples (default: the simulation, >= 1000)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--force", action="store_true",
                   help="write into a folder holding other files (they stay; none is replaced)")
    _add_design_options(p)
    p.set_defaults(func=_cmd_target)

    p = sub.add_parser("robustness", help="robustness campaign: Monte Carlo or grid over the [robustness] table")
    p.add_argument("plant", metavar="PLANT", help="built-in name (wing-rock, srv02) or plant file")
    p.add_argument("-o", "--output", metavar="DIR", help="output folder (default out/<name>_robustness/)")
    p.add_argument("--samples", metavar="N", help="Monte Carlo samples (default [robustness].samples)")
    p.add_argument("--seed", metavar="S", help="random seed (default [robustness].seed)")
    p.add_argument("--workers", metavar="N", help="worker processes (default: the number of cores)")
    p.add_argument("--scheduler", metavar="dask|tcp://HOST:PORT",
                   help="run on Dask: a local cluster of --workers processes, or a running scheduler")
    p.add_argument("--resume", action="store_true", help="continue an interrupted campaign in -o DIR")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--force", action="store_true",
                   help="write into a folder holding other files (they stay; none is replaced)")
    p.set_defaults(func=_cmd_robustness)

    p = sub.add_parser("tune", help="search the estimator's knobs against the sampled loop's "
                                    "checks, [robustness], the noise gain and a CPU budget")
    p.add_argument("plant", metavar="PLANT", help="built-in name (wing-rock, srv02) or plant file")
    p.add_argument("--goal", choices=("tracking", "noise", "balanced"),
                   help="what to minimise (default [tune].goal, else tracking)")
    p.add_argument("--structure", metavar="NAME", help=" | ".join(STRUCTURE_NAMES))
    p.add_argument("--write-plant", metavar="FILE",
                   help="write a copy of the plant file with the tuned [design] table")
    p.add_argument("--figure", metavar="FILE",
                   help="the front's figure, .png or .svg (default <name>_tune.png)")
    p.add_argument("--budget-cpu", metavar="PERCENT",
                   help="largest CPU load of the step on --board (needs the cross toolchain)")
    p.add_argument("--board", metavar="B", help="the board of --budget-cpu")
    p.add_argument("--clock-hz", metavar="F", help="the board's clock (default: the board's)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--force", action="store_true", help="replace existing output files")
    p.set_defaults(func=_cmd_tune)
    for p in sub.choices.values():
        _add_verbosity(p)
    return parser


def _add_verbosity(p) -> None:
    p.add_argument("--strict", action="store_true",
                   help="exit 1 on a WARN verdict too (docs/errors.md, \"Exit codes\")")
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true",
                   help="print only the verdict (errors and warnings still go to stderr)")
    g.add_argument("-v", "--verbose", action="store_true",
                   help="also print each stage's time, on stderr")


def _dash_values(parser: argparse.ArgumentParser, argv: Sequence[str]) -> list[str]:
    """``--opt -O2``, ``--outer-poles -1,-2`` as ``--opt=-O2``: a value that starts with
    ``-`` after an option that takes one, which argparse reads as an unknown option
    (it takes only plain negative numbers). A known option there stays an option, so
    ``--outer-poles --json`` is still "expected one argument"."""
    argv = list(argv)
    sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
    if sub is None or not argv or argv[0] not in sub.choices:
        return argv
    verb = sub.choices[argv[0]]
    known = {s for a in verb._actions for s in a.option_strings}
    takes_one = {s for a in verb._actions if a.option_strings and a.nargs is None
                 and isinstance(a, argparse._StoreAction) for s in a.option_strings}
    out, k = argv[:1], 1
    while k < len(argv):
        tok = argv[k]
        if tok == "--":
            out += argv[k:]
            break
        nxt = argv[k + 1] if k + 1 < len(argv) else None
        if (tok in takes_one and nxt is not None and nxt.startswith("-") and nxt != "--"
                and nxt not in known):
            out.append(f"{tok}={nxt}")
            k += 2
            continue
        out.append(tok)
        k += 1
    return out


def _check_plants(args: argparse.Namespace) -> None:
    """A PLANT that is neither a built-in name nor a file is refused before the verb
    imports the stages (sympy, casadi: seconds of CPU for a typing mistake)."""
    from .model.plantfile import resolve_plant_source
    plants = getattr(args, "plants", None) or []
    for spec in ([args.plant] if getattr(args, "plant", None) is not None else []) + list(plants):
        resolve_plant_source(spec)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ude-design``; returns the exit code."""
    parser = _parser()
    try:
        args = parser.parse_args(_dash_values(parser, sys.argv[1:] if argv is None else argv))
    except _ArgumentError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    args.clock = _Clock(args.verbose)
    try:
        _check_plants(args)
        return int(args.func(args) or 0)
    except UdeDesignError as exc:
        message = " ".join(str(exc).split())
        print(f"error: {message}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0
    except OSError as exc:
        # a full disk (or quota, read-only medium) anywhere a verb writes, the build
        # cache included: one line too (docs/errors.md)
        from .outdir import WRITE_ERRNOS, write_failure
        if exc.errno not in WRITE_ERRNOS:
            raise
        message = " ".join(str(write_failure(exc, exc.filename or "a file")).split())
        print(f"error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


#: The exit code of :func:`entry`'s run, once :func:`main` has returned it.
_EXIT_CODE: list = []


def _is_the_command() -> bool:
    """Whether this process is the ``ude-design`` command itself: started as the console
    script or as ``python -m ude_design`` (``sys.argv[0]``), not a program that calls
    :func:`entry` in its own process."""
    path = sys.argv[0] if sys.argv else ""
    name = os.path.basename(path)
    if name == "__main__.py":
        return os.path.basename(os.path.dirname(path)) == "ude_design"
    return name in ("ude-design", "ude-design.exe")


def _exit_without_teardown() -> None:
    """The last exit handler of the ``ude-design`` process: once :func:`main` has
    returned, flush the standard streams and end the process without the interpreter's
    teardown (module by module, the objects of SymPy, CasADi, SciPy and Matplotlib
    freed one at a time: 0.15-0.35 s, against a 1 s ``design``).

    :func:`entry` registers it before :func:`main` runs, so every handler registered
    later (temporary folders, child processes, figure managers) runs before it, as
    exit handlers run last registered first; the logging module's, registered when it
    was imported, is called here. Every file a verb writes is closed by then. Without
    a code (an interrupt, or an error that escaped :func:`main`) the exit is Python's
    own, traceback included. Output that cannot be written at the last flush ends the
    command as a write error does (one line, exit 2; a closed pipe, as ``| head``
    makes, keeps the code, as :func:`main` does).
    """
    if not _EXIT_CODE:
        return
    code = _EXIT_CODE[0]
    if "logging" in sys.modules:
        sys.modules["logging"].shutdown()
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        pass
    except OSError as exc:
        from .outdir import write_failure
        message = " ".join(str(write_failure(exc, "the standard output")).split())
        try:
            print(f"error: {message}", file=sys.stderr)
        except (OSError, ValueError):
            pass
        code = 2
    except ValueError:                      # a closed stream: nothing to keep
        pass
    try:
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
    os._exit(code)


def entry() -> None:
    """The ``ude-design`` console command (and ``python -m ude_design``): :func:`main`
    on ``sys.argv``, its code as the process's exit status, and, when the process is
    the command itself, an exit that skips the interpreter's teardown
    (:func:`_exit_without_teardown`). A program calling the tool from Python calls
    :func:`main`, which returns the code and exits nothing; one that calls
    :func:`entry` in its own process gets a plain ``SystemExit``."""
    command = _is_the_command()
    if command:
        import atexit
        atexit.register(_exit_without_teardown)
    code = main()
    if command:
        _EXIT_CODE.append(code)
    sys.exit(code)


if __name__ == "__main__":  # pragma: no cover
    entry()
