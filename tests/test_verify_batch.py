"""Host verification's batched C side (ude_design.verify.batch) against the per-sample path.

* Step equivalence: the batched call (``ude_step_batch``, the library's own source
  included in the harness) gives, bit for bit, what ``output``, ``update`` and ``step``
  called one sample at a time through ctypes give (``host._per_sample_step_outputs``,
  the loop host verification ran before), and leaves the library's state struct as
  they left it. Bit for bit, because both run the same C source with IEEE arithmetic:
  ``-O3`` or ``-O2``, never ``-ffast-math``, no fused multiply-add contraction.
* Closed loop: the C controller on the plant integrated in C (one call) against the
  same controller stepped through ctypes on the plant integrated in Python
  (``host._python_closed_loop_runs``, the path before), on plants beyond wing-rock:
  a magnetic levitation (nonlinear, true mass off the nominal), a DC motor with
  saturation (relative degree 3, cold and bumpless starts), a two-link arm (two
  inputs) and a pendulum whose true damping varies with time (written here). The
  verdict of ``closed_loop`` is the same on both paths.
"""
from __future__ import annotations

import ctypes
import dataclasses
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from ude_design.codegen.clib import load_controller
from ude_design.codegen.export import generate_library, write_library
from ude_design.codegen.reference import ReferenceController
from ude_design.design import structures
from ude_design.design.linear import operating_reference
from ude_design.model.plantfile import load_plant_file
from ude_design.pipeline import design_of
from ude_design.sim.plantsim import PlantModel
from ude_design.verify import host
from ude_design.verify.batch import step_outputs

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

# slow: every test compiles a C harness and runs closed loops in it
pytestmark = [pytest.mark.skipif(shutil.which("gcc") is None, reason="host gcc missing"),
              pytest.mark.slow]

EPS = np.finfo(float).eps

#: A pendulum whose true damping varies with time: the time terms of the harness's plant.
PENDULUM = """
name = "pendulum_tv"
[plant]
states = ["q", "qd"]
inputs = ["tau"]
outputs = ["q"]
operating_point = { q = 0.3, qd = 0.0 }
[plant.dynamics]
q = "qd"
qd = "-g*sin(q) - c*qd + tau/J"
[plant.nominal]
g = 9.81
c = 0.5
J = 2.0
[plant.true]
c = "0.5 + 0.3*sin(4*t)"
J = 2.4
[design]
structure = "observer_iol_udem"
outer = { poles = [-4.0, -5.0] }
observer = { poles = [-40.0, -40.0] }
ude = { tau = 0.02 }
sample_time = 0.002
"""

DC_SATURATED = """
[design]
structure = "iol_udem"
outer = { settling_time = 0.5, damping = 0.8 }
ude = { tau = 0.005 }
sample_time = 0.0005
saturation = { min = -2.0, max = 2.0 }
"""


def _design(tmp_path, case):
    """(plant file, design, x0 away from the operating point) of a named case."""
    if case == "pendulum":
        path = tmp_path / "pendulum_tv.toml"
        path.write_text(PENDULUM)
    elif case == "dc_motor_saturated":
        text = (EXAMPLES / "dc_motor.toml").read_text()
        head, _, rest = text.partition("[design]")
        rest = rest[rest.index("[simulation]"):]
        path = tmp_path / "dc_motor_saturated.toml"
        path.write_text(head + DC_SATURATED.strip() + "\n\n" + rest)
    else:
        path = EXAMPLES / f"{case.removesuffix('_iol')}.toml"
    pf = load_plant_file(str(path))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = design_of(pf, **({"structure": "iol"} if case == "two_link_arm_iol" else {}))
    x0 = np.array([float(v) for v in pf.plant.operating_point])
    x0[0] += 0.2 * max(1.0, abs(x0[0])) if case != "maglev" else 0.001
    return pf, d, x0


def _library(d, tmp_path, precision):
    lib = tmp_path / f"{d.name}_{precision}"
    if not lib.exists():
        write_library(generate_library(d, precision), lib)
    return load_controller(lib)


@pytest.mark.parametrize("case", ["maglev", "dc_motor_saturated", "two_link_arm_iol"])
@pytest.mark.parametrize("precision", ["double", "float"])
def test_batched_step_equivalence_is_the_per_sample_calls_bit_for_bit(tmp_path, case, precision):
    pf, d, _ = _design(tmp_path, case)
    settings = host.VerifySettings.from_table({"samples": 600}, d.plant)
    ref = ReferenceController(d)
    dtype = np.float32 if precision == "float" else np.float64
    X, M, R, UA = host._samples(d, ref, settings, dtype)
    ok = np.ones(settings.samples, bool)
    ok[::7] = False                               # skipped samples stay untouched
    # a few samples the C refuses (a measurement that is not finite): their ok clears
    M = M.copy()
    M[0, 5::97] = np.nan
    a = _library(d, tmp_path, precision)
    b = load_controller(a.directory)              # the same library, its own state struct
    assert b.state is not a.state
    per_sample = host._per_sample_step_outputs(a, X, M, R, UA, ok)
    batched = step_outputs(d, b, X, M, R, UA, ok)
    assert not per_sample[-1][5::97].any() and per_sample[-1].sum() > settings.samples // 2
    for want, got in zip(per_sample, batched):
        assert want.shape == got.shape
        assert np.array_equal(want, got)
    # the state struct carries over from call to call: both end in the same bytes
    assert ctypes.string_at(ctypes.addressof(a.state), ctypes.sizeof(a.state)) == \
        ctypes.string_at(ctypes.addressof(b.state), ctypes.sizeof(b.state))


def _compare_runs(d, ctl, x0, N, start, plant="true"):
    """The C's (U, Y, D) on both paths, the reference's, and both 'diverged' flags."""
    r = np.array(operating_reference(d))
    args = (d, ctl, PlantModel(d, plant), ReferenceController(d), x0, r, N, 4, start)
    new, new_div = host._closed_loop_runs(*args)
    old, old_div = host._python_closed_loop_runs(*args)
    return new, old, new_div, old_div


# Tolerances (double). The plant's right-hand side reaches C as a CasADi graph and
# Python as SymPy's lambdify: the same formula with another order of operations
# (CasADi's common subexpressions, SymPy's cse), so each evaluation may differ in its
# last bits (a few eps relative). RK4 is written in the same order on both paths.
# Over N = 1500 samples of 4 substeps the plant state's difference is then at most
# about N x 4 x 4 x eps ~ 3e-12 relative (no growth: the loop is stable), Y_TOL. The
# controller maps a measurement difference into u and d_hat with its high-frequency
# gain (an observer at 10-50 x the loop's bandwidth: L ~ 1e3..1e5 in these designs),
# U_TOL: 1e-8 of the scale, ~1e4 x the state's bound. Measured: Y 6e-15, u and d_hat
# 5e-13 relative (maglev), the DC motor bit-identical.
Y_TOL = 3e-12
U_TOL = 1e-8


@pytest.mark.parametrize("case,start", [("maglev", "bumpless"), ("dc_motor_saturated", "cold"),
                                        ("dc_motor_saturated", "bumpless"),
                                        ("two_link_arm", "bumpless"), ("two_link_arm_iol", "cold"),
                                        ("pendulum", "bumpless")])
def test_closed_loop_in_c_agrees_with_the_python_plant_double(tmp_path, case, start):
    pf, d, x0 = _design(tmp_path, case)
    ctl = _library(d, tmp_path, "double")
    N = 1500
    new, old, new_div, old_div = _compare_runs(d, ctl, x0, N, start)
    assert new_div == old_div is False
    for (name, a, b) in zip("UYD", new[0], old[0]):
        scale = np.max(np.abs(b))
        if name == "D" and not structures.of(d).estimates_d:
            assert not a.any() and not b.any()                 # iol: no d_hat
            continue
        assert scale > 0, f"{name} never moves: no comparison"
        tol = (Y_TOL if name == "Y" else U_TOL) * scale
        assert np.max(np.abs(a - b)) <= tol, (name, np.max(np.abs(a - b)) / scale)
    # the reference run (kept for the next call on the new path) is the fresh one
    for a, b in zip(new[1], old[1]):
        assert np.array_equal(a, b)
    if case == "dc_motor_saturated":
        assert np.max(np.abs(new[0][0])) == 2.0                # it runs on its limit


def _both_paths(tmp_path, monkeypatch, case: str, precision: str):
    """``closed_loop()`` of ``case``'s library in ``precision`` over 1500 samples, on the
    batched C path (``new``) and on the per-sample Python path (``old``)."""
    pf, d, x0 = _design(tmp_path, case)
    ctl = _library(d, tmp_path, precision)
    settings = dataclasses.replace(host.VerifySettings.from_table({"closed_loop_samples": 1500},
                                                                  d.plant), initial_state=tuple(x0))
    new = host.closed_loop(d, ctl, settings)
    monkeypatch.setattr(host, "_closed_loop_runs", host._python_closed_loop_runs)
    old = host.closed_loop(d, ctl, settings)
    return d, ctl, x0, settings, new, old


@pytest.mark.parametrize("case", ["maglev", "two_link_arm", "pendulum"])
def test_closed_loop_in_c_float_build_gives_the_same_verdict(tmp_path, case, monkeypatch):
    """A float library: a difference in the last bits of the double plant state can
    round a float measurement the other way, after which the two float loops differ
    by float rounding (the 6e-8 of a float, times the controller's gain), as each
    float loop differs from the double reference. So the two float runs are no further
    apart than a float run is from the reference (the number the check reports), the
    reported numbers agree within a factor 2 (two maxima of the same rounding noise),
    and the verdict is the same."""
    d, ctl, x0, settings, new, old = _both_paths(tmp_path, monkeypatch, case, "float")
    assert new.ran and old.ran and not new.diverged and not old.diverged
    assert new.passed == old.passed is True
    assert new.bound_abs == old.bound_abs                     # from the reference run alone
    assert 0.5 <= new.max_abs_u_diff / old.max_abs_u_diff <= 2.0
    a, b, _, _ = _compare_runs(d, ctl, x0, 1500, settings.start)
    assert np.max(np.abs(a[0][0] - b[0][0])) <= max(new.max_abs_u_diff, old.max_abs_u_diff)


def test_closed_loop_verdict_is_the_same_on_both_paths_double(tmp_path, monkeypatch):
    """closed_loop() on the magnetic levitation, double: the numbers the report shows
    agree with the per-sample path's within the tolerances above."""
    d, ctl, x0, settings, new, old = _both_paths(tmp_path, monkeypatch, "maglev", "double")
    assert new.passed and old.passed
    assert (new.max_abs_u, new.bound_abs, new.duration, new.note) == \
        (old.max_abs_u, old.bound_abs, old.duration, old.note)
    assert abs(new.max_abs_u_diff - old.max_abs_u_diff) <= U_TOL * new.max_abs_u
    assert abs(new.max_abs_y_diff - old.max_abs_y_diff) <= Y_TOL * np.max(np.abs(x0))


def test_a_diverging_c_run_stops_where_the_python_path_stops(tmp_path):
    """The arm with friction diverges from a 0.5 rad error (tests/test_verdicts.py): the
    C run's rows end at the same sample on both paths (the state beyond 1e6 times its
    scale), and the reference's divergence is reported on both."""
    pf = load_plant_file(str(EXAMPLES / "arm_friction.toml"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = design_of(pf)
    ctl = _library(d, tmp_path, "double")
    x0 = np.array([0.5, 0.0])
    new, old, new_div, old_div = _compare_runs(d, ctl, x0, 3000, "cold")
    assert new_div and old_div
    end_new = int(np.max(np.nonzero(np.any(new[0][0] != 0, axis=1))[0])) + 1
    end_old = int(np.max(np.nonzero(np.any(old[0][0] != 0, axis=1))[0])) + 1
    assert end_new == end_old < 3000


def test_the_reference_run_is_made_once_for_both_libraries(tmp_path, monkeypatch):
    """The reference controller's closed loop does not depend on the library: the float
    library's check takes the double one's run (same design object, plant, start and
    length); another initial state is another run."""
    pf, d, x0 = _design(tmp_path, "pendulum")
    calls = []
    python_run = host._python_run

    def counted(design, plant, controller, *args):
        calls.append(type(controller).__name__)
        return python_run(design, plant, controller, *args)
    monkeypatch.setattr(host, "_python_run", counted)
    settings = dataclasses.replace(host.VerifySettings.from_table({"closed_loop_samples": 400},
                                                                  d.plant), initial_state=tuple(x0))
    first = [host.closed_loop(d, _library(d, tmp_path, p), settings) for p in ("double", "float")]
    assert calls == ["ReferenceController"]
    assert all(r.ran and r.passed for r in first)
    other = dataclasses.replace(settings, initial_state=tuple(x0 * 0.5 + 0.5 * np.array(
        [float(v) for v in d.plant.operating_point])))
    host.closed_loop(d, _library(d, tmp_path, "double"), other)
    assert calls == ["ReferenceController"] * 2
