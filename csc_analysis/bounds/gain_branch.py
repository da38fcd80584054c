"""A tighter cheap lower bound on J* of P1: the relaxation of :mod:`.gain_relaxation`,
branched on K.

Validity of every box's bound, the cutoff and the intervals: :mod:`.gain_relaxation`. The
bound reported is the minimum of the upper bound U and the open boxes' bounds, <= J* for any U
(that module's docstring), at the loss ``eps_lower`` of :func:`least_loss_bracket`.

**Branch and bound** (:func:`gain_relaxation_bound`): best first; a box is split at the
middle of its widest *scaled* gain dimension (width times the largest |x_{t,j}| it
multiplies); a child's bound is the larger of its own and its parent's; it stops when
``(U - LB)/U <= target_gap`` or after ``max_nodes`` relaxations.

**Measured** (``benchmarks/bench_gain_relaxation.py``, figures in ``benchmarks/README.md``):
Table II 3.2 % below the DE design at the root (one solve, ~4 ms; the free-input bound of
:mod:`.lower_bound` is 22.8 % below). Over the report's default grid (2,000 points, DE costs
as upper bounds, ``max_nodes = 256``) the gap to DE has median 5.4 %, 90th percentile 9.3 %,
and 7 of the 1,520 DE-feasible points stay above 10 %, at most 28.0 %: **at those seven it
is DE's own distance to the optimum**, not the bound's: SCIP's verified bracket puts the DE
design 6.6-36.5 % above the global optimum there (no valid bound can be within 10 % of
J_DE), and the bound 1.8-7.5 % below the verified design. The bound itself is loosest where
rho is just above Theorem 4's gain-independent floor, e.g. (0.99817, 0.098 s, 6): room
rho - va = 1.1e-4, the optimum uses large gains on the small components of X^_0, the box
stays wide in (K_2, K_3), the state intervals stay wide after a few steps and the envelopes
let u_t move almost freely: the root relaxation is 22 % below the optimum, 64 boxes reach
16.7 % and 119 boxes (0.4 s) 10 % (133 boxes at (0.99702, 0.094 s, 5)). So the bound is
within 10 % of J* at every point of the grid (LB <= J* <= J_DE: within 10 % of J_DE implies
within 10 % of J*; the seven against SCIP's design), at ~4 ms (one relaxation) at 88 % of
the feasible points and up to ~0.9 s at the hardest; the mean is ~22 ms per point.
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidArgumentError
from ..model.design import P1Problem
from ..model.stability import uses_theorem4
from ..validation import check_in_range, check_positive_int
from ._solver import DEFAULT_SOLVER
from .bandwidth import least_loss_split
from .gain_relaxation import (
    KEPT_CONSTRAINTS,
    OBBT_MARGIN,
    VALUE_MARGIN,
    WIDEN,
    capped_intervals,
    cost_caps,
    gain_relaxation_program,
    p1c_input_interval,
)
from .global_model import gain_radius, rate_floor, reduced_data
from .loss_reduction import REACHABLE, UNREACHABLE, ReachableLoss, reachable_loss

TARGET = "target"            # the gap to the upper bound reached
NODE_LIMIT = "node_limit"    # the node budget ran out first: a valid, looser bound
ROOT_ONLY = "root_only"      # no upper bound given: the root relaxation only
INFEASIBLE = "infeasible"    # P1 infeasible (floor, no split, or every box infeasible)
UNKNOWN = "unknown"          # the root relaxation was not solved: no bound (NaN)
STATUSES: tuple[str, ...] = (TARGET, NODE_LIMIT, ROOT_ONLY, INFEASIBLE, UNKNOWN)


@dataclass(frozen=True, eq=False)
class GainBound:
    """Result of :func:`gain_relaxation_bound`: ``value <= J*`` (``kind = "bound"``).

    ``gap = (upper - value) / upper`` against the given upper bound (NaN without one);
    ``eps`` is the loss the relaxation uses (the lower end of the least-loss bracket);
    ``nodes`` the boxes visited, ``solves`` every relaxation solved (retries and bound tightening
    included), ``unsolved`` those the solver did not finish (such a box keeps its parent's
    bound); ``root_value`` the first relaxation's bound (before tightening).
    """

    value: float
    status: str
    gap: float
    upper: float
    eps: float
    nodes: int
    solves: int
    root_value: float
    seconds: float
    unsolved: int
    kept_constraints: tuple[str, ...]
    loss: ReachableLoss | None
    reason: str = ""
    kind: str = "bound"


def least_loss_bracket(prob: P1Problem) -> ReachableLoss:
    """A cheap :func:`~.loss_reduction.reachable_loss` (about 15 ms instead of 0.15 s): the
    split of the solver-free :func:`~.bandwidth.least_loss_split` and a coarser cell grid
    (512 cells, 2 rounds of 16). ``eps_lower`` is as rigorous (every cell bound is a lower
    bound of the loss on its cell); it is below the least loss by ~1e-7 instead of ~1e-11."""
    return reachable_loss(prob, split=least_loss_split(prob), cells=512, refine=16, rounds=2)


def _widen(lo, hi, factor: float):
    """[lo, hi] widened by ``factor`` times its width (and 1e-9) on each side."""
    w = factor * (hi - lo) + 1e-9
    return lo - w, hi + w


def _split_dimension(k_lo, k_hi, xl, xh) -> int:
    """Index (row-major) of the widest scaled gain entry: width times the largest |x_{t,j}|
    (t < N) it multiplies."""
    mag = np.max(np.maximum(np.abs(xl[:-1]), np.abs(xh[:-1])), axis=0)  # (n,)
    return int(np.argmax(np.ravel((k_hi - k_lo) * mag[None, :])))


def _check_has_p1c(problem: P1Problem) -> None:
    """The relaxation keeps P1c and the Theorem 4 ball on K: it bounds the problems that
    have P1c (stability ``theorem4``, ``both``), not ``mean_square``."""
    if not uses_theorem4(problem.stability):
        raise InvalidArgumentError(f"the McCormick gain relaxation keeps P1c: it bounds the "
                                   f"stability conditions 'theorem4' and 'both', not "
                                   f"{problem.stability!r}")


def _check_args(target_gap, max_nodes):
    target_gap = float(check_in_range("target_gap", target_gap, 0.0, 1.0, low_open=True,
                                      high_open=True))
    return target_gap, check_positive_int("max_nodes", max_nodes)


def gain_relaxation_bound(problem: P1Problem, *, upper: float | None = None,
                          instance: int = 0, loss: ReachableLoss | None = None,
                          target_gap: float = 0.1, max_nodes: int = 256,
                          obbt: bool = False) -> GainBound:
    """A lower bound on J* of P1 by the branched McCormick relaxation (module docstring).

    Parameters
    ----------
    problem : a :class:`~csc_analysis.model.design.P1Problem` (one instance is used).
    upper : the cost of a feasible design (e.g. the DE design's J), or None. It is the
        cutoff and the reference of the gap; without it only the root is solved.
    instance : which instance of a batched problem.
    loss : a precomputed :func:`~.loss_reduction.reachable_loss` for the instance
        (default: :func:`least_loss_bracket`).
    target_gap : stop once ``(upper - bound)/upper <= target_gap``, in (0, 1).
    max_nodes : at most this many boxes are solved (>= 1).
    obbt : tighten the gain box at the root by minimising and maximising each entry (off
        by default: measured, it buys nothing, ``benchmarks/README.md``).

    Raises
    ------
    InvalidArgumentError
        For target_gap outside (0, 1), max_nodes < 1, or the printed variant where its
        Theorem 2 form is undefined (:func:`~.loss_reduction.reachable_loss`).
    """
    target_gap, max_nodes = _check_args(target_gap, max_nodes)
    if not isinstance(problem, P1Problem):
        raise InvalidArgumentError(f"problem must be a P1Problem, got {type(problem).__name__}")
    _check_has_p1c(problem)
    t0 = time.perf_counter()
    prob = problem.instance(instance) if problem.n_instances > 1 else problem
    ub = float(upper) if upper is not None and np.isfinite(upper) and upper > 0 else np.inf
    nan = float("nan")
    solves = unsolved = 0

    def result(value, status, eps=nan, nodes=0, n_solves=0, root=nan, reason=""):
        gap = (ub - value) / ub if np.isfinite(ub) and np.isfinite(value) else nan
        return GainBound(float(value), status, float(gap), float(ub), float(eps), int(nodes),
                         int(n_solves), float(root), time.perf_counter() - t0, unsolved,
                         KEPT_CONSTRAINTS, loss, reason)

    loss = loss if loss is not None else least_loss_bracket(prob)
    if loss.status == UNREACHABLE:
        return result(np.inf, INFEASIBLE, reason=f"no feasible bandwidth split: {loss.reason}")
    if loss.status != REACHABLE:
        return result(nan, UNKNOWN, reason=f"bandwidth part: {loss.reason}")
    eps = float(loss.eps_lower)
    if not np.any(prob.estimate[0]):  # before reduced_data, which divides by |X^_0|_P^2
        return result(0.0, TARGET, eps, reason="X^_0 = 0: J = 0")
    d = reduced_data(prob, eps)
    floor = rate_floor(d)
    if floor > d.rho * (1 + 1e-12):
        return result(np.inf, INFEASIBLE, eps, reason=f"Theorem 4's gain-independent floor "
                      f"at the least loss ({floor:.9g}) exceeds rho = {d.rho:g}")
    s2 = d.scale**2
    ub_s = ub / s2
    radius = gain_radius(d)
    half = min(float(prob.gain_bound), radius)
    k_lo = np.full((prob.n_inputs, prob.n_states), -half)
    k_hi = -k_lo
    x_cap, u_cap = cost_caps(prob, d, ub_s)
    u0_iv = p1c_input_interval(d)
    program = gain_relaxation_program(prob, cutoff=np.isfinite(ub))

    def relax(lo, hi, objective=None):
        nonlocal solves, unsolved
        xl, xh, ul, uh = capped_intervals(prob.a_tilde, prob.b_tilde, d.keep, d.x0, lo, hi,
                                          prob.horizon, x_cap, u_cap, u0_iv)
        if np.any(xl > xh) or np.any(ul > uh):  # the caps exclude every trajectory
            return "infeasible", np.inf, None, (xl, xh)
        # the program gets the intervals slightly widened: u_0's (and so x_1's) is tangent
        # to P1c, a degenerate pair of active constraints for the solver where P1c binds.
        # A box the solver does not finish is retried with wider intervals (still valid
        # bounds, a slightly looser relaxation); the root also with SCS (DEFAULT_SOLVER).
        root = solves == 0 and objective is None
        for widen in (WIDEN, 5 * WIDEN) + ((0.0, 20 * WIDEN) if root else ()):
            program.set_box(d, lo, hi, radius, *_widen(xl, xh, widen), *_widen(ul, uh, widen),
                            ub_s)
            solves += 1
            st, val, gain = program.solve(objective)
            if st != "unknown":
                break
        if st == "unknown" and root:
            st, val, gain = program.solve(objective, DEFAULT_SOLVER, want_gain=True)
        unsolved += st == "unknown"
        return st, val, gain, (xl, xh)

    st, val, _, iv = relax(k_lo, k_hi)
    if st == "infeasible":
        if np.isfinite(ub):  # no design below the cutoff: J* >= U (module docstring)
            return result(ub, TARGET, eps, 1, solves, ub,
                          "the root relaxation is infeasible under the cutoff J <= upper")
        return result(np.inf, INFEASIBLE, eps, 1, solves, np.inf,
                      "the root relaxation is infeasible, hence P1 is (solver's claim)")
    if st != "optimal":
        return result(nan, UNKNOWN, eps, 1, solves, nan, "the root relaxation was not solved")
    root = min(val * s2 * (1 - VALUE_MARGIN), ub)
    if not np.isfinite(ub):
        return result(root, ROOT_ONLY, eps, 1, solves, root, "no upper bound: root only")
    bound = root
    if obbt and (ub - bound) / ub > target_gap:
        lo2, hi2 = k_lo.copy(), k_hi.copy()
        width = k_hi - k_lo
        for j in range(k_lo.size):
            for sign, arr in ((1.0, lo2), (-1.0, hi2)):
                st_j, v_j, _, _ = relax(k_lo, k_hi, (j, sign))
                if st_j == "optimal":
                    tight = sign * v_j - sign * OBBT_MARGIN * (np.ravel(width)[j] + 1e-12)
                    flat = arr.reshape(-1)
                    flat[j] = max(flat[j], tight) if sign > 0 else min(flat[j], tight)
        if np.all(lo2 <= hi2):
            k_lo, k_hi = lo2, hi2
            st, val, _, iv = relax(k_lo, k_hi)
            if st == "optimal":
                bound = max(bound, min(val * s2 * (1 - VALUE_MARGIN), ub))
            elif st == "infeasible":
                bound = ub
    heap = [] if bound >= ub else [(bound, 0, k_lo, k_hi, iv)]
    nodes, count = 1, 1
    while heap and (ub - heap[0][0]) / ub > target_gap and nodes < max_nodes:
        b, _, lo, hi, (xl, xh) = heapq.heappop(heap)
        j = _split_dimension(lo, hi, xl, xh)
        mid = 0.5 * (lo.flat[j] + hi.flat[j])
        for side in (0, 1):
            c_lo, c_hi = lo.copy(), hi.copy()
            (c_hi if side == 0 else c_lo).flat[j] = mid
            st, val, _, civ = relax(c_lo, c_hi)
            nodes += 1
            if st == "infeasible":
                continue
            cb = b if st != "optimal" else max(b, val * s2 * (1 - VALUE_MARGIN))
            if cb < ub:
                heapq.heappush(heap, (cb, count, c_lo, c_hi, civ))
                count += 1
    value = min(ub, heap[0][0]) if heap else ub
    status = TARGET if (ub - value) / ub <= target_gap else NODE_LIMIT
    return result(value, status, eps, nodes, solves, root)


def _loss_key(prob: P1Problem) -> tuple:
    """What :func:`~.loss_reduction.reachable_loss` depends on (not rho, not the plant)."""
    arrays = (prob.d_max_s, prob.lambda_u, prob.total_bandwidth_hz, prob.c_d,
              *(getattr(link, f) for link in (prob.uplink, prob.downlink)
                for f in ("theta", "snr_linear", "beta")))
    return (prob.variant, *(float(np.asarray(a, float).ravel()[0]) for a in arrays))


_BRACKETS: dict[tuple, ReachableLoss] = {}


def gain_relaxation_batch(problem: P1Problem, upper=None, *, target_gap: float = 0.1,
                          max_nodes: int = 256, obbt: bool = False) -> list[GainBound]:
    """:func:`gain_relaxation_bound` for every instance of ``problem``.

    ``upper``: None or one upper bound per instance (e.g. the DE costs; non-finite entries
    mean none). The least-loss bracket is computed once per distinct bandwidth setting
    (instances that differ only in rho, the plant or r's quantizer share it when their
    arrival rate is the same), and kept per process across calls (the sweep calls this per
    chunk). An instance that raises (the printed variant where it is
    undefined) gets status ``unknown`` with the message as ``reason``.
    """
    target_gap, max_nodes = _check_args(target_gap, max_nodes)
    _check_has_p1c(problem)
    i_n = problem.n_instances
    ups = np.full(i_n, np.nan) if upper is None else np.asarray(upper, float).reshape(-1)
    if ups.size != i_n:
        raise InvalidArgumentError(f"upper must have one entry per instance ({i_n}), got "
                                   f"{ups.size}")
    losses = _BRACKETS
    out = []
    for i in range(i_n):
        t0 = time.perf_counter()
        prob = problem.instance(i) if i_n > 1 else problem
        key = _loss_key(prob)
        try:
            if key not in losses:
                if len(losses) > 4096:
                    losses.clear()
                losses[key] = least_loss_bracket(prob)
            out.append(gain_relaxation_bound(prob, upper=ups[i], loss=losses[key],
                                             target_gap=target_gap, max_nodes=max_nodes,
                                             obbt=obbt))
        except InvalidArgumentError as exc:
            out.append(GainBound(float("nan"), UNKNOWN, float("nan"), float(ups[i]),
                                 float("nan"), 0, 0, float("nan"), time.perf_counter() - t0,
                                 0, KEPT_CONSTRAINTS, None, str(exc)))
    return out
