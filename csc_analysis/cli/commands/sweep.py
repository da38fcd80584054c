"""``csc sweep``: a resumable sensitivity sweep over scenario fields (NetCDF store, Dask)."""

from __future__ import annotations

import argparse
import sys

import numpy as np

from ...errors import ScenarioError
from ..common import (
    add_dask_arguments,
    add_scenario_arguments,
    check_number,
    check_output_dir,
    print_json,
    print_table,
    scenario_from_args,
)

NAME = "sweep"
HELP = ("sweep scenario fields over a grid (P1 by batched DE, certified bounds), persisting "
        "every finished chunk; rerun the same command to resume")


def parse_axis(text: str) -> tuple[str, object]:
    """``field=v1,v2,...`` or ``field=start:stop:num`` or ``field=scale:s1,s2`` (vectors)."""
    name, sep, raw = text.partition("=")
    name, raw = name.strip(), raw.strip()
    if not sep or not name or not raw:
        raise ScenarioError(f"--axis must look like field=v1,v2 or field=start:stop:num, "
                            f"got {text!r}")
    try:
        if raw.startswith("scale:"):
            return name, {"scale": [float(v) for v in raw[6:].split(",") if v.strip()]}
        if raw.count(":") == 2:
            a, b, n = raw.split(":")
            return name, {"start": float(a), "stop": float(b), "num": int(n)}
        vals = [v.strip() for v in raw.split(",") if v.strip()]
        return name, [int(v) if v.lstrip("-").isdigit() else float(v) for v in vals]
    except ValueError as exc:
        raise ScenarioError(f"--axis {name}: values must be numbers, got {raw!r}") from exc


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--grid", metavar="FILE.toml", default=None,
                   help="grid file ([sweep], [scenario], [axes]; see csc_analysis.sweep.grid)")
    p.add_argument("--axis", metavar="FIELD=VALUES", action="append", default=[],
                   help="an axis instead of --grid (repeatable): control.rho=0.99,0.999 or "
                   "network.d_max_s=0.06:0.1:5 or sensing.box_upper=scale:0.5,1,2")
    p.add_argument("--out", metavar="STORE", required=True,
                   help="store directory (created, or resumed if it holds this grid)")
    add_dask_arguments(p, "the sweep")
    p.add_argument("--chunk-size", type=int, default=None, help="points per batched DE call")
    p.add_argument("--design", default=None, help="'de' (default) or 'lq_split'")
    p.add_argument("--variant", default=None, help="Theorem 1's capacity: auto (default: "
                   "the derived closed form if it is within 1e-3 of the exact capacity at "
                   "every point, else exact), printed, derived or exact (sweep.variant)")
    p.add_argument("--no-bounds", action="store_true", help="skip the LMI rates and the "
                   "lower bound")
    p.add_argument("--certify", action="store_true", help="add the certified bracket on J* "
                   "at every point (certified_lower_bound, ...; bounds.grid_certify: "
                   "propagated along rho, the global solver where that is not enough)")
    p.add_argument("--solver", default=None, choices=("scip", "gurobi", "both", "auto"),
                   help="the certificate's solver (default scip; both: cross-checked; auto: "
                   "Gurobi first where installed)")
    p.add_argument("--certify-gap", type=float, default=None, metavar="G",
                   help="relative gap of each point's certificate, in (0, 1) (default 1e-3)")
    p.add_argument("--certify-time-limit", type=float, default=None, metavar="S",
                   help="branch-and-bound time limit per point [s], > 0 (default 5)")
    p.add_argument("--gain-branch", type=int, default=None, metavar="BOXES",
                   help="tighten the lower bound by the McCormick relaxation branched on K "
                   "(bounds.gain_branch), at most BOXES boxes per point (0: off, the default)")
    p.add_argument("--mc-trials", type=int, default=None,
                   help="Monte-Carlo trials per point (0: none)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bar on stderr (default: when stderr is a terminal)")
    add_scenario_arguments(p)


def build_grid(args: argparse.Namespace):
    from ...sweep import load_grid, make_grid
    from ...sweep.grid import SweepOptions

    if args.grid and args.axis:
        raise ScenarioError("give either --grid or --axis, not both")
    if not args.grid and not args.axis:
        raise ScenarioError("give a grid: --grid FILE.toml or at least one --axis FIELD=VALUES")
    if args.grid:
        grid = load_grid(args.grid)
        if args.scenario or args.overrides:
            raise ScenarioError("--scenario/--set apply to --axis grids; put them in the "
                                "grid file's [scenario] table instead")
        opts = {k: getattr(grid.options, k) for k in SweepOptions.__dataclass_fields__}
        base, axes = grid.base, {a.name: ({"scale": list(a.values)} if a.scale
                                          else list(a.values)) for a in grid.axes}
    else:
        base = scenario_from_args(args)
        axes = {}
        for text in args.axis:
            name, values = parse_axis(text)
            if name in axes:  # refused rather than merged: the order and the grid's
                # monotone axis would have to be guessed, and a typo would pass silently
                raise ScenarioError(f"--axis {name} is given twice ({text!r} after an "
                                    f"earlier --axis {name}=...); give all its values in "
                                    f"one --axis, e.g. {name}=v1,v2")
            axes[name] = values
        opts = {}
    if args.chunk_size is not None:
        opts["chunk_size"] = args.chunk_size
    if args.design is not None:
        opts["design"] = args.design
    if args.variant is not None:
        opts["variant"] = args.variant
    if args.no_bounds:
        opts["bounds"] = False
    if args.mc_trials is not None:
        opts["monte_carlo_trials"] = args.mc_trials
    if args.gain_branch is not None:
        if not opts.get("bounds", True) and args.gain_branch > 0:
            raise ScenarioError(f"--gain-branch {args.gain_branch} tightens the lower bound, "
                                f"which --no-bounds (or bounds = false) switches off; drop "
                                f"one of them")
        opts["gain_branch_nodes"] = args.gain_branch
    if args.certify:
        opts["certify"] = True
    for key, flag, value in (("certify_gap", "--certify-gap", args.certify_gap),
                             ("certify_time_limit_s", "--certify-time-limit",
                              args.certify_time_limit),
                             ("certify_solver", "--solver", args.solver)):
        if value is not None:
            if not opts.get("certify", False):
                raise ScenarioError(f"{flag} needs --certify (or certify = true in the "
                                    f"grid file)")
            opts[key] = (check_number(flag, value, 0, 1, high_open=True) if key == "certify_gap"
                         else check_number(flag, value, 0, np.inf, high_open=True, unit="s"))
    return make_grid(axes, base, opts)


def summary(run, grid=None) -> dict:
    ds = run.dataset
    done = ds["done"].values
    feas = ds["feasible"].values[done] if "feasible" in ds else np.array([])
    extra = {}
    if "certified_status" in ds:  # --certify: statuses, sources, time, the DE gap
        from ...sweep.certified import certify_summary

        extra = certify_summary(ds)
    return {
        "store": str(run.store), "executor": run.executor, "points": int(done.size),
        "points_done": int(done.sum()), "chunks_total": run.total_chunks,
        "chunks_computed": run.computed_chunks, "chunks_resumed": run.skipped_chunks,
        "seconds": run.seconds, "dims": {d: int(ds.sizes[d]) for d in ds["done"].dims},
        "feasible_share": float(np.mean(feas)) if feas.size else None,
    } | _variant_summary(grid, ds) | extra


def _variant_summary(grid, ds) -> dict:
    """The capacity variant the sweep used and the closed form's error: where the grid
    was checked (the even split) and the largest at the designs of the points done."""
    choice = grid.variant_choice if grid is not None else None
    out = {}
    if choice is not None:
        out = {"variant": choice.variant, "variant_requested": choice.requested,
               "closed_form_error": choice.closed_form_error}
    if "capacity_error" in ds:
        err = ds["capacity_error"].values[ds["done"].values]
        err = err[np.isfinite(err)]
        out["closed_form_error_at_designs_max"] = float(err.max()) if err.size else None
    return out


def run(args: argparse.Namespace) -> int:
    from ...sweep import run_sweep
    from ...sweep.runner import check_executor_choice

    grid = build_grid(args)
    if grid.variant_choice.warning:  # resolved (and checked) before any work
        print(f"csc: warning: {grid.variant_choice.warning}", file=sys.stderr)
    check_executor_choice(args.workers, args.scheduler)
    check_output_dir("--out", args.out)  # last: it creates the folder
    result = run_sweep(grid, args.out, workers=args.workers, scheduler=args.scheduler,
                       progress=args.progress)
    out = summary(result, grid)
    if args.json:
        print_json(out)
    else:
        print_table([(k, v if not isinstance(v, list | dict) else str(v), "s" if k ==
                      "seconds" else "") for k, v in out.items()], title="csc sweep")
    return 0
