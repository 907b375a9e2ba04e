"""Numeric limits of a design: what the design stage refuses before any later stage runs.

Every verb (``design``, ``generate``, ``verify``, ``run``, ``target``) goes through
:func:`ude_design.design.spec.design`, which applies these checks, so ``generate``
refuses exactly what ``design`` refuses. Each limit is a number that no working
controller comes near, and beyond which a later stage would compute with infinities
or with numbers that hold no correct digit (see ``docs/design.md``, "Numeric limits").

* Poles: finite, ``|p| <= MAX_POLE_MAGNITUDE`` (1e8 rad/s), negative real part
  unless ``allow_unstable`` (:mod:`ude_design.design.gains`, :mod:`~ude_design.design.spec`).
* Times (the UDE filter's ``tau``, the sample time ``T``): ``MIN_TIME <= value <=
  MAX_TIME`` (1e-8 s to 1e8 s; 1e-8 s is the time constant of the fastest pole
  allowed).
* The plant at the operating point: its linearisation (nominal and real), ``a_bar``
  and ``B0`` finite, with entries of at most ``MAX_MODEL_ENTRY`` (1e100) in
  magnitude, so that products of a few of them stay within double precision (the
  generated float C has its own, tighter range check).
* Sampling: the fastest growing mode ``rho`` of the plant (largest real part of the
  eigenvalues of its linearisation and of the UDE form) must satisfy
  ``rho T <= MAX_SAMPLE_GROWTH = ln(1/eps) = 36``: beyond it the open loop grows by
  more than ``1/eps = 4.5e15`` over one sample and the sampled loop's eigenvalues
  hold no correct digit.
* Conditioning (high relative degree): the gains, held in double precision, must
  place their poles within ``POLE_SHIFT_LIMIT`` (10 %, relative) of the requested
  ones. The gains of a ``lambda``-fold pole at ``-w`` grow like ``w^lambda`` and the
  poles they place split by about ``eps^(1/lambda)``; the default design of an
  integrator chain crosses the limit at relative degree 12 (gains near 1e25).
  Beyond it every later stage (eigenvalues, the generated C) works with poles it
  cannot hold, so the design is refused with the measured shift; the check costs
  one eigenvalue computation per channel, so the refusal is immediate.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import DesignError
from .assignment import min_cost_assignment
from .gains import MAX_POLE_MAGNITUDE

__all__ = ["MIN_TIME", "MAX_TIME", "MAX_SAMPLE_GROWTH", "MAX_MODEL_ENTRY", "POLE_SHIFT_LIMIT",
           "MAX_POLE_MAGNITUDE", "check_time", "check_plant_numbers", "check_sampling",
           "check_placed_poles", "observer_polynomial", "gain_floats", "MAX_SIMULATION_SAMPLES",
           "check_sample_count"]

MIN_TIME = 1.0 / MAX_POLE_MAGNITUDE
MAX_TIME = 1e8
MAX_SAMPLE_GROWTH = math.log(1.0 / np.finfo(float).eps)
MAX_MODEL_ENTRY = 1e100
POLE_SHIFT_LIMIT = 0.1

#: Longest simulation, closed-loop verification or PIL replay, in samples: 1e7 samples
#: (2.8 hours at 1 ms) keep the arrays of a run within a few hundred megabytes.
MAX_SIMULATION_SAMPLES = 10_000_000


def check_sample_count(duration: float, T: float, what: str, error=DesignError,
                       unit: str = "s") -> int:
    """The number of samples of a run of ``duration``, refused beyond the limit.

    Parameters
    ----------
    duration : float
        Length of the run (s).
    T : float
        Sample time (s).
    what : str
        What sets the duration (``"--duration"``, ``"[simulation].duration"``), for messages.
    error : type, default DesignError
        The :class:`~ude_design.errors.UdeDesignError` subclass to raise.
    unit : str
        The plant's time unit, for messages (``duration`` and ``T`` are in it).

    Returns
    -------
    int
        ``round(duration / T)``.

    Raises
    ------
    UdeDesignError
        (``error``) when ``duration`` is not finite or the run would take more than
        :data:`MAX_SIMULATION_SAMPLES` samples; checked before anything is allocated.
    """
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise error(f"{what} must be a positive time ({unit}), got {duration!r}")
    n = duration / T
    if not n <= MAX_SIMULATION_SAMPLES:
        raise error(f"{what} = {duration:g} {unit} is {n:.3g} samples of {T:g} {unit}; at most "
                    f"{MAX_SIMULATION_SAMPLES:.0e} samples ({MAX_SIMULATION_SAMPLES * T:g} {unit}) "
                    "are simulated")
    return int(round(n))


def check_time(value, what: str, unit: str = "s") -> float:
    """A time constant or sample time in ``[MIN_TIME, MAX_TIME]`` (in the plant's time
    unit ``unit``, named in messages).

    Parameters
    ----------
    value : int or float
        The time (s).
    what : str
        Its name (``"[design].sample_time"``), for messages.

    Returns
    -------
    float

    Raises
    ------
    DesignError
        For a value that is not a finite positive number in the range.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 \
            or not math.isfinite(value):
        raise DesignError(f"{what} must be a positive number, got {value!r}")
    if not MIN_TIME <= value <= MAX_TIME:
        raise DesignError(f"{what} = {value:g} {unit} is outside {MIN_TIME:g} {unit} to "
                          f"{MAX_TIME:g} {unit} "
                          "(the range a sampled controller's times can have)")
    return float(value)


def _fmt(A) -> str:
    bad = [(i, j) for i, j in zip(*np.nonzero(~np.isfinite(A)))]
    i, j = bad[0]
    return f"entry ({i + 1}, {j + 1}) is {A[i, j]}"


def check_plant_numbers(analysis) -> None:
    """The plant's numbers at the operating point, as the design uses them (module docstring).

    Parameters
    ----------
    analysis : Analysis
        The analysis of the plant.

    Raises
    ------
    DesignError
        When the linearisation, ``a_bar`` or ``B0`` is not finite or has an entry beyond
        ``MAX_MODEL_ENTRY``.
    """
    plant = analysis.plant
    for label, lin in (("nominal", analysis.linearization), ("real", analysis.linearization_true)):
        for name in ("A", "B", "C"):
            M = np.asarray(getattr(lin, name), float)
            if not np.all(np.isfinite(M)):
                raise DesignError(
                    f"the {label} plant's linearisation at the operating point is not finite "
                    f"({name}: {_fmt(M)}): a term overflows or divides by zero there (such as "
                    "exp(1000), a parameter of 1e308 or a zero parameter in a denominator); "
                    "rescale the model or choose another operating point")
            huge = np.abs(M).max(initial=0.0)
            if huge > MAX_MODEL_ENTRY:
                raise DesignError(
                    f"the {label} plant's linearisation at the operating point has an entry of "
                    f"{huge:.3g} ({name}), beyond {MAX_MODEL_ENTRY:g}: products of such numbers "
                    "overflow double precision; rescale the model (units)")
    uf = analysis.ude_form
    for i, a_bar in enumerate(uf.a_bar):
        a = np.asarray(a_bar, float)
        oname = plant.output_names[i]
        if not np.all(np.isfinite(a)) or np.abs(a).max(initial=0.0) > MAX_MODEL_ENTRY:
            raise DesignError(f"a_bar of output {oname!r} = {[float(v) for v in a]} is not a finite "
                              f"number of at most {MAX_MODEL_ENTRY:g}; rescale the model (units)")
    B0 = np.asarray(uf.b0, float)
    if not np.all(np.isfinite(B0)):
        raise DesignError(f"b0 = {B0.tolist()} is not finite")
    if np.abs(B0).max(initial=0.0) > MAX_MODEL_ENTRY:
        raise DesignError(f"b0 = {B0.tolist()} exceeds {MAX_MODEL_ENTRY:g} in magnitude: rescale "
                          "the input (units) or the model")


def _companion_poles(a) -> np.ndarray:
    """Eigenvalues of ``A_p`` (eq. 26), last row ``a``: roots of ``s^n - a_n s^(n-1) - ... - a_1``."""
    if not len(a):
        return np.zeros(0)
    with np.errstate(all="ignore"):
        coeffs = np.concatenate([[1.0], -np.asarray(a, float)[::-1]])
        return np.roots(coeffs) if np.all(np.isfinite(coeffs)) else np.array([np.inf])


def check_sampling(analysis, T: float) -> None:
    """``rho T <= MAX_SAMPLE_GROWTH`` for the plant's fastest growing mode ``rho``.

    Parameters
    ----------
    analysis : Analysis
    T : float
        The sample time (s).

    Raises
    ------
    DesignError
        When the open loop grows by more than ``1/eps`` over one sample.
    """
    rates = [0.0]
    for lin in (analysis.linearization, analysis.linearization_true):
        A = np.asarray(lin.A, float)
        if A.size:
            rates.append(float(np.max(np.linalg.eigvals(A).real)))
    for a in analysis.ude_form.a_bar:
        poles = _companion_poles(a)
        if poles.size:
            rates.append(float(np.max(poles.real)))
    rho = max(rates)
    tu = analysis.plant.time_unit
    if rho * T > MAX_SAMPLE_GROWTH:
        raise DesignError(
            f"[design].sample_time = {T:g} {tu} is too long for this plant: its fastest mode "
            f"grows at {rho:.4g} 1/{tu}, by e^{rho * T:.3g} over one sample, beyond the "
            f"e^{MAX_SAMPLE_GROWTH:.0f} double precision resolves; use a sample time below "
            f"{MAX_SAMPLE_GROWTH / rho:.3g} {tu} "
            "(a stable loop needs far less)")


def observer_polynomial(a_bar, L, tau=None) -> np.ndarray:
    """Coefficients (highest first) of ``det(sI - A_p + L C_p)`` in floating point.

    With ``tau``, the implemented estimator's ``s det(sI - A_p + L C_p) + beta_lam/tau``
    (first-order filter; see :mod:`ude_design.design.stability`).

    Parameters
    ----------
    a_bar : sequence of float
    L : sequence of float
        The gains, as the controller holds them (double).
    tau : float, optional

    Returns
    -------
    numpy.ndarray
    """
    lam = len(a_bar)
    a = [0.0] + [float(v) for v in a_bar]
    beta = [0.0] + [float(v) for v in L]
    c = [1.0]
    with np.errstate(all="ignore"):
        for j in range(1, lam + 1):
            # inverse of gains.observer_gains' triangular solve
            c.append(beta[j] - a[lam - j + 1] - sum(beta[k] * a[lam - j + k + 1] for k in range(1, j)))
        c = np.array(c)
        if tau is not None:
            c = np.concatenate([c, [beta[lam] / float(tau)]])
    return c


def gain_floats(gains, where: str) -> np.ndarray:
    """Exact gains as doubles.

    Parameters
    ----------
    gains : sequence of sympy.Rational or float
    where : str
        The specification, for messages.

    Returns
    -------
    numpy.ndarray

    Raises
    ------
    DesignError
        When a gain overflows double precision.
    """
    out = []
    for g in gains:
        try:
            v = float(g)
        except OverflowError:
            v = math.inf
        out.append(v)
    v = np.array(out)
    if not np.all(np.isfinite(v)):
        raise DesignError(
            f"{where}: the gains overflow double precision (relative degree {len(v)} with these "
            "poles); choose slower poles or an output of lower relative degree")
    return v


def check_placed_poles(requested, coeffs, gains, where: str) -> float:
    """The conditioning limit: the poles ``coeffs`` place vs the ``requested`` ones.

    Parameters
    ----------
    requested : sequence of complex
        The poles asked for.
    coeffs : numpy.ndarray
        The characteristic polynomial (highest first) as the gains in double realise it.
    gains : sequence
        The exact gains (for the message and the overflow check).
    where : str
        The specification (``"[design].observer"``), for messages.

    Returns
    -------
    float
        The largest relative shift of a pole (matched one to one).

    Raises
    ------
    DesignError
        When a gain overflows double precision or a pole shifts by more than
        ``POLE_SHIFT_LIMIT``.
    """
    g = gain_floats(gains, where)
    req = np.array(requested, complex)
    if not req.size:
        return 0.0
    with np.errstate(all="ignore"):
        placed = np.roots(coeffs) if np.all(np.isfinite(coeffs)) else None
    if placed is None or placed.size != req.size or not np.all(np.isfinite(placed)):
        shift = math.inf
    else:
        with np.errstate(over="ignore"):     # a pole far from a requested 0: +inf, unmatched
            cost = np.abs(req[:, None] - placed[None, :]) / np.maximum(np.abs(req), 1e-300)[:, None]
        try:
            r, k = min_cost_assignment(cost)
            shift = float(cost[r, k].max())
        except ValueError:                  # no pairing avoids an infinite shift
            shift = math.inf
    if shift > POLE_SHIFT_LIMIT:
        biggest = float(np.max(np.abs(g))) if g.size else 0.0
        mags = np.abs(req)
        if mags.min() > 0 and mags.max() / mags.min() > 1e6 and np.isfinite(shift):
            # not fast poles but a spread: the slow one is lost beside the fast ones
            slow = complex(req[int(np.argmin(mags))])
            slow_text = f"{slow.real:.3g}" if not slow.imag else f"{slow.real:.3g}{slow.imag:+.3g}j"
            raise DesignError(
                f"{where}: the poles span {mags.max() / mags.min():.2g} in magnitude (pole "
                f"{slow_text} beside {mags.max():.3g}): held in double the gains place the slow "
                f"one up to {shift:.0%} away from where it was asked (limit "
                f"{POLE_SHIFT_LIMIT:.0%}); bring the slowest pole nearer the others "
                "(docs/design.md, numeric limits)")
        raise DesignError(
            f"{where}: the gains (largest {biggest:.3g}) are beyond what double precision holds: "
            f"held in double they place the {req.size} poles up to {shift:.0%} away from the "
            f"requested ones (limit {POLE_SHIFT_LIMIT:.0%}); choose distinct, slower poles or an "
            "output of lower relative degree (docs/design.md, numeric limits)")
    return shift
