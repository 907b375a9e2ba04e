"""What every controller structure shares: the controller model, the outer loop, the
estimator blocks, and the :class:`Structure` description the other stages read.

A structure is one module of :mod:`ude_design.design.structures` holding a
:class:`Structure` subclass (what it measures, whether it has an observer, its
measurement fallback, its eq. 36 block, whether it is discrete-native, its
estimator design and its controller builder) and one call of
:func:`~ude_design.design.structures.register`.

The controller model (section 6: one channel per output ``i``) is
``s' = sdot(s, meas, ref, ua)``, ``u = u(s, meas, ref)``, ``d_hat``, with the outer
loop of eq. 6, ``v_i = r_i^(lam) + sum_k m_k (r_i^(k-1) - ybar_i,k)``, shared by all.
A discrete-native structure (``iol_tdc``) gives its sampled map ``x_next``
itself; its ``sdot`` is ``(x_next - s)/T``, which forward Euler at the design's
``T`` turns back into ``x_next`` exactly (so the linear and equilibrium tools,
written for ``sdot``, see the same map).

UDE realisation (eqs. 24, 39, with the sign of eq. 24): ``"applied_input"``
(default, saturation-safe) drives every estimator with the input the plant got
(``u_applied``), ``"paper"`` with the computed ``u`` (eq. 24 literally).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from math import comb

import numpy as np
import sympy as sp

from ...errors import DesignError
from ...model.program import Program

__all__ = ["ControllerModel", "Structure", "Estimator", "EstimatorRequest", "Builder",
           "REALISATIONS", "MEASURES", "output_unit", "output_doc", "state_doc_of"]

REALISATIONS = ("applied_input", "paper")

#: What a structure measures: the plant states, the output derivatives
#: ``L_f^k c_i`` (``k < lambda_i``) or the outputs alone.
MEASURES = ("states", "output_derivatives", "outputs")


@dataclass(frozen=True)
class ControllerModel:
    """Continuous-time controller: ``s' = sdot(s, meas, ref, ua)``, ``u``, ``d_hat``.

    Attributes
    ----------
    structure : str
    relative_degree : tuple of int
    s, meas, ref, ua : tuple of sympy.Symbol
        State, measurement, reference and applied-input symbols.
    base : Program
        Shared assignments (the nominal ``xi``, ``a``, ``B`` for ``iol``/``iol_ude``).
    u, d_hat, sdot : tuple of sympy.Expr
        Control before saturation, estimate, state derivative.
    init : tuple of sympy.Expr
        ``s(0)`` as expressions of ``meas`` (``d_hat(0) = 0``).
    singular : sympy.Expr or None
        ``det B(x)`` for ``iol``/``iol_ude``.
    singular_threshold : float
        ``|det B(x)|`` below which the control is refused (``1e-6 |det B(x0)|``).
    no_correction : tuple
        Measurement substitution when a measurement is bad (observer: ``y = y_hat``).
    uses_meas_last, uses_ref_in_update : bool
    state_doc, meas_doc, ref_doc : tuple of str
    x_next : tuple of sympy.Expr or None
        The sampled map ``s_(k+1)`` of a discrete-native structure (None otherwise).
    sample_time : float or None
        The sample time ``x_next`` is defined at (discrete-native structures).
    d_states : tuple of int
        Indices of the states that hold ``d_hat`` or a part of it (or, for ``iol_tdc``,
        ``(b0 u)_(k-1)``): quantities of the size of ``y^(lambda)``, not of the outputs.
    """

    structure: str
    relative_degree: tuple
    s: tuple
    meas: tuple
    ref: tuple
    ua: tuple
    base: Program
    u: tuple
    d_hat: tuple
    sdot: tuple
    init: tuple
    singular: object
    singular_threshold: float
    no_correction: tuple
    uses_meas_last: bool
    uses_ref_in_update: bool
    state_doc: tuple
    meas_doc: tuple
    ref_doc: tuple
    x_next: object = None
    sample_time: object = None
    d_states: tuple = ()

    @property
    def nstate(self) -> int:
        return len(self.s)

    def init_expressions(self) -> tuple:
        """``s(0)`` as expressions of ``meas`` alone (the shared assignments inlined)."""
        if not self.init:
            return ()
        return tuple(Program(self.base.assignments, tuple(self.init)).pruned().inline())


def _rat(v) -> sp.Rational:
    return v if isinstance(v, sp.Rational) else sp.Rational(repr(float(v)))


def _syms(prefix: str, n: int) -> tuple:
    return tuple(sp.Symbol(f"{prefix}{i}", real=True) for i in range(n))


class Builder:
    """Symbols, documentation and shared assignments of one controller being built.

    Parameters
    ----------
    analysis : Analysis
    m_gains : sequence of sequence
        Outer-loop gains per output (eq. 6).
    realisation : {"applied_input", "paper"}
    """

    def __init__(self, analysis, *, m_gains, realisation: str):
        if realisation not in REALISATIONS:
            raise DesignError(f"ude realisation {realisation!r} is not one of {', '.join(REALISATIONS)}")
        self.analysis = analysis
        self.realisation = realisation
        self.m_gains = m_gains
        plant = analysis.plant
        self.plant = plant
        self.lams = analysis.relative_degree
        self.m = plant.m
        self.names = plant.output_names
        self.a_bar = [[_rat(v) for v in row] for row in analysis.ude_form.a_bar]
        self.B0 = sp.Matrix(self.m, self.m, [_rat(v) for row in analysis.ude_form.b0 for v in row])
        nref = sum(lam + 1 for lam in self.lams)
        self.ref = _syms("r", nref)
        self.ua = _syms("ua", self.m)
        ref_doc, roff, off = [], [], 0
        for i, lam in enumerate(self.lams):
            roff.append(off)
            for k in range(lam + 1):
                ref_doc.append(output_doc(plant, i, k, "reference for "))
            off += lam + 1
        self.ref_doc = tuple(ref_doc)
        self.roff = roff
        self.shared: list = []
        self.xoff = [sum(self.lams[:i]) for i in range(self.m)]

    def r_i(self, i: int, k: int):
        """``r_i^(k)``."""
        return self.ref[self.roff[i] + k]

    def assign(self, name: str, expr):
        """A shared assignment ``name = expr``; returns its symbol."""
        sym = sp.Symbol(name, real=True)
        self.shared.append((sym, sp.sympify(expr)))
        return sym

    def outer(self, i: int, ybar_i):
        """``v_i`` of eq. 6 from the controller's view ``ybar_i`` of ``y_i, ..., y_i^(lam-1)``."""
        lam = self.lams[i]
        errs = [self.assign(f"err{i}_{k}", self.r_i(i, k) - ybar_i[k]) for k in range(lam)]
        return self.assign(f"v{i}", self.r_i(i, lam) + sum(
            (self.m_gains[i][k] * errs[k] for k in range(lam)), sp.Integer(0)))

    def a_bar_times(self, i: int, ybar_i):
        """``a_bar_i . ybar_i`` (the known linear part of the UDE form, eq. 20)."""
        return sum((self.a_bar[i][k] * ybar_i[k] for k in range(self.lams[i])), sp.Integer(0))

    def measured_ude(self, ybars, v, known, *, tau, order):
        """UDE with measured ``ybar`` (eq. 24; order k of eq. 38).

        ``known(i)``: the model part ``a_bar ybar + (B0 u_applied)_i`` of ``y_i^(lam)``.
        ``z_1 = ybar_i,lam - xi_i``, ``z_j' = z_(j-1)``, ``d_hat = sum_j C(k,j)/tau^j z_j``
        realises the filter of eq. 38 (order ``k``; ``k = 1`` is eq. 15) as
        ``G_f/(1 - G_f) = sum_j C(k,j) (tau s)^-j`` acting on ``y^(lam) - xi'``.

        Returns
        -------
        (s, d_hat, sdot, init, state_doc)
        """
        s = tuple(sp.Symbol(f"s{j}", real=True) for j in range(sum(order)))
        d_list, f, init, doc = [], [], [], []
        pos = 0
        for i in range(self.m):
            k = order[i]
            z = [self.assign(f"z{i}", ybars[i][-1] - s[pos])] + list(s[pos + 1:pos + k])
            coef = [sp.Integer(comb(k, j)) / _rat(tau[i]) ** j for j in range(1, k + 1)]
            d_list.append(sum((c * zj for c, zj in zip(coef, z)), sp.Integer(0)))
            pos += k
        pos = 0
        for i in range(self.m):
            k = order[i]
            f.append(known(i) + d_list[i] if self.realisation == "applied_input" else v[i])
            for j in range(1, k):   # z_2' = z_1, z_(j+1)' = z_j
                f.append(sp.Symbol(f"z{i}", real=True) if j == 1 else s[pos + j - 1])
            init.append(ybars[i][-1])
            init.extend([sp.Integer(0)] * (k - 1))
            doc.append(f"UDE integrator xi for {self.names[i]} (eq. 24)")
            doc.extend(f"UDE filter state z{j + 1} for {self.names[i]} (eq. 38)" for j in range(1, k))
            pos += k
        return s, d_list, f, init, doc

    def ude_form_control(self, ybars, v, d_list) -> list:
        """``u = B0^-1 (v - a_bar ybar - d_hat)`` (eqs. 21, 28)."""
        Binv = self.B0.inv()
        rhs = sp.Matrix([v[i] - self.a_bar_times(i, ybars[i]) - d_list[i] for i in range(self.m)])
        return list(Binv * rhs)

    def measured_derivatives(self):
        """``meas`` = the output derivatives ``y_i, ..., y_i^(lam-1)`` (as ``iol_udem``):
        symbols, documentation and the per-output views ``ybar_i``."""
        meas = _syms("y", sum(self.lams))
        meas_doc = tuple(output_doc(self.plant, i, k) for i in range(self.m) for k in range(self.lams[i]))
        ybars = [list(meas[self.xoff[i]:self.xoff[i] + self.lams[i]]) for i in range(self.m)]
        return meas, meas_doc, ybars

    def finish(self, *, structure: str, s, meas, meas_doc, u, d_hat, sdot=(), init=(),
               state_doc=(), base: Program | None = None, singular=None, threshold: float = 0.0,
               no_correction=None, uses_meas_last: bool = False, x_next=None,
               sample_time: float | None = None, d_states=()) -> ControllerModel:
        """The :class:`ControllerModel` (the paper's realisation substituted; ``x_next``
        of a discrete-native structure turned into ``sdot = (x_next - s)/T``)."""
        base = Program((base.assignments if base is not None else ()) + tuple(self.shared), ())
        uses_ref = self.realisation == "paper"
        sdot = list(sdot)
        if uses_ref:
            # the paper's form: everything driven by the computed u (eqs. 24, 27)
            to_u = dict(zip(self.ua, u))
            sdot = [sp.sympify(e).xreplace(to_u) for e in sdot]
            if x_next is not None:
                x_next = [sp.sympify(e).xreplace(to_u) for e in x_next]
        if x_next is not None:
            Tq = _rat(sample_time)
            x_next = tuple(sp.sympify(e) for e in x_next)
            sdot = [(e - si) / Tq for e, si in zip(x_next, s)]
        return ControllerModel(
            structure=structure,
            relative_degree=tuple(self.lams),
            s=tuple(s),
            meas=tuple(meas),
            ref=self.ref,
            ua=self.ua,
            base=base,
            u=tuple(sp.sympify(e) for e in u),
            d_hat=tuple(sp.sympify(e) for e in d_hat),
            sdot=tuple(sp.sympify(e) for e in sdot),
            init=tuple(sp.sympify(e) for e in init),
            singular=singular,
            singular_threshold=float(threshold),
            no_correction=tuple((no_correction or {}).items()),
            uses_meas_last=uses_meas_last,
            uses_ref_in_update=uses_ref,
            state_doc=tuple(state_doc),
            meas_doc=tuple(meas_doc),
            ref_doc=self.ref_doc,
            x_next=x_next,
            sample_time=float(sample_time) if x_next is not None else None,
            d_states=tuple(d_states),
        )


# ------------------------------------------------------------------ estimator design
@dataclass(frozen=True)
class EstimatorRequest:
    """What a structure's estimator design gets for one output ``i``.

    Attributes
    ----------
    analysis : Analysis
    i, lam : int
        The output and its relative degree.
    a_bar : tuple of float
        The output's row of the UDE form's linear part (eq. 20).
    observer : dict or None
        The output's ``[design].observer`` table (None: not given).
    tau : float or None
        ``[design].ude.tau`` (None: not given).
    order : int
        ``[design].ude.order`` (1 when not given).
    outer_poles : tuple of complex
        The output's requested outer-loop poles.
    sample_time : float
    allow_unstable : bool
    where, where_ude : str
        ``"[design].observer"`` / ``"[design].ude"`` (with ``[i]`` for MIMO), for messages.
    warn : list of str
        Warnings of the design so far (appended to in order).
    discretization : str
        ``[design].discretization``; ``"exact"``: place the estimator on the sampled model
        (:mod:`ude_design.design.exact`).
    form : str or None
        ``[design].observer_form`` (observer structures): ``"current"`` or ``"predictive"``.
    """

    analysis: object
    i: int
    lam: int
    a_bar: tuple
    observer: object
    tau: object
    order: int
    outer_poles: tuple
    sample_time: float
    allow_unstable: bool
    where: str
    where_ude: str
    warn: list = field(default_factory=list)
    discretization: str = "euler"
    form: object = None

    @property
    def fastest_outer(self) -> float:
        return max(abs(p) for p in self.outer_poles)


@dataclass(frozen=True)
class Estimator:
    """A structure's estimator design for one output.

    Attributes
    ----------
    L : tuple
        Observer gains (eq. 27) or, for an ESO, its ``lam + 1`` gains; empty without.
    tau : float or None
        The UDE filter's time constant (None: the structure has none).
    order : int or None
        The UDE filter's order (None: the structure has none).
    requested, achieved : tuple of complex
        The estimator poles asked for, and the eigenvalues of the placed matrix.
    defaulted : bool
        True when the observer was not specified and a default was placed.
    implemented : bool
        True when the poles requested are the implemented estimator's (placed exactly).
    warnings : tuple of str
    """

    L: tuple = ()
    tau: object = None
    order: object = None
    requested: tuple = ()
    achieved: tuple = ()
    defaulted: bool = False
    implemented: bool = False
    warnings: tuple = ()


def _mode_radius(a_bar) -> float:
    """The largest |eigenvalue| of ``A_p`` (eq. 26): the plant's own modes in the UDE form."""
    lam = len(a_bar)
    if not lam or not any(a_bar):
        return 0.0
    Ap = np.zeros((lam, lam))
    for k in range(lam - 1):
        Ap[k, k + 1] = 1.0
    Ap[-1, :] = [float(v) for v in a_bar]
    return float(np.max(np.abs(np.linalg.eigvals(Ap))))


def default_bandwidth(req: EstimatorRequest) -> float:
    """The default estimator bandwidth ``w_o``: five times the fastest of the fastest
    outer-loop pole, the plant's own modes in the UDE form and the true plant's rate of
    variation in time (:func:`~ude_design.model.scales.time_variation_rate`: the
    estimator follows a disturbance that varies as fast as the plant does), exactly
    (not rounded: the gains and ``tau`` follow the documented formula to rounding)."""
    from ...model.scales import time_variation_rate
    w_o = 5.0 * max(req.fastest_outer, _mode_radius(req.a_bar),
                    time_variation_rate(req.analysis.plant))
    if not w_o > 0:
        raise DesignError(f"{req.where}: no default estimator bandwidth (five times the fastest "
                          "outer-loop pole or plant mode, and all of them are at 0 here); give the "
                          "observer's poles (--observer-poles)")
    return w_o


def check_stable_poles(poles, where: str, allow: bool, warn: list) -> None:
    """Refuse poles outside the open left half plane unless ``allow_unstable`` (then warn)."""
    bad = [p for p in poles if not p.real < 0]
    if not bad:
        return
    shown = ", ".join(f"{p.real:g}{p.imag:+g}j" if p.imag else f"{p.real:g}" for p in bad)
    many = len(bad) > 1
    what = ("zero poles" if many else "a zero pole") if all(p == 0 for p in bad) else (
        "unstable poles" if many else "an unstable pole")
    if not allow:
        raise DesignError(
            f"{where}: {shown} {'are' if many else 'is'} {what} (real part >= 0); poles must have "
            "negative real parts, "
            "or set allow_unstable = true in [design] (--allow-unstable) to design it anyway")
    warn.append(f"{where}: {shown} {'are' if many else 'is'} {what}; designed as asked "
                "(allow_unstable)")


def eig_sorted(M: sp.Matrix) -> tuple:
    """Eigenvalues of an exact matrix (30 digits to floats), sorted by real part."""
    if M.rows == 0:
        return ()
    vals = np.linalg.eigvals(np.array(M.evalf(30).tolist(), dtype=float))
    return tuple(sorted((complex(v) for v in vals), key=lambda z: (z.real, z.imag)))


# ------------------------------------------------------------------ the description
class Structure:
    """One controller structure, as every stage asks about it.

    Class attributes (override in a subclass)
    ------------------------------------------
    name : str
        The ``[design].structure`` value.
    summary : str
        One line: what it is, with the paper's equations.
    measures : {"states", "output_derivatives", "outputs"}
        What ``meas[]`` holds (:data:`MEASURES`).
    model : {"iol", "ude_form"}
        ``"iol"``: the nominal ``a(x)``, ``B(x)`` are inverted (eq. 4), ``d`` is the IOL
        uncertainty of eq. 9; ``"ude_form"``: ``a_bar``, ``b0`` of eq. 20, ``d`` of eq. 20.
    estimates_d : bool
        It computes ``d_hat``.
    ude_filter : bool
        Its estimate comes from a UDE filter with ``tau`` and ``order`` (eqs. 15, 38).
    observer : bool
        Its state holds estimates of the outputs and their derivatives (the
        measurement fallback is then the observer's prediction).
    discrete_native : bool
        Defined in discrete time: only the sampled stability sets exist.
    exact_design : bool
        It has a design on the sampled model (``discretization = "exact"``).
    default_discretization : str
        The ``[design].discretization`` a design that states none gets: ``exact``
        with an exact design, ``euler`` otherwise (``iol_tdc``).
    observer_keys : tuple of str
        Keys of ``[design].observer`` it accepts (empty: none).
    ude_keys : tuple of str
        Keys of ``[design].ude`` it accepts.
    """

    name = ""
    summary = ""
    measures = "outputs"
    model = "ude_form"
    estimates_d = True
    ude_filter = False
    observer = False
    discrete_native = False
    exact_design = False
    observer_keys: tuple = ()

    @property
    def default_discretization(self) -> str:
        return "exact" if self.exact_design else "euler"

    ude_keys: tuple = ("realisation",)
    #: How ``init()`` starts the controller (one line of the generated header).
    init_text = "the controller state from meas0."

    # -- what the other stages ask
    @property
    def meas_fallback(self) -> str:
        """What replaces a bad measurement in the C (``manifest.json``'s ``meas_fallback``)."""
        return "observer prediction" if self.observer else "last good measurement"

    def estimator(self, req: EstimatorRequest) -> Estimator:
        """The estimator of output ``req.i`` (gains, tau, order, poles)."""
        raise NotImplementedError

    def build(self, analysis, *, m_gains, L, tau, order, realisation: str,
              sample_time: float) -> ControllerModel:
        """The continuous controller model with the given exact gains."""
        raise NotImplementedError

    def eq36_block(self, design, i: int, Ac: np.ndarray, mg, a) -> np.ndarray | None:
        """Output ``i``'s block of the paper's eq. 36 (None: the paper has none for it).

        ``Ac``: the outer loop's companion matrix; ``mg``: its gains; ``a``: ``a_bar_i``.
        """
        return None

    def eq37_difference(self, n_eq36: int, n_implemented: int) -> str | None:
        """Why eq. 37 (``n_eq36`` states) and the implemented loop (``n_implemented``)
        differ, when the structure makes them differ."""
        return None

    def estimate_index(self, design, i: int, k: int) -> int | None:
        """Index in the controller state of the estimate of ``y_i^(k)`` (observers only)."""
        return None

    def rate_source(self, design, i: int):
        """The controller's view of ``y_i'``: ``("state", j)``, ``("meas", j)`` or None."""
        lam = design.analysis.relative_degree[i]
        if lam < 2:
            return None
        if self.observer:
            return ("state", self.estimate_index(design, i, 1))
        if self.measures == "output_derivatives":
            return ("meas", sum(design.analysis.relative_degree[:i]) + 1)
        return None

    def bandwidth_observer(self, w: float, lam: int):
        """The ``[design].observer`` table placing the estimator at bandwidth ``w``
        (None: no observer)."""
        return None

    def eso_equivalent(self, design) -> list | None:
        """Per output, the extended-state observer this estimator is (None: not one)."""
        return None

    def check_design(self, design_spec, analysis) -> None:
        """Refuse a specification the structure cannot realise (DesignError)."""
        return None

    def design_warnings(self, design) -> list:
        """Warnings about the designed estimator (section 5's guideline)."""
        return []

    def header_lines(self, design, gains: dict) -> list:
        """The estimator lines of the generated header's design block."""
        return []

    def text_lines(self, design, gains: dict, fmt) -> list:
        """The estimator lines of ``ude-design design``'s text."""
        return []

    def remedy_applies(self, design) -> bool:
        """Whether the ``implemented_poles`` remedy of a fragile design applies."""
        return False

    #: Tuning name -> what it sets, the way the structure's own community tunes it at a
    #: nominal estimator bandwidth ``w_o`` (``ude-design compare``); the first is the default.
    tunings: dict = {"default": "the plant file's settings"}

    def tuned(self, tuning: str, w_o: float, lam: int) -> tuple:
        """``(observer table or None, ude table)`` of one output for ``tuning`` at bandwidth
        ``w_o`` (rad/s); the caller checks ``tuning`` against :attr:`tunings`."""
        return None, {}

    def linear_controller_at(self, design, T: float):
        """The linearised controller at another sample time ``T`` (discrete-native
        structures, whose controller depends on ``T``); None otherwise."""
        return None

    def exact_linear_controller(self, design, T: float):
        """The linear controller of an exact discrete design (``discretization = "exact"``)
        redesigned at sample time ``T``, in the pseudo-continuous form ``s' = (x_next -
        s)/T`` (structures with :attr:`exact_design`)."""
        raise DesignError(f"{self.name} has no exact discrete design")

    def __repr__(self) -> str:
        return f"<structure {self.name}>"


def eso_text_lines(structure: Structure, design, fmt) -> list:
    """``ESO-equivalent (phi; ...): gains l = [...], poles ..., bandwidth ... rad/s`` per output."""
    lines = []
    for i, eq in enumerate(structure.eso_equivalent(design) or ()):
        name = design.plant.output_names[i]
        gains = ("gains l = [" + ", ".join(f"{v:.6g}" for v in eq["gains"]) + "], "
                 if eq.get("gains") is not None else "")
        poles = fmt([complex(*p) for p in eq["poles"]])
        lines.append(f"  ESO-equivalent ({name}; {eq['kind']}): {gains}poles {poles}, "
                     f"bandwidth {eq['bandwidth']:.6g} rad/{design.plant.time_unit}")
    return lines


def state_doc_of(plant, i: int, unit_k: int | None, text: str) -> str:
    """``text`` with the unit of ``y_i^(unit_k)`` appended when known."""
    if unit_k is None:
        return text
    du = output_unit(plant, i, unit_k)
    return text + (f" ({du})" if du else "")


def output_unit(plant, i: int, k: int = 0) -> str:
    """Unit of the ``k``-th derivative of output ``i`` ('' when the plant file gives none):
    the output's own ``[plant.units]`` entry, else its state's when the output is one."""
    o = plant.outputs[i]
    unit = plant.unit(str(plant.output_names[i]))
    if not unit and getattr(o, "is_Symbol", False):
        unit = plant.unit(str(o))
    if not unit or k == 0:
        return unit
    return f"{unit}/s" if k == 1 else f"{unit}/s^{k}"


def output_doc(plant, i: int, k: int = 0, prefix: str = "") -> str:
    """``"<prefix>phi, roll angle, derivative 1 (rad/s)"``."""
    name = plant.output_names[i]
    desc = dict(plant.descriptions).get(str(name), "")
    text = prefix + str(name) + (f", {desc}" if desc else "") + ("" if k == 0 else f", derivative {k}")
    unit = output_unit(plant, i, k)
    return text + (f" ({unit})" if unit else "")


def describe_state(plant, x) -> str:
    """``"phi, roll angle (rad)"``."""
    desc = dict(plant.descriptions).get(str(x), "")
    unit = dict(plant.units).get(str(x), "")
    text = str(x) + (f", {desc}" if desc else "")
    return text + (f" ({unit})" if unit else "")
