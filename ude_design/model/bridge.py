"""The one SymPy -> CasADi bridge.

Every CasADi graph in ude-design (numeric evaluation and Jacobians in the
analysis, the discrete controller step that becomes C) is built here from SymPy
expressions or :class:`~ude_design.model.program.Program` objects.

Translation rules
-----------------
* Numbers become double constants (``Rational`` and high-precision ``Float`` are
  rounded once, to the nearest double).
* ``Add`` and ``Mul`` are folded left to right in SymPy's canonical argument
  order (deterministic: SymPy sorts arguments by structure, not by hash).
* ``x**n`` with integer ``n`` becomes CasADi's integer power (``sq`` for 2), ``x**(1/2)``
  ``sqrt``, ``x**-1`` a division; other powers ``pow``.
* ``sin cos tan asin acos atan atan2 sinh cosh tanh exp log sqrt`` map to the
  CasADi functions of the same name, ``Abs`` to ``fabs``, ``sign`` to ``sign``,
  ``Min``/``Max`` to ``fmin``/``fmax``, ``Heaviside(x)`` to ``x > 0``.
* Shared subexpressions are translated once (memoised by expression), and a
  program's assignments become shared nodes.

Anything else is a :class:`~ude_design.errors.CodegenError` naming the construct.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import casadi as ca
import sympy as sp

from ..errors import CodegenError
from .program import Program

__all__ = ["to_casadi", "program_function", "SX"]

SX = ca.SX

_UNARY = {
    sp.sin: ca.sin, sp.cos: ca.cos, sp.tan: ca.tan,
    sp.asin: ca.asin, sp.acos: ca.acos, sp.atan: ca.atan,
    sp.sinh: ca.sinh, sp.cosh: ca.cosh, sp.tanh: ca.tanh,
    sp.exp: ca.exp, sp.log: ca.log, sp.Abs: ca.fabs, sp.sign: ca.sign,
}


class _Translator:
    def __init__(self, symbols: Mapping[sp.Symbol, ca.SX]):
        self.memo: dict = dict(symbols)

    def __call__(self, expr) -> ca.SX:
        expr = sp.sympify(expr)
        hit = self.memo.get(expr)
        if hit is not None:
            return hit
        out = self._translate(expr)
        self.memo[expr] = out
        return out

    def _translate(self, e) -> ca.SX:
        if e.is_Symbol:
            raise CodegenError(f"symbol {e.name!r} has no value in this graph")
        if e.is_Number or e.is_NumberSymbol:
            value = float(e)
            return ca.SX(value)
        if e.is_Add:
            args = [self(a) for a in e.args]
            out = args[0]
            for a in args[1:]:
                out = out + a
            return out
        if e.is_Mul:
            coeff, rest = e.as_coeff_Mul()
            if coeff == -1:
                return -self(rest)
            args = [self(a) for a in e.args]
            out = args[0]
            for a in args[1:]:
                out = out * a
            return out
        if e.is_Pow:
            base, exponent = e.args
            b = self(base)
            if exponent.is_Integer:
                n = int(exponent)
                if n == -1:
                    return 1 / b
                if n < 0:
                    return 1 / (b ** (-n))
                return b ** n
            if exponent == sp.Rational(1, 2):
                return ca.sqrt(b)
            if exponent == sp.Rational(-1, 2):
                return 1 / ca.sqrt(b)
            if exponent.is_Number:
                return ca.constpow(b, float(exponent))
            return b ** self(exponent)
        func = type(e)
        if func in _UNARY:
            return _UNARY[func](self(e.args[0]))
        if func is sp.atan2:
            return ca.atan2(self(e.args[0]), self(e.args[1]))
        if func is sp.Min or func is sp.Max:
            op = ca.fmin if func is sp.Min else ca.fmax
            args = [self(a) for a in e.args]
            out = args[0]
            for a in args[1:]:
                out = op(out, a)
            return out
        if func is sp.Heaviside:
            return self(e.args[0]) > 0
        raise CodegenError(f"cannot translate {func.__name__} in {sp.sstr(e)} to CasADi")


def to_casadi(exprs, symbols: Mapping[sp.Symbol, ca.SX], *, program: Program | None = None) -> list:
    """Translate expressions (or a program's results) into CasADi SX.

    Parameters
    ----------
    exprs : iterable of sympy.Expr or None
        Expressions to translate; when None, ``program.results``.
    symbols : mapping of sympy.Symbol to casadi.SX
        Values of the free symbols.
    program : Program, optional
        Assignments that ``exprs`` may use; each becomes a shared node.

    Returns
    -------
    list of casadi.SX
    """
    tr = _Translator(symbols)
    if program is not None:
        for w, e in program.assignments:
            tr.memo[w] = tr(e)
        if exprs is None:
            exprs = program.results
    return [tr(e) for e in exprs]


def program_function(name: str, program: Program, inputs: Sequence[Sequence[sp.Symbol]],
                     input_names: Sequence[str] | None = None,
                     output_name: str = "out") -> ca.Function:
    """A CasADi ``Function`` evaluating a program's results.

    Parameters
    ----------
    name : str
        Function name.
    program : Program
        What to evaluate.
    inputs : sequence of sequences of sympy.Symbol
        Input vectors, in order; every free symbol of the program must be in one.
    input_names : sequence of str, optional
        Names of the input vectors.
    output_name : str
        Name of the single (column vector) output.
    """
    sx_inputs = []
    symbols: dict = {}
    for k, group in enumerate(inputs):
        v = ca.SX.sym(f"i{k}", len(group))
        sx_inputs.append(v)
        for j, s in enumerate(group):
            symbols[s] = v[j]
    free = program.free_symbols() - set(symbols)
    if free:
        names = ", ".join(sorted(s.name for s in free))
        raise CodegenError(f"{name}: no value for symbol(s) {names}")
    outs = to_casadi(None, symbols, program=program)
    out = ca.vertcat(*outs) if outs else ca.SX(0, 1)
    names = list(input_names) if input_names else [f"i{k}" for k in range(len(inputs))]
    return ca.Function(name, sx_inputs, [out], names, [output_name])
