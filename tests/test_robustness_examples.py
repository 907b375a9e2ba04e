"""The [robustness] tables the examples ship, and the answers their reports state."""

import warnings

import numpy as np
import pytest
import scipy.optimize

from ude_design.design.linear import LinearPlant, closed_loop, linear_controller, linear_plant
from ude_design.model.plantfile import load_plant_file
from ude_design.sim.robustness.campaign import prepare_campaign
from ude_design.sim.robustness.scans import answers
from ude_design.sim.robustness.spec import campaign_from_table


@pytest.mark.parametrize("name, varied", [("wing-rock", {"c2", "c3", "b_ratio", "delay"}),
                                          ("srv02", {"Beq", "Jeq", "b_ratio", "delay"})])
def test_example_tables(name, varied):
    pf = load_plant_file(name)
    spec = campaign_from_table(pf.robustness, pf)
    assert spec.kind == "monte_carlo" and set(spec.varied) == varied
    delay = next(d for d in spec.distributions if d.name == "delay")
    assert delay.step == pytest.approx(0.001) and delay.high == pytest.approx(0.003)
    if name == "srv02":
        assert spec.fixed["resolution"] == pytest.approx(2 * np.pi / 4096)


@pytest.mark.slow
def test_wing_rock_answers():
    warnings.simplefilter("ignore")
    prep = prepare_campaign("wing-rock", samples=8)
    a = answers(prep, {"stable_fraction": 1.0, "stable_ci95": [0.6, 1.0],
                       "stable_ci95_clopper_pearson": [0.6, 1.0], "samples": 8})
    d = prep.base.design
    # second method: the symbolic linearisation of the true plant (frozen at t = 0) with its
    # input gain scaled to b_ratio * b0
    ctrl = linear_controller(d)
    p = linear_plant(d, "true")
    b0 = d.analysis.ude_form.b0[0][0]
    scale = b0 / p.B[1, 0]

    def f(r):
        return np.max(np.linalg.eigvals(closed_loop(ctrl, LinearPlant(p.A, p.B * r * scale, p.M,
                                                                     "t"))).real)
    r_star = scipy.optimize.brentq(f, 1.5, 2.5, xtol=1e-12)
    br = a["b_ratio"]
    assert br["linear_continuous"][1] == pytest.approx(r_star, rel=1e-5)
    assert br["linear_continuous"][1] == pytest.approx(1.94, abs=0.01)
    # the sampled loop gives up earlier, and the simulation agrees with it within the grid
    assert br["linear"][1] < br["linear_continuous"][1]
    assert br["simulated"][1] <= br["linear"][1] * 1.1
    assert br["simulated"][1] >= br["linear"][1] / 1.1
    dl = a["delay"]
    assert dl["linear_samples"] >= 1 and dl["first_unstable_samples"] == dl["linear_samples"] + 1
    assert dl["linear_s"] <= dl["simulated_s"] < (dl["linear_samples"] + 2) * d.sample_time
    assert a["stable_probability"]["ci95"] == [0.6, 1.0]


def test_simulated_edges_are_bisected_within_their_grid_step(monkeypatch):
    """A loop the simulation calls stable for b_ratio in (0.2371, 1.7373): the grid points
    1.6 / 1.9 and 0.2 / 0.25 bracket the edges, and bisection puts each within 0.1 % on
    the stable side."""
    from ude_design.sim.robustness import scans
    calls = []

    def fake(ctx, indices=None, b_ratio=None):
        calls.append(len(b_ratio))
        return np.where((b_ratio > 0.2371) & (b_ratio < 1.7373), "converged", "unstable")

    monkeypatch.setattr(scans, "_sim_stable", fake)
    low, high = scans._bisect_sim_edges(None, [(0.25, 0.2), (1.6, 1.9)])
    assert 1.7373 / 1.001 < high < 1.7373 and 0.2371 < low < 0.2371 * 1.001
    assert calls == [2] * scans.SIM_EDGE_STEPS          # both edges in one batch per step
    assert scans._bisect_sim_edges(None, [None, (1.6, 1.9)])[0] is None
