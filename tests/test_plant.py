"""make_plant / Plant: validation, the f + g u split, parameter sets, immutability.

Reference values (f, g, parameter values) are written by hand from the plant
equations; nothing is copied from the code's output.
"""
from __future__ import annotations

import dataclasses

import numpy as np

import pytest
import sympy as sp

from ude_design.errors import ExpressionError, NotAffineError, PlantError, UdeDesignError
from ude_design.model.plant import TIME, make_plant


def real(names: str):
    return sp.symbols(names, real=True)


def simple(**overrides):
    """x' = -a x + b u, y = x (overridable keyword arguments of make_plant)."""
    kwargs = dict(states=["x"], inputs=["u"], outputs=["x"],
                  dynamics={"x": "-a*x + b*u"}, nominal={"a": 1.0, "b": 2.0})
    kwargs.update(overrides)
    return make_plant(kwargs.pop("name", "simple"), **kwargs)


def wing_rock(**overrides):
    kwargs = dict(
        states=["phi", "p"], inputs=["u"], outputs=["phi"],
        dynamics={"phi": "p", "p": "c1 + c2*phi + c3*p + c4*Abs(phi)*p + c5*Abs(p)*p + c6*u"},
        nominal={"c1": 5.0, "c2": -26.7, "c3": 0.765, "c4": -2.9, "c5": -2.5, "c6": 0.75},
    )
    kwargs.update(overrides)
    return make_plant("wing_rock", **kwargs)


# ----------------------------------------------------------------- the split
def test_split_wing_rock_matches_hand_f_and_g():
    p = wing_rock()
    phi, pp = real("phi p")
    c1, c2, c3, c4, c5, c6 = real("c1 c2 c3 c4 c5 c6")
    f_hand = [pp, c1 + c2 * phi + c3 * pp + c4 * sp.Abs(phi) * pp + c5 * sp.Abs(pp) * pp]
    g_hand = [[0], [c6]]
    assert len(p.f) == 2 and len(p.g) == 2
    for got, want in zip(p.f, f_hand):
        assert sp.simplify(got - want) == 0
    for row, want_row in zip(p.g, g_hand):
        assert len(row) == 1
        assert sp.simplify(row[0] - want_row[0]) == 0
    assert (p.n, p.m) == (2, 1)


def test_split_mimo_state_dependent_g():
    # x1' = x2*u1 + sin(x1), x2' = -x2 + (1 + x1**2)*u2 + 3*u1
    p = make_plant("mimo", states=["x1", "x2"], inputs=["u1", "u2"], outputs=["x1", "x2"],
                   dynamics={"x1": "x2*u1 + sin(x1)", "x2": "-x2 + (1 + x1**2)*u2 + 3*u1"})
    x1, x2 = real("x1 x2")
    f_hand = [sp.sin(x1), -x2]
    g_hand = [[x2, 0], [3, 1 + x1 ** 2]]
    for got, want in zip(p.f, f_hand):
        assert sp.simplify(got - want) == 0
    for row, want_row in zip(p.g, g_hand):
        for got, want in zip(row, want_row):
            assert sp.simplify(got - want) == 0
    # rhs reassembles f + g u
    u1, u2 = real("u1 u2")
    rhs = p.rhs("symbolic")
    assert sp.simplify(rhs[0] - (x2 * u1 + sp.sin(x1))) == 0
    assert sp.simplify(rhs[1] - (-x2 + (1 + x1 ** 2) * u2 + 3 * u1)) == 0


def test_split_input_inside_a_product_with_state_function():
    # u appears multiplied by a function of x inside parentheses: still affine
    p = simple(dynamics={"x": "(1 + x**2)*(u + x) - u*x**2"}, nominal={})
    x = real("x")
    assert sp.simplify(p.f[0] - (x + x ** 3)) == 0
    assert sp.simplify(p.g[0][0] - 1) == 0


def test_sympy_expressions_are_accepted_and_made_real():
    x, u, a = sp.symbols("x u a")  # plain (not real) symbols from the user
    p = make_plant("sym", states=[x], inputs=[u], outputs=[x], dynamics=[-a * x + u],
                   nominal={"a": 3})
    xr, ar = real("x a")
    assert sp.simplify(p.f[0] - (-ar * xr)) == 0
    assert all(s.is_real for s in p.f[0].free_symbols)
    assert p.states[0].is_real and p.inputs[0].is_real


# --------------------------------------------------------------- not affine
@pytest.mark.parametrize("rhs, term", [
    ("x + u**2", "u**2"),
    ("x + sin(u)", "sin(u)"),
    ("exp(u) - x", "exp(u)"),
    ("x*Abs(u)", "Abs(u)"),
    ("x + u*sin(x)*u", "u**2*sin(x)"),
])
def test_not_affine_names_offending_term(rhs, term):
    with pytest.raises(NotAffineError) as info:
        simple(dynamics={"x": rhs}, nominal={})
    msg = str(info.value)
    assert term in msg
    assert "'x'" in msg  # the state whose dynamics are wrong
    assert "affine" in msg


def test_not_affine_product_of_two_inputs():
    with pytest.raises(NotAffineError, match=r"u1\*u2"):
        make_plant("p", states=["x1", "x2"], inputs=["u1", "u2"], outputs=["x1", "x2"],
                   dynamics={"x1": "u1*u2", "x2": "u2"})


def test_not_affine_is_a_plant_error():
    assert issubclass(NotAffineError, PlantError)
    with pytest.raises(PlantError):
        simple(dynamics={"x": "u**3"}, nominal={})


# -------------------------------------------------------------- validation
def test_unknown_symbol_in_sympy_dynamics():
    x, u, zz = sp.symbols("x u zz")
    with pytest.raises(PlantError, match=r"unknown symbol\(s\) zz") as info:
        make_plant("p", states=["x"], inputs=["u"], outputs=["x"], dynamics=[x + zz + u])
    assert "dynamics of 'x'" in str(info.value)


def test_unknown_name_in_string_dynamics():
    # strings go through the restricted parser, which names the unknown name
    with pytest.raises(ExpressionError, match=r"unknown name 'zz'") as info:
        simple(dynamics={"x": "zz*x + u"})
    assert "dynamics of 'x'" in str(info.value)
    assert isinstance(info.value, UdeDesignError) and isinstance(info.value, ValueError)


def test_unknown_symbol_in_output():
    with pytest.raises(ExpressionError, match=r"output 1: unknown name 'q'"):
        simple(outputs=["q"])
    # an output may not use the input
    x, u = sp.symbols("x u")
    with pytest.raises(PlantError, match=r"output 'y1' uses unknown symbol\(s\) u"):
        make_plant("p", states=["x"], inputs=["u"], outputs=[x + u], dynamics=[u])


def test_true_value_may_not_use_states():
    with pytest.raises(PlantError, match=r"true value of 'a' uses unknown symbol\(s\) x"):
        simple(true={"a": "1 + x"})


def test_true_value_for_unknown_parameter():
    with pytest.raises(PlantError, match=r"unknown parameter\(s\) zeta"):
        simple(true={"zeta": 1.0})


@pytest.mark.parametrize("kwargs, pattern", [
    (dict(states=["x", "x"], dynamics=["u", "u"], nominal={}), r"duplicate name 'x'.*state.*state"),
    (dict(inputs=["x"], dynamics=["x"], nominal={}), r"duplicate name 'x'.*state.*input"),
    (dict(nominal={"u": 1.0}, dynamics=["u"]), r"duplicate name 'u'.*input.*parameter"),
    (dict(nominal={"x": 1.0}, dynamics=["u"]), r"duplicate name 'x'.*state.*parameter"),
])
def test_duplicate_names(kwargs, pattern):
    with pytest.raises(PlantError, match=pattern):
        simple(**kwargs)


def test_output_name_clashing_with_input():
    with pytest.raises(PlantError, match=r"output name 'u'"):
        simple(output_names=["u"])


def test_duplicate_output_names():
    with pytest.raises(PlantError, match=r"distinct"):
        make_plant("p", states=["x1", "x2"], inputs=["u1", "u2"], outputs=["x1", "x2"],
                   dynamics=["u1", "u2"], output_names=["y", "y"])


def test_more_dynamics_than_states():
    with pytest.raises(PlantError, match=r"2 dynamics for 1 states"):
        simple(dynamics=["u", "u"], nominal={})


def test_fewer_dynamics_than_states():
    with pytest.raises(PlantError, match=r"1 dynamics for 2 states"):
        simple(states=["x", "z"], dynamics=["u"], nominal={})


def test_dynamics_mapping_missing_and_extra_states():
    with pytest.raises(PlantError, match=r"missing for state\(s\) z"):
        simple(states=["x", "z"], dynamics={"x": "u"}, nominal={})
    with pytest.raises(PlantError, match=r"given for 'w', which are not states"):
        simple(dynamics={"x": "u", "w": "1"}, nominal={})


def test_outputs_must_match_inputs():
    with pytest.raises(PlantError, match=r"2 outputs for 1 inputs"):
        simple(states=["x", "z"], outputs=["x", "z"], dynamics=["u", "z"], nominal={})
    with pytest.raises(PlantError, match=r"1 outputs for 2 inputs"):
        simple(inputs=["u", "v"], dynamics=["u + v"], nominal={})


def test_no_states_or_no_inputs():
    with pytest.raises(PlantError, match="no states"):
        make_plant("p", states=[], inputs=["u"], outputs=[], dynamics=[])
    with pytest.raises(PlantError, match="no inputs"):
        make_plant("p", states=["x"], inputs=[], outputs=[], dynamics=["-x"])


@pytest.mark.parametrize("value", ["1.0", "a", None, True, [1.0], sp.Symbol("b")])
def test_nominal_value_must_be_numeric(value):
    with pytest.raises(PlantError, match=r"nominal value of 'a' must be a number"):
        simple(nominal={"a": value, "b": 2.0})


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_nominal_value_must_be_finite(value):
    with pytest.raises(PlantError, match=r"nominal value of 'a' must be finite"):
        simple(nominal={"a": value, "b": 2.0})


@pytest.mark.parametrize("name", ["Bad", "1abc", "with-dash", "", "a b", "_x"])
def test_plant_name_pattern(name):
    with pytest.raises(PlantError, match="plant name"):
        simple(name=name)


@pytest.mark.parametrize("name", ["t", "pi", "sin", "oo", "nan", "lambda"])
def test_reserved_symbol_names(name):
    with pytest.raises(PlantError, match=rf"state name '{name}'.*reserved"):
        make_plant("p", states=[name], inputs=["u"], outputs=[name], dynamics=["u"])


def test_invalid_symbol_name():
    with pytest.raises(PlantError, match=r"parameter name 'my-param' is not valid"):
        simple(nominal={"my-param": 1.0})


def test_non_finite_expression_refused():
    with pytest.raises(PlantError, match="not a finite real expression"):
        simple(dynamics={"x": "1/0 + u"}, nominal={})
    with pytest.raises(PlantError, match="not a finite real expression"):
        simple(dynamics={"x": "sqrt(-1)*x + u"}, nominal={})


def test_operating_point_unknown_state_and_non_number():
    with pytest.raises(PlantError, match=r"operating_point names unknown state\(s\) 'z'"):
        simple(operating_point={"z": 1.0})
    with pytest.raises(PlantError, match=r"operating_point entry 'x' must be a number"):
        simple(operating_point={"x": "one"})
    with pytest.raises(PlantError, match=r"operating_input names unknown input\(s\) 'v'"):
        simple(operating_input={"v": 1.0})


def test_units_for_unknown_name():
    with pytest.raises(PlantError, match=r"units entry 'zz' names no state"):
        simple(units={"zz": "m"})


# ------------------------------------------------------- parameters and values
def test_operating_point_defaults_to_zero_and_is_kept():
    p = simple()
    assert p.operating_point == (0.0,) and p.operating_input == (0.0,)
    q = simple(operating_point={"x": 0.5}, operating_input={"u": -1.25})
    assert float(q.operating_point[0]) == 0.5 and float(q.operating_input[0]) == -1.25


def test_true_defaults_to_nominal():
    p = wing_rock(true={"c2": -20.0})
    c1, c2, c6 = real("c1 c2 c6")
    assert float(p.nominal[c2]) == -26.7
    assert float(p.true[c2]) == -20.0
    assert float(p.true[c1]) == 5.0 and float(p.true[c6]) == 0.75
    assert not p.time_varying


def test_true_values_may_use_time():
    p = wing_rock(true={"c1": "5*sin(15*t)", "c4": "3*cos(5*t)"})
    c1, c4, c5 = real("c1 c4 c5")
    assert sp.simplify(p.true[c1] - 5 * sp.sin(15 * TIME)) == 0
    assert sp.simplify(p.true[c4] - 3 * sp.cos(5 * TIME)) == 0
    assert float(p.true[c5]) == -2.5
    assert p.time_varying
    # the nominal model has no t; the true model does
    f_nom, _, _ = p.model("nominal")
    f_true, _, _ = p.model("true")
    assert not f_nom[1].has(TIME)
    assert f_true[1].has(TIME)
    phi, pp = real("phi p")
    want = (5 * sp.sin(15 * TIME) - 26.7 * phi + 0.765 * pp + 3 * sp.cos(5 * TIME) * sp.Abs(phi) * pp
            - 2.5 * sp.Abs(pp) * pp)
    vals = {phi: 0.3, pp: -0.7, TIME: 0.41}
    assert float(f_true[1].subs(vals)) == pytest.approx(float(want.subs(vals)), rel=1e-12)


def test_nominal_model_freezes_explicit_time_at_zero():
    # an explicit t in the dynamics belongs to the real plant
    p = simple(dynamics={"x": "-a*x + cos(t) + b*u"})
    x = real("x")
    f_nom, g_nom, _ = p.model("nominal")
    assert sp.simplify(f_nom[0] - (-1.0 * x + 1)) == 0
    assert sp.simplify(g_nom[0][0] - 2) == 0
    f_true, _, _ = p.model("true")
    assert f_true[0].has(TIME)
    assert p.time_varying


def test_model_rejects_unknown_kind():
    with pytest.raises(PlantError, match="'bogus'"):
        simple().model("bogus")


def test_output_names_default():
    p = make_plant("p", states=["x1", "x2"], inputs=["u1", "u2"], outputs=["x1", "x1 + x2"],
                   dynamics=["u1", "u2"])
    assert p.output_names == ("x1", "y2")


# ---------------------------------------------------------------- immutability
def test_plant_is_frozen():
    p = simple()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.name = "other"
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.f = ()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.nominal_values = (sp.Float(9.0), sp.Float(9.0))
    # the containers are tuples, not lists
    assert isinstance(p.states, tuple) and isinstance(p.dynamics, tuple) and isinstance(p.g[0], tuple)


def test_nominal_property_is_a_copy():
    p = simple()
    d = p.nominal
    d.clear()
    assert len(p.nominal) == 2


@pytest.mark.parametrize("outputs", [["x1", "x1"], ["x1 + x2", "x2 + x1"], ["2*(x1 + x2)", "2*x1 + 2*x2"]])
def test_the_same_output_twice(outputs):
    with pytest.raises(PlantError, match=r"outputs 1 and 2 are the same"):
        make_plant("p", states=["x1", "x2"], inputs=["u1", "u2"], outputs=outputs,
                   dynamics=["u1", "u2"])


def test_names_of_another_plants_setpoint_filter_are_refused(tmp_path):
    """A plant ``twin`` defines ``twin_ref_init`` and ``TWIN_REFGEN_NSTATE`` (its setpoint
    filter): a plant ``twin_ref`` would define ``twin_ref_init`` too (its own ``init``), a
    plant ``twin_refgen`` ``TWIN_REFGEN_NSTATE`` (its own ``NSTATE``)."""
    import re
    import warnings

    from ude_design.codegen.export import generate_library, write_library
    from ude_design.design.spec import DesignSpec, design
    from ude_design.model.analysis import analyze
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = design(analyze(simple(name="twin")), DesignSpec())
    write_library(generate_library(d, "double"), tmp_path)
    text = "".join(p.read_text() for p in tmp_path.glob("twin*.[ch]"))
    names = set(re.findall(r"\b(?:twin|TWIN)_\w+", text))
    assert "twin_ref_init" in names and "TWIN_REFGEN_NSTATE" in names and "TWIN_REFGEN_H" in names
    for bad, clash in (("twin_ref", "twin_ref_init"), ("twin_refgen", "TWIN_REFGEN_NSTATE")):
        with pytest.raises(PlantError, match=rf"plant name '{bad}' ends in .*setpoint filter of a plant 'twin'"):
            simple(name=bad)
        assert clash in names
    simple(name="twin_reference")         # no name of twin's starts with twin_reference_
    assert not any(n.lower().startswith("twin_reference_") for n in names)


def test_an_outputs_own_unit_is_the_one_the_c_library_and_figures_use(tmp_path):
    """Output ``temp`` in degC on the state T in K: the header documents meas, ref and
    d_hat in degC, as the figures label them; an output that is a state but has its own
    name and unit takes that unit, not the state's."""
    import json
    import warnings

    from ude_design.codegen.export import generate_library, write_library
    from ude_design.design.spec import DesignSpec, design
    from ude_design.model.analysis import analyze
    from ude_design.report.figures import output_unit
    plant = make_plant("oven", states=["T"], inputs=["q"], outputs=["T - 273.15"],
                       dynamics={"T": "(q - 0.5*(T - 293.15))/10"}, output_names=["temp"],
                       units={"T": "K", "temp": "degC"}, operating_point={"T": 353.15})
    assert output_unit(plant, 0) == "degC"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = design(analyze(plant), DesignSpec())
    write_library(generate_library(d, "double"), tmp_path)
    header = (tmp_path / "oven.h").read_text()
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert "(degC)" in header and "temp" in header
    assert any("degC" in m for m in manifest["meas"]) and not any("(K)" in m for m in manifest["meas"])
    named = make_plant("oven2", states=["x"], inputs=["q"], outputs=["x"], dynamics={"x": "q - x"},
                       output_names=["level"], units={"x": "cm", "level": "mm"})
    from ude_design.design.structures.base import output_doc
    assert output_unit(named, 0) == "mm" and output_doc(named, 0, 1).endswith("(mm/s)")


def test_plant_functions_are_built_once_per_plant_and_keywords():
    from ude_design.model.equilibrium import plant_functions
    from ude_design.model.plantfile import load_plant_file
    p1, p2 = load_plant_file("wing-rock").plant, load_plant_file("wing-rock").plant
    assert p1 is not p2 and p1 == p2
    f = plant_functions(p1, "nominal")
    assert plant_functions(p2, "nominal") is f                       # equal plants share
    assert plant_functions(p1, "true") is not f
    assert plant_functions(p1, "nominal", input_scale=2.0) is not f
    name = p1.parameters[0].name
    v = plant_functions(p1, "nominal", values={name: 3.0})
    assert v is not f and plant_functions(p1, "nominal", values={name: 3}) is v
    # and each answers for its own keywords: twice the input gain doubles dF/du
    x0 = [float(c) for c in p1.operating_point]
    u0 = [float(c) for c in p1.operating_input]
    B1 = f.jacobians(x0, u0)[1]
    B2 = plant_functions(p1, "nominal", input_scale=2.0).jacobians(x0, u0)[1]
    assert np.allclose(B2, 2 * B1, rtol=1e-14, atol=0) and np.any(B1 != 0)
