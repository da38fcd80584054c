"""Global solver for P1 (bounds/global_opt.py, global_model.py, loss_reduction.py).

References are independent of SCIP: a scalar plant with N = 1 solved by hand (J quadratic in
K, Theorem 4 an interval found by root finding on the model's public rate bound), brute-force
grids over the gain of a two-state plant, dense (W_u, W_d) grids of the full model for the
bandwidth reduction, and DE designs over several seeds (the dual bound must stay below each).
SCIP runs get small instances or time limits.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize
from conftest import crash_scip

from csc_analysis.bounds.global_model import rate_floor, reduced_data
from csc_analysis.bounds.global_opt import (
    ERROR,
    INFEASIBLE,
    OPTIMAL,
    STATUSES,
    TIME_LIMIT,
    certify_batch,
    certify_p1,
    verify_design,
)
from csc_analysis.bounds.loss_reduction import REACHABLE, reachable_loss, transfer_gain
from csc_analysis.errors import InvalidArgumentError
from csc_analysis.model.convergence import rate_bound
from csc_analysis.model.design import P1Problem, evaluate_designs, predicted_cost
from csc_analysis.model.links import LinkParams, effective_capacity
from csc_analysis.model.sensing import estimation_error_bound
from csc_analysis.optimize import solve_p1
from csc_analysis.scenario import preset

SCALAR = {"plant.a": [[0.5]], "plant.b": [[1.0]], "weights.q": [[1.0]], "weights.r": [[1.0]],
          "weights.p": [[1.0]], "control.horizon": 1, "control.initial_state": [-50.0],
          "sensing.box_lower": [-100.0], "sensing.box_upper": [100.0]}
TWO_STATE = {"plant.a": [[0.0, 1.0], [0.0, -0.5]], "plant.b": [[0.0], [1.0]],
             "weights.q": [[1.0, 0.0], [0.0, 1.0]], "weights.r": [[0.1]],
             "weights.p": [[1.0, 0.0], [0.0, 1.0]], "control.horizon": 3,
             "control.initial_state": [-20.0, 1.0], "sensing.box_lower": [-50.0, -50.0],
             "sensing.box_upper": [50.0, 50.0], "control.rho": 0.999}


def _problem(over=None, variant="derived"):
    sc = preset("table2").with_overrides(over) if over else preset("table2")
    return P1Problem.from_scenario(sc, variant=variant), sc


# -------------------------------------------------------------------- the reduction


def test_reachable_loss_brackets_a_dense_grid_of_the_full_model():
    prob, _ = _problem()
    loss = reachable_loss(prob)
    assert loss.status == REACHABLE
    assert loss.eps_lower <= loss.eps_min and loss.width < 1e-9
    # full model on a 2-D grid of splits (budget not forced): every feasible split's loss
    # lies in [eps_lower, eps_max], and the grid comes close to both ends
    w0 = float(prob.total_bandwidth_hz[0])
    g = np.geomspace(30.0, w0, 500)  # from below the domain edge ln2/theta_u ~ 35 Hz
    wu, wd = np.meshgrid(g, g)
    ok = (wu + wd <= w0).ravel()
    wu, wd = wu.ravel()[ok], wd.ravel()[ok]
    k = np.zeros((1, wu.size, 1, 3))
    ev = evaluate_designs(prob, k, wu[None], wd[None])
    feas = ((ev.residuals["arrival_limit"] <= 0) & (ev.residuals["link_domain"] < 0))[0]
    eps = ev.packet_loss[0][feas]
    assert eps.min() >= loss.eps_lower and eps.max() <= loss.eps_max
    assert eps.min() - loss.eps_min < 1e-3
    # the closed-form upper end is the loss at the corner C_u = lambda_u, C_d = c_d lambda_u
    # (found here by root finding on the public capacity function), a feasible split
    lam, cd = float(prob.lambda_u[0]), float(prob.c_d[0])
    up = LinkParams(*(float(v[0]) for v in (prob.uplink.theta, prob.uplink.snr_linear,
                                             prob.uplink.beta)))
    dn = LinkParams(*(float(v[0]) for v in (prob.downlink.theta, prob.downlink.snr_linear,
                                             prob.downlink.beta)))
    edge = lambda lp: np.log(2.0) / lp.theta * (1 + 1e-12)  # noqa: E731 (a = 1: C -> -inf)
    w1 = scipy.optimize.brentq(lambda w: effective_capacity(w, up) - lam, edge(up), 1e4,
                               xtol=1e-12)
    w2 = scipy.optimize.brentq(lambda w: effective_capacity(w, dn) - cd * lam, edge(dn), 1e4,
                               xtol=1e-12)
    ev = evaluate_designs(prob, np.zeros((1, 1, 1, 3)), np.array([[w1 * (1 + 1e-9)]]),
                          np.array([[w2 * (1 + 1e-9)]]))
    assert ev.residuals["arrival_limit"][0, 0] <= 0
    assert ev.packet_loss[0, 0] == pytest.approx(loss.eps_max, abs=1e-6)


def test_transfer_gain_maps_full_model_designs_to_cheaper_feasible_ones():
    """Reduction step 2 against the full model: random designs at random splits, moved to
    the least-loss split, stay feasible and cost no more."""
    prob, _ = _problem()
    loss = reachable_loss(prob)
    rng = np.random.default_rng(7)
    w0 = float(prob.total_bandwidth_hz[0])
    wu = rng.uniform(2e5, 1.3e6, 4000)
    wd = (w0 - wu) * rng.uniform(0.3, 1.0, wu.size)
    k = rng.normal(0, 1, (4000, 1, 3)) * np.array([0.3, 0.1, 0.1])
    ev = evaluate_designs(prob, k[None], wu[None], wd[None])
    feas = ev.feasible[0]
    assert feas.sum() > 50
    eps = ev.packet_loss[0][feas]
    moved = transfer_gain(k[feas], eps[:, None, None], loss.eps_min)
    ev2 = evaluate_designs(prob, moved[None], np.full((1, feas.sum()), loss.w_u),
                           np.full((1, feas.sum()), loss.w_d))
    assert ev2.feasible.all()
    assert np.all(ev2.cost[0] <= ev.cost[0][feas] * (1 + 1e-12))
    assert np.all(np.abs(moved) <= np.abs(k[feas]) + 1e-15)


# -------------------------------------------------------------------- known answers


def _scalar_reference(prob, eps):
    """Min of J over the Theorem 4 interval for n = m = N = 1, from public model functions:
    J is a convex quadratic in K, so the optimum is its vertex clipped to the interval."""
    args = (prob.a_tilde, prob.b_tilde, prob.b_continuous, prob.p_lyapunov)
    x = prob.estimate[0]

    def rate(kv):
        kk = np.atleast_1d(kv).reshape(-1, 1, 1)
        fe = estimation_error_bound(prob.a_tilde, prob.b_tilde, kk, eps, prob.box_lower[0],
                                    prob.box_upper[0], int(prob.bits[0]),
                                    float(prob.d_max_s[0]), prob.sample_time_s)
        return rate_bound(x, kk, eps, fe, *args) - float(prob.rho[0])

    grid = np.linspace(-prob.gain_bound, prob.gain_bound, 20001)
    r = rate(grid)
    inside = np.flatnonzero(r <= 0)
    lo = scipy.optimize.brentq(lambda v: rate(v)[0], grid[inside[0] - 1], grid[inside[0]],
                               xtol=1e-14)
    hi = scipy.optimize.brentq(lambda v: rate(v)[0], grid[inside[-1]], grid[inside[-1] + 1],
                               xtol=1e-14)
    a, b, keep = prob.a_tilde[0, 0], prob.b_tilde[0, 0], 1 - eps
    q, rr, pf = prob.q[0, 0], prob.r[0, 0], prob.p_terminal[0, 0]
    k_vertex = -pf * a * keep * b / (rr + pf * keep**2 * b**2)  # dJ/dK = 0 (w = 1, derived)
    k_star = min(max(k_vertex, lo), hi)
    j = float(predicted_cost(prob.a_tilde, prob.b_tilde, prob.q, prob.r, prob.p_terminal,
                             [k_star], eps, x, 1))
    del q
    return j, k_star, (lo, hi)


@pytest.mark.parametrize("rho", [0.999, 0.9])
def test_scalar_plant_matches_the_hand_solution(rho):
    over = {**SCALAR, "control.rho": rho}
    prob, _ = _problem(over)
    res = certify_p1(prob, gap=1e-6, time_limit_s=20, cross_check=False)
    assert res.status == OPTIMAL, res.reason
    loss = res.loss
    j_lo, _, _ = _scalar_reference(prob, loss.eps_lower)
    j_hi, k_hi, interval = _scalar_reference(prob, loss.eps_min)
    assert res.lower <= j_lo * (1 + 1e-9)
    assert res.upper >= j_hi * (1 - 1e-9)
    assert res.upper <= j_hi * (1 + 2e-6)
    assert interval[0] - 1e-9 <= res.gain[0, 0] <= interval[1] + 1e-9
    assert abs(res.gain[0, 0] - k_hi) < 1e-3 * max(1.0, abs(k_hi))


def test_two_state_plant_agrees_with_a_brute_force_grid():
    prob, _ = _problem(TWO_STATE)
    res = certify_p1(prob, gap=1e-5, time_limit_s=20, cross_check=False)
    assert res.status == OPTIMAL, res.reason
    g = np.linspace(-prob.gain_bound, prob.gain_bound, 801)
    k1, k2 = np.meshgrid(g, g)
    k = np.stack([k1.ravel(), k2.ravel()], axis=-1).reshape(1, -1, 1, 2)
    p = k.shape[1]
    ev = evaluate_designs(prob, k, np.full((1, p), res.w_u), np.full((1, p), res.w_d))
    best = float(ev.cost[0][ev.feasible[0]].min())
    assert res.lower <= best  # no grid design beats the dual bound
    assert res.upper <= best * (1 + 1e-9)  # and the certified design is at least as good
    # refine the grid around the certified gain: it is locally optimal
    c = res.gain[0]
    h = 0.02
    k1, k2 = np.meshgrid(np.linspace(c[0] - h, c[0] + h, 201), np.linspace(c[1] - h, c[1] + h,
                                                                            201))
    k = np.stack([k1.ravel(), k2.ravel()], axis=-1).reshape(1, -1, 1, 2)
    p = k.shape[1]
    ev = evaluate_designs(prob, k, np.full((1, p), res.w_u), np.full((1, p), res.w_d))
    fine = float(ev.cost[0][ev.feasible[0]].min())
    assert res.lower <= fine and abs(res.upper - fine) <= 1e-4 * fine


def test_table2_at_rho_099_is_certified_infeasible():
    prob, _ = _problem({"control.rho": 0.99})
    res = certify_p1(prob, cross_check=False)
    assert res.status == INFEASIBLE and res.lower == np.inf and res.gain is None
    d = reduced_data(prob, res.loss.eps_lower)
    assert rate_floor(d) > 0.99
    # independent: a grid over the gain box at the least-loss split finds nothing feasible
    rng = np.random.default_rng(3)
    k = rng.uniform(-10, 10, (1, 20000, 1, 3)) * rng.uniform(0, 1, (1, 20000, 1, 1)) ** 3
    ev = evaluate_designs(prob, k, np.full((1, 20000), res.loss.w_u),
                          np.full((1, 20000), res.loss.w_d))
    assert ev.rate_bound.min() > 0.99


# -------------------------------------------------------------------- Table II and DE


@pytest.fixture(scope="module")
def table2_certified():
    prob, sc = _problem()
    de = solve_p1(prob, seed=0, settings=sc.de)
    return prob, sc, de, certify_p1(prob, warm_start=de, time_limit_s=60)


def test_table2_is_certified_and_its_incumbent_verified(table2_certified):
    prob, _, de, res = table2_certified
    assert res.status == OPTIMAL and res.gap <= 1e-4 and res.verified
    assert res.lower <= de.cost and res.upper <= de.cost * (1 + 1e-9)
    ev = evaluate_designs(prob, res.gain[None, None], np.array([[res.w_u]]),
                          np.array([[res.w_d]]))
    assert ev.feasible[0, 0] and ev.cost[0, 0] == pytest.approx(res.upper, rel=1e-14)
    assert np.all(np.abs(res.gain) <= prob.gain_bound)
    assert res.checks["below_convex_bound"] is False
    assert res.checks["convex_lower_bound"] <= res.lower
    assert res.tolerances["feastol"] > 0 and res.solver.startswith("SCIP")
    assert res.status in STATUSES


def test_table2_against_brute_force_with_two_gain_entries_fixed(table2_certified):
    """Two entries of K fixed at the certified gain, a fine grid over the third (the whole
    box and a close-up): no grid design beats the dual bound, and none beats the certified
    design by more than the gap."""
    prob, _, _, res = table2_certified
    for j in range(3):
        vals = np.concatenate([np.linspace(-10, 10, 20001),
                               res.gain[0, j] + np.linspace(-1e-3, 1e-3, 2001)])
        k = np.broadcast_to(res.gain, (vals.size, 1, 3)).copy()
        k[:, 0, j] = vals
        p = vals.size
        ev = evaluate_designs(prob, k[None], np.full((1, p), res.w_u), np.full((1, p),
                                                                               res.w_d))
        best = float(ev.cost[0][ev.feasible[0]].min())
        assert res.lower <= best
        assert best >= res.upper * (1 - res.gap)


@pytest.mark.parametrize("over", [{}, {"control.rho": 0.995, "sensing.bits": 4},
                                  {"network.d_max_s": 0.08}])
def test_dual_bound_below_every_de_design(over):
    prob, sc = _problem(over)
    res = certify_p1(prob, gap=1e-3, time_limit_s=3, cross_check=False)
    assert res.status in (OPTIMAL, TIME_LIMIT), res.reason
    for seed in range(4):
        de = solve_p1(prob, seed=seed, settings=sc.de)
        if de.feasible:
            assert res.lower <= de.cost


def test_verification_repairs_a_solver_point_outside_p1c(table2_certified):
    prob, _, de, res = table2_certified
    # push the certified gain just outside Theorem 4 (as a feasibility tolerance would)
    k = res.gain * 1.0
    for _ in range(60):
        ev = evaluate_designs(prob, k[None, None], np.array([[res.w_u]]),
                              np.array([[res.w_d]]))
        if ev.residuals["convergence"][0, 0] > 0:
            break
        k = k * (1 + 1e-9)
    assert ev.residuals["convergence"][0, 0] > 0
    got = verify_design(prob, k, res.w_u, res.w_d, [de.gain])
    assert got is not None and got[3].startswith("repaired")
    ev = evaluate_designs(prob, got[0][None, None], np.array([[res.w_u]]),
                          np.array([[res.w_d]]))
    assert ev.feasible[0, 0] and got[1] == pytest.approx(res.upper, rel=1e-6)
    # no anchor: the point pulled inside from the solver's point serves as one, and the
    # design it gives is feasible and as cheap as the certified one (to 1e-6)
    got = verify_design(prob, k, res.w_u, res.w_d, [])
    ev = evaluate_designs(prob, got[0][None, None], np.array([[res.w_u]]),
                          np.array([[res.w_d]]))
    assert ev.feasible[0, 0] and got[1] == pytest.approx(res.upper, rel=1e-6)


def test_time_limit_gives_a_valid_bracket():
    prob, sc = _problem({"network.d_max_s": 0.06})
    de = solve_p1(prob, seed=0, settings=sc.de)
    res = certify_p1(prob, warm_start=de, time_limit_s=0.5, cross_check=False)
    assert res.status == TIME_LIMIT
    assert res.lower <= res.upper <= de.cost * (1 + 1e-9) and res.verified
    assert res.gap == pytest.approx((res.upper - res.lower) / res.upper)


def test_time_limit_before_any_bound_reports_no_bound():
    # a limit far shorter than SCIP's presolve: SCIP's "minus infinity" (-1e20 scaled) must
    # not come back as a finite number; the bracket is then (-inf, J of a verified design]
    prob, _ = _problem({"network.d_max_s": 0.06})
    res = certify_p1(prob, time_limit_s=1e-6, cross_check=False)
    assert res.status == TIME_LIMIT
    assert res.lower == -np.inf or res.lower >= 0.0
    assert res.gap == np.inf or res.gap <= 1.0


# -------------------------------------------------------------------- variants and input


def test_printed_variant_is_certified_where_defined():
    prob, _ = _problem(variant="printed")
    res = certify_p1(prob, gap=1e-3, time_limit_s=20, cross_check=False)
    assert res.status == OPTIMAL, res.reason
    ev = evaluate_designs(prob, res.gain[None, None], np.array([[res.w_u]]),
                          np.array([[res.w_d]]))
    assert ev.feasible[0, 0]


def test_printed_variant_refused_where_theorem2_is_singular():
    # identical links and c_d = 1: the least-loss split is W_u = W_d, where mu_u = mu_d and
    # the printed loss is 0/0 (the split found lies within its cancellation)
    sym = {"downlink.snr_db": 30.0, "downlink.theta": 0.02, "network.c_d": 1.0}
    prob, _ = _problem(sym, variant="printed")
    with pytest.raises(InvalidArgumentError, match="printed"):
        certify_p1(prob, cross_check=False)
    out = certify_batch(prob, cross_check=False)
    assert out[0].status == ERROR and "printed" in out[0].reason


@pytest.mark.parametrize("kw", [{"gap": 0.0}, {"gap": 1.0}, {"time_limit_s": 0.0},
                                {"time_limit_s": -1.0}])
def test_bad_input_names_the_argument(kw):
    prob, _ = _problem()
    name = next(iter(kw))
    with pytest.raises(InvalidArgumentError, match=name):
        certify_p1(prob, **kw)


# -------------------------------------------------------------------- report section


def test_certification_section_renders_the_brackets(tmp_path):
    from csc_analysis.report.certify import certification_section, headline_points
    from csc_analysis.report.html import render

    sc = preset("table2")
    sec = certification_section(sc, tmp_path, fast=True, progress=False)
    assert sec.available and sec.id == "certify"
    assert (tmp_path / "certify.json").is_file()
    labels = [label for label, _ in headline_points(sc)]
    assert list(sec.data) == labels
    page = render("t", [sec], {})
    for label in labels:
        r = sec.data[label]
        assert r["status"] in STATUSES
        assert r["lower"] <= r["de_cost"]  # the bound holds against DE
        assert f"{r['de_gap']:.2e}" in page and f"{r['lower']:.6g}" in page
        assert r["convex_gap"] >= r["de_gap"]  # never looser than the convex bound
    assert any("certified" in f for f in sec.findings)


def test_missing_or_crashing_solver_yields_no_unproved_bound(monkeypatch):
    import csc_analysis.bounds.global_opt as go

    prob, _ = _problem()

    def missing():
        raise ImportError("No module named 'pyscipopt'")

    monkeypatch.setattr(go, "solver_version", missing)
    res = certify_p1(prob, cross_check=False)
    assert res.status == ERROR and "PySCIPOpt" in res.reason
    assert res.lower == -np.inf and res.upper == np.inf and res.gain is None
    monkeypatch.undo()

    crash_scip(monkeypatch)
    res = certify_p1(prob, cross_check=False)
    assert res.status == ERROR and "crashed" in res.reason
    assert res.lower == -np.inf and res.gain is None and not res.verified
