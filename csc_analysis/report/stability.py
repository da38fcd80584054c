"""Report section: designs that converge (the three stability conditions of the design problem).

At the headline points of :mod:`csc_analysis.report.certify` (the base scenario and
Theorem 4's binding point rho = 0.995, r = 4; ``--fast``: the base point only) each design
problem of
:mod:`csc_analysis.model.stability` is solved and certified
(:func:`~csc_analysis.experiments.stability_variants.certify_variants`): a table with the
certified bracket, the verified design's exact mean-square rate and its
quantization floor, the certified bracket of what Theorem 4 costs (J*(theorem4) /
J*(mean_square) - 1), and the verified designs simulated side by side
(:func:`~csc_analysis.experiments.stability_variants.simulate_variants`) with subtractive
dither, where the white-noise floor is exact, and with the paper's deterministic quantizer
(its tail level beside the floor in the table). Results are stored in
``OUT/stability/*.json`` and reused by a rerun with the same scenario and settings.
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..experiments.side_by_side import default_options
from ..experiments.stability_variants import (
    LABELS,
    VariantResult,
    certify_variants,
    simulate_variants,
    theorem4_cost,
)
from ..jsonutil import to_jsonable
from ..scenario import Scenario
from .certify import headline_points
from .html import Figure, Section, esc, table

#: time limit of each certificate [s]: full report, --fast
TIME_LIMIT_FULL_S = 30.0
TIME_LIMIT_FAST_S = 6.0


def _num(v, fmt="{:.6g}") -> str:
    return "-" if v is None or not np.isfinite(v) else fmt.format(v)


def _cached_variants(sc: Scenario, store: Path, limit: float) -> dict[str, VariantResult]:
    key = hashlib.sha256(json.dumps(to_jsonable({"scenario": sc.to_dict(), "limit": limit}),
                                    sort_keys=True).encode()).hexdigest()[:16]
    path = store / f"variants-{key}.json"
    if path.exists():
        return {k: VariantResult.from_dict(v) for k, v in json.loads(path.read_text()).items()}
    out = certify_variants(sc, time_limit_s=limit)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(to_jsonable({k: v.to_dict() for k, v in out.items()}),
                              indent=2))
    tmp.replace(path)  # atomic: an interrupted run leaves no half-written result
    return out


def stability_section(sc: Scenario, out: Path, fast: bool, progress: bool, main=None,
                      sweep_kw: dict | None = None) -> Section:
    """The section (module docstring); figures in ``out/figures``, data in
    ``out/stability``. ``main``: the report's main sweep (its grid is swept again for the
    mean_square and both problems, with ``sweep_kw`` for :func:`~csc_analysis.sweep.run_sweep`,
    and mapped beside it); None: the headline points only."""
    from .convergence import side_by_side_caption, side_by_side_figure

    t0 = time.perf_counter()
    limit = TIME_LIMIT_FAST_S if fast else TIME_LIMIT_FULL_S
    out = Path(out)
    store = out / "stability"
    store.mkdir(parents=True, exist_ok=True)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    rows, figures, findings, data, heads = [], [], [], {}, []
    points = headline_points(sc)[:1] if fast else headline_points(sc)  # fast: base point
    for k, (label, point) in enumerate(points):
        if progress:
            print(f"stability variants: {label}", file=sys.stderr, flush=True)
        try:
            variants = _cached_variants(point, store, limit)
        except ImportError as exc:
            return Section("stability", "Designs that converge", available=False,
                           missing=f"the certificates need PySCIPOpt ({exc})",
                           seconds=time.perf_counter() - t0)
        opts = default_options(fast)
        dithered = simulate_variants(point, variants, replace(opts, dither=True))
        plain = simulate_variants(point, variants, opts)
        dithered = replace(dithered, point=label)
        name = f"figures/stability_side_by_side_{k}.png"
        side_by_side_figure(dithered, out / name)
        figures.append(Figure(name, side_by_side_caption(dithered),
                              _reading(variants, dithered, plain)))
        cost = theorem4_cost(variants)
        for st, v in variants.items():
            tail = (plain[LABELS[st]].tail_mean if v.gain is not None else np.nan)
            rows.append([label, LABELS[st], v.status, _num(v.lower), _num(v.upper),
                         _num(v.gap, "{:.1e}"), _num(v.de_cost),
                         _num(v.mean_square_rate, "{:.4f}"),
                         "yes" if v.converges else "NO", _num(v.floor, "{:.4g}"),
                         _num(tail, "{:.4g}"), f"{v.seconds:.1f}"])
        data[label] = {"variants": {st: v.to_dict() for st, v in variants.items()},
                       "theorem4_cost": cost,
                       "side_by_side": [r.to_dict() for r in dithered.runs],
                       "side_by_side_paper_quantizer": [r.to_dict() for r in plain.runs]}
        findings.append(_finding(label, variants, cost))
        findings.append(f"Simulated at the {label} point ({opts.trials} trials x "
                        f"{opts.steps} steps): {figures[-1].reading}")
        if k == 0 and np.isfinite(cost[0]):
            ms = variants["mean_square"]
            span = (f"{cost[0]:+.1%}" if f"{cost[0]:+.1%}" == f"{cost[1]:+.1%}" else
                    f"{cost[0]:+.1%} to {cost[1]:+.1%}")
            heads.append((f"Theorem 4's test costs {span} "
                          f"(certified) at the {label.split(' (')[0]} point and its optimum "
                          f"diverges (rate {variants['theorem4'].mean_square_rate:.3f}); the "
                          f"exact mean-square condition gives a certified optimum that "
                          f"converges (rate {ms.mean_square_rate:.3f}) to its quantization "
                          f"floor.", "stability"))
    body = table(["point", "design problem", "status", "lower bound", "upper bound (verified)",
                  "gap", "J of DE", "mean-square rate", "converges", "floor E[X'QX]",
                  "tail, paper's quantizer", "seconds"], rows)
    body += ("<p class='meta'>Design problems: P1 with Theorem 4's test P1c (as printed), "
             "with the exact condition r(T_K(eps_c)) &lt;= rho instead (mean square), and "
             "with both. Each certified by SCIP (gap 1e-4, time limit "
             f"{esc(limit)} s per problem; derivations/mean_square_design.py: the least loss "
             "stays optimal), every verified design's rate below rho proved by a Lyapunov "
             "matrix (Cholesky). Floor: the stationary E[X'QX] of the loop with white "
             "quantization noise (simulate.floor); the tail is the Monte-Carlo level of the "
             "last 20 % of the steps with the paper's deterministic quantizer.</p>")
    if main is not None:
        runs = run_variant_sweeps(main, sc, out, fast, sweep_kw or {})
        map_figs, summary = variant_maps(main, runs, out)
        figures += map_figs
        map_text = maps_findings(summary)
        findings = findings[:2] + map_text if len(findings) + len(map_text) > 4 else \
            findings + map_text
        data["grid"] = summary
        t = summary["theorem4_cost"]
        c = summary["converging"]
        if np.isfinite(t["median"]):
            heads.append((f"Over the default grid the certified optimum with the exact "
                          f"mean-square condition converges at {c['mean_square'][0]} of its "
                          f"{c['mean_square'][1]} feasible cells, P1's at {c['theorem4'][0]} "
                          f"of {c['theorem4'][1]}; Theorem 4 costs a median "
                          f"{t['median']:+.1%} (from {t['min']:+.1%} to {t['max']:+.1%}).",
                          "fig-theorem4_cost_rho_dmax"))
    data["headlines"] = heads
    return Section("stability", "Designs that converge", findings=tuple(findings), body=body,
                   figures=tuple(figures), seconds=time.perf_counter() - t0, data=data)


def _finding(label: str, variants: dict[str, VariantResult], cost) -> str:
    t4, ms, both = (variants[s] for s in ("theorem4", "mean_square", "both"))
    if not np.isfinite(cost[0]):
        return (f"At the {label} point: P1 {t4.status}, mean square {ms.status}, both "
                f"{both.status} ({t4.reason or ms.reason or both.reason}).")
    both_txt = (f"both conditions together cost {both.upper / t4.lower - 1:+.2%} at most over "
                f"P1's optimum" if np.isfinite(both.upper) else f"both: {both.status}")
    return (f"At the {label} point P1's certified optimum (J* in [{t4.lower:.7g}, "
            f"{t4.upper:.7g}]) has exact mean-square rate {t4.mean_square_rate:.4f}"
            f"{' and diverges' if not t4.converges else ''}; with the exact condition J* is "
            f"in [{ms.lower:.7g}, {ms.upper:.7g}] at rate {ms.mean_square_rate:.4f}: "
            f"Theorem 4 costs {cost[0]:+.2%} to {cost[1]:+.2%}; {both_txt}.")


def _reading(variants, dithered, plain) -> str:
    parts = []
    for st, v in variants.items():
        if v.gain is None:
            continue
        d, p = dithered[LABELS[st]], plain[LABELS[st]]
        if not d.converges:
            parts.append(f"{LABELS[st]} diverges (rate {d.rate:.4f})")
            continue
        if d.model_settle_step is None:  # the model itself is not within 10 % of the floor
            tenfold = np.log(10.0) / -np.log(d.rate) if 0 < d.rate < 1 else np.inf
            parts.append(f"{LABELS[st]} converges but slowly (rate {d.rate:.4f}: the excess "
                         f"over the floor {d.floor:.3g} shrinks tenfold every {tenfold:.0f} "
                         f"steps) and is still at {d.tail_mean:.3g} at the end of the run")
            continue
        parts.append(f"{LABELS[st]} reaches its floor by step {d.model_settle_step} (within "
                     f"10 %), the simulation's level by step {d.settle_step}: "
                     f"{d.tail_mean:.3g} against the floor {d.floor:.3g} with dither, "
                     f"{p.tail_mean / d.floor:.2f} x the floor with the paper's quantizer")
    return "; ".join(parts) + "."


# -- the default grid: the certified optimum of mean_square and both beside P1's -------------

_RATIO_ATTRS = {"units": "1", "kind": "bound", "long_name": (
    "what Theorem 4 costs, J(theorem4) / J(mean_square) - 1, of the two problems' verified "
    "designs at the cell (each an upper bound on its J*, within the certified gap of it where "
    "certified; positive: P1c makes the design dearer)")}
_BOTH_ATTRS = {"units": "1", "kind": "bound", "long_name": (
    "what convergence adds to P1, J(both) / J(theorem4) - 1, of the verified designs at the "
    "cell; J*(both) >= J*(theorem4) always, so negative values are the heuristics' error")}
_MS_ATTRS = {"units": "1", "kind": "bound", "long_name": (
    "J of the mean_square problem's certified optimum (its verified design; an upper bound "
    "on J*, within the certified gap of it)")}


def variant_options(fast: bool, certify: bool, stability: str) -> dict:
    """The ``[sweep]`` options of a variant's sweep over the main grid: DE, the convex
    bounds that hold for it (without the gain branch) and, with ``certify``,
    the certified bracket (bounds.grid_certify, SCIP: Gurobi's model has no mean-square
    block)."""
    from .build import CERTIFY_GAP, CERTIFY_TIME_LIMIT_S

    # no gain branch: mean_square has no P1c for it, and both's lower end on the maps is
    # P1's certified bound at the cell (it bounds both), not the sweep's own
    opts = {"name": f"report-{stability.replace('_', '-')}", "chunk_size": 32,
            "gain_branch_nodes": 0}
    if certify:
        opts |= {"certify": True, "certify_gap": CERTIFY_GAP,
                 "certify_time_limit_s": CERTIFY_TIME_LIMIT_S, "certify_solver": "scip"}
    return opts


def optimum_cost(ds) -> np.ndarray:
    """J of the best verified design at each cell: the certificate's upper end where the
    sweep certified, the DE design's J where it is feasible; inf where neither."""
    cost = np.where(ds["feasible"].values > 0.5, ds["cost"].values, np.inf)
    if "certified_upper_bound" in ds:
        up = ds["certified_upper_bound"].values
        cost = np.fmin(cost, np.where(np.isfinite(up), up, np.inf))
    return cost


def run_variant_sweeps(main, sc: Scenario, out: Path, fast: bool, kw: dict) -> dict:
    """The main grid's axes swept with ``control.stability`` = mean_square (certified) and
    both (DE; its lower end is P1's certified bound at the cell, which bounds it)."""
    from ..sweep import make_grid, run_sweep

    grid = json.loads(main.attrs["grid"])
    axes = {a["name"]: a["values"] for a in grid["axes"]}
    runs = {}
    for st, certify in (("mean_square", True), ("both", False)):
        base = sc.with_overrides({"control.stability": st})
        runs[st] = run_sweep(make_grid(axes, base, variant_options(fast, certify, st)),
                             out / "sweeps" / st, **kw).dataset
    return runs


def variant_maps(main, runs: dict, out: Path) -> tuple[list[Figure], dict]:
    """The maps of the default grid: J*(mean_square), what Theorem 4 costs, what both
    adds; and the summary (shares of converging designs, ranges)."""
    from .maps import MapSpec
    from .sensitivity import _fig

    rho, dmax, bits = "control.rho", "network.d_max_s", "sensing.bits"
    dims = main["cost"].dims
    ms, both = (runs[k].transpose(*dims, ...) for k in ("mean_square", "both"))
    j_t4, j_ms, j_both = optimum_cost(main), optimum_cost(ms), optimum_cost(both)
    ok_ratio = np.isfinite(j_t4) & np.isfinite(j_ms)
    ok_both = np.isfinite(j_t4) & np.isfinite(j_both)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(ok_ratio, j_t4 / j_ms - 1.0, np.nan)
        extra = np.where(ok_both, j_both / j_t4 - 1.0, np.nan)
    ds_ms = ms.assign(ms_optimum_cost=(dims, np.where(np.isfinite(j_ms), j_ms, np.nan),
                                       _MS_ATTRS),
                      feasible=(dims, np.isfinite(j_ms).astype(float)))
    ds_ratio = ms.assign(theorem4_cost=(dims, ratio, _RATIO_ATTRS),
                         feasible=(dims, ok_ratio.astype(float)))
    ds_both = both.assign(both_extra_cost=(dims, extra, _BOTH_ATTRS),
                          feasible=(dims, ok_both.astype(float)))
    figs = [
        _fig(ds_ms, MapSpec("ms_optimum_cost", dmax, rho, bits, log=True, clip_outliers=True,
                            title="J* with the exact mean-square condition (certified "
                                  "optimum's design), log colour scale"),
             out, "ms_optimum_rho_dmax"),
        _fig(ds_ratio, MapSpec("theorem4_cost", dmax, rho, bits, threshold=0.0,
                               title="What Theorem 4 costs: J(theorem4)/J(mean_square) - 1"),
             out, "theorem4_cost_rho_dmax"),
        _fig(ds_both, MapSpec("both_extra_cost", dmax, rho, bits, threshold=0.01,
                              title="What convergence adds to P1: J(both)/J(theorem4) - 1"),
             out, "both_extra_rho_dmax"),
    ]

    def converging(ds, cost):
        has = np.isfinite(cost)
        rate = ds["ms_rate"].values
        return int(np.sum(has & (rate < 1.0))), int(np.sum(has))

    r = ratio[np.isfinite(ratio)]
    e = extra[np.isfinite(extra)]
    cert = ms["certified_status"].values if "certified_status" in ms else np.array([])
    summary = {
        "cells": int(ratio.size),
        "converging": {"theorem4": converging(main, j_t4),
                       "mean_square": converging(ms, j_ms), "both": converging(both, j_both)},
        "theorem4_cost": {"min": float(r.min()) if r.size else np.nan,
                          "median": float(np.median(r)) if r.size else np.nan,
                          "max": float(r.max()) if r.size else np.nan,
                          "negative": int(np.sum(r < 0))},
        "both_extra": {"median": float(np.median(e)) if e.size else np.nan,
                       "max": float(e.max()) if e.size else np.nan},
        "mean_square_certified": {"optimal": int(np.sum(cert == 0)),
                                  "time_limit": int(np.sum(cert == 2)),
                                  "infeasible": int(np.sum(cert == 1)),
                                  "error": int(np.sum(cert == 3))},
        "mean_square_feasible": int(np.isfinite(j_ms).sum()),
        "theorem4_feasible": int(np.isfinite(j_t4).sum()),
    }
    return figs, summary


def maps_findings(s: dict) -> list[str]:
    """Sentences from :func:`variant_maps`' summary."""
    c, t = s["converging"], s["theorem4_cost"]
    out = [f"Over the default grid ({s['cells']} cells) the exact mean-square condition is "
           f"feasible at {s['mean_square_feasible']} cells (certified: "
           f"{s['mean_square_certified']['optimal']} optimal, "
           f"{s['mean_square_certified']['time_limit']} on the time limit), P1 at "
           f"{s['theorem4_feasible']}; the designs converge at {c['theorem4'][0]} of "
           f"{c['theorem4'][1]} P1 cells, {c['mean_square'][0]} of {c['mean_square'][1]} "
           f"mean-square cells and {c['both'][0]} of {c['both'][1]} cells of both."]
    if np.isfinite(t["median"]):
        out.append(f"Where both are feasible, Theorem 4 costs {t['min']:+.1%} to "
                   f"{t['max']:+.1%} (median {t['median']:+.1%}; negative at "
                   f"{t['negative']} cells); adding convergence to P1 costs a median "
                   f"{s['both_extra']['median']:+.2%} (at most {s['both_extra']['max']:+.2%}).")
    return out
