"""``ude-design target --board all``: PIL, size, stack and instructions on every board.

* wing-rock and SRV02 pass the PIL replay on each of the four boards, each in
  its default precision (double on the Cortex-M7, float elsewhere) with the
  precision's bound (1e-9 max|u| for double, 1e-3 for float);
* the JSON holds one object per board with the documented keys, the default
  clocks, a CPU load that follows from the cycles, the clock and the sample time,
  and a table row per board in the text form;
* what the cores pay is ordered as their hardware says: software floating
  point (Cortex-M3, M0) costs several times the instructions of the FPU;
  the M0's 16 KiB RAM holds the PIL program;
* ``--precision`` and ``--clock-hz`` override the defaults; a wrong board or
  clock is refused in one line.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from ude_design.target import cross

pytestmark = [
    pytest.mark.arm,
    pytest.mark.skipif(cross.find_toolchain() is None,
                       reason="cross tools missing; install with: " + cross.install_hint()),
]

BOARDS = ["mps2-an386", "mps2-an500", "mps2-an385", "microbit"]
# what the issue and the parts say, written out here
DEFAULT_PRECISION = {"mps2-an386": "float", "mps2-an500": "double", "mps2-an385": "float",
                     "microbit": "float"}
DEFAULT_CLOCK = {"mps2-an386": 168e6, "mps2-an500": 216e6, "mps2-an385": 72e6, "microbit": 16e6}
CORE = {"mps2-an386": "cortex-m4f", "mps2-an500": "cortex-m7", "mps2-an385": "cortex-m3",
        "microbit": "cortex-m0"}
ROOT = Path(__file__).resolve().parents[1]
# the sample time as the plant files write it, read here with tomllib
SAMPLE_TIME = {p: tomllib.loads((ROOT / "examples" / f).read_text())["design"]["sample_time"]
               for p, f in (("wing-rock", "wing_rock.toml"), ("srv02", "srv02.toml"))}
KEYS = {"passed", "board", "precision", "samples", "max_abs_u_diff", "max_abs_dhat_diff", "bound",
        "bound_dhat", "bound_relative", "text_bytes", "data_bytes", "bss_bytes", "stack_bytes",
        "instructions_per_step", "instructions_output", "instructions_update",
        "cycles_per_step_estimate", "clock_hz", "cpu_load_percent", "core"}


def cli(*args):
    exe = shutil.which("ude-design")
    cmd = [exe] if exe else [sys.executable, "-m", "ude_design.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=600,
                          stdin=subprocess.DEVNULL)


_RUNS = {}


def all_boards(plant):
    if plant not in _RUNS:
        proc = cli("target", plant, "--board", "all", "--json", "--samples", "1000")
        assert proc.returncode == 0, proc.stderr[-3000:]
        _RUNS[plant] = json.loads(proc.stdout)
    return _RUNS[plant]


@pytest.mark.slow
@pytest.mark.parametrize("plant", ["wing-rock", "srv02"])
def test_pil_passes_on_every_board(plant):
    res = all_boards(plant)
    assert set(res) == {"schema", "boards"} and res["schema"].startswith("ude-design/target/")
    rows = {r["board"]: r for r in res["boards"]}
    assert list(rows) == BOARDS
    for board, r in rows.items():
        assert KEYS <= set(r), KEYS - set(r)
        assert r["passed"] is True and r["samples"] == 1000
        assert r["precision"] == DEFAULT_PRECISION[board]
        assert r["core"] == CORE[board]
        assert r["bound_relative"] == (1e-9 if r["precision"] == "double" else 1e-3)
        assert 0 <= r["max_abs_u_diff"] <= r["bound"]
        assert 0 <= r["max_abs_dhat_diff"] <= r["bound_dhat"]
        assert r["text_bytes"] > 0 and r["stack_bytes"] > 0


@pytest.mark.parametrize("plant", ["wing-rock", "srv02"])
def test_timing_keys_and_load(plant):
    for r in all_boards(plant)["boards"]:
        step = r["instructions_per_step"]
        assert set(step) == {"mean", "max"} and 0 < step["mean"] <= step["max"]
        for key in ("instructions_output", "instructions_update"):
            assert 0 < r[key]["mean"] <= r[key]["max"] < step["max"] + 50
        cyc = r["cycles_per_step_estimate"]
        assert 0 < cyc["low"] < cyc["high"]
        assert r["clock_hz"] == DEFAULT_CLOCK[r["board"]]
        assert r["cpu_load_percent"] == pytest.approx(
            100 * cyc["high"] / (r["clock_hz"] * SAMPLE_TIME[plant]), rel=1e-12)
        assert max(r["instructions_fault_samples"]) <= step["max"]


def test_software_float_costs_more():
    rows = {r["board"]: r for r in all_boards("wing-rock")["boards"]}
    fpu = rows["mps2-an386"]["instructions_per_step"]["mean"]
    for soft in ("mps2-an385", "microbit"):
        assert rows[soft]["instructions_per_step"]["mean"] > 5 * fpu
        assert rows[soft]["text_bytes"] > 2 * rows["mps2-an386"]["text_bytes"]
    # the M0 (Thumb-1, no hardware divide) needs more instructions than the M3 for the same
    # soft-float arithmetic
    assert (rows["microbit"]["instructions_per_step"]["mean"]
            > rows["mps2-an385"]["instructions_per_step"]["mean"])
    # the soft-float boards take data-dependent paths: the maximum exceeds the mean
    assert rows["mps2-an385"]["instructions_per_step"]["max"] > rows["mps2-an385"]["instructions_per_step"]["mean"]


@pytest.mark.slow
def test_table_has_a_row_per_board():
    proc = cli("target", "srv02", "--board", "all", "--samples", "1000")
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.strip().splitlines()
    assert lines[0] == "srv02 on 4 boards:"
    assert lines[1].split()[:5] == ["board", "core", "precision", ".text", "B"]
    for board, line in zip(BOARDS, lines[2:]):
        cells = line.split()
        assert cells[0] == board and cells[2] == DEFAULT_PRECISION[board] and cells[-1] == "pass"


@pytest.mark.slow
def test_precision_and_clock_overrides(tmp_path):
    proc = cli("target", "wing-rock", "--board", "mps2-an386", "--precision", "double",
               "--clock-hz", "84e6", "--samples", "1000", "--json", "-o", str(tmp_path / "out"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = json.loads(proc.stdout)
    assert r["precision"] == "double" and r["bound_relative"] == 1e-9 and r["passed"]
    assert r["clock_hz"] == 84e6
    assert (tmp_path / "out" / "double" / "wing_rock.c").is_file()
    assert "typedef double wing_rock_real;" in (tmp_path / "out" / "double" / "wing_rock.h").read_text()
    # software double on the single-precision FPU: far dearer than the float step
    m4 = {r["board"]: r for r in all_boards("wing-rock")["boards"]}["mps2-an386"]
    assert r["instructions_per_step"]["mean"] > 5 * m4["instructions_per_step"]["mean"]


@pytest.mark.slow
def test_a_board_that_cannot_keep_up_is_warned_about(tmp_path):
    # at 0.1 MHz and T = 1 ms a sample has 100 cycles; wing-rock's step needs more
    proc = cli("target", "wing-rock", "--clock-hz", "1e5", "--samples", "1000", "--json")
    assert proc.returncode == 0, proc.stderr[-2000:]            # the replay itself passes
    r = json.loads(proc.stdout)
    load = 100 * r["cycles_per_step_estimate"]["high"] / (1e5 * SAMPLE_TIME["wing-rock"])
    assert load > 100
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"warning: mps2-an386: CPU load {load:.0f} % at 0.1 MHz")
    # at the board's own clock there is room, and no word
    ok = cli("target", "wing-rock", "--samples", "1000", "--json")
    assert ok.returncode == 0 and json.loads(ok.stdout)["cpu_load_percent"] < 100
    assert "warning" not in ok.stderr


@pytest.mark.parametrize("args, word", [
    (["--board", "mps2-an999"], "mps2-an999"),
    (["--board", "all", "--clock-hz", "-5"], "--clock-hz"),
    (["--clock-hz", "fast"], "--clock-hz"),
])
@pytest.mark.slow
def test_bad_options_are_refused_in_one_line(args, word, tmp_path):
    proc = cli("target", "wing-rock", *args, "-o", str(tmp_path / "never"))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and word in lines[0]
    assert not (tmp_path / "never").exists()
