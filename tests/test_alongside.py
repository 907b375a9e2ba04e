"""ude_design.report.alongside: work drawn in a forked child while the pipeline goes on.

``run`` draws its design figures this way; what the child writes must be what the
caller would have written, and what goes wrong in the child must reach the caller as
the same error.
"""
from __future__ import annotations

import os
import signal
from pathlib import Path

import pytest

from ude_design.errors import DesignError
from ude_design.report import alongside
from ude_design.report.alongside import Alongside
from ude_design.report.design_figures import design_figures

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

forks = pytest.mark.skipif(not hasattr(os, "fork"), reason="no fork on this system")


@pytest.fixture(autouse=True)
def _as_if_single_threaded(request, monkeypatch):
    """An earlier test in this process may have left threads behind (a Dask cluster's):
    the tests of the forked child fork whatever they find; the test of the thread rule
    starts its own thread and sets the rule back."""
    if "threads" not in request.node.name:
        monkeypatch.setattr(alongside, "_other_threads", lambda: False)


def _pid_and(value):
    return os.getpid(), value


def _refuse(name):
    raise DesignError(f"[design].observer for {name!r} is refused")


def _die():
    os._exit(3)


def _wait_forever(path):
    path.write_text(str(os.getpid()))
    signal.pause()


@forks
def test_the_value_comes_from_another_process():
    pid, value = Alongside(_pid_and, [1.5, "x"]).result()
    assert value == [1.5, "x"] and pid != os.getpid()


def test_without_fork_the_caller_runs_it(monkeypatch):
    monkeypatch.setenv("UDE_DESIGN_ALONGSIDE", "0")
    pid, value = Alongside(_pid_and, 7).result()
    assert (pid, value) == (os.getpid(), 7)


def test_a_caller_with_other_threads_runs_it_itself():
    import threading
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    assert alongside._other_threads()
    try:
        pid, value = Alongside(_pid_and, 8).result()
    finally:
        stop.set()
        other.join()
    assert (pid, value) == (os.getpid(), 8)


@forks
def test_the_childs_error_is_raised_in_the_caller_with_its_type_and_message():
    with pytest.raises(DesignError, match=r"\[design\]\.observer for 'tank' is refused"):
        Alongside(_refuse, "tank").result()


@forks
def test_a_child_that_dies_is_an_error_naming_its_exit_code():
    with pytest.raises(RuntimeError, match="exit code 3"):
        Alongside(_die).result()


@forks
def test_leaving_the_block_early_stops_the_child(tmp_path):
    marker = tmp_path / "pid"
    with pytest.raises(KeyError):
        with Alongside(_wait_forever, marker) as job:
            while not marker.exists() or not marker.read_text():
                pass
            raise KeyError("the caller failed first")
    assert job._proc is None
    pid = int(marker.read_text())
    with pytest.raises(ProcessLookupError):      # terminated and reaped
        os.kill(pid, 0)


@forks
def test_design_figures_drawn_alongside_are_the_files_drawn_inline(builtin_design, tmp_path,
                                                                   monkeypatch):
    """The DC motor (relative degree 3, observer_iol_udem): byte-identical files."""
    _, d, st = builtin_design(EXAMPLES / "dc_motor.toml")
    child = Alongside(design_figures, d, st, tmp_path / "child").result()
    monkeypatch.setenv("UDE_DESIGN_ALONGSIDE", "0")
    inline = Alongside(design_figures, d, st, tmp_path / "inline").result()
    assert [p.name for p in child] == [p.name for p in inline] and len(child) >= 3
    for a, b in zip(child, inline):
        assert a.read_bytes() == b.read_bytes(), a.name
