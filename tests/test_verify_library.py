"""``verify --library DIR``: the folder must be this design's library; each row once.

The libraries checked are written by ``generate`` here; the manifest facts (name,
precision, content hash) are compared with what the design generates, independently
of how the command prints them.
"""
from __future__ import annotations

import json
import shutil
import warnings

import pytest

from ude_design.cli import main
from ude_design.errors import VerificationError
from ude_design.pipeline import load_design
from ude_design.verify.library import check_library

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="host C compiler missing")


@pytest.fixture(scope="module")
def libs(tmp_path_factory):
    root = tmp_path_factory.mktemp("vl")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for prec in ("double", "float"):
            assert main(["generate", "wing-rock", "-o", str(root / prec), "--precision", prec]) == 0
    return root


@pytest.mark.slow
@pytest.mark.parametrize("prec", ["double", "float"])
def test_each_row_once_in_the_librarys_precision(libs, capsys, prec):
    capsys.readouterr()
    assert main(["verify", "wing-rock", "--library", str(libs / prec), "--samples", "200"]) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.strip().startswith("step equivalence")]
    assert len(rows) == 1 and f" {prec} " in rows[0], out
    assert "verdict: PASS" in out


@pytest.mark.slow
def test_precision_asked_for_is_honoured(libs, capsys):
    capsys.readouterr()
    assert main(["verify", "wing-rock", "--library", str(libs / "float"), "--precision", "float",
                 "--samples", "200", "--json"]) == 0
    body = json.loads(capsys.readouterr().out)
    assert body["precision"] == "float" and body["step"]["samples"] == 200
    assert main(["verify", "wing-rock", "--library", str(libs / "float"), "--precision", "double"]) == 2
    assert "is in float, but --precision double" in capsys.readouterr().err


def quiet_design(*a, **k):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_design(*a, **k)


@pytest.mark.slow
def test_check_library_compares_the_content_hash(libs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, d, _ = load_design("wing-rock")
        _, other, _ = load_design("wing-rock", tau=0.02)
    manifest = json.loads((libs / "double" / "manifest.json").read_text())
    assert check_library(libs / "double", d)["content_hash"] == manifest["content_hash"]
    with pytest.raises(VerificationError, match="not generated from this design") as exc:
        check_library(libs / "double", other)
    # tau = 0.02 against the paper's 0.005 changes the filter gain tau in the manifest
    assert "; gains tau differ:" in str(exc.value)
    _, tdc, _ = quiet_design("wing-rock", structure="iol_tdc")
    with pytest.raises(VerificationError, match="structure 'observer_iol_udem' there, 'iol_tdc' here"):
        check_library(libs / "double", tdc)
    # the command line: design options other than the library's are a mismatch too
    assert main(["verify", "wing-rock", "--library", str(libs / "double"), "--tau", "0.02"]) == 2
