"""A batched differential-evolution core: Algorithm 1 (``Algorithm of DE``) and its variants.

:func:`de_minimize` minimises a cost subject to a scalar constraint violation for I
independent problems at once. Each problem keeps a population of N_p vectors in its own
search box; one generation of every active problem is one array program of shape
(I, N_p, D), and problems that have stopped are frozen (no longer evaluated).

Randomness is per problem: problem i draws everything from its own
:class:`numpy.random.Generator` ``rngs[i]``, in blocks of generations, always the same
amount per generation whatever the options. The result for problem i therefore depends only
on its own generator, never on which other problems share the batch.

The printed Algorithm 1 leaves several points open; each is an option of :class:`DEOptions`
(the errata rows in ``derivations/algorithm1_notation.py`` record the choices):

``donors``     ``"distinct"`` (r1, r2, r3 mutually distinct and different from k, as in
               Storn and Price 1997) or ``"any"`` (drawn with replacement from the whole
               population, the literal "randomly select three individuals").
``crossover``  ``"vector"`` (the literal line "H_k = V_k with probability p_cr, H_k = Xi_k
               otherwise": the whole trial is the mutant or the parent), ``"component"``
               (each component from V_k with probability p_cr, no guaranteed component) or
               ``"binomial"`` (per component, with one component j_rand always from V_k).
``selection``  ``"paper"`` (a trial replaces its parent if it is feasible and better, or if
               the parent is infeasible -- even by an infeasible trial) or ``"deb"`` (Deb's
               feasibility rules: feasible beats infeasible, two feasible compare cost, two
               infeasible compare violation).
``bounds``     what happens to trial components outside the box: ``"clip"`` (projection),
               ``"bounce"`` (a uniform point between the parent and the violated bound),
               ``"reinit"`` (uniform in the box) or ``"none"`` (left outside).
``stop``       ``"printed"`` (the counter grows when |min_k J(H_k) - min_k J(Xi_k)| < tol:
               the best trial cost against the best population cost after selection, over
               all members, feasible or not), ``"best"`` (the counter grows when the
               population's best -- by the order of Deb's rules -- changes by less than tol
               from the previous generation, and only once it is feasible).
``output``     ``"population"`` (the best member of the final population by Deb's order)
               or ``"archive"`` (the best point ever evaluated by Deb's order).
``tol_scale``  ``"absolute"`` (|change| < tol, as printed) or ``"relative"``
               (|change| < tol * max(1, |J|)).
``infeasible_patience``  0 (off, as printed) or G > 0: stop a problem whose best is still
               infeasible after its violation has fallen by less than a fraction tol over
               the last G generations (stop reason ``"infeasible_stalled"``): instances that
               no point satisfies, such as rho below Theorem 4's gain-independent floor,
               need not run to N_m.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ..errors import DimensionError, InvalidArgumentError
from ..scenario import DESettings

Evaluate = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""``evaluate(z, active) -> (cost, violation)``: z of shape (I', P, D) for the problems
listed in the int array ``active`` (length I'); both outputs of shape (I', P); a point is
feasible where ``violation <= 0``."""

_BLOCK = 32  # generations of random numbers drawn per problem at once


@dataclass(frozen=True)
class DEOptions:
    """The choices Algorithm 1 leaves open (see the module docstring)."""

    donors: Literal["distinct", "any"] = "distinct"
    crossover: Literal["vector", "component", "binomial"] = "vector"
    selection: Literal["paper", "deb"] = "paper"
    bounds: Literal["clip", "bounce", "reinit", "none"] = "clip"
    stop: Literal["printed", "best"] = "printed"
    output: Literal["population", "archive"] = "population"
    tol_scale: Literal["absolute", "relative"] = "absolute"
    infeasible_patience: int = 0
    polish: bool = False

    def __post_init__(self) -> None:
        allowed = {"donors": ("distinct", "any"),
                   "crossover": ("vector", "component", "binomial"),
                   "selection": ("paper", "deb"),
                   "bounds": ("clip", "bounce", "reinit", "none"),
                   "stop": ("printed", "best"), "output": ("population", "archive"),
                   "tol_scale": ("absolute", "relative")}
        for name, values in allowed.items():
            v = getattr(self, name)
            if v not in values:
                raise InvalidArgumentError(f"DEOptions.{name} must be one of {values}, "
                                           f"got {v!r}")
        p = self.infeasible_patience
        if isinstance(p, bool) or not isinstance(p, int | np.integer) or p < 0:
            raise InvalidArgumentError(f"DEOptions.infeasible_patience must be an integer "
                                       f">= 0, got {p!r}")


PAPER = DEOptions()
"""Algorithm 1 as printed, with the literal reading wherever one exists."""

IMPROVED = DEOptions(donors="distinct", crossover="binomial", selection="deb", bounds="bounce",
                     stop="best", output="archive", tol_scale="relative",
                     infeasible_patience=50, polish=True)
"""Deb's rules, binomial crossover with j_rand, bounce-back, a stop rule that waits for a
feasible best (and gives up on a stalled infeasible one after 50 generations), and (in the
P1 client) a local polish of the best feasible point."""


@dataclass(frozen=True, eq=False)
class CoreResult:
    """Per-problem outcome of :func:`de_minimize`; arrays with a leading axis of length I."""

    x: np.ndarray            # (I, D) the output point
    cost: np.ndarray         # (I,)
    violation: np.ndarray    # (I,)
    generations: np.ndarray  # (I,) generations run
    evaluations: np.ndarray  # (I,) points evaluated (initial population included)
    stop_reason: tuple[str, ...]
    population: np.ndarray   # (I, P, D) the final population

    @property
    def feasible(self) -> np.ndarray:
        return self.violation <= 0.0


def _better(c1, v1, c2, v2):
    """Deb's order: is (c1, v1) strictly better than (c2, v2)?"""
    f1, f2 = v1 <= 0, v2 <= 0
    return (f1 & f2 & (c1 < c2)) | (f1 & ~f2) | (~f1 & ~f2 & (v1 < v2))


def _best_index(cost, viol):
    """Index (along the last axis) of the best member by Deb's order: the first feasible
    member of least cost (a NaN cost counting as +inf), else the first member of least
    violation (NaN as +inf)."""
    feas = viol <= 0
    key_c = np.where(feas & ~np.isnan(cost), cost, np.inf)
    i_c = np.argmin(key_c, axis=-1)
    # every feasible cost +inf or NaN: argmin may land on an infeasible member; take the
    # first feasible one instead
    i_c = np.where(np.take_along_axis(feas, i_c[..., None], axis=-1)[..., 0], i_c,
                   np.argmax(feas, axis=-1))
    i_v = np.argmin(np.where(np.isnan(viol), np.inf, viol), axis=-1)
    return np.where(feas.any(axis=-1), i_c, i_v)


def _donors(u, k, p, distinct: bool):
    """Donor indices (I, P, 3) from uniforms u (I, P, 3); k (P,) the member index."""
    if not distinct:
        return np.minimum((u * p).astype(np.int64), p - 1)
    kk = np.broadcast_to(k[None, :], u.shape[:2])
    r1 = np.minimum((u[..., 0] * (p - 1)).astype(np.int64), p - 2)
    r1 = r1 + (r1 >= kk)
    excl = np.sort(np.stack([kk, r1], axis=-1), axis=-1)
    r2 = np.minimum((u[..., 1] * (p - 2)).astype(np.int64), p - 3)
    for j in range(2):
        r2 = r2 + (r2 >= excl[..., j])
    excl = np.sort(np.stack([kk, r1, r2], axis=-1), axis=-1)
    r3 = np.minimum((u[..., 2] * (p - 3)).astype(np.int64), p - 4)
    for j in range(3):
        r3 = r3 + (r3 >= excl[..., j])
    return np.stack([r1, r2, r3], axis=-1)


def _check_inputs(lower, upper, settings, rngs, initial):
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    if lower.ndim != 2 or lower.shape != upper.shape:
        raise DimensionError(f"lower, upper: expected equal shapes (I, D) but found "
                             f"{lower.shape} and {upper.shape}")
    if not np.all(upper > lower):
        raise InvalidArgumentError("upper must exceed lower in every component, got "
                                   f"upper - lower minimum {float((upper - lower).min()):g}")
    if len(rngs) != lower.shape[0]:
        raise DimensionError(f"rngs: expected {lower.shape[0]} generators (one per problem) "
                             f"but found {len(rngs)}")
    if len({id(g) for g in rngs}) != len(rngs):
        raise InvalidArgumentError("rngs: each problem needs a Generator of its own (the same "
                                   "object appears twice), so that its result depends on its "
                                   "own stream only")
    if not isinstance(settings, DESettings):
        raise InvalidArgumentError(f"settings must be a DESettings, got "
                                   f"{type(settings).__name__}")
    settings._validate()  # a DESettings built directly is not validated by a Scenario
    if initial is not None:
        initial = np.asarray(initial, dtype=float)
        if initial.shape != lower.shape:
            raise DimensionError(f"initial: expected shape {lower.shape} but found "
                                 f"{initial.shape}")
        if not np.all(np.isfinite(initial)):
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(initial))[0])
            raise InvalidArgumentError(f"initial must be finite, got {float(initial[bad])} at "
                                       f"index {bad}")
    return lower, upper, initial


def de_minimize(evaluate: Evaluate, lower, upper, settings: DESettings,
                rngs: Sequence[np.random.Generator], *, options: DEOptions = PAPER,
                initial: np.ndarray | None = None) -> CoreResult:
    """Differential evolution for I problems at once (Algorithm 1, ``Algorithm of DE``).

    Parameters
    ----------
    evaluate : ``evaluate(z, active) -> (cost, violation)``, see :data:`Evaluate`.
    lower, upper : search box, shape (I, D); the initial population is uniform in it.
    settings : N_p (``population``), F_d (``weight``), p_cr (``crossover``), N_m
        (``max_generations``), n (``patience``), ``tol``.
    rngs : one :class:`numpy.random.Generator` per problem.
    options : the reading of the printed algorithm (:class:`DEOptions`); ``polish`` is
        ignored here (it belongs to the problem-specific client).
    initial : optional warm starts (I, D); each replaces member 0 of its initial population
        (clipped to the box). The random draws are the same with or without it.

    Returns
    -------
    CoreResult
    """
    lower, upper, initial = _check_inputs(lower, upper, settings, rngs, initial)
    n_i, d = lower.shape
    p = settings.population
    f_w, p_cr, tol = settings.weight, settings.crossover, settings.tol
    opt = options
    span = upper - lower
    ncol = 2 * d + 4  # 3 donors, D crossover, 1 j_rand, D bound-handling
    k_idx = np.arange(p)

    pop = np.empty((n_i, p, d))
    for i, g in enumerate(rngs):
        pop[i] = lower[i] + g.random((p, d)) * span[i]
    if initial is not None:
        pop[:, 0, :] = np.clip(initial, lower, upper)
    all_idx = np.arange(n_i)
    cost, viol = evaluate(pop, all_idx)
    cost, viol = np.array(cost, dtype=float), np.array(viol, dtype=float)
    evals = np.full(n_i, p, dtype=np.int64)
    gens = np.zeros(n_i, dtype=np.int64)
    counter = np.zeros(n_i, dtype=np.int64)
    active = np.ones(n_i, dtype=bool)
    reason = np.array(["max_generations"] * n_i, dtype=object)

    b = _best_index(cost, viol)
    arch_x = pop[all_idx, b].copy()
    arch_c, arch_v = cost[all_idx, b].copy(), viol[all_idx, b].copy()
    prev_c, prev_v = arch_c.copy(), arch_v.copy()  # the population best, for stop="best"
    v_ref = arch_v.copy()                           # violation at the last real improvement
    since = np.zeros(n_i, dtype=np.int64)

    # the stream of a Generator does not depend on how it is chunked: any block size gives
    # the same numbers, so the block only trades memory for Python overhead
    block = int(max(1, min(_BLOCK, 2**21 // (n_i * p * ncol))))
    buf = np.empty((n_i, block, p, ncol))
    for gen in range(settings.max_generations):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        slot = gen % block
        if slot == 0:
            for i in idx:
                rngs[i].random(out=buf[i])
        u = buf[idx, slot]                      # (I', P, ncol)
        x = pop[idx]
        lo, hi = lower[idx, None, :], upper[idx, None, :]

        # -- mutation: V_k = Xi_r1 + F_d (Xi_r2 - Xi_r3) --------------------------------
        r = _donors(u[..., :3], k_idx, p, opt.donors == "distinct")
        xr = x[np.arange(idx.size)[:, None, None], r]          # (I', P, 3, D)
        v = xr[:, :, 0] + f_w * (xr[:, :, 1] - xr[:, :, 2])

        # -- crossover ----------------------------------------------------------------
        uc = u[..., 3:3 + d]
        if opt.crossover == "vector":
            take = np.broadcast_to(uc[..., :1] < p_cr, v.shape)
        else:
            take = uc < p_cr
            if opt.crossover == "binomial":
                jr = np.minimum((u[..., 3 + d] * d).astype(np.int64), d - 1)
                take = take | (np.arange(d) == jr[..., None])
        trial = np.where(take, v, x)

        # -- search box ---------------------------------------------------------------
        if opt.bounds != "none":
            out = (trial < lo) | (trial > hi)
            if out.any():
                ub = u[..., 4 + d:4 + 2 * d]
                if opt.bounds == "clip":
                    fix = np.clip(trial, lo, hi)
                elif opt.bounds == "bounce":
                    bound = np.where(trial < lo, lo, hi)
                    fix = x + ub * (bound - x)
                else:  # reinit
                    fix = lo + ub * (hi - lo)
                trial = np.where(out, fix, trial)

        tc, tv = evaluate(trial, idx)
        evals[idx] += p
        gens[idx] += 1
        pc, pv = cost[idx], viol[idx]

        # -- selection ----------------------------------------------------------------
        if opt.selection == "paper":
            repl = ((tv <= 0) & (tc < pc)) | (pv > 0)
        else:
            repl = ~_better(pc, pv, tc, tv)
        new_x = np.where(repl[..., None], trial, x)
        new_c, new_v = np.where(repl, tc, pc), np.where(repl, tv, pv)
        pop[idx], cost[idx], viol[idx] = new_x, new_c, new_v

        # -- archive (best ever, Deb's order) ------------------------------------------
        bt = _best_index(tc, tv)
        rows = np.arange(idx.size)
        btc, btv = tc[rows, bt], tv[rows, bt]
        imp = _better(btc, btv, arch_c[idx], arch_v[idx])
        arch_x[idx[imp]] = trial[rows[imp], bt[imp]]
        arch_c[idx[imp]], arch_v[idx[imp]] = btc[imp], btv[imp]

        # -- stop rule ----------------------------------------------------------------
        if opt.stop == "printed":
            ref = np.min(new_c, axis=-1)
            diff = np.abs(np.min(tc, axis=-1) - ref)
            small = diff < _tol(tol, ref, opt.tol_scale)
        else:
            bp = _best_index(new_c, new_v)
            cc, cv = new_c[rows, bp], new_v[rows, bp]
            feas = cv <= 0
            small = feas & (prev_v[idx] <= 0) & \
                (np.abs(cc - prev_c[idx]) < _tol(tol, cc, opt.tol_scale))
            prev_c[idx], prev_v[idx] = cc, cv
        counter[idx] = np.where(small, counter[idx] + 1, 0)
        done = counter[idx] >= settings.patience
        reason[idx[done]] = "stalled"
        if opt.infeasible_patience:
            bv = arch_v[idx]
            fell = (bv < v_ref[idx] * (1.0 - tol)) | (bv <= 0)
            v_ref[idx] = np.where(fell, bv, v_ref[idx])
            since[idx] = np.where(fell, 0, since[idx] + 1)
            give_up = (bv > 0) & (since[idx] >= opt.infeasible_patience) & ~done
            reason[idx[give_up]] = "infeasible_stalled"
            done = done | give_up
        active[idx[done]] = False

    if opt.output == "archive":
        out_x, out_c, out_v = arch_x, arch_c, arch_v
    else:
        bp = _best_index(cost, viol)
        out_x, out_c, out_v = pop[all_idx, bp], cost[all_idx, bp], viol[all_idx, bp]
    return CoreResult(x=out_x, cost=out_c, violation=out_v, generations=gens,
                      evaluations=evals, stop_reason=tuple(reason), population=pop)


def _tol(tol: float, ref, scale: str):
    if scale == "absolute":
        return tol
    return tol * np.maximum(1.0, np.abs(ref))
