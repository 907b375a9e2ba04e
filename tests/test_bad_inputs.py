"""The catalogue of bad inputs: every one is refused by the rule.

The rule (README, docs/errors.md): a user's mistake gives exit code 2 and exactly one
line on standard error, starting ``error:``, with no traceback and no
output folder left behind; in Python, an error of the project's own hierarchy
(:class:`ude_design.errors.UdeDesignError`), never a ``TypeError``,
``AttributeError`` or ``LinAlgError`` from below.

Plant-file and command-line cases run in-process (``ude_design.cli.main`` with
``capsys``) in a fresh working folder; a few run as subprocesses, as a user runs the
command. No test reads a clock: a hang is caught by the suite's timeout, and how long
an error takes is measured by ``benchmarks/error_latency.py``.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from ude_design.cli import main
from ude_design.errors import UdeDesignError

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
WING_ROCK = (EXAMPLES / "wing_rock.toml").read_text()

DBL = """
name = "dbl"
[plant]
states = ["x1", "x2"]
inputs = ["u"]
outputs = ["x1"]
[plant.dynamics]
x1 = "x2"
x2 = "a*x1 + b*u"
[plant.nominal]
a = -1.0
b = 2.0
"""


def wing_rock(*edits):
    """The wing-rock file with textual edits (old, new)."""
    text = WING_ROCK
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new, 1)
    return text


def dbl(*edits):
    text = DBL
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new, 1)
    return text


def chain(n: int) -> str:
    xs = [f"x{i}" for i in range(1, n + 1)]
    dyn = "\n".join(f'{a} = "{b}"' for a, b in zip(xs, xs[1:] + ["u"]))
    return (f'name = "chain{n}"\n[plant]\nstates = {xs!r}\ninputs = ["u"]\noutputs = ["x1"]\n'
            f"[plant.dynamics]\n{dyn}\n").replace("'", '"')


def mimo(out_names):
    return ('name = "mimo"\n[plant]\nstates = ["a", "b"]\ninputs = ["u1", "u2"]\n'
            'outputs = ["a", "b"]\n' f"output_names = {out_names!r}\n".replace("'", '"')
            + '[plant.dynamics]\na = "u1"\nb = "u2"\n')


# (id, plant file text or None for wing-rock, extra arguments, fragment of the message)
INTEGRATOR = """
name = "integ"
[plant]
states = ["x"]
inputs = ["u"]
outputs = ["x"]
[plant.dynamics]
x = "u"
"""


PLANT_FILES = [
    ("name_newline", wing_rock(('name = "wing_rock"', 'name = "tp\\n"')), "plant name 'tp\\n'"),
    ("name_math_h", wing_rock(('name = "wing_rock"', 'name = "math"')), "<math.h>"),
    ("name_stddef_h", wing_rock(('name = "wing_rock"', 'name = "stddef"')), "<stddef.h>"),
    ("name_keyword", wing_rock(('name = "wing_rock"', 'name = "static"')), "C keyword"),
    ("name_a_number", wing_rock(('name = "wing_rock"', 'name = 3')), "'name' = 3 is not a string"),
    # a constant that overflows is no operating point's fault; a gain t*u vanishes at t = 0
    ("constant_overflow", wing_rock(('p   = "c1 + ', 'p   = "2.0**10000 + c1 + ')),
     "not finite at the operating point nor elsewhere: a constant overflows"),
    ("gain_in_t", INTEGRATOR.replace('x = "u"', 'x = "t*u"'), "the nominal model is taken at t = 0"),
    ("name_300_chars", wing_rock(('name = "wing_rock"', f'name = "{"a" * 300}"')), "300 characters"),
    ("name_19_chars", wing_rock(('name = "wing_rock"', f'name = "{"b" * 19}"')), "19 characters"),
    ("name_example_main", wing_rock(('name = "wing_rock"', 'name = "example_main"')), "example_main"),
    ("name_upper_case", wing_rock(('name = "wing_rock"', 'name = "Wing"')), "plant name 'Wing'"),
    ("outputs_th_TH", mimo(["th", "TH"]), "differ only in case"),
    ("fullwidth_p", wing_rock(('p   = "c1', 'p   = "\uff50 + c1')), "U+FF50"),
    ("non_ascii_state", dbl(('states = ["x1", "x2"]', 'states = ["x1", "x\u00b2"]')), "non-ASCII"),
    ("duplicate_states", wing_rock(('states  = ["phi", "p"]', 'states  = ["phi", "phi"]')),
     "listed twice in the states"),
    ("states_string", dbl(('states = ["x1", "x2"]', 'states = "x1"')), "plant.states"),
    ("exp_1000", dbl(('x2 = "a*x1 + b*u"', 'x2 = "exp(1000)*x1 + b*u"')), "operating point"),
    ("parameter_1e308", wing_rock(("c2 = -26.7", "c2 = 1e308")), "1e+308"),
    ("parameters_all_1e308", dbl(("a = -1.0", "a = 1e308"), ("b = 2.0", "b = 1e308")), "1e+308"),
    ("c6_1e308", wing_rock(("c6 = 0.75", "c6 = 1e308")), "1e+308"),
    ("c6_1e-308", wing_rock(("c6 = 0.75", "c6 = 1e-308"), ("c1 = 5.0", "c1 = 0.0")),
     "too small to tell from zero"),
    ("zero_in_denominator", dbl(('x2 = "a*x1 + b*u"', 'x2 = "x1/c + b*u"'), ("b = 2.0", "b = 2.0\nc = 0.0")),
     "c = 0 in a denominator"),
    ("tower", wing_rock(('p   = "c1', 'p   = "phi**phi**phi**phi**phi**phi + c1')), "not finite"),
    ("tau_1e-300", wing_rock(("tau = 0.01", "tau = 1e-300")), "tau = 1e-300"),
    ("tau_1e300", wing_rock(("tau = 0.01", "tau = 1e300")), "tau = 1e+300"),
    ("sample_time_1e-300", wing_rock(("sample_time = 0.001", "sample_time = 1e-300")), "1e-300"),
    ("sample_time_1e300", wing_rock(("sample_time = 0.001", "sample_time = 1e300")), "1e+300"),
    ("observer_unstable", wing_rock(("observer = { poles = [-100.0, -100.0] }",
                                     "observer = { poles = [40.0, 40.0] }")), "unstable poles"),
    ("observer_nan", wing_rock(("observer = { poles = [-100.0, -100.0] }",
                                "observer = { poles = [nan, -100.0] }")), "finite"),
    ("observer_inf", wing_rock(("observer = { poles = [-100.0, -100.0] }",
                                "observer = { poles = [-inf, -100.0] }")), "finite"),
    ("observer_huge", wing_rock(("observer = { poles = [-100.0, -100.0] }",
                                 "observer = { poles = [-1e300, -1e300] }")), "larger in magnitude"),
    ("observer_count", wing_rock(("observer = { poles = [-100.0, -100.0] }",
                                  "observer = { poles = [-100.0] }")), "needs 2 poles"),
    ("outer_zero", wing_rock(("outer = { settling_time = 2.0, damping = 0.8 }",
                              "outer = { poles = [0.0, -2.0] }")), "zero pole"),
    ("allow_unstable_string", wing_rock(("[design]\n", '[design]\nallow_unstable = "yes"\n')),
     "allow_unstable must be true or false"),
    ("unknown_design_key", wing_rock(("[design]\n", "[design]\nobserver_poles = [1]\n")), "unknown key"),
    ("saturation_reversed", wing_rock(("[design]\n", "[design]\nsaturation = { min = 1.0, max = -1.0 }\n")),
     "min < max"),
    ("E_undefined", dbl(('x2 = "a*x1 + b*u"', 'x2 = "E*x1 + b*u"')), "exp(1)"),
    ("not_affine", dbl(('x2 = "a*x1 + b*u"', 'x2 = "a*x1 + sin(u)"')), "not affine"),
    ("nominal_string", dbl(("a = -1.0", 'a = "-1.0"')), "must be a number"),
    ("missing_plant", 'name = "x"\n', "[plant] table is missing"),
    ("invalid_toml", "name = \n", "invalid TOML"),
    ("chain_14_conditioning", chain(14), "beyond what double precision holds"),
    ("chain_50_conditioning", chain(50), "double precision"),
]


@pytest.fixture(scope="module", autouse=True)
def warm():
    """Import the heavy packages and design once (the cases then run quickly; how long
    an error takes is measured by benchmarks/error_latency.py, not asserted here)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from ude_design.pipeline import load_design
        load_design("wing-rock")


def tree(root: Path) -> set:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def assert_rule(capsys, argv, fragment, root: Path, before: set):
    rc = main(argv)
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert rc == 2, (argv, out[-500:], err[-2000:])
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    assert fragment in lines[0], lines[0]
    assert tree(root) == before, "left files behind: " + ", ".join(sorted(tree(root) - before))


@pytest.mark.parametrize("verb", ["design", "generate"])
@pytest.mark.parametrize("key,text,fragment", PLANT_FILES, ids=[c[0] for c in PLANT_FILES])
def test_plant_file(tmp_path, monkeypatch, capsys, verb, key, text, fragment):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "plant.toml"
    path.write_text(text, encoding="utf-8")
    argv = [verb, str(path)] + (["-o", str(tmp_path / "out" / "lib")] if verb == "generate" else [])
    assert_rule(capsys, argv, fragment, tmp_path, tree(tmp_path))


def test_non_utf8_file(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "latin1.toml"
    path.write_bytes(DBL.replace('"dbl"', '"d\xe9"').encode("latin-1"))
    assert_rule(capsys, ["design", str(path)], "not UTF-8", tmp_path, tree(tmp_path))


# ----------------------------------------------------------------- command lines
COMMAND_LINES = [
    ("observer_nan", ["design", "wing-rock", "--observer-poles=nan,-50"], "finite"),
    ("observer_inf", ["design", "wing-rock", "--observer-poles=-inf,-inf"], "finite"),
    ("observer_1e300", ["design", "wing-rock", "--observer-poles=-1e300,-1e300"], "larger in magnitude"),
    ("outer_1e400", ["design", "wing-rock", "--outer-poles=-1e400,-2"], "finite"),
    ("observer_unstable", ["design", "wing-rock", "--observer-poles=40,40"], "allow_unstable"),
    ("outer_zero", ["design", "wing-rock", "--outer-poles=0,-2"], "zero pole"),
    ("observer_empty", ["design", "wing-rock", "--observer-poles="], "at least one pole"),
    ("observer_word", ["design", "wing-rock", "--observer-poles=fast"], "not a number"),
    ("observer_count", ["design", "wing-rock", "--observer-poles=-50"], "needs 2 poles"),
    ("generate_unstable", ["generate", "wing-rock", "-o", "out/lib", "--observer-poles=40,40"],
     "allow_unstable"),
    ("tau_1e-300", ["design", "wing-rock", "--tau", "1e-300"], "1e-300"),
    ("tau_1e300", ["generate", "wing-rock", "-o", "out/lib", "--tau", "1e300"], "1e+300"),
    ("tau_negative", ["design", "wing-rock", "--tau=-0.1"], "positive"),
    ("sample_time_1e-300", ["generate", "wing-rock", "-o", "out/lib", "--sample-time", "1e-300"], "1e-300"),
    ("sample_time_1e300", ["design", "wing-rock", "--sample-time", "1e300"], "1e+300"),
    ("sample_time_growth", ["design", "wing-rock", "--sample-time", "1e4"], "too long for this plant"),
    ("sample_time_word", ["design", "wing-rock", "--sample-time", "fast"], "not a number"),
    ("discretization", ["design", "wing-rock", "--discretization", "bogus"], "discretization"),
    ("discretization_case", ["design", "wing-rock", "--discretization=Euler"],
     "--discretization must be one of euler, tustin, zoh, rk4, got 'Euler'"),
    ("structure", ["design", "wing-rock", "--structure", "pid"], "structure"),
    ("structure_empty", ["design", "wing-rock", "--structure="], "--structure must be one of"),
    # x' = u (no observer in its [design], no plant mode): nothing to default the estimator from
    ("outer_zero_default_observer", ["design", str(EXAMPLES / "integrator.toml"), "--outer-poles=0",
                                     "--allow-unstable"], "[design].observer: no default estimator bandwidth"),
    ("outer_zero_default_tau", ["design", str(EXAMPLES / "integrator.toml"), "--outer-poles=0",
                                "--allow-unstable", "--structure", "iol_ude"], "[design].ude.tau: no default"),
    ("precision_half", ["generate", "wing-rock", "-o", "out/lib", "--precision=half"], "invalid choice"),
    ("unknown_verb", ["desing", "wing-rock"], "invalid choice"),
    ("unknown_option", ["design", "wing-rock", "--poles=-1"], "unrecognized arguments"),
    ("missing_plant_argument", ["design"], "required"),
    ("missing_output_option", ["generate", "wing-rock"], "-o/--output"),
    ("no_such_plant", ["design", "no-such-plant.toml"], "neither a built-in plant"),
    ("verify_samples_negative", ["verify", "wing-rock", "--samples=-5"], "--samples"),
    ("verify_samples_zero", ["verify", "wing-rock", "--samples", "0"], "--samples"),
    ("verify_samples_huge", ["verify", "wing-rock", "--samples", str(10 ** 12)], "--samples"),
    ("verify_samples_word", ["verify", "wing-rock", "--samples", "many"], "invalid int value"),
    ("verify_library_missing", ["verify", "wing-rock", "--library", "nowhere"], "does not exist"),
    ("verify_library_a_file", ["verify", "wing-rock", "--library", str(EXAMPLES / "wing_rock.toml")],
     "is a file, not a folder"),
    ("run_duration_1e9", ["run", "wing-rock", "--duration", "1e9", "-o", "out/run"], "samples"),
    ("run_duration_negative", ["run", "wing-rock", "--duration", "-1", "-o", "out/run"], "positive"),
    ("report_duration_zero", ["report", "-o", "out/report", "--duration", "0"], "positive"),
    ("target_board", ["target", "wing-rock", "--board", "stm32"], "stm32"),
]


@pytest.mark.parametrize("key,argv,fragment", COMMAND_LINES, ids=[c[0] for c in COMMAND_LINES])
def test_command_line(tmp_path, monkeypatch, capsys, key, argv, fragment):
    monkeypatch.chdir(tmp_path)
    assert_rule(capsys, argv, fragment, tmp_path, tree(tmp_path))


def test_target_samples_zero(tmp_path, monkeypatch, capsys):
    from ude_design.target.cross import find_toolchain
    monkeypatch.chdir(tmp_path)
    fragment = "--samples" if find_toolchain() is not None else "error"
    assert_rule(capsys, ["target", "wing-rock", "--samples", "0"], fragment, tmp_path, set())
    if find_toolchain() is not None:
        # fewer than the replay's minimum could never pass: refused, not run to a FAIL
        assert_rule(capsys, ["target", "wing-rock", "--samples", "999", "-o", str(tmp_path / "t")],
                    "from 1000", tmp_path, set())


# --------------------------------------------------------------- output folders
@pytest.mark.parametrize("verb", ["generate", "run", "target", "report"])
def test_output_under_a_file(tmp_path, monkeypatch, capsys, verb):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file").write_text("x")
    argv = [verb] + ([] if verb == "report" else ["wing-rock"]) + ["-o", "file/out"]
    assert_rule(capsys, argv, "is not a folder", tmp_path, {"file"})


@pytest.mark.parametrize("verb", ["generate", "run", "report"])
def test_output_is_a_file(tmp_path, monkeypatch, capsys, verb):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "file").write_text("x")
    argv = [verb] + ([] if verb == "report" else ["wing-rock"]) + ["-o", "file"]
    assert_rule(capsys, argv, "exists and is not a folder", tmp_path, {"file"})


@pytest.mark.slow
@pytest.mark.parametrize("where", ["/proc/ude_design_out", "/sys/ude_design_out"])
def test_output_in_pseudo_file_systems(tmp_path, monkeypatch, capsys, where):
    if not Path(where).parent.is_dir():
        pytest.skip(f"no {Path(where).parent} here")
    monkeypatch.chdir(tmp_path)
    assert_rule(capsys, ["generate", "wing-rock", "-o", where], "output folder", tmp_path, set())
    assert not Path(where).exists()


@pytest.mark.parametrize("verb", ["generate", "report"])
def test_output_folder_with_foreign_files(tmp_path, monkeypatch, capsys, verb):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("x")
    argv = [verb] + ([] if verb == "report" else ["wing-rock"]) + ["-o", "mine"]
    assert_rule(capsys, argv, "thesis.tex", tmp_path, {"mine", "mine/thesis.tex"})


# ------------------------------------------------------------- verify --library
@pytest.fixture(scope="module")
def libraries(tmp_path_factory):
    root = tmp_path_factory.mktemp("libs")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["generate", "srv02", "-o", str(root / "srv02")]) == 0
        assert main(["generate", "wing-rock", "-o", str(root / "iol"), "--structure", "iol"]) == 0
        assert main(["generate", "wing-rock", "-o", str(root / "float"), "--precision", "float"]) == 0
    (root / "empty").mkdir()
    return root


@pytest.mark.parametrize("lib,extra,fragment", [
    ("srv02", [], "is for the plant 'srv02'"),
    ("iol", [], "not generated from this design"),
    ("float", ["--precision", "double"], "is in float"),
    ("empty", [], "no manifest.json"),
])
@pytest.mark.slow
def test_verify_library_of_another_design(libraries, tmp_path, monkeypatch, capsys, lib, extra,
                                          fragment):
    capsys.readouterr()
    monkeypatch.chdir(tmp_path)
    argv = ["verify", "wing-rock", "--library", str(libraries / lib), *extra]
    assert_rule(capsys, argv, fragment, tmp_path, set())


# ------------------------------------------------------------------ subprocesses
@pytest.mark.parametrize("argv,fragment", [
    (["generate", "wing-rock", "-o", "out", "--precision=half"], "invalid choice"),
    (["design", "wing-rock", "--observer-poles=nan,-50"], "finite"),
    (["run", "wing-rock", "--duration", "1e9"], "samples"),
])
@pytest.mark.slow
def test_as_a_user_runs_it(tmp_path, argv, fragment):
    """The installed command (or ``python -m ude_design.cli``) obeys the same rule."""
    exe = shutil.which("ude-design")
    cmd = [exe] if exe else [sys.executable, "-m", "ude_design.cli"]
    proc = subprocess.run([*cmd, *argv], capture_output=True, text=True, cwd=tmp_path, timeout=120,
                          stdin=subprocess.DEVNULL)
    lines = proc.stderr.splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0], proc.stderr
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------- the API
def _api_cases():
    from ude_design.codegen.clib import load_controller
    from ude_design.codegen.export import generate_library, write_library
    from ude_design.design.spec import DesignSpec, design
    from ude_design.design.stability import analyze_stability
    from ude_design.model.analysis import analyze
    from ude_design.model.expressions import parse_expression
    from ude_design.model.plant import make_plant
    from ude_design.model.plantfile import load_plant_file
    from ude_design.pipeline import load_design
    from ude_design.report.cases import paper_report
    from ude_design.sim.simulate import simulate
    from ude_design.verify.host import verify_library
    from ude_design.verify.pil import pil_verify

    P = dict(states=["x1", "x2"], inputs=["u"], outputs=["x1"], dynamics={"x1": "x2", "x2": "u"})
    cache = {}

    def wr():
        if not cache:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                cache["pf"], cache["d"], _ = load_design("wing-rock")
        return cache["d"]

    nan = float("nan")
    return [
        ("states_string", lambda: make_plant("p", **{**P, "states": "theta"})),
        ("inputs_string", lambda: make_plant("p", **{**P, "inputs": "u"})),
        ("outputs_number", lambda: make_plant("p", **{**P, "outputs": 5})),
        ("nominal_list", lambda: make_plant("p", **P, nominal=[1, 2])),
        ("operating_point_list", lambda: make_plant("p", **P, operating_point=[0, 0])),
        ("dynamics_none", lambda: make_plant("p", **{**P, "dynamics": None})),
        ("dynamics_string", lambda: make_plant("p", **{**P, "dynamics": "x2, u"})),
        ("name_none", lambda: make_plant(None, **P)),
        ("nominal_nan", lambda: make_plant("p", **P, nominal={"a": nan})),
        ("nominal_complex", lambda: make_plant("p", **P, nominal={"a": 1 + 2j})),
        ("units_list", lambda: make_plant("p", **P, units=["m"])),
        ("parse_none", lambda: parse_expression(None, "x", {})),
        ("load_none", lambda: load_plant_file(None)),
        ("load_number", lambda: load_plant_file(123)),
        ("analyze_none", lambda: analyze(None)),
        ("analyze_string", lambda: analyze("wing-rock")),
        ("analyze_known_linear_none", lambda: analyze(wr().plant, known_linear=None)),
        ("analyze_b0_words", lambda: analyze(wr().plant, b0=["a"])),
        ("design_none", lambda: design(None)),
        ("design_spec_string", lambda: design(wr().analysis, "fast")),
        ("design_outer_nan", lambda: design(wr().analysis, DesignSpec(outer={"poles": [nan, -2]}))),
        ("design_observer_none", lambda: design(wr().analysis, DesignSpec(observer={"poles": [None, -2]}))),
        ("design_tau_string", lambda: design(wr().analysis, DesignSpec(ude={"tau": "0.1"}))),
        ("spec_table_string", lambda: DesignSpec.from_table("x")),
        ("stability_none", lambda: analyze_stability(None)),
        ("generate_none", lambda: generate_library(None)),
        ("generate_half", lambda: generate_library(wr(), "half")),
        ("write_none", lambda: write_library(None, "somewhere")),
        ("load_controller_missing", lambda: load_controller("no/such/folder")),
        ("load_controller_none", lambda: load_controller(None)),
        ("verify_none", lambda: verify_library(None, None)),
        ("verify_controller_none", lambda: verify_library(wr(), None)),
        ("pil_none", lambda: pil_verify(None, None)),
        ("simulate_none", lambda: simulate(None, None)),
        ("simulate_scenario_none", lambda: simulate(wr(), None)),
        ("paper_report_none", lambda: paper_report(None)),
    ]


API = _api_cases()


@pytest.mark.parametrize("key,call", API, ids=[c[0] for c in API])
def test_api(tmp_path, monkeypatch, key, call):
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(UdeDesignError) as info:
            call()
    assert str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_catalogue_size():
    cli_cases = 2 * len(PLANT_FILES) + len(COMMAND_LINES) + 4 + 3 + 2 + 2 + 4 + 3 + 1 + 1
    assert cli_cases >= 60 and len(API) >= 30


SIMULATION_TABLES = [
    # the reference or the derivative its feedforward needs is not finite on the run
    ("ref_pole", 'reference = "1/t"', "the reference '1/t': not a finite real number at t = 0 s"),
    ("ref_sqrt", 'reference = "sqrt(t)"', "'sqrt(t)': its derivative 1"),
    ("ref_overflow", 'reference = "exp(t)"\nduration = 1000.0', "'exp(t)': not a finite real number at t = 709"),
    ("seed_huge", "seed = 99999999999999999999999", "[simulation].seed must be an integer of at most"),
    ("substeps_huge", "substeps = 1000000000", "[simulation].substeps must be at most 1000"),
    ("x0_huge", "initial_state = { x = 1e300 }", "[simulation].initial_state.x = 1e+300 is beyond"),
]


@pytest.mark.slow
@pytest.mark.parametrize("key,table,fragment", SIMULATION_TABLES, ids=[c[0] for c in SIMULATION_TABLES])
def test_simulation_table(tmp_path, monkeypatch, capsys, key, table, fragment):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "plant.toml"
    path.write_text(INTEGRATOR + "[simulation]\n" + table + "\n", encoding="utf-8")
    assert_rule(capsys, ["run", str(path), "--no-target", "-o", str(tmp_path / "out")], fragment,
                tmp_path, tree(tmp_path))


def test_a_case_name_that_is_a_path(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "plant.toml"
    path.write_text(INTEGRATOR + '[[simulation.cases]]\nname = "../../evil"\n', encoding="utf-8")
    assert_rule(capsys, ["report", str(path), "-o", str(tmp_path / "out")],
                "name '../../evil' must be letters, digits", tmp_path, tree(tmp_path))
