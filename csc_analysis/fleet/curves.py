"""V_i(W): the least cost of loop i over its uplink/downlink split of a total bandwidth W.

For the loss-aware design the cost depends on the split only through the loss:
``V_i(W) = c_i(eps_i*(W))`` with ``c_i(eps) = x0_i' P*(eps) x0_i`` non-decreasing in eps
(:mod:`.costs`, fact 1) and ``eps_i*(W)`` the least packet loss (Theorem 2,
``epsilon_cResult``) over the splits ``W_u + W_d <= W`` that meet P1b (Theorem 3,
``arrivalRateLimit``) and Theorem 1's domain -- the split of
:func:`csc_analysis.bounds.bandwidth.optimal_split`, whose budget is active at the optimum.

**Monotone (derived).** A split feasible at W is feasible at every W' > W (the budget is an
inequality), so eps* and hence V are non-increasing in W.

**Capacity variant.** ``exact`` (the default, :data:`DEFAULT_VARIANT`): Theorem 1's
effective capacity without the approximation ``E_a(x) ~ E_a(0)``, ``mu = theta C =
-ln(x e^x E_a(x))`` with ``a = theta W / ln 2``, ``x = 1/(SNR beta)``
(:func:`csc_analysis.model.special.log_rayleigh_attenuation`), defined for every W > 0.
A fleet's far loops sit at SNRs (-9 dB in the report's cell) where the closed form's
``-1/(SNR beta)`` term -- an artefact of that approximation -- makes C several times too
small (68 against 465 bit/s at -9/-6 dB, 3 MHz each). ``derived``: the closed form
``mu = ln(SNR beta (a - 1)) - 1/(SNR beta)`` (domain a > 1), as the paper sizes a loop.
Both are increasing in W and concave (exact: ``ln E[exp(-a ln(1 + SNR gamma^2))]`` is a
cumulant generating function in a, hence convex), which is all the bracket below uses;
and ``mu_exact >= mu_derived`` (``E_a(x) <= E_a(0)``), so the derived least need is an
upper end for the exact one (:func:`min_total_bandwidth`).

**Convexity (derived where it holds, checked on the curve).** mu_i(W_i) is concave and
increasing; eps_c is decreasing in each mu but jointly convex in (mu_u, mu_d) only at
moderate loss (not at high loss, see :mod:`csc_analysis.bounds.bandwidth`), and c is convex
only empirically. So convexity of V is not guaranteed: :func:`convexity_report` checks it
on each curve, and :mod:`.allocate` stays correct without it.

**The split, certified (vectorised over (loop, W) pairs).** On the budget line W_u ranges
over (0, W). On an interval ``[x_a, x_b]`` of W_u, ``mu_u <= mu_u(x_b)`` and ``mu_d <=
mu_d(W - x_a)``, and eps_c decreases in both, so ``eps_c(mu_u(x_b), mu_d(W - x_a))`` (the
box corner) is a lower bound of the loss on the whole interval; intervals on which P1b or
the domain fails at those optimistic ends are infeasible throughout and are dropped. The
corner is loose to first order in the width; the **second-order bound**
(:func:`_interval_lb2`, issue 21) raises it from the concavity of both rates (chords just
outside the interval bound their tangents) and bounds on eps_c's two slopes over the
interval's box of rates (:func:`_slope_range`), so that 8 coarse intervals and 6 levels of
4 bracket the least loss to ~1e-6 relative where the corner needed 184 evaluations for
5e-5. A best-first branch-and-bound (split the interval of least lower bound into
``branch`` parts, ``levels`` times, all pairs at once; the bounds compiled in
:mod:`.fastbound`) gives ``eps_lo <= eps* <= eps_hi``, ``eps_hi`` the exact loss of a
feasible split (``w_u``), for the capacity variant of the :class:`LinkArrays`; the split
that gives each link its floor share plus half the excess is evaluated too (just above the
floor the feasible splits are too few for the grid to meet).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.links import LN2
from ..model.queues import _packet_loss_derived, _phi1, _phi2
from ..validation import check_choice
from .costs import CostTable
from .fastbound import interval_bounds
from .fastcap import log_attenuation
from .scenario import Fleet

#: the capacity variants a fleet can be sized with (module docstring)
FLEET_VARIANTS = ("exact", "derived")
DEFAULT_VARIANT = "exact"
#: the closed form's relative capacity error above which a loop is flagged
CAPACITY_WARN = 1e-3


@dataclass(frozen=True, eq=False)
class LinkArrays:
    """Per-loop link parameters, as the kernels use them (all arrays (N,))."""

    theta_u: np.ndarray
    theta_d: np.ndarray
    sb_u: np.ndarray          # SNR * beta, linear
    sb_d: np.ndarray
    lambda_u: np.ndarray      # [bit/s]
    c_d: np.ndarray
    d_max_s: np.ndarray
    variant: str = DEFAULT_VARIANT   # capacity of Theorem 1: "exact" or "derived"

    @classmethod
    def from_fleet(cls, fleet: Fleet, variant: str = DEFAULT_VARIANT) -> LinkArrays:
        check_choice("variant", variant, FLEET_VARIANTS)
        return cls(fleet.theta_u, fleet.theta_d, 10 ** (fleet.snr_u_db / 10) * fleet.beta_u,
                   10 ** (fleet.snr_d_db / 10) * fleet.beta_d, fleet.lambda_u, fleet.c_d,
                   fleet.d_max_s, variant)

    def take(self, idx) -> LinkArrays:
        return LinkArrays(*(getattr(self, f)[idx] for f in self.__dataclass_fields__
                            if f != "variant"), self.variant)


def _mu_derived(w, theta, sb):
    """Derived Theorem 1 service rate mu = theta C [1/s]; -inf outside theta W/ln2 > 1."""
    a = theta * w / LN2
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.log(sb * (a - 1.0)) - 1.0 / sb
    return np.where(a > 1.0, out, -np.inf)


def _mu_exact(w, theta, sb, need=None):
    """Exact Theorem 1 service rate ``mu = theta C = -L(theta W/ln 2, 1/(SNR beta))`` [1/s]
    (:mod:`csc_analysis.model.special`, its large-order branch compiled in :mod:`.fastcap`);
    0 at W <= 0 (no bandwidth, no service).

    With ``need`` (broadcastable, [1/s]): where the upper bound ``U = min(a ln(1 + SNR
    beta), ln(1 + a SNR beta)) >= mu`` (Jensen, and ``(1+u)^-a >= e^{-a u}``) is below
    ``need``, U itself is returned (the point is infeasible whatever mu is, and U is a valid
    optimistic value for the interval bounds), sparing the special function there."""
    a = np.asarray(theta * w / LN2, float)
    sb = np.broadcast_to(sb, a.shape)
    todo = a > 0
    out = np.zeros(a.shape)
    if need is not None:
        with np.errstate(over="ignore", invalid="ignore"):
            up = np.minimum(a * np.log1p(sb), np.log1p(a * sb))
        skip = todo & (up < np.broadcast_to(need, a.shape))
        out[skip] = up[skip]
        todo &= ~skip
    if todo.any():
        # point by point (:mod:`.fastcap`): a loop's value does not depend on the other
        # loops of its chunk (results identical bit for bit whatever the chunking)
        out[todo] = -log_attenuation(a[todo], 1.0 / sb[todo])
    return out


def _mu(w, theta, sb, variant: str = DEFAULT_VARIANT, need=None):
    """Service rate mu = theta C [1/s] of the capacity ``variant`` (module docstring); with
    ``need``, values below it may be replaced by an upper bound that is also below it."""
    return _mu_exact(w, theta, sb, need) if variant == "exact" else _mu_derived(w, theta, sb)


def capacity_error(la: LinkArrays, w_u, w_d) -> np.ndarray:
    """Per loop: the derived closed form's relative error against the exact capacity,
    ``max over the two links of |C_derived - C_exact| / C_exact`` at the split (w_u, w_d)
    [Hz]; +inf where the closed form is undefined (theta W / ln 2 <= 1), NaN where the
    loop has no split (NaN bandwidths)."""
    w_u = np.asarray(w_u, float)
    w_d = np.asarray(w_d, float)
    ok = np.isfinite(w_u) & np.isfinite(w_d) & (w_u > 0) & (w_d > 0)
    out = np.full(w_u.shape, np.nan)
    if not ok.any():
        return out
    errs = []
    for w, th, sb in ((w_u[ok], la.theta_u[ok], la.sb_u[ok]),
                      (w_d[ok], la.theta_d[ok], la.sb_d[ok])):
        ex = _mu_exact(w, th, sb)
        de = _mu_derived(w, th, sb)
        with np.errstate(invalid="ignore"):
            errs.append(np.where(np.isfinite(de), np.abs(de - ex) / ex, np.inf))
    out[ok] = np.maximum(errs[0], errs[1])
    return out


def _down_limit(mu_u, mu_d, th_u, th_d, c_d):
    """Downlink branch of Theorem 3 (derived) from the service rates [bit/s]."""
    with np.errstate(invalid="ignore"):
        return np.where(th_d <= th_u, mu_d / (th_d * c_d),
                        (mu_d / c_d - (th_d - th_u) * mu_u / th_u) / th_u)


def _points(la: LinkArrays, w, x):
    """Exact loss at the splits (W_u = x, W_d = w - x); +inf where infeasible."""
    th_u, th_d = la.theta_u[:, None], la.theta_d[:, None]
    lam = la.lambda_u[:, None]
    # below these needs a point is infeasible (:func:`min_total_bandwidth`)
    mu_u = _mu(x, th_u, la.sb_u[:, None], la.variant, need=th_u * lam)
    mu_d = _mu(w[:, None] - x, th_d, la.sb_d[:, None], la.variant,
               need=la.c_d[:, None] * th_d * lam)
    ok = ((mu_u > 0) & (mu_d > 0) & (mu_u / th_u >= lam)
          & (_down_limit(mu_u, mu_d, th_u, th_d, la.c_d[:, None]) >= lam))
    with np.errstate(invalid="ignore", over="ignore"):
        e = _packet_loss_derived(np.where(ok, mu_u, 1.0), np.where(ok, mu_d, 1.0),
                                 la.d_max_s[:, None])
    return np.where(ok, e, np.inf), mu_u, mu_d


def split_loss(la: LinkArrays, w, w_u) -> np.ndarray:
    """Exact loss (Theorem 2) of the given splits ``(w_u, w - w_u)`` [Hz] with the capacity
    variant of ``la``; +inf where P1b or the domain fails, or the split is NaN."""
    w = np.asarray(w, float)
    x = np.asarray(w_u, float)
    ok = np.isfinite(x) & (x > 0) & (x < w)
    e, _, _ = _points(la, w, np.where(ok, x, 0.5 * w)[:, None])
    return np.where(ok, e[:, 0], np.inf)


def _interval_lb(la: LinkArrays, mu_u_a, mu_u_b, mu_d_a, mu_d_b):
    """Lower bound of the loss on intervals: mu_u_b = mu_u(x_b), mu_d_a = mu_d(W - x_a)."""
    th_u, th_d = la.theta_u[:, None], la.theta_d[:, None]
    lam = la.lambda_u[:, None]
    # mu_u(x_a) is the least mu_u on the interval (the down limit falls with it); a value
    # below the uplink's need may be an upper bound (:func:`_mu_exact`): use 0 there
    mu_u_min = np.where(mu_u_a >= th_u * lam, mu_u_a, 0.0)
    ok = ((mu_u_b > 0) & (mu_d_a > 0) & (mu_u_b / th_u >= lam)
          & (_down_limit(mu_u_min, mu_d_a, th_u, th_d, la.c_d[:, None]) >= lam))
    with np.errstate(invalid="ignore", over="ignore"):
        e = _packet_loss_derived(np.where(ok, mu_u_b, 1.0), np.where(ok, mu_d_a, 1.0),
                                 la.d_max_s[:, None])
    return np.where(ok, e, np.inf)


def _loss_slope(a, b):
    """``G(a, b) = -d eps_c / d a`` at the scaled rates ``a = mu_u D``, ``b = mu_d D`` (> 0).

    From ``eps_c = e^{-b} + int_0^1 b e^{-b t - a (1 - t)} dt`` (first passage of the
    downlink's delay, Theorem 2): ``G = int_0^1 b (1 - t) e^{-b t - a (1 - t)} dt``, i.e.
    ``b e^{-a} phi2(b - a)`` for b >= a and ``b e^{-b} (phi1 - phi2)(a - b)`` for b < a
    (``phi1(z) = (1 - e^{-z})/z``, ``phi2(z) = (e^{-z} - 1 + z)/z^2``), both without
    cancellation. By symmetry of eps_c, ``-d eps_c / d b = G(b, a)``."""
    c = b - a
    z = np.abs(c)
    p2 = _phi2(z)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        big = z >= 1.0
        zz = np.where(big, z, 1.0)
        psi = np.where(big, (-np.expm1(-zz) - zz * np.exp(-zz)) / (zz * zz), _phi1(z) - p2)
        return np.where(c >= 0, b * np.exp(-a) * p2, b * np.exp(-b) * psi)


def _slope_range(a0, a1, b0, b1):
    """``(G_min, G_max)`` of ``G(a, b) = -d eps_c/d a`` (:func:`_loss_slope`) over the box
    ``[a0, a1] x [b0, b1]`` (0 < a0 <= a1, 0 < b0 <= b1).

    In ``G = int_0^1 b (1-t) e^{-b t - a (1-t)} dt`` the integrand decreases in a, and its
    ratio to the integrand at b0 is ``(b/b0) e^{-(b-b0) t}``, which lies in
    ``[min(1, (b1/b0) e^{-(b1-b0)}), b1/b0]`` (``ln b - b`` is concave, so its least value
    on [b0, b1] is at an end). Hence ``G(a1, b0) min(1, (b1/b0) e^{-(b1-b0)}) <= G <=
    G(a0, b0) b1/b0`` on the box."""
    r = b1 / b0
    kappa = np.minimum(1.0, r * np.exp(-(b1 - b0)))
    return _loss_slope(a1, b0) * kappa, _loss_slope(a0, b0) * r


def _min_of_max(e_a, k1, e_b, k2, h):
    """``min_{0 <= s <= h} max(e_a + k1 s, e_b + k2 (h - s))``; a NaN line is left out
    (both NaN: -inf). The maximum of two lines is convex in s: its least value is at an end
    or where the lines cross."""
    u1 = np.isfinite(e_a) & np.isfinite(k1)
    u2 = np.isfinite(e_b) & np.isfinite(k2)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        ea, eb = np.where(u1, e_a, -np.inf), np.where(u2, e_b, -np.inf)
        kk1, kk2 = np.where(u1, k1, 0.0), np.where(u2, k2, 0.0)
        f0 = np.maximum(ea, eb + kk2 * h)
        fh = np.maximum(ea + kk1 * h, eb)
        den = kk1 + kk2
        s = np.where(den != 0, (eb + kk2 * h - ea) / np.where(den != 0, den, 1.0), -1.0)
        inside = u1 & u2 & (s > 0) & (s < h)
        fs = np.where(inside, ea + kk1 * np.where(inside, s, 0.0), np.inf)
        out = np.minimum(np.minimum(f0, fh), fs)
    return np.where(u1 | u2, out, -np.inf)


#: relative margin taken off the second-order bound (the capacities' and eps_c's rounding
#: and truncation errors are ~1e-15 relative; this covers them with room)
SECOND_ORDER_MARGIN = 1e-12


def _interval_lb2(la: LinkArrays, xa, xb, mua, mub, mda, mdb, s_ua, s_da, s_ub, s_db):
    """Second-order lower bound of the least loss over the feasible splits of intervals
    ``[x_a, x_b]`` of W_u (rows: loops, columns: intervals; NaN where it does not apply).

    Write ``A(x) = D mu_u(x)``, ``B(x) = D mu_d(W - x)`` (D = D_c,max): A is concave and
    increasing, B concave and decreasing in x (:mod:`module docstring <.curves>`). Inputs:
    the rates at the ends (``mua = mu_u(x_a)``, ``mub = mu_u(x_b)``, ``mda = mu_d(W - x_a)``,
    ``mdb = mu_d(W - x_b)``) and the slopes of chords just outside the interval, ``s_ua``,
    ``s_da`` [1/s per Hz] of mu_u(x) and mu_d(W - x) on some ``[y, x_a]``, ``s_ub``,
    ``s_db`` on some ``[x_b, z]`` (NaN: no chord there).

    *Concavity.* For ``x = x_a + s`` in the interval, ``A(x) - A(x_a) <= A'(x_a) s <= D s_ua
    s`` and ``B(x_a) - B(x) >= -B'(x_a) s >= -D s_da s`` (a chord to the left of x_a is at
    least as steep upward, at most as steep downward, as the tangent at x_a); from the
    right end, with ``x = x_b - r``: ``A(x_b) - A(x) >= D s_ub r`` and ``B(x) - B(x_b) <= -D
    s_db r``.

    *Mean value.* ``eps_c(P(x)) - eps_c(P(x_a)) = -G_a(xi) (A(x) - A(x_a)) - G_b(xi) (B(x) -
    B(x_a))`` with xi on the segment between the two points, inside the box ``[a0, a1] x
    [b0, b1]`` of the interval's rates, G_a, G_b the partial slopes (:func:`_loss_slope`,
    bounded on the box by :func:`_slope_range`). Hence, with ``e_a = eps_c(P(x_a))``,
    ``eps(x) >= e_a + k1 s``, ``k1 = D (Gmin_b (-s_da) - Gmax_a s_ua)``, and from the right
    ``eps(x) >= e_b + k2 r``, ``k2 = D (Gmin_a s_ub - Gmax_b (-s_db))``; the least of the
    larger of the two lines (:func:`_min_of_max`) bounds the loss on the interval from
    below. The slack is of second order in the width (the slopes' spread over the box times
    the rates' change), where the box corner ``eps_c(A(x_b), B(x_a))`` loses the first
    order.

    *Feasibility.* Only feasible splits count (P1b: ``mu_u >= theta_u lambda_u`` and then
    ``mu_d >= c_d theta_d lambda_u``, :func:`min_total_bandwidth`), so the box's lower ends
    are raised to these needs; a rate below its need may be an upper bound
    (:func:`_mu_exact`), so a line is used only where the rates it rests on (its end and its
    chord's far point) are at or above their needs, hence exact. The result is the bound
    less :data:`SECOND_ORDER_MARGIN` (relative), -inf where neither line applies.
    """
    d = la.d_max_s[:, None]
    need_u = la.theta_u[:, None] * la.lambda_u[:, None]
    need_d = la.c_d[:, None] * la.theta_d[:, None] * la.lambda_u[:, None]
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        a0 = d * np.maximum(mua, need_u)
        a1 = d * mub
        b0 = d * np.maximum(mdb, need_d)
        b1 = d * mda
        box = (a1 >= a0) & (b1 >= b0) & (a0 > 0) & (b0 > 0) & np.isfinite(a1) & np.isfinite(b1)
        a0s, a1s = np.where(box, a0, 1.0), np.where(box, a1, 1.0)
        b0s, b1s = np.where(box, b0, 1.0), np.where(box, b1, 1.0)
        ga_min, ga_max = _slope_range(a0s, a1s, b0s, b1s)
        gb_min, gb_max = _slope_range(b0s, b1s, a0s, a1s)
        ok_a = box & (mua >= need_u) & (mda >= need_d)
        ok_b = box & (mub >= need_u) & (mdb >= need_d)
        e_a = np.where(ok_a, _packet_loss_derived(np.where(ok_a, mua, 1.0),
                                                  np.where(ok_a, mda, 1.0), d), np.nan)
        e_b = np.where(ok_b, _packet_loss_derived(np.where(ok_b, mub, 1.0),
                                                  np.where(ok_b, mdb, 1.0), d), np.nan)
        k1 = np.where(ok_a, d * (gb_min * (-s_da) - ga_max * s_ua), np.nan)
        k2 = np.where(ok_b, d * (ga_min * s_ub - gb_max * (-s_db)), np.nan)
        lb = _min_of_max(e_a, k1, e_b, k2, np.where(box, xb - xa, 0.0))
    return np.where(box & np.isfinite(lb), lb * (1.0 - SECOND_ORDER_MARGIN), -np.inf)


def _chord(x0, x1, m0, m1, need):
    """Slope of the chord of a rate between x0 < x1 [1/s per Hz]; NaN where a rate is below
    its ``need`` (possibly an upper bound, :func:`_mu_exact`) or not finite."""
    with np.errstate(invalid="ignore", divide="ignore"):
        s = (m1 - m0) / (x1 - x0)
    ok = (m0 >= need) & (m1 >= need) & np.isfinite(s) & (x1 > x0)
    return np.where(ok, s, np.nan)


@dataclass(frozen=True, eq=False)
class SplitBracket:
    """``eps_lo <= eps*(W) <= eps_hi``; ``w_u`` the split [Hz] whose exact loss is eps_hi
    (NaN losses/splits where no feasible split was found)."""

    eps_lo: np.ndarray
    eps_hi: np.ndarray
    w_u: np.ndarray


def split_bracket(la: LinkArrays, w, *, coarse: int = 16, branch: int = 8,
                  levels: int = 6, second_order: bool = True,
                  compiled: bool = True, floors=None) -> SplitBracket:
    """Certified bracket of the least loss at totals ``w`` (one per loop of ``la``).

    Each interval's lower bound is the larger of the box corner (module docstring) and,
    with ``second_order``, :func:`_interval_lb2` (concavity of the rates and bounds on
    eps_c's slopes over the box: tight to second order in the width). ``compiled``: the
    bounds by :func:`.fastbound.interval_bounds` (equal to the NumPy reference to
    rounding), else by the reference itself. ``floors``: per pair the two links' floor
    shares (:func:`_floor_parts`); the split that gives each link its share plus half the
    excess is evaluated too (a feasible split just above the floor, where the feasible
    splits are too few for the grid to meet)."""
    w = np.asarray(w, float)
    p = w.size
    t = np.linspace(0.0, 1.0, coarse + 1)[None, :]
    x = w[:, None] * t
    e, mu_u, mu_d = _points(la, w, x)
    need_u = (la.theta_u * la.lambda_u)[:, None]
    need_d = (la.c_d * la.theta_d * la.lambda_u)[:, None]
    cap = coarse + levels * (branch - 1)
    nan = lambda: np.full((p, cap), np.nan)  # noqa: E731
    xa, xb = nan(), nan()
    lb = np.full((p, cap), np.inf)
    # per interval: mu_u(x_a), mu_u(x_b), mu_d(W - x_a), mu_d(W - x_b), and the chords just
    # outside it (left of x_a, right of x_b) of mu_u(x) and mu_d(W - x)
    mua, mub, mda, mdb = nan(), nan(), nan(), nan()
    sua, sda, sub_, sdb = nan(), nan(), nan(), nan()
    xa[:, :coarse], xb[:, :coarse] = x[:, :-1], x[:, 1:]
    mua[:, :coarse], mub[:, :coarse] = mu_u[:, :-1], mu_u[:, 1:]
    mda[:, :coarse], mdb[:, :coarse] = mu_d[:, :-1], mu_d[:, 1:]
    cu = _chord(x[:, :-1], x[:, 1:], mu_u[:, :-1], mu_u[:, 1:], need_u)   # (p, coarse)
    cd = _chord(x[:, :-1], x[:, 1:], mu_d[:, :-1], mu_d[:, 1:], need_d)
    sua[:, 1:coarse], sda[:, 1:coarse] = cu[:, :-1], cd[:, :-1]
    sub_[:, :coarse - 1], sdb[:, :coarse - 1] = cu[:, 1:], cd[:, 1:]
    arrays = (xa, xb, mua, mub, mda, mdb, sua, sda, sub_, sdb)

    def bound(vals, best):
        if compiled:   # :mod:`.fastbound`: the same bounds in one loop
            vals = [np.ascontiguousarray(v) for v in vals]
            return interval_bounds(*vals, la.d_max_s, la.theta_u, la.theta_d, la.c_d,
                                   la.lambda_u, second_order, SECOND_ORDER_MARGIN,
                                   np.ascontiguousarray(best, dtype=float),
                                   np.empty(vals[0].shape))
        out = _interval_lb(la, vals[2], vals[3], vals[4], None)
        if second_order:
            out = np.where(np.isfinite(out), np.maximum(out, _interval_lb2(la, *vals)), out)
        return out

    j = np.argmin(e, axis=1)
    best_e = e[np.arange(p), j]
    best_x = x[np.arange(p), j]
    if floors is not None:
        fu, fd = floors
        xc = np.clip(fu + 0.5 * (w - fu - fd), 0.0, w)
        ec = _points(la, w, xc[:, None])[0][:, 0]
        better = ec < best_e
        best_e = np.where(better, ec, best_e)
        best_x = np.where(better, xc, best_x)
    lb[:, :coarse] = bound([arr[:, :coarse] for arr in arrays], best_e)
    rows = np.arange(p)
    used = coarse
    s = np.linspace(0.0, 1.0, branch + 1)[None, :]
    for _ in range(levels):
        k = np.argmin(lb, axis=1)
        live = np.isfinite(lb[rows, k])
        a = np.where(live, xa[rows, k], 0.0)
        b = np.where(live, xb[rows, k], 0.0)
        # the interior points are new; the ends and their rates are the interval's own
        xs = np.concatenate([a[:, None], a[:, None] + (b - a)[:, None] * s[:, 1:-1],
                             b[:, None]], axis=1)
        ei, mui, mdi = _points(la, w, xs[:, 1:-1])
        es = np.concatenate([np.full((p, 1), np.inf), ei, np.full((p, 1), np.inf)], axis=1)
        mu_us = np.concatenate([mua[rows, k][:, None], mui, mub[rows, k][:, None]], axis=1)
        mu_ds = np.concatenate([mda[rows, k][:, None], mdi, mdb[rows, k][:, None]], axis=1)
        es = np.where(live[:, None], es, np.inf)
        jj = np.argmin(es, axis=1)
        better = es[rows, jj] < best_e
        best_e = np.where(better, es[rows, jj], best_e)
        best_x = np.where(better, xs[rows, jj], best_x)
        cu = _chord(xs[:, :-1], xs[:, 1:], mu_us[:, :-1], mu_us[:, 1:], need_u)  # (p, branch)
        cd = _chord(xs[:, :-1], xs[:, 1:], mu_ds[:, :-1], mu_ds[:, 1:], need_d)
        # the sub-intervals' outside chords: the parent's at the two ends, the neighbours'
        # inside (a chord from any point beyond the end gives the bound, :func:`_interval_lb2`)
        left_u = np.concatenate([sua[rows, k][:, None], cu[:, :-1]], axis=1)
        left_d = np.concatenate([sda[rows, k][:, None], cd[:, :-1]], axis=1)
        right_u = np.concatenate([cu[:, 1:], sub_[rows, k][:, None]], axis=1)
        right_d = np.concatenate([cd[:, 1:], sdb[rows, k][:, None]], axis=1)
        subs = (xs[:, :-1], xs[:, 1:], mu_us[:, :-1], mu_us[:, 1:], mu_ds[:, :-1],
                mu_ds[:, 1:], left_u, left_d, right_u, right_d)
        sub = np.where(live[:, None], bound(subs, best_e), np.inf)
        # sub-interval 0 replaces the split one; the others take new slots
        new_cols = np.arange(used, used + branch - 1)
        for arr, vals in zip((*arrays, lb), (*subs, sub), strict=True):
            keep = arr[rows, k]
            arr[rows, k] = np.where(live, vals[:, 0], keep)
            arr[:, new_cols] = np.where(live[:, None], vals[:, 1:], arr[:, new_cols])
        used += branch - 1
    eps_lo = np.minimum(np.min(lb, axis=1), best_e)
    eps_hi = best_e
    fin = np.isfinite(eps_hi)
    return SplitBracket(np.where(np.isfinite(eps_lo), eps_lo, np.nan),
                        np.where(fin, eps_hi, np.nan), np.where(fin, best_x, np.nan))


def min_total_bandwidth(la: LinkArrays) -> np.ndarray:
    """Least W_u + W_d at which some split meets P1b and Theorem 1's domain [Hz]
    (the sum of :func:`_floor_parts`)."""
    fu, fd = floor_parts(la)
    return fu + fd


_FLOORS: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}


def floor_parts(la: LinkArrays) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_floor_parts`, kept for the process per link parameters (a chunk's passes ask
    for the same loops' floors several times)."""
    key = la.variant.encode() + b"".join(
        np.ascontiguousarray(getattr(la, f)).tobytes() for f in
        ("theta_u", "theta_d", "sb_u", "sb_d", "lambda_u", "c_d"))
    if key not in _FLOORS:
        if len(_FLOORS) > 64:
            _FLOORS.clear()
        _FLOORS[key] = _floor_parts(la)
    return _FLOORS[key]


def _floor_parts(la: LinkArrays) -> tuple[np.ndarray, np.ndarray]:
    """Each link's least bandwidth [Hz] at the least rates P1b allows (the uplink's
    ``mu_u = theta_u lambda_u``, the downlink's need there); the sum is the floor of
    :func:`min_total_bandwidth`.

    P1b needs ``C_u >= lambda_u``, i.e. ``mu_u >= theta_u lambda_u``, and the downlink
    branch then needs ``mu_d >= c_d theta_d lambda_u`` at the least C_u (in both branches of
    Theorem 3; for theta_d > theta_u the need grows with C_u, so the least total is at the
    least C_u). Derived: inverting mu gives ``W = ln 2 (1 + exp(mu + 1/(SNR beta)) / (SNR
    beta)) / theta`` for each link. Exact: the root of ``mu_exact(W) = mu`` by geometric
    bisection (mu_exact is increasing) between Jensen's ``mu <= a ln(1 + SNR beta)`` and the
    derived inverse (``mu_exact >= mu_derived``); the lower end of the final bracket is
    returned, so every total below it is certified infeasible.
    """
    def inv_derived(mu, th, sb):
        return LN2 * (1.0 + np.exp(mu + 1.0 / sb) / sb) / th

    def inv_exact(mu, th, sb):
        lo = mu / np.log1p(sb) * LN2 / th              # Jensen: mu(W) < mu below it
        hi = np.maximum(inv_derived(mu, th, sb), lo * (1 + 1e-12))
        act = np.ones(lo.shape, bool)   # per loop: stop where converged (so a loop's
        for _ in range(80):              # value does not depend on its chunk)
            act &= hi - lo > 1e-13 * hi
            if not act.any():
                break
            mid = np.sqrt(lo[act] * hi[act])
            ok = _mu_exact(mid, th[act], sb[act]) >= mu[act]
            hi[act] = np.where(ok, mid, hi[act])
            lo[act] = np.where(ok, lo[act], mid)
        return lo

    inv = inv_exact if la.variant == "exact" else inv_derived
    mu_u = la.theta_u * la.lambda_u
    mu_d = la.c_d * la.theta_d * la.lambda_u
    return inv(mu_u, la.theta_u, la.sb_u), inv(mu_d, la.theta_d, la.sb_d)


@dataclass(frozen=True, eq=False)
class Curves:
    """Bracketed curves on per-loop grids: ``lo <= V(w) <= hi`` at each grid point (N, G).

    ``w`` rows increase; ``w_need`` (N,) is the least total at which the loop's V is
    certified finite (an achievable split with a certified cost; +inf beyond
    ``NEED_CAP * W_0``), ``w_floor`` (N,) the total below which no split meets P1b and
    Theorem 1's domain (:func:`min_total_bandwidth`; V = +inf there). ``kind`` is
    ``"certified"`` (loss-aware) or ``"de"`` (P1's J at DE designs: upper bounds only,
    lo = hi).
    """

    w: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    w_need: np.ndarray
    w_floor: np.ndarray
    kind: str = "certified"
    monotone: np.ndarray | None = None   # (N,) the monotonicity check on the raw brackets

    def take(self, idx) -> Curves:
        return Curves(self.w[idx], self.lo[idx], self.hi[idx], self.w_need[idx],
                      self.w_floor[idx], self.kind,
                      None if self.monotone is None else self.monotone[idx])


#: the split's branch and bound on the curves' points (:func:`split_bracket`): with the
#: second-order bound, 8 coarse intervals and 6 levels of 4 bracket the least loss to ~1e-6
#: relative (median 3e-7) with 27 evaluations of each capacity, where the first-order
#: corner needed 16 + 24 x 7 = 184 for 5e-5
SPLIT_GRID = {"coarse": 8, "branch": 4, "levels": 6}
#: ... where a feasible split must be found close to the floor (the least-need bisection)
#: or one point per loop is bracketed (the designs): the finer grid of issue 14
NEED_GRID = {"coarse": 16, "branch": 8, "levels": 6}
DESIGN_GRID = {"coarse": 16, "branch": 8, "levels": 12}


def loop_costs(fleet: Fleet, tables: list[CostTable], la: LinkArrays, idx, w, *,
               exact: bool = False, grid: dict | None = None):
    """Bracket of V at totals ``w`` for loops ``idx`` (flat arrays of equal length).

    Returns ``(lo, hi, split)``; ``exact`` evaluates the cost at the split's own loss
    (:meth:`CostTable.exact_pair`) instead of the loss grid's bracket; ``grid`` the split's
    branch and bound (:func:`split_bracket`'s ``coarse``, ``branch``, ``levels``; default
    :data:`SPLIT_GRID`).
    """
    idx = np.asarray(idx)
    fu, fd = floor_parts(la)
    sp = split_bracket(la.take(idx), w, floors=(fu[idx], fd[idx]), **(grid or SPLIT_GRID))
    lo = np.full(w.shape, np.inf)
    hi = np.full(w.shape, np.inf)
    groups = fleet.group[idx]
    for g in np.unique(groups):
        m = groups == g
        x0 = fleet.initial_state[idx[m]]
        tab = tables[int(g)]
        lo_g, hi_g = tab.bracket(x0, sp.eps_lo[m], sp.eps_hi[m])
        if exact:  # c(eps*) lies between c(eps_lo) and c(eps_hi): both ends at their loss
            l_e, h_e = tab.exact_pair(x0, sp.eps_lo[m], sp.eps_hi[m])
            lo_g = np.where(np.isfinite(sp.eps_lo[m]), np.maximum(lo_g, l_e), lo_g)
            hi_g = np.where(np.isfinite(sp.eps_hi[m]), h_e, hi_g)
        lo[m], hi[m] = lo_g, hi_g
    return lo, hi, sp


#: the least-need search runs up to this multiple of W_0 (a loop needing more is reported
#: with an infinite need: no bandwidth within reach serves it)
NEED_CAP = 1e6


#: relative excess over the feasibility floor at which :func:`_need_at_floor` tries a split
NEED_RTOL = 1e-9


def _need_at_floor(fleet, tables, la, w_cap):
    """Per loop: ``W = floor (1 + NEED_RTOL)`` [Hz] where the split that gives each link its
    floor share plus half the excess (:func:`_floor_parts`) is feasible with a loss on its
    cost table (a certified cost: a servable total, within NEED_RTOL of the least, which is
    at or above the floor); NaN where it is not, or W is above ``w_cap``. At the floor the
    rates just carry the traffic; most loops' loss is already below the critical loss there,
    and this one exact evaluation replaces their bisection."""
    fu, fd = floor_parts(la)
    w = (fu + fd) * (1.0 + NEED_RTOL)
    e = split_loss(la, w, fu + 0.5 * (w - fu - fd))
    hi = np.full(w.shape, np.inf)
    for g in np.unique(fleet.group):
        m = fleet.group == g
        hi[m] = tables[int(g)].bracket(fleet.initial_state[m], e[m], e[m])[1]
    return np.where(np.isfinite(hi) & (w <= w_cap), w, np.nan)


def _bisect_need(fleet, tables, la, w0, which: str, iters: int = 26, _direct: bool = True):
    """Least total with a finite ``which`` end ('hi' or 'lo') of the cost bracket: geometric
    bisection between the feasibility floor (:func:`min_total_bandwidth`, below which no split
    exists) and twice the floor where that already serves (most loops: at the floor the
    rates just carry the traffic and the loss is already below the critical loss), else W_0
    or ``NEED_CAP * W_0``; ``iters`` steps (relative width 0.69 2^-26 = 1e-8 from twice the
    floor, at most 4e-7 from W_0 = 1e9 floors). For 'hi' the returned total is servable
    (upper end of the final interval; :func:`_need_at_floor` first, the bisection only for
    the loops it does not serve); for 'lo' every total below it is certified unservable
    (lower end)."""
    n = fleet.n_loops
    if which == "hi" and _direct:   # most loops: served just above the floor
        direct = _need_at_floor(fleet, tables, la, w0 * NEED_CAP)
        rest = np.flatnonzero(~np.isfinite(direct))
        if rest.size < n:
            out = direct.copy()
            if rest.size:
                out[rest] = _bisect_need(fleet.take(rest), tables, la.take(rest), w0, which,
                                         iters, _direct=False)
            return out
    idx = np.arange(n)
    a = np.minimum(min_total_bandwidth(la), w0) * (1 - 1e-12)
    b = np.full(n, w0 * NEED_CAP)
    end = lambda w: loop_costs(fleet, tables, la, idx, w,  # noqa: E731
                               grid=NEED_GRID)[1 if which == "hi" else 0]
    fin_b = np.isfinite(end(b))
    fin_w0 = np.isfinite(end(np.full(n, w0)))
    b = np.where(fin_w0, w0, b)     # most loops: search below W_0 only
    two = np.minimum(2.0 * a, b)
    b = np.where(np.isfinite(end(two)), two, b)
    for _ in range(iters):
        mid = np.sqrt(a * b)
        ok = np.isfinite(end(mid))
        b = np.where(ok, mid, b)
        a = np.where(ok, a, mid)
    return np.where(fin_b, b if which == "hi" else a, np.inf)


def build_curves(fleet: Fleet, tables: list[CostTable], *, points: int = 48,
                 share_cap: float = 64.0, n_fleet: int | None = None,
                 variant: str = DEFAULT_VARIANT) -> Curves:
    """Curves of every loop on a geometric grid from its least servable total to W_0, with
    the capacity ``variant`` (module docstring)."""
    la = LinkArrays.from_fleet(fleet, variant)
    w0 = fleet.total_bandwidth_hz
    n = fleet.n_loops
    w_need = _bisect_need(fleet, tables, la, w0, "hi")
    w_floor = np.minimum(min_total_bandwidth(la), w0)  # below it no split exists
    start = np.where(w_need < w0, w_need, w0)
    # geometric up to ``share_cap`` times the equal share, then W_0 itself: the last step
    # (w_cap, W_0] keeps the lower bound valid (V >= lo(W_0) there) without spending points
    # on shares no allocation gives
    # (the equal share of the whole fleet: a chunk passes the fleet's size as n_fleet)
    top = np.maximum(np.minimum(w0, share_cap * w0 / (n_fleet or n)), start)
    g = np.linspace(0.0, 1.0, points - 1)[None, :]
    w = np.concatenate([start[:, None] * (top / start)[:, None] ** g,
                        np.full((n, 1), w0)], axis=1)
    w = np.maximum.accumulate(w, axis=1)
    idx = np.repeat(np.arange(n), points)
    lo, hi, _ = loop_costs(fleet, tables, la, idx, w.ravel())
    lo, hi = lo.reshape(n, points), hi.reshape(n, points)
    # the derivation says V is non-increasing; check it on the raw brackets: a larger total
    # whose certified lower end exceeds a smaller total's achievable cost would contradict it
    with np.errstate(invalid="ignore"):
        bad = (lo[:, 1:] > hi[:, :-1] * (1 + 1e-9)) & np.isfinite(hi[:, :-1])
    monotone = ~bad.any(axis=1)
    # monotone by derivation: V(w) >= V(w') >= lo(w') for w <= w'; tighten lo from the right
    lo = np.maximum.accumulate(lo[:, ::-1], axis=1)[:, ::-1]
    hi = np.minimum.accumulate(hi, axis=1)  # a split for w is one for every larger total
    return Curves(w, np.minimum(lo, hi), hi, w_need, w_floor, monotone=monotone)




def design_chunk(fleet: Fleet, tables: list[CostTable], w: np.ndarray,
                 variant: str = DEFAULT_VARIANT):
    """Each loop's design at its total w [Hz]: ``(w_u, loss, cost_lo, cost_hi, cap_err)``
    -- the split of least loss (certified bracket, its upper end), the cost bracket at the
    split's own loss (:meth:`~.costs.CostTable.exact`) and the closed form's capacity error
    at that split (:func:`capacity_error`). One task per chunk on Dask (:mod:`.solve`)."""
    la = LinkArrays.from_fleet(fleet, variant)
    lo, hi, sp = loop_costs(fleet, tables, la, np.arange(fleet.n_loops), w, exact=True,
                            grid=DESIGN_GRID)
    return sp.w_u, sp.eps_hi, lo, hi, capacity_error(la, sp.w_u, w - sp.w_u)


#: relative step of the secants of :func:`marginal_chunk`
PRICE_STEP = 1e-3


def marginal_chunk(fleet: Fleet, tables: list[CostTable], w: np.ndarray, hi: np.ndarray,
                   variant: str = DEFAULT_VARIANT, step: float = PRICE_STEP):
    """Each loop's marginal cost -dV_i/dW_i at its total ``w`` [cost/Hz] from the costs of
    the designs at ``w (1 - step)``, ``w`` (``hi``: the allocation's own costs) and
    ``w (1 + step)``: ``(right, left, central)`` with ``right = (V(w) - V(w+d))/d``,
    ``left = (V(w-d) - V(w))/d``, ``central`` their mean (d = step w). For a V convex near w
    ``right <= -V'(w+) <= -V'(w-) <= left``; NaN where a design is missing."""
    la = LinkArrays.from_fleet(fleet, variant)
    n = fleet.n_loops
    d = step * w
    ww = np.concatenate([w - d, w + d])
    _, h2, _ = loop_costs(fleet, tables, la, np.tile(np.arange(n), 2), ww, exact=True)
    left_v, right_v = h2[:n], h2[n:]
    with np.errstate(invalid="ignore", divide="ignore"):
        right = np.where(np.isfinite(right_v) & np.isfinite(hi), (hi - right_v) / d, np.nan)
        left = np.where(np.isfinite(left_v) & np.isfinite(hi), (left_v - hi) / d, np.nan)
    return right, left, 0.5 * (right + left)


def convexity_report(curves: Curves, rtol: float = 1e-9) -> np.ndarray:
    """Per loop: True when the upper curve is convex on its grid (finite part), i.e. every
    slope is at most the next one, up to the bracket width and ``rtol``."""
    w, hi, lo = curves.w, curves.hi, curves.lo
    dw = np.diff(w, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        slope = np.where(dw > 0, np.diff(hi, axis=1) / dw, np.nan)
        width = np.where(dw > 0, (hi - lo)[:, 1:] / dw, np.nan)
    out = np.ones(w.shape[0], bool)
    for i in range(w.shape[0]):  # per loop: drop repeated points and infinite values
        keep = np.isfinite(slope[i]) & np.isfinite(width[i])
        s, wd = slope[i][keep], width[i][keep]
        if s.size >= 2:
            out[i] = bool(np.all(np.diff(s) >= -(2 * wd[1:] + rtol * np.abs(s[1:]))))
    return out
