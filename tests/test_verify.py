"""Verification of generated libraries (ude_design.verify.host, ``ude-design verify``).

* The committed libraries pass step equivalence (>= 10000 samples; 1e-12 double,
  1e-5 float) and the closed loop, through the API and the command line.
* Mutations a correct verifier must catch are caught: a copy of a committed library
  with one constant or one sign changed fails (exit code 1, ``passed`` false).
  Each perturbation's expected error is estimated in its comment and is at least
  ten times the bound. A change at the level of rounding (one unit in the last
  place of a double constant) is not flagged: the verifier does not fail merely
  because the C differs textually.
* Other structures and discretisations pass step equivalence at fewer samples.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from ude_design.cli import main
from ude_design.codegen.clib import load_controller
from ude_design.codegen.export import generate_library, write_library
from ude_design.pipeline import load_design
from ude_design.verify.host import STEP_BOUND, VerifySettings, step_equivalence, verify_library

ROOT = Path(__file__).resolve().parents[1]
GENERATED = ROOT / "generated"
EXAMPLES = ROOT / "examples"
COMMITTED = [("wing-rock", "wing_rock", "double"), ("wing-rock", "wing_rock", "float"),
             ("srv02", "srv02", "double"), ("srv02", "srv02", "float")]

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="host gcc missing")


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("verify_build")


@pytest.fixture(scope="module")
def loaded():
    """plant -> (plant file, design, stability), cached."""
    cache: dict = {}

    def get(plant: str, **overrides):
        key = (plant, tuple(sorted(overrides.items())))
        if key not in cache:
            cache[key] = load_design(plant, **overrides)
        return cache[key]

    return get


def settings_of(pf, **changes) -> VerifySettings:
    return replace(VerifySettings.from_table(pf.verify, pf.plant), **changes)


# --------------------------------------------------------------------- committed libraries
@pytest.mark.slow
@pytest.mark.parametrize("plant,folder,precision", COMMITTED)
def test_committed_library_verifies(loaded, build_dir, plant, folder, precision):
    pf, design, stability = loaded(plant)
    settings = settings_of(pf)
    assert settings.samples >= 10000
    ctl = load_controller(GENERATED / folder / precision, cache_dir=build_dir)
    report = verify_library(design, ctl, settings, stable=stability.stable["discrete"])
    step, loop = report.step, report.closed_loop
    assert report.precision == precision
    assert step.samples >= 10000 and step.skipped_samples == 0
    assert step.bound == {"double": 1e-12, "float": 1e-5}[precision]
    assert step.max_rel_err <= step.bound
    # no [verify].duration: closed_loop_samples (5000) samples of T = 1 ms = 5 s
    assert settings.duration is None and settings.closed_loop_samples == 5000
    assert loop.ran and loop.passed and loop.duration == pytest.approx(5.0, rel=1e-12)
    assert loop.max_abs_u > 0 and loop.max_abs_u_diff <= loop.bound * loop.max_abs_u
    assert report.passed


@pytest.mark.slow
def test_cli_verify_json():
    exe = shutil.which("ude-design")
    cmd = [exe] if exe else [sys.executable, "-m", "ude_design.cli"]
    procs = [subprocess.Popen([*cmd, "verify", "wing-rock", "--json", *extra], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
             for extra in (["--precision", "double"], [])]
    (single, err1), (both, err2) = (p.communicate(timeout=300) for p in procs)
    assert [p.returncode for p in procs] == [0, 0], err1 + err2
    body = json.loads(single)
    assert {"passed", "step", "closed_loop", "precision"} <= set(body)
    assert body["passed"] is True and body["precision"] == "double"
    assert {"max_rel_err", "samples", "bound"} <= set(body["step"])
    assert {"max_abs_u_diff", "max_abs_y_diff", "duration"} <= set(body["closed_loop"])
    assert body["step"]["samples"] >= 10000 and body["step"]["max_rel_err"] <= 1e-12
    assert body["step"]["bound"] == 1e-12 and body["closed_loop"]["duration"] == pytest.approx(5.0)
    # the default (--precision both): one result per precision
    body = json.loads(both)
    assert body["passed"] is True
    assert [r["precision"] for r in body["results"]] == ["double", "float"]
    for r in body["results"]:
        assert {"passed", "step", "closed_loop", "precision"} <= set(r) and r["passed"]
    assert body["results"][1]["step"]["bound"] == 1e-5


# --------------------------------------------------------------------- mutations
def mutated(tmp_path: Path, folder: str, precision: str, old: str, new: str, *,
            count: int, section: str | None = None) -> Path:
    """A copy of a committed library with ``old`` replaced by ``new`` (``count`` times,
    optionally only inside the function ``section``)."""
    d = tmp_path / f"{folder}_{precision}_mutant"
    shutil.copytree(GENERATED / folder / precision, d)
    c = d / f"{folder}.c"
    text = c.read_text()
    if section:
        start = text.index(f"int {folder}_{section}(")
        end = text.index("\n}\n", start)
        head, body, tail = text[:start], text[start:end], text[end:]
    else:
        head, body, tail = "", text, ""
    assert body.count(old) == count, (old, body.count(old))
    c.write_text(head + body.replace(old, new) + tail)
    return d


# (name, library, old, new, occurrences, function, expected worst relative error)
MUTATIONS = [
    # T*beta2 of the observer, last digit (relative 1e-10): x[1] moves by 1e-9 |e|,
    # e = meas - x[0] up to 2 against a scale S ~ 50: ~ 4e-11
    ("observer_gain_last_digit", "wing_rock", "double", "10.126885225", "10.126885226", 3, None),
    # the same only in step (the fused kernel): caught by the step check alone
    ("observer_gain_in_step_only", "wing_rock", "double", "10.126885225", "10.126885226", 2, "step"),
    # T k beta2 / tau of the UDE state, last digit: x[2] moves by 1e-7 |e| against
    # S ~ 2000: ~ 5e-11
    ("ude_gain_last_digit", "wing_rock", "double", "1012.6885225", "1012.6885226", 1, "update"),
    # the outer loop's a_bar/b0 term, eighth digit: u moves by 1e-8 |x[0]| against
    # S ~ 60: ~ 8e-11
    ("output_constant", "wing_rock", "double", "35.6 * s->x[0]", "35.60000001 * s->x[0]", 1, "output"),
    # a + turned into a - in one line of update: x[1] off by 2 T x[2], x[2] up to 10
    ("sign_flip_in_update", "wing_rock", "double", "p7 = p5 + p6", "p7 = p5 - p6", 1, "update"),
    # srv02: the observer's T*beta1 0.2 -> 0.2000000001 (relative 5e-10): x[0] moves
    # by 1e-10 |e| against S ~ 3: ~ 3e-11
    ("srv02_observer_gain", "srv02", "double", "0.2 * p0", "0.2000000001 * p0", 1, "update"),
    # float: T*beta2 off by 1e-3 relative: ~ 4e-4 against the bound 1e-5
    ("float_observer_gain", "wing_rock", "float", "10.1268854f", "10.1368854f", 3, None),
]


@pytest.mark.slow
@pytest.mark.parametrize("name,folder,precision,old,new,count,section", MUTATIONS,
                         ids=[m[0] for m in MUTATIONS])
def test_mutation_is_caught(loaded, tmp_path, build_dir, capsys,
                            name, folder, precision, old, new, count, section):
    plant = folder.replace("_", "-")
    d = mutated(tmp_path, folder, precision, old, new, count=count, section=section)
    rc = main(["verify", plant, "--library", str(d), "--precision", precision, "--json"])
    out = capsys.readouterr().out
    assert rc == 1
    body = json.loads(out)
    assert body["passed"] is False and body["step"]["passed"] is False
    assert body["step"]["max_rel_err"] > 10 * STEP_BOUND[precision]
    if section == "step":
        assert body["step"]["worst"].startswith("step ")
    # the API's step check says the same, on the same samples (the file's [verify]
    # settings and seed): the closed loop, which the command ran above, is not run again
    pf, design, stability = loaded(plant)
    step = step_equivalence(design, load_controller(d, cache_dir=build_dir), settings_of(pf))
    assert not step.passed and step.samples == body["step"]["samples"]
    assert step.max_rel_err == pytest.approx(body["step"]["max_rel_err"], rel=1e-9)


@pytest.mark.slow
def test_rounding_level_change_is_not_flagged(loaded, tmp_path, build_dir, capsys):
    """One unit in the last place of 4/3 (relative 1.7e-16) is far below 1e-12."""
    d = mutated(tmp_path, "wing_rock", "double", "1.3333333333333333", "1.3333333333333335",
                count=2, section="output")
    assert "1.3333333333333335" in (d / "wing_rock.c").read_text()
    rc = main(["verify", "wing-rock", "--library", str(d), "--precision", "double", "--json"])
    body = json.loads(capsys.readouterr().out)
    assert rc == 0 and body["passed"] is True
    assert body["step"]["max_rel_err"] <= 1e-12


@pytest.mark.slow
def test_unmodified_copy_passes(tmp_path, capsys):
    """The mutation tests' copy-and-verify path passes when nothing is changed."""
    d = tmp_path / "copy"
    shutil.copytree(GENERATED / "wing_rock" / "double", d)
    assert main(["verify", "wing-rock", "--library", str(d), "--precision", "double"]) == 0
    assert "verdict: PASS" in capsys.readouterr().out


# --------------------------------------------------------------------- other designs
SATURATED = "saturation = { min = -2.0, max = 2.0 }"
OTHER = [
    ("wing-rock", {"structure": "iol"}),
    ("wing-rock", {"structure": "iol_ude"}),
    ("wing-rock", {"structure": "iol_udem"}),
    ("srv02", {"structure": "iol_udem"}),
    ("wing-rock", {"discretization": "zoh"}),
    ("wing-rock", {"discretization": "tustin"}),
    ("wing-rock", {"discretization": "rk4"}),
    ("saturated", {}),
]


@pytest.fixture(scope="module")
def saturated_plant(tmp_path_factory):
    text = (EXAMPLES / "wing_rock.toml").read_text()
    path = tmp_path_factory.mktemp("sat") / "wing_rock_sat.toml"
    path.write_text(text.replace("[design]\n", f"[design]\n{SATURATED}\n", 1))
    return str(path)


@pytest.mark.slow
@pytest.mark.parametrize("precision", ["double", "float"])
@pytest.mark.parametrize("plant,overrides", OTHER,
                         ids=[f"{p}-{'-'.join(o.values()) or 'saturated'}" for p, o in OTHER])
def test_other_designs_verify(loaded, saturated_plant, tmp_path, build_dir, plant, overrides,
                              precision):
    source = saturated_plant if plant == "saturated" else plant
    pf, design, stability = loaded(source, **overrides)
    for key, value in overrides.items():
        assert getattr(design, key) == value
    if plant == "saturated":
        assert design.saturation is not None
    write_library(generate_library(design, precision), tmp_path / "lib")
    ctl = load_controller(tmp_path / "lib", cache_dir=build_dir)
    settings = settings_of(pf, samples=2000)
    result = step_equivalence(design, ctl, settings)
    assert result.samples >= 1990
    assert result.max_rel_err <= STEP_BOUND[precision], result
    assert result.passed


@pytest.mark.slow
def test_a_closed_loop_at_rest_is_not_a_comparison(tmp_path):
    """x' = -x + u from x = 0 towards r = 0 (the operating point, nominal = true): u = 0,
    y = 0, d_hat = 0 throughout, so the two runs would agree on nothing. The check runs
    from the default disturbed start instead, says so, and then compares a moving u."""
    from ude_design.design.spec import DesignSpec, design
    from ude_design.model.analysis import analyze
    from ude_design.model.plant import make_plant
    from ude_design.verify.host import closed_loop
    import warnings
    plant = make_plant("rest", states=["x"], inputs=["u"], outputs=["x"], dynamics={"x": "-x + u"})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = design(analyze(plant), DesignSpec())
    write_library(generate_library(d, "double"), tmp_path)
    ctl = load_controller(tmp_path)
    settings = VerifySettings.from_table({"initial_state": {"x": 0.0}}, plant)
    r = closed_loop(d, ctl, settings)
    assert "equilibrium" in r.note and r.passed
    assert r.max_abs_u > 1e-3                  # the start x = 0.1 makes the loop move
