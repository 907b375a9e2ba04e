"""What ``ude-design tune`` varies, per structure (``docs/tune.md``, "Knobs").

A :class:`KnobSpace` holds the continuous knobs (each per output channel, on a log
or linear scale between bounds around the starting design's value) and the
categorical ones (filter order, sample time, discretisation, observer form), and
turns a point of the space into a ``[design]`` table (:meth:`KnobSpace.table`):

* ``observer_iol_udem`` with ``observer.poles`` (or ``time_constant``): the observer
  poles as the roots of ``(s^2 + 2 zeta w s + w^2)(s + w)^(lam - 2)`` (``lam >= 2``;
  ``s + w`` for ``lam = 1``), knobs ``observer_bandwidth`` ``w`` and
  ``observer_damping`` ``zeta``, and ``tau``;
* ``observer_iol_udem`` with ``observer.implemented_poles`` (or no observer table,
  whose default places them) and ``observer_iol_eso``: the ``lam + 1`` poles
  ``-w r^(j - lam/2)``, ``j = 0..lam`` (a geometric spread around ``w``; ``r = 1``
  is the repeated pole), knobs ``bandwidth`` and ``spread``;
* ``iol_ude``, ``iol_udem``: ``tau`` and the filter ``order`` (1 or 2);
* ``iol_tdc``: the sample time ``T``;
* ``iol``: nothing (refused).

Every value written to the table is rounded to 6 significant digits, so the table
the search judges is the one printed and written.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from ..design import structures
from ..errors import TuneError
from ..model.plantfile import thaw

__all__ = ["Knob", "KnobSpace", "knob_space", "observer_poles", "spread_poles", "round6"]

#: Bounds of a continuous knob around its start: a factor each way (log knobs).
SPAN = 8.0
DAMPING_BOUNDS = (0.5, 1.5)
SPREAD_BOUNDS = (1.0, 3.0)


def round6(v: float) -> float:
    return float(f"{float(v):.6g}")


def observer_poles(w: float, zeta: float, lam: int) -> list:
    """Roots of ``(s^2 + 2 zeta w s + w^2)(s + w)^(lam - 2)`` as plant-file poles
    (``[re, im]`` for a complex one, conjugates both listed); ``-w`` for ``lam = 1``."""
    if lam == 1:
        return [round6(-w)]
    if zeta < 1.0:
        re, im = round6(-zeta * w), round6(w * math.sqrt(1.0 - zeta * zeta))
        pair = [[re, im], [re, -im]]
    else:
        r = math.sqrt(zeta * zeta - 1.0)
        pair = [round6(-w * (zeta - r)), round6(-w * (zeta + r))]
    return pair + [round6(-w)] * (lam - 2)


def spread_poles(w: float, r: float, k: int) -> list:
    """``k`` real poles ``-w r^(j - (k-1)/2)``, ``j = 0..k-1``."""
    return [round6(-w * r ** (j - (k - 1) / 2.0)) for j in range(k)]


def _complex(p) -> complex:
    if isinstance(p, (list, tuple)):
        return complex(float(p[0]), float(p[1]))
    return complex(p)


@dataclass(frozen=True)
class Knob:
    """One knob: ``name`` on output ``channel`` (None: the whole design)."""

    name: str
    channel: int | None
    start: object
    lo: float = 0.0
    hi: float = 0.0
    scale: str = "log"            # log | linear | choice
    choices: tuple = ()
    unit: str = ""

    @property
    def label(self) -> str:
        return self.name if self.channel is None else f"{self.name}[{self.channel}]"

    def to_unit(self, v: float) -> float:
        """The knob's value mapped to [0, 1] (its search coordinate)."""
        if self.scale == "log":
            return (math.log(v) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))
        return (v - self.lo) / (self.hi - self.lo)

    def from_unit(self, u: float) -> float:
        u = min(max(u, 0.0), 1.0)
        if self.scale == "log":
            return math.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))
        return self.lo + u * (self.hi - self.lo)


@dataclass(frozen=True)
class KnobSpace:
    """The knobs of one design (module docstring) and the table of a point."""

    base: dict                      # the starting [design] table (thawed)
    structure: str
    kind: str                       # observer_poles | implemented | eso | filter | tdc
    lams: tuple
    continuous: tuple               # of Knob
    categorical: tuple = ()         # of Knob (scale "choice")
    notes: tuple = field(default=())

    def start(self) -> dict:
        return {k.label: k.start for k in self.continuous + self.categorical}

    def combos(self) -> list:
        """Every combination of the categorical knobs (``{label: value}``)."""
        if not self.categorical:
            return [{}]
        labels = [k.label for k in self.categorical]
        return [dict(zip(labels, vals))
                for vals in itertools.product(*[k.choices for k in self.categorical])]

    def table(self, point: dict) -> dict:
        """The ``[design]`` table at ``point`` (``{knob label: value}``; missing: start)."""
        vals = {**self.start(), **point}
        t = thaw(self.base)
        m = len(self.lams)

        def per(i, name):
            key = name if m == 1 and f"{name}[0]" not in vals else f"{name}[{i}]"
            return vals.get(key, vals.get(name))
        ude_old = t.get("ude")
        ude_list = ude_old if isinstance(ude_old, list) else [dict(ude_old or {}) for _ in range(m)]
        obs, ude = [], []
        for i, lam in enumerate(self.lams):
            u = dict(ude_list[i] if i < len(ude_list) else {})
            if self.kind == "observer_poles":
                obs.append({"poles": observer_poles(per(i, "observer_bandwidth"),
                                                    per(i, "observer_damping"), lam)})
                u["tau"] = round6(per(i, "tau"))
            elif self.kind == "implemented":
                obs.append({"implemented_poles": spread_poles(per(i, "bandwidth"),
                                                              per(i, "spread"), lam + 1)})
                u.pop("tau", None)
            elif self.kind == "eso":
                obs.append({"poles": spread_poles(per(i, "bandwidth"), per(i, "spread"), lam + 1)})
            elif self.kind == "filter":
                u["tau"] = round6(per(i, "tau"))
                u["order"] = int(per(i, "order"))
            ude.append(u)
        if obs:
            t["observer"] = obs[0] if m == 1 else obs
        if self.kind in ("observer_poles", "implemented", "filter") or ude_old is not None:
            ude = [u for u in ude]
            if any(ude):
                t["ude"] = ude[0] if m == 1 else ude
            else:
                t.pop("ude", None)
        t["structure"] = self.structure
        if "sample_time" in vals:
            t["sample_time"] = round6(vals["sample_time"])
        if "discretization" in vals:
            t["discretization"] = vals["discretization"]
        if "observer_form" in vals:
            t["observer_form"] = vals["observer_form"]
        return t


def _bounds(v: float, span: float = SPAN) -> tuple:
    return v / span, v * span


def knob_space(design, table, settings) -> KnobSpace:
    """The knobs of ``design`` (built from the ``[design]`` ``table``) under ``settings``.

    Raises
    ------
    TuneError
        For ``iol`` (nothing to tune), and for a ``[tune]`` list the structure
        cannot take (observer forms without an observer, ``exact`` for ``iol_tdc``).
    """
    st = structures.of(design)
    name = design.structure
    lams = tuple(design.analysis.relative_degree)
    m = len(lams)
    base = thaw(table)
    base["structure"] = name
    cont, cat, notes = [], [], []

    def ch(i):
        return None if m == 1 else i
    tu = design.plant.time_unit          # [plant].time_unit: the knobs' times and rates in it
    obs_t = base.get("observer")
    tables = obs_t if isinstance(obs_t, list) else [obs_t] * m
    if st.discrete_native and design.discretization != "exact":
        # a discrete-time scheme by definition (time-delay control): its knob is T
        kind = "tdc"
        T = design.sample_time
        cont.append(Knob("sample_time", None, T, *_bounds(T, 10.0), unit=tu))
    elif st.observer and "implemented_poles" in st.observer_keys and \
            (design.default_observer or any(isinstance(t, dict) and "implemented_poles" in t
                                             for t in tables)):
        kind = "implemented"
    elif st.observer and "implemented_poles" in st.observer_keys:
        kind = "observer_poles"
    elif st.observer:
        kind = "eso"
    elif st.ude_filter:
        kind = "filter"
    else:
        raise TuneError(f"[design].structure = {name!r} has nothing to tune: its only design is "
                        "the outer loop, which tune keeps as written; use iol_ude, iol_udem, "
                        "observer_iol_udem, observer_iol_eso or iol_tdc (--structure)")
    for i, lam in enumerate(lams):
        if kind == "observer_poles":
            req = [complex(p) for p in design.observer_requested[i]]
            w = float(np.prod(np.abs(req)) ** (1.0 / lam))
            zeta = 1.0
            if lam >= 2:
                two = sorted(req, key=lambda z: abs(z.imag), reverse=True)[:2]
                zeta = float(min(max(-(two[0] + two[1]).real / (2.0 * w), DAMPING_BOUNDS[0]),
                                 DAMPING_BOUNDS[1]))
                cont.append(Knob("observer_bandwidth", ch(i), w, *_bounds(w), unit=f"rad/{tu}"))
                cont.append(Knob("observer_damping", ch(i), zeta, *DAMPING_BOUNDS, scale="linear"))
            else:
                cont.append(Knob("observer_bandwidth", ch(i), w, *_bounds(w), unit=f"rad/{tu}"))
            tau = float(design.tau[i])
            cont.append(Knob("tau", ch(i), tau, *_bounds(tau), unit=tu))
        elif kind in ("implemented", "eso"):
            poles = [complex(p) for p in design.observer_requested[i]]
            mags = np.abs(poles)
            w = float(np.prod(mags) ** (1.0 / len(mags)))
            r = 1.0
            if len(mags) > 1 and np.all(np.abs([p.imag for p in poles]) < 1e-12 * w):
                r = float((mags.max() / mags.min()) ** (1.0 / (len(mags) - 1)))
            r = min(max(r, SPREAD_BOUNDS[0]), SPREAD_BOUNDS[1])
            cont.append(Knob("bandwidth", ch(i), w, *_bounds(w), unit=f"rad/{tu}"))
            cont.append(Knob("spread", ch(i), r, *SPREAD_BOUNDS, scale="linear"))
        elif kind == "filter":
            tau = float(design.tau[i])
            cont.append(Knob("tau", ch(i), tau, *_bounds(tau), unit=tu))
            order = int(design.order[i])
            cat.append(Knob("order", ch(i), order, scale="choice",
                            choices=tuple(sorted({1, 2, order}))))
    if settings.sample_times:
        if kind == "tdc":
            raise TuneError(f"[tune].sample_times: {name}'s sample time is its design knob "
                            "already (tune searches it); remove the list")
        choices = tuple(dict.fromkeys((design.sample_time,) + tuple(settings.sample_times)))
        cat.append(Knob("sample_time", None, design.sample_time, scale="choice", choices=choices,
                        unit=tu))
    if settings.discretizations:
        if kind == "tdc" and any(d != "euler" for d in settings.discretizations):
            raise TuneError(f"[tune].discretizations: {name} is Euler by definition; "
                            "remove the list")
        choices = tuple(dict.fromkeys((design.discretization,) + tuple(settings.discretizations)))
        cat.append(Knob("discretization", None, design.discretization, scale="choice",
                        choices=choices))
    if settings.observer_forms:
        if not st.observer:
            raise TuneError(f"[tune].observer_forms: {name} has no observer; remove the list")
        start = design.observer_form
        choices = tuple(dict.fromkeys((start,) + tuple(settings.observer_forms)))
        cat.append(Knob("observer_form", None, start, scale="choice", choices=choices))
    return KnobSpace(base=base, structure=name, kind=kind, lams=lams, continuous=tuple(cont),
                     categorical=tuple(cat), notes=tuple(notes))
