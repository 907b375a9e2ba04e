"""The overlaid figure of ``ude-design compare``: one scenario, every structure.

Three panels share the time axis: (a) the tracking error ``r_i - y_i`` of each
output, (b) the control ``u_j``, (c) the estimation error ``d_i - d_hat_i`` (rows
without an estimate of ``d`` are left out of it). Each structure and tuning has
its own colour *and* line style (solid, dashed, dash-dot, dotted, ...) and the
earlier runs are drawn wider, so two runs that overlap (``ude (implemented)``
under ``eso``) both stay visible. Several outputs or inputs of one run are told
apart by a marker. One legend for the figure, below the panels: a run per entry
(and an entry per marked output or input). A run that blew up ends where it
diverged.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from matplotlib.lines import Line2D

from .figures import _per_s, output_unit, with_unit
from .style import WIDTH_IN, figure_style, new_figure, save_figure, suptitle

__all__ = ["compare_figure", "draw_compare", "RUN_STYLES", "run_style"]

#: Line styles of the runs, in order (then repeated, with the colours of the next ten).
RUN_STYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (8, 2)), (0, (1, 3)))
#: Markers of a run's second, third ... output or input (the first has none).
_MARKERS = ("", "o", "s", "^", "v", "D")
MAX_POINTS = 2500


def run_style(c: int, runs: int) -> dict:
    """Colour, line style and width of run ``c`` of ``runs``: no two runs alike, and
    the earlier ones wider so that a run drawn over them leaves them visible."""
    return {"color": f"C{c % 10}", "linestyle": RUN_STYLES[c % len(RUN_STYLES)],
            "linewidth": max(0.9, 2.4 - 1.5 * c / max(1, runs - 1)) if runs > 1 else 1.4}


def _marks(i: int, n: int, c: int = 0, runs: int = 1) -> dict:
    """The marker of output (input) ``i`` on ``n`` points of run ``c`` of ``runs``: the
    runs' markers are staggered, so one run's do not cover another's."""
    if not i:
        return {}
    step = max(1, n // 12)
    return {"marker": _MARKERS[i % len(_MARKERS)], "markevery": (c * step // max(1, runs), step),
            "markersize": 3.5}


def draw_compare(runs, title: str):
    """The figure of ``runs``: a list of ``(label, design, SimResult)`` of one scenario.

    Returns
    -------
    matplotlib.figure.Figure
    """
    with figure_style():
        fig = new_figure(6.2, WIDTH_IN)
        axes = fig.subplots(3, 1, sharex=True)
        if not runs:
            suptitle(fig, title)
            return fig
        plant = runs[0][1].plant
        lams = runs[0][1].analysis.relative_degree
        offs, off = [], 0
        for lam in lams:
            offs.append(off)
            off += lam + 1
        bounded = [0.0, 0.0, 0.0]
        for c, (label, design, res) in enumerate(runs):
            n = res.completed
            if not res.diverged and n:
                e_all = res.ref[:n][:, offs] - res.y[:n]
                bounded[0] = max(bounded[0], float(np.nanmax(np.abs(e_all))))
                bounded[1] = max(bounded[1], float(np.nanmax(np.abs(res.u[:n]))))
                if design.estimates_d:
                    dd = res.d[:n] - res.d_hat[:n]
                    if np.all(np.isfinite(dd)):
                        bounded[2] = max(bounded[2], float(np.max(np.abs(dd))))
        handles = []
        for c, (label, design, res) in enumerate(runs):
            n = res.completed
            k = max(1, n // MAX_POINTS)
            t = res.t[:n:k]
            style = run_style(c, len(runs))
            npts = len(t)
            for i, name in enumerate(plant.output_names):
                e = res.ref[:n:k, offs[i]] - res.y[:n:k, i]
                axes[0].plot(t, e, **style, **_marks(i, npts, c, len(runs)), label=f"{label}, {name}")
                if design.estimates_d:
                    axes[2].plot(t, res.d[:n:k, i] - res.d_hat[:n:k, i], **style, **_marks(i, npts, c, len(runs)),
                                 label=f"{label}, {name}")
            for j, u in enumerate(plant.inputs):
                axes[1].plot(t, res.u[:n:k, j], **style, **_marks(j, npts, c, len(runs)), label=f"{label}, {u}")
            if res.diverged and n:
                for ax in axes:
                    ax.axvline(res.t[n - 1], color=style["color"], lw=0.8, alpha=0.6)
            handles.append(Line2D([], [], **style,
                                  label=label + (f" (diverged at {res.t[n - 1]:.3g} {plant.time_unit})"
                                                 if res.diverged and n else "")))
        outs, ins = [str(x) for x in plant.output_names], [str(u) for u in plant.inputs]
        if max(len(outs), len(ins)) > 1:
            for i in range(max(len(outs), len(ins))):
                what = " / ".join(x[i] for x in (outs, ins) if i < len(x))
                handles.append(Line2D([], [], color="0.35", lw=0.9, **_marks(i, 2),
                                      label=what + ("" if i else " (no marker)")))
        names = ", ".join(str(n) for n in plant.output_names)
        unit = output_unit(plant, 0) if plant.m == 1 else ""
        axes[0].set_ylabel(with_unit("r - y", unit))
        axes[0].set_title(f"(a) tracking error ({names})")
        axes[1].set_ylabel(with_unit(", ".join(str(u) for u in plant.inputs),
                                     plant.unit(str(plant.inputs[0])) if plant.m == 1 else ""))
        axes[1].set_title("(b) control")
        axes[2].set_ylabel(with_unit("d - d_hat", _per_s(unit, lams[0], plant.time_unit) if plant.m == 1 else ""))
        axes[2].set_title("(c) estimation error of d")
        axes[2].set_xlabel(f"t ({plant.time_unit})")
        for ax, b in zip(axes, bounded):
            if b > 0 and any(r.diverged for _, _, r in runs):
                ax.set_ylim(-1.2 * b, 1.2 * b)     # a diverged run does not hide the others
        if not axes[2].get_lines():
            axes[2].text(0.5, 0.5, "no structure here estimates d", ha="center", va="center",
                         transform=axes[2].transAxes)
        ncol = min(3, len(handles))
        rows = -(-len(handles) // ncol)
        fig.legend(handles=handles, loc="lower center", ncol=ncol, fontsize=7,
                   frameon=False, handlelength=3.2)
        suptitle(fig, title)
        fig.tight_layout(rect=(0, (0.18 * rows + 0.1) / 6.2, 1, 1))
        return fig


def compare_figure(runs, path: str | Path, title: str) -> Path:
    """Draw :func:`draw_compare` and write it to ``path`` (``*.png`` or ``*.svg``)."""
    return save_figure(draw_compare(runs, title), path)
