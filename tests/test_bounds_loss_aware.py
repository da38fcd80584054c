"""Modified Riccati equation (Schenato et al., Proc. IEEE 2007): scalar closed form, the
loss-free limit against scipy's DARE, residuals, and the critical loss."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from csc_analysis.bounds.loss_aware import loss_aware_gain, modified_riccati_residual
from csc_analysis.errors import NotStabilizableError


@pytest.mark.parametrize("a,b,q,r,eps", [(2.0, 1.0, 1.0, 1.0, 0.2), (1.2, 0.5, 3.0, 0.1, 0.5),
                                         (0.8, 1.0, 1.0, 2.0, 0.9)])
def test_scalar_closed_form(a, b, q, r, eps):
    # p = q + a^2 p - (1-eps) a^2 b^2 p^2 / (r + b^2 p)  <=>  quadratic in p:
    # b^2 (1 - eps a^2) p^2 + (r (1 - a^2) - q b^2) p - q r = 0 (positive root)
    c2 = b * b * (1 - eps * a * a)
    c1 = r * (1 - a * a) - q * b * b
    p = (-c1 + np.sqrt(c1 * c1 + 4 * c2 * q * r)) / (2 * c2)
    res = loss_aware_gain([[a]], [[b]], [[q]], [[r]], eps)
    assert res.p[0, 0] == pytest.approx(p, rel=1e-9)
    assert res.gain[0, 0] == pytest.approx(-b * p * a / (r + b * b * p), rel=1e-9)
    assert res.rate == pytest.approx(eps * a * a + (1 - eps) * (a + b * res.gain[0, 0]) ** 2)


def test_loss_free_limit_is_the_dare(table2):
    a, b, q, r = table2.plant.a_tilde, table2.plant.b_tilde, table2.weights.q, table2.weights.r
    res = loss_aware_gain(a, b, q, r, 0.0)
    p = scipy.linalg.solve_discrete_are(a, b, q, r)
    np.testing.assert_allclose(res.p, p, rtol=1e-8)
    np.testing.assert_allclose(res.gain, -np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a),
                               rtol=1e-8)


def test_agv_at_the_papers_loss(table2):
    a, b, q, r = table2.plant.a_tilde, table2.plant.b_tilde, table2.weights.q, table2.weights.r
    eps = 0.48
    res = loss_aware_gain(a, b, q, r, eps)
    assert modified_riccati_residual(res.p, a, b, q, r, eps) < 1e-10
    # the modified Riccati equation (Schenato et al. 2007) written out here, independently
    p = res.p
    g = r + b.T @ p @ b
    rhs = q + a.T @ p @ a - (1 - eps) * a.T @ p @ b @ np.linalg.solve(g, b.T @ p @ a)
    assert np.max(np.abs(p - rhs)) < 1e-8 * np.max(np.abs(p))
    np.testing.assert_allclose(res.gain, -np.linalg.solve(g, b.T @ p @ a), rtol=1e-10)
    # the exact rate: spectral radius of the second-moment operator built with np.kron
    ac = a + b @ res.gain
    t = eps * np.kron(a, a) + (1 - eps) * np.kron(ac, ac)
    assert res.rate == pytest.approx(max(abs(np.linalg.eigvals(t))), rel=1e-10)
    assert res.mean_square_stable and res.kind == "exact"
    assert np.all(np.linalg.eigvalsh(res.p) > 0)


def test_above_the_critical_loss_raises():
    with pytest.raises(NotStabilizableError, match="critical loss"):
        loss_aware_gain([[2.0]], [[1.0]], [[1.0]], [[1.0]], 0.3)  # eps a^2 = 1.2 >= 1


@pytest.mark.parametrize("name", ["tol", "residual_tol"])
@pytest.mark.parametrize("value", [0.0, 1.0, 3.0, -1e-9])
def test_tolerances_must_lie_in_the_open_unit_interval(table2, name, value):
    pl = table2.plant
    with pytest.raises(ValueError, match=rf"{name} must lie in \(0, 1\), got"):
        loss_aware_gain(pl.a_tilde, pl.b_tilde, table2.weights.q, table2.weights.r, 0.3,
                        **{name: value})
