"""The reference controller: the discrete step evaluated straight from SymPy.

``sympy.lambdify`` (numpy) of the :class:`~ude_design.design.discretize.DiscreteStep`
expressions, a path independent of CasADi and of the C printer. Used by the
verification (step equivalence, closed loop) and by users' own checks. The
functions are vectorised: every argument may be an array over samples (last axis).
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from ..design.discretize import discrete_step
from ..model.program import Program

__all__ = ["ReferenceController"]


def _lambdify(args, exprs):
    if not exprs:
        return lambda *a: []
    # dummify: a plant symbol named like a printed function or constant ('e', 'select',
    # 'copysign') must not shadow it in the generated Python
    fn = sp.lambdify(args, list(exprs), modules="numpy", cse=True, dummify=True)
    return fn


class ReferenceController:
    """``init``, ``output``, ``update`` of a design, in double precision.

    ``output(x, meas, ref) -> (u, d_hat)`` with saturation applied when designed;
    ``u_raw`` is available from ``output_raw``. ``update(x, meas, ref, ua) -> x_next``.
    """

    def __init__(self, design):
        self.design = design
        c = design.controller
        st = discrete_step(c, design.sample_time, design.discretization)
        self.nstate, self.nmeas, self.nref, self.nu = len(c.s), len(c.meas), len(c.ref), len(c.ua)
        self.ny = len(st.d_hat)
        self._sat = design.saturation
        syms = [*c.s, *c.meas, *c.ref, *c.ua]
        flat = Program(st.base.assignments, tuple(st.u) + tuple(st.d_hat) + tuple(st.x_next)
                       + ((st.singular,) if st.singular is not None else ())).pruned().inline()
        self._f_all = _lambdify(syms, flat)
        self._f_init = _lambdify(list(c.meas), Program(st.base.assignments, st.init).pruned().inline())
        self.has_singular = st.singular is not None
        self._f_bumpless = None
        if c.nstate:
            from ..design.bumpless import bumpless_start
            b = bumpless_start(design)
            self._f_bumpless = _lambdify([*b.meas, *b.ua], b.program().inline()[:c.nstate])
        self.singular_threshold = c.singular_threshold

    def _eval(self, x, meas, ref, ua):
        x, meas, ref, ua = (np.asarray(v, float) for v in (x, meas, ref, ua))
        shape = np.broadcast_shapes(*(v.shape[1:] for v in (x, meas, ref, ua) if v.ndim > 1)) \
            if any(v.ndim > 1 for v in (x, meas, ref, ua)) else ()
        args = [*x, *meas, *ref, *ua]
        vals = self._f_all(*args)
        if shape:       # one sample (shape ()): the scalars as they are, no broadcast per entry
            vals = [np.broadcast_to(np.asarray(v, float), shape) for v in vals]
        nu, ny, ns = self.nu, self.ny, self.nstate
        u = np.array(vals[:nu], float)
        d = np.array(vals[nu:nu + ny], float)
        xn = np.array(vals[nu + ny:nu + ny + ns], float).reshape((ns,) + shape)
        det = np.array(vals[-1]) if self.has_singular else None
        return u, d, xn, det

    def init(self, meas0) -> np.ndarray:
        vals = self._f_init(*np.asarray(meas0, float))
        return np.array([float(v) for v in vals]) if self.nstate else np.zeros(0)

    def init_bumpless(self, meas0, u_applied) -> np.ndarray:
        """The state of the bumpless start (:mod:`ude_design.design.bumpless`), with
        ``u_applied`` clamped to the saturation limits."""
        if self._f_bumpless is None:
            from ..errors import DesignError
            raise DesignError(f"{self.design.structure} has no controller state to start "
                              "bumplessly: its u follows from the measurement alone")
        ua = self.saturate(np.asarray(u_applied, float))
        vals = self._f_bumpless(*np.asarray(meas0, float), *ua)
        return np.array([float(v) for v in vals])

    def output_raw(self, x, meas, ref):
        """``(u before saturation, d_hat, det B or None)``."""
        ua = np.zeros((self.nu,) + np.asarray(meas, float).shape[1:])
        u, d, _, det = self._eval(x, meas, ref, ua)
        return u, d, det

    def saturate(self, u):
        if not self._sat:
            return u
        lo = np.array([p[0] for p in self._sat]).reshape((-1,) + (1,) * (np.ndim(u) - 1))
        hi = np.array([p[1] for p in self._sat]).reshape((-1,) + (1,) * (np.ndim(u) - 1))
        return np.clip(u, lo, hi)

    def output(self, x, meas, ref):
        u, d, _ = self.output_raw(x, meas, ref)
        return self.saturate(u), d

    def update(self, x, meas, ref, ua):
        _, d, xn, _ = self._eval(x, meas, ref, ua)
        return xn, d

    def step(self, x, meas, ref):
        """``(u, d_hat, x_next)`` with ``ua = saturate(u)``."""
        u, d = self.output(x, meas, ref)
        xn, _ = self.update(x, meas, ref, u)
        return u, d, xn
