"""Exact effective-capacity kernel ``ln E[(1 + gamma^2/x)^(-a)] = ln(x e^x E_a(x))``.

Every reference here is independent of :mod:`csc_analysis.model.special`: mpmath at 50
digits (``expint``), mpmath quadrature of the defining expectation, closed forms at
integer orders (``scipy.special.exp1``/``expn``) and the large-order limit.
"""

from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from mpmath_references import load
from scipy.special import exp1, expn

from csc_analysis.model.special import (
    _ASYMPTOTIC_TIERS,
    _a_polynomials,
    _b_polynomials,
    log_rayleigh_attenuation,
)

A_GRID = [0.3, 0.5, 1.0, 1.0 + 1e-9, 1.5, 2.0, 2.0 + 1e-10, 3.0, 7.5, 29.9, 30.0, 100.0,
          1e3, 1e4, 2.9e4, 1e5, 1e6]
X_GRID = [1e-12, 1e-6, 1e-3, 0.1, 1.0, 10.0, 100.0, 1e3]
TOL = 1e-13  # on |error| / (|L| + 1); the target is 1e-12, measured <= 2e-15


def _mp_log_expectation(a: float, x: float) -> mp.mpf:
    """ln(x e^x E_a(x)) with mpmath at 50 digits (float inputs are converted exactly)."""
    with mp.workdps(50):
        a_, x_ = mp.mpf(a), mp.mpf(x)
        return mp.log(x_) + x_ + mp.log(mp.expint(a_, x_))


def _mp_log_expectation_quad(a: float, x: float) -> mp.mpf:
    """ln of int_0^inf e^-s (1 + s/x)^-a ds by mpmath quadrature (no expint involved)."""
    with mp.workdps(30):
        a_, x_ = mp.mpf(a), mp.mpf(x)
        scale = x_ / a_  # width of the (1 + s/x)^-a peak
        pts = sorted({mp.mpf(0), scale, 10 * scale, 100 * scale, mp.mpf(1), mp.mpf(10)})
        val = mp.quad(lambda s: mp.exp(-s) * (1 + s / x_) ** (-a_), [*pts, mp.inf])
        return mp.log(val)


def _scaled_err(got, ref) -> float:
    ref = float(ref)
    return abs(float(got) - ref) / (abs(ref) + 1.0)


@pytest.fixture(scope="module")
def mp_grid():
    """_mp_log_expectation on the grid: stored (tests/mpmath_references.py computes it with
    that function; recomputing all 136 points took ~6 s), three points recomputed here."""
    grid = np.array(load("special_expint", [A_GRID, X_GRID]), dtype=float)
    for i, j in ((0, 0), (5, 4), (11, 6)):
        ref = float(_mp_log_expectation(A_GRID[i], X_GRID[j]))
        assert abs(grid[i, j] - ref) <= 1e-15 * abs(ref), (A_GRID[i], X_GRID[j])
    return grid


def test_grid_against_mpmath_expint(mp_grid):
    aa, xx = np.meshgrid(A_GRID, X_GRID, indexing="ij")
    got = log_rayleigh_attenuation(aa, xx)
    assert got.shape == aa.shape and got.dtype == np.float64
    err = np.abs(got - mp_grid) / (np.abs(mp_grid) + 1.0)
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() <= TOL, (A_GRID[worst[0]], X_GRID[worst[1]], err.max())
    # element-by-element calls agree with the vectorised one (masks do not leak)
    for i in (0, 3, 6, 12, 16):
        for j in (0, 4, 7):
            assert log_rayleigh_attenuation(A_GRID[i], X_GRID[j]) == got[i, j]


@pytest.mark.parametrize("a", [1e-10, 1e-6, 1e-3, 0.05, 0.49])
@pytest.mark.parametrize("x", [1e-12, 1e-3, 0.5, 1.0, 3.0, 99.0, 1e3])
def test_small_order_relative_accuracy(a, x):
    """As theta W -> 0 the log itself (hence C) keeps its relative accuracy."""
    ref = float(_mp_log_expectation(a, x))
    got = float(log_rayleigh_attenuation(a, x))
    assert abs(got - ref) <= 1e-13 * abs(ref)


@pytest.mark.parametrize("n", [1, 2, 3, 10, 30, 99])
@pytest.mark.parametrize("eps", [1e-15, -1e-12, 1e-7, -0.01, 0.3, -0.5, 0.5])
@pytest.mark.parametrize("x", [1e-9, 0.2, 1.0])
def test_near_integer_orders(n, eps, x):
    """The Gamma(1-a) pole and the k = a-1 term cancel; no digits may be lost there."""
    a = n + eps
    ref = _mp_log_expectation(a, x)
    assert _scaled_err(log_rayleigh_attenuation(a, x), ref) <= TOL


@pytest.mark.parametrize(
    ("a", "x"),
    [(0.5, 0.01), (2.5, 1.0), (30.0, 0.1), (99.5, 0.5), (0.3, 50.0), (150.0, 2.0),
     (1e3, 1e3), (3e3, 1e3), (4e4, 1e-3), (1e6, 5e-4)],
)
def test_against_quadrature_of_the_expectation(a, x):
    """Independent of expint (which fails in mpmath at e.g. a = 3e3, x = 1e3)."""
    ref = _mp_log_expectation_quad(a, x)
    assert _scaled_err(log_rayleigh_attenuation(a, x), ref) <= TOL


def test_order_one_is_exp1():
    x = np.logspace(-12, np.log10(500.0), 60)
    ref = np.log(x) + x + np.log(exp1(x))
    got = log_rayleigh_attenuation(1.0, x)
    # the reference itself loses ~x ulp(1) in x + ln E_1(x)
    assert np.all(np.abs(got - ref) <= 1e-13 * (np.abs(ref) + 1.0) + 4e-16 * x)


def test_order_two_closed_form():
    # E_2(x) = e^-x - x E_1(x)  =>  x e^x E_2(x) = x (1 - x e^x E_1(x))
    x = np.logspace(-12, 1, 40)
    ref = np.log(x * (1.0 - x * np.exp(x) * exp1(x)))
    got = log_rayleigh_attenuation(2.0, x)
    assert np.max(np.abs(got - ref) / (np.abs(ref) + 1.0)) <= 1e-12


@pytest.mark.parametrize("n", [3, 5, 10, 50])
def test_integer_orders_scipy_expn(n):
    x = np.logspace(-12, 2, 30)
    ref = np.log(x) + x + np.log(expn(n, x))
    got = log_rayleigh_attenuation(float(n), x)
    assert np.max(np.abs(got - ref) / (np.abs(ref) + 1.0)) <= TOL


def test_large_order_limit():
    """L = ln(x/(x+a)) + a/(a+x)^2 + O((a+x)^-2); the paper regime sits here."""
    a, x = np.meshgrid(np.logspace(4, 8, 9), np.logspace(-6, 3, 10))
    z = a + x
    lead = np.log(x) - np.log(z)
    got = log_rayleigh_attenuation(a, x)
    rounding = 4e-16 * (np.abs(lead) + 1.0)  # of the reference ln x - ln z itself
    assert np.all(np.abs(got - lead - a / z**2) <= 3.0 / z**2 + rounding)
    assert np.all(np.abs(got - lead) <= (1.0 + 2.0 / a) / a + rounding)


def test_small_x_limit_matches_dlmf_8_19_6():
    """For a > 1, x -> 0: L - ln x -> ln E_a(0) = -ln(a - 1) (not ln(1/(1-a)))."""
    a = np.array([1.5, 2.0, 7.5, 30.0, 1e3, 1e5])
    x = 1e-12
    got = log_rayleigh_attenuation(a, x)
    # E_a(x) - E_a(0) = O(x^(a-1)) for 1 < a < 2 (DLMF 8.19.10), O(x ln x) at a = 2
    tol = 10.0 * x ** np.minimum(a - 1.0, 0.9) + 1e-14
    assert np.all(np.abs(got - np.log(x) + np.log(a - 1.0)) <= tol)


def test_broadcasting_and_scalars():
    a = np.array([[0.3], [2.0], [5e4]])
    x = np.array([1e-3, 0.5, 5.0, 300.0])
    got = log_rayleigh_attenuation(a, x)
    assert got.shape == (3, 4) and got.dtype == np.float64
    for i in range(3):
        for j in range(4):
            assert got[i, j] == log_rayleigh_attenuation(a[i, 0], x[j])
    s = log_rayleigh_attenuation(2.0, 1)
    assert isinstance(s, np.ndarray) and s.shape == () and s.dtype == np.float64
    assert log_rayleigh_attenuation([], []).shape == (0,)


def test_never_nan_over_a_wide_range():
    a, x = np.meshgrid(np.logspace(-12, 10, 89), np.logspace(-300, 300, 241))
    got = log_rayleigh_attenuation(a, x)
    assert np.all(np.isfinite(got)) and np.all(got <= 0.0)


def test_asymptotic_coefficients_and_truncation():
    assert _a_polynomials(3) == [[1], [1], [1, -2], [1, -8, 6]]  # DLMF 8.20.5
    mu = np.linspace(0.0, 1.0, 20001)
    b = _b_polynomials(max(k for _, k in _ASYMPTOTIC_TIERS) + 1)
    for lo, k in _ASYMPTOTIC_TIERS:
        first_neglected = np.max(np.abs((1.0 - mu) * np.polyval(b[k + 1], mu))) / lo ** (k + 1)
        assert first_neglected < 1e-17, (lo, k, first_neglected)


orders = st.one_of(
    st.floats(min_value=-6.0, max_value=8.0).map(lambda e: 10.0**e),
    st.integers(min_value=1, max_value=120).map(float),
    st.floats(min_value=1e-6, max_value=150.0),
)
arguments = st.one_of(
    st.floats(min_value=-12.0, max_value=4.0).map(lambda e: 10.0**e),
    st.floats(min_value=1e-12, max_value=120.0),
)
_SLACK = 1e-14  # monotone up to rounding (|L| + 1 scaled)


@given(orders, orders, arguments)
def test_non_increasing_in_order(a1, a2, x):
    lo, hi = min(a1, a2), max(a1, a2)
    f_lo, f_hi = log_rayleigh_attenuation(np.array([lo, hi]), x)
    assert f_hi <= f_lo + _SLACK * (abs(f_lo) + 1.0)
    assert f_lo <= 0.0 and f_hi <= 0.0


@given(orders, arguments, arguments)
def test_non_decreasing_in_argument(a, x1, x2):
    lo, hi = min(x1, x2), max(x1, x2)
    f_lo, f_hi = log_rayleigh_attenuation(a, np.array([lo, hi]))
    assert f_lo <= f_hi + _SLACK * (abs(f_hi) + 1.0)
    assert f_lo <= 0.0 and f_hi <= 0.0


def test_documented_edge_values():
    """The Returns section: x = inf gives 0 (no fading loss), a = inf gives -inf, NaN in
    gives NaN out (the kernel does not validate; callers check a > 0, x > 0)."""
    got = log_rayleigh_attenuation([2.0, np.inf, np.nan, 2.0, 0.3], [np.inf, 1e-3, 1.0, np.nan,
                                                                      np.inf])
    assert got[0] == 0.0 and got[4] == 0.0
    assert got[1] == -np.inf
    assert np.isnan(got[2]) and np.isnan(got[3])
