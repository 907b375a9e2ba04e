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
     "--discretization must be one of euler, tustin, zoh, rk4, exact, got 'Euler'"),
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
    # more workers than the machine can run: refused before any fork, the limit named
    ("robustness_workers_100000", ["robustness", "wing-rock", "-o", "out/rb", "--workers", "100000"],
     "than this machine can run: at most"),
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


@pytest.mark.parametrize("verb", ["generate", "run", "report", "compare", "design"])
def test_output_is_the_current_folder(tmp_path, monkeypatch, capsys, verb):
    # refused before any work (it failed with "Device or resource busy" once all was done)
    here = tmp_path / "here"
    here.mkdir()
    monkeypatch.chdir(here)
    argv = [verb] + ([] if verb == "report" else ["wing-rock"]) + [
        "--plot" if verb == "design" else "-o", "."]
    assert_rule(capsys, argv, "output folder . is the current folder or holds it", tmp_path,
                {"here"})


def test_a_refused_robustness_campaign_leaves_no_folder(tmp_path, monkeypatch, capsys):
    # a grid point's sample time is refused by the design of that point, after the
    # campaign has started: what it wrote goes, and the folders it created
    import robustness_plants as rp
    monkeypatch.chdir(tmp_path)
    plant = rp.write(tmp_path, rp.DOUBLE_INTEGRATOR, """
[robustness.grid]
sample_time = { min = 1e-12, max = 0.002, points = 2 }
""")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(["robustness", str(plant), "-o", "new/rb", "--workers", "1"])
    lines = capsys.readouterr().err.splitlines()
    assert rc == 2 and len(lines) == 1 and "sample_time = 1e-12 s is outside" in lines[0], lines
    assert tree(tmp_path) == {"plant.toml"}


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
    cli_cases = 2 * len(PLANT_FILES) + len(COMMAND_LINES) + 4 + 3 + 2 + 2 + 4 + 3 + 1 + 1 + 5 + 1
    assert cli_cases >= 60 and len(API) >= 30


SIMULATION_TABLES = [
    # the reference or the derivative its feedforward needs is not finite on the run
    ("ref_pole", 'reference = "1/t"', "the reference '1/t': not a finite real number at t = 0; "),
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


# ------------------------------------------- issue 18: the remaining bad inputs
import numpy as np  # noqa: E402

PEND_RATE = """
name = "pend"
[plant]
states = ["th", "w"]
inputs = ["u"]
outputs = ["w"]
[plant.dynamics]
th = "w"
w = "-sin(th) - 0.1*w + u"
"""

REMAINING_FILES = [
    # (id, plant file text, verb, extra arguments, fragment of the message)
    ("seed_2_64", wing_rock(("seed = 1\nsamples = 500", "seed = 18446744073709551616\nsamples = 500")),
     "robustness", [], "[robustness].seed must be at most 18446744073709551615"),
    ("samples_2_64", wing_rock(("seed = 1\nsamples = 500", "seed = 1\nsamples = 18446744073709551616")),
     "robustness", [], "[robustness].samples must be at most 1000000"),
    ("samples_2_64_under_an_override",
     wing_rock(("seed = 1\nsamples = 500", "seed = 1\nsamples = 18446744073709551616")),
     "robustness", ["--samples", "4"], "[robustness].samples must be at most"),
    ("delay_1e300", wing_rock(("delay = { min = 0.0, max = 0.003, step = 0.001 }", "delay = 1e300")),
     "robustness", [], "[robustness.effects].delay reaches 1e+300 s, longer than case 'main' runs (10 s)"),
    ("delay_range_past_the_run", wing_rock(("delay = { min = 0.0, max = 0.003, step = 0.001 }",
                                            "delay = { min = 0.0, max = 50.0 }")),
     "robustness", [], "delay reaches 50 s"),
    ("range_min_is_max", wing_rock(("c3 = { min = 0.5, max = 1.5 }", "c3 = { min = 0.5, max = 0.5 }")),
     "robustness", [], "[robustness.parameters].c3: min = max = 0.5 does not vary"),
    ("effect_min_is_max", wing_rock(("delay = { min = 0.0, max = 0.003, step = 0.001 }",
                                     "delay = { min = 0.002, max = 0.002 }")),
     "robustness", [], "[robustness.effects].delay: min = max = 0.002 does not vary"),
    ("std_zero", wing_rock(("c3 = { min = 0.5, max = 1.5 }", "c3 = { mean = 1.0, std = 0.0 }")),
     "robustness", [], "[robustness.parameters].c3.std must be > 0"),
    ("step_beyond_the_range", wing_rock(("delay = { min = 0.0, max = 0.003, step = 0.001 }",
                                         "delay = { min = 0.0, max = 0.003, step = 0.01 }")),
     "robustness", [], "the lattice would hold min alone"),
    # nothing varies at all: every range degenerate
    ("nothing_varies", wing_rock(("c2 = { min = -30.0, max = -17.0 }\nc3 = { min = 0.5, max = 1.5 }\n"
                                  "b_ratio = { min = 0.5, max = 1.5 }",
                                  "b_ratio = { mean = 1.0, std = 0.0 }"),
                                 ("delay = { min = 0.0, max = 0.003, step = 0.001 }", "delay = 0.001")),
     "robustness", [], "std must be > 0"),
    ("tau_grid_on_iol", wing_rock(('case = "main"\n\n[robustness.parameters]\nc2 = { min = -30.0, max = -17.0 }\n'
                                   'c3 = { min = 0.5, max = 1.5 }\nb_ratio = { min = 0.5, max = 1.5 }\n\n'
                                   '[robustness.effects]\ndelay = { min = 0.0, max = 0.003, step = 0.001 }',
                                   'case = "iol_uncertain"\n[robustness.grid]\n'
                                   'tau = { min = 0.01, max = 0.1, points = 3 }')),
     "robustness", [], "[robustness.grid].tau needs a structure with a UDE filter"),
    # a constant outside a function's real domain is a domain error, not an overflow
    ("asin_2", wing_rock(('p   = "c1', 'p   = "asin(2) + c1')), "design", [],
     "asin(2) = 1.5708 - 1.31696*I is not a real number"),
    ("cube_root_of_minus_8", wing_rock(('p   = "c1', 'p   = "(-8)**(1/3) + c1')), "design", [],
     "is not a real number (a function or power outside its real domain)"),
    ("asin_of_a_parameter", wing_rock(('p   = "c1', 'p   = "asin(c6 + 1.5) + c1')), "design", [],
     "asin(c6 + 1.5) is not real with the nominal parameter values"),
    ("sqrt_of_a_parameter", wing_rock(('p   = "c1', 'p   = "sqrt(-c6) + c1')), "generate", [],
     "sqrt(-c6) is not real with the nominal parameter values"),
    ("asin_nan_everywhere", wing_rock(('p   = "c1', 'p   = "asin(c6*phi + 3) + c1')), "design", [],
     "are NaN at the operating point and at the other points tried"),
]


@pytest.mark.parametrize("key,text,verb,extra,fragment", REMAINING_FILES,
                         ids=[c[0] for c in REMAINING_FILES])
def test_remaining_plant_files(tmp_path, monkeypatch, capsys, key, text, verb, extra, fragment):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "plant.toml"
    path.write_text(text, encoding="utf-8")
    argv = [verb, str(path), *extra]
    if verb in ("generate", "robustness"):
        argv += ["-o", str(tmp_path / "out" / "dir")]
    assert_rule(capsys, argv, fragment, tmp_path, tree(tmp_path))


REMAINING_COMMAND_LINES = [
    ("seed_2_64", ["robustness", "wing-rock", "--seed", "18446744073709551616", "-o", "rb"],
     "--seed must be at most 18446744073709551615"),
    ("samples_2_64", ["robustness", "wing-rock", "--samples", "18446744073709551616", "-o", "rb"],
     "--samples must be at most 1000000"),
    ("scheduler_port_word", ["robustness", "wing-rock", "--scheduler", "tcp://127.0.0.1:BADPORT",
                             "-o", "rb"], "the port 'BADPORT' is not a number from 1 to 65535"),
    ("scheduler_port_99999", ["robustness", "wing-rock", "--scheduler", "tcp://127.0.0.1:99999",
                              "-o", "rb"], "the port '99999'"),
    ("scheduler_port_empty", ["robustness", "wing-rock", "--scheduler", "tcp://127.0.0.1:", "-o", "rb"],
     "the port ''"),
    ("scheduler_no_host", ["robustness", "wing-rock", "--scheduler", "tcp://:8786", "-o", "rb"],
     "no host"),
    ("clock_1e-300", ["target", "wing-rock", "--clock-hz", "1e-300", "-o", "t"],
     "--clock-hz must be a CPU clock from 1000 to 1e+11 Hz, got 1e-300"),
    ("clock_1e300", ["target", "wing-rock", "--clock-hz", "1e300", "-o", "t"], "--clock-hz must be"),
    ("iol_tau", ["design", "wing-rock", "--structure", "iol", "--tau", "0.02"],
     "tau does not apply to iol (it has no UDE filter)"),
    ("iol_tdc_tau", ["design", "wing-rock", "--structure", "iol_tdc", "--tau", "0.02"],
     "tau does not apply to iol_tdc"),
]


@pytest.mark.parametrize("key,argv,fragment", REMAINING_COMMAND_LINES,
                         ids=[c[0] for c in REMAINING_COMMAND_LINES])
def test_remaining_command_lines(tmp_path, monkeypatch, capsys, key, argv, fragment):
    monkeypatch.chdir(tmp_path)
    assert_rule(capsys, argv, fragment, tmp_path, tree(tmp_path))


def test_iol_without_tau_still_designs(tmp_path, monkeypatch, capsys):
    """The case of wing_rock.toml with structure = "iol" keeps working: the file's
    [design].ude.tau is dropped with the structure, not refused."""
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["design", "wing-rock", "--structure", "iol"]) == 0
    out = capsys.readouterr().out
    assert "design of wing_rock: iol" in out and "UDE tau" not in out


def test_an_output_that_a_state_only_integrates_is_warned(tmp_path, monkeypatch, capsys):
    """outputs = ["w"] for th' = w (th meant): one warning line naming th, and the fix,
    among the analysis's warnings (printed with its text, as its other warnings are)."""
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "pend.toml"
    path.write_text(PEND_RATE, encoding="utf-8")
    assert main(["analyze", str(path)]) == 0
    err = capsys.readouterr().out.splitlines()
    hits = [line for line in err if "only integrates" in line]
    assert hits == ["warning: state 'th' only integrates the output 'w' (th' = w): no controller of "
                    "this output regulates th, which drifts; if 'th' was meant, write outputs = "
                    "[\"th\"] (or drop the state 'th' for control of 'w' alone)"], err
    # the intended output: no such warning
    path.write_text(PEND_RATE.replace('outputs = ["w"]', 'outputs = ["th"]'), encoding="utf-8")
    assert main(["analyze", str(path)]) == 0
    assert "only integrates" not in capsys.readouterr().out


def test_generate_warns_of_an_integrated_output_on_stderr(tmp_path, monkeypatch, capsys):
    """generate printed only the FAIL verdict; it now names the likely wrong output too."""
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "pend.toml"
    path.write_text(PEND_RATE, encoding="utf-8")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["generate", str(path), "-o", str(tmp_path / "lib")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert [line for line in err if "only integrates" in line] == [
        "warning: state 'th' only integrates the output 'w' (th' = w): no controller of this "
        "output regulates th, which drifts; if 'th' was meant, write outputs = [\"th\"] (or "
        "drop the state 'th' for control of 'w' alone)"], err


@pytest.mark.parametrize("example", sorted(p.name for p in EXAMPLES.glob("*.toml")))
def test_no_example_is_warned_for_an_integrated_output(example):
    from ude_design.model.analysis import _integrated_output_warnings
    from ude_design.model.plantfile import load_plant_file
    assert _integrated_output_warnings(load_plant_file(str(EXAMPLES / example)).plant) == []


# ------------------------------------------ issue 18: the Python API under faults
@pytest.fixture(scope="module")
def wr_design():
    from ude_design.pipeline import load_design
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, d, _ = load_design("wing-rock")
    return d


@pytest.fixture(scope="module")
def wr_controller(wr_design, tmp_path_factory):
    from ude_design.codegen.clib import load_controller
    from ude_design.codegen.export import generate_library, write_library
    folder = tmp_path_factory.mktemp("wr_lib") / "lib"
    write_library(generate_library(wr_design), folder)
    return load_controller(folder)


def _controller_cases():
    nan = float("nan")
    ref = [0.0, 0.0, 0.0]
    return [
        ("step_meas_none", lambda c: c.step(None, ref)),
        ("step_meas_list_of_none", lambda c: c.step([None], ref)),
        ("step_ref_none", lambda c: c.step([0.1], None)),
        ("step_ref_with_none", lambda c: c.step([0.1], [0.0, None, 0.0])),
        ("step_meas_string", lambda c: c.step("0.1", ref)),
        ("step_meas_bytes", lambda c: c.step(b"0.1", ref)),
        ("step_meas_bool", lambda c: c.step([True], ref)),
        ("step_meas_complex", lambda c: c.step([1 + 2j], ref)),
        ("step_meas_dict", lambda c: c.step({"phi": 0.1}, ref)),
        ("step_meas_too_many", lambda c: c.step([0.1, 0.2], ref)),
        ("step_meas_empty", lambda c: c.step([], ref)),
        ("step_ref_too_few", lambda c: c.step([0.1], [0.0])),
        ("step_ref_2d", lambda c: c.step([0.1], np.zeros((3, 1)))),
        ("step_ragged", lambda c: c.step([0.1], [[0.0], [0.0, 1.0], 0.0])),
        ("step_object", lambda c: c.step(object(), ref)),
        ("init_none", lambda c: c.init(None)),
        ("output_nan_ref_none", lambda c: c.output([nan], None)),
        ("update_u_none", lambda c: c.update([0.1], ref, None)),
        ("set_x_none", lambda c: c.set_x(None)),
        ("set_x_wrong_size", lambda c: c.set_x(np.zeros(c.nstate + 1))),
        ("set_x_strings", lambda c: c.set_x(["a"] * c.nstate)),
        ("set_x_with_none", lambda c: c.set_x([None] * c.nstate)),
    ]


CONTROLLER_CASES = _controller_cases()


@pytest.mark.parametrize("key,call", CONTROLLER_CASES, ids=[c[0] for c in CONTROLLER_CASES])
def test_controller_inputs(wr_controller, key, call):
    from ude_design.errors import SimulationError
    before = wr_controller.x.copy()
    with pytest.raises(SimulationError) as info:
        call(wr_controller)
    assert wr_controller.name in str(info.value)
    np.testing.assert_array_equal(wr_controller.x, before)     # nothing ran


def test_controller_still_takes_numbers_nan_and_arrays(wr_controller):
    """What is refused above is only what is not a real number: NaN, inf, lists,
    tuples, integers and numpy arrays of either precision still reach the C."""
    assert wr_controller.init([0.1]) == 0
    assert wr_controller.step(np.array([0.1], np.float32), (0, 0, 0))[0] == 0
    assert wr_controller.step(0.1, np.zeros(3))[0] == 0          # one measurement: a number
    assert wr_controller.init([float("nan")]) != 0               # the C's ERR_MEAS, not an exception


API_HOSTILE = [
    ("spec_allow_unstable_no", lambda d: _spec(allow_unstable="no")),
    ("spec_allow_unstable_yes", lambda d: _spec(allow_unstable="yes")),
    ("spec_allow_unstable_one", lambda d: _spec(allow_unstable=1)),
    ("spec_allow_unstable_none", lambda d: _spec(allow_unstable=None)),
    ("spec_structure_list", lambda d: _spec(structure=["iol"])),
    ("spec_structure_none", lambda d: _spec(structure=None)),
    ("spec_discretization_number", lambda d: _spec(discretization=1)),
    ("spec_overrides_allow_unstable_no", lambda d: _spec().with_overrides(allow_unstable="no")),
    ("design_iol_tau", lambda d: _design(d, _spec(structure="iol", ude={"tau": 0.02}))),
    ("library_files_set", lambda d: _library(d).files.__setitem__("wing_rock.c", "")),
    ("library_files_delete", lambda d: _library(d).files.__delitem__("wing_rock.c")),
    ("library_files_not_a_mapping", lambda d: _clibrary(files=["wing_rock.c"])),
    ("write_edited_source", lambda d: _write_edited(d, "wing_rock.c")),
    ("write_edited_header", lambda d: _write_edited(d, "wing_rock.h")),
    ("write_edited_manifest_hash", lambda d: _write_edited(d, "manifest.json")),
]


def _spec(**kw):
    from ude_design.design.spec import DesignSpec
    return DesignSpec(**kw)


def _design(d, spec):
    from ude_design.design.spec import design
    return design(d.analysis, spec)


_LIB = {}


def _library(d):
    from ude_design.codegen.export import generate_library
    if not _LIB:
        _LIB["lib"] = generate_library(d)
    return _LIB["lib"]


def _clibrary(**kw):
    from ude_design.codegen.export import CLibrary
    lib = _LIB["lib"] if _LIB else None
    base = dict(name="wing_rock", precision="double", files=dict(lib.files) if lib else {},
                manifest=dict(lib.manifest) if lib else {})
    return CLibrary(**{**base, **kw})


def _write_edited(d, name):
    from ude_design.codegen.export import CLibrary, write_library
    lib = _library(d)
    files = dict(lib.files)
    if name == "manifest.json":
        files[name] = files[name].replace(lib.manifest["content_hash"], "sha256:" + "0" * 64)
    else:
        files[name] = files[name] + "static int planted;\n"
    write_library(CLibrary(lib.name, lib.precision, files, lib.manifest), "edited")


@pytest.mark.parametrize("key,call", API_HOSTILE, ids=[c[0] for c in API_HOSTILE])
def test_api_hostile(wr_design, tmp_path, monkeypatch, key, call):
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(UdeDesignError) as info:
            call(wr_design)
    assert str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_allow_unstable_no_designs_stable_poles(wr_design):
    """The string "no" was read as true and placed outer poles at +1; now refused, and
    False gives what was asked (the poles by hand: -2 and -3)."""
    from ude_design.errors import DesignError
    with pytest.raises(DesignError, match="allow_unstable must be true or false, got 'no'"):
        _spec(allow_unstable="no")
    d = _design(wr_design, _spec(outer={"poles": [-2.0, -3.0]}, allow_unstable=False))
    assert sorted(p.real for p in d.outer_requested[0]) == [-3.0, -2.0]


def test_design_spec_keeps_a_copy_of_the_callers_tables(wr_design):
    outer = {"poles": [-2.0, -3.0]}
    ude = {"tau": 0.01}
    spec = _spec(outer=outer, ude=ude)
    outer["poles"][0] = 5.0          # afterwards: must not reach the spec
    outer["poles"].append(-4.0)
    ude["tau"] = 1e9
    assert spec.outer == {"poles": [-2.0, -3.0]} and spec.ude == {"tau": 0.01}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = _design(wr_design, spec)
    assert sorted(p.real for p in d.outer_requested[0]) == [-3.0, -2.0]
    assert d.tau == (0.01,)


def test_a_library_keeps_a_copy_of_its_files(wr_design, tmp_path):
    """The dict given to CLibrary, changed afterwards, changes neither the library nor
    what write_library writes (byte for byte the generated text)."""
    from ude_design.codegen.export import CLibrary, write_library
    lib = _library(wr_design)
    files, manifest = dict(lib.files), dict(lib.manifest)
    copy_ = CLibrary(lib.name, lib.precision, files, manifest)
    original = lib.files["wing_rock.c"]
    files["wing_rock.c"] = "int evil;\n"
    manifest["content_hash"] = "sha256:" + "0" * 64
    write_library(copy_, tmp_path / "lib")
    assert (tmp_path / "lib" / "wing_rock.c").read_text() == original
    assert copy_.manifest["content_hash"] == lib.manifest["content_hash"] != manifest["content_hash"]


# ------------------------------------------------------- issue 18: scale (Lie tape)
def _nonlinear_chain(n: int) -> str:
    xs = [f"x{i}" for i in range(1, n + 1)]
    dyn = "\n".join(f'{a} = "{b} + 0.1*sin({a})"' for a, b in zip(xs, xs[1:] + ["u"]))
    return (f'name = "nlchain{n}"\n[plant]\nstates = {xs!r}\ninputs = ["u"]\noutputs = ["x1"]\n'
            f"[plant.dynamics]\n{dyn}\n").replace("'", '"')


def _run_cli(argv, cwd, timeout=180):
    exe = shutil.which("ude-design")
    cmd = [exe] if exe else [sys.executable, "-m", "ude_design.cli"]
    return subprocess.run([*cmd, *argv], capture_output=True, text=True, cwd=cwd, timeout=timeout,
                          stdin=subprocess.DEVNULL)


@pytest.mark.slow
@pytest.mark.parametrize("verb", ["analyze", "design"])
def test_a_nonlinear_chain_of_relative_degree_50_is_refused_early(tmp_path, verb):
    """x_i' = x_(i+1) + 0.1 sin x_i, y = x_1, n = 50: the Lie tape grew for minutes
    (219 s to analyze); now refused once it passes MAX_LIE_OPERATIONS, naming the
    output and the derivative. The timeout only catches a hang (no timing asserted)."""
    path = tmp_path / "nlchain50.toml"
    path.write_text(_nonlinear_chain(50), encoding="utf-8")
    proc = _run_cli([verb, str(path)], tmp_path)
    lines = proc.stderr.splitlines()
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith("error: output 'x1': its Lie derivatives need "
                                                   "more than 20000 operations by L_f^"), lines
    assert "of at most 50" in lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["nlchain50.toml"]


def test_the_lie_limit_leaves_ordinary_plants_alone():
    """The limit is far above what real plants need: every example's Lie pass, and the
    nonlinear chain of relative degree 10, stay well below it (counted on the tape)."""
    from ude_design.model import analysis as A
    import tomllib
    from ude_design.model.plantfile import parse_plant_file, load_plant_file
    sizes = []
    original = A._lie_pass

    def counting(*args, **kw):
        out = original(*args, **kw)
        sizes.append(len(out[0]))
        return out
    plants = [load_plant_file(str(p)).plant for p in sorted(EXAMPLES.glob("*.toml"))]
    plants.append(parse_plant_file(tomllib.loads(_nonlinear_chain(10))).plant)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        A._lie_pass = counting
        try:
            for plant in plants:
                A.analyze(plant)
        finally:
            A._lie_pass = original
    assert sizes and max(sizes) < A.MAX_LIE_OPERATIONS / 10, sizes


def test_the_linear_chain_of_relative_degree_100_is_refused(tmp_path):
    """A guard (fixed before issue 18's scale item): the linear chain at n = 100 gets the
    double-precision refusal, not a run of minutes."""
    path = tmp_path / "chain100.toml"
    path.write_text(chain(100), encoding="utf-8")
    proc = _run_cli(["design", str(path)], tmp_path)
    lines = proc.stderr.splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "double precision" in lines[0], proc.stderr
