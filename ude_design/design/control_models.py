"""python-control models of a design: :func:`to_control`.

Each model is the design linearised where its loop rests: at the closed loop's
equilibrium with the nominal plant (``plant="nominal"``, the operating point) or
with the true plant (``plant="true"``, ``[plant.true]``), the same point and the same
matrices as the stability analysis (:func:`ude_design.design.stability.analyze_stability`,
its ``*_nominal_plant`` and ``*_true_plant`` sets). ``sampled=True`` gives the
discrete-time model with ``dt`` = the sample time: the plant held by a zero-order
hold and the controller as the C computes it (``[design].discretization``), the loop
whose eigenvalues are the ``discrete_*`` sets. A discrete-time structure (``iol_tdc``,
an exact discrete design) has only the sampled models.

Signals are named (``docs/design.md``, "python-control models"): the plant's states,
inputs and outputs by their names in the plant file; what the controller measures by
the state names, the output names, or ``<y>``, ``<y>_d1``, ... (the output and its
derivatives), as the structure measures; the reference entries ``r_<y>``,
``r_<y>_d1``, ...; the controller's states ``s0``, ``s1``, ...

The nonlinear sampled-data loop itself (plant simulated, controller stepped) is
:func:`ude_design.sim.interop.closed_loop_iosystem`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import control
import numpy as np
import sympy as sp

from ..errors import DesignError, require
from . import structures
from .discretize import numeric_pair
from .linear import closed_loop, linear_controller_at, linear_plant_at
from .stability import _sampled_parts, discrete_loop_at_input, loop_at_input

if TYPE_CHECKING:
    from .spec import Design

__all__ = ["KINDS", "to_control"]

#: The models :func:`to_control` makes.
KINDS = ("closed_loop", "loop_at_input", "controller", "plant")


def _names(design, ctrl) -> dict:
    """Signal names of the plant and the controller (module docstring)."""
    plant, an = design.plant, design.analysis
    states = [str(s) for s in plant.states]
    inputs = [str(u) for u in plant.inputs]
    outputs = [str(y) for y in plant.output_names]
    measures = structures.of(design).measures
    if measures == "states":
        meas = list(states)
    elif measures == "outputs":
        meas = list(outputs)
    else:
        meas = [y if k == 0 else f"{y}_d{k}"
                for y, lam in zip(outputs, an.relative_degree) for k in range(lam)]
    nref = ctrl.Br.shape[1]
    per = [f"r_{y}" if k == 0 else f"r_{y}_d{k}"
           for y, lam in zip(outputs, an.relative_degree) for k in range(lam + 1)]
    refs = per if len(per) == nref else [f"r{i}" for i in range(nref)]
    if len(meas) != ctrl.Bm.shape[1]:
        meas = [f"meas{i}" for i in range(ctrl.Bm.shape[1])]
    return {"states": states, "inputs": inputs, "outputs": outputs, "meas": meas, "ref": refs,
            "ctrl_states": [f"s{i}" for i in range(ctrl.A.shape[0])]}


def _output_matrix(design, which: str, x) -> np.ndarray:
    """``dy/dx`` at the plant state ``x`` (the ``which`` plant's parameters)."""
    from ..model.equilibrium import parameter_values
    plant = design.plant
    subs = parameter_values(plant, which, t=0.0)
    at = dict(zip(plant.states, (float(v) for v in x)))
    J = sp.Matrix([sp.sympify(o) for o in plant.outputs]).jacobian(sp.Matrix(plant.states))
    return np.array(J.xreplace(subs).xreplace(at).evalf(30).tolist(), dtype=float).reshape(
        len(plant.outputs), plant.n)


def to_control(design: Design, kind: str = "closed_loop", *, plant: str = "nominal",
               sampled: bool = False, input: int | str = 0) -> control.StateSpace:
    """A python-control ``StateSpace`` of the design, linearised (module docstring).

    Parameters
    ----------
    design : Design
        From :func:`ude_design.design.design` (or :func:`ude_design.load_design`).
    kind : str
        ``"closed_loop"``: reference entries to ``[y; u]`` (states ``[x; s]``);
        ``"loop_at_input"``: the loop broken at plant input ``input``, the other inputs
        closed, in the negative-feedback convention ``L`` (input ``<u>_in``, the signal
        entering the plant there; output ``<u>_out``, minus the control the controller
        computes; ``control.feedback(L, 1)`` closes it again);
        ``"controller"``: ``[meas; ref]`` to ``u``, its own control fed back
        (``u_applied = u``); ``"plant"``: ``u`` to the measured signals ``meas``.
    plant : str
        ``"nominal"`` (the design model at its operating point) or ``"true"`` (the
        ``[plant.true]`` parameters at the true loop's equilibrium).
    sampled : bool
        The discrete-time model, ``dt`` = the sample time (the only one of a
        discrete-time structure such as ``iol_tdc``).
    input : int or str
        ``kind="loop_at_input"``: the plant input, by index or name.

    Returns
    -------
    control.StateSpace

    Raises
    ------
    DesignError
        An unknown ``kind``, ``plant`` or ``input``; a continuous-time model of a
        discrete-time structure.
    """
    from .equilibrium import ControllerFunctions, loop_equilibrium
    from .spec import Design
    require(design, Design, "design", DesignError, "Design (from ude_design.design.design)")
    if kind not in KINDS:
        raise DesignError(f"to_control: kind={kind!r} is not one of " + ", ".join(KINDS))
    if plant not in ("nominal", "true"):
        raise DesignError(f"to_control: plant={plant!r} is not 'nominal' or 'true'")
    if not isinstance(sampled, bool):
        raise DesignError(f"to_control: sampled={sampled!r} is not True or False")
    if not sampled and kind != "plant" and (structures.of(design).discrete_native
                                            or design.discretization == "exact"):
        raise DesignError(f"to_control: {design.structure} ({design.discretization}) is a "
                          "discrete-time controller; use sampled=True")
    fns = ControllerFunctions(design)
    point = loop_equilibrium(design, plant, ctrl=fns)
    ctrl = linear_controller_at(design, point, fns)
    p = linear_plant_at(design, point)
    nm = _names(design, ctrl)
    T = design.sample_time if sampled else 0
    method = design.discretization
    tag = f"{design.name}_{kind}_{plant}" + ("_sampled" if sampled else "")
    n, nu = p.B.shape
    ns = ctrl.A.shape[0]
    # a computation delay: the sampled loop holds u one sample (held states <u>_held)
    dly = design.computation_delay if sampled else 0
    held = [f"{u}_held" for u in nm["inputs"]] if dly else []

    if kind == "plant":
        if sampled:
            Phi, Gam, _, _ = _sampled_parts(ctrl, p, T, method)
            A, B = Phi, Gam
        else:
            A, B = p.A, p.B
        return control.ss(A, B, p.M, np.zeros((p.M.shape[0], nu)), T, inputs=nm["inputs"],
                          outputs=nm["meas"], states=nm["states"], name=tag)

    if kind == "loop_at_input":
        j = input
        if isinstance(j, str):
            if j not in nm["inputs"]:
                raise DesignError(f"to_control: input={j!r} is not an input of {design.name} "
                                  f"({', '.join(nm['inputs'])})")
            j = nm["inputs"].index(j)
        if isinstance(j, bool) or not isinstance(j, (int, np.integer)) or not 0 <= j < nu:
            raise DesignError(f"to_control: input={input!r} is not an input index 0..{nu - 1} "
                              "or name")
        L = (discrete_loop_at_input(ctrl, p, T, method, int(j), dly) if sampled
             else loop_at_input(ctrl, p, int(j)))
        u = nm["inputs"][j]
        return control.ss(L.A, L.B, L.C, L.D, T, inputs=[f"{u}_in"], outputs=[f"{u}_out"],
                          states=nm["states"] + nm["ctrl_states"] + held, name=tag)

    # the controller with its own control fed back: s' = Ak s + Bkm meas + Bkr ref
    if sampled and ns:
        Ad, Bd = numeric_pair(ctrl.A, T, method)
        Ak, Bkm, Bkr = (Ad + Bd @ ctrl.Bu @ ctrl.C, Bd @ (ctrl.Bm + ctrl.Bu @ ctrl.Dm),
                        Bd @ (ctrl.Br + ctrl.Bu @ ctrl.Dr))
    else:
        Ak, Bkm, Bkr = (ctrl.A + ctrl.Bu @ ctrl.C, ctrl.Bm + ctrl.Bu @ ctrl.Dm,
                        ctrl.Br + ctrl.Bu @ ctrl.Dr)
    if kind == "controller":
        return control.ss(Ak, np.hstack([Bkm, Bkr]), ctrl.C, np.hstack([ctrl.Dm, ctrl.Dr]), T,
                          inputs=nm["meas"] + nm["ref"], outputs=nm["inputs"],
                          states=nm["ctrl_states"], name=tag)

    # closed_loop: [x; s] ([x; s; held u] with a computation delay), input ref, outputs [y; u]
    if sampled and dly:
        Phi, Gam, _, _ = _sampled_parts(ctrl, p, T, method)
        Acl = np.block([[Phi, np.zeros((n, ns)), Gam],
                        [Bkm @ p.M, Ak, np.zeros((ns, nu))],
                        [ctrl.Dm @ p.M, ctrl.C, np.zeros((nu, nu))]])
        Bcl = np.vstack([np.zeros((n, ctrl.Dr.shape[1])), Bkr, ctrl.Dr])
    elif sampled:
        Phi, Gam, _, _ = _sampled_parts(ctrl, p, T, method)
        Acl = np.vstack([np.hstack([Phi + Gam @ ctrl.Dm @ p.M, Gam @ ctrl.C]),
                         np.hstack([Bkm @ p.M, Ak])])
        Bcl = np.vstack([Gam @ ctrl.Dr, Bkr])
    else:
        Acl = closed_loop(ctrl, p)
        Bcl = np.vstack([p.B @ ctrl.Dr, Bkr])
    Cy = _output_matrix(design, plant, point.x)
    Ccl = np.vstack([np.hstack([Cy, np.zeros((Cy.shape[0], ns))]),
                     np.hstack([ctrl.Dm @ p.M, ctrl.C])])
    Dcl = np.vstack([np.zeros((Cy.shape[0], Bcl.shape[1])), ctrl.Dr])
    if dly:                         # outputs [y; the u the plant gets]
        Ccl = np.block([[Cy, np.zeros((Cy.shape[0], ns + nu))],
                        [np.zeros((nu, n + ns)), np.eye(nu)]])
        Dcl = np.zeros((Ccl.shape[0], Bcl.shape[1]))
    return control.ss(Acl, Bcl, Ccl, Dcl, T, inputs=nm["ref"],
                      outputs=nm["outputs"] + nm["inputs"],
                      states=nm["states"] + nm["ctrl_states"] + held, name=tag)
