"""The numbers do not depend on the user's units (docs/design.md, "Any units").

Two plants, each written in two systems of units:

- a charge-driven parallel-plate MEMS actuator, ``x'' = (-k x - c x' + Q^2/(2 epsA))/m``,
  ``Q' = i``, in SI (metres, coulombs, amperes: terms of 1e-29) and in um / pC / uA;
- a two-tank process in seconds and in minutes (``[plant].time_unit = "min"``).

The change of units maps every gain, pole and polynomial by hand-derived factors;
the tests check the maps, the verdicts, the largest stable sample times, and the
matrix exponential of the badly scaled sampled loop against 60-digit mpmath.
"""

from __future__ import annotations

import math
import re
import tomllib

import mpmath
import numpy as np
import pytest

from ude_design.design.discretize import expm_scaled
from ude_design.design.load import design_of
from ude_design.design.stability import analyze_stability, discrete_closed_loop
from ude_design.errors import UdeDesignError
from ude_design.model.analysis import analyze
from ude_design.model.plant import make_plant
from ude_design.model.plantfile import parse_plant_file
from ude_design.model.scales import state_scales

EPSA, K, M, C = 8.854e-20, 1.0, 1e-9, 3.2e-6
X0 = 0.5e-6
Q0 = math.sqrt(2 * EPSA * K * X0)        # the equilibrium charge, by hand


def _mems(units: str, discretization: str = "euler") -> dict:
    """The MEMS plant file in SI (``units = "si"``) or um / pC / uA (``"micro"``).

    In um / pC / uA: x = 1e6 x_SI, Q = 1e12 Q_SI, i = 1e6 i_SI, so Q' = 1e6 i and
    Q^2/(2 epsA) keeps its value when epsA is written 1e18 epsA_SI (force in N on um
    terms: every term of x'' scales by 1e6, as x'' does)."""
    if units == "si":
        xs, qs, eps, kq = 1.0, 1.0, EPSA, 1.0
    else:
        xs, qs, eps, kq = 1e6, 1e12, EPSA * 1e18, 1e6
    text = f"""
name = "mems"
[plant]
states = ["x", "v", "Q"]
inputs = ["i"]
outputs = ["x"]
operating_point = {{ x = {X0 * xs!r}, v = 0.0, Q = {Q0 * qs!r} }}
[plant.dynamics]
x = "v"
v = "(-k*x - c*v + Q**2/(2*epsA))/m"
Q = "kq*i"
[plant.nominal]
m = {M!r}
k = {K!r}
c = {C!r}
epsA = {eps!r}
kq = {kq!r}
[plant.true]
k = 1.1
[design]
structure = "observer_iol_udem"
sample_time = 1e-6
outer = {{ settling_time = 2e-4, damping = 0.8 }}
observer = {{ poles = [-2e5, -2e5, -2e5] }}
ude = {{ tau = 2e-5 }}
discretization = "{discretization}"
"""
    return tomllib.loads(text)


def _tanks(unit: str) -> dict:
    """Two tanks in series in seconds, or in minutes: every rate x60, every time /60,
    the inflow in m^3/min (x60)."""
    f = 60.0 if unit == "min" else 1.0
    text = f"""
name = "tanks"
[plant]
time_unit = "{unit}"
states = ["h1", "h2"]
inputs = ["q"]
outputs = ["h2"]
operating_point = {{ h1 = 1.0, h2 = 0.64 }}
[plant.dynamics]
h1 = "(q - k1*sqrt(h1))/A1"
h2 = "(k1*sqrt(h1) - k2*sqrt(h2))/A2"
[plant.nominal]
k1 = {0.004 * f!r}
k2 = {0.005 * f!r}
A1 = 2.0
A2 = 1.5
[plant.true]
k1 = {0.0045 * f!r}
A2 = 1.6
[design]
structure = "observer_iol_udem"
outer = {{ settling_time = {600.0 / f!r}, damping = 0.8 }}
observer = {{ poles = [{-0.1 * f!r}, {-0.1 * f!r}] }}
ude = {{ tau = {5.0 / f!r} }}
sample_time = {0.1 / f!r}
discretization = "zoh"
"""
    return tomllib.loads(text)


def _design(doc):
    pf = parse_plant_file(doc)
    d = design_of(pf)
    return d, analyze_stability(d)


@pytest.fixture(scope="module")
def mems():
    return {u: _design(_mems(u)) for u in ("si", "micro")}


@pytest.fixture(scope="module")
def tanks():
    return {u: _design(_tanks(u)) for u in ("s", "min")}


def _poly_close(p, q, tol=1e-9):
    """Coefficient by coefficient, against the polynomial's own scale."""
    p, q = np.real_if_close(np.asarray(p)), np.real_if_close(np.asarray(q))
    scale = np.max(np.abs(q))
    return p.shape == q.shape and np.max(np.abs(p - q)) <= tol * scale


def test_mems_in_si_units_is_designed(mems):
    d, st = mems["si"]
    # b(x) = Q/(epsA m) at the operating point, by hand
    assert float(d.analysis.ude_form.b0[0][0]) == pytest.approx(Q0 / (EPSA * M), rel=1e-9)
    assert st.stable["implemented_nominal_plant"] and st.stable["discrete_nominal_plant"]


def test_mems_gains_and_polynomials_are_the_same_in_both_units(mems):
    (d1, s1), (d2, s2) = mems["si"], mems["micro"]
    g1, g2 = d1.gains_dict(), d2.gains_dict()
    # y = x scales by 1e6 in every derivative: the outer and observer gains (rates) and
    # b0 (x''' per i: 1e6/1e6) are unchanged
    for key in ("m", "L", "b0", "tau"):
        a, b = np.array(g1[key], float), np.array(g2[key], float)
        assert np.allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(a))), key
    for key in ("implemented_nominal_plant", "implemented_true_plant", "discrete_nominal_plant",
                "discrete_true_plant"):
        assert _poly_close(np.poly(getattr(s1, key)), np.poly(getattr(s2, key))), key
    assert s1.verdict()[0] == s2.verdict()[0]
    for m in s1.max_stable_sample_time:
        assert s1.max_stable_sample_time[m] == pytest.approx(s2.max_stable_sample_time[m], rel=1e-3)


def test_mems_true_plant_equilibrium_is_found_in_both_units(mems):
    # the true plant (k = 1.1) rests at x0 with Q = sqrt(2 epsA k_true x0): it exists, so
    # the true-plant sets are part of the verdict in both units
    for u, (d, st) in mems.items():
        pt = st.true_plant_point
        assert pt.found, (u, pt.note)
        q_true = math.sqrt(2 * EPSA * 1.1 * X0) * (1.0 if u == "si" else 1e12)
        assert pt.x[2] == pytest.approx(q_true, rel=1e-6), u


def test_mems_zoh_sampled_loop_is_stable_and_its_exponential_is_exact():
    d, st = _design(_mems("micro", "zoh"))
    ctrl, plant = st.matrices["controller_nominal"], st.matrices["plant_nominal"]
    T = d.sample_time
    D = discrete_closed_loop(ctrl, plant, T, "zoh")
    rho = max(abs(np.linalg.eigvals(D)))
    # the same loop with both exponentials in 60 digits
    n, nu, ns = plant.A.shape[0], plant.B.shape[1], ctrl.A.shape[0]

    def mp_expm(Mx):
        with mpmath.workdps(60):
            return np.array(mpmath.expm(mpmath.matrix(Mx.tolist())).tolist(), dtype=float)
    aug = np.zeros((n + nu, n + nu))
    aug[:n, :n], aug[:n, n:] = plant.A * T, plant.B * T
    E, E_ref = expm_scaled(aug), mp_expm(aug)
    # entry by entry in the balanced coordinates of the matrix itself
    sc = np.array([max(np.max(np.abs(E_ref[i, :])), 1e-300) for i in range(n + nu)])
    assert np.max(np.abs(E - E_ref) / sc[:, None]) <= 1e-12
    caug = np.zeros((2 * ns, 2 * ns))
    caug[:ns, :ns], caug[:ns, ns:] = ctrl.A * T, np.eye(ns) * T
    Ec, Ec_ref = expm_scaled(caug), mp_expm(caug)
    scc = np.array([max(np.max(np.abs(Ec_ref[i, :])), 1e-300) for i in range(2 * ns)])
    assert np.max(np.abs(Ec - Ec_ref) / scc[:, None]) <= 1e-10
    # ... and the sampled loop built from the 60-digit exponentials has the same radius
    Phi, Gam = E_ref[:n, :n], E_ref[:n, n:]
    Ad, Bd = Ec_ref[:ns, :ns], Ec_ref[:ns, ns:]
    Ak = Ad + Bd @ ctrl.Bu @ ctrl.C
    Bk = Bd @ (ctrl.Bm + ctrl.Bu @ ctrl.Dm)
    Dref = np.vstack([np.hstack([Phi + Gam @ ctrl.Dm @ plant.M, Gam @ ctrl.C]),
                      np.hstack([Bk @ plant.M, Ak])])
    rho_ref = max(abs(np.linalg.eigvals(Dref)))
    assert rho == pytest.approx(rho_ref, abs=1e-8) and rho_ref < 1
    assert st.stable["discrete_nominal_plant"]
    assert st.max_stable_sample_time["zoh"] > T


def test_tanks_in_minutes_map_to_seconds(tanks):
    (d1, s1), (d2, s2) = tanks["s"], tanks["min"]
    g1, g2 = d1.gains_dict(), d2.gains_dict()
    # v = r'' + m2 (r' - y') + m1 (r - y): m1 in 1/time^2, m2 in 1/time
    m1, m2 = np.array(g1["m"][0], float), np.array(g2["m"][0], float)
    assert m2 == pytest.approx(m1 * np.array([3600.0, 60.0]), rel=1e-12)
    L1, L2 = np.array(g1["L"][0], float), np.array(g2["L"][0], float)
    assert L2 == pytest.approx(L1 * np.array([60.0, 3600.0]), rel=1e-12)
    # b0: h2'' per q: (1/60^2)/(1/60) -> x60
    assert float(g2["b0"][0][0]) == pytest.approx(60 * float(g1["b0"][0][0]), rel=1e-12)
    # continuous polynomials: lambda_min = 60 lambda_s, coefficient k scaled by 60^k
    for key in ("implemented_nominal_plant", "implemented_true_plant"):
        p1, p2 = np.poly(getattr(s1, key)).real, np.poly(getattr(s2, key)).real
        assert _poly_close(p2, p1 * 60.0 ** np.arange(len(p1))), key
    # sampled: the same z-plane polynomials
    for key in ("discrete_nominal_plant", "discrete_true_plant"):
        assert _poly_close(np.poly(getattr(s1, key)), np.poly(getattr(s2, key))), key
    assert s1.verdict()[0] == s2.verdict()[0]
    for m in s1.max_stable_sample_time:
        assert s2.max_stable_sample_time[m] * 60 == pytest.approx(s1.max_stable_sample_time[m], rel=2e-3)
    assert s1.margins["gain_db"] == pytest.approx(s2.margins["gain_db"], rel=1e-6)
    assert s1.margins["phase_deg"] == pytest.approx(s2.margins["phase_deg"], rel=1e-6)
    assert s2.margins["delay_s"] * 60 == pytest.approx(s1.margins["delay_s"], rel=1e-6)


def test_state_scales_follow_the_plant():
    doc = _mems("si")
    pf = parse_plant_file(doc)
    s = state_scales(pf.plant)
    assert s[0] == pytest.approx(X0) and s[2] == pytest.approx(Q0)
    # v0 = 0: carried over through the Jacobian's balancing, within a factor of 2 of
    # x0 times the plant's rate sqrt(k/m) or of the scale x' = v asks for
    assert 1e-3 < s[1] / (X0 * math.sqrt(K / M)) < 1e3
    doc["plant"]["scales"] = {"v": 0.02}
    assert state_scales(parse_plant_file(doc).plant)[1] == 0.02


def test_tiny_operating_charge_with_a_huge_gain_is_designed():
    # q' = -a q + K q u with q0 = 1e-10 and K = 1e25: b(q0) = K q0 = 1e15
    p = make_plant("q", states=["q"], inputs=["u"], outputs=["q"],
                   dynamics={"q": "-a*q + K*q*u"}, nominal={"a": 2.0, "K": 1e25},
                   operating_point={"q": 1e-10}, operating_input={"u": 2e-25})
    an = analyze(p)
    assert an.relative_degree == (1,) or list(an.relative_degree) == [1]
    assert float(an.ude_form.b0[0][0]) == pytest.approx(1e15, rel=1e-12)
    assert not any("not defined" in w for w in an.warnings)


@pytest.mark.parametrize("bad", [{"x": -1.0}, {"x": 0.0}, {"nope": 1.0}, {"x": "big"}])
def test_bad_scales_are_refused(bad):
    doc = _mems("si")
    doc["plant"]["scales"] = bad
    with pytest.raises(UdeDesignError, match="scales"):
        parse_plant_file(doc)


def test_bad_time_unit_is_refused():
    doc = _tanks("s")
    doc["plant"]["time_unit"] = "fortnight"
    with pytest.raises(UdeDesignError, match="time_unit"):
        parse_plant_file(doc)


def test_mems_verify_ranges_map_with_the_units(mems):
    # [verify]'s sampling box follows the plant's scales: in um / pC / uA every entry of
    # this loop (x, its derivatives, the observer's estimates, d_hat, the current i)
    # is 1e6 times its SI value, so each half-width must be too (with +-1 and +-5 in
    # plant units, as before, the ratio was 1)
    from ude_design.verify.host import sampling_ranges
    r1, r2 = sampling_ranges(mems["si"][0]), sampling_ranges(mems["micro"][0])
    for kind in ("meas", "state", "ref", "u", "dhat"):
        a, b = np.array(getattr(r1, kind)), np.array(getattr(r2, kind))
        assert a.shape == b.shape and a.size, kind
        assert np.allclose(b, 1e6 * a, rtol=1e-12, atol=0), kind
    # the measured x: +- its scale, the operating point 0.5 um
    assert r1.meas[0] == pytest.approx(X0, rel=1e-12)
    # a half-width given in [verify] is in plant units, for every entry of its kind
    from ude_design.verify.host import VerifySettings
    s = VerifySettings.from_table({"u_range": 2e-7, "meas_range": 1e-7}, mems["si"][0].plant)
    given = sampling_ranges(mems["si"][0], s)
    assert given.u == (2e-7,) and given.meas == (1e-7,) and given.ref == r1.ref


def test_tanks_verify_ranges_map_with_the_time_unit(tanks):
    # h2 keeps its metres; each derivative per minute is 60x the one per second, the
    # inflow in m^3/min 60x: ref (h2, h2', h2'') maps by (1, 60, 3600), d_hat by 3600
    from ude_design.verify.host import sampling_ranges
    r1, r2 = sampling_ranges(tanks["s"][0]), sampling_ranges(tanks["min"][0])
    assert np.allclose(r2.ref, np.array(r1.ref) * [1.0, 60.0, 3600.0], rtol=1e-12, atol=0)
    assert np.allclose(r2.dhat, np.array(r1.dhat) * 3600.0, rtol=1e-12, atol=0)
    assert np.allclose(r2.u, np.array(r1.u) * 60.0, rtol=1e-12, atol=0)
    assert np.allclose(r2.meas, r1.meas, rtol=1e-12, atol=0)


def test_mems_step_equivalence_passes_in_both_units_and_precisions(mems, tmp_path):
    # the C against the reference on the box of its own units: the same verdict in SI
    # (terms of 1e-29) and in um / pC / uA, in double and in float
    from ude_design.codegen.clib import load_controller
    from ude_design.codegen.export import generate_library, write_library
    from ude_design.verify.host import VerifySettings, step_equivalence
    for u, (d, _st) in mems.items():
        for prec in ("double", "float"):
            write_library(generate_library(d, prec), tmp_path / u / prec)
            ctl = load_controller(tmp_path / u / prec, cache_dir=tmp_path / "build")
            r = step_equivalence(d, ctl, VerifySettings.from_table({"samples": 2000}, d.plant))
            assert r.passed and r.samples == 2000, (u, prec, r)


@pytest.mark.parametrize("unit", ["s", "min"])
def test_figures_speak_the_plants_time_unit(tanks, unit):
    """The axes of the pole map, the loop figure and the case figure are in the plant's
    time unit: rad/min and minutes for the tanks in minutes (they said rad/s and s)."""
    import warnings

    from ude_design.report.figures import draw_case
    from ude_design.report.frequency import draw_loop
    from ude_design.report.polemap import draw_pole_map
    from ude_design.sim.scenario import scenario_from_table, with_duration
    from ude_design.sim.simulate import simulate

    d, st = tanks[unit]
    fig = draw_pole_map(d, st)
    assert fig.axes[0].get_xlabel() == f"Re s (rad/{unit})"
    assert fig.axes[0].get_ylabel() == f"Im s (rad/{unit})"
    fig, _ = draw_loop(d, st, 0)
    assert {ax.get_xlabel() for ax in fig.axes} >= {f"frequency (rad/{unit})"}
    assert "rad/s" not in "\n".join(t.get_text() for t in fig.texts) or unit == "s"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate(d, with_duration(scenario_from_table(None, d.plant), 0.5 * (60 if unit == "s" else 1)))
    fig = draw_case(d, res, "tanks")
    assert f"time ({unit})" in {ax.get_xlabel() for ax in fig.axes}
    assert "time (s)" not in {ax.get_xlabel() for ax in fig.axes} or unit == "s"


def test_texts_speak_the_plants_time_unit():
    """The warnings and checks of the tanks in minutes give their times in minutes."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        d, st = _design(_tanks("min"))
    texts = [str(w.message) for w in caught] + [c["message"] for c in st.checks]
    [sampled] = [t for t in texts if t.startswith("sampled, true plant at T = ")]
    assert sampled == f"sampled, true plant at T = {0.1 / 60:g} min (zoh) is unstable"
    [delay] = [c["message"] for c in st.checks if c["name"] == "delay_margin_samples"]
    assert re.fullmatch(r"delay margin \S+ min \(\S+ samples\) \(>= 2 sample times \(\S+ min\)\)", delay)
    assert not [t for t in texts if re.search(r"\d s\b", t)]


def test_refusals_name_the_plants_time_unit(tanks):
    """A run too long to simulate and a sample time out of range are refused in minutes
    for the tanks in minutes (the messages said seconds)."""
    from ude_design.design import limits
    from ude_design.errors import SimulationError
    from ude_design.sim.scenario import scenario_from_table, with_duration
    from ude_design.sim.simulate import simulate

    d, _ = tanks["min"]
    T = d.sample_time
    too_long = with_duration(scenario_from_table(None, d.plant), 2 * limits.MAX_SIMULATION_SAMPLES * T)
    with pytest.raises(SimulationError) as e:
        simulate(d, too_long)
    msg = str(e.value)
    assert f" min is {2 * limits.MAX_SIMULATION_SAMPLES:.3g} samples of {T:g} min" in msg
    doc = _tanks("min")
    doc["design"]["sample_time"] = 1e9
    with pytest.raises(UdeDesignError, match=r"\[design\]\.sample_time = 1e\+09 min is outside"):
        _design(doc)


@pytest.mark.parametrize("precision", ["double", "float"])
def test_the_header_gives_the_timer_its_period_in_seconds(tanks, precision):
    """NAME_DT is in the plant's time unit; a timer counts seconds: the tanks in minutes
    get NAME_DT_SECONDS = 0.1 (s) beside NAME_DT = 0.1/60 (min), the tanks in seconds only
    NAME_DT (the paper's headers do not move)."""
    from ude_design.codegen.export import generate_library

    for unit, d in ((u, tanks[u][0]) for u in ("s", "min")):
        files = generate_library(d, precision).files
        h = files["tanks.h"]
        dt = re.search(r"#define TANKS_DT\s+(\S+)\s+/\* sample time \((\w+)\) \*/", h)
        assert dt and dt.group(2) == unit
        assert float(dt.group(1).rstrip("f")) == pytest.approx(0.1 / (60 if unit == "min" else 1),
                                                              rel=1e-6)
        assert f"at T = {d.sample_time:g} {unit}" in h                 # the design comment
        assert re.search(rf"UDE tau = \[[^]]+\] {unit}, filter order", h)
        sec = re.search(r"#define TANKS_DT_SECONDS (\S+)\s+/\* sample time \(s\)", h)
        assert (sec is not None) == (unit == "min")
        if sec:
            assert float(sec.group(1).rstrip("f")) == pytest.approx(0.1, rel=1e-6)
            assert sec.group(1).endswith("f") == (precision == "float")
            assert "TANKS_DT_SECONDS seconds (0.1 s;" in files["example_main.c"]


def test_a_state_outside_the_models_domain_is_a_divergence_not_a_traceback(tanks):
    """The tanks' sqrt(h) with a level driven negative: math raises a domain error where
    numpy gives NaN; the plant model returns NaN, and the run ends as a divergence."""
    import math as _math

    from ude_design.sim.plantsim import PlantModel

    d, _ = tanks["s"]
    pm = PlantModel(d, "true")
    assert all(_math.isnan(v) for v in pm.rhs([-1.0, 0.64], [0.0], 0.0))
    assert all(_math.isnan(v) for v in pm.advance([1e-9, 0.64], [-50.0], 0.0, 0.1, 4))
    assert np.all(np.isfinite(pm.rhs([1.0, 0.64], [0.2], 0.0)))
