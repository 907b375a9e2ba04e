"""The bracket searches (design/scalar.py) and the least-cost matching
(design/assignment.py) against closed forms, every permutation, and SciPy's own
``brentq``, ``minimize_scalar`` and ``linear_sum_assignment`` as a second
implementation."""

import itertools
import math

import numpy as np
import pytest
from scipy.optimize import brentq, linear_sum_assignment, minimize_scalar

from ude_design.design.assignment import min_cost_assignment
from ude_design.design.scalar import brent_minimum, brent_root

# (f, a, b, the root in closed form)
ROOTS = [
    (lambda x: x * x - 2.0, 0.0, 2.0, math.sqrt(2.0)),
    (math.sin, 3.0, 4.0, math.pi),
    (lambda x: math.exp(x) - 1e5, 0.0, 20.0, math.log(1e5)),
    (lambda x: x ** 9 - 1e-3, 0.0, 1.0, 1e-3 ** (1 / 9)),
    (lambda x: math.tan(x) - 1.0, 0.0, 1.5, math.pi / 4),
    (lambda x: 1e-12 * (x - 7e6), 0.0, 1e8, 7e6),           # tiny values, a large root
    (lambda x: x - 3e-9, 1e-10, 1e-8, 3e-9),               # a root at the scale 1e-9
    (lambda x: math.atan(1e4 * (x - 0.123)), -5.0, 5.0, 0.123),   # nearly a step
]


@pytest.mark.parametrize("k", range(len(ROOTS)))
def test_brent_root_finds_the_closed_form_root(k):
    f, a, b, root = ROOTS[k]
    x = brent_root(f, a, b, xtol=1e-300, rtol=1e-12, maxiter=200)
    assert abs(x - root) <= 4e-12 * abs(root)
    ref = brentq(f, a, b, xtol=1e-300, rtol=1e-12, maxiter=200)
    assert abs(x - ref) <= 4e-12 * abs(root)


def test_brent_root_is_faster_than_bisection_on_a_smooth_function():
    calls = []
    brent_root(lambda x: (calls.append(x), x ** 3 - 2.0)[1], 0.0, 2.0, xtol=1e-300, rtol=1e-12)
    assert len(calls) < 20          # bisection needs log2(2 / 1e-12) = 41


def test_brent_root_ends_and_refusal():
    assert brent_root(lambda x: x - 1.0, 1.0, 2.0) == 1.0
    assert brent_root(lambda x: x - 2.0, 1.0, 2.0) == 2.0
    with pytest.raises(ValueError, match="do not differ in sign"):
        brent_root(lambda x: x * x + 1.0, -1.0, 1.0)


def test_brent_root_cubic_of_a_triple_root():
    # f = (x - 1)^3: the flattest case; the root is found to the bracket's tolerance
    x = brent_root(lambda x: (x - 1.0) ** 3, 0.0, 3.0, xtol=1e-300, rtol=1e-12, maxiter=200)
    assert abs(x - 1.0) <= 1e-11


# (f, lo, hi, the minimiser in closed form)
MINIMA = [
    (lambda x: (x - 0.3) ** 2, 0.0, 1.0, 0.3),
    (lambda x: -math.sin(x), 0.0, 3.0, math.pi / 2),
    (lambda x: -1.0 / ((x - 1.234) ** 2 + 1e-6), 0.0, 2.0, 1.234),   # a sharp resonance
    (lambda x: abs(x - 2.5), 0.0, 4.0, 2.5),                          # a kink
    (lambda x: math.cosh(x - 40.0), 0.0, 100.0, 40.0),
]


@pytest.mark.parametrize("k", range(len(MINIMA)))
def test_brent_minimum_finds_the_closed_form_minimum(k):
    f, lo, hi, xmin = MINIMA[k]
    x, fx = brent_minimum(f, lo, hi, xatol=1e-10)
    assert fx == f(x)
    # a smooth minimum is found to about sqrt(eps) |x| + xatol; the kink exactly so
    assert abs(x - xmin) <= 1e-7 * max(1.0, abs(xmin))
    ref = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-10})
    assert fx <= ref.fun + 1e-9 * max(1.0, abs(ref.fun))
    assert abs(x - ref.x) <= 1e-7 * max(1.0, abs(xmin))


def test_brent_minimum_at_an_end_and_with_nan():
    x, fx = brent_minimum(lambda x: x, 0.0, 1.0, xatol=1e-10)
    assert 0.0 <= x <= 1e-7 and fx == x
    # NaN counts as worse than any number: the search stays where f is defined
    x, fx = brent_minimum(lambda x: math.nan if x > 0.5 else (x - 0.2) ** 2, 0.0, 1.0,
                          xatol=1e-10)
    assert abs(x - 0.2) <= 1e-7


def _best_by_permutations(C):
    n, m = C.shape
    if n <= m:
        return min(sum(C[i, p[i]] for i in range(n)) for p in itertools.permutations(range(m), n))
    return _best_by_permutations(C.T)


def _check_matching(C, rows, cols):
    n, m = C.shape
    assert len(rows) == len(cols) == min(n, m)
    assert np.all(np.diff(rows) > 0)
    assert len(set(cols.tolist())) == len(cols)
    assert np.all((0 <= rows) & (rows < n)) and np.all((0 <= cols) & (cols < m))


@pytest.mark.parametrize("seed", range(40))
def test_min_cost_assignment_is_the_best_permutation(seed):
    rng = np.random.default_rng(seed)
    n, m = rng.integers(1, 7, size=2)
    C = rng.random((n, m)) if seed % 2 else rng.integers(0, 3, (n, m)).astype(float)  # ties
    rows, cols = min_cost_assignment(C)
    _check_matching(C, rows, cols)
    best = _best_by_permutations(C)
    assert abs(C[rows, cols].sum() - best) <= 1e-12 * max(1.0, best)


@pytest.mark.parametrize("shape", [(30, 30), (12, 40), (40, 12), (120, 120)])
def test_min_cost_assignment_agrees_with_scipy(shape):
    rng = np.random.default_rng(shape[0] * 1000 + shape[1])
    C = rng.standard_normal(shape) * 1e6
    rows, cols = min_cost_assignment(C)
    _check_matching(C, rows, cols)
    r2, c2 = linear_sum_assignment(C)
    assert abs(C[rows, cols].sum() - C[r2, c2].sum()) <= 1e-12 * np.abs(C).sum()


def test_min_cost_assignment_matches_eigenvalues_and_huge_costs():
    # the use: pairing two eigenvalue sets by distance; a 1e300 stand-in for infinity
    a = np.array([-1 + 2j, -1 - 2j, -5.0, -0.1])
    b = a[[2, 0, 3, 1]] * (1 + 1e-9)
    rows, cols = min_cost_assignment(np.abs(a[:, None] - b[None, :]))
    assert np.all(np.abs(a[rows] - b[cols]) < 1e-8)
    C = np.array([[1e300, 1.0], [2.0, 1e300]])
    rows, cols = min_cost_assignment(C)
    assert cols.tolist() == [1, 0]


def test_min_cost_assignment_refusals_and_empty():
    with pytest.raises(ValueError, match="2-D"):
        min_cost_assignment(np.zeros(3))
    with pytest.raises(ValueError, match="infeasible"):
        min_cost_assignment(np.array([[1.0, np.inf], [np.inf, np.inf]]))
    rows, cols = min_cost_assignment(np.zeros((0, 3)))
    assert rows.size == cols.size == 0


# ------------------------------------------------------------------ edges (review)
def test_brent_root_refuses_a_nan_end_and_stops_at_maxiter():
    with pytest.raises(ValueError, match="NaN"):
        brent_root(lambda x: math.nan if x == 0 else x + 1.0, 0.0, 1.0)
    # out of steps: the best point so far, inside the bracket, nearer than the ends
    calls = []
    x = brent_root(lambda x: (calls.append(x), math.atan(x - 0.3))[1], -1e6, 1e6,
                   xtol=1e-300, rtol=1e-15, maxiter=5)
    assert len(calls) == 5 + 2
    assert -1e6 < x < 1e6 and abs(math.atan(x - 0.3)) < math.atan(1e6)


def test_brent_minimum_moves_off_a_nan_start_and_keeps_maxiter():
    # the first point (0.382 of the way) is NaN; the minimum at 0.7 is found all the same
    x, fx = brent_minimum(lambda x: math.nan if x < 0.5 else (x - 0.7) ** 2, 0.0, 1.0,
                          xatol=1e-10)
    assert abs(x - 0.7) <= 1e-7 and fx == (x - 0.7) ** 2
    x, fx = brent_minimum(lambda x: math.nan, 0.0, 1.0)
    assert fx == math.inf
    for maxiter in (2, 3, 10):
        calls = []
        brent_minimum(lambda x: (calls.append(x), (x - 0.123) ** 2)[1], 0.0, 1.0,
                      xatol=1e-14, maxiter=maxiter)
        ref = minimize_scalar(lambda x: (x - 0.123) ** 2, bounds=(0.0, 1.0), method="bounded",
                              options={"xatol": 1e-14, "maxiter": maxiter})
        assert len(calls) == ref.nfev <= max(maxiter, 2)


@pytest.mark.parametrize("seed", range(20))
def test_min_cost_assignment_reads_inf_as_a_forbidden_pair(seed):
    rng = np.random.default_rng(100 + seed)
    n, m = rng.integers(1, 7, size=2)
    C = rng.random((n, m))
    C[rng.random((n, m)) < 0.4] = np.inf
    try:
        r2, c2 = linear_sum_assignment(C)
    except ValueError:
        with pytest.raises(ValueError, match="infeasible"):
            min_cost_assignment(C)
        return
    rows, cols = min_cost_assignment(C)
    _check_matching(C, rows, cols)
    assert np.all(np.isfinite(C[rows, cols]))
    assert abs(C[rows, cols].sum() - C[r2, c2].sum()) <= 1e-12 * max(1.0, C[r2, c2].sum())


def test_min_cost_assignment_refuses_nan_and_minus_inf():
    for bad in (np.nan, -np.inf):
        with pytest.raises(ValueError, match="NaN or -inf"):
            min_cost_assignment(np.array([[1.0, bad]]))


def test_placed_poles_far_from_a_requested_zero_are_a_design_error():
    # the shift relative to a requested pole at 0 is infinite: refused by the limit, not a
    # traceback from the matching
    import warnings
    from ude_design.design import limits
    from ude_design.errors import DesignError
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for req, placed in (([0.0, -1.0], [0.0, -2e8]), ([0.0, 0.0], [-2e8, -3e8])):
            with pytest.raises(DesignError, match="beyond what double precision holds"):
                limits.check_placed_poles(req, np.poly(placed), [1.0, 2.0], "[design].outer")
