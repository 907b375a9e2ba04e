"""Reports of simulated cases with the generated C in the loop: tables, figures, report.md.

:func:`run_cases` runs the named cases of a plant file (``[[simulation.cases]]``),
each against its plant (true or nominal parameters) with the case's design (the
file's ``[design]`` plus the case's overrides); cases with the same overrides
share one design. :func:`plants_report` does it for any plant files (or built-in
names) and writes ``report.md``, ``metrics.json``, one time-response figure per
case and the figures of each design (pole maps, the loop at each input);
:func:`paper_report` is the paper's set (wing rock and SRV02).

A plant file without ``[[simulation.cases]]`` contributes its top-level
``[simulation]`` as one case, ``main``.

``report.md`` holds, per plant: the case table, the designs (their cases,
overrides, eigenvalue sets, margins and failed checks, figures) and the case
figures; then every note and warning of the analyses once, with the designs it
applies to.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from ..design.load import design_of
from ..design.stability import SET_LABELS, UNSTABLE_MARGINS, analyze_stability, margins_label
from ..jsonout import dumps
from ..sim.metrics import case_metrics
from ..sim.scenario import Scenario, cases_from_table, scenario_from_table, with_duration
from ..sim.simulate import simulate
from .design_figures import design_figures
from .eigensets import set_label, set_style
from .figures import case_figure
from .html import write_report_html
from .summary import fmt_eigs

__all__ = ["CaseOutcome", "DesignEntry", "run_cases", "write_report", "paper_report",
           "plants_report", "report_cases", "eigen_table", "metrics_table", "margins_table",
           "notes_once", "output_units", "eso_equivalence_line", "PAPER_PLANTS"]

PAPER_PLANTS = ("wing-rock", "srv02")

_INTRO = ("Every case runs the generated C controller (double) against the plant "
          "(true parameters unless the case says nominal), integrated by RK4 with the "
          "control held over each sample. Actual d is the symbolic d of the UDE form "
          "evaluated on the trajectory.")


@dataclass(frozen=True)
class CaseOutcome:
    """One simulated case: its metrics and the file name of its figure."""

    plant: str
    scenario: Scenario
    design_key: str
    metrics: dict
    figure: str
    result: object = field(repr=False, default=None)
    units: tuple = ()        # of the outputs: errors are shown in degrees too when all are rad
    design: object = field(repr=False, default=None)      # the case's Design and Stability
    stability: object = field(repr=False, default=None)


@dataclass(frozen=True)
class DesignEntry:
    """One design of a report: named by its first case; its figures' file names."""

    key: str
    label: str
    design: object = field(repr=False)
    stability: object = field(repr=False)
    figures: tuple = ()


def output_units(plant) -> tuple:
    """Unit text of each output of ``plant`` (empty where none is given)."""
    from .figures import output_unit
    return tuple(output_unit(plant, i) for i in range(len(plant.outputs)))


def _output_units(plant) -> list:
    """The unit of each output, as a list (:func:`output_units`)."""
    return list(output_units(plant))


def _key(overrides: dict) -> str:
    return json.dumps(overrides, sort_keys=True)


def report_cases(pf) -> list:
    """The cases a report runs for plant file ``pf``: ``[[simulation.cases]]``, else ``main``.

    Parameters
    ----------
    pf : PlantFile

    Returns
    -------
    list of Scenario

    Raises
    ------
    SimulationError
        A malformed ``[simulation]`` table.
    """
    cases = cases_from_table(pf.simulation, pf.plant)
    return cases if cases else [scenario_from_table(pf.simulation, pf.plant)]


def run_cases(pf, cases, out_dir: Path, *, designs: dict | None = None, progress=None,
              duration: float | None = None, precision: str = "double",
              fmt: str = "png") -> tuple[list, dict]:
    """Run ``cases`` of plant file ``pf`` and draw one figure per case.

    Parameters
    ----------
    pf : PlantFile
    cases : list of Scenario
    out_dir : Path
        Receives ``<plant>_<case>.<fmt>``.
    designs : dict, optional
        ``{overrides key: (design, stability)}`` already made (filled in place).
    progress : callable, optional
        Called with one line per case.
    duration : float, optional
        Shortens every case (:func:`ude_design.sim.scenario.with_duration`).
    precision : {"double", "float"}
    fmt : {"png", "svg"}

    Returns
    -------
    (list of CaseOutcome, dict)
        The outcomes and ``{overrides key: (design, stability)}``.
    """
    designs = {} if designs is None else designs
    out = []
    cases = [with_duration(sc, duration) if duration is not None else sc for sc in cases]
    # every case's design first: a case that cannot be designed is refused before any
    # simulation runs
    made = {}
    for sc in cases:
        key = _key(sc.overrides)
        if key not in designs and key not in made:
            made[key] = design_of(pf, origin=f"[[simulation.cases]] {sc.name!r}", **sc.overrides)
    for key, d in made.items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            designs[key] = (d, analyze_stability(d))
    for sc in cases:
        key = _key(sc.overrides)
        d, st = designs[key]
        if progress:
            progress(f"  simulating {pf.plant.name}/{sc.name} ({d.structure}, {sc.duration:g} "
                     f"{pf.plant.time_unit})")
        res = simulate(d, sc, precision=precision)
        met = case_metrics(res, sc.name, pf.plant.name, output_units=_output_units(pf.plant),
                           time_unit=pf.plant.time_unit)
        fig = Path(out_dir) / f"{pf.plant.name}_{sc.name}.{fmt}"
        case_figure(d, res, fig, f"{pf.plant.name}: {sc.title}")
        out.append(CaseOutcome(pf.plant.name, sc, key, met, fig.name, res, output_units(d.plant),
                               d, st))
    return out, designs


def _num(v, digits=4) -> str:
    if v is None:
        return "—"
    if isinstance(v, float) and not math.isfinite(v):
        return "inf"
    return f"{v:.{digits}g}"


def metrics_table(outcomes) -> list[str]:
    """Markdown rows of the case metrics (one row per outcome)."""
    lines = ["| case | structure | max abs error after transient (window) | RMS error | peak abs u "
             "| RMS(d - d_hat) after transient | verdict |",
             "|---|---|---|---|---|---|---|"]
    for o in outcomes:
        m = o.metrics
        err = m["max_abs_error_after_transient"]
        units = m.get("output_units") or o.units
        angle = bool(units) and all(u == "rad" for u in units)
        deg = f" ({math.degrees(err):.3g} deg)" if err is not None and angle else ""
        lines.append(
            f"| {m['case']} | {m['structure']} | {_num(err)}{deg}, {m['window']} | "
            f"{_num(m['rms_error'])} | {_num(m['peak_abs_u'])} | {_num(m['rms_d_error'])} | "
            f"{m['verdict']}" + (f" (diverged at {m['diverged_at_s']:.3g} "
                                 f"{o.design.plant.time_unit if o.design is not None else 's'})"
                                 if m['diverged_at_s'] else "")
            + " |")
    return lines


def _set_keys(st) -> list:
    return [k for k in SET_LABELS if k in st.stable] + [k for k in st.stable if k not in SET_LABELS]


def _design_label(key: str, d, outcomes) -> str:
    cases = [o.scenario.name for o in outcomes if o.design_key == key]
    return cases[0] if cases else d.structure


def eigen_table(designs: dict, outcomes) -> list[str]:
    """Markdown: per design, every eigenvalue set of its stability analysis.

    Parameters
    ----------
    designs : dict
        ``{overrides key: (design, stability)}``.
    outcomes : list of CaseOutcome
        Name the designs (by their cases).

    Returns
    -------
    list of str
        One table per design (rows: the sets, in :data:`SET_LABELS` order, each
        with its eigenvalues and whether it is stable); with several designs each
        table is headed by the design's cases and overrides.
    """
    lines = []
    for key, (d, st) in designs.items():
        if len(designs) > 1:
            cases = ", ".join(o.scenario.name for o in outcomes if o.design_key == key)
            over = "" if key == "{}" else f", overrides {key}"
            lines += [f"**{_design_label(key, d, outcomes)}** ({d.structure}{over}; cases: {cases})", ""]
        lines += ["| set | eigenvalues | stable |", "|---|---|---|"]
        for k in _set_keys(st):
            style = set_style(k, st)
            where = (f" (z-plane, T = {d.sample_time:g} {d.plant.time_unit}, {d.discretization})"
                     if style.plane == "z" else f" (rad/{d.plant.time_unit})")
            vals = getattr(st, k, None)
            if vals is None:          # a set this structure does not define
                lines.append(f"| {set_label(k, st, d)}{where} | not defined | — |")
                continue
            lines.append(f"| {set_label(k, st, d)}{where} | {fmt_eigs(vals)} | "
                         f"{'yes' if st.stable[k] else '**no**'} |")
        lines.append("")
    return lines[:-1] if lines else lines


def margins_table(designs: dict, outcomes) -> list[str]:
    """Markdown: per design, the sampled loop's margins at the plant input (its method, form
    and delay), the continuous loop's beside them, and the checks that failed."""
    lines = ["| design | loop | gain margin, rise | gain margin, fall | phase margin | delay margin "
             "| peak abs S | failed checks |", "|---|---|---|---|---|---|---|---|"]

    def db(v):
        return "inf" if v is None else f"{v:.3g} dB"
    for key, (d, st) in designs.items():
        failed = [c["message"] for c in (getattr(st, "checks", None) or ()) if not c["passed"]]
        entries = [st.margins] + ([st.margins_continuous]
                                  if getattr(st, "margins_continuous", None) is not None else [])
        for k, m in enumerate(entries):
            label = _design_label(key, d, outcomes) if k == 0 else ""
            what = margins_label(m, d.plant.time_unit).replace("sampled loop (", "sampled (").replace(
                " loop", "")
            fails = ("; ".join(failed) or "none") if k == 0 else ""
            if not m.get("defined", True):
                lines.append(f"| {label} | {what} | {UNSTABLE_MARGINS} | | | | | {fails} |")
                continue
            delay = m.get("delay_s")
            dm = ("inf" if delay is None else
                  f"{delay:.3g} {d.plant.time_unit} ({delay / d.sample_time:.3g} T)")
            lines.append(f"| {label} | {what} | {db(m.get('gain_db'))} | "
                         f"{db(m.get('gain_reduction_db'))} | "
                         f"{'inf' if m.get('phase_deg') is None else format(m['phase_deg'], '.3g') + ' deg'} | "
                         f"{dm} | {m['peak_sensitivity']:.3g} | {fails} |")
    return lines


def notes_once(entries) -> list[str]:
    """Markdown bullets: every distinct text once, with the designs it applies to.

    Parameters
    ----------
    entries : iterable of (str, str)
        ``(design name, text)`` pairs, in report order.

    Returns
    -------
    list of str
        ``- text — designs a, b``, or ``— every design`` when it applies to all.
    """
    entries = list(entries)
    every = list(dict.fromkeys(name for name, _ in entries))
    by_text: dict = {}
    for name, text in entries:
        by_text.setdefault(text, [])
        if name not in by_text[text]:
            by_text[text].append(name)
    out = []
    for text, names in by_text.items():
        where = "every design" if len(every) > 1 and names == every else (
            "design " + names[0] if len(names) == 1 else "designs " + ", ".join(names))
        out.append(f"- {text} — {where}")
    return out


def write_report(out_dir: Path, sections: list, *, title: str,
                 intro: Sequence[str] = ()) -> Path:
    """Write ``report.md`` and ``metrics.json``.

    Parameters
    ----------
    out_dir : Path
    sections : list
        ``(plant name, outcomes, designs, extra lines)`` or, with the designs'
        figures, ``(plant name, outcomes, designs, extra lines, entries)`` where
        ``entries`` is a list of :class:`DesignEntry`.
    title : str
    intro : list of str

    Returns
    -------
    Path
        ``report.md``.
    """
    out_dir = Path(out_dir)
    lines = [f"# {title}", "", *intro, ""]
    metrics, notes, warns = [], [], []
    for section in sections:
        plant, outcomes, designs, extra = section[:4]
        entries = section[4] if len(section) > 4 else []
        lines += [f"## {plant}", "", *extra, "", "### Cases", "", *metrics_table(outcomes), "",
                  "Errors in the plant's units (degrees in brackets for outputs in rad); the "
                  "window after the transient is given per case.", "",
                  "### Eigenvalues per design", "", *eigen_table(designs, outcomes), "",
                  "### Margins at the plant input per design (nominal plant)", "",
                  *margins_table(designs, outcomes), ""]
        for key, (d, st) in designs.items():
            name = f"{plant}/{_design_label(key, d, outcomes)}"
            notes += [(name, n) for n in st.notes]
            warns += [(name, w) for w in (*d.warnings, *st.warnings)]
        if entries:
            lines += ["### Design figures", ""]
            for e in entries:
                lines += [f"**{e.label}** ({e.design.structure}): pole maps and the loop at each "
                          "plant input", ""]
                lines += [f"![{Path(f).stem}]({f})" for f in e.figures] + [""]
        lines += ["### Case figures", ""]
        for o in outcomes:
            lines += [f"**{o.scenario.name}**: {o.scenario.title}", "", f"![{o.scenario.name}]({o.figure})", ""]
        metrics += [o.metrics for o in outcomes]
    if notes:
        lines += ["## Notes", "", *notes_once(notes), ""]
    if warns:
        lines += ["## Warnings", "", *notes_once(warns), ""]
    (out_dir / "report.md").write_text("\n".join(lines) + "\n")
    write_report_html(out_dir, lines[0].lstrip("# ") if lines else "ude-design report")
    (out_dir / "metrics.json").write_text(dumps("metrics", {"cases": metrics}))
    return out_dir / "report.md"


def eso_equivalence_line(designs: dict, outcomes) -> str | None:
    """One line: the plant file's UDE design is an ESO (:mod:`ude_design.design.equivalence`),
    with the agreement of the characteristic polynomials and of the generated C's
    trajectories on the cases of that design (None when the design is not
    ``observer_iol_udem`` with a first-order filter)."""
    from ..design.equivalence import (characteristic_coefficients, coefficient_agreement,
                                      eso_of_ude, eso_poles_of_ude, trajectory_agreement)
    if "{}" not in designs:
        return None
    d, _ = designs["{}"]
    try:
        poles = eso_poles_of_ude(d)
    except Exception:  # noqa: BLE001 - not a UDE with a first-order filter: nothing to say
        return None
    e = eso_of_ude(d)
    coeff = coefficient_agreement(characteristic_coefficients(d), characteristic_coefficients(e))
    mine = [o for o in outcomes if o.design_key == "{}" and o.result is not None]
    agree = 0.0
    sims: dict = {}
    for o in mine:
        sim = sims.get(o.scenario.plant)
        if sim is None:
            from ..sim.simulate import Simulator
            sim = sims[o.scenario.plant] = Simulator(e, o.scenario.plant)
        agree = max(agree, trajectory_agreement(o.result, sim.run(o.scenario)))
    shown = "; ".join(fmt_eigs([complex(p[0], p[1]) if isinstance(p, list) else complex(p) for p in ps])
                      for ps in poles)
    lam = d.analysis.relative_degree
    return (f"**The same loop as an ESO (linear ADRC):** `observer_iol_eso` with its "
            f"{', '.join(str(k + 1) for k in lam)} poles at the roots of s P_o(s) + beta_lambda/tau "
            f"({shown}) has this design's closed loop: characteristic-polynomial coefficients "
            f"within {coeff:.2g} relative, the generated C's trajectories (u, y, double) on "
            f"{', '.join(o.scenario.name for o in mine)} within {agree:.2g} relative.")


def plants_report(out_dir: str | Path, plants: Sequence[str], *, duration: float | None = None,
                  progress: Callable[[str], object] | None = None, fmt: str = "png",
                  title: str | None = None, intro: Sequence[str] | None = None) -> list:
    """Run every case of ``plants`` and write the report into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Created when missing.
    plants : sequence of str
        Plant files or built-in names. Every file is read and its cases are
        checked before anything runs.
    duration : float, optional
        Shortens every case.
    progress : callable, optional
    fmt : {"png", "svg"}
        Figure format.
    title : str, optional
    intro : list of str, optional

    Returns
    -------
    list of CaseOutcome

    Raises
    ------
    PlantFileError
        A file that cannot be read, or two files of the same plant name (their
        figures would share names).
    SimulationError
        A malformed ``[simulation]`` table.
    UdeDesignError
        An :class:`~ude_design.errors.OutputError` for a wrong ``out_dir``; any error
        of loading, designing or simulating a case.
    """
    from ..errors import OutputError, PlantFileError, require
    require(out_dir, (str, Path), "out_dir", OutputError, "path")
    from ..model.plantfile import load_plant_file
    out_dir = Path(out_dir)
    loaded: list = []
    seen: dict = {}
    for p in plants:
        pf = load_plant_file(p)
        if pf.plant.name in seen:
            raise PlantFileError(f"report: plant {pf.plant.name!r} is given twice ({seen[pf.plant.name]} "
                                 f"and {p}); its figures would share names")
        seen[pf.plant.name] = p
        loaded.append((pf, report_cases(pf)))
    out_dir.mkdir(parents=True, exist_ok=True)
    sections, all_outcomes = [], []
    for pf, cases in loaded:
        outcomes, designs = run_cases(pf, cases, out_dir, progress=progress, duration=duration, fmt=fmt)
        entries = []
        for key, (d, st) in designs.items():
            label = _design_label(key, d, outcomes)
            if progress:
                progress(f"  figures of the design of {pf.plant.name}/{label}")
            files = design_figures(d, st, out_dir, stem=f"{pf.plant.name}_{label}", fmt=fmt)
            entries.append(DesignEntry(key, label, d, st, tuple(f.name for f in files)))
        extra = [pf.description]
        line = eso_equivalence_line(designs, outcomes)
        if line:
            extra += ["", line]
        sections.append((pf.plant.name, outcomes, designs, extra, entries))
        all_outcomes += outcomes
    names = ", ".join(pf.plant.name for pf, _ in loaded)
    write_report(out_dir, sections, title=title or f"ude-design report: {names}, generated C in the loop",
                 intro=intro if intro is not None else [_INTRO])
    return all_outcomes


def paper_report(out_dir: str | Path, *, plants: Sequence[str] = PAPER_PLANTS,
                 duration: float | None = None, progress: Callable[[str], object] | None = None,
                 fmt: str = "png") -> list:
    """Every case of the paper plants' files (``ude-design report`` without a plant).

    Parameters
    ----------
    out_dir : str or pathlib.Path
        Where ``report.md``, ``metrics.json`` and the figures are written (the
        command line passes the temporary folder of :func:`ude_design.outdir.output_folder`).
    plants : sequence of str, default ("wing-rock", "srv02")
        Built-in names or plant files.
    duration : float, optional
        Shorten every case to this many seconds.
    progress : callable, optional
        Called with one line of text per case.
    fmt : {"png", "svg"}
        Figure format.

    Returns
    -------
    list of CaseOutcome
        One per case, in file order.

    Raises
    ------
    UdeDesignError
        An :class:`~ude_design.errors.OutputError` for a wrong ``out_dir``; any error
        of loading, designing or simulating a case.
    """
    return plants_report(out_dir, plants, duration=duration, progress=progress, fmt=fmt,
                         title="ude-design: the paper's simulations, generated C in the loop",
                         intro=[_INTRO, "",
                                "The paper's wing-rock design, read as the paper reads its observer "
                                "poles, is fragile: gain margin 5.8 dB, phase margin 20 deg and a "
                                "closed-loop pair at damping 0.16 (its verdict is WARN); placing the "
                                "implemented estimator at -100 x3 gives 18.2 dB and 64 deg "
                                "(docs/design.md, \"What the verdict means\")."])
