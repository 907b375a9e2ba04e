"""Default designs do not diverge on the paper's own plants (docs/design.md, the default
estimator bandwidth).

With the defaults (the plant file's ``[design]`` with only the structure changed, and the
plant alone with no ``[design]`` table), every structure but ``iol`` (which is meant to:
the paper's point) runs the paper's tracking case on its time-varying true plant
(eq. 55 for wing-rock) without diverging. Before the default bandwidth followed the true
plant's rate of variation in time, ``observer_iol_eso`` from the file, and
``observer_iol_udem`` and ``observer_iol_eso`` from the plant alone, diverged on
wing-rock near t = 2.06 s. Each run is 4 s (the divergence came at 2.06 s) with the
generated C in the loop.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import pytest

from ude_design.design.load import design_of
from ude_design.design.structures import names
from ude_design.model.plantfile import load_plant_file
from ude_design.model.scales import time_variation_rate
from ude_design.sim.scenario import scenario_from_table, with_duration
from ude_design.sim.simulate import simulate

STRUCTURES = [s for s in names() if s != "iol"]
#: the ones that diverged on wing-rock before (quick subset); the rest are marked slow
DIVERGED = {("wing-rock", "file", "observer_iol_eso"), ("wing-rock", "plant alone", "observer_iol_udem"),
            ("wing-rock", "plant alone", "observer_iol_eso")}
CASES = [pytest.param(p, mode, s, marks=() if (p, mode, s) in DIVERGED else pytest.mark.slow)
         for p in ("wing-rock", "srv02") for mode in ("file", "plant alone") for s in STRUCTURES]


@pytest.mark.parametrize("plant,mode,structure", CASES)
def test_default_design_does_not_diverge_on_the_true_plant(plant, mode, structure):
    pf = load_plant_file(plant)
    if mode == "plant alone":
        pf = dataclasses.replace(pf, design={})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = design_of(pf, structure=structure)
    sc = with_duration(scenario_from_table(pf.simulation, pf.plant), 4.0)
    assert sc.plant == "true"
    res = simulate(d, sc, precision="double")
    assert not res.diverged and res.completed == round(4.0 / d.sample_time), (plant, mode, structure)


def test_time_variation_rate_reads_the_true_plant():
    # wing-rock's eq. 55: c1 = 5 sin(15 t), c4 = 3 cos(5 t), c5 = 10 sin(10 t): 15
    assert time_variation_rate(load_plant_file("wing-rock").plant) == 15.0
    # SRV02's true plant does not vary in time
    assert time_variation_rate(load_plant_file("srv02").plant) == 0.0
    # a decaying exponential and a phase: |d(arg)/dt| at t = 0
    from ude_design.model.plant import make_plant
    p = make_plant("x", states=["x"], inputs=["u"], outputs=["x"], dynamics={"x": "-a*x + u"},
                   nominal={"a": 1.0}, true={"a": "1 + exp(-0.5*t) + cos(2*pi*3*t + 1)"})
    assert time_variation_rate(p) == pytest.approx(6 * math.pi, rel=1e-12)


def test_default_bandwidth_follows_the_time_variation():
    # the plant alone with observer_iol_eso: all lambda + 1 = 3 ESO poles at -w_o,
    # w_o = 5 max(outer |-4 +- 3j| = 5 (settling time 1 s, damping 0.8), the UDE form's
    # mode sqrt(26.7) = 5.17, the time variation 15) = 75
    pf = dataclasses.replace(load_plant_file("wing-rock"), design={})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = design_of(pf, structure="observer_iol_eso")
    poles = [complex(p) for p in d.observer_requested[0]]
    assert len(poles) == 3 and all(p == pytest.approx(-75.0, rel=1e-12) for p in poles)
