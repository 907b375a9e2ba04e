"""The design stage (ude_design.design.spec, ude_design.design.controller) against the paper.

Reference numbers are derived by hand in the comments (sections 3-8 of the paper
and the reading notes); the controller's expressions are compared with my own
transcription of eqs. 4, 10-18, 24, 27-28 (sign of eq. 24, see the notes on
eq. 39) at random points; the closed-loop behaviour (wind-up, ramp disturbances)
is simulated here with plant models written out by hand.

These are the continuous-time design's equations, which the emulated
discretisations run: a spec that states no ``discretization`` is designed here with
``euler`` (:func:`quiet_design`; the default is ``exact``, whose gains are those of
the sampled model, tests/test_exact_discrete.py). :func:`test_the_default_is_exact`
checks the default itself.
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from ude_design.model.analysis import UdeDesignWarning, analyze
from ude_design.design.spec import Design, DesignSpec, PerOutput, design, parse_pole_list
from ude_design.errors import DesignError, UdeDesignError
from ude_design.pipeline import analysis_of, design_of
from ude_design.model.plant import make_plant
from ude_design.model.plantfile import load_plant_file
from ude_design.model.program import Program

# wing-rock, eq. 48 with the nominal coefficients of eq. 54
C1, C2, C3, C4, C5, C6 = 5.0, -26.7, 0.765, -2.9, -2.5, 0.75
WR_L = (200.765, 10126.885225)         # see test_gains: double observer pole at -100
RNG = np.random.default_rng(20240613)


def quiet_design(an, spec):
    """``design(an, spec)``, warnings silenced; a spec without ``discretization`` is
    designed with ``euler`` (the module docstring)."""
    if spec.discretization is None:
        from dataclasses import replace
        spec = replace(spec, discretization="euler")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UdeDesignWarning)
        return design(an, spec)


def quiet_analyze(plant, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UdeDesignWarning)
        return analyze(plant, **kw)


@pytest.fixture(scope="module")
def wr_pf():
    return load_plant_file("wing-rock")


@pytest.fixture(scope="module")
def wr_an(wr_pf):
    return analysis_of(wr_pf)


@pytest.fixture(scope="module")
def wr(wr_pf):
    return design_of(wr_pf)


@pytest.fixture(scope="module")
def srv(wr_pf):
    return design_of(load_plant_file("srv02"))


def paper_spec(**kw) -> DesignSpec:
    base = dict(structure="observer_iol_udem", outer={"settling_time": 2.0, "damping": 0.8},
                observer={"poles": [-100.0, -100.0]}, ude={"tau": 0.01}, discretization="euler")
    base.update(kw)
    return DesignSpec(**base)


def controller_function(c, *, fuse_applied: bool = False):
    """``f(s, meas, ref, ua) -> (u..., sdot..., d_hat..., init...)`` (numpy)."""
    sdot = tuple(c.sdot)
    if fuse_applied:
        sdot = tuple(sp.sympify(e).xreplace(dict(zip(c.ua, c.u))) for e in sdot)
    exprs = Program(c.base.assignments, tuple(c.u) + sdot + tuple(c.d_hat) + tuple(c.init)).inline()
    f = sp.lambdify([list(c.s), list(c.meas), list(c.ref), list(c.ua)], list(exprs), "numpy")
    nu, ns, nd = len(c.u), c.nstate, len(c.d_hat)

    def call(s, meas, ref, ua):
        out = [float(v) for v in f(list(s), list(meas), list(ref), list(ua))]
        return (np.array(out[:nu]), np.array(out[nu:nu + ns]), np.array(out[nu + ns:nu + ns + nd]),
                np.array(out[nu + ns + nd:]))
    return call


# ------------------------------------------------------------- the paper's designs
def test_wing_rock_paper_design_gains(wr):
    # section 7: t_s = 2 s, zeta = 0.8 (2 %): m1 = wn^2 = 6.25, m2 = 2 zeta wn = 4;
    # observer double pole at -100 -> L (hand derivation in test_gains); tau = 0.01
    assert wr.structure == "observer_iol_udem"
    assert wr.m == ((sp.Rational(25, 4), 4),)
    assert wr.L == ((sp.Rational("200.765"), sp.Rational("10126.885225")),)
    assert wr.tau == (0.01,) and wr.order == (1,)
    assert wr.analysis.ude_form.a_bar == ((C2, C3),)
    assert wr.analysis.ude_form.b0 == ((C6,),)
    assert wr.sample_time == 0.001 and wr.discretization == "euler"
    assert wr.realisation == "applied_input" and wr.saturation is None
    assert sorted(wr.outer_achieved[0], key=lambda z: z.imag) == \
        pytest.approx([complex(-2, -1.5), complex(-2, 1.5)], abs=1e-9)
    assert wr.observer_requested == ((complex(-100, 0), complex(-100, 0)),)
    assert np.poly(wr.observer_achieved[0]).real == pytest.approx([1, 200, 10000], rel=1e-9)
    assert wr.warnings == ()          # observer (100 rad/s) as fast as the filter (1/tau)
    g = wr.gains_dict()
    assert g["m"] == [[6.25, 4.0]] and g["L"] == [list(WR_L)] and g["tau"] == [0.01]
    assert g["b0"] == [[0.75]] and g["a_bar"] == [[-26.7, 0.765]] and g["order"] == [1]


def test_srv02_paper_design_gains(srv):
    # section 8.2: b0 = eta_g eta_m Kt Kg/(Jeq Rm) = 0.9*0.69*0.00767*70/(0.0021*2.6) = 61.065...
    b0 = 0.9 * 0.69 * 0.00767 * 70.0 / (0.0021 * 2.6)
    assert srv.analysis.ude_form.b0[0][0] == pytest.approx(b0, rel=1e-12)
    assert b0 == pytest.approx(61.07, abs=0.01)
    assert srv.analysis.ude_form.a_bar == ((0.0, 0.0),)          # eq. 60: a_bar = 0
    # (1 + 0.1 s/2)^2 -> (s + 20)^2 = s^2 + 40 s + 400; observer (1 + 0.02 s/2)^2 -> (s + 100)^2,
    # with a_bar = 0: L = (200, 10000)
    assert srv.m == ((400, 40),)
    assert srv.L == ((200, 10000),)
    assert srv.tau == (0.01,)
    assert srv.outer_requested == ((complex(-20, 0),) * 2,)
    # the observer equals the filter's bandwidth (section 8.2): the guideline holds with
    # equality, so no warning (regression: the split double pole used to trigger one)
    assert srv.warnings == ()


@pytest.mark.parametrize("pole, want_L, warns", [
    # b1 = -2p + a2, b2 = p^2 + a1 + a2 b1   (double pole at p, see test_gains)
    (-50.0, (100.765, 2500 - 26.7 + 0.765 * 100.765), True),
    (-100.0, WR_L, False),
    (-200.0, (400.765, 40000 - 26.7 + 0.765 * 400.765), False),
])
def test_observer_pole_sweep_of_figure_5(wr_pf, pole, want_L, warns):
    d = design_of(wr_pf, observer_poles=[pole, pole])
    assert [float(v) for v in d.L[0]] == pytest.approx(want_L, rel=1e-12)
    assert d.tau == (0.01,)
    guideline = [w for w in d.warnings if "section 5" in w and "slower than the UDE filter" in w]
    assert bool(guideline) is warns
    if warns:
        assert "50" in guideline[0] and "100" in guideline[0]


def test_guideline_warning_is_also_a_python_warning(wr_an):
    with pytest.warns(UdeDesignWarning, match="section 5"):
        design(wr_an, paper_spec(observer={"poles": [-50.0, -50.0]}))


def test_defaults(wr_an):
    # outer default: settling 1 s, zeta 0.8 -> wn = 5, poles -4 +- 3j, m = (25, 8);
    # no observer table: the implemented estimator at -w_o x 3 with w_o five times the
    # fastest of the outer poles (|p| = 5), the plant's modes in the UDE form
    # (s^2 - a2 s - a1 = 0: |s| = sqrt(-a1) = sqrt(26.7) = 5.167 for complex roots,
    # since a2^2 + 4 a1 < 0) and the true plant's rate of variation in time (eq. 55:
    # c1 = 5 sin(15 t), c4 = 3 cos(5 t), c5 = 10 sin(10 t): 15), exactly (not
    # rounded): w_o = 5 x 15 = 75.
    # By hand, with a_bar = (a1, a2): A_p - L C_p = [[-b1, 1], [a1 - b2, a2]], so
    # s P_o(s) + b2/tau = s^3 + (b1 - a2) s^2 + (b2 - a1 - a2 b1) s + b2/tau = (s + w_o)^3.
    a1, a2 = -26.7, 0.765
    w = 5 * max(5.0, math.sqrt(-a1), 15.0)
    assert w == 75.0
    b1 = 3 * w + a2
    b2 = 3 * w ** 2 + a1 + a2 * b1
    d = quiet_design(wr_an, DesignSpec())
    assert d.structure == "observer_iol_udem" and d.default_observer
    assert d.m == ((25, 8),)
    assert d.observer_requested[0] == pytest.approx((complex(-w, 0),) * 3, rel=1e-12)
    assert [float(v) for v in d.L[0]] == pytest.approx([b1, b2], rel=1e-12)
    assert d.tau == (pytest.approx(b2 / w ** 3, rel=1e-12),)
    assert d.order == (1,) and d.sample_time == 0.001 and d.discretization == "euler"
    assert d.warnings == ()


def test_the_default_is_exact(wr_an):
    """No ``discretization`` stated: ``exact`` with the current observer form; the sampled
    loop (nominal chain, d exogenous) then has its characteristic polynomial
    ``prod (z - exp(p T))`` over the outer poles (-4 +- 3j, the outer default) and the
    implemented estimator (-w_o x 3, w_o = 5 x 15 = 75: the true plant's fastest time
    variation, c1 = 5 sin(15 t), is above the plant mode sqrt(26.7) and the outer
    bandwidth 5), compared by coefficients. ``iol_tdc`` keeps ``euler``; a stated method
    is kept."""
    from ude_design.design.stability import analyze_stability
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UdeDesignWarning)
        d = design(wr_an, DesignSpec())
        st = analyze_stability(d)
    assert d.discretization == "exact" and d.observer_form == "current" and d.default_discretization
    T = d.sample_time
    w = 5 * 15.0
    poles = [-4 + 3j, -4 - 3j] + [-w] * 3
    want = np.real(np.poly(np.exp(np.array(poles) * T)))
    got = np.real(np.poly(np.array(st.discrete)))
    assert got == pytest.approx(want, abs=1e-9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UdeDesignWarning)
        tdc = design(wr_an, DesignSpec(structure="iol_tdc"))
        eu = design(wr_an, DesignSpec(discretization="euler"))
    assert tdc.discretization == "euler" and tdc.default_discretization
    assert eu.discretization == "euler" and not eu.default_discretization
    assert eu.observer_form == "predictive"


def test_defaults_with_tau_given_place_the_observer(wr_an):
    # a given tau cannot be combined with placing all three implemented poles: the
    # observer gets the double pole at -w_o (the paper's reading) and keeps tau
    d = quiet_design(wr_an, DesignSpec(ude={"tau": 0.04}))
    w = 5 * 15.0           # exact: five times the true plant's rate of variation (eq. 55)
    assert d.observer_requested[0] == pytest.approx((complex(-w, 0),) * 2, rel=1e-12)
    # double pole at -w: b1 = 2 w + a2, b2 = w^2 + a1 + a2 b1
    b1 = 2 * w + 0.765
    assert [float(v) for v in d.L[0]] == pytest.approx([b1, w * w - 26.7 + 0.765 * b1])
    assert d.tau == (pytest.approx(0.04),)


def test_default_design_of_a_third_order_plant_has_no_spurious_warning():
    # the implemented estimator is a four-fold pole; numerically split poles must not
    # be reported as "slower than the filter"
    p = make_plant("triple", states=["x1", "x2", "x3"], inputs=["u"], outputs=["x1"],
                   dynamics={"x1": "x2", "x2": "x3", "x3": "-x1 + x2*x3 + 2*u"})
    d = quiet_design(quiet_analyze(p), DesignSpec())
    # default outer poles: -4 +- 3j and -5 zeta wn = -20 -> implemented estimator at -100 x 4
    assert d.observer_requested[0] == pytest.approx((complex(-100, 0),) * 4, rel=1e-12)
    # the constant term of (s + 100)^4 is beta_3 / tau
    assert d.tau == (pytest.approx(float(d.L[0][2]) / 100 ** 4, rel=1e-12),)
    assert d.warnings == ()


# ----------------------------------------------------------- the four structures
@pytest.mark.parametrize("structure, nstate, nmeas", [
    ("iol", 0, 2), ("iol_ude", 1, 2), ("iol_udem", 1, 2), ("observer_iol_udem", 3, 1),
])
def test_each_structure_builds(wr_an, structure, nstate, nmeas):
    spec = paper_spec(structure=structure,
                      observer={"poles": [-100.0, -100.0]} if structure == "observer_iol_udem" else None,
                      ude=None if structure == "iol" else {"tau": 0.01})     # iol has no tau
    d = quiet_design(wr_an, spec)
    c = d.controller
    assert d.structure == structure == c.structure
    assert c.nstate == nstate and len(c.meas) == nmeas
    assert len(c.ref) == 3 and len(c.u) == 1 and len(c.ua) == 1
    assert d.uses_observer is (structure == "observer_iol_udem")
    assert d.uses_ude is (structure != "iol")
    assert d.L == (() if structure != "observer_iol_udem" else (tuple(sp.Rational(repr(v)) for v in WR_L),))
    assert d.m == ((sp.Rational(25, 4), 4),)


def _wing_rock_a(x0, x1):
    return C1 + C2 * x0 + C3 * x1 + C4 * abs(x0) * x1 + C5 * abs(x1) * x1


def test_iol_controller_is_eq_4(wr_an):
    # u = (v - a(x))/b(x), v = r'' + m1 (r - phi) + m2 (r' - p)   (eqs. 4, 6)
    c = quiet_design(wr_an, paper_spec(structure="iol", observer=None, ude=None)).controller
    f = controller_function(c)
    for _ in range(5):
        x = RNG.uniform(-1, 1, 2)
        r = RNG.uniform(-1, 1, 3)
        u, sdot, dhat, _ = f([], x, r, [0.0])
        v = r[2] + 6.25 * (r[0] - x[0]) + 4 * (r[1] - x[1])
        assert u[0] == pytest.approx((v - _wing_rock_a(*x)) / C6, rel=1e-12)
        assert dhat[0] == 0 and sdot.size == 0


@pytest.mark.parametrize("realisation", ["applied_input", "paper"])
def test_iol_ude_controller_is_eqs_10_to_18(wr_an, realisation):
    # u = (v - a(x) - d_hat)/b, d_hat = (p - xi)/tau, xi' = a(x) + b ua + d_hat (applied input)
    # or xi' = v (eq. 18 literally); xi(0) = p so that d_hat(0) = 0
    d = quiet_design(wr_an, paper_spec(structure="iol_ude", observer=None,
                                       ude={"tau": 0.01, "realisation": realisation}))
    f = controller_function(d.controller)
    for _ in range(5):
        x = RNG.uniform(-1, 1, 2)
        r = RNG.uniform(-1, 1, 3)
        xi = RNG.uniform(-1, 1)
        ua = RNG.uniform(-3, 3)
        u, sdot, dhat, init = f([xi], x, r, [ua])
        v = r[2] + 6.25 * (r[0] - x[0]) + 4 * (r[1] - x[1])
        dh = (x[1] - xi) / 0.01
        assert dhat[0] == pytest.approx(dh, rel=1e-12)
        assert u[0] == pytest.approx((v - _wing_rock_a(*x) - dh) / C6, rel=1e-12)
        want = _wing_rock_a(*x) + C6 * ua + dh if realisation == "applied_input" else v
        assert sdot[0] == pytest.approx(want, rel=1e-12, abs=1e-12)
        assert init[0] == pytest.approx(x[1])


@pytest.mark.parametrize("realisation", ["applied_input", "paper"])
def test_iol_udem_controller_is_eq_24(wr_an, realisation):
    # u = (-a_bar ybar + v - d_hat)/b0, d_hat = (y' - xi)/tau; xi' = a_bar ybar + b0 ua + d_hat or v
    d = quiet_design(wr_an, paper_spec(structure="iol_udem", observer=None,
                                       ude={"tau": 0.01, "realisation": realisation}))
    f = controller_function(d.controller)
    for _ in range(5):
        y = RNG.uniform(-1, 1, 2)
        r = RNG.uniform(-1, 1, 3)
        xi, ua = RNG.uniform(-1, 1), RNG.uniform(-3, 3)
        u, sdot, dhat, init = f([xi], y, r, [ua])
        v = r[2] + 6.25 * (r[0] - y[0]) + 4 * (r[1] - y[1])
        ay = C2 * y[0] + C3 * y[1]
        dh = (y[1] - xi) / 0.01
        assert dhat[0] == pytest.approx(dh, rel=1e-12)
        assert u[0] == pytest.approx((-ay + v - dh) / C6, rel=1e-12)
        want = ay + C6 * ua + dh if realisation == "applied_input" else v
        assert sdot[0] == pytest.approx(want, rel=1e-12, abs=1e-12)
        assert init[0] == pytest.approx(y[1])


def test_observer_controller_is_eqs_27_28(wr):
    # state (yhat1, yhat2, d_hat); e = y - yhat1
    #   yhat1' = yhat2 + b1 e,  yhat2' = a1 yhat1 + a2 yhat2 + b0 ua + d_hat + b2 e      (eq. 27)
    #   d_hat' = (b2/tau) e  (integral form of eq. 39 with the sign of eq. 24, see the notes)
    #   u = (-a_bar yhat + v - d_hat)/b0,  v = r'' + m1 (r - yhat1) + m2 (r' - yhat2)    (eq. 28)
    f = controller_function(wr.controller)
    b1, b2 = WR_L
    for _ in range(5):
        yh1, yh2, dh = RNG.uniform(-1, 1, 3)
        y = RNG.uniform(-1, 1)
        r = RNG.uniform(-1, 1, 3)
        ua = RNG.uniform(-3, 3)
        u, sdot, dhat, init = f([yh1, yh2, dh], [y], r, [ua])
        e = y - yh1
        v = r[2] + 6.25 * (r[0] - yh1) + 4 * (r[1] - yh2)
        assert dhat[0] == pytest.approx(dh)
        assert u[0] == pytest.approx((-(C2 * yh1 + C3 * yh2) + v - dh) / C6, rel=1e-12)
        assert sdot == pytest.approx([yh2 + b1 * e, C2 * yh1 + C3 * yh2 + C6 * ua + dh + b2 * e,
                                      b2 / 0.01 * e], rel=1e-10)
        assert init == pytest.approx([y, 0.0, 0.0])        # observer starts at the measurement


def test_paper_realisation_drives_everything_by_the_computed_u(wr_an):
    # eq. 24/27 literally: the state update never sees the applied input, and for ua = u
    # both realisations are the same map
    dA = quiet_design(wr_an, paper_spec())
    dP = quiet_design(wr_an, paper_spec(ude={"tau": 0.01, "realisation": "paper"}))
    assert dP.realisation == "paper" and dP.controller.uses_ref_in_update
    fA, fP = controller_function(dA.controller), controller_function(dP.controller)
    for _ in range(5):
        s = RNG.uniform(-1, 1, 3)
        y, r = RNG.uniform(-1, 1, 1), RNG.uniform(-1, 1, 3)
        u, _, _, _ = fA(s, y, r, [0.0])
        _, sd_applied, _, _ = fA(s, y, r, u)
        _, sd_paper1, _, _ = fP(s, y, r, [123.0])
        _, sd_paper2, _, _ = fP(s, y, r, [-7.0])
        assert sd_paper1 == pytest.approx(sd_paper2, rel=1e-14)
        assert sd_paper1 == pytest.approx(sd_applied, rel=1e-10, abs=1e-9)


# --------------------------------------------------- saturation-safe UDE realisation
def _simulate_wing_rock(d, ref, t_end, *, x0=(0.0, 0.0), T=1e-3, substeps=5):
    """Sampled loop: nominal wing-rock plant (RK4, input held), controller by
    s_{k+1} = s_k + T sdot(s_k, y_k, r_k, ua_k) with ua_k = clip(u_k)."""
    f = controller_function(d.controller)
    lo, hi = d.saturation[0] if d.saturation else (-np.inf, np.inf)
    x = np.array(x0, float)
    ns = d.controller.nstate
    s = f(np.zeros(ns), [x[0]], ref(0.0), [0.0])[3]
    rows = []
    h = T / substeps

    def rhs(z, ua):
        return np.array([z[1], _wing_rock_a(z[0], z[1]) + C6 * ua])
    for k in range(int(round(t_end / T))):
        r = ref(k * T)
        u = f(s, [x[0]], r, [0.0])[0][0]
        ua = min(max(u, lo), hi)
        _, sdot, dhat, _ = f(s, [x[0]], r, [ua])
        d_true = C1 + C4 * abs(x[0]) * x[1] + C5 * abs(x[1]) * x[1]   # eq. 50 with exact c2, c3, c6
        rows.append((k * T, x[0], x[1], u, ua, dhat[0], d_true))
        s = s + T * sdot
        for _ in range(substeps):
            k1 = rhs(x, ua)
            k2 = rhs(x + h / 2 * k1, ua)
            k3 = rhs(x + h / 2 * k2, ua)
            k4 = rhs(x + h * k3, ua)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(rows)


@pytest.fixture(scope="module")
def saturated_runs(wr_an):
    # |u| <= 10: the reachable roll angles are (5 - 7.5)/26.7 .. (5 + 7.5)/26.7 = -0.09 .. 0.47 rad.
    # A step to 1 rad for 2 s keeps u at its limit, then 0.2 rad (u = 0.45 there) is reachable.
    sat = {"min": -10.0, "max": 10.0}
    out = {}
    for real in ("applied_input", "paper"):
        d = quiet_design(wr_an, paper_spec(saturation=sat, ude={"tau": 0.01, "realisation": real}))
        assert d.saturation == ((-10.0, 10.0),) and d.realisation == real
        out[real] = _simulate_wing_rock(d, lambda t: (1.0 if t < 2.0 else 0.2, 0.0, 0.0), 6.0)
    return out


def test_applied_input_realisation_does_not_wind_up(saturated_runs):
    h = saturated_runs["applied_input"]
    t, phi, u, ua, dhat, d = h[:, 0], h[:, 1], h[:, 3], h[:, 4], h[:, 5], h[:, 6]
    saturated = u > ua
    assert saturated[(t > 0.2) & (t < 1.9)].mean() > 0.75         # it really saturates
    window = (t > 0.3) & (t < 2.0)
    assert np.max(np.abs(dhat[window] - d[window])) < 0.5       # d_hat follows d (|d| ~ 5)
    assert np.max(np.abs(dhat)) < 10
    late = t > 4.5                                              # recovered within ~2.5 s
    assert not saturated[late].any()
    assert np.max(np.abs(phi[late] - 0.2)) < 0.01


def test_paper_realisation_winds_up(saturated_runs):
    h = saturated_runs["paper"]
    t, phi, u, ua, dhat, d = h[:, 0], h[:, 1], h[:, 3], h[:, 4], h[:, 5], h[:, 6]
    # the UDE attributes the missing input b0 (ua - u) to d: d_hat runs away while limited
    i2 = np.searchsorted(t, 1.99)
    assert abs(dhat[i2] - d[i2]) > 100
    assert np.max(np.abs(dhat)) > 20 * np.max(np.abs(saturated_runs["applied_input"][:, 5]))
    # and it is still limited (and far from the reference) two seconds after the step down,
    # where the applied-input form has long settled
    i4 = np.searchsorted(t, 4.0)
    assert u[i4] > ua[i4]
    assert abs(phi[i4] - 0.2) > 0.1


def test_both_realisations_agree_while_unsaturated(wr_an):
    sat = {"min": -10.0, "max": 10.0}
    runs = []
    for real in ("applied_input", "paper"):
        d = quiet_design(wr_an, paper_spec(saturation=sat, ude={"tau": 0.01, "realisation": real}))
        runs.append(_simulate_wing_rock(d, lambda t: (0.25, 0.0, 0.0), 2.0, x0=(0.2, 0.0)))
    a, p = runs
    assert np.all(a[:, 3] == a[:, 4])                        # never limited
    assert np.max(np.abs(a - p)) < 1e-8
    assert abs(a[-1, 1] - 0.25) < 0.01


# ------------------------------------------------------- filter order 2 (eq. 38)
RHO, D_0 = 2.0, 1.0            # d(t) = D_0 + RHO t


def _ramp_error(d, t_end=3.0):
    """d - d_hat at t_end: UDE-form plant y'' = a1 y + a2 y' + b0 u + d(t), controller
    from the ControllerModel (ua = u), reference 0."""
    c = d.controller
    f = controller_function(c, fuse_applied=True)
    ns = c.nstate
    observer = d.structure == "observer_iol_udem"

    def meas(x):
        return [x[0]] if observer else [x[0], x[1]]

    def rhs(t, z):
        u, sdot, _, _ = f(z[2:], meas(z[:2]), [0.0] * 3, [0.0])
        return [z[1], C2 * z[0] + C3 * z[1] + C6 * u[0] + D_0 + RHO * t, *sdot]
    sol = solve_ivp(rhs, (0.0, t_end), np.zeros(2 + ns), method="LSODA", rtol=1e-10, atol=1e-12)
    assert sol.success
    z = sol.y[:, -1]
    dhat = f(z[2:], meas(z[:2]), [0.0] * 3, [0.0])[2][0]
    return D_0 + RHO * t_end - dhat


@pytest.mark.parametrize("structure, observer, order, want", [
    # measured derivatives: d_hat = G_f d. Order 1: G_f = 1/(1 + tau s) lags a ramp by
    # tau*RHO = 0.02; order 2 (eq. 38): 1 - G_f = (tau s)^2/(1 + tau s)^2 removes it.
    ("iol_udem", None, 1, 0.01 * RHO),
    ("iol_udem", None, 2, 0.0),
    # observer-based (extended-state observer, notes): order 1 leaves
    # e1 = RHO tau/b2 and d - d_hat = det(A_p - L C_p) e1 = 10000 * 0.02/10126.885225;
    # order 2 (observer moved to -300: at -100 that loop is unstable) removes it.
    ("observer_iol_udem", [-100.0, -100.0], 1, 10000 * 0.01 * RHO / WR_L[1]),
    ("observer_iol_udem", [-300.0, -300.0], 2, 0.0),
])
def test_ramp_disturbance_steady_state_error(wr_an, structure, observer, order, want):
    spec = paper_spec(structure=structure, observer={"poles": observer} if observer else None,
                      ude={"tau": 0.01, "order": order})
    d = quiet_design(wr_an, spec)
    assert d.order == (order,)
    assert d.controller.nstate == order + (2 if observer else 0)
    assert _ramp_error(d) == pytest.approx(want, rel=1e-6, abs=1e-8)


def test_filter_order_2_states(wr_an):
    d = quiet_design(wr_an, paper_spec(ude={"tau": 0.01, "order": 2},
                                       observer={"poles": [-300.0, -300.0]}))
    c = d.controller
    f = controller_function(c)
    # q1' = (2/tau) b2 e, q2' = q1/(2 tau), d_hat = q1 + q2 (module docstring; the chain
    # realises d_hat = b2 (2 tau s + 1)/(tau s)^2 e, i.e. G_f/(1 - G_f) of eq. 38 on b2 e)
    b2 = 90000 - 26.7 + 0.765 * 600.765
    s = np.array([0.1, -0.2, 0.3, 0.4])
    _, sdot, dhat, _ = f(s, [0.5], [0.0] * 3, [0.0])
    e = 0.5 - 0.1
    assert dhat[0] == pytest.approx(0.7)
    assert sdot[2] == pytest.approx(2 / 0.01 * b2 * e, rel=1e-12)
    assert sdot[3] == pytest.approx(0.3 / (2 * 0.01), rel=1e-12)


# --------------------------------------------------------- implemented_poles option
def test_implemented_poles_give_tau_and_L_by_hand(wr_an):
    # s (s^2 + k1 s + k0) + b2/tau = (s + 100)^3 = s^3 + 300 s^2 + 30000 s + 10^6, with
    # k1 = b1 - a2 and k0 = b2 - a1 - a2 b1 (test_gains):
    b1 = 300 + C3                                   # 300.765
    b2 = 30000 + C2 + C3 * b1                       # 30203.385225
    tau = b2 / 1e6
    d = quiet_design(wr_an, paper_spec(observer={"implemented_poles": [-100.0] * 3}, ude={}))
    assert [float(v) for v in d.L[0]] == pytest.approx([b1, b2], rel=1e-12)
    assert d.tau[0] == pytest.approx(tau, rel=1e-12) == pytest.approx(0.030203385225)
    assert d.observer_requested == ((complex(-100, 0),) * 3,)
    # A_p - L C_p: s^2 + 300 s + 30000 -> -150 +- 86.6j; no guideline warning (150 > 1/tau = 33)
    assert sorted(d.observer_achieved[0], key=lambda z: z.imag) == pytest.approx(
        [complex(-150, -math.sqrt(7500)), complex(-150, math.sqrt(7500))], rel=1e-9)
    assert d.warnings == ()


def test_implemented_poles_override_tau_with_a_warning(wr_an):
    d = quiet_design(wr_an, paper_spec(observer={"implemented_poles": [-100.0] * 3},
                                       ude={"tau": 0.01}))
    assert d.tau[0] == pytest.approx(0.030203385225)
    assert any("ignored" in w and "implemented_poles" in w for w in d.warnings)


@pytest.mark.parametrize("observer, ude, match", [
    ({"implemented_poles": [-100.0] * 2}, {}, "needs 3 poles"),
    ({"implemented_poles": [-100.0] * 4}, {}, "needs 3 poles"),
    ({"implemented_poles": [-100.0] * 3}, {"order": 2}, "needs ude order 1"),
    ({"implemented_poles": [-100.0] * 3, "poles": [-1, -1]}, {}, "stands alone"),
    ({"implemented_poles": [-100.0, -100.0, 0.0]}, {}, "pole at 0"),
    # s^3 + 0.3 s^2 + 0.03 s + 0.001: b1 = 1.065, b2 = 0.03 - 26.7 + 0.765*1.065 < 0 -> tau < 0
    ({"implemented_poles": [-0.1] * 3}, {}, "tau"),
    ({"implemented_poles": [[-100.0, 5.0], -100.0, -100.0]}, {}, "conjugat"),
])
def test_implemented_poles_errors(wr_an, observer, ude, match):
    with pytest.raises(DesignError, match=match):
        quiet_design(wr_an, paper_spec(observer=observer, ude=ude))


# -------------------------------------------------------- higher relative degree
def triple_plant():
    # x3' = -x1 + 0.5 x2 - 0.2 x3 + 0.3 x1^2 + x2 x3 + (2 + 0.1 cos x1) u, y = x1:
    # lambda = 3, a_bar = d a/d x at 0 = (-1, 0.5, -0.2), b0 = b(0) = 2.1
    return make_plant("triple", states=["x1", "x2", "x3"], inputs=["u"], outputs=["x1"],
                      dynamics={"x1": "x2", "x2": "x3",
                                "x3": "-x1 + 0.5*x2 - 0.2*x3 + 0.3*x1**2 + x2*x3 + (2 + 0.1*cos(x1))*u"})


def flexible_joint_plant():
    # Spong's flexible joint: q1'' = -(MgL/Il) sin q1 - (k/Il)(q1 - q2), q2'' = (k/Jm)(q1 - q2) + u/Jm.
    # y = q1: y'' = -5 sin q1 - 50 (q1 - q2), y'''' = ... + 100 u, i.e. lambda = 4, b0 = k/(Il Jm) = 100.
    # Linear part: q1 - q2 = -(y'' + 5 sin q1)/50, so y'''' ~ -(5 + 50) y'' + 5000 (q1 - q2)
    #   = -55 y'' - 100 y'' - 500 y  ->  a_bar = (-500, 0, -155, 0).
    return make_plant("flex", states=["q1", "w1", "q2", "w2"], inputs=["u"], outputs=["q1"],
                      dynamics={"q1": "w1", "w1": "-MgL/Il*sin(q1) - k/Il*(q1 - q2)",
                                "q2": "w2", "w2": "k/Jm*(q1 - q2) + u/Jm"},
                      nominal={"MgL": 5.0, "Il": 1.0, "Jm": 0.5, "k": 50.0})


def test_relative_degree_3_gains_and_placement():
    an = quiet_analyze(triple_plant())
    assert an.relative_degree == (3,)
    assert an.ude_form.a_bar[0] == pytest.approx((-1.0, 0.5, -0.2))
    assert an.ude_form.b0[0][0] == pytest.approx(2.1)
    d = quiet_design(an, DesignSpec(outer={"time_constant": 0.5},
                                    observer={"poles": [-60.0, -60.0, -60.0]}, ude={"tau": 0.02}))
    # (1 + 0.25 s)^3 -> (s + 4)^3 = s^3 + 12 s^2 + 48 s + 64
    assert d.m == ((64, 48, 12),)
    a1, a2, a3 = -1.0, 0.5, -0.2                    # closed form, see test_gains
    b1 = 180 + a3
    b2 = 10800 + a3 * b1 + a2
    b3 = 216000 + a3 * b2 + a2 * b1 + a1
    assert [float(v) for v in d.L[0]] == pytest.approx([b1, b2, b3], rel=1e-12)
    # achieved = requested (compare polynomials: a triple root is ill-conditioned as roots)
    assert np.poly(d.outer_achieved[0]).real == pytest.approx([1, 12, 48, 64], rel=1e-9)
    assert np.poly(d.observer_achieved[0]).real == pytest.approx([1, 180, 10800, 216000], rel=1e-9)
    assert d.controller.nstate == 4 and len(d.controller.ref) == 4
    assert d.warnings == ()


def test_relative_degree_4_flexible_joint():
    an = quiet_analyze(flexible_joint_plant())
    assert an.relative_degree == (4,)
    assert an.ude_form.a_bar[0] == pytest.approx((-500.0, 0.0, -155.0, 0.0), abs=1e-9)
    assert an.ude_form.b0[0][0] == pytest.approx(100.0)
    d = quiet_design(an, DesignSpec(outer={"time_constant": 0.5}, observer={"time_constant": 0.02},
                                    ude={"tau": 0.01}))
    # (s + 4)^4 = s^4 + 16 s^3 + 96 s^2 + 256 s + 256
    assert d.m == ((256, 256, 96, 16),)
    assert d.outer_requested == ((complex(-4, 0),) * 4,)
    assert np.poly(d.outer_achieved[0]).real == pytest.approx([1, 16, 96, 256, 256], rel=1e-8)
    want = [1, 400, 60000, 4000000, 100000000]       # (s + 100)^4
    assert np.poly(d.observer_achieved[0]).real == pytest.approx(want, rel=1e-8)
    assert d.controller.nstate == 5


# ------------------------------------------------------------------------- MIMO
def mimo_plant():
    # two coupled double integrators:
    #   w1' = -q1 + 0.3 q2 + 2 u1 + 0.5 u2,  w2' = 0.2 w1 - 4 q2 + 0.1 sin q1 + 0.1 u1 + 3 u2
    # lambda = (2, 2), B(x) = [[2, 0.5], [0.1, 3]]; the own-channel linear parts give
    # a_bar = ((-1, 0), (-4, 0)); "nominal" B0 = diag(2, 3) (eq. 45), cross terms into D.
    return make_plant("mimo", states=["q1", "w1", "q2", "w2"], inputs=["u1", "u2"],
                      outputs=["q1", "q2"],
                      dynamics={"q1": "w1", "w1": "-q1 + 0.3*q2 + 2*u1 + 0.5*u2",
                                "q2": "w2", "w2": "0.2*w1 - 4*q2 + 0.1*sin(q1) + 0.1*u1 + 3*u2"})


MIMO_SPEC = DesignSpec(outer=[{"time_constant": 0.5}, {"poles": [-3.0, -5.0]}],
                       observer=[{"poles": [-40.0, -40.0]}, {"time_constant": 0.02}],
                       ude=[{"tau": 0.02}, {"tau": 0.01}])


def test_mimo_per_channel_gains():
    an = quiet_analyze(mimo_plant())
    assert an.relative_degree == (2, 2)
    assert an.ude_form.b0 == ((2.0, 0.0), (0.0, 3.0))
    assert an.ude_form.a_bar[0] == pytest.approx((-1.0, 0.0))
    assert an.ude_form.a_bar[1] == pytest.approx((-4.0, 0.0))
    d = quiet_design(an, MIMO_SPEC)
    # channel 1: (s + 4)^2 -> m = (16, 8); channel 2: (s + 3)(s + 5) -> m = (15, 8)
    assert d.m == ((16, 8), (15, 8))
    # observer 1: (s + 40)^2, a = (-1, 0): b1 = 80, b2 = 1600 - 1 = 1599
    # observer 2: (s + 100)^2, a = (-4, 0): b1 = 200, b2 = 10000 - 4 = 9996
    assert d.L == ((80, 1599), (200, 9996))
    assert d.tau == (0.02, 0.01)
    assert d.controller.nstate == 6 and len(d.controller.meas) == 2 and len(d.controller.ref) == 6
    # the guideline per output: 40 < 1/0.02 = 50 for q1 only
    assert len(d.warnings) == 1 and "'q1'" in d.warnings[0]


def test_mimo_controller_decouples_with_B0_inverse():
    an = quiet_analyze(mimo_plant(), b0="nominal_full")
    assert an.ude_form.b0 == ((2.0, 0.5), (0.1, 3.0))
    d = quiet_design(an, MIMO_SPEC)
    f = controller_function(d.controller)
    B0 = np.array([[2.0, 0.5], [0.1, 3.0]])
    s = RNG.uniform(-1, 1, 6)       # (yhat11, yhat12, dhat1, yhat21, yhat22, dhat2)
    y = RNG.uniform(-1, 1, 2)
    u, sdot, dhat, _ = f(s, y, np.zeros(6), [0.0, 0.0])
    w = np.array([-(16 + -1.0) * s[0] - 8 * s[1] - s[2],
                  -(15 + -4.0) * s[3] - 8 * s[4] - s[5]])      # v - a_bar yhat - d_hat
    assert u == pytest.approx(np.linalg.solve(B0, w), rel=1e-12)
    assert dhat == pytest.approx([s[2], s[5]])
    ua = np.array([0.7, -0.4])
    _, sdot, _, _ = f(s, y, np.zeros(6), ua)
    e = y - np.array([s[0], s[3]])
    Bu = B0 @ ua
    assert sdot[1] == pytest.approx(-1.0 * s[0] + Bu[0] + s[2] + 1599 * e[0], rel=1e-12)
    assert sdot[4] == pytest.approx(-4.0 * s[3] + Bu[1] + s[5] + 9996 * e[1], rel=1e-12)


def test_mimo_table_list_errors():
    an = quiet_analyze(mimo_plant())
    with pytest.raises(DesignError, match="lists 3 tables"):
        design(an, DesignSpec(outer=[{"time_constant": 0.5}] * 3))
    with pytest.raises(DesignError, match="same for every output"):
        quiet_design(an, DesignSpec(ude=[{"realisation": "paper"}, {"realisation": "applied_input"}]))
    with pytest.raises(DesignError, match=r"outer\[1\]"):
        design(an, DesignSpec(outer=[{"time_constant": 0.5}, {"poles": [-1.0]}]))


# ------------------------------------------------------------------ error cases
@pytest.mark.parametrize("kw, match", [
    (dict(structure="pid"), "structure 'pid' is not one of"),
    (dict(discretization="bilinear"), "discretization 'bilinear' is not one of"),
    (dict(outer={"poles": [-1.0, -2.0, -3.0]}), "needs 2 poles"),
    (dict(outer={"poles": [[-1.0, 2.0], -3.0]}), "conjugate"),
    (dict(observer={"poles": [-100.0]}), "needs 2 poles"),
    (dict(observer={"poles": [[-100.0, 20.0], [-100.0, 21.0]]}), "conjugate"),
    (dict(ude={"tau": -0.01}), "tau must be a positive number"),
    (dict(ude={"tau": 0.0}), "tau must be a positive number"),
    (dict(ude={"tau": "0.01"}), "tau must be a positive number"),
    (dict(ude={"tau": 0.01, "gain": 2}), "unknown key"),
    (dict(ude={"tau": 0.01, "order": 0}), "order must be an integer 1..6"),
    (dict(ude={"tau": 0.01, "order": 1.5}), "order must be an integer 1..6"),
    (dict(ude={"tau": 0.01, "realisation": "clamped"}), "realisation 'clamped'"),
    (dict(sample_time=0.0), "sample_time must be a positive number"),
    (dict(sample_time=-1e-3), "sample_time must be a positive number"),
    (dict(saturation={"min": 1.0, "max": -1.0}), "min < max"),
    (dict(saturation={"min": -1.0}), "saturation must be"),
    (dict(saturation={"min": -1.0, "max": 1.0, "rate": 3.0}), "saturation must be"),
    (dict(saturation={"min": [-1.0, -2.0], "max": 1.0}), "saturation.min"),
    (dict(outer=3.0), "must be a table or a list of tables"),
    (dict(structure="iol_udem", observer={"poles": [-100.0, -100.0]}), "applies to observer_iol_udem, observer_iol_eso only"),
])
def test_design_errors(wr_an, kw, match):
    with pytest.raises(DesignError, match=match) as info:
        quiet_design(wr_an, paper_spec(**kw))
    assert isinstance(info.value, (UdeDesignError, ValueError))


def test_unknown_design_keys_are_refused():
    with pytest.raises(DesignError, match=r"unknown key\(s\) \['observer_poles'\]"):
        DesignSpec.from_table({"observer_poles": [-1, -1]})


def test_relative_degree_undefined_at_operating_point():
    # x' = -x + x u: b(x) = x, relative degree 1 generically but b(x0) = 0 at x0 = 0
    p = make_plant("bx", states=["x"], inputs=["u"], outputs=["x"], dynamics={"x": "-x + x*u"},
                   operating_point={"x": 0.0})
    an = quiet_analyze(p)
    assert an.relative_degree == (1,) and not an.defined_at_operating_point
    for structure in ("iol", "observer_iol_udem"):
        with pytest.raises(DesignError, match="not defined at the operating point"):
            design(an, DesignSpec(structure=structure))


def test_singular_b0_refused():
    p = make_plant("dbl", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                   dynamics={"x1": "x2", "x2": "u"})
    an = quiet_analyze(p, b0=0.0)
    with pytest.raises(DesignError, match="singular"):
        design(an, DesignSpec())


# ----------------------------------------------------------- [design] tables
def test_design_spec_from_the_example_tables(wr_pf):
    spec = DesignSpec.from_table(wr_pf.design)
    assert spec == DesignSpec(structure="observer_iol_udem",
                              outer={"settling_time": 2.0, "damping": 0.8},
                              observer={"poles": [-100.0, -100.0]}, ude={"tau": 0.01, "order": 1},
                              sample_time=0.001, discretization="euler")
    srv = DesignSpec.from_table(load_plant_file("srv02").design)
    assert srv.outer == {"time_constant": 0.1} and srv.observer == {"time_constant": 0.02}
    assert DesignSpec.from_table(None) == DesignSpec()


def test_with_overrides():
    spec = DesignSpec(ude=[{"tau": 0.02, "order": 2}, {"tau": 0.01}], observer={"poles": [-1, -1]})
    o = spec.with_overrides(tau=0.005, observer_poles=[-50, [-60, 1], [-60, -1]],
                            outer_poles=[-2, -3], sample_time=2e-4, discretization="tustin",
                            structure="observer_iol_udem")
    assert o.ude == [{"tau": 0.005, "order": 2}, {"tau": 0.005}]
    assert o.observer == {"poles": [-50, [-60, 1], [-60, -1]]}
    assert o.outer == {"poles": [-2, -3]}
    assert (o.sample_time, o.discretization) == (2e-4, "tustin")
    assert spec.ude == [{"tau": 0.02, "order": 2}, {"tau": 0.01}]       # not mutated
    assert DesignSpec().with_overrides(tau=0.1).ude == {"tau": 0.1}


def test_parse_pole_list():
    assert parse_pole_list("-50,-50", "--observer-poles") == [-50.0, -50.0]
    assert parse_pole_list("-2+1.5j, -2-1.5j", "--outer-poles") == [[-2.0, 1.5], [-2.0, -1.5]]
    with pytest.raises(DesignError, match=r"--observer-poles: 'abc' is not a number"):
        parse_pole_list("-50,abc", "--observer-poles")
    with pytest.raises(DesignError):
        parse_pole_list("", "--outer-poles")
    # one list per output: told apart from a list of complex poles (themselves pairs)
    per = parse_pole_list("-1+2j,-1-2j;-5", "--outer-poles")
    assert isinstance(per, PerOutput) and list(per) == [[[-1.0, 2.0], [-1.0, -2.0]], [-5.0]]
    assert not isinstance(parse_pole_list("-1+2j,-1-2j", "--outer-poles"), PerOutput)
    with pytest.raises(DesignError, match=r"--outer-poles\[1\] needs at least one pole"):
        parse_pole_list("-1,-2;", "--outer-poles")


def test_design_is_frozen(wr):
    import dataclasses
    assert isinstance(wr, Design)
    with pytest.raises(dataclasses.FrozenInstanceError):
        wr.tau = (0.5,)
