"""The lower bounds ``csc design`` computes on min P1, and which of them it reports.

Every bound here is a valid lower bound on J* (each module proves its own), so the largest
is one too: the command reports that one as ``lower_bound`` and names it in
``lower_bound_source``; ``--all-bounds`` lists each under ``bounds``.

* ``free_input``: the convex relaxation with free inputs (:mod:`csc_analysis.bounds.lower_bound`;
  22.8 % below the DE design at Table II);
* ``gain_branch``: the McCormick relaxation of u_t = K x_t branched on K
  (:mod:`csc_analysis.bounds.gain_branch`; 3.2 % at Table II, one ~4 ms solve; at most
  ``--gain-branch`` boxes, stopping at a 10 % gap to the DE design), on by default;
* ``certified``: SCIP's verified dual bound (``--certify``; 4.6e-5 at Table II).
"""

from __future__ import annotations

import time

import numpy as np

#: the order of preference between equal values (the more rigorous first)
SOURCES = ("certified", "gain_branch", "free_input")


def _entry(value, status, seconds, cost, feasible, **extra) -> dict:
    value = float(value)
    gap = ((cost - value) / cost if feasible and cost > 0 and np.isfinite(value) else None)
    return {"value": value, "status": status, "gap": gap, "seconds": seconds} | extra


def compute_bounds(prob, res, gain_branch_boxes: int, certificate: dict | None) -> dict:
    """Each bound computed for the DE result ``res`` of ``prob`` (name -> entry with
    ``value``, ``status``, ``gap`` (the design's, None where it is infeasible), ``seconds``).
    A bound whose solver gave nothing (status unknown/error, NaN) is left out."""
    from ...bounds.gain_branch import UNKNOWN, gain_relaxation_bound
    from ...bounds.lower_bound import p1_lower_bound
    from ...errors import InvalidArgumentError

    cost, feasible = float(res.cost), bool(res.feasible)
    out: dict[str, dict] = {}
    t0 = time.perf_counter()
    lb = p1_lower_bound(prob)
    if lb.status in ("optimal", "infeasible"):
        out["free_input"] = _entry(lb.value, lb.status, time.perf_counter() - t0, cost,
                                   feasible)
    if gain_branch_boxes > 0:
        try:
            gb = gain_relaxation_bound(prob, upper=cost if feasible else None,
                                       max_nodes=gain_branch_boxes)
        except InvalidArgumentError:  # the printed variant where its Theorem 2 is 0/0:
            gb = None                 # no bound from this relaxation, the others stand
        if gb is not None and gb.status != UNKNOWN and not np.isnan(gb.value):
            out["gain_branch"] = _entry(gb.value, gb.status, gb.seconds, cost, feasible,
                                        boxes=gb.nodes)
    if certificate is not None:
        c = certificate
        value = (np.inf if c["status"] == "infeasible" else
                 c["lower_bound"] if c["status"] in ("optimal", "time_limit")
                 and c["lower_bound"] is not None and np.isfinite(c["lower_bound"])
                 and c["lower_bound"] >= 0 else np.nan)
        if not np.isnan(value):
            out["certified"] = _entry(value, c["status"], c["seconds"], cost, feasible)
    return out


def tightest(bounds: dict) -> tuple[str | None, dict | None]:
    """The name and entry of the largest bound (ties go to the more rigorous source)."""
    best = None
    for name in SOURCES:
        if name in bounds and (best is None or bounds[name]["value"] > bounds[best]["value"]):
            best = name
    return best, (bounds[best] if best is not None else None)
