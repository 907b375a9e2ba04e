"""Linear models at the operating point: controller, plants, interconnections.

The controller of :mod:`ude_design.design.controller` linearised about its operating
point (``meas``, ``ref = y0`` with zero derivatives, ``u_applied = u0``,
``s = init(meas)``)::

    ds' = A_c ds + B_m dmeas + B_r dref + B_u dua
    du  = C_u ds + D_m dmeas + D_r dref

Plants are ``(A, B, M)`` with ``dmeas = M dx``:

* ``ude_form``: the UDE form (eqs. 20, 26) per output, ``ybar_i' = A_p,i ybar_i +
  e_lam (B0 u)_i`` with ``d`` exogenous (zero); for the structures that invert the
  nominal model (``iol``, ``iol_ude``) the nominal model, whose IOL uncertainty
  (eq. 9) is then zero;
* ``nominal`` and ``true``: the plant models linearised at the operating point
  (``t = 0``), measured as the structure measures.

:func:`linear_plant_at` and :func:`linear_controller_at` linearise at the loop's
own equilibrium (:func:`~ude_design.design.equilibrium.loop_equilibrium`), which
is what the verdict sets use: the true plant rests at another ``x`` and ``u`` than
the operating point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from ..model.plant import TIME
from ..model.program import Program
from . import structures

__all__ = ["LinearController", "LinearPlant", "linear_controller", "linear_plant",
           "linear_controller_at", "linear_plant_at", "closed_loop", "operating_measurement",
           "operating_reference"]


@dataclass(frozen=True)
class LinearController:
    A: np.ndarray
    Bm: np.ndarray
    Br: np.ndarray
    Bu: np.ndarray
    C: np.ndarray
    Dm: np.ndarray
    Dr: np.ndarray


@dataclass(frozen=True)
class LinearPlant:
    A: np.ndarray
    B: np.ndarray
    M: np.ndarray
    kind: str


def _np(M: sp.Matrix, rows: int, cols: int) -> np.ndarray:
    if rows == 0 or cols == 0:
        return np.zeros((rows, cols))
    return np.array(M.evalf(30).tolist(), dtype=float).reshape(rows, cols)


def operating_measurement(design) -> list:
    """``meas`` at the operating point (nominal model)."""
    an = design.analysis
    plant = an.plant
    x0 = dict(zip(plant.states, plant.operating_point))
    measures = structures.of(design).measures
    if measures == "states":
        return [float(v) for v in plant.operating_point]
    if measures == "output_derivatives":
        return [float(sp.sympify(e).xreplace(x0)) for e in an.xi.inline()]
    return [float(sp.sympify(e).xreplace(x0).xreplace(dict(plant.nominal))) for e in plant.outputs]


def operating_reference(design) -> list:
    """``ref`` at the operating point: each output's value there, derivatives 0."""
    plant = design.plant
    y0 = [float(sp.sympify(e).xreplace(dict(zip(plant.states, plant.operating_point)))
                .xreplace(dict(plant.nominal))) for e in plant.outputs]
    out = []
    for i, lam in enumerate(design.analysis.relative_degree):
        out += [y0[i]] + [0.0] * lam
    return out


def _operating_subs(design) -> dict:
    c = design.controller
    plant = design.plant
    meas0 = operating_measurement(design)
    subs = dict(zip(c.meas, [sp.Float(v) for v in meas0]))
    s0 = [sp.sympify(e).xreplace(subs) for e in c.init_expressions()]
    subs.update(zip(c.s, s0))
    subs.update(zip(c.ref, [sp.Float(v) for v in operating_reference(design)]))
    subs.update(zip(c.ua, plant.operating_input))
    return subs


def linear_controller(design) -> LinearController:
    c = design.controller
    prog = Program(c.base.assignments, tuple(c.u) + tuple(c.sdot)).pruned()
    exprs = prog.inline()
    nu = len(c.u)
    u = sp.Matrix(exprs[:nu])
    f = sp.Matrix(exprs[nu:]) if c.nstate else sp.zeros(0, 1)
    subs = _operating_subs(design)

    def jac(vec, syms):
        if vec.rows == 0 or len(syms) == 0:
            return np.zeros((vec.rows, len(syms)))
        J = vec.jacobian(sp.Matrix(syms)).xreplace(subs)
        return _np(J, vec.rows, len(syms))

    ns = c.nstate
    return LinearController(
        A=jac(f, c.s).reshape(ns, ns), Bm=jac(f, c.meas).reshape(ns, len(c.meas)),
        Br=jac(f, c.ref).reshape(ns, len(c.ref)), Bu=jac(f, c.ua).reshape(ns, nu),
        C=jac(u, c.s).reshape(nu, ns), Dm=jac(u, c.meas), Dr=jac(u, c.ref))


def linear_plant(design, kind: str) -> LinearPlant:
    """``kind``: ``"ude_form"``, ``"nominal"`` or ``"true"`` (module docstring)."""
    an = design.analysis
    plant = an.plant
    lams = an.relative_degree
    m = plant.m
    st = structures.of(design)
    if kind == "ude_form" and st.model == "ude_form":
        n = sum(lams)
        A = np.zeros((n, n))
        B = np.zeros((n, m))
        B0 = np.array(an.ude_form.b0, float)
        off = 0
        for i, lam in enumerate(lams):
            for k in range(lam - 1):
                A[off + k, off + k + 1] = 1.0
            A[off + lam - 1, off:off + lam] = an.ude_form.a_bar[i]
            B[off + lam - 1, :] = B0[i, :]
            off += lam
        if st.measures == "output_derivatives":
            M = np.eye(n)
        elif st.measures == "outputs":
            M = np.zeros((m, n))
            off = 0
            for i, lam in enumerate(lams):
                M[i, off] = 1.0
                off += lam
        else:
            raise ValueError(f"{design.structure}: the UDE form does not hold the states it measures")
        return LinearPlant(A, B, M, kind)
    which = "true" if kind == "true" else "nominal"
    lin = an.linearization_true if which == "true" else an.linearization
    A, B, C = np.asarray(lin.A, float), np.asarray(lin.B, float), np.asarray(lin.C, float)
    if st.measures == "states":
        M = np.eye(plant.n)
    elif st.measures == "output_derivatives":
        xi = an.xi_true if which == "true" else an.xi
        exprs = sp.Matrix(xi.inline())
        subs = dict(zip(plant.states, plant.operating_point))
        subs[TIME] = sp.Integer(0)
        J = exprs.jacobian(sp.Matrix(plant.states)).xreplace(subs)
        M = _np(J, exprs.rows, plant.n)
    else:
        M = C
    return LinearPlant(A, B, M, kind)


def closed_loop(ctrl: LinearController, plant: LinearPlant) -> np.ndarray:
    """Continuous closed-loop matrix on ``[dx; ds]`` with ``u_applied = u``."""
    A, B, M = plant.A, plant.B, plant.M
    top = np.hstack([A + B @ ctrl.Dm @ M, B @ ctrl.C])
    bot = np.hstack([(ctrl.Bm + ctrl.Bu @ ctrl.Dm) @ M, ctrl.A + ctrl.Bu @ ctrl.C])
    return np.vstack([top, bot])


def linear_controller_at(design, point, ctrl=None) -> LinearController:
    """The controller linearised at a :class:`~ude_design.design.equilibrium.LoopPoint`."""
    from .equilibrium import ControllerFunctions
    ctrl = ctrl or ControllerFunctions(design)
    A, Bm, Br, Bu, C, Dm, Dr = ctrl.jacobians(np.array(point.s, float), np.array(point.meas, float),
                                              np.array(point.ref, float), np.array(point.u, float))
    return LinearController(A=A, Bm=Bm, Br=Br, Bu=Bu, C=C, Dm=Dm, Dr=Dr)


def linear_plant_at(design, point, *, values=None, input_scale: float = 1.0, plant_fns=None,
                    meas_fn=None) -> LinearPlant:
    """The plant (``point.which``, ``values``, ``input_scale``) linearised at ``point``."""
    from ..model.equilibrium import plant_functions
    from .equilibrium import measurement_function
    pf = plant_fns or plant_functions(design.plant, point.which, values=values,
                                      input_scale=input_scale)
    mf = meas_fn or measurement_function(design, point.which, values=values)
    x = np.array(point.x, float)
    A, B, _ = pf.jacobians(x, np.array(point.u, float))
    M = np.array(mf(x)[1], float)
    return LinearPlant(A, B, M, point.which)
