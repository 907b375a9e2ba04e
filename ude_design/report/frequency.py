"""The loop at each plant input: Bode, Nyquist, sensitivity, with the margins marked.

The loop is broken at one plant input ``u_j`` with the others closed, the
nominal plant linearised at the operating point, and the controller's internal
``u_applied = u`` closed: the same break as the margins of the stability
analysis (:func:`ude_design.design.stability.loop_at_input`, negative-feedback
convention ``L_j(s)``). One figure per input:

* Bode magnitude and phase (python-control's :func:`control.bode_plot`), with
  every gain crossover (phase margin: the vertical bar from the critical phase
  ``-180 deg`` (mod 360) to the phase) and every phase crossover (gain margin:
  the bar from ``|L|`` to 0 dB; a negative margin means the loop gain may fall
  by that much, as around an open-loop unstable plant) in the plotted band; the
  delay margin ``min over crossovers of (PM mod 360 deg) / w_c`` in seconds and
  in sample times; ``pi/T``, the controller's Nyquist frequency;
* Nyquist (:func:`control.nyquist_plot`, which indents around poles on the
  imaginary axis and compresses large arcs) with the unit circle, the
  critical point, the phase-crossover points and the gain-crossover points;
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
from scipy.optimize import minimize_scalar

from ..design.stability import UNSTABLE_MARGINS, discrete_loop_at_input, loop_at_input
from .figures import with_unit
from .style import figure_style, new_figure, save_figure

if TYPE_CHECKING:
    import control

__all__ = ["LoopMargins", "loop_margins", "loop_transfer", "draw_loop", "loop_figures",
           "frequency_grid", "margin_lines", "loop_is_stable", "NYQUIST_VIEW"]

#: Half-width of the Nyquist panel around the origin (widened to show a phase
#: crossover with |L| up to 15, where python-control starts compressing the curve).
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
    m = stability.matrices
    ctrl = m.get("controller_nominal", m["controller"])
    if m.get("sampled_only"):
        return discrete_loop_at_input(ctrl, m["plant_nominal"], m["sample_time"], m["method"], j,
                                      m.get("computation_delay", 0))
    return loop_at_input(ctrl, m["plant_nominal"], j)


def frequency_grid(L, sample_time: float, n: int = 1500) -> np.ndarray:
    """A log-spaced grid one decade beyond the loop's poles and zeros (and ``pi/T``).

    Parameters
    ----------
    L : control.StateSpace
    sample_time : float
    n : int

    Returns
    -------
    numpy.ndarray
        rad/s, whole decades at both ends.
    """
    roots = np.concatenate([np.atleast_1d(L.poles()), np.atleast_1d(L.zeros())])
    mags = np.abs(roots[np.isfinite(roots)])
    mags = mags[mags > 1e-9]
    if mags.size:
        top = np.max(mags[mags < 1e3 * np.max(np.abs(L.poles()) + 1e-9)]) if np.any(
            mags < 1e3 * np.max(np.abs(L.poles()) + 1e-9)) else np.max(mags)
        lo, hi = np.min(mags) / 10.0, max(top * 10.0, math.pi / sample_time)
    else:
        lo, hi = 1e-2, max(1e2, math.pi / sample_time)
    if L.isdtime():                       # the sampled loop ends at the Nyquist frequency
        return np.logspace(math.floor(math.log10(min(lo, 0.1 / sample_time))),
                           math.log10(math.pi / sample_time), n)
    return np.logspace(math.floor(math.log10(lo)), math.ceil(math.log10(hi)), n)


def _resp(L, w):
    s = 1j * np.asarray(w, float)
    x = np.exp(s * L.dt) if L.isdtime() else s
    return np.asarray(L(x), complex).reshape(-1)


def _peak_s(L, w):
    S = np.abs(1.0 / (1.0 + _resp(L, w)))
    k = int(np.argmax(S))
    lo, hi = math.log10(w[max(k - 1, 0)]), math.log10(w[min(k + 1, len(w) - 1)])
    if hi > lo:
        r = minimize_scalar(lambda lw: -abs(1.0 / (1.0 + _resp(L, [10 ** lw])[0])),
                            bounds=(lo, hi), method="bounded", options={"xatol": 1e-10})
        if -r.fun >= S[k]:
            return float(-r.fun), float(10 ** r.x)
    return float(S[k]), float(w[k])


def _sampled_crossings(L, w):
    """Gain margins, phase margins and their frequencies of a sampled loop on ``w``.

    The response on ``z = e^(j w T)`` up to the Nyquist frequency (the last grid
    point, where ``z = -1`` and ``L`` is real): sign changes of ``|L| - 1`` (gain
    crossovers) and of ``Im L`` where ``Re L < 0`` (phase crossovers, ``z = -1``
    included), refined by Brent's method in ``log w``.
    """
    from scipy.optimize import brentq
    lw = np.log10(w)
    H = _resp(L, w)

    def at(x):
        return _resp(L, [10 ** x])[0]
    gm, wpc, pm, wgc = [], [], [], []
    mag = np.abs(H) - 1.0
    for k in np.nonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0)[0]:
        x = brentq(lambda v: abs(at(v)) - 1.0, lw[k], lw[k + 1], xtol=1e-13)
        ph = float(np.degrees(np.angle(at(x))))
        pm.append(ph + 180.0 if ph <= 0 else ph - 180.0)
        wgc.append(10 ** x)
    im = H.imag
    for k in np.nonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0)[0]:
        x = brentq(lambda v: at(v).imag, lw[k], lw[k + 1], xtol=1e-13)
        h = at(x)
        if h.real < 0:
            gm.append(1.0 / abs(h))
            wpc.append(10 ** x)
    end = H[-1]
    if end.real < 0 and abs(end.imag) <= 1e-9 * abs(end):
        gm.append(1.0 / abs(end))
        wpc.append(float(w[-1]))
    return gm, pm, wpc, wgc


def loop_margins(L, name: str, w: np.ndarray) -> LoopMargins:
    """Crossovers and margins of ``L`` within the band of ``w`` (module docstring).

    Parameters
    ----------
    L : control.StateSpace
        SISO loop transfer (negative feedback).
    name : str
        The input's name.
    w : numpy.ndarray
        Frequency grid (rad/s); crossovers outside it are left out.

    Returns
    -------
    LoopMargins
    """
    if L.isdtime():
        gm, pm, wpc, wgc = _sampled_crossings(L, w)
    else:
        import control      # python-control costs most of a second of import: only here
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gm, pm, _, wpc, wgc, _ = control.stability_margins(L, returnall=True)
    lo, hi = float(w[0]), float(w[-1]) * (1 + 1e-12)
    gms = tuple((float(20 * np.log10(g)), float(wc)) for g, wc in zip(np.atleast_1d(gm), np.atleast_1d(wpc))
                if np.isfinite(g) and g > 0 and np.isfinite(wc) and lo <= wc <= hi)
    pms = tuple((float(p), float(wc)) for p, wc in zip(np.atleast_1d(pm), np.atleast_1d(wgc))
                if np.isfinite(p) and np.isfinite(wc) and wc > 0 and lo <= wc <= hi)
    delays = [math.radians(float(np.remainder(p, 360.0))) / wc for p, wc in pms]
    peak = _peak_s(L, w)
    top = peak[1] >= float(w[-1]) * (1 - 1e-9)
    inside = not (peak[1] <= lo * (1 + 1e-9) or (top and not L.isdtime()))
    return LoopMargins(input=name, gain_margins=gms, phase_margins=pms,
                       delay_margin=min(delays) if delays else None,
                       peak_sensitivity=peak, band=(lo, hi), peak_inside=inside)


def _s_limit(L) -> float:
    """``|S|`` as the frequency grows without bound: ``1/|1 + D|`` of a continuous loop."""
    D = float(np.asarray(L.D).reshape(-1)[0])
    return 1.0 / abs(1.0 + D)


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
    if not L.isdtime():
        entries.append(stability.margins_continuous)
    return unstable_closed_loop == 0 and all((e or {}).get("defined", True) for e in entries)


def _critical_phase(phase_deg: float) -> float:
    """The odd multiple of 180 deg nearest to ``phase_deg``."""
    return 180.0 * (2 * round((phase_deg - 180.0) / 360.0) + 1)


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
    L = loop_transfer(stability, j)
    w = frequency_grid(L, T)
    mg = loop_margins(L, u, w)
    H = _resp(L, w)
    poles = np.atleast_1d(L.poles())
    if L.isdtime():
        P = int(np.sum(np.abs(poles) > 1.0 + 1e-9))
    else:
        P = int(np.sum(poles.real > 1e-6 * max(1.0, float(np.max(np.abs(poles))))))
    with figure_style():
        fig = new_figure(7.2)
        gs = fig.add_gridspec(2, 2)
        ax_mag = fig.add_subplot(gs[0, 0])
        ax_ph = fig.add_subplot(gs[1, 0], sharex=ax_mag)
        ax_ny = fig.add_subplot(gs[0, 1])
        ax_s = fig.add_subplot(gs[1, 1])
        import control      # python-control costs most of a second of import: only here
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            control.bode_plot(L, w, ax=np.array([[ax_mag], [ax_ph]]), dB=True, deg=True,
                              display_margins=False, title="", label=f"L({u})",
                              legend_loc=False)
            nyq = control.nyquist_response(L)
            control.nyquist_plot(nyq, ax=ax_ny, title="", label=f"L({u})", legend_loc=False)
        N = int(nyq.count)
        if not loop_is_stable(stability, L, N + P):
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
        ax_ph.set_xlabel("frequency (rad/s)")
        ax_mag.tick_params(labelbottom=False)
        ax_mag.set_xlabel("")
        ax_mag.legend(loc="lower left", fontsize=7)
        if ax_ph.get_legend_handles_labels()[0]:
            ax_ph.legend(loc="best", fontsize=7)
        # Nyquist near the critical point: unit circle, -1, crossover points
        th = np.linspace(0, 2 * np.pi, 361)
        ax_ny.plot(np.cos(th), np.sin(th), color="0.5", lw=0.7, ls=":", label="unit circle")
        ax_ny.plot([-1], [0.0], "+", color="red", ms=9, mew=1.5, label="-1")
        R = NYQUIST_VIEW
        for k, (g_db, wc) in enumerate(mg.gain_margins if marked else ()):
            z = _resp(L, [wc])[0]
            if abs(z) < 15.0:
                R = max(R, 1.15 * abs(z))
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
        ax_s.set_xlabel("frequency (rad/s)")
        ax_s.set_ylabel("|S|, |T| (dB)")
        ax_s.set_xlim(w[0], w[-1])
        lo = max(-60.0, float(np.min(20 * np.log10(np.abs(S)))) - 5.0)
        ax_s.set_ylim(lo, max(10.0, 20 * math.log10(ms) + 6.0))
        ax_s.legend(loc="lower right", fontsize=7)
        ax_mag.set_title("Bode")
        ax_ny.set_title(f"Nyquist, near -1 (|L| <= {R:.2g})")
        ax_s.set_title("sensitivity")
        fig.suptitle(f"{design.name} ({design.structure}): "
                     + ("sampled loop" if L.isdtime() else "loop")
                     + f" broken at input {with_unit(u, plant.unit(u))}")
        lines = margin_lines(mg, T, N, P, time_unit=design.plant.time_unit,
                             s_limit=None if L.isdtime() else _s_limit(L))
        fig.text(0.02, 0.01, "\n".join(lines), ha="left", va="bottom", fontsize=8)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            fig.tight_layout(rect=(0, (0.16 * len(lines) + 0.08) / 7.2, 1, 1))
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
