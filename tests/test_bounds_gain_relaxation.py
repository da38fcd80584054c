"""The McCormick relaxation on a box of gains (bounds/gain_relaxation.py).

References are independent of the relaxation: simulated trajectories of random gains for the
interval bounds, the model's own Theorem 4 residual (``evaluate_designs``) for P1c's interval on
u_0, and cvxpy's own solve of the compiled program for the direct path.
"""

from __future__ import annotations

import numpy as np
import pytest

from csc_analysis.bounds.gain_branch import least_loss_bracket
from csc_analysis.bounds.gain_relaxation import (
    capped_intervals,
    cost_caps,
    gain_relaxation_program,
    p1c_input_interval,
)
from csc_analysis.bounds.global_model import gain_radius, reduced_data, state_intervals
from csc_analysis.bounds.loss_reduction import reachable_loss
from csc_analysis.model.design import evaluate_designs
from csc_analysis.optimize import solve_p1
from tests.test_bounds_global_opt import _problem


def test_capped_intervals_contain_every_cheap_trajectory():
    prob, sc = _problem()
    loss = reachable_loss(prob)
    d = reduced_data(prob, loss.eps_lower)
    rng = np.random.default_rng(5)
    k_lo, k_hi = np.array([[-0.3, -4.0, -5.0]]), np.array([[0.5, 3.0, 2.0]])
    # infinite caps: the plain interval propagation of global_model
    plain = capped_intervals(prob.a_tilde, prob.b_tilde, d.keep, d.x0, k_lo, k_hi,
                             prob.horizon)
    ref = state_intervals(prob.a_tilde, prob.b_tilde, d.keep, d.x0, k_lo, k_hi, prob.horizon)
    for a, b in zip(plain, ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    # with the caps of a cutoff U: every sampled gain whose model cost is <= U has its
    # whole (simulated) trajectory inside the intervals
    de = solve_p1(prob, seed=0, settings=sc.de)
    ub = 1.3 * de.cost
    x_cap, u_cap = cost_caps(prob, d, ub / d.scale**2)
    xl, xh, ul, uh = capped_intervals(prob.a_tilde, prob.b_tilde, d.keep, d.x0, k_lo, k_hi,
                                      prob.horizon, x_cap, u_cap)
    k = rng.uniform(k_lo, k_hi, (20000, 1, 3))
    ev = evaluate_designs(prob, k[None], np.full((1, k.shape[0]), loss.w_u),
                          np.full((1, k.shape[0]), loss.w_d))
    cheap = ev.cost[0] <= ub
    assert cheap.sum() > 100
    x = np.broadcast_to(d.x0, (k.shape[0], 3)).copy()
    keep = 1.0 - ev.packet_loss[0][:, None]
    for t in range(prob.horizon):
        u = np.einsum("pij,pj->pi", k, x)
        assert np.all(u[cheap] >= ul[t] - 1e-12) and np.all(u[cheap] <= uh[t] + 1e-12)
        x = x @ prob.a_tilde.T + keep * (u @ prob.b_tilde.T)
        assert np.all(x[cheap] >= xl[t + 1] - 1e-9) and np.all(x[cheap] <= xh[t + 1] + 1e-9)
    assert np.all(np.isfinite(xh)) and np.max(xh) < np.max(ref[1])  # the caps did cut


def test_direct_value_agrees_with_cvxpy_unpacking():
    """The node path (status and value straight from Clarabel on the compiled map) against
    cvxpy's own solve of the same Parameters, at the root box of Table II."""
    prob, sc = _problem()
    loss = least_loss_bracket(prob)
    d = reduced_data(prob, loss.eps_lower)
    r = min(gain_radius(d), prob.gain_bound)
    k_lo, k_hi = np.full((1, 3), -r), np.full((1, 3), r)
    ub = solve_p1(prob, seed=0, settings=sc.de).cost / d.scale**2
    x_cap, u_cap = cost_caps(prob, d, ub)
    iv = capped_intervals(prob.a_tilde, prob.b_tilde, d.keep, d.x0, k_lo, k_hi,
                          prob.horizon, x_cap, u_cap)
    program = gain_relaxation_program(prob, cutoff=True)
    program.set_box(d, k_lo, k_hi, r, *iv, ub)
    st, val, gain = program.solve()
    assert st == "optimal" and gain is None
    st2, val2, gain2 = program.solve(want_gain=True)
    assert st2 == "optimal" and val == pytest.approx(val2, rel=1e-9)
    assert np.all(gain2 >= k_lo - 1e-7) and np.all(gain2 <= k_hi + 1e-7)
    program.problem.solve(solver="CLARABEL")  # cvxpy's whole path, no compiled map
    assert program.problem.value == pytest.approx(val, rel=1e-7)


@pytest.mark.parametrize("over", [{}, {"control.rho": 0.99856155, "network.d_max_s": 0.070526}])
def test_p1c_input_interval_holds_every_gain_meeting_theorem4(over):
    prob, _ = _problem(over)
    loss = reachable_loss(prob)
    d = reduced_data(prob, loss.eps_min)
    lo, hi = p1c_input_interval(d)
    rng = np.random.default_rng(2)
    r = min(gain_radius(d), prob.gain_bound)
    k = rng.uniform(-r, r, (40000, 1, 3)) * rng.uniform(0, 1, (40000, 1, 1)) ** 2
    ev = evaluate_designs(prob, k[None], np.full((1, k.shape[0]), loss.w_u),
                          np.full((1, k.shape[0]), loss.w_d))
    ok = ev.residuals["convergence"][0] <= 0  # P1c met (Theorem 4 at the estimate)
    assert ok.sum() > 200 and (~ok).sum() > 200
    u0 = (k[:, 0, :] @ d.x0)[ok]  # K X^_0 / |X^_0|
    assert np.all(u0 >= lo[0]) and np.all(u0 <= hi[0])
    assert np.min(u0) - lo[0] < 0.05 * (hi[0] - lo[0])  # and the interval is not loose
    assert hi[0] - np.max(u0) < 0.05 * (hi[0] - lo[0])
