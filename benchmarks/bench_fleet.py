"""Fleet allocation throughput: curves and whole allocation, in-process and on Dask.

Usage::

    nice -n 10 python benchmarks/bench_fleet.py --loops 1000
    nice -n 10 python benchmarks/bench_fleet.py --loops 100000 --workers 2

Prints one JSON object: seconds and loops per second for the curves alone (one chunk
pass of ``build_curves``) and for the whole allocation (wall time, and the CPU time of this
process: on a shared machine judge in-process runs by it) (``solve_fleet`` without baselines:
cost table, curves, the refinement pass and the graded last pass, price iterations,
designs; ``--variant`` the capacity, exact by default), the cost of one
price iteration (``dual_value``: in-process on the whole final curves, and on the coarse
curves both in-process and as the reduction over the chunks kept on the Dask workers, with
a check that the two agree bit for bit) and the certified gap.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--loops", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--skip-curves", action="store_true")
    ap.add_argument("--skip-solve", action="store_true")
    ap.add_argument("--variant", default="exact", help="Theorem 1's capacity (exact|derived)")
    args = ap.parse_args()
    from csc_analysis.fleet import SolveOptions, random_fleet, solve_fleet
    from csc_analysis.fleet.allocate import dual_value, maximise_dual
    from csc_analysis.fleet.distributed import Executor
    from csc_analysis.fleet.reduce import ChunkedCurves, chunk_facts
    from csc_analysis.fleet.solve import _chunks, curves_chunk, tables_for

    fleet = random_fleet(args.loops, args.seed)
    opt = SolveOptions(variant=args.variant)
    t = time.perf_counter()
    tables = tables_for(fleet, opt.loss_points)
    t_table = time.perf_counter() - t
    out = {"loops": args.loops, "workers": args.workers, "table_seconds": t_table,
           "cpu_count": os.cpu_count(), "load_average": os.getloadavg()[0]}
    if not args.skip_curves:
        with Executor(workers=args.workers) as ex:
            if ex.client is not None:  # what one Dask round trip costs
                ex.map(abs, [(1,)] * 2)
                t = time.perf_counter()
                for _ in range(20):
                    ex.map(abs, [(1,)] * 2)
                out["dask_round_trip_seconds"] = (time.perf_counter() - t) / 20
            t = time.perf_counter()
            size = ex.chunk_size(fleet.n_loops, opt.chunk)
            idx = _chunks(fleet.n_loops, size)
            cc = ChunkedCurves(ex, ex.keep(curves_chunk, [(fleet.take(c), tables, opt.points,
                                                           fleet.n_loops, opt.variant)
                                                          for c in idx]),
                               [c.size for c in idx])
            cc.map(chunk_facts)            # waits for the curves (they stay on the workers)
            dt = time.perf_counter() - t
            out |= {"curves_seconds": dt, "curves_loops_per_s": args.loops / dt,
                    "chunks": len(idx)}
            w0 = fleet.total_bandwidth_hz
            lam = maximise_dual(cc, w0)[0]
            reps = 20
            t = time.perf_counter()
            for _ in range(reps):     # one price iteration: the reduction over the chunks
                on_ex = dual_value(cc, w0, lam)
            out["price_iteration_seconds_" + ("dask" if ex.client else "chunks_in_process")] = \
                (time.perf_counter() - t) / reps
            whole = cc.gather()
            cc.release()
        t = time.perf_counter()
        for _ in range(reps):
            in_proc = dual_value(whole, w0, lam)
        out |= {"price_iteration_seconds_in_process": (time.perf_counter() - t) / reps,
                "price_iteration_grid_points": int(whole.w.shape[1]),
                "price_iteration_identical": on_ex == in_proc}
    if args.skip_solve:
        print(json.dumps(out, indent=1))
        return
    t, c = time.perf_counter(), time.process_time()
    res = solve_fleet(fleet, options=opt, workers=args.workers, baselines=False)
    dt, cpu = time.perf_counter() - t, time.process_time() - c
    a = res.allocation
    reps = 20
    t = time.perf_counter()
    for _ in range(reps):
        dual_value(res.curves, fleet.total_bandwidth_hz, a.dual_price)
    it = (time.perf_counter() - t) / reps
    out |= {"solve_seconds": dt, "solve_loops_per_s": args.loops / dt,
            "solve_cpu_seconds_this_process": cpu, "status": res.status,
            "gap": a.gap, "variant": res.variant, "price_iterations": len(a.history),
            "cost_bracket_share": float(1.0 - np.sum(res.cost_lower) / np.sum(res.cost)),
            "price_iteration_seconds": it, "grid_points_per_loop": int(res.curves.w.shape[1]),
            "executor": res.executor, "total_cost": res.total_cost,
            "stable_share": float(np.mean(res.stable))}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
