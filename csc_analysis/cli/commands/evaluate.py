"""``csc evaluate``: every quantity of the model at one design point."""

from __future__ import annotations

import argparse

import numpy as np

from ...model import convergence, links, queues, sensing
from ...model.design import P1Problem, evaluate_design
from ...model.stability import mean_square_rates
from ...scenario import MAX_BANDWIDTH_HZ
from ..common import (
    add_operating_point_arguments,
    add_scenario_arguments,
    add_variant_argument,
    check_number,
    gain_matrix,
    operating_point_scenario,
    parse_gain,
    print_json,
    print_residuals,
    print_table,
    resolve_variant,
    variant_fields,
    variant_from_args,
)

NAME = "evaluate"
HELP = "evaluate the communication, sensing, control and convergence model at one design"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--w-u", type=float, default=None, metavar="HZ",
                   help="uplink bandwidth W_u [Hz] (default: 2/3 of W_0)")
    p.add_argument("--w-d", type=float, default=None, metavar="HZ",
                   help="downlink bandwidth W_d [Hz] (default: 1/3 of W_0)")
    add_operating_point_arguments(p)
    p.add_argument("--gain", type=parse_gain, default=None, metavar="K1,K2,...",
                   help="control gain K (row-major, m*n entries); adds the control, sensing "
                   "and convergence quantities")
    add_variant_argument(p)


def evaluate(args: argparse.Namespace) -> dict:
    variant_from_args(args)
    sc = operating_point_scenario(args)
    w0 = sc.network.total_bandwidth_hz
    w_u = args.w_u if args.w_u is not None else 2 * w0 / 3
    w_d = args.w_d if args.w_d is not None else w0 / 3
    for flag, w in (("--w-u", w_u), ("--w-d", w_d)):  # the scenario's range of W_0
        check_number(flag, w, 0, MAX_BANDWIDTH_HZ, unit="Hz")
    choice = resolve_variant(args, sc, w_u, w_d)  # checked at the bandwidths evaluated
    v = choice.variant
    up, down = sc.uplink.params, sc.downlink.params
    c_u = float(links.effective_capacity(w_u, up, v))
    c_d = float(links.effective_capacity(w_d, down, v))
    mu_u, mu_d = up.theta * c_u, down.theta * c_d
    d_max = sc.network.d_max_s
    n = sc.n_states
    lam_u = float(sensing.uplink_arrival_rate(sc.sensing.bits, sc.plant.sample_time_s, n,
                                              sc.sensing.bits_per))
    out = variant_fields(choice) | {
        "w_u": w_u, "w_d": w_d, "d_max": d_max, "bits": sc.sensing.bits,
        "capacity_u": c_u, "capacity_d": c_d,
        "ergodic_capacity_u": float(links.ergodic_capacity(w_u, up)),
        "ergodic_capacity_d": float(links.ergodic_capacity(w_d, down)),
        "mu_u": mu_u, "mu_d": mu_d,
        "packet_loss": float(queues.packet_loss(mu_u, mu_d, d_max, v)),
        "mean_delay": float(queues.mean_delivered_delay(mu_u, mu_d, d_max, v)),
        "lambda_u": lam_u,
        "lambda_d": float(queues.downlink_arrival_rate(lam_u, c_u, up.theta, down.theta,
                                                       sc.network.c_d)),
        "lambda_max": float(queues.arrival_rate_limit(w_u, w_d, up, down, sc.network.c_d, v)),
    }
    if args.gain is not None:
        k = gain_matrix(args.gain, sc)
        prob = P1Problem.from_scenario(sc, variant=v)
        ev = evaluate_design(prob, k, w_u, w_d)
        eps_c = float(np.clip(ev.packet_loss[0, 0], 0.0, 1.0))
        pl, wt = sc.plant, sc.weights
        x0 = sc.control.initial_state
        cf = "derived" if v == "exact" else v
        out.update({
            "gain": k.ravel().tolist(),
            "estimate": prob.estimate[0].tolist(),
            "estimation_error_bound": float(ev.error_bound[0, 0]),
            # P1c is evaluated at the estimate X^_0 (the quantized initial state)
            "convergence_bound": float(ev.rate_bound[0, 0]),
            "convergence_bound_at_initial_state": float(convergence.rate_bound(
                x0, k, eps_c, ev.error_bound[0, 0], pl.a_tilde, pl.b_tilde, pl.b, wt.p, cf)),
            "convergence_floor": float(convergence.gain_independent_rate_floor(
                prob.estimate[0], eps_c, pl.a_tilde, pl.b_tilde, wt.p)),
            "rho": sc.control.rho,
            "cost": float(ev.cost[0, 0]),
            "terminal_weight": prob.p_terminal.tolist(),
            "residuals": {name: float(r[0, 0]) for name, r in ev.residuals.items()},
            "feasible": bool(ev.feasible[0, 0]),
            "stability": prob.stability,
            # the exact rate and its residual whatever the condition (reported, counted in
            # "feasible" only where the stability condition uses it)
            "mean_square_rate": float(mean_square_rates(pl.a_tilde, pl.b_tilde, k, eps_c)),
            "mean_square_residual": float(mean_square_rates(pl.a_tilde, pl.b_tilde, k, eps_c)
                                          - sc.control.rho),
        })
    return out


def run(args: argparse.Namespace) -> int:
    out = evaluate(args)
    if args.json:
        print_json(out)
        return 0
    units = {"w_u": "Hz", "w_d": "Hz", "d_max": "s", "capacity_u": "bit/s",
             "capacity_d": "bit/s", "ergodic_capacity_u": "bit/s", "ergodic_capacity_d": "bit/s",
             "mu_u": "1/s", "mu_d": "1/s", "mean_delay": "s", "lambda_u": "bit/s",
             "lambda_d": "bit/s", "lambda_max": "bit/s"}
    rows = [(k, v, units.get(k, "")) for k, v in out.items()
            if k not in ("residuals", "terminal_weight")]
    print_table(rows, title=f"csc evaluate ({out['variant']})")
    if "residuals" in out:
        print_residuals(out["residuals"])
        print("  terminal_weight P_f:")
        for row in out["terminal_weight"]:
            print("    " + "  ".join(f"{x:12.6g}" for x in row))
    return 0
