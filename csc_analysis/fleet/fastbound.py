"""The split's interval lower bounds compiled (Numba): :func:`.curves._interval_lb` (the box
corner) and :func:`.curves._interval_lb2` (second order) in one loop over the intervals.

The NumPy functions in :mod:`.curves` are the reference (their docstrings hold the
arguments); this loop evaluates the same formulas point by point -- ``phi1``, ``phi2`` with
the same series below 1 (:mod:`csc_analysis.model.queues`), the loss of Theorem 2 in its
stable form, the slope bounds over the box -- and returns their maximum, to rounding of the
reference (``tests/test_fleet_bound.py``). It spares the many array temporaries of the
reference, which dominated the split's branch and bound once the second-order bound made a
few levels enough.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..model.queues import _SERIES_TERMS


@njit(cache=True, nogil=True, error_model="numpy")
def _phi1(z):
    if z < 1e-300:
        return 1.0
    return -np.expm1(-z) / z


@njit(cache=True, nogil=True, error_model="numpy")
def _phi2(z):
    if z >= 1.0:
        return (np.expm1(-z) + z) / (z * z)
    s = 0.0
    term = 0.5
    for k in range(_SERIES_TERMS):
        s += term
        term *= -z / (k + 3)
    return s


@njit(cache=True, nogil=True, error_model="numpy")
def _loss(mu_u, mu_d, d):
    a = mu_u * d
    b = mu_d * d
    m = min(a, b)
    return np.exp(-m) * (1.0 + m * _phi1(abs(a - b)))


@njit(cache=True, nogil=True, error_model="numpy")
def _slope(a, b):
    c = b - a
    z = abs(c)
    p2 = _phi2(z)
    if c >= 0:
        return b * np.exp(-a) * p2
    if z >= 1.0:
        psi = (-np.expm1(-z) - z * np.exp(-z)) / (z * z)
    else:
        psi = _phi1(z) - p2
    return b * np.exp(-b) * psi


@njit(cache=True, nogil=True, error_model="numpy")
def _down_limit(mu_u, mu_d, th_u, th_d, c_d):
    if th_d <= th_u:
        return mu_d / (th_d * c_d)
    return (mu_d / c_d - (th_d - th_u) * mu_u / th_u) / th_u


@njit(cache=True, nogil=True, error_model="numpy")
def _min_of_max(e_a, k1, e_b, k2, h):
    u1 = np.isfinite(e_a) and np.isfinite(k1)
    u2 = np.isfinite(e_b) and np.isfinite(k2)
    if not (u1 or u2):
        return -np.inf
    if not u1:
        return e_b + min(0.0, k2 * h)
    if not u2:
        return e_a + min(0.0, k1 * h)
    out = min(max(e_a, e_b + k2 * h), max(e_a + k1 * h, e_b))
    den = k1 + k2
    if den != 0.0:
        s = (e_b + k2 * h - e_a) / den
        if 0.0 < s < h:
            out = min(out, e_a + k1 * s)
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def interval_bounds(xa, xb, mua, mub, mda, mdb, sua, sda, sub, sdb, d, th_u, th_d, c_d,
                    lam, second_order, margin, best, out):
    """``out[i, j]`` = the lower bound of the least loss on interval (i, j): the corner,
    raised by the second-order bound where it applies; +inf where the interval is
    infeasible throughout. Rows are loops (per-row parameters), columns intervals.

    Where the corner is already at or above ``best[i]`` (an achieved loss of row i) the
    second-order bound is not computed: the interval cannot hold a better split, and the
    corner is a valid bound (the least over the intervals is then set by others)."""
    p, k = xa.shape
    for i in range(p):
        need_u = th_u[i] * lam[i]
        need_d = c_d[i] * th_d[i] * lam[i]
        di = d[i]
        for j in range(k):
            ma, mb, da, db = mua[i, j], mub[i, j], mda[i, j], mdb[i, j]
            mu_min = ma if ma >= need_u else 0.0
            if not (mb > 0 and da > 0 and mb / th_u[i] >= lam[i]
                    and _down_limit(mu_min, da, th_u[i], th_d[i], c_d[i]) >= lam[i]):
                out[i, j] = np.inf
                continue
            lb = _loss(mb, da, di)
            if second_order and lb < best[i]:
                a0 = di * max(ma, need_u)
                a1 = di * mb
                b0 = di * max(db, need_d)
                b1 = di * da
                if (a1 >= a0 and b1 >= b0 and a0 > 0 and b0 > 0 and np.isfinite(a1)
                        and np.isfinite(b1)):
                    r_b = b1 / b0
                    r_a = a1 / a0
                    ga_min = _slope(a1, b0) * min(1.0, r_b * np.exp(-(b1 - b0)))
                    ga_max = _slope(a0, b0) * r_b
                    gb_min = _slope(b1, a0) * min(1.0, r_a * np.exp(-(a1 - a0)))
                    gb_max = _slope(b0, a0) * r_a
                    e_a = np.nan
                    k1 = np.nan
                    if ma >= need_u and da >= need_d:
                        e_a = _loss(ma, da, di)
                        k1 = di * (gb_min * (-sda[i, j]) - ga_max * sua[i, j])
                    e_b = np.nan
                    k2 = np.nan
                    if mb >= need_u and db >= need_d:
                        e_b = _loss(mb, db, di)
                        k2 = di * (ga_min * sub[i, j] - gb_max * (-sdb[i, j]))
                    lb2 = _min_of_max(e_a, k1, e_b, k2, xb[i, j] - xa[i, j])
                    if np.isfinite(lb2):
                        lb = max(lb, lb2 * (1.0 - margin))
            out[i, j] = lb
    return out
