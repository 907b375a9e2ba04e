"""One class per simulated campaign sample (docs/robustness.md, "Classes"), each on a
first-order plant whose number is known in closed form, and the answers that stay inside
the grid that was tried."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from ude_design.sim.robustness.campaign import run_campaign

# x' = -x + u: holding x = r needs u = r (b_ratio = 1); with the true input gain
# b_ratio, u = r / b_ratio. Against the limit |u| <= 3 the setpoint r = 2 is
# infeasible for b_ratio < 2/3, whatever the controller.
FIRST_ORDER = """
name = "fo"
[plant]
states = ["x"]
inputs = ["u"]
outputs = ["x"]
operating_point = { x = 0.0 }
operating_input = { u = 0.0 }
[plant.dynamics]
x = "-x + u"
[design]
structure = "iol_ude"
outer = { poles = [-5.0] }
ude = { tau = 0.05 }
sample_time = 0.001
saturation = { min = -3.0, max = 3.0 }
[simulation]
plant = "true"
duration = 4.0
transient = 2.0
initial_state = { x = 0.0 }
reference = "REFERENCE"
"""


def _campaign(tmp_path, text, table):
    warnings.simplefilter("ignore")
    path = tmp_path / "fo.toml"
    path.write_text(text + "\n[robustness]\n" + table)
    return run_campaign(str(path), tmp_path / "out", workers=1)


@pytest.mark.slow
def test_a_setpoint_out_of_reach_is_infeasible_with_the_input_it_needs(tmp_path):
    # Euler: the answers checked below include the continuous loop's b_ratio interval,
    # which an exact design does not have.
    text = FIRST_ORDER.replace("REFERENCE", "2").replace(
        "sample_time = 0.001\n", 'sample_time = 0.001\ndiscretization = "euler"\n')
    assert 'discretization = "euler"' in text
    res = _campaign(tmp_path, text,
                    "[robustness.grid]\nb_ratio = { min = 0.4, max = 1.6, points = 7 }\n")
    for rec in res.samples:
        br = rec["parameters"]["b_ratio"]
        (u,) = rec["equilibrium_input"]
        assert u == pytest.approx(2.0 / br, rel=1e-9)
        if 2.0 / br > 3.0:                                  # b_ratio 0.4 and 0.6
            assert rec["sim_verdict"] == "infeasible", rec
        else:
            assert rec["sim_verdict"] == "converged", rec
    sm = res.summary
    assert sm["sim_verdicts"]["infeasible"] == 2 and sm["sim_verdicts"]["converged"] == 5
    assert sm["stable"] == 5 and sm["stable_fraction"] == pytest.approx(5 / 7)
    assert sm["meets_spec_fraction"] == pytest.approx(5 / 7)
    # the simulated b_ratio interval starts where the input saturates: b_ratio = 2/3
    br = sm["answers"]["b_ratio"]
    assert br["simulated"][0] == pytest.approx(2 / 3, rel=0.005)
    assert br["simulated_grid_edge"] == [False, False]
    # the continuous loop is stable over all of [1e-3, 1e3] that the linear scan tried, and
    # no delay on the simulated grid destabilises the loop: each end is its grid's edge
    assert br["linear_continuous"] == [1e-3, 1e3] and br["linear_continuous_grid_edge"] == [True, True]
    dl = sm["answers"]["delay"]
    assert dl["simulated_grid_edge"] is True and dl["simulated_s"] == dl["simulated_grid"][-1]
    from ude_design.report.robustness import answer_lines
    text = "\n".join(answer_lines(res))
    assert "continuous loop [<= 0.00100 (grid edge), >= 1000 (grid edge)]" in text
    assert f"(quarter-sample grid) >= {dl['simulated_s']:.4g} s (grid edge)" in text
    assert "> 1000" not in text and "< 0.001" not in text


@pytest.mark.slow
def test_a_sine_beyond_the_actuator_is_saturated(tmp_path):
    # r = 4 sin(t) needs u = r' + r = 4 sqrt(2) sin(t + pi/4): beyond |u| <= 3 wherever
    # |sin| > 3 / (4 sqrt 2) = 0.530, a share 1 - (2/pi) asin(0.530) = 64.4 % of the time
    # (more once the error builds up). Not a constant setpoint: feasibility is not judged.
    share = 100 * (1 - 2 / math.pi * math.asin(3 / (4 * math.sqrt(2))))
    assert share == pytest.approx(64.4, abs=0.1)
    res = _campaign(tmp_path, FIRST_ORDER.replace("REFERENCE", "4*sin(t)").replace(
        "duration = 4.0", "duration = 12.566370614359172").replace("transient = 2.0", "transient = 3.0"),
        "[robustness.grid]\nb_ratio = { min = 0.95, max = 1.05, points = 2 }\n")
    for rec in res.samples:
        assert rec["sim_verdict"] == "saturated", rec
        assert rec["saturated_percent"] >= share - 5 and rec["equilibrium_input"] is None
    assert res.summary["stable"] == 0 and res.summary["sim_verdicts"]["saturated"] == 2


# x' = u with |u| <= 1 and a proportional loop of gain k = 500 behind a delay of
# tau = 0.02 s: the linear loop is unstable (k tau = 10 > pi/2), the input sits on its
# limits, and the loop becomes the relay x' = -sign(x(t - tau)): a triangle wave of
# amplitude tau (U = 1) and period 4 tau, self-sustained, under a constant setpoint.
INTEGRATOR = """
name = "integ"
[plant]
states = ["x"]
inputs = ["u"]
outputs = ["x"]
operating_point = { x = 0.0 }
operating_input = { u = 0.0 }
[plant.dynamics]
x = "u"
[design]
structure = "iol"
outer = { poles = [-500.0] }
sample_time = 0.0005
saturation = { min = -1.0, max = 1.0 }
[simulation]
plant = "true"
duration = 2.0
transient = 1.0
initial_state = { x = 0.05 }
reference = "0"
[robustness]
[robustness.grid]
b_ratio = { min = 0.95, max = 1.05, points = 2 }
[robustness.effects]
delay = 0.02
"""


@pytest.mark.slow
def test_a_relay_oscillation_is_a_limit_cycle(tmp_path):
    warnings.simplefilter("ignore")
    path = tmp_path / "integ.toml"
    path.write_text(INTEGRATOR)
    res = run_campaign(str(path), tmp_path / "out", workers=1)
    for rec in res.samples:
        br = rec["parameters"]["b_ratio"]
        assert rec["linear_stable"] is False
        assert rec["sim_verdict"] == "limit_cycle", rec
        assert rec["saturated_percent"] > 50         # on its limits, but oscillating
        # the amplitude of the relay's triangle wave: b_ratio U tau (plus the linear band
        # U/k and a sample)
        assert rec["max_abs_error_after_transient"] == pytest.approx(0.02 * br, rel=0.15)
    assert res.summary["stable"] == 0


def test_the_class_rule_tells_a_limit_cycle_from_a_forced_response():
    from ude_design.sim.robustness.context import sim_outcomes
    from ude_design.sim.robustness.runner import ScenarioArrays
    N = 400
    sa = ScenarioArrays(N=N, substeps=1, T=0.01, x0=np.zeros(1), ref=np.zeros((N, 1)),
                        after=np.ones(N, np.uint8), u0=np.zeros(1), ref_scale=0.0, ref_max=0.0)
    # three samples with the same oscillating error (an envelope 0.1 on an initial 0.2):
    # one that may be a limit cycle, one of a time-varying plant (forced, eq. 55), one
    # one on a limit 60 % of the last quarter with a steady error (no turns); and one
    # within the 5 % band
    raw = {"completed": np.full(4, N), "diverged": np.zeros(4), "e0": np.full(4, 0.2),
           "last_quarter": np.array([0.1, 0.1, 0.1, 0.009]),
           "third_quarter": np.array([0.1, 0.1, 0.1, 0.01]),
           "sat_last": np.array([0, 0, 60, 0]), "turns_last": np.array([12, 12, 0, 12]),
           "max_err_after": np.full(4, 0.1), "sumsq_err": np.ones(4), "peak_u": np.ones(4)}
    out = sim_outcomes(raw, sa, 1, cycle_possible=np.array([True, False, True, True]))
    assert list(out["verdict"]) == ["limit_cycle", "bounded", "saturated", "converged"]
    # a decaying error (the last quarter below 0.8 of the third) is no limit cycle
    raw2 = dict(raw, last_quarter=np.full(4, 0.05))
    assert sim_outcomes(raw2, sa, 1, cycle_possible=np.ones(4, bool))["verdict"][0] == "bounded"
