"""Work drawn alongside the pipeline: a function run in a forked child process.

``run`` draws the design figures (pole maps, the loop at each input), which need only
the design and its stability analysis, while the C is generated and verified on the
host and on the emulated board: on two cores the figures then cost about nothing of the
command's wall time. The child is a fork, so it shares the design without pickling it;
what it returns (the files' paths) and any exception come back through a pipe, and
:meth:`Alongside.result` re-raises that exception in the caller. Where ``fork`` is not
a start method (Windows), where the caller runs other threads (a fork copies only the
calling thread, and a lock another thread held stays held in the child: a notebook, a
web server or a Dask worker calling :func:`ude_design.run.run_main`), or where
``UDE_DESIGN_ALONGSIDE=0`` is set, the function runs in the caller, at
:meth:`Alongside.result`: the same files, only later.

The files the child writes are byte-identical to those the caller would write
(tests/test_alongside.py).
"""

from __future__ import annotations

import multiprocessing
import os
import pickle
import threading
from typing import Any, Callable

__all__ = ["Alongside"]


def _other_threads() -> bool:
    """Whether threads other than the caller's run in this process."""
    return threading.active_count() > 1


def _child(conn, fn, args, kwargs) -> None:
    try:
        payload = ("ok", fn(*args, **kwargs))
    except BaseException as exc:      # noqa: BLE001 - sent to the caller, re-raised there
        payload = ("err", exc)
    try:
        conn.send_bytes(pickle.dumps(payload))
    except Exception as exc:          # an exception that does not pickle: its text
        conn.send_bytes(pickle.dumps(("err", RuntimeError(f"{type(exc).__name__}: {exc}"))))
    conn.close()


class Alongside:
    """``Alongside(fn, *args, **kwargs)`` starts ``fn`` in a forked child; ``result()``
    waits for it and returns its value (or raises its exception); ``cancel()`` stops it.
    Use it as a context manager to cancel the child when the caller fails first."""

    def __init__(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
        self._call = (fn, args, kwargs)
        self._proc = None
        self._conn = None
        if os.environ.get("UDE_DESIGN_ALONGSIDE", "1") != "0" and \
                not _other_threads() and \
                "fork" in multiprocessing.get_all_start_methods():
            ctx = multiprocessing.get_context("fork")
            recv, send = ctx.Pipe(duplex=False)
            self._proc = ctx.Process(target=_child, args=(send, fn, args, kwargs), daemon=True)
            self._proc.start()
            send.close()
            self._conn = recv

    def result(self) -> Any:
        if self._proc is None:
            fn, args, kwargs = self._call
            return fn(*args, **kwargs)
        try:
            data = self._conn.recv_bytes()
        except EOFError:
            data = None
        finally:
            self._conn.close()
            self._proc.join()
        code, self._proc = self._proc.exitcode, None
        if data is None:
            raise RuntimeError(f"the child process ended without an answer (exit code {code})")
        kind, value = pickle.loads(data)
        if kind == "err":
            raise value
        return value

    def cancel(self) -> None:
        if self._proc is not None:
            self._proc.terminate()
            self._proc.join()
            self._conn.close()
            self._proc = None

    def __enter__(self) -> "Alongside":
        return self

    def __exit__(self, *exc) -> None:
        self.cancel()
