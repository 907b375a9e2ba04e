"""Batched linear verdicts of the robustness campaign against independent computations.

* the double integrator y'' = rho b0 u under the observer-based IOL+UDEM design: the
  continuous loop and the sampled loop (forward-Euler controller, exact ZOH plant, a
  delay of k samples) written out by hand from eqs. 27-28 and the UDE filter, and the
  b_ratio boundary found from them by root finding;
* a plant with internal dynamics whose closed-loop equilibrium moves with the true
  parameters: equilibrium by scipy's fsolve and Jacobian by central differences on
  SymPy-lambdified right-hand sides;
* the paper's wing-rock design: the b_ratio boundary (about 1.94) from the symbolic
  linearisation of ude_design.design.linear, and per-sample agreement with
  ude_design.design.stability.loop_verdict.
"""

import warnings

import numpy as np
import pytest
import scipy.optimize
import sympy as sp

import robustness_plants as rp
from ude_design.design.linear import LinearPlant, closed_loop, linear_controller, linear_plant
from ude_design.design.load import design_of
from ude_design.design.stability import ControllerFunctions, loop_verdict
from ude_design.model.plantfile import load_plant_file
from ude_design.model.program import Program
from ude_design.sim.robustness.linear import LinearBatch
from ude_design.sim.robustness.model import input_matrix_case, sample_plant


@pytest.fixture(scope="module")
def dint(tmp_path_factory):
    warnings.simplefilter("ignore")
    p = tmp_path_factory.mktemp("dint") / "dint.toml"
    p.write_text(rp.DOUBLE_INTEGRATOR)
    pf = load_plant_file(str(p))
    d = design_of(pf)
    return d, LinearBatch(d, sample_plant(d, "true", []))


def _gains(d):
    m1, m2 = (float(v) for v in d.m[0])
    b1, b2 = (float(v) for v in d.L[0])
    return m1, m2, b1, b2, float(d.tau[0]), float(d.analysis.ude_form.b0[0][0])


def _hand_continuous(d, rho):
    """(y, y', y_hat1, y_hat2, d_hat) of the loop written out from the design's equations."""
    m1, m2, b1, b2, tau, _ = _gains(d)
    return np.array([
        [0, 1, 0, 0, 0],
        [0, 0, -rho * m1, -rho * m2, -rho],          # y'' = rho (v - d_hat), v = -m1 yh1 - m2 yh2
        [b1, 0, -b1, 1, 0],                          # yh1' = yh2 + b1 (y - yh1)
        [b2, 0, -m1 - b2, -m2, 0],                   # yh2' = v + b2 (y - yh1)
        [b2 / tau, 0, -b2 / tau, 0, 0],              # d_hat' = (b2 / tau) (y - yh1)
    ], float)


def _hand_discrete(d, rho, k):
    """The sampled loop: Euler controller, exact ZOH double integrator, u delayed k samples."""
    m1, m2, b1, b2, tau, b0 = _gains(d)
    T = d.sample_time
    dim = 5 + k
    D = np.zeros((dim, dim))
    urow = np.array([0, 0, -m1 / b0, -m2 / b0, -1 / b0])     # u_k on (y, y', yh1, yh2, dh)
    vrow = np.array([0, 0, -m1, -m2, 0])
    # controller
    D[2, :5] = np.array([0, 0, 1, 0, 0]) + T * np.array([b1, 0, -b1, 1, 0])
    D[3, :5] = np.array([0, 0, 0, 1, 0]) + T * (vrow + np.array([b2, 0, -b2, 0, 0]))
    D[4, :5] = np.array([0, 0, 0, 0, 1]) + T * np.array([b2 / tau, 0, -b2 / tau, 0, 0])
    # plant
    gam = np.array([T * T / 2, T]) * rho * b0
    D[0, 0], D[0, 1], D[1, 1] = 1.0, T, 1.0
    if k == 0:
        D[:2, :5] += np.outer(gam, urow)
    else:
        D[:2, 5 + k - 1] = gam
        D[5, :5] = urow
        for j in range(1, k):
            D[5 + j, 5 + j - 1] = 1.0
    return D


def test_double_integrator_continuous_and_sampled_match_the_hand_written_loop(dint):
    d, lb = dint
    rhos = np.array([0.3, 0.8, 1.0, 1.4, 1.9, 2.6])
    for k in (0, 1, 3):
        v = lb.verdicts(rhos[:, None], k)
        for i, rho in enumerate(rhos):
            hr = np.max(np.linalg.eigvals(_hand_continuous(d, rho)).real)
            hz = np.max(np.abs(np.linalg.eigvals(_hand_discrete(d, rho, k))))
            assert v.max_real[i] == pytest.approx(hr, abs=1e-8)
            assert v.max_abs_z[i] == pytest.approx(hz, abs=1e-10)
            assert v.continuous[i] == (hr < -1e-9)
            assert v.discrete[i] == (hz < 1 - 1e-12)


def test_double_integrator_b_ratio_boundary(dint):
    d, lb = dint
    f = lambda r: np.max(np.linalg.eigvals(_hand_continuous(d, r)).real)  # noqa: E731
    rs = np.linspace(0.05, 20, 400)
    sign = np.sign([f(r) for r in rs])
    flips = np.nonzero(np.diff(sign))[0]
    assert len(flips) >= 1
    r_star = scipy.optimize.brentq(f, rs[flips[0]], rs[flips[0] + 1], xtol=1e-12)
    v = lb.verdicts(np.array([[r_star * (1 - 1e-6)], [r_star * (1 + 1e-6)]]), 0)
    assert list(v.continuous) == [True, False]
    g = lambda r: np.max(np.abs(np.linalg.eigvals(_hand_discrete(d, r, 2)))) - 1  # noqa: E731
    sign = np.sign([g(r) for r in rs])
    flips = np.nonzero(np.diff(sign))[0]
    z_star = scipy.optimize.brentq(g, rs[flips[0]], rs[flips[0] + 1], xtol=1e-12)
    assert z_star < r_star                     # the delayed sampled loop gives up earlier
    v = lb.verdicts(np.array([[z_star * (1 - 1e-6)], [z_star * (1 + 1e-6)]]), 2)
    assert list(v.discrete) == [True, False]


def _independent_max_real(d, which_values):
    """Equilibrium by fsolve and Jacobian by central differences, from SymPy expressions."""
    plant = d.plant
    c = d.controller
    subs = {s: sp.Float(which_values.get(s.name, float(v))) for s, v in
            zip(plant.parameters, plant.nominal_values)}
    F = [sp.sympify(e).xreplace(subs) for e in plant.rhs("symbolic")]
    Fl = sp.lambdify([*plant.states, *plant.inputs], F, modules="numpy")
    y = sp.lambdify([*plant.states], [sp.sympify(o).xreplace(subs) for o in plant.outputs])
    prog = Program(c.base.assignments, tuple(c.u) + tuple(c.sdot)).pruned()
    exprs = prog.inline()
    r0 = [0.0] * len(c.ref)
    ex = [sp.sympify(e).xreplace(dict(zip(c.ref, r0))) for e in exprs]
    ul = sp.lambdify([*c.s, *c.meas], ex[:plant.m], modules="numpy")
    sl = sp.lambdify([*c.s, *c.meas, *c.ua], ex[plant.m:], modules="numpy")
    n, ns = plant.n, c.nstate

    def G(z):
        x, s = z[:n], z[n:]
        meas = y(*x)
        u = ul(*s, *meas)
        return np.concatenate([Fl(*x, *u), sl(*s, *meas, *u)]).astype(float)
    z0 = np.concatenate([[float(v) for v in plant.operating_point], [0.0] * ns])
    zs, info, ier, msg = scipy.optimize.fsolve(G, z0, full_output=True, xtol=1e-13)
    assert ier == 1, msg
    h = 1e-6
    J = np.column_stack([(G(zs + h * e) - G(zs - h * e)) / (2 * h) for e in np.eye(len(zs))])
    return zs, float(np.max(np.linalg.eigvals(J).real))


@pytest.mark.parametrize("c_true", [1.0, 2.0, 3.5])
def test_own_equilibrium_against_fsolve_and_finite_differences(tmp_path, c_true):
    warnings.simplefilter("ignore")
    p = tmp_path / "z.toml"
    # Euler: the reference is the continuous loop's Jacobian (max real part), which an exact
    # design does not have (its verdict is the sampled one).
    p.write_text(rp.ZERO_DYNAMICS.replace("[design]\n", '[design]\ndiscretization = "euler"\n'))
    d = design_of(load_plant_file(str(p)))
    assert d.discretization == "euler"
    lb = LinearBatch(d, sample_plant(d, "true", ["c"]))
    P = np.array([[c_true, 1.0]])
    Z, _, found = lb.equilibria(P)
    zs, max_real = _independent_max_real(d, {"c": c_true})
    assert found[0]
    assert Z[0][2] == pytest.approx(c_true / 2.0, rel=1e-9)       # z* = c / a
    np.testing.assert_allclose(Z[0], zs, rtol=1e-7, atol=1e-9)
    assert lb.verdicts(P, 0).max_real[0] == pytest.approx(max_real, abs=1e-5)


@pytest.fixture(scope="module")
def wing_rock():
    warnings.simplefilter("ignore")
    pf = load_plant_file("wing-rock")
    return design_of(pf)


def test_wing_rock_b_ratio_boundary_against_the_symbolic_linearisation(wing_rock):
    d = wing_rock
    ctrl = linear_controller(d)
    p = linear_plant(d, "nominal")

    def f(r):
        return np.max(np.linalg.eigvals(closed_loop(ctrl, LinearPlant(p.A, p.B * r, p.M, "n"))).real)
    r_star = scipy.optimize.brentq(f, 1.5, 2.5, xtol=1e-12)
    assert r_star == pytest.approx(1.94, abs=0.01)        # the number
    lb = LinearBatch(d, sample_plant(d, "nominal", []))
    v = lb.verdicts(np.array([[r_star * (1 - 1e-6)], [r_star * (1 + 1e-6)]]), 0)
    assert list(v.continuous) == [True, False]


def test_agrees_with_loop_verdict_sample_by_sample(wing_rock):
    d = wing_rock
    lb = LinearBatch(d, sample_plant(d, "true", ["c2", "c3"]))
    b0 = d.analysis.ude_form.b0[0][0]
    Bc = input_matrix_case(d, "true")[0, 0]
    rng = np.random.default_rng(7)
    n = 12
    c2, c3 = rng.uniform(-30, -15, n), rng.uniform(0.3, 2.0, n)
    S = rng.uniform(0.3, 2.5, n) * b0 / Bc
    K = rng.integers(0, 6, n)
    v = lb.verdicts(np.column_stack([c2, c3, S]), K)
    fns = ControllerFunctions(d)
    for i in range(n):
        lv = loop_verdict(d, values={"c2": c2[i], "c3": c3[i]}, input_scale=S[i],
                          delay_samples=int(K[i]), ctrl_fns=fns)
        assert lv.continuous == v.continuous[i]
        assert lv.discrete == v.discrete[i]
        assert v.max_real[i] == pytest.approx(max(z.real for z in lv.eigenvalues), abs=1e-8)
        assert v.max_abs_z[i] == pytest.approx(max(abs(z) for z in lv.discrete_eigenvalues), abs=1e-10)
        assert lv.frozen and v.frozen
