"""The certified sub-grid: a second, small sweep with SCIP's certificate at every point.

:func:`subgrid_axes` takes every :data:`SUBGRID_STEP`-th value of the main grid's axes
(counted from the last value, so the grid's corner at the largest rho and D_c,max is in)
and every value of ``sensing.bits``; :func:`run_certified_subgrid` sweeps it with
``sweep.certify`` on (gap :data:`SUBGRID_GAP`, a time limit per point of
:data:`TIME_LIMIT_FULL_S` or, in fast mode, :data:`TIME_LIMIT_FAST_S`) through the same
runner and executor as the main sweep (:func:`~csc_analysis.sweep.run_sweep`: in-process,
a local Dask cluster or a scheduler), resumable in its own store. The sub-grid's DE designs
are runs of the same algorithm with the sub-grid's own point seeds; the certified lower
bound does not depend on the design, so it also bounds the main map's designs at the same
cells (:func:`certified_marks`).

:func:`subgrid_records` turns the store into one record per point (the bracket [lower,
upper] on J*, the DE design's certified gap, the convex bound's gap of the same design, the
time), :func:`subgrid_summary` counts them, :func:`subgrid_reading` says it in one sentence
and :func:`subgrid_figure` draws it. The report's certification section and notebook 03
use these functions.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import xarray as xr

from ..bounds.global_opt import STATUSES
from ..scenario import Scenario

SUBGRID_STEP = 4
SUBGRID_GAP = 1e-3
TIME_LIMIT_FULL_S = 5.0
TIME_LIMIT_FAST_S = 2.0
#: axes kept whole in the sub-grid
KEEP_WHOLE = ("sensing.bits",)


def subgrid_axes(main_axes: dict, step: int = SUBGRID_STEP) -> dict:
    """Every ``step``-th value of each axis of ``main_axes`` (lists of values), counted
    back from the last one, except :data:`KEEP_WHOLE` (every value)."""
    from ..validation import check_positive_int

    step = check_positive_int("step", step)
    out = {}
    for name, values in main_axes.items():
        vals = list(values)
        out[name] = vals if name in KEEP_WHOLE else vals[::-1][::step][::-1]
    return out


def subgrid_options(fast: bool) -> dict:
    """The sub-grid's ``[sweep]`` options: DE designs, no LMI bounds, certification on."""
    return {"name": "report-certified", "chunk_size": 4 if fast else 8, "bounds": False,
            "certify": True, "certify_gap": SUBGRID_GAP, "certify_solver": "auto",
            "certify_time_limit_s": TIME_LIMIT_FAST_S if fast else TIME_LIMIT_FULL_S}


def run_certified_subgrid(main_axes: dict, scenario: Scenario, store: str | Path, *,
                          fast: bool = False, step: int = SUBGRID_STEP,
                          workers: int | None = None, scheduler: str | None = None,
                          progress: bool = False):
    """Sweep the sub-grid of ``main_axes`` with certification (module docstring); returns
    the :class:`~csc_analysis.sweep.runner.SweepRun`."""
    from ..sweep import make_grid, run_sweep

    grid = make_grid(subgrid_axes(main_axes, step), scenario, subgrid_options(fast))
    return run_sweep(grid, store, workers=workers, scheduler=scheduler, progress=progress)


def _at(main: xr.Dataset | None, var: str, coords: dict) -> float:
    if main is None or var not in main:
        return float("nan")
    try:
        return float(main[var].sel(coords).values)
    except KeyError:
        return float("nan")


def subgrid_records(cert: xr.Dataset, main: xr.Dataset | None = None) -> list[dict]:
    """One dict per computed point of the certified sweep ``cert``: its coordinates
    (``coords``), ``status``, ``source`` (how the bracket was obtained,
    :data:`~csc_analysis.bounds.grid_certify.SOURCES`), ``lower``, ``upper`` (the
    certified bracket on J*), ``bracket_gap`` (upper - lower)/upper, ``de_cost`` and
    ``de_gap`` (the sweep's DE design and its certified gap; NaN where infeasible),
    ``convex_gap`` (the same design against the main sweep's convex lower bound at the same
    cell, when ``main`` has it), ``seconds`` (the certificate's wall time at the point)."""
    from ..bounds.grid_certify import SOURCES

    dims = list(cert["done"].dims)
    done = cert["done"].values.astype(bool)
    idx = np.argwhere(done)
    coord_vals = [cert[d].values for d in dims]
    get = lambda v: cert[v].values[done] if v in cert else np.full(idx.shape[0], np.nan)  # noqa: E731
    lo, up = get("certified_lower_bound"), get("certified_upper_bound")
    feas, cost = get("feasible") > 0.5, get("cost")
    status, src = get("certified_status"), get("certified_source")
    de_gap, sec = get("certified_gap"), get("certify_seconds")
    lb = None
    if main is not None and "lower_bound" in main:
        lb = main["lower_bound"].reindex({d: cert[d].values for d in dims}).transpose(
            *dims).values[done]
    out = []
    for k, ix in enumerate(idx):
        coords = {d: coord_vals[j][ix[j]].item() for j, d in enumerate(dims)}
        c = float(cost[k]) if feas[k] else float("nan")
        lbk = float(lb[k]) if lb is not None else float("nan")
        out.append({
            "coords": coords, "status": STATUSES[int(status[k])],
            "source": SOURCES[int(src[k])] if np.isfinite(src[k]) else "",
            "lower": float(lo[k]), "upper": float(up[k]),
            "bracket_gap": (float(up[k]) - float(lo[k])) / float(up[k])
            if np.isfinite(up[k]) and np.isfinite(lo[k]) and up[k] > 0 else float("nan"),
            "de_cost": c, "de_gap": float(de_gap[k]),
            "convex_gap": (c - lbk) / c if feas[k] and np.isfinite(lbk) else float("nan"),
            "seconds": float(sec[k])})
    return out


def subgrid_summary(records: list[dict]) -> dict:
    """Counts by status, the worst and median certified DE gap (feasible points with a
    finite bound), the worst convex-bound gap there, and the time per point."""
    st = [r["status"] for r in records]
    de = np.array([r["de_gap"] for r in records], float)
    conv = np.array([r["convex_gap"] for r in records], float)
    ran = [r.get("source", "direct") == "direct" for r in records]
    sec = np.array([r["seconds"] for r, x in zip(records, ran, strict=True) if x], float)
    ok = np.isfinite(de)
    worst = int(np.argmax(np.where(ok, de, -np.inf))) if ok.any() else None
    return {"points": len(records), "counts": {s: st.count(s) for s in STATUSES},
            "feasible_designs": int(ok.sum()),
            "worst_de_gap": float(de[worst]) if worst is not None else float("nan"),
            "worst_at": records[worst]["coords"] if worst is not None else None,
            "median_de_gap": float(np.median(de[ok])) if ok.any() else float("nan"),
            "worst_convex_gap": float(np.nanmax(conv[ok])) if np.isfinite(conv[ok]).any()
            else float("nan"),
            "certificates": int(sum(ran)),
            "sources": {s: sum(r.get("source") == s for r in records)
                        for s in ("direct", "propagated", "analytic")},
            "median_seconds": float(np.median(sec)) if sec.size else float("nan"),
            "max_seconds": float(np.max(sec)) if sec.size else float("nan"),
            "total_seconds": float(np.sum(sec))}


def _coords_text(coords: dict | None) -> str:
    if not coords:
        return ""
    short = {"control.rho": "rho", "network.d_max_s": "D_c,max", "sensing.bits": "r"}
    return ", ".join(f"{short.get(k, k)} = {v:g}" + (" s" if k == "network.d_max_s" else "")
                     for k, v in coords.items())


def subgrid_reading(summary: dict, gap: float = SUBGRID_GAP) -> str:
    """One sentence computed from :func:`subgrid_summary`."""
    c = summary["counts"]
    text = (f"Of the {summary['points']} certified points, {c['optimal']} are certified "
            f"optimal to a gap of {gap:g}, {c['infeasible']} certified infeasible, "
            f"{c['time_limit']} stopped on the time limit and {c['error']} failed")
    if summary["feasible_designs"]:
        text += (f"; at the {summary['feasible_designs']} points with a feasible DE design "
                 f"its certified gap is at most {summary['worst_de_gap']:.2e} (at "
                 f"{_coords_text(summary['worst_at'])}; median "
                 f"{summary['median_de_gap']:.2e})")
        if np.isfinite(summary["worst_convex_gap"]):
            text += (f", where the convex bound alone leaves up to "
                     f"{summary['worst_convex_gap']:.1%}")
    ran = summary.get("certificates")
    per = f" at the {ran} points where one ran" if ran is not None else " per point"
    src = summary.get("sources")
    if src and (src["propagated"] or src["analytic"]):
        text += (f"; {src['propagated']} brackets came from their line of rho without a "
                 f"solver run and {src['analytic']} infeasibility certificates from Theorem 4's "
                 f"floor or the bandwidth part")
    return text + (f"; the certificate took a median {summary['median_seconds']:.2f} s{per} "
                   f"(max {summary['max_seconds']:.2f} s).")


def subgrid_figure(records: list[dict], path: str | Path | None = None,
                   time_limit_s: float | None = None, gap: float | None = None):
    """Left: per point, the DE design's certified gap, the certified bracket's own gap and
    the convex bound's gap (log scale; points without a feasible design are left out).
    Right: the certificate's time per point by status. Points are grouped by the last axis
    (r), in C order within a group. Colours and markers: Okabe-Ito, told apart by shape
    too. ``gap``: the requested gap, drawn as a dotted line."""
    import matplotlib

    if not os.environ.get("MPLBACKEND"):  # keep a chosen backend (a notebook's inline one)
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .maps import OKABE_ITO

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    last = list(records[0]["coords"])[-1] if records else None
    order = sorted(range(len(records)), key=lambda k: (records[k]["coords"][last], k))
    records = [records[k] for k in order]
    idx = np.arange(len(records))
    groups = [r["coords"][last] for r in records] if records else []
    get = lambda k: np.array([r[k] for r in records], float)  # noqa: E731
    ax = axes[0]
    floor = 1e-12  # a gap of 0 (upper == lower) is drawn at the axis floor
    for key, marker, colour, label in (
            ("convex_gap", "x", OKABE_ITO[4], "convex bound's gap (J - LB)/J"),
            ("de_gap", "o", OKABE_ITO[3], "DE design's certified gap (J - lower)/J"),
            ("bracket_gap", "s", OKABE_ITO[0], "certified bracket (upper - lower)/upper")):
        v = get(key)
        ok = np.isfinite(v) & np.isfinite(get("de_cost"))
        if ok.any():
            style = ({"facecolors": "none", "edgecolors": colour} if marker == "s" else
                     {"color": colour})
            ax.scatter(idx[ok], np.maximum(v[ok], floor), marker=marker, s=16, label=label,
                       zorder=3, **style)
    if gap is not None:
        ax.axhline(gap, color="k", lw=0.8, ls=":", label=f"requested gap {gap:g}")
    ax.set_yscale("log")
    ax.set_ylabel("relative gap [1]")
    ax.legend(fontsize=7)
    ax = axes[1]
    sec = get("seconds")
    style = {"optimal": "o", "infeasible": "X", "time_limit": "^", "error": "s"}
    for status, colour in zip(STATUSES, OKABE_ITO, strict=False):
        sel = np.array([r["status"] == status for r in records], bool)
        if sel.any():
            ax.scatter(idx[sel], sec[sel], marker=style[status], s=16, color=colour,
                       label=status.replace("_", " "))
    if time_limit_s is not None:
        ax.axhline(time_limit_s, color="k", lw=0.8, ls=":",
                   label=f"branch-and-bound time limit {time_limit_s:g} s")
    ax.set_yscale("log")
    ax.set_ylabel("certificate wall time [s]")
    ax.legend(fontsize=7)
    from .maps import AXIS_LABELS

    name = AXIS_LABELS.get(last, str(last)).split(" [")[0]
    for ax in axes:  # one band of points per value of the last axis
        values = list(dict.fromkeys(groups))
        centres, edges = [], []
        for v in values:
            at = np.flatnonzero(np.array(groups) == v)
            centres.append(float(at.mean()))
            edges.append(at[-1] + 0.5)
        for e in edges[:-1]:
            ax.axvline(e, color="0.7", lw=0.6)
        ax.set_xticks(centres, [f"{name} = {v:g}" for v in values])
        ax.set_xlabel("sub-grid points, grouped by " + name + " (C order over the others)")
    if path is not None:
        fig.savefig(path, dpi=90)
        plt.close(fig)
    return fig


def on_main_grid(main: xr.Dataset, cert: xr.Dataset, variable: str) -> xr.DataArray:
    """A variable of the certified sweep placed on the main sweep's grid (NaN at cells the
    sub-grid does not hold or has not computed)."""
    var = cert[variable].where(cert["done"])
    return var.reindex({d: main[d].values for d in var.dims})


def certified_marks(main: xr.Dataset, cert: xr.Dataset) -> xr.DataArray:
    """The certified sweep's status codes on the main grid, for
    :attr:`~.maps.MapSpec.marks`."""
    return on_main_grid(main, cert, "certified_status")


def main_design_gap(main: xr.Dataset, cert: xr.Dataset) -> np.ndarray:
    """At the sub-grid's cells, the main sweep's own design's certified gap
    (J_main - certified lower)/J_main (the lower bound holds for any design), at feasible
    main designs with a finite bound; NaN elsewhere. Same shape as ``main["cost"]``."""
    lower = on_main_grid(main, cert, "certified_lower_bound").transpose(*main["cost"].dims)
    cost = main["cost"].values
    ok = (main["feasible"].values > 0.5) & np.isfinite(lower.values)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ok, (cost - lower.values) / cost, np.nan)
