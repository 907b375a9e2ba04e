"""``iol_tdc``: time-delay control (Youcef-Toumi and Ito; Hsia), the paper's cited comparison.

IOL on the UDE form (``a_bar``, ``b0`` of eq. 20) with ``d`` estimated one sample
late, ``d_hat(t) = d(t - T)``. The output derivatives ``y_i, ..., y_i^(lam-1)`` are
measured (``meas[]`` as ``iol_udem``); ``y^(lam)`` is not, and the estimate
consistent with ``u_(k-1)`` held over the last sample is the forward difference
of the measured ``y^(lam-1)``::

    d_hat_k = (ybar_lam,k - ybar_lam,k-1)/T - a_bar ybar_(k-1) - (B0 u_(k-1))_i
    u_k     = B0^-1 (v_k - a_bar ybar_k - d_hat_k)                       (as eq. 21)

(``ybar_lam`` is ``y^(lam-1)``, the last measured derivative). The controller state
per output is the previous sample's ``ybar_(k-1)`` (``lam`` entries) and ``(B0
u_(k-1))_i`` with ``u`` the applied input (realisation ``applied_input``) or the
computed one (``paper``). ``init`` sets ``ybar_(-1) = meas0`` and ``(B0 u_(-1))_i =
-a_bar meas0``, so that ``d_hat_0 = 0``.

It is a discrete-time scheme: ``x_next`` is the map itself, and the stability
sets are the sampled ones only (the continuous-time sets are not defined for
it). Its known condition (Youcef-Toumi and Wu; Hsia): at small ``T`` the loop
needs ``0 < b/b0 < 2``. For ``lam = 1``, ``y' = a y + b u + d_e``: over one sample
``(y_k - y_(k-1))/T = a y + b u_(k-1) + d_e + O(T)``, so ``b0 u_k = v_k - a y_k -
d_e - (b - b0) u_(k-1) + O(T)``; with ``u*`` the input that gives ``y' = v``, the
input error obeys ``u_k - u* = (1 - b/b0)(u_(k-1) - u*) + O(T)``, a mode at ``z = 1 -
b/b0`` inside the unit circle exactly when ``0 < b/b0 < 2``.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from ...errors import DesignError
from .base import Builder, Estimator, Structure, _rat, output_doc, output_unit

__all__ = ["IolTdc", "tdc_linear_controller"]


def tdc_linear_controller(design, T: float):
    """The controller linearised in the pseudo-continuous form ``s' = (x_next - s)/T`` at
    sample time ``T``, built directly from the gains (module docstring), not from the
    symbolic model: the linear TDC for scans over ``T``.

    Returns
    -------
    LinearController
    """
    from ..linear import LinearController
    an = design.analysis
    lams = an.relative_degree
    m = design.plant.m
    ns = sum(lam + 1 for lam in lams)
    nm = sum(lams)
    nr = sum(lam + 1 for lam in lams)
    B0 = np.array(an.ude_form.b0, float)
    Binv = np.linalg.inv(B0)
    Phi_m = np.zeros((ns, nm))
    Phi_u = np.zeros((ns, m))
    Gs, Gm, Gr = np.zeros((m, ns)), np.zeros((m, nm)), np.zeros((m, nr))
    so = mo = ro = 0
    for i, lam in enumerate(lams):
        a = np.array([float(v) for v in an.ude_form.a_bar[i]])
        mg = np.array([float(v) for v in design.m[i]])
        Phi_m[so:so + lam, mo:mo + lam] = np.eye(lam)
        Phi_u[so + lam, :] = B0[i, :]
        # g_i = v_i - a_bar ybar_k - d_hat_k (u = B0^-1 g)
        Gm[i, mo:mo + lam] = -mg - a
        Gm[i, mo + lam - 1] -= 1.0 / T
        Gs[i, so:so + lam] = a
        Gs[i, so + lam - 1] += 1.0 / T
        Gs[i, so + lam] = 1.0
        Gr[i, ro:ro + lam] = mg
        Gr[i, ro + lam] = 1.0
        so, mo, ro = so + lam + 1, mo + lam, ro + lam + 1
    return LinearController(A=-np.eye(ns) / T, Bm=Phi_m / T, Br=np.zeros((ns, nr)),
                            Bu=Phi_u / T, C=Binv @ Gs, Dm=Binv @ Gm, Dr=Binv @ Gr)


class IolTdc(Structure):
    name = "iol_tdc"
    summary = "time-delay control: IOL on the UDE form, d estimated one sample late (discrete-time)"
    measures = "output_derivatives"
    model = "ude_form"
    discrete_native = True
    ude_keys = ("realisation",)
    init_text = "previous sample's derivatives = meas0, (b0 u)_(-1) = -a_bar meas0: d_hat(0) = 0."

    tunings = {"sample_time": "at the design's sample time T (its only knob)"}

    def estimator(self, req):
        return Estimator()

    def check_design(self, spec, analysis):
        if spec.discretization != "euler":
            raise DesignError(
                f"[design].discretization {spec.discretization!r} does not apply to iol_tdc: "
                "time-delay control is defined in discrete time (its update is the sampled map "
                "itself); leave discretization at euler")

    def build(self, analysis, *, m_gains, L, tau, order, realisation, sample_time):
        b = Builder(analysis, m_gains=m_gains, realisation=realisation)
        plant = analysis.plant
        meas, meas_doc, ybars = b.measured_derivatives()
        v = [b.outer(i, ybars[i]) for i in range(b.m)]
        Tq = _rat(sample_time)
        s_list, prev, w_prev = [], [], []
        for i, lam in enumerate(b.lams):
            p = [sp.Symbol(f"s{len(s_list) + k}", real=True) for k in range(lam)]
            s_list.extend(p)
            w = sp.Symbol(f"s{len(s_list)}", real=True)
            s_list.append(w)
            prev.append(p)
            w_prev.append(w)
        d_list = []
        for i, lam in enumerate(b.lams):
            d_list.append(b.assign(
                f"dtdc{i}", (ybars[i][-1] - prev[i][-1]) / Tq - b.a_bar_times(i, prev[i]) - w_prev[i]))
        u = b.ude_form_control(ybars, v, d_list)
        w_applied = b.B0 * sp.Matrix(b.ua)
        x_next, init, state_doc = [], [], []
        for i, lam in enumerate(b.lams):
            x_next.extend(ybars[i])
            x_next.append(w_applied[i])
            init.extend(ybars[i])
            init.append(-b.a_bar_times(i, ybars[i]))
            for k in range(lam):
                state_doc.append(output_doc(plant, i, k, "previous sample's "))
            du = output_unit(plant, i, lam)
            state_doc.append(f"previous sample's (b0 u)_{i} for {b.names[i]} (u as applied)"
                             + (f" ({du})" if du else ""))
        # meas0 enters init through the measurement symbols themselves
        return b.finish(structure=self.name, s=tuple(s_list), meas=meas, meas_doc=meas_doc, u=u,
                        d_hat=d_list, init=init, state_doc=state_doc, uses_meas_last=True,
                        x_next=x_next, sample_time=sample_time,
                        d_states=[s_list.index(w) for w in w_prev])

    def linear_controller_at(self, design, T):
        return tdc_linear_controller(design, T)

    def header_lines(self, design, gains):
        return [" *   time-delay estimate (one sample late): d_hat_k = (ybar_lam,k - ybar_lam,k-1)/T",
                " *     - a_bar ybar_(k-1) - (b0 u_(k-1))_i; needs 0 < b/b0 < 2 at small T"]

    def text_lines(self, design, gains, fmt):
        return ["  time-delay estimate: d_hat_k = (ybar_lam,k - ybar_lam,k-1)/T - a_bar ybar_(k-1) "
                "- (b0 u_(k-1))_i (d one sample late; stable for 0 < b/b0 < 2 at small T)"]
