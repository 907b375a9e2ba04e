"""Scalar searches on a bracket: a root by Brent's method, a minimum by Brent's
bounded search.

The margins (:mod:`ude_design.design.stability`, :mod:`ude_design.report.frequency`)
refine a crossing the frequency grid brackets, and the peaks (:mod:`ude_design.design.hinf`)
the top of a resonance between two grid points. Both searches are the classic ones of
R. P. Brent, *Algorithms for Minimization without Derivatives* (1973): ``zero``
(ch. 4; bisection guarded inverse quadratic and secant steps) and ``localmin``
(ch. 5; golden section guarded parabolic steps). They live here, in a few dozen lines,
so that a design does not import ``scipy.optimize``: that import pulls in
``scipy.special``, ``scipy.fft`` and the linear-programming code, about 0.2 s of every
command's start for two loops of arithmetic. The tests check both against
``scipy.optimize.brentq`` and ``scipy.optimize.minimize_scalar``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

__all__ = ["brent_root", "brent_minimum"]

_EPS = 2.220446049250313e-16
#: The relative part of the bounded search's tolerance, ``sqrt(eps)`` with ``eps``
#: written as 2.2e-16, as in SciPy's ``fminbound``: the same constant takes the same
#: steps, so a peak refined here is the one the SciPy search found.
_ROOT_EPS_MIN = math.sqrt(2.2e-16)
_GOLDEN = 0.5 * (3.0 - math.sqrt(5.0))      # 1 - 1/phi: the golden-section step


def brent_root(f: Callable[[float], float], a: float, b: float, *, xtol: float = 2e-12,
               rtol: float = 4 * _EPS, maxiter: int = 100) -> float:
    """A root of ``f`` in ``[a, b]``, where ``f(a)`` and ``f(b)`` differ in sign.

    Brent's ``zero``: each step is the inverse quadratic through the last three points
    (the secant through two), taken only while it stays inside the bracket and shrinks
    it fast enough, and a bisection otherwise. It stops when the bracket is within
    ``xtol + rtol |x|`` of the best point; after ``maxiter`` steps (``maxiter + 2``
    evaluations) it returns the best point so far, where ``scipy.optimize.brentq``
    raises (the margins refine a crossing the grid has already bracketed: the best
    point of 100 steps is far inside any tolerance they need).

    Raises ``ValueError`` when the ends do not bracket a sign change, or when ``f`` is
    NaN at an end.
    """
    fa, fb = float(f(a)), float(f(b))
    for end, value in ((a, fa), (b, fb)):
        if math.isnan(value):
            raise ValueError(f"f({end!r}) is NaN: no bracket")
    if fa == 0.0:
        return float(a)
    if fb == 0.0:
        return float(b)
    if (fa > 0) == (fb > 0):
        raise ValueError(f"f({a!r}) = {fa!r} and f({b!r}) = {fb!r} do not differ in sign")
    # x: the best point; c: the other end of the bracket; p: the previous best point
    x, fx, p, fp = float(b), fb, float(a), fa
    c, fc = p, fp
    step = last = x - p
    for _ in range(maxiter):
        if (fp > 0) != (fx > 0):           # the bracket is [x, p]: p becomes its far end
            c, fc = p, fp
            step = last = x - p
        if abs(fc) < abs(fx):              # keep the smaller |f| as the best point
            p, x, c = x, c, x
            fp, fx, fc = fx, fc, fx
        tol = 0.5 * (xtol + rtol * abs(x))
        half = 0.5 * (c - x)
        if fx == 0.0 or abs(half) < tol:
            return x
        bisect = True
        if abs(last) > tol and abs(fx) < abs(fp):
            if p == c:                     # two points: the secant
                trial = -fx * (x - p) / (fx - fp)
            else:                          # three points: inverse quadratic
                dp = (fp - fx) / (p - x)
                dc = (fc - fx) / (c - x)
                trial = -fx * (fc * dc - fp * dp) / (dc * dp * (fc - fp))
            if 2.0 * abs(trial) < min(abs(last), 3.0 * abs(half) - tol):
                last, step = step, trial
                bisect = False
        if bisect:
            last = step = half
        p, fp = x, fx
        x += step if abs(step) > tol else math.copysign(tol, half)
        fx = float(f(x))
    return x


def brent_minimum(f: Callable[[float], float], lo: float, hi: float, *, xatol: float = 1e-5,
                  maxiter: int = 500) -> tuple[float, float]:
    """``(x, f(x))`` at a local minimum of ``f`` on ``[lo, hi]``.

    Brent's ``localmin``: a parabola through the best three points gives the step
    while it falls inside the interval and shrinks fast enough; a golden-section step
    into the larger part otherwise. It stops when the interval is within about
    ``2 (sqrt(eps) |x| + xatol / 3)`` of the best point, or after ``maxiter``
    evaluations (at least 2). A NaN value counts as worse than any number, the first
    one included (it is taken as ``+inf``, so the search moves off it; the answer is
    then ``+inf`` if no point had a number).
    """
    def value(t):
        y = float(f(t))
        return math.inf if math.isnan(y) else y
    root_eps = _ROOT_EPS_MIN
    a, b = float(lo), float(hi)
    x = w = v = a + _GOLDEN * (b - a)      # best, second best, previous second best
    fx = value(x)
    fw = fv = fx
    d = e = 0.0                            # this step, the one before last
    for _ in range(max(int(maxiter) - 1, 1)):
        m = 0.5 * (a + b)
        tol = root_eps * abs(x) + xatol / 3.0
        if abs(x - m) <= 2.0 * tol - 0.5 * (b - a):
            break
        golden = True
        if abs(e) > tol:                   # try the parabola through x, w, v
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            s = (x - v) * q - (x - w) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                s = -s
            q = abs(q)
            e_prev, e = e, d
            if abs(s) < abs(0.5 * q * e_prev) and q * (a - x) < s < q * (b - x):
                d = s / q
                u = x + d
                if u - a < 2.0 * tol or b - u < 2.0 * tol:   # too near an end
                    d = tol if m >= x else -tol
                golden = False
        if golden:
            e = (a - x) if x >= m else (b - x)
            d = _GOLDEN * e
        u = x + (d if abs(d) >= tol else math.copysign(tol, d) if d != 0 else tol)
        fu = value(u)
        if fu <= fx:                       # u is the new best point
            if u >= x:
                a = x
            else:
                b = x
            v, fv, w, fw, x, fx = w, fw, x, fx, u, fu
        else:
            if u < x:
                a = u
            else:
                b = u
            if fu <= fw or w == x:
                v, fv, w, fw = w, fw, u, fu
            elif fu <= fv or v == x or v == w:
                v, fv = u, fu
    return x, fx
