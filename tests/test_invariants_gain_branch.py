"""Invariants of ``bounds.gain_branch.gain_relaxation_bound`` that its own tests do not pin
(issue 23, item 4: killers of the mutation run's survivors, ``benchmarks/README.md``).

References: the one-state closed forms of ``tests/known_optima.py``; P1's scale invariance
(initial state and quantizer box times s: J* times s^2, ``test_invariants_certify.py``).
"""

from __future__ import annotations

import time

import pytest
from known_optima import SCALAR, least_loss, p1b_need, scalar_optimum, scenario

from csc_analysis.bounds.gain_branch import ROOT_ONLY, TARGET, gain_relaxation_bound
from csc_analysis.errors import InvalidArgumentError
from csc_analysis.model.design import P1Problem


def _bracket(sc):
    ll = least_loss(sc)
    return (scalar_optimum(sc, ll.eps_ref - ll.eps_tol).j_star * (1 - 1e-13),
            scalar_optimum(sc, ll.eps_ref).j_star * (1 + 1e-13))


@pytest.mark.timeout(60)
def test_instance_of_a_batch_and_a_cost_below_one():
    """A batch (rho 0.9, 0.999): the default instance is the first, ``instance=1`` the
    second. Each bound, with the cutoff 0.1 % above its J* and a 0.3 % target, ends within
    it below J* (a wrong instance is caught either way: a smaller J* puts the bound below
    the bracket, a larger one prunes every box, and the value is then the cutoff, above
    J*). The same at scale 1e-3 (J* ~ 0.05 < 1: the cutoff still applies). Without an
    upper bound: the root relaxation alone, below J*."""
    scs = [scenario(SCALAR).with_overrides({"control.rho": r}) for r in (0.9, 0.999)]
    batch = P1Problem.from_scenarios(scs)
    small = scenario({**SCALAR, "control.initial_state": [-50.0 * 1e-3],
                      "sensing.box_lower": [-0.1], "sensing.box_upper": [0.1]})
    for prob, inst, sc in ((batch, None, scs[0]), (batch, 1, scs[1]),
                           (P1Problem.from_scenario(small), None, small)):
        j_lo, j_hi = _bracket(sc)
        kw = {} if inst is None else {"instance": inst}
        gb = gain_relaxation_bound(prob, upper=1.001 * j_hi, target_gap=3e-3, max_nodes=32,
                                   **kw)
        assert gb.status == TARGET and j_lo * (1 - 3e-3) <= gb.value <= j_hi, (inst, gb)
    assert j_hi < 1.0
    root = gain_relaxation_bound(batch, instance=1)
    j_lo, j_hi = _bracket(scs[1])
    assert root.status == ROOT_ONLY and root.value <= j_hi and root.upper == float("inf")


def test_refuses_what_is_not_a_problem():
    with pytest.raises(InvalidArgumentError, match="problem must be a P1Problem, got str"):
        gain_relaxation_bound("P1")


@pytest.mark.timeout(60)
@pytest.mark.parametrize("obbt", [False, True])
def test_record_of_a_branched_bound_on_a_stored_optimum(obbt):
    """``two_state`` (J* stored to 1e-9, ``tests/data/known_optima.json``), the cutoff 0.1 %
    above J*, a 0.2 % target: the bound ends below J* and within the target, with and
    without the root's bound tightening (``obbt``, off by default: a tightened box must
    still hold the optimum); the record's fields: the gap of the given upper bound, the
    loss at or below the least loss's lower end (the cheap bracket is ~1e-7 below it), the
    root's bound below the final one, the nodes within the budget, the time within the
    call's, the loss record and the kept constraints."""
    from known_optima import stored

    from csc_analysis.bounds.gain_branch import KEPT_CONSTRAINTS
    from csc_analysis.bounds.loss_reduction import REACHABLE

    e = stored()["entries"]["two_state"]
    prob = P1Problem.from_scenario(scenario(e["overrides"]))
    up = 1.001 * e["upper"]
    t0 = time.perf_counter()
    gb = gain_relaxation_bound(prob, upper=up, target_gap=2e-3, max_nodes=64, obbt=obbt)
    elapsed = time.perf_counter() - t0
    assert gb.status == TARGET and gb.reason == "" and gb.kind == "bound"
    assert up * (1 - 2e-3) <= gb.value <= e["lower"]
    assert gb.upper == up and gb.gap == pytest.approx((up - gb.value) / up, rel=1e-12)
    eps_lo = e["eps_ref"] - e["eps_tol"]
    assert eps_lo - 1e-6 <= gb.eps <= eps_lo
    assert gb.loss.status == REACHABLE and gb.loss.eps_lower == gb.eps
    assert gb.root_value <= gb.value and 1 <= gb.nodes <= 64 and gb.solves >= 1
    assert gb.unsolved == 0 and 0 < gb.seconds <= elapsed
    assert gb.kept_constraints == KEPT_CONSTRAINTS


def test_early_answers_carry_no_search():
    """rho 0.1 % below the analytic floor (``known_optima.scalar_optimum``): infeasible
    before any box is solved, and no gap even with an upper bound; the loss is the cheap
    bracket's lower end, at most ~1e-7 below the least loss's. W_0 at half the least total
    that meets P1b (``known_optima.p1b_need``): no split, said so, nothing solved."""
    sc = scenario(SCALAR)
    ll = least_loss(sc)
    floor = scalar_optimum(sc, ll.eps_ref).floor
    prob = P1Problem.from_scenario(sc.with_overrides({"control.rho": floor * (1 - 1e-3)}))
    gb = gain_relaxation_bound(prob, upper=1e6)
    assert gb.status == "infeasible" and gb.value == float("inf") and "floor" in gb.reason
    assert gb.gap != gb.gap and gb.upper == 1e6 and gb.root_value != gb.root_value
    assert (gb.nodes, gb.solves, gb.unsolved) == (0, 0, 0)
    assert ll.eps_ref - ll.eps_tol - 1e-6 <= gb.eps <= ll.eps_ref - ll.eps_tol
    # W_0 at half the least total that meets P1b (independent root finding): no split
    w0 = 0.5 * p1b_need(sc)
    far = P1Problem.from_scenario(sc.with_overrides({"network.total_bandwidth_hz": w0}))
    gf = gain_relaxation_bound(far, upper=1e6)
    assert gf.status == "infeasible" and gf.value == float("inf") and gf.gap != gf.gap
    assert gf.reason.startswith("no feasible bandwidth split: ") and len(gf.reason) > 29
    assert (gf.nodes, gf.solves) == (0, 0) and gf.loss.status == "infeasible"


@pytest.mark.timeout(60)
def test_a_cutoff_below_the_optimum_and_an_unsolved_root(monkeypatch):
    """``two_state`` with the cutoff at half its stored J*: no design is below it, the root
    relaxation under the cutoff is infeasible, and the bound is the cutoff itself (<= J*),
    said so, after one box. Then every relaxation "unknown" (the solver wrapped): no bound,
    and the unsolved root counted once (its four widened tries are its solves)."""
    from known_optima import stored

    from csc_analysis.bounds import gain_relaxation as gr

    e = stored()["entries"]["two_state"]
    prob = P1Problem.from_scenario(scenario(e["overrides"]))
    half = 0.5 * e["lower"]
    gb = gain_relaxation_bound(prob, upper=half)
    assert gb.status == TARGET and gb.value == half == gb.root_value and gb.gap == 0.0
    assert gb.reason == "the root relaxation is infeasible under the cutoff J <= upper"
    assert gb.nodes == 1 and gb.solves == 0 and gb.unsolved == 0  # the cost caps decide
    # the cutoff 0.1 % below J*: the root is feasible, every box below it is pruned in turn,
    # and the bound is the cutoff; a 1e-9 target in 4 boxes: the node budget ends it
    near = gain_relaxation_bound(prob, upper=0.999 * e["lower"], target_gap=1e-9)
    assert near.status == TARGET and near.value == 0.999 * e["lower"] and near.nodes > 1
    short = gain_relaxation_bound(prob, upper=e["upper"], target_gap=1e-9, max_nodes=4)
    assert short.status == "node_limit" and short.value <= e["lower"] and short.gap > 1e-9
    root = gain_relaxation_bound(prob)  # no upper bound: the root only
    assert root.status == "root_only" and root.reason == "no upper bound: root only"
    assert root.value <= e["lower"] and root.nodes == 1 and root.gap != root.gap
    monkeypatch.setattr(gr.GainRelaxationProgram, "solve",
                        lambda self, *a, **k: ("unknown", float("nan"), None))
    un = gain_relaxation_bound(prob, upper=e["upper"])
    assert un.status == "unknown" and un.value != un.value and un.nodes == 1
    assert un.reason == "the root relaxation was not solved"
    assert un.unsolved == 1 and un.solves == 4  # WIDEN, 5 WIDEN, 0, 20 WIDEN, then SCS


def test_between_floor_and_threshold_the_root_relaxation_is_infeasible():
    """One state at D_c,max = 0.15 s (``known_optima.scalar_optimum``: floor 0.288,
    threshold 0.514): halfway between them P1 is infeasible (no gain in the box meets
    P1c), and so is the root relaxation, without an upper bound; said so, after one box."""
    sc = scenario({**SCALAR, "network.d_max_s": 0.15})
    ll = least_loss(sc)
    o = scalar_optimum(sc, ll.eps_ref)
    rho = 0.5 * (o.floor + o.threshold)
    gb = gain_relaxation_bound(P1Problem.from_scenario(sc.with_overrides({"control.rho": rho})))
    assert gb.status == "infeasible" and gb.value == float("inf") and gb.nodes == 1
    assert gb.reason == "the root relaxation is infeasible, hence P1 is (solver's claim)"


@pytest.mark.timeout(60)
@pytest.mark.parametrize("obbt", [False, True])
def test_a_cutoff_a_hair_above_the_optimum_keeps_the_bound_below_it(obbt):
    """One state at rho 0.9 (closed form), the cutoff 1e-9 above J* and a target of 1e-12:
    the boxes' values carry the relaxation's margin, so however far the search goes the
    bound stays at or below J*, with and without the root's tightening."""
    sc = scenario(SCALAR).with_overrides({"control.rho": 0.9})
    ll = least_loss(sc)
    j = scalar_optimum(sc, ll.eps_ref).j_star
    gb = gain_relaxation_bound(P1Problem.from_scenario(sc), upper=j * (1 + 1e-9),
                               target_gap=1e-12, max_nodes=8, obbt=obbt)
    assert gb.value <= j * (1 + 1e-13), (gb.value / j - 1, gb.status)
