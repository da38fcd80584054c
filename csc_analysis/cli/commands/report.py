"""``csc report``: the HTML sensitivity report (the project's main job)."""

from __future__ import annotations

import argparse

from ..common import (
    add_dask_arguments,
    add_scenario_arguments,
    check_number,
    check_output_dir,
    fast_requested,
    print_json,
    scenario_from_args,
)

NAME = "report"
HELP = ("build the HTML report: scenario, errata, reproduction and claim verdicts, "
        "sensitivity maps, bounds against DE, certified global optimum of P1 (headline "
        "points and a certified sub-grid), fleet allocation, queue-model check (resumable)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="report folder (index.html)")
    p.add_argument("--fast", action="store_true", help="coarse grids and short Monte Carlo "
                   "(CI; also when CSC_FAST=1); same code path")
    add_dask_arguments(p, "the sweeps")
    p.add_argument("--loss-threshold", type=float, default=0.5,
                   help="contour level of the packet-loss maps, in (0, 1) (default 0.5)")
    p.add_argument("--rate-threshold", type=float, default=1.0,
                   help="contour level of the mean-square-rate maps, in (0, 1000] "
                   "(default 1.0)")
    p.add_argument("--gap-threshold", type=float, default=0.01,
                   help="contour level of the certified-gap maps, in (0, 1) (default 0.01 "
                   "= 1 %%)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="progress bars on stderr (default: when stderr is a terminal)")
    add_scenario_arguments(p)


def run(args: argparse.Namespace) -> int:
    import sys

    from ...report import build_report
    from ...sweep.runner import check_executor_choice

    thresholds = {"packet_loss": check_number("--loss-threshold", args.loss_threshold, 0, 1,
                                              high_open=True),
                  "rate": check_number("--rate-threshold", args.rate_threshold, 0, 1e3),
                  "gap": check_number("--gap-threshold", args.gap_threshold, 0, 1,
                                      high_open=True)}
    sc = scenario_from_args(args)
    check_executor_choice(args.workers, args.scheduler)
    out_dir = check_output_dir("--out", args.out)  # before any work; last: it creates it
    progress = sys.stderr.isatty() if args.progress is None else args.progress
    res = build_report(out_dir, scenario=sc, fast=fast_requested(args), workers=args.workers,
                       scheduler=args.scheduler, progress=progress,
                       thresholds=thresholds)
    info = {"report": str(res.path), "seconds": res.seconds,
            "summary": [{"text": h.text, "evidence": f"#{h.evidence}"} for h in res.headlines],
            "sections": [{"id": s.id, "available": s.available, "missing": s.missing,
                          "findings": list(s.findings)} for s in res.sections]}
    if args.json:
        print_json(info)
    else:
        print(f"csc report: {res.path} ({res.seconds:.0f} s)")
        for s in res.sections:
            state = "ok" if s.available else f"NOT AVAILABLE ({s.missing})"
            print(f"  {s.title}: {state}")
    return 0
