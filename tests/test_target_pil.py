"""``ude-design target PLANT`` on the emulated Cortex-M4F (QEMU mps2-an386).

* the command passes for both paper plants, its JSON carries the PIL replay
  result and the size report, and the wing-rock library's ``.text`` stays
  within 1.15 times the hand-written baseline's (the size goal);
* the size numbers agree with ``arm-none-eabi-size`` run here on the images
  (the command's kept images, and ``target.size_report``'s ``image_elf`` /
  ``stub_elf``);
* a float library with one constant of ``step`` perturbed by 1 % (the
  observer gain ``T beta_2``, located from the design's gains) fails
  ``pil_verify``, while the unperturbed library passes the same replay.

PIL runs are kept to 1000 samples (the minimum the replay accepts).
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from ude_design.target import cross as target
from ude_design.codegen.export import generate_library, write_library
from ude_design.verify.pil import MIN_SAMPLES, PIL_BOUND, pil_verify
from ude_design.pipeline import design_of
from ude_design.model.plantfile import load_plant_file
from ude_design.sim.scenario import scenario_from_table

_TOOLCHAIN = target.find_toolchain()

pytestmark = [
    pytest.mark.arm,
    pytest.mark.skipif(
        _TOOLCHAIN is None,
        reason="arm-none-eabi-gcc, arm-none-eabi-size or qemu-system-arm missing; "
        f"install with: {target.install_hint()}",
    ),
]

SAMPLES = 1000
SIZE_GOAL = 1.15
NAMES = {"wing-rock": "wing_rock", "srv02": "srv02"}
KEYS = {"passed", "samples", "max_abs_u_diff", "max_abs_dhat_diff", "bound", "text_bytes",
        "data_bytes", "bss_bytes", "stack_bytes", "baseline_text_bytes"}


def cli(*args):
    exe = shutil.which("ude-design")
    cmd = [exe] if exe else [sys.executable, "-m", "ude_design.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=300,
                          stdin=subprocess.DEVNULL)


def arm_size(*elfs: Path) -> dict[str, tuple[int, int, int]]:
    """text, data, bss per file from a plain (Berkeley) ``arm-none-eabi-size`` run."""
    out = subprocess.run([str(_TOOLCHAIN.size), *map(str, elfs)], capture_output=True, text=True,
                         check=True).stdout
    rows = {}
    for m in re.finditer(r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+[0-9a-f]+\s+(\S+)\s*$", out, re.M):
        rows[m.group(4)] = (int(m.group(1)), int(m.group(2)), int(m.group(3)))
    assert len(rows) == len(elfs), out
    return rows


def size_diff(image: Path, stub: Path) -> tuple[int, int, int]:
    rows = arm_size(image, stub)
    return tuple(a - b for a, b in zip(rows[str(image)], rows[str(stub)]))


_RUNS = {}


def target_json(plant, tmp_path_factory):
    if plant not in _RUNS:
        out = tmp_path_factory.mktemp(f"target_{NAMES[plant]}")
        proc = cli("target", plant, "--json", "--samples", str(SAMPLES), "-o", str(out))
        assert proc.returncode == 0, proc.stderr[-3000:]
        _RUNS[plant] = (json.loads(proc.stdout), out)
    return _RUNS[plant]


# ----------------------------------------------------------------------------- the command
@pytest.mark.slow
@pytest.mark.parametrize("plant", list(NAMES))
def test_target_command_passes(plant, tmp_path_factory):
    res, out = target_json(plant, tmp_path_factory)
    assert KEYS <= set(res)
    assert res["passed"] is True
    assert res["board"] == target.BOARD
    assert res["samples"] >= MIN_SAMPLES and res["samples"] == SAMPLES
    assert 0 <= res["max_abs_u_diff"] <= res["bound"]
    assert 0 <= res["max_abs_dhat_diff"] <= res["bound_dhat"]
    assert res["bound"] > 0
    assert res["text_bytes"] > 0 and res["data_bytes"] >= 0 and res["bss_bytes"] >= 0
    assert res["stack_bytes"] > 0
    assert res["baseline_text_bytes"] > 0
    assert (out / "float" / f"{NAMES[plant]}.c").is_file()


def test_wing_rock_size_goal(tmp_path_factory):
    res, _ = target_json("wing-rock", tmp_path_factory)
    ratio = res["text_bytes"] / res["baseline_text_bytes"]
    assert ratio == pytest.approx(res["text_ratio"], rel=1e-12)
    assert ratio <= SIZE_GOAL, f".text {res['text_bytes']} B vs baseline {res['baseline_text_bytes']} B"


@pytest.mark.parametrize("plant", list(NAMES))
def test_command_sizes_agree_with_arm_size(plant, tmp_path_factory):
    res, out = target_json(plant, tmp_path_factory)
    name = NAMES[plant]
    lib = size_diff(out / "size" / "lib" / f"{name}_size.elf", out / "size" / "lib" / f"{name}_size_stub.elf")
    assert lib == (res["text_bytes"], res["data_bytes"], res["bss_bytes"])
    base = size_diff(out / "size" / "baseline" / "wing_rock_hand_size.elf",
                     out / "size" / "baseline" / "wing_rock_hand_size_stub.elf")
    assert base[0] == res["baseline_text_bytes"]
    # the worst-case stack is at least the frame of step in the compiler's -fstack-usage file
    su = (out / "size" / "lib" / f"{name}.size.su").read_text()
    frame = int(re.search(rf":{name}_step\t(\d+)\t", su).group(1))
    assert res["stack_bytes"] >= frame


@pytest.fixture(scope="module")
def wing_rock():
    pf = load_plant_file("wing-rock")
    return pf, design_of(pf), scenario_from_table(pf.simulation, pf.plant)


@pytest.fixture(scope="module")
def srv02():
    pf = load_plant_file("srv02")
    return pf, design_of(pf), scenario_from_table(pf.simulation, pf.plant)


def test_size_report_images_agree_with_arm_size(wing_rock, tmp_path, tmp_path_factory):
    _, d, _ = wing_rock
    lib = tmp_path / "float"
    write_library(generate_library(d, "float"), lib)
    rep = target.size_report(lib, d.name, tmp_path / "size")
    assert rep.image_elf.is_file() and rep.stub_elf.is_file()
    diff = size_diff(rep.image_elf, rep.stub_elf)
    assert diff == (rep.text_bytes, rep.data_bytes, rep.bss_bytes)
    rows = arm_size(rep.image_elf, rep.stub_elf)
    assert (rep.image.text, rep.image.data, rep.image.bss) == rows[str(rep.image_elf)]
    assert (rep.stub.text, rep.stub.data, rep.stub.bss) == rows[str(rep.stub_elf)]
    assert rep.stack_chain[0] == f"{d.name}_step"
    # the same library, the same flags: the command's number (a deterministic build)
    res, _ = target_json("wing-rock", tmp_path_factory)
    assert rep.text_bytes == res["text_bytes"]


# ----------------------------------------------------------------------------- perturbed build
def _perturb_observer_gain(d, lib: Path, dst: Path, factor: float) -> str:
    """Copy ``lib`` to ``dst`` with the literal T*beta_2 in ``<name>_step`` scaled by ``factor``."""
    shutil.copytree(lib, dst)
    src = (lib / f"{d.name}.c").read_text()
    start = src.index(f"int {d.name}_step(")
    end = src.find("\nint ", start + 1)
    end = len(src) if end < 0 else end
    body = src[start:end]
    value = d.gains_dict()["L"][0][1] * d.sample_time
    hits = [m for m in re.finditer(r"(?<![\w.])(\d+\.\d+(?:e[-+]?\d+)?)f\b", body)
            if abs(float(m.group(1)) - value) <= 1e-6 * value]
    assert hits, f"no literal {value} in {d.name}_step"
    m = hits[0]
    new_literal = f"{float(m.group(1)) * factor:.9g}"
    body = body[:m.start(1)] + new_literal + body[m.end(1):]
    (dst / f"{d.name}.c").write_text(src[:start] + body + src[end:])
    return new_literal


@pytest.mark.slow
@pytest.mark.parametrize("fixture", ["wing_rock", "srv02"])
def test_perturbed_build_is_caught(fixture, request, tmp_path):
    _, d, sc = request.getfixturevalue(fixture)
    lib = tmp_path / "float"
    write_library(generate_library(d, "float"), lib)
    good = pil_verify(d, sc, float_lib_dir=lib, work_dir=tmp_path / "good", samples=SAMPLES)
    assert good.passed and good.samples == SAMPLES
    literal = _perturb_observer_gain(d, lib, tmp_path / "perturbed", 1.01)
    assert literal in (tmp_path / "perturbed" / f"{d.name}.c").read_text()
    bad = pil_verify(d, sc, float_lib_dir=tmp_path / "perturbed", work_dir=tmp_path / "bad",
                     samples=SAMPLES)
    assert bad.samples == SAMPLES and bad.target_rcs_ok
    assert not bad.passed
    assert (bad.max_abs_u_diff > PIL_BOUND * bad.max_abs_u
            or bad.max_abs_dhat_diff > PIL_BOUND * bad.max_abs_dhat)


@pytest.mark.slow
def test_cpu_load_is_in_seconds_whatever_the_plants_time_unit():
    """The board's clock counts cycles per second: the tanks written in minutes
    (T = 0.1/60 min) have the load of the tanks in seconds (T = 0.1 s), with the same
    instructions; it was 60 times too small when the sample time stayed in minutes."""
    import warnings

    import test_scale as sc

    loads = {}
    for unit in ("s", "min"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            d, _ = sc._design(sc._tanks(unit))
            t = pil_verify(d, scenario_from_table(None, d.plant), samples=MIN_SAMPLES).timing
        assert t.sample_time == pytest.approx(0.1, rel=1e-12)            # seconds, both
        by_hand = 100.0 * t.cycles_high / (t.clock_hz * 0.1)
        assert t.cpu_load_percent == pytest.approx(by_hand, rel=1e-12)
        assert "T = 0.1 s" in t.text()
        loads[unit] = t.cpu_load_percent
    assert loads["min"] == pytest.approx(loads["s"], rel=0.05)
