"""The exact capacity's large-order branch, compiled (Numba), for the fleet's many splits.

:func:`csc_analysis.model.special.log_rayleigh_attenuation` evaluates ``L(a, x) = ln(x e^x
E_a(x))`` with masks over whole arrays; a fleet's split brackets ask for it at millions of
points, nearly all with ``a + x >= 100`` (a few kHz and up at Table II's theta), where it
uses the uniform large-order expansion DLMF 8.20.6. :func:`log_attenuation` computes that
branch point by point in one compiled loop -- the same formula, the same coefficients
(``model.special._B``) and the same number of terms per tier (``_ASYMPTOTIC_TIERS``) --
and the continued fraction DLMF 8.19.17 (``a + x < 100``, ``x > 1``: low SNR at a few
hundred hertz) with the reference's recurrence and stopping rule; the power series region
(``x <= 1``) goes to the reference itself. The results equal the reference's bit for bit
(``tests/test_fleet_edge.py``). Each point's value
depends on that point alone (no array-wide choice), so a loop's curve does not depend on
the other loops of its chunk.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..model.special import (
    _ASYMPTOTIC_MIN,
    _ASYMPTOTIC_TIERS,
    _B,
    _CF_MAX_ITER,
    _CF_TOL,
    _SERIES_XMAX,
    log_rayleigh_attenuation,
)

_KMAX = max(k for _, k in _ASYMPTOTIC_TIERS)
#: B_k coefficients (highest power first), row k zero-padded on the left to a common width
_COEF = np.zeros((_KMAX + 1, max(c.size for c in _B)))
for _k, _c in enumerate(_B):
    _COEF[_k, :_c.size] = _c
_LEN = np.array([c.size for c in _B], dtype=np.int64)
_TIER_LO = np.array([lo for lo, _ in _ASYMPTOTIC_TIERS])
_TIER_K = np.array([k for _, k in _ASYMPTOTIC_TIERS], dtype=np.int64)


@njit(cache=True, nogil=True, error_model="numpy")
def _horner(coef, length, k, t):
    r = coef[k, 0]
    for j in range(1, length[k]):
        r = r * t + coef[k, j]
    return r


@njit(cache=True, nogil=True, error_model="numpy")
def _asymptotic_loop(a, x, out, coef, length, tier_lo, tier_k):
    for i in range(a.size):
        ai, xi = a[i], x[i]
        r = ai / xi
        mu = 1.0 / (1.0 + r)
        nu = 1.0 / (1.0 + xi / ai)
        z = ai + xi
        t = 1.0 / z
        log_zx = np.log1p(r)
        if not np.isfinite(log_zx) and np.isfinite(ai):
            log_zx = np.log(ai) - np.log(xi)
        kk = tier_k[tier_k.size - 1]
        for j in range(tier_lo.size):
            if z >= tier_lo[j]:
                kk = tier_k[j]
                break
        s = _horner(coef, length, kk, mu)
        for k in range(kk - 1, 0, -1):
            s = s * t + _horner(coef, length, k, mu)
        v = np.log1p(s * t * nu) - log_zx
        out[i] = v if v < 0.0 else 0.0


@njit(cache=True, nogil=True, error_model="numpy")
def _continued_fraction_loop(a, x, out, max_iter, tol):
    """DLMF 8.19.17 by modified Lentz, point by point: the reference's recurrence and stop
    rule (``model.special._continued_fraction``) for each element on its own."""
    for j in range(a.size):
        aa, xx = a[j], x[j]
        b = xx + aa + 2.0
        d = 1.0 / b
        c = 1e300
        f = d
        for i in range(2, max_iter):
            an = -i * (aa - 1.0 + i)
            b = b + 2.0
            d = 1.0 / (an * d + b)
            c = b + an / c
            delta = c * d
            f = f * delta
            if np.abs(delta - 1.0) < tol:
                break
        v = -np.log1p(aa * (1.0 - f) / xx)
        out[j] = v if v < 0.0 else 0.0


def log_attenuation(a, x) -> np.ndarray:
    """``L(a, x)`` for 1-D float arrays ``a > 0``, ``x > 0`` (module docstring)."""
    a = np.ascontiguousarray(a, dtype=float)
    x = np.ascontiguousarray(x, dtype=float)
    out = np.empty(a.shape)
    big = (a + x) >= _ASYMPTOTIC_MIN
    if big.all():
        _asymptotic_loop(a, x, out, _COEF, _LEN, _TIER_LO, _TIER_K)
        return out
    if big.any():
        o = np.empty(int(big.sum()))
        _asymptotic_loop(a[big], x[big], o, _COEF, _LEN, _TIER_LO, _TIER_K)
        out[big] = o
    cf = ~big & (x > _SERIES_XMAX)
    if cf.any():
        o = np.empty(int(cf.sum()))
        _continued_fraction_loop(a[cf], x[cf], o, _CF_MAX_ITER, _CF_TOL)
        out[cf] = o
    small = ~big & ~cf
    if not small.any():
        return out
    # the reference's power series takes its number of terms from the largest x of the
    # batch; the companion point (50, 1) fixes it at the most any x of that region needs
    out[small] = log_rayleigh_attenuation(np.append(a[small], 50.0),
                                          np.append(x[small], 1.0))[:-1]
    return out
