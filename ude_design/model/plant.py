"""The plant model: states, inputs, outputs, parameters and control-affine dynamics.

A plant is written as ``x' = F(x, u, theta, t)``, ``y = c(x, theta)``. The toolkit
splits the dynamics into ``f(x) + g(x) u`` (eq. 1; MIMO eq. 40) and refuses
dynamics that are not affine in the inputs, naming the offending term.

Two parameter sets come with a plant:

* **nominal**: the designer's model, numbers only; used for every design step.
* **true**: the real plant, numbers or expressions of the time ``t`` (as in
  eq. 55); used in simulation and in the lumped uncertainty ``d``. Each true
  value defaults to the nominal one.

Explicit uses of ``t`` in the dynamics belong to the real plant: the designer's
model sees them frozen at ``t = 0``.

A :class:`Plant` is immutable and validated when it is made: unknown symbols,
duplicate names, shape mismatches and non-numeric nominal values are
:class:`~ude_design.errors.PlantError` with a message that says which.
"""

from __future__ import annotations

import keyword
import math
import numbers
import re
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Mapping, Sequence

import sympy as sp

from ..errors import NotAffineError, PlantError
from ..inert import check_label

__all__ = ["Plant", "make_plant", "TIME", "TIME_UNITS", "SECONDS_PER_UNIT", "RESERVED_NAMES", "NAME_PATTERN", "NAME_MAX_LENGTH",
           "SYMBOL_MAX_LENGTH", "C_RESERVED_NAMES", "check_plant_name", "to_number_expr"]

#: The time symbol ``t`` shared by every plant.
TIME = sp.Symbol("t", real=True)
#: The units ``t`` may be written in (``[plant].time_unit``).
TIME_UNITS = ("s", "ms", "us", "min", "h")
#: Seconds in one of each :data:`TIME_UNITS`: what the board's clock (cycles per second)
#: and a CPU load need; every other number stays in the plant's own unit.
SECONDS_PER_UNIT = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "min": 60.0, "h": 3600.0}

#: A plant name becomes a C prefix and a folder name (matched whole: ``fullmatch``).
NAME_PATTERN = re.compile(r"[a-z][a-z0-9_]*")

_SYMBOL_PATTERN = re.compile(r"[A-Za-z][A-Za-z0-9_]*")

#: Longest plant name. C99 (5.2.4.1) guarantees 31 significant initial characters in
#: an external identifier and 63 in a macro name or an internal identifier. The
#: library's external identifiers are its functions ``<name>_init``, ``_output``,
#: ``_update``, ``_step``, ``<name>_init_bumpless`` and the reference generator's
#: ``<name>_ref_init``, ``_ref_step``: the longest, ``_init_bumpless``, is the name and
#: 14 characters, 31 with 17. Its longest macro with a fixed suffix,
#: ``<NAME>_REFGEN_NSETPOINT``, is the name and 17 characters (34), and
#: ``<NAME>_REF_<OUTPUT>`` at most 17 + 5 + 32 = 54: both within the 63 of macro names.
NAME_MAX_LENGTH = 17

#: Longest state, input, parameter or output name. Output names become macros
#: ``<NAME>_REF_<OUTPUT>``: 17 + 5 + 32 = 54 characters, within C99's 63 for macro names.
SYMBOL_MAX_LENGTH = 32

#: Names a plant symbol may not take: the time, the constant ``pi``, SymPy's special
#: values and the functions of the expression language. ``I`` and ``E`` are ordinary
#: names (an inertia, a modulus): in plant expressions the imaginary unit does not
#: exist and Euler's number is written ``exp(1)``.
RESERVED_NAMES = frozenset(
    {"t", "pi", "oo", "zoo", "nan", "inf"}
    | {"sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh",
       "exp", "log", "sqrt", "Abs", "abs", "sign", "Min", "Max"}
)

_C_KEYWORDS = frozenset(
    # C89/C99
    "auto break case char const continue default do double else enum extern float for goto "
    "if inline int long register restrict return short signed sizeof static struct switch "
    "typedef union unsigned void volatile while "
    # C23 (and the C11 macros of stdbool.h, stdalign.h, ...)
    "alignas alignof bool constexpr false nullptr static_assert thread_local true typeof "
    "typeof_unqual noreturn complex imaginary".split())

_C_HEADERS = frozenset(
    # the standard headers of C89 to C23: a folder holding <name>.h passed with -I
    # would hide the system header of that name (math.h, stddef.h are included by the
    # library itself)
    "assert complex ctype errno fenv float inttypes iso646 limits locale math setjmp signal "
    "stdalign stdarg stdatomic stdbit stdbool stdckdint stddef stdint stdio stdlib stdnoreturn "
    "string tgmath threads time uchar wchar wctype "
    # headers the C libraries include from the top of their include path: glibc
    # (features.h from math.h), newlib (newlib.h, ieeefp.h, reent.h), common POSIX ones
    "features newlib ieeefp reent alloca endian malloc memory unistd fcntl errno sched "
    "pthread".split())

#: Plant names refused because the C would break: C keywords, the names of standard
#: (and C-library) headers, and names of files the library folder already holds.
C_RESERVED_NAMES = _C_KEYWORDS | _C_HEADERS | frozenset({"example_main", "manifest"})


def check_plant_name(name) -> str:
    """Check that ``name`` can be a plant name (the C prefix and file names).

    Parameters
    ----------
    name : str
        The plant name.

    Returns
    -------
    str
        ``name``, unchanged.

    Raises
    ------
    PlantError
        When ``name`` is not a string matching ``[a-z][a-z0-9_]*`` entirely (a trailing
        newline included), is longer than :data:`NAME_MAX_LENGTH`, ends in ``_`` or
        holds ``__`` (reserved identifiers in C++ and awkward macros), ends in ``_ref``
        or ``_refgen`` (the names of another plant's setpoint filter), or is in
        :data:`C_RESERVED_NAMES`.
    """
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise PlantError(
            f"plant name {name!r} is not valid: use [a-z][a-z0-9_]* "
            "(it becomes the C prefix)"
        )
    if len(name) > NAME_MAX_LENGTH:
        shown = repr(name) if len(name) <= 24 else repr(name[:24]) + "..."
        raise PlantError(
            f"plant name {shown} is {len(name)} characters long; at most {NAME_MAX_LENGTH}, so "
            "that the library's C functions (<name>_init_bumpless, ...) keep within the 31 significant "
            "characters C99 guarantees for external identifiers")
    if "__" in name or name.endswith("_"):
        raise PlantError(f"plant name {name!r} is not valid: no '__' and no trailing '_' "
                         "(the C prefix gets '_' appended)")
    for suffix in ("_ref", "_refgen"):
        if name.endswith(suffix) and len(name) > len(suffix):
            other = name[: -len(suffix)]
            raise PlantError(
                f"plant name {name!r} ends in {suffix!r}: its C names would be those of the "
                f"setpoint filter of a plant {other!r} ({name}.h, {name}_init, "
                f"{name.upper()}_H, ...), and the two libraries could not be linked "
                "into one program; choose another name")
    if name in C_RESERVED_NAMES:
        why = ("a C keyword" if name in _C_KEYWORDS else
               f"the name of a C header ({name}.h would hide the system's <{name}.h>)"
               if name in _C_HEADERS else "the name of a file the library folder holds")
        raise PlantError(f"plant name {name!r} is {why}; choose another name")
    return name


def _symbol(name: str, role: str) -> sp.Symbol:
    if isinstance(name, str) and not name.isascii():
        bad = next(ch for ch in name if not ch.isascii())
        raise PlantError(f"{role} name {name!r} holds the non-ASCII character {bad!r} "
                         f"(U+{ord(bad):04X}); names are ASCII letters, digits and '_'")
    if not isinstance(name, str) or not _SYMBOL_PATTERN.fullmatch(name):
        raise PlantError(
            f"{role} name {name!r} is not valid: use a letter followed by letters, digits or '_'"
        )
    if len(name) > SYMBOL_MAX_LENGTH:
        raise PlantError(f"{role} name {name[:24]!r}... is {len(name)} characters long; at most "
                         f"{SYMBOL_MAX_LENGTH}")
    if name in RESERVED_NAMES or keyword.iskeyword(name):
        raise PlantError(f"{role} name {name!r} is reserved; choose another name")
    return sp.Symbol(name, real=True)


def _names(items: Iterable, role: str) -> tuple[sp.Symbol, ...]:
    out = []
    for item in items:
        name = item.name if isinstance(item, sp.Symbol) else item
        out.append(_symbol(name, role))
    return tuple(out)


def to_number_expr(value, what: str) -> sp.Float:
    """A finite real number as a SymPy ``Float`` (53 bits, exact copy).

    Parameters
    ----------
    value : int, float, numpy or SymPy real number
        The number.
    what : str
        What the number is (``"nominal value of 'a'"``), for messages.

    Returns
    -------
    sympy.Float

    Raises
    ------
    PlantError
        For anything but a real number (booleans and complex numbers included), and
        for numbers that are not finite or beyond the range of a 64-bit float.
    """
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, sp.Number)) \
            or (isinstance(value, sp.Number) and not value.is_real):
        raise PlantError(f"{what} must be a number, got {value!r}")
    try:
        number = float(value)
    except (OverflowError, TypeError, ValueError):
        raise PlantError(f"{what} must be a finite number, got {value!r}") from None
    if not math.isfinite(number):
        raise PlantError(f"{what} must be finite, got {value!r}")
    return sp.Float(number)


def _as_expr(value, what: str, parse) -> sp.Expr:
    if isinstance(value, str):
        return parse(value, what)
    if isinstance(value, bool):
        raise PlantError(f"{what} must be an expression or a number, got {value!r}")
    if isinstance(value, (int, float)):
        return to_number_expr(value, what)
    if isinstance(value, sp.Basic):
        return sp.sympify(value)
    raise PlantError(f"{what} must be an expression or a number, got {value!r}")


def _realify(expr: sp.Expr, by_name: Mapping[str, sp.Symbol]) -> sp.Expr:
    """Replace user symbols by the plant's real symbols of the same name."""
    repl = {s: by_name[s.name] for s in expr.free_symbols if s.name in by_name and s != by_name[s.name]}
    return expr.xreplace(repl) if repl else expr


@dataclass(frozen=True)
class Plant:
    """A control-affine plant ``x' = f(x) + g(x) u``, ``y = c(x)`` (eqs. 1-2, 40-41).

    Make one with :func:`make_plant` (or from a plant file with
    :func:`ude_design.model.plantfile.load_plant`); the constructor expects the
    already-normalised fields and validates them.

    Attributes
    ----------
    name : str
        Plant name, ``[a-z][a-z0-9_]*``; becomes the C prefix and folder name.
    states, inputs : tuple of sympy.Symbol
        ``x`` (n entries) and ``u`` (m entries), real symbols.
    outputs : tuple of sympy.Expr
        ``y = c(x)``, m expressions of the states (and parameters).
    output_names : tuple of str
        One name per output (the state's name when the output is a state).
    dynamics : tuple of sympy.Expr
        ``F(x, u, theta, t)``, one per state.
    parameters : tuple of sympy.Symbol
        ``theta``, in declaration order.
    nominal_values : tuple of sympy.Float
        The designer's values, aligned with ``parameters``.
    true_values : tuple of sympy.Expr
        The real plant's values (numbers or expressions of ``t``).
    operating_point, operating_input : tuple of sympy.Float
        ``x0`` and ``u0`` (zeros by default).
    units, descriptions : tuple of (str, str)
        Optional text per symbol name, for reports and C headers.
    scales : tuple of (str, float)
        Optional typical magnitudes of states, inputs and outputs, by name
        (``[plant.scales]``): the numerics measure "zero" and "equal" against them
        (:mod:`ude_design.model.scales`).
    time_unit : {"s", "ms", "us", "min", "h"}
        The unit of ``t`` the model is written in (default ``"s"``): the labels of every
        time and rate, and :meth:`seconds` for a board's clock.
    f, g : tuple
        The split of ``F`` with symbolic parameters: ``f`` has n entries, ``g``
        is n rows of m entries.
    """

    name: str
    states: tuple
    inputs: tuple
    outputs: tuple
    output_names: tuple
    dynamics: tuple
    parameters: tuple
    nominal_values: tuple
    true_values: tuple
    operating_point: tuple
    operating_input: tuple
    units: tuple = ()
    descriptions: tuple = ()
    scales: tuple = ()
    time_unit: str = "s"
    f: tuple = field(init=False, repr=False, compare=False)
    g: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        self._validate()
        f, g = _split_affine(self.dynamics, self.states, self.inputs)
        object.__setattr__(self, "f", f)
        object.__setattr__(self, "g", g)

    # ------------------------------------------------------------------ checks
    def _validate(self) -> None:
        check_plant_name(self.name)
        for key in ("states", "inputs", "parameters"):
            value = getattr(self, key)
            if not isinstance(value, tuple) or not all(isinstance(v, sp.Symbol) for v in value):
                raise PlantError(f"Plant.{key} must be a tuple of SymPy symbols (make plants with "
                                 f"make_plant), got {value!r}")
        for key in ("outputs", "dynamics", "nominal_values", "true_values", "operating_point",
                    "operating_input"):
            value = getattr(self, key)
            if not isinstance(value, tuple) or not all(isinstance(v, sp.Basic) for v in value):
                raise PlantError(f"Plant.{key} must be a tuple of SymPy expressions (make plants "
                                 f"with make_plant), got {value!r}")
        for key in ("output_names", "units", "descriptions"):
            if not isinstance(getattr(self, key), tuple):
                raise PlantError(f"Plant.{key} must be a tuple, got {getattr(self, key)!r}")
        for key in ("units", "descriptions"):
            for entry in getattr(self, key):
                if not (isinstance(entry, tuple) and len(entry) == 2):
                    raise PlantError(f"Plant.{key} must hold (name, text) pairs, got {entry!r}")
        n, m = len(self.states), len(self.inputs)
        if n == 0:
            raise PlantError("the plant has no states; list at least one")
        if m == 0:
            raise PlantError("the plant has no inputs; list at least one")
        seen: dict[str, str] = {}
        for role, syms in (("state", self.states), ("input", self.inputs),
                           ("parameter", self.parameters)):
            for s in syms:
                if s.name in seen:
                    raise PlantError(
                        f"duplicate name {s.name!r}: used as {seen[s.name]} and as {role}"
                    )
                seen[s.name] = role
        if len(self.dynamics) != n:
            raise PlantError(f"{len(self.dynamics)} dynamics for {n} states: give one per state")
        if len(self.outputs) != m:
            raise PlantError(
                f"{len(self.outputs)} outputs for {m} inputs: the method needs as many "
                "outputs as inputs (it inverts the decoupling matrix, eq. 44)"
            )
        if len(self.output_names) != m or len(set(self.output_names)) != m:
            raise PlantError(f"output names {list(self.output_names)} must be {m} distinct names")
        upper: dict[str, str] = {}
        for oname in self.output_names:
            if not isinstance(oname, str):
                raise PlantError(f"output name {oname!r} must be a string")
            _symbol(oname, "output")
            if oname in seen and seen[oname] != "state":
                raise PlantError(f"output name {oname!r} is already used as a {seen[oname]}")
            if oname.upper() in upper:
                raise PlantError(
                    f"output names {upper[oname.upper()]!r} and {oname!r} differ only in case; "
                    f"both would give the C macro {self.name.upper()}_REF_{oname.upper()}")
            upper[oname.upper()] = oname
        if len(self.nominal_values) != len(self.parameters) or len(self.true_values) != len(self.parameters):
            raise PlantError("nominal and true values must be given for every parameter")
        if len(self.operating_point) != n:
            raise PlantError(f"operating point has {len(self.operating_point)} entries for {n} states")
        if len(self.operating_input) != m:
            raise PlantError(f"operating input has {len(self.operating_input)} entries for {m} inputs")

        xs, us, ps = set(self.states), set(self.inputs), set(self.parameters)
        allowed_dyn = xs | us | ps | {TIME}
        for s, F in zip(self.states, self.dynamics):
            _check_symbols(F, allowed_dyn, f"dynamics of {s.name!r}", self)
        for oname, c in zip(self.output_names, self.outputs):
            _check_symbols(c, xs | ps, f"output {oname!r}", self)
        for p, v in zip(self.parameters, self.nominal_values):
            if not isinstance(v, sp.Float):
                raise PlantError(f"nominal value of {p.name!r} must be a number, got {v!r}")
        for p, v in zip(self.parameters, self.true_values):
            _check_symbols(v, {TIME}, f"true value of {p.name!r}", self)
        self._check_finite_with_values()
        known = set(seen) | set(self.output_names)
        if self.time_unit not in TIME_UNITS:
            raise PlantError(f"time_unit {self.time_unit!r} is not one of {', '.join(TIME_UNITS)}")
        scaled = {str(x) for x in (*self.states, *self.inputs)} | set(self.output_names)
        for entry in self.scales:
            if not (isinstance(entry, tuple) and len(entry) == 2):
                raise PlantError(f"Plant.scales entries must be (name, number) pairs, got {entry!r}")
            key, v = entry
            if key not in scaled:
                raise PlantError(f"scales entry {key!r} names no state, input or output "
                                 f"(valid: {', '.join(sorted(scaled))})")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise PlantError(f"scales entry {key!r} must be a positive finite number, got {v!r}")
        for table, entries in (("units", self.units), ("descriptions", self.descriptions)):
            for key, text in entries:
                if key not in known:
                    raise PlantError(
                        f"{table} entry {key!r} names no state, input, output or parameter"
                    )
                check_label(text, f"{table} entry {key!r}")

    def _check_finite_with_values(self) -> None:
        """Dynamics and outputs stay finite expressions once the parameters get their values."""
        bad = (sp.zoo, sp.nan, sp.oo, -sp.oo)
        for label, values in (("nominal", dict(self.nominal)), ("true", dict(self.true))):
            if not values:
                continue
            if label == "nominal":
                values[TIME] = sp.Integer(0)
            items = [(f"dynamics of {s.name!r}", F) for s, F in zip(self.states, self.dynamics)]
            items += [(f"output {o!r}", c) for o, c in zip(self.output_names, self.outputs)]
            for what, expr in items:
                used = expr.free_symbols & set(self.parameters)
                if not used:
                    continue
                value = expr.xreplace(values)
                if any(value.has(b) for b in bad):
                    zeros = sorted(p.name for p in used if values[p].is_zero)
                    why = (f"{', '.join(zeros)} = 0 in a denominator" if zeros else
                           f"{sp.sstr(expr)} becomes {sp.sstr(value)}")
                    raise PlantError(
                        f"{what}: not finite with the {label} parameter values ({why}); give "
                        "values for which the model is defined")
                if value.has(sp.I) or _nonreal_constant(value) is not None:
                    # name the smallest term of parameters alone that is not real
                    term = next((e for e in sp.postorder_traversal(expr)
                                 if not e.is_Atom and e.free_symbols and e.free_symbols <= used
                                 and (lambda v: v.has(sp.I) or _nonreal_constant(v) is not None)(
                                     e.xreplace(values))), expr)
                    raise PlantError(
                        f"{what}: {sp.sstr(term)} is not real with the {label} parameter values "
                        f"(it becomes {sp.sstr(sp.N(term.xreplace(values), 6))}: a function or "
                        "power outside its real domain); give values for which the model is "
                        "defined")

    # --------------------------------------------------------------- accessors
    @property
    def n(self) -> int:
        """Number of states."""
        return len(self.states)

    @property
    def m(self) -> int:
        """Number of inputs (= number of outputs)."""
        return len(self.inputs)

    @property
    def nominal(self) -> dict:
        """``{parameter: nominal value}``."""
        return dict(zip(self.parameters, self.nominal_values))

    @property
    def true(self) -> dict:
        """``{parameter: true value}`` (numbers or expressions of ``t``)."""
        return dict(zip(self.parameters, self.true_values))

    @property
    def time_varying(self) -> bool:
        """Whether the real plant depends on ``t`` (through its dynamics or true values)."""
        return any(F.has(TIME) for F in self.dynamics) or any(v.has(TIME) for v in self.true_values)

    def seconds(self, t: float) -> float:
        """``t`` in the plant's :attr:`time_unit`, in seconds (:data:`SECONDS_PER_UNIT`)."""
        return float(t) * SECONDS_PER_UNIT[self.time_unit]

    def unit(self, name: str) -> str:
        """Unit text of a symbol or output (empty when not given)."""
        return dict(self.units).get(name, "")

    def description(self, name: str) -> str:
        """Description of a symbol or output (empty when not given)."""
        return dict(self.descriptions).get(name, "")

    def model(self, which: str) -> tuple[tuple, tuple, tuple]:
        """``(f, g, c)`` with the parameters of ``which`` substituted.

        Parameters
        ----------
        which : {"symbolic", "nominal", "true"}
            ``symbolic`` keeps the parameters; ``nominal`` substitutes the
            designer's numbers and freezes explicit ``t`` at 0; ``true``
            substitutes the real plant's values (``t`` stays).
        """
        if which == "symbolic":
            repl = {}
        elif which == "nominal":
            repl = dict(self.nominal)
            repl[TIME] = sp.Integer(0)
        elif which == "true":
            repl = dict(self.true)
        else:
            raise PlantError(f"model {which!r} is not one of 'symbolic', 'nominal', 'true'")

        def sub(e):
            return e.xreplace(repl) if repl else e

        f = tuple(sub(e) for e in self.f)
        g = tuple(tuple(sub(e) for e in row) for row in self.g)
        c = tuple(sub(e) for e in self.outputs)
        return f, g, c

    def rhs(self, which: str) -> tuple:
        """``F(x, u, t)`` with the parameters of ``which`` substituted (see :meth:`model`)."""
        f, g, _ = self.model(which)
        return tuple(fi + sum((gij * uj for gij, uj in zip(gi, self.inputs)), sp.Integer(0))
                     for fi, gi in zip(f, g))

    def symbol_by_name(self) -> dict:
        """``{name: symbol}`` for states, inputs, parameters and ``t``."""
        out = {s.name: s for s in (*self.states, *self.inputs, *self.parameters)}
        out["t"] = TIME
        return out


def _check_symbols(expr: sp.Expr, allowed: set, what: str, plant: "Plant") -> None:
    unknown = sorted((s.name for s in expr.free_symbols if s not in allowed), key=str)
    if unknown:
        valid = ", ".join(sorted(s.name for s in allowed))
        raise PlantError(f"{what} uses unknown symbol(s) {', '.join(unknown)}; valid here: {valid}")
    if expr.has(sp.I) or expr.has(sp.zoo) or expr.has(sp.nan) or expr.has(sp.oo):
        raise PlantError(f"{what} is not a finite real expression: {expr}")
    bad = _nonreal_constant(expr)
    if bad is not None:
        raise PlantError(f"{what}: {bad} = {sp.N(bad, 6)} is not a real number (a function "
                         "or power outside its real domain)")


def _nonreal_constant(expr: sp.Expr):
    """The innermost constant subexpression of ``expr`` whose value is not real (such as
    ``asin(2)``, ``acos(3)``, ``(-8)**(1/3)``), or None. SymPy keeps these unevaluated, and
    the C computes NaN for them: a domain error, not an overflow."""
    def bad(e):
        if e.is_Atom or e.free_symbols:
            return None
        try:
            v = e.evalf(15)
        except (TypeError, ValueError, ArithmeticError):   # pragma: no cover - defensive
            return None
        if v.is_real is not False and not v.has(sp.I):
            return None
        for a in e.args:
            inner = bad(a)
            if inner is not None:
                return inner
        return e

    stack = [expr]
    while stack:
        e = stack.pop()
        if e.is_Atom:
            continue
        if not e.free_symbols:
            found = bad(e)
            if found is not None:
                return found
            continue
        stack.extend(e.args)
    return None


def _split_affine(dynamics, states, inputs):
    """Split ``F`` into ``f + g u`` (eq. 1, 40), refusing non-affine dynamics."""
    zero = {u: sp.Integer(0) for u in inputs}
    uset = set(inputs)
    f, g = [], []
    for s, F in zip(states, dynamics):
        row = []
        for u in inputs:
            dF = sp.diff(F, u)
            if dF.free_symbols & uset:
                dF = sp.expand(dF)
            if dF.free_symbols & uset:
                raise NotAffineError(
                    f"dynamics of {s.name!r} are not affine in the inputs: "
                    f"term {_offending_term(F, uset)} (write them as f(x) + g(x) u)"
                )
            row.append(dF)
        f.append(F.xreplace(zero))
        g.append(tuple(row))
    return tuple(f), tuple(g)


def _offending_term(F, uset) -> str:
    for term in sp.Add.make_args(sp.expand(F)):
        for u in uset:
            if sp.diff(term, u).free_symbols & uset:
                return f"'{sp.sstr(term)}'"
    return f"in '{sp.sstr(F)}'"


def make_plant(
    name: str,
    *,
    states: Sequence,
    inputs: Sequence,
    outputs: Sequence,
    dynamics: Mapping[str, Any] | Sequence[Any],
    nominal: Mapping | None = None,
    true: Mapping | None = None,
    operating_point: Mapping | None = None,
    operating_input: Mapping | None = None,
    units: Mapping | None = None,
    descriptions: Mapping | None = None,
    output_names: Sequence[str] | None = None,
    scales: Mapping | None = None,
    time_unit: str = "s",
    parse: Callable[..., Any] | None = None,
) -> Plant:
    """Make a validated :class:`Plant` from names, expressions and numbers.

    Parameters
    ----------
    name : str
        Plant name, ``[a-z][a-z0-9_]*``.
    states, inputs : sequence of str or sympy.Symbol
        State and input names, in order.
    outputs : sequence of str or sympy.Expr
        One expression of the states per input.
    dynamics : mapping or sequence
        ``{state: F_i}`` or a list aligned with ``states``; entries are SymPy
        expressions or strings (parsed by the restricted parser, never ``eval``).
    nominal : mapping, optional
        ``{parameter: number}``; the parameters are its keys, in order.
    true : mapping, optional
        ``{parameter: number or expression of t}``; missing entries default to
        the nominal value.
    operating_point, operating_input : mapping, optional
        ``{state: number}``, ``{input: number}``. The point defaults to zeros; the
        input defaults to the one that holds the nominal plant there,
        ``f(x0) + g(x0) u0 = 0`` at ``t = 0`` (least squares; zeros when ``f(x0) = 0``).
    units, descriptions : mapping, optional
        ``{name: text}`` for states, inputs, outputs and parameters.
    output_names : sequence of str, optional
        Defaults to the state's name for outputs that are a state, else ``y1``, ``y2``...
    scales : mapping, optional
        ``{name: typical magnitude}`` for states, inputs and outputs (positive numbers).
    time_unit : {"s", "ms", "us", "min", "h"}, default "s"
        The unit of ``t`` (and of every time and rate of the design); a label.
    parse : callable, optional
        ``parse(text, what, symbols)``; defaults to
        :func:`ude_design.model.expressions.parse_expression`.

    Returns
    -------
    Plant

    Raises
    ------
    PlantError
        For unknown symbols, duplicate names, shape mismatches, non-numeric
        nominal values; :class:`NotAffineError` for dynamics not affine in ``u``.

    Examples
    --------
    >>> p = make_plant("pendulum", states=["th", "om"], inputs=["u"], outputs=["th"],
    ...                dynamics={"th": "om", "om": "-g*sin(th) + u"}, nominal={"g": 9.81})
    >>> p.g
    ((0,), (1,))
    """
    if parse is None:
        from .expressions import parse_expression as parse
    elif not callable(parse):
        raise PlantError(f"parse must be a callable parse(text, what, symbols), got {parse!r}")
    check_plant_name(name)
    states = _sequence(states, "states", "a list of state names")
    inputs = _sequence(inputs, "inputs", "a list of input names")
    outputs = _sequence(outputs, "outputs", "a list of output expressions")
    if output_names is not None:
        output_names = _sequence(output_names, "output_names", "a list of names")
    if isinstance(dynamics, (str, bytes)) or not isinstance(dynamics, (Mapping, list, tuple)):
        raise PlantError(f"dynamics must be a mapping {{state: expression}} or a list, one entry "
                         f"per state, got {dynamics!r}")
    nominal = _mapping(nominal, "nominal", "{parameter: number}")
    true = _mapping(true, "true", "{parameter: number or expression of t}")
    operating_point = _mapping(operating_point, "operating_point", "{state: number}")
    operating_input = None if operating_input is None else _mapping(
        operating_input, "operating_input", "{input: number}")
    units = _mapping(units, "units", "{name: text}")
    descriptions = _mapping(descriptions, "descriptions", "{name: text}")
    scales = _mapping(scales, "scales", "{name: positive number}")
    xs = _names(states, "state")
    us = _names(inputs, "input")
    ps = _names(nominal.keys(), "parameter")
    _no_duplicates(xs, us, ps)
    by_name = {s.name: s for s in (*xs, *us, *ps)}
    by_name["t"] = TIME

    def parse_with(text, what):
        return parse(text, what, by_name)

    def expr(value, what):
        return _realify(_as_expr(value, what, parse_with), by_name)

    if isinstance(dynamics, Mapping):
        dyn_map = {(k.name if isinstance(k, sp.Symbol) else k): v for k, v in dynamics.items()}
        extra = [k for k in dyn_map if k not in {s.name for s in xs}]
        if extra:
            raise PlantError(
                f"dynamics given for {', '.join(map(repr, extra))}, which are not states "
                f"({', '.join(s.name for s in xs)})"
            )
        missing = [s.name for s in xs if s.name not in dyn_map]
        if missing:
            raise PlantError(f"dynamics missing for state(s) {', '.join(missing)}")
        dyn = tuple(expr(dyn_map[s.name], f"dynamics of {s.name!r}") for s in xs)
    else:
        dyn_list = list(dynamics)
        if len(dyn_list) != len(xs):
            raise PlantError(f"{len(dyn_list)} dynamics for {len(xs)} states: give one per state")
        dyn = tuple(expr(v, f"dynamics of {s.name!r}") for s, v in zip(xs, dyn_list))

    outs = tuple(expr(c, f"output {i + 1}") for i, c in enumerate(outputs))
    for i, c in enumerate(outs):
        for k in range(i):
            if outs[k] == c or sp.expand(outs[k] - c) == 0:
                raise PlantError(f"outputs {k + 1} and {i + 1} are the same ({outputs[i]!s}): "
                                 "every output must be a different function of the state")
    if output_names is None:
        output_names = tuple(
            c.name if isinstance(c, sp.Symbol) else f"y{i + 1}" for i, c in enumerate(outs)
        )
    nominal_values = tuple(to_number_expr(v, f"nominal value of {p.name!r}")
                           for p, v in zip(ps, nominal.values()))
    true = dict(true or {})
    unknown_true = [k for k in true if (k.name if isinstance(k, sp.Symbol) else k) not in {p.name for p in ps}]
    if unknown_true:
        raise PlantError(
            f"true value given for unknown parameter(s) {', '.join(map(str, unknown_true))}; "
            f"parameters are {', '.join(p.name for p in ps) or '(none)'}"
        )
    true_by_name = {(k.name if isinstance(k, sp.Symbol) else k): v for k, v in true.items()}
    true_values = tuple(
        expr(true_by_name[p.name], f"true value of {p.name!r}") if p.name in true_by_name else nv
        for p, nv in zip(ps, nominal_values)
    )
    op = _point(operating_point, xs, "operating_point", "state")
    opu = _point(operating_input, us, "operating_input", "input")
    if operating_input is None:
        opu = _holding_input(dyn, xs, us, op, dict(zip(ps, nominal_values)))
    return Plant(
        name=name,
        states=xs,
        inputs=us,
        outputs=outs,
        output_names=tuple(output_names),
        dynamics=dyn,
        parameters=ps,
        nominal_values=nominal_values,
        true_values=true_values,
        operating_point=op,
        operating_input=opu,
        units=tuple((str(k), v) for k, v in (units or {}).items()),
        descriptions=tuple((str(k), v) for k, v in (descriptions or {}).items()),
        scales=tuple((str(k), v) for k, v in (scales or {}).items()),
        time_unit=time_unit,
    )


def _holding_input(dyn, xs, us, op, nominal) -> tuple:
    """``u0`` with ``f(x0) + g(x0) u0 = 0`` (nominal, ``t = 0``; least squares), else zeros.

    The dynamics are affine in ``u``, so this is a linear solve; whether it holds
    the plant exactly is checked (and reported) by the analysis.
    """
    import numpy as np
    subs = {**nominal, **dict(zip(xs, op)), TIME: sp.Integer(0)}
    zero = {u: sp.Integer(0) for u in us}
    try:
        f = np.array([float(F.xreplace(subs).xreplace(zero)) for F in dyn])
        g = np.array([[float(sp.diff(F, u).xreplace(subs).xreplace(zero)) for u in us] for F in dyn])
    except (TypeError, ValueError):
        return tuple(sp.Float(0.0) for _ in us)
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(g))) or not np.any(f):
        return tuple(sp.Float(0.0) for _ in us)
    u0 = np.linalg.lstsq(g, -f, rcond=None)[0]
    return tuple(sp.Float(float(v)) if np.isfinite(v) else sp.Float(0.0) for v in u0)


def _sequence(value, what: str, expected: str) -> list:
    """``value`` as a list, refusing strings (read letter by letter) and non-sequences."""
    if isinstance(value, (str, bytes)):
        raise PlantError(f"{what} must be {expected}, got the string {value!r} "
                         f"(write [{value!r}] for one entry)")
    if isinstance(value, (Mapping, set, frozenset)) or not isinstance(value, Iterable):
        raise PlantError(f"{what} must be {expected}, got {value!r}")
    return list(value)


def _mapping(value, what: str, expected: str) -> dict:
    """``value`` (a mapping or None) as a dict."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise PlantError(f"{what} must be a mapping {expected}, got {value!r}")
    return dict(value)


def _no_duplicates(xs, us, ps) -> None:
    seen: dict[str, str] = {}
    for role, syms in (("state", xs), ("input", us), ("parameter", ps)):
        for s in syms:
            if s.name in seen:
                listed = ", ".join(v.name for v in syms)
                where = (f"listed twice in the {role}s ({listed})" if seen[s.name] == role else
                         f"used as {seen[s.name]} and as {role}")
                raise PlantError(f"duplicate name {s.name!r}: {where}; every state, input and "
                                 "parameter needs its own name")
            seen[s.name] = role


def _point(values: Mapping | None, syms, table: str, role: str) -> tuple:
    values = dict(values or {})
    names = [s.name for s in syms]
    unknown = [k for k in values if k not in names]
    if unknown:
        raise PlantError(
            f"{table} names unknown {role}(s) {', '.join(map(repr, unknown))}; {role}s are {', '.join(names)}"
        )
    return tuple(to_number_expr(values.get(n, 0.0), f"{table} entry {n!r}") for n in names)
