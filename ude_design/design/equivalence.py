"""The paper's UDE as an extended-state observer, shown.

The implemented estimator of ``observer_iol_udem`` (first-order filter) has the
characteristic polynomial ``s P_o(s) + beta_lam/tau``, ``P_o(s) = det(sI - A_p + L
C_p)`` (:mod:`ude_design.design.stability`): observer and UDE together are an
extended-state observer. :func:`eso_of_ude` designs the ``observer_iol_eso``
with its ``lambda + 1`` poles at the roots of that polynomial; it realises the
same controller, hence the same closed loop.

:func:`characteristic_coefficients` gives the closed loop's characteristic
polynomial (the loop as implemented, ``d`` exogenous) in exact rational
arithmetic (Berkowitz), from the controller model's own Jacobians, so that two
designs are compared by their coefficients, not by eigenvalues (repeated poles
split numerically). :func:`coefficient_agreement` is the largest relative
difference of two such polynomials.
"""

from __future__ import annotations

import warnings
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np
import sympy as sp

from ..errors import DesignError
from ..model.program import Program
from . import structures

if TYPE_CHECKING:
    from .spec import Design

__all__ = ["eso_of_ude", "eso_poles_of_ude", "characteristic_coefficients",
           "coefficient_agreement", "trajectory_agreement"]


def eso_poles_of_ude(design) -> list:
    """Per output, the roots of ``s P_o(s) + beta_lam/tau`` of an ``observer_iol_udem``
    design with a first-order filter, as ``[re, im]`` pairs (conjugates paired).

    Raises
    ------
    DesignError
        For another structure or a filter order above 1.
    """
    if design.structure != "observer_iol_udem" or any(k != 1 for k in design.order):
        raise DesignError(f"the ESO equivalent is defined for observer_iol_udem with a first-order "
                          f"filter (structure {design.structure}, order {list(design.order)})")
    out = []
    for eq in structures.of(design).eso_equivalent(design) or ():
        poles = []
        for re, im in eq["poles"]:
            poles.append(float(re) if abs(im) <= 1e-12 * max(1.0, abs(re)) else [float(re), float(im)])
        out.append(_pair_conjugates(poles))
    return out


def _pair_conjugates(poles: list) -> list:
    """Complex poles as exact conjugates of one another (``np.roots`` gives them to rounding)."""
    cplx = [p for p in poles if isinstance(p, list)]
    real = [p for p in poles if not isinstance(p, list)]
    up = sorted((p for p in cplx if p[1] > 0), key=lambda p: (p[0], p[1]))
    down = sorted((p for p in cplx if p[1] < 0), key=lambda p: (p[0], -p[1]))
    if len(up) != len(down):
        raise DesignError(f"the estimator's roots {poles} are not closed under conjugation")
    out = list(real)
    for a, b in zip(up, down):
        re, im = 0.5 * (a[0] + b[0]), 0.5 * (a[1] - b[1])
        out += [[re, im], [re, -im]]
    return out


def eso_of_ude(design: Design) -> Design:
    """The ``observer_iol_eso`` placed at the implemented estimator's roots of ``design``
    (the same outer loop, sample time, discretisation, realisation, saturation, checks).

    Parameters
    ----------
    design : Design
        An ``observer_iol_udem`` design with a first-order filter.

    Returns
    -------
    Design

    Raises
    ------
    DesignError
        ``design`` is not ``observer_iol_udem`` with a first-order filter, or its
        roots cannot be placed.
    """
    from .spec import design as make_design
    poles = eso_poles_of_ude(design)
    spec = design.spec
    m = design.plant.m
    observer = {"poles": poles[0]} if m == 1 else [{"poles": p} for p in poles]
    ude = {"realisation": design.realisation}
    eso_spec = replace(spec, structure="observer_iol_eso", observer=observer, ude=ude)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return make_design(design.analysis, eso_spec)


def _exact(v):
    return v if isinstance(v, sp.Rational) else sp.Rational(repr(float(v)))


def characteristic_coefficients(design) -> list:
    """The implemented loop's (``d`` exogenous) characteristic polynomial, exact.

    The controller's Jacobians come from its symbolic model (constant for the
    structures on the UDE form, which are linear in their state, measurement and
    input); the plant is the UDE form (eqs. 20, 26) with ``a_bar`` and ``b0`` as
    exact rationals of their doubles.

    Returns
    -------
    list of sympy.Rational
        Monic, highest power first.

    Raises
    ------
    DesignError
        For a structure whose controller is not linear (``iol``, ``iol_ude``).
    """
    st = structures.of(design)
    if st.model != "ude_form":
        raise DesignError(f"{design.structure} inverts the nonlinear model; its loop has no "
                          "constant characteristic polynomial")
    c = design.controller
    an = design.analysis
    prog = Program(c.base.assignments, tuple(c.u) + tuple(c.sdot)).pruned()
    exprs = prog.inline()
    nu = len(c.u)
    u = sp.Matrix(exprs[:nu])
    f = sp.Matrix(exprs[nu:])

    def jac(vec, syms):
        J = vec.jacobian(sp.Matrix(syms)) if len(syms) else sp.zeros(vec.rows, 0)
        if any(not e.is_Rational for e in J):
            raise DesignError(f"{design.structure}: the controller is not linear with exact "
                              "coefficients")
        return J
    Ac, Bm, Bu = jac(f, c.s), jac(f, c.meas), jac(f, c.ua)
    Cu, Dm = jac(u, c.s), jac(u, c.meas)
    lams = an.relative_degree
    n = sum(lams)
    m = design.plant.m
    A = sp.zeros(n, n)
    B = sp.zeros(n, m)
    off = 0
    for i, lam in enumerate(lams):
        for k in range(lam - 1):
            A[off + k, off + k + 1] = 1
        for k in range(lam):
            A[off + lam - 1, off + k] = _exact(an.ude_form.a_bar[i][k])
        for j in range(m):
            B[off + lam - 1, j] = _exact(an.ude_form.b0[i][j])
        off += lam
    if st.measures == "outputs":
        M = sp.zeros(m, n)
        off = 0
        for i, lam in enumerate(lams):
            M[i, off] = 1
            off += lam
    else:
        M = sp.eye(n)
    top = (A + B * Dm * M).row_join(B * Cu)
    bot = ((Bm + Bu * Dm) * M).row_join(Ac + Bu * Cu)
    Acl = top.col_join(bot)
    lam = sp.Symbol("lambda")
    return list(Acl.charpoly(lam).all_coeffs())


def coefficient_agreement(a, b) -> float:
    """``max_k |a_k - b_k| / |a_k|`` of two polynomials of equal degree (a zero ``a_k``
    counts ``|b_k|`` relative to the largest ``|a_j|``)."""
    if len(a) != len(b):
        return float("inf")
    a = [float(v) for v in a]
    b = [float(v) for v in b]
    scale = max(abs(v) for v in a) or 1.0
    return max(abs(x - y) / (abs(x) if x != 0 else scale) for x, y in zip(a, b))


def trajectory_agreement(res_a, res_b) -> float:
    """The largest relative difference of two simulated runs' ``u`` and ``y``:
    ``max |a - b| / max |a|`` over the samples both completed, per signal."""
    n = min(res_a.completed, res_b.completed)
    worst = 0.0
    for key in ("u", "y"):
        xa, xb = np.asarray(getattr(res_a, key))[:n], np.asarray(getattr(res_b, key))[:n]
        scale = float(np.max(np.abs(xa))) if xa.size else 0.0
        if scale > 0:
            worst = max(worst, float(np.max(np.abs(xa - xb))) / scale)
    if res_a.completed != res_b.completed:
        return float("inf")
    return worst
