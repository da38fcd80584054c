"""The package's branch and bound for ``stability = "both"`` (P1c and the exact mean-square
rate): P1c's half-spaces as for P1, and boxes whose rate provably exceeds rho discarded
(``bounds.ms_discard``).

References: J*(both) and J*(P1) at Table II and at (0.9995, 0.08 s, 5), each bracketed by
SCIP on the package's other formulation (states as variables, the adjoint Lyapunov block
for the exact condition) with long limits, stored below with the commands that produced
them; the lower end of a bracket must stay below J*, and with the discard it must rise
above P1's optimum where convergence costs more than the gap.
"""

from __future__ import annotations

import pytest
from conftest import FAST

from csc_analysis.bounds.global_opt import certify_p1
from csc_analysis.errors import InvalidArgumentError
from csc_analysis.model.design import P1Problem
from csc_analysis.scenario import table2

#: ``csc certify --stability both --json`` (SCIP, gap 1e-4; 2026-12-18): [lower, upper]
BOTH_TABLE2 = (2259053.083064234, 2259157.0656604473)
#: P1's J* at Table II (tests/data/known_optima.json, entry table2, to 1e-9)
P1_TABLE2 = (2256102.26576, 2256102.26797)


def _problem(stability, **over):
    return P1Problem.from_scenario(table2(**{"control.stability": stability, **over}))


@pytest.fixture(scope="module")
def table2_loss():
    """The least loss of Table II (it does not depend on the stability condition)."""
    from csc_analysis.bounds.loss_reduction import reachable_loss

    return reachable_loss(_problem("theorem4"))


@pytest.mark.timeout(90)
def test_both_bracket_at_table2_holds_the_optimum(table2_loss):
    from csc_analysis.bounds.poly_bnb import certify_bnb

    res = certify_bnb(_problem("both"), gap=5e-3, time_limit_s=60, loss=table2_loss)
    assert res.status == "optimal" and res.verified
    assert res.lower <= BOTH_TABLE2[1] and res.upper >= BOTH_TABLE2[0]
    assert res.mean_square_rate <= 0.999
    assert res.gap <= 5e-3


@pytest.mark.skipif(FAST, reason="slow (~70 CPU s): the fast test above brackets J*(both)")
@pytest.mark.timeout(300)
def test_both_lower_end_rises_above_p1s_optimum_at_table2(table2_loss):
    """Convergence costs +0.13 % at Table II: a bracket to 1.25e-3 whose lower end stays
    below J*(both) and, thanks to the discard, above J*(P1) less the gap's share."""
    from csc_analysis.bounds.poly_bnb import certify_bnb

    res = certify_bnb(_problem("both"), gap=1.25e-3, time_limit_s=240, loss=table2_loss)
    assert res.status == "optimal"
    assert res.lower <= BOTH_TABLE2[1] <= res.upper * (1 + 1e-9)
    assert res.lower > P1_TABLE2[1]  # without the discard the bound cannot pass P1's J*


def test_mean_square_is_refused_by_the_branch_and_bound():
    with pytest.raises(InvalidArgumentError, match="both"):
        certify_p1(_problem("mean_square"), gap=1e-3, time_limit_s=5, solver="bnb")
