"""``observer_iol_eso``: a linear extended-state observer (ESO, linear ADRC) on the UDE form.

Per output ``i`` an ESO of order ``lam + 1`` on ``y^(lam) = a_bar ybar + (B0 u)_i + d``
(``a_bar``, ``b0`` known, eq. 20), the extended state estimating ``d``::

    e = y - z_1
    z_k'       = z_(k+1) + l_k e                            (k < lam)
    z_lam'     = a_bar z + (B0 u_applied)_i + z_(lam+1) + l_lam e
    z_(lam+1)' = l_(lam+1) e                                (d_hat = z_(lam+1))
    u = B0^-1 (v - a_bar z - d_hat)                         (as eq. 28)

``u_applied`` is the input the plant got (realisation ``applied_input``,
saturation-safe) or the computed ``u`` (``paper``), as for the UDE.

Gains by polynomial matching, exact (as :func:`~ude_design.design.gains.observer_gains`):
the error dynamics ``A_e - l C_e`` (``A_e = [[A_p, e_lam], [0, 0]]``) have the
characteristic polynomial ``s det(sI - A_p + L C_p) + l_(lam+1)`` with ``L =
(l_1..l_lam)`` (expand the determinant along the last row). For target
``prod (s - p_j) = s^(lam+1) + t_lam s^lam + ... + t_0``: ``l_(lam+1) = t_0`` and ``L``
places ``s^lam + t_lam s^(lam-1) + ... + t_1`` as an observer of ``A_p``.

``[design].observer``: ``{ poles = [p_1, ..., p_(lam+1)] }`` or ``{ bandwidth = w_o }``
(all ``lam + 1`` poles at ``-w_o``, Gao's parameterisation; with ``a_bar = 0``
the gains are ``C(lam+1, k) w_o^k``). Default: the bandwidth
:func:`~ude_design.design.structures.base.default_bandwidth`.

This is the paper's observer and UDE (first-order filter) written as one
observer: with ``l = (beta_1, ..., beta_lam, beta_lam/tau)`` both realise the same
controller, so an ESO placed at the roots of ``s P_o(s) + beta_lam/tau`` of a UDE
design gives that design's closed loop.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from ...errors import DesignError
from .base import (Estimator, Structure, check_stable_poles, default_bandwidth, eig_sorted,
                   output_doc, output_unit)
from .observer_iol_udem import build_observer, eso_of_polynomial

__all__ = ["ObserverIolEso", "eso_gains", "eso_matrix"]


def eso_gains(a_bar, coeffs) -> tuple:
    """``(l_1, ..., l_(lam+1))`` placing the monic ``coeffs`` (``lam + 2`` entries, highest
    first) as the characteristic polynomial of ``A_e - l C_e`` (module docstring); exact."""
    from ..gains import observer_gains
    lam = len(a_bar)
    if len(coeffs) != lam + 2:
        raise DesignError(f"the ESO polynomial needs {lam + 2} coefficients, got {len(coeffs)}")
    L = observer_gains(a_bar, list(coeffs[:lam + 1]))
    return tuple(L) + (sp.Rational(coeffs[-1]),)


def eso_matrix(a_bar, l) -> sp.Matrix:
    """``A_e - l C_e`` of order ``lam + 1``, exact."""
    lam = len(a_bar)
    n = lam + 1
    A = sp.zeros(n, n)
    for k in range(lam - 1):
        A[k, k + 1] = 1
    for k in range(lam):
        A[lam - 1, k] = sp.Rational(repr(float(a_bar[k])))
    A[lam - 1, lam] = 1
    for k in range(n):
        A[k, 0] -= l[k]
    return A


def _float_polynomial(a_bar, l) -> np.ndarray:
    """The placed polynomial from the gains as the controller holds them (double)."""
    from .. import limits
    lam = len(a_bar)
    P = limits.observer_polynomial(a_bar, limits.gain_floats(l[:lam], "observer"))
    return np.concatenate([np.asarray(P, float), [float(l[lam])]])


class ObserverIolEso(Structure):
    name = "observer_iol_eso"
    summary = "IOL on the UDE form with a linear ESO of order lambda + 1 (linear ADRC), outputs measured"
    measures = "outputs"
    model = "ude_form"
    observer = True
    observer_keys = ("poles", "bandwidth")
    ude_keys = ("realisation",)
    init_text = "ESO estimate y_hat = meas0, higher derivatives 0, extended state d_hat(0) = 0."

    tunings = {"bandwidth": "Gao's: all lambda + 1 ESO poles at -w_o"}

    def tuned(self, tuning, w_o, lam):
        return {"bandwidth": float(w_o)}, {}

    def estimator(self, req):
        from .. import limits
        from ..gains import parse_pole, poly_from_poles
        lam, a_bar, ob, where = req.lam, req.a_bar, req.observer, req.where
        defaulted = ob is None
        if ob is None:
            ob = {"bandwidth": default_bandwidth(req)}
        if not isinstance(ob, dict) or len([k for k in ("poles", "bandwidth") if k in ob]) != 1 \
                or set(ob) - {"poles", "bandwidth"}:
            raise DesignError(f"{where} for observer_iol_eso needs exactly one of poles "
                              f"(lambda + 1 = {lam + 1} poles) or bandwidth; got {ob!r}")
        if "bandwidth" in ob:
            w = ob["bandwidth"]
            if isinstance(w, bool) or not isinstance(w, (int, float)) or not np.isfinite(w) or w <= 0:
                raise DesignError(f"{where}.bandwidth must be a positive number (rad/s), got {w!r}")
            target = [parse_pole(-float(w), f"{where}.bandwidth")] * (lam + 1)
        else:
            raw = ob["poles"]
            if not isinstance(raw, list) or len(raw) != lam + 1:
                raise DesignError(f"{where}.poles needs {lam + 1} poles for observer_iol_eso "
                                  f"(lambda + 1: the outputs' derivatives and d), got {raw!r}")
            target = [parse_pole(p, f"{where}.poles[{j}]") for j, p in enumerate(raw)]
        check_stable_poles(target, where, req.allow_unstable, req.warn)
        tc = poly_from_poles(target)
        if tc[-1] == 0:
            raise DesignError(f"{where}: a pole at 0 leaves d unobserved (l_(lambda+1) = 0)")
        if req.discretization == "exact":
            # the discrete ESO of the form asked for, placed at exp(p T) (design/exact.py)
            from ..exact import eso_design
            l, achieved = eso_design([float(v) for v in a_bar], target, req.sample_time,
                                     req.form, where, req.analysis.plant.time_unit)
            return Estimator(L=l, requested=tuple(target), achieved=achieved, defaulted=defaulted,
                             implemented=True)
        l = eso_gains(a_bar, tc)
        limits.check_placed_poles(target, _float_polynomial(a_bar, l), l, where)
        achieved = eig_sorted(eso_matrix(a_bar, l))
        return Estimator(L=l, requested=tuple(target), achieved=achieved, defaulted=defaulted,
                         implemented=True)

    exact_design = True

    def exact_linear_controller(self, design, T):
        from ..exact import eso_linear_controller
        return eso_linear_controller(design, T)

    def build(self, analysis, *, m_gains, L, tau, order, realisation, sample_time, discrete=None):
        plant = analysis.plant
        names = plant.output_names
        if discrete is not None:
            form = discrete["form"]
            from ..exact import build_discrete_eso

            def docs(i, form):
                what = "predicted " if form == "current" else ""
                lam = analysis.relative_degree[i]
                du = output_unit(plant, i, lam)
                return ([output_doc(plant, i, k, f"ESO {what}estimate of ") for k in range(lam)]
                        + [f"ESO {what}extended state: estimate of d for {names[i]}"
                           + (f" ({du})" if du else "")])
            return build_discrete_eso(analysis, structure=self.name, m_gains=m_gains, L=L,
                                      realisation=realisation, sample_time=sample_time, form=form,
                                      ext=[1] * plant.m, docs=docs,
                                      delay=discrete.get("delay", 0))

        def extension(i, lam):
            du = output_unit(plant, i, lam)

            def rates(q, e):
                return [L[i][lam] * e]
            return 1, rates, [f"ESO extended state: estimate of d for {names[i]}"
                              + (f" ({du})" if du else "")]
        return build_observer(analysis, structure=self.name, m_gains=m_gains, L=L,
                              realisation=realisation, extension=extension)

    def estimate_index(self, design, i, k):
        lams = design.analysis.relative_degree
        return sum(lams[j] + 1 for j in range(i)) + k

    def bandwidth_observer(self, w, lam):
        return {"bandwidth": float(w)}

    def eso_equivalent(self, design):
        if design.discretization == "exact":
            # a discrete ESO: its gains and the continuous poles it places at exp(p T)
            out = []
            for i, lam in enumerate(design.analysis.relative_degree):
                req = design.observer_requested[i]
                out.append({"gains": [float(v) for v in design.L[i]],
                            "poles": [[z.real, z.imag] for z in req],
                            "bandwidth": float(np.prod([abs(z) for z in req]) ** (1.0 / len(req))),
                            "kind": f"discrete ESO of order lambda + 1, {design.observer_form} form"})
            return out
        out = []
        for i, lam in enumerate(design.analysis.relative_degree):
            l = design.L[i]
            eq = eso_of_polynomial(_float_polynomial(design.analysis.ude_form.a_bar[i], l), l)
            eq["poles"] = [[z.real, z.imag] for z in design.observer_requested[i]]
            eq["kind"] = "ESO of order lambda + 1"
            out.append(eq)
        return out

    def ude_equivalent(self, design) -> list:
        """Per output, the paper's observer gains and ``tau`` realising the same estimator:
        ``beta_k = l_k``, ``tau = l_lam / l_(lam+1)``."""
        out = []
        for i, lam in enumerate(design.analysis.relative_degree):
            l = [float(v) for v in design.L[i]]
            out.append({"L": l[:lam], "tau": l[lam - 1] / l[lam] if l[lam] else None})
        return out

    def header_lines(self, design, gains):
        if design.discretization == "exact":
            err = "Phi - L C Phi" if design.observer_form == "current" else "Phi - L C"
            return [f" *   discrete ESO gains L = {gains['L']} ({design.observer_form} form, order "
                    f"lambda + 1; error dynamics {err} at exp(p T))",
                    " *   designed on the ZOH model of the chain (exact); the outer feedback "
                    "places exp(lambda T)"]
        return [f" *   ESO gains l = {gains['L']} (order lambda + 1; the extended state is d_hat)"]

    def text_lines(self, design, gains, fmt):
        if design.discretization == "exact":
            err = "Phi - L C Phi" if design.observer_form == "current" else "Phi - L C"
            when = ("corrected with y_k before u_k" if design.observer_form == "current"
                    else "u_k from the estimate predicted at k-1")
            return [f"  discrete ESO gains L = {gains['L']}  ({design.observer_form} form: {when}; "
                    f"{err} at exp(p T), p = {[fmt(p) for p in design.observer_requested]}; "
                    f"placed, ln z / T: {[fmt(p) for p in design.observer_achieved]})",
                    "  exact discrete design: ESO and outer feedback placed on the ZOH model of "
                    "the chain (outer poles at exp(lambda T); m = K - a_bar, the feedback no "
                    "longer cancels a_bar term by term)"]
        lines = [f"  ESO gains l = {gains['L']}  (poles of A_e - l C_e "
                 f"{[fmt(p) for p in design.observer_achieved]})"]
        for i, eq in enumerate(self.ude_equivalent(design)):
            name = design.plant.output_names[i]
            tau = "none" if eq["tau"] is None else f"{eq['tau']:.6g}"
            lines.append(f"  UDE-equivalent ({name}): observer gains L = "
                         f"[{', '.join(f'{v:.6g}' for v in eq['L'])}], tau = {tau}")
        return lines
