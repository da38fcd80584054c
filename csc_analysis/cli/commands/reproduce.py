"""``csc reproduce``: the paper's three experiments, figures and verdicts on C1-C11."""

from __future__ import annotations

import argparse
import dataclasses
import sys

from ...experiments.outputs import write_outputs
from ...experiments.run import FAST, ReproduceOptions, run_experiments
from ..common import (
    add_scenario_arguments,
    check_output_dir,
    fast_requested,
    print_json,
    scenario_from_args,
)

NAME = "reproduce"
HELP = ("run Section IV's three experiments (P1 design, Monte Carlo, loss-aware baseline), "
        "write figures, claims.json and a summary; resumes an interrupted run")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scenario_arguments(p)
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--trials", type=int, default=None, help="Monte-Carlo trials (default 500; "
                   "--fast: 50)")
    p.add_argument("--steps", type=int, default=None, help="simulated steps of T_d (default "
                   "1000; --fast: 600)")
    p.add_argument("--seed", type=int, default=None, help="Monte-Carlo seed (default: the "
                   "scenario's simulation.seed)")
    p.add_argument("--fast", action="store_true", help="fewer trials and steps (CI); same "
                   "code path (also when CSC_FAST=1)")
    p.add_argument("--optimizer", default="improved", choices=("paper", "improved", "scipy"),
                   help="DE variant for P1 (default: improved)")
    p.add_argument("--variant", default="derived", choices=("printed", "derived", "exact"),
                   help="closed forms used by P1 and the delay rates (default: derived)")
    p.add_argument("--resolve-every", type=int, default=0, metavar="K",
                   help="re-solve P1 every K steps at each trial's estimate (default 0: once)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG/SVG figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar on stderr")


def run(args: argparse.Namespace) -> int:
    sc = scenario_from_args(args)
    opts = FAST if fast_requested(args) else ReproduceOptions(trials=sc.simulation.trials,
                                                              steps=sc.simulation.steps)
    changes = {"seed": sc.simulation.seed, "optimizer": args.optimizer,
               "variant": args.variant, "resolve_every": args.resolve_every}
    if args.trials is not None:
        changes["trials"] = args.trials
    if args.steps is not None:
        changes["steps"] = args.steps
    if args.seed is not None:
        changes["seed"] = args.seed
    opts = dataclasses.replace(opts, **changes)
    check_output_dir("--out", args.out)  # before any work; it creates the folder
    rep = run_experiments(args.out, opts, base=sc, progress=not args.quiet)
    summary = write_outputs(rep, args.out, figures=not args.no_figures)
    if args.json:
        print_json({k: v for k, v in summary.items() if k != "claims_table"})
        return 0
    print(f"csc reproduce: {len(rep.computed)} configuration(s) computed, "
          f"{len(rep.reused)} reused; outputs in {args.out}")
    print(summary["claims_table"])
    if any(not r["feasible"] for r in summary["configurations"]):
        print("infeasible P1 (the loop ran the least-violating point, flagged): " +
              ", ".join(r["label"] for r in summary["configurations"] if not r["feasible"]),
              file=sys.stderr)
    return 0
