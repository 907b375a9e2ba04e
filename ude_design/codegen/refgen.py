"""The reference generator in C: a setpoint filter beside the controller (``<name>_ref.h/.c``).

The controller wants ``r, r', ..., r^(lambda)`` for each output; firmware
usually has a setpoint only. Per output ``i`` (relative degree ``lambda``,
``n = lambda + 1``) the filter is

    r^(n) + c_1 r^(n-1) + ... + c_n r = c_n w,        prod_j (s - p_j) = s^n + c_1 s^(n-1) + ... + c_n

with ``w`` the setpoint and ``p_j`` the poles of ``[design.reference]``
(:mod:`ude_design.design.reference`; unity gain at 0, so ``r`` settles on a
constant ``w``). Its state ``x = (r, r', ..., r^(lambda))`` is exactly the
controller's ``ref[]`` entries of that output, at ``<NAME>_REF_<OUTPUT>``;
``x' = A x + B w`` with ``A`` the companion matrix (last row ``-c_n ... -c_1``)
and ``B = (0, ..., 0, c_n)``.

Discretisation: exact zero-order hold of the setpoint over a sample, ``x+ =
Ad x + Bd w`` with ``[[Ad, Bd], [0, 1]] = exp([[A, B], [0, 0]] T)``. Since
``Ad e_0 + Bd = e_0`` (the filter at rest at ``r = w``), the C computes the
same map as ``x+ = x + (Ad - I)(x - w e_0)``: the error ``r - w`` enters once,
the small increments keep their digits in float, and a filter at rest on its
setpoint stays there exactly. The
exponential is computed with mpmath at :data:`DIGITS` significant digits from
the exact rational coefficients and sample time, then rounded once to the C
precision, so the text is deterministic (mpmath's version is recorded in the
manifest) and the discrete filter equals the continuous one at the sample
instants for a setpoint held over each sample. Entries below :data:`FLUSH`
of the precision are written as 0 (their contribution is below the rounding
of the entries beside them).

API (``<name>_ref.h``; every identifier starts with ``<name>_ref_`` or
``<NAME>_REFGEN_``, which cannot collide with the controller's
``<NAME>_REF_<OUTPUT>`` offsets):

* ``int <name>_ref_init(<name>_ref_state *s, const <name>_real y0[])``: the
  filter at rest at the outputs ``y0[NY]`` (``r = y0``, derivatives 0);
* ``int <name>_ref_step(<name>_ref_state *s, const <name>_real setpoint[],
  <name>_real ref[])``: writes the current state into ``ref[NREF]`` (the
  controller's layout), then advances one sample towards ``setpoint[NY]``.

Return codes are the controller's bit flags: ``<NAME>_OK``; ``<NAME>_ERR_MEAS``
(init: ``y0`` not finite, ``*s`` untouched); ``<NAME>_ERR_REF`` (step: a
setpoint entry not finite; the last good setpoint is used, the fault counted);
``<NAME>_ERR_NUMERIC | <NAME>_RESTARTED`` (step: the next state would not be
finite, or the state itself is not finite: the filter restarts at rest on the
setpoint in use, as ``init`` would put it there, ``ref`` is that state and the
fault is counted once; the filter cannot latch). Static memory only, no heap;
the same strict flags as the library.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from fractions import Fraction

import mpmath

from ..design.gains import poly_from_poles
from ..design.reference import reference_poles, reference_rule
from .cemit import finite_helper, literal

__all__ = ["ReferenceFilter", "FilterChannel", "reference_filter", "filter_matrices",
           "reference_files", "DIGITS", "FLUSH"]

#: Significant digits of the matrix exponential.
DIGITS = 50
#: Entries smaller than this (per precision) are written as 0.
FLUSH = {"float": 1e-30, "double": 1e-300}


@dataclass(frozen=True)
class FilterChannel:
    """The filter of one output.

    Attributes
    ----------
    output : str
        Output name.
    lam : int
        Relative degree (the filter has ``lam + 1`` states).
    offset : int
        Index of ``r`` in ``ref[]`` (``<NAME>_REF_<OUTPUT>``).
    poles : tuple of complex
    coeffs : tuple of fractions.Fraction
        ``(c_1, ..., c_n)`` of ``s^n + c_1 s^(n-1) + ... + c_n``, exact.
    rule : str
        ``"poles"``, ``"bandwidth"`` or ``"default"`` (how the poles were chosen).
    Ad, Bd : tuple
        The exact ZOH matrices rounded to double: ``Ad`` n x n, ``Bd`` n.
    Dd : tuple
        ``Ad - I``, computed before the rounding (what the C uses).
    """

    output: str
    lam: int
    offset: int
    poles: tuple
    coeffs: tuple
    rule: str
    Ad: tuple
    Bd: tuple
    Dd: tuple

    def continuous(self):
        """``(A, B)`` of the continuous filter as float arrays.

        Returns
        -------
        (numpy.ndarray, numpy.ndarray)
            ``A`` (n, n) and ``B`` (n,).
        """
        import numpy as np
        n = len(self.coeffs)
        A = np.zeros((n, n))
        A[np.arange(n - 1), np.arange(1, n)] = 1.0
        A[n - 1, :] = [-float(self.coeffs[n - 1 - j]) for j in range(n)]
        B = np.zeros(n)
        B[n - 1] = float(self.coeffs[-1])
        return A, B


@dataclass(frozen=True)
class ReferenceFilter:
    """The setpoint filters of a design, one per output.

    Attributes
    ----------
    name : str
        Library name.
    sample_time : float
    channels : tuple of FilterChannel
    time_unit : str
        The plant's ``[plant].time_unit`` (the header's comment names it).
    """

    name: str
    sample_time: float
    channels: tuple
    time_unit: str = "s"

    def to_dict(self) -> dict:
        """Manifest facts: poles, coefficients and discrete matrices per output.

        Returns
        -------
        dict
        """
        return {"sample_time": self.sample_time, "outputs": [
            {"output": c.output, "relative_degree": c.lam, "ref_offset": c.offset, "rule": c.rule,
             "poles": [[complex(p).real, complex(p).imag] for p in c.poles],
             "coefficients": [float(v) for v in c.coeffs],
             "Ad": [list(r) for r in c.Ad], "Bd": list(c.Bd)} for c in self.channels]}


def _mp(x: Fraction):
    return mpmath.mpf(x.numerator) / x.denominator


def _round(v) -> float:
    """An mpmath number to the nearest double (through a 30-digit decimal)."""
    return float(mpmath.nstr(v, 30, min_fixed=1, max_fixed=0))


def filter_matrices(coeffs, sample_time: float) -> tuple[tuple, tuple, tuple]:
    """Exact ZOH of the filter ``s^n + c_1 s^(n-1) + ... + c_n`` (module docstring).

    Parameters
    ----------
    coeffs : sequence of rationals
        ``(c_1, ..., c_n)`` (Fractions, sympy Rationals or ints).
    sample_time : float
        ``T`` (s), taken as the exact rational of its shortest decimal form.

    Returns
    -------
    (tuple, tuple, tuple)
        ``Ad`` (n tuples of n floats), ``Bd`` (n floats) and ``Ad - I``, each
        computed at :data:`DIGITS` digits and rounded once to double.
    """
    c = [Fraction(str(v)) for v in coeffs]
    n = len(c)
    T = Fraction(repr(float(sample_time)))
    with mpmath.workdps(DIGITS):
        M = mpmath.zeros(n + 1, n + 1)
        for i in range(n - 1):
            M[i, i + 1] = 1
        for j in range(n):
            M[n - 1, j] = -_mp(c[n - 1 - j])
        M[n - 1, n] = _mp(c[n - 1])
        E = mpmath.expm(M * _mp(T))
        Ad = tuple(tuple(_round(E[i, j]) for j in range(n)) for i in range(n))
        Bd = tuple(_round(E[i, n]) for i in range(n))
        Dd = tuple(tuple(_round(E[i, j] - (1 if i == j else 0)) for j in range(n)) for i in range(n))
    return Ad, Bd, Dd


def reference_filter(design) -> ReferenceFilter:
    """The setpoint filters of ``design`` (poles from ``design.spec.reference``).

    Parameters
    ----------
    design : Design

    Returns
    -------
    ReferenceFilter

    Raises
    ------
    DesignError
        An invalid ``[design.reference]`` table (:func:`ude_design.design.reference.reference_poles`).
    """
    plant = design.plant
    lams = list(design.analysis.relative_degree)
    table = getattr(design.spec, "reference", None)
    names = [str(o) for o in plant.output_names]
    poles = reference_poles(table, lams, design.outer_achieved, names)
    chans, off = [], 0
    for i, (name, lam) in enumerate(zip(names, lams)):
        coeffs = tuple(Fraction(int(v.p), int(v.q)) for v in poly_from_poles(poles[i])[1:])
        Ad, Bd, Dd = filter_matrices(coeffs, design.sample_time)
        chans.append(FilterChannel(output=name, lam=lam, offset=off, poles=poles[i], coeffs=coeffs,
                                   rule=reference_rule(i, table, len(lams)), Ad=Ad, Bd=Bd, Dd=Dd))
        off += lam + 1
    return ReferenceFilter(name=design.name, sample_time=design.sample_time, channels=tuple(chans),
                           time_unit=design.plant.time_unit)


def _ref_macro(output: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in output).upper()


def _lit(v: float, precision: str) -> str:
    return literal(v, precision, "a setpoint filter coefficient")


def _header(f: ReferenceFilter, precision: str, toolkit: str) -> str:
    name, NAME = f.name, f.name.upper()
    lines = [
        "/*",
        f" * {name}_ref.h: setpoint filter (reference generator) for the {name} controller",
        f" * generated by {toolkit}; do not edit (regenerate with `ude-design generate`).",
        " *",
        " * Turns a setpoint w per output into r, r', ..., r^(lambda): the controller's ref[].",
        " * Per output, a linear filter of order lambda + 1 with unity gain at 0:",
        " *   r^(n) + c_1 r^(n-1) + ... + c_n r = c_n w,  n = lambda + 1,",
        " * discretised exactly (zero-order hold of w over a sample, T = "
        f"{f.sample_time:g} {f.time_unit}): x+ = Ad x + Bd w,",
        " * x = (r, r', ..., r^(lambda)) at the output's offset in ref[].",
        " *",
    ]
    for c in f.channels:
        ptxt = ", ".join(f"{p.real:g}" if not p.imag else f"{p.real:g}{p.imag:+g}j" for p in c.poles)
        how = {"poles": "[design.reference].poles", "bandwidth": "[design.reference].bandwidth",
               "default": "default: 0.8 x the slowest outer-loop pole's magnitude"}[c.rule]
        lines += [f" *   {c.output}: ref[{c.offset}..{c.offset + c.lam}] ({NAME}_REF_{_ref_macro(c.output)}), "
                  f"poles {ptxt} rad/{f.time_unit} ({how})",
                  " *     c = " + ", ".join(f"{float(v):.10g}" for v in c.coeffs)]
    lines += [
        " *",
        f" * Calling: {name}_ref_init(&s, y0) once, with y0 the outputs measured at start (the",
        " * filter starts at rest there); then at every sample, before the controller's step:",
        f" *   {name}_ref_step(&s, setpoint, ref);   ref = the current state, then one sample on",
        f" *   {name}_step(&ctl, meas, ref, u, d_hat);",
        " *",
        " * Return codes: the controller's bit flags.",
        f" *   {NAME}_OK; {NAME}_ERR_MEAS (init: an entry of y0 is not finite; *s untouched);",
        f" *   {NAME}_ERR_REF (step: an entry of setpoint is not finite: the last good setpoint",
        f" *   is used, the fault counted in faults); {NAME}_ERR_NUMERIC | {NAME}_RESTARTED (step: the",
        " *   next state would not be finite, e.g. r near the largest value of the precision and",
        " *   the setpoint far from it, or the state itself is not finite: the filter restarts at",
        " *   rest on the setpoint in use, r = w and derivatives 0, ref is that state, and the",
        " *   fault is counted once; the next step goes on from there). ref is always finite.",
        " */",
        f"#ifndef {NAME}_REFGEN_H",
        f"#define {NAME}_REFGEN_H",
        "",
        f"#include \"{name}.h\"",
        "",
        "#ifdef __cplusplus",
        "extern \"C\" {",
        "#endif",
        "",
        f"#define {NAME}_REFGEN_NSETPOINT {NAME}_NY    /* entries of setpoint[] */",
        f"#define {NAME}_REFGEN_NSTATE    {NAME}_NREF  /* filter states, in the layout of ref[] */",
        "",
        "typedef struct {",
        f"    {name}_real x[{NAME}_REFGEN_NSTATE];              /* r, r', ..., r^(lambda) per output */",
        f"    {name}_real r_low[{NAME}_REFGEN_NSETPOINT];         /* r = x[r entry] + r_low, exactly */",
        f"    {name}_real setpoint_last[{NAME}_REFGEN_NSETPOINT]; /* last good setpoint */",
        "    unsigned long faults;                       /* steps with a fault (any ERR bit) */",
        f"}} {name}_ref_state;",
        "",
        "/* The filter at rest at the outputs y0[NY]: r = y0, derivatives 0. */",
        f"int {name}_ref_init({name}_ref_state *s, const {name}_real y0[]);",
        "/* ref[NREF] = the current state; then one sample towards setpoint[NY]. */",
        f"int {name}_ref_step({name}_ref_state *s, const {name}_real setpoint[], {name}_real ref[]);",
        "",
        "#ifdef __cplusplus",
        "}",
        "#endif",
        "",
        f"#endif /* {NAME}_REFGEN_H */",
        "",
    ]
    return "\n".join(lines)


def _source(f: ReferenceFilter, precision: str, toolkit: str) -> str:
    name, NAME = f.name, f.name.upper()
    R = f"{name}_real"
    Z = literal(0.0, precision)
    flush = FLUSH[precision]
    out = [
        f"/* {name}_ref.c: generated by {toolkit}; see {name}_ref.h. */",
        "#include <math.h>",
        "",
        f"#include \"{name}_ref.h\"",
        "",
        *finite_helper(f"{name}_ref_finite", R),
        "",
        f"int {name}_ref_init({name}_ref_state *s, const {R} y0[])",
        "{",
        "    int i;",
        f"    if (!{name}_ref_finite(y0, {NAME}_REFGEN_NSETPOINT)) {{",
        f"        return {NAME}_ERR_MEAS;",
        "    }",
        f"    for (i = 0; i < {NAME}_REFGEN_NSTATE; ++i) {{",
        f"        s->x[i] = {Z};",
        "    }",
    ]
    for i, c in enumerate(f.channels):
        out.append(f"    s->x[{NAME}_REF_{_ref_macro(c.output)}] = y0[{i}];")
    out += [
        f"    for (i = 0; i < {NAME}_REFGEN_NSETPOINT; ++i) {{",
        "        s->setpoint_last[i] = y0[i];",
        f"        s->r_low[i] = {Z};",
        "    }",
        "    s->faults = 0UL;",
        f"    return {NAME}_OK;",
        "}",
        "",
        "/* The restart: the filter at rest on w (r = w, derivatives 0), as init(w) leaves it",
        " * but for faults. */",
        f"static void {name}_ref_rest({name}_ref_state *s, const {R} w[])",
        "{",
        "    int i;",
        f"    for (i = 0; i < {NAME}_REFGEN_NSTATE; ++i) {{",
        f"        s->x[i] = {Z};",
        "    }",
    ]
    for i, c in enumerate(f.channels):
        out.append(f"    s->x[{NAME}_REF_{_ref_macro(c.output)}] = w[{i}];")
    out += [
        f"    for (i = 0; i < {NAME}_REFGEN_NSETPOINT; ++i) {{",
        "        s->setpoint_last[i] = w[i];",
        f"        s->r_low[i] = {Z};",
        "    }",
        "}",
        "",
        f"int {name}_ref_step({name}_ref_state *s, const {R} setpoint[], {R} ref[])",
        "{",
        f"    static const {R} zero[{NAME}_REFGEN_NSETPOINT] = {{{Z}}};",
        "    int i;",
        f"    int rc = {NAME}_OK;",
        f"    const {R} *w = setpoint;",
        f"    {R} xn[{NAME}_REFGEN_NSTATE];",
        f"    {R} lown[{NAME}_REFGEN_NSETPOINT];",
        f"    if (!{name}_ref_finite(setpoint, {NAME}_REFGEN_NSETPOINT)) {{",
        f"        rc = {NAME}_ERR_REF;",
        "        w = s->setpoint_last;",
        f"        if (!{name}_ref_finite(w, {NAME}_REFGEN_NSETPOINT)) {{",
        "            w = zero;      /* setpoint_last overwritten by the caller: start over at 0 */",
        "        }",
        "    }",
        f"    for (i = 0; i < {NAME}_REFGEN_NSTATE; ++i) {{",
        "        ref[i] = s->x[i];",
        "    }",
    ]
    for i, c in enumerate(f.channels):
        n = c.lam + 1
        o = c.offset
        # Ad e_0 + Bd = e_0 (r = w at rest is an equilibrium), so x+ = Ad x + Bd w is
        # x+ = x + (Ad - I)(x - w e_0): the error r - w enters once, the small increments
        # keep their digits in float, and r = w, r' = 0, ... stays exactly at rest
        # r itself is held as x + r_low (a two-term sum): near the setpoint the increments
        # T r' fall below half a unit in the last place of r (float at 45: 3.8e-6 apart),
        # and a plain r + increment would stop short of the setpoint with r' != 0
        out += [f"    {{   /* {c.output}: x+ = Ad x + Bd w = x + (Ad - I)(x - w e_0) */",
                f"        const {R} e = (s->x[{o}] - w[{i}]) + s->r_low[{i}];"]
        for r in range(n):
            terms = [] if r == 0 else [f"s->x[{o + r}]"]
            if abs(c.Dd[r][0]) >= flush:
                terms.append(f"{_lit(c.Dd[r][0], precision)} * e")
            terms += [f"{_lit(c.Dd[r][j], precision)} * s->x[{o + j}]" for j in range(1, n)
                      if abs(c.Dd[r][j]) >= flush]
            if r == 0:
                inc = " + ".join(terms) if terms else Z
                out += [f"        const {R} inc = s->r_low[{i}] + {inc};",
                        "        /* two-sum of x and inc (exact; -ffp-contract=off, no -ffast-math) */",
                        f"        const {R} hi = s->x[{o}] + inc;",
                        f"        const {R} bb = hi - s->x[{o}];",
                        f"        xn[{o}] = hi;",
                        f"        lown[{i}] = (s->x[{o}] - (hi - bb)) + (inc - bb);"]
            else:
                out.append(f"        xn[{o + r}] = " + "\n            + ".join(terms) + ";")
        out.append("    }")
    out += [
        f"    if (!{name}_ref_finite(xn, {NAME}_REFGEN_NSTATE)",
        f"        || !{name}_ref_finite(lown, {NAME}_REFGEN_NSETPOINT)) {{",
        "        /* the next state would overflow (r far from w: r' and above grow past the",
        "         * largest value), or the state is not finite (memory the caller overwrote:",
        "         * every entry of x and r_low enters xn or lown): restart at rest on w, and",
        "         * ref is that state */",
        f"        {name}_ref_rest(s, w);",
        f"        rc |= {NAME}_ERR_NUMERIC | {NAME}_RESTARTED;",
        f"        for (i = 0; i < {NAME}_REFGEN_NSTATE; ++i) {{",
        "            ref[i] = s->x[i];",
        "        }",
        "    } else {",
        f"        for (i = 0; i < {NAME}_REFGEN_NSTATE; ++i) {{",
        "            s->x[i] = xn[i];",
        "        }",
        f"        for (i = 0; i < {NAME}_REFGEN_NSETPOINT; ++i) {{",
        "            s->r_low[i] = lown[i];",
        "        }",
        "    }",
        f"    if (!(rc & {NAME}_ERR_REF)) {{",
        f"        for (i = 0; i < {NAME}_REFGEN_NSETPOINT; ++i) {{",
        "            s->setpoint_last[i] = setpoint[i];",
        "        }",
        "    }",
        f"    if (rc != {NAME}_OK) {{",
        "        s->faults += 1UL;",
        "    }",
        "    return rc;",
        "}",
        "",
    ]
    return "\n".join(out)


def reference_files(design, precision: str, toolkit: str) -> tuple[dict, dict]:
    """The files ``<name>_ref.h`` and ``<name>_ref.c`` and their manifest facts.

    Parameters
    ----------
    design : Design
    precision : {'float', 'double'}
    toolkit : str
        ``"ude-design <version>"`` for the file comments.

    Returns
    -------
    (dict, dict)
        File name -> text, and the facts (:meth:`ReferenceFilter.to_dict`).

    Raises
    ------
    DesignError
        An invalid ``[design.reference]`` table.
    CodegenError
        A coefficient that does not fit ``precision``.
    """
    f = reference_filter(design)
    files = {f"{f.name}_ref.h": _header(f, precision, toolkit),
             f"{f.name}_ref.c": _source(f, precision, toolkit)}
    facts = json.loads(json.dumps(f.to_dict()))
    return files, facts
