"""Bandwidth subproblem: the convex (cvxpy/Clarabel) answer against a direct 1-D search on
the budget line built here from the model's public functions (dense grid + Brent)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

from csc_analysis.bounds.bandwidth import least_loss_split, optimal_split
from csc_analysis.model.design import P1Problem
from csc_analysis.model.links import service_rate
from csc_analysis.model.queues import arrival_rate_limit, mean_delivered_delay, packet_loss
from tests.conftest import FAST


def _reference(sc, variant="derived", grid=4001):
    """Least loss on the budget line W_u + W_d = W_0 subject to lambda_u <= lambda_max."""
    w0, d = sc.network.total_bandwidth_hz, sc.network.d_max_s
    up, dn = sc.uplink.params, sc.downlink.params
    lam_u = sc.sensing.bits / sc.plant.sample_time_s
    lo = np.log(2) / up.theta * 1.0001  # Theorem 1's closed forms need theta W/ln 2 > 1
    hi = w0 - np.log(2) / dn.theta * 1.0001

    def loss(w_u):
        w_u = np.atleast_1d(w_u)
        mu_u = service_rate(w_u, up, variant)
        mu_d = service_rate(w0 - w_u, dn, variant)
        ok = (mu_u > 0) & (mu_d > 0)
        lam = arrival_rate_limit(w_u, w0 - w_u, up, dn, sc.network.c_d, variant)
        ok &= lam >= lam_u
        eps = packet_loss(np.where(ok, mu_u, 1.0), np.where(ok, mu_d, 1.0), d)
        return np.where(ok, eps, np.inf)

    w = np.linspace(lo, hi, grid)
    e = loss(w)
    i = int(np.argmin(e))
    res = scipy.optimize.minimize_scalar(lambda x: float(loss(x)[0]),
                                         bounds=(w[i - 1], w[i + 1]), method="bounded",
                                         options={"xatol": 1e-3})
    return (res.x, res.fun) if res.fun < e[i] else (w[i], e[i])


@pytest.mark.parametrize("d_max", [0.06, 0.1] if FAST else [0.06, 0.08, 0.1, 0.3])
def test_matches_direct_search(table2, d_max):
    sc = table2.with_overrides({"network.d_max_s": d_max})
    res = optimal_split(P1Problem.from_scenario(sc), confirm=False)
    w_ref, e_ref = _reference(sc)
    assert res.status == "optimal" and res.kind == "exact"
    assert res.packet_loss == pytest.approx(e_ref, rel=1e-7)
    assert res.w_u == pytest.approx(w_ref, rel=1e-3)  # the loss is flat at the optimum
    assert res.w_u + res.w_d == pytest.approx(sc.network.total_bandwidth_hz, rel=1e-8)
    lo, hi = res.maximin_bracket
    assert lo <= res.packet_loss <= hi  # the rigorous max-min bracket holds


def test_printed_variant_matches_its_direct_search(table2):
    res = optimal_split(P1Problem.from_scenario(table2, variant="printed"), confirm=True)
    _, e_ref = _reference(table2, "printed")
    assert res.packet_loss == pytest.approx(e_ref, rel=1e-7)
    assert res.confirmation.agrees


def test_chernoff_is_vacuous_at_table2(table2):
    # mean closed-loop delay 1/mu_u + 1/mu_d ~ 0.114 s > D_c,max = 0.1 s => bound >= 1
    res = optimal_split(P1Problem.from_scenario(table2))
    assert res.mean_delay > table2.network.d_max_s
    assert res.chernoff.vacuous and res.chernoff.value >= 1.0
    # the conditional mean delay of delivered packets is below D_c,max, as it must be
    assert mean_delivered_delay(res.mu_u, res.mu_d, table2.network.d_max_s) < 0.1


def test_chernoff_is_a_valid_bound_when_not_vacuous(table2):
    sc = table2.with_overrides({"network.d_max_s": 0.3})
    res = optimal_split(P1Problem.from_scenario(sc))
    assert not res.chernoff.vacuous
    assert res.packet_loss <= res.chernoff.value < 1.0


def test_no_feasible_split_is_reported(table2):
    # r = 200 bits per sample at T_d = 0.1 s: lambda_u = 2000 bit/s, more than the
    # ~880 bit/s the uplink reaches even with the whole budget
    sc = table2.with_overrides({"sensing.bits": 200})
    res = optimal_split(P1Problem.from_scenario(sc))
    assert res.status == "infeasible" and np.isnan(res.packet_loss)


@pytest.mark.parametrize(("variant", "d_max", "bits"),
                         [("derived", 0.06, 4), ("derived", 0.1, 8), ("printed", 0.1, 4)])
def test_least_loss_split_matches_direct_search_and_frontier(table2, variant, d_max, bits):
    # the solver-free least loss (used by the sweep's lower bound) against the independent
    # reference search of this file and the Pareto-frontier optimum (cone programs)
    sc = table2.with_overrides({"network.d_max_s": d_max, "sensing.bits": bits})
    prob = P1Problem.from_scenario(sc, variant=variant)
    res = least_loss_split(prob)
    _, e_ref = _reference(sc, variant)
    frontier = optimal_split(prob, chernoff_points=0, confirm=False)
    assert res.status == "optimal"
    assert res.packet_loss == pytest.approx(e_ref, rel=1e-7)
    assert abs(res.packet_loss - frontier.packet_loss) <= 1e-6 * frontier.packet_loss
    assert res.w_u + res.w_d == pytest.approx(sc.network.total_bandwidth_hz, rel=1e-12)
    lo, hi = frontier.feasible_interval
    assert lo <= res.w_u <= hi
    assert res.feasible_interval == pytest.approx(frontier.feasible_interval, rel=1e-12)


def test_least_loss_split_reports_no_feasible_split(table2):
    res = least_loss_split(P1Problem.from_scenario(table2.with_overrides({"sensing.bits": 200})))
    assert res.status == "infeasible" and np.isnan(res.packet_loss)
