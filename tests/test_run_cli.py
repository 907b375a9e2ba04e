"""``ude-design run`` and ``ude-design report`` end to end, as a user runs them
(a subprocess of the installed command), with ``--duration 1.0``; the run's target
timing is the one ``ude-design target --samples 1000`` prints.

Expected design numbers are the paper's (section 7, with the 2 % settling-time
criterion, docs/design.md): relative degree 2, m = (6.25, 4),
observer double pole at -100 giving L = (200 + c3, 10000 + c2 + c3 (200 + c3)),
eq. 37 eigenvalues -100 (three times) and -2 +- 1.5j. The case lists are read
from the plant files with tomllib.
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import tomllib
import warnings
from pathlib import Path

import pytest

from ude_design.target.cross import find_toolchain

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
PAPER_FILES = {"wing_rock": "wing_rock.toml", "srv02": "srv02.toml"}
C2, C3 = -26.7, 0.765
METRIC_KEYS = {"case", "plant", "structure", "max_abs_error_after_transient", "rms_error",
               "peak_abs_u", "rms_d_error", "verdict", "settings"}

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None,
                                reason="host C compiler missing")


def cli(*args, cwd=None, timeout=300):
    exe = shutil.which("ude-design")
    cmd = [exe] if exe else [sys.executable, "-m", "ude_design.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, cwd=cwd, timeout=timeout,
                          stdin=subprocess.DEVNULL)


def file_cases(stem):
    doc = tomllib.loads((EXAMPLES / PAPER_FILES[stem]).read_text())
    return doc, [c["name"] for c in doc["simulation"]["cases"]]


# ----------------------------------------------------------------------------- run
@pytest.fixture(scope="module")
def run_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "wr"
    proc = cli("run", "wing-rock", "-o", str(out), "--duration", "1.0")
    return proc, out


@pytest.mark.slow
def test_run_exits_zero_and_writes_its_files(run_out):
    proc, out = run_out
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stderr == ""                      # no warning reaches the user
    for fig in ("wing_rock_main.png", "wing_rock_poles.png", "wing_rock_zplane.png",
                "wing_rock_loop_u.png"):
        assert (out / fig).is_file(), fig
    for rel in ("report.md", "design.json", "metrics.json", "verification.json",
                "c/double/wing_rock.h", "c/double/wing_rock.c", "c/float/wing_rock.h",
                "c/float/wing_rock.c", "c/double/manifest.json", "c/float/manifest.json"):
        assert (out / rel).is_file(), rel
    pngs = list(out.glob("*.png"))
    assert pngs and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    assert json.loads((out / "c/float/manifest.json").read_text())["precision"] == "float"
    assert json.loads((out / "c/double/manifest.json").read_text())["precision"] == "double"
    assert re.search(r"typedef\s+float\s+wing_rock_real;", (out / "c/float/wing_rock.h").read_text())
    assert re.search(r"typedef\s+double\s+wing_rock_real;", (out / "c/double/wing_rock.h").read_text())


@pytest.mark.slow
def test_run_stdout_summarises(run_out):
    proc, out = run_out
    text = proc.stdout
    assert re.search(r"relative degree \[2\]", text)
    assert re.search(r"gains: m = \[\[6\.25, 4\.0\]\]", text)
    assert "eigenvalues" in text
    assert re.search(r"eq\. 37 \(paper\):\s+-100, -100, -100, -2-1\.5j, -2\+1\.5j", text)
    assert re.search(r"verification: host double pass, float pass", text)
    assert "FAIL" not in text
    # the paper's design is fragile (sampled at 1 ms: 4.6 dB, 17.8 deg, damping 0.14;
    # continuous 5.8 dB, 20 deg): WARN, exit 0; the sampled margins lead, the
    # continuous ones beside them (both derived independently in test_stability)
    assert re.search(r"^verdict: WARN$", text, re.M)
    assert re.search(r"gain margin \(loop gain may rise by\) 4\.6 dB is under 6 dB", text)
    assert re.search(r"margins at the plant input, sampled loop \(euler, T = 0\.001 s, predictive "
                     r"form, no computation delay\): gain 4\.605 dB", text)
    assert re.search(r"beside them, the continuous loop's: gain 5\.763 dB", text)
    assert "implemented_poles = [-100.0, -100.0, -100.0]" in text
    assert "files:" in text and str(out) in text
    for name in ("report.md", "design.json", "metrics.json", "verification.json"):
        assert name in text
    if find_toolchain() is not None:
        assert re.search(r"PIL on mps2-an386: \d+ samples.*: pass", text)


@pytest.mark.slow
def test_run_design_json_has_the_papers_gains(run_out):
    _, out = run_out
    design = json.loads((out / "design.json").read_text())
    g = design["gains"]
    assert g["m"] == [[pytest.approx(6.25), pytest.approx(4.0)]]
    b1 = 200 + C3
    assert g["L"] == [[pytest.approx(b1), pytest.approx(10000 + C2 + C3 * b1)]]
    assert g["tau"] == [pytest.approx(0.01)] and g["b0"] == [[pytest.approx(0.75)]]


@pytest.mark.slow
def test_run_metrics_and_verification(run_out):
    _, out = run_out
    [met] = json.loads((out / "metrics.json").read_text())["cases"]
    assert METRIC_KEYS <= set(met)
    assert met["case"] == "main" and met["plant"] == "wing_rock"
    assert met["structure"] == "observer_iol_udem"
    s = met["settings"]
    assert s["duration"] == 1.0
    assert s["transient"] == 0.5                 # the file's 2.0 s shrunk to half of 1.0 s
    assert met["transient_window_s"] == [0.5, 1.0]
    assert met["samples"] == 1000
    assert met["verdict"] in ("converged", "bounded")
    assert met["peak_abs_u"] > 0 and met["rms_error"] > 0
    ver = json.loads((out / "verification.json").read_text())
    assert ver["host"]["double"]["passed"] is True and ver["host"]["float"]["passed"] is True
    if find_toolchain() is not None:
        assert ver["target"]["passed"] is True and ver["target"]["samples"] >= 1000
    else:
        assert ver["target"] is None and "skipped" in ver["target_note"]


@pytest.mark.slow
def test_run_report_md(run_out):
    _, out = run_out
    md = (out / "report.md").read_text()
    assert md.startswith("# wing_rock: observer_iol_udem")
    for section in ("## Eigenvalues", "## Verification", "## Simulation", "## Files"):
        assert section in md
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert images and all((out / img).is_file() for img in images)


# ----------------------------------------------------------------------------- run = target
TIMING_KEYS = ("core", "instructions_per_step", "instructions_output", "instructions_update",
               "cycles_per_step_estimate", "clock_hz", "cpu_load_percent")


@pytest.mark.slow
@pytest.mark.arm
def test_run_and_target_show_the_same_timing(run_out):
    """``ude-design run`` shows the target timing that ``ude-design target`` prints.

    Both replay the same 1000 wing-rock samples on mps2-an386 (``run --duration 1``
    and ``target --samples 1000``: the simulation's first second), so the figures in
    ``verification.json`` must equal the command's JSON, and the one-line text must
    be in the printed summary and in ``report.md``."""
    if find_toolchain() is None:
        pytest.skip("arm-none-eabi-gcc, arm-none-eabi-size or qemu-system-arm missing")
    run, out = run_out
    assert run.returncode == 0, run.stderr[-2000:]
    tgt = cli("target", "wing-rock", "--samples", "1000", "--json")
    assert tgt.returncode == 0, tgt.stderr[-2000:]
    mine = json.loads(tgt.stdout)
    timing = json.loads((out / "verification.json").read_text())["target"]["timing"]
    assert timing["board"] == mine["board"] == "mps2-an386"
    assert timing["precision"] == mine["precision"] == "float"
    for key in TIMING_KEYS:
        assert timing[key] == mine[key], key
    step = mine["instructions_per_step"]
    line = (f"step {step['mean']:.0f} instructions mean, {step['max']} max (fault path included)")
    assert line in run.stdout
    assert line in (out / "report.md").read_text()


# ----------------------------------------------------------------------------- report
@pytest.fixture(scope="module")
def report_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "rep"
    proc = cli("report", "-o", str(out), "--duration", "1.0")
    return proc, out


@pytest.mark.slow
def test_report_exits_zero(report_out):
    proc, out = report_out
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "report.md" in proc.stdout and "metrics.json" in proc.stdout


@pytest.mark.slow
def test_report_lists_every_case_of_both_files(report_out):
    proc, out = report_out
    md = (out / "report.md").read_text()
    metrics = json.loads((out / "metrics.json").read_text())["cases"]
    expected = []
    for stem in PAPER_FILES:
        doc, names = file_cases(stem)
        assert f"## {stem}" in md
        expected += [(stem, n) for n in names]
        for n in names:
            assert re.search(rf"^\| {re.escape(n)} \|", md, re.M), n       # its table row
            assert f"**{n}**" in md and f"({stem}_{n}.png)" in md          # its figure
            assert re.search(rf"^{re.escape(stem + '/' + n)}\s", proc.stdout, re.M), n
    assert [(m["plant"], m["case"]) for m in metrics] == expected
    assert len(metrics) == len(expected) >= 12


@pytest.mark.slow
def test_report_metrics_entries(report_out):
    _, out = report_out
    metrics = json.loads((out / "metrics.json").read_text())["cases"]
    for m in metrics:
        assert METRIC_KEYS <= set(m), m["case"]
        assert m["verdict"] in ("converged", "bounded", "unstable")
        s = m["settings"]
        assert s["duration"] == 1.0
        assert s["transient"] == 0.5            # 2.0 s (wing rock), 1.0 s (SRV02) shrunk to 0.5 s
        assert m["transient_window_s"] == [0.5, 1.0]
        assert m["peak_abs_u"] is not None and m["rms_error"] is not None
        if m["structure"] == "iol":
            assert m["rms_d_error"] is None
        assert (out / f"{m['plant']}_{m['case']}.png").is_file()
    by = {(m["plant"], m["case"]): m for m in metrics}
    assert by["wing_rock", "iol_uncertain"]["verdict"] == "unstable"
    assert by["wing_rock", "fig5_observer_50"]["settings"]["overrides"] == {
        "observer_poles": [-50.0, -50.0]}
    assert by["srv02", "encoder_4096"]["settings"]["quantization"] == [4096.0]
    for stem in PAPER_FILES:
        doc, names = file_cases(stem)
        for c in doc["simulation"]["cases"]:
            m = by[stem, c["name"]]
            assert m["structure"] == c.get("structure", doc["design"]["structure"])
            assert m["settings"]["plant"] == c.get("plant", doc["simulation"]["plant"])


@pytest.mark.slow
def test_report_figures_exist(report_out):
    proc, out = report_out
    # one stderr line (docs/errors.md, exit codes): the paper's own unstable designs,
    # Fig. 5's observer at -50 and plain IOL under eq. 55, are FAIL by the paper
    assert proc.returncode == 0
    assert proc.stderr.splitlines() == [
        "warning: the report holds a design whose verdict is FAIL (wing_rock/fig5_observer_50, "
        "wing_rock/iol_uncertain); written as asked"]
    md = (out / "report.md").read_text()
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    metrics = json.loads((out / "metrics.json").read_text())["cases"]
    cases = {f"{m['plant']}_{m['case']}.png" for m in metrics}
    assert cases <= set(images) and len(cases) == len(metrics) >= 12
    # one set of design figures per design: the cases with the same overrides share one
    designs = {}
    for m in metrics:
        designs.setdefault((m["plant"], json.dumps(m["settings"]["overrides"], sort_keys=True)),
                           m["case"])
    for (plant, _), first in designs.items():
        stem = f"{plant}_{first}"
        for fig in (f"{stem}_poles.png", f"{stem}_zplane.png",
                    f"{stem}_loop_{'u' if plant == 'wing_rock' else 'Vm'}.png"):
            assert fig in images, fig
    assert len(images) == len(cases) + 3 * len(designs)
    for img in images:
        data = (out / img).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, img


# ----------------------------------------------------------------------------- errors
def _one_error_line(proc):
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


def _one_error_line_in_process(capsys, *argv):
    """``main(argv)`` in this process (the command's own subprocess checks are above and
    in tests/test_exit_codes.py): exit 2 and one ``error:`` line on stderr."""
    from ude_design.cli import main
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(list(argv))
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("error: "), (rc, err[-2000:])
    return lines[0]


@pytest.mark.slow
def test_run_nonexistent_plant_file(tmp_path):
    line = _one_error_line(cli("run", "nonexistent.toml", "-o", str(tmp_path / "o"), cwd=tmp_path))
    assert "nonexistent.toml" in line
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_run_bad_duration(tmp_path):
    line = _one_error_line(cli("run", "wing-rock", "-o", str(tmp_path / "o"), "--duration", "-1"))
    assert "--duration" in line and "-1" in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("value", ["0", "abc", "inf", "nan"])
def test_run_bad_duration_in_process(tmp_path, capsys, value):
    from ude_design.cli import main
    assert main(["run", "wing-rock", "-o", str(tmp_path / "o"), "--duration", value]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --duration")
    assert not (tmp_path / "o").exists()


def test_report_bad_duration(tmp_path, capsys):
    line = _one_error_line_in_process(capsys, "report", "-o", str(tmp_path / "o"), "--duration", "-1")
    assert "--duration" in line
    assert not (tmp_path / "o").exists()


def test_run_bad_simulation_table_is_one_line(tmp_path, capsys):
    text = (EXAMPLES / "srv02.toml").read_text().replace("transient = 1.0", "transient = 20.0")
    assert "transient = 20.0" in text
    f = tmp_path / "bad.toml"
    f.write_text(text)
    line = _one_error_line_in_process(capsys, "run", str(f), "-o", str(tmp_path / "o"), "--no-target")
    assert "[simulation].transient" in line and not (tmp_path / "o").exists()


def test_run_bad_verify_table_is_one_line(tmp_path, capsys):
    text = (EXAMPLES / "srv02.toml").read_text() + '\n[verify]\ninitial_state = { theta = "a lot" }\n'
    f = tmp_path / "bad.toml"
    f.write_text(text)
    line = _one_error_line_in_process(capsys, "run", str(f), "-o", str(tmp_path / "o"), "--no-target")
    assert "[verify].initial_state.theta" in line and not (tmp_path / "o").exists()


@pytest.mark.slow
def test_run_names_every_outputs_reference(tmp_path):
    # a MIMO plant: the summary line shows each output's reference, as the file writes it
    table = tomllib.loads((EXAMPLES / "two_tanks.toml").read_text())
    outputs = table["plant"]["outputs"]
    refs = table["simulation"]["reference"]
    proc = cli("run", str(EXAMPLES / "two_tanks.toml"), "--no-target", "--precision", "double",
               "--duration", "1.0", "-o", str(tmp_path / "o"))
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    line = next(ln for ln in proc.stdout.splitlines() if ln.strip().startswith("simulation ("))
    want = ", ".join(f"{o} = {refs[o]}" for o in outputs)
    assert line.strip().startswith(f"simulation (1 s, {want}): "), line
