"""iol_tdc: time-delay control, checked against a hand derivation.

For ``lambda = 1``, the plant ``y' = a y + b u`` (``a_bar = a``, ``b0``), sampled exactly
(``phi = e^(aT)``, ``gamma = b (phi - 1)/a``), ``v_k = -m1 y_k`` (regulation), and the
controller state ``[y_(k-1), w_(k-1) = b0 u_(k-1)]``::

    d_hat_k = (y_k - y_(k-1))/T - a y_(k-1) - w_(k-1)
    w_k = b0 u_k = v_k - a y_k - d_hat_k = -c1 y_k + c2 y_(k-1) + w_(k-1)
    c1 = m1 + a + 1/T,  c2 = 1/T + a,  y_(k+1) = phi y_k + g w_k,  g = gamma/b0

On ``[y_k, y_(k-1), w_(k-1)]`` the loop matrix is ``[[phi - g c1, g c2, g], [1, 0, 0],
[-c1, c2, 1]]``; expanding ``det(zI - M)`` along its second row (``c1 - c2 = m1``)::

    det(zI - M) = z [ z^2 - (1 + phi - g c1) z + (phi - g c1 + g m1) ]

At small ``T`` (``phi ~ 1 + aT``, ``g c1 ~ b/b0``) the quadratic tends to
``(z - 1)(z - (1 - b/b0))``: a mode at ``1 - b/b0``, inside the unit circle exactly when
``0 < b/b0 < 2``.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import warnings

import numpy as np
import pytest

from ude_design.design.spec import DesignSpec, design
from ude_design.design.stability import analyze_stability, discrete_closed_loop, loop_verdict
from ude_design.design.structures.iol_tdc import tdc_linear_controller
from ude_design.model.analysis import analyze
from ude_design.model.plant import make_plant

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
          "-Wconversion", "-Wshadow"]
A, B0, M1 = 1.5, 2.0, 5.0


def _quiet(fn, *a, **k):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(*a, **k)


def _first_order(b_true=B0):
    return make_plant("first", states=["y"], inputs=["u"], outputs=["y"],
                      dynamics={"y": "a*y + b*u"}, nominal={"a": A, "b": B0},
                      true={"a": A, "b": b_true})


def _design(T, b_true=B0):
    an = analyze(_first_order(b_true))
    return _quiet(design, an, DesignSpec(structure="iol_tdc", outer={"poles": [-M1]}, sample_time=T))


def _hand_poly(T, b):
    phi = np.exp(A * T)
    g = b * (phi - 1.0) / A / B0
    c1 = M1 + A + 1.0 / T
    return np.array([1.0, -(1.0 + phi - g * c1), phi - g * c1 + g * M1, 0.0])


def _charpoly(M):
    """Coefficients of det(zI - M) by Faddeev-LeVerrier (no eigenvalues)."""
    n = M.shape[0]
    c = np.zeros(n + 1)
    c[0] = 1.0
    Mk = np.zeros((n, n))
    for k in range(1, n + 1):
        Mk = M @ Mk + c[k - 1] * np.eye(n)
        c[k] = -np.trace(M @ Mk) / k
    return c


@pytest.mark.slow
@pytest.mark.parametrize("T", [1e-3, 1e-2])
@pytest.mark.parametrize("ratio", [0.5, 1.0, 1.9, 2.1])
def test_sampled_loop_matches_the_hand_recursion(T, ratio):
    d = _design(T)
    st = _quiet(analyze_stability, d)
    ctrl = st.matrices["controller_nominal"]
    plant = st.matrices["plant_nominal"]
    from dataclasses import replace
    M = discrete_closed_loop(ctrl, replace(plant, B=plant.B * ratio), T, "euler")
    assert M.shape == (3, 3)
    got = _charpoly(M)
    want = _hand_poly(T, ratio * B0)
    assert np.allclose(got, want, rtol=1e-9, atol=1e-9 * np.max(np.abs(want)))
    # the numeric linearisation built from the gains agrees with the symbolic model's
    lin = tdc_linear_controller(d, T)
    for name in ("A", "Bm", "Bu", "C", "Dm", "Dr"):
        assert np.allclose(getattr(lin, name), getattr(st.matrices["controller"], name),
                           rtol=1e-12, atol=1e-9), name


def test_gain_ratio_condition_at_small_T():
    """0 < b/b0 < 2: loop_verdict with the input scaled on both sides of 2, and the mode
    near 1 - b/b0."""
    T = 1e-4
    d = _design(T)
    for ratio, stable in [(0.3, True), (1.0, True), (1.9, True), (2.1, False), (2.5, False)]:
        v = loop_verdict(d, input_scale=ratio)
        assert v.continuous is None and "discrete-time" in v.note
        assert v.discrete is stable, ratio
        assert min(abs(z - (1.0 - ratio)) for z in v.discrete_eigenvalues) < 0.01
    st = _quiet(analyze_stability, d)
    note = [n for n in st.notes if n.startswith("input gain ratio")]
    assert note
    # the rise margin of the sampled loop is the same factor (within the bisection)
    lo, hi = 1.9, 2.1
    edge = next(n for n in st.notes if n.startswith("input gain ratio"))
    ratio_max = float(edge.split("(0, ")[1].split(")")[0])
    assert lo < ratio_max < hi
    assert st.margins["gain_db"] == pytest.approx(20 * np.log10(ratio_max), abs=0.01)


@pytest.mark.slow
def test_only_the_sampled_sets_are_defined():
    from ude_design.report.summary import design_dict, design_text
    d = _design(1e-3, b_true=1.2 * B0)
    st = _quiet(analyze_stability, d)
    for key in ("paper_eq36", "implemented", "implemented_nominal_plant", "implemented_true_plant"):
        assert getattr(st, key) is None and st.stable[key] is None
        assert "discrete-time" in st.not_defined[key] or "iol_tdc" in st.not_defined[key]
    assert st.verdict_sets == ("discrete_nominal_plant", "discrete_true_plant")
    assert st.stable["discrete_true_plant"] is True
    body = json.loads(json.dumps(design_dict(d, st)))
    assert body["eigenvalues"]["implemented"] is None and body["stable"]["implemented"] is None
    assert "discrete-time scheme" in body["not_defined"]["implemented_nominal_plant"]
    text = design_text(d, st)
    assert "implemented, nominal plant" in text and "(not defined: iol_tdc is a discrete-time" in text
    # the true plant's mode 1 - b/b0 (b/b0 = 1.2) is in its sampled set
    assert min(abs(z - (1 - 1.2)) for z in st.discrete_true_plant) < 0.02
    assert set(st.max_stable_sample_time) == {"euler"} and st.recommended_sample_time is None


@pytest.mark.slow
def test_sampled_margins_against_closing_the_loop_with_a_gain():
    """Gain margins of the sampled loop (wing-rock under TDC): the loop gain scaled by the
    margin factor puts an eigenvalue on the unit circle (a second method)."""
    from ude_design.design.stability import discrete_loop_at_input
    from ude_design.pipeline import load_design
    _, d, st = _quiet(load_design, "wing-rock", structure="iol_tdc")
    L = discrete_loop_at_input(st.matrices["controller_nominal"], st.matrices["plant_nominal"],
                               d.sample_time, "euler", 0)

    def rho(k):
        return max(abs(np.linalg.eigvals(L.A - k * L.B @ L.C)))
    up = 10 ** (st.margins["gain_db"] / 20)
    down = 10 ** (-st.margins["gain_reduction_db"] / 20)
    assert rho(up * 0.999) < 1 < rho(up * 1.001)
    assert rho(down * 1.001) < 1 < rho(down * 0.999)
    assert 0 < st.margins["delay_s"] < 2 * d.sample_time      # TDC: under a sample's delay
    names = {c["name"]: c for c in st.checks}
    assert names["delay_margin_samples"]["passed"] is False


@pytest.mark.slow
def test_generated_c_by_hand(tmp_path):
    """init gives d_hat_0 = 0; then d_hat is the forward difference of the measurements
    minus the model with the applied input, one sample late."""
    if shutil.which("gcc") is None:
        pytest.skip("host gcc missing")
    from ude_design.codegen.clib import load_controller
    from ude_design.codegen.export import generate_library, write_library
    T = 1e-3
    d = _design(T)
    for prec in ("double", "float"):
        write_library(generate_library(d, prec), tmp_path / prec)
        proc = subprocess.run(["gcc", *STRICT, "-c", str(tmp_path / prec / "first.c"), "-I",
                               str(tmp_path / prec), "-o", str(tmp_path / f"{prec}.o")],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
    man = json.loads((tmp_path / "double" / "manifest.json").read_text())
    assert man["structure"] == "iol_tdc" and man["meas_fallback"] == "last good measurement"
    assert man["nstate"] == 2 and man["nmeas"] == 1
    ctl = load_controller(tmp_path / "double")
    ys = [0.3, 0.31, 0.305, 0.29]
    assert ctl.init([ys[0]]) == 0
    u_prev = None
    for k, y in enumerate(ys):
        rc, u, dh = ctl.step([y], [0.0, 0.0])
        assert rc == 0
        if k == 0:
            assert dh[0] == 0.0
        else:
            want = (y - ys[k - 1]) / T - A * ys[k - 1] - B0 * u_prev
            assert dh[0] == pytest.approx(want, rel=1e-12, abs=1e-9)
        assert u[0] == pytest.approx((-M1 * y - A * y - dh[0]) / B0, rel=1e-12, abs=1e-12)
        u_prev = u[0]
