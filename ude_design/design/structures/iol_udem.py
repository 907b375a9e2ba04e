"""``iol_udem``: IOL on the UDE form with measured output derivatives (eqs. 21-24).

``u = B0^-1 (v - a_bar ybar - d_hat)``, ``meas[]`` the output derivatives
``y_i, ..., y_i^(lam-1)``; the UDE integrator ``xi' = a_bar ybar + (B0 u_applied)_i +
d_hat`` (``applied_input``) or ``xi' = v`` (``paper``, eq. 24), ``d_hat =
(1/tau)(ybar_lam - xi)`` (eq. 15; order ``k`` of eq. 38 as a chain of integrators).
"""

from __future__ import annotations

from math import comb

import numpy as np
import sympy as sp

from .base import Builder, Structure, eso_text_lines
from .iol import measured_estimator

__all__ = ["IolUdem", "filter_block", "filter_matrix", "measured_eso_equivalent"]


def filter_matrix(k: int, tau: float) -> np.ndarray:
    """The UDE filter's state matrix of eq. 36 (order ``k``: a chain at ``-1/tau``)."""
    if k > 1:
        return np.diag([-1.0 / tau] * k) + np.diag([1.0 / tau] * (k - 1), -1)
    return np.array([[-1.0 / tau]])


def filter_block(design, i: int, Ac: np.ndarray) -> np.ndarray:
    """Eq. 36 with measured derivatives: ``[[A_c, -e_lam E_f], [0, F]]``."""
    lam = Ac.shape[0]
    k = design.order[i]
    F = filter_matrix(k, design.tau[i])
    Bd = np.zeros((lam, 1))
    Bd[-1, 0] = 1.0
    Ef = np.zeros((1, k))
    Ef[0, 0] = 1.0
    top = np.hstack([Ac, -Bd @ Ef])
    bot = np.hstack([np.zeros((k, lam)), F])
    return np.vstack([top, bot])


def measured_eso_equivalent(design) -> list:
    """The UDE with measured derivatives as an extended-state observer of ``d`` alone
    (a reduced-order ESO: ``ybar`` is measured): ``d_hat = G_f d``, ``G_f = (1 + tau
    s)^-k`` (eq. 38), ``k`` poles at ``-1/tau``, gains ``C(k, j)/tau^j``."""
    out = []
    for i, _ in enumerate(design.analysis.relative_degree):
        k, tau = int(design.order[i]), float(design.tau[i])
        out.append({"kind": "reduced (d only; the output derivatives are measured)",
                    "gains": [comb(k, j) / tau ** j for j in range(1, k + 1)],
                    "poles": [[-1.0 / tau, 0.0]] * k, "bandwidth": 1.0 / tau})
    return out


class MeasuredUde(Structure):
    """What the structures with a UDE filter on measured signals share (``iol_ude``,
    ``iol_udem``): no observer to place, and the filter tuned to the nominal bandwidth."""

    ude_filter = True
    ude_keys = ("tau", "order", "realisation")
    init_text = ("UDE state xi = y^(lambda-1) of meas0 (d_hat(0) = 0), higher filter states 0.")

    tunings = {"tau": "the UDE filter at the nominal bandwidth: tau = 1/w_o"}

    def estimator(self, req):
        return measured_estimator(req)

    def tuned(self, tuning, w_o, lam):
        return None, {"tau": 1.0 / w_o}

    def eq36_block(self, design, i, Ac, mg, a):
        return filter_block(design, i, Ac)

    def header_lines(self, design, gains):
        if design.discretization == "exact":
            return [f" *   UDE tau = {gains['tau']} {design.plant.time_unit}, filter order {gains['order']}: the filter "
                    "designed on the sampled chain, poles at exp(-T/tau) (exact)"]
        return [f" *   UDE tau = {gains['tau']} {design.plant.time_unit}, filter order {gains['order']} "
                "(eqs. 15, 38)"]

    def text_lines(self, design, gains, fmt):
        if design.discretization == "exact":
            return [f"  UDE tau = {gains['tau']}, filter order {gains['order']}: designed on the "
                    "sampled chain (exact), filter poles at exp(-T/tau), d_hat_k from the "
                    "measurement of sample k",
                    "  exact discrete design: outer poles at exp(lambda T) on the ZOH model of the "
                    "chain (m = K - a_bar, the feedback no longer cancels a_bar term by term)"]
        return ([f"  UDE tau = {gains['tau']}, filter order {gains['order']}"]
                + eso_text_lines(self, design, fmt))

    def eso_equivalent(self, design):
        out = measured_eso_equivalent(design)
        if design.discretization == "exact":
            # the discrete filter's gains are not the continuous C(k, j)/tau^j
            out = [dict(eq, gains=None, kind="reduced, discrete (exact): filter poles at "
                        "exp(-T/tau)") for eq in out]
        return out


class IolUdem(MeasuredUde):
    name = "iol_udem"
    summary = "IOL on the UDE form, measured output derivatives, UDE (eqs. 21-24)"
    measures = "output_derivatives"
    model = "ude_form"

    exact_design = True

    def exact_linear_controller(self, design, T):
        from ..exact import measured_linear_controller
        return measured_linear_controller(design, T)

    def build(self, analysis, *, m_gains, L, tau, order, realisation, sample_time, discrete=None):
        b = Builder(analysis, m_gains=m_gains, realisation=realisation)
        meas, meas_doc, ybars = b.measured_derivatives()
        w_applied = b.B0 * sp.Matrix(b.ua)
        if discrete is not None:
            # the UDE filter designed on the sampled chain (design/exact.py); with a
            # computation delay the held inputs follow the filter states, and the law
            # uses the one-step prediction
            from ..exact import discrete_measured_ude, held_doc
            delay = int(discrete.get("delay", 0))
            v = None if delay else [b.outer(i, ybars[i]) for i in range(b.m)]
            ns = sum(int(k) for k in order)
            held = [sp.Symbol(f"s{ns + j}", real=True) for j in range(b.m)] if delay else []
            s, d_list, x_next, init, state_doc, preds = discrete_measured_ude(
                b, ybars, w_applied, analysis.ude_form.a_bar, tau=tau, order=order,
                sample_time=sample_time, time_unit=analysis.plant.time_unit,
                w_held=b.B0 * sp.Matrix(held) if delay else None)
            d_states = range(len(s))
            if delay:
                yv, dv = [p[0] for p in preds], [p[1] for p in preds]
                s, x_next = list(s) + held, list(x_next) + list(b.ua)
                init, state_doc = list(init) + [sp.Integer(0)] * b.m, \
                    list(state_doc) + held_doc(analysis.plant)
            else:
                yv, dv = ybars, d_list
            if v is None:
                v = [b.outer(i, yv[i]) for i in range(b.m)]
            u = b.ude_form_control(yv, v, dv)
            return b.finish(structure=self.name, s=s, meas=meas, meas_doc=meas_doc, u=u,
                            d_hat=d_list, init=init, state_doc=state_doc, uses_meas_last=True,
                            x_next=x_next, sample_time=sample_time, d_states=d_states)
        v = [b.outer(i, ybars[i]) for i in range(b.m)]

        def known(i):
            return b.a_bar_times(i, ybars[i]) + w_applied[i]
        s, d_list, sdot, init, state_doc = b.measured_ude(ybars, v, known, tau=tau, order=order)
        u = b.ude_form_control(ybars, v, d_list)
        return b.finish(structure=self.name, s=s, meas=meas, meas_doc=meas_doc, u=u, d_hat=d_list,
                        sdot=sdot, init=init, state_doc=state_doc, uses_meas_last=True)
