"""The closed loop's own equilibrium, with the nominal or the true plant.

A stability verdict linearises the loop where it comes to rest. With the
nominal model that is the operating point ``(x0, u0)`` (the analysis made sure
it is an equilibrium). The true plant needs another input, and often other
states, to hold the outputs at ``y0``; a loop without integral action (``iol``)
does not even hold ``y0``. So the equilibrium is solved for the whole loop::

    F(x, u) = 0,   s' = sdot(s, meas(x), r0, u) = 0,   u = u(s, meas(x), r0)

in the unknowns ``(x, s)`` (``n + nstate`` equations), ``r0`` the operating
reference (outputs at ``y0``, derivatives zero). The continuous controller model
of :mod:`ude_design.design.controller` is evaluated through CasADi. The start is
the plant equilibrium holding ``y0`` (:func:`~ude_design.model.equilibrium.output_equilibrium`)
and the controller state that holds it (least squares).

A time-varying true plant (wing-rock's eq. 55) has no equilibrium; it is frozen
at ``t = 0`` (``frozen = True``) and a verdict on it can only warn.

Parameter overrides (``values``, name -> number) and a factor on the input
matrix (``input_scale``) describe a perturbed true plant, as the robustness
campaign draws them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np
import sympy as sp

from ..model.bridge import to_casadi
from ..model.equilibrium import (PlantFunctions, output_equilibrium, parameter_values,
                                 plant_functions)
from ..model.program import Program
from ..model.scales import input_scales, state_scales
from . import structures

__all__ = ["LoopPoint", "ControllerFunctions", "controller_functions", "measurement_function",
           "loop_equilibrium"]


@dataclass(frozen=True)
class LoopPoint:
    """Where the loop rests: plant ``x, u``, controller ``s``, measurement and reference.

    ``found`` is False when no equilibrium was found near the operating point
    (the fields then hold the operating point); ``frozen`` when the plant is
    time-varying and was frozen at ``t = 0``.
    """

    x: tuple
    u: tuple
    s: tuple
    meas: tuple
    ref: tuple
    found: bool
    frozen: bool
    which: str
    note: str = ""


class ControllerFunctions:
    """The continuous controller ``u(s, meas, ref)``, ``sdot(s, meas, ref, ua)`` and Jacobians."""

    def __init__(self, design):
        c = design.controller
        self.nstate, self.nmeas, self.nref, self.nu = c.nstate, len(c.meas), len(c.ref), len(c.u)
        s = ca.SX.sym("s", self.nstate)
        m = ca.SX.sym("m", self.nmeas)
        r = ca.SX.sym("r", self.nref)
        ua = ca.SX.sym("ua", self.nu)
        syms = {**{v: s[i] for i, v in enumerate(c.s)}, **{v: m[i] for i, v in enumerate(c.meas)},
                **{v: r[i] for i, v in enumerate(c.ref)}, **{v: ua[i] for i, v in enumerate(c.ua)}}
        prog = Program(c.base.assignments, tuple(c.u) + tuple(c.sdot)).pruned()
        outs = to_casadi(None, syms, program=prog)
        u = ca.vertcat(*outs[:self.nu])
        f = ca.vertcat(*outs[self.nu:]) if self.nstate else ca.SX(0, 1)
        self.fn = ca.Function("ctrl", [s, m, r, ua], [u, f])
        self.jac = ca.Function("ctrl_jac", [s, m, r, ua],
                               [ca.jacobian(f, s), ca.jacobian(f, m), ca.jacobian(f, r), ca.jacobian(f, ua),
                                ca.jacobian(u, s), ca.jacobian(u, m), ca.jacobian(u, r)])
        self.init = c.init_expressions()
        self.meas_syms = c.meas

    def __call__(self, s, meas, ref, ua):
        u, f = self.fn(s, meas, ref, ua)
        return np.array(u, float).ravel(), np.array(f, float).ravel()

    def jacobians(self, s, meas, ref, ua):
        """``(A, Bm, Br, Bu, C, Dm, Dr)`` of :class:`~ude_design.design.linear.LinearController`."""
        out = self.jac(s, meas, ref, ua)
        shapes = [(self.nstate, self.nstate), (self.nstate, self.nmeas), (self.nstate, self.nref),
                  (self.nstate, self.nu), (self.nu, self.nstate), (self.nu, self.nmeas),
                  (self.nu, self.nref)]
        return tuple(np.array(v, float).reshape(sh) for v, sh in zip(out, shapes))

    def initial_state(self, meas) -> np.ndarray:
        subs = {sym: sp.Float(float(v)) for sym, v in zip(self.meas_syms, meas)}
        return np.array([float(sp.sympify(e).xreplace(subs)) for e in self.init], float)


def controller_functions(design) -> ControllerFunctions:
    """:class:`ControllerFunctions` of a design."""
    return ControllerFunctions(design)


def measurement_function(design, which: str = "nominal", *, values: Mapping | None = None,
                         t: float = 0.0) -> ca.Function:
    """``meas(x)`` as the structure measures the plant, and its Jacobian (CasADi).

    The states, the output derivatives ``L_f^k c``, ``k < lambda``, or the outputs
    (the structure's ``measures``), with the parameters of ``which`` (overridden by
    ``values``) and ``t`` frozen.
    """
    plant = design.plant
    an = design.analysis
    subs = parameter_values(plant, which, values=values, t=t)
    x = ca.SX.sym("x", plant.n)
    syms = {s: x[i] for i, s in enumerate(plant.states)}
    measures = structures.of(design).measures
    if measures == "states":
        vals = [x[i] for i in range(plant.n)]
    elif measures == "output_derivatives":
        vals = []
        for chain, lam in zip(an.lie, an.relative_degree):
            prog = chain.xreplace(subs)
            vals += to_casadi(list(prog.results[:lam]), syms, program=prog)
    else:
        vals = to_casadi([sp.sympify(o).xreplace(subs) for o in plant.outputs], syms)
    mv = ca.vertcat(*vals)
    return ca.Function("meas", [x], [mv, ca.jacobian(mv, x)])


def _operating_reference(design) -> np.ndarray:
    plant = design.plant
    x0 = dict(zip(plant.states, plant.operating_point))
    y0 = [float(sp.sympify(o).xreplace(x0).xreplace(dict(plant.nominal))) for o in plant.outputs]
    out = []
    for i, lam in enumerate(design.analysis.relative_degree):
        out += [y0[i]] + [0.0] * lam
    return np.array(out)


def loop_equilibrium(design, which: str = "nominal", *, values: Mapping | None = None,
                     input_scale: float = 1.0, plant_fns: PlantFunctions | None = None,
                     ctrl: ControllerFunctions | None = None, iterations: int = 60) -> LoopPoint:
    """The closed loop's equilibrium with the ``which`` plant (module docstring)."""
    plant = design.plant
    n, m = plant.n, plant.m
    frozen = which == "true" and plant.time_varying
    pf = plant_fns or plant_functions(plant, which, values=values, input_scale=input_scale)
    ctrl = ctrl or ControllerFunctions(design)
    meas_fn = measurement_function(design, which, values=values)
    r0 = _operating_reference(design)
    x0 = np.array([float(v) for v in plant.operating_point])
    u0 = np.array([float(v) for v in plant.operating_input])
    _, _, _, y0, _ = pf.evaluate(x0, u0)
    y_nom = np.array([r0[sum(lam + 1 for lam in design.analysis.relative_degree[:i])]
                      for i in range(m)])
    guess = output_equilibrium(pf, y_nom, x0, u0)
    xg = np.array(guess.x) if guess.found else x0
    ug = np.array(guess.u) if guess.found else u0
    ns = ctrl.nstate

    def meas_of(x):
        mv, J = meas_fn(x)
        return np.array(mv, float).ravel(), np.array(J, float)

    # controller state that holds ug: s' = 0 and u(s) = ug (least squares, Gauss-Newton)
    mg, _ = meas_of(xg)
    s = ctrl.initial_state(mg) if ns else np.zeros(0)
    for _ in range(20):
        if not ns:
            break
        u, f = ctrl(s, mg, r0, ug)
        res = np.concatenate([f, u - ug])
        A, _, _, _, C, _, _ = ctrl.jacobians(s, mg, r0, ug)
        J = np.vstack([A, C])
        if not np.all(np.isfinite(J)) or not np.all(np.isfinite(res)):
            break
        step = np.linalg.lstsq(J, -res, rcond=None)[0]
        s = s + step
        if np.max(np.abs(step)) <= 1e-13 * float(np.max(np.abs(s))):
            break

    # Typical magnitudes of each equation's terms, in the plant's own units: the linear
    # terms at the states' and inputs' scales (model/scales.py). They floor the scales
    # below, so that an equilibrium where every term vanishes (the origin) is judged
    # against what the terms are elsewhere, not against an absolute 1e-12.
    xs, us = state_scales(plant), input_scales(plant)
    Ax0, Bu0, _ = pf.jacobians(xg, ug)
    Jm0 = meas_of(xg)[1]
    typ_F = np.abs(Ax0) @ xs + np.abs(Bu0) @ us
    if ns:
        cj0 = ctrl.jacobians(s, mg, r0, ug)
        typ_f = np.abs(cj0[1]) @ (np.abs(Jm0) @ xs) + np.abs(cj0[3]) @ us
    else:
        typ_f = np.zeros(0)

    def _floor(size, typical):
        """Per-equation scales: the size of the terms, never below 1e-12 of the largest
        or of the equation's typical terms."""
        typical = np.where(np.isfinite(typical), typical, 0.0)
        return np.maximum(size, 1e-300 + 1e-12 * np.maximum(float(np.max(size, initial=0.0)),
                                                            typical))

    # the whole loop: F(x, u(s, meas(x))) = 0, sdot(s, meas(x), r0, u) = 0 (ua = u)
    def residual(x, s):
        """``F, scale, f, u, mv`` at ``(x, s)``, and the Jacobians found on the way
        (``dmeas/dx``, the plant's, the controller's) for the Newton step."""
        mv, Jm = meas_of(x)
        u_applied, _ = ctrl(s, mv, r0, np.zeros(m))     # u does not depend on ua
        _, f = ctrl(s, mv, r0, u_applied)
        F, _, _, _, size = pf.evaluate(x, u_applied)
        # u's own terms count among F's: u is computed from them (a_bar y, d_hat, ... that
        # may cancel to almost nothing), so F cannot be held closer to zero than their
        # rounding carried through dF/du (an inverted pendulum at th = float(pi) rests
        # with u ~ 1e-15 computed from terms of about 40)
        pjac = pf.jacobians(x, u_applied)
        cjac = ctrl.jacobians(s, mv, r0, u_applied)
        Bu, (C, Dm, Dr) = pjac[1], cjac[4:]
        u_terms = np.abs(C) @ np.abs(s) + np.abs(Dm) @ np.abs(mv) + np.abs(Dr) @ np.abs(r0)
        if np.all(np.isfinite(u_terms)) and np.all(np.isfinite(Bu)):
            size = size + np.abs(Bu) @ u_terms
        scale = _floor(size, typ_F)
        # the controller's rates against their own terms, in the units of its states
        A, Bm, Br, Bua = cjac[:4]
        fsize = (np.abs(A) @ np.abs(s) + np.abs(Bm) @ np.abs(mv) + np.abs(Br) @ np.abs(r0)
                 + np.abs(Bua) @ np.abs(u_applied)) if ns else np.zeros(0)
        fscale = _floor(fsize, typ_f) if np.all(np.isfinite(fsize)) else np.ones(ns)
        return F, scale, f, u_applied, mv, Jm, pjac, cjac, fscale

    def merit(x, s):
        F, scale, f, *_, fscale = residual(x, s)
        fs = np.abs(f) / fscale if ns else np.zeros(0)
        vals = np.concatenate([np.abs(F) / scale, fs])
        return float(np.max(vals)) if vals.size and np.all(np.isfinite(vals)) else (0.0 if not vals.size else math.inf)

    x, best = xg.copy(), merit(xg, s)
    for _ in range(iterations):
        if best <= 1e-11:
            break
        F, scale, f, u, mv, Jm, (Ax, Bu, _), (A, Bm, _, Bua, C, Dm, _), fscale = residual(x, s)
        # d/d(x, s) of [F; f] with u = u(s, meas(x)) and ua = u
        du_dx = Dm @ Jm
        du_ds = C
        top = np.hstack([Ax + Bu @ du_dx, Bu @ du_ds]) / scale[:, None]
        bot = (np.hstack([Bm @ Jm + Bua @ du_dx, A + Bua @ du_ds]) / fscale[:, None] if ns
               else np.zeros((0, n)))
        J = np.vstack([top, bot])
        rhs = -np.concatenate([F / scale, f / fscale if ns else f])
        if not np.all(np.isfinite(J)) or not np.all(np.isfinite(rhs)):
            break
        step = np.linalg.lstsq(J, rhs, rcond=None)[0]
        lam, improved = 1.0, False
        for _ in range(30):
            xc, sc = x + lam * step[:n], s + lam * step[n:]
            val = merit(xc, sc)
            if val < best:
                x, s, best, improved = xc, sc, val, True
                break
            lam *= 0.5
        if not improved:
            break
    u, mv = residual(x, s)[3:5]
    found = bool(best <= 1e-8)
    if found:
        # near the operating point: within the plant's own scale
        far = bool(np.any(np.abs(x - x0) > 10.0 * state_scales(plant)))
        note = ("frozen at t = 0; " if frozen else "") + (
            "equilibrium far from the operating point" if far else "closed-loop equilibrium")
    else:
        x, s, u, mv = x0, ctrl.initial_state(meas_of(x0)[0]) if ns else np.zeros(0), u0, meas_of(x0)[0]
        note = (("frozen at t = 0; " if frozen else "")
                + f"no equilibrium of the loop with the {which} plant near the operating point "
                  f"(relative residual {best:.3g})")
    return LoopPoint(tuple(float(v) for v in x), tuple(float(v) for v in u), tuple(float(v) for v in s),
                     tuple(float(v) for v in mv), tuple(float(v) for v in r0), found, frozen, which, note)
