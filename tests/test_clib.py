"""The ctypes handle of ude_design.codegen.clib on the committed wing-rock libraries.

Expected values come from the paper's design written out by hand (section 7:
a_bar = [c2, c3], b0 = c6 from the plant file, outer gains from settling time 2 s
and damping 0.8, observer double pole at -100, tau = 0.01, forward Euler at
T = 1 ms), and from ReferenceController (SymPy lambdify, no CasADi, no C).
"""
from __future__ import annotations

import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from ude_design.codegen.clib import compile_shared, load_controller
from ude_design.errors import BuildError
from ude_design.codegen.reference import ReferenceController

ROOT = Path(__file__).resolve().parents[1]
WING_ROCK = ROOT / "generated" / "wing_rock"

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="host gcc missing")

# hand-picked (x, meas, ref, u_applied)
CASES = [
    ([0.1, -0.2, 0.5], [0.12], [0.2, 0.1, -0.3], [1.5]),
    ([0.0, 0.0, 0.0], [0.0], [0.0, 0.0, 0.0], [0.0]),
    ([-0.7, 2.0, -8.0], [-0.65], [0.5, 0.0, 0.0], [-3.0]),
    ([0.3, 0.05, 2.5], [0.9], [-0.2, 0.4, 1.0], [10.0]),
]


class Paper:
    """The wing-rock controller-observer of section 7, written out by hand."""

    def __init__(self):
        doc = tomllib.loads((ROOT / "examples" / "wing_rock.toml").read_text())
        nom, des = doc["plant"]["nominal"], doc["design"]
        self.a1, self.a2, self.b0 = nom["c2"], nom["c3"], nom["c6"]   # Jacobian at 0
        ts, zeta = des["outer"]["settling_time"], des["outer"]["damping"]
        wn = 4.0 / (zeta * ts)                                        # 2 % settling time
        self.m1, self.m2 = wn * wn, 2 * zeta * wn                     # 6.25, 4
        p = -des["observer"]["poles"][0]                              # double pole at -p
        # det(sI - (A - L C)) = s^2 + (b1 - a2) s - a2 b1 - a1 + b2 = (s + p)^2
        self.b1 = 2 * p + self.a2
        self.b2 = p * p + self.a1 + self.a2 * self.b1
        self.tau, self.T = des["ude"]["tau"], des["sample_time"]

    def output(self, x, ref):
        v = ref[2] + self.m1 * (ref[0] - x[0]) + self.m2 * (ref[1] - x[1])
        return (v - self.a1 * x[0] - self.a2 * x[1] - x[2]) / self.b0, x[2]

    def update(self, x, meas, ua):
        e = meas[0] - x[0]
        T = self.T
        return np.array([
            x[0] + T * (x[1] + self.b1 * e),
            x[1] + T * (self.a1 * x[0] + self.a2 * x[1] + self.b0 * ua[0] + x[2] + self.b2 * e),
            x[2] + T * self.b2 * e / self.tau,
        ])


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("clib_build")


@pytest.fixture(scope="module")
def reference(builtin_design):
    return ReferenceController(builtin_design("wing-rock")[1])


@pytest.fixture
def ctl(build_dir):
    return load_controller(WING_ROCK / "double", cache_dir=build_dir)


def test_paper_gains_match_manifest(ctl):
    """The hand-written model is the design that was generated (gains of the paper)."""
    p, g = Paper(), ctl.manifest["gains"]
    assert (p.m1, p.m2) == pytest.approx(g["m"][0], rel=1e-15)
    assert (p.b1, p.b2) == pytest.approx(g["L"][0], rel=1e-15)
    assert (p.m1, p.m2, p.b1, p.b2) == pytest.approx((6.25, 4.0, 200.765, 10126.885225), rel=1e-15)


def test_sizes_and_types(ctl):
    assert (ctl.ny, ctl.nu, ctl.nmeas, ctl.nref, ctl.nstate) == (1, 1, 1, 3, 3)
    assert ctl.dtype == np.float64
    assert ctl.init(np.array([0.25])) == 0
    rc, u, d = ctl.output(np.array([0.25]), np.zeros(3))
    assert rc == 0 and u.shape == (1,) and d.shape == (1,) and u.dtype == np.float64
    assert isinstance(ctl.x, np.ndarray) and ctl.x.shape == (3,)


def test_init(ctl):
    assert ctl.init(np.array([0.3])) == 0
    assert ctl.x.tolist() == [0.3, 0.0, 0.0]           # y_hat = y(0), y_hat' = 0, d_hat = 0
    assert ctl.faults == 0
    assert list(ctl.state.u_last) == [0.0] and list(ctl.state.d_hat_last) == [0.0]
    before = bytes(ctl.state)
    assert ctl.init(np.array([np.nan])) == 1           # ERR_MEAS, untouched
    assert ctl.init(np.array([np.inf])) == 1
    assert bytes(ctl.state) == before


@pytest.mark.slow
@pytest.mark.parametrize("x,meas,ref,ua", CASES)
def test_matches_paper_and_reference(ctl, reference, x, meas, ref, ua):
    x, meas, ref, ua = (np.array(v, float) for v in (x, meas, ref, ua))
    paper = Paper()
    assert ctl.init(meas) == 0
    ctl.set_x(x)
    assert ctl.x.tolist() == x.tolist()
    u_p, d_p = paper.output(x, ref)
    u_r, d_r = reference.output(x, meas, ref)
    rc, u, d = ctl.output(meas, ref)
    assert rc == 0
    assert u[0] == pytest.approx(u_p, rel=1e-13, abs=1e-13)
    assert u[0] == pytest.approx(float(u_r[0]), rel=1e-14, abs=1e-15)
    assert d[0] == d_p == float(d_r[0]) == x[2]
    assert ctl.x.tolist() == x.tolist()                # output has no side effects

    assert ctl.update(meas, ref, ua) == 0
    xn_p = paper.update(x, meas, ua)
    xn_r, _ = reference.update(x, meas, ref, ua)
    np.testing.assert_allclose(ctl.x, xn_p, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(ctl.x, np.ravel(xn_r), rtol=1e-14, atol=1e-15)
    assert ctl.state.u_last[0] == ua[0]

    ctl.set_x(x)
    rc, u2, d2 = ctl.step(meas, ref)
    assert rc == 0 and u2[0] == u[0] and d2[0] == d[0]
    np.testing.assert_allclose(ctl.x, paper.update(x, meas, [u_p]), rtol=1e-13, atol=1e-13)


def test_float_library(build_dir, reference):
    ctl = load_controller(WING_ROCK / "float", cache_dir=build_dir)
    assert ctl.dtype == np.float32
    paper = Paper()
    for x, meas, ref, ua in CASES:
        x32 = np.array(x, np.float32)
        m32, r32, ua32 = (np.array(v, np.float32) for v in (meas, ref, ua))
        assert ctl.init(m32) == 0
        ctl.set_x(x32)
        rc, u, d = ctl.output(m32, r32)
        assert rc == 0 and u.dtype == np.float32
        u_p, _ = paper.output(x32.astype(float), r32.astype(float))
        assert float(u[0]) == pytest.approx(u_p, rel=1e-5, abs=1e-5)
        assert ctl.update(m32, r32, ua32) == 0
        np.testing.assert_allclose(ctl.x, paper.update(x32.astype(float), m32.astype(float),
                                                       ua32.astype(float)), rtol=1e-5, atol=1e-5)


def test_return_codes_and_faults(ctl):
    assert ctl.init([0.1]) == 0
    rc, u_good, _ = ctl.step([0.1], [0.2, 0.0, 0.0])
    assert rc == 0 and ctl.faults == 0
    rc, u, _ = ctl.step([np.nan], [0.2, 0.0, 0.0])
    assert rc == 1 and u[0] == u_good[0] and ctl.faults == 1
    rc, u, _ = ctl.step([0.1], [0.2, np.inf, 0.0])
    assert rc == 2 and u[0] == u_good[0] and ctl.faults == 2
    assert ctl.update([0.1], [0.0, 0.0, 0.0], [np.nan]) == 4 and ctl.faults == 3


def test_wrong_sizes_raise(ctl):
    assert ctl.init([0.1]) == 0
    before = bytes(ctl.state)
    calls = [
        lambda: ctl.init([0.1, 0.2]),
        lambda: ctl.init([]),
        lambda: ctl.output([0.1, 0.2], [0.0, 0.0, 0.0]),
        lambda: ctl.output([0.1], [0.0, 0.0]),
        lambda: ctl.update([0.1], [0.0, 0.0, 0.0], [1.0, 2.0]),
        lambda: ctl.update([0.1], [0.0, 0.0, 0.0, 0.0], [1.0]),
        lambda: ctl.update([], [0.0, 0.0, 0.0], [1.0]),
        lambda: ctl.step([0.1], np.zeros(4)),
        lambda: ctl.step(np.zeros(2), np.zeros(3)),
        lambda: ctl.set_x([0.0, 0.0]),
        lambda: ctl.set_x(np.zeros(4)),
    ]
    for call in calls:
        with pytest.raises(ValueError):
            call()
    assert bytes(ctl.state) == before          # refused before reaching the C code


def test_compile_cache_and_build_error(tmp_path, build_dir):
    a = compile_shared(WING_ROCK / "double", cache_dir=build_dir)
    assert compile_shared(WING_ROCK / "double", cache_dir=build_dir) == a
    assert compile_shared(WING_ROCK / "double", cache_dir=build_dir, opt="-O0") != a
    broken = tmp_path / "broken"
    shutil.copytree(WING_ROCK / "double", broken)
    c = broken / "wing_rock.c"
    c.write_text(c.read_text().replace("return WING_ROCK_OK;", "return WING_ROCK_OK", 1))
    with pytest.raises(BuildError, match="wing_rock.c"):
        compile_shared(broken, cache_dir=tmp_path / "cache")
