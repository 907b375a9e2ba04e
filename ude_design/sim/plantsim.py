"""The plant side of a simulation: right-hand side, measurements, fixed-step RK4.

``PlantModel(design, which="true")`` evaluates ``x' = F(x, u, t)`` of the real
plant (time-varying parameters included) and what the controller measures:
the outputs, the true output derivatives ``L_f^k c`` or the states (the
structure's ``measures``). Between samples the control
is held and the plant integrated by classical RK4 with ``substeps`` steps.

A state outside the model's domain (``sqrt`` of a negative level, ``log`` of zero:
``math`` raises where numpy would give NaN) evaluates to NaN, so the run ends as a
divergence at that sample (every caller stops at a state that is not finite) rather
than in a traceback.
"""

from __future__ import annotations

import math

import numpy as np
import sympy as sp

from ..design import structures
from ..model.plant import TIME

__all__ = ["PlantModel"]


def _nan_outside_domain(fn, size: int):
    """``fn``, or ``size`` NaNs where ``math`` refuses its arguments (``ValueError``: a
    domain error; ``ZeroDivisionError``; ``OverflowError``)."""
    nan = [math.nan] * size

    def call(*args):
        try:
            return fn(*args)
        except (ValueError, ZeroDivisionError, OverflowError):
            return nan
    return call


class PlantModel:
    def __init__(self, design, which: str = "true"):
        plant = design.plant
        self.plant = plant
        self.which = which
        self.n, self.m = plant.n, plant.m
        args = [*plant.states, *plant.inputs, TIME]
        self._rhs = _nan_outside_domain(
            sp.lambdify(args, list(plant.rhs(which)), modules="math", cse=True, dummify=True),
            plant.n)
        _, _, c = plant.model(which)
        self._y = _nan_outside_domain(
            sp.lambdify([*plant.states, TIME], list(c), modules="math", dummify=True), len(c))
        self.structure = design.structure
        self.measures = structures.of(design).measures
        if self.measures == "output_derivatives":
            an = design.analysis
            xi = an.xi_true if which == "true" else an.xi
            exprs = [sp.sympify(e) for e in xi.inline()]
            self._meas = _nan_outside_domain(
                sp.lambdify([*plant.states, *plant.inputs, TIME], exprs, modules="math",
                            cse=True, dummify=True), len(exprs))
        else:
            self._meas = None

    def rhs(self, x, u, t: float) -> np.ndarray:
        return np.array(self._rhs(*x, *u, t), float)

    def outputs(self, x, t: float) -> np.ndarray:
        return np.array(self._y(*x, t), float)

    def measure(self, x, t: float, u=None) -> np.ndarray:
        if self.measures == "states":
            return np.array(x, float)
        if self.measures == "output_derivatives":
            u = np.zeros(self.m) if u is None else u
            return np.array(self._meas(*x, *u, t), float)
        return self.outputs(x, t)

    def advance(self, x, u, t: float, T: float, substeps: int) -> np.ndarray:
        """RK4 over ``[t, t+T]`` with ``u`` held.

        Entry by entry, in the order of the vector formula ``x + h/6 (k1 + 2 k2 + 2 k3 +
        k4)``: the same roundings as on arrays, without an array per stage. The states
        and inputs stay numpy scalars (``float64``), so that a power in the right-hand
        side overflows to ``inf`` as on an array, not into an ``OverflowError``."""
        h = T / substeps
        h2, h6 = 0.5 * h, h / 6.0
        x = [np.float64(v) for v in x]
        u = [np.float64(v) for v in u]
        f = self._rhs
        for k in range(substeps):
            tk = t + k * h
            k1 = f(*x, *u, tk)
            k2 = f(*[a + h2 * b for a, b in zip(x, k1)], *u, tk + h2)
            k3 = f(*[a + h2 * b for a, b in zip(x, k2)], *u, tk + h2)
            k4 = f(*[a + h * b for a, b in zip(x, k3)], *u, tk + h)
            x = [a + h6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
        return np.array(x, float)
