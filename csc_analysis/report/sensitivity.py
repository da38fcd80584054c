"""Report sections built on sweeps: sensitivity maps, and bounds against DE."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import xarray as xr

from ..model.convergence import gain_independent_rate_floor
from ..model.design import ALL_CONSTRAINTS
from ..scenario import Scenario
from .html import Figure, Section, table
from .maps import (
    AXIS_LABELS,
    MARKER_NAMES,
    MARKS,
    UNMARKED,
    MapSpec,
    caption,
    heatmap,
    marks_text,
    reading,
)


def _fig(ds, spec: MapSpec, out: Path, name: str) -> Figure:
    path = out / "figures" / f"{name}.png"
    heatmap(ds, spec, path)
    text, read = caption(ds, spec.variable, spec.threshold), reading(ds, spec)
    if spec.marks is not None and spec.mark_codes is not None:  # a certified map
        text += (" Markers: " + "; ".join(f"{MARKER_NAMES[MARKS[c][0]]} = {MARKS[c][4]}"
                                          for c in spec.mark_codes)
                 + f"; {spec.unmarked}.")
        read = read.rstrip(".") + ". " + marks_text(ds, spec) + "."
    elif spec.marks is not None:
        text += (" Markers: the certified sub-grid (global solver; its lower bound "
                 "holds for any design at the cell): " + "; ".join(
                     f"{MARKER_NAMES[m[0]]} = {m[4]}" for m in MARKS.values())
                 + f"; {UNMARKED}.")
        read = read.rstrip(".") + ". " + marks_text(ds, spec)
        if "main_design_certified_gap" in ds:
            g = ds["main_design_certified_gap"].values
            c = ds["gap"].values
            ok = np.isfinite(g)
            if ok.any():
                read += (f"; at the certified cells with a feasible design this map's DE "
                         f"design is within {np.max(g[ok]):.2e} of J* (certified), where the "
                         f"convex bound gives {np.min(c[ok]):.1%} to {np.max(c[ok]):.1%}")
        read += "."
    return Figure(f"figures/{name}.png", text, read)


def _share(mask) -> str:
    m = np.asarray(mask, dtype=bool)
    return f"{int(m.sum())} of {m.size}"


def maps_section(main: xr.Dataset, extra: list[tuple[str, xr.Dataset]], sc: Scenario,
                 out: Path, thresholds: dict[str, float], *, progress: bool = False,
                 certified: xr.Dataset | None = None) -> Section:
    """Heatmaps over (rho, D_c,max) for each r, and over the other pairs of ``extra``; a
    progress bar ("maps: figures") on stderr while they are drawn. ``certified``: the
    certified sub-grid (:mod:`.certified_grid`), marked on the gap map."""
    import sys

    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    rho, dmax, bits = "control.rho", "network.d_max_s", "sensing.bits"
    opt = certified_maps(main, certified, dmax, rho, bits)
    jobs = [
        (main, MapSpec("binding", dmax, rho, bits, title="Feasible region of P1 and the "
                       "binding constraint"), "feasible_rho_dmax"),
        (main, MapSpec("packet_loss", dmax, rho, bits, threshold=thresholds["packet_loss"],
                       title="Packet loss eps_c of the design"), "loss_rho_dmax"),
        opt["cost_job"],
        (main, MapSpec("ms_rate", dmax, rho, bits, threshold=thresholds["rate"],
                       title="Exact mean-square rate of the DE design"), "msrate_rho_dmax"),
        (main, MapSpec("best_rate_upper", dmax, rho, bits, threshold=thresholds["rate"],
                       title="Certified best mean-square rate at the design's loss"),
         "bestrate_rho_dmax"),
        (main, MapSpec("conservatism", dmax, rho, bits, threshold=1.0, title="Theorem 4's "
                       "bound / exact mean-square rate"), "conservatism_rho_dmax"),
    ]
    jobs += opt["jobs"]
    if np.isfinite(main["gap"].values).any():
        gap_ds, marks = main, None
        if certified is not None and "certified_status" in certified:
            from .certified_grid import certified_marks, main_design_gap

            gap_ds = main.assign(certified_mark=certified_marks(main, certified),
                                 main_design_certified_gap=(main["cost"].dims,
                                                            main_design_gap(main, certified)))
            marks = "certified_mark"
        jobs.append((gap_ds, MapSpec("gap", dmax, rho, bits, threshold=thresholds["gap"],
                                     title="Certified DE gap (J - convex lower bound)/J",
                                     marks=marks), "gap_rho_dmax"))
    for name, ds in extra:
        x, y = ds["done"].dims[:2]
        jobs += [
            (ds, MapSpec("binding", x, y, title=f"P1 feasibility over "
                         f"({AXIS_LABELS.get(x, x)}, {AXIS_LABELS.get(y, y)})"),
             f"feasible_{name}"),
            (ds, MapSpec("packet_loss", x, y, threshold=thresholds["packet_loss"],
                         title="Packet loss eps_c"), f"loss_{name}"),
            (ds, MapSpec("ms_rate", x, y, threshold=thresholds["rate"],
                         title="Exact mean-square rate of the design"), f"msrate_{name}"),
            (ds, MapSpec("cost", x, y, log=True, clip_outliers=True,
                         title="J at the DE design, log colour scale"), f"cost_{name}"),
            (ds, MapSpec("conservatism", x, y, threshold=1.0,
                         title="Theorem 4's bound / exact mean-square rate"),
             f"conservatism_{name}")]
        if np.isfinite(ds["gap"].values).any():
            jobs.append((ds, MapSpec("gap", x, y, threshold=thresholds["gap"],
                                     title="Certified DE gap"), f"gap_{name}"))
    figs = [_fig(ds, spec, out, name) for ds, spec, name in
            tqdm(jobs, desc="maps: figures", unit="figure", file=sys.stderr,
                 disable=not progress, dynamic_ncols=True)]
    feas = main["feasible"].values > 0.5
    rhos = main[rho].values
    by_rho = [(float(r), float(feas[i].mean())) for i, r in enumerate(rhos)]
    never = [r for r, f in by_rho if f == 0]
    always = [r for r, f in by_rho if f == 1]
    eps = main["packet_loss"].values
    floor = gain_independent_rate_floor(
        sc.control.initial_state, float(np.nanmin(eps)), sc.plant.a_tilde, sc.plant.b_tilde,
        sc.weights.p)
    f1 = (f"DE found a feasible design at {_share(feas)} grid points. "
          + (f"At rho = {', '.join(f'{r:g}' for r in never)} no point is feasible, consistent "
             f"with Theorem 4's gain-independent floor of {float(floor):.4f} at X_0 (even at the "
             f"smallest loss of the grid). " if never else "")
          + (f"At rho = {', '.join(f'{r:g}' for r in always)} every point is feasible." if
             always else ""))
    d = main[dmax].values
    lo_i, hi_i = int(np.argmin(d)), int(np.argmax(d))
    e_lo = float(np.nanmean(main["packet_loss"].isel({dmax: lo_i}).values))
    e_hi = float(np.nanmean(main["packet_loss"].isel({dmax: hi_i}).values))
    f2 = (f"The loss falls from eps_c = {e_lo:.3f} at D_c,max = {d[lo_i]:g} s to {e_hi:.3f} at "
          f"{d[hi_i]:g} s (mean over rho and r); it never drops below "
          f"{float(np.nanmin(eps)):.3f} on this grid.")
    ms = main["ms_rate"].values
    unstable = feas & (ms >= 1)
    codes = main["binding"].values[feas].astype(int)
    top = np.bincount(codes, minlength=len(ALL_CONSTRAINTS)) if codes.size else None
    f3 = (f"{_share(unstable[feas])} feasible designs are NOT mean-square stable (exact rate "
          f">= 1): P1 asks for a one-step decrease at X_0, not for stability."
          + (f" The tightest constraint at feasible points is most often "
             f"{ALL_CONSTRAINTS[int(np.argmax(top))]}." if top is not None else ""))
    edge = [(float(r), float(np.min(d[np.flatnonzero(feas[i].any(axis=-1))])))
            for i, r in enumerate(rhos) if feas[i].any()]
    h1 = (f"DE finds a feasible design of P1 at {_share(feas)} points of the "
          f"{'x'.join(str(main.sizes[k]) for k in (rho, dmax, bits))} (rho, D_c,max, r) grid"
          + (f", none below rho = {min(r for r, _ in edge):g}" if edge else "") + ".")
    h2 = (f"{_share(unstable[feas])} feasible designs are not mean-square stable (exact rate "
          f">= 1): P1's Theorem 4 constraint at X_0 does not imply stability.")
    heads = [(h1, "fig-feasible_rho_dmax")]
    findings = [f1, f2, f3]
    if opt["headline"]:
        heads.append((opt["headline"], "fig-degap_rho_dmax"))
        findings.append(opt["headline"])
    heads.append((h2, "fig-msrate_rho_dmax"))
    return Section("maps", "Sensitivity maps of rho, D_c,max and r", tuple(findings),
                   figures=tuple(figs), seconds=time.perf_counter() - t0,
                   data={"feasible_share": float(feas.mean()),
                         "unstable_feasible": int(unstable.sum()),
                         "certified": opt["summary"], "headlines": heads})


#: attributes of the maps' derived variables (units, kind, description)
_OPTIMUM_ATTRS = {"units": "1", "kind": "bound", "long_name": (
    "J of the certified optimum's verified design: the better of the DE design and the "
    "certificate's incumbents, re-evaluated at the cell (an upper bound on J*, within the "
    "certified gap of it where the cell is certified optimal; DE's own J at cells without a "
    "certificate)")}
_DE_GAP_ATTRS = {"units": "1", "kind": "bound", "long_name": (
    "the DE design's certified gap (J_DE - certified lower bound) / J_DE: an upper bound on "
    "how far the heuristic's design is above the optimum")}


def certified_maps(main: xr.Dataset, certified: xr.Dataset | None, dmax: str, rho: str,
                   bits: str) -> dict:
    """The cost map of the optimum and the DE gap map (issue: certified maps).

    Returns ``cost_job`` (the cost map: the certified optimum's verified design where a
    certificate ran, else DE's J, masked where neither has a feasible design, its colour
    scale clipped to the robust extent with the outliers marked), ``jobs`` (the DE gap
    map, when there is a certificate) , ``summary`` (largest and median DE gap, counts)
    and ``headline`` (a sentence, or '')."""
    from .certified_grid import on_main_grid

    title = "J at the DE design (upper bound on J*), log colour scale"
    if certified is None or "certified_status" not in certified:
        spec = MapSpec("cost", dmax, rho, bits, log=True, clip_outliers=True, title=title)
        return {"cost_job": (main, spec, "cost_rho_dmax"), "jobs": [], "summary": None,
                "headline": ""}
    dims = main["cost"].dims
    up = on_main_grid(main, certified, "certified_upper_bound").transpose(*dims).values
    lo = on_main_grid(main, certified, "certified_lower_bound").transpose(*dims).values
    st = on_main_grid(main, certified, "certified_status").transpose(*dims)
    cost = main["cost"].values
    de_feas = main["feasible"].values > 0.5
    has_up = np.isfinite(up)
    best = np.where(has_up, np.fmin(up, np.where(de_feas, cost, np.inf)), cost)
    with np.errstate(divide="ignore", invalid="ignore"):
        de_gap = np.where(de_feas & np.isfinite(lo), (cost - lo) / cost, np.nan)
    whole = bool(np.isfinite(st.values[main["done"].values]).all())
    codes = (2, 3) if whole else None
    unmarked = ("unmarked: certified optimal or infeasible" if whole else
                "unmarked: not certified (DE's J)")
    ds = main.assign(optimum_cost=(dims, best, _OPTIMUM_ATTRS),
                     feasible=(dims, (de_feas | has_up).astype(float),
                               main["feasible"].attrs),
                     certified_mark=st, de_certified_gap=(dims, de_gap, _DE_GAP_ATTRS))
    cost_spec = MapSpec("optimum_cost", dmax, rho, bits, log=True, clip_outliers=True,
                        marks="certified_mark", mark_codes=codes, unmarked=unmarked,
                        title="J of the certified optimum's verified design, log colour "
                              "scale")
    gap_ds = ds.assign(feasible=main["feasible"])  # the DE gap exists where DE is feasible
    gap_spec = MapSpec("de_certified_gap", dmax, rho, bits, log=True, threshold=0.01,
                       outline_above=0.01, marks="certified_mark", mark_codes=codes,
                       unmarked=unmarked, title="DE design's certified gap (J_DE - lower)/"
                                                "J_DE, log colour scale")
    g = de_gap[np.isfinite(de_gap)]
    stv = st.values[np.isfinite(st.values)].astype(int)
    from ..bounds.global_opt import STATUSES

    counts = {s: int(np.sum(stv == k)) for k, s in enumerate(STATUSES)}
    summary = {"cells": int(np.isfinite(st.values).sum()), "counts": counts,
               "whole_grid": whole, "de_designs": int(g.size),
               "max_de_gap": float(g.max()) if g.size else float("nan"),
               "median_de_gap": float(np.median(g)) if g.size else float("nan"),
               "above_1pct": int(np.sum(g > 0.01))}
    headline = ""
    if g.size:
        where = "every" if whole else f"{summary['cells']} certified"
        headline = (f"Against the certified optimum at {where} point of the grid, the DE "
                    f"design is at most {summary['max_de_gap']:.2%} above it (median "
                    f"{summary['median_de_gap']:.2%}); {summary['above_1pct']} of {g.size} "
                    f"feasible DE designs are more than 1 % off, and {counts['time_limit']} "
                    f"points stopped on the time limit (valid, wider brackets).")
    return {"cost_job": (ds, cost_spec, "cost_rho_dmax"),
            "jobs": [(gap_ds, gap_spec, "degap_rho_dmax")], "summary": summary,
            "headline": headline}


def bounds_section(main: xr.Dataset, out: Path) -> Section:
    """DE designs against certified bounds: rates, tolerable loss, lower bound and gap."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = time.perf_counter()
    ms = main["ms_rate"].values.ravel()
    best = main["best_rate_upper"].values.ravel()
    best_lo = main["best_rate_lower"].values.ravel()
    eps = main["packet_loss"].values.ravel()
    feas = main["feasible"].values.ravel() > 0.5
    if not np.isfinite(best).any():
        return Section("bounds", "Bounds against DE", available=False,
                       missing="no certified best rate at any point of the sweep (bounds "
                               "off, or no gain's certificate was verified)",
                       seconds=time.perf_counter() - t0)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    ax = axes[0]
    ax.scatter(eps[feas], ms[feas], s=14, label="DE design, feasible (exact)")
    ax.scatter(eps[~feas], ms[~feas], s=14, marker="x", label="DE design, infeasible (exact)")
    order = np.argsort(eps)
    ax.plot(eps[order], best[order], "k-", lw=1.2, label="best linear gain (certified bound)")
    ax.axhline(1.0, color="r", lw=0.8, ls=":")
    ax.set_yscale("log")
    ax.set_xlabel("packet loss eps_c")
    ax.set_ylabel("mean-square rate")
    ax.legend(fontsize=7)
    ax = axes[1]
    rho = main["control.rho"].values
    tol_lo = main["max_loss_lower"].isel({d: 0 for d in main["max_loss_lower"].dims
                                          if d != "control.rho"}).values
    ax.plot(rho, tol_lo, "o-", label="largest tolerable loss (certified lower end)")
    ax.plot(rho, np.nanmin(main["packet_loss"].values.reshape(rho.size, -1), axis=1), "s--",
            label="smallest design loss on the grid (exact)")
    ax.set_xscale("function", functions=(lambda r: -np.log10(1 - np.minimum(r, 1 - 1e-12)),
                                         lambda t: 1 - 10 ** (-t)))
    ax.set_xticks(rho, [f"{r:g}" for r in rho])
    ax.set_xlabel("rho")
    ax.set_ylabel("loss")
    ax.legend(fontsize=7)
    path = out / "figures" / "bounds_vs_de.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    figs = [Figure("figures/bounds_vs_de.png",
                   "Left: exact mean-square rate of each DE design (exact) against the "
                   "certified best rate over all static gains at the same loss (a bound: the "
                   "upper end of the LMI bisection, achieved by a gain whose certificate was "
                   "re-checked). Right: the largest loss at which some gain reaches mean-square "
                   "rate rho (certified lower end, a bound) against the smallest loss the "
                   "designs reach (exact).")]
    ok = np.isfinite(best) & np.isfinite(ms)
    excess = ms[ok] / best[ok]
    stabilisable = ok & (best < 1)
    f1 = (f"Over {int(ok.sum())} points the DE design's exact rate is {np.median(excess):.3g} "
          f"times (median; max {excess.max():.3g}) the certified best rate over all linear "
          f"gains at the same loss.")
    f2 = (f"A mean-square stabilising gain exists (certified rate < 1) at "
          f"{_share(stabilisable[ok])} points, yet the DE design is stable at only "
          f"{_share(ms[stabilisable] < 1)} of those.")
    tol_txt = ", ".join(f"{r:g}: {t:.3f}" for r, t in zip(rho, tol_lo, strict=True)
                        if np.isfinite(t))
    f3 = (f"The largest loss at which any static gain reaches rate rho is (rho: loss) "
          f"{tol_txt}; the designs' losses start at {float(np.nanmin(eps)):.3f}.")
    if np.isfinite(best_lo).any() and np.nanmax(best - best_lo) > 1e-3:
        f3 += (f" (The LMI bracket stayed wider than 1e-3 at "
               f"{int(np.sum((best - best_lo) > 1e-3))} points; the upper end is the certified "
               f"one.)")
    gap = main["gap"].values.ravel()
    if np.isfinite(gap).any():
        g = gap[np.isfinite(gap) & feas]
        f3 += (f" The certified relative gap of feasible DE designs to the lower bound on J* "
               f"is at most {g.max():.3g} (median {np.median(g):.3g}).") if g.size else ""
        body = ""
    else:
        body = ("<p class='missing'>Lower bound and DE gap: no finite lower bound on J* at "
                "any point of the sweep (bounds off, P1 certified infeasible, or the "
                "relaxation's status unknown).</p>")
    def med(v, r):
        x = main[v].sel({"control.rho": r}).values
        x = x[np.isfinite(x)]
        return float(np.median(x)) if x.size else float("nan")

    rows = [[f"{float(r):g}", f"{med('ms_rate', r):.4g}", f"{med('best_rate_upper', r):.4g}",
             f"{med('conservatism', r):.4g}", f"{med('theorem4_worst_direction', r):.4g}",
             f"{med('gap', r):.3g}"] for r in rho]
    body += "<div id='bounds-table'></div>"
    body += table(["rho", "median exact rate of DE design (exact)",
                   "median certified best rate (bound)",
                   "median Theorem 4 bound at X^ / exact rate (exact ratio)",
                   "median Theorem 4 bound, worst of 256 directions (bound)",
                   "median certified DE gap (bound)"], rows)
    heads = [(f"The DE designs' exact mean-square rate is a median {np.median(excess):.3g} "
              f"times the certified best rate any static gain reaches at the same loss.",
              "fig-bounds_vs_de")]
    if np.isfinite(gap).any() and (np.isfinite(gap) & feas).any():
        g = gap[np.isfinite(gap) & feas]
        heads.append((f"The certified optimality gap of feasible DE designs is at most "
                      f"{g.max():.3g} (median {np.median(g):.3g}); {int(np.sum(g < 0.01))} of "
                      f"{g.size} are certified within 1 %.", "bounds-table"))
    return Section("bounds", "Bounds against DE", (f1, f2, f3), body, tuple(figs),
                   seconds=time.perf_counter() - t0, data={"headlines": heads})
