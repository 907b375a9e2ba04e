"""The transient checks of the simulated verdict ([simulation.checks], ude_design/sim/checks.py),
each on a plant of its own with the number worked out by hand."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ude_design.errors import SimulationError


#: The transient checks read the simulation alone; the host verification that ``run``
#: also does is shortened (step equivalence and closed loop 1000 samples each, not
#: 10000 and 5000: the documented shortening keys), which changes none of the checks.
VERIFY_SHORT = "\n[verify]\nclosed_loop_samples = 1000\n"


def _run(text, tmp_path, **kw):
    from ude_design.run import run_main
    path = tmp_path / "plant.toml"
    assert "[verify]" not in text
    path.write_text(text + VERIFY_SHORT)
    out = tmp_path / "out"
    summary = run_main(str(path), out, progress=lambda *a: None, target=False,
                       precision="double", verify_samples=1000, **kw)
    return summary, json.loads((out / "summary.json").read_text())


def _check(summary, check, signal="x", case="main"):
    (c,) = [c for c in summary["simulation_checks"]
            if c["check"] == check and c["signal"] == signal and c["case"] == case]
    return c


# x'' = u, outer poles -3 +- j sqrt(91): damping 3/10 = 0.3. A step from rest overshoots
# by exp(-pi zeta / sqrt(1 - zeta^2)) = 37.2 % of the step (a second-order loop without
# a zero); at damping 0.6 (poles -6 +- 8j) by 9.48 %.
DOUBLE_INTEGRATOR = """
name = "dint"
[plant]
states = ["x", "v"]
inputs = ["u"]
outputs = ["x"]
operating_point = { x = 0.0, v = 0.0 }
[plant.dynamics]
x = "v"
v = "u"
[design]
structure = "iol_udem"
outer = { poles = POLES }
ude = { tau = 0.005 }
sample_time = 0.0005
[simulation]
plant = "nominal"
duration = 4.0
transient = 2.0
initial_state = { x = 0.0, v = 0.0 }
reference = { preset = "step", amplitude = 1.0 }
"""


def _overshoot(zeta):
    return 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2))


@pytest.mark.slow
def test_overshoot_of_an_underdamped_loop_warns_with_its_number(tmp_path):
    text = DOUBLE_INTEGRATOR.replace("POLES", "[[-3.0, 9.539392014169456], [-3.0, -9.539392014169456]]")
    summary, on_disk = _run(text, tmp_path)
    c = _check(on_disk, "overshoot")
    assert c["value"] == pytest.approx(_overshoot(0.3), abs=0.5)      # 37.2 %
    assert c["threshold"] == 25 and c["passed"] is False
    assert c["scale"] == pytest.approx(1.0)                 # |y(0) - r(0)| = 1, no travel
    assert summary["verdict"] == "WARN"
    (reason,) = [r for r in summary["reasons"] if "overshoots" in r]
    assert reason.startswith("case main: x overshoots its final value 1 by 0.37")
    assert "% of its 1 scale) at" in reason
    # the peak of a second-order step: t = pi / w_d = pi / 9.539 s = 0.329 s
    assert c["at_s"] == pytest.approx(math.pi / 9.539392014169456, abs=0.01)


@pytest.mark.slow
def test_a_well_damped_loop_passes_the_overshoot_check(tmp_path):
    summary, _ = _run(DOUBLE_INTEGRATOR.replace("POLES", "[[-6.0, 8.0], [-6.0, -8.0]]"), tmp_path)
    c = _check(summary, "overshoot")
    assert c["value"] == pytest.approx(_overshoot(0.6), abs=0.5) and c["passed"]   # 9.48 %
    assert summary["verdict"] == "PASS", summary["reasons"]


# x' = u - L with the load L unknown to the nominal model (L = 0 there, 10 in the true
# plant), held at its setpoint x = 1 from x(0) = 1. The controller starts with
# d_hat = 0 (the nominal operating input is 0, so a bumpless start is the same), and the
# ideal UDE gives d - d_hat = -L exp(-t/tau); with e' = -k e + ... the output error is
#   y - r = L (exp(-t/tau) - exp(-k t)) / (k - 1/tau),
# lowest at t* = ln(k tau) / (k - 1/tau). k = 5, tau = 0.05: t* = 92.4 ms, a dip of
# 0.0315 L = 0.315 below the setpoint, 63 % of the output's 0.5 scale ([plant.scales]).
LOAD = """
name = "load"
[plant]
states = ["x"]
inputs = ["u"]
outputs = ["x"]
operating_point = { x = 1.0 }
[plant.scales]
x = 0.5
[plant.dynamics]
x = "u - L"
[plant.nominal]
L = 0.0
[plant.true]
L = LOAD
[design]
structure = "iol_ude"
outer = { poles = [-5.0] }
ude = { tau = 0.05 }
sample_time = 0.0005
[simulation]
plant = "true"
duration = 3.0
transient = 1.5
initial_state = { x = 1.0 }
reference = "1"
"""


def _dip(L, k=5.0, tau=0.05):
    ts = math.log(k * tau) / (k - 1 / tau)
    return ts, L * (math.exp(-k * ts) - math.exp(-ts / tau)) / (1 / tau - k)   # |y - r| at t*


@pytest.mark.slow
def test_a_dip_away_from_a_held_setpoint_warns(tmp_path):
    summary, on_disk = _run(LOAD.replace("LOAD", "10.0"), tmp_path)
    ts, dip = _dip(10.0)
    assert dip == pytest.approx(0.315, abs=0.001) and ts == pytest.approx(0.0924, abs=1e-4)
    c = _check(on_disk, "undershoot")
    assert c["amount"] == pytest.approx(dip, rel=0.03)
    assert c["value"] == pytest.approx(100 * dip / 0.5, rel=0.03) and not c["passed"]
    assert c["at_s"] == pytest.approx(ts, abs=0.003)
    assert c["scale"] == 0.5
    assert summary["verdict"] == "WARN"
    (reason,) = [r for r in summary["reasons"] if "away from its held setpoint" in r]
    assert reason.startswith("case main: x moves 0.31") and "of its 0.5 scale) at 9" in reason
    assert " ms;" in reason
    # the UDE removes the load: the error settles (a settling failure would be a bug)
    assert _check(on_disk, "settling")["passed"]
    md = (tmp_path / "out" / "report.md").read_text()
    assert f"| undershoot | x | {c['value']:.4g} | 25 | WARN |" in md
    assert "| settling | x |" in md and "| overshoot | x | n/a | 25 | pass |" in md


@pytest.mark.slow
def test_a_small_dip_passes(tmp_path):
    # L = 2: a dip of 0.063, 12.6 % of the scale
    summary, _ = _run(LOAD.replace("LOAD", "2.0"), tmp_path)
    c = _check(summary, "undershoot")
    assert c["value"] == pytest.approx(100 * _dip(2.0)[1] / 0.5, rel=0.03) and c["passed"]
    assert summary["verdict"] == "PASS", summary["reasons"]


# Plain IOL (no disturbance estimate) on x' = u - L: the loop settles where
# k (r - y) = L, an error of L / k = 0.35 / 5 = 0.07 after a unit step from 0: 7 % of the
# scale 1, outside the 5 % band (the old rule warned only above 10 %). From x(0) = 0 the
# error is e(t) = L/k + (1 - L/k) exp(-k t): at the window's start t = 1.5 s, 0.070516.
OFFSET = LOAD.replace('structure = "iol_ude"', 'structure = "iol"').replace(
    'ude = { tau = 0.05 }\n', '').replace('initial_state = { x = 1.0 }', 'initial_state = { x = 0.0 }'
    ).replace("[plant.scales]\nx = 0.5\n", "")


@pytest.mark.slow
@pytest.mark.parametrize("discretization", ["euler", "exact"])
def test_a_steady_offset_outside_the_settling_band_warns(discretization, tmp_path):
    # Euler keeps the gain k = 5 (the closed form above). An exact design places the
    # sampled loop's pole at exp(-5 Ts): with the ZOH on x' = u - L that is
    # e[n+1] = (1 - k Ts) e[n] + Ts L with 1 - k Ts = exp(-5 Ts), so k = (1 - exp(-5 Ts))/Ts
    # and e(t_n) = L/k + (1 - L/k) exp(-5 t_n): 0.070602 at t = 1.5 s.
    Ts, L = 0.0005, 0.35
    k = 5.0 if discretization == "euler" else (1 - math.exp(-5 * Ts)) / Ts
    text = OFFSET.replace("LOAD", "0.35").replace(
        "sample_time = 0.0005\n", f'sample_time = 0.0005\ndiscretization = "{discretization}"\n')
    assert f'discretization = "{discretization}"' in text
    summary, on_disk = _run(text, tmp_path)
    c = _check(on_disk, "settling")
    e15 = L / k + (1 - L / k) * math.exp(-5 * 1.5)
    assert c["amount"] == pytest.approx(e15, rel=0.005)
    assert c["value"] == pytest.approx(100 * e15, rel=0.005) and c["threshold"] == 5
    assert not c["passed"]
    assert summary["verdict"] == "WARN"
    (reason,) = [r for r in summary["reasons"] if "does not follow the reference" in r]
    assert f"max |e| = {e15:.3g} after t >= 1.5 s" in reason and "settling_percent = 5" in reason
    assert summary["metrics"]["verdict"] == "bounded"
    # the band is a key: at 10 % the same run passes
    text = OFFSET.replace("LOAD", "0.35").replace("[simulation]", "[simulation.checks]\n"
                                                  "settling_percent = 10\n[simulation]")
    (tmp_path / "b").mkdir()
    summary, _ = _run(text, tmp_path / "b")
    assert summary["verdict"] == "PASS", summary["reasons"]


# x' = -x + u with |u| <= 1, asked to hold x = 2: the output ends at u_max = 1 (the
# equilibrium of x' = -x + 1), the input on its upper limit for all of the last quarter.
FIRST_ORDER_SAT = """
name = "fos"
[plant]
states = ["x"]
inputs = ["u"]
outputs = ["x"]
operating_point = { x = 0.0 }
[plant.dynamics]
x = "-x + u"
[design]
structure = "iol_ude"
outer = { poles = [-5.0] }
ude = { tau = 0.05 }
sample_time = 0.001
saturation = { min = -1.0, max = 1.0 }
[simulation]
plant = "nominal"
duration = 8.0
transient = 4.0
initial_state = { x = 0.0 }
reference = "2"
"""


@pytest.mark.slow
def test_an_input_on_its_limit_warns_as_one_key(tmp_path):
    summary, on_disk = _run(FIRST_ORDER_SAT, tmp_path)
    sat = _check(on_disk, "saturated", "u")
    assert sat["value"] == pytest.approx(100.0) and sat["threshold"] == 50 and not sat["passed"]
    c = _check(on_disk, "settling")
    # x -> 1: the error 1, half of the scale 2
    assert c["amount"] == pytest.approx(1.0, abs=0.02) and c["value"] == pytest.approx(50, abs=1)
    (reason,) = [r for r in summary["reasons"] if "actuator's reach" in r]
    assert "u = 1 (the upper limit) for 100 % of t >= 6 s" in reason
    assert summary["verdict"] == "WARN"


def test_checks_table_is_read_per_case_and_refused_when_wrong():
    from ude_design.model.plantfile import load_plant_file, thaw
    from ude_design.sim.scenario import cases_from_table, scenario_from_table
    pf = load_plant_file("wing-rock")
    table = thaw(pf.simulation)
    table["checks"] = {"overshoot_percent": 10}
    table["cases"][0]["checks"] = {"settling_percent": 1}
    main = scenario_from_table(table, pf.plant)
    assert main.checks.overshoot_percent == 10 and main.checks.settling_percent == 5
    first = cases_from_table(table, pf.plant)[0]
    assert first.checks.overshoot_percent == 10 and first.checks.settling_percent == 1
    for bad, word in (({"overshoot": 10}, "unknown key"), ({"settling_percent": -1}, "positive"),
                      ({"saturated_percent": 150}, "at most 100"),
                      ({"undershoot_percent": True}, "positive")):
        with pytest.raises(SimulationError, match=word):
            scenario_from_table({**thaw(pf.simulation), "checks": bad}, pf.plant)


def test_each_output_has_its_own_scale():
    # two outputs: a 100 V step and a 0.01 A output held at 0.01 from 0.0095. One scale for
    # both (the old max |r|) would measure the current against 100.
    from ude_design.sim.checks import output_scales
    t = np.linspace(0, 1, 11)
    r = np.column_stack([np.where(t > 0.5, 100.0, 0.0), np.full(11, 0.01)])
    y = np.column_stack([np.zeros(11), np.full(11, 0.0095)])
    s = output_scales(r, y, (None, None))
    assert s[0] == 100.0                                  # the travel
    assert s[1] == pytest.approx(0.0005)                  # |y(0) - r(0)|
    # nothing moves: the floor, the [plant.scales] entry or 1e-6 |r|
    flat = np.full((11, 1), 2.0)
    assert output_scales(flat, flat, (0.5,))[0] == 0.5
    assert output_scales(flat, flat, (None,))[0] == pytest.approx(2e-6)


def test_the_sampled_radius_keeps_the_digits_that_say_why():
    from ude_design.design.stability import _worst_text
    assert _worst_text("discrete_nominal_plant", [1.000286 + 0j, 0.5]) == "|z| = 1.000286"
    assert _worst_text("discrete_nominal_plant", [1.25, 0.5]) == "|z| = 1.25"
    assert _worst_text("discrete_nominal_plant", [0.99999]) == "|z| = 0.99999"


@pytest.mark.slow
@pytest.mark.parametrize("plant,case", [("wing-rock", "fig3_uncertain"), ("wing-rock", "fig4_tracking"),
                                        ("srv02", "fig6_square"), ("srv02", "fig7_sine")])
def test_the_papers_figures_pass_every_check_with_the_defaults(plant, case):
    """Fig. 3 holds the persistent disturbance of eq. 55: its error after t = 2 s stays at
    0.0085 rad, 4.3 % of the 0.2 rad initial error (the default band is 5 %); Fig. 4
    tracks a 20 deg sine from phi = 0.2 rad without leaving the band of its reference."""
    from ude_design.model.plantfile import load_plant_file
    from ude_design.pipeline import design_of
    from ude_design.sim.checks import case_checks
    from ude_design.sim.metrics import case_metrics
    from ude_design.sim.scenario import cases_from_table
    from ude_design.sim.simulate import simulate
    from ude_design.verdict import check_reasons
    pf = load_plant_file(plant)
    (sc,) = [c for c in cases_from_table(pf.simulation, pf.plant) if c.name == case]
    d = design_of(pf, **sc.overrides)
    res = simulate(d, sc)
    results = case_checks(res, d, case, sc.checks, floors=sc.scale_floors)
    assert [c.check for c in results if c.signal == pf.plant.output_names[0]] == [
        "overshoot", "undershoot", "settling"]
    assert all(c.passed for c in results), [c.reason for c in results if not c.passed]
    assert check_reasons(d, res, results) == []
    assert case_metrics(res, case, pf.plant.name)["verdict"] == "converged"
    if case == "fig3_uncertain":
        (s,) = [c for c in results if c.check == "settling"]
        # the band 5 % holds it; the first choice of 2 % would not
        assert 2.0 < s.value < 5.0 and s.scale == pytest.approx(0.2)


@pytest.mark.slow
@pytest.mark.parametrize("plant,verdict", [("srv02", "PASS"), ("wing-rock", "WARN")])
def test_the_paper_plants_keep_their_run_verdicts(plant, verdict, tmp_path):
    """SRV02 passes; wing-rock WARNs on its linear checks alone (gain margin 5.76 dB, phase
    margin 20 deg, damping 0.159): no transient check adds a reason."""
    from ude_design.run import run_main
    summary = run_main(plant, tmp_path / "o", progress=lambda *a: None, target=False,
                       verify_samples=1000)
    assert summary["verdict"] == verdict, summary["reasons"]
    assert not [r for r in summary["reasons"] if r.startswith("case ")]
    assert summary["simulation_checks"] and all(c["passed"] for c in summary["simulation_checks"])
