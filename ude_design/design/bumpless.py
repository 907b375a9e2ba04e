"""The bumpless start: the controller state as if it had run with ``u_applied`` held.

``<name>_init_bumpless(&s, meas, u_applied)`` of the generated C (docs/c-api.md) and
``Controller.init_bumpless`` of the ctypes handle take over from a manual (or other)
controller without a bump. With the reference at the measured output and at rest
(``r_i = y_i``, ``r_i^(k) = 0`` for ``k >= 1``: what ``<name>_ref_init(&rs, y)`` of the
setpoint filter gives, so ``v_i`` of eq. 6 has no tracking-error term), the state ``s``

* makes the first control equal ``u_applied`` exactly: ``u(s, meas, r) = u_applied``;
  in the UDE form (eqs. 21, 28) ``d_hat = v - a_bar y_hat - B0 u_applied``, with
  ``iol_ude`` ``d_hat = v - a(x) - B(x) u_applied``, MIMO alike;
* and is otherwise the controller's steady state for the measurement and that input:
  the observer estimates follow the measurement (``y_hat = y``, derivatives 0), all
  ``k`` states of an order-``k`` UDE filter (eq. 38) hold the ``d_hat`` above, TDC's
  previous input is ``B0 u_applied``.

Every controller is affine in its own state with a constant matrix
(:mod:`ude_design.design.discretize`): ``s' = A s + h(meas, r, u_applied)``,
``u = C s + g(meas, r)``. The state is the solution of

    minimise |A s + h|^2  subject to  C s = u_applied - g

(the Karush-Kuhn-Tucker system, solved here symbolically, so the C evaluates a closed
form). When the measurement is a rest point of the plant (the measured output
derivatives 0, which an observer's measurement always is) the constraint and
``s' = 0`` agree and the minimum is 0: the steady state exactly. Otherwise ``u`` is
still ``u_applied`` and the rest of the state is the least-squares steady state.
A steady state of ``s'`` is one of every emulation (euler, tustin, zoh, rk4); the
exact discrete design and ``iol_tdc`` give ``s' = (x_next - s)/T``, whose zeros are
the fixed points of their maps. ``iol`` has no state to set and is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import sympy as sp

from ..errors import DesignError
from ..model.program import Program

__all__ = ["BumplessStart", "bumpless_start", "bumpless_reference"]


@dataclass(frozen=True)
class BumplessStart:
    """The bumpless start of one design as expressions of ``meas`` and ``ua``.

    Attributes
    ----------
    base : Program
        Shared assignments (of the measurement and ``ua`` only).
    state, d_hat, ref : tuple of sympy.Expr
        The controller state, its ``d_hat`` and the reference at rest on the
        measured output (``r_i = y_i``, derivatives 0).
    meas, ua : tuple of sympy.Symbol
    """

    base: Program
    state: tuple
    d_hat: tuple
    ref: tuple
    meas: tuple
    ua: tuple

    def program(self) -> Program:
        """``state + d_hat + ref`` as one pruned program."""
        return Program(self.base.assignments,
                       tuple(self.state) + tuple(self.d_hat) + tuple(self.ref)).pruned()


def measured_output(design, i: int):
    """Output ``i`` as the controller measures it, an expression of ``meas``."""
    from . import structures
    c = design.controller
    measures = structures.of(design).measures
    if measures == "outputs":
        return c.meas[i]
    if measures == "output_derivatives":
        return c.meas[sum(design.analysis.relative_degree[:i])]
    plant = design.plant
    sub = dict(zip(plant.states, c.meas))
    nominal = dict(zip(plant.parameters, plant.nominal_values))
    return sp.sympify(plant.outputs[i]).xreplace(sub).xreplace(nominal)


def bumpless_reference(design) -> tuple:
    """The reference at rest on the measured outputs: ``(y_0, 0, ..., y_1, 0, ...)``."""
    out = []
    for i, lam in enumerate(design.analysis.relative_degree):
        out.append(measured_output(design, i))
        out.extend([sp.Integer(0)] * lam)
    return tuple(out)


def bumpless_start(design) -> BumplessStart:
    """The bumpless start of ``design`` (see the module docstring).

    Raises
    ------
    DesignError
        The design has no controller state (``iol``), or the steady state is not
        unique (the message says which).
    """
    c = design.controller
    if not c.nstate:
        raise DesignError(f"{design.structure} has no controller state to start bumplessly: its "
                          "u follows from the measurement alone (init is the only start)")
    n, m = c.nstate, len(c.ua)
    S = sp.Matrix(c.s)
    ref_b = bumpless_reference(design)
    # the assignments that depend on the state or the reference are inlined (as in
    # discretize: their terms are part of the constant matrices), the reference at rest
    # on the measurement substituted
    states, inline = set(c.s), {}
    at_rest = dict(zip(c.ref, ref_b))
    for sym, e in c.base.assignments:
        e = sp.sympify(e).xreplace(inline)
        if e.free_symbols & (states | set(c.ref)):
            inline[sym] = e.xreplace(at_rest)
    kept = tuple((w, e) for w, e in c.base.assignments if w not in inline)
    U = sp.Matrix([sp.sympify(e).xreplace(inline).xreplace(at_rest) for e in c.u])
    F = sp.Matrix([sp.sympify(e).xreplace(inline).xreplace(at_rest) for e in c.sdot])
    D = [sp.sympify(e).xreplace(inline).xreplace(at_rest) for e in c.d_hat]
    # exact arithmetic: a float of the design (an exact design's gains) as the rational
    # it is, so that the terms of the solution cancel exactly where they should
    floats: set = set()
    for e in (*U, *F):
        floats |= e.atoms(sp.Float)
    exact = {f: sp.Rational(repr(float(f))) for f in floats}
    U, F = U.xreplace(exact), F.xreplace(exact)
    Cu, A = U.jacobian(S), F.jacobian(S)
    zero = {si: sp.Integer(0) for si in c.s}
    if any(e.free_symbols & states for e in Cu) or any(e.free_symbols for e in A):
        raise DesignError(f"{design.structure}: the controller is not affine in its state with a "
                          "constant matrix; no bumpless start (internal error)")
    g, h = U.xreplace(zero), F.xreplace(zero)
    extra, k = [], 0

    def named(expr, prefix):
        nonlocal k
        expr = sp.sympify(expr)
        if expr.is_number:
            return expr
        k += 1
        sym = sp.Symbol(f"bl_{prefix}{k}", real=True)
        extra.append((sym, expr))
        return sym
    # with a constant C (every structure but iol_ude) the right-hand sides stay written
    # out: the solution then expands to exact rational coefficients, in which the
    # observer's steady state y_hat = y comes out as y itself, not as a sum of large
    # terms that cancels only in exact arithmetic (a float build would see the rounding);
    # with iol_ude's C(meas) = -B(x)^-1 (...) everything is named, so the solve is small
    numeric = all(e.is_number for e in Cu)
    Cs = Cu if numeric else sp.Matrix(m, n, lambda i, j: named(Cu[i, j], "c"))
    H = h if numeric else sp.Matrix(n, 1, lambda i, _: named(h[i], "h"))
    G = (sp.Matrix(c.ua) - g) if numeric else sp.Matrix(m, 1, lambda i, _: named(c.ua[i] - g[i], "g"))
    AtA = A.T * A
    K = sp.zeros(n + m, n + m)
    K[:n, :n] = AtA
    K[:n, n:] = Cs.T
    K[n:, :n] = Cs
    rhs = sp.Matrix.vstack(-A.T * H, G)
    try:
        sol = K.LUsolve(rhs)
    except (ValueError, ZeroDivisionError):
        sol = None
    if sol is None or any(e.has(sp.nan, sp.zoo, sp.oo) for e in sol):
        raise DesignError(f"{design.structure}: the bumpless start is not unique (the control "
                          "does not fix the states the steady state leaves free)")
    x_b = [sp.expand(sol[i]) if numeric else sol[i] for i in range(n)]
    xs = [named(e, "x") for e in x_b]
    at = dict(zip(c.s, xs))
    d_b = [sp.sympify(e).xreplace(at) for e in D]
    base = Program(kept + tuple(extra), ())
    return BumplessStart(base=base, state=tuple(xs), d_hat=tuple(d_b), ref=tuple(ref_b),
                         meas=tuple(c.meas), ua=tuple(c.ua))
