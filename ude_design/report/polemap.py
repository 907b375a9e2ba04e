"""Pole maps of a design: the s-plane and the z-plane of the sampled loop.

:func:`pole_map` (s-plane, rad/s) draws every continuous eigenvalue set of the
stability analysis with its own marker and legend entry
(:mod:`ude_design.report.eigensets`), the requested poles (outer loop, observer
and UDE filter ``-1/tau``: what the design asked for) as open circles, and an
arrow from each eigenvalue to its partner in the next set of the modelling chain
(eq. 37 -> implemented, d exogenous -> nominal plant -> true plant) wherever the
two differ, so a move such as the observer-UDE interaction of the paper's Fig. 5
is visible. Partners are paired one to one by the smallest total distance
(:func:`pair_sets`). The lines of constant damping ratio ``zeta = min_damping``
(the design's ``[design.checks]``, default 0.2) bound the region of well-damped
poles; the unstable half-plane is shaded. When the eigenvalues span more than a
decade, a second panel zooms onto the slow ones. A discrete-native structure
(``iol_tdc``), which has no continuous-time sets, shows its sampled sets mapped
back by ``s = ln z / T``.

:func:`z_plane_map` draws the sampled loop: (a) the discrete sets at the
design's sample time with the unit circle and the damping contour ``z =
exp(s T)``; (b) the paths of the discrete eigenvalues of the nominal-plant loop as the
sample time grows from the design's to the largest stable one of its
discretisation method, the eigenvalues there, and the one that reaches the unit
circle first.
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D

from ..design.assignment import min_cost_assignment
from ..design.stability import sampled_eigvals
from ..errors import DesignError
from .eigensets import REQUESTED, SetStyle, eigenvalue_sets, min_damping
from .style import WIDTH_IN, figure_style, new_figure, save_figure, suptitle

__all__ = ["pole_map", "z_plane_map", "draw_pole_map", "draw_z_plane", "requested_poles",
           "pair_sets", "sample_time_paths", "tmax_loop", "ZOOM_RATIO"]

#: A second s-plane panel zooms in when the largest |eigenvalue| exceeds the
#: slow ones by this factor.
ZOOM_RATIO = 15.0
_MOVED = 1e-6          # relative distance below which two partners are "the same"


def requested_poles(design) -> tuple:
    """The poles the design asked for: outer loop, observer, UDE filter (eqs. 6, 27, 15).

    Parameters
    ----------
    design : Design

    Returns
    -------
    tuple of complex
        Per output: the outer-loop poles, the observer poles (for
        ``observer = { implemented_poles = [...] }`` these include the UDE's
        own), and ``-1/tau`` once per filter order for the UDE structures.
    """
    out = []
    lams = design.analysis.relative_degree
    for i, lam in enumerate(lams):
        out += [complex(p) for p in design.outer_requested[i]]
        obs = design.observer_requested[i] if i < len(design.observer_requested) else ()
        out += [complex(p) for p in obs]
        if design.uses_ude and len(obs) <= lam:
            out += [complex(-1.0 / design.tau[i])] * int(design.order[i])
    return tuple(out)


def pair_sets(a, b) -> list:
    """Pairs ``(a_i, b_j)`` of two eigenvalue sets matched one to one by least total distance.

    Parameters
    ----------
    a, b : sequence of complex
        Sets of possibly different sizes (the unmatched rest is left out).

    Returns
    -------
    list of (complex, complex)
    """
    if not len(a) or not len(b):
        return []
    A, B = np.asarray(a, complex), np.asarray(b, complex)
    r, k = min_cost_assignment(np.abs(A[:, None] - B[None, :]))
    return [(complex(A[i]), complex(B[j])) for i, j in zip(r, k)]


def _damping(z: complex) -> float:
    return -z.real / abs(z) if abs(z) > 0 else 1.0


def _verdict_set(sets):
    for style, _, vals, _ in sets:
        if style.key == "implemented_nominal_plant":
            return vals
    for style, _, vals, _ in sets:
        if style.key == "implemented":
            return vals
    return sets[0][2] if sets else ()


def _legend_room(rows: int, height_in: float) -> float:
    """Fraction of the figure's height below the axes for a legend of ``rows`` rows."""
    return min(0.5, (0.21 * rows + 0.15) / height_in)   # 8-pt rows with their spacing


def _ordered(handles, labels):
    """Legend entries: the sets first (as drawn), then the guides."""
    guides = ("damping ratio", "unstable half-plane", "unit circle")
    order = sorted(range(len(labels)), key=lambda i: labels[i].startswith(guides))
    return [handles[i] for i in order], [labels[i] for i in order]


def _limits(points):
    re = [p.real for p in points] or [0.0]
    im = [abs(p.imag) for p in points] or [0.0]
    xmin, xmax = min(min(re), 0.0), max(max(re), 0.0)
    span = max(xmax - xmin, max(im), 1e-9)
    xlo = xmin - 0.1 * span
    xhi = max(xmax + 0.1 * span, 0.15 * span)
    ymax = max(1.2 * max(im), 0.3 * span)
    return (xlo, xhi), (-ymax, ymax)


def _scatter(ax, style: SetStyle, vals, label):
    kw = dict(marker=style.marker, s=style.size, zorder=4, linewidths=1.3)
    if style.hollow:
        kw.update(facecolors="none", edgecolors=style.color)
    else:
        kw.update(c=style.color)
    return ax.scatter([z.real for z in vals], [z.imag for z in vals], label=label, **kw)


def _slow_group(points, cut: float) -> list:
    """The points of ``|z| <= cut``, grown by every point within twice the largest
    magnitude so far (a slow pair just beyond the cut is shown with its neighbours)."""
    slow = [z for z in points if abs(z) <= cut]
    while slow:
        reach = 2.0 * max(abs(z) for z in slow)
        more = [z for z in points if abs(z) <= reach]
        if len(more) == len(slow):
            break
        slow = more
    return slow


def _s_panel(ax, sets, requested, zeta, arrows, limits, first: bool, time_unit: str = "s"):
    (xlo, xhi), (ylo, yhi) = limits
    reach = 4.0 * max(abs(xlo), abs(xhi), abs(ylo), abs(yhi))
    ax.axvspan(0.0, reach, color="red", alpha=0.08, lw=0,
               label="unstable half-plane" if first else None)
    ax.axhline(0.0, color="black", lw=0.6, zorder=1)
    ax.axvline(0.0, color="black", lw=0.6, zorder=1)
    c = math.sqrt(max(0.0, 1.0 - zeta * zeta))
    for sign in (1, -1):
        ax.plot([0.0, -zeta * reach], [0.0, sign * c * reach], ls="--", color="0.45", lw=0.9,
                zorder=2, label=f"damping ratio {zeta:g}" if first and sign == 1 else None)
    if requested:
        _scatter(ax, REQUESTED, requested, REQUESTED.label if first else None)
    for style, label, vals, stable in sets:
        _scatter(ax, style, vals, (label + ("" if stable else " (unstable)")) if first else None)
    for (p, q, color) in arrows:
        ann = ax.annotate("", xy=(q.real, q.imag), xytext=(p.real, p.imag), zorder=3,
                          arrowprops=dict(arrowstyle="->", color=color, lw=0.9, alpha=0.8,
                                          shrinkA=2, shrinkB=3))
        ann.arrow_patch.set_clip_path(ax.patch)   # an arrow from outside stays in its panel
    ax.set_xlim(xlo, xhi)
    ax.set_ylim(ylo, yhi)
    ax.set_xlabel(f"Re s (rad/{time_unit})")
    ax.set_ylabel(f"Im s (rad/{time_unit})")


def draw_pole_map(design, stability):
    """The s-plane figure of :func:`pole_map` as a :class:`matplotlib.figure.Figure`.

    Parameters
    ----------
    design : Design
    stability : Stability

    Returns
    -------
    matplotlib.figure.Figure
    """
    sets = [x for x in eigenvalue_sets(stability, "s", design)]
    if not sets:
        # a discrete-native structure: its sampled sets, mapped back by s = ln z / T
        T = design.sample_time
        sets = [(style, f"{label} (ln z / T)",
                 tuple(complex(np.log(z) / T) for z in vals if abs(z) > 1e-12), stable)
                for style, label, vals, stable in eigenvalue_sets(stability, "z", design)]
    req = requested_poles(design)
    zeta = min_damping(stability, design)
    arrows = []
    for (sa, _, va, _), (sb, _, vb, _) in zip(sets, sets[1:]):
        scale = max([abs(z) for z in (*va, *vb)] + [1.0])
        for p, q in pair_sets(va, vb):
            if abs(p - q) > _MOVED * scale:
                arrows.append((p, q, sb.color))
    points = [z for _, _, vals, _ in sets for z in vals] + list(req)
    R = max([abs(z) for z in points] + [1e-9])
    slow = _slow_group(points, R / ZOOM_RATIO)
    zoom = bool(slow) and len(slow) < len(points)
    height = 4.3 if zoom else 4.6
    with figure_style():
        # full width either way: the two-column legend below needs it (at 0.8 of it, the
        # single panel's legend was cut off at both sides)
        fig = new_figure(height, WIDTH_IN)
        axes = fig.subplots(1, 2) if zoom else [fig.subplots(1, 1)]
        tu = design.plant.time_unit
        _s_panel(axes[0], sets, req, zeta, arrows, _limits(points), True, tu)
        axes[0].set_title("all eigenvalues")
        if zoom:
            _s_panel(axes[1], sets, req, zeta, arrows, _limits(slow), False, tu)
            axes[1].set_title(f"the slow ones (|s| <= {max(abs(z) for z in slow):.3g} rad/{tu})")
        # the least-damped pair of the verdict set, when under the threshold
        cplx = [z for z in _verdict_set(sets) if z.imag > 1e-9 * max(1.0, abs(z))]
        if cplx:
            worst = min(cplx, key=_damping)
            if _damping(worst) < zeta:
                ax = axes[1] if zoom and abs(worst) <= R / ZOOM_RATIO else axes[0]
                ax.annotate(f"damping {_damping(worst):.2g}", xy=(worst.real, worst.imag),
                            xytext=(-8, -6), textcoords="offset points", ha="right", va="top",
                            color="C3",
                            zorder=5, bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none",
                                                alpha=0.8))
        handles, labels = _ordered(*axes[0].get_legend_handles_labels())
        if arrows:
            handles.append(Line2D([], [], color="0.3", lw=0.9, marker=">", markersize=4))
            labels.append("moved by the model (arrows)")
        ncol = 2
        rows = math.ceil(len(labels) / ncol)
        fig.legend(handles, labels, loc="lower center", ncol=ncol, frameon=False)
        suptitle(fig, f"{design.name} ({design.structure}): closed-loop eigenvalues, s-plane")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            fig.tight_layout(rect=(0, _legend_room(rows, height), 1, 1))
    return fig


def pole_map(design, stability, path: str | Path) -> Path:
    """Write the s-plane pole map of ``design`` (module docstring) to ``path``.

    Parameters
    ----------
    design : Design
    stability : Stability
        :func:`ude_design.design.stability.analyze_stability` of ``design``.
    path : str or Path
        ``*.png`` or ``*.svg``.

    Returns
    -------
    Path
    """
    return save_figure(draw_pole_map(design, stability), path)


# ---------------------------------------------------------------------- z-plane
def tmax_loop(stability):
    """(controller, plant) of the loop whose largest stable sample time the analysis gives.

    Parameters
    ----------
    stability : Stability

    Returns
    -------
    (LinearController, LinearPlant)
    """
    m = stability.matrices
    if "controller_nominal" in m:
        return m["controller_nominal"], m["plant_nominal"]
    return m["controller"], m["plant_ude_form"]


def _track(prev: np.ndarray, new: np.ndarray) -> np.ndarray:
    r, k = min_cost_assignment(np.abs(prev[:, None] - new[None, :]))
    out = np.empty(len(prev), complex)       # real at one T may be complex at the next
    out[r] = new[k]
    return out


def sample_time_paths(stability, method: str, T_from: float, T_to: float, steps: int = 80,
                      design=None):
    """Discrete eigenvalues of the sampled nominal-plant loop along sample times.

    The loop whose largest stable sample time ``Stability.max_stable_sample_time``
    gives: the controller and the nominal plant linearised at their equilibrium.

    Parameters
    ----------
    stability : Stability
        Its ``matrices`` hold the linear controller and plant.
    method : str
        Discretisation method.
    T_from, T_to : float
        First and last sample time (geometric steps between them).
    steps : int
    design : Design, optional
        Needed for a discrete-native structure, whose controller depends on the
        sample time (its structure gives the controller at each ``T``).

    Returns
    -------
    (T, Z)
        ``T`` shape ``(steps,)``; ``Z`` shape ``(steps, n)``, column ``j`` one
        eigenvalue followed continuously (paired step to step).
    """
    ctrl, plant = tmax_loop(stability)
    at = lambda T: ctrl  # noqa: E731
    if stability.matrices.get("sampled_only") and design is not None:
        from ..design import structures
        struct = structures.of(design)
        at = lambda T: struct.linear_controller_at(design, T)  # noqa: E731
    Ts = np.geomspace(T_from, T_to, steps) if T_to != T_from else np.array([T_from])
    Z = []
    for T in Ts:
        try:
            c = at(float(T))
        except DesignError:
            # an exact design cannot be redesigned at this T (its sampled pair loses a
            # mode in the hold): the path ends at the last sample time it exists for
            break
        z = sampled_eigvals(c, plant, float(T), method,
                            stability.matrices.get("computation_delay", 0))
        Z.append(z if not Z else _track(Z[-1], z))
    return Ts[:len(Z)], np.array(Z)


def _unit_circle(ax, first):
    th = np.linspace(0, 2 * np.pi, 721)
    ax.plot(np.cos(th), np.sin(th), color="black", lw=0.8, zorder=1,
            label="unit circle" if first else None)
    ax.axhline(0.0, color="black", lw=0.5, zorder=1)
    ax.axvline(0.0, color="black", lw=0.5, zorder=1)


def _z_damping(ax, zeta, T, first):
    c = math.sqrt(max(0.0, 1.0 - zeta * zeta))
    w = np.linspace(0.0, np.pi / (T * max(c, 1e-9)), 400)
    for sign in (1, -1):
        z = np.exp((-zeta + sign * 1j * c) * w * T)
        ax.plot(z.real, z.imag, ls="--", color="0.45", lw=0.9, zorder=2,
                label=f"damping ratio {zeta:g}" if first and sign == 1 else None)


def _zoom_box(ax, pts):
    pts = list(pts) + [1.0 + 0j]
    re = [p.real for p in pts]
    im = [p.imag for p in pts]
    xc, yc = 0.5 * (min(re) + max(re)), 0.5 * (min(im) + max(im))
    half = 0.6 * max(max(re) - min(re), max(im) - min(im), 1e-6)
    ax.set_xlim(xc - half, xc + half)
    ax.set_ylim(yc - half, yc + half)
    ax.set_aspect("equal", adjustable="box")


def draw_z_plane(design, stability):
    """The z-plane figure of :func:`z_plane_map` as a :class:`matplotlib.figure.Figure`.

    Parameters
    ----------
    design : Design
    stability : Stability

    Returns
    -------
    matplotlib.figure.Figure
    """
    T = design.sample_time
    tu = design.plant.time_unit
    method = design.discretization
    zeta = min_damping(stability, design)
    sets = eigenvalue_sets(stability, "z", design)
    T_max = float(stability.max_stable_sample_time.get(method, 0.0))
    with figure_style():
        fig = new_figure(4.0)
        a, b = fig.subplots(1, 2)
        _unit_circle(a, True)
        _z_damping(a, zeta, T, True)
        for style, label, vals, stable in sets:
            _scatter(a, style, vals, f"{label}" + ("" if stable else " (unstable)"))
        _zoom_box(a, [z for _, _, vals, _ in sets for z in vals])
        a.set_title(f"at the design's T = {T:g} {tu} ({method})")
        _unit_circle(b, False)
        if T_max > 0:
            Ts, Z = sample_time_paths(stability, method, min(T, T_max), max(T, T_max),
                                      design=design)
            for j in range(Z.shape[1]):
                b.plot(Z[:, j].real, Z[:, j].imag, color="0.6", lw=0.8, zorder=2,
                       label="path as T grows" if j == 0 else None)
            end = Z[-1] if T_max >= T else Z[0]
            b.scatter(end.real, end.imag, marker="x", s=42, c="C1", zorder=4, linewidths=1.3,
                      label=f"largest stable T = {T_max:.4g} {tu}")
            first = int(np.argmax(np.abs(end)))
            zf = end[first]
            b.scatter([zf.real], [zf.imag], marker="o", s=130, facecolors="none", edgecolors="red",
                      linewidths=1.4, zorder=5, label="leaves the unit circle first")
            z0 = Z[0, first] if T_max >= T else Z[-1, first]
            s0 = np.log(z0) / T
            b.annotate(f"s = {s0.real:.3g}{s0.imag:+.3g}j rad/{tu}\nat T = {T:g} {tu}",
                       xy=(zf.real, zf.imag), xytext=(0.03, 0.04), textcoords="axes fraction",
                       fontsize=7.5, color="red",
                       arrowprops=dict(arrowstyle="->", color="red", lw=0.7, shrinkB=6))
            b.set_title(f"as T grows to {T_max:.4g} {tu} ({method})")
        else:
            b.text(0.5, 0.5, "the continuous nominal-plant loop\nis unstable: no sample time is stable",
                   ha="center", va="center", transform=b.transAxes,
                   bbox=dict(boxstyle="round,pad=0.3", fc="white", ec="0.7"))
            b.set_title("largest stable sample time")
        b.set_xlim(-1.15, 1.15)
        b.set_ylim(-1.15, 1.15)
        b.set_aspect("equal", adjustable="box")
        for ax in (a, b):
            ax.set_xlabel("Re z")
            ax.set_ylabel("Im z")
        ha, la = _ordered(*a.get_legend_handles_labels())
        hb, lb = b.get_legend_handles_labels()
        handles, labels = ha + hb, la + lb
        rows = math.ceil(len(labels) / 2)
        fig.legend(handles, labels, loc="lower center", ncol=2, frameon=False)
        suptitle(fig, f"{design.name} ({design.structure}): sampled loop, z-plane")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            fig.tight_layout(rect=(0, _legend_room(rows, 4.0), 1, 1))
    return fig


def z_plane_map(design, stability, path: str | Path) -> Path:
    """Write the z-plane figure of ``design`` (module docstring) to ``path``.

    Parameters
    ----------
    design : Design
    stability : Stability
    path : str or Path
        ``*.png`` or ``*.svg``.

    Returns
    -------
    Path
    """
    return save_figure(draw_z_plane(design, stability), path)
