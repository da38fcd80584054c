"""Benchmarks of the global solver for P1 (bounds/global_opt.py); figures in benchmarks/README.md.

Modes (``python benchmarks/bench_certify.py MODE``; SCIP runs single-threaded, pin the
process to one core with ``taskset -c 0``):

``targets``   Table II to gap 1e-4 (target <= 30 s on one core) and (rho, D_c,max, r) =
              (0.995, 0.1, 4), where Theorem 4 binds, to 1e-3 (target <= 10 min) and 1e-4.
``tricks``    what each formulation trick buys at Table II and at (0.995, 0.1, 4): the
              Theorem 4 ball on K, interval bounds on the states, the m = 1 trace link,
              P1c scaled by its room, the DE warm start (each switched off alone; time limit 60 s).
``grid``      every point of the report's default main grid (rho x D_c,max x r =
              5 x 9 x 5; ``--fast``: the CI grid, 3 x 3 x 3) with a per-point time limit
              (``--time-limit``, default 20 s): statuses, gaps, total time.

The DE warm start (Table II settings, seed 0) is timed separately and not included in the
certify times; the bandwidth preprocessing (~0.3 s) and the verification are.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from csc_analysis.bounds.global_model import Formulation
from csc_analysis.bounds.global_opt import INFEASIBLE, certify_p1
from csc_analysis.model.design import P1Problem
from csc_analysis.optimize import solve_p1
from csc_analysis.scenario import table2

BIND = {"control.rho": 0.995, "network.d_max_s": 0.1, "sensing.bits": 4}


def _setup(over):
    sc = table2().with_overrides(over) if over else table2()
    prob = P1Problem.from_scenario(sc)
    t0 = time.perf_counter()
    de = solve_p1(prob, settings=sc.de, seed=0)
    return prob, de, time.perf_counter() - t0


def _line(name, res, de=None, extra=""):
    de_gap = ((de.cost - res.lower) / de.cost if de is not None and de.feasible
              and np.isfinite(res.lower) else float("nan"))
    print(f"{name:<44} {res.status:<10} gap {res.gap:9.2e}  DE gap {de_gap:9.2e}  "
          f"{res.seconds:7.2f} s  {res.nodes:7d} nodes {extra}", flush=True)


def targets() -> None:
    prob, de, t_de = _setup({})
    print(f"DE warm start at Table II: {t_de:.2f} s (J = {de.cost:.8g})")
    for warm in (de, None):
        res = certify_p1(prob, gap=1e-4, time_limit_s=600, warm_start=warm, cross_check=False)
        _line(f"Table II, gap 1e-4, warm start {'DE' if warm else 'none'}", res, de)
    prob, de, t_de = _setup(BIND)
    print(f"DE warm start at (0.995, 0.1, 4): {t_de:.2f} s (J = {de.cost:.8g})")
    for g in (1e-3, 1e-4):
        res = certify_p1(prob, gap=g, time_limit_s=600, warm_start=de, cross_check=False)
        _line(f"(0.995, 0.1, 4), gap {g:g}, warm start DE", res, de)


def tricks() -> None:
    variants = {"all tricks": (Formulation(), True),
                "no Theorem 4 ball on K": (Formulation(theorem4_gain_bounds=False), True),
                "no state interval bounds": (Formulation(state_bounds=False), True),
                "no trace link (t_2 bilinear)": (Formulation(link_traces=False), True),
                "P1c not scaled by its room": (Formulation(scale_theorem4=False), True),
                "no DE warm start": (Formulation(), False)}
    for label, over in (("Table II", {}), ("(0.995, 0.1, 4)", BIND)):
        prob, de, _ = _setup(over)
        for name, (form, warm) in variants.items():
            res = certify_p1(prob, gap=1e-4, time_limit_s=60, warm_start=de if warm else None,
                             cross_check=False, formulation=form)
            _line(f"{label}: {name}", res, de)


def grid(time_limit_s: float, fast: bool) -> None:
    from csc_analysis.report.build import default_grids

    axes = default_grids(fast=fast).main
    pts = [(r, d, b) for r in axes["control.rho"] for d in axes["network.d_max_s"]
           for b in axes["sensing.bits"]]
    counts: dict[str, int] = {}
    gaps, t_all = [], time.perf_counter()
    for r, d, b in pts:
        over = {"control.rho": r, "network.d_max_s": d, "sensing.bits": b}
        prob, de, _ = _setup(over)
        res = certify_p1(prob, gap=1e-4, time_limit_s=time_limit_s,
                         warm_start=de if de.feasible else None, cross_check=False)
        counts[res.status] = counts.get(res.status, 0) + 1
        if res.status != INFEASIBLE:
            gaps.append(res.gap)
        _line(f"rho={r:g} D={d:g} r={b}", res, de)
    total = time.perf_counter() - t_all
    print(f"{len(pts)} points in {total:.0f} s (DE included): {counts}; "
          f"largest gap of the feasible points {max(gaps) if gaps else float('nan'):.2e}; "
          f"load average {os.getloadavg()[0]:.1f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mode", choices=("targets", "tricks", "grid"))
    p.add_argument("--time-limit", type=float, default=20.0)
    p.add_argument("--fast", action="store_true", help="grid: the report's fast (CI) grid")
    args = p.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f}")
    {"targets": targets, "tricks": tricks,
     "grid": lambda: grid(args.time_limit, args.fast)}[args.mode]()


if __name__ == "__main__":
    main()
