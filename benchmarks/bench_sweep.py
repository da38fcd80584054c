"""Benchmarks of the sweeps and the report (issue 8). Prints the figures recorded in
benchmarks/README.md.

    python benchmarks/bench_sweep.py report        # the default report grid, full mode
    python benchmarks/bench_sweep.py scale         # 10,000 points, in-process / 1 / 2 workers
    python benchmarks/bench_sweep.py persistence   # store overhead per point
    python benchmarks/bench_sweep.py perpoint      # per-point cost of the default report grid
    python benchmarks/bench_sweep.py scale100k --runs 1,2 [--scheduler tcp://127.0.0.1:8786]
                                                   # 100,000 points, points/s/worker

``perpoint`` times whole chunks of the default report grid (20 rho x 20 D_c,max x 5 r, DE
and every bound) in this process, first chunk (cold: loss table, least-loss splits) and
later ones (warm); it defines the grid itself, so the same script times an older checkout
(``PYTHONPATH=<old tree> python benchmarks/bench_sweep.py perpoint``) for the "before"
figure. ``scale100k`` runs 100,000 points (rho x D_c,max x r x SNR_u x W_0 = 10 x 10 x 5 x
20 x 10) with the DE design and bounds off, on a local cluster of 1 and 2 workers and, with
``--scheduler``, on a running scheduler (``dask scheduler`` + ``dask worker``).

``scale`` uses the ``lq_split`` design without bounds by default: it measures the sweep
machinery -- chunking, Dask, the store -- on 10,000 points in seconds. ``--design de
--max-generations 20 --runs 1,2`` times Algorithm 1 itself (minutes per run).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from csc_analysis.sweep import ChunkTask, compute_chunk, make_grid, run_sweep
from csc_analysis.sweep.store import SweepStore


def _load() -> str:
    return " ".join(f"{x:.1f}" for x in os.getloadavg())


def bench_report(out: Path) -> None:
    from csc_analysis.report import build_report

    t0 = time.perf_counter()
    res = build_report(out / "report", fast=False, progress=True)
    total = time.perf_counter() - t0
    print(f"report (full default grids): {total:.1f} s; load average {_load()}")
    for s in res.sections:
        print(f"  {s.id:<13} {s.seconds:7.1f} s  available={s.available}")


def _grid_10k(design: str, chunk: int, max_generations: int | None = None):
    axes = {"control.rho": np.round(np.linspace(0.995, 0.9999, 10), 6).tolist(),
            "network.d_max_s": np.round(np.linspace(0.06, 0.1, 10), 6).tolist(),
            "sensing.bits": [4, 5, 6, 7, 8],
            "uplink.snr_db": np.linspace(20.0, 39.0, 20).tolist()}
    from csc_analysis.scenario import table2

    base = table2()
    if max_generations is not None:
        base = base.with_overrides({"de.max_generations": max_generations})
    return make_grid(axes, base, {"design": design, "bounds": False, "chunk_size": chunk,
                                  "name": "bench-10k"})


def bench_scale(out: Path, design: str, chunk: int, max_generations: int | None,
                runs: list[str]) -> None:
    grid = _grid_10k(design, chunk, max_generations)
    print(f"{grid.n_points} points, {len(grid.chunks())} chunks of <= {chunk}, design "
          f"{design}; load average {_load()}")
    times = {}
    for label, kw in (("in-process", {}), ("1 worker", {"workers": 1}),
                      ("2 workers", {"workers": 2})):
        if label.split()[0] not in runs:
            continue
        store = out / f"s-{label.replace(' ', '')}"
        t0 = time.perf_counter()
        run = run_sweep(grid, store, progress=True, **kw)
        times[label] = time.perf_counter() - t0
        assert int(run.dataset["done"].sum()) == grid.n_points
        print(f"  {label:<10} {times[label]:8.1f} s  ({1e3 * times[label] / grid.n_points:.2f} "
              f"ms/point); load average {_load()}")
    if "1 worker" in times and "2 workers" in times:
        print(f"  speed-up 2 workers vs 1 worker: {times['1 worker'] / times['2 workers']:.2f}x")


REPORT_MAIN_AXES = {"control.rho": np.round(1.0 - np.logspace(-2, -4, 20), 8).tolist(),
                    "network.d_max_s": np.round(np.linspace(0.06, 0.1, 20), 6).tolist(),
                    "sensing.bits": [4, 5, 6, 7, 8]}


def _timed(owner, name: str, acc: dict, label: str):
    """Wrap ``owner.name`` so that its wall time adds up in ``acc[label]`` (benchmark only)."""
    fn = getattr(owner, name)

    def wrapper(*a, **k):
        t0 = time.perf_counter()
        try:
            return fn(*a, **k)
        finally:
            acc[label] = acc.get(label, 0.0) + time.perf_counter() - t0

    setattr(owner, name, wrapper)
    return fn


def bench_perpoint(chunks: list[int] | None, passes: int = 1, gain_branch: int = 0) -> None:
    """Chunks of the default report grid (all of them when ``chunks`` is None), with the
    time of each chunk split into DE, the least-loss split, the relaxation re-solve and the
    rest (evaluation, brackets, Theorem 4 scan, Monte Carlo off, storage not included).
    ``passes`` > 1 runs the same chunks again in the same process: from the second pass on
    every per-process cache (loss table, tolerable losses per rho, least-loss splits per
    scenario up to rho) is warm, so that pass times the work that scales with the points
    alone. ``gain_branch`` > 0 adds the tighter lower bound as the report computes it
    (``sweep.gain_branch_nodes``; the report uses ``report.build.GAIN_BRANCH_FULL``)."""
    from csc_analysis.bounds import lower_bound as lb_mod
    from csc_analysis.scenario import table2
    from csc_analysis.sweep import compute

    grid = make_grid(REPORT_MAIN_AXES, table2(), {"name": "report-main", "chunk_size": 32,
                                                  "gain_branch_nodes": gain_branch})
    all_chunks = grid.chunks()
    chunks = list(range(len(all_chunks))) if chunks is None else chunks
    print(f"default report grid: {grid.n_points} points, {len(all_chunks)} chunks of <= 32; "
          f"load average {_load()}")
    acc: dict[str, float] = {}
    _timed(compute, "_de", acc, "DE")
    from csc_analysis.bounds import bandwidth

    split_name = ("least_loss_split" if hasattr(bandwidth, "least_loss_split")
                  else "optimal_split")
    _timed(bandwidth, split_name, acc, "split")
    _timed(lb_mod.RelaxationProgram, "solve", acc, "relaxation")
    _timed(compute, "_lower_bound", acc, "lower bound")
    _timed(compute, "_certified", acc, "brackets")
    _timed(compute, "_theorem4", acc, "Theorem 4")
    if hasattr(compute, "_gain_bound"):
        _timed(compute, "_gain_bound", acc, "gain bound")
    _timed(compute.P1Problem, "from_scenarios", acc, "problem")
    _timed(compute, "evaluate_designs", acc, "evaluation")
    for pass_no in range(1, passes + 1):
        if passes > 1:
            print(f" pass {pass_no} of {passes}")
        _perpoint_pass(grid, all_chunks, chunks, acc)


def _perpoint_pass(grid, all_chunks, chunks, acc) -> None:
    total, n_total, sums, warm, n_warm = 0.0, 0, {}, {}, 0
    for i in chunks:
        pts = all_chunks[i]
        acc.clear()
        t0 = time.perf_counter()
        compute_chunk(ChunkTask(grid, i, pts))
        dt = time.perf_counter() - t0
        total, n_total = total + dt, n_total + pts.size
        parts = {k: acc.get(k, 0.0) for k in ("DE", "split", "relaxation", "lower bound",
                                              "brackets", "Theorem 4", "gain bound",
                                              "problem", "evaluation")}
        # "lower bound other": the bound's own work beside the split and the re-solve
        # (gain-independent floor, instance extraction); "rest": scenarios, mean-square
        # rate, the Dataset
        parts["lower bound other"] = (parts.pop("lower bound") - parts["split"]
                                      - parts["relaxation"])
        parts["rest"] = dt - sum(parts.values())
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + v
            if i != chunks[0]:
                warm[k] = warm.get(k, 0.0) + v
        n_warm += pts.size if i != chunks[0] else 0
        if len(chunks) <= 10 or i == chunks[0]:
            print(f"  chunk {i:>3} ({pts.size} points): {dt:7.2f} s = "
                  f"{1e3 * dt / pts.size:8.1f} ms/point ("
                  + ", ".join(f"{k} {1e3 * v / pts.size:.1f}" for k, v in parts.items())
                  + f"); load average {_load()}")
    print(f"  all {len(chunks)} chunks, {n_total} points: {total:.1f} s = "
          f"{1e3 * total / n_total:.1f} ms/point ("
          + ", ".join(f"{k} {1e3 * v / n_total:.2f}" for k, v in sums.items())
          + f" ms/point); load average {_load()}")
    if n_warm:
        print(f"  without the first chunk, {n_warm} points: "
              f"{1e3 * sum(warm.values()) / n_warm:.1f} ms/point ("
              + ", ".join(f"{k} {1e3 * v / n_warm:.2f}" for k, v in warm.items()) + ")")


def _grid_100k(chunk: int):
    from csc_analysis.scenario import table2

    axes = {"control.rho": np.round(np.linspace(0.995, 0.9999, 10), 6).tolist(),
            "network.d_max_s": np.round(np.linspace(0.06, 0.1, 10), 6).tolist(),
            "sensing.bits": [4, 5, 6, 7, 8],
            "uplink.snr_db": np.linspace(20.0, 39.0, 20).tolist(),
            "network.total_bandwidth_hz": np.linspace(1.0e6, 2.0e6, 10).tolist()}
    return make_grid(axes, table2(), {"design": "de", "bounds": False, "chunk_size": chunk,
                                      "name": "bench-100k"})


def bench_scale100k(out: Path, chunk: int, runs: list[str], scheduler: str | None,
                    scheduler_workers: int) -> None:
    grid = _grid_100k(chunk)
    print(f"{grid.n_points} points, {len(grid.chunks())} chunks of <= {chunk}, DE design "
          f"(Table II settings), bounds off; load average {_load()}")
    cases = [(f"{w} local worker(s)", {"workers": int(w)}, int(w)) for w in runs]
    if scheduler:
        cases.append((f"scheduler {scheduler}", {"scheduler": scheduler}, scheduler_workers))
    for label, kw, n_workers in cases:
        store = out / f"s100k-{len(label)}-{n_workers}"
        t0 = time.perf_counter()
        run = run_sweep(grid, store, progress=True, **kw)
        dt = time.perf_counter() - t0
        assert int(run.dataset["done"].sum()) == grid.n_points
        print(f"  {label:<32} {dt:8.1f} s  {grid.n_points / dt:8.1f} points/s  "
              f"{grid.n_points / dt / n_workers:8.1f} points/s/worker; load average "
              f"{_load()}")
        shutil.rmtree(store, ignore_errors=True)


def bench_persistence(out: Path) -> None:
    grid = _grid_10k("lq_split", 64)
    chunks = grid.chunks()[:40]
    n = sum(c.size for c in chunks)
    t0 = time.perf_counter()
    parts = [compute_chunk(ChunkTask(grid, i, c)) for i, c in enumerate(chunks)]
    t_compute = time.perf_counter() - t0
    store = SweepStore.open(out / "persist", grid)
    t0 = time.perf_counter()
    for i, ds in enumerate(parts):
        store.write_chunk(i, ds)
    t_write = time.perf_counter() - t0
    t0 = time.perf_counter()
    store.load()
    t_load = time.perf_counter() - t0
    print(f"{n} points in {len(chunks)} chunks of 64: compute {1e3 * t_compute / n:.3f} ms/point "
          f"(lq_split design), write {1e3 * t_write / n:.3f} ms/point "
          f"({1e3 * t_write / len(chunks):.1f} ms/chunk, fsync + atomic rename), "
          f"load the whole store {t_load:.2f} s; load average {_load()}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=("report", "scale", "persistence", "perpoint", "scale100k",
                                    "all"))
    p.add_argument("--design", default="lq_split", choices=("lq_split", "de"))
    p.add_argument("--chunk-size", type=int, default=100)
    p.add_argument("--max-generations", type=int, default=None,
                   help="DE generations cap for --design de (default: Table II's 1000)")
    p.add_argument("--runs", default="in-process,1,2",
                   help="which of in-process, 1 (worker), 2 (workers) to time")
    p.add_argument("--chunks", default="0,1,20,40,62",
                   help="perpoint: which chunks of the default report grid to time "
                   "('all': every chunk, in order, in one process)")
    p.add_argument("--gain-branch", type=int, default=0,
                   help="perpoint: boxes of the tighter lower bound (0: off; the report: 256)")
    p.add_argument("--passes", type=int, default=1,
                   help="perpoint: run the chunks this many times in one process (the "
                   "second pass has every per-process cache warm)")
    p.add_argument("--scheduler", default=None,
                   help="scale100k: also run on this scheduler address")
    p.add_argument("--scheduler-workers", type=int, default=2,
                   help="scale100k: workers attached to --scheduler (for points/s/worker)")
    args = p.parse_args()
    out = Path(tempfile.mkdtemp(prefix="csc-bench-sweep-"))
    try:
        if args.what in ("persistence", "all"):
            bench_persistence(out)
        if args.what in ("scale", "all"):
            bench_scale(out, args.design, args.chunk_size, args.max_generations,
                        args.runs.split(","))
        if args.what in ("report", "all"):
            bench_report(out)
        if args.what == "perpoint":
            bench_perpoint(None if args.chunks == "all"
                           else [int(c) for c in args.chunks.split(",")], args.passes,
                           args.gain_branch)
        if args.what == "scale100k":
            bench_scale100k(out, args.chunk_size if args.chunk_size != 100 else 500,
                            [r for r in args.runs.split(",") if r.isdigit()], args.scheduler,
                            args.scheduler_workers)
    finally:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
