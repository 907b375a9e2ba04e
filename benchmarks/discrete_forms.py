"""Emulated against exact discrete designs: the sampled loop of the double integrator.

The case of the discrete linear ADRC literature (Miklosovic et al. 2006, Herbst
2013): ``y'' = 0.75 u + w``, ``observer_iol_eso`` with ``known_linear = "none"``, the
outer loop a double pole at -10 rad/s and the ESO at bandwidth 100 rad/s. For each
sample time and each way of getting a discrete controller (``euler`` and ``zoh``
emulation of the continuous design, ``exact`` with the predictive and the current
observer form) it reports:

* the sampled loop's poles (nominal chain, ``w`` exogenous), mapped back ``ln z / T``;
* the sampled gain and phase margins, loop broken at the plant input;
* the overshoot of the step response (``r = 1`` from ``t = 0``, no reference filter);
* the largest error after a disturbance step (``w = 1`` from ``t = 1 s``).

The responses are those of the linear sampled loop (the plant sampled exactly with
a zero-order hold, the controller by its own map), so they are exact for this
linear plant. With ``--instructions`` it also counts each form's instructions per
step on the emulated Cortex-M4F (float library, QEMU; needs the arm toolchain).

With ``--wing-rock`` the same for the paper's wing-rock design, simulated with the
generated C on the nonlinear plant (a 10 deg setpoint step, and the roll-moment
coefficient ``c1`` stepping from 5 to 10 at ``t = 2 s`` in the true plant). With
``--state-gain`` the same for a plant beyond the paper whose input gain depends on
the state (:data:`LINKAGE`: ``b(x) = k (2 + cos th)``, ``k`` stepping from 1 to 1.5).

    python benchmarks/discrete_forms.py [--out FILE] [--wing-rock] [--state-gain] [--instructions]
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ude_design.jsonout import dumps  # noqa: E402
from ude_design.design import structures  # noqa: E402
from ude_design.design.discretize import expm_scaled, numeric_pair  # noqa: E402
from ude_design.design.linear import linear_controller, linear_plant  # noqa: E402
from ude_design.design.spec import DesignSpec, design  # noqa: E402
from ude_design.design.stability import _margins_sampled, discrete_closed_loop  # noqa: E402
from ude_design.model.analysis import analyze  # noqa: E402
from ude_design.model.plant import make_plant  # noqa: E402

#: The "benchmark" key of the result (docs/schemas/benchmark.schema.json).
BENCHMARK = Path(__file__).stem

PERIODS = (0.0005, 0.001, 0.002, 0.005, 0.010)
ROWS = (("euler", None), ("zoh", None), ("exact", "predictive"), ("exact", "current"))


def plant():
    return make_plant("di", states=["y", "v"], inputs=["u"], outputs=["y"],
                      dynamics={"y": "v", "v": "0.75*u"})


def make(T: float, method: str, form):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        an = analyze(plant(), known_linear="none")
        return design(an, DesignSpec(structure="observer_iol_eso", sample_time=T,
                                     discretization=method, observer_form=form,
                                     outer={"poles": [-10.0, -10.0]},
                                     observer={"bandwidth": 100.0}))


def controller(d):
    if d.discretization == "exact":
        return structures.of(d).linear_controller_at(d, d.sample_time)
    return linear_controller(d)


def responses(d, ctrl, p, *, duration: float = 2.0, t_dist: float = 1.0):
    """Overshoot (step r = 1) and the largest error after the disturbance step."""
    T = d.sample_time
    n, nu = p.B.shape
    aug = np.zeros((n + nu + 1, n + nu + 1))
    aug[:n, :n] = p.A * T
    aug[:n, n:n + nu] = p.B * T
    aug[n - 1, n + nu] = T                  # w enters y'' like 0.75 u does
    E = expm_scaled(aug)
    Phi, Gam, Gw = E[:n, :n], E[:n, n:n + nu], E[:n, n + nu]
    Ad, Bd = numeric_pair(ctrl.A, T, d.discretization)
    x, s = np.zeros(n), np.zeros(ctrl.A.shape[0])
    ref = np.zeros(ctrl.Dr.shape[1])
    ref[0] = 1.0
    ys, ts = [], []
    for k in range(int(round(duration / T))):
        t = k * T
        meas = p.M @ x
        u = ctrl.C @ s + ctrl.Dm @ meas + ctrl.Dr @ ref
        s = Ad @ s + Bd @ (ctrl.Bm @ meas + ctrl.Br @ ref + ctrl.Bu @ u)
        w = 1.0 if t >= t_dist else 0.0
        x = Phi @ x + Gam @ u + Gw * w
        ys.append(x[0])
        ts.append(t + T)
    ys, ts = np.array(ys), np.array(ts)
    before = ts <= t_dist
    return max(0.0, float(ys[before].max() - 1.0)), float(np.max(np.abs(ys[~before] - 1.0)))


def row(T: float, method: str, form) -> dict:
    d = make(T, method, form)
    ctrl = controller(d)
    p = linear_plant(d, "ude_form")
    z = np.linalg.eigvals(discrete_closed_loop(ctrl, p, T, d.discretization))
    s = sorted((complex(v) for v in np.log(z.astype(complex)) / T), key=lambda c: (c.real, c.imag))
    out = {"T": T, "method": method, "form": form or "predictive",
           "poles": [[v.real, v.imag] for v in s], "stable": bool(np.max(np.abs(z)) < 1.0),
           "gain_margin_db": None, "phase_margin_deg": None, "overshoot": None,
           "disturbance_error": None}
    if out["stable"]:                      # margins and responses of a stable loop only
        mg = _margins_sampled(ctrl, p, T, d.discretization)
        over, dist = responses(d, ctrl, p)
        out.update(gain_margin_db=mg["gain_db"], phase_margin_deg=mg["phase_deg"],
                   overshoot=over, disturbance_error=dist)
    return out


def instructions(T: float) -> dict:
    """Instructions per step of the float library on mps2-an386, predictive and current."""
    import tempfile
    from ude_design.codegen.export import generate_library, write_library
    from ude_design.target.timing import count_library
    rng = np.random.default_rng(3)
    meas = np.cumsum(rng.normal(0.0, 0.01, (500, 1)), axis=0)
    ref = np.zeros((500, 3))
    out = {}
    with tempfile.TemporaryDirectory(prefix="ude_forms_") as tmp:
        for form in ("predictive", "current"):
            d = make(T, "exact", form)
            lib = Path(tmp) / form
            write_library(generate_library(d, "float"), lib)
            c = count_library(lib, d.name, meas[0], meas, ref, nu=1, ny=1, board="mps2-an386",
                              precision="float")
            out[form] = {"step_mean": float(np.mean(c.step)), "step_max": int(np.max(c.step))}
    out["ratio_max"] = out["current"]["step_max"] / out["predictive"]["step_max"]
    return out


WING_ROCK_TRUE = """[plant.true]               # a roll-moment step of 5 at t = 2 s
c1 = "5.0 + 2.5*(1 + tanh(500*(t - 2)))"
"""


def wing_rock_rows(periods=PERIODS) -> list:
    """The paper's wing-rock design (observer -100 x 2, tau = 0.01, eq. 37's reading) with
    each method: the sampled loop's poles and margins (nominal plant), and, simulated with
    the generated C on the nonlinear plant, the overshoot of a 10 deg setpoint step and the
    largest error after the roll-moment step ``c1: 5 -> 10`` at ``t = 2 s``."""
    text = (ROOT / "examples" / "wing_rock.toml").read_text()
    head = text[:text.index("[plant.true]")]
    design_part = text[text.index("[design]"):text.index("[simulation]")]
    body = head + WING_ROCK_TRUE + "\n" + design_part
    return file_rows(body, {"initial_state": {"phi": 0.0, "p": 0.0}, "reference": "10*deg"},
                     float(np.deg2rad(10.0)), periods)


#: A plant beyond the paper whose input gain depends on the state: a pendulum driven
#: through a linkage, ``th'' = -g sin(th) - c om + k (2 + cos(th)) u``, so ``b(x) = k (2 +
#: cos th)``: 3 k at the operating point, 2.54 k at the 1 rad setpoint. The true plant's
#: ``k`` steps from 1 to 1.5 at ``t = 2 s`` (the input gain 50 % above the model's).
LINKAGE = """name = "linkage"
description = "pendulum driven through a linkage: b(x) = k (2 + cos th)"

[plant]
states  = ["th", "om"]
inputs  = ["u"]
outputs = ["th"]
operating_point = { th = 0.0, om = 0.0 }

[plant.dynamics]
th = "om"
om = "-g*sin(th) - c*om + k*(2 + cos(th))*u"

[plant.nominal]
g = 9.81
c = 0.5
k = 1.0

[plant.true]
g = 9.81
c = 0.5
k = "1.25 + 0.25*tanh(500*(t - 2))"

[design]
structure = "observer_iol_eso"
outer = { poles = [-10.0, -10.0] }
observer = { bandwidth = 100.0 }
sample_time = 0.001
"""


def linkage_rows(periods=PERIODS) -> list:
    """:data:`LINKAGE` with each method (ESO at 100 rad/s, outer -10 x 2): the sampled
    loop's poles and margins (nominal plant at the operating point), and, simulated with
    the generated C on the nonlinear plant, the overshoot of a 1 rad setpoint step and the
    largest error after the input-gain step at ``t = 2 s``."""
    return file_rows(LINKAGE, {"initial_state": {"th": 0.0, "om": 0.0}, "reference": "1.0"},
                     1.0, periods)


def file_rows(body: str, scenario: dict, ref: float, periods=PERIODS) -> list:
    """The rows of :func:`wing_rock_rows` for the plant file ``body``: each method at each
    sample time; the step ``scenario`` (4 s, the true plant) simulated with the generated C."""
    import tempfile
    from ude_design.design.load import design_of
    from ude_design.design.stability import analyze_stability, s_plane
    from ude_design.model.plantfile import load_plant_file
    from ude_design.sim.scenario import scenario_from_table
    from ude_design.sim.simulate import simulate
    rows = []
    with tempfile.TemporaryDirectory(prefix="ude_forms_file_") as tmp:
        path = Path(tmp) / "plant.toml"
        path.write_text(body)
        pf = load_plant_file(path)
        sc = scenario_from_table({"duration": 4.0, "plant": "true", "substeps": 4,
                                  "reference_derivatives": "zero", **scenario}, pf.plant)
        for T in periods:
            for method, form in ROWS:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    kw = {"observer_form": form} if form else {}
                    d = design_of(pf, sample_time=T, discretization=method, **kw)
                    st = analyze_stability(d)
                z = np.array(st.discrete_nominal_plant, complex)
                r = {"T": T, "method": method, "form": form or "predictive",
                     "poles": [[v.real, v.imag] for v in s_plane(z, T)],
                     "stable": bool(np.max(np.abs(z)) < 1.0), "gain_margin_db": None,
                     "phase_margin_deg": None, "overshoot": None, "disturbance_error": None}
                if r["stable"]:
                    mg = st.margins            # the sampled loop's (the headline margins)
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        res = simulate(d, sc)
                    y, t = res.y[:res.completed, 0], res.t[:res.completed]
                    if not res.diverged:
                        r.update(overshoot=max(0.0, float(y[t < 2.0].max() - ref) / ref),
                                 disturbance_error=float(np.max(np.abs(y[t >= 2.0] - ref))))
                    r.update(gain_margin_db=mg["gain_db"], phase_margin_deg=mg["phase_deg"])
                rows.append(r)
    return rows


def _print(rows, title: str) -> None:
    print(title)
    print(f"{'T (ms)':>6}  {'method':<18} {'GM (dB)':>8} {'PM (deg)':>8} {'overshoot':>9} "
          f"{'dist. err':>9}  sampled poles (ln z / T)")
    for r in rows:
        label = r["method"] + (f" {r['form']}" if r["method"] == "exact" else "")
        if not r["stable"]:
            print(f"{r['T'] * 1e3:>6g}  {label:<18} {'unstable: margins are not defined':>37}  "
                  f"{_poles_text(r['poles'])}")
            continue
        over = "diverged" if r["overshoot"] is None else f"{100 * r['overshoot']:.2f}%"
        dist = "" if r["disturbance_error"] is None else f"{r['disturbance_error']:.3g}"
        print(f"{r['T'] * 1e3:>6g}  {label:<18} {r['gain_margin_db']:>8.2f} "
              f"{r['phase_margin_deg']:>8.2f} {over:>9} {dist:>9}  {_poles_text(r['poles'])}")


def _poles_text(poles) -> str:
    vals = [complex(*p) for p in poles]
    parts = []
    for v in vals:
        tiny = 1e-3 * abs(v)          # a repeated pole split by rounding is shown as real
        if v.imag < -tiny:
            continue
        parts.append(f"{v.real:.1f}" + (f" +- {v.imag:.1f}j" if v.imag > tiny else ""))
    return ", ".join(parts)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "discrete_forms.json"))
    ap.add_argument("--wing-rock", action="store_true",
                    help="also the paper's wing-rock design (simulated with the generated C)")
    ap.add_argument("--state-gain", action="store_true",
                    help="also a plant whose b(x) depends on the state (simulated with the C)")
    ap.add_argument("--instructions", action="store_true",
                    help="count instructions per step on the emulated M4F (arm toolchain)")
    args = ap.parse_args()
    rows = [row(T, m, f) for T in PERIODS for m, f in ROWS]
    _print(rows, "y'' = 0.75 u + w, observer_iol_eso, outer -10 x 2, ESO bandwidth 100, "
           "known_linear = none; requested: -100 x 3, -10 x 2")
    result = {"case": "double integrator, b0 = 0.75", "rows": rows}
    if args.wing_rock:
        wr = wing_rock_rows()
        print()
        _print(wr, "wing-rock, the paper's design (observer -100 x 2, tau = 0.01, outer ts = 2 s, "
               "zeta = 0.8); simulated: 10 deg step, c1 5 -> 10 at t = 2 s")
        result["wing_rock"] = wr
    if args.state_gain:
        lk = linkage_rows()
        print()
        _print(lk, "linkage pendulum, b(x) = k (2 + cos th), observer_iol_eso at 100 rad/s, outer "
               "-10 x 2; simulated: 1 rad step, k 1 -> 1.5 at t = 2 s")
        result["state_dependent_b"] = lk
    if args.instructions:
        result["instructions_T_1ms"] = instructions(0.001)
        ins = result["instructions_T_1ms"]
        print(f"instructions per step, M4F float, T = 1 ms: predictive "
              f"{ins['predictive']['step_max']}, current {ins['current']['step_max']} "
              f"(ratio {ins['ratio_max']:.3f}; goal <= 1.1)")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(dumps("benchmark", {"benchmark": BENCHMARK, **result}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
