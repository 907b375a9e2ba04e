"""The stacked sampled-loop evaluations behind the largest-stable-T scans
(``expm_scaled_each``, ``numeric_pair_each``, ``sampled_eigvals_each``) against a
point-by-point computation written here, and the chunked scan against a plain
sequential one."""

from __future__ import annotations

import math
import warnings
from math import factorial

import mpmath
import numpy as np
import pytest
import scipy.linalg

from ude_design.design.discretize import EMULATIONS, expm_scaled_each, numeric_pair_each
from ude_design.design.load import load_design
from ude_design.design.stability import (_SCAN_CHUNK, _loop_scaling, _max_stable_T, _per_decade,
                                         loop_rates, sampled_eigvals, sampled_eigvals_each)


def _mp_expm(M):
    with mpmath.workdps(60):
        return np.array(mpmath.expm(mpmath.matrix(M.tolist())).tolist(), dtype=float)


def test_expm_each_matches_60_digits_on_a_badly_scaled_matrix():
    # a charge-driven MEMS actuator in SI units: entries from 1e-9 to 1e19 (x, v, Q; input i)
    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [-1e9, -3.2e3, 2.4e19, 0.0],
                  [0.0, 0.0, 0.0, 1.0],
                  [0.0, 0.0, 0.0, 0.0]])
    ts = np.array([1e-7, 3e-7, 1e-6, 2.5e-6])
    E = expm_scaled_each(A, ts)
    assert E.shape == (4, 4, 4)
    for k, t in enumerate(ts):
        ref = _mp_expm(A * t)
        rows = np.maximum(np.max(np.abs(ref), axis=1), 1e-300)
        assert np.max(np.abs(E[k] - ref) / rows[:, None]) <= 1e-12, t


def test_expm_each_overflow_and_empty():
    A = np.array([[1.0, 2.0], [0.0, -3.0]])
    E = expm_scaled_each(A, [0.5, 1e308])
    assert np.allclose(E[0], scipy.linalg.expm(A * 0.5), rtol=1e-13, atol=0)
    assert np.all(np.isinf(E[1]))
    assert expm_scaled_each(np.zeros((0, 0)), [1.0, 2.0]).shape == (2, 0, 0)
    assert np.all(np.isinf(expm_scaled_each(np.array([[np.nan]]), [1.0])))


def _pair_here(A, T, method):
    n = A.shape[0]
    I = np.eye(n)
    if method == "euler":
        return I + T * A, T * I
    if method == "tustin":
        return np.linalg.solve(I - T * A / 2, I + T * A / 2), np.linalg.solve(I - T * A / 2, T * I)
    if method == "rk4":
        TA = T * A
        Ad = sum(np.linalg.matrix_power(TA, j) / factorial(j) for j in range(5))
        Bd = T * sum(np.linalg.matrix_power(TA, j) / factorial(j + 1) for j in range(4))
        return Ad, Bd
    E = scipy.linalg.expm(np.block([[A * T, I * T], [np.zeros((n, 2 * n))]]))
    return E[:n, :n], E[:n, n:]


@pytest.mark.parametrize("method", EMULATIONS)
def test_numeric_pair_each_is_the_pair_at_every_T(method):
    rng = np.random.default_rng(7)
    A = rng.standard_normal((4, 4)) * 3.0
    Ts = np.array([1e-4, 3e-3, 0.02, 0.1])
    Ad, Bd = numeric_pair_each(A, Ts, method)
    assert Ad.shape == Bd.shape == (4, 4, 4)
    for k, T in enumerate(Ts):
        ref_A, ref_B = _pair_here(A, T, method)
        assert np.allclose(Ad[k], ref_A, rtol=1e-11, atol=1e-13), T
        assert np.allclose(Bd[k], ref_B, rtol=1e-11, atol=1e-13 * T), T


CASES = [("wing-rock", {}, 0), ("srv02", {}, 0), ("examples/dc_motor.toml", {}, 0),
         ("examples/two_tanks.toml", {}, 0), ("wing-rock", {"computation_delay": 1}, 1),
         ("examples/maglev.toml", {"discretization": "tustin"}, 0)]


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"{c[0]}{c[1] or ''}")
def loop(request):
    name, overrides, delay = request.param
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, d, st = load_design(name, **overrides)
    return st.matrices["controller"], st.matrices["plant_ude_form"], delay, name


def _same_polynomial(z1, z2, rel: float = 1e-9) -> None:
    """The monic polynomials with roots ``z1`` and ``z2`` agree coefficient by coefficient
    to ``rel`` of their largest coefficient."""
    p1, p2 = np.poly(np.asarray(z1, complex)), np.poly(np.asarray(z2, complex))
    assert p1.shape == p2.shape
    assert np.max(np.abs(p1 - p2)) <= rel * max(np.max(np.abs(p1)), np.max(np.abs(p2)))


def test_stacked_eigenvalues_are_those_of_each_sample_time(loop):
    ctrl, plant, delay, _ = loop
    Ts = np.logspace(-5, -1, 9)
    for method in EMULATIONS:
        each = sampled_eigvals_each(ctrl, plant, Ts, method, delay)
        assert len(each) == len(Ts)
        for T, z in zip(Ts, each):
            one = sampled_eigvals(ctrl, plant, T, method, delay)
            # one loop matrix, two LAPACK calls: the same spectrum to rounding, compared
            # as characteristic polynomials (a repeated root splits by about sqrt(eps))
            _same_polynomial(z, one)


def _sequential_max_stable_T(ctrl, plant, method, delay):
    """The scan as it reads on paper: every grid point in turn, one loop at a time,
    then bisection in log T to 6 significant digits."""
    w_lo, w_hi = loop_rates(ctrl, plant)
    d = _loop_scaling(ctrl, plant, delay)

    def rho(T):
        z = sampled_eigvals(ctrl, plant, T, method, delay, scaling=d)
        return float(np.max(np.abs(z))) if z.size else 0.0
    grid = _per_decade(1e-4 / w_hi, 1e4 / w_lo, 20)
    prev = None
    for T in grid:
        if not rho(T) < 1.0 - 1e-12:
            break
        prev = T
    else:
        return float(grid[-1]), len(grid)
    if prev is None:
        return 0.0, 1
    lo, hi = prev, T
    while f"{lo:.6g}" != f"{hi:.6g}":
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if rho(mid) < 1.0 - 1e-12 else (lo, mid)
    return float(f"{lo:.6g}"), int(np.searchsorted(grid, T)) + 1


def test_chunked_scan_gives_the_sequential_answer(loop):
    ctrl, plant, delay, name = loop
    deep = False
    for method in EMULATIONS:
        ref, points = _sequential_max_stable_T(ctrl, plant, method, delay)
        got = _max_stable_T(ctrl, plant, method, True, delay=delay)
        assert got == ref, method
        deep |= points > _SCAN_CHUNK
    if name == "wing-rock":
        # its first unstable point lies past the first chunk: the chunks' seam is crossed
        assert deep


def test_a_loop_lapack_cannot_solve_is_nan_and_spares_the_others(loop, monkeypatch):
    ctrl, plant, delay, _ = loop
    Ts = np.array([1e-4, 2e-4, 3e-4])
    good = sampled_eigvals_each(ctrl, plant, Ts, "euler", delay)
    real = np.linalg.eigvals
    calls = []

    def eigvals(M):                   # LAPACK fails on the stack and on its second loop
        calls.append(np.ndim(M))
        if np.ndim(M) == 3 or len(calls) == 3:
            raise np.linalg.LinAlgError("Eigenvalues did not converge")
        return real(M)
    monkeypatch.setattr(np.linalg, "eigvals", eigvals)
    got = sampled_eigvals_each(ctrl, plant, Ts, "euler", delay)
    assert np.all(np.isnan(got[1]))
    for k in (0, 2):
        _same_polynomial(got[k], good[k])
    calls.clear()
    with pytest.raises(np.linalg.LinAlgError):       # one sample time: the error stays
        sampled_eigvals_each(ctrl, plant, Ts[:1], "euler", delay)


def test_a_singular_tustin_sample_time_is_inf_and_spares_the_others():
    # a controller mode at a = 20: I - T A / 2 is singular at T = 0.1
    A = np.array([[20.0, 0.0], [1.0, -3.0]])
    Ts = np.array([0.05, 0.1, 0.2])
    Ad, Bd = numeric_pair_each(A, Ts, "tustin")
    assert not np.isfinite(Ad[1]).any() and not np.isfinite(Bd[1]).any()
    for k in (0, 2):
        ref_A, ref_B = _pair_here(A, Ts[k], "tustin")
        assert np.allclose(Ad[k], ref_A, rtol=1e-12) and np.allclose(Bd[k], ref_B, rtol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):       # one sample time: the error stays
        numeric_pair_each(A, Ts[1:2], "tustin")
