"""``iol_ude``: IOL robustified by the UDE of the IOL uncertainty (eqs. 10-18).

``u = B(x)^-1 (v - a(x) - d_hat)`` with measured states; the UDE integrator
``xi' = a_i(x) + (B(x) u_applied)_i + d_hat`` (realisation ``applied_input``) or
``xi' = v`` (``paper``), and ``d_hat = (1/tau)(y^(lam-1) - xi)`` (order 1, eq. 15;
order ``k`` of eq. 38 as a chain of integrators). ``d`` is the IOL uncertainty of
eq. 9: ``y^(lambda) - a(x) - B(x) u``.
"""

from __future__ import annotations

from .iol import build_model_inversion
from .iol_udem import MeasuredUde

__all__ = ["IolUde"]


class IolUde(MeasuredUde):
    name = "iol_ude"
    summary = "IOL + UDE of the IOL uncertainty, measured states (eqs. 10-18)"
    measures = "states"
    model = "iol"

    exact_design = True

    def exact_linear_controller(self, design, T):
        from ..exact import inversion_linear_controller
        return inversion_linear_controller(design, T, with_ude=True)

    def build(self, analysis, *, m_gains, L, tau, order, realisation, sample_time, discrete=None):
        return build_model_inversion(analysis, structure=self.name, m_gains=m_gains, tau=tau,
                                     order=order, realisation=realisation, with_ude=True,
                                     discrete=discrete, sample_time=sample_time)

    def eq37_difference(self, n_eq36, n_implemented):
        if n_eq36 != n_implemented:
            return "the implemented loop includes the plant's internal dynamics"
        return None
