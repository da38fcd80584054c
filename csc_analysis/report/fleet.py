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


def _derived_sizing(fleet, res) -> str | None:
    """What sizing the fleet with the paper's closed form instead would change: the same
    solve with ``variant="derived"``, its allocation then costed under the exact capacity
    (each loop's split of least loss and loss-aware gain at its share)."""
    from ..fleet import SolveOptions
    from ..fleet.curves import design_chunk
    from ..fleet.solve import tables_for

    # the comparison needs the derived allocation, not a 1e-4 certificate of it
    der = solve_fleet(fleet, options=SolveOptions(variant="derived", graded=None),
                      baselines=False)
    if der.status == "infeasible":
        return (f"Sized with the paper's closed form (--variant derived) the same fleet "
                f"would be declared infeasible (shortfall {der.shortfall_hz:.4g} Hz).")
    cost = design_chunk(fleet, tables_for(fleet, SolveOptions().loss_points), der.w,
                        "exact")[3]
    share = fleet.total_bandwidth_hz / fleet.n_loops
    far = int(np.argmin(fleet.snr_u_db))
    tot = float(np.sum(cost))
    pct = 100.0 * (tot - res.total_cost) / res.total_cost
    return (f"Sized with the paper's closed form instead (--variant derived), the allocation "
            f"gives the farthest loop {der.w[far] / share:.3g} times the equal share "
            f"(against {res.w[far] / share:.3g} here) and, run on the links' exact capacity, "
            f"costs {_g(tot)}: {pct:.3g} % more than this allocation.")


def _headline(res, n: int) -> str:
    """The summary's fleet sentence: what the allocation buys against the best baseline,
    and how many loops each baseline leaves unstable."""
    base = {k: v for k, v in res.baselines.items() if v.get("total_cost") is not None}
    names = {"equal": "the equal split", "proportional": "the split proportional to need",
             "p1_equal": "the paper's P1 design at an equal share"}
    unstable = "; ".join(f"{names.get(k, k)} {v['unstable']}" for k, v in base.items())
    finite = {k: v for k, v in base.items() if np.isfinite(v["total_cost"])}
    if finite:
        k = min(finite, key=lambda j: finite[j]["total_cost"])
        pct = 100.0 * (finite[k]["total_cost"] - res.total_cost) / finite[k]["total_cost"]
        buys = (f"costs {pct:.3g} % less than the best baseline, {names.get(k, k)} "
                f"({_g(finite[k]['total_cost'])} against {_g(res.total_cost)})")
    else:
        buys = "is the only split that keeps every loop finite-cost"
    own = int(np.sum(~res.stable))
    own_txt = "no loop" if own == 0 else f"{own} loops"
    return (f"Sharing one band among {n} loops, the certified allocation {buys}, with "
            f"{own_txt} unstable; loops left unstable by the baselines: {unstable} "
            f"(of {n}).")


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
    rows = [["allocation (certified)", _g(res.total_cost), str(int(np.sum(~res.stable))),
             "-"]]
    for k, v in res.baselines.items():
        rows.append([k, _g(v["total_cost"]), "-" if v["unstable"] is None else str(v["unstable"]),
                     _g(v["saved"]) if v.get("saved") is not None else "-"])
    body = ("<div id='fleet-table'>" + table(
        ["design", "total cost", "unstable loops", "cost saved by the allocation"], rows)
        + "</div>")
    share = fleet.total_bandwidth_hz / n
    far = res.w[np.argmin(fleet.snr_u_db)]
    near = res.w[np.argmax(fleet.snr_u_db)]
    eq = res.baselines.get("equal", {})
    p1 = res.baselines.get("p1_equal", {})
    cap = res.capacity_error
    off = int(np.sum(~(np.nan_to_num(cap, nan=0.0) <= 1e-3)))
    worst = int(np.nanargmax(np.where(np.isfinite(cap), cap, -1.0)))
    findings = [
        f"{n} Table II loops in a 200 m cell (path-loss exponent 3, SNR 30/33 dB at 10 m; "
        f"uplink SNRs {fleet.snr_u_db.min():.0f} to {fleet.snr_u_db.max():.0f} dB) share "
        f"W_0 = {fleet.total_bandwidth_hz / 1e6:g} MHz. The allocation's total cost is "
        f"{res.total_cost:.6g}, certified within {100 * a.gap:.2g} % of the optimum (dual "
        f"lower bound {a.lower:.6g}; status {res.status}).",
        f"Every loop is sized with Theorem 1's exact effective capacity (variant "
        f"{res.variant}): the paper's closed form, whose -1/(SNR beta) term is an artefact "
        f"of E_a(x) ~ E_a(0), is off by more than 1e-3 at {off} of {n} loops' splits, by up "
        f"to {_g(cap[worst])} (relative) at the loop at {fleet.snr_u_db[worst]:.1f} dB, "
        f"where it gives {100 * (1 - min(cap[worst], 1.0)):.0f} % of the exact capacity "
        "(the closed form never exceeds it, E_a(x) <= E_a(0); csc fleet --variant derived "
        "sizes the fleet with it).",
        f"The nearest loop gets {near / share:.2g} and the farthest {far / share:.2g} times "
        "the equal share: bandwidth goes to the loops whose loss it lowers most per hertz.",
    ]
    derived = _derived_sizing(fleet, res)
    if derived is not None:
        findings.append(derived)
    if res.marginal_price is not None:
        lo, hi = res.marginal_price_bracket
        findings.append(
            f"The marginal price of bandwidth at the allocation (-dV_i/dW_i, equal across "
            f"the served loops at an optimum) is {res.marginal_price:.4g} cost/Hz (the "
            f"loops' one-sided marginal costs lie in [{lo:.4g}, {hi:.4g}]); the dual "
            f"maximiser, a different quantity, is {a.dual_price:.4g}.")
    if eq:
        findings.append(
            f"The equal split costs {_g(eq['total_cost'])} and leaves {eq['unstable']} loops "
            "unservable (their share is below their least need).")
    if p1 and p1.get("unstable") is not None:
        findings.append(
            f"The paper's P1 design at an equal share leaves {p1['unstable']} of {n} loops "
            "not mean-square stable at the loss its split really gives them (P1 does not "
            "ask for stability).")
    head = _headline(res, n)
    # at most four findings (the report's rule): the set-up and cost; the capacity and
    # what sizing with the closed form changes; the shares and the price; the baselines
    setup, capacity, shares, *more = findings
    more_d = more[1:] if derived is not None else more
    price = [f for f in more_d if f.startswith("The marginal price")]
    base = [f for f in more_d if not f.startswith("The marginal price")]
    findings = [setup, " ".join([capacity, *([derived] if derived else [])]),
                " ".join([shares, *price]), *([" ".join(base)] if base else [])]
    return Section("fleet", title, tuple(findings), body, tuple(figs),
                   seconds=time.perf_counter() - t0,
                   data={"total_cost": res.total_cost, "lower_bound": a.lower, "gap": a.gap,
                         "loops": n, "headlines": [(head, "fleet-table")]})
