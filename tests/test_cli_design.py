"""``ude-design design PLANT``: JSON and text output, overrides, errors.

Expected numbers are the hand derivations of test_gains/test_design (paper
sections 7 and 8.2); eigenvalues are checked against closed-form polynomials.
"""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from ude_design.cli import main

C2, C3 = -26.7, 0.765
OUTER_WR = [1.0, 4.0, 6.25]
METHODS = {"euler", "tustin", "zoh", "rk4"}

# x2' = -x1 + 2 u: a_bar = (-1, 0), b0 = 2
DBL = textwrap.dedent("""
        name = "dbl"
        [plant]
        states = ["x1", "x2"]
        inputs = ["u"]
        outputs = ["x1"]
        [plant.dynamics]
        x1 = "x2"
        x2 = "-x1 + 2*u"
""")


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def run_json(capsys, *argv):
    code, out, err = run(capsys, "design", *argv, "--json")
    body = json.loads(out)
    # design judges: exit 1 on a FAIL linear verdict (docs/errors.md, "Exit codes")
    assert code == (1 if body["linear_verdict"]["verdict"] == "FAIL" else 0), err
    return body


def assert_spectrum(pairs, coeffs, tol=1e-7):
    eigs = np.array([complex(re, im) for re, im in pairs])
    coeffs = np.asarray(coeffs, float) / coeffs[0]
    assert len(eigs) == len(coeffs) - 1
    R = max(1.0, float(np.max(np.abs(np.roots(coeffs)))))
    got = np.real(np.poly(eigs / R))
    assert np.max(np.abs(got - coeffs / R ** np.arange(len(coeffs)))) < tol


@pytest.fixture(scope="module")
def wr_json():
    import io
    from contextlib import redirect_stdout
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(["design", "wing-rock", "--json"]) == 0
    return json.loads(buf.getvalue())


def test_json_keys(wr_json):
    out = wr_json
    for key in ("gains", "eigenvalues", "stable", "placement", "max_stable_sample_time",
                "recommended_sample_time", "margins", "warnings"):
        assert key in out
    assert {"m", "L", "tau", "b0", "a_bar"} <= set(out["gains"])
    sets = {"paper_eq36", "implemented", "implemented_nominal_plant", "implemented_true_plant",
            "discrete", "discrete_nominal_plant", "discrete_true_plant"}
    assert set(out["eigenvalues"]) == sets
    for pairs in out["eigenvalues"].values():
        assert pairs and all(isinstance(p, list) and len(p) == 2 for p in pairs)
        assert all(isinstance(v, float) for p in pairs for v in p)
    assert set(out["stable"]) == sets and all(isinstance(v, bool) for v in out["stable"].values())
    assert set(out["max_stable_sample_time"]) == METHODS
    assert {"gain_db", "phase_deg", "delay_s", "peak_sensitivity", "noise_gain"} <= set(out["margins"])
    assert set(out["placement"]) == {"controller", "observer"}
    assert set(out["placement"]["observer"]) == {"requested", "achieved"}
    assert isinstance(out["warnings"], list)


def test_json_values_wing_rock(wr_json):
    out = wr_json
    g = out["gains"]
    assert g["m"] == [[6.25, 4.0]]
    assert g["L"] == [[pytest.approx(200.765), pytest.approx(10126.885225)]]
    assert g["tau"] == [0.01] and g["b0"] == [[0.75]] and g["a_bar"] == [[C2, C3]]
    ev = out["eigenvalues"]
    assert_spectrum(ev["paper_eq36"], np.polymul(np.polymul(OUTER_WR, [1, 200, 1e4]), [1, 100]))
    assert_spectrum(ev["implemented"], np.polymul(OUTER_WR, [1, 200, 1e4, 10126.885225 / 0.01]))
    assert all(abs(complex(*z)) < 1 for z in ev["discrete"])
    assert out["stable"] == {k: True for k in out["stable"]}
    assert out["recommended_sample_time"] == 0.001
    assert all(1e-4 < v < 0.1 for v in out["max_stable_sample_time"].values())
    req = out["placement"]["observer"]["requested"]
    assert req == [[[-100.0, 0.0], [-100.0, 0.0]]]
    assert out["warnings"] == []
    m = out["margins"]
    assert m["gain_db"] > 0 and 0 < m["phase_deg"] < 90 and m["delay_s"] > 0
    assert m["peak_sensitivity"] >= 1 and m["noise_gain"] > 0
    assert out["sample_time"] == 0.001 and out["discretization"] == "euler"
    # the headline margins are the sampled loop's, the continuous ones beside them
    assert m["loop"] == "sampled" and m["method"] == "euler" and m["defined"] is True
    assert m["computation_delay"] == 0 and m["sample_time"] == 0.001
    mc = out["margins_continuous"]
    assert mc["loop"] == "continuous" and mc["gain_db"] > m["gain_db"]


def test_unstable_loop_has_no_margins(capsys):
    """Wing-rock with the observer at -50 (Fig. 5): s^3 + 100 s^2 + 2500 s + 255038.5 fails
    Routh-Hurwitz (100 * 2500 < 255038.5), so the loop is unstable, continuous and sampled:
    no margins, "unstable: margins are not defined", in the text and in --json."""
    assert 100 * 2500 < 255038.5
    out = run_json(capsys, "wing-rock", "--observer-poles=-50,-50")
    assert out["stable"]["implemented_nominal_plant"] is False
    assert out["stable"]["discrete_nominal_plant"] is False
    for key in ("margins", "margins_continuous"):
        m = out[key]
        assert m["defined"] is False and m["reason"] == "unstable: margins are not defined"
        assert not {"gain_db", "phase_deg", "delay_s", "peak_sensitivity", "noise_gain"} & set(m)
    code, text, _ = run(capsys, "design", "wing-rock", "--observer-poles=-50,-50")
    line = [ln for ln in text.splitlines() if ln.startswith("margins at the plant input")][0]
    assert line.endswith(": unstable: margins are not defined")
    assert "beside them, the continuous loop's: unstable: margins are not defined" in text
    assert " dB" not in line


def test_observer_poles_override(capsys):
    out = run_json(capsys, "wing-rock", "--observer-poles=-50,-50")
    # double pole at -50: b1 = 100 + c3, b2 = 2500 + c2 + c3 b1
    b1 = 100 + C3
    b2 = 2500 + C2 + C3 * b1
    assert out["gains"]["L"] == [[pytest.approx(b1), pytest.approx(b2)]]
    assert out["gains"]["tau"] == [0.01]
    # s^3 + 100 s^2 + 2500 s + b2/tau: 100*2500 < b2/tau, unstable (Routh)
    assert_spectrum(out["eigenvalues"]["implemented"], np.polymul(OUTER_WR, [1, 100, 2500, b2 / 0.01]))
    assert out["stable"]["implemented"] is False and out["stable"]["paper_eq36"] is True
    assert any("section 5" in w for w in out["warnings"])
    assert "implemented, nominal plant is unstable" in out["warnings"]
    assert out["recommended_sample_time"] is None


def test_other_overrides(capsys):
    out = run_json(capsys, "wing-rock", "--outer-poles=-2+1.5j,-2-1.5j", "--tau=0.005",
                   "--sample-time=0.0005", "--discretization=tustin")
    # (s + 2)^2 + 1.5^2 = s^2 + 4 s + 6.25
    assert out["gains"]["m"] == [[6.25, 4.0]]
    assert out["gains"]["tau"] == [0.005]
    assert out["sample_time"] == 0.0005 and out["discretization"] == "tustin"
    assert sorted(map(tuple, out["placement"]["controller"]["requested"][0])) == [(-2.0, -1.5), (-2.0, 1.5)]
    # eq. 37 with the new tau: the filter pole at -200
    assert_spectrum(out["eigenvalues"]["paper_eq36"],
                    np.polymul(np.polymul(OUTER_WR, [1, 200, 1e4]), [1, 200]))


def test_srv02_json(capsys):
    out = run_json(capsys, "srv02")
    b0 = 0.9 * 0.69 * 0.00767 * 70.0 / (0.0021 * 2.6)
    assert out["gains"]["m"] == [[400.0, 40.0]] and out["gains"]["L"] == [[200.0, 10000.0]]
    assert out["gains"]["b0"] == [[pytest.approx(b0)]] and out["gains"]["a_bar"] == [[0.0, 0.0]]
    assert_spectrum(out["eigenvalues"]["implemented"], np.polymul([1, 40, 400], [1, 200, 1e4, 1e6]))
    assert out["warnings"] == []       # observer exactly at the filter's bandwidth


def test_text_output(capsys):
    code, out, err = run(capsys, "design", "wing-rock")
    assert code == 0
    assert out.startswith("design of wing_rock: observer_iol_udem")
    for text in ("eq. 37 (paper)", "implemented, d exogenous", "implemented, nominal plant",
                 "implemented, true plant (frozen at t = 0)", "linear verdict: WARN",
                 "largest stable sample time", "recommended sample time: 0.001 s",
                 "margins at the plant input", "extended-state observer", "L = [[200.765, 10126.885225]]"):
        assert text in out
    assert "UNSTABLE" not in out


# ---------------------------------------------------------------------- errors
@pytest.mark.slow
def test_bad_pole_list_exits_2_without_traceback():
    proc = subprocess.run([sys.executable, "-m", "ude_design.cli", "design", "wing-rock",
                           "--observer-poles=-50,abc"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert "--observer-poles" in lines[0] and "'abc'" in lines[0]
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("argv, match", [
    (["--observer-poles=-50,abc"], "'abc' is not a number"),
    (["--observer-poles=-50"], "needs 2 poles"),
    (["--observer-poles=-50+5j,-50"], "conjugate"),
    (["--outer-poles=-1,-2,-3"], "needs 2 poles"),
    (["--discretization=bilinear"], "--discretization must be one of euler, tustin, zoh, rk4, exact, got 'bilinear'"),
    (["--structure=pid"], "--structure must be one of iol, iol_ude, "),
    (["--tau=-0.01"], "--tau must be a positive number"),
    (["--tau=abc"], "--tau: 'abc' is not a number"),
    (["--sample-time=0"], "--sample-time must be a positive number"),
    (["--sample-time=inf"], "--sample-time must be a positive number"),
])
def test_errors_exit_2_with_one_line(capsys, argv, match):
    code, out, err = run(capsys, "design", "wing-rock", *argv)
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and match in lines[0]


def test_unknown_design_key_in_plant_file(tmp_path, capsys):
    path = tmp_path / "dbl.toml"
    path.write_text(DBL + textwrap.dedent("""
        [design]
        structure = "observer_iol_udem"
        observer_poles = [-10, -10]
    """))
    code, out, err = run(capsys, "design", str(path))
    assert code == 2 and out == ""
    assert err.startswith("error: ") and "observer_poles" in err and len(err.strip().splitlines()) == 1


def test_plant_file_design_table(tmp_path, capsys):
    # x2' = -x1 + 2 u: a_bar = (-1, 0), b0 = 2; outer (s + 4)^2 -> m = (16, 8);
    # observer (s + 40)^2 -> L = (80, 1600 - 1): the continuous design's gains, so the
    # emulated design (euler) is stated (the default, exact, places them at exp(p T))
    path = tmp_path / "dbl.toml"
    path.write_text(DBL + textwrap.dedent("""
        [design]
        discretization = "euler"
        outer = { poles = [-4.0, -4.0] }
        observer = { poles = [-40.0, -40.0] }
        ude = { tau = 0.025 }
        sample_time = 0.002
    """))
    out = run_json(capsys, str(path))
    assert out["gains"]["m"] == [[16.0, 8.0]] and out["gains"]["L"] == [[80.0, 1599.0]]
    assert out["gains"]["b0"] == [[2.0]] and out["gains"]["a_bar"] == [[-1.0, 0.0]]
    assert out["sample_time"] == 0.002
    assert_spectrum(out["eigenvalues"]["implemented"],
                    np.polymul([1, 8, 16], [1, 80, 1600, 1599 / 0.025]))
    assert out["warnings"] == []       # 40 rad/s = 1/tau


def test_missing_plant_exits_2(capsys):
    code, out, err = run(capsys, "design", "no-such-plant")
    assert code == 2 and err.startswith("error: ") and "no-such-plant" in err


# two outputs of relative degrees 2 and 1: p'' = u1 + 0.3 u2 - p, w' = u2 - w
MIXED = textwrap.dedent("""
        name = "mixed"
        [plant]
        states = ["p", "v", "w"]
        inputs = ["u1", "u2"]
        outputs = ["p", "w"]
        [plant.dynamics]
        p = "v"
        v = "u1 + 0.3*u2 - p"
        w = "u2 - w"
""")


def test_per_output_pole_lists_for_mixed_relative_degrees(tmp_path, capsys):
    path = tmp_path / "mixed.toml"
    path.write_text(MIXED)
    # the continuous design's gains by hand: the emulated design (euler) is asked for
    out = run_json(capsys, str(path), "--discretization", "euler", "--outer-poles=-1,-2;-5",
                   "--implemented-poles=-40,-40,-40;-60,-60")
    # (s + 1)(s + 2) = s^2 + 3 s + 2 and s + 5: m = (m_1, m_2) per output
    assert out["gains"]["m"] == [[2.0, 3.0], [5.0]]
    # the implemented estimator per output: (s + 40)^3 = s^3 + 120 s^2 + 4800 s + 64000
    # and (s + 60)^2; a_bar = (-1, 0) and (-1): the eq. 36 family of the UDE form
    poles = out["placement"]["observer"]["requested"]
    assert sorted(p[0] for p in poles[0]) == [-40.0] * 3 and sorted(p[0] for p in poles[1]) == [-60.0] * 2
    lam = out["eigenvalues"]["implemented"]
    assert_spectrum(lam, np.polymul(np.polymul([1, 3, 2], [1, 5]),
                                    np.polymul(np.poly([-40] * 3), np.poly([-60] * 2))), tol=1e-6)


@pytest.mark.parametrize("argv, fragments", [
    (["--outer-poles=-1,-2"], ["[design].outer[1].poles needs 1 poles", "set by --outer-poles",
                               "one per output separated by ';'"]),
    (["--outer-poles=-1,-2;-5;-3"], ["lists 3 tables; the plant has 2 outputs",
                                     "set by --outer-poles"]),
    (["--outer-poles=-1,x;-5"], ["--outer-poles[0]: 'x' is not a number"]),
    (["--implemented-poles=-40,-40,-40"], ["implemented_poles needs 2 poles",
                                           "set by --implemented-poles"]),
])
def test_pole_lists_that_do_not_fit_name_the_option(tmp_path, capsys, argv, fragments):
    path = tmp_path / "mixed.toml"
    path.write_text(MIXED)
    code, out, err = run(capsys, "design", str(path), *argv)
    assert code == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    for f in fragments:
        assert f in lines[0], lines[0]


def test_a_case_override_is_named_as_the_case_not_as_an_option(tmp_path, capsys):
    path = tmp_path / "integ.toml"
    path.write_text(textwrap.dedent("""
        name = "integ"
        [plant]
        states = ["x"]
        inputs = ["u"]
        outputs = ["x"]
        [plant.dynamics]
        x = "u"
        [simulation]
        duration = 1.0
        reference = 1.0
        [[simulation.cases]]
        name = "slow"
        outer_poles = [-2.0]
        [[simulation.cases]]
        name = "fast"
        outer_poles = [5.0]
    """))
    code, out, err = run(capsys, "report", str(path), "-o", str(tmp_path / "rep"))
    assert code == 2
    assert "simulating" not in out                 # refused before the first case ran
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "unstable pole" in lines[0]
    assert "(set by [[simulation.cases]] 'fast' outer_poles)" in lines[0] and "--outer-poles" not in lines[0]
    assert not (tmp_path / "rep").exists()


def test_an_option_value_that_starts_with_a_dash(capsys):
    # --outer-poles -1,-4 is --outer-poles=-1,-4 (argparse alone reads "-1,-4" as an
    # unknown option); wing-rock's outer gains are then those of (s + 1)(s + 4)
    code, out, err = run(capsys, "design", "wing-rock", "--outer-poles", "-1,-4", "--json")
    assert code == 0, err
    assert json.loads(out)["gains"]["m"] == [[pytest.approx(4.0), pytest.approx(5.0)]]
    # an option in the value's place is still a missing value, in one line
    code, out, err = run(capsys, "design", "wing-rock", "--outer-poles", "--json")
    assert code == 2 and err.count("\n") == 1 and "--outer-poles: expected one argument" in err
    from ude_design.cli import _dash_values, _parser
    p = _parser()
    assert p.parse_args(_dash_values(p, ["target", "wing-rock", "--opt", "-O2"])).opt == "-O2"
