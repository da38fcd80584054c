"""The ``p1`` cost option: V_i(W) = P1's J (``ControlCost``) at the DE design with budget W.

Each (loop, W) pair is one P1 instance with W_0 = W, solved by Algorithm 1
(:func:`csc_analysis.optimize.solve_p1_batch`, improved, seeded) and re-evaluated by the model.
A DE design is feasible, not certified optimal, so its J is an upper bound on min P1 at that
budget: ``lo = hi = J`` and the curve is made non-increasing by a running minimum (a design
for budget W is feasible for every larger one). The fleet's bracket is then a bracket on
the allocation problem over these curves, not on P1's optimum (``kind = "de"``). Infeasible
instances (no design meets P1, e.g. Theorem 4's constraint) have V = +inf.
"""

from __future__ import annotations

import numpy as np

from ..bounds.mean_square import _rate
from ..model.design import P1Problem
from .curves import Curves, LinkArrays, min_total_bandwidth
from .scenario import Fleet


def _solve(fleet: Fleet, idx: np.ndarray, w: np.ndarray, seed: int = 0,
           variant: str = "derived"):
    from ..optimize import solve_p1_batch

    out = [None] * idx.size
    for g in np.unique(fleet.group[idx]):
        sel = np.flatnonzero(fleet.group[idx] == g)
        scs = [fleet.loop_scenario(int(idx[j])).with_overrides(
            {"network.total_bandwidth_hz": float(w[j])}) for j in sel]
        prob = P1Problem.from_scenarios(scs, variant)
        res = solve_p1_batch(prob, seeds=[seed] * len(scs), settings=scs[0].de)
        for j, r in zip(sel, res, strict=True):
            out[j] = r
    return out


def p1_curves(fleet: Fleet, *, points: int = 8, variant: str = "exact") -> Curves:
    """DE curves on a geometric grid from the least feasible total (P1b, Theorem 1) to W_0
    (P1 with Theorem 1's capacity ``variant``)."""
    la = LinkArrays.from_fleet(fleet, variant)
    w0 = fleet.total_bandwidth_hz
    n = fleet.n_loops
    start = np.minimum(min_total_bandwidth(la) * (1 + 1e-6), w0)
    g = np.linspace(0.0, 1.0, points)[None, :]
    w = start[:, None] * (w0 / start[:, None]) ** g
    w[:, -1] = w0
    idx = np.repeat(np.arange(n), points)
    res = _solve(fleet, idx, w.ravel(), variant=variant)
    j = np.array([r.cost if r.feasible else np.inf for r in res]).reshape(n, points)
    # min P1 is non-increasing in the budget; a DE curve that rises shows DE's suboptimality
    with np.errstate(invalid="ignore"):
        monotone = ~((j[:, 1:] > j[:, :-1]) & np.isfinite(j[:, :-1])).any(axis=1)
    j = np.minimum.accumulate(j, axis=1)
    fin = np.isfinite(j)
    first = np.where(fin.any(axis=1), np.argmax(fin, axis=1), -1)
    w_need = np.where(first >= 0, w[np.arange(n), np.maximum(first, 0)], np.inf)
    return Curves(w, j, j, w_need, np.where(first >= 0, start, w0), kind="de",
                  monotone=monotone)


def p1_designs(fleet: Fleet, w: np.ndarray, variant: str = "exact"):
    """DE designs at the allocation: (w_u, loss, J, J, mean-square stable)."""
    res = _solve(fleet, np.arange(fleet.n_loops), np.maximum(w, 1e-9), variant=variant)
    w_u = np.array([r.w_u for r in res])
    loss = np.array([r.packet_loss for r in res])
    cost = np.array([r.cost if r.feasible else np.inf for r in res])
    stable = np.zeros(len(res), bool)
    for i, r in enumerate(res):
        t = fleet.templates[int(fleet.group[i])]
        stable[i] = bool(r.feasible and float(_rate(t.plant.a_tilde, t.plant.b_tilde, r.gain,
                                                    np.asarray(r.packet_loss))) < 1.0)
    return w_u, loss, cost, cost, stable
