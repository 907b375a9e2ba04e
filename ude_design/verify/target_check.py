"""The ``target`` stage: PIL replay, instructions, size and stack of a design on one or all boards.

:func:`check_board` builds the library in the board's precision (or the one
asked for), replays the host closed loop through it under QEMU and times every
call (:func:`ude_design.verify.pil.pil_verify`), and measures the flash, RAM and
stack of ``init`` + ``step`` beside the hand-written baseline's
(:func:`ude_design.verify.pil.sizes`). :func:`check_boards` does it for several
boards; :func:`boards_table` prints them as one table.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..codegen.export import PRECISIONS, generate_library, write_library
from ..errors import BuildError
from ..target.boards import board_names, get_board
from ..target.timing import percent
from .pil import PilVerification, pil_verify, sizes, timing_figures

__all__ = ["BoardCheck", "check_board", "check_boards", "boards_table", "resolve_boards"]


@dataclass(frozen=True)
class BoardCheck:
    """What ``ude-design target`` found on one board.

    Attributes
    ----------
    board, precision, opt : str
    pil : PilVerification
        The replay and its timing.
    size : SizeReport
        The library's ``init`` + ``step``.
    baseline : SizeReport or None
        The hand-written wing-rock controller, built the same way.
    float_adequate : bool or None
        For a float build: whether float is enough for the design
        (:func:`ude_design.verify.host.float_adequacy`, the closed loop in float
        against double); None for double. The PIL replay compares the board with the
        host's float library, which a design float is not enough for passes too.
    float_reason : str
        Why float is not enough (or was not judged), else empty.
    """

    board: str
    precision: str
    opt: str
    pil: PilVerification
    size: object
    baseline: object
    float_adequate: object = None
    float_reason: str = ""

    @property
    def passed(self) -> bool:
        """The PIL replay passed and, for float, float is enough for the design."""
        return bool(self.pil.passed) and self.float_adequate is not False

    def to_dict(self) -> dict:
        """The JSON object of one board (keys in docs/target.md).

        Returns
        -------
        dict
        """
        pil, mine, base = self.pil, self.size, self.baseline
        timing, _ = timing_figures(pil)
        return {
            "passed": self.passed, "pil_passed": pil.passed, "board": self.board,
            "precision": self.precision,
            "float_adequate": self.float_adequate, "float_reason": self.float_reason,
            "samples": pil.samples,
            "max_abs_u_diff": pil.max_abs_u_diff, "max_abs_dhat_diff": pil.max_abs_dhat_diff,
            "bound": pil.bound_u, "bound_dhat": pil.bound_dhat,
            "bound_relative": pil.bound,
            "failed": list(pil.failed) + (["float adequacy: " + self.float_reason]
                                          if self.float_adequate is False else []),
            "text_bytes": mine.text_bytes, "data_bytes": mine.data_bytes, "bss_bytes": mine.bss_bytes,
            "stack_bytes": mine.stack_bytes,
            # init_bumpless, apart from init + step (None: the library has none, iol)
            "init_bumpless_text_bytes": mine.bumpless_text_bytes,
            "init_bumpless_stack_bytes": mine.bumpless_stack_bytes,
            # the frames of the library's own functions; routines outside it (libm, the
            # soft-float helpers of libgcc) are named here and not counted
            "stack_complete": not mine.unresolved_calls,
            "stack_unresolved_calls": list(mine.unresolved_calls),
            "baseline_text_bytes": base.text_bytes if base else None,
            "text_ratio": (mine.text_bytes / base.text_bytes) if base else None,
            "opt": self.opt,
            **timing,
        }

    def text(self, name: str) -> str:
        """The report of one board, several lines.

        Parameters
        ----------
        name : str
            The library name.

        Returns
        -------
        str
        """
        pil, mine, base = self.pil, self.size, self.baseline
        b = get_board(self.board)
        lines = [f"{name} on {self.board} ({b.title}, {self.precision}, {self.opt}):",
                 f"  PIL replay: {pil.summary()}",
                 *([f"  FAIL: {self.float_reason}"] if self.float_adequate is False else []),
                 f"  size of init + step: .text {mine.text_bytes} B, .data {mine.data_bytes} B, "
                 f".bss {mine.bss_bytes} B, worst-case stack of step {mine.stack_bytes} B"
                 + (f" in the library's own frames, plus what {', '.join(mine.unresolved_calls)} "
                    "use (outside the library: not counted)" if mine.unresolved_calls else ""),
                 *([f"  init_bumpless apart: .text {mine.bumpless_text_bytes} B, worst-case stack "
                    f"{mine.bumpless_stack_bytes} B"] if mine.bumpless_text_bytes is not None else
                   ["  init_bumpless: none (no controller state)"])]
        if base and name == "wing_rock":   # the baseline is a wing-rock controller
            lines.append(f"  hand-written baseline .text {base.text_bytes} B (ratio "
                         f"{mine.text_bytes / base.text_bytes:.3f}, goal <= 1.15)")
        if pil.timing is not None:
            lines.append(f"  timing: {pil.timing.text()}")
        return "\n".join(lines)


def resolve_boards(board: str) -> tuple[str, ...]:
    """``"all"`` or one board name as the boards to check.

    Parameters
    ----------
    board : str

    Returns
    -------
    tuple of str

    Raises
    ------
    UnknownBoardError
        Not a registered board and not ``"all"``.
    """
    return board_names() if board == "all" else (get_board(board).name,)


def check_board(design, scenario, board, *, precision: str | None = None, out_dir=None,
                opt: str = "-Os", samples: int | None = None,
                clock_hz: float | None = None, float_check=None) -> BoardCheck:
    """PIL, timing, size and stack of ``design`` on one board.

    Parameters
    ----------
    design : Design
    scenario : Scenario
        The host closed loop that is replayed.
    board : str or Board
    precision : str, optional
        ``"float"`` or ``"double"``; the board's default when None.
    out_dir : path-like
        Where the library (``<precision>/``), the PIL build (``pil/``) and the size
        images (``size/``) are written.
    opt : str, optional
        Optimisation flag of every build (PIL and timing image, size images).
    samples : int, optional
        PIL samples.
    clock_hz : float, optional
        CPU clock of the CPU load; the board's default when None.
    float_check : (bool, str), optional
        :func:`~ude_design.verify.host.float_adequacy` of ``design`` already computed
        (one per design across boards); computed here for a float build when None.

    Returns
    -------
    BoardCheck

    Raises
    ------
    BuildError
        Unknown board or precision; a cross build or QEMU run failed.
    """
    b = get_board(board)
    precision = precision or b.precision
    if precision not in PRECISIONS:
        raise BuildError(f"--precision {precision!r} is not one of {', '.join(PRECISIONS)}")
    out = Path(out_dir)
    lib = out / precision
    write_library(generate_library(design, precision), lib, force=False)
    pil = pil_verify(design, scenario, lib_dir=lib, work_dir=out / "pil", samples=samples, board=b,
                     precision=precision, clock_hz=clock_hz, opt=opt)
    mine, base = sizes(design, float_lib_dir=lib, work_dir=out / "size", opt=opt, board=b,
                       precision=precision)
    ok, reason = (None, "")
    if precision == "float":
        from .host import float_adequacy
        ok, reason = float_check if float_check is not None else float_adequacy(design, scenario)
    return BoardCheck(board=b.name, precision=precision, opt=opt, pil=pil, size=mine, baseline=base,
                      float_adequate=ok, float_reason=reason)


def check_boards(design, scenario, boards, *, out_dir, **kw) -> list[BoardCheck]:
    """:func:`check_board` on several boards, each in ``out_dir/<board>/``.

    Parameters
    ----------
    design, scenario
        As for :func:`check_board`.
    boards : sequence of str
    out_dir : path-like
    **kw
        ``precision``, ``opt``, ``samples``, ``clock_hz``.

    Returns
    -------
    list of BoardCheck
    """
    from .host import float_adequacy
    precision = kw.get("precision")
    needs = any((precision or get_board(b).precision) == "float" for b in boards)
    fc = float_adequacy(design, scenario) if needs else None
    return [check_board(design, scenario, b, out_dir=Path(out_dir) / b, float_check=fc, **kw)
            for b in boards]


def boards_table(name: str, checks) -> str:
    """One table across boards: precision, .text, stack, instructions, cycles, CPU load, PIL.

    Parameters
    ----------
    name : str
        The library name.
    checks : sequence of BoardCheck

    Returns
    -------
    str
    """
    head = (f"{'board':<11} {'core':<11} {'precision':<9} {'.text B':>7} {'stack B':>7} "
            f"{'instr mean':>10} {'instr max':>9} {'cycles':>13} {'clock MHz':>9} {'CPU load':>8}  PIL")
    lines = [f"{name} on {len(checks)} boards:", head]
    for c in checks:
        t = c.pil.timing
        lines.append(
            f"{c.board:<11} {get_board(c.board).core:<11} {c.precision:<9} {c.size.text_bytes:>7} "
            f"{c.size.stack_bytes:>7} {t.step['mean']:>10.0f} {t.step['max']:>9} "
            f"{f'{t.cycles_low:.0f}-{t.cycles_high:.0f}':>13} {t.clock_hz / 1e6:>9g} "
            f"{percent(t.cpu_load_percent):>7}%  {'pass' if c.passed else 'FAIL'}")
    return "\n".join(lines)
