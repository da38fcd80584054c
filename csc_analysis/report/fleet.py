"""The report's fleet section: a random fleet of Table II loops sharing one band.

:func:`fleet_section` solves a reproducible random fleet (:func:`csc_analysis.fleet.random_fleet`,
loss-aware cost, certified bracket), compares it with the baselines and draws the three
figures of :mod:`csc_analysis.fleet.figures`. The lead wires it into ``report/build.py``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..fleet import figures as fleet_figures
from ..fleet import random_fleet, solve_fleet
from ..scenario import Scenario
from .html import Figure, Section, table

#: loops of the report's fleet (fast: CI)
FULL_LOOPS, FAST_LOOPS = 200, 24
SEED = 20230101


def _g(x) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.6g}"


def fleet_section(sc: Scenario, out: Path, fast: bool, progress: bool) -> Section:
    """Solve the report's fleet (``sc`` as every loop's template) and describe it."""
    del progress  # the solve is short; nothing to show
    t0 = time.perf_counter()
    title = "Many loops, one band: the fleet allocation"
    n = FAST_LOOPS if fast else FULL_LOOPS
    fleet = random_fleet(n, SEED, template=sc,
                         bandwidth_per_loop_hz=sc.network.total_bandwidth_hz)
    res = solve_fleet(fleet)
    figs_dir = Path(out) / "figures"
    figs_dir.mkdir(parents=True, exist_ok=True)
    if res.status == "infeasible":
        return Section("fleet", title, available=False,
                       missing=f"the report's fleet is infeasible (shortfall "
                       f"{res.shortfall_hz:.4g} Hz; unserved: {', '.join(res.unserved[:10])})",
                       seconds=time.perf_counter() - t0)
    a = res.allocation
    figs = []
    for fn, name, cap in (
            (fleet_figures.bandwidth_vs_snr, "fleet_bandwidth_snr.png",
             "Bandwidth per loop against its uplink SNR (log scale), with the least total "
             "at which each loop can be served and the equal share; the allocation is the "
             "upper end of the certified bracket (its cost is a bound on the optimum)."),
            (fleet_figures.price_iterations, "fleet_price.png",
             "The price iterations of the dual decomposition: the price and the distance of "
             "the dual function (a lower bound) from the allocation's cost (an upper bound)."),
            (fleet_figures.cost_distribution, "fleet_costs.png",
             "Per-loop expected cost of the allocation and of the baselines (unstable loops "
             "counted in the legend); each cost is the upper end of its certified bracket, "
             "the exact cost of a checked gain, so a bound on the loop's least cost.")):
        fn(res, figs_dir / name)
        figs.append(Figure(f"figures/{name}", cap))
    rows = [["allocation (certified)", _g(res.total_cost), "0", "-"]]
    for k, v in res.baselines.items():
        rows.append([k, _g(v["total_cost"]), "-" if v["unstable"] is None else str(v["unstable"]),
                     _g(v["saved"]) if v.get("saved") is not None else "-"])
    body = table(["design", "total cost", "unstable loops", "cost saved by the allocation"],
                 rows)
    share = fleet.total_bandwidth_hz / n
    far = res.w[np.argmin(fleet.snr_u_db)]
    near = res.w[np.argmax(fleet.snr_u_db)]
    eq = res.baselines.get("equal", {})
    p1 = res.baselines.get("p1_equal", {})
    findings = [
        f"{n} Table II loops in a 200 m cell (path-loss exponent 3, SNR 30/33 dB at 10 m) "
        f"share W_0 = {fleet.total_bandwidth_hz / 1e6:g} MHz. The allocation's total cost is "
        f"{res.total_cost:.6g}, certified within {100 * a.gap:.2g} % of the optimum (dual "
        f"lower bound {a.lower:.6g}; status {res.status}).",
        f"The nearest loop gets {near / share:.2g} and the farthest {far / share:.2g} times "
        "the equal share: bandwidth goes to the loops whose loss it lowers most per hertz.",
    ]
    if eq:
        findings.append(
            f"The equal split costs {_g(eq['total_cost'])} and leaves {eq['unstable']} loops "
            "unservable (their share is below their least need).")
    if p1 and p1.get("unstable") is not None:
        findings.append(
            f"The paper's P1 design at an equal share leaves {p1['unstable']} of {n} loops "
            "not mean-square stable at the loss it gives them (P1 does not ask for "
            "stability).")
    return Section("fleet", title, tuple(findings), body, tuple(figs),
                   seconds=time.perf_counter() - t0,
                   data={"total_cost": res.total_cost, "lower_bound": a.lower, "gap": a.gap,
                         "loops": n})
