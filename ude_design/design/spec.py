"""Controller-observer design (eqs. 6, 15, 27-28, 38; MIMO section 6).

:func:`design` turns an :class:`~ude_design.model.analysis.Analysis` and a
:class:`DesignSpec` into a frozen :class:`Design`: exact gains, the requested and
achieved poles, the continuous controller model and its discrete step.

``DesignSpec.from_table`` reads a plant file's ``[design]`` table::

    structure = "observer_iol_udem"   # iol | iol_ude | iol_udem | observer_iol_udem
                                      # | observer_iol_eso | iol_tdc (docs/design.md)
    outer = { settling_time = 2.0, damping = 0.8 }  # or { poles = [...] } / { time_constant = 0.1 }
    observer = { poles = [-100.0, -100.0] }         # or { time_constant = 0.02 }
                                                    # or { implemented_poles = [...] } (see below)
    ude = { tau = 0.01, order = 1, realisation = "applied_input" }   # or "paper"
    known_linear = "jacobian"         # read by the analysis
    b0 = "nominal"                    # read by the analysis
    sample_time = 0.001
    discretization = "exact"          # exact | euler | tustin | zoh | rk4 (default: exact)
    observer_form = "current"         # current | predictive (observer structures)
    computation_delay = 0             # samples (0 or 1): 1 applies u_k at k+1
    saturation = { min = -10.0, max = 10.0 }        # optional

``outer``, ``observer`` and ``ude`` are one table for every output or a list of
tables, one per output in output order.

Defaults: ``structure = "observer_iol_udem"``, ``outer = {settling_time = 1, damping
= 0.8}``, ``order = 1``, ``sample_time = 0.001``, ``exact`` with the ``current``
observer form (``euler`` for ``iol_tdc``, a discrete-time scheme), no saturation. Without an
``observer`` table the *implemented* estimator is placed: ``implemented_poles`` all at
``-w_o`` with ``w_o`` five times the fastest of the outer poles' magnitudes, the plant's
modes and the true plant's rate of variation in time (observer and UDE
together, ``lambda + 1`` poles; ``tau`` follows). The paper's reading (eq. 37 places
``A_p - L C_p`` and ``tau`` separately) gives a fragile loop: its estimator
polynomial is ``s P_o(s) + beta_lam/tau``, not ``P_o(s)(s + 1/tau)``. When ``tau`` is
given or the filter order is above 1, the default is instead the observer poles at
``-w_o`` and ``tau = 1/w_o`` (observer and filter of equal bandwidth, the limit of
section 5's guideline). Explicit ``poles`` keep the paper's meaning.

``checks`` (``[design.checks]``) sets the thresholds of the fragility checks::

    [design.checks]
    gain_margin_db = 6          # either direction: how far the loop gain may rise, and fall
    phase_margin_deg = 30
    delay_margin_samples = 2    # in sample times
    min_damping = 0.2           # of every closed-loop eigenvalue (nominal plant)

``observer = { implemented_poles = [p_1, ..., p_(lam+1)] }`` (first-order filter
only) places the eigenvalues of the *implemented* estimator instead of eq. 37's:
with ``s det(sI - A_p + L C_p) + beta_lam/tau = prod (s - p_j)``, ``L`` comes from
the top ``lam`` coefficients and ``tau = beta_lam / t_0``.
"""

from __future__ import annotations

import copy
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

import numpy as np

from ..model.analysis import Analysis, UdeDesignWarning
from . import structures
from .controller import REALISATIONS, ControllerModel, build_controller
from .structures.base import EstimatorRequest, check_stable_poles as _check_stable_poles, \
    eig_sorted as _eig
from .discretize import METHODS
from . import limits
from ..errors import DesignError, require
from .reference import reference_poles
from .gains import companion, outer_gains, parse_pole, spec_polynomial
from ..model.plantfile import thaw

__all__ = ["DesignSpec", "Design", "design", "parse_pole_list", "PerOutput"]

_KNOWN_KEYS = {"structure", "outer", "observer", "ude", "known_linear", "b0", "sample_time",
               "discretization", "saturation", "checks", "allow_unstable", "reference",
               "observer_form", "computation_delay"}

#: ``[design.checks]``: thresholds of the fragility checks (see docs/design.md,
#: "What the verdict means"); the stability stage applies them.
#: ``[design].computation_delay`` values (samples).
DELAYS = (0, 1)

CHECK_DEFAULTS = {"gain_margin_db": 6.0, "phase_margin_deg": 30.0, "delay_margin_samples": 2.0,
                  "min_damping": 0.2}


#: A table of a plant file (``[design.outer]``, ...) or its Python equivalent.
Table = Mapping[str, Any]


class PerOutput(tuple):
    """One list of poles per output (``"-1,-2;-5"`` on the command line), told apart from
    one list for every output (a complex pole is itself a ``[re, im]`` list)."""


def parse_pole_list(text: str, option: str) -> list | PerOutput:
    """Poles from a command-line list such as ``"-2+1.5j,-2-1.5j"``.

    Parameters
    ----------
    text : str
        Comma-separated poles in Python's complex syntax; for a MIMO plant, one list
        per output separated by ``;`` (``"-1,-2;-5"``).
    option : str
        The option's name, for messages.

    Returns
    -------
    list or PerOutput
        Each pole as a number or ``[re, im]``, as a ``poles`` table holds them; with
        ``;``, a :class:`PerOutput` of such lists, one per output.

    Raises
    ------
    DesignError
        For an empty list, an empty entry or an entry that is not a finite number
        of at most :data:`~ude_design.design.gains.MAX_POLE_MAGNITUDE`.
    """
    if not isinstance(text, str) or not text.strip():
        raise DesignError(f"{option} needs at least one pole (e.g. {option}=-50,-50)")
    if ";" in text:
        return PerOutput(parse_pole_list(part, f"{option}[{i}]")
                         for i, part in enumerate(text.split(";")))
    out = []
    for j, part in enumerate(text.split(",")):
        part = part.strip()
        try:
            z = complex(part.replace(" ", ""))
        except ValueError:
            raise DesignError(f"{option}: {part!r} is not a number (use e.g. -50 or -2+1.5j)") from None
        value = [z.real, z.imag] if z.imag else z.real
        parse_pole(value, f"{option}[{j}]")     # finite, not huge
        out.append(value)
    return out


@dataclass(frozen=True)
class DesignSpec:
    """What the user asked for: the ``[design]`` table (module docstring), validated by :func:`design`.

    Make one directly, or from a plant file's table with :meth:`from_table`, and
    change it with :meth:`with_overrides` (the command line's options).

    Parameters
    ----------
    structure : str, default "observer_iol_udem"
        ``iol``, ``iol_ude``, ``iol_udem`` or ``observer_iol_udem``.
    outer : mapping or list of mappings, optional
        Outer-loop poles (eq. 6): ``{"poles": [...]}``, ``{"settling_time": ts,
        "damping": zeta}`` or ``{"time_constant": tc}``; one table for every output or
        one per output. Default ``{"settling_time": 1, "damping": 0.8}``.
    observer : mapping or list of mappings, optional
        Observer poles (eq. 27), as ``outer``, or ``{"implemented_poles": [...]}``;
        ``observer_iol_udem`` only. Default: the module docstring.
    ude : mapping or list of mappings, optional
        ``{"tau": s, "order": 1..6, "realisation": "applied_input" | "paper"}`` (eqs. 15, 38).
    sample_time : float, default 0.001
        Controller sample time (s), 1e-8 to 1e8.
    discretization : str, optional
        ``euler``, ``tustin``, ``zoh``, ``rk4`` (a continuous design emulated) or
        ``exact`` (designed on the sampled model, :mod:`ude_design.design.exact`).
        Default (None): the structure's
        (:attr:`~ude_design.design.structures.base.Structure.default_discretization`):
        ``exact`` for every structure with an exact design, ``euler`` for ``iol_tdc``.
    observer_form : str, optional
        ``current`` (the estimate corrected with ``y_k`` before ``u_k``) or
        ``predictive``; observer structures only. Default: ``current`` with
        ``exact``, ``predictive`` (the only form an emulation has) otherwise.
    computation_delay : int, default 0
        Samples between the measurement and the application of the ``u`` computed
        from it: 0 (``u_k`` applied at ``k``) or 1 (``u_k`` applied at ``k + 1``, as
        firmware does whose step ends after the tick). An ``exact`` design is designed on
        the model augmented with the delay (its pole at ``z = 0``); an emulated one does
        not know of it, and the analysis and the simulation include it.
    saturation : mapping, optional
        ``{"min": ..., "max": ...}``, a number or one per input each.
    checks : mapping, optional
        Thresholds of the fragility checks (``[design.checks]``).
    allow_unstable : bool, default False
        Accept outer or observer poles with a real part >= 0.
    reference : mapping, optional
        ``[design.reference]``: the setpoint filter of the generated reference
        generator (``docs/setpoint-filter.md``).
    overridden : tuple of (str, str), optional
        The tables :meth:`with_overrides` replaced and the option that did
        (``("outer", "--outer-poles")``): messages about them name the option. Not
        part of the design (ignored when specs are compared).

    Raises
    ------
    DesignError
        From :meth:`from_table` for a table that is not one or has unknown keys; the
        values themselves are checked by :func:`design` (the numeric limits of
        :mod:`ude_design.design.limits`).
    """

    structure: str = "observer_iol_udem"
    outer: Table | list | None = None
    observer: Table | list | None = None
    ude: Table | list | None = None
    sample_time: float = 0.001
    discretization: str | None = None    # None: the structure's default (exact; iol_tdc euler)
    saturation: Table | float | list | None = None
    checks: Table | None = None
    allow_unstable: bool = False
    reference: Table | None = None       # [design.reference]: the setpoint filter (codegen/refgen.py)
    observer_form: str | None = None     # current | predictive (None: the default of the method)
    computation_delay: int = 0           # samples: 0 or 1
    #: ``(table, option)`` pairs: the tables :meth:`with_overrides` replaced, so that
    #: messages about them name the option the user wrote (``"--outer-poles"``)
    overridden: tuple = field(default=(), compare=False)

    def __post_init__(self):
        # types strictly (allow_unstable="no" is not true), and the caller's tables
        # copied: mutating them afterwards must not change this spec's later designs
        au = self.allow_unstable
        if not isinstance(au, (bool, np.bool_)):
            raise DesignError(f"[design].allow_unstable must be true or false, got {au!r}")
        object.__setattr__(self, "allow_unstable", bool(au))
        for key in ("structure", "discretization"):
            v = getattr(self, key)
            if key == "discretization" and v is None:
                continue
            if not isinstance(v, str):
                raise DesignError(f"[design].{key} must be a string, got {v!r}")
        for key in ("outer", "observer", "ude", "saturation", "checks", "reference"):
            v = getattr(self, key)
            if v is not None:
                try:
                    object.__setattr__(self, key, copy.deepcopy(v))
                except Exception as exc:    # noqa: BLE001 - an uncopyable object is not a table
                    raise DesignError(f"[design].{key} must be a table of numbers and strings, "
                                      f"got {v!r} ({exc})") from None
        cd = self.computation_delay
        if isinstance(cd, (bool, np.bool_)) or not isinstance(cd, (int, np.integer)) \
                or int(cd) not in DELAYS:
            raise DesignError(f"[design].computation_delay must be 0 or 1 (samples), got {cd!r}")
        object.__setattr__(self, "computation_delay", int(cd))
        if not isinstance(self.overridden, tuple):
            raise DesignError(f"DesignSpec: overridden must be a tuple, got {self.overridden!r}")

    @staticmethod
    def from_table(table: Mapping | None, where: str = "[design]") -> "DesignSpec":
        if table is not None and not isinstance(table, Mapping):
            raise DesignError(f"{where} must be a table, got {table!r}")
        values = thaw(table or {})
        unknown = set(values) - _KNOWN_KEYS
        if unknown:
            raise DesignError(f"{where}: unknown key(s) {sorted(unknown)}; valid: {sorted(_KNOWN_KEYS)}")
        kw = {k: values[k] for k in ("structure", "outer", "observer", "ude", "sample_time",
                                     "discretization", "saturation", "checks", "allow_unstable",
                                     "reference", "observer_form", "computation_delay")
              if k in values}
        if not isinstance(kw.get("allow_unstable", False), bool):
            raise DesignError(f"{where}.allow_unstable must be true or false, "
                              f"got {kw['allow_unstable']!r}")
        return DesignSpec(**kw)

    def with_overrides(self, *, observer_poles: list | PerOutput | None = None,
                       outer_poles: list | PerOutput | None = None, tau: float | None = None,
                       sample_time: float | None = None, discretization: str | None = None,
                       structure: str | None = None,
                       implemented_poles: list | PerOutput | None = None,
                       allow_unstable: bool | None = None, observer_form: str | None = None,
                       computation_delay: int | None = None,
                       origin: str | None = None) -> "DesignSpec":
        """This spec with command-line style overrides (None: keep).

        ``observer_poles`` / ``implemented_poles`` / ``outer_poles`` are one list of
        poles for every output or, for a MIMO plant, a :class:`PerOutput` of such
        lists, one per output (what :func:`parse_pole_list` makes of ``"-1,-2;-5"``).
        ``observer_poles`` / ``implemented_poles`` replace the observer table (the
        latter places observer and UDE together, ``lambda + 1`` poles; ``tau``
        follows from them, so a ``tau`` of the spec is dropped). ``structure``
        applies first: the observer table of another kind of observer is dropped,
        the ``ude`` keys the new structure does not read, and the ``observer_form``
        of a structure without an observer.

        ``origin`` names where the overrides come from in messages about them
        (``"[[simulation.cases]] 'fig5'"`` gives ``... (set by [[simulation.cases]]
        'fig5' outer_poles)``); None: the command line's options (``--outer-poles``).
        """
        spec = self

        def label(key):
            return f"{origin} {key}" if origin else "--" + key.replace("_", "-")
        if allow_unstable is not None:
            spec = replace(spec, allow_unstable=allow_unstable)     # checked strictly
        if structure is not None:
            new = structures.get(structure, "--structure")
            old = structures.get(spec.structure) if spec.structure in structures.names() else None
            spec = replace(spec, structure=structure)
            # the observer and ude tables of another structure keep only what the new one
            # reads (explicit overrides below still apply, and are checked by design())
            if not new.observer_keys or old is None or old.observer_keys != new.observer_keys:
                spec = replace(spec, observer=None)
            if not new.observer:
                # the observer form of a structure without an observer (an explicit
                # observer_form below still applies, and is refused by design())
                spec = replace(spec, observer_form=None)
            if spec.ude is not None:
                def keep(u):
                    return {k: v for k, v in (u or {}).items() if k in new.ude_keys} or None
                ude = [keep(u) for u in spec.ude] if isinstance(spec.ude, list) else keep(spec.ude)
                spec = replace(spec, ude=ude)
        if observer_poles is not None and implemented_poles is not None:
            raise DesignError("give observer poles or implemented poles, not both")
        if observer_poles is not None:
            spec = replace(spec, observer=_pole_tables("poles", observer_poles),
                           overridden=spec.overridden + (("observer", label("observer_poles")),))
        if implemented_poles is not None:
            ude = spec.ude
            if isinstance(ude, list):
                ude = [{k: v for k, v in (u or {}).items() if k != "tau"} for u in ude]
            elif ude:
                ude = {k: v for k, v in ude.items() if k != "tau"}
            spec = replace(spec, observer=_pole_tables("implemented_poles", implemented_poles),
                           ude=ude,
                           overridden=spec.overridden + (("observer", label("implemented_poles")),))
        if outer_poles is not None:
            spec = replace(spec, outer=_pole_tables("poles", outer_poles),
                           overridden=spec.overridden + (("outer", label("outer_poles")),))
        if tau is not None:
            ude = spec.ude
            if isinstance(ude, list):
                ude = [dict(u, tau=tau) for u in ude]
            else:
                ude = dict(ude or {}, tau=tau)
            spec = replace(spec, ude=ude)
        if sample_time is not None:
            spec = replace(spec, sample_time=sample_time)
        if discretization is not None:
            spec = replace(spec, discretization=discretization)
        if observer_form is not None:
            spec = replace(spec, observer_form=observer_form)
        if computation_delay is not None:
            spec = replace(spec, computation_delay=computation_delay)
        return spec


@dataclass(frozen=True)
class Design:
    """A complete controller-observer design.

    Attributes
    ----------
    analysis : Analysis
    spec : DesignSpec
    structure : str
    m : tuple of tuple of sympy.Rational
        Outer-loop gains per output, ``(m_1..m_lam)`` (eq. 6).
    L : tuple of tuple of sympy.Rational
        Observer gains per output, ``(beta_1..beta_lam)`` (eq. 27); empty unless observer.
    tau : tuple of float
        UDE filter time constant per output (eq. 15).
    order : tuple of int
        UDE filter order per output (eq. 38).
    realisation : str
    sample_time : float
    discretization : str
    saturation : tuple or None
        ``(u_min, u_max)`` tuples, one entry per input.
    checks : dict
        Thresholds of the fragility checks (``[design.checks]``, defaults
        :data:`CHECK_DEFAULTS`).
    default_observer : bool
        True when the observer was not specified and the implemented estimator was
        placed by default (see the module docstring).
    default_discretization : bool
        True when ``[design].discretization`` was not stated and the structure's
        default (``exact``; ``euler`` for ``iol_tdc``) was taken.
    outer_requested, outer_achieved, observer_requested, observer_achieved : tuple
        Per output, poles (complex).
    controller : ControllerModel
    warnings : tuple of str
    observer_form : str or None
        ``"current"`` or ``"predictive"`` for the observer structures, None otherwise.
    implemented : tuple of bool
        Per output, whether the estimator's poles are the implemented estimator's
        (:attr:`~ude_design.design.structures.base.Estimator.implemented`).
    computation_delay : int
        ``[design].computation_delay`` (samples, 0 or 1): the ``u`` computed at ``k``
        is applied at ``k + computation_delay``.
    """

    analysis: Analysis = field(repr=False)
    spec: DesignSpec
    structure: str
    m: tuple
    L: tuple
    tau: tuple
    order: tuple
    realisation: str
    sample_time: float
    discretization: str
    saturation: object
    outer_requested: tuple
    outer_achieved: tuple
    observer_requested: tuple
    observer_achieved: tuple
    controller: ControllerModel = field(repr=False)
    warnings: tuple = ()
    checks: dict = field(default_factory=lambda: dict(CHECK_DEFAULTS))
    default_observer: bool = False
    observer_form: object = None
    implemented: tuple = ()
    default_discretization: bool = False
    computation_delay: int = 0

    @property
    def plant(self):
        return self.analysis.plant

    @property
    def name(self) -> str:
        return self.analysis.plant.name

    @property
    def structure_info(self):
        """The :class:`~ude_design.design.structures.base.Structure` of this design."""
        return structures.get(self.structure)

    @property
    def uses_observer(self) -> bool:
        """The controller state holds observer estimates of the outputs' derivatives."""
        return self.structure_info.observer

    @property
    def uses_ude(self) -> bool:
        """The estimate comes from a UDE filter (``tau``, ``order``; eqs. 15, 38)."""
        return self.structure_info.ude_filter

    @property
    def estimates_d(self) -> bool:
        """The controller computes ``d_hat``."""
        return self.structure_info.estimates_d

    def gains_dict(self) -> dict:
        uf = self.analysis.ude_form
        return {
            "m": [[float(v) for v in row] for row in self.m],
            "L": [[float(v) for v in row] for row in self.L],
            "tau": [float(t) for t in self.tau],
            "order": list(self.order),
            "b0": [list(r) for r in uf.b0],
            "a_bar": [list(r) for r in uf.a_bar],
        }


def _pole_tables(key: str, poles) -> dict | list:
    """``{key: poles}``, or one such table per output for :class:`PerOutput` lists."""
    if isinstance(poles, PerOutput):
        return [{key: list(p)} for p in poles]
    return {key: list(poles)}


@contextmanager
def _named_option(spec: DesignSpec, table: str, m: int):
    """Messages about a table set by a command-line option name that option, and for a
    MIMO plant given one list for every output, how to give one per output."""
    try:
        yield
    except DesignError as exc:
        options = [o for t, o in spec.overridden if t == table]
        if not options or not str(exc).startswith(f"[design].{table}"):
            raise
        opt = options[-1]
        value = getattr(spec, table)
        hint = ""
        if m > 1 and not isinstance(value, list) and opt.startswith("--"):
            hint = (f"; one list applies to every output, give one per output separated by "
                    f"';' (e.g. {opt}='-1,-2;-5')")
        raise DesignError(f"{exc} (set by {opt}{hint})") from None


def _per_channel(value, m: int, name: str) -> list:
    if isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value):
        if len(value) != m:
            raise DesignError(f"[design].{name} lists {len(value)} tables; the plant has {m} outputs")
        return [dict(v) for v in value]
    if value is None:
        return [None] * m
    if not isinstance(value, Mapping):
        raise DesignError(f"[design].{name} must be a table or a list of tables, got {value!r}")
    return [dict(value) for _ in range(m)]


def _positive_number(value, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) \
            or value <= 0:
        raise DesignError(f"{what} must be a positive number, got {value!r}")
    return float(value)


def design(analysis: Analysis, spec: DesignSpec | None = None) -> Design:
    """Gains, poles and the controller model for ``spec`` (defaults: module docstring).

    The one validation every verb shares: besides the specification itself, the
    numeric limits of :mod:`ude_design.design.limits` (finite poles of at most 1e8
    rad/s, stable unless ``allow_unstable``, times of 1e-8 to 1e8 s, finite plant
    numbers, a sample time the plant's growth allows, gains that hold their poles
    in double precision).

    Parameters
    ----------
    analysis : Analysis
        From :func:`ude_design.model.analysis.analyze`.
    spec : DesignSpec, optional
        What is asked for; defaults to ``DesignSpec()``.

    Returns
    -------
    Design
        Exact gains (eqs. 6, 27), filter constants (eqs. 15, 38), requested and
        placed poles and the controller model.

    Raises
    ------
    DesignError
        Invalid specification or one beyond the numeric limits, relative degree not
        defined at the operating point, singular ``B0``.

    Warns
    -----
    UdeDesignWarning
        An observer slower than the filter, a ``tau`` ignored, poles designed under
        ``allow_unstable`` (the texts are in ``Design.warnings``).
    """
    require(analysis, Analysis, "analysis", DesignError, "Analysis (from ude_design.model.analysis.analyze)")
    if spec is not None:
        require(spec, DesignSpec, "spec", DesignError, "DesignSpec")
    spec = spec or DesignSpec()
    plant = analysis.plant
    m = plant.m
    lams = analysis.relative_degree
    warn: list[str] = []
    structure = structures.get(spec.structure, "[design].structure")
    if not analysis.defined_at_operating_point:
        raise DesignError(
            "the relative degree is not defined at the operating point "
            f"(b(x0) = {analysis.b_at_operating_point}); choose another operating point")
    limits.check_plant_numbers(analysis)
    B0 = np.array(analysis.ude_form.b0, float)
    if structure.model == "ude_form" and \
            abs(np.linalg.det(B0)) <= 1e-12 * max(1.0, np.abs(B0).max()):
        if np.any(B0):
            raise DesignError(
                f"b0 = {B0.tolist()} is too small to invert (|det b0| <= 1e-12): rescale the "
                "input or the output (units), or give [design].b0 explicitly")
        raise DesignError(f"b0 = {B0.tolist()} is singular; give [design].b0 explicitly")
    T = limits.check_time(spec.sample_time, "[design].sample_time", analysis.plant.time_unit)
    limits.check_sampling(analysis, T)
    default_method = spec.discretization is None
    if default_method:
        # no discretization stated: the structure's own (exact, or euler for iol_tdc)
        spec = replace(spec, discretization=structure.default_discretization)
    if spec.discretization not in METHODS:
        raise DesignError(f"[design].discretization {spec.discretization!r} is not one of "
                          f"{', '.join(METHODS)}")
    structure.check_design(spec, analysis)
    exact = spec.discretization == "exact"
    if exact and not structure.exact_design:
        with_exact = [n for n in structures.names() if structures.get(n).exact_design]
        raise DesignError(f"[design].discretization = \"exact\" is not available for "
                          f"{spec.structure} (it has an exact discrete design for "
                          f"{', '.join(with_exact)}); choose euler, tustin, zoh or rk4")
    form = _observer_form(spec, structure)
    with _named_option(spec, "outer", m):
        outer_specs = _per_channel(spec.outer, m, "outer")
    with _named_option(spec, "observer", m):
        obs_specs = _per_channel(spec.observer, m, "observer")
    ude_specs = _per_channel(spec.ude, m, "ude")

    m_gains, out_req, out_ach = [], [], []
    for i, lam in enumerate(lams):
        o = outer_specs[i] or {"settling_time": 1.0, "damping": 0.8}
        where = "[design].outer" + (f"[{i}]" if m > 1 else "")
        with _named_option(spec, "outer", m):
            coeffs, req = spec_polynomial(o, lam, where)
            _check_stable_poles(req, where, spec.allow_unstable, warn)
            if exact:
                # a discrete state feedback on the sampled chain (design/exact.py). First the
                # continuous chain's gains held in double: where they cannot place the poles,
                # the sampled chain's (the same poles crowded at exp(lambda T) near z = 1) cannot
                # either, and the refusal comes before a sampled design of minutes
                cg = outer_gains(coeffs)
                limits.check_placed_poles(
                    req, np.concatenate([[1.0], limits.gain_floats(cg[::-1], where)]), cg, where)
                from .exact import outer_design
                a_out = (analysis.ude_form.a_bar[i] if structure.model == "ude_form"
                         else [0.0] * lam)
                mg, placed = outer_design([float(v) for v in a_out], req, T, where,
                                          analysis.plant.time_unit)
            else:
                mg = outer_gains(coeffs)
                limits.check_placed_poles(
                    req, np.concatenate([[1.0], limits.gain_floats(mg[::-1], where)]), mg, where)
        m_gains.append(mg)
        out_req.append(req)
        out_ach.append(placed if exact else _eig(companion([-v for v in mg])))

    realisations = set()
    implemented: list = []
    defaulted: list = []
    late: list = []
    taus, orders, Ls, obs_req, obs_ach = [], [], [], [], []
    for i, lam in enumerate(lams):
        u = ude_specs[i] or {}
        where = "[design].ude" + (f"[{i}]" if m > 1 else "")
        extra = set(u) - {"tau", "order", "realisation"}
        if extra:
            raise DesignError(f"{where}: unknown key(s) {sorted(extra)}; valid: tau, order, realisation")
        foreign = sorted(set(u) - set(structure.ude_keys))
        if foreign:
            raise DesignError(f"{where}: {', '.join(foreign)} do{'es' if len(foreign) == 1 else ''} "
                              f"not apply to {spec.structure} (it has no UDE filter); valid: "
                              f"{', '.join(structure.ude_keys)}")
        order = u.get("order", 1)
        if isinstance(order, bool) or not isinstance(order, int) or not 1 <= order <= 6:
            raise DesignError(f"{where}.order must be an integer 1..6, got {order!r}")
        real = u.get("realisation", "applied_input")
        if real not in REALISATIONS:
            raise DesignError(f"{where}.realisation {real!r} is not one of {', '.join(REALISATIONS)}")
        realisations.add(real)
        ob = obs_specs[i]
        where_o = "[design].observer" + (f"[{i}]" if m > 1 else "")
        if ob is not None and spec.observer is not None and not structure.observer_keys:
            with_obs = [n for n in structures.names() if structures.get(n).observer_keys]
            raise DesignError(f"[design].observer applies to {', '.join(with_obs)} only "
                              f"(structure is {spec.structure})")
        with _named_option(spec, "observer", m):
            est = structure.estimator(EstimatorRequest(
                analysis=analysis, i=i, lam=lam, a_bar=tuple(analysis.ude_form.a_bar[i]),
                observer=ob, tau=u.get("tau"), order=order, outer_poles=tuple(out_req[i]),
                sample_time=T, allow_unstable=spec.allow_unstable, where=where_o,
                where_ude=where, warn=warn, discretization=spec.discretization, form=form))
        implemented.append(bool(est.implemented))
        if structure.observer_keys:
            Ls.append(est.L)
            obs_req.append(est.requested)
            obs_ach.append(est.achieved)
        if est.defaulted:
            defaulted.append(i)
        if est.tau is not None:
            taus.append(est.tau)
        if est.order is not None:
            orders.append(est.order)
        late.extend(est.warnings)
    if len(realisations) > 1:
        raise DesignError("[design].ude.realisation must be the same for every output")
    realisation = realisations.pop() if realisations else "applied_input"

    saturation = _saturation(spec.saturation, plant)
    warn.extend(late)

    checks = _checks_table(spec.checks)
    reference_poles(spec.reference, lams, out_ach, plant.output_names)  # [design.reference]
    controller = build_controller(analysis, spec.structure, m_gains=m_gains, L=Ls, tau=taus,
                                  order=orders, realisation=realisation, sample_time=T,
                                  discrete={"form": form, "delay": spec.computation_delay}
                                  if exact else None)
    for text in warn:
        warnings.warn(text, UdeDesignWarning, stacklevel=2)
    return Design(
        analysis=analysis, spec=spec, structure=spec.structure,
        m=tuple(tuple(g) for g in m_gains), L=tuple(tuple(g) for g in Ls),
        tau=tuple(taus), order=tuple(orders), realisation=realisation,
        sample_time=T, discretization=spec.discretization, saturation=saturation,
        outer_requested=tuple(out_req), outer_achieved=tuple(out_ach),
        observer_requested=tuple(obs_req), observer_achieved=tuple(obs_ach),
        controller=controller, warnings=tuple(warn), checks=checks,
        default_observer=bool(defaulted), observer_form=form,
        default_discretization=default_method,
        implemented=tuple(implemented), computation_delay=spec.computation_delay,
    )


def _observer_form(spec: DesignSpec, structure) -> str | None:
    """``[design].observer_form`` validated; its default (None without an observer)."""
    form = spec.observer_form
    if form is None:
        if not structure.observer:
            return None
        return "current" if spec.discretization == "exact" else "predictive"
    from .exact import FORMS
    if form not in FORMS:
        raise DesignError(f"[design].observer_form {form!r} is not one of {', '.join(FORMS)}")
    if not structure.observer:
        with_obs = [n for n in structures.names() if structures.get(n).observer]
        raise DesignError(f"[design].observer_form applies to the observer structures "
                          f"({', '.join(with_obs)}); {spec.structure} has no observer")
    if form == "current" and spec.discretization != "exact":
        raise DesignError(f"[design].observer_form = \"current\" needs discretization = "
                          f"\"exact\" (the current form corrects with y_k through the discrete "
                          f"observer's gain; {spec.discretization} emulates the continuous observer, "
                          "whose form is predictive)")
    return form


def _checks_table(value) -> dict:
    """``[design.checks]`` validated, defaults filled in."""
    out = dict(CHECK_DEFAULTS)
    if value is None:
        return out
    if not isinstance(value, Mapping):
        raise DesignError(f"[design.checks] must be a table, got {value!r}")
    bad = set(value) - set(CHECK_DEFAULTS)
    if bad:
        raise DesignError(f"[design.checks]: unknown key(s) {sorted(bad)}; valid: {sorted(CHECK_DEFAULTS)}")
    for k, v in value.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
            raise DesignError(f"[design.checks].{k} must be a number >= 0, got {v!r}")
        if k == "min_damping" and v >= 1:
            raise DesignError(f"[design.checks].min_damping must be below 1, got {v!r}")
        out[k] = float(v)
    return out


def _saturation(value, plant):
    if value is None:
        return None
    m = plant.m
    if not isinstance(value, Mapping) or set(value) - {"min", "max"} or not {"min", "max"} <= set(value):
        raise DesignError(f"[design].saturation must be {{ min = ..., max = ... }}, got {value!r}")

    def vec(v, key):
        vals = v if isinstance(v, list) else [v] * m
        if len(vals) != m or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in vals):
            raise DesignError(f"[design].saturation.{key} must be a number or {m} numbers, got {v!r}")
        return tuple(float(x) for x in vals)

    lo, hi = vec(value["min"], "min"), vec(value["max"], "max")
    if any(not lo_i < hi_i for lo_i, hi_i in zip(lo, hi)):
        raise DesignError(f"[design].saturation needs min < max, got {value!r}")
    return tuple(zip(lo, hi))
