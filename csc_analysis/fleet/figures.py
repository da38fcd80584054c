"""Figures of a fleet allocation (matplotlib, Agg): bandwidth against SNR, the price
iterations, the cost distribution against the baselines."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    if not os.environ.get("MPLBACKEND"):  # keep a chosen backend (a notebook's inline one)
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def bandwidth_vs_snr(res, path: str | Path) -> Path:
    """Each loop's total W_i (and its least need) against its uplink SNR [dB]."""
    plt = _plt()
    f = res.fleet
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    ok = res.w > 0
    ax.scatter(f.snr_u_db[ok], res.w[ok] / 1e6, s=12, label="allocated $W_i$")
    ax.scatter(f.snr_u_db, res.w_need / 1e6, s=8, marker="x", color="0.5",
               label="least servable total")
    ax.axhline(f.total_bandwidth_hz / f.n_loops / 1e6, color="C3", lw=1, ls="--",
               label="equal share $W_0/N$")
    ax.set_yscale("log")
    ax.set_xlabel("uplink SNR [dB]")
    ax.set_ylabel("bandwidth [MHz]")
    ax.set_title(f"{f.name}: {f.n_loops} loops, $W_0$ = {f.total_bandwidth_hz / 1e6:g} MHz")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def price_iterations(res, path: str | Path) -> Path:
    """The search for the dual's maximiser: lambda and the dual value g(lambda) at every price
    evaluated (:func:`~.allocate.maximise_dual`: several prices per round trip)."""
    plt = _plt()
    h = res.allocation.history
    h = h[h[:, 0] > 0] if np.any(h[:, 0] > 0) else h  # lambda = 0 has no place on a log axis
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(8.4, 3.6))
    a1.semilogy(np.arange(len(h)), np.maximum(h[:, 0], 1e-300), ".-")
    a1.set_xlabel("price evaluated")
    a1.set_ylabel("price $\\lambda$ [cost/Hz]")
    g = h[:, 1]
    rel = (res.allocation.upper - g) / res.allocation.upper
    a2.semilogy(np.arange(len(h)), np.clip(rel, 1e-8, None), ".-")
    a2.axhline(res.allocation.gap, color="C3", ls="--", lw=1, label="final certified gap")
    a2.set_xlabel("price evaluated")
    a2.set_ylabel("(upper - g($\\lambda$)) / upper")
    a2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def cost_distribution(res, path: str | Path) -> Path:
    """Per-loop cost of the allocation and of the baselines (finite ones), as histograms."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    series = {"allocation": res.cost}
    for k, v in res.baselines.items():
        if "costs" in v:
            series[k] = np.asarray(v["costs"])
    fin = np.concatenate([c[np.isfinite(c)] for c in series.values()])
    bins = np.geomspace(fin.min(), fin.max() * 1.0001, 30) if fin.size else 10
    for k, c in series.items():
        bad = int(np.sum(~np.isfinite(c)))
        ax.hist(c[np.isfinite(c)], bins=bins, histtype="step", lw=1.4,
                label=f"{k} ({bad} unstable)" if bad else k)
    ax.set_xscale("log")
    ax.set_xlabel("expected cost $x_0'P x_0$ of the loop")
    ax.set_ylabel("loops")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
