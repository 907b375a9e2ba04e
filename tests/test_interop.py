"""python-control interop: the nonlinear sampled-data loop as a NonlinearIOSystem."""


import control
import numpy as np
import pytest

from ude_design.sim.interop import closed_loop_iosystem, initial_state, linear_loops
from ude_design.sim.scenario import scenario_from_table, with_duration
from ude_design.sim.simulate import simulate

from spectra import assert_same_eigs


@pytest.fixture(scope="module")
def wing_rock(builtin_design):
    return builtin_design("wing-rock")


def test_iosystem_is_discrete_at_the_sample_time(wing_rock):
    _, d, _ = wing_rock
    sys_ = closed_loop_iosystem(d)
    assert isinstance(sys_, control.NonlinearIOSystem)
    assert sys_.dt == d.sample_time
    assert sys_.ninputs == 3 and sys_.noutputs == 2 and sys_.nstates == 2 + 3


def test_iosystem_reproduces_the_c_loop(wing_rock):
    # Two implementations of the same sampled loop: python-control stepping the
    # lambdify reference controller and a Python RK4, against the generated C in
    # the C harness. They must agree to rounding.
    pf, d, _ = wing_rock
    sc = with_duration(scenario_from_table(pf.simulation, pf.plant), 0.5)
    res = simulate(d, sc)
    sys_ = closed_loop_iosystem(d, which=sc.plant, substeps=sc.substeps)
    N = len(res.t)
    ref = res.ref.T
    resp = control.input_output_response(sys_, res.t, ref, initial_state(d, sc.initial_state, sc.plant))
    y = np.asarray(resp.outputs)
    assert np.max(np.abs(y[0] - res.y[:, 0])) < 1e-9
    assert np.max(np.abs(y[1] - res.u[:, 0])) < 1e-9 * np.max(np.abs(res.u))
    assert N == 500


def test_linear_loops_match_the_stability_analysis(wing_rock):
    _, d, st = wing_rock
    loops = linear_loops(d)
    for key, expected in (("implemented", st.implemented),
                          ("implemented_true_plant", st.implemented_true_plant)):
        # observer and filter poles at -100 (double roots): within rounding of a repeated root
        assert_same_eigs(control.poles(loops[key]), expected, rel=1e-8)
