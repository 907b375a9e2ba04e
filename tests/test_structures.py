"""The structure registry: every stage asks it, and a new estimator is one module plus
its registration.

* the registry knows the six structures and refuses unknown or duplicate ones;
* no module outside ``ude_design/design/structures/`` compares structure names;
* a structure registered here, in the test (a renamed copy of ``iol_udem``), goes
  through design, stability, C generation, verification and simulation without any
  other edit, and gives the same numbers as the original;
* switching structures drops the tables the new one cannot read.
"""
from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from ude_design.design import structures
from ude_design.design.spec import DesignSpec, design
from ude_design.design.stability import analyze_stability
from ude_design.design.structures.iol_udem import IolUdem
from ude_design.errors import DesignError
from ude_design.model.analysis import analyze
from ude_design.model.plant import make_plant

ROOT = Path(__file__).resolve().parents[1]


def test_registry_names_and_lookups():
    assert structures.names() == ("iol", "iol_ude", "iol_udem", "observer_iol_udem",
                                  "observer_iol_eso", "iol_tdc")
    with pytest.raises(DesignError, match="structure 'pid' is not one of iol, iol_ude"):
        structures.get("pid")
    with pytest.raises(ValueError, match="registered already"):
        structures.register(IolUdem())
    facts = {n: (s.measures, s.model, s.observer, s.discrete_native, s.meas_fallback)
             for n, s in ((n, structures.get(n)) for n in structures.names())}
    assert facts["iol"] == ("states", "iol", False, False, "last good measurement")
    assert facts["iol_udem"] == ("output_derivatives", "ude_form", False, False, "last good measurement")
    assert facts["observer_iol_udem"] == ("outputs", "ude_form", True, False, "observer prediction")
    assert facts["observer_iol_eso"] == ("outputs", "ude_form", True, False, "observer prediction")
    assert facts["iol_tdc"] == ("output_derivatives", "ude_form", False, True, "last good measurement")


def test_no_structure_name_comparisons_outside_the_registry():
    """The stages ask the registry; only the structures' own modules (and the rows and
    the equivalence that name structures on purpose) spell the names."""
    pat = re.compile(r"""structure\s*(==|!=|\bin\b|\bnot in\b)\s*[\("']""")
    allowed = {"ude_design/compare.py", "ude_design/design/equivalence.py"}
    bad = []
    for path in sorted((ROOT / "ude_design").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith("ude_design/design/structures/") or rel in allowed:
            continue
        for k, line in enumerate(path.read_text().splitlines(), 1):
            if pat.search(line):
                bad.append(f"{rel}:{k}: {line.strip()}")
    assert not bad, bad


class _Renamed(IolUdem):
    name = "iol_udem_copy"
    summary = "a renamed iol_udem, registered by a test"


@pytest.fixture
def renamed():
    st = structures.register(_Renamed())
    try:
        yield st
    finally:
        structures._REGISTRY.pop(st.name)


def _plant():
    # a damped pendulum with the input through a state-dependent gain (b depends on x)
    return make_plant("pend_b", states=["q", "w"], inputs=["u"], outputs=["q"],
                      dynamics={"q": "w", "w": "-g*sin(q) - c*w + (1 + 0.2*cos(q))*u"},
                      nominal={"g": 9.81, "c": 0.4}, true={"g": 9.81, "c": 0.6})


@pytest.mark.slow
def test_a_registered_structure_runs_the_whole_pipeline(renamed, tmp_path):
    from ude_design.codegen.clib import load_controller
    from ude_design.codegen.export import generate_library, write_library
    from ude_design.sim.scenario import scenario_from_table
    from ude_design.sim.simulate import simulate
    from ude_design.verify.host import VerifySettings, verify_library

    an = analyze(_plant())
    spec = dict(outer={"poles": [-3.0, -4.0]}, ude={"tau": 0.02}, sample_time=1e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d_new = design(an, DesignSpec(structure="iol_udem_copy", **spec))
        d_old = design(an, DesignSpec(structure="iol_udem", **spec))
        st_new, st_old = analyze_stability(d_new), analyze_stability(d_old)
    # the default (exact) design is discrete-native: its continuous sets are None on
    # both sides, the sampled ones are compared
    # 2 plant states and the order-1 filter state
    assert len(st_old.discrete) == 2 + 1 and len(st_old.discrete_true_plant) > 0
    for key in ("implemented", "implemented_nominal_plant", "discrete", "discrete_nominal_plant",
                "discrete_true_plant"):
        new, old = getattr(st_new, key), getattr(st_old, key)
        assert (new is None) == (old is None), key
        if old is not None:
            assert np.allclose(new, old, rtol=1e-12, atol=1e-12), key
    assert st_new.margins == st_old.margins
    lib_new, lib_old = generate_library(d_new, "double"), generate_library(d_old, "double")
    # the same C but for the structure's name in the comments and manifest
    assert lib_new.source.replace("iol_udem_copy", "iol_udem").split("\n", 1)[1] == \
        lib_old.source.split("\n", 1)[1]
    write_library(lib_new, tmp_path / "lib")
    rep = verify_library(d_new, load_controller(tmp_path / "lib"),
                         VerifySettings.from_table({"samples": 300, "duration": 0.5}, an.plant),
                         stable=True)
    assert rep.passed
    sc = scenario_from_table({"duration": 1.0, "initial_state": {"q": 0.2}}, an.plant)
    r_new, r_old = simulate(d_new, sc), simulate(d_old, sc)
    assert np.array_equal(r_new.u, r_old.u)
    assert r_new.rate_estimate(0) is not None and np.array_equal(r_new.rate_estimate(0),
                                                                  r_old.rate_estimate(0))


def test_switching_structure_keeps_only_what_the_new_one_reads():
    spec = DesignSpec(structure="observer_iol_udem", observer={"poles": [-100.0, -100.0]},
                      ude={"tau": 0.01, "order": 1})
    eso = spec.with_overrides(structure="observer_iol_eso")
    assert eso.observer is None and eso.ude is None
    tdc = spec.with_overrides(structure="iol_tdc")
    assert tdc.observer is None and tdc.ude is None
    same = spec.with_overrides(structure="observer_iol_udem")
    assert same.observer == spec.observer and same.ude == spec.ude
    udem = spec.with_overrides(structure="iol_udem")
    assert udem.observer is None and udem.ude == {"tau": 0.01, "order": 1}
    # an explicit tau for a structure without a UDE filter is refused, with the reason
    an = analyze(_plant())
    with pytest.raises(DesignError, match="tau does not apply to observer_iol_eso"):
        design(an, DesignSpec(structure="iol_udem").with_overrides(structure="observer_iol_eso",
                                                                   tau=0.01))
    with pytest.raises(DesignError, match="applies to observer_iol_udem, observer_iol_eso only"):
        design(an, DesignSpec(structure="iol_tdc", observer={"bandwidth": 50.0}))
    with pytest.raises(DesignError, match="discretization 'tustin' does not apply to iol_tdc"):
        design(an, DesignSpec(structure="iol_tdc", discretization="tustin"))


def test_iol_ude_on_a_plant_with_intermediate_output_derivatives():
    """The UDE integrator's initial value is an expression of the Lie tape's intermediates;
    the linearisation and the loop equilibrium inline it (maglev used to fail here)."""
    from ude_design.pipeline import load_design
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, d, st = load_design(str(ROOT / "examples" / "maglev.toml"), structure="iol_ude")
    assert st.stable["implemented_nominal_plant"] is not None
    assert d.controller.init_expressions()
    assert all(not (set(e.free_symbols) - set(d.controller.meas))
               for e in d.controller.init_expressions())
