"""The new structures through the whole pipeline: run (verdict), the robustness campaign,
the emulated target, and the ``compare`` verb.

Reference values: the TDC campaign's linear verdicts against :func:`loop_verdict` per
sample (a second computation, one sample at a time), and the TDC condition ``b/b0 < 2``
on the campaign's b_ratio answer; ``compare``'s UDE (implemented) and ESO rows are the
same loop, so their metrics agree.
"""
from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

import robustness_plants as rp
from ude_design.cli import main

ROOT = Path(__file__).resolve().parents[1]

TDC_CAMPAIGN = rp.DOUBLE_INTEGRATOR.replace('structure = "observer_iol_udem"', 'structure = "iol_tdc"') \
    .replace('observer = { poles = [-40.0, -40.0] }\nude = { tau = 0.025 }\n', '') + """
[robustness]
seed = 5
samples = 24
[robustness.parameters]
b_ratio = { min = 0.5, max = 3.0 }
[robustness.effects]
delay = { min = 0.0, max = 0.002, step = 0.002 }
"""


@pytest.mark.slow
def test_tdc_robustness_campaign(tmp_path):
    from ude_design.design.stability import loop_verdict
    from ude_design.pipeline import load_design
    from ude_design.sim.robustness.campaign import run_campaign
    warnings.simplefilter("ignore")
    f = rp.write(tmp_path, rp.DOUBLE_INTEGRATOR, "")
    f.write_text(TDC_CAMPAIGN)
    res = run_campaign(str(f), tmp_path / "out", workers=1)
    assert res.summary["structure"] == "iol_tdc"
    _, d, _ = load_design(str(f))
    for rec in res.samples:
        lin = rec["linear"]
        assert lin["continuous"] is None and "discrete-time" in lin["note"]
        delay = rec["parameters"]["delay"]
        k = int(round(delay / d.sample_time))
        v = loop_verdict(d, input_scale=rec["parameters"]["b_ratio"], delay_samples=k)
        assert rec["linear_stable"] is v.discrete, rec
    br = res.summary["answers"]["b_ratio"]
    assert br["continuous_defined"] is False and br["linear_continuous"] is None
    lo, hi = br["linear"]
    assert (lo is None or lo < 0.01) and 1.9 < hi < 2.05          # 0 < b/b0 < 2 at small T
    report = (tmp_path / "out" / "report.md")
    from ude_design.report.robustness import write_report
    write_report(res)
    assert "continuous loop not defined (iol_tdc is discrete-time)" in report.read_text()


@pytest.mark.slow
@pytest.mark.parametrize("structure,extra", [
    ("iol_tdc", []),
    ("observer_iol_eso", ["--observer-poles=-60,-60,-60,-60"]),
])
@pytest.mark.slow
def test_run_on_the_dc_motor(tmp_path, capsys, structure, extra):
    """run end to end (generate, host verification, target when installed, simulation,
    verdict) on a plant of relative degree 3."""
    out = tmp_path / "run"
    rc = main(["run", str(ROOT / "examples" / "dc_motor.toml"), "-o", str(out), "--structure",
               structure, *extra, "--duration", "1.0"])
    summary = json.loads((out / "summary.json").read_text())
    assert rc == (1 if summary["verdict"] == "FAIL" else 0)
    design = json.loads((out / "design.json").read_text())
    assert design["structure"] == structure
    ver = json.loads((out / "verification.json").read_text())
    assert ver["host"]["double"]["passed"] and ver["host"]["float"]["passed"]
    if structure == "iol_tdc":
        assert design["eigenvalues"]["implemented_nominal_plant"] is None
        assert design["verdict_sets"] == ["discrete_nominal_plant", "discrete_true_plant"]
    else:
        assert len(design["gains"]["L"][0]) == 4
    assert (out / "c" / "float" / "dc_motor.h").read_text().count(structure) >= 1


@pytest.mark.arm
@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None or shutil.which("qemu-system-arm") is None,
                    reason="arm-none-eabi-gcc / qemu-system-arm missing")
@pytest.mark.parametrize("structure,extra", [
    ("iol_tdc", []),
    ("observer_iol_eso", ["--observer-poles=-100,-100,-100"]),
])
@pytest.mark.slow
def test_target_pil(capsys, structure, extra):
    # 1000 samples: the least the PIL replay accepts (verify/pil.py, MIN_SAMPLES)
    rc = main(["target", "wing-rock", "--structure", structure, *extra, "--samples", "1000", "--json"])
    body = json.loads(capsys.readouterr().out)
    assert rc == 0 and body["passed"]
    assert body["text_bytes"] > 0


@pytest.mark.slow
def test_compare_wing_rock(tmp_path, capsys):
    out = tmp_path / "cmp"
    rc = main(["compare", "wing-rock", "-o", str(out), "--duration", "3", "--no-target", "--json"])
    assert rc == 0
    body = json.loads(capsys.readouterr().out)
    rows = body["structures"]
    assert [(r["structure"], r["tuning"]) for r in rows] == [
        ("observer_iol_udem", "paper"), ("observer_iol_udem", "implemented"),
        ("observer_iol_eso", "bandwidth"), ("iol_tdc", "sample_time")]
    assert body["w_o"] == [100.0]
    assert "fig5_observer_50" in body["skipped_cases"] and "iol_uncertain" in body["skipped_cases"]
    assert body["scenarios"][0] == "main" and "fig4_tracking" in body["scenarios"]
    paper, impl, eso, tdc = rows
    # the paper's tuning: observer at -100 x 2, tau = 0.01 (the plant file's own design)
    assert paper["gains"]["tau"] == [0.01] and paper["gains"]["L"] == [[200.765, 10126.885225]]
    # Gao's ESO: gains of (s + 100)^3 on A_p (hand: l1 = 300 + a1, l3 = 1e6)
    assert eso["gains"]["L"][0][0] == pytest.approx(300.765) and eso["gains"]["L"][0][2] == 1e6
    for key in ("max_abs_error_after_transient", "rms_error", "peak_abs_u", "rms_d_error", "noise_gain"):
        assert impl[key] == pytest.approx(eso[key], rel=1e-9), key
        assert paper[key] is not None and tdc[key] is not None
    # the headline margins are the sampled loop's for every row; the continuous loop's
    # beside them where one exists (not for iol_tdc, a discrete-time scheme)
    assert tdc["margins"]["loop"] == paper["margins"]["loop"] == "sampled"
    assert paper["margins"]["method"] == "euler" and tdc["margins"]["method"] == "euler"
    assert "margins_continuous" not in tdc and paper["margins_continuous"]["loop"] == "continuous"
    assert all(r["instructions_per_step"] is None and r["text_bytes"] is None for r in rows)
    assert any("not measured (--no-target)" in n for n in body["notes"])
    assert any("observer_iol_udem (implemented) and observer_iol_eso (bandwidth) have the same "
               "closed loop" in n for n in body["notes"])
    files = sorted(p.name for p in out.iterdir())
    assert "compare.json" in files and "compare.md" in files
    assert sum(f.endswith(".png") for f in files) == len(body["scenarios"])
    on_disk = json.loads((out / "compare.json").read_text())     # what --json printed
    assert on_disk["schema"] == body["schema"] == "ude-design/compare/1" and on_disk == body


@pytest.mark.arm
@pytest.mark.slow
@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None or shutil.which("qemu-system-arm") is None,
                    reason="arm-none-eabi-gcc / qemu-system-arm missing")
def test_compare_on_the_target(tmp_path, capsys):
    rc = main(["compare", "wing-rock", "-o", str(tmp_path / "c"), "--duration", "1",
               "--structures", "observer_iol_eso,iol_tdc", "--json"])
    body = json.loads(capsys.readouterr().out)
    assert rc == 0
    for r in body["structures"]:
        assert r["text_bytes"] > 0
        ins = r["instructions_per_step"]
        assert 0 < ins["mean"] <= ins["max"]


def test_compare_errors(tmp_path, capsys):
    for args, needle in [(["--structures", "iol_udem,pid"], "'pid' is not one of"),
                         (["--structures", "observer_iol_eso:paper"], "has no tuning 'paper'"),
                         (["--structures", ","], "empty entry"),
                         # observer_iol_eso's default tuning is its bandwidth: the same row
                         (["--structures", "observer_iol_eso,observer_iol_eso:bandwidth"],
                          "listed twice")]:
        rc = main(["compare", "wing-rock", "-o", str(tmp_path / "x"), "--no-target", *args])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and err[0].startswith("error:") and needle in err[0]
        assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_compare_a_mimo_plant_with_chosen_rows(tmp_path, capsys):
    rc = main(["compare", str(ROOT / "examples" / "two_link_arm.toml"), "-o", str(tmp_path / "c"),
               "--structures", "observer_iol_eso,iol_tdc,iol_udem", "--duration", "1",
               "--no-target", "--json"])
    assert rc == 0
    body = json.loads(capsys.readouterr().out)
    assert [r["structure"] for r in body["structures"]] == ["observer_iol_eso", "iol_tdc", "iol_udem"]
    assert [r["tuning"] for r in body["structures"]] == ["bandwidth", "sample_time", "tau"]
    eso, tdc, udem = body["structures"]
    assert len(eso["gains"]["L"]) == 2 and len(body["w_o"]) == 2
    assert udem["gains"]["tau"] == pytest.approx([1.0 / w for w in body["w_o"]])
    assert np.isfinite(tdc["rms_error"])
