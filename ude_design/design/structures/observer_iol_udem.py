"""``observer_iol_udem``: the paper's observer-based IOL + UDEM (eqs. 27-28, 38-39).

``meas[]`` holds the outputs; the observer (27), on the UDE form with ``a_bar``,
``b0`` and driven by ``u_applied`` (or the computed ``u``, realisation ``paper``),
estimates ``y_i, ..., y_i^(lam-1)``; ``u = B0^-1 (v - a_bar y_hat - d_hat)``.

The state holds ``d_hat`` itself rather than the UDE integrator ``xi``:
substituting (27) gives ``z_1' = beta_lam (y - y_hat_1)``, so the chain is
``q_1' = (k/tau) beta_lam (y - y_hat_1)``, ``q_(j+1)' = C(k,j+1)/(C(k,j) tau) q_j``,
``d_hat = sum q_j`` (no cancellation amplified by ``1/tau`` in float). Observer
and UDE together are an extended-state observer with polynomial
``s^k det(sI - A_p + L C_p) + beta_lam ((s + 1/tau)^k - s^k)``
(``s det(sI - A_p + L C_p) + beta_lam/tau`` for ``k = 1``), not eq. 37's
``det(sI - A_p + L C_p)(s + 1/tau)^k``.

Observer tables (``[design].observer``, per output): ``poles`` / ``time_constant``
(the paper's meaning: the poles of ``A_p - L C_p``), or ``implemented_poles``
(``lam + 1`` poles of the implemented estimator, first-order filter only: ``L``
from the top ``lam`` coefficients of ``prod (s - p_j)``, ``tau = beta_lam / t_0``).
Without a table the implemented estimator is placed at ``-w_o`` x ``(lam + 1)``
(``w_o``: :func:`~ude_design.design.structures.base.default_bandwidth`), or, with
a ``tau`` or a higher filter order, the observer at ``-w_o`` x ``lam`` with ``tau =
1/w_o``.
"""

from __future__ import annotations

from math import comb

import numpy as np
import sympy as sp

from ...errors import DesignError
from .base import (Builder, Estimator, Structure, _rat, _syms, check_stable_poles, default_bandwidth,
                   eig_sorted, eso_text_lines, output_doc, output_unit)
from .iol_udem import filter_matrix

__all__ = ["ObserverIolUdem", "build_observer", "observer_matrix", "estimator_polynomial"]


def observer_matrix(a_bar, L) -> sp.Matrix:
    """``A_p - L C_p`` (eqs. 26-27), exact."""
    from ..gains import companion
    lam = len(a_bar)
    Lc = sp.Matrix(list(L[:lam]))
    C = sp.zeros(1, lam)
    C[0, 0] = 1
    return companion([sp.Rational(repr(v)) for v in a_bar]) - Lc * C


def estimator_polynomial(a_bar, L, tau: float, order: int) -> np.ndarray:
    """Coefficients (highest first) of the implemented estimator's characteristic polynomial
    ``s^k P_o(s) + beta_lam ((s + 1/tau)^k - s^k)``, ``P_o = det(sI - A_p + L C_p)``."""
    from .. import limits
    lam = len(a_bar)
    P = np.asarray(limits.observer_polynomial(a_bar, [float(v) for v in L[:lam]]), float)
    k = int(order)
    out = np.concatenate([P, np.zeros(k)])
    filt = np.poly1d(np.poly([-1.0 / float(tau)] * k)) - np.poly1d([1.0] + [0.0] * k)
    tail = float(L[lam - 1]) * np.asarray(filt.coeffs, float)
    out[-len(tail):] += tail
    return out


def build_observer(analysis, *, structure: str, m_gains, L, realisation: str, extension):
    """The observer-based controller (eqs. 27-28) with ``extension(i, e, q, lam)`` giving
    the extended states' derivatives and documentation for output ``i``.

    ``extension`` returns ``(n_ext, sdot_list_of(q, e), docs)``; ``d_hat_i = sum q``.
    """
    b = Builder(analysis, m_gains=m_gains, realisation=realisation)
    plant = analysis.plant
    m, lams = b.m, b.lams
    meas = _syms("y", m)
    meas_doc = tuple(output_doc(plant, i) for i in range(m))
    exts = [extension(i, lams[i]) for i in range(m)]
    s_list, yhat, qs = [], [], []
    for i in range(m):
        yh = [sp.Symbol(f"s{len(s_list) + k}", real=True) for k in range(lams[i])]
        s_list.extend(yh)
        q = [sp.Symbol(f"s{len(s_list) + j}", real=True) for j in range(exts[i][0])]
        s_list.extend(q)
        yhat.append(yh)
        qs.append(q)
    s = tuple(s_list)
    d_list = [sum(q, sp.Integer(0)) for q in qs]
    v = [b.outer(i, yhat[i]) for i in range(m)]
    w_applied = b.B0 * sp.Matrix(b.ua)
    sdot, init, state_doc, no_corr = [], [], [], {}
    d_states = [s.index(q) for qq in qs for q in qq]
    for i in range(m):
        lam = lams[i]
        e = b.assign(f"e{i}", meas[i] - yhat[i][0])
        no_corr[meas[i]] = yhat[i][0]
        ay = b.a_bar_times(i, yhat[i])
        for kk in range(lam - 1):
            sdot.append(yhat[i][kk + 1] + L[i][kk] * e)
        sdot.append(ay + w_applied[i] + d_list[i] + L[i][lam - 1] * e)
        n_ext, rates, docs = exts[i]
        sdot.extend(rates(qs[i], e))
        init.append(meas[i])
        init.extend([sp.Integer(0)] * (lam - 1 + n_ext))
        for kk in range(lam):
            state_doc.append(output_doc(plant, i, kk, "observer estimate of "))
        state_doc.extend(docs)
    u = b.ude_form_control(yhat, v, d_list)
    return b.finish(structure=structure, s=s, meas=meas, meas_doc=meas_doc, u=u, d_hat=d_list,
                    sdot=sdot, init=init, state_doc=state_doc, no_correction=no_corr,
                    d_states=d_states)


def observer_block(design, i: int, Ac: np.ndarray, mg, a, L, F: np.ndarray) -> np.ndarray:
    """Eq. 36 with the observer: ``[[A_c, -B_p K_p, -e_lam E_f], [0, A_p - L C_p, e_lam E_f], [0, 0, F]]``."""
    lam = Ac.shape[0]
    k = F.shape[0]
    Bd = np.zeros((lam, 1))
    Bd[-1, 0] = 1.0
    Ef = np.zeros((1, k))
    Ef[0, 0] = 1.0
    Lv = np.array([float(v) for v in L[:lam]]).reshape(lam, 1)
    Ap = np.zeros((lam, lam))
    for kk in range(lam - 1):
        Ap[kk, kk + 1] = 1.0
    Ap[lam - 1, :] = a
    Cp = np.zeros((1, lam))
    Cp[0, 0] = 1.0
    b0 = design.analysis.ude_form.b0[i][i]
    Bp = np.zeros((lam, 1))
    Bp[-1, 0] = b0
    Kp = (np.array(mg) + np.array(a)) / b0
    top = np.hstack([Ac, -(Bp @ Kp.reshape(1, lam)), -Bd @ Ef])
    mid = np.hstack([np.zeros((lam, lam)), Ap - Lv @ Cp, Bd @ Ef])
    bot = np.hstack([np.zeros((k, 2 * lam)), F])
    return np.vstack([top, mid, bot])


def eso_of_polynomial(coeffs, L_full=None) -> dict:
    """``{"gains", "poles", "bandwidth"}`` of an estimator polynomial (highest first):
    the roots, and Gao's bandwidth of the ESO with the same constant coefficient
    (``t_0^(1/n)``, the geometric mean of ``|p_j|``)."""
    c = np.asarray(coeffs, float)
    roots = sorted((complex(r) for r in np.roots(c)), key=lambda z: (z.real, z.imag))
    n = len(c) - 1
    return {"gains": None if L_full is None else [float(v) for v in L_full],
            "poles": [[z.real, z.imag] for z in roots],
            "bandwidth": float(abs(c[-1]) ** (1.0 / n)) if n else 0.0}


class ObserverIolUdem(Structure):
    name = "observer_iol_udem"
    summary = "observer-based IOL + UDEM, outputs measured (eqs. 27-28, 38-39; the paper's)"
    measures = "outputs"
    model = "ude_form"
    ude_filter = True
    observer = True
    observer_keys = ("poles", "time_constant", "implemented_poles")
    ude_keys = ("tau", "order", "realisation")
    init_text = "observer estimate y_hat = meas0, higher derivatives 0, UDE state with d_hat(0) = 0."

    tunings = {"paper": "the paper's: observer poles at -w_o x lambda, tau = 1/w_o",
               "implemented": "the implemented estimator (observer and UDE) at -w_o x (lambda + 1)"}

    def tuned(self, tuning, w_o, lam):
        if tuning == "implemented":
            return {"implemented_poles": [-float(w_o)] * (lam + 1)}, {}
        return {"poles": [-float(w_o)] * lam}, {"tau": 1.0 / w_o}

    def estimator(self, req):
        from .. import limits
        from ..gains import observer_gains, parse_pole, poly_from_poles, spec_polynomial
        lam, a_bar, ob, order, tau = req.lam, req.a_bar, req.observer, req.order, req.tau
        tu = req.analysis.plant.time_unit          # for the messages of limits.check_time
        where_o, where = req.where, req.where_ude
        warn = req.warn
        defaulted = False
        if ob is None:
            w_o = default_bandwidth(req)
            if order == 1 and tau is None:
                # the implemented estimator (observer and UDE together) at -w_o x (lam + 1)
                ob = {"implemented_poles": [-w_o] * (lam + 1)}
            else:
                ob = {"poles": [-w_o] * lam}
            defaulted = True
        implemented = "implemented_poles" in ob
        if implemented:
            if set(ob) != {"implemented_poles"}:
                raise DesignError(f"{where_o}: implemented_poles stands alone")
            if order != 1:
                raise DesignError(f"{where_o}.implemented_poles needs ude order 1")
            raw = ob["implemented_poles"]
            if not isinstance(raw, list) or len(raw) != lam + 1:
                raise DesignError(f"{where_o}.implemented_poles needs {lam + 1} poles "
                                  f"(observer and UDE together), got {raw!r}")
            target = [parse_pole(p, f"{where_o}.implemented_poles[{j}]") for j, p in enumerate(raw)]
            tc = poly_from_poles(target)
            L = observer_gains(a_bar, tc[:lam + 1])
            if tc[-1] == 0:
                raise DesignError(f"{where_o}.implemented_poles: a pole at 0 gives no UDE (tau infinite)")
            check_stable_poles(target, f"{where_o}.implemented_poles", req.allow_unstable, warn)
            tau_exact = L[-1] / tc[-1]
            if tau_exact <= 0:
                raise DesignError(f"{where_o}.implemented_poles imply tau = {float(tau_exact):.4g} <= 0")
            limits.check_time(float(tau_exact), f"{where_o}.implemented_poles: the implied tau", tu)
            limits.check_placed_poles(
                target, limits.observer_polynomial(a_bar, limits.gain_floats(L, where_o),
                                                   float(tau_exact)), L, where_o)
            if tau is not None:
                warn.append(f"{where}.tau = {tau} ignored: implemented_poles set tau = "
                            f"{float(tau_exact):.6g}")
            tau = float(tau_exact)
            req_poles = tuple(target)
        else:
            coeffs, req_poles = spec_polynomial(ob, lam, where_o)
            check_stable_poles(req_poles, where_o, req.allow_unstable, warn)
            L = observer_gains(a_bar, coeffs)
            limits.check_placed_poles(
                req_poles, limits.observer_polynomial(a_bar, limits.gain_floats(L, where_o)), L, where_o)
        if req.discretization == "exact":
            # designed on the sampled chain (design/exact.py): the implemented estimator at
            # exp(p T), or the observer at exp(p T) and the UDE filter at exp(-T/tau)
            from ..exact import implemented_design, observer_ude_design
            a = [float(v) for v in a_bar]
            if implemented:
                L, tau_d, achieved = implemented_design(a, req_poles, req.sample_time, req.form,
                                                        where_o, tu)
                tau = limits.check_time(tau_d, f"{where_o}.implemented_poles: the implied tau", tu)
            else:
                if tau is None:
                    tau = 1.0 / max(abs(p) for p in req_poles)
                tau = limits.check_time(tau, f"{where}.tau", tu)
                L, achieved = observer_ude_design(a, req_poles, tau, order, req.sample_time,
                                                  req.form, where_o, tu)
        else:
            achieved = eig_sorted(observer_matrix(a_bar, L))
        if tau is None:
            tau = 1.0 / max(abs(p) for p in req_poles)
        tau = limits.check_time(tau, f"{where}.tau", tu)
        # the requested poles are placed exactly (polynomial matching); the
        # eigenvalues of A_p - L C_p split repeated poles by ~eps^(1/lam), which
        # made an observer exactly at the guideline's limit look slower
        placed = achieved if implemented else req_poles
        slowest_obs = min(abs(z.real) for z in placed) if placed else 0.0
        late = []
        if slowest_obs < 1.0 / tau * (1 - 1e-9):
            late.append(
                f"output {req.analysis.plant.output_names[req.i]!r}: the observer (slowest pole "
                f"{slowest_obs:.4g} rad/{tu}) is slower than the UDE filter (1/tau = "
                f"{1 / tau:.4g} rad/{tu}); section 5 asks for an observer at least as fast")
        return Estimator(L=tuple(L), tau=tau, order=order, requested=tuple(req_poles),
                         achieved=achieved, defaulted=defaulted, implemented=implemented,
                         warnings=tuple(late))

    exact_design = True

    def exact_linear_controller(self, design, T):
        from ..exact import eso_linear_controller
        kinds = ["implemented" if imp else "observer_ude" for imp in design.implemented]
        return eso_linear_controller(design, T, kinds)

    def build(self, analysis, *, m_gains, L, tau, order, realisation, sample_time, discrete=None):
        plant = analysis.plant
        names = plant.output_names
        if discrete is not None:
            from ..exact import build_discrete_eso
            form = discrete["form"]

            def docs(i, form):
                what = "predicted " if form == "current" else ""
                lam = analysis.relative_degree[i]
                du = output_unit(plant, i, lam)
                unit = f" ({du})" if du else ""
                return ([output_doc(plant, i, k, f"observer {what}estimate of ") for k in range(lam)]
                        + [f"UDE {what}estimate of d for {names[i]}" + unit]
                        + [f"UDE {what}estimate of d^({j}) for {names[i]} (filter order "
                           f"{order[i]})" for j in range(1, order[i])])
            return build_discrete_eso(analysis, structure=self.name, m_gains=m_gains, L=L,
                                      realisation=realisation, sample_time=sample_time, form=form,
                                      ext=list(order), docs=docs,
                                      delay=discrete.get("delay", 0))

        def extension(i, lam):
            k = order[i]
            t = _rat(tau[i])
            du = output_unit(plant, i, lam)
            unit = f" ({du})" if du else ""

            def rates(q, e):
                z1dot = L[i][lam - 1] * e
                out = [sp.Integer(k) / t * z1dot]
                for j in range(1, k):
                    out.append(sp.Integer(comb(k, j + 1)) / (sp.Integer(comb(k, j)) * t) * q[j - 1])
                return out
            docs = [f"UDE estimate part q1 of d for {names[i]} (d_hat = sum of q)" + unit]
            docs += [f"UDE filter state q{j + 1} for {names[i]} (eq. 38)" + unit for j in range(1, k)]
            return k, rates, docs
        return build_observer(analysis, structure=self.name, m_gains=m_gains, L=L,
                              realisation=realisation, extension=extension)

    def eq36_block(self, design, i, Ac, mg, a):
        F = filter_matrix(design.order[i], design.tau[i])
        return observer_block(design, i, Ac, mg, a, design.L[i], F)

    def eq37_difference(self, n_eq36, n_implemented):
        return ("the UDE computes d_hat from the observer's estimates, so observer and UDE "
                "form an extended-state observer with polynomial "
                "s*det(sI - A_p + L C_p) + beta_lam/tau instead of "
                "det(sI - A_p + L C_p)*(s + 1/tau) (eq. 35 assumes true derivatives)")

    def estimate_index(self, design, i, k):
        lams = design.analysis.relative_degree
        return sum(lams[j] + design.order[j] for j in range(i)) + k

    def bandwidth_observer(self, w, lam):
        return {"poles": [-float(w)] * lam}

    def remedy_applies(self, design):
        return all(k == 1 for k in design.order)

    def header_lines(self, design, gains):
        if design.discretization == "exact":
            return [f" *   discrete observer and UDE gains L = {gains['L']} ({design.observer_form} "
                    "form; the last order entries drive the UDE estimate)",
                    f" *   UDE tau = {gains['tau']} {design.plant.time_unit}, filter order "
                    f"{gains['order']}: filter poles "
                    "at exp(-T/tau) (exact)"]
        return [f" *   observer gains L = {gains['L']} (eq. 27)",
                f" *   UDE tau = {gains['tau']} {design.plant.time_unit}, filter order "
                f"{gains['order']} (eqs. 15, 38)"]

    def text_lines(self, design, gains, fmt):
        if design.discretization == "exact":
            what = ("the implemented estimator (observer and UDE) at exp(p T)"
                    if all(design.implemented) else
                    "observer at exp(p T), UDE filter at exp(-T/tau) on the observer's estimates")
            return [f"  discrete observer and UDE gains L = {gains['L']}  ({design.observer_form} "
                    f"form; {what}; p = {[fmt(p) for p in design.observer_requested]}, placed "
                    f"(ln z / T) {[fmt(p) for p in design.observer_achieved]})",
                    f"  UDE tau = {gains['tau']}, filter order {gains['order']}",
                    "  exact discrete design: placed on the ZOH model of the chain (outer poles at "
                    "exp(lambda T); m = K - a_bar, the feedback no longer cancels a_bar term by "
                    "term)"] + eso_text_lines(self, design, fmt)
        lines = [f"  observer gains L = {gains['L']}  (poles of A_p - L C_p "
                 f"{[fmt(p) for p in design.observer_achieved]})",
                 f"  UDE tau = {gains['tau']}, filter order {gains['order']}"]
        return lines + eso_text_lines(self, design, fmt)

    def eso_equivalent(self, design):
        out = []
        if design.discretization == "exact":
            from ..exact import implemented_s_plane
            for i, lam in enumerate(design.analysis.relative_degree):
                poles = implemented_s_plane(design, i)
                out.append({"gains": [float(v) for v in design.L[i]],
                            "poles": [[z.real, z.imag] for z in poles],
                            "bandwidth": float(np.prod([abs(z) for z in poles]) ** (1.0 / len(poles))),
                            "kind": f"discrete ESO of order lambda + {design.order[i]}, "
                                    f"{design.observer_form} form"})
            return out
        for i, lam in enumerate(design.analysis.relative_degree):
            a_bar = design.analysis.ude_form.a_bar[i]
            L, tau, k = design.L[i], float(design.tau[i]), int(design.order[i])
            coeffs = estimator_polynomial(a_bar, L, tau, k)
            full = [float(v) for v in L] + [float(L[lam - 1]) / tau] if k == 1 else None
            eq = eso_of_polynomial(coeffs, full)
            eq["kind"] = ("ESO of order lambda + 1" if k == 1 else
                          f"ESO of order lambda + {k} (filter order {k}: d and {k - 1} derivatives)")
            out.append(eq)
        return out
