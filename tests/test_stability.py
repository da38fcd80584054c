"""The stability conditions of the design problem (model/stability.py, the certificate of each).

References: the scalar second-moment map in closed form, the full n^2 x n^2 Kronecker
operator (bounds.mean_square), the Lyapunov equation's defining property, a hand solution of
the scalar plant with N = 1 (J a quadratic in K, the exact condition an interval of K in
closed form), brute-force grids over one gain entry of the Table II plant, and the P1
certificate (which bounds ``both`` from below).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from csc_analysis.bounds.global_opt import INFEASIBLE, OPTIMAL, certify_p1
from csc_analysis.bounds.loss_reduction import transfer_gain
from csc_analysis.bounds.mean_square import mean_square_rate
from csc_analysis.cli import main
from csc_analysis.errors import InvalidArgumentError, ScenarioError
from csc_analysis.model.design import (
    ALL_CONSTRAINTS,
    CONSTRAINTS,
    P1Problem,
    constraints_for,
    evaluate_designs,
    join_decision,
    predicted_cost,
)
from csc_analysis.model.stability import (
    STABILITY_CONDITIONS,
    lyapunov_certificate,
    mean_square_rates,
)
from csc_analysis.optimize import compiled, solve_p1
from csc_analysis.scenario import preset

SCALAR = {"plant.a": [[0.5]], "plant.b": [[1.0]], "weights.q": [[1.0]], "weights.r": [[1.0]],
          "weights.p": [[1.0]], "control.horizon": 1, "control.initial_state": [-50.0],
          "sensing.box_lower": [-100.0], "sensing.box_upper": [100.0]}


def _problem(over=None, stability="theorem4"):
    sc = preset("table2").with_overrides({**(over or {}), "control.stability": stability})
    return P1Problem.from_scenario(sc), sc


# -------------------------------------------------------------------- the exact rate


def test_rate_matches_the_scalar_closed_form_and_the_full_operator():
    a, b = np.array([[1.05]]), np.array([[0.1]])
    k = np.linspace(-30, 10, 41).reshape(-1, 1, 1)
    eps = np.linspace(0, 1, 41)
    closed = eps * 1.05**2 + (1 - eps) * (1.05 + 0.1 * k[:, 0, 0]) ** 2
    assert np.allclose(mean_square_rates(a, b, k, eps), closed, rtol=1e-13)
    pl = preset("table2").plant
    rng = np.random.default_rng(1)
    gains = rng.normal(0, 3, (200, 1, 3))
    losses = rng.uniform(0, 1, 200)
    full = mean_square_rate(pl.a_tilde, pl.b_tilde, gains, losses)  # 9 x 9 Kronecker form
    assert np.allclose(mean_square_rates(pl.a_tilde, pl.b_tilde, gains, losses), full,
                       rtol=1e-12)
    assert np.isinf(mean_square_rates(pl.a_tilde, pl.b_tilde, np.full((1, 3), np.nan), 0.5))


def test_lyapunov_certificate_rejects_a_gain_above_the_cap_by_1e_6():
    pl = preset("table2").plant
    for k in ([[0.1, 0.5, 0.2]], [[1.0, 2.0, 0.5]], [[2.6, 4.25, 0.6]]):
        r = mean_square_rate(pl.a_tilde, pl.b_tilde, np.array(k), 0.476)
        above = lyapunov_certificate(pl.a_tilde, pl.b_tilde, k, 0.476, r - 1e-6)
        below = lyapunov_certificate(pl.a_tilde, pl.b_tilde, k, 0.476, r + 1e-6)
        assert not above.certified and below.certified
        # the matrix found solves cap P - T*(P) = I (its defining equation)
        a_c = pl.a_tilde + pl.b_tilde @ np.array(k)
        p = below.p
        res = (r + 1e-6) * p - 0.476 * pl.a_tilde.T @ p @ pl.a_tilde - 0.524 * a_c.T @ p @ a_c
        assert np.allclose(res, np.eye(3), atol=1e-8 * np.abs(p).max())


def test_transfer_keeps_the_exact_rate_condition():
    """Moving a gain to a smaller loss with the same mean closed loop (transfer_gain) never
    raises its exact rate (derivations/mean_square_design.py); checked on the full operator."""
    pl = preset("table2").plant
    rng = np.random.default_rng(7)
    gains = rng.normal(0, 2, (300, 1, 3))
    e1 = rng.uniform(0.1, 0.9, 300)
    e2 = e1 * rng.uniform(0, 1, 300)
    r1 = mean_square_rate(pl.a_tilde, pl.b_tilde, gains, e1)
    r2 = mean_square_rate(pl.a_tilde, pl.b_tilde, transfer_gain(gains, e1[:, None, None],
                                                                e2[:, None, None]), e2)
    assert np.all(r2 <= r1 * (1 + 1e-12))


# -------------------------------------------------------------------- the design problem


def test_constraints_of_each_condition_and_bad_values():
    assert constraints_for("theorem4") == CONSTRAINTS
    assert "convergence" not in constraints_for("mean_square")
    assert constraints_for("both") == ALL_CONSTRAINTS
    with pytest.raises(ScenarioError, match=r"control\.stability must be one of"):
        preset("table2").with_overrides({"control.stability": "lyapunov"})
    with pytest.raises(InvalidArgumentError, match="stability must be one of"):
        constraints_for("nope")


@pytest.mark.parametrize("stability", STABILITY_CONDITIONS)
def test_compiled_scorer_matches_evaluate_designs(stability):
    prob, _ = _problem(stability=stability)
    rng = np.random.default_rng(2)
    k = rng.uniform(-3, 3, (1, 300, 1, 3))
    wu = rng.uniform(1e5, 1.4e6, (1, 300))
    wd = 1.5e6 - wu
    ev = evaluate_designs(prob, k, wu, wd)
    out = compiled.score(compiled.pack(prob), join_decision(k, wu, wd))
    assert np.allclose(out[..., compiled.VIOLATION], ev.violation, rtol=1e-12, atol=1e-15)
    assert np.array_equal(out[..., compiled.VIOLATION] <= 0, ev.feasible)
    cols = compiled.residual_columns(stability)
    for j, c in enumerate(prob.constraints):
        assert np.allclose(out[..., cols[j]], ev.residuals[c], rtol=1e-12, atol=1e-12)
    if stability != "theorem4":
        exact = mean_square_rate(prob.a_tilde, prob.b_tilde, k[0],
                                 np.clip(ev.packet_loss[0], 0, 1))
        assert np.allclose(ev.mean_square_rate[0], exact, rtol=1e-12)
        assert np.array_equal(ev.residuals["mean_square"] <= 0, ev.mean_square_rate <= 0.999)


def test_de_designs_of_the_exact_conditions_converge():
    for stability in ("mean_square", "both"):
        prob, sc = _problem(stability=stability)
        res = solve_p1(prob, seed=0, settings=sc.de)
        assert res.feasible
        rate = mean_square_rate(prob.a_tilde, prob.b_tilde, res.gain, res.packet_loss)
        assert rate <= 0.999


# -------------------------------------------------------------------- certificates


def _scalar_mean_square_reference(prob, eps):
    """Hand solution for n = m = N = 1: J(K) = q x^2 + r (Kx)^2 + pf ((a + keep b K) x)^2
    is a convex quadratic; the exact condition eps a^2 + keep (a + bK)^2 <= rho is the
    interval |a + bK| <= sqrt((rho - eps a^2) / keep). J* is the vertex clipped to it."""
    a, b, keep = prob.a_tilde[0, 0], prob.b_tilde[0, 0], 1 - eps
    rho = float(prob.rho[0])
    room = (rho - eps * a * a) / keep
    if room < 0:
        return np.inf, None
    lo, hi = sorted(((-np.sqrt(room) - a) / b, (np.sqrt(room) - a) / b))
    pf, rr = prob.p_terminal[0, 0], prob.r[0, 0]
    k_vertex = -pf * a * keep * b / (rr + pf * keep**2 * b**2)
    k_star = min(max(k_vertex, lo), hi)
    j = float(predicted_cost(prob.a_tilde, prob.b_tilde, prob.q, prob.r, prob.p_terminal,
                             [k_star], eps, prob.estimate[0], 1))
    return j, k_star


@pytest.mark.timeout(60)
@pytest.mark.parametrize("rho", [0.999, 0.6])
def test_scalar_plant_mean_square_matches_the_hand_solution(rho):
    prob, _ = _problem({**SCALAR, "control.rho": rho}, "mean_square")
    res = certify_p1(prob, gap=1e-6, time_limit_s=20, cross_check=False)
    assert res.status == OPTIMAL, res.reason
    j_lo, _ = _scalar_mean_square_reference(prob, res.loss.eps_lower)
    j_hi, k_hi = _scalar_mean_square_reference(prob, res.loss.eps_min)
    assert res.lower <= j_lo * (1 + 1e-9)
    assert j_hi * (1 - 1e-9) <= res.upper <= j_hi * (1 + 2e-6)
    assert abs(res.gain[0, 0] - k_hi) < 1e-3 * max(1.0, abs(k_hi))
    assert res.mean_square_rate <= rho and res.stability == "mean_square"


@pytest.mark.timeout(60)
def test_scalar_plant_on_both_sides_of_the_infeasibility_thresholds():
    """eps a~^2 is a floor of the rate for every gain: rho below it is certified infeasible
    without a solver. Within the gain box [-10, 10] the exact condition |a~ + b~K| <=
    sqrt((rho - eps a~^2)/keep) can be met only from rho_box = eps a~^2 + keep (a~ - 10 b~)^2
    on (a~ = 1.05, b~ = 0.1): just below it SCIP proves the reduced problem infeasible, just
    above it the hand solution's interval is non-empty and the certificate is optimal."""
    prob, _ = _problem(SCALAR, "mean_square")
    eps = certify_p1(prob, gap=1e-4, time_limit_s=20, cross_check=False).loss.eps_min
    a, b = prob.a_tilde[0, 0], prob.b_tilde[0, 0]
    floor = eps * a * a
    rho_box = floor + (1 - eps) * (a - 10 * b) ** 2
    cases = [(floor * (1 - 1e-6), INFEASIBLE, "mean-square"),
             (rho_box * (1 - 1e-4), INFEASIBLE, "SCIP proved"),
             (rho_box * (1 + 1e-3), OPTIMAL, "")]
    for rho, status, why in cases:
        pr, _ = _problem({**SCALAR, "control.rho": rho}, "mean_square")
        res = certify_p1(pr, gap=1e-6, time_limit_s=20, cross_check=False)
        assert res.status == status and why in res.reason, (rho, res.status, res.reason)
    j, k = _scalar_mean_square_reference(pr, eps)
    assert abs(k) <= 10 and res.upper == pytest.approx(j, rel=2e-6)


@pytest.fixture(scope="module")
def table2_variants():
    out = {}
    for stability in ("theorem4", "mean_square", "both"):
        prob, sc = _problem(stability=stability)
        de = solve_p1(prob, seed=0, settings=sc.de)
        out[stability] = (prob, de, certify_p1(prob, warm_start=de, gap=1e-4,
                                               time_limit_s=60.0, cross_check=False))
    return out


@pytest.mark.timeout(120)
@pytest.mark.parametrize("stability", ["mean_square", "both"])
def test_table2_variant_certified_against_a_one_entry_brute_force(table2_variants, stability):
    """Two entries of K fixed at the certified gain, a grid over the third (the box and a
    close-up): no design of the grid that meets every constraint (the exact rate included)
    beats the dual bound, and none beats the verified design by more than the gap."""
    prob, de, res = table2_variants[stability]
    assert res.status == OPTIMAL and res.gap <= 1e-4 and res.verified
    assert res.mean_square_rate <= 0.999 and res.upper <= de.cost * (1 + 1e-9)
    assert lyapunov_certificate(prob.a_tilde, prob.b_tilde, res.gain, res.packet_loss,
                                0.999).certified
    for j in range(3):
        vals = np.concatenate([np.linspace(-10, 10, 8001),
                               res.gain[0, j] + np.linspace(-1e-2, 1e-2, 2001)])
        k = np.broadcast_to(res.gain, (vals.size, 1, 3)).copy()
        k[:, 0, j] = vals
        p = vals.size
        ev = evaluate_designs(prob, k[None], np.full((1, p), res.w_u), np.full((1, p),
                                                                               res.w_d))
        best = float(ev.cost[0][ev.feasible[0]].min())
        assert res.lower <= best and best >= res.upper * (1 - res.gap)


@pytest.mark.timeout(120)
def test_both_is_never_below_p1_and_the_relaxation_never_above_mean_square(table2_variants):
    _, _, p1 = table2_variants["theorem4"]
    _, _, ms = table2_variants["mean_square"]
    _, _, both = table2_variants["both"]
    assert p1.status == OPTIMAL and both.status == OPTIMAL
    assert both.checks["scip_mean_square_block"]["lower"] > p1.upper  # the block was needed
    # P1's feasible set contains both's: both's optimum, and its verified design, are >= P1's
    assert both.upper >= p1.lower and both.lower >= p1.lower * (1 - 1e-6)
    assert both.lower <= both.upper and both.verified and both.mean_square_rate <= 0.999
    # P1's optimum diverges, so both's design is not P1's
    assert p1.mean_square_rate > 1.0
    # the problem without a stability condition relaxes mean_square: its value (no larger
    # than P1's and mean_square's optima) is below mean_square's verified design
    assert ms.checks["scip_relaxation"]["lower"] <= ms.upper
    assert ms.upper < p1.lower  # the exact condition is cheaper than Theorem 4's at Table II


TWO_STATE = {"plant.a": [[0.0, 1.0], [0.0, -0.5]], "plant.b": [[0.0], [1.0]],
             "weights.q": [[1.0, 0.0], [0.0, 1.0]], "weights.r": [[0.1]],
             "weights.p": [[1.0, 0.0], [0.0, 1.0]], "control.horizon": 3,
             "control.initial_state": [-20.0, 1.0], "sensing.box_lower": [-50.0, -50.0],
             "sensing.box_upper": [50.0, 50.0]}


@pytest.mark.timeout(90)
def test_two_state_plant_with_a_binding_exact_rate_against_a_brute_force_grid():
    """rho = 0.8: the unconstrained optimum's rate (0.90) exceeds rho, so the Lyapunov block
    decides. A grid over the whole gain box, then a close-up of step 2e-4 around the
    certified gain (J changes by < 1e-5 relative within a step there): the dual bound is
    below the close-up's best feasible point and within 2e-4 of it; the verified design is
    no worse than that point by more than the gap."""
    sc = preset("table2").with_overrides({**TWO_STATE, "control.rho": 0.8,
                                          "control.stability": "mean_square"})
    prob = P1Problem.from_scenario(sc)
    res = certify_p1(prob, gap=1e-4, time_limit_s=40, cross_check=False)
    assert res.status == OPTIMAL, res.reason
    assert res.checks["scip_relaxation"]["lower"] < res.lower  # the block raised the bound

    def best_on(g1, g2):
        k1, k2 = np.meshgrid(g1, g2)
        k = np.stack([k1.ravel(), k2.ravel()], axis=-1).reshape(1, -1, 1, 2)
        p = k.shape[1]
        ev = evaluate_designs(prob, k, np.full((1, p), res.w_u), np.full((1, p), res.w_d))
        return float(ev.cost[0][ev.feasible[0]].min())

    coarse = best_on(np.linspace(-10, 10, 401), np.linspace(-10, 10, 401))
    c, h = res.gain[0], 0.02
    fine = best_on(np.linspace(c[0] - h, c[0] + h, 201), np.linspace(c[1] - h, c[1] + h, 201))
    assert res.lower <= min(coarse, fine) and res.lower >= fine * (1 - 2e-4)
    assert res.upper <= fine * (1 + 1e-4) and res.mean_square_rate <= 0.8


@pytest.mark.timeout(120)
def test_cli_certify_and_design_report_the_stability(capsys):
    assert main(["certify", "--stability", "mean_square", "--time-limit", "20",
                 "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["stability"] == "mean_square" and d["status"] == OPTIMAL
    assert d["mean_square_rate"] <= 0.999
    assert main(["design", "--stability", "mean_square", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["stability"] == "mean_square" and d["feasible"] and d["stable"]
    assert "mean_square" in d["residuals"] and "convergence" not in d["residuals"]
    assert main(["certify", "--stability", "lyapunov", "--json"]) == 2
    err = capsys.readouterr().err
    assert "--stability must be one of theorem4, mean_square, both" in err
    assert len(err.strip().splitlines()) == 1
