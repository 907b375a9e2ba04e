"""The campaign on every controller structure and on a MIMO plant.

Per structure (double integrator) and on a coupled two-input plant: the batched C
harness against the one-sample simulator with the sample's values as the true
plant, and the batched linear verdict against loop_verdict.
"""

import dataclasses
import warnings

import numpy as np
import pytest
import sympy as sp

import robustness_plants as rp
from ude_design.design.stability import loop_verdict
from ude_design.sim.metrics import case_metrics
from ude_design.sim.robustness.campaign import prepare_campaign
from ude_design.sim.robustness.context import sim_outcomes
from ude_design.sim.scenario import cases_from_table, scenario_from_table
from ude_design.sim.simulate import Simulator


def _check(prep, values: dict, true_values: dict, input_scale: float, scenario):
    ctx = prep.base
    vals = {k: np.array([v]) for k, v in values.items()}
    out = sim_outcomes(ctx.simulate(np.array([0]), vals), ctx.sa, ctx.m)
    lin = ctx.linear_verdicts(vals, 1)
    plant = prep.pf.plant
    tv = dict(zip([s.name for s in plant.parameters], plant.true_values))
    tv.update({k: sp.Float(v) for k, v in true_values.items()})
    p2 = dataclasses.replace(plant, true_values=tuple(tv[s.name] for s in plant.parameters))
    from ude_design.sim.robustness.context import design_for
    d2 = design_for(dataclasses.replace(prep.pf, plant=p2), scenario.overrides, {})
    sc2 = dataclasses.replace(scenario, initial_state=scenario.initial_state)
    res = Simulator(d2, "true").run(sc2, with_d=False)
    m = case_metrics(res, "x", plant.name)
    assert out["verdict"][0] == m["verdict"]
    assert out["rms"][0] == pytest.approx(m["rms_error"], rel=1e-9)
    assert out["peak_u"][0] == pytest.approx(m["peak_abs_u"], rel=1e-9)
    if m["max_abs_error_after_transient"] is not None:
        assert out["max_err"][0] == pytest.approx(m["max_abs_error_after_transient"], rel=1e-9)
    pvals = {k: v for k, v in values.items() if k != "b_ratio"}
    lv = loop_verdict(ctx.design, values=pvals, input_scale=input_scale)
    if lv.continuous is None:                      # an exact (discrete-time) design
        assert not np.any(lin["continuous_defined"])
    else:
        assert np.all(lin["continuous_defined"]) and bool(lin["continuous"][0]) == lv.continuous
    assert bool(lin["sampled"][0]) == lv.discrete


@pytest.mark.slow
@pytest.mark.parametrize("structure", ["iol", "iol_ude", "iol_udem", "observer_iol_udem"])
def test_every_structure(tmp_path, structure):
    warnings.simplefilter("ignore")
    base = rp.DOUBLE_INTEGRATOR + f'''
[[simulation.cases]]
name = "s"
structure = "{structure}"
'''
    table = '[robustness]\ncase = "s"\n[robustness.parameters]\nb = { min = 0.5, max = 4.0 }'
    prep = prepare_campaign(str(rp.write(tmp_path, base, table)))
    assert prep.base.design.structure == structure
    sc = next(c for c in cases_from_table(prep.pf.simulation, prep.pf.plant) if c.name == "s")
    for b in (1.3, 3.7):
        _check(prep, {"b": b}, {"b": b}, 1.0, sc)


@pytest.mark.slow
def test_mimo_plant_with_b_ratio(tmp_path):
    warnings.simplefilter("ignore")
    table = "[robustness]\n[robustness.parameters]\nk = { min = 0.0, max = 0.5 }\n" \
            "b_ratio = { min = 0.5, max = 2.0 }"
    prep = prepare_campaign(str(rp.write(tmp_path, rp.MIMO, table)))
    np.testing.assert_allclose(prep.base.S1, np.eye(2), atol=1e-12)   # diag B_case(x0) = diag B0
    sc = scenario_from_table(prep.pf.simulation, prep.pf.plant)
    for k, br in ((0.3, 1.4), (0.05, 0.6)):
        # b_ratio scales the input matrix: b1, e, b2 by the same factor
        _check(prep, {"k": k, "b_ratio": br},
               {"k": k, "b1": 2.0 * br, "e": 0.2 * br, "b2": 1.0 * br}, br, sc)
