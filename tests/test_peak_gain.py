"""The peak gain over frequency (H-infinity norm) of ude_design.design.hinf, against closed forms.

* Continuous: ``diag(G1, G2)`` with ``G_i = 1/(s^2 + 2 zeta_i w_i s + w_i^2)``; its largest
  singular value is ``max |G_i|``, whose peak is ``1/(2 zeta sqrt(1 - zeta^2) w^2)`` at
  ``w sqrt(1 - 2 zeta^2)``. The sharp resonance lies between the points of a coarse grid,
  and the lower bound handed in is the grid's (the other resonance's) value.
* Sampled: ``diag(1/(z + 0.9), 1/(z - 0.5))``: ``|1/(z - a)|`` on the unit circle peaks at
  ``z = sign(a)``, so the peak is ``1/(1 - 0.9) = 10`` at the Nyquist frequency ``z = -1``.
* The Cayley transform maps ``G(z)`` to ``G((1 + s)/(1 - s))``, checked point by point.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from ude_design.design.hinf import cayley, peak_gain


def _resonance(w, zeta):
    return np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]]), np.array([[0.0], [1.0]]), \
        np.array([[1.0, 0.0]])


def _closed_form_peak(w, zeta):
    return 1.0 / (2 * zeta * math.sqrt(1 - zeta ** 2) * w * w)


def test_continuous_peak_between_grid_points():
    (A1, B1, C1), (A2, B2, C2) = _resonance(1.0, 0.3), _resonance(3.3, 2e-4)
    A, B, C = (scipy.linalg.block_diag(A1, A2), scipy.linalg.block_diag(B1, B2),
               scipy.linalg.block_diag(C1, C2))
    D = np.zeros((2, 2))
    w = np.logspace(-2, 2, 200)
    grid = max(float(np.linalg.svd(C @ np.linalg.solve(1j * x * np.eye(4) - A, B),
                                   compute_uv=False)[0]) for x in w)
    expected = max(_closed_form_peak(1.0, 0.3), _closed_form_peak(3.3, 2e-4))
    assert grid < 0.5 * expected                       # the grid misses the sharp one
    assert peak_gain(A, B, C, D, grid) == pytest.approx(expected, rel=1e-8)


def test_continuous_peak_with_a_feedthrough():
    """``G = 1/(s + 1) + 2``: |G| is largest at w = 0 (3) and falls to |D| = 2."""
    A, B, C, D = np.array([[-1.0]]), np.array([[1.0]]), np.array([[1.0]]), np.array([[2.0]])
    assert peak_gain(A, B, C, D, 2.5) == pytest.approx(3.0, rel=1e-8)


def test_sampled_peak_at_the_nyquist_frequency():
    A = np.diag([-0.9, 0.5])
    B, C, D = np.eye(2), np.eye(2), np.zeros((2, 2))
    T = 1e-3
    low = 1.0 / abs(np.exp(1j * 1.0 * T) + 0.9)      # a value it takes at 1 rad/s
    assert peak_gain(A, B, C, D, low, discrete_T=T) == pytest.approx(10.0, rel=1e-8)


def test_cayley_transform_is_the_substitution():
    rng = np.random.default_rng(3)
    A = 0.4 * rng.standard_normal((3, 3))
    B, C, D = rng.standard_normal((3, 2)), rng.standard_normal((2, 3)), rng.standard_normal((2, 2))
    Ac, Bc, Cc, Dc = cayley(A, B, C, D)
    for s in (0.2j, 1.5j, 7.0j, 0.3 + 0.1j):
        z = (1 + s) / (1 - s)
        Gz = C @ np.linalg.solve(z * np.eye(3) - A, B) + D
        Gs = Cc @ np.linalg.solve(s * np.eye(3) - Ac, Bc) + Dc
        assert np.max(np.abs(Gz - Gs)) <= 1e-12 * max(1.0, np.max(np.abs(Gz)))
