"""Fuzzing the C contract (docs/c-api.md) under AddressSanitizer and UBSan.

:func:`fuzz_library` builds a generated library together with a C driver
(``-fsanitize=address,undefined -fno-sanitize-recover=all``, the strict warning
flags) and makes ``calls`` calls of ``init``, ``init_bumpless`` (where the library
has it), ``output``, ``update`` and ``step`` with adversarial inputs: NaN, +-Inf, +-the largest finite value, +-1e35 (float)
or +-1e305 (double), subnormals, -0.0, values a million times the sane range,
in bursts (runs of 1 to 50 samples), with sane phases between them, ``update``
with and without a preceding ``output`` and with bad ``u_applied``, ``d_hat``
NULL or not, and re-initialisations. After every call the driver checks what
the header promises:

* ``init_bumpless``: ERR_MEAS alone for a non-finite ``meas0``, ERR_NUMERIC alone
  for a non-finite ``u_applied`` or start, ``*s`` untouched then; otherwise
  ``u_last`` is ``u_applied`` (clamped to the actuator limits, with CLAMPED exactly
  when it was outside them) and the counters are 0;
* return codes: the ERR_MEAS and ERR_REF bits are set exactly when an entry of
  ``meas`` / ``ref`` is not finite; no undefined bit; ERR_SINGULAR only for the
  structures that have ``det B(x)``; RESTARTED only with ERR_NUMERIC;
* ``faults`` grows by one exactly when ``update`` or ``step`` returns anything
  but OK; ``output`` has no side effects at all;
* ``u`` (and ``d_hat``) are always finite, within the actuator limits when the
  design has them; on a fault they are the held ``u_last`` / ``d_hat_last``;
* ERR_NUMERIC commits nothing (only the counters move) unless it restarts,
  and a restart leaves exactly the state ``init(meas)`` gives, with ``u = 0``;
* recovery: a restart happens at the sample where ``numeric_run`` reaches
  ``RESTART_AT`` with a finite measurement (so never more than
  ``RESTART_AT`` numeric faults in a row with finite measurements), and
  after a restart from a sane measurement the next sample with sane inputs
  returns OK;
* the committed state (``x``, ``u_last``, ``d_hat_last``, ...) is always finite.

The driver prints ``STAT`` lines (how often each path was taken, so that a fuzz
that never reached a path is seen) and ``FAIL`` lines for the first violations.
``tests/test_c_fuzz.py`` runs every registered structure x filter order (1, 2) x
realisation x precision (:func:`fuzz_keys`) with 10^5 calls; ``benchmarks/c_fuzz.py``
with 10^6.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from ..errors import BuildError

__all__ = ["FuzzResult", "fuzz_library", "fuzz_ref_library", "ref_driver_source", "fuzz_designs", "fuzz_keys", "fuzz_design", "build_driver", "driver_source", "FUZZ_PLANTS",
           "SANITIZE"]

SANITIZE = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer"]
_STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
           "-Wconversion", "-Wshadow"]

#: Plants of the fuzz: a pendulum whose decoupling gain b = cos(theta) vanishes
#: (ERR_SINGULAR reachable for iol and iol_ude), with actuator limits (step runs
#: output + update); and a two-output plant without limits (step runs the fused
#: kernel), coupled through its input matrix.
FUZZ_PLANTS = {
    "fz_pend": """
name = "fz_pend"
[plant]
states = ["theta", "w"]
inputs = ["u"]
outputs = ["theta"]
operating_point = { theta = 0.0, w = 0.0 }
[plant.dynamics]
theta = "w"
w = "-a*sin(theta) - c*w + cos(theta)*u"
[plant.nominal]
a = 10.0
c = 0.1
[design]
outer = { poles = [-4.0, -5.0] }
observer = { poles = [-40.0, -40.0] }
ude = { tau = 0.02 }
saturation = { min = -5.0, max = 5.0 }
""",
    "fz_mimo": """
name = "fz_mimo"
[plant]
states = ["q1", "w1", "q2", "w2"]
inputs = ["u1", "u2"]
outputs = ["q1", "q2"]
operating_point = { q1 = 0.0, w1 = 0.0, q2 = 0.0, w2 = 0.0 }
[plant.dynamics]
q1 = "w1"
w1 = "-k*sin(q1) + u1 + 0.2*u2"
q2 = "w2"
w2 = "-q2 + 0.1*w1 + u2"
[plant.nominal]
k = 5.0
[design]
outer = { poles = [-3.0, -4.0] }
observer = { poles = [-30.0, -30.0] }
ude = { tau = 0.03 }
""",
}

_DRIVER = r"""
/* Contract fuzz of docs/c-api.md; the prefix placeholders are replaced. */
#include <float.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "@NAME@.h"

typedef @NAME@_real real;
typedef @NAME@_state state;

#define NMEAS @UNAME@_NMEAS
#define NREF @UNAME@_NREF
#define NU @UNAME@_NU
#define NY @UNAME@_NY
#define K ((unsigned long)(@UNAME@_RESTART_AT))

#ifdef IS_FLOAT
#define RMAX FLT_MAX
#define RMIN FLT_MIN
#define BIG 1e35f
#define SUB 1.4e-45f
#else
#define RMAX DBL_MAX
#define RMIN DBL_MIN
#define BIG 1e305
#define SUB 4.9e-324
#endif

static const double MEAS_C[NMEAS] = {@MEAS_C@};
static const double MEAS_W[NMEAS] = {@MEAS_W@};
static const double REF_C[NREF] = {@REF_C@};
static const double REF_W[NREF] = {@REF_W@};
static const double UA_C[NU] = {@UA_C@};
static const double UA_W[NU] = {@UA_W@};
#ifdef SATURATED
static const double SAT_LO[NU] = {@SAT_LO@};
static const double SAT_HI[NU] = {@SAT_HI@};
#endif

static unsigned long long rng = 0x9E3779B97F4A7C15ULL;
static unsigned long long rnd(void)
{
    rng ^= rng << 13;
    rng ^= rng >> 7;
    rng ^= rng << 17;
    return rng;
}
static double uni(void) { return (double)(rnd() >> 11) * (1.0 / 9007199254740992.0); }

static long failures = 0;
static long calls = 0;
static long n_restart = 0, n_numeric = 0, n_meas = 0, n_ref = 0, n_singular = 0, n_ok = 0;
static long n_bad_ua = 0, n_update_alone = 0, n_output = 0, n_init = 0, n_max_run = 0;
static long n_bumpless = 0, n_clamped = 0;

static void fail(const char *what)
{
    failures += 1;
    if (failures <= 20) {
        printf("FAIL call %ld: %s\n", calls, what);
    }
}

static int finite_n(const real *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v[i])) {
            return 0;
        }
    }
    return 1;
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

static int state_finite(const state *s)
{
    int ok = finite_n(s->u_last, NU) && finite_n(s->d_hat_last, NY);
#if @UNAME@_NSTATE > 0
    ok = ok && finite_n(s->x, @UNAME@_NSTATE);
#endif
#ifdef HAS_MEAS_LAST
    ok = ok && finite_n(s->meas_last, NMEAS);
#endif
#ifdef HAS_REF_LAST
    ok = ok && finite_n(s->ref_last, NREF);
#endif
    return ok;
}

/* a and b equal except for the counters */
static int same_but_counters(const state *a, const state *b)
{
    state c;
    memcpy(&c, b, sizeof c);
    c.faults = a->faults;
    c.numeric_run = a->numeric_run;
    return memcmp(a, &c, sizeof c) == 0;
}

/* an adversarial value around a sane one */
static real adversarial(double c, double w)
{
    switch (rnd() % 16) {
    case 0: return (real)NAN;
    case 1: return (real)INFINITY;
    case 2: return -(real)INFINITY;
    case 3: return RMAX;
    case 4: return -RMAX;
    case 5: return BIG;
    case 6: return -BIG;
    case 7: return SUB;
    case 8: return -SUB;
    case 9: return RMIN / (real)4;
    case 10: return -(real)0.0;
    case 11: return (real)(c + 1e6 * w * (2.0 * uni() - 1.0));
    default: return (real)(c + w * (2.0 * uni() - 1.0));
    }
}

/* mode 0: sane; 1: a burst (each entry adversarial with probability 1/2);
 * 2: an absurd but finite burst (every entry +-BIG or +-RMAX) */
static void fill(real *v, const double *c, const double *w, int n, int mode)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (mode == 0 || (mode == 1 && (rnd() & 1U))) {
            v[i] = (real)(c[i] + w[i] * (2.0 * uni() - 1.0));
        } else if (mode == 1) {
            v[i] = adversarial(c[i], w[i]);
        } else {
            switch (rnd() % 4) {
            case 0: v[i] = BIG; break;
            case 1: v[i] = -BIG; break;
            case 2: v[i] = RMAX; break;
            default: v[i] = -RMAX; break;
            }
        }
    }
}

static int input_bits(const real *meas, const real *ref)
{
    return (finite_n(meas, NMEAS) ? 0 : @UNAME@_ERR_MEAS) | (finite_n(ref, NREF) ? 0 : @UNAME@_ERR_REF);
}

static void check_bits(int rc, int in_bits, int may_restart)
{
    int allowed = @UNAME@_ERR_MEAS | @UNAME@_ERR_REF | @UNAME@_ERR_NUMERIC;
#ifdef HAS_SINGULAR
    allowed |= @UNAME@_ERR_SINGULAR;
#endif
    if (may_restart) {
        allowed |= @UNAME@_RESTARTED;
    }
    if (rc & ~allowed) {
        fail("a return bit the header does not allow here");
    }
    if ((rc & (@UNAME@_ERR_MEAS | @UNAME@_ERR_REF)) != in_bits) {
        fail("ERR_MEAS/ERR_REF bits differ from the finiteness of meas/ref");
    }
    if ((rc & @UNAME@_RESTARTED) && !(rc & @UNAME@_ERR_NUMERIC)) {
        fail("RESTARTED without ERR_NUMERIC");
    }
}

static void check_u_range(const real *u)
{
#ifdef SATURATED
    int i;
    for (i = 0; i < NU; ++i) {
        if (!((double)u[i] >= SAT_LO[i] && (double)u[i] <= SAT_HI[i])) {
            fail("u outside the actuator limits");
        }
    }
#else
    (void)u;
#endif
}

/* What a numeric fault must have done (nothing, or a restart as init(meas)). */
static void check_numeric(const state *s, const state *before, const real *meas, int rc,
                          int *restarted)
{
    state fresh;
    int fresh_rc;
    memcpy(&fresh, before, sizeof fresh);
    fresh_rc = @NAME@_init(&fresh, meas);
    n_numeric += 1;
    if (rc & @UNAME@_RESTARTED) {
        n_restart += 1;
        *restarted = 1;
        fresh.faults = s->faults;
        if (fresh_rc != @UNAME@_OK || memcmp(&fresh, s, sizeof fresh) != 0) {
            fail("a restart did not leave the state init(meas) gives");
        }
        if (!all_zero(s->u_last, NU) || !all_zero(s->d_hat_last, NY)) {
            fail("u_last or d_hat_last not 0 after a restart");
        }
    } else {
        if (!same_but_counters(s, before)) {
            fail("ERR_NUMERIC committed something");
        }
        if (s->numeric_run != before->numeric_run + 1UL) {
            fail("numeric_run did not count the numeric fault");
        }
        if (!(rc & @UNAME@_ERR_MEAS) && before->numeric_run + 1UL >= K && fresh_rc == @UNAME@_OK) {
            fail("no restart although numeric_run reached RESTART_AT with a finite meas");
        }
    }
    if (!(rc & @UNAME@_ERR_MEAS) && (long)s->numeric_run > n_max_run) {
        n_max_run = (long)s->numeric_run;
    }
}

int main(int argc, char **argv)
{
    long n_calls = argc > 1 ? atol(argv[1]) : 100000L;
    state s, before;
    real meas[NMEAS], ref[NREF], u[NU], dh[NY], ua[NU], u2[NU], dh2[NY];
    int mode = 0;
    long phase_left = 50;
    int after_restart = 0;

    if (argc > 2) {
        rng ^= (unsigned long long)atol(argv[2]) * 0x2545F4914F6CDD1DULL;
    }
    memset(&s, 0, sizeof s);
    fill(meas, MEAS_C, MEAS_W, NMEAS, 0);
    if (@NAME@_init(&s, meas) != @UNAME@_OK) {
        printf("FAIL init on a sane measurement\n");
        return 1;
    }
    for (calls = 0; calls < n_calls; ++calls) {
        unsigned op = (unsigned)(rnd() % 100U);
        int in_bits, rc, restarted = 0, sane;
        if (--phase_left <= 0) {
            unsigned r = (unsigned)(rnd() % 10U);
            mode = r < 6 ? 0 : (r < 9 ? 1 : 2);
            phase_left = mode == 0 ? 1 + (long)(rnd() % 200U) : 1 + (long)(rnd() % 50U);
        }
        fill(meas, MEAS_C, MEAS_W, NMEAS, mode);
        fill(ref, REF_C, REF_W, NREF, mode == 2 ? 1 : mode);
        sane = mode == 0;
        in_bits = input_bits(meas, ref);
        memcpy(&before, &s, sizeof s);
        if (op < 2) {                                   /* init */
            n_init += 1;
            rc = @NAME@_init(&s, meas);
            if (!finite_n(meas, NMEAS)) {
                if (rc != @UNAME@_ERR_MEAS || memcmp(&s, &before, sizeof s) != 0) {
                    fail("init with a non-finite meas0: not ERR_MEAS, or *s touched");
                }
            } else if (rc == @UNAME@_OK) {
                if (s.faults != 0UL || s.numeric_run != 0UL || !all_zero(s.u_last, NU)
                    || !all_zero(s.d_hat_last, NY)) {
                    fail("init OK but counters, u_last or d_hat_last not 0");
                }
            } else if (rc != @UNAME@_ERR_NUMERIC || memcmp(&s, &before, sizeof s) != 0) {
                fail("init failed other than ERR_NUMERIC, or touched *s");
            }
            after_restart = 0;
        } else if (op < 4) {                            /* init_bumpless */
#if @UNAME@_HAS_INIT_BUMPLESS
            int outside = 0, i;
            n_bumpless += 1;
            fill(ua, UA_C, UA_W, NU, (rnd() % 4U) == 0U ? 1 : 0);
            rc = @NAME@_init_bumpless(&s, meas, ua);
            if (rc & ~(@UNAME@_ERR_MEAS | @UNAME@_ERR_NUMERIC | @UNAME@_CLAMPED)) {
                fail("init_bumpless: a return bit the header does not allow");
            }
            if (!finite_n(meas, NMEAS)) {
                if (rc != @UNAME@_ERR_MEAS || memcmp(&s, &before, sizeof s) != 0) {
                    fail("init_bumpless with a non-finite meas0: not ERR_MEAS, or *s touched");
                }
            } else if (!finite_n(ua, NU)) {
                if (rc != @UNAME@_ERR_NUMERIC || memcmp(&s, &before, sizeof s) != 0) {
                    fail("init_bumpless with a non-finite u_applied: not ERR_NUMERIC, or *s touched");
                }
            } else if (rc & @UNAME@_ERR_NUMERIC) {
                if (rc != @UNAME@_ERR_NUMERIC || memcmp(&s, &before, sizeof s) != 0) {
                    fail("init_bumpless failed other than ERR_NUMERIC alone, or touched *s");
                }
            } else {
                if (s.faults != 0UL || s.numeric_run != 0UL) {
                    fail("init_bumpless OK but faults or numeric_run not 0");
                }
                for (i = 0; i < NU; ++i) {
#ifdef SATURATED
                    double lo = SAT_LO[i], hi = SAT_HI[i], v = (double)ua[i];
                    double want = v < lo ? lo : (v > hi ? hi : v);
                    outside |= v < lo || v > hi;
                    /* the held input is the one applied, clamped to the limits */
                    if (!((double)s.u_last[i] >= lo && (double)s.u_last[i] <= hi)
                        || fabs((double)s.u_last[i] - want) > 1e-6 * (fabs(want) + 1e-30)) {
                        fail("init_bumpless: u_last is not u_applied clamped to the limits");
                    }
#else
                    if (s.u_last[i] != ua[i]) {
                        fail("init_bumpless: u_last is not u_applied");
                    }
#endif
                }
                if (outside) {
                    n_clamped += 1;
                }
                if (((rc & @UNAME@_CLAMPED) != 0) != (outside != 0)) {
                    fail("init_bumpless: CLAMPED differs from u_applied being outside the limits");
                }
            }
#else
            n_init += 1;
            rc = @NAME@_init(&s, meas);
#endif
            after_restart = 0;
        } else if (op < 12) {                           /* output alone */
            n_output += 1;
            rc = @NAME@_output(&s, meas, ref, u, (op & 1U) ? dh : NULL);
            check_bits(rc, in_bits, 0);
            if (memcmp(&s, &before, sizeof s) != 0) {
                fail("output changed the state");
            }
            if (!finite_n(u, NU) || ((op & 1U) && !finite_n(dh, NY))) {
                fail("output returned a non-finite u or d_hat");
            }
            if (rc == @UNAME@_OK) {
                check_u_range(u);
            } else if (memcmp(u, s.u_last, sizeof u) != 0
                       || ((op & 1U) && memcmp(dh, s.d_hat_last, sizeof dh) != 0)) {
                fail("output on a fault did not hold u_last / d_hat_last");
            }
        } else if (op < 45) {                           /* update: after output, or alone */
            int alone = op < 25;
            if (alone) {
                int bad_ua = (rnd() % 8U) == 0U;
                n_update_alone += 1;
                fill(ua, UA_C, UA_W, NU, bad_ua ? 1 : 0);
                sane = sane && !bad_ua;
            } else {
                (void)@NAME@_output(&s, meas, ref, ua, NULL);
                if ((rnd() % 16U) == 0U) {
                    ua[rnd() % NU] = adversarial(0.0, 1.0);
                    sane = 0;
                }
            }
            memcpy(&before, &s, sizeof s);
            rc = @NAME@_update(&s, meas, ref, ua);
            check_bits(rc, in_bits, finite_n(ua, NU));
            if (s.faults != before.faults + (rc != 0 ? 1UL : 0UL)) {
                fail("update: faults and the return code disagree");
            }
            if (!finite_n(ua, NU)) {
                n_bad_ua += 1;
                if (!(rc & @UNAME@_ERR_NUMERIC) || (rc & @UNAME@_RESTARTED)
                    || s.numeric_run != before.numeric_run || !same_but_counters(&s, &before)) {
                    fail("update with a non-finite u_applied: not ERR_NUMERIC, or committed");
                }
            } else if (rc & @UNAME@_ERR_NUMERIC) {
                check_numeric(&s, &before, meas, rc, &restarted);
            } else {
                if (memcmp(s.u_last, ua, sizeof ua) != 0 || s.numeric_run != 0UL) {
                    fail("update committed without taking u_applied or clearing numeric_run");
                }
                if (rc != @UNAME@_OK && memcmp(s.d_hat_last, before.d_hat_last, sizeof dh) != 0) {
                    fail("update on a fault changed d_hat_last");
                }
            }
        } else {                                        /* step */
            int with_d = (op & 1U) != 0U;
            rc = @NAME@_step(&s, meas, ref, u, with_d ? dh : NULL);
            check_bits(rc, in_bits, 1);
            if (s.faults != before.faults + (rc != 0 ? 1UL : 0UL)) {
                fail("step: faults and the return code disagree");
            }
            if (!finite_n(u, NU) || (with_d && !finite_n(dh, NY))) {
                fail("step returned a non-finite u or d_hat");
            }
            if (rc == @UNAME@_OK) {
                check_u_range(u);
                if (memcmp(u, s.u_last, sizeof u) != 0 || (with_d && memcmp(dh, s.d_hat_last, sizeof dh) != 0)
                    || s.numeric_run != 0UL) {
                    fail("step OK but u_last / d_hat_last are not the returned values");
                }
            } else {
                if (rc & @UNAME@_ERR_NUMERIC) {
                    check_numeric(&s, &before, meas, rc, &restarted);
                } else if (s.numeric_run != 0UL) {
                    fail("step committed a held sample without clearing numeric_run");
                }
                memcpy(u2, s.u_last, sizeof u2);
                memcpy(dh2, s.d_hat_last, sizeof dh2);
                if (!restarted && (memcmp(u2, before.u_last, sizeof u2) != 0
                                   || memcmp(dh2, before.d_hat_last, sizeof dh2) != 0)) {
                    fail("step on a fault changed u_last / d_hat_last");
                }
                if (memcmp(u, u2, sizeof u) != 0 || (with_d && memcmp(dh, dh2, sizeof dh) != 0)) {
                    fail("step on a fault did not return the held u / d_hat");
                }
            }
        }
        if (rc == 0) n_ok += 1;
        if (rc & @UNAME@_ERR_MEAS) n_meas += 1;
        if (rc & @UNAME@_ERR_REF) n_ref += 1;
        if (rc & @UNAME@_ERR_SINGULAR) n_singular += 1;
        if (op >= 12) {
            if (after_restart && sane && (rc & @UNAME@_ERR_NUMERIC)) {
                fail("a restart was not followed by a good sample on sane inputs");
            }
            after_restart = restarted && sane;   /* restarted from a sane measurement */
        }
        if (!state_finite(&s)) {
            fail("the committed state is not finite");
        }
    }
    printf("STAT calls %ld\n", calls);
    printf("STAT ok %ld\nSTAT err_meas %ld\nSTAT err_ref %ld\nSTAT err_singular %ld\n",
           n_ok, n_meas, n_ref, n_singular);
    printf("STAT numeric %ld\nSTAT restarts %ld\nSTAT bad_u_applied %ld\n", n_numeric, n_restart, n_bad_ua);
    printf("STAT update_alone %ld\nSTAT output_alone %ld\nSTAT init %ld\nSTAT max_numeric_run %ld\n",
           n_update_alone, n_output, n_init, n_max_run);
    printf("STAT init_bumpless %ld\nSTAT clamped %ld\n", n_bumpless, n_clamped);
    printf("STAT failures %ld\n", failures);
    return failures == 0 ? 0 : 1;
}
"""


_REF_DRIVER = r"""
/* Contract fuzz of the setpoint filter (docs/setpoint-filter.md); placeholders replaced. */
#include <float.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "@NAME@_ref.h"

typedef @NAME@_real real;
typedef @NAME@_ref_state state;

#define NY @UNAME@_REFGEN_NSETPOINT
#define NX @UNAME@_REFGEN_NSTATE

#ifdef IS_FLOAT
#define RMAX FLT_MAX
#define RMIN FLT_MIN
#define BIG 1e35f
#define SUB 1.4e-45f
#else
#define RMAX DBL_MAX
#define RMIN DBL_MIN
#define BIG 1e305
#define SUB 4.9e-324
#endif

static const int OFFS[NY] = {@OFFS@};
static const double SP_C[NY] = {@SP_C@};
static const double SP_W[NY] = {@SP_W@};

static unsigned long long rng = 0x9E3779B97F4A7C15ULL;
static unsigned long long rnd(void)
{
    rng ^= rng << 13;
    rng ^= rng >> 7;
    rng ^= rng << 17;
    return rng;
}
static double uni(void) { return (double)(rnd() >> 11) * (1.0 / 9007199254740992.0); }

static long failures = 0;
static long calls = 0;
static long n_ok = 0, n_meas = 0, n_ref = 0, n_restart = 0, n_init = 0, n_corrupt = 0;
static long n_max_run = 0;

static void fail(const char *what)
{
    failures += 1;
    if (failures <= 20) {
        printf("FAIL call %ld: %s\n", calls, what);
    }
}

static int finite_n(const real *v, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v[i])) {
            return 0;
        }
    }
    return 1;
}

/* the state at rest on w: r = w, every derivative 0, r_low 0 */
static int at_rest_on(const state *s, const real *w)
{
    int i, j;
    for (i = 0; i < NX; ++i) {
        int is_r = 0;
        for (j = 0; j < NY; ++j) {
            if (OFFS[j] == i) {
                is_r = 1;
                if (memcmp(&s->x[i], &w[j], sizeof(real)) != 0) {
                    return 0;
                }
            }
        }
        if (!is_r && s->x[i] != (real)0) {
            return 0;
        }
    }
    for (j = 0; j < NY; ++j) {
        if (s->r_low[j] != (real)0) {
            return 0;
        }
    }
    return 1;
}

static real adversarial(double c, double w)
{
    switch (rnd() % 16) {
    case 0: return (real)NAN;
    case 1: return (real)INFINITY;
    case 2: return -(real)INFINITY;
    case 3: return RMAX;
    case 4: return -RMAX;
    case 5: return BIG;
    case 6: return -BIG;
    case 7: return SUB;
    case 8: return -SUB;
    case 9: return RMIN / (real)4;
    case 10: return -(real)0.0;
    case 11: return (real)(c + 1e6 * w * (2.0 * uni() - 1.0));
    default: return (real)(c + w * (2.0 * uni() - 1.0));
    }
}

/* mode 0: sane; 1: a burst (entries adversarial with probability 1/2); 2: absurd, finite */
static void fill(real *v, int mode)
{
    int i;
    for (i = 0; i < NY; ++i) {
        if (mode == 0 || (mode == 1 && (rnd() & 1U))) {
            v[i] = (real)(SP_C[i] + SP_W[i] * (2.0 * uni() - 1.0));
        } else if (mode == 1) {
            v[i] = adversarial(SP_C[i], SP_W[i]);
        } else {
            switch (rnd() % 4) {
            case 0: v[i] = BIG; break;
            case 1: v[i] = -BIG; break;
            case 2: v[i] = RMAX; break;
            default: v[i] = -RMAX; break;
            }
        }
    }
}

int main(int argc, char **argv)
{
    long n_calls = argc > 1 ? atol(argv[1]) : 100000L;
    state s, before;
    real sp[NY], w[NY], ref[NX];
    int mode = 0, hold = 0;
    long phase_left = 50, run = 0;
    int restarted_sane = 0;

    if (argc > 2) {
        rng ^= (unsigned long long)atol(argv[2]) * 0x2545F4914F6CDD1DULL;
    }
    memset(&s, 0, sizeof s);
    fill(sp, 0);
    if (@NAME@_ref_init(&s, sp) != @UNAME@_OK) {
        printf("FAIL init on a sane setpoint\n");
        return 1;
    }
    for (calls = 0; calls < n_calls; ++calls) {
        unsigned op = (unsigned)(rnd() % 100U);
        int rc, sane, corrupt = 0;
        if (--phase_left <= 0) {
            unsigned r = (unsigned)(rnd() % 10U);
            mode = r < 6 ? 0 : (r < 9 ? 1 : 2);
            phase_left = mode == 0 ? 1 + (long)(rnd() % 200U) : 1 + (long)(rnd() % 50U);
        }
        if (!hold || (rnd() % 8U) == 0U) {      /* a setpoint is often held for a while */
            fill(sp, mode);
        }
        hold = (rnd() % 4U) != 0U;
        sane = finite_n(sp, NY);
        if (op < 2) {                           /* init */
            n_init += 1;
            memcpy(&before, &s, sizeof s);
            rc = @NAME@_ref_init(&s, sp);
            if (!sane) {
                if (rc != @UNAME@_ERR_MEAS || memcmp(&s, &before, sizeof s) != 0) {
                    fail("init with a non-finite y0: not ERR_MEAS, or *s touched");
                }
                n_meas += 1;
            } else if (rc != @UNAME@_OK || s.faults != 0UL || !at_rest_on(&s, sp)
                       || memcmp(s.setpoint_last, sp, sizeof sp) != 0) {
                fail("init OK but not at rest on y0, or faults not 0");
            }
            restarted_sane = 0;
            run = 0;
            continue;
        }
        if (op < 4) {                           /* memory the caller overwrote */
            n_corrupt += 1;
            corrupt = 1;
            if (rnd() & 1U) {
                s.x[rnd() % NX] = (rnd() & 1U) ? (real)NAN : (real)INFINITY;
            } else {
                s.r_low[rnd() % NY] = -(real)INFINITY;
            }
        }
        memcpy(&before, &s, sizeof s);
        rc = @NAME@_ref_step(&s, sp, ref);
        if (rc & ~(@UNAME@_ERR_REF | @UNAME@_ERR_NUMERIC | @UNAME@_RESTARTED)) {
            fail("a return bit the header does not allow");
        }
        if (((rc & @UNAME@_ERR_REF) != 0) != !sane) {
            fail("ERR_REF differs from the finiteness of setpoint");
        }
        if (((rc & @UNAME@_ERR_NUMERIC) != 0) != ((rc & @UNAME@_RESTARTED) != 0)) {
            fail("ERR_NUMERIC without RESTARTED, or RESTARTED alone");
        }
        if (s.faults != before.faults + (rc != 0 ? 1UL : 0UL)) {
            fail("faults and the return code disagree");
        }
        if (!finite_n(ref, NX)) {
            fail("ref is not finite");
        }
        if (!finite_n(s.x, NX) || !finite_n(s.r_low, NY) || !finite_n(s.setpoint_last, NY)) {
            fail("the committed state is not finite");
        }
        memcpy(w, sane ? sp : before.setpoint_last, sizeof w);
        if (corrupt && !(rc & @UNAME@_RESTARTED)) {
            fail("a state that is not finite was not restarted");
        }
        if (rc & @UNAME@_ERR_NUMERIC) {
            run += 1;
            if (run > 1 && !corrupt && memcmp(w, before.setpoint_last, sizeof w) == 0) {
                fail("two numeric faults in a row on the same setpoint (the filter latches)");
            }
        } else {
            run = 0;
        }
        if (rc & @UNAME@_RESTARTED) {
            n_restart += 1;
            if (!at_rest_on(&s, w) || memcmp(ref, s.x, sizeof ref) != 0) {
                fail("a restart did not leave the filter at rest on the setpoint, ref = that state");
            }
        } else if (memcmp(ref, before.x, sizeof ref) != 0) {
            fail("ref is not the state before the step");
        }
        if (run > n_max_run) {
            n_max_run = run;
        }
        if (memcmp(s.setpoint_last, w, sizeof w) != 0) {
            fail("setpoint_last is not the setpoint used");
        }
        if (restarted_sane && sane && !corrupt && rc != @UNAME@_OK) {
            fail("a restart on a sane setpoint was not followed by OK on a sane setpoint");
        }
        restarted_sane = (rc & @UNAME@_RESTARTED) && mode == 0 && sane;
        if (rc == 0) n_ok += 1;
        if (rc & @UNAME@_ERR_REF) n_ref += 1;
    }
    printf("STAT calls %ld\nSTAT ok %ld\nSTAT err_meas %ld\nSTAT err_ref %ld\n",
           calls, n_ok, n_meas, n_ref);
    printf("STAT restarts %ld\nSTAT init %ld\nSTAT corrupted %ld\nSTAT max_numeric_run %ld\n",
           n_restart, n_init, n_corrupt, n_max_run);
    printf("STAT failures %ld\n", failures);
    return failures == 0 ? 0 : 1;
}
"""


@dataclass(frozen=True)
class FuzzResult:
    """What one fuzz run found.

    Attributes
    ----------
    name, precision, structure, order, realisation : str, str, str, tuple, str
        The library.
    calls : int
        Calls made.
    stats : dict
        ``STAT`` counters printed by the driver (paths taken).
    failures : tuple of str
        The first violations (``FAIL`` lines); empty when every promise held.
    returncode : int
        Exit code of the driver (non-zero on a violation or a sanitizer report).
    output : str
        Everything the driver printed (sanitizer reports included).
    """

    name: str
    precision: str
    structure: str
    order: tuple
    realisation: str
    calls: int
    stats: dict
    failures: tuple
    returncode: int
    output: str

    @property
    def passed(self) -> bool:
        return self.returncode == 0 and not self.failures and self.stats.get("calls") == self.calls


def fuzz_keys(plants: dict | None = None) -> list:
    """``"<plant>/<structure>/o<order>/<realisation>"`` for every registered structure of
    each plant: a structure with a UDE filter in both filter orders (1, 2) and both
    realisations; one without (``iol``, the ESO, the TDC) once per realisation it takes
    (``o-``: no filter order), ``iol`` once (it has no estimator)."""
    from ..design import structures
    from ..design.controller import REALISATIONS

    keys = []
    for pname in (plants or FUZZ_PLANTS):
        for name in structures.names():
            st = structures.get(name)
            if st.ude_filter:
                keys += [f"{pname}/{name}/o{k}/{r}" for k in (1, 2) for r in REALISATIONS]
            elif st.estimates_d and "realisation" in st.ude_keys:
                keys += [f"{pname}/{name}/o-/{r}" for r in REALISATIONS]
            else:
                keys.append(f"{pname}/{name}/o-/{REALISATIONS[0]}")
    return keys


def fuzz_design(key: str, plants: dict | None = None):
    """The design of one :func:`fuzz_keys` entry.

    Parameters
    ----------
    key : str
        ``"<plant>/<structure>/o<order>/<realisation>"``.
    plants : dict, optional
        Name -> plant-file text (default :data:`FUZZ_PLANTS`).

    Returns
    -------
    Design
    """
    import tomllib
    import warnings

    from ..design import structures
    from ..design.spec import DesignSpec, design
    from ..model.analysis import analyze
    from ..model.plantfile import parse_plant_file, thaw
    from ..model.settings import analysis_options

    pname, structure, order, real = key.split("/")
    st = structures.get(structure)
    pf = parse_plant_file(tomllib.loads((plants or FUZZ_PLANTS)[pname]), pname)
    table = dict(thaw(pf.design))
    table["structure"] = structure
    ude = {k: v for k, v in dict(table.get("ude", {})).items() if k in st.ude_keys}
    if "realisation" in st.ude_keys:
        ude["realisation"] = real
    if order != "o-":
        ude["order"] = int(order[1:])
    table["ude"] = ude
    if not st.observer_keys:
        table.pop("observer", None)
    elif st.observer and not st.ude_filter and "poles" in table.get("observer", {}):
        # an extended-state observer estimates d as one more state: lambda + 1 poles
        poles = list(table["observer"]["poles"])
        table["observer"] = {"poles": poles + poles[-1:]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        an = analyze(pf.plant, **analysis_options(table))
        return design(an, DesignSpec.from_table(table))


def fuzz_designs(plants: dict | None = None) -> list:
    """``[(key, Design)]`` for every :func:`fuzz_keys` entry."""
    return [(key, fuzz_design(key, plants)) for key in fuzz_keys(plants)]


def _nums(values) -> str:
    return ", ".join(repr(float(v)) for v in values)


def driver_source(design, manifest: dict) -> str:
    """The driver's C text for the library of ``design`` described by ``manifest``."""
    import numpy as np

    from ..design.linear import _operating_subs, operating_measurement

    c = design.controller
    subs = _operating_subs(design)
    meas_c = [float(v) for v in operating_measurement(design)]
    ref_c = [float(subs[r]) for r in c.ref]
    ua_c = [float(v) for v in design.plant.operating_input]
    sat = design.saturation
    name = manifest["name"]
    text = (_DRIVER.replace("@UNAME@", name.upper()).replace("@NAME@", name)
            .replace("@MEAS_C@", _nums(meas_c)).replace("@MEAS_W@", _nums(np.ones(len(meas_c))))
            .replace("@REF_C@", _nums(ref_c)).replace("@REF_W@", _nums(np.ones(len(ref_c))))
            .replace("@UA_C@", _nums(ua_c)).replace("@UA_W@", _nums(5.0 * np.ones(len(ua_c)))))
    if sat:
        text = (text.replace("@SAT_LO@", _nums([lo for lo, _ in sat]))
                .replace("@SAT_HI@", _nums([hi for _, hi in sat])))
    return text


def _defines(design, manifest: dict) -> list:
    out = []
    if manifest["precision"] == "float":
        out.append("-DIS_FLOAT")
    if design.saturation:
        out.append("-DSATURATED")
    if design.controller.singular is not None:
        out.append("-DHAS_SINGULAR")
    if manifest["uses_meas_last"]:
        out.append("-DHAS_MEAS_LAST")
    if manifest["uses_ref_last"]:
        out.append("-DHAS_REF_LAST")
    return out


def build_driver(design, lib_dir, work_dir) -> Path:
    """Compile the library in ``lib_dir`` with the driver under the sanitizers.

    Returns
    -------
    pathlib.Path
        The executable.

    Raises
    ------
    BuildError
        No host gcc, or the build failed (its first line is in the message).
    """
    cc = shutil.which("gcc")
    if cc is None:
        raise BuildError("no host gcc; the fuzz needs gcc with AddressSanitizer and UBSan")
    lib_dir, work = Path(lib_dir), Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    manifest = json.loads((lib_dir / "manifest.json").read_text())
    name = manifest["name"]
    drv = work / f"{name}_fuzz.c"
    drv.write_text(driver_source(design, manifest))
    exe = work / f"{name}_fuzz"
    cmd = [cc, *_STRICT, "-O0", "-g", *SANITIZE, *_defines(design, manifest), "-I", str(lib_dir),
           str(drv), str(lib_dir / f"{name}.c"), "-o", str(exe), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        first = (proc.stderr.strip().splitlines() or ["(no output)"])[0]
        raise BuildError(f"building the fuzz driver of {name} failed: {first}")
    return exe


def fuzz_library(design, lib_dir, work_dir, *, calls: int = 100_000, seed: int = 0,
                 timeout: float = 600.0) -> FuzzResult:
    """Build and run the fuzz of one library (module docstring).

    Parameters
    ----------
    design : Design
        The design the library in ``lib_dir`` was generated from.
    lib_dir : path-like
        The generated library.
    work_dir : path-like
        Where the driver and the executable go.
    calls : int
        Calls of the API to make.
    seed : int
        Mixed into the driver's random generator.
    timeout : float
        Seconds the driver may run.

    Returns
    -------
    FuzzResult

    Raises
    ------
    BuildError
        The driver could not be built.
    """
    exe = build_driver(design, lib_dir, work_dir)
    manifest = json.loads((Path(lib_dir) / "manifest.json").read_text())
    proc = subprocess.run([str(exe), str(int(calls)), str(int(seed))], capture_output=True,
                          text=True, timeout=timeout,
                          env={"ASAN_OPTIONS": "detect_leaks=0", "UBSAN_OPTIONS": "print_stacktrace=1",
                               "PATH": "/usr/bin:/bin"})
    out = proc.stdout + proc.stderr
    stats = {m.group(1): int(m.group(2)) for m in re.finditer(r"^STAT (\w+) (-?\d+)$", proc.stdout, re.M)}
    failures = tuple(line for line in proc.stdout.splitlines() if line.startswith("FAIL"))
    return FuzzResult(name=manifest["name"], precision=manifest["precision"],
                      structure=manifest["structure"], order=tuple(design.order),
                      realisation=manifest["realisation"], calls=int(calls), stats=stats,
                      failures=failures, returncode=proc.returncode, output=out)


# ------------------------------------------------------------------ the setpoint filter
def ref_driver_source(design, manifest: dict) -> str:
    """The C text of the setpoint filter's fuzz driver (``<name>_ref.h``) for ``design``."""
    from ..design.linear import operating_reference

    name = manifest["name"]
    r0 = [float(v) for v in operating_reference(design)]
    offs, off = [], 0
    for lam in design.analysis.relative_degree:
        offs.append(off)
        off += lam + 1
    return (_REF_DRIVER.replace("@UNAME@", name.upper()).replace("@NAME@", name)
            .replace("@OFFS@", ", ".join(str(o) for o in offs))
            .replace("@SP_C@", _nums([r0[o] for o in offs]))
            .replace("@SP_W@", _nums([1.0] * len(offs))))


def fuzz_ref_library(design, lib_dir, work_dir, *, calls: int = 100_000, seed: int = 0,
                     timeout: float = 600.0) -> FuzzResult:
    """Build and run the fuzz of the setpoint filter ``<name>_ref.c`` of one library.

    The driver calls ``<name>_ref_init`` and ``<name>_ref_step`` ``calls`` times with
    the adversarial values of :func:`fuzz_library` (NaN, +-Inf, +-the largest value,
    +-1e35 or +-1e305, subnormals, -0.0, in bursts, setpoints held for a while), and
    overwrites the state with NaN or Inf now and then. After every call it checks
    docs/setpoint-filter.md: ERR_MEAS from ``init`` exactly for a non-finite ``y0``
    (``*s`` untouched), an OK ``init`` at rest on ``y0``; ERR_REF from ``step``
    exactly for a non-finite setpoint; ERR_NUMERIC always with RESTARTED, a restart
    leaving the filter at rest on the setpoint in use with ``ref`` that state, a
    state that is not finite always restarted; otherwise ``ref`` the state before
    the step; ``faults`` + 1 exactly on a non-OK return; ``ref`` and the state always
    finite; ``setpoint_last`` the setpoint used; never two restarts in a row on one
    setpoint (the filter cannot latch), and OK after a restart on a sane setpoint.

    Parameters
    ----------
    design : Design
    lib_dir : path-like
        The generated library (``<name>_ref.c`` and ``<name>.h`` in it).
    work_dir : path-like
    calls, seed, timeout : int, int, float
        As for :func:`fuzz_library`.

    Returns
    -------
    FuzzResult
        ``structure`` is ``"setpoint_filter"``.

    Raises
    ------
    BuildError
        No host gcc, or the driver did not build.
    """
    cc = shutil.which("gcc")
    if cc is None:
        raise BuildError("no host gcc; the fuzz needs gcc with AddressSanitizer and UBSan")
    lib_dir, work = Path(lib_dir), Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    manifest = json.loads((lib_dir / "manifest.json").read_text())
    name = manifest["name"]
    drv = work / f"{name}_ref_fuzz.c"
    drv.write_text(ref_driver_source(design, manifest))
    exe = work / f"{name}_ref_fuzz"
    defines = ["-DIS_FLOAT"] if manifest["precision"] == "float" else []
    cmd = [cc, *_STRICT, "-O0", "-g", *SANITIZE, *defines, "-I", str(lib_dir), str(drv),
           str(lib_dir / f"{name}_ref.c"), "-o", str(exe), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        first = (proc.stderr.strip().splitlines() or ["(no output)"])[0]
        raise BuildError(f"building the setpoint-filter fuzz driver of {name} failed: {first}")
    proc = subprocess.run([str(exe), str(int(calls)), str(int(seed))], capture_output=True,
                          text=True, timeout=timeout,
                          env={"ASAN_OPTIONS": "detect_leaks=0", "UBSAN_OPTIONS": "print_stacktrace=1",
                               "PATH": "/usr/bin:/bin"})
    stats = {m.group(1): int(m.group(2)) for m in re.finditer(r"^STAT (\w+) (-?\d+)$", proc.stdout, re.M)}
    failures = tuple(line for line in proc.stdout.splitlines() if line.startswith("FAIL"))
    return FuzzResult(name=name, precision=manifest["precision"], structure="setpoint_filter",
                      order=tuple(design.order), realisation=manifest["realisation"],
                      calls=int(calls), stats=stats, failures=failures,
                      returncode=proc.returncode, output=proc.stdout + proc.stderr)
