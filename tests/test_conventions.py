"""What a user of a Python package expects of it: ``python -m ude_design``, ``-q``/``-v``
on every verb, a parser that answers before the numerical stack is imported, and the
packaging files (LICENSE, py.typed, CHANGELOG.md)."""
from __future__ import annotations

import contextlib
import io
import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from ude_design import __version__
from ude_design.cli import STRUCTURE_NAMES, _parser, main

ROOT = Path(__file__).resolve().parents[1]
VERBS = ("analyze", "design", "generate", "verify", "run", "report", "compare", "target",
         "robustness", "tune")
HEAVY = ("sympy", "casadi", "numpy", "scipy", "control", "matplotlib")
#: one ``-v`` line: time since the start, the stage, the stage's own time
CLOCK_LINE = re.compile(r"^\[ *\d+\.\d\d s\] .+: \d+\.\d\d s$")


def _main(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(list(argv))
    return rc, out.getvalue(), err.getvalue()


# ------------------------------------------------------------ python -m ude_design
def test_python_dash_m_runs_the_command():
    proc = subprocess.run([sys.executable, "-m", "ude_design", "--version"], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"ude-design {__version__}"
    proc = subprocess.run([sys.executable, "-m", "ude_design", "nosuchverb"], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: ") and proc.stderr.count("\n") == 1
    assert proc.stdout == ""


# ----------------------------------------------------- errors before the imports
_PROBE = """
import sys
from ude_design.cli import main
try:
    rc = main(sys.argv[1:])
except SystemExit as exc:
    rc = exc.code
heavy = sorted({m.split('.')[0] for m in sys.modules} & set(%r))
print("RC", rc, "HEAVY", ",".join(heavy), file=sys.stderr)
""" % (HEAVY,)


@pytest.mark.parametrize("argv", [
    ["--help"],
    ["--version"],
    ["design", "--help"],
    ["design", "wing-rock", "--no-such-option"],
    ["target", "wing-rock", "--opt", "-O9"],
    ["design", "wing-rock", "-q", "-v"],
    ["design", "does_not_exist.toml"],
    ["report", "wing-rock", "does_not_exist.toml"],
], ids=lambda a: " ".join(a))
def test_argument_errors_and_help_come_before_the_numerical_stack(argv, tmp_path):
    proc = subprocess.run([sys.executable, "-c", _PROBE, *argv], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)
    last = proc.stderr.strip().splitlines()[-1]
    m = re.fullmatch(r"RC (\S+) HEAVY ?(.*)", last)
    assert m, proc.stderr
    assert m.group(2) == "", f"{argv} imported {m.group(2)}"
    if argv[-1] in ("--help", "--version"):
        assert m.group(1) in ("0", "None")
    else:
        assert m.group(1) == "2"
        errors = proc.stderr.strip().splitlines()[:-1]
        assert len(errors) == 1 and errors[0].startswith("error: "), proc.stderr


# Modules the analysis and the design do not use: importing them would cost every
# command's start (scipy.optimize alone pulls in scipy.special and scipy.fft, ~0.2 s).
_UNUSED_BY_DESIGN = ("scipy.optimize", "scipy.special", "scipy.fft", "scipy.signal",
                     "scipy.integrate", "control", "matplotlib")
_LOADED = """
import sys
from ude_design.cli import main
try:
    rc = main(sys.argv[1:])
except SystemExit as exc:
    rc = exc.code
print("RC", rc, "LOADED", ",".join(sorted(m for m in %r if m in sys.modules)), file=sys.stderr)
""" % (_UNUSED_BY_DESIGN,)


@pytest.mark.parametrize("argv", [["analyze", "wing-rock"], ["design", "wing-rock"],
                                  ["design", "srv02", "--json"]], ids=" ".join)
def test_analyze_and_design_load_only_the_numerical_stack_they_use(argv, tmp_path):
    env = {**os.environ, "UDE_DESIGN_ANALYSIS_CACHE": "0"}
    proc = subprocess.run([sys.executable, "-c", _LOADED, *argv], capture_output=True,
                          text=True, timeout=300, cwd=tmp_path, env=env)
    m = re.fullmatch(r"RC (\S+) LOADED ?(.*)", proc.stderr.strip().splitlines()[-1])
    assert m, proc.stderr
    assert m.group(1) in ("0", "None"), proc.stderr
    assert m.group(2) == "", f"{' '.join(argv)} imported {m.group(2)}"


def test_the_light_structure_list_is_the_registry():
    from ude_design.design.structures import names
    assert STRUCTURE_NAMES == names()


# ------------------------------------------------------------------------ -q / -v
def test_every_verb_takes_quiet_and_verbose():
    sub = next(a for a in _parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    assert set(sub.choices) == set(VERBS)
    for verb, p in sub.choices.items():
        flags = {s for a in p._actions for s in a.option_strings}
        assert {"-q", "--quiet", "-v", "--verbose"} <= flags, verb


def test_quiet_and_verbose_exclude_each_other():
    rc, out, err = _main("analyze", "wing-rock", "-q", "-v")
    assert rc == 2 and out == ""
    assert err.startswith("error: ") and "-q/--quiet" in err and err.count("\n") == 1


def test_analyze_quiet_prints_nothing_and_verbose_adds_stage_times_on_stderr():
    rc, out, err = _main("analyze", "wing-rock")
    assert rc == 0 and err == "" and "relative degree: [2]" in out
    rc, quiet, err = _main("analyze", "wing-rock", "-q")
    assert rc == 0 and quiet == "" and err == ""
    rc, verbose, err = _main("analyze", "wing-rock", "-v")
    assert rc == 0 and verbose == out            # stdout as without -v
    lines = err.splitlines()
    assert [line.split("] ")[1].split(":")[0] for line in lines] == ["load the plant file",
                                                                       "analysis"]
    assert all(CLOCK_LINE.match(line) for line in lines), err
    # -q changes no JSON
    rc, js, _ = _main("analyze", "wing-rock", "--json", "-q")
    assert rc == 0 and json.loads(js)["relative_degree"] == [2]


@pytest.mark.slow
def test_design_quiet_is_the_linear_verdict_and_its_reasons():
    rc, full, _ = _main("design", "wing-rock")
    rc_q, quiet, err = _main("design", "wing-rock", "-q")
    assert rc == rc_q == 0 and err == ""
    lines = quiet.splitlines()
    # the paper's wing-rock design is WARN (README, quick start): gain and phase margins
    assert lines[0] == "linear verdict: WARN"
    assert len(lines) > 1 and all(line.startswith("  - ") for line in lines[1:])
    assert any("phase margin" in line for line in lines[1:])
    # the same lines, in the same order, as in the full text
    at = full.splitlines().index("linear verdict: WARN")
    assert full.splitlines()[at:at + len(lines)] == lines


def test_generate_quiet_writes_the_library_and_prints_nothing(tmp_path):
    rc, out, err = _main("generate", "wing-rock", "-o", str(tmp_path / "c"), "-q")
    assert rc == 0 and out == "" and err == ""
    assert (tmp_path / "c" / "wing_rock.c").is_file()


@pytest.mark.slow
def test_verify_quiet_is_the_verdict_line():
    rc, out, err = _main("verify", "wing-rock", "--precision", "double", "--samples", "50", "-q")
    assert rc == 0 and err == ""
    assert out == "verdict: PASS\n"


def test_run_quiet_and_verbose(monkeypatch):
    # the CLI's filter over run's progress lines; run_main's own lines are run's tests' (the
    # pipeline itself takes seconds and is not what -q/-v change)
    import ude_design.run

    def fake_run_main(plant, out_dir=None, *, progress=print, **kw):
        for line in ("[  0.0 s] analyse wing_rock", "[  0.6 s] generate C (double)", "",
                     "wing_rock: observer_iol_udem, relative degree [2]", "  done in 1.0 s",
                     "verdict: WARN", "  - phase margin 20 deg is under 30 deg"):
            progress(line)
        return {"verdict": "WARN", "seconds": 1.0,
                "timings": {"analyse_design_stability": 0.25, "simulate": 0.5}}
    monkeypatch.setattr(ude_design.run, "run_main", fake_run_main)
    rc, out, err = _main("run", "wing-rock", "-q")
    assert rc == 0 and err == ""
    assert out == "verdict: WARN\n  - phase margin 20 deg is under 30 deg\n"
    rc, out, err = _main("run", "wing-rock", "-v")
    assert rc == 0 and out.startswith("[  0.0 s] analyse wing_rock\n") and "verdict: WARN" in out
    assert err == "timings: analyse design stability 0.25 s, simulate 0.50 s; total 1.00 s\n"


# ------------------------------------------------------------------- packaging
def test_license_classifiers_and_changelog():
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "The ude-design developers" in text
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert meta["license"] == {"text": "MIT"}
    assert "License :: OSI Approved :: MIT License" in meta["classifiers"]
    assert "Typing :: Typed" in meta["classifiers"]
    assert (ROOT / "ude_design" / "py.typed").is_file()
    changelog = (ROOT / "CHANGELOG.md").read_text()
    assert "## [Unreleased]" in changelog
