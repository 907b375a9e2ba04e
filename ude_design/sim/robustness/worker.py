"""Tasks that run in worker processes (local or on a Dask cluster).

:func:`simulate_chunk` needs only ``numpy`` and the compiled harness (found by
path, or written from the bytes that travel with the task on a remote worker);
:func:`design_chunk` makes a design of its own (a design-knob grid point) and
needs the whole package.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

__all__ = ["simulate_chunk", "design_chunk", "ignore_sigint", "worker_init", "WATCH_SECONDS"]

#: How often (s) a worker's watchdog looks whether its parent is still there.
WATCH_SECONDS = 0.5

_PR_SET_PDEATHSIG = 1


def ignore_sigint() -> None:
    """Pool initialiser: Ctrl-C is the parent's to handle (it keeps the finished chunks)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _parent_death_signal() -> None:
    """Linux: ask the kernel to SIGKILL this process when its parent dies."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError, TypeError):
        pass                        # the watchdog below still holds


def _watchdog(parent: int) -> None:
    import time
    while True:
        if os.getppid() != parent:
            os._exit(1)             # orphaned: the campaign is gone, so is its work
        time.sleep(WATCH_SECONDS)


def worker_init(parent: int) -> None:
    """Pool initialiser: ignore Ctrl-C (:func:`ignore_sigint`) and die with the parent.

    A worker whose campaign is killed (SIGTERM, SIGKILL) must not live on holding the
    command's output pipes open: on Linux the kernel sends it SIGKILL when the parent
    dies (``prctl(PR_SET_PDEATHSIG)``); everywhere a daemon thread exits the process
    once its parent process id is no longer ``parent`` (the parent died and it was
    re-parented), which also covers a parent that died before the ``prctl``.

    Parameters
    ----------
    parent : int
        The campaign's process id.
    """
    ignore_sigint()
    _parent_death_signal()
    if os.getppid() != parent:
        os._exit(1)
    threading.Thread(target=_watchdog, args=(parent,), daemon=True,
                     name="ude-design-parent-watchdog").start()


def simulate_chunk(payload: dict) -> dict:
    """Run the harness on one chunk; returns the raw per-sample outputs."""
    from .context import noise_seed
    from .runner import load_harness

    h = load_harness(payload["sha256"], payload["meta"], path=payload["path"],
                     so_bytes=payload["so_bytes"])
    raw = h.run(payload["scenario"], payload["P"], payload["delay"], payload["noise"],
                payload["qstep"], payload["indices"], noise_seed(payload["seed"]))
    raw.pop("final_state", None)
    return {"raw": raw}


def design_chunk(payload: dict) -> dict:
    """Make the design of one knob point, its harness, and evaluate its samples."""
    from .campaign import load_context

    ctx = load_context(payload["plant_text"], payload["source"], payload["samples"],
                       payload["seed"], knobs=payload["knobs"])
    idx = payload["indices"]
    values = payload["values"]
    lin = ctx.linear_verdicts(values, len(idx))
    raw = ctx.simulate(idx, values)
    raw.pop("final_state", None)
    return {"raw": raw, "lin": lin, "records": ctx.records(idx, values, lin, raw)}
