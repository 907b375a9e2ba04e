"""Campaigns and writes under faults (issue 18, section 5).

* checkpoints: a chunk edited but left valid JSON, and checkpoint files of the wrong
  shape, are refused by ``--resume`` in one line naming the file;
* workers die with their campaign (SIGKILL, SIGTERM of the parent), and a worker count
  the machine cannot run is refused with the limit in the message;
* a ``tcp://`` scheduler address where another service listens (one that never
  answers, an HTTP server) is refused in one line, within the connect timeout;
* a full disk (ENOSPC, simulated by a failing write) is one line in ``robustness``,
  ``generate`` and ``run``, and leaves no temporary file; the campaign's finished
  chunks survive and ``--resume`` completes it;
* a campaign on a folder another campaign holds is refused in one line.
"""
from __future__ import annotations

import errno
import http.server
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import pytest

import robustness_plants as rp
from ude_design.cli import main
from ude_design.sim.robustness import campaign as campaign_mod
from ude_design.sim.robustness.campaign import run_campaign

#: campaigns end to end, killed and resumed: the full suite runs them, `-m "not slow"` does not
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}

MC = """
[robustness]
seed = 3
samples = 40
[robustness.parameters]
b = { min = 0.5, max = 4.0 }
[robustness.effects]
noise = 0.0002
"""


def _one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    # the plain progress lines a campaign writes off a terminal come before the error
    lines = [ln for ln in captured.err.strip().splitlines()
             if not ln.startswith(("samples ", "scan "))]
    assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
    assert "Traceback" not in captured.err
    return lines[0]


@pytest.fixture(scope="module")
def mc_file(tmp_path_factory):
    return rp.write(tmp_path_factory.mktemp("mc"), rp.DOUBLE_INTEGRATOR, MC)


@pytest.fixture(scope="module")
def finished(mc_file, tmp_path_factory):
    """A finished campaign (40 samples in 5 chunks of 8) and its records."""
    warnings.simplefilter("ignore")
    out = tmp_path_factory.mktemp("done") / "o"
    res = run_campaign(str(mc_file), out, workers=1)
    return out, res.samples


def _unfinished_copy(finished, tmp_path) -> Path:
    """A copy of the finished campaign, marked unfinished, so that --resume reads its chunks."""
    src, _ = finished
    out = tmp_path / "o"
    shutil.copytree(src, out)
    meta = out / "checkpoint" / "campaign.json"
    body = json.loads(meta.read_text())
    body["complete"] = False
    meta.write_text(json.dumps(body))
    return out


def _samples(out):
    return json.loads((Path(out) / "robustness.json").read_text())["samples"]


# ------------------------------------------------------------------ checkpoints
def test_an_edited_chunk_that_is_still_valid_json_is_refused(mc_file, finished, tmp_path, capsys):
    out = _unfinished_copy(finished, tmp_path)
    chunk = out / "checkpoint" / "chunk-00002.json"
    body = json.loads(chunk.read_text())
    body["records"][3]["sim_verdict"] = ("unstable" if body["records"][3]["sim_verdict"] != "unstable"
                                         else "converged")
    chunk.write_text(json.dumps(body))
    before = {p.name: p.read_bytes() for p in (out / "checkpoint").iterdir()}
    assert main(["robustness", str(mc_file), "-o", str(out), "--resume", "--workers", "1"]) == 2
    line = _one_error_line(capsys)
    assert str(chunk) in line and "does not match" in line and "hash" in line
    # nothing was removed or rewritten
    assert {p.name: p.read_bytes() for p in (out / "checkpoint").iterdir()} == before


def test_a_chunk_moved_to_another_name_is_refused(mc_file, finished, tmp_path, capsys):
    out = _unfinished_copy(finished, tmp_path)
    cdir = out / "checkpoint"
    (cdir / "chunk-00001.json").write_bytes((cdir / "chunk-00000.json").read_bytes())
    assert main(["robustness", str(mc_file), "-o", str(out), "--resume", "--workers", "1"]) == 2
    line = _one_error_line(capsys)
    assert str(cdir / "chunk-00001.json") in line


CHUNK_SHAPES = {
    "a list": "[]",
    "null": "null",
    "a number": "3",
    "not JSON": "{\"chunk\": 1, ",
    "no records": None,                      # the chunk's own body without 'records'
    "no hash": None,                         # ... without 'sha256'
    "records not a list": None,
}


@pytest.mark.parametrize("shape", sorted(CHUNK_SHAPES))
def test_a_chunk_of_the_wrong_shape_is_refused_in_one_line(mc_file, finished, tmp_path, capsys, shape):
    out = _unfinished_copy(finished, tmp_path)
    chunk = out / "checkpoint" / "chunk-00004.json"
    text = CHUNK_SHAPES[shape]
    if text is None:
        body = json.loads(chunk.read_text())
        if shape == "no records":
            del body["records"]
        elif shape == "no hash":
            body.pop("sha256", None)
        else:
            body["records"] = {"0": body["records"][0]}
        text = json.dumps(body)
    chunk.write_text(text)
    assert main(["robustness", str(mc_file), "-o", str(out), "--resume", "--workers", "1"]) == 2
    line = _one_error_line(capsys)
    assert str(chunk) in line


@pytest.mark.parametrize("text", ["[]", "null", "{}", "{\"settings_hash\": \"x\", \"chunks\": 8}",
                                  "\"campaign\"", "{"])
@pytest.mark.parametrize("resume", [True, False])
def test_a_campaign_file_of_the_wrong_shape_is_refused_in_one_line(mc_file, finished, tmp_path,
                                                                    capsys, text, resume):
    out = _unfinished_copy(finished, tmp_path)
    meta = out / "checkpoint" / "campaign.json"
    meta.write_text(text)
    before = sorted(p.name for p in (out / "checkpoint").iterdir())
    args = ["robustness", str(mc_file), "-o", str(out), "--workers", "1"]
    assert main(args + (["--resume"] if resume else [])) == 2
    line = _one_error_line(capsys)
    assert str(meta) in line
    assert sorted(p.name for p in (out / "checkpoint").iterdir()) == before
    assert meta.read_text() == text


def test_untouched_chunks_resume_to_the_same_records(mc_file, finished, tmp_path):
    """The hash check passes the chunks as written: a resume with some removed ends with the
    records of the uninterrupted run."""
    out = _unfinished_copy(finished, tmp_path)
    for name in ("chunk-00001.json", "chunk-00003.json"):
        (out / "checkpoint" / name).unlink()
    assert main(["robustness", str(mc_file), "-o", str(out), "--resume", "--workers", "1",
                 "--json"]) == 0
    assert _samples(out) == finished[1]


# ------------------------------------------------------------------ workers
def _children(pid: int) -> set:
    kids = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            kids |= {int(p) for p in (task / "children").read_text().split()}
        except OSError:
            pass
    return kids


def _alive(pid: int) -> bool:
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return text.rsplit(")", 1)[1].split()[0] != "Z"      # a zombie is dead


@pytest.fixture(scope="module")
def long_campaign(tmp_path_factory):
    d = tmp_path_factory.mktemp("long")
    table = MC.replace("samples = 40", "samples = 3000")
    return rp.write(d, rp.DOUBLE_INTEGRATOR.replace("duration = 2.0", "duration = 20.0"), table)


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs /proc")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_workers_die_with_their_campaign(long_campaign, tmp_path, sig):
    cmd = [sys.executable, "-m", "ude_design.cli", "robustness", str(long_campaign), "-o",
           str(tmp_path / "o"), "--workers", "2"]
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            stdin=subprocess.DEVNULL)
    kids: set = set()
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and len(kids) < 2 and proc.poll() is None:
            kids = _children(proc.pid)
            time.sleep(0.05)
        assert len(kids) >= 2, "the worker processes did not start"
        os.kill(proc.pid, sig)                   # the campaign, by its id
        # the caller capturing the output is not left waiting: the pipes close
        proc.communicate(timeout=60)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.05)
        assert not any(_alive(k) for k in kids), "a worker outlived its campaign"
    finally:
        for k in kids:
            if _alive(k):
                os.kill(k, signal.SIGKILL)
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)


def _limit_by_hand() -> int:
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    limit = 4 * cpus
    try:
        import resource
        soft, _ = resource.getrlimit(resource.RLIMIT_NPROC)
        if soft != resource.RLIM_INFINITY and 0 < soft // 2 < limit:
            limit = soft // 2
    except ImportError:
        pass
    return limit


@pytest.mark.parametrize("count", ["100000", None])
def test_a_worker_count_the_machine_cannot_run_is_refused(mc_file, tmp_path, capsys, count):
    limit = _limit_by_hand()
    count = count or str(limit + 1)
    out = tmp_path / "o"
    assert main(["robustness", str(mc_file), "-o", str(out), "--workers", count]) == 2
    line = _one_error_line(capsys)
    assert f"--workers {count}" in line and f"at most {limit}" in line
    assert not out.exists()


def test_the_worker_limit_is_accepted(mc_file, tmp_path, monkeypatch):
    """The limit itself runs (with the pool replaced: only the check is under test)."""
    limit = _limit_by_hand()
    started = []

    class Pool(campaign_mod._Inline):
        def __init__(self, workers):
            super().__init__()
            started.append(workers)

    monkeypatch.setattr(campaign_mod, "_Pool", Pool)
    warnings.simplefilter("ignore")
    run_campaign(str(mc_file), tmp_path / "o", workers=limit)
    assert started == ([limit] if limit > 1 else [])


# ------------------------------------------------------------------ schedulers
class _Silent:
    """A listener on 127.0.0.1 that accepts connections and never answers."""

    def __enter__(self):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.sock.settimeout(0.2)
        self.conns = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._accept, daemon=True)
        self.thread.start()
        return f"tcp://127.0.0.1:{self.sock.getsockname()[1]}"

    def _accept(self):
        while not self.stop.is_set():
            try:
                c, _ = self.sock.accept()
                self.conns.append(c)
            except OSError:
                continue

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(timeout=5)
        for c in self.conns:
            c.close()
        self.sock.close()


class _QuietHandler(http.server.BaseHTTPRequestHandler):
    def log_message(self, *args):
        pass


class _Http:
    """An HTTP server on 127.0.0.1 (a service that answers, but not as Dask)."""

    def __enter__(self):
        self.server = http.server.HTTPServer(("127.0.0.1", 0), _QuietHandler)
        self.server.timeout = 0.2
        self.thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.1},
                                       daemon=True)
        self.thread.start()
        return f"tcp://127.0.0.1:{self.server.server_address[1]}"

    def __exit__(self, *exc):
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(timeout=5)


@pytest.mark.parametrize("service", [_Silent, _Http], ids=["silent listener", "http server"])
def test_a_scheduler_address_of_another_service_is_one_line(mc_file, tmp_path, capsys, monkeypatch,
                                                             service):
    pytest.importorskip("distributed")
    monkeypatch.setattr(campaign_mod, "CONNECT_TIMEOUT", 1.0)
    out = tmp_path / "o"
    result = {}
    with service() as addr:
        def go():
            result["rc"] = main(["robustness", str(mc_file), "-o", str(out), "--scheduler", addr])
        t = threading.Thread(target=go, daemon=True)
        t.start()
        t.join(timeout=120)                      # the old code waited for ever here
        assert not t.is_alive(), "the scheduler address hangs"
    assert result["rc"] == 2
    line = _one_error_line(capsys)
    assert addr in line and "cannot connect" in line and "scheduler" in line
    assert not out.exists()


# ------------------------------------------------------------------ full disks
def _failing_write(monkeypatch, match, *, after: int = 0, partial: bool = True):
    """Path.write_text / write_bytes raise ENOSPC for files whose name contains ``match``,
    from the ``after``-th such write on, leaving a partial file behind as a full disk does."""
    calls = {"n": 0}
    real_text, real_bytes = Path.write_text, Path.write_bytes

    def check(path, data, real):
        if match in path.name:
            calls["n"] += 1
            if calls["n"] > after:
                if partial:
                    real(path, data[: max(1, len(data) // 3)])
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        return real(path, data)

    monkeypatch.setattr(Path, "write_text", lambda self, data, *a, **k: check(
        self, data, lambda p, d: real_text(p, d, *a, **k)))
    monkeypatch.setattr(Path, "write_bytes", lambda self, data: check(self, data, real_bytes))
    return calls


def _temporaries(root: Path) -> list:
    return [p for p in root.rglob("*") if p.name.endswith(".tmp")]


def test_a_full_disk_stops_a_campaign_in_one_line_and_resume_completes_it(mc_file, finished,
                                                                          tmp_path, capsys,
                                                                          monkeypatch):
    out = tmp_path / "o"
    with monkeypatch.context() as m:
        _failing_write(m, ".chunk-", after=3)
        assert main(["robustness", str(mc_file), "-o", str(out), "--workers", "1"]) == 2
    line = _one_error_line(capsys)
    assert "No space left on device" in line and "chunk-00003.json" in line and "--resume" in line
    assert _temporaries(out) == []               # no .chunk-*.tmp left behind
    kept = sorted(p.name for p in (out / "checkpoint").glob("chunk-*.json"))
    assert kept == [f"chunk-{i:05d}.json" for i in range(3)]
    assert main(["robustness", str(mc_file), "-o", str(out), "--workers", "1", "--resume",
                 "--json"]) == 0
    assert _samples(out) == finished[1]


@pytest.mark.parametrize("match", [".robustness.json", ".report.md", "_robustness_montecarlo.png"])
def test_a_full_disk_at_the_end_of_a_campaign_is_one_line(mc_file, tmp_path, capsys, monkeypatch,
                                                          match):
    out = tmp_path / "o"
    if match.endswith(".png"):
        # the figure is drawn into memory and its palette PNG written by PIL: the file
        # write is PIL's save (a truncated file, then a full disk)
        import PIL.Image
        real = PIL.Image.Image.save
        hit = []

        def save(self, fp, *a, **k):
            if match in str(fp):
                hit.append(str(fp))
                Path(fp).write_bytes(b"\x89PNG")
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(fp))
            return real(self, fp, *a, **k)
        monkeypatch.setattr(PIL.Image.Image, "save", save)
    else:
        _failing_write(monkeypatch, match)
    assert main(["robustness", str(mc_file), "-o", str(out), "--workers", "1"]) == 2
    line = _one_error_line(capsys)
    assert "No space left on device" in line
    assert _temporaries(out) == []
    if match.endswith(".png"):
        assert hit                               # the fault was the figure's own write


def test_a_full_disk_in_generate_is_one_line(tmp_path, capsys, monkeypatch):
    out = tmp_path / "lib"
    _failing_write(monkeypatch, ".c")
    assert main(["generate", "wing-rock", "-o", str(out)]) == 2
    line = _one_error_line(capsys)
    assert "No space left on device" in line and str(out) in line
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_a_full_disk_in_run_is_one_line(tmp_path, capsys, monkeypatch):
    out = tmp_path / "r"
    _failing_write(monkeypatch, "design.json")
    assert main(["run", "wing-rock", "-o", str(out), "--no-target", "--duration", "0.5"]) == 2
    line = _one_error_line(capsys)
    assert "No space left on device" in line and str(out) in line
    assert not out.exists() and list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ one campaign per folder
def test_a_second_campaign_on_the_same_folder_is_refused(mc_file, finished, tmp_path, capsys):
    """While a campaign holds the folder (its lock taken here, as a running campaign holds
    it), a second one is refused in one line and changes nothing."""
    import fcntl
    out = tmp_path / "o"
    shutil.copytree(finished[0], out)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    fd = os.open(out, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert main(["robustness", str(mc_file), "-o", str(out), "--workers", "1"]) == 2
        line = _one_error_line(capsys)
        assert str(out) in line and "another campaign" in line
    finally:
        os.close(fd)
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    # once it is free, the campaign runs (and leaves no lock file behind)
    assert main(["robustness", str(mc_file), "-o", str(out), "--workers", "1", "--json"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [".ude-design-files.json", "checkpoint",
                                                     "dint_robustness_montecarlo.png",
                                                     "dint_robustness_worst.png", "report.md",
                                                     "robustness.json"]


def test_two_campaigns_started_together_one_runs_one_is_refused(mc_file, tmp_path):
    """Two processes at the same instant on one new -o: each ends with exit 0 or with one
    line (the folder is in use), never a traceback; the folder ends with one campaign."""
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "ude_design.cli", "robustness", str(mc_file), "-o", str(out),
           "--workers", "1", "--json"]
    procs = [subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              stdin=subprocess.DEVNULL, text=True) for _ in range(2)]
    results = [p.communicate(timeout=300) + (p.returncode,) for p in procs]
    for _, err, rc in results:
        assert "Traceback" not in err and "FileExistsError" not in err, err
        if rc != 0:
            lines = err.strip().splitlines()
            assert rc == 2 and len(lines) == 1 and lines[0].startswith("error: "), err
    assert any(rc == 0 for _, _, rc in results)
    doc = json.loads((out / "robustness.json").read_text())
    assert len(doc["samples"]) == 40


def test_the_scheduler_probe_works_inside_a_running_event_loop():
    """As in a notebook, where an event loop already runs: still one SimulationError."""
    pytest.importorskip("distributed")
    import asyncio

    from ude_design.errors import SimulationError

    async def inside(addr):
        campaign_mod._probe_scheduler(addr, 0.5)

    with _Silent() as addr:
        with pytest.raises(SimulationError, match="cannot connect"):
            asyncio.run(inside(addr))


def test_a_full_disk_anywhere_below_a_verb_is_one_line(mc_file, tmp_path, capsys, monkeypatch):
    """The build cache, say: an ENOSPC the verb does not catch itself is still one line."""
    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "cache" / "x.so"))

    monkeypatch.setattr(campaign_mod, "prepare_campaign", full)
    assert main(["robustness", str(mc_file), "-o", str(tmp_path / "o"), "--workers", "1"]) == 2
    line = _one_error_line(capsys)
    assert "No space left on device" in line and str(tmp_path / "cache" / "x.so") in line
