"""``model.stability.rate_exceeds_on_box``: a proof that the exact mean-square rate exceeds a
cap on a whole box of gains and an interval of losses (what lets a design problem with the
exact condition discard a box).

References: the scalar loop's rate in closed form, ``eps a^2 + (1-eps)(a+bk)^2``, minimised
over an interval by hand; for the Table II plant the spectral radius of the full
``n^2 x n^2`` operator ``eps A~(x)A~ + (1-eps) A_c(x)A_c`` built here with ``np.kron``
(not the package's symmetric restriction).
"""

from __future__ import annotations

import numpy as np
import pytest
from known_optima import full_operator_rate

from csc_analysis.errors import InvalidArgumentError
from csc_analysis.model.stability import rate_exceeds_on_box
from csc_analysis.scenario import table2


def test_scalar_loop_is_proved_exactly_where_the_bound_says_and_never_wrongly():
    a, b, eps, cap = 1.05, 0.8, 0.3, 0.9
    kc = np.linspace(-3.0, 1.5, 901)
    for h in (0.0, 0.01, 0.1):
        got = rate_exceeds_on_box([[a]], [[b]], kc[:, None, None], np.full((kc.size, 1, 1), h),
                                  (eps, eps), cap)
        z = np.abs(a + b * kc)
        # the least rate over |k - kc| <= h
        zmin = np.where(z > abs(b) * h, z - abs(b) * h, 0.0)
        true_min = eps * a * a + (1 - eps) * zmin ** 2
        assert not np.any(got & (true_min <= cap))  # sound
        # the proof is the bound without the PSD term b^2 h^2: it holds wherever that does
        bound = eps * a * a + (1 - eps) * (z * z - 2 * abs(b) * h * z)
        clear = bound > cap * (1 + 1e-9)
        assert np.array_equal(got[clear | (bound < cap)], clear[clear | (bound < cap)])
        assert got.sum() > 0.3 * kc.size


def test_table2_boxes_are_sound_against_the_full_operator():
    sc = table2()
    a, b = sc.plant.a_tilde, sc.plant.b_tilde
    rng = np.random.default_rng(7)
    kc = rng.uniform(-3.0, 3.0, (300, 1, 3))
    h = np.full(kc.shape, 0.03)
    lo, hi, cap = 0.1, 0.2, 1.0
    got = rate_exceeds_on_box(a, b, kc, h, (lo, hi), cap)
    assert 0.2 * kc.shape[0] < got.sum() < kc.shape[0]
    corners = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T
    units = np.concatenate([corners, rng.uniform(-1, 1, (12, 3))])  # corners, random points
    idx = np.flatnonzero(got)
    k = kc[idx][:, None] + h[idx][:, None] * units[None, :, None, :]
    for eps in (lo, hi, rng.uniform(lo, hi, k.shape[:2])):  # both ends and inside
        assert np.all(full_operator_rate(a, b, k, eps) > cap)


def test_a_box_holding_a_gain_below_the_cap_is_never_proved():
    sc = table2()
    a, b = sc.plant.a_tilde, sc.plant.b_tilde
    rng = np.random.default_rng(3)
    kc = rng.uniform(-3.0, 3.0, (400, 1, 3))
    rates = full_operator_rate(a, b, kc, 0.2)
    cap = float(np.quantile(rates, 0.5))
    got0 = rate_exceeds_on_box(a, b, kc, np.zeros(kc.shape), (0.2, 0.2), cap)
    assert not np.any(got0 & (rates <= cap))
    # at a single gain the proof holds for every rate clearly above the cap
    assert np.all(got0[rates > cap * 1.01])


def test_bad_losses_are_named():
    with pytest.raises(InvalidArgumentError, match="losses"):
        rate_exceeds_on_box([[1.0]], [[1.0]], [[0.0]], [[0.1]], (0.5, 0.2), 0.9)


def test_a_radius_stands_for_the_box():
    """The proof uses only a bound on |K - K_c|_F: the box's |h|_F gives the same answer,
    and a radius far too large proves nothing."""
    sc = table2()
    a, b = sc.plant.a_tilde, sc.plant.b_tilde
    kc = np.random.default_rng(5).uniform(-3.0, 3.0, (200, 1, 3))
    h = np.full(kc.shape, 0.02)
    by_box = rate_exceeds_on_box(a, b, kc, h, (0.2, 0.2), 1.0)
    by_radius = rate_exceeds_on_box(a, b, kc, 0.0, (0.2, 0.2), 1.0,
                                    radius=np.full(200, np.sqrt(3) * 0.02))
    assert np.array_equal(by_box, by_radius) and by_box.any()
    assert not rate_exceeds_on_box(a, b, kc, 0.0, (0.2, 0.2), 1.0, radius=1e3).any()
