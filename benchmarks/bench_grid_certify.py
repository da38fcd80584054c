"""Certifying a whole grid (bounds/grid_certify.py, the sweep's certify); figures in
benchmarks/README.md.

Modes (``python benchmarks/bench_grid_certify.py MODE``):

``lines``  a sample of lines of rho of the report's default grid (``--lines``: "D,r"
           pairs), each certified three ways in one run: today's per-point certificate
           (``certify_batch``: the loss recomputed and SCIP run at every point), every point
           directly but the least loss shared (``certify_grid(propagate=False)``), and the
           grid machinery (``certify_grid``); DE designs (one batch, seeds 0..) as warm
           starts for all three. Prints certified points per CPU second of this process
           (the solvers run in it; ``time.process_time``, robust to a shared machine's
           load) and the counts; ``--solver``: the solver of the two certify_grid runs.
``sample`` ``--sample N`` lines of the default grid at random (``--seed``), the grid
           machinery alone (``--solver``, ``--time-limit``): CPU time per line, counts,
           and the whole grid extrapolated.
``grid``   the report's main grid (20 x 20 x 5; ``--fast``: the CI grid) swept with
           certification exactly as ``csc report`` does it (``--workers``: a local Dask
           cluster); prints the wall time, the counts by status and source, and the
           distribution of the per-point certificate time.
``solvers`` SCIP, Gurobi and both on the same points (``--points``), one run.
``auto``   lines of rho (``--lines``) by the grid machinery with SCIP alone, with ``auto``
           without Gurobi (the branch and bound where it applies, then SCIP: the package's
           licence-free path), ``auto`` as it was (Gurobi, then SCIP) and ``auto``
           (Gurobi, the branch and bound, SCIP), SCIP on its CPU clock:
           CPU seconds, counts, the gaps of limit-stopped points.
``bnb``    the package's own branch and bound (``solver="bnb"``, bounds/poly_bnb.py) against
           SCIP on the same points (``--points``; default: 12 points of the default grid,
           easy and hard), one run, the same DE warm start and shared least loss for both:
           CPU seconds of each certificate (``time.process_time``), brackets, and whether
           they overlap (``max lower <= min upper``). SCIP runs on its CPU clock here
           (``timing/clocktype = 1``, set on the model by this script only), so that both
           limits are CPU time on a loaded machine.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from csc_analysis.bounds.global_opt import certify_batch, certify_p1
from csc_analysis.bounds.grid_certify import Design, certify_grid
from csc_analysis.model.design import P1Problem
from csc_analysis.optimize import solve_p1_batch
from csc_analysis.report.build import default_grids
from csc_analysis.scenario import table2

GAP, LIMIT = 1e-3, 5.0


def _line(d: float, r: int):
    rhos = default_grids(False).main["control.rho"]
    scs = [table2().with_overrides({"control.rho": x, "network.d_max_s": d,
                                    "sensing.bits": r}) for x in rhos]
    prob = P1Problem.from_scenarios(scs)
    de = solve_p1_batch(prob, settings=scs[0].de, seeds=list(range(len(scs))))
    return prob, de


def lines(spec: list[str], limit: float, solver: str) -> None:
    tot = {"today": [0.0, 0], "shared loss": [0.0, 0], "grid": [0.0, 0]}
    for item in spec:
        d, r = item.split(",")
        prob, de = _line(float(d), int(r))
        des = [Design(x.gain, x.w_u, x.w_d, "DE") if x.feasible else None for x in de]
        warm = [x if x.feasible else None for x in de]
        c0 = time.process_time()
        today = certify_batch(prob, gap=GAP, time_limit_s=limit, warm_starts=warm,
                              cross_check=False)
        c1 = time.process_time()
        direct = certify_grid(prob, gap=GAP, time_limit_s=limit, designs=des, propagate=False,
                              solver=solver)
        c2 = time.process_time()
        grid = certify_grid(prob, gap=GAP, time_limit_s=limit, designs=des, solver=solver)
        c3 = time.process_time()
        ok = lambda sts: sum(s in ("optimal", "infeasible") for s in sts)  # noqa: E731
        rows = (("today", c1 - c0, ok([x.status for x in today]), len(today)),
                ("shared loss", c2 - c1, ok([p.status for p in direct.points]),
                 direct.direct),
                ("grid", c3 - c2, ok([p.status for p in grid.points]), grid.direct))
        for name, sec, n_ok, n_run in rows:
            tot[name][0] += sec
            tot[name][1] += n_ok
            print(f"D={d} r={r} {name:<12} {sec:7.1f} s CPU  certified {n_ok:2d}/"
                  f"{prob.n_instances}  certificates run {n_run:2d}  {n_ok / sec:5.2f} "
                  f"points per CPU second", flush=True)
        print(f"   grid: {grid.stats}", flush=True)
    for name, (sec, n_ok) in tot.items():
        print(f"total {name:<12} {sec:7.1f} s CPU  certified {n_ok}  {n_ok / sec:.2f} points "
              f"per CPU second")
    print(f"load average {os.getloadavg()}")


def sample(n: int, seed: int, limit: float, solver: str) -> None:
    """``n`` lines of the default grid drawn at random (``seed``), certified by the grid
    machinery alone; the CPU time per line, the counts, and the whole grid's certification
    CPU time extrapolated (mean per line x 100 lines)."""
    import numpy as np

    axes = default_grids(False).main
    pairs = [(d, r) for d in axes["network.d_max_s"] for r in axes["sensing.bits"]]
    pick = np.random.default_rng(seed).choice(len(pairs), size=n, replace=False)
    cpu, counts, ran = [], {}, 0
    for k in sorted(pick):
        d, r = pairs[k]
        prob, de = _line(d, r)
        des = [Design(x.gain, x.w_u, x.w_d, "DE") if x.feasible else None for x in de]
        c0 = time.process_time()
        g = certify_grid(prob, gap=GAP, time_limit_s=limit, designs=des, solver=solver)
        cpu.append(time.process_time() - c0)
        ran += g.direct
        for st, v in g.stats["counts"].items():
            counts[st] = counts.get(st, 0) + v
        print(f"D={d:g} r={r}: {cpu[-1]:6.1f} s CPU, certificates {g.direct:2d}, "
              f"{g.stats['counts']}", flush=True)
    m = float(np.mean(cpu))
    print(f"{n} lines, solver {solver}, limit {limit:g}: {sum(cpu):.1f} s CPU, counts {counts}, "
          f"certificates run {ran}; whole grid ~{100 * m:.0f} CPU s (~{50 * m:.0f} s on 2 "
          f"free cores); load {os.getloadavg()}")


def grid(workers: int | None, fast: bool, limit: float, solver: str) -> None:
    from csc_analysis.report.build import main_options
    from csc_analysis.sweep import make_grid, run_sweep
    from csc_analysis.sweep.certified import certify_summary

    axes = default_grids(fast).main
    g = make_grid(axes, table2(), main_options(fast, certify=True)
                  | {"certify_time_limit_s": limit, "certify_solver": solver})
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run = run_sweep(g, Path(tmp) / "main", workers=workers, progress=True)
        wall = time.perf_counter() - t0
    print(f"{g.n_points} points, {run.executor}, gap {GAP:g}, limit {limit:g} s, solver "
          f"{solver}: {wall:.1f} s wall (DE, bounds and certificates); load {load0} -> "
          f"{os.getloadavg()}")
    for k, v in certify_summary(run.dataset).items():
        print(f"  {k}: {v}")


def _point(text: str):
    """``"rho,D,r"`` -> (problem, its least loss, its DE design): the set-up both solvers
    of a comparison share."""
    from csc_analysis.bounds.loss_reduction import reachable_loss
    from csc_analysis.optimize import solve_p1

    rho, d, r = text.split(",")
    sc = table2().with_overrides({"control.rho": float(rho), "network.d_max_s": float(d),
                                  "sensing.bits": int(r)})
    prob = P1Problem.from_scenario(sc)
    return prob, reachable_loss(prob), solve_p1(prob, settings=sc.de, seed=0)


def solvers(points: list[str], limit: float) -> None:

    for p in points:
        prob, loss, de = _point(p)
        for s in ("scip", "gurobi", "both"):
            res = certify_p1(prob, gap=GAP, time_limit_s=limit, cross_check=False, loss=loss,
                             warm_start=de if de.feasible else None, solver=s)
            print(f"({p}) {s:<7} {res.status:<10} {res.seconds:6.2f} s  gap {res.gap:.2e}  "
                  f"[{res.lower:.9g}, {res.upper:.9g}]  nodes {res.nodes}", flush=True)
    print(f"load average {os.getloadavg()}")


def _scip_cpu_clock() -> None:
    """SCIP's limits in CPU seconds from here on (``timing/clocktype = 1`` on every model
    certify_p1 builds; this script only), as the branch and bound's."""
    from csc_analysis.bounds import global_opt as go

    build = go.build_model

    def cpu_clock_model(*args, **kw):
        sm = build(*args, **kw)
        sm.model.setParam("timing/clocktype", 1)
        return sm

    go.build_model = cpu_clock_model


def auto(spec: list[str], limit: float) -> None:
    """Lines of rho certified by the grid machinery with SCIP alone and three ways with
    ``auto`` (module docstring), SCIP on its CPU clock; CPU seconds and counts."""
    from csc_analysis.bounds import grid_certify as gc

    _scip_cpu_clock()
    cube = gc.AUTO_BNB_MAX_CUBE
    has_gurobi = gc.gurobi_available
    tot = {"scip": [0.0, 0], "auto, no Gurobi": [0.0, 0], "auto without bnb": [0.0, 0],
           "auto": [0.0, 0]}
    for item in spec:
        d, r = item.split(",")
        prob, de = _line(float(d), int(r))
        des = [Design(x.gain, x.w_u, x.w_d, "DE") if x.feasible else None for x in de]
        for s in tot:
            gc.AUTO_BNB_MAX_CUBE = -1.0 if s == "auto without bnb" else cube
            gc.gurobi_available = (lambda: False) if "no Gurobi" in s else has_gurobi
            c0 = time.process_time()
            g = certify_grid(prob, gap=GAP, time_limit_s=limit, designs=des,
                             solver=s.split()[0].rstrip(","))
            cpu = time.process_time() - c0
            n_ok = g.stats["counts"]["optimal"] + g.stats["counts"]["infeasible"]
            tot[s][0] += cpu
            tot[s][1] += n_ok
            wide = [f"{p.gap:.1e}" for p in g.points if p.status == "time_limit"]
            print(f"D={d} r={r} {s:<16} {cpu:7.1f} CPU s  certificates {g.direct:2d}  "
                  f"{g.stats['counts']}  limit-stopped gaps {wide}", flush=True)
    for s, (sec, n_ok) in tot.items():
        print(f"total {s:<16} {sec:7.1f} CPU s  settled {n_ok}  {n_ok / sec:.2f} per CPU s")
    print(f"load average {os.getloadavg()}")


BNB_POINTS = ["0.999,0.1,6", "0.995,0.1,4", "0.998871,0.1,4", "0.99887116,0.093684,5",
              "0.99816702,0.08,6", "0.99930481,0.091579,7", "0.9995,0.08,4",
              "0.9999,0.07,8", "0.999114,0.06,6", "0.99816702,0.066316,5",
              "0.99766428,0.062105,4", "0.99930481,0.068421,8"]


def bnb(points: list[str], limit: float) -> None:
    """``solver="bnb"`` against SCIP on the same points (module docstring)."""
    import numpy as np

    from csc_analysis.bounds.poly_bnb import gain_problem

    _scip_cpu_clock()
    tot = {"bnb": 0.0, "scip": 0.0}
    for p in points:
        prob, loss, de = _point(p)
        cube = gain_problem(prob, loss.eps_lower).box
        out = {}
        for s in ("bnb", "scip"):
            c0 = time.process_time()
            res = certify_p1(prob, gap=GAP, time_limit_s=limit, cross_check=False, loss=loss,
                             warm_start=de if de.feasible else None, solver=s)
            cpu = time.process_time() - c0
            tot[s] += cpu
            out[s] = res
            print(f"({p}) cube {cube:6.3f} {s:<5} {res.status:<10} {cpu:6.2f} CPU s  gap "
                  f"{res.gap:.2e}  [{res.lower:.10g}, {res.upper:.10g}]  nodes {res.nodes}",
                  flush=True)
        a, b = out["bnb"], out["scip"]
        overlap = bool(max(a.lower, b.lower) <= min(a.upper, b.upper) * (1 + 1e-9)
                       or (np.isinf(a.lower) and np.isinf(b.lower)))
        print(f"   brackets overlap: {overlap}", flush=True)
    print(f"total CPU s: bnb {tot['bnb']:.1f}, scip {tot['scip']:.1f}; load "
          f"{os.getloadavg()}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("mode", choices=("lines", "sample", "grid", "solvers", "bnb", "auto"))
    p.add_argument("--sample", type=int, default=10, help="sample: how many lines")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lines", nargs="*", default=["0.1,4", "0.1,6", "0.08,6", "0.06,8"])
    p.add_argument("--points", nargs="*", default=None)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--time-limit", type=float, default=LIMIT)
    p.add_argument("--solver", default="scip")
    p.add_argument("--fast", action="store_true")
    a = p.parse_args()
    print(f"load average {os.getloadavg()}")
    if a.mode == "lines":
        lines(a.lines, a.time_limit, a.solver)
    elif a.mode == "sample":
        sample(a.sample, a.seed, a.time_limit, a.solver)
    elif a.mode == "grid":
        grid(a.workers, a.fast, a.time_limit, a.solver)
    elif a.mode == "auto":
        auto(a.lines, a.time_limit)
    elif a.mode == "bnb":
        bnb(a.points or BNB_POINTS, a.time_limit)
    else:
        solvers(a.points or ["0.998871,0.1,4", "0.999,0.1,6", "0.9995,0.08,4",
                             "0.9999,0.07,8", "0.999114,0.06,6", "0.995,0.1,4"], a.time_limit)


if __name__ == "__main__":
    main()
