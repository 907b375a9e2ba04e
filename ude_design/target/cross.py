"""Cross-build, run and measure a C controller library on an emulated Cortex-M board.

The boards are QEMU machines registered in :mod:`ude_design.target.boards`
(``mps2-an386``, Cortex-M4F, by default).  The board support (startup code,
linker scripts, program templates) lives in ``codegen/target/`` and is
described in ``codegen/target/README.md``: a board's folder first, then
``common/``.

Three jobs:

* :func:`build_pil_image` links a library with the processor-in-the-loop (PIL)
  replay program, and :func:`run_pil` replays a measurement sequence through it
  under QEMU (``-icount``), returning the controls and estimates sample by
  sample and the SysTick ticks of every ``step``, ``output`` and ``update``
  call (:mod:`ude_design.target.timing` turns them into instructions).
* :func:`size_report` measures the flash and RAM cost of a library's ``init`` and
  ``step`` and the worst-case stack of ``step``.
* :func:`find_toolchain` / :func:`install_hint` tell whether the cross tools are
  there, and how to get them.

A library is a directory holding ``<name>.h`` and ``<name>.c`` with the API of
``docs/c-api.md``.  Only the standard library and numpy are used here.
"""
from __future__ import annotations

import dataclasses
import re
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from ..errors import BuildError
from ..resources import codegen_dir
from .boards import DEFAULT_BOARD, Board, get_board

__all__ = [
    "ARM_FLAGS",
    "ICOUNT_SHIFT",
    "STRICT_FLAGS",
    "SECTION_FLAGS",
    "BOARD",
    "PilResult",
    "SizeNumbers",
    "SizeReport",
    "TargetBuildError",
    "TargetRunError",
    "TargetToolchainMissing",
    "Toolchain",
    "build_pil_image",
    "find_toolchain",
    "install_hint",
    "run_pil",
    "size_report",
]

#: Code generation flags for the Cortex-M4F with its single-precision FPU (the default board).
ARM_FLAGS: tuple[str, ...] = get_board(DEFAULT_BOARD).cflags

#: QEMU ``-icount shift``: the virtual clock advances 2**ICOUNT_SHIFT ns per instruction.
ICOUNT_SHIFT = 10

#: The warning flags every generated library must pass (docs/c-api.md, "Build").
STRICT_FLAGS: tuple[str, ...] = (
    "-std=c99",
    "-Wall",
    "-Wextra",
    "-Werror",
    "-pedantic",
    "-Wdouble-promotion",
    "-Wconversion",
    "-Wshadow",
)

#: One section per function and object, so that ``--gc-sections`` drops what is unused.
SECTION_FLAGS: tuple[str, ...] = ("-ffunction-sections", "-fdata-sections")

#: The board used when none is named.
BOARD = DEFAULT_BOARD

_NAME_RE = re.compile(r"[a-z][a-z0-9_]*\Z")
_PIL_MAGIC_IN = 0x69454455  # "UDEi"
_PIL_MAGIC_OUT = 0x6F454455  # "UDEo"
_PIL_VERSION_IN = 1
_PIL_VERSION_OUT = 2
_PIL_EXIT_MEANING = {
    1: "generic failure",
    2: "cannot open pil_in.bin",
    3: "bad magic or version in pil_in.bin",
    4: "sizeof(real) of the library differs from the file's",
    5: "NMEAS/NREF/NU/NY of the library differ from the file's",
    6: "pil_in.bin is shorter than its header announces",
    7: "cannot open or write pil_out.bin",
    8: "init() rejected meas0",
    255: "CPU fault (default exception handler)",
}


# --------------------------------------------------------------------------- errors


class TargetToolchainMissing(BuildError):
    """arm-none-eabi-gcc, arm-none-eabi-size or qemu-system-arm is not on PATH."""


class TargetBuildError(BuildError):
    """A cross-compile or link failed.

    Parameters
    ----------
    cmd : sequence of str
        The command that failed.
    output : str
        What the tool printed (stderr, then stdout).
    """

    def __init__(self, cmd: Sequence[str], output: str):
        self.cmd = tuple(cmd)
        self.output = output
        super().__init__(f"{' '.join(self.cmd)}\n{output}")


class TargetRunError(BuildError):
    """The program under QEMU failed, timed out or wrote a malformed result."""


# --------------------------------------------------------------------------- data


@dataclasses.dataclass(frozen=True)
class Toolchain:
    """Paths of the cross tools.

    Attributes
    ----------
    gcc : pathlib.Path
        ``arm-none-eabi-gcc``.
    size : pathlib.Path
        ``arm-none-eabi-size``.
    qemu : pathlib.Path
        ``qemu-system-arm``.
    """

    gcc: Path
    size: Path
    qemu: Path


@dataclasses.dataclass(frozen=True, eq=False)
class PilResult:
    """What the target computed during a replay.

    Attributes
    ----------
    u : numpy.ndarray
        Controls, shape (N, NU), in the library's real type.
    d_hat : numpy.ndarray
        Estimates of the lumped uncertainty, shape (N, NY).
    rc : numpy.ndarray
        Return code of ``step`` per sample, shape (N,), int32.
    init_rc : int
        Return code of ``init``.
    faults : int
        The state's fault counter after the last sample.
    ticks : numpy.ndarray
        SysTick ticks of the ``step``, ``output`` and ``update`` call of every
        sample, shape (N, 3), int64 (``output`` and ``update`` on a copy of the
        state, before ``step``).
    calibration : numpy.ndarray
        Per calibration round, the ticks of the empty ``step``, ``output`` and
        ``update`` calls, of an empty measurement and of 64 nops, shape (R, 5).
    board : str
        The board it ran on.
    icount_shift : int
        QEMU's ``-icount shift``.
    """

    u: np.ndarray
    d_hat: np.ndarray
    rc: np.ndarray
    init_rc: int
    faults: int
    ticks: np.ndarray
    calibration: np.ndarray
    board: str = DEFAULT_BOARD
    icount_shift: int = ICOUNT_SHIFT


@dataclasses.dataclass(frozen=True)
class SizeNumbers:
    """One line of ``arm-none-eabi-size`` (Berkeley format) for one image.

    Attributes
    ----------
    text, data, bss : int
        Bytes of read-only (code, constants, vectors), initialised writable and
        zero-initialised sections.
    """

    text: int
    data: int
    bss: int

    @property
    def dec(self) -> int:
        """Total, as ``arm-none-eabi-size`` prints it."""
        return self.text + self.data + self.bss


@dataclasses.dataclass(frozen=True)
class SizeReport:
    """Flash, RAM and stack cost of a library's ``init`` + ``step`` on the target.

    Attributes
    ----------
    text_bytes, data_bytes, bss_bytes : int
        Image with the library minus image with the stand-in (``size_stub.c``).
        Flash cost is ``text_bytes + data_bytes`` (initial values of .data).
    stack_bytes : int
        Worst-case stack of ``<name>_step`` along the call chain seen in the
        library object (see :func:`size_report`).
    stack_chain : tuple of str
        The functions of that worst chain, ``<name>_step`` first.
    unresolved_calls : tuple of str
        Functions called along the way that are not in the library object
        (libm, libgcc helpers); their stack is not counted.
    image, stub : SizeNumbers
        Raw ``arm-none-eabi-size`` numbers of the two images.
    image_elf, stub_elf : pathlib.Path
        The two images.
    opt : str
        Optimisation flag used.
    bumpless_text_bytes, bumpless_stack_bytes : int or None
        ``<name>_init_bumpless`` apart from ``init`` + ``step`` (not in the numbers
        above): the size of its own ``.text`` section in the library object and its
        worst-case stack by the rule of ``step``; None when the library has none (``iol``).
    """

    text_bytes: int
    data_bytes: int
    bss_bytes: int
    stack_bytes: int
    stack_chain: tuple[str, ...]
    unresolved_calls: tuple[str, ...]
    image: SizeNumbers
    stub: SizeNumbers
    image_elf: Path
    stub_elf: Path
    opt: str
    bumpless_text_bytes: int | None = None
    bumpless_stack_bytes: int | None = None


# --------------------------------------------------------------------------- toolchain


def find_toolchain() -> Toolchain | None:
    """Locate the cross tools on PATH.

    Returns
    -------
    Toolchain or None
        None when any of ``arm-none-eabi-gcc``, ``arm-none-eabi-size`` or
        ``qemu-system-arm`` is missing.
    """
    paths = [shutil.which(t) for t in ("arm-none-eabi-gcc", "arm-none-eabi-size", "qemu-system-arm")]
    if any(p is None for p in paths):
        return None
    return Toolchain(*(Path(p) for p in paths))  # type: ignore[arg-type]


def install_hint() -> str:
    """The command that installs the cross tools on Debian/Ubuntu.

    Returns
    -------
    str
        An ``apt-get install`` command line.
    """
    return "sudo apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"


def _require_toolchain() -> Toolchain:
    tc = find_toolchain()
    if tc is None:
        raise TargetToolchainMissing(
            "arm-none-eabi-gcc, arm-none-eabi-size and qemu-system-arm are needed; "
            f"install them with: {install_hint()}"
        )
    return tc


# --------------------------------------------------------------------------- board files


def _codegen_dir():
    """The installed ``ude_design._codegen`` resources, or ``codegen/`` of the source tree."""
    return codegen_dir()


def _board_text(filename: str, board: Board) -> str:
    """Text of a board support file: ``codegen/target/<board.support>/<filename>``, else
    ``codegen/target/common/<filename>``."""
    root = _codegen_dir().joinpath("target")
    for folder in (board.support, "common"):
        node = root.joinpath(folder).joinpath(filename)
        if node.is_file():
            return node.read_text(encoding="utf-8")
    raise FileNotFoundError(f"board {board.name}: no {filename} in codegen/target/{board.support}/ "
                            "or codegen/target/common/")


def _check_name(name: str) -> None:
    if not _NAME_RE.match(name):
        raise ValueError(f"library name must match [a-z][a-z0-9_]*, got {name!r}")


def _render(template: str, name: str) -> str:
    """Substitute ``@NAME@`` and ``@UNAME@`` in a template."""
    return template.replace("@UNAME@", name.upper()).replace("@NAME@", name)


def _write_board_file(work_dir: Path, filename: str, name: str, board: Board) -> Path:
    """Copy (``.in``: render) one board file into ``work_dir``; return its path there."""
    text = _board_text(filename, board)
    if filename.endswith(".in"):
        text = _render(text, name)
        filename = f"{name}_{filename[:-3]}"
    dst = work_dir / filename
    dst.write_text(text, encoding="utf-8")
    return dst


# --------------------------------------------------------------------------- building


def _run_tool(cmd: Sequence[str], cwd: Path | None = None) -> str:
    """Run a build tool; return its stdout, raise :class:`TargetBuildError` on failure."""
    proc = subprocess.run(list(cmd), cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0 or proc.stderr.strip():
        raise TargetBuildError(cmd, (proc.stderr + proc.stdout).strip())
    return proc.stdout


def _cflags(opt: str, extra_cflags: Iterable[str], board: Board) -> list[str]:
    return [*board.cflags, *STRICT_FLAGS, opt, *SECTION_FLAGS, *extra_cflags]


def _compile(tc: Toolchain, src: Path, obj: Path, cflags: Sequence[str], includes: Sequence[Path]) -> Path:
    """Compile one C file to an object file."""
    incs = [f"-I{p}" for p in includes]
    _run_tool([str(tc.gcc), *cflags, *incs, "-c", str(src), "-o", str(obj)])
    return obj


def _link(tc: Toolchain, objs: Sequence[Path], elf: Path, cflags: Sequence[str],
          ldflags: Sequence[str]) -> Path:
    """Link objects into an ELF image with the board's linker script (next to ``elf``)."""
    script = elf.parent / "link.ld"
    _run_tool([str(tc.gcc), *cflags, *map(str, objs), "-T", str(script), "-nostartfiles",
               "-Wl,--gc-sections", *ldflags, "-o", str(elf)])
    return elf


def _library_source(lib_dir: Path, name: str) -> Path:
    _check_name(name)
    src = Path(lib_dir) / f"{name}.c"
    if not src.is_file() or not (Path(lib_dir) / f"{name}.h").is_file():
        raise FileNotFoundError(f"{lib_dir} must hold {name}.c and {name}.h")
    return src.resolve()


def build_pil_image(lib_dir, name: str, work_dir, *, opt: str = "-Os",
                    extra_cflags: Sequence[str] = (), board=DEFAULT_BOARD) -> Path:
    """Build the PIL replay image of a library for a board.

    Parameters
    ----------
    lib_dir : path-like
        Directory holding ``<name>.c`` and ``<name>.h``.
    name : str
        The library prefix (lower case).
    work_dir : path-like
        Where sources are rendered and objects and the ELF are written
        (created if needed).
    opt : str, optional
        Optimisation flag, ``-Os`` by default.
    extra_cflags : sequence of str, optional
        More compiler flags, e.g. ``("-D<NAME>_DOUBLE",)``.
    board : str or Board, optional
        A board of :mod:`ude_design.target.boards` (``mps2-an386`` by default).

    Returns
    -------
    pathlib.Path
        The ELF image ``<work_dir>/<name>_pil.elf``.

    Raises
    ------
    TargetToolchainMissing
        The cross tools are not installed.
    TargetBuildError
        A compile or link failed or printed a warning; carries the compiler's message.
    UnknownBoardError
        ``board`` is not registered.
    """
    b = get_board(board)
    tc = _require_toolchain()
    src = _library_source(Path(lib_dir), name)
    work = Path(work_dir).resolve()
    work.mkdir(parents=True, exist_ok=True)
    startup = _write_board_file(work, "startup.c", name, b)
    main = _write_board_file(work, "pil_main.c.in", name, b)
    _write_board_file(work, "link.ld", name, b)
    cflags = _cflags(opt, [*extra_cflags, "-DMPS2_SEMIHOSTING"], b)
    objs = [_compile(tc, s, work / f"{s.stem}.pil.o", cflags, [src.parent])
            for s in (src, startup, main)]
    return _link(tc, objs, work / f"{name}_pil.elf", cflags, ["--specs=rdimon.specs", "-lm"])


# --------------------------------------------------------------------------- PIL replay


def _pil_input_bytes(meas0: np.ndarray, meas: np.ndarray, ref: np.ndarray,
                     nu: int, ny: int, dtype: np.dtype) -> bytes:
    """Encode pil_in.bin (format in codegen/target/README.md)."""
    n, nmeas = meas.shape
    header = np.array([_PIL_MAGIC_IN, _PIL_VERSION_IN, dtype.itemsize, n, nmeas, ref.shape[1], nu, ny],
                      dtype="<u4")
    records = np.concatenate([meas, ref], axis=1).astype(dtype.newbyteorder("<"))
    return header.tobytes() + meas0.astype(dtype.newbyteorder("<")).tobytes() + records.tobytes()


def _pil_output(data: bytes, n: int, nu: int, ny: int, dtype: np.dtype, board: str,
                shift: int) -> PilResult:
    """Decode pil_out.bin (format in codegen/target/README.md)."""
    real = dtype.newbyteorder("<")
    rec = np.dtype([("u", real, (nu,)), ("d_hat", real, (ny,)), ("rc", "<i4"), ("ticks", "<u4", (3,))])
    header = np.frombuffer(data, dtype="<u4", count=8) if len(data) >= 32 else None
    expected = [_PIL_MAGIC_OUT, _PIL_VERSION_OUT, dtype.itemsize, n, nu, ny]
    if header is None or list(header[:6]) != expected:
        raise TargetRunError(f"pil_out.bin: bad header {None if header is None else header.tolist()}, "
                             f"expected it to start with {expected}")
    body_end = 32 + n * rec.itemsize
    rounds = (int(np.frombuffer(data, dtype="<u4", count=1, offset=body_end + 4)[0])
              if len(data) >= body_end + 8 else -1)
    if rounds < 1 or len(data) != body_end + 4 * (3 + 5 * rounds):
        raise TargetRunError(f"pil_out.bin: {len(data)} bytes, not {n} records and a trailer")
    records = np.frombuffer(data, dtype=rec, count=n, offset=32)
    trailer = np.frombuffer(data, dtype="<u4", count=3 + 5 * rounds, offset=body_end)
    if int(trailer[-1]) != _PIL_MAGIC_OUT:
        raise TargetRunError("pil_out.bin: bad trailer")
    return PilResult(u=records["u"].copy(), d_hat=records["d_hat"].copy(),
                     rc=records["rc"].astype(np.int32), init_rc=int(np.int32(header[6])),
                     faults=int(trailer[0]), ticks=records["ticks"].astype(np.int64),
                     calibration=trailer[2:2 + 5 * rounds].astype(np.int64).reshape(rounds, 5),
                     board=board, icount_shift=shift)


def _run_qemu(tc: Toolchain, elf: Path, cwd: Path, timeout: float, board: Board,
              shift: int) -> None:
    """Run an image under QEMU (``-icount shift``) with semihosting rooted in ``cwd``;
    raise on failure."""
    cmd = [str(tc.qemu), "-M", board.name, "-nographic", "-semihosting", "-icount", f"shift={shift}",
           "-kernel", str(elf)]
    try:
        proc = subprocess.run(cmd, cwd=cwd, stdin=subprocess.DEVNULL, capture_output=True,
                              text=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        raise TargetRunError(f"{elf.name}: no exit within {timeout} s under QEMU") from exc
    if proc.returncode != 0:
        meaning = _PIL_EXIT_MEANING.get(proc.returncode, "unknown")
        printed = (proc.stderr + proc.stdout).strip()
        raise TargetRunError(f"{elf.name} exited with {proc.returncode} ({meaning})"
                             + (f"\n{printed}" if printed else ""))


def _as_records(a, rows: int | None, what: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float64)
    arr = arr.reshape(-1, 1) if arr.ndim == 1 else arr
    if arr.ndim != 2 or (rows is not None and arr.shape[0] != rows):
        raise ValueError(f"{what}: expected shape (N, k), got {np.shape(a)}")
    return arr


def run_pil(elf, meas0, meas, ref, *, nu: int, ny: int, timeout: float = 60.0,
            dtype=np.float32, board=DEFAULT_BOARD, icount_shift: int = ICOUNT_SHIFT) -> PilResult:
    """Replay a measurement sequence through a PIL image under QEMU.

    The target calls ``init(meas0)`` and then ``step(meas[k], ref[k])`` for
    every k, exactly as a host closed-loop run did, so its outputs can be
    compared with the host's sample by sample. Before each ``step`` it also
    calls ``output`` and ``update`` on a copy of the state; every call is timed
    with SysTick under ``-icount`` (:mod:`ude_design.target.timing`).

    Parameters
    ----------
    elf : path-like
        Image from :func:`build_pil_image`.
    meas0 : array_like, shape (NMEAS,)
        Measurement given to ``init``.
    meas : array_like, shape (N, NMEAS)
        Measurement of each sample (1-D means NMEAS = 1).
    ref : array_like, shape (N, NREF)
        Reference of each sample (1-D means NREF = 1).
    nu, ny : int
        NU and NY of the library (checked by the target).
    timeout : float, optional
        Seconds QEMU may run.
    dtype : numpy dtype, optional
        The library's real type: float32 (default) or float64.
    board : str or Board, optional
        The board the image was built for.
    icount_shift : int, optional
        QEMU's ``-icount shift`` (2**shift ns of virtual time per instruction).

    Returns
    -------
    PilResult

    Raises
    ------
    TargetRunError
        The target exited non-zero (e.g. count mismatch), timed out, or wrote
        a malformed result.
    UnknownBoardError
        ``board`` is not registered.
    """
    b = get_board(board)
    tc = _require_toolchain()
    dt = np.dtype(dtype)
    m0 = np.asarray(meas0, dtype=np.float64).ravel()
    ms = _as_records(meas, None, "meas")
    rf = _as_records(ref, ms.shape[0], "ref")
    with tempfile.TemporaryDirectory(prefix="ude_pil_") as tmp:
        cwd = Path(tmp)
        (cwd / "pil_in.bin").write_bytes(_pil_input_bytes(m0, ms, rf, nu, ny, dt))
        _run_qemu(tc, Path(elf).resolve(), cwd, timeout, b, icount_shift)
        out = cwd / "pil_out.bin"
        if not out.is_file():
            raise TargetRunError("the target wrote no pil_out.bin")
        return _pil_output(out.read_bytes(), ms.shape[0], nu, ny, dt, b.name, icount_shift)


# --------------------------------------------------------------------------- size and stack


def _parse_size(stdout: str) -> SizeNumbers:
    """Parse the Berkeley-format output of ``arm-none-eabi-size`` for one file."""
    lines = [ln.split() for ln in stdout.strip().splitlines()]
    if len(lines) != 2 or lines[0][:3] != ["text", "data", "bss"]:
        raise TargetBuildError(["arm-none-eabi-size"], f"unexpected output:\n{stdout}")
    text, data, bss = (int(v) for v in lines[1][:3])
    return SizeNumbers(text=text, data=data, bss=bss)


def _image_size(tc: Toolchain, elf: Path) -> SizeNumbers:
    return _parse_size(_run_tool([str(tc.size), "-B", str(elf)]))


def _parse_stack_usage(su_text: str) -> dict[str, tuple[int, str]]:
    """Frames from a ``-fstack-usage`` file: function -> (bytes, qualifier)."""
    frames = {}
    for line in su_text.splitlines():
        fields = line.split("\t")
        if len(fields) == 3:
            frames[fields[0].rsplit(":", 1)[-1]] = (int(fields[1]), fields[2].strip())
    return frames


_CI_NODE = re.compile(r'node: \{ title: "([^"]*)" label: "([^"\\]*)')
_CI_EDGE = re.compile(r'edge: \{ sourcename: "([^"]*)" targetname: "([^"]*)"')


def _parse_call_graph(ci_text: str) -> dict[str, set[str]]:
    """Direct calls from a ``-fcallgraph-info`` file: caller -> callees (plain names)."""
    names = {title: label for title, label in _CI_NODE.findall(ci_text)}
    calls: dict[str, set[str]] = {}
    for src, dst in _CI_EDGE.findall(ci_text):
        calls.setdefault(names.get(src, src), set()).add(names.get(dst, dst))
    return calls


def _worst_stack(func: str, frames: dict[str, tuple[int, str]], calls: dict[str, set[str]],
                 _path: tuple[str, ...] = ()) -> tuple[int, tuple[str, ...], frozenset[str]]:
    """Worst-case stack from ``func`` down: (bytes, chain, calls outside the object)."""
    if func in _path:
        raise TargetBuildError(["stack analysis"], f"recursion: {' -> '.join((*_path, func))}")
    if "dynamic" in frames[func][1] and "bounded" not in frames[func][1]:
        raise TargetBuildError(["stack analysis"], f"{func}: unbounded dynamic stack")
    best = -1
    chain: tuple[str, ...] = ()
    unresolved: frozenset[str] = frozenset()
    for callee in sorted(calls.get(func, ())):
        if callee not in frames:
            unresolved |= {callee}
            continue
        size, sub_chain, sub_unres = _worst_stack(callee, frames, calls, (*_path, func))
        unresolved |= sub_unres
        if size > best:
            best, chain = size, sub_chain
    return frames[func][0] + max(best, 0), (func, *chain), unresolved


def _build_size_images(tc: Toolchain, src: Path, name: str, work: Path,
                       cflags: Sequence[str], board: Board) -> tuple[Path, Path, Path]:
    """Link the image with the library and the one with the stand-in; return both and the library object."""
    startup = _write_board_file(work, "startup.c", name, board)
    main = _write_board_file(work, "size_main.c.in", name, board)
    stub = _write_board_file(work, "size_stub.c.in", name, board)
    _write_board_file(work, "link.ld", name, board)
    inc = [src.parent]
    common = [_compile(tc, s, work / f"{s.stem}.size.o", cflags, inc) for s in (startup, main)]
    lib_obj = _compile(tc, src, work / f"{name}.size.o",
                       [*cflags, "-fstack-usage", "-fcallgraph-info=su"], inc)
    stub_obj = _compile(tc, stub, work / f"{stub.stem}.size.o", cflags, inc)
    ldflags = ["--specs=nosys.specs", "-lm"]
    image = _link(tc, [*common, lib_obj], work / f"{name}_size.elf", cflags, ldflags)
    stand_in = _link(tc, [*common, stub_obj], work / f"{name}_size_stub.elf", cflags, ldflags)
    return image, stand_in, lib_obj


def size_report(lib_dir: str | Path, name: str, work_dir: str | Path, *, opt: str = "-Os",
                board: str | Board = DEFAULT_BOARD,
                extra_cflags: Sequence[str] = ()) -> SizeReport:
    """Flash, RAM and stack cost of a library's ``init`` and ``step`` on a board.

    Two minimal images (no semihosting, no stdio) are linked with
    ``-ffunction-sections -fdata-sections -Wl,--gc-sections`` and the same
    flags: ``size_main.c`` calling ``init`` and ``step`` through volatile
    inputs, once with the library and once with ``size_stub.c`` (same
    signatures, no work).  ``text``, ``data`` and ``bss`` are the differences of
    their ``arm-none-eabi-size`` numbers.  Functions of the library that
    ``init`` and ``step`` do not reach are not counted; ``init_bumpless`` is
    reported apart (its own section's size and stack, ``SizeReport.bumpless_*``).

    Stack rule: the frame of ``<name>_step`` from the ``-fstack-usage`` file of
    the library object, plus the largest worst-case stack among the library
    functions it calls directly (edges from ``-fcallgraph-info``), applied
    recursively.  Calls to functions outside the object (libm, libgcc) are
    listed in ``unresolved_calls`` and add nothing; recursion or an unbounded
    dynamic frame is an error.

    Parameters
    ----------
    lib_dir : path-like
        Directory holding ``<name>.c`` and ``<name>.h``.
    name : str
        The library prefix.
    work_dir : path-like
        Where sources, objects, ``.su``/``.ci`` files and images go.
    opt : str, optional
        Optimisation flag, ``-Os`` by default.
    board : str or Board, optional
        A board of :mod:`ude_design.target.boards` (``mps2-an386`` by default).
    extra_cflags : sequence of str, optional
        More compiler flags.

    Returns
    -------
    SizeReport

    Raises
    ------
    TargetToolchainMissing, TargetBuildError, UnknownBoardError
    """
    b = get_board(board)
    tc = _require_toolchain()
    src = _library_source(Path(lib_dir), name)
    work = Path(work_dir).resolve()
    work.mkdir(parents=True, exist_ok=True)
    image_elf, stub_elf, lib_obj = _build_size_images(tc, src, name, work,
                                                      _cflags(opt, extra_cflags, b), b)
    image, stub = _image_size(tc, image_elf), _image_size(tc, stub_elf)
    frames = _parse_stack_usage(lib_obj.with_suffix(".su").read_text())
    calls = _parse_call_graph(lib_obj.with_suffix(".ci").read_text())
    stack, chain, unresolved = _worst_stack(f"{name}_step", frames, calls)
    bl_text = bl_stack = None
    if f"{name}_init_bumpless" in frames:
        sections = _run_tool([str(tc.size), "-A", str(lib_obj)])
        for line in sections.splitlines():
            fields = line.split()
            if len(fields) >= 2 and fields[0] == f".text.{name}_init_bumpless":
                bl_text = int(fields[1])
        bl_stack = _worst_stack(f"{name}_init_bumpless", frames, calls)[0]
    return SizeReport(
        text_bytes=image.text - stub.text, data_bytes=image.data - stub.data,
        bss_bytes=image.bss - stub.bss, stack_bytes=stack, stack_chain=chain,
        unresolved_calls=tuple(sorted(unresolved)), image=image, stub=stub,
        image_elf=image_elf, stub_elf=stub_elf, opt=opt, bumpless_text_bytes=bl_text,
        bumpless_stack_bytes=bl_stack)
