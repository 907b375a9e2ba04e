"""The C contract fuzz with 10^6 calls per library (tests/test_c_fuzz.py makes 10^5).

Every structure x UDE filter order (1, 2) x realisation x precision of the fuzz
plants (ude_design.verify.fuzz.FUZZ_PLANTS), and each plant's setpoint filter per
precision (fuzz_ref_library), built with
-fsanitize=address,undefined; the driver checks the header's promises after every
call. Prints a table (calls, paths taken, violations, seconds) and writes JSON
(default benchmarks/results/c_fuzz.json). Exit code 1 when any library fails.

    PYTHONPATH=$PWD python benchmarks/c_fuzz.py [--calls 1000000] [--seed 0] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ude_design.jsonout import dumps  # noqa: E402
from ude_design.codegen.export import generate_library, write_library  # noqa: E402
from ude_design.verify.fuzz import fuzz_design, fuzz_keys, fuzz_library, fuzz_ref_library  # noqa: E402

#: The "benchmark" key of the result (docs/schemas/benchmark.schema.json).
BENCHMARK = Path(__file__).stem


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=1_000_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "c_fuzz.json"))
    args = ap.parse_args(argv)
    designs = {key: fuzz_design(key) for key in fuzz_keys()}
    configs = [(key, prec) for key in designs for prec in ("double", "float")]
    rows = []
    with tempfile.TemporaryDirectory(prefix="ude_fuzz_") as tmp:
        def one(cfg):
            key, prec = cfg
            lib = Path(tmp) / key.replace("/", "_") / prec
            write_library(generate_library(designs[key], prec), lib)
            t0 = time.perf_counter()
            r = fuzz_library(designs[key], lib, lib / "fuzz", calls=args.calls, seed=args.seed,
                             timeout=3600)
            return key, prec, r, time.perf_counter() - t0

        def one_ref(cfg):
            plant, prec = cfg               # the setpoint filter does not depend on the structure
            key = f"{plant}/iol/o-/applied_input"
            lib = Path(tmp) / f"{plant}_ref" / prec
            write_library(generate_library(designs[key], prec), lib)
            t0 = time.perf_counter()
            r = fuzz_ref_library(designs[key], lib, lib / "fuzz", calls=args.calls, seed=args.seed,
                                 timeout=3600)
            return f"{plant}/setpoint_filter", prec, r, time.perf_counter() - t0

        ref_configs = sorted({(k.split("/")[0], prec) for k, prec in configs})
        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            for key, prec, r, secs in [*pool.map(one, configs), *pool.map(one_ref, ref_configs)]:
                st = r.stats
                rows.append({"library": key, "precision": prec, "calls": st.get("calls", 0),
                             "passed": r.passed, "violations": list(r.failures), "seconds": secs,
                             "paths": {k: v for k, v in st.items() if k not in ("calls", "failures")}})
    print(f"{'library':<44} {'prec':<6} {'calls':>8} {'numeric':>8} {'restarts':>8} "
          f"{'meas':>7} {'ref':>7} {'fails':>5} {'s':>6}")
    for row in rows:
        p = row["paths"]
        print(f"{row['library']:<44} {row['precision']:<6} {row['calls']:>8} "
              f"{p.get('numeric', 0):>8} {p.get('restarts', 0):>8} {p.get('err_meas', 0):>7} "
              f"{p.get('err_ref', 0):>7} {len(row['violations']):>5} {row['seconds']:>6.1f}")
    passed = all(r["passed"] for r in rows)
    total = sum(r["calls"] for r in rows)
    print(f"{len(rows)} libraries, {total} calls: {'every promise held' if passed else 'FAILURES'}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(dumps("benchmark", {"benchmark": BENCHMARK, "calls_per_library": args.calls, "seed": args.seed,
                               "passed": passed, "libraries": rows}))
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
