"""Cost of the design figures: seconds to draw and write, and file sizes.

For the built-in plants (wing-rock, SRV02), per figure of
:func:`ude_design.report.design_figures.design_figures` (s-plane, z-plane, the
loop at each input) and per format (PNG, SVG): the best of ``--repeat`` wall
times and the bytes written. Prints a table and writes JSON (default
benchmarks/results/figure_cost.json).

    python benchmarks/figure_cost.py [--repeat 3] [--out FILE]
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path

from ude_design.jsonout import dumps
from ude_design.pipeline import load_design
from ude_design.report.frequency import draw_loop
from ude_design.report.polemap import draw_pole_map, draw_z_plane
from ude_design.report.style import DPI, save_figure

#: The "benchmark" key of the result (docs/schemas/benchmark.schema.json).
BENCHMARK = Path(__file__).stem

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "figure_cost.json"))
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for plant in ("wing-rock", "srv02"):
            _, d, st = load_design(plant)
            figures = [("poles", lambda: draw_pole_map(d, st)), ("zplane", lambda: draw_z_plane(d, st))]
            figures += [(f"loop_{u}", lambda j=j: draw_loop(d, st, j)[0])
                        for j, u in enumerate(d.plant.inputs)]
            for name, draw in figures:
                for fmt in ("png", "svg"):
                    best, size = float("inf"), 0
                    for _ in range(args.repeat):
                        t0 = time.perf_counter()
                        path = save_figure(draw(), Path(tmp) / f"{d.name}_{name}.{fmt}")
                        best = min(best, time.perf_counter() - t0)
                        size = path.stat().st_size
                    rows.append({"plant": d.name, "figure": name, "format": fmt,
                                 "seconds": best, "bytes": size})
    print(f"{'plant':<10} {'figure':<8} {'format':<6} {'seconds':>8} {'kB':>7}")
    for r in rows:
        print(f"{r['plant']:<10} {r['figure']:<8} {r['format']:<6} {r['seconds']:8.2f} "
              f"{r['bytes'] / 1000:7.1f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(dumps("benchmark", {"benchmark": BENCHMARK, "dpi": DPI, "repeat": args.repeat, "rows": rows}))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
