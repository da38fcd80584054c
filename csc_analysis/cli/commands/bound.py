"""``csc bound``: certified mean-square bounds (LMIs) for the scenario's plant."""

from __future__ import annotations

import argparse

from ...model.design import P1Problem
from ...validation import check_probability, check_tolerance
from ..common import (
    add_scenario_arguments,
    check_number,
    gain_matrix,
    parse_gain,
    print_json,
    print_table,
    scenario_from_args,
)

NAME = "bound"
HELP = ("certified best mean-square rate at a loss (LMI + Clarabel), the largest tolerable "
        "loss for a rate, and the exact rate and Theorem 4 bound of a gain")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--loss", type=float, required=True, metavar="EPS",
                   help="i.i.d. packet loss eps in [0, 1]")
    p.add_argument("--rho", type=float, default=None, metavar="R",
                   help="target mean-square rate: adds max_loss, the largest tolerable loss")
    p.add_argument("--gain", type=parse_gain, default=None, metavar="K1,K2,...",
                   help="a gain K (row-major): adds its exact rate and Theorem 4's bound")
    p.add_argument("--tol", type=float, default=1e-6,
                   help="relative bisection tolerance of the certified brackets, in (0, 1) "
                        "(default 1e-6)")


def bound(args: argparse.Namespace) -> dict:
    from ...bounds.lmi import best_rate, max_tolerable_loss
    from ...bounds.theorem4 import conservatism

    eps = float(check_probability("--loss", args.loss))
    tol = check_tolerance("--tol", args.tol)
    sc = scenario_from_args(args)
    a_t, b_t = sc.plant.a_tilde, sc.plant.b_tilde
    br = best_rate(a_t, b_t, eps, tol=tol)
    out = {"loss": eps, "best_rate": br.rate, "best_gain": br.gain.ravel().tolist(),
           "rate_interval": list(br.rate_interval), "certificate_verified":
           br.certificate_verified, "status": br.status, "lower_source": br.lower_source,
           "kind": br.kind, "reason": br.reason}
    if args.rho is not None:
        ml = max_tolerable_loss(a_t, b_t, check_number("--rho", args.rho, 0, 1e3), tol=tol)
        out.update({"rho": ml.rho, "max_loss": ml.loss, "max_loss_interval":
                    list(ml.loss_interval), "max_loss_status": ml.status,
                    "max_loss_certificate_verified": ml.certificate_verified,
                    "max_loss_gain": None if ml.gain is None else ml.gain.ravel().tolist(),
                    "max_loss_upper_source": ml.upper_source})
    if args.gain is not None:
        k = gain_matrix(args.gain, sc)
        c = conservatism(P1Problem.from_scenario(sc), k, eps, best=br)
        out.update({"gain": k.ravel().tolist(), "gain_rate": c.exact_rate,
                    "mean_square_stable": c.mean_square_stable,
                    "theorem4_bound": c.bound_at_state["derived"],
                    "theorem4_bound_printed": c.bound_at_state["printed"],
                    "theorem4_state": c.state.tolist()})
    return out


def run(args: argparse.Namespace) -> int:
    out = bound(args)
    if args.json:
        print_json(out)
        return 0
    rows = [(k, v, "") for k, v in out.items() if k != "reason"]
    print_table(rows, title="csc bound (mean-square rate of E[X'PX] per step)")
    if out["reason"] and out["reason"] != "bracket converged":
        print(f"  note: {out['reason']}")
    if "mean_square_stable" in out and not out["mean_square_stable"]:
        print("  WARNING: the given gain is not mean-square stable at this loss")
    return 0
