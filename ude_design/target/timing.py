"""Instructions, cycles and CPU load of a library's calls on an emulated board.

QEMU does not model cycles, but under ``-icount shift=N`` it advances the
virtual clock by 2**N ns per executed instruction, and SysTick counts that
clock. The PIL program (``codegen/target/common/pil_main.c.in``) reads SysTick
around every ``step``, ``output`` and ``update`` call, and around the same
calls of two-instruction stand-ins; :func:`instruction_counts` turns the ticks
into instructions::

    n(call) = round(ticks(call) / t) - round(ticks(empty call) / t) + 2

with ``t`` the ticks per instruction of the board's clock (``2**N ns x
sysclk_hz``), checked on the target: 64 nops against an empty measurement. ``n`` is the
number of instructions from the first instruction of the called function to
its return, callees (libm, the soft-float routines of libgcc) included: what
QEMU's own trace counts for the call (:func:`traced_counts`).

Cycles are estimated from the instructions (:func:`estimate`): the executed
mix of ``step`` is read from QEMU's trace of a short replay (the first
:data:`TRACE_SAMPLES` samples and the fault samples), each class gets the
core's published cycle range (:mod:`ude_design.target.cycles`), and::

    cycles low  = mean instructions of step x (cycles low of the mix / instructions of the mix)
    cycles high = max instructions of step  x (cycles high of the mix / instructions of the mix)
    CPU load    = cycles high / (clock_hz x sample time) x 100 %

The maximum is taken over the replayed samples *and* the fault samples
appended to them (:func:`fault_records`): a sample with a non-finite
measurement, and, for a library with the restart rule (``<NAME>_RESTART_AT``
in its header), the recovery from a burst of absurd measurements, so every
fault path of the C contract is in the worst case.
"""

from __future__ import annotations

import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .boards import Board, get_board
from .cross import PilResult, TargetRunError, _pil_input_bytes, _require_toolchain
from .cycles import CORES, instruction_cycles
from .trace import calls_of, disassemble, symbol_address, trace_pcs

__all__ = ["CallCounts", "StepTiming", "EMPTY_CALL_INSTRUCTIONS", "TRACE_SAMPLES", "percent",
           "fault_records", "instruction_counts", "executed_mix", "estimate", "traced_counts",
           "count_library", "restart_at"]

#: Instructions of the stand-in calls (``movs r0, #0; bx lr``).
EMPTY_CALL_INSTRUCTIONS = 2
#: Samples of the replay traced for the instruction mix (plus the fault samples).
TRACE_SAMPLES = 3
_NOPS = 64


@dataclass(frozen=True, eq=False)
class CallCounts:
    """Instructions of every timed call of a replay.

    Attributes
    ----------
    step, output, update : numpy.ndarray
        Instructions per sample, shape (N,), int64.
    ticks_per_instruction : float
        From the board's clock (the target's 64-nop measurement agrees within 1 %).
    empty : tuple of int
        Instructions the measurement of the empty step, output and update calls counted.
    """

    step: np.ndarray
    output: np.ndarray
    update: np.ndarray
    ticks_per_instruction: float
    empty: tuple


def restart_at(lib_dir, name: str) -> int | None:
    """``<NAME>_RESTART_AT`` of a library: consecutive numeric faults before a restart.

    Parameters
    ----------
    lib_dir : path-like
        Folder with ``<name>.h``.
    name : str
        The library prefix.

    Returns
    -------
    int or None
        The header's default, None when the library has no restart rule.
    """
    text = (Path(lib_dir) / f"{name}.h").read_text(encoding="utf-8")
    m = re.search(rf"^#define {re.escape(name.upper())}_RESTART_AT\s+(\d+)", text, re.M)
    return int(m.group(1)) if m else None


def fault_records(meas: np.ndarray, ref: np.ndarray, *, restart: int | None = None,
                  precision: str = "float") -> tuple[np.ndarray, np.ndarray]:
    """The samples appended to a replay so that the fault paths are timed.

    * one sample with every measurement entry NaN: ``ERR_MEAS``; ``u`` is held and
      the estimator runs without correction;
    * with ``restart`` (the library's ``<NAME>_RESTART_AT``, N): N samples with the
      measurement at the largest finite value of the precision, whose computed
      values overflow: ``ERR_NUMERIC``, nothing committed, and the N-th restarts
      the controller from that measurement (``ERR_NUMERIC | RESTARTED``); then N
      good samples, which overflow against the absurd state until the N-th
      restarts from the good measurement: the recovery;
    * the last good sample again: the first sample after the faults.

    Parameters
    ----------
    meas, ref : numpy.ndarray
        The replay's measurements (N, NMEAS) and references (N, NREF).
    restart : int, optional
        The library's restart count; None for a library without the rule.
    precision : {'float', 'double'}
        The library's precision (the absurd measurement is its largest finite value).

    Returns
    -------
    (numpy.ndarray, numpy.ndarray)
        Measurements and references of the appended samples.
    """
    m_last, r_last = np.asarray(meas, float)[-1], np.asarray(ref, float)[-1]
    rows = [np.full_like(m_last, np.nan)]
    if restart:
        big = float(np.finfo(np.float32 if precision == "float" else np.float64).max)
        rows += [np.full_like(m_last, big)] * restart + [m_last] * restart
    rows.append(m_last)
    return np.vstack(rows), np.vstack([r_last] * len(rows))


def instruction_counts(res: PilResult, board=None) -> CallCounts:
    """Instructions of every call from the SysTick ticks of a replay (module docstring).

    Parameters
    ----------
    res : PilResult
        From :func:`ude_design.target.cross.run_pil`.
    board : str or Board, optional
        Defaults to the board the replay ran on.

    Returns
    -------
    CallCounts

    Raises
    ------
    TargetRunError
        The measured ticks per instruction differ from the board's clock by
        more than 1 %, a tick figure is not a whole number of instructions, or
        the empty measurements differ between calibration rounds.
    """
    b = get_board(board or res.board)
    expected = b.ticks_per_instruction(res.icount_shift)
    cal = np.asarray(res.calibration, dtype=float)
    measured = float(np.mean((cal[:, 4] - cal[:, 3]) / _NOPS))
    if abs(measured - expected) > 0.01 * expected:
        raise TargetRunError(f"{b.name}: SysTick advances {measured:.4g} ticks per instruction, "
                             f"expected {expected:.4g} (2**{res.icount_shift} ns at {b.sysclk_hz:g} Hz)")
    # the nop block confirms the clock; the exact figure converts (the measured one is
    # itself read to +-1 tick, which over a 2000-instruction call is 0.1 instruction)
    tpi = expected

    def whole(ticks, what):
        x = np.asarray(ticks, dtype=float) / tpi
        n = np.rint(x)
        # ticks are read with +-1 tick: a whole number of instructions within 2/t
        if np.any(np.abs(x - n) > max(2.0 / tpi, 0.1)):
            raise TargetRunError(f"{b.name}: {what} ticks are not whole instructions "
                                 f"(t = {tpi:.4g} ticks per instruction)")
        return n.astype(np.int64)

    empty = whole(cal[:, :3], "calibration")
    if np.any(empty != empty[0]):
        raise TargetRunError(f"{b.name}: the empty measurements differ between rounds: {empty.tolist()}")
    n = whole(res.ticks, "call") - empty[0] + EMPTY_CALL_INSTRUCTIONS
    return CallCounts(step=n[:, 0], output=n[:, 1], update=n[:, 2], ticks_per_instruction=tpi,
                      empty=tuple(int(v) for v in empty[0]))


def traced_counts(elf, name: str, meas0, meas, ref, *, nu: int, ny: int, dtype, board,
                  work_dir=None) -> dict:
    """Replay under QEMU's one-line-per-instruction trace; the instructions of each call.

    Parameters
    ----------
    elf : path-like
        A PIL image (:func:`ude_design.target.cross.build_pil_image`).
    name : str
        The library prefix.
    meas0, meas, ref : array_like
        As for :func:`ude_design.target.cross.run_pil` (keep it short: every
        instruction is logged).
    nu, ny : int
    dtype : numpy dtype
        The library's real type.
    board : str or Board
    work_dir : path-like, optional
        Keep the trace here (default: a temporary folder).

    Returns
    -------
    dict
        ``"step"``, ``"output"``, ``"update"``: per call, the list of executed
        addresses (:func:`ude_design.target.trace.calls_of`); ``"insns"``: the
        disassembly.

    Raises
    ------
    TargetRunError
        The traced run failed, or a call's count is missing.
    """
    b = get_board(board)
    tc = _require_toolchain()
    dt = np.dtype(dtype)
    ms = np.atleast_2d(np.asarray(meas, float).reshape(len(meas), -1))
    rf = np.asarray(ref, float).reshape(ms.shape[0], -1)
    with tempfile.TemporaryDirectory(prefix="ude_trace_") as tmp:
        cwd = Path(work_dir) if work_dir else Path(tmp)
        cwd.mkdir(parents=True, exist_ok=True)
        (cwd / "pil_in.bin").write_bytes(
            _pil_input_bytes(np.asarray(meas0, float).ravel(), ms, rf, nu, ny, dt))
        try:
            pcs = trace_pcs(tc.qemu, b.name, elf, cwd, log=cwd / "trace.log")
            insns = disassemble(elf, tc.gcc)
            out: dict[str, Any] = {"insns": insns}
            for fn in ("step", "output", "update"):
                out[fn] = calls_of(pcs, symbol_address(elf, tc.gcc, f"{name}_{fn}"), insns)
        except (RuntimeError, KeyError) as exc:
            raise TargetRunError(f"{b.name}: traced replay: {exc}") from exc
    if any(len(out[fn]) != ms.shape[0] for fn in ("step", "output", "update")):
        raise TargetRunError(f"{b.name}: the trace holds {len(out['step'])} step calls, expected "
                             f"{ms.shape[0]}")
    return out


def executed_mix(calls, insns) -> dict:
    """Executed instructions per (class, registers) over a set of traced calls.

    Parameters
    ----------
    calls : list of list of int
        Executed addresses per call (:func:`traced_counts`).
    insns : dict
        The disassembly.

    Returns
    -------
    dict
        ``(class, registers) -> count``.
    """
    mix: dict = {}
    for call in calls:
        for pc in call:
            i = insns[pc]
            mix[(i.cls, i.regs)] = mix.get((i.cls, i.regs), 0) + 1
    return mix


@dataclass(frozen=True)
class StepTiming:
    """What a step costs on a board (module docstring for the rules).

    Attributes
    ----------
    board, core : str
    precision : str
    samples : int
        Replayed samples (the mean is over these).
    fault_samples : int
        Samples appended for the fault path (in the maximum).
    step, output, update : dict
        ``{"mean": float, "max": int}`` instructions.
    cpi_low, cpi_high : float
        Cycles per instruction of the executed mix of ``step``, low and high.
    cycles_low, cycles_high : float
        ``step.mean x cpi_low`` and ``step.max x cpi_high``.
    clock_hz : float
    sample_time : float
        Seconds (the plant's sample time converted from its ``time_unit``: the clock
        counts cycles per second).
    mix : dict
        Executed instructions of the traced steps per class.
    fault_step : tuple of int
        Instructions of ``step`` in the appended fault samples (in ``step["max"]``).
    fault_rc : tuple of int
        Return codes of ``step`` in the appended fault samples.
    """

    board: str
    core: str
    precision: str
    samples: int
    fault_samples: int
    step: dict
    output: dict
    update: dict
    cpi_low: float
    cpi_high: float
    cycles_low: float
    cycles_high: float
    clock_hz: float
    sample_time: float
    mix: dict = field(default_factory=dict)
    fault_step: tuple = ()
    fault_rc: tuple = ()

    @property
    def cpu_load_percent(self) -> float:
        """Share of the sample time the dearest step takes at ``clock_hz`` (high estimate)."""
        return 100.0 * self.cycles_high / (self.clock_hz * self.sample_time)

    def to_dict(self) -> dict:
        """The JSON keys of ``ude-design target`` (docs/target.md).

        Returns
        -------
        dict
        """
        return {
            "core": self.core,
            "instructions_per_step": dict(self.step),
            "instructions_output": dict(self.output),
            "instructions_update": dict(self.update),
            "cycles_per_step_estimate": {"low": self.cycles_low, "high": self.cycles_high},
            "clock_hz": self.clock_hz,
            "cpu_load_percent": self.cpu_load_percent,
            "timing_samples": self.samples,
            "instructions_fault_samples": list(self.fault_step),
            "fault_sample_codes": list(self.fault_rc),
        }

    def text(self) -> str:
        """One line: instructions, cycle range and CPU load.

        Returns
        -------
        str
        """
        return (f"{self.board} ({CORES[self.core].title}, {self.precision}): step "
                f"{self.step['mean']:.0f} instructions mean, {self.step['max']} max (fault path "
                f"included); output {self.output['max']}, update {self.update['max']} max; "
                f"{self.cycles_low:.0f}-{self.cycles_high:.0f} cycles; CPU load "
                f"{percent(self.cpu_load_percent)} % at {self.clock_hz / 1e6:g} MHz and "
                f"T = {self.sample_time:g} s")


def percent(value: float) -> str:
    """A CPU load for text: two significant digits, whole numbers from 100 % up.

    Parameters
    ----------
    value : float
        Percent.

    Returns
    -------
    str
    """
    return f"{value:.2g}" if value < 100 else f"{value:.0f}"


def _stats(a: np.ndarray, n_mean: int) -> dict:
    return {"mean": float(np.mean(a[:n_mean])), "max": int(np.max(a))}


def estimate(counts: CallCounts, traced: dict, *, board, precision: str, samples: int,
             sample_time: float, clock_hz: float | None = None, rc=None) -> StepTiming:
    """Cycle range and CPU load from the instruction counts and the traced mix.

    Parameters
    ----------
    counts : CallCounts
        Of the replay: its first ``samples`` entries are the replayed samples,
        the rest the fault samples.
    traced : dict
        From :func:`traced_counts`.
    board : str or Board
    precision : str
        The library's precision (reported).
    samples : int
        Replayed samples (the mean is taken over these).
    sample_time : float
        The design's sample time (s).
    clock_hz : float, optional
        CPU clock; the board's default when None.
    rc : array_like, optional
        Return codes of ``step`` per sample (the fault samples' are reported).

    Returns
    -------
    StepTiming

    Raises
    ------
    ValueError
        ``clock_hz`` is not a positive finite number.
    """
    b: Board = get_board(board)
    clock = b.clock_hz if clock_hz is None else float(clock_hz)
    if not np.isfinite(clock) or clock <= 0:
        raise ValueError(f"clock_hz must be a positive number, got {clock_hz!r}")
    mix = executed_mix(traced["step"], traced["insns"])
    total = sum(mix.values())
    lo = sum(instruction_cycles(b.core, c, r)[0] * k for (c, r), k in mix.items())
    hi = sum(instruction_cycles(b.core, c, r)[1] * k for (c, r), k in mix.items())
    by_class: dict = {}
    for (c, _), k in sorted(mix.items()):
        by_class[c] = by_class.get(c, 0) + k
    st = _stats(counts.step, samples)
    return StepTiming(
        board=b.name, core=b.core, precision=precision, samples=int(samples),
        fault_samples=int(len(counts.step) - samples), step=st,
        output=_stats(counts.output, samples), update=_stats(counts.update, samples),
        cpi_low=lo / total, cpi_high=hi / total, cycles_low=st["mean"] * lo / total,
        cycles_high=st["max"] * hi / total, clock_hz=clock, sample_time=float(sample_time),
        mix=by_class, fault_step=tuple(int(v) for v in counts.step[samples:]),
        fault_rc=() if rc is None else tuple(int(v) for v in np.asarray(rc)[samples:]))


def count_library(lib_dir, name: str, meas0, meas, ref, *, nu: int, ny: int, board,
                  precision: str = "float", opt: str = "-Os", work_dir=None,
                  extra_cflags=()) -> CallCounts:
    """Build a library's PIL image for a board, replay a sequence and count every call.

    Parameters
    ----------
    lib_dir : path-like
        Folder with ``<name>.h`` and ``<name>.c``.
    name : str
        The library prefix.
    meas0, meas, ref : array_like
        As for :func:`ude_design.target.cross.run_pil`.
    nu, ny : int
    board : str or Board
    precision : str, optional
        The library's real type (``"float"`` or ``"double"``).
    opt : str, optional
        Optimisation flag.
    work_dir : path-like, optional
        Build folder (a temporary one when None).
    extra_cflags : sequence of str, optional
        E.g. ``("-DWING_ROCK_HAND_DOUBLE",)``.

    Returns
    -------
    CallCounts

    Raises
    ------
    TargetToolchainMissing, TargetBuildError, TargetRunError
    """
    from .cross import build_pil_image, run_pil
    dtype = np.float32 if precision == "float" else np.float64
    with tempfile.TemporaryDirectory(prefix="ude_count_") as tmp:
        elf = build_pil_image(lib_dir, name, work_dir or tmp, opt=opt, board=board,
                              extra_cflags=extra_cflags)
        res = run_pil(elf, meas0, meas, ref, nu=nu, ny=ny, dtype=dtype, board=board)
    return instruction_counts(res, board)
