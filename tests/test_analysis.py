"""The analysis stage against hand derivations.

Every expected expression and number below is derived by hand from the plant
equations (the derivations are written out in the comments) or taken from the
paper; none is copied from the code's output. Symbolic results are compared
with ``sympy.simplify`` where that is cheap and by evaluation at random points
otherwise.
"""
from __future__ import annotations

import dataclasses
import json
import math
import warnings

import numpy as np
import pytest
import sympy as sp

from ude_design.model.analysis import UdeDesignWarning, analyze
from ude_design.errors import AnalysisError, RelativeDegreeError, UdeDesignError
from ude_design.model.plant import TIME, make_plant
from ude_design.model.plantfile import load_plant

RNG = np.random.default_rng(12345)


def real(names: str):
    return sp.symbols(names, real=True)


def value(expr, subs) -> float:
    return float(sp.N(sp.sympify(expr).xreplace(subs)))


def assert_same(got, want, symbols, *, points=12, scale=1.0, simplify=False, rtol=1e-9):
    """``got == want`` at random points (and symbolically when ``simplify``)."""
    if simplify:
        assert sp.simplify(got - want) == 0, f"{got} != {want}"
    for _ in range(points):
        subs = {s: float(v) for s, v in zip(symbols, RNG.uniform(-scale, scale, len(symbols)))}
        g, w = value(got, subs), value(want, subs)
        assert g == pytest.approx(w, rel=rtol, abs=rtol * 1e-3), (subs, got, want)


def quiet_analyze(plant, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UdeDesignWarning)
        return analyze(plant, **kwargs)


def strict_analyze(plant, **kwargs):
    """analyze, failing on any UdeDesignWarning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", UdeDesignWarning)
        return analyze(plant, **kwargs)


# ============================================================ wing rock (sec. 7)
# phi' = p, p' = c1 + c2 phi + c3 p + c4 |phi| p + c5 |p| p + c6 u, y = phi   (eq. 48)
# y' = p (no u), y'' = p' (u appears): lambda = 2,
# a = c1 + c2 phi + c3 p + c4 |phi| p + c5 |p| p, b = c6                     (eq. 49)
PHI, P, U = real("phi p u")
C = real("c1 c2 c3 c4 c5 c6")
C_NOM = dict(zip(C, (5.0, -26.7, 0.765, -2.9, -2.5, 0.75)))        # eq. 54


def wing_rock_a(c):
    c1, c2, c3, c4, c5, _ = c
    return c1 + c2 * PHI + c3 * P + c4 * sp.Abs(PHI) * P + c5 * sp.Abs(P) * P


@pytest.fixture(scope="module")
def wing_rock():
    plant = load_plant("wing-rock")
    return plant, strict_analyze(plant)


def test_wing_rock_relative_degree_and_symbolic_a_b(wing_rock):
    _, an = wing_rock
    assert an.relative_degree == (2,)
    assert sp.simplify(an.a_symbolic.inline()[0] - wing_rock_a(C)) == 0
    assert sp.simplify(an.b_symbolic.inline()[0] - C[5]) == 0
    # the Lie chain phi, p, a
    chain = an.lie[0].inline()
    assert len(chain) == 3
    assert chain[0] == PHI and chain[1] == P
    assert sp.simplify(chain[2] - wing_rock_a(C)) == 0


def test_wing_rock_nominal_a_b(wing_rock):
    _, an = wing_rock
    a_nom = wing_rock_a([C_NOM[c] for c in C])
    assert_same(an.a.inline()[0], a_nom, (PHI, P), scale=2.0, simplify=True)
    assert float(an.b.inline()[0]) == 0.75
    assert an.b_at_operating_point == ((0.75,),)
    assert an.defined_at_operating_point is True
    assert an.b_zero_set.solved and an.b_zero_set.solutions == ()


def test_wing_rock_ude_form_eq_50(wing_rock):
    # eq. 50: a_bar = [c2_hat, c3_hat], b0 = c6_hat (eq. 54 values).
    # The |phi| p and |p| p terms have zero slope at the origin.
    _, an = wing_rock
    assert an.ude_form.known_linear == "jacobian"
    assert an.ude_form.a_bar[0] == pytest.approx((-26.7, 0.765), abs=1e-12)
    assert an.ude_form.b0 == ((0.75,),)
    assert an.ude_form.b0_choice == "nominal"


def test_wing_rock_no_zero_dynamics_no_warnings(wing_rock):
    _, an = wing_rock
    assert an.zero_dynamics.dimension == 0
    assert an.zero_dynamics.minimum_phase is True
    assert an.warnings == ()


def test_wing_rock_time_varying_d_eq_55(wing_rock):
    # real plant eq. 55: c1 = 5 sin 15t, c2 = -20, c3 = 1, c4 = 3 cos 5t,
    # c5 = 10 sin 10t, c6 = 0.5.  d = (a_true(x,t) - a_bar [phi, p]) + (b_true - b0) u
    _, an = wing_rock
    t = TIME
    c_true = (5 * sp.sin(15 * t), -20, 1, 3 * sp.cos(5 * t), 10 * sp.sin(10 * t), 0.5)
    d_hand = (wing_rock_a(c_true) - (-26.7 * PHI + 0.765 * P)) + (0.5 - 0.75) * U
    d = an.ude_form.d.inline()[0]
    assert TIME in d.free_symbols
    assert_same(d, d_hand, (PHI, P, U, TIME), points=25, scale=3.0)
    # one point written out completely
    phi, p, u, tt = 0.2, -0.5, 1.5, 0.3
    by_hand = (5 * math.sin(4.5) - 20 * 0.2 + 1 * (-0.5) + 3 * math.cos(1.5) * 0.2 * (-0.5)
               + 10 * math.sin(3.0) * 0.5 * (-0.5) + 26.7 * 0.2 - 0.765 * (-0.5) - 0.25 * 1.5)
    assert value(d, {PHI: phi, P: p, U: u, TIME: tt}) == pytest.approx(by_hand, rel=1e-12)


def test_wing_rock_d_iol(wing_rock):
    # iol_ude estimates y'' - a_nom(x) - b_nom u along the real plant (eq. 9)
    _, an = wing_rock
    t = TIME
    c_true = (5 * sp.sin(15 * t), -20, 1, 3 * sp.cos(5 * t), 10 * sp.sin(10 * t), 0.5)
    want = wing_rock_a(c_true) - wing_rock_a([C_NOM[c] for c in C]) + (0.5 - 0.75) * U
    assert_same(an.ude_form.d_iol.inline()[0], want, (PHI, P, U, TIME), scale=3.0)


def test_wing_rock_known_linear_given_and_b0_number(wing_rock):
    plant, _ = wing_rock
    an = strict_analyze(plant, known_linear=[-20.0, 1.0], b0=0.5)
    assert an.ude_form.known_linear == "given" and an.ude_form.b0_choice == "given"
    assert an.ude_form.a_bar == ((-20.0, 1.0),)
    assert an.ude_form.b0 == ((0.5,),)
    # with the true c2, c3, c6 as a_bar, b0 only the c1, c4, c5 terms remain in d
    t = TIME
    d_hand = 5 * sp.sin(15 * t) + 3 * sp.cos(5 * t) * sp.Abs(PHI) * P + 10 * sp.sin(10 * t) * sp.Abs(P) * P
    assert_same(an.ude_form.d.inline()[0], d_hand, (PHI, P, U, TIME), scale=3.0)


def test_wing_rock_known_linear_none(wing_rock):
    plant, _ = wing_rock
    an = strict_analyze(plant, known_linear="none")
    assert an.ude_form.known_linear == "none"
    assert an.ude_form.a_bar == ((0.0, 0.0),)


def test_analysis_is_frozen(wing_rock):
    _, an = wing_rock
    with pytest.raises(dataclasses.FrozenInstanceError):
        an.relative_degree = (3,)


# ================================================================ SRV02 (sec. 8)
# theta'' = -(Beq Rm + eta_g eta_m Km Kt Kg^2)/(Jeq Rm) theta' + eta_g eta_m Kt Kg/(Jeq Rm) Vm (eq. 57)
SRV = dict(eta_g=0.9, eta_m=0.69, Kt=0.00767, Km=0.00767, Kg=70.0, Rm=2.6, Beq=0.004, Jeq=0.0021)
SRV_B0 = SRV["eta_g"] * SRV["eta_m"] * SRV["Kt"] * SRV["Kg"] / (SRV["Jeq"] * SRV["Rm"])      # eq. 59
SRV_DAMP = (SRV["Beq"] * SRV["Rm"] + SRV["eta_g"] * SRV["eta_m"] * SRV["Km"] * SRV["Kt"] * SRV["Kg"] ** 2) \
    / (SRV["Jeq"] * SRV["Rm"])                                                                 # eq. 58


def test_srv02_hand_numbers_are_what_the_paper_says():
    # 0.9*0.69*0.00767*70/(0.0021*2.6) = 0.3334149/0.00546
    assert SRV_B0 == pytest.approx(61.065, rel=1e-5)
    # (0.0104 + 0.621*0.00767^2*4900)/0.00546
    assert SRV_DAMP == pytest.approx(34.6906, rel=1e-5)


def test_srv02_relative_degree_b0_and_d():
    plant = load_plant("srv02")
    an = strict_analyze(plant, known_linear="none")
    theta, omega, vm = real("theta omega Vm")
    assert an.relative_degree == (2,)
    assert an.ude_form.a_bar == ((0.0, 0.0),)
    assert an.ude_form.b0[0][0] == pytest.approx(SRV_B0, rel=1e-12)
    assert float(an.b.inline()[0]) == pytest.approx(SRV_B0, rel=1e-12)
    assert_same(an.a.inline()[0], -SRV_DAMP * omega, (theta, omega), scale=5.0)
    # eq. 58: with a_bar = 0 and b0 = b, d is the whole damping term
    assert_same(an.ude_form.d.inline()[0], -SRV_DAMP * omega, (theta, omega, vm), scale=5.0, rtol=1e-12)
    # symbolic b of eq. 57
    eg, em, kt, km, kg, rm, beq, jeq = real("eta_g eta_m Kt Km Kg Rm Beq Jeq")
    assert sp.simplify(an.b_symbolic.inline()[0] - eg * em * kt * kg / (jeq * rm)) == 0
    assert sp.simplify(an.a_symbolic.inline()[0]
                       + (beq * rm + eg * em * km * kt * kg ** 2) / (jeq * rm) * omega) == 0


def test_srv02_jacobian_a_bar_is_the_damping_row():
    # y = theta, y' = omega: the linear part of a is [0, -damping]
    an = strict_analyze(load_plant("srv02"))
    assert an.ude_form.a_bar[0] == pytest.approx((0.0, -SRV_DAMP), rel=1e-12, abs=1e-12)


# ==================================================================== pendulum
# th' = w, w' = -(g/l) sin th - k w + u/(m l^2), y = th:
# lambda = 2, a = -(g/l) sin th - k w, b = 1/(m l^2); linear part at 0: [-g/l, -k]
def pendulum():
    return make_plant("pendulum", states=["th", "w"], inputs=["u"], outputs=["th"],
                      dynamics={"th": "w", "w": "-(g/l)*sin(th) - k*w + u/(m*l**2)"},
                      nominal={"g": 9.81, "l": 0.5, "k": 0.1, "m": 2.0})


def test_pendulum():
    an = strict_analyze(pendulum())
    th, w = real("th w")
    g, l, k, m = real("g l k m")
    assert an.relative_degree == (2,)
    assert sp.simplify(an.a_symbolic.inline()[0] - (-(g / l) * sp.sin(th) - k * w)) == 0
    assert sp.simplify(an.b_symbolic.inline()[0] - 1 / (m * l ** 2)) == 0
    assert_same(an.a.inline()[0], -(9.81 / 0.5) * sp.sin(th) - 0.1 * w, (th, w), scale=3.0)
    assert float(an.b.inline()[0]) == pytest.approx(1 / (2.0 * 0.25), rel=1e-14)
    assert an.ude_form.a_bar[0] == pytest.approx((-9.81 / 0.5, -0.1), rel=1e-12)
    assert an.ude_form.b0[0][0] == pytest.approx(2.0, rel=1e-14)


def test_pendulum_operating_point_changes_a_bar():
    # about th0 = pi/2 (with its holding input) the slope of -(g/l) sin th is 0
    plant = make_plant("pendulum", states=["th", "w"], inputs=["u"], outputs=["th"],
                       dynamics={"th": "w", "w": "-(g/l)*sin(th) - k*w + u/(m*l**2)"},
                       nominal={"g": 9.81, "l": 0.5, "k": 0.1, "m": 2.0},
                       operating_point={"th": math.pi / 2}, operating_input={"u": 9.81 * 2.0 * 0.5})
    an = strict_analyze(plant)
    assert an.ude_form.a_bar[0][0] == pytest.approx(-(9.81 / 0.5) * math.cos(math.pi / 2), abs=1e-9)
    assert an.ude_form.a_bar[0][1] == pytest.approx(-0.1, rel=1e-12)


# ======================================================= flexible-joint robot
# Spong's single link: q1' = v1, v1' = -(MgL/I) sin q1 - (k/I)(q1 - q2),
#                      q2' = v2, v2' = (k/J)(q1 - q2) + u/J,   y = q1.
# y' = v1, y'' = -(MgL/I) sin q1 - (k/I)(q1 - q2)
# y''' = -(MgL/I) cos q1 v1 - (k/I)(v1 - v2)
# y'''' = (MgL/I) sin q1 v1^2 - ((MgL/I) cos q1 + k/I) v1' + (k/I) v2'
#   => a = (MgL/I) sin q1 v1^2 - ((MgL/I) cos q1 + k/I) (-(MgL/I) sin q1 - (k/I)(q1 - q2))
#          + (k/I)(k/J)(q1 - q2),          b = k/(I J),   lambda = 4 = n.
# Linear part in xi = (y, y', y'', y'''): with (k/I)(q1 - q2) = -xi3 - (MgL/I) xi1,
#   a_lin = -(MgL k/(I J)) xi1 - (MgL/I + k/I + k/J) xi3.
FJ = dict(MgL=0.8, Il=0.03, Jm=0.004, ks=31.0)


def flexible_joint():
    return make_plant(
        "flexjoint", states=["q1", "v1", "q2", "v2"], inputs=["u"], outputs=["q1"],
        dynamics={"q1": "v1", "v1": "-(MgL/Il)*sin(q1) - (ks/Il)*(q1 - q2)",
                  "q2": "v2", "v2": "(ks/Jm)*(q1 - q2) + u/Jm"},
        nominal=FJ)


def test_flexible_joint():
    an = strict_analyze(flexible_joint())
    q1, v1, q2, v2 = real("q1 v1 q2 v2")
    mgl, il, jm, ks = real("MgL Il Jm ks")
    a_hand = ((mgl / il) * sp.sin(q1) * v1 ** 2
              - ((mgl / il) * sp.cos(q1) + ks / il) * (-(mgl / il) * sp.sin(q1) - (ks / il) * (q1 - q2))
              + (ks / il) * (ks / jm) * (q1 - q2))
    assert an.relative_degree == (4,)
    assert sp.simplify(an.b_symbolic.inline()[0] - ks / (il * jm)) == 0
    assert sp.simplify(an.a_symbolic.inline()[0] - a_hand) == 0
    # intermediate derivatives
    chain = an.lie[0].inline()
    assert sp.simplify(chain[2] - (-(mgl / il) * sp.sin(q1) - (ks / il) * (q1 - q2))) == 0
    assert sp.simplify(chain[3] - (-(mgl / il) * sp.cos(q1) * v1 - (ks / il) * (v1 - v2))) == 0
    # nominal numbers
    nom = {mgl: FJ["MgL"], il: FJ["Il"], jm: FJ["Jm"], ks: FJ["ks"]}
    assert_same(an.a.inline()[0], a_hand.xreplace(nom), (q1, v1, q2, v2), scale=1.5, rtol=1e-9)
    assert float(an.b.inline()[0]) == pytest.approx(31.0 / (0.03 * 0.004), rel=1e-12)
    assert an.zero_dynamics.dimension == 0


def test_flexible_joint_a_bar():
    an = strict_analyze(flexible_joint())
    mgl, il, jm, ks = FJ["MgL"], FJ["Il"], FJ["Jm"], FJ["ks"]
    want = (-mgl * ks / (il * jm), 0.0, -(mgl / il + ks / il + ks / jm), 0.0)
    got = an.ude_form.a_bar[0]
    assert len(got) == 4
    for g, w in zip(got, want):
        assert g == pytest.approx(w, rel=1e-9, abs=1e-6)


# ======================================================================== MIMO
# x1' = x2, x2' = -a1 x1 + x2 x3 + (2 + cos x1) u1 + c u2, x3' = -x3 + u1 + (1 + x1^2) u2,
# y1 = x1, y2 = x3.
# y1' = x2 (no u), y1'' = -a1 x1 + x2 x3 + (2 + cos x1) u1 + c u2  -> lambda1 = 2
# y2' = -x3 + u1 + (1 + x1^2) u2                                -> lambda2 = 1
# B(x) = [[2 + cos x1, c], [1, 1 + x1^2]], det = (2 + cos x1)(1 + x1^2) - c,
# A(x) = [-a1 x1 + x2 x3, -x3]; at 0: B = [[3, c], [1, 1]].
def mimo():
    return make_plant(
        "mimo", states=["x1", "x2", "x3"], inputs=["u1", "u2"], outputs=["x1", "x3"],
        dynamics={"x1": "x2", "x2": "-a1*x1 + x2*x3 + (2 + cos(x1))*u1 + c*u2",
                  "x3": "-x3 + u1 + (1 + x1**2)*u2"},
        nominal={"a1": 2.0, "c": 0.5})


@pytest.fixture(scope="module")
def mimo_analysis():
    return strict_analyze(mimo())


def test_mimo_relative_degree_and_B(mimo_analysis):
    an = mimo_analysis
    x1, x2, x3 = real("x1 x2 x3")
    a1, c = real("a1 c")
    assert an.relative_degree == (2, 1)
    B = sp.Matrix(2, 2, an.b_symbolic.inline())
    B_hand = sp.Matrix([[2 + sp.cos(x1), c], [1, 1 + x1 ** 2]])
    assert sp.simplify(B - B_hand) == sp.zeros(2, 2)
    a = an.a_symbolic.inline()
    assert sp.simplify(a[0] - (-a1 * x1 + x2 * x3)) == 0
    assert sp.simplify(a[1] + x3) == 0
    # the determinant of the nominal B
    Bn = sp.Matrix(2, 2, an.b.inline())
    det_hand = (2 + sp.cos(x1)) * (1 + x1 ** 2) - 0.5
    assert_same(Bn.det(), det_hand, (x1,), scale=3.0)
    assert np.allclose(an.b_at_operating_point, [[3.0, 0.5], [1.0, 1.0]], rtol=1e-14, atol=0)
    assert an.defined_at_operating_point is True
    assert an.zero_dynamics.dimension == 0


def test_mimo_to_dict_is_json(mimo_analysis):
    d = json.loads(json.dumps(mimo_analysis.to_dict(), allow_nan=False))
    assert d["relative_degree"] == [2, 1]
    assert [o["name"] for o in d["outputs"]] == ["x1", "x3"]
    assert len(d["b"]) == 2 and all(len(row) == 2 for row in d["b"])
    assert d["b"][0][1] == "c" and d["b"][1][0] == "1"
    assert d["ude_form"]["b0"] == [[3.0, 0.0], [0.0, 1.0]]
    assert len(d["ude_form"]["a_bar"]) == 2 and len(d["ude_form"]["d"]) == 2


def test_mimo_a_bar_and_b0_diagonal(mimo_analysis):
    an = mimo_analysis
    assert an.ude_form.b0_choice == "nominal"
    # eq. 45: B0 is the diagonal of B(x0)
    assert np.allclose(an.ude_form.b0, [[3.0, 0.0], [0.0, 1.0]])
    assert an.ude_form.a_bar[0] == pytest.approx((-2.0, 0.0))
    assert an.ude_form.a_bar[1] == pytest.approx((-1.0,))


def test_mimo_d_with_diagonal_b0(mimo_analysis):
    # d1 = A1 - (-a1 x1) + (2 + cos x1 - 3) u1 + (c - 0) u2 = x2 x3 + (cos x1 - 1) u1 + 0.5 u2
    # d2 = A2 - (-x3) + (1 - 0) u1 + (1 + x1^2 - 1) u2 = u1 + x1^2 u2
    an = mimo_analysis
    x1, x2, x3, u1, u2 = real("x1 x2 x3 u1 u2")
    d = an.ude_form.d.inline()
    assert_same(d[0], x2 * x3 + (sp.cos(x1) - 1) * u1 + 0.5 * u2, (x1, x2, x3, u1, u2), scale=2.0)
    assert_same(d[1], u1 + x1 ** 2 * u2, (x1, x2, x3, u1, u2), scale=2.0)


def test_mimo_b0_full_and_given():
    plant = mimo()
    full = strict_analyze(plant, b0="nominal_full")
    assert full.ude_form.b0_choice == "nominal_full"
    assert np.allclose(full.ude_form.b0, [[3.0, 0.5], [1.0, 1.0]])
    x1, x2, x3, u1, u2 = real("x1 x2 x3 u1 u2")
    # with the full B(x0): d2 = u1 - 1 u1 + (1 + x1^2 - 1) u2 = x1^2 u2
    assert_same(full.ude_form.d.inline()[1], x1 ** 2 * u2, (x1, x2, x3, u1, u2), scale=2.0)
    diag = strict_analyze(plant, b0=[2.0, 4.0])
    assert diag.ude_form.b0_choice == "given"
    assert np.allclose(diag.ude_form.b0, [[2.0, 0.0], [0.0, 4.0]])
    mat = strict_analyze(plant, b0=[[3.0, 0.5], [1.0, 2.0]])
    assert np.allclose(mat.ude_form.b0, [[3.0, 0.5], [1.0, 2.0]])
    given = strict_analyze(plant, known_linear=[[1.0, 2.0], [3.0]])
    assert given.ude_form.a_bar == ((1.0, 2.0), (3.0,))


@pytest.mark.parametrize("b0, pattern", [
    (2.0, r"b0 must be 2 x 2"),
    ([1.0, 2.0, 3.0], r"3 entries for 2 outputs"),
    ([[1.0, 2.0]], r"b0 must be 2 x 2"),
    ("diagonal", r"b0 'diagonal' is not valid"),
    ([1.0, float("nan")], r"finite"),
])
def test_mimo_b0_invalid(b0, pattern):
    with pytest.raises(AnalysisError, match=pattern):
        quiet_analyze(mimo(), b0=b0)


@pytest.mark.parametrize("known_linear, pattern", [
    ([[1.0, 2.0]], r"1 rows for 2 outputs"),
    ([[1.0], [3.0]], r"row 1 has 1 coefficients; output 1 has relative degree 2"),
    ([[1.0, 2.0], [3.0, 4.0]], r"row 2 has 2 coefficients"),
])
def test_mimo_known_linear_invalid(known_linear, pattern):
    with pytest.raises(AnalysisError, match=pattern):
        quiet_analyze(mimo(), known_linear=known_linear)


def test_mimo_singular_everywhere_has_no_vector_relative_degree():
    # x1' = u1 + u2, x2' = x1 (u1 + u2): B = [[1, 1], [x1, x1]], det = 0 for all x
    plant = make_plant("sing", states=["x1", "x2"], inputs=["u1", "u2"], outputs=["x1", "x2"],
                       dynamics={"x1": "u1 + u2", "x2": "x1*(u1 + u2)"})
    with pytest.raises(RelativeDegreeError, match="singular for all x"):
        analyze(plant)



def test_mimo_rank_one_b_with_inexact_coefficients_is_singular_everywhere():
    # both outputs see u1 + 0.3 u2: rows (1, 0.3)/m and (1, 0.3)/J are proportional, so
    # det B = 0 exactly; in floating point it is rounding noise (0.5*3 - 0.15*10 ~ 2e-16)
    plant = make_plant("cartspin", states=["p", "v", "w"], inputs=["u1", "u2"], outputs=["p", "w"],
                       dynamics={"p": "v", "v": "(u1 + 0.3*u2 - k*p)/m",
                                 "w": "(u1 + 0.3*u2 - bw*w)/J"},
                       nominal={"m": 2.0, "J": 0.1, "k": 4.0, "bw": 0.2},
                       operating_point={"p": 0.0, "v": 0.0, "w": 0.0})
    with pytest.raises(RelativeDegreeError, match=r"singular for all x.*rank 1 < 2"):
        analyze(plant)


def test_mimo_badly_scaled_b_is_not_singular():
    # B = [[1e-4, 2e-4], [3e5, 1e5]]: det = 10 - 60 = -50, entries apart by 1e9; the
    # equilibrated matrix [[0.5, 1], [1, 1/3]] is well conditioned
    plant = make_plant("scaled", states=["x1", "x2"], inputs=["u1", "u2"], outputs=["x1", "x2"],
                       dynamics={"x1": "-x1 + 1e-4*u1 + 2e-4*u2", "x2": "-x2 + 3e5*u1 + 1e5*u2"})
    an = quiet_analyze(plant)
    assert an.defined_at_operating_point
    assert np.linalg.det(np.array(an.b_at_operating_point)) == pytest.approx(-50.0)


def test_b_zero_at_the_operating_point_with_internal_dynamics_is_named():
    # ball on a torque-driven beam: the third derivative of r is Bc (2 r w w' + ...), so
    # b(x) = 2 Bc r w / J, zero at every equilibrium (w = 0); with 4 states and lambda = 3
    # there is an internal state, whose coordinates need b(x0) != 0
    plant = make_plant("ballbeam", states=["r", "v", "th", "w"], inputs=["u"], outputs=["r"],
                       dynamics={"r": "v", "v": "Bc*(r*w**2 - g*sin(th))", "th": "w", "w": "u/J"},
                       nominal={"Bc": 0.714, "g": 9.81, "J": 0.02},
                       operating_point={"r": 0.2, "v": 0.0, "th": 0.0, "w": 0.0})
    with pytest.raises(RelativeDegreeError, match=r"relative degree \[3\] holds generically "
                                                  r"but not at the operating point: b\(x0\) = 0"):
        analyze(plant)


def test_mimo_b_singular_at_the_operating_point_only():
    # B = diag(1, cos(th)): singular at th = pi/2 only (det 6e-17 there, O(1) nearby);
    # equilibrated alone, B(x0)'s second row would scale back up to 1
    plant = make_plant("cart", states=["p", "v", "th", "w"], inputs=["u1", "u2"], outputs=["p", "th"],
                       dynamics={"p": "v", "v": "u1", "th": "w", "w": "cos(th)*u2 - 0.1*w"},
                       operating_point={"p": 0.0, "v": 0.0, "th": math.pi / 2, "w": 0.0})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        an = analyze(plant)
    texts = [str(w.message) for w in caught]
    assert any("holds generically but not at the operating point" in t for t in texts), texts
    assert any("B0 is singular" in t for t in texts), texts
    assert not an.defined_at_operating_point
    assert abs(an.b_at_operating_point[1][1]) < 1e-15


def test_b_not_finite_at_some_points_near_the_operating_point():
    # a conical tank: b(h1) = 1/(1 + 2 sqrt(h1)) is NaN for h1 < 0, which the random points
    # around h1 = 0.3 reach; b(x0) = 1/(1 + 2 sqrt(0.3)) = 0.4772 is far from zero
    h10 = 0.3
    h20 = (0.5 * math.sqrt(h10) / 0.4) ** 2
    plant = make_plant("tanks", states=["h1", "h2"], inputs=["q"], outputs=["h1"],
                       dynamics={"h1": "(q - 0.5*sqrt(h1))/(1 + 2*sqrt(h1))",
                                 "h2": "0.5*sqrt(h1) - 0.4*sqrt(h2)"},
                       operating_point={"h1": h10, "h2": h20})
    an = quiet_analyze(plant)
    assert an.defined_at_operating_point
    assert an.b_at_operating_point[0][0] == pytest.approx(1 / (1 + 2 * math.sqrt(h10)), rel=1e-12)

# ================================================================ zero dynamics
# x1' = x2 + u, x2' = x1 + 2 x2 - u + x1^2, y = x1: lambda = 1 < n = 2.
# y = 0 => x1 = 0, u = -x2, x2' = 2 x2 + x2 = 3 x2: zero dynamics unstable.
# Linearisation: G(s) = (s - 3)/(s^2 - 2 s - 1), no cancellation: transmission zero +3.
def nmp():
    return make_plant("nmp", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                      dynamics={"x1": "x2 + u", "x2": "x1 + 2*x2 - u + x1**2"})


def test_non_minimum_phase_zero_dynamics():
    with pytest.warns(UdeDesignWarning, match="not minimum phase"):
        an = analyze(nmp())
    x1, x2 = real("x1 x2")
    assert an.relative_degree == (1,)
    assert sp.simplify(an.a.inline()[0] - x2) == 0
    assert sp.simplify(an.b.inline()[0] - 1) == 0
    zd = an.zero_dynamics
    assert zd.dimension == 1
    assert zd.minimum_phase is False
    assert len(zd.zeros) == 1
    assert zd.zeros[0] == pytest.approx(3.0 + 0j, abs=1e-9)
    assert any("not minimum phase" in w for w in an.warnings)
    assert "3" in " ".join(an.warnings)
    # eta is orthogonal to g(x0) = (1, -1): eta = x1 + x2, so x2 = eta - xi and
    # the slope of a = x2 in xi (eta held) is -1
    assert an.ude_form.a_bar[0] == pytest.approx((-1.0,))


# x1' = x2 + u, x2' = -3 x1 - 2 x2 - u + x1^2, y = x1:
# y = 0 => u = -x2, x2' = -2 x2 + x2 = -x2: stable; G(s) = (s + 1)/(s^2 + 2 s + 3).
def test_minimum_phase_zero_dynamics():
    plant = make_plant("mp", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                       dynamics={"x1": "x2 + u", "x2": "-3*x1 - 2*x2 - u + x1**2"})
    an = strict_analyze(plant)  # no warning
    zd = an.zero_dynamics
    assert zd.dimension == 1
    assert zd.minimum_phase is True
    assert zd.zeros[0] == pytest.approx(-1.0 + 0j, abs=1e-9)
    assert an.warnings == ()


# x1' = x2 + u, x2' = -3 x1 - x2 - u: y = 0 => x2' = -x2 + x2 = 0; zero at s = 0.
def test_zero_on_imaginary_axis_is_undecided():
    plant = make_plant("marg", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                       dynamics={"x1": "x2 + u", "x2": "-3*x1 - x2 - u"})
    an = strict_analyze(plant)
    assert an.zero_dynamics.dimension == 1
    assert an.zero_dynamics.minimum_phase is None
    assert an.zero_dynamics.zeros[0] == pytest.approx(0.0, abs=1e-9)


# Three states, lambda = 2, one internal state:
# x1' = x2, x2' = -x1 + x3 + u, x3' = -x3 + x1, y = x1.
# y = 0 => x1 = x2 = 0, x3' = -x3: zero at -1.
# Linearisation: X3 = X1/(s + 1), G(s) = (s + 1)/(s^3 + s^2 + s), no cancellation.
def test_internal_dynamics_of_higher_relative_degree():
    plant = make_plant("mp3", states=["x1", "x2", "x3"], inputs=["u"], outputs=["x1"],
                       dynamics={"x1": "x2", "x2": "-x1 + x3 + u", "x3": "-x3 + x1"})
    an = strict_analyze(plant)
    assert an.relative_degree == (2,)
    assert an.zero_dynamics.dimension == 1
    assert an.zero_dynamics.minimum_phase is True
    assert an.zero_dynamics.zeros[0] == pytest.approx(-1.0, abs=1e-9)


# ======================================== relative degree not at the operating point
# x1' = x2, x2' = -x1 + x1 u, y = x1: lambda = 2 with b(x) = x1, zero at x1 = 0.
def b_vanishing(op=0.0):
    return make_plant("bzero", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                      dynamics={"x1": "x2", "x2": "-x1 + x1*u"}, operating_point={"x1": op})


def test_relative_degree_not_defined_at_operating_point(monkeypatch):
    # generous solver time so that a loaded machine cannot make this flaky
    monkeypatch.setattr("ude_design.model.analysis.SOLVE_TIME_LIMIT", 30.0)
    with pytest.warns(UdeDesignWarning) as record:
        an = analyze(b_vanishing())
    texts = [str(w.message) for w in record]
    assert any("not at the operating point" in t for t in texts)
    assert any("B0 is singular" in t for t in texts)  # b0 = b(x0) = 0
    x1 = real("x1")
    assert an.relative_degree == (2,)
    assert sp.simplify(an.b.inline()[0] - x1) == 0
    assert an.defined_at_operating_point is False
    assert an.b_at_operating_point == ((0.0,),)
    assert any("not at the operating point" in w for w in an.warnings)
    assert an.b_zero_set.solved is True
    assert "x1 = 0" in an.b_zero_set.solutions


def test_relative_degree_defined_elsewhere():
    an = strict_analyze(b_vanishing(op=1.0), b0="nominal")
    assert an.defined_at_operating_point is True
    assert an.b_at_operating_point == ((1.0,),)


# ================================================================ no relative degree
def test_relative_degree_does_not_exist():
    # x1' = -x1, x2' = u, y = x1: every derivative of y is a multiple of x1
    plant = make_plant("nord", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                       dynamics={"x1": "-x1", "x2": "u"})
    with pytest.raises(RelativeDegreeError) as info:
        analyze(plant)
    message = str(info.value)
    assert "'x1'" in message
    assert "no relative degree" in message
    assert "never reaches" in message
    assert isinstance(info.value, AnalysisError) and isinstance(info.value, UdeDesignError)


def test_hidden_zero_is_recognised():
    # L_g y = sin^2 + cos^2 - 1 = 0 identically (not structurally): lambda = 2
    plant = make_plant("hidden", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                       dynamics={"x1": "x2 + (sin(x1)**2 + cos(x1)**2 - 1)*u", "x2": "-x1 + u"})
    an = strict_analyze(plant)
    assert an.relative_degree == (2,)


def test_parameter_zero_nominal_removes_input_path():
    # x1' = x2 + e u with nominal e = 0: the designer's model has lambda = 2, no note
    plant = make_plant("lowrd", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                       dynamics={"x1": "x2 + e*u", "x2": "-x1 + u"}, nominal={"e": 0.0})
    an = strict_analyze(plant)
    assert an.relative_degree == (2,)
    assert an.notes == ()


@pytest.mark.parametrize("true_e", [0.1, "0.1*(1 + sin(t))"])
def test_real_plant_with_lower_relative_degree_warns(true_e):
    # the real plant's e != 0 gives it relative degree 1: warned for constant and
    # time-varying true values alike
    plant = make_plant("lowrd", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                       dynamics={"x1": "x2 + e*u", "x2": "-x1 + u"}, nominal={"e": 0.0},
                       true={"e": true_e})
    with pytest.warns(UdeDesignWarning, match="lower relative degree"):
        an = analyze(plant)
    assert an.relative_degree == (2,)
    assert any("lower relative degree" in w and "'x1'" in w for w in an.warnings)


# =============================================================== time-varying d
# x1' = c x2, x2' = -x1 + u, y = x1; nominal c = 1, true c(t) = 1 + 0.5 sin t.
# Nominal: a = -x1, b = 1, a_bar = [-1, 0], b0 = 1.
# Real plant: y' = c x2, y'' = c' x2 + c (-x1 + u) with c' = 0.5 cos t, so
# d = y'' - a_bar [y, y'] - b0 u = 0.5 cos t x2 - c x1 + x1 + (c - 1) u.
def test_time_varying_lie_derivatives_include_time_derivative():
    plant = make_plant("tv", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                       dynamics={"x1": "c*x2", "x2": "-x1 + u"},
                       nominal={"c": 1.0}, true={"c": "1 + 0.5*sin(t)"})
    an = strict_analyze(plant)
    x1, x2, u = real("x1 x2 u")
    t = TIME
    c = 1 + sp.Rational(1, 2) * sp.sin(t)
    assert an.ude_form.a_bar[0] == pytest.approx((-1.0, 0.0))
    assert an.ude_form.b0 == ((1.0,),)
    d_hand = sp.Rational(1, 2) * sp.cos(t) * x2 - c * x1 + x1 + (c - 1) * u
    assert_same(an.ude_form.d.inline()[0], d_hand, (x1, x2, u, t), points=20, scale=3.0)
    # the real plant's output derivative
    assert_same(an.xi_true.inline()[1], c * x2, (x1, x2, t), scale=3.0)


def test_explicit_time_in_dynamics_is_frozen_in_the_nominal_model():
    # x1' = x2, x2' = -x1 + sin(t) + u: nominal a = -x1 (t = 0), d carries sin(t)
    plant = make_plant("forced", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                       dynamics={"x1": "x2", "x2": "-x1 + sin(t) + u"})
    an = strict_analyze(plant)
    x1, x2, u = real("x1 x2 u")
    assert_same(an.a.inline()[0], -x1, (x1, x2), simplify=True)
    assert_same(an.ude_form.d.inline()[0], sp.sin(TIME), (x1, x2, u, TIME), scale=3.0)


# ==================================================================== options
@pytest.mark.parametrize("kwargs, pattern", [
    (dict(known_linear="bogus"), r"known_linear 'bogus' is not valid"),
    (dict(known_linear=[1.0]), r"row 1 has 1 coefficients; output 1 has relative degree 2"),
    (dict(known_linear=[1.0, 2.0, 3.0]), r"row 1 has 3 coefficients"),
    (dict(known_linear=["a", "b"]), r"must be numbers"),
    (dict(known_linear=[1.0, float("inf")]), r"finite"),
    (dict(known_linear=[[1.0, 2.0], [3.0, 4.0]]), r"2 rows for 1 outputs"),
    (dict(b0="bogus"), r"b0 'bogus' is not valid"),
    (dict(b0=[1.0, 2.0]), r"2 entries for 1 outputs"),
    (dict(b0=float("nan")), r"finite"),
    (dict(b0=[[1.0, 2.0], [3.0, 4.0]]), r"b0 must be 1 x 1"),
])
def test_invalid_options(kwargs, pattern):
    with pytest.raises(AnalysisError, match=pattern):
        quiet_analyze(pendulum(), **kwargs)


def test_zero_b0_is_a_warning_not_an_error():
    with pytest.warns(UdeDesignWarning, match="B0 is singular"):
        an = analyze(pendulum(), b0=0.0)
    assert an.ude_form.b0 == ((0.0,),)


def test_b0_as_list_for_siso():
    an = strict_analyze(pendulum(), b0=[1.5])
    assert an.ude_form.b0 == ((1.5,),)
    # d = a_true - a_bar xi + (b - b0) u with a_bar = [-g/l, -k], b = 2
    th, w, u = real("th w u")
    d_hand = (-(9.81 / 0.5) * sp.sin(th) - 0.1 * w) - (-(9.81 / 0.5) * th - 0.1 * w) + (2.0 - 1.5) * u
    assert_same(an.ude_form.d.inline()[0], d_hand, (th, w, u), scale=2.0)


# ================================================================ chain plant
# x_i' = x_{i+1} + sin(x_i) x_{i+1}^2 (i < n), x_n' = -x1 x_n + (1 + x1^2) u, y = x1.
# h_1 = x1 and h_{k+1} = L_f h_k depends on x1..x_{k+1} only, with
# dh_{k+1}/dx_{k+1} = dh_k/dx_k * (1 + 2 sin(x_k) x_{k+1}) (only f_k contains x_{k+1}).
# g = (0, ..., 0, 1 + x1^2), so L_g h_k = 0 for k < n and
# b = L_g h_n = (1 + x1^2) prod_{i<n} (1 + 2 sin(x_i) x_{i+1}); lambda = n.
def chain_plant(n):
    states = [f"x{i}" for i in range(1, n + 1)]
    dyn = {f"x{i}": f"x{i + 1} + sin(x{i})*x{i + 1}**2" for i in range(1, n)}
    dyn[f"x{n}"] = f"-x1*x{n} + (1 + x1**2)*u"
    return make_plant(f"chain{n}", states=states, inputs=["u"], outputs=["x1"], dynamics=dyn)


def test_chain_plant_n4():
    n = 4
    an = strict_analyze(chain_plant(n))
    xs = real(" ".join(f"x{i}" for i in range(1, n + 1)))
    assert an.relative_degree == (n,)
    b_hand = (1 + xs[0] ** 2) * sp.Mul(*(1 + 2 * sp.sin(xs[i]) * xs[i + 1] for i in range(n - 1)))
    assert_same(an.b.inline()[0], b_hand, xs, points=20, scale=1.5)
    # a = L_f^n x1 by plain differentiation of the written-out f
    f = [xs[i + 1] + sp.sin(xs[i]) * xs[i + 1] ** 2 for i in range(n - 1)] + [-xs[0] * xs[n - 1]]
    h = xs[0]
    for _ in range(n):
        h = sum(sp.diff(h, xi) * fi for xi, fi in zip(xs, f))
    assert_same(an.a.inline()[0], h, xs, points=20, scale=1.5)


@pytest.mark.timeout(300)
@pytest.mark.timeout(60)
def test_zero_set_solver_time_limit_is_kept(monkeypatch):
    # a solver that never finishes (forked with the patch in place) and spins, as a
    # stuck sp.solve does: the analysis gives up once it has used SOLVE_TIME_LIMIT of
    # CPU time, says so, and does not wait for the solver (which would spin forever).
    # The hang guard (60 s) is below the wall-clock limit (120 s): a CPU limit that is
    # not honoured fails here instead of passing on the wall-clock guard
    def endless(*args, **kwargs):
        while True:
            pass

    monkeypatch.setattr("ude_design.model.analysis.sp.solve", endless)
    monkeypatch.setattr("ude_design.model.analysis.SOLVE_TIME_LIMIT", 0.5)
    with pytest.warns(UdeDesignWarning):
        an = analyze(b_vanishing())
    assert an.b_zero_set.solved is False
    assert "not solved within 0.5 s" in an.b_zero_set.note


def test_zero_set_solver_that_uses_no_cpu_is_stopped_by_the_wall_limit(monkeypatch):
    # a solver that waits without using CPU time (it would never reach the CPU limit):
    # the wall-clock guard _SOLVE_WALL_LIMIT stops it (lowered here from 120 s to 1 s)
    import time

    def sleeping(*args, **kwargs):
        time.sleep(3600)

    monkeypatch.setattr("ude_design.model.analysis.sp.solve", sleeping)
    monkeypatch.setattr("ude_design.model.analysis.SOLVE_TIME_LIMIT", 0.5)
    monkeypatch.setattr("ude_design.model.analysis._SOLVE_WALL_LIMIT", 1.0)
    with pytest.warns(UdeDesignWarning):
        an = analyze(b_vanishing())
    assert an.b_zero_set.solved is False
    assert "not solved within 0.5 s" in an.b_zero_set.note


def test_no_negative_zero_in_b_at_the_operating_point():
    # B(x) = [[1, -x1], [0, 1]] at x1 = 0: the entry -x1 is -0.0 in floating point,
    # printed "-0.0" in the analysis, the header and the manifest unless normalised
    p = make_plant("negzero", states=["x1", "x2"], inputs=["u1", "u2"], outputs=["x1", "x2"],
                   dynamics={"x1": "u1 - x1*u2", "x2": "u2"})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        an = analyze(p)
    flat = [v for row in an.b_at_operating_point for v in row]
    assert flat == [1.0, 0.0, 0.0, 1.0]
    assert all(math.copysign(1.0, v) == 1.0 for v in flat)


def test_a_linearisation_that_is_not_finite_is_refused():
    # y'' = u + sqrt(th): d/dth sqrt(th) = 1/(2 sqrt(th)) is infinite at th = 0 (by hand),
    # so no a_bar exists there; it was printed as 0
    p = make_plant("sq", states=["th", "w"], inputs=["u"], outputs=["th"],
                   dynamics={"th": "w", "w": "u + sqrt(th)"})
    with pytest.raises(AnalysisError, match=r"not finite \(row 1, d/dth = inf\)"):
        analyze(p)
    # a little away from 0 it is 1/(2 sqrt(0.04)) = 2.5
    p2 = make_plant("sq", states=["th", "w"], inputs=["u"], outputs=["th"],
                    dynamics={"th": "w", "w": "u + sqrt(th) - 0.2"}, operating_point={"th": 0.04})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        an = analyze(p2)
    assert an.ude_form.a_bar[0][0] == pytest.approx(2.5, rel=1e-12)
