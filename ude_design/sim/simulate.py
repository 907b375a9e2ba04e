"""Closed-loop simulation with the generated C controller in the loop.

The loop runs entirely in C: a harness generated per plant (the plant's
right-hand side and measurement printed from CasADi graphs by
:mod:`ude_design.codegen.cemit`, classical RK4 with the control held over
``substeps`` steps) is compiled together with the controller library and
called once through ctypes. Per sample ``k``: measure (plus seeded noise and
encoder quantisation), ``step`` the controller, hold ``u`` over ``[kT, (k+1)T)``.

:func:`simulate` returns a :class:`SimResult` with the trajectories and the
actual ``d`` of the UDE form evaluated on them (the real plant's ``d`` of eq.
20, or the IOL uncertainty of eq. 9 for the structures that invert the nominal
model, ``iol`` and ``iol_ude``).
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
import sympy as sp

from ..model.bridge import to_casadi
from ..codegen.cemit import emit_function
from ..codegen.clib import _cc
from ..design.limits import check_sample_count
from ..errors import BuildError, SimulationError, require
from ..cache import cache_dir as guarded_cache_dir, cached_object
from ..codegen.export import generate_library, write_library
from ..design import structures
from ..model.plant import TIME
from .scenario import MAX_STATE, Scenario

__all__ = ["SimResult", "Simulator", "simulate", "actual_d", "harness_source"]

BLOWUP = MAX_STATE


@dataclass(frozen=True)
class SimResult:
    """Trajectories of one closed-loop run (sample times ``t``; ``x`` also at the end)."""

    scenario: Scenario
    structure: str
    t: np.ndarray            # (N,)
    x: np.ndarray            # (N+1, n) plant states at t_k (and the final time)
    y: np.ndarray            # (N, m) true outputs
    u: np.ndarray            # (N, m) applied controls
    d_hat: np.ndarray        # (N, m)
    s: np.ndarray            # (N, nstate) controller state before the step
    meas: np.ndarray         # (N, nmeas) what the controller measured
    ref: np.ndarray          # (N, nref)
    rc: np.ndarray           # (N,) return codes
    d: np.ndarray            # (N, m) actual d
    completed: int           # samples completed before a blow-up (N when none)
    blew_up_at_end: bool = False   # the state after the last sample is non-finite or beyond BLOWUP
    lams: tuple = ()         # relative degrees
    orders: tuple = ()       # UDE filter orders
    rate_sources: tuple = () # per output: ("state" | "meas", index) of the controller's y', or None

    @property
    def diverged(self) -> bool:
        return self.completed < len(self.t) or self.blew_up_at_end

    def rate_estimate(self, output: int = 0):
        """The controller's view of ``y_i'`` (observer estimate or measured), or None."""
        src = self.rate_sources[output] if output < len(self.rate_sources) else None
        if src is None:
            return None
        kind, j = src
        return self.s[:, j] if kind == "state" else self.meas[:, j]


def _plant_symbols(plant):
    """CasADi ``x``, ``u``, ``t`` and the map from the plant's SymPy symbols to them."""
    x = ca.SX.sym("x", plant.n)
    u = ca.SX.sym("u", plant.m)
    t = ca.SX.sym("t", 1)
    syms = {**{s: x[i] for i, s in enumerate(plant.states)},
            **{s: u[i] for i, s in enumerate(plant.inputs)}, TIME: t[0]}
    return x, u, t, syms


def _rhs_function(plant, which: str) -> ca.Function:
    x, u, t, syms = _plant_symbols(plant)
    dx = to_casadi(list(plant.rhs(which)), syms)
    _, _, c = plant.model(which)
    y = to_casadi(list(c), syms)
    return (ca.Function("rhs", [x, u, t], [ca.vertcat(*dx)]),
            ca.Function("out", [x, u, t], [ca.vertcat(*y)]))


def _meas_function(design, which: str) -> ca.Function:
    plant = design.plant
    x, u, t, syms = _plant_symbols(plant)
    measures = structures.of(design).measures
    if measures == "states":
        vals = [x[i] for i in range(plant.n)]
    elif measures == "output_derivatives":
        an = design.analysis
        prog = an.xi_true if which == "true" else an.xi
        vals = to_casadi(None, syms, program=prog)
    else:
        _, _, c = plant.model(which)
        vals = to_casadi(list(c), syms)
    return ca.Function("meas", [x, u, t], [ca.vertcat(*vals)])


def meas_output_map(design) -> list:
    """Per measurement entry: the output it measures (for noise/quantisation), or -1."""
    plant = design.plant
    measures = structures.of(design).measures
    if measures == "outputs":
        return list(range(plant.m))
    if measures == "output_derivatives":
        out = []
        for i, lam in enumerate(design.analysis.relative_degree):
            out += [i] + [-1] * (lam - 1)
        return out
    out = []
    for s in plant.states:
        hit = [i for i, o in enumerate(plant.outputs) if o == s]
        out.append(hit[0] if hit else -1)
    return out


def harness_source(design, name: str, which: str, bumpless: bool = False) -> str:
    """C source of the closed-loop harness for ``design``'s library ``name``
    (``bumpless``: the library has ``init_bumpless``, used when ``u_start`` is given).

    With ``[design].computation_delay = 1`` the plant gets, over sample ``k``, the ``u``
    computed at ``k - 1`` (``u_hold0`` over the first sample); ``U`` records the input
    the plant got."""
    delay = design.computation_delay
    plant = design.plant
    rhs, out = _rhs_function(plant, which)
    meas = _meas_function(design, which)
    n, m = plant.n, plant.m
    NAME = name.upper()
    R = f"{name}_real"

    def fn(f, fname, outvar, outn):
        body = emit_function(f, [[f"x[{i}]" for i in range(n)], [f"u[{i}]" for i in range(m)], ["t"]],
                             [[f"{outvar}[{i}]" for i in range(outn)]], "double", "q")
        lines = [f"static void {fname}(const double *x, const double *u, double t, double *{outvar})", "{",
                 "    (void)x; (void)u; (void)t;"]
        lines += ["    " + ln for ln in body]
        lines += ["}", ""]
        return lines

    nm = meas.size1_out(0)
    UP = "uh" if delay else "uu"
    src = ["/* closed-loop simulation harness (generated) */", "#include <math.h>",
           f"#include \"{name}.h\"", ""]
    src += fn(rhs, "plant_rhs", "dx", n)
    src += fn(out, "plant_out", "y", m)
    src += fn(meas, "plant_meas", "mv", nm)
    has_x = design.controller.nstate > 0
    src += [
        "long ude_sim(const double *x0, long n, int sub, double T, const double *ref,",
        "             const double *noise, const double *qstep, double blowup,",
        "             double *X, double *Y, double *U, double *D, double *S, double *M, int *RC,",
        "             const double *u_start, const double *u_hold0)",
        "{",
        f"    {name}_state st;",
        f"    {R} m[{NAME}_NMEAS], r[{NAME}_NREF], u[{NAME}_NU], d[{NAME}_NY];",
        f"    double x[{n}], xm[{NAME}_NMEAS], uu[{NAME}_NU], k1[{n}], k2[{n}], k3[{n}], k4[{n}], tmp[{n}];",
        *([f"    double uh[{NAME}_NU];  /* the input the plant gets: u of the sample before */"]
          if delay else []),
        "    long k; int i, j;",
        "    double h = T / (double)sub;",
        f"    for (i = 0; i < {n}; ++i) x[i] = x0[i];",
        f"    for (i = 0; i < {NAME}_NU; ++i) uu[i] = u_start ? u_start[i] : 0.0;",
        *([f"    for (i = 0; i < {NAME}_NU; ++i) uh[i] = u_hold0[i];"] if delay else
          ["    (void)u_hold0;"]),
        f"    for (i = 0; i < {n}; ++i) X[i] = x[i];",
        "    for (k = 0; k < n; ++k) {",
        "        double t = (double)k * T;",
        f"        plant_meas(x, {'uh' if delay else 'uu'}, t, xm);",
        f"        for (i = 0; i < {NAME}_NMEAS; ++i) {{",
        f"            xm[i] += noise[k * {NAME}_NMEAS + i];",
        "            if (qstep[i] > 0.0) xm[i] = qstep[i] * floor(xm[i] / qstep[i] + 0.5);",
        "            else if (qstep[i] < 0.0) xm[i] = (double)(float)xm[i];  /* rounded to float */",
        f"            m[i] = ({R})xm[i];",
        f"            M[k * {NAME}_NMEAS + i] = xm[i];",
        "        }",
        *([f"        if (k == 0 && u_start) {{",
           f"            {R} ub[{NAME}_NU];",
           f"            for (i = 0; i < {NAME}_NU; ++i) ub[i] = ({R})u_start[i];",
           f"            if (({name}_init_bumpless(&st, m, ub) & ~{NAME}_CLAMPED) != 0) return -1;",
           "        }"] if bumpless else []),
        f"        if (k == 0 && {'!u_start && ' if bumpless else ''}{name}_init(&st, m) != 0) return -1;",
        f"        for (i = 0; i < {NAME}_NREF; ++i) r[i] = ({R})ref[k * {NAME}_NREF + i];",
    ]
    if has_x:
        src.append(f"        for (i = 0; i < {NAME}_NSTATE; ++i) S[k * {NAME}_NSTATE + i] = (double)st.x[i];")
    else:
        src.append("        (void)S;")
    src += [
        f"        RC[k] = {name}_step(&st, m, r, u, d);",
        *([f"        for (i = 0; i < {NAME}_NU; ++i) {{ uu[i] = (double)u[i]; U[k * {NAME}_NU + i] = uu[i]; }}"]
          if not delay else
          [f"        for (i = 0; i < {NAME}_NU; ++i) {{ uu[i] = (double)u[i]; U[k * {NAME}_NU + i] = uh[i]; }}"]),
        f"        for (i = 0; i < {NAME}_NY; ++i) D[k * {NAME}_NY + i] = (double)d[i];",
        f"        plant_out(x, {UP}, t, Y + k * {m});",
        "        for (j = 0; j < sub; ++j) {",
        "            double tj = t + (double)j * h;",
        f"            plant_rhs(x, {UP}, tj, k1);",
        f"            for (i = 0; i < {n}; ++i) tmp[i] = x[i] + 0.5 * h * k1[i];",
        f"            plant_rhs(tmp, {UP}, tj + 0.5 * h, k2);",
        f"            for (i = 0; i < {n}; ++i) tmp[i] = x[i] + 0.5 * h * k2[i];",
        f"            plant_rhs(tmp, {UP}, tj + 0.5 * h, k3);",
        f"            for (i = 0; i < {n}; ++i) tmp[i] = x[i] + h * k3[i];",
        f"            plant_rhs(tmp, {UP}, tj + h, k4);",
        f"            for (i = 0; i < {n}; ++i) x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);",
        "        }",
        *([f"        for (i = 0; i < {NAME}_NU; ++i) uh[i] = uu[i];"] if delay else []),
        f"        for (i = 0; i < {n}; ++i) {{",
        f"            X[(k + 1) * {n} + i] = x[i];",
        "            if (!isfinite(x[i]) || fabs(x[i]) > blowup) return k + 1;",
        "        }",
        "    }",
        "    return n;",
        "}",
        "",
    ]
    return "\n".join(src)


_SIM_FLAGS = ("-std=c99", "-O2", "-shared", "-fPIC")


def _build(lib_dir: Path, harness: str, name: str, cache: Path) -> Path:
    src = (lib_dir / f"{name}.c").read_text()
    hdr = (lib_dir / f"{name}.h").read_text()
    cc = _cc()
    key = hashlib.sha256("\0".join([src, hdr, harness, cc, " ".join(_SIM_FLAGS)]).encode()).hexdigest()

    def build(tmp: Path) -> None:
        with tempfile.TemporaryDirectory(prefix="ude_sim_src_") as sdir:
            hpath = Path(sdir) / "harness.c"
            hpath.write_text(harness)
            cmd = [cc, *_SIM_FLAGS, "-I", str(lib_dir), str(lib_dir / f"{name}.c"), str(hpath),
                   "-o", str(tmp), "-lm"]
            proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(f"building the simulation harness failed: "
                             f"{(proc.stderr.strip().splitlines() or ['?'])[0]}")

    return cached_object(cache, f"sim_{name}_{key[:16]}.so", key, build)


def actual_d(design, x: np.ndarray, u: np.ndarray, t: np.ndarray, which: str) -> np.ndarray:
    """The actual lumped uncertainty on a trajectory (``(N, m)``)."""
    an = design.analysis
    plant = design.plant
    m = plant.m
    lams = an.relative_degree
    true = which == "true"
    xi, a, b = (an.xi_true, an.a_true, an.b_true) if true else (an.xi, an.a, an.b)
    vals = xi.concat(a).concat(b).inline()
    nx = len(xi)
    ybar, a_e, b_e = vals[:nx], vals[nx:nx + m], vals[nx + m:]
    exprs = []
    if structures.of(design).model == "iol":
        na = an.a.inline()
        nb = an.b.inline()
        for i in range(m):
            exprs.append(a_e[i] - na[i] + sum(((b_e[i * m + j] - nb[i * m + j]) * plant.inputs[j]
                                               for j in range(m)), sp.Integer(0)))
    else:
        B0 = an.ude_form.b0
        off = 0
        for i, lam in enumerate(lams):
            lin = sum((sp.Float(c) * ybar[off + k] for k, c in enumerate(an.ude_form.a_bar[i])),
                      sp.Integer(0))
            bu = sum(((b_e[i * m + j] - sp.Float(B0[i][j])) * plant.inputs[j] for j in range(m)),
                     sp.Integer(0))
            exprs.append(a_e[i] - lin + bu)
            off += lam
    f = sp.lambdify([*plant.states, *plant.inputs, TIME], exprs, modules="numpy", cse=True,
                     dummify=True)
    out = f(*x.T, *u.T, t)
    return np.array([np.broadcast_to(np.asarray(v, float), t.shape) for v in out]).T


class Simulator:
    """A built harness for one design and plant parameter set; :meth:`run` simulates.

    Building (generating the library text, compiling; cached by content hash)
    happens once in the constructor, so repeated runs cost only the C loop.
    """

    def __init__(self, design, which: str = "true", *, precision: str = "double", lib_dir=None,
                 cache_dir=None):
        self.design = design
        self.which = which
        plant = design.plant
        name = plant.name
        cache = guarded_cache_dir(cache_dir)
        with tempfile.TemporaryDirectory(prefix="ude_sim_") as tmp:
            if lib_dir is None:
                ld = Path(tmp) / "lib"
                write_library(generate_library(design, precision), ld)
            else:
                ld = Path(lib_dir)
            self.bumpless = bool(json.loads((ld / "manifest.json").read_text()).get("init_bumpless"))
            so = _build(ld, harness_source(design, name, which, self.bumpless), name, cache)
        self._lib = ctypes.CDLL(str(so))
        fn = self._lib.ude_sim
        dp = ctypes.POINTER(ctypes.c_double)
        fn.argtypes = [dp, ctypes.c_long, ctypes.c_int, ctypes.c_double, dp, dp, dp, ctypes.c_double,
                       dp, dp, dp, dp, dp, dp, ctypes.POINTER(ctypes.c_int), dp, dp]
        fn.restype = ctypes.c_long
        self._fn = fn
        self._dp = dp

    def run(self, scenario: Scenario, *, with_d: bool = True,
            float_measurement: bool = False) -> SimResult:
        """Run ``scenario``; ``float_measurement`` rounds every measured entry to float
        before the controller sees it (what a float library's inputs are), e.g. to see
        what that rounding alone does to a double library's loop."""
        design = self.design
        if scenario.plant != self.which:
            raise SimulationError(f"this simulator was built for the {self.which} plant, the scenario "
                                  f"asks for {scenario.plant!r}")
        plant = design.plant
        T = design.sample_time
        tu = plant.time_unit
        N = check_sample_count(scenario.duration, T, "the simulation's duration", SimulationError,
                               tu)
        if N < 1:
            raise SimulationError(f"duration {scenario.duration} {tu} is shorter than one sample "
                                  f"({T} {tu})")
        c = design.controller
        n, m = plant.n, plant.m
        nm, nr, ns = len(c.meas), len(c.ref), c.nstate
        t = np.arange(N) * T
        lams = design.analysis.relative_degree
        ref = np.zeros((N, nr))
        off = 0
        for i, lam in enumerate(lams):
            ref[:, off:off + lam + 1] = scenario.references[i].values(t, lam).T
            off += lam + 1
        rng = np.random.default_rng(scenario.seed)
        noise = np.zeros((N, nm))
        qstep = np.zeros(nm)
        for j, oi in enumerate(meas_output_map(design)):
            if oi >= 0:
                if scenario.noise[oi] > 0:
                    noise[:, j] = rng.normal(0.0, scenario.noise[oi], N)
                if scenario.quantization[oi] > 0:
                    qstep[j] = 2 * np.pi / scenario.quantization[oi]
        if float_measurement:
            qstep[qstep == 0.0] = -1.0
        X = np.full((N + 1, n), np.nan)
        Y = np.full((N, m), np.nan)
        U = np.full((N, m), np.nan)
        D = np.full((N, m), np.nan)
        S = np.full((N, max(ns, 1)), np.nan)
        M = np.full((N, nm), np.nan)
        RC = np.zeros(N, np.int32)
        x0 = np.ascontiguousarray(scenario.initial_state, dtype=float)
        dp = self._dp

        def p(a):
            return a.ctypes.data_as(dp)
        # the bumpless start at the operating input u0 (a library without a controller
        # state, iol, has nothing to set: its start is init's)
        u_start = (np.ascontiguousarray([float(v) for v in plant.operating_input], dtype=float)
                   if scenario.start == "bumpless" and self.bumpless else None)
        # with a computation delay, the input held over the first sample: the operating
        # input for a bumpless start, 0 for a cold one (as the controller assumes)
        u_hold0 = np.ascontiguousarray(
            [float(v) for v in plant.operating_input] if scenario.start == "bumpless"
            else [0.0] * m, dtype=float)
        done = self._fn(p(x0), N, scenario.substeps, T, p(ref), p(noise), p(qstep), BLOWUP,
                        p(X), p(Y), p(U), p(D), p(S), p(M),
                        RC.ctypes.data_as(ctypes.POINTER(ctypes.c_int)),
                        p(u_start) if u_start is not None else None, p(u_hold0))
        if done < 0:
            raise SimulationError("the controller refused the first measurement (not finite)")
        done = int(done)
        d = np.full((N, m), np.nan)
        if done and with_d:
            with np.errstate(all="ignore"):
                d[:done] = actual_d(design, X[:done], U[:done], t[:done], scenario.plant)
        return SimResult(scenario=scenario, structure=design.structure, t=t, x=X, y=Y, u=U, d_hat=D,
                         s=S[:, :ns], meas=M, ref=ref, rc=RC, d=d, completed=done,
                         blew_up_at_end=bool(done == N and not (np.all(np.isfinite(X[N]))
                                                                and np.max(np.abs(X[N])) <= BLOWUP)),
                         lams=tuple(lams), orders=tuple(design.order),
                         rate_sources=tuple(structures.of(design).rate_source(design, i)
                                            for i in range(m)))


def simulate(design, scenario: Scenario, *, precision: str = "double", lib_dir=None,
             cache_dir=None, float_measurement: bool = False) -> SimResult:
    """Run ``scenario`` with ``design``'s generated C controller (see the module docstring).

    Parameters
    ----------
    design : Design
        The design whose C library is generated, compiled and put in the loop.
    scenario : Scenario
        From :func:`ude_design.sim.scenario.scenario_from_table`.
    precision : {"double", "float"}, default "double"
        The library's precision.
    lib_dir : str or pathlib.Path, optional
        Use this generated library instead of generating one.
    cache_dir : str or pathlib.Path, optional
        Where compiled harnesses are cached.
    float_measurement : bool, default False
        Round every measurement to float before the controller sees it (a quantised
        measurement keeps its quantisation).

    Returns
    -------
    SimResult

    Raises
    ------
    SimulationError
        For a wrong ``design`` or ``scenario``, or a run longer than
        :data:`~ude_design.design.limits.MAX_SIMULATION_SAMPLES` samples.
    BuildError
        When the harness does not compile.
    """
    from ..design.spec import Design
    require(design, Design, "design", SimulationError, "Design (from ude_design.design.design)")
    require(scenario, Scenario, "scenario", SimulationError, "Scenario (from scenario_from_table)")
    return Simulator(design, scenario.plant, precision=precision, lib_dir=lib_dir,
                     cache_dir=cache_dir).run(scenario, float_measurement=float_measurement)
