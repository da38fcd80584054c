"""Compute the stored known optima of ``tests/data/known_optima.json`` (issue 23, item 1b/1c).

Method (``tests/known_optima.py``, independent of the package's bounds and of SCIP): the least
loss by a dense grid and Brent's method on the budget line (public Theorem 1-3 functions),
then the reduced P1 at that loss as exact polynomials in K, proved by a branch and bound
with second-order Taylor bounds and a Lagrangian bound (numpy only). Each entry stores
``lower <= J* <= upper``: ``upper`` is J of a gain feasible at the split ``w_u`` (loss
``eps_ref``), ``lower`` the bound at ``eps_ref - eps_tol`` (below the least loss).

Run (about a minute on one core)::

    PYTHONPATH=. python benchmarks/reference_optima.py            # writes the JSON
    PYTHONPATH=. python benchmarks/reference_optima.py --check    # recompute, compare
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from known_optima import (
    DATA,
    FLEET_DATA,
    THREE_STATE,
    TWO_STATE,
    PolyModel,
    fleet_optimum,
    least_loss,
    least_need,
    poly_branch_and_bound,
    scenario,
)

#: (name, overrides, what it covers)
ENTRIES = [
    ("two_state", TWO_STATE, "two states, N = 3, rho = 0.999 (Theorem 4 binds)"),
    ("two_state_loose", {**TWO_STATE, "control.rho": 0.9999}, "two states, rho = 0.9999"),
    ("three_state_h2", THREE_STATE, "the AGV plant, N = 2, rho = 0.999"),
    ("table2", {}, "Table II (0.999, 0.1 s, 6)"),
    ("table2_rho0995_r4", {"control.rho": 0.995, "sensing.bits": 4},
     "Table II at (0.995, 0.1 s, 4): Theorem 4 binds"),
    ("table2_rho09999", {"control.rho": 0.9999}, "Table II at rho = 0.9999"),
    ("table2_r5", {"sensing.bits": 5}, "Table II at r = 5"),
    ("two_state_stable", {**TWO_STATE, "plant.a": [[-1.0, 1.0], [0.0, -0.5]]},
     "a stable two-state plant, rho = 0.999"),
]
#: not in the catalogue: at D_c,max = 0.08 s the run did not finish within 2e6 boxes (15 min),
#: and at D_c,max = 0.06 s (loss 0.72) the ball P1c implies does not shrink
#: the gain box (radius 10), the optimum has |K_3| = 4.2 and the Taylor bounds of the
#: degree-20 J stay loose: 1e6 boxes reach no 1e-6 gap (240 s); SCIP needs minutes there too
RTOL = 1e-9
MAX_BOXES = 2_000_000


def compute(name, over, what):
    sc = scenario(over)
    t0 = time.process_time()
    ll = least_loss(sc)
    if not np.isfinite(ll.eps_ref):
        return {"name": name, "overrides": over, "what": what, "status": "infeasible",
                "reason": "no split meets P1b", "lower": None, "upper": None}
    try:
        up = poly_branch_and_bound(PolyModel.build(sc, ll.eps_ref), rtol=RTOL,
                                   max_boxes=MAX_BOXES)
        lo = poly_branch_and_bound(PolyModel.build(sc, ll.eps_ref - ll.eps_tol), rtol=RTOL,
                                   k_start=up.gain if np.all(np.isfinite(up.gain)) else None,
                                   max_boxes=MAX_BOXES)
    except RuntimeError as exc:  # the box budget ran out: no reference
        return {"name": name, "overrides": over, "what": what, "status": "not proved",
                "reason": str(exc), "lower": None, "upper": None}
    lower, upper = min(up.lower, lo.lower), up.upper
    status = "infeasible" if not np.isfinite(upper) and not np.isfinite(lower) else "optimal"
    return {"name": name, "overrides": over, "what": what, "status": status,
            "lower": None if not np.isfinite(lower) else lower,
            "upper": None if not np.isfinite(upper) else upper,
            "rel_gap": (upper - lower) / upper if np.isfinite(upper) else None,
            "gain": up.gain.tolist() if np.isfinite(upper) else None,
            "eps_ref": ll.eps_ref, "eps_tol": ll.eps_tol, "w_u": ll.w_u,
            "theorem4_binds": up.theorem4_binds, "boxes": up.boxes + lo.boxes,
            "cpu_seconds": round(time.process_time() - t0, 2)}


#: the fleets of tests/test_fleet_exact.py: (name, random_fleet arguments)
FLEETS = [("two_loops", (2, 5)), ("three_loops", (3, 11))]
#: the unstable plant of tests/test_fleet.py (A~ has the eigenvalue 1.2: critical loss 1/1.2^2)
UNSTABLE = {"plant.a": [[2.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -8.0]]}


def fleets():
    """Exact fleet optima and least needs (tests/known_optima.py: fleet_optimum, least_need;
    V_i from the least loss and the modified Riccati iteration, no fleet code involved)."""
    from csc_analysis.fleet import random_fleet

    out = {}
    for name, (n, seed) in FLEETS:
        t0 = time.process_time()
        f = random_fleet(n, seed, bandwidth_per_loop_hz=1e6)
        scs = [f.loop_scenario(i) for i in range(n)]
        val, w = fleet_optimum(scs, f.total_bandwidth_hz)
        needs = [least_need(sc, f.total_bandwidth_hz) for sc in scs]
        out[name] = {"random_fleet": [n, seed, 1e6], "optimum": val, "allocation": w.tolist(),
                     "w_need": needs, "cpu_seconds": round(time.process_time() - t0, 1)}
        print(name, out[name], flush=True)
    sc = scenario(UNSTABLE)
    crit = 1.0 / 1.2**2  # Elia's bound, exact for one input: 1 / prod |unstable eig|^2
    out["unstable_need"] = {"overrides": UNSTABLE, "w0": 3e6, "critical_loss": crit,
                            "w_need": least_need(sc, 3e6, crit)}
    print(out["unstable_need"], flush=True)
    FLEET_DATA.parent.mkdir(parents=True, exist_ok=True)
    FLEET_DATA.write_text(json.dumps({
        "method": "tests/known_optima.py: V_i(W) = x0'P*(eps*(W))x0 with eps* by grid + "
                  "Brent on the budget line and P* by the modified Riccati iteration; the "
                  "fleet optimum by a simplex grid and a local search (its value is that of a "
                  "feasible allocation, >= the optimum); least needs by bisection on W",
        "command": "PYTHONPATH=. python benchmarks/reference_optima.py --fleets",
        "entries": out}, indent=1) + "\n")
    print(f"wrote {FLEET_DATA}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="recompute and compare, no write")
    ap.add_argument("--only", nargs="*", help="entries to compute (default: all)")
    ap.add_argument("--fleets", action="store_true", help="the fleet references instead")
    args = ap.parse_args(argv)
    if args.fleets:
        fleets()
        return 0
    out = []
    for entry in ENTRIES:
        if args.only and entry[0] not in args.only:
            continue
        out.append(compute(*entry))
        e = out[-1]
        gap = e.get("rel_gap")
        print(f"{e['name']:20s} {e['status']:10s} lower {e['lower']!s:>22s} upper "
              f"{e['upper']!s:>22s} gap {gap if gap is None else f'{gap:.2e}'} "
              f"binds {e.get('theorem4_binds')} boxes {e.get('boxes')} "
              f"{e.get('cpu_seconds')} s", flush=True)
    doc = {"method": "tests/known_optima.py: least loss by grid + Brent on the budget line "
                     "(public Theorem 1-3 functions); V at that loss by polynomial branch and "
                     "bound on K (second-order Taylor and Lagrangian bounds, numpy); "
                     "independent of bounds/* and of SCIP",
           "command": "PYTHONPATH=. python benchmarks/reference_optima.py",
           "rtol": RTOL, "python": platform.python_version(),
           "numpy": np.__version__, "entries": {e["name"]: e for e in out}}
    if args.check:
        old = json.loads(DATA.read_text())["entries"]
        bad = [n for n, e in doc["entries"].items()
               if (e["upper"] is None) != (old[n]["upper"] is None)
               or (e["upper"] is not None
                   and abs(e["upper"] - old[n]["upper"]) > 2 * RTOL * e["upper"])]
        print("differs:", bad or "none")
        return 1 if bad else 0
    if args.only and DATA.exists():  # merge into the stored file
        merged = json.loads(DATA.read_text())["entries"]
        merged.update(doc["entries"])
        doc["entries"] = merged
    DATA.parent.mkdir(parents=True, exist_ok=True)
    DATA.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {DATA}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
