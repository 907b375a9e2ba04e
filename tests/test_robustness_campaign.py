"""Campaigns: determinism across workers and Dask, checkpoints and resume, the verb's rules."""

import json
import math
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import robustness_plants as rp
from ude_design.cli import main
from ude_design.sim.robustness.campaign import run_campaign
from ude_design.sim.robustness.draws import sample_values, unit
from ude_design.sim.robustness.spec import campaign_from_table
from ude_design.sim.robustness.stats import clopper_pearson, wilson
from ude_design.model.plantfile import load_plant_file

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}

MC = """
[robustness]
seed = 3
samples = 40
[robustness.parameters]
b = { min = 0.5, max = 4.0 }
[robustness.effects]
delay = { min = 0.0, max = 0.006, step = 0.002 }
noise = 0.0002
"""


def _without_progress(err: str) -> list:
    """stderr's lines without the plain progress lines a campaign writes off a terminal."""
    return [ln for ln in err.strip().splitlines() if not ln.startswith(("samples ", "scan "))]


def _samples(out):
    return json.loads((Path(out) / "robustness.json").read_text())["samples"]


@pytest.fixture(scope="module")
def mc_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("mc")
    return rp.write(d, rp.DOUBLE_INTEGRATOR, MC)


@pytest.fixture(scope="module")
def reference_run(mc_file, tmp_path_factory):
    warnings.simplefilter("ignore")
    out = tmp_path_factory.mktemp("ref") / "o"
    return run_campaign(str(mc_file), out, workers=1)


def test_records_hold_both_verdicts_and_no_timings(reference_run):
    r = reference_run
    assert len(r.samples) == 40 and [s["index"] for s in r.samples] == list(range(40))
    keys = {"index", "parameters", "linear_stable", "linear", "sim_verdict",
            "equilibrium_input", "saturated_percent",
            "max_abs_error_after_transient", "rms_error", "peak_abs_u", "diverged_at_s"}
    for s in r.samples:
        assert set(s) == keys
        assert set(s["parameters"]) == {"b", "delay", "noise"}
        assert s["parameters"]["delay"] in (0.0, 0.002, 0.004, 0.006)
        assert s["sim_verdict"] in ("converged", "bounded", "limit_cycle", "unstable")
        assert s["linear_stable"] in (True, False)          # whole-sample delays: judged
        assert s["equilibrium_input"] is None               # no saturation: not solved
    sm = r.summary
    k = sum(s["sim_verdict"] in ("converged", "bounded") for s in r.samples)
    assert sm["stable"] == k and sm["stable_fraction"] == k / 40
    assert sm["stable_ci95"] == pytest.approx(list(wilson(k, 40)))
    dis = [s for s in r.samples if s["linear_stable"] != (s["sim_verdict"] in ("converged", "bounded"))]
    assert sm["disagreements"]["count"] == len(dis)
    assert sm["worst"]["index"] in range(40)


def test_same_records_with_two_workers(mc_file, reference_run, tmp_path):
    warnings.simplefilter("ignore")
    r2 = run_campaign(str(mc_file), tmp_path / "o2", workers=2)
    assert r2.samples == reference_run.samples
    assert _samples(tmp_path / "o2") == _samples(reference_run.out_dir)


@pytest.mark.slow
def test_same_records_on_a_local_dask_cluster(mc_file, reference_run, tmp_path):
    pytest.importorskip("distributed")
    warnings.simplefilter("ignore")
    r3 = run_campaign(str(mc_file), tmp_path / "o3", workers=2, scheduler="dask")
    assert r3.samples == reference_run.samples


def test_draws_depend_on_the_sample_index_only(mc_file):
    pf = load_plant_file(str(mc_file))
    spec = campaign_from_table(pf.robustness, pf)
    all_ = sample_values(spec, np.arange(40))
    part = sample_values(spec, np.array([37, 3, 11]))
    for k in all_:
        np.testing.assert_array_equal(part[k], all_[k][[37, 3, 11]])
    u = unit(3, np.arange(20000), 0)
    assert 0.0 <= u.min() and u.max() < 1.0 and abs(u.mean() - 0.5) < 0.01


def test_intervals_against_their_closed_forms():
    """The intervals (scipy's binomtest) against their formulas written here: Wilson's
    score interval, and Clopper-Pearson from the beta quantiles, whose ends at k = 0 and
    k = n are 1 - (a/2)^(1/n) and (a/2)^(1/n) (a = 0.05)."""
    from scipy.stats import beta, norm
    z = float(norm.ppf(0.975))
    for k, n in ((0, 10), (3, 10), (37, 40), (40, 40), (512, 1000)):
        p = k / n
        den = 1 + z * z / n
        centre, half = (p + z * z / (2 * n)) / den, z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
        assert wilson(k, n) == pytest.approx((max(0.0, centre - half), min(1.0, centre + half)),
                                             abs=1e-12)
        lo = 0.0 if k == 0 else float(beta.ppf(0.025, k, n - k + 1))
        hi = 1.0 if k == n else float(beta.ppf(0.975, k + 1, n - k))
        assert clopper_pearson(k, n) == pytest.approx((lo, hi), abs=1e-10)
    assert clopper_pearson(0, 10)[1] == pytest.approx(1 - 0.025 ** 0.1, abs=1e-12)
    assert clopper_pearson(40, 40)[0] == pytest.approx(0.025 ** (1 / 40), abs=1e-12)


def test_resume_refuses_other_settings_and_unfinished_folders(mc_file, tmp_path, capsys):
    warnings.simplefilter("ignore")
    out = tmp_path / "o"
    run_campaign(str(mc_file), out, workers=1)
    meta = out / "checkpoint" / "campaign.json"
    body = json.loads(meta.read_text())
    body["complete"] = False
    meta.write_text(json.dumps(body))
    assert main(["robustness", str(mc_file), "-o", str(out), "--seed", "4", "--resume"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "settings" in err[0]
    assert main(["robustness", str(mc_file), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--resume" in err[0]
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert main(["robustness", str(mc_file), "-o", str(foreign)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert (foreign / "notes.txt").read_text() == "mine" and len(list(foreign.iterdir())) == 1


@pytest.fixture(scope="module")
def big(tmp_path_factory):
    """A campaign long enough to interrupt (3000 samples of 20 s), and its uninterrupted records."""
    warnings.simplefilter("ignore")
    d = tmp_path_factory.mktemp("big")
    table = MC.replace("samples = 40", "samples = 3000")
    plant = rp.write(d, rp.DOUBLE_INTEGRATOR.replace("duration = 2.0", "duration = 20.0"), table)
    return plant, run_campaign(str(plant), d / "ref", workers=2).samples


def _ctrl_c_as_at_a_terminal():
    """In the child: SIGINT delivered and handled as at a terminal, whatever the test runner's
    own mask and dispositions (a runner may start the suite with SIGINT blocked or ignored,
    and both are inherited across exec)."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
def test_resume_after_sigint_ends_with_the_uninterrupted_records(big, tmp_path):
    plant, ref = big
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "ude_design.cli", "robustness", str(plant), "-o", str(out),
           "--workers", "2"]
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True, text=True, preexec_fn=_ctrl_c_as_at_a_terminal)
    # until the first chunk is written (a hang is caught by the test's timeout)
    while proc.poll() is None and not list((out / "checkpoint").glob("chunk-*.json")):
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGINT)           # Ctrl-C: the whole process group
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    lines = _without_progress(err)
    assert len(lines) == 1 and lines[0].startswith("error: interrupted") and "--resume" in lines[0]
    kept = sorted((out / "checkpoint").glob("chunk-*.json"))
    assert 0 < len(kept) < 24                    # 3000 samples: 24 chunks of 125
    assert not (out / "robustness.json").exists()
    done = subprocess.run(cmd + ["--resume", "--json"], env=ENV, capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""                     # no progress bar off a terminal
    summary = json.loads(done.stdout)
    assert summary["samples"] == 3000 and summary["simulated_this_run"] < 3000
    assert _samples(out) == ref


BAD = {
    "unknown parameter": ("[robustness.parameters]\nq = { min = 0.0, max = 1.0 }", "'q'"),
    "min > max": ("[robustness.parameters]\nb = { min = 2.0, max = 1.0 }", "min 2 > max 1"),
    "points < 2": ("[robustness.grid]\nb = { min = 1.0, max = 2.0, points = 1 }", "points"),
    "negative std": ("[robustness.parameters]\nb = { mean = 2.0, std = -0.1 }", "std"),
    "negative delay": ("[robustness.parameters]\nb = { min = 1.0, max = 2.0 }\n"
                       "[robustness.effects]\ndelay = -0.001", "delay must be >= 0"),
    "unknown key": ("foo = 1\n[robustness.parameters]\nb = { min = 1.0, max = 2.0 }", "foo"),
    "unknown effect": ("[robustness.effects]\njitter = 0.1", "jitter"),
    "three axes": ("[robustness.grid]\nb = { min = 1.0, max = 2.0, points = 2 }\n"
                   "tau = { min = 0.01, max = 0.02, points = 2 }\n"
                   "b_ratio = { min = 0.5, max = 1.0, points = 2 }", "one or two axes"),
    "MC and grid": ("[robustness.parameters]\nb = { min = 1.0, max = 2.0 }\n[robustness.grid]\n"
                    "tau = { min = 0.01, max = 0.02, points = 2 }", "not both"),
    "nothing varies": ("[robustness.effects]\nnoise = 0.01", "nothing varies"),
    "nominal case": ("case = \"nominal\"\n[robustness.parameters]\nb = { min = 1.0, max = 2.0 }",
                     "nominal plant"),
    "unknown case": ("case = \"nope\"\n[robustness.parameters]\nb = { min = 1.0, max = 2.0 }", "nope"),
    "b_ratio <= 0": ("[robustness.grid]\nb_ratio = { min = 0.0, max = 2.0, points = 3 }", "b_ratio"),
    "log scale from 0": ("[robustness.grid]\nb = { min = 0.0, max = 2.0, points = 3, scale = \"log\" }",
                         "log"),
    "knob in MC": ("[robustness.parameters]\ntau = { min = 0.01, max = 0.02 }", "design knob"),
    "bad samples": ("samples = 0\n[robustness.parameters]\nb = { min = 1.0, max = 2.0 }", "samples"),
    "mixed distribution": ("[robustness.parameters]\nb = { min = 1.0, max = 2.0, std = 0.1 }",
                           "got { min = 1.0, max = 2.0, std = 0.1 }"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_tables_get_one_error_line(tmp_path, capsys, case):
    table, needle = BAD[case]
    p = rp.write(tmp_path, rp.DOUBLE_INTEGRATOR, "[robustness]\n" + table)
    out = tmp_path / "out"
    assert main(["robustness", str(p), "-o", str(out)]) == 2
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), cap.err
    assert needle in lines[0]
    assert "Traceback" not in cap.err and not out.exists()


@pytest.mark.parametrize("args, needle", [(["--workers", "0"], "--workers"),
                                          (["--samples", "x"], "--samples"),
                                          (["--seed", "-1"], "--seed"),
                                          (["--scheduler", "mpi"], "--scheduler")])
def test_bad_options_get_one_error_line(mc_file, tmp_path, capsys, args, needle):
    assert main(["robustness", str(mc_file), "-o", str(tmp_path / "o"), *args]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0]



def test_resume_without_a_campaign_is_refused_and_writes_nothing(mc_file, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    for out in (tmp_path / "missing", empty):
        assert main(["robustness", str(mc_file), "-o", str(out), "--resume"]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: --resume:") and "no campaign" in lines[0]
        assert str(out) in lines[0]
    assert not (tmp_path / "missing").exists() and list(empty.iterdir()) == []


@pytest.mark.slow
def test_an_unreachable_scheduler_writes_nothing(mc_file, tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    import socket
    import ude_design.sim.robustness.campaign as campaign_mod
    # Dask retries a refused connection until its timeout: 1 s instead of the 10 s
    # default is as much "nothing answers" (the default is documented, not tested here)
    monkeypatch.setattr(campaign_mod, "CONNECT_TIMEOUT", 1.0)
    with socket.socket() as sk:                  # a port nothing listens on
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    out = tmp_path / "o"
    assert main(["robustness", str(mc_file), "-o", str(out), "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "cannot connect" in lines[0]
    assert not out.exists()                      # no checkpoint that would ask for --resume

def test_a_plant_file_without_a_table_is_refused(tmp_path, capsys):
    p = tmp_path / "p.toml"
    p.write_text(rp.DOUBLE_INTEGRATOR)
    assert main(["robustness", str(p), "-o", str(tmp_path / "o")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "no [robustness] table" in lines[0]
    assert not (tmp_path / "o").exists()


def test_progress_off_a_terminal_is_plain_lines_at_each_tenth():
    import io
    from ude_design.sim.robustness.progress import Progress
    stream = io.StringIO()                       # not a terminal
    bar = Progress(200, "samples", stream=stream)
    bar.begin(0)
    for k in range(1, 201):
        bar.update(k)
    bar.close()
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue()
    assert [ln.split(" (")[0] for ln in lines] == [f"samples {20 * j}/200" for j in range(1, 11)]
    resumed = io.StringIO()                      # a resumed run says where it starts
    Progress(200, "samples", stream=resumed).begin(50)
    assert resumed.getvalue().split(" (")[0] == "samples 50/200"
    quiet = io.StringIO()
    Progress(10, enabled=False, stream=quiet).update(10)
    assert quiet.getvalue() == ""


@pytest.mark.slow
def test_progress_bar_only_on_a_terminal(mc_file, tmp_path, monkeypatch):
    import pty
    master, slave = pty.openpty()
    term = os.fdopen(slave, "w")
    monkeypatch.setattr(sys, "stderr", term)
    assert sys.stderr.isatty()
    assert main(["robustness", str(mc_file), "-o", str(tmp_path / "o"), "--workers", "1"]) == 0
    term.flush()
    os.set_blocking(master, False)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:
            break
        if not data:
            break
        chunks.append(data)
    monkeypatch.undo()
    term.close()
    os.close(master)
    bar = b"".join(chunks).decode()
    assert "samples 40/40 100.0%" in bar and "/s" in bar and "ETA" in bar


@pytest.mark.slow
def test_joins_a_running_dask_scheduler(mc_file, reference_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    import logging
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=logging.ERROR,
                                  host="127.0.0.1") as cluster:
        addr = cluster.scheduler_address
        assert addr.startswith("tcp://127.0.0.1:")
        r = run_campaign(str(mc_file), tmp_path / "o", scheduler=addr)
    assert r.samples == reference_run.samples


def _children(pid):
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(p) for p in text.split()]


@pytest.mark.slow
def test_a_killed_worker_keeps_the_finished_chunks(big, tmp_path):
    plant, ref = big
    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "ude_design.cli", "robustness", str(plant), "-o", str(out),
           "--workers", "2"]
    proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # until the first chunk is written (a hang is caught by the test's timeout)
    while proc.poll() is None and not list((out / "checkpoint").glob("chunk-*.json")):
        time.sleep(0.01)
    kids = _children(proc.pid)
    assert kids
    os.kill(kids[0], signal.SIGKILL)             # one worker process, by its id
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err
    lines = _without_progress(err)
    assert len(lines) == 1 and "worker process died" in lines[0] and "--resume" in lines[0]
    assert list((out / "checkpoint").glob("chunk-*.json"))
    done = subprocess.run(cmd + ["--resume"], env=ENV, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    # off a terminal: plain progress lines, no bar (no carriage return)
    assert "\r" not in done.stderr
    assert all(ln.startswith(("samples ", "scan ")) for ln in done.stderr.splitlines()), done.stderr
    assert "samples 3000/3000 (100 %)" in done.stderr
    assert _samples(out) == ref


def test_summary_says_why_no_sample_has_a_linear_verdict(tmp_path, capsys):
    """Every delay drawn from a continuous range is a fraction of a sample: no sample gets
    a linear verdict, and the summary says why instead of "stable n/a of 0 judged"."""
    table = ('[robustness]\nseed = 2\nsamples = 12\n[robustness.parameters]\n'
             'b = { min = 1.5, max = 2.5 }\n[robustness.effects]\n'
             'delay = { min = 0.0001, max = 0.0019 }\n')
    p = rp.write(tmp_path, rp.DOUBLE_INTEGRATOR, table)
    assert main(["robustness", str(p), "-o", str(tmp_path / "o"), "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "linear verdict: no sample judged" in out and "of 0 judged" not in out
    doc = json.loads((tmp_path / "o" / "robustness.json").read_text())
    assert doc["summary"]["linear_judged"] == 0
    assert all("not a whole number of samples" in r["linear"]["note"] for r in doc["samples"])


def test_a_local_cluster_is_closed_when_its_client_fails(monkeypatch):
    distributed = pytest.importorskip("distributed")
    from ude_design.sim.robustness import campaign
    closed = []

    class Cluster:
        def __init__(self, **kwargs):
            pass

        def close(self):
            closed.append(True)

    def failing_client(*args, **kwargs):
        raise RuntimeError("client refused")

    monkeypatch.setattr(distributed, "LocalCluster", Cluster)
    monkeypatch.setattr(distributed, "Client", failing_client)
    with pytest.raises(RuntimeError, match="client refused"):
        campaign._executor(2, "dask")
    assert closed == [True]
