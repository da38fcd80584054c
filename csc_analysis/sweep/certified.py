"""What a certified sweep holds (``sweep.certify``): counts and distributions, for the CLI,
the report and the benchmarks."""

from __future__ import annotations

import numpy as np
import xarray as xr


def certify_summary(ds: xr.Dataset) -> dict:
    """Counts by status and by source, the per-point certificate time (points where a
    certificate ran: median, 90 % quantile, max, sum [s]) and the DE design's certified gap
    (largest and median over the feasible designs with a finite bound); empty without
    ``certified_status``."""
    if "certified_status" not in ds:
        return {}
    from ..bounds.global_opt import STATUSES
    from ..bounds.grid_certify import SOURCES

    done = ds["done"].values.astype(bool)
    st = ds["certified_status"].values[done]
    out: dict = {"certified": {s: int(np.sum(st == k)) for k, s in enumerate(STATUSES)}}
    if "certified_source" in ds:
        src = ds["certified_source"].values[done]
        out["sources"] = {s: int(np.sum(src == k)) for k, s in enumerate(SOURCES)}
        ran = src == SOURCES.index("direct")
    else:
        ran = np.ones(st.shape, bool)
    sec = ds["certify_seconds"].values[done][ran]
    sec = sec[np.isfinite(sec)]
    out["certificate_seconds"] = ({"points": int(sec.size), "median": float(np.median(sec)),
                                   "p90": float(np.quantile(sec, 0.9)),
                                   "max": float(sec.max()), "sum": float(sec.sum())}
                                  if sec.size else {"points": 0})
    g = ds["certified_gap"].values[done]
    g = g[np.isfinite(g)]
    out["de_gap"] = ({"designs": int(g.size), "max": float(g.max()),
                      "median": float(np.median(g)), "above_1pct": int(np.sum(g > 0.01))}
                     if g.size else {"designs": 0})
    return out
