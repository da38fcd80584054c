"""``csc fleet``: certified allocation of one band W_0 across a fleet of closed loops."""

from __future__ import annotations

import argparse

import numpy as np

from ...errors import ScenarioError
from ..common import add_dask_arguments, print_json, print_table

NAME = "fleet"
HELP = ("split one band W_0 across N loops at least total cost (loss-aware LQ or P1's J), "
        "with a certified bracket; --random N --seed S draws a fleet in a cell")


def add_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--fleet", metavar="FILE.toml", default=None, help="fleet file "
                     "([fleet] + [[loop]] tables; see csc_analysis.fleet.scenario)")
    src.add_argument("--random", type=int, default=None, metavar="N",
                     help="a random fleet of N Table II loops in a 200 m cell")
    p.add_argument("--seed", type=int, default=0, help="seed of --random (default 0)")
    p.add_argument("--cost", default="loss_aware", help="loss_aware (default: the loss-aware "
                   "LQ gain's expected cost, certified) or p1 (P1's J at the DE design)")
    p.add_argument("--variant", default="exact", help="Theorem 1's capacity: exact (default; "
                   "the fleet's far loops sit where the closed form is off) or derived (the "
                   "paper's closed form); either way each loop's closed-form error is shown")
    add_dask_arguments(p, "the per-loop work")
    p.add_argument("--no-baselines", action="store_true", help="skip the baselines")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def _num(x):
    return float(x) if np.isfinite(x) else None


def result_json(res) -> dict:
    """The JSON of ``csc fleet --json`` (README: keys and units)."""
    a = res.allocation
    cap = res.capacity_error
    alloc = [{"w_u": _num(res.w_u[i]), "w_d": _num(res.w_d[i]), "loss": _num(res.loss[i]),
              "cost": _num(res.cost[i]), "stable": bool(res.stable[i]),
              "capacity_error": None if cap is None else _num(cap[i])}
             for i in range(res.fleet.n_loops)]
    br = res.marginal_price_bracket
    return {
        "loops": res.fleet.n_loops, "status": res.status,
        "total_cost": _num(res.total_cost),
        "lower_bound": None if a is None else _num(a.lower),
        "gap": None if a is None else _num(a.gap),
        "marginal_price": None if res.marginal_price is None else _num(res.marginal_price),
        "marginal_price_bracket": None if br is None else [_num(br[0]), _num(br[1])],
        "dual_price": None if a is None else _num(a.dual_price),
        "variant": res.variant, "warnings": list(res.warnings),
        "allocation": alloc,
        "baselines": {k: {"total_cost": v["total_cost"], "unstable": v["unstable"]}
                      for k, v in res.baselines.items()},
        "seconds": res.seconds,
        "shortfall_hz": res.shortfall_hz, "unserved": list(res.unserved),
        "method": None if a is None else a.method, "cost_kind": res.cost_kind,
        "checks": {"convex_loops": int(np.sum(res.convex)),
                   "monotone_loops": None if res.curves.monotone is None
                   else int(np.sum(res.curves.monotone))},
        "executor": res.executor,
    }


def run(args: argparse.Namespace) -> int:
    from ...fleet import load_fleet, random_fleet, solve_fleet

    if args.random is not None:
        from ...fleet.scenario import MAX_LOOPS

        if not 1 <= args.random <= MAX_LOOPS:  # before anything is allocated
            raise ScenarioError(f"--random: the number of loops N must be an integer in "
                                f"[1, {MAX_LOOPS:,}], got {args.random:,}")
        if isinstance(args.seed, bool) or args.seed < 0:
            raise ScenarioError(f"--seed must be an integer >= 0, got {args.seed}")
        fleet = random_fleet(args.random, args.seed)
    else:
        fleet = load_fleet(args.fleet)
    from ...fleet import SolveOptions

    opts = SolveOptions(variant=args.variant)    # checks the name (exit 2 on a bad one)
    res = solve_fleet(fleet, cost=args.cost, options=opts, workers=args.workers,
                      scheduler=args.scheduler, baselines=not args.no_baselines)
    out = result_json(res)
    if args.json:
        print_json(out)
        return 0
    rows = [(k, v, u) for k, v, u in (
        ("loops", out["loops"], ""), ("status", out["status"], ""),
        ("total_cost", out["total_cost"], ""), ("lower_bound", out["lower_bound"], ""),
        ("gap", out["gap"], ""), ("marginal_price", out["marginal_price"], "cost/Hz"),
        ("dual_price", out["dual_price"], "cost/Hz"), ("variant", out["variant"], ""),
        ("shortfall_hz", out["shortfall_hz"], "Hz"), ("seconds", out["seconds"], "s"),
        ("executor", out["executor"], ""))]
    print_table(rows, title=f"csc fleet ({fleet.name}, W_0 = {fleet.total_bandwidth_hz:g} Hz)")
    if res.unserved:
        shown = ", ".join(res.unserved[:20]) + (" ..." if len(res.unserved) > 20 else "")
        print(f"  cannot be served: {shown}")
    for k, v in out["baselines"].items():
        print(f"  baseline {k}: total cost {v['total_cost']}, unstable loops {v['unstable']}")
    for w in res.warnings:
        print(f"  warning: {w}")
    return 0
