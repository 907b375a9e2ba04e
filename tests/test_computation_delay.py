"""``[design].computation_delay = 1``: the u computed at sample k is applied at k+1.

* Exact designs are designed on the model augmented with the held input. The maps are
  read out of the compiled double library (tests/test_exact_discrete.py's way) and the
  loop is closed with the ZOH model of the nominal chain whose input over sample ``k``
  is the controller's held input: the characteristic polynomial must be ``z^m prod(z -
  exp(p T))`` over every requested pole, coefficient by coefficient.
* The current-form ESO with the delay is checked against a predictor written here from
  the published current observer (Miklosovic, Radke and Gao 2006; Herbst 2013): the
  state feedback applied to the one-step prediction ``Phi z_c + Gamma b0 u_(k-1)``.
* An emulated design does not know of the delay; its sampled loop, its margins (the
  phase margin falls by ``w_c T``, the gain crossover does not move) and the
  simulation include it. The references are computed here from the C's own maps and
  python-control's margins.
"""
from __future__ import annotations

import math
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from ude_design.codegen.clib import load_controller
from ude_design.codegen.export import generate_library, write_library
from ude_design.design.spec import DesignSpec, design
from ude_design.design.stability import analyze_stability
from ude_design.errors import DesignError, SimulationError
from ude_design.model.analysis import analyze
from ude_design.sim.scenario import cases_from_table, scenario_from_table
from ude_design.sim.simulate import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
import test_exact_discrete as ex  # noqa: E402  (the shared plants and the map reader)

needs_cc = ex.needs_cc

CASES = {
    "di-eso-current": (ex.double_integrator, {"known_linear": "none",
                                              "outer": {"poles": [-10.0, -10.0]},
                                              "observer": {"bandwidth": 100.0}}),
    "di-eso-predictive": (ex.double_integrator, {"outer": {"poles": [-10.0, -10.0]},
                                                 "observer": {"bandwidth": 100.0},
                                                 "observer_form": "predictive"}),
    "spring-eso-paper-realisation": (ex.spring, {"outer": {"poles": [-8.0, -10.0]},
                                                 "observer": {"bandwidth": 80.0},
                                                 "ude": {"realisation": "paper"}}),
    "spring-udem-implemented": (ex.spring, {"structure": "observer_iol_udem",
                                            "outer": {"poles": [-8.0, -10.0]},
                                            "observer": {"implemented_poles": [-60.0, -70.0, -80.0]}}),
    "spring-udem-papers-meaning": (ex.spring, {"structure": "observer_iol_udem",
                                               "outer": {"poles": [-8.0, -10.0]},
                                               "observer": {"poles": [-60.0, -60.0]},
                                               "ude": {"tau": 0.02, "order": 2}}),
    "spring-iol_udem-order2": (ex.spring, {"structure": "iol_udem",
                                           "outer": {"poles": [-8.0, -10.0]},
                                           "ude": {"tau": 0.02, "order": 2}}),
    "di-iol": (ex.double_integrator, {"structure": "iol", "outer": {"poles": [-10.0, -12.0]}}),
    "di-iol_ude": (ex.double_integrator, {"structure": "iol_ude", "outer": {"poles": [-10.0, -12.0]},
                                          "ude": {"tau": 0.02}}),
    "mixed-eso": (ex.mixed, {"outer": [{"poles": [-6.0, -7.0]}, {"poles": [-5.0]}],
                             "observer": [{"bandwidth": 60.0}, {"bandwidth": 40.0}]}),
    "mixed-iol_udem": (ex.mixed, {"structure": "iol_udem",
                                  "outer": [{"poles": [-6.0, -7.0]}, {"poles": [-5.0]}],
                                  "ude": [{"tau": 0.02, "order": 2}, {"tau": 0.03}]}),
}


def _design(plant, known_linear="jacobian", **table):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return design(analyze(plant, known_linear=known_linear), DesignSpec(**table))


def _target(d) -> np.ndarray:
    """``z^m prod (z - exp(p T))``: every requested pole (as for delay 0) and one pole at
    z = 0 per input; here with the papers-meaning observer of observer_iol_udem, whose
    implemented estimator is not the product, the estimator from its gain."""
    return np.polymul(ex._target(d), np.poly(np.zeros(d.plant.m)))


def _delayed_loop(d, tmp_path) -> np.ndarray:
    """The loop of the C's maps with the ZOH chain whose input over sample k is the
    controller's held input ``p_k`` (its last m states): what the firmware writes at the
    tick is the u it passed to update() one sample earlier."""
    Cs, Dm, Ad, Bm, Bu = ex._maps(d, tmp_path)
    A, B, M = ex._chain(d)
    Phi, Gam = ex._zoh(A, B, d.sample_time)
    ns, m = Ad.shape[0], B.shape[1]
    Ep = np.zeros((m, ns))
    Ep[:, ns - m:] = np.eye(m)
    top = np.hstack([Phi, Gam @ Ep])
    bot = np.hstack([(Bm + Bu @ Dm) @ M, Ad + Bu @ Cs])
    return np.vstack([top, bot])


@needs_cc
@pytest.mark.parametrize("T", [0.001, pytest.param(0.005, marks=pytest.mark.slow)])  # 5 ms: full suite
@pytest.mark.parametrize("case", list(CASES))
def test_exact_design_places_the_delay_pole_at_zero(tmp_path, case, T):
    plant, table = CASES[case]
    table = dict(table)
    table.setdefault("structure", ex.ESO)
    d = _design(plant(), sample_time=T, discretization="exact", computation_delay=1, **table)
    assert d.computation_delay == 1
    if "papers-meaning" in case:
        # the implemented estimator of the paper's meaning is not the product of the sets
        # (test_exact_discrete.py): its polynomial from the discrete gain, here z^m x that
        # x the outer poles
        a = np.array(d.analysis.ude_form.a_bar[0], float)
        n = 2 + 2
        Ae = np.zeros((n, n))
        Ae[0, 1], Ae[1, :2], Ae[1, 2], Ae[2, 3] = 1.0, a, 1.0, 1.0
        Phi, _ = ex._zoh(Ae, np.zeros((n, 1)), T)
        L = np.array(d.L[0], float)
        Ce = np.eye(n)[0]
        est = Phi - np.outer(L, Ce @ Phi)
        want = np.polymul(np.polymul(np.poly(np.exp(np.array([-8.0, -10.0]) * T)), np.poly(est)),
                          [1.0, 0.0])
    else:
        want = _target(d)
    got = np.real(np.poly(_delayed_loop(d, tmp_path)))
    assert got.shape == want.shape
    assert np.max(np.abs(got - want)) < 1e-9 * np.max(np.abs(want)), (got, want)
    # the design without the delay, in the same delayed loop, does not place them (the
    # comparison can fail)
    d0 = _design(plant(), sample_time=T, discretization="exact", **table)
    Cs, Dm, Ad, Bm, Bu = ex._maps(d0, tmp_path / "d0")
    A, B, M = ex._chain(d0)
    Phi, Gam = ex._zoh(A, B, T)
    ns, m = Ad.shape[0], B.shape[1]
    D0 = np.block([[Phi, np.zeros((A.shape[0], ns)), Gam],
                   [(Bm + Bu @ Dm) @ M, Ad + Bu @ Cs, np.zeros((ns, m))],
                   [Dm @ M, Cs, np.zeros((m, m))]])
    assert np.max(np.abs(np.real(np.poly(D0)) - want)) > 1e-6


def _reference_delayed_adrc(meas, T, b0=0.75, w_o=100.0, pole=-10.0):
    """u_k of the current-form discrete linear ADRC with a one-sample computation delay
    (setpoint 0): Herbst's current-observer gains and the feedback solved from its
    polynomial (tests/test_exact_discrete.py), the correction with y_k, the one-step
    prediction with the input the plant gets over sample k (u_(k-1), 0 at the
    start) and the state feedback on that prediction."""
    L = ex._herbst_current_gains(w_o, T)
    Phi = np.array([[1.0, T, T * T / 2], [0.0, 1.0, T], [0.0, 0.0, 1.0]])
    Gam = np.array([b0 * T * T / 2, b0 * T, 0.0])
    K = ex._discrete_feedback(T, pole)
    zp = np.array([meas[0], 0.0, 0.0])
    held, out = 0.0, []
    for y in meas:
        zc = zp + L * (y - zp[0])
        zq = Phi @ zc + Gam * held                 # the estimate at k+1, when u_k acts
        u = (-K @ zq[:2] - zq[2]) / b0
        zp, held = zq, u
        out.append(u)
    return np.array(out)


@needs_cc
@pytest.mark.parametrize("T", [0.001, pytest.param(0.005, marks=pytest.mark.slow)])  # 5 ms: full suite
def test_delayed_current_eso_is_the_published_adrc_with_a_predictor(tmp_path, T):
    d = _design(ex.double_integrator(), known_linear="none", structure="observer_iol_eso",
                sample_time=T, discretization="exact", outer={"poles": [-10.0, -10.0]},
                observer={"bandwidth": 100.0}, computation_delay=1)
    meas = np.cumsum(np.random.default_rng(11).normal(0.0, 0.01, 400))
    got = ex.library_controls(d, tmp_path, meas)   # update() gets the u output() returned
    want = _reference_delayed_adrc(meas, T)
    assert np.max(np.abs(got - want)) <= 1e-9 * np.max(np.abs(want))


def _c_maps_loop(d, tmp_path, delay: int):
    """The sampled chain loop of an emulated design's C, with ``delay`` samples between
    the u computed and the plant; and the loop broken at the plant input (python-control,
    SISO)."""
    import control
    Cs, Dm, Ad, Bm, Bu = ex._maps(d, tmp_path)
    A, B, M = ex._chain(d)
    Phi, Gam = ex._zoh(A, B, d.sample_time)
    n, ns = A.shape[0], Ad.shape[0]
    if delay:
        D = np.block([[Phi, np.zeros((n, ns)), Gam],
                      [(Bm + Bu @ Dm) @ M, Ad + Bu @ Cs, np.zeros((ns, 1))],
                      [Dm @ M, Cs, np.zeros((1, 1))]])
    else:
        D = np.block([[Phi + Gam @ Dm @ M, Gam @ Cs], [(Bm + Bu @ Dm) @ M, Ad + Bu @ Cs]])
    T = d.sample_time
    P = control.ss(Phi, Gam, M, np.zeros((1, 1)), T)
    K = control.ss(Ad + Bu @ Cs, Bm + Bu @ Dm, Cs, Dm, T)
    L = -K * P
    if delay:
        L = L * control.ss(np.zeros((1, 1)), np.ones((1, 1)), np.ones((1, 1)), np.zeros((1, 1)), T)
    return D, L


@needs_cc
def test_emulated_design_analyses_the_delay(tmp_path):
    """zoh emulation of the spring's ESO at T = 2 ms: the analysis's sampled set is the
    C's loop with the delay; the headline (sampled) phase margin falls by w_c T."""
    import control
    T = 0.002
    kw = dict(structure="observer_iol_eso", sample_time=T, discretization="zoh",
              outer={"poles": [-8.0, -10.0]}, observer={"bandwidth": 60.0})
    d0 = _design(ex.spring(), **kw)
    d1 = _design(ex.spring(), computation_delay=1, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s0, s1 = analyze_stability(d0), analyze_stability(d1)
    D1, L1 = _c_maps_loop(d1, tmp_path / "d1", 1)
    want = np.real(np.poly(D1))
    got = np.real(np.poly(np.array(s1.discrete, complex)))
    assert got.shape == want.shape
    assert np.max(np.abs(got - want)) < 1e-9 * np.max(np.abs(want))
    assert len(s1.discrete) == len(s0.discrete) + 1
    # the same C: the delay is analysed, not designed
    assert np.allclose(ex._maps(d0, tmp_path / "a")[0], ex._maps(d1, tmp_path / "b")[0],
                       rtol=0, atol=0)
    _, L0 = _c_maps_loop(d0, tmp_path / "d0", 0)
    gm0, pm0, _, _, wc0, _ = control.stability_margins(L0)
    gm1, pm1, _, _, wc1, _ = control.stability_margins(L1)
    assert abs(wc1 - wc0) <= 1e-6 * wc0                  # |z^-1| = 1 on the circle
    assert abs(pm1 - (pm0 - wc0 * T * 180 / math.pi)) < 1e-5 * pm0
    m0, m1 = s0.margins, s1.margins
    assert m0["computation_delay"] == 0 and m1["computation_delay"] == 1
    assert abs(m0["phase_deg"] - pm0) < 1e-5 * pm0
    assert abs(m1["phase_deg"] - pm1) < 1e-5 * pm1
    assert m1["phase_deg"] < m0["phase_deg"] - 1.0
    # every emulation's largest stable sample time includes the delay: smaller
    for k, v in s1.max_stable_sample_time.items():
        assert 0 < v < s0.max_stable_sample_time[k], k


@needs_cc
def test_the_simulation_applies_the_u_of_the_sample_before(tmp_path):
    """The double integrator (nominal = true), exact ESO with the delay, cold start: the
    simulated output is the recursion of the C library and the ZOH plant whose input over
    sample k is the u computed at k-1 (0 over the first), to rounding. RK4 is exact for
    the double integrator under a held input."""
    T = 0.005
    plant = ex.double_integrator()
    d = _design(plant, known_linear="none", structure="observer_iol_eso", sample_time=T,
                discretization="exact", outer={"poles": [-10.0, -10.0]},
                observer={"bandwidth": 100.0}, computation_delay=1)
    sc = scenario_from_table({"duration": 0.5, "initial_state": {"y": 0.1, "v": 0.0},
                              "start": "cold", "plant": "nominal", "reference": "0"}, plant)
    res = simulate(d, sc, precision="double")
    lib = tmp_path / "lib"
    write_library(generate_library(d, "double"), lib)
    ctl = load_controller(lib)
    Phi = np.array([[1.0, T], [0.0, 1.0]])
    Gam = np.array([0.75 * T * T / 2, 0.75 * T])
    x, held = np.array([0.1, 0.0]), 0.0
    ys, us = [], []
    assert ctl.init([x[0]]) == 0
    for _ in range(len(res.t)):
        ys.append(x[0])
        rc, u, _ = ctl.output([x[0]], np.zeros(3))
        assert rc == 0
        assert ctl.update([x[0]], np.zeros(3), u) == 0
        us.append(held)                        # what the plant gets over this sample
        x = Phi @ x + Gam * held
        held = float(u[0])
    ys, us = np.array(ys), np.array(us)
    assert np.max(np.abs(res.y[:, 0] - ys)) <= 1e-9 * np.max(np.abs(ys))
    assert np.max(np.abs(res.u[:, 0] - us)) <= 1e-9 * np.max(np.abs(us))
    assert res.u[0, 0] == 0.0 and res.u[1, 0] != 0.0


@needs_cc
def test_host_verification_closes_the_loop_with_the_delay(tmp_path):
    """verify's closed loop (the C in the batched harness, the reference controller on
    the Python plant) with the delay: both are the recursion of the C library and the
    exact ZOH plant that gets the u of the sample before, as the simulation above."""
    from ude_design.verify.host import _closed_loop_runs
    T = 0.005
    plant = ex.double_integrator()
    d = _design(plant, known_linear="none", structure="observer_iol_eso", sample_time=T,
                discretization="exact", outer={"poles": [-10.0, -10.0]},
                observer={"bandwidth": 100.0}, computation_delay=1)
    lib = tmp_path / "lib"
    write_library(generate_library(d, "double"), lib)
    ctl = load_controller(lib)
    N, x0 = 100, np.array([0.1, 0.0])
    (c_run, ref_run), diverged = _closed_loop_runs(d, ctl, "nominal", None, x0, np.zeros(3), N,
                                                   4, "cold")
    assert not diverged
    Phi = np.array([[1.0, T], [0.0, 1.0]])
    Gam = np.array([0.75 * T * T / 2, 0.75 * T])
    x, held, ys, us = x0.copy(), 0.0, [], []
    probe = load_controller(lib)
    assert probe.init([x[0]]) == 0
    for _ in range(N):
        ys.append(x[0])
        rc, u, _ = probe.output([x[0]], np.zeros(3))
        assert rc == 0 and probe.update([x[0]], np.zeros(3), u) == 0
        us.append(float(u[0]))                  # the u computed at k (applied at k + 1)
        x = Phi @ x + Gam * held
        held = float(u[0])
    ys, us = np.array(ys), np.array(us)
    for U, Y, _D in (c_run, ref_run):
        assert np.max(np.abs(Y[:, 0] - ys)) <= 1e-9 * np.max(np.abs(ys))
        assert np.max(np.abs(U[:, 0] - us)) <= 1e-8 * np.max(np.abs(us))


def test_bad_values_are_refused():
    for bad in (2, -1, True, 0.5, "1"):
        with pytest.raises(DesignError, match=r"computation_delay must be 0 or 1"):
            DesignSpec(computation_delay=bad)
    with pytest.raises(DesignError, match=r"computation_delay must be 0 or 1"):
        DesignSpec.from_table({"computation_delay": 3})
    assert DesignSpec.from_table({"computation_delay": 1}).computation_delay == 1


def test_a_case_overrides_the_delay():
    plant = ex.double_integrator()
    [case] = cases_from_table({"duration": 1.0, "cases": [
        {"name": "late", "computation_delay": 1}]}, plant)
    assert case.overrides == {"computation_delay": 1}
    spec = DesignSpec().with_overrides(**case.overrides)
    assert spec.computation_delay == 1
    with pytest.raises((DesignError, SimulationError), match="computation_delay"):
        DesignSpec().with_overrides(computation_delay=2)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("ude-design") is None, reason="ude-design not installed")
def test_cli_refuses_a_bad_delay_in_one_line():
    ex_file = ex.EXAMPLES / "dc_motor.toml"
    p = subprocess.run(["ude-design", "design", str(ex_file), "--computation-delay", "2"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "--computation-delay must be 0 or 1" in p.stderr
    assert "Traceback" not in p.stderr


@needs_cc
@pytest.mark.parametrize("structure", ["observer_iol_eso", "iol_udem"])
def test_float_builds_of_delayed_designs_pass_the_float_check(structure):
    """The float library of an exact design with the delay, replayed against the double
    one on the design's scenario, within the float-adequacy bounds."""
    from ude_design.verify.host import float_adequacy
    plant = ex.double_integrator()
    extra = {"observer": {"bandwidth": 100.0}} if structure == "observer_iol_eso" else \
        {"ude": {"tau": 0.01}}
    d = _design(plant, known_linear="none", structure=structure, sample_time=0.002,
                discretization="exact", outer={"poles": [-10.0, -10.0]}, computation_delay=1,
                **extra)
    sc = scenario_from_table({"duration": 1.0, "reference": "0.5"}, plant)
    ok, why = float_adequacy(d, sc)
    assert ok, why
