"""The sweep's optional tighter lower bound (``sweep.gain_branch_nodes``): the McCormick
relaxation branched on K, combined with the free-input relaxation by taking the larger.

References are independent of both relaxations: the chunk's DE designs and the design that
SCIP's certificate re-verified (every feasible design's cost is >= J*, so >= any lower
bound), and the certificate's own bracket (the bound must not exceed its upper end).
"""

from __future__ import annotations

import numpy as np
import pytest

from csc_analysis.errors import InvalidArgumentError
from csc_analysis.model.design import P1Problem
from csc_analysis.scenario import table2
from csc_analysis.sweep import ChunkTask, compute_chunk, make_grid
from csc_analysis.sweep.compute import VARIABLES

BASE = table2().with_overrides({"de.max_generations": 25})
AXES = {"control.rho": [0.995, 0.999], "sensing.bits": [4, 6]}  # (0.995, 6) infeasible


@pytest.fixture(scope="module")
def chunk():
    g = make_grid(AXES, BASE, {"chunk_size": 4, "gain_branch_nodes": 32})
    return g, compute_chunk(ChunkTask(g, 0, np.arange(4)))


def test_tight_bound_is_valid_and_never_below_the_free_input_bound(chunk):
    from csc_analysis.bounds.global_opt import OPTIMAL, certify_p1

    g, ds = chunk
    for v in ("lower_bound_free_input", "gain_bound_boxes"):
        assert v in ds and v in VARIABLES
    lb, free = ds["lower_bound"].values, ds["lower_bound_free_input"].values
    cost, feas = ds["cost"].values, ds["feasible"].values > 0
    assert np.all(lb >= free)
    assert np.all(ds["gain_bound_boxes"].values >= 0)
    for i in range(4):
        if not feas[i]:
            assert lb[i] == np.inf  # (0.995, 6): Theorem 4's floor exceeds rho
            continue
        assert lb[i] <= cost[i]
        res = certify_p1(P1Problem.from_scenario(g.scenario(i)), gap=1e-3, time_limit_s=20,
                         cross_check=False)
        assert res.status == OPTIMAL and res.verified
        assert lb[i] <= res.upper * (1 + 1e-12)
    # it is tighter: at Table II's (0.999, 6) the free-input bound leaves ~23 %, the branch
    # gets within the 10 % target of the design
    i = int(np.flatnonzero((ds["control.rho"].values == 0.999)
                           & (ds["sensing.bits"].values == 6))[0])
    assert (cost[i] - free[i]) / cost[i] > 0.15
    assert ds["gap"].values[i] == pytest.approx((cost[i] - lb[i]) / cost[i])
    assert ds["gap"].values[i] <= 0.1


def test_gain_branch_off_keeps_the_fingerprint_and_the_variables():
    a = make_grid(AXES, BASE, {"chunk_size": 4})
    b = make_grid(AXES, BASE, {"chunk_size": 4, "gain_branch_nodes": 0,
                               "gain_branch_gap": 0.2})
    c = make_grid(AXES, BASE, {"chunk_size": 4, "gain_branch_nodes": 8})
    assert a.options.identity() == b.options.identity() != c.options.identity()
    assert "gain_branch_nodes" not in a.options.identity()


@pytest.mark.parametrize("opts", [{"gain_branch_nodes": -1}, {"gain_branch_nodes": 1.5},
                                  {"gain_branch_nodes": "many"}, {"gain_branch_gap": 0.0},
                                  {"gain_branch_gap": 1.0}, {"gain_branch_gap": True},
                                  {"gain_branch_gap": float("nan")}])
def test_gain_branch_options_bad_input(opts):
    with pytest.raises(InvalidArgumentError) as exc:
        make_grid(AXES, BASE, opts)
    assert f"sweep.{next(iter(opts))}" in str(exc.value)
