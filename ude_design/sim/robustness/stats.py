"""Interval estimates and quantiles for the campaign summary.

``wilson``: the Wilson score interval; ``clopper_pearson``: the exact
(Clopper-Pearson) interval from the beta distribution, both at 95 % by default. Both
are ``scipy.stats.binomtest(k, n).proportion_ci`` (methods ``"wilson"`` and
``"exact"``); these names keep the campaign's summary keys and check ``n``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import binomtest

__all__ = ["wilson", "clopper_pearson", "quantiles"]


def wilson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n``."""
    if n <= 0:
        raise ValueError("n must be positive")
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=level, method="wilson")
    return max(0.0, float(ci.low)), min(1.0, float(ci.high))


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) interval of a binomial proportion ``k / n``."""
    if n <= 0:
        raise ValueError("n must be positive")
    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=level, method="exact")
    return float(ci.low), float(ci.high)


def quantiles(values) -> dict | None:
    """``{"count", "p05", "p50", "p95", "max"}`` of the finite values (None when there are none)."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], float)
    if not len(v):
        return None
    p = np.percentile(v, [5, 50, 95])
    return {"count": int(len(v)), "p05": float(p[0]), "p50": float(p[1]), "p95": float(p[2]),
            "max": float(np.max(v))}
