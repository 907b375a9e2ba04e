"""The main job: ``ude-design run PLANT [-o DIR]``.

Analyse -> design -> stability -> generate C (double and float, or the one
``precision`` names) -> compile ->
verify on the host -> verify on the emulated Cortex-M4F (when its toolchain is
installed) -> simulate the plant file's ``[simulation]`` -> report. ``DIR``
(default ``out/<name>/``) receives::

    c/double/, c/float/     the C libraries (header, source, manifest, Makefile fragment, example);
                            only the one of ``precision="double"`` / ``"float"``
    design.json             the design and stability analysis (as ``design --json``)
    metrics.json            tracking metrics of the simulation ({"cases": [...]}, each with its verdict)
    verification.json       host and target verification results
    summary.json            {"verdict": "PASS" | "WARN" | "FAIL", "reasons": [...], ...}
    report.md, *.png        the report with figures and tables (the case, the pole maps,
                            the loop at each input: docs/figures.md)
    report.html             report.md as one self-contained page, the figures embedded

Each stage prints a line when it starts (what it times) and one with its time when
it ends (:class:`_Stages`); a stage above :data:`SLOW_STAGE` seconds also names the
samples it ran and the key that shortens it. The figures are a stage of their own;
the design figures are drawn alongside, in a forked child, from the stability stage on
(:mod:`ude_design.report.alongside`), and collected there. The times are in
``summary.json``'s ``timings`` (seconds, wall clock).

One verdict per run (:mod:`ude_design.verdict`); ``ude-design run`` exits 1 on FAIL.
With both precisions (the default) the verdict also judges whether float is enough
for the design; a target without a single-precision FPU, or with a double one, asks
for ``precision="double"`` and is then judged on the double library alone (the
emulated board runs it in software double).
The folder is built beside ``DIR`` under a temporary name and renamed into place
when the run completes (PASS, WARN or FAIL: a FAIL keeps its evidence); a user
error or a crash leaves nothing behind. In an existing ``DIR`` only the files of an
earlier run of the same plant are replaced (its manifest lists them); a folder holding
anything else is refused unless ``force`` (:mod:`ude_design.outdir`).
"""

from __future__ import annotations

import time
import warnings
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

from .codegen.clib import load_controller
from .codegen.export import generate_library, write_library
from .report.figures import case_figure
from .sim.metrics import case_metrics
from .pipeline import design_of
from .model.plantfile import load_plant_file
from .jsonout import document, dumps
from .outdir import check_output_target, output_folder
from .report.cases import CaseOutcome, _output_units, eigen_table, metrics_table
from .report.alongside import Alongside
from .report.design_figures import design_figures
from .report.html import write_report_html
from .sim.scenario import scenario_from_table, with_duration
from .sim.simulate import simulate
from .design import structures
from .design.stability import (SET_LABELS, analyze_stability, margins_label, margins_text,
                               max_stable_text)
from .report.summary import design_dict, fmt_eigs
from .target.cross import find_toolchain, install_hint
from .verdict import run_verdict
from .verify.host import VerifySettings, verify_library

__all__ = ["run_main"]


PRECISIONS = {"both": ("double", "float"), "double": ("double",), "float": ("float",)}
#: A stage longer than this (seconds) also prints its samples and the key that shortens it.
SLOW_STAGE = 10.0


class _Stages:
    """The stage lines of a run: ``[  t s] <what the stage times>`` as a stage starts,
    ``        <what>: <its time> s`` as it ends, and the times in ``timings``."""

    def __init__(self, progress, t_start: float, timings: dict) -> None:
        self.progress, self.t_start, self.timings = progress, t_start, timings

    @contextmanager
    def __call__(self, key: str, label: str):
        """Time one stage; the body may set ``info["samples"]`` and ``info["shorten"]``
        (what it ran, the key that shortens it) for a slow stage's line."""
        t0 = time.perf_counter()
        self.progress(f"[{t0 - self.t_start:5.1f} s] {label}")
        info: dict = {}
        yield info
        dt = time.perf_counter() - t0
        self.timings[key] = self.timings.get(key, 0.0) + dt
        line = f"{'':9}{label}: {dt:.1f} s"
        if dt > SLOW_STAGE and info.get("samples"):
            line += f" ({info['samples']}; shorten with {info['shorten']})" if info.get("shorten") \
                else f" ({info['samples']})"
        self.progress(line)


def run_main(plant: str, out_dir=None, *, progress=print, duration: float | None = None,
             verify_samples: int | None = None, target: bool = True, precision: str = "both",
             force: bool = False, clock_hz: float | None = None, **overrides) -> dict:
    """Run the whole pipeline; returns the summary dict (also written as files).

    ``precision``: ``"both"`` (default), ``"double"`` or ``"float"``, the C libraries
    generated, verified and judged (module docstring). ``force``: write into a folder
    holding other files (they stay, none is replaced: :mod:`ude_design.outdir`).
    ``clock_hz``: the board's CPU clock the CPU load is judged at (default: the board's)."""
    from .errors import VerificationError
    if precision not in PRECISIONS:
        raise VerificationError(f"--precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    t_start = time.perf_counter()
    pf = load_plant_file(plant)
    name = pf.plant.name
    # every table is read before anything is written: a bad input leaves no half-written folder
    scenario = scenario_from_table(pf.simulation, pf.plant)
    if duration is not None:
        scenario = with_duration(scenario, duration)
    settings = VerifySettings.from_plant_file(pf)
    if verify_samples:
        settings = replace(settings, samples=verify_samples)
    final = Path(out_dir) if out_dir else Path("out") / name
    check_output_target(final, verb="run", name=name, force=force)
    timings: dict = {}
    stage = _Stages(progress, t_start, timings)
    with stage("analyse_design", f"analyse {name} and design its controller"):
        d = design_of(pf, **overrides)
    with stage("stability", "stability analysis (continuous and sampled sets, margins, "
               "largest stable sample times)"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            st = analyze_stability(d)
    with output_folder(final, verb="run", name=name, force=force) as out, \
            Alongside(design_figures, d, st, out, stem=name) as design_figs_job:
        # the design figures need only d and st: drawn in a child process while the C is
        # generated and verified (ude_design.report.alongside), collected in the figures stage
        summary = _run_stages(pf, d, st, scenario, settings, out, final, target, progress, stage,
                              timings, t_start, design_figs_job, PRECISIONS[precision], clock_hz)
    return summary


def _run_stages(pf, d, st, scenario, settings, out, final, target, progress, stage, timings,
                t_start, design_figs_job, precisions=("double", "float"), clock_hz=None) -> dict:
    name = pf.plant.name
    an = d.analysis
    (out / "design.json").write_text(dumps("design", design_dict(d, st)))

    tu = pf.plant.time_unit
    T = d.sample_time
    with stage("generate", f"generate the C ({', '.join(precisions)})"):
        libs = {}
        for prec in precisions:
            lib_dir = out / "c" / prec
            write_library(generate_library(d, prec), lib_dir)
            libs[prec] = lib_dir

    n_loop = (settings.closed_loop_samples if settings.duration is None
              else int(round(settings.duration / T)))
    with stage("verify_host", "compile and verify on the host (step equivalence "
               f"{settings.samples} samples, closed loop {n_loop} samples"
               + (", float replay" if "float" in precisions else "") + f", per precision)") as info:
        host = {}
        for prec, lib_dir in libs.items():
            host[prec] = verify_library(d, load_controller(lib_dir), settings,
                                        stable=st.stable["discrete"], scenario=scenario)
        info["samples"] = (f"{len(libs)} x ({settings.samples} step-equivalence + {n_loop} "
                           "closed-loop samples)")
        info["shorten"] = ("[verify].samples, [verify].closed_loop_samples"
                           + (" (or [verify].duration)" if settings.duration is not None else ""))

    target_result = None
    tc = find_toolchain()
    if target and tc is not None:
        from .verify.pil import pil_verify, timing_figures
        pil_prec = "float" if "float" in libs else "double"
        with stage("verify_target", f"verify the {pil_prec} library on the emulated Cortex-M4F "
                   "(QEMU mps2-an386: build, replay, compare)") as info:
            target_result = pil_verify(d, scenario, precision=pil_prec, lib_dir=libs[pil_prec],
                                       clock_hz=clock_hz)
            info["samples"] = f"{target_result.samples} replayed samples"
            info["shorten"] = "[simulation].duration or --duration (or --no-target)"
        target_note = (f"PIL on mps2-an386: {target_result.summary()}"
                       f"; {timing_figures(target_result)[1]}")
    elif not target:
        target_note = "emulated-board verification not requested (--no-target)"
    else:
        target_note = "emulated-board verification skipped: " + install_hint()
    sim_prec = "double" if "double" in libs else "float"
    n_sim = int(round(scenario.duration / T))
    with stage("simulate", f"simulate {scenario.duration:g} {tu} ({n_sim} samples) with the "
               f"generated {sim_prec} C in the loop") as info:
        res = simulate(d, scenario, precision=sim_prec, lib_dir=libs[sim_prec])
        met = case_metrics(res, "main", name, output_units=_output_units(pf.plant), time_unit=tu)
        info["samples"] = f"{n_sim} samples"
        info["shorten"] = "[simulation].duration or --duration"
    fig = out / f"{name}_main.png"
    with stage("figures", "draw the case figure; collect the pole maps and the loop at each "
               "input, drawn alongside since the stability stage"):
        case_figure(d, res, fig, f"{name}: {scenario.title} ({d.structure})")
        design_figs = design_figs_job.result()
    (out / "metrics.json").write_text(dumps("metrics", {"cases": [met]}))

    verification = {
        "host": {p: r.to_dict() for p, r in host.items()},
        "target": None if target_result is None else {
            **target_result.to_dict(), "timing": timing_figures(target_result)[0]},
        "target_note": target_note,
    }
    # the float replay of the PIL sequence (docs/codegen.md): float is not enough when it fails
    replay = host["float"].replay if "float" in host else None
    float_ok = None if replay is None or not replay.ran else replay.passed
    float_reason = "; ".join(f[len("replay "):] for f in replay.failed) if replay is not None else ""
    (out / "verification.json").write_text(dumps("verification", verification))
    passed = all(r.passed for r in host.values()) and (target_result is None or target_result.passed)
    verdict = run_verdict(d, st, host=host, target=target_result,
                          target_diverged=bool(target_result is not None
                                               and target_result.trajectory_diverged),
                          cases=[(scenario, met, res)], float_ok=float_ok, float_reason=float_reason,
                          timing=None if target_result is None else target_result.timing,
                          timing_board=None if target_result is None else target_result.board,
                          notes=() if target_result is not None and target_result.timing is not None
                          else ["CPU load not judged: " + (target_note if target_result is None
                                                            else "the target run gave no timing")])

    with stage("report", "write report.md"):
        o = CaseOutcome(name, scenario, "{}", met, fig.name, design=d, stability=st)
        g = d.gains_dict()
        (out / "report.md").write_text(_report_md(pf, d, st, o, host, target_result, target_note,
                                                  scenario, verdict, fig.name,
                                                  [p.name for p in design_figs]))
        write_report_html(out, f"ude-design run: {name} ({d.structure})")

    total = time.perf_counter() - t_start
    summary = {
        "verdict": verdict.verdict, "reasons": list(verdict.reasons), "notes": list(verdict.notes),
        "name": name, "structure": d.structure, "relative_degree": list(an.relative_degree),
        "gains": g,
        "eigenvalues": {k: None if v is None else list(v) for k, v in st.eigenvalue_sets().items()},
        "stable": st.stable, "verdict_sets": list(st.verdict_sets),
        "margins": st.margins,
        **({} if st.margins_continuous is None else {"margins_continuous": st.margins_continuous}),
        "checks": [dict(c) for c in st.checks],
        "simulation_checks": [c.to_dict() for c in verdict.simulation_checks],
        "verification_passed": passed, "target": target_note, "precisions": list(precisions),
        "metrics": {k: met[k] for k in ("max_abs_error_after_transient", "rms_error", "peak_abs_u",
                                        "rms_d_error", "verdict")},
        "out_dir": str(final), "seconds": total, "timings": timings,
    }
    summary = document("summary", summary)
    (out / "summary.json").write_text(dumps("summary", summary))
    progress("")
    progress(f"{name}: {d.structure}, relative degree {list(an.relative_degree)}")
    progress(f"  gains: m = {g['m']}, L = {g['L']}, tau = {g['tau']}, b0 = {g['b0']}")
    width = max(len(v) for v in SET_LABELS.values())
    progress(f"  eigenvalues (rad/{tu}; sampled sets in the z-plane):")
    for key, label in SET_LABELS.items():
        extra = " (z)" if key.startswith("discrete") else ""
        if st.stable[key] is None:
            progress(f"  {(label + extra + ':'):<{width + 6}} not defined")
            continue
        progress(f"  {(label + extra + ':'):<{width + 6}} {fmt_eigs(st.eigenvalue_sets()[key])}"
                 f"{'' if st.stable[key] else '  [UNSTABLE]'}")
    progress(f"  margins at the plant input, {margins_label(st.margins, tu)}: "
             f"{margins_text(st.margins, tu)}")
    if st.margins_continuous is not None:
        progress(f"    beside them, the continuous loop's: {margins_text(st.margins_continuous, tu)}")
    progress("  verification: host " + ", ".join(
        f"{p} pass" if r.passed else f"{p} FAIL ({'; '.join(r.failed)})" for p, r in host.items()))
    progress(f"  {target_note}")
    m_ = summary["metrics"]

    def g4(v):
        return "n/a" if v is None else f"{v:.4g}"
    names = pf.plant.output_names
    refs = (scenario.references[0].text if len(names) == 1 else
            ", ".join(f"{o} = {r.text}" for o, r in zip(names, scenario.references)))
    progress(f"  simulation ({scenario.duration:g} {tu}, {refs}): max|e| after "
             f"transient {g4(m_['max_abs_error_after_transient'])} ({met['window']}), RMS e "
             f"{g4(m_['rms_error'])}, peak |u| {g4(m_['peak_abs_u'])}, RMS(d - d_hat) "
             f"{g4(m_['rms_d_error'])}: {m_['verdict']}")
    progress(f"  files: {final}/ (report.md, report.html, summary.json, design.json, metrics.json, "
             f"verification.json, {', '.join(f'c/{p}/' for p in precisions)})")
    progress(f"  done in {total:.1f} s")
    progress(f"verdict: {verdict.verdict}")
    for r in verdict.reasons:
        progress(f"  - {r}")
    for r in verdict.notes:
        progress(f"  note: {r}")
    return summary


def _report_md(pf, d, st, o, host, target_result, target_note, scenario, verdict, fig,
               design_figs=()) -> str:
    name = d.name
    an = d.analysis
    g = d.gains_dict()
    tu = d.plant.time_unit
    lines = [f"# {name}: {d.structure}", "", pf.description, "",
             f"**Verdict: {verdict.verdict}**", ""]
    lines += [f"- {r}" for r in verdict.reasons]
    lines += [f"- note: {r}" for r in verdict.notes]
    lines += ["",
              f"- relative degree {list(an.relative_degree)}; a_bar = {g['a_bar']}, b0 = {g['b0']}",
              f"- outer gains m = {g['m']}; "
              + (f"observer gains L = {g['L']}; tau = {g['tau']}" if (g["L"] or g["tau"]) else
                 f"estimator: {structures.of(d).summary}"),
              f"- sample time {d.sample_time:g} {tu}, {d.discretization}; recommended "
              + (f"{st.recommended_sample_time:g} {tu}" if st.recommended_sample_time else "none found")
              + "; largest stable (nominal plant): " + max_stable_text(st.max_stable_sample_time, tu),
              f"- margins at the plant input (nominal plant), {margins_label(st.margins, tu)}: "
              + margins_text(st.margins, tu),
              *([f"- beside them, the continuous loop's: {margins_text(st.margins_continuous, tu)}"]
                if st.margins_continuous is not None else []),
              "", "## Eigenvalues", "", *eigen_table({"{}": (d, st)}, [o]), "",
              *[f"- {n}" for n in st.notes], "",
              "## Verification", "",
              "| check | precision | measured | bound | verdict |", "|---|---|---|---|---|"]
    for prec, r in host.items():
        lines.append(f"| step equivalence ({r.step.samples} samples) | {prec} | {r.step.max_rel_err:.3g} "
                     f"| {r.step.bound:g} | {'pass' if r.step.passed else 'FAIL'} |")
        c = r.closed_loop
        if c.ran:
            lines.append(f"| closed loop {c.duration:g} {tu}, max abs du | {prec} | {c.max_abs_u_diff:.3g} | "
                         f"{c.bound_abs:.3g} | {'pass' if c.passed else 'FAIL'} |")
    if target_result is not None:
        lines.append(f"| PIL replay on mps2-an386 ({target_result.samples} samples), max abs du | "
                     f"{target_result.precision} | "
                     f"{target_result.max_abs_u_diff:.3g} | {target_result.bound_u:.3g} "
                     f"| {'pass' if target_result.passed else 'FAIL'} |")
    checks = ["| check | output or input | value (% of scale) | threshold (%) | verdict |",
              "|---|---|---|---|---|"]
    for c in verdict.simulation_checks:
        checks.append(f"| {c.check} | {c.signal} | "
                      + ("n/a" if c.value is None else f"{c.value:.4g}")
                      + f" | {c.threshold:g} | {'pass' if c.passed else 'WARN'} |")
    lines += ["", target_note, "", "## Simulation", "", scenario.title + f" ({scenario.references[0].text})",
              "", *metrics_table([o]), "", "Transient checks (`[simulation.checks]`, docs/simulation.md):",
              "", *checks, "", f"![main]({fig})", "",
              "## Design figures", "", *[f"![{Path(f).stem}]({f})" for f in design_figs], "",
              "## Files", "", f"- {', '.join(f'`c/{p}/`' for p in host)}: the C libraries "
              "(see their headers)",
              "- `summary.json` (the verdict), `design.json`, `metrics.json`, `verification.json`", ""]
    return "\n".join(lines) + "\n"
