"""The time-response figure of one simulated case (the paper's Figs. 2-7 layout).

Per output ``y_i``: (a) output and reference, (b) rate, actual ``y_i'`` and the
controller's estimate or measurement, (c) control, (d) actual ``d_i`` and
``d_hat_i``; every axis is labelled with the output's (or input's) own name and
the plant file's unit.

* One output: the paper's 2 x 2 grid (a) (b) / (c) (d). With relative degree 1
  there is no rate to show (``y'`` is not a state of the UDE form): three
  panels (a), (c), (d) stacked.
* Several outputs: one panel row per output, columns (a) (b) (c) (d); row ``i``
  holds input ``u_i`` in (c). A row whose output has relative degree 1 shows a
  note where the rate would be; with relative degree 1 everywhere the column is
  left out. The y labels name the output (``x (m)``, ``x' (m/s)``, ``d_x
  (m/s^2)``), the legends the lines (``x``, ``reference``; ``actual``,
  ``estimated``).

A run that blew up is marked with its divergence time. Long runs are thinned to
about 2500 plotted points per line (every k-th sample).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import sympy as sp

from ..model.plant import TIME
from .style import WIDTH_IN, figure_style, new_figure, save_figure, suptitle

__all__ = ["case_figure", "draw_case", "PANELS", "MIMO_PANELS", "panel_titles", "output_unit",
           "with_unit"]

#: Panel titles of an observer design that estimates ``d`` (see :func:`panel_titles`).
PANELS = ("output and reference", "rate: actual and estimated", "control", "uncertainty d and estimate")
#: Column titles of the one-row-per-output layout (narrower panels).
MIMO_PANELS = ("output and reference", "rate", "control", "d and estimate")
MAX_POINTS = 2500


def panel_titles(rate: str | None, estimates_d: bool, mimo: bool = False) -> tuple:
    """The four panel titles, naming only what the controller estimates.

    ``rate``: how the controller knows ``y'`` -- ``"estimated"`` (an observer),
    ``"measured"``, or None (no second line in (b)); ``estimates_d``: it computes
    ``d_hat``. Without an estimate the titles say ``rate: actual and measured`` or
    ``rate: actual``, and ``uncertainty d`` (``d`` in the one-row-per-output layout).
    """
    if mimo:
        return (MIMO_PANELS[0], MIMO_PANELS[1], MIMO_PANELS[2],
                MIMO_PANELS[3] if estimates_d else "d")
    return (PANELS[0], f"rate: actual and {rate}" if rate else "rate: actual", PANELS[2],
            PANELS[3] if estimates_d else "uncertainty d")


def output_unit(plant, i: int) -> str:
    """Unit text of output ``i``: its own entry in ``[plant.units]``, else its state's
    (the one rule of the C library's documentation too)."""
    from ..design.structures.base import output_unit as unit_of
    return unit_of(plant, i)


def with_unit(label: str, unit: str) -> str:
    """``"label (unit)"``, or the label alone without a unit."""
    return f"{label} ({unit})" if unit else label


def _per_s(unit: str, power: int, time_unit: str = "s") -> str:
    """``unit`` per ``time_unit`` to the ``power`` (``rad/s``, ``m/min^2``)."""
    if not unit:
        return ""
    return f"{unit}/{time_unit}" if power == 1 else f"{unit}/{time_unit}^{power}"


def _true_rates(design, res):
    """``y_i'`` of the plant along the trajectory (from the UDE-form coordinates)."""
    an = design.analysis
    plant = design.plant
    xi = an.xi_true if res.scenario.plant == "true" else an.xi
    exprs = xi.inline()
    out, off = [], 0
    n = res.completed
    for lam in an.relative_degree:
        if lam > 1:
            f = sp.lambdify([*plant.states, TIME], exprs[off + 1], modules="numpy", dummify=True)
            out.append(np.broadcast_to(np.asarray(f(*res.x[:n].T, res.t[:n]), float), (n,)))
        else:
            out.append(None)
        off += lam
    return out


def _grid(fig, lams):
    """Axes ``ax[i][panel]`` (None where a panel does not exist) and the column list."""
    m = len(lams)
    has_rate = any(lam > 1 for lam in lams)
    panels = [0, 1, 2, 3] if has_rate else [0, 2, 3]
    if m == 1:
        if has_rate:
            a = fig.subplots(2, 2, sharex=True)
            return [{0: a[0, 0], 1: a[0, 1], 2: a[1, 0], 3: a[1, 1]}], [[a[1, 0], a[1, 1]]]
        a = fig.subplots(3, 1, sharex=True)
        return [{0: a[0], 2: a[1], 3: a[2]}], [[a[2]]]
    a = fig.subplots(m, len(panels), sharex=True, squeeze=False)
    rows = [{p: a[i, j] for j, p in enumerate(panels)} for i in range(m)]
    return rows, [list(a[-1, :])]


def draw_case(design, res, title: str):
    """The figure of one run (module docstring) as a :class:`matplotlib.figure.Figure`.

    Parameters
    ----------
    design : Design
    res : SimResult
        The run (:func:`ude_design.sim.simulate.simulate`).
    title : str
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plant = design.plant
    lams = tuple(res.lams)
    m = len(lams)
    n = res.completed
    k = max(1, n // MAX_POINTS)
    t = res.t[:n:k]
    offs, off = [], 0
    for lam in lams:
        offs.append(off)
        off += lam + 1
    rates = _true_rates(design, res)
    siso = m == 1
    has_rate = any(r is not None and res.rate_estimate(i) is not None for i, r in enumerate(rates))
    titles = panel_titles(("estimated" if design.uses_observer else "measured") if has_rate else None,
                          design.estimates_d, mimo=not siso)
    with figure_style():
        if siso:
            fig = new_figure(5.0 if lams[0] > 1 else 6.0)
        else:
            cols = 4 if any(lam > 1 for lam in lams) else 3
            fig = new_figure(1.1 + 1.9 * m, WIDTH_IN if cols == 3 else 7.5)
        rows, bottom = _grid(fig, lams)
        for i, name in enumerate(plant.output_names):
            ax = rows[i]
            unit = output_unit(plant, i)
            lam = lams[i]
            a = ax[0]
            a.plot(t, res.y[:n:k, i], label=name)
            a.plot(t, res.ref[:n:k, offs[i]], "--", label=f"{name} reference" if siso else "reference")
            a.set_ylabel(with_unit(name, unit))
            if 1 in ax:
                b = ax[1]
                if rates[i] is not None:
                    rname = f"{name}' " if siso else ""
                    b.plot(t, rates[i][::k], label=f"{rname}actual")
                    est = res.rate_estimate(i)
                    if est is not None:
                        kind = "estimated" if design.uses_observer else "measured"
                        b.plot(t, est[:n:k], "--", label=f"{rname}{kind}")
                    b.set_ylabel(with_unit(f"{name}'", _per_s(unit, 1, plant.time_unit)))
                else:
                    b.set_axis_off()
                    b.text(0.5, 0.5, f"{name}: relative degree 1,\nno rate to show",
                           ha="center", va="center", transform=b.transAxes)
            c = ax[2]
            for j, u in enumerate(plant.inputs):
                if siso or j == i:
                    c.plot(t, res.u[:n:k, j], label=str(u))
                    c.set_ylabel(with_unit(str(u), plant.unit(str(u))))
            dname = "d" if siso else f"d_{name}"
            d = ax[3]
            d.plot(t, res.d[:n:k, i], label=f"{dname} actual" if siso else "actual")
            if design.estimates_d:
                d.plot(t, res.d_hat[:n:k, i], "--", label=f"{dname} estimated" if siso else "estimated")
            d.set_ylabel(with_unit(dname, _per_s(unit, lam, plant.time_unit)))
            for p, axis in ax.items():
                if siso or i == 0:
                    axis.set_title(titles[p])
                if axis.get_legend_handles_labels()[0]:
                    axis.legend(loc="best", **({} if siso else {"fontsize": 7.5, "handlelength": 1.6}))
        for axis in bottom[0]:
            axis.set_xlabel(f"time ({plant.time_unit})")
            if not axis.axison:          # a note in the last row: label the axis above it
                above = next((r[1] for r in reversed(rows) if r[1].axison), None)
                if above is not None:
                    above.tick_params(labelbottom=True)
                    above.set_xlabel(f"time ({plant.time_unit})")
        if res.diverged:
            fig.text(0.5, 0.005, f"diverged at t = {res.t[n - 1]:.3f} {plant.time_unit}", ha="center",
                     va="bottom", color="red")
        suptitle(fig, title)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            fig.tight_layout()
    return fig


def case_figure(design, res, path: str | Path, title: str) -> Path:
    """Draw the figure of one run (:func:`draw_case`) and write it to ``path``.

    Parameters
    ----------
    design : Design
    res : SimResult
    path : str or Path
        ``*.png`` or ``*.svg``.
    title : str

    Returns
    -------
    Path
    """
    return save_figure(draw_case(design, res, title), path)
