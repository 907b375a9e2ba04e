"""Processor-in-the-loop verification on an emulated board (QEMU; mps2-an386 by default).

Choice: *replay*, not a live exchange. The host runs the closed loop (true
plant, RK4, the double library in the loop, :mod:`ude_design.simulate`) and
records the measurement and reference of every sample; the library in the
board's precision (float, or double on the Cortex-M7), cross-compiled for the
board, replays exactly that sequence under QEMU (``init`` on the first
measurement, then ``step`` per sample) and its ``u`` and ``d_hat`` are compared
sample by sample with what the same library built on the host computes on
that sequence: the host double run itself for a double library, for a float one
the design's float library (generated afresh, so an edited library is caught) built
on the host and fed the same samples. The same run counts the
instructions of every call (:mod:`ude_design.target.timing`), with one faulted
sample and the recovery after it appended to the replay (not compared). A live
exchange through semihosting would cost a QEMU round trip per sample and make
the result depend on host timing; the replay tests the same arithmetic, is
deterministic, and keeps the comparison open-loop, so a difference is the
target's and not an artefact of feedback.

Why a float library is compared with the host float library and not with the
double run: every UDE controller integrates, and fed a recorded sequence
open-loop, float and double drift apart without bound (the rounding of a state
at its fixed point is a constant bias that the estimator integrates; on a tank
level loop 3e-3 in 2000 samples, growing linearly). Whether float is enough is
therefore judged in closed loop on the host, where the feedback corrects that
drift as it will on the board (:func:`ude_design.verify.host.float_replay`: the
scenario of :func:`pil_sequence` with the float library in the loop, against
the double loop, within the PIL bounds); the PIL run checks that the board
computes what that host float library computes. Float semantics: the target is
built with ``-ffp-contract=off`` (no fused multiply-add contraction; ``-std=c99``
implies it with gcc, the flag makes it explicit), like every host build of a
library (:mod:`ude_design.codegen.clib`), so host and board compute the same
bits; only the maths library may differ in the last bits.

Bounds (:func:`pil_bounds`), over at least 1000 samples, with ``rho = 1e-3``
(float; 1e-9 for double):

* ``max |u_target - u_host| <= max(rho max |u_host|, F_u)``,
  ``F_u = 1000 eps max |d_hat_host| / sigma``;
* ``max |d_hat_target - d_hat_host| <= max(rho max |d_hat_host|, F_d)``,
  ``F_d = 1000 eps sigma max |u_host|``,

with ``eps`` the unit roundoff of the replay's precision (2^-24 float, 2^-53
double) and ``sigma`` the smallest singular value of ``b0`` (``|b0|`` for one
input), the control authority. Each bound is relative to its own signal, with an
absolute floor of a thousand rounding units of the terms the signal is computed
from: ``d_hat`` is a difference of terms of the size of ``b0 u`` (eq. 20), and
``u`` one of terms of the size of ``b0^-1 d_hat``. So a plant whose ``d`` is
identically zero (``x' = u``: ``max |d_hat|`` of 4e-15, a relative bound of 4e-18)
is not failed on rounding; the floor is far below the relative bound wherever the
signal itself is not negligible.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..codegen.clib import FP_FLAGS
from ..codegen.export import generate_library, write_library
from ..design.limits import check_sample_count
from ..errors import VerificationError, require
from ..sim.scenario import Scenario, with_duration
from ..sim.simulate import simulate
from ..target.boards import DEFAULT_BOARD, Board, get_board
from ..target.cross import build_pil_image, run_pil, size_report
from ..target.timing import (TRACE_SAMPLES, StepTiming, estimate, fault_records, restart_at,
                             instruction_counts, traced_counts)

if TYPE_CHECKING:
    from ..design.spec import Design

__all__ = ["PilVerification", "pil_verify", "pil_sequence", "pil_scenario", "pil_bounds", "control_authority",
           "timing_figures", "PIL_BOUND", "PIL_BOUND_DOUBLE", "MIN_SAMPLES", "FLOOR_ULPS",
           "UNIT_ROUNDOFF"]

PIL_BOUND = 1e-3
PIL_BOUND_DOUBLE = 1e-9
MIN_SAMPLES = 1000
#: Absolute floors: this many units of rounding of the terms a signal is computed from.
FLOOR_ULPS = 1000.0
#: Unit roundoff per precision.
UNIT_ROUNDOFF = {"float": 2.0 ** -24, "double": 2.0 ** -53}


def control_authority(design) -> float:
    """The smallest singular value of ``b0`` (``|b0|`` with one input).

    Parameters
    ----------
    design : Design

    Returns
    -------
    float
        How much ``d`` one unit of ``u`` offsets: ``d_hat`` enters ``u`` as
        ``b0^-1 d_hat``, so an error ``e`` of ``d_hat`` moves ``u`` by at most
        ``e / sigma``.
    """
    b0 = np.array(design.analysis.ude_form.b0, dtype=float)
    return float(np.linalg.svd(b0, compute_uv=False).min())


def worst_channel(diff, names) -> str:
    """The name of the column of ``diff`` (samples x channels) with the largest entry,
    for a message; empty with one channel."""
    diff = np.asarray(diff, float)
    if diff.ndim != 2 or diff.shape[1] < 2 or not diff.size:
        return ""
    col = int(np.unravel_index(int(np.nanargmax(diff)), diff.shape)[1]) if np.isfinite(diff).any() else 0
    return str(list(names)[col])


def worst_text(channel: str, kind: str) -> str:
    """``, largest on output X`` for a message, empty without a channel."""
    return f", largest on {kind} {channel}" if channel else ""


def pil_bounds(design, u, d_hat, rel: float = PIL_BOUND, precision: str = "float") -> tuple[float, float]:
    """Absolute bounds on the ``u`` and ``d_hat`` differences (module docstring).

    Parameters
    ----------
    design : Design
    u, d_hat : array_like
        The reference run's controls and estimates (any shape).
    rel : float
        The relative bound ``rho``.
    precision : {'float', 'double'}
        The precision whose rounding sets the floors (``eps``).

    Returns
    -------
    (float, float)
        ``(bound_u, bound_dhat)``.
    """
    sigma = control_authority(design)
    eps = UNIT_ROUNDOFF[precision]
    mu = float(np.max(np.abs(u))) if np.size(u) else 0.0
    md = float(np.max(np.abs(d_hat))) if np.size(d_hat) else 0.0
    return (max(rel * mu, FLOOR_ULPS * eps * md / sigma),
            max(rel * md, FLOOR_ULPS * eps * sigma * mu))


def pil_sequence(design, scenario: Scenario, samples: int | None = None):
    """The host double closed-loop run whose sequence the PIL (and the host float
    replay) replays.

    Parameters
    ----------
    design : Design
    scenario : Scenario
        Its duration is stretched to at least :data:`MIN_SAMPLES` samples.
    samples : int, optional
        Samples to run instead of the scenario's duration.

    Returns
    -------
    (SimResult, int)
        The run and the number of samples it completed.

    Raises
    ------
    VerificationError
        A run beyond the sample limit.
    """
    host = simulate(design, pil_scenario(design, scenario, samples), precision="double")
    return host, int(host.completed)


def pil_scenario(design, scenario: Scenario, samples: int | None = None) -> Scenario:
    """``scenario`` with the length :func:`pil_sequence` runs: ``samples`` samples, or
    its own duration stretched to at least :data:`MIN_SAMPLES` samples.

    The run starts cold (``init``), as the board program does, whatever the scenario's
    ``start``.

    Raises
    ------
    VerificationError
        A run beyond the sample limit.
    """
    T = design.sample_time
    n_req = samples or max(MIN_SAMPLES, check_sample_count(scenario.duration, T,
                                                           "the simulation's duration",
                                                           VerificationError,
                                                           design.plant.time_unit))
    # the board program starts with init (the step is what is compared): the host run too
    scenario = replace(scenario, start="cold") if scenario.start != "cold" else scenario
    return with_duration(scenario, n_req * T) if abs(n_req * T - scenario.duration) > T / 2 else scenario


@dataclass(frozen=True)
class PilVerification:
    """The result of :func:`pil_verify`.

    Attributes
    ----------
    samples : int
    max_abs_u_diff, max_abs_dhat_diff : float
        Largest differences target - host (the host library of the same precision on the same samples).
    max_abs_u, max_abs_dhat : float
        Largest magnitudes of the host run.
    bound : float
        The relative bound ``rho``.
    target_rcs_ok : bool
        ``init`` returned OK and every ``step`` the host's return code.
    bound_u, bound_dhat : float
        The absolute bounds (:func:`pil_bounds`, floors applied).
    trajectory_diverged : bool
        The replayed host run blew up: a replay of a diverged trajectory is no pass.
    board, precision : str
    timing : StepTiming or None
    """

    samples: int
    max_abs_u_diff: float
    max_abs_dhat_diff: float
    max_abs_u: float
    max_abs_dhat: float
    bound: float
    target_rcs_ok: bool
    bound_u: float
    bound_dhat: float
    trajectory_diverged: bool = False     # the replayed host run blew up: no pass
    board: str = DEFAULT_BOARD
    precision: str = "float"
    timing: StepTiming | None = None
    u_worst: str = ""
    dhat_worst: str = ""

    @property
    def failed(self) -> tuple:
        """Names of the metrics that failed (empty when passed)."""
        out = []
        if self.samples < MIN_SAMPLES:
            out.append(f"samples {self.samples} < {MIN_SAMPLES}")
        if self.trajectory_diverged:
            out.append("the replayed host run diverged")
        if not self.target_rcs_ok:
            out.append("return codes differ from the host's")
        if not self.max_abs_u_diff <= self.bound_u:
            out.append(f"max|du| {self.max_abs_u_diff:.3g} > {self.bound_u:.3g}"
                       + worst_text(self.u_worst, "input"))
        if not self.max_abs_dhat_diff <= self.bound_dhat:
            out.append(f"max|d_hat diff| {self.max_abs_dhat_diff:.3g} > {self.bound_dhat:.3g}"
                       + worst_text(self.dhat_worst, "output"))
        return tuple(out)

    @property
    def passed(self) -> bool:
        return not self.failed

    def summary(self) -> str:
        """One line: the numbers, then ``pass`` or ``FAIL (<the metrics that failed>)``."""
        text = (f"{self.samples} samples, max|du| {self.max_abs_u_diff:.3g} (bound {self.bound_u:.3g}), "
                f"max|d_hat diff| {self.max_abs_dhat_diff:.3g} (bound {self.bound_dhat:.3g}): ")
        return text + ("pass" if self.passed else "FAIL (" + "; ".join(self.failed) + ")")

    def to_dict(self) -> dict:
        return {"passed": self.passed, "samples": self.samples,
                "max_abs_u_diff": self.max_abs_u_diff, "max_abs_dhat_diff": self.max_abs_dhat_diff,
                "max_abs_u": self.max_abs_u, "max_abs_dhat": self.max_abs_dhat,
                "bound": self.bound_u, "bound_dhat": self.bound_dhat, "relative_bound": self.bound,
                "target_rcs_ok": self.target_rcs_ok, "trajectory_diverged": self.trajectory_diverged,
                "board": self.board, "precision": self.precision, "failed": list(self.failed)}


def pil_verify(design: Design, scenario: Scenario, *, float_lib_dir: str | Path | None = None,
               work_dir: str | Path | None = None, samples: int | None = None,
               board: str | Board = DEFAULT_BOARD, precision: str | None = None,
               lib_dir: str | Path | None = None, clock_hz: float | None = None,
               opt: str = "-Os") -> PilVerification:
    """Replay a host closed-loop run on an emulated board, compare, and time the calls.

    Parameters
    ----------
    design : Design
    scenario : Scenario
        The host closed loop (lengthened or shortened to ``samples``).
    float_lib_dir, lib_dir : path-like, optional
        An existing library in the replay's precision (``float_lib_dir`` is the
        older name); generated into a temporary folder when neither is given.
    work_dir : path-like, optional
        Where the image is built (kept).
    samples : int, optional
        Samples to replay (default: the scenario, at least :data:`MIN_SAMPLES`).
    board : str or Board, optional
        A board of :mod:`ude_design.target.boards`.
    precision : str, optional
        ``"float"`` or ``"double"``; the board's default when None.
    clock_hz : float, optional
        CPU clock of the CPU load; the board's default when None.
    opt : str, optional
        Optimisation flag of the image (``-Os`` by default).

    Returns
    -------
    PilVerification
        With ``timing`` (:class:`ude_design.target.timing.StepTiming`).

    Raises
    ------
    VerificationError
        For a wrong ``design`` or ``scenario`` or a run beyond the sample limit.
    TargetToolchainMissing, TargetBuildError, TargetRunError, UnknownBoardError
    """
    from ..design.spec import Design
    require(design, Design, "design", VerificationError, "Design (from ude_design.design.design)")
    require(scenario, Scenario, "scenario", VerificationError, "Scenario (from scenario_from_table)")
    b = get_board(board)
    precision = precision or b.precision
    dtype = np.float32 if precision == "float" else np.float64
    T = design.sample_time
    host, n = pil_sequence(design, scenario, samples)
    given = lib_dir or float_lib_dir
    m = design.plant.m
    with tempfile.TemporaryDirectory(prefix="ude_pil_") as tmp:
        lib = Path(given) if given else Path(tmp) / precision
        if given is None:
            write_library(generate_library(design, precision), lib)
        host_replay = None
        if precision == "float":
            # the reference is the design's own float library: the one just generated, or
            # a fresh one when the library under test was given (it may have been edited)
            ref_lib = lib if given is None else Path(tmp) / "host_float"
            if given is not None:
                write_library(generate_library(design, "float"), ref_lib)
            host_replay = _host_replay(ref_lib, host, n)
        work = Path(work_dir) if work_dir else Path(tmp) / "build"
        elf = build_pil_image(lib, design.name, work, board=b, opt=opt, extra_cflags=FP_FLAGS)
        f_meas, f_ref = fault_records(host.meas[:n], host.ref[:n],
                                      restart=restart_at(lib, design.name), precision=precision)
        res = run_pil(elf, host.meas[0], np.vstack([host.meas[:n], f_meas]),
                      np.vstack([host.ref[:n], f_ref]), nu=m, ny=m, dtype=dtype, board=b)
        k = min(TRACE_SAMPLES, n)
        traced = traced_counts(elf, design.name, host.meas[0], np.vstack([host.meas[:k], f_meas]),
                               np.vstack([host.ref[:k], f_ref]), nu=m, ny=m, dtype=dtype, board=b)
    counts = instruction_counts(res, b)
    _check_trace(counts, traced, k, b.name)
    # the board's clock counts cycles per second: the sample time in seconds, whatever
    # the plant's time unit
    timing = estimate(counts, traced, board=b, precision=precision, samples=n,
                      sample_time=design.plant.seconds(T),
                      clock_hz=clock_hz, rc=res.rc)
    u_t, dh_t, rc_t = res.u[:n], res.d_hat[:n], res.rc[:n]
    ref_u, ref_dh = host_replay if host_replay is not None else (host.u[:n], host.d_hat[:n])
    du = np.abs(u_t.astype(float) - ref_u)
    dd = np.abs(dh_t.astype(float) - ref_dh)
    rel = PIL_BOUND if precision == "float" else PIL_BOUND_DOUBLE
    bu, bd = pil_bounds(design, host.u[:n], host.d_hat[:n], rel=rel, precision=precision)
    return PilVerification(
        samples=int(n), max_abs_u_diff=float(du.max()), max_abs_dhat_diff=float(dd.max()),
        max_abs_u=float(np.abs(host.u[:n]).max()), max_abs_dhat=float(np.abs(host.d_hat[:n]).max()),
        bound=rel, target_rcs_ok=bool(res.init_rc == 0 and np.all(rc_t == host.rc[:n])),
        bound_u=bu, bound_dhat=bd,
        trajectory_diverged=bool(host.diverged), board=b.name, precision=precision, timing=timing,
        u_worst=worst_channel(du, design.plant.inputs),
        dhat_worst=worst_channel(dd, design.plant.output_names))


def _host_replay(lib, host, n: int):
    """``u`` and ``d_hat`` of the float library in ``lib`` built on the host (with the
    target's float semantics), fed the first ``n`` samples of ``host`` open-loop as the
    board is."""
    from ..codegen.clib import load_controller
    ctl = load_controller(lib)
    ctl.init(host.meas[0])
    m = host.u.shape[1]
    U, D = np.zeros((n, m)), np.zeros((n, m))
    for k in range(n):
        _, U[k], D[k] = ctl.step(host.meas[k], host.ref[k])
    return U, D


def _check_trace(counts, traced, k: int, board: str) -> None:
    """The SysTick counts of the first ``k`` samples must equal QEMU's trace of the same calls."""
    from ..target.cross import TargetRunError
    for fn in ("step", "output", "update"):
        systick = getattr(counts, fn)[:k].tolist()
        trace = [len(c) for c in traced[fn][:k]]
        if systick != trace:
            raise TargetRunError(f"{board}: {fn} counted {systick} instructions by SysTick but "
                                 f"{trace} in QEMU's trace")


def timing_figures(result: PilVerification) -> tuple[dict, str]:
    """The timing of a PIL run as JSON keys and as one line of text (for ``run`` and the report).

    Parameters
    ----------
    result : PilVerification
        From :func:`pil_verify`.

    Returns
    -------
    (dict, str)
        ``StepTiming.to_dict()`` plus ``board`` and ``precision``, and its one-line text;
        ``({}, "")`` when the result carries no timing.
    """
    if result.timing is None:
        return {}, ""
    return ({"board": result.board, "precision": result.precision, **result.timing.to_dict()},
            result.timing.text())


def sizes(design, *, float_lib_dir=None, work_dir=None, opt: str = "-Os", board=DEFAULT_BOARD,
          precision: str | None = None):
    """``(library SizeReport, baseline SizeReport or None)`` on a board.

    Parameters
    ----------
    design : Design
    float_lib_dir : path-like, optional
        An existing library in ``precision`` (generated when None).
    work_dir : path-like, optional
    opt : str, optional
    board : str or Board, optional
    precision : str, optional
        The board's default when None; the baseline is built in the same precision.

    Returns
    -------
    (SizeReport, SizeReport or None)
    """
    from ..resources import baseline_dir
    b = get_board(board)
    precision = precision or b.precision
    with tempfile.TemporaryDirectory(prefix="ude_size_") as tmp:
        lib = Path(float_lib_dir) if float_lib_dir else Path(tmp) / precision
        if float_lib_dir is None:
            write_library(generate_library(design, precision), lib)
        work = Path(work_dir) if work_dir else Path(tmp)
        mine = size_report(lib, design.name, work / "lib", opt=opt, board=b)
        base = None
        bdir = baseline_dir()
        if (bdir / "wing_rock_hand.c").is_file():
            extra = ("-DWING_ROCK_HAND_DOUBLE",) if precision == "double" else ()
            base = size_report(bdir, "wing_rock_hand", work / "baseline", opt=opt, board=b,
                               extra_cflags=extra)
        return mine, base
