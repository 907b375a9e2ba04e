"""Pole maps and loop figures of a design (ude_design.report.polemap, .frequency).

Checked through matplotlib's objects (axis labels, legend texts, plotted data),
against values derived here by hand:

* wing rock (eq. 54, c2 = -26.7, c3 = 0.765): requested poles -2 +- 1.5j
  (settling time 2 s, damping 0.8), observer poles, UDE filter -1/tau = -100;
  the implemented estimator's eigenvalues are the roots of
  ``s det(sI - A_p + L C_p) + beta_2/tau`` (paper notes), with
  ``beta_1 = 2 w + c3``, ``beta_2 = w^2 + c2 + c3 beta_1`` for an observer
  double pole at ``-w``; the open-loop plant's poles ``s^2 - c3 s - c2`` are
  the loop's two unstable poles (``0.3825 +- 5.153j``);
* a double integrator under plain IOL with outer poles of settling time 1 s,
  damping 0.8 (``m1 = 25``, ``m2 = 8``): the loop broken at the input is
  ``L(s) = (25 + 8 s)/s^2``, whose gain crossover solves ``w^4 = 625 + 64 w^2``,
  phase margin ``atan(8 w/25)``, no phase crossover (gain margin inf), delay
  margin ``PM/w``, and ``|S| = |s^2/(s^2 + 8 s + 25)|`` peaks where a dense
  grid of its own says;
* the two-output plant: one loop figure per input, each named by its input.
"""
from __future__ import annotations

import math
import types
import warnings

import numpy as np
import pytest
from matplotlib.patches import Rectangle

from ude_design import cli
from ude_design.design.stability import discrete_closed_loop
from ude_design.pipeline import load_design
from ude_design.report import eigensets, frequency, polemap
from ude_design.report.design_figures import design_figures

C2, C3 = -26.7, 0.765
TAU = 0.01

DOUBLE_INTEGRATOR = """
name = "dint"
description = "A double integrator with mass m"
[plant]
states  = ["x", "v"]
inputs  = ["F"]
outputs = ["x"]
[plant.units]
x = "m"
F = "N"
[plant.dynamics]
x = "v"
v = "F/m"
[plant.nominal]
m = 2.0
[design]
structure = "iol"
outer = { settling_time = 1.0, damping = 0.8 }
sample_time = 0.001
"""

TWIN = """
name = "twin"
[plant]
states  = ["x", "v", "th", "w"]
inputs  = ["F", "tq"]
outputs = ["x", "th"]
[plant.units]
x = "m"
th = "rad"
F = "N"
tq = "N m"
[plant.dynamics]
x = "v"
v = "F/m"
th = "w"
w = "tq/J"
[plant.nominal]
m = 2.0
J = 0.5
[design]
structure = "iol"
outer = { settling_time = 1.0, damping = 0.8 }
sample_time = 0.001
"""


def estimator_roots(w):
    b1 = 2 * w + C3
    b2 = w * w + C2 + C3 * b1
    return np.roots([1.0, 2 * w, w * w, b2 / TAU])


def legend_texts(fig):
    out = []
    for leg in fig.legends + [ax.get_legend() for ax in fig.axes if ax.get_legend()]:
        out += [t.get_text() for t in leg.get_texts()]
    return out


def collection(ax, label):
    [c] = [c for c in ax.collections if c.get_label() == label]
    off = c.get_offsets()
    return np.asarray(off[:, 0]) + 1j * np.asarray(off[:, 1])


def same_set(a, b, tol=1e-9):
    a, b = sorted(a, key=lambda z: (z.real, z.imag)), sorted(b, key=lambda z: (z.real, z.imag))
    return len(a) == len(b) and all(abs(x - y) <= tol * max(1.0, abs(y)) for x, y in zip(a, b))


def arrows(ax):
    return [(complex(*a.xyann), complex(*a.xy)) for a in ax.texts
            if getattr(a, "arrow_patch", None) is not None and a.get_text() == ""]


@pytest.fixture(scope="module")
def wr(builtin_design):
    _, d, st = builtin_design("wing-rock")
    return d, st


@pytest.fixture(scope="module")
def wr50():
    _, d, st = load_design("wing-rock", observer_poles=[-50.0, -50.0])
    return d, st


def plant_design(tmp_path, text, name):
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    _, d, st = load_design(str(p))
    return d, st


# ---------------------------------------------------------------------- s-plane
def test_pole_map_draws_every_set_and_the_requested_poles(wr):
    d, st = wr
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = polemap.draw_pole_map(d, st)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "Re s (rad/s)" and ax.get_ylabel() == "Im s (rad/s)"
    texts = legend_texts(fig)
    s_keys = [k for k in st.stable if eigensets.set_style(k, st).plane == "s"]
    assert len(s_keys) >= 3
    for key in s_keys:
        label = eigensets.set_style(key, st).label
        [entry] = [t for t in texts if t.startswith(label)]
        drawn = collection(ax, entry)
        assert same_set(drawn, getattr(st, key)), key
    # requested: outer -2 +- 1.5j, observer -100 twice, UDE filter -1/tau
    req = collection(ax, "requested")
    assert same_set(req, [-2 + 1.5j, -2 - 1.5j, -100, -100, -1 / TAU], 1e-12)
    assert "unstable half-plane" in texts and "damping ratio 0.2" in texts
    # the time-varying true plant is labelled as frozen
    assert any(t.startswith("implemented, true plant, frozen at t = 0") for t in texts)


def test_pole_map_guides(wr):
    d, st = wr
    fig = polemap.draw_pole_map(d, st)
    for ax in fig.axes:
        [shade] = [p for p in ax.patches if isinstance(p, Rectangle)]
        assert shade.get_x() == 0.0 and shade.get_x() + shade.get_width() > ax.get_xlim()[1]
        r, g, b_, _ = shade.get_facecolor()
        assert r > 0.9 and g < 0.1 and b_ < 0.1          # red, shaded (alpha < 1)
        rays = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"]
        assert len(rays) == 2
        for ln in rays:
            x, y = np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata())
            assert x[0] == 0 and y[0] == 0
            assert abs(y[1] / x[1]) == pytest.approx(math.sqrt(1 - 0.2 ** 2) / 0.2, rel=1e-12)
            assert x[1] < 0
    # eigenvalues 175 rad/s apart from 2.5 rad/s: a second panel zooms onto the slow ones
    assert len(fig.axes) == 2
    xlo, xhi = fig.axes[1].get_xlim()
    assert xlo > -5 and xhi > 0


def test_pole_map_names_the_least_damped_pair(wr):
    d, st = wr
    fig = polemap.draw_pole_map(d, st)
    z = max((r for r in estimator_roots(100.0) if r.imag > 0), key=lambda r: r.imag)
    zeta = -z.real / abs(z)
    assert 0.1 < zeta < 0.2                      # under the default threshold
    notes = [t.get_text() for ax in fig.axes for t in ax.texts if t.get_text()]
    assert f"damping {zeta:.2g}" in notes


def test_pole_map_arrows_show_the_move_of_figure_5(wr50):
    d, st = wr50
    fig = polemap.draw_pole_map(d, st)
    moves = arrows(fig.axes[0])
    roots = estimator_roots(50.0)
    cplx = [r for r in roots if abs(r.imag) > 1]
    assert len(cplx) == 2 and all(abs(r.imag) > 40 for r in cplx)
    for r in cplx:                               # -50 (eq. 37) moved to the implemented pair
        assert any(abs(tail + 50) < 1e-6 and abs(head - r) < 1e-6 * abs(r) for tail, head in moves)
    # the slow pair is where eq. 37 puts it: no arrow from -2 +- 1.5j to the implemented set
    assert not any(abs(tail - (-2 + 1.5j)) < 1e-6 and head in [complex(z) for z in st.implemented]
                   for tail, head in moves)
    assert "moved by the model (arrows)" in legend_texts(fig)
    # and the implemented loop of this design is unstable, which the legend says
    assert st.stable["implemented"] is False
    assert "implemented, d exogenous (unstable)" in legend_texts(fig)


def test_pole_map_without_a_move_has_no_arrows(tmp_path):
    d, st = plant_design(tmp_path, DOUBLE_INTEGRATOR, "dint")
    fig = polemap.draw_pole_map(d, st)
    assert arrows(fig.axes[0]) == []
    assert "moved by the model (arrows)" not in legend_texts(fig)
    assert len(fig.axes) == 1                    # -4 +- 3j only: no zoom panel


def test_every_key_of_stable_is_drawn_and_the_threshold_is_read(wr):
    """A set the table does not know yet still gets its own entry; checks set the lines."""
    d, st = wr
    fields = {k: getattr(st, k) for k in st.__dataclass_fields__}
    fields["stable"] = {**st.stable, "implemented_nominal_plant": True, "some_new_set": True}
    fields["implemented_nominal_plant"] = tuple(z * 1.1 for z in st.implemented)
    fields["some_new_set"] = (-7 + 0j, -8 + 0j)
    fields["checks"] = ({"name": "min_damping", "value": 0.16, "threshold": 0.35, "passed": False,
                         "message": "..."},)
    fake = types.SimpleNamespace(**fields)
    fig = polemap.draw_pole_map(d, fake)
    texts = legend_texts(fig)
    assert "implemented, nominal plant" in texts and "some new set" in texts
    ax = fig.axes[0]
    assert same_set(collection(ax, "some new set"), [-7, -8])
    assert "damping ratio 0.35" in texts
    ray = [ln for ln in ax.get_lines() if ln.get_linestyle() == "--"][0]
    x, y = ray.get_xdata(), ray.get_ydata()
    assert abs(y[1] / x[1]) == pytest.approx(math.sqrt(1 - 0.35 ** 2) / 0.35, rel=1e-12)
    # arrows now run implemented -> nominal plant (the next set in the chain)
    heads = {round(h.real, 6) + 1j * round(h.imag, 6) for _, h in arrows(ax)}
    for z in fields["implemented_nominal_plant"]:
        assert round(z.real, 6) + 1j * round(z.imag, 6) in heads


# ---------------------------------------------------------------------- z-plane
def test_z_plane_shows_the_sampled_loop_and_the_first_pole_to_leave(wr):
    d, st = wr
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = polemap.draw_z_plane(d, st)
    a, b = fig.axes[:2]
    for ax in (a, b):
        assert ax.get_xlabel() == "Re z" and ax.get_ylabel() == "Im z"
        [circle] = [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 500]
        x, y = np.asarray(circle.get_xdata()), np.asarray(circle.get_ydata())
        assert np.max(np.abs(x * x + y * y - 1)) < 1e-12
    assert same_set(collection(a, "sampled, d exogenous"), st.discrete)
    T_max = st.max_stable_sample_time[d.discretization]
    at_max = collection(b, f"largest stable T = {T_max:.4g} s")
    assert len(at_max) == len(st.discrete) and np.max(np.abs(at_max)) < 1.0
    [first] = collection(b, "leaves the unit circle first")
    assert 1 - 1e-3 < abs(first) < 1.0
    # just beyond T_max that pole is outside the circle, the others inside
    ctrl, pl = st.matrices["controller_nominal"], st.matrices["plant_nominal"]   # T_max's loop
    z = np.linalg.eigvals(discrete_closed_loop(ctrl, pl, 1.02 * T_max, d.discretization))
    out = [v for v in z if abs(v) > 1]
    assert out and min(abs(v - first) for v in out) < 0.05
    assert "unit circle" in legend_texts(fig)


# ---------------------------------------------------------------------- loop figures
@pytest.mark.slow
def test_loop_of_a_double_integrator_by_hand(tmp_path):
    # Euler: the figure is the continuous loop's (an exact discrete design's is L(z))
    d, st = plant_design(tmp_path, DOUBLE_INTEGRATOR + 'discretization = "euler"\n', "dint")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig, mg = frequency.draw_loop(d, st, 0)
    wc = math.sqrt((64 + math.sqrt(64 ** 2 + 4 * 625)) / 2)
    pm = math.degrees(math.atan(8 * wc / 25))
    assert [p for p, _ in mg.phase_margins] == [pytest.approx(pm, rel=1e-6)]
    assert [w for _, w in mg.phase_margins] == [pytest.approx(wc, rel=1e-6)]
    assert mg.gain_margins == () and mg.delay_margin == pytest.approx(math.radians(pm) / wc, rel=1e-6)
    mc = st.margins_continuous             # the figure is the continuous loop's
    assert mc["gain_db"] is None and mc["phase_deg"] == pytest.approx(pm, rel=1e-6)
    w = np.logspace(-2, 4, 200001)
    s = 1j * w
    S = np.abs(s * s / (s * s + 8 * s + 25))
    assert mg.peak_sensitivity[0] == pytest.approx(S.max(), rel=1e-6)
    assert mg.peak_sensitivity[1] == pytest.approx(w[S.argmax()], rel=1e-3)
    ax_mag, ax_ph, ax_ny, ax_s = fig.axes[:4]
    assert ax_mag.get_ylabel() == "|L| (dB)" and ax_ph.get_ylabel() == "phase of L (deg)"
    assert ax_ph.get_xlabel() == "frequency (rad/s)" and ax_s.get_xlabel() == "frequency (rad/s)"
    assert ax_ny.get_xlabel() == "Re L" and ax_ny.get_ylabel() == "Im L"
    # the bar of the phase margin runs from -180 deg to the phase at the crossover
    [bar] = [ln for ln in ax_ph.get_lines() if ln.get_label() == "phase margin"]
    y = np.asarray(bar.get_ydata())
    assert bar.get_xdata()[0] == pytest.approx(wc, rel=1e-6)
    assert y[1] - y[0] == pytest.approx(pm, rel=1e-6) and y[0] % 360 == pytest.approx(180)
    # |S|^2 = w^4 / (w^4 + 14 w^2 + 625) < 1 rises towards 1: it has no peak, the
    # largest value of the band is at its top end, and nothing is marked there
    assert np.all(np.diff(S) > 0) and S.max() < 1
    assert mg.peak_inside is False
    assert not [ln for ln in ax_s.get_lines() if ln.get_label() == "peak |S|"]
    text = "\n".join(t.get_text() for t in fig.texts)
    assert "gain margin inf" in text and f"phase margin {pm:.3g} deg at {wc:.3g} rad/s" in text
    assert f"delay margin {math.radians(pm) / wc:.3g} s" in text
    assert "no peak of |S| in the band: it approaches 1 (0 dB) at high frequency" in text
    assert "0 closed-loop unstable (stable)" in text
    assert "F (N)" in fig._suptitle.get_text()


def test_loop_of_the_paper_design_marks_its_margins(wr):
    d, st = wr
    fig, mg = frequency.draw_loop(d, st, 0)
    # the same break as the continuous loop's margins (the figure's loop)
    rise = [g for g, _ in mg.gain_margins if g > 0]
    fall = [-g for g, _ in mg.gain_margins if g < 0]
    assert min(rise) == pytest.approx(st.margins_continuous["gain_db"], rel=1e-9)
    assert min(fall) == pytest.approx(st.margins_continuous["gain_reduction_db"], rel=1e-9)
    assert mg.smallest_phase_margin()[0] == pytest.approx(st.margins_continuous["phase_deg"], rel=1e-9)
    assert mg.delay_margin == pytest.approx(st.margins_continuous["delay_s"], rel=1e-9)
    assert mg.peak_sensitivity[0] == pytest.approx(st.margins_continuous["peak_sensitivity"], rel=1e-3)
    # gain may rise by 5.8 dB and fall by ~39 dB: two bars, from |L| to 0 dB
    ax_mag = fig.axes[0]
    bars = [ln for ln in ax_mag.get_lines() if ln.get_linewidth() == 2.0]
    assert len(bars) == len(mg.gain_margins) == 2
    for ln, (g, wpc) in zip(bars, mg.gain_margins):
        L = frequency.loop_transfer(st, 0)
        mag_db = 20 * math.log10(abs(complex(L(1j * wpc))))
        assert ln.get_ydata()[0] == pytest.approx(mag_db, abs=1e-6) and ln.get_ydata()[1] == 0
    # the phase bar ends on the plotted phase curve (python-control unwraps it above +180 deg)
    ax_ph = fig.axes[1]
    [bar] = [ln for ln in ax_ph.get_lines() if ln.get_label() == "phase margin"]
    curve = ax_ph.get_lines()[0]
    wgc = bar.get_xdata()[0]
    on_curve = np.interp(np.log10(wgc), np.log10(curve.get_xdata()), curve.get_ydata())
    y = np.asarray(bar.get_ydata())
    assert y[1] == pytest.approx(on_curve, abs=0.05) and (y[0] - 180) % 360 == pytest.approx(0)
    assert y[1] - y[0] == pytest.approx(st.margins_continuous["phase_deg"], rel=1e-9)
    # open loop: the plant's own unstable pair, encircled twice counter-clockwise
    poles = np.roots([1.0, -C3, -C2])
    assert all(p.real > 0 for p in poles)
    text = "\n".join(t.get_text() for t in fig.texts)
    assert "-2 clockwise encirclements of -1, 2 open-loop unstable poles" in text


@pytest.mark.slow
def test_one_loop_figure_per_input_of_a_mimo_plant(tmp_path):
    d, st = plant_design(tmp_path, TWIN + 'discretization = "euler"\n', "twin")   # continuous L(s)
    paths = design_figures(d, st, tmp_path / "figs")
    names = [p.name for p in paths]
    assert names == ["twin_poles.png", "twin_zplane.png", "twin_loop_F.png", "twin_loop_tq.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    wc = math.sqrt((64 + math.sqrt(64 ** 2 + 4 * 625)) / 2)
    for j, unit in ((0, "F (N)"), (1, "tq (N m)")):
        fig, mg = frequency.draw_loop(d, st, j)
        assert unit in fig._suptitle.get_text()
        assert [w for _, w in mg.phase_margins] == [pytest.approx(wc, rel=1e-6)]


# ---------------------------------------------------------------------- design --plot
@pytest.mark.slow
def test_design_plot_option(tmp_path, capsys):
    out = tmp_path / "figs"
    assert cli.main(["design", "wing-rock", "--plot", str(out)]) == 0
    text = capsys.readouterr().out
    files = sorted(p.name for p in out.iterdir())
    assert files == [".ude-design-files.json",      # the manifest of what design --plot wrote
                     "wing_rock_loop_u.png", "wing_rock_poles.png", "wing_rock_zplane.png"]
    assert f"figures in {out}/" in text and "wing_rock_poles.png" in text
    assert cli.main(["design", "wing-rock", "-o", str(tmp_path / "svg"), "--json",
                     "--figure-format", "svg"]) == 0
    import json
    body = json.loads(capsys.readouterr().out)
    assert [p.rsplit("/", 1)[1] for p in body["figures"]] == [
        "wing_rock_poles.svg", "wing_rock_zplane.svg", "wing_rock_loop_u.svg"]
    assert all(open(p).read().startswith("<?xml") for p in body["figures"])


# ---------------------------------------------------------------------- discrete-native structure
@pytest.fixture(scope="module")
def tdc():
    _, d, st = load_design("wing-rock", structure="iol_tdc")
    return d, st


@pytest.mark.slow
def test_tdc_loop_is_the_sampled_loop(tdc):
    """Time-delay control has no continuous-time loop: the figure is L(z) on z = e^(jwT)."""
    d, st = tdc
    T = d.sample_time
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig, mg = frequency.draw_loop(d, st, 0)
    L = frequency.loop_transfer(st, 0)
    assert L.isdtime() and L.dt == T
    assert mg.band[1] == pytest.approx(math.pi / T)
    z = lambda w: complex(L(np.exp(1j * w * T)))  # noqa: E731
    # every marked crossover is one: |L| = 1 at the gain crossovers, L real and negative
    # at the phase crossovers (the Nyquist frequency z = -1 included)
    for p, w in mg.phase_margins:
        assert abs(z(w)) == pytest.approx(1.0, abs=1e-9)
        assert p == pytest.approx(180 + math.degrees(np.angle(z(w))) - 360 * (np.angle(z(w)) > 0),
                                  abs=1e-9)
    for g, w in mg.gain_margins:
        h = z(w)
        assert abs(h.imag) <= 1e-8 * abs(h) and h.real < 0
        assert g == pytest.approx(-20 * math.log10(abs(h)), abs=1e-9)
    assert any(w == pytest.approx(math.pi / T) for _, w in mg.gain_margins)
    # and they are the stability analysis' own (its bisection, this Brent search)
    rise = min(g for g, _ in mg.gain_margins if g > 0)
    fall = min(-g for g, _ in mg.gain_margins if g < 0)
    assert rise == pytest.approx(st.margins["gain_db"], rel=1e-6)
    assert fall == pytest.approx(st.margins["gain_reduction_db"], rel=1e-6)
    assert mg.smallest_phase_margin()[0] == pytest.approx(st.margins["phase_deg"], rel=1e-6)
    assert mg.delay_margin == pytest.approx(st.margins["delay_s"], rel=1e-6)
    assert "sampled loop" in fig._suptitle.get_text()


def test_tdc_pole_maps(tdc):
    d, st = tdc
    assert st.implemented_nominal_plant is None              # no continuous-time sets
    fig = polemap.draw_pole_map(d, st)
    T = d.sample_time
    texts = legend_texts(fig)
    label = eigensets.set_label("discrete_nominal_plant", st, d) + " (ln z / T)"
    assert label in texts
    drawn = collection(fig.axes[0], label)
    # z = 0 (a deadbeat eigenvalue) has no image in the s-plane
    assert same_set(drawn, [np.log(z) / T for z in st.discrete_nominal_plant if abs(z) > 1e-12], 1e-9)
    assert any(abs(z) <= 1e-12 for z in st.discrete_nominal_plant)
    zfig = polemap.draw_z_plane(d, st)
    T_max = st.max_stable_sample_time[d.discretization]
    [first] = collection(zfig.axes[1], "leaves the unit circle first")
    assert 1 - 1e-3 < abs(first) < 1.0 and T_max > T


def test_sample_time_paths_keep_eigenvalues_that_turn_complex(tmp_path):
    """A loop whose sampled spectrum holds a double root (a first-order plant, its
    estimator pair at one point): rounding alone splits a k-fold root by about
    eps**(1/k) times its scale, into two real roots or a complex pair depending on
    the CPU and BLAS.  Every step of the paths is the spectrum computed directly,
    compared through its characteristic polynomial (which a split does not move),
    imaginary parts included; the pair stays within rounding of the double root."""
    from ude_design.report.polemap import sample_time_paths, tmax_loop
    path = tmp_path / "first.toml"
    path.write_text('name = "first"\n[plant]\nstates = ["x"]\ninputs = ["u"]\noutputs = ["x"]\n'
                    'operating_point = { x = 0.0 }\n[plant.dynamics]\nx = "cos(x)*u"\n'
                    '[design]\nouter = { poles = [-5.0] }\nsample_time = 0.001\n'
                    # the emulated loop at each T with the same gains (an exact design is
                    # designed again at each T, so its path is not this one loop's)
                    'discretization = "euler"\n')
    _, d, st = load_design(str(path))
    T, Z = sample_time_paths(st, d.discretization, 1e-4, st.max_stable_sample_time[d.discretization],
                             steps=40, design=d)
    ctrl, plant = tmax_loop(st)
    assert np.iscomplexobj(Z)
    eps = np.finfo(float).eps
    for Tk, row in zip(T, Z):
        A = discrete_closed_loop(ctrl, plant, float(Tk), d.discretization)
        direct = np.linalg.eigvals(A)
        scale = max(1.0, np.linalg.norm(A, 2))
        # coefficients of a polynomial from its roots: rounding of order eps * scale**n
        assert np.allclose(np.poly(row), np.poly(direct), rtol=0, atol=1e3 * eps * scale ** len(row))
        # the double root: split by rounding only, ~sqrt(eps) * scale (100x headroom)
        assert np.max(np.abs(row.imag)) < 100 * np.sqrt(eps) * scale


def test_track_keeps_imaginary_parts_when_a_real_spectrum_turns_complex():
    """The step-to-step pairing of eigenvalues: a real spectrum (numpy gives a real
    array when every eigenvalue is real) followed by a complex pair keeps the pair's
    imaginary parts, each matched to the nearest previous eigenvalue."""
    prev = np.array([0.5, 0.9, 0.8])                      # real dtype, as eigvals returns
    new = np.array([0.85 - 0.1j, 0.85 + 0.1j, 0.5 + 0j])
    out = polemap._track(prev, new)
    assert out[0] == 0.5
    assert {out[1], out[2]} == {0.85 + 0.1j, 0.85 - 0.1j}


def test_slow_panel_holds_the_slow_group_and_arrows_stay_in_their_panel():
    """The zoom takes the poles within 1/15 of the largest magnitude and grows by every
    pole within twice the largest so far: a slow pair at |s| = 5.2 beside a real pole at
    3.85 (largest 60.6) is shown with it; an arrow from a fast pole into the zoom is
    clipped at the panel's edge instead of crossing the figure."""
    from matplotlib.text import Annotation
    from ude_design.report.polemap import _slow_group, draw_pole_map
    pts = [-60.6, -46 + 25j, -46 - 25j, -17.7 + 25.9j, -17.7 - 25.9j, -3.85,
           -3.83 + 3.58j, -3.83 - 3.58j, -3.7 + 7.4j, -3.7 - 7.4j]
    got = _slow_group(pts, 60.6 / 15)
    assert sorted(got, key=abs) == sorted([z for z in pts if abs(z) < 9], key=abs)
    assert _slow_group([-1.0, -100.0], 100 / 15) == [-1.0]
    _, d, st = load_design("srv02")
    fig = draw_pole_map(d, st)
    anns = [c for ax in fig.axes for c in ax.get_children() if isinstance(c, Annotation)
            and c.arrow_patch is not None]
    assert anns and all(a.arrow_patch.get_clip_box() is not None and a.arrow_patch.get_clip_on()
                        for a in anns if a.get_text() == "")


@pytest.mark.slow
def test_z_plane_of_an_exact_design_ends_where_it_cannot_be_redesigned(tmp_path):
    """The tank (exact, the default): its z-plane path redesigns the controller at each T
    up to the largest stable one, beyond a T at which the sampled pair loses a mode in
    the hold (a DesignError); the path ends at the last T it exists for, and the figure
    is drawn."""
    from pathlib import Path
    examples = Path(__file__).resolve().parents[1] / "examples"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, d, st = load_design(str(examples / "tank.toml"))
    assert d.discretization == "exact" and st.matrices["sampled_only"]
    T_max = st.max_stable_sample_time["exact"]
    Ts, Z = polemap.sample_time_paths(st, "exact", d.sample_time, T_max, design=d)
    assert 1 <= len(Ts) == len(Z) and Ts[0] == pytest.approx(d.sample_time)
    out = polemap.z_plane_map(d, st, tmp_path / "z.png")
    assert Path(out).stat().st_size > 0


# ---------------------------------------------------------------------- unstable loop, band edge
BEAM = """
name = "beam"
description = "A beam balanced upright (linearised): y'' = a y + F/J, open-loop unstable"
[plant]
states  = ["x", "v"]
inputs  = ["F"]
outputs = ["x"]
[plant.units]
x = "rad"
F = "N m"
[plant.dynamics]
x = "v"
v = "a*x + F/J"
[plant.nominal]
a = 400.0
J = 0.5
[design]
structure = "observer_iol_udem"
outer = { settling_time = 1.0, damping = 0.8 }
observer = { poles = [-20.0, -20.0] }
ude = { tau = 0.01, order = 1 }
sample_time = 0.001
discretization = "euler"
"""

MARK_LABELS = {"gain margin", "phase margin", "phase crossover", "gain crossover", "peak |S|"}


def _labels(fig):
    return {ln.get_label() for ax in fig.axes for ln in ax.get_lines()}


@pytest.mark.slow
@pytest.mark.parametrize("discretization", ["euler", "exact"])
def test_unstable_loop_figure_draws_no_margins(tmp_path, discretization):
    """The observer at -20 is too slow for this beam: as for Fig. 5 of the paper the
    estimator's loop is s^3 + 40 s^2 + 400 s + b2/tau with b1 = 40 + 0 (no y' term),
    b2 = 400 + a = 800, and 40 * 400 < 800 / 0.01 fails Routh-Hurwitz. The figure draws
    the curves and Nyquist's count, no margin, crossover or peak, and says why: the
    continuous loop's figure (euler) and the sampled loop's (an exact discrete design)."""
    b2_over_tau = (400 + 400.0) / 0.01
    assert 40 * 400 < b2_over_tau
    assert max(r.real for r in np.roots([1, 40, 400, b2_over_tau])) > 0
    d, st = plant_design(tmp_path, BEAM.replace('"euler"', f'"{discretization}"'), "beam")
    L = frequency.loop_transfer(st, 0)
    assert L.isdtime() == (discretization == "exact")
    fig, mg = frequency.draw_loop(d, st, 0)
    assert mg.defined is False
    assert not MARK_LABELS & _labels(fig)
    ax_mag = fig.axes[0]
    assert not [ln for ln in ax_mag.get_lines() if ln.get_linewidth() == 2.0]    # no bars
    for ax in fig.axes[:4]:
        leg = ax.get_legend()
        if leg:
            assert not MARK_LABELS & {t.get_text() for t in leg.get_texts()}
    text = "\n".join(t.get_text() for t in fig.texts)
    assert "unstable: margins are not defined" in text
    assert "margin " not in text and "peak |S|" not in text and " dB" not in text
    assert "closed-loop unstable (UNSTABLE)" in text


@pytest.mark.slow
def test_stable_loop_of_the_same_beam_keeps_its_margins(tmp_path):
    """The same beam with the observer at -200: 400 * 40000 > (40000 + 400) / 0.01
    (b1 = 400, b2 = 40000 + a), Routh-Hurwitz holds and the margins are marked."""
    assert 400 * 40000 > (40000 + 400) / 0.01
    d, st = plant_design(tmp_path, BEAM.replace("-20.0, -20.0", "-200.0, -200.0"), "beam")
    fig, mg = frequency.draw_loop(d, st, 0)
    assert mg.defined is True
    assert {"phase margin", "gain margin"} <= _labels(fig)
    assert "margins are not defined" not in "\n".join(t.get_text() for t in fig.texts)


@pytest.mark.slow
def test_no_peak_of_s_at_the_band_edge(tmp_path):
    """iol_ude on a double integrator: |S| rises monotonically towards 1 (L strictly
    proper: |S(jw)| -> 1) and is largest at the top of the band, where it has no peak:
    nothing is marked there and the text says what |S| approaches."""
    text = DOUBLE_INTEGRATOR.replace('structure = "iol"',
                                     'structure = "iol_ude"\nude = { tau = 0.02, order = 1 }\n'
                                     'discretization = "euler"')
    d, st = plant_design(tmp_path, text, "dint_ude")
    L = frequency.loop_transfer(st, 0)
    assert not L.isdtime() and float(L.D[0, 0]) == 0.0
    A, B, C = (np.asarray(x, float) for x in (L.A, L.B, L.C))

    def S(w):
        h = (C @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B))[0, 0]
        return abs(1.0 / (1.0 + h))
    ws = np.logspace(2, 4, 400)
    vals = np.array([S(w) for w in ws])
    assert np.all(np.diff(vals) > 0) and vals[-1] < 1.0 and S(1e7) == pytest.approx(1.0, abs=1e-6)
    fig, mg = frequency.draw_loop(d, st, 0)
    assert mg.peak_inside is False and mg.peak_sensitivity[1] == pytest.approx(1e4)
    assert "peak |S|" not in _labels(fig)
    lines = "\n".join(t.get_text() for t in fig.texts)
    assert "no peak of |S| in the band: it approaches 1 (0 dB) at high frequency" in lines
    assert "peak |S|" not in lines


# ---------------------------------------------------------------------- against python-control
def _control_numbers(L, w):
    """python-control's count of encirclements, its response on ``w`` and, for a
    continuous loop, its margins inside the band of ``w``: a second computation of what
    the figure draws from the state space."""
    import control
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        count = int(control.nyquist_response(L).count)
        x = np.exp(1j * w * L.dt) if L.isdtime() else 1j * w
        H = np.asarray(L(x), complex).reshape(-1)
        if L.isdtime():
            return count, H, None
        gm, pm, _, wpc, wgc, _ = control.stability_margins(L, returnall=True)
    lo, hi = w[0], w[-1]
    gms = sorted(20 * math.log10(g) for g, wc in zip(np.atleast_1d(gm), np.atleast_1d(wpc))
                 if np.isfinite(g) and g > 0 and lo <= wc <= hi)
    pms = sorted(p for p, wc in zip(np.atleast_1d(pm), np.atleast_1d(wgc))
                 if np.isfinite(p) and lo <= wc <= hi)
    return count, H, (gms, pms)


@pytest.mark.parametrize("case", ["wing-rock", "srv02", "beam-unstable", "beam-exact", "twin-tq",
                                  "dint-exact"])
def test_loop_numbers_agree_with_python_control(tmp_path, builtin_design, case):
    """The figure's Nyquist count (N = Z - P from the closed loop's eigenvalues), its
    response and its crossings (a grid search refined by Brent) agree with python-control's
    contour count, Horner evaluation and polynomial margins: open-loop unstable (wing
    rock, P = 2), stable (SRV02), closed-loop unstable (the beam with a slow observer),
    a sampled L(z) (the beam designed exactly) and the second input of a MIMO plant."""
    j = 0
    if case in ("wing-rock", "srv02"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _, d, st = builtin_design(case)
    elif case == "dint-exact":                # a double pole of the plant at z = 1
        d, st = plant_design(tmp_path, DOUBLE_INTEGRATOR + 'discretization = "exact"\n', "dint")
    elif case == "twin-tq":
        d, st = plant_design(tmp_path, TWIN + 'discretization = "euler"\n', "twin")
        j = 1
    else:
        text = BEAM.replace('"euler"', '"exact"') if case == "beam-exact" else BEAM
        d, st = plant_design(tmp_path, text, "beam")
    S = frequency.loop_state(st, j)
    L = frequency.loop_transfer(st, j)
    w = frequency.frequency_grid(S, d.sample_time)
    count, H, margins = _control_numbers(L, w)
    N, P = frequency.nyquist_counts(S)
    assert N == count
    if case == "wing-rock":                   # the plant's own unstable pair (module docstring)
        assert (N, P) == (-2, 2)
    if case == "dint-exact":                  # on the circle: neither unstable nor encircled
        assert (N, P) == (0, 0)
    if case.startswith("beam"):
        assert N + P > 0                      # the slow observer's loop is unstable
    ours = frequency._resp(S, w)
    assert np.max(np.abs(ours - H) / np.maximum(np.abs(H), 1e-300)) < 1e-8
    # the zeros that shape the grid: within 1e6 of the poles' scale (an infinite zero
    # that rounding leaves finite lies far beyond, in either computation)
    reach = 1e6 * np.max(np.abs(np.linalg.eigvals(np.asarray(L.A, float))))
    z_ours = np.asarray(frequency._zeros(S))
    z_ctrl = np.asarray(L.zeros(), complex)
    z_ours, z_ctrl = (np.sort_complex(z[np.isfinite(z) & (np.abs(z) <= reach)]) for z in (z_ours, z_ctrl))
    assert len(z_ours) == len(z_ctrl)
    scale = max(np.max(np.abs(z_ctrl), initial=0.0), 1e-300)
    # each zero has its twin in the other set (repeated zeros split by eps^(1/k): 1e-4)
    assert all(np.min(np.abs(z_ctrl - z)) <= 1e-4 * scale for z in z_ours)
    if margins is not None:
        mg = frequency.loop_margins(S, "u", w)
        gms, pms = margins
        assert sorted(g for g, _ in mg.gain_margins) == pytest.approx(gms, rel=1e-6, abs=1e-9)
        assert sorted(p for p, _ in mg.phase_margins) == pytest.approx(pms, rel=1e-6, abs=1e-9)


def test_loop_figure_curves_are_the_loops_response(wr):
    """What the panels plot, against python-control's own evaluation of L(jw): the Bode
    magnitude in dB, the phase (mod 360), the Nyquist curve from L(0) to L(inf) = D and
    its mirror image."""
    d, st = wr
    fig, _ = frequency.draw_loop(d, st, 0)
    L = frequency.loop_transfer(st, 0)
    ax_mag, ax_ph, ax_ny = fig.axes[:3]
    mag = ax_mag.get_lines()[0]
    w = np.asarray(mag.get_xdata())
    H = np.asarray(L(1j * w), complex).reshape(-1)
    assert np.allclose(mag.get_ydata(), 20 * np.log10(np.abs(H)), rtol=0, atol=1e-7)
    ph = np.asarray(ax_ph.get_lines()[0].get_ydata())
    diff = np.remainder(ph - np.degrees(np.angle(H)) + 180.0, 360.0) - 180.0
    assert np.max(np.abs(diff)) < 1e-6
    assert np.max(np.abs(np.diff(ph))) < 90.0              # unwrapped: no jump of 360
    primary, mirror = ax_ny.get_lines()[:2]
    z = np.asarray(primary.get_xdata()) + 1j * np.asarray(primary.get_ydata())
    Dval = complex(np.asarray(L.D).reshape(-1)[0])
    assert z[-1] == Dval and np.allclose(z[-len(w) - 1:-1], H, rtol=1e-9, atol=0)
    zm = np.asarray(mirror.get_xdata()) + 1j * np.asarray(mirror.get_ydata())
    assert np.array_equal(zm, np.conj(z)[::-1])
    assert mirror.get_linestyle() == "--"


@pytest.mark.parametrize("num, den, dt, P", [
    ([3000.0, 3000.0], np.polymul([1, -0.001], [1, 2000]), None, 1),   # slow unstable pole
    ([1.0], np.polymul([1, -0.002], [1, 2000]), None, 1),              # closed loop unstable too
    ([1e-6], np.polymul([1, -math.exp(0.05 * 1e-5)], [1, -0.5]), 1e-5, 1),   # z = 1 + 5e-7
    ([8.0, 25.0], [1.0, 0.0, 0.0], None, 0),                           # a double integrator
    ([1.0, 0.0, 4.0], [1.0, 0.5, 0.0, 0.0], None, 0),                  # integrators, zeros at +-2j
])
def test_nyquist_count_of_slow_modes_and_integrators(num, den, dt, P):
    """Slow unstable modes count (a pole at 0.001 beside one at -2000, z = 1 + 5e-7);
    integrators lie on the boundary and do not: N and P against python-control's contour
    and the poles by hand."""
    import control

    from ude_design.design.stability import StateMatrices

    G = control.tf(num, den) if dt is None else control.tf(num, den, dt)
    S = control.ss(G)
    L = StateMatrices(*(np.asarray(M, float) for M in (S.A, S.B, S.C, S.D)), dt)
    N, P_ours = frequency.nyquist_counts(L)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        count = int(control.nyquist_response(G).count)
    assert (N, P_ours) == (count, P)
