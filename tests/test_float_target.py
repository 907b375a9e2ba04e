"""Float that holds on the target: the host float replay predicts the PIL run, float is
refused where it is not enough, and every bound has an absolute floor.

Independent references:

* the Cortex-M4F itself (QEMU): the host replay must compute what the target
  computes (same sequence, same float semantics: no FMA contraction on either side);
* the double library fed the float-rounded measurement: the error no float
  implementation can avoid (the input itself is float), so a design whose floor
  already exceeds the replay bound is not float-capable, whatever the library does;
* the floors by hand: ``F_d = 1000 * 2^-24 * sigma * max|u|`` with ``sigma = |b0|``
  (``x' = u``: ``b0 = 1``; DC motor: ``b0 = Kt / (J L) = 0.01 / (0.01 * 0.5) = 2``).
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ude_design.codegen.clib import FP_FLAGS, load_controller
from ude_design.codegen.export import generate_library, write_library
from ude_design.model.plantfile import load_plant_file
from ude_design.pipeline import design_of
from ude_design.sim.scenario import scenario_from_table, with_duration
from ude_design.sim.simulate import simulate
from ude_design.target import cross as target
from ude_design.verify.host import (REPLAY_MARGIN, ClosedLoopResult, FloatReplay, StepResult,
                                    VerificationReport, _rel_err, float_adequacy, float_replay)
from ude_design.verify.pil import (FLOOR_ULPS, PIL_BOUND, PilVerification, control_authority,
                                   pil_bounds, pil_sequence, pil_verify)

ROOT = Path(__file__).resolve().parents[1]
DC_MOTOR = str(ROOT / "examples" / "dc_motor.toml")
GCC = shutil.which("gcc")
TOOLCHAIN = target.find_toolchain()
EPS_F = 2.0 ** -24
needs_gcc = pytest.mark.skipif(GCC is None, reason="host gcc missing")

X_EQUALS_U = """
name = "xu"
[plant]
states = ["x"]
inputs = ["u"]
outputs = ["x"]
operating_point = { x = 0.0 }
[plant.dynamics]
x = "u"
[design]
outer = { poles = [-5.0] }
observer = { poles = [-50.0] }
ude = { tau = 0.02 }
[simulation]
duration = 2.0
initial_state = { x = 0.1 }
reference = "0"
"""


def load(spec):
    pf = load_plant_file(spec)
    return design_of(pf), scenario_from_table(pf.simulation, pf.plant)


@pytest.fixture(scope="module")
def xu_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("xu") / "xu.toml"
    p.write_text(X_EQUALS_U)
    return str(p)


# ---------------------------------------------------------------- floors, by hand
def test_pil_bounds_floor_by_hand(xu_file):
    d, _ = load(xu_file)
    assert control_authority(d) == 1.0                       # x' = u: b0 = 1
    bu, bd = pil_bounds(d, np.array([0.5, -0.2]), np.array([4e-15, 0.0]))
    assert bu == pytest.approx(1e-3 * 0.5)                   # relative bound wins for u
    assert bd == pytest.approx(1000 * 2.0 ** -24 * 1.0 * 0.5)  # the floor for d_hat
    assert bd > 1e-6 > 1e-3 * 4e-15
    # the floor never loosens a bound whose signal is not negligible
    bu, bd = pil_bounds(d, np.array([0.5]), np.array([3.0]))
    assert (bu, bd) == (pytest.approx(5e-4), pytest.approx(3e-3))


def test_dc_motor_authority_is_kt_over_j_l():
    d, _ = load(DC_MOTOR)
    assert control_authority(d) == pytest.approx(0.01 / (0.01 * 0.5))


def test_step_equivalence_floor_is_the_sampling_width():
    r = np.array([[1e-15, -2e-15, 0.0]])                     # an entry that is ~0 in every sample
    c = r + 1e-12
    assert _rel_err(c, r, 0.0)[0] > 1e-3                     # relative alone: fails on rounding
    assert _rel_err(c, r, 10.0)[0] == pytest.approx(1e-12 / 10.0, rel=1e-6)


# ---------------------------------------------------------------- failure lines
def test_failure_lines_name_the_metric_that_failed():
    step = StepResult(max_rel_err=1.2e-7, samples=100, bound=1e-5, worst="step u[0]")
    loop = ClosedLoopResult(max_abs_u_diff=0.5, max_abs_y_diff=0.0, max_abs_u=10.0, duration=2.0,
                            bound=1e-3, bound_abs=0.01)
    r = VerificationReport(precision="float", step=step, closed_loop=loop)
    assert not r.passed
    assert r.summary().startswith("FAIL: closed loop max|du| 0.5 > 0.01")
    assert "step" not in r.summary()
    assert r.to_dict()["failed"] == ["closed loop max|du| 0.5 > 0.01"]
    rep = FloatReplay(samples=2000, max_abs_u_diff=1e-4, max_abs_dhat_diff=2.0, bound_u=1e-3,
                      bound_dhat=0.1, rcs_ok=True, scenario="s")
    r = VerificationReport(precision="float", step=step,
                           closed_loop=ClosedLoopResult(0.0, 0.0, 1.0, 2.0, 1e-3, bound_abs=1e-3),
                           replay=rep)
    assert r.failed == ("replay max|d_hat diff| 2 > 0.1",)
    pil = PilVerification(samples=2000, max_abs_u_diff=1e-5, max_abs_dhat_diff=3.0, max_abs_u=1.0,
                          max_abs_dhat=2.0, bound=PIL_BOUND, target_rcs_ok=True, bound_u=1e-3,
                          bound_dhat=2e-3)
    assert pil.failed == ("max|d_hat diff| 3 > 0.002",)
    assert pil.summary().endswith("FAIL (max|d_hat diff| 3 > 0.002)")
    assert pil.to_dict()["failed"] == ["max|d_hat diff| 3 > 0.002"]
    # MIMO: the channel with the largest difference is named
    from dataclasses import replace
    from ude_design.verify.pil import worst_channel
    diff = np.array([[1e-4, 2e-5], [3e-4, 7e-3], [2e-4, 1e-3]])
    assert worst_channel(diff, ("th", "T")) == "T"
    assert worst_channel(diff[:, :1], ("th",)) == ""
    assert replace(pil, dhat_worst="T").failed == ("max|d_hat diff| 3 > 0.002, largest on output T",)
    assert replace(rep, dhat_worst="T").failed == ("replay max|d_hat diff| 2 > 0.1, largest on output T",)


MIXED = """
name = "mixed"
[plant]
states = ["th", "w", "T"]
inputs = ["u", "q"]
outputs = ["th", "T"]
operating_point = { th = 0.3, w = 0.0, T = 40.0 }
[plant.dynamics]
th = "w"
w = "-(g/l)*sin(th) - k*w + u/(m*l**2)"
T = "-a*(T - Ta) + b*q + e*w*u"
[plant.nominal]
g = 9.81
l = 0.5
k = 0.2
m = 1.0
a = 0.1
Ta = 20.0
b = 0.05
e = 0.01
[plant.true]
k = 0.4
a = 0.12
[design]
structure = "observer_iol_udem"
outer = [{ settling_time = 1.0, damping = 0.8 }, { poles = [-1.0] }]
sample_time = 0.001
[simulation]
duration = 8.0
initial_state = { th = 0.25, w = 0.0, T = 38.0 }
reference = { th = "0.3 + 0.1*(1 + tanh(3*(t - 2)))", T = "40.0" }
transient = 4.0
"""


@pytest.mark.slow
def test_a_mimo_float_refusal_names_the_output(tmp_path):
    """A pendulum angle beside a block at 40 degC: float rounds the temperature's d_hat
    most (its float and double loops differ by about 1.4e-3 of that d_hat, measured with
    a separate closed loop in C); the refusal names that output."""
    path = tmp_path / "mixed.toml"
    path.write_text(MIXED)
    proc = subprocess.run([sys.executable, "-m", "ude_design.cli", "generate", str(path),
                           "--precision", "float", "-o", str(tmp_path / "f")],
                          capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "float is not enough" in lines[0]
    assert "max|d_hat diff|" in lines[0] and ", largest on output T" in lines[0], lines[0]
    assert not (tmp_path / "f").exists()


# ---------------------------------------------------------------- FMA contraction
@pytest.mark.arm
@pytest.mark.parametrize("opt", ["-O2", "-Os"])
def test_no_fused_multiply_add_on_the_target(tmp_path, opt):
    """The float kernels have a * b + c everywhere; with contraction allowed the
    Cortex-M4F build uses vfma (the check can fail), with the project's flags it does not."""
    if TOOLCHAIN is None:
        pytest.skip("arm-none-eabi-gcc missing")
    lib = ROOT / "generated" / "wing_rock" / "float"
    objdump = shutil.which("arm-none-eabi-objdump")
    counts = {}
    for label, flags in (("ours", list(FP_FLAGS)), ("contracted", ["-ffp-contract=fast"])):
        obj = tmp_path / f"{label}.o"
        subprocess.run([str(TOOLCHAIN.gcc), *target.ARM_FLAGS, *target.STRICT_FLAGS, opt, *flags,
                        "-I", str(lib), "-c", str(lib / "wing_rock.c"), "-o", str(obj)], check=True)
        dis = subprocess.run([objdump, "-d", str(obj)], capture_output=True, text=True, check=True).stdout
        counts[label] = len([ln for ln in dis.splitlines() if "\tvfm" in ln or "\tvfnm" in ln])
    assert counts["contracted"] > 0 and counts["ours"] == 0
    assert FP_FLAGS == ("-ffp-contract=off",)


def test_pil_and_host_builds_use_the_same_float_flags(monkeypatch):
    import ude_design.verify.pil as pil_mod
    seen = {}

    def fake_build(lib, name, work, **kw):
        seen.update(kw)
        raise RuntimeError("stop")
    monkeypatch.setattr(pil_mod, "build_pil_image", fake_build)
    d, sc = load("wing-rock")
    with pytest.raises(RuntimeError):
        pil_verify(d, sc, samples=1000)
    assert set(FP_FLAGS) <= set(seen["extra_cflags"])


# ---------------------------------------------------------------- host replay = target
@pytest.fixture(scope="module")
def target_runs(tmp_path_factory, xu_file):
    """Per plant: the host run, the host float replay arrays, and the target's arrays."""
    if TOOLCHAIN is None or GCC is None:
        pytest.skip("toolchain missing")
    out = {}
    for key, spec in (("wing-rock", "wing-rock"), ("srv02", "srv02"), ("dc_motor", DC_MOTOR),
                      ("xu", xu_file)):
        d, sc = load(spec)
        root = tmp_path_factory.mktemp(key.replace("-", "_"))
        write_library(generate_library(d, "float"), root / "float")
        host, n = pil_sequence(d, sc)
        ctl = load_controller(root / "float")
        assert ctl.init(host.meas[0]) == 0
        hu = np.array([ctl.step(host.meas[k], host.ref[k])[1:] for k in range(n)])
        elf = target.build_pil_image(root / "float", d.name, root / "pil", extra_cflags=FP_FLAGS)
        res = target.run_pil(elf, host.meas[0], host.meas[:n], host.ref[:n], nu=d.plant.m,
                             ny=d.plant.m)
        out[key] = (d, sc, host, n, hu, res, root)
    return out


@pytest.mark.slow
@pytest.mark.arm
@pytest.mark.parametrize("key", ["wing-rock", "srv02", "dc_motor", "xu"])
def test_host_float_replay_computes_what_the_target_computes(target_runs, key):
    d, sc, host, n, hu, res, _ = target_runs[key]
    u_host, d_host = hu[:, 0, :].astype(np.float32), hu[:, 1, :].astype(np.float32)
    # these controllers call no maths-library function: the same float operations in the
    # same order give the same bits on both machines
    assert np.array_equal(u_host, res.u) and np.array_equal(d_host, res.d_hat)



# ---------------------------------------------------------------- the acceptance cases
@pytest.mark.slow
@needs_gcc
@pytest.mark.parametrize("plant", ["wing-rock", "srv02"])
def test_paper_plants_hold_float_with_margin(plant):
    d, sc = load(plant)
    r = float_replay(d, sc)
    assert r.ran and r.passed, r.failed
    # within the PIL bounds
    host, n = pil_sequence(d, sc)
    bu, bd = pil_bounds(d, host.u[:n], host.d_hat[:n])
    assert r.bound_u == pytest.approx(REPLAY_MARGIN * bu) and r.bound_dhat == pytest.approx(REPLAY_MARGIN * bd)
    assert r.max_abs_u_diff <= r.bound_u and r.max_abs_dhat_diff <= r.bound_dhat
    assert float_adequacy(d, sc) == (True, "")


@pytest.mark.slow
@needs_gcc
def test_dc_motor_float_is_refused_and_the_design_is_why():
    d, sc = load(DC_MOTOR)
    ok, reason = float_adequacy(d, sc)
    assert not ok and "float" in reason and "d_hat" in reason
    r = float_replay(d, sc)
    assert not r.passed and r.max_abs_dhat_diff > r.bound_dhat
    # the rounding of the measurement alone (double library in the loop, its input
    # rounded to float) already costs a large part of the bound: the estimator's gain
    # from y to d_hat amplifies every rounding, and the float library rounds at every
    # operation; on the paper plants the same floor is a few hundredths of the bound
    host, n = pil_sequence(d, sc)
    sc_n = with_duration(sc, n * d.sample_time)
    rounded = simulate(d, sc_n, precision="double", float_measurement=True)
    floor = float(np.max(np.abs(rounded.d_hat[:n] - host.d_hat[:n])))
    assert floor > 0.3 * r.bound_dhat
    for plant in ("wing-rock", "srv02"):
        dp, sp = load(plant)
        hp, npl = pil_sequence(dp, sp)
        rp = simulate(dp, with_duration(sp, npl * dp.sample_time), precision="double",
                      float_measurement=True)
        _, bdp = pil_bounds(dp, hp.u[:npl], hp.d_hat[:npl])
        assert float(np.max(np.abs(rp.d_hat[:npl] - hp.d_hat[:npl]))) < 0.05 * bdp


@pytest.mark.slow
@needs_gcc
def test_generate_float_refuses_the_dc_motor(tmp_path):
    out = tmp_path / "lib"
    proc = subprocess.run([sys.executable, "-m", "ude_design.cli", "generate", DC_MOTOR, "-o", str(out),
                           "--precision", "float"], capture_output=True, text=True, timeout=300,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: float is not enough"), proc.stderr
    assert "d_hat" in lines[0] and not out.exists()
    proc = subprocess.run([sys.executable, "-m", "ude_design.cli", "generate", DC_MOTOR, "-o", str(out),
                           "--precision", "double"], capture_output=True, text=True, timeout=300,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 0 and (out / "dc_motor.c").is_file()


@pytest.mark.slow
@needs_gcc
def test_verify_names_the_failed_metric():
    proc = subprocess.run([sys.executable, "-m", "ude_design.cli", "verify", DC_MOTOR, "--samples",
                           "2000"], capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert proc.returncode == 1
    verdict = proc.stdout.strip().splitlines()[-1]
    assert verdict.startswith("verdict: FAIL (float: replay max|")
    assert "float: replay max|d_hat diff|" in verdict
    assert "step" not in verdict and "closed loop" not in verdict


@pytest.mark.arm
def test_dc_motor_board_computes_what_the_host_float_library_computes(target_runs):
    """PIL compares the board with the host float library on the same samples: they agree
    (bit for bit here), and the refusal comes from the host float closed loop."""
    d, sc, host, n, hu, res, root = target_runs["dc_motor"]
    pil = pil_verify(d, sc, float_lib_dir=root / "float", work_dir=root / "pil2")
    assert pil.passed, pil.failed
    assert pil.max_abs_u_diff == 0.0 and pil.max_abs_dhat_diff == 0.0
    r = float_replay(d, sc)
    assert not r.passed and r.max_abs_dhat_diff > r.bound_dhat


@needs_gcc
def test_float_is_judged_in_closed_loop_not_on_an_integrating_drift(tmp_path):
    """A tank level loop: fed the double run's samples open-loop, the float library drifts
    away from the double one linearly in time (the UDE integrates the rounding bias of
    its state), past the bound; in closed loop the feedback holds it far inside, and
    float is enough."""
    d, sc = load(str(ROOT / "examples" / "tank.toml"))
    sc = with_duration(sc, 10.0)
    host, n = pil_sequence(d, sc)
    assert n == 2000
    write_library(generate_library(d, "float"), tmp_path / "float")
    ctl = load_controller(tmp_path / "float")
    assert ctl.init(host.meas[0]) == 0
    u_open = np.array([ctl.step(host.meas[k], host.ref[k])[1] for k in range(n)])
    drift = np.abs(u_open - host.u[:n])[:, 0]
    bu, _ = pil_bounds(d, host.u[:n], host.d_hat[:n])
    # growing with time: each quarter's largest error beyond the one before
    quarters = [drift[k * n // 4:(k + 1) * n // 4].max() for k in range(4)]
    assert all(b > a for a, b in zip(quarters, quarters[1:])), quarters
    assert drift.max() > bu
    r = float_replay(d, sc)
    assert r.passed, r.failed
    assert r.max_abs_u_diff < 0.2 * bu
    assert float_adequacy(d, sc) == (True, "")


@pytest.mark.arm
def test_x_equals_u_passes_pil(target_runs):
    """d identically 0: the relative d_hat bound alone was 4e-18 and failed on rounding."""
    d, sc, host, n, _, res, root = target_runs["xu"]
    pil = pil_verify(d, sc, float_lib_dir=root / "float", work_dir=root / "pil2")
    assert pil.max_abs_dhat < 1e-12
    assert pil.bound_dhat == pytest.approx(FLOOR_ULPS * EPS_F * 1.0 * pil.max_abs_u)
    assert pil.passed, pil.failed



@pytest.mark.slow
@needs_gcc
def test_run_for_a_double_target_is_judged_on_double_alone(tmp_path):
    """The DC motor's float is refused (above); a double target asks ``--precision double``
    and gets the verdict of the double library alone: no float reason, no float files."""
    import json

    def run(*extra):
        out = tmp_path / ("o" + "_".join(extra).replace("-", ""))
        proc = subprocess.run([sys.executable, "-m", "ude_design.cli", "run", DC_MOTOR, "-o", str(out),
                               "--duration", "1.0", *extra], capture_output=True, text=True,
                              timeout=600, stdin=subprocess.DEVNULL)
        return proc, out, json.loads((out / "summary.json").read_text())

    # the refusal is the host's float check: this run needs no board (--no-target)
    proc, out, both = run("--no-target")
    assert proc.returncode == 1 and both["verdict"] == "FAIL"
    assert any(r.startswith("float is not enough") and "--precision double" in r for r in both["reasons"])
    assert sorted(p.name for p in (out / "c").iterdir()) == ["double", "float"]
    proc, out, dbl = run("--precision", "double")
    assert proc.returncode == 0, proc.stdout[-2000:]
    assert not any("float" in r for r in dbl["reasons"]) and dbl["precisions"] == ["double"]
    assert [p.name for p in (out / "c").iterdir()] == ["double"]
    ver = json.loads((out / "verification.json").read_text())
    assert list(ver["host"]) == ["double"] and ver["host"]["double"]["passed"]
    if TOOLCHAIN is not None:
        assert ver["target"]["precision"] == "double" and ver["target"]["passed"]
    # the same design numbers either way: only what is generated and judged differs
    assert dbl["eigenvalues"] == both["eigenvalues"] and dbl["gains"] == both["gains"]
    assert "| double |" in (out / "report.md").read_text()


@pytest.mark.slow
@pytest.mark.arm
def test_target_in_float_fails_a_design_float_is_not_enough_for(tmp_path):
    """The board computes what the host float library computes (the replay passes), but
    the DC motor's float loop leaves the double one (the float check above): the target
    verb says FAIL, as generate --precision float refuses it."""
    import json
    if TOOLCHAIN is None:
        pytest.skip("arm-none-eabi-gcc or qemu-system-arm missing")
    proc = subprocess.run([sys.executable, "-m", "ude_design.cli", "target", DC_MOTOR, "--precision",
                           "float", "--json"], capture_output=True, text=True, timeout=600,
                          stdin=subprocess.DEVNULL)
    assert proc.returncode == 1, proc.stderr
    j = json.loads(proc.stdout)
    assert j["pil_passed"] is True and j["passed"] is False and j["float_adequate"] is False
    assert j["float_reason"].startswith("float is not enough for this design") and "d_hat" in j["float_reason"]
    assert j["failed"] == ["float adequacy: " + j["float_reason"]]     # passed false says why
    dbl = subprocess.run([sys.executable, "-m", "ude_design.cli", "target", DC_MOTOR, "--precision",
                          "double", "--json"], capture_output=True, text=True, timeout=600,
                         stdin=subprocess.DEVNULL)
    jd = json.loads(dbl.stdout)
    assert dbl.returncode == 0 and jd["passed"] and jd["float_adequate"] is None
