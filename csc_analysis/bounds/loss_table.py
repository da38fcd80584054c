"""Certified quantities that depend on the loss alone, computed once per plant on a loss grid.

The best mean-square rate over all static gains ``b(eps) = inf_K r(T_K)`` (:func:`.lmi.best_rate`)
and the largest tolerable loss at rate rho ``e(rho) = sup{eps : b(eps) <= rho}``
(:func:`.lmi.max_tolerable_loss`) depend only on the plant (A~, B~) and the loss; a sweep
asks for them at thousands of (loss, rho) pairs. :func:`loss_table` runs the LMI bisection
once, at the nodes ``0 = e_0 < e_1 < ... < e_K = 1`` of a loss grid, and
:func:`best_rate_bracket` / :func:`max_loss_bracket` answer every query from it through a
certified bracket, solver-free.

**Monotonicity in the loss.** *b is nondecreasing on [0, 1].* Proof: let
``e1 < e2 < 1``, K any gain and P > 0 with ``rho P - e2 A~'PA~ - (1-e2) A_c'PA_c >= 0``,
``A_c = A~ + B~K`` (every rate ``rho > r(T_K)`` at e2 has such a P, :mod:`.lmi`). Put
``c = (1-e2)/(1-e1)`` in (0, 1] and ``K' = cK``, so ``A~ + B~K' = (1-c) A~ + c A_c``. By
convexity of ``X -> X'PX`` (Loewner order),
``(1-e1) (A~+B~K')'P(A~+B~K') <= (1-e1)[(1-c) A~'PA~ + c A_c'PA_c]
= (e2-e1) A~'PA~ + (1-e2) A_c'PA_c``, hence
``e1 A~'PA~ + (1-e1)(A~+B~K')'P(A~+B~K') <= e2 A~'PA~ + (1-e2) A_c'PA_c <= rho P``:
K' reaches every rate at e1 that K reaches at e2, so ``b(e1) <= b(e2)``. (At e2 = 1 the
input never arrives and ``b(1) = r(A~)^2 >= b(e1)`` by the same argument with K' = 0.) It
follows that e is nondecreasing in rho, and that
``{eps : b(eps) <= rho}`` is an interval ``[0, e(rho)]`` (or ``[0, e(rho))``).

**Brackets.** With ``e_i <= eps <= e_j`` the neighbouring nodes and ``[l_k, u_k]`` the
certified bracket of b at node k (:class:`~csc_analysis.bounds.lmi.BestRate`):

* lower end of b(eps): ``max(l_i, a(eps))`` (monotonicity; ``a`` the solver-free
  :func:`~csc_analysis.bounds.lmi.analytic_rate_lower_bound`, tight for a single input);
* upper end: the smallest exact rate ``r(T_K)`` at eps among the gains ``c K_j``
  (c = (1-e_j)/(1-eps), the proof's gain) and ``K_i`` (any gain's exact rate is an upper
  bound), each re-certified by :func:`~csc_analysis.bounds.lmi.gain_certificate`, and
  ``u_j`` itself (monotonicity);
* lower end of e(rho): the largest loss at which a gain has a re-certified rate <= rho:
  the last node with ``u_k <= rho``, pushed up by a solver-free bisection whose candidate
  at each loss is the last accepted gain, polished there by Nelder-Mead on ``r(T_K)``;
  upper end: the smallest node with ``l_k > rho``, lowered further by the analytic
  bound's own crossing (no gain reaches rho above either, by monotonicity).

Every end is a certified bound of the same kind as the per-point bisection's
(``kind = "bound"``), so the table's bracket contains the true value, and it overlaps the
per-point bracket (tested in ``tests/test_loss_table.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InvalidArgumentError
from ..validation import as_float_array, check_positive
from .lmi import (
    CLARABEL_ONLY,
    RateLMI,
    _analytic_loss_upper,
    analytic_rate_lower_bounds,
    best_rate,
    gain_certificate,
    gain_certificates,
    polish_gain,
)

#: default loss grid: dense near 0, where the designs' losses and the tolerable losses lie
DEFAULT_NODES = np.unique(np.round(np.concatenate([np.linspace(0.0, 1.0, 201),
                                                   np.linspace(0.0, 0.05, 26),
                                                   np.linspace(0.95, 1.0, 26)]), 12))


@dataclass(frozen=True, eq=False)
class LossTable:
    """b(eps) at the nodes of a loss grid (:func:`loss_table`), ``kind = "bound"``.

    ``rate_lower[k] <= b(losses[k]) <= rate_upper[k]``; ``gains[k]`` reaches
    ``rate_upper[k]`` at ``losses[k]`` and was re-certified (``verified[k]``; where False,
    ``rate_upper[k]`` is ``inf`` and the gain is unusable).
    """

    a_tilde: np.ndarray
    b_tilde: np.ndarray
    losses: np.ndarray
    rate_lower: np.ndarray
    rate_upper: np.ndarray
    gains: np.ndarray
    verified: np.ndarray
    n_solves: int
    kind: str = "bound"


def loss_table(a_tilde, b_tilde, losses=None, *, tol: float = 1e-6) -> LossTable:
    """Run :func:`~csc_analysis.bounds.lmi.best_rate` once at each node (one compiled
    :class:`~csc_analysis.bounds.lmi.RateLMI`, each node warm-started from the previous
    node's gain). ``losses``: increasing nodes in [0, 1] including 0 and 1 (default
    :data:`DEFAULT_NODES`)."""
    check_positive("tol", tol)
    nodes = DEFAULT_NODES if losses is None else as_float_array("losses", losses).ravel()
    if nodes.size < 2 or nodes[0] != 0.0 or nodes[-1] != 1.0 or np.any(np.diff(nodes) <= 0):
        raise InvalidArgumentError(f"losses must increase strictly from 0 to 1, got {nodes!r}")
    lmi = RateLMI(a_tilde, b_tilde, CLARABEL_ONLY)
    a_t, b_t = lmi.a_tilde, lmi.b_tilde
    m, n = b_t.shape[1], a_t.shape[0]
    lo, hi = np.empty(nodes.size), np.empty(nodes.size)
    gains = np.zeros((nodes.size, m, n))
    ok = np.zeros(nodes.size, bool)
    prev, solves = None, 0
    for k, e in enumerate(nodes):
        r = best_rate(a_t, b_t, float(e), tol=tol, initial_gain=prev, lmi=lmi)
        solves += r.n_solves
        lo[k], hi[k] = r.rate_interval
        ok[k] = bool(r.certificate_verified)
        if ok[k]:
            gains[k] = r.gain
            prev = r.gain
        else:
            hi[k] = np.inf
    return LossTable(a_t, b_t, nodes, lo, hi, gains, ok, solves)


def best_rate_bracket(table: LossTable, losses) -> tuple[np.ndarray, np.ndarray]:
    """Certified ``(lower, upper)`` of b(eps) at each loss (module docstring), solver-free.

    ``losses`` in [0, 1], any shape (NaN gives a NaN bracket); returns two arrays of
    that shape. All losses at once: one batch of gain re-certifications
    (:func:`~csc_analysis.bounds.lmi.gain_certificates`) and one eigenvalue split for the
    analytic bound.
    """
    eps = np.asarray(losses, dtype=float)
    outside = np.isfinite(eps) & ((eps < 0.0) | (eps > 1.0)) | np.isinf(eps)
    if outside.any():
        raise InvalidArgumentError(f"losses must lie in [0, 1] (or be NaN), got "
                                   f"{eps[outside].ravel()[0]!r}")
    flat = eps.ravel()
    lower, upper = np.full(flat.size, np.nan), np.full(flat.size, np.nan)
    q = np.flatnonzero(np.isfinite(flat))  # no loss, no bracket
    if q.size:
        e = flat[q]
        nodes = table.losses
        i = np.searchsorted(nodes, e, side="right") - 1
        j = np.searchsorted(nodes, e, side="left")
        lo = np.maximum(table.rate_lower[i],
                        analytic_rate_lower_bounds(table.a_tilde, table.b_tilde, e))
        hi = table.rate_upper[j].astype(float)
        # the proof's gain c K_j (c = (1-e_j)/(1-eps)) and K_i, re-certified at eps
        use_j = table.verified[j]
        use_i = table.verified[i] & (i != j)
        c = np.where(e < nodes[j], (1.0 - nodes[j]) / np.where(e < 1.0, 1.0 - e, 1.0), 1.0)
        cand = np.concatenate([c[use_j, None, None] * table.gains[j[use_j]],
                               table.gains[i[use_i]]])
        owner = np.concatenate([np.flatnonzero(use_j), np.flatnonzero(use_i)])
        rate, ok = gain_certificates(table.a_tilde, table.b_tilde, cand,
                                     np.concatenate([e[use_j], e[use_i]]))
        np.minimum.at(hi, owner, np.where(ok, rate, np.inf))
        lower[q], upper[q] = np.minimum(lo, hi), hi
    return lower.reshape(eps.shape), upper.reshape(eps.shape)


def _reaches(table: LossTable, gains, loss: float, rho: float):
    """The first of ``gains`` whose re-certified exact rate at ``loss`` is <= rho, then the
    first of them polished at ``loss`` (Nelder-Mead, stopping at rho); None if none."""
    for g in gains:
        cert = gain_certificate(table.a_tilde, table.b_tilde, g, loss)
        if cert.verified and cert.exact_rate <= rho:
            return g
    g = polish_gain(table.a_tilde, table.b_tilde, gains[0], loss, rounds=1, target=rho)
    cert = gain_certificate(table.a_tilde, table.b_tilde, g, loss)
    return g if cert.verified and cert.exact_rate <= rho else None


def max_loss_bracket(table: LossTable, rho, *, iterations: int = 30) -> tuple[np.ndarray,
                                                                               np.ndarray]:
    """Certified ``(lower, upper)`` of e(rho) at each rho (module docstring), solver-free.

    ``lower`` is NaN and ``upper`` 0 where no gain reaches rho even without loss; each
    distinct rho is computed once.
    """
    rhos = as_float_array("rho", rho)
    uniq, inv = np.unique(rhos.ravel(), return_inverse=True)
    lo_u, hi_u = np.empty(uniq.size), np.empty(uniq.size)
    nodes = table.losses
    for q, r in enumerate(uniq):
        r = float(check_positive("rho", r))
        above = np.flatnonzero(table.rate_lower > r)
        hi = float(nodes[above[0]]) if above.size else 1.0
        hi = min(hi, _analytic_loss_upper(table.a_tilde, table.b_tilde, r)[0])
        good = [k for k in range(nodes.size) if table.verified[k] and table.rate_upper[k] <= r
                and nodes[k] <= hi]
        if not good:
            lo_u[q], hi_u[q] = np.nan, (0.0 if table.rate_lower[0] > r else hi)
            continue
        k = max(good)
        a, b = float(nodes[k]), hi
        best = table.gains[k]
        for _ in range(iterations if a < b else 0):
            # solver-free bisection (feasibility is an interval [0, e(rho)]); every
            # accepted loss rests on a gain re-certified there
            mid = 0.5 * (a + b)
            g = _reaches(table, (best,), mid, r)
            if g is not None:
                a, best = mid, g
            else:
                b = mid
        lo_u[q], hi_u[q] = a, hi
    return lo_u[inv].reshape(rhos.shape), hi_u[inv].reshape(rhos.shape)
