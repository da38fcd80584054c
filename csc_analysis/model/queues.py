"""Theorems 2 and 3: the uplink/downlink tandem queue.

Each queue's delay is exponential, ``D_i ~ Exp(mu_i)`` with ``mu_i = theta_i C_i``
(``singleQueueDelay``); the closed-loop delay is ``D_c = D_u + D_d`` (hypoexponential), a
command is lost when ``D_c > D_c,max``.

Theorem 2 (``epsiloncAndDc``): ``epsilon_c = P(D_c > D_c,max)`` (``epsilon_cResult``) and
``E[D_c | D_c < D_c,max]`` (``EDc``). Both printed forms are correct but have a removable
singularity at ``mu_u = mu_d`` (0/0), and lose all accuracy near it; at Table II the
singular split (about W_u = 1.2 MHz, W_d = 0.3 MHz) lies inside the budget. The ``derived``
variant uses forms that are exact and stable everywhere:

* with ``a = mu_u D``, ``b = mu_d D``, ``m = min(a, b)``, ``h = |a - b|`` and
  ``phi(h) = (1 - e^{-h}) / h`` (``phi(0) = 1``), ``epsilon_c = e^{-m} (1 + m phi(h))``;
* by the Hermite-Genocchi formula, ``P(D_c < D) = a b f[0, a, b]`` and
  ``E[D_c; D_c < D] = D a b (f[0,a,b] + f[0,0,a,b])`` with ``f(x) = e^{-x}`` and ``f[...]``
  its divided differences, so ``E[D_c | D_c < D] = D (1 + f[0,0,a,b] / f[0,a,b])``; the
  divided differences come from their Taylor series when ``max(a, b) < 1`` and from
  cancellation-free closed forms otherwise.

Theorem 3 (``arrivalRateLimit``): the largest uplink arrival rate both queues sustain, from
``DepRateUp`` (departure rate of the uplink, [TandemQ, Eq. 10]), ``lambdaD`` and ``EAleEC``.
See ``derivations/theorem2_tandem_queue.py`` and ``derivations/theorem3_arrival_limit.py``.
"""

from __future__ import annotations

import numpy as np

from ..validation import check_positive
from ..variants import check_variant, closed_form
from .links import LN2, LinkParams, _capacity_closed_form, _capacity_exact, check_closed_form_domain

_SERIES_TERMS = 24  # Taylor terms for max(a, b) < 1: the remainder is below 1/26! ~ 2.5e-27


def _phi1(z):
    """``(1 - e^{-z}) / z`` for z >= 0, stable at 0 (value 1)."""
    z = np.asarray(z, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = -np.expm1(-z) / z
    return np.where(z < 1e-300, 1.0, out)


def _phi2(z):
    """``(e^{-z} - 1 + z) / z^2`` for z >= 0 (value 1/2 at 0), by series below 1."""
    z = np.asarray(z, dtype=float)
    shape = z.shape
    z = z.ravel()
    small = z < 1.0
    zl = np.where(small, 1.0, z)
    out = (np.expm1(-zl) + zl) / (zl * zl)
    if small.any():  # the series only where it is used
        zs = z[small]
        series = np.zeros_like(zs)
        term = np.full_like(zs, 0.5)  # (-z)^k / (k+2)!
        for k in range(_SERIES_TERMS):
            series += term
            term *= -zs / (k + 3)
        out[small] = series
    return out.reshape(shape)


def _divided_differences_series(sa, sb):
    """Taylor series of ``(f[0,a,b], f[0,0,a,b])``, f = e^{-x}, for max(a, b) < 1:
    ``f[0,a,b] = sum_k (-1)^k h_k(a,b) / (k+2)!``, ``f[0,0,a,b] = -sum_k (-1)^k h_k/(k+3)!``
    with ``h_k(a, b) = sum_{i+j=k} a^i b^j`` the complete homogeneous polynomial."""
    hk = np.ones_like(sa)
    apow = np.ones_like(sa)
    fact2 = 2.0  # (k+2)!
    fact3 = 6.0  # (k+3)!
    e2s = np.zeros_like(sa)
    e3s = np.zeros_like(sa)
    sign = 1.0
    for k in range(_SERIES_TERMS):
        e2s += sign * hk / fact2
        e3s -= sign * hk / fact3
        apow = apow * sa
        hk = sb * hk + apow
        sign = -sign
        fact2 *= k + 3
        fact3 *= k + 4
    return e2s, e3s


def _divided_differences(a, b):
    """Return ``(f[0,a,b], f[0,0,a,b])`` for ``f(x) = e^{-x}``, a, b >= 0, stable.

    ``f[0,a,b] > 0`` and ``f[0,0,a,b] < 0`` everywhere. Closed forms where max(a, b) >= 1
    (no cancellation there, see the derivation); the Taylor series, on that subset only,
    elsewhere.
    """
    a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    shape = a.shape
    a, b = a.ravel(), b.ravel()
    m = np.minimum(a, b)
    big = np.maximum(a, b)
    small = big < 1.0
    bl = np.where(small, 1.0, big)
    ml = np.where(small, 0.0, m)
    hl = np.where(small, 0.0, big - m)
    e2 = (_phi1(ml) - np.exp(-ml) * _phi1(hl)) / bl
    e3 = (e2 - _phi2(ml)) / bl
    if small.any():
        e2[small], e3[small] = _divided_differences_series(a[small], b[small])
    return e2.reshape(shape), e3.reshape(shape)


def _packet_loss_derived(mu_u, mu_d, d_max_s):
    a = np.asarray(mu_u) * np.asarray(d_max_s)
    b = np.asarray(mu_d) * np.asarray(d_max_s)
    m = np.minimum(a, b)
    h = np.abs(a - b)
    return np.exp(-m) * (1.0 + m * _phi1(h))


def _packet_loss_printed(mu_u, mu_d, d_max_s):
    mu_u = np.asarray(mu_u, dtype=float)
    mu_d = np.asarray(mu_d, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (np.exp(-d_max_s * mu_d) * mu_u - np.exp(-d_max_s * mu_u) * mu_d) / (mu_u - mu_d)


def _mean_delay_derived(mu_u, mu_d, d_max_s):
    d = np.asarray(d_max_s, dtype=float)
    e2, e3 = _divided_differences(np.asarray(mu_u) * d, np.asarray(mu_d) * d)
    return d * (1.0 + e3 / e2)


def _mean_delay_printed(mu_u, mu_d, d_max_s):
    u = np.asarray(mu_u, dtype=float)
    v = np.asarray(mu_d, dtype=float)
    d = np.asarray(d_max_s, dtype=float)
    eu = np.exp(-d * u)
    ev = np.exp(-d * v)
    with np.errstate(invalid="ignore", divide="ignore"):
        num = u**2 - v**2 + eu * v**2 * (1 + d * u) - ev * u**2 * (1 + d * v)
        den = u * v * (u - v + eu * v - ev * u)
        return num / den


def _check_rates(mu_u, mu_d, d_max_s):
    return (check_positive("mu_u", mu_u, "1/s"), check_positive("mu_d", mu_d, "1/s"),
            check_positive("d_max_s", d_max_s, "s"))


def packet_loss(mu_u, mu_d, d_max_s, variant: str = "derived") -> np.ndarray:
    """Packet loss ``epsilon_c = P(D_u + D_d > D_c,max)`` of Theorem 2 (``epsilon_cResult``).

    .. math::

        \\epsilon_c = \\frac{e^{-D\\mu_d}\\mu_u - e^{-D\\mu_u}\\mu_d}{\\mu_u - \\mu_d}
                    = e^{-m}\\,(1 + m\\,\\varphi(h)),

    ``m = D min(mu_u, mu_d)``, ``h = D |mu_u - mu_d|``, ``phi(h) = (1 - e^{-h})/h``.

    Parameters
    ----------
    mu_u, mu_d : delay rates [1/s], > 0 (``mu_i = theta_i C_i``); arrays broadcast.
    d_max_s : loss threshold D_c,max [s], > 0.
    variant : ``"printed"`` (as typeset; NaN at mu_u = mu_d, inaccurate near it) or
        ``"derived"`` / ``"exact"`` (the stable form; exact under the model).

    Examples
    --------
    At equal rates the printed form is 0/0; the stable form gives the Erlang-2 tail
    ``e^(-m) (1 + m)``, here ``m = D mu = 1``:

    >>> import math
    >>> from csc_analysis.model.queues import packet_loss
    >>> math.isclose(float(packet_loss(10.0, 10.0, 0.1)), 2 * math.exp(-1), rel_tol=1e-14)
    True
    >>> float(packet_loss(10.0, 10.0, 0.1, variant="printed"))
    nan
    """
    v = closed_form(variant)
    mu_u, mu_d, d = _check_rates(mu_u, mu_d, d_max_s)
    if v == "printed":
        return _packet_loss_printed(mu_u, mu_d, d)
    return _packet_loss_derived(mu_u, mu_d, d)


def mean_delivered_delay(mu_u, mu_d, d_max_s, variant: str = "derived") -> np.ndarray:
    """``E[D_c | D_c < D_c,max]`` of Theorem 2 (``EDc``) [s].

    The printed form (``EDc``) equals the derived one wherever it is defined; ``derived``
    evaluates ``D (1 + f[0,0,a,b] / f[0,a,b])``, ``a = mu_u D``, ``b = mu_d D``,
    ``f = exp(-x)``, which is stable at and near ``mu_u = mu_d`` and for small or large
    ``mu D``.
    """
    v = closed_form(variant)
    mu_u, mu_d, d = _check_rates(mu_u, mu_d, d_max_s)
    if v == "printed":
        return _mean_delay_printed(mu_u, mu_d, d)
    return _mean_delay_derived(mu_u, mu_d, d)


def delay_survival(x_s, mu_u, mu_d) -> np.ndarray:
    """``P(D_c > x)`` for ``D_c = D_u + D_d`` at any threshold(s) ``x_s`` [s] (stable form)."""
    x = check_positive("x_s", x_s, "s")
    mu_u = check_positive("mu_u", mu_u, "1/s")
    mu_d = check_positive("mu_d", mu_d, "1/s")
    return _packet_loss_derived(mu_u, mu_d, x)


# --------------------------------------------------------------------------- Theorem 3


def _uplink_departure_rate(lambda_u, capacity_u, theta_u, theta_d):
    """``L_u`` of ``DepRateUp``: lambda_u if theta_d <= theta_u, else
    ((theta_d - theta_u) C_u + lambda_u theta_u) / theta_d."""
    return np.where(theta_d <= theta_u, lambda_u,
                    ((theta_d - theta_u) * capacity_u + lambda_u * theta_u) / theta_d)


def uplink_departure_rate(lambda_u, capacity_u, theta_u, theta_d) -> np.ndarray:
    """Departure rate of the uplink queue ``L_u`` (``DepRateUp``) [bit/s]."""
    return _uplink_departure_rate(check_positive("lambda_u", lambda_u, "bit/s"),
                                  check_positive("capacity_u", capacity_u, "bit/s"),
                                  check_positive("theta_u", theta_u, "1/bit"),
                                  check_positive("theta_d", theta_d, "1/bit"))


def downlink_arrival_rate(lambda_u, capacity_u, theta_u, theta_d, c_d) -> np.ndarray:
    """``lambda_d = c_d L_u`` (``lambdaD``, ``lambdaDLong``) [bit/s]."""
    return check_positive("c_d", c_d) * uplink_departure_rate(lambda_u, capacity_u,
                                                              theta_u, theta_d)


def _arrival_limit_from_capacities(c_u, c_d_cap, theta_u, theta_d, c_d):
    """Derived Theorem 3 from the two effective capacities (any capacity variant).

    ``EAleEC`` on both queues with ``lambda_d = c_d L_u``: lambda_u <= C_u and
    c_d L_u(lambda_u) <= C_d. For theta_d <= theta_u: lambda_u <= C_d / c_d. For
    theta_d > theta_u, solving c_d((theta_d-theta_u) C_u + lambda_u theta_u)/theta_d <= C_d:
    lambda_u <= (theta_d C_d / c_d - (theta_d - theta_u) C_u) / theta_u.
    """
    down = np.where(theta_d <= theta_u, c_d_cap / c_d,
                    (theta_d * c_d_cap / c_d - (theta_d - theta_u) * c_u) / theta_u)
    return np.minimum(c_u, down)


def _arrival_limit_printed(w_u, w_d, up: LinkParams, down: LinkParams, c_d):
    """``lambdaIneq1`` (theta_u >= theta_d) and ``lambdaIneq2`` (theta_u < theta_d) as typeset."""
    tu, td = np.asarray(up.theta, float), np.asarray(down.theta, float)
    su = np.asarray(up.snr_linear, float) * np.asarray(up.beta, float)
    sd = np.asarray(down.snr_linear, float) * np.asarray(down.beta, float)
    c_u = _capacity_closed_form(w_u, up, "printed")
    ad_minus = w_d * td / LN2 - 1.0
    with np.errstate(invalid="ignore", divide="ignore"):
        first_down = np.log(sd * ad_minus) / (c_d * td) - 1.0 / sd  # lambdaIneq1
        # lambdaIneq2 (log of the printed product; the ln of W_u (theta_d - theta_u)/ln2 is
        # NaN where theta_u >= theta_d, a branch np.where then discards)
        second_down = (np.log(sd * (w_d * td / LN2)) + c_d * np.log(su)
                       + c_d * np.log(w_u * (td - tu) / LN2)) / (c_d * tu)
    return np.minimum(c_u, np.where(tu < td, second_down, first_down))


def arrival_rate_limit(bandwidth_u_hz, bandwidth_d_hz, uplink: LinkParams,
                       downlink: LinkParams, c_d, variant: str = "derived") -> np.ndarray:
    """Largest sustainable uplink arrival rate ``lambda_max`` of Theorem 3 [bit/s].

    ``printed`` evaluates ``lambdaIneq1`` (theta_u > theta_d; also used at equality, where
    ``DepRateUp`` gives L_u = lambda_u) and ``lambdaIneq2`` (theta_u < theta_d) as typeset.
    ``derived`` and ``exact`` use

    .. math::

        \\lambda_{\\max} = \\min\\Big\\{C_u,\\; \\frac{C_d}{c_d}\\Big\\}\\ (\\theta_d\\le\\theta_u),
        \\qquad
        \\min\\Big\\{C_u,\\; \\frac{\\theta_d C_d / c_d - (\\theta_d-\\theta_u) C_u}{\\theta_u}
        \\Big\\}\\ (\\theta_d>\\theta_u),

    with the derived closed-form (or exact) capacities of Theorem 1.
    """
    check_variant(variant)
    w_u = check_positive("bandwidth_u_hz", bandwidth_u_hz, "Hz")
    w_d = check_positive("bandwidth_d_hz", bandwidth_d_hz, "Hz")
    up, down = uplink.checked("uplink."), downlink.checked("downlink.")
    c_d = check_positive("c_d", c_d)
    if variant == "exact":
        return _arrival_limit_from_capacities(_capacity_exact(w_u, up), _capacity_exact(w_d, down),
                                              up.theta, down.theta, c_d)
    check_closed_form_domain(w_u, up, "bandwidth_u_hz")
    check_closed_form_domain(w_d, down, "bandwidth_d_hz")
    if variant == "printed":
        return _arrival_limit_printed(w_u, w_d, up, down, c_d)
    return _arrival_limit_from_capacities(_capacity_closed_form(w_u, up, "derived"),
                                          _capacity_closed_form(w_d, down, "derived"),
                                          up.theta, down.theta, c_d)
