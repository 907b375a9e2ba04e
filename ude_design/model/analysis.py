"""Input-output analysis: Lie derivatives, relative degree, a(x), b(x), zero dynamics, UDE form.

For each output ``y_i = c_i(x)`` the output is differentiated until an input
appears (eq. 3; MIMO eqs. 42-44):

    y_i^(lambda_i) = alpha_i(x) + sum_j b_ij(x) u_j,
    alpha_i = L_f^lambda_i c_i,   b_ij = L_{g_j} L_f^(lambda_i - 1) c_i.

The Lie derivatives are computed as straight-line programs
(:mod:`ude_design.model.program`), so the cost grows with the number of distinct
subexpressions rather than with the expanded size.

Deciding that ``L_g L_f^k c`` vanishes: a structural zero is exact. Otherwise the
expression is evaluated at random points near the operating point; a non-zero
value proves it is not identically zero. When every value is zero the expression
is simplified symbolically if it is small, and otherwise taken as zero with a note.

The UDE form of eq. 20 (MIMO eq. 47) is ``y_i^(lambda_i) = a_bar_i ybar_i +
(B0 u)_i + d_i`` with

* ``a_bar_i`` (``known_linear``): ``"jacobian"`` (default) the linearisation of the
  whole nominal ``y_i^(lambda_i) = alpha_i(x) + sum_j b_ij(x) u_j`` at the operating
  point ``(x0, u0)`` in normal coordinates,
  ``a_bar_i = d (alpha_i + (B u0)_i) / d xi_i`` with
  ``xi_i = (y_i, ..., y_i^(lambda_i - 1))``, holding the internal coordinates
  ``eta`` fixed. The term ``(dB/dxi) u0`` matters whenever ``B`` depends on the
  state and ``u0 != 0`` (magnets, pendulums away from the bottom). What ``a_bar``
  leaves out goes into ``d``: the dependence on ``eta`` (the zero dynamics' states),
  on other channels' ``xi`` (MIMO) and everything nonlinear. The defining
  property: the nominal ``d`` (``UdeForm.d_nominal``) has zero Jacobian with
  respect to ``xi`` at ``(x0, u0)``. ``"none"`` zeros (as the paper does for the
  SRV02); or given coefficients;
* ``B0`` (``b0``): ``"nominal"`` the nominal ``b(x0)`` (MIMO: the diagonal of
  ``B(x0)``, eq. 45), ``"nominal_full"`` the whole ``B(x0)``, or given numbers;
* ``d`` the lumped uncertainty, a symbolic expression of ``x, u, t`` with the
  real plant's parameters, ``d = y^(lambda) - a_bar ybar - B0 u`` evaluated
  along the real plant.

The operating point must be an equilibrium of the nominal model,
``F(x0, u0) = f(x0) + g(x0) u0 = 0`` (``t = 0``), because ``a_bar`` and every
linearisation are taken there. A point that misses it by rounding (relative
error up to 1e-3) is refined to the exact equilibrium with the same outputs
(:mod:`ude_design.model.equilibrium`) and the refinement is noted; a point that is
no equilibrium is refused, naming the equilibrium with the same outputs when one
exists. :func:`~ude_design.model.plant.make_plant` computes ``u0`` when
``operating_input`` is not given.

Normal coordinates when ``sum(lambda) < n`` (the choice is pinned so that ``d``
and the zero dynamics are reproducible): ``eta = V x`` with the rows of ``V`` the
basis that SymPy's ``nullspace`` (reduced row echelon form, exact rationals)
returns for the vectors ``v`` with ``g_j(x0) . v = 0`` and ``dL_f^k c_i(x0) . v = 0``
for ``k < lambda_i - 1``. This makes ``eta`` free of the inputs to first order and
depends only on the plant and the operating point.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import re
import time
import warnings
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import casadi as ca
import numpy as np
import scipy.linalg
import sympy as sp

from .bridge import to_casadi
from ..errors import AnalysisError, RelativeDegreeError, require
from .equilibrium import EQUILIBRIUM_TOL, PlantFunctions, output_equilibrium
from .plant import TIME, Plant
from .scales import state_scales
from .program import Program, Tape, TapeLimit, expr_text

__all__ = [
    "Analysis",
    "UdeForm",
    "ZeroDynamics",
    "ZeroSet",
    "Linearization",
    "UdeDesignWarning",
    "analyze",
    "SOLVE_TIME_LIMIT",
]

#: Seconds of CPU time SymPy may spend on solving ``b(x) = 0`` / ``det B(x) = 0``,
#: counted from the moment the solving subprocess is running (its start-up is not
#: counted). CPU time, not wall time, so the answer does not depend on the machine's
#: load (where the process's CPU time cannot be read, wall time stands in for it).
SOLVE_TIME_LIMIT = 0.4

#: Wall-clock seconds after which the solving subprocess is stopped whatever its CPU
#: time (a host so loaded that 0.4 s of CPU takes longer than this).
_SOLVE_WALL_LIMIT = 120.0

#: Seconds the solving subprocess may take to start (a fork; long only on a loaded host).
_START_TIME_LIMIT = 30.0

#: Largest written-out size of ``b`` that is handed to the solver.
SOLVE_SIZE_LIMIT = 300

_RNG_SEED = 20240613


class UdeDesignWarning(UserWarning):
    """A design concern that does not stop the pipeline (also listed in results)."""


@dataclass(frozen=True)
class ZeroSet:
    """Where ``b(x) = 0`` (SISO) or ``det B(x) = 0`` (MIMO)."""

    solved: bool
    solutions: tuple = ()
    note: str = ""


@dataclass(frozen=True)
class ZeroDynamics:
    """Internal dynamics left when ``sum(lambda) < n``.

    ``minimum_phase`` is a local verdict from the transmission zeros of the
    linearisation at the operating point: True (all in the open left half plane),
    False (one in the right half plane) or None (undecided: a zero on the
    imaginary axis, or the linearisation has another number of zeros).

    ``coordinates`` (``"eta1 = ..."``) and ``dynamics`` (``"eta1' = ..."``) are the
    nonlinear zero dynamics as expressions: the outputs held at ``y0``
    (``xi = (y0, 0, ..., 0)``), ``u*(x) = B(x)^-1 (-a(x))`` so that ``y^(lambda) = 0``,
    and ``eta' = V (f(x) + g(x) u*(x))`` with ``x`` solved from ``xi`` and ``eta``
    when that is linear; otherwise ``dynamics`` states the implicit form.
    """

    dimension: int
    minimum_phase: bool | None
    zeros: tuple = ()
    note: str = ""
    coordinates: tuple = ()
    dynamics: tuple = ()


@dataclass(frozen=True)
class Linearization:
    """``x' = A x + B u``, ``y = C x`` about the operating point (and ``t = 0``)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray


@dataclass(frozen=True)
class UdeForm:
    """``y^(lambda) = a_bar ybar + B0 u + d`` (eqs. 19-20, MIMO 46-47).

    Attributes
    ----------
    known_linear : str
        ``"jacobian"``, ``"none"`` or ``"given"``.
    b0_choice : str
        ``"nominal"``, ``"nominal_full"`` or ``"given"``.
    a_bar : tuple of tuple of float
        Per output, ``lambda_i`` coefficients ``(a_1, ..., a_lambda)`` (eq. 25).
    b0 : tuple of tuple of float
        ``B0`` (m x m; SISO 1 x 1).
    d : Program
        The lumped uncertainty, one result per output, in ``x, u, t``.
    d_nominal : Program
        The same for the nominal model (what ``d`` is when the plant is exactly
        the model): its Jacobian with respect to ``xi`` vanishes at ``(x0, u0)``
        when ``known_linear = "jacobian"``.
    d_iol : Program
        What ``iol_ude`` estimates instead: ``y^(lambda) - a(x) - B(x) u`` with the
        nominal ``a``, ``B`` (eq. 9).
    """

    known_linear: str
    b0_choice: str
    a_bar: tuple
    b0: tuple
    d: Program
    d_iol: Program
    d_nominal: Program | None = None


@dataclass(frozen=True)
class Analysis:
    """Result of :func:`analyze`.

    Attributes
    ----------
    plant : Plant
    relative_degree : tuple of int
        ``(lambda_1, ..., lambda_m)``.
    lie : tuple of Program
        Per output, ``L_f^k c_i`` for ``k = 0..lambda_i`` with symbolic parameters.
    xi, a, b : Program
        Nominal model: ``xi`` the output derivatives ``L_f^k c_i`` (``k < lambda_i``,
        concatenated), ``a`` the m entries of ``A(x)``, ``b`` the m*m entries of
        ``B(x)`` row by row.
    a_symbolic, b_symbolic : Program
        The same with symbolic parameters (for display).
    xi_true, a_true, b_true : Program
        The real plant (parameters' true values; may use ``t``).
    defined_at_operating_point : bool
        Whether ``b(x0) != 0`` (``det B(x0) != 0``).
    b_at_operating_point : tuple of tuple of float
    b_zero_set : ZeroSet
    zero_dynamics : ZeroDynamics
    ude_form : UdeForm
    linearization, linearization_true : Linearization
    normal_coordinates : tuple of tuple of float
        Rows of ``T = d(xi, eta)/dx`` at the operating point.
    warnings : tuple of str
    notes : tuple of str
    """

    plant: Plant
    relative_degree: tuple
    lie: tuple
    xi: Program
    a: Program
    b: Program
    a_symbolic: Program
    b_symbolic: Program
    xi_true: Program
    a_true: Program
    b_true: Program
    defined_at_operating_point: bool
    b_at_operating_point: tuple
    b_zero_set: ZeroSet
    zero_dynamics: ZeroDynamics
    ude_form: UdeForm
    linearization: Linearization = field(repr=False)
    linearization_true: Linearization = field(repr=False)
    normal_coordinates: tuple = field(repr=False, default=())
    warnings: tuple = ()
    notes: tuple = ()

    @property
    def m(self) -> int:
        """Number of outputs and inputs."""
        return len(self.relative_degree)

    def channel_slices(self) -> list[slice]:
        """Where each output's ``xi`` block sits in the concatenated ``xi``."""
        out, start = [], 0
        for lam in self.relative_degree:
            out.append(slice(start, start + lam))
            start += lam
        return out

    def b_matrix(self, which: str = "nominal") -> list:
        """``B(x)`` as an m x m list of expressions of a program's results."""
        prog = {"nominal": self.b, "symbolic": self.b_symbolic, "true": self.b_true}[which]
        m = self.m
        return [[prog.results[i * m + j] for j in range(m)] for i in range(m)]

    def to_dict(self) -> dict:
        """The JSON form of ``ude-design analyze --json``."""
        p = self.plant
        m = self.m
        cache: dict = {}
        b_text = self.b_symbolic.texts(cache=cache)
        return {
            "name": p.name,
            "states": [s.name for s in p.states],
            "inputs": [u.name for u in p.inputs],
            "outputs": [
                {"name": n, "expression": expr_text(c)} for n, c in zip(p.output_names, p.outputs)
            ],
            "parameters": {s.name: float(v) for s, v in zip(p.parameters, p.nominal_values)},
            "relative_degree": list(self.relative_degree),
            "lie_derivatives": [prog.texts(cache=cache) for prog in self.lie],
            "a": self.a_symbolic.texts(cache=cache),
            "b": [b_text[i * m:(i + 1) * m] for i in range(m)],
            "operating_point": {s.name: float(v) for s, v in zip(p.states, p.operating_point)},
            "operating_input": {u.name: float(v) for u, v in zip(p.inputs, p.operating_input)},
            "defined_at_operating_point": self.defined_at_operating_point,
            "b_at_operating_point": [list(r) for r in self.b_at_operating_point],
            "b_zero_set": {
                "solved": self.b_zero_set.solved,
                "solutions": list(self.b_zero_set.solutions),
                "note": self.b_zero_set.note,
            },
            "zero_dynamics": {
                "dimension": self.zero_dynamics.dimension,
                "minimum_phase": self.zero_dynamics.minimum_phase,
                "zeros": [[z.real, z.imag] for z in self.zero_dynamics.zeros],
                "note": self.zero_dynamics.note,
                "coordinates": list(self.zero_dynamics.coordinates),
                "dynamics": list(self.zero_dynamics.dynamics),
            },
            "ude_form": {
                "known_linear": self.ude_form.known_linear,
                "b0_choice": self.ude_form.b0_choice,
                "a_bar": [list(r) for r in self.ude_form.a_bar],
                "b0": [list(r) for r in self.ude_form.b0],
                "d": self.ude_form.d.texts(),
            },
            "warnings": list(self.warnings),
            "notes": list(self.notes),
        }


# ---------------------------------------------------------------------------
# helpers


def _tape_prefix(plant: Plant, base: str) -> str:
    names = {s.name for s in (*plant.states, *plant.inputs, *plant.parameters)}
    prefix = base
    while any(re.fullmatch(rf"{prefix}\d+", n) for n in names):
        prefix = "_" + prefix
    return prefix


class _Numeric:
    """Evaluate programs of the states numerically (through the bridge)."""

    def __init__(self, plant: Plant):
        self.plant = plant
        self.x = ca.SX.sym("x", plant.n)
        self.u = ca.SX.sym("u", plant.m)
        self.t = ca.SX.sym("t")
        self.symbols = {s: self.x[i] for i, s in enumerate(plant.states)}
        self.symbols.update({u: self.u[j] for j, u in enumerate(plant.inputs)})
        self.symbols[TIME] = self.t

    def sx(self, program: Program) -> ca.SX:
        outs = to_casadi(None, self.symbols, program=program)
        return ca.vertcat(*outs) if outs else ca.SX(0, 1)

    def function(self, program, *, jacobian: bool = False) -> ca.Function:
        """A function of ``(x, u, t)``; ``program`` may be a Program or an SX column."""
        expr = program if isinstance(program, ca.SX) else self.sx(program)
        outs = [expr, ca.jacobian(expr, self.x)] if jacobian else [expr]
        return ca.Function("f", [self.x, self.u, self.t], outs)

    def at(self, program: Program | ca.SX, x, u=None, t=0.0, *, jacobian: bool = False):
        fn = self.function(program, jacobian=jacobian)
        u = np.zeros(self.plant.m) if u is None else u
        res = fn(np.asarray(x, float), np.asarray(u, float), float(t))
        if jacobian:
            return np.array(res[0], float).ravel(), np.array(res[1], float)
        return np.array(res, float).ravel()

    def random_points(self, count: int) -> np.ndarray:
        rng = np.random.default_rng(_RNG_SEED)
        x0 = np.array([float(v) for v in self.plant.operating_point])
        # within the states' own scales (model/scales.py), not a unit box: a charge of
        # 3e-13 C is sampled over +-2e-13 C, not +-0.7 C
        scale = state_scales(self.plant)
        return x0 + rng.uniform(-0.7, 0.7, size=(count, self.plant.n)) * scale


def _exact_zero(expr: sp.Expr) -> bool:
    """``0``, also as a Float (``Float(0.0) == 0`` is False in SymPy)."""
    return expr == 0 or (expr.is_Number and not expr)


#: A Lie derivative ``L_g h = sum_i dh/dx_i g_i`` whose value near the operating point
#: stays below this share of the size of its own terms, ``sum_i |dh/dx_i| |g_i|``, is a
#: cancellation to rounding, i.e. zero: relative, so that it holds in any units.
ZERO_THRESHOLD = 1e-10


def _term_size(h, gdir: Mapping, tape: Tape, nominal_subs: dict, num: _Numeric):
    """``x -> sum_i |dh/dx_i| |g_i|(x)``: the size of the terms of ``L_g h``, each ``|g_i|``
    the sum of the magnitudes of its own additive terms (so that ``sin^2 + cos^2 - 1``
    counts as the 2 it cancels from, not as the 1e-16 it leaves)."""
    xs = [x for x in num.plant.states if x in gdir]
    prog = tape.program([h]).xreplace(nominal_subs)
    grad = ca.jacobian(num.sx(prog)[0], num.x)
    idx = {x: i for i, x in enumerate(num.plant.states)}
    size = ca.SX(0)
    for x in xs:
        g = tape.program([gdir[x]]).xreplace(nominal_subs).inline()[0]
        terms = sp.Add.make_args(sp.expand(g, deep=False))
        gsize = sum((ca.fabs(v) for v in to_casadi(list(terms), num.symbols)), ca.SX(0))
        size = size + ca.fabs(grad[idx[x]]) * gsize
    return ca.Function("size", [num.x, num.u, num.t], [size])


def _vanishes(expr: sp.Expr, tape: Tape, nominal_subs: dict, num: _Numeric,
              notes: list, what: str, terms: tuple | None = None) -> bool:
    """Decide whether ``expr`` (a tape expression) is identically zero.

    ``terms = (h, gdir)`` when ``expr`` is ``L_g h``: its values are then judged against
    the size of its terms (:data:`ZERO_THRESHOLD`); otherwise against an absolute
    :data:`ZERO_THRESHOLD`."""
    if expr == 0:
        return True
    prog = tape.program([expr]).xreplace(nominal_subs)
    if _exact_zero(prog.results[0]):
        return True
    fn = num.function(prog)
    size_fn = (_term_size(terms[0], terms[1], tape, nominal_subs, num) if terms is not None
               else None)
    values, ratios = [], []
    for x in num.random_points(6):
        v = float(np.array(fn(x, np.zeros(num.plant.m), 0.0)).ravel()[0])
        if math.isfinite(v):
            values.append(abs(v))
            if size_fn is not None:
                size = float(np.array(size_fn(x, np.zeros(num.plant.m), 0.0)).ravel()[0])
                ratios.append(abs(v) / size if size > 0 and math.isfinite(size) else
                              (0.0 if v == 0 else math.inf))
    if any(r > ZERO_THRESHOLD for r in (ratios if size_fn is not None else values)):
        return False
    if not values:
        raise AnalysisError(f"{what} could not be evaluated near the operating point (domain errors)")
    if prog.inline_size() <= SOLVE_SIZE_LIMIT:
        simplified = sp.simplify(prog.inline()[0])
        if _exact_zero(simplified):
            return True
    largest = max(values)
    if largest > 0:
        notes.append(f"{what} is at most {largest:.3g} at {len(values)} random points, below the "
                     f"{ZERO_THRESHOLD:g}" + (" of the size of its terms" if ratios else "")
                     + " taken as zero, and is taken as identically zero")
    else:
        notes.append(f"{what} vanished at {len(values)} random points and is taken as identically zero")
    return True


#: Below this reciprocal condition number (of the equilibrated matrix) B(x) is singular.
SINGULAR_RCOND = 1e-10


def _equilibrate(B: np.ndarray) -> np.ndarray:
    """``B`` with every row, then every column, scaled to unit largest entry (zeros kept)."""
    B = np.array(B, float)
    for axis in (1, 0):
        peak = np.abs(B).max(axis=axis, keepdims=True)
        B = B / np.where(peak > 0, peak, 1.0)
    return B


def _equilibrated_rcond(B: np.ndarray) -> float:
    """Smallest over largest singular value of the equilibrated ``B`` (0 for a zero or
    non-finite matrix): 1e-16 for a matrix of rank < m whatever its scaling."""
    if not np.isfinite(B).all():
        return 0.0
    sv = np.linalg.svd(_equilibrate(B), compute_uv=False)
    return float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0


def _matrix_text(B: np.ndarray) -> str:
    return "[" + ", ".join("[" + ", ".join(f"{v:.4g}" for v in row) + "]" for row in B) + "]"


def _rational(value: float) -> sp.Rational:
    return sp.Rational(float(value))


def _exact_matrix(a: np.ndarray) -> sp.Matrix:
    return sp.Matrix(a.shape[0], a.shape[1], [_rational(v) for v in a.ravel()])


def _solve_worker(conn, expr, syms):
    try:
        conn.send(("started", None))
        sols = sp.solve(expr, syms, dict=True)
        conn.send(("ok", [{str(k): expr_text(v) for k, v in sorted(s.items(), key=lambda kv: str(kv[0]))}
                          for s in sols]))
    except Exception as exc:  # noqa: BLE001 - report any solver failure as "not solved"
        conn.send(("error", str(exc)))
    finally:
        conn.close()


def _cpu_seconds(pid: int):
    """The CPU time (user + system) process ``pid`` has used, or None where it cannot
    be read (no ``/proc``)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _await_solution(parent, proc):
    """The solver's message, or None once it has used :data:`SOLVE_TIME_LIMIT` seconds of
    CPU time (or :data:`_SOLVE_WALL_LIMIT` of wall time)."""
    start = _cpu_seconds(proc.pid)
    if start is None:
        return parent.recv() if parent.poll(SOLVE_TIME_LIMIT) else None
    t0 = time.monotonic()
    while time.monotonic() - t0 < _SOLVE_WALL_LIMIT:
        if parent.poll(0.02):
            return parent.recv()
        used = _cpu_seconds(proc.pid)
        if used is None or used - start > SOLVE_TIME_LIMIT:
            return parent.recv() if parent.poll(0) else None
    return None


def _zero_set(expr_prog: Program, plant: Plant, what: str) -> ZeroSet:
    if expr_prog.inline_size() > SOLVE_SIZE_LIMIT:
        return ZeroSet(False, (), f"{what} is too large to solve symbolically")
    expr = sp.factor_terms(expr_prog.inline()[0])
    syms = sorted((s for s in expr.free_symbols if s in set(plant.states)), key=lambda s: s.name)
    if not syms:
        if expr == 0:
            return ZeroSet(True, ("everywhere",), f"{what} = 0 for all x")
        return ZeroSet(True, (), f"{what} = {expr_text(expr)} is never zero")
    try:
        ctx = multiprocessing.get_context("fork")
    except ValueError:  # pragma: no cover - platforms without fork
        return ZeroSet(False, (), f"{what} = 0 not solved (no subprocess support)")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_solve_worker, args=(child, expr, syms), daemon=True)
    proc.start()
    child.close()
    result = None
    try:
        if parent.poll(_START_TIME_LIMIT) and parent.recv()[0] == "started":
            result = _await_solution(parent, proc)
    except EOFError:
        result = None
    if proc.is_alive():
        proc.terminate()
    proc.join(1.0)
    if result is None:
        return ZeroSet(False, (), f"{what} = 0 not solved within {SOLVE_TIME_LIMIT} s of CPU time")
    status, payload = result
    if status != "ok":
        return ZeroSet(False, (), f"{what} = 0 not solved ({payload})")
    sols = tuple(", ".join(f"{k} = {v}" for k, v in s.items()) for s in payload)
    if not sols:
        return ZeroSet(True, (), f"{what} has no real zeros")
    return ZeroSet(True, sols, f"{what} = 0 where listed")


def _linearize(num: _Numeric, plant: Plant, which: str) -> Linearization:
    rhs = Program.of(plant.rhs(which))
    c = Program.of(plant.model(which)[2])
    x0 = np.array([float(v) for v in plant.operating_point])
    u0 = np.array([float(v) for v in plant.operating_input])
    F = num.sx(rhs)
    Y = num.sx(c)
    fn = ca.Function("lin", [num.x, num.u, num.t],
                     [ca.jacobian(F, num.x), ca.jacobian(F, num.u), ca.jacobian(Y, num.x)])
    A, B, C = (np.array(v, float) for v in fn(x0, u0, 0.0))
    return Linearization(A, B, C)


def _transmission_zeros(lin: Linearization) -> np.ndarray:
    n = lin.A.shape[0]
    m = lin.B.shape[1]
    M = np.block([[lin.A, lin.B], [lin.C, np.zeros((m, m))]])
    N = np.block([[np.eye(n), np.zeros((n, m))], [np.zeros((m, n)), np.zeros((m, m))]])
    vals = scipy.linalg.eigvals(M, N)
    finite = vals[np.isfinite(vals) & (np.abs(vals) < 1e12)]
    return np.array(sorted(finite, key=lambda z: (round(z.real, 12), round(z.imag, 12))))


def _zero_dynamics(lin: Linearization, n: int, total: int) -> ZeroDynamics:
    dim = n - total
    if dim == 0:
        return ZeroDynamics(0, True, (), "no internal dynamics (sum of relative degrees = n)")
    zeros = _transmission_zeros(lin)
    zt = tuple(complex(z) for z in zeros)
    if len(zeros) != dim:
        return ZeroDynamics(dim, None, zt,
                            f"the linearisation has {len(zeros)} transmission zeros for {dim} "
                            "internal states: no local verdict")
    tol = 1e-9 * max(1.0, float(np.max(np.abs(zeros))))
    if np.any(zeros.real > tol):
        return ZeroDynamics(dim, False, zt, "a transmission zero lies in the right half plane")
    if np.any(np.abs(zeros.real) <= tol):
        return ZeroDynamics(dim, None, zt, "a transmission zero lies on the imaginary axis: "
                            "the linearisation does not decide")
    return ZeroDynamics(dim, True, zt, "all transmission zeros in the open left half plane")


def _normal_coordinates(dxi: np.ndarray, G0: np.ndarray, lams: Sequence[int]) -> sp.Matrix:
    """``T`` (exact): rows ``d xi`` then a basis of ``eta`` (see module docstring)."""
    n = dxi.shape[1]
    rows = _exact_matrix(dxi)
    total = dxi.shape[0]
    if total == n:
        return rows
    low_idx: list = []
    start = 0
    for lam in lams:
        low_idx.extend(range(start, start + lam - 1))
        start += lam
    constraints = _exact_matrix(G0.T)
    if low_idx:
        constraints = constraints.col_join(rows.extract(low_idx, list(range(n))))
    basis = constraints.nullspace()
    if len(basis) != n - total:
        raise AnalysisError(
            "normal coordinates could not be completed at the operating point "
            f"({len(basis)} candidate directions for {n - total} internal states)"
        )
    eta = sp.Matrix.hstack(*basis).T
    return rows.col_join(eta)


def _check_b0(m: int, b_op: np.ndarray, choice) -> tuple[str, np.ndarray]:
    if isinstance(choice, str):
        if choice == "nominal":
            B0 = np.diag(np.diag(b_op)) if m > 1 else b_op.copy()
            return "nominal", B0
        if choice == "nominal_full":
            return "nominal_full", b_op.copy()
        raise AnalysisError(
            f"b0 {choice!r} is not valid: use 'nominal', 'nominal_full', a number (SISO), "
            "a list (diagonal) or a matrix"
        )
    try:
        arr = (np.array(choice, dtype=float) if not isinstance(choice, (int, float))
               else np.array([[float(choice)]]))
    except (TypeError, ValueError):
        raise AnalysisError(f"b0 {choice!r} is not valid: use 'nominal', 'nominal_full', a number "
                            "(SISO), a list (diagonal) or a matrix") from None
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim == 1:
        if arr.size != m:
            raise AnalysisError(f"b0 has {arr.size} entries for {m} outputs: give one per output")
        arr = np.diag(arr)
    if arr.shape != (m, m):
        raise AnalysisError(f"b0 must be {m} x {m}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise AnalysisError("b0 entries must be finite numbers")
    return "given", arr


def _check_a_bar(choice, lams, computed: list[np.ndarray]) -> tuple[str, list[np.ndarray]]:
    if isinstance(choice, str):
        if choice == "jacobian":
            return "jacobian", computed
        if choice == "none":
            return "none", [np.zeros(lam) for lam in lams]
        raise AnalysisError(
            f"known_linear {choice!r} is not valid: use 'jacobian', 'none' or a list of coefficients"
        )
    if not isinstance(choice, (list, tuple)):
        raise AnalysisError(f"known_linear {choice!r} is not valid: use 'jacobian', 'none' or a "
                            "list of coefficients")
    rows = list(choice)
    if len(lams) == 1 and rows and not isinstance(rows[0], (list, tuple)):
        rows = [rows]
    if len(rows) != len(lams):
        raise AnalysisError(f"known_linear has {len(rows)} rows for {len(lams)} outputs")
    out = []
    for i, (row, lam) in enumerate(zip(rows, lams)):
        try:
            arr = np.array([float(v) for v in row])
        except (TypeError, ValueError):
            raise AnalysisError(f"known_linear row {i + 1} must be numbers, got {row!r}") from None
        if arr.size != lam:
            raise AnalysisError(
                f"known_linear row {i + 1} has {arr.size} coefficients; output {i + 1} has "
                f"relative degree {lam}, so give {lam}"
            )
        if not np.all(np.isfinite(arr)):
            raise AnalysisError(f"known_linear row {i + 1} must be finite")
        out.append(arr)
    return "given", out


# ---------------------------------------------------------------------------
# the analysis

#: Most assignments the Lie pass may make (the shared subexpressions of the outputs'
#: derivatives). The chain x_i' = x_(i+1) + 0.1 sin x_i reaches it at relative degree
#: about 21; the examples need fewer than 20, the benchmark chain of relative degree 12
#: 4301. A control law beyond it does not fit a microcontroller's sample (20000
#: operations, most of them multiplications, are some 10^5 cycles), and the tape's
#: growth would take minutes before any other stage could refuse the design.
MAX_LIE_OPERATIONS = 20_000


def _lie_pass(plant: Plant, which: str, prefix: str, lams=None, *, with_time: bool = False,
              nominal_subs=None, num=None, notes=None):
    """Lie derivatives on one model; returns per output (h_0..h_lambda, Lg row) and the tape."""
    f, g, c = plant.model(which)
    tape = Tape(prefix, limit=MAX_LIE_OPERATIONS)
    tape.position = (0, 0)      # (output, derivative) being taken, for the message
    try:
        return _lie_pass_on(tape, plant, f, g, c, lams, with_time=with_time,
                            nominal_subs=nominal_subs, num=num, notes=notes)
    except TapeLimit:
        i, k = tape.position
        oname = plant.output_names[i]
        raise AnalysisError(
            f"output {oname!r}: its Lie derivatives need more than {MAX_LIE_OPERATIONS} "
            f"operations by L_f^{k + 1} (derivative {k + 1} of at most {plant.n}, the input not "
            "reached before): a control law that large does not fit a microcontroller's sample "
            "(nor double precision at that relative degree); choose an output of lower relative "
            "degree or a smaller model (docs/design.md, numeric limits)") from None
    finally:
        tape.limit = None       # later stages add to the tape without a limit


def _lie_pass_on(tape, plant, f, g, c, lams, *, with_time, nominal_subs, num, notes):
    fdir = {x: tape.intern(fx) for x, fx in zip(plant.states, f) if fx != 0}
    if with_time:
        fdir[TIME] = sp.Integer(1)
    gdirs = []
    for j in range(plant.m):
        gdirs.append({x: tape.intern(row[j]) for x, row in zip(plant.states, g) if row[j] != 0})
    chains, rows, found = [], [], []
    for i, ci in enumerate(c):
        h = tape.intern(ci)
        chain = [h]
        limit = plant.n if lams is None else lams[i]
        row = None
        for k in range(limit):
            tape.position = (i, k)
            lg = [tape.tangent(h, gdirs[j], ("g", j)) for j in range(plant.m)]
            if lams is None:
                nonzero = [
                    not _vanishes(e, tape, nominal_subs, num, notes,
                                  f"L_g{j + 1} L_f^{k} c{i + 1}", terms=(h, gdirs[j]))
                    for j, e in enumerate(lg)
                ]
                hit = any(nonzero)
            else:
                hit = k == lams[i] - 1
            if hit:
                row = lg
                chain.append(tape.tangent(h, fdir, "f"))
                break
            h = tape.tangent(h, fdir, "f")
            chain.append(h)
        if row is None:
            oname = plant.output_names[i]
            small = [n for n in (notes or []) if n.startswith("L_g") and f" c{i + 1} is at most" in n]
            if small:
                # nonzero, only small: say so instead of "never reaches"
                raise RelativeDegreeError(
                    f"output {oname!r}: {small[0].split(', and is taken')[0]}; the input's effect on "
                    "this output is too small to tell from zero: rescale the model (units) so that "
                    "b(x) is larger")
            frozen = ("; the nominal model is taken at t = 0, where an input gain that "
                      "depends on t (t*u) may vanish: write the nominal model without t"
                      if any(F.xreplace(dict(plant.nominal)).has(TIME) for F in plant.dynamics)
                      else "")
            raise RelativeDegreeError(
                f"output {oname!r} has no relative degree: no input appears in its first "
                f"{plant.n} derivatives (the input never reaches this output){frozen}"
            )
        chains.append(chain)
        rows.append(row)
        found.append(len(chain) - 1)
    return tape, chains, rows, found


def analyze(plant: Plant, *, known_linear: str | Sequence = "jacobian",
            b0: str | float | Sequence = "nominal") -> Analysis:
    """Input-output analysis of a plant (eqs. 3, 19-20; MIMO 42-47).

    Parameters
    ----------
    plant : Plant
    known_linear : {"jacobian", "none"} or sequence
        How ``a_bar`` is chosen (see the module docstring); a list of
        ``lambda`` coefficients (SISO) or one list per output (MIMO).
    b0 : {"nominal", "nominal_full"} or number or sequence
        How ``B0`` is chosen; a number (SISO), a list (diagonal) or a matrix.

    Returns
    -------
    Analysis

    Raises
    ------
    RelativeDegreeError
        When an input never reaches an output, or ``B(x)`` is singular for all x.
    AnalysisError
        For invalid ``known_linear`` / ``b0``.

    Warns
    -----
    UdeDesignWarning
        Relative degree not defined at the operating point; non-minimum-phase
        zero dynamics. The same texts are in ``Analysis.warnings``.
    """
    require(plant, Plant, "plant", AnalysisError, "Plant (make one with make_plant or load_plant_file)")
    warn_list: list[str] = []
    notes: list[str] = []
    plant = _equilibrium_operating_point(plant, notes)
    num = _Numeric(plant)
    nominal_subs = dict(plant.nominal)
    nominal_subs[TIME] = sp.Integer(0)

    tape, chains, rows, lams = _lie_pass(
        plant, "symbolic", _tape_prefix(plant, "w"), nominal_subs=nominal_subs, num=num, notes=notes)
    lams = tuple(lams)
    m = plant.m

    xi_exprs = [h for chain, lam in zip(chains, lams) for h in chain[:lam]]
    a_exprs = [chain[lam] for chain, lam in zip(chains, lams)]
    b_exprs = [e for row in rows for e in row]
    symbolic = tape.program(xi_exprs + a_exprs + b_exprs)
    lie = tuple(tape.program(chain) for chain in chains)
    nx = len(xi_exprs)

    def split(prog: Program):
        return (prog.select(range(nx)), prog.select(range(nx, nx + m)),
                prog.select(range(nx + m, nx + m + m * m)))

    a_sym, b_sym = split(symbolic)[1:]
    nominal = _substituted(symbolic, nominal_subs, _tape_prefix(plant, "wn"))
    xi_nom, a_nom, b_nom = split(nominal)

    if plant.time_varying:
        tape_t, chains_t, rows_t, _ = _lie_pass(plant, "true", _tape_prefix(plant, "wt"),
                                                lams, with_time=True)
        true_prog = tape_t.program(
            [h for ch, lam in zip(chains_t, lams) for h in ch[:lam]]
            + [ch[lam] for ch, lam in zip(chains_t, lams)]
            + [e for row in rows_t for e in row]
        )
        check: tuple | None = (tape_t, chains_t, plant.model("true")[1], {})
    else:
        true_prog = _substituted(symbolic, dict(plant.true), _tape_prefix(plant, "wt"))
        # the real plant's parameters may give it a lower relative degree too
        differs = any(tv != nv for tv, nv in zip(plant.true_values, plant.nominal_values))
        check = (tape, chains, plant.model("symbolic")[1], dict(plant.true)) if differs else None
    if check is not None:
        tape_c, chains_c, g_c, subs_c = check
        for i, (ch, lam) in enumerate(zip(chains_c, lams)):
            for k in range(lam - 1):
                gd = [{x: tape_c.intern(row[j]) for x, row in zip(plant.states, g_c) if row[j] != 0}
                      for j in range(m)]
                lg = [tape_c.tangent(ch[k], gd[j], ("g", j)) for j in range(m)]
                if not all(_vanishes(e, tape_c, subs_c, num, notes, f"real plant L_g L_f^{k} c{i + 1}",
                                     terms=(ch[k], gd[j])) for j, e in enumerate(lg)):
                    warn_list.append(
                        f"the real plant's output {plant.output_names[i]!r} has a lower relative "
                        f"degree than the nominal model ({k + 1} < {lam}): d then depends on u "
                        "through lower derivatives"
                    )
                    break
    xi_true, a_true, b_true = split(true_prog)

    # ---- numbers at the operating point
    x0 = np.array([float(v) for v in plant.operating_point])
    nominal_sx = num.sx(nominal)
    xi_sx, a_sx, b_sx = nominal_sx[:nx], nominal_sx[nx:nx + m], nominal_sx[nx + m:]
    b_fn = num.function(b_sx)
    zeros_u = np.zeros(m)

    def b_at(x):
        return np.array(b_fn(x, zeros_u, 0.0), float).reshape(m, m)

    B_op = b_at(x0) + 0.0       # + 0.0: no -0.0 entries (printed as such everywhere)
    samples = [b_at(x) for x in num.random_points(6)]
    samples = [B for B in samples if np.isfinite(B).all()] or [B_op]   # e.g. sqrt of h < 0
    # relative to B(x) near x0: |det B(x0)| against the largest |det B(x)| nearby
    det_scale = max(abs(float(np.linalg.det(B))) for B in samples)
    det_defined = abs(float(np.linalg.det(B_op))) > 1e-9 * det_scale
    if m == 1:
        singular_everywhere = det_scale <= 1e-300
        defined = det_defined
    else:
        # scale-free: the rows and columns equilibrated (the outputs' and inputs' units),
        # so a B(x) of rank < m by construction is told from a badly scaled one; its
        # determinant is rounding noise (1e-16, not 0) and cannot tell them apart. At x0
        # the determinant against the nearby ones too: equilibrating B(x0) alone would
        # scale a row that vanishes there (cos(th) at th = pi/2) back up to 1
        singular_everywhere = max(_equilibrated_rcond(B) for B in samples) < SINGULAR_RCOND
        defined = det_defined and _equilibrated_rcond(B_op) >= SINGULAR_RCOND
    if singular_everywhere and m == 1 and det_scale > 0:
        raise RelativeDegreeError(
            f"b(x) is at most {det_scale:.3g} near the operating point: the input's effect on "
            f"output {plant.output_names[0]!r} is too small to tell from zero in double precision "
            "(1/b overflows): rescale the model (units) so that b(x) is larger")
    if singular_everywhere:
        what = "b(x)" if m == 1 else "the decoupling matrix B(x)"
        raise RelativeDegreeError(
            f"{what} is singular for all x: the vector relative degree does not exist "
            "(the inputs do not reach the outputs independently"
            + ("" if m == 1 else f"; B(x0) = {_matrix_text(B_op)} has rank "
               f"{int(np.linalg.matrix_rank(_equilibrate(B_op), tol=SINGULAR_RCOND))} < {m}")
            + ")"
        )
    if not defined:
        what = "b(x0)" if m == 1 else "det B(x0)"
        warn_list.append(
            f"relative degree {list(lams)} holds generically but not at the operating point: "
            f"{what} = 0; later stages refuse a design there (choose another operating point)"
        )

    if m == 1:
        zero_set = _zero_set(b_nom, plant, "b(x)")
    else:
        det_prog = _det_program(b_nom, m)
        zero_set = _zero_set(det_prog, plant, "det B(x)")

    lin = _linearize(num, plant, "nominal")
    lin_true = _linearize(num, plant, "true")
    zd = _zero_dynamics(lin, plant.n, sum(lams))
    if zd.minimum_phase is False:
        warn_list.append(
            "zero dynamics are not minimum phase (transmission zeros "
            + ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" for z in zd.zeros)
            + "): input-output linearisation makes them unstable; IOL is unsuitable for this output"
        )

    # ---- normal coordinates and a_bar
    u0 = np.array([float(v) for v in plant.operating_input])
    _, dxi = num.at(xi_sx, x0, jacobian=True)
    # the whole y^(lambda) = a(x) + B(x) u0 (eq. 42), not a(x) alone
    ylam_sx = a_sx + ca.mtimes(ca.reshape(b_sx, m, m).T, ca.DM(u0)) if m else a_sx
    _, da = num.at(ylam_sx, x0, jacobian=True)
    for what, J in (("the output derivatives", dxi), ("y^(lambda) = a(x) + B(x) u0", da)):
        J = np.asarray(J, float)
        if not np.isfinite(J).all():
            i, k = (int(v) for v in np.argwhere(~np.isfinite(J))[0])
            raise AnalysisError(
                f"the Jacobian of {what} at the operating point is not finite (row {i + 1}, "
                f"d/d{plant.states[k]} = {J[i, k]}): a term is not differentiable there (such as "
                "sqrt(x) or x**(1/3) at 0); choose another operating point")
    G0 = lin.B
    if not defined and plant.n > sum(lams):
        # the internal coordinates (L_g eta = 0) are chosen against g(x0), which b(x0) = 0
        # leaves inside the span of the output derivatives: nothing to analyse there
        what = "b(x0)" if m == 1 else "det B(x0)"
        raise RelativeDegreeError(
            f"relative degree {list(lams)} holds generically but not at the operating point: "
            f"{what} = 0, so the normal coordinates and the zero dynamics do not exist there "
            "(choose another operating point)")
    T = _normal_coordinates(dxi, G0, lams)
    # numerically (SVD of the row- and column-equilibrated matrix, whose rank is T's,
    # at a tolerance relative to it, so the units do not matter): an exact rank is
    # cubic in SymPy
    if _equilibrated_rank(np.array(T.tolist(), dtype=float)) < plant.n:
        raise AnalysisError("the output derivatives are not independent at the operating point")
    a_full = _exact_matrix(da) * T.inv()
    computed = []
    for i, sl in enumerate(_slices(lams)):
        computed.append(np.array([float(a_full[i, k]) for k in range(sl.start, sl.stop)]))
    kl_choice, a_bar = _check_a_bar(known_linear, lams, computed)
    b0_choice, B0 = _check_b0(m, B_op, b0)
    if not np.isfinite(B0).all() or abs(np.linalg.det(B0)) <= 1e-12 * max(1.0, np.abs(B0).max()):
        warn_list.append("B0 is singular: the UDE-based controllers cannot be designed with it")

    d_prog, d_iol = _uncertainty(plant, lams, a_bar, B0, xi_true, a_true, b_true, a_nom, b_nom)
    d_nom, _ = _uncertainty(plant, lams, a_bar, B0, xi_nom, a_nom, b_nom, a_nom, b_nom)
    if zd.dimension:
        coords, dyn = _zero_dynamics_expressions(plant, T, lams, xi_nom, a_nom, b_nom, x0)
        from dataclasses import replace as _replace
        zd = _replace(zd, coordinates=coords, dynamics=dyn)

    warn_list.extend(_integrated_output_warnings(plant))
    for text in warn_list:
        warnings.warn(text, UdeDesignWarning, stacklevel=2)

    return Analysis(
        plant=plant,
        relative_degree=lams,
        lie=lie,
        xi=xi_nom,
        a=a_nom,
        b=b_nom,
        a_symbolic=a_sym,
        b_symbolic=b_sym,
        xi_true=xi_true,
        a_true=a_true,
        b_true=b_true,
        defined_at_operating_point=bool(defined),
        b_at_operating_point=tuple(tuple(float(v) for v in r) for r in B_op),
        b_zero_set=zero_set,
        zero_dynamics=zd,
        ude_form=UdeForm(
            known_linear=kl_choice,
            b0_choice=b0_choice,
            a_bar=tuple(tuple(float(v) for v in r) for r in a_bar),
            b0=tuple(tuple(float(v) for v in r) for r in B0),
            d=d_prog,
            d_iol=d_iol,
            d_nominal=d_nom,
        ),
        linearization=lin,
        linearization_true=lin_true,
        normal_coordinates=tuple(tuple(float(v) for v in T.row(i)) for i in range(T.rows)),
        warnings=tuple(warn_list),
        notes=tuple(notes),
    )


#: Largest written-out size of the zero dynamics that is simplified and printed.
ZERO_DYNAMICS_SIZE_LIMIT = 400


def _equilibrated_rank(M: np.ndarray) -> int:
    """The rank of ``M`` after scaling each row, then each column, to a largest entry of 1
    (a diagonal change of units on both sides keeps the rank)."""
    M = np.array(M, float)
    if not M.size or not np.all(np.isfinite(M)):
        return 0
    for axis in (1, 0):
        s = np.max(np.abs(M), axis=axis, keepdims=True)
        M = M / np.where(s > 0, s, 1.0)
    return int(np.linalg.matrix_rank(M))


#: Up to this many states the linear constraints of the zero dynamics are solved by
#: SymPy exactly; beyond, numerically (:func:`_solve_affine`).
_SYMBOLIC_SOLVE_N = 12
#: Beyond this many internal states the zero dynamics are not written out (their
#: eigenvalues still are): ``k`` dense expressions of ``n`` terms each.
_PRINT_K = 20
#: Up to this many internal states each printed ``eta'`` is simplified (SymPy's
#: ``simplify`` costs about 0.4 s an expression).
_SIMPLIFY_K = 8


def _affine_in(e, xs: set):
    """``({x: coefficient}, rest)`` when ``e`` is affine in the symbols ``xs``
    (coefficients free of them), else None. Structural, in one pass over the tree
    (it replaces ``n^2`` second derivatives per expression): an ``x`` itself, a sum of
    affine terms, or a product with one affine factor in ``xs``; anything else that
    involves ``xs`` is not affine (a product that cancels, ``x (1/x)``, is read as not:
    the zero dynamics are then printed with their constraints)."""
    if not (e.free_symbols & xs):
        return {}, e
    if e in xs:
        return {e: sp.Integer(1)}, sp.Integer(0)
    if e.is_Add:
        coeffs: dict = {}
        rest = sp.Integer(0)
        for t in e.args:
            r = _affine_in(t, xs)
            if r is None:
                return None
            for x, c in r[0].items():
                coeffs[x] = coeffs.get(x, sp.Integer(0)) + c
            rest += r[1]
        return coeffs, rest
    if e.is_Mul:
        dep = [f for f in e.args if f.free_symbols & xs]
        if len(dep) != 1:
            return None
        r = _affine_in(dep[0], xs)
        if r is None:
            return None
        other = sp.Mul(*[f for f in e.args if f is not dep[0]])
        return {x: other * c for x, c in r[0].items()}, other * r[1]
    return None


def _solve_affine(affine, xs) -> list:
    """``[{x: solution}]`` of ``sum_x c_x x + rest = 0`` (one entry of ``affine`` per
    equation, numeric coefficients), by LU in double; ``[]`` when the coefficients are
    not numbers or the system is singular. The solutions are affine in what ``rest``
    holds (the ``eta``); entries of the inverse below 1e-13 of its largest are 0."""
    n = len(xs)
    A = np.zeros((len(affine), n))
    try:
        for i, (coeffs, _rest) in enumerate(affine):
            for x, c in coeffs.items():
                A[i, xs.index(x)] = float(c)
    except (TypeError, ValueError):
        return []
    if A.shape[0] != n or not np.all(np.isfinite(A)):
        return []
    try:
        Ainv = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        return []
    if not np.all(np.isfinite(Ainv)) or np.linalg.cond(A) > 1e12:
        return []
    Ainv[np.abs(Ainv) <= 1e-13 * np.max(np.abs(Ainv))] = 0.0
    rest = [r for _c, r in affine]
    return [{x: sp.Add(*[sp.Float(-Ainv[i, j]) * rest[j] for j in range(n) if Ainv[i, j] != 0])
             for i, x in enumerate(xs)}]


def _zero_dynamics_expressions(plant, T, lams, xi_nom, a_nom, b_nom, x0):
    """``("eta1 = ...", ...)`` and ``("eta1' = ...", ...)`` (see :class:`ZeroDynamics`)."""
    n, m = plant.n, plant.m
    total = sum(lams)
    xs = list(plant.states)
    V = T[total:, :].tolist()         # rows of plain lists: indexing a SymPy Matrix is slow
    k = n - total
    etas = [sp.Symbol(f"eta{j + 1}", real=True) for j in range(k)]

    def row_of(j, vec):
        return sp.Add(*[V[j][i] * vec[i] for i in range(n) if V[j][i] != 0])
    eta_x = [row_of(j, xs) for j in range(k)]
    coords = tuple(f"eta{j + 1} = {expr_text(eta_x[j])}" for j in range(k))
    if k > _PRINT_K:
        return coords, (f"eta' = V (f(x) + g(x) u*(x)) on xi(x) = (y0, 0, ...): {k} internal "
                        f"states, more than {_PRINT_K} to print",)
    if xi_nom.inline_size() + a_nom.inline_size() + b_nom.inline_size() > ZERO_DYNAMICS_SIZE_LIMIT:
        return coords, ("eta' = V (f(x) + g(x) u*(x)) on xi(x) = (y0, 0, ...): too large to print",)
    xi = [sp.sympify(e) for e in xi_nom.inline()]
    a = [sp.sympify(e) for e in a_nom.inline()]
    b = sp.Matrix(m, m, [sp.sympify(e) for e in b_nom.inline()])
    x0d = dict(zip(xs, [sp.Float(float(v)) for v in x0]))
    target, start = [], 0
    for lam in lams:          # outputs held at their operating values, derivatives at 0
        target += [sp.Float(float(xi[start].xreplace(x0d)))] + [sp.Integer(0)] * (lam - 1)
        start += lam
    eqs = [xi[i] - target[i] for i in range(total)] + \
        [eta_x[j] - etas[j] for j in range(k)]
    affine = [_affine_in(e, set(xs)) for e in eqs]
    linear = all(c is not None for c in affine)
    if m > 1:
        ustar = b.adjugate() * sp.Matrix([-ai for ai in a]) / b.det()
    else:
        ustar = sp.Matrix([-a[0] / b[0, 0]])
    f, g, _ = plant.model("nominal")
    rhs = [f[i] + sum((g[i][j] * ustar[j] for j in range(m)), sp.Integer(0)) for i in range(n)]
    eta_dot = [row_of(j, rhs) for j in range(k)]
    if linear:
        sol = sp.solve(eqs, xs, dict=True) if n <= _SYMBOLIC_SOLVE_N else _solve_affine(affine, xs)
        if sol:
            out = []
            for j, e in enumerate(eta_dot):
                e = e.xreplace(sol[0])
                if k <= _SIMPLIFY_K and sp.count_ops(e) <= ZERO_DYNAMICS_SIZE_LIMIT:
                    e = sp.simplify(e)
                out.append(f"eta{j + 1}' = {expr_text(e)}")
            return coords, tuple(out)
    cons = ", ".join(f"{expr_text(xi[i])} = {expr_text(target[i])}" for i in range(total))
    return coords, tuple(f"eta{j + 1}' = {expr_text(e)}  with  {cons}" for j, e in enumerate(eta_dot))


def _integrated_output_warnings(plant: Plant) -> list:
    """A warning per state that only integrates the outputs (an output named like the
    wrong state: ``outputs = ["w"]`` for ``th' = w`` where ``th`` was meant).

    The rule: an output is a bare state, and another state ``x_j``, not an output, has
    dynamics that are a function of the bare-state outputs alone (no other state, no
    input, ``x_j`` itself not among them), not zero. Then ``x_j`` is the integral of the
    outputs: no controller of these outputs acts on it, and it drifts (a zero-dynamics
    eigenvalue at 0). Speed control of a plant that also models its angle is such a
    case on purpose; the warning then says what to drop.
    """
    bare = {c: name for c, name in zip(plant.outputs, plant.output_names) if c in set(plant.states)}
    if not bare or plant.n == plant.m:
        return []
    outs = set(plant.outputs)
    inputs = set(plant.inputs)
    f, g, _ = plant.model("symbolic")
    out = []
    for x, fx, row in zip(plant.states, f, g):
        if x in outs or fx == 0 or any(e != 0 for e in row):
            continue
        used = (fx.free_symbols & set(plant.states)) | (fx.free_symbols & inputs)
        if used and used <= set(bare) and x not in used:
            names = ", ".join(repr(bare[c]) for c in sorted(used, key=str))
            out.append(
                f"state {x.name!r} only integrates the output {names} ({x.name}' = "
                f"{expr_text(fx)}): no controller of this output regulates {x.name}, which "
                f"drifts; if {x.name!r} was meant, write outputs = [\"{x.name}\"] (or drop the "
                f"state {x.name!r} for control of {names} alone)")
    return out


def _fmt_point(names, values) -> str:
    return "{" + ", ".join(f"{k} = {v:.6g}" for k, v in zip(names, values)) + "}"


#: A given operating point within this relative distance of the exact equilibrium is refined.
REFINE_TOL = 1e-3


def _equilibrium_operating_point(plant: Plant, notes: list) -> Plant:
    """``plant`` with ``(x0, u0)`` an equilibrium of the nominal model, or AnalysisError.

    See the module docstring: exact equilibria pass, rounded ones are refined
    (noted), others are refused naming the equilibrium with the same outputs.
    """
    fns = PlantFunctions(plant, "nominal")
    xs = [s.name for s in plant.states]
    us = [s.name for s in plant.inputs]
    x0 = np.array([float(v) for v in plant.operating_point])
    u0 = np.array([float(v) for v in plant.operating_input])
    F, _, _, y0, size = fns.evaluate(x0, u0)
    if not (np.all(np.isfinite(F)) and np.all(np.isfinite(y0))):
        others = [fns.evaluate(x0 + dx, u0 + 0.5) for dx in (0.37, -1.3)]
        if all(not (np.all(np.isfinite(o[0])) and np.all(np.isfinite(o[3]))) for o in others):
            bad = [xs[i] for i in np.flatnonzero(~np.isfinite(F))] or ["the outputs"]
            vals = np.concatenate([np.ravel(F), np.ravel(y0)])
            if np.isnan(vals).any() and not np.isinf(vals).any():
                # NaN everywhere is a domain error (asin(c) with c = 2), not an overflow
                raise AnalysisError(
                    f"the nominal dynamics ({', '.join(f'd{b}/dt' for b in bad)}) are NaN at the "
                    "operating point and at the other points tried: a term is outside its real "
                    "domain there (a domain error such as asin(x + 3) or sqrt(x - 5), not an "
                    "overflow); check the model and its parameter values")
            raise AnalysisError(
                f"the nominal dynamics ({', '.join(f'd{b}/dt' for b in bad)}) are not finite at the "
                f"operating point nor elsewhere: a constant overflows (such as 2.0**10000 or "
                "exp(1000)); rescale the model")
        raise AnalysisError(
            f"the nominal dynamics cannot be evaluated at the operating point {_fmt_point(xs, x0)}, "
            f"{_fmt_point(us, u0)} (a division by zero or a domain error): choose another operating point")
    floor = 1e-300 + 1e-12 * max(1.0, float(np.max(size, initial=0.0)))
    rel = np.abs(F) / np.maximum(size, floor)
    if not rel.size or float(rel.max()) <= EQUILIBRIUM_TOL:
        return plant
    eq = output_equilibrium(fns, y0, x0, u0)
    residuals = ", ".join(f"d{xs[i]}/dt = {F[i]:.4g}" for i in np.flatnonzero(rel > EQUILIBRIUM_TOL))
    here = f"operating_point {_fmt_point(xs, x0)} with operating_input {_fmt_point(us, u0)}"
    if not eq.found:
        raise AnalysisError(
            f"{here} is not an equilibrium of the nominal model ({residuals}) and no equilibrium with the "
            f"same outputs was found near it: give an operating point with F(x0, u0) = 0")
    xe, ue = np.array(eq.x), np.array(eq.u)

    def moved(z0, ze):
        tiny = 1e-9 * max(1.0, float(np.max(np.abs(ze), initial=0.0)))
        d = np.abs(ze - z0)
        return (d > REFINE_TOL * np.maximum(np.abs(z0), np.abs(ze))) & (d > tiny)

    still = ~moved(x0, xe) & (np.abs(xe - x0) <= 1e-9 * max(1.0, float(np.max(np.abs(xe)))))
    xe = np.where(still, x0, xe)          # keep the given entries the solve did not need to move
    if np.any(moved(x0, xe)) or np.any(moved(u0, ue)):
        moved_u, moved_x = bool(np.any(moved(u0, ue))), bool(np.any(moved(x0, xe)))
        if moved_u and not moved_x:
            hint = (f"{_fmt_point(us, ue)} holds it: set operating_input to that, or leave "
                    "operating_input out to have it computed")
        else:
            hint = (f"the equilibrium with the same outputs is operating_point {_fmt_point(xs, xe)}, "
                    f"operating_input {_fmt_point(us, ue)}")
        raise AnalysisError(f"{here} is not an equilibrium of the nominal model ({residuals}); {hint}")
    notes.append(f"operating point refined to the exact equilibrium {_fmt_point(xs, xe)}, "
                 f"{_fmt_point(us, ue)} (given {_fmt_point(xs, x0)}, {_fmt_point(us, u0)})")
    from dataclasses import replace
    return replace(plant, operating_point=tuple(sp.Float(v) for v in xe),
                   operating_input=tuple(sp.Float(v) for v in ue))


def _substituted(program: Program, values: dict, prefix: str) -> Program:
    """``program`` with ``values`` substituted and, when anything changed, renamed."""
    used = program.free_symbols()
    values = {k: v for k, v in values.items() if k in used}
    if not values:
        return program
    rename = {w: sp.Symbol(f"{prefix}{k + 1}", real=True)
              for k, (w, _) in enumerate(program.assignments)}
    return program.xreplace({**values, **rename})


def _slices(lams) -> list[slice]:
    out, start = [], 0
    for lam in lams:
        out.append(slice(start, start + lam))
        start += lam
    return out


def _det_program(b_prog: Program, m: int) -> Program:
    M = sp.Matrix(m, m, list(b_prog.results))
    return b_prog.with_results([M.det(method="berkowitz")])


def _uncertainty(plant, lams, a_bar, B0, xi_true, a_true, b_true, a_nom, b_nom):
    """``d`` of eq. 20/47 and the ``iol_ude`` uncertainty of eq. 9, as programs."""
    m = plant.m
    u = plant.inputs
    true_all = xi_true.concat(a_true).concat(b_true)
    nx = len(xi_true)
    xi_t = list(true_all.results[:nx])
    a_t = list(true_all.results[nx:nx + m])
    b_t = list(true_all.results[nx + m:])
    d = []
    for i, sl in enumerate(_slices(lams)):
        lin = sum((sp.Float(float(c)) * xi_t[k] for c, k in zip(a_bar[i], range(sl.start, sl.stop))
                   if c != 0), sp.Integer(0))
        bu = sum(((b_t[i * m + j] - sp.Float(float(B0[i, j]))) * u[j] for j in range(m)), sp.Integer(0))
        d.append(a_t[i] - lin + bu)
    d_prog = true_all.with_results(d)
    both = true_all.concat(a_nom).concat(b_nom)
    a_n = list(a_nom.results)
    b_n = list(b_nom.results)
    d_iol = [a_t[i] - a_n[i] + sum(((b_t[i * m + j] - b_n[i * m + j]) * u[j] for j in range(m)),
                                   sp.Integer(0)) for i in range(m)]
    return d_prog, both.with_results(d_iol)
