"""Equilibria of a plant: ``F(x, u) = 0`` with the outputs held at ``y0``.

The analysis linearises the plant at the operating point ``(x0, u0)``; that is
only the linearisation of the loop when ``(x0, u0)`` is an equilibrium,
``F(x0, u0) = f(x0) + g(x0) u0 = 0`` (eq. 1). This module

* evaluates ``F`` for any parameter set (nominal, true, or the true plant with
  some parameters overridden and the input matrix scaled, as the robustness
  campaign draws them), with an explicit time ``t`` frozen at a given value
  (a time-varying true plant has no equilibrium; it is judged frozen at ``t = 0``);
* solves for the input that holds a given state (``F`` is affine in ``u``: a
  least-squares solve of ``g(x) u = -f(x)``);
* finds the equilibrium that holds the outputs at ``y0`` nearest a guess: the
  ``n + m`` equations ``F(x, u) = 0``, ``c(x) = y0`` in the ``n + m`` unknowns
  ``(x, u)``, solved by damped Newton steps (least squares when the Jacobian is
  singular) from the guess.

Tolerances are relative to the size of the terms of each equation, so that
rounded operating points written by hand (``x3 = 0.70036`` for ``0.7003570...``)
are recognised and refined rather than refused.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np
import sympy as sp

from .bridge import to_casadi
from .plant import TIME, Plant

__all__ = ["Equilibrium", "PlantFunctions", "plant_functions", "parameter_values", "hold_input",
           "output_equilibrium", "EQUILIBRIUM_TOL"]

#: A residual ``|F_i|`` below this fraction of the size of its terms counts as zero.
EQUILIBRIUM_TOL = 1e-9


@dataclass(frozen=True)
class Equilibrium:
    """An equilibrium ``F(x, u) = 0`` (or the best point found).

    Attributes
    ----------
    x, u : tuple of float
        State and input.
    found : bool
        Whether the residual is zero to :data:`EQUILIBRIUM_TOL` relative.
    residual : float
        Largest relative residual ``|F_i| / size_i`` (and ``|c_i - y0_i| / size``).
    note : str
        What was solved, or why it failed.
    """

    x: tuple
    u: tuple
    found: bool
    residual: float
    note: str = ""


class PlantFunctions:
    """Numeric ``F(x, u)``, ``c(x)`` and their Jacobians for one parameter set.

    Parameters
    ----------
    plant : Plant
    which : {"nominal", "true"}
        Parameter set; ``values`` override single parameters of it by name.
    values : mapping of str to float, optional
    input_scale : float
        Factor on the input matrix ``g`` (the true input gain over the model's).
    t : float
        Time at which explicit ``t`` (and time-varying true values) are frozen.
    """

    def __init__(self, plant: Plant, which: str = "nominal", *, values: Mapping | None = None,
                 input_scale: float = 1.0, t: float = 0.0):
        self.plant = plant
        subs = parameter_values(plant, which, values=values, t=t)
        f = [sp.sympify(e).xreplace(subs) for e in plant.f]
        g = [[sp.sympify(e).xreplace(subs) for e in row] for row in plant.g]
        c = [sp.sympify(e).xreplace(subs) for e in plant.outputs]
        n, m = plant.n, plant.m
        x = ca.SX.sym("x", n)
        u = ca.SX.sym("u", m)
        syms = {s: x[i] for i, s in enumerate(plant.states)}
        fx = ca.vertcat(*to_casadi(f, syms)) if n else ca.SX(0, 1)
        gx = ca.SX(n, m)
        for i in range(n):
            for j in range(m):
                if g[i][j] != 0:
                    gx[i, j] = to_casadi([g[i][j]], syms)[0] * float(input_scale)
        cx = ca.vertcat(*to_casadi(c, syms))
        F = fx + ca.mtimes(gx, u)
        # the size of each equation: the sum of the magnitudes of its additive terms
        # (expanded one level), so that a residual is judged against what cancels in it
        usyms = {**syms, **{s: u[j] for j, s in enumerate(plant.inputs)}}
        sizes = []
        for i in range(n):
            Fi = f[i] + sum((g[i][j] * plant.inputs[j] for j in range(m)), sp.Integer(0))
            Fi = sp.expand(Fi.xreplace({s: s * sp.Float(float(input_scale)) for s in plant.inputs})
                           if input_scale != 1.0 else Fi, deep=False)
            terms = sp.Add.make_args(Fi)
            sizes.append(sum((ca.fabs(v) for v in to_casadi(list(terms), usyms)), ca.SX(0)))
        size = ca.vertcat(*sizes) if n else ca.SX(0, 1)
        self._f = ca.Function("F", [x, u], [F, fx, gx, cx, size])
        self._jac = ca.Function("J", [x, u], [ca.jacobian(F, x), ca.jacobian(F, u), ca.jacobian(cx, x)])

    def evaluate(self, x, u):
        """``(F, f, g, c, size)`` at ``(x, u)`` as numpy arrays; ``size`` of each ``F_i``'s terms."""
        out = self._f(np.asarray(x, float), np.asarray(u, float))
        F, f, g, c, size = (np.array(v, float) for v in out)
        return F.ravel(), f.ravel(), g.reshape(self.plant.n, self.plant.m), c.ravel(), size.ravel()

    def jacobians(self, x, u):
        """``(dF/dx, dF/du, dc/dx)`` at ``(x, u)``."""
        A, B, C = (np.array(v, float) for v in self._jac(np.asarray(x, float), np.asarray(u, float)))
        return A, B, C


def parameter_values(plant: Plant, which: str = "nominal", *, values: Mapping | None = None,
                     t: float = 0.0) -> dict:
    """``{symbol: number}`` for every parameter and ``t``: the ``which`` set, single
    parameters overridden by ``values`` (name -> number), time frozen at ``t``."""
    subs = dict(plant.true if which == "true" else plant.nominal)
    if values:
        by_name = {p.name: p for p in plant.parameters}
        for k, v in values.items():
            subs[by_name[k]] = sp.Float(float(v))
    subs = {k: sp.sympify(v).xreplace({TIME: sp.Float(t)}) for k, v in subs.items()}
    subs[TIME] = sp.Float(t)
    return subs


def plant_functions(plant: Plant, which: str = "nominal", *, values: Mapping | None = None,
                    input_scale: float = 1.0, t: float = 0.0) -> PlantFunctions:
    """:class:`PlantFunctions` (see there for the keywords), built once per plant and
    keywords: the stages ask for the same functions many times (the scales, each loop
    equilibrium, each linearisation), and building them translates the plant's SymPy
    expressions to CasADi again. A :class:`~ude_design.model.plant.Plant` is frozen and
    compares by value, so equal plants share one entry; the 64 most recent are kept."""
    key = tuple(sorted((str(k), float(v)) for k, v in values.items())) if values else ()
    return _plant_functions(plant, which, key, float(input_scale), float(t))


@functools.lru_cache(maxsize=64)
def _plant_functions(plant: Plant, which: str, values: tuple, input_scale: float,
                     t: float) -> PlantFunctions:
    return PlantFunctions(plant, which, values=dict(values) or None, input_scale=input_scale, t=t)


def _rel_residual(F: np.ndarray, size: np.ndarray, floor: float) -> float:
    if F.size == 0:
        return 0.0
    scale = np.maximum(size, floor)
    return float(np.max(np.abs(F) / scale))


def hold_input(fns: PlantFunctions, x) -> tuple[np.ndarray, float]:
    """The input that best holds state ``x`` (``g(x) u = -f(x)``, least squares) and its residual."""
    x = np.asarray(x, float)
    m = fns.plant.m
    _, f, g, _, _ = fns.evaluate(x, np.zeros(m))
    if not np.all(np.isfinite(f)) or not np.all(np.isfinite(g)):
        return np.zeros(m), math.inf
    u = np.linalg.lstsq(g, -f, rcond=None)[0] if g.size else np.zeros(m)
    F, _, _, _, size = fns.evaluate(x, u)
    return u, _rel_residual(F, size, 1e-300 + 1e-12 * max(1.0, float(np.max(np.abs(size), initial=0.0))))


def output_equilibrium(fns: PlantFunctions, y0, x_guess, u_guess, *, iterations: int = 60) -> Equilibrium:
    """The equilibrium with ``c(x) = y0`` nearest ``(x_guess, u_guess)`` (module docstring).

    Newton from the guess; when that stalls (a Jacobian column that vanishes at a zero
    state, such as a magnet's pull ``x3^2`` at ``x3 = 0``), again from the guess with its
    zero states set to +-1 and +-0.1, keeping the solution nearest the guess.
    """
    first = _newton_equilibrium(fns, y0, x_guess, u_guess, iterations)
    if first.found:
        return first
    xg = np.asarray(x_guess, float)
    zeros = xg == 0
    best = first
    if np.any(zeros):
        for c in (1.0, -1.0, 0.1, -0.1):
            eq = _newton_equilibrium(fns, y0, np.where(zeros, c, xg), u_guess, iterations)
            if eq.found and (not best.found or np.linalg.norm(np.array(eq.x) - xg)
                             < np.linalg.norm(np.array(best.x) - xg)):
                best = eq
    return best


def _newton_equilibrium(fns, y0, x_guess, u_guess, iterations) -> Equilibrium:
    n, m = fns.plant.n, fns.plant.m
    y0 = np.asarray(y0, float)
    z = np.concatenate([np.asarray(x_guess, float), np.asarray(u_guess, float)])
    yscale = max(1.0, float(np.max(np.abs(y0), initial=0.0)))

    def residual(zz):
        F, _, _, c, size = fns.evaluate(zz[:n], zz[n:])
        scale = np.maximum(size, 1e-300 + 1e-12 * max(1.0, float(np.max(size, initial=0.0))))
        return np.concatenate([F / scale, (c - y0) / yscale]), scale

    def merit(zz):
        r, _ = residual(zz)
        return float(np.max(np.abs(r))) if np.all(np.isfinite(r)) else math.inf

    best = merit(z)
    for _ in range(iterations):
        if best <= 1e-15:          # polish to rounding; stops earlier when no step improves
            break
        r, scale = residual(z)
        A, B, C = fns.jacobians(z[:n], z[n:])
        J = np.block([[A / scale[:, None], B / scale[:, None]],
                      [C / yscale, np.zeros((m, m))]])
        if not np.all(np.isfinite(J)):
            break
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        lam, improved = 1.0, False
        for _ in range(30):
            cand = z + lam * step
            val = merit(cand)
            if val < best:
                z, best, improved = cand, val, True
                break
            lam *= 0.5
        if not improved:
            break
    found = best <= EQUILIBRIUM_TOL * 10
    note = "equilibrium found" if found else f"no equilibrium found (relative residual {best:.3g})"
    return Equilibrium(tuple(float(v) for v in z[:n]), tuple(float(v) for v in z[n:]), bool(found),
                       float(best), note)
