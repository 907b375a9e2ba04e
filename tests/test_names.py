"""Names that would break the C, and names that must work (issue: hardening, section 1).

The identifier limits are checked by counting the identifiers in generated headers
and sources (a regular expression over the C text), independently of the limits the
code declares; the C99 numbers (31 significant characters for external identifiers,
63 for macro names) are from the standard, 5.2.4.1.
"""
from __future__ import annotations

import re
import shutil
import warnings

import numpy as np
import pytest
import sympy as sp

from ude_design.errors import PlantError, PlantFileError
from ude_design.model.analysis import analyze
from ude_design.model.expressions import parse_expression
from ude_design.model.plant import make_plant
from ude_design.model.plantfile import parse_plant_file
from ude_design.design.spec import DesignSpec, design

needs_cc = pytest.mark.skipif(shutil.which("gcc") is None, reason="host C compiler missing")

DBL = dict(states=["x1", "x2"], inputs=["u"], outputs=["x1"],
           dynamics={"x1": "x2", "x2": "-x1 + u"})


def doc(name, **plant):
    p = {"states": ["x1", "x2"], "inputs": ["u"], "outputs": ["x1"],
         "dynamics": {"x1": "x2", "x2": "-x1 + u"}}
    p.update(plant)
    return {"name": name, "plant": p}


# ------------------------------------------------------------------- plant names
@pytest.mark.parametrize("name", ["tp\n", "tp\r\n", "wing_rock\n", "\ntp", "tp ", "a\x00"])
def test_trailing_newline_and_other_whitespace_refused(name):
    with pytest.raises(PlantError, match="plant name .* is not valid"):
        make_plant(name, **DBL)
    with pytest.raises(PlantFileError, match="plant name"):
        parse_plant_file(doc(name))


@pytest.mark.parametrize("name", ["math", "stddef", "stdio", "stdint", "features",
                                  "newlib", "assert", "errno", "time", "string"])
def test_header_names_refused(name):
    with pytest.raises(PlantError, match=rf"'{name}' is .*C header .*<{name}.h>"):
        make_plant(name, **DBL)


@pytest.mark.parametrize("name", ["int", "static", "while", "restrict", "inline", "bool", "nullptr"])
def test_c_keywords_refused(name):
    with pytest.raises(PlantError, match=rf"'{name}' is a C keyword"):
        make_plant(name, **DBL)


@pytest.mark.parametrize("name", ["example_main", "manifest"])
def test_names_of_library_files_refused(name):
    with pytest.raises(PlantError, match="file the library folder holds"):
        make_plant(name, **DBL)


@pytest.mark.parametrize("name", ["a__b", "plant_"])
def test_double_and_trailing_underscore_refused(name):
    with pytest.raises(PlantError, match="no '__'"):
        make_plant(name, **DBL)


def test_name_length_limit():
    make_plant("a" * 17, **DBL)
    # 18 + len("_init_bumpless") = 32, one beyond C99's 31 for external identifiers
    with pytest.raises(PlantError, match="18 characters long; at most 17.*31"):
        make_plant("a" * 18, **DBL)
    with pytest.raises(PlantFileError, match="300 characters long"):
        parse_plant_file(doc("a" * 300))


# ------------------------------------------------------------------- symbol names
def test_symbol_names_match_entirely():
    with pytest.raises(PlantError, match="state name 'x1\\\\n' is not valid"):
        make_plant("p", **{**DBL, "states": ["x1\n", "x2"]})
    with pytest.raises(PlantError, match="at most 32"):
        make_plant("p", **{**DBL, "states": ["x" * 33, "x2"],
                           "dynamics": {"x" * 33: "x2", "x2": "u"}, "outputs": ["x" * 33]})


def test_output_names_differing_in_case_refused():
    with pytest.raises(PlantError, match=r"'th' and 'TH' differ only in case.*MIMO_REF_TH"):
        make_plant("mimo", states=["th", "TH"], inputs=["u1", "u2"], outputs=["th", "TH"],
                   dynamics={"th": "u1", "TH": "u2"})
    with pytest.raises(PlantError, match="differ only in case"):
        make_plant("mimo", states=["a", "b"], inputs=["u1", "u2"], outputs=["a", "b"],
                   dynamics={"a": "u1", "b": "u2"}, output_names=["Ya", "yA"])


def test_non_ascii_names_and_expressions_refused():
    # U+FF50 (fullwidth p) would be folded to 'p' by Python's parser (NFKC)
    with pytest.raises(PlantError, match=r"non-ASCII character 'ｐ' \(U\+FF50\)"):
        make_plant("wr", states=["phi", "p"], inputs=["u"], outputs=["phi"],
                   dynamics={"phi": "\uff50", "p": "u"})
    with pytest.raises(PlantError, match="non-ASCII character 'φ'"):
        make_plant("wr", states=["φ", "p"], inputs=["u"], outputs=["φ"],
                   dynamics={"φ": "p", "p": "u"})
    p = sp.Symbol("p", real=True)
    with pytest.raises(PlantError, match="non-ASCII"):
        parse_expression("2*\uff50", "test", {"p": p})
    # and in a plant file, with the file named
    with pytest.raises(PlantFileError, match=r"^f.toml: dynamics of 'x1': non-ASCII"):
        parse_plant_file(doc("p", dynamics={"x1": "\uff58\uff12", "x2": "u"}), "f.toml")


def test_e_is_no_constant_any_more():
    x = sp.Symbol("x", real=True)
    assert parse_expression("exp(1)*x", "t", {"x": x}) == sp.E * x
    with pytest.raises(PlantError, match=r"unknown name 'E'.*exp\(1\)"):
        parse_expression("E*x", "t", {"x": x})


# ------------------------------------------------------- I and E as ordinary names
def beam():
    """A torsional beam: inertia I, modulus E, length l (second-order, b = 1/I)."""
    return make_plant(
        "beam", states=["th", "w"], inputs=["u"], outputs=["th"],
        dynamics={"th": "w", "w": "(-E*k/l*th - c*w + u)/I"},
        nominal={"I": 0.5, "E": 2.0, "k": 3.0, "l": 1.5, "c": 0.4},
        true={"I": 0.6})


def test_inertia_I_and_modulus_E_analysis_and_design():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        an = analyze(beam())
        # the gains by hand are the continuous observer's (eq. 27): the emulated design
        d = design(an, DesignSpec(observer={"poles": [-40, -40]}, ude={"tau": 0.025},
                                  discretization="euler"))
    # by hand: y'' = -(E k / (l I)) th - (c / I) w + u / I = -8 th - 0.8 w + 2 u
    assert an.relative_degree == (2,)
    assert an.ude_form.a_bar[0] == pytest.approx((-8.0, -0.8))
    assert an.ude_form.b0[0][0] == pytest.approx(2.0)
    # observer gains of det(sI - A + L C) = (s + 40)^2 with a_bar = (-8, -0.8):
    # beta1 = 80 - 0.8 = 79.2, beta2 = 1600 - 8 - 0.8*79.2 = 1528.64
    assert [float(v) for v in d.L[0]] == pytest.approx([79.2, 1528.64])
    names = {s.name for s in d.plant.parameters}
    assert {"I", "E"} <= names


@needs_cc
@pytest.mark.parametrize("precision", ["double", "float"])
def test_inertia_I_and_modulus_E_generate_and_compile(tmp_path, precision):
    from ude_design.codegen.clib import load_controller
    from ude_design.codegen.export import generate_library, write_library
    from ude_design.verify.host import VerifySettings, verify_library
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = design(analyze(beam()), DesignSpec(observer={"poles": [-40, -40]}, ude={"tau": 0.025}))
    lib = generate_library(d, precision)
    write_library(lib, tmp_path / precision)
    ctl = load_controller(tmp_path / precision, cache_dir=tmp_path / "build")
    from dataclasses import replace
    settings = replace(VerifySettings.from_table({}, d.plant), samples=300, duration=0.5)
    report = verify_library(d, ctl, settings)
    assert report.passed, report.to_dict()


def test_parameter_named_e_with_exp1_simulates_correctly():
    """A parameter named like a constant the numeric printers emit ('e' for exp(1))."""
    from ude_design.sim.plantsim import PlantModel
    plant = make_plant("pe", states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                       dynamics={"x1": "x2", "x2": "-e*x1 + exp(1)*u + select"},
                       nominal={"e": 3.0, "select": 0.5})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = design(analyze(plant), DesignSpec(observer={"poles": [-40, -40]}))
    pm = PlantModel(d, "nominal")
    x = np.array([0.2, -0.1])
    # by hand: x2' = -3*0.2 + 2.718281828*1 + 0.5
    got = pm.advance(x, np.array([1.0]), 0.0, 1e-6, 1)
    assert (got[1] - x[1]) / 1e-6 == pytest.approx(-0.6 + np.e + 0.5, rel=1e-5)


# ------------------------------------------------------- identifier lengths in the C
@needs_cc
def test_longest_names_keep_c_identifiers_within_c99(tmp_path):
    from ude_design.codegen.clib import load_controller
    from ude_design.codegen.export import generate_library, write_library
    name = "abcdefghij_klmnop"[:17].ljust(17, "q")           # 17 characters, the limit
    out_name = "y" * 32
    plant = make_plant(name, states=["x1", "x2"], inputs=["u"], outputs=["x1"],
                       output_names=[out_name], dynamics={"x1": "x2", "x2": "-x1 + u"})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = design(analyze(plant), DesignSpec(observer={"poles": [-40, -40]}))
    lib = generate_library(d, "double")
    write_library(lib, tmp_path / "lib")
    load_controller(tmp_path / "lib", cache_dir=tmp_path / "build")       # compiles, strict flags
    headers = "".join(t for f, t in lib.files.items() if f.endswith(".h"))
    text = "".join(t for f, t in lib.files.items() if f.endswith((".h", ".c")))
    idents = set(re.findall(rf"\b(?:{name}|{name.upper()})\w*", text))
    # external identifiers: the functions the headers declare (not static)
    externals = {i for i in idents if re.search(rf"^(?:int|void)\s+{i}\s*\(", headers, re.M)}
    assert {f"{name}_init", f"{name}_step", f"{name}_output", f"{name}_update"} <= externals
    assert max(len(i) for i in externals) <= 31
    macros = set(re.findall(r"#define\s+(\w+)", text))
    assert f"{name.upper()}_ERR_SINGULAR" in macros and f"{name.upper()}_REF_{out_name.upper()}" in macros
    # macros, types and static functions: C99's 63 for macro names and internal identifiers
    assert max(len(i) for i in idents) <= 63
