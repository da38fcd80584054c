"""``bounds.ms_discard`` and ``bounds.mean_square.SeparatingMatrix``: discarding boxes of
gains whose exact mean-square rate exceeds rho everywhere.

References: the full ``n^2 x n^2`` operator built here with ``np.kron`` (its spectral
radius and ``T_K(S)`` itself), not the package's symmetric restriction.
"""

from __future__ import annotations

import numpy as np
import pytest
from known_optima import full_operator_rate

from csc_analysis.bounds.mean_square import SeparatingMatrix
from csc_analysis.bounds.ms_discard import MeanSquareDiscard
from csc_analysis.model.stability import rate_exceeds_on_box
from csc_analysis.scenario import table2

#: a gain on the sheet of near-optimal P1 designs at Table II's least loss: rate 1.0053 at
#: eps = 0.476, where the Perron matrix is nearly rank one (A~'s Jordan block at 1)
K_SHEET = np.array([[0.1514, -0.0535, -0.0981]])
EPS = 0.476


@pytest.fixture(scope="module")
def plant():
    sc = table2()
    return sc.plant.a_tilde, sc.plant.b_tilde


def _image(a, b, k, eps, s):
    ac = a + b @ k
    return eps * a @ s @ a.T + (1 - eps) * ac @ s @ ac.T


@pytest.mark.timeout(60)
def test_separating_matrix_has_the_margin_it_claims(plant):
    a, b = plant
    s, t = SeparatingMatrix(3)(a, b, K_SHEET, EPS, 0.999)
    assert np.linalg.eigvalsh(s)[0] >= 0 and abs(np.trace(s) - 1) < 1e-6
    least = np.linalg.eigvalsh(_image(a, b, K_SHEET, EPS, s) - 0.999 * s)[0]
    assert t > 0 and least == pytest.approx(t, rel=1e-3, abs=1e-8)
    assert full_operator_rate(a, b, K_SHEET, EPS) > 0.999  # consistent: the margin proves r > 0.999


@pytest.mark.timeout(60)
def test_no_separating_matrix_below_the_rate(plant):
    """r(T_K) <= cap admits no S >= 0 with T_K(S) - cap S > 0 (Collatz-Wielandt), so the
    SDP's optimum is <= 0 there."""
    a, b = plant
    k = np.array([[2.0, 3.0, 0.5]])
    r = full_operator_rate(a, b, k, 0.2)
    _, t = SeparatingMatrix(3)(a, b, k, 0.2, r * 1.01)
    assert t <= 1e-9


@pytest.mark.timeout(60)
def test_the_sheet_box_needs_the_separating_matrix_and_is_then_discarded(plant):
    a, b = plant
    rad = np.array([4e-4])
    assert not rate_exceeds_on_box(a, b, K_SHEET, 0.0, (EPS, EPS), 0.999, radius=rad)[0]
    disc = MeanSquareDiscard(a, b, EPS, 0.999)
    drop, und = disc(K_SHEET, rad)
    assert drop[0] and not und[0] and disc.sdp_solves == 1
    # a neighbour is proved with the cached matrix, without a new SDP
    drop2, _ = disc(K_SHEET + np.array([[1e-4, -1e-5, 1e-5]]), rad)
    assert drop2[0] and disc.sdp_solves == 1
    # a radius far too large proves nothing, and the box stays undecided (its centre's
    # rate is above rho)
    drop3, und3 = disc(K_SHEET, np.array([0.5]))
    assert not drop3[0] and und3[0]


@pytest.mark.timeout(60)
def test_discards_are_sound_against_the_full_operator(plant):
    a, b = plant
    rng = np.random.default_rng(11)
    kc = np.concatenate([rng.uniform(-0.5, 0.5, (60, 1, 3)),
                         K_SHEET[None] + rng.uniform(-0.01, 0.01, (60, 1, 3))])
    h = 0.003
    disc = MeanSquareDiscard(a, b, EPS, 0.999, per_round=8)
    drop, _ = disc(kc.reshape(kc.shape[0], -1), np.full(kc.shape[0], np.sqrt(3) * h),
                   lower=np.arange(kc.shape[0], dtype=float))
    assert drop.any() and not drop.all()
    units = np.concatenate([np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T,
                            rng.uniform(-1, 1, (24, 3))])
    k = kc[drop][:, None] + h * units[None, :, None, :]
    assert np.all(full_operator_rate(a, b, k, EPS) > 0.999)


@pytest.mark.timeout(60)
def test_boxes_straddling_the_boundary_are_kept(plant):
    """Boxes whose centre's rate lies just above rho but which hold gains below it (found
    here by sampling the full operator) are never discarded."""
    a, b = plant
    rng = np.random.default_rng(2)
    k_both = np.array([[0.1523, 0.0611, -0.0947]])  # J*(both)'s gain: rate 0.999
    kc = k_both[None] + rng.uniform(-0.02, 0.02, (4000, 1, 3))
    r = full_operator_rate(a, b, kc, EPS)
    kc = kc[(r > 0.999) & (r < 1.002)][:60]
    h = 0.004
    units = np.concatenate([np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T,
                            rng.uniform(-1, 1, (24, 3))])
    pts = kc[:, None] + h * units[None, :, None, :]
    straddle = np.any(full_operator_rate(a, b, pts, EPS) <= 0.999, axis=1)
    assert straddle.sum() >= 10
    disc = MeanSquareDiscard(a, b, EPS, 0.999, per_round=60)
    drop, und = disc(kc.reshape(kc.shape[0], -1), np.full(kc.shape[0], np.sqrt(3) * h))
    assert not np.any(drop & straddle)
    assert np.all(und[straddle])
