"""Stability analysis, side by side (eqs. 36-37 and the loop as implemented).

1. ``paper_eq36``: the error-dynamics matrix of eq. 36 (blocks ``A_p - B_p K_p``,
   ``A_p - L C_p``, the filter), per output; its eigenvalues are eq. 37's.
2. ``implemented``: the exact linearisation of the loop the controller realises,
   with the plant in the UDE form (eqs. 20, 26; ``d`` exogenous);
   ``implemented_true_plant``: the same controller closed around the true plant
   linearised at the operating point (``t = 0``), where ``d`` may depend on the
   state (SRV02).
3. ``discrete``: the sampled-data loop at the design's sample time: the
   controller by its discretisation (:mod:`ude_design.design.discretize`), the plant
   (UDE form) sampled exactly (ZOH); ``u_k = kappa(s_k, y_k, r_k)`` held over the
   sample, ``s_(k+1) = Phi(s_k, y_k, r_k, u_k)``. Also the largest stable sample
   time of each method (searched from 1e-7 s upwards, up to 1e4 s) and the
   recommended sample time: the largest value of the 1-2-5 series at which every
   discrete eigenvalue mapped back (``ln z / T``) is within 10 % of its continuous
   counterpart (matched one to one). A cluster of ``k`` continuous eigenvalues
   (within 5 % of each other: repeated poles, the default placement) is compared by
   its centroid, within 10 %, and each member within ``0.1^(1/k)`` of the centroid's
   magnitude: a perturbation that moves a simple eigenvalue by ``e`` moves a
   ``k``-fold one by ``e^(1/k)``, so the members of a repeated pole split apart at
   sample times where the loop's response has hardly changed (the default design
   of an inverted pendulum, with the estimator at -w_o x 3, matched one by one,
   would be recommended 1e-5 s against a largest stable 0.015 s).
4. Margins at the plant input (nominal plant; loop broken at one input with the
   controller's internal ``u_applied = u`` closed; other inputs closed), the peaks
   of the sensitivity and complementary sensitivity, and the noise gain: the peak
   over frequency of the gain from measurement noise to ``u``. The headline ones
   (``Stability.margins``, the checks) are the sampled loop's, on ``z = e^(j w T)``
   up to the Nyquist frequency ``pi/T``; the continuous loop's are beside them
   (``Stability.margins_continuous``). Crossings are refined by Brent's method
   (:mod:`ude_design.design.scalar`); the peaks are certified exact by the
   Hamiltonian level-set test (:mod:`ude_design.design.hinf`).

The implemented estimator of ``observer_iol_udem`` has the characteristic
polynomial ``s det(sI - A_p + L C_p) + beta_lam/tau`` (order 1), not
``det(sI - A_p + L C_p)(s + 1/tau)``: eq. 35 assumes the UDE sees the true
derivatives, while it sees the observer's.
"""

from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ..errors import DesignError, require
from ..model.analysis import UdeDesignWarning
from . import structures
from .assignment import min_cost_assignment
from .discretize import EMULATIONS, each_matrix, expm_scaled_each, numeric_pair_each
from .hinf import peak_gain
from .scalar import brent_minimum, brent_root
from .equilibrium import ControllerFunctions, LoopPoint, loop_equilibrium

if TYPE_CHECKING:
    import control

    from .spec import Design
from .linear import (closed_loop, linear_controller, linear_controller_at, linear_plant,
                     linear_plant_at)

__all__ = ["Stability", "analyze_stability", "margins_entry", "margins_label", "margins_text",
           "MARGIN_KEYS", "UNSTABLE_MARGINS", "paper_eq36_matrix", "discrete_closed_loop",
           "series_125", "loop_verdict", "LoopVerdict", "SET_LABELS", "VERDICT_SETS",
           "DEFAULT_CHECKS", "tracking_bandwidth"]


#: Every eigenvalue set, in display order, with the one label used everywhere
#: (text, report, figures). JSON keys are the dict keys.
SET_LABELS = {
    "paper_eq36": "eq. 37 (paper)",
    "implemented": "implemented, d exogenous",
    "implemented_nominal_plant": "implemented, nominal plant",
    "implemented_true_plant": "implemented, true plant",
    "discrete": "sampled, d exogenous",
    "discrete_nominal_plant": "sampled, nominal plant",
    "discrete_true_plant": "sampled, true plant",
}

#: The sets the verdict rests on (the others explain it).
VERDICT_SETS = ("implemented_nominal_plant", "discrete_nominal_plant",
                "implemented_true_plant", "discrete_true_plant")

#: Default thresholds of the fragility checks (``[design.checks]``).
DEFAULT_CHECKS = {"gain_margin_db": 6.0, "phase_margin_deg": 30.0, "delay_margin_samples": 2.0,
                  "min_damping": 0.2}


@dataclass(frozen=True)
class Stability:
    """Result of :func:`analyze_stability` (eigenvalues sorted by real part).

    Attributes
    ----------
    paper_eq36, implemented, implemented_nominal_plant, implemented_true_plant : tuple of complex
        Continuous-time eigenvalue sets (rad/s); see :data:`SET_LABELS`.
    discrete, discrete_nominal_plant, discrete_true_plant : tuple of complex
        Sampled-data eigenvalues (z-plane) at the design's sample time.
    stable : dict
        Per set key, whether it is stable.
    max_stable_sample_time : dict
        Per discretisation method, the largest stable sample time of the nominal-plant loop (s).
    recommended_sample_time : float or None
    margins : dict
        The sampled loop's, at the plant input, nominal plant (:func:`margins_entry`):
        ``loop`` (``"sampled"``), ``method``, ``observer_form``, ``computation_delay``,
        ``sample_time``, ``defined`` (False for an unstable loop, with ``reason``) and,
        when defined, ``gain_db`` (how far the loop gain may rise), ``gain_reduction_db``
        (how far it may fall), ``phase_deg``, ``delay_s`` (None: infinite),
        ``peak_sensitivity``, ``peak_complementary_sensitivity``, ``noise_gain``.
    margins_continuous : dict or None
        The same for the continuous-time loop (``loop = "continuous"``); None where no
        continuous loop exists (``iol_tdc``, an exact discrete design).
    checks : tuple of dict
        The fragility checks: ``{"name", "value", "threshold", "passed", "message"}``.
    true_plant_point : LoopPoint
        Where the loop with the true plant rests (``found``, ``frozen``, ``note``).
    remedy : dict or None
        When the observer-UDE interaction makes the design fragile: the
        ``observer = { implemented_poles = [...] }`` table that places the implemented
        estimator at the requested bandwidth, with its margins.
    not_defined : dict
        Set key -> why the set does not exist for this structure (its eigenvalues and
        ``stable`` entry are then None): eq. 37 for a structure the paper's eq. 36 does
        not describe, the continuous-time sets of a discrete-native structure.
    notes, warnings : tuple of str
    """

    paper_eq36: tuple | None
    implemented: tuple | None
    implemented_true_plant: tuple
    discrete: tuple
    stable: dict
    max_stable_sample_time: dict
    recommended_sample_time: float | None
    margins: dict
    notes: tuple
    warnings: tuple
    implemented_nominal_plant: tuple = ()
    discrete_nominal_plant: tuple = ()
    discrete_true_plant: tuple = ()
    checks: tuple = ()
    true_plant_point: LoopPoint | None = None
    remedy: dict | None = None
    not_defined: dict = field(default_factory=dict)
    margins_continuous: dict | None = None
    matrices: dict = field(repr=False, default_factory=dict)

    @property
    def verdict_sets(self) -> tuple:
        """The set keys whose instability FAILs the verdict (true-plant sets of a
        time-varying or equilibrium-less true plant only warn)."""
        p = self.true_plant_point
        keys: tuple[str, ...] = VERDICT_SETS
        if p is not None and (p.frozen or not p.found):
            keys = ("implemented_nominal_plant", "discrete_nominal_plant")
        return tuple(k for k in keys if self.stable.get(k) is not None)

    def eigenvalue_sets(self) -> dict:
        """``{key: eigenvalues}`` for every set, in :data:`SET_LABELS` order."""
        return {k: getattr(self, k) for k in SET_LABELS}

    def verdict(self) -> tuple[str, list]:
        """``("PASS" | "WARN" | "FAIL", reasons)`` of the linear analysis alone."""
        fail, warn = [], []
        p = self.true_plant_point
        for key in VERDICT_SETS:
            if self.stable.get(key, True) is not False:
                continue
            label = SET_LABELS[key]
            if key in self.verdict_sets:
                fail.append(f"{label}: unstable (max {_worst_text(key, getattr(self, key))})")
            else:
                why = "frozen at t = 0" if p is not None and p.frozen else "no equilibrium found"
                warn.append(f"{label} ({why}): unstable; the simulation judges this plant")
        if p is not None and not p.found:
            warn.append(f"true plant: {p.note}")
        for c in self.checks:
            if not c["passed"]:
                warn.append(c["message"])
        if self.remedy and (fail or warn):
            (fail if fail else warn).append("remedy: " + self.remedy["message"])
        if fail:
            return "FAIL", fail + warn
        return ("WARN" if warn else "PASS"), warn

    def to_dict(self) -> dict:
        def pairs(vals):
            if vals is None:
                return None
            return [[float(z.real), float(z.imag)] for z in vals]
        level, reasons = self.verdict()
        p = self.true_plant_point
        return {
            "eigenvalues": {k: pairs(v) for k, v in self.eigenvalue_sets().items()},
            "stable": dict(self.stable),
            "set_labels": dict(SET_LABELS),
            "not_defined": dict(self.not_defined),
            "verdict_sets": list(self.verdict_sets),
            "true_plant_equilibrium": None if p is None else {
                "found": p.found, "frozen_at_t0": p.frozen, "x": list(p.x), "u": list(p.u),
                "note": p.note},
            "max_stable_sample_time": dict(self.max_stable_sample_time),
            "recommended_sample_time": self.recommended_sample_time,
            "margins": dict(self.margins),
            **({} if self.margins_continuous is None else
               {"margins_continuous": dict(self.margins_continuous)}),
            "checks": [dict(c) for c in self.checks],
            "remedy": self.remedy,
            "linear_verdict": {"verdict": level, "reasons": reasons},
            "notes": list(self.notes),
        }


def _worst_text(key: str, vals) -> str:
    if not vals:
        return "-"
    if key.startswith("discrete"):
        return f"|z| = {_near(max(abs(z) for z in vals), 1.0)}"
    z = max(vals, key=lambda v: v.real)
    return f"Re = {z.real:.4g} at {z.real:.4g}{z.imag:+.4g}j"


def _near(value: float, limit: float, sig: int = 3) -> str:
    """``value`` with ``sig`` significant digits of its distance from ``limit``, at least
    ``sig + 1`` in all (``|z| = 1.000286``, not ``1``: the digits that say why)."""
    gap = abs(value - limit)
    if not (math.isfinite(value) and gap > 0):
        return f"{value:.{sig + 1}g}"
    lead = math.floor(math.log10(abs(value))) if value else 0
    digits = max(sig + 1, lead - math.floor(math.log10(gap)) + sig)
    return f"{value:.{min(digits, 17)}g}"


def _sorted(vals) -> tuple:
    return tuple(sorted((complex(v) for v in vals), key=lambda z: (round(z.real, 9), z.imag)))


def paper_eq36_matrix(design) -> np.ndarray | None:
    """Eq. 36 as the paper states it, block-diagonal over the outputs.

    Returns
    -------
    numpy.ndarray or None
        None for a structure the paper's eq. 36 does not describe (``observer_iol_eso``,
        ``iol_tdc``): each structure gives its own block
        (:meth:`~ude_design.design.structures.base.Structure.eq36_block`), and for an
        exact discrete design (eq. 36 is the continuous-time loop).
    """
    st = structures.of(design)
    if getattr(design, "discretization", None) == "exact":
        return None
    blocks = []
    for i, lam in enumerate(design.analysis.relative_degree):
        mg = [float(v) for v in design.m[i]]
        a = list(design.analysis.ude_form.a_bar[i])
        Ac = np.zeros((lam, lam))
        for k in range(lam - 1):
            Ac[k, k + 1] = 1.0
        Ac[lam - 1, :] = [-v for v in mg]
        block = st.eq36_block(design, i, Ac, mg, a)
        if block is None:
            return None
        blocks.append(block)
    return scipy.linalg.block_diag(*blocks)


def discrete_closed_loop(ctrl, plant, T: float, method: str, delay_samples: int = 0) -> np.ndarray:
    """The sampled-data loop matrix on ``[x_k; s_k]`` (module docstring, item 3).

    ``delay_samples = k > 0``: the plant receives the control computed ``k``
    samples earlier (``z^-k`` on u); the state gains the ``k`` held controls
    ``[u_(k-1); ...; u_(k-d)]``. The controller's own ``u_applied`` is the control
    it computed (it does not see the delay).
    """
    return discrete_closed_loop_each(ctrl, plant, [T], method, delay_samples)[0]


def discrete_closed_loop_each(ctrl, plant, Ts, method: str, delay_samples: int = 0) -> np.ndarray:
    """:func:`discrete_closed_loop` at every sample time of ``Ts``, stacked
    ``(len(Ts), N, N)``."""
    n, nu = plant.B.shape
    ns = ctrl.A.shape[0]
    M = plant.M
    Phi, Gam, Ak, Bk = _sampled_parts_each(ctrl, plant, Ts, method)
    K = Phi.shape[0]
    k = int(delay_samples)
    if k <= 0:
        top = np.concatenate([Phi + Gam @ ctrl.Dm @ M, Gam @ ctrl.C], axis=2)
        bot = np.concatenate([Bk @ M, Ak], axis=2)
        return np.concatenate([top, bot], axis=1)
    N = n + ns + k * nu
    D = np.zeros((K, N, N))
    ub = n + ns                                   # u_(k-1) starts here; u_(k-d) is the last block
    D[:, :n, :n] = Phi
    D[:, :n, ub + (k - 1) * nu:ub + k * nu] = Gam
    D[:, n:n + ns, :n] = Bk @ M
    D[:, n:n + ns, n:n + ns] = Ak
    D[:, ub:ub + nu, :n] = ctrl.Dm @ M            # the new control u_k
    D[:, ub:ub + nu, n:n + ns] = ctrl.C
    for j in range(1, k):                         # shift the held controls
        D[:, ub + j * nu:ub + (j + 1) * nu, ub + (j - 1) * nu:ub + j * nu] = np.eye(nu)
    return D


def _loop_scaling(ctrl, plant, delay_samples: int = 0) -> np.ndarray:
    """The diagonal change of units ``[x; s; held u]`` in which the sampled loop's
    eigenvalues are computed: LAPACK's balancing of the continuous loop (powers of 2,
    exact), the held controls scaled as the terms that make them. A loop in SI units
    whose entries span 40 orders (a MEMS actuator) otherwise has sampled eigenvalues
    near 1 computed to 1e-4 only, not to rounding."""
    import scipy.linalg
    Acl = closed_loop(ctrl, plant)
    N = Acl.shape[0]
    d = np.ones(N)
    if N and np.all(np.isfinite(Acl)):
        _, (d, _perm) = scipy.linalg.matrix_balance(Acl, permute=False, separate=True)
    k = int(delay_samples)
    if k > 0:
        K = np.hstack([ctrl.Dm @ plant.M, ctrl.C])
        du = np.abs(K) @ d if K.size else np.ones(plant.B.shape[1])
        du = np.where((du > 0) & np.isfinite(du), du, 1.0)
        d = np.concatenate([d, np.tile(du, k)])
    return d


def sampled_eigvals(ctrl, plant, T: float, method: str, delay_samples: int = 0, *,
                    scaling: np.ndarray | None = None) -> np.ndarray:
    """The eigenvalues of :func:`discrete_closed_loop`, computed in the units of
    :func:`_loop_scaling` (a similarity: the same eigenvalues, to rounding; ``scaling``:
    that function's answer for this loop, which does not depend on ``T``, given by a
    caller that asks at many sample times). A loop whose matrix is not finite (the
    plant's exponential overflowed) gives ``[inf]``."""
    return sampled_eigvals_each(ctrl, plant, [T], method, delay_samples, scaling=scaling)[0]


def sampled_eigvals_each(ctrl, plant, Ts, method: str, delay_samples: int = 0, *,
                         scaling: np.ndarray | None = None) -> list:
    """:func:`sampled_eigvals` at every sample time of ``Ts``: one stacked exponential and
    one stacked eigenvalue call for the whole scan."""
    with np.errstate(over="ignore", invalid="ignore"):
        D = discrete_closed_loop_each(ctrl, plant, Ts, method, delay_samples)
    if not D.shape[1]:
        return [np.zeros(0, complex) for _ in range(D.shape[0])]
    ok = np.all(np.isfinite(D), axis=(1, 2))
    d = _loop_scaling(ctrl, plant, delay_samples) if scaling is None else scaling
    out = [np.array([np.inf], complex)] * D.shape[0]
    idx = np.flatnonzero(ok)
    if not idx.size:
        return out
    # a loop LAPACK cannot solve (far past the stable range, entries near overflow) is
    # NaN alone; the others keep their spectra
    z = each_matrix(np.linalg.eigvals, D[idx] * d[None, None, :] / d[None, :, None],
                    np.array([np.nan], complex))
    for i, zi in zip(idx, z):
        out[i] = zi
    return out


def _radius(z) -> float:
    """The spectral radius of the eigenvalues ``z`` (0 for none)."""
    return float(np.max(np.abs(z))) if np.size(z) else 0.0


def _sampled_rho(ctrl, plant, T: float, method: str, delay_samples: int = 0, *,
                 scaling: np.ndarray | None = None) -> float:
    return _radius(sampled_eigvals(ctrl, plant, T, method, delay_samples, scaling=scaling))


def loop_rates(ctrl, plant) -> tuple[float, float]:
    """``(lowest, highest)`` nonzero rates of a loop (rad per time unit): the eigenvalue
    magnitudes of the plant, the controller and the continuous loop closed with them.

    The frequency grids and the sample-time searches span these, so they follow the
    plant in any units and at any speed (a 1 us MEMS loop, a process in minutes).
    """
    mags = []
    for M in ((plant.A,) if ctrl is None else (plant.A, ctrl.A, closed_loop(ctrl, plant))):
        if M.size and np.all(np.isfinite(M)):
            mags.extend(np.abs(np.linalg.eigvals(M)))
    mags = np.array([v for v in mags if np.isfinite(v)])
    top = float(mags.max()) if mags.size else 0.0
    mags = mags[mags > 1e-9 * top] if top > 0 else mags[:0]
    if not mags.size:
        return 1.0, 1.0
    return float(mags.min()), float(mags.max())


def _per_decade(lo: float, hi: float, per: int) -> np.ndarray:
    """A log grid from ``lo`` to ``hi`` with ``per`` points a decade."""
    n = max(2, int(np.ceil(np.log10(hi / lo) * per)) + 1)
    return np.logspace(np.log10(lo), np.log10(hi), n)


#: Sample times a largest-stable-T scan evaluates in one stacked call (the scan stops at
#: its first unstable point, so a chunk costs at most this many points past it).
_SCAN_CHUNK = 32


def _max_stable_T(ctrl, plant, method: str, continuous_stable: bool | None,
                  rates=None, per_decade: int = 20, delay: int = 0) -> float:
    """The largest stable sample time of ``method`` (``ctrl``: a controller, or a function
    of ``T`` giving the controller at that sample time, for discrete-native structures).

    Searched from ``1e-4 / w_hi`` to ``1e4 / w_lo`` (``rates``, :func:`loop_rates`),
    ``per_decade`` points a decade, up to the first unstable point, then bisected. The
    grid is evaluated :data:`_SCAN_CHUNK` points per stacked call
    (:func:`sampled_eigvals_each`); a redesign per ``T`` one point at a time."""
    if not continuous_stable:
        return 0.0
    at = ctrl if callable(ctrl) else (lambda T: ctrl)
    if rates is None:
        rates = loop_rates(None if callable(ctrl) else ctrl, plant)
    w_lo, w_hi = rates
    scaling = None if callable(ctrl) else _loop_scaling(ctrl, plant, delay)

    def rho_at(T):
        try:
            c = at(T)
        except DesignError:             # an exact redesign refused there (aliasing modes)
            return float("inf")
        return _sampled_rho(c, plant, T, method, delay, scaling=scaling)

    def rho_each(Ts):
        if callable(ctrl):              # a redesign per T: one at a time, stop at the first
            return [rho_at(Ts[0])]
        zs = sampled_eigvals_each(ctrl, plant, Ts, method, delay, scaling=scaling)
        return [_radius(z) for z in zs]
    grid = _per_decade(1e-4 / w_hi, 1e4 / w_lo, per_decade)
    first_bad = None
    i = 0
    while i < len(grid) and first_bad is None:
        rhos = rho_each(grid[i:i + _SCAN_CHUNK])
        bad = [j for j, r in enumerate(rhos) if not r < 1.0 - 1e-12]
        if bad:
            first_bad = i + bad[0]
        i += len(rhos)
    if first_bad is None:
        return float(grid[-1])          # stable at every sample time searched
    if first_bad == 0:
        return 0.0
    lo, hi = grid[first_bad - 1], grid[first_bad]
    for _ in range(50):
        # the answer is lo to 6 significant digits: once both ends round alike, every
        # point between them does too (rounding is monotonic), and so would the end of
        # the remaining bisection
        if f"{lo:.6g}" == f"{hi:.6g}":
            break
        mid = np.sqrt(lo * hi)
        if rho_at(mid) < 1.0 - 1e-12:
            lo = mid
        else:
            hi = mid
    return float(f"{lo:.6g}")


def _time_variation_text(design) -> str:
    """How fast the true plant varies against the estimator's bandwidth, for the
    frozen-plant note: what no linear set can judge."""
    from ..model.scales import time_variation_rate
    rate = time_variation_rate(design.plant)
    if not rate > 0:
        return ""
    tu = design.plant.time_unit
    bws = [min(abs(complex(p)) for p in req) for req in (design.observer_requested or ()) if req]
    bws += [1.0 / float(t) for t in (design.tau or ()) if t]
    text = f" (it varies at up to {rate:.4g} rad/{tu}"
    if bws and min(bws) < 5.0 * rate:
        text += (f"; the estimator, at {min(bws):.4g} rad/{tu}, is slower than 5 x that: it may "
                 "not follow d, and only the simulation can tell")
    return text + ")"


def max_stable_text(max_T: dict, time_unit: str = "s") -> str:
    """``"euler 0.007 s, tustin 0.01 s, ..."``; ``none`` for a method whose loop is
    unstable at every sample time (0 in ``max_T``: its continuous loop is unstable)."""
    return ", ".join(f"{k} {v:.4g} {time_unit}" if v > 0 else f"{k} none" for k, v in max_T.items())


def series_125(lo: float = 1e-6, hi: float = 1.0) -> list:
    out: list[float] = []
    exp = int(np.floor(np.log10(lo)))
    while True:
        for mant in (1, 2, 5):
            v = float(f"{mant}e{exp}")
            if v > hi * (1 + 1e-12):
                return out
            if v >= lo * (1 - 1e-12):
                out.append(v)
        exp += 1


def _clusters(c: np.ndarray, rel: float = 0.25) -> list:
    """Index groups of ``c`` whose members lie within ``rel`` (relative) of a neighbour."""
    parent = list(range(len(c)))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(len(c)):
        for j in range(i + 1, len(c)):
            if abs(c[i] - c[j]) <= rel * max(float(abs(c[i])), float(abs(c[j])), 1e-12):
                parent[root(i)] = root(j)
    groups: dict = {}
    for i in range(len(c)):
        groups.setdefault(root(i), []).append(i)
    return list(groups.values())


def _matches(cont, disc, T, extra: int = 0) -> bool:
    """Whether the discrete eigenvalues mapped back by ``ln z / T`` match the continuous
    ones (module docstring, item 3: one to one within 10 %, clusters by their centroid).
    ``extra``: eigenvalues the continuous loop has no counterpart of (a computation
    delay's: its held inputs, near ``z = 0``); the ``extra`` of smallest ``|z|`` are left
    out of the match."""
    if extra > 0 and len(disc) == len(cont) + extra:
        disc = np.array(disc, complex)
        disc = disc[np.argsort(np.abs(disc), kind="stable")[extra:]]
    if len(cont) != len(disc):
        return False
    if not len(cont):
        return True
    c = np.array(cont, complex)
    with np.errstate(divide="ignore"):
        back = np.log(np.array(disc, complex)) / T
    cost = np.abs(c[:, None] - back[None, :])
    r, k = min_cost_assignment(np.where(np.isfinite(cost), cost, 1e300))
    if not np.all(np.isfinite(cost[r, k])):
        return False
    matched: np.ndarray = np.empty(len(c), complex)
    matched[r] = back[k]
    for group in _clusters(c):
        centre = np.mean(c[group])
        scale = max(float(abs(centre)), 1e-9)
        if abs(np.mean(matched[group]) - centre) > 0.1 * scale:
            return False
        spread = 0.1 ** (1.0 / len(group))
        if np.any(np.abs(matched[group] - c[group]) > spread * scale):
            return False
    return True


def _recommended(ctrl, plant, cont_eigs, method, delay: int = 0) -> float | None:
    best = None
    w_lo, w_hi = loop_rates(ctrl, plant)
    series = series_125(1e-4 / w_hi, 10.0 / w_lo)
    for T, z in zip(series, sampled_eigvals_each(ctrl, plant, series, method, delay)):
        if not z.size or not _radius(z) < 1:       # NaN: a loop LAPACK could not solve
            continue
        if _matches(cont_eigs, z, T, len(z) - len(cont_eigs) if delay else 0):
            best = T
    return best


def _recommended_exact(design, at_T, plant, delay: int = 0) -> float | None:
    """The recommended sample time of an exact discrete design: the largest of the 1-2-5
    series at which the loop redesigned there matches (:func:`_matches`) the continuous-time
    loop of the same design emulated (the same poles; the limit of the exact design as
    ``T -> 0``), both with ``plant``."""
    from dataclasses import replace
    from .spec import design as make_design
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cont = make_design(design.analysis, replace(design.spec, discretization="zoh",
                                                    observer_form=None, computation_delay=0))
    ctrl_c = linear_controller(cont)
    cont_eigs = np.linalg.eigvals(closed_loop(ctrl_c, plant))
    if not _is_stable(tuple(cont_eigs), False):
        return None
    best = None
    w_lo, w_hi = loop_rates(ctrl_c, plant)
    for T in series_125(1e-4 / w_hi, 10.0 / w_lo):
        try:
            ctrl = at_T(T)
        except DesignError:
            continue
        z = sampled_eigvals(ctrl, plant, T, "exact", delay)
        if not z.size or not _radius(z) < 1:
            continue
        if _matches(cont_eigs, z, T, len(z) - len(cont_eigs) if delay else 0):
            best = T
    return best


#: From this many states on, frequency responses go through the complex Schur form.
_SCHUR_N = 24


def _resolvent(A, B, C):
    """``s -> C (sI - A)^-1 B``: a dense solve per point for a small ``A``; from
    :data:`_SCHUR_N` states on, through ``A = Z T Z^H`` (complex Schur, backward
    stable) computed once, so each point is a triangular solve (``n^2``, not ``n^3``:
    a 3000-point grid at n = 100 in a fraction of a second instead of half a minute)."""
    n = A.shape[0]
    if n < _SCHUR_N:
        I = np.eye(n)
        return lambda s: C @ np.linalg.solve(s * I - A, B)
    A, B, C = (np.ascontiguousarray(M) for M in (A, B, C))
    key = (A.shape, B.shape, C.shape, A.tobytes(), B.tobytes(), C.tobytes())
    hit = _SCHUR_CACHE.get(key)
    if hit is None:
        T, Z = scipy.linalg.schur(np.asarray(A, complex), output="complex")
        hit = (T, Z.conj().T @ B, C @ Z)
        if len(_SCHUR_CACHE) >= 16:
            _SCHUR_CACHE.pop(next(iter(_SCHUR_CACHE)))
        _SCHUR_CACHE[key] = hit
    T, ZB, CZ = hit
    diag = np.arange(n)

    def at(s):
        M = -T
        M[diag, diag] += s
        return CZ @ scipy.linalg.solve_triangular(M, ZB)
    return at


#: The Schur forms of the last few matrices :func:`_resolvent` saw (a margin's
#: refinement evaluates the same loop at one point at a time).
_SCHUR_CACHE: dict = {}


def _resolvent_at(A, B, C, s) -> np.ndarray:
    """``C (s_k I - A)^-1 B`` for every ``s_k`` of the array ``s``: for a small ``A`` one
    stacked LAPACK solve (the same ``gesv`` per point as :func:`_resolvent`'s, so the same
    numbers, without a Python call per point), else :func:`_resolvent` point by point."""
    n = A.shape[0]
    s = np.asarray(s, complex).reshape(-1)
    if n < _SCHUR_N:
        out = np.empty((len(s), C.shape[0], B.shape[1]), complex)
        I = np.eye(n)
        for a in range(0, len(s), 1024):          # bounded memory on long grids
            blk = s[a:a + 1024]
            X = np.linalg.solve(blk[:, None, None] * I[None] - A[None],
                                np.broadcast_to(B, (len(blk),) + B.shape).astype(complex))
            out[a:a + len(blk)] = C[None] @ X
        return out
    res = _resolvent(A, B, C)
    return np.array([res(sk) for sk in s]).reshape(len(s), C.shape[0], B.shape[1])


def _freq(A, B, C, D, w) -> np.ndarray:
    n = A.shape[0]
    out = np.empty((len(w), C.shape[0], B.shape[1]), complex)
    if not n:
        out[:] = D
        return out
    return _resolvent_at(A, B, C, 1j * np.asarray(w, float)) + D


@dataclass(frozen=True)
class StateMatrices:
    """``(A, B, C, D)`` of a loop (``dt``: None continuous, else the sample time): what
    the analysis reads of a state-space model, without importing python-control (a
    second of import) for it. The public functions give a ``control.StateSpace``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float | None = None


def _model(A, B, C, D, dt=None, raw: bool = False):
    if raw:
        return StateMatrices(A, B, C, D, dt)
    import control      # python-control costs a second of import: only here
    return control.ss(A, B, C, D) if dt is None else control.ss(A, B, C, D, dt)


def _broken_at_input(A, B, M, Ak, Bk, Ck, Dk, j: int):
    """``(A_cl, B_cl, C_cl)`` of the loop of plant ``(A, B, M)`` and controller ``(A_k, B_k,
    C_k, D_k)`` broken at plant input ``j`` (the other inputs closed): input the signal
    entering the plant at ``j``, output the controller's ``u_j``. Continuous or sampled,
    by what ``A, B`` are."""
    nu = B.shape[1]
    P = np.eye(nu)
    P[j, j] = 0.0
    ej = np.zeros((nu, 1))
    ej[j, 0] = 1.0
    top = np.hstack([A + B @ P @ Dk @ M, B @ P @ Ck])
    bot = np.hstack([Bk @ M, Ak])
    Acl = np.vstack([top, bot])
    Bcl = np.vstack([B @ ej, np.zeros((Ak.shape[0], 1))])
    Ccl = np.hstack([Dk[j:j + 1] @ M, Ck[j:j + 1]])
    return Acl, Bcl, Ccl


def loop_at_input(ctrl, plant, j: int, *, raw: bool = False) -> control.StateSpace:
    """``L_j(s)`` (negative-feedback convention) at plant input ``j``, others closed
    (``raw``: as :class:`StateMatrices`)."""
    Ak = ctrl.A + ctrl.Bu @ ctrl.C
    Bk = ctrl.Bm + ctrl.Bu @ ctrl.Dm
    Acl, Bcl, Ccl = _broken_at_input(plant.A, plant.B, plant.M, Ak, Bk, ctrl.C, ctrl.Dm, j)
    return _model(Acl, Bcl, -Ccl, np.zeros((1, 1)), raw=raw)


def noise_to_u(ctrl, plant, *, raw: bool = False) -> control.StateSpace:
    A, B, M = plant.A, plant.B, plant.M
    Ak = ctrl.A + ctrl.Bu @ ctrl.C
    Bk = ctrl.Bm + ctrl.Bu @ ctrl.Dm
    Ck, Dk = ctrl.C, ctrl.Dm
    Acl = np.vstack([np.hstack([A + B @ Dk @ M, B @ Ck]), np.hstack([Bk @ M, Ak])])
    Bcl = np.vstack([B @ Dk, Bk])
    Ccl = np.hstack([Dk @ M, Ck])
    return _model(Acl, Bcl, Ccl, Dk, raw=raw)


def _sampled_parts(ctrl, plant, T: float, method: str):
    """``Phi, Gam`` (plant, ZOH) and the controller's ``A_k = A_d + B_d B_u C``, ``B_k =
    B_d (B_m + B_u D_m)`` (``u_applied = u`` inside the controller)."""
    return tuple(x[0] for x in _sampled_parts_each(ctrl, plant, [T], method))


def _sampled_parts_each(ctrl, plant, Ts, method: str):
    """:func:`_sampled_parts` at every sample time of ``Ts``, each part stacked."""
    n, nu = plant.B.shape
    aug = np.zeros((n + nu, n + nu))
    aug[:n, :n] = plant.A
    aug[:n, n:] = plant.B
    E = expm_scaled_each(aug, Ts)
    Phi, Gam = E[:, :n, :n], E[:, :n, n:]
    K = E.shape[0]
    ns = ctrl.A.shape[0]
    if not ns:
        return Phi, Gam, np.zeros((K, 0, 0)), np.zeros((K, 0, ctrl.Dm.shape[1]))
    Ad, Bd = numeric_pair_each(ctrl.A, Ts, method)
    return Phi, Gam, Ad + Bd @ ctrl.Bu @ ctrl.C, Bd @ (ctrl.Bm + ctrl.Bu @ ctrl.Dm)


def _sampled_controller(ctrl, plant, T: float, method: str, delay: int = 0):
    """``(Phi, Gam, A_k, B_k, C_k, D_k)``: :func:`_sampled_parts` with the controller's output
    maps, the ``delay`` held controls (a computation delay of whole samples) made part of
    the controller: its state gains ``q = (u_(k-1), ..., u_(k-delay))`` and its output is
    the oldest, the input the plant gets (the controller's own ``u_applied`` stays the
    ``u`` it computed, as in :func:`discrete_closed_loop`)."""
    Phi, Gam, Ak, Bk = _sampled_parts(ctrl, plant, T, method)
    Ck, Dk = ctrl.C, ctrl.Dm
    k = int(delay)
    if k <= 0:
        return Phi, Gam, Ak, Bk, Ck, Dk
    ns, nu, nm = Ak.shape[0], Ck.shape[0], Dk.shape[1]
    N = ns + k * nu
    A2 = np.zeros((N, N))
    A2[:ns, :ns] = Ak
    A2[ns:ns + nu, :ns] = Ck                      # q_1' = u_k
    for j in range(1, k):                         # q_(j+1)' = q_j
        A2[ns + j * nu:ns + (j + 1) * nu, ns + (j - 1) * nu:ns + j * nu] = np.eye(nu)
    B2 = np.vstack([Bk.reshape(ns, nm), Dk, np.zeros(((k - 1) * nu, nm))])
    C2 = np.zeros((nu, N))
    C2[:, ns + (k - 1) * nu:] = np.eye(nu)
    return Phi, Gam, A2, B2, C2, np.zeros((nu, nm))


def discrete_loop_at_input(ctrl, plant, T: float, method: str, j: int,
                           delay: int = 0, *, raw: bool = False) -> control.StateSpace:
    """The sampled ``L_j(z)`` (negative-feedback convention, ``dt = T``) at plant input ``j``,
    others closed: the sampled loop of :func:`discrete_closed_loop` broken there (with
    ``delay`` samples of computation delay, between the held input and the plant)."""
    Phi, Gam, Ak, Bk, Ck, Dk = _sampled_controller(ctrl, plant, T, method, delay)
    Acl, Bcl, Ccl = _broken_at_input(Phi, Gam, plant.M, Ak, Bk, Ck, Dk, j)
    return _model(Acl, Bcl, -Ccl, np.zeros((1, 1)), T, raw=raw)


def discrete_noise_to_u(ctrl, plant, T: float, method: str, delay: int = 0, *,
                        raw: bool = False) -> control.StateSpace:
    """Measurement noise to ``u`` through the sampled loop (``dt = T``; with ``delay``, to the
    ``u`` the plant gets)."""
    Phi, Gam, Ak, Bk, Ck, Dk = _sampled_controller(ctrl, plant, T, method, delay)
    M = plant.M
    Acl = np.vstack([np.hstack([Phi + Gam @ Dk @ M, Gam @ Ck]), np.hstack([Bk @ M, Ak])])
    Bcl = np.vstack([Gam @ Dk, Bk])
    Ccl = np.hstack([Dk @ M, Ck])
    return _model(Acl, Bcl, Ccl, Dk, T, raw=raw)


def _freq_z(A, B, C, D, w, T) -> np.ndarray:
    """``C (zI - A)^-1 B + D`` at ``z = e^(j w T)``."""
    n = A.shape[0]
    out = np.empty((len(w), C.shape[0], B.shape[1]), complex)
    if not n:
        out[:] = D
        return out
    return _resolvent_at(A, B, C, np.exp(1j * np.asarray(w, float) * T)) + D


def _sampled_crossings(Lj, T: float, points: int = 4000, w_lo: float = 1e-4) -> tuple:
    """``(rise dB, fall dB, phase margin deg, delay margin s)`` of a sampled loop ``Lj(z)``
    from its response on ``z = e^(j w T)``, ``w_lo <= w <= pi/T``: crossings of the unit
    circle (gain crossovers) and of the negative real axis (phase crossovers, the
    Nyquist frequency ``z = -1`` included) on a dense grid, refined by bisection.
    (python-control's margins miss a phase crossing at ``z = -1``.) inf: no crossing."""
    A, B, C, D = Lj.A, Lj.B, Lj.C, Lj.D

    def H(wk):
        return complex(_freq_z(A, B, C, D, [wk], T)[0, 0, 0])
    wn = np.pi / T
    w = np.concatenate([np.logspace(np.log10(min(w_lo, wn / 10)), np.log10(wn), points)[:-1], [wn]])
    Hs = _freq_z(A, B, C, D, w, T)[:, 0, 0]
    return _crossings(H, w, Hs, ends=(_at_dc(A, B, C, D, 1.0), Hs[-1]))


def _at_dc(A, B, C, D, z0: float):
    """``C (z0 I - A)^-1 B + D`` (``z0 = 0``: continuous DC, ``1``: sampled DC), or None
    when ``z0 I - A`` is singular (an integrator: no finite DC gain)."""
    n = A.shape[0]
    if not n:
        return complex(D[0, 0])
    M = z0 * np.eye(n) - A
    if np.linalg.cond(M) > 1e12:
        return None
    return complex((C @ np.linalg.solve(M, B) + D)[0, 0])


def _bisect(f, a, b):
    """The root of ``f`` between grid points ``a < b`` where it changes sign, to 1e-12
    relative (scale-free: no absolute tolerance), by Brent's method
    (:func:`~ude_design.design.scalar.brent_root`).
    Where the ends do not bracket a sign change (a crossing the grid saw in a quantity
    sampled on either side of a touching point), the bracket is halved towards the end
    whose sign the midpoint does not share, as a plain bisection would."""
    fa, fb = f(a), f(b)
    if fa == 0:
        return a
    if fb == 0:
        return b
    if (fa > 0) != (fb > 0):
        return brent_root(f, a, b, xtol=1e-300, rtol=1e-12, maxiter=200)
    for _ in range(60):
        mid = 0.5 * (a + b)
        fm = f(mid)
        if (fm > 0) == (fa > 0):
            a, fa = mid, fm
        else:
            b = mid
        if b - a <= 1e-12 * b:
            break
    return 0.5 * (a + b)


def _crossings(H, w, Hs, *, ends=()) -> tuple:
    """``(rise dB, fall dB, phase margin deg, delay margin s)`` of a loop with frequency
    response ``H(w)`` (``Hs`` on the grid ``w``): gain crossovers where ``|H|`` crosses 1,
    phase crossovers where ``Im H`` changes sign with ``Re H < 0``, each refined by
    bisection to 1e-12 relative, and the ends of the axis (``ends``: the response at DC
    and at infinity, or at the Nyquist frequency), which are phase crossings when real
    and negative. From the state space, never from an expanded polynomial (which
    overflows for large loops)."""
    bisect = _bisect
    gains, pms, delays = [], [], []
    mag = np.abs(Hs) - 1.0
    for k in range(len(w) - 1):
        if np.sign(mag[k]) != np.sign(mag[k + 1]) and np.isfinite(mag[k]) and np.isfinite(mag[k + 1]):
            wc = bisect(lambda x: abs(H(x)) - 1.0, w[k], w[k + 1])
            ph = float(np.degrees(np.angle(H(wc))))
            p = ph + 180.0 if ph <= 0 else ph - 180.0
            pms.append(p)
            delays.append(float(np.deg2rad(np.remainder(p, 360.0)) / wc))
    im = Hs.imag
    for k in range(len(w) - 1):
        if np.sign(im[k]) != np.sign(im[k + 1]) and im[k + 1] != 0 \
                and np.isfinite(im[k]) and np.isfinite(im[k + 1]):
            wp = bisect(lambda x: H(x).imag, w[k], w[k + 1])
            h = H(wp)
            if h.real < 0:
                gains.append(1.0 / abs(h))
    for h_end in ends:
        if h_end is not None and np.isfinite(h_end) and h_end.real < 0 \
                and abs(h_end.imag) <= 1e-9 * max(abs(h_end), 1e-300):
            gains.append(1.0 / abs(h_end))
    gains = [g for g in gains if np.isfinite(g) and g > 0 and 1.0 / g >= NEGLIGIBLE_LOOP_GAIN]
    rise = min((g for g in gains if g > 1.0), default=np.inf)
    fall = max((g for g in gains if g < 1.0), default=0.0)
    return (float(20 * np.log10(rise)) if np.isfinite(rise) else np.inf,
            float(-20 * np.log10(fall)) if fall > 0 else np.inf,
            min(pms, key=abs) if pms else float("inf"),
            min(delays) if delays else float("inf"))


def _peak(f, w, vals) -> float:
    """The largest value of ``f`` over the band of ``w``: the grid's largest ``vals``
    refined by a bounded scalar search (Brent, in log w) between its grid neighbours,
    to 1e-10 relative in w. A grid alone misses a sharp resonance's top by up to its
    spacing (a DC motor's peak |S|: 29.67 on 2000 points, 30.16 refined)."""
    vals = np.asarray(vals, float)
    if not vals.size or not np.any(np.isfinite(vals)):
        return float("nan")
    k = int(np.nanargmax(vals))
    best = float(vals[k])
    lo, hi = w[max(k - 1, 0)], w[min(k + 1, len(w) - 1)]
    if hi > lo:
        _, low = brent_minimum(lambda lw: -f(math.exp(lw)), math.log(lo), math.log(hi),
                               xatol=1e-10)
        if np.isfinite(low):
            best = max(best, -low)
    return best


def _sigma_max(h) -> float:
    return float(np.linalg.svd(np.atleast_2d(h), compute_uv=False)[0])


def _sigma_max_each(H) -> np.ndarray:
    """:func:`_sigma_max` of every ``H[k]`` of a stack of matrices, in one LAPACK call."""
    H = np.asarray(H)
    return np.linalg.svd(H, compute_uv=False)[:, 0] if len(H) else np.zeros(0)


def _s_t_peaks(Hf, w, Hs, L=None, T: float | None = None) -> tuple[float, float]:
    """``(peak |S|, peak |T|)`` of a loop ``Hf(w)`` (grid values ``Hs``), refined by
    :func:`_peak` and, given the loop's state space ``L = (A, B, C, D)`` (``T``: sampled),
    certified exact by :func:`ude_design.design.hinf.peak_gain` (``S = 1/(1 + L)``,
    ``T = 1 - S``, both with the closed loop's poles)."""
    ps = _peak(lambda x: abs(1.0 / (1.0 + Hf(x))), w, np.abs(1.0 / (1.0 + Hs)))
    pt = _peak(lambda x: abs(Hf(x) / (1.0 + Hf(x))), w, np.abs(Hs / (1.0 + Hs)))
    if L is not None:
        A, B, C, D = L
        e = 1.0 + float(D[0, 0]) if D.size else 1.0
        if e != 0:
            As, Bs, Cs, Ds = A - B @ C / e, B / e, -C / e, np.array([[1.0 / e]])
            ps = peak_gain(As, Bs, Cs, Ds, ps, discrete_T=T)
            pt = peak_gain(As, Bs, -Cs, 1.0 - Ds, pt, discrete_T=T)
    return ps, pt


def _margins_sampled(ctrl, plant, T: float, method: str, delay: int = 0) -> dict:
    """The margins of :func:`_margins` on the sampled loop (discrete-native structures):
    ``L_j(e^(j w T))`` for ``0 < w <= pi/T``; the delay margin in seconds."""
    nu = plant.B.shape[1]
    w_lo = loop_rates(ctrl, plant)[0] / 1e3
    w = np.logspace(np.log10(min(w_lo, np.pi / T / 10)), np.log10(np.pi / T), 2000)
    gm_db, gr_db, pm, dm, ms, mt = [], [], [], [], [], []
    for j in range(nu):
        Lj = discrete_loop_at_input(ctrl, plant, T, method, j, delay, raw=True)
        rise, fall, pmj, dmj = _sampled_crossings(Lj, T, w_lo=w_lo)
        gm_db.append(rise)
        gr_db.append(fall)
        pm.append(pmj)
        dm.append(dmj)
        H = _freq_z(Lj.A, Lj.B, Lj.C, Lj.D, w, T)[:, 0, 0]

        def Hf(x, L=Lj):
            return complex(_freq_z(L.A, L.B, L.C, L.D, [x], T)[0, 0, 0])
        ps, pt = _s_t_peaks(Hf, w, H, (Lj.A, Lj.B, Lj.C, Lj.D), T)
        ms.append(ps)
        mt.append(pt)
    N = discrete_noise_to_u(ctrl, plant, T, method, delay, raw=True)
    Hn = _freq_z(N.A, N.B, N.C, N.D, w, T)
    noise = _peak(lambda x: _sigma_max(_freq_z(N.A, N.B, N.C, N.D, [x], T)[0]), w,
                  _sigma_max_each(Hn))
    noise = peak_gain(N.A, N.B, N.C, N.D, noise, discrete_T=T)

    def fin(v):
        return float(v) if np.isfinite(v) else None
    return {"gain_db": fin(min(gm_db)), "gain_reduction_db": fin(min(gr_db)),
            "phase_deg": fin(min(pm, key=abs)), "delay_s": fin(min(dm)),
            "peak_sensitivity": max(ms), "peak_complementary_sensitivity": max(mt),
            "noise_gain": noise}


#: The numeric keys of a margins entry (present when ``defined``).
MARGIN_KEYS = ("gain_db", "gain_reduction_db", "phase_deg", "delay_s", "peak_sensitivity",
               "peak_complementary_sensitivity", "noise_gain")

#: What an unstable loop's margins entry says instead of numbers.
UNSTABLE_MARGINS = "unstable: margins are not defined"


def margins_entry(values: dict | None, loop: str, design) -> dict:
    """One margins entry of :class:`Stability`: ``values`` (:data:`MARGIN_KEYS`; None for
    an unstable loop, which has no margins) with the loop they belong to: ``loop``
    (``"sampled"`` or ``"continuous"``) and, sampled, its ``method``, ``observer_form``,
    ``computation_delay`` (samples) and ``sample_time``."""
    out: dict = {"loop": loop}
    if loop == "sampled":
        out.update({"method": design.discretization,
                    "observer_form": getattr(design, "observer_form", None),
                    "computation_delay": design.computation_delay,
                    "sample_time": float(design.sample_time)})
    if values is None:
        out.update({"defined": False, "reason": UNSTABLE_MARGINS})
        return out
    out["defined"] = True
    out.update({k: values[k] for k in MARGIN_KEYS})
    return out


def margins_label(m: dict, time_unit: str = "s") -> str:
    """``sampled loop (euler, T = 0.001 s, predictive form, no computation delay)`` or
    ``continuous loop``: which loop a margins entry is of."""
    if m.get("loop") != "sampled":
        return "continuous loop"
    parts = [str(m["method"]), f"T = {m['sample_time']:g} {time_unit}"]
    if m.get("observer_form"):
        parts.append(f"{m['observer_form']} form")
    k = m.get("computation_delay", 0)
    parts.append("no computation delay" if not k else
                 f"computation delay {k} sample{'s' if k > 1 else ''}")
    return f"sampled loop ({', '.join(parts)})"


def margins_text(m: dict, time_unit: str = "s") -> str:
    """A margins entry in words: ``gain 4.6 dB (reduction inf), phase 17.8 deg, delay ...;
    peak |S| ..., peak |T| ..., noise gain ...`` or :data:`UNSTABLE_MARGINS`."""
    if not m.get("defined", True):
        return m.get("reason", UNSTABLE_MARGINS)

    def num(v, unit):
        return "inf" if v is None else f"{v:.4g}{unit}"
    return (f"gain {num(m['gain_db'], ' dB')} (reduction {num(m.get('gain_reduction_db'), ' dB')}), "
            f"phase {num(m['phase_deg'], ' deg')}, delay {num(m['delay_s'], ' ' + time_unit)}; "
            f"peak |S| {m['peak_sensitivity']:.4g}, peak |T| "
            f"{m['peak_complementary_sensitivity']:.4g}, noise gain {m['noise_gain']:.4g}")


def s_plane(z_vals, T: float) -> tuple:
    """Sampled eigenvalues mapped to the s-plane, ``ln z / T`` (``z = 0`` left out)."""
    out = []
    for z in z_vals:
        if abs(z) > 1e-12:
            out.append(complex(np.log(complex(z)) / T))
    return tuple(out)


#: A phase crossing where ``|L(jw)|`` is below this is a rolled-off loop's numerical
#: noise, not a crossing: it gives no gain margin (reported as infinite).
NEGLIGIBLE_LOOP_GAIN = 1e-9


def _margins(ctrl, plant) -> dict:
    """Gain, phase and delay margins, peak |S| and |T| and the noise gain of the continuous
    loop, from its state space on a grid spanning the loop's rates (:func:`loop_rates`,
    three decades beyond each end), crossings refined by bisection."""
    nu = plant.B.shape[1]
    w_lo, w_hi = loop_rates(ctrl, plant)
    w = np.logspace(np.log10(w_lo / 1e3), np.log10(w_hi * 1e3), 3000)
    gm_db, gr_db, pm, dm, ms, mt = [], [], [], [], [], []
    for j in range(nu):
        Lj = loop_at_input(ctrl, plant, j, raw=True)
        A, B, C, D = Lj.A, Lj.B, Lj.C, Lj.D

        def H(wk, A=A, B=B, C=C, D=D):
            return complex(_freq(A, B, C, D, [wk])[0, 0, 0])
        Hs = _freq(A, B, C, D, w)[:, 0, 0]
        rise, fall, pmj, dmj = _crossings(H, w, Hs, ends=(_at_dc(A, B, C, D, 0.0),
                                                          complex(D[0, 0]) if D.size else None))
        gm_db.append(rise)
        gr_db.append(fall)
        pm.append(pmj)
        dm.append(dmj)
        ps, pt = _s_t_peaks(H, w, Hs, (A, B, C, D))
        ms.append(ps)
        mt.append(pt)
    N = noise_to_u(ctrl, plant, raw=True)
    Hn = _freq(N.A, N.B, N.C, N.D, w)
    noise = _peak(lambda x: _sigma_max(_freq(N.A, N.B, N.C, N.D, [x])[0]), w,
                  _sigma_max_each(Hn))
    noise = max(noise, float(np.linalg.svd(N.D, compute_uv=False)[0]) if N.D.size else 0.0)
    noise = peak_gain(N.A, N.B, N.C, N.D, noise)

    def fin(v):
        return float(v) if np.isfinite(v) else None
    return {"gain_db": fin(min(gm_db)), "gain_reduction_db": fin(min(gr_db)),
            "phase_deg": fin(min(pm, key=abs)), "delay_s": fin(min(dm)),
            "peak_sensitivity": max(ms), "peak_complementary_sensitivity": max(mt),
            "noise_gain": noise}


def _is_stable(vals, discrete: bool) -> bool | None:
    if vals is None:
        return None
    if not vals:
        return True
    if discrete:
        return bool(max(abs(z) for z in vals) < 1 - 1e-12)
    # relative to the loop's own rates (any units of time): a pole at -1e-10 of the
    # fastest one cannot be told from 0 by the eigenvalue solver
    scale = max(abs(z) for z in vals)
    return bool(max(z.real for z in vals) < -1e-10 * scale) if scale > 0 else False


def _loop_sets(design, point, ctrl_fns, *, values=None, input_scale=1.0, delay_samples=0):
    """(controller, plant, continuous eigenvalues, discrete eigenvalues) at ``point``
    (continuous: None for a discrete-native structure). The sampled loop has the design's
    ``computation_delay`` and ``delay_samples`` more."""
    delay_samples = int(delay_samples) + design.computation_delay
    ctrl = linear_controller_at(design, point, ctrl_fns)
    plant = linear_plant_at(design, point, values=values, input_scale=input_scale)
    cont = None if structures.of(design).discrete_native else \
        _sorted(np.linalg.eigvals(closed_loop(ctrl, plant)))
    disc = _sorted(sampled_eigvals(ctrl, plant, design.sample_time, design.discretization,
                                   delay_samples))
    return ctrl, plant, cont, disc


def _checks(design, margins: dict, eigs) -> list:
    """The fragility checks of ``[design.checks]`` on the nominal-plant loop."""
    th = dict(DEFAULT_CHECKS)
    th.update(getattr(design, "checks", None) or {})
    out = []

    def add(name, value, threshold, passed, shown, limit):
        word = "is under" if not passed else ">="
        out.append({"name": name, "value": value, "threshold": threshold, "passed": bool(passed),
                    "message": f"{shown} {word} {limit}" if not passed else f"{shown} ({word} {limit})"})

    def db(v):
        return "inf" if v is None else f"{_beside(v, g)} dB"
    g = th["gain_margin_db"]
    for key, name, label in (("gain_db", "gain_margin_db", "gain margin (loop gain may rise by)"),
                             ("gain_reduction_db", "gain_reduction_margin_db",
                              "gain reduction margin (loop gain may fall by)")):
        v = margins.get(key)
        add(name, v, g, v is None or v >= g, f"{label} {db(v)}", f"{g:g} dB")
    v = margins.get("phase_deg")
    lim = th["phase_margin_deg"]
    # a negative phase margin (a stable loop around an unstable plant) is a margin against
    # phase lead: the loop's phase may change by |PM| in one direction
    add("phase_margin_deg", v, lim, v is None or abs(v) >= lim,
        f"phase margin {'inf' if v is None else f'{_beside(v, lim)} deg'}", f"{lim:g} deg")
    v = margins.get("delay_s")
    T = design.sample_time
    tu = design.plant.time_unit
    k = th["delay_margin_samples"]
    add("delay_margin_samples", None if v is None else v / T, k, v is None or v >= k * T,
        f"delay margin {'inf' if v is None else f'{v:.3g} {tu} ({_beside(v / T, k)} samples)'}",
        f"{k:g} sample times ({k * T:.3g} {tu})")
    damp = [(-z.real / abs(z), z) for z in eigs if abs(z) > 0 and abs(z.imag) > 1e-9 * abs(z)]
    zmin, zw = min(damp, key=lambda p: p[0]) if damp else (1.0, None)
    lim = th["min_damping"]
    where = f" (eigenvalue {zw.real:.4g}{zw.imag:+.4g}j)" if zw is not None else ""
    add("min_damping", zmin, lim, zmin >= lim, f"closed-loop damping {_beside(zmin, lim)}{where}",
        f"{lim:g}")
    return out


def _beside(value: float, limit: float) -> str:
    """``value`` to 3 significant digits, more when that would print it as ``limit``."""
    for digits in range(3, 10):
        text = f"{value:.{digits}g}"
        if value == limit or float(text) != float(f"{limit:.{digits}g}"):
            return text
    return repr(value)


def _remedy(design, checks, margins) -> dict | None:
    """``observer = { implemented_poles = [...] }`` at the requested bandwidth, when it helps."""
    if not structures.of(design).remedy_applies(design):
        return None
    spec = design.spec
    obs = spec.observer
    tables = obs if isinstance(obs, list) else [obs] * design.plant.m
    if any(isinstance(t, dict) and "implemented_poles" in t for t in tables if t):
        return None
    if checks and all(c["passed"] for c in checks):
        return None
    from dataclasses import replace as _replace
    from .spec import design as _design
    poles = []
    for i, lam in enumerate(design.analysis.relative_degree):
        w = min(abs(z) for z in design.observer_requested[i])
        poles.append([-float(f"{w:.6g}")] * (lam + 1))
    table = {"implemented_poles": poles[0]} if design.plant.m == 1 else \
        [{"implemented_poles": pl} for pl in poles]
    ude = spec.ude
    ude = [dict(u or {}) for u in ude] if isinstance(ude, list) else dict(ude or {})
    for u in (ude if isinstance(ude, list) else [ude]):
        u.pop("tau", None)
    alt_spec = _replace(spec, observer=table, ude=ude)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            alt = _design(design.analysis, alt_spec)
            point = loop_equilibrium(alt, "nominal")
            ctrl, plant, cont, disc = _loop_sets(alt, point, ControllerFunctions(alt))
            # the sampled loop is the one judged, as for the design itself
            if not _is_stable(disc, True):
                return None
            alt_m = margins_entry(_margins_sampled(ctrl, plant, alt.sample_time,
                                                   alt.discretization, alt.computation_delay),
                                  "sampled", alt)
            cont = s_plane(disc, alt.sample_time)
    except Exception:  # noqa: BLE001 - a remedy that cannot be designed is no remedy
        return None
    alt_checks = _checks(alt, alt_m, cont)
    if checks:
        failing = {c["name"] for c in checks if not c["passed"]}
        fixed = [c["name"] for c in alt_checks if c["name"] in failing and c["passed"]]
        if not fixed:
            return None
    else:                      # the design itself is unstable with the nominal plant
        fixed = ["implemented_nominal_plant"]
    ratio = (margins["noise_gain"] / alt_m["noise_gain"]
             if margins.get("defined") and alt_m["noise_gain"] > 0 else None)
    # the cost beside the benefit: how fast each rejects a disturbance at the plant input
    bw_alt = tracking_bandwidth(ctrl, plant, alt.sample_time if structures.of(alt).discrete_native
                                else None, alt.discretization, alt.computation_delay)
    try:
        p0 = loop_equilibrium(design, "nominal")
        c0, q0, _, _ = _loop_sets(design, p0, ControllerFunctions(design))
        bw_now = tracking_bandwidth(c0, q0, design.sample_time if structures.of(design).discrete_native
                                    else None, design.discretization, design.computation_delay)
    except Exception:  # noqa: BLE001 - the design's own loop was analysed above; no number then
        bw_now = None

    def db(v):
        return "inf" if v is None else f"{v:.3g} dB"
    pm = "inf" if alt_m["phase_deg"] is None else f"{alt_m['phase_deg']:.3g} deg"
    shown = poles[0] if design.plant.m == 1 else poles
    what = "fragile" if checks else "unstable"
    text = (f"the observer-UDE interaction makes the design {what}: observer = "
            f"{{ implemented_poles = {shown} }} places the implemented estimator at the requested "
            f"bandwidth and gives gain margin {db(alt_m['gain_db'])} (reduction "
            f"{db(alt_m['gain_reduction_db'])}), phase margin {pm}"
            + (f", a {ratio:.3g}x lower noise gain" if ratio and ratio > 1 else
               (f", a {1 / ratio:.3g}x higher noise gain" if ratio else "")))
    if bw_alt and bw_now:
        word = "slower" if bw_alt < bw_now else "faster"
        text += (f"; its linear tracking bandwidth (|S| at the plant input below -3 dB) is "
                 f"{bw_alt:.3g} rad/{design.plant.time_unit} against {bw_now:.3g} now ({max(bw_now / bw_alt, bw_alt / bw_now):.2g}x "
                 f"{word}: disturbances are rejected {'less' if word == 'slower' else 'more'} quickly)")
    text += "; `ude-design tune` searches the balance of margins, noise gain and tracking"
    return {"observer": table, "tau": list(alt.tau), "margins": alt_m,
            "tracking_bandwidth": {"remedy": bw_alt, "design": bw_now},
            "checks_fixed": fixed, "message": text}


def tracking_bandwidth(ctrl, plant, T: float | None = None, method: str = "euler",
                       delay: int = 0) -> float | None:
    """The linear tracking bandwidth: the lowest frequency (rad/s) at which the sensitivity
    ``|S| = |1/(1 + L_j)|`` at a plant input reaches ``1/sqrt(2)`` (a disturbance there is
    attenuated by less than 3 dB above it), the smallest over the inputs; the sampled loop
    with ``T``, the continuous one without. None: |S| stays below it up to the loop's
    fastest rate (or the Nyquist frequency)."""
    nu = plant.B.shape[1]
    w_lo, w_hi = loop_rates(ctrl, plant)
    if T is not None:
        w_hi = min(w_hi * 1e3, np.pi / T)
    w = np.logspace(np.log10(w_lo / 1e3), np.log10(w_hi), 1500)
    out = []
    for j in range(nu):
        L = discrete_loop_at_input(ctrl, plant, T, method, j, delay, raw=True) \
            if T is not None else loop_at_input(ctrl, plant, j, raw=True)
        A, B, C, D = L.A, L.B, L.C, L.D

        def s_mag(x, A=A, B=B, C=C, D=D):
            h = (_freq_z(A, B, C, D, [x], T) if T is not None else _freq(A, B, C, D, [x]))[0, 0, 0]
            return abs(1.0 / (1.0 + h)) - 1.0 / np.sqrt(2.0)
        H = (_freq_z(A, B, C, D, w, T) if T is not None else _freq(A, B, C, D, w))[:, 0, 0]
        f = np.abs(1.0 / (1.0 + H)) - 1.0 / np.sqrt(2.0)
        k = np.nonzero(f >= 0)[0]
        if len(k) and k[0] > 0:
            out.append(_bisect(s_mag, w[k[0] - 1], w[k[0]]))
    return float(min(out)) if out else None


def analyze_stability(design: Design) -> Stability:
    """Every eigenvalue set, the margins and the checks of the module docstring for ``design``.

    A discrete-native structure (``iol_tdc``) has the sampled sets only: its
    continuous-time sets are None, and ``Stability.not_defined`` says why; its
    margins, checks and largest stable sample time are those of the sampled loop.

    Parameters
    ----------
    design : Design

    Returns
    -------
    Stability

    Raises
    ------
    DesignError
        When ``design`` is not a :class:`~ude_design.design.spec.Design`.

    Warns
    -----
    UdeDesignWarning
        For each unstable set (the same texts are in ``Stability.warnings``).
    """
    from .spec import Design
    require(design, Design, "design", DesignError, "Design (from ude_design.design.design)")
    notes, warn = [], []
    struct = structures.of(design)
    native = struct.discrete_native
    not_defined = {}
    ctrl0 = linear_controller(design)
    p_ude = linear_plant(design, "ude_form")
    M36 = paper_eq36_matrix(design)
    e36 = None if M36 is None else _sorted(np.linalg.eigvals(M36))
    if M36 is None:
        not_defined["paper_eq36"] = (f"eq. 36-37 are the paper's analysis of its UDE structures; "
                                     f"{design.structure} has no such block")
    Acl = None if native else closed_loop(ctrl0, p_ude)
    e_impl = None if native else _sorted(np.linalg.eigvals(Acl))
    T = design.sample_time
    dly = design.computation_delay
    D = discrete_closed_loop(ctrl0, p_ude, T, design.discretization, dly)
    e_disc = _sorted(sampled_eigvals(ctrl0, p_ude, T, design.discretization, dly))

    fns = ControllerFunctions(design)
    nom_point = loop_equilibrium(design, "nominal", ctrl=fns)
    ctrl_nom, p_nom, e_nom, e_dnom = _loop_sets(design, nom_point, fns)
    true_point = loop_equilibrium(design, "true", ctrl=fns)
    ctrl_true, p_true, e_true, e_dtrue = _loop_sets(design, true_point, fns)
    if dly:
        notes.append(f"computation delay of {dly} sample: the sampled sets, the margins, the "
                     "largest stable sample time and the simulation include it (the plant gets "
                     "the u computed one sample earlier)"
                     + ("; the exact design places its pole at z = 0" if
                        design.discretization == "exact" else
                        f"; the {design.discretization} emulation does not know of it"))
    exact = design.discretization == "exact"
    if native:
        why = (f"{design.structure} is a discrete-time scheme: only its sampled sets are "
               "defined, not the continuous-time ones")
        if exact:
            why = (f"the exact discrete design of {design.structure} is a discrete-time "
                   "controller (designed on the sampled model): only its sampled sets are "
                   "defined, not the continuous-time ones")
        for key in ("implemented", "implemented_nominal_plant", "implemented_true_plant"):
            not_defined[key] = why
        not_defined.setdefault("paper_eq36", why)
        notes.append(why)

    stable = {
        "paper_eq36": _is_stable(e36, False),
        "implemented": _is_stable(e_impl, False),
        "implemented_nominal_plant": _is_stable(e_nom, False),
        "implemented_true_plant": _is_stable(e_true, False),
        "discrete": _is_stable(e_disc, True),
        "discrete_nominal_plant": _is_stable(e_dnom, True),
        "discrete_true_plant": _is_stable(e_dtrue, True),
    }
    if native:
        at_T = (lambda Ts: struct.linear_controller_at(design, Ts))
        # an exact design is redesigned at each T searched: 10 points a decade, not 20
        max_T = {design.discretization: _max_stable_T(at_T, p_nom, design.discretization,
                                                      bool(stable["discrete_nominal_plant"]),
                                                      rates=loop_rates(ctrl_nom, p_nom),
                                                      per_decade=10 if exact else 20,
                                                      delay=dly)}
        rec = None
        if exact:
            rec = (_recommended_exact(design, at_T, p_nom, dly)
                   if stable["discrete_nominal_plant"] else None)
            notes.append("exact discrete design: the largest stable and the recommended sample "
                         "time redesign the controller at each sample time (its gains depend on T); "
                         "recommended: the loop's eigenvalues mapped back (ln z / T) within 10 % "
                         "of the continuous-time design with the same poles")
        else:
            notes.append("recommended sample time: not defined (no continuous-time loop to match); "
                         "the largest stable sample time of the sampled loop is "
                         f"{max_T[design.discretization]:.4g} {design.plant.time_unit}")
    else:
        max_T = {m: _max_stable_T(ctrl_nom, p_nom, m, stable["implemented_nominal_plant"],
                                  delay=dly)
                 for m in EMULATIONS}
        rec = (_recommended(ctrl_nom, p_nom, e_nom, design.discretization, dly)
               if stable["implemented_nominal_plant"] else None)

    # where eq. 37 and the implemented loop differ
    if e36 is not None and e_impl is not None:
        if len(e36) == len(e_impl) and _close_sets(e36, e_impl):
            notes.append("eq. 37 and the implemented loop (d exogenous) have the same eigenvalues")
        else:
            differ: list[str] = []
            diff = struct.eq37_difference(len(e36), len(e_impl))
            if diff:
                differ.append(diff)
            if len(e36) != len(e_impl):
                differ.append(f"eq. 36 has {len(e36)} states, the implemented loop {len(e_impl)}")
            notes.append("eq. 37 and the implemented loop disagree: " + "; ".join(differ or ["see eigenvalues"]))
    moved = (not _close_sets(e_disc, e_dnom)) if native else (not _close_sets(e_impl, e_nom))
    if moved:
        notes.append("with the nominal plant in the loop the eigenvalues move from the d-exogenous "
                     f"set: d depends on the state ({_why_d_depends(design)}), which the analysis "
                     "with d exogenous ignores")
    if true_point.frozen:
        notes.append("the true plant varies with time: its sets are the loop frozen at t = 0, "
                     "and the simulation judges that plant" + _time_variation_text(design))
    elif not true_point.found:
        notes.append(f"true plant: {true_point.note}; its sets are taken at the operating point")
    elif np.any(np.abs(np.array(true_point.x) - np.array([float(v) for v in design.plant.operating_point]))
                > 1e-9 * (1 + np.abs(np.array(true_point.x)))) or \
            np.any(np.abs(np.array(true_point.u) - np.array([float(v) for v in design.plant.operating_input]))
                   > 1e-9 * (1 + np.abs(np.array(true_point.u)))):
        xs = ", ".join(f"{s.name} = {v:.6g}" for s, v in zip(design.plant.states, true_point.x))
        us = ", ".join(f"{s.name} = {v:.6g}" for s, v in zip(design.plant.inputs, true_point.u))
        notes.append(f"the true plant rests at its own equilibrium {{{xs}}}, {{{us}}} "
                     "(the operating point is the nominal model's)")
    for key in SET_LABELS:
        if stable[key] is False:
            label = SET_LABELS[key]
            if key.startswith("discrete"):
                label += f" at T = {T:g} {design.plant.time_unit} ({design.discretization})"
            warn.append(f"{label} is unstable")
    if rec is not None and T > rec * (1 + 1e-12):
        tu = design.plant.time_unit
        notes.append(f"the sample time {T:g} {tu} is above the recommended {rec:g} {tu}")
    # the headline margins and the checks are the sampled loop's (its method, form and
    # delay, broken at the plant input); the continuous loop's are shown beside them
    s_ok = bool(stable["discrete_nominal_plant"])
    margins = margins_entry(_margins_sampled(ctrl_nom, p_nom, T, design.discretization, dly)
                            if s_ok else None, "sampled", design)
    checks = _checks(design, margins, s_plane(e_dnom, T)) if s_ok else []
    margins_cont = None
    if native:
        interval = input_gain_interval(ctrl_nom, p_nom, T, design.discretization, delay=dly)
        notes.append("input gain ratio b/b0 for which the sampled nominal-plant loop is stable: "
                     + _interval_text(interval) + ("" if exact else " (time-delay control's "
                                                   "condition at small T: 0 < b/b0 < 2)"))
    else:
        c_ok = bool(stable["implemented_nominal_plant"])
        margins_cont = margins_entry(_margins(ctrl_nom, p_nom) if c_ok else None,
                                     "continuous", design)
    remedy = _remedy(design, checks, margins)
    for text in warn:
        warnings.warn(text, UdeDesignWarning, stacklevel=2)
    return Stability(
        paper_eq36=e36, implemented=e_impl, implemented_true_plant=e_true, discrete=e_disc,
        implemented_nominal_plant=e_nom, discrete_nominal_plant=e_dnom, discrete_true_plant=e_dtrue,
        stable=stable, max_stable_sample_time=max_T, recommended_sample_time=rec,
        margins=margins, margins_continuous=margins_cont, checks=tuple(checks),
        true_plant_point=true_point, remedy=remedy, notes=tuple(notes), warnings=tuple(warn), not_defined=not_defined,
        matrices={"paper_eq36": M36, "implemented": Acl,
                  "implemented_nominal_plant": None if native else closed_loop(ctrl_nom, p_nom),
                  "implemented_true_plant": None if native else closed_loop(ctrl_true, p_true),
                  "discrete": D, "controller": ctrl0, "controller_nominal": ctrl_nom,
                  "controller_true": ctrl_true, "plant_ude_form": p_ude,
                  "plant_true": p_true, "plant_nominal": p_nom,
                  "sampled_only": native, "sample_time": T, "method": design.discretization,
                  "computation_delay": dly},
    )


def input_gain_interval(ctrl, plant, T: float, method: str, *, hi: float = 10.0,
                        points: int = 400, delay: int = 0) -> list:
    """The intervals of the input-gain ratio ``k`` (plant ``B`` scaled by ``k``) in ``(0, hi]``
    over which the sampled loop is stable, by a grid and bisection of its edges.

    Returns
    -------
    list of [lo, hi]
        Stable intervals (edges to 1e-6 relative); empty when none.
    """
    from dataclasses import replace as _replace

    def ok(k):
        return _sampled_rho(ctrl, _replace(plant, B=plant.B * k), T, method, delay) < 1.0 - 1e-12
    ks = np.linspace(hi / points, hi, points)
    flags = [ok(k) for k in ks]

    def edge(a, b, fa):
        for _ in range(60):
            mid = 0.5 * (a + b)
            if ok(mid) == fa:
                a = mid
            else:
                b = mid
            if b - a <= 1e-6 * max(abs(b), 1e-12):
                break
        return 0.5 * (a + b)
    out, start = [], (0.0 if flags[0] else None)
    for j in range(1, len(ks)):
        if flags[j] != flags[j - 1]:
            e = edge(ks[j - 1], ks[j], flags[j - 1])
            if flags[j]:
                start = e
            else:
                out.append([start, e])
                start = None
    if start is not None:
        out.append([start, float("inf")])
    return out


def _interval_text(intervals) -> str:
    if not intervals:
        return "none in (0, 10]"
    return ", ".join(f"({a:.4g}, {b:.4g})" if np.isfinite(b) else f"({a:.4g}, > 10)"
                     for a, b in intervals)


@dataclass(frozen=True)
class LoopVerdict:
    """:func:`loop_verdict`'s answer for one (perturbed) true plant."""

    continuous: bool | None     # None for a discrete-native structure
    discrete: bool | None
    eigenvalues: tuple
    discrete_eigenvalues: tuple
    equilibrium_found: bool
    frozen: bool
    note: str = ""


def loop_verdict(design, *, values=None, input_scale: float = 1.0, delay_samples: int = 0,
                 ctrl_fns=None) -> LoopVerdict:
    """The implemented loop with a perturbed true plant, at its own equilibrium.

    Parameters
    ----------
    design : Design
    values : mapping of str to float, optional
        True-plant parameters overridden by name (the rest keep their true values).
    input_scale : float
        Factor on the true plant's input matrix ``g`` (``b_ratio`` of the campaign).
    delay_samples : int
        A delay of whole samples on ``u``: enters the sampled loop as ``z^-k``
        (the continuous verdict ignores it).
    ctrl_fns : ControllerFunctions, optional
        Reuse across calls (built from ``design`` when omitted).

    Returns
    -------
    LoopVerdict
        A time-varying true plant is frozen at ``t = 0`` (``frozen``). For a
        discrete-native structure ``continuous`` and ``eigenvalues`` are None.
    """
    fns = ctrl_fns or ControllerFunctions(design)
    point = loop_equilibrium(design, "true", values=values, input_scale=input_scale, ctrl=fns)
    _, _, cont, disc = _loop_sets(design, point, fns, values=values, input_scale=input_scale,
                                  delay_samples=delay_samples)
    note = point.note
    if delay_samples:
        note += f"; delay of {int(delay_samples)} samples in the sampled loop only"
    if design.computation_delay:
        note += f"; the design's computation delay of {design.computation_delay} sample too"
    if cont is None:
        note += f"; {design.structure} is discrete-time: no continuous-time verdict"
    return LoopVerdict(_is_stable(cont, False), _is_stable(disc, True), cont, disc, point.found,
                       point.frozen, note)


def _why_d_depends(design) -> str:
    """What makes the linearised ``d`` of the nominal plant depend on the state: the
    zero dynamics, an ``a_bar`` other than the Jacobian, a ``B0`` other than ``B(x0)``."""
    an = design.analysis
    uf = an.ude_form
    why = []
    if an.zero_dynamics.dimension:
        why.append(f"the {an.zero_dynamics.dimension} internal state(s) of the zero dynamics")
    if uf.known_linear != "jacobian":
        why.append(f"what a_bar ({uf.known_linear}) leaves out of the linearisation")
    B_op, B0 = np.array(an.b_at_operating_point, float), np.array(uf.b0, float)
    if B_op.shape == B0.shape and not np.allclose(B_op, B0, rtol=1e-9, atol=0.0):
        why.append("b0 differs from b(x0), so (b - b0) u feeds back" if B0.size == 1 else
                   "B0 differs from B(x0), so (B - B0) u feeds back")
    if not why and len(uf.a_bar) > 1:
        # a_bar is the Jacobian on each output's own derivatives (d's gradient there
        # vanishes), so what is left is the gradient on the other outputs' derivatives
        why.append("the coupling between the outputs, which a_bar (each output on its own "
                   "derivatives) leaves in d")
    return "; ".join(why) or "through terms the analysis does not name"


def _close_sets(a, b, rel=1e-6) -> bool:
    """Whether two eigenvalue sets are one set up to rounding: matched one to one, or
    with the same characteristic polynomial. A k-fold eigenvalue splits by about
    ``eps^(1/k)`` (6e-4 relative for k = 5), so equal loops can fail the matching;
    coefficient ``c_k`` is compared against ``e_k(|lambda|)``, the same elementary
    symmetric function of the magnitudes, which rounding moves by ``eps`` times it and a
    real move of even the slowest eigenvalue moves by its relative size."""
    if a is None or b is None:
        return a is None and b is None
    if len(a) != len(b):
        return False
    if not len(a):
        return True
    A, B = np.array(a, complex), np.array(b, complex)
    if not (np.isfinite(A).all() and np.isfinite(B).all()):
        return False
    cost = np.abs(A[:, None] - B[None, :])
    r, k = min_cost_assignment(cost)
    scale = max(1.0, float(np.max(np.abs(A))))
    if np.all(cost[r, k] <= rel * scale):
        return True
    R = max(float(np.max(np.abs(A))), float(np.max(np.abs(B))), 1e-300)
    ca, cb = np.poly(A / R), np.poly(B / R)
    size = np.poly(-np.abs(A) / R).real          # e_k(|lambda|) / R^k, all positive
    return bool(np.all(np.abs(ca - cb) <= rel * size + 1e-13))


def state_space(design, which: str = "implemented") -> control.StateSpace:
    """The linearised closed loop as a python-control ``StateSpace``.

    Input ``dref`` (all reference entries), outputs ``[dy; du]``. ``which``:
    ``"implemented"`` (UDE form), ``"implemented_true_plant"`` or ``"nominal"``.
    """
    if structures.of(design).discrete_native:
        from ..errors import DesignError
        raise DesignError(f"{design.structure} is a discrete-time scheme: it has no continuous-time "
                          "closed loop (see discrete_closed_loop)")
    kinds = {"implemented": "ude_form", "implemented_true_plant": "true", "nominal": "nominal"}
    if which not in kinds:
        from ..errors import DesignError
        raise DesignError(f"state_space: which={which!r} is not a closed loop; valid: "
                          + ", ".join(repr(k) for k in kinds))
    ctrl = linear_controller(design)
    kind = kinds[which]
    p = linear_plant(design, kind)
    A = closed_loop(ctrl, p)
    B = np.vstack([p.B @ ctrl.Dr, ctrl.Br + ctrl.Bu @ ctrl.Dr])
    an = design.analysis
    if kind == "ude_form" and structures.of(design).model == "ude_form":
        Cy = np.zeros((an.plant.m, p.A.shape[0]))
        off = 0
        for i, lam in enumerate(an.relative_degree):
            Cy[i, off] = 1.0
            off += lam
    else:
        lin = an.linearization_true if kind == "true" else an.linearization
        Cy = np.asarray(lin.C, float)
    ns = ctrl.A.shape[0]
    C = np.vstack([np.hstack([Cy, np.zeros((Cy.shape[0], ns))]),
                   np.hstack([ctrl.Dm @ p.M, ctrl.C])])
    Dm = np.vstack([np.zeros((Cy.shape[0], B.shape[1])), ctrl.Dr])
    import control      # python-control costs a second of import: only here
    return control.ss(A, B, C, Dm)
