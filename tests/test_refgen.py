"""The generated setpoint filter (``<name>_ref.h/.c``, ude_design.codegen.refgen).

* at the sample instants it equals the continuous solution of its filter,
  worked out here independently: in closed form for repeated real poles
  (the wing rock's default), with scipy's ODE solver from ``numpy.poly`` of the
  poles for complex ones (the DC motor, relative degree 3, order 4) and per
  output of a MIMO plant whose outputs have relative degrees 2 and 1;
* it settles on the setpoint, and a filter at rest there stays exactly at rest;
* faults: non-finite ``y0`` / setpoint, a next state that overflows;
* strict flags on both compilers in both precisions, no double arithmetic in the
  float build, no macro collision with ``<NAME>_REF_<OUTPUT>`` (an output named ``h``);
* ``[design.reference]`` is validated by ``design`` and ``generate`` alike;
* the simulation's ``setpoint_filter`` preset gives what the C filter gives.
"""
from __future__ import annotations

import ctypes
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from ude_design.codegen.export import generate_library, write_library
from ude_design.model.plantfile import load_plant_file
from ude_design.pipeline import design_of
from ude_design.resources import examples_dir
from ude_design.sim.scenario import scenario_from_table
from ude_design.target import cross

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
          "-Wconversion", "-Wshadow"]

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="host gcc missing")

MIMO = """
name = "twin"
description = "two outputs of relative degrees 2 and 1; an output named h"
[plant]
states = ["p", "v", "h"]
inputs = ["u1", "u2"]
outputs = ["p", "h"]
operating_point = { p = 0.0, v = 0.0, h = 0.0 }
[plant.dynamics]
p = "v"
v = "-p - v + u1 + 0.1*h"
h = "-2*h + 0.5*u2"
[design]
outer = [{ poles = [-3.0, -4.0] }, { poles = [-5.0] }]
reference = [{ poles = [[-2.0, 1.0], [-2.0, -1.0], -3.0] }, { bandwidth = 4.0 }]
sample_time = 0.002
"""


def _cli(*args):
    exe = shutil.which("ude-design")
    cmd = [exe] if exe else [sys.executable, "-m", "ude_design.cli"]
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=300,
                          stdin=subprocess.DEVNULL)


class Filter:
    """The generated filter of a design, built as a host shared library, driven by ctypes."""

    def __init__(self, design, precision, tmp):
        lib = tmp / f"{design.name}_{precision}"
        write_library(generate_library(design, precision), lib)
        so = lib / "libref.so"
        subprocess.run(["gcc", *STRICT, "-O2", "-fPIC", "-shared", f"-I{lib}",
                        str(lib / f"{design.name}_ref.c"), "-o", str(so), "-lm"],
                       check=True, capture_output=True)
        self.real = ctypes.c_float if precision == "float" else ctypes.c_double
        self.np = np.float32 if precision == "float" else np.float64
        self.nref = sum(lam + 1 for lam in design.analysis.relative_degree)
        self.ny = design.plant.m
        self.so = ctypes.CDLL(str(so))
        self.name = design.name
        ptr = ctypes.POINTER(self.real)

        class State(ctypes.Structure):
            _fields_ = [("x", self.real * self.nref), ("r_low", self.real * self.ny),
                        ("setpoint_last", self.real * self.ny), ("faults", ctypes.c_ulong)]
        self.state = State()
        self.init_fn = getattr(self.so, f"{self.name}_ref_init")
        self.step_fn = getattr(self.so, f"{self.name}_ref_step")
        self.init_fn.argtypes = [ctypes.c_void_p, ptr]
        self.step_fn.argtypes = [ctypes.c_void_p, ptr, ptr]
        self.lib_dir = lib

    def _arr(self, values):
        return (self.real * len(values))(*[float(v) for v in values])

    def init(self, y0):
        return self.init_fn(ctypes.byref(self.state), self._arr(y0))

    def step(self, setpoint):
        ref = (self.real * self.nref)()
        rc = self.step_fn(ctypes.byref(self.state), self._arr(setpoint), ref)
        return rc, np.array(ref[:], dtype=float)

    def run(self, y0, setpoints):
        assert self.init(y0) == 0
        out = []
        for w in setpoints:
            rc, ref = self.step(w)
            assert rc == 0
            out.append(ref)
        return np.array(out)


@pytest.fixture(scope="module")
def wing_rock():
    return design_of(load_plant_file("wing-rock"))


def _closed_form_repeated(a, n, y0, w, t):
    """r .. r^(n-1) of (a/(s+a))^n from rest at y0 towards w: r = w + (y0 - w) e^{-at} sum_k (at)^k/k!."""
    ts = sp.Symbol("t")
    r = w + (y0 - w) * sp.exp(-a * ts) * sum((a * ts) ** k / sp.factorial(k) for k in range(n))
    rows = []
    for k in range(n):
        f = sp.lambdify(ts, sp.diff(r, ts, k), "numpy")
        rows.append(np.broadcast_to(f(t), t.shape))
    return np.array(rows).T


def _ode_solution(poles, y0, w, t):
    """Continuous filter prod(s - p) r = prod(-p) w, x = (r, r', ...), solved by scipy."""
    c = np.real(np.poly(poles))        # s^n + c1 s^(n-1) + ... + cn
    n = len(poles)

    def rhs(_, x):
        dx = np.empty(n)
        dx[:-1] = x[1:]
        dx[-1] = c[-1] * w - sum(c[n - j] * x[j] for j in range(n))
        return dx
    x0 = np.zeros(n)
    x0[0] = y0
    sol = solve_ivp(rhs, (0.0, t[-1]), x0, t_eval=t, rtol=1e-12, atol=1e-14, method="DOP853")
    return sol.y.T


def test_wing_rock_default_filter_is_the_closed_form(wing_rock, tmp_path):
    # default: all lambda + 1 = 3 poles at -0.8 x |slowest outer pole| = -0.8 x |-2 +- 1.5j| = -2
    T, N, y0, w = 0.001, 8000, 0.2, 0.5
    t = np.arange(N) * T
    exact = _closed_form_repeated(2.0, 3, y0, w, t)
    # float: the state itself is float; over 8000 steps its rounding adds up to ~1e-5
    for precision, tol in (("double", 1e-12), ("float", 3e-5)):
        f = Filter(wing_rock, precision, tmp_path)
        got = f.run([y0], [[w]] * N)
        scale = np.abs(exact).max(axis=0)
        assert np.all(np.abs(got - exact).max(axis=0) <= tol * scale), precision
    # settling: after 15 s (30 / bandwidth) the filter sits on the setpoint
    got = Filter(wing_rock, "double", tmp_path / "s").run([y0], [[w]] * 15000)
    assert abs(got[-1, 0] - w) < 1e-9 * w and np.all(np.abs(got[-1, 1:]) < 1e-9)


def test_dc_motor_complex_poles_match_the_ode(tmp_path):
    poles = [complex(-6, 4), complex(-6, -4), -8.0, -10.0]     # relative degree 3: order 4
    d = design_of(load_plant_file(str(examples_dir() / "dc_motor.toml")))
    d = _with_reference(d, {"poles": [[-6.0, 4.0], [-6.0, -4.0], -8.0, -10.0]})
    T, N, y0, w = d.sample_time, 12000, -0.3, 1.2
    t = np.arange(N) * T
    exact = _ode_solution(poles, y0, w, t)
    got = Filter(d, "double", tmp_path).run([y0], [[w]] * N)
    scale = np.abs(exact).max(axis=0)
    assert np.all(np.abs(got - exact).max(axis=0) <= 1e-9 * scale)
    assert abs(got[-1, 0] - w) < 1e-6


def _with_reference(d, table):
    """The same plant file designed again with [design.reference] = table."""
    from dataclasses import replace

    from ude_design.design.spec import design as design_fn
    return design_fn(d.analysis, replace(d.spec, reference=table))


def test_mimo_outputs_each_follow_their_filter(tmp_path):
    path = tmp_path / "twin.toml"
    path.write_text(MIMO)
    d = design_of(load_plant_file(str(path)))
    assert list(d.analysis.relative_degree) == [2, 1]
    T, N = d.sample_time, 3000
    t = np.arange(N) * T
    y0, w = [0.1, -0.2], [1.0, 0.7]
    got = Filter(d, "double", tmp_path).run(y0, [w] * N)
    p_exact = _ode_solution([complex(-2, 1), complex(-2, -1), -3.0], y0[0], w[0], t)
    h_exact = _closed_form_repeated(4.0, 2, y0[1], w[1], t)
    # ref layout: p at 0..2, h at 3..4 (TWIN_REF_P = 0, TWIN_REF_H = 3)
    assert np.abs(got[:, 0:3] - p_exact).max() <= 1e-9
    assert np.abs(got[:, 3:5] - h_exact).max() <= 1e-9
    header = (f_dir := tmp_path / "twin_double") / "twin.h"
    assert "#define TWIN_REF_H 3" in header.read_text()
    assert "#define TWIN_REFGEN_H" in (f_dir / "twin_ref.h").read_text()


def test_at_rest_on_the_setpoint_stays_exactly(wing_rock, tmp_path):
    for precision in ("float", "double"):
        f = Filter(wing_rock, precision, tmp_path / precision)
        w = float(f.np(0.3141592))
        got = f.run([w], [[w]] * 2000)
        assert np.all(got[:, 0] == w) and np.all(got[:, 1:] == 0.0)


def test_faults(wing_rock, tmp_path):
    f = Filter(wing_rock, "float", tmp_path)
    s = f.state
    assert f.init([math.nan]) == 1                        # ERR_MEAS, state untouched
    assert list(s.x) == [0.0, 0.0, 0.0] and s.faults == 0
    assert f.init([0.0]) == 0
    for _ in range(100):
        assert f.step([1.0])[0] == 0
    x_before = list(s.x)
    rc, ref = f.step([math.inf])                           # ERR_REF: the last good setpoint
    assert rc == 2 and s.faults == 1 and list(ref) == x_before
    g = Filter(wing_rock, "float", tmp_path / "twin")
    assert g.init([0.0]) == 0
    for _ in range(101):
        g.step([1.0])
    assert list(s.x) == list(g.state.x)                    # the held setpoint was 1.0
    # an overflowing next state restarts the filter at rest on the setpoint:
    # r = 3e38 towards -3e38 in float; ERR_NUMERIC | RESTARTED = 4 | 16, once
    assert f.init([3e38]) == 0
    rc, ref = f.step([-3e38])
    want = [float(np.float32(-3e38)), 0.0, 0.0]
    assert rc == 20 and s.faults == 1 and list(s.x) == want and list(ref) == want
    rc, ref = f.step([-3e38])                              # at rest there: OK
    assert rc == 0 and list(ref) == want and s.faults == 1


SRV02_SETPOINT = 0.5


@pytest.fixture(scope="module")
def srv02():
    return design_of(load_plant_file("srv02"))


@pytest.mark.parametrize("precision, start", [("double", 1e308), ("float", 1e37), ("float", 3e38)])
def test_an_overflowing_state_restarts_once_and_recovers(srv02, tmp_path, precision, start):
    """The reproducer of the latch: init(1e308), then setpoint 0.5 (float: 1e37).

    The old filter returned ERR_NUMERIC for ever with r stuck at the start. Now it
    restarts at rest on 0.5 exactly once (ERR_NUMERIC | RESTARTED = 4 | 16), and from
    there every step is OK with ref = (0.5, 0, 0) exactly (a filter at rest stays)."""
    f = Filter(srv02, precision, tmp_path)
    assert f.init([start]) == 0
    w = float(f.np(SRV02_SETPOINT))
    rcs, refs = [], []
    for _ in range(5000):
        rc, ref = f.step([SRV02_SETPOINT])
        rcs.append(rc)
        refs.append(ref)
    bad = [i for i, rc in enumerate(rcs) if rc != 0]
    assert len(bad) == 1 and rcs[bad[0]] == 20, bad[:5]
    assert f.state.faults == 1
    assert np.all(np.isfinite(np.array(refs)))
    k = bad[0]
    assert all(list(r) == [w, 0.0, 0.0] for r in refs[k:])
    assert list(f.state.x) == [w, 0.0, 0.0] and list(f.state.r_low) == [0.0]


@pytest.mark.parametrize("precision", ["double", "float"])
def test_a_state_that_is_not_finite_restarts(srv02, tmp_path, precision):
    """Memory the caller overwrote: a NaN in the state restarts it at rest on the setpoint
    before ref is written, so ref is never NaN; a NaN setpoint then too (setpoint_last
    overwritten) starts over at 0."""
    f = Filter(srv02, precision, tmp_path)
    assert f.init([0.0]) == 0
    for _ in range(10):
        assert f.step([1.0])[0] == 0
    f.state.x[1] = math.nan
    rc, ref = f.step([2.0])
    assert rc == 20 and list(ref) == [2.0, 0.0, 0.0] and f.state.faults == 1
    assert f.step([2.0])[0] == 0
    f.state.r_low[0] = math.inf
    f.state.setpoint_last[0] = math.nan
    rc, ref = f.step([math.nan])                           # ERR_REF | ERR_NUMERIC | RESTARTED
    assert rc == 2 | 4 | 16 and list(ref) == [0.0, 0.0, 0.0] and f.state.faults == 2
    assert list(f.state.setpoint_last) == [0.0]


@pytest.mark.parametrize("precision", ["float", "double"])
def test_strict_flags_on_both_compilers(wing_rock, tmp_path, precision):
    lib = tmp_path / precision
    write_library(generate_library(wing_rock, precision), lib)
    compilers = [("gcc", [])]
    if cross.find_toolchain() is not None:
        compilers.append(("arm-none-eabi-gcc", list(cross.ARM_FLAGS)))
    for cc, flags in compilers:
        for src in ("wing_rock_ref.c", "example_main.c"):
            obj = tmp_path / f"{cc}_{src}.o"
            proc = subprocess.run([cc, *flags, *STRICT, "-Os", f"-I{lib}", "-c", str(lib / src),
                                   "-o", str(obj)], capture_output=True, text=True)
            assert proc.returncode == 0 and proc.stderr == "", proc.stderr
        if cc == "arm-none-eabi-gcc" and precision == "float":
            nm = subprocess.run(["arm-none-eabi-nm", "-u", str(tmp_path / f"{cc}_wing_rock_ref.c.o")],
                                capture_output=True, text=True, check=True).stdout
            assert "__aeabi_d" not in nm
            ref_c = (lib / "wing_rock_ref.c").read_text()
            assert "double" not in ref_c


def test_deterministic_text(wing_rock):
    a = generate_library(wing_rock, "float").files
    b = generate_library(wing_rock, "float").files
    for f in ("wing_rock_ref.h", "wing_rock_ref.c"):
        assert a[f] == b[f]


def _wing_rock_with(tmp_path, reference: str):
    src = (examples_dir() / "wing_rock.toml").read_text()
    assert src.count("[design]\n") == 1
    path = tmp_path / "wr.toml"
    path.write_text(src.replace("[design]\n", f"[design]\nreference = {reference}\n", 1))
    return path


@pytest.mark.parametrize("reference, word", [
    ("{ poles = [-1.0, -2.0] }", "needs 3 poles"),
    ("{ poles = [-1.0, -2.0, 3.0] }", "left half plane"),
    ("{ poles = [[-1.0, 2.0], -2.0, -3.0] }", "conjugation"),
    ("{ bandwidth = -2.0 }", "bandwidth"),
    ("{ bandwidth = 2.0, poles = [-1.0, -1.0, -1.0] }", "not both"),
    ("{ speed = 2.0 }", "unknown key"),
    ("[{ bandwidth = 1.0 }, { bandwidth = 2.0 }]", "2 tables"),
])
def test_bad_reference_tables_are_refused(tmp_path, reference, word):
    from ude_design.errors import DesignError
    with pytest.raises(DesignError, match=r"\[design\]\.reference") as exc:
        design_of(load_plant_file(str(_wing_rock_with(tmp_path, reference))))
    assert word in str(exc.value)


@pytest.mark.slow
def test_bad_reference_table_is_one_line_for_design_and_generate(tmp_path):
    path = _wing_rock_with(tmp_path, "{ poles = [-1.0, -2.0, 3.0] }")
    for verb in (["design", str(path)], ["generate", str(path), "-o", str(tmp_path / "out")]):
        proc = _cli(*verb)
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: [design].reference"), lines
    assert not (tmp_path / "out").exists()


def test_simulation_preset_matches_the_c_filter(wing_rock, tmp_path):
    pf = load_plant_file("wing-rock")
    table = dict(pf.simulation)
    table.update(duration=3.0, reference={"preset": "setpoint_filter", "setpoint": "0.3*sign(sin(2*t))",
                                          "bandwidth": 2.0}, initial_state={"phi": 0.05})
    sc = scenario_from_table(table, pf.plant)
    T = wing_rock.sample_time
    t = np.arange(3000) * T
    sim = sc.references[0].values(t, 2).T
    d = _with_reference(wing_rock, {"bandwidth": 2.0})
    w = 0.3 * np.sign(np.sin(2 * t))
    got = Filter(d, "double", tmp_path).run([0.05], [[v] for v in w])
    assert np.abs(sim - got).max() <= 1e-12 * np.abs(got).max()


@pytest.mark.parametrize("preset, word", [
    ({"preset": "setpoint_filter", "setpoint": 1.0}, "poles = [...] or bandwidth"),
    ({"preset": "setpoint_filter", "bandwidth": 1.0, "amplitude": 2.0}, "unknown key"),
    ({"preset": "setpoint_filter", "bandwidth": 1.0, "setpoint": [1.0]}, "setpoint"),
    # refused when the scenario is read (before any C is generated), named as the
    # simulation's table, not as [design].reference
    ({"preset": "setpoint_filter", "poles": [-0.4, 0.6]},
     "[simulation].reference: pole 0.6+0j is not in the open left half plane"),
    ({"preset": "setpoint_filter", "bandwidth": -2.0}, "[simulation].reference.bandwidth"),
])
def test_bad_presets(preset, word):
    from ude_design.errors import SimulationError
    pf = load_plant_file("wing-rock")
    import re
    with pytest.raises(SimulationError, match=re.escape(word)):
        scenario_from_table({**dict(pf.simulation), "reference": preset}, pf.plant)


def test_default_poles_by_hand():
    from ude_design.design.reference import reference_poles
    # 0.8 x the smallest outer-pole magnitude, lambda + 1 times
    assert reference_poles(None, [2], [[complex(-2, 1.5), complex(-2, -1.5)]], ["y"]) == ((-2.0,) * 3,)
    assert reference_poles({}, [1], [[-10.0]], ["y"]) == ((-8.0,) * 2,)
    # a pole at 0 (allow_unstable) is left out; only zeros: 1 rad/s
    assert reference_poles(None, [2], [[0.0, -5.0]], ["y"]) == ((-4.0,) * 3,)
    assert reference_poles(None, [1], [[0.0]], ["y"]) == ((-1.0,) * 2,)
    # per output
    got = reference_poles([{"bandwidth": 3.0}, {}], [1, 2], [[-1.0], [-10.0, -20.0]], ["a", "b"])
    assert got == ((-3.0, -3.0), (-8.0, -8.0, -8.0))


def test_float_filter_settles_on_a_large_setpoint(wing_rock, tmp_path):
    """42 -> 45 in float: near 45 the increments T r' fall below half a unit in the last
    place (3.8e-6 there), and r + increment alone stopped at 44.999 with r' = 4e-4
    forever. The closed form (repeated pole a: r = w + (y0 - w) e^(-at) sum_k (at)^k/k!)
    is within float rounding of 45 long before the end; r must get there and r' to 0."""
    f = Filter(wing_rock, "float", tmp_path)
    T = wing_rock.sample_time
    n = 60000
    got = f.run([42.0], [[45.0]] * n)
    assert got[-1, 0] == np.float32(45.0), got[-1]
    assert np.all(np.abs(got[-1, 1:]) < 1e-6), got[-1]
    # the approach is monotone and never overshoots (real repeated poles)
    r = got[:, 0]
    assert np.all(np.diff(r) >= 0) and r.max() <= np.float32(45.0)
    # and follows the double filter to float rounding of the values (not of the increments)
    g = Filter(wing_rock, "double", tmp_path / "d")
    exact = g.run([42.0], [[45.0]] * n)
    assert np.max(np.abs(got[:, 0] - exact[:, 0])) < 8 * 2.0 ** -24 * 45.0
    assert T * n > 20.0
