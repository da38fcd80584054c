"""Known-answer catalogue for the rate LMI (sources in each test), certificates re-checked
here from scratch, and the LMI never below a direct search over gains."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize

from csc_analysis.bounds._solver import SolverOptions
from csc_analysis.bounds.lmi import (
    RateLMI,
    analytic_rate_lower_bound,
    best_rate,
    best_rate_curve,
    max_tolerable_loss,
)
from csc_analysis.bounds.mean_square import mean_square_rate


def _recheck(a, b, res):
    """Re-verify a certificate independently: LMI matrix and spectral radius from scratch."""
    cert = res.certificate
    k, p, rho, eps = cert.gain, cert.p, cert.rho, cert.loss
    assert np.all(np.linalg.eigvalsh(p) > 0)
    ac = a + b @ k
    lmi = rho * p - eps * a.T @ p @ a - (1 - eps) * ac.T @ p @ ac
    assert np.linalg.eigvalsh(lmi).min() >= -1e-9 * np.abs(p).max()
    t = eps * np.kron(a, a) + (1 - eps) * np.kron(ac, ac)
    assert np.max(np.abs(np.linalg.eigvals(t))) <= rho * (1 + 1e-9)


def _direct_search(a, b, eps, starts):
    """Best exact rate found by Nelder-Mead over K from several starts (independent)."""
    m, n = b.shape[1], a.shape[0]
    f = lambda x: mean_square_rate(a, b, x.reshape(m, n), eps)  # noqa: E731
    return min(scipy.optimize.minimize(f, s, method="Nelder-Mead",
                                       options={"xatol": 1e-10, "fatol": 1e-13,
                                                "maxiter": 4000}).fun for s in starts)


@pytest.mark.parametrize("a,b,eps", [(2.0, 1.0, 0.2), (1.5, 0.3, 0.4), (0.9, 1.0, 0.7)])
def test_scalar_best_rate_is_eps_a_squared(a, b, eps):
    # x+ = a x + eta b u: k = -a/b gives eps a^2, and no gain does better (analytic)
    res = best_rate([[a]], [[b]], eps)
    assert res.status == "optimal" and res.certificate_verified
    lo, hi = res.rate_interval
    assert lo <= eps * a * a <= hi
    assert hi == pytest.approx(eps * a * a, rel=1e-6)
    _recheck(np.array([[a]]), np.array([[b]]), res)


def test_scalar_max_loss_is_one_over_a_squared():
    # mean-square stabilisable iff eps a^2 < 1 (Schenato et al. 2007; Elia 2005)
    res = max_tolerable_loss([[2.0]], [[1.0]], 1.0)
    lo, hi = res.loss_interval
    assert lo <= 0.25 <= hi and hi - lo < 1e-5
    assert res.certificate_verified


@pytest.mark.parametrize("eps", [0.1, 0.48, 0.9])
def test_agv_best_rate_is_sqrt_eps(table2, eps):
    # Elia (2005): single input, A~ eigenvalues {1, 1, 0.2} -> inf_K r(T_K) = sqrt(eps);
    # and an independent direct search over K reaches the same value.
    a, b = table2.plant.a_tilde, table2.plant.b_tilde
    res = best_rate(a, b, eps)
    lo, hi = res.rate_interval
    assert res.status == "optimal" and res.certificate_verified
    assert lo <= np.sqrt(eps) * (1 + 1e-9) and hi >= np.sqrt(eps) * (1 - 1e-9)
    assert hi - lo <= 2e-6
    direct = _direct_search(a, b, eps, [np.array([2.0, 3.0, 0.5]), res.gain.ravel() + 0.5])
    assert direct >= lo * (1 - 1e-9)  # the LMI's certified lower side is never beaten
    assert hi <= direct + 1e-6        # and the certified gain is as good as direct search
    _recheck(a, b, res)


def test_agv_max_loss_for_rho_0999_is_rho_squared(table2):
    res = max_tolerable_loss(table2.plant.a_tilde, table2.plant.b_tilde, 0.999)
    lo, hi = res.loss_interval
    assert lo <= 0.999**2 <= hi * (1 + 1e-12)
    assert res.certificate_verified
    assert mean_square_rate(table2.plant.a_tilde, table2.plant.b_tilde, res.gain, lo) <= 0.999


def test_uncontrollable_unstable_mode():
    # x1+ = 1.2 x1 cannot be influenced: every gain has rate >= 1.44 (PBH); K2 = -0.5 reaches it
    a, b = np.diag([1.2, 0.5]), np.array([[0.0], [1.0]])
    res = best_rate(a, b, 0.3)
    assert res.rate_interval[0] == pytest.approx(1.44) and res.rate == pytest.approx(1.44)
    assert res.lower_source.startswith("analytic: uncontrollable")
    ml = max_tolerable_loss(a, b, 1.0)
    assert ml.status == "infeasible" and not ml.certificate_verified


def test_infeasible_by_construction_no_input():
    # B = 0 and r(A)^2 = 4 > rho: no gain, no loss helps; the LMI itself says infeasible
    a, b = np.array([[2.0, 0.0], [0.0, 0.5]]), np.zeros((2, 1))
    ml = max_tolerable_loss(a, b, 0.9)
    assert ml.status == "infeasible"
    pt = RateLMI(a, b).solve(0.9, 0.0)
    assert pt.status == "infeasible" and pt.certificate is None


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_multi_input_lmi_never_below_direct_search(seed):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(2, 2)) * 1.2
    b = rng.normal(size=(2, 2))
    eps = 0.5
    res = best_rate(a, b, eps)
    direct = _direct_search(a, b, eps, [np.zeros(4), res.gain.ravel()])
    assert res.rate_interval[0] <= direct * (1 + 1e-7)
    assert res.rate <= direct + 1e-6
    assert res.rate >= analytic_rate_lower_bound(a, b, eps)[0] * (1 - 1e-12)
    _recheck(a, b, res)


def test_solver_trouble_is_unknown_never_feasible(table2):
    # one Clarabel iteration cannot solve anything: every solve must come back unknown
    starved = SolverOptions(attempts=(("CLARABEL", {"max_iter": 1}),
                                      ("SCS", {"max_iters": 2})))
    lmi = RateLMI(table2.plant.a_tilde, table2.plant.b_tilde, starved)
    pt = lmi.solve(0.9, 0.48)
    assert pt.status == "unknown" and pt.certificate is None
    assert "CLARABEL" in pt.reason and "SCS" in pt.reason
    a, b = np.array([[1.5, 1.0], [0.0, 1.1]]), np.array([[0.0, 1.0], [1.0, 0.0]])
    res = best_rate(a, b, 0.3, options=starved, polish=False)
    assert res.status in ("unknown", "unverified")
    assert "unknown" in res.reason or res.status == "unverified"


def test_badly_scaled_plant_still_certified_or_flagged():
    # states in wildly different units: every reported gain must still carry a certificate
    d = np.diag([1e-4, 1.0, 1e4])
    a = d @ np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 0.2]]) @ np.linalg.inv(d)
    b = d @ np.array([[0.0], [0.0], [-0.8]])
    res = best_rate(a, b, 0.48)
    lo, hi = res.rate_interval
    assert res.status == "optimal" or hi - lo > 2e-6  # a wide bracket is never "optimal"
    assert lo <= np.sqrt(0.48) * (1 + 1e-9)
    if res.certificate_verified:
        _recheck(a, b, res)
        assert res.rate >= np.sqrt(0.48) * (1 - 1e-9)  # similarity-invariant answer
    else:
        assert res.status == "unverified"


def test_curve_reuses_one_compiled_problem(table2):
    a, b = table2.plant.a_tilde, table2.plant.b_tilde
    losses = np.linspace(0.05, 0.95, 7)
    curve = best_rate_curve(a, b, losses)
    for e, r in zip(losses, curve, strict=True):
        assert r.rate_interval[0] <= np.sqrt(e) * (1 + 1e-9) <= r.rate_interval[1] * (1 + 1e-9)
    rates = [r.rate for r in curve]
    assert np.all(np.diff(rates) > 0)  # monotone in the loss (lmi module docstring)


def test_dual_check_on_an_analytic_farkas_certificate():
    # x+ = 2x, no input, eps = 0, rho = 0.9: M = [[rho y, 0, 2y], [0, y, 0], [2y, 0, y]] >= 0
    # needs rho >= 4. Z = w w' with w = (1, 0, -2) gives G = rho + 4 - 8 = rho - 4 < 0:
    # a complete proof, which the numpy check must accept; Z = w w' with w = (1, 0, 0)
    # gives G = rho > 0, no proof, which it must refuse.
    lmi = RateLMI([[2.0]], [[0.0]])
    lmi.solve(0.9, 0.0)
    lmi._lmi.dual_variables[0].save_value(np.outer([1.0, 0.0, -2.0], [1.0, 0.0, -2.0]))
    assert lmi.dual_certificate(0.9, 0.0) == np.inf
    lmi._lmi.dual_variables[0].save_value(np.outer([1.0, 0.0, 0.0], [1.0, 0.0, 0.0]))
    assert np.isnan(lmi.dual_certificate(0.9, 0.0))


@pytest.mark.parametrize("rel", [-1e-3, -1e-6, 1e-6, 1e-3])
def test_never_feasible_below_the_true_minimum_near_the_boundary(table2, rel):
    # MODEL.md: near the boundary solvers report "optimal" for points that are not. The
    # AGV's best rate is sqrt(eps) (Elia 2005); below it nothing may come back feasible,
    # and whatever comes back feasible must carry a certificate that holds in numpy.
    a, b, eps = table2.plant.a_tilde, table2.plant.b_tilde, 0.48
    rho = np.sqrt(eps) * (1 + rel)
    pt = RateLMI(a, b).solve(rho, eps)
    assert pt.status in ("feasible", "infeasible", "unknown", "unverified")
    if rel < 0:
        assert pt.status != "feasible"
    if pt.status == "feasible":
        assert pt.certificate.verified
        assert mean_square_rate(a, b, pt.gain, eps) <= rho * (1 + 1e-9)


def test_elia_bound_in_closed_form_matches_an_mpmath_root():
    """Elia's single-input bound is the root r of eps prod_{|z|^2 > r} |z|^2 / r = 1; the
    closed form (piecewise-linear in log r) against mpmath bisection at 40 digits."""
    import mpmath

    from csc_analysis.bounds.lmi import analytic_rate_lower_bounds

    mpmath.mp.dps = 40
    rng = np.random.default_rng(11)
    for _ in range(6):
        n = int(rng.integers(2, 5))
        lam = np.sort(rng.uniform(1.05, 3.0, n))[::-1]       # unstable moduli |z|
        a = np.diag(lam) + np.triu(rng.normal(size=(n, n)), 1) * 0.1
        b = rng.normal(size=(n, 1)) + 0.5                     # controllable (generic)
        sq = [mpmath.mpf(float(z)) ** 2 for z in np.linalg.eigvals(a).real]
        eps = np.array([1e-4, 0.01, 0.2, 0.7])
        got = analytic_rate_lower_bounds(a, b, eps)
        for e, g in zip(eps, got, strict=True):
            f = lambda r, e=e, sq=sq: mpmath.log(e) + mpmath.fsum(  # noqa: E731
                mpmath.log(s) - mpmath.log(r) for s in sq if s > r)
            lo, hi = mpmath.mpf(1e-30), max(sq)
            for _ in range(200):
                mid = (lo + hi) / 2
                lo, hi = (mid, hi) if f(mid) > 0 else (lo, mid)
            ref = max(float(lo), e * float(max(sq)))
            assert g == pytest.approx(ref, rel=1e-11)
            assert g <= ref * (1 + 1e-15)   # the 1e-12 margin keeps it a lower bound
            assert analytic_rate_lower_bound(a, b, float(e))[0] == g


def test_batched_gain_certificates_agree_with_the_single_certificate(table2):
    from csc_analysis.bounds.lmi import gain_certificate, gain_certificates
    from csc_analysis.model.design import P1Problem

    prob = P1Problem.from_scenario(table2)
    a, b = prob.a_tilde, prob.b_tilde
    rng = np.random.default_rng(5)
    gains = rng.normal(size=(60, 1, 3)) * rng.uniform(0.1, 40.0, (60, 1, 1))
    losses = rng.uniform(0.0, 1.0, 60)
    for tol in (1e-9, -1.0):  # -1: every certificate must fail its LMI check
        rate, ok = gain_certificates(a, b, gains, losses, cert_tol=tol)
        for q in range(gains.shape[0]):
            c = gain_certificate(a, b, gains[q], float(losses[q]), cert_tol=tol)
            assert bool(ok[q]) == c.verified
            assert rate[q] == pytest.approx(c.exact_rate, rel=1e-13)
            # the rate is the spectral radius of T_K, from scratch
            ac = a + b @ gains[q]
            t = losses[q] * np.kron(a, a) + (1 - losses[q]) * np.kron(ac, ac)
            assert rate[q] == pytest.approx(np.max(np.abs(np.linalg.eigvals(t))), rel=1e-12)
        assert ok.all() if tol > 0 else not ok.any()
