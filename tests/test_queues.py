"""Tests of :mod:`csc_analysis.model.queues` (Theorems 2 and 3).

References: the hypoexponential density integrated by 50-digit mpmath quadrature (the loss as
the integral from D to infinity, not 1 minus the integral to D, which would lose everything
at large mu D), Monte Carlo of D_u + D_d within 5 standard errors, Theorem 3's branches typed
from the derivation, and hypothesis properties.
"""

from __future__ import annotations

import functools

import mpmath
import numpy as np
import pytest
from conftest import FAST
from hypothesis import given
from hypothesis import strategies as st
from mpmath_references import load

from csc_analysis.errors import DomainError, InvalidArgumentError
from csc_analysis.model.links import LN2, LinkParams, effective_capacity
from csc_analysis.model.queues import (
    arrival_rate_limit,
    delay_survival,
    downlink_arrival_rate,
    mean_delivered_delay,
    packet_loss,
    uplink_departure_rate,
)

DPS = 50


def _density_over_uv(t, u, v):
    """f(t) / (u v) for D_c = Exp(u) + Exp(v), without cancellation."""
    if u == v:
        return t * mpmath.exp(-u * t)
    lo, hi = min(u, v), max(u, v)
    return mpmath.exp(-lo * t) * -mpmath.expm1(-(hi - lo) * t) / (hi - lo)


@functools.cache
def ref_loss(u, v, d):
    """P(D_c > d) = int_d^oo f, with the integrand rescaled by e^{min(u,v) d} (mpmath's
    quadrature tolerance is absolute)."""
    with mpmath.workdps(DPS + 5):
        u, v, d = mpmath.mpf(u), mpmath.mpf(v), mpmath.mpf(d)
        lo = min(u, v)
        val = mpmath.quad(lambda s: _density_over_uv(d + s, u, v) * mpmath.exp(lo * d),
                          [0, 1 / lo, 30 / lo, mpmath.inf])
        return val * u * v * mpmath.exp(-lo * d)


@functools.cache
def ref_mean(u, v, d):
    with mpmath.workdps(DPS + 5):
        u, v, d = mpmath.mpf(u), mpmath.mpf(v), mpmath.mpf(d)
        pts = sorted({mpmath.mpf(0), min(d, 1 / max(u, v)), min(d, 1 / min(u, v)), d})
        num = mpmath.quad(lambda t: t * _density_over_uv(t, u, v), pts)
        den = mpmath.quad(lambda t: _density_over_uv(t, u, v), pts)
        return num / den


def rel(got, ref):
    with mpmath.workdps(DPS):
        return float(abs(mpmath.mpf(float(got)) - ref) / abs(ref))


def _grid():
    """(mu_u, mu_d, D): equal, nearly equal (1e-9 relative, both sides), 1e-6 apart and far
    apart rates, mu D from 1e-3 to 600 (beyond ~700 the loss underflows a double)."""
    rows = []
    for a, far in ((1e-3, 1.003), (0.3, 3e-4), (1.7358, 6.2), (40.0, 0.04), (600.0, 0.6)):
        for b in (a, a * (1 + 1e-9), a * (1 - 1e-9), a * (1 + 1e-6), far):
            rows.append((a / 0.1, b / 0.1, 0.1))
    rows += [(17.36, 17.36 * (1 + 1e-9), 0.1), (3.0, 5.0, 0.7), (2e3, 1e-2, 0.05)]
    return rows


GRID = _grid()


def _stored(name):
    """ref_loss / ref_mean on GRID, stored (tests/mpmath_references.py computes them with
    those functions; ~7 s to recompute); ``test_stored_grid_references_are_the_functions``
    recomputes three points."""
    with mpmath.workdps(DPS):
        return [mpmath.mpf(v) for v in load(name, GRID)]


def test_stored_grid_references_are_the_functions():
    loss, mean = _stored("queues_loss"), _stored("queues_mean")
    with mpmath.workdps(DPS):
        for i in (0, 13, len(GRID) - 1):
            for stored, ref in ((loss[i], ref_loss(*GRID[i])), (mean[i], ref_mean(*GRID[i]))):
                assert abs(stored - ref) <= 1e-25 * abs(ref), (GRID[i], stored, ref)


def test_packet_loss_matches_mpmath_grid():
    u, v, d = (np.array(c) for c in zip(*GRID, strict=True))
    got = packet_loss(u, v, d)
    assert got.shape == (len(GRID),)
    ref = _stored("queues_loss")
    worst = max(rel(got[i], ref[i]) for i in range(len(GRID)))
    assert worst <= 1e-12
    # delay_survival is the same tail at any threshold
    np.testing.assert_array_equal(delay_survival(d, u, v), got)


def test_mean_delay_matches_mpmath_grid():
    u, v, d = (np.array(c) for c in zip(*GRID, strict=True))
    got = mean_delivered_delay(u, v, d)
    ref = _stored("queues_mean")
    worst = max(rel(got[i], ref[i]) for i in range(len(GRID)))
    assert worst <= 1e-12
    assert np.all((got > 0) & (got < d))


def test_printed_forms_singular_and_exact_elsewhere():
    """``epsilon_cResult`` and ``EDc`` as typeset: NaN at mu_u = mu_d, inaccurate near it, and
    equal to the reference far from it."""
    with np.errstate(all="ignore"):
        assert np.isnan(packet_loss(17.0, 17.0, 0.1, "printed"))
        assert np.isnan(mean_delivered_delay(17.0, 17.0, 0.1, "printed"))
    near = (17.36, 17.36 * (1 + 1e-9), 0.1)
    assert rel(packet_loss(*near, "printed"), ref_loss(*near)) > 1e-10
    assert rel(packet_loss(*near, "derived"), ref_loss(*near)) < 1e-14
    for p in ((3.0, 5.0, 0.7), (120.0, 15.0, 0.1)):
        assert rel(packet_loss(*p, "printed"), ref_loss(*p)) <= 1e-13
        assert rel(mean_delivered_delay(*p, "printed"), ref_mean(*p)) <= 1e-12
    # "exact" is the derived form (no approximation in Theorem 2)
    assert packet_loss(*near, "exact") == packet_loss(*near, "derived")


def test_delay_distribution_monte_carlo():
    """D_u ~ Exp(mu_u), D_d ~ Exp(mu_d) (``singleQueueDelay``) sampled: loss, conditional mean
    and the tail at several thresholds within 5 standard errors."""
    rng = np.random.default_rng(12345)
    n = 100_000 if FAST else 400_000
    for mu_u, mu_d in ((17.36, 9.3), (17.36, 17.36), (40.0, 4.0)):
        dc = rng.exponential(1 / mu_u, n) + rng.exponential(1 / mu_d, n)
        for dmax in (0.05, 0.1, 0.3):
            lost = dc > dmax
            p = lost.mean()
            se = np.sqrt(p * (1 - p) / n)
            assert abs(p - float(packet_loss(mu_u, mu_d, dmax))) <= 5 * se
            kept = dc[~lost]
            se_m = kept.std(ddof=1) / np.sqrt(kept.size)
            assert abs(kept.mean() - float(mean_delivered_delay(mu_u, mu_d, dmax))) <= 5 * se_m


# ----------------------------------------------------------------------------- properties

rates = st.floats(1e-2, 1e3)
delays = st.floats(1e-3, 2.0)


@given(u=rates, v=rates, d=delays)
def test_loss_is_a_probability_and_symmetric(u, v, d):
    e = float(packet_loss(u, v, d))
    assert 0.0 <= e <= 1.0
    assert e == pytest.approx(float(packet_loss(v, u, d)), rel=1e-14, abs=1e-300)
    m = float(mean_delivered_delay(u, v, d))
    assert 0 < m < d
    assert m == pytest.approx(float(mean_delivered_delay(v, u, d)), rel=1e-13)


@given(u=rates, v=rates, d1=delays, d2=delays)
def test_loss_nonincreasing_in_threshold(u, v, d1, d2):
    lo, hi = sorted((d1, d2))
    assert float(packet_loss(u, v, hi)) <= float(packet_loss(u, v, lo)) * (1 + 1e-13)


@given(u1=rates, u2=rates, v=rates, d=delays)
def test_loss_nonincreasing_in_each_rate(u1, u2, v, d):
    lo, hi = sorted((u1, u2))
    assert float(packet_loss(hi, v, d)) <= float(packet_loss(lo, v, d)) * (1 + 1e-13)
    assert float(packet_loss(v, hi, d)) <= float(packet_loss(v, lo, d)) * (1 + 1e-13)


@given(u=rates, rel_gap=st.floats(0.0, 1e-6), d=delays)
def test_loss_continuous_through_equal_rates(u, rel_gap, d):
    """Across mu_u = mu_d the stable forms move by no more than their derivative allows."""
    e0 = float(packet_loss(u, u, d))
    e1 = float(packet_loss(u, u * (1 + rel_gap), d))
    # |d eps / d mu_d| <= D e^{-mu D} ... bounded by D: |e1 - e0| <= D u rel_gap
    assert abs(e1 - e0) <= d * u * rel_gap * (1 + 1e-9) + 1e-15


# ----------------------------------------------------------------------------- Theorem 3

UP = LinkParams(0.02, 1000.0, 1.0)
DOWN = LinkParams(0.04, 10 ** 3.3, 1.0)


def test_departure_and_downlink_rates():
    """``DepRateUp`` / ``lambdaD``: L_u = lambda_u when theta_d <= theta_u, else the convex
    combination (theta_u/theta_d) lambda_u + (1 - theta_u/theta_d) C_u; lambda_d = c_d L_u."""
    lam, cap = 60.0, 860.0
    assert float(uplink_departure_rate(lam, cap, 0.04, 0.02)) == lam
    assert float(uplink_departure_rate(lam, cap, 0.02, 0.02)) == lam
    expected = 0.5 * lam + 0.5 * cap  # theta_u / theta_d = 1/2
    assert float(uplink_departure_rate(lam, cap, 0.02, 0.04)) == pytest.approx(expected,
                                                                               rel=1e-15)
    assert float(downlink_arrival_rate(lam, cap, 0.02, 0.04, 0.1)) == pytest.approx(
        0.1 * expected, rel=1e-15)
    got = uplink_departure_rate(np.array([10.0, 20.0]), cap, np.array([0.01, 0.05]), 0.03)
    np.testing.assert_allclose(got, [(10 + 2 * cap) / 3, 20.0], rtol=1e-15)


def _derived_limit(w_u, w_d, up, down, c_d, variant="derived"):
    c_u = float(effective_capacity(w_u, up, variant))
    c_dn = float(effective_capacity(w_d, down, variant))
    if down.theta <= up.theta:
        return min(c_u, c_dn / c_d)
    return min(c_u, (down.theta * c_dn / c_d - (down.theta - up.theta) * c_u) / up.theta)


@pytest.mark.parametrize("variant", ["derived", "exact"])
@pytest.mark.parametrize("thetas", [(0.02, 0.04), (0.04, 0.02), (0.03, 0.03)])
def test_arrival_rate_limit_matches_derivation(variant, thetas):
    up = LinkParams(thetas[0], 1000.0, 1.0)
    down = LinkParams(thetas[1], 10 ** 3.3, 1.0)
    for w_u, w_d, c_d in ((1e6, 5e5, 0.1), (1.45e6, 5e4, 0.1), (3e5, 1.2e6, 2.0),
                          (1e6, 2e4, 1.0)):
        got = float(arrival_rate_limit(w_u, w_d, up, down, c_d, variant))
        assert got == pytest.approx(_derived_limit(w_u, w_d, up, down, c_d, variant),
                                    rel=1e-13)


@pytest.mark.parametrize("c_d", [0.1, 0.5, 1.0])
def test_arrival_rate_limit_saturates_a_queue(c_d):
    """At lambda_u = lambda_max both ``EAleEC`` inequalities hold and one is tight. On Table
    II's budget line C_u binds everywhere at c_d = 0.1, both bind somewhere at c_d = 0.5, and
    the downlink binds everywhere at c_d = 1."""
    w_u = np.linspace(1e4, 1.49e6, 500)
    w_d = 1.5e6 - w_u
    lmax = arrival_rate_limit(w_u, w_d, UP, DOWN, c_d)
    c_u = effective_capacity(w_u, UP)
    c_d_cap = effective_capacity(w_d, DOWN)
    pos = lmax > 0
    lam_d = downlink_arrival_rate(lmax[pos], c_u[pos], UP.theta, DOWN.theta, c_d)
    assert np.all(lmax <= c_u * (1 + 1e-14))
    assert np.all(lam_d <= c_d_cap[pos] * (1 + 1e-12))
    up_binds = np.isclose(lmax, c_u, rtol=1e-12)
    down_binds = np.isclose(lam_d, c_d_cap[pos], rtol=1e-12)
    assert (up_binds[pos] | down_binds).all()
    if c_d == 0.1:
        assert up_binds.all()
    elif c_d == 0.5:
        assert up_binds.any() and (~up_binds).any()
    else:
        assert not up_binds.any()


def test_arrival_rate_limit_printed_branches():
    """``lambdaIneq1`` (theta_u > theta_d) and ``lambdaIneq2`` (theta_u < theta_d) as typeset,
    typed here from the paper; theta_u = theta_d follows lambdaIneq1."""
    w_u, w_d, c_d = 1e6, 5e5, 0.1

    def c_printed(w, link):
        sb = link.snr_linear * link.beta
        return np.log(sb * (w * link.theta / LN2 - 1)) / link.theta - 1 / sb

    # lambdaIneq2 with Table II's thetas; the paper's C_u is the minimum there
    su, sd = 1000.0, 10 ** 3.3
    second = (np.log(sd * w_d * 0.04 / LN2) + c_d * np.log(su)
              + c_d * np.log(w_u * (0.04 - 0.02) / LN2)) / (c_d * 0.02)
    got = float(arrival_rate_limit(w_u, w_d, UP, DOWN, c_d, "printed"))
    assert got == pytest.approx(min(c_printed(w_u, UP), second), rel=1e-14)
    small_wd = 3e3
    second = (np.log(sd * small_wd * 0.04 / LN2) + c_d * np.log(su)
              + c_d * np.log(w_u * (0.04 - 0.02) / LN2)) / (c_d * 0.02)
    got = float(arrival_rate_limit(w_u, small_wd, UP, DOWN, c_d, "printed"))
    assert got == pytest.approx(min(c_printed(w_u, UP), second), rel=1e-14)
    # lambdaIneq1 (swap the thetas) and the equality case
    for tu, td in ((0.04, 0.02), (0.03, 0.03)):
        up, down = LinkParams(tu, su, 1.0), LinkParams(td, sd, 1.0)
        first = np.log(sd * (small_wd * td / LN2 - 1)) / (c_d * td) - 1 / sd
        got = float(arrival_rate_limit(w_u, small_wd, up, down, c_d, "printed"))
        assert got == pytest.approx(min(c_printed(w_u, up), first), rel=1e-14)
    # the printed lambdaIneq2 term grows with W_u, the derived one falls (wrong sign)
    big = LinkParams(0.02, 1000.0 * 1e100, 1.0)  # pushes C_u out of the min
    pr = arrival_rate_limit(np.array([1e6, 1.2e6]), 5e5, big, DOWN, c_d, "printed")
    assert pr[1] > pr[0]


def test_arrival_rate_limit_broadcasts():
    w_u = np.linspace(2e5, 1.3e6, 6).reshape(2, 3)
    for v in ("printed", "derived", "exact"):
        got = arrival_rate_limit(w_u, 1.5e6 - w_u, UP, DOWN, 0.1, v)
        assert got.shape == (2, 3)
        assert float(got[1, 1]) == pytest.approx(
            float(arrival_rate_limit(w_u[1, 1], 1.5e6 - w_u[1, 1], UP, DOWN, 0.1, v)),
            rel=1e-14)


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("func", [packet_loss, mean_delivered_delay])
@pytest.mark.parametrize("args,name", [((0.0, 1.0, 0.1), "mu_u"), ((1.0, -1.0, 0.1), "mu_d"),
                                       ((1.0, 1.0, 0.0), "d_max_s"),
                                       ((np.nan, 1.0, 0.1), "mu_u"),
                                       ((1.0, np.inf, 0.1), "mu_d"),
                                       ((1.0, 1.0, -0.1), "d_max_s")])
def test_bad_rates_and_delays(func, args, name):
    with pytest.raises(InvalidArgumentError, match=name):
        func(*args)


@pytest.mark.parametrize("func", [packet_loss, mean_delivered_delay])
def test_queue_unknown_variant(func):
    with pytest.raises(InvalidArgumentError, match="variant"):
        func(1.0, 2.0, 0.1, "stable")


def test_delay_survival_bad_input():
    with pytest.raises(InvalidArgumentError, match="x_s"):
        delay_survival(0.0, 1.0, 2.0)
    with pytest.raises(InvalidArgumentError, match="mu_d"):
        delay_survival(0.1, 1.0, 0.0)


@pytest.mark.parametrize("args,name", [((-1.0, 860.0, 0.02, 0.04), "lambda_u"),
                                       ((60.0, 0.0, 0.02, 0.04), "capacity_u"),
                                       ((60.0, 860.0, 0.0, 0.04), "theta_u"),
                                       ((60.0, 860.0, 0.02, np.nan), "theta_d")])
def test_departure_rate_bad_input(args, name):
    with pytest.raises(InvalidArgumentError, match=name):
        uplink_departure_rate(*args)
    with pytest.raises(InvalidArgumentError, match=name):
        downlink_arrival_rate(*args, 0.1)


def test_downlink_arrival_rate_bad_cd():
    with pytest.raises(InvalidArgumentError, match="c_d"):
        downlink_arrival_rate(60.0, 860.0, 0.02, 0.04, 0.0)


def test_arrival_rate_limit_bad_input():
    with pytest.raises(InvalidArgumentError, match="bandwidth_u_hz"):
        arrival_rate_limit(-1.0, 5e5, UP, DOWN, 0.1)
    with pytest.raises(InvalidArgumentError, match="bandwidth_d_hz"):
        arrival_rate_limit(1e6, np.inf, UP, DOWN, 0.1)
    with pytest.raises(InvalidArgumentError, match="c_d"):
        arrival_rate_limit(1e6, 5e5, UP, DOWN, -0.1)
    with pytest.raises(InvalidArgumentError, match=r"uplink\.theta"):
        arrival_rate_limit(1e6, 5e5, LinkParams(-0.02, 1000.0), DOWN, 0.1)
    with pytest.raises(InvalidArgumentError, match=r"downlink\.snr_linear"):
        arrival_rate_limit(1e6, 5e5, UP, LinkParams(0.04, 0.0), 0.1)
    with pytest.raises(InvalidArgumentError, match="variant"):
        arrival_rate_limit(1e6, 5e5, UP, DOWN, 0.1, "approximate")
    for v in ("printed", "derived"):
        with pytest.raises(DomainError, match="bandwidth_d_hz"):
            arrival_rate_limit(1e6, 10.0, UP, DOWN, 0.1, v)
        with pytest.raises(DomainError, match="bandwidth_u_hz"):
            arrival_rate_limit(10.0, 5e5, UP, DOWN, 0.1, v)
    assert np.isfinite(arrival_rate_limit(1e6, 10.0, UP, DOWN, 0.1, "exact"))
