"""Invariants of ``bounds/global_opt.py``'s certificate that the bracket tests do not see
(issue 23, item 4: killers of the mutation run's survivors, ``benchmarks/README.md``).

References: the result record's rule as ``CertifyResult`` documents it (``gap = (upper -
lower) / upper``; no gap without both ends), the closed-form exact rate of a scalar loop,
and P1's scale invariance: with the initial state and the quantizer box multiplied by s,
the quantized estimate, E_0, X_M'X_M (hence F_e) scale by s^2 and every ratio of Theorem 4
is unchanged, so K* is the same and J* scales by s^2 (``tests/known_optima.py`` closed
forms at both scales, checked here); the farthest gain that meets P1c, found with the
model's own Theorem 4 bound (one input: exact along the extreme direction), for the ball
``gain_radius`` hands to SCIP and the gain branch.

Found by it and fixed: ``gain_radius`` used max(E_0, alpha) + beta t_1 as a lower bound of
F_e, which it is not where E_0 > alpha (Tr(A~'A~) < 1): the ball excluded feasible gains.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from known_optima import SCALAR, TWO_STATE, least_loss, scalar_optimum, scenario
from solver_doubles import misreporting_scip

from csc_analysis.bounds import global_opt as go
from csc_analysis.bounds.global_opt import ERROR, INFEASIBLE, OPTIMAL, TIME_LIMIT, certify_p1
from csc_analysis.bounds.loss_reduction import reachable_loss
from csc_analysis.model.design import P1Problem, evaluate_designs


@pytest.fixture(scope="module")
def loss():
    """The package's least-loss record of SCALAR's links (W_0, bits, the links: neither
    rho, nor B, nor the box and the initial state enter), shared by the certificates."""
    return reachable_loss(P1Problem.from_scenario(scenario(SCALAR)))


@pytest.fixture(scope="module")
def scalar_optimum_case():
    sc = scenario(SCALAR)
    ll = least_loss(sc)
    opt = scalar_optimum(sc, ll.eps_ref)
    lo = scalar_optimum(sc, ll.eps_ref - ll.eps_tol).j_star
    return P1Problem.from_scenario(sc), opt, (lo * (1 - 1e-13), opt.j_star * (1 + 1e-13))


@pytest.fixture(scope="module")
def scalar():
    # _result reads only the split of the loss record (for a design's w_u, w_d)
    return P1Problem.from_scenario(scenario(SCALAR)), SimpleNamespace(w_u=1e6, w_d=2e6)


def test_result_record_gap_and_design_fields(scalar):
    """Every path of ``_result``: the gap only where both ends are finite and ordered (a
    cost below 1 included), nan for infeasible and error, inf otherwise; the design's
    fields and its exact rate eps a~^2 + keep (a~ + b~K)^2."""
    prob, loss = scalar
    tol = {"gap": 1e-4}
    k = np.array([[-1.5]])
    a, b = prob.a_tilde[0, 0], prob.b_tilde[0, 0]

    def res(status, **kw):
        return go._result(status, prob, 0.0, tol, loss, **kw)

    r = res(OPTIMAL, lower=0.25, design=(k, 0.5, 0.3), solver="S", solver_status="ok",
            nodes=7, reason="why")
    assert r.gap == 0.5 and r.lower == 0.25 and r.upper == 0.5 and r.verified
    assert r.gain is k and r.packet_loss == 0.3 and (r.w_u, r.w_d) == (loss.w_u, loss.w_d)
    assert r.mean_square_rate == pytest.approx(0.3 * a * a + 0.7 * (a + b * k[0, 0]) ** 2,
                                               rel=1e-13)
    assert (r.solver, r.solver_status, r.nodes, r.reason) == ("S", "ok", 7, "why")
    assert r.stability == prob.stability and r.loss is loss and r.tolerances == tol
    assert res(OPTIMAL, lower=2.0, design=(k, 2.0, 0.3)).gap == 0.0
    # a loss above 1 (the unclipped closed form) is clipped for the exact rate
    assert res(OPTIMAL, lower=1.0, design=(k, 2.0, 1.5)).mean_square_rate == \
        pytest.approx(a * a, rel=1e-13)
    inf = res(INFEASIBLE, lower=5.0, design=(k, 2.0, 0.3))
    assert inf.lower == inf.upper == np.inf and np.isnan(inf.gap) and inf.gain is None
    assert not inf.verified and inf.mean_square_rate is None and inf.w_u is None
    assert res(TIME_LIMIT).gap == np.inf  # no end at all
    assert res(TIME_LIMIT, design=(k, 2.0, 0.3)).gap == np.inf  # no lower end
    assert res(TIME_LIMIT, lower=1.0).gap == np.inf  # no upper end
    assert np.isnan(res(ERROR, lower=3.0, design=(k, 2.0, 0.3)).gap)  # lower > upper
    assert np.isnan(res(ERROR).gap)
    bare = res(ERROR)
    assert (bare.solver, bare.solver_status, bare.nodes, bare.reason) == ("", "", 0, "")
    assert bare.lower == -np.inf and bare.upper == np.inf and bare.gain is None


@pytest.mark.timeout(60)
def test_certificate_is_scale_invariant(loss):
    """Initial state and box times 1e-3: the closed form's J* times 1e-6 and K* unchanged;
    the certificate brackets it with the requested relative gap, reported as such, and its
    convex cross-check stays below it."""
    sc1 = scenario(SCALAR)
    s = 1e-3
    sc = scenario({**SCALAR, "control.initial_state": [-50.0 * s],
                   "sensing.box_lower": [-100.0 * s], "sensing.box_upper": [100.0 * s]})
    ll1, ll = least_loss(sc1), least_loss(sc)
    o1, o = scalar_optimum(sc1, ll1.eps_ref), scalar_optimum(sc, ll.eps_ref)
    assert o.j_star == pytest.approx(s * s * o1.j_star, rel=1e-12) and o.gain == o1.gain
    j_lo = scalar_optimum(sc, ll.eps_ref - ll.eps_tol).j_star * (1 - 1e-13)
    j_hi = o.j_star * (1 + 1e-13)
    res = certify_p1(P1Problem.from_scenario(sc), gap=1e-5, time_limit_s=20,
                     cross_check=True, loss=loss)
    assert res.status == OPTIMAL and j_hi < 1.0
    # the convex cross-check at that scale: below J* and below SCIP's lower end
    assert res.checks["convex_status"] == "optimal" and not res.checks["below_convex_bound"]
    assert res.checks["convex_lower_bound"] <= min(j_hi, res.lower * (1 + 1e-9))
    assert res.lower <= j_hi and res.upper >= j_lo and res.upper <= j_hi * (1 + 1e-5)
    assert res.gap == pytest.approx((res.upper - res.lower) / res.upper, rel=1e-12)
    assert 0.0 <= res.gap <= 1e-5
    assert res.gain[0, 0] == pytest.approx(o.gain, abs=1e-3)


@pytest.mark.timeout(60)
def test_a_null_input_column_leaves_the_scalar_optimum(loss):
    """B = [1, 0] with R = I: the second input acts on nothing, so P1c confines no ball of
    gains (gain_radius inf: M'PM is singular) and the optimum is the one-input closed form
    with K_2 = 0 (its input only costs)."""
    from csc_analysis.bounds.global_model import gain_radius, reduced_data

    sc1 = scenario(SCALAR)
    ll = least_loss(sc1)
    sc = scenario({**SCALAR, "plant.b": [[1.0, 0.0]], "weights.r": [[1.0, 0.0], [0.0, 1.0]]})
    prob = P1Problem.from_scenario(sc)
    assert gain_radius(reduced_data(prob, ll.eps_ref)) == np.inf
    j_hi = scalar_optimum(sc1, ll.eps_ref).j_star * (1 + 1e-13)
    j_lo = scalar_optimum(sc1, ll.eps_ref - ll.eps_tol).j_star * (1 - 1e-13)
    res = certify_p1(prob, gap=1e-5, time_limit_s=20, cross_check=False, loss=loss)
    assert res.status == OPTIMAL, res.reason
    assert res.lower <= j_hi and res.upper >= j_lo and res.upper <= j_hi * (1 + 1e-5)
    assert abs(res.gain[1, 0]) < 1e-2


# ---------------------------------------------------------------- a solver that lies


def _lying_scip(monkeypatch, *, status=None, dual_factor=1.0, sols=True):
    """SCIP solves the model for real, then reports ``status`` (None: its own), its dual
    bound times ``dual_factor`` and (``sols`` False) no solutions."""
    misreporting_scip(monkeypatch, status=status, dual_factor=dual_factor, sols=sols)




@pytest.mark.timeout(60)
def test_solver_claims_that_contradict_the_verified_design_are_errors(monkeypatch, loss,
                                                                      scalar_optimum_case):
    """A dual bound 20 % above a verified design: error, both ends reported as they are;
    "optimal" with no solution and no warm start: error without a design; "optimal" with
    a dual bound at half of J* and only the warm start: error (the gap is not met);
    "timelimit" likewise: a time-limited bracket [J*/2, the warm start's cost]."""
    prob, opt, (j_lo, j_hi) = scalar_optimum_case
    warm = np.array([[1.1 * opt.gain]])  # feasible (P1c's interval), not optimal
    with monkeypatch.context() as m:
        _lying_scip(m, dual_factor=1.2)
        res = certify_p1(prob, gap=1e-5, cross_check=False, loss=loss)
    assert res.status == ERROR and "not trusted" in res.reason and res.verified
    assert res.lower == pytest.approx(1.2 * opt.j_star, rel=1e-4) and res.lower > res.upper
    assert j_lo <= res.upper <= j_hi * (1 + 1e-5) and np.isnan(res.gap)
    with monkeypatch.context() as m:
        _lying_scip(m, status="optimal", sols=False)
        res = certify_p1(prob, gap=1e-5, cross_check=False, loss=loss)
    assert res.status == ERROR and "no candidate passed" in res.reason
    assert res.gain is None and res.upper == np.inf and not res.verified
    for st, want in (("optimal", ERROR), ("timelimit", TIME_LIMIT)):
        with monkeypatch.context() as m:
            _lying_scip(m, status=st, dual_factor=0.5, sols=False)
            res = certify_p1(prob, gap=1e-5, cross_check=False, warm_start=warm,
                             loss=loss)
        assert res.status == want, (st, res.reason)
        assert res.lower == pytest.approx(0.5 * opt.j_star, rel=1e-4) and res.lower < j_lo
        assert res.upper > j_hi and res.gain[0, 0] == pytest.approx(warm[0, 0], rel=1e-9)
        assert res.gap == pytest.approx((res.upper - res.lower) / res.upper, rel=1e-12)
        assert ("gap" in res.reason) if want == ERROR else ("time limit" in res.reason)


def _farthest_feasible_gain(prob, w_u, w_d):
    """sup |K|_F over {K : Theorem 4's bound <= rho} for one input and two states, by the
    model alone: the bound depends on K only through u = K X^ and s = |K|_F^2 (M'PM and
    B~'B~ are scalars), as va + keep (2 g u + G u^2 + F_e(s) M'PM s), so its least value
    at every s is at the same u* (bounded Brent at one s); the gains K = u* X^'/|X^|^2 +
    c v' (v a unit vector orthogonal to X^, c^2 = s - u*^2/|X^|^2) then reach every s, and
    the largest feasible s is bracketed by rounds of 31 points per evaluation."""
    import scipy.optimize

    x = prob.estimate[0]
    xx = float(x @ x)
    v = np.array([-x[1], x[0]]) / np.sqrt(xx)
    rho = float(prob.rho[0])

    def rates(u, s):
        s = np.atleast_1d(np.asarray(s, float))
        k = u * x / xx + np.sqrt(np.maximum(s - u * u / xx, 0.0))[:, None] * v
        p = s.size
        ev = evaluate_designs(prob, k.reshape(1, p, 1, 2), np.full((1, p), w_u),
                              np.full((1, p), w_d))
        return ev.rate_bound[0]

    s0 = 1e6
    h = np.sqrt(s0 * xx)
    u_star = scipy.optimize.minimize_scalar(lambda u: float(rates(u, s0)[0]), bounds=(-h, h),
                                            method="bounded", options={"xatol": 1e-12 * h}).x
    lo, hi = u_star**2 / xx, s0
    assert rates(u_star, lo)[0] <= rho < rates(u_star, hi)[0]
    for _ in range(12):  # s to ~1e-12 relative: finer than gain_radius's 1e-9 margin
        fr = lo + (hi - lo) * np.arange(1, 32) / 32.0
        ok = rates(u_star, fr) <= rho
        bad = np.flatnonzero(~ok)
        if bad.size:
            lo, hi = (fr[bad[0] - 1] if bad[0] > 0 else lo), fr[bad[0]]
        else:
            lo = fr[-1]
    return np.sqrt(lo), np.sqrt(hi)


@pytest.mark.parametrize(("a", "d_max"), [([[0.0, 1.0], [0.0, -0.5]], 0.1),
                                          ([[-5.0, 0.0], [0.0, -5.0]], 0.1),
                                          ([[-5.0, 0.0], [0.0, -5.0]], 1.2)])
def test_gain_ball_holds_every_feasible_gain(a, d_max):
    """``gain_radius`` against the farthest gain meeting P1c: never below it, and (one
    input: M'PM and B~'B~ scalars, so the ball's inequalities are exact along the extreme
    direction) within 1e-6 of it. A~ = 0.5 I has Tr(A~'A~) < 1, alpha < E_0: the ball of
    max(E_0, alpha) + beta t_1 excluded feasible gains there (fixed in gain_radius); at
    D_c,max = 1.2 s the loss is ~2e-8, beta with it, and F_e >= E_0 gives the radius."""
    from csc_analysis.bounds.global_model import gain_radius, reduced_data

    sc = scenario({**TWO_STATE, "plant.a": a, "de.gain_bound": 1e4,
                   "network.d_max_s": d_max})
    prob = P1Problem.from_scenario(sc)
    ll = least_loss(sc)
    w_d = sc.network.total_bandwidth_hz - ll.w_u
    eps = float(evaluate_designs(prob, np.zeros((1, 1, 1, 2)), np.array([[ll.w_u]]),
                                 np.array([[w_d]])).packet_loss[0, 0])
    d = reduced_data(prob, eps)
    far_lo, far_hi = _farthest_feasible_gain(prob, ll.w_u, w_d)
    radius = gain_radius(d)
    assert far_lo <= radius <= far_hi * (1 + 1e-6), (far_lo, radius, far_hi)
    assert (d.alpha < d.e0) == (a[0][0] == -5.0)


@pytest.mark.timeout(60)
def test_a_zero_estimate_is_answered_not_crashed_on(loss):
    """X^_0 = 0 (initial state 0 in the middle of the quantizer's two cells on [-1, 3]):
    J = 0 for every gain, and Theorem 4's bound divides by |X^_0|_P^2 = 0, which
    ``evaluate_designs`` counts as +inf (no gain passes the verification). Found by the
    mutation run (the gain bound's ``X^_0 = 0`` answer was unreachable): ``reduced_data``
    divided by |X^_0|_P^2 = 0 and both certificates raised ZeroDivisionError. Now: the
    gain bound answers 0 (a lower bound of any J), ``certify_p1`` P1 infeasible (no
    solver), as the verification says; ``mean_square`` (no P1c) an error with the
    reason."""
    from csc_analysis.bounds.gain_branch import gain_relaxation_bound

    sc = scenario({**SCALAR, "control.initial_state": [0.0], "sensing.box_lower": [-1.0],
                   "sensing.box_upper": [3.0], "sensing.bits": 1})
    prob = P1Problem.from_scenario(sc)
    assert not np.any(prob.estimate)
    ev = evaluate_designs(prob, np.array([[[[0.0]], [[-1.0]]]]), np.full((1, 2), loss.w_u),
                          np.full((1, 2), loss.w_d))
    assert np.all(ev.cost == 0) and not ev.feasible.any()
    gb = gain_relaxation_bound(prob, upper=5.0)
    assert gb.status == "target" and gb.value == 0.0 and gb.reason == "X^_0 = 0: J = 0"
    assert (gb.nodes, gb.solves) == (0, 0) and gb.gap == 1.0 and gb.eps == gb.loss.eps_lower
    res = certify_p1(prob, cross_check=False)
    assert res.status == INFEASIBLE and res.solver_status == "not run" and "divides" in res.reason
    ms = certify_p1(P1Problem.from_scenario(sc.with_overrides(
        {"control.stability": "mean_square"})), cross_check=False)
    assert ms.status == ERROR and "X^_0 = 0" in ms.reason
