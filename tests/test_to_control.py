"""ude_design.to_control: python-control models of a design, checked by independent
computations (a hand linearisation and its closed-form zero-order hold; python-control's
own interconnection of the plant and the controller; the loop broken at the input
closed again)."""

import warnings

import control
import numpy as np
import pytest

from ude_design import to_control as _to_control
from ude_design.errors import DesignError
from ude_design.pipeline import load_design

from spectra import assert_same_eigs

# x1' = x2, x2' = -a sin(x1) + b u: at x = 0, A = [[0, 1], [-a, 0]], B = [[0], [b]]
PENDULUM = """
name = "pendulum"
[plant]
states = ["q", "w"]
inputs = ["tq"]
outputs = ["q"]
operating_point = { q = 0.0, w = 0.0 }
[plant.dynamics]
q = "w"
w = "-a*sin(q) + b*tq"
[plant.nominal]
a = 9.0
b = 2.0
[plant.true]
a = 9.0
b = 2.5
[design]
structure = "observer_iol_udem"
outer = { poles = [-4.0, -5.0] }
observer = { poles = [-40.0, -40.0] }
sample_time = 0.01
# Euler: most checks here are of the continuous models, which an exact design does not
# have (its sampled-only models are checked in test_a_discrete_time_structure_...)
discretization = "euler"
"""
A_, B_, T_ = 9.0, 2.0, 0.01
_MODELS: dict = {}


def to_control(design, kind="closed_loop", **kw):
    """``ude_design.to_control``, each model made once for the module (they are
    immutable; each call finds the loop's equilibrium and builds the CasADi functions)."""
    key = (id(design), kind, tuple(sorted(kw.items())))
    if key not in _MODELS:
        _MODELS[key] = (design, _to_control(design, kind, **kw))
    return _MODELS[key][1]


@pytest.fixture(scope="module")
def pendulum(tmp_path_factory):
    path = tmp_path_factory.mktemp("pendulum") / "pendulum.toml"
    path.write_text(PENDULUM)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_design(str(path))


@pytest.fixture(scope="module")
def dc_motor(builtin_design):
    from pathlib import Path
    return builtin_design(Path(__file__).resolve().parents[1] / "examples" / "dc_motor.toml")


def test_the_plant_is_the_hand_linearisation_and_its_zero_order_hold(pendulum):
    _, d, _ = pendulum
    P = to_control(d, "plant")
    assert np.allclose(P.A, [[0, 1], [-A_, 0]], rtol=0, atol=1e-12)
    assert np.allclose(P.B, [[0], [B_]], rtol=0, atol=1e-12)
    assert P.input_labels == ["tq"] and P.state_labels == ["q", "w"] and P.dt == 0
    Pt = to_control(d, "plant", plant="true")
    assert np.allclose(Pt.B, [[0], [2.5]], rtol=0, atol=1e-12)
    # the oscillator's exact ZOH: Phi = [[c, s/w], [-w s, c]], Gam = b [(1 - c)/w^2, s/w]
    w = np.sqrt(A_)
    c, s = np.cos(w * T_), np.sin(w * T_)
    Pd = to_control(d, "plant", sampled=True)
    assert Pd.dt == T_
    assert np.allclose(Pd.A, [[c, s / w], [-w * s, c]], rtol=1e-12, atol=1e-14)
    assert np.allclose(Pd.B, [[B_ * (1 - c) / w**2], [B_ * s / w]], rtol=1e-12, atol=1e-16)


@pytest.mark.parametrize("sampled", [False, True])
@pytest.mark.parametrize("which", ["nominal", "true"])
def test_the_closed_loop_is_plant_and_controller_interconnected(pendulum, dc_motor, sampled, which):
    """python-control connects the plant model and the controller model by their signal
    names; the result has the closed loop's poles and its frequency response ref -> u."""
    for _, d, _ in (pendulum, dc_motor):
        P = to_control(d, "plant", plant=which, sampled=sampled)
        K = to_control(d, "controller", plant=which, sampled=sampled)
        CL = to_control(d, "closed_loop", plant=which, sampled=sampled)
        u = P.input_labels
        assert CL.input_labels == [n for n in K.input_labels if n.startswith("r_")]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            IC = control.interconnect([P, K], inplist=CL.input_labels, outlist=u,
                                      dt=CL.dt)
        assert_same_eigs(control.poles(IC), control.poles(CL), rel=1e-7)
        rows = [CL.output_labels.index(n) for n in u]
        for wk in (0.5, 5.0, 50.0):     # the pendulum's u has a zero at its 3 rad/s
            z = np.exp(1j * wk * d.sample_time) if sampled else 1j * wk
            got = CL(z)[rows]
            want = IC(z)
            assert np.allclose(got, want, rtol=1e-6, atol=1e-9 * np.max(np.abs(CL(z))))


@pytest.mark.parametrize("sampled", [False, True])
def test_the_loop_at_the_input_closed_again_is_the_closed_loop(pendulum, dc_motor, sampled):
    for _, d, st in (pendulum, dc_motor):
        L = to_control(d, "loop_at_input", sampled=sampled, input=d.plant.inputs[0].name)
        assert L.input_labels == [f"{d.plant.inputs[0]}_in"] and L.dt == (d.sample_time if sampled else 0)
        closed = control.feedback(L, 1)
        want = st.discrete_nominal_plant if sampled else st.implemented_nominal_plant
        assert_same_eigs(control.poles(closed), want, rel=1e-7)


def test_the_closed_loop_poles_are_the_stability_sets(pendulum):
    _, d, st = pendulum
    for sampled, key in ((False, "implemented"), (True, "discrete")):
        for which in ("nominal", "true"):
            cl = to_control(d, plant=which, sampled=sampled)
            assert_same_eigs(control.poles(cl), getattr(st, f"{key}_{which}_plant"), rel=1e-7)
    # a step of the reference entries (q, q', q'') = (1, 0, 0) settles at q = 1
    cl = to_control(d)
    assert abs(control.dcgain(cl)[0, 0] - 1.0) < 1e-9


@pytest.mark.parametrize("case", ["iol_tdc", "exact"])
def test_a_discrete_time_structure_has_only_sampled_models(builtin_design, tmp_path, case):
    if case == "iol_tdc":
        _, d, st = builtin_design("wing-rock", structure="iol_tdc")
    else:                                       # an exact observer_iol_udem design
        path = tmp_path / "pendulum.toml"
        path.write_text(PENDULUM.replace('discretization = "euler"', 'discretization = "exact"'))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _, d, st = load_design(str(path))
        assert d.discretization == "exact"
    with pytest.raises(DesignError, match="sampled=True"):
        _to_control(d)
    cl = to_control(d, sampled=True)
    assert cl.dt == d.sample_time
    assert_same_eigs(control.poles(cl), st.discrete_nominal_plant, rel=1e-7)


@pytest.mark.parametrize("kw,match", [
    (dict(kind="open_loop"), "kind='open_loop' is not one of closed_loop"),
    (dict(plant="real"), "plant='real' is not 'nominal' or 'true'"),
    (dict(kind="loop_at_input", input=3), "input=3 is not an input index 0..0"),
    (dict(kind="loop_at_input", input="v"), "input='v' is not an input of pendulum"),
])
def test_bad_arguments_are_named(pendulum, kw, match):
    with pytest.raises(DesignError, match=match):
        _to_control(pendulum[1], **kw)
