"""Exact mean-square analysis of the lossy loop ``StateFunc`` for a static gain.

With i.i.d. delivery ``eta ~ Bernoulli(1 - eps)`` and full state feedback, the loop
``X_{t+1} = (A~ + eta B~ K) X_t`` has second moment ``S_t = E[X_t X_t']`` obeying

.. math::

    S_{t+1} = \\epsilon \\tilde A S_t \\tilde A' + (1-\\epsilon) A_c S_t A_c',
    \\qquad A_c = \\tilde A + \\tilde B K,

i.e. ``vec(S_{t+1}) = T_K vec(S_t)`` with the second-moment operator

.. math::

    T_K = \\epsilon\\, \\tilde A \\otimes \\tilde A + (1-\\epsilon)\\, A_c \\otimes A_c .

Its spectral radius ``r(T_K)`` is the exact asymptotic per-step rate of ``E[X_t' P X_t]``
for every P > 0 (a rate of the *squared* norm: compare it with Theorem 4's rho, not with
its square root), and the loop is mean-square stable iff ``r(T_K) < 1`` (Costa, Fragoso,
Marques, "Discrete-time Markov jump linear systems", 2005, Thm 3.9; Schenato et al.,
Proc. IEEE 95(1), 2007). ``T_K`` maps PSD matrices to PSD matrices and ``T_K - eps
A~(x)A~`` does too, so ``r(T_K) >= eps r(A~)^2`` for every K (Krein-Rutman monotonicity):
no gain beats ``eps r(A~)^2``.

Here the rate is exact for the loop with the true state; the paper's loop feeds back an
estimate, whose error adds a forcing term but does not change the rate of the
homogeneous part.
"""

from __future__ import annotations

import numpy as np

from ..errors import DimensionError
from ..validation import as_float_array, check_matrix, check_probability, check_square


def _operator(a_t: np.ndarray, b_t: np.ndarray, k: np.ndarray, eps: np.ndarray) -> np.ndarray:
    n = a_t.shape[0]
    a_c = a_t + np.einsum("ij,...jk->...ik", b_t, k)
    kron_a = np.kron(a_t, a_t)
    kron_c = np.einsum("...ij,...kl->...ikjl", a_c, a_c).reshape((*a_c.shape[:-2], n * n, n * n))
    e = np.asarray(eps, dtype=float)[..., None, None]
    return e * kron_a + (1.0 - e) * kron_c


def _check(a_tilde, b_tilde, gain, loss):
    a_t = check_square("a_tilde", a_tilde)
    n = a_t.shape[0]
    b_t = check_matrix("b_tilde", b_tilde, (n, None))
    k = as_float_array("gain", gain)
    m = b_t.shape[1]
    if k.ndim == 1 and m == 1 and k.shape[0] == n:
        k = k[None, :]
    if k.ndim < 2 or k.shape[-2:] != (m, n):
        raise DimensionError(f"gain: expected shape (..., {m}, {n}) but found {k.shape}")
    eps = check_probability("loss", loss)
    try:
        np.broadcast_shapes(k.shape[:-2], eps.shape)
    except ValueError as exc:
        raise DimensionError(f"loss: shape {eps.shape} does not broadcast with the batch "
                             f"shape {k.shape[:-2]} of gain") from exc
    return a_t, b_t, k, eps


def second_moment_operator(a_tilde, b_tilde, gain, loss) -> np.ndarray:
    """The second-moment operator ``T_K`` (module docstring) [dimensionless].

    Parameters
    ----------
    a_tilde : A~, shape (n, n).
    b_tilde : B~, shape (n, m).
    gain : K in the paper's convention U = K X, shape (m, n) or (..., m, n) (a length-n
        vector is accepted when m = 1).
    loss : eps in [0, 1], the probability that a command is lost; broadcasts with the batch
        axes of ``gain``.

    Returns
    -------
    T_K of shape (..., n^2, n^2), acting on ``vec(E[X X'])`` (row-major vec).
    """
    a_t, b_t, k, eps = _check(a_tilde, b_tilde, gain, loss)
    return _operator(a_t, b_t, k, eps)


def _rate(a_t, b_t, k, eps) -> np.ndarray:
    return np.max(np.abs(np.linalg.eigvals(_operator(a_t, b_t, k, eps))), axis=-1)


def mean_square_rate(a_tilde, b_tilde, gain, loss) -> np.ndarray | float:
    """Exact mean-square rate ``r(T_K)``: spectral radius of :func:`second_moment_operator`.

    ``E[X_t' P X_t]`` decays (or grows) like ``r(T_K)^t``; the loop is mean-square stable iff
    the value is < 1. Vectorised: ``gain`` of shape (..., m, n) gives shape (...); a single
    gain gives a float.
    """
    a_t, b_t, k, eps = _check(a_tilde, b_tilde, gain, loss)
    out = _rate(a_t, b_t, k, eps)
    return float(out) if out.ndim == 0 else out


def rate_lower_bound(a_tilde, loss) -> float:
    """``eps r(A~)^2``: no gain has a smaller mean-square rate (module docstring)."""
    a_t = check_square("a_tilde", a_tilde)
    eps = float(check_probability("loss", loss))
    return eps * float(np.max(np.abs(np.linalg.eigvals(a_t)))) ** 2


def is_mean_square_stable(a_tilde, b_tilde, gain, loss) -> np.ndarray | bool:
    """``r(T_K) < 1`` (vectorised like :func:`mean_square_rate`)."""
    r = mean_square_rate(a_tilde, b_tilde, gain, loss)
    return bool(r < 1.0) if isinstance(r, float) else r < 1.0


class SeparatingMatrix:
    """A PSD ``S`` (trace 1) maximising ``t`` in ``T_K(S) - cap S >= t I``: the matrix with
    which :func:`csc_analysis.model.stability.rate_exceeds_on_box` proves ``r(T_K) > cap``
    on a box around K where the Perron eigenmatrix is near-singular (a closed loop that keeps
    a Jordan block of A~ has a rank-deficient Perron matrix, and the whitened test then
    proves nothing).

    One small SDP (cvxpy, Clarabel), compiled once per state dimension with the operator
    and the cap as parameters (DPP) and re-solved per gain. The matrix returned is only a
    candidate: it is projected on the PSD cone and the proof is made (or not) by
    ``rate_exceeds_on_box``, outside the solver.
    """

    def __init__(self, n: int) -> None:
        import cvxpy as cp

        self.n = int(n)
        self._s = cp.Variable((n, n), symmetric=True)
        self._t = cp.Variable()
        self._w = cp.Parameter((n * n, n * n))
        self._cap = cp.Parameter(nonneg=True)
        img = cp.reshape(self._w @ cp.vec(self._s, order="C"), (n, n), order="C")
        m = 0.5 * (img + img.T) - self._cap * self._s
        self._prob = cp.Problem(cp.Maximize(self._t),
                                [self._s >> 0, cp.trace(self._s) == 1,
                                 m >> self._t * np.eye(n), self._t <= 1.0])

    def __call__(self, a_tilde, b_tilde, gain, loss: float, cap: float):
        """``(S, t)`` at one gain (m, n); ``(None, nan)`` where the solver fails."""
        import cvxpy as cp

        a_t = np.asarray(a_tilde, float)
        self._w.value = _operator(a_t, np.asarray(b_tilde, float),
                                  np.asarray(gain, float), np.asarray(float(loss)))
        self._cap.value = float(cap)
        try:
            self._prob.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:
            return None, np.nan
        if self._s.value is None or self._prob.status not in ("optimal", "optimal_inaccurate"):
            return None, np.nan
        s = 0.5 * (self._s.value + self._s.value.T)
        ev, evec = np.linalg.eigh(s)
        return (evec * np.clip(ev, 0.0, None)) @ evec.T, float(self._t.value)
