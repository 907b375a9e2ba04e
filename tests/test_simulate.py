"""Closed-loop simulation (``ude_design.sim.simulate``) and metrics checked independently.

For each stable case of the paper (wing-rock: Figs. 2-4, observer at -200,
IOL+UDE with true states; SRV02: Figs. 6-7 with the observer and with true
states, and the 4096-count encoder) the toolkit's run is repeated here with
nothing of the toolkit but the controller itself:

* the plant's right-hand side is hand-coded from the paper: eq. 48 with the
  coefficients of eq. 54 (nominal) or eq. 55 (true) for the wing rock, eq. 57
  with the parameter values of section 8.2 for the SRV02;
* it is integrated between samples by ``scipy.integrate.solve_ivp`` (DOP853,
  rtol 1e-10, atol 1e-12) with ``u`` held over each sample (the toolkit uses
  classical RK4 in C, four substeps);
* the controller is the generated **double** C library, compiled and loaded with
  ``ude_design.codegen.clib.load_controller`` (a separate build from the simulation
  harness), stepped once per sample time; it measures ``y`` (observer
  structures), ``(theta, omega)`` (``iol_udem``) or the states (``iol_ude``);
* references (and their derivatives), the initial states, the encoder
  quantiser, the actual ``d`` of the UDE form (eqs. 50, 58; eq. 9 for IOL+UDE)
  and the metrics (``max |r - y|`` after the transient window, RMS error,
  peak ``|u|``, RMS(d - d_hat) for t >= transient, per ``ude_design/metrics.py``'s
  docstring) are computed here from the paper and the definitions.

Metrics must agree within 1 % relative; the absolute floor of 1e-9 (rad, V or
rad/s^2) only matters for values far below anything the cases produce: the
smallest metric is ~2e-7 rad (SRV02 square wave, true states) and the two
integrations agree to ~1e-11 rad, so the floor is two decades above the
integration mismatch and two below the smallest value compared.
"""
from __future__ import annotations

import math
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ude_design.report import figures
from ude_design.codegen.clib import load_controller
from ude_design.codegen.export import generate_library, write_library
from ude_design.sim.metrics import case_metrics
from ude_design.pipeline import design_of
from ude_design.model.plantfile import load_plant_file
from ude_design.sim.scenario import cases_from_table, with_duration
from ude_design.sim.simulate import simulate

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None,
                                reason="host C compiler missing")

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
DURATION = 3.0
T = 0.001                     # the plant files' sample time
DEG = math.pi / 180
REL, FLOOR = 1e-2, 1e-9

# ----------------------------------------------------------------------------- the paper's plants
WR_NOMINAL = (5.0, -26.7, 0.765, -2.9, -2.5, 0.75)                      # eq. 54


def wr_coeffs(t: float, true: bool):
    if not true:
        return WR_NOMINAL
    return (5 * math.sin(15 * t), -20.0, 1.0, 3 * math.cos(5 * t), 10 * math.sin(10 * t), 0.5)  # eq. 55


def wr_f(t, phi, p, u, true):
    """p' of eq. 48."""
    c1, c2, c3, c4, c5, c6 = wr_coeffs(t, true)
    return c1 + c2 * phi + c3 * p + c4 * abs(phi) * p + c5 * abs(p) * p + c6 * u


# SRV02, section 8.2
ETA_G, ETA_M, KT, KM, KG, RM, BEQ, JEQ = 0.9, 0.69, 0.00767, 0.00767, 70.0, 2.6, 0.004, 0.0021
SRV_A = -(BEQ * RM + ETA_G * ETA_M * KM * KT * KG ** 2) / (JEQ * RM)     # eq. 57/58
SRV_B = ETA_G * ETA_M * KT * KG / (JEQ * RM)                             # eq. 59


def rhs(plant: str, true: bool):
    if plant == "wing-rock":
        return lambda t, x, u: (x[1], wr_f(t, x[0], x[1], u, true))
    return lambda t, x, u: (x[1], SRV_A * x[1] + SRV_B * u)


def actual_d(plant: str, structure: str, true: bool, t, x, u):
    """d of the UDE form: eq. 50 (a_bar = [c2^, c3^], b0 = c6^), eq. 58 (a_bar = 0),
    or the IOL uncertainty of eq. 9 (true minus nominal right-hand side) for iol_ude."""
    if plant == "srv02":
        return SRV_A * x[:, 1]          # true = nominal parameters: (b - b0) u = 0
    phi, p = x[:, 0], x[:, 1]
    f = np.array([wr_f(tk, a, b, c, true) for tk, a, b, c in zip(t, phi, p, u)])
    if structure == "iol_ude":
        fn = np.array([wr_f(tk, a, b, c, False) for tk, a, b, c in zip(t, phi, p, u)])
        return f - fn
    c1, c2, c3, c4, c5, c6 = WR_NOMINAL
    return f - (c2 * phi + c3 * p + c6 * u)


# ----------------------------------------------------------------------------- the paper's cases
def wr_track(t):
    w = 0.4 * math.pi                   # phi* = 20 sin(0.4 pi t), degrees (section 7)
    a = 20 * DEG
    return np.array([a * np.sin(w * t), a * w * np.cos(w * t), -a * w * w * np.sin(w * t)])


def srv_square(t):
    return np.array([30 * DEG * np.sign(np.sin(2 * t)), 0 * t, 0 * t])   # derivatives zero (8.2)


def srv_sine(t):
    a = 30 * DEG
    return np.array([a * np.sin(2 * t), 2 * a * np.cos(2 * t), -4 * a * np.sin(2 * t)])


def zero(t):
    return np.zeros((3, len(t)))


WR_X0 = (0.2, 0.0)     # the plant file's choice (the paper gives none)
SRV_X0 = (0.0, 0.0)    # section 8.2: zero initial conditions
# name: (plant, structure, true parameters?, reference, x0, quantisation counts, transient of the file)
CASES = {
    "fig2_nominal": ("wing-rock", "observer_iol_udem", False, zero, WR_X0, 0, 2.0),
    "fig3_uncertain": ("wing-rock", "observer_iol_udem", True, zero, WR_X0, 0, 2.0),
    "fig4_tracking": ("wing-rock", "observer_iol_udem", True, wr_track, WR_X0, 0, 2.0),
    "observer_200": ("wing-rock", "observer_iol_udem", False, zero, WR_X0, 0, 2.0),
    "iol_ude_uncertain": ("wing-rock", "iol_ude", True, zero, WR_X0, 0, 2.0),
    "fig6_square": ("srv02", "observer_iol_udem", True, srv_square, SRV_X0, 0, 1.0),
    "fig7_sine": ("srv02", "observer_iol_udem", True, srv_sine, SRV_X0, 0, 1.0),
    "fig6_square_true_states": ("srv02", "iol_udem", True, srv_square, SRV_X0, 0, 1.0),
    "fig7_sine_true_states": ("srv02", "iol_udem", True, srv_sine, SRV_X0, 0, 1.0),
    "encoder_4096": ("srv02", "observer_iol_udem", True, srv_square, SRV_X0, 4096, 1.0),
    "noise_0p5mrad": ("srv02", "observer_iol_udem", True, srv_square, SRV_X0, 0, 1.0),
}
SQUARE_CASES = {"fig6_square", "fig6_square_true_states", "encoder_4096", "noise_0p5mrad"}
# Measurement noise as docs/simulation.md specifies it: numpy's default_rng(seed),
# one normal draw per sample for the measured output (sigma, seed of the file).
NOISE = {"noise_0p5mrad": (0.0005, 1)}


# ----------------------------------------------------------------------------- toolkit side, cached
_PF, _DESIGNS, _RUNS = {}, {}, {}


def _pf(plant):
    if plant not in _PF:
        _PF[plant] = load_plant_file(plant)
    return _PF[plant]


def _scenario(plant, case):
    pf = _pf(plant)
    [sc] = [s for s in cases_from_table(pf.simulation, pf.plant) if s.name == case]
    return with_duration(sc, DURATION)


def _design(plant, sc):
    key = (plant, repr(sorted(sc.overrides.items())))
    if key not in _DESIGNS:
        _DESIGNS[key] = design_of(_pf(plant), **sc.overrides)
    return _DESIGNS[key]


def toolkit(plant, case):
    if (plant, case) not in _RUNS:
        sc = _scenario(plant, case)
        d = _design(plant, sc)
        res = simulate(d, sc, precision="double")
        _RUNS[plant, case] = (d, sc, res, case_metrics(res, case, d.plant.name))
    return _RUNS[plant, case]


# ----------------------------------------------------------------------------- independent side
def independent_run(d, plant, structure, true, reference, x0, counts, tmp, noise=None):
    """The closed loop of the module docstring; returns a dict of per-sample arrays."""
    write_library(generate_library(d, "double"), tmp)
    ctl = load_controller(tmp)
    assert ctl.manifest["precision"] == "double"
    N = int(round(DURATION / T))
    t = np.arange(N) * T
    ref = reference(t).T                # (N, 3): r, r', r''
    f = rhs(plant, true)
    q = 2 * math.pi / counts if counts else 0.0
    nz = np.random.default_rng(noise[1]).normal(0.0, noise[0], N) if noise else np.zeros(N)
    x = np.array(x0, float)
    X = np.zeros((N, 2))
    U, DH, MEAS = np.zeros(N), np.zeros(N), []
    diverged_at = None
    for k in range(N):
        X[k] = x
        if structure in ("iol_ude", "iol", "iol_udem"):
            meas = x.copy()             # states; for the SRV02 (y, y') = (theta, omega)
        else:
            meas = x[:1].copy()         # y = phi / theta
        meas[0] += nz[k]
        if q:
            meas[0] = q * math.floor(meas[0] / q + 0.5)
        MEAS.append(meas)
        if k == 0:
            assert ctl.init(meas) == 0
        rc, u, dh = ctl.step(meas, ref[k])
        assert rc == 0
        U[k], DH[k] = u[0], dh[0]
        sol = solve_ivp(f, (k * T, (k + 1) * T), x, method="DOP853", rtol=1e-10, atol=1e-12,
                        args=(float(u[0]),))
        xn = sol.y[:, -1]
        if not sol.success or not np.all(np.isfinite(xn)) or np.max(np.abs(xn)) > 1e6:
            diverged_at = k
            break
        x = xn
    n = N if diverged_at is None else diverged_at + 1
    return {"t": t[:n], "x": X[:n], "u": U[:n], "d_hat": DH[:n], "r": ref[:n, 0],
            "meas": np.array(MEAS), "diverged_at": diverged_at}


def window(case, t, transient):
    """Samples at least ``transient`` after the start and after every reference step.

    Steps of 30 deg sign(sin 2t) happen at t = j pi/2; the first sample with
    the new value is floor(t_j / T) + 1 (r(0) = 0, so t_0 = 0 counts too)."""
    start = np.zeros_like(t)
    if case in SQUARE_CASES:
        for j in range(int(t[-1] / (math.pi / 2)) + 1):
            ts = (math.floor(j * math.pi / 2 / T) + 1) * T
            start[t >= ts - 1e-12] = ts
    return t - start >= transient - 1e-12


def my_metrics(case, run, transient, structure, plant, true):
    t, r, y, u = run["t"], run["r"], run["x"][:, 0], run["u"]
    e = r - y
    after = window(case, t, transient)
    d = actual_d(plant, structure, true, t, run["x"], u)
    late = t >= transient - 1e-12             # the window after the transient (no steps)
    return {
        "max_abs_error_after_transient": float(np.max(np.abs(e[after]))),
        "rms_error": float(np.sqrt(np.mean(e ** 2))),
        "peak_abs_u": float(np.max(np.abs(u))),
        "rms_d_error": float(np.sqrt(np.mean((d[late] - run["d_hat"][late]) ** 2))),
    }


_INDEP = {}


def independent(case, tmp_path_factory):
    if case not in _INDEP:
        plant, structure, true, reference, x0, counts, _ = CASES[case]
        d, sc, res, met = toolkit(plant, case)
        _INDEP[case] = independent_run(d, plant, structure, true, reference, x0, counts,
                                       tmp_path_factory.mktemp(case), NOISE.get(case))
    return _INDEP[case]


# ----------------------------------------------------------------------------- tests
@pytest.mark.parametrize("case", list(CASES))
def test_case_settings_are_the_papers(case):
    plant, structure, true, reference, x0, counts, transient = CASES[case]
    d, sc, res, met = toolkit(plant, case)
    assert d.structure == structure
    assert d.sample_time == T
    assert sc.plant == ("true" if true else "nominal")
    assert sc.initial_state == pytest.approx(x0, abs=0)
    assert sc.duration == DURATION
    # with_duration keeps the transient window inside the shortened run
    assert sc.transient == min(transient, DURATION / 2)
    assert res.completed == len(res.t) == int(round(DURATION / T))
    np.testing.assert_allclose(res.ref, reference(res.t).T, rtol=1e-12, atol=1e-15)


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_metrics_match_independent_simulation(case, tmp_path_factory):
    plant, structure, true, reference, x0, counts, transient = CASES[case]
    d, sc, res, met = toolkit(plant, case)
    run = independent(case, tmp_path_factory)
    assert run["diverged_at"] is None
    mine = my_metrics(case, run, min(transient, DURATION / 2), structure, plant, true)
    for key, value in mine.items():
        assert met[key] is not None, key
        assert met[key] == pytest.approx(value, rel=REL, abs=FLOOR), (key, met[key], value)
    # the trajectories themselves agree far inside the metric tolerance
    n = len(run["t"])
    assert np.max(np.abs(res.x[:n] - run["x"])) < 1e-7
    assert np.max(np.abs(res.u[:n, 0] - run["u"])) < 1e-6 * max(1.0, np.max(np.abs(run["u"])))
    assert res.rc.tolist() == [0] * n
    # stable cases end converged or bounded, never unstable
    assert met["verdict"] in ("converged", "bounded")
    assert not res.diverged and met["diverged_at_s"] is None


def test_plain_iol_under_eq55_diverges(tmp_path):
    """Talole and Phadke (2009), quoted in section 7: IOL is unstable with eq. 55."""
    d, sc, res, met = toolkit("wing-rock", "iol_uncertain")
    assert d.structure == "iol"
    assert res.diverged and met["verdict"] == "unstable"
    assert met["rms_d_error"] is None           # plain IOL has no estimator
    run = independent_run(d, "wing-rock", "iol", True, zero, WR_X0, 0, tmp_path)
    assert run["diverged_at"] is not None       # the hand-coded plant escapes as well
    # ... at the same sample (the toolkit reports the time of the last sample completed)
    assert met["diverged_at_s"] == pytest.approx(run["diverged_at"] * T, abs=2.5 * T)
    assert met["diverged_at_s"] < DURATION
    # before the blow-up, the two runs agree
    k = run["diverged_at"] - 50
    assert np.max(np.abs(res.x[:k] - run["x"][:k])) < 1e-6


def test_observer_at_minus_50_is_worse_than_minus_100():
    """Fig. 5 text: the slower observer deteriorates the performance; -200 is 'quite similar'."""
    *_, m100 = toolkit("wing-rock", "fig2_nominal")
    *_, m50 = toolkit("wing-rock", "fig5_observer_50")
    *_, m200 = toolkit("wing-rock", "observer_200")
    assert m50["max_abs_error_after_transient"] > 1.5 * m100["max_abs_error_after_transient"]
    assert m50["rms_d_error"] > 100 * m100["rms_d_error"]
    assert m50["peak_abs_u"] > 2 * m100["peak_abs_u"]
    assert m100["verdict"] == "converged" and m50["verdict"] != "converged"
    assert m200["max_abs_error_after_transient"] == pytest.approx(
        m100["max_abs_error_after_transient"], rel=0.05)
    assert m200["peak_abs_u"] == pytest.approx(m100["peak_abs_u"], rel=0.05)


def test_encoder_quantises_the_measurement(tmp_path_factory):
    d, sc, res, met = toolkit("srv02", "encoder_4096")
    q = 2 * math.pi / 4096
    counts = res.meas[:, 0] / q
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)
    err = res.meas[:, 0] - res.y[:, 0]
    assert np.max(np.abs(err)) <= q / 2 + 1e-12
    assert np.max(np.abs(err)) > q / 4               # really quantised, not the true angle
    assert len(np.unique(np.round(counts))) > 10     # and it moves
    # the quantised measurements are the ones measured here independently
    run = independent("encoder_4096", tmp_path_factory)
    np.testing.assert_array_equal(np.round(counts).astype(int),
                                  np.round(run["meas"][:, 0] / q).astype(int))
    # the unquantised square-wave case measures the exact angle
    *_, res0, _ = toolkit("srv02", "fig6_square")
    np.testing.assert_array_equal(res0.meas[:, 0], res0.y[:, 0])


@pytest.mark.slow
@pytest.mark.parametrize("case", ["fig3_uncertain", "iol_ude_uncertain", "fig7_sine",
                                  "fig6_square_true_states"])
def test_figure_has_four_labelled_panels(case, tmp_path):
    plant = CASES[case][0]
    d, sc, res, met = toolkit(plant, case)
    path = figures.case_figure(d, res, tmp_path / f"{case}.png", f"{plant}: {sc.title}")
    assert path.is_file() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    fig = figures.draw_case(d, res, f"{plant}: {sc.title}")
    axes = fig.axes
    assert len(axes) == 4
    # (b) names what the controller knows of y' (an observer's estimate, a measurement,
    # nothing plotted); (d) names d_hat only where the structure computes it
    rate = {"observer_iol_udem": "rate: actual and estimated",
            "iol_udem": "rate: actual and measured"}.get(d.structure, "rate: actual")
    assert [ax.get_title() for ax in axes] == ["output and reference", rate, "control",
                                               "uncertainty d and estimate"]
    unit = "rad"
    for ax in axes:
        assert ax.get_ylabel(), ax.get_title()
        assert ax.get_lines(), ax.get_title()
    a, b, c, dd = axes
    assert unit in a.get_ylabel() and "rad/s" in b.get_ylabel()
    assert ("V" if plant == "srv02" else "rad") in c.get_ylabel()
    for ax in (c, dd):
        assert ax.get_xlabel() == "time (s)"
    for ax in (a, b):                                # the top row shares the time axis
        assert ax.get_shared_x_axes().joined(ax, c) or ax.get_shared_x_axes().joined(ax, dd)
    # (a) output and reference, (b) actual and estimated/measured rate, (d) d and d_hat
    rate_lines = 2 if d.structure in ("observer_iol_udem", "iol_udem") else 1
    assert len(a.get_lines()) == 2 and len(b.get_lines()) == rate_lines and len(dd.get_lines()) == 2
    # the plotted data are the run's (at the plotted sample times: a figure may thin out samples)
    for line, data in ((a.get_lines()[0], res.y[:, 0]), (a.get_lines()[1], res.ref[:, 0]),
                       (c.get_lines()[0], res.u[:, 0]), (dd.get_lines()[1], res.d_hat[:, 0])):
        x = np.asarray(line.get_xdata(), float)
        k = np.round(x / T).astype(int)
        assert len(x) >= 500 and x[0] == 0.0 and x[-1] >= DURATION - 0.01
        np.testing.assert_allclose(x, res.t[k], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(np.asarray(line.get_ydata(), float), data[k])
    if d.structure == "observer_iol_udem":
        assert "estimated" in b.get_lines()[1].get_label()
    elif d.structure == "iol_udem":
        assert "measured" in b.get_lines()[1].get_label()


def test_plant_files_name_the_cases_checked_here():
    """The case list above is the plant files' (so a renamed case cannot go unchecked)."""
    names = set()
    for f in ("wing_rock.toml", "srv02.toml"):
        doc = tomllib.loads((EXAMPLES / f).read_text())
        names |= {c["name"] for c in doc["simulation"]["cases"]}
    assert set(CASES) <= names
    assert names - set(CASES) == {"fig5_observer_50", "iol_uncertain"}


def test_float_measurement_rounds_what_the_controller_sees():
    """``float_measurement``: every measurement the double library receives is a float
    value (and differs from the unrounded run's only by that rounding)."""
    pf = load_plant_file("srv02")
    d = design_of(pf)
    sc = with_duration(cases_from_table(pf.simulation, pf.plant)[0], 0.2)
    plain = simulate(d, sc)
    rounded = simulate(d, sc, float_measurement=True)
    m = rounded.meas[:rounded.completed]
    assert np.array_equal(m, m.astype(np.float32).astype(float))
    p = plain.meas[:plain.completed]
    assert not np.array_equal(p, p.astype(np.float32).astype(float))
    assert np.max(np.abs(m[0] - p[0])) <= 2.0 ** -24 * np.max(np.abs(p[0])) + 1e-300
