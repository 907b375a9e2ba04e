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
not the number of workers). An interrupted campaign keeps those chunks;
``resume=True`` with the same ``DIR`` runs only the missing ones and ends with
exactly the records of an uninterrupted run, and refuses when the settings'
hash differs. Records hold no timings, so runs with the same seed compare equal.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ... import __version__
from ...errors import SimulationError, UdeDesignError
from ...model.plantfile import load_plant_file, parse_plant_file, resolve_plant_source
from ...outdir import check_output_target, holds_only
from ..scenario import cases_from_table, scenario_from_table
from .context import DesignContext
from .draws import sample_values
from .progress import Progress
from .spec import campaign_from_table, check_delay
from .stats import clopper_pearson, quantiles, wilson
from .worker import design_chunk, ignore_sigint, simulate_chunk

__all__ = ["run_campaign", "prepare_campaign", "CampaignResult", "CampaignInterrupted",
           "load_context", "chunk_size", "FORMAT"]

#: Version of the checkpoint and record format (part of the settings' hash).
FORMAT = 1


class CampaignInterrupted(UdeDesignError, RuntimeError):
    """A campaign stopped before its end (Ctrl-C, a dead worker); finished chunks are kept."""

    def __init__(self, message: str, *, signal_interrupt: bool):
        super().__init__(message)
        self.signal_interrupt = signal_interrupt


@dataclass
class Prepared:
    """A campaign ready to run (everything read and checked; nothing written)."""

    pf: object
    plant_text: str
    source: str
    spec: object
    scenario: object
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
    check_delay(spec, sc.duration)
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
    check_delay(spec, sc.duration)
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
    idx = np.arange(n, dtype=np.int64)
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


def _ours(folder: Path) -> bool:
    """Whether ``folder`` was written by a campaign and holds nothing else (it may then be
    replaced or resumed)."""
    return (((folder / "robustness.json").is_file() or (_ckpt_dir(folder) / "campaign.json").is_file())
            and holds_only(folder, ("robustness.json", "report.md", "*_robustness_*.png", "checkpoint")))


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, allow_nan=False, separators=(",", ":")) + "\n")
    tmp.replace(path)


def _open_checkpoint(out: Path, prep: Prepared, nchunks: int, resume: bool) -> dict:
    """Finished chunks ``{id: records}`` (resume), after checking the settings' hash."""
    cdir = _ckpt_dir(out)
    meta_path = cdir / "campaign.json"
    done: dict = {}
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            meta = {}
        if resume:
            if meta.get("settings_hash") != prep.settings_hash:
                raise SimulationError(
                    f"--resume: the settings of the campaign in {out} differ from these (settings "
                    f"hash {str(meta.get('settings_hash'))[:12]} there, {prep.settings_hash[:12]} "
                    "here); run without --resume or use another -o folder")
            for p in sorted(cdir.glob("chunk-*.json")):
                try:
                    body = json.loads(p.read_text())
                except (OSError, ValueError):
                    continue        # a chunk cut short by a kill: done again
                if body.get("settings_hash") == prep.settings_hash:
                    done[int(body["chunk"])] = body["records"]
        elif not meta.get("complete", False):
            raise SimulationError(
                f"{out} holds an unfinished campaign ({len(list(cdir.glob('chunk-*.json')))} of "
                f"{meta.get('chunks', '?')} chunks); continue it with --resume, or remove {cdir}")
    if not done:
        if cdir.exists():
            shutil.rmtree(cdir)
        for old in [out / "robustness.json", out / "report.md", *out.glob("*_robustness_*.png")]:
            if old.is_file():
                old.unlink()
        cdir.mkdir(parents=True)
    _write_json(meta_path, {"settings_hash": prep.settings_hash, "chunks": nchunks,
                            "complete": False, "spec": prep.spec.to_dict()})
    return done


def _save_chunk(out: Path, prep: Prepared, cid: int, records: list) -> None:
    _write_json(_ckpt_dir(out) / f"chunk-{cid:05d}.json",
                {"settings_hash": prep.settings_hash, "chunk": cid, "records": records})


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
        try:
            ctx = mp.get_context("fork")
        except ValueError:
            ctx = mp.get_context("spawn")
        self.ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=ignore_sigint)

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
            try:
                self.client = Client(scheduler, timeout=10)
            except OSError as exc:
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
def run_campaign(plant: str, out_dir=None, *, samples: int | None = None, seed: int | None = None,
                 workers: int = 1, scheduler: str | None = None, resume: bool = False,
                 progress: bool = False, prepared: Prepared | None = None) -> CampaignResult:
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
        Draw a progress bar on stderr.
    prepared : Prepared, optional
        A campaign already prepared by :func:`prepare_campaign` (skips preparing it again).

    Returns
    -------
    CampaignResult

    Raises
    ------
    UdeDesignError
        Bad input (before anything is written).
    CampaignInterrupted
        Ctrl-C or a dead worker; the finished chunks stay in ``out_dir/checkpoint``.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise SimulationError(f"--workers must be a positive integer, got {workers!r}")
    check_scheduler(scheduler)
    t_start = time.perf_counter()
    prep = prepared or prepare_campaign(plant, samples=samples, seed=seed)
    spec = prep.spec
    base = prep.base
    out = Path(out_dir) if out_dir else Path("out") / f"{base.design.name}_robustness"
    plan = _plan(prep)
    check_output_target(out, ours=_ours)
    if resume and not (_ckpt_dir(out) / "campaign.json").is_file():
        raise SimulationError(
            f"--resume: {out} holds no campaign to resume (no {_ckpt_dir(out) / 'campaign.json'}); "
            "give the -o folder of the interrupted campaign, or run without --resume")
    # the executor first: a scheduler that cannot be reached writes nothing
    ex = _executor(workers, scheduler)
    try:                # the executor is stopped on every way out, a Ctrl-C anywhere included
        out.mkdir(parents=True, exist_ok=True)
        done = _open_checkpoint(out, prep, len(plan), resume)
        pending = [p for p in plan if p[0] not in done]
        bar = Progress(spec.samples, "samples", enabled=progress)
        bar.begin(sum(len(r) for r in done.values()))
        lin_rate = None
        t_lin = 0.0
        sims = 0
        t_exec0 = time.perf_counter()
        remote = scheduler is not None
        try:
            jobs = []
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
                    lin = {k: (v[sl] if isinstance(v, np.ndarray) else v) for k, v in lin_all.items()}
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
                else:
                    recs = base.records(idx, vals, lin, res["raw"])
                _save_chunk(out, prep, cid, recs)
                done[cid] = recs
                sims += len(idx)
                bar.update(sum(len(r) for r in done.values()))
        except KeyboardInterrupt:
            bar.close()
            raise CampaignInterrupted(
                f"interrupted: {len(done)} of {len(plan)} chunks are saved in {_ckpt_dir(out)}; "
                "continue with --resume", signal_interrupt=True) from None
        except UdeDesignError:
            raise
        except Exception as exc:
            from concurrent.futures.process import BrokenProcessPool
            bar.close()
            if isinstance(exc, BrokenProcessPool):
                raise CampaignInterrupted(
                    f"a worker process died: {len(done)} of {len(plan)} chunks are saved in "
                    f"{_ckpt_dir(out)}; continue with --resume", signal_interrupt=False) from None
            raise
    finally:
        ex.stop()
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
    summary["answers"] = answers(prep, summary)
    boundary = linear_boundary(prep, records)
    worst = worst_trajectory(prep, records, summary["worst"])
    summary["seconds"] = time.perf_counter() - t_start
    doc = {"summary": summary, "linear_boundary": boundary, "samples": records}
    _write_json_pretty(out / "robustness.json", doc)
    meta_path = _ckpt_dir(out) / "campaign.json"
    _write_json(meta_path, {"settings_hash": prep.settings_hash, "chunks": len(plan),
                            "complete": True, "spec": spec.to_dict()})
    return CampaignResult(prepared=prep, out_dir=out, summary=summary, samples=records,
                          boundary=boundary, worst=worst)


def _write_json_pretty(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, allow_nan=False) + "\n")
    tmp.replace(path)


# ------------------------------------------------------------------ summary
def _stable(rec) -> bool:
    return rec["sim_verdict"] in ("converged", "bounded")


_RANK = {"unstable": 2, "bounded": 1, "converged": 0}


def worst_key(rec):
    """Order of badness: unstable > bounded > converged, then error, then peak |u|."""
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
        "stable_ci95": list(wilson(k, n)) if mc and n else None,
        "stable_ci95_method": "wilson" if mc else None,
        "stable_ci95_clopper_pearson": list(clopper_pearson(k, n)) if mc and n else None,
        "linear_judged": len(judged),
        "linear_stable_fraction": lin_k / len(judged) if judged else None,
        "disagreements": {"count": len(a) + len(b), "linear_stable_sim_unstable": len(a),
                          "linear_unstable_sim_stable": len(b),
                          "indices": sorted(a + b)[:50]},
        "sim_verdicts": {v: sum(r["sim_verdict"] == v for r in records)
                         for v in ("converged", "bounded", "unstable")},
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
