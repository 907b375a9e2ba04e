"""The C side of host verification, batched: one call per check.

Host verification (:mod:`ude_design.verify.host`) compares the library under test
with the reference controller. Its C side runs in the robustness campaign's batched
harness (:mod:`ude_design.sim.robustness.harness`): one translation unit holding the
library's own files (double or float, as written in its folder) included as source
and the plant printed by :mod:`ude_design.codegen.cemit`, compiled with ``-O3
-ffp-contract=off`` and cached by content in the per-user build cache
(:mod:`ude_design.cache`). One shared object serves both checks:

* :func:`step_outputs`, the step equivalence: ``output``, ``update`` and ``step`` of
  the library on every random sample in one call (``ude_step_batch``), on the loaded
  library's own state struct and in the order the per-sample calls took, so a state
  field that carries over from one call to the next (``u_last``, the fault counters)
  carries over as it did;
* :func:`loop_run`, the closed loop: the plant (true or nominal) integrated by
  classical RK4 with ``substeps`` steps and the control held, the library stepped
  every sample, the whole run in one call (``ude_batch`` with one sample, no noise,
  no delay); ``u``, ``y``, ``d_hat`` and the plant's state come back per step.
  The plant receives the controller's ``u`` of the same sample, or, with the design's
  ``computation_delay``, that of the sample before (the harness's ``delay`` of ``T``).

The plant reaches C as CasADi graphs of its expressions (numbers and operations,
no text of the plant file); the library's name is an identifier (``[a-z][a-z0-9_]*``).
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass

import numpy as np

from ..errors import VerificationError

__all__ = ["step_outputs", "loop_run", "LoopRun"]

#: Loaded harnesses of this process: key -> (design, sample plant, BatchHarness).
_HARNESSES: dict = {}
_KEEP = 8


@dataclass(frozen=True)
class _Files:
    """The files of a library folder, as
    :func:`~ude_design.sim.robustness.harness.build_harness` reads them."""

    source: str
    header: str
    manifest: dict


@dataclass(frozen=True)
class LoopRun:
    """One closed-loop run of the C: per sample ``k`` (rows), ``(N, m)`` arrays and the
    plant's state ``x`` at the sample ``(N, n)``; ``completed`` samples ran before a
    non-finite state ended it (rows after it are zeros)."""

    u: np.ndarray
    y: np.ndarray
    d_hat: np.ndarray
    x: np.ndarray
    completed: int


def _files(ctl) -> _Files:
    if ctl.directory is None:
        raise VerificationError(f"{ctl.name}: the controller was loaded without its library "
                                "folder; load it with ude_design.codegen.clib.load_controller")
    d = ctl.directory
    try:
        return _Files(source=(d / f"{ctl.name}.c").read_text(),
                      header=(d / f"{ctl.name}.h").read_text(), manifest=dict(ctl.manifest))
    except OSError as exc:
        raise VerificationError(f"{d}: cannot read the library's sources ({exc.strerror}); "
                                "verify a folder written by generate") from None


def _harness(design, ctl, which: str, start: str):
    """``(sample plant, BatchHarness)`` for ``ctl``'s library on ``design``'s plant ``which``."""
    from ..sim.robustness.harness import build_harness
    from ..sim.robustness.model import sample_plant
    from ..sim.robustness.runner import load_harness
    from ..cache import cache_dir
    files = _files(ctl)
    key = (id(design), which, start, files.source, files.header)
    hit = _HARNESSES.get(key)
    if hit is not None and hit[0] is design:
        return hit[1], hit[2]
    sp_plant = sample_plant(design, which, ())
    hb = build_harness(design, sp_plant, start=start, lib=files)
    h = load_harness(hb.sha256, hb.meta, path=str(hb.to_path(cache_dir())), so_bytes=hb.so_bytes)
    if ctypes.sizeof(ctl.state) != h.state_size:
        raise VerificationError(f"{ctl.name}: the loaded library's state struct has "
                                f"{ctypes.sizeof(ctl.state)} bytes, its sources' "
                                f"{h.state_size}; reload the library folder")
    while len(_HARNESSES) >= _KEEP:
        _HARNESSES.pop(next(iter(_HARNESSES)))
    _HARNESSES[key] = (design, sp_plant, h)
    return sp_plant, h


def step_outputs(design, ctl, X, M, R, UA, ok, *, start: str = "cold") -> tuple:
    """The C's answers on the step-equivalence samples, in one call.

    Parameters
    ----------
    design : Design
    ctl : Controller
        The loaded library; its state struct is the one the samples run on.
    X, M, R, UA : numpy.ndarray
        ``(nstate, N)``, ``(nmeas, N)``, ``(nref, N)``, ``(nu, N)`` in the library's
        precision: the samples, one per column.
    ok : numpy.ndarray
        ``(N,)`` bool, the samples to run.
    start : str
        ``[verify].start`` (the closed loop's harness is the same shared object).

    Returns
    -------
    tuple
        ``(u, d_hat, x_next)`` of ``output`` then ``update``, ``(u, d_hat, x_next)`` of
        ``step`` (each ``(entries, N)``, zeros where not run) and ``ok`` cleared where
        a call returned a non-zero code.
    """
    _, h = _harness(design, ctl, "true", start)
    out, ok = h.step_batch(ctypes.addressof(ctl.state), np.asarray(X).T, np.asarray(M).T,
                           np.asarray(R).T, np.asarray(UA).T, ok)
    nu, ny, ns = ctl.nu, ctl.ny, ctl.nstate
    cuts = np.cumsum([nu, ny, ns, nu, ny])
    parts = np.split(out, cuts, axis=1)
    return (*(p.T for p in parts), ok)


def loop_run(design, ctl, which: str, x0, r, N: int, substeps: int, start: str) -> LoopRun:
    """The closed loop of ``ctl`` on ``design``'s plant ``which`` in one C call.

    Parameters
    ----------
    design : Design
    ctl : Controller
    which : {"true", "nominal"}
    x0 : array_like
        The plant's initial state.
    r : array_like
        The reference (``nref`` entries), held.
    N, substeps : int
        Samples, and RK4 steps per sample.
    start : {"bumpless", "cold"}
        ``bumpless`` starts with ``init_bumpless`` at the operating input (a library
        without it, iol, with ``init``); the first measurement then sees the
        operating input, a cold start's sees 0.

    Raises
    ------
    VerificationError
        The library refuses the initial measurement.
    """
    from ..sim.robustness.runner import ScenarioArrays
    sp_plant, h = _harness(design, ctl, which, start)
    plant = design.plant
    m, n, ns = plant.m, plant.n, ctl.nstate
    bumpless = start == "bumpless" and bool(ctl.manifest.get("init_bumpless"))
    u0 = np.array([float(v) for v in plant.operating_input]) if bumpless else np.zeros(m)
    sa = ScenarioArrays(N=int(N), substeps=int(substeps), T=float(design.sample_time),
                        x0=np.asarray(x0, float), ref=np.tile(np.asarray(r, float), (int(N), 1)),
                        after=np.zeros(int(N), np.uint8), u0=u0, ref_scale=0.0)
    nm = h.meta["nmeas"]
    # the design's computation delay, in seconds, as the harness delays u
    delay = np.array([design.computation_delay * float(design.sample_time)])
    res = h.run(sa, sp_plant.default_p()[None, :], delay, np.zeros((1, nm)),
                np.zeros((1, nm)), np.zeros(1, np.int64), 0, trajectories=True, blowup=math.inf)
    if res["init_failed"][0]:
        raise VerificationError("the C library refused the initial measurement")
    traj = res["traj"][0]
    return LoopRun(u=traj[:, m:2 * m], y=traj[:, :m], d_hat=traj[:, 2 * m:3 * m],
                   x=traj[:, 3 * m + ns:3 * m + ns + n], completed=int(res["completed"][0]))
