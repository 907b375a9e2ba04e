"""Comparing spectra within rounding (a helper module of the tests, not a test file)."""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def assert_same_eigs(got, want, rel=1e-7):
    """The two spectra agree, eigenvalue by eigenvalue (paired by least distance), to
    ``rel`` times their scale for a simple eigenvalue.  A k-fold eigenvalue is split by
    rounding alone by about eps**(1/k) times its scale (sqrt(eps) = 1.5e-8 for a double
    root), differently by different algorithms, CPUs and BLAS: its tolerance is that,
    with a factor 100 of headroom, where it exceeds ``rel``."""
    got, want = np.asarray(got, complex), np.asarray(want, complex)
    assert got.shape == want.shape
    cost = np.abs(got[:, None] - want[None, :])
    r, c = linear_sum_assignment(cost)
    scale = max(1.0, float(np.max(np.abs(want))))
    eps = np.finfo(float).eps
    # multiplicity of each wanted eigenvalue: those within a cluster radius far above
    # any rounding split (eps**(1/n) for an n-fold root) and far below the scale
    radius = 1e-3 * scale
    mult = np.sum(np.abs(want[:, None] - want[None, :]) <= radius, axis=1)
    tol = np.maximum(rel, 100 * eps ** (1.0 / mult)) * scale
    assert np.all(cost[r, c] <= tol[c]), (sorted(got, key=abs), sorted(want, key=abs))
