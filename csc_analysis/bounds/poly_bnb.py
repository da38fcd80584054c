"""A solver-free certificate of P1: a batched spatial branch and bound on the gain (m = 1).

At the least loss's lower end ``eps`` (:mod:`.loss_reduction`: P1 = V(eps_min) >= V(eps))
the reduced P1 is a problem in the gain K alone (one input: ``n`` entries)::

    V(eps) = min_K J(K)  s.t.  rate(K) <= rho (P1c),  |K_j| <= g,

with ``J(K) = sum_{t<N} x_t'Qx_t + R u_t^2 + w x_N'P_f x_N``, ``u_t = K x_t``,
``x_{t+1} = A~ x_t + keep B~ u_t`` from ``x_0 = X^`` (``ControlCost`` along ``P1f``; a
polynomial of degree 2N in K) and Theorem 4's bound (``rhoTheorem``, ``Longeq_1``)::

    rate(K) = [|A~X^|_P^2 + keep (2 g u_0 + G u_0^2 + G_m psi(|K|^2))] / |X^|_P^2,
    psi(s) = s F_e = max(E_0 s, alpha s + beta G_b s^2)   (printed: alpha s + beta G_b s^2)

(``g = B~'PA~X^``, ``G = B~'PB~``, ``G_m = M'PM``, ``G_b = B~'B~``: scalars for m = 1;
the constants of :func:`~csc_analysis.model.design.evaluate_designs`).

**The feasible set is convex** (the argument every box discard rests on): for m = 1,
``2 g u_0 + G u_0^2`` is a convex quadratic of the linear ``u_0 = K X^`` (G >= 0); psi is
convex and nondecreasing on s >= 0 (a maximum of ``E_0 s`` and ``alpha s + beta G_b s^2``
with ``E_0, alpha, beta, G_b >= 0``), so ``psi(|K|^2)`` is convex; ``keep, G_m >= 0``.
Hence ``rate(K') >= rate(c) + a'(K' - c)`` for every K' and every subgradient ``a`` of the
rate at c (the gradient of the branch of the maximum that is active at c). On a box
``K = c + delta``, ``|delta_j| <= h_j``, every point meeting P1c meets the half-space
``a'delta <= b`` with ``b = rho - rate(c)``: the feasible part of the box lies in it, and
the box holds no feasible gain when ``b < -sum_j |a_j| h_j``. (For m > 1 the product of
the two traces is not convex; :func:`certify_bnb` refuses such problems.) The search cube is
the gain box cut to the ball that P1c implies (:func:`~.global_model.gain_radius`).

**The cost's lower bound on a box** (a centred form with an interval Hessian): by
Taylor's theorem with the integral remainder,
``J(c + delta) = J(c) + grad J(c)'delta + int_0^1 (1-s) delta'H(c + s delta)delta ds``;
if every Hessian H over the box lies in the interval matrix ``H(c) +- H_rad``
(entrywise), then ``delta'H delta`` is at least each of

* ``sum_j min(0, H_lo,jj) h_j^2 - sum_{j != k} max|H_jk| h_j h_k`` (every entry at its
  worst, a positive diagonal dropped), and
* ``n min(0, lambda_min(D H(c) D)) - sum_jk H_rad,jk h_j h_k`` with ``D = diag(h)``
  (``delta = D z``, ``|z_j| <= 1``, so ``z'(DH(c)D)z >= lambda_min |z|^2 >= n
  min(0, lambda_min)``): the centre's Hessian kept whole, which is third order in h where
  H(c) is positive semidefinite;

so with R = 1/2 (the smaller of their negatives) >= 0,

    J(c + delta) >= J(c) + grad J(c)'delta - R(box).

The bound of the box is ``J(c) - R + min {grad J(c)'delta : a'delta <= b, |delta| <= h}``,
the minimum of a linear function over the box cut by the half-space (a linear program in n
variables), which is solved exactly by its one-dimensional dual: ``max_{lambda >= 0}
-lambda b - sum_j h_j |grad_j + lambda a_j|`` (a concave piecewise-linear function,
maximal at ``lambda = 0`` or at a breakpoint ``-grad_j / a_j``; every lambda >= 0 gives a
valid bound by weak duality, so evaluating the breakpoints is exact and any rounding of
the choice of lambda is harmless).

The interval Hessian comes from the recursion itself, not from a polynomial: the states,
their first and second derivatives in K (forward mode: ``x'_{t+1} = A~x'_t + keep B~u'_t``,
``u'_t = x_t + K x'_t``, and likewise for the second derivatives) are propagated in
**midpoint-radius interval arithmetic** with K in the box (``K = c +- h``), and the
Hessian of J is assembled from those intervals. The midpoints are the values at the centre;
with ``h = 0`` the same code gives J(c) and grad J(c) with a radius that bounds only their
rounding.

**Rounding.** Every midpoint-radius operation adds to the radius ``PAD`` (1e-12) times the
sum of the absolute values of its terms (``|a||b|`` for a product, ``sum |c_i||z_i|`` for a
linear combination), which covers the rounding of that operation (a few units of 1.1e-16
relative to the same sum) with a factor > 1000 to spare, so each computed radius bounds
the true deviation of the exact quantity from the computed midpoint. The rate and its
gradient at c are computed in closed form; ``b`` is reduced and the half-space widened by
``PAD`` times the sum of the absolute values of the rate's terms (and of the gradient's),
so the half-space contains the exact one. The linear program's value is lowered by
``PAD`` times the sum of the absolute values of its terms. Finally the lower bound is
multiplied by ``1 - LOWER_MARGIN`` (1e-9, as SCIP's in :mod:`.global_opt`); the constants
(``g, G, ...``) are those :func:`evaluate_designs` uses.

**A zeroth-order pre-filter** (:func:`capped_cost_bound`): interval arithmetic along the
recursion with the states cut to what ``J <= T`` allows (T the incumbent below); a box
whose intervals leave the caps holds no point cheaper than T. The larger of this, the
centred form above, J's own interval and the first-order form ``J(c) - sum_j h_j
max|dJ/dK_j|`` (interval gradient over the box) is the box's bound.

**The branch and bound** (:func:`branch_and_bound`): best-first in batches (the open boxes
of least bound are split in two along the side with the largest ``h_j (|dJ/dK_j| + 1/2
sum_k max|H_jk| h_k)``, all children evaluated in one array program). A box is discarded
when its half-space misses it (no feasible gain) or its bound is at least the threshold T,
the least J found so far at a box centre that meets P1c (or at the warm start); a box
whose bound is within the target gap below T is closed. Whatever T is (even a point that
only seems feasible in floating point), ``min(T, bounds of the open and closed boxes) <=
V(eps)``: every box not kept has a bound >= T, and the bound of a box is below J at every
feasible point of it. The incumbent is improved by a local solve (SLSQP) from the best
centre. The upper end is never the solver's word: :func:`certify_bnb` moves the incumbent
to the verified split and re-evaluates it with :func:`~.global_opt.verify_design` like
every other certificate.

**Where it pays** (``benchmarks/README.md``, issue 20): where the search cube is small (P1c's
ball well inside the gain box: low loss, rho away from 1) it closes a gap of 1e-3 in 0.1-0.3
CPU s, 2-5x less than SCIP, and on mid-sized cubes often in 1-9 s where SCIP stops above the
gap; where the gain box itself bounds the search (high loss, rho near 1) the interval bounds
of the degree-2N recursion stay loose on large boxes and it rarely closes within seconds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from ..model.design import P1Problem, _Constants
from .global_model import ReducedData, gain_radius, reduced_data

PAD = 1e-12           # relative rounding allowance of every interval operation
LOWER_MARGIN = 1e-9   # relative margin taken off the final lower bound
SOLVER_NAME = "csc_analysis poly_bnb"


# ---------------------------------------------------------------- the reduced problem


@dataclass(frozen=True)
class GainProblem:
    """The reduced P1 at one loss for one instance, one input (module docstring), in model
    units (the estimate X^ unscaled; J in cost units)."""

    a: np.ndarray        # A~ (n, n)
    b: np.ndarray        # B~ (n,) (one input)
    q: np.ndarray        # Q (n, n)
    r: float             # R
    pf: np.ndarray       # w P_f (n, n), the terminal weight with its factor
    horizon: int
    x0: np.ndarray       # X^ (n,)
    keep: float          # 1 - eps
    v_x: float           # |X^|_P^2
    v_ax: float          # |A~X^|_P^2
    g: float             # B~'PA~X^
    gram: float          # B~'PB~
    gram_m: float        # M'PM
    gram_b: float        # B~'B~
    e0: float
    alpha: float
    beta: float
    derived: bool
    rho: float
    box: float           # the search cube |K_j| <= box (gain box within P1c's ball)
    data: ReducedData

    @property
    def n(self) -> int:
        return int(self.x0.size)


def gain_problem(prob: P1Problem, eps: float) -> GainProblem:
    """:class:`GainProblem` of instance 0 of ``prob`` at loss ``eps`` (m = 1)."""
    c = _Constants.build(prob)
    d = reduced_data(prob, eps)
    negative = [v for v in (d.e0, d.alpha, d.beta, float(c.gram[0, 0]),
                            float(c.gram_m[0, 0]), float(c.gram_b[0, 0]), d.keep) if v < 0]
    if negative:  # the convexity of P1c (module docstring) needs every coefficient >= 0
        from ..errors import InvalidArgumentError

        raise InvalidArgumentError(f"Theorem 4's coefficients must be >= 0 for the branch "
                                   f"and bound, got {negative}")
    box = min(float(prob.gain_bound), gain_radius(d))
    return GainProblem(
        a=np.asarray(prob.a_tilde, float), b=np.asarray(prob.b_tilde, float)[:, 0],
        q=np.asarray(prob.q, float), r=float(prob.r[0, 0]),
        pf=d.w_terminal * np.asarray(prob.p_terminal, float), horizon=int(prob.horizon),
        x0=np.asarray(prob.estimate[0], float), keep=d.keep, v_x=float(c.v_x[0, 0]),
        v_ax=float(c.v_ax[0, 0]), g=float(c.g[0, 0]), gram=float(c.gram[0, 0]),
        gram_m=float(c.gram_m[0, 0]), gram_b=float(c.gram_b[0, 0]), e0=d.e0, alpha=d.alpha,
        beta=d.beta, derived=d.derived, rho=d.rho, box=float(box), data=d)


# ---------------------------------------------------------------- interval arithmetic
# midpoint-radius pairs (m, r), the box axis last: the exact value lies in [m - r, m + r]


def _sum(*pairs):
    """Sum of intervals; the radius covers the rounding of the midpoints' sum."""
    m = pairs[0][0]
    r = pairs[0][1]
    mag = np.abs(pairs[0][0]) + pairs[0][1]
    for pm, pr in pairs[1:]:
        m = m + pm
        r = r + pr
        mag = mag + np.abs(pm) + pr
    return m, r + PAD * mag


def _mul(am, ar, bm, br):
    """Product of intervals (arrays broadcast)."""
    m = am * bm
    return m, (1 + PAD) * (np.abs(am) + ar) * (np.abs(bm) + br) - np.abs(m)


def _dot(km, kr, zm, zr):
    """``sum_i K_i z_i`` over the first axis: K (d, P) and z (d, ..., P) intervals."""
    extra = (slice(None),) + (None,) * (zm.ndim - 2)
    m = np.sum(km[extra] * zm, axis=0)
    mag = np.sum((np.abs(km) + kr)[extra] * (np.abs(zm) + zr), axis=0)
    ab = np.sum(np.abs(km[extra] * zm), axis=0)
    return m, (1 + PAD) * mag - ab


def _apply(mat, zm, zr, vec=None, um=None, ur=None):
    """``mat z (+ vec u)`` over the first axis with exact ``mat`` (n, n), ``vec`` (n, )."""
    am = np.abs(mat)
    m = np.tensordot(mat, zm, axes=(1, 0))
    r = np.tensordot(am, zr, axes=(1, 0))
    ab = np.tensordot(am, np.abs(zm), axes=(1, 0))
    if vec is not None:
        shape = (-1,) + (1,) * (um.ndim)
        m = m + vec.reshape(shape) * um[None]
        r = r + np.abs(vec).reshape(shape) * ur[None]
        ab = ab + np.abs(vec).reshape(shape) * np.abs(um)[None]
    return m, (1 + PAD) * r + PAD * ab


def _form(mat, vm, vr, wm, wr):
    """``v'W w`` over the first axis: v (n, *a, P), w (n, *b, P) -> (*a, *b, P)."""
    am = np.abs(mat)
    wm2 = np.tensordot(mat, wm, axes=(1, 0))
    mag_w = np.tensordot(am, np.abs(wm) + wr, axes=(1, 0))
    ab_w = np.tensordot(am, np.abs(wm), axes=(1, 0))
    a_dims = vm.ndim - 2
    b_dims = wm.ndim - 2
    vi = (slice(None),) + (slice(None),) * a_dims + (None,) * b_dims
    wi = (slice(None),) + (None,) * a_dims + (slice(None),) * b_dims
    m = np.sum(vm[vi] * wm2[wi], axis=0)
    mag = np.sum((np.abs(vm) + vr)[vi] * mag_w[wi], axis=0)
    ab = np.sum(np.abs(vm)[vi] * ab_w[wi], axis=0)
    return m, (1 + PAD) * mag - ab


@dataclass
class _Taylor:
    """J (P, ), its gradient (n, P) and its Hessian (n, n, P) as midpoint-radius
    intervals over boxes."""

    jm: np.ndarray
    jr: np.ndarray
    gm: np.ndarray
    gr: np.ndarray
    hm: np.ndarray
    hr: np.ndarray


def cost_taylor(gp: GainProblem, c: np.ndarray, h: np.ndarray) -> _Taylor:
    """J, grad J and the Hessian of J over the boxes ``c +- h`` (P, n) in midpoint-radius
    arithmetic along the recursion (module docstring): the midpoints are the values at c;
    every exact value at every K of the box lies within the radius. Arrays are returned
    with the box axis last."""
    p, n = c.shape
    km, kr = np.ascontiguousarray(c.T), np.ascontiguousarray(h.T)
    iu, ju = np.triu_indices(n)
    xm = np.repeat(gp.x0[:, None], p, axis=1)
    xr = np.zeros((n, p))
    dxm = np.zeros((n, n, p))          # dx_i / dK_j
    dxr = np.zeros((n, n, p))
    ddxm = np.zeros((n, iu.size, p))   # d2x_i / dK_j dK_k, j <= k
    ddxr = np.zeros((n, iu.size, p))
    j_i = (np.zeros(p), np.zeros(p))
    g_i = (np.zeros((n, p)), np.zeros((n, p)))
    h_i = (np.zeros((iu.size, p)), np.zeros((iu.size, p)))
    kb = gp.keep * gp.b
    for t in range(gp.horizon + 1):
        w = gp.pf if t == gp.horizon else gp.q
        # the stage cost x'Wx and its derivatives
        s0 = _form(w, xm, xr, xm, xr)
        s1 = _form(w, xm, xr, dxm, dxr)                       # (n, P)
        s2 = _form(w, dxm, dxr, dxm, dxr)                     # (n, n, P)
        s2b = _form(w, xm, xr, ddxm, ddxr)                    # (T, P)
        j_i = _sum(j_i, s0)
        g_i = _sum(g_i, (2 * s1[0], 2 * s1[1]))
        h_i = _sum(h_i, (2 * s2[0][iu, ju], 2 * s2[1][iu, ju]), (2 * s2b[0], 2 * s2b[1]))
        if t == gp.horizon:
            break
        # u = K x, u'_j = x_j + K x'_j, u''_jk = x'_j,k + x'_k,j + K x''_jk
        um, ur = _dot(km, kr, xm, xr)
        du = _sum((xm, xr), _dot(km, kr, dxm, dxr))
        ddu = _sum((dxm[ju, iu] + dxm[iu, ju], dxr[ju, iu] + dxr[iu, ju]),
                   _dot(km, kr, ddxm, ddxr))
        q0 = _mul(um, ur, um, ur)
        q1 = _mul(um[None], ur[None], du[0], du[1])
        q2 = _mul(du[0][iu], du[1][iu], du[0][ju], du[1][ju])
        q2b = _mul(um[None], ur[None], ddu[0], ddu[1])
        rr = gp.r
        j_i = _sum(j_i, (rr * q0[0], rr * q0[1]))
        g_i = _sum(g_i, (2 * rr * q1[0], 2 * rr * q1[1]))
        h_i = _sum(h_i, (2 * rr * q2[0], 2 * rr * q2[1]), (2 * rr * q2b[0], 2 * rr * q2b[1]))
        # x+ = A~x + keep B~ u, and the same for the derivatives
        xm, xr = _apply(gp.a, xm, xr, kb, um, ur)
        dxm, dxr = _apply(gp.a, dxm, dxr, kb, du[0], du[1])
        ddxm, ddxr = _apply(gp.a, ddxm, ddxr, kb, ddu[0], ddu[1])
    hm = np.zeros((n, n, p))
    hr = np.zeros((n, n, p))
    hm[iu, ju], hm[ju, iu] = h_i[0], h_i[0]
    hr[iu, ju], hr[ju, iu] = h_i[1], h_i[1]
    return _Taylor(j_i[0], j_i[1], g_i[0], g_i[1], hm, hr)


def _sq_min(lo, hi):
    """min of v^2 over [lo, hi] (elementwise)."""
    return np.where(lo > 0, lo * lo, np.where(hi < 0, hi * hi, 0.0))


def capped_cost_bound(gp: GainProblem, c: np.ndarray, h: np.ndarray, cap: float):
    """A lower bound of J over the points of each box ``c +- h`` (P, n) whose cost is at
    most ``cap`` (+inf where there is none), by interval arithmetic along the recursion
    with the states cut to what ``J <= cap`` allows.

    For K with J(K) <= cap every stage cost is at most ``cap`` minus the others, so with
    ``L_t`` the sum of lower bounds of the stages before t, ``x_t'Wx_t <= cap - L_t``:
    ``|x_t,i| <= sqrt((cap - L_t) (W^-1)_ii)`` and ``|u_t| <= sqrt((cap - L_t) / R)``.
    The state intervals are intersected with these caps at every step (an empty
    intersection, or ``L > cap``, leaves no such point in the box). A stage's lower bound is
    ``lambda_min(W) min |x|^2`` over its interval (and ``R min u^2``). Intervals are widened
    by ``PAD`` of their magnitude at every step (rounding)."""
    p = c.shape[0]
    kl, kh = (c - h).T, (c + h).T
    xl = np.repeat(gp.x0[:, None], p, axis=1)
    xh = xl.copy()
    low = np.zeros(p)
    dead = np.zeros(p, bool)
    kb = gp.keep * gp.b
    a_pos, a_neg = np.maximum(gp.a, 0.0), np.minimum(gp.a, 0.0)
    for t in range(gp.horizon + 1):
        w = gp.pf if t == gp.horizon else gp.q
        lam, winv = _cap_weights(w)
        budget = np.maximum(cap - low, 0.0) * (1 + PAD)
        xcap = np.sqrt(budget[None, :] * winv[:, None])
        xl, xh = np.maximum(xl, -xcap), np.minimum(xh, xcap)
        dead |= np.any(xl > xh, axis=0)
        low = low + lam * np.sum(_sq_min(xl, xh), axis=0) * (1 - PAD)
        if t == gp.horizon:
            break
        prods = np.stack([kl * xl, kl * xh, kh * xl, kh * xh])
        ul, uh = prods.min(axis=0).sum(axis=0), prods.max(axis=0).sum(axis=0)
        mag = np.abs(prods).max(axis=0).sum(axis=0)
        ul, uh = ul - PAD * mag, uh + PAD * mag
        ucap = np.sqrt(np.maximum(cap - low, 0.0) * (1 + PAD) / gp.r) if gp.r > 0 else np.inf
        ul, uh = np.maximum(ul, -ucap), np.minimum(uh, ucap)
        dead |= ul > uh
        low = low + gp.r * _sq_min(ul, uh) * (1 - PAD)
        nl = a_pos @ xl + a_neg @ xh + np.minimum(kb[:, None] * ul, kb[:, None] * uh)
        nh = a_pos @ xh + a_neg @ xl + np.maximum(kb[:, None] * ul, kb[:, None] * uh)
        mag = np.abs(gp.a) @ np.maximum(np.abs(xl), np.abs(xh)) + \
            np.abs(kb)[:, None] * np.maximum(np.abs(ul), np.abs(uh))
        xl, xh = nl - PAD * mag, nh + PAD * mag
    return np.where(dead | (low > cap), np.inf, low)


def _cap_weights(w: np.ndarray):
    """(lambda_min(W) (rounded down), diag(W^-1) (rounded up; inf where W is singular))."""
    ev = np.linalg.eigvalsh(0.5 * (w + w.T))
    lam = max(float(ev[0]) * (1 - 1e-9), 0.0)
    if ev[0] <= 1e-12 * max(float(ev[-1]), 1e-300):
        return lam, np.full(w.shape[0], np.inf)
    return lam, np.diag(np.linalg.inv(w)) * (1 + 1e-9)


# ---------------------------------------------------------------- Theorem 4 (P1c)


def rate_and_gradient(gp: GainProblem, k: np.ndarray):
    """Theorem 4's bound ``rate(K)`` (P, ), a subgradient (P, n) and the sum of the absolute
    values of the rate's terms (P, ) (the scale of its rounding), at gains ``k`` (P, n)."""
    s = np.sum(k * k, axis=1)
    u0 = k @ gp.x0
    lin_e0 = gp.e0 * s
    quad_al = gp.alpha * s + gp.beta * gp.gram_b * s * s
    if gp.derived:
        psi = np.maximum(lin_e0, quad_al)
        dpsi = np.where(lin_e0 >= quad_al, gp.e0, gp.alpha + 2 * gp.beta * gp.gram_b * s)
    else:
        psi, dpsi = quad_al, gp.alpha + 2 * gp.beta * gp.gram_b * s
    inner = 2 * gp.g * u0 + gp.gram * u0 * u0 + gp.gram_m * psi
    rate = (gp.v_ax + gp.keep * inner) / gp.v_x
    grad = (gp.keep / gp.v_x) * ((2 * gp.g + 2 * gp.gram * u0)[:, None] * gp.x0[None, :]
                                 + (2 * gp.gram_m * dpsi)[:, None] * k)
    scale = (abs(gp.v_ax) + gp.keep * (2 * abs(gp.g * u0) + gp.gram * u0 * u0
                                       + gp.gram_m * psi)) / gp.v_x
    return rate, grad, scale


def _lp_min(g: np.ndarray, a: np.ndarray, b: np.ndarray, h: np.ndarray):
    """``min {g'd : a'd <= b, |d_j| <= h_j}`` for rows (P, n): the value (P, ) by the
    exact one-dimensional dual (module docstring); +inf where the half-space misses the
    box. Also the sum of the absolute values of the dual's terms (its rounding scale)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = np.where(a != 0, -g / a, 0.0)
    lam = np.concatenate([np.zeros((g.shape[0], 1)), np.maximum(lam, 0.0)], axis=1)
    terms = np.abs(g[:, None, :] + lam[:, :, None] * a[:, None, :]) * h[:, None, :]
    val = -lam * b[:, None] - terms.sum(axis=2)
    best = np.argmax(val, axis=1)
    rows = np.arange(g.shape[0])
    value = val[rows, best]
    lb = lam[rows, best]
    scale = lb * np.abs(b) + np.sum((np.abs(g) + lb[:, None] * np.abs(a)) * h, axis=1)
    empty = b < -np.sum(np.abs(a) * h, axis=1)
    return np.where(empty, np.inf, value), scale


@dataclass
class BoxBounds:
    """Bounds of a batch of boxes: ``lower`` (P, ) a lower bound of J over the box's
    points that meet P1c (+inf: none does), ``centre_cost`` J at the centre, ``centre_ok``
    whether the centre meets P1c (by its computed rate), ``remainder`` R and ``share``
    (P, n) each side's part of the first- and second-order terms, ``h_j (|dJ/dK_j| +
    1/2 sum_k max|H_jk| h_k)`` (the side to split is the largest)."""

    lower: np.ndarray
    centre_cost: np.ndarray
    centre_ok: np.ndarray
    remainder: np.ndarray
    share: np.ndarray


def box_bounds(gp: GainProblem, c: np.ndarray, h: np.ndarray) -> BoxBounds:
    """The valid lower bound of J on each box ``c +- h`` (P, n) (module docstring)."""
    p, n = c.shape
    both = cost_taylor(gp, np.concatenate([c, c]), np.concatenate([np.zeros_like(h), h]))
    jm, jr = both.jm[:p], both.jr[:p]            # J(c) and its rounding
    gm, gr = both.gm[:, :p].T, both.gr[:, :p].T  # grad J(c) and its rounding (P, n)
    hm = np.moveaxis(both.hm[:, :, p:], -1, 0)   # the Hessian over the box (P, n, n)
    hr = np.moveaxis(both.hr[:, :, p:], -1, 0)
    hmax = np.abs(hm) + hr
    off = hmax * h[:, :, None] * h[:, None, :]
    diag = np.einsum("pjj->pj", off)
    hlo = np.einsum("pjj->pj", hm - hr)
    # R1: every entry by its largest magnitude (a positive diagonal dropped)
    rem1 = 0.5 * (off.sum(axis=(1, 2)) - diag.sum(axis=1)) \
        - 0.5 * np.sum(np.minimum(hlo, 0.0) * h * h, axis=1)
    # R2: the centre's Hessian kept whole (module docstring)
    dhd = hm * h[:, :, None] * h[:, None, :]
    neg = np.minimum(np.linalg.eigvalsh(dhd)[:, 0], 0.0) - PAD * np.abs(dhd).sum(axis=(1, 2))
    rem2 = 0.5 * np.sum(hr * h[:, :, None] * h[:, None, :], axis=(1, 2)) - 0.5 * n * neg
    rem = np.minimum(rem1, rem2)
    rate, a, rscale = rate_and_gradient(gp, c)
    # rounding: the half-space is widened so that it contains the exact one
    ascale = PAD * (np.abs(a) + np.abs(a).max(axis=1, keepdims=True))
    b = gp.rho - rate + PAD * (rscale + abs(gp.rho)) + np.sum(ascale * h, axis=1)
    lp, lscale = _lp_min(gm, a, b, h)
    lower = jm - jr - rem + lp - np.sum(gr * h, axis=1) - PAD * (lscale + np.abs(jm))
    # the zeroth- and first-order forms over the same box (J's interval; J(c) plus the
    # interval gradient's worst case), each valid on its own: the larger counts
    j_int = both.jm[p:] - both.jr[p:]
    gmax = (np.abs(both.gm[:, p:]) + both.gr[:, p:]).T
    first = jm - jr - np.sum(gmax * h, axis=1) * (1 + PAD)
    lower = np.maximum(lower, np.maximum(np.maximum(j_int, first), 0.0))
    lower = np.where(np.isfinite(lp), lower, np.inf)
    ok = rate <= gp.rho
    # where to split: each side's part of the first- and second-order terms
    split = h * (np.abs(gm) + 0.5 * np.sum(hmax * h[:, None, :], axis=2))
    return BoxBounds(lower, jm, ok, rem, split)


# ---------------------------------------------------------------- point values, local solve


def cost_and_gradient(gp: GainProblem, k: np.ndarray):
    """J and grad J at gains ``k`` (P, n) in plain floating point (the local solve's
    objective; the bounds use :func:`cost_taylor`)."""
    p, n = k.shape
    x = np.broadcast_to(gp.x0, (p, n)).copy()
    dx = np.zeros((p, n, n))
    j = np.zeros(p)
    g = np.zeros((p, n))
    kb = gp.keep * gp.b
    for t in range(gp.horizon + 1):
        w = gp.pf if t == gp.horizon else gp.q
        wx = x @ w
        j += np.sum(wx * x, axis=1)
        g += 2 * np.einsum("pi,pij->pj", wx, dx)
        if t == gp.horizon:
            break
        u = np.sum(k * x, axis=1)
        du = x + np.einsum("pi,pij->pj", k, dx)
        j += gp.r * u * u
        g += 2 * gp.r * u[:, None] * du
        x, dx = x @ gp.a.T + kb[None, :] * u[:, None], \
            np.einsum("il,plj->pij", gp.a, dx) + kb[None, :, None] * du[:, None, :]
    return j, g


def local_solve(gp: GainProblem, k0: np.ndarray, rho_in: float, max_iter: int = 60):
    """A local minimiser of J subject to ``rate <= rho_in`` within the cube (SLSQP from the
    gain ``k0`` (n,), which meets it), pulled back along the segment to ``k0`` by bisection
    if SLSQP's point misses it; returns (gain, J) or None."""
    import scipy.optimize

    j0 = float(cost_and_gradient(gp, k0[None])[0][0])
    if not j0 > 0:
        return None
    room = max(rho_in - float(rate_and_gradient(gp, k0[None])[0][0]), 1e-300)

    def fun(k):
        j, g = cost_and_gradient(gp, k[None])
        return float(j[0]) / j0, g[0] / j0

    def con(k):
        return (rho_in - float(rate_and_gradient(gp, k[None])[0][0])) / room

    def con_jac(k):
        return -rate_and_gradient(gp, k[None])[1][0] / room

    try:
        res = scipy.optimize.minimize(fun, k0, jac=True, method="SLSQP",
                                      bounds=[(-gp.box, gp.box)] * gp.n,
                                      constraints=[{"type": "ineq", "fun": con,
                                                    "jac": con_jac}],
                                      options={"maxiter": max_iter, "ftol": 1e-14})
    except (ValueError, FloatingPointError):
        return None
    k = np.clip(np.asarray(res.x, float), -gp.box, gp.box)
    if not np.all(np.isfinite(k)):
        return None
    if rate_and_gradient(gp, k[None])[0][0] > rho_in:
        fr = np.linspace(0.0, 1.0, 65)[::-1]  # the largest feasible fraction towards k
        pts = k0[None] + fr[:, None] * (k - k0)[None]
        ok = rate_and_gradient(gp, pts)[0] <= rho_in
        k = pts[int(np.argmax(ok))]
    return k, float(cost_and_gradient(gp, k[None])[0][0])


# ---------------------------------------------------------------- branch and bound

OPTIMAL = "optimal"
INFEASIBLE = "infeasible"
NODE_LIMIT = "node_limit"
TIME_LIMIT = "time_limit"


@dataclass(frozen=True)
class BnBResult:
    """:func:`branch_and_bound`'s bracket of V(eps) (``kind = "bound"``).

    ``lower <= V(eps)`` (inf: no gain of the cube meets P1c); ``upper`` the cost of
    ``gain``, the best point found whose computed rate meets P1c (not yet verified at a
    split: :func:`certify_bnb` does that); ``status`` :data:`OPTIMAL` (``(upper -
    lower) / upper <= gap``), :data:`INFEASIBLE`, :data:`NODE_LIMIT` or
    :data:`TIME_LIMIT` (the bracket so far, valid); ``boxes`` evaluated, ``open`` left,
    ``cpu_seconds`` of the calling thread."""

    status: str
    lower: float
    upper: float
    gain: np.ndarray | None
    boxes: int
    open: int
    cpu_seconds: float
    local_solves: int
    kind: str = "bound"

    @property
    def gap(self) -> float:
        if not np.isfinite(self.upper) or not self.upper > 0 or not np.isfinite(self.lower):
            return np.inf
        return (self.upper - self.lower) / self.upper


def branch_and_bound(gp: GainProblem, *, gap: float = 1e-3, max_boxes: int = 2_000_000,
                     time_limit_s: float = 10.0, starts=(), batch: int = 2048,
                     start_split: int = 4, rho_margin: float = 1e-9,
                     discard=None, deadline: float | None = None) -> BnBResult:
    """Bracket ``V(eps) = min {J(K) : rate(K) <= rho, K in the cube}`` (module docstring).

    Parameters
    ----------
    gp : the :class:`GainProblem`.
    gap : stop when ``(upper - lower) / upper <= gap``.
    max_boxes, time_limit_s : limits on the boxes evaluated and on the CPU time of the
        calling thread [s] (``time.thread_time``: a loaded machine does not shorten it).
    deadline : optional wall-clock limit, a ``time.perf_counter()`` value: the search also
        stops there (status ``time_limit``), so that a caller's budget in seconds of wall
        time holds on a loaded machine too.
    starts : gains (n,) known to be good (e.g. a DE design moved to this loss): each that
        meets P1c seeds the incumbent.
    batch : boxes split per round (each round evaluates twice as many).
    start_split : the cube is first cut into ``start_split ** n`` boxes.
    rho_margin : the local solve aims at ``rate <= rho - rho_margin (rho - floor)`` so that
        its point stays feasible after the move to the verified split.
    discard : optional, for ``stability = "both"``: a
        :class:`~csc_analysis.bounds.ms_discard.MeanSquareDiscard` at this loss. A box it
        proves to hold no gain with exact rate <= rho is discarded (the bound above then
        holds over the gains meeting both conditions), an undecided one is split along its
        widest side, a centre counts as an incumbent only if its rate is <= rho, and the
        local solve (which knows P1c only) is not used.
    """
    t0 = time.thread_time()
    n = gp.n
    best_k, best = None, np.inf
    rate_floor_c = float(gp.data.va - gp.keep * gp.data.g @ np.linalg.pinv(
        gp.data.gram + max(gp.e0 if gp.derived else gp.alpha, gp.alpha) * gp.data.gram_m)
        @ gp.data.g)
    rho_in = gp.rho - rho_margin * max(gp.rho - rate_floor_c, 0.0)
    starts = [np.clip(np.asarray(s, float).reshape(n), -gp.box, gp.box) for s in starts]
    if starts:
        st = np.array(starts)
        ok = rate_and_gradient(gp, st)[0] <= gp.rho
        if discard is not None:
            ok &= _ms_rates(gp, st) <= gp.rho
        if ok.any():
            jv = np.where(ok, cost_and_gradient(gp, st)[0], np.inf)
            i = int(np.argmin(jv))
            best, best_k = float(jv[i]), st[i].copy()
    edges = np.linspace(-gp.box, gp.box, start_split + 1)
    mids = 0.5 * (edges[1:] + edges[:-1])
    c = np.stack(np.meshgrid(*[mids] * n, indexing="ij"), axis=-1).reshape(-1, n)
    h = np.full_like(c, 0.5 * (edges[1] - edges[0]))
    parent = np.full(c.shape[0], -np.inf)
    open_c = np.empty((0, n))
    open_h = np.empty((0, n))
    open_lb = np.empty(0)
    open_share = np.empty((0, n))
    closed = np.inf
    boxes, solves = 0, 0
    last_solved = np.inf
    status = OPTIMAL
    tgt = float(gap)
    while True:
        boxes += c.shape[0]
        if np.isfinite(best):  # the cheap capped bound first: most boxes end here
            capb = capped_cost_bound(gp, c, h, best)
            live = capb < best
            c, h, parent, capb = c[live], h[live], parent[live], capb[live]
        else:
            capb = np.full(c.shape[0], -np.inf)
        bb = box_bounds(gp, c, h)
        lb = np.maximum(np.maximum(bb.lower, parent), capb)
        if discard is not None:
            drop, undecided = discard(c, np.sqrt(np.sum(h * h, axis=1)), lb, best)
            lb = np.where(drop, np.inf, lb)
            bb = replace(bb, centre_ok=bb.centre_ok & ~drop & ~undecided,
                         share=np.where(undecided[:, None], h, bb.share))
        ok = bb.centre_ok & np.isfinite(bb.centre_cost)
        if ok.any():
            i = int(np.argmin(np.where(ok, bb.centre_cost, np.inf)))
            if bb.centre_cost[i] < best:
                best, best_k = float(bb.centre_cost[i]), c[i].copy()
        if (discard is None and best_k is not None and best < last_solved * (1 - 1e-6)
                and solves < 8):
            loc = local_solve(gp, best_k, rho_in)
            solves += 1
            last_solved = best
            if loc is not None and loc[1] < best:
                best, best_k = loc[1], loc[0]
                last_solved = best
        keep = np.isfinite(lb) & (lb < best)
        close = keep & (lb >= best * (1 - tgt))
        if close.any():
            closed = min(closed, float(lb[close].min()))
        keep &= ~close
        open_c = np.concatenate([open_c, c[keep]])
        open_h = np.concatenate([open_h, h[keep]])
        open_lb = np.concatenate([open_lb, lb[keep]])
        open_share = np.concatenate([open_share, bb.share[keep]])
        # boxes left open whose bound the new incumbent now exceeds are dropped
        alive = open_lb < best * (1 - tgt)
        if not alive.all():
            closed = min(closed, float(np.min(open_lb[~alive], initial=np.inf)))
            open_c, open_h, open_lb, open_share = (open_c[alive], open_h[alive],
                                                   open_lb[alive], open_share[alive])
        lower = min(closed, best, float(open_lb.min(initial=np.inf)))
        if open_lb.size == 0:
            break
        if boxes >= max_boxes:
            status = NODE_LIMIT
            break
        if time.thread_time() - t0 > time_limit_s or (
                deadline is not None and time.perf_counter() > deadline):
            status = TIME_LIMIT
            break
        take = min(batch, open_lb.size)
        sel = np.argpartition(open_lb, take - 1)[:take] if take < open_lb.size else \
            np.arange(open_lb.size)
        rest = np.ones(open_lb.size, bool)
        rest[sel] = False
        pc, ph, plb, psh = open_c[sel], open_h[sel], open_lb[sel], open_share[sel]
        open_c, open_h, open_lb, open_share = (open_c[rest], open_h[rest], open_lb[rest],
                                               open_share[rest])
        score = np.where(psh.max(axis=1, keepdims=True) > 0, psh, ph)
        j = np.argmax(score, axis=1)
        rows = np.arange(take)
        off = np.zeros_like(ph)
        off[rows, j] = 0.5 * ph[rows, j]
        h2 = ph.copy()
        h2[rows, j] *= 0.5
        c = np.concatenate([pc - off, pc + off])
        h = np.concatenate([h2, h2])
        parent = np.concatenate([plb, plb])
    if not np.isfinite(best) and open_lb.size == 0 and not np.isfinite(closed):
        return BnBResult(INFEASIBLE, np.inf, np.inf, None, boxes, 0,
                         time.thread_time() - t0, solves)
    lower = min(closed, best, float(open_lb.min(initial=np.inf)))
    if status == OPTIMAL and not np.isfinite(best):
        status = NODE_LIMIT  # cannot happen: boxes close only below a finite incumbent
    lower = lower * (1 - LOWER_MARGIN) if np.isfinite(lower) else lower
    return BnBResult(status, float(lower), float(best), best_k, boxes, int(open_lb.size),
                     time.thread_time() - t0, solves)


# ---------------------------------------------------------------- the certificate


def _ms_rates(gp: GainProblem, k: np.ndarray) -> np.ndarray:
    """Exact mean-square rates at the gains k (P, n) at this problem's loss."""
    from ..model.stability import mean_square_rates

    return mean_square_rates(gp.a, gp.b[:, None], k[:, None, :], 1.0 - gp.keep)


def applicable(problem: P1Problem) -> str:
    """"" if :func:`certify_bnb` covers ``problem``, else the reason it does not."""
    if problem.stability not in ("theorem4", "both"):
        return (f"the branch and bound covers the stability conditions 'theorem4' and "
                f"'both' (P1c is its bound's half-space), got {problem.stability!r}")
    if problem.n_inputs != 1:
        return (f"the branch and bound covers one input (m = 1: Theorem 4's bound is then "
                f"convex in K), got m = {problem.n_inputs}")
    return ""


def certify_bnb(problem: P1Problem, *, gap: float = 1e-4, time_limit_s: float = 60.0,
                warm_start=None, instance: int = 0, cross_check: bool = True,
                loss=None, max_boxes: int = 5_000_000):
    """:func:`~.global_opt.certify_p1` with this module's branch and bound in place of SCIP
    (``solver="bnb"``): the same reduction to the least loss, the same analytic
    infeasibility test, the same verification of every design at the verified split
    (:func:`~.global_opt.verify_design`); the lower end is :func:`branch_and_bound`'s on
    V(eps_lower). ``time_limit_s`` bounds the whole certificate's wall time, as SCIP's
    limit does in :func:`~.global_opt.certify_p1` (the branch and bound stops at ``t0 +
    time_limit_s``), and the branch and bound's CPU time (of the calling thread). Returns a
    :class:`~.global_opt.CertifyResult` (``solver`` names this module, ``nodes`` the boxes
    evaluated).

    Raises
    ------
    InvalidArgumentError
        For a problem it does not cover (:func:`applicable`: stability other than
        ``theorem4``, more than one input), and as :func:`~.global_opt.certify_p1`.
    """
    from ..errors import InvalidArgumentError
    from . import global_opt as go
    from .loss_reduction import REACHABLE, UNREACHABLE, reachable_loss, transfer_gain

    gap, time_limit_s = go._check_args(gap, time_limit_s)
    if not isinstance(problem, P1Problem):
        raise InvalidArgumentError(f"problem must be a P1Problem, got {type(problem).__name__}")
    why = applicable(problem)
    if why:
        raise InvalidArgumentError(f"solver 'bnb': {why}; use solver 'scip'")
    prob = problem.instance(instance) if problem.n_instances > 1 else problem
    t0 = time.perf_counter()
    tol = {"gap": gap, "solver_gap": gap / 2, "lower_margin": LOWER_MARGIN,
           "interval_pad": PAD, "loss_rounding_margin": 1e-12}
    warm = getattr(warm_start, "gain", warm_start)
    warm_eps = getattr(warm_start, "packet_loss", None)
    loss = (reachable_loss(prob, deadline=t0 + 0.5 * time_limit_s) if loss is None
            else loss)
    if loss.status == UNREACHABLE:
        return go._result(go.INFEASIBLE, prob, t0, tol, loss, lower=np.inf,
                          solver=SOLVER_NAME, solver_status="not run",
                          reason=f"no feasible bandwidth split: {loss.reason}")
    if loss.status != REACHABLE:
        return go._result(go.ERROR, prob, t0, tol, loss, solver=SOLVER_NAME,
                          solver_status="not run", reason=f"bandwidth part: {loss.reason}")
    checks: dict[str, object] = {}
    why_not = go._infeasible_by_floor(prob, loss, checks)
    if why_not:
        return go._result(go.INFEASIBLE, prob, t0, tol, loss, lower=np.inf,
                          solver=SOLVER_NAME, solver_status="not run", checks=checks,
                          reason=why_not)
    anchors: list = []

    def verified(gain):
        """The design ``gain`` (at eps_min) verified at the split, repaired if needed."""
        got = go.verify_design(prob, gain, loss.w_u, loss.w_d, ())
        if got is None:
            if not anchors:
                anchors.extend(go._anchors(prob, loss.eps_min, None, loss.w_u, loss.w_d))
            got = go.verify_design(prob, gain, loss.w_u, loss.w_d, anchors)
        return got

    best = None
    starts = []
    if warm is not None:
        w_eps = go._warm_loss(warm_eps, loss)
        best = verified(transfer_gain(warm, w_eps, loss.eps_min))
        starts.append(transfer_gain(warm, w_eps, loss.eps_lower).ravel())
    gp = gain_problem(prob, loss.eps_lower)
    discard = None
    if prob.stability == "both":  # V(eps) is non-decreasing in eps for every condition
        from .ms_discard import MeanSquareDiscard  # (derivations/mean_square_design.py)

        discard = MeanSquareDiscard(prob.a_tilde, prob.b_tilde, loss.eps_lower, gp.rho)
    res = branch_and_bound(gp, gap=gap / 2, time_limit_s=time_limit_s, starts=starts,
                           max_boxes=max_boxes, discard=discard, deadline=t0 + time_limit_s)
    checks["bnb"] = {"status": res.status, "lower": res.lower, "upper": res.upper,
                     "boxes": res.boxes, "open": res.open, "cpu_seconds": res.cpu_seconds,
                     "local_solves": res.local_solves, "search_cube": gp.box}
    if res.status == INFEASIBLE:
        if best is not None:
            return go._result(go.ERROR, prob, t0, tol, loss, solver=SOLVER_NAME,
                              solver_status=res.status, nodes=res.boxes, design=best,
                              checks=checks, reason="the branch and bound found no feasible "
                              "gain, but a design passed the verification")
        return go._result(go.INFEASIBLE, prob, t0, tol, loss, lower=np.inf,
                          solver=SOLVER_NAME, solver_status=res.status, nodes=res.boxes,
                          checks=checks, reason="no box of the gain cube holds a gain "
                          "meeting P1c at the least loss's lower end (Theorem 4's bound is "
                          "convex in K: its tangent planes cut every box away)")
    if res.gain is not None:
        cand = verified(transfer_gain(res.gain, loss.eps_lower, loss.eps_min))
        if cand is not None and (best is None or cand[1] < best[1]):
            best = cand
    lower = res.lower
    upper = best[1] if best is not None else np.inf
    if np.isfinite(upper) and lower > upper * (1 + 1e-9):
        return go._result(go.ERROR, prob, t0, tol, loss, lower=lower, upper=upper,
                          solver=SOLVER_NAME, solver_status=res.status, nodes=res.boxes,
                          design=best, checks=checks, reason="the lower bound exceeds a "
                          "verified design's cost")
    lower = min(lower, upper)
    if cross_check and time.perf_counter() < t0 + time_limit_s:  # as certify_p1's rule
        checks.update(go._convex_check(prob, lower))
    elif cross_check:
        checks["convex_check"] = "skipped: the time limit was spent"
    rel = go._bracket_gap(best, lower)
    if best is not None and rel <= gap:
        status, why = go.OPTIMAL, ""
    elif res.status in (TIME_LIMIT, NODE_LIMIT):
        status, why = go.TIME_LIMIT, (f"{'time' if res.status == TIME_LIMIT else 'box'} "
                                      f"limit reached ({res.boxes} boxes, "
                                      f"{res.cpu_seconds:.3g} CPU s)")
    elif best is None:
        status, why = go.ERROR, "the branch and bound's incumbent failed the verification"
    else:
        status, why = go.ERROR, (f"the verified bracket has gap {rel:.3g} > {gap:g} after the "
                                 f"branch and bound met its own")
    return go._result(status, prob, t0, tol, loss, lower=lower, upper=upper,
                      solver=SOLVER_NAME, solver_status=res.status, nodes=res.boxes,
                      design=best, checks=checks, reason=why)
