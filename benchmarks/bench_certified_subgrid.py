"""What the report's certified sub-grid costs (report/certified_grid.py); figures in
benchmarks/README.md.

``python benchmarks/bench_certified_subgrid.py [--workers N] [--gap G] [--time-limit S]
[--fast]`` sweeps the sub-grid of the report's main grid (every 4th rho and D_c,max, every
r: 5 x 5 x 5 = 125 points; ``--fast``: the CI grid's 3 points) with the sweep variable
``certified_lower_bound`` on, exactly as ``csc report`` does (same options, same runner;
``--workers``: a local Dask cluster), into a fresh store, and prints the wall time, the
counts by status, the brackets reached and the time per point.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from csc_analysis.report.build import default_grids
from csc_analysis.report.certified_grid import (
    SUBGRID_GAP,
    TIME_LIMIT_FULL_S,
    subgrid_axes,
    subgrid_options,
    subgrid_reading,
    subgrid_records,
    subgrid_summary,
)
from csc_analysis.scenario import table2
from csc_analysis.sweep import make_grid, run_sweep


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--gap", type=float, default=SUBGRID_GAP)
    p.add_argument("--time-limit", type=float, default=TIME_LIMIT_FULL_S)
    p.add_argument("--fast", action="store_true")
    args = p.parse_args()
    opts = subgrid_options(args.fast) | {"certify_gap": args.gap,
                                         "certify_time_limit_s": args.time_limit}
    axes = subgrid_axes(default_grids(args.fast).main)
    grid = make_grid(axes, table2(), opts)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run = run_sweep(grid, Path(tmp) / "certified", workers=args.workers, progress=True)
        wall = time.perf_counter() - t0
    rec = subgrid_records(run.dataset)
    s = subgrid_summary(rec)
    print(f"{len(rec)} points, gap {args.gap:g}, time limit {args.time_limit:g} s, "
          f"{run.executor}: {wall:.1f} s wall (sweep: DE + certificate per chunk)")
    print("counts:", s["counts"])
    for st in ("optimal", "time_limit"):
        bg = np.array([r["bracket_gap"] for r in rec if r["status"] == st])
        if bg.size:
            print(f"  {st}: bracket gap median {np.median(bg):.2e}, max {bg.max():.2e}; "
                  f"<= 1e-3 at {int(np.sum(bg <= 1e-3))} of {bg.size}")
    sec = np.array([r["seconds"] for r in rec])
    print(f"certificate seconds per point: median {np.median(sec):.2f}, max {sec.max():.2f}, "
          f"sum {sec.sum():.1f}")
    print(subgrid_reading(s, args.gap))


if __name__ == "__main__":
    main()
