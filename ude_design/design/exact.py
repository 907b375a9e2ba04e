"""Exact discrete-time design (``[design].discretization = "exact"``).

The controller is designed on the sampled model instead of being a continuous
design emulated. Per output ``i`` (after ``B0^-1``: the input of channel ``i`` is
``w_i = (B0 u)_i``, held over the sample like ``u``) the UDE-form chain the
structure runs on, extended by ``k`` disturbance states ``delta = (d, d', ...,
d^(k-1))`` (``k = 1`` for the ESO, the UDE filter's order otherwise)::

    z = (y_i, ..., y_i^(lam-1), delta),   z' = A z + e_lam w_i,   y_i = C z
    A = [[companion(a_bar_i), e_lam e_1^T], [0, N_k]]      (N_k: the k-chain)

(``known_linear = "none"``: the integrator chain). Its zero-order-hold pair is
``Phi = e^(A T)``, ``Gamma = int_0^T e^(A t) dt e_lam``, computed with mpmath (one
``expm`` of the augmented matrix, 40 digits or more) and rounded to 25
significant digits for the C, so the C text does not depend on the machine's
linear algebra.

Outer loop: a discrete state feedback ``K`` on the ``lam``-state block ``(Phi_p,
Gamma_p)`` of that pair, by Ackermann's formula (which places repeated poles,
where ``scipy.signal.place_poles`` refuses multiplicities beyond the input rank),
so that ``Phi_p - Gamma_p K`` has its eigenvalues at ``exp(lambda_j T)``. The law
is ``w = r^(lam) - a_bar r_vec + K (r_vec - y_hat) - d_hat``, written as eq. 6's ``v
= r^(lam) + m (r_vec - y_hat)`` with ``w = v - a_bar y_hat - d_hat``: ``m = K -
a_bar``. The discrete feedback no longer cancels ``a_bar`` term by term and then
places a companion matrix; the two are one gain. The feedforward keeps a constant
setpoint an equilibrium of the sampled model: ``(Phi_p - I) r + Gamma_p w_ff = M
(A_p r + e_lam w_ff)`` with ``M = int_0^T e^(A_p t) dt`` invertible, the continuous
condition.

Estimators, all placed at ``exp(p T)`` for the requested continuous poles ``p``:

ESO (``observer_iol_eso``; ``observer_iol_udem`` with ``implemented_poles``)
    The observer forms of Miklosovic, Radke and Gao (2006) and Herbst (2013).
    ``predictive``: ``zp_(k+1) = Phi zp_k + Gamma w_k + Lp (y_k - C zp_k)``, ``u_k``
    from ``zp_k``; error dynamics ``Phi - Lp C``, ``Lp`` by duality (Ackermann on
    ``(Phi^T, C^T)``). ``current``: the state is the prediction ``zp_k``;
    ``output(meas_k)`` corrects it, ``zc_k = zp_k + Lc (y_k - C zp_k)``, and computes
    ``u_k`` from ``zc_k`` (no built-in latency); ``update(u_applied)`` predicts
    ``zp_(k+1) = Phi zc_k + Gamma w_k``. Error dynamics ``Phi - Lc C Phi``; ``Lc`` by
    Ackermann on ``(Phi^T, (C Phi)^T)``.
Observer and UDE (``observer_iol_udem``, the paper's meaning of the poles)
    The observer gain ``Lx`` of the ``lam`` derivatives alone places ``Phi_p - Lx C``
    (``Phi_p - Lx C Phi_p`` in the current form) at ``exp(p T)``; the UDE runs on the
    observer's estimates: ``delta_hat_(k+1) = Phi_dd delta_hat_k + g (y_hat_(k+1),lam -
    prediction)``, whose filter ``Phi_dd - g c`` (``c`` the row of ``Phi`` that
    carries ``delta`` into ``y^(lam-1)``) has its ``k`` poles at ``exp(-T/tau)``. With
    the estimates in place of the measured derivatives the innovation is ``Lx_lam
    e_k``, so the implemented estimator is the ESO of order ``lam + k`` with the gain
    ``(Lx, g Lx_lam)``, and its poles are not the product of the two sets (as in
    continuous time, docs/design.md): the fragility check and its remedy apply.
Measured UDE (``iol_udem``, ``iol_ude``: the filter only)
    The derivatives are measured: a reduced-order observer of ``delta``,
    ``delta_hat_k = Phi_dd delta_hat_(k-1) + g (y^(lam-1)_k - (Phi_p ybar_(k-1) +
    Gamma_p w_(k-1))_lam - c delta_hat_(k-1))`` with ``Phi_dd - g c`` at
    ``exp(-T/tau)`` (``k``-fold). It is stored as ``sigma_k = delta_hat_k - g
    y^(lam-1)_k`` (``k`` states per output, as the continuous filter), so ``d_hat_k``
    uses the measurement of the same sample. For ``iol_ude`` the chain is the
    inverted model's (``a_bar = 0``) and ``w = a(x_k) + B(x_k) u``.

The sampled pair is not observable (nor the input pair controllable) when two modes
of the chain alias, ``(s_1 - s_2) T = 2 pi j k`` with ``k != 0`` (a plant mode with
``omega T = k pi``, or one at ``2 pi k / T`` beside the extended state's 0): such a
design is refused with that reason.

Everything here is computed for any ``T``: the structures' ``exact_linear_controller``
builds the linear controller at another sample time (a redesign, on a double
precision pair), for the largest stable sample time and the recommended one.
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
import sympy as sp

from ..errors import DesignError

__all__ = ["FORMS", "zoh_chain", "ackermann", "channel_design", "to_rational", "outer_design",
           "eso_design", "observer_ude_design", "implemented_design", "measured_gain",
           "eso_linear_controller", "measured_linear_controller", "build_discrete_eso",
           "discrete_measured_ude", "chain_pair_rational", "s_plane_of"]

#: ``[design].observer_form`` values.
FORMS = ("current", "predictive")


def _dps(T: float, n: int, base: int = 40) -> int:
    """Working digits: ``base``, plus what the chain's controllability matrix loses at
    small ``T`` (its columns scale as ``T^k``)."""
    return base + int(n * max(0.0, -math.log10(float(T))))


def _mpf(v):
    return mpmath.mpf(repr(float(v)))


def _chain_matrix(a_bar, ext: int) -> tuple:
    """``(A, B)`` of the chain with ``ext`` disturbance states (module docstring)."""
    lam = len(a_bar)
    n = lam + ext
    A = mpmath.zeros(n, n)
    for k in range(lam - 1):
        A[k, k + 1] = 1
    for k in range(lam):
        A[lam - 1, k] = _mpf(a_bar[k])
    if ext:
        A[lam - 1, lam] = 1
    for j in range(ext - 1):
        A[lam + j, lam + j + 1] = 1
    B = mpmath.zeros(n, 1)
    B[lam - 1, 0] = 1
    return A, B


def zoh_chain(a_bar, T: float, ext: int = 1):
    """``(Phi, Gamma)`` of the chain (module docstring) as mpmath matrices, at the working
    precision of the caller's ``mpmath.workdps``."""
    A, B = _chain_matrix(a_bar, ext)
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


def _pair_float(a_bar, T: float, ext: int) -> tuple:
    """:func:`zoh_chain` in double precision (the stability scans)."""
    from .discretize import expm_scaled
    A, B = _chain_matrix(a_bar, ext)
    n = A.rows
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = np.array(A.tolist(), float) * T
    aug[:n, n] = np.array(B.tolist(), float).reshape(n) * T
    with np.errstate(over="ignore", invalid="ignore"):
        E = expm_scaled(aug)
    if not np.all(np.isfinite(E)):
        raise DesignError("the sampled chain overflows double precision at this sample time")
    return mpmath.matrix(E[:n, :n].tolist()), mpmath.matrix(E[:n, n].reshape(n, 1).tolist())


def _check_aliasing(a_bar, T: float, where: str, what: str, time_unit: str = "s") -> None:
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
                    f"{where}: at T = {T:g} {time_unit} the sampled {what} is not observable "
                    f"(nor the input controllable): the modes {fa} and {fb} alias ((s1 - s2) T "
                    f"= 2 pi j {k}, a mode with omega T = k pi); choose another sample time")


def _poly_z(poles, T: float):
    """Real coefficients (highest first) of ``prod (z - exp(p T))``."""
    c = [mpmath.mpc(1)]
    Tm = _mpf(T)
    for p in poles:
        z = mpmath.exp(mpmath.mpc(_mpf(complex(p).real), _mpf(complex(p).imag)) * Tm)
        c = [a - z * b for a, b in zip(c + [0], [0] + c)]
    return [mpmath.re(v) for v in c]


def ackermann(Phi, Gam, coeffs):
    """``K`` (a list of n mpmath numbers) with ``det(zI - Phi + Gam K) = coeffs`` (monic,
    highest first): ``K = e_n^T W^-1 p(Phi)``, ``W = [Gam, Phi Gam, ..., Phi^(n-1) Gam]``."""
    n = Phi.rows
    cols, v = [], Gam
    for _ in range(n):
        cols.append(v)
        v = Phi * v
    W = mpmath.matrix([[cols[j][i, 0] for j in range(n)] for i in range(n)])
    P = mpmath.eye(n) * coeffs[0]           # Horner: p(Phi)
    for c in coeffs[1:]:
        P = P * Phi + mpmath.eye(n) * c
    en = mpmath.zeros(n, 1)
    en[n - 1, 0] = 1
    try:
        x = mpmath.lu_solve(W.T, en)        # x^T = e_n^T W^-1
    except (ZeroDivisionError, TypeError):     # a zero (or, in mpmath, a NaN) pivot
        raise DesignError("the sampled pair is numerically not controllable (observable) at "
                          "this sample time: its modes are lost in the hold; choose another "
                          "sample time") from None
    K = x.T * P
    return [K[0, j] for j in range(n)]


def _block(M, r0, r1, c0, c1):
    return mpmath.matrix([[M[i, j] for j in range(c0, c1)] for i in range(r0, r1)])


def _col(values):
    return mpmath.matrix([[v] for v in values])


def _observer(Phi, poles, T: float, form: str) -> list:
    """The gain placing ``Phi - L C`` (predictive) or ``Phi - L C Phi`` (current), ``C =
    e_1^T``, at ``exp(poles T)``: Ackermann on the dual pair."""
    n = Phi.rows
    C = mpmath.zeros(1, n)
    C[0, 0] = 1
    Cv = C * Phi if form == "current" else C
    return ackermann(Phi.T, Cv.T, _poly_z(poles, T))


def _filter_gain(Phi, lam: int, k: int, tau: float, T: float) -> tuple:
    """``(g, c)``: ``Phi_dd - g c`` at ``exp(-T/tau)`` (``k``-fold), ``c`` the row of ``Phi``
    carrying ``delta`` into ``y^(lam-1)``."""
    Pdd = _block(Phi, lam, lam + k, lam, lam + k)
    c = _block(Phi, lam - 1, lam, lam, lam + k)
    g = ackermann(Pdd.T, c.T, _poly_z([-1.0 / float(tau)] * k, T))
    return g, [c[0, j] for j in range(k)]


def channel_design(a_bar, T: float, *, outer=None, kind: str = "outer", form: str = "current",
                   observer=None, tau=None, order: int = 1, numeric: bool = False,
                   where: str = "[design]", time_unit: str = "s") -> dict:
    """The exact discrete design of one output channel, as mpmath numbers.

    ``kind``: ``"outer"`` (``K`` only), ``"eso"`` (ESO gain ``L`` for ``observer``'s
    ``lam + 1`` poles), ``"implemented"`` (the same, and the implied ``tau``),
    ``"observer_ude"`` (``L = (Lx, g Lx_lam)`` of order ``lam + order``) or
    ``"measured"`` (the filter gain ``g``). ``numeric``: the pair in double precision
    (the scans over ``T``), else with mpmath. ``where`` and ``time_unit`` (the plant's)
    name the table and the unit of ``T`` in a refusal.

    Returns
    -------
    dict
        ``K``, ``m`` (``K - a_bar``; None without ``outer``), ``L``, ``g``, ``c``, ``tau``
        (where they apply), ``Phi``, ``Gamma``, ``ext``.
    """
    try:
        return _channel_design(a_bar, T, outer=outer, kind=kind, form=form, observer=observer,
                               tau=tau, order=order, numeric=numeric, where=where,
                               time_unit=time_unit)
    except DesignError as exc:
        if str(exc).startswith(where):
            raise
        raise DesignError(f"{where}: at T = {T:g} {time_unit} {exc}") from None


def _channel_design(a_bar, T, *, outer, kind, form, observer, tau, order, numeric, where,
                    time_unit):
    lam = len(a_bar)
    ext = {"outer": 0, "eso": 1, "implemented": 1}.get(kind, int(order))
    _check_aliasing(a_bar, T, where, "pair of the chain", time_unit)
    with mpmath.workdps(_dps(T, lam + ext, 20 if numeric else 40)):
        Phi, Gam = (_pair_float if numeric else zoh_chain)(a_bar, T, ext)
        out = {"Phi": Phi, "Gamma": Gam, "ext": ext, "K": None, "m": None}
        if outer is not None:
            K = ackermann(_block(Phi, 0, lam, 0, lam), _block(Gam, 0, lam, 0, 1),
                          _poly_z(outer, T))
            out["K"] = K
            out["m"] = [K[j] - _mpf(a_bar[j]) for j in range(lam)]
        if kind in ("eso", "implemented"):
            out["L"] = _observer(Phi, observer, T, form)
            if kind == "implemented" and not numeric:      # the scans need L alone
                L = out["L"]
                c = Phi[lam - 1, lam]
                beta = 1 - L[lam] / L[lam - 1] * c if L[lam - 1] != 0 else mpmath.mpf(-1)
                if not 0 < beta < 1:
                    raise DesignError(
                        f"{where}.implemented_poles: at T = {T:g} {time_unit} the placed "
                        f"estimator has no UDE filter pole inside (0, 1) (exp(-T/tau) = {float(beta):.4g}): no tau "
                        "realises it; choose other poles or the ESO (observer_iol_eso)")
                out["tau"] = -_mpf(T) / mpmath.log(beta)
        elif kind == "observer_ude":
            Lx = _observer(_block(Phi, 0, lam, 0, lam), observer, T, form)
            g, c = _filter_gain(Phi, lam, ext, tau, T)
            out.update(L=Lx + [gj * Lx[lam - 1] for gj in g], g=g, c=c)
        elif kind == "measured":
            g, c = _filter_gain(Phi, lam, ext, tau, T)
            out.update(g=g, c=c)
        return out


def to_rational(v) -> sp.Rational:
    """An mpmath number as a rational of its 25 significant digits (deterministic text)."""
    return sp.Rational(mpmath.nstr(v, 25))


def chain_pair_rational(a_bar, T: float, ext: int = 1) -> tuple:
    """``(Phi, Gamma)`` of the chain as sympy rationals (25 significant digits)."""
    with mpmath.workdps(_dps(T, len(a_bar) + ext)):
        Phi, Gam = zoh_chain(a_bar, T, ext)
        n = Phi.rows
        return (sp.Matrix(n, n, lambda i, j: to_rational(Phi[i, j])),
                sp.Matrix(n, 1, lambda i, j: to_rational(Gam[i, 0])))


def _floats(M) -> np.ndarray:
    return np.array(M.tolist(), float)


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


def outer_design(a_bar, poles, T: float, where: str, time_unit: str = "s") -> tuple:
    """Eq. 6's gains ``m = K - a_bar`` (rationals) of the exact outer loop, and the placed
    poles mapped back (double: the conditioning check and ``outer_achieved``)."""
    ch = channel_design(a_bar, T, outer=poles, where=where, time_unit=time_unit)
    m = tuple(to_rational(v) for v in ch["m"])
    Pf, Gf = _floats(ch["Phi"]), _floats(ch["Gamma"]).reshape(-1)
    K = np.array([float(v) for v in m]) + np.array([float(v) for v in a_bar])
    placed = check_double(poles, Pf - np.outer(Gf, K), T, m, where)
    return m, placed


def _error_matrix(Phi: np.ndarray, L: np.ndarray, form: str) -> np.ndarray:
    C = np.zeros(Phi.shape[0])
    C[0] = 1.0
    return Phi - np.outer(L, C @ Phi) if form == "current" else Phi - np.outer(L, C)


def eso_design(a_bar, poles, T: float, form: str, where: str, time_unit: str = "s") -> tuple:
    """The ESO gain of ``form`` (rationals) and its placed poles mapped back (double)."""
    ch = channel_design(a_bar, T, kind="eso", observer=poles, form=form, where=where,
                        time_unit=time_unit)
    L = tuple(to_rational(v) for v in ch["L"])
    M = _error_matrix(_floats(ch["Phi"]), np.array([float(v) for v in L]), form)
    return L, check_double(poles, M, T, L, where)


def implemented_design(a_bar, poles, T: float, form: str, where: str,
                       time_unit: str = "s") -> tuple:
    """``observer_iol_udem``'s ``implemented_poles``: the ESO gain (rationals), the implied
    ``tau`` and the placed poles mapped back."""
    ch = channel_design(a_bar, T, kind="implemented", observer=poles, form=form, where=where,
                        time_unit=time_unit)
    L = tuple(to_rational(v) for v in ch["L"])
    M = _error_matrix(_floats(ch["Phi"]), np.array([float(v) for v in L]), form)
    return L, float(ch["tau"]), check_double(poles, M, T, L, where)


def observer_ude_design(a_bar, poles, tau: float, order: int, T: float, form: str,
                        where: str, time_unit: str = "s") -> tuple:
    """``observer_iol_udem`` in the paper's meaning: the gain ``(Lx, g Lx_lam)`` of order
    ``lam + order`` (rationals), and the observer's poles mapped back (``Phi_p - Lx C``
    or ``Phi_p - Lx C Phi_p``, double)."""
    lam = len(a_bar)
    ch = channel_design(a_bar, T, kind="observer_ude", observer=poles, tau=tau, order=order,
                        form=form, where=where, time_unit=time_unit)
    L = tuple(to_rational(v) for v in ch["L"])
    Pxx = _floats(ch["Phi"])[:lam, :lam]
    M = _error_matrix(Pxx, np.array([float(v) for v in L[:lam]]), form)
    return L, check_double(poles, M, T, L[:lam], where)


def measured_gain(a_bar, tau: float, order: int, T: float, where: str,
                  time_unit: str = "s") -> tuple:
    """The measured UDE's filter gain ``g`` (rationals) and the pair's rational parts
    ``(Phi, Gamma, g, c)`` the controller uses (module docstring)."""
    ch = channel_design(a_bar, T, kind="measured", tau=tau, order=order, where=where,
                        time_unit=time_unit)
    n = len(a_bar) + order
    return (sp.Matrix(n, n, lambda i, j: to_rational(ch["Phi"][i, j])),
            sp.Matrix(n, 1, lambda i, j: to_rational(ch["Gamma"][i, 0])),
            tuple(to_rational(v) for v in ch["g"]), tuple(to_rational(v) for v in ch["c"]))


# ------------------------------------------------------------------ the controllers
def build_discrete_eso(analysis, *, structure: str, m_gains, L, realisation: str,
                       sample_time: float, form: str, ext, docs, delay: int = 0):
    """The exact discrete ESO controller: per output the state is the predicted estimate
    ``zp`` of ``(y, ..., y^(lam-1), delta)`` (``ext[i]`` disturbance states, ``d_hat =
    delta_1``); ``u`` from the corrected ``zc = zp + Lc (y - zp_1)`` (``current``) or from
    ``zp`` (``predictive``); ``x_next = Phi zc + Gamma (B0 ua)_i`` or ``Phi zp + Gamma
    (B0 ua)_i + Lp (y - zp_1)``. ``docs(i, form)``: the state documentation of output ``i``.

    ``delay = 1`` (``[design].computation_delay``): the ``u`` computed at ``k`` is applied
    over the sample after. The state gains the held inputs ``p`` (``p_k = u_(k-1)``, what
    the plant gets over sample ``k``; ``p_(k+1) = ua``); the estimate is propagated with
    ``B0 p``, and ``u_k`` comes from the one-step prediction ``zp_(k+1)`` (the state's
    next value) instead of ``zc_k``/``zp_k``. With the augmented state ``(z, p)`` the
    feedback ``w_k = ... K (r - y_hat_(k+1)) - d_hat_(k+1)`` is ``K_aug = (K Phi, K
    Gamma)``, which places ``exp(lambda T)`` and one pole at ``z = 0`` per input."""
    from .structures.base import Builder, _syms, output_doc
    b = Builder(analysis, m_gains=m_gains, realisation=realisation)
    plant = analysis.plant
    m, lams = b.m, b.lams
    meas = _syms("y", m)
    meas_doc = tuple(output_doc(plant, i) for i in range(m))
    s_list, chans = [], []
    for i in range(m):
        z = [sp.Symbol(f"s{len(s_list) + k}", real=True) for k in range(lams[i] + ext[i])]
        s_list.extend(z)
        chans.append(z)
    w_applied = b.B0 * sp.Matrix(b.ua)
    held = [sp.Symbol(f"s{len(s_list) + j}", real=True) for j in range(m)] if delay else []
    w_model = b.B0 * sp.Matrix(held) if delay else w_applied   # the input over this sample
    used, x_next, init, state_doc, no_corr, d_states, pairs = [], [], [], [], {}, [], []
    for i in range(m):
        n = lams[i] + ext[i]
        zp = chans[i]
        e = b.assign(f"e{i}", meas[i] - zp[0])
        no_corr[meas[i]] = zp[0]
        used.append([b.assign(f"zc{i}_{k}", zp[k] + L[i][k] * e) for k in range(n)]
                    if form == "current" else list(zp))
        pairs.append(chain_pair_rational([float(v) for v in analysis.ude_form.a_bar[i]],
                                         sample_time, ext[i]))
    rows = []
    for i in range(m):
        n = lams[i] + ext[i]
        Phi, Gam = pairs[i]
        e = sp.Symbol(f"e{i}", real=True)
        ch = []
        for k in range(n):
            row = sum((Phi[k, j] * used[i][j] for j in range(n)), sp.Integer(0)) \
                + Gam[k, 0] * w_model[i]
            if form == "predictive":
                row += L[i][k] * e
            # with the delay the law uses this prediction: share it with update()
            ch.append(b.assign(f"zq{i}_{k}", row) if delay else row)
        rows.append(ch)
        x_next.extend(ch)
        init.append(meas[i])
        init.extend([sp.Integer(0)] * (n - 1))
        state_doc.extend(docs(i, form))
        d_states.extend(s_list.index(q) for q in chans[i][lams[i]:])
    est = rows if delay else used
    yhat = [est[i][:lams[i]] for i in range(m)]
    d_list = [est[i][lams[i]] for i in range(m)]
    v = [b.outer(i, yhat[i]) for i in range(m)]
    u = b.ude_form_control(yhat, v, d_list)
    if delay:
        s_list.extend(held)
        x_next.extend(b.ua)
        init.extend([sp.Integer(0)] * m)
        state_doc.extend(held_doc(analysis.plant))
    return b.finish(structure=structure, s=tuple(s_list), meas=meas, meas_doc=meas_doc, u=u,
                    d_hat=d_list, init=init, state_doc=state_doc, no_correction=no_corr,
                    x_next=x_next, sample_time=sample_time, d_states=d_states)


def held_doc(plant) -> list:
    """The documentation of the held inputs of a design with a computation delay."""
    return [f"held input {name}: the u computed one sample earlier, applied over this "
            "sample (computation delay 1)" for name in map(str, plant.inputs)]


def discrete_measured_ude(b, ybars, w_applied, a_rows, *, tau, order, sample_time: float,
                          w_held=None, time_unit: str = "s"):
    """The measured UDE in discrete time (module docstring), per output: ``(s, d_hat,
    x_next, init, state_doc, preds)`` with ``sigma`` as the state. ``w_applied[i]``: the
    channel's input as the plant got it; ``a_rows[i]``: the chain's ``a_bar``.

    ``w_held`` (a computation delay of one sample): the channel's input over this sample,
    from the held inputs; the filter is driven by it, and ``preds[i] = (ybar_(k+1),
    d_hat_(k+1))`` is the one-step prediction ``Phi (ybar_k, delta_hat_k) + Gamma w_held``
    the law uses (``d_hat_(k+1) = (Phi_dd delta_hat_k)_1``). Without it ``preds`` is
    None."""
    s, d_list, x_next, init, doc = [], [], [], [], []
    preds = [] if w_held is not None else None
    w_model = w_held if w_held is not None else w_applied
    for i, lam in enumerate(b.lams):
        k = int(order[i])
        Phi, Gam, g, c = measured_gain([float(v) for v in a_rows[i]], tau[i], k, sample_time,
                                       "[design].ude", time_unit)
        sig = [sp.Symbol(f"s{len(s) + j}", real=True) for j in range(k)]
        s.extend(sig)
        x = ybars[i]
        dh = [b.assign(f"dh{i}_{j}", sig[j] + g[j] * x[lam - 1]) for j in range(k)]
        d_list.append(dh[0])
        pred = sum((Phi[lam - 1, j] * x[j] for j in range(lam)), sp.Integer(0)) \
            + Gam[lam - 1, 0] * w_model[i]
        if preds is not None:
            z = list(x) + dh
            yp = [b.assign(f"yq{i}_{r}", sum((Phi[r, j] * z[j] for j in range(lam + k)),
                                             sp.Integer(0)) + Gam[r, 0] * w_model[i])
                  for r in range(lam)]
            dp = b.assign(f"dq{i}", sum((Phi[lam, lam + j] * dh[j] for j in range(k)),
                                        sp.Integer(0)))
            preds.append((yp, dp))
        for r in range(k):
            row = sum(((Phi[lam + r, lam + j] - g[r] * c[j]) * dh[j] for j in range(k)),
                      sp.Integer(0))
            x_next.append(row - g[r] * pred)
            init.append(-g[r] * x[lam - 1])
        names = b.names[i]
        doc.append(f"UDE state sigma1 = d_hat - g1 y^(lambda-1) for {names} (exact discrete)")
        doc.extend(f"UDE state sigma{j + 1} for {names} (d^({j}) estimate - g{j + 1} y^(lambda-1))"
                   for j in range(1, k))
    return s, d_list, x_next, init, doc, preds


def chain_prediction(b, ybars, w_held, sample_time: float) -> list:
    """``iol`` with a computation delay: per output ``ybar_(k+1) = Phi_p ybar_k + Gamma_p
    w_held`` on the inverted model's chain (``a_bar = 0``, no disturbance state)."""
    out = []
    for i, lam in enumerate(b.lams):
        Phi, Gam = chain_pair_rational([0.0] * lam, sample_time, 0)
        x = ybars[i]
        out.append([b.assign(f"yq{i}_{r}", sum((Phi[r, j] * x[j] for j in range(lam)),
                                               sp.Integer(0)) + Gam[r, 0] * w_held[i])
                    for r in range(lam)])
    return out


def _fold_paper(design, Ad, Bmd, Bud, C, Dm, Dr):
    nr = Dr.shape[1]
    Brd = np.zeros((Ad.shape[0], nr))
    if design.realisation == "paper":
        # the estimator driven by the computed u
        Ad, Bmd, Brd = Ad + Bud @ C, Bmd + Bud @ Dm, Bud @ Dr
        Bud = np.zeros_like(Bud)
    return Ad, Bmd, Brd, Bud


def _pseudo(design, T, Ad, Bmd, Bud, C, Dm, Dr):
    """The pseudo-continuous form ``s' = (x_next - s)/T`` of a linear discrete controller."""
    from .linear import LinearController
    Ad, Bmd, Brd, Bud = _fold_paper(design, Ad, Bmd, Bud, C, Dm, Dr)
    ns = Ad.shape[0]
    return LinearController(A=(Ad - np.eye(ns)) / T, Bm=Bmd / T, Br=Brd / T, Bu=Bud / T,
                            C=C, Dm=Dm, Dr=Dr)


def eso_linear_controller(design, T: float, kind: str = "eso"):
    """The linear controller of an exact ESO-type design (``observer_iol_eso``,
    ``observer_iol_udem``) redesigned at sample time ``T`` (the same requested poles,
    ``tau``, form and realisation; the pair in double), in the pseudo-continuous form
    ``s' = (x_next - s)/T`` the stability tools read (forward Euler at ``T`` gives the map
    back). The controller is linear, so this is it exactly.

    ``kind``: ``"eso"``, ``"implemented"`` or ``"observer_ude"`` (:func:`channel_design`),
    or one such per output.
    """
    an = design.analysis
    lams = an.relative_degree
    m = design.plant.m
    form = design.observer_form
    B0 = np.array(an.ude_form.b0, float)
    Binv = np.linalg.inv(B0)
    order = design.order or (1,) * m
    kinds = [kind] * m if isinstance(kind, str) else list(kind)
    ne = sum(lam + (order[i] if kinds[i] == "observer_ude" else 1) for i, lam in enumerate(lams))
    delay = design.computation_delay
    ns = ne + (m if delay else 0)              # the held inputs p after the estimates
    nr = sum(lam + 1 for lam in lams)
    Ad, Bmd, Bud = np.zeros((ns, ns)), np.zeros((ns, m)), np.zeros((ns, m))
    if delay:
        Bud[ne:, :] = np.eye(m)                # p_(k+1) = ua
    Gs, Gm, Gr = np.zeros((m, ns)), np.zeros((m, m)), np.zeros((m, nr))
    so = ro = 0
    for i, lam in enumerate(lams):
        a = [float(v) for v in an.ude_form.a_bar[i]]
        tau = design.tau[i] if design.tau else None
        ch = channel_design(a, T, outer=design.outer_requested[i], kind=kinds[i], form=form,
                            observer=design.observer_requested[i], tau=tau, order=order[i],
                            numeric=True)
        Phi, Gam = _floats(ch["Phi"]), _floats(ch["Gamma"]).reshape(-1)
        n = Phi.shape[0]
        L = np.array([float(v) for v in ch["L"]])
        K = np.array([float(v) for v in ch["K"]])
        C = np.zeros(n)
        C[0] = 1.0
        if form == "current":                  # the estimate the law uses: Es s + Em y
            Es, Em = np.eye(n) - np.outer(L, C), L
            Ad_i, Bm_i = Phi @ Es, Phi @ Em
        else:
            Es, Em = np.eye(n), np.zeros(n)
            Ad_i, Bm_i = Phi - np.outer(L, C), L
        sl = slice(so, so + n)
        Ad[sl, sl] = Ad_i
        Bmd[sl, i] = Bm_i
        row = np.zeros(n)                      # w_i = ... + K (r_vec - y_hat) - d_hat
        row[:lam] = -K
        row[lam] = -1.0
        if delay:
            # propagated with the held input; the law on the prediction zp_(k+1)
            Ad[sl, ne:] = np.outer(Gam, B0[i, :])
            Gs[i, sl] = row @ Ad_i
            Gs[i, ne:] = row @ Ad[sl, ne:]
            Gm[i, i] = row @ Bm_i
        else:
            Bud[sl, :] = np.outer(Gam, B0[i, :])
            Gs[i, sl] = row @ Es
            Gm[i, i] = row @ Em
        Gr[i, ro:ro + lam] = K - np.array(a)
        Gr[i, ro + lam] = 1.0
        so, ro = so + n, ro + lam + 1
    return _pseudo(design, T, Ad, Bmd, Bud, Binv @ Gs, Binv @ Gm, Binv @ Gr)


def measured_linear_controller(design, T: float):
    """:func:`eso_linear_controller` for the measured UDE of ``iol_udem`` (module docstring)."""
    an = design.analysis
    lams = an.relative_degree
    m = design.plant.m
    B0 = np.array(an.ude_form.b0, float)
    Binv = np.linalg.inv(B0)
    nf = sum(design.order)
    delay = design.computation_delay
    ns = nf + (m if delay else 0)              # the held inputs p after the filter states
    nm = sum(lams)
    nr = sum(lam + 1 for lam in lams)
    Ad, Bmd, Bud = np.zeros((ns, ns)), np.zeros((ns, nm)), np.zeros((ns, m))
    Gs, Gm, Gr = np.zeros((m, ns)), np.zeros((m, nm)), np.zeros((m, nr))
    if delay:
        Bud[nf:, :] = np.eye(m)
    so = mo = ro = 0
    for i, lam in enumerate(lams):
        k = int(design.order[i])
        a = [float(v) for v in an.ude_form.a_bar[i]]
        ch = channel_design(a, T, outer=design.outer_requested[i], kind="measured",
                            tau=design.tau[i], order=k, numeric=True)
        Phi, Gam = _floats(ch["Phi"]), _floats(ch["Gamma"]).reshape(-1)
        g = np.array([float(v) for v in ch["g"]])
        c = np.array([float(v) for v in ch["c"]])
        K = np.array([float(v) for v in ch["K"]])
        Mf = Phi[lam:, lam:] - np.outer(g, c)
        el = np.zeros(lam)
        el[-1] = 1.0
        Em = np.outer(g, el)                   # delta_hat = sigma + Em x
        ss, sm = slice(so, so + k), slice(mo, mo + lam)
        Ad[ss, ss] = Mf
        Bmd[ss, sm] = Mf @ Em - np.outer(g, Phi[lam - 1, :lam])
        wu = np.outer(-g * Gam[lam - 1], B0[i, :])
        if delay:
            # the filter driven by the held input; the law on the prediction
            # ybar_(k+1) = Phi_p ybar + Phi_pd delta_hat + Gamma_p (B0 p)_i,
            # d_hat_(k+1) = (Phi_dd delta_hat)_1
            Ad[ss, nf:] = wu
            q = K @ Phi[:lam, lam:] + Phi[lam, lam:]
            Gs[i, ss] = -q
            Gs[i, nf:] = -(K @ Gam[:lam]) * B0[i, :]
            Gm[i, sm] = -K @ Phi[:lam, :lam] - q @ Em
        else:
            Bud[ss, :] = wu
            Gs[i, so] = -1.0
            Gm[i, sm] = -K - Em[0]
        Gr[i, ro:ro + lam] = K - np.array(a)
        Gr[i, ro + lam] = 1.0
        so, mo, ro = so + k, mo + lam, ro + lam + 1
    return _pseudo(design, T, Ad, Bmd, Bud, Binv @ Gs, Binv @ Gm, Binv @ Gr)


def implemented_s_plane(design, i: int) -> tuple:
    """The implemented estimator's poles of output ``i`` of an exact ESO-type design (its
    error dynamics, double, mapped back by ``ln z / T``)."""
    T = design.sample_time
    lam = design.analysis.relative_degree[i]
    ext = len(design.L[i]) - lam
    with mpmath.workdps(_dps(T, lam + ext)):
        Phi, _ = zoh_chain([float(v) for v in design.analysis.ude_form.a_bar[i]], T, ext)
    M = _error_matrix(_floats(Phi), np.array([float(v) for v in design.L[i]]),
                      design.observer_form)
    return s_plane_of(M, T)


_INVERSION: dict = {}


def _inversion_jacobians(design) -> tuple:
    """``(J_xi, J_w, B_0x)`` at the operating point: the Jacobians of the output
    derivatives ``xi(x)`` and of ``w = a(x) + B(x) u_0`` (``u_0 = -B(x_0)^-1 a(x_0)``, the
    controller's own at rest), and ``B(x_0)``; cached per design."""
    hit = _INVERSION.get(id(design))
    if hit is not None and hit[0] is design:
        return hit[1]
    an = design.analysis
    plant = an.plant
    m = plant.m
    x0 = dict(zip(plant.states, [sp.Float(v) for v in plant.operating_point]))
    exprs = an.xi.concat(an.a).concat(an.b).inline()
    nx = len(an.xi)
    xi = sp.Matrix(exprs[:nx])
    a = sp.Matrix(exprs[nx:nx + m])
    Bx = sp.Matrix(m, m, list(exprs[nx + m:]))
    B0x = np.array(Bx.xreplace(x0).evalf(30).tolist(), float)
    u0 = -np.linalg.solve(B0x, np.array(a.xreplace(x0).evalf(30).tolist(), float).reshape(m))
    X = sp.Matrix(plant.states)
    w = a + Bx * sp.Matrix([sp.Float(v) for v in u0])
    J_xi = np.array(xi.jacobian(X).xreplace(x0).evalf(30).tolist(), float)
    J_w = np.array(w.jacobian(X).xreplace(x0).evalf(30).tolist(), float)
    out = (J_xi, J_w, B0x)
    _INVERSION.clear()
    _INVERSION[id(design)] = (design, out)
    return out


def inversion_linear_controller(design, T: float, *, with_ude: bool):
    """:func:`eso_linear_controller` for ``iol`` / ``iol_ude`` (the inverted model's chain,
    ``a_bar = 0``; measured states), linearised at the operating point."""
    an = design.analysis
    lams = an.relative_degree
    m = design.plant.m
    n = design.plant.n
    J_xi, J_w, B0x = _inversion_jacobians(design)
    Binv = np.linalg.inv(B0x)
    order = design.order if with_ude else (0,) * m
    nf = sum(order)
    delay = design.computation_delay
    ns = nf + (m if delay else 0)              # the held inputs p after the filter states
    nr = sum(lam + 1 for lam in lams)
    Ad, Bmd, Bud = np.zeros((ns, ns)), np.zeros((ns, n)), np.zeros((ns, m))
    Gs, Gm, Gr = np.zeros((m, ns)), np.zeros((m, n)), np.zeros((m, nr))
    if delay:
        Bud[nf:, :] = np.eye(m)
    so = xo = ro = 0
    for i, lam in enumerate(lams):
        k = int(order[i])
        kind = "measured" if with_ude else "outer"
        ch = channel_design([0.0] * lam, T, outer=design.outer_requested[i], kind=kind,
                            tau=design.tau[i] if with_ude else None, order=max(k, 1),
                            numeric=True)
        K = np.array([float(v) for v in ch["K"]])
        Jx = J_xi[xo:xo + lam]                     # this output's derivatives
        Gr[i, ro:ro + lam] = K
        Gr[i, ro + lam] = 1.0
        Phi, Gam = _floats(ch["Phi"]), _floats(ch["Gamma"]).reshape(-1)
        if delay:
            # the law on the prediction ybar_(k+1) = Phi_p ybar + Phi_pd delta_hat +
            # Gamma_p w_held, w_held = a(x) + B(x) p linearised: J_w x + B(x0) p
            KG = K @ Gam[:lam]
            Gm[i] = -K @ Phi[:lam, :lam] @ Jx - KG * J_w[i] - J_w[i]
            Gs[i, nf:] = -KG * B0x[i]
        else:
            Gm[i] = -K @ Jx - J_w[i]
        if k:
            g = np.array([float(v) for v in ch["g"]])
            c = np.array([float(v) for v in ch["c"]])
            Mf = Phi[lam:, lam:] - np.outer(g, c)
            Em = np.outer(g, Jx[lam - 1])          # delta_hat = sigma + Em x
            ss = slice(so, so + k)
            Ad[ss, ss] = Mf
            Bmd[ss] = Mf @ Em - np.outer(g, Phi[lam - 1, :lam] @ Jx + Gam[lam - 1] * J_w[i])
            wu = np.outer(-g * Gam[lam - 1], B0x[i])
            if delay:
                Ad[ss, nf:] = wu
                q = K @ Phi[:lam, lam:] + Phi[lam, lam:]
                Gs[i, ss] = -q
                Gm[i] -= q @ Em
            else:
                Bud[ss] = wu
                Gs[i, so] = -1.0
                Gm[i] -= Em[0]
        so, xo, ro = so + k, xo + lam, ro + lam + 1
    return _pseudo(design, T, Ad, Bmd, Bud, Binv @ Gs, Binv @ Gm, Binv @ Gr)
