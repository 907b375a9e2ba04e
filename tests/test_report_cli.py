"""``ude-design report PLANT ...``, ``generate --json`` and quiet runs, as a user runs them.

* ``report`` on plant files of its own: a cart (double integrator, metres) with
  two cases of different outer poles (two designs) and a tank of relative degree 1
  without ``[[simulation.cases]]`` (its top-level ``[simulation]`` runs as case
  ``main``). The cases run are the files' (read here with tomllib), every figure
  the report names exists, each note of the analyses is said once (the notes are
  collected here from the designs themselves), and nothing reaches stderr.
* ``generate --json``: sizes and SHA-256 digests recomputed here with hashlib,
  the content hash read from the manifest and the header.
* ``run`` of SRV02 and of a relative-degree-1 plant prints nothing on stderr (the
  wing-rock run is checked in test_run_cli.py).
"""
from __future__ import annotations

import hashlib
import json
import re
import shutil
from pathlib import Path
import subprocess
import sys
import tomllib

import pytest

from ude_design.cli import main
from ude_design.design.spec import parse_pole_list
from ude_design.pipeline import load_design

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None,
                                reason="host C compiler missing")

CART = """
name = "cart"
description = "A cart on a rail, force input"
[plant]
states  = ["x", "v"]
inputs  = ["F"]
outputs = ["x"]
[plant.units]
x = "m"
v = "m/s"
F = "N"
[plant.dynamics]
x = "v"
v = "(F - c*v)/m"
[plant.nominal]
m = 2.0
c = 0.5
[plant.true]
m = 2.4
c = 0.8
[design]
structure = "observer_iol_udem"
outer = { settling_time = 1.0, damping = 0.8 }
observer = { poles = [-60.0, -60.0] }
ude = { tau = 0.02 }
sample_time = 0.001
[simulation]
duration = 2.0
initial_state = { x = 0.05 }
reference = "0.1"
[[simulation.cases]]
name = "slow"
title = "slow outer loop"
outer_poles = [-2.0, -2.5]
[[simulation.cases]]
name = "fast"
title = "the file's design"
[[simulation.cases]]
name = "fast_nominal"
title = "the file's design, nominal plant"
plant = "nominal"
"""

TANK = (Path(__file__).resolve().parents[1] / "examples" / "tank.toml").read_text()


def cli(*args, cwd=None, timeout=600):
    exe = shutil.which("ude-design")
    cmd = [exe] if exe else [sys.executable, "-m", "ude_design.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, cwd=cwd, timeout=timeout,
                          stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    # the tank's run verifies its C on the host, which these tests do not look at:
    # 1000 closed-loop samples instead of 5000 ([verify].closed_loop_samples)
    assert "[verify]" not in TANK
    d = tmp_path_factory.mktemp("plants")
    (d / "cart.toml").write_text(CART)
    (d / "tank.toml").write_text(TANK + "\n[verify]\nclosed_loop_samples = 1000\n")
    return d


@pytest.fixture(scope="module")
def report(files, tmp_path_factory):
    out = tmp_path_factory.mktemp("rep") / "out"
    proc = cli("report", str(files / "cart.toml"), str(files / "tank.toml"), "-o", str(out),
               "--duration", "0.5")
    return proc, out


@pytest.mark.slow
def test_report_runs_the_files_cases_quietly(report, files):
    proc, out = report
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stderr == ""
    doc = tomllib.loads(CART)
    want = [("cart", c["name"]) for c in doc["simulation"]["cases"]] + [("tank", "main")]
    metrics = json.loads((out / "metrics.json").read_text())["cases"]
    assert [(m["plant"], m["case"]) for m in metrics] == want
    for m in metrics:
        assert m["settings"]["duration"] == 0.5
    by = {m["case"]: m for m in metrics}
    assert by["slow"]["settings"]["overrides"] == {"outer_poles": [-2.0, -2.5]}
    assert by["fast_nominal"]["settings"]["plant"] == "nominal"
    for plant, case in want:
        assert re.search(rf"^{plant}/{case}\s", proc.stdout, re.M)
    md = (out / "report.md").read_text()
    assert "## cart" in md and "## tank" in md
    assert "A cart on a rail" in md and "A tank, level h" in md
    # metres are not angles: no degrees in the case table
    assert " deg)" not in md.split("### Eigenvalues")[0]


@pytest.mark.slow
def test_report_figures_of_cases_and_designs(report):
    _, out = report
    md = (out / "report.md").read_text()
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert len(images) == len(set(images))
    want = {"cart_slow.png", "cart_fast.png", "cart_fast_nominal.png", "tank_main.png",
            # one set per design, named by its first case: cart has two designs, tank one
            "cart_slow_poles.png", "cart_slow_zplane.png", "cart_slow_loop_F.png",
            "cart_fast_poles.png", "cart_fast_zplane.png", "cart_fast_loop_F.png",
            "tank_main_poles.png", "tank_main_zplane.png", "tank_main_loop_q.png"}
    assert set(images) == want
    for img in images:
        data = (out / img).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and 5_000 < len(data) < 200_000, img
    assert sorted(p.name for p in out.glob("*.png")) == sorted(want)


@pytest.mark.slow
def test_report_tables_show_every_set_and_the_margins(report, files):
    _, out = report
    md = (out / "report.md").read_text()
    _, d, st = load_design(str(files / "tank.toml"))
    section = md.split("## tank")[1]
    from ude_design.design.stability import SET_LABELS
    for key in st.stable:
        assert SET_LABELS[key] in section, key
    assert "### Margins at the plant input" in section
    def db(v):
        return "inf" if v is None else f"{v:.3g} dB"
    m, mc = st.margins, st.margins_continuous
    # the sampled loop's row first (its method and form named), the continuous one beside it
    assert re.search(rf"\| main \| sampled \({d.discretization}, T = [^|]*\) \| "
                     rf"{re.escape(db(m['gain_db']))} \| {re.escape(db(m['gain_reduction_db']))} \| "
                     rf"{m['phase_deg']:.3g} deg \|", section)
    # the tank states no discretization: the exact default, which has no continuous loop
    assert d.discretization == "exact" and mc is None
    assert "| continuous |" not in section


@pytest.mark.slow
def test_report_says_each_note_once(report, files):
    _, out = report
    md = (out / "report.md").read_text()
    notes = []
    for path, over in ((files / "cart.toml", {"outer_poles": parse_pole_list("-2,-2.5", "x")}),
                       (files / "cart.toml", {}), (files / "tank.toml", {})):
        _, d, st = load_design(str(path), **over)
        notes += list(st.notes)
    assert notes and len(set(notes)) < len(notes)          # the designs share notes
    for n in set(notes):
        assert md.count(n) == 1, n
    bullets = md.split("## Notes")[1].split("\n## ")[0]
    assert re.search(r"— (every design|designs? [a-z_/, ]+)$", bullets.strip().splitlines()[0])


@pytest.mark.slow
def test_report_refuses_the_same_plant_twice(tmp_path):
    proc = cli("report", "wing-rock", "wing_rock", "-o", str(tmp_path / "o"), "--duration", "0.5")
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "given twice" in lines[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_report_svg(files, tmp_path, capsys):
    out = tmp_path / "svg"
    assert main(["report", str(files / "tank.toml"), "-o", str(out), "--duration", "0.2",
                 "--figure-format", "svg"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == [".ude-design-files.json", "metrics.json", "report.html", "report.md", "tank_main.svg",
                     "tank_main_loop_q.svg",
                     "tank_main_poles.svg", "tank_main_zplane.svg"]
    assert "(tank_main_poles.svg)" in (out / "report.md").read_text()


# ----------------------------------------------------------------------------- generate --json
@pytest.mark.parametrize("precision", ["double", "float"])
def test_generate_json_lists_what_was_written(tmp_path, capsys, precision):
    out = tmp_path / "lib"
    assert main(["generate", "wing-rock", "-o", str(out), "--precision", precision, "--json"]) == 0
    body = json.loads(capsys.readouterr().out)
    assert body["precision"] == precision and body["name"] == "wing_rock"
    assert body["output"] == str(out)
    # the library's files; beside them only the folder's manifest (docs/errors.md)
    on_disk = sorted(p.name for p in out.iterdir() if p.name != ".ude-design-files.json")
    assert (out / ".ude-design-files.json").is_file()
    assert sorted(f["name"] for f in body["files"]) == on_disk
    for f in body["files"]:
        data = (out / f["name"]).read_bytes()
        assert f["bytes"] == len(data) and f["sha256"] == hashlib.sha256(data).hexdigest()
        assert f["path"] == str(out / f["name"])
    assert body["total_bytes"] == sum(len((out / n).read_bytes()) for n in on_disk)
    manifest = json.loads((out / "manifest.json").read_text())
    assert body["content_hash"] == manifest["content_hash"]
    assert body["content_hash"].startswith("sha256:")
    assert body["content_hash"] in (out / "wing_rock.h").read_text()
    assert manifest["precision"] == precision


# ----------------------------------------------------------------------------- quiet runs
@pytest.mark.slow
@pytest.mark.parametrize("plant", ["srv02", "tank"])
def test_run_prints_nothing_on_stderr(plant, files, tmp_path):
    spec = plant if plant == "srv02" else str(files / "tank.toml")
    out = tmp_path / "run"
    proc = cli("run", spec, "-o", str(out), "--no-target", "--duration", "0.5")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stderr == ""
    name = "srv02" if plant == "srv02" else "tank"
    md = (out / "report.md").read_text()
    for fig in (f"{name}_main.png", f"{name}_poles.png", f"{name}_zplane.png"):
        assert (out / fig).is_file() and f"({fig})" in md
    assert list(out.glob(f"{name}_loop_*.png"))


def test_notes_once_groups_by_text():
    from ude_design.report.cases import notes_once
    entries = [("p/a", "n1"), ("p/a", "n2"), ("p/b", "n1"), ("q/c", "n1"), ("q/c", "n3"),
               ("q/c", "n3")]
    assert notes_once(entries) == ["- n1 — every design", "- n2 — design p/a",
                                   "- n3 — design q/c"]
    assert notes_once([("p/a", "n1"), ("p/b", "n1"), ("p/b", "n2"), ("p/c", "n2")]) == [
        "- n1 — designs p/a, p/b", "- n2 — designs p/b, p/c"]
    assert notes_once([("p/a", "n1")]) == ["- n1 — design p/a"]
