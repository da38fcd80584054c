"""Benchmark of the quantization floor and of the side-by-side simulation (issue 19, items 4-5).

    /work/main/.venv/bin/python benchmarks/bench_floor.py

1. :func:`csc_analysis.simulate.floor.quantization_floor` on 10,000 random gains at once
   (Table II, one loss), CPU time, best of 5;
2. :func:`csc_analysis.experiments.side_by_side.simulate_side_by_side` with three designs,
   500 trials x 1000 steps each, and the figure, CPU time;
3. how far the paper's loop (deterministic quantizer) ends from the floor, and the dithered
   loop, for which the floor is exact: the tail level (steps 800-1000, mean over trials
   +- SE) / floor, at Table II (r = 6) and at the Theorem 4 binding point (rho = 0.995,
   D_c,max = 0.1 s, r = 4), for the loss-aware LQ gain K_LA and 0.5 K_LA at one split.

Threads are pinned to 1 (OMP/MKL/OpenBLAS).
"""

from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from csc_analysis.bounds.loss_aware import loss_aware_gain  # noqa: E402
from csc_analysis.experiments.side_by_side import FULL, simulate_side_by_side  # noqa: E402
from csc_analysis.report.convergence import side_by_side_figure  # noqa: E402
from csc_analysis.scenario import table2  # noqa: E402
from csc_analysis.simulate.closed_loop import LoopDesign, SimulationOptions  # noqa: E402
from csc_analysis.simulate.floor import quantization_floor  # noqa: E402

SPLIT = (792_938.16, 707_061.84)  # a budget-line split [Hz]; eps_c = 0.476 at D_c,max = 0.1 s


def _loss_aware(sc):
    eps = float(LoopDesign.from_bandwidth(sc, np.zeros((1, 3)), *SPLIT).packet_loss)
    pl, w = sc.plant, sc.weights
    return loss_aware_gain(pl.a_tilde, pl.b_tilde, w.q, w.r, eps).gain, eps


def bench_batch(repeats: int = 5) -> None:
    sc = table2()
    k, eps = _loss_aware(sc)
    rng = np.random.default_rng(0)
    gains = k * rng.uniform(0.2, 1.5, size=(10_000, 1, 3))
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fl = quantization_floor(sc, gains, eps)
        times.append(time.process_time() - t0)
    print(f"quantization_floor, 10,000 gains: best {min(times):.3f} s CPU "
          f"({int(fl.stable.sum())} mean-square stable)")


def bench_side_by_side() -> None:
    sc = table2()
    k, eps = _loss_aware(sc)
    designs = [("small", np.array([[0.15, -0.05, -0.10]]), *SPLIT, eps),
               ("loss_aware", k, *SPLIT, eps), ("half", 0.5 * k, *SPLIT, eps)]
    t0 = time.process_time()
    res = simulate_side_by_side(sc, designs, FULL)
    t1 = time.process_time()
    with tempfile.TemporaryDirectory() as tmp:
        side_by_side_figure(res, Path(tmp) / "f.png")
    t2 = time.process_time()
    print(f"side by side, 3 designs x 500 trials x 1000 steps: {t1 - t0:.2f} s CPU; "
          f"figure {t2 - t1:.2f} s CPU")


def bench_distance() -> None:
    print("tail level / floor (steps 800-1000, 500 trials; +- SE):")
    for label, sc in (("Table II, r = 6", table2()),
                      ("rho = 0.995, D_c,max = 0.1 s, r = 4",
                       table2(control__rho=0.995, network__d_max_s=0.1, sensing__bits=4))):
        k, eps = _loss_aware(sc)
        designs = [("K_LA", k, *SPLIT, eps), ("0.5 K_LA", 0.5 * k, *SPLIT, eps)]
        for dither in (False, True):
            res = simulate_side_by_side(sc, designs, SimulationOptions(trials=500, steps=1000,
                                                                       dither=dither))
            for r in res.runs:
                print(f"  {label:36s} {r.spec.name:9s} {'dithered' if dither else 'paper':8s}"
                      f" floor {r.floor:9.4g}  tail {r.tail_mean:9.4g} +- "
                      f"{r.tail_std_error:.2g}  ratio {r.tail_over_floor:.3f}  "
                      f"({(r.tail_mean - r.floor) / r.tail_std_error:+.1f} SE), "
                      f"saturated {r.saturation_share:.2%}")


if __name__ == "__main__":
    bench_batch()
    bench_side_by_side()
    bench_distance()
