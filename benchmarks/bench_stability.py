"""Benchmark of the stability conditions of the design problem (issue "Designs that converge").

Usage::

    python benchmarks/bench_stability.py                 # both parts (about a minute)
    python benchmarks/bench_stability.py --part de --seeds 20
    python benchmarks/bench_stability.py --part certify

Parts:

``de``       one solve of each design problem (``theorem4``, ``mean_square``, ``both``) at
             Table II with Algorithm 1 (improved, compiled engine), over the seeds: the
             median wall time of the whole call (search, polish and the final
             re-evaluation), its cost and exact mean-square rate, and the ratio of each
             variant's time to P1's measured in the same run (the target: ``mean_square``
             within 3x).
``certify``  ``certify_p1`` of each variant at Table II (gap 1e-4, DE warm start, one
             thread) and at the Theorem 4 binding point (rho = 0.995, D_c,max = 0.1 s,
             r = 4): status, bracket, gap, seconds (the target: ``mean_square`` at Table II
             under 5 s on one core).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from csc_analysis.bounds.global_opt import certify_p1
from csc_analysis.model.design import P1Problem
from csc_analysis.model.stability import STABILITY_CONDITIONS, mean_square_rates
from csc_analysis.optimize import compiled, solve_p1
from csc_analysis.scenario import table2

POINTS = {"Table II": {}, "binding (0.995, 0.1, 4)": {"control.rho": 0.995, "sensing.bits": 4}}


def _problem(over, stability):
    sc = table2().with_overrides({**over, "control.stability": stability})
    return P1Problem.from_scenario(sc), sc


def part_de(seeds: int) -> None:
    print(f"DE (improved, compiled) at Table II, {seeds} seeds: median wall time per solve")
    base = None
    for st in STABILITY_CONDITIONS:
        prob, sc = _problem({}, st)
        compiled.warm_up(compiled.pack(prob), sc.de)
        solve_p1(prob, seed=0, settings=sc.de)  # compile and cache outside the timing
        walls, res = [], []
        for s in range(seeds):
            t0 = time.perf_counter()
            res.append(solve_p1(prob, seed=s, settings=sc.de))
            walls.append(time.perf_counter() - t0)
        t = float(np.median(walls))
        base = t if st == "theorem4" else base
        ok = [r for r in res if r.feasible]
        rate = np.median([mean_square_rates(prob.a_tilde, prob.b_tilde, r.gain,
                                            r.packet_loss) for r in ok])
        print(f"  {st:<12} {t * 1e3:8.2f} ms  ({t / base:4.2f} x P1)  cost "
              f"{np.median([r.cost for r in ok]):12.7g}  rate {rate:.4f}  feasible "
              f"{len(ok)}/{seeds}  generations {np.median([r.generations for r in res]):.0f}",
              flush=True)


def part_certify() -> None:
    print("certify_p1, gap 1e-4, DE warm start, one thread")
    for name, over in POINTS.items():
        for st in STABILITY_CONDITIONS:
            prob, sc = _problem(over, st)
            de = solve_p1(prob, seed=0, settings=sc.de)
            t0 = time.perf_counter()
            r = certify_p1(prob, gap=1e-4, time_limit_s=30.0,
                           warm_start=de if de.feasible else None)
            t = time.perf_counter() - t0
            print(f"  {name:<24} {st:<12} {r.status:<10} [{r.lower:.8g}, {r.upper:.8g}] "
                  f"gap {r.gap:.2e}  rate {r.mean_square_rate:.4f}  {t:6.2f} s  "
                  f"{r.nodes} nodes", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("de", "certify", "all"), default="all")
    ap.add_argument("--seeds", type=int, default=20)
    args = ap.parse_args()
    if args.part in ("de", "all"):
        part_de(args.seeds)
    if args.part in ("certify", "all"):
        part_certify()


if __name__ == "__main__":
    main()
