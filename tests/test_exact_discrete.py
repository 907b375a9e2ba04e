"""``discretization = "exact"``: the requested poles are where the generated C puts them.

The maps are read out of the compiled double library (as in
tests/test_c_discretization.py: ``output`` and ``update`` are affine in the state, the
measurement and the applied input, so differences of calls a unit apart are their
columns) and the loop is closed with the zero-order-hold model of the nominal chain,
computed here with SciPy (``d`` exogenous). The characteristic polynomial of that loop
must be ``prod (z - exp(p T))`` over every requested pole (outer and estimator); the
coefficients are compared, not the eigenvalues (a k-fold pole splits by eps^(1/k)).

The current-form ESO is also checked against the discrete linear ADRC written here
from the published equations (Miklosovic, Radke and Gao 2006; Herbst 2013): the
predictor-corrector observer with Herbst's closed-form gains of the current
observer, and a discrete state feedback on the ZOH double integrator whose gains
are solved from the characteristic polynomial (not by Ackermann's formula).
"""
from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

from ude_design.codegen.clib import load_controller
from ude_design.codegen.export import generate_library, write_library
from ude_design.design.linear import operating_measurement, operating_reference
from ude_design.design.spec import DesignSpec, design
from ude_design.errors import DesignError
from ude_design.model.analysis import analyze
from ude_design.model.plant import make_plant

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

needs_cc = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None,
                              reason="host C compiler missing")


def double_integrator():
    return make_plant("di", states=["y", "v"], inputs=["u"], outputs=["y"],
                      dynamics={"y": "v", "v": "0.75*u"})


def spring():
    # a_bar != 0 with known_linear = "jacobian" (the default)
    return make_plant("spring", states=["x", "v"], inputs=["F"], outputs=["x"],
                      dynamics={"x": "v", "v": "(-k*x - k3*x**3 - c*v + F)/M"},
                      nominal={"M": 2.0, "k": 50.0, "k3": 200.0, "c": 1.0},
                      operating_point={"x": 0.1, "v": 0.0})


def carts():
    # two outputs of relative degree 2, coupled: per channel after B0^-1
    return make_plant("carts", states=["p1", "v1", "p2", "v2"], inputs=["f1", "f2"],
                      outputs=["p1", "p2"],
                      dynamics={"p1": "v1", "v1": "2*f1 + 0.5*f2 - p1 + 0.5*(p2 - p1) - 0.2*v1",
                                "p2": "v2", "v2": "f2 - 2*p2 - 0.5*(p2 - p1) - 0.1*v2"})


def mixed():
    # outputs of relative degrees 2 and 1, coupled through B0 and the states
    return make_plant("mixed", states=["p1", "v1", "p2"], inputs=["f1", "f2"],
                      outputs=["p1", "p2"],
                      dynamics={"p1": "v1", "v1": "f1 + 0.3*f2 - 2*p1 - 0.4*v1 + 0.2*p2",
                                "p2": "0.5*f1 + f2 - p2 + 0.3*v1"})


def _design(plant, known_linear="jacobian", **table):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return design(analyze(plant, known_linear=known_linear), DesignSpec(**table))


def _chain(d):
    """The nominal UDE-form chain (d exogenous): ``(A, B, M)`` with ``meas = M x`` (the
    outputs, or all the derivatives for a structure that measures them)."""
    an = d.analysis
    lams = an.relative_degree
    n, m = sum(lams), d.plant.m
    A, B, M = np.zeros((n, n)), np.zeros((n, m)), np.zeros((m, n))
    off = 0
    for i, lam in enumerate(lams):
        for k in range(lam - 1):
            A[off + k, off + k + 1] = 1.0
        A[off + lam - 1, off:off + lam] = an.ude_form.a_bar[i]
        B[off + lam - 1, :] = an.ude_form.b0[i]
        M[i, off] = 1.0
        off += lam
    if len(d.controller.meas) == n:
        M = np.eye(n)
    return A, B, M


def _zoh(A, B, T):
    n, m = B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = A * T, B * T
    E = scipy.linalg.expm(aug)
    return E[:n, :n], E[:n, n:]


def _maps(d, tmp_path):
    """``(Cs, Dm, Ad, Bm, Bu)`` of the double library: ``u = Cs s + Dm meas + ...`` and
    ``s+ = Ad s + Bm meas + Bu ua + ...``."""
    lib = tmp_path / "lib"
    write_library(generate_library(d, "double"), lib)
    ctl = load_controller(lib)
    meas = np.array(operating_measurement(d), float)
    ref = np.array(operating_reference(d), float)
    ua = np.array([float(v) for v in d.plant.operating_input])
    assert ctl.init(meas) == 0
    s0 = ctl.x.copy()
    ns, nm, nu = len(s0), len(meas), len(ua)

    def out(s, y):
        ctl.set_x(s)
        rc, u, _ = ctl.output(y, ref)
        assert rc == 0
        return u

    def upd(s, y, a):
        ctl.set_x(s)
        assert ctl.update(y, ref, a) == 0
        return ctl.x.copy()

    def cols(vectors, rows):
        return np.column_stack(vectors) if vectors else np.zeros((rows, 0))
    u0, x0 = out(s0, meas), upd(s0, meas, ua)
    Cs = cols([out(s0 + np.eye(ns)[j], meas) - u0 for j in range(ns)], nu)
    Dm = cols([out(s0, meas + np.eye(nm)[j]) - u0 for j in range(nm)], nu)
    Ad = cols([upd(s0 + np.eye(ns)[j], meas, ua) - x0 for j in range(ns)], ns)
    Bm = cols([upd(s0, meas + np.eye(nm)[j], ua) - x0 for j in range(nm)], ns)
    Bu = cols([upd(s0, meas, ua + np.eye(nu)[j]) - x0 for j in range(nu)], ns)
    return Cs, Dm, Ad, Bm, Bu


def _loop_polynomial(d, tmp_path):
    Cs, Dm, Ad, Bm, Bu = _maps(d, tmp_path)
    A, B, M = _chain(d)
    Phi, Gam = _zoh(A, B, d.sample_time)
    top = np.hstack([Phi + Gam @ Dm @ M, Gam @ Cs])
    bot = np.hstack([(Bm + Bu @ Dm) @ M, Ad + Bu @ Cs])
    return np.real(np.poly(np.vstack([top, bot])))


def _target(d):
    poles = [p for ps in d.outer_requested for p in ps] + \
            [p for ps in d.observer_requested for p in ps]
    if d.uses_ude and not d.observer_requested:        # a measured UDE: its filter poles
        poles += [-1.0 / tau for tau, k in zip(d.tau, d.order) for _ in range(k)]
    return np.real(np.poly(np.exp(np.array(poles, complex) * d.sample_time)))


ESO = "observer_iol_eso"
CASES = {
    "di-current": (double_integrator, {"known_linear": "none", "outer": {"poles": [-10.0, -10.0]},
                                       "observer": {"bandwidth": 100.0}}),
    "di-current-paper-realisation": (double_integrator, {"outer": {"poles": [-10.0, -10.0]},
                                                         "observer": {"bandwidth": 100.0},
                                                         "ude": {"realisation": "paper"}}),
    "spring-udem-implemented": (spring, {"structure": "observer_iol_udem",
                                         "outer": {"poles": [-8.0, -10.0]},
                                         "observer": {"implemented_poles": [-60.0, -70.0, -80.0]}}),
    "spring-udem-predictive": (spring, {"structure": "observer_iol_udem",
                                        "outer": {"poles": [-8.0, -10.0]},
                                        "observer": {"implemented_poles": [-60.0] * 3},
                                        "observer_form": "predictive"}),
    "spring-iol_udem": (spring, {"structure": "iol_udem", "outer": {"poles": [-8.0, -10.0]},
                                 "ude": {"tau": 0.02}}),
    "spring-iol_udem-order2": (spring, {"structure": "iol_udem", "outer": {"poles": [-8.0, -10.0]},
                                        "ude": {"tau": 0.02, "order": 2}}),
    "di-iol": (double_integrator, {"structure": "iol", "outer": {"poles": [-10.0, -12.0]}}),
    "di-iol_ude-order2": (double_integrator, {"structure": "iol_ude", "outer": {"poles": [-10.0, -12.0]},
                                              "ude": {"tau": 0.02, "order": 2}}),
    "mixed-eso": (mixed, {"outer": [{"poles": [-6.0, -7.0]}, {"poles": [-5.0]}],
                          "observer": [{"bandwidth": 60.0}, {"bandwidth": 40.0}]}),
    "mixed-udem-implemented": (mixed, {"structure": "observer_iol_udem",
                                       "outer": [{"poles": [-6.0, -7.0]}, {"poles": [-5.0]}],
                                       "observer": [{"implemented_poles": [-50.0] * 3},
                                                    {"implemented_poles": [-40.0, -45.0]}],
                                       "observer_form": "predictive"}),
    "mixed-iol_udem": (mixed, {"structure": "iol_udem",
                               "outer": [{"poles": [-6.0, -7.0]}, {"poles": [-5.0]}],
                               "ude": [{"tau": 0.02, "order": 2}, {"tau": 0.03}]}),
    "carts-iol_udem": (carts, {"structure": "iol_udem", "outer": {"poles": [-6.0, -7.0]},
                               "ude": {"tau": 0.03}}),
    "di-predictive": (double_integrator, {"outer": {"poles": [-10.0, -10.0]},
                                          "observer": {"bandwidth": 100.0},
                                          "observer_form": "predictive"}),
    "spring-current": (spring, {"outer": {"poles": [-8.0, -10.0]},
                                "observer": {"poles": [-60.0, [-80.0, 20.0], [-80.0, -20.0]]}}),
    "carts-current": (carts, {"outer": {"poles": [-6.0, -7.0]}, "observer": {"bandwidth": 60.0}}),
}


@needs_cc
@pytest.mark.parametrize("T", [0.001, pytest.param(0.005, marks=pytest.mark.slow)])  # 5 ms: full suite
@pytest.mark.parametrize("case", list(CASES))
def test_the_sampled_loop_has_the_requested_poles(tmp_path, case, T):
    plant, table = CASES[case]
    table = dict(table)
    table.setdefault("structure", ESO)
    d = _design(plant(), sample_time=T, discretization="exact", **table)
    got, want = _loop_polynomial(d, tmp_path), _target(d)
    assert got.shape == want.shape
    assert np.max(np.abs(got - want)) < 1e-9 * np.max(np.abs(want)), (got, want)
    # the emulated continuous design (zoh) of the same poles does not place them: the
    # comparison can fail
    z = _design(plant(), sample_time=T, discretization="zoh",
                **{k: v for k, v in table.items() if k != "observer_form"})
    assert np.max(np.abs(_loop_polynomial(z, tmp_path / "zoh") - want)) > 1e-6


@needs_cc
@pytest.mark.parametrize("structure", [ESO, "iol_udem"])
def test_two_tanks_per_channel(tmp_path, structure):
    """MIMO, per output channel after B0^-1, on the example file (T = 0.01 s there)."""
    from ude_design.design.load import design_of
    from ude_design.model.plantfile import load_plant_file
    pf = load_plant_file(EXAMPLES / "two_tanks.toml")
    d = design_of(pf, structure=structure, discretization="exact")
    assert d.plant.m == 2 and d.sample_time == 0.01
    got, want = _loop_polynomial(d, tmp_path), _target(d)
    assert np.max(np.abs(got - want)) < 1e-9 * np.max(np.abs(want)), (got, want)


@needs_cc
@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("form", ["current", "predictive"])
def test_observer_and_ude_in_the_papers_meaning(tmp_path, form, order):
    """``observer_iol_udem`` with explicit observer poles and tau: the observer alone at
    exp(p T), the UDE filter (on the observer's estimates) at exp(-T/tau), k-fold; the loop
    the C closes has the outer poles and the implemented estimator's, which is not the
    product of the two (as in continuous time)."""
    T, tau = 0.002, 0.02
    d = _design(spring(), structure="observer_iol_udem", sample_time=T, discretization="exact",
                outer={"poles": [-8.0, -10.0]}, observer={"poles": [-60.0, -60.0]},
                ude={"tau": tau, "order": order}, observer_form=form)
    a = np.array(d.analysis.ude_form.a_bar[0], float)
    n = 2 + order                       # y, y', d, d' (order 2)
    Ae = np.zeros((n, n))
    Ae[0, 1] = 1.0
    Ae[1, :2] = a
    Ae[1, 2] = 1.0
    for j in range(2, n - 1):
        Ae[j, j + 1] = 1.0
    B = np.zeros((n, 1))
    B[1, 0] = 1.0
    Phi, _ = _zoh(Ae, B, T)
    L = np.array(d.L[0], float)
    assert L.shape == (n,)
    C = np.array([1.0, 0.0])
    Pp = Phi[:2, :2]
    obs = Pp - np.outer(L[:2], C @ Pp if form == "current" else C)
    assert np.allclose(np.real(np.poly(obs)), np.poly([np.exp(-60.0 * T)] * 2), rtol=0, atol=1e-12)
    g = L[2:] / L[1]                    # the UDE's gain on the observer's innovation
    filt = Phi[2:, 2:] - np.outer(g, Phi[1, 2:])
    assert np.allclose(np.real(np.poly(filt)), np.poly([np.exp(-T / tau)] * order), rtol=0,
                       atol=1e-12)
    Ce = np.zeros(n)
    Ce[0] = 1.0
    est = Phi - np.outer(L, Ce @ Phi if form == "current" else Ce)
    want = np.real(np.polymul(np.poly(np.exp(np.array([-8.0, -10.0]) * T)), np.poly(est)))
    got = _loop_polynomial(d, tmp_path)
    assert np.max(np.abs(got - want)) < 1e-9 * np.max(np.abs(want))
    # not the product eq. 37 would give
    naive = np.real(np.polymul(np.poly(np.exp(np.array([-8.0, -10.0, -60.0, -60.0]) * T)),
                               np.poly([np.exp(-T / tau)] * order)))
    assert np.max(np.abs(got - naive)) > 1e-6


# ------------------------------------------------------------------ the published reference
def _herbst_current_gains(w_o, T):
    """Herbst (2013), the current observer of second-order linear ADRC: all three poles
    at z = beta = exp(-w_o T)."""
    b = np.exp(-w_o * T)
    return np.array([1 - b ** 3, 1.5 * (1 - b) ** 2 * (1 + b) / T, (1 - b) ** 3 / T ** 2])


def _discrete_feedback(T, pole):
    """K with det(zI - Phi + Gamma K) = (z - exp(pole T))^2 on the ZOH double integrator
    (input y''): the polynomial's coefficients are affine in K, solved from three
    evaluations."""
    Phi = np.array([[1.0, T], [0.0, 1.0]])
    Gam = np.array([T * T / 2, T])

    def coeffs(K):
        return np.real(np.poly(Phi - np.outer(Gam, K)))[1:]
    c0 = coeffs(np.zeros(2))
    J = np.column_stack([coeffs(np.eye(2)[j]) - c0 for j in range(2)])
    want = np.real(np.poly([np.exp(pole * T)] * 2))[1:]
    return np.linalg.solve(J, want - c0)


def _reference_adrc(meas, T, b0=0.75, w_o=100.0, pole=-10.0):
    """u_k of the discrete current-form linear ADRC on a measurement sequence (setpoint 0)."""
    Phi = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
    Gam = np.array([b0 * T * T / 2, b0 * T, 0.0])
    L = _herbst_current_gains(w_o, T)
    K = _discrete_feedback(T, pole)
    zp = np.array([meas[0], 0.0, 0.0])
    out = []
    for y in meas:
        zc = zp + L * (y - zp[0])                  # correct with y_k
        u = (-K @ zc[:2] - zc[2]) / b0             # u_k from the corrected estimate
        zp = Phi @ zc + Gam * u                    # predict
        out.append(u)
    return np.array(out)


def library_controls(d, tmp_path, meas) -> np.ndarray:
    """``u_k`` of the compiled double library on a measurement sequence (setpoint 0; each
    ``update`` gets the ``u`` its ``output`` returned)."""
    lib = tmp_path / "lib"
    write_library(generate_library(d, "double"), lib)
    ctl = load_controller(lib)
    ref = np.zeros(len(d.controller.ref))
    assert ctl.init(meas[:1]) == 0
    got = []
    for y in meas:
        rc, u, _ = ctl.output([y], ref)
        assert rc == 0
        assert ctl.update([y], ref, u) == 0
        got.append(float(u[0]))
    return np.array(got)


@needs_cc
@pytest.mark.parametrize("T", [0.001, pytest.param(0.005, marks=pytest.mark.slow)])  # 5 ms: full suite
def test_current_eso_is_the_published_discrete_adrc(tmp_path, T):
    d = _design(double_integrator(), known_linear="none", structure="observer_iol_eso",
                sample_time=T, discretization="exact", outer={"poles": [-10.0, -10.0]},
                observer={"bandwidth": 100.0}, observer_form="current")
    assert np.allclose(np.array(d.L[0], float), _herbst_current_gains(100.0, T), rtol=1e-12)
    meas = np.cumsum(np.random.default_rng(7).normal(0.0, 0.01, 400))
    got = library_controls(d, tmp_path, meas)
    want = _reference_adrc(meas, T)
    assert np.max(np.abs(np.array(got) - want)) <= 1e-9 * np.max(np.abs(want))
    # the predictive form (u from an estimate that has not seen y_k) differs
    p = _design(double_integrator(), structure="observer_iol_eso", sample_time=T,
                discretization="exact", outer={"poles": [-10.0, -10.0]},
                observer={"bandwidth": 100.0}, observer_form="predictive")
    other = library_controls(p, tmp_path / "pred", meas)
    assert np.max(np.abs(other - want)) > 1e-3 * np.max(np.abs(want))


def test_estimator_poles_are_exactly_at_exp_minus_w_T():
    """The known figure: omega_o = 100, all three at exp(-0.1) (1 ms) and exp(-0.5) (5 ms)."""
    for T, beta in ((0.001, np.exp(-0.1)), (0.005, np.exp(-0.5))):
        d = _design(double_integrator(), structure="observer_iol_eso", sample_time=T,
                    discretization="exact", outer={"poles": [-10.0, -10.0]},
                    observer={"bandwidth": 100.0})
        Phi = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
        L = np.array(d.L[0], float)
        M = Phi - np.outer(L, Phi[0])
        assert np.allclose(np.real(np.poly(M)), np.poly([beta] * 3), rtol=0, atol=1e-12)


# ------------------------------------------------------------------ refusals
def test_exact_refusals():
    with pytest.raises(DesignError, match="iol_tdc"):
        _design(double_integrator(), structure="iol_tdc", discretization="exact")
    with pytest.raises(DesignError, match="observer_form applies to the observer structures"):
        _design(double_integrator(), structure="iol_udem", observer_form="current")
    with pytest.raises(DesignError, match="needs discretization = \"exact\""):
        _design(double_integrator(), structure="observer_iol_eso", observer_form="current",
                discretization="zoh")
    with pytest.raises(DesignError, match="observer_form 'late' is not one of current, predictive"):
        _design(double_integrator(), structure="observer_iol_eso", observer_form="late",
                discretization="exact")


@pytest.mark.parametrize("unit", ["s", "ms"])
def test_aliasing_sample_time_is_refused(unit):
    """A plant mode with omega T = pi: the sampled pair (Phi, C) is not observable. The
    refusal gives T in the plant's time unit."""
    osc = make_plant("osc", states=["y", "v"], inputs=["u"], outputs=["y"],
                     dynamics={"y": "v", "v": "-400*y + u"}, time_unit=unit)
    T = float(np.pi / 20.0)
    with pytest.raises(DesignError, match="alias") as exc:
        _design(osc, structure="observer_iol_eso", discretization="exact",
                sample_time=T, outer={"poles": [-2.0, -2.0]},
                observer={"bandwidth": 10.0})
    assert f"at T = {T:g} {unit} the sampled" in str(exc.value)


def test_command_line_options(capsys):
    """``--discretization exact`` and ``--observer-form``: one line ``error: ...`` and exit 2
    where they do not apply; the design text names the exact design and its form."""
    from ude_design.cli import main
    plant = str(EXAMPLES / "two_tanks.toml")
    for argv, text in (
            (["--structure", "iol_tdc", "--discretization", "exact"], "does not apply to iol_tdc"),
            (["--observer-form", "late"], "--observer-form must be one of current, predictive"),
            (["--structure", "iol_udem", "--observer-form", "current"], "observer_form applies to"),
            (["--observer-form", "current", "--discretization", "zoh"], "needs discretization")):
        code = main(["design", plant, *argv])
        err = capsys.readouterr().err
        assert code == 2 and err.count("\n") == 1 and err.startswith("error: ") and text in err, err
    assert main(["design", plant, "--structure", "observer_iol_eso", "--discretization", "exact",
                 "--observer-form", "predictive"]) == 0
    out = capsys.readouterr().out
    assert "exact" in out.splitlines()[0]
    assert "discrete ESO gains L = " in out and "predictive form" in out


@needs_cc
@pytest.mark.parametrize("T", [0.001, pytest.param(0.005, marks=pytest.mark.slow)])  # 5 ms: full suite
def test_float_builds_pass_the_float_adequacy_check(T):
    """The float library of an exact design replays the PIL sequence within the bounds."""
    from ude_design.verify.host import float_adequacy
    d = _design(spring(), structure=ESO, sample_time=T, discretization="exact",
                outer={"poles": [-8.0, -10.0]}, observer={"bandwidth": 60.0})
    ok, reason = float_adequacy(d)
    assert ok and not reason, reason


@needs_cc
@pytest.mark.parametrize("form", ["current", "predictive"])
def test_a_bad_measurement_predicts_without_correction(tmp_path, form):
    """With a non-finite measurement the estimate is not corrected: ``update`` advances
    ``zp`` by the ZOH model alone, ``Phi zp + Gamma b0 u_applied``."""
    T = 0.002
    d = _design(double_integrator(), structure=ESO, sample_time=T, discretization="exact",
                outer={"poles": [-10.0, -10.0]}, observer={"bandwidth": 100.0}, observer_form=form)
    write_library(generate_library(d, "double"), tmp_path / "lib")
    ctl = load_controller(tmp_path / "lib")
    ctl.init([0.1])
    s0 = np.array([0.1, -0.3, 0.7])
    ua = np.array([0.4])
    ctl.set_x(s0)
    rc = ctl.update([np.nan], np.zeros(3), ua)
    assert rc & 1                                   # ERR_MEAS
    Ae = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    Phi, Gam = _zoh(Ae, np.array([[0.0], [0.75], [0.0]]), T)
    assert np.allclose(ctl.x, Phi @ s0 + Gam[:, 0] * ua[0], rtol=0, atol=1e-12)


def test_a_case_overrides_the_method_and_the_form(tmp_path):
    """``discretization`` and ``observer_form`` of a ``[[simulation.cases]]`` entry design
    that case exactly."""
    from ude_design.design.load import design_of
    from ude_design.model.plantfile import load_plant_file
    from ude_design.sim.scenario import cases_from_table
    text = (EXAMPLES / "two_tanks.toml").read_text() + (
        '\n[[simulation.cases]]\nname = "exact"\ndiscretization = "exact"\n'
        'observer_form = "predictive"\nstructure = "observer_iol_eso"\n')
    path = tmp_path / "tanks.toml"
    path.write_text(text)
    pf = load_plant_file(path)
    (case,) = [c for c in cases_from_table(pf.simulation, pf.plant) if c.name == "exact"]
    assert case.overrides["observer_form"] == "predictive"
    d = design_of(pf, **case.overrides)
    assert (d.discretization, d.observer_form, d.structure) == ("exact", "predictive",
                                                                "observer_iol_eso")


def test_another_structure_drops_the_observer_form():
    """``--structure`` of a structure without an observer drops the file's observer_form
    (as it drops the observer table); given explicitly it is refused."""
    spec = DesignSpec(structure=ESO, discretization="exact", observer_form="predictive")
    assert spec.with_overrides(structure="iol_udem").observer_form is None
    assert spec.with_overrides(structure="observer_iol_udem").observer_form == "predictive"
    d = _design(double_integrator(), **vars(spec.with_overrides(structure="iol_udem")))
    assert d.observer_form is None and d.discretization == "exact"
    with pytest.raises(DesignError, match="observer_form applies to"):
        _design(double_integrator(),
                **vars(spec.with_overrides(structure="iol_udem", observer_form="current")))
