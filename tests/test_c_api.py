"""The C library contract (docs/c-api.md), checked by a C99 program compiled against
the generated libraries with the strict flags.

The program (``CONTRACT_C`` below; ``ctl_``/``CTL_`` stand for the library's
prefix) prints ``CHECK <name> <0|1>`` and ``VALUE <name> <number>`` lines; the
Python side requires every check and compares the values with facts read
independently of the code under test (the plant files, the paper's design).

Reference values inside the program come from the contract, never from pasted
numbers: after ``init`` the observer estimate equals ``meas0``; a sample with a
bad measurement advances the state exactly as ``update`` with the measurement
replaced by the observer's own prediction (``y = x[0]``, i.e. no output-error
correction; under tustin, zoh and rk4 the uncorrected observer has a kernel of its
own, whose map ``tests/test_c_discretization.py`` checks, and the reference is
``update`` with the bad measurement) or, for the structures that measure states/derivatives, by the last
good measurement; a sample with a bad reference advances it with the last good
reference; held outputs equal those of the last good sample.

``step`` against ``output`` then ``update``: bit for bit where ``step`` runs the
same kernels (saturated designs); where it runs the fused kernel (no
saturation: ``ua = u`` substituted symbolically, see ``ude_design/graph.py``) the
state agrees to rounding only, and that is what is asserted there.
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest

from ude_design.codegen.clib import load_controller
from ude_design.codegen.export import generate_library, write_library
from ude_design.pipeline import load_design

ROOT = Path(__file__).resolve().parents[1]
GENERATED = ROOT / "generated"
EXAMPLES = ROOT / "examples"
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
          "-Wconversion", "-Wshadow"]
GCC = shutil.which("gcc")

pytestmark = pytest.mark.skipif(GCC is None, reason="host gcc missing")

CONTRACT_C = r"""
/* Contract checks of docs/c-api.md; prefix placeholders ctl_/CTL_ are replaced. */
#include <float.h>
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "ctl.h"

typedef ctl_real real;

#ifdef IS_FLOAT
#define BIG ((real)3e38)
#define REAL_MAX FLT_MAX
#else
#define BIG ((real)1e308)
#define REAL_MAX DBL_MAX
#endif

static int n_fail = 0;

static void check(const char *name, int ok)
{
    printf("CHECK %s %d\n", name, ok ? 1 : 0);
    if (!ok) {
        n_fail++;
    }
}

static void value(const char *name, double v)
{
    printf("VALUE %s %.17g\n", name, v);
}

static void meas_at(int k, real m[])
{
    int i;
    for (i = 0; i < CTL_NMEAS; ++i) {
        m[i] = (real)(0.01 * (double)((k * 7 + i * 3) % 11) - 0.04);
    }
}

static void ref_at(int k, real r[])
{
    int j;
    for (j = 0; j < CTL_NREF; ++j) {
        r[j] = (real)(0.02 * (double)((k + 2 * j) % 5));
    }
}

static int same(const void *a, const void *b, size_t n)
{
    return memcmp(a, b, n) == 0;
}

/* states equal except for the fault counters (faults, numeric_run) */
static int same_but_faults(const ctl_state *a, const ctl_state *b)
{
    ctl_state c;
    memcpy(&c, b, sizeof c);
    c.faults = a->faults;
    c.numeric_run = a->numeric_run;
    return same(a, &c, sizeof c);
}

/* what update() returns for the reference sample: OK, or ERR_MEAS where the reference is
   update() with the bad measurement itself (observers under tustin/zoh/rk4, set below) */
#ifndef REF_RC
#define REF_RC 0
#endif

/* the measurement the library must use in place of a bad one (set by the test generator) */
static void predicted_meas(const ctl_state *c, real pm[])
{
    (void)c;
@PRED@
}

static int all_zero(const real *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (v[i] != (real)0) {
            return 0;
        }
    }
    return 1;
}

int main(void)
{
    ctl_state s, s0, c, c2, before;
    real m0[CTL_NMEAS], m[CTL_NMEAS], bad_m[CTL_NMEAS], pm[CTL_NMEAS];
    real r[CTL_NREF], bad_r[CTL_NREF];
    real u[CTL_NU], u2[CTL_NU], u_good[CTL_NU], d[CTL_NY], d2[CTL_NY], d_good[CTL_NY];
    real ua[CTL_NU];
    int rc, rc2, i, k, ok;
    unsigned long f0;

    /* ---- macros */
    value("NY", (double)CTL_NY);
    value("NU", (double)CTL_NU);
    value("NMEAS", (double)CTL_NMEAS);
    value("NREF", (double)CTL_NREF);
    value("NSTATE", (double)CTL_NSTATE);
    value("DT", (double)CTL_DT);
    value("REF_OUT", (double)CTL_REF_OUT);
    value("OK", (double)CTL_OK);
    value("ERR_MEAS", (double)CTL_ERR_MEAS);
    value("ERR_REF", (double)CTL_ERR_REF);
    value("ERR_NUMERIC", (double)CTL_ERR_NUMERIC);
    value("ERR_SINGULAR", (double)CTL_ERR_SINGULAR);
    check("dt_is_real", sizeof(CTL_DT) == sizeof(real));

    /* ---- init: bad meas0 leaves *s untouched */
    meas_at(0, m0);
    {
        const real bads[3] = {(real)NAN, (real)INFINITY, -(real)INFINITY};
        ok = 1;
        for (k = 0; k < 3; ++k) {
            for (i = 0; i < CTL_NMEAS; ++i) {
                memcpy(bad_m, m0, sizeof m0);
                bad_m[i] = bads[k];
                memset(&s, 0xA5, sizeof s);
                memcpy(&before, &s, sizeof s);
                rc = ctl_init(&s, bad_m);
                ok = ok && rc == CTL_ERR_MEAS && same(&s, &before, sizeof s);
            }
        }
        check("init_bad_meas0_untouched", ok);
    }
    memset(&s, 0, sizeof s);
    rc = ctl_init(&s, m0);
    check("init_ok", rc == CTL_OK);
    check("init_faults_zero", s.faults == 0UL);
    check("init_u_last_zero", all_zero(s.u_last, CTL_NU));
    check("init_d_hat_last_zero", all_zero(s.d_hat_last, CTL_NY));
#ifdef OBSERVER
    /* observer: y_hat = y(0), higher derivatives and UDE state 0 (single output) */
    check("init_x0_is_meas0", s.x[0] == m0[0]);
    check("init_x_rest_zero", all_zero(s.x + 1, CTL_NSTATE - 1));
#endif
    ref_at(0, r);
    rc = ctl_output(&s, m0, r, u, d);
    check("init_output_dhat_zero", rc == CTL_OK && all_zero(d, CTL_NY));
    memcpy(&s0, &s, sizeof s);

    /* ---- a fault before the first good step: u = 0, d_hat = 0 */
    for (i = 0; i < CTL_NMEAS; ++i) {
        bad_m[i] = m0[i];
    }
    bad_m[0] = (real)NAN;
    for (i = 0; i < CTL_NU; ++i) {
        u[i] = (real)99;
    }
    for (i = 0; i < CTL_NY; ++i) {
        d[i] = (real)99;
    }
    memcpy(&c, &s, sizeof s);
    rc = ctl_step(&c, bad_m, r, u, d);
    check("first_bad_rc", (rc & CTL_ERR_MEAS) != 0);
    check("first_bad_u_zero", all_zero(u, CTL_NU));
    check("first_bad_dhat_zero", all_zero(d, CTL_NY));
    check("first_bad_faults", c.faults == 1UL);

    /* ---- init on a running state: bad meas0 untouched, good meas0 resets */
    memcpy(&before, &c, sizeof c);
    rc = ctl_init(&c, bad_m);
    check("reinit_bad_untouched", rc == CTL_ERR_MEAS && same(&c, &before, sizeof c) && c.faults == 1UL);
    for (k = 1; k <= 5; ++k) {
        meas_at(k, m);
        ref_at(k, r);
        (void)ctl_step(&c, m, r, u, d);
    }
    rc = ctl_init(&c, m0);
    check("reinit_resets", rc == CTL_OK && same(&c, &s0, sizeof c));

    /* ---- run some good samples */
    for (k = 1; k <= 50; ++k) {
        meas_at(k, m);
        ref_at(k, r);
        rc = ctl_step(&s, m, r, u_good, d_good);
        if (rc != CTL_OK) {
            break;
        }
    }
    check("good_steps_ok", rc == CTL_OK && s.faults == 0UL);
#ifndef NO_ESTIMATOR
    check("good_dhat_nonzero", !all_zero(d_good, CTL_NY));
#endif
    check("good_u_nonzero", !all_zero(u_good, CTL_NU));
    check("u_last_is_u", same(s.u_last, u_good, sizeof u_good));
    check("d_hat_last_is_dhat", same(s.d_hat_last, d_good, sizeof d_good));

    /* ---- output: no side effects, same u and d_hat as step */
    meas_at(51, m);
    ref_at(51, r);
    memcpy(&before, &s, sizeof s);
    rc = ctl_output(&s, m, r, u, d);
    check("output_ok", rc == CTL_OK);
    check("output_no_side_effects", same(&s, &before, sizeof s));
    rc2 = ctl_output(&s, m, r, u2, NULL);
    check("output_null_dhat", rc2 == CTL_OK && same(u, u2, sizeof u));
    memcpy(&c, &s, sizeof s);
    rc2 = ctl_step(&c, m, r, u2, d2);
    check("step_ok", rc2 == CTL_OK);
    check("output_u_equals_step_u", same(u, u2, sizeof u));
    check("output_dhat_equals_step_dhat", same(d, d2, sizeof d));
    /* step == output then update with the returned u */
    memcpy(&c2, &s, sizeof s);
    rc = ctl_update(&c2, m, r, u);
    check("update_ok", rc == CTL_OK);
    check("step_u_last_equals_update", same(c.u_last, c2.u_last, sizeof c.u_last));
    check("step_d_hat_last_equals_update", same(c.d_hat_last, c2.d_hat_last, sizeof c.d_hat_last));
    check("step_faults_equals_update", c.faults == c2.faults);
#if CTL_NSTATE > 0
    {
        double err = 0.0, scale = 0.0;
        for (i = 0; i < CTL_NSTATE; ++i) {
            double e = fabs((double)c.x[i] - (double)c2.x[i]);
            double a = fabs((double)s.x[i]);
            err = e > err ? e : err;
            scale = a > scale ? a : scale;
        }
        value("step_vs_update_abs_err", err);
        value("state_scale", scale);
        value("step_x_bitwise_equals_update", same(c.x, c2.x, sizeof c.x) ? 1.0 : 0.0);
    }
#endif
    /* d_hat = NULL in step */
    memcpy(&c2, &s, sizeof s);
    rc = ctl_step(&c2, m, r, u, NULL);
    check("step_null_dhat", rc == CTL_OK && same(&c2, &c, sizeof c) && same(u, u2, sizeof u));

    /* advance s by this sample */
    rc = ctl_step(&s, m, r, u_good, d_good);

    /* ---- bad measurement in step */
    {
        const real bads[3] = {(real)NAN, (real)INFINITY, -(real)INFINITY};
        for (k = 0; k < 3; ++k) {
            char name[64];
            ref_at(52, r);
            meas_at(52, bad_m);
            bad_m[0] = bads[k];
            memcpy(&c, &s, sizeof s);
            predicted_meas(&c, pm);
            rc2 = ctl_update(&c, pm, r, s.u_last);     /* the reference: update with y = prediction */
            f0 = s.faults;
            memcpy(&before, &s, sizeof s);
            rc = ctl_step(&s, bad_m, r, u, d);
            sprintf(name, "bad_meas_step_rc_%d", k);
            check(name, rc == CTL_ERR_MEAS && rc2 == REF_RC);
            sprintf(name, "bad_meas_step_u_held_%d", k);
            check(name, same(u, u_good, sizeof u));
            sprintf(name, "bad_meas_step_dhat_held_%d", k);
            check(name, same(d, d_good, sizeof d));
            sprintf(name, "bad_meas_step_faults_%d", k);
            check(name, s.faults == f0 + 1UL);
            sprintf(name, "bad_meas_step_u_last_%d", k);
            check(name, same(s.u_last, u_good, sizeof u_good) && same(s.d_hat_last, d_good, sizeof d_good));
#if CTL_NSTATE > 0
            sprintf(name, "bad_meas_step_x_advanced_%d", k);
            check(name, !same(s.x, before.x, sizeof s.x));
            sprintf(name, "bad_meas_step_x_is_prediction_update_%d", k);
            check(name, same(s.x, c.x, sizeof s.x));
#endif
        }
    }
    /* ---- bad measurement in update */
    meas_at(53, bad_m);
    bad_m[CTL_NMEAS - 1] = (real)NAN;
    ref_at(53, r);
    for (i = 0; i < CTL_NU; ++i) {
        ua[i] = (real)0.5;
    }
    memcpy(&c, &s, sizeof s);
    predicted_meas(&c, pm);
    rc2 = ctl_update(&c, pm, r, ua);
    f0 = s.faults;
    memcpy(&before, &s, sizeof s);
    rc = ctl_update(&s, bad_m, r, ua);
    check("bad_meas_update_rc", rc == CTL_ERR_MEAS && rc2 == REF_RC);
    check("bad_meas_update_faults", s.faults == f0 + 1UL);
    check("bad_meas_update_d_hat_last_held", same(s.d_hat_last, before.d_hat_last, sizeof d));
#if CTL_NSTATE > 0
    check("bad_meas_update_x_advanced", !same(s.x, before.x, sizeof s.x));
    check("bad_meas_update_x_is_prediction_update", same(s.x, c.x, sizeof s.x));
#endif
    /* good step again: the held values are those of the last good sample */
    meas_at(54, m);
    ref_at(54, r);
    rc = ctl_step(&s, m, r, u_good, d_good);
    check("recovered", rc == CTL_OK);

    /* ---- bad reference in step: u held, state advances with the last good reference */
    {
        real r_last[CTL_NREF];
        memcpy(r_last, r, sizeof r);
        meas_at(55, m);
        ref_at(55, bad_r);
        bad_r[CTL_NREF - 1] = (real)INFINITY;
        memcpy(&c, &s, sizeof s);
        rc2 = ctl_update(&c, m, r_last, s.u_last);
        f0 = s.faults;
        memcpy(&before, &s, sizeof s);
        rc = ctl_step(&s, m, bad_r, u, d);
        check("bad_ref_step_rc", rc == CTL_ERR_REF && rc2 == CTL_OK);
        check("bad_ref_step_u_held", same(u, u_good, sizeof u));
        check("bad_ref_step_dhat_held", same(d, d_good, sizeof d));
        check("bad_ref_step_faults", s.faults == f0 + 1UL);
#if CTL_NSTATE > 0
        check("bad_ref_step_x_advanced", !same(s.x, before.x, sizeof s.x));
        check("bad_ref_step_x_is_last_ref_update", same(s.x, c.x, sizeof s.x));
#endif
        /* both bad */
        meas_at(56, bad_m);
        bad_m[0] = (real)NAN;
        memcpy(&c, &s, sizeof s);
        predicted_meas(&c, pm);
        rc2 = ctl_update(&c, pm, r_last, s.u_last);
        f0 = s.faults;
        memcpy(&before, &s, sizeof s);
        rc = ctl_step(&s, bad_m, bad_r, u, NULL);
        check("both_bad_step_rc", rc == (CTL_ERR_MEAS | CTL_ERR_REF) && rc2 == REF_RC);
        check("both_bad_step_u_held", same(u, u_good, sizeof u));
        check("both_bad_step_faults", s.faults == f0 + 1UL);
#if CTL_NSTATE > 0
        check("both_bad_step_x_advanced", !same(s.x, before.x, sizeof s.x));
        check("both_bad_step_x_is_prediction_update", same(s.x, c.x, sizeof s.x));
#endif
        /* output with bad inputs: held values, no side effects */
        memcpy(&before, &s, sizeof s);
        rc = ctl_output(&s, bad_m, r_last, u, d);
        check("bad_meas_output", rc == CTL_ERR_MEAS && same(u, u_good, sizeof u) && same(d, d_good, sizeof d));
        rc = ctl_output(&s, m, bad_r, u, NULL);
        check("bad_ref_output", rc == CTL_ERR_REF && same(u, u_good, sizeof u));
        check("bad_output_no_side_effects", same(&s, &before, sizeof s));
    }

    /* ---- non-finite u_applied */
    meas_at(57, m);
    ref_at(57, r);
    for (i = 0; i < CTL_NU; ++i) {
        memcpy(ua, s.u_last, sizeof ua);
        ua[i] = (real)NAN;
        memcpy(&before, &s, sizeof s);
        rc = ctl_update(&s, m, r, ua);
        check("bad_ua_rc", rc == CTL_ERR_NUMERIC);
        check("bad_ua_faults", s.faults == before.faults + 1UL);
        check("bad_ua_unchanged", same_but_faults(&s, &before));
        ua[i] = -(real)INFINITY;
        memcpy(&before, &s, sizeof s);
        rc = ctl_update(&s, m, r, ua);
        check("bad_ua_inf_rc", rc == CTL_ERR_NUMERIC && same_but_faults(&s, &before)
              && s.faults == before.faults + 1UL);
    }

    /* ---- overflow: a computed u that is not finite */
    memcpy(&c, &s, sizeof s);
#if CTL_NSTATE > 0
    for (i = 0; i < CTL_NSTATE; ++i) {
        c.x[i] = BIG;
    }
    meas_at(58, m);
#else
    for (i = 0; i < CTL_NMEAS; ++i) {
        m[i] = BIG;
    }
#endif
    ref_at(58, r);
    memcpy(&before, &c, sizeof c);
    rc = ctl_output(&c, m, r, u, d);
    check("overflow_output_rc", rc == CTL_ERR_NUMERIC);
    check("overflow_output_held", same(u, u_good, sizeof u) && same(d, d_good, sizeof d));
    check("overflow_output_no_side_effects", same(&c, &before, sizeof c));
    rc = ctl_step(&c, m, r, u, d);
    check("overflow_step_rc", rc == CTL_ERR_NUMERIC);
    check("overflow_step_held", same(u, u_good, sizeof u) && same(d, d_good, sizeof d));
    check("overflow_step_faults", c.faults == before.faults + 1UL);
    check("overflow_step_nothing_committed", same_but_faults(&c, &before));
    check("overflow_step_numeric_run", c.numeric_run == before.numeric_run + 1UL);
    memcpy(&before, &c, sizeof c);
    rc = ctl_step(&c, m, r, u, NULL);
    check("overflow_step_null_dhat", rc == CTL_ERR_NUMERIC && same_but_faults(&c, &before));
#ifdef OBSERVER
    /* an update whose next state overflows (the output-error correction L e) */
    memset(ua, 0, sizeof ua);
    memcpy(&before, &c, sizeof c);
    rc = ctl_update(&c, m, r, ua);
    check("overflow_update_rc", rc == CTL_ERR_NUMERIC);
    check("overflow_update_nothing_committed", same_but_faults(&c, &before)
          && c.faults == before.faults + 1UL);
#endif

#ifdef OBSERVER
    /* only u overflows (x[1] = MAX/4: the outer loop's gain pushes u past MAX,
       the observer update stays finite) */
    memcpy(&c, &s, sizeof s);
    c.x[1] = REAL_MAX / (real)4;
    meas_at(59, m);
    ref_at(59, r);
    memcpy(&before, &c, sizeof c);
    rc = ctl_output(&c, m, r, u, d);
    check("u_overflow_output_rc", rc == CTL_ERR_NUMERIC && same(u, u_good, sizeof u));
    rc = ctl_step(&c, m, r, u, d);
    check("u_overflow_step_rc", rc == CTL_ERR_NUMERIC);
    check("u_overflow_step_held", same(u, u_good, sizeof u) && same(d, d_good, sizeof d));
    check("u_overflow_step_nothing_committed", same_but_faults(&c, &before)
          && c.faults == before.faults + 1UL);
#endif

    /* ---- reentrancy: two controllers interleaved = each alone */
    {
        ctl_state a, b, a1, b1;
        real ma[CTL_NMEAS], mb[CTL_NMEAS];
        real ua_seq[40][CTL_NU], ub_seq[40][CTL_NU], uu[CTL_NU], dd[CTL_NY];
        int bad = 0;
        memset(&a, 0, sizeof a);
        memset(&b, 0, sizeof b);
        memset(&a1, 0, sizeof a1);
        memset(&b1, 0, sizeof b1);
        meas_at(3, ma);
        meas_at(8, mb);
        (void)ctl_init(&a, ma);
        (void)ctl_init(&b, mb);
        for (k = 0; k < 40; ++k) {
            meas_at(k, ma);
            meas_at(k + 5, mb);
            for (i = 0; i < CTL_NMEAS; ++i) {
                mb[i] = (real)(mb[i] * (real)2);
            }
            ref_at(k, r);
            if (k == 17) {
                ma[0] = (real)NAN;   /* a fault in one must not show in the other */
            }
            (void)ctl_step(&a, ma, r, ua_seq[k], dd);
            (void)ctl_step(&b, mb, r, ub_seq[k], NULL);
        }
        meas_at(3, ma);
        (void)ctl_init(&a1, ma);
        for (k = 0; k < 40; ++k) {
            meas_at(k, ma);
            ref_at(k, r);
            if (k == 17) {
                ma[0] = (real)NAN;
            }
            (void)ctl_step(&a1, ma, r, uu, dd);
            bad |= !same(uu, ua_seq[k], sizeof uu);
        }
        meas_at(8, mb);
        (void)ctl_init(&b1, mb);
        for (k = 0; k < 40; ++k) {
            meas_at(k + 5, mb);
            for (i = 0; i < CTL_NMEAS; ++i) {
                mb[i] = (real)(mb[i] * (real)2);
            }
            ref_at(k, r);
            (void)ctl_step(&b1, mb, r, uu, dd);
            bad |= !same(uu, ub_seq[k], sizeof uu);
        }
        check("reentrant_u", !bad);
        check("reentrant_state", same(&a, &a1, sizeof a) && same(&b, &b1, sizeof b));
        check("reentrant_faults", a.faults == 1UL && b.faults == 0UL);
        check("reentrant_differ", !same(ua_seq[39], ub_seq[39], sizeof uu));
    }

    printf("FAILURES %d\n", n_fail);
    return n_fail == 0 ? 0 : 1;
}
"""


# Facts independent of the generated code: both plants have one output of
# relative degree 2 (u first appears in the output's second derivative), one
# input, and the paper's designs use a first-order UDE filter, so the observer
# design holds y_hat, y_hat' and one UDE state.
LAMBDA = 2
PLANTS = {"wing_rock": ("wing_rock.toml", "PHI"), "srv02": ("srv02.toml", "THETA")}
COMMITTED = ["wing_rock/double", "wing_rock/float", "srv02/double", "srv02/float"]

SATURATION = "saturation = { min = -2.0, max = 2.0 }"
# key -> (plant, load_design overrides, precision)
EXTRA = {
    "sat/double": ("sat", {}, "double"),
    "sat/float": ("sat", {}, "float"),
    "iol/double": ("wing-rock", {"structure": "iol"}, "double"),
    "iol/float": ("wing-rock", {"structure": "iol"}, "float"),
    "iol_ude/double": ("wing-rock", {"structure": "iol_ude"}, "double"),
    "iol_udem/double": ("wing-rock", {"structure": "iol_udem"}, "double"),
    "tustin/double": ("wing-rock", {"discretization": "tustin"}, "double"),
}

SINGULAR_PLANT = """
name = "singular"
description = "b(x) = x1 - 2 vanishes at x1 = 2 (the operating point has b = -2)"

[plant]
states = ["x1", "x2"]
inputs = ["u"]
outputs = ["x1"]
operating_point = { x1 = 0.0, x2 = 0.0 }
operating_input = { u = 0.0 }

[plant.dynamics]
x1 = "x2"
x2 = "(x1 - 2)*u"

[design]
structure = "iol"
outer = { time_constant = 0.5 }
"""


def saturated_plant_file(directory: Path) -> Path:
    text = (EXAMPLES / "wing_rock.toml").read_text()
    assert "[design]\n" in text
    path = directory / "wing_rock_sat.toml"
    path.write_text(text.replace("[design]\n", f"[design]\n{SATURATION}\n", 1))
    return path


@pytest.fixture(scope="module")
def libraries(tmp_path_factory):
    """key -> library folder: the committed ones, and the others generated on demand."""
    root = tmp_path_factory.mktemp("c_api_libs")
    cache: dict = {}

    def get(key: str) -> Path:
        if key in COMMITTED:
            return GENERATED / key
        if key not in cache:
            plant, overrides, precision = EXTRA[key]
            if plant == "sat":
                plant = str(saturated_plant_file(root))
            _, design, _ = load_design(plant, **overrides)
            out = root / key.replace("/", "_")
            write_library(generate_library(design, precision), out)
            cache[key] = out
        return cache[key]

    return get


def contract_program(lib_dir: Path) -> tuple[str, list]:
    """The contract program for one library, and its -D flags."""
    m = json.loads((lib_dir / "manifest.json").read_text())
    name, structure = m["name"], m["structure"]
    flags = []
    if structure == "observer_iol_udem" and m["discretization"] != "euler":
        # the uncorrected observer has its own kernel under these methods (its map is
        # read out of the C in test_c_discretization.py): the reference here is update()
        # with the bad measurement, which step's held branch must equal
        flags += ["-DOBSERVER", "-DREF_RC=1"]
        pred = "\n".join(f"    pm[{i}] = (real)NAN;" for i in range(m["nmeas"]))
    elif structure == "observer_iol_udem":
        flags.append("-DOBSERVER")
        offsets, off = [], 0
        for lam, order in zip(m["relative_degree"], m["gains"]["order"]):
            offsets.append(off)
            off += lam + order
        pred = "\n".join(f"    pm[{i}] = c->x[{o}];" for i, o in enumerate(offsets))
    elif m["uses_meas_last"]:
        pred = "    memcpy(pm, c->meas_last, sizeof c->meas_last);"
    else:
        pred = "\n".join(f"    pm[{i}] = (real)0;" for i in range(m["nmeas"]))
    if structure == "iol":
        flags.append("-DNO_ESTIMATOR")
    if m["precision"] == "float":
        flags.append("-DIS_FLOAT")
    ref_macro = re.sub(r"\W", "_", m["outputs"][0]).upper()
    src = CONTRACT_C.replace("@PRED@", pred).replace("CTL_REF_OUT", f"CTL_REF_{ref_macro}")
    src = src.replace('"ctl.h"', f'"{name}.h"')
    src = src.replace("ctl_", f"{name}_").replace("CTL_", f"{name.upper()}_")
    return src, flags


def compile_contract(lib_dir: Path, work: Path, *extra: str, opt: str = "-O2"):
    src, flags = contract_program(lib_dir)
    name = json.loads((lib_dir / "manifest.json").read_text())["name"]
    work.mkdir(parents=True, exist_ok=True)
    prog = work / "contract.c"
    prog.write_text(src)
    exe = work / "contract"
    cmd = [GCC, *STRICT, opt, *flags, *extra, "-I", str(lib_dir), str(prog),
           str(lib_dir / f"{name}.c"), "-lm", "-o", str(exe)]
    return subprocess.run(cmd, capture_output=True, text=True), exe


def run_contract(lib_dir: Path, work: Path, *extra: str, opt: str = "-O2"):
    proc, exe = compile_contract(lib_dir, work, *extra, opt=opt)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == "", proc.stderr          # warning-free, the test program included
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60)
    checks, values = {}, {}
    for line in run.stdout.splitlines():
        parts = line.split()
        if parts[0] == "CHECK":
            checks[parts[1]] = checks.get(parts[1], True) and parts[2] == "1"
        elif parts[0] == "VALUE":
            values[parts[1]] = float(parts[2])
    failed = sorted(k for k, ok in checks.items() if not ok)
    assert not failed, f"contract violations: {failed}"
    # the program ran to its end (no crash after the last check printed)
    assert "FAILURES 0" in run.stdout.splitlines(), run.stdout[-2000:] + run.stderr
    assert run.returncode == 0, run.stderr
    return checks, values


@pytest.fixture(scope="module")
def contract(libraries, tmp_path_factory):
    """key -> (manifest, checks, values) of the contract program's run (cached)."""
    root = tmp_path_factory.mktemp("c_api_runs")
    cache: dict = {}

    def get(key: str):
        if key not in cache:
            lib = libraries(key)
            manifest = json.loads((lib / "manifest.json").read_text())
            cache[key] = (manifest, *run_contract(lib, root / key.replace("/", "_")))
        return cache[key]

    return get


# every library: the checks that apply to all structures
COMMON_CHECKS = {
    "init_bad_meas0_untouched", "init_ok", "init_faults_zero", "init_u_last_zero",
    "init_d_hat_last_zero", "init_output_dhat_zero", "first_bad_rc", "first_bad_u_zero",
    "first_bad_dhat_zero", "first_bad_faults", "reinit_bad_untouched", "reinit_resets",
    "good_steps_ok", "u_last_is_u", "output_no_side_effects", "output_null_dhat",
    "output_u_equals_step_u", "output_dhat_equals_step_dhat", "step_null_dhat",
    "bad_meas_step_rc_0", "bad_meas_step_rc_1", "bad_meas_step_rc_2", "bad_meas_step_u_held_0",
    "bad_meas_step_dhat_held_0", "bad_meas_step_faults_0", "bad_meas_update_rc",
    "bad_meas_update_faults", "bad_ref_step_rc", "bad_ref_step_u_held", "bad_ref_step_faults",
    "both_bad_step_rc", "both_bad_step_u_held", "bad_meas_output", "bad_ref_output",
    "bad_output_no_side_effects", "bad_ua_rc", "bad_ua_faults", "bad_ua_unchanged",
    "overflow_output_rc", "overflow_output_no_side_effects", "overflow_step_rc",
    "overflow_step_held", "overflow_step_nothing_committed", "overflow_step_null_dhat",
    "overflow_step_numeric_run",
    "reentrant_u", "reentrant_state", "reentrant_faults", "reentrant_differ",
}
STATE_CHECKS = {
    "bad_meas_step_x_advanced_0", "bad_meas_step_x_is_prediction_update_0",
    "bad_meas_step_x_is_prediction_update_2", "bad_meas_update_x_advanced",
    "bad_meas_update_x_is_prediction_update", "bad_ref_step_x_advanced",
    "bad_ref_step_x_is_last_ref_update", "both_bad_step_x_advanced",
    "both_bad_step_x_is_prediction_update",
}
OBSERVER_CHECKS = {
    "init_x0_is_meas0", "init_x_rest_zero", "overflow_update_rc",
    "overflow_update_nothing_committed", "u_overflow_output_rc", "u_overflow_step_rc",
    "u_overflow_step_held", "u_overflow_step_nothing_committed",
}


@pytest.mark.slow
@pytest.mark.parametrize("key", COMMITTED + list(EXTRA))
def test_contract(contract, key):
    manifest, checks, values = contract(key)
    required = set(COMMON_CHECKS)
    if manifest["nstate"]:
        required |= STATE_CHECKS
    if manifest["structure"] == "observer_iol_udem":
        required |= OBSERVER_CHECKS
    if manifest["structure"] != "iol":
        required.add("good_dhat_nonzero")
    missing = required - set(checks)
    assert not missing, f"checks that did not run: {sorted(missing)}"
    failed = sorted(k for k, ok in checks.items() if not ok)
    assert not failed, f"contract violations: {failed}"


@pytest.mark.parametrize("key", COMMITTED + ["sat/double", "sat/float", "tustin/double"])
def test_step_is_output_then_update(contract, key):
    """``step`` = ``output`` + ``update(u)``: u and d_hat bit for bit (checked in the
    program), the state bit for bit where step runs the same kernels (saturated
    designs), to rounding where it runs the fused kernel."""
    manifest, checks, values = contract(key)
    assert checks["output_u_equals_step_u"] and checks["step_u_last_equals_update"]
    if manifest["saturation"] is not None:
        assert values["step_x_bitwise_equals_update"] == 1.0
        assert values["step_vs_update_abs_err"] == 0.0
    else:
        tol = 1e-13 if manifest["precision"] == "double" else 1e-6
        assert values["step_vs_update_abs_err"] <= tol * (1.0 + values["state_scale"])


@pytest.mark.parametrize("key", COMMITTED)
def test_macros(contract, key):
    manifest, _, values = contract(key)
    plant = key.split("/")[0]
    toml_name, ref_macro = PLANTS[plant]
    doc = tomllib.loads((EXAMPLES / toml_name).read_text())
    dt = float(doc["design"]["sample_time"])
    if key.endswith("float"):
        dt = float(np.float32(dt))
    assert values["NY"] == 1 and values["NU"] == 1 and values["NMEAS"] == 1
    assert values["NREF"] == LAMBDA + 1 == 3
    assert values["NSTATE"] == LAMBDA + 1
    assert values["DT"] == dt
    assert values["REF_OUT"] == 0
    assert (values["OK"], values["ERR_MEAS"], values["ERR_REF"], values["ERR_NUMERIC"],
            values["ERR_SINGULAR"]) == (0, 1, 2, 4, 8)
    header = (GENERATED / key / f"{plant}.h").read_text()
    assert re.search(rf"^#define {plant.upper()}_REF_{ref_macro} 0\b", header, re.M)


def test_contract_under_sanitizers(libraries, tmp_path):
    """The wing-rock double library again, at -O0 with AddressSanitizer and UBSan:
    no out-of-bounds access, no NULL dereference of d_hat, no undefined behaviour."""
    probe = tmp_path / "probe.c"
    probe.write_text("int main(void) { return 0; }\n")
    ok = subprocess.run([GCC, "-fsanitize=address,undefined", str(probe), "-o", str(tmp_path / "p")],
                        capture_output=True).returncode == 0
    if not ok:
        pytest.skip("gcc has no address/undefined sanitizer runtime")
    checks, _ = run_contract(libraries("wing_rock/double"), tmp_path / "san",
                             "-fsanitize=address,undefined", "-fno-sanitize-recover=all", opt="-O0")
    assert checks and all(checks.values())


@pytest.mark.parametrize("key", ["wing_rock/double", "srv02/float"])
def test_fast_math_is_refused(libraries, tmp_path, key):
    lib = libraries(key)
    name = key.split("/")[0]
    proc, _ = compile_contract(lib, tmp_path / "plain")
    assert proc.returncode == 0, proc.stderr
    proc, exe = compile_contract(lib, tmp_path / "fast", "-ffast-math")
    assert proc.returncode != 0
    assert f"{name}.h" in proc.stderr and "#error" in proc.stderr and "-ffast-math" in proc.stderr
    assert not exe.exists()


def test_iol_has_no_state_member(libraries, tmp_path, contract):
    lib = libraries("iol/double")
    header = (lib / "wing_rock.h").read_text()
    assert re.search(r"^#define WING_ROCK_NSTATE 0\b", header, re.M)
    struct = header[header.index("typedef struct {"):header.index("} wing_rock_state;")]
    assert " x[" not in struct and "u_last[" in struct
    _, _, values = contract("iol/double")
    assert values["NSTATE"] == 0 and values["NMEAS"] == 2      # iol measures both states
    bad = tmp_path / "uses_x.c"
    bad.write_text('#include "wing_rock.h"\nint main(void)\n{\n    wing_rock_state s;\n'
                   '    s.x[0] = 0.0;\n    return (int)s.x[0];\n}\n')
    proc = subprocess.run([GCC, *STRICT, "-I", str(lib), "-c", str(bad), "-o", str(tmp_path / "u.o")],
                          capture_output=True, text=True)
    assert proc.returncode != 0 and "no member named" in proc.stderr


def test_singular_decoupling_gain(tmp_path):
    """iol on x1' = x2, x2' = (x1 - 2) u: ERR_SINGULAR where b(x) = x1 - 2 is near 0."""
    path = tmp_path / "singular.toml"
    path.write_text(SINGULAR_PLANT)
    _, design, _ = load_design(str(path))
    assert design.structure == "iol"
    out = tmp_path / "lib"
    write_library(generate_library(design, "double"), out)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["nstate"] == 0 and manifest["nmeas"] == 2 and manifest["nref"] == 3
    m1, m2 = manifest["gains"]["m"][0]
    assert (m1, m2) != (0.0, 0.0)
    ctl = load_controller(out, cache_dir=tmp_path / "build")
    ref = np.array([0.2, 0.1, 0.05])

    def iol_u(x1, x2):           # eq. 4: u = (v - a(x)) / b(x), a = 0, b = x1 - 2
        v = ref[2] + m1 * (ref[0] - x1) + m2 * (ref[1] - x2)
        return v / (x1 - 2.0)

    assert ctl.init([0.5, 0.0]) == 0
    rc, u, d = ctl.step([0.5, 0.1], ref)
    assert rc == 0 and u[0] == pytest.approx(iol_u(0.5, 0.1), rel=1e-14) and d[0] == 0.0
    u_good = u.copy()
    for x1 in (2.0, 2.0 + 1e-7, 2.0 - 1e-9):         # |b| below 1e-6 |b(x_op)| = 2e-6
        faults = ctl.faults
        rc, u, _ = ctl.output([x1, 0.3], ref)
        assert rc == 8 and np.array_equal(u, u_good)
        rc, u, d = ctl.step([x1, 0.3], ref)
        assert rc == 8, x1
        assert np.array_equal(u, u_good) and d[0] == 0.0
        assert ctl.faults == faults + 1
    rc, u, _ = ctl.step([2.0 + 1e-3, 0.0], ref)        # small but above the threshold
    assert rc == 0 and u[0] == pytest.approx(iol_u(2.0 + 1e-3, 0.0), rel=1e-9)
    assert abs(u[0]) > 100.0
