"""The C contract's holes, each with its reproducer (docs/c-api.md, "Return codes and faults").

Reference values come from the contract, not from the code under test:

* RESTART_AT is 10 (docs/c-api.md); a restart leaves the state init(meas) gives
  and returns ERR_NUMERIC | RESTARTED = 4 | 16 = 20 with u = 0.
* After a restart from meas = 0 with ref = 0 the wing-rock observer state is
  init(0) = (0, 0, 0) (eq. 27 started at y_hat = y(0), higher derivatives 0,
  d_hat(0) = 0), and the discrete map is linear in (x, meas, ref) with no
  constant term (the plant's operating point and input are 0), so every later
  sample gives exactly u = 0 and x = 0.
* faults grows by one for every update or step that returns anything but OK.
"""
from __future__ import annotations

import shutil
import tomllib
import warnings

import numpy as np
import pytest

from ude_design.codegen.clib import load_controller
from ude_design.codegen.export import RESTART_AT, generate_library, write_library
from ude_design.design.spec import DesignSpec, design
from ude_design.model.analysis import analyze
from ude_design.model.plantfile import parse_plant_file, thaw
from ude_design.model.settings import analysis_options
from ude_design.verify.fuzz import FUZZ_PLANTS

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="host gcc missing")

OK, ERR_MEAS, ERR_NUMERIC, RESTARTED = 0, 1, 4, 16


def test_restart_at_is_documented_as_ten():
    assert RESTART_AT == 10


@pytest.fixture
def wing_rock(builtin_library, tmp_path):
    """The wing-rock library of a precision, compiled (its text made once per worker)."""
    def build(precision):
        write_library(builtin_library("wing-rock", precision), tmp_path / precision)
        return load_controller(tmp_path / precision)
    return build


def run(ctl, meas, n):
    rcs, us = np.zeros(n, int), np.zeros(n)
    ref = np.zeros(ctl.nref)
    for k in range(n):
        rc, u, _ = ctl.step([meas], ref)
        rcs[k], us[k] = rc, u[0]
    return rcs, us


@pytest.mark.slow
def test_huge_initial_measurement_does_not_latch(wing_rock):
    """wing_rock_init(&s, {1e305}), then 100000 steps with meas = 0 (issue reproducer)."""
    ctl = wing_rock("double")
    assert ctl.init([1e305]) == OK
    rcs, us = run(ctl, 0.0, 100_000)
    bad = np.flatnonzero(rcs != OK)
    # RESTART_AT numeric faults in a row, the last of them the restart, then OK for good
    assert len(bad) == RESTART_AT and np.all(np.diff(bad) == 1)
    assert np.all(rcs[bad[:-1]] == ERR_NUMERIC) and rcs[bad[-1]] == ERR_NUMERIC | RESTARTED
    assert np.all(rcs[bad[-1] + 1:] == OK)
    assert us[bad[-1]] == 0.0                    # u = 0 on the restart sample
    assert ctl.faults == len(bad)                # every non-OK sample counted, nothing else
    assert np.all(us[bad[-1] + 1:] == 0.0)       # exactly the equilibrium (module docstring)
    assert np.all(ctl.x == 0.0) and ctl.numeric_run == 0
    assert np.all(np.isfinite(us))


def test_float_burst_of_huge_measurements_does_not_latch(wing_rock):
    """Float: 1000 samples of 1e35, then meas = 0 (issue reproducer)."""
    ctl = wing_rock("float")
    assert ctl.init([0.0]) == OK
    rcs1, us1 = run(ctl, 1e35, 1000)
    assert np.all(np.isfinite(us1))
    rcs, us = run(ctl, 0.0, 20_000)
    bad = np.flatnonzero(rcs != OK)
    # the state the burst left overflows within a few samples of sane input; the
    # restart follows after RESTART_AT numeric faults, then OK for good
    assert len(bad) == RESTART_AT and bad[-1] < 3 * RESTART_AT
    assert rcs[bad[-1]] == ERR_NUMERIC | RESTARTED
    assert np.all(rcs[bad[-1] + 1:] == OK)
    assert np.all(us[bad[-1]:] == 0.0) and np.all(ctl.x == 0.0)
    assert ctl.faults == int(np.count_nonzero(rcs1)) + len(bad)


def test_restart_waits_for_a_finite_measurement(wing_rock):
    """A NaN measurement cannot restart: the count goes on, the restart comes with the
    first finite measurement."""
    ctl = wing_rock("double")
    assert ctl.init([0.0]) == OK
    ctl.set_x([1.796e308, 1.796e308, 0.0])       # the prediction x0 + T x1 overflows
    rcs, _ = run(ctl, float("nan"), 50)
    assert np.all(rcs == ERR_MEAS | ERR_NUMERIC)
    assert ctl.numeric_run == 50 and ctl.faults == 50
    rc, u, _ = ctl.step([0.0], np.zeros(3))
    assert rc == ERR_NUMERIC | RESTARTED and u[0] == 0.0
    rc, _, _ = ctl.step([0.0], np.zeros(3))
    assert rc == OK


def fuzz_pend(structure, order=1, realisation="applied_input"):
    # the reproducers below (init finite for any finite meas, d_hat = q1 + q2 read off
    # the state) are of the emulated design: pinned to Euler
    text = FUZZ_PLANTS["fz_pend"].replace("[design]\n", '[design]\ndiscretization = "euler"\n')
    pf = parse_plant_file(tomllib.loads(text), "fz_pend")
    table = dict(thaw(pf.design), structure=structure)
    table["ude"] = dict(table["ude"], order=order, realisation=realisation)
    if structure != "observer_iol_udem":
        table.pop("observer")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return design(analyze(pf.plant, **analysis_options(table)), DesignSpec.from_table(table))


def test_iol_ude_update_return_code_and_faults_agree(tmp_path):
    """pend_init(&s, {0, -1e308}); pend_update(...) gave rc 0 and faults 1 (iol_ude,
    b = cos theta, saturation): d_hat = (w - xi)/tau overflowed while the next state
    did not."""
    d = fuzz_pend("iol_ude")
    assert d.saturation and "cos" in str(d.plant.dynamics[1])
    write_library(generate_library(d, "double"), tmp_path / "lib")
    ctl = load_controller(tmp_path / "lib")
    assert ctl.init([0.0, -1e308]) == OK
    rc = ctl.update([0.0, 0.0], [0.0, 0.0, 0.0], [0.0])
    assert rc == ERR_NUMERIC and ctl.faults == 1
    assert np.all(np.isfinite(ctl.state.d_hat_last[:]))
    # and over a random sequence: faults counts exactly the non-OK returns
    rng = np.random.default_rng(3)
    n_bad = ctl.faults
    for _ in range(2000):
        m = rng.choice([0.0, 0.5, -1e308, 1e308, 1e300, np.nan], size=2)
        rc = ctl.update(m, [0.0, 0.0, 0.0], rng.uniform(-5, 5, 1))
        n_bad += rc != OK
        assert ctl.faults == n_bad


@pytest.mark.parametrize("realisation,x,meas", [
    ("applied_input", [1.0, 1e307, -1e307, -1.7e308], [0.0]),
    ("paper", [1.0, -1e307, 1.7e308, 1e307], [-1e200]),
])
def test_order_two_never_stores_an_infinite_d_hat(tmp_path, realisation, x, meas):
    """Filter order 2: d_hat = q1 + q2 overflowed to -inf with a finite u, and step
    returned OK storing it. A non-finite d_hat is now ERR_NUMERIC, nothing stored."""
    d = fuzz_pend("observer_iol_udem", order=2, realisation=realisation)
    assert d.order == (2,)
    write_library(generate_library(d, "double"), tmp_path / "lib")
    ctl = load_controller(tmp_path / "lib")
    assert ctl.init(meas) == OK
    ctl.set_x(x)
    assert not np.isfinite(x[2] + x[3])          # the d_hat this state gives (q1 + q2)
    rc, u, dh = ctl.output(meas, np.zeros(3))
    assert rc == ERR_NUMERIC and u[0] == 0.0 and dh[0] == 0.0
    before = ctl.x.copy()
    rc, u, dh = ctl.step(meas, np.zeros(3))
    assert rc == ERR_NUMERIC and np.isfinite(dh[0]) and ctl.faults == 1
    assert np.array_equal(ctl.x, before)
    assert np.all(np.isfinite(ctl.state.d_hat_last[:]))
