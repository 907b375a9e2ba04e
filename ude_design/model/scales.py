"""Typical magnitudes of a plant's states, inputs and outputs, whatever its units.

The numerics measure "zero", "equal" and "converged" against the scale of the
terms they compare, never against a unit box or an absolute tolerance. Where a
test needs the size of a state (the points at which a Lie derivative or ``b(x)`` is
sampled, how far an equilibrium may lie from the operating point), it takes it
from :func:`state_scales`:

1. the plant's ``[plant.scales]`` entry for the state, when given;
2. else ``|x0_i|``, the operating point's entry, when it is not zero;
3. else a scale carried over from the others through the plant's Jacobian at the
   operating point: with the states of known scale made dimensionless, Osborne's
   balancing over the others finds the diagonal change of units ``x = D x_tilde``
   under which ``D^-1 A D`` has off-diagonal rows and columns of equal 2-norm
   (:func:`_balance_free`; unique, so the scales map exactly with the units). A
   MEMS actuator at rest (``v0 = 0``) gets a velocity scale near ``x0 sqrt(k/m)``;
4. else (no state of known scale, or a state the Jacobian does not couple) 1.

:func:`input_scales` does the same for the inputs: the ``[plant.scales]`` entry,
else ``|u0_j|``, else the input that moves the states it drives by their scale
over the plant's time scale (``|x_i| / (T_plant |g_ij|)``), else 1.

:func:`output_scales` gives each output ``y_i`` and its derivatives up to
``y_i^(lambda_i)`` a scale (the ``[verify]`` sampling box and the reference's range):
the output's ``[plant.scales]`` entry or ``|y_i(x0)|`` for ``y_i``, else (and for the
derivatives) the state and input scales carried through the linearisation's absolute
values, ``(|C| |A|^k x_s)_i`` and, for ``k = lambda_i``, ``+ (|C| |A|^(lambda-1) |B| u_s)_i``;
a change of units ``x = D x'`` maps ``|A|`` to ``D^-1 |A| D``, so these scales map
with the units. A derivative the linearisation does not reach gets the one below it
times the plant's rate, else 1.

:func:`time_variation_rate` reads how fast the true plant varies in time: the
largest ``|d(arg)/dt|`` at ``t = 0`` of a trigonometric, exponential or hyperbolic
function of ``t`` in the true parameters and the dynamics (``5*sin(15*t)``: 15
rad per time unit). The estimator must follow a disturbance that varies this fast.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["state_scales", "input_scales", "plant_rate", "output_scales", "time_variation_rate"]


def _jacobians(plant):
    from .equilibrium import plant_functions
    x0 = np.array([float(v) for v in plant.operating_point])
    u0 = np.array([float(v) for v in plant.operating_input])
    try:
        A, B, _ = plant_functions(plant, "nominal").jacobians(x0, u0)
    except Exception:                                   # noqa: BLE001 - a domain error at x0
        return None, None
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        return None, None
    return A, B


def _given_or_operating(plant, symbols, point) -> np.ndarray:
    """Per symbol: its ``[plant.scales]`` entry, else ``|point|`` when not zero, else NaN."""
    given = dict(plant.scales)
    op = np.abs(np.array([float(v) for v in point]))
    out = np.full(len(symbols), np.nan)
    for i, sym in enumerate(symbols):
        if str(sym) in given:
            out[i] = float(given[str(sym)])
        elif op[i] > 0 and np.isfinite(op[i]):
            out[i] = op[i]
    return out


def _balance_free(A: np.ndarray, free: np.ndarray, sweeps: int = 500) -> np.ndarray:
    """Osborne's balancing over the ``free`` indices only: the positive ``d`` (1 on the
    fixed indices) minimising ``sum_(i != j) (A_ij d_j / d_i)^2``, i.e. under which each
    free state's off-diagonal row and column of ``D^-1 A D`` have equal 2-norms.

    The sum is strictly convex in ``log d`` along every coupled free state, so the
    minimiser is unique: a change of units of a free state divides its ``d`` by the
    same factor, exactly (LAPACK's balancing rounds ``d`` to powers of 2). A free
    state with an empty off-diagonal row or column keeps NaN."""
    M = np.abs(np.array(A, float))
    np.fill_diagonal(M, 0.0)
    d = np.ones(len(M))
    idx = np.flatnonzero(free)
    usable = [i for i in idx if M[:, i].any() and M[i, :].any()]
    for _ in range(sweeps):
        worst = 0.0
        for i in usable:
            c, r = np.linalg.norm(M[:, i]), np.linalg.norm(M[i, :])
            f = math.sqrt(r / c)
            M[:, i] *= f
            M[i, :] /= f
            d[i] *= f
            worst = max(worst, abs(math.log(f)))
        if worst <= 1e-15:
            break
    out = np.full(len(M), np.nan)
    out[usable] = d[usable]
    return out


def state_scales(plant) -> np.ndarray:
    """One positive typical magnitude per state (module docstring)."""
    n = plant.n
    out = _given_or_operating(plant, plant.states, plant.operating_point)
    missing = np.isnan(out)
    if missing.any():
        A, _ = _jacobians(plant)
        if A is not None and n and (~missing).any():
            known = np.where(missing, 1.0, out)
            d = _balance_free(A / known[:, None] * known[None, :], missing)
            fill = missing & np.isfinite(d)
            out[fill] = d[fill]
        out[np.isnan(out)] = 1.0
    return out


def plant_rate(plant) -> float | None:
    """The plant's own rate (rad per time unit): the largest eigenvalue magnitude of its
    Jacobian at the operating point, in the units of :func:`state_scales`; None if 0."""
    A, _ = _jacobians(plant)
    if A is None or not A.size:
        return None
    s = state_scales(plant)
    rate = float(np.max(np.abs(np.linalg.eigvals(A / s[:, None] * s[None, :]))))
    return rate if rate > 0 and math.isfinite(rate) else None


def input_scales(plant) -> np.ndarray:
    """One positive typical magnitude per input (module docstring)."""
    out = _given_or_operating(plant, plant.inputs, plant.operating_input)
    if np.isnan(out).any():
        _, B = _jacobians(plant)
        rate = plant_rate(plant)
        if B is not None and rate:
            xs = state_scales(plant)
            for j in np.flatnonzero(np.isnan(out)):
                col = np.abs(B[:, j])
                hit = col > 0
                if hit.any():
                    out[j] = float(np.min(xs[hit] * rate / col[hit]))
        out[np.isnan(out)] = 1.0
    return out


def output_scales(plant, relative_degree, linearization) -> tuple:
    """Per output ``i``, the scales of ``y_i, y_i', ..., y_i^(lambda_i)`` (module docstring).

    Parameters
    ----------
    plant : Plant
    relative_degree : tuple of int
    linearization : Linearization
        ``A``, ``B``, ``C`` at the operating point (the analysis's).

    Returns
    -------
    tuple of tuple of float
    """
    import sympy as sp
    xs, us = state_scales(plant), input_scales(plant)
    A = np.abs(np.asarray(linearization.A, float)).reshape(plant.n, plant.n)
    B = np.abs(np.asarray(linearization.B, float)).reshape(plant.n, plant.m)
    C = np.abs(np.asarray(linearization.C, float)).reshape(len(relative_degree), plant.n)
    ok = bool(np.all(np.isfinite(A)) and np.all(np.isfinite(B)) and np.all(np.isfinite(C)))
    given = dict(plant.scales)
    subs = dict(zip(plant.states, plant.operating_point))
    rate = plant_rate(plant) or 1.0
    out = []
    for i, lam in enumerate(relative_degree):
        name = str(plant.output_names[i])
        try:
            y0 = abs(float(sp.sympify(plant.outputs[i]).xreplace(subs).xreplace(dict(plant.nominal))))
        except (TypeError, ValueError):
            y0 = 0.0
        chain = []
        row = C[i] if ok else np.zeros(plant.n)
        for k in range(lam + 1):
            v = float(row @ xs)
            if k == lam and k > 0 and ok:
                prev = C[i] @ np.linalg.matrix_power(A, k - 1)
                v += float(prev @ B @ us)
            if k == 0:
                if name in given:
                    v = float(given[name])
                elif y0 > 0 and math.isfinite(y0):
                    v = y0
            if not (v > 0 and math.isfinite(v)):
                v = chain[-1] * rate if chain else 1.0
            chain.append(v)
            if ok:
                row = row @ A
        out.append(tuple(chain))
    return tuple(out)


def time_variation_rate(plant) -> float:
    """The true plant's rate of variation in time (module docstring); 0 when it does not
    vary with ``t`` through a trigonometric, exponential or hyperbolic function."""
    import sympy as sp

    from .plant import TIME
    kinds = (sp.sin, sp.cos, sp.tan, sp.exp, sp.sinh, sp.cosh, sp.tanh)
    subs = {**dict(zip(plant.states, plant.operating_point)),
            **dict(zip(plant.inputs, plant.operating_input)), **dict(plant.nominal)}
    rate = 0.0
    exprs = [sp.sympify(e) for e in (*plant.dynamics, *plant.true_values)]
    for e in exprs:
        if not e.has(TIME):
            continue
        for f in e.atoms(sp.Function):
            if not isinstance(f, kinds) or not f.has(TIME):
                continue
            for a in f.args:
                try:
                    r = abs(complex(sp.diff(a, TIME).xreplace(subs).xreplace({TIME: 0}).evalf()))
                except (TypeError, ValueError):
                    continue
                if math.isfinite(r):
                    rate = max(rate, r)
    return rate
