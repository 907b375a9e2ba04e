"""Exit codes that agree (docs/errors.md, "Exit codes"): the verbs that judge exit 1 on
FAIL, the verbs that write exit 0 with one stderr line, --strict makes WARN exit 1; and
run judges the CPU load."""

from __future__ import annotations

import pytest

from ude_design.cli import main

FIRST_ORDER = """
name = "fo"
[plant]
states = ["x"]
inputs = ["u"]
outputs = ["x"]
operating_point = { x = 0.0 }
[plant.dynamics]
x = "-x + u"
[design]
structure = "iol_ude"
outer = { poles = [-5.0] }
ude = { tau = 0.05 }
sample_time = 0.001
[simulation]
duration = 2.0
transient = 1.0
"""


def _run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def fo_design(tmp_path_factory):
    from ude_design.pipeline import load_design
    path = tmp_path_factory.mktemp("fo") / "fo.toml"
    path.write_text(FIRST_ORDER)
    _, d, st = load_design(str(path))
    return d, st


def _timing(cycles_low, cycles_high, clock_hz=1e6, T=1e-3):
    from ude_design.target.timing import StepTiming
    return StepTiming(board="mps2-an386", core="cortex-m4", precision="float", samples=10,
                      fault_samples=0, step={"mean": 1.0, "max": 1}, output={}, update={},
                      cpi_low=1.0, cpi_high=1.0, cycles_low=cycles_low, cycles_high=cycles_high,
                      clock_hz=clock_hz, sample_time=T)


def test_run_judges_the_cpu_load(fo_design):
    from ude_design.verdict import run_verdict
    d, st = fo_design
    assert st.verdict()[0] == "PASS"
    # the budget at 1 MHz and T = 1 ms is 1000 cycles
    v = run_verdict(d, st, timing=_timing(2000, 3000), timing_board="mps2-an386")
    assert v.verdict == "FAIL"
    (reason,) = v.fail
    assert reason.startswith("CPU load 200 % at 1 MHz and T = 0.001 s (mps2-an386)")
    v = run_verdict(d, st, timing=_timing(500, 1500))
    assert v.verdict == "WARN" and v.warn[0].startswith("CPU load 50-150 % at 1 MHz")
    assert run_verdict(d, st, timing=_timing(500, 999)).verdict == "PASS"
    v = run_verdict(d, st, notes=["CPU load not judged: no target"])
    assert v.verdict == "PASS" and v.to_dict()["notes"] == ["CPU load not judged: no target"]


def test_every_verb_takes_strict():
    from ude_design.cli import _parser
    parser = _parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for verb, p in sub.choices.items():
        assert "--strict" in {s for a in p._actions for s in a.option_strings}, verb


@pytest.mark.slow
def test_design_exits_1_on_fail_and_strict_makes_warn_exit_1(capsys):
    # wing-rock's paper design is WARN (gain margin 5.8 dB); observer poles at -50 make the
    # implemented loop unstable (Routh: 100 * 2500 < b2 / tau), a FAIL
    code, out, _ = _run(capsys, "design", "wing-rock", "-q")
    assert code == 0 and out.startswith("linear verdict: WARN")
    code, out, _ = _run(capsys, "design", "wing-rock", "-q", "--strict")
    assert code == 1 and out.startswith("linear verdict: WARN")
    code, out, _ = _run(capsys, "design", "wing-rock", "-q", "--observer-poles=-50,-50")
    assert code == 1 and out.startswith("linear verdict: FAIL")


def test_generate_writes_a_fail_design_with_one_line_and_strict_exits_1(capsys, tmp_path):
    argv = ["generate", "wing-rock", "--observer-poles=-50,-50", "-q"]
    code, _, err = _run(capsys, *argv, "-o", str(tmp_path / "a"))
    assert code == 0 and (tmp_path / "a" / "wing_rock.c").exists()
    lines = [ln for ln in err.splitlines() if "linear verdict is FAIL" in ln]
    assert len(lines) == 1 and lines[0].startswith("warning: the design's linear verdict is FAIL")
    code, _, _ = _run(capsys, *argv, "--strict", "-o", str(tmp_path / "b"))
    assert code == 1 and (tmp_path / "b" / "wing_rock.c").exists()
    code, _, err = _run(capsys, "generate", "wing-rock", "-q", "-o", str(tmp_path / "c"))
    assert code == 0 and "FAIL" not in err


@pytest.mark.slow
def test_report_on_a_failing_case_exits_0_with_one_line(capsys, tmp_path):
    # plain IOL on an unstable plant with the wrong input-gain sign in the true plant:
    # x' = x + b u with b = -1 (nominal 1); the simulation diverges (FAIL in run)
    path = tmp_path / "flip.toml"
    path.write_text(FIRST_ORDER.replace('x = "-x + u"', 'x = "x + b*u"').replace(
        "[design]", "[plant.nominal]\nb = 1.0\n[plant.true]\nb = -1.0\n[design]"))
    code, _, err = _run(capsys, "report", str(path), "-o", str(tmp_path / "r"), "-q")
    assert code == 0 and (tmp_path / "r" / "report.md").exists()
    lines = [ln for ln in err.splitlines() if "FAIL" in ln]
    assert lines == ["warning: the report holds a design whose verdict is FAIL (fo/main); "
                     "written as asked"]
    code, _, _ = _run(capsys, "report", str(path), "-o", str(tmp_path / "s"), "-q", "--strict")
    assert code == 1


@pytest.mark.slow
def test_target_on_a_fail_design_prints_the_generate_warning(capsys, tmp_path):
    from ude_design.target.cross import find_toolchain
    if find_toolchain() is None:
        pytest.skip("arm-none-eabi-gcc is not installed")
    _, _, gen_err = _run(capsys, "generate", "wing-rock", "--observer-poles=-50,-50", "-q",
                         "-o", str(tmp_path / "g"))
    (line,) = [ln for ln in gen_err.splitlines() if "linear verdict is FAIL" in ln]
    _, _, err = _run(capsys, "target", "wing-rock", "--observer-poles=-50,-50", "-q")
    assert line in err.splitlines()


@pytest.mark.slow
def test_compare_and_robustness_write_and_name_a_fail_design(capsys, tmp_path):
    # the observer structures on x' = x + b u, nominal b = 1, true b = -1: every row's
    # simulation diverges (the wrong sign of the input gain), so every row is FAIL
    path = tmp_path / "flip.toml"
    path.write_text(FIRST_ORDER.replace('x = "-x + u"', 'x = "x + b*u"').replace(
        "[design]", "[plant.nominal]\nb = 1.0\n[plant.true]\nb = -1.0\n[design]"))
    code, _, err = _run(capsys, "compare", str(path), "--structures", "iol_ude,iol_tdc",
                        "--no-target", "-o", str(tmp_path / "c"), "-q")
    assert code == 0 and (tmp_path / "c" / "compare.json").exists()
    lines = [ln for ln in err.splitlines() if "FAIL" in ln]
    assert len(lines) == 1 and lines[0].startswith("warning: the comparison holds a design whose "
                                                    "verdict is FAIL (iol_ude:")
    code, _, _ = _run(capsys, "compare", str(path), "--structures", "iol_ude", "--no-target",
                      "-o", str(tmp_path / "d"), "-q", "--strict")
    assert code == 1


@pytest.mark.slow
def test_run_on_the_board_fails_a_step_that_cannot_finish(capsys, tmp_path):
    # at the lowest clock --clock-hz takes, 1 kHz, a 1 ms sample leaves one cycle: any
    # step (hundreds of instructions) fails even by the low estimate
    from ude_design.target.cross import find_toolchain
    if find_toolchain() is None:
        pytest.skip("arm-none-eabi-gcc is not installed")
    import json
    path = tmp_path / "fo.toml"
    path.write_text(FIRST_ORDER)
    code, out, _ = _run(capsys, "run", str(path), "-o", str(tmp_path / "o"), "--clock-hz", "1e3",
                        "--precision", "float", "-q")
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert code == 1 and summary["verdict"] == "FAIL"
    (reason,) = [r for r in summary["reasons"] if r.startswith("CPU load")]
    assert "at 0.001 MHz and T = 0.001 s" in reason and "low cycle estimate" in reason
    assert summary["notes"] == []
    # without a target the load is not judged, and a note says so
    code, _, _ = _run(capsys, "run", str(path), "-o", str(tmp_path / "n"), "--no-target",
                      "--precision", "double", "-q")
    summary = json.loads((tmp_path / "n" / "summary.json").read_text())
    assert code == 0 and summary["verdict"] == "PASS", summary["reasons"]
    assert summary["notes"] and summary["notes"][0].startswith("CPU load not judged")


# ------------------------------------------- the console command's exit (cli.entry)
def _entry(tmp_path, prelude: str, *argv: str):
    """``cli.entry()`` in a fresh interpreter with ``argv``, after ``prelude`` (code
    that may wrap ``cli.main``)."""
    import subprocess
    import sys
    code = ("import sys\nfrom ude_design import cli\n" + prelude +
            f"\nsys.argv = ['ude-design', *{list(argv)!r}]\ncli.entry()\n")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path)


def test_entry_exits_with_main_code_and_complete_output(tmp_path, capsys):
    import json
    proc = _entry(tmp_path, "", "design", "wing-rock", "--json")
    assert proc.returncode == 0, proc.stderr
    code, out, _ = _run(capsys, "design", "wing-rock", "--json")
    assert code == 0
    # the whole object, flushed before the exit, the same as in process
    assert json.loads(proc.stdout) == json.loads(out)
    proc = _entry(tmp_path, "", "design", "no_such_file.toml")
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.startswith("error: ") and proc.stderr.count("\n") == 1


def test_entry_runs_the_exit_handlers_registered_during_the_run(tmp_path):
    # a temporary folder left to its finaliser, and an exit handler of the run's own
    prelude = (
        "import atexit, tempfile, pathlib\n"
        "_main = cli.main\n"
        "def main(argv=None):\n"
        "    global _keep\n"
        "    _keep = tempfile.TemporaryDirectory(dir='.')\n"
        "    pathlib.Path(_keep.name, 'f').write_text('x')\n"
        "    atexit.register(lambda: pathlib.Path('handler_ran').write_text('yes'))\n"
        "    return _main(argv)\n"
        "cli.main = main\n")
    proc = _entry(tmp_path, prelude, "--version")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("ude-design ")
    assert (tmp_path / "handler_ran").read_text() == "yes"
    assert [p.name for p in tmp_path.iterdir()] == ["handler_ran"]    # the folder is gone


def test_entry_reports_output_it_cannot_write(tmp_path):
    """stdout on a full disk (block-buffered: PYTHONUNBUFFERED unset): the last flush
    fails; one error line and exit 2, as main reports a failed write (Python's own exit
    would be 120 with an "Exception ignored" report)."""
    import os
    import subprocess
    import sys
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full on this system")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "ude_design", "analyze", "wing-rock"],
                              stdout=full, stderr=subprocess.PIPE, text=True, timeout=120,
                              cwd=tmp_path, env=env)
    assert proc.returncode == 2
    assert proc.stderr.startswith("error: cannot write the standard output (")
    assert "ENOSPC" in proc.stderr and proc.stderr.count("\n") == 1


def test_entry_in_another_program_is_a_plain_exit(tmp_path):
    """A program that calls entry() in its own process (its argv[0] is not the command)
    gets SystemExit and keeps its own exit: its code, its exit handlers."""
    import subprocess
    import sys
    host = tmp_path / "host.py"
    host.write_text(
        "import atexit, pathlib, sys\n"
        "atexit.register(lambda: pathlib.Path('host_handler').write_text('ran'))\n"
        "from ude_design import cli\n"
        "sys.argv = [sys.argv[0], '--version']\n"
        "try:\n"
        "    cli.entry()\n"
        "except SystemExit as exc:\n"
        "    print('entry exit', exc.code)\n"
        "sys.exit(3)\n")
    proc = subprocess.run([sys.executable, str(host)], capture_output=True, text=True,
                          timeout=120, cwd=tmp_path)
    assert proc.returncode == 3, proc.stderr
    assert "entry exit 0" in proc.stdout
    assert (tmp_path / "host_handler").read_text() == "ran"


def test_entry_leaves_an_escaped_error_to_python(tmp_path):
    prelude = ("def main(argv=None):\n"
               "    raise RuntimeError('boom')\n"
               "cli.main = main\n")
    proc = _entry(tmp_path, prelude, "--version")
    assert proc.returncode == 1
    assert "RuntimeError: boom" in proc.stderr and "Traceback" in proc.stderr
