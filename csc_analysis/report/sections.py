"""Report sections that summarise other modules: scenario, errata, reproduction, queues.

Each builder returns a :class:`~csc_analysis.report.html.Section` whose findings are computed
from the results it shows; when there is nothing to show, the section says so instead.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np

from ..model.sensing import uplink_arrival_rate
from ..scenario import Scenario
from .html import Figure, Section, esc, table


def _fmt(v) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


# -- scenario ---------------------------------------------------------------------------
def scenario_section(sc: Scenario, base_point) -> Section:
    """The scenario, its assumptions, and what the model gives at the base point.

    ``base_point`` is the one-point sweep Dataset of the base scenario (DE design)."""
    t0 = time.perf_counter()
    rows = []
    for sec, d in sc.to_dict().items():
        if isinstance(d, dict):
            rows += [[f"{sec}.{k}", _fmt(v)] for k, v in d.items()]
    body = table(["field", "value"], rows)
    body += "<h3>Assumptions where the paper is silent</h3><ol>" + "".join(
        f"<li>{esc(a)}</li>" for a in sc.assumptions) + "</ol>"
    p = base_point.isel({d: 0 for d in base_point["done"].dims})
    w0 = sc.network.total_bandwidth_hz
    c_u = float(p.mu_u) / sc.uplink.theta
    c_d = float(p.mu_d) / sc.downlink.theta
    lam_u = float(uplink_arrival_rate(sc.sensing.bits, sc.plant.sample_time_s, sc.n_states,
                                      sc.sensing.bits_per))
    findings = (
        f"At the base point (rho = {sc.control.rho:g}, D_c,max = {sc.network.d_max_s:g} s, "
        f"r = {sc.sensing.bits}) the DE design splits W_0 = {w0 / 1e6:g} MHz as W_u = "
        f"{float(p.w_u) / 1e3:.0f} kHz ({100 * float(p.split):.0f}%), which gives effective "
        f"capacities C_u = {c_u:.0f} bit/s and C_d = {c_d:.0f} bit/s (mu_u = "
        f"{float(p.mu_u):.1f} 1/s, mu_d = {float(p.mu_d):.1f} 1/s).",
        f"The tandem queue then loses eps_c = {float(p.packet_loss):.3f} of the commands "
        f"(D_c > D_c,max), against an uplink load lambda_u = {lam_u:g} bit/s "
        f"(arrivUplink), i.e. {100 * lam_u / c_u:.1f}% of C_u.",
        f"The design is {'feasible' if float(p.feasible) > 0 else 'infeasible'} for P1 and "
        f"its exact mean-square rate is {float(p.ms_rate):.4f} "
        f"({'stable' if float(p.ms_rate) < 1 else 'NOT mean-square stable'}), while "
        f"Theorem 4's bound at the estimate is {float(p.rate_bound):.4f}.",
    )
    head = (f"At the paper's base point (rho = {sc.control.rho:g}, D_c,max = "
            f"{sc.network.d_max_s:g} s, r = {sc.sensing.bits}) the DE design loses eps_c = "
            f"{float(p.packet_loss):.3f} of the commands and has exact mean-square rate "
            f"{float(p.ms_rate):.4f} ("
            f"{'stable' if float(p.ms_rate) < 1 else 'not mean-square stable'}).")
    return Section("scenario", "Scenario and assumptions", findings, body,
                   seconds=time.perf_counter() - t0, data={"headlines": [(head, "scenario")]})


# -- errata -------------------------------------------------------------------------------
def errata_section() -> Section:
    t0 = time.perf_counter()
    title = "Errata of the printed formulas"
    from derivations import framework

    rows = framework.run_all()
    if not rows:
        return Section("errata", title, available=False,
                       missing="no derivation module defines ERRATA yet (derivations/)",
                       seconds=time.perf_counter() - t0)
    verdicts: dict[str, int] = {}
    for r in rows:
        verdicts[r["verdict"]] = verdicts.get(r["verdict"], 0) + 1
    failed = [r["label"] for r in rows if r["check"] != "passed"]
    eff = [(abs(r["effect"]), r) for r in rows if r["effect"] is not None and r["effect"] != 0]
    undefined = sorted({r["label"] for r in rows if r["effect"] is None})
    f1 = (f"{len(rows)} findings on {len({r['label'] for r in rows})} labelled results: "
          + ", ".join(f"{n} {v}" for v, n in sorted(verdicts.items())) + ".")
    if eff:
        big = max(eff, key=lambda t: t[0])[1]
        f2 = (f"The largest numerical effect at Table II is {big['effect']:+.3g} (relative) "
              f"for {big['label']} ({big['effect_note'] or 'see the row'}); "
              f"{sum(1 for e, _ in eff if e < 1e-6)} misprint(s) change the affected quantity "
              f"by less than 1e-6.")
    else:
        f2 = "No finding changes a quantity at Table II numerically."
    if undefined:
        f2 += f" The printed form is undefined at Table II for {', '.join(undefined)}."
    f3 = (f"All {len(rows)} rows' sympy checks passed." if not failed else
          f"{len(failed)} row(s) whose check FAILED: {', '.join(failed)}.")
    body = table(["label", "verdict", "check", "effect (relative)", "note"],
                 [[r["label"], r["verdict"], r["check"],
                   "undefined" if r["effect"] is None else f"{r['effect']:+.3e}", r["note"]]
                  for r in rows])
    head = (f"{len(rows)} errata findings on {len({r['label'] for r in rows})} of the paper's "
            f"labelled results, each checked in sympy ({len(rows) - len(failed)} checks "
            f"passed).")
    return Section("errata", title, (f1, f2, f3), body, seconds=time.perf_counter() - t0,
                   data={"rows": len(rows), "failed": failed, "verdicts": verdicts,
                         "headlines": [(head, "errata-table")]},
                   collapsible_body=True,
                   body_label=f"Errata table ({len(rows)} rows: label, verdict, check, "
                              f"numerical effect at Table II, note) - click to open")


# -- reproduction -------------------------------------------------------------------------
def reproduction_section(sc: Scenario, out: Path, fast: bool, progress: bool) -> Section:
    t0 = time.perf_counter()
    title = "Reproduction of Section IV and the verdicts on its claims"
    from ..experiments import outputs, run

    opts = run.FAST if fast else run.ReproduceOptions(trials=sc.simulation.trials,
                                                      steps=sc.simulation.steps,
                                                      seed=sc.simulation.seed)
    rdir = out / "reproduction"
    rep = run.run_experiments(rdir, opts, base=sc, progress=progress)
    summary = outputs.write_outputs(rep, rdir, figures=True)
    claims = json.loads((rdir / "claims.json").read_text())
    figs = []
    for f in summary.get("figures", []):
        p = Path(f)
        p = p if p.is_absolute() else rdir / p
        if p.suffix == ".png" and p.exists():
            rel = p.relative_to(out) if p.is_relative_to(out) else None
            if rel is None:
                shutil.copy(p, out / "figures" / p.name)
                rel = Path("figures") / p.name
            text = (f"Section IV experiment '{p.stem}': Monte-Carlo estimates "
                    f"({opts.trials} trials x {opts.steps} steps, seed {opts.seed}) with "
                    f"95% confidence bands of the mean")
            if "baseline" in p.stem:
                text += (" of the P1 design (solid) and the loss-aware LQ baseline (dashed) "
                         "under the same random draws; dotted: the exact second moments of "
                         "the loss-only model (exact).")
            else:
                text += " of the P1 design of each configuration."
            figs.append(Figure(str(rel), text))
    by: dict[str, list[str]] = {}
    for c in claims:
        by.setdefault(c["verdict"], []).append(c["id"])
    f1 = (f"Of the paper's {len(claims)} claims, " + "; ".join(
        f"{len(v)} {k} ({', '.join(v)})" for k, v in sorted(by.items())) + ".")
    cfg = summary.get("configurations", [])
    unstable = [c["label"] for c in cfg if c.get("feasible") and
                c.get("mean_square_stable") is False]
    sat = [c["label"] for c in cfg if c.get("saturation_flag")]
    f2 = (f"{len(unstable)} of {sum(bool(c.get('feasible')) for c in cfg)} feasible P1 designs "
          f"of the 15 configurations are not mean-square stable"
          + (f" ({', '.join(unstable[:5])}{'...' if len(unstable) > 5 else ''})." if unstable
             else "."))
    f3 = (f"The quantizer saturated in a non-negligible share of samples in {len(sat)} "
          f"configuration(s), which voids the paper's error model there." if sat else
          "The quantizer never saturated in a non-negligible share of samples.")
    body = table(["claim", "verdict", "statement", "needs"],
                 [[c["id"], c["verdict"], c["claim"], c.get("needs", "")] for c in claims])
    body += table(["configuration", "feasible", "eps_c", "Thm 4 bound", "exact MS rate",
                   "saturation"],
                  [[c["label"], c["feasible"], f"{c['packet_loss']:.4f}",
                    f"{c['theorem4_bound']:.6f}", f"{c['mean_square_rate']:.4f}",
                    f"{100 * c['saturation_share']:.1f}%"] for c in cfg])
    return Section("reproduction", title, (f1, f2, f3), body, tuple(figs),
                   seconds=time.perf_counter() - t0, data={"claims": by})


# -- queue model --------------------------------------------------------------------------
def queue_section(sc: Scenario, fast: bool) -> Section:
    t0 = time.perf_counter()
    title = "Is the queue model physical? Packet-level check of Theorems 1-3"
    from ..simulate import packet_queue as pq
    from ..simulate import qos

    opts = pq.QueueSimulationOptions(packets=4000, replications=4) if fast else \
        pq.QueueSimulationOptions()
    res = qos.validate_queue_model(sc, options=opts)
    regimes = res["regimes"]
    rows = []
    agree = 0
    for r in regimes:
        s = r["simulated_packet_loss"]
        m = r["model_packet_loss"]
        ok = bool(r.get("agreement", {}).get("model", r.get("agreement", {}).get("fixed_theta",
                                                                                  False)))
        lo, hi = s["ci"]
        if m is not None and lo <= m <= hi:
            agree += 1
        rows.append([r["name"], "undefined" if m is None else f"{m:.4g}",
                     f"{s['estimate']:.4g} [{lo:.3g}, {hi:.3g}]",
                     f"{r['theta_ratio']['uplink']:.3g}", r.get("loss_origin", ""),
                     "yes" if ok else "no"])
    paper = next((r for r in regimes if r["name"] == "paper"), regimes[0])
    f1 = (f"In {agree} of {len(regimes)} regimes the paper's loss eps_c lies inside the "
          f"simulated 95% interval of the packet-level tandem queue.")
    m_paper = paper["model_packet_loss"]
    f2 = (f"At Table II ('{paper['name']}') the model predicts eps_c = "
          f"{'undefined' if m_paper is None else f'{m_paper:.3g}'} while the simulated queues lose "
          f"{paper['simulated_packet_loss']['estimate']:.3g}: the uplink carries "
          f"{paper['utilisation'][0]:.2g} of its mean rate, and the self-consistent QoS "
          f"exponent is theta*_u = {paper['theta_star']['uplink']:.3g}, "
          f"{paper['theta_ratio']['uplink']:.3g} times the paper's fixed theta_u.")
    star_ok = sum(bool(r.get("agreement", {}).get("theta_star")) for r in regimes)
    f3 = (("At Table II the paper's loss is set by its choice of theta, not by the channel. "
           if paper.get("loss_origin") != "channel" else
           "At Table II the fixed-theta model matches the queues. ")
          + f"The self-consistent theta* model agrees with the simulation in {star_ok} of "
          f"{len(regimes)} regimes.")
    body = table(["regime", "model eps_c", "simulated eps_c [95% CI]", "theta*_u/theta_u",
                  "loss origin", "agreement (module's rule)"], rows)
    body += "<ul>" + "".join(f"<li>{esc(c)}</li>" for c in res.get("conclusion", [])) + "</ul>"
    return Section("queues", title, (f1, f2, f3), body, seconds=time.perf_counter() - t0,
                   data={"agree": agree, "regimes": len(regimes)})


def fraction(x) -> float:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")
