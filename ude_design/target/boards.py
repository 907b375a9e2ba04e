"""The emulated boards: one :class:`Board` entry per QEMU machine (a registry).

Each board names the QEMU machine, the core and its code generation flags,
the library precision it defaults to, the clock a real part with that core
typically runs at (for the CPU load, ``--clock-hz`` overrides it), the clock
QEMU gives SysTick, and the folder of ``codegen/target/`` with its linker
script. Files a board folder does not hold (startup code, the PIL, size and
stand-in programs) come from ``codegen/target/common/``.

Adding a board is one :func:`register` call below and its folder of data
files (``link.ld`` at least); see ``docs/target.md``, "Adding a board".

==============  ===========  ====================  =========  ==========  ========
board           core         FPU / float ABI       precision  clock (Hz)  support
==============  ===========  ====================  =========  ==========  ========
mps2-an386      Cortex-M4F   fpv4-sp-d16, hard     float      168e6       mps2
mps2-an500      Cortex-M7    fpv5-d16, hard        double     216e6       mps2
mps2-an385      Cortex-M3    none, soft float      float      72e6        mps2
microbit        Cortex-M0    none, soft float      float      16e6        microbit
==============  ===========  ====================  =========  ==========  ========

The default clocks are those of common parts with each core (STM32F4 at
168 MHz, STM32F7 at 216 MHz, STM32F1 at 72 MHz, the micro:bit's nRF51822 at
16 MHz).
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import BuildError

__all__ = ["Board", "UnknownBoardError", "BOARDS", "DEFAULT_BOARD", "register", "get_board",
           "board_names"]


class UnknownBoardError(BuildError, ValueError):
    """A board name that is not in the registry."""


@dataclass(frozen=True)
class Board:
    """One emulated board.

    Attributes
    ----------
    name : str
        The QEMU machine (``qemu-system-arm -M <name>``), also the ``--board`` value.
    core : str
        Key of the core's cycle table in :mod:`ude_design.target.cycles`.
    title : str
        Human-readable core and FPU, e.g. ``"Cortex-M4F, single-precision FPU"``.
    cflags : tuple of str
        Code generation flags (``-mcpu``, ``-mthumb``, float ABI and FPU).
    precision : str
        Library precision used when none is asked for: ``"float"`` or ``"double"``.
    clock_hz : float
        Default CPU clock for the CPU load estimate.
    sysclk_hz : float
        The processor clock QEMU models (SysTick counts it with CLKSOURCE = 1);
        with ``-icount shift=N`` one instruction is ``2**N * sysclk_hz / 1e9`` ticks.
    support : str
        Folder of ``codegen/target/`` with the board's data files.
    ram_bytes : int
        RAM of the board as its linker script gives it.
    """

    name: str
    core: str
    title: str
    cflags: tuple
    precision: str
    clock_hz: float
    sysclk_hz: float
    support: str
    ram_bytes: int

    def ticks_per_instruction(self, shift: int) -> float:
        """SysTick ticks per executed instruction under ``-icount shift=<shift>``.

        Parameters
        ----------
        shift : int
            QEMU's ``-icount shift``: the virtual clock advances ``2**shift`` ns per instruction.

        Returns
        -------
        float
        """
        return (2 ** shift) * self.sysclk_hz / 1e9


BOARDS: dict[str, Board] = {}

#: The board used when none is named.
DEFAULT_BOARD = "mps2-an386"


def register(board: Board) -> Board:
    """Add a board to the registry.

    Parameters
    ----------
    board : Board

    Returns
    -------
    Board
        The same board.

    Raises
    ------
    ValueError
        A board of that name is registered already, or its precision is neither
        float nor double.
    """
    if board.name in BOARDS:
        raise ValueError(f"board {board.name!r} is registered already")
    if board.precision not in ("float", "double"):
        raise ValueError(f"board {board.name!r}: precision must be float or double")
    BOARDS[board.name] = board
    return board


def board_names() -> tuple[str, ...]:
    """The registered boards, in registration order.

    Returns
    -------
    tuple of str
    """
    return tuple(BOARDS)


def get_board(name: str | Board) -> Board:
    """The board called ``name``.

    Parameters
    ----------
    name : str or Board
        A registered board name (a :class:`Board` is returned as it is).

    Returns
    -------
    Board

    Raises
    ------
    UnknownBoardError
        ``name`` is not registered; the message lists the valid names.
    """
    if isinstance(name, Board):
        return name
    try:
        return BOARDS[name]
    except (KeyError, TypeError):
        raise UnknownBoardError(f"--board {name!r} is not a known board; valid: "
                                f"{', '.join(BOARDS)}, all") from None


# QEMU's MPS2 boards all run their processor clock at 25 MHz; the micro:bit's at 16 MHz.
register(Board(
    name="mps2-an386", core="cortex-m4f", title="Cortex-M4F, single-precision FPU",
    cflags=("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"),
    precision="float", clock_hz=168e6, sysclk_hz=25e6, support="mps2", ram_bytes=4 << 20))
register(Board(
    name="mps2-an500", core="cortex-m7", title="Cortex-M7, double-precision FPU",
    cflags=("-mcpu=cortex-m7", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv5-d16"),
    precision="double", clock_hz=216e6, sysclk_hz=25e6, support="mps2", ram_bytes=4 << 20))
register(Board(
    name="mps2-an385", core="cortex-m3", title="Cortex-M3, no FPU (soft float)",
    cflags=("-mcpu=cortex-m3", "-mthumb", "-mfloat-abi=soft"),
    precision="float", clock_hz=72e6, sysclk_hz=25e6, support="mps2", ram_bytes=4 << 20))
register(Board(
    name="microbit", core="cortex-m0", title="Cortex-M0, no FPU (soft float), 16 KiB RAM",
    cflags=("-mcpu=cortex-m0", "-mthumb", "-mfloat-abi=soft"),
    precision="float", clock_hz=16e6, sysclk_hz=16e6, support="microbit", ram_bytes=16 << 10))
