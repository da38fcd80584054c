"""Invariants of ``bounds.gain_branch.gain_relaxation_bound`` that its own tests do not pin
(issue 23, item 4: killers of the mutation run's survivors, ``benchmarks/README.md``).

References: the one-state closed forms of ``tests/known_optima.py``; P1's scale invariance
(initial state and quantizer box times s: J* times s^2, ``test_invariants_certify.py``).
"""

from __future__ import annotations

import pytest
from known_optima import SCALAR, least_loss, scalar_optimum, scenario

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
