"""Lower bound on P1: never above a feasible cost found by random search
(``model.design.evaluate_designs``), equal to a backward Riccati recursion when the
Theorem 4 part is dropped, and the gap arithmetic."""

from __future__ import annotations

import numpy as np
import pytest

from csc_analysis.bounds.lower_bound import EPS_MARGIN, optimality_gap, p1_lower_bound
from csc_analysis.errors import InvalidArgumentError
from csc_analysis.model.design import P1Problem, evaluate_designs
from tests.conftest import FAST


def _random_feasible_costs(prob, rng, n=4000):
    scale = np.array([0.05, 0.1, 0.02]) * rng.choice([0.1, 1.0, 10.0], size=(n, 1))
    k = (rng.uniform(-1, 1, (n, 3)) * scale).reshape(1, n, 1, 3)
    k[0, : n // 8] = rng.uniform(-10, 10, (n // 8, 1, 3))  # some from the full DE box
    w0 = float(prob.total_bandwidth_hz[0])
    w_u = rng.uniform(0.05, 0.95, (1, n)) * w0
    w_d = (w0 - w_u) * rng.uniform(0.9, 1.0, (1, n))
    ev = evaluate_designs(prob, k, w_u, w_d)
    return ev.cost[0][ev.feasible[0]]


@pytest.mark.parametrize("seed", range(2 if FAST else 5))
def test_never_above_a_feasible_cost_on_random_scenarios(table2, seed):
    rng = np.random.default_rng(seed)
    sc = table2.with_overrides({
        "control.rho": float(rng.uniform(0.999, 0.99995)),
        "network.d_max_s": float(rng.choice([0.07, 0.08, 0.1, 0.2])),
        "sensing.bits": int(rng.integers(5, 8)),
        "control.initial_state": [float(rng.uniform(-100, -20)), float(rng.uniform(-2, 2)),
                                  float(rng.uniform(-2, 2))],
    })
    for variant in ("derived", "printed"):
        prob = P1Problem.from_scenario(sc, variant=variant)
        lb = p1_lower_bound(prob)
        costs = _random_feasible_costs(prob, rng)
        if lb.status == "infeasible":
            assert costs.size == 0  # a certified-infeasible P1 has no feasible design
            continue
        assert lb.status == "optimal" and lb.kind == "bound"
        if costs.size:
            assert lb.value <= costs.min()


def test_without_theorem4_it_is_the_lq_value(table2):
    prob = P1Problem.from_scenario(table2)
    lb = p1_lower_bound(prob, keep_convergence=False)
    eps = lb.split.packet_loss - EPS_MARGIN
    assert lb.eps_min == pytest.approx(eps)
    a, b, q = prob.a_tilde, prob.b_tilde, prob.q
    r = prob.r / (1 - eps) ** 2
    p = 1.0 * prob.p_terminal  # derived terminal weight 1 (printed: 1/2)
    for _ in range(prob.horizon):  # backward Riccati recursion of the finite-horizon LQ
        p = q + a.T @ p @ a - a.T @ p @ b @ np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    x0 = prob.estimate[0]
    assert lb.value == pytest.approx(float(x0 @ p @ x0), rel=1e-6)
    with_conv = p1_lower_bound(prob, split=lb.split)
    assert with_conv.value >= lb.value * (1 - 1e-6)  # more constraints, larger bound
    assert len(with_conv.kept_constraints) == 3 and len(lb.kept_constraints) == 2


def test_infeasible_theorem4_is_reported(table2):
    # rho = 0.99 is below the gain-independent floor (~0.998) of Theorem 4 at X0
    prob = P1Problem.from_scenario(table2.with_overrides({"control.rho": 0.99}))
    lb = p1_lower_bound(prob)
    assert lb.status == "infeasible" and lb.value == np.inf
    assert lb.floor_at_eps_min > 0.99


def test_gap():
    assert optimality_gap(200.0, 150.0) == pytest.approx(0.25)
    assert np.isnan(optimality_gap(200.0, float("inf")))
    with pytest.raises(InvalidArgumentError, match="cost must be a positive"):
        optimality_gap(0.0, 1.0)


@pytest.mark.parametrize("variant", ["derived", "printed"])
def test_direct_clarabel_path_equals_cvxpys_own_solve(table2, variant):
    # the compiled relaxation calls Clarabel on its affine parameter-to-data map; the same
    # instances solved by cvxpy's own problem.solve (full parameter application) must give
    # the same status and optimum, feasible and infeasible alike
    from csc_analysis.bounds._solver import solve
    from csc_analysis.bounds.lower_bound import relaxation_program

    prob = P1Problem.from_scenario(table2, variant=variant)
    program = relaxation_program(prob)
    rng = np.random.default_rng(3)
    for rho in (0.9, 0.999, 0.9995, 0.9999, 1.2):  # 0.9: below the floor, infeasible
        xn = rng.normal(size=prob.n_states)
        xn /= np.linalg.norm(xn)
        eps, e0 = float(rng.uniform(0.0, 0.7)), float(rng.uniform(0.0, 1e-3))
        status, value, reason = program.solve(xn, rho, eps, e0)
        assert reason.startswith("CLARABEL: ")  # the first attempt decided it
        direct_x = None if status != "optimal" else np.array(program.solution["x"])
        assert program._direct is not None  # the direct path was built and checked
        program.set_parameters(program.parameter_vector(xn, rho, eps, e0))
        ref = solve(program.problem)  # the same Parameters, through cvxpy
        assert status == ref.status
        if status == "optimal":
            assert value == pytest.approx(ref.value, rel=1e-7)
            assert np.allclose(direct_x, program.x.value, rtol=1e-4, atol=1e-6)
    assert {program.solve(xn, r, 0.3, 0.0)[0] for r in (0.9, 1.2)} == {"infeasible",
                                                                       "optimal"}


@pytest.mark.parametrize("variant", ["derived", "printed"])
def test_batched_values_equal_the_per_instance_bound(table2, variant):
    """The sweep's p1_lower_bound_values against p1_lower_bound on each instance with the
    same split (feasible and certified-infeasible instances alike)."""
    from csc_analysis.bounds.bandwidth import least_loss_split
    from csc_analysis.bounds.lower_bound import p1_lower_bound_values

    scs = [table2.with_overrides({"control.rho": rho, "sensing.bits": r})
           for rho, r in [(0.999, 6), (0.9995, 5), (0.99, 6), (0.9999, 8)]]
    prob = P1Problem.from_scenarios(scs, variant=variant)
    splits = [least_loss_split(prob.instance(i)) for i in range(len(scs))]
    got = p1_lower_bound_values(prob, splits)
    ref = np.array([p1_lower_bound(prob.instance(i), split=splits[i]).value
                    for i in range(len(scs))])
    assert np.array_equal(np.isinf(got), np.isinf(ref)) and np.isinf(got[2])
    assert np.allclose(got, ref, rtol=1e-12, atol=0.0)
    with pytest.raises(InvalidArgumentError):
        p1_lower_bound_values(prob, splits[:2])
