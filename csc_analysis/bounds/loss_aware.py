"""The loss-aware baseline: optimal static LQ gain under i.i.d. actuator loss.

For ``X_{t+1} = A~ X_t + eta_t B~ U_t``, ``eta_t ~ Bernoulli(1 - eps)`` i.i.d. and
acknowledged (TCP-like), the infinite-horizon cost ``E sum X'QX + eta U'RU`` is minimised
by ``U = K X`` with the modified Riccati equation (Schenato, Sinopoli, Franceschetti, Poolla,
Sastry, "Foundations of control and estimation over lossy networks", Proc. IEEE 95(1),
2007, Eq. (22)-(23) with arrival probability nu = 1 - eps):

.. math::

    P = Q + \\tilde A' P \\tilde A - (1-\\epsilon)\\, \\tilde A' P \\tilde B
        (R + \\tilde B' P \\tilde B)^{-1} \\tilde B' P \\tilde A, \\qquad
    K = -(R + \\tilde B' P \\tilde B)^{-1} \\tilde B' P \\tilde A .

A solution exists iff eps is below a critical loss (scalar plant: ``eps a^2 < 1``); it is
found here by the fixed-point iteration from P = Q (monotone non-decreasing), and the
residual of the equation is checked. The gain's exact mean-square rate (spectral radius of
the second-moment operator, :mod:`.mean_square`) is reported beside it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import NotStabilizableError
from ..validation import (
    check_matrix,
    check_probability,
    check_square,
    check_symmetric_psd,
    check_tolerance,
)
from .mean_square import _rate


@dataclass(frozen=True, eq=False)
class LossAwareGain:
    """Result of :func:`loss_aware_gain`. ``rate`` is exact (``kind = "exact"``) for
    ``gain`` at ``loss``; ``residual`` is the max-abs residual of the modified Riccati
    equation relative to ``max(1, |P|)``."""

    gain: np.ndarray
    p: np.ndarray
    loss: float
    rate: float
    residual: float
    iterations: int
    mean_square_stable: bool
    kind: str = "exact"


def modified_riccati_residual(p, a_tilde, b_tilde, q, r, loss: float) -> float:
    """Relative residual of the modified Riccati equation at ``p``."""
    p = np.asarray(p, float)
    a_t, b_t = np.asarray(a_tilde, float), np.asarray(b_tilde, float)
    s = np.atleast_2d(r) + b_t.T @ p @ b_t
    rhs = (q + a_t.T @ p @ a_t
           - (1.0 - loss) * a_t.T @ p @ b_t @ np.linalg.solve(s, b_t.T @ p @ a_t))
    return float(np.max(np.abs(p - rhs)) / max(1.0, float(np.max(np.abs(p)))))


def loss_aware_gain(a_tilde, b_tilde, q, r, loss: float, *, tol: float = 1e-13,
                    max_iter: int = 200_000, residual_tol: float = 1e-8) -> LossAwareGain:
    """Optimal static LQ gain under i.i.d. actuator loss eps (module docstring).

    Parameters
    ----------
    a_tilde, b_tilde : the discrete plant (A~, B~).
    q, r : the weights Q (PSD, n x n) and R (PD, m x m) of ``ControlCost``.
    loss : eps in [0, 1] (at eps = 1 no command arrives; a solution exists only for stable A~).
    tol : stop when the relative change of P falls below ``tol``; in (0, 1).
    residual_tol : the largest accepted relative residual of the modified Riccati equation;
        in (0, 1).

    Raises
    ------
    NotStabilizableError
        When the iteration diverges or does not converge (eps at or above the critical
        loss, or (A~, B~) not stabilisable).
    """
    a_t = check_square("a_tilde", a_tilde)
    n = a_t.shape[0]
    b_t = check_matrix("b_tilde", b_tilde, (n, None))
    q = check_symmetric_psd("q", q, n)
    r = check_symmetric_psd("r", np.atleast_2d(r), b_t.shape[1], definite=True)
    eps = float(check_probability("loss", loss))
    check_tolerance("tol", tol)
    check_tolerance("residual_tol", residual_tol)
    keep = 1.0 - eps
    p = q.copy()
    it = 0
    for _ in range(max_iter):
        it += 1
        pb = p @ b_t
        s = r + b_t.T @ pb
        new = q + a_t.T @ p @ a_t - keep * (a_t.T @ pb) @ np.linalg.solve(s, pb.T @ a_t)
        new = 0.5 * (new + new.T)
        scale = float(np.max(np.abs(new)))
        if not np.isfinite(scale) or scale > 1e15:
            raise NotStabilizableError(
                f"the modified Riccati iteration diverges at loss = {eps:g}: the loss is at or "
                "above the critical loss of this plant (scalar plant: eps a^2 >= 1)")
        change = float(np.max(np.abs(new - p))) / max(1.0, scale)
        p = new
        if change < tol:
            break
    else:
        raise NotStabilizableError(f"the modified Riccati iteration did not converge in "
                                   f"{max_iter} steps at loss = {eps:g} (near the critical "
                                   "loss?)")
    res = modified_riccati_residual(p, a_t, b_t, q, r, eps)
    if not res <= residual_tol:
        raise NotStabilizableError(f"the modified Riccati solution failed its residual check "
                                   f"({res:.3g} > {residual_tol:g})")
    k = -np.linalg.solve(r + b_t.T @ p @ b_t, b_t.T @ p @ a_t)
    rate = float(_rate(a_t, b_t, k, np.asarray(eps)))
    return LossAwareGain(k, p, eps, rate, res, it, rate < 1.0)
