"""The loss-aware cost of one plant as a function of the loss, with a certified bracket.

For a plant (A~, B~) and weights (Q, R), the optimal static gain under i.i.d. actuator loss
eps (:mod:`csc_analysis.bounds.loss_aware`, Schenato et al., Proc. IEEE 95(1), 2007) has the
expected infinite-horizon cost ``c(eps) = x0' P*(eps) x0`` with P* the solution of the
modified Riccati equation

.. math::

    P = g_\\epsilon(P) = Q + \\tilde A' P \\tilde A - (1-\\epsilon)\\tilde A' P \\tilde B
        (R + \\tilde B' P \\tilde B)^{-1} \\tilde B' P \\tilde A .

Every loop of a fleet that shares the plant and weights shares P*(eps): this module computes
it once on a grid of losses ``e_0 = 0 < e_1 < ... < e_{M-1}`` and brackets the cost at any
loss without interpolating.

Facts used (each derived here):

1. **Monotone in the loss.** For fixed P, ``g_eps(P)`` is non-decreasing in eps (the
   subtracted term is PSD), and ``g_eps`` is monotone in P; the value iteration from
   ``P_0 = Q`` is therefore ordered in eps at every step, and so are the limits:
   ``e <= e'`` implies ``P*(e) <= P*(e')``. Hence for ``e_k <= eps <= e_{k+1}``:
   ``x0'P*(e_k)x0 <= c(eps) <= x0'P*(e_{k+1})x0``.
2. **Upper end: the exact cost of a gain.** For any mean-square stabilising K, the cost of
   K at loss eps is ``x0'P_K x0`` with ``P_K = Q + (1-eps)K'RK + eps A~'P_K A~ +
   (1-eps)A_c'P_K A_c`` (a linear equation), and ``P_K >= P*``. Policy iteration (Hewer)
   from a stabilising gain decreases P_K monotonically to P*; ``p_upper[k]`` is the exact
   P_K of its last gain (solved in numpy, not iterated).
3. **Lower end: a checked sub-solution.** ``g_eps`` is a pointwise minimum of affine maps of
   P, so it is concave; with Q >= 0, ``g((1-d)P*) >= (1-d)P* + dQ >= (1-d)P*``. Any P with
   ``g(P) >= P`` lies below P* (iterating g from P increases to the unique fixed point,
   Sinopoli et al., IEEE TAC 2004, for eps below the critical loss). So
   ``p_lower[k] = (1-d) p_upper[k]`` with the smallest d in (1e-10, ..., 1e-2) for which
   ``g(p_lower) - p_lower`` is checked PSD in numpy.
4. **Critical loss** (:func:`critical_loss`). For one input it is analytic on both ends:
   (A~, B~) with i.i.d. input delivery is mean-square stabilisable iff ``eps prod |z|^2 <
   1`` over the controllable eigenvalues with ``|z| >= 1`` and no uncontrollable eigenvalue
   has ``|z| >= 1`` (Elia, Systems & Control Letters 54, 2005; tight for a single input,
   :mod:`csc_analysis.bounds.lmi`), so ``eps_c = 1 / prod |z|^2`` (1 for the AGV, whose
   A~ has eigenvalues 1, 1, 0.2) and the grid runs up to it. (An unpolished LMI bisection
   put the lower end at 0.99915 there, and every loss above it was treated as unservable,
   overstating the least need of a loop at the edge of service.) For several inputs the
   bracket of :func:`csc_analysis.bounds.lmi.max_tolerable_loss` at rho = 1 (upper end:
   solver claim + numpy dual check). Above the upper end the cost is +inf; between the
   grid's last point and it, the upper end of the bracket is +inf (not established) and
   the lower end stays finite. Every grid point's cost is established by its own gain
   (facts 2-3), so the critical loss only decides how far the grid reaches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..bounds.lmi import _eigen_split, max_tolerable_loss
from ..validation import check_positive_int

#: shrink factors tried for the lower end (fact 3 of the module docstring)
_SHRINK = (1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2)
#: the largest shrink :meth:`CostTable.exact_pair` accepts from the upper end's matrix
PAIR_SHRINK = 1e-8


@dataclass(frozen=True, eq=False)
class CostTable:
    """P*(eps) of one plant bracketed on a loss grid (module docstring).

    ``losses`` (M,), ``p_lower``/``p_upper`` (M, n, n) with ``p_lower[k] <= P*(e_k) <=
    p_upper[k]``, ``gains`` (M, m, n) the gain whose exact cost is ``p_upper[k]``,
    ``critical_loss`` the certified bracket (lower, upper) of the critical loss.
    """

    losses: np.ndarray
    p_lower: np.ndarray
    p_upper: np.ndarray
    gains: np.ndarray
    critical_loss: tuple[float, float]
    top_reason: str
    plant: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # (A~, B~, Q, R)

    def bracket(self, x0: np.ndarray, loss_lo, loss_hi) -> tuple[np.ndarray, np.ndarray]:
        """Bounds ``lo <= c(eps) <= hi`` for every eps in ``[loss_lo, loss_hi]`` [cost units].

        ``x0`` (N, n), ``loss_lo``/``loss_hi`` (N,) or broadcastable; NaN losses (no feasible
        split) give +inf on both ends.
        """
        x0 = np.asarray(x0, float)
        lo_e = np.asarray(loss_lo, float)
        hi_e = np.asarray(loss_hi, float)
        shape = np.broadcast_shapes(lo_e.shape, hi_e.shape, x0.shape[:-1])
        lo_e = np.broadcast_to(lo_e, shape)
        hi_e = np.broadcast_to(hi_e, shape)
        x0 = np.broadcast_to(x0, (*shape, x0.shape[-1]))
        m = self.losses.size
        k_lo = np.clip(np.searchsorted(self.losses, np.nan_to_num(lo_e, nan=2.0), "right") - 1,
                       0, m - 1)
        k_hi = np.searchsorted(self.losses, np.nan_to_num(hi_e, nan=2.0), "left")
        pl = self.p_lower[k_lo]
        pu = self.p_upper[np.minimum(k_hi, m - 1)]
        lo = np.einsum("...i,...ij,...j->...", x0, pl, x0)
        hi = np.einsum("...i,...ij,...j->...", x0, pu, x0)
        lo = np.where(np.isnan(lo_e) | (lo_e > self.critical_loss[1]), np.inf, lo)
        hi = np.where(np.isnan(hi_e) | (k_hi >= m), np.inf, hi)
        return lo, hi

    def exact(self, x0: np.ndarray, loss, *, steps: int = 2):
        """The cost at each loss itself, bracketed to ~1e-9: ``(lo, hi, gains)``.

        Batched policy iteration (fact 2) from the grid gain above each loss, scaled by
        ``(1 - e_{k+1}) / (1 - eps)``: if K stabilises at e_{k+1}, the scaled gain
        stabilises at every eps <= e_{k+1} with the same Lyapunov matrix
        (:mod:`csc_analysis.bounds.lmi`, monotonicity in the loss), so every start is
        stabilising. ``hi`` is the exact cost of the returned gain, ``lo`` a checked
        sub-solution (fact 3). Losses above the grid give +inf (and NaN gains).
        """
        x0 = np.asarray(x0, float)
        eps = np.asarray(loss, float)
        hi, p, k, ok = self._policy(x0, eps, steps)
        lo = self._shrink(p, eps, np.isfinite(hi) & ok) * hi
        hi = np.where(ok, hi, np.inf)
        lo = np.where(ok & np.isfinite(lo), lo, np.inf)
        # a loss above the grid: the lower end of the table bracket still holds
        tab_lo, _ = self.bracket(x0, eps, eps)
        lo = np.where(ok, lo, tab_lo)
        return lo, hi, k

    def exact_pair(self, x0: np.ndarray, loss_lo, loss_hi, *, steps: int = 2):
        """``(lo, hi)``: a lower bound of the cost at ``loss_lo`` and the exact cost of a gain
        at ``loss_hi`` (the ends of a split's loss bracket, ``loss_lo <= loss_hi``), with one
        policy iteration instead of two (:meth:`exact` at each end).

        ``hi`` is :meth:`exact`'s. For ``lo`` the matrix P of that gain at ``loss_hi`` is
        shrunk and checked as a sub-solution at ``loss_lo`` (fact 3 holds for any P with
        ``g(P) >= P``, wherever it comes from; P >= P*(loss_hi) >= P*(loss_lo), fact 1, so a
        small shrink passes when the two losses are close); where no shrink up to
        :data:`PAIR_SHRINK` passes (a looser lower end than :meth:`exact`'s), :meth:`exact`
        at ``loss_lo`` gives it. NaN losses: +inf."""
        x0 = np.asarray(x0, float)
        e_lo = np.asarray(loss_lo, float)
        e_hi = np.asarray(loss_hi, float)
        lo = np.full(e_lo.shape, np.inf)
        hi = np.full(e_hi.shape, np.inf)
        f_hi = np.isfinite(e_hi)
        p = np.full((e_hi.size, x0.shape[1], x0.shape[1]), np.inf)
        if f_hi.any():
            h, p_h, _, ok = self._policy(x0[f_hi], e_hi[f_hi], steps)
            hi[f_hi] = np.where(ok, h, np.inf)
            p[f_hi] = p_h
        f_lo = np.isfinite(e_lo)
        todo = f_lo & np.isfinite(hi)
        if todo.any():
            # x0' P x0 = hi: the shrunk P's cost is (1 - d) hi
            lo[todo] = self._shrink(p[todo], e_lo[todo], np.ones(int(todo.sum()), bool),
                                    PAIR_SHRINK) * hi[todo]
        rest = f_lo & ~np.isfinite(lo)
        if rest.any():
            lo[rest] = self.exact(x0[rest], e_lo[rest], steps=steps)[0]
        return lo, hi

    def _policy(self, x0, eps, steps):
        """Policy iteration of :meth:`exact`: ``(hi, P, gains, ok)``, ok = loss on the grid."""
        m = self.losses.size
        k_up = np.searchsorted(self.losses, np.nan_to_num(eps, nan=2.0), "left")
        ok = k_up < m
        kk = np.minimum(k_up, m - 1)
        e_up = self.losses[kk]
        scale = np.where(ok, (1.0 - e_up) / np.maximum(1.0 - eps, 1e-300), 0.0)
        k = self.gains[kk] * scale[:, None, None]
        a, b, q, r = self.plant
        p = _batched_gain_cost(k, a, b, q, r, eps)
        for _ in range(steps):
            fin = np.isfinite(p).all(axis=(1, 2))
            ps = np.where(fin[:, None, None], p, np.eye(a.shape[0])[None])
            k_new = -np.linalg.solve(r[None] + b.T @ ps @ b, b.T @ ps @ a)
            k_new = np.where(fin[:, None, None], k_new, k)
            p_new = _batched_gain_cost(k_new, a, b, q, r, eps)
            better = np.isfinite(p_new[:, 0, 0]) & (
                np.einsum("pi,pij,pj->p", x0, p_new, x0)
                <= np.einsum("pi,pij,pj->p", x0, p, x0))
            k = np.where(better[:, None, None], k_new, k)
            p = np.where(better[:, None, None], p_new, p)
        hi = np.einsum("pi,pij,pj->p", x0, p, x0)
        return hi, p, k, ok

    def _shrink(self, p, eps, todo, most: float = 1.0):
        """``1 - d`` with the least d of :data:`_SHRINK` (up to ``most``) for which ``(1-d)
        P`` is a checked sub-solution at ``eps`` (fact 3); +inf where none is (or not
        ``todo``)."""
        a, b, q, r = self.plant
        lo = np.full(eps.shape, np.inf)
        todo = todo.copy()
        for d in _SHRINK:
            if not todo.any() or d > most:
                break
            pl = (1.0 - d) * p[todo]
            g = _batched_riccati_map(pl, a, b, q, r, eps[todo])
            gap = g - pl
            sc = np.maximum(1.0, np.max(np.abs(pl), axis=(1, 2)))
            good = np.linalg.eigvalsh(0.5 * (gap + np.swapaxes(gap, 1, 2)))[:, 0] >= -1e-15 * sc
            idx = np.flatnonzero(todo)[good]
            lo[idx] = 1.0 - d
            todo[idx] = False
        return lo



def _batched_gain_cost(k, a, b, q, r, eps):
    """P_K for gains (P, m, n) at losses (P,); +inf where K is not mean-square stabilising.

    Stability is read off the same linear solve with right-hand side I: the solution X of
    ``X = I + L_K^*(X)`` is positive definite iff ``r(T_K) < 1`` (Lyapunov's theorem for
    positive operators), so no eigenvalues of the n^2 x n^2 operator are needed.
    """
    n = a.shape[0]
    bad = ~np.isfinite(k).all(axis=(1, 2))
    k = np.where(bad[:, None, None], 0.0, k)
    ac = a[None] + b[None] @ k
    e = eps[:, None, None]
    kron_c = np.einsum("pji,plk->pikjl", ac, ac).reshape(-1, n * n, n * n)
    op = e * np.kron(a.T, a.T)[None] + (1.0 - e) * kron_c
    rhs = q[None] + (1.0 - e) * np.swapaxes(k, 1, 2) @ r[None] @ k
    both = np.concatenate([rhs.reshape(-1, n * n, 1),
                           np.broadcast_to(np.eye(n).reshape(1, n * n, 1),
                                           (rhs.shape[0], n * n, 1))], axis=2)
    with np.errstate(all="ignore"):
        try:
            sol = np.linalg.solve(np.eye(n * n)[None] - op, both)
        except np.linalg.LinAlgError:  # a singular system somewhere: one at a time
            sol = np.full(both.shape, np.nan)
            for i in range(op.shape[0]):
                try:
                    sol[i] = np.linalg.solve(np.eye(n * n) - op[i], both[i])
                except np.linalg.LinAlgError:
                    pass
    p = sol[..., 0].reshape(-1, n, n)
    x = sol[..., 1].reshape(-1, n, n)
    p = 0.5 * (p + np.swapaxes(p, 1, 2))
    x = 0.5 * (x + np.swapaxes(x, 1, 2))
    fin = np.isfinite(x).all(axis=(1, 2)) & np.isfinite(p).all(axis=(1, 2))
    x = np.where(fin[:, None, None], x, -np.eye(n)[None])
    stable = fin & ~bad & (np.linalg.eigvalsh(x)[:, 0] > 0)
    p[~stable] = np.inf
    return p


def _batched_riccati_map(p, a, b, q, r, eps):
    pb = p @ b
    s = r[None] + b.T[None] @ pb
    atpb = a.T[None] @ pb
    return (q[None] + a.T[None] @ p @ a[None]
            - (1.0 - eps)[:, None, None] * atpb @ np.linalg.solve(s, np.swapaxes(pb, 1, 2)
                                                                   @ a[None]))


def _riccati_map(p, a, b, q, r, eps):
    pb = p @ b
    s = r + b.T @ pb
    return q + a.T @ p @ a - (1.0 - eps) * (a.T @ pb) @ np.linalg.solve(s, pb.T @ a)


def _gain_cost(k, a, b, q, r, eps):
    """P_K of fact 2 (exact linear solve), or None if K is not mean-square stabilising."""
    p = _batched_gain_cost(k[None], a, b, q, r, np.array([eps]))[0]
    return p if np.all(np.isfinite(p)) else None


def _policy_iteration(k, a, b, q, r, eps, max_iter=60, tol=1e-14):
    p = _gain_cost(k, a, b, q, r, eps)
    if p is None:
        return None, None
    for _ in range(max_iter):
        k_new = -np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p_new = _gain_cost(k_new, a, b, q, r, eps)
        if p_new is None:
            break
        change = float(np.max(np.abs(p_new - p))) / max(1.0, float(np.max(np.abs(p_new))))
        improved = float(np.max(np.linalg.eigvalsh(p - p_new))) >= 0 or change < 1e-12
        if not improved:
            break
        k, p = k_new, p_new
        if change < tol:
            break
    return k, p


def _lower(p_up, a, b, q, r, eps):
    for d in _SHRINK:
        pl = (1.0 - d) * p_up
        g = _riccati_map(pl, a, b, q, r, eps)
        gap = g - pl
        scale = max(1.0, float(np.max(np.abs(pl))))
        if float(np.linalg.eigvalsh(0.5 * (gap + gap.T))[0]) >= -1e-15 * scale:
            return pl
    return None


def critical_loss(a_tilde, b_tilde) -> tuple[tuple[float, float], str]:
    """Certified bracket ``(lower, upper)`` of the critical loss of (A~, B~) at rate 1 and
    its source (fact 4 of the module docstring): analytic for one input (lower = upper =
    ``1 / prod_{|z| >= 1} |z|^2`` over the controllable eigenvalues, 0 with an
    uncontrollable ``|z| >= 1``, 1 when A~ is Schur), else the LMI bisection's bracket."""
    a = np.asarray(a_tilde, float)
    b = np.asarray(b_tilde, float)
    if b.shape[1] == 1:
        ctrl, unctrl = _eigen_split(a, b)
        if unctrl.size and float(unctrl.max()) >= 1.0:
            return (0.0, 0.0), "analytic: uncontrollable eigenvalue |z| >= 1"
        big = ctrl[ctrl >= 1.0]
        e = 1.0 / float(np.prod(big)) if big.size else 1.0
        return (e, e), "analytic: Elia (2005), single input"
    crit = max_tolerable_loss(a, b, 1.0, polish=False)
    c_lo, c_hi = crit.loss_interval
    c_lo = 0.0 if not np.isfinite(c_lo) else float(c_lo)
    c_hi = 0.0 if not np.isfinite(c_hi) else float(c_hi)
    return (c_lo, c_hi), f"LMI bisection at rho = 1 ({crit.upper_source})"


def loss_grid(top: float, points: int) -> np.ndarray:
    """``e_k = top (1 - exp(-s_k))``, s uniform on [0, ln 1e6]: dense where c(eps) is
    steep (the last point is 1e-6 of ``top`` below it)."""
    s = np.linspace(0.0, np.log(1e6), points)
    return top * -np.expm1(-s)


def cost_table(a_tilde, b_tilde, q, r, *, points: int = 512) -> CostTable:
    """Build the :class:`CostTable` of one plant (module docstring).

    The grid runs from 0 to just below the certified lower end of the critical loss; policy
    iteration is continued upward along it from the LQ gain at eps = 0 (each converged gain
    is tried as the start at the next loss; the grid stops where it no longer stabilises).
    """
    points = check_positive_int("points", points)
    a = np.asarray(a_tilde, float)
    b = np.asarray(b_tilde, float)
    q = np.asarray(q, float)
    r = np.atleast_2d(np.asarray(r, float))
    (c_lo, c_hi), _ = critical_loss(a, b)
    losses = loss_grid(c_lo, points) if c_lo > 0 else np.zeros(1)
    pl, pu, ks, es = [], [], [], []
    reason = "grid complete"
    try:
        p0 = scipy.linalg.solve_discrete_are(a, b, q, r)
        k = -np.linalg.solve(r + b.T @ p0 @ b, b.T @ p0 @ a)
    except (np.linalg.LinAlgError, ValueError):
        losses, reason = losses[:0], "the DARE has no stabilising solution"
    for e in losses:
        k_e, p_e = _policy_iteration(k, a, b, q, r, float(e))
        low = None if p_e is None else _lower(p_e, a, b, q, r, float(e))
        if low is None:
            reason = f"no certified cost at loss {e:.6g} (gain not stabilising or check failed)"
            break
        pl.append(low)
        pu.append(p_e)
        ks.append(k_e)
        es.append(float(e))
        k = k_e
    if not es:
        n, m = b.shape
        return CostTable(np.zeros(1), np.full((1, n, n), np.inf), np.full((1, n, n), np.inf),
                         np.zeros((1, m, n)), (c_lo, c_hi), reason, (a, b, q, r))
    return CostTable(np.array(es), np.array(pl), np.array(pu), np.array(ks), (c_lo, c_hi),
                     reason, (a, b, q, r))
