"""Exact discrete-time design (``[design].discretization = "exact"``).

The controller is designed on the sampled model instead of being a continuous
design emulated. Per output ``i`` (after ``B0^-1``: the input of channel ``i`` is
``w_i = (B0 u)_i``, held over the sample like ``u``) the UDE-form chain the
structure runs on, with its extended state ``d`` (held over the sample too)::

    z = (y_i, y_i', ..., y_i^(lam-1), d_i),   z' = A z + e_lam w_i,   y_i = C z
    A = [[companion(a_bar_i), e_lam], [0, 0]]

(``known_linear = "none"``: the integrator chain). Its zero-order-hold pair is
``Phi = e^(A T)``, ``Gamma = int_0^T e^(A t) dt e_lam``, computed with mpmath (one
``expm`` of the augmented matrix, 40 digits or more, rounded to 25 significant
digits), so the C text does not depend on the machine's linear algebra.

Outer loop: a discrete state feedback ``K`` on the ``lam``-state block
``(Phi_p, Gamma_p)`` of the same pair, by Ackermann's formula (which places
repeated poles, where ``scipy.signal.place_poles`` refuses multiplicities
beyond the input rank), so that ``Phi_p - Gamma_p K`` has its eigenvalues at
``exp(lambda_j T)``. The law is ``w = r^(lam) - a_bar r_vec + K (r_vec - y_hat) -
d_hat``; it is written as eq. 6's ``v = r^(lam) + m (r_vec - y_hat)`` with
``w = v - a_bar y_hat - d_hat``, that is ``m = K - a_bar`` (the discrete feedback
no longer cancels ``a_bar`` term by term and then places a companion matrix: the
two are one gain). The feedforward keeps a constant setpoint an equilibrium of
the sampled model: ``(Phi_p - I) r + Gamma_p w_ff = M (A_p r + e_lam w_ff)`` with
``M = int_0^T e^(A_p t) dt`` invertible, the continuous condition.

Estimator (observer forms, Miklosovic, Radke and Gao 2006; Herbst 2013):

``predictive``
    ``zp_(k+1) = Phi zp_k + Gamma w_k + Lp (y_k - C zp_k)``; ``u_k`` from ``zp_k``.
    Error dynamics ``Phi - Lp C``; ``Lp`` by duality, Ackermann on ``(Phi^T, C^T)``.
``current``
    The state is the prediction ``zp_k``; ``output(meas_k)`` corrects it,
    ``zc_k = zp_k + Lc (y_k - C zp_k)``, and computes ``u_k`` from ``zc_k`` (no
    built-in latency); ``update(u_applied)`` predicts ``zp_(k+1) = Phi zc_k + Gamma
    w_k``. Error dynamics ``Phi - Lc C Phi``; ``Lc`` by Ackermann on ``(Phi^T, (C
    Phi)^T)``.

Both are placed at ``exp(p_j T)`` for the requested continuous poles ``p_j``. The
sampled pair is not observable (nor the input pair controllable) when two modes
of the chain alias, ``(s_1 - s_2) T = 2 pi j k`` with ``k != 0`` (a plant mode with
``omega T = k pi``, or one at ``2 pi k / T`` beside the extended state's 0): such a
design is refused with that reason.

Everything here is computed for any ``T``: :func:`eso_linear_controller` builds
the linear controller at another sample time (a redesign), for the largest
stable sample time and the recommended one.
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
import sympy as sp

from ..errors import DesignError

__all__ = ["FORMS", "zoh_chain", "ackermann", "outer_feedback", "observer_gain", "chain_design",
           "eso_linear_controller", "to_rational"]

#: ``[design].observer_form`` values.
FORMS = ("current", "predictive")


def _dps(T: float, n: int) -> int:
    """Working digits: 40, plus what the chain's controllability matrix loses at small
    ``T`` (its columns scale as ``T^k``)."""
    return 40 + int(n * max(0.0, -math.log10(float(T))))


def _mpf(v):
    return mpmath.mpf(repr(float(v)))


def _chain_matrix(a_bar, extended: bool) -> tuple:
    lam = len(a_bar)
    n = lam + (1 if extended else 0)
    A = mpmath.zeros(n, n)
    for k in range(lam - 1):
        A[k, k + 1] = 1
    for k in range(lam):
        A[lam - 1, k] = _mpf(a_bar[k])
    if extended:
        A[lam - 1, lam] = 1
    B = mpmath.zeros(n, 1)
    B[lam - 1, 0] = 1
    return A, B


def zoh_chain(a_bar, T: float, *, extended: bool):
    """``(Phi, Gamma)`` of the chain (module docstring) as mpmath matrices, at the working
    precision of the caller's ``mpmath.workdps``."""
    A, B = _chain_matrix(a_bar, extended)
    n = A.rows
    Tm = _mpf(T)
    aug = mpmath.zeros(n + 1, n + 1)
    for i in range(n):
        for j in range(n):
            aug[i, j] = A[i, j] * Tm
        aug[i, n] = B[i, 0] * Tm
    E = mpmath.expm(aug)
    Phi = mpmath.matrix([[E[i, j] for j in range(n)] for i in range(n)])
    Gam = mpmath.matrix([[E[i, n]] for i in range(n)])
    return Phi, Gam


def _check_aliasing(a_bar, T: float, extended: bool, where: str, what: str) -> None:
    """Refuse a sample time at which two modes of the chain alias (module docstring)."""
    lam = len(a_bar)
    Ap = np.zeros((lam, lam))
    for k in range(lam - 1):
        Ap[k, k + 1] = 1.0
    Ap[-1, :] = [float(v) for v in a_bar]
    modes = list(np.linalg.eigvals(Ap)) + [0.0]   # the extended state, or the hold's integrator
    for a in range(len(modes)):
        for b in range(a + 1, len(modes)):
            d = (complex(modes[a]) - complex(modes[b])) * T
            k = round(d.imag / (2 * math.pi))
            if k != 0 and abs(d - 2j * math.pi * k) < 1e-6:
                fa, fb = (f"{complex(z).real:.6g}{complex(z).imag:+.6g}j" for z in (modes[a], modes[b]))
                raise DesignError(
                    f"{where}: at T = {T:g} s the sampled {what} is not "
                    f"{'observable' if extended else 'controllable'}: the modes {fa} and {fb} "
                    f"alias ((s1 - s2) T = 2 pi j {k}, a mode with omega T = k pi); choose "
                    "another sample time")


def _poly_z(poles, T: float):
    """Real coefficients (highest first) of ``prod (z - exp(p T))``."""
    c = [mpmath.mpc(1)]
    Tm = _mpf(T)
    for p in poles:
        z = mpmath.exp(mpmath.mpc(_mpf(complex(p).real), _mpf(complex(p).imag)) * Tm)
        c = [a - z * b for a, b in zip(c + [0], [0] + c)]
    return [mpmath.re(v) for v in c]


def ackermann(Phi, Gam, coeffs):
    """``K`` (a 1 x n mpmath row) with ``det(zI - Phi + Gam K) = coeffs`` (monic, highest
    first): ``K = e_n^T W^-1 p(Phi)``, ``W = [Gam, Phi Gam, ..., Phi^(n-1) Gam]``."""
    n = Phi.rows
    cols, v = [], Gam
    for _ in range(n):
        cols.append(v)
        v = Phi * v
    W = mpmath.matrix([[cols[j][i, 0] for j in range(n)] for i in range(n)])
    # Horner: p(Phi) = (((Phi + c1) Phi + c2) Phi + ...) + c_n
    P = mpmath.eye(n) * coeffs[0]
    for c in coeffs[1:]:
        P = P * Phi + mpmath.eye(n) * c
    en = mpmath.zeros(n, 1)
    en[n - 1, 0] = 1
    x = mpmath.lu_solve(W.T, en)          # x^T = e_n^T W^-1
    return x.T * P


def to_rational(v) -> sp.Rational:
    """An mpmath number as a rational of its 25 significant digits (deterministic text)."""
    return sp.Rational(mpmath.nstr(v, 25))


def outer_feedback(a_bar, poles, T: float, where: str) -> list:
    """``K`` (``lam`` mpmath numbers) placing ``Phi_p - Gamma_p K`` at ``exp(poles T)``."""
    lam = len(a_bar)
    _check_aliasing(a_bar, T, False, where, "input pair (Phi_p, Gamma_p)")
    Phi, Gam = zoh_chain(a_bar, T, extended=False)
    K = ackermann(Phi, Gam, _poly_z(poles, T))
    return [K[0, j] for j in range(lam)]


def observer_gain(a_bar, poles, T: float, form: str, where: str):
    """The ESO gain (``lam + 1`` mpmath numbers) of ``form`` placing the error dynamics
    (``Phi - Lp C`` or ``Phi - Lc C Phi``) at ``exp(poles T)``; and ``(Phi, Gamma)``."""
    lam = len(a_bar)
    n = lam + 1
    _check_aliasing(a_bar, T, True, where, "pair (Phi, C) of the chain with its extended state")
    Phi, Gam = zoh_chain(a_bar, T, extended=True)
    C = mpmath.zeros(1, n)
    C[0, 0] = 1
    Cv = C * Phi if form == "current" else C
    K = ackermann(Phi.T, Cv.T, _poly_z(poles, T))
    return [K[0, j] for j in range(n)], Phi, Gam


def chain_design(a_bar, outer_poles, observer_poles, T: float, form: str, *, where_outer: str,
                 where_observer: str) -> dict:
    """The exact discrete design of one output channel, as mpmath numbers.

    Returns
    -------
    dict
        ``K`` (outer feedback), ``m`` (``K - a_bar``, eq. 6's gains), ``L`` (the ESO gain of
        ``form``; None without ``observer_poles``), ``Phi``, ``Gamma`` (of the extended
        chain; None without ``observer_poles``).
    """
    with mpmath.workdps(_dps(T, len(a_bar) + 1)):
        K = outer_feedback(a_bar, outer_poles, T, where_outer)
        out = {"K": K, "m": [K[j] - _mpf(a_bar[j]) for j in range(len(a_bar))],
               "L": None, "Phi": None, "Gamma": None}
        if observer_poles is not None:
            L, Phi, Gam = observer_gain(a_bar, observer_poles, T, form, where_observer)
            out.update(L=L, Phi=Phi, Gamma=Gam)
        return out


def eso_linear_controller(design, T: float):
    """The linear controller of an exact ``observer_iol_eso`` design redesigned at sample
    time ``T`` (the same requested poles, form and realisation; double precision,
    :func:`chain_design_float`), in the pseudo-continuous
    form ``s' = (x_next - s)/T`` the stability tools read (forward Euler at ``T`` gives
    the map back). The controller is linear, so this is it exactly.

    Returns
    -------
    LinearController
    """
    from .linear import LinearController
    an = design.analysis
    lams = an.relative_degree
    m = design.plant.m
    form = design.observer_form
    B0 = np.array(an.ude_form.b0, float)
    Binv = np.linalg.inv(B0)
    ns = sum(lam + 1 for lam in lams)
    nr = sum(lam + 1 for lam in lams)
    Ad, Bmd, Bud = np.zeros((ns, ns)), np.zeros((ns, m)), np.zeros((ns, m))
    # w = G_s s + G_m meas + G_r ref (u = B0^-1 w)
    Gs, Gm, Gr = np.zeros((m, ns)), np.zeros((m, m)), np.zeros((m, nr))
    so = ro = 0
    for i, lam in enumerate(lams):
        n = lam + 1
        a = [float(v) for v in an.ude_form.a_bar[i]]
        _check_aliasing(a, T, True, "[design].observer", "pair (Phi, C)")
        ch = chain_design_float(a, design.outer_requested[i], design.observer_requested[i], T, form)
        Phi, Gam, L, K = ch["Phi"], ch["Gamma"], ch["L"], ch["K"]
        C = np.zeros(n)
        C[0] = 1.0
        # the estimate the law uses: z_use = Es s + Em y
        if form == "current":
            Es, Em = np.eye(n) - np.outer(L, C), L
            Ad_i, Bm_i = Phi @ Es, Phi @ Em
        else:
            Es, Em = np.eye(n), np.zeros(n)
            Ad_i, Bm_i = Phi - np.outer(L, C), L
        sl = slice(so, so + n)
        Ad[sl, sl] = Ad_i
        Bmd[sl, i] = Bm_i
        Bud[sl, :] = np.outer(Gam, B0[i, :])
        # w_i = r^(lam) - a_bar r_vec + K (r_vec - y_hat) - d_hat
        row = np.concatenate([-K, [-1.0]])
        Gs[i, sl] = row @ Es
        Gm[i, i] = row @ Em
        Gr[i, ro:ro + lam] = K - np.array(a)
        Gr[i, ro + lam] = 1.0
        so, ro = so + n, ro + lam + 1
    C, Dm, Dr = Binv @ Gs, Binv @ Gm, Binv @ Gr
    Brd = np.zeros((ns, nr))
    if design.realisation == "paper":
        # the estimator driven by the computed u
        Ad, Bmd, Brd = Ad + Bud @ C, Bmd + Bud @ Dm, Bud @ Dr
        Bud = np.zeros_like(Bud)
    return LinearController(A=(Ad - np.eye(ns)) / T, Bm=Bmd / T, Br=Brd / T, Bu=Bud / T,
                            C=C, Dm=Dm, Dr=Dr)


def chain_pair_rational(a_bar, T: float) -> tuple:
    """``(Phi, Gamma)`` of the extended chain as sympy rationals (25 significant digits)."""
    with mpmath.workdps(_dps(T, len(a_bar) + 1)):
        Phi, Gam = zoh_chain(a_bar, T, extended=True)
        n = Phi.rows
        return (sp.Matrix(n, n, lambda i, j: to_rational(Phi[i, j])),
                sp.Matrix(n, 1, lambda i, j: to_rational(Gam[i, 0])))


def s_plane_of(M: np.ndarray, T: float) -> tuple:
    """The eigenvalues of a sampled matrix mapped back (``ln z / T``), sorted by real part."""
    if not M.size:
        return ()
    with np.errstate(divide="ignore"):
        vals = np.log(np.linalg.eigvals(np.asarray(M, float)).astype(complex)) / T
    return tuple(sorted((complex(v) for v in vals), key=lambda z: (z.real, z.imag)))


def check_double(requested, M: np.ndarray, T: float, gains, where: str) -> tuple:
    """The conditioning limit of :func:`~ude_design.design.limits.check_placed_poles` for a
    sampled matrix ``M`` built from the gains in double: its eigenvalues mapped back
    against the requested poles. Returns the mapped eigenvalues."""
    from . import limits
    placed = s_plane_of(M, T)
    coeffs = np.real(np.poly(np.array(placed, complex))) if placed else np.array([1.0])
    limits.check_placed_poles(requested, coeffs, gains, where)
    return placed


def outer_design(a_bar, poles, T: float, where: str) -> tuple:
    """Eq. 6's gains ``m = K - a_bar`` (rationals) of the exact outer loop, and the placed
    poles mapped back (double, for the conditioning check and ``outer_achieved``)."""
    with mpmath.workdps(_dps(T, len(a_bar) + 1)):
        ch = chain_design(a_bar, poles, None, T, "current", where_outer=where, where_observer=where)
        m = tuple(to_rational(v) for v in ch["m"])
        Phi, Gam = zoh_chain(a_bar, T, extended=False)
        Pf = np.array(Phi.tolist(), float)
        Gf = np.array(Gam.tolist(), float).reshape(-1)
    K = np.array([float(v) for v in m]) + np.array([float(v) for v in a_bar])
    placed = check_double(poles, Pf - np.outer(Gf, K), T, m, where)
    return m, placed


def eso_design(a_bar, poles, T: float, form: str, where: str) -> tuple:
    """The ESO gain of ``form`` (rationals) and its placed poles mapped back (double)."""
    n = len(a_bar) + 1
    with mpmath.workdps(_dps(T, n)):
        L, Phi, _ = observer_gain(a_bar, poles, T, form, where)
        Lq = tuple(to_rational(v) for v in L)
        Pf = np.array(Phi.tolist(), float)
    Lf = np.array([float(v) for v in Lq])
    C = np.zeros(n)
    C[0] = 1.0
    M = Pf - np.outer(Lf, C @ Pf) if form == "current" else Pf - np.outer(Lf, C)
    return Lq, check_double(poles, M, T, Lq, where)


# ------------------------------------------------------------ double precision, for scans
def _pair_float(a_bar, T: float, extended: bool) -> tuple:
    from .discretize import expm_small
    lam = len(a_bar)
    n = lam + (1 if extended else 0)
    aug = np.zeros((n + 1, n + 1))
    for k in range(lam - 1):
        aug[k, k + 1] = T
    aug[lam - 1, :lam] = np.array([float(v) for v in a_bar]) * T
    if extended:
        aug[lam - 1, lam] = T
    aug[lam - 1, n] = T
    E = expm_small(aug)
    return E[:n, :n], E[:n, n]


def _ackermann_float(Phi, Gam, zpoles) -> np.ndarray:
    """Ackermann in double with ``p(Phi)`` as the product ``prod (Phi - z_j I)`` (no
    cancellation in the monomial coefficients when the poles crowd near 1)."""
    n = Phi.shape[0]
    P = np.eye(n, dtype=complex)
    for z in zpoles:
        P = P @ (Phi - z * np.eye(n))
    W = np.column_stack([np.linalg.matrix_power(Phi, k) @ Gam for k in range(n)])
    x = np.linalg.solve(W.T, np.eye(n)[:, -1])
    return np.real(x @ P)


def chain_design_float(a_bar, outer_poles, observer_poles, T: float, form: str) -> dict:
    """:func:`chain_design` in double precision, in the coordinates ``T^k y^(k)`` (the
    chain's sampled pair is well conditioned there at any ``T``); for the scans over ``T``."""
    lam = len(a_bar)
    out = {}
    Dp = T ** np.arange(lam, dtype=float)
    Phi, Gam = _pair_float(a_bar, T, False)
    Phis = (Dp[:, None] * Phi) / Dp[None, :]
    Ks = _ackermann_float(Phis, Dp * Gam, np.exp(np.array(outer_poles, complex) * T))
    out["K"] = Ks * Dp
    De = T ** np.arange(lam + 1, dtype=float)
    De[lam] = T ** (lam - 1)            # d sits beside y^(lam-1) in the chain
    Phi, Gam = _pair_float(a_bar, T, True)
    Phis = (De[:, None] * Phi) / De[None, :]
    C = np.zeros(lam + 1)
    C[0] = 1.0
    Cv = C @ Phis if form == "current" else C
    Ls = _ackermann_float(Phis.T, Cv, np.exp(np.array(observer_poles, complex) * T))
    out.update(L=Ls / De, Phi=Phi, Gamma=Gam)
    return out
