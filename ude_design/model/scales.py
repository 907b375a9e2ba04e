"""Typical magnitudes of a plant's states, inputs and outputs, whatever its units.

The numerics measure "zero", "equal" and "converged" against the scale of the
terms they compare, never against a unit box or an absolute tolerance. Where a
test needs the size of a state (the points at which a Lie derivative or ``b(x)`` is
sampled, how far an equilibrium may lie from the operating point), it takes it
from :func:`state_scales`:

1. the plant's ``[plant.scales]`` entry for the state, when given;
2. else ``|x0_i|``, the operating point's entry, when it is not zero;
3. else a scale carried over from the others through the plant's Jacobian at the
   operating point: LAPACK's balancing (:func:`scipy.linalg.matrix_balance`) finds
   the diagonal change of units ``x = D x_tilde`` under which ``D^-1 A D`` has rows
   and columns of equal size; the states of known scale fix the common factor (the
   geometric mean of their ratios), and the others follow. A MEMS actuator at rest
   (``v0 = 0``) gets a velocity scale of ``x0 sqrt(k/m)``, within a power of 2;
4. else (no state of known scale, or a state the Jacobian does not couple) 1.

:func:`input_scales` does the same for the inputs: the ``[plant.scales]`` entry,
else ``|u0_j|``, else the input that moves the states it drives by their scale
over the plant's time scale (``|x_i| / (T_plant |g_ij|)``), else 1.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["state_scales", "input_scales", "plant_rate"]


def _jacobians(plant):
    from .equilibrium import PlantFunctions
    x0 = np.array([float(v) for v in plant.operating_point])
    u0 = np.array([float(v) for v in plant.operating_input])
    try:
        A, B, _ = PlantFunctions(plant, "nominal").jacobians(x0, u0)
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


def state_scales(plant) -> np.ndarray:
    """One positive typical magnitude per state (module docstring)."""
    import scipy.linalg
    n = plant.n
    out = _given_or_operating(plant, plant.states, plant.operating_point)
    missing = np.isnan(out)
    if missing.any():
        A, _ = _jacobians(plant)
        if A is not None and n and (~missing).any():
            _, (d, _perm) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
            coupled = (np.abs(A).sum(axis=0) + np.abs(A).sum(axis=1) - 2 * np.abs(np.diag(A))) > 0
            known = ~missing
            factor = math.exp(float(np.mean(np.log(out[known] / d[known]))))
            fill = missing & coupled
            out[fill] = factor * d[fill]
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
