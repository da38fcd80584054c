"""The package's own branch and bound on the gain (``bounds/poly_bnb.py``, issue 20).

References, none of them this module's arithmetic:

* J* of the catalogue (``tests/known_optima.py``: the stored polynomial branch and bound,
  a different bounding technique, and the one-state closed form): ``lower <= J* <= upper``;
* the model's public functions (``predicted_cost``, ``estimation_error_bound``,
  ``rate_bound``) at points sampled in a box: a box's bound must lie below the least J
  of the sampled points that meet P1c, and the intervals must contain the sampled values;
* the least rate any gain reaches, minimised with scipy on the model's ``rate_bound``:
  just below it P1 is infeasible, which the branch and bound must prove (Theorem 4's
  gain-independent floor does not settle it there).

Mutations tried (by hand, reverted): halving the remainder R in ``box_bounds`` (``rem =
0.5 * np.minimum(rem1, rem2)``) is caught by ``test_box_bound_below_sampled_minimum`` (a
box near the optimum then has its bound above the sampled minimum); dropping the test that
the half-space misses the box (no box is ever infeasible) is caught by six tests (the
infeasible instance, the closed form, the catalogue). Not caught: dropping the Hessian's
radius from the second remainder form R2 -- on every box sampled (around Table II's optimum,
at random in its cube, and around the optimum of the hard point (0.999114, 0.06 s, 6)) J is
convex, and the tangent plane of a convex J is itself a valid lower bound there, so no
sampled point can expose it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import FAST
from known_optima import SCALAR, least_loss, scalar_optimum, scenario, stored

from csc_analysis.bounds import poly_bnb as pb
from csc_analysis.bounds.global_opt import INFEASIBLE, OPTIMAL, certify_p1
from csc_analysis.bounds.grid_certify import _loss_key, certify_grid
from csc_analysis.bounds.loss_reduction import reachable_loss
from csc_analysis.errors import InvalidArgumentError
from csc_analysis.model.convergence import rate_bound
from csc_analysis.model.design import P1Problem, predicted_cost
from csc_analysis.model.sensing import estimation_error_bound

_LOSSES: dict = {}


def _loss(prob):
    """The least loss, shared by problems equal in everything it depends on."""
    key = _loss_key(prob)
    if key not in _LOSSES:
        _LOSSES[key] = reachable_loss(prob)
    return _LOSSES[key]


def _model_j_rate(prob, ks, eps):
    """J and Theorem 4's rate of gains ``ks`` (P, n) at loss ``eps`` by the model's public
    functions (instance 0)."""
    sc_x = prob.estimate[0]
    j = predicted_cost(prob.a_tilde, prob.b_tilde, prob.q, prob.r, prob.p_terminal,
                       ks[:, None, :], eps, sc_x, prob.horizon)
    fe = estimation_error_bound(prob.a_tilde, prob.b_tilde, ks[:, None, :], eps,
                                prob.box_lower[0], prob.box_upper[0], prob.bits[0],
                                prob.d_max_s[0], prob.sample_time_s)
    rate = rate_bound(sc_x, ks[:, None, :], eps, fe, prob.a_tilde, prob.b_tilde,
                      prob.b_continuous, prob.p_lyapunov)
    return np.asarray(j, float).reshape(-1), np.asarray(rate, float).reshape(-1)


@pytest.fixture(scope="module")
def table2_problem():
    prob = P1Problem.from_scenario(scenario())
    loss = _loss(prob)
    return prob, loss, pb.gain_problem(prob, loss.eps_lower)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", ["table2", "table2_rho0995_r4", "table2_rho09999",
                                  "table2_r5", "three_state_h2", "two_state",
                                  "two_state_loose", "two_state_stable"])
def test_catalogue_optimum_is_bracketed(name):
    """lower <= J* <= upper at every stored optimum of the catalogue, gap 1e-3 reached
    (fast mode: the entries that share Table II's least loss)."""
    if FAST and name in ("table2_rho0995_r4", "table2_r5", "two_state_loose"):
        pytest.skip("fast mode: an entry needing its own least loss")
    entry = stored()["entries"][name]
    prob = P1Problem.from_scenario(scenario(entry["overrides"] or None))
    res = certify_p1(prob, solver="bnb", gap=1e-3, time_limit_s=20.0, cross_check=False,
                     loss=_loss(prob))
    assert res.status == OPTIMAL, (name, res.reason)
    assert res.verified and res.gap <= 1e-3
    assert res.lower <= entry["upper"], name       # J* <= entry upper
    assert res.upper >= entry["lower"], name       # a verified design costs >= J*


@pytest.mark.timeout(30)
def test_closed_form_optimum_is_bracketed():
    """One state, horizon 1, Theorem 4 binding: J* in closed form (known_optima)."""
    sc = scenario(SCALAR).with_overrides({"control.rho": 0.999})
    ll = least_loss(sc)
    j_lo = scalar_optimum(sc, ll.eps_ref - ll.eps_tol).j_star * (1 - 1e-13)
    j_hi = scalar_optimum(sc, ll.eps_ref).j_star * (1 + 1e-13)
    prob = P1Problem.from_scenario(sc)
    res = certify_p1(prob, solver="bnb", gap=1e-6, time_limit_s=10.0, cross_check=False,
                     loss=_loss(prob))
    assert res.status == OPTIMAL, res.reason
    assert res.lower <= j_hi and res.upper >= j_lo
    assert res.gap <= 1e-6


@pytest.mark.timeout(30)
def test_intervals_contain_the_model(table2_problem):
    """J and the rate at the centre match the model's public functions; J's interval over
    a box contains J at points sampled in it; the gradient matches central differences."""
    prob, loss, gp = table2_problem
    rng = np.random.default_rng(0)
    c = rng.uniform(-0.3, 0.3, (64, 3))
    h = rng.uniform(0.0, 0.1, (64, 3))
    j_c, rate_c = _model_j_rate(prob, c, loss.eps_lower)
    t0 = pb.cost_taylor(gp, c, np.zeros_like(c))
    np.testing.assert_allclose(t0.jm, j_c, rtol=1e-12)
    np.testing.assert_allclose(pb.rate_and_gradient(gp, c)[0], rate_c, rtol=1e-12)
    tb = pb.cost_taylor(gp, c, h)
    for _ in range(8):
        pts = c + h * rng.uniform(-1, 1, c.shape)
        j_p, _ = _model_j_rate(prob, pts, loss.eps_lower)
        assert np.all(np.abs(j_p - tb.jm) <= tb.jr * (1 + 1e-9) + 1e-9 * np.abs(j_p))
    step = 1e-5
    for j in range(3):
        e = np.zeros(3)
        e[j] = step
        fd = (_model_j_rate(prob, c + e, loss.eps_lower)[0]
              - _model_j_rate(prob, c - e, loss.eps_lower)[0]) / (2 * step)
        np.testing.assert_allclose(t0.gm[j], fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())


@pytest.mark.timeout(30)
def test_box_bound_below_sampled_minimum(table2_problem):
    """Each box's bound is below J at every sampled point of the box that meets P1c (the
    model's functions), on boxes around the optimum where the bound is tight; boxes whose
    half-space misses them hold no sampled feasible point."""
    prob, loss, gp = table2_problem
    k_star = np.array(stored()["entries"]["table2"]["gain"])
    rng = np.random.default_rng(1)
    scales = np.array([0.003, 0.01, 0.03, 0.1])
    c = k_star + rng.normal(0, 1, (48, 3)) * np.repeat(scales, 12)[:, None]
    h = np.abs(rng.normal(0, 1, (48, 3))) * np.repeat(scales, 12)[:, None]
    bb = pb.box_bounds(gp, c, h)
    tight = 0
    for i in range(c.shape[0]):
        z = rng.uniform(-1, 1, (4000, 3))
        z[:8] = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
        pts = c[i] + h[i] * z
        j, rate = _model_j_rate(prob, pts, loss.eps_lower)
        ok = rate <= prob.rho[0]
        if not ok.any():
            continue
        jmin = float(j[ok].min())
        assert np.isfinite(bb.lower[i]), i
        assert bb.lower[i] <= jmin, (i, bb.lower[i], jmin)
        tight += (jmin - bb.lower[i]) <= 1e-3 * jmin
    assert tight >= 10  # the check bites: many bounds are within 1e-3 of the sampled min


@pytest.mark.timeout(30)
def test_infeasible_just_below_the_least_rate(table2_problem):
    """With rho below the least rate any gain reaches (by 1e-4, a tenth of the room rho
    leaves at Table II; the least rate by scipy on the model's ``rate_bound``, an
    independent minimisation) the branch and bound proves that no gain of the cube meets
    P1c; just above it (by 1e-5) it finds one and closes the gap."""
    import scipy.optimize

    prob, loss, gp = table2_problem
    res = scipy.optimize.minimize(
        lambda k: float(_model_j_rate(prob, k[None], loss.eps_lower)[1][0]), np.zeros(3),
        method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 1500})
    least = float(res.fun)
    below = pb.branch_and_bound(replace(gp, rho=least - 1e-4), gap=1e-3, time_limit_s=5)
    assert below.status == pb.INFEASIBLE and np.isinf(below.lower)
    above = pb.branch_and_bound(replace(gp, rho=least + 1e-5), gap=1e-3, time_limit_s=5,
                                starts=[res.x])
    assert above.status == pb.OPTIMAL and above.lower <= above.upper < np.inf
    # and through certify_p1: below the gain-independent floor, certified infeasible
    low = P1Problem.from_scenario(scenario({"control.rho": 0.99}))
    out = certify_p1(low, solver="bnb", gap=1e-3, time_limit_s=5.0, cross_check=False,
                     loss=_loss(low))
    assert out.status == INFEASIBLE and np.isinf(out.lower) and not out.verified


def test_refuses_what_it_does_not_cover():
    """A condition without P1c (mean_square: the half-spaces need it): an
    InvalidArgumentError naming what is covered, from certify_p1 and from certify_grid
    (``both`` is covered: tests/test_poly_bnb_both.py)."""
    prob = P1Problem.from_scenario(scenario({"control.stability": "mean_square"}))
    with pytest.raises(InvalidArgumentError, match="theorem4"):
        certify_p1(prob, solver="bnb", time_limit_s=1.0)
    with pytest.raises(InvalidArgumentError, match="theorem4"):  # before any work
        certify_grid(prob, solver="bnb")


@pytest.mark.timeout(60)
def test_grid_line_with_auto(monkeypatch):
    """A line of rho through Table II with solver auto and no Gurobi (the package's default,
    licence-free path): the branch and bound runs first (the search cubes are small at
    D_c,max = 0.1) and settles every point, J* of Table II is bracketed, and the lower ends
    are non-increasing in rho as J* is."""
    from csc_analysis.bounds import grid_certify

    monkeypatch.setattr(grid_certify, "gurobi_available", lambda: False)
    calls = []
    real = pb.certify_bnb
    monkeypatch.setattr(pb, "certify_bnb", lambda *a, **k: calls.append(1) or real(*a, **k))
    scs = [scenario({"control.rho": r}) for r in (0.999, 0.9995)]
    prob = P1Problem.from_scenarios(scs)
    j_star = stored()["entries"]["table2"]
    g = certify_grid(prob, gap=1e-3, time_limit_s=5.0, solver="auto")
    pts = g.points
    assert calls and len(calls) == g.direct  # every certificate was the branch and bound's
    assert all(p.status == OPTIMAL for p in pts), [p.reason for p in pts]
    assert pts[0].lower <= j_star["upper"] and pts[0].upper >= j_star["lower"]
    assert pts[0].lower >= pts[1].lower * (1 - 1e-12)


@pytest.mark.timeout(60)
def test_cli_certify_solver_bnb(capsys):
    """``csc certify --solver bnb --json``: optimal at Table II, J* bracketed, the solver
    named; with ``--stability mean_square`` (no P1c) one line on stderr and exit 2."""
    import json

    from csc_analysis.cli import main

    rc = main(["certify", "--solver", "bnb", "--gap", "1e-3", "--json"])
    out = json.loads(capsys.readouterr().out)
    j_star = stored()["entries"]["table2"]
    assert rc == 0 and out["status"] == OPTIMAL and out["verified"]
    assert out["lower_bound"] <= j_star["upper"] and out["upper_bound"] >= j_star["lower"]
    assert out["solver"] == pb.SOLVER_NAME and out["checks"]["bnb"]["boxes"] > 0
    rc = main(["certify", "--solver", "bnb", "--stability", "mean_square"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "theorem4" in err[0]


@pytest.mark.timeout(60)
def test_the_wall_clock_deadline_stops_the_search(table2_problem, monkeypatch):
    """``certify_p1(solver="bnb", time_limit_s=T)`` ends within T of wall time however little
    CPU the search got (as SCIP's limit does): a clock that runs 0.4 s per reading stops the
    search after a few rounds, long before its CPU limit (the same T) or its gap."""
    import time as real_time
    from types import SimpleNamespace

    prob, loss, gp = table2_problem
    ticks = iter(range(10**6))
    fake = SimpleNamespace(perf_counter=lambda: 0.4 * next(ticks),
                           thread_time=real_time.thread_time)
    monkeypatch.setattr(pb, "time", fake)
    j_star = stored()["entries"]["table2"]
    res = pb.branch_and_bound(gp, gap=1e-12, time_limit_s=30.0, deadline=2.0)
    assert res.status == pb.TIME_LIMIT and res.cpu_seconds < 10.0
    assert res.lower <= j_star["upper"]  # a valid, wider bracket
    out = certify_p1(prob, solver="bnb", gap=1e-12, time_limit_s=2.0, cross_check=False,
                     loss=loss)
    # its CPU limit (the same 2 s) is not what stopped it: a few rounds, ~0.1 s of CPU
    assert out.status == "time_limit" and out.checks["bnb"]["cpu_seconds"] < 1.0
    assert out.lower <= j_star["upper"] and out.upper >= j_star["lower"]
