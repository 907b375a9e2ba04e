"""Compile a generated library on the host and drive it from Python (ctypes).

>>> from ude_design.codegen.clib import load_controller
>>> ctl = load_controller("out/wing_rock")            # compiles if needed
>>> ctl.init([0.1])
0
>>> rc, u, d_hat = ctl.step([0.1], [0.0, 0.0, 0.0])
>>> ctl.init_bumpless([0.1], [0.0])                # as if u = 0 had been applied
0

Arrays are numpy arrays in the library's precision; every call returns the C
return code (bit flags, see the header).
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np

from ..errors import BuildError, SimulationError, require
from ..cache import cache_dir as cache_dir_of, cached_object

__all__ = ["STRICT_FLAGS", "FP_FLAGS", "compile_shared", "load_controller", "Controller"]

STRICT_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
                "-Wconversion", "-Wshadow"]
#: The float semantics of every build that is compared with another (host and
#: target): no fused multiply-add contraction. ``-std=c99`` implies it with gcc;
#: the flag keeps it so under any other -std.
FP_FLAGS = ("-ffp-contract=off",)


def _cc() -> str:
    for name in ("gcc", "cc"):
        path = shutil.which(name)
        if path:
            return path
    raise BuildError("no host C compiler (gcc) found; install gcc")


def compile_shared(directory: str | Path, *, opt: str = "-O2", extra: list | None = None,
                   cache_dir: str | Path | None = None) -> Path:
    """Build ``<name>.c`` of a library folder into a shared object (strict flags).

    The object is cached by the hash of the sources, flags and compiler, in
    ``cache_dir`` (default: the per-user cache of :func:`ude_design.cache.cache_dir`,
    whose objects are loaded only when their recorded hashes match).
    """
    d = Path(directory)
    manifest = json.loads((d / "manifest.json").read_text())
    name = manifest["name"]
    src = d / f"{name}.c"
    hdr = d / f"{name}.h"
    cc = _cc()
    flags = [*STRICT_FLAGS, *FP_FLAGS, opt, "-shared", "-fPIC"]
    key = hashlib.sha256(b"\0".join([src.read_bytes(), hdr.read_bytes(), cc.encode(),
                                      " ".join([*flags, *(extra or [])]).encode()])).hexdigest()
    cache = cache_dir_of(cache_dir)

    def build(tmp: Path) -> None:
        cmd = [cc, *flags, "-I", str(d), str(src), "-o", str(tmp), "-lm", *(extra or [])]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            first = (proc.stderr.strip().splitlines() or ["(no output)"])[0]
            raise BuildError(f"compiling {src} failed: {first}")

    return cached_object(cache, f"{name}_{key[:16]}.so", key, build)


class Controller:
    """A compiled library loaded with ctypes (see the module docstring).

    ``directory`` is the library folder it was compiled from (None when not known).
    """

    def __init__(self, so_path: str | Path, manifest: dict, directory: str | Path | None = None):
        self.directory = Path(directory) if directory is not None else None
        self.manifest = manifest
        self.name = manifest["name"]
        self.dtype = np.float32 if manifest["precision"] == "float" else np.float64
        creal = ctypes.c_float if self.dtype == np.float32 else ctypes.c_double
        self.ny, self.nu = manifest["ny"], manifest["nu"]
        self.nmeas, self.nref, self.nstate = manifest["nmeas"], manifest["nref"], manifest["nstate"]
        fields = []
        if self.nstate:
            fields.append(("x", creal * self.nstate))
        fields += [("u_last", creal * self.nu), ("d_hat_last", creal * self.ny)]
        if manifest["uses_meas_last"]:
            fields.append(("meas_last", creal * self.nmeas))
        if manifest["uses_ref_last"]:
            fields.append(("ref_last", creal * self.nref))
        fields += [("faults", ctypes.c_ulong), ("numeric_run", ctypes.c_ulong)]

        class State(ctypes.Structure):
            _fields_ = fields

        self._State = State
        self.state = State()
        self._lib = ctypes.CDLL(str(so_path))
        ptr = ctypes.POINTER(creal)
        self._ptr = ptr
        for fn, args in (("init", [ctypes.POINTER(State), ptr]),
                         ("output", [ctypes.POINTER(State), ptr, ptr, ptr, ptr]),
                         ("update", [ctypes.POINTER(State), ptr, ptr, ptr]),
                         ("step", [ctypes.POINTER(State), ptr, ptr, ptr, ptr])):
            f = getattr(self._lib, f"{self.name}_{fn}")
            f.argtypes = args
            f.restype = ctypes.c_int
            setattr(self, f"_{fn}", f)
        self._init_bumpless = None
        if manifest.get("init_bumpless"):
            f = getattr(self._lib, f"{self.name}_init_bumpless")
            f.argtypes = [ctypes.POINTER(State), ptr, ptr]
            f.restype = ctypes.c_int
            self._init_bumpless = f
        self._u = np.zeros(self.nu, self.dtype)
        self._d = np.zeros(self.ny, self.dtype)

    def _arr(self, values, n: int, what: str) -> np.ndarray:
        """``values`` as the C's real array of ``n`` entries, checked strictly: real
        numbers only (NaN and inf pass, as the C handles them; None, strings, booleans
        and complex numbers do not), one entry per slot (a number alone when ``n`` is 1)."""
        if isinstance(values, np.ndarray) and values.dtype == self.dtype and values.shape == (n,):
            return np.ascontiguousarray(values)
        if values is None or isinstance(values, (str, bytes, dict)):
            raise SimulationError(f"{self.name}: {what} must be {n} real number(s), got {values!r}")
        try:
            raw = np.asarray(values)
        except (TypeError, ValueError) as exc:
            raise SimulationError(f"{self.name}: {what} must be {n} real number(s), got "
                                  f"{values!r} ({exc})") from None
        if raw.dtype.kind not in "fiu":
            kinds = {"b": "booleans", "c": "complex numbers", "U": "strings", "S": "bytes"}
            why = kinds.get(raw.dtype.kind) or repr(next(
                (v for v in raw.ravel() if v is None or not isinstance(v, (int, float))), None))
            raise SimulationError(f"{self.name}: {what} must be {n} real number(s), got "
                                  f"{values!r} ({why} are not real numbers)"
                                  if raw.dtype.kind in kinds else
                                  f"{self.name}: {what} must be {n} real number(s), got "
                                  f"{values!r} ({why} is not a real number)")
        if raw.shape not in ((n,),) and not (n == 1 and raw.shape == ()):
            raise SimulationError(f"{self.name}: {what} needs shape ({n},), got shape "
                                  f"{raw.shape} ({raw.size} entries)")
        return np.ascontiguousarray(raw, dtype=self.dtype).reshape(-1)

    def _p(self, a: np.ndarray):
        return a.ctypes.data_as(self._ptr)

    def init(self, meas0) -> int:
        m = self._arr(meas0, self.nmeas, "meas0")
        return int(self._init(ctypes.byref(self.state), self._p(m)))

    def init_bumpless(self, meas0, u_applied) -> int:
        """Start as if the controller had run with ``u_applied`` held (the C's
        ``<name>_init_bumpless``, :mod:`ude_design.design.bumpless`); the return code
        has ``CLAMPED`` (32) when ``u_applied`` was outside the saturation limits.

        Raises
        ------
        SimulationError
            The library has no bumpless start (``iol``: no controller state).
        """
        if self._init_bumpless is None:
            raise SimulationError(f"{self.name}: the library has no init_bumpless ("
                                  f"{self.manifest.get('structure')} has no controller state to "
                                  "start bumplessly; use init)")
        m = self._arr(meas0, self.nmeas, "meas0")
        ua = self._arr(u_applied, self.nu, "u_applied")
        return int(self._init_bumpless(ctypes.byref(self.state), self._p(m), self._p(ua)))

    def output(self, meas, ref):
        m = self._arr(meas, self.nmeas, "meas")
        r = self._arr(ref, self.nref, "ref")
        u = np.zeros(self.nu, self.dtype)
        d = np.zeros(self.ny, self.dtype)
        rc = self._output(ctypes.byref(self.state), self._p(m), self._p(r), self._p(u), self._p(d))
        return int(rc), u, d

    def update(self, meas, ref, u_applied) -> int:
        m = self._arr(meas, self.nmeas, "meas")
        r = self._arr(ref, self.nref, "ref")
        ua = self._arr(u_applied, self.nu, "u_applied")
        return int(self._update(ctypes.byref(self.state), self._p(m), self._p(r), self._p(ua)))

    def step(self, meas, ref):
        m = self._arr(meas, self.nmeas, "meas")
        r = self._arr(ref, self.nref, "ref")
        u = np.zeros(self.nu, self.dtype)
        d = np.zeros(self.ny, self.dtype)
        rc = self._step(ctypes.byref(self.state), self._p(m), self._p(r), self._p(u), self._p(d))
        return int(rc), u, d

    @property
    def x(self) -> np.ndarray:
        return np.array(self.state.x[:], self.dtype) if self.nstate else np.zeros(0, self.dtype)

    def set_x(self, values) -> None:
        v = self._arr(values, self.nstate, "x")
        for i, val in enumerate(v):
            self.state.x[i] = float(val)

    @property
    def faults(self) -> int:
        return int(self.state.faults)

    @property
    def numeric_run(self) -> int:
        """Consecutive samples with non-finite computed values (the restart counter)."""
        return int(self.state.numeric_run)


def load_controller(directory: str | Path, **build) -> Controller:
    """Compile (cached) and load the library in ``directory``.

    Parameters
    ----------
    directory : str or pathlib.Path
        A folder written by :func:`~ude_design.codegen.export.write_library`
        (``manifest.json``, ``<name>.c``, ``<name>.h``).
    **build
        Passed to :func:`compile_shared` (``opt``, ``extra``, ``cache_dir``).

    Returns
    -------
    Controller
        The library loaded with ctypes.

    Raises
    ------
    BuildError
        When ``directory`` is not a library folder or the C does not compile with
        :data:`STRICT_FLAGS`.
    """
    require(directory, (str, Path), "directory", BuildError, "path of a library folder")
    d = Path(directory)
    try:
        manifest = json.loads((d / "manifest.json").read_text())
    except (OSError, ValueError) as exc:
        why = "not valid JSON" if isinstance(exc, ValueError) else (exc.strerror or "unreadable")
        raise BuildError(f"{d} is not a library folder written by generate (manifest.json: "
                         f"{why})") from None
    return Controller(compile_shared(d, **build), manifest, d)
