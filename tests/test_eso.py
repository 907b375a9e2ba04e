"""observer_iol_eso: gains by hand, the implemented loop, the C, and the equivalence with
the paper's UDE.

Reference values are derived by hand:

* ``lambda = 2``, ``A_e - l C_e = [[-l1, 1, 0], [a0 - l2, a1, 1], [-l3, 0, 0]]``:
  ``det(sI - A_e + l C_e) = s^3 + (l1 - a1) s^2 + (l2 - a0 - a1 l1) s + l3``, so for the
  target ``s^3 + t2 s^2 + t1 s + t0``: ``l1 = t2 + a1``, ``l2 = t1 + a0 + a1 l1``, ``l3 = t0``;
* Gao's bandwidth parameterisation with ``a_bar = 0``: ``l_k = C(lambda + 1, k) w^k``;
* the paper's UDE (wing-rock, eq. 54, ``L`` for the double pole at -100, ``tau = 0.01``):
  with separation (``d`` exogenous) the closed loop is ``(s^2 + m2 s + m1)`` times the
  estimator ``s^3 + (b1 - a1) s^2 + (b2 - a0 - a1 b1) s + b2/tau``.
"""
from __future__ import annotations

import shutil
import subprocess
import warnings
from math import comb
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from ude_design.codegen.export import generate_library, write_library
from ude_design.design.equivalence import (characteristic_coefficients, coefficient_agreement,
                                           eso_of_ude, eso_poles_of_ude, trajectory_agreement)
from ude_design.design.spec import DesignSpec, design
from ude_design.design.stability import analyze_stability
from ude_design.errors import DesignError
from ude_design.model.analysis import analyze
from ude_design.model.plant import make_plant
from ude_design.model.plantfile import load_plant_file
from ude_design.pipeline import load_design
from ude_design.sim.scenario import cases_from_table
from ude_design.sim.simulate import Simulator

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
          "-Wconversion", "-Wshadow"]


def _quiet(fn, *a, **k):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*a, **k)


@pytest.fixture(scope="module")
def wing_rock():
    return _quiet(load_design, "wing-rock")


@pytest.mark.slow
def test_gains_by_hand_with_a_bar(wing_rock):
    _, paper, _ = wing_rock
    a0, a1 = (sp.Rational(repr(v)) for v in paper.analysis.ude_form.a_bar[0])
    d = _quiet(design, paper.analysis, DesignSpec(structure="observer_iol_eso",
                                                  outer={"settling_time": 2.0, "damping": 0.8},
                                                  observer={"bandwidth": 100.0},
                                                  discretization="euler"))
    t2, t1, t0 = 300, 30000, 10 ** 6                     # (s + 100)^3 (continuous gains)
    l1 = t2 + a1
    l2 = t1 + a0 + a1 * l1
    assert tuple(d.L[0]) == (l1, l2, sp.Integer(t0))
    assert float(l2) == pytest.approx(30203.385225, rel=1e-15)
    # a second method: the symbolic determinant of A_e - l C_e
    s = sp.Symbol("s")
    M = sp.Matrix([[-l1, 1, 0], [a0 - l2, a1, 1], [-t0, 0, 0]])
    assert sp.expand((s * sp.eye(3) - M).det() - (s + 100) ** 3) == 0
    # the implemented loop (d exogenous): the outer poles and the ESO's triple pole
    st = _quiet(analyze_stability, d)
    impl = sorted(st.implemented, key=lambda z: z.real)
    assert np.allclose(sorted(z.real for z in impl[:3]), [-100.0] * 3, atol=0.05)
    assert np.allclose(sorted(impl[3:], key=lambda z: z.imag), [-2 - 1.5j, -2 + 1.5j], atol=1e-9)
    assert st.stable["paper_eq36"] is None and "observer_iol_eso" in st.not_defined["paper_eq36"]


@pytest.mark.parametrize("lam", [1, 2, 3])
def test_gao_bandwidth_gains_on_an_integrator_chain(lam):
    states = [f"x{k}" for k in range(1, lam + 1)]
    dyn = {states[k]: states[k + 1] for k in range(lam - 1)}
    dyn[states[-1]] = "u"
    an = analyze(make_plant(f"chain{lam}", states=states, inputs=["u"], outputs=["x1"],
                            dynamics=dyn, nominal={}))
    w = 40.0
    d = _quiet(design, an, DesignSpec(structure="observer_iol_eso", outer={"time_constant": 0.5},
                                      observer={"bandwidth": w}, discretization="euler"))
    assert [float(v) for v in d.L[0]] == [comb(lam + 1, k) * w ** k for k in range(1, lam + 2)]


def test_pole_lists_and_errors(wing_rock):
    _, paper, _ = wing_rock
    an = paper.analysis
    d = _quiet(design, an, DesignSpec(structure="observer_iol_eso", discretization="euler",
                                      observer={"poles": [-80.0, [-60.0, 30.0], [-60.0, -30.0]]}))
    # the ESO's placed polynomial (hand: l3 = t0 = 80 * (60^2 + 30^2))
    assert float(d.L[0][2]) == pytest.approx(80 * (3600 + 900), rel=1e-15)
    for kw, match in [
        (dict(observer={"poles": [-100.0, -100.0]}), "needs 3 poles for observer_iol_eso"),
        (dict(observer={"bandwidth": -5.0}), "bandwidth must be a positive number"),
        (dict(observer={"bandwidth": 50.0, "poles": [-1.0] * 3}), "exactly one of poles"),
        (dict(observer={"poles": [-100.0, -100.0, 0.0]}), "zero pole"),
        (dict(ude={"tau": 0.01}), "tau does not apply to observer_iol_eso"),
        (dict(ude={"order": 2}), "order does not apply to observer_iol_eso"),
    ]:
        with pytest.raises(DesignError, match=match):
            design(an, DesignSpec(structure="observer_iol_eso", **kw))


def test_ude_design_prints_its_eso_equivalent(wing_rock):
    from ude_design.report.summary import design_dict, design_text
    _, d, st = wing_rock
    b1, b2 = (float(v) for v in d.L[0])
    assert (b1, b2) == (200.765, 10126.885225)
    eq = design_dict(d, st)["eso_equivalent"][0]
    assert eq["gains"] == pytest.approx([b1, b2, b2 / 0.01], rel=1e-15)
    # its poles are the implemented estimator's (the d-exogenous set less the outer pair)
    est = sorted((complex(*p) for p in eq["poles"]), key=lambda z: (z.real, z.imag))
    impl = sorted((z for z in st.implemented if abs(z + 2 - 1.5j) > 1e-6 and abs(z + 2 + 1.5j) > 1e-6),
                  key=lambda z: (z.real, z.imag))
    assert np.allclose(est, impl, rtol=1e-9)
    assert eq["bandwidth"] == pytest.approx((b2 / 0.01) ** (1 / 3), rel=1e-12)
    text = design_text(d, st)
    assert "ESO-equivalent (phi; ESO of order lambda + 1): gains l = [200.765, 10126.9, 1.01269e+06]" in text
    # a UDE with measured derivatives: a reduced ESO of d alone at -1/tau
    _, d2, st2 = _quiet(load_design, "srv02", structure="iol_udem")
    assert "reduced (d only" in design_text(d2, st2) and "poles -100, bandwidth 100 rad/s" in \
        design_text(d2, st2)


@pytest.mark.parametrize("plant", ["wing-rock", "srv02"])
def test_eso_at_the_ude_roots_is_the_same_loop(plant):
    """Characteristic-polynomial coefficients within 1e-9 relative (exact arithmetic), against
    the hand product of the outer and estimator polynomials too; and the generated C's
    trajectories (double) on the paper's cases of this design within 1e-9 relative."""
    pf = load_plant_file(plant)
    _, d, _ = _quiet(load_design, plant)
    e = eso_of_ude(d)
    assert e.structure == "observer_iol_eso"
    assert len(eso_poles_of_ude(d)[0]) == 3
    c_ude, c_eso = characteristic_coefficients(d), characteristic_coefficients(e)
    assert coefficient_agreement(c_ude, c_eso) <= 1e-9
    m1, m2 = (sp.Rational(repr(float(v))) for v in d.m[0])
    a0, a1 = (sp.Rational(repr(v)) for v in d.analysis.ude_form.a_bar[0])
    b1, b2 = d.L[0]
    tau = sp.Rational(repr(d.tau[0]))
    s = sp.Symbol("s")
    hand = sp.Poly(sp.expand((s ** 2 + m2 * s + m1)
                             * (s ** 3 + (b1 - a1) * s ** 2 + (b2 - a0 - a1 * b1) * s + b2 / tau)), s)
    assert coefficient_agreement(hand.all_coeffs(), c_ude) <= 1e-12
    cases = [sc for sc in cases_from_table(pf.simulation, pf.plant) if not sc.overrides]
    assert len(cases) >= 3
    sims: dict = {}
    worst = 0.0
    for sc in cases:
        for key, des in (("ude", d), ("eso", e)):
            if (key, sc.plant) not in sims:
                sims[(key, sc.plant)] = Simulator(des, sc.plant)
        a = sims[("ude", sc.plant)].run(sc)
        b = sims[("eso", sc.plant)].run(sc)
        assert a.completed == b.completed == len(a.t)
        worst = max(worst, trajectory_agreement(a, b))
    assert worst <= 1e-9


@pytest.mark.slow
def test_mimo_equivalence_and_paper_realisation():
    """Two outputs (two-link arm) and the paper's realisation: the same closed loop."""
    root = Path(__file__).resolve().parents[1] / "examples"
    pf, d, _ = _quiet(load_design, str(root / "two_link_arm.toml"))
    assert d.plant.m == 2
    e = eso_of_ude(d)
    assert coefficient_agreement(characteristic_coefficients(d), characteristic_coefficients(e)) <= 1e-9
    from dataclasses import replace
    dp = _quiet(design, d.analysis, replace(d.spec, ude={"realisation": "paper"}))
    ep = eso_of_ude(dp)
    assert ep.realisation == "paper" and ep.controller.uses_ref_in_update
    assert coefficient_agreement(characteristic_coefficients(dp), characteristic_coefficients(ep)) <= 1e-9


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("gcc") is None, reason="host gcc missing")
def test_eso_c_builds_strict_and_verifies(tmp_path):
    """Beyond wing-rock: the DC motor (relative degree 3) with an ESO of order 4."""
    from ude_design.codegen.clib import load_controller
    from ude_design.verify.host import VerifySettings, verify_library
    root = Path(__file__).resolve().parents[1] / "examples"
    pf, d, st = _quiet(load_design, str(root / "dc_motor.toml"), structure="observer_iol_eso")
    assert d.analysis.relative_degree == (3,) and len(d.L[0]) == 4
    lib_text = generate_library(d, "double")
    assert "meas_fallback" in lib_text.manifest and lib_text.manifest["meas_fallback"] == "observer prediction"
    assert "ESO gains l =" in lib_text.header
    for prec in ("double", "float"):
        out = tmp_path / prec
        write_library(generate_library(d, prec), out)
        proc = subprocess.run(["gcc", *STRICT, "-c", str(out / "dc_motor.c"), "-I", str(out),
                               "-o", str(tmp_path / f"{prec}.o")], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
    settings = VerifySettings.from_table({"samples": 2000, "duration": 1.0}, d.plant,
                                         simulation_initial_state=None)
    rep = verify_library(d, load_controller(tmp_path / "double"), settings,
                         stable=st.stable["discrete"])
    assert rep.step.passed and rep.step.max_rel_err < 1e-12
