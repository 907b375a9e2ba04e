"""Stability analyses (ude_design.design.stability) against independent constructions.

Every reference is built here from the paper's equations with plain numpy:

* eq. 36/37: ``det(sI - (A_p - B_p K_p)) det(sI - (A_p - L C_p)) (s + 1/tau)``;
* the loop as implemented: plant ``y^(lam) = a_bar ybar + b0 u`` (d exogenous, zero) or
  the true plant linearised by hand, closed with my own transcription of the
  observer (27), the UDE in integral form (eq. 39 with the sign of eq. 24:
  ``d_hat = (yhat_lam - xi)/tau``, ``xi' = a_bar yhat + b0 u + d_hat``) and the
  control (28), in my own coordinates ``(yhat, xi)``; for the observer-based
  structure its spectrum is also compared with the closed-form polynomial
  ``[outer] * (s det(sI - A_p + L C_p) + beta_lam/tau)`` of the notes;
* the sampled loop: plant by ZOH (``scipy.linalg.expm``), controller by each
  method's defining recursion applied to my controller;
* margins: the loop transfer written out by hand for ``iol``, Routh-Hurwitz gain
  limits, and frequency responses evaluated on my own grid.

The references are the continuous design's and its emulations', so a spec or plant
file that states no ``discretization`` is designed here with ``euler`` (the default is
``exact``, tested in tests/test_exact_discrete.py and tests/test_design.py).
"""
from __future__ import annotations

import itertools
import math
import warnings

import control
import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import brentq, linear_sum_assignment
from spectra import assert_same_eigs

from ude_design.errors import DesignError
from ude_design.model.analysis import UdeDesignWarning, analyze
from ude_design.design.spec import DesignSpec, design
from ude_design.pipeline import load_design
from ude_design.model.plant import make_plant
from ude_design.design.stability import (analyze_stability, discrete_closed_loop, paper_eq36_matrix,
                                  series_125, state_space)

C1, C2, C3, C4, C5, C6 = 5.0, -26.7, 0.765, -2.9, -2.5, 0.75      # eq. 54
A_WR = (C2, C3)
M_WR = (6.25, 4.0)                                                # t_s 2 s, zeta 0.8
L_WR = (200.765, 10126.885225)                                     # double pole at -100
OUTER_WR = [1.0, 4.0, 6.25]
METHODS = ("euler", "tustin", "zoh", "rk4")


# ============================================================ reference builders
def companion(a):
    lam = len(a)
    A = np.zeros((lam, lam))
    A[:-1, 1:] = np.eye(lam - 1)
    A[-1, :] = a
    return A


def ude_form_plant(a_bars, B0):
    """``ybar_i' = A_p,i ybar_i + e_lam (B0 u)_i``, measured ``y_i`` (eq. 26), d = 0."""
    lams = [len(a) for a in a_bars]
    n, m = sum(lams), len(lams)
    A, B, C = np.zeros((n, n)), np.zeros((n, m)), np.zeros((m, n))
    off = 0
    for i, a in enumerate(a_bars):
        lam = lams[i]
        A[off:off + lam, off:off + lam] = companion(a)
        B[off + lam - 1] = np.asarray(B0, float)[i]
        C[i, off] = 1.0
        off += lam
    return A, B, C


def observer_controller(a_bars, B0, m_gains, Ls, taus):
    """My observer-based IOL+UDEM, states ``(yhat_i, xi_i)`` per channel, reference 0.

    ``c' = Ac c + By y + Bu ua``, ``u = Kc c``.
    """
    m = len(a_bars)
    lams = [len(a) for a in a_bars]
    nc = sum(l + 1 for l in lams)
    Ac, By, Bu = np.zeros((nc, nc)), np.zeros((nc, m)), np.zeros((nc, m))
    W = np.zeros((m, nc))            # v - a_bar yhat - d_hat, per channel
    offs, off = [], 0
    for i in range(m):
        offs.append(off)
        off += lams[i] + 1
    dhat_rows = []
    for i, (a, mg, tau) in enumerate(zip(a_bars, m_gains, taus)):
        o, lam = offs[i], lams[i]
        D = np.zeros(nc)
        D[o + lam - 1], D[o + lam] = 1 / tau, -1 / tau          # d_hat = (yhat_lam - xi)/tau
        dhat_rows.append(D)
        W[i, o:o + lam] = -np.asarray(mg, float) - np.asarray(a, float)
        W[i] -= D
    B0 = np.asarray(B0, float)
    Kc = np.linalg.solve(B0, W)                                 # u = B0^-1 (v - a yhat - d_hat)
    for i, (a, L) in enumerate(zip(a_bars, Ls)):
        o, lam = offs[i], lams[i]
        for k in range(lam):
            Ac[o + k, o] -= L[k]                                # L (y - yhat_1)
            By[o + k, i] += L[k]
            if k < lam - 1:
                Ac[o + k, o + k + 1] += 1.0
        for row in (o + lam - 1, o + lam):                      # yhat_lam' and xi'
            Ac[row, o:o + lam] += np.asarray(a, float)
            Ac[row] += dhat_rows[i]
            Bu[row] += B0[i]
    return Ac, By, Bu, Kc


def measured_controller(a, b0, mg, tau):
    """My IOL+UDEM with measured ``ybar`` (eq. 24), one channel: state xi."""
    lam = len(a)
    D = np.zeros(lam)
    D[-1] = 1 / tau                      # d_hat = y_lam/tau - xi/tau
    Ac = np.array([[-1 / tau]])
    By = (np.asarray(a, float) + D).reshape(1, lam)
    Bu = np.array([[b0]])
    Kc = np.array([[1 / (tau * b0)]])
    Ky = ((-np.asarray(mg, float) - np.asarray(a, float) - D) / b0).reshape(1, lam)
    return Ac, By, Bu, Kc, Ky


def close(A, B, C, ctrl, Ky=None):
    Ac, By, Bu, Kc = ctrl[:4]
    Ky = np.zeros((B.shape[1], C.shape[0])) if Ky is None else Ky
    top = np.hstack([A + B @ Ky @ C, B @ Kc])
    bot = np.hstack([(By + Bu @ Ky) @ C, Ac + Bu @ Kc])
    return np.vstack([top, bot])


def eso_poly(a, L, tau):
    """Notes on eqs. 35-37: ``s det(sI - A_p + L C_p) + beta_lam/tau`` (order 1)."""
    Po = np.real(np.poly(companion(a) - np.outer(L, np.eye(len(a))[0])))
    return np.polyadd(np.polymul([1, 0], Po), [L[-1] / tau])


def assert_spectrum(eigs, coeffs, tol=1e-7):
    """Eigenvalues ``eigs`` are the roots of ``coeffs`` (compared as monic polynomials
    with s scaled by the largest root: well conditioned also for repeated roots)."""
    coeffs = np.asarray(coeffs, float) / coeffs[0]
    assert len(eigs) == len(coeffs) - 1
    R = max(1.0, float(np.max(np.abs(np.roots(coeffs)))))
    got = np.real(np.poly(np.asarray(eigs, complex) / R))
    want = coeffs / R ** np.arange(len(coeffs))
    assert np.max(np.abs(got - want)) < tol, (got, want)


def polymul(*ps):
    out = np.array([1.0])
    for p in ps:
        out = np.polymul(out, p)
    return out


def analysed(an, spec):
    if spec.discretization is None:          # the emulated design (module docstring)
        from dataclasses import replace
        spec = replace(spec, discretization="euler")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UdeDesignWarning)
        d = design(an, spec)
        return d, analyze_stability(d)


def quiet_load(name, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UdeDesignWarning)
        _, d, st = load_design(name, **{"discretization": _stated(name), **kw})
    return d, st


def _stated(name) -> str:
    """The plant file's own ``discretization``, ``euler`` where it states none (the
    emulated design, module docstring)."""
    from ude_design.model.plantfile import load_plant_file
    return (load_plant_file(name).design or {}).get("discretization", "euler")


def quiet_analyze(plant, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UdeDesignWarning)
        return analyze(plant, **kw)


# ---------- sampled loops, built here
def controller_step(Ac, T, method):
    """(Ad, Bd) of ``s_(k+1) = Ad s_k + Bd h_k`` for ``s' = Ac s + h`` with h held."""
    n = Ac.shape[0]
    I = np.eye(n)
    if method == "euler":
        return I + T * Ac, T * I
    if method == "tustin":              # s+ - s = T/2 (Ac s + h + Ac s+ + h)
        M = np.linalg.inv(I - T / 2 * Ac)
        return M @ (I + T / 2 * Ac), T * M
    if method == "rk4":                 # the classical four stages on basis vectors
        def step(s, h):
            k1 = Ac @ s + h
            k2 = Ac @ (s + T / 2 * k1) + h
            k3 = Ac @ (s + T / 2 * k2) + h
            k4 = Ac @ (s + T * k3) + h
            return s + T / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        Ad = np.column_stack([step(I[:, j], np.zeros(n)) for j in range(n)])
        Bd = np.column_stack([step(np.zeros(n), I[:, j]) for j in range(n)])
        return Ad, Bd
    assert method == "zoh"              # s+ = e^(Ac T) s + int_0^T e^(Ac t) dt h
    E = scipy.linalg.expm(np.block([[Ac * T, I * T], [np.zeros((n, 2 * n))]]))
    return E[:n, :n], E[:n, n:]


def my_discrete_loop(A, B, C, ctrl, T, method):
    Ac, By, Bu, Kc = ctrl
    n, nu = B.shape
    E = scipy.linalg.expm(np.block([[A * T, B * T], [np.zeros((nu, n + nu))]]))
    Phi, Gam = E[:n, :n], E[:n, n:]
    Ad, Bd = controller_step(Ac, T, method)
    return np.vstack([np.hstack([Phi, Gam @ Kc]),
                      np.hstack([Bd @ By @ C, Ad + Bd @ Bu @ Kc])])


def rho(M):
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def within_10_percent(cont, z, T):
    """Some one-to-one matching puts every ln(z)/T within 10 % of its continuous eigenvalue."""
    cont = np.asarray(cont, complex)
    back = np.log(np.asarray(z, complex)) / T
    rel = np.abs(cont[:, None] - back[None, :]) / np.abs(cont)[:, None]
    n = len(cont)
    if n <= 7:
        return any(all(rel[i, p[i]] <= 0.1 for i in range(n)) for p in itertools.permutations(range(n)))
    r, c = linear_sum_assignment(rel)
    return bool(np.all(rel[r, c] <= 0.1))


def clustered_match(cont, z, T):
    """The recommendation's rule, written out by brute force: some one-to-one matching in
    which every group of continuous eigenvalues (connected by gaps of at most 25 % of
    the larger magnitude) has its matched centroid within 10 % of its own, and each
    member within 0.1^(1/k) of the centroid's magnitude (k: the group's size)."""
    cont = np.asarray(cont, complex)
    back = np.log(np.asarray(z, complex)) / T
    n = len(cont)
    groups, seen = [], set()
    for i in range(n):
        if i in seen:
            continue
        todo, g = [i], []
        seen.add(i)
        while todo:
            a = todo.pop()
            g.append(a)
            for b in range(n):
                if b not in seen and abs(cont[a] - cont[b]) <= 0.25 * max(abs(cont[a]), abs(cont[b])):
                    seen.add(b)
                    todo.append(b)
        groups.append(g)

    def ok(perm):
        for g in groups:
            centre = cont[g].mean()
            got = back[[perm[i] for i in g]]
            if abs(got.mean() - centre) > 0.1 * abs(centre):
                return False
            if np.any(np.abs(got - cont[g]) > 0.1 ** (1 / len(g)) * abs(centre)):
                return False
        return True
    assert n <= 8
    return any(ok(p) for p in itertools.permutations(range(n)))


def next_125(T):
    k = math.floor(math.log10(T) + 1e-9)
    mant = round(T / 10 ** k)
    return {1: 2, 2: 5, 5: 10}[mant] * 10.0 ** k


# ================================================================== fixtures
@pytest.fixture(scope="module")
def wr():
    return quiet_load("wing-rock")


@pytest.fixture(scope="module")
def wr_an():
    from ude_design.pipeline import analysis_of
    from ude_design.model.plantfile import load_plant_file
    return analysis_of(load_plant_file("wing-rock"))


@pytest.fixture(scope="module")
def srv():
    return quiet_load("srv02")


@pytest.fixture(scope="module")
def wr_ctrl():
    """My observer-based controller for the paper's wing-rock design."""
    return observer_controller([A_WR], [[C6]], [M_WR], [L_WR], [0.01])


def spec(**kw):
    base = dict(structure="observer_iol_udem", outer={"settling_time": 2.0, "damping": 0.8},
                observer={"poles": [-100.0, -100.0]}, ude={"tau": 0.01})
    base.update(kw)
    return DesignSpec(**base)


# ===================================================== eq. 36 / 37 (the paper)
def test_paper_eq36_matrix_is_eq_36(wr):
    d, st = wr
    # blocks of eq. 36 with K_p = (m + a_bar)/b0, so A_p - B_p K_p = companion(-m)
    Ap = companion(A_WR)
    Bp = np.array([[0.0], [C6]])
    Bd = np.array([[0.0], [1.0]])
    Cp = np.array([[1.0, 0.0]])
    Kp = (np.array(M_WR) + np.array(A_WR)).reshape(1, 2) / C6
    L = np.array(L_WR).reshape(2, 1)
    M = np.block([[Ap - Bp @ Kp, -Bp @ Kp, -Bd],
                  [np.zeros((2, 2)), Ap - L @ Cp, Bd],
                  [np.zeros((1, 4)), np.array([[-1 / 0.01]])]])
    assert paper_eq36_matrix(d) == pytest.approx(M, rel=1e-12, abs=1e-9)
    assert np.allclose(Ap - Bp @ Kp, companion([-6.25, -4.0]))
    # eq. 37: (s^2 + 4 s + 6.25)(s + 100)^2 (s + 100)
    assert_spectrum(st.paper_eq36, polymul(OUTER_WR, [1, 200, 1e4], [1, 100]))
    assert st.stable["paper_eq36"]


# =============================================== the implemented loop, wing-rock
def test_wing_rock_implemented_loop(wr, wr_ctrl):
    d, st = wr
    A, B, C = ude_form_plant([A_WR], [[C6]])
    mine = np.linalg.eigvals(close(A, B, C, wr_ctrl))
    assert_same_eigs(st.implemented, mine)
    # closed form (notes): outer poles and s (s^2 + 200 s + 10^4) + b2/tau
    want = polymul(OUTER_WR, [1, 200, 1e4, L_WR[1] / 0.01])
    assert_spectrum(st.implemented, want)
    assert_spectrum(mine, want)
    # ... which is not eq. 37
    assert not np.allclose(sorted(np.abs(st.implemented)), sorted(np.abs(st.paper_eq36)), rtol=1e-3)
    assert st.stable["implemented"]
    assert any("extended-state observer" in n for n in st.notes)


def test_wing_rock_true_plant_loop(wr, wr_ctrl):
    d, st = wr
    # eq. 55 at t = 0, linearised at phi = p = 0: c2 = -20, c3 = 1, c6 = 0.5; the
    # |phi| p and |p| p terms have zero derivative there, c1 = 5 sin(0) = 0.
    At = np.array([[0.0, 1.0], [-20.0, 1.0]])
    Bt = np.array([[0.0], [0.5]])
    Ct = np.array([[1.0, 0.0]])
    assert_same_eigs(st.implemented_true_plant, np.linalg.eigvals(close(At, Bt, Ct, wr_ctrl)))
    assert st.stable["implemented_true_plant"]
    assert any("true plant" in n for n in st.notes)


@pytest.fixture(scope="module", params=[-50.0, -200.0])
def wr_sweep(request):
    return request.param, quiet_load("wing-rock", observer_poles=[request.param] * 2)


def test_observer_pole_sweep_figure_5(wr_sweep):
    p, (d, st) = wr_sweep
    b1 = -2 * p + C3
    b2 = p * p + C2 + C3 * b1
    ctrl = observer_controller([A_WR], [[C6]], [M_WR], [(b1, b2)], [0.01])
    A, B, C = ude_form_plant([A_WR], [[C6]])
    assert_same_eigs(st.implemented, np.linalg.eigvals(close(A, B, C, ctrl)))
    assert_spectrum(st.implemented, polymul(OUTER_WR, [1, -2 * p, p * p, b2 / 0.01]))
    assert_spectrum(st.paper_eq36, polymul(OUTER_WR, [1, -2 * p, p * p], [1, 100]))
    # eq. 37 calls both stable. The implemented estimator s^3 + 100 s^2 + 2500 s + b2/tau
    # (p = -50) fails Routh-Hurwitz: 100 * 2500 = 250000 < b2/tau = 255038.5, i.e. the
    # observer slower than the filter (against section 5's guideline) destabilises it.
    assert st.stable["paper_eq36"]
    if p == -50.0:
        assert 100 * 2500 < b2 / 0.01
        assert not st.stable["implemented"]
        assert any("section 5" in w for w in d.warnings)
        assert "implemented, d exogenous is unstable" in st.warnings
        # without zero dynamics and with a_bar the exact linearisation, the nominal
        # plant in the loop is the UDE form: the verdict set is unstable too
        assert not st.stable["implemented_nominal_plant"]
        assert "implemented, nominal plant is unstable" in st.warnings
        assert st.max_stable_sample_time == {m: 0.0 for m in METHODS}
        assert st.recommended_sample_time is None
    else:
        assert st.stable["implemented"] and d.warnings == ()


# ================================================================= SRV02
def test_srv02_loops(srv):
    d, st = srv
    b0 = 0.9 * 0.69 * 0.00767 * 70.0 / (0.0021 * 2.6)                 # eq. 59
    alpha = (0.004 * 2.6 + 0.9 * 0.69 * 0.00767 * 0.00767 * 70.0 ** 2) / (0.0021 * 2.6)  # eq. 57
    assert alpha == pytest.approx(34.69, abs=0.01)
    ctrl = observer_controller([(0.0, 0.0)], [[b0]], [(400.0, 40.0)], [(200.0, 10000.0)], [0.01])
    A, B, C = ude_form_plant([(0.0, 0.0)], [[b0]])
    assert_same_eigs(st.implemented, np.linalg.eigvals(close(A, B, C, ctrl)))
    # (s + 20)^2 (s^3 + 200 s^2 + 10^4 s + 10^4/0.01)
    assert_spectrum(st.implemented, polymul([1, 40, 400], [1, 200, 1e4, 1e6]))
    # the true plant: theta'' = -alpha theta' + b0 Vm, d = -alpha theta' depends on the state
    At = np.array([[0.0, 1.0], [0.0, -alpha]])
    Bt = np.array([[0.0], [b0]])
    true_mine = np.linalg.eigvals(close(At, Bt, C, ctrl))
    assert_same_eigs(st.implemented_true_plant, true_mine)
    # eq. 37 for the SRV02: (s + 20)^2 (s + 100)^2 (s + 100)
    assert_spectrum(st.paper_eq36, polymul([1, 40, 400], [1, 200, 1e4], [1, 100]))
    assert all(st.stable.values())


# ==================================================== higher relative degree
def triple_plant():
    return make_plant("triple", states=["x1", "x2", "x3"], inputs=["u"], outputs=["x1"],
                      dynamics={"x1": "x2", "x2": "x3",
                                "x3": "-x1 + 0.5*x2 - 0.2*x3 + 0.3*x1**2 + x2*x3 + (2 + 0.1*cos(x1))*u"})


def flexible_joint_plant():
    # a_bar = (-500, 0, -155, 0), b0 = 100 (derived in test_design)
    return make_plant("flex", states=["q1", "w1", "q2", "w2"], inputs=["u"], outputs=["q1"],
                      dynamics={"q1": "w1", "w1": "-MgL/Il*sin(q1) - k/Il*(q1 - q2)",
                                "q2": "w2", "w2": "k/Jm*(q1 - q2) + u/Jm"},
                      nominal={"MgL": 5.0, "Il": 1.0, "Jm": 0.5, "k": 50.0})


@pytest.fixture(scope="module")
def triple():
    an = quiet_analyze(triple_plant())
    return analysed(an, DesignSpec(outer={"time_constant": 0.5},
                                   observer={"poles": [-60.0] * 3}, ude={"tau": 0.02}))


def test_relative_degree_3_loops(triple):
    d, st = triple
    a = (-1.0, 0.5, -0.2)
    m = (64.0, 48.0, 12.0)
    L = [float(v) for v in d.L[0]]
    assert L == pytest.approx([179.8, 10764.54, 213935.992], rel=1e-12)   # test_design
    ctrl = observer_controller([a], [[2.1]], [m], [L], [0.02])
    A, B, C = ude_form_plant([a], [[2.1]])
    mine = np.linalg.eigvals(close(A, B, C, ctrl))
    want = polymul([1, 12, 48, 64], eso_poly(a, L, 0.02))
    assert_spectrum(mine, want)
    assert_spectrum(st.implemented, want)
    # the true plant linearised at 0 by hand: x2 x3, x1^2 and cos(x1) u have zero
    # first-order terms there besides 2.1 u, so it is the UDE form itself
    At = np.array([[0, 1, 0], [0, 0, 1], [-1.0, 0.5, -0.2]])
    Bt = np.array([[0.0], [0.0], [2.1]])
    assert_spectrum(st.implemented_true_plant, want)
    assert_same_eigs(np.linalg.eigvals(close(At, Bt, C, ctrl)), mine, rel=1e-9)
    assert_spectrum(st.paper_eq36, polymul([1, 12, 48, 64], [1, 180, 10800, 216000], [1, 50]))
    assert all(st.stable.values())


def test_relative_degree_4_paper_guideline_is_not_enough():
    # observer (1 + 0.02 s/2)^4 -> (s + 100)^4 and tau = 0.01: eq. 37 is stable, but the
    # implemented estimator s (s + 100)^4 + b4/tau is not (checked with numpy's roots).
    an = quiet_analyze(flexible_joint_plant())
    d, st = analysed(an, DesignSpec(outer={"time_constant": 0.5}, observer={"time_constant": 0.02},
                                    ude={"tau": 0.01}))
    a = (-500.0, 0.0, -155.0, 0.0)
    L = [float(v) for v in d.L[0]]
    eso = eso_poly(a, L, 0.01)
    assert eso[:5] == pytest.approx(np.poly([-100.0] * 4), rel=1e-12)
    assert np.max(np.roots(eso).real) > 0
    outer = np.poly([-4.0] * 4)
    assert_spectrum(st.implemented, polymul(outer, eso))
    assert_spectrum(st.paper_eq36, polymul(outer, np.poly([-100.0] * 4), [1, 100]))
    # true plant, linearised at 0 by hand: w1' = -55 q1 + 50 q2, w2' = 100 q1 - 100 q2 + 2 u
    At = np.array([[0, 1, 0, 0], [-55.0, 0, 50, 0], [0, 0, 0, 1], [100.0, 0, -100, 0]])
    Bt = np.array([[0.0], [0.0], [0.0], [2.0]])
    Ct = np.array([[1.0, 0, 0, 0]])
    ctrl = observer_controller([a], [[100.0]], [(256.0, 256.0, 96.0, 16.0)], [L], [0.01])
    assert_spectrum(np.linalg.eigvals(close(At, Bt, Ct, ctrl)), polymul(outer, eso), tol=1e-6)
    assert_spectrum(st.implemented_true_plant, polymul(outer, eso), tol=1e-6)
    assert st.stable == {"paper_eq36": True, "implemented": False,
                         "implemented_nominal_plant": False, "implemented_true_plant": False,
                         "discrete": False, "discrete_nominal_plant": False,
                         "discrete_true_plant": False}
    assert "implemented, d exogenous is unstable" in st.warnings
    assert st.recommended_sample_time is None


def test_relative_degree_4_implemented_poles():
    # implemented_poles = (s + 100)^5: s P_o(s) + b4/tau with P_o the top five coefficients
    an = quiet_analyze(flexible_joint_plant())
    d, st = analysed(an, DesignSpec(outer={"time_constant": 0.5},
                                    observer={"implemented_poles": [-100.0] * 5}))
    target = np.poly([-100.0] * 5)                 # 1, 500, 1e5, 1e7, 5e8, 1e10
    a = (-500.0, 0.0, -155.0, 0.0)
    L = [float(v) for v in d.L[0]]
    Po = np.real(np.poly(companion(a) - np.outer(L, [1, 0, 0, 0])))
    assert Po == pytest.approx(target[:5], rel=1e-12)
    assert d.tau[0] == pytest.approx(L[3] / 1e10, rel=1e-12)
    assert_spectrum(st.implemented, polymul(np.poly([-4.0] * 4), target))
    assert st.stable["implemented"]


# ===================================================================== MIMO
def mimo_plant():
    return make_plant("mimo", states=["q1", "w1", "q2", "w2"], inputs=["u1", "u2"],
                      outputs=["q1", "q2"],
                      dynamics={"q1": "w1", "w1": "-q1 + 0.3*q2 + 2*u1 + 0.5*u2",
                                "q2": "w2", "w2": "0.2*w1 - 4*q2 + 0.1*sin(q1) + 0.1*u1 + 3*u2"})


MIMO_SPEC = DesignSpec(outer=[{"time_constant": 0.5}, {"poles": [-3.0, -5.0]}],
                       observer=[{"poles": [-40.0, -40.0]}, {"time_constant": 0.02}],
                       ude=[{"tau": 0.02}, {"tau": 0.01}])
MIMO_A = ((-1.0, 0.0), (-4.0, 0.0))
MIMO_M = ((16.0, 8.0), (15.0, 8.0))
MIMO_L = ((80.0, 1599.0), (200.0, 9996.0))          # test_design
MIMO_TAU = (0.02, 0.01)
# the plant linearised at 0 by hand (0.1 sin q1 -> 0.1 q1)
MIMO_AT = np.array([[0, 1, 0, 0], [-1.0, 0, 0.3, 0], [0, 0, 0, 1], [0.1, 0.2, -4.0, 0]])
MIMO_BT = np.array([[0, 0], [2.0, 0.5], [0, 0], [0.1, 3.0]])
MIMO_CT = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])


@pytest.fixture(scope="module", params=["nominal", "nominal_full"])
def mimo(request):
    an = quiet_analyze(mimo_plant(), b0=request.param)
    return request.param, analysed(an, MIMO_SPEC)


def test_mimo_loops(mimo):
    b0_choice, (d, st) = mimo
    B0 = np.diag([2.0, 3.0]) if b0_choice == "nominal" else np.array([[2.0, 0.5], [0.1, 3.0]])
    assert np.array(d.analysis.ude_form.b0) == pytest.approx(B0)
    assert [[float(v) for v in r] for r in d.L] == [list(r) for r in MIMO_L]
    assert [[float(v) for v in r] for r in d.m] == [list(r) for r in MIMO_M]
    ctrl = observer_controller(MIMO_A, B0, MIMO_M, MIMO_L, MIMO_TAU)
    # UDE form (eq. 47): B0^-1 in u decouples the channels, so the spectrum is the union of
    # the per-channel answers
    per_channel = polymul([1, 8, 16], eso_poly(MIMO_A[0], MIMO_L[0], 0.02),
                          [1, 8, 15], eso_poly(MIMO_A[1], MIMO_L[1], 0.01))
    A, B, C = ude_form_plant(MIMO_A, B0)
    assert_spectrum(np.linalg.eigvals(close(A, B, C, ctrl)), per_channel)
    assert_spectrum(st.implemented, per_channel)
    # with the coupled plant the channels interact
    true_mine = np.linalg.eigvals(close(MIMO_AT, MIMO_BT, MIMO_CT, ctrl))
    assert_same_eigs(st.implemented_true_plant, true_mine)
    assert_spectrum(st.paper_eq36, polymul([1, 8, 16], [1, 80, 1600], [1, 50],
                                           [1, 8, 15], [1, 200, 1e4], [1, 100]))
    assert all(st.stable.values())


# ======================================================== the other structures
@pytest.fixture(scope="module")
def structures(wr_an):
    return {name: analysed(wr_an, spec(structure=name, observer=None,
                                       **({"ude": None} if name == "iol" else {})))   # no tau
            for name in ("iol", "iol_ude", "iol_udem")}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["iol", "iol_ude", "iol_udem"])
def test_structures_without_observer(structures, name):
    d, st = structures[name]
    if name == "iol":
        # u = (v - a(x))/b cancels the nominal dynamics: only the outer poles (eq. 7)
        assert_spectrum(st.implemented, OUTER_WR)
        assert_spectrum(st.paper_eq36, OUTER_WR)
    else:
        # measured derivatives: d_hat' = (y_lam' - xi')/tau = (d - d_hat)/tau with
        # xi' = a_bar ybar + b0 ua + d_hat, so (d = 0 for the nominal plant) d_hat decays at
        # -1/tau by itself and only enters the tracking error, which the outer poles
        # govern: block triangular, outer poles and -1/tau (= eq. 37 without observer)
        assert_spectrum(st.implemented, polymul(OUTER_WR, [1, 100]))
        assert_spectrum(st.paper_eq36, polymul(OUTER_WR, [1, 100]))
    assert any("same eigenvalues" in n for n in st.notes)
    # plain IOL with the true plant is judged in the next test
    assert all(v for k, v in st.stable.items() if not (name == "iol" and "true" in k))


@pytest.mark.parametrize("name", ["iol", "iol_ude", "iol_udem"])
def test_structures_with_the_true_plant(structures, name):
    d, st = structures[name]
    At = np.array([[0.0, 1.0], [-20.0, 1.0]])
    Bt = np.array([[0.0], [0.5]])
    if name == "iol":
        # Plain IOL has no integral action: with the true plant (eq. 55 frozen at t = 0:
        # c1 = 0, c4 = 3, c5 = 0) the loop rests where
        #   0 = c2t phi + c6t u,  u = (-m1 phi - c1n - c2n phi)/c6n   (p = 0),
        # i.e. phi_e = -c1n c6t/c6n / (-c2t + (c6t/c6n)(c2n + m1)) (by hand). There
        # |phi| p linearises to c4 |phi_e| p, and the IOL's own -c4n |phi| p term too.
        c1n, c2n, c3n, c4n = 5.0, -26.7, 0.765, -2.9
        c2t, c3t, c4t, c6t = -20.0, 1.0, 3.0, 0.5
        m1, m2 = M_WR
        k = c6t / C6
        phi_e = (-c1n * k) / (-c2t + k * (c2n + m1))
        assert phi_e == pytest.approx(-0.5235602, rel=1e-6)
        assert st.true_plant_point.x[0] == pytest.approx(phi_e, rel=1e-9)
        a21 = c2t + k * (-m1 - c2n)
        a22 = c3t + c4t * abs(phi_e) + k * (-m2 - c3n - c4n * abs(phi_e))
        want = np.linalg.eigvals(np.array([[0.0, 1.0], [a21, a22]]))
        # linearly unstable at its own equilibrium: trace a22 > 0
        assert a22 > 0 and not st.stable["implemented_true_plant"]
    else:
        # measured (y, y'): the true states (iol_ude uses a(x), b(x), which the nominal
        # linearisation at 0 reduces to a_bar, b0: the same linear controller)
        Ac, By, Bu, Kc, Ky = measured_controller(A_WR, C6, M_WR, 0.01)
        want = np.linalg.eigvals(close(At, Bt, np.eye(2), (Ac, By, Bu, Kc), Ky))
    assert_same_eigs(st.implemented_true_plant, want)


# ============================================================= filter order 2
def test_filter_order_2(wr_an):
    # eq. 36 with the filter of eq. 38 (k = 2): a double pole at -1/tau in the filter block.
    # The implemented estimator: d_hat = b2 (2 tau s + 1)/(tau s)^2 (y - yhat1), so
    # s^2 det(sI - A_p + L C_p) + b2 (2 tau s + 1)/tau^2.
    for pole, stable in ((-100.0, False), (-300.0, True)):
        d, st = analysed(wr_an, spec(observer={"poles": [pole] * 2}, ude={"tau": 0.01, "order": 2}))
        b1 = -2 * pole + C3
        b2 = pole ** 2 + C2 + C3 * b1
        assert [float(v) for v in d.L[0]] == pytest.approx([b1, b2])
        Po = [1, -2 * pole, pole ** 2]
        assert_spectrum(st.paper_eq36, polymul(OUTER_WR, Po, [1, 100], [1, 100]))
        M = paper_eq36_matrix(d)
        F = M[-2:, -2:]
        assert F == pytest.approx(np.array([[-100.0, 0.0], [100.0, -100.0]]))
        eso = np.polyadd(np.polymul([1, 0, 0], Po), np.array([2 * 0.01, 1.0]) * b2 / 0.01 ** 2)
        assert_spectrum(st.implemented, polymul(OUTER_WR, eso))
        # Routh for the quartic s^4 + a3 s^3 + a2 s^2 + a1 s + a0: a3 a2 > a1 and
        # (a3 a2 - a1) a1 > a3^2 a0
        e = eso / eso[0]
        routh = e[1] * e[2] > e[3] and (e[1] * e[2] - e[3]) * e[3] > e[1] ** 2 * e[4]
        assert bool(routh) is stable
        assert st.stable["implemented"] is stable and st.stable["paper_eq36"]


# =============================================================== implemented_poles
def test_implemented_poles_land(wr_an):
    d, st = analysed(wr_an, spec(observer={"implemented_poles": [-100.0] * 3}, ude={}))
    tau = (30000 + C2 + C3 * 300.765) / 1e6
    assert d.tau[0] == pytest.approx(tau)
    assert_spectrum(st.implemented, polymul(OUTER_WR, np.poly([-100.0] * 3)))
    # eq. 37 with these gains: A_p - L C_p has s^2 + 300 s + 30000 and the filter -1/tau
    assert_spectrum(st.paper_eq36, polymul(OUTER_WR, [1, 300, 30000], [1, 1 / tau]))


# ============================================================ sampled-data loop
def test_discrete_euler_loop_built_independently(wr, wr_ctrl):
    d, st = wr
    A, B, C = ude_form_plant([A_WR], [[C6]])
    D_mine = my_discrete_loop(A, B, C, wr_ctrl, 1e-3, "euler")
    assert_same_eigs(st.discrete, np.linalg.eigvals(D_mine), rel=1e-9)
    assert st.stable["discrete"]
    # the matrix itself: the controller keeps (yhat1, yhat2, d_hat) with d_hat = (yhat2 - xi)/tau;
    # forward Euler commutes with that change of coordinates
    S = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 1 / 0.01, -1 / 0.01]])
    Tr = scipy.linalg.block_diag(np.eye(2), S)
    assert st.matrices["discrete"] == pytest.approx(Tr @ D_mine @ np.linalg.inv(Tr), rel=1e-9, abs=1e-9)
    ctrl, plant = st.matrices["controller"], st.matrices["plant_ude_form"]
    for T in (2e-4, 5e-3, 2e-2):
        for method in METHODS:
            assert_same_eigs(np.linalg.eigvals(discrete_closed_loop(ctrl, plant, T, method)),
                             np.linalg.eigvals(my_discrete_loop(A, B, C, wr_ctrl, T, method)),
                             rel=1e-8)


@pytest.mark.parametrize("method", METHODS)
def test_discrete_eigenvalues_approach_exp_lambda_T(wr, method):
    d, st = wr
    ctrl, plant = st.matrices["controller"], st.matrices["plant_ude_form"]
    cont = np.array(st.implemented, complex)
    errs = []
    for T in (1e-4, 1e-5):
        z = np.linalg.eigvals(discrete_closed_loop(ctrl, plant, T, method))
        cost = np.abs(np.exp(cont * T)[:, None] - z[None, :])
        r, c = linear_sum_assignment(cost)
        back = np.log(z[c].astype(complex)) / T
        errs.append(np.max(np.abs(back - cont[r]) / np.abs(cont[r])))
    assert errs[1] < 2e-3
    assert errs[1] < errs[0] / 5          # at least first order in T


@pytest.mark.parametrize("method", METHODS)
def test_max_stable_sample_time(wr, wr_ctrl, method):
    d, st = wr
    Tmax = st.max_stable_sample_time[method]
    assert 1e-4 < Tmax < 0.1
    ctrl, plant = st.matrices["controller"], st.matrices["plant_ude_form"]
    assert rho(discrete_closed_loop(ctrl, plant, 0.9 * Tmax, method)) < 1
    assert rho(discrete_closed_loop(ctrl, plant, 1.1 * Tmax, method)) > 1
    # the same with the loop built here
    A, B, C = ude_form_plant([A_WR], [[C6]])
    assert rho(my_discrete_loop(A, B, C, wr_ctrl, 0.9 * Tmax, method)) < 1
    assert rho(my_discrete_loop(A, B, C, wr_ctrl, 1.1 * Tmax, method)) > 1
    assert rho(my_discrete_loop(A, B, C, wr_ctrl, 0.5 * Tmax, method)) < 1


def test_max_stable_sample_time_euler_by_bisection(wr, wr_ctrl):
    d, st = wr
    A, B, C = ude_form_plant([A_WR], [[C6]])
    lo, hi = 1e-4, 1e-1
    assert rho(my_discrete_loop(A, B, C, wr_ctrl, lo, "euler")) < 1 < \
        rho(my_discrete_loop(A, B, C, wr_ctrl, hi, "euler"))
    for T in np.logspace(-4, -1, 31):              # first crossing
        if rho(my_discrete_loop(A, B, C, wr_ctrl, T, "euler")) >= 1:
            hi = T
            break
        lo = T
    for _ in range(40):
        mid = math.sqrt(lo * hi)
        if rho(my_discrete_loop(A, B, C, wr_ctrl, mid, "euler")) < 1:
            lo = mid
        else:
            hi = mid
    assert st.max_stable_sample_time["euler"] == pytest.approx(lo, rel=1e-5)


def test_series_125():
    s = series_125(1e-4, 1.0)
    assert s[:4] == [1e-4, 2e-4, 5e-4, 1e-3] and s[-1] == 1.0 and len(s) == 13
    assert all(next_125(a) == pytest.approx(b) for a, b in zip(s, s[1:]))


@pytest.mark.parametrize("case", ["wing-rock", "srv02"])
def test_recommended_sample_time(case, wr, srv, wr_ctrl):
    d, st = wr if case == "wing-rock" else srv
    if case == "wing-rock":
        A, B, C = ude_form_plant([A_WR], [[C6]])
        ctrl = wr_ctrl
    else:
        b0 = 0.9 * 0.69 * 0.00767 * 70.0 / (0.0021 * 2.6)
        A, B, C = ude_form_plant([(0.0, 0.0)], [[b0]])
        ctrl = observer_controller([(0.0, 0.0)], [[b0]], [(400.0, 40.0)], [(200.0, 10000.0)], [0.01])
    T = st.recommended_sample_time
    assert T is not None
    k = math.floor(math.log10(T) + 1e-9)
    assert round(T / 10 ** k, 9) in (1.0, 2.0, 5.0)                  # on the 1-2-5 series
    cont = np.linalg.eigvals(close(A, B, C, ctrl))
    z = np.linalg.eigvals(my_discrete_loop(A, B, C, ctrl, T, d.discretization))
    assert np.max(np.abs(z)) < 1 and within_10_percent(cont, z, T)
    assert clustered_match(cont, z, T)
    T2 = next_125(T)
    z2 = np.linalg.eigvals(my_discrete_loop(A, B, C, ctrl, T2, d.discretization))
    assert np.max(np.abs(z2)) >= 1 or not clustered_match(cont, z2, T2)
    assert T <= min(st.max_stable_sample_time.values()) * 10   # sanity: same order


PEND_UP = """
name = "pend_up"
[plant]
states = ["th", "w"]
inputs = ["T"]
outputs = ["th"]
operating_point = { th = 0.0, w = 0.0 }
[plant.dynamics]
th = "w"
w = "(g/l)*sin(th) - b*w + T/(m*l**2)"
[plant.nominal]
g = 9.81
l = 0.5
m = 1.0
b = 0.2
[design]
outer = { settling_time = 0.4, damping = 0.9 }
sample_time = 0.002
"""


def _pend_up_loop(tmp_path):
    """The inverted pendulum's default design (implemented estimator at -w_o x 3, a
    repeated pole) and its nominal loop rebuilt here: plant by hand, controller by my
    transcription of the observer, UDE and control."""
    path = tmp_path / "pend_up.toml"
    path.write_text(PEND_UP)
    _, d, st = load_design(str(path), discretization="euler")
    g, l, m, b = 9.81, 0.5, 1.0, 0.2
    a_bar = (g / l, -b)                       # d(w')/d(th, w) at the upright point
    b0 = 1.0 / (m * l ** 2)
    A, B, C = ude_form_plant([a_bar], [[b0]])
    m_g = tuple(float(v) for v in d.m[0])
    Ls = tuple(float(v) for v in d.L[0])
    ctrl = observer_controller([a_bar], [[b0]], [m_g], [Ls], [float(d.tau[0])])
    return d, st, (A, B, C, ctrl)


@pytest.mark.slow
def test_recommended_sample_time_with_a_repeated_pole(tmp_path):
    """Matched one by one, the split of the repeated estimator pole made 1e-5 s the
    recommendation against a largest stable 0.015 s; clustered, the recommendation
    follows the rule above, and (second method) the sampled loop's response to an
    initial offset stays within 10 % of the continuous loop's there, and 1e-5 s would
    have been far inside it."""
    d, st, (A, B, C, ctrl) = _pend_up_loop(tmp_path)
    T = st.recommended_sample_time
    Ac = close(A, B, C, ctrl)
    cont = np.linalg.eigvals(Ac)
    z = np.linalg.eigvals(my_discrete_loop(A, B, C, ctrl, T, d.discretization))
    assert np.max(np.abs(z)) < 1 and clustered_match(cont, z, T)
    T2 = next_125(T)
    z2 = np.linalg.eigvals(my_discrete_loop(A, B, C, ctrl, T2, d.discretization))
    assert np.max(np.abs(z2)) >= 1 or not clustered_match(cont, z2, T2)
    assert T >= 2e-4 and T <= st.max_stable_sample_time["euler"] / 5

    def deviation(T):
        D = my_discrete_loop(A, B, C, ctrl, T, d.discretization)
        E = scipy.linalg.expm(Ac * T)
        worst = 0.0
        for j in range(A.shape[0]):
            xc = np.zeros(Ac.shape[0])
            xc[j] = 1.0
            xd = xc.copy()
            yc, yd = [], []
            for _ in range(int(3.0 / T)):
                yc.append(C @ xc[:A.shape[0]])
                yd.append(C @ xd[:A.shape[0]])
                xc, xd = E @ xc, D @ xd
            yc, yd = np.array(yc), np.array(yd)
            worst = max(worst, np.max(np.abs(yd - yc)) / np.max(np.abs(yc)))
        return worst
    assert deviation(T) < 0.1
    assert deviation(1e-4) < 0.01


HEATER = """
name = "heater"
[plant]
states = ["Tm"]
inputs = ["P"]
outputs = ["Tm"]
operating_point = { Tm = 350.0 }
[plant.dynamics]
Tm = "(P - h*(Tm - Ta))/C"
[plant.nominal]
h = 2.0
Ta = 293.0
C = 500.0
[design]
outer = { settling_time = 200.0, damping = 1.0 }
sample_time = 0.5
"""


def test_largest_stable_sample_time_of_a_slow_loop_beyond_one_second(tmp_path):
    """A thermal loop settling in 200 s is stable at sample times of seconds: the search
    does not stop at 1 s (it reported exactly 1 s for every method)."""
    path = tmp_path / "heater.toml"
    path.write_text(HEATER)
    _, d, st = load_design(str(path), discretization="euler")
    h, Cth = 2.0, 500.0
    a_bar = (-h / Cth,)
    b0 = 1.0 / Cth
    A, B, C = ude_form_plant([a_bar], [[b0]])
    ctrl = observer_controller([a_bar], [[b0]], [tuple(float(v) for v in d.m[0])],
                               [tuple(float(v) for v in d.L[0])], [float(d.tau[0])])
    T_max = st.max_stable_sample_time["euler"]
    assert T_max > 2.0
    assert rho(my_discrete_loop(A, B, C, ctrl, 0.99 * T_max, "euler")) < 1
    assert rho(my_discrete_loop(A, B, C, ctrl, 1.01 * T_max, "euler")) > 1


# ====================================================================== margins
def freq_loop(A, B, C, ctrl, w):
    """L(jw) = -K(jw) P(jw) at the plant input (K: y -> u with ua = u inside), and K(jw)."""
    Ac, By, Bu, Kc = ctrl
    w = np.asarray(w, float)
    sI = 1j * w[:, None, None]
    P = (C @ np.linalg.solve(sI * np.eye(A.shape[0]) - A, np.broadcast_to(B, (len(w),) + B.shape)))
    Acl = Ac + Bu @ Kc
    K = Kc @ np.linalg.solve(sI * np.eye(Ac.shape[0]) - Acl, np.broadcast_to(By, (len(w),) + By.shape))
    P, K = P[:, 0, 0], K[:, 0, 0]
    return -K * P, K


def crossovers(Lfun, w):
    mag = np.abs(Lfun(w)) - 1
    idx = np.where(np.diff(np.sign(mag)))[0]
    return [brentq(lambda x: abs(Lfun(np.array([x]))[0]) - 1, w[i], w[i + 1], xtol=1e-13)
            for i in idx]


def test_margins_iol_by_hand(structures):
    d, st = structures["iol"]
    # u = -(1/c6) [(m1 + c2) x1 + (m2 + c3) x2], P = c6 [1, s]/(s^2 - c3 s - c2):
    # L(s) = ((m2 + c3) s + (m1 + c2))/(s^2 - c3 s - c2) = (4.765 s - 20.45)/(s^2 - 0.765 s + 26.7)
    num, den = [M_WR[1] + C3, M_WR[0] + C2], [1, -C3, -C2]

    def Lfun(w):
        return np.polyval(num, 1j * w) / np.polyval(den, 1j * w)
    # gain k in the loop: s^2 + (4.765 k - 0.765) s + (26.7 - 20.45 k): stable for
    # 0.765/4.765 < k < 26.7/20.45; the limit nearer 0 dB is the upper one
    k_hi, k_lo = 26.7 / 20.45, 0.765 / 4.765
    assert abs(math.log(k_hi)) < abs(math.log(k_lo))
    assert st.margins_continuous["gain_db"] == pytest.approx(20 * math.log10(k_hi), rel=1e-6)
    # gain crossovers: w^4 - 75.52 w^2 + 294.6875 = 0 -> w = 2.0317, 8.4494
    wc = np.sqrt(np.roots([1, -(2 * 26.7 + 4.765 ** 2 - 0.765 ** 2), 26.7 ** 2 - 20.45 ** 2]))
    assert sorted(crossovers(Lfun, np.logspace(-1, 2, 3001))) == pytest.approx(sorted(wc), rel=1e-9)
    pm = np.remainder(np.degrees(np.angle(Lfun(wc))), 360) - 180
    # the phase margin reported is that of the crossover with the smallest |PM| (-21.4 deg
    # at 2.03 rad/s: the loop is stable, the open loop has poles at 0.38 +- 5.15j)
    assert st.margins_continuous["phase_deg"] == pytest.approx(pm[np.argmin(np.abs(pm))], rel=1e-6)
    # delay margin: the smallest delay that rotates a crossover onto -1: (PM mod 360)/wc,
    # here 108.7 deg at 8.45 rad/s = 0.2245 s (not -21.4 deg/2.03 rad/s < 0)
    delays = np.radians(np.remainder(pm, 360)) / wc
    theta = float(np.min(delays))
    assert st.margins_continuous["delay_s"] == pytest.approx(theta, rel=1e-6)
    assert st.margins_continuous["delay_s"] > 0
    w_at = wc[np.argmin(delays)]
    assert abs(1 + Lfun(np.array([w_at]))[0] * np.exp(-1j * w_at * theta)) < 1e-9
    # sensitivity peak on a fine grid
    w = np.logspace(-3, 3, 60001)
    assert st.margins_continuous["peak_sensitivity"] == pytest.approx(np.max(np.abs(1 / (1 + Lfun(w)))), rel=2e-3)


def test_margins_iol_udem_gain_margin_by_routh(structures):
    d, st = structures["iol_udem"]
    # with ua = u inside, xi' = v and u = (1/b0)[-a y + v (1 + 1/(tau s)) - y'/tau];
    # loop gain k: tau s^3 + (-tau a2 + k(a2 tau + m2 tau + 1)) s^2
    #             + (-tau a1 + k(tau a1 + m1 tau + m2)) s + k m1; at k = 1: (tau s + 1)(s^2 + 4 s + 6.25)
    tau, (a1, a2), (m1, m2) = 0.01, A_WR, M_WR

    def coeffs(k):
        return [tau, -tau * a2 + k * (a2 * tau + m2 * tau + 1),
                -tau * a1 + k * (tau * a1 + m1 * tau + m2), k * m1]
    assert np.array(coeffs(1.0)) == pytest.approx(np.polymul([tau, 1], OUTER_WR))
    # Routh (cubic): c2 c1 > c3 c0 -> quadratic in k; the root in (0, 1) is the lower limit
    p2 = np.poly1d([a2 * tau + m2 * tau + 1, -tau * a2])
    p1 = np.poly1d([tau * a1 + m1 * tau + m2, -tau * a1])
    q = p2 * p1 - np.poly1d([tau * m1, 0])
    k_lo = max(r.real for r in q.roots if abs(r.imag) < 1e-12 and 0 < r.real < 1)
    assert k_lo == pytest.approx(0.009103, rel=1e-3)
    # the loop gain may fall to k_lo (a reduction margin); no root above 1: it may rise freely
    assert not any(abs(r.imag) < 1e-12 and r.real > 1 for r in q.roots)
    assert st.margins_continuous["gain_reduction_db"] == pytest.approx(-20 * math.log10(k_lo), rel=1e-6)
    assert st.margins_continuous["gain_db"] is None
    assert 0 < st.margins_continuous["delay_s"] and 0 < st.margins_continuous["phase_deg"] < 180


def test_margins_observer_loop_built_here(wr, wr_ctrl):
    d, st = wr
    A, B, C = ude_form_plant([A_WR], [[C6]])      # = the nominal linearisation of eq. 48
    Ac, By, Bu, Kc = wr_ctrl

    def Lfun(w):
        return freq_loop(A, B, C, wr_ctrl, w)[0]
    # gain margin from eigenvalues: plant input = k * u
    def stable(k):
        M = np.vstack([np.hstack([A, k * B @ Kc]), np.hstack([By @ C, Ac + Bu @ Kc])])
        return np.max(np.linalg.eigvals(M).real) < 0
    assert stable(1.0)

    def edge(a, b):          # stable at a, unstable at b
        for _ in range(60):
            mid = math.sqrt(a * b)
            a, b = (mid, b) if stable(mid) else (a, mid)
        return a
    k_hi, k_lo = edge(1.0, 100.0), edge(1.0, 1e-4)
    assert not stable(k_hi * 1.01) and not stable(k_lo / 1.01)
    k = k_hi if abs(math.log(k_hi)) < abs(math.log(k_lo)) else k_lo
    assert st.margins_continuous["gain_db"] == pytest.approx(20 * math.log10(k), rel=1e-5)
    # phase and delay margins from my own crossover search
    wcs = np.array(crossovers(Lfun, np.logspace(-2, 5, 7001)))
    pm = np.remainder(np.degrees(np.angle(Lfun(wcs))), 360) - 180
    assert st.margins_continuous["phase_deg"] == pytest.approx(pm[np.argmin(np.abs(pm))], rel=1e-5)
    delays = np.radians(np.remainder(pm, 360)) / wcs
    assert st.margins_continuous["delay_s"] == pytest.approx(np.min(delays), rel=1e-5)
    # sensitivity peak and the noise gain |K/(1 + L)| (y-noise to u), on a fine grid
    w = np.logspace(-3, 6, 45001)
    Lw, Kw = freq_loop(A, B, C, wr_ctrl, w)
    assert st.margins_continuous["peak_sensitivity"] == pytest.approx(np.max(np.abs(1 / (1 + Lw))), rel=5e-3)
    assert st.margins_continuous["peak_complementary_sensitivity"] == pytest.approx(
        np.max(np.abs(Lw / (1 + Lw))), rel=5e-3)
    assert st.margins_continuous["noise_gain"] == pytest.approx(np.max(np.abs(Kw / (1 + Lw))), rel=5e-3)
    # and python-control on my loop agrees about the margins
    sysL = control.ss(np.vstack([np.hstack([A, np.zeros((2, 3))]),
                                 np.hstack([By @ C, Ac + Bu @ Kc])]),
                      np.vstack([B, np.zeros((3, 1))]), np.hstack([np.zeros((1, 2)), -Kc]), 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pmc, _, _, _, _ = control.stability_margins(sysL)
    assert 20 * math.log10(gm) == pytest.approx(st.margins_continuous["gain_db"], rel=1e-5)
    assert pmc == pytest.approx(st.margins_continuous["phase_deg"], rel=1e-5)


def _unit_circle_crossings(Lz, T, w):
    """Gain crossovers of a sampled loop ``Lz(w) = L(e^(j w T))`` on the grid ``w``, refined."""
    mag = np.abs(Lz(w)) - 1
    idx = np.where(np.diff(np.sign(mag)))[0]
    return [brentq(lambda x: abs(Lz(np.array([x]))[0]) - 1, w[i], w[i + 1], xtol=1e-13)
            for i in idx]


def test_headline_margins_are_the_sampled_loops(wr, wr_ctrl):
    """Wing-rock (euler, T = 1 ms): the headline margins are those of the sampled loop,
    about 4.6 dB and 17.8 deg (the continuous loop's, 5.8 dB and 20 deg, beside them).
    The loop is built here: the plant sampled by ZOH (scipy's expm), the controller by my
    Euler step, broken at the plant input; the gain margin from the sampled loop's
    eigenvalues (plant input scaled by k), the phase and delay margins from my own
    crossing search on the unit circle, and python-control's margins of my loop."""
    d, st = wr
    assert d.discretization == "euler" and d.sample_time == 1e-3
    T = d.sample_time
    A, B, C = ude_form_plant([A_WR], [[C6]])
    Ac, By, Bu, Kc = wr_ctrl

    def stable(k):
        return rho(my_discrete_loop(A, B * k, C, wr_ctrl, T, "euler")) < 1
    assert stable(1.0)

    def edge(a, b):
        for _ in range(60):
            mid = math.sqrt(a * b)
            a, b = (mid, b) if stable(mid) else (a, mid)
        return a
    k_hi = edge(1.0, 100.0)
    m = st.margins
    assert m["loop"] == "sampled" and m["method"] == "euler" and m["defined"]
    assert m["gain_db"] == pytest.approx(20 * math.log10(k_hi), abs=1e-6)
    assert m["gain_db"] == pytest.approx(4.6, abs=0.05)
    # L(z) = -K(z) P(z): P the ZOH plant, K the Euler controller (u_applied = u inside)
    n = A.shape[0]
    E = scipy.linalg.expm(np.block([[A * T, B * T], [np.zeros((1, n + 1))]]))
    Phi, Gam = E[:n, :n], E[:n, n:]
    Ad, Bd = controller_step(Ac, T, "euler")
    Ak = Ad + Bd @ Bu @ Kc

    def Lz(w):
        z = np.exp(1j * np.asarray(w, float) * T)
        out = []
        for zk in z:
            P = (C @ np.linalg.solve(zk * np.eye(n) - Phi, Gam))[0, 0]
            K = (Kc @ np.linalg.solve(zk * np.eye(Ak.shape[0]) - Ak, Bd @ By))[0, 0]
            out.append(-K * P)
        return np.array(out)
    wcs = np.array(_unit_circle_crossings(Lz, T, np.logspace(-2, np.log10(np.pi / T), 6001)))
    pm = np.remainder(np.degrees(np.angle(Lz(wcs))), 360) - 180
    assert m["phase_deg"] == pytest.approx(pm[np.argmin(np.abs(pm))], abs=1e-6)
    assert m["phase_deg"] == pytest.approx(17.8, abs=0.05)
    delays = np.radians(np.remainder(pm, 360)) / wcs
    assert m["delay_s"] == pytest.approx(np.min(delays), rel=1e-6)
    # python-control on my sampled loop
    sysL = control.ss(np.vstack([np.hstack([Phi, np.zeros((n, Ak.shape[0]))]),
                                 np.hstack([Bd @ By @ C, Ak])]),
                      np.vstack([Gam, np.zeros((Ak.shape[0], 1))]),
                      np.hstack([np.zeros((1, n)), -Kc]), 0, T)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pmc, _, _, _, _ = control.stability_margins(sysL)
    # (its discrete crossings come from polynomial roots: 1e-5 deg)
    assert 20 * math.log10(gm) == pytest.approx(m["gain_db"], abs=1e-5)
    assert pmc == pytest.approx(m["phase_deg"], abs=1e-5)
    # the continuous loop's, beside them
    mc = st.margins_continuous
    assert mc["loop"] == "continuous" and 5.7 < mc["gain_db"] < 5.8 and 19.9 < mc["phase_deg"] < 20.1
    # the checks judge the sampled margins
    by = {c["name"]: c for c in st.checks}
    assert by["gain_margin_db"]["value"] == m["gain_db"]
    assert by["phase_margin_deg"]["value"] == m["phase_deg"]


# ============================================================ python-control
def test_state_space_of_an_unknown_loop_is_a_typed_error(wr):
    d, _ = wr
    with pytest.raises(DesignError, match=r"which='implemented_nominal_plant'.*valid: 'implemented', "
                                          r"'implemented_true_plant', 'nominal'"):
        state_space(d, "implemented_nominal_plant")


@pytest.mark.parametrize("which", ["implemented", "implemented_true_plant"])
def test_state_space_interop(wr, which):
    d, st = wr
    sys = state_space(d, which)
    assert isinstance(sys, control.StateSpace)
    assert_same_eigs(control.poles(sys), getattr(st, which), rel=1e-9)
    # inputs: the reference (phi*, phi*', phi*''); outputs: [dy; du]
    assert sys.ninputs == 3 and sys.noutputs == 2
    # the UDE's integral action: a constant reference is tracked exactly, also by the
    # true plant (its d = the difference of eq. 55 and eq. 54 is rejected)
    assert control.dcgain(sys)[0, 0] == pytest.approx(1.0, rel=1e-9)


def test_to_dict_is_json_ready(wr):
    import json
    d, st = wr
    out = st.to_dict()
    json.dumps(out, allow_nan=False)
    assert set(out["eigenvalues"]) == {"paper_eq36", "implemented", "implemented_nominal_plant",
                                       "implemented_true_plant", "discrete",
                                       "discrete_nominal_plant", "discrete_true_plant"}
    for key, vals in out["eigenvalues"].items():
        assert [complex(*p) for p in vals] == pytest.approx(list(getattr(st, key)))
    assert set(out["max_stable_sample_time"]) == set(METHODS)


def test_sampled_margins_warn_near_the_largest_stable_sample_time(tmp_path):
    """The inverted pendulum at T = 0.0145 s (94 % of its largest stable Euler T): the
    continuous margins pass (14 dB), the sampled loop's do not, and the checks judge the
    sampled ones. The sampled gain margin is checked by a second method: the smallest
    factor k > 1 on the plant input that makes my sampled loop unstable, 20 log10 k."""
    d0, st0, (A, B, C, ctrl) = _pend_up_loop(tmp_path)
    assert all(c["passed"] for c in st0.checks if "margin" in c["name"])   # at T = 2 ms
    T = 0.0145
    _, d, st = load_design(str(tmp_path / "pend_up.toml"), sample_time=T, discretization="euler")
    assert st.margins_continuous["gain_db"] >= 6 and abs(st.margins_continuous["phase_deg"]) >= 30
    by = {c["name"]: c for c in st.checks}
    sg = by["gain_margin_db"]
    assert not sg["passed"] and sg["value"] == st.margins["gain_db"]
    assert st.verdict()[0] == "WARN"
    assert rho(my_discrete_loop(A, B, C, ctrl, T, d.discretization)) < 1
    lo, hi = 1.0, 4.0
    assert rho(my_discrete_loop(A, B * hi, C, ctrl, T, d.discretization)) > 1
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if rho(my_discrete_loop(A, B * mid, C, ctrl, T, d.discretization)) < 1:
            lo = mid
        else:
            hi = mid
    assert sg["value"] == pytest.approx(20 * math.log10(lo), abs=1e-6)


# ---------- "the eigenvalues move": a repeated pole is not a move
def _charpoly(A, R):
    """Faddeev-LeVerrier on A / R (no eigenvalues): monic coefficients in s / R."""
    A = np.asarray(A, float) / R
    n = A.shape[0]
    c, M = [1.0], np.zeros_like(A)
    for k in range(1, n + 1):
        M = A @ M + c[-1] * np.eye(n)
        c.append(-np.trace(A @ M) / k)
    return np.array(c)


def _flexible_joint():
    # link q1, motor q2 through a spring: y = q1 has relative degree 4 = n (no zero
    # dynamics), a_bar is the Jacobian, b = k/(I J) constant: d's linearisation vanishes
    # and the nominal loop is the d-exogenous loop, with the default 5-fold estimator pole
    return make_plant("flexjoint", states=["q1", "w1", "q2", "w2"], inputs=["u"], outputs=["q1"],
                      dynamics={"q1": "w1", "w1": "-(M*g*L/I)*sin(q1) - (k/I)*(q1 - q2)",
                                "q2": "w2", "w2": "(k/J)*(q1 - q2) + u/J"},
                      nominal={"M": 1.0, "g": 9.81, "L": 0.3, "I": 0.1, "J": 0.05, "k": 40.0},
                      operating_point={"q1": 0.3, "w1": 0.0, "q2": 0.321743, "w2": 0.0})


def test_a_repeated_pole_split_by_rounding_is_not_a_move():
    d, st = analysed(quiet_analyze(_flexible_joint()), DesignSpec(sample_time=0.0005))
    assert not any("eigenvalues move" in n for n in st.notes), st.notes
    impl = np.array(st.implemented, complex)
    nom = np.array(st.implemented_nominal_plant, complex)
    # the sets do differ by more than the matching tolerance (the 5-fold pole splits)...
    cost = np.abs(impl[:, None] - nom[None, :])
    r, c = linear_sum_assignment(cost)
    assert cost[r, c].max() > 1e-6 * np.abs(impl).max()
    # ...yet the two loops' characteristic polynomials agree
    R = float(np.abs(impl).max())
    ci, cn = (_charpoly(state_space(d, w).A, R) for w in ("implemented", "nominal"))
    assert np.max(np.abs(ci - cn)) < 1e-8


def test_a_real_move_names_its_cause():
    # x1' = x2 + u, x2' = -x1 - 2 x2 + x1^2 (y = x1): one internal state, minimum phase
    plant = make_plant("mp", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                       dynamics={"x1": "x2 + u", "x2": "-x1 - 2*x2 + x1**2"})
    d, st = analysed(quiet_analyze(plant), DesignSpec())
    moved = [n for n in st.notes if "eigenvalues move" in n]
    assert len(moved) == 1 and "1 internal state(s) of the zero dynamics" in moved[0]
    # n - lambda = 1 internal state: in the loop with the plant, not in the d-exogenous
    # loop of the output coordinates
    assert len(st.implemented_nominal_plant) == len(st.implemented) + 1
