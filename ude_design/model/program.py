"""Straight-line programs of SymPy expressions, and Lie derivatives on them.

Lie derivatives of realistic plants grow quickly when written out as trees
(``L_f^8`` of the chain plant in ``benchmarks/lie_chain.py`` has millions of
operations when expanded), yet they share most of their subexpressions. A
:class:`Program` keeps them as a sequence of small assignments ``w_k = e_k``
followed by result expressions, so that size grows with the number of distinct
subexpressions, not with the tree.

A :class:`Tape` builds programs: every intermediate expression is *interned*
(equal expressions get the same symbol), and :meth:`Tape.tangent` computes
directional derivatives assignment by assignment with the chain rule,
memoised per direction. The Lie derivative ``L_v h = (dh/dx) v`` (plus ``dh/dt``
when ``v`` has a time component) is such a directional derivative.

Conventions: derivatives of ``sign`` (a Dirac delta) are taken as 0, i.e. the
Lie derivatives hold almost everywhere for plants with ``Abs``/``sign``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import sympy as sp

__all__ = ["Program", "Tape", "TapeLimit", "display_expr", "expr_text"]

#: Programs whose inlined results have at most this many operations are shown
#: written out; bigger ones in the common-subexpression form ``w1 = ...; result``.
INLINE_LIMIT = 250


def expr_text(expr: sp.Expr, *, ordered: bool = True) -> str:
    """Short, readable text of an expression (floats without trailing zeros).

    ``ordered=False`` keeps SymPy's canonical argument order instead of sorting
    terms for display (much faster on large programs).
    """
    if ordered:
        return sp.sstr(expr, full_prec=False)
    return sp.sstr(expr, full_prec=False, order="none")


def _drop_dirac(expr: sp.Expr) -> sp.Expr:
    if expr.has(sp.DiracDelta):
        expr = expr.replace(lambda e: isinstance(e, sp.DiracDelta), lambda e: sp.Integer(0))
    return expr


def _sym_key(s: sp.Symbol):
    name = s.name
    # natural order: w2 before w10
    head = name.rstrip("0123456789")
    tail = name[len(head):]
    return (head, int(tail) if tail else -1, name)


@dataclass(frozen=True)
class Program:
    """``assignments`` (``w_k = e_k``, in order) followed by ``results``.

    Attributes
    ----------
    assignments : tuple of (sympy.Symbol, sympy.Expr)
        Each expression may use the program's inputs and earlier ``w``.
    results : tuple of sympy.Expr
        Expressions of the inputs and the ``w``.
    """

    assignments: tuple = ()
    results: tuple = ()

    # ----------------------------------------------------------------- basics
    @staticmethod
    def of(exprs: Iterable[sp.Expr]) -> "Program":
        """A program without assignments."""
        return Program((), tuple(sp.sympify(e) for e in exprs))

    def __len__(self) -> int:
        return len(self.results)

    @property
    def defined(self) -> dict:
        """``{w: expression}`` of the assignments."""
        return dict(self.assignments)

    def free_symbols(self) -> set:
        """Input symbols of the program (not the assigned ``w``)."""
        assigned = {w for w, _ in self.assignments}
        out: set = set()
        for _, e in self.assignments:
            out |= e.free_symbols
        for e in self.results:
            out |= e.free_symbols
        return out - assigned

    def select(self, indices: Sequence[int]) -> "Program":
        """A program with only the results at ``indices`` (pruned)."""
        return Program(self.assignments, tuple(self.results[i] for i in indices)).pruned()

    def pruned(self) -> "Program":
        """Drop assignments no result depends on."""
        needed: set = set()
        for e in self.results:
            needed |= e.free_symbols
        keep = []
        for w, e in reversed(self.assignments):
            if w in needed:
                keep.append((w, e))
                needed |= e.free_symbols
        return Program(tuple(reversed(keep)), self.results)

    def xreplace(self, mapping: Mapping) -> "Program":
        """Substitute symbols (e.g. parameter values) everywhere."""
        if not mapping:
            return self
        return Program(
            tuple((w.xreplace(mapping), e.xreplace(mapping)) for w, e in self.assignments),
            tuple(e.xreplace(mapping) for e in self.results),
        )

    def concat(self, other: "Program") -> "Program":
        """Results of both programs (assignments merged, symbols must not clash)."""
        mine = dict(self.assignments)
        extra = tuple((w, e) for w, e in other.assignments if w not in mine)
        return Program(self.assignments + extra, self.results + other.results)

    def relabel(self, prefix: str) -> "Program":
        """The same program with its assigned symbols renamed ``prefix1, prefix2, ...``."""
        mapping = {w: sp.Symbol(f"{prefix}{k + 1}", real=True)
                   for k, (w, _) in enumerate(self.assignments)}
        return self.xreplace(mapping) if mapping else self

    def with_results(self, results: Iterable[sp.Expr]) -> "Program":
        """The same assignments with other results (pruned)."""
        return Program(self.assignments, tuple(results)).pruned()

    # ----------------------------------------------------------------- inline
    def inline_size(self) -> int:
        """Operation count of the results written out as trees (no expansion)."""
        cost: dict = {}
        for w, e in self.assignments:
            cost[w] = _tree_ops(e, cost)
        return sum(_tree_ops(e, cost) for e in self.results)

    def inline(self) -> tuple:
        """The results with every assignment substituted (trees; may be large)."""
        values: dict = {}
        for w, e in self.assignments:
            values[w] = e.xreplace(values) if values else e
        return tuple(e.xreplace(values) if values else e for e in self.results)

    # ---------------------------------------------------------------- display
    def texts(self, *, inline_limit: int = INLINE_LIMIT, cache: dict | None = None) -> list[str]:
        """One readable string per result.

        Small results are written out; large ones as ``w1 = ...; w2 = ...; result``
        with only the assignments each result needs. ``cache`` (a dict) may be
        shared between calls on programs with the same assignments.
        """
        cost: dict = {}
        for w, e in self.assignments:
            cost[w] = _tree_ops(e, cost)
        printed: dict = {} if cache is None else cache
        out = []
        for i, result in enumerate(self.results):
            if _tree_ops(result, cost) <= inline_limit:
                out.append(expr_text(display_expr(self.select([i]).inline()[0])))
                continue
            sub = self.select([i])
            parts = []
            for w, e in sub.assignments:
                text = printed.get((w, e))
                if text is None:
                    text = printed[(w, e)] = f"{w} = {expr_text(e, ordered=False)}"
                parts.append(text)
            parts.append(expr_text(result, ordered=False))
            out.append("; ".join(parts))
        return out


def display_expr(expr: sp.Expr) -> sp.Expr:
    """A tidier form for display: expanded when that keeps it small."""
    if sp.count_ops(expr) > 120:
        return expr
    expanded = sp.expand(expr)
    return expanded if sp.count_ops(expanded) <= sp.count_ops(expr) * 2 else expr


def _tree_ops(expr: sp.Expr, cost: Mapping) -> int:
    if expr.is_Symbol:
        return cost.get(expr, 0)
    if expr.is_Atom:
        return 0
    return max(len(expr.args) - 1, 1) + sum(_tree_ops(a, cost) for a in expr.args)


class TapeLimit(Exception):
    """A :class:`Tape` reached its ``limit`` of assignments (the caller says why in
    its own words; see ``ude_design.model.analysis``)."""

    def __init__(self, limit: int):
        super().__init__(f"the tape reached its limit of {limit} assignments")
        self.limit = limit


class Tape:
    """Builder of programs with interned subexpressions and memoised derivatives.

    Parameters
    ----------
    prefix : str
        Names of the assigned symbols (``w1``, ``w2``, ...); choose one that no
        plant symbol uses.
    limit : int, optional
        Raise :class:`TapeLimit` instead of making assignment ``limit + 1`` (None:
        no limit). The attribute may be changed later.
    """

    def __init__(self, prefix: str = "w", limit: int | None = None):
        self.prefix = prefix
        self.limit = limit
        #: (output, derivative) being taken, set by the analysis for its messages
        self.position: tuple[int, int] = (0, 0)
        self._defs: dict = {}
        self._lookup: dict = {}
        self._tangents: dict = {}

    def __len__(self) -> int:
        return len(self._defs)

    # ---------------------------------------------------------------- interning
    def intern(self, expr: sp.Expr) -> sp.Expr:
        """The symbol standing for ``expr`` (atoms are returned as they are)."""
        expr = sp.sympify(expr)
        if expr.is_Atom:
            return expr
        sym = self._lookup.get(expr)
        if sym is None:
            if self.limit is not None and len(self._defs) >= self.limit:
                raise TapeLimit(self.limit)
            sym = sp.Symbol(f"{self.prefix}{len(self._defs) + 1}", real=True)
            self._defs[sym] = expr
            self._lookup[expr] = sym
        return sym

    def definition(self, sym: sp.Symbol) -> sp.Expr | None:
        """The expression a tape symbol stands for (None for other symbols)."""
        return self._defs.get(sym)

    def program(self, results: Iterable[sp.Expr]) -> Program:
        """The (pruned) program computing ``results``."""
        return Program(tuple(self._defs.items()), tuple(results)).pruned()

    # -------------------------------------------------------------- derivatives
    def tangent(self, expr: sp.Expr, direction: Mapping, key) -> sp.Expr:
        """Directional derivative of ``expr`` along ``direction`` (chain rule).

        Parameters
        ----------
        expr : sympy.Expr
            An expression of base symbols and tape symbols.
        direction : mapping
            ``{base symbol: its rate}``; base symbols not listed have rate 0.
        key : hashable
            Identifies ``direction`` for memoisation (e.g. ``"f"``, ``("g", 0)``).
        """
        expr = sp.sympify(expr)
        if expr.is_Symbol:
            return self._symbol_tangent(expr, direction, key)
        if expr.is_Atom:
            return sp.Integer(0)
        memo = (expr, key)
        done = self._tangents.get(memo)
        if done is None:
            done = self._tangents[memo] = self._node_tangent(expr, direction, key)
        return done

    def _node_tangent(self, expr, direction, key):
        args = expr.args
        if expr.is_Add:
            return self.intern(sp.Add(*(self.tangent(a, direction, key) for a in args)))
        if expr.is_Mul:
            terms = []
            for i, a in enumerate(args):
                da = self.tangent(a, direction, key)
                if da != 0:
                    rest = sp.Mul(*args[:i], *args[i + 1:])
                    terms.append(self.intern(self.intern(rest) * da))
            return self.intern(sp.Add(*terms))
        if expr.is_Pow and args[1].is_Number:
            base, exponent = args
            db = self.tangent(base, direction, key)
            if db == 0:
                return sp.Integer(0)
            return self.intern(exponent * self.intern(base ** (exponent - 1)) * db)
        if isinstance(expr, sp.Function) and len(args) == 1:
            da = self.tangent(args[0], direction, key)
            if da == 0:
                return sp.Integer(0)
            outer = _drop_dirac(expr.fdiff(1))
            if outer == 0:
                return sp.Integer(0)
            return self.intern(self.intern(outer) * da)
        # general node: chain rule over its free symbols
        total = sp.Integer(0)
        for s in sorted(expr.free_symbols, key=_sym_key):
            ds = self._symbol_tangent(s, direction, key)
            if ds == 0:
                continue
            partial = _drop_dirac(sp.diff(expr, s))
            if partial != 0:
                total += self.intern(self.intern(partial) * ds)
        return self.intern(total)

    def _symbol_tangent(self, s: sp.Symbol, direction: Mapping, key) -> sp.Expr:
        if s in direction:
            return direction[s]
        definition = self._defs.get(s)
        if definition is None:
            return sp.Integer(0)
        memo = (s, key)
        if memo not in self._tangents:
            self._tangents[memo] = self.tangent(definition, direction, key)
        return self._tangents[memo]
