"""The peak gain over frequency of a stable linear system (its H-infinity norm), exactly.

:func:`peak_gain` takes a lower bound (the largest value on a grid, refined between
grid points) and certifies it by the Hamiltonian test of Boyd, Balakrishnan and
Kabamba (1989) with the level-set iteration of Bruinsma and Steinbuch (1990): at
``gamma`` slightly above the bound, the frequencies where the largest singular value
of ``G(jw)`` equals ``gamma`` are the imaginary eigenvalues of

    H(gamma) = [[A + B R^-1 D' C,  B R^-1 B'], [-gamma^2 C' S^-1 C, -(A + B R^-1 D' C)']],
    R = gamma^2 I - D' D,  S = gamma^2 I - D D'.

None: the bound is the peak (to the relative tolerance). Otherwise the largest
value at the midpoints of the intervals they bound is a higher bound, and the test
repeats. A sampled system ``G(z)`` is first mapped to ``G_c(s) = G((1 + s)/(1 - s))``
(the Cayley transform, which maps the imaginary axis onto the unit circle: the same
peak over all ``0 <= w T <= pi``, the Nyquist frequency included).

The certificate only ever raises the bound to a value the system takes at some
frequency, so a Hamiltonian that rounding makes unreliable (a loop whose entries
span many orders) can leave the grid's refined value, never return a wrong, larger
one.
"""

from __future__ import annotations

import numpy as np

from .scalar import brent_minimum

__all__ = ["peak_gain", "cayley"]

#: Relative tolerance of the certified peak.
PEAK_RTOL = 1e-9


def cayley(A, B, C, D) -> tuple:
    """``(A_c, B_c, C_c, D_c)`` of ``G_c(s) = G((1 + s)/(1 - s))`` for a sampled ``G(z)``
    (``A + I`` invertible: no pole at ``z = -1``, true of a stable system)."""
    n = A.shape[0]
    if not n:
        return A, B, C, D
    M = np.linalg.inv(A + np.eye(n))
    r2 = np.sqrt(2.0)
    return M @ (A - np.eye(n)), r2 * (M @ B), r2 * (C @ M), D - C @ M @ B


def _sigma(A, B, C, D, w: float) -> float:
    n = A.shape[0]
    G = D + (C @ np.linalg.solve(1j * w * np.eye(n) - A, B) if n else 0.0)
    return float(np.linalg.svd(np.atleast_2d(G), compute_uv=False)[0])


def _crossing_frequencies(A, B, C, D, gamma: float) -> np.ndarray:
    """The ``w >= 0`` where ``sigma_max(G(jw)) = gamma``: imaginary eigenvalues of ``H``."""
    p, m = D.shape
    R = gamma ** 2 * np.eye(m) - D.T @ D
    S = gamma ** 2 * np.eye(p) - D @ D.T
    Ri = np.linalg.inv(R)
    Ah = A + B @ Ri @ D.T @ C
    H = np.block([[Ah, B @ Ri @ B.T], [-gamma ** 2 * C.T @ np.linalg.solve(S, C), -Ah.T]])
    if not np.all(np.isfinite(H)):
        return np.zeros(0)
    lam = np.linalg.eigvals(H)
    scale = max(float(np.max(np.abs(lam))), 1e-300)
    w = [abs(v.imag) for v in lam if abs(v.real) <= 1e-8 * scale and abs(v.imag) > 0]
    return np.array(sorted(w))


def peak_gain(A, B, C, D, lower: float, *,
              discrete_T: float | None = None) -> float:
    """``sup_w sigma_max(G)`` of the stable system ``(A, B, C, D)``, given a lower bound
    ``lower`` (a value it takes, e.g. a grid's refined maximum); ``discrete_T``: a
    sampled system, ``G(e^(j w T))`` for ``0 <= w <= pi/T``. See the module docstring."""
    A, B, C, D = (np.atleast_2d(np.asarray(X, float)) for X in (A, B, C, D))
    if discrete_T is not None:
        if A.shape[0] and np.min(np.abs(np.linalg.eigvals(A) + 1.0)) < 1e-12:
            return float(lower)
        A, B, C, D = cayley(A, B, C, D)
    best = max(float(lower), float(np.linalg.svd(D, compute_uv=False)[0]) if D.size else 0.0)
    if not A.shape[0] or not np.isfinite(best) or best <= 0:
        return best
    for _ in range(30):
        gamma = best * (1 + 2 * PEAK_RTOL)
        try:
            w = _crossing_frequencies(A, B, C, D, gamma)
        except np.linalg.LinAlgError:
            return best
        # the crossings come in pairs +-w: with w = 0 an end, every interval where
        # sigma_max > gamma lies between two of them (or reaches infinity, where
        # sigma_max(D) <= best already)
        w = np.concatenate([[0.0], w])
        if len(w) < 2:
            return best
        mids = [0.5 * (w[k] + w[k + 1]) for k in range(len(w) - 1)]
        vals = [_sigma(A, B, C, D, x) for x in mids]
        vals[0] = max(vals[0], _sigma(A, B, C, D, 0.0))
        k = int(np.argmax(vals))
        if vals[k] <= best:
            return best
        # refine the new bound inside its interval (Brent), then test again
        lo, hi = w[k], w[k + 1]
        _, low = brent_minimum(lambda x: -_sigma(A, B, C, D, x), lo, hi, xatol=1e-12 * hi)
        best = max(best, vals[k], -low if np.isfinite(low) else 0.0)
    return best
