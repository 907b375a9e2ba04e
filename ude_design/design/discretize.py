"""Discretisation of the controller-observer (the map the generated C implements).

Every controller of :mod:`ude_design.design.controller` is affine in its own state:
``s' = A_c s + h(meas, ref, u_applied)`` with a constant ``A_c``. Over one sample
the measurement, reference and applied input are held (the plant side is
sampled separately, see :mod:`ude_design.design.stability`), so each method is a pair
``s_(k+1) = A_d s_k + B_d h_k``:

``euler``
    ``A_d = I + T A_c``, ``B_d = T I`` (written ``s + T s'`` in the C).
``rk4``
    The classical Runge-Kutta method with the inputs held over its stages. For
    an affine right-hand side it equals ``A_d = sum_(j<=4) (T A_c)^j / j!``,
    ``B_d = T sum_(j<=3) (T A_c)^j / (j+1)!`` exactly.
``tustin``
    The trapezoidal rule on the state with the inputs held:
    ``A_d = (I - T A_c/2)^-1 (I + T A_c/2)``, ``B_d = (I - T A_c/2)^-1 T``.
``zoh``
    Exact for the linear part: ``A_d = e^(A_c T)``, ``B_d = int_0^T e^(A_c t) dt``
    (computed with mpmath at 40 digits, so the C text does not depend on the
    machine's linear algebra).

``exact``
    Not an emulation: the controller is designed on the sampled model
    (:mod:`ude_design.design.exact`) and gives its map ``x_next`` itself, with
    ``s' = (x_next - s)/T`` for the tools written for ``s'``. On that form the pair
    is Euler's (``A_d = I + T A_c``), which turns it back into ``x_next`` exactly at
    the design's ``T``; at another ``T`` the controller is redesigned first.

``exact_pair`` gives rationals (for code); ``numeric_pair`` floats (for scans), and
``numeric_pair_each`` the floats at many sample times at once.
"""

from __future__ import annotations

from math import factorial

import mpmath
import numpy as np
import scipy.linalg
import sympy as sp

from ..errors import DesignError

__all__ = ["METHODS", "EMULATIONS", "exact_pair", "numeric_pair", "numeric_pair_each",
           "expm_scaled", "expm_scaled_each"]

#: The emulations of a continuous design.
EMULATIONS = ("euler", "tustin", "zoh", "rk4")
#: Every ``[design].discretization``: the emulations and the exact discrete design.
METHODS = EMULATIONS + ("exact",)


def _check(method: str) -> None:
    if method not in METHODS:
        raise DesignError(f"discretization {method!r} is not one of {', '.join(METHODS)}")


def exact_pair(A: sp.Matrix, T, method: str) -> tuple[sp.Matrix, sp.Matrix]:
    """``(A_d, B_d)`` as exact rational matrices (zoh: rounded from 40 digits)."""
    _check(method)
    n = A.rows
    I = sp.eye(n)
    if n == 0:
        return sp.zeros(0, 0), sp.zeros(0, 0)
    T = sp.Rational(repr(float(T)))
    if method in ("euler", "exact"):
        return I + T * A, T * I
    if method == "rk4":
        Ad, Bd, P = sp.zeros(n, n), sp.zeros(n, n), I
        for j in range(5):
            Ad += P / factorial(j)
            if j < 4:
                Bd += T * P / factorial(j + 1)
            P = P * (T * A)
        return Ad, Bd
    if method == "tustin":
        Minv = (I - T * A / 2).inv()
        return Minv * (I + T * A / 2), Minv * T
    with mpmath.workdps(40):
        aug = mpmath.zeros(2 * n, 2 * n)
        for i in range(n):
            for j in range(n):
                aug[i, j] = mpmath.mpf(sp.Rational(A[i, j]).p) / sp.Rational(A[i, j]).q * \
                    mpmath.mpf(T.p) / T.q
            aug[i, n + i] = mpmath.mpf(T.p) / T.q
        E = mpmath.expm(aug)
        Ad = sp.Matrix(n, n, lambda i, j: sp.Rational(mpmath.nstr(E[i, j], 25)))
        Bd = sp.Matrix(n, n, lambda i, j: sp.Rational(mpmath.nstr(E[i, n + j], 25)))
    return Ad, Bd


def numeric_pair(A: np.ndarray, T: float, method: str) -> tuple[np.ndarray, np.ndarray]:
    """``(A_d, B_d)`` in floating point (for stability scans over ``T``)."""
    Ad, Bd = numeric_pair_each(A, [T], method)
    return Ad[0], Bd[0]


def numeric_pair_each(A: np.ndarray, Ts, method: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`numeric_pair` at every sample time of ``Ts`` at once: ``(A_d, B_d)`` stacked,
    each of shape ``(len(Ts), n, n)`` (a scan over ``T`` in a few array operations
    instead of one call per point)."""
    _check(method)
    A = np.asarray(A, float)
    T = np.asarray(Ts, float).reshape(-1, 1, 1)
    n = A.shape[0]
    I = np.eye(n)
    if method in ("euler", "exact"):
        return I + T * A, T * I
    if method == "rk4":
        Ad, Bd = np.zeros((T.shape[0], n, n)), np.zeros((T.shape[0], n, n))
        P = np.broadcast_to(I, Ad.shape)
        TA = T * A
        for j in range(5):
            Ad = Ad + P / factorial(j)
            if j < 4:
                Bd = Bd + T * P / factorial(j + 1)
            P = P @ TA
        return Ad, Bd
    if method == "tustin":
        M = _inv_each(I - T * A / 2)
        with np.errstate(invalid="ignore"):   # inf x 0 of a singular sample time: NaN
            return M @ (I + T * A / 2), M * T
    aug = np.zeros((2 * n, 2 * n))
    aug[:n, :n] = A
    aug[:n, n:] = I
    E = expm_scaled_each(aug, T.ravel())
    return E[:, :n, :n], E[:, :n, n:]


def each_matrix(fn, S: np.ndarray, failed) -> list:
    """``fn`` (a LAPACK routine of NumPy's) of every matrix of the stack ``S``: in one
    call, or, where LAPACK cannot finish the stack, matrix by matrix, a matrix it fails
    on giving ``failed``, so that one sample time of a scan (far past the stable range,
    or exactly where a matrix is singular) does not end the scan nor change the others.
    With one matrix the error is raised, as ``fn`` raises it."""
    try:
        return list(fn(S))
    except np.linalg.LinAlgError:
        if S.shape[0] == 1:
            raise
    out = []
    for Sk in S:
        try:
            out.append(fn(Sk))
        except np.linalg.LinAlgError:
            out.append(failed)
    return out


def _inv_each(S: np.ndarray) -> np.ndarray:
    """The inverse of every matrix of the stack ``S`` (:func:`each_matrix`); one that is
    singular (tustin's ``I - T A / 2`` at ``T = 2 / a`` for a real eigenvalue ``a > 0``)
    gives ``inf`` (and the pair built on it no finite entry), so its loop counts as
    unstable."""
    return np.array(each_matrix(np.linalg.inv, S, np.full(S.shape[1:], np.inf)))


def expm_scaled(M: np.ndarray) -> np.ndarray:
    """``e^M``, computed on the balanced matrix so that the units of the states do not matter.

    ``M`` is first balanced by a diagonal similarity, ``M = D B D^-1`` (LAPACK's
    ``gebal`` through :func:`scipy.linalg.matrix_balance`, no permutation), then
    ``e^M = D e^B D^-1`` with :func:`scipy.linalg.expm`. A plant written in units whose
    states differ by many orders of magnitude (a MEMS actuator in SI units: metres of
    1e-6, coulombs of 1e-13) gives an augmented sampled matrix whose entries span 30
    orders; the scaling and squaring of ``M`` itself loses the small entries, the
    balanced one keeps them to rounding (tests/test_scale.py checks it against 60-digit
    mpmath). The balancing is exact (powers of 2), so nothing is lost in the transform.
    """
    return expm_scaled_each(M, [1.0])[0]


def expm_scaled_each(M: np.ndarray, ts) -> np.ndarray:
    """``e^(M t)`` for every ``t`` of ``ts``, stacked ``(len(ts), n, n)``: :func:`expm_scaled`
    with the balancing of ``M`` computed once. Balancing commutes with the scalar
    ``t`` (it equalises ratios of row and column norms, and its factors are powers of
    2), so ``e^(M t) = D e^(B t) D^-1`` with the same ``D`` at every ``t``. A ``t`` at
    which ``M t`` overflows gives a matrix of ``inf``."""
    M = np.asarray(M, float)
    t = np.asarray(ts, float).ravel()
    n = M.shape[0] if M.ndim == 2 else 0
    out = np.full((t.size, n, n), np.inf)
    if M.size == 0:
        return np.zeros((t.size, 0, 0))
    if not np.all(np.isfinite(M)):
        return out
    B, (d, _perm) = scipy.linalg.matrix_balance(M, permute=False, separate=True)
    with np.errstate(over="ignore", invalid="ignore"):
        Bt = B[None, :, :] * t[:, None, None]
    ok = np.all(np.isfinite(Bt), axis=(1, 2))
    if np.any(ok):
        out[ok] = d[None, :, None] * scipy.linalg.expm(Bt[ok]) / d[None, None, :]
    return out


# --------------------------------------------------------------------------- step
from dataclasses import dataclass  # noqa: E402


@dataclass(frozen=True)
class DiscreteStep:
    """The sampled controller as SymPy expressions (the math of the generated C).

    Symbols are those of the :class:`~ude_design.design.controller.ControllerModel`;
    ``base`` holds shared assignments. ``u`` is before saturation.

    Attributes
    ----------
    u, d_hat : tuple
        ``kappa(s_k, meas_k, ref_k)`` and the estimate of this sample.
    x_next : tuple
        ``Phi(s_k, meas_k, ref_k, ua_k)``.
    x_next_fused : tuple
        ``x_next`` with ``ua = u`` (no saturation): what ``step`` computes.
    singular : sympy.Expr or None
        ``det B(x)`` (``iol``, ``iol_ude``).
    init : tuple
        ``s_0(meas_0)``.
    A_d, B_d : sympy.Matrix
    x_next_nocorr, d_hat_nocorr : tuple
        An observer structure's map and estimate with a bad measurement: the
        measurement replaced by the observer's prediction (``no_correction``, so the
        innovation is 0) *before* the method is applied, every shared assignment
        inlined (no measurement left in them). Empty for Euler, whose map with the
        prediction as the measurement is already this one, and without an observer.
    """

    method: str
    sample_time: float
    base: object
    u: tuple
    d_hat: tuple
    x_next: tuple
    x_next_fused: tuple
    singular: object
    init: tuple
    A_d: object
    B_d: object
    x_next_nocorr: tuple = ()
    d_hat_nocorr: tuple = ()


def _affine_pair(sdot: sp.Matrix, s, T: float, method: str):
    """``(A_d, B_d, h)`` of ``sdot = A_c s + h`` (``sdot`` with no shared symbol left
    that depends on ``s``): the method's pair of the constant ``A_c``."""
    A = sdot.jacobian(sp.Matrix(s))
    if any(e.free_symbols for e in A):
        raise DesignError("the controller is not affine in its state (internal error)")
    Ad, Bd = exact_pair(A, T, method)
    return Ad, Bd, sdot.xreplace({si: sp.Integer(0) for si in s})


def _no_correction(c, T: float, method: str) -> tuple[tuple, tuple]:
    """``(x_next, d_hat)`` of the observer run without correction (:class:`DiscreteStep`)."""
    from ..model.program import Program
    nc = dict(c.no_correction)
    if not nc or method == "euler" or getattr(c, "x_next", None) is not None or not c.nstate:
        return (), ()
    n = c.nstate
    exprs = Program(c.base.assignments, tuple(c.sdot) + tuple(c.d_hat)).pruned().inline()
    sdot = sp.Matrix([sp.sympify(e).xreplace(nc) for e in exprs[:n]])
    d_hat = tuple(sp.sympify(e).xreplace(nc) for e in exprs[n:])
    Ad, Bd, h = _affine_pair(sdot, c.s, T, method)
    nxt = Ad * sp.Matrix(c.s) + Bd * h
    return tuple(nxt[i] for i in range(n)), d_hat


def discrete_step(controller, T: float, method: str) -> DiscreteStep:
    """The discrete controller of :func:`exact_pair` applied to ``controller``."""
    _check(method)
    c = controller
    n = c.nstate
    Tq = sp.Rational(repr(float(T)))
    sdot = sp.Matrix(c.sdot) if n else sp.zeros(0, 1)
    if n:
        # the shared assignments that depend on the state (the innovation e = y - y_hat,
        # d_hat) are part of A_c: substituted before the Jacobian, or their -L C and
        # -1/tau terms would be taken for held inputs (and every method become Euler)
        states, inline = set(c.s), {}
        for sym, e in c.base.assignments:
            e = sp.sympify(e).xreplace(inline)
            if e.free_symbols & states:
                inline[sym] = e
        Ad, Bd, h = _affine_pair(sdot.xreplace(inline), c.s, T, method)
    else:
        Ad, Bd, h = sp.zeros(0, 0), sp.zeros(0, 0), sp.zeros(0, 1)
    svec = sp.Matrix(c.s) if n else sp.zeros(0, 1)
    if getattr(c, "x_next", None) is not None:
        # a discrete-native controller (iol_tdc): its map itself; its sdot = (x_next - s)/T
        # is that map under forward Euler at this T, the only method it accepts
        if method not in ("euler", "exact") or float(T) != float(c.sample_time):
            raise DesignError(f"{c.structure} is defined in discrete time at T = {c.sample_time:g} "
                              f"(its own map); asked for {method} at T = {float(T):g}")
        x_next = list(c.x_next)
    elif method in ("euler", "exact"):
        x_next = [c.s[i] + Tq * c.sdot[i] for i in range(n)]
    else:
        nxt = Ad * svec + Bd * h                                  # sdot = A_c s + h
        x_next = [nxt[i] for i in range(n)]
    to_u = dict(zip(c.ua, c.u))
    fused = tuple(sp.sympify(e).xreplace(to_u) for e in x_next)
    x_nc, d_nc = _no_correction(c, T, method)
    return DiscreteStep(method=method, sample_time=float(T), base=c.base, u=c.u, d_hat=c.d_hat,
                        x_next=tuple(sp.sympify(e) for e in x_next), x_next_fused=fused,
                        singular=c.singular, init=c.init, A_d=Ad, B_d=Bd,
                        x_next_nocorr=x_nc, d_hat_nocorr=d_nc)
