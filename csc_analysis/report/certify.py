"""Report section: P1's global optimum certified at the headline points (bounds.global_opt).

The points: the report's base scenario (Table II) and the point where Theorem 4's bound is
tightest relative to rho (rho = 0.995, r = 4 at the base D_c,max; the issue's example).
Each gets the DE design (warm start), the bracket [lower, upper] of
:func:`~csc_analysis.bounds.global_opt.certify_p1` with a time limit (full mode 25 s per
point, fast mode 4 s), the DE design's certified gap beside the convex bound's, and what
was verified. Besides the headline points, the section shows the certified sub-grid of
:mod:`.certified_grid` (a second small sweep with the certificate at every point) when the
report ran it: its reading, a figure and the folded table of every point's bracket.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ..bounds.global_opt import INFEASIBLE
from ..jsonutil import to_jsonable
from ..scenario import Scenario
from .html import Section, esc, table

#: time limit of the branch and bound per point [s]
TIME_LIMIT_FULL_S = 25.0
TIME_LIMIT_FAST_S = 4.0


def headline_points(sc: Scenario) -> list[tuple[str, Scenario]]:
    """(label, scenario) of the points the section certifies."""
    bind = sc.with_overrides({"control.rho": 0.995, "sensing.bits": 4})
    return [(f"base (rho = {sc.control.rho:g}, D_c,max = {sc.network.d_max_s:g} s, "
             f"r = {sc.sensing.bits})", sc),
            (f"Theorem 4 binding (rho = 0.995, D_c,max = {sc.network.d_max_s:g} s, r = 4)",
             bind)]


def _num(v, fmt="{:.6g}") -> str:
    return "-" if v is None or not np.isfinite(v) else fmt.format(v)


def certify_point(sc: Scenario, time_limit_s: float) -> dict:
    """DE, then the certificate, for one scenario; a dict of plain numbers."""
    from ..bounds.global_opt import certify_p1
    from ..model.design import P1Problem
    from ..optimize import solve_p1

    prob = P1Problem.from_scenario(sc)
    t0 = time.perf_counter()
    de = solve_p1(prob, settings=sc.de, seed=0)
    res = certify_p1(prob, gap=1e-4, time_limit_s=time_limit_s,
                     warm_start=de if de.feasible else None)
    de_cost = float(de.cost) if de.feasible else None
    de_gap = ((de_cost - res.lower) / de_cost if de_cost and np.isfinite(res.lower)
              else None)
    convex = res.checks.get("convex_lower_bound")
    if convex is None:  # the certificate skipped its cross-check (its time limit was spent)
        from ..bounds.lower_bound import p1_lower_bound

        convex = float(p1_lower_bound(prob).value)
    convex_gap = ((de_cost - convex) / de_cost if de_cost and convex is not None
                  and np.isfinite(convex) else None)
    # the maps' bound: the McCormick relaxation branched on K (bounds.gain_branch), at most
    # as many boxes as the report's sweeps use, beside the free-input one
    tight = tight_gap = None
    if de_cost:
        from ..bounds.gain_branch import gain_relaxation_bound

        gb = gain_relaxation_bound(prob, upper=de_cost, target_gap=0.1, max_nodes=256)
        if np.isfinite(gb.value):
            tight = max(float(gb.value), convex if convex is not None else -np.inf)
            tight_gap = (de_cost - tight) / de_cost
    return {"status": res.status, "lower": res.lower, "upper": res.upper, "gap": res.gap,
            "de_cost": de_cost, "de_gap": de_gap, "convex_lower_bound": convex,
            "convex_gap": convex_gap, "gain_branch_lower_bound": tight,
            "gain_branch_gap": tight_gap,
            "below_convex_bound": res.checks.get("below_convex_bound"),
            "verified": res.verified, "nodes": res.nodes, "solver_seconds": res.seconds,
            "seconds": time.perf_counter() - t0, "solver": res.solver,
            "gain": None if res.gain is None else res.gain.ravel().tolist(),
            "packet_loss": res.packet_loss, "reason": res.reason,
            "time_limit_s": time_limit_s}


def certification_section(sc: Scenario, out: Path, fast: bool, progress: bool,
                          certified=None, main=None) -> Section:
    """The section (module docstring); writes ``certify.json`` into ``out``.

    ``certified``: the certified sub-grid's Dataset (:mod:`.certified_grid`), or None;
    ``main``: the main sweep (for the convex bound's gap at the sub-grid's cells)."""
    t0 = time.perf_counter()
    limit = TIME_LIMIT_FAST_S if fast else TIME_LIMIT_FULL_S
    results = []
    for label, point in headline_points(sc):
        if progress:
            print(f"certify: {label} (time limit {limit:g} s)", file=sys.stderr, flush=True)
        try:
            results.append((label, certify_point(point, limit)))
        except ImportError as exc:  # PySCIPOpt missing: the section says so
            return Section("certify", "Certified global optimum of P1", available=False,
                           missing=f"the global solver needs PySCIPOpt ({exc})",
                           seconds=time.perf_counter() - t0)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "certify.json").write_text(json.dumps(to_jsonable(
        {label: r for label, r in results}), indent=2))
    rows = [[label, r["status"], _num(r["lower"]), _num(r["upper"]), _num(r["gap"], "{:.2e}"),
             _num(r["de_cost"]), _num(r["de_gap"], "{:.2e}"), _num(r["convex_gap"], "{:.1%}"),
             _num(r["gain_branch_gap"], "{:.1%}"),
             "yes" if r["verified"] else "no", r["nodes"], f"{r['solver_seconds']:.1f}"]
            for label, r in results]
    body = table(["point", "status", "lower bound", "upper bound (verified)", "gap",
                  "J of DE", "DE gap (certified)", "DE gap (free-input bound)",
                  "DE gap (McCormick bound)", "verified", "nodes", "seconds"], rows)
    body += ("<p class='meta'>lower bound: SCIP's dual bound on P1 reduced to the gain at "
             "the least reachable loss (derivations/p1_loss_reduction.py), less 1e-9 "
             "relative; upper bound: the best design re-evaluated by the model with every "
             "residual &lt;= 0; DE gap = (J_DE - lower)/J_DE. Time limit "
             f"{esc(limit)} s per point ({'fast' if fast else 'full'} mode). "
             f"Solver: {esc(results[0][1]['solver'])}.</p>")
    findings = []
    figures = ()
    heads = []
    sub = None
    if certified is not None and int(certified["done"].sum()):
        sub_body, figures, sub = _subgrid(certified, main, out)
        body += sub_body
    for label, r in results:
        if r["status"] == INFEASIBLE:
            findings.append(f"At the {label} point P1 is certified infeasible ({r['reason']}).")
            continue
        if r["de_gap"] is None:
            findings.append(f"At the {label} point: status {r['status']}, bracket "
                            f"[{_num(r['lower'])}, {_num(r['upper'])}] ({r['reason']}).")
            continue
        conv = ("" if r["convex_gap"] is None else
                f", against {r['convex_gap']:.1%} from the free-input convex bound")
        if r["gain_branch_gap"] is not None:
            conv += f" and {r['gain_branch_gap']:.1%} from the maps' McCormick bound"
        findings.append(
            f"At the {label} point the DE design (J = {r['de_cost']:.6g}) is within "
            f"{r['de_gap']:.2e} of the global optimum, certified ({r['status']}, bracket gap "
            f"{r['gap']:.2e}, {r['solver_seconds']:.1f} s){conv}.")
        if r["below_convex_bound"]:
            findings.append(f"Flag: at the {label} point the solver's bound is below the "
                            "convex bound.")
    data = {label: r for label, r in results}
    if sub is not None:  # without it the summary takes the first finding
        from .summary import _first_sentence

        findings.append(sub["reading"])
        if sub["feasible_designs"]:  # one headline: the summary takes one per section first
            head = _first_sentence(findings[0]).rstrip(".") + "; " if findings[:-1] else ""
            what = "grid" if sub.get("main_grid") else "sub-grid"
            text = head + (
                f"on the certified {what} ({sub['points']} points) the DE design's "
                f"certified gap is at most {sub['worst_de_gap']:.2e} at every feasible point "
                f"({sub['counts']['optimal']} certified optimal, "
                f"{sub['counts']['time_limit']} on the time limit).")
            heads.append((text[0].upper() + text[1:], "certify"))
            data["headlines"] = heads
        data["subgrid"] = sub
    return Section("certify", "Certified global optimum of P1", findings=tuple(findings),
                   body=body, figures=figures, seconds=time.perf_counter() - t0, data=data)


def _subgrid(certified, main, out: Path):
    """The sub-grid's part of the section: (HTML body, figures, summary with reading)."""
    from .certified_grid import (
        subgrid_figure,
        subgrid_reading,
        subgrid_records,
        subgrid_summary,
    )
    from .html import Figure

    records = subgrid_records(certified, main)
    opts = json.loads(certified.attrs["grid"])["options"]
    summary = subgrid_summary(records)
    whole = main is not None and certified.attrs.get("grid_fingerprint") == \
        main.attrs.get("grid_fingerprint")
    summary["main_grid"] = bool(whole)
    summary["reading"] = subgrid_reading(summary, opts["certify_gap"])
    summary["gap"], summary["time_limit_s"] = opts["certify_gap"], opts["certify_time_limit_s"]
    (out / "figures").mkdir(parents=True, exist_ok=True)
    subgrid_figure(records, out / "figures" / "certified_subgrid.png",
                   opts["certify_time_limit_s"], opts["certify_gap"])
    (out / "certified_subgrid.json").write_text(json.dumps(to_jsonable(
        {"summary": summary, "points": records}), indent=2))
    fig = Figure("figures/certified_subgrid.png",
                 "The certified sub-grid, one marker per point (C order over rho, D_c,max, "
                 "r). Left: the DE design's certified gap (J - lower)/J (a bound on its "
                 "optimality gap), the certified bracket's own gap (upper - lower)/upper, "
                 "and the convex bound's gap (J - LB)/J of the same design (bounds; points "
                 "without a feasible DE design are left out; a gap of 0 is drawn at 1e-12). "
                 "Right: the certificate's wall time per point (timing) by status.",
                 summary["reading"])
    short = {"control.rho": "rho", "network.d_max_s": "D_c,max [s]", "sensing.bits": "r [bit]"}
    dims = list(records[0]["coords"]) if records else []
    shown, note = _table_records(records)
    rows = [[*(f"{r['coords'][d]:g}" for d in dims), r["status"], r.get("source", ""),
             _num(r["lower"]), _num(r["upper"]), _num(r["bracket_gap"], "{:.2e}"),
             _num(r["de_cost"]), _num(r["de_gap"], "{:.2e}"), _num(r["convex_gap"], "{:.1%}"),
             f"{r['seconds']:.2f}"] for r in shown]
    how = (f"certified to a relative gap of {esc(opts['certify_gap'])} "
           f"(bounds.grid_certify: brackets propagated along each line of rho, J* being "
           f"non-increasing in rho; the global solver, {esc(opts.get('certify_solver', 'scip'))}"
           f", with a time limit of {esc(opts['certify_time_limit_s'])} s per certificate "
           f"where the propagated bracket is wider, warm-started from the best verified "
           f"design known there)")
    intro = (f"<h3>Certified grid</h3><p>Every point of the main "
             f"{esc(_sizes_text(certified))} grid, {how}. The cost map shows the certified "
             f"optimum, the DE gap map the heuristic's distance from it."
             if whole else
             f"<h3>Certified sub-grid</h3><p>A second sweep over a "
             f"{esc(_sizes_text(certified))} sub-grid of the main grid, {how}, with its own "
             f"DE designs (the sub-grid's point seeds). The lower bound does not depend on the "
             f"design: the maps mark these cells.")
    body = (intro + f" {esc(summary['reading'])}</p>"
            f"<details id='certify-subgrid-table'><summary>{esc(note)} "
            f"({len(shown)})</summary>"
            + table([*(short.get(d, d) for d in dims), "status", "source", "lower bound",
                     "upper bound (verified)", "bracket gap", "J of DE",
                     "DE gap (certified)", "DE gap (convex bound)", "seconds"], rows)
            + "</details>")
    return body, (fig,), summary


#: above this many points the table lists only the exceptions and the largest DE gaps
TABLE_ALL_MAX = 200


def _table_records(records: list[dict]) -> tuple[list[dict], str]:
    """The rows of the folded table: every point up to :data:`TABLE_ALL_MAX`, else the
    points not certified optimal or infeasible and the 30 largest DE gaps."""
    if len(records) <= TABLE_ALL_MAX:
        return records, "every point"
    keep = {k for k, r in enumerate(records) if r["status"] not in ("optimal", "infeasible")}
    gaps = np.array([r["de_gap"] for r in records], float)
    order = np.argsort(np.where(np.isfinite(gaps), -gaps, np.inf))[:30]
    keep |= {int(k) for k in order if np.isfinite(gaps[k])}
    return ([records[k] for k in sorted(keep)],
            "the points not certified optimal or infeasible, and the 30 largest DE gaps")


def _sizes_text(certified) -> str:
    dims = certified["done"].dims
    return (" x ".join(str(certified.sizes[d]) for d in dims) + " ("
            + ", ".join(str(d) for d in dims) + f"; {int(certified['done'].sum())} points)")
