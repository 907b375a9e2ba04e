"""``iol``: input-output linearisation with measured states (eq. 4).

``u = B(x)^-1 (v - a(x))``: the nominal ``a(x)``, ``B(x)`` of the Lie pass inverted,
the states measured, no controller state and no estimate of ``d``. The
model-inversion builder here is shared with ``iol_ude`` (eqs. 10-18), which adds
the UDE of the IOL uncertainty (eq. 9).
"""

from __future__ import annotations

import sympy as sp

from ...model.program import Program
from .base import (Builder, Estimator, EstimatorRequest, Structure, _rat, _syms, describe_state)

from ...errors import DesignError

__all__ = ["Iol", "build_model_inversion", "measured_estimator"]


def measured_estimator(req: EstimatorRequest) -> Estimator:
    """Tau and order of a structure without an observer: ``tau`` as given, else
    ``1/(5 |fastest outer pole|)``."""
    from .. import limits
    tau = req.tau
    if tau is None:
        if not req.fastest_outer > 0:
            raise DesignError(f"{req.where_ude}.tau: no default (1/(5 |fastest outer pole|), and "
                              "the outer poles are all at 0 here); give tau (--tau)")
        tau = 1.0 / (5.0 * req.fastest_outer)
    tau = limits.check_time(tau, f"{req.where_ude}.tau", req.analysis.plant.time_unit)
    return Estimator(tau=tau, order=req.order)


def build_model_inversion(analysis, *, structure: str, m_gains, tau, order, realisation: str,
                          with_ude: bool, discrete=None, sample_time=None):
    """``iol`` / ``iol_ude``: ``u = B(x)^-1 (v - a(x) - d_hat)`` with measured states.

    ``iol_ude``'s UDE (eqs. 10-18): ``xi' = a_i(x) + (B(x) u_applied)_i + d_hat``;
    ``discrete``: the exact discrete design (:mod:`ude_design.design.exact`), the UDE
    filter on the sampled chain of the inverted model with ``w = a(x) + B(x) u_applied``.
    """
    b = Builder(analysis, m_gains=m_gains, realisation=realisation)
    plant = analysis.plant
    m = plant.m
    lams = b.lams
    meas = _syms("x", plant.n)
    meas_doc = tuple(describe_state(plant, x) for x in plant.states)
    sub = dict(zip(plant.states, meas))
    prog = analysis.xi.concat(analysis.a).concat(analysis.b).xreplace(sub)
    floats: set = set()
    for _, e in prog.assignments:
        floats |= e.atoms(sp.Float)
    for e in prog.results:
        floats |= e.atoms(sp.Float)
    prog = prog.xreplace({f: _rat(f) for f in floats})  # exact, so that B B^-1 cancels
    nx = len(analysis.xi)
    ybar_all = list(prog.results[:nx])
    a_x = list(prog.results[nx:nx + m])
    Bx = sp.Matrix(m, m, list(prog.results[nx + m:]))
    base = Program(prog.assignments, ())
    ybars = [ybar_all[b.xoff[i]:b.xoff[i] + lams[i]] for i in range(m)]
    delay = int((discrete or {}).get("delay", 0))
    # the outer loop of eq. 6 (with a computation delay: on the prediction, below)
    v = None if delay else [b.outer(i, ybars[i]) for i in range(m)]
    sdot, init, state_doc = [], [], []
    uses_meas_last = False
    x_next = None
    held, w_held, yv, d_law = [], None, ybars, None
    if discrete is not None:
        x_next = []
        if delay:
            # the held inputs (computation delay 1) after the filter states; the law
            # uses the one-step prediction with w = a(x_k) + B(x_k) p
            ns = sum(int(k) for k in order) if with_ude else 0
            held = [sp.Symbol(f"s{ns + j}", real=True) for j in range(m)]
            Bp = Bx * sp.Matrix(held)
            w_held = [a_x[i] + Bp[i] for i in range(m)]
    if not with_ude:
        s = ()
        d_list = [sp.Integer(0)] * m
        if delay:
            from ..exact import chain_prediction
            yv = chain_prediction(b, ybars, w_held, sample_time)
    elif discrete is not None:
        from ..exact import discrete_measured_ude
        Bua = Bx * sp.Matrix(b.ua)
        s, d_list, x_next, init, state_doc, preds = discrete_measured_ude(
            b, ybars, [a_x[i] + Bua[i] for i in range(m)], [[0.0] * lam for lam in lams],
            tau=tau, order=order, sample_time=sample_time, w_held=w_held,
            time_unit=analysis.plant.time_unit)
        if delay:
            yv, d_law = [p[0] for p in preds], [p[1] for p in preds]
        uses_meas_last = True
    else:
        Bua = Bx * sp.Matrix(b.ua)
        s, d_list, sdot, init, state_doc = b.measured_ude(
            ybars, v, lambda i: a_x[i] + Bua[i], tau=tau, order=order)
        uses_meas_last = True
    n_filter = len(s)
    if delay:
        from ..exact import held_doc
        s, x_next = tuple(s) + tuple(held), list(x_next) + list(b.ua)
        init, state_doc = list(init) + [sp.Integer(0)] * m, list(state_doc) + held_doc(plant)
    if v is None:
        v = [b.outer(i, yv[i]) for i in range(m)]
    d_use = d_law if d_law is not None else d_list
    adj = Bx.adjugate() if m > 1 else sp.Matrix([[1]])
    det = Bx.det(method="berkowitz") if m > 1 else Bx[0, 0]
    rhs = sp.Matrix([v[i] - a_x[i] - d_use[i] for i in range(m)])
    u = list(adj * rhs / det) if m > 1 else [rhs[0] / det]
    b_op = sp.Matrix(analysis.b_at_operating_point)
    threshold = 1e-6 * abs(float(b_op.det())) if m > 1 else 1e-6 * abs(float(b_op[0, 0]))
    return b.finish(structure=structure, s=s, meas=meas, meas_doc=meas_doc, u=u, d_hat=d_list,
                    sdot=sdot, init=init, state_doc=state_doc, base=base, singular=det,
                    threshold=threshold, uses_meas_last=uses_meas_last, x_next=x_next,
                    sample_time=sample_time,
                    d_states=range(n_filter) if x_next is not None else ())


class Iol(Structure):
    name = "iol"
    summary = "input-output linearisation, measured states, no estimator (eq. 4)"
    measures = "states"
    model = "iol"
    estimates_d = False
    # no UDE filter: tau and order are refused (as for iol_tdc), not silently ignored
    ude_keys = ("realisation",)
    init_text = "no controller state: only meas0 is checked."

    tunings = {"none": "no estimator"}

    def estimator(self, req):
        return Estimator()

    exact_design = True

    def exact_linear_controller(self, design, T):
        from ..exact import inversion_linear_controller
        return inversion_linear_controller(design, T, with_ude=False)

    def build(self, analysis, *, m_gains, L, tau, order, realisation, sample_time, discrete=None):
        return build_model_inversion(analysis, structure=self.name, m_gains=m_gains, tau=tau,
                                     order=order, realisation=realisation, with_ude=False,
                                     discrete=discrete, sample_time=sample_time)

    def eq36_block(self, design, i, Ac, mg, a):
        return Ac

    def eq37_difference(self, n_eq36, n_implemented):
        if n_eq36 != n_implemented:
            return "the implemented loop includes the plant's internal dynamics"
        return None
