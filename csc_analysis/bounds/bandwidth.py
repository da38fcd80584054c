"""The fixed-gain bandwidth subproblem: the split (W_u, W_d) of least packet loss.

With K fixed, P1's bandwidth decision enters only through the loss eps_c (Theorem 2), the
arrival limit ``P1b`` (Theorem 3) and the budget ``P1d``; none of these depends on K, so
the split of least loss is the same for every gain (the cost J and the bound of Theorem 4
do depend on eps_c, and *least loss need not mean least J*: ``optimal_split`` minimises the
loss, as the issue asks).

Convexity. ``mu_i = theta_i C_i = ln(SNR_i beta_i (theta_i W_i / ln 2 - 1)) - c_i`` (closed
form of Theorem 1; ``c_i = 1/(SNR beta)`` derived, ``theta_i/(SNR beta)`` printed) is the
log of an affine function: concave, exponential-cone representable. eps_c decreases in each
mu, but is not jointly convex in (mu_u, mu_d) (it fails at high loss), so "minimise eps_c"
is not DCP. What is computed, exactly:

1. **Exact optimum** (``kind = "exact"``). eps_c decreases in W_d and the downlink branch
   of Theorem 3 increases with C_d, so from any feasible split with budget slack, raising
   W_d stays feasible and lowers the loss: the budget is active at an optimum and the
   problem is 1-D. On the budget line the constraints P1b and the domain of Theorem 1 cut
   out an interval ``[w_lo, w_hi]`` of W_u (found on a dense grid with
   :func:`~csc_analysis.model.design.evaluate_designs` and refined by root finding; the
   downlink branch of Theorem 3 is concave minus concave in (W_u, W_d), not DCP, and is
   imposed as ``W_u <= w_hi``). The Pareto frontier ``t -> max{mu_u : mu_d >= t}`` is a
   convex program in cvxpy (exponential cone, Parameter t, solved by Clarabel), and
   ``eps_c(mu_u*(t), t)`` is minimised over t (grid + bounded Brent). Every frontier point is
   a feasible split, so this is the exact optimum up to the 1-D search's tolerance; it is
   confirmed by a direct 1-D search over W_u on the budget line (``confirmation``).
2. **Max-min bracket** (``kind = "bound"``). ``m* = max min(mu_u, mu_d)`` (one convex
   program) brackets the optimum rigorously: ``e^{-m* D} <= eps* <= e^{-m* D}(1 + m* D)``,
   because ``eps_c >= P(D_i > D) = e^{-mu_i D}`` for each i and eps_c is decreasing, with
   ``eps_c(m, m) = e^{-mD}(1 + mD)``.
3. **Chernoff bound** (``kind = "bound"``). ``P(D_u + D_d > D) <= e^{-sD} mu_u mu_d /
   ((mu_u - s)(mu_d - s))`` for 0 < s < min mu; for fixed s, minimising its log,
   ``-sD - ln(1 - s/mu_u) - ln(1 - s/mu_d)``, is DCP (``inv_pos`` of a concave mu). It is
   vacuous (>= 1 for every s) whenever the mean delay ``1/mu_u + 1/mu_d`` exceeds D
   (the log-MGF is convex with slope ``E[D_c] - D`` at s = 0), which is the case at Table II
   (mu ~ 17-18 1/s, D_c,max = 0.1 s); ``chernoff_vacuous`` reports it.

The ``exact`` variant of Theorem 1 (no closed form) is not DCP; for it only the 1-D search
is run (``method`` says so). Packet loss uses the stable form of Theorem 2 throughout (the
printed form is the same function, evaluated less accurately).
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.optimize

from ..model.design import P1Problem, evaluate_designs
from ..model.links import LN2
from ..model.queues import _packet_loss_derived
from ..validation import check_positive_int
from ._solver import DEFAULT_SOLVER, SolverOptions, solve

MHZ = 1e6


@dataclass(frozen=True)
class OneDSearch:
    """Direct search along the budget line: dense grid in W_u, then bounded Brent."""

    w_u: float
    packet_loss: float
    grid_points: int
    agrees: bool  # |eps(search) - eps(optimal_split)| <= 1e-6 (relative to eps)


@dataclass(frozen=True)
class ChernoffBound:
    """Best Chernoff bound over a grid of exponents s (each a DCP problem)."""

    value: float
    s: float
    vacuous: bool
    kind: str = "bound"


@dataclass(frozen=True)
class SplitResult:
    """Result of :func:`optimal_split` (bandwidths in Hz, rates in 1/s)."""

    w_u: float
    w_d: float
    packet_loss: float
    mu_u: float
    mu_d: float
    mean_delay: float          # 1/mu_u + 1/mu_d [s], unconditional E[D_c]
    d_max_s: float
    feasible_interval: tuple[float, float]   # W_u on the budget line [Hz]
    interval_is_contiguous: bool
    maximin_rate: float
    maximin_bracket: tuple[float, float]     # rigorous bracket on the optimal loss
    chernoff: ChernoffBound | None
    confirmation: OneDSearch | None
    status: str                # "optimal" | "infeasible" | "unknown"
    method: str
    reason: str = ""
    kind: str = "exact"


def _line_eval(prob: P1Problem, w_u):
    """Loss and feasibility (P1b, P1d, P1e, Theorem 1 domain) on the budget line."""
    w_u = np.atleast_1d(np.asarray(w_u, float))
    w0 = float(prob.total_bandwidth_hz[0])
    k = np.zeros((1, w_u.size, prob.n_inputs, prob.n_states))
    ev = evaluate_designs(prob, k, w_u[None, :], (w0 - w_u)[None, :])
    ok = ((ev.residuals["arrival_limit"] <= 0) & (ev.residuals["link_domain"] < 0)
          & (ev.residuals["loss_range"] <= 0))[0]
    return ev.packet_loss[0], ok, ev.residuals["arrival_limit"][0], ev


def _feasible_interval(prob: P1Problem, grid: int):
    w0 = float(prob.total_bandwidth_hz[0])
    w = np.linspace(w0 * 1e-6, w0 * (1 - 1e-6), grid)
    eps, ok, _, _ = _line_eval(prob, w)
    if not ok.any():
        return None
    idx = np.flatnonzero(ok)
    contiguous = bool(idx[-1] - idx[0] + 1 == idx.size)

    # Each edge is refined between its last feasible and first infeasible grid point by a
    # 32-way search on the feasibility indicator (12 rounds = 2^-60 of a grid cell, as 60
    # bisection steps; both edges share one batched model call per round).
    ends = [(w[i_in], w[i_out]) if 0 <= i_out < w.size else None
            for i_in, i_out in ((idx[0], idx[0] - 1), (idx[-1], idx[-1] + 1))]
    frac = np.linspace(0.0, 1.0, 33)
    for _ in range(12):
        live = [e for e in ends if e is not None]
        if not live:
            break
        xs = np.concatenate([a + (b - a) * frac for a, b in live])
        feas = _line_eval(prob, xs)[1].reshape(len(live), frac.size)
        feas[:, 0], feas[:, -1] = True, False  # the known ends of each bracket
        it = iter(zip(live, xs.reshape(len(live), frac.size), feas, strict=True))
        for k, e in enumerate(ends):
            if e is None:
                continue
            _, x, f = next(it)
            j = int(np.argmax(~f))  # first infeasible point from the feasible end
            ends[k] = (x[j - 1], x[j])
    lo = w[idx[0]] if ends[0] is None else ends[0][0]
    hi = w[idx[-1]] if ends[1] is None else ends[1][0]
    return float(lo), float(hi), contiguous, w, eps, ok


def _one_d_search(prob: P1Problem, lo, hi, grid: int):
    w = np.linspace(lo, hi, grid)
    eps, ok, _, _ = _line_eval(prob, w)
    eps = np.where(ok, eps, np.inf)
    i = int(np.argmin(eps))
    a, b = w[max(i - 1, 0)], w[min(i + 1, grid - 1)]

    def f(x):  # the loss where the split is feasible, else +inf (one model call)
        e, feasible = _line_eval(prob, x)[:2]
        return float(e[0]) if feasible[0] else np.inf

    res = scipy.optimize.minimize_scalar(f, bounds=(a, b), method="bounded",
                                         options={"xatol": 1e-6 * (hi - lo) + 1e-9})
    if res.fun <= eps[i]:
        return float(res.x), float(res.fun)
    return float(w[i]), float(eps[i])


def _searched_split(prob: P1Problem, w_lo: float, w_hi: float, contiguous: bool, grid: int,
                    method: str) -> SplitResult:
    """The least-loss split by the direct 1-D search over W_u on the budget line."""
    d = float(prob.d_max_s[0])
    w0 = float(prob.total_bandwidth_hz[0])
    nan = float("nan")
    wu, eps = _one_d_search(prob, w_lo, w_hi, grid)
    _, _, _, ev = _line_eval(prob, wu)
    mu_u, mu_d = float(ev.mu_u[0, 0]), float(ev.mu_d[0, 0])
    m = min(mu_u, mu_d)
    return SplitResult(wu, w0 - wu, eps, mu_u, mu_d, 1 / mu_u + 1 / mu_d, d, (w_lo, w_hi),
                       contiguous, nan, (nan, nan), None, OneDSearch(wu, eps, grid, True),
                       "optimal", method, f"min(mu) at the optimum {m:.6g}")


def _infeasible_split(d: float) -> SplitResult:
    nan = float("nan")
    return SplitResult(nan, nan, nan, nan, nan, nan, d, (nan, nan), False, nan, (nan, nan),
                       None, None, "infeasible", "dense grid on the budget line",
                       "no split on the budget line satisfies P1b and Theorem 1's domain "
                       "(the budget is active at any optimum, so P1 has no feasible split)")


def least_loss_split(problem: P1Problem, *, instance: int = 0,
                     grid: int = 2001) -> SplitResult:
    """The split of least packet loss by the solver-free 1-D search alone.

    The budget is active at an optimum (module docstring, item 1), so the least loss is a
    1-D minimum over W_u in the feasible interval of the budget line; this is the search
    that :func:`optimal_split` runs as its ``confirmation`` (and alone for the ``exact``
    variant), whose agreement with the Pareto-frontier optimum is checked to 1e-6 relative
    there. Every value it returns is the loss of a split verified feasible by
    :func:`~csc_analysis.model.design.evaluate_designs` (P1b, P1d, P1e, Theorem 1's
    domain), so it is at least the true least loss; callers that need only the least loss
    (the relaxation of :mod:`csc_analysis.bounds.lower_bound`, which lowers it by its
    ``EPS_MARGIN`` for the search's tolerance) use this instead of the cone programs. No
    max-min bracket or Chernoff bound is computed (``maximin_rate`` is NaN).
    """
    grid = check_positive_int("grid", grid)
    prob = problem.instance(instance) if problem.n_instances > 1 else problem
    found = _feasible_interval(prob, grid)
    if found is None:
        return _infeasible_split(float(prob.d_max_s[0]))
    w_lo, w_hi, contiguous = found[:3]
    return _searched_split(prob, w_lo, w_hi, contiguous, grid,
                           "1-D search on the budget line (least loss only)")


class _Programs:
    """The convex programs of the module docstring, compiled once per problem instance."""

    def __init__(self, prob: P1Problem, w_lo: float, w_hi: float, options: SolverOptions):
        cf = "printed" if prob.variant == "printed" else "derived"
        self.options = options
        up, dn = prob.uplink, prob.downlink
        th_u, th_d = float(up.theta[0]), float(dn.theta[0])
        sb_u = float(up.snr_linear[0] * up.beta[0])
        sb_d = float(dn.snr_linear[0] * dn.beta[0])
        c_u = (th_u if cf == "printed" else 1.0) / sb_u
        c_d = (th_d if cf == "printed" else 1.0) / sb_d
        w0 = float(prob.total_bandwidth_hz[0]) / MHZ
        self.wu = cp.Variable(name="W_u_MHz")
        self.wd = cp.Variable(name="W_d_MHz")
        # ln(SNR beta (k W - 1)) = ln(W - 1/k) + ln(SNR beta k), k = theta/ln 2 [1/MHz]:
        # the log of an O(1) argument keeps Clarabel's exponential cones well scaled.
        k_u, k_d = th_u * MHZ / LN2, th_d * MHZ / LN2
        self.mu_u = cp.log(self.wu - 1.0 / k_u) + float(np.log(sb_u * k_u)) - c_u
        self.mu_d = cp.log(self.wd - 1.0 / k_d) + float(np.log(sb_d * k_d)) - c_d
        base = [self.wu + self.wd <= w0, self.wu >= w_lo / MHZ, self.wu <= w_hi / MHZ,
                self.mu_u >= th_u * float(prob.lambda_u[0]),  # C_u >= lambda_u (P1b, DCP)
                self.mu_u >= 1e-9, self.mu_d >= 1e-9]
        self.t = cp.Parameter(name="t_mu_d")
        self.frontier = cp.Problem(cp.Maximize(self.mu_u), [*base, self.mu_d >= self.t])
        self.m = cp.Variable(name="m")
        self.maximin = cp.Problem(cp.Maximize(self.m),
                                  [*base, self.mu_u >= self.m, self.mu_d >= self.m])
        self.s = cp.Parameter(nonneg=True, name="s")
        d = float(prob.d_max_s[0])
        self.d = d
        self.chern = cp.Problem(cp.Minimize(-cp.log(1 - self.s * cp.inv_pos(self.mu_u))
                                            - cp.log(1 - self.s * cp.inv_pos(self.mu_d))), base)

    def frontier_point(self, t: float):
        self.t.value = float(t)
        out = solve(self.frontier, self.options)
        if out.status != "optimal":
            return None, out.reason
        return (float(self.wu.value) * MHZ, float(self.wd.value) * MHZ, out.value), ""


def optimal_split(problem: P1Problem, gain=None, *, instance: int = 0, grid: int = 2001,
                  chernoff_points: int = 12, confirm: bool = True,
                  options: SolverOptions = DEFAULT_SOLVER) -> SplitResult:
    """The bandwidth split of least packet loss for a fixed gain (module docstring).

    Parameters
    ----------
    problem : a :class:`~csc_analysis.model.design.P1Problem`; its variant picks the
        closed forms (``exact`` uses the 1-D search only).
    gain : the fixed gain K (unused by the loss: accepted so callers can say which gain
        the split is for; the result does not depend on it).
    instance : which instance of a batched problem.
    grid : points of the dense grid on the budget line (feasible interval and the 1-D
        confirmation).
    chernoff_points : exponents s tried for the Chernoff bound (0 skips it).
    confirm : run the independent 1-D search and record whether it agrees.
    """
    del gain  # the loss does not depend on K (module docstring)
    grid = check_positive_int("grid", grid)
    prob = problem.instance(instance) if problem.n_instances > 1 else problem
    d = float(prob.d_max_s[0])
    found = _feasible_interval(prob, grid)
    nan = float("nan")
    if found is None:
        return _infeasible_split(d)
    w_lo, w_hi, contiguous, _, _, _ = found
    if prob.variant == "exact":
        return _searched_split(prob, w_lo, w_hi, contiguous, grid,
                               "1-D search on the budget line (exact capacity is not DCP)")
    progs = _Programs(prob, w_lo, w_hi, options)
    _, _, _, ev_lo = _line_eval(prob, [w_lo, w_hi])
    t_hi, t_lo = float(ev_lo.mu_d[0, 0]), float(ev_lo.mu_d[0, 1])  # mu_d at w_lo, w_hi
    reasons: list[str] = []

    def loss_at_t(t):
        pt, why = progs.frontier_point(t)
        if pt is None:
            reasons.append(f"t={t:.6g}: {why}")
            return np.inf, None
        return float(_packet_loss_derived(pt[2], t, d)), pt

    pad = 1e-4 * (t_hi - t_lo)  # the ends are the edges of P1b, where the loss is ~1
    ts = np.linspace(t_lo + pad, t_hi - pad, 17)
    vals = [loss_at_t(t)[0] for t in ts]
    i = int(np.argmin(vals))
    if not np.isfinite(vals[i]):
        return SplitResult(nan, nan, nan, nan, nan, nan, d, (w_lo, w_hi), contiguous, nan,
                           (nan, nan), None, None, "unknown", "Pareto frontier (cvxpy)",
                           "; ".join(reasons))
    res = scipy.optimize.minimize_scalar(lambda t: loss_at_t(t)[0],
                                         bounds=(ts[max(i - 1, 0)], ts[min(i + 1, 16)]),
                                         method="bounded",
                                         options={"xatol": 1e-9 * max(1.0, t_hi)})
    t_best = float(res.x) if res.fun <= vals[i] else float(ts[i])
    eps, pt = loss_at_t(t_best)
    wu, wd, mu_u = pt
    mu_d = t_best
    # max-min bracket
    out = solve(progs.maximin, options)
    if out.status == "optimal":
        m = out.value
        bracket = (float(np.exp(-m * d)), float(np.exp(-m * d) * (1 + m * d)))
    else:
        m, bracket = nan, (nan, nan)
        reasons.append(f"max-min: {out.reason}")
    chern = None
    if chernoff_points and np.isfinite(m):
        best_v, best_s = 1.0, 0.0  # s -> 0 gives the trivial bound 1
        for s in m * np.linspace(0.05, 0.95, chernoff_points):
            progs.s.value = float(s)
            o = solve(progs.chern, options)
            if o.status == "optimal":
                v = float(np.exp(-s * d + o.value))
                if v < best_v:
                    best_v, best_s = v, float(s)
            else:
                reasons.append(f"Chernoff s={s:.4g}: {o.reason}")
        chern = ChernoffBound(best_v, best_s, best_v >= 1.0)
    conf = None
    if confirm:
        cw, ce = _one_d_search(prob, w_lo, w_hi, grid)
        conf = OneDSearch(cw, ce, grid, bool(abs(ce - eps) <= 1e-6 * max(eps, 1e-12)))
    return SplitResult(wu, wd, eps, mu_u, mu_d, 1 / mu_u + 1 / mu_d, d, (w_lo, w_hi),
                       contiguous, float(m), bracket, chern, conf, "optimal",
                       "Pareto frontier max{mu_u : mu_d >= t} (cvxpy, exponential cone, "
                       "Clarabel) + 1-D minimisation over t", "; ".join(reasons))
