"""The loss table against the per-point LMI bisections it replaces; monotonicity in the
loss; the batched Theorem 4 scan against :func:`conservatism`; the compiled relaxation
against a freshly compiled one.

References: :func:`csc_analysis.bounds.lmi.best_rate` and ``max_tolerable_loss`` at each
sampled point (their own bisection, certificates re-checked in numpy; the
``max_tolerable_loss`` points stored in tests/data by tests/loss_table_references.py, one
recomputed per run), and for the AGV the closed form ``b(eps) = sqrt(eps)`` (Elia's bound
with the double eigenvalue 1 of A~, attained: ``lmi`` module docstring), so
``e(rho) = rho^2`` for rho < 1.
"""

from __future__ import annotations

import numpy as np
import pytest
from loss_table_references import load as load_bisections

from csc_analysis.bounds import lmi
from csc_analysis.bounds.loss_table import best_rate_bracket, loss_table, max_loss_bracket
from csc_analysis.bounds.mean_square import mean_square_rate
from csc_analysis.errors import InvalidArgumentError
from csc_analysis.scenario import table2

TOL = 1e-6  # the per-point bisections' tolerance


#: the plants: Table II's AGV, and a second plant with two inputs and an unstable coupled A~
#: (solver claims count there)
PLANTS = {"agv": (table2().plant.a_tilde, table2().plant.b_tilde),
          "two_input": (np.array([[1.05, 0.2, 0.0], [0.0, 0.97, 0.3], [0.1, 0.0, 1.02]]),
                        np.array([[0.0, 0.1], [0.1, 0.0], [0.05, 0.08]]))}
#: the rates at which the per-point max_tolerable_loss bisection is the reference (stored)
MAX_LOSS_RHOS = {"agv": [0.5, 0.9, 0.999], "two_input": [0.6, 0.95]}
#: the stored point of two_input recomputed in every run (the cheaper of its two, ~3 s)
RECOMPUTED = 1


@pytest.fixture(scope="module")
def agv():
    a, b = PLANTS["agv"]
    return a, b, loss_table(a, b)


@pytest.fixture(scope="module")
def two_input():
    a, b = PLANTS["two_input"]
    nodes = np.concatenate([np.linspace(0.0, 0.6, 13), [0.8, 1.0]])
    return a, b, loss_table(a, b, nodes)


def _overlap(a, b):
    return max(a[0], b[0]) <= min(a[1], b[1]) + 1e-12


@pytest.mark.parametrize("case", ["agv", "two_input"])
def test_best_rate_brackets_contain_the_per_point_answer(case, request):
    a, b, table = request.getfixturevalue(case)
    rng = np.random.default_rng(5)
    losses = np.r_[rng.uniform(0.0, 0.55, 4), table.losses[3]]
    lo, hi = best_rate_bracket(table, losses)
    for e, l_t, h_t in zip(losses, lo, hi, strict=True):
        ref = lmi.best_rate(a, b, float(e))
        assert ref.certificate_verified
        assert _overlap((l_t, h_t), ref.rate_interval), (e, (l_t, h_t), ref.rate_interval)
        assert l_t - TOL <= ref.rate <= h_t + TOL * max(1.0, h_t), (e, l_t, h_t, ref.rate)
        # the upper end is the exact rate of some gain: never below the true best rate
        assert h_t >= ref.rate_interval[0] - 1e-12


def test_agv_brackets_hold_the_closed_form(agv):
    _, _, table = agv
    e = np.linspace(0.0, 1.0, 37)
    lo, hi = best_rate_bracket(table, e)
    truth = np.sqrt(e)
    assert np.all(lo <= truth + 1e-12) and np.all(truth <= hi + 1e-12)
    assert np.max((hi - lo)[1:]) < 1e-4  # tight, not merely valid (at 0 the per-point
    # bisection stops at the same 9e-4: deadbeat gains approach rate 0 only in the limit)
    rho = np.array([0.5, 0.9, 0.99, 0.999, 0.9999])
    t_lo, t_hi = max_loss_bracket(table, rho)
    assert np.all(t_lo <= rho**2 + 1e-12) and np.all(rho**2 <= t_hi + 1e-12)


@pytest.mark.parametrize("case", ["agv", "two_input"])
def test_max_loss_brackets_overlap_the_per_point_bisection(case, request):
    """The per-point bisections are stored (tests/loss_table_references.py, 1.5-4.5 s a
    point); the stored AGV intervals hold the closed form rho^2, and one two_input point is
    recomputed here: the stored values are what ``max_tolerable_loss`` gives."""
    a, b, table = request.getfixturevalue(case)
    rhos = MAX_LOSS_RHOS[case]
    stored = load_bisections(case, a, b, rhos)
    if case == "agv":
        for r, s in zip(rhos, stored, strict=True):
            s_lo, s_hi = s["loss_interval"]
            assert s_lo <= r**2 <= s_hi and s_hi - s_lo <= 2 * TOL, (r, s)
    else:
        live = lmi.max_tolerable_loss(a, b, rhos[RECOMPUTED])
        s = stored[RECOMPUTED]
        assert live.certificate_verified
        assert live.loss == pytest.approx(s["loss"], abs=TOL), (live.loss, s)
        np.testing.assert_allclose(live.loss_interval, s["loss_interval"], rtol=0, atol=TOL)
    lo, hi = max_loss_bracket(table, rhos)
    for r, l_t, h_t, ref in zip(rhos, lo, hi, stored, strict=True):
        assert ref["certificate_verified"]
        assert _overlap((l_t, h_t), ref["loss_interval"]), (r, (l_t, h_t), ref["loss_interval"])
        # the per-point answer (its certified lower end) lies in the table's bracket, up to
        # the per-point bisection's tolerance
        assert l_t - 2 * TOL <= ref["loss"] <= h_t + 1e-12, (r, l_t, h_t, ref["loss"])


def test_a_rate_no_gain_reaches_is_reported_infeasible():
    """An uncontrollable eigenvalue 1.2: no gain beats rate 1.44 at any loss."""
    a, b = np.diag([1.2, 0.5]), np.array([[0.0], [1.0]])
    table = loss_table(a, b, [0.0, 0.5, 1.0])
    assert table.rate_lower[0] == pytest.approx(1.44)
    lo, hi = max_loss_bracket(table, [1.0, 1.5])
    assert np.isnan(lo[0]) and hi[0] == 0.0
    assert lo[1] == hi[1] == 1.0  # the open loop (K = 0) already reaches 1.5 at any loss


@pytest.mark.parametrize("case", ["agv", "two_input"])
def test_monotone_in_the_loss(case, request):
    """The docstring's proof, step by step on random gains: c K at e1 never has a larger
    exact rate than K at e2 (c = (1-e2)/(1-e1)); and the table's brackets at increasing
    losses are ordered (lower at e1 <= upper at e2)."""
    a, b, table = request.getfixturevalue(case)
    rng = np.random.default_rng(11)
    m, n = b.shape[1], a.shape[0]
    for _ in range(40):
        e1, e2 = np.sort(rng.uniform(0.0, 0.999, 2))
        k = rng.normal(scale=3.0, size=(m, n))
        c = (1 - e2) / (1 - e1)
        r1 = float(mean_square_rate(a, b, c * k, e1))
        r2 = float(mean_square_rate(a, b, k, e2))
        assert r1 <= r2 * (1 + 1e-10) + 1e-14, (e1, e2, r1, r2)
    e = np.linspace(0.0, 1.0, 41)
    lo, hi = best_rate_bracket(table, e)
    assert np.all(np.maximum.accumulate(lo) <= hi + 1e-12)
    assert np.all(np.diff(table.rate_lower) >= -1e-12)  # lower ends rest on monotone facts


def test_bad_nodes_and_losses_are_refused(agv):
    sc = table2()
    with pytest.raises(InvalidArgumentError, match="losses"):
        loss_table(sc.plant.a_tilde, sc.plant.b_tilde, [0.0, 0.5])
    with pytest.raises(InvalidArgumentError, match=r"losses must lie in \[0, 1\]"):
        best_rate_bracket(agv[2], [0.2, 1.5])
    lo, hi = best_rate_bracket(agv[2], [np.nan, 0.25])  # no loss, no bracket
    assert np.isnan(lo[0]) and np.isnan(hi[0]) and lo[1] <= 0.5 <= hi[1]


def test_direction_scan_equals_conservatism():
    from csc_analysis.bounds.theorem4 import conservatism, direction_scan
    from csc_analysis.model.design import P1Problem

    scs = [table2().with_overrides({"sensing.bits": r, "network.d_max_s": d})
           for r, d in [(4, 0.06), (6, 0.08), (8, 0.1)]]
    prob = P1Problem.from_scenarios(scs)
    rng = np.random.default_rng(2)
    k = rng.normal(size=(3, 1, 3))
    eps = np.array([0.05, 0.3, 0.7])
    seeds = np.array([1, 22, 333])
    scan = direction_scan(prob, k, eps, seeds, n_directions=64)
    best = lmi.best_rate(prob.a_tilde, prob.b_tilde, 0.3)
    for i in range(3):
        c = conservatism(prob, k[i], float(eps[i]), instance=i, seed=int(seeds[i]),
                         n_directions=64,
                         best=best if eps[i] == 0.3 else lmi.best_rate(
                             prob.a_tilde, prob.b_tilde, float(eps[i]), polish=False))
        for v in ("printed", "derived"):
            assert scan.worst[v][i] == pytest.approx(c.directions[v].maximum, rel=1e-13)
            assert scan.at_state[v][i] == pytest.approx(c.bound_at_state[v], rel=1e-13)


def test_compiled_relaxation_reused_equals_a_fresh_one():
    """One compiled program re-solved for several instances gives what a program
    compiled for that instance alone gives (the Parameters are really reset)."""
    from csc_analysis.bounds.lower_bound import RelaxationProgram, p1_lower_bound
    from csc_analysis.model.design import P1Problem

    scs = [table2().with_overrides({"control.rho": rho, "sensing.bits": r})
           for rho, r in [(0.9999, 8), (0.999, 5), (0.9995, 6)]]
    prob = P1Problem.from_scenarios(scs)
    shared = RelaxationProgram(prob.instance(0))
    for i in (0, 1, 2, 0):
        one = prob.instance(i)
        a = p1_lower_bound(one, program=shared)
        b = p1_lower_bound(one, program=RelaxationProgram(one), split=a.split)
        assert a.status == b.status
        if np.isfinite(b.value):
            assert a.value == pytest.approx(b.value, rel=1e-6)
