"""Baselines against the certified allocation: what a simpler split of W_0 costs.

* ``equal``: W_i = W_0 / N.
* ``proportional``: W_i proportional to the loop's need ``w_need_i`` (the least total at
  which it can be served, :mod:`.curves`), W_i = W_0 w_need_i / sum w_need.
* ``p1_equal``: the paper's design per loop at an equal share: P1 solved by Algorithm 1
  (improved DE, with the paper's derived closed forms) with W_0 / N, its gain and split
  then run under the loss the split gives with the fleet's capacity variant (exact by
  default: the loss the link really delivers); the cost is the gain's exact expected
  infinite-horizon cost at that loss (``x0'P_K x0``, +inf when the gain is not mean-square
  stable at it or the split cannot carry the traffic: P1 does not ask for stability).

The first two use the allocation's own design at each share (loss-aware: split of least
loss and loss-aware gain; with the ``p1`` cost: P1's DE design and its J), so their
difference is the allocation alone; with the ``p1`` cost, ``equal`` is the paper's design
at an equal share and ``p1_equal`` is not repeated. A loop is ``unstable`` when its cost is
+inf (its share is below its need, or P1 has no feasible design there) or its gain is not
mean-square stable at its loss.
"""

from __future__ import annotations

import numpy as np

from .costs import CostTable, _batched_gain_cost
from .curves import LinkArrays, design_chunk, split_loss

#: the P1 baseline solves one DE per loop; above this many loops it is skipped (and says so)
P1_BASELINE_MAX_LOOPS = 200


def _loss_aware_at(res, tables: list[CostTable], w: np.ndarray) -> np.ndarray:
    return design_chunk(res.fleet, tables, w, res.variant)[3]


def _p1_equal(res, w_share: float) -> np.ndarray:
    from .p1cost import _solve

    fleet = res.fleet
    n = fleet.n_loops
    out = _solve(fleet, np.arange(n), np.full(n, w_share))   # the paper's design (derived)
    la = LinkArrays.from_fleet(fleet, res.variant)
    w_u = np.array([r.w_u if r.feasible else np.nan for r in out])
    loss = split_loss(la, np.full(n, w_share), w_u)           # what the link delivers
    cost = np.full(n, np.inf)
    for i, r in enumerate(out):
        if not r.feasible or not np.isfinite(loss[i]):
            continue
        t = fleet.templates[int(fleet.group[i])]
        p = _batched_gain_cost(np.asarray(r.gain)[None], t.plant.a_tilde, t.plant.b_tilde,
                               t.weights.q, np.atleast_2d(t.weights.r),
                               np.array([loss[i]]))[0]
        x0 = fleet.initial_state[i]
        cost[i] = float(x0 @ p @ x0) if np.all(np.isfinite(p)) else np.inf
    return cost


def run_baselines(res, tables: list[CostTable], *, p1: bool | None = None) -> dict:
    """``name -> {total_cost, unstable, unstable_loops, saved, costs}``; ``saved`` is the
    baseline's total minus the allocation's (inf when a loop of the baseline has no finite
    cost), ``costs`` the per-loop costs (N,)."""
    fleet = res.fleet
    n = fleet.n_loops
    w0 = fleet.total_bandwidth_hz
    shares = {"equal": np.full(n, w0 / n)}
    need = res.w_need
    if np.all(np.isfinite(need)):
        shares["proportional"] = w0 * need / float(np.sum(need))
    out = {}
    total = res.total_cost
    unstable = {}
    if res.cost_kind == "de":  # the p1 cost: P1's J at the DE design of each share
        from .p1cost import p1_designs

        costs = {}
        for k, w in shares.items():
            _, _, _, c, st = p1_designs(fleet, w, variant=res.variant)
            costs[k], unstable[k] = c, ~st
        run_p1 = False   # "equal" is the paper's design at an equal share here
    else:
        costs = {k: _loss_aware_at(res, tables, w) for k, w in shares.items()}
        run_p1 = (n <= P1_BASELINE_MAX_LOOPS) if p1 is None else p1
        if run_p1:
            costs["p1_equal"] = _p1_equal(res, w0 / n)
    for k, c in costs.items():
        bad = ~np.isfinite(c) | unstable.get(k, False)
        t = float(np.sum(c))   # +inf when a loop has no finite cost
        out[k] = {"total_cost": t, "unstable": int(bad.sum()),
                  "unstable_loops": [fleet.names[i] for i in np.flatnonzero(bad)][:50],
                  "saved": t - total, "costs": c}
    if not run_p1 and res.cost_kind != "de":
        out["p1_equal"] = {"total_cost": None, "unstable": None, "unstable_loops": [],
                           "saved": None, "skipped": f"more than {P1_BASELINE_MAX_LOOPS} "
                           "loops (one DE per loop)"}
    return out
