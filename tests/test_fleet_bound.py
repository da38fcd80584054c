"""The split's second-order bound (``fleet.curves._interval_lb2``, compiled in
``fleet.fastbound``), the one-policy-iteration cost pair (``CostTable.exact_pair``) and the
least need at the floor, against independent references.

References: eps_c's partial slope by mpmath's numerical derivative of Theorem 2's printed
closed form at 40 digits; the least loss over the budget line by ``known_optima.least_loss``
(a 20001-point grid and Brent's method on the public Theorem 1-3 functions, derived
capacity, with its own error bound) and, for the exact capacity, a grid and Brent on the
public ``service_rate(..., "exact")``; the loss-aware cost by ``known_optima.loss_aware_cost``
(value and policy iteration to a fixed point, own code).

Mutations tried: the concavity chords of ``fastbound.interval_bounds`` taken on the
interval itself instead of beyond its ends (an optimistic tangent) fails
``test_split_bracket_brackets_the_least_loss`` and
``test_interval_bound_below_the_least_loss_on_the_interval``; the factor ``kappa`` of
``_slope_range`` set to 1 fails ``test_slope_range_contains_the_slopes``; the second-order
bound switched off fails ``test_second_order_bound_is_tight``. ``ga_min`` in place of
``ga_max`` in the kernel's ``k1`` (a slope bound too small by O(width), which stays below
the least loss on every case tried) is caught only by
``test_compiled_bounds_equal_the_numpy_reference``.
"""

from __future__ import annotations

import mpmath
import numpy as np
import pytest
import scipy.optimize
from known_optima import least_loss, loss_aware_cost

from csc_analysis.fleet import curves as fc
from csc_analysis.fleet import random_fleet
from csc_analysis.fleet.solve import tables_for
from csc_analysis.model.links import service_rate
from csc_analysis.model.queues import arrival_rate_limit, packet_loss


def _eps_mp(a, b):
    """Theorem 2's printed closed form, P(Exp(a) + Exp(b) > 1), in mpmath."""
    a, b = mpmath.mpf(a), mpmath.mpf(b)
    return (b * mpmath.exp(-a) - a * mpmath.exp(-b)) / (b - a)


@pytest.mark.timeout(30)
def test_loss_slope_against_mpmath():
    rng = np.random.default_rng(3)
    a = 10 ** rng.uniform(-2, 1.6, 60)
    b = a * np.exp(rng.normal(0, 1, 60))
    b[:10] = a[:10] * (1 + 1e-9)          # next to the removable singularity a = b
    b[10:20] = a[10:20] + rng.uniform(0.5, 1.5, 10)   # |a - b| about 1: both branches
    g = fc._loss_slope(a, b)
    with mpmath.workdps(40):
        for ai, bi, gi in zip(a, b, g, strict=True):
            ref = -mpmath.diff(lambda s, bi=bi: _eps_mp(s, bi), mpmath.mpf(ai))
            assert gi == pytest.approx(float(ref), rel=1e-11)
        # and -d eps / d b is the same function with the arguments swapped (eps symmetric)
        ref_b = -mpmath.diff(lambda s: _eps_mp(a[30], s), mpmath.mpf(b[30]))
    assert fc._loss_slope(b[30:31], a[30:31])[0] == pytest.approx(float(ref_b), rel=1e-11)


@pytest.mark.timeout(30)
def test_slope_range_contains_the_slopes():
    rng = np.random.default_rng(4)
    for _ in range(40):
        a0, b0 = 10 ** rng.uniform(-1, 1.3, 2)
        a1 = a0 * (1 + 10 ** rng.uniform(-4, -0.5))
        b1 = b0 * (1 + 10 ** rng.uniform(-4, -0.5))
        g_min, g_max = fc._slope_range(np.array([a0]), np.array([a1]), np.array([b0]),
                                       np.array([b1]))
        aa = np.concatenate([[a0, a0, a1, a1], rng.uniform(a0, a1, 200)])
        bb = np.concatenate([[b0, b1, b0, b1], rng.uniform(b0, b1, 200)])
        g = fc._loss_slope(aa, bb)
        assert np.all(g >= g_min[0] * (1 - 1e-13)) and np.all(g <= g_max[0] * (1 + 1e-13))
        # second order: the range shrinks with the box (its spread is O(width))
        spread = (g_max[0] - g_min[0]) / g_min[0]
        assert spread <= 3.0 * ((a1 - a0) + (b1 - b0) + (b1 - b0) / b0)


def _loops():
    f = random_fleet(8, 5)
    return f, [f.loop_scenario(i) for i in range(f.n_loops)]


def _exact_least_loss(sc, w, lam):
    """Least loss over the budget line with the exact capacity: grid + bounded Brent on the
    public model functions (an achieved value: at or above the least); ``lam`` the uplink's
    arrival rate [bit/s]."""
    up, dn = sc.uplink.params, sc.downlink.params

    def loss(wu):
        wu = np.atleast_1d(np.asarray(wu, float))
        wd = w - wu
        mu_u, mu_d = service_rate(wu, up, "exact"), service_rate(wd, dn, "exact")
        ok = (mu_u > 0) & (mu_d > 0)
        ok &= arrival_rate_limit(wu, wd, up, dn, sc.network.c_d, "exact") >= lam
        e = packet_loss(np.where(ok, mu_u, 1.0), np.where(ok, mu_d, 2.0), sc.network.d_max_s)
        return np.where(ok, e, np.inf)

    g = np.linspace(1e-6 * w, w * (1 - 1e-6), 20001)
    e = loss(g)
    i = int(np.argmin(e))
    r = scipy.optimize.minimize_scalar(lambda x: float(loss(x)[0]),
                                       bounds=(g[max(i - 1, 0)], g[min(i + 1, g.size - 1)]),
                                       method="bounded", options={"xatol": 1e-9 * w})
    return min(float(e[i]), float(r.fun))


@pytest.fixture(scope="module")
def brackets():
    """Split brackets of 8 loops at 3 totals each (0.3, 1 and 3 x 1.5 MHz), both capacity
    variants, with :data:`~csc_analysis.fleet.curves.SPLIT_GRID` (the passes' grid)."""
    f, scs = _loops()
    w = np.repeat(1.5e6 * np.array([0.3, 1.0, 3.0])[None, :], f.n_loops, axis=0).ravel()
    idx = np.repeat(np.arange(f.n_loops), 3)
    out = {}
    for variant in ("derived", "exact"):
        la = fc.LinkArrays.from_fleet(f, variant)
        out[variant] = (fc.split_bracket(la.take(idx), w, **fc.SPLIT_GRID),
                        fc.split_bracket(la.take(idx), w, second_order=False,
                                         **fc.SPLIT_GRID))
    return f, scs, idx, w, out


@pytest.mark.timeout(60)
def test_split_bracket_brackets_the_least_loss(brackets):
    f, scs, idx, w, out = brackets
    sp = out["derived"][0]
    for j, (i, wj) in enumerate(zip(idx, w, strict=True)):
        ref = least_loss(scs[i], w0=wj)            # eps* in [eps_ref - eps_tol, eps_ref]
        if not np.isfinite(ref.eps_ref):           # no feasible split: none found either
            assert np.isnan(sp.eps_hi[j])
            continue
        assert sp.eps_lo[j] <= ref.eps_ref           # never above the least loss
        assert sp.eps_hi[j] >= ref.eps_ref - ref.eps_tol   # an achieved loss
    sp = out["exact"][0]
    for j in range(0, w.size, 4):                   # a third of the points: the grid is slow
        ref = _exact_least_loss(scs[idx[j]], w[j], f.lambda_u[idx[j]])
        assert sp.eps_lo[j] <= ref * (1 + 1e-14)
        assert sp.eps_hi[j] <= ref * (1 + 1e-5)      # and the split found is as good


@pytest.mark.timeout(30)
def test_second_order_bound_is_tight(brackets):
    """With the passes' grid (27 evaluations of each capacity) the bracket is below 1e-5
    relative at every point (median ~1e-7), where the box corner alone leaves ~1e-3."""
    *_, out = brackets
    for variant in ("derived", "exact"):
        so, first = out[variant]
        fin = np.isfinite(so.eps_hi)
        assert fin.sum() >= 18
        rel = ((so.eps_hi - so.eps_lo) / so.eps_hi)[fin]
        rel_first = ((first.eps_hi - first.eps_lo) / first.eps_hi)[fin]
        assert np.all(rel <= 1e-5), variant
        assert np.median(rel) <= 1e-6
        assert np.median(rel_first) >= 1e-4     # the corner's first-order slack


@pytest.mark.timeout(30)
def test_compiled_bounds_equal_the_numpy_reference():
    f = random_fleet(40, 9)
    rng = np.random.default_rng(1)
    w = 1.5e6 * np.exp(rng.uniform(-1.5, 1.5, f.n_loops))
    for variant in ("derived", "exact"):
        la = fc.LinkArrays.from_fleet(f, variant)
        a = fc.split_bracket(la, w, compiled=False, **fc.SPLIT_GRID)
        b = fc.split_bracket(la, w, **fc.SPLIT_GRID)
        assert np.array_equal(a.eps_hi, b.eps_hi, equal_nan=True)
        assert np.allclose(a.eps_lo, b.eps_lo, rtol=1e-14, atol=0, equal_nan=True)


@pytest.mark.timeout(30)
def test_exact_pair_brackets_the_riccati_fixed_point():
    f = random_fleet(2, 3)
    sc = f.loop_scenario(0)
    tab = tables_for(f, 512)[0]
    rng = np.random.default_rng(6)
    top = tab.losses[-1]
    # (the reference's fixed-point test does not converge close to the critical loss)
    e_hi = np.concatenate([rng.uniform(0.0, 0.9 * top, 2), 0.9 * top + 0.09 * rng.uniform(size=2)])
    e_lo = e_hi * (1 - 10 ** rng.uniform(-9, -3, e_hi.size))
    x0 = np.tile(f.initial_state[:1], (e_hi.size, 1))
    lo, hi = tab.exact_pair(x0, e_lo, e_hi)
    for j in range(e_hi.size):
        c_lo, c_hi = loss_aware_cost(sc, float(e_lo[j])), loss_aware_cost(sc, float(e_hi[j]))
        assert lo[j] <= c_lo * (1 + 1e-12)                  # a lower end at the lower loss
        assert c_hi * (1 - 1e-12) <= hi[j] <= c_hi * (1 + 1e-9)  # a gain's cost, near optimal
        assert lo[j] >= c_lo * (1 - 2e-8)                   # and tight


@pytest.mark.timeout(30)
def test_least_need_at_the_floor_is_servable_and_least():
    """The need found without bisection: within 1e-9 of the feasibility floor (below which
    no split exists: the exact capacity's inverse bracket) and servable there (the split
    it names is feasible, its loss on the cost table)."""
    f = random_fleet(30, 2)
    tabs = tables_for(f, 512)
    la = fc.LinkArrays.from_fleet(f)
    need = fc._need_at_floor(f, tabs, la, np.inf)
    fu, fd = fc._floor_parts(la)
    assert np.all(np.isfinite(need))
    assert np.all(need <= (fu + fd) * (1 + 2e-9)) and np.all(need > fu + fd)
    # an independent feasibility check at the named split, public model functions
    for i in range(0, f.n_loops, 5):
        sc = f.loop_scenario(i)
        up, dn = sc.uplink.params, sc.downlink.params
        wu = fu[i] + 0.5 * (need[i] - fu[i] - fd[i])
        lam = f.lambda_u[i]
        assert arrival_rate_limit(wu, need[i] - wu, up, dn, sc.network.c_d, "exact") >= lam
        assert service_rate(wu, up, "exact") / up.theta >= lam
        # just below the floor no split carries the traffic (uplink or downlink short)
        w = (fu[i] + fd[i]) * (1 - 1e-6)
        xs = np.linspace(1e-9 * w, w * (1 - 1e-9), 2001)
        ok = ((service_rate(xs, up, "exact") / up.theta >= lam)
              & (arrival_rate_limit(xs, w - xs, up, dn, sc.network.c_d, "exact") >= lam))
        assert not ok.any()


@pytest.mark.timeout(60)
def test_interval_bound_below_the_least_loss_on_the_interval():
    """The compiled bound of single intervals around the optimal split (widths 0.3-10 % of
    W, chords from neighbours of the same width), against the least loss on each interval
    by a dense grid and Brent on the public functions (derived capacity): never above it,
    and within second order of it (the corner alone: first order)."""
    from csc_analysis.fleet.fastbound import interval_bounds

    f, scs = _loops()
    la = fc.LinkArrays.from_fleet(f, "derived")
    rng = np.random.default_rng(8)
    w_tot = 1.5e6
    gaps, gaps_corner = [], []
    for i in range(f.n_loops):
        sc = scs[i]
        ref = least_loss(sc, w0=w_tot)
        if not np.isfinite(ref.eps_ref):
            continue
        for rel_h in (3e-3, 3e-2, 1e-1):
            h = rel_h * w_tot
            xa = ref.w_u - rng.uniform(0.1, 0.9) * h
            pts = xa + h * np.arange(-1, 3)            # neighbours on both sides
            if pts[0] <= 0 or pts[-1] >= w_tot:
                continue
            mu_u = service_rate(pts, sc.uplink.params)
            mu_d = service_rate(w_tot - pts, sc.downlink.params)
            col = lambda v: np.array([[v]])  # noqa: E731
            args = [col(pts[1]), col(pts[2]), col(mu_u[1]), col(mu_u[2]), col(mu_d[1]),
                    col(mu_d[2]), col((mu_u[1] - mu_u[0]) / h), col((mu_d[1] - mu_d[0]) / h),
                    col((mu_u[3] - mu_u[2]) / h), col((mu_d[3] - mu_d[2]) / h)]
            one = la.take([i])
            out = np.empty((1, 1))
            lb = interval_bounds(*args, one.d_max_s, one.theta_u, one.theta_d, one.c_d,
                                 one.lambda_u, True, fc.SECOND_ORDER_MARGIN,
                                 np.array([np.inf]), out)[0, 0]
            corner = interval_bounds(*args, one.d_max_s, one.theta_u, one.theta_d, one.c_d,
                                     one.lambda_u, False, 0.0, np.array([np.inf]),
                                     np.empty((1, 1)))[0, 0]
            # the least loss on [x_a, x_b]: the optimum lies inside, so it is eps*
            assert lb <= ref.eps_ref and corner <= ref.eps_ref
            gaps.append((ref.eps_ref - lb) / ref.eps_ref / rel_h ** 2)
            gaps_corner.append((ref.eps_ref - corner) / ref.eps_ref / rel_h)
    assert len(gaps) >= 12
    # slack / width^2 stays bounded (second order); the corner's slack / width does not vanish
    assert max(gaps) <= 10.0 * np.median(gaps_corner)
