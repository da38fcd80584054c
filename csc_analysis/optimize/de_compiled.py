"""Algorithm 1 for P1, compiled: the loop of :func:`.de.de_minimize` around the compiled scorer.

:func:`.de.de_minimize` is the reference: generic (any ``evaluate`` callback), NumPy, one
array program per generation for a whole batch. For P1 in the closed-form variants the
evaluation itself is compiled (:mod:`csc_analysis.model.p1_kernel`), and with a NumPy
generation loop the ~0.1 ms of array calls per generation would then dominate. This module
runs the same generations -- the same random draws in the same order, the same mutation,
crossover, bound handling, selection, archive and stop rules for every :class:`.de.DEOptions`
-- in one Numba-compiled loop per instance, calling the scorer directly.

Equivalence is tested, not assumed: ``tests/test_p1_kernel.py`` runs :func:`de_minimize`
with the compiled scorer as its ``evaluate`` and :func:`de_minimize_p1` on the same seeds
for every option value, and requires identical populations, outputs, generation and
evaluation counts and stop reasons.

Random numbers: the compiled loop draws from each instance's own
:class:`numpy.random.Generator` (Numba draws from the generator's bit generator, the same
stream NumPy would give), in the order the reference draws them: the initial population
(N_p x D), then per generation N_p x (2 D + 4) uniforms (3 donors, D crossover, 1 j_rand,
D bound handling).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit

from ..model.p1_kernel import (
    COST,
    N_OUT,
    VIOLATION,
    KernelData,
    instance_args,
    score_block,
    workspace,
)
from ..scenario import DESettings
from .de import CoreResult, DEOptions, _check_inputs

_DONORS = {"distinct": 0, "any": 1}
_CROSSOVER = {"vector": 0, "component": 1, "binomial": 2}
_SELECTION = {"paper": 0, "deb": 1}
_BOUNDS = {"clip": 0, "bounce": 1, "reinit": 2, "none": 3}
_STOP = {"printed": 0, "best": 1}
_OUTPUT = {"population": 0, "archive": 1}
_TOL_SCALE = {"absolute": 0, "relative": 1}
REASONS = ("max_generations", "stalled", "infeasible_stalled")


def option_codes(opt: DEOptions) -> np.ndarray:
    """The options as the integer codes of the compiled loop."""
    return np.array([_DONORS[opt.donors], _CROSSOVER[opt.crossover], _SELECTION[opt.selection],
                     _BOUNDS[opt.bounds], _STOP[opt.stop], _OUTPUT[opt.output],
                     _TOL_SCALE[opt.tol_scale], opt.infeasible_patience], dtype=np.int64)


@njit(cache=True, nogil=True, error_model="numpy")
def _better(c1, v1, c2, v2):
    """Deb's order: is (c1, v1) strictly better than (c2, v2)?"""
    f1 = v1 <= 0
    f2 = v2 <= 0
    return (f1 and f2 and c1 < c2) or (f1 and not f2) or (not f1 and not f2 and v1 < v2)


@njit(cache=True, nogil=True, error_model="numpy")
def _best_index(cost, viol):
    """Best member by Deb's order (first of equals, as np.argmin)."""
    best = -1
    for k in range(cost.shape[0]):
        if viol[k] <= 0 and (best < 0 or cost[k] < cost[best]):
            best = k
    if best >= 0:
        return best
    best = 0
    for k in range(1, viol.shape[0]):
        if viol[k] < viol[best]:
            best = k
    return best


@njit(cache=True, nogil=True, error_model="numpy")
def _tol(tol, ref, relative):
    return tol * max(1.0, abs(ref)) if relative else tol


@njit(cache=True, nogil=True, error_model="numpy")
def _draw_donors(u0, u1, u2, k, p, distinct):
    if not distinct:
        return min(int(u0 * p), p - 1), min(int(u1 * p), p - 1), min(int(u2 * p), p - 1)
    r1 = min(int(u0 * (p - 1)), p - 2)
    r1 += 1 if r1 >= k else 0
    e0, e1 = min(k, r1), max(k, r1)
    r2 = min(int(u1 * (p - 2)), p - 3)
    r2 += 1 if r2 >= e0 else 0
    r2 += 1 if r2 >= e1 else 0
    # sorted (k, r1, r2)
    a, b, c = e0, e1, r2
    if c < b:
        b, c = c, b
    if b < a:
        a, b = b, a
    r3 = min(int(u2 * (p - 3)), p - 4)
    r3 += 1 if r3 >= a else 0
    r3 += 1 if r3 >= b else 0
    r3 += 1 if r3 >= c else 0
    return r1, r2, r3


@njit(cache=True, nogil=True, error_model="numpy")
def _run(rng, lower, upper, initial, has_initial, p, f_w, p_cr, max_gen, patience, tol, codes,
         s, x0, g, a_t, b_t, gram_plan, gram_b_plan, gram_m_plan, q_plan, r_plan, pf_plan,
         horizon, printed, fe_divide, pop, x_out, summary):
    """One instance of Algorithm 1; writes ``pop`` (P, D), ``x_out`` (D,) and ``summary``
    [cost, violation, generations, evaluations, reason code]."""
    d = lower.shape[0]
    distinct = codes[0] == 0
    crossover, selection, bounds, stop = codes[1], codes[2], codes[3], codes[4]
    archive_out = codes[5] == 1
    relative = codes[6] == 1
    inf_patience = codes[7]
    ncol = 2 * d + 4
    span = upper - lower
    for k in range(p):
        for j in range(d):
            pop[k, j] = lower[j] + rng.random() * span[j]
    if has_initial:
        for j in range(d):
            pop[0, j] = min(max(initial[j], lower[j]), upper[j])
    out = np.empty((p, N_OUT))
    m, n = b_t.shape[1], a_t.shape[0]
    ws = workspace(p, m, n, q_plan, r_plan)
    kbuf, u0 = np.empty((m, n)), np.empty(m)
    score_block(pop, s, x0, g, a_t, b_t, gram_plan, gram_b_plan, gram_m_plan, q_plan, r_plan,
                pf_plan, horizon, printed, fe_divide, out, ws, kbuf, u0)
    cost = out[:, COST].copy()
    viol = out[:, VIOLATION].copy()
    evals = p
    gens = 0
    counter = 0
    reason = 0

    b = _best_index(cost, viol)
    arch_x = pop[b].copy()
    arch_c, arch_v = cost[b], viol[b]
    prev_c, prev_v = arch_c, arch_v
    v_ref = arch_v
    since = 0

    u = np.empty((p, ncol))
    trial = np.empty((p, d))
    tc = np.empty(p)
    tv = np.empty(p)
    for _gen in range(max_gen):
        for k in range(p):
            for c in range(ncol):
                u[k, c] = rng.random()
        for k in range(p):
            r1, r2, r3 = _draw_donors(u[k, 0], u[k, 1], u[k, 2], k, p, distinct)
            jr = min(int(u[k, 3 + d] * d), d - 1)
            whole = u[k, 3] < p_cr
            for j in range(d):
                v = pop[r1, j] + f_w * (pop[r2, j] - pop[r3, j])
                if crossover == 0:
                    take = whole
                else:
                    take = u[k, 3 + j] < p_cr or (crossover == 2 and j == jr)
                t = v if take else pop[k, j]
                if bounds != 3 and (t < lower[j] or t > upper[j]):
                    ub = u[k, 4 + d + j]
                    if bounds == 0:
                        t = min(max(t, lower[j]), upper[j])
                    elif bounds == 1:
                        bound = lower[j] if t < lower[j] else upper[j]
                        t = pop[k, j] + ub * (bound - pop[k, j])
                    else:
                        t = lower[j] + ub * (upper[j] - lower[j])
                trial[k, j] = t
        score_block(trial, s, x0, g, a_t, b_t, gram_plan, gram_b_plan, gram_m_plan, q_plan,
                    r_plan, pf_plan, horizon, printed, fe_divide, out, ws, kbuf, u0)
        for k in range(p):
            tc[k] = out[k, COST]
            tv[k] = out[k, VIOLATION]
        evals += p
        gens += 1

        # -- archive (best trial of this generation against the best ever) ---------------
        bt = _best_index(tc, tv)
        if _better(tc[bt], tv[bt], arch_c, arch_v):
            arch_x[:] = trial[bt]
            arch_c, arch_v = tc[bt], tv[bt]
        # -- selection (deferred: every trial was built from the old population) ----------
        for k in range(p):
            if selection == 0:
                repl = (tv[k] <= 0 and tc[k] < cost[k]) or viol[k] > 0
            else:
                repl = not _better(cost[k], viol[k], tc[k], tv[k])
            if repl:
                pop[k] = trial[k]
                cost[k], viol[k] = tc[k], tv[k]
        # -- stop rule ----------------------------------------------------------------
        if stop == 0:
            ref = np.min(cost)
            small = abs(np.min(tc) - ref) < _tol(tol, ref, relative)
        else:
            bp = _best_index(cost, viol)
            cc, cv = cost[bp], viol[bp]
            small = cv <= 0 and prev_v <= 0 and abs(cc - prev_c) < _tol(tol, cc, relative)
            prev_c, prev_v = cc, cv
        counter = counter + 1 if small else 0
        done = counter >= patience
        if done:
            reason = 1
        if inf_patience > 0:
            fell = arch_v < v_ref * (1.0 - tol) or arch_v <= 0
            if fell:
                v_ref = arch_v
                since = 0
            else:
                since += 1
            if arch_v > 0 and since >= inf_patience and not done:
                reason = 2
                done = True
        if done:
            break

    if archive_out:
        x_out[:] = arch_x
        summary[0], summary[1] = arch_c, arch_v
    else:
        bp = _best_index(cost, viol)
        x_out[:] = pop[bp]
        summary[0], summary[1] = cost[bp], viol[bp]
    summary[2] = gens
    summary[3] = evals
    summary[4] = reason


def warm_up(data: KernelData, settings: DESettings, options: DEOptions) -> None:
    """Compile (or load from Numba's cache) the loop for these argument types: a run of no
    generations on instance 0, so that a timed solve measures the solve, not the compiler."""
    d = data.b_tilde.shape[1] * data.a_tilde.shape[0] + 2
    lo, hi = np.zeros(d), np.ones(d)
    p = settings.population
    _run(np.random.default_rng(0), lo, hi, np.zeros(d), False, p, float(settings.weight),
         float(settings.crossover), 0, int(settings.patience), float(settings.tol),
         option_codes(options), *instance_args(data, 0), np.empty((p, d)), np.empty(d),
         np.empty(5))


def de_minimize_p1(data: KernelData, lower, upper, settings: DESettings,
                   rngs: Sequence[np.random.Generator], *, options: DEOptions,
                   initial: np.ndarray | None = None) -> CoreResult:
    """:func:`.de.de_minimize` for P1 with the compiled scorer, one compiled loop per
    instance; the same arguments (``data`` in place of ``evaluate``) and result."""
    lower, upper, initial = _check_inputs(lower, upper, settings, rngs, initial)
    n_i, d = lower.shape
    p = settings.population
    codes = option_codes(options)
    pop = np.empty((n_i, p, d))
    x = np.empty((n_i, d))
    summary = np.empty((n_i, 5))
    no_init = np.zeros(d)
    for i in range(n_i):
        init = no_init if initial is None else np.ascontiguousarray(initial[i])
        _run(rngs[i], np.ascontiguousarray(lower[i]), np.ascontiguousarray(upper[i]), init,
             initial is not None, p, float(settings.weight), float(settings.crossover),
             int(settings.max_generations), int(settings.patience), float(settings.tol), codes,
             *instance_args(data, i), pop[i], x[i], summary[i])
    return CoreResult(x=x, cost=summary[:, 0].copy(), violation=summary[:, 1].copy(),
                      generations=summary[:, 2].astype(np.int64),
                      evaluations=summary[:, 3].astype(np.int64),
                      stop_reason=tuple(REASONS[int(c)] for c in summary[:, 4]),
                      population=pop)
