"""``csc design``: solve P1 with Algorithm 1 (as printed, improved) or scipy's DE."""

from __future__ import annotations

import argparse

from ...model.design import P1Problem
from ...optimize import OPTIMIZERS, solve_p1
from ...optimize.p1 import ENGINES
from ..common import (
    add_operating_point_arguments,
    add_scenario_arguments,
    add_variant_argument,
    check_seed,
    operating_point_scenario,
    print_json,
    print_residuals,
    print_table,
    resolve_variant,
    variant_fields,
    variant_from_args,
)
from ._design_bounds import compute_bounds, tightest
from .certify import add_certify_arguments, certificate, check_certify_arguments

NAME = "design"
HELP = "solve the design problem P1 (gain K, bandwidths W_u, W_d) by differential evolution"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    add_operating_point_arguments(p)
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--optimizer", default="improved", choices=OPTIMIZERS,
                   help="Algorithm 1 as printed ('paper'), the improved variant (default), "
                   "or scipy's differential_evolution at the same settings")
    p.add_argument("--engine", default="auto", choices=ENGINES,
                   help="'compiled' (Numba: the scorer and the DE loop), 'numpy' (the "
                   "reference array code) or 'auto' (default: compiled where the variant "
                   "allows, i.e. not for --variant exact)")
    add_variant_argument(p)
    p.add_argument("--certify", action="store_true",
                   help="also bracket min P1 with the global solver (csc certify's keys "
                   "under 'certificate')")
    add_certify_arguments(p, prefix="certify-")
    p.add_argument("--gain-branch", type=int, default=256, metavar="BOXES",
                   help="the McCormick bound branched on K (bounds.gain_branch) with at most "
                   "BOXES boxes, stopping at a 10%% gap (default 256; 0: off)")
    p.add_argument("--all-bounds", action="store_true",
                   help="list every lower bound computed under 'bounds' (lower_bound is "
                   "the tightest of them)")


def design(args: argparse.Namespace) -> dict:
    # bounds/ imports cvxpy (~0.8 s): only when this command runs, not when csc starts
    from ...bounds.mean_square import mean_square_rate
    from ...errors import InvalidArgumentError

    variant_from_args(args)
    if args.certify:
        check_certify_arguments(args, "certify-")
    check_seed("--seed", args.seed)
    if args.gain_branch < 0:
        raise InvalidArgumentError(f"--gain-branch must be an integer >= 0 (0: off), got "
                                   f"{args.gain_branch}")
    sc = operating_point_scenario(args)
    choice = resolve_variant(args, sc)
    variant = choice.variant
    prob = P1Problem.from_scenario(sc, variant=variant)
    res = solve_p1(prob, optimizer=args.optimizer, settings=sc.de, seed=args.seed,
                   engine=args.engine)
    out = {
        "optimizer": res.optimizer, "engine": res.engine,
        **variant_fields(choice, sc, res.w_u, res.w_d), "seed": res.seed,
        "rho": sc.control.rho, "d_max": sc.network.d_max_s, "bits": sc.sensing.bits,
        "stability": prob.stability, "feasible": res.feasible, "violated": res.violated,
        "kind": res.kind,
        "gain": res.gain.ravel().tolist(), "w_u": res.w_u, "w_d": res.w_d,
        "cost": res.cost, "packet_loss": res.packet_loss, "rate_bound": res.rate_bound,
        "residuals": res.residuals, "violation": res.violation,
        "generations": res.generations, "evaluations": res.evaluations,
        "stop_reason": res.stop_reason, "polished": res.polished, "seconds": res.seconds,
    }
    if not res.feasible:
        out["note"] = (f"no feasible design found: constraint {res.violated!r} is violated; "
                       "the point shown is the least-violating one, not a design")
    # the exact mean-square rate of the design's own gain at its own loss: P1 asks for a
    # one-step decrease at the estimate, not for closed-loop stability
    if 0.0 <= res.packet_loss <= 1.0:
        rate = mean_square_rate(prob.a_tilde, prob.b_tilde, res.gain, res.packet_loss)
        out["mean_square_rate"] = rate
        out["stable"] = rate < 1.0
        out["stability_note"] = ("mean-square stable" if rate < 1.0 else
                                 "NOT mean-square stable: P1 asks for a one-step decrease at "
                                 "the estimate, not for closed-loop stability"
                                 if prob.stability == "theorem4" else
                                 "NOT mean-square stable")
    else:  # eps_c outside [0, 1] (P1e violated): no loss probability to analyse
        out["mean_square_rate"], out["stable"] = None, None
        out["stability_note"] = f"packet_loss = {res.packet_loss:g} is not a probability"
    cert = (certificate(prob, res, args.cert_gap, args.cert_time_limit) if args.certify
            else None)
    bounds = compute_bounds(prob, res, args.gain_branch, cert)
    source, best = tightest(bounds)  # every one is a lower bound on J*: so is the largest
    out["lower_bound"] = best["value"] if best else None
    out["lower_bound_source"] = source
    out["lower_bound_status"] = best["status"] if best else "unknown"
    out["lower_bound_kind"] = "bound"
    out["gap"] = best["gap"] if best else None
    if args.all_bounds:
        out["bounds"] = bounds
    if cert is not None:
        out["certificate"] = cert
    return out


def run(args: argparse.Namespace) -> int:
    out = design(args)
    if args.json:
        print_json(out)
        return 0
    units = {"w_u": "Hz", "w_d": "Hz", "d_max": "s", "seconds": "s"}
    title = f"csc design ({out['optimizer']}, {out['variant']})"
    if not out["feasible"]:
        title += f": NO FEASIBLE DESIGN (violated: {out['violated']})"
    rows = [(k, v, units.get(k, "")) for k, v in out.items()
            if k not in ("residuals", "certificate", "bounds")]
    print_table(rows, title=title)
    print_residuals(out["residuals"])
    for name, b in out.get("bounds", {}).items():
        print(f"  bound {name}: {b['value']:.9g} ({b['status']}), gap {b['gap']}")
    if "certificate" in out:
        c = out["certificate"]
        print_table([(k, c[k], units.get(k, "")) for k in
                     ("status", "lower_bound", "upper_bound", "gap", "de_gap", "verified",
                      "seconds", "nodes", "solver")], title="  global certificate:")
    return 0
