"""Verdicts that hold on plants beyond the paper's: the linearisation, the loop with the
nominal and the true plant at their own equilibria, the fragility checks, one verdict
per run.

The reference values are derived here by hand or by a second method:
* the maglev's a_bar from y''' written in output coordinates by hand;
* the closed loop's Jacobian by central finite differences of the plant's and the
  controller's right-hand sides (SymPy lambdify; no CasADi, no linear.py);
* gain margins by scaling the loop gain and watching the closed-loop eigenvalues cross
  the imaginary axis (not python-control's frequency response);
* equilibria of the true plants by hand.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.optimize
import sympy as sp

from ude_design import make_plant
from ude_design.design import DesignSpec, design
from ude_design.design.linear import LinearPlant, closed_loop
from ude_design.design.load import load_design
from ude_design.design.stability import analyze_stability
from ude_design.errors import AnalysisError
from ude_design.model.analysis import analyze
from ude_design.model.plant import TIME
from ude_design.model.plantfile import load_plant_file
from ude_design.model.program import Program

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
EXAMPLE_FILES = sorted(p.name for p in EXAMPLES.glob("*.toml"))


def quiet(fn, *a, **k):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*a, **k)


def example(name, **overrides):
    return quiet(load_design, str(EXAMPLES / name), **overrides)


# ----------------------------------------------------------------- the UDE form's a_bar
def test_maglev_a_bar_is_the_linearisation_in_output_coordinates():
    # By hand: with y = x1, y' = x2, y'' = g - (k/m) x3^2/x1^2 we have
    # x3 = x1 sqrt((g - y'') m/k), and
    #   y''' = 2 (g - y'') y'/y - (2 k u0/(m L)) sqrt((g - y'') m/k)/y + (2R/L)(g - y'').
    # At y = x1, y' = 0, y'' = 0:
    #   d/dy   = (2 k u0/(m L)) sqrt(g m/k)/x1^2
    #   d/dy'  = 2 g/x1
    #   d/dy'' = (u0/(L x1))/sqrt(g m/k) - 2R/L
    g, m, k, R, L, x1 = 9.81, 0.05, 1e-4, 10.0, 0.5, 0.01
    x3 = x1 * math.sqrt(g * m / k)
    u0 = R * x3
    want = [(2 * k * u0 / (m * L)) * math.sqrt(g * m / k) / x1 ** 2, 2 * g / x1,
            (u0 / (L * x1)) / math.sqrt(g * m / k) - 2 * R / L]
    assert want == pytest.approx([39240.0, 1962.0, -20.0], rel=1e-9)
    an = quiet(analyze, load_plant_file(EXAMPLES / "maglev.toml").plant)
    assert an.ude_form.a_bar[0] == pytest.approx(want, rel=1e-9)
    assert an.plant.operating_input[0] == pytest.approx(u0, rel=1e-12)


def _test_plants():
    """Every example plant file plus plants of the other test modules' kind."""
    out = {name: load_plant_file(EXAMPLES / name).plant for name in EXAMPLE_FILES}
    out["pendulum_up"] = make_plant(
        "pend", states=["th", "w"], inputs=["u"], outputs=["th"],
        dynamics={"th": "w", "w": "-g/l*sin(th) - k*w + u*cos(th)/(m*l**2)"},
        nominal={"g": 9.81, "l": 0.5, "k": 0.1, "m": 2.0}, operating_point={"th": 1.0})
    out["zero_dynamics"] = make_plant(
        "zd", states=["x1", "x2", "x3"], inputs=["u"], outputs=["x1"],
        dynamics={"x1": "x2", "x2": "-x1 + x3**2 + (2 + x1**2)*u", "x3": "-x3 + x1*x2 - sin(x3)"},
        operating_point={"x1": 0.3})
    return out


@pytest.mark.parametrize("name", sorted(_test_plants()))
def test_nominal_d_has_no_linear_part_in_the_output_coordinates(name):
    """The defining property of a_bar: dd/dxi = 0 at (x0, u0), d of the nominal model.

    Jacobian by SymPy differentiation of the written-out d, mapped into (xi, eta) with
    the analysis' own coordinate matrix T (d/dxi = J T^-1 restricted to xi)."""
    plant = _test_plants()[name]
    an = quiet(analyze, plant, known_linear="jacobian")
    p = an.plant
    subs = {**dict(zip(p.states, p.operating_point)), **dict(zip(p.inputs, p.operating_input)),
            TIME: 0}
    T = np.array(an.normal_coordinates, float)
    Tinv = np.linalg.inv(T)
    scale = max(1.0, max(abs(v) for row in an.ude_form.a_bar for v in row))
    for i, d in enumerate(an.ude_form.d_nominal.inline()):
        J = np.array([float(sp.diff(d, s).xreplace(subs)) for s in p.states])
        dxi = (J @ Tinv)[sum(an.relative_degree[:i]):sum(an.relative_degree[:i + 1])]
        assert np.max(np.abs(dxi)) <= 1e-9 * scale, (name, i, dxi)


# ------------------------------------------------------------------ operating points
def test_operating_input_that_does_not_hold_the_plant_is_refused():
    with pytest.raises(AnalysisError, match=r"operating_input \{u = 0\}.*dp/dt = 5.*u = -6\.66667"):
        analyze(make_plant("wr", states=["phi", "p"], inputs=["u"], outputs=["phi"],
                           dynamics={"phi": "p", "p": "5 - 26.7*phi + 0.75*u"},
                           operating_input={"u": 0.0}))


def test_missing_operating_input_is_computed():
    p = make_plant("wr", states=["phi", "p"], inputs=["u"], outputs=["phi"],
                   dynamics={"phi": "p", "p": "5 - 26.7*phi + 0.75*u"})
    assert float(p.operating_input[0]) == pytest.approx(-5 / 0.75, rel=1e-12)


def _maglev(**op):
    return make_plant("ml", states=["x1", "x2", "x3"], inputs=["u"], outputs=["x1"],
                      dynamics={"x1": "x2", "x2": "g - (k/m)*x3**2/x1**2", "x3": "(u - R*x3)/L"},
                      nominal={"g": 9.81, "m": 0.05, "k": 1e-4, "R": 10.0, "L": 0.5},
                      operating_point=op)


def test_rounded_equilibrium_is_refined_and_noted():
    an = quiet(analyze, _maglev(x1=0.01, x3=0.70036))
    x3 = 0.01 * math.sqrt(9.81 * 0.05 / 1e-4)
    assert float(an.plant.operating_point[2]) == pytest.approx(x3, rel=1e-12)
    assert float(an.plant.operating_input[0]) == pytest.approx(10 * x3, rel=1e-12)
    assert any("refined" in n for n in an.notes)


def test_no_equilibrium_names_the_one_with_the_same_output():
    # x3 = 0: gravity is not balanced for any u; the equilibrium holding x1 = 1 cm has
    # x3 = x1 sqrt(g m/k) = 0.700357
    with pytest.raises(AnalysisError, match=r"dx2/dt = 9\.81.*x3 = 0\.700357.*u = 7\.00357"):
        analyze(_maglev(x1=0.01))


# -------------------------------------------- the loop with the nominal plant, by FD
def _closed_loop_fd(d, which="nominal"):
    """The closed loop's Jacobian on [x; s] at the operating point, by central finite
    differences of lambdified right-hand sides (independent of linear.py); ``which``
    plant, whose equilibrium must be the nominal one (checked)."""
    p = d.plant
    c = d.controller
    n, m, ns = p.n, p.m, c.nstate
    rhs = sp.lambdify([*p.states, *p.inputs], [e.xreplace({TIME: 0}) for e in p.rhs(which)],
                      modules="numpy")
    nom = dict(p.nominal)
    outs = [sp.sympify(o).xreplace(nom) for o in p.outputs]
    st = d.structure
    if st == "observer_iol_udem":
        meas = sp.lambdify(list(p.states), outs, modules="numpy")
    elif st == "iol_udem":
        meas = sp.lambdify(list(p.states), list(d.analysis.xi.inline()), modules="numpy")
    else:
        meas = sp.lambdify(list(p.states), list(p.states), modules="numpy")
    prog = Program(c.base.assignments, tuple(c.u) + tuple(c.sdot)).pruned().inline()
    ctl = sp.lambdify([*c.s, *c.meas, *c.ref, *c.ua], list(prog), modules="numpy")
    x0 = np.array([float(v) for v in p.operating_point])
    u0 = np.array([float(v) for v in p.operating_input])
    assert np.max(np.abs(rhs(*x0, *u0))) <= 1e-9 * max(1.0, np.max(np.abs(x0)))   # an equilibrium
    y0 = np.array(meas(*x0), float)
    r0 = []
    for i, lam in enumerate(d.analysis.relative_degree):
        r0 += [float(outs[i].xreplace(dict(zip(p.states, p.operating_point))))] + [0.0] * lam
    r0 = np.array(r0)

    def ctrl(s, mv, ua):
        v = np.array(ctl(*s, *mv, *r0, *ua), float)
        return v[:m], v[m:]

    def res(s):
        u, f = ctrl(s, y0, u0)
        return np.concatenate([f, u - u0])
    s_eq = scipy.optimize.least_squares(res, np.zeros(ns), xtol=1e-15, ftol=1e-15, gtol=1e-15).x \
        if ns else np.zeros(0)
    assert np.max(np.abs(res(s_eq))) <= 1e-8 * max(1.0, np.max(np.abs(s_eq)))

    def field(z):
        x, s = z[:n], z[n:]
        mv = np.array(meas(*x), float)
        u, _ = ctrl(s, mv, np.zeros(m))
        _, f = ctrl(s, mv, u)
        return np.concatenate([np.array(rhs(*x, *u), float), f])
    z0 = np.concatenate([x0, s_eq])
    J = np.zeros((n + ns, n + ns))
    for j in range(n + ns):
        h = 1e-6 * max(1.0, abs(z0[j]))
        e = np.zeros(n + ns)
        e[j] = h
        J[:, j] = (field(z0 + e) - field(z0 - e)) / (2 * h)
    return J


# The check is of the continuous loop (plant + the controller's s' = f(s, y, r, u)), so every
# case runs on Euler: an exact design has no continuous closed-loop matrix to compare with.
_E = {"discretization": "euler"}
FD_CASES = [
    ("maglev.toml", {}),                                   # b(x) depends on the state, u0 != 0
    ("maglev.toml", {"implemented_poles": [[-300.0, 0.0]] * 4}),
    ("dc_motor.toml", {}),
    ("arm_friction.toml", _E),
    ("two_tanks.toml", _E),                                # MIMO
    ("two_link_arm.toml", _E),                             # MIMO, B(x) = M(q)^-1, u0 = G(q0)
    ("wing_rock.toml", {}),
    ("srv02.toml", {"structure": "iol_udem"}),
    ("nonminimum_phase.toml", _E),                         # zero dynamics
]


@pytest.mark.slow
@pytest.mark.parametrize("name, overrides", FD_CASES, ids=[f"{n}-{i}" for i, (n, _) in enumerate(FD_CASES)])
def test_nominal_plant_loop_matches_finite_differences(name, overrides):
    pf, d, st = example(name, **{k: [complex(*p) for p in v] if k == "implemented_poles" else v
                                 for k, v in overrides.items()})
    J = _closed_loop_fd(d)
    A = st.matrices["implemented_nominal_plant"]
    assert A.shape == J.shape
    scale = np.maximum(np.max(np.abs(J), axis=1, keepdims=True), 1.0)
    assert np.max(np.abs(A - J) / scale) <= 1e-5, name
    # and the verdict set is the spectrum of that matrix (normalised characteristic polynomial)
    w = max(1.0, float(np.max(np.abs(st.implemented_nominal_plant))))
    got = np.poly(np.array(st.implemented_nominal_plant) / w)
    want = np.poly(np.linalg.eigvals(J / w))
    assert np.max(np.abs(got - want)) <= 1e-5 * max(1.0, float(np.max(np.abs(want))))


# ------------------------------------------------------- the true plant, its equilibrium
INVERTED_PENDULUM = """
name = "pend_up"
[plant]
states = ["th", "w"]
inputs = ["u"]
outputs = ["th"]
operating_point = { th = 3.141592653589793, w = 0.0 }
[plant.dynamics]
th = "w"
w = "-(g/l)*sin(th) - k*w/(m*l**2) + u/(m*l**2)"
[plant.nominal]
g = 9.81
l = 0.8
k = 0.3
m = 1.5
[plant.true]
m = 0.6
k = 0.2
[design]
structure = "observer_iol_udem"
outer = { poles = [-6.0, -9.0] }
observer = { poles = [-60.0, -70.0] }
ude = { tau = 0.02 }
sample_time = 0.01
discretization = "tustin"
"""


def test_inverted_pendulum_at_float_pi_rests_and_its_true_loop_fails(tmp_path):
    # At th = float(pi), sin(th) = 1.2e-16: the loop rests there with u of about 1e-15,
    # computed from controller terms of about 40 (a_bar th against d_hat) whose rounding
    # is far above the plant's own terms. That equilibrium must be found, or the
    # true-plant sets drop out of the verdict and an unstable loop reads WARN.
    path = tmp_path / "pend_up.toml"
    path.write_text(INVERTED_PENDULUM)
    _, d, st = quiet(load_design, str(path))
    pt = st.true_plant_point
    assert pt.found and not pt.frozen, pt.note
    # by hand: w = 0 and u = m l^2 (g/l) sin(th) = 0 hold th = pi with either parameter set
    assert pt.x == pytest.approx((math.pi, 0.0), abs=1e-12)
    assert abs(pt.u[0]) < 1e-12
    # the true-plant loop's Jacobian against central differences of its right-hand sides
    J = _closed_loop_fd(d, "true")
    A = st.matrices["implemented_true_plant"]
    scale = np.maximum(np.max(np.abs(J), axis=1, keepdims=True), 1.0)
    assert np.max(np.abs(A - J) / scale) <= 1e-5
    assert np.max(np.linalg.eigvals(J).real) > 0.5           # unstable (about 0.99 +- 68.7j)
    verdict, reasons = st.verdict()
    assert verdict == "FAIL"
    assert any(r.startswith("implemented, true plant: unstable") for r in reasons), reasons
    assert any(r.startswith("sampled, true plant: unstable") for r in reasons), reasons


def test_maglev_true_plant_rests_at_its_own_equilibrium():
    _, d, st = example("maglev.toml")
    # by hand: true m = 0.055 needs x3 = x1 sqrt(g m/k), u = R x3 to hold x1 = 1 cm
    x3 = 0.01 * math.sqrt(9.81 * 0.055 / 1e-4)
    p = st.true_plant_point
    assert p.found and not p.frozen
    assert p.x == pytest.approx((0.01, 0.0, x3), rel=1e-9, abs=1e-12)
    assert p.u == pytest.approx((10 * x3,), rel=1e-9)
    assert any("its own equilibrium" in n for n in st.notes)


def test_time_varying_true_plant_is_frozen_and_only_warns():
    # plain IOL with wing-rock's eq. 55 frozen at t = 0 is linearly unstable (trace > 0,
    # derived by hand in test_stability); a time-varying plant is judged by the simulation
    _, d, st = example("wing_rock.toml", structure="iol")
    assert st.true_plant_point.frozen
    assert not st.stable["implemented_true_plant"]
    assert "implemented_true_plant" not in st.verdict_sets
    level, reasons = st.verdict()
    assert level == "WARN"
    assert any("frozen at t = 0" in r for r in reasons)


# ---------------------------------------------------------------- fragility checks
def _rising_gain_limit(st, lo=1.0, hi=100.0):
    """The loop gain factor k > 1 at which the nominal loop turns unstable (bisection on
    the eigenvalues of the loop with the plant's input matrix scaled by k)."""
    ctrl = st.matrices["controller_nominal"]
    plant = st.matrices["plant_nominal"]

    def stable(k):
        A = closed_loop(ctrl, LinearPlant(plant.A, k * plant.B, plant.M, "scaled"))
        return np.max(np.linalg.eigvals(A).real) < 0
    assert stable(lo)
    if stable(hi):
        return math.inf
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


def _sampled_loop(st, T, k=1.0):
    """The sampled loop of an Euler design built here (plant input scaled by ``k``)."""
    import scipy.linalg
    c = st.matrices["controller_nominal"]
    p = st.matrices["plant_nominal"]
    n, nu = p.B.shape
    ns = c.A.shape[0]
    E = scipy.linalg.expm(np.block([[p.A * T, k * p.B * T], [np.zeros((nu, n + nu))]]))
    Phi, Gam = E[:n, :n], E[:n, n:]
    Ak = np.eye(ns) + T * (c.A + c.Bu @ c.C)
    Bk = T * (c.Bm + c.Bu @ c.Dm)
    return np.block([[Phi + Gam @ c.Dm @ p.M, Gam @ c.C], [Bk @ p.M, Ak]])


def _rising_gain_limit_sampled(st, T, lo=1.0, hi=100.0):
    """As :func:`_rising_gain_limit` for the sampled loop of an Euler design, built here:
    the plant by ZOH (scipy's expm of the augmented matrix), the controller
    ``s' = A s + B_m y + B_u u`` (``u_applied = u``) by the Euler step, ``u_k = C s_k +
    D_m y_k`` held; stable when every eigenvalue is inside the unit circle."""
    def stable(k):
        return np.max(np.abs(np.linalg.eigvals(_sampled_loop(st, T, k)))) < 1
    assert stable(lo)
    if stable(hi):
        return math.inf
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo


@pytest.mark.slow
def test_dc_motor_design_is_fragile_and_the_check_says_so():
    _, d, st = example("dc_motor.toml")
    k = _rising_gain_limit(st)
    assert st.margins_continuous["gain_db"] == pytest.approx(20 * math.log10(k), abs=1e-3)
    assert d.discretization == "euler"
    ks = _rising_gain_limit_sampled(st, d.sample_time)
    assert st.margins["gain_db"] == pytest.approx(20 * math.log10(ks), abs=1e-3)
    assert st.margins["gain_db"] < 1.0
    level, reasons = st.verdict()
    assert level == "WARN"
    failing = {c["name"] for c in st.checks if not c["passed"]}
    assert {"gain_margin_db", "phase_margin_deg", "min_damping"} <= failing
    # the damping of the sampled loop's eigenvalues mapped back by ln z / T
    sv = np.log(np.linalg.eigvals(_sampled_loop(st, d.sample_time)).astype(complex)) / d.sample_time
    zeta = min(-v.real / abs(v) for v in sv if abs(v.imag) > 1e-9 * abs(v))
    assert zeta < 0.05
    assert any("damping" in r and f"{zeta:.3g}" in r for r in reasons)
    # the remedy: the implemented estimator at -200 x4, with its own margins
    assert st.remedy["observer"] == {"implemented_poles": [-200.0] * 4}
    assert st.remedy["margins"]["gain_db"] > 10 and st.remedy["margins"]["phase_deg"] > 40
    _, d2, st2 = example("dc_motor.toml", implemented_poles=[-200.0] * 4)
    # by hand: the estimator polynomial s P_o(s) + beta_3/tau is (s + 200)^4
    a = d2.analysis.ude_form.a_bar[0]
    L = [float(v) for v in d2.L[0]]
    Ap = np.array([[0, 1, 0], [0, 0, 1], list(a)], float)
    Po = np.poly(Ap - np.outer(L, [1, 0, 0]))
    eso = np.polyadd(np.polymul([1, 0], Po), [L[2] / d2.tau[0]])
    assert eso == pytest.approx(np.poly([-200.0] * 4), rel=1e-9)
    assert st2.margins["gain_db"] == pytest.approx(
        20 * math.log10(_rising_gain_limit_sampled(st2, d2.sample_time)), abs=1e-3)
    assert st2.margins["gain_db"] == pytest.approx(st.remedy["margins"]["gain_db"], rel=1e-9)
    assert all(c["passed"] for c in st2.checks)


def test_paper_wing_rock_design_warns_with_the_papers_numbers():
    _, d, st = example("wing_rock.toml")
    # the headline margins: the sampled loop's (euler, T = 1 ms), about 4.6 dB and 17.8 deg
    assert st.margins["gain_db"] == pytest.approx(
        20 * math.log10(_rising_gain_limit_sampled(st, d.sample_time)), abs=1e-3)
    assert 4.55 < st.margins["gain_db"] < 4.65 and 17.75 < st.margins["phase_deg"] < 17.85
    # the continuous loop's beside them: the paper's 5.8 dB and 20 deg
    mc = st.margins_continuous
    assert mc["gain_db"] == pytest.approx(20 * math.log10(_rising_gain_limit(st)), abs=1e-3)
    assert 5.7 < mc["gain_db"] < 5.8 and 19.9 < mc["phase_deg"] < 20.1
    level, _ = st.verdict()
    assert level == "WARN"
    r = st.remedy
    assert r["observer"] == {"implemented_poles": [-100.0] * 3}
    assert r["margins"]["gain_db"] > 16 and r["margins"]["phase_deg"] > 60   # sampled (18.9 dB continuous)


@pytest.mark.parametrize("name", ["dc_motor.toml", "srv02.toml", "arm_friction.toml", "two_tanks.toml",
                                  "wing_rock.toml", "integrator.toml"])
def test_default_design_is_not_fragile(name):
    pf = load_plant_file(EXAMPLES / name)
    table = dict(pf.design)
    for key in ("observer", "ude"):
        table.pop(key, None)
    from ude_design.model.settings import analysis_options
    an = quiet(analyze, pf.plant, **analysis_options(pf.design))
    d = quiet(design, an, DesignSpec.from_table(table))
    assert d.default_observer
    st = quiet(analyze_stability, d)
    assert all(st.stable[k] for k in st.verdict_sets), name
    assert all(c["passed"] for c in st.checks), [c["message"] for c in st.checks if not c["passed"]]


def test_gain_margin_is_inf_without_a_crossing():
    _, d, st = example("integrator.toml", discretization="euler")
    mc = st.margins_continuous
    assert mc["gain_db"] is None and mc["gain_reduction_db"] is None
    assert _rising_gain_limit(st, hi=1e4) == math.inf
    # the sampled loop has a finite one (the hold's phase lag crosses -180 deg by pi/T)
    ks = _rising_gain_limit_sampled(st, d.sample_time, hi=1e4)
    assert math.isfinite(ks)
    assert st.margins["gain_db"] == pytest.approx(20 * math.log10(ks), abs=1e-3)


@pytest.mark.parametrize("gain_db", [4.5, 5.0])
def test_checks_table_sets_the_thresholds(gain_db):
    """Wing rock: the checks judge the sampled loop's margins (gain 4.6 dB at T = 1 ms;
    the continuous loop's 5.76 dB). With 4.5 dB every check passes; with 5 dB the gain
    margin fails."""
    pf = load_plant_file(EXAMPLES / "wing_rock.toml")
    table = {**pf.design, "checks": {"gain_margin_db": gain_db, "phase_margin_deg": 15.0,
                                     "min_damping": 0.1}}
    from ude_design.model.settings import analysis_options
    an = quiet(analyze, pf.plant, **analysis_options(pf.design))
    st = quiet(analyze_stability, quiet(design, an, DesignSpec.from_table(table)))
    failed = [c["name"] for c in st.checks if not c["passed"]]
    if gain_db < 4.6:
        assert failed == [] and st.verdict()[0] == "PASS"
    else:
        assert failed == ["gain_margin_db"] and st.verdict()[0] == "WARN"


# ------------------------------------------------------------------ the run's verdict
def _run(plant, tmp_path, **kw):
    # the verdicts here come from the linear sets and the simulation; the host
    # verification is shortened to 1000 step-equivalence samples (run_main's
    # verify_samples, as --samples does for the verify verb)
    from ude_design.run import run_main
    out = tmp_path / "out"
    kw.setdefault("verify_samples", 1000)
    summary = run_main(str(plant), out, progress=lambda *a: None, target=False, **kw)
    return summary, out


@pytest.mark.slow
def test_arm_friction_run_fails_and_names_the_saturating_term(tmp_path):
    summary, out = _run(EXAMPLES / "arm_friction.toml", tmp_path, duration=3.0)
    assert summary["verdict"] == "FAIL"
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["verdict"] == "FAIL" and on_disk["reasons"] == summary["reasons"]
    text = " ".join(summary["reasons"])
    assert "the linear sets say stable" in text and "tanh(50*qd)" in text
    assert 'known_linear = "none"' in text
    assert [m["verdict"] for m in json.loads((out / "metrics.json").read_text())["cases"]] == ["unstable"]
    # with the friction left to the UDE the same loop converges
    doc = (EXAMPLES / "arm_friction.toml").read_text().replace(
        'known_linear = "jacobian"', 'known_linear = "none"')
    other = tmp_path / "arm_none.toml"
    other.write_text(doc)
    summary2, out2 = _run(other, tmp_path / "b", duration=3.0)
    assert summary2["metrics"]["verdict"] == "converged"
    # and float holds in that loop (judged open-loop on the recorded samples, the
    # float d_hat drifted past the bound: a false refusal)
    assert summary2["verdict"] in ("PASS", "WARN"), summary2["reasons"]
    assert not any("float" in r for r in summary2["reasons"])


SAT_PEND = """
name = "sat_pend"
[plant]
states = ["th", "w"]
inputs = ["T"]
outputs = ["th"]
operating_point = { th = 0.0, w = 0.0 }
[plant.units]
th = "rad"
w = "rad/s"
T = "N m"
[plant.dynamics]
th = "w"
w = "-(g/l)*sin(th) - b*w + T/(m*l**2)"
[plant.nominal]
g = 9.81
l = 0.5
m = 1.0
b = 0.2
[design]
outer = { settling_time = 0.5, damping = 0.9 }
sample_time = 0.001
# Euler: the check is of the reach verdict; the exact design at this sample time needs a
# double build (its float d_hat drifts past the tolerance), which is another verdict.
discretization = "euler"
saturation = { min = -3.0, max = 3.0 }
[simulation]
duration = 4.0
initial_state = { th = 0.0, w = 0.0 }
reference = { preset = "step", amplitude = AMPLITUDE }
"""


@pytest.mark.slow
@pytest.mark.parametrize("amplitude", [0.5, 1.0])
def test_a_setpoint_out_of_the_actuators_reach_warns(amplitude, tmp_path):
    """Holding the pendulum at th needs T = m g l sin(th): 2.35 N m at 0.5 rad, 4.13 N m at
    1 rad, against a limit of 3 N m. At 1 rad the loop sits on the limit with the error
    stuck (it said PASS); at 0.5 rad it converges and nothing is said."""
    need = 1.0 * 9.81 * 0.5 * math.sin(amplitude)
    path = tmp_path / "sat.toml"
    path.write_text(SAT_PEND.replace("AMPLITUDE", str(amplitude)))
    summary, _ = _run(path, tmp_path)
    reach = [r for r in summary["reasons"] if "out of the actuator's reach" in r]
    if need > 3.0:
        assert summary["verdict"] == "WARN" and len(reach) == 1, summary["reasons"]
        assert "T = 3 N m (the upper limit)" in reach[0] and "does not follow the reference" in reach[0]
        assert summary["metrics"]["verdict"] != "converged"
    else:
        assert summary["verdict"] == "PASS", summary["reasons"]
        assert summary["metrics"]["verdict"] == "converged" and not reach


@pytest.mark.slow
def test_run_cli_exits_1_on_fail_and_keeps_the_folder(tmp_path):
    from ude_design.cli import main
    out = tmp_path / "nmp"
    assert main(["run", str(EXAMPLES / "nonminimum_phase.toml"), "-o", str(out), "--no-target",
                 "--duration", "1"]) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["verdict"] == "FAIL"
    assert any("not minimum phase" in r for r in summary["reasons"])
    assert not list(tmp_path.glob(".*partial"))


def test_run_user_error_leaves_no_folder(tmp_path, capsys):
    from ude_design.cli import main
    bad = tmp_path / "bad.toml"
    bad.write_text((EXAMPLES / "integrator.toml").read_text().replace(
        "[simulation]", "[simulation]\nexpect = \"maybe\""))
    out = tmp_path / "o"
    assert main(["run", str(bad), "-o", str(out), "--no-target"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "expect" in err[0]
    assert not out.exists() and not list(tmp_path.glob(".*"))


def test_run_verdict_honours_expect_unstable():
    from ude_design.sim.scenario import scenario_from_table
    from ude_design.verdict import run_verdict
    pf, d, st = example("integrator.toml")
    sc = scenario_from_table({**pf.simulation, "expect": "unstable"}, pf.plant)
    met = {"case": "c", "verdict": "converged", "diverged_at_s": None}
    v = run_verdict(d, st, cases=[(sc, met, None)])
    assert v.verdict == "FAIL" and "expected unstable" in v.reasons[0]
    v = run_verdict(d, st, cases=[(sc, {**met, "verdict": "unstable"}, None)])
    assert v.verdict == "PASS"


def test_pil_on_a_diverged_trajectory_is_not_a_pass():
    from ude_design.verify.pil import PilVerification
    ok = dict(samples=2000, max_abs_u_diff=0.0, max_abs_dhat_diff=0.0, max_abs_u=1.0,
              max_abs_dhat=1.0, bound=1e-3, target_rcs_ok=True, bound_u=1e-3, bound_dhat=1e-3)
    assert PilVerification(**ok).passed
    assert not PilVerification(**ok, trajectory_diverged=True).passed


# ----------------------------------------------------------------- defaults and texts
def test_default_initial_disturbance_is_scaled_to_the_plant():
    from ude_design.sim.scenario import scenario_from_table
    from ude_design.verify.host import VerifySettings
    p = load_plant_file(EXAMPLES / "maglev.toml").plant
    sc = scenario_from_table({"duration": 1.0}, p)
    assert sc.initial_state[0] == pytest.approx(0.011)          # 1 cm + 10 %, not 11 cm
    vs = VerifySettings.from_table({}, p, simulation_initial_state=sc.initial_state)
    assert vs.initial_state == sc.initial_state
    w = load_plant_file(EXAMPLES / "integrator.toml").plant
    assert scenario_from_table({"duration": 1.0}, w).initial_state == (0.1,)


def test_degrees_only_for_outputs_in_radians():
    from ude_design.report.cases import metrics_table

    class O:
        def __init__(self, units):
            self.metrics = {"case": "c", "structure": "s", "max_abs_error_after_transient": 0.01,
                            "window": "w", "rms_error": 0.1, "peak_abs_u": 1.0, "rms_d_error": 0.0,
                            "verdict": "converged", "diverged_at_s": None, "output_units": units}
    assert "deg" in metrics_table([O(["rad"])])[-1]
    assert "deg" not in metrics_table([O(["m"])])[-1]


def test_nonlinear_zero_dynamics_are_printed_as_expressions():
    # y = x1 held at 0 with x2 = y' = 0: x3' = -x3 + x1 x2 - sin(x3) = -eta - sin(eta)
    p = make_plant("zd", states=["x1", "x2", "x3"], inputs=["u"], outputs=["x1"],
                   dynamics={"x1": "x2", "x2": "-x1 + x3**2 + u", "x3": "-x3 + x1*x2 - sin(x3)"})
    zd = quiet(analyze, p).zero_dynamics
    assert zd.coordinates == ("eta1 = x3",)
    assert zd.dynamics == ("eta1' = -eta1 - sin(eta1)",)


def test_host_closed_loop_on_a_diverged_trajectory_is_not_a_pass(tmp_path):
    # the arm with friction diverges from a 0.5 rad initial angle error (see the run test);
    # C and reference agree step for step, but a comparison there proves nothing
    from dataclasses import replace

    from ude_design.codegen.clib import load_controller
    from ude_design.codegen.export import generate_library, write_library
    from ude_design.verify.host import VerifySettings, closed_loop
    pf, d, st = example("arm_friction.toml")
    write_library(generate_library(d, "double"), tmp_path / "lib")
    settings = replace(VerifySettings.from_table({}, d.plant), initial_state=(0.5, 0.0),
                       duration=3.0)
    res = closed_loop(d, load_controller(tmp_path / "lib"), settings)
    assert res.diverged and not res.passed


def test_verify_defaults_to_the_simulation_initial_state():
    from ude_design.verify.host import VerifySettings
    pf = load_plant_file(EXAMPLES / "wing_rock.toml")
    assert VerifySettings.from_plant_file(pf).initial_state == (0.2, 0.0)   # [simulation]'s


def test_a_blow_up_on_the_last_step_is_a_divergence():
    # the arm diverges at about t = 2.6 s from a 0.5 rad step (see the run test): end the
    # run a few samples after the state passes 1e6, then on the very sample it does
    from ude_design.sim.scenario import scenario_from_table
    from ude_design.sim.simulate import BLOWUP, simulate
    pf, d, st = example("arm_friction.toml")
    sc = scenario_from_table(pf.simulation, pf.plant)
    res = simulate(d, sc)
    assert res.diverged and not res.blew_up_at_end
    k = res.completed                     # samples up to and including the step that blew up
    from dataclasses import replace
    last = simulate(d, replace(sc, duration=k * d.sample_time))
    assert last.completed == len(last.t) == k
    assert np.max(np.abs(last.x[k])) > BLOWUP
    assert last.blew_up_at_end and last.diverged


def test_a_failing_check_never_prints_its_threshold():
    # a TDC design on wing-rock sits at 5.997 dB against 6 dB: three digits would say
    # "6 dB is under 6 dB"
    from ude_design.design.stability import _beside
    assert _beside(5.997, 6.0) == "5.997" and _beside(5.76, 6.0) == "5.76"
    assert _beside(0.19999, 0.2) == "0.19999" and _beside(6.0, 6.0) == "6"


B_ZERO = """
name = "bzero"
[plant]
states = ["x"]
inputs = ["u"]
outputs = ["x"]
operating_point = { x = 0.0 }
[plant.dynamics]
x = "cos(x)*u"
[design]
outer = { poles = [-5.0] }
sample_time = 0.001
[simulation]
duration = 4.0
initial_state = { x = 0.0 }
reference = { preset = "step", amplitude = AMPLITUDE }
"""


@pytest.mark.slow
@pytest.mark.parametrize("amplitude", [1.0, 2.0])
def test_a_reference_beyond_a_zero_of_b_warns(amplitude, tmp_path):
    """``x' = cos(x) u``: the input gain vanishes at pi/2, so x cannot be driven past it.
    A step to 1 rad converges (PASS); to 2 rad the output stops near pi/2, an error of
    about 2 - pi/2 = 0.43 that no verdict mentioned (PASS)."""
    path = tmp_path / "bzero.toml"
    path.write_text(B_ZERO.replace("AMPLITUDE", str(amplitude)))
    summary, _ = _run(path, tmp_path)
    if amplitude < math.pi / 2:
        assert summary["verdict"] == "PASS", summary["reasons"]
        return
    assert summary["verdict"] == "WARN", summary["reasons"]
    (text,) = [r for r in summary["reasons"] if "does not follow the reference" in r]
    e = summary["metrics"]["max_abs_error_after_transient"]
    assert e == pytest.approx(amplitude - math.pi / 2, abs=0.02)
    assert "input gain |b(x)|" in text and "pi/2" in text



@pytest.mark.slow
@pytest.mark.parametrize("discretization, sets", [
    ("euler", "implemented, true plant and sampled, true plant"),
    ("exact", "sampled, true plant"),          # an exact design has no continuous loop
])
def test_a_frozen_unstable_true_plant_is_not_called_stable(discretization, sets, tmp_path, capsys):
    # x' = b u with the true b = -(1 + 0.1 sin t): the wrong sign, so the loop with the
    # true plant is unstable (by hand), frozen at t = 0 or not. The verdict rests on the
    # nominal sets, which are stable; the reason must not say "the linear sets say stable"
    # over unstable true-plant sets.
    from ude_design.cli import main
    path = tmp_path / "tv.toml"
    path.write_text('name = "tv"\n[plant]\nstates = ["x"]\ninputs = ["u"]\noutputs = ["x"]\n'
                    '[plant.dynamics]\nx = "b*u"\n[plant.nominal]\nb = 1.0\n[plant.true]\n'
                    'b = "-(1 + 0.1*sin(t))"\n'
                    f'[design]\ndiscretization = "{discretization}"\n'
                    '[simulation]\nplant = "true"\n')
    assert main(["run", str(path), "--no-target", "--precision", "double", "-o", str(tmp_path / "o")]) == 1
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if "case main: the simulation is unstable" in ln)
    assert "the linear sets say stable" not in line
    assert (f"the sets the linear verdict rests on say stable ({sets}: "
            "unstable, but frozen at t = 0, so not part of it)") in line
