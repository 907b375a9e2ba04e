"""Generation never writes C that does not compile: every literal fits the precision.

Reference values are IEEE 754 facts written by hand: the largest float is
(2 - 2^-23) 2^127 = 3.4028235e38, the smallest normal float 2^-126 = 1.1754944e-38;
the largest double (2 - 2^-52) 2^1023 = 1.7976931348623157e308, the smallest
normal double 2^-1022 = 2.2250738585072014e-308. Headroom: the square root of
the largest value, sqrt(3.4028235e38) = 1.8446743e19 = 2^64 (to float rounding)
and sqrt(1.797e308) = 1.3407807929942596e154 = 2^512 (to double rounding).
"""
from __future__ import annotations

import shutil
import subprocess
import sys

import pytest

from ude_design.codegen.cemit import headroom, literal
from ude_design.codegen.export import generate_library
from ude_design.errors import CodegenError
from ude_design.pipeline import design_of
from ude_design.model.plantfile import load_plant_file

FLT_MAX = (2 - 2.0 ** -23) * 2.0 ** 127
FLT_MIN = 2.0 ** -126
DBL_MAX = (2 - 2.0 ** -52) * 2.0 ** 1023
DBL_MIN = 2.0 ** -1022
GCC = shutil.which("gcc")
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
          "-Wconversion", "-Wshadow"]


def test_headroom_is_the_square_root_of_the_largest_value():
    assert headroom("float") == pytest.approx(2.0 ** 64, rel=1e-7)
    assert headroom("double") == pytest.approx(2.0 ** 512, rel=1e-15)


@pytest.mark.parametrize("value,precision", [
    (FLT_MAX, "float"), (-FLT_MAX, "float"), (FLT_MIN, "float"), (DBL_MAX, "double"),
    (DBL_MIN, "double"), (0.0, "float"), (-0.0, "double"), (1e-300, "double")])
def test_literals_in_range_are_printed(value, precision):
    text = literal(value, precision)
    assert "inf" not in text and "nan" not in text
    body = text.strip("()").rstrip("f")
    assert float(body) == pytest.approx(value, rel=1e-7 if precision == "float" else 0, abs=0)


@pytest.mark.parametrize("value,precision,word", [
    (1e300, "float", "overflows float"), (4e38, "float", "overflows float"),
    (-1e39, "float", "overflows float"), (1e-40, "float", "underflows float"),
    (1e-320, "double", "underflows double"), (float("inf"), "double", "not a finite"),
    (float("nan"), "float", "not a finite"), (-float("inf"), "float", "not a finite")])
def test_literals_out_of_range_are_refused(value, precision, word):
    with pytest.raises(CodegenError, match=word):
        literal(value, precision)


def test_refusal_names_the_value():
    with pytest.raises(CodegenError, match=r"1e\+300"):
        literal(1e300, "float", "the sample time (s)")
    with pytest.raises(CodegenError, match=r"the sample time \(s\) 1e\+300"):
        literal(1e300, "float", "the sample time (s)")


def test_headroom_limit():
    lim = headroom("float")
    assert literal(1e19, "float", limit=lim)
    with pytest.raises(CodegenError, match="headroom"):
        literal(2e19, "float", limit=lim)


def cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "ude_design.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=120, stdin=subprocess.DEVNULL)


@pytest.mark.parametrize("args,names", [
    # refused by the design stage's limits (as `design` refuses them), whatever the precision
    (["--sample-time=1e300", "--precision", "float"], ["sample_time", "1e+300"]),
    (["--sample-time=1e300", "--precision", "double"], ["sample_time", "1e+300"]),
    (["--tau=1e-300", "--precision", "float"], ["tau", "1e-300"]),
    (["--tau=1e-300", "--precision", "double"], ["tau", "1e-300"]),
    (["--sample-time=1e-300", "--precision", "float"], ["sample_time", "1e-300"]),
])
@pytest.mark.slow
def test_generate_refuses_out_of_range_designs(tmp_path, args, names):
    out = tmp_path / "lib"
    proc = cli("generate", "wing-rock", "-o", str(out), *args, cwd=tmp_path)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), proc.stderr
    for n in names:
        assert n in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists()


STIFF = """
name = "stiff"
[plant]
states = ["x1", "x2"]
inputs = ["u"]
outputs = ["x1"]
operating_point = { x1 = 0.0, x2 = 0.0 }
[plant.dynamics]
x1 = "x2"
x2 = "-k*x1 + u"
[plant.nominal]
k = 1e21
[design]
outer = { poles = [-2.0, -3.0] }
observer = { poles = [-1e5, -1e5] }
ude = { tau = 0.05 }
discretization = "euler"
"""
# the float range is the test's point, on the emulated design (Euler): the exact
# design of observer poles at -1e5 (sT = -100 at the default T) is refused by the
# design stage as beyond what double holds.
# observer poles at -1e5: beta2 = 1e10 - k is held in double with the 1e10 resolved
# (poles at -20 would need beta2 = 400 - 1e21, whose 400 double rounds away; the
# design stage refuses that as beyond what double precision holds)


def test_a_plant_whose_gains_leave_float_but_not_double(tmp_path):
    """x'' = -k x + u with k = 1e21: u = v - a_bar y_hat - d_hat with a_bar = -k
    needs the constant 1e21, beyond float's headroom (1.8e19), fine in double."""
    path = tmp_path / "stiff.toml"
    path.write_text(STIFF)
    d = design_of(load_plant_file(str(path)))
    with pytest.raises(CodegenError, match="float"):
        generate_library(d, "float")
    lib = generate_library(d, "double")
    assert "1.0e+21" in lib.source
    if GCC:
        for fname, text in lib.files.items():
            (tmp_path / fname).write_text(text)
        proc = subprocess.run([GCC, *STRICT, "-c", str(tmp_path / "stiff.c"), "-o",
                               str(tmp_path / "t.o")], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("plant", ["wing-rock", "srv02"])
@pytest.mark.parametrize("precision", ["float", "double"])
def test_every_literal_of_the_paper_designs_is_finite_in_its_precision(plant, precision):
    import re
    d = design_of(load_plant_file(plant))
    lib = generate_library(d, precision)
    assert "inf" not in re.sub(r"[A-Za-z_]\w*inf\w*|\binfo\w*", "", lib.source)
    assert "nan" not in re.sub(r"[A-Za-z_]*nan[A-Za-z_]*", "", lib.source).lower()


@pytest.mark.slow
def test_generate_cli_refuses_a_constant_float_cannot_hold(tmp_path):
    """The final guard through the command line: the stiff plant passes the design
    stage's limits (double holds it) and is refused in float in one line naming the
    value and float; double writes the library."""
    path = tmp_path / "stiff.toml"
    path.write_text(STIFF)
    out = tmp_path / "lib"
    proc = cli("generate", str(path), "-o", str(out), "--precision", "float", cwd=tmp_path)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("error:") and "float" in lines[0] and "1e+21" in lines[0]
    assert not out.exists()
    proc = cli("generate", str(path), "-o", str(out), "--precision", "double", cwd=tmp_path)
    assert proc.returncode == 0 and (out / "stiff.c").is_file()
