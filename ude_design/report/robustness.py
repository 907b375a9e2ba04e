"""``report.md`` and the figures of a robustness campaign.

* 1-D grid: the metric against the parameter (max error after the transient and
  peak ``|u|``), coloured by the simulated verdict, with the linear boundary
  marked;
* 2-D grid: heat maps of the same metrics with the nominal point and the linear
  boundary drawn (and eq. 37's boundary on a design map);
* Monte Carlo: empirical CDFs of the error and of ``|u|``;
* the worst sample as the four-panel figure (output and reference, rate, control,
  ``d`` and its estimate).

Each ``*_figure`` function returns the matplotlib ``Figure`` (tests read its
axes); :func:`write_report` saves them as PNG and writes ``report.md``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .figures import panel_titles  # noqa: E402
from .style import WIDTH_IN, figure_style, plain_log_ticks, save_figure, suptitle  # noqa: E402
from ..design import structures  # noqa: E402

__all__ = ["write_report", "grid1d_figure", "grid2d_figure", "montecarlo_figure", "worst_figure",
           "axis_label", "nominal_point"]

#: One colour per simulated class (docs/robustness.md), in the order of their rows.
COLOURS = {"converged": "tab:green", "bounded": "tab:olive", "limit_cycle": "tab:purple",
           "saturated": "tab:orange", "unstable": "tab:red", "infeasible": "tab:gray"}
MARKERS = {"converged": "o", "bounded": "o", "limit_cycle": "s", "saturated": "D",
           "unstable": "x", "infeasible": "v"}
METRICS = (("max_abs_error_after_transient", "max |r - y| after the transient"),
           ("peak_abs_u", "peak |u|"))


def _plant_units(result) -> tuple:
    plant = result.prepared.pf.plant
    out_unit = plant.unit(plant.output_names[0]) if plant.m == 1 else ""
    in_unit = plant.unit(str(plant.inputs[0])) if plant.m == 1 else ""
    return plant, out_unit, in_unit


def axis_label(result, name: str) -> str:
    """``name (unit)`` for a varied quantity."""
    plant, out_unit, _ = _plant_units(result)
    tu = plant.time_unit
    units = {"b_ratio": "", "delay": tu, "noise": out_unit, "resolution": out_unit, "tau": tu,
             "observer_bandwidth": f"rad/{tu}", "sample_time": tu}
    unit = units.get(name, plant.unit(name))
    text = {"b_ratio": "b_ratio (true input gain / b0)"}.get(name, name)
    return f"{text} ({unit})" if unit else text


def shown_value(name: str, v) -> str:
    """A grid coordinate as the user wrote it: a categorical knob's code by its name."""
    from ..sim.robustness.spec import CATEGORICAL, knob_value
    if name in CATEGORICAL:
        return str(knob_value(name, v))
    return f"{v:.5g}"


def _categorical_ticks(axis, axd) -> None:
    """Ticks of a categorical knob's axis at its codes, labelled by name."""
    if axd.get("scale") == "categorical":
        from ..sim.robustness.spec import CATEGORICAL
        codes = [float(CATEGORICAL[axd["name"]].index(v)) for v in axd["labels"]]
        axis.set_ticks(codes)
        axis.set_ticklabels([str(v) for v in axd["labels"]])


def nominal_point(result, name: str):
    """The designer's value of ``name`` (the point marked on the maps)."""
    from ..sim.robustness.spec import CATEGORICAL
    prep = result.prepared
    d = prep.base.design
    plant = d.plant
    if name in CATEGORICAL:
        value = {"discretization": d.discretization, "observer_form": d.observer_form,
                 "computation_delay": d.computation_delay}[name]
        return float(CATEGORICAL[name].index(value)) if value in CATEGORICAL[name] else None
    if name == "b_ratio":
        return 1.0
    if name in ("delay", "noise", "resolution"):
        return float(prep.spec.fixed.get(name, 0.0))
    if name == "tau":
        return float(d.tau[0])
    if name == "sample_time":
        return float(d.sample_time)
    if name == "observer_bandwidth":
        return float(max(abs(complex(p)) for p in d.observer_requested[0])) if d.observer_requested \
            else None
    for s, v in zip(plant.parameters, plant.nominal_values):
        if s.name == name:
            return float(v)
    return None


def _metric_label(result, key: str) -> str:
    _, out_unit, in_unit = _plant_units(result)
    unit = out_unit if key != "peak_abs_u" else in_unit
    text = dict(METRICS)[key]
    return f"{text} ({unit})" if unit else text


def _values(samples, key):
    return np.array([np.nan if s[key] is None else s[key] for s in samples], float)


def _plot_value(samples, key):
    """Metric values, with samples that have none (diverged early) drawn at the top."""
    v = _values(samples, key)
    fin = v[np.isfinite(v) & (v > 0)]
    top = float(np.max(fin)) * 2 if len(fin) else 1.0
    return np.where(np.isfinite(v) & (v > 0), v, top), top


def _styled(draw):
    """``draw`` inside :func:`~ude_design.report.style.figure_style` (the shared fonts)."""
    import functools

    @functools.wraps(draw)
    def styled(result):
        with figure_style():
            return draw(result)
    return styled


@_styled
def grid1d_figure(result):
    """Metrics against the one grid axis, verdict colours, linear boundary (module docstring)."""
    s = result.samples
    name = result.summary["axes"][0]["name"]
    x = np.array([r["parameters"][name] for r in s])
    fig, axes = plt.subplots(3, 1, figsize=(WIDTH_IN, 6.8), sharex=True,
                             gridspec_kw={"height_ratios": [3, 3, 2]})
    b = result.boundary or {}
    # the bottom panel: each class its own row and colour
    classes = list(COLOURS)
    for row, verdict in enumerate(classes):
        sel = np.array([r["sim_verdict"] == verdict for r in s])
        if np.any(sel):
            axes[2].scatter(x[sel], np.full(int(sel.sum()), row), c=COLOURS[verdict],
                            marker=MARKERS[verdict], s=22, zorder=2)
    axes[2].set_yticks(range(len(classes)))
    axes[2].set_yticklabels([c.replace("_", " ") for c in classes], fontsize=8)
    axes[2].set_ylim(len(classes) - 0.5, -0.5)
    axes[2].set_ylabel("simulated class")
    axes[2].grid(True, alpha=0.3, axis="x", which="both")
    for ax, (key, _) in zip(axes, METRICS):
        v, top = _plot_value(s, key)
        ax.plot(x, v, "-", color="0.7", lw=0.8, zorder=1)
        for verdict, colour in COLOURS.items():
            sel = np.array([r["sim_verdict"] == verdict for r in s])
            if np.any(sel):
                ax.scatter(x[sel], v[sel], c=colour, marker=MARKERS[verdict], s=22,
                           label=f"simulated: {verdict.replace('_', ' ')}", zorder=2)
        for j, c in enumerate(b.get("crossings", [])):
            ax.axvline(c, color="k", ls="--", lw=1, label="linear boundary" if j == 0 else None)
        lin_unst = np.array([r["linear_stable"] is False for r in s])
        if np.any(lin_unst):
            ax.scatter(x[lin_unst], v[lin_unst], marker="x", c="k", s=18, label="linear: unstable",
                       zorder=3)
        nom = nominal_point(result, name)
        if nom is not None and x.min() <= nom <= x.max():
            ax.axvline(nom, color="tab:blue", ls=":", lw=1, label="nominal")
        ax.set_yscale("log")
        ax.set_ylabel(_metric_label(result, key))
        ax.grid(True, alpha=0.3, which="both")
    _legend(axes[0], loc="best")
    axes[-1].set_xlabel(axis_label(result, name))
    if result.summary["axes"][0]["scale"] == "log":
        axes[-1].set_xscale("log")
    _categorical_ticks(axes[-1].xaxis, result.summary["axes"][0])
    suptitle(fig, f"{result.summary['plant']}: {name} grid, case {result.summary['case']}")
    plain_log_ticks(fig)
    fig.tight_layout()
    return fig


def _edges(v: np.ndarray, log: bool) -> np.ndarray:
    if len(v) == 1:
        return np.array([v[0] * 0.9, v[0] * 1.1])
    if log:
        lv = np.log(v)
        mid = 0.5 * (lv[1:] + lv[:-1])
        return np.exp(np.concatenate([[2 * lv[0] - mid[0]], mid, [2 * lv[-1] - mid[-1]]]))
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def _log_ticks(axis) -> None:
    """Readable ticks on a log axis of a map: labels at 1, 2 and 5 times the powers of ten
    (a grid spanning less than a decade still gets labelled ticks), in plain numbers."""
    axis.set_major_locator(matplotlib.ticker.LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_locator(matplotlib.ticker.LogLocator(base=10, subs="auto"))
    axis.set_minor_formatter(matplotlib.ticker.NullFormatter())


@_styled
def grid2d_figure(result):
    """Heat maps over the two grid axes, with the nominal point and the linear boundary."""
    s = result.samples
    axd = result.summary["axes"]
    n1, n2 = axd[0]["name"], axd[1]["name"]
    v1 = np.unique([r["parameters"][n1] for r in s])
    v2 = np.unique([r["parameters"][n2] for r in s])
    log1, log2 = axd[0]["scale"] == "log", axd[1]["scale"] == "log"
    fig, axes = plt.subplots(1, 2, figsize=(WIDTH_IN, 3.2))
    b = result.boundary or {}
    for ax, (key, _) in zip(axes, METRICS):
        Z = _values(s, key).reshape(len(v1), len(v2))
        cls = np.array([r["sim_verdict"] for r in s]).reshape(len(v1), len(v2))
        with np.errstate(divide="ignore", invalid="ignore"):
            L = np.log10(np.where(Z > 0, Z, np.nan))
        mesh = ax.pcolormesh(_edges(v1, log1), _edges(v2, log2), L.T, cmap="viridis", shading="flat")
        cb = fig.colorbar(mesh, ax=ax)
        cb.set_label("log10 " + _metric_label(result, key))
        X1, X2 = np.meshgrid(v1, v2, indexing="ij")
        for verdict, colour in COLOURS.items():     # every class not counted stable
            sel = cls == verdict
            if verdict not in ("converged", "bounded") and np.any(sel):
                ax.scatter(X1[sel], X2[sel], marker=MARKERS[verdict], c=colour, s=16,
                           label=f"simulated: {verdict.replace('_', ' ')}")
        if b.get("stable") is not None and b.get("values") and len(b["values"]) == 2:
            b1, b2 = np.array(b["values"][0]), np.array(b["values"][1])
            S = np.array([np.nan if v is None else float(v) for v in b["stable"]]).reshape(len(b1), len(b2))
            if np.nanmin(S) < 0.5 < np.nanmax(S):
                ax.contour(b1, b2, S.T, levels=[0.5], colors="w", linestyles="--", linewidths=1.5)
                ax.plot([], [], "w--", label="linear boundary (implemented loop)")
            if b.get("eq37_stable") is not None:
                E = np.array([np.nan if v is None else float(v) for v in b["eq37_stable"]]
                             ).reshape(len(b1), len(b2))
                if np.nanmin(E) < 0.5 < np.nanmax(E):
                    ax.contour(b1, b2, E.T, levels=[0.5], colors="m", linestyles=":", linewidths=1.5)
                    ax.plot([], [], "m:", label="eq. 37 boundary")
        p1, p2 = nominal_point(result, n1), nominal_point(result, n2)
        if p1 is not None and p2 is not None:
            ax.plot([p1], [p2], marker="*", ms=14, c="w", mec="k", ls="none", label="nominal")
        if log1:
            ax.set_xscale("log")
            _log_ticks(ax.xaxis)
        if log2:
            ax.set_yscale("log")
            _log_ticks(ax.yaxis)
        _categorical_ticks(ax.xaxis, axd[0])
        _categorical_ticks(ax.yaxis, axd[1])
        ax.set_xlabel(axis_label(result, n1))
        ax.set_ylabel(axis_label(result, n2))
        ax.set_title(dict(METRICS)[key])
        _legend(ax, loc="best", facecolor="0.85")
    suptitle(fig, f"{result.summary['plant']}: {n1} x {n2}, case {result.summary['case']}")
    plain_log_ticks(fig)
    fig.tight_layout()
    return fig


@_styled
def montecarlo_figure(result):
    """Empirical CDFs of the error after the transient and of peak ``|u|``."""
    s = result.samples
    fig, axes = plt.subplots(1, 2, figsize=(WIDTH_IN, 3.0))
    n = len(s)
    for ax, (key, _) in zip(axes, METRICS):
        for label, sel, style in (("all samples", lambda r: True, dict(color="0.5", lw=2.5)),
                                  ("stable samples",
                                   lambda r: r["sim_verdict"] in ("converged", "bounded"),
                                   dict(color="tab:blue", lw=1.2))):
            v = np.sort([r[key] for r in s if sel(r) and r[key] is not None and r[key] > 0])
            if len(v):
                ax.step(v, np.arange(1, len(v) + 1) / n, where="post", label=f"{label} ({len(v)})",
                        **style)
        ax.set_xscale("log")
        ax.set_xlabel(_metric_label(result, key))
        ax.set_ylabel("fraction of samples (empirical CDF)")
        ax.set_ylim(0, 1.02)
        ax.grid(True, alpha=0.3, which="both")
        _legend(ax, loc="lower right")
    sm = result.summary
    ci = sm.get("stable_ci95")
    sub = f"P(stable) = {sm['stable_fraction']:.3f}" + (f", 95 % CI [{ci[0]:.3f}, {ci[1]:.3f}]" if ci else "")
    suptitle(fig, f"{sm['plant']}: Monte Carlo, {n} samples, case {sm['case']}: {sub}")
    plain_log_ticks(fig)
    fig.tight_layout()
    return fig


@_styled
def worst_figure(result):
    """The worst sample in the four-panel layout of :mod:`ude_design.report.figures`."""
    w = result.worst
    plant = result.prepared.pf.plant
    t = w["t"]
    k = max(1, len(t) // 2500)
    fig, axes = plt.subplots(2, 2, figsize=(WIDTH_IN, 4.8), sharex=True)
    (a, b), (c, d) = axes
    info = structures.get(w["structure"])
    kind = "estimated" if info.observer else "measured"
    shown = [False]
    for i, name in enumerate(plant.output_names):
        unit = plant.unit(name)
        a.plot(t[::k], w["y"][::k, i], label=name)
        a.plot(t[::k], w["r"][::k, i], "--", label=f"{name} reference")
        a.set_ylabel(f"{name} ({unit})" if unit else name)
        if w["rates"][i] is not None:
            b.plot(t[::k], w["rates"][i][::k], label=f"{name}' actual")
            if w["rate_estimates"][i] is not None:
                b.plot(t[::k], w["rate_estimates"][i][::k], "--", label=f"{name}' {kind}")
                shown[0] = True
        b.set_ylabel(f"{name}' ({unit}/{plant.time_unit})" if unit else f"{name}'")
        d.plot(t[::k], w["d"][::k, i], label="d actual")
        if info.estimates_d:
            d.plot(t[::k], w["d_hat"][::k, i], "--", label="d estimated")
        lam = result.prepared.base.design.analysis.relative_degree[i]
        d.set_ylabel(f"d ({unit}/{plant.time_unit}^{lam})" if unit else "d")
    for j, u in enumerate(plant.inputs):
        unit = plant.unit(str(u))
        c.plot(t[::k], w["u"][::k, j], label=str(u))
        c.set_ylabel(f"{u} ({unit})" if unit else str(u))
    for ax, label in zip((a, b, c, d), panel_titles(kind if shown[0] else None, info.estimates_d)):
        ax.set_title(label)
        ax.grid(True, alpha=0.3)
        _legend(ax, loc="best")
    for ax in (c, d):
        ax.set_xlabel(f"time ({plant.time_unit})")
    if w["diverged"]:
        fig.text(0.5, 0.01, f"diverged at t = {t[-1]:.3f} {plant.time_unit}", ha="center",
                 color="red")
    params = ", ".join(f"{n} = {shown_value(n, v)}" for n, v in w["parameters"].items())
    suptitle(fig, f"worst sample #{w['index']} ({w['sim_verdict']}): {params}")
    plain_log_ticks(fig)
    fig.tight_layout()
    return fig


def _g(v, fmt=".4g"):
    return "n/a" if v is None else format(v, fmt)


def _interval(iv, edge=None, unit=""):
    """``[lo, hi]``; an end at the edge of what was tried says so (``>= 2.70 (grid edge)``),
    never beyond it."""
    if iv is None:
        return "not stable at b_ratio = 1"
    edge = edge or [False, False]
    lo = "n/a" if iv[0] is None else (f"<= {_edge(iv[0])} (grid edge)" if edge[0] else f"{iv[0]:.4g}")
    hi = "n/a" if iv[1] is None else (f">= {_edge(iv[1])} (grid edge)" if edge[1] else f"{iv[1]:.4g}")
    return f"[{lo}, {hi}]{unit}"


def _edge(v: float) -> str:
    """A grid's end to three digits (``2.70``, ``0.00100``, ``1000``)."""
    text = f"{v:#.3g}"
    return f"{v:g}" if "e" in text else text


def answer_lines(result) -> list:
    """The answers in words (b_ratio interval, largest delay, P(stable))."""
    sm = result.summary
    a = sm["answers"]
    T = sm["sample_time"]
    tu = result.prepared.pf.plant.time_unit
    lines = [f"The b_ratio and delay answers are for the case's own plant ({sm['case']}, the table's "
             "fixed effects applied), each scanned alone.", ""]
    br = a.get("b_ratio", {})
    if "linear" in br:
        cont = (f"continuous loop {_interval(br['linear_continuous'], br.get('linear_continuous_grid_edge'))}"
                if br.get("continuous_defined", True)
                else f"continuous loop not defined ({sm['structure']} is discrete-time)")
        lines.append(f"- **b_ratio interval of stability** (true input gain over b0): linear, {cont}"
                     f"; with the sampled loop at T = {T:g} {tu} "
                     f"{_interval(br['linear'], br.get('linear_grid_edge'))}; simulated "
                     f"{_interval(br['simulated'], br.get('simulated_grid_edge'))} (converged or "
                     "bounded, grid points).")
    else:
        lines.append(f"- b_ratio: {br.get('note', 'n/a')}")
    dl = a["delay"]
    lin = "unstable without delay" if dl["linear_s"] is None and dl["first_unstable_samples"] == 0 \
        else ("no limit found up to 1000 samples" if dl["linear_s"] is None else
              f"{dl['linear_s']:.4g} {tu} ({dl['linear_samples']} samples; {dl['first_unstable_samples']} "
              "samples are unstable)")
    sim = "n/a" if dl["simulated_s"] is None else (
        f">= {dl['simulated_s']:.4g} {tu} (grid edge)" if dl.get("simulated_grid_edge")
        else f"{dl['simulated_s']:.4g} {tu}")
    lines.append(f"- **largest delay of u**: linear (whole samples, z^-k) {lin}; simulated "
                 f"(quarter-sample grid) {sim}.")
    sp = a.get("stable_probability")
    if sp:
        ci, cp = sp["ci95"], sp["ci95_clopper_pearson"]
        lines.append(f"- **P(stable)** = {sp['value']:.4f} over {sp['samples']} samples, 95 % interval "
                     f"[{ci[0]:.4f}, {ci[1]:.4f}] (Wilson; Clopper-Pearson [{cp[0]:.4f}, {cp[1]:.4f}]).")
    return lines


def _figures(result, sm) -> list:
    figs = []
    if sm["kind"] == "monte_carlo":
        figs.append(("montecarlo", montecarlo_figure(result), "Monte Carlo: CDFs of the error and |u|"))
    elif len(sm["axes"]) == 1:
        figs.append(("grid", grid1d_figure(result), "the metrics along the grid"))
    else:
        figs.append(("map", grid2d_figure(result), "the metrics over the grid"))
    if result.worst is not None:
        figs.append(("worst", worst_figure(result), "the worst sample"))
    return figs


def write_report(result, out_dir: str | Path | None = None) -> list:
    """Save the figures and ``report.md`` of ``result``; returns the paths written."""
    out = Path(out_dir) if out_dir else Path(result.out_dir)
    sm = result.summary
    name = sm["plant"]
    with figure_style():            # the shared look (fonts, lines; INERT_TEXT)
        figs = _figures(result, sm)
    # listed in the campaign folder's manifest before they are written (ude_design.outdir)
    # (with the temporary names of _atomic, so that a kill mid-write leaves nothing unlisted)
    from ..outdir import record_entries, temporary_name
    own = ["report.md", *(f"{name}_robustness_{key}.png" for key, _, _ in figs)]
    record_entries(out, verb="robustness",
                   files=[*own, *(temporary_name(out / fn).name for fn in own)])
    paths = []
    for key, fig, _ in figs:
        p = out / f"{name}_robustness_{key}.png"
        try:
            _atomic(p, lambda tmp, fig=fig: save_figure(fig, tmp, "png"))
        finally:
            plt.close(fig)
        paths.append(p)

    dis = sm["disagreements"]
    q = sm["quantiles"]
    tu = result.prepared.pf.plant.time_unit
    lines = [f"# Robustness of {name} ({sm['structure']}), case {sm['case']}", "",
             f"{sm['samples']} samples ({sm['kind'].replace('_', ' ')}, seed {sm['seed']}); "
             f"{sm['duration']:g} {tu} simulations at T = {sm['sample_time']:g} {tu} with the generated C "
             "in the loop.", ""]
    if sm["distributions"]:
        lines.append("Drawn per sample: " + "; ".join(
            f"{d['name']} uniform in [{d['min']:g}, {d['max']:g}]"
            + (f" in steps of {d['step']:g}" if "step" in d else "") if d["distribution"] == "uniform"
            else f"{d['name']} normal, mean {d['mean']:g}, std {d['std']:g} (truncated at 4 std)"
            for d in sm["distributions"]) + ".")
    if sm["axes"]:
        lines.append("Grid: " + " x ".join(
            f"{a['name']} in {', '.join(str(v) for v in a['labels'])} (categorical)"
            if a.get("labels") else
            f"{a['name']} from {a['min']:g} to {a['max']:g} ({a['points']} points, {a['scale']})"
            for a in sm["axes"]) + ".")
    if sm["fixed"]:
        lines.append("Fixed effects: " + ", ".join(f"{k} = {v:g}" for k, v in sm["fixed"].items()) + ".")
    lines += ["", "## Answers", "", *answer_lines(result), "",
              "## Verdicts", "",
              "| | count | fraction |", "|---|---|---|",
              f"| stable in simulation (converged or bounded) | {sm['stable']} | {_g(sm['stable_fraction'])} |",
              f"| meets the spec (converged) | {sm.get('meets_spec', 'n/a')} | "
              f"{_g(sm.get('meets_spec_fraction'))} |",
              *[f"| simulated: {v} | {c} | {c / sm['samples']:.4g} |" for v, c in sm["sim_verdicts"].items()],
              f"| linear: stable (of {sm['linear_judged']} judged) | "
              f"{round((sm['linear_stable_fraction'] or 0) * sm['linear_judged'])} | "
              f"{_g(sm['linear_stable_fraction'])} |",
              f"| disagreements: linear stable, simulation unstable | {dis['linear_stable_sim_unstable']} | |",
              f"| disagreements: linear unstable, simulation stable | {dis['linear_unstable_sim_stable']} | |",
              ""]
    if sm["stable_ci95"]:
        ci = sm["stable_ci95"]
        lines += [f"P(stable) 95 % interval (Wilson): [{ci[0]:.4f}, {ci[1]:.4f}].", ""]
    if "eq37_stable_fraction" in sm:
        lines += [f"Eq. 37 says stable at {_g(sm['eq37_stable_fraction'])} of the design points; the "
                  f"implemented loop (linear) at {_g(sm['linear_stable_fraction'])}.", ""]
    lines += ["| metric | p05 | p50 | p95 | max |", "|---|---|---|---|---|"]
    for key, label in (("max_abs_error_after_transient", "max abs error after the transient"),
                       ("rms_error", "RMS error"), ("peak_abs_u", "peak abs u")):
        v = q[key]
        lines.append(f"| {label} | " + (" | ".join(_g(v[k]) for k in ("p05", "p50", "p95", "max"))
                                         if v else "n/a | n/a | n/a | n/a") + " |")
    w = sm["worst"]
    if w:
        lines += ["", f"Worst sample: #{w['index']} ({w['sim_verdict']}"
                  + (f", diverged at {w['diverged_at_s']:.3f} {tu}" if w["diverged_at_s"] is not None
                     else "")
                  + "): " + ", ".join(f"{k} = {shown_value(k, v)}"
                                      for k, v in w["parameters"].items()) + "."]
    lines += ["", "## Figures", ""]
    for (key, _, caption), p in zip(figs, paths):
        lines += [f"![{caption}]({p.name})", ""]
    rate = sm.get("sims_per_second")
    lines += ["## Notes", "",
              "- Linear verdict: the implemented loop with the sample's plant, linearised at its own "
              "closed-loop equilibrium, continuous and sampled (a delay of k whole samples as z^-k); any "
              "other delay is judged by simulation only. A time-varying true plant is frozen at t = 0.",
              "- Simulated class: converged (within settling_percent), bounded (a persistent "
              "error), limit_cycle (a self-sustained oscillation), saturated (an input on a limit "
              "for saturated_percent of the last quarter), unstable, infeasible (the equilibrium "
              "input at the final setpoint lies outside the saturation limits); stable means "
              "converged or bounded, meeting the spec converged alone.",
              f"- Simulation rate this run: {_g(rate, '.1f')} samples/s"
              + (f"; {sm['design_points']} design points at {_g(sm.get('design_points_per_second'), '.2f')}/s"
                 if "design_points" in sm else "") + ".",
              f"- Records: `robustness.json` (settings hash {sm['settings_hash'][:12]}).", ""]
    rp = out / "report.md"
    text = "\n".join(lines) + "\n"
    _atomic(rp, lambda tmp: tmp.write_text(text))
    record_entries(out, verb="robustness")      # drops the temporary names, now gone
    return [rp, *paths]


def _atomic(path: Path, write) -> None:
    """``write(tmp)``, then renamed into place (:func:`ude_design.outdir.atomic_write`)."""
    from ..outdir import atomic_write
    atomic_write(path, write)


def _legend(ax, **kw) -> None:
    """A legend when the axes hold labelled artists (matplotlib warns on stderr otherwise)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)
