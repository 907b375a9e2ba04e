"""``ude-design tune`` (docs/tune.md): the result's constraints judged by the project's own loop
linearisation (not the search's model), the front, the plant file's copy, the errors.

The tuned case is a small plant written here (a second-order plant with a destabilising
stiffness, an ESO, a short run), so that the search takes seconds.
"""

from __future__ import annotations

import json
from pathlib import Path
import math
import tomllib
import warnings
from types import SimpleNamespace

import numpy as np
import pytest

from ude_design.cli import main
from ude_design.errors import OutputError, TuneError
from ude_design.tune import tune, tune_settings
from ude_design.tune.output import edit_design_table, toml_value, write_plant
from ude_design.tune.search import pareto_front
from ude_design.tune.knobs import observer_poles, spread_poles

PLANT = """\
# a second-order plant: stiffness a (unstable for a > 0), input gain b
name = "spring"
description = "x'' = a x - 0.5 x' + b u"

[plant]
states = ["x", "v"]
inputs = ["u"]
outputs = ["x"]

[plant.dynamics]
x = "v"
v = "a*x - 0.5*v + b*u"

[plant.nominal]
a = 1.0
b = 1.0

[plant.true]   # time-invariant: the true-plant loop is judged too
a = 2.0
b = 1.3

# the design to tune
[design]
structure = "observer_iol_eso"   # an extended-state observer
outer = { poles = [-4.0, -5.0] }
observer = { bandwidth = 60.0 }
sample_time = 0.002
discretization = "euler"

[design.checks]
gain_margin_db = 6.0

[simulation]
duration = 1.5
reference = { preset = "step", amplitude = 0.2 }
initial_state = { x = 0.0, v = 0.0 }
transient = 1.0

[robustness]
samples = 10

[robustness.parameters]
b_ratio = { min = 0.6, max = 1.6 }

[robustness.effects]
delay = { min = 0.0, max = 0.004, step = 0.002 }
"""


@pytest.fixture(scope="module")
def spring(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tune")
    path = folder / "spring.toml"
    path.write_text(PLANT, encoding="utf-8")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = tune(path)
    return path, res


# ------------------------------------------------------------------ the result
def _design_of(path, table):
    from ude_design.design.load import design_of
    from ude_design.model.plantfile import load_plant_file
    pf = load_plant_file(path)
    from dataclasses import replace
    return design_of(replace(pf, design=table))


@pytest.mark.slow
def test_result_meets_the_constraints_by_the_stability_stage(spring):
    """The tuned design, designed again from its table and judged by analyze_stability (the
    loop linearisation of the stability stage) and loop_verdict, meets every default check on
    the sampled loop, the noise cap, and the [robustness] interval and delay."""
    from ude_design.design import stability as S
    path, res = spring
    assert res.feasible
    d = _design_of(path, res.design)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        st = S.analyze_stability(d)
    T = d.sample_time
    assert st.stable["discrete_nominal_plant"] and st.stable["discrete_true_plant"]
    mats = st.matrices
    for ctrl, plant, z in ((mats["controller_nominal"], mats["plant_nominal"],
                            st.discrete_nominal_plant),
                           (mats["controller_true"], mats["plant_true"], st.discrete_true_plant)):
        m = S._margins_sampled(ctrl, plant, T, d.discretization)
        assert m["gain_db"] is None or m["gain_db"] >= 6.0
        assert m["gain_reduction_db"] is None or m["gain_reduction_db"] >= 6.0
        assert m["phase_deg"] is None or abs(m["phase_deg"]) >= 30.0
        assert m["delay_s"] is None or m["delay_s"] >= 2 * T
        # damping of the sampled eigenvalues mapped to the s-plane, computed here
        s = [np.log(complex(v)) / T for v in z if abs(v) > 1e-12]
        damp = [-x.real / abs(x) for x in s if abs(x.imag) > 1e-9 * abs(x)]
        assert min(damp, default=1.0) >= 0.2
    m_nom = S._margins_sampled(mats["controller_nominal"], mats["plant_nominal"], T,
                               d.discretization)
    assert m_nom["noise_gain"] <= res.noise_gain_max * (1 + 1e-9)
    # [robustness]: b_ratio 0.6 .. 1.6 each alone, and a delay of 2 samples, by loop_verdict
    # (true plant, its input matrix scaled; the campaign's scans are what the search used)
    b_true = 1.3
    for k in np.linspace(0.6, 1.6, 11):
        v = S.loop_verdict(d, input_scale=k / b_true)
        assert v.discrete, k
    assert S.loop_verdict(d, delay_samples=2).discrete


def test_result_is_no_worse_than_the_start_and_numbers_agree(spring):
    path, res = spring
    # the default noise cap is the start's sampled noise gain
    assert res.noise_gain_max == pytest.approx(res.before["noise_gain"], rel=1e-12)
    assert res.after["tracking"] <= res.before["tracking"] * (1 + 1e-9) or \
        not res.before["feasible"]
    # the JSON of the issue
    d = res.to_dict()
    for key in ("schema", "design", "before", "after", "front", "evaluations", "seconds"):
        assert key in d
    json.dumps(d, allow_nan=False)
    assert all({"tracking", "noise_gain"} <= set(f) for f in d["front"])
    # and it validates against its schema (docs/schemas/tune.schema.json)
    from schema_check import errors
    from ude_design.jsonout import document
    schema = json.loads((Path(__file__).resolve().parents[1] / "docs" / "schemas"
                         / "tune.schema.json").read_text())
    assert not errors(document("tune", d), schema)


def test_front_is_a_front(spring):
    """No point of the front is dominated by another of its points, and every simulated
    feasible point is dominated by (or on) the front: checked by brute force here."""
    _, res = spring
    pts = [(f["tracking"], f["noise_gain"]) for f in res.front]
    assert len(pts) >= 2
    for i, (t, n) in enumerate(pts):
        for j, (t2, n2) in enumerate(pts):
            if i != j:
                assert not (t2 <= t and n2 <= n and (t2 < t or n2 < n)), (pts[i], pts[j])
    for t, n, _, feas in res.points:
        if feas and t is not None and math.isfinite(t):
            assert any(ft <= t * (1 + 1e-12) and fn <= n * (1 + 1e-12) for ft, fn in pts)


def test_pareto_front_by_brute_force():
    rng = np.random.default_rng(3)
    evals = [SimpleNamespace(feasible=bool(rng.random() > 0.2), simulated=True,
                             tracking=float(rng.random()), noise_gain=float(rng.random()))
             for _ in range(60)]
    front = pareto_front(evals)
    ok = [e for e in evals if e.feasible]
    expected = {id(e) for e in ok
                if not any(o.tracking <= e.tracking and o.noise_gain <= e.noise_gain and o is not e
                           for o in ok)}
    assert {id(e) for e in front} == expected
    assert [e.noise_gain for e in front] == sorted(e.noise_gain for e in front)


# ------------------------------------------------------------------ knobs
def test_observer_poles_polynomial():
    """(s^2 + 2 zeta w s + w^2)(s + w): coefficients compared, not the roots."""
    for zeta in (0.7, 1.0, 1.3):
        poles = observer_poles(50.0, zeta, 3)
        roots = [complex(p[0], p[1]) if isinstance(p, list) else complex(p) for p in poles]
        got = np.real(np.poly(roots))
        want = np.polymul([1.0, 2 * zeta * 50.0, 2500.0], [1.0, 50.0])
        assert np.allclose(got, want, rtol=1e-5)      # 6 significant digits written
    assert spread_poles(10.0, 2.0, 3) == [-5.0, -10.0, -20.0]


# ------------------------------------------------------------------ the plant file's copy
def _outside_design(text):
    lines = text.splitlines(keepends=True)
    start = next(i for i, ln in enumerate(lines) if ln.strip() == "[design]")
    end = next(i for i in range(start + 1, len(lines)) if lines[i].lstrip().startswith("["))
    return "".join(lines[:start]), "".join(lines[end:])


def test_edit_keeps_every_other_byte():
    new = {"structure": "observer_iol_eso", "outer": {"poles": [-4.0, -5.0]},
           "observer": {"poles": [-30.0, -60.0, -120.0]}, "sample_time": 0.002,
           "discretization": "euler", "observer_form": "predictive"}
    out = edit_design_table(PLANT, new)
    assert _outside_design(out) == _outside_design(PLANT)
    doc = tomllib.loads(out)
    assert doc["design"]["observer"] == {"poles": [-30.0, -60.0, -120.0]}
    assert doc["design"]["observer_form"] == "predictive"
    assert doc["design"]["checks"] == {"gain_margin_db": 6.0}
    # the comment of an edited line stays
    assert 'structure = "observer_iol_eso"   # an extended-state observer' in out
    # a multi-line value replaced whole
    text = PLANT.replace("observer = { bandwidth = 60.0 }", "observer = { poles = [\n  -60.0,\n"
                         "  -60.0,\n  -60.0,\n] }")
    out2 = edit_design_table(text, new)
    assert tomllib.loads(out2)["design"]["observer"] == {"poles": [-30.0, -60.0, -120.0]}
    assert _outside_design(out2) == _outside_design(text)


def test_edit_keeps_crlf_and_removes_a_key():
    text = PLANT.replace("\n", "\r\n")
    new = {"structure": "observer_iol_eso", "outer": {"poles": [-4.0, -5.0]},
           "observer": {"bandwidth": 80.0}, "sample_time": 0.002}
    out = edit_design_table(text, new)
    assert _outside_design(out) == _outside_design(text)
    assert "\n" not in out.replace("\r\n", "")
    assert "discretization" not in tomllib.loads(out)["design"]


def test_write_plant_copy(spring, tmp_path):
    path, res = spring
    dest = tmp_path / "tuned.toml"
    res.write_plant(dest)
    text, new = path.read_text(), dest.read_bytes().decode()
    assert _outside_design(new) == _outside_design(text)
    doc = tomllib.loads(new)
    got = {k: v for k, v in doc["design"].items() if k != "checks"}
    assert got == {k: v for k, v in res.design.items() if k != "checks"}
    with pytest.raises(OutputError, match="exists"):
        res.write_plant(dest)
    with pytest.raises(OutputError, match="plant file itself"):
        write_plant(SimpleNamespace(source=str(path), design=res.design), path, force=True)


def test_toml_values():
    assert toml_value(1e-05) == "1e-05"
    assert toml_value(2.0) == "2.0"
    assert toml_value([[-1.5, 2.0], -3]) == "[[-1.5, 2.0], -3]"
    assert tomllib.loads("x = " + toml_value({"a": "q\"x", "b": [1.0]}))["x"] == {"a": 'q"x',
                                                                                  "b": [1.0]}


# ------------------------------------------------------------------ errors
@pytest.mark.parametrize("table, match", [
    ({"goal": "fast"}, "goal must be one of"),
    ({"noise_gain_max": -1.0}, "noise_gain_max must be a positive"),
    ({"noise_gain_max": True}, "noise_gain_max must be a positive"),
    ({"sample_times": []}, "sample_times must be a non-empty list"),
    ({"sample_times": [0.001, 0.001]}, "twice"),
    ({"sample_times": [1e9]}, "is not a sample time"),
    ({"discretizations": ["bilinear"]}, "is not a method"),
    ({"observer_forms": ["future"]}, "is not a form"),
    ({"budget": 3}, "unknown key"),
])
def test_bad_tune_table(table, match):
    with pytest.raises(TuneError, match=match):
        tune_settings(table)


def test_tune_table_accepted():
    s = tune_settings({"goal": "balanced", "noise_gain_max": 100, "sample_times": [0.002],
                       "discretizations": ["exact"], "observer_forms": ["current"]})
    assert (s.goal, s.noise_gain_max, s.sample_times, s.discretizations, s.observer_forms) == \
        ("balanced", 100.0, (0.002,), ("exact",), ("current",))


def _cli(args, capsys):
    rc = main(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_cli_refuses_iol(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "spring.toml"
    path.write_text(PLANT)
    rc, out, err = _cli(["tune", str(path), "--structure", "iol"], capsys)
    assert rc == 2 and "nothing to tune" in err and "Traceback" not in err
    assert err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spring.toml"]


def test_cli_bad_tune_table(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "spring.toml"
    path.write_text(PLANT + '\n[tune]\ndiscretizations = ["bilinear"]\n')
    rc, out, err = _cli(["tune", str(path)], capsys)
    assert rc == 2 and "[tune].discretizations" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spring.toml"]


def test_budget_cpu_without_toolchain(tmp_path, capsys, monkeypatch):
    import ude_design.target.cross as cross
    monkeypatch.setattr(cross, "find_toolchain", lambda: None)
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "spring.toml"
    path.write_text(PLANT)
    rc, out, err = _cli(["tune", str(path), "--budget-cpu", "20", "--board", "mps2-an386"], capsys)
    assert rc == 2 and "arm-none-eabi-gcc" in err and "install" in err
    with pytest.raises(TuneError, match="needs --board"):
        tune(path, budget_cpu=20.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spring.toml"]


# ------------------------------------------------------------------ the remedy's cost
def test_remedy_states_its_cost_with_the_tracking_bandwidth():
    """The DC motor's fragile design: the remedy's message gives the linear tracking
    bandwidth of both designs; each is where |1/(1 + L(jw))| reaches 1/sqrt(2), checked
    here with python-control's own frequency response of the loop at the plant input."""
    import control
    from ude_design.design import stability as S
    from ude_design.design.equilibrium import ControllerFunctions, loop_equilibrium
    from ude_design.pipeline import load_design
    pf, d, st = load_design("examples/dc_motor.toml")
    rem = st.remedy
    assert rem is not None
    bw = rem["tracking_bandwidth"]
    assert bw["remedy"] and bw["design"]
    assert f"{bw['remedy']:.3g} rad/s against {bw['design']:.3g} now" in rem["message"]
    assert "ude-design tune" in rem["message"]
    ctrl, plant = st.matrices["controller_nominal"], st.matrices["plant_nominal"]
    L = S.loop_at_input(ctrl, plant, 0)
    for w, ok in ((bw["design"], True), (bw["design"] * 0.9, False)):
        s_mag = abs(1.0 / (1.0 + complex(control.evalfr(L, 1j * w))))
        if ok:
            assert s_mag == pytest.approx(1.0 / math.sqrt(2.0), rel=1e-6)
        else:
            assert s_mag < 1.0 / math.sqrt(2.0)


def test_run_quotes_the_simulated_tracking_beside_the_remedy():
    from ude_design.verdict import _remedy_with_tracking
    met = {"case": "main", "max_abs_error_after_transient": 0.0123, "output_units": ["rad"]}
    sc = SimpleNamespace(expect=None)
    text = _remedy_with_tracking("remedy: the observer-UDE interaction ...", [(sc, met, None)])
    assert text.endswith("case main tracks to max|e| 0.0123 rad after the transient (simulated), "
                         "which a slower estimator puts at risk")
    assert _remedy_with_tracking("gain margin 1 dB is under 6 dB", [(sc, met, None)]) == \
        "gain margin 1 dB is under 6 dB"


# ------------------------------------------------------------------ knobs per structure
@pytest.mark.parametrize("structure, extra, knobs", [
    ("observer_iol_eso", {}, ["bandwidth", "spread"]),
    ("observer_iol_udem", {}, ["bandwidth", "spread"]),        # default: implemented poles
    ("observer_iol_udem", {"observer": {"poles": [-30.0, -50.0]}, "ude": {"tau": 0.02}},
     ["observer_bandwidth", "observer_damping", "tau"]),
    ("iol_ude", {"ude": {"tau": 0.02}}, ["tau", "order"]),
    ("iol_udem", {"ude": {"tau": 0.02}}, ["tau", "order"]),
    ("iol_tdc", {}, ["sample_time"]),
])
def test_knobs_per_structure(tmp_path, structure, extra, knobs):
    """Each structure's knobs (docs/tune.md); the table at the start designs the start, and
    a moved knob lands in the table as docs/tune.md defines it."""
    from ude_design.design.load import analysis_of
    from ude_design.model.plantfile import load_plant_file, thaw
    from ude_design.tune.evaluator import Evaluator
    from ude_design.tune.knobs import knob_space
    path = tmp_path / "spring.toml"
    path.write_text(PLANT)
    pf = load_plant_file(path)
    table = {k: v for k, v in thaw(pf.design).items() if k not in ("observer",)}
    table.update(structure=structure, **extra)
    ev = Evaluator(pf, analysis_of(pf), robustness=False)
    d = ev.design(table)
    space = knob_space(d, table, tune_settings({}))
    assert [k.name for k in space.continuous + space.categorical] == knobs
    d0 = ev.design(space.table({}))
    if d.observer_requested:
        assert [complex(p) for p in d0.observer_requested[0]] == \
            pytest.approx([complex(p) for p in d.observer_requested[0]], rel=1e-5)
    assert d0.tau == pytest.approx(d.tau, rel=1e-5) and d0.sample_time == d.sample_time
    k = space.continuous[0]
    t = space.table({k.label: k.hi})
    if k.name == "sample_time":
        assert t["sample_time"] == pytest.approx(k.hi, rel=1e-6)
    elif k.name == "tau":
        assert t["ude"]["tau"] == pytest.approx(k.hi, rel=1e-6)
    else:
        poles = next(iter(t["observer"].values()))
        mags = [abs(complex(*p)) if isinstance(p, list) else abs(p) for p in poles]
        assert np.prod(mags) ** (1 / len(mags)) == pytest.approx(k.hi, rel=1e-5)


def test_iol_has_nothing_to_tune(tmp_path):
    from ude_design.design.load import analysis_of
    from ude_design.model.plantfile import load_plant_file, thaw
    from ude_design.tune.evaluator import Evaluator
    from ude_design.tune.knobs import knob_space
    path = tmp_path / "spring.toml"
    path.write_text(PLANT)
    pf = load_plant_file(path)
    table = {k: v for k, v in thaw(pf.design).items() if k != "observer"}
    table["structure"] = "iol"
    d = Evaluator(pf, analysis_of(pf), robustness=False).design(table)
    with pytest.raises(TuneError, match="nothing to tune"):
        knob_space(d, table, tune_settings({}))
    table.update(structure="iol_ude", ude={"tau": 0.02})
    d = Evaluator(pf, analysis_of(pf), robustness=False).design(table)
    with pytest.raises(TuneError, match="observer_forms: iol_ude has no observer"):
        knob_space(d, table, tune_settings({"observer_forms": ["current"]}))
    table.update(structure="iol_tdc")
    table.pop("ude")
    d = Evaluator(pf, analysis_of(pf), robustness=False).design(table)
    with pytest.raises(TuneError, match="Euler by definition"):
        knob_space(d, table, tune_settings({"discretizations": ["exact"]}))


@pytest.mark.arm
@pytest.mark.slow
def test_budget_cpu_picks_a_longer_sample_time(tmp_path):
    """A CPU budget below the start's load, with a longer sample time among the candidates:
    the result runs at that sample time, and the target's own PIL timing of the tuned design
    is within the budget."""
    from ude_design.target.cross import find_toolchain
    if find_toolchain() is None:
        pytest.skip("needs the Arm cross tools and QEMU")
    from ude_design.sim.scenario import scenario_from_table
    from ude_design.verify.pil import pil_verify
    path = tmp_path / "spring.toml"
    path.write_text(PLANT + "\n[tune]\nsample_times = [0.004]\n")
    from ude_design.model.plantfile import load_plant_file
    pf = load_plant_file(path)
    sc = scenario_from_table(pf.simulation, pf.plant)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        load0 = pil_verify(_design_of(path, dict(pf.design)), sc, samples=64,
                           board="mps2-an386").timing.cpu_load_percent
        budget = 0.75 * load0
        res = tune(path, budget_cpu=budget, board="mps2-an386")
    assert res.feasible and res.design["sample_time"] == 0.004
    assert res.before["violations"]["cpu_load"]["value"] == pytest.approx(load0, rel=1e-9)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = pil_verify(_design_of(path, res.design), sc, samples=64, board="mps2-an386").timing
    assert t.cpu_load_percent <= budget


def _fake_tune(res):
    """A stand-in for ``tune`` that reports the stages the search goes through (grid 1..3,
    simulate 1..2, check) and returns an already tuned result: the CLI's progress lines are
    judged without a second search."""
    def fake(plant, *, progress=None, **kwargs):
        best = SimpleNamespace(tracking=0.5, noise_gain=20.0)
        calls = [("start", 0, 1, None)] + [("grid", i, 3, None) for i in (1, 2, 3)] + \
            [("simulate", i, 2, best) for i in (1, 2)] + [("check", 1, 1, best)]
        for c in calls:
            if progress is not None:
                progress(*c)
        return res
    return fake


@pytest.mark.parametrize("flags", [[], ["-q"], ["--json"]])
def test_cli_progress_on_stderr(spring, tmp_path, capsys, monkeypatch, flags):
    """Progress goes to stderr while the search works (not a terminal here: the first and the
    last line of each stage, the best so far once there is one); ``-q`` and ``--json`` print
    none, and ``--json``'s stdout is the JSON document alone."""
    import ude_design.tune as tune_pkg
    path, res = spring
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(tune_pkg, "tune", _fake_tune(res))
    rc, out, err = _cli(["tune", str(path), "--figure", str(tmp_path / "f.svg"), *flags], capsys)
    assert rc == 0
    if flags:
        assert err == ""
        if flags == ["--json"]:
            assert json.loads(out)["schema"] == "ude-design/tune/1"
        else:
            assert out == "tune spring: PASS\n"
        return
    assert err.splitlines() == [
        "tune spring: start 0/1",
        "tune spring: grid 1/3",
        "tune spring: grid 3/3",
        "tune spring: simulate 1/2; best: tracking 0.5, noise gain 20",
        "tune spring: simulate 2/2; best: tracking 0.5, noise gain 20",
        "tune spring: check 1/1; best: tracking 0.5, noise gain 20"]
    assert "result:" in out


class _ShortfallEvaluator:
    """A stand-in evaluator on two knobs per channel of two channels (unit coordinates): a
    candidate is feasible when ``spread[0] >= 0.95`` and ``spread[1] <= 0.05``, its shortfall
    the distance to those bounds, its tracking ``bandwidth[0]`` (lower is better). The
    channels must part: every grid point (channels moved together) misses by 0.9 or more."""

    def __init__(self):
        self.count = 0

    def evaluate(self, point, table, simulate):
        from ude_design.tune.evaluator import Evaluation
        self.count += 1
        short = {"spread[0]": max(0.0, 0.95 - table["spread[0]"]),
                 "spread[1]": max(0.0, table["spread[1]"] - 0.05)}
        viol = {k: {"value": table[k], "limit": 1.0, "short": s, "unit": ""}
                for k, s in short.items() if s > 0}
        feasible = not viol
        return Evaluation(point=dict(point), table=dict(table), designed=True, feasible=feasible,
                          violations=viol, noise_gain=1.0,
                          tracking=table["bandwidth[0]"] if feasible and simulate else None,
                          simulated=feasible and simulate)

    def add_tracking(self, e):
        from dataclasses import replace as _replace
        return _replace(e, tracking=e.table["bandwidth[0]"], simulated=True)


def test_infeasible_compass_search_budget_grows_with_the_knobs():
    """Four knobs (two per channel) whose feasible corner needs the channels to part: the
    compass search reaches it from the grid in 40 candidates (4 steps of 1/8 up in
    spread[0] at 3 candidates each, 4 down in spread[1] at 7 each, counted by hand from the
    polling order), more than a fixed budget of 24 allows. The budget per knob finds it."""
    from ude_design.tune.knobs import Knob
    from ude_design.tune.search import search
    knobs = tuple(Knob(name, ch, 0.5, 0.0, 1.0, "linear")
                  for ch in (0, 1) for name in ("bandwidth", "spread"))

    class Space:
        continuous = knobs
        categorical = ()

        def combos(self):
            return [{}]

        def table(self, point):
            return {k.label: float(point.get(k.label, k.start)) for k in knobs}

    space, ev = Space(), _ShortfallEvaluator()
    start = ev.evaluate({}, space.table({}), simulate=False)
    res = search(space, ev, "tracking", start)
    assert res.feasible
    assert res.chosen.table["spread[0]"] >= 0.95 and res.chosen.table["spread[1]"] <= 0.05
    # the goal then moves bandwidth[0] down from 0.5 (its tracking)
    assert res.chosen.table["bandwidth[0]"] < 0.5


def test_noise_limit_line_only_when_the_limit_binds():
    """The result names the noise limit as binding only when no candidate meets every linear
    constraint within it: with one that does (its simulation diverged), the limit is not
    what stops the search (arm_friction: the start met them all at 767, and a noisier
    candidate, 819.5, missed only the limit)."""
    from ude_design.tune.evaluator import Evaluation
    from ude_design.tune.tuner import noise_alone

    def ev(viol, noise):
        return Evaluation(point={}, table={}, designed=True, feasible=False,
                          violations={k: {"value": 0, "limit": 1, "short": 1, "unit": ""}
                                      for k in viol}, noise_gain=noise)
    noisy = ev({"noise_gain"}, 819.5)
    margin = ev({"phase_margin"}, 500.0)
    line = noise_alone([margin, noisy, ev({"noise_gain"}, 900.0)], 767.0)
    assert "has 819.5, 1.07x the limit 767" in line
    assert noise_alone([ev({"simulation"}, 767.0), noisy], 767.0) == ""
    assert noise_alone([margin], 767.0) == ""


@pytest.mark.slow
def test_discretizations_and_observer_forms_are_knobs(tmp_path):
    """[tune] lists discretisations and observer forms: both are knobs of the search, the
    result states one of each, and that design, designed again from its table, is judged
    by the stability stage (not the search's model): sampled loop stable, every check met."""
    from ude_design.design.stability import analyze_stability
    path = tmp_path / "spring.toml"
    path.write_text(PLANT + '\n[tune]\ndiscretizations = ["euler", "exact"]\n'
                    'observer_forms = ["current", "predictive"]\n')
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = tune(path)
    names = " ".join(str(k) for k in res.knobs)
    assert "discretization" in names and "observer_form" in names, res.knobs
    assert res.feasible
    assert res.design["discretization"] in ("euler", "exact")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = _design_of(path, res.design)
        st = analyze_stability(d)
    assert d.discretization == res.design["discretization"]
    # a form equal to the start's is left unstated (the table keeps what the file said)
    assert res.design.get("observer_form", d.observer_form) == d.observer_form
    assert d.observer_form in ("current", "predictive")
    assert st.stable["discrete_nominal_plant"] and all(c["passed"] for c in st.checks), st.checks
