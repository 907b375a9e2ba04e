"""``ude-design compare PLANT``: one IOL core, several estimators, side by side.

Every row is the plant file's design (the same outer loop, sample time and
discretisation) with another structure and estimator, each tuned the way its own
community tunes it at the same nominal estimator bandwidth ``w_o``
(:attr:`~ude_design.design.structures.base.Structure.tunings`). The default rows:

``observer_iol_udem``, ``paper``
    the paper's UDE: observer poles at ``-w_o`` x ``lambda``, ``tau = 1/w_o``;
``observer_iol_udem``, ``implemented``
    its implemented estimator (observer and UDE together) at ``-w_o`` x ``(lambda + 1)``;
``observer_iol_eso``, ``bandwidth``
    Gao's ESO: all ``lambda + 1`` poles at ``-w_o``;
``iol_tdc``, ``sample_time``
    time-delay control at the design's ``T``.

At the same implemented poles the UDE and the ESO are the same loop
(:mod:`ude_design.design.equivalence`), so the second and third rows agree.

``w_o`` (per output) is the plant file's own estimator bandwidth: the slowest
requested observer pole (``observer`` table, or the default placement), else
``1/tau`` of a UDE filter, else the default bandwidth of
:func:`~ude_design.design.structures.base.default_bandwidth`.

Each row runs the plant file's top-level ``[simulation]`` scenario and its named
cases with the generated C (double) in the loop; cases that set their own
structure or estimator (``structure``, ``observer_poles``, ``implemented_poles``,
``tau``) are skipped. Per row: the tracking metrics of :mod:`ude_design.sim.metrics`
(of the top-level scenario, and per case), the noise gain and margins of the
stability analysis (the sampled nominal-plant loop; the continuous loop's margins
beside them where a continuous loop exists), the
linear verdict, and on the Cortex-M4F (float, ``-Os``, when ``arm-none-eabi-gcc``
and QEMU are installed) the ``.text`` bytes of ``init`` + ``step`` and the
instructions per step (mean and max of a 1000-sample replay of the top-level
scenario, :func:`ude_design.verify.pil.pil_verify`'s timing); null otherwise, with
a note.

``-o DIR`` (default ``out/<name>_compare/``) receives ``compare.json`` (what
``--json`` prints), ``compare.md`` and one overlaid figure per case.
"""

from __future__ import annotations

import tempfile
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .design import structures
from .design.load import analysis_of
from .design.spec import Design, DesignSpec, design as make_design
from .design.stability import Stability, analyze_stability
from .errors import DesignError, UdeDesignError
from .jsonout import dumps
from .model.plantfile import load_plant_file
from .outdir import check_output_target, output_folder
from .sim.metrics import case_metrics
from .sim.scenario import cases_from_table, scenario_from_table, with_duration
from .sim.simulate import Simulator

__all__ = ["DEFAULT_ROWS", "SKIP_KEYS", "CompareRow", "CompareResult", "parse_rows", "row_verdict",
           "nominal_bandwidth", "row_design", "compare", "compare_main", "result_dict",
           "result_text"]

DEFAULT_ROWS = (("observer_iol_udem", "paper"), ("observer_iol_udem", "implemented"),
                ("observer_iol_eso", "bandwidth"), ("iol_tdc", "sample_time"))

#: Case overrides that set a case's own structure or estimator: such cases are skipped.
SKIP_KEYS = ("structure", "observer_poles", "implemented_poles", "tau")

#: The metrics shown per row (the top-level scenario's).
METRICS = ("max_abs_error_after_transient", "rms_error", "peak_abs_u", "rms_d_error")

TIMING_NOTE = ("on the Cortex-M4F (mps2-an386, float, -Os): text_bytes of init + step; "
               "instructions per step, mean and max over a 1000-sample replay of the top-level "
               "scenario with the fault path (QEMU instruction counts)")


@dataclass(frozen=True)
class CompareRow:
    """One structure and tuning, designed, analysed, generated and simulated."""

    structure: str
    tuning: str
    design: Design | None = field(repr=False, default=None)      # None for a refused row
    stability: Stability | None = field(repr=False, default=None)
    cases: tuple = ()                 # case metrics dicts, the top-level scenario first
    results: tuple = field(repr=False, default=())
    text_bytes: object = None
    instructions_per_step: object = None
    error: str | None = None


@dataclass(frozen=True)
class CompareResult:
    plant: str
    w_o: tuple
    sample_time: float
    rows: tuple
    scenarios: tuple
    skipped: tuple
    notes: tuple
    time_unit: str = "s"          # [plant].time_unit: the unit of T, the rates and delays


def parse_rows(text: str | None) -> list:
    """``"a,b:tuning,c"`` as ``[(structure, tuning), ...]`` (default tunings filled in).

    Raises
    ------
    DesignError
        An unknown structure or tuning, a row listed twice, or an empty list.
    """
    if text is None:
        return list(DEFAULT_ROWS)
    rows = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            raise DesignError(f"--structures {text!r}: an empty entry; give names such as "
                              f"{','.join(structures.names()[3:])}")
        name, _, tuning = part.partition(":")
        st = structures.get(name.strip(), "--structures: structure")
        tuning = tuning.strip() or next(iter(st.tunings))
        if tuning not in st.tunings:
            raise DesignError(f"--structures: {name} has no tuning {tuning!r}; valid: "
                              + ", ".join(st.tunings))
        if (st.name, tuning) in rows:
            raise DesignError(f"--structures: {st.name}:{tuning} is listed twice; give each row once")
        rows.append((st.name, tuning))
    return rows


def nominal_bandwidth(design) -> list:
    """The nominal estimator bandwidth ``w_o`` of each output of ``design`` (module docstring)."""
    from .design.structures.base import EstimatorRequest, default_bandwidth
    out = []
    for i, lam in enumerate(design.analysis.relative_degree):
        req = design.observer_requested[i] if i < len(design.observer_requested) else ()
        if req:
            out.append(float(min(abs(complex(p)) for p in req)))
        elif design.uses_ude and i < len(design.tau):
            out.append(1.0 / float(design.tau[i]))
        else:
            r = EstimatorRequest(analysis=design.analysis, i=i, lam=lam,
                                 a_bar=tuple(design.analysis.ude_form.a_bar[i]), observer=None,
                                 tau=None, order=1, outer_poles=tuple(design.outer_requested[i]),
                                 sample_time=design.sample_time, allow_unstable=False, where="",
                                 where_ude="")
            out.append(default_bandwidth(r))
    return out


def row_design(pf, analysis, structure: str, tuning: str, w_o, *, overrides=None, origin=None):
    """The design of one row: ``pf``'s ``[design]`` with ``structure`` tuned at ``w_o``.

    ``overrides``: the case's other design overrides (outer poles, sample time,
    discretisation), applied to every row alike.
    """
    st = structures.get(structure)
    spec = DesignSpec.from_table(pf.design).with_overrides(structure=structure, origin=origin,
                                                           **(overrides or {}))
    lams = analysis.relative_degree
    tables = [st.tuned(tuning, float(w_o[i]), lam) for i, lam in enumerate(lams)]
    obs = [t[0] for t in tables]
    base_ude = spec.ude if isinstance(spec.ude, list) else [spec.ude] * len(lams)
    udes = []
    for (o, extra), u in zip(tables, base_ude):
        u = dict(u or {})
        if o is not None and "implemented_poles" in o:
            u.pop("tau", None)
        u.update(extra)
        udes.append({k: v for k, v in u.items() if k in st.ude_keys} or None)
    if len(lams) == 1:
        spec = replace(spec, observer=obs[0], ude=udes[0])
    else:
        spec = replace(spec, observer=None if all(o is None for o in obs) else obs,
                       ude=None if all(u is None for u in udes) else udes)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return make_design(analysis, spec)


def _target_numbers(design, scenario, work: Path) -> tuple:
    """``(text_bytes, instructions per step {"mean", "max"})`` of the float library on the
    Cortex-M4F (``-Os``); ``(None, None)`` without the toolchain."""
    from .codegen.export import generate_library, write_library
    from .target.cross import find_toolchain, size_report
    from .verify.pil import pil_verify
    if find_toolchain() is None:
        return None, None
    lib = work / "float"
    write_library(generate_library(design, "float"), lib)
    size = int(size_report(lib, design.name, work / "size").text_bytes)
    insns = None
    try:
        pil = pil_verify(design, scenario, lib_dir=lib, work_dir=work / "pil", samples=1000,
                         precision="float")
        if pil.timing is not None:
            insns = {"mean": float(pil.timing.step["mean"]), "max": int(pil.timing.step["max"])}
    except UdeDesignError:
        insns = None
    return size, insns


def compare(plant: str, *, rows: Sequence[tuple[str, str]] | None = None,
            duration: float | None = None, progress: Callable[[str], object] | None = None,
            target: bool = True) -> CompareResult:
    """Design, analyse, generate and simulate every row (module docstring).

    Parameters
    ----------
    plant : str
        A built-in plant name or a plant file.
    rows : list of (str, str), optional
        ``(structure, tuning)`` pairs (default :data:`DEFAULT_ROWS`).
    duration : float, optional
        Shorten every scenario.
    progress : callable, optional
        Called with one line per step.
    target : bool
        Measure the Cortex-M4F size when the toolchain is installed.

    Returns
    -------
    CompareResult
        A row whose design is refused carries the error's text instead.

    Raises
    ------
    UdeDesignError
        The plant file or its ``[design]`` / ``[simulation]`` tables are invalid (the
        base design, which fixes ``w_o``, is refused).
    """
    say = progress or (lambda _line: None)
    pf = load_plant_file(plant)
    analysis = analysis_of(pf)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        base = make_design(analysis, DesignSpec.from_table(pf.design))
    w_o = nominal_bandwidth(base)
    main = scenario_from_table(pf.simulation, pf.plant)
    scenarios, skipped = [main], []
    for sc in cases_from_table(pf.simulation, pf.plant):
        if any(k in sc.overrides for k in SKIP_KEYS):
            skipped.append(sc.name)
        else:
            scenarios.append(sc)
    if duration is not None:
        scenarios = [with_duration(sc, duration) for sc in scenarios]
    out_rows = []
    for structure, tuning in (rows or DEFAULT_ROWS):
        say(f"  {structure} ({tuning})")
        try:
            d = row_design(pf, analysis, structure, tuning, w_o)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                st = analyze_stability(d)
        except UdeDesignError as exc:
            out_rows.append(CompareRow(structure, tuning, error=" ".join(str(exc).split())))
            continue
        metrics, results = [], []
        sims: dict = {}
        for sc in scenarios:
            dd = d if not sc.overrides else row_design(pf, analysis, structure, tuning, w_o,
                                                       overrides=sc.overrides,
                                                       origin=f"[[simulation.cases]] {sc.name!r}")
            key = (id(dd), sc.plant)
            if key not in sims:
                sims[key] = Simulator(dd, sc.plant)
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = sims[key].run(sc)
            results.append(res)
            metrics.append(case_metrics(res, sc.name, pf.plant.name, time_unit=pf.plant.time_unit))
        size = insns = None
        if target:
            with tempfile.TemporaryDirectory(prefix="ude_compare_") as tmp:
                size, insns = _target_numbers(d, scenarios[0], Path(tmp))
        out_rows.append(CompareRow(structure, tuning, design=d, stability=st, cases=tuple(metrics),
                                   results=tuple(results), text_bytes=size,
                                   instructions_per_step=insns))
    notes = []
    ok_rows = [r for r in out_rows if r.error is None]
    if not target:
        notes.append("text_bytes and instructions per step: not measured (--no-target)")
    elif all(r.text_bytes is None for r in ok_rows):
        notes.append("text_bytes and instructions per step: arm-none-eabi-gcc is not installed")
    else:
        notes.append(TIMING_NOTE)
    notes += _same_loops(out_rows)
    return CompareResult(plant=pf.plant.name, time_unit=pf.plant.time_unit, w_o=tuple(w_o),
                         sample_time=base.sample_time,
                         rows=tuple(out_rows), scenarios=tuple(scenarios), skipped=tuple(skipped),
                         notes=tuple(notes))


def _same_loops(rows) -> list:
    """A note for each pair of rows whose loops (nominal plant) have the same eigenvalues:
    with the trajectories' largest relative difference."""
    from .design.equivalence import trajectory_agreement
    from .design.stability import _close_sets
    ok = [r for r in rows if r.error is None]
    out = []
    for a in range(len(ok)):
        for b in range(a + 1, len(ok)):
            r, s = ok[a], ok[b]
            key = "discrete_nominal_plant"
            if not _close_sets(getattr(r.stability, key), getattr(s.stability, key), rel=1e-9):
                continue
            agree = max((trajectory_agreement(x, y) for x, y in zip(r.results, s.results)), default=0.0)
            out.append(f"{r.structure} ({r.tuning}) and {s.structure} ({s.tuning}) have the same "
                       f"closed loop (sampled nominal-plant eigenvalues within 1e-9): their "
                       f"trajectories agree within {agree:.2g} relative")
    return out


def _fin(v):
    return None if v is None or not np.isfinite(v) else float(v)


def row_verdict(row: CompareRow, scenarios) -> str:
    """The run verdict (:func:`ude_design.verdict.run_verdict`) of one row: its linear
    verdict and its simulated cases; ``"FAIL"`` for a refused row."""
    from .verdict import run_verdict
    if row.error is not None or row.design is None or row.stability is None:
        return "FAIL"
    return run_verdict(row.design, row.stability,
                       cases=list(zip(scenarios, row.cases, row.results))).verdict


def row_dict(row: CompareRow) -> dict:
    """One entry of ``{"structures": [...]}``."""
    out = {"structure": row.structure, "tuning": row.tuning,
           "tuning_text": structures.get(row.structure).tunings.get(row.tuning, "")}
    if row.error is not None:
        out["error"] = row.error
        return out
    d, st = row.design, row.stability
    assert d is not None and st is not None     # a row that is not refused was designed
    main = row.cases[0] if row.cases else {}
    out.update({k: main.get(k) for k in METRICS})
    mg = st.margins
    level, reasons = st.verdict()
    out.update({
        "verdict": main.get("verdict"),
        "noise_gain": _fin(mg.get("noise_gain")),
        "margins": _margin_row(mg),
        **({} if st.margins_continuous is None else
           {"margins_continuous": _margin_row(st.margins_continuous)}),
        "linear_verdict": level, "linear_reasons": reasons,
        "text_bytes": row.text_bytes,
        "instructions_per_step": row.instructions_per_step,
        "gains": d.gains_dict(),
        "estimator_poles": [[[z.real, z.imag] for z in p] for p in d.observer_requested],
        "cases": [dict(c) for c in row.cases],
    })
    return out


def _margin_row(mg: dict) -> dict:
    """The margins of one row: the loop they belong to (its method, form and delay when
    sampled), whether they are defined (an unstable loop has none) and the four margins."""
    out = {k: mg[k] for k in ("loop", "method", "observer_form", "computation_delay",
                              "sample_time", "defined", "reason") if k in mg}
    if mg.get("defined", True):
        out.update({k: mg.get(k) for k in ("gain_db", "gain_reduction_db", "phase_deg", "delay_s")})
    return out


def _m(mg: dict, key: str, fmt: str = ".3g") -> str:
    """One margin for the table: ``unstable`` when the loop has none, ``inf`` for None."""
    if not mg.get("defined", True):
        return "unstable"
    v = mg.get(key)
    return "inf" if v is None else f"{v:{fmt}}"


def _cont(d: dict) -> str:
    """The continuous loop's gain / phase margin of a row (``-``: no continuous loop)."""
    mc = d.get("margins_continuous")
    if mc is None:
        return "-"
    if not mc.get("defined", True):
        return "unstable"
    return f"{_m(mc, 'gain_db')}/{_m(mc, 'phase_deg')}"


def result_dict(res: CompareResult) -> dict:
    """What ``ude-design compare --json`` prints."""
    return {"plant": res.plant, "w_o": list(res.w_o), "sample_time": res.sample_time,
            "scenarios": [s.name for s in res.scenarios], "skipped_cases": list(res.skipped),
            "structures": [row_dict(r) for r in res.rows], "notes": list(res.notes)}


def _g(v, fmt=".4g", unit=""):
    return "-" if v is None else f"{v:{fmt}}{unit}"


def _insn(d: dict) -> str:
    v = d.get("instructions_per_step")
    return "-" if v is None else f"{v['mean']:.0f}"


def result_text(res: CompareResult) -> str:
    """The side-by-side table."""
    head = (f"{'structure':<18} {'tuning':<12} {'max|e| after':>12} {'rms e':>10} {'peak|u|':>9} "
            f"{'rms d err':>10} {'noise gain':>10} {'GM dB':>7} {'PM deg':>7} {'DM ' + res.time_unit:>9} "
            f"{'cont GM/PM':>11} {'.text B':>7} {'instr':>6}  verdict")
    lines = [f"{res.plant}: estimators compared at w_o = "
             + ", ".join(f"{w:.4g}" for w in res.w_o)
             + f" rad/{res.time_unit}, T = {res.sample_time:g} {res.time_unit} "
             f"(scenarios: {', '.join(s.name for s in res.scenarios)}"
             + (f"; skipped: {', '.join(res.skipped)}" if res.skipped else "") + ")", head]
    for r in res.rows:
        if r.error is not None:
            lines.append(f"{r.structure:<18} {r.tuning:<12} refused: {r.error}")
            continue
        d = row_dict(r)
        mg = d["margins"]
        lines.append(
            f"{r.structure:<18} {r.tuning:<12} {_g(d['max_abs_error_after_transient']):>12} "
            f"{_g(d['rms_error']):>10} {_g(d['peak_abs_u']):>9} {_g(d['rms_d_error']):>10} "
            f"{_g(d['noise_gain']):>10} {_m(mg, 'gain_db'):>7} {_m(mg, 'phase_deg'):>7} "
            f"{_m(mg, 'delay_s'):>9} {_cont(d):>11} {_g(d['text_bytes'], 'd'):>7} "
            f"{_insn(d):>6}  {d['verdict']} (linear {d['linear_verdict']})")
    lines += [f"note: {n}" for n in res.notes]
    return "\n".join(lines)


def _markdown(res: CompareResult, figures: list) -> str:
    lines = [f"# {res.plant}: one IOL core, {len(res.rows)} estimators", "",
             f"Nominal estimator bandwidth w_o = {', '.join(f'{w:.4g}' for w in res.w_o)} "
             f"rad/{res.time_unit}; sample time {res.sample_time:g} {res.time_unit}; the same outer "
             "loop for every row.", "",
             "| structure | tuning | max abs error after transient | RMS error | peak abs u | "
             "RMS(d - d_hat) | noise gain | gain margin (dB) | phase margin (deg) | "
             f"delay margin ({res.time_unit}) | "
             "continuous loop: gain / phase margin | .text (B, M4F) | instructions per step | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in res.rows:
        if r.error is not None:
            lines.append(f"| {r.structure} | {r.tuning} | refused: {r.error} |" + " |" * 11)
            continue
        d = row_dict(r)
        mg = d["margins"]
        lines.append(f"| {r.structure} | {r.tuning} | {_g(d['max_abs_error_after_transient'])} | "
                     f"{_g(d['rms_error'])} | {_g(d['peak_abs_u'])} | {_g(d['rms_d_error'])} | "
                     f"{_g(d['noise_gain'])} | {_m(mg, 'gain_db')} | {_m(mg, 'phase_deg')} | "
                     f"{_m(mg, 'delay_s')} | {_cont(d)} | "
                     f"{_g(d['text_bytes'], 'd')} | {_insn(d)} | "
                     f"{d['verdict']} (linear {d['linear_verdict']}) |")
    lines += ["", "Tunings:", ""]
    for r in res.rows:
        lines.append(f"- {r.structure} ({r.tuning}): "
                     f"{structures.get(r.structure).tunings.get(r.tuning, '')}")
    lines += [""] + [f"- {n}" for n in res.notes]
    if res.skipped:
        lines += [f"- skipped cases (they set their own structure or estimator): "
                  f"{', '.join(res.skipped)}"]
    lines += ["", "## Figures", ""]
    for sc, fig in zip(res.scenarios, figures):
        lines += [f"**{sc.name}**: {sc.title}", "", f"![{sc.name}]({fig.name})", ""]
    return "\n".join(lines) + "\n"


def compare_main(plant: str, out_dir=None, *, rows=None, duration: float | None = None,
                 progress=print, target: bool = True, fmt: str = "png",
                 force: bool = False) -> tuple:
    """:func:`compare`, and its folder written (module docstring); returns ``(result, dict, path)``.
    ``force``: write into a folder holding other files (they stay, none is replaced:
    :mod:`ude_design.outdir`)."""
    from .report.compare_figures import compare_figure
    pf_name = load_plant_file(plant).plant.name
    final = Path(out_dir) if out_dir else Path("out") / f"{pf_name}_compare"
    check_output_target(final, verb="compare", force=force)
    res = compare(plant, rows=rows, duration=duration, progress=progress, target=target)
    body = result_dict(res)
    with output_folder(final, verb="compare", force=force) as tmp:
        figures = []
        for k, sc in enumerate(res.scenarios):
            runs = [(f"{r.structure} ({r.tuning})", r.design, r.results[k]) for r in res.rows
                    if r.error is None]
            figures.append(compare_figure(runs, tmp / f"{res.plant}_compare_{sc.name}.{fmt}",
                                          f"{res.plant}: {sc.title}"))
        (tmp / "compare.json").write_text(dumps("compare", body))
        (tmp / "compare.md").write_text(_markdown(res, figures))
    return res, body, final
