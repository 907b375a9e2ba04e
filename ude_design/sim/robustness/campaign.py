"""Run a robustness campaign: chunks of samples, in parallel, with checkpoints.

:func:`run_campaign` reads the plant file's ``[robustness]`` table
(:mod:`.spec`), draws every sample's values by its index (:mod:`.draws`), judges
each sample twice (linear verdicts, :mod:`.linear`; the closed loop with the
generated C, :mod:`.harness`), and writes ``DIR/robustness.json``
(``{"summary": ..., "samples": [...]}``).

Work is cut into chunks of samples; a chunk is one task. Plant-parameter and
effect samples share one design: the parent judges them linearly (vectorised)
and the workers simulate chunks in the batched harness. A grid over a design
knob needs a design and a compile per point: each point is a task that makes
its own design. The tasks run

* in this process (``workers = 1``, no scheduler),
* in local worker processes (``workers > 1``),
* on Dask distributed (``scheduler = "dask"``: a local cluster of ``workers``
  processes; ``"tcp://HOST:PORT"``: a running cluster). The compiled harness
  travels with each task as bytes, so every worker runs the same library.

Each finished chunk is written at once to ``DIR/checkpoint/`` together with the
hash of the campaign's settings (the plant file's text and the campaign spec;
not the number of workers) and the hash of its records (:func:`chunk_hash`). An
interrupted campaign keeps those chunks; ``resume=True`` with the same ``DIR``
runs only the missing ones and ends with exactly the records of an uninterrupted
run, and refuses when the settings' hash differs, and, in one line naming the
file, any chunk whose name, shape, samples or records' hash do not match, and a
``campaign.json`` that is not one. Records hold no timings, so runs with the same
seed compare equal.

Faults: local workers die with the campaign (:func:`.worker.worker_init`); more
workers than :func:`max_workers` are refused; a ``tcp://`` scheduler must answer
as one within :data:`CONNECT_TIMEOUT`; a campaign holds an ``flock`` on ``DIR``
for its lifetime, so a second one on the same folder is refused; a write that
fails (a full disk) is an :class:`~ude_design.errors.OutputError` with no
temporary file left behind, and the finished chunks stay for ``--resume``.
"""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import re
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ... import __version__
from ...jsonout import dumps
from ...errors import OutputError, SimulationError, UdeDesignError
from ...model.plantfile import PlantFile, load_plant_file, parse_plant_file, resolve_plant_source
from ...outdir import (MANIFEST, atomic_write, check_output_target, record_entries,
                       remove_own_entries, temporary_name, write_failure)
from ..scenario import Scenario, cases_from_table, scenario_from_table
from .context import CLASSES, STABLE_CLASSES, DesignContext
from .draws import sample_values
from .progress import Progress
from .spec import CampaignSpec, campaign_from_table, check_delay
from .stats import clopper_pearson, quantiles, wilson
from .worker import design_chunk, simulate_chunk, worker_init

__all__ = ["run_campaign", "prepare_campaign", "CampaignResult", "CampaignInterrupted",
           "load_context", "chunk_size", "chunk_hash", "max_workers", "FORMAT",
           "CONNECT_TIMEOUT"]

#: Version of the checkpoint and record format (part of the settings' hash).
#: 2: every chunk carries the hash of its records (:func:`chunk_hash`).
FORMAT = 2

#: Seconds to reach a ``tcp://`` Dask scheduler and hear it answer as one.
CONNECT_TIMEOUT = 10.0

#: Local worker processes per CPU this process may run on (:func:`max_workers`).
WORKERS_PER_CPU = 4


class CampaignInterrupted(UdeDesignError, RuntimeError):
    """A campaign stopped before its end (Ctrl-C, a dead worker); finished chunks are kept."""

    def __init__(self, message: str, *, signal_interrupt: bool):
        super().__init__(message)
        self.signal_interrupt = signal_interrupt


@dataclass
class Prepared:
    """A campaign ready to run (everything read and checked; nothing written)."""

    pf: PlantFile
    plant_text: str
    source: str
    spec: CampaignSpec
    scenario: Scenario
    base: DesignContext
    settings_hash: str
    samples_override: int | None
    seed_override: int | None


@dataclass
class CampaignResult:
    """What :func:`run_campaign` produced (also written as ``robustness.json``)."""

    prepared: Prepared
    out_dir: Path
    summary: dict
    samples: list
    boundary: dict | None
    worst: dict | None = field(default=None, repr=False)
    report_files: list = field(default_factory=list)


_ANALYSES: dict = {}


def _scenario_of(pf, case: str):
    if case == "main":
        return scenario_from_table(pf.simulation, pf.plant)
    for sc in cases_from_table(pf.simulation, pf.plant):
        if sc.name == case:
            return sc
    raise SimulationError(f"[robustness].case {case!r} is not a [simulation] case")


def _analysis(pf, key: str):
    an = _ANALYSES.get(key)
    if an is None:
        from ...design.load import analysis_of
        an = analysis_of(pf)
        _ANALYSES[key] = an
    return an


def load_context(plant_text: str, source: str, samples, seed, *, knobs=None,
                 build: bool = True) -> DesignContext:
    """A :class:`DesignContext` from a plant file's text (used by workers)."""
    pf = parse_plant_file(tomllib.loads(plant_text), source)
    spec = campaign_from_table(pf.robustness, pf, samples=samples, seed=seed)
    sc = _scenario_of(pf, spec.case)
    check_delay(spec, sc.duration, pf.plant.time_unit)
    key = hashlib.sha256(plant_text.encode()).hexdigest()
    return DesignContext(pf, sc, spec, knobs, analysis=_analysis(pf, key), build=build)


def prepare_campaign(plant: str, *, samples: int | None = None, seed: int | None = None) -> Prepared:
    """Read and check everything a campaign needs; build the base design's harness.

    Raises
    ------
    UdeDesignError
        For a bad plant file or ``[robustness]`` table (nothing is written).
    """
    pf = load_plant_file(plant)
    path = resolve_plant_source(plant)
    text = path.read_text(encoding="utf-8")
    spec = campaign_from_table(pf.robustness, pf, samples=samples, seed=seed)
    sc = _scenario_of(pf, spec.case)
    check_delay(spec, sc.duration, pf.plant.time_unit)
    key = hashlib.sha256(text.encode()).hexdigest()
    base = DesignContext(pf, sc, spec, {}, analysis=_analysis(pf, key))
    settings = {"format": FORMAT, "version": __version__, "plant_text": text,
                "spec": spec.to_dict()}
    h = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()
    return Prepared(pf=pf, plant_text=text, source=pf.source, spec=spec, scenario=sc, base=base,
                    settings_hash=h, samples_override=samples, seed_override=seed)


def chunk_size(n: int) -> int:
    """Samples per chunk: a function of the campaign's size only (never of the workers)."""
    return int(min(128, max(8, math.ceil(n / 16))))


def _plan(prep: Prepared) -> list:
    """``[(chunk id, indices, knobs or None)]`` for the whole campaign."""
    spec = prep.spec
    n = spec.samples
    idx: np.ndarray = np.arange(n, dtype=np.int64)
    if not spec.knobs:
        c = chunk_size(n)
        return [(i, idx[a:a + c], None) for i, a in enumerate(range(0, n, c))]
    vals = sample_values(spec, idx)
    keys = [tuple(float(vals[k][i]) for k in spec.knobs) for i in range(n)]
    groups: dict = {}
    for i, kk in enumerate(keys):
        groups.setdefault(kk, []).append(i)
    out = []
    for cid, (kk, members) in enumerate(groups.items()):
        out.append((cid, np.array(members, np.int64), dict(zip(spec.knobs, kk))))
    return out


# ------------------------------------------------------------------ checkpoint
def _ckpt_dir(out: Path) -> Path:
    return out / "checkpoint"


#: The verb's name in the folder's manifest (:mod:`ude_design.outdir`).
VERB = "robustness"


def _write_text(path: Path, text: str, out: Path) -> None:
    """Write ``text`` to ``path`` atomically (:func:`ude_design.outdir.atomic_write`), both
    names recorded in ``out``'s manifest before anything is written (an interrupted
    campaign leaves nothing unlisted); a failed write is one line naming ``path``."""
    record_entries(out, verb=VERB, files=[path.relative_to(out).as_posix(),
                                          temporary_name(path).relative_to(out).as_posix()])
    atomic_write(path, lambda tmp: tmp.write_text(text))


def _write_json(path: Path, name: str, obj, out: Path) -> None:
    _write_text(path, dumps(name, obj, indent=None, separators=(",", ":")), out)


def chunk_hash(settings_hash: str, cid: int, records: list) -> str:
    """SHA-256 of a chunk's records, bound to the campaign's settings and the chunk's id.

    The records are hashed in their canonical JSON form (sorted keys, no spaces),
    which a JSON round trip leaves unchanged, so the hash of a chunk read back
    equals the hash it was written with unless its content was changed."""
    text = json.dumps({"settings_hash": settings_hash, "chunk": int(cid), "records": records},
                      sort_keys=True, allow_nan=False, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


_META_KEYS = {"settings_hash": str, "chunks": int, "complete": bool}
_CHUNK_NAME = re.compile(r"chunk-(\d{5})\.json")


def _read_meta(meta_path: Path) -> dict:
    """``checkpoint/campaign.json``, refused in one line when it is not one."""
    def bad(why):
        return SimulationError(
            f"checkpoint file {meta_path} is not a campaign's checkpoint ({why}); remove "
            f"{meta_path.parent} to start afresh, or choose another -o folder")
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise bad(f"it cannot be read: {exc.strerror or exc.__class__.__name__}") from None
    except ValueError:
        raise bad("not valid JSON") from None
    if not isinstance(meta, dict):
        raise bad(f"a JSON {type(meta).__name__ if meta is not None else 'null'}, "
                  "not an object")
    for key, kind in _META_KEYS.items():
        if key not in meta:
            raise bad(f"no {key!r}")
        v = meta[key]
        if not isinstance(v, kind) or (kind is int and isinstance(v, bool)):
            raise bad(f"{key!r} is not a {kind.__name__}")
    return meta


def _read_chunk(path: Path, prep: Prepared, plan_idx: dict) -> tuple[int, list]:
    """One finished chunk ``(id, records)``, checked against this campaign: its name, shape,
    settings' hash, sample indices and the hash of its records; refused in one line
    naming the file when any differs."""
    def bad(why):
        return SimulationError(
            f"--resume: checkpoint file {path} does not match this campaign ({why}); remove it "
            "to run its samples again")
    m = _CHUNK_NAME.fullmatch(path.name)
    if m is None:
        raise bad("not a chunk-NNNNN.json name")
    try:
        body = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise bad(f"it cannot be read: {exc.strerror or exc.__class__.__name__}") from None
    except ValueError:
        raise bad("not valid JSON") from None
    if not isinstance(body, dict):
        raise bad(f"a JSON {type(body).__name__ if body is not None else 'null'}, not an object")
    for key in ("settings_hash", "chunk", "records", "sha256"):
        if key not in body:
            raise bad(f"no {key!r}")
    cid = body["chunk"]
    if isinstance(cid, bool) or not isinstance(cid, int) or cid != int(m.group(1)):
        raise bad(f"'chunk' is {cid!r}, the file name says {int(m.group(1))}")
    if body["settings_hash"] != prep.settings_hash:
        raise bad(f"settings hash {str(body['settings_hash'])[:12]} there, "
                  f"{prep.settings_hash[:12]} here")
    if cid not in plan_idx:
        raise bad(f"this campaign has no chunk {cid}")
    recs = body["records"]
    if not isinstance(recs, list) or not all(isinstance(r, dict) for r in recs):
        raise bad("'records' is not a list of records")
    got = [r.get("index") for r in recs]
    if got != plan_idx[cid]:
        raise bad("its records are not the samples of that chunk")
    try:
        h = chunk_hash(prep.settings_hash, cid, recs)
    except ValueError:
        raise bad("its records hold values JSON does not allow") from None
    if body["sha256"] != h:
        raise bad("its records differ from what was written (their hash does not match)")
    return cid, recs


def _open_checkpoint(out: Path, prep: Prepared, plan: list, resume: bool) -> dict:
    """Finished chunks ``{id: records}`` (resume), after checking the settings' hash and
    every chunk (:func:`_read_chunk`)."""
    cdir = _ckpt_dir(out)
    meta_path = cdir / "campaign.json"
    nchunks = len(plan)
    done: dict = {}
    if meta_path.is_file():
        meta = _read_meta(meta_path)
        if resume:
            if meta["settings_hash"] != prep.settings_hash:
                raise SimulationError(
                    f"--resume: the settings of the campaign in {out} differ from these (settings "
                    f"hash {meta['settings_hash'][:12]} there, {prep.settings_hash[:12]} "
                    "here); run without --resume or use another -o folder")
            if meta["chunks"] != nchunks:
                raise SimulationError(
                    f"--resume: checkpoint file {meta_path} counts {meta['chunks']} chunks, this "
                    f"campaign has {nchunks}; run without --resume or use another -o folder")
            plan_idx = {cid: [int(i) for i in idx] for cid, idx, _ in plan}
            for p in cdir.glob(".*.tmp"):       # left by a write that was killed (the lock is ours)
                try:
                    p.unlink()
                except OSError:
                    pass
            for p in sorted(cdir.glob("chunk-*.json")):
                cid, recs = _read_chunk(p, prep, plan_idx)
                done[cid] = recs
        elif not meta["complete"]:
            raise SimulationError(
                f"{out} holds an unfinished campaign ({len(list(cdir.glob('chunk-*.json')))} of "
                f"{meta['chunks']} chunks); continue it with --resume, or remove {cdir}")
    if not done:
        # a new campaign: the files of the last one go (those its manifest lists), the
        # rest stays (with --force; without it check_output_target refused the folder)
        remove_own_entries(out, verb=VERB)
        record_entries(out, verb=VERB, dirs=[cdir.name])
        try:
            cdir.mkdir(exist_ok=True)
        except OSError as exc:
            raise write_failure(exc, cdir) from None
    _write_json(meta_path, "campaign", {"settings_hash": prep.settings_hash, "chunks": nchunks,
                            "complete": False, "spec": prep.spec.to_dict()}, out)
    return done


def _save_chunk(out: Path, prep: Prepared, cid: int, records: list) -> None:
    _write_json(_ckpt_dir(out) / f"chunk-{cid:05d}.json", "chunk",
                {"settings_hash": prep.settings_hash, "chunk": cid, "records": records,
                 "sha256": chunk_hash(prep.settings_hash, cid, records)}, out)


def _clean_temporaries(out: Path) -> None:
    """Remove the temporary files of this process's writes (``.NAME.PID.tmp``)."""
    pid = os.getpid()
    for d in (out, _ckpt_dir(out)):
        try:
            for p in d.glob(f".*.{pid}.tmp"):
                p.unlink()
        except OSError:
            pass


# ------------------------------------------------------------------ one campaign per folder
class _FolderLock:
    """An exclusive ``flock`` on the output folder itself, for the campaign's lifetime.

    Two campaigns on one ``-o`` at once would remove each other's checkpoint; the
    second is refused in one line instead. The lock is on the folder (no lock file
    is left behind) and goes with the process, however it ends."""

    def __init__(self, out: Path):
        self.out = out
        self.fd = None

    def __enter__(self):
        try:
            import fcntl
        except ImportError:         # not POSIX: no lock
            return self
        try:
            fd = os.open(self.out, os.O_RDONLY)
        except OSError as exc:
            raise write_failure(exc, self.out) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise OutputError(
                    f"output folder {self.out} is in use by another campaign running now; wait "
                    "for it to end, or choose another -o folder") from None
            return self             # a file system without flock: no lock
        self.fd = fd
        return self

    def __exit__(self, *exc):
        if self.fd is not None:
            os.close(self.fd)       # releases the lock
            self.fd = None
        return False


def max_workers() -> tuple[int, str]:
    """The most local worker processes a campaign may start, and why that many.

    :data:`WORKERS_PER_CPU` per CPU this process may run on (``os.sched_getaffinity``
    where there is one), and at most half the processes the user may still start
    (``RLIMIT_NPROC``) when that is lower.

    Returns
    -------
    (int, str)
        The limit, and the reason for the message that refuses a higher count.
    """
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    cpus = max(cpus, 1)
    limit = WORKERS_PER_CPU * cpus
    why = f"{WORKERS_PER_CPU} per CPU, {cpus} CPU{'s' if cpus != 1 else ''} available to this process"
    try:
        import resource
        soft, _ = resource.getrlimit(resource.RLIMIT_NPROC)
        if soft != resource.RLIM_INFINITY and 0 < soft // 2 < limit:
            limit, why = soft // 2, f"half the process limit RLIMIT_NPROC = {soft}"
    except (ImportError, AttributeError, OSError, ValueError):
        pass
    return limit, why


# ------------------------------------------------------------------ executors
class _Inline:
    def __init__(self):
        self.futures = []

    def submit(self, fn, payload):
        return (fn, payload)

    def results(self, handles):
        for h in handles:
            fn, payload = h
            yield h, fn(payload)

    def stop(self):
        pass


class _Pool:
    def __init__(self, workers: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        ctx: mp.context.BaseContext
        try:
            ctx = mp.get_context("fork")
        except ValueError:
            ctx = mp.get_context("spawn")
        self.ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                      initializer=worker_init, initargs=(os.getpid(),))

    def submit(self, fn, payload):
        return self.ex.submit(fn, payload)

    def results(self, handles):
        from concurrent.futures import as_completed
        for f in as_completed(handles):
            yield f, f.result()

    def stop(self):
        procs = list(getattr(self.ex, "_processes", {}).values())
        self.ex.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join(timeout=5)


class _Dask:
    def __init__(self, scheduler: str, workers: int):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise SimulationError("--scheduler needs Dask distributed: pip install "
                                  "'ude-design[distributed]'") from None
        import logging
        self.cluster = None
        if scheduler == "dask":
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        dashboard_address=None, silence_logs=logging.ERROR)
            try:
                self.client = Client(self.cluster)
            except BaseException:
                self.cluster.close()        # its worker processes would outlive the command
                raise
        else:
            _probe_scheduler(scheduler, CONNECT_TIMEOUT)
            try:
                self.client = Client(scheduler, timeout=CONNECT_TIMEOUT)
            except (OSError, TimeoutError) as exc:
                raise SimulationError(f"--scheduler {scheduler}: cannot connect ({exc})") from None

    def submit(self, fn, payload):
        return self.client.submit(fn, payload, pure=False)

    def results(self, handles):
        from distributed import as_completed
        for f in as_completed(handles):
            yield f, f.result()

    def stop(self):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


def _probe_scheduler(address: str, timeout: float) -> None:
    """Check that ``address`` answers as a Dask scheduler within ``timeout`` seconds.

    ``distributed.Client`` waits for ever on a listener that accepts and never
    answers (another service, a stuck process), and gives a traceback on one that
    answers something else (an HTTP server). This asks the address for its identity
    over Dask's own protocol, on a separate event loop, bounded in time.

    Raises
    ------
    SimulationError
        Nothing listens, nothing answers in time, or what answers is not a scheduler.
    """
    import asyncio

    async def ask():
        from distributed.comm import connect
        comm = await connect(address, timeout=timeout)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    box: dict = {}

    def run():          # on a thread of its own: the caller may be inside an event loop (Jupyter)
        try:
            box["ident"] = asyncio.run(asyncio.wait_for(ask(), timeout))
        except BaseException as exc:        # handed to the caller below
            box["exc"] = exc

    import threading
    th = threading.Thread(target=run, name="ude-design-scheduler-probe", daemon=True)
    th.start()
    th.join(timeout + 5.0)
    try:
        if th.is_alive():
            raise TimeoutError
        if "exc" in box:
            raise box["exc"]
        ident = box["ident"]
    except (asyncio.TimeoutError, TimeoutError):
        raise SimulationError(
            f"--scheduler {address}: cannot connect (no Dask scheduler answered within "
            f"{timeout:g} s: nothing listens there, or another service does)") from None
    except Exception as exc:        # a refused handshake, a closed comm, garbage: one line
        why = " ".join(str(exc).split()) or exc.__class__.__name__
        raise SimulationError(
            f"--scheduler {address}: cannot connect (what answers is not a Dask scheduler: "
            f"{why[:200]})") from None
    kind = ident.get("type") if isinstance(ident, dict) else None
    if kind != "Scheduler":
        raise SimulationError(
            f"--scheduler {address}: cannot connect (what answers is not a Dask scheduler"
            + (f" but a {kind}" if isinstance(kind, str) else "") + ")")


def check_scheduler(scheduler) -> None:
    """Refuse a ``--scheduler`` that is neither ``dask`` nor ``tcp://HOST:PORT`` with a
    port 1..65535 (before Dask parses it: its own error is a traceback)."""
    if scheduler is None or scheduler == "dask":
        return
    text = str(scheduler)
    if not isinstance(scheduler, str) or not text.startswith("tcp://"):
        raise SimulationError(f"--scheduler must be dask or tcp://HOST:PORT, got {scheduler!r}")
    host, sep, port = text[len("tcp://"):].rpartition(":")
    if not sep or not host or host in ("[]",) or any(c in host for c in "/?#@ ") \
            or (host.startswith("[") != host.endswith("]")):
        raise SimulationError(f"--scheduler {text}: no host; give tcp://HOST:PORT, "
                              "e.g. tcp://127.0.0.1:8786")
    if not (port.isascii() and port.isdigit()) or not 1 <= int(port) <= 65535:
        raise SimulationError(f"--scheduler {text}: the port {port!r} is not a number from 1 "
                              "to 65535; give tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786")


def _executor(workers: int, scheduler: str | None):
    if scheduler is not None:
        if scheduler != "dask" and not scheduler.startswith("tcp://"):
            raise SimulationError(f"--scheduler must be dask or tcp://HOST:PORT, got {scheduler!r}")
        return _Dask(scheduler, workers)
    if workers == 1:
        return _Inline()
    return _Pool(workers)


# ------------------------------------------------------------------ the run
def run_campaign(plant: str, out_dir: str | Path | None = None, *, samples: int | None = None, seed: int | None = None,
                 workers: int = 1, scheduler: str | None = None, resume: bool = False,
                 progress: bool = False, prepared: Prepared | None = None,
                 report: bool = False, force: bool = False) -> CampaignResult:
    """Run (or resume) the campaign of ``plant``'s ``[robustness]`` table into ``out_dir``.

    Parameters
    ----------
    plant : str
        Built-in name or plant file.
    out_dir : path, optional
        Output folder (default ``out/<name>_robustness``).
    samples, seed : int, optional
        Override ``[robustness].samples`` and ``.seed``.
    workers : int
        Local worker processes (or Dask workers with ``scheduler="dask"``).
    scheduler : {None, "dask", "tcp://HOST:PORT"}
    resume : bool
        Continue an interrupted campaign in ``out_dir``.
    progress : bool
        Show progress on stderr: a bar on a terminal, plain lines off one (and a line
        before each of the b_ratio and delay scans).
    prepared : Prepared, optional
        A campaign already prepared by :func:`prepare_campaign` (skips preparing it again).
    report : bool
        Also write ``report.md`` and the figures (:func:`ude_design.report.robustness.write_report`)
        while the folder is still locked; their paths are in ``CampaignResult.report_files``.
    force : bool
        Write into a folder holding files of the user's: they stay, and none is
        replaced (:mod:`ude_design.outdir`).

    Returns
    -------
    CampaignResult

    Raises
    ------
    UdeDesignError
        Bad input (before anything is written); a worker count above :func:`max_workers`;
        a ``tcp://`` scheduler that does not answer as one within :data:`CONNECT_TIMEOUT`;
        a checkpoint that does not match (``resume``).
    OutputError
        Another campaign is running on ``out_dir`` now; a write failed (a full disk): the
        temporary file is removed, the finished chunks are kept.
    CampaignInterrupted
        Ctrl-C or a dead worker; the finished chunks stay in ``out_dir/checkpoint``.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise SimulationError(f"--workers must be a positive integer, got {workers!r}")
    check_scheduler(scheduler)
    if scheduler is None or scheduler == "dask":
        limit, why = max_workers()
        if workers > limit:
            raise SimulationError(
                f"--workers {workers} is more worker processes than this machine can run: at "
                f"most {limit} ({why})")
    t_start = time.perf_counter()
    prep = prepared or prepare_campaign(plant, samples=samples, seed=seed)
    spec = prep.spec
    base = prep.base
    out = Path(out_dir) if out_dir else Path("out") / f"{base.design.name}_robustness"
    plan = _plan(prep)
    name = base.design.name
    check_output_target(out, verb=VERB, force=force, files=[
        MANIFEST, "robustness.json", "report.md", "checkpoint/campaign.json",
        *(f"checkpoint/chunk-{cid:05d}.json" for cid, _, _ in plan),
        *(f"{name}_robustness_{key}.png" for key in ("montecarlo", "grid", "map", "worst"))])
    if resume and not (_ckpt_dir(out) / "campaign.json").is_file():
        raise SimulationError(
            f"--resume: {out} holds no campaign to resume (no {_ckpt_dir(out) / 'campaign.json'}); "
            "give the -o folder of the interrupted campaign, or run without --resume")
    # the executor first: a scheduler that cannot be reached writes nothing
    ex = _executor(workers, scheduler)
    lock = _FolderLock(out)
    created = _missing_folders(out)
    fresh = True
    try:                # the executor is stopped on every way out, a Ctrl-C anywhere included
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise write_failure(exc, out) from None
        lock.__enter__()
        done = _open_checkpoint(out, prep, plan, resume)
        fresh = not done
        pending = [p for p in plan if p[0] not in done]
        bar = Progress(spec.samples, "samples", enabled=progress)
        bar.begin(sum(len(r) for r in done.values()))
        lin_rate = None
        t_lin = 0.0
        sims = 0
        t_exec0 = time.perf_counter()
        remote = scheduler is not None
        try:
            jobs: list[tuple[Any, tuple[Any, Any, dict, dict | None]]] = []
            if not spec.knobs and pending:
                idx_all = np.concatenate([p[1] for p in pending])
                vals_all = sample_values(spec, idx_all)
                t0 = time.perf_counter()
                lin_all = base.linear_verdicts(vals_all, len(idx_all))
                t_lin = time.perf_counter() - t0
                lin_rate = len(idx_all) / t_lin if t_lin > 0 else None
                pos = 0
                for cid, idx, _ in pending:
                    sl = slice(pos, pos + len(idx))
                    pos += len(idx)
                    vals = {k: v[sl] for k, v in vals_all.items()}
                    lin: dict | None = {k: (v[sl] if isinstance(v, np.ndarray) else v)
                                        for k, v in lin_all.items()}
                    h = ex.submit(simulate_chunk, base.sim_payload(idx, vals, with_bytes=remote))
                    jobs.append((h, (cid, idx, vals, lin)))
            else:
                for cid, idx, knobs in pending:
                    vals = sample_values(spec, idx)
                    payload = {"plant_text": prep.plant_text, "source": prep.source,
                               "samples": prep.samples_override, "seed": prep.seed_override,
                               "knobs": knobs, "indices": idx, "values": vals}
                    jobs.append((ex.submit(design_chunk, payload), (cid, idx, vals, None)))
            info = {id(h): inf for h, inf in jobs}
            for h, res in ex.results([h for h, _ in jobs]):
                cid, idx, vals, lin = info[id(h)]
                if "records" in res:
                    recs = res["records"]
                else:           # a simulate_chunk job: its linear verdicts came along
                    assert lin is not None
                    recs = base.records(idx, vals, lin, res["raw"])
                try:
                    _save_chunk(out, prep, cid, recs)
                except OutputError as exc:
                    bar.close()
                    raise OutputError(
                        f"{exc}; {len(done)} of {len(plan)} chunks are saved in {_ckpt_dir(out)}: "
                        "make room and continue with --resume") from None
                done[cid] = recs
                sims += len(idx)
                bar.update(sum(len(r) for r in done.values()))
        except KeyboardInterrupt:
            bar.close()
            raise CampaignInterrupted(
                f"interrupted: {len(done)} of {len(plan)} chunks are saved in {_ckpt_dir(out)}; "
                "continue with --resume", signal_interrupt=True) from None
        except UdeDesignError:
            if fresh and not done:      # refused before any chunk was saved: nothing stays
                _discard(out, created)
            raise
        except Exception as exc:
            from concurrent.futures.process import BrokenProcessPool
            bar.close()
            if isinstance(exc, BrokenProcessPool):
                raise CampaignInterrupted(
                    f"a worker process died: {len(done)} of {len(plan)} chunks are saved in "
                    f"{_ckpt_dir(out)}; continue with --resume", signal_interrupt=False) from None
            raise
    except BaseException:
        lock.__exit__()
        raise
    finally:
        ex.stop()
    try:
        return _finish(prep, out, plan, done, pending, bar, t_start, t_exec0, t_lin, lin_rate,
                       sims, report)
    finally:
        _clean_temporaries(out)
        lock.__exit__()


def _finish(prep, out, plan, done, pending, bar, t_start, t_exec0, t_lin, lin_rate, sims,
            report) -> CampaignResult:
    """The records, the summary and ``robustness.json`` (and the report) of a finished run."""
    spec = prep.spec
    t_exec = time.perf_counter() - t_exec0
    bar.close()
    records = sorted((r for rs in done.values() for r in rs), key=lambda r: r["index"])
    if [r["index"] for r in records] != list(range(spec.samples)):
        raise SimulationError(f"the checkpoint in {out} is inconsistent; remove {_ckpt_dir(out)}")
    timing = {"sims": sims, "exec_seconds": t_exec - t_lin, "linear_seconds": t_lin,
              "linear_verdicts_per_second": lin_rate,
              "design_points": len(pending) if spec.knobs else 0}
    from .scans import answers, linear_boundary, worst_trajectory
    summary = summarize(records, prep, timing)
    summary["answers"] = answers(
        prep, summary, say=(lambda line: print(line, file=bar.stream, flush=True)) if bar.enabled
        else None)
    boundary = linear_boundary(prep, records)
    worst = worst_trajectory(prep, records, summary["worst"])
    summary["seconds"] = time.perf_counter() - t_start
    doc = {"summary": summary, "linear_boundary": boundary, "samples": records}
    meta_path = _ckpt_dir(out) / "campaign.json"
    try:
        _write_json_pretty(out / "robustness.json", "robustness-results", doc, out)
        _write_json(meta_path, "campaign", {"settings_hash": prep.settings_hash, "chunks": len(plan),
                                "complete": True, "spec": spec.to_dict()}, out)
    except OutputError as exc:
        raise OutputError(f"{exc}; all {len(plan)} chunks are saved in {_ckpt_dir(out)}: make "
                          "room and continue with --resume") from None
    res = CampaignResult(prepared=prep, out_dir=out, summary=summary, samples=records,
                         boundary=boundary, worst=worst)
    if report:
        from ...report.robustness import write_report
        res.report_files = write_report(res)
    return res


def _missing_folders(out: Path) -> list:
    """``out`` and its ancestors that do not exist yet (deepest first)."""
    missing = []
    p = out
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    return missing


def _discard(out: Path, created: list) -> None:
    """Remove what a refused new campaign wrote into ``out``, and the folders it created."""
    try:
        remove_own_entries(out, verb=VERB, manifest=True)
    except UdeDesignError:
        return
    for p in created:
        try:
            p.rmdir()
        except OSError:
            break


def _write_json_pretty(path: Path, name: str, obj, out: Path) -> None:
    _write_text(path, dumps(name, obj, indent=1), out)


# ------------------------------------------------------------------ summary
def _stable(rec) -> bool:
    return rec["sim_verdict"] in STABLE_CLASSES


_RANK = {"unstable": 5, "infeasible": 4, "saturated": 3, "limit_cycle": 3, "bounded": 1,
         "converged": 0}


def worst_key(rec):
    """Order of badness: unstable > infeasible > saturated, limit_cycle > bounded > converged,
    then error, then peak |u|."""
    e = rec["max_abs_error_after_transient"]
    u = rec["peak_abs_u"]
    return (_RANK[rec["sim_verdict"]], math.inf if e is None else e, math.inf if u is None else u,
            -rec["index"])


def summarize(records: list, prep: Prepared, timing: dict) -> dict:
    """The ``summary`` of ``robustness.json`` (see docs/robustness.md)."""
    spec = prep.spec
    n = len(records)
    k = sum(_stable(r) for r in records)
    judged = [r for r in records if r["linear_stable"] is not None]
    lin_k = sum(bool(r["linear_stable"]) for r in judged)
    a = [r["index"] for r in judged if r["linear_stable"] and not _stable(r)]
    b = [r["index"] for r in judged if not r["linear_stable"] and _stable(r)]
    worst = max(records, key=worst_key) if records else None
    d = prep.base.design
    mc = spec.kind == "monte_carlo"
    rate = timing["sims"] / timing["exec_seconds"] if timing["exec_seconds"] > 0 and timing["sims"] \
        else None
    summary = {
        "plant": d.name, "structure": d.structure, "case": spec.case,
        "kind": spec.kind, "seed": spec.seed, "settings_hash": prep.settings_hash,
        "varied": list(spec.varied), "fixed": dict(spec.fixed),
        "distributions": [x.to_dict() for x in spec.distributions],
        "axes": [x.to_dict() for x in spec.axes],
        "samples": n,
        "stable": k,
        "stable_fraction": k / n if n else None,
        "meets_spec": sum(r["sim_verdict"] == "converged" for r in records),
        "meets_spec_fraction": (sum(r["sim_verdict"] == "converged" for r in records) / n
                                if n else None),
        "stable_ci95": list(wilson(k, n)) if mc and n else None,
        "stable_ci95_method": "wilson" if mc else None,
        "stable_ci95_clopper_pearson": list(clopper_pearson(k, n)) if mc and n else None,
        "linear_judged": len(judged),
        "linear_stable_fraction": lin_k / len(judged) if judged else None,
        "disagreements": {"count": len(a) + len(b), "linear_stable_sim_unstable": len(a),
                          "linear_unstable_sim_stable": len(b),
                          "indices": sorted(a + b)[:50]},
        "sim_verdicts": {v: sum(r["sim_verdict"] == v for r in records) for v in CLASSES},
        "quantiles": {key: quantiles(r[key] for r in records)
                      for key in ("max_abs_error_after_transient", "rms_error", "peak_abs_u")},
        "worst": None if worst is None else {
            k_: worst[k_] for k_ in ("index", "parameters", "sim_verdict",
                                     "max_abs_error_after_transient", "peak_abs_u",
                                     "diverged_at_s", "linear_stable")},
        "sims_per_second": rate,
        "linear_verdicts_per_second": timing["linear_verdicts_per_second"],
        "simulated_this_run": timing["sims"],
        "sample_time": d.sample_time, "duration": prep.scenario.duration,
    }
    if spec.knobs:
        summary["design_points"] = timing["design_points"]
        summary["design_points_per_second"] = (timing["design_points"] / timing["exec_seconds"]
                                               if timing["exec_seconds"] > 0 and
                                               timing["design_points"] else None)
        judged = [r.get("eq37_stable") for r in records if r.get("eq37_stable") is not None]
        summary["eq37_stable_fraction"] = (sum(bool(v) for v in judged) / len(judged)
                                           if judged else None)
    return summary
