"""The loop at each plant input: Bode, Nyquist, sensitivity, with the margins marked.

The loop is broken at one plant input ``u_j`` with the others closed, the
nominal plant linearised at the operating point, and the controller's internal
``u_applied = u`` closed: the same break as the margins of the stability
analysis (:func:`ude_design.design.stability.loop_at_input`, negative-feedback
convention ``L_j(s)``). One figure per input:

* Bode magnitude and phase of ``L_j(jw) = C (jwI - A)^-1 B + D``, evaluated on
  the state space (no transfer-function polynomial; the phase unwrapped from a
  start within 180 deg of -180 deg), with
  every gain crossover (phase margin: the vertical bar from the critical phase
  ``-180 deg`` (mod 360) to the phase) and every phase crossover (gain margin:
  the bar from ``|L|`` to 0 dB; a negative margin means the loop gain may fall
  by that much, as around an open-loop unstable plant) in the plotted band; the
  delay margin ``min over crossovers of (PM mod 360 deg) / w_c`` in seconds and
  in sample times; ``pi/T``, the controller's Nyquist frequency;
* Nyquist: ``L_j`` for ``w >= 0`` (from its DC value, when finite, to its value
  at infinite frequency or at ``pi/T``) and its mirror image (dashed), arrows in
  the direction of rising ``w``, with the unit circle, the critical point, the
  phase-crossover points and the gain-crossover points. The count of clockwise
  encirclements of -1 is the argument principle's ``N = Z - P``: ``Z`` the
  eigenvalues of the loop closed with unity negative feedback in the right
  half-plane (outside the unit circle for a sampled loop), ``P`` the open loop's
  (poles on the axis or the circle belong to neither, as for a contour indented
  around them);
* sensitivity ``|S| = |1/(1 + L)|`` and complementary sensitivity ``|T| =
  |L/(1 + L)|`` in dB, with the peak of ``|S|`` marked. Where ``|S|`` is largest
  at an end of the band of a continuous loop (``iol_ude``: it rises towards
  ``1/|1 + L(inf)|`` at high frequency), it has no peak there: nothing is
  marked, and the text says what ``|S|`` approaches. A sampled loop's ``|S|`` at
  ``pi/T`` is a peak (the response is mirrored there).

An unstable loop has no margins (:data:`ude_design.design.stability.UNSTABLE_MARGINS`):
when the figure's loop is closed-loop unstable (its margins entry, or Nyquist's
count), or the design's sampled loop is, the figure draws the curves and
Nyquist's count only -- no margin bars, crossover points or peak -- and its text
says ``unstable: margins are not defined``.

A discrete-native structure (``iol_tdc``) has no continuous-time loop: its
figure is that of the sampled loop ``L_j(z)`` on ``z = e^(j w T)``, ``0 < w <=
pi/T`` (:func:`ude_design.design.stability.discrete_loop_at_input`), the loop
its margins are computed on.

:func:`loop_margins` returns the marked numbers (:class:`LoopMargins`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..design.scalar import brent_minimum, brent_root
from ..design.stability import (UNSTABLE_MARGINS, StateMatrices, _at_dc, _freq, _freq_z,
                                _model, discrete_loop_at_input, loop_at_input)
from .figures import with_unit
from .style import figure_style, new_figure, plain_log_ticks, save_figure, suptitle

if TYPE_CHECKING:
    import control

__all__ = ["LoopMargins", "loop_margins", "loop_state", "loop_transfer", "nyquist_counts", "draw_loop", "loop_figures",
           "frequency_grid", "margin_lines", "loop_is_stable", "NYQUIST_VIEW"]

#: Half-width of the Nyquist panel around the origin (widened to show a phase
#: crossover with |L| up to 15).
NYQUIST_VIEW = 2.5


@dataclass(frozen=True)
class LoopMargins:
    """Margins of the loop broken at one plant input (module docstring).

    Attributes
    ----------
    input : str
        The input's name.
    gain_margins : tuple of (float, float)
        ``(margin in dB, phase-crossover frequency in rad/s)`` per phase crossover
        in the plotted band; negative: the gain may fall by that much.
    phase_margins : tuple of (float, float)
        ``(margin in deg, gain-crossover frequency in rad/s)`` per gain crossover.
    delay_margin : float or None
        Seconds; None without a gain crossover.
    peak_sensitivity : (float, float)
        ``(max |S|, frequency in rad/s)`` in the band.
    band : (float, float)
        The plotted frequency band, rad/s.
    peak_inside : bool
        The largest ``|S|`` is a peak: not at an end of a continuous loop's band.
    defined : bool
        False for an unstable loop: it has no margins (the numbers above are the
        curves', not margins), and the figure marks none.
    """

    input: str
    gain_margins: tuple
    phase_margins: tuple
    delay_margin: object
    peak_sensitivity: tuple
    band: tuple
    peak_inside: bool = True
    defined: bool = True

    def smallest_gain_margin(self):
        """The gain margin of least magnitude ``(dB, rad/s)``, or None."""
        return min(self.gain_margins, key=lambda g: abs(g[0])) if self.gain_margins else None

    def smallest_phase_margin(self):
        """The phase margin of least magnitude ``(deg, rad/s)``, or None."""
        return min(self.phase_margins, key=lambda p: abs(p[0])) if self.phase_margins else None


def loop_state(stability, j: int) -> StateMatrices:
    """``L_j`` of :func:`loop_transfer` as :class:`ude_design.design.stability.StateMatrices`
    (``dt``: None for ``L_j(s)``, the sample time for ``L_j(z)``), what the figure reads,
    without importing python-control (most of a second)."""
    m = stability.matrices
    ctrl = m.get("controller_nominal", m["controller"])
    if m.get("sampled_only"):
        return discrete_loop_at_input(ctrl, m["plant_nominal"], m["sample_time"], m["method"], j,
                                      m.get("computation_delay", 0), raw=True)
    return loop_at_input(ctrl, m["plant_nominal"], j, raw=True)


def loop_transfer(stability, j: int) -> control.StateSpace:
    """``L_j(s)`` of the stability analysis' controller and nominal plant (its margins' loop).

    Parameters
    ----------
    stability : Stability
        Its ``matrices`` hold the controller (``controller_nominal``: linearised at
        the nominal loop's equilibrium, else ``controller``) and ``plant_nominal``.
    j : int
        Plant input.

    Returns
    -------
    control.StateSpace
        Continuous; discrete (``dt = T``) for a discrete-native structure.
    """
    L = loop_state(stability, j)
    return _model(L.A, L.B, L.C, L.D, L.dt)


def _sample_time(L) -> float | None:
    """The sample time of a sampled loop, None for a continuous one (python-control's
    continuous ``dt`` is 0, :class:`StateMatrices`' None)."""
    dt = getattr(L, "dt", None)
    return float(dt) if dt else None


def _abcd(L) -> tuple:
    return tuple(np.asarray(M, float) for M in (L.A, L.B, L.C, L.D))


def _poles(L) -> np.ndarray:
    A = _abcd(L)[0]
    return np.linalg.eigvals(A) if A.size else np.zeros(0, complex)


def _zeros(L) -> np.ndarray:
    """The finite transmission zeros of a SISO ``L``: the generalised eigenvalues of its
    system matrix ``[[A, B], [C, D]]`` against ``diag(I, 0)``, without the infinite ones
    (which rounding can leave as huge finite values: beyond 1e12 times the system
    matrix's norm)."""
    import scipy.linalg
    A, B, C, D = _abcd(L)
    n = A.shape[0]
    if not n:
        return np.zeros(0, complex)
    M = np.block([[A, B], [C, D]])
    E = np.zeros_like(M)
    E[:n, :n] = np.eye(n)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = scipy.linalg.eigvals(M, E)
    z = z[np.isfinite(z)]
    return z[np.abs(z) <= 1e12 * max(np.linalg.norm(M, 1), 1e-300)]


#: How near the stability boundary an eigenvalue is taken to lie on it (relative): a
#: double root there splits by about sqrt(eps) = 1.5e-8 from rounding alone.
ON_BOUNDARY = 1e-7


def _unstable_count(vals, discrete: bool) -> int:
    """Eigenvalues outside the unit circle (``discrete``) or in the open right half-plane,
    those on the boundary left out (as a contour indented around them leaves them out):
    within :data:`ON_BOUNDARY` of the circle (``||z| - 1|``), or, continuous, within it
    of the origin (relative to the set's largest magnitude) or of the imaginary axis
    (``Re <= ON_BOUNDARY |lambda|``). A slow unstable mode beyond that counts: ``s =
    0.001`` beside a pole at -2000, ``z = 1 + 5e-7``."""
    vals = np.atleast_1d(np.asarray(vals, complex))
    if not vals.size:
        return 0
    if discrete:
        return int(np.sum(np.abs(vals) > 1.0 + ON_BOUNDARY))
    mag = np.abs(vals)
    scale = float(np.max(mag))
    return int(np.sum((vals.real > ON_BOUNDARY * mag) & (mag > ON_BOUNDARY * scale)))


def nyquist_counts(L) -> tuple[int | None, int]:
    """``(N, P)`` of a SISO loop ``L`` under unity negative feedback: ``P`` its unstable
    poles, ``N = Z - P`` the clockwise encirclements of -1 by the argument principle
    (``Z``: the unstable eigenvalues of ``A - B C / (1 + D)``; module docstring).
    ``N`` is None for an ill-posed loop (``1 + D = 0``)."""
    A, B, C, D = _abcd(L)
    discrete = _sample_time(L) is not None
    P = _unstable_count(_poles(L), discrete)
    e = 1.0 + (float(D.reshape(-1)[0]) if D.size else 0.0)
    if e == 0.0:
        return None, P
    Z = _unstable_count(np.linalg.eigvals(A - B @ C / e), discrete) if A.size else 0
    return Z - P, P


def frequency_grid(L, sample_time: float, n: int = 1500) -> np.ndarray:
    """A log-spaced grid one decade beyond the loop's poles and zeros (and ``pi/T``).

    Parameters
    ----------
    L : StateMatrices or control.StateSpace
    sample_time : float
    n : int

    Returns
    -------
    numpy.ndarray
        rad/s, whole decades at both ends.
    """
    poles = _poles(L)
    roots = np.concatenate([poles, _zeros(L)])
    mags = np.abs(roots[np.isfinite(roots)])
    mags = mags[mags > 1e-9]
    pmax = np.max(np.abs(poles)) if poles.size else 0.0
    if mags.size:
        top = np.max(mags[mags < 1e3 * (pmax + 1e-9)]) if np.any(
            mags < 1e3 * (pmax + 1e-9)) else np.max(mags)
        lo, hi = np.min(mags) / 10.0, max(top * 10.0, math.pi / sample_time)
    else:
        lo, hi = 1e-2, max(1e2, math.pi / sample_time)
    if _sample_time(L) is not None:       # the sampled loop ends at the Nyquist frequency
        return np.logspace(math.floor(math.log10(min(lo, 0.1 / sample_time))),
                           math.log10(math.pi / sample_time), n)
    return np.logspace(math.floor(math.log10(lo)), math.ceil(math.log10(hi)), n)


def _resp(L, w):
    """``L(jw)``, or ``L(e^(jwT))`` of a sampled loop, from the state space."""
    A, B, C, D = _abcd(L)
    T = _sample_time(L)
    w = np.atleast_1d(np.asarray(w, float))
    H = _freq(A, B, C, D, w) if T is None else _freq_z(A, B, C, D, w, T)
    return H[:, 0, 0]


def _peak_s(L, w):
    S = np.abs(1.0 / (1.0 + _resp(L, w)))
    k = int(np.argmax(S))
    lo, hi = math.log10(w[max(k - 1, 0)]), math.log10(w[min(k + 1, len(w) - 1)])
    if hi > lo:
        x, low = brent_minimum(lambda lw: -abs(1.0 / (1.0 + _resp(L, [10 ** lw])[0])),
                               lo, hi, xatol=1e-10)
        if -low >= S[k]:
            return float(-low), float(10 ** x)
    return float(S[k]), float(w[k])


def _grid_crossings(L, w):
    """Gain margins, phase margins and their frequencies of ``L`` on the grid ``w``.

    Sign changes of ``|L| - 1`` (gain crossovers) and of ``Im L`` where ``L`` is real
    and negative at the refined point (phase crossovers; a sign change through a pole
    on the axis is none), refined by Brent's method in ``log w``. For a sampled loop
    the grid ends at the Nyquist frequency, where ``z = -1`` and ``L`` is real: a
    phase crossover when negative.
    """
    lw = np.log10(w)
    H = _resp(L, w)

    def at(x):
        return _resp(L, [10 ** x])[0]
    gm, wpc, pm, wgc = [], [], [], []
    mag = np.abs(H) - 1.0
    for k in np.nonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0)[0]:
        x = brent_root(lambda v: abs(at(v)) - 1.0, lw[k], lw[k + 1], xtol=1e-13)
        ph = float(np.degrees(np.angle(at(x))))
        pm.append(ph + 180.0 if ph <= 0 else ph - 180.0)
        wgc.append(10 ** x)
    im = H.imag
    for k in np.nonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0)[0]:
        x = brent_root(lambda v: at(v).imag, lw[k], lw[k + 1], xtol=1e-13)
        h = at(x)
        if np.isfinite(h) and h.real < 0 and abs(h.imag) <= 1e-6 * abs(h):
            gm.append(1.0 / abs(h))
            wpc.append(10 ** x)
    end = H[-1]
    if _sample_time(L) is not None and end.real < 0 and abs(end.imag) <= 1e-9 * abs(end):
        gm.append(1.0 / abs(end))
        wpc.append(float(w[-1]))
    return gm, pm, wpc, wgc


def loop_margins(L, name: str, w: np.ndarray) -> LoopMargins:
    """Crossovers and margins of ``L`` within the band of ``w`` (module docstring).

    Parameters
    ----------
    L : StateMatrices or control.StateSpace
        SISO loop transfer (negative feedback).
    name : str
        The input's name.
    w : numpy.ndarray
        Frequency grid (rad/s); crossovers outside it are left out.

    Returns
    -------
    LoopMargins
    """
    gm, pm, wpc, wgc = _grid_crossings(L, w)
    lo, hi = float(w[0]), float(w[-1]) * (1 + 1e-12)
    gms = tuple((float(20 * np.log10(g)), float(wc)) for g, wc in zip(np.atleast_1d(gm), np.atleast_1d(wpc))
                if np.isfinite(g) and g > 0 and np.isfinite(wc) and lo <= wc <= hi)
    pms = tuple((float(p), float(wc)) for p, wc in zip(np.atleast_1d(pm), np.atleast_1d(wgc))
                if np.isfinite(p) and np.isfinite(wc) and wc > 0 and lo <= wc <= hi)
    delays = [math.radians(float(np.remainder(p, 360.0))) / wc for p, wc in pms]
    peak = _peak_s(L, w)
    top = peak[1] >= float(w[-1]) * (1 - 1e-9)
    inside = not (peak[1] <= lo * (1 + 1e-9) or (top and _sample_time(L) is None))
    return LoopMargins(input=name, gain_margins=gms, phase_margins=pms,
                       delay_margin=min(delays) if delays else None,
                       peak_sensitivity=peak, band=(lo, hi), peak_inside=inside)


def _s_limit(L) -> float:
    """``|S|`` as the frequency grows without bound: ``1/|1 + D|`` of a continuous loop
    (inf for the ill-posed ``1 + D = 0``)."""
    D = float(np.asarray(L.D).reshape(-1)[0]) if np.size(L.D) else 0.0
    return 1.0 / abs(1.0 + D) if 1.0 + D != 0.0 else math.inf


def _db_text(x: float) -> str:
    db = 20 * math.log10(x)
    return "0" if abs(db) < 1e-9 else f"{db:.3g}"


def margin_lines(mg: LoopMargins, sample_time: float, N: int | None = None,
                 P: int | None = None, time_unit: str = "s", s_limit: float | None = None) -> list:
    """The margins in words, as printed under the loop figure.

    Parameters
    ----------
    mg : LoopMargins
    sample_time : float
        For the delay margin in samples.
    N, P : int, optional
        Clockwise encirclements of -1 and open-loop unstable poles (Nyquist).
    s_limit : float, optional
        ``|S|`` at infinite frequency (:func:`_s_limit`), for a band whose ``|S|`` is
        largest at its high end.

    Returns
    -------
    list of str
    """
    if mg.gain_margins:
        parts = [f"{g:+.3g} dB ({'rise' if g > 0 else 'fall'}) at {wc:.3g} rad/{time_unit}"
                 for g, wc in sorted(mg.gain_margins, key=lambda g: abs(g[0]))]
        gm = ("gain margin " if len(parts) == 1 else "gain margins ") + ", ".join(parts)
    else:
        gm = "gain margin inf (no phase crossover)"
    if mg.phase_margins:
        parts = [f"{p:.3g} deg at {wc:.3g} rad/{time_unit}"
                 for p, wc in sorted(mg.phase_margins, key=lambda p: abs(p[0]))]
        pm = ("phase margin " if len(parts) == 1 else "phase margins ") + ", ".join(parts)
    else:
        pm = "phase margin inf (no gain crossover)"
    dm = ("delay margin inf" if mg.delay_margin is None else
          f"delay margin {mg.delay_margin:.3g} {time_unit} ({mg.delay_margin / sample_time:.3g} samples)")
    ms, wms = mg.peak_sensitivity
    if mg.peak_inside:
        ps = f"peak |S| {ms:.3g} ({20 * math.log10(ms):.3g} dB) at {wms:.3g} rad/{time_unit}"
    elif wms <= mg.band[0] * (1 + 1e-9):
        ps = (f"no peak of |S| in the band: largest, {ms:.3g} ({20 * math.log10(ms):.3g} dB), "
              f"at low frequency (flat below {wms:.3g} rad/{time_unit})")
    else:
        lim = ms if s_limit is None else s_limit
        ps = (f"no peak of |S| in the band: it approaches {lim:.3g} "
              f"({_db_text(lim)} dB) at high frequency")
    lines = [gm, f"{pm}; {dm}", ps]
    if not mg.defined:
        lines = [UNSTABLE_MARGINS]
    if N is not None and P is not None:
        lines.append(f"Nyquist: {N} clockwise encirclements of -1, {P} open-loop unstable poles: "
                     f"{N + P} closed-loop unstable ({'stable' if N + P == 0 else 'UNSTABLE'})")
    return lines


def loop_is_stable(stability, L, unstable_closed_loop: int) -> bool:
    """The figure's loop ``L`` and the design's sampled loop are closed-loop stable: the
    margins entries of :class:`ude_design.design.stability.Stability` (``margins``, and
    ``margins_continuous`` for a continuous ``L``) are defined, and Nyquist counts no
    unstable closed-loop pole (``unstable_closed_loop = N + P``)."""
    entries = [stability.margins]
    if _sample_time(L) is None:
        entries.append(stability.margins_continuous)
    return unstable_closed_loop == 0 and all((e or {}).get("defined", True) for e in entries)


def _critical_phase(phase_deg: float) -> float:
    """The odd multiple of 180 deg nearest to ``phase_deg``."""
    return 180.0 * (2 * round((phase_deg - 180.0) / 360.0) + 1)


def _bode(ax_mag, ax_ph, w, H, label: str) -> None:
    """``|H|`` in dB and its phase in degrees against ``w`` (log axis): the phase unwrapped
    from a start within 180 deg of -180 deg, ticks at multiples of 45 deg."""
    from matplotlib.ticker import MultipleLocator
    with np.errstate(divide="ignore"):
        ax_mag.semilogx(w, 20 * np.log10(np.abs(H)), color="C0", label=label)
    phase = np.angle(H)
    if abs(phase[0] + math.pi) > math.pi:
        phase = phase - 2 * math.pi * round((phase[0] + math.pi) / (2 * math.pi))
    deg = np.degrees(np.unwrap(phase))
    ax_ph.semilogx(w, deg, color="C0", label=label)
    span = float(np.max(deg) - np.min(deg)) if deg.size else 0.0
    ax_ph.yaxis.set_major_locator(MultipleLocator(45.0 * max(1, math.ceil(span / 45.0 / 8))))
    ax_mag.set_xlim(w[0], w[-1])


def _nyquist(ax, L, H, R: float, label: str) -> None:
    """``L`` for ``w >= 0`` (solid; from the DC value when finite, to ``L(inf) = D`` of a
    continuous loop, the grid's last point being ``pi/T`` of a sampled one) and its
    mirror image (dashed), each with two arrows in the direction of rising ``w`` placed
    along the part inside the view ``|L| <= R``."""
    A, B, C, D = _abcd(L)
    sampled = _sample_time(L) is not None
    pts = np.asarray(H, complex)
    dc = _at_dc(A, B, C, D, 1.0 if sampled else 0.0)
    if dc is not None and np.isfinite(dc):
        pts = np.concatenate([[dc], pts])
    if not sampled:
        pts = np.concatenate([pts, [complex(D.reshape(-1)[0]) if D.size else 0j]])
    ax.plot(pts.real, pts.imag, color="C0", label=label)
    mirror = np.conj(pts)[::-1]                  # w from -inf (or -pi/T) up to 0
    ax.plot(mirror.real, mirror.imag, color="C0", ls="--")
    for curve in (pts, mirror):
        _arrows(ax, curve, R)


def _arrows(ax, pts, R: float, n: int = 2) -> None:
    """``n`` arrow heads on the polyline ``pts`` at equal arc lengths of its part inside
    ``|z| <= R``, pointing along it."""
    ok = np.isfinite(pts) & (np.abs(pts) <= R)
    seg = ok[:-1] & ok[1:]
    lengths = np.where(seg, np.abs(np.diff(pts)), 0.0)
    total = float(np.sum(lengths))
    if total <= 0:
        return
    cum = np.cumsum(lengths)
    for k in range(n):
        i = int(np.searchsorted(cum, total * (k + 0.5) / n))
        i = min(i, len(pts) - 2)
        a, b = pts[i], pts[i + 1]
        if a == b:
            continue
        ax.annotate("", xy=(b.real, b.imag), xytext=(a.real, a.imag),
                    arrowprops=dict(arrowstyle="-|>", color="C0", lw=0.0, mutation_scale=10))


def draw_loop(design, stability, j: int):
    """The figure of the loop broken at input ``j`` as a :class:`matplotlib.figure.Figure`.

    Parameters
    ----------
    design : Design
    stability : Stability
    j : int
        Plant input.

    Returns
    -------
    (matplotlib.figure.Figure, LoopMargins)
    """
    plant = design.plant
    u = str(plant.inputs[j])
    T = design.sample_time
    L = loop_state(stability, j)
    sampled = _sample_time(L) is not None
    w = frequency_grid(L, T)
    mg = loop_margins(L, u, w)
    H = _resp(L, w)
    N, P = nyquist_counts(L)
    with figure_style():
        fig = new_figure(7.2)
        gs = fig.add_gridspec(2, 2)
        ax_mag = fig.add_subplot(gs[0, 0])
        ax_ph = fig.add_subplot(gs[1, 0], sharex=ax_mag)
        ax_ny = fig.add_subplot(gs[0, 1])
        ax_s = fig.add_subplot(gs[1, 1])
        _bode(ax_mag, ax_ph, w, H, f"L({u})")
        if N is None or not loop_is_stable(stability, L, N + P):
            mg = replace(mg, defined=False)
        marked = mg.defined
        # Bode: crossovers and margins
        ax_mag.axhline(0.0, color="black", lw=0.7)
        for k, (g_db, wc) in enumerate(mg.gain_margins if marked else ()):
            ax_mag.plot([wc, wc], [-g_db, 0.0], color="C3", lw=2.0, solid_capstyle="butt",
                        label="gain margin" if k == 0 else None)
            ax_mag.plot([wc], [-g_db], "o", color="C3", ms=4)
        ph_lines = ax_ph.get_lines()
        for k, (p, wc) in enumerate(mg.phase_margins if marked else ()):
            if ph_lines:
                phase = float(np.interp(math.log10(wc), np.log10(ph_lines[0].get_xdata()),
                                        ph_lines[0].get_ydata()))
            else:
                phase = float(np.degrees(np.angle(_resp(L, [wc])[0])))
            crit = _critical_phase(phase - p)
            ax_ph.axhline(crit, color="black", lw=0.7, ls=":")
            ax_ph.plot([wc, wc], [crit, crit + p], color="C2", lw=2.0, solid_capstyle="butt",
                       label="phase margin" if k == 0 else None)
            ax_ph.plot([wc], [crit + p], "o", color="C2", ms=4)
            ax_mag.axvline(wc, color="C2", lw=0.7, ls=":")
        for ax in (ax_mag, ax_ph, ax_s):
            ax.axvline(math.pi / T, color="0.4", lw=0.8, ls="--",
                       label="pi/T" if ax is ax_mag else None)
        ax_mag.set_ylabel("|L| (dB)")
        ax_ph.set_ylabel("phase of L (deg)")
        ax_ph.set_xlabel(f"frequency (rad/{plant.time_unit})")
        ax_mag.tick_params(labelbottom=False)
        ax_mag.set_xlabel("")
        ax_mag.legend(loc="lower left", fontsize=7)
        if ax_ph.get_legend_handles_labels()[0]:
            ax_ph.legend(loc="best", fontsize=7)
        # Nyquist near the critical point: unit circle, -1, crossover points
        R = NYQUIST_VIEW
        for g_db, wc in (mg.gain_margins if marked else ()):
            z = _resp(L, [wc])[0]
            if abs(z) < 15.0:
                R = max(R, 1.15 * abs(z))
        _nyquist(ax_ny, L, H, R, f"L({u})")
        th = np.linspace(0, 2 * np.pi, 361)
        ax_ny.plot(np.cos(th), np.sin(th), color="0.5", lw=0.7, ls=":", label="unit circle")
        ax_ny.plot([-1], [0.0], "+", color="red", ms=9, mew=1.5, label="-1")
        for k, (g_db, wc) in enumerate(mg.gain_margins if marked else ()):
            z = _resp(L, [wc])[0]
            ax_ny.plot([z.real], [z.imag], "o", color="C3", ms=5,
                       label="phase crossover" if k == 0 else None)
        for k, (p, wc) in enumerate(mg.phase_margins if marked else ()):
            z = _resp(L, [wc])[0]
            ax_ny.plot([z.real], [z.imag], "s", color="C2", ms=5,
                       label="gain crossover" if k == 0 else None)
        ax_ny.set_xlim(-R, R)
        ax_ny.set_ylim(-R, R)
        ax_ny.set_aspect("equal", adjustable="box")
        ax_ny.set_xlabel("Re L")
        ax_ny.set_ylabel("Im L")
        ax_ny.legend(loc="upper left", fontsize=7)
        # sensitivity
        S = 1.0 / (1.0 + H)
        ax_s.semilogx(w, 20 * np.log10(np.abs(S)), color="C0", label="|S|")
        ax_s.semilogx(w, 20 * np.log10(np.abs(H * S)), color="C1", ls="--", label="|T|")
        ms, wms = mg.peak_sensitivity
        if marked and mg.peak_inside:
            ax_s.plot([wms], [20 * math.log10(ms)], "o", color="C3", ms=5, label="peak |S|")
        ax_s.axhline(0.0, color="black", lw=0.7)
        ax_s.set_xlabel(f"frequency (rad/{plant.time_unit})")
        ax_s.set_ylabel("|S|, |T| (dB)")
        ax_s.set_xlim(w[0], w[-1])
        lo = max(-60.0, float(np.min(20 * np.log10(np.abs(S)))) - 5.0)
        ax_s.set_ylim(lo, max(10.0, 20 * math.log10(ms) + 6.0))
        ax_s.legend(loc="lower right", fontsize=7)
        ax_mag.set_title("Bode")
        ax_ny.set_title(f"Nyquist, near -1 (|L| <= {R:.2g})")
        ax_s.set_title("sensitivity")
        suptitle(fig, f"{design.name} ({design.structure}): "
                     + ("sampled loop" if sampled else "loop")
                     + f" broken at input {with_unit(u, plant.unit(u))}")
        lines = margin_lines(mg, T, N, P, time_unit=design.plant.time_unit,
                             s_limit=None if sampled else _s_limit(L))
        fig.text(0.02, 0.01, "\n".join(lines), ha="left", va="bottom", fontsize=8)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            plain_log_ticks(fig)
            fig.tight_layout(rect=(0, (0.16 * len(lines) + 0.08) / 7.2, 1, 1), h_pad=1.5)
    return fig, mg


def loop_figures(design, stability, out_dir: str | Path, *, stem: str | None = None,
                 fmt: str = "png") -> list:
    """One figure per plant input (module docstring), ``<stem>_loop_<input>.<fmt>``.

    Parameters
    ----------
    design : Design
    stability : Stability
    out_dir : str or Path
        An existing folder.
    stem : str, optional
        File-name prefix (default: the plant name).
    fmt : {"png", "svg"}

    Returns
    -------
    list of Path
    """
    stem = stem or design.name
    out = []
    for j, u in enumerate(design.plant.inputs):
        fig, _ = draw_loop(design, stability, j)
        out.append(save_figure(fig, Path(out_dir) / f"{stem}_loop_{u}.{fmt}"))
    return out
