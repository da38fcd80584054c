"""``csc certify``: bracket P1's global optimum (SCIP) and certify the DE design's gap."""

from __future__ import annotations

import argparse

import numpy as np

from ...model.design import P1Problem
from ...optimize import solve_p1
from ..common import (
    add_operating_point_arguments,
    add_scenario_arguments,
    add_variant_argument,
    check_seed,
    operating_point_scenario,
    print_json,
    print_table,
    resolve_variant,
    variant_fields,
    variant_from_args,
)

NAME = "certify"
HELP = ("certify the design problem's global optimum (P1, or its stability variants with "
        "--stability): a verified bracket [lower, upper] from a spatial branch and bound "
        "(SCIP), and the DE design's certified gap")


def add_certify_arguments(p: argparse.ArgumentParser, *, prefix: str = "") -> None:
    """``--gap G`` and ``--time-limit S`` (shared with ``csc design --certify``)."""
    p.add_argument(f"--{prefix}gap", type=float, default=1e-4, metavar="G", dest="cert_gap",
                   help="relative gap (upper - lower)/upper to reach, in (0, 1) (default 1e-4)")
    p.add_argument(f"--{prefix}time-limit", type=float, default=60.0, metavar="S",
                   dest="cert_time_limit",
                   help="time limit of the whole certificate [s], finite and > 0 "
                   "(default 60)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    add_operating_point_arguments(p)
    add_certify_arguments(p)
    p.add_argument("--seed", type=int, default=0, help="seed of the DE warm start (default 0)")
    p.add_argument("--solver", default="scip", choices=("scip", "gurobi", "both", "bnb"),
                   help="the global solver (default scip; gurobi needs gurobipy; both: "
                   "the two brackets must overlap, else status error; bnb: the package's "
                   "own branch and bound on the gain, no external solver, one input and "
                   "--stability theorem4 or both, its time limit in CPU seconds)")
    add_variant_argument(p)


def certificate(prob: P1Problem, de, gap: float, time_limit_s: float,
                solver: str = "scip") -> dict:
    """The JSON keys of ``csc certify`` for a problem and its DE design (or None)."""
    from ...bounds.global_opt import certify_p1

    warm = de if de is not None and de.feasible else None
    res = certify_p1(prob, gap=gap, time_limit_s=time_limit_s, warm_start=warm,
                     solver=solver)
    de_cost = float(de.cost) if warm is not None else None
    de_gap = None
    if de_cost is not None and np.isfinite(res.lower) and de_cost > 0:
        de_gap = (de_cost - res.lower) / de_cost
    return {
        "status": res.status, "lower_bound": res.lower, "upper_bound": res.upper,
        "gap": res.gap, "gain": None if res.gain is None else res.gain.ravel().tolist(),
        "w_u": res.w_u, "w_d": res.w_d, "packet_loss": res.packet_loss,
        "seconds": res.seconds, "nodes": res.nodes, "solver": res.solver,
        "verified": res.verified, "de_cost": de_cost, "de_gap": de_gap,
        "solver_status": res.solver_status, "reason": res.reason,
        "tolerances": res.tolerances, "checks": res.checks,
        "loss_bracket": (None if res.loss is None else [res.loss.eps_lower, res.loss.eps_min]),
        "stability": res.stability, "mean_square_rate": res.mean_square_rate,
    }


def check_certify_arguments(args, prefix: str = "") -> None:
    """Check --gap and --time-limit before any work (one-line error, exit 2)."""
    from ...errors import InvalidArgumentError

    if not 0.0 < args.cert_gap < 1.0:
        raise InvalidArgumentError(f"--{prefix}gap must lie in (0, 1), got {args.cert_gap!r}")
    if not 0.0 < args.cert_time_limit < np.inf:
        raise InvalidArgumentError(f"--{prefix}time-limit must be a finite number of seconds "
                                   f"> 0, got {args.cert_time_limit!r}")


def run(args: argparse.Namespace) -> int:
    variant_from_args(args)
    check_certify_arguments(args)
    check_seed("--seed", args.seed)
    sc = operating_point_scenario(args)
    choice = resolve_variant(args, sc)
    variant = choice.variant
    prob = P1Problem.from_scenario(sc, variant=variant)
    if args.solver == "bnb":  # before the DE run: one line, exit 2
        from ...bounds.poly_bnb import applicable
        from ...errors import InvalidArgumentError

        why = applicable(prob)
        if why:
            raise InvalidArgumentError(f"--solver bnb: {why}; use --solver scip")
    de = solve_p1(prob, settings=sc.de, seed=args.seed)
    out = certificate(prob, de, args.cert_gap, args.cert_time_limit, args.solver)
    out |= variant_fields(choice, sc, out["w_u"], out["w_d"])
    if args.json:
        print_json(out)
        return 0
    units = {"w_u": "Hz", "w_d": "Hz", "seconds": "s"}
    rows = [(k, v, units.get(k, "")) for k, v in out.items()
            if k not in ("tolerances", "checks")]
    print_table(rows, title=f"csc certify ({variant}): {out['status']}")
    print("  tolerances: " + ", ".join(f"{k}={v:g}" for k, v in out["tolerances"].items()))
    return 0
