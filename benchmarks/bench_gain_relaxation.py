"""Benchmarks of the branched McCormick bound (bounds/gain_branch.py, gain_relaxation.py);
figures in benchmarks/README.md.

Modes (``python benchmarks/bench_gain_relaxation.py MODE``; run with ``nice -n 10``):

``table2``  Table II: the bound's gap against the DE design (target <= 10 %), nodes, time;
            the convex bound of bounds.lower_bound and the DE design's own time beside it.
``grid``    the report's default main grid (csc_analysis.report.build.default_grids: 20 rho
            x 20 D_c,max x 5 r = 2,000 points; ``--fast``: the CI grid, 3 x 3 x 3): DE per
            chunk of 32 points (as the sweep runs it), then
            :func:`~csc_analysis.bounds.gain_branch.gain_relaxation_batch` with the DE
            costs as upper bounds: the distribution of the gaps, nodes and per-point times,
            the points above the target, and the convex bound's gaps for comparison.
            ``--max-nodes`` and ``--target`` set the branch and bound; ``--obbt`` switches
            the root bound tightening of the gain box on.
``hard``    the points where the bound itself is loosest (rho just above Theorem 4's floor),
            with SCIP's verified design cost (``certify_p1``) as upper bound: gap to it for
            64 and 256 boxes, bound tightening on and off.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from csc_analysis.bounds.bandwidth import least_loss_split
from csc_analysis.bounds.gain_branch import (
    INFEASIBLE,
    gain_relaxation_batch,
    gain_relaxation_bound,
)
from csc_analysis.bounds.global_opt import certify_p1
from csc_analysis.bounds.lower_bound import p1_lower_bound, relaxation_program
from csc_analysis.model.design import P1Problem
from csc_analysis.optimize import solve_p1
from csc_analysis.optimize.p1 import solve_p1_batch
from csc_analysis.report.build import default_grids
from csc_analysis.scenario import table2 as table2_scenario
from csc_analysis.sweep.grid import make_grid


def table2(args) -> None:
    sc = table2_scenario()
    prob = P1Problem.from_scenario(sc)
    solve_p1(prob, settings=sc.de, seed=0)  # compile the DE engine first
    t0 = time.perf_counter()
    de = solve_p1(prob, settings=sc.de, seed=0)
    t_de = time.perf_counter() - t0
    gain_relaxation_bound(prob, upper=de.cost, max_nodes=1)  # compile the relaxation
    for obbt in (True, False):
        res = gain_relaxation_bound(prob, upper=de.cost, target_gap=args.target,
                                    max_nodes=args.max_nodes, obbt=obbt)
        loss_s = res.seconds
        again = gain_relaxation_bound(prob, upper=de.cost, target_gap=args.target,
                                      max_nodes=args.max_nodes, obbt=obbt, loss=res.loss)
        print(f"Table II, obbt={obbt!s:<5}: bound {res.value:.7g}  gap {res.gap:6.2%}  "
              f"root {res.root_value:.7g} ({(de.cost - res.root_value) / de.cost:6.2%})  "
              f"{res.nodes} nodes, {res.solves} solves  {loss_s * 1e3:7.1f} ms with the "
              f"least-loss bracket, {again.seconds * 1e3:6.1f} ms without", flush=True)
    t0 = time.perf_counter()
    lb = p1_lower_bound(prob, split=least_loss_split(prob))
    t_lb = time.perf_counter() - t0
    print(f"convex bound (bounds.lower_bound): {lb.value:.7g}  gap "
          f"{(de.cost - lb.value) / de.cost:6.2%}  {t_lb * 1e3:.1f} ms")
    print(f"DE design (one instance, compiled engine): J = {de.cost:.8g}  {t_de * 1e3:.1f} ms")


def grid(args) -> None:
    sc = table2_scenario()
    axes = default_grids(args.fast).main
    g = make_grid(axes, sc, {"name": "bench-gain-relaxation", "chunk_size": 32})
    chunks = g.chunks()
    print(f"grid {g.shape} = {g.n_points} points, {len(chunks)} chunks", flush=True)
    solve_p1(P1Problem.from_scenario(sc), settings=sc.de, seed=0)  # compile
    t_de = t_lb = t_cv = 0.0
    rows = []
    program = None
    for idx in chunks:
        scs = [g.scenario(int(i)) for i in idx]
        prob = P1Problem.from_scenarios(scs)
        t0 = time.perf_counter()
        des = solve_p1_batch(prob, settings=scs[0].de, seeds=g.point_seeds(idx, 0))
        t_de += time.perf_counter() - t0
        cost = np.array([d.cost if d.feasible else np.nan for d in des])
        t0 = time.perf_counter()
        out = gain_relaxation_batch(prob, cost, target_gap=args.target,
                                    max_nodes=args.max_nodes, obbt=args.obbt)
        t_lb += time.perf_counter() - t0
        for i, res in enumerate(out):
            conv = np.nan
            if args.convex and np.isfinite(cost[i]):
                p = prob.instance(i)
                t0 = time.perf_counter()
                program = program or relaxation_program(p)
                conv = float(p1_lower_bound(p, split=least_loss_split(p),
                                            program=program).value)
                t_cv += time.perf_counter() - t0
            rows.append((g.overrides(int(idx[i])), cost[i], res, conv))
        print(f"  {len(rows)} points, DE {t_de:.1f} s, bound {t_lb:.1f} s", flush=True)
    feas = [r for r in rows if np.isfinite(r[1])]
    gaps = np.array([r[2].gap for r in feas])
    nodes = np.array([r[2].nodes for r in feas])
    secs = np.array([r[2].seconds for r in rows])
    n_inf = sum(r[2].status == INFEASIBLE for r in rows)
    print(f"points: {len(rows)}; DE feasible: {len(feas)}; bound says infeasible: {n_inf}")
    why: dict[str, int] = {}
    for r in rows:
        if r[2].status == INFEASIBLE:
            k = r[2].reason.split("(")[0].split(":")[0].strip()
            why[k] = why.get(k, 0) + 1
    for k, v in why.items():
        print(f"  infeasible because {k}: {v}")
    print(f"gap vs DE over the DE-feasible points: max {np.nanmax(gaps):.2%}, median "
          f"{np.nanmedian(gaps):.2%}, 90th percentile {np.nanpercentile(gaps, 90):.2%}; "
          f"above {args.target:.0%}: {int(np.sum(gaps > args.target))}; not finite: "
          f"{int(np.sum(~np.isfinite(gaps)))}")
    print(f"nodes: median {np.median(nodes):.0f}, mean {nodes.mean():.1f}, max {nodes.max()}; "
          f"root only: {int(np.sum(nodes == 1))}")
    print(f"time per point (bound, least-loss bracket included): median "
          f"{np.median(secs) * 1e3:.1f} ms, mean {secs.mean() * 1e3:.1f} ms, max "
          f"{secs.max() * 1e3:.0f} ms; total {t_lb:.1f} s for {len(rows)} points "
          f"({t_lb / len(rows) * 1e3:.1f} ms/point); DE {t_de / len(rows) * 1e3:.1f} ms/point")
    if args.convex:
        cg = np.array([(r[1] - r[3]) / r[1] for r in feas])
        print(f"convex bound's gap: max {np.nanmax(cg):.2%}, median {np.nanmedian(cg):.2%} "
              f"({t_cv / max(len(feas), 1) * 1e3:.1f} ms/point)")
    unk = [r for r in feas if not np.isfinite(r[2].gap)]
    print(f"no bound (root relaxation unsolved): {len(unk)}; boxes left unsolved in all: "
          f"{sum(r[2].unsolved for r in rows)} of {sum(r[2].solves for r in rows)} solves")
    for over, _, res, _ in unk[:4]:
        print(f"  unsolved: {over}  {res.status}  {res.reason}")
    worst = sorted(feas, key=lambda r: -np.nan_to_num(r[2].gap, nan=-1.0))[:args.worst]
    print(f"the {len(worst)} largest gaps, with SCIP's verified bracket (certify_p1, gap "
          f"1e-3, 20 s) to tell DE's own distance to the optimum from the bound's looseness:")
    for over, cost, res, _ in worst:
        prob = P1Problem.from_scenario(sc.with_overrides(over))
        cert = certify_p1(prob, gap=1e-3, time_limit_s=20, cross_check=False)
        vs_opt = (cert.upper - res.value) / cert.upper
        print(f"  {over}  gap {res.gap:6.2%} (root {(cost - res.root_value) / cost:6.2%}, "
              f"{res.nodes} nodes, {res.seconds * 1e3:.0f} ms, {res.status}); J_DE "
              f"{cost:.7g}, SCIP [{cert.lower:.7g}, {cert.upper:.7g}] ({cert.status}): DE "
              f"{(cost - cert.upper) / cert.upper:+.2%} above the optimum, bound "
              f"{vs_opt:6.2%} below the verified design", flush=True)


HARD = ({"control.rho": 0.99816702, "network.d_max_s": 0.097895, "sensing.bits": 6},
        {"control.rho": 0.99702365, "network.d_max_s": 0.093684, "sensing.bits": 5})


def hard(args) -> None:
    for over in HARD:
        prob = P1Problem.from_scenario(table2_scenario().with_overrides(over))
        cert = certify_p1(prob, gap=1e-3, time_limit_s=30, cross_check=False)
        print(f"{over}: SCIP [{cert.lower:.7g}, {cert.upper:.7g}] ({cert.status})", flush=True)
        for nodes in (64, 256):
            for obbt in (True, False):
                res = gain_relaxation_bound(prob, upper=cert.upper, max_nodes=nodes,
                                            obbt=obbt, target_gap=args.target)
                print(f"  max_nodes {nodes:4d} obbt {obbt!s:<5}: gap to the verified design "
                      f"{res.gap:6.2%} ({res.status}), {res.nodes} boxes, {res.solves} "
                      f"solves, {res.seconds:.2f} s", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("table2", "grid", "hard"))
    ap.add_argument("--fast", action="store_true")
    ap.add_argument("--target", type=float, default=0.1)
    ap.add_argument("--max-nodes", type=int, default=256)
    ap.add_argument("--obbt", action="store_true")
    ap.add_argument("--convex", action="store_true", help="also the convex bound's gaps")
    ap.add_argument("--worst", type=int, default=8, help="certify the N largest gaps")
    args = ap.parse_args()
    {"table2": table2, "grid": grid, "hard": hard}[args.mode](args)


if __name__ == "__main__":
    main()
