"""The compiled P1 scorer and the compiled DE loop against their NumPy references.

References: :func:`csc_analysis.model.design.evaluate_designs` (itself tested against mpmath,
quadrature and exact cases in test_design.py and the model tests) for the scorer, and the
NumPy core :func:`csc_analysis.optimize.de.de_minimize` for the generation loop. The two DE
loops are given the same scores (the compiled scorer), so any difference in a population,
an output, a count or a stop reason is a difference of the loops themselves.
"""

from __future__ import annotations

from dataclasses import fields, replace

import numpy as np
import pytest

from csc_analysis.errors import DimensionError, InvalidArgumentError
from csc_analysis.model.design import CONSTRAINTS, P1Problem, evaluate_decisions
from csc_analysis.model.links import LN2
from csc_analysis.optimize import IMPROVED, PAPER, DEOptions, compiled, de_minimize, solve_p1
from csc_analysis.optimize import de as de_reference
from csc_analysis.scenario import DESettings

# instances that reach every branch: Table II (theta_u < theta_d: lambdaIneq2), theta_u >
# theta_d (lambdaIneq1), equal thetas, a short delay budget, more bits, rho = 0.99 (no gain
# is feasible at X0), a narrow total bandwidth
_OVERRIDES = [
    {},
    {"uplink.theta": 0.05},
    {"uplink.theta": 0.04},
    {"network.d_max_s": 0.03, "sensing.bits": 10},
    {"control.rho": 0.99},
    {"network.total_bandwidth_hz": 3e5, "uplink.snr_db": 20.0},
]


# a second plant: two inputs, coupled Q, R and P (every off-diagonal term of the plans, an
# A~ entry that is neither 0 nor 1 off the diagonal, a B~ row with two entries)
_TWO_INPUTS = {"plant.a": [[0.0, 1.0, 0.0], [0.0, -0.5, 1.0], [0.3, 0.0, -8.0]],
               "plant.b": [[0.0, 0.5], [0.0, 0.0], [-8.0, 0.2]],
               "weights.q": [[10.0, 1.0, 0.0], [1.0, 10.0, 0.5], [0.0, 0.5, 1.0]],
               "weights.r": [[1.0, 0.3], [0.3, 2.0]],
               "weights.p": [[10.0, 0.2, 0.0], [0.2, 10.0, 0.0], [0.0, 0.0, 1.0]]}


@pytest.fixture(scope="module", params=[("derived", False), ("printed", False),
                                        ("derived", True), ("printed", True)],
                ids=["derived", "printed", "derived-2-inputs", "printed-2-inputs"])
def problem(request, table2):
    variant, two_inputs = request.param
    base = table2.with_overrides(_TWO_INPUTS) if two_inputs else table2
    return P1Problem.from_scenarios([base.with_overrides(o) for o in _OVERRIDES],
                                    variant=variant)


def _candidates(problem, n, rng):
    """Candidates in and well beyond the search box: W from -10 % to 120 % of W_0 (so W <= 0,
    theta W / ln 2 <= 1 and the budget are all crossed), K up to twice the gain bound."""
    lo, hi = problem.decision_bounds()
    w0 = problem.total_bandwidth_hz[:, None, None]
    z = rng.uniform(-2.0, 2.0, (problem.n_instances, n, problem.n_decision)) * problem.gain_bound
    z[..., -2:] = rng.uniform(-0.1, 1.2, (problem.n_instances, n, 2)) * w0
    z[:, : n // 2] = lo[:, None] + rng.random((problem.n_instances, n // 2, lo.shape[1])) \
        * (hi - lo)[:, None]
    # points on Theorem 1's domain boundary (the other bandwidth W_0 / 2): W = 0, W = -0,
    # theta W / ln 2 = 1 as nearly as binary allows, and one ulp either side of it
    half = 0.5 * problem.total_bandwidth_hz
    e_u = LN2 / problem.uplink.theta
    e_d = LN2 / problem.downlink.theta
    edges = [(0.0 * half, half), (-0.0 * half, half), (e_u, half),
             (np.nextafter(e_u, np.inf), half), (np.nextafter(e_u, 0.0), half),
             (half, e_d), (half, np.nextafter(e_d, 0.0)), (half, -0.0 * half)]
    for j, (w_u, w_d) in enumerate(edges):
        z[:, n // 2 + j, -2] = w_u
        z[:, n // 2 + j, -1] = w_d
    return z


def _rel(a, b, floor):
    return np.abs(a - b) / np.maximum(np.abs(b), floor)


def test_scorer_matches_reference(problem):
    rng = np.random.default_rng(11)
    z = _candidates(problem, 4000, rng)
    ev = evaluate_decisions(problem, z)
    out = compiled.score(compiled.pack(problem), z)
    # the printed loss (Theorem 2 as typeset) subtracts two near-equal exponentials when
    # mu_u ~ mu_d: there the reference itself is only good to ~1e-12 relative
    tol = 1e-13 if problem.variant == "derived" else 5e-11
    cost = out[..., compiled.COST]
    np.testing.assert_array_equal(np.isfinite(cost), np.isfinite(ev.cost))
    fin = np.isfinite(ev.cost)
    assert _rel(cost[fin], ev.cost[fin], 1.0).max() < tol
    loss = out[..., compiled.LOSS]
    assert _rel(loss, ev.packet_loss, 1e-300).max() < tol
    rate = out[..., compiled.RATE]
    assert _rel(rate, ev.rate_bound, 1e-300).max() < tol
    for j, c in enumerate(CONSTRAINTS):
        got, ref = out[..., compiled.RES0 + j], ev.residuals[c]
        np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
        ok = ~np.isnan(ref)
        scale = {"arrival_limit": problem.lambda_u[:, None], "convergence": 1.0,
                 "bandwidth_budget": problem.total_bandwidth_hz[:, None]}.get(c, 1.0)
        scale = np.broadcast_to(scale, ref.shape)
        assert (np.abs(got - ref)[ok] <= tol * np.maximum(np.abs(ref), scale)[ok]).all(), c
    viol = out[..., compiled.VIOLATION]
    np.testing.assert_array_equal(np.isinf(viol), np.isinf(ev.violation))
    fin = np.isfinite(ev.violation)
    assert (np.abs(viol - ev.violation)[fin] <= tol * np.maximum(ev.violation[fin], 1.0)).all()
    # the feasibility verdict agrees away from the boundary (within rounding of it, either)
    near = np.abs(ev.violation) < 1e-9
    np.testing.assert_array_equal((viol <= 0)[~near], ev.feasible[~near])
    # the sample really reaches both verdicts and the domain edges
    assert ev.feasible.any() and (~ev.feasible).any()
    assert (ev.residuals["link_domain"] > 0).any() and (ev.residuals["link_domain"] < 0).any()


def test_scorer_on_non_finite_input(problem):
    data = compiled.pack(problem)
    lo, hi = problem.decision_bounds()
    z = np.repeat(((lo + hi) / 2)[:, None, :], 3, axis=1)
    z[:, 0, 0] = np.nan
    z[:, 1, -1] = np.nan
    z[:, 2, -2] = np.inf
    with np.errstate(invalid="ignore"):  # the reference computes inf - inf on the way
        ev = evaluate_decisions(problem, z)
    out = compiled.score(data, z)
    np.testing.assert_array_equal(out[..., compiled.VIOLATION], ev.violation)
    assert np.isinf(out[..., compiled.VIOLATION]).all()


def test_exact_variant_has_no_compiled_scorer(table2):
    prob = P1Problem.from_scenario(table2, variant="exact")
    assert compiled.pack(prob) is None
    with pytest.raises(InvalidArgumentError, match=r"engine 'compiled'.*'exact'"):
        solve_p1(prob, optimizer="paper", engine="compiled")
    with pytest.raises(InvalidArgumentError, match="engine must be one of"):
        solve_p1(prob, optimizer="paper", engine="fast")
    r = solve_p1(prob, optimizer="paper", settings=DESettings(max_generations=5))
    assert r.generations <= 5  # "auto" falls back to the NumPy engine


# ------------------------------------------------------------------ the compiled DE loop
def _variants():
    """PAPER and IMPROVED, each with every value of every option in turn."""
    out = []
    for base in (PAPER, replace(IMPROVED, infeasible_patience=5)):
        out.append(base)
        for f in fields(DEOptions):
            if f.name in ("polish", "infeasible_patience"):
                continue
            for value in {"donors": ("distinct", "any"),
                          "crossover": ("vector", "component", "binomial"),
                          "selection": ("paper", "deb"),
                          "bounds": ("clip", "bounce", "reinit", "none"),
                          "stop": ("printed", "best"), "output": ("population", "archive"),
                          "tol_scale": ("absolute", "relative")}[f.name]:
                if getattr(base, f.name) != value:
                    out.append(replace(base, **{f.name: value}))
    return out


@pytest.fixture(scope="module", params=[("derived", False), ("derived", True),
                                        ("printed", False)],
                ids=["table2", "2-inputs", "printed"])
def derived(request, table2):
    variant, two_inputs = request.param
    base = table2.with_overrides(_TWO_INPUTS) if two_inputs else table2
    return P1Problem.from_scenarios([base.with_overrides(o) for o in _OVERRIDES],
                                    variant=variant)


def test_compiled_loop_equals_reference_loop(derived):
    data = compiled.pack(derived)
    lo, hi = derived.decision_bounds()

    def evaluate(z, active):
        out = compiled.score(data.take(active), z)
        return out[..., compiled.COST], out[..., compiled.VIOLATION]

    settings = DESettings(max_generations=40)
    reasons = set()
    for k, opt in enumerate(_variants()):
        seeds = [100 * k + i for i in range(derived.n_instances)]
        init = None
        if k % 3 == 1:  # warm starts, some outside the box (they are clipped)
            init = lo + np.random.default_rng(k).uniform(-0.2, 1.2, lo.shape) * (hi - lo)
        ref = de_minimize(evaluate, lo, hi, settings, [np.random.default_rng(s) for s in seeds],
                          options=opt, initial=init)
        got = compiled.de_minimize_p1(data, lo, hi, settings,
                                      [np.random.default_rng(s) for s in seeds], options=opt,
                                      initial=init)
        for name in ("x", "cost", "violation", "generations", "evaluations", "population"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name),
                                          err_msg=f"{name} differs for {opt}")
        assert got.stop_reason == ref.stop_reason, opt
        reasons.update(ref.stop_reason)
    assert reasons == {"max_generations", "stalled", "infeasible_stalled"}


def test_compiled_loop_full_budget(derived):
    # all 1000 generations (stop rules off) on Table II: the loops still agree
    one = derived.take([0])
    data = compiled.pack(one)
    lo, hi = one.decision_bounds()

    def evaluate(z, active):
        out = compiled.score(data.take(active), z)
        return out[..., compiled.COST], out[..., compiled.VIOLATION]

    settings = DESettings(patience=10**9, tol=1e-300)
    for opt in (PAPER, IMPROVED):
        ref = de_minimize(evaluate, lo, hi, settings, [np.random.default_rng(5)], options=opt)
        got = compiled.de_minimize_p1(data, lo, hi, settings, [np.random.default_rng(5)],
                                      options=opt)
        np.testing.assert_array_equal(got.population, ref.population)
        assert got.generations[0] == ref.generations[0] == 1000


def test_engines_reach_the_same_design(table2):
    prob = P1Problem.from_scenario(table2)
    for opt in ("paper", "improved", "scipy"):
        a = solve_p1(prob, optimizer=opt, seed=3, engine="compiled")
        b = solve_p1(prob, optimizer=opt, seed=3, engine="numpy")
        assert a.feasible == b.feasible
        if opt == "improved":  # both polished to the same constrained optimum
            assert a.feasible and abs(a.cost - b.cost) <= 1e-7 * b.cost
    # every reported number comes from the reference model, whichever engine searched
    ev = evaluate_decisions(prob, a.decision[None, None])
    assert a.cost == ev.cost[0, 0] and a.residuals["convergence"] == \
        ev.residuals["convergence"][0, 0]


def test_best_member_order_with_infinite_and_nan_scores():
    # Deb's order as both loops define it: the first feasible member of least cost (NaN as
    # +inf), else the first of least violation (NaN as +inf)
    cases = [([0.0, np.inf, np.inf], [1.0, 0.0, 0.0], 1),
             ([5.0, 1.0, np.nan], [0.0, 0.0, 0.0], 1),
             ([np.nan, 3.0, 2.0], [0.0, 0.0, 1.0], 1),
             ([np.nan, np.nan], [0.0, 0.0], 0),
             ([1.0, 1.0, 1.0], [1.0, np.nan, 0.5], 2),
             ([1.0, 1.0], [np.nan, np.nan], 0),
             ([2.0, 2.0, 1.0], [0.0, 0.0, 0.5], 0)]
    for cost, viol, want in cases:
        c, v = np.array(cost), np.array(viol)
        assert int(de_reference._best_index(c, v)) == want, (cost, viol)
        assert compiled._best_index(c, v) == want, (cost, viol)
    rng = np.random.default_rng(2)
    for _ in range(300):
        c = rng.choice([0.0, 1.0, 2.0, np.inf, np.nan], 6)
        v = rng.choice([0.0, 0.0, 0.5, 1.0, np.inf, np.nan], 6)
        assert int(de_reference._best_index(c, v)) == compiled._best_index(c, v), (c, v)


def test_inputs_are_checked(table2):
    prob = P1Problem.from_scenario(table2)
    data = compiled.pack(prob)
    lo, hi = prob.decision_bounds()
    with pytest.raises(DimensionError, match=r"z: expected shape \(1, P, 5\)"):
        compiled.score(data, np.zeros((1, 3, 4)))
    with pytest.raises(DimensionError, match="the packed problem"):
        compiled.de_minimize_p1(data, lo[:, :4], hi[:, :4], DESettings(),
                                [np.random.default_rng(0)])
    two = P1Problem.from_scenarios([table2, table2])
    lo2, hi2 = two.decision_bounds()
    g = np.random.default_rng(0)
    for run in (lambda: de_minimize(lambda z, a: (z[..., 0], z[..., 1] * 0), lo2, hi2,
                                    DESettings(), [g, g]),
                lambda: compiled.de_minimize_p1(compiled.pack(two), lo2, hi2, DESettings(),
                                                [g, g])):
        with pytest.raises(InvalidArgumentError, match="Generator of its own"):
            run()
