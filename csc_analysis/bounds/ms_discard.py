"""Boxes of gains on which the exact mean-square rate provably exceeds rho.

A branch and bound for a design problem with the exact condition ``r(T_K(eps)) <= rho``
(``stability = "mean_square"`` or ``"both"``, :mod:`csc_analysis.model.stability`) may
discard a box of gains only if no gain of it meets the condition. The proof is
:func:`~csc_analysis.model.stability.rate_exceeds_on_box` (Collatz-Wielandt on the PSD
cone: a PSD ``S`` with ``T_K(S) - rho S > 0`` for every K of the box), which holds for any
PSD ``S``; this module chooses ``S``:

1. the Perron eigenmatrix of ``T_{K_c}`` at the box's centre (free, and enough wherever it
   is well conditioned);
2. where that fails, the separating matrix of the nearest centre already solved for (a
   matrix that proves a box proves its neighbours too while the margin lasts);
3. where that fails too, a new separating matrix at the centre
   (:class:`~csc_analysis.bounds.mean_square.SeparatingMatrix`: the PSD ``S`` of trace 1
   maximising the least eigenvalue of ``T_{K_c}(S) - rho S``, one small compiled SDP),
   for at most ``per_round`` boxes of least bound per call.

The Perron matrix fails where the closed loop keeps a Jordan block of A~ (Table II's
double eigenvalue 1: at small gains it is nearly rank one, and the whitened test has no
margin); the separating matrix is then ill-conditioned but proves the box. Whatever the
matrix, a box is discarded only on the proof, outside the SDP solver.
"""

from __future__ import annotations

import numpy as np

from ..model.stability import mean_square_rates, rate_exceeds_on_box
from .mean_square import SeparatingMatrix


class MeanSquareDiscard:
    """The discard test of a branch and bound on K at one loss (module docstring).

    Parameters
    ----------
    a_tilde, b_tilde : A~ (n, n), B~ (n, m).
    loss : eps, the loss at which the rate is bounded.
    rho : the cap.
    per_round : new separating matrices per call, at most.
    cache : separating matrices kept (the oldest are dropped).
    """

    def __init__(self, a_tilde, b_tilde, loss: float, rho: float, per_round: int = 16,
                 cache: int = 4096) -> None:
        self.a = np.asarray(a_tilde, float)
        self.b = np.asarray(b_tilde, float)
        self.n, self.m = self.a.shape[0], self.b.shape[1]
        self.loss = float(loss)
        self.rho = float(rho)
        self.per_round = int(per_round)
        self.cache = int(cache)
        self._centres: list[np.ndarray] = []
        self._mats: list[np.ndarray] = []
        self._sdp = None
        self.sdp_solves = 0

    def __call__(self, centres, radius, lower=None, best: float = np.inf):
        """Which boxes to discard, and which are undecided.

        Parameters
        ----------
        centres : (boxes, m * n) gains at the box centres (row-major K).
        radius : (boxes,) bounds on ``|K - K_c|_F`` over each box.
        lower : (boxes,) the boxes' cost bounds (orders the new SDPs; boxes with a bound
            at or above ``best`` get none).
        best : the incumbent's cost.

        Returns
        -------
        (discard, undecided): bool arrays (boxes,). ``discard`` is proved (no gain of the
        box has rate <= rho); ``undecided`` marks boxes whose centre's rate exceeds rho
        but which were not proved (split them along their widest side: the proof needs a
        smaller radius).
        """
        kc = np.asarray(centres, float).reshape(-1, self.m, self.n)
        rad = np.asarray(radius, float).reshape(-1)
        eps = (self.loss, self.loss)
        rate = mean_square_rates(self.a, self.b, kc, self.loss)
        out = rate_exceeds_on_box(self.a, self.b, kc, 0.0, eps, self.rho, radius=rad)
        cand = ~out & (rate > self.rho)
        if lower is not None:
            cand &= np.asarray(lower, float).reshape(-1) < best
        if cand.any() and self._centres:
            idx = np.flatnonzero(cand)
            cc = np.array(self._centres)
            near = np.argmin(((kc[idx].reshape(idx.size, 1, -1)
                               - cc[None]) ** 2).sum(axis=-1), axis=1)
            out[idx] = rate_exceeds_on_box(self.a, self.b, kc[idx], 0.0, eps, self.rho,
                                           radius=rad[idx], s=np.array(self._mats)[near])
        need = np.flatnonzero(cand & ~out)
        if need.size and self.per_round > 0:
            if lower is not None:
                need = need[np.argsort(np.asarray(lower, float).reshape(-1)[need],
                                       kind="stable")]
            for i in need[:self.per_round]:
                s = self._separating(kc[i])
                if s is None:
                    continue
                out[i] = rate_exceeds_on_box(self.a, self.b, kc[i:i + 1], 0.0, eps, self.rho,
                                             radius=rad[i:i + 1], s=s)[0]
        return out, ~out & (rate > self.rho)

    def _separating(self, k: np.ndarray):
        if self._sdp is None:
            self._sdp = SeparatingMatrix(self.n)
        s, _ = self._sdp(self.a, self.b, k, self.loss, self.rho)
        self.sdp_solves += 1
        if s is not None:
            self._centres.append(k.reshape(-1).copy())
            self._mats.append(s)
            if len(self._centres) > self.cache:
                del self._centres[0], self._mats[0]
        return s
