"""The bumpless start: ``<name>_init_bumpless`` of the generated C, the ctypes handle's
``init_bumpless`` and ``[simulation].start`` (docs/c-api.md, docs/simulation.md).

References are worked out by hand from the plants' equations (the boost converter's
UDE form, the filter's steady state of eq. 38, TDC's previous input), or checked
against the controller's own map: the state after one ``update`` with the same
measurement, reference and input is the state it started from (a steady state), a
property the compiled C shows or not whatever code produced the state.
"""
from __future__ import annotations

import shutil
import warnings
from dataclasses import replace

import numpy as np
import pytest

from ude_design.codegen.clib import load_controller
from ude_design.codegen.export import generate_library, write_library
from ude_design.design.spec import DesignSpec, design
from ude_design.errors import DesignError, SimulationError
from ude_design.model.analysis import analyze
from ude_design.model.plant import make_plant

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None,
                                reason="host C compiler missing")

CLAMPED = 32

BOOST = """
name = "boost"
description = "Boost converter (averaged), inductor current iL, duty d"
[plant]
states  = ["iL", "vC"]
inputs  = ["d"]
outputs = ["iL"]
operating_point = { iL = 2.0, vC = 24.0 }
operating_input = { d = 0.5 }
[plant.dynamics]
iL = "(Vin - (1 - d)*vC)/L"
vC = "((1 - d)*iL - vC/R)/C"
[plant.nominal]
Vin = 12.0
L = 1e-4
C = 1e-4
R = 24.0
[design]
structure = "observer_iol_udem"
outer = { settling_time = 1e-3, damping = 0.9 }
sample_time = 1e-5
[simulation]
plant = "nominal"
duration = 1.5e-3
initial_state = { iL = 2.0, vC = 24.0 }
reference = "2.0"
"""

# The boost's UDE form by hand, at (iL, vC, d) = (2 A, 24 V, 0.5), an equilibrium of the
# nominal model (Vin = (1 - d) vC = 12 V; (1 - d) iL = vC/R = 1 A):
#   iL' = (Vin - vC)/L + (vC/L) d, so b0 = vC0/L = 2.4e5 A/s;
#   a_bar = d iL'/d iL with the internal coordinate held: the one with L_g eta = 0 is the
#   stored energy eta = (L iL^2 + C vC^2)/2, along which d vC/d iL = -L iL/(C vC), so
#   a_bar = (1 - d0)/L * L iL0/(C vC0) = 0.5 * 2/(1e-4 * 24) = 416.666... 1/s.
B0_BOOST = 24.0 / 1e-4
ABAR_BOOST = 0.5 * 2.0 / (1e-4 * 24.0)


def _boost(tmp_path):
    from ude_design.pipeline import load_design
    path = tmp_path / "boost.toml"
    path.write_text(BOOST)
    pf, d, _ = load_design(str(path))
    return pf, d


def test_boost_form_by_hand(tmp_path):
    _, d = _boost(tmp_path)
    assert d.analysis.ude_form.b0[0][0] == pytest.approx(B0_BOOST, rel=1e-12)
    assert d.analysis.ude_form.a_bar[0][0] == pytest.approx(ABAR_BOOST, rel=1e-9)


def test_boost_bumpless_start_holds_the_equilibrium(tmp_path):
    """Nominal plant at (x0, u0), setpoint held: u stays at u0 and iL on its setpoint."""
    from ude_design.sim.scenario import scenario_from_table
    from ude_design.sim.simulate import simulate
    pf, d = _boost(tmp_path)
    sc = scenario_from_table(pf.simulation, pf.plant)
    assert sc.start == "bumpless"                       # the default
    r = simulate(d, sc)
    u0 = 0.5
    assert np.max(np.abs(r.u[:100, 0] - u0)) <= 1e-6 * abs(u0)
    assert np.max(np.abs(r.y[:100, 0] - 2.0)) <= 1e-6
    # d_hat is the value that makes u = u0: v - a_bar y_hat - b0 u0 with v = 0
    assert r.d_hat[0, 0] == pytest.approx(-ABAR_BOOST * 2.0 - B0_BOOST * u0, rel=1e-9)


def test_boost_cold_start_bumps(tmp_path):
    """The same plant from init (d_hat(0) = 0): the first u by hand is
    (v - a_bar y_hat - 0)/b0 = -416.67 * 2/2.4e5 = -0.0034722 (v = 0: r = y_hat = 2 A,
    r' = 0), not 0.5, and iL swings far from its setpoint."""
    from ude_design.sim.scenario import scenario_from_table
    from ude_design.sim.simulate import simulate
    pf, d = _boost(tmp_path)
    sc = replace(scenario_from_table(pf.simulation, pf.plant), start="cold")
    r = simulate(d, sc)
    assert r.u[0, 0] == pytest.approx(-ABAR_BOOST * 2.0 / B0_BOOST, rel=1e-9)
    assert abs(r.u[0, 0] - 0.5) > 0.5
    assert np.max(np.abs(r.y[:100, 0] - 2.0)) > 1.0     # more than half the setpoint


def test_boost_c_first_u_by_hand(tmp_path):
    """The compiled library alone: init_bumpless then step with the reference at rest on
    the measurement (r = 2 A, r' = 0) gives u = u_applied; init gives -0.0034722."""
    _, d = _boost(tmp_path)
    lib = tmp_path / "lib"
    write_library(generate_library(d, "double"), lib)
    ctl = load_controller(lib)
    ref = [2.0, 0.0]
    assert ctl.init_bumpless([2.0], [0.5]) == 0
    rc, u, dh = ctl.step([2.0], ref)
    assert rc == 0 and u[0] == pytest.approx(0.5, rel=1e-12)
    assert dh[0] == pytest.approx(-ABAR_BOOST * 2.0 - B0_BOOST * 0.5, rel=1e-12)
    assert ctl.init([2.0]) == 0
    rc, u, _ = ctl.step([2.0], ref)
    assert u[0] == pytest.approx(-ABAR_BOOST * 2.0 / B0_BOOST, rel=1e-12)


# ------------------------------------------------------------------ other plants
def spring():
    # mass-spring-damper with a hardening spring (relative degree 2); F0 = k x0 + k3 x0^3
    return make_plant("spring", states=["x", "v"], inputs=["F"], outputs=["x"],
                      dynamics={"x": "v", "v": "(-k*x - k3*x**3 - c*v + F)/M"},
                      nominal={"M": 2.0, "k": 50.0, "k3": 200.0, "c": 1.0},
                      operating_point={"x": 0.1, "v": 0.0}, operating_input={"F": 5.2})


def carts():
    # two carts, a spring between: relative degrees (2, 2), MIMO
    return make_plant("carts", states=["p1", "v1", "p2", "v2"], inputs=["f1", "f2"],
                      outputs=["p1", "p2"],
                      dynamics={"p1": "v1", "v1": "f1 - p1 + 0.5*(p2 - p1) - 0.2*v1",
                                "p2": "v2", "v2": "f2 - 2*p2 - 0.5*(p2 - p1) - 0.1*v2"})


def _design(plant, structure, T=0.004, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return design(analyze(plant), DesignSpec(structure=structure, sample_time=T, **kw))


def _lib(d, tmp_path, precision="double"):
    lib = tmp_path / f"lib_{precision}"
    write_library(generate_library(d, precision), lib)
    return load_controller(lib)


def _rest_reference(d, y):
    """r_i = y_i, derivatives 0 (the setpoint filter's ref_init at y)."""
    out = []
    for yi, lam in zip(y, d.analysis.relative_degree):
        out += [yi] + [0.0] * lam
    return np.array(out)


SPRING = {"outer": {"poles": [-8.0, -10.0]}}
VARIANTS = [
    ("observer_iol_udem", {"observer": {"poles": [-60.0, -60.0]}, "ude": {"tau": 0.02, "order": 2}}),
    ("observer_iol_udem", {"observer": {"poles": [-60.0, -60.0]},
                           "ude": {"tau": 0.02, "realisation": "paper"}}),
    ("observer_iol_eso", {"observer": {"bandwidth": 80.0}}),
    ("iol_udem", {"ude": {"tau": 0.02, "order": 3}}),
    ("iol_udem", {"ude": {"tau": 0.02, "order": 2, "realisation": "paper"}}),
    ("iol_ude", {"ude": {"tau": 0.02, "order": 2}}),
]
METHODS = [("euler", None), ("tustin", None), ("zoh", None), ("rk4", None),
           ("exact", "current"), ("exact", "predictive")]


@pytest.mark.parametrize("method,form", METHODS, ids=[f"{m}-{f}" for m, f in METHODS])
@pytest.mark.parametrize("variant", range(len(VARIANTS)), ids=[v[0] for v in VARIANTS])
def test_first_u_is_u_applied_and_the_state_is_steady(tmp_path, variant, method, form):
    """Every structure with a state, both realisations, every discretisation and both
    observer forms: at the spring's equilibrium, the first u is u_applied and one update
    with u_applied leaves the state where it was (its steady state); u_applied is not
    the equilibrium force, so d_hat must absorb the difference."""
    structure, table = VARIANTS[variant]
    if form is not None and not structure.startswith("observer"):
        form = None
    kw = {"observer_form": form} if form else {}
    d = _design(spring(), structure, discretization=method, **SPRING, **table, **kw)
    ctl = _lib(d, tmp_path)
    x0 = 0.1
    meas = [x0] if structure.startswith("observer") else [x0, 0.0]
    ua = 7.0                                             # 5.2 N holds the spring at rest
    assert ctl.init_bumpless(meas, [ua]) == 0
    s0 = ctl.x.copy()
    ref = _rest_reference(d, [x0])
    rc, u, dh = ctl.output(meas, ref)
    assert rc == 0 and u[0] == pytest.approx(ua, rel=1e-12, abs=1e-12)
    assert ctl.update(meas, ref, [ua]) == 0
    scale = max(1.0, float(np.max(np.abs(s0))))
    assert np.max(np.abs(ctl.x - s0)) <= 1e-9 * scale, (ctl.x, s0)
    # u_last is the input the controller takes over from
    assert ctl.state.u_last[0] == ua


def test_order_two_filter_states_by_hand(tmp_path):
    """iol_udem with a second-order filter (eq. 38): xi = y^(lam-1) (z_1 = 0), z_2 =
    tau^2 d_hat, and d_hat = v - a_bar ybar - b0 u_applied with v = -m_2 x' (r' = 0)."""
    tau = 0.02
    # the states by hand (xi, z_2) are those of the emulated filter: pinned to Euler
    d = _design(spring(), "iol_udem", discretization="euler", **SPRING,
                ude={"tau": tau, "order": 2})
    ctl = _lib(d, tmp_path)
    x, v, ua = 0.1, 0.3, 6.0
    assert ctl.init_bumpless([x, v], [ua]) == 0
    a1, a2 = d.analysis.ude_form.a_bar[0]
    b0 = d.analysis.ude_form.b0[0][0]
    m1, m2 = (float(g) for g in d.m[0])
    vv = m1 * (x - x) + m2 * (0.0 - v)                  # eq. 6 at r = x, r' = 0
    d_want = vv - a1 * x - a2 * v - b0 * ua
    xi, z2 = ctl.x
    assert xi == pytest.approx(v, rel=1e-12)             # z_1 = ybar_lam - xi = 0
    assert z2 == pytest.approx(tau ** 2 * d_want, rel=1e-9)
    rc, u, dh = ctl.output([x, v], _rest_reference(d, [x]))
    assert dh[0] == pytest.approx(d_want, rel=1e-9)
    assert u[0] == pytest.approx(ua, rel=1e-12)


def test_tdc_previous_input_by_hand(tmp_path):
    """iol_tdc: the previous sample's derivatives are the measurement, the previous
    (b0 u) is b0 u_applied (at rest)."""
    d = _design(spring(), "iol_tdc", **SPRING)
    ctl = _lib(d, tmp_path)
    b0 = d.analysis.ude_form.b0[0][0]
    assert b0 == pytest.approx(0.5)                      # 1/M
    assert ctl.init_bumpless([0.1, 0.0], [6.0]) == 0
    assert ctl.x == pytest.approx([0.1, 0.0, 0.5 * 6.0], rel=1e-12)
    rc, u, _ = ctl.step([0.1, 0.0], _rest_reference(d, [0.1]))
    assert rc == 0 and u[0] == pytest.approx(6.0, rel=1e-12)


@pytest.mark.parametrize("structure", ["observer_iol_udem", "iol_ude"])
def test_mimo_first_u_and_steady_state(tmp_path, structure):
    d = _design(carts(), structure, T=0.002)
    ctl = _lib(d, tmp_path)
    p1, p2 = 0.2, -0.1
    meas = [p1, p2] if structure.startswith("observer") else [p1, 0.0, p2, 0.0]
    ua = np.array([0.3, -0.7])
    assert ctl.init_bumpless(meas, ua) == 0
    s0 = ctl.x.copy()
    ref = _rest_reference(d, [p1, p2])
    rc, u, dh = ctl.step(meas, ref)
    assert rc == 0 and u == pytest.approx(ua, rel=1e-12)
    # MIMO alike: d_hat = v - a_bar ybar - B0 u_applied, v = 0 at rest on r = y
    if structure == "observer_iol_udem":
        B0 = np.array(d.analysis.ude_form.b0)
        a = d.analysis.ude_form.a_bar
        want = [-(a[i][0] * y) - (B0 @ ua)[i] for i, y in enumerate((p1, p2))]
        assert dh == pytest.approx(want, rel=1e-9)
    assert np.max(np.abs(ctl.x - s0)) <= 1e-9 * max(1.0, float(np.max(np.abs(s0))))


def test_clamped_u_applied(tmp_path):
    """u_applied beyond the saturation limits starts at the limit, and says so."""
    d = _design(spring(), "observer_iol_udem", **SPRING, saturation={"min": -6.0, "max": 6.0})
    for precision in ("double", "float"):
        ctl = _lib(d, tmp_path, precision)
        assert ctl.init_bumpless([0.1], [9.0]) == CLAMPED
        assert float(ctl.state.u_last[0]) == 6.0
        rc, u, _ = ctl.step([0.1], _rest_reference(d, [0.1]))
        assert rc == 0 and float(u[0]) == pytest.approx(6.0, rel=1e-6)
        assert ctl.init_bumpless([0.1], [-7.5]) == CLAMPED
        assert float(ctl.state.u_last[0]) == -6.0
        assert ctl.init_bumpless([0.1], [5.9]) == 0
        # bad inputs leave the state untouched
        before = ctl.x.copy()
        assert ctl.init_bumpless([float("nan")], [1.0]) == 1            # ERR_MEAS
        assert ctl.init_bumpless([0.1], [float("inf")]) == 4            # ERR_NUMERIC
        assert np.array_equal(ctl.x, before)


def test_iol_refuses(tmp_path):
    from ude_design.design.bumpless import bumpless_start
    d = _design(carts(), "iol", T=0.002)
    with pytest.raises(DesignError, match="no controller state"):
        bumpless_start(d)
    lib = generate_library(d, "double")
    assert "#define CARTS_HAS_INIT_BUMPLESS 0" in lib.header
    assert "carts_init_bumpless(" not in lib.source
    assert lib.manifest["init_bumpless"] is False
    ctl = _lib(d, tmp_path)
    with pytest.raises(SimulationError, match="iol has no controller state"):
        ctl.init_bumpless([0.0] * 4, [0.0, 0.0])


def test_start_setting_is_validated(tmp_path):
    from ude_design.sim.scenario import cases_from_table, scenario_from_table
    pf, _ = _boost(tmp_path)
    with pytest.raises(SimulationError, match=r"\[simulation\]\.start must be one of bumpless, cold"):
        scenario_from_table({"start": "warm"}, pf.plant)
    cases = cases_from_table({"start": "cold", "cases": [{"name": "a"}, {"name": "b",
                                                                          "start": "bumpless"}]},
                             pf.plant)
    assert [c.start for c in cases] == ["cold", "bumpless"]
    with pytest.raises(SimulationError, match="case 'b'.*start must be"):
        cases_from_table({"cases": [{"name": "b", "start": 1}]}, pf.plant)


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None or shutil.which("arm-none-eabi-nm") is None,
                    reason="ARM toolchain missing")
def test_size_of_init_bumpless_apart(tmp_path):
    """The size report counts init_bumpless apart; its number is the function's symbol
    size that arm-none-eabi-nm reads from the same object (a second reader)."""
    import subprocess
    from pathlib import Path
    from ude_design.target.cross import size_report
    lib = Path(__file__).resolve().parents[1] / "generated" / "wing_rock" / "float"
    r = size_report(lib, "wing_rock", tmp_path)
    nm = subprocess.run(["arm-none-eabi-nm", "-S", str(tmp_path / "wing_rock.size.o")],
                        capture_output=True, text=True, check=True).stdout
    sizes = {f[3]: int(f[1], 16) for f in (ln.split() for ln in nm.splitlines()) if len(f) == 4}
    assert r.bumpless_text_bytes == sizes["wing_rock_init_bumpless"] > 0
    assert r.bumpless_stack_bytes is not None
    # init + step are what they were without it: the size image does not reach it
    image = subprocess.run(["arm-none-eabi-nm", str(r.image_elf)], capture_output=True,
                           text=True, check=True).stdout
    assert "wing_rock_init_bumpless" not in image


def test_verify_start(tmp_path):
    """[verify].start: validated, defaulting to [simulation]'s; the closed loop's two
    runs (the C and the reference controller, each with its own bumpless start) begin
    at u0 on the boost at its equilibrium, and agree."""
    from ude_design.errors import VerificationError
    from ude_design.model.plantfile import load_plant_file
    from ude_design.codegen.reference import ReferenceController
    from ude_design.sim.plantsim import PlantModel
    from ude_design.verify.host import VerifySettings, _closed_loop_runs
    pf, d = _boost(tmp_path)
    with pytest.raises(VerificationError, match=r"\[verify\]\.start must be one of bumpless, cold"):
        VerifySettings.from_table({"start": "hot"}, pf.plant)
    assert VerifySettings.from_plant_file(pf).start == "bumpless"
    cold_file = tmp_path / "boost_cold.toml"
    cold_file.write_text(BOOST.replace('plant = "nominal"', 'plant = "nominal"\nstart = "cold"'))
    assert VerifySettings.from_plant_file(load_plant_file(str(cold_file))).start == "cold"
    ctl = _lib(d, tmp_path)
    x0 = np.array([2.0, 24.0])
    r = np.array([2.0, 0.0])
    runs, diverged = _closed_loop_runs(d, ctl, PlantModel(d, "nominal"), ReferenceController(d),
                                       x0, r, 50, 4, "bumpless")
    (Uc, Yc, _), (Ur, Yr, _) = runs
    assert not diverged
    assert np.max(np.abs(Uc - 0.5)) <= 1e-6 * 0.5 and np.max(np.abs(Ur - 0.5)) <= 1e-6 * 0.5
    runs, _ = _closed_loop_runs(d, ctl, PlantModel(d, "nominal"), ReferenceController(d),
                                x0, r, 50, 4, "cold")
    assert runs[0][0][0, 0] == pytest.approx(-ABAR_BOOST * 2.0 / B0_BOOST, rel=1e-9)
    assert runs[1][0][0, 0] == pytest.approx(-ABAR_BOOST * 2.0 / B0_BOOST, rel=1e-9)


@pytest.mark.parametrize("start", ["bumpless", "cold"])
def test_campaign_follows_the_start(tmp_path, start):
    """The robustness campaign's batched harness starts as [simulation].start says: at
    the boost's nominal load its sample is the one-sample simulation of the same start
    (peak |u|, rms error), and the bumpless one holds u at 0.5."""
    from ude_design.sim.robustness.campaign import prepare_campaign
    from ude_design.sim.robustness.context import sim_outcomes
    text = BOOST.replace('plant = "nominal"', f'plant = "true"\nstart = "{start}"')
    text += '\n[robustness]\nsamples = 2\n[robustness.parameters]\nR = { min = 20.0, max = 28.0 }\n'
    p = tmp_path / "boost_campaign.toml"
    p.write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        camp = prepare_campaign(str(p))
    ctx = camp.base
    out = sim_outcomes(ctx.simulate(np.array([0]), {"R": np.array([24.0])}), ctx.sa, 1)
    from ude_design.sim.scenario import scenario_from_table
    from ude_design.sim.simulate import simulate
    res = simulate(ctx.design, scenario_from_table(camp.pf.simulation, camp.pf.plant))
    assert out["peak_u"][0] == pytest.approx(float(np.max(np.abs(res.u))), rel=1e-9)
    err = res.ref[:, 0] - res.y[:, 0]
    assert out["rms"][0] == pytest.approx(float(np.sqrt(np.mean(err ** 2))), rel=1e-9, abs=1e-12)
    if start == "bumpless":
        assert out["peak_u"][0] == pytest.approx(0.5, rel=1e-6)
        assert out["rms"][0] <= 1e-6
    else:
        assert out["rms"][0] > 0.1


def test_boost_cold_start_fails_the_transient_checks(tmp_path):
    """With iL's scale 0.5 A ([plant.scales]; the setpoint is held, so no travel), the
    cold start's swing away from the held setpoint is far beyond undershoot_percent =
    25 % of it, while the bumpless start passes every check of [simulation.checks]."""
    from ude_design.pipeline import load_design
    from ude_design.sim.checks import Checks, case_checks
    from ude_design.sim.scenario import scenario_from_table
    from ude_design.sim.simulate import simulate
    path = tmp_path / "boost_scaled.toml"
    path.write_text(BOOST.replace("[plant.dynamics]",
                                  "[plant.scales]\niL = 0.5\nvC = 5.0\n[plant.dynamics]"))
    pf, d, _ = load_design(str(path))
    sc = scenario_from_table(pf.simulation, pf.plant)
    for start in ("cold", "bumpless"):
        r = simulate(d, replace(sc, start=start))
        res = case_checks(r, d, "main", Checks(), floors=(0.5,))
        swing = float(np.max(np.abs(r.y[:r.completed, 0] - 2.0)))      # the swing, read off
        under = [c for c in res if c.check == "undershoot" and c.signal == "iL"]
        assert len(under) == 1
        if start == "cold":
            assert swing > 1.0 and not under[0].passed
            assert under[0].value == pytest.approx(100 * swing / 0.5, rel=1e-6)
        else:
            assert swing <= 1e-6 and all(c.passed for c in res), [c.reason for c in res]
