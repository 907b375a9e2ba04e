"""``ude-design analyze`` run as a subprocess: JSON contents, text output, error lines.

All commands are started at once by a module fixture (each one imports SymPy
and CasADi, which dominates the run time) and then checked one by one.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

NMP = """
name = "nmp"
[plant]
states = ["x1", "x2"]
inputs = ["u"]
outputs = ["x1"]
[plant.dynamics]
x1 = "x2 + u"
x2 = "x1 + 2*x2 - u + x1**2"
"""

NO_RELATIVE_DEGREE = """
name = "nord"
[plant]
states = ["x1", "x2"]
inputs = ["u"]
outputs = ["x1"]
[plant.dynamics]
x1 = "-x1"
x2 = "u"
"""

BAD_NAME = NMP.replace('name = "nmp"', 'name = "Not-Valid"')
BAD_OPTION = NMP + '\n[design]\nknown_linear = "bogus"\n'
INJECTION = NMP.replace('x1 = "x2 + u"', "x1 = '''__import__(\"os\").system(\"true\")'''")


def _files(tmp: Path) -> dict:
    files = {
        "nmp.toml": NMP,
        "nord.toml": NO_RELATIVE_DEGREE,
        "badname.toml": BAD_NAME,
        "badoption.toml": BAD_OPTION,
        "injection.toml": INJECTION,
        "invalid.toml": 'name = "x\n[plant\n',
    }
    for name, text in files.items():
        (tmp / name).write_text(text, encoding="utf-8")
    (tmp / "latin1.toml").write_bytes(NMP.replace("nmp", "n\xe9mp").encode("latin-1"))
    return {name: str(tmp / name) for name in [*files, "latin1.toml"]}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    f = _files(tmp)
    commands = {
        "wing_json": ["analyze", "wing-rock", "--json"],
        "wing_text": ["analyze", "wing-rock"],
        "srv_json": ["analyze", "srv02", "--json"],
        "nmp_json": ["analyze", f["nmp.toml"], "--json"],
        "missing": ["analyze", str(tmp / "does_not_exist.toml")],
        "missing_json": ["analyze", str(tmp / "does_not_exist.toml"), "--json"],
        "invalid": ["analyze", f["invalid.toml"]],
        "badname": ["analyze", f["badname.toml"], "--json"],
        "nord": ["analyze", f["nord.toml"]],
        "badoption": ["analyze", f["badoption.toml"]],
        "injection": ["analyze", f["injection.toml"]],
        "latin1": ["analyze", f["latin1.toml"]],
    }
    procs = {key: subprocess.Popen([sys.executable, "-m", "ude_design.cli", *args],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                   stdin=subprocess.DEVNULL)
             for key, args in commands.items()}
    out = {}
    for key, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=120)
        out[key] = (proc.returncode, stdout, stderr)
    return out


def ok_json(runs, key):
    rc, stdout, stderr = runs[key]
    assert rc == 0, stderr
    assert "Traceback" not in stderr
    return json.loads(stdout)


# -------------------------------------------------------------- wing rock JSON
@pytest.mark.slow
def test_wing_rock_json_keys(runs):
    d = ok_json(runs, "wing_json")
    for key in ("name", "states", "inputs", "outputs", "relative_degree", "a", "b", "operating_point",
                "defined_at_operating_point", "b_at_operating_point", "zero_dynamics", "ude_form",
                "warnings"):
        assert key in d, key
    for key in ("dimension", "minimum_phase", "zeros"):
        assert key in d["zero_dynamics"], key
    for key in ("a_bar", "b0", "d"):
        assert key in d["ude_form"], key


@pytest.mark.slow
def test_wing_rock_json_values(runs):
    d = ok_json(runs, "wing_json")
    assert d["name"] == "wing_rock"
    assert d["states"] == ["phi", "p"] and d["inputs"] == ["u"]
    assert d["outputs"] == [{"name": "phi", "expression": "phi"}]
    assert d["relative_degree"] == [2]
    assert d["b"] == [["c6"]]
    assert len(d["a"]) == 1 and all(f"c{i}" in d["a"][0] for i in range(1, 6))
    assert "Abs(phi)" in d["a"][0] and "Abs(p)" in d["a"][0]
    assert d["operating_point"] == {"phi": 0.0, "p": 0.0}
    assert d["defined_at_operating_point"] is True
    assert d["b_at_operating_point"] == [[0.75]]
    assert d["zero_dynamics"]["dimension"] == 0
    assert d["zero_dynamics"]["minimum_phase"] is True
    assert d["zero_dynamics"]["zeros"] == []
    # eq. 50 with eq. 54: a_bar = [c2, c3], b0 = c6
    assert d["ude_form"]["a_bar"] == [[-26.7, 0.765]]
    assert d["ude_form"]["b0"] == [[0.75]]
    assert len(d["ude_form"]["d"]) == 1 and "t" in d["ude_form"]["d"][0]  # eq. 55 is time-varying
    assert d["warnings"] == []


@pytest.mark.slow
def test_wing_rock_text(runs):
    rc, stdout, stderr = runs["wing_text"]
    assert rc == 0 and stderr == ""
    assert "relative degree: [2]" in stdout
    assert "a_bar = [[-26.7, 0.765]]" in stdout


@pytest.mark.slow
def test_srv02_json(runs):
    d = ok_json(runs, "srv_json")
    assert d["relative_degree"] == [2]
    b0 = 0.9 * 0.69 * 0.00767 * 70.0 / (0.0021 * 2.6)  # eq. 59 with section 8.2 values
    assert math.isclose(d["ude_form"]["b0"][0][0], b0, rel_tol=1e-12)
    assert math.isclose(d["b_at_operating_point"][0][0], b0, rel_tol=1e-12)


@pytest.mark.slow
def test_non_minimum_phase_json(runs):
    d = ok_json(runs, "nmp_json")
    zd = d["zero_dynamics"]
    assert zd["dimension"] == 1 and zd["minimum_phase"] is False
    assert len(zd["zeros"]) == 1
    re, im = zd["zeros"][0]
    assert math.isclose(re, 3.0, abs_tol=1e-9) and abs(im) < 1e-9  # y = 0 leaves x2' = 3 x2
    assert any("not minimum phase" in w for w in d["warnings"])
    # the warning is in the JSON, not printed as a Python warning
    assert runs["nmp_json"][2] == ""


# ---------------------------------------------------------------- errors
@pytest.mark.parametrize("key, fragment", [
    ("missing", "neither a built-in plant"),
    ("missing_json", "neither a built-in plant"),
    ("invalid", "invalid TOML"),
    ("badname", "plant name 'Not-Valid'"),
    ("nord", "no relative degree"),
    ("badoption", "known_linear 'bogus' is not valid"),
    ("injection", "dynamics of 'x1'"),
    ("latin1", "not UTF-8"),
])
@pytest.mark.slow
def test_errors_are_one_line(runs, key, fragment):
    rc, stdout, stderr = runs[key]
    assert rc == 2, (stdout, stderr)
    assert "Traceback" not in stderr
    lines = stderr.splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: ")
    assert fragment in lines[0]
    assert stdout == ""


def test_console_script_is_declared():
    # read from pyproject.toml, so the check holds in a source checkout too; the
    # installed metadata must agree when the package is installed
    import tomllib
    from pathlib import Path
    doc = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    assert doc["project"]["scripts"]["ude-design"] == "ude_design.cli:entry"
    scripts = {ep.name: ep.value for ep in metadata.entry_points(group="console_scripts")}
    assert scripts.get("ude-design", "ude_design.cli:entry") == "ude_design.cli:entry"
