"""Benchmark of Algorithm 1 for P1: as printed, improved, and scipy's DE at the same settings.

Usage::

    /work/venv/bin/python benchmarks/bench_de.py            # everything (a few minutes)
    /work/venv/bin/python benchmarks/bench_de.py --part single --seeds 20
    /work/venv/bin/python benchmarks/bench_de.py --part scenarios
    /work/venv/bin/python benchmarks/bench_de.py --part batch

Parts:

``single``     one P1 solve at Table II (N_p = 15, N_m = 1000, tol = 0.01, n = 5,
               rho = 0.999, D_c,max = 0.1 s, r = 6) for each optimizer over the seeds:
               median solve time, median cost, share of seeds feasible; then the same with
               every stop rule disabled (all N_m = 1000 generations: the per-generation
               speed at an identical budget).
``scenarios``  improved against paper at equal evaluations on Table II and two more
               scenarios (rho = 0.9985; W_0 = 0.3 MHz): the printed algorithm with its own
               stop rule, and with the stop rule off and the improved run's evaluation count
               as its budget.
``batch``      1,000 P1 instances (40 rho x 25 D_c,max) in one call, the paper's budget.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np

from csc_analysis.model.convergence import gain_independent_rate_floor
from csc_analysis.model.design import P1Problem
from csc_analysis.optimize import IMPROVED, compiled, solve_p1, solve_p1_batch
from csc_analysis.optimize.baseline import solve_scipy
from csc_analysis.optimize.p1 import _results
from csc_analysis.scenario import DESettings, table2


def _summary(name, results, walls=None):
    t = np.median(walls if walls is not None else [r.seconds for r in results])
    feas = np.mean([r.feasible for r in results])
    costs = [r.cost for r in results if r.feasible]
    cost = np.median(costs) if costs else float("nan")
    gens = np.median([r.generations for r in results])
    evals = np.median([r.evaluations for r in results])
    print(f"  {name:<44} time {t * 1e3:9.2f} ms  cost {cost:14.8g}  feasible {feas:5.0%}  "
          f"generations {gens:6.0f}  evaluations {evals:7.0f}", flush=True)
    return t, cost, feas


def _timed(fn, seeds):
    """Results and wall times of ``fn(seed)`` (the whole call: the search, the polish and the
    re-evaluation of the output with the NumPy model)."""
    res, walls = [], []
    for s in seeds:
        t0 = time.perf_counter()
        res.append(fn(s))
        walls.append(time.perf_counter() - t0)
    return res, walls


def _scipy(prob, settings, vectorized, use_kernel):
    """scipy's DE on P1; ``use_kernel`` selects the compiled scorer, else the NumPy model."""
    data = compiled.pack(prob) if use_kernel else None

    def run(seed):
        t0 = time.perf_counter()
        z, meta = solve_scipy(prob, settings, [seed], None, vectorized=vectorized, data=data)
        return _results(prob, z, meta, [seed], time.perf_counter() - t0, "scipy", None,
                        "compiled" if use_kernel else "numpy")[0]

    return run


def part_single(n_seeds: int) -> None:
    prob = P1Problem.from_scenario(table2())
    seeds = list(range(n_seeds))
    base = DESettings()
    nostop = replace(base, patience=10**9, tol=1e-300)
    for opt in ("paper", "improved", "scipy"):  # compile (Numba) before timing
        solve_p1(prob, optimizer=opt, settings=replace(base, max_generations=3))
    for label, st in (("Table II settings (own stop rules)", base),
                      ("all 1000 generations (stop rules off)", nostop)):
        print(f"single solve at Table II, {n_seeds} seeds, {label}; wall time of the call")
        rows = {}
        for opt in ("paper", "improved"):
            for engine in ("compiled", "numpy"):
                seeds_here = seeds if engine == "compiled" or st is base else seeds[:5]
                res, walls = _timed(lambda s, o=opt, e=engine, st=st: solve_p1(
                    prob, optimizer=o, settings=st, seed=s, engine=e), seeds_here)
                rows[opt, engine] = _summary(f"{opt} ({engine} engine, {len(res)} seeds)",
                                             res, walls)
        for vectorized, use_kernel, name in (
                (False, False, "scipy default use, NumPy model"),
                (False, True, "scipy default use, compiled scorer"),
                (True, True, "scipy vectorized, compiled scorer (optimizer 'scipy')"),
                (True, False, "scipy vectorized, NumPy model")):
            n_here = n_seeds
            if st is nostop:  # 1000 generations: ~40 s a run for scipy + NumPy, one call
                n_here = 3 if not (vectorized or use_kernel) else min(n_seeds, 10)  # per point
            res, walls = _timed(_scipy(prob, st, vectorized, use_kernel), seeds[:n_here])
            rows[name] = _summary(f"{name} ({len(res)} seeds)", res, walls)
        for name in [k for k in rows if isinstance(k, str)]:
            for opt in ("paper", "improved"):
                print(f"    {name} / {opt} (compiled): "
                      f"{rows[name][0] / rows[opt, 'compiled'][0]:.1f}x")


def _scenarios():
    return {"table2": table2(), "rho=0.9985": table2(control__rho=0.9985),
            "W0=0.3MHz": table2(network__total_bandwidth_hz=0.3e6)}


def part_scenarios(n_seeds: int) -> None:
    print(f"improved vs paper at equal evaluations, {n_seeds} seeds")
    for name, sc in _scenarios().items():
        prob = P1Problem.from_scenario(sc)
        imp = [solve_p1(prob, optimizer="improved", seed=s) for s in range(n_seeds)]
        pap = [solve_p1(prob, optimizer="paper", seed=s) for s in range(n_seeds)]
        # the printed algorithm, stop rule off, given the improved run's evaluation count
        pap_eq = []
        for s, r in enumerate(imp):
            gens = max(1, math.ceil(r.evaluations / 15) - 1)
            st = replace(DESettings(), max_generations=gens, patience=10**9)
            pap_eq.append(solve_p1(prob, optimizer="paper", settings=st, seed=s))
        sci = [solve_p1(prob, optimizer="scipy", seed=s) for s in range(n_seeds)]
        print(f" scenario {name}")
        _summary("improved", imp)
        _summary("paper (printed stop)", pap)
        _summary("paper (same evaluations)", pap_eq)
        _summary("scipy (own stop)", sci)


def part_batch() -> None:
    base = table2()
    rhos = np.linspace(0.995, 0.9999, 40)
    dms = np.linspace(0.06, 0.12, 25)
    scs = [base.with_overrides({"control.rho": float(r), "network.d_max_s": float(d)})
           for r in rhos for d in dms]
    prob = P1Problem.from_scenarios(scs)
    # certificate of infeasibility: Theorem 4's gain-independent floor at eps = 0 (the floor
    # is non-decreasing in eps) above rho means no (K, W_u, W_d) satisfies P1c
    floor = gain_independent_rate_floor(prob.estimate, 0.0, prob.a_tilde, prob.b_tilde,
                                        prob.p_lyapunov)
    certified = floor > prob.rho
    print(f"{certified.sum()} of {prob.n_instances} instances certified infeasible "
          "(gain-independent floor of Theorem 4 > rho)")
    print(f"batch of {prob.n_instances} instances (rho in [0.995, 0.9999] x D_c,max in "
          "[0.06, 0.12] s), Table II settings")
    for opt in ("paper", "improved"):  # compile (Numba) before timing
        solve_p1_batch(prob.take([0, 1]), optimizer=opt, seeds=0)
    for label, opt, options, engine in (
            ("paper", "paper", None, "compiled"),
            ("improved, no polish", "improved", replace(IMPROVED, polish=False), "compiled"),
            ("improved", "improved", None, "compiled"),
            ("paper, numpy engine", "paper", None, "numpy"),
            ("improved, no polish, numpy", "improved", replace(IMPROVED, polish=False),
             "numpy"),
            ("improved, numpy engine", "improved", None, "numpy")):
        t0 = time.perf_counter()
        res = solve_p1_batch(prob, optimizer=opt, seeds=0, options=options, engine=engine)
        wall = time.perf_counter() - t0
        g = np.array([r.generations for r in res])
        f = np.array([r.feasible for r in res])
        print(f"  {label:<28} wall {wall:7.2f} s  feasible {f.mean():6.1%}  unresolved "
              f"{int((~f & ~certified).sum())}  generations median {np.median(g):.0f} max "
              f"{g.max()}  evaluations {sum(r.evaluations for r in res)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("single", "scenarios", "batch", "all"), default="all")
    ap.add_argument("--seeds", type=int, default=20)
    args = ap.parse_args()
    if args.part in ("single", "all"):
        part_single(args.seeds)
    if args.part in ("scenarios", "all"):
        part_scenarios(args.seeds)
    if args.part in ("batch", "all"):
        part_batch()


if __name__ == "__main__":
    main()
