"""The baseline: P1 through :func:`scipy.optimize.differential_evolution`.

Matched to Algorithm 1's settings:

* population: scipy's ``popsize`` multiplies the dimension, so the population is passed
  explicitly as ``init``, an (N_p, D) array drawn uniformly in the box from
  ``numpy.random.default_rng(seed)``; scipy then keeps exactly N_p members;
* ``mutation = F_d`` (a float: no dithering), ``recombination = p_cr``, strategy
  ``rand1bin`` (binomial crossover with a guaranteed component), ``maxiter = N_m``;
* constraint handling: one vectorised :class:`scipy.optimize.NonlinearConstraint` holding
  every P1 residual (each divided by its scale, upper bound 0); scipy then applies
  Lampinen's feasibility rules, the counterpart of Deb's rules;
* ``polish=False``, ``vectorized=True`` (the population is scored in one call; scipy then
  updates the population once per generation, ``updating="deferred"``), ``seed``;
* stop rule: scipy's own, ``std(E) <= atol + tol |mean(E)|`` over the population's
  energies, with ``tol = settings.tol`` and ``atol = 0`` -- the same number as Algorithm 1's
  tol, not the same rule (scipy has no counter n).

Evaluations go through the compiled scorer (:mod:`.compiled`) when the
problem's variant has one, as for the package's own DE, so that a comparison of the two
measures the optimisers and not the model code; ``data=None`` keeps the NumPy model.

The objective and the constraint are evaluated from the same model call: scipy asks for the
constraints of a population first and then for the cost of its feasible members, so the
evaluation of the constraint call is kept and the cost looked up, not recomputed.
"""

from __future__ import annotations

import inspect

import numpy as np
from scipy.optimize import NonlinearConstraint, differential_evolution

from ..model.design import CONSTRAINTS, P1Problem, evaluate_decisions
from ..scenario import DESettings
from .compiled import KernelData
from .polish import _scales, compiled_request

# scipy >= 1.15 names the generator argument ``rng`` (``seed`` is the older name)
_RNG_KEYWORD = "rng" if "rng" in inspect.signature(differential_evolution).parameters \
    else "seed"


def _solve_one(problem: P1Problem, settings: DESettings, seed, z0, vectorized: bool = True,
               data: KernelData | None = None):
    lo, hi = (b[0] for b in problem.decision_bounds())
    d = lo.size
    scales = _scales(problem)
    cache: dict[bytes, float] = {}
    count = [0]
    request = None if data is None else compiled_request(data)

    def _eval(z):  # z (S, D)
        z = np.atleast_2d(z)
        count[0] += z.shape[0]
        if request is not None:
            cost, res, _ = request(z)
            return cost, np.nan_to_num(res / scales, nan=np.inf)
        ev = evaluate_decisions(problem, z[None])
        g = np.stack([ev.residuals[c][0] for c in CONSTRAINTS], axis=-1) / scales
        return ev.cost[0], np.nan_to_num(g, nan=np.inf)

    def constraint(x):  # x (D, S) -> (C, S), or (D,) -> (C,) when not vectorized
        z = np.atleast_2d(x.T)
        cost, g = _eval(z)
        if vectorized or len(cache) > 1024:
            cache.clear()
        for row, c in zip(z, cost, strict=True):
            cache[row.tobytes()] = float(c)
        return g.T if np.ndim(x) == 2 else g[0]

    def objective(x):  # x (D, S) -> (S,)
        z = np.atleast_2d(x.T)
        out = np.empty(z.shape[0])
        missing = []
        for j, row in enumerate(z):
            c = cache.get(row.tobytes())
            if c is None:
                missing.append(j)
            else:
                out[j] = c
        if missing:
            out[missing] = _eval(z[missing])[0]
        return out if np.ndim(x) == 2 else float(out[0])

    rng = np.random.default_rng(seed)
    init = lo + rng.random((settings.population, d)) * (hi - lo)
    if z0 is not None:
        init[0] = np.clip(z0, lo, hi)
    res = differential_evolution(
        objective, list(zip(lo, hi, strict=True)), strategy="rand1bin",
        maxiter=settings.max_generations, popsize=settings.population, tol=settings.tol,
        atol=0.0, mutation=settings.weight, recombination=settings.crossover,
        polish=False, **{_RNG_KEYWORD: rng}, init=init, vectorized=vectorized,
        updating="deferred" if vectorized else "immediate",
        constraints=NonlinearConstraint(constraint, -np.inf, 0.0, jac="2-point"))
    reason = "converged" if res.success else str(res.message)
    if res.nit >= settings.max_generations:
        reason = "max_generations"
    return res.x, int(res.nit), count[0], reason


def solve_scipy(problem: P1Problem, settings: DESettings, seeds, initial=None,
                vectorized: bool = True, data: KernelData | None = None):
    """Solve each instance with scipy's DE (a loop: scipy has no batch); returns the points
    (I, D) and the per-instance metadata. ``vectorized=False`` is scipy's default usage (one
    call per point, ``updating="immediate"``), kept for the benchmark. ``data``: the
    problem packed for the compiled scorer, or None for the NumPy model."""
    n = problem.n_instances
    z = np.empty((n, problem.n_decision))
    gens, evals, reasons = [], [], []
    for i in range(n):
        sub = problem if n == 1 else problem.take([i])
        zi, g, e, r = _solve_one(sub, settings, seeds[i],
                                 None if initial is None else initial[i], vectorized,
                                 None if data is None else data.take([i]))
        z[i] = zi
        gens.append(g)
        evals.append(e)
        reasons.append(r)
    return z, {"generations": gens, "evaluations": evals, "stop_reason": reasons,
               "polished": [False] * n}
