"""The reduced P1 at a fixed loss as a SCIP model (PySCIPOpt): gains, predicted states, inputs.

At a fixed loss eps (``keep = 1 - eps``; :mod:`.loss_reduction` shows P1 = V(eps_min)) the
problem is

.. math::

    V(\\epsilon) = \\min_{K \\in [-g, g]^{mn}} J(K, \\epsilon)\\quad\\text{s.t.}\\quad
    F_\\rho(K, \\epsilon) \\le \\rho |\\hat X|_P^2 \\quad(\\texttt{P1c}),

written for the spatial branch and bound with the predicted states of ``P1f`` as variables
(states scaled by |X^_0|, so that every variable is O(1)):

* ``u_t = K x_t`` (bilinear; u_0 linear), ``x_{t+1} = A~ x_t + keep B~ u_t`` (linear);
* epigraph ``z >= sum_t x_t'Qx_t + u_t'Ru_t + w x_N'P_f x_N`` (convex quadratic; ``w = 1/2``
  printed, 1 derived) -- the objective is ``z``;
* ``P1c``: ``|A~X|^2_P + keep (2 g'u_0 + u_0'Gu_0 + F_e t_2) <= rho |X|^2_P`` with
  ``g = B~'PA~X``, ``G = B~'PB~``, ``t_2 >= Tr(K'M'PMK)``, ``t_1 >= Tr(K'B~'B~K)`` and
  ``F_e = alpha + beta t_1`` (``Longeq_1``: ``beta = eps (1-eps) X_M'X_M S``, S the geometric
  sum of the branch), with ``F_e >= E_0`` as well in the derived variant when
  ``alpha < E_0``. Each epigraph is exact: the constraint grows in t_1, t_2 and F_e (all
  coefficients are >= 0). For one input (m = 1) both traces are multiples of |K|^2, t_2 is
  replaced by ``(M'PM / B~'B~) t_1``, and P1c becomes a convex quadratic in (u_0, t_1): a
  convex constraint in K (without it SCIP relaxes the bilinear F_e t_2 and its dual bound
  stalls, ``benchmarks/README.md``).
* ``P1c`` is divided by the room ``rho - |A~X|^2_P/|X|^2_P`` (when it is not ~0): SCIP's
  feasibility tolerance is absolute on a right side of order 1, so on the unscaled room
  (1e-3 at Table II) it is 1e-3 of the room. With the bilinear t_2 form this let SCIP's
  incumbents undercut the optimum by ~1e-4; with the trace link the effect is small
  (``benchmarks/README.md``). Incumbents are re-verified either way.

Bounds given to the solver (:func:`gain_radius`, :func:`state_intervals`):

* the gain box, intersected with the ball that P1c itself implies:
  ``keep lambda_min(M'PM) |K|_F^2 (alpha + beta lambda_min(B~'B~) |K|_F^2) <= rho|X|^2_P -
  |A~X|^2_P + keep g'G^+g`` (``2g'u + u'Gu >= -g'G^+g``, ``F_e >= alpha + beta t_1``) and,
  derived, the same with ``E_0`` alone (``F_e >= E_0``): the smaller radius. (``max(E_0,
  alpha) + beta t_1`` is no lower bound of F_e where E_0 > alpha.)
* interval bounds on every predicted state and input, propagated through
  ``x_{t+1} = (A~ + keep B~ K) x_t`` by interval arithmetic over that gain box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.design import P1Problem, _Constants
from ..model.sensing import _geometric_sum
from ..model.stability import uses_theorem4
from ..variants import closed_form

INTERVAL_PAD = 1e-9  # relative widening of every propagated interval (rounding)


@dataclass(frozen=True)
class Formulation:
    """Which of the formulation's tricks are used (``benchmarks/bench_certify.py`` measures
    each): the Theorem 4 ball on K, interval bounds on the states, the m = 1 trace link,
    P1c divided by the room rho - |A~X|^2_P/|X|^2_P."""

    theorem4_gain_bounds: bool = True
    state_bounds: bool = True
    link_traces: bool = True
    scale_theorem4: bool = True


DEFAULT_FORMULATION = Formulation()


@dataclass(frozen=True)
class ReducedData:
    """The numbers of the reduced problem at one loss (one instance), in model units."""

    eps: float
    keep: float
    scale: float        # |X^_0| (states are divided by it)
    x0: np.ndarray      # X^_0 / scale
    va: float           # |A~X^|^2_P / |X^|^2_P
    g: np.ndarray       # B~'PA~X^ * scale / |X^|^2_P
    gram: np.ndarray    # B~'PB~ * scale^2 / |X^|^2_P
    gram_m: np.ndarray  # M'PM / |X^|^2_P
    gram_b: np.ndarray  # B~'B~
    alpha: float        # F_e = alpha + beta t_1 (Longeq_1)
    beta: float
    e0: float           # E_0 (the derived F_e is also >= E_0)
    derived: bool
    rho: float
    w_terminal: float


def reduced_data(prob: P1Problem, eps: float) -> ReducedData:
    """The constants of :mod:`global_model`'s formulation for instance 0 of ``prob`` at
    loss ``eps`` (the same constants as :func:`~csc_analysis.model.design.evaluate_designs`)."""
    c = _Constants.build(prob)
    cf = closed_form(prob.variant)
    x = prob.estimate[0]
    scale = float(np.linalg.norm(x))
    vx = float(c.v_x[0, 0])
    t_a, tau = float(c.trace_a), float(c.tau[0, 0])
    e0 = float(c.e0[0, 0])
    c_per = eps * (1.0 - eps) * float(c.x_m2[0, 0])  # c = c_per * Tr(K'B~'B~K)
    if cf == "printed" and abs(t_a - 1.0) <= 1e-12:
        alpha, s = e0, tau
    elif cf == "printed" and t_a < 1.0:
        alpha, s = e0, 1.0 / (1.0 - t_a)
    else:
        alpha, s = t_a**tau * e0, float(_geometric_sum(t_a, tau))
    return ReducedData(
        eps=float(eps), keep=1.0 - float(eps), scale=scale, x0=x / scale,
        va=float(c.v_ax[0, 0]) / vx, g=c.g[0] * scale / vx, gram=c.gram * scale**2 / vx,
        gram_m=c.gram_m / vx, gram_b=c.gram_b, alpha=alpha, beta=c_per * s, e0=e0,
        derived=cf == "derived", rho=float(prob.rho[0]),
        w_terminal=0.5 if cf == "printed" else 1.0)


def fe_floor(d: ReducedData) -> float:
    """``f_0``, a lower bound of F_e valid for every gain: max(E_0, alpha) derived, alpha
    printed."""
    return max(d.e0, d.alpha) if d.derived else d.alpha


def rate_floor(d: ReducedData) -> float:
    """A lower bound, over every gain, of Theorem 4's bound F_rho / |X|^2_P at this loss.

    With u = KX: ``Tr(K'M'PMK) >= u'M'PMu / |X|^2`` (``KK' >= KXX'K'/|X|^2``) and
    ``F_e >= f_0``, so ``F_rho/|X|_P^2 >= va + keep min_u (2 g'u + u'(G + f_0 M'PM/|X|^2)u)
    = va - keep g'(G + f_0 M'PM/|X|^2)^+ g`` (in the model's scaled units). It grows with
    eps, so its value at a lower bound of the least loss bounds every reachable loss: above
    rho, P1 is infeasible for every gain.
    """
    h = d.gram + fe_floor(d) * d.gram_m  # u scaled by |X|: |X|^2 M'PM/|X|^2 -> gram_m
    return float(d.va - d.keep * d.g @ np.linalg.pinv(h) @ d.g)


def gain_radius(d: ReducedData) -> float:
    """Radius of the ball {|K|_F <= R} that P1c implies (module docstring); inf if none."""
    lam_m = float(np.linalg.eigvalsh(d.gram_m)[0])
    lam_b = float(np.linalg.eigvalsh(d.gram_b)[0])
    if lam_m <= 0:
        return float("inf")
    rhs = d.rho - d.va + d.keep * float(d.g @ np.linalg.pinv(d.gram) @ d.g)
    if rhs <= 0:
        return 0.0
    a2 = d.keep * lam_m * d.beta * lam_b
    # F_e >= alpha + beta t_1 and (derived) F_e >= E_0, each alone: max(E_0, alpha) + beta t_1
    # is no lower bound of F_e = max(E_0, alpha + beta t_1) where E_0 > alpha
    a1 = d.keep * lam_m * d.alpha
    if a2 > 0:
        t = (-a1 + np.sqrt(a1 * a1 + 4 * a2 * rhs)) / (2 * a2)
    else:
        t = rhs / a1 if a1 > 0 else float("inf")
    if d.derived:
        t = min(t, rhs / (d.keep * lam_m * d.e0))
    return float(np.sqrt(t) * (1 + 1e-9))


def state_intervals(a_t: np.ndarray, b_t: np.ndarray, keep: float, x0: np.ndarray,
                    k_lo: np.ndarray, k_hi: np.ndarray, horizon: int):
    """Interval bounds (lo, hi) of shape (N+1, n) on the states and (N, m) on the inputs of
    ``u_t = K x_t``, ``x_{t+1} = A~x_t + keep B~u_t`` for K in the box [k_lo, k_hi] (m, n)."""
    n, m = a_t.shape[0], b_t.shape[1]
    xl, xh = [x0.copy()], [x0.copy()]
    ul_all, uh_all = [], []
    for t in range(horizon):
        prods = np.stack([k_lo * xl[t], k_lo * xh[t], k_hi * xl[t], k_hi * xh[t]])
        ul, uh = prods.min(axis=0).sum(axis=1), prods.max(axis=0).sum(axis=1)
        pad = INTERVAL_PAD * (np.abs(ul) + np.abs(uh))
        ul, uh = ul - pad, uh + pad
        ul_all.append(ul)
        uh_all.append(uh)
        lo = np.zeros(n)
        hi = np.zeros(n)
        for i in range(n):
            terms = [(a_t[i, j], xl[t][j], xh[t][j]) for j in range(n)]
            terms += [(keep * b_t[i, j], ul[j], uh[j]) for j in range(m)]
            for c, lo_j, hi_j in terms:
                lo[i] += min(c * lo_j, c * hi_j)
                hi[i] += max(c * lo_j, c * hi_j)
        pad = INTERVAL_PAD * (np.abs(lo) + np.abs(hi))  # cover the rounding of the sums
        xl.append(lo - pad)
        xh.append(hi + pad)
    return np.array(xl), np.array(xh), np.array(ul_all), np.array(uh_all)


def capped_intervals(a_t: np.ndarray, b_t: np.ndarray, keep: float, x0: np.ndarray,
                     k_lo: np.ndarray, k_hi: np.ndarray, horizon: int,
                     x_cap: np.ndarray | None = None, u_cap: np.ndarray | None = None,
                     u0_bounds: tuple[np.ndarray, np.ndarray] | None = None):
    """Interval bounds (lo, hi) of shape (N+1, n) on the states and (N, m) on the inputs of
    ``u_t = K x_t``, ``x_{t+1} = A~x_t + keep B~u_t`` for every K in [k_lo, k_hi] whose
    trajectory stays within the caps ``|x_t| <= x_cap[t]`` (N+1, n) and ``|u_t| <= u_cap``
    (m,) and ``u_0`` in ``u0_bounds`` (:func:`p1c_input_interval`): interval arithmetic,
    intersected with the caps at every step (with infinite caps it is
    :func:`~.global_model.state_intervals`). Widened by ``INTERVAL_PAD`` for rounding.
    """
    n, m = a_t.shape[0], b_t.shape[1]
    x_cap = np.full((horizon + 1, n), np.inf) if x_cap is None else x_cap
    u_cap = np.full(m, np.inf) if u_cap is None else u_cap
    xl, xh = [x0.copy()], [x0.copy()]
    ul_all, uh_all = [], []
    bk = keep * b_t
    for t in range(horizon):
        prods = np.stack([k_lo * xl[t], k_lo * xh[t], k_hi * xl[t], k_hi * xh[t]])
        ul, uh = prods.min(axis=0).sum(axis=1), prods.max(axis=0).sum(axis=1)
        pad = INTERVAL_PAD * (np.abs(ul) + np.abs(uh))
        ul, uh = np.maximum(ul - pad, -u_cap), np.minimum(uh + pad, u_cap)
        if t == 0 and u0_bounds is not None:
            ul, uh = np.maximum(ul, u0_bounds[0]), np.minimum(uh, u0_bounds[1])
        ul_all.append(ul)
        uh_all.append(uh)
        lo = (np.minimum(a_t * xl[t], a_t * xh[t]).sum(axis=1)
              + np.minimum(bk * ul, bk * uh).sum(axis=1))
        hi = (np.maximum(a_t * xl[t], a_t * xh[t]).sum(axis=1)
              + np.maximum(bk * ul, bk * uh).sum(axis=1))
        pad = INTERVAL_PAD * (np.abs(lo) + np.abs(hi))
        xl.append(np.maximum(lo - pad, -x_cap[t + 1]))
        xh.append(np.minimum(hi + pad, x_cap[t + 1]))
    return np.array(xl), np.array(xh), np.array(ul_all), np.array(uh_all)


def _cap_from(weight: np.ndarray, budget: float) -> np.ndarray:
    """``|v_j| <= sqrt(budget (W^-1)_jj)`` on ``v'Wv <= budget`` (W > 0; else inf)."""
    w = 0.5 * (weight + weight.T)
    if budget < 0:
        return np.zeros(w.shape[0])
    if np.linalg.eigvalsh(w)[0] <= 1e-12 * max(1.0, float(np.abs(w).max())):
        return np.full(w.shape[0], np.inf)
    return np.sqrt(budget * np.diag(np.linalg.inv(w))) * (1 + 1e-9)


def cost_caps(prob: P1Problem, d: ReducedData, ub_scaled: float):
    """Caps on |x_t| (N+1, n) and |u_t| (m,) that ``J/s^2 <= ub_scaled`` implies (module
    docstring); infinite without a finite bound."""
    n, hor = prob.n_states, prob.horizon
    if not np.isfinite(ub_scaled):
        return np.full((hor + 1, n), np.inf), np.full(prob.n_inputs, np.inf)
    c = ub_scaled - float(d.x0 @ prob.q @ d.x0)
    x_cap = np.empty((hor + 1, n))
    x_cap[0] = np.abs(d.x0) * (1 + 1e-9)
    x_cap[1:hor] = _cap_from(prob.q, c)
    x_cap[hor] = _cap_from(d.w_terminal * prob.p_terminal, c)
    return x_cap, _cap_from(prob.r, c)


#: the mean-square block certifies r(T_K) < rho (1 + MS_RATE_SLACK): a relaxation of <= rho
MS_RATE_SLACK = 1e-9


def add_mean_square_block(mdl, kv, prob: P1Problem, eps: float, k_lo, k_hi) -> None:
    """Add ``r(T_K(eps)) <= rho`` to a SCIP model with gain variables ``kv`` (m x n), as a
    relaxation: every gain that meets the condition meets the block, and every gain that
    meets the block has ``r(T_K) < rho' = rho (1 + MS_RATE_SLACK)`` (or ``rho'`` as an
    eigenvalue of T_K with a PSD eigenvector, a set of measure zero).

    The block is on the adjoint ``T_K^*(P) = eps A~'PA~ + (1-eps) A_c'PA_c`` (A_c = A~ +
    B~K; ``r(T_K^*) = r(T_K)``)::

        rho' P - T_K^*(P) = t I,   P = R R',   Tr P = 1,   t >= 0,

    R lower triangular with diagonal >= 0, so P >= 0, and every variable is bounded
    (|P_ij|, |R_ij| <= 1, 0 <= t <= rho'/n). Why it is exact: if ``r(T_K) <= rho < rho'``,
    ``P = (rho' I - T_K^*)^{-1}(I)`` is positive definite (Neumann series of a positive
    operator) and, normalised to trace 1, meets the block with ``t = 1/Tr P > 0``.
    Conversely ``t > 0`` gives ``rho' P = tI + T_K^*(P) > 0``, so ``P > 0`` and
    ``T_K^*(P) < rho' P``, hence ``r(T_K) < rho'``. With ``A_c'PA_c = A~'PA~ + K'B~'PA~ +
    A~'PB~K + K'B~'PB~K`` the constraints are bilinear in (K, P) and trilinear in
    (K, K, P): P enters directly (the primal form on T_K needs W = A_c R as further
    variables, and SCIP closed its gap at Table II about ten times more slowly:
    benchmarks/README.md). SCIP's feasibility tolerance only enlarges the set, so its dual
    bound stays a lower bound.
    """
    from pyscipopt import quicksum

    del k_lo, k_hi  # the block needs no bounds beyond the gain variables' own
    a_t, b_t = prob.a_tilde, prob.b_tilde
    n, m = a_t.shape[0], b_t.shape[1]
    rho_p = float(prob.rho[0]) * (1.0 + MS_RATE_SLACK)
    keep = 1.0 - float(eps)
    r = [[mdl.addVar(f"R_{i}_{j}", lb=0.0 if i == j else -1.0, ub=1.0) if j <= i else 0.0
          for j in range(n)] for i in range(n)]
    t = mdl.addVar("ms_t", lb=0.0, ub=rho_p / n)
    p = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i, n):
            v = mdl.addVar(f"P_{i}_{j}", lb=0.0 if i == j else -1.0, ub=1.0)
            mdl.addCons(v == quicksum(r[i][k] * r[j][k] for k in range(min(i, j) + 1)))
            p[i][j] = p[j][i] = v
    mdl.addCons(quicksum(p[i][i] for i in range(n)) == 1.0)

    def bp(l, j):  # (B~'P)_lj
        return quicksum(float(b_t[i, l]) * p[i][j] for i in range(n) if b_t[i, l] != 0.0)

    def bpa(l, j):  # (B~'PA~)_lj
        return quicksum(bp(l, k) * float(a_t[k, j]) for k in range(n) if a_t[k, j] != 0.0)

    def bpb(l, q):  # (B~'PB~)_lq
        return quicksum(float(b_t[k, q]) * bp(l, k) for k in range(n) if b_t[k, q] != 0.0)

    for i in range(n):
        for j in range(i, n):
            apa = quicksum(float(a_t[k, i] * a_t[h, j]) * p[k][h] for k in range(n)
                           for h in range(n) if a_t[k, i] != 0.0 and a_t[h, j] != 0.0)
            cross = quicksum(kv[l][i] * bpa(l, j) + kv[l][j] * bpa(l, i) for l in range(m))
            quad = quicksum(kv[l][i] * kv[q][j] * bpb(l, q) for l in range(m)
                            for q in range(m))
            rhs = t if i == j else 0.0
            mdl.addCons(rho_p * p[i][j] - apa - keep * (cross + quad) == rhs)


@dataclass
class SCIPModel:
    """A built model and its variable handles."""

    model: object
    gain: list          # K entries, row-major
    objective: object   # the epigraph variable z
    data: ReducedData
    gain_lo: np.ndarray
    gain_hi: np.ndarray


def build_model(prob: P1Problem, eps: float,
                formulation: Formulation = DEFAULT_FORMULATION, *,
                theorem4: bool | None = None, mean_square: bool = False,
                cost_cap: float = np.inf) -> SCIPModel:
    """The SCIP model of V(eps) for instance 0 of ``prob`` (module docstring).

    ``theorem4``: include ``P1c`` (default: where ``prob.stability`` uses it);
    ``mean_square``: include the exact mean-square condition as the Lyapunov block of
    :func:`add_mean_square_block` (a relaxation of ``r(T_K(eps)) <= rho``); ``cost_cap``: a
    verified design's cost U >= min (model units): the states and inputs are then also
    bounded by what ``J <= U`` implies (:func:`cost_caps`; the optimum has J* <= U, so the
    model's dual bound stays a lower bound of it).
    """
    from pyscipopt import Model, quicksum

    if theorem4 is None:
        theorem4 = uses_theorem4(prob.stability)
    d = reduced_data(prob, eps)
    a_t, b_t, n, m, hor = (prob.a_tilde, prob.b_tilde, prob.n_states, prob.n_inputs,
                           prob.horizon)
    gb = float(prob.gain_bound)
    rad = gain_radius(d) if formulation.theorem4_gain_bounds and theorem4 else float("inf")
    k_hi = np.full((m, n), min(gb, rad))
    k_lo = -k_hi
    mdl = Model("P1_reduced")
    mdl.hideOutput(True)
    kv = [[mdl.addVar(f"K_{i}_{j}", lb=k_lo[i, j], ub=k_hi[i, j]) for j in range(n)]
          for i in range(m)]
    if formulation.state_bounds and np.isfinite(cost_cap):
        x_cap, u_cap = cost_caps(prob, d, float(cost_cap) / d.scale**2)
        xl, xh, ul, uh = capped_intervals(a_t, b_t, d.keep, d.x0, k_lo, k_hi, hor,
                                          x_cap, u_cap)
    elif formulation.state_bounds:
        xl, xh, ul, uh = state_intervals(a_t, b_t, d.keep, d.x0, k_lo, k_hi, hor)
    else:
        xl = xh = ul = uh = None

    def bounded(name, lo_arr, hi_arr, idx):
        if lo_arr is None:
            return mdl.addVar(name, lb=None, ub=None)
        return mdl.addVar(name, lb=float(lo_arr[idx]), ub=float(hi_arr[idx]))

    x = [[float(v) for v in d.x0]]
    u = []
    for t in range(hor):
        ut = [bounded(f"u_{t}_{i}", ul, uh, (t, i)) for i in range(m)]
        for i in range(m):
            mdl.addCons(ut[i] == quicksum(kv[i][j] * x[t][j] for j in range(n)))
        u.append(ut)
        xt = [bounded(f"x_{t + 1}_{i}", xl, xh, (t + 1, i)) for i in range(n)]
        for i in range(n):
            mdl.addCons(xt[i] == quicksum(float(a_t[i, j]) * x[t][j] for j in range(n)
                                          if a_t[i, j] != 0.0)
                        + quicksum(d.keep * float(b_t[i, j]) * ut[j] for j in range(m)
                                   if b_t[i, j] != 0.0))
        x.append(xt)

    def quad(mat, vec):
        return quicksum(float(mat[i, j]) * vec[i] * vec[j] for i in range(len(vec))
                        for j in range(len(vec)) if mat[i, j] != 0.0)

    cost = (quicksum(quad(prob.q, x[t]) for t in range(1, hor)) + quad(prob.q, x[0])
            + quicksum(quad(prob.r, u[t]) for t in range(hor))
            + d.w_terminal * quad(prob.p_terminal, x[hor]))
    z = mdl.addVar("J", lb=0.0, ub=None)
    mdl.addCons(cost <= z)
    if mean_square:
        add_mean_square_block(mdl, kv, prob, d.eps, k_lo, k_hi)
    if not theorem4:
        mdl.setObjective(z, "minimize")
        return SCIPModel(mdl, [kv[i][j] for i in range(m) for j in range(n)], z, d, k_lo,
                         k_hi)
    # Theorem 4 (P1c) at the estimate
    kk = [kv[i][j] for i in range(m) for j in range(n)]
    t1 = mdl.addVar("t1", lb=0.0, ub=None)
    mdl.addCons(quicksum(float(d.gram_b[i, k]) * kv[i][j] * kv[k][j] for i in range(m)
                         for k in range(m) for j in range(n) if d.gram_b[i, k] != 0.0) <= t1)
    if m == 1 and formulation.link_traces and d.gram_b[0, 0] > 0:
        t2 = (float(d.gram_m[0, 0]) / float(d.gram_b[0, 0])) * t1  # both multiples of |K|^2
    else:
        t2 = mdl.addVar("t2", lb=0.0, ub=None)
        mdl.addCons(quicksum(float(d.gram_m[i, k]) * kv[i][j] * kv[k][j] for i in range(m)
                             for k in range(m) for j in range(n) if d.gram_m[i, k] != 0.0)
                    <= t2)
    if d.derived and d.alpha < d.e0:
        fe = mdl.addVar("F_e", lb=d.e0, ub=None)
        mdl.addCons(fe >= d.alpha + d.beta * t1)
    else:
        fe = d.alpha + d.beta * t1
    u0 = u[0]
    lin = quicksum(2.0 * float(d.g[i]) * u0[i] for i in range(m))
    # scaled by the room rho - |A~X|^2_P/|X|^2_P that the gain has: SCIP's feasibility
    # tolerance (absolute on a right side of 1) is then relative to that room, not to rho
    room = d.rho - d.va
    sc = abs(room) if abs(room) > 1e-12 and formulation.scale_theorem4 else 1.0
    mdl.addCons((d.keep / sc) * (lin + quad(d.gram, u0) + fe * t2) <= room / sc)
    mdl.setObjective(z, "minimize")
    del kk
    return SCIPModel(mdl, [kv[i][j] for i in range(m) for j in range(n)], z, d, k_lo, k_hi)
