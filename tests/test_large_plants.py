"""A plant of 100 states: analysed, designed, its margins and its C, without a crash.

The plant (relative degree 2, 98 internal states)::

    x1' = x2,  x2' = -x1 - x2 + 0.1 sin(x1) + z1 + u,  y = x1
    z_i' = -i z_i + x1 + 0.1 z_(i+1)   (i = 1..98; the last without z_99)

Held at y = y' = 0 the internal states follow ``z' = Z z`` with ``Z`` upper bidiagonal,
diagonal ``-1, ..., -98``: the zero dynamics' eigenvalues are ``-1, ..., -98`` exactly.
From 55 states the margins used to overflow an expanded transfer-function polynomial
(``LinAlgError``); the linearity test of the zero dynamics cost ``n^3`` SymPy
derivatives.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from ude_design.codegen.export import generate_library
from ude_design.design.lean import linear_fail
from ude_design.design.linear import closed_loop, linear_controller, linear_plant
from ude_design.design.load import load_design
from ude_design.design.spec import DesignSpec, design
from ude_design.design.stability import _margins
from ude_design.model.analysis import analyze
from ude_design.model.plant import make_plant

N = 100


def wide(n: int):
    states = ["x1", "x2"] + [f"z{i}" for i in range(1, n - 1)]
    dyn = {"x1": "x2", "x2": "-x1 - x2 + 0.1*sin(x1) + z1 + u"}
    for i in range(1, n - 1):
        dyn[f"z{i}"] = f"-{i}*z{i} + x1" + (f" + 0.1*z{i + 1}" if i < n - 2 else "")
    return make_plant(f"wide{n}", states=states, inputs=["u"], outputs=["x1"], dynamics=dyn)


@pytest.fixture(scope="module")
def big():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        an = analyze(wide(N))
        d = design(an, DesignSpec.from_table({"outer": {"poles": [-2.0, -3.0]}}))
    return an, d


def test_analysis_of_100_states(big):
    an, _ = big
    assert tuple(an.relative_degree) == (2,)
    zd = an.zero_dynamics
    assert zd.dimension == N - 2 and zd.minimum_phase
    got = np.sort(np.real(np.array(zd.zeros, complex)))
    want = -np.arange(N - 2, 0, -1, dtype=float)
    # distinct, well separated eigenvalues of a bidiagonal matrix: rounding of its scale
    assert np.max(np.abs(got - want)) <= 1e-8 * (N - 2)
    assert np.max(np.abs(np.imag(np.array(zd.zeros, complex)))) <= 1e-8 * (N - 2)
    # the coordinates are printed; 98 dense zero-dynamics equations are not
    assert len(zd.coordinates) == N - 2 and zd.coordinates[0] == "eta1 = z1"
    assert len(zd.dynamics) == 1 and "98 internal states" in zd.dynamics[0]


def test_margins_of_100_states_from_state_space(big):
    _, d = big
    c, p = linear_controller(d), linear_plant(d, "nominal")
    m = _margins(c, p)
    assert all(v is None or np.isfinite(v) for v in m.values())
    # independently: the loop gain raised by the gain margin puts a closed-loop
    # eigenvalue on the imaginary axis (and a little less keeps it stable)
    k = 10 ** (m["gain_db"] / 20)
    eig = np.linalg.eigvals(closed_loop(c, dataclasses.replace(p, B=p.B * k)))
    scale = np.max(np.abs(eig))
    assert abs(np.max(eig.real)) <= 1e-9 * scale
    eig_in = np.linalg.eigvals(closed_loop(c, dataclasses.replace(p, B=p.B * k * 0.99)))
    assert np.max(eig_in.real) < 0


def test_generate_and_the_lean_check_at_100_states(big):
    _, d = big
    lib = generate_library(d, "double")
    assert any(name.endswith(".c") for name in lib.files)
    # the loop is stable: nothing to warn about
    assert linear_fail(d) == []


@pytest.mark.parametrize("plant,overrides", [
    ("wing-rock", {}), ("srv02", {}), ("wing-rock", {"sample_time": 0.05}),
    ("examples/tank.toml", {}), ("examples/dc_motor.toml", {"sample_time": 0.5}),
])
def test_lean_check_agrees_with_the_full_verdict(plant, overrides):
    # generate's lean check FAILs exactly when the whole stability analysis does, with
    # the same words for the unstable sets
    _, d, st = load_design(plant, **overrides)
    verdict, reasons = st.verdict()
    lean = linear_fail(d)
    assert bool(lean) == (verdict == "FAIL"), (verdict, reasons, lean)
    assert lean == [r for r in reasons if r.endswith(")") and ": unstable (max " in r]
