"""Tests of csc_analysis.experiments (Section IV's three experiments) and ``csc reproduce``.

The claim rules are checked on synthetic results whose verdict is known by construction
(each rule must be able to say both ``reproduced`` and ``not reproduced``); the run is
checked for resumability (delete one stored configuration, re-run: only it is recomputed,
and the results are identical) and the CLI end to end at tiny sizes.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from csc_analysis.cli import main
from csc_analysis.experiments import claims
from csc_analysis.experiments.configs import EXPERIMENTS, configurations, experiment
from csc_analysis.experiments.design import ControllerDesign, p1_design
from csc_analysis.experiments.run import (
    FAST,
    ConfigResult,
    ExactCurves,
    ReproduceOptions,
    Reproduction,
    run_experiments,
)
from csc_analysis.simulate.closed_loop import ClosedLoopSummary, CurveStats

# ------------------------------------------------------------------------ configurations


def test_configurations_follow_section_iv(table2):
    cfgs = configurations(table2)
    assert len(cfgs) == 15
    by = {}
    for c in cfgs:
        by.setdefault(c.experiment.name, []).append(c)
    d = [c.scenario for c in by["delay"]]
    assert [s.network.d_max_s for s in d] == [0.06, 0.07, 0.08, 0.09, 0.10]
    assert all(s.control.rho == 0.999 and s.sensing.bits == 6 for s in d)
    rho = [c.scenario for c in by["rate"]]
    assert [s.control.rho for s in rho] == [0.9999, 0.9995, 0.999, 0.995, 0.99]
    assert all(s.network.d_max_s == 0.1 and s.sensing.bits == 6 for s in rho)
    bits = [c.scenario for c in by["bits"]]
    assert [s.sensing.bits for s in bits] == [4, 5, 6, 7, 8]
    assert all(s.network.d_max_s == 0.1 and s.control.rho == 0.999 for s in bits)
    assert len({c.slug for c in cfgs}) == 15
    with pytest.raises(ValueError, match="experiment must be one of"):
        experiment("nope")


def test_infeasible_configuration_is_flagged(table2):
    """rho = 0.99 is below Theorem 4's gain-independent floor at X0: no design exists."""
    sc = table2.with_overrides({"control.rho": 0.99})
    d = p1_design(sc)
    assert d.rate_floor > 0.99
    assert not d.feasible and d.kind == "infeasible"
    assert "flagged" in d.note


def test_loop_uses_the_clipped_loss():
    """A closed form slightly outside [0, 1] (the printed eps_c near mu_u = mu_d) is reported
    as is but clipped for A_K and the exact moments."""
    d = ControllerDesign(name="P1 design", gain=np.zeros((1, 3)), w_u=1.0, w_d=1.0, mu_u=2.0,
                         mu_d=3.0, packet_loss=1.0 + 1e-9, cost=1.0, feasible=False,
                         violated="", rate_bound=1.0, mean_square_rate=1.0, rate_floor=1.0,
                         note="", kind="infeasible")
    assert d.loop_loss == 1.0 and float(d.loop().packet_loss) == 1.0
    assert d.to_dict()["packet_loss"] == 1.0 + 1e-9
    assert ControllerDesign.from_dict(d.to_dict()).loop_loss == 1.0


# ------------------------------------------------------------------ synthetic claim rules


def _stats(mean):
    mean = np.asarray(mean, dtype=float)
    z = np.zeros_like(mean)
    return CurveStats(mean=mean, ci_low=mean, ci_high=mean, median=mean, upper=mean,
                      std_error=z)


def _result(exp, value, rate, energy_scale=1.0, feasible=True, loss=0.5, fluct=0.0,
            steps=800):
    """State distance d0 rate^t; energy accumulating at energy_scale per step."""
    t = np.arange(steps + 1)
    dist = 1e5 * rate**t
    energy = energy_scale * np.arange(1, steps + 1)
    cost = np.cumsum(dist[:-1]) + energy
    s = ClosedLoopSummary(
        state_distance=_stats(dist),
        accumulated_energy={b: _stats(energy) for b in ("delivered", "commanded")},
        accumulated_cost={b: _stats(cost) for b in ("delivered", "commanded")},
        loss_rate=_stats(np.full(steps, loss)), loss_rate_overall=loss,
        loss_rate_std_error=0.0, saturation_share=0.0, saturation_flag=False,
        excess_variation=fluct, excess_variation_std_error=0.0, trials=10, steps=steps)
    d = ControllerDesign(name="P1 design", gain=np.zeros((1, 3)), w_u=1.0, w_d=1.0, mu_u=1.0,
                         mu_d=1.0, packet_loss=loss, cost=1.0, feasible=feasible,
                         violated="", rate_bound=0.999, mean_square_rate=rate, rate_floor=0.998,
                         note="", kind="bound" if feasible else "infeasible")
    ex = ExactCurves(dist, energy, cost, rate)
    return ConfigResult(slug=f"{exp}-{value}", experiment=exp, value=value, label="x",
                        designs={"p1": d}, summaries={"p1": s}, exact={"p1": ex}, seconds=0.0)


def _rep(results):
    return Reproduction(results=results, options=ReproduceOptions(trials=10, steps=800))


def test_c1_rule_both_ways():
    vals = (0.06, 0.07, 0.08, 0.09, 0.10)
    # rate grows with D: slower convergence for larger D -> reproduced
    good = _rep([_result("delay", v, 0.95 + 0.4 * (v - 0.06)) for v in vals])
    assert claims.c1(good).verdict == claims.REPRODUCED
    bad = _rep([_result("delay", v, 0.99 - 0.4 * (v - 0.06)) for v in vals])
    assert claims.c1(bad).verdict == claims.NOT_REPRODUCED
    diverging = _rep([_result("delay", v, 1.001) for v in vals])
    v = claims.c1(diverging)
    assert v.verdict == claims.NOT_REPRODUCED and "converge" in v.needs


def test_c2_c3_rules():
    vals = (0.06, 0.07, 0.08, 0.09, 0.10)
    loss = dict(zip(vals, (0.7, 0.65, 0.6, 0.55, 0.5), strict=True))
    good = _rep([_result("delay", v, 0.99, energy_scale=1.0 / v, loss=loss[v],
                         fluct=1.0 if v == 0.06 else 0.1) for v in vals])
    assert claims.c2(good).verdict == claims.REPRODUCED
    assert claims.c3(good).verdict == claims.REPRODUCED
    bad = _rep([_result("delay", v, 0.99, energy_scale=v, loss=loss[v],
                        fluct=1.0 if v == 0.1 else 0.1) for v in vals])
    assert claims.c2(bad).verdict == claims.NOT_REPRODUCED
    assert claims.c3(bad).verdict == claims.NOT_REPRODUCED


def test_c6_c7_c9_feasibility_rules():
    rates = {0.9999: 0.99, 0.9995: 0.98, 0.999: 0.97, 0.995: 0.96, 0.99: 0.95}
    infeasible = _rep([_result("rate", v, r, feasible=v > 0.998) for v, r in rates.items()])
    assert claims.c6(infeasible).verdict == claims.NOT_REPRODUCED
    assert claims.c7(infeasible).verdict == claims.NOT_DECIDABLE
    feasible = _rep([_result("rate", v, r, loss=0.9 if v == 0.99 else 0.5,
                             fluct=2.0 if v == 0.99 else 0.0) for v, r in rates.items()])
    assert claims.c6(feasible).verdict == claims.REPRODUCED
    bits_ok = _rep([_result("bits", b, 0.99, feasible=b != 8) for b in (4, 5, 6, 7, 8)])
    assert claims.c9(bits_ok).verdict == claims.REPRODUCED
    bits_bad = _rep([_result("bits", b, 0.99) for b in (4, 5, 6, 7, 8)])
    v = claims.c9(bits_bad)
    assert v.verdict == claims.NOT_REPRODUCED and "feasible point at r = 8" in v.needs
    none = _rep([_result("bits", b, 0.99, feasible=False) for b in (4, 5, 6, 7, 8)])
    v = claims.c9(none)
    assert v.verdict == claims.NOT_REPRODUCED and "[5, 6, 7]" in v.needs


def test_c4_needs_the_horizon():
    vals = (0.06, 0.07, 0.08, 0.09, 0.10)
    short = _rep([_result("delay", v, 0.99, steps=300) for v in vals])
    assert claims.c4(short).verdict == claims.NOT_DECIDABLE
    assert claims.c11(_rep([_result("bits", b, 0.99, steps=200) for b in (5, 6, 7)])
                      ).verdict == claims.NOT_DECIDABLE


def test_missing_configurations_are_not_decidable():
    verdicts = claims.judge(_rep([]))
    assert len(verdicts) == 11
    assert {v.verdict for v in verdicts} == {claims.NOT_DECIDABLE}
    assert [v.id for v in verdicts] == [f"C{i}" for i in range(1, 12)]


# ---------------------------------------------------------------------- resume and CLI


def _arrays(res):
    return res.to_store()[0]


def test_resume_recomputes_only_the_missing_configuration(table2, tmp_path):
    cfgs = [c for c in configurations(table2) if c.slug in ("delay-0.08", "bits-5", "rate-0.9999")]
    opts = ReproduceOptions(trials=4, steps=15, baseline=True)
    first = run_experiments(tmp_path, opts, configs=cfgs)
    assert sorted(first.computed) == sorted(c.slug for c in cfgs) and not first.reused
    (tmp_path / "results" / "bits-5.npz").unlink()
    second = run_experiments(tmp_path, opts, configs=cfgs)
    assert second.computed == ["bits-5"]
    assert sorted(second.reused) == ["delay-0.08", "rate-0.9999"]
    for a, b in zip(first.results, second.results, strict=True):
        fa, fb = _arrays(a), _arrays(b)
        assert fa.keys() == fb.keys()
        for k in fa:
            np.testing.assert_array_equal(fa[k], fb[k], err_msg=k)
        assert a.designs["p1"].to_dict() == b.designs["p1"].to_dict()
    # other options -> another key -> recomputed
    third = run_experiments(tmp_path, ReproduceOptions(trials=4, steps=16), configs=cfgs[:1])
    assert third.computed == [cfgs[0].slug]


def test_cli_reproduce_fast_json(tmp_path, capsys, monkeypatch):
    """``csc reproduce`` end to end. One of the six figures is drawn for real (the rate
    experiment's baseline figure, with its infeasible configuration); the other five are
    written by a stand-in that records its call (tests/figure_doubles.py): matplotlib's layout
    and text of the six 4-panel PNG + SVG figures cost ~10 s of CPU. The report test draws the
    rate experiment's own figure for real, notebook 01 (docs step) all six."""
    from figure_doubles import stand_in

    from csc_analysis.experiments import outputs

    drawn = []
    real = (("baseline_figure", "rate"),)
    monkeypatch.setattr(outputs, "experiment_figure",
                        stand_in(outputs.experiment_figure, drawn, real))
    monkeypatch.setattr(outputs, "baseline_figure", stand_in(outputs.baseline_figure, drawn, real))
    out = tmp_path / "out"
    code = main(["reproduce", "--out", str(out), "--fast", "--trials", "3", "--steps", "40",
                 "--json", "--quiet"])
    assert code == 0
    # both figures of every experiment, each with its 5 configurations
    assert sorted(drawn) == sorted((f, e.name, 5) for e in EXPERIMENTS
                                   for f in ("experiment_figure", "baseline_figure"))
    for ext in ("png", "svg"):  # the real one
        assert (out / f"rate_baseline.{ext}").stat().st_size > 10_000
    summary = json.loads(capsys.readouterr().out)
    assert len(summary["configurations"]) == 15
    assert set(summary["claims"]) == {f"C{i}" for i in range(1, 12)}
    verdicts = json.loads((out / "claims.json").read_text())
    assert {v["verdict"] for v in verdicts} <= {claims.REPRODUCED, claims.NOT_REPRODUCED,
                                                claims.NOT_DECIDABLE}
    for exp in EXPERIMENTS:
        for ext in ("png", "svg"):
            assert (out / f"{exp.name}.{ext}").stat().st_size > 0
    assert (out / "summary.md").exists()
    rows = {r["configuration"]: r for r in summary["configurations"]}
    assert rows["rate-0.99"]["feasible"] is False
    assert main(["reproduce", "--out", str(out), "--trials", "1", "--quiet"]) == 2


def test_resolve_mode_solves_p1_at_each_trials_estimate(table2):
    """The re-solve hook returns, per trial, a design that meets P1 at that trial's estimate
    (checked by evaluating P1 independently at the estimate)."""
    from csc_analysis.experiments.run import p1_redesigner
    from csc_analysis.model.design import P1Problem, evaluate_design
    from csc_analysis.simulate.closed_loop import LoopDesign

    hook = p1_redesigner(table2, ReproduceOptions(trials=2, steps=4, resolve_every=2))
    start = LoopDesign.from_bandwidth(table2, np.array([[0.15, -0.05, -0.1]]), 7.9e5, 7.1e5)
    estimates = np.array([[-90.0, 2.0, 1.0], [-95.0, 0.5, -1.0]])
    new = hook(2, estimates, start)
    assert new.gain.shape == (2, 1, 3)
    for i in range(2):
        prob = P1Problem.from_scenario(table2, estimate=estimates[i])
        ev = evaluate_design(prob, new.gain[i], float(new.w_u[i]), float(new.w_d[i]))
        assert bool(ev.feasible[0, 0])
    assert not np.allclose(new.gain[0], new.gain[1])


def test_rules_on_the_baseline_controller():
    """judge_baseline applies the same rules to the baseline's curves, not to P1's."""
    from dataclasses import replace

    vals = (0.06, 0.07, 0.08, 0.09, 0.10)
    results = []
    for v in vals:
        p1 = _result("delay", v, 1.001)  # diverges
        good = _result("delay", v, 0.95 + 0.4 * (v - 0.06), feasible=False)
        results.append(replace(p1, designs={"p1": p1.designs["p1"],
                                            "baseline": good.designs["p1"]},
                               summaries={"p1": p1.summaries["p1"],
                                          "baseline": good.summaries["p1"]},
                               exact={"p1": p1.exact["p1"], "baseline": good.exact["p1"]}))
    rep = _rep(results)
    assert claims.c1(rep).verdict == claims.NOT_REPRODUCED
    on_base = {v.id: v for v in claims.judge_baseline(rep)}
    assert on_base["C1"].verdict == claims.REPRODUCED
    assert "C6" not in on_base and "C9" not in on_base
    assert claims.judge_baseline(_rep([_result("delay", 0.1, 0.9)])) == []


@pytest.mark.parametrize("env, argv, fast", [("1", [], True), ("0", [], False),
                                             ("", ["--fast"], True), ("", [], False)])
def test_cli_reproduce_honours_csc_fast(monkeypatch, tmp_path, table2, env, argv, fast):
    """CSC_FAST=1 selects --fast's protocol, as for ``csc validate-queue``."""
    from csc_analysis.cli.commands import reproduce

    class Stop(Exception):
        pass

    seen = {}

    def capture(out, opts, **kwargs):
        seen["opts"] = opts
        raise Stop

    monkeypatch.setattr(reproduce, "run_experiments", capture)
    monkeypatch.setenv("CSC_FAST", env)
    with pytest.raises(Stop):
        main(["reproduce", "--out", str(tmp_path), "--quiet", *argv])
    want = FAST if fast else ReproduceOptions(trials=table2.simulation.trials,
                                              steps=table2.simulation.steps)
    assert (seen["opts"].trials, seen["opts"].steps) == (want.trials, want.steps)
