"""The categorical design knobs of the campaign: ``discretization``, ``observer_form`` and
``computation_delay`` as grid axes. Each grid point is its own design: the campaign's
linear verdict (its batched linearisation) must agree with the stability stage of the
design made with those keys directly, and its simulated error with ``simulate()`` of
that design (a second C harness)."""
from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

import robustness_plants as rp
from ude_design.design.load import design_of
from ude_design.design.stability import analyze_stability
from ude_design.errors import SimulationError
from ude_design.model.plantfile import load_plant_file
from ude_design.report.robustness import write_report
from ude_design.sim.metrics import case_metrics
from ude_design.sim.robustness.campaign import run_campaign
from ude_design.sim.robustness.spec import CATEGORICAL, campaign_from_table, knob_value
from ude_design.sim.scenario import scenario_from_table
from ude_design.sim.simulate import simulate

GRID = """
[robustness]
seed = 2
[robustness.grid]
discretization = { values = ["euler", "exact"] }
computation_delay = { values = [0, 1] }
"""


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    d = tmp_path_factory.mktemp("knobs")
    # a fast observer at a long sample time: the emulation with the delay is unstable
    text = rp.DOUBLE_INTEGRATOR.replace("sample_time = 0.002", "sample_time = 0.01")
    path = rp.write(d, text, GRID)
    warnings.simplefilter("ignore")
    result = run_campaign(str(path), d / "o", workers=1)
    write_report(result)
    return path, json.loads((d / "o" / "robustness.json").read_text())


@pytest.mark.slow
def test_every_point_is_the_design_with_those_keys(campaign):
    path, out = campaign
    pf = load_plant_file(path)
    sc = scenario_from_table(pf.simulation, pf.plant)
    samples = out["samples"]
    assert len(samples) == 4
    seen = set()
    for r in samples:
        method = knob_value("discretization", r["parameters"]["discretization"])
        delay = knob_value("computation_delay", r["parameters"]["computation_delay"])
        seen.add((method, delay))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            d = design_of(pf, discretization=method, computation_delay=delay)
            st = analyze_stability(d)
        assert d.discretization == method and d.computation_delay == delay
        assert r["linear"]["sampled"] == bool(st.stable["discrete_true_plant"]), (method, delay)
        res = simulate(d, sc)
        want = case_metrics(res, "main", d.plant.name)["max_abs_error_after_transient"]
        got = r["max_abs_error_after_transient"]
        if want is None or not np.isfinite(want):
            assert r["sim_verdict"] in ("unstable", "bounded", "limit_cycle")
        else:
            assert got == pytest.approx(want, rel=1e-6, abs=1e-12 * np.max(np.abs(res.y[:, 0])))
    assert seen == {("euler", 0), ("euler", 1), ("exact", 0), ("exact", 1)}
    # the knob matters: euler with the delay is unstable in the linear verdict, exact is not
    by = {(knob_value("discretization", r["parameters"]["discretization"]),
           knob_value("computation_delay", r["parameters"]["computation_delay"])): r
          for r in samples}
    assert by["exact", 1]["linear"]["sampled"] is True
    assert by["euler", 1]["linear"]["sampled"] is False
    axes = out["summary"]["axes"]
    assert axes[0]["labels"] == ["euler", "exact"] and axes[1]["labels"] == [0, 1]


def test_the_report_names_the_values(campaign):
    path, _ = campaign
    text = (Path(path).parent / "o" / "report.md").read_text()
    assert "discretization in euler, exact (categorical)" in text
    assert "computation_delay in 0, 1 (categorical)" in text


@pytest.mark.parametrize("spec, match", [
    ({"discretization": {"values": ["euler", "bilinear"]}}, r'"bilinear" is not one of'),
    ({"discretization": {"values": ["euler"]}}, "two or more distinct"),
    ({"discretization": {"values": ["euler", "euler"]}}, "two or more distinct"),
    ({"discretization": {"min": 0, "max": 1, "points": 2}}, "categorical knob"),
    ({"computation_delay": {"values": [0, 2]}}, "2 is not one of"),
    ({"computation_delay": {"values": [0, True]}}, "True is not one of"),
    ({"observer_form": {"values": ["current", 1]}}, "1 is not one of"),
])
def test_bad_categorical_axes_are_refused(tmp_path, spec, match):
    pf = load_plant_file(rp.write(tmp_path, rp.DOUBLE_INTEGRATOR, ""))
    with pytest.raises(SimulationError, match=match):
        campaign_from_table({"grid": spec}, pf)


def test_a_categorical_knob_is_not_a_distribution(tmp_path):
    pf = load_plant_file(rp.write(tmp_path, rp.DOUBLE_INTEGRATOR, ""))
    with pytest.raises(SimulationError, match="design knob"):
        campaign_from_table({"parameters": {"computation_delay": {"min": 0, "max": 1}}}, pf)


def test_codes_decode_in_the_canonical_order():
    for name, values in CATEGORICAL.items():
        for j, v in enumerate(values):
            assert knob_value(name, float(j)) == v
