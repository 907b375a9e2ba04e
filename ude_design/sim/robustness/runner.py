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
        lib.ude_step_width.restype = ctypes.c_long
        self.step_width = int(lib.ude_step_width())
        step = lib.ude_step_batch
        step.restype = ctypes.c_int
        step.argtypes = [ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                         ctypes.c_void_p, ctypes.c_void_p, ctypes.POINTER(ctypes.c_ubyte), dp]
        self._step = step
        self.real = np.float32 if meta.get("precision") == "float" else np.float64

    def step_batch(self, state_address: int, X, M, R, UA, ok) -> tuple[np.ndarray, np.ndarray]:
        """``output``, ``update`` and ``step`` on ``N`` samples in one call (step equivalence).

        Parameters
        ----------
        state_address : int
            Address of the library's state struct the samples run on, in turn (the
            caller's, of ``state_size`` bytes: it is left as the last call left it).
        X, M, R, UA : numpy.ndarray
            ``(N, nstate)``, ``(N, nmeas)``, ``(N, nref)``, ``(N, nu)``: the controller
            state, measurement, reference and applied input per sample, in the
            library's precision.
        ok : numpy.ndarray
            ``(N,)`` bool: the samples to run.

        Returns
        -------
        (out, ok)
            ``out``: ``(N, step_width)``, per sample ``[u, d_hat, x_next]`` of
            ``output`` and ``update`` then of ``step`` (zeros where not run);
            ``ok``: ``ok`` cleared where a call returned a non-zero code.
        """
        meta = self.meta
        N = len(ok)

        def arr(a, width):
            return np.ascontiguousarray(np.asarray(a, self.real).reshape(N, width))
        X = arr(X, meta["nstate"]) if meta["nstate"] else np.zeros((N, 1), self.real)
        M, R, UA = arr(M, meta["nmeas"]), arr(R, meta["nref"]), arr(UA, meta["m"])
        flags = np.ascontiguousarray(np.asarray(ok, np.uint8).reshape(N))
        out = np.zeros((N, self.step_width))
        self._step(N, state_address, X.ctypes.data, M.ctypes.data, R.ctypes.data, UA.ctypes.data,
                   flags.ctypes.data_as(ctypes.POINTER(ctypes.c_ubyte)),
                   out.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))
        return out, flags.astype(bool)

    def run(self, sc: ScenarioArrays, P, delay, noise, qstep, index, seed: int, *,
            trajectories: bool = False, blowup: float = BLOWUP) -> dict:
        """Simulate the samples given row by row; returns per-sample arrays (``out`` fields).

        ``P``: (B, np); ``delay``: (B,); ``noise``, ``qstep``: (B, nmeas); ``index``: (B,).
        ``blowup``: a state beyond it ends the sample (``inf``: only a non-finite one).
        With ``trajectories``, ``traj`` is ``(B, N, traj_width)``: per step ``[y, u,
        d_hat, s, x, meas]`` (``x`` the plant's state at the sample, ``s`` the controller's
        state after its step; zeros after the sample's end)."""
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
        self._fn(B, sc.N, sc.substeps, T, blowup, p(x0), p(ref),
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
