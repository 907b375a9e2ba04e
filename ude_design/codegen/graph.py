"""The discrete controller-observer as CasADi ``Function`` objects (SX).

Built from the SymPy expressions of :class:`~ude_design.design.discretize.DiscreteStep`
through the one bridge, :mod:`ude_design.model.bridge`. Four kernels, each a
straight-line SX algorithm that :mod:`ude_design.codegen.export` prints as C (and a
fifth where a design needs it):

``init(meas0) -> x0``
``output(x, meas, ref) -> (u_raw, d_hat, det)``  (``det``: ``det B(x)`` or 1)
``update(x, meas, ref, ua) -> (x_next, d_hat)``
``fused(x, meas, ref) -> (u, d_hat, x_next)``  with ``ua = u`` substituted
    symbolically (only without saturation): the control law cancels inside the
    observer exactly as in a careful hand-written step.
``predict(x, ref, ua) -> (x_next, d_hat)``  an observer's update with a bad
    measurement, for methods other than Euler only (``DiscreteStep.x_next_nocorr``).
``bumpless(meas0, ua) -> (x0, d_hat, ref)``  the bumpless start
    (:mod:`ude_design.design.bumpless`); None without a controller state (``iol``),
    ``bumpless_refused`` then says why.

Input and output order is fixed explicitly (controller-model order), so the
graph, and the C printed from it, is deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import sympy as sp

from ..model.bridge import to_casadi
from ..design.discretize import DiscreteStep, discrete_step

__all__ = ["ControllerGraph", "build_graph"]


@dataclass(frozen=True)
class ControllerGraph:
    """CasADi kernels of one design (see the module docstring)."""

    design: object
    step: DiscreteStep
    init: ca.Function
    output: ca.Function
    update: ca.Function
    fused: ca.Function | None
    nstate: int
    nmeas: int
    nref: int
    nu: int
    ny: int
    predict: ca.Function | None = None
    bumpless: ca.Function | None = None
    bumpless_refused: str | None = None


def _inputs(groups):
    syms: dict = {}
    sx = []
    for name, group in groups:
        v = ca.SX.sym(name, len(group))
        sx.append(v)
        for j, s in enumerate(group):
            syms[s] = v[j]
    return sx, syms


def _function(name, groups, outputs, base, out_names):
    sx, syms = _inputs(groups)
    from ..model.program import Program
    flat = [e for group in outputs for e in group]
    prog = Program(base.assignments, tuple(flat)).pruned()
    vals = to_casadi(None, syms, program=prog) if flat else []
    outs, pos = [], 0
    for group in outputs:
        outs.append(ca.vertcat(*vals[pos:pos + len(group)]) if group else ca.SX(0, 1))
        pos += len(group)
    return ca.Function(name, sx, outs, [g[0] for g in groups], list(out_names))


def build_graph(design) -> ControllerGraph:
    """The four kernels of ``design``'s discrete controller."""
    c = design.controller
    st = discrete_step(c, design.sample_time, design.discretization)
    det = [st.singular] if st.singular is not None else [sp.Integer(1)]
    x, meas, ref, ua = list(c.s), list(c.meas), list(c.ref), list(c.ua)
    init = _function("init", [("meas0", meas)], [list(st.init)], st.base, ["x0"])
    output = _function("output", [("x", x), ("meas", meas), ("ref", ref)],
                       [list(st.u), list(st.d_hat), det], st.base, ["u", "d_hat", "det"])
    update = _function("update", [("x", x), ("meas", meas), ("ref", ref), ("ua", ua)],
                       [list(st.x_next), list(st.d_hat)], st.base, ["x_next", "d_hat"])
    fused = None
    if design.saturation is None:
        fused = _function("fused", [("x", x), ("meas", meas), ("ref", ref)],
                          [list(st.u), list(st.d_hat), list(st.x_next_fused), det], st.base,
                          ["u", "d_hat", "x_next", "det"])
    predict = None
    if st.x_next_nocorr:
        # a bad measurement with an observer and a method other than Euler: the observer's
        # own prediction, discretised without correction (DiscreteStep.x_next_nocorr)
        from ..model.program import Program
        predict = _function("predict", [("x", x), ("ref", ref), ("ua", ua)],
                            [list(st.x_next_nocorr), list(st.d_hat_nocorr)], Program((), ()),
                            ["x_next", "d_hat"])
    from ..design.bumpless import bumpless_start
    from ..errors import DesignError
    bumpless, refused = None, None
    try:
        b = bumpless_start(design)
    except DesignError as exc:
        refused = str(exc)
    else:
        bumpless = _function("bumpless", [("meas0", meas), ("ua", ua)],
                             [list(b.state), list(b.d_hat), list(b.ref)], b.base,
                             ["x0", "d_hat", "ref"])
    return ControllerGraph(design=design, step=st, init=init, output=output, update=update,
                           fused=fused, nstate=len(x), nmeas=len(meas), nref=len(ref),
                           nu=len(ua), ny=len(st.d_hat), predict=predict, bumpless=bumpless,
                           bumpless_refused=refused)
