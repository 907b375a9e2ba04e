"""The design stage's numeric limits (ude_design.design.limits) and the exact gains at size.

Reference values: the observer gains are re-derived by SymPy's Berkowitz determinant
and a linear solve (the method the closed form replaced), the pole polynomials by
SymPy's expansion of the product; the conditioning numbers by mpmath roots at 60
digits of the same polynomials rounded to double.

These are the limits of the continuous design's gains (the emulated discretisations
run them): :func:`design` here designs a spec that states no ``discretization`` with
``euler`` (the default is ``exact``, whose gains are the sampled model's).
"""
from __future__ import annotations

import random
import warnings

import mpmath
import numpy as np
import pytest
import sympy as sp

from ude_design.design.gains import (MAX_POLE_MAGNITUDE, S, companion, observer_gains,
                                     poly_from_poles)
from ude_design.design.limits import (MAX_SAMPLE_GROWTH, POLE_SHIFT_LIMIT, check_placed_poles,
                                      check_time, observer_polynomial)
from ude_design.design.spec import DesignSpec
from ude_design.design.spec import design as _design
from ude_design.errors import DesignError
from ude_design.model.analysis import analyze
from ude_design.model.plant import make_plant


def design(an, spec=None):
    """``ude_design.design.spec.design`` of the continuous design (module docstring)."""
    from dataclasses import replace
    spec = spec if spec is not None else DesignSpec()
    if spec.discretization is None:
        spec = replace(spec, discretization="euler")
    return _design(an, spec)


def gains_by_berkowitz(a_bar, coeffs):
    """The previous method: solve det(sI - A_p + L C_p) = target for symbolic L."""
    lam = len(a_bar)
    betas = sp.symbols(f"b1:{lam + 1}")
    A = companion([sp.Rational(repr(float(v))) for v in a_bar])
    C = sp.zeros(1, lam)
    C[0, 0] = 1
    char = (S * sp.eye(lam) - A + sp.Matrix(betas) * C).det(method="berkowitz")
    got = sp.Poly(sp.expand(char), S).all_coeffs()
    sol = sp.solve([sp.expand(g - c) for g, c in zip(got[1:], coeffs[1:])], betas, dict=True)[0]
    return tuple(sol[b] for b in betas)


@pytest.mark.parametrize("lam", [1, 2, 3, 4, 6])
def test_observer_gains_equal_the_symbolic_solution(lam):
    rng = random.Random(lam)
    for _ in range(3):
        a_bar = [rng.choice([0.0, rng.uniform(-30, 30)]) for _ in range(lam)]
        poles = [complex(-rng.uniform(1, 80), 0) for _ in range(lam)]
        if lam >= 2:
            poles[0], poles[1] = complex(-5, 3), complex(-5, -3)
        coeffs = poly_from_poles(poles)
        assert observer_gains(a_bar, coeffs) == gains_by_berkowitz(a_bar, coeffs)


def test_poly_from_poles_equals_the_expanded_product():
    poles = [complex(-2, 1.5), complex(-2, -1.5), complex(-0.1, 0), complex(-7.25, 0)]
    rat = [sp.Rational(repr(p.real)) + sp.I * sp.Rational(repr(p.imag)) for p in poles]
    want = sp.Poly(sp.expand(sp.prod([S - r for r in rat])), S).all_coeffs()
    assert poly_from_poles(poles) == want


@pytest.mark.timeout(300)          # a hang guard only; benchmarks/design_size.py times it
def test_exact_gains_at_relative_degree_50():
    # the closed form: O(lambda^2) rational operations
    a_bar = [float(k % 7 - 3) for k in range(50)]
    coeffs = poly_from_poles([complex(-3.0 - k, 0) for k in range(50)])
    L = observer_gains(a_bar, coeffs)
    # the characteristic polynomial of the gains is the target, in exact arithmetic:
    # c_j = beta_j - a_(lam-j+1) - sum_(k<j) beta_k a_(lam-j+k+1) (inverse of the solve)
    lam, a = 50, [None] + [sp.Rational(repr(v)) for v in a_bar]
    for j in (1, 2, 25, 50):
        cj = L[j - 1] - a[lam - j + 1] - sum(L[k - 1] * a[lam - j + k + 1] for k in range(1, j))
        assert cj == coeffs[j]


# ------------------------------------------------------------------------ times
@pytest.mark.parametrize("value", [1e-300, 1e-9, 1e9, 1e300, 0.0, -1.0, float("nan"), float("inf"),
                                   True, "0.1", None])
def test_times_outside_the_range(value):
    with pytest.raises(DesignError, match="x"):
        check_time(value, "x")


def test_times_inside_the_range():
    assert check_time(1e-8, "x") == 1e-8 and check_time(1e8, "x") == 1e8


# ---------------------------------------------------------------- conditioning
def chain(n):
    xs = [f"x{i}" for i in range(1, n + 1)]
    dyn = {xs[i]: xs[i + 1] for i in range(n - 1)}
    dyn[xs[-1]] = "u"
    return make_plant(f"chain{n}", states=xs, inputs=["u"], outputs=["x1"], dynamics=dyn)


def placed_shift_mpmath(requested, coeffs_double):
    """Largest relative distance of the double-rounded polynomial's roots (60 digits)."""
    mpmath.mp.dps = 60
    c = [mpmath.mpf(float(v)) for v in coeffs_double]
    n = len(c) - 1
    M = mpmath.zeros(n, n)                 # companion matrix of the monic polynomial
    for i in range(1, n):
        M[i, i - 1] = 1
    for i in range(n):
        M[i, n - 1] = -c[n - i] / c[0]
    roots = [complex(r) for r in mpmath.eig(M, left=False, right=False)]
    return max(min(abs(r - q) / abs(q) for r in roots) for q in requested)


def test_conditioning_limit_of_the_default_chain_design():
    """The default chain design passes at relative degree 10 and is refused at 12."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d10 = design(analyze(chain(10)))
        an12 = analyze(chain(12))
        with pytest.raises(DesignError, match=r"beyond what double precision holds.*limit 10%"):
            design(an12)
    # an independent measure of the same thing at 10: the roots of the double-rounded
    # implemented polynomial, found at 60 digits, within the limit
    L = [float(v) for v in d10.L[0]]
    c = observer_polynomial(d10.analysis.ude_form.a_bar[0], L, d10.tau[0])
    assert placed_shift_mpmath(d10.observer_requested[0], c) < POLE_SHIFT_LIMIT


def test_distinct_poles_pass_where_repeated_ones_are_refused():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        an = analyze(chain(6))
        design(an, DesignSpec(outer={"poles": [-1, -2, -3, -4, -5, -6]},
                              observer={"poles": [-10, -11, -12, -13, -14, -15]}, ude={"tau": 0.1}))


def test_gains_that_round_away_their_poles_are_refused():
    """x'' = -k x + u with k = 1e21 and observer poles at -20: beta2 = 400 - 1e21, whose 400
    double precision cannot hold; the gains as held place a pole at 0."""
    plant = make_plant("stiff", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                       dynamics={"x1": "x2", "x2": "-k*x1 + u"}, nominal={"k": 1e21})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        an = analyze(plant)
        with pytest.raises(DesignError, match=r"\[design\].observer: the gains .*100%"):
            design(an, DesignSpec(outer={"poles": [-2, -3]}, observer={"poles": [-20, -20]},
                                  ude={"tau": 0.05}))
        design(an, DesignSpec(outer={"poles": [-2, -3]}, observer={"poles": [-1e5, -1e5]},
                              ude={"tau": 0.05}))



def test_poles_spread_beyond_double_are_named_as_a_spread():
    """Outer poles -1e-300 and -2: s^2 + 2 s + 2e-300, whose small root any double root
    finder places with an absolute error near 2 eps = 4e-16, 1e284 times the root: the
    cause is the spread (not fast poles), and the message says which pole is lost."""
    coeffs = np.array([1.0, 2.0, 2e-300])
    small = np.min(np.abs(np.roots(coeffs)))
    assert abs(small - 1e-300) / 1e-300 > POLE_SHIFT_LIMIT       # the independent fact
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        an = analyze(chain(2))
        with pytest.raises(DesignError, match=r"\[design\].outer: the poles span 2e\+300 in "
                                              r"magnitude \(pole -1e-300 beside 2\).*nearer the others"):
            design(an, DesignSpec(outer={"poles": [-1e-300, -2]}))
        # a spread double holds passes (s^2 + 2.000001 s + 2e-6: roots to 1e-10 relative)
        design(an, DesignSpec(outer={"poles": [-1e-6, -2]}))

def test_overflowing_gains_are_refused():
    with pytest.raises(DesignError, match="overflow double precision"):
        check_placed_poles([complex(-1e8, 0)] * 50, np.ones(51), [sp.Integer(10) ** 400] * 50, "w")


def test_huge_poles_refused():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        an = analyze(chain(2))
        with pytest.raises(DesignError, match="larger in magnitude than 1e"):
            design(an, DesignSpec(outer={"poles": [-2 * MAX_POLE_MAGNITUDE, -2]}))


# -------------------------------------------------------------------- sampling
def test_sample_time_limited_by_the_plants_growth():
    # x'' = a x + u, a = 4: a mode growing at 2 1/s; T = 20 s gives e^40 > e^36
    plant = make_plant("grow", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                       dynamics={"x1": "x2", "x2": "a*x1 + u"}, nominal={"a": 4.0})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        an = analyze(plant)
        design(an, DesignSpec(sample_time=MAX_SAMPLE_GROWTH / 2 * 0.99))
        with pytest.raises(DesignError, match=r"grows at 2 1/s.*below 18"):
            design(an, DesignSpec(sample_time=20.0))


# ------------------------------------------------------------- plant numbers
@pytest.mark.parametrize("nominal,match", [
    ({"a": 1e150, "b": 1.0}, r"entry of 1e\+150"),
    ({"a": -1.0, "b": 1e200}, r"entry of 1e\+200 \(B\)"),
])
def test_plant_numbers_out_of_range(nominal, match):
    plant = make_plant("big", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                       dynamics={"x1": "x2", "x2": "a*x1 + b*u"}, nominal=nominal)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        an = analyze(plant)
        with pytest.raises(DesignError, match=match):
            design(an)


def test_unstable_poles_need_allow_unstable():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        an = analyze(chain(2))
        with pytest.raises(DesignError, match="40, 40 are unstable poles.*allow_unstable"):
            design(an, DesignSpec(observer={"poles": [40, 40]}))
        with pytest.raises(DesignError, match="0 is a zero pole"):
            design(an, DesignSpec(outer={"poles": [0, -2]}))
        d = design(an, DesignSpec(outer={"poles": [0, -2]}, allow_unstable=True))
    assert any("allow_unstable" in w for w in d.warnings)
    with pytest.raises(DesignError, match="allow_unstable must be true or false"):
        DesignSpec.from_table({"allow_unstable": "yes"})
