"""``ude-design run`` shows the target timing that ``ude-design target`` prints.

Both replay the same 1000 wing-rock samples on mps2-an386 (``run --duration 1``
and ``target --samples 1000``: the simulation's first second), so the figures in
``verification.json`` must equal the command's JSON, and the one-line text must
be in the printed summary and in ``report.md``.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from ude_design.target import cross

pytestmark = [
    pytest.mark.arm,
    pytest.mark.skipif(cross.find_toolchain() is None,
                       reason="cross tools missing; install with: " + cross.install_hint()),
]

TIMING_KEYS = ("core", "instructions_per_step", "instructions_output", "instructions_update",
               "cycles_per_step_estimate", "clock_hz", "cpu_load_percent")


def cli(*args):
    exe = shutil.which("ude-design")
    cmd = [exe] if exe else [sys.executable, "-m", "ude_design.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=600,
                          stdin=subprocess.DEVNULL)


@pytest.mark.slow
def test_run_and_target_show_the_same_timing(tmp_path):
    run = cli("run", "wing-rock", "-o", str(tmp_path / "run"), "--duration", "1.0")
    assert run.returncode == 0, run.stderr[-2000:]
    tgt = cli("target", "wing-rock", "--samples", "1000", "--json")
    assert tgt.returncode == 0, tgt.stderr[-2000:]
    mine = json.loads(tgt.stdout)
    timing = json.loads((tmp_path / "run" / "verification.json").read_text())["target"]["timing"]
    assert timing["board"] == mine["board"] == "mps2-an386"
    assert timing["precision"] == mine["precision"] == "float"
    for key in TIMING_KEYS:
        assert timing[key] == mine[key], key
    step = mine["instructions_per_step"]
    line = (f"step {step['mean']:.0f} instructions mean, {step['max']} max (fault path included)")
    assert line in run.stdout
    assert line in (tmp_path / "run" / "report.md").read_text()
