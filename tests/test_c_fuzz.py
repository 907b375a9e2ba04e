"""Fuzz of the C contract under AddressSanitizer and UBSan (ude_design.verify.fuzz).

Every structure x UDE filter order (1, 2) x realisation x precision (and the
structures without a UDE filter, the ESO and the TDC, per realisation), on two plants
beyond the paper's (a pendulum with b = cos(theta) and actuator limits, a coupled
two-output plant without limits), 10^5 calls each with adversarial inputs; the
driver checks the header's promises after every call. ``benchmarks/c_fuzz.py``
runs the same with 10^6 calls.

The driver itself is checked: libraries with a contract hole put back in (the
restart flag dropped, a fault not counted, d_hat not checked) must fail it.
"""
from __future__ import annotations

import shutil
from concurrent.futures import ThreadPoolExecutor

import pytest

from ude_design.codegen.export import generate_library, write_library
from ude_design.verify.fuzz import (FUZZ_PLANTS, fuzz_design, fuzz_keys, fuzz_library,
                                   fuzz_ref_library)

CALLS = 100_000
pytestmark = [pytest.mark.skipif(shutil.which("gcc") is None, reason="host gcc missing"),
              pytest.mark.slow]

CONFIGS = [(key, prec) for key in fuzz_keys() for prec in ("double", "float")]
# The bound on numeric runs below rests on init(meas) being finite for every finite
# meas, true of the emulated design; the exact design of iol_ude and iol_udem starts its
# filter state at a gain K times the measured derivative, which overflows for a
# measurement beyond DBL_MAX/K (docs/c-api.md, "Recovery"). Pinned to Euler.
PLANTS = {name: text.replace("[design]\n", '[design]\ndiscretization = "euler"\n')
          for name, text in FUZZ_PLANTS.items()}


@pytest.fixture(scope="module")
def fuzzed(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    designs = {key: fuzz_design(key, PLANTS) for key in fuzz_keys()}

    def one(cfg):
        key, prec = cfg
        lib = root / key.replace("/", "_") / prec
        write_library(generate_library(designs[key], prec), lib)
        return cfg, fuzz_library(designs[key], lib, lib / "fuzz", calls=CALLS)

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(pool.map(one, CONFIGS))


def test_every_combination_is_covered():
    from ude_design.design import structures
    keys = {k for k, _ in CONFIGS}
    for plant in ("fz_pend", "fz_mimo"):
        for structure in ("iol_ude", "iol_udem", "observer_iol_udem"):
            for order in (1, 2):
                for real in ("applied_input", "paper"):
                    assert f"{plant}/{structure}/o{order}/{real}" in keys
        assert f"{plant}/iol/o-/applied_input" in keys
        # every registered structure is fuzzed, the newer estimators too
        assert {k.split("/")[1] for k in keys if k.startswith(plant)} == set(structures.names())
    assert {p for _, p in CONFIGS} == {"double", "float"}


@pytest.mark.slow
@pytest.mark.parametrize("cfg", CONFIGS, ids=[f"{k}/{p}" for k, p in CONFIGS])
def test_contract_holds_under_fuzzing(fuzzed, cfg):
    r = fuzzed[cfg]
    assert r.passed, (r.failures, r.output[-3000:])
    st = r.stats
    assert st["calls"] == CALLS >= 10 ** 5
    # the adversarial paths were taken, not only the good one
    for key in ("err_meas", "err_ref", "numeric", "bad_u_applied", "update_alone", "output_alone",
                "init", "ok"):
        assert st[key] > 0, key
    if r.structure != "iol" and not r.structure.endswith("tdc"):
        assert st["restarts"] > 0
    if r.structure != "iol":                     # iol has no init_bumpless
        assert st["init_bumpless"] > 0
        if r.name == "fz_pend":                  # the plant with actuator limits
            assert st["clamped"] > 0
    else:
        assert st["init_bumpless"] == 0
    if r.structure in ("iol", "iol_ude", "iol_udem", "observer_iol_udem"):
        # their init(meas) is finite for every finite meas, so the restart always takes
        # (a TDC's init of an absurd measurement can overflow: the restart waits then,
        # which the driver checks sample by sample)
        assert st["max_numeric_run"] <= 10


# ------------------------------------------------------------------ the driver can fail
MUTATIONS = {
    # the restart happens but is not reported
    "restart flag dropped": ("rc |= FZ_PEND_RESTARTED;", ";"),
    # a numeric fault not counted in faults
    "fault not counted": ("faults = s->faults + 1UL;", "faults = s->faults;"),
    # the restart never happens: ERR_NUMERIC latches
    "no restart": ("s->numeric_run >= (unsigned long)(FZ_PEND_RESTART_AT)",
                   "s->numeric_run >= 100000000UL"),
    # init_bumpless clamps u_applied without saying so
    "clamp not reported": ("rc |= FZ_PEND_CLAMPED;", ";"),
    # init_bumpless leaves a fault count behind
    "bumpless start with faults": ("    (void)rb;\n    s->faults = 0UL;", "    (void)rb;\n    s->faults = 1UL;"),
}


@pytest.mark.parametrize("mutation", sorted(MUTATIONS))
def test_a_contract_hole_is_found(tmp_path, mutation):
    key = "fz_pend/observer_iol_udem/o2/applied_input"
    d = fuzz_design(key, PLANTS)
    lib = generate_library(d, "double")
    old, new = MUTATIONS[mutation]
    assert old in lib.source
    write_library(lib, tmp_path / "lib")
    src = tmp_path / "lib" / "fz_pend.c"
    src.write_text(src.read_text().replace(old, new))
    r = fuzz_library(d, tmp_path / "lib", tmp_path / "fuzz", calls=20_000)
    assert not r.passed and r.failures


def test_an_unchecked_d_hat_is_found(tmp_path):
    """Filter order 2 without the d_hat finiteness checks (as the library was)."""
    key = "fz_pend/observer_iol_udem/o2/applied_input"
    d = fuzz_design(key, PLANTS)
    lib = generate_library(d, "double")
    check = " && FZ_PEND_FINITE1(dh)"
    assert check in lib.source
    write_library(lib, tmp_path / "lib")
    src = tmp_path / "lib" / "fz_pend.c"
    src.write_text(src.read_text().replace(check, ""))
    r = fuzz_library(d, tmp_path / "lib", tmp_path / "fuzz", calls=CALLS)
    assert not r.passed


# ------------------------------------------------------------------ the setpoint filter
# The filter (<name>_ref.c) does not depend on the structure: one library per plant.
REF_CONFIGS = [(plant, prec) for plant in ("fz_pend", "fz_mimo") for prec in ("double", "float")]


def _ref_library(tmp, plant, precision):
    d = fuzz_design(f"{plant}/iol/o-/applied_input")
    lib = tmp / f"{plant}_{precision}"
    write_library(generate_library(d, precision), lib)
    return d, lib


@pytest.mark.parametrize("plant, precision", REF_CONFIGS)
def test_setpoint_filter_contract_holds_under_fuzzing(tmp_path, plant, precision):
    d, lib = _ref_library(tmp_path, plant, precision)
    r = fuzz_ref_library(d, lib, tmp_path / "fuzz", calls=CALLS)
    assert r.passed, (r.failures, r.output[-3000:])
    st = r.stats
    assert st["calls"] == CALLS
    for key in ("ok", "err_meas", "err_ref", "restarts", "init", "corrupted"):
        assert st[key] > 0, key
    # restarts beyond the overwritten states: overflowing next states were reached
    assert st["restarts"] > st["corrupted"]


REF_MUTATIONS = {
    # the filter of before: an overflowing next state is not committed, ERR_NUMERIC latches
    "latches": ("        fz_pend_ref_rest(s, w);\n        rc |= FZ_PEND_ERR_NUMERIC | FZ_PEND_RESTARTED;",
                "        (void)fz_pend_ref_rest;\n        rc |= FZ_PEND_ERR_NUMERIC;"),
    # the restart happens but is not reported
    "restart flag dropped": ("rc |= FZ_PEND_ERR_NUMERIC | FZ_PEND_RESTARTED;", "rc |= FZ_PEND_ERR_NUMERIC;"),
    # a fault not counted
    "fault not counted": ("        s->faults += 1UL;", "        ;"),
}


@pytest.mark.parametrize("mutation", sorted(REF_MUTATIONS))
def test_a_setpoint_filter_contract_hole_is_found(tmp_path, mutation):
    d, lib = _ref_library(tmp_path, "fz_pend", "double")
    src = lib / "fz_pend_ref.c"
    old, new = REF_MUTATIONS[mutation]
    assert old in src.read_text()
    src.write_text(src.read_text().replace(old, new))
    r = fuzz_ref_library(d, lib, tmp_path / "fuzz", calls=20_000)
    assert not r.passed and r.failures
