"""Drive a compiled batched harness (:mod:`.harness`) through ctypes.

This module imports only ``ctypes`` and ``numpy``, so that worker processes
(local or on a Dask cluster) that only simulate start fast.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["BatchHarness", "ScenarioArrays", "load_harness", "BLOWUP"]

BLOWUP = 1e6

_LOADED: dict = {}


@dataclass(frozen=True)
class ScenarioArrays:
    """What every sample of one design shares: the time grid, reference and metric window."""

    N: int
    substeps: int
    T: float
    x0: np.ndarray          # (n,)
    ref: np.ndarray         # (N, nref)
    after: np.ndarray       # (N,) uint8
    u0: np.ndarray          # (m,)
    ref_scale: float        # the reference's travel, max r - min r (the metrics' scale)
    ref_max: float = 0.0    # max |r| (the scale's floor, 1e-6 of it)


class BatchHarness:
    """A loaded harness shared object."""

    def __init__(self, path: str | Path, meta: dict):
        self.meta = meta
        self.path = str(path)
        lib = ctypes.CDLL(self.path)
        self._lib = lib
        dp = ctypes.POINTER(ctypes.c_double)
        lib.ude_batch_state_size.restype = ctypes.c_long
        lib.ude_batch_traj_width.restype = ctypes.c_long
        self.state_size = int(lib.ude_batch_state_size())
        self.traj_width = int(lib.ude_batch_traj_width())
        fn = lib.ude_batch
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_long, ctypes.c_long, ctypes.c_int, ctypes.c_double, ctypes.c_double,
                       dp, dp, ctypes.POINTER(ctypes.c_ubyte), dp, dp, dp, dp, dp,
                       ctypes.POINTER(ctypes.c_longlong), ctypes.c_ulonglong, ctypes.c_long,
                       dp, ctypes.c_void_p, dp, dp, dp, dp]
        self._fn = fn

    def run(self, sc: ScenarioArrays, P, delay, noise, qstep, index, seed: int, *,
            trajectories: bool = False) -> dict:
        """Simulate the samples given row by row; returns per-sample arrays (``out`` fields).

        ``P``: (B, np); ``delay``: (B,); ``noise``, ``qstep``: (B, nmeas); ``index``: (B,).
        """
        meta = self.meta
        m, n, nm = meta["m"], meta["n"], meta["nmeas"]
        npar = max(meta["np"], 1)
        ntt = max(meta["ntt"], 1)
        B = len(index)
        dp = ctypes.POINTER(ctypes.c_double)

        def arr(a, shape):
            a = np.ascontiguousarray(np.asarray(a, dtype=float).reshape(shape))
            return a
        P = arr(P if meta["np"] else np.zeros((B, 1)), (B, npar))
        delay = arr(delay, (B,))
        noise = arr(noise, (B, nm))
        qstep = arr(qstep, (B, nm))
        idx = np.ascontiguousarray(np.asarray(index, dtype=np.int64))
        T = float(sc.T)
        K = int(np.floor(np.max(delay) / T + 1e-9)) if B else 0
        L = K + 2
        ubuf = np.zeros((B, L, m))
        st = ctypes.create_string_buffer(max(self.state_size * B, 1))
        X = np.zeros((B, n))
        ttw = np.zeros((2 * sc.substeps + 1) * ntt)
        out = np.zeros((B, len(meta["out_fields"])))
        traj = np.zeros((B, sc.N, self.traj_width)) if trajectories else None

        def p(a):
            return a.ctypes.data_as(dp)
        x0 = np.ascontiguousarray(sc.x0, float)
        ref = np.ascontiguousarray(sc.ref, float)
        after = np.ascontiguousarray(sc.after, np.uint8)
        u0 = np.ascontiguousarray(sc.u0, float)
        self._fn(B, sc.N, sc.substeps, T, BLOWUP, p(x0), p(ref),
                 after.ctypes.data_as(ctypes.POINTER(ctypes.c_ubyte)), p(u0), p(P), p(delay),
                 p(noise), p(qstep), idx.ctypes.data_as(ctypes.POINTER(ctypes.c_longlong)),
                 ctypes.c_ulonglong(int(seed) & (2 ** 64 - 1)), L, p(ubuf),
                 ctypes.cast(st, ctypes.c_void_p), p(X), p(ttw), p(out),
                 p(traj) if traj is not None else None)
        res = {f: out[:, i].copy() for i, f in enumerate(meta["out_fields"])}
        res["final_state"] = X
        if traj is not None:
            res["traj"] = traj
        return res


def load_harness(sha256: str, meta: dict, *, path: str | None = None, so_bytes: bytes | None = None,
                 cache_dir: str | None = None) -> BatchHarness:
    """A :class:`BatchHarness` by content hash: from ``path`` when it holds the same bytes,
    else written from ``so_bytes`` into ``cache_dir`` (a remote worker); cached per process."""
    h = _LOADED.get(sha256)
    if h is not None:
        return h
    from ...cache import cache_dir as guarded_cache_dir, file_sha256, object_from_bytes
    use = None
    if path is not None and Path(path).is_file() and not Path(path).is_symlink():
        guarded_cache_dir(Path(path).parent)
        if file_sha256(path) == sha256:
            use = Path(path)
    if use is None:
        if so_bytes is None:
            raise FileNotFoundError(f"the simulation harness {sha256[:12]} is not on this machine")
        use = object_from_bytes(guarded_cache_dir(cache_dir), f"ude_batch_{sha256[:20]}.so",
                                so_bytes, sha256)
    h = BatchHarness(use, meta)
    _LOADED[sha256] = h
    return h
