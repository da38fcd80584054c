"""The design problem with both conditions (P1c and the exact mean-square rate) certified by
the package's branch and bound (``solver="bnb"``, boxes discarded by
``bounds.ms_discard``) and by SCIP (the adjoint Lyapunov block), on the same points, with
DE's design as the warm start of each; CPU seconds of this process.

    PYTHONPATH=. python benchmarks/bench_both_bnb.py [--gap 1e-3] [--time-limit 60]
"""

from __future__ import annotations

import argparse
import time

from csc_analysis.bounds.global_opt import certify_p1
from csc_analysis.model.design import P1Problem
from csc_analysis.optimize import solve_p1
from csc_analysis.scenario import table2

POINTS = [(0.999, 0.1, 6), (0.995, 0.1, 4), (0.9995, 0.08, 5), (0.9999, 0.07, 8)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gap", type=float, default=1e-3)
    ap.add_argument("--time-limit", type=float, default=60.0)
    args = ap.parse_args()
    for rho, d, r in POINTS:
        sc = table2(**{"control.rho": rho, "network.d_max_s": d, "sensing.bits": r,
                       "control.stability": "both"})
        prob = P1Problem.from_scenario(sc)
        de = solve_p1(prob, settings=sc.de, seed=1)
        for solver in ("bnb", "scip"):
            t = time.process_time()
            res = certify_p1(prob, gap=args.gap, time_limit_s=args.time_limit,
                             warm_start=de, solver=solver)
            print(f"({rho}, {d}, {r}) {solver:4s} {res.status:10s} [{res.lower:.2f}, "
                  f"{res.upper:.2f}] gap {res.gap:.2e} nodes {res.nodes} "
                  f"cpu {time.process_time() - t:.1f} s", flush=True)


if __name__ == "__main__":
    main()
