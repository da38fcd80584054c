"""Tests of csc_analysis.optimize (Algorithm 1, ``Algorithm of DE``, and the scipy baseline).

References are independent of the optimiser: fine brute-force grids, scipy's L-BFGS-B from
many starts, the analytic structure of Theorem 4 (``rhoTheorem``) at X0, and the model's own
evaluation of the returned design (never numbers copied from the optimiser's output).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from conftest import FAST
from scipy.optimize import minimize

from csc_analysis.errors import DimensionError, InvalidArgumentError
from csc_analysis.model.design import CONSTRAINTS, P1Problem, evaluate_design
from csc_analysis.optimize import (
    IMPROVED,
    OPTIMIZERS,
    PAPER,
    DEOptions,
    de_minimize,
    solve_p1,
    solve_p1_batch,
)
from csc_analysis.optimize.de import _donors
from csc_analysis.scenario import DESettings
from derivations.algorithm1_notation import Recorder, all_infeasible, quadratic

# ------------------------------------------------------------------ generic core, toy cases


def _toy_constrained(z, active):
    """min (x - 2)^2 + (y - 1)^2 + x y  s.t.  x^2 + y^2 <= 1 (optimum on the circle)."""
    x, y = z[..., 0], z[..., 1]
    return (x - 2) ** 2 + (y - 1) ** 2 + x * y, np.maximum(x**2 + y**2 - 1.0, 0.0)


def test_toy_2d_constrained_matches_brute_force():
    # reference 1: a 2001 x 2001 grid of the box [-1.5, 1.5]^2 (spacing 1.5e-3)
    g = np.linspace(-1.5, 1.5, 2001)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    c, v = _toy_constrained(np.stack([gx, gy], -1), None)
    c = np.where(v <= 0, c, np.inf)
    j = np.unravel_index(np.argmin(c), c.shape)
    x_ref, c_ref = np.array([gx[j], gy[j]]), c[j]
    # reference 2: the optimum is on the circle (the free minimiser (2, 0) is outside):
    # brute force over 1e6 angles
    t = np.linspace(-np.pi, np.pi, 1_000_001)
    c_circ = _toy_constrained(np.stack([np.cos(t), np.sin(t)], -1), None)[0].min()
    assert c_circ <= c_ref
    settings = DESettings(population=20, max_generations=400, patience=30, tol=1e-10)
    lo, hi = np.full((1, 2), -1.5), np.full((1, 2), 1.5)
    res = de_minimize(_toy_constrained, lo, hi, settings, [np.random.default_rng(7)],
                      options=replace(IMPROVED, tol_scale="absolute"))
    assert res.feasible[0]
    assert c_circ - 1e-9 <= res.cost[0] <= c_circ + 1e-4
    assert np.linalg.norm(res.x[0] - x_ref) < 1e-2  # the grid's minimiser, to its resolution


def _multimodal(z, active):
    """A 3-D function with many local minima (Rastrigin-like), unconstrained."""
    s = z - 0.3
    return np.sum(s**2 - 2.0 * np.cos(3.0 * s), axis=-1) + 6.0, np.zeros(z.shape[:-1])


def test_unconstrained_matches_local_optimizer_from_many_starts():
    rng = np.random.default_rng(11)
    lo, hi = -3.0 * np.ones(3), 3.0 * np.ones(3)
    fun = lambda x: float(_multimodal(x[None, None], None)[0][0, 0])  # noqa: E731
    starts = lo + rng.random((40 if FAST else 80, 3)) * (hi - lo)
    best = min(minimize(fun, x0, method="L-BFGS-B", bounds=list(zip(lo, hi, strict=True))).fun
               for x0 in starts)
    settings = DESettings(population=30, max_generations=600, patience=40, tol=1e-12)
    res = de_minimize(_multimodal, lo[None], hi[None], settings, [np.random.default_rng(3)],
                      options=replace(IMPROVED, tol_scale="absolute"))
    assert res.cost[0] == pytest.approx(best, abs=1e-6)


def test_donors_distinct_and_uniform():
    # exhaustive over a fine lattice of uniforms: never k, never two equal
    p = 6
    u = np.random.default_rng(0).random((1, 20000, 3))
    k = np.arange(20000) % p
    r = _donors(u, k, p, distinct=True)
    assert r.min() >= 0 and r.max() < p
    assert not np.any(r == k[None, :, None])
    assert np.all(r[..., 0] != r[..., 1]) and np.all(r[..., 1] != r[..., 2]) \
        and np.all(r[..., 0] != r[..., 2])
    # each admissible donor about equally likely for r1 (binomial, 5 standard errors)
    counts = np.bincount(r[0, k == 0, 0], minlength=p)[1:]
    n = (k == 0).sum()
    assert np.all(np.abs(counts - n / 5) < 5 * np.sqrt(n * 0.2 * 0.8))
    r_any = _donors(u, k, p, distinct=False)
    assert np.any(r_any == k[None, :, None])  # "any" draws from the whole population


def test_paper_crossover_is_per_vector():
    lo, hi = np.full((1, 4), -1.0), np.full((1, 4), 1.0)
    rec = Recorder(quadratic)
    settings = DESettings(population=8, max_generations=1, patience=5)
    de_minimize(rec, lo, hi, settings, [np.random.default_rng(1)],
                options=replace(PAPER, bounds="none"))
    parents, trials = rec.calls[0][0], rec.calls[1][0]
    same = np.all(trials == parents, axis=-1)
    differ = np.all(trials != parents, axis=-1)
    assert np.all(same | differ)  # whole vector from the mutant or from the parent
    rec2 = Recorder(rec.fun)
    de_minimize(rec2, lo, hi, DESettings(population=8, max_generations=1),
                [np.random.default_rng(1)], options=replace(PAPER, crossover="binomial"))
    t2 = rec2.calls[1][0]
    assert np.all(np.any(t2 != rec2.calls[0][0], axis=-1))  # j_rand: at least one component


def test_paper_selection_replaces_infeasible_parents_and_printed_stop_fires():
    # every point infeasible: each parent is replaced by its trial (even a worse one), so the
    # population equals the trials, |min J(H) - min J(Xi)| = 0 and the counter reaches n
    # after exactly n generations
    rec = Recorder(all_infeasible)
    lo, hi = np.full((1, 3), -1.0), np.full((1, 3), 1.0)
    settings = DESettings(population=10, max_generations=100, patience=5)
    res = de_minimize(rec, lo, hi, settings, [np.random.default_rng(2)],
                      options=replace(PAPER, crossover="binomial"))
    assert res.generations[0] == 5 and res.stop_reason[0] == "stalled"
    np.testing.assert_array_equal(res.population[0], rec.calls[-1][0])
    assert not res.feasible[0]
    # output "population": the least-violating member of the final population
    v = all_infeasible(res.population, None)[1][0]
    assert res.violation[0] == v.min()


def test_trials_stay_in_box():
    for bounds in ("clip", "bounce", "reinit"):
        rec = Recorder(lambda z, a: (np.sum(z, -1), np.zeros(z.shape[:2])))
        lo, hi = np.full((1, 3), -1.0), np.full((1, 3), 1.0)
        de_minimize(rec, lo, hi, DESettings(population=12, max_generations=30,
                                            patience=10**6, weight=1.5),
                    [np.random.default_rng(5)], options=replace(PAPER, bounds=bounds))
        z = np.concatenate(rec.calls, axis=1)
        assert z.min() >= -1.0 and z.max() <= 1.0, bounds


def test_random_block_size_does_not_change_results(monkeypatch):
    # batches draw random numbers in blocks whose size depends on the batch size; a
    # Generator's stream must not depend on the chunking
    import csc_analysis.optimize.de as de

    lo, hi = np.full((2, 3), -2.0), np.full((2, 3), 2.0)
    settings = DESettings(population=9, max_generations=40, patience=10**6)
    runs = []
    for block in (32, 3, 1):
        monkeypatch.setattr(de, "_BLOCK", block)
        runs.append(de.de_minimize(_multimodal, lo, hi, settings,
                                   [np.random.default_rng(s) for s in (8, 9)],
                                   options=IMPROVED))
    for r in runs[1:]:
        np.testing.assert_array_equal(r.population, runs[0].population)


def test_options_validated():
    with pytest.raises(InvalidArgumentError, match="crossover"):
        DEOptions(crossover="per-gene")
    lo, hi = np.full((1, 2), -1.0), np.full((1, 2), 1.0)
    with pytest.raises(InvalidArgumentError, match=r"initial must be finite, got .*nan.* at "
                       r"index \(0, 1\)"):
        de_minimize(_toy_constrained, lo, hi, DESettings(), [np.random.default_rng(0)],
                    initial=np.array([[0.0, np.nan]]))


# -------------------------------------------------------------------------------- P1


@pytest.fixture(scope="module")
def p1(table2):
    return P1Problem.from_scenario(table2)


def _short(n=60):
    return DESettings(max_generations=n)


def test_feasible_result_is_a_design_by_the_model(p1):
    r = solve_p1(p1, optimizer="improved", seed=0)
    assert r.feasible and r.violated is None and r.kind == "bound"
    ev = evaluate_design(p1, r.gain, r.w_u, r.w_d)  # the model, independently of the DE
    assert bool(ev.feasible[0, 0])
    assert r.cost == ev.cost[0, 0]
    for c in CONSTRAINTS:
        assert ev.residuals[c][0, 0] <= 0.0
    assert r.decision.shape == (p1.n_decision,) and r.gain.shape == (1, 3)


def test_determinism_for_fixed_seed(p1):
    for opt in OPTIMIZERS:
        a = solve_p1(p1, optimizer=opt, seed=4, settings=_short())
        b = solve_p1(p1, optimizer=opt, seed=4, settings=_short())
        np.testing.assert_array_equal(a.decision, b.decision)
        assert (a.generations, a.evaluations) == (b.generations, b.evaluations)
    d = solve_p1(p1, optimizer="paper", seed=4, settings=_short())
    e = solve_p1(p1, optimizer="paper", seed=5, settings=_short())
    assert not np.array_equal(d.decision, e.decision)


def test_result_does_not_depend_on_blas_threads(p1, monkeypatch):
    # a multi-threaded BLAS changes the last bits of matrix products and, through DE's
    # comparisons, whole runs: the solve pins the BLAS to one thread whatever the caller set
    from threadpoolctl import threadpool_info, threadpool_limits

    import csc_analysis.optimize.p1 as p1mod

    seen = []
    real = p1mod.evaluate_decisions

    def spy(problem, z):
        seen.extend(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")
        return real(problem, z)

    monkeypatch.setattr(p1mod, "evaluate_decisions", spy)
    runs = []
    for threads in (1, 2):
        with threadpool_limits(limits=threads, user_api="blas"):
            runs.append(solve_p1(p1, optimizer="improved", seed=4, settings=_short()))
    assert seen and set(seen) == {1}
    np.testing.assert_array_equal(runs[0].decision, runs[1].decision)


def test_batch_equals_one_at_a_time(table2):
    scs = [table2.with_overrides({"control.rho": r, "network.d_max_s": d})
           for r, d in ((0.999, 0.1), (0.9995, 0.08), (0.99, 0.1), (0.9985, 0.09))]
    prob = P1Problem.from_scenarios(scs)
    seeds = [3, 1, 4, 1]
    for opt in OPTIMIZERS:
        st = _short(40 if opt == "scipy" else 80)
        batch = solve_p1_batch(prob, optimizer=opt, settings=st, seeds=seeds)
        for i, s in enumerate(seeds):
            one = solve_p1(P1Problem.from_scenario(scs[i]), optimizer=opt, settings=st, seed=s)
            np.testing.assert_array_equal(one.decision, batch[i].decision)
            assert one.generations == batch[i].generations
            assert one.evaluations == batch[i].evaluations
            assert one.feasible == batch[i].feasible


def test_infeasible_for_every_gain_is_reported(table2):
    """At X0 = (-100, 1, 1) (estimate: its quantization), rho = 0.99 admits no gain.

    Theorem 4: rate(K) = [(1-eps){|(A~+B~K)X|_P^2 + F_e Tr[K'B~'PB~K]} + eps |A~X|_P^2] / |X|_P^2
    with F_e >= 0 and P >= 0, so rate >= [(1-eps)|A~X + B~u|_P^2 + eps |A~X|_P^2] / |X|_P^2
    with u = KX. For the AGV, B~ = (0, 0, -T_d/s)': u moves only the third component, so the
    first two components of A~X + B~u are those of A~X whatever K and eps are:
    rate >= [P_11 (x1 + T_d x2)^2 + P_22 (x2 + T_d x3)^2] / |X|_P^2, which at X0 is ~0.998.
    """
    sc = table2.with_overrides({"control.rho": 0.99})
    prob = P1Problem.from_scenario(sc)
    t = sc.plant.sample_time_s
    assert np.all(prob.b_tilde[:2] == 0.0) and prob.b_tilde[2, 0] != 0.0
    p = np.diag(prob.p_lyapunov)
    assert np.allclose(prob.p_lyapunov, np.diag(p))  # diagonal P, as in Table II
    for x in (prob.estimate[0], np.array(sc.control.initial_state)):
        floor = (p[0] * (x[0] + t * x[1]) ** 2 + p[1] * (x[1] + t * x[2]) ** 2) / (p @ x**2)
        assert floor > 0.99 + 5e-3
    x = prob.estimate[0]
    floor = (p[0] * (x[0] + t * x[1]) ** 2 + p[1] * (x[1] + t * x[2]) ** 2) / (p @ x**2)
    for opt in OPTIMIZERS:
        r = solve_p1(prob, optimizer=opt, seed=0, settings=_short(150 if opt != "paper" else 60))
        assert not r.feasible and r.kind == "infeasible"
        assert r.rate_bound >= floor - 1e-12
        if opt != "paper":  # Deb's / Lampinen's rules drive every other residual to <= 0
            assert r.violated == "convergence"
            assert all(r.residuals[c] <= 0 for c in CONSTRAINTS if c != "convergence")
        else:
            assert r.violated in CONSTRAINTS


def test_improved_gives_up_on_a_stalled_infeasible_instance(table2):
    # rho = 0.99 is below the gain-independent floor (previous test): with the improved
    # options the run ends long before N_m = 1000, and says why
    prob = P1Problem.from_scenario(table2.with_overrides({"control.rho": 0.99}))
    r = solve_p1(prob, optimizer="improved", seed=3)
    assert r.stop_reason == "infeasible_stalled" and r.generations < 1000
    assert not r.feasible and r.violated == "convergence"
    with pytest.raises(InvalidArgumentError, match="infeasible_patience"):
        DEOptions(infeasible_patience=-1)


def test_gain_bound_of_settings_sets_the_box(p1):
    for opt in OPTIMIZERS:
        r = solve_p1(p1, optimizer=opt, seed=0, settings=DESettings(gain_bound=0.2,
                                                                    max_generations=40))
        assert np.all(np.abs(r.gain) <= 0.2), opt


def test_warm_start_is_kept_or_improved(p1):
    ref = solve_p1(p1, optimizer="improved", seed=1)
    r = solve_p1(p1, optimizer="improved", seed=2, initial=ref.decision,
                 settings=_short(10))
    assert r.feasible and r.cost <= ref.cost * (1 + 1e-9)


@pytest.mark.parametrize("engine", ["numpy", "compiled"])
def test_scipy_uses_the_same_population(p1, monkeypatch, engine):
    import csc_analysis.optimize.baseline as baseline

    sizes = []
    if engine == "numpy":
        real = baseline.evaluate_decisions

        def spy(problem, z):
            sizes.append(z.shape[1])
            return real(problem, z)

        monkeypatch.setattr(baseline, "evaluate_decisions", spy)
    else:
        real_request = baseline.compiled_request

        def spy_request(data, i=0):
            request = real_request(data, i)

            def counted(pts):
                sizes.append(pts.shape[0])
                return request(pts)

            return counted

        monkeypatch.setattr(baseline, "compiled_request", spy_request)
    r = solve_p1(p1, optimizer="scipy", seed=0, settings=_short(20), engine=engine)
    # whole populations are scored in one call: N_p = 15 points (single points: scipy's
    # checks of its incumbent); every point evaluated is counted
    assert set(sizes) <= {1, 15} and sizes.count(15) >= r.generations + 1
    assert r.evaluations == sum(sizes)


def test_improved_not_worse_than_paper_reading(p1):
    # at equal settings the improved variant finds a feasible design at Table II where
    # the printed rules stall on an infeasible population (documented in the errata)
    seeds = range(3)
    paper = [solve_p1(p1, optimizer="paper", seed=s) for s in seeds]
    imp = [solve_p1(p1, optimizer="improved", seed=s) for s in seeds]
    assert all(r.feasible for r in imp)
    for a, b in zip(paper, imp, strict=True):
        assert (not a.feasible) or b.cost <= a.cost


def test_bad_arguments(p1, table2):
    with pytest.raises(InvalidArgumentError, match="optimizer"):
        solve_p1(p1, optimizer="ga")
    two = P1Problem.from_scenarios([table2, table2])
    with pytest.raises(DimensionError, match="solve_p1_batch"):
        solve_p1(two)
    with pytest.raises(DimensionError, match="seeds"):
        solve_p1_batch(two, seeds=[1, 2, 3])
    with pytest.raises(DimensionError, match="initial"):
        solve_p1(p1, initial=np.zeros(4))
    with pytest.raises(InvalidArgumentError, match="options"):
        solve_p1(p1, optimizer="scipy", options=PAPER)
    with pytest.raises(InvalidArgumentError, match=r"de\.population"):
        solve_p1(p1, settings=DESettings(population=3))
    with pytest.raises(InvalidArgumentError, match=r"de\.tol"):
        solve_p1(p1, settings=DESettings(tol=0.0))
