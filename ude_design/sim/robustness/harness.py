"""The batched closed-loop harness in C: many samples per call, metrics in C.

One C translation unit per campaign and design: the generated controller
library (included as source, so its ``step`` inlines), the campaign plant of
:mod:`.model` printed by :mod:`ude_design.codegen.cemit`, and ``ude_batch``,
which simulates ``B`` samples over ``N`` controller samples in one call:

* time outer, samples inner: the terms of the plant that depend on ``t`` alone
  are computed once per time step (at the ``2 substeps + 1`` RK4 stage times)
  and shared by every sample of the batch; the reference is an array shared too;
* per sample: measure (with the input applied at the end of the last interval,
  ``u0`` before the first sample; ``+ noise``, rounded to the resolution), ``step`` the
  controller, delay ``u`` by the sample's delay, integrate the plant by classical
  RK4 with ``substeps`` steps (a delay that is not a whole number of substeps
  splits the substep in which the delayed input switches), and accumulate the
  metrics of :mod:`ude_design.sim.metrics` (max error after the transient, sum of
  squared errors, peak ``|u|``, the error envelopes of the last two quarters; in
  the last quarter, the steps with an input on a saturation limit, ``sat_last``,
  and the turns of the first output's error, ``turns_last``: how often it changes
  direction, the sign of an oscillation; ``e_prev`` and ``de_dir`` are their work);
* measurement noise is Gaussian from a counter-based generator keyed by
  ``(seed, sample index, step, channel)`` (splitmix64 finaliser, Box-Muller), so a
  sample's noise does not depend on which batch or worker runs it;
* a state that is not finite or beyond ``1e6`` ends that sample: a verdict
  (``unstable``), not a crash.

The same translation unit holds ``ude_step_batch``, host verification's step
equivalence (:mod:`ude_design.verify.batch`): ``output``, ``update`` and ``step`` of
the library on an array of samples in one call. The library included is the
double one generated from the design (the campaign) or any library's own files
(``lib``: verification includes the double or float library under test).

The harness is compiled with ``-O3 -ffp-contract=off`` (no fused multiply-add
contraction, so the results do not depend on the compiler's choice).
:class:`~.runner.BatchHarness` drives the shared object through ctypes.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
import sympy as sp

from ...codegen.cemit import emit_function
from ...codegen.clib import _cc
from ...codegen.export import generate_library
from ...errors import BuildError
from ...cache import cache_dir as guarded_cache_dir, cached_object, object_from_bytes
from ...model.bridge import to_casadi
from ...model.plant import TIME
from .model import SamplePlant, split_time_terms

__all__ = ["HarnessBuild", "harness_source", "build_harness", "CFLAGS", "NOUT", "OUT_FIELDS"]

CFLAGS = ["-std=c99", "-O3", "-ffp-contract=off", "-fno-fast-math", "-shared", "-fPIC"]

#: Per-sample outputs of ``ude_batch``, in order.
OUT_FIELDS = ("completed", "diverged", "max_err_after", "sumsq_err", "peak_u", "e0",
              "last_quarter", "third_quarter", "faults", "init_failed", "sat_last", "turns_last",
              "e_prev", "de_dir")
NOUT = len(OUT_FIELDS)


@dataclass(frozen=True)
class HarnessBuild:
    """A compiled harness: the shared object's bytes and what the runner needs to know."""

    so_bytes: bytes
    sha256: str
    meta: dict

    def to_path(self, directory: str | Path) -> Path:
        """Write the shared object (once) to ``directory`` and return its path."""
        return object_from_bytes(guarded_cache_dir(directory), f"ude_batch_{self.sha256[:20]}.so",
                                 self.so_bytes, self.sha256)


def _syms_sx(sp_syms, name):
    v = ca.SX.sym(name, max(len(sp_syms), 1))
    return v, {s: v[i] for i, s in enumerate(sp_syms)}


def _cfun(fname, exprs, groups, outvar, outn, prefix):
    """C function ``static void fname(<groups>, double *outvar)`` evaluating ``exprs``."""
    sx_in, mapping, c_in, params = [], {}, [], []
    for gname, syms, ctype in groups:
        if ctype == "scalar":
            v = ca.SX.sym(gname, 1)
            if syms:
                mapping[syms[0]] = v[0]
            sx_in.append(v)
            c_in.append([gname])
            params.append(f"double {gname}")
        else:
            v, mp = _syms_sx(syms, gname)
            mapping.update(mp)
            sx_in.append(v)
            c_in.append([f"{gname}[{i}]" for i in range(v.size1())])
            params.append(f"const double *{gname}")
    vals = to_casadi(list(exprs), mapping) if exprs else []
    f = ca.Function(fname, sx_in, [ca.vertcat(*vals) if vals else ca.SX(1, 1)])
    nout = max(len(exprs), 1)
    body = emit_function(f, c_in, [[f"{outvar}[{i}]" for i in range(nout)]], "double", prefix)
    lines = [f"static inline void {fname}({', '.join(params)}, double *{outvar})", "{"]
    lines += ["    (void)" + g[0] + ";" for g in groups]
    lines += ["    " + ln for ln in body]
    lines += ["}", ""]
    return lines


def harness_source(design, sp_plant: SamplePlant, name: str,
                   bumpless: bool = False, precision: str = "double") -> tuple[str, dict]:
    """C source of the batched harness and its metadata (sizes, time terms);
    ``bumpless``: every sample starts with ``init_bumpless`` at ``u0`` ([simulation].start);
    ``precision``: the included library's (meta only: the C follows ``<name>_real``)."""
    plant = design.plant
    n, m = plant.n, plant.m
    c = design.controller
    nmeas, nref, ns = len(c.meas), len(c.ref), c.nstate
    exprs = list(sp_plant.rhs) + list(sp_plant.out) + list(sp_plant.meas)
    new, terms = split_time_terms(exprs)
    rhs, out, meas = new[:n], new[n:n + m], new[n + m:]
    tts = [s for s, _ in terms]
    ntt = max(len(tts), 1)
    xs, us, ps = list(plant.states), list(plant.inputs), list(sp_plant.p)
    groups = [("x", xs, "vec"), ("u", us, "vec"), ("p", ps, "vec"), ("tt", tts, "vec"),
              ("t", [TIME], "scalar")]
    NAME = name.upper()
    src = ["/* batched closed-loop simulation harness (generated; see ude_design/sim/robustness) */",
           "#include <math.h>", "#include <stdint.h>", "#include <stddef.h>",
           f"#include \"{name}.c\"", "",
           f"#define NX {n}", f"#define NU {m}", f"#define NP {max(len(ps), 1)}", f"#define NTT {ntt}",
           f"#define NM {NAME}_NMEAS", f"#define NR {NAME}_NREF", f"#define NS {ns}",
           f"#define NOUT {NOUT}", "#define W (3 * NU + NS + NX + NM)",
           f"#define ND {NAME}_NY", "#define WS (2 * (NU + ND + NS))", ""]
    src += _cfun("time_terms", [e for _, e in terms], [("t", [TIME], "scalar")], "tt", ntt, "a")
    src += _cfun("plant_rhs", rhs, groups, "dx", n, "b")
    src += _cfun("plant_out", out, groups, "y", m, "c")
    src += _cfun("plant_meas", meas, groups, "mv", nmeas, "e")
    # offsets of r_i (the reference value) in ref[]
    offs, off = [], 0
    for lam in design.analysis.relative_degree:
        offs.append(off)
        off += lam + 1
    src.append(f"static const int ref_off[NU] = {{{', '.join(str(o) for o in offs)}}};")
    sat = design.saturation or ()

    def lim(v):
        return repr(float(v)) if np.isfinite(v) else ("HUGE_VAL" if v > 0 else "-HUGE_VAL")
    src.append(f"#define NSAT {1 if sat else 0}")
    src.append("static const double sat_lo[NU] = {"
               + ", ".join(lim(sat[i][0]) if sat else "-HUGE_VAL" for i in range(m)) + "};")
    src.append("static const double sat_hi[NU] = {"
               + ", ".join(lim(sat[i][1]) if sat else "HUGE_VAL" for i in range(m)) + "};")
    src.append("")
    # the start of every sample: init_bumpless at the operating input u0, or init
    src += [f"static int ude_start({name}_state *s, const {name}_real *m, const double *u0)", "{"]
    if bumpless:
        src += [f"    {name}_real ub[NU];", "    int i;",
                f"    for (i = 0; i < NU; ++i) ub[i] = ({name}_real)u0[i];",
                f"    return {name}_init_bumpless(s, m, ub) & ~{NAME}_CLAMPED;"]
    else:
        src += ["    (void)u0;", f"    return {name}_init(s, m);"]
    src += ["}", ""]
    body = _C_BODY.replace("@STATE_TRAJ@", "                for (i = 0; i < NS; ++i) row[3 * NU + i] = "
                           "(double)st[b].x[i];" if ns else "")
    src += body.replace("NAME_", f"{name}_").splitlines()
    step = _C_STEP
    for key, text in (("@SET_X@", "s->x[i] = X[k * NS + i];"),
                      ("@GET_X1@", "o[NU + ND + i] = (double)s->x[i];"),
                      ("@GET_X2@", "o[2 * NU + 2 * ND + NS + i] = (double)s->x[i];")):
        step = step.replace(key, f"        for (i = 0; i < NS; ++i) {text}" if ns else "")
    src += step.replace("NAME_", f"{name}_").splitlines()
    meta = {"name": name, "precision": precision, "n": n, "m": m, "nmeas": nmeas, "nref": nref,
            "nstate": ns, "ny": len(c.d_hat),
            "np": len(ps), "ntt": len(tts), "time_terms": [sp.sstr(e) for _, e in terms],
            "varied": list(sp_plant.varied), "which": sp_plant.which, "nout": NOUT,
            "out_fields": list(OUT_FIELDS), "traj_width": 3 * m + ns + n + nmeas}
    return "\n".join(src) + "\n", meta


_C_BODY = r"""
/* counter-based Gaussian noise: splitmix64 finaliser on (seed, index, counter) */
static uint64_t ude_mix64(uint64_t z)
{
    z ^= z >> 30;
    z *= 0xBF58476D1CE4E5B9ULL;
    z ^= z >> 27;
    z *= 0x94D049BB133111EBULL;
    z ^= z >> 31;
    return z;
}

static uint64_t ude_hash3(uint64_t a, uint64_t b, uint64_t c)
{
    uint64_t h = ude_mix64(a + 0x9E3779B97F4A7C15ULL);
    h = ude_mix64(h ^ (b + 0x632BE59BD9B4E019ULL));
    h = ude_mix64(h ^ (c + 0x8CB92BA72F3D8DD7ULL));
    return h;
}

static double ude_unit(uint64_t h)
{
    return (double)(h >> 11) * (1.0 / 9007199254740992.0);
}

static double ude_gauss(uint64_t seed, uint64_t idx, uint64_t ctr)
{
    double u1 = 1.0 - ude_unit(ude_hash3(seed, idx, 2u * ctr));
    double u2 = ude_unit(ude_hash3(seed, idx, 2u * ctr + 1u));
    return sqrt(-2.0 * log(u1)) * cos(6.283185307179586 * u2);
}

static inline void ude_rk4(double *x, const double *u, const double *p, double t, double h,
                    const double *tt0, const double *tth, const double *tt1)
{
    double k1[NX], k2[NX], k3[NX], k4[NX], tmp[NX];
    int i;
    plant_rhs(x, u, p, tt0, t, k1);
    for (i = 0; i < NX; ++i) tmp[i] = x[i] + 0.5 * h * k1[i];
    plant_rhs(tmp, u, p, tth, t + 0.5 * h, k2);
    for (i = 0; i < NX; ++i) tmp[i] = x[i] + 0.5 * h * k2[i];
    plant_rhs(tmp, u, p, tth, t + 0.5 * h, k3);
    for (i = 0; i < NX; ++i) tmp[i] = x[i] + h * k3[i];
    plant_rhs(tmp, u, p, tt1, t + h, k4);
    for (i = 0; i < NX; ++i) x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

/* one RK4 step over [t, t + h] with the stage terms computed here (split substeps) */
static void ude_rk4_at(double *x, const double *u, const double *p, double t, double h)
{
    double a[NTT], b[NTT], c[NTT];
    time_terms(t, a);
    time_terms(t + 0.5 * h, b);
    time_terms(t + h, c);
    ude_rk4(x, u, p, t, h, a, b, c);
}

long ude_batch_state_size(void)
{
    return (long)sizeof(NAME_state);
}

long ude_batch_traj_width(void)
{
    return (long)W;
}

/*
 * Simulate B samples over N controller samples.  Per sample b: P[b*NP..] the plant
 * inputs p, delay[b] (s), noise[b*NM..] the std per measurement entry, qstep[b*NM..]
 * the resolution per measurement entry (0: none), index[b] its sample index (noise
 * key).  Shared: x0, ref (N*NR), after (N: 1 where the metrics' window is open),
 * u0 (the input before the first sample, for delays).  Work arrays: ubuf (B*L*NU),
 * st (B states), X (B*NX), ttw ((2*sub+1)*NTT).  out: B*NOUT (OUT_FIELDS).
 * traj: NULL, or B*N*W doubles [y, u, d_hat, s, x, meas] per step.
 */
int ude_batch(long B, long N, int sub, double T, double blowup, const double *x0,
              const double *ref, const unsigned char *after, const double *u0,
              const double *P, const double *delay, const double *noise, const double *qstep,
              const long long *index, unsigned long long seed,
              long L, double *ubuf, NAME_state *st, double *X, double *ttw,
              double *out, double *traj)
{
    long b, k;
    int i, j;
    const double h = T / (double)sub;
    const long q = N / 4 > 0 ? N / 4 : 1;
    const int nstage = 2 * sub + 1;
    for (b = 0; b < B; ++b) {
        double *o = out + b * NOUT;
        for (i = 0; i < NOUT; ++i) o[i] = 0.0;
        o[2] = -1.0;
        for (i = 0; i < NX; ++i) X[b * NX + i] = x0[i];
        for (k = 0; k < L; ++k)
            for (i = 0; i < NU; ++i) ubuf[(b * L + k) * NU + i] = u0[i];
    }
    for (k = 0; k < N; ++k) {
        const double t = (double)k * T;
        const double *r = ref + k * NR;
        for (j = 0; j < nstage; ++j) time_terms(t + 0.5 * h * (double)j, ttw + j * NTT);
        for (b = 0; b < B; ++b) {
            double *o = out + b * NOUT;
            double *x = X + b * NX;
            const double *p = P + b * NP;
            double *ub = ubuf + b * L * NU;
            double xm[NM], y[NU], uu[NU], unew[NU], uold[NU];
            NAME_real mm[NM], rr[NR], uc[NU], dh[NU];
            long K;
            double f, dsteps;
            int rc;
            if (o[1] != 0.0) continue;
            dsteps = delay[b] / T;
            K = (long)floor(dsteps + 1e-9);
            f = dsteps - (double)K;
            if (f < 1e-9) f = 0.0;
            /* what the plant receives at t: the input of the end of the last interval,
               u_(k-K-1) (u0 before the first sample); the measurement and output see it */
            for (i = 0; i < NU; ++i) uu[i] = k - K - 1 >= 0 ? ub[((k - K - 1) % L) * NU + i] : u0[i];
            plant_meas(x, uu, p, ttw, t, xm);
            for (i = 0; i < NM; ++i) {
                const double sd = noise[b * NM + i], qs = qstep[b * NM + i];
                if (sd > 0.0) xm[i] += sd * ude_gauss((uint64_t)seed, (uint64_t)index[b],
                                                      (uint64_t)k * (uint64_t)NM + (uint64_t)i);
                if (qs > 0.0) xm[i] = qs * floor(xm[i] / qs + 0.5);
                mm[i] = (NAME_real)xm[i];
            }
            if (k == 0 && ude_start(&st[b], mm, u0) != 0) {
                o[1] = 1.0;
                o[9] = 1.0;
                continue;
            }
            for (i = 0; i < NR; ++i) rr[i] = (NAME_real)r[i];
            rc = NAME_step(&st[b], mm, rr, uc, dh);
            if (rc != 0) o[8] += 1.0;
            for (i = 0; i < NU; ++i) ub[(k % L) * NU + i] = (double)uc[i];
            plant_out(x, uu, p, ttw, t, y);
            for (i = 0; i < NU; ++i) {
                const double e = r[ref_off[i]] - y[i];
                const double ae = fabs(e);
                const double au = fabs((double)uc[i]);
                double ea = 0.0;
                o[3] += e * e;
                if (au > o[4] || au != au) o[4] = au;
                if (k == 0 && ae > o[5]) o[5] = ae;
                if (after[k]) {
                    if (ae > o[2]) o[2] = ae;
                    ea = ae;
                }
                if (k >= N - q) {
                    if (ea > o[6]) o[6] = ea;
                } else if (k >= N - 2 * q) {
                    if (ea > o[7]) o[7] = ea;
                }
            }
            if (k >= N - q && NSAT) {          /* an input on a saturation limit */
                int on = 0;
                for (i = 0; i < NU; ++i) {
                    const double uv = (double)uc[i];
                    if (fabs(uv - sat_hi[i]) <= 1e-9 * fmax(1.0, fabs(sat_hi[i]))
                        || fabs(uv - sat_lo[i]) <= 1e-9 * fmax(1.0, fabs(sat_lo[i]))) on = 1;
                }
                if (on) o[10] += 1.0;
            }
            {                                   /* turns of the first output's error */
                const double ev = r[ref_off[0]] - y[0];
                if (k > 0) {
                    const double de = ev - o[12];
                    if (fabs(de) > 1e-12 * (fabs(ev) + fabs(o[12])) && de == de) {
                        const double dir = de > 0.0 ? 1.0 : -1.0;
                        if (k >= N - q && o[13] != 0.0 && dir != o[13]) o[11] += 1.0;
                        o[13] = dir;
                    }
                }
                o[12] = ev;
            }
            if (traj != NULL) {
                double *row = traj + (b * N + k) * W;
                for (i = 0; i < NU; ++i) {
                    row[i] = y[i];
                    row[NU + i] = (double)uc[i];
                    row[2 * NU + i] = (double)dh[i];
                }
@STATE_TRAJ@
                for (i = 0; i < NX; ++i) row[3 * NU + NS + i] = x[i];
                for (i = 0; i < NM; ++i) row[3 * NU + NS + NX + i] = xm[i];
            }
            /* the delayed input over [t, t + T): u_(k-K-1) before t + f T, u_(k-K) after */
            for (i = 0; i < NU; ++i) {
                unew[i] = k - K >= 0 ? ub[((k - K) % L) * NU + i] : u0[i];
                uold[i] = k - K - 1 >= 0 ? ub[((k - K - 1) % L) * NU + i] : u0[i];
            }
            if (f == 0.0) {
                for (j = 0; j < sub; ++j)
                    ude_rk4(x, unew, p, t + (double)j * h, h, ttw + (2 * j) * NTT,
                            ttw + (2 * j + 1) * NTT, ttw + (2 * j + 2) * NTT);
            } else {
                const double s = f * (double)sub;
                const int js = (int)floor(s);
                const double fr = s - (double)js;
                for (j = 0; j < sub; ++j) {
                    const double tj = t + (double)j * h;
                    if (j < js) {
                        ude_rk4(x, uold, p, tj, h, ttw + (2 * j) * NTT, ttw + (2 * j + 1) * NTT,
                                ttw + (2 * j + 2) * NTT);
                    } else if (j > js || fr < 1e-9) {
                        ude_rk4(x, unew, p, tj, h, ttw + (2 * j) * NTT, ttw + (2 * j + 1) * NTT,
                                ttw + (2 * j + 2) * NTT);
                    } else {
                        ude_rk4_at(x, uold, p, tj, fr * h);
                        ude_rk4_at(x, unew, p, tj + fr * h, (1.0 - fr) * h);
                    }
                }
            }
            o[0] = (double)(k + 1);
            for (i = 0; i < NX; ++i) {
                if (!isfinite(x[i]) || fabs(x[i]) > blowup) {
                    o[1] = 1.0;
                    break;
                }
            }
        }
    }
    return 0;
}
"""


_C_STEP = r"""
long ude_step_width(void)
{
    return (long)WS;
}

/*
 * Step equivalence of N samples, on the one state *s in the order per-sample calls
 * would take: per sample k with ok[k] set, x = X[k]; output(M[k], R[k]) -> u, d_hat;
 * update(M[k], R[k], UA[k]) -> the next state; x = X[k] again; step(M[k], R[k]) -> u,
 * d_hat and the next state.  A non-zero return code clears ok[k] and ends the sample.
 * out: N * WS doubles per sample [u, d_hat, x_next (output, update); u, d_hat, x_next
 * (step)].
 */
int ude_step_batch(long N, NAME_state *s, const NAME_real *X, const NAME_real *M,
                   const NAME_real *R, const NAME_real *UA, unsigned char *ok, double *out)
{
    long k;
    int i;
    (void)X;
    for (k = 0; k < N; ++k) {
        const NAME_real *mk = M + k * NM, *rk = R + k * NR;
        double *o = out + k * WS;
        NAME_real u[NU], d[ND];
        if (!ok[k]) continue;
@SET_X@
        if (NAME_output(s, mk, rk, u, d) != 0) {
            ok[k] = 0;
            continue;
        }
        for (i = 0; i < NU; ++i) o[i] = (double)u[i];
        for (i = 0; i < ND; ++i) o[NU + i] = (double)d[i];
        if (NAME_update(s, mk, rk, UA + k * NU) != 0) {
            ok[k] = 0;
            continue;
        }
@GET_X1@
@SET_X@
        if (NAME_step(s, mk, rk, u, d) != 0) {
            ok[k] = 0;
            continue;
        }
        for (i = 0; i < NU; ++i) o[NU + ND + NS + i] = (double)u[i];
        for (i = 0; i < ND; ++i) o[2 * NU + ND + NS + i] = (double)d[i];
@GET_X2@
    }
    return 0;
}
"""


def _cache_dir(cache_dir=None) -> Path:
    return guarded_cache_dir(cache_dir)


def build_harness(design, sp_plant: SamplePlant, *, cache_dir=None,
                  start: str = "cold", lib=None) -> HarnessBuild:
    """Generate the double library and the harness, compile (cached by content hash).

    Parameters
    ----------
    design : Design
    sp_plant : SamplePlant
        The plant the harness simulates (:func:`~.model.sample_plant`).
    cache_dir : str or pathlib.Path, optional
        The build cache (default: the per-user cache of :mod:`ude_design.cache`).
    start : {"cold", "bumpless"}
        The scenario's ``[simulation].start`` (a library without a controller state,
        iol, starts with init either way).
    lib : CLibrary, optional
        The library to include (anything with ``source``, ``header`` and ``manifest``,
        double or float); default: the double library generated from ``design``.

    Raises
    ------
    BuildError
        When the compiler fails.
    """
    name = design.plant.name
    lib = lib if lib is not None else generate_library(design, "double")
    hsrc, meta = harness_source(design, sp_plant, name,
                                bumpless=start == "bumpless" and bool(lib.manifest["init_bumpless"]),
                                precision=lib.manifest["precision"])
    cc = _cc()
    key = hashlib.sha256("\0".join([lib.source, lib.header, hsrc, " ".join(CFLAGS), cc]).encode()
                         ).hexdigest()
    cache = _cache_dir(cache_dir)

    def build(out: Path) -> None:
        with tempfile.TemporaryDirectory(prefix="ude_batch_") as tmp:
            tdir = Path(tmp)
            (tdir / f"{name}.c").write_text(lib.source)
            (tdir / f"{name}.h").write_text(lib.header)
            (tdir / "harness.c").write_text(hsrc)
            cmd = [cc, *CFLAGS, "-I", str(tdir), str(tdir / "harness.c"), "-o", str(out), "-lm"]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise BuildError("building the batched simulation harness failed: "
                                 f"{(proc.stderr.strip().splitlines() or ['?'])[0]}")

    so = cached_object(cache, f"batch_{name}_{key[:20]}.so", key, build)
    data = so.read_bytes()
    sha = hashlib.sha256(data).hexdigest()
    meta = dict(meta, source_key=key)
    return HarnessBuild(so_bytes=data, sha256=sha, meta=json.loads(json.dumps(meta)))
