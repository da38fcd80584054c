r"""Exact effective-capacity kernel of Theorem 1: ``ln E[(1 + gamma^2/x)^(-a)]``.

For ``gamma^2 ~ Exp(mean 1)``, ``a > 0`` and ``x > 0``

.. math::

    \mathcal{L}(a, x) = \ln E\big[(1 + \gamma^2/x)^{-a}\big]
        = \ln\big(x e^{x} E_a(x)\big) = a \ln x + \ln U(a, a, x),

with ``E_a(x) = x^{a-1} Gamma(1-a, x) = int_1^inf e^{-xt} t^{-a} dt`` (DLMF 8.19.1,
8.19.3) and ``Gamma(1-a, x) = e^{-x} U(a, a, x)`` (DLMF sections 8.5 and 13.6).
This is the exact content of the paper's ``expectationEC``/``gammaFunc``, before the
replacement ``E_a(x) ~ E_a(0)`` (see "Notes" in :func:`log_rayleigh_attenuation`).
:mod:`csc_analysis.model.links` uses ``C = -L(theta W/ln 2, 1/(SNR beta)) / theta``.

Method per region (``z = a + x``; every branch is vectorised with masks, no quadrature):

* ``z >= 100``: uniform large-order expansion DLMF 8.20.6 (with 8.20.4 for ``A_k``),
  rewritten in ``mu = x/z``, ``nu = a/z``:
  ``x e^x E_a(x) = (x/z) [1 + nu sum_k B_k(mu) / z^k]`` with
  ``B_k(mu) = A_k(lambda)/(1+lambda)^(k-1)``, ``lambda = x/a``. The terms are bounded
  uniformly in ``mu`` in ``[0, 1]``, so the same formula also covers small ``a`` with
  large ``x``. The number of terms (1 to 11) is chosen per ``z`` tier so that the first
  neglected term is below 1e-17 (``_ASYMPTOTIC_TIERS``). This is the paper's regime.
* ``z < 100``, ``x <= 1``: the power series DLMF 8.19.10. With ``n = rint(a)``,
  ``eps = a - n``, ``m = n - 1``, the ``Gamma(1-a)`` term and the ``k = m`` term (both
  ``~ 1/eps``) are combined exactly as ``(-1)^m x^m/m! (1 - g)/eps`` with
  ``ln g = ln Gamma(1-eps) + eps ln x - sum_{i<=m} ln(1 + eps/i)``, evaluated as a
  power series in ``eps`` (coefficients from ``zeta``/``digamma``) and ``exprel``;
  at ``eps = 0`` this is DLMF 8.19.8 (``psi(n) - ln x``). For ``a < 1/2`` the series is
  rearranged (``1/(k+1-a) = 1/(k+1) + a/((k+1)(k+1-a))``, ``sum (-x)^j/j! = e^-x``) so that
  ``E - 1`` is computed directly: the log keeps full *relative* accuracy as ``a -> 0``.
* ``z < 100``, ``x > 1``: the continued fraction DLMF 8.19.17 in its even (contracted)
  form, by the modified Lentz algorithm (DLMF section 3.10(iii)), evaluated from its second
  level so that ``ln E = -log1p(a (1 - F) / x)`` keeps relative accuracy for small
  ``a/x``. At most ~100 iterations (converged elements are dropped as they finish).

Accuracy (measured against mpmath at 50 digits, ``tests/test_special.py`` and ~4,500
further points: random with a in [1e-8, 1e6], x in [1e-12, 2e3], a third of them near
integers, plus region edges, x down to 1e-300): ``|error| <= 2e-15 (|L| + 1)`` and
relative error of ``L`` itself ``<= 4e-15``. ``scipy.special.hyperu(a, a, x)`` is *not*
used: it returns NaN for ``a >= 30`` at ``x <= 1`` and has ~5e-10 relative error at
``x = 10``. (mpmath's ``expint`` itself fails at e.g. ``a = 3e3, x = 1e3``.)

Speed, measured: 1e6 points with a log-uniform in [2.9e3, 8.7e4] and x in [5e-4, 1e-3]
(Table II: theta = 0.02..0.04 1/bit, W = 1e5..1.5e6 Hz, SNR = 30..33 dB): 0.12 s on one
core (Intel Xeon, numpy 2.4); 1e6 points log-uniform over a in [1e-3, 1e6] and x in
[1e-6, 1e3]: 0.37 s (same command with those ranges). Command::

    /work/venv/bin/python -m timeit -n 3 -r 5 -s "import numpy as np; \
        from csc_analysis.model.special import log_rayleigh_attenuation as f; \
        r = np.random.default_rng(0); \
        a = 10**r.uniform(np.log10(2.9e3), np.log10(8.7e4), 10**6); \
        x = 10**r.uniform(np.log10(5e-4), -3, 10**6)" "f(a, x)"

References
----------
NIST Digital Library of Mathematical Functions, https://dlmf.nist.gov: sections 8.19
(generalized exponential integral), 8.20(ii) (large order), 3.10(iii) (continued
fractions), 5.7(i) (``ln Gamma`` series), 25.11 (Hurwitz zeta).
"""

from __future__ import annotations

from math import comb

import numpy as np
from scipy.special import digamma, exprel, gammaln, zeta

__all__ = ["log_rayleigh_attenuation"]

# --------------------------------------------------------------------------- constants
_ASYMPTOTIC_MIN = 100.0  # use DLMF 8.20.6 where a + x >= this
# (lower edge of a + x, number of terms K): max_mu |nu B_{K+1}| / z^(K+1) < 1e-17.
_ASYMPTOTIC_TIERS = ((1e11, 1), (1e7, 2), (1e5, 3), (1e4, 4), (1e3, 6), (_ASYMPTOTIC_MIN, 11))
_SERIES_XMAX = 1.0  # power series for x <= this (and a + x < _ASYMPTOTIC_MIN)
_SERIES_MAX_TERMS = 40
_SERIES_TOL = 1e-18  # stop when max x^k/k! < this (the tail is < 4x this, relative)
_EPS_TERMS = 56  # power series in eps, |eps| <= 1/2: 2 (1/2)^55 / 56 < 1e-18
_CF_MAX_ITER = 2000
_CF_TOL = 4e-16


def _a_polynomials(kmax: int) -> list[list[int]]:
    """Integer coefficients (ascending powers of lambda) of ``A_0 .. A_kmax`` (DLMF 8.20.4)."""
    polys = [[1]]
    for k in range(kmax):
        c = polys[-1]
        new = [0] * (len(c) + 1)
        for j, cj in enumerate(c):
            # (1 - 2 k lambda) A_k + lambda (lambda + 1) A_k'
            new[j] += cj + j * cj
            new[j + 1] += -2 * k * cj + j * cj
        while len(new) > 1 and new[-1] == 0:
            new.pop()
        polys.append(new)
    return polys


def _b_polynomials(kmax: int) -> list[np.ndarray]:
    """``B_k(mu) = A_k(lambda) / (1 + lambda)^(k-1)`` with ``mu = lambda / (1 + lambda)``.

    Returned as float coefficient arrays, highest power of ``mu`` first (for Horner);
    ``B_0 = 1``. Exact integer arithmetic, then one rounding per coefficient.
    """
    a_polys = _a_polynomials(kmax)
    out = [np.array([1.0])]
    for k in range(1, kmax + 1):
        deg = k - 1
        coef = [0] * (deg + 1)
        for j, cj in enumerate(a_polys[k]):
            # lambda^j / (1+lambda)^deg = mu^j (1 - mu)^(deg - j)
            for i in range(deg - j + 1):
                coef[j + i] += cj * comb(deg - j, i) * (-1) ** i
        out.append(np.array(coef[::-1], dtype=float))
    return out


def _eps_coefficients(mmax: int = 100, jmax: int = _EPS_TERMS) -> np.ndarray:
    """``c[m, j-1]`` with ``ln g / eps - ln x = sum_j c[m, j-1] eps^(j-1)`` (see module doc).

    ``ln Gamma(1-eps) = gamma eps + sum_{j>=2} zeta(j) eps^j / j`` (DLMF 5.7(i)) and
    ``sum_{i<=m} ln(1 + eps/i) = sum_j (-1)^(j-1) H_m^(j) eps^j / j`` with
    ``H_m^(j) = zeta(j) - zeta(j, m+1)``; hence ``c_1 = -psi(m+1)`` and, for ``j >= 2``,
    ``c_j = zeta(j, m+1)/j`` (odd ``j``), ``(2 zeta(j) - zeta(j, m+1))/j`` (even ``j``).
    """
    m1 = np.arange(1, mmax + 2, dtype=float)
    c = np.empty((mmax + 1, jmax))
    c[:, 0] = -digamma(m1)
    for j in range(2, jmax + 1):
        hurwitz = zeta(float(j), m1)
        c[:, j - 1] = (hurwitz if j % 2 else 2.0 * zeta(float(j)) - hurwitz) / j
    return c


_B = _b_polynomials(max(k for _, k in _ASYMPTOTIC_TIERS))
_C_EPS = _eps_coefficients()


# --------------------------------------------------------------------------- regions
def _horner(coefs: np.ndarray, t: np.ndarray) -> np.ndarray:
    r = np.full_like(t, coefs[0])
    for c in coefs[1:]:
        r = r * t + c
    return r


def _asymptotic(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """DLMF 8.20.6 in the variables ``z = a + x``, ``mu = x/z``, ``nu = a/z`` (a + x >= 100)."""
    r = a / x
    mu = 1.0 / (1.0 + r)
    nu = 1.0 / (1.0 + x / a)
    z = a + x
    t = 1.0 / z
    # ln(z / x) = ln(1 + a/x); only a/x beyond the float range needs the split form
    log_zx = np.log1p(r)
    wide = ~np.isfinite(log_zx) & np.isfinite(a)
    if wide.any():
        log_zx[wide] = np.log(a[wide]) - np.log(x[wide])
    out = np.empty_like(a)
    left = np.ones(a.shape, dtype=bool)
    for lo, kk in _ASYMPTOTIC_TIERS:
        sel = left & (z >= lo)
        left &= ~sel
        if not sel.any():
            continue
        mu_s, t_s = mu[sel], t[sel]
        s = _horner(_B[kk], mu_s)
        for k in range(kk - 1, 0, -1):
            s = s * t_s + _horner(_B[k], mu_s)
        out[sel] = np.log1p(s * t_s * nu[sel]) - log_zx[sel]
    return out


def _series(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """DLMF 8.19.10 / 8.19.8 with the pole pair combined exactly (x <= 1, a + x < 100)."""
    n = np.rint(a)
    eps = a - n
    m = np.maximum(n - 1.0, 0.0).astype(np.intp)
    lx = np.log(x)
    poly = _C_EPS[m, _EPS_TERMS - 1]
    for j in range(_EPS_TERMS - 2, -1, -1):
        poly = poly * eps + _C_EPS[m, j]
    q = lx + poly  # eps q = ln[Gamma(1-eps) x^eps m!/Gamma(m+1+eps)]

    xmax = float(x.max())
    nterms, pk = 1, 1.0
    while nterms < _SERIES_MAX_TERMS and pk >= _SERIES_TOL:
        pk *= xmax / nterms
        nterms += 1

    out = np.empty_like(a)
    small = n == 0  # 0 < a < 1/2: no pole; write E - 1 = e^x [expm1(a q) - a x S']
    if small.any():
        aa, xx, qq = a[small], x[small], q[small]
        u = aa * qq  # ln Gamma(1-a) + a ln x
        sp = np.zeros_like(aa)
        p = np.ones_like(aa)
        for k in range(nterms):
            if k:
                p = p * (-xx) / k
            sp = sp + p / ((k + 1) * (k + 1 - aa))
        axs = aa * xx * sp
        y = np.exp(xx) * (np.expm1(u) - axs)  # E - 1
        res = np.log1p(y)
        far = y < -0.5  # E < 1/2: take the log of x E_a(x) itself, no 1 + y rounding
        if far.any():
            s = np.exp(u[far]) + np.expm1(-xx[far]) - axs[far]
            res[far] = np.log(s) + xx[far]
        out[small] = res
    big = ~small
    if big.any():
        aa, xx, ee, qq, lxx, mm = a[big], x[big], eps[big], q[big], lx[big], m[big]
        s = np.zeros_like(aa)
        p = xx.copy()  # x^(k+1)/k!
        for k in range(nterms):
            if k:
                p = p * xx / k
            den = np.where(mm == k, np.inf, (k + 1) - aa)  # k = m is in the pole pair
            s = s + (p / den if k % 2 else -p / den)
        h = -qq * exprel(ee * qq)  # (1 - g)/eps, -> psi(m+1) - ln x as eps -> 0
        m1 = mm + 1.0
        sign = np.where(mm % 2 == 0, 1.0, -1.0)
        s = s + sign * np.exp(m1 * lxx - gammaln(m1)) * h
        out[big] = np.log(s) + xx
    return out


def _continued_fraction(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """DLMF 8.19.17, even form ``e^x E_a(x) = 1/(x+a- a F)``, ``F`` by modified Lentz."""
    f_tail = np.empty_like(a)
    idx = np.arange(a.size)
    aa = a
    b = x + a + 2.0
    d = 1.0 / b
    c = np.full_like(a, 1e300)
    f = d.copy()
    for i in range(2, _CF_MAX_ITER):
        an = -i * (aa - 1.0 + i)
        b = b + 2.0
        d = 1.0 / (an * d + b)
        c = b + an / c
        delta = c * d
        f = f * delta
        done = np.abs(delta - 1.0) < _CF_TOL
        if done.any():
            f_tail[idx[done]] = f[done]
            keep = ~done
            idx, aa, b, c, d, f = idx[keep], aa[keep], b[keep], c[keep], d[keep], f[keep]
            if idx.size == 0:
                break
    if idx.size:
        f_tail[idx] = f
    # E = x e^x E_a(x) = 1 / (1 + a (1 - F) / x)
    return -np.log1p(a * (1.0 - f_tail) / x)


# --------------------------------------------------------------------------- public
def log_rayleigh_attenuation(a, x) -> np.ndarray:
    r"""``ln E[(1 + gamma^2 / x)^(-a)]`` for ``gamma^2 ~ Exp(mean 1)``.

    Equals ``ln(x e^x E_a(x)) = a ln x + ln U(a, a, x)``, with ``E_a`` the generalized
    exponential integral (DLMF 8.19.3) and ``U`` Tricomi's function. It is the log of
    ``E[exp(-theta R)]`` in the paper's ``expectationEC``/``gammaFunc`` with
    ``a = theta W / ln 2`` and ``x = 1/(SNR beta)``, evaluated without approximation.

    Parameters
    ----------
    a : array_like
        Order ``a > 0`` (any size; tested up to 1e8).
    x : array_like
        Argument ``x > 0`` (tested from 1e-300 to 1e5). Broadcasts with ``a``.

    Returns
    -------
    numpy.ndarray
        float64 array of the broadcast shape (0-d for scalar input), ``<= 0``. Not
        validated: callers check ``a > 0`` and ``x > 0`` (NaN in gives NaN out;
        ``x = inf`` gives 0, ``a = inf`` gives ``-inf``).

    Notes
    -----
    Regions (``z = a + x``): ``z >= 100`` the uniform large-order expansion DLMF 8.20.6
    (coefficients DLMF 8.20.4); ``z < 100, x <= 1`` the power series DLMF 8.19.10 with its
    removable singularity at integer ``a`` resolved exactly (limit DLMF 8.19.8);
    ``z < 100, x > 1`` the continued fraction DLMF 8.19.17 (modified Lentz, DLMF 3.10(iii)).
    See the module docstring for the formulas, the accuracy and the measured speed.
    Measured error ``<= 2e-15 (|L| + 1)`` and ``<= 4e-15`` relative, against mpmath.

    For ``a > 1`` and ``x -> 0``, ``L -> ln(x/(a-1)) + x + ...`` (DLMF 8.19.6,
    ``E_a(0) = 1/(a-1)``; the paper's "``E_p(0) = 1/(1-p)``" has the sign reversed, its
    ``gammaFunc`` uses the correct ``-1/(1-a)``). For large ``a``,
    ``L = ln(x/(x+a)) + a/(a+x)^2 + O(z^-2)``; replacing ``E_a(x)`` by ``E_a(0)``
    overstates ``L`` by ``x (1 + 1/a) + O(a^-2)`` (1e-3 at Table II's ``x ~ 1e-3``).

    Examples
    --------
    >>> round(float(log_rayleigh_attenuation(1.0, 1.0)), 12)  # ln(e E_1(1)) = -0.51693195900204561
    -0.516931959002
    """
    a, x = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(x, dtype=float))
    shape = a.shape
    a = a.ravel()
    x = x.ravel()
    out = np.full(a.shape, np.nan)
    with np.errstate(all="ignore"):
        z = a + x
        asym = z >= _ASYMPTOTIC_MIN
        low = z < _ASYMPTOTIC_MIN  # excludes NaN
        ser = low & (x <= _SERIES_XMAX)
        cfr = low & (x > _SERIES_XMAX)
        if asym.any():
            out[asym] = _asymptotic(a[asym], x[asym])
        if ser.any():
            out[ser] = _series(a[ser], x[ser])
        if cfr.any():
            out[cfr] = _continued_fraction(a[cfr], x[cfr])
        np.minimum(out, 0.0, out=out)  # E <= 1; removes a last-ulp excursion above 0
    return out.reshape(shape)
