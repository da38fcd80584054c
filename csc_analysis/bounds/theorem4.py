"""How conservative is Theorem 4 (``ConvergenceRateIneq``, ``rhoTheorem``)?

For one gain K and loss eps this sets side by side

* the paper's bound ``F_rho / |X|_P^2`` (:func:`csc_analysis.model.convergence.rate_bound`,
  ``printed`` and ``derived``) at the scenario's state (the quantized X_0) -- a one-step,
  state-dependent upper bound on ``E[V(X_{t+1})] / V(X_t)``;
* the same bound over random state directions scaled to ``|X|_P = |X_0|_P``;
* the exact mean-square rate ``r(T_K)`` of the same gain (:mod:`.mean_square`) -- the
  asymptotic per-step rate of ``E[X'PX]`` for every P;
* the best rate any static gain can reach at that loss (:func:`.lmi.best_rate`, a
  certified bracket).

The homogeneous part of ``F_rho`` equals ``E[V(X_+)]`` for the loop with exact state, so
its worst case over directions is the one-step rate ``max_X E[V(X_+)]/V(X)``, which is
``>= r(T_K)`` (the one-step rate in one norm bounds the spectral radius); the estimation
term ``F_e Tr[K'M'PMK]`` is added on top and does not scale with X.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InvalidArgumentError
from ..model.convergence import rate_bound
from ..model.design import P1Problem
from ..model.sensing import _delay_steps, _estimation_error_bound
from ..validation import as_float_array, check_matrix, check_positive_int, check_probability
from .lmi import BestRate, best_rate
from .mean_square import _rate


@dataclass(frozen=True)
class DirectionSummary:
    """Theorem 4's bound over ``n`` random directions: min, median, max and the fraction
    of directions at which it is below 1 (``kind = "bound"``)."""

    minimum: float
    median: float
    maximum: float
    fraction_below_one: float
    n: int
    kind: str = "bound"


@dataclass(frozen=True, eq=False)
class Conservatism:
    """Result of :func:`conservatism`; every field says what it is.

    ``bound_at_state`` and ``directions`` map variant (``printed``, ``derived``) to the
    bound; ``exact_rate`` is ``r(T_K)`` (``kind`` exact); ``best_rate`` the LMI bracket at
    the same loss; ``homogeneous_at_state`` the bound without the estimation term.
    """

    gain: np.ndarray
    loss: float
    state: np.ndarray
    error_bound: dict[str, float]
    bound_at_state: dict[str, float]
    homogeneous_at_state: float
    directions: dict[str, DirectionSummary]
    exact_rate: float
    best_rate: BestRate
    mean_square_stable: bool


def conservatism(problem: P1Problem, gain, loss: float, *, instance: int = 0,
                 n_directions: int = 256, seed: int | np.random.Generator = 0,
                 best: BestRate | None = None) -> Conservatism:
    """Theorem 4's bound vs the exact rate vs the LMI's best rate (module docstring).

    Parameters
    ----------
    problem : a :class:`~csc_analysis.model.design.P1Problem` (plant, P, box, r, D_c,max,
        and the estimate X^ at which P1c is evaluated).
    gain : K, shape (m, n) (or a length m*n vector, row-major).
    loss : eps_c in [0, 1] (e.g. the loss of the design's bandwidth split).
    n_directions : random unit directions (Gaussian, normalised), scaled to |X^|_P.
    seed : seed or Generator for the directions.
    best : a precomputed :func:`~csc_analysis.bounds.lmi.best_rate` at ``loss``.

    Returns
    -------
    :class:`Conservatism`; rates are per step of T_d, of the squared P-norm [dimensionless].
    """
    eps = float(check_probability("loss", loss))
    n_dir = check_positive_int("n_directions", n_directions)
    prob = problem.instance(instance) if problem.n_instances > 1 else problem
    k = as_float_array("gain", gain)
    if k.ndim == 1 and k.size == prob.n_inputs * prob.n_states:
        k = k.reshape(prob.n_inputs, prob.n_states)
    k = check_matrix("gain", k, (prob.n_inputs, prob.n_states))
    if best is not None and best.loss != eps:
        raise InvalidArgumentError(f"best: expected a best_rate at loss = {eps:g} but found "
                                   f"one at loss = {best.loss:g}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    a_t, b_t, p = prob.a_tilde, prob.b_tilde, prob.p_lyapunov
    x0 = prob.estimate[0]
    tau = _delay_steps(prob.d_max_s, prob.sample_time_s)
    v0 = float(x0 @ p @ x0)
    d = rng.standard_normal((n_dir, prob.n_states))
    d = d * np.sqrt(v0 / np.einsum("ij,jk,ik->i", d, p, d))[:, None]
    f_e, at_state, dirs = {}, {}, {}
    for v in ("printed", "derived"):
        fe = float(_estimation_error_bound(a_t, b_t, k, np.asarray(eps), prob.box_lower[0],
                                           prob.box_upper[0], prob.bits[0], tau[0], v))
        f_e[v] = fe
        at_state[v] = float(rate_bound(x0, k, eps, fe, a_t, b_t, prob.b_continuous, p, v))
        rb = rate_bound(d, k, eps, fe, a_t, b_t, prob.b_continuous, p, v)
        dirs[v] = DirectionSummary(float(rb.min()), float(np.median(rb)), float(rb.max()),
                                   float(np.mean(rb < 1.0)), n_dir)
    homog = float(rate_bound(x0, k, eps, 0.0, a_t, b_t, prob.b_continuous, p, "derived"))
    exact = float(_rate(a_t, b_t, k, np.asarray(eps)))
    best = best or best_rate(a_t, b_t, eps)
    return Conservatism(k, eps, x0, f_e, at_state, homog, dirs, exact, best, exact < 1.0)


@dataclass(frozen=True)
class DirectionScan:
    """Result of :func:`direction_scan`, one entry per instance (``kind = "bound"``):
    Theorem 4's bound at the estimate (``at_state``) and its maximum over the random
    directions (``worst``), per variant, each of shape (I,) [dimensionless]."""

    at_state: dict[str, np.ndarray]
    worst: dict[str, np.ndarray]
    n_directions: int
    kind: str = "bound"


def direction_scan(problem: P1Problem, gains, losses, seeds, *,
                   n_directions: int = 256) -> DirectionScan:
    """:func:`conservatism`'s direction scan for every instance of a batched problem at
    once (one array program; no LMI): instance i uses gain ``gains[i]``, loss
    ``losses[i]`` and the directions drawn from ``numpy.random.default_rng(seeds[i])``
    exactly as :func:`conservatism` draws them, so the numbers agree with it.

    Parameters
    ----------
    problem : a :class:`~csc_analysis.model.design.P1Problem` of I instances.
    gains : K per instance, shape (I, m, n).
    losses : eps_c per instance in [0, 1], shape (I,).
    seeds : one integer seed per instance.
    """
    n_dir = check_positive_int("n_directions", n_directions)
    i_n, n, m = problem.n_instances, problem.n_states, problem.n_inputs
    k = check_matrix("gains", np.reshape(as_float_array("gains", gains), (i_n * m, n)),
                     (i_n * m, n)).reshape(i_n, m, n)
    eps = np.asarray(check_probability("losses", losses), float).reshape(i_n)
    seeds = np.asarray(seeds).reshape(i_n)
    a_t, b_t, p = problem.a_tilde, problem.b_tilde, problem.p_lyapunov
    x0 = problem.estimate                                        # (I, n)
    tau = np.broadcast_to(_delay_steps(problem.d_max_s, problem.sample_time_s), (i_n,))
    v0 = np.einsum("ij,jk,ik->i", x0, p, x0)
    d = np.stack([np.random.default_rng(int(s)).standard_normal((n_dir, n)) for s in seeds])
    d = d * np.sqrt(v0[:, None] / np.einsum("bij,jk,bik->bi", d, p, d))[..., None]
    at_state, worst = {}, {}
    lo, hi, bits = problem.box_lower, problem.box_upper, problem.bits
    for v in ("printed", "derived"):
        fe = np.array([float(_estimation_error_bound(a_t, b_t, k[i], np.asarray(eps[i]), lo[i],
                                                      hi[i], bits[i], tau[i], v))
                       for i in range(i_n)])
        at_state[v] = np.asarray(rate_bound(x0, k, eps, fe, a_t, b_t, problem.b_continuous, p,
                                            v), float)
        rb = rate_bound(d, k[:, None], eps[:, None], fe[:, None], a_t, b_t,
                        problem.b_continuous, p, v)
        worst[v] = np.asarray(rb, float).max(axis=1)
    return DirectionScan(at_state, worst, n_dir)
