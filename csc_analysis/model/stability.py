"""The stability condition of the design problem: Theorem 4's test or the exact mean-square rate.

P1 (``P1``) asks for Theorem 4's one-step decrease at the estimate (``P1c``,
``rhoTheorem``): ``F_rho(W_u, W_d, K, X^) / |X^|_P^2 <= rho``. That is a condition at one
state; it does not make the loop converge (MODEL.md section 5). The exact condition that
"converges at rate rho" means for the second moment is on the second-moment operator of the
lossy loop ``StateFunc`` with i.i.d. delivery ``eta ~ Bernoulli(1 - eps)``:

.. math::

    T_K(\\epsilon) = \\epsilon\\,\\tilde A \\otimes \\tilde A
        + (1-\\epsilon)\\,(\\tilde A + \\tilde B K) \\otimes (\\tilde A + \\tilde B K),
    \\qquad r(T_K(\\epsilon)) \\le \\rho,

``r`` the spectral radius: ``E[X_t' P X_t]`` decays like ``r(T_K)^t`` (Costa, Fragoso,
Marques 2005, Thm 3.9). :data:`STABILITY_CONDITIONS` names the three design problems:

==================  ============================================================
``"theorem4"``      P1 as printed: ``P1c`` (the default; reproduces the paper)
``"mean_square"``   ``P1c`` replaced by ``r(T_K(eps_c)) <= rho``
``"both"``          ``P1c`` and ``r(T_K(eps_c)) <= rho``
==================  ============================================================

**Computation.** ``S -> eps A~ S A~' + (1-eps) A_c S A_c'`` leaves the symmetric and the
skew-symmetric matrices invariant, and maps the PSD cone into itself; its spectral radius is
an eigenvalue with a PSD eigenvector (Krein-Rutman), so it is the spectral radius of the
restriction to symmetric matrices: an ``n(n+1)/2``-square matrix (6 x 6 for the AGV instead
of 9 x 9). :func:`mean_square_rates` evaluates it for a batch of designs.

**Certificate.** :func:`lyapunov_certificate` proves ``r(T_K) < c`` without eigenvalues:
the solution ``P`` of ``c P - T_K^*(P) = I`` (``T_K^*`` the adjoint,
``P -> eps A~'PA~ + (1-eps) A_c'PA_c``) is positive definite iff ``r(T_K) < c`` (if
``P >= 0`` solves it then ``T_K^*(P) = cP - I < cP`` with ``P >= I/c > 0``, so
``r(T_K^*) = r(T_K) < c``; conversely ``P = sum_k c^{-k-1} (T_K^*)^k(I)`` converges). Both
``P > 0`` and ``c P - T_K^*(P) > 0`` are checked by Cholesky factorisations of the matrices
recomputed in floating point, the second with a margin that covers their rounding.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InvalidArgumentError

THEOREM4 = "theorem4"
MEAN_SQUARE = "mean_square"
BOTH = "both"
#: the convergence conditions of the design problem (module docstring)
STABILITY_CONDITIONS: tuple[str, ...] = (THEOREM4, MEAN_SQUARE, BOTH)


def check_stability(value) -> str:
    """Return ``value`` if it names a stability condition, else raise a one-line error."""
    if value not in STABILITY_CONDITIONS:
        raise InvalidArgumentError(f"stability must be one of "
                                   f"{', '.join(map(repr, STABILITY_CONDITIONS))}, got {value!r}")
    return str(value)


def uses_theorem4(stability: str) -> bool:
    """Whether the condition includes Theorem 4's test ``P1c``."""
    return stability in (THEOREM4, BOTH)


def uses_mean_square(stability: str) -> bool:
    """Whether the condition includes the exact mean-square rate."""
    return stability in (MEAN_SQUARE, BOTH)


def _sym_maps(n: int):
    """Rows of vec(S) (row-major) holding the upper triangle, and the (n^2, n(n+1)/2)
    matrix that rebuilds vec(S) from it."""
    iu, ju = np.triu_indices(n)
    rows = iu * n + ju
    d = np.zeros((n * n, iu.size))
    d[rows, np.arange(iu.size)] = 1.0
    d[ju * n + iu, np.arange(iu.size)] = 1.0
    return rows, d


def second_moment_sym(a_tilde: np.ndarray, b_tilde: np.ndarray, gains, loss) -> np.ndarray:
    """``T_K(eps)`` restricted to symmetric matrices, shape (..., n(n+1)/2, n(n+1)/2).

    ``gains`` (..., m, n), ``loss`` broadcasting with the batch axes. Kernel: no checks.
    """
    a_t = np.asarray(a_tilde, float)
    n = a_t.shape[0]
    k = np.asarray(gains, float)
    a_c = a_t + np.einsum("ij,...jk->...ik", b_tilde, k)
    rows, d = _sym_maps(n)
    # (M (x) M) D restricted to the rows of the upper triangle, for M = A~ and M = A_c
    ma = np.einsum("ij,kl->ikjl", a_t, a_t).reshape(n * n, n * n)[rows] @ d
    mc = np.einsum("...ij,...kl->...ikjl", a_c, a_c).reshape((*a_c.shape[:-2], n * n, n * n))
    mc = mc[..., rows, :] @ d
    e = np.asarray(loss, float)[..., None, None]
    return e * ma + (1.0 - e) * mc


def mean_square_rates(a_tilde: np.ndarray, b_tilde: np.ndarray, gains, loss) -> np.ndarray:
    """Exact mean-square rate ``r(T_K(eps))`` for a batch of designs [dimensionless].

    ``gains`` (..., m, n), ``loss`` eps in [0, 1] broadcasting with ``gains``' batch axes;
    returns shape (...). Non-finite gains give ``inf``. Kernel of
    :func:`csc_analysis.model.design.evaluate_designs` (no input checks; the public,
    checked form is :func:`csc_analysis.bounds.mean_square.mean_square_rate`).
    """
    k = np.asarray(gains, float)
    eps = np.asarray(loss, float)
    shape = np.broadcast_shapes(k.shape[:-2], eps.shape)
    k = np.broadcast_to(k, (*shape, *k.shape[-2:]))
    eps = np.broadcast_to(eps, shape)
    good = np.all(np.isfinite(k), axis=(-2, -1)) & np.isfinite(eps)
    out = np.full(shape, np.inf)
    if np.any(good):
        t = second_moment_sym(a_tilde, b_tilde, k[good], eps[good])
        out[good] = np.max(np.abs(np.linalg.eigvals(t)), axis=-1)
    return out


@dataclass(frozen=True)
class LyapunovCertificate:
    """Outcome of :func:`lyapunov_certificate` (``kind = "exact"``: a proof, or its failure).

    ``certified``: ``P > 0`` and ``cap P - T_K^*(P) > 0`` passed Cholesky (so
    ``r(T_K) < cap``); ``p`` the matrix found (None if the linear system was singular);
    ``reason`` what failed.
    """

    certified: bool
    cap: float
    p: np.ndarray | None
    min_eig_p: float
    min_eig_residual: float
    reason: str = ""
    kind: str = "exact"


def _adjoint(a_t, a_c, eps, p):
    return eps * a_t.T @ p @ a_t + (1.0 - eps) * a_c.T @ p @ a_c


def _cholesky_ok(mat) -> bool:
    try:
        np.linalg.cholesky(mat)
    except np.linalg.LinAlgError:
        return False
    return True


def lyapunov_certificate(a_tilde, b_tilde, gain, loss: float, cap: float) -> LyapunovCertificate:
    """Prove ``r(T_K(eps)) < cap`` by a Lyapunov matrix, checked by Cholesky (module docstring).

    Parameters
    ----------
    a_tilde, b_tilde : A~ (n, n), B~ (n, m).
    gain : K (m, n).
    loss : eps in [0, 1].
    cap : the rate to certify, > 0 (the design problem's rho).

    Returns
    -------
    LyapunovCertificate; ``certified`` is False for every gain whose rate is >= cap (the
    linear system's solution is then not positive definite), and may be False for a rate
    within rounding of the cap.
    """
    a_t = np.asarray(a_tilde, float)
    n = a_t.shape[0]
    k = np.asarray(gain, float).reshape(np.asarray(b_tilde).shape[1], n)
    eps = float(loss)
    cap = float(cap)
    if not (np.all(np.isfinite(k)) and 0.0 <= eps <= 1.0 and np.isfinite(cap) and cap > 0):
        return LyapunovCertificate(False, cap, None, np.nan, np.nan,
                                   "gain, loss or cap not finite / out of range")
    a_c = a_t + np.asarray(b_tilde, float) @ k
    # vec(T*(P)) = [eps A'(x)A' + (1-eps) Ac'(x)Ac'] vec(P) (row-major vec)
    t_adj = eps * np.kron(a_t.T, a_t.T) + (1.0 - eps) * np.kron(a_c.T, a_c.T)
    try:
        p = np.linalg.solve(cap * np.eye(n * n) - t_adj, np.eye(n).ravel()).reshape(n, n)
    except np.linalg.LinAlgError:
        return LyapunovCertificate(False, cap, None, np.nan, np.nan,
                                   "cap is an eigenvalue of T_K: the system is singular")
    p = 0.5 * (p + p.T)
    residual = cap * p - _adjoint(a_t, a_c, eps, p)
    residual = 0.5 * (residual + residual.T)
    # rounding of the recomputed residual: a few ulps of the terms that make it up
    scale = cap * np.abs(p).max() + np.abs(_adjoint(a_t, a_c, eps, np.abs(p))).max()
    margin = 64 * n * np.finfo(float).eps * max(scale, 1.0)
    min_p = float(np.linalg.eigvalsh(p)[0])
    min_r = float(np.linalg.eigvalsh(residual)[0])
    if not _cholesky_ok(p):
        return LyapunovCertificate(False, cap, p, min_p, min_r,
                                   "P is not positive definite: the rate is not below the cap")
    if not _cholesky_ok(residual - margin * np.eye(n)):
        return LyapunovCertificate(False, cap, p, min_p, min_r,
                                   f"cap P - T*(P) is not positive definite with margin "
                                   f"{margin:.3g}")
    return LyapunovCertificate(True, cap, p, min_p, min_r)


def _perron_matrix(a_t, b_t, kc, eps) -> np.ndarray:
    """The PSD part of the Perron eigenmatrix of ``T_K(eps)`` at each gain of ``kc``."""
    n = a_t.shape[0]
    _, d = _sym_maps(n)
    w, v = np.linalg.eig(second_moment_sym(a_t, b_t, kc, eps))
    top = np.argmax(np.abs(w), axis=-1)
    s_vec = np.real(np.take_along_axis(v, top[:, None, None], axis=-1)[..., 0])
    s = (s_vec @ d.T).reshape(-1, n, n)  # rebuild the symmetric matrix from its triangle
    s = 0.5 * (s + np.swapaxes(s, 1, 2))
    s *= np.where(np.einsum("bii->b", s) < 0, -1.0, 1.0)[:, None, None]
    ev, evec = np.linalg.eigh(s)  # its PSD part (the eigenmatrix is PSD up to rounding)
    return np.einsum("bij,bj,bkj->bik", evec, np.clip(ev, 0.0, None), evec)


def _proved(a_t, b_t, kc, rad, lo, hi, cap, s, g) -> np.ndarray:
    """The test of :func:`rate_exceeds_on_box` with the matrices ``S`` (PSD) and ``G``
    (invertible), both (boxes, n, n)."""
    n = a_t.shape[0]
    a_c = a_t + np.einsum("ij,bjk->bik", b_t, kc)
    gb = np.linalg.norm(np.einsum("bij,jk->bik", g, b_t), ord=2, axis=(1, 2))
    sag = np.linalg.norm(np.einsum("bij,bkj,blk->bil", s, a_c, g), ord=2, axis=(1, 2))
    slope = 2.0 * gb * rad * sag
    ulp = np.finfo(float).eps
    gn2 = np.linalg.norm(g, ord=2, axis=(1, 2)) ** 2
    proved = np.ones(kc.shape[0], dtype=bool)
    ta = np.einsum("ij,bjk,lk->bil", a_t, s, a_t)
    tc = np.einsum("bij,bjk,blk->bil", a_c, s, a_c)
    for eps in (lo, hi):
        mat = np.einsum("bij,bjk,blk->bil", g, eps * ta + (1.0 - eps) * tc - cap * s, g)
        mat = 0.5 * (mat + np.swapaxes(mat, 1, 2))
        scale = (eps * np.abs(ta).max(axis=(1, 2)) + (1.0 - eps) * np.abs(tc).max(axis=(1, 2))
                 + cap) * gn2
        margin = 256 * n * n * ulp * scale
        least = np.linalg.eigvalsh(mat)[:, 0]
        proved &= least - (1.0 - eps) * slope - margin > 0
    return proved


def rate_exceeds_on_box(a_tilde, b_tilde, center, halfwidth, losses, cap: float,
                        radius=None, s=None) -> np.ndarray:
    """Prove ``r(T_K(eps)) > cap`` for **every** gain of boxes of gains and every loss of
    an interval: a box a design problem with the exact condition may discard.

    Parameters
    ----------
    a_tilde, b_tilde : A~ (n, n), B~ (n, m).
    center : box centres K_c, shape (boxes, m, n) (or (m, n) for one box).
    halfwidth : half-widths h >= 0 of the boxes, same shape (|K_ij - K_c,ij| <= h_ij).
    losses : (eps_lo, eps_hi), 0 <= eps_lo <= eps_hi <= 1: the losses to cover.
    cap : the rate, > 0.
    radius : optional, (boxes,): a bound on ``|K - K_c|_F`` over each set instead of the
        box's ``|h|_F`` (the argument uses nothing else of the box: e.g. a box in rotated
        coordinates ``K = K_c + T z``, T orthogonal, has ``|K - K_c|_F <= |h_z|_F``).
    s : optional PSD matrices ``S`` (boxes, n, n) or (n, n) to use instead of the Perron
        eigenmatrix (any PSD ``S != 0`` is valid; e.g. one that maximises the least
        eigenvalue of ``T_{K_c}(S) - cap S``,
        :class:`csc_analysis.bounds.mean_square.SeparatingMatrix`, where the Perron matrix is
        near-singular).

    Returns
    -------
    bool array (boxes,): True where the proof succeeded (never True for a box holding a
    gain with ``r(T_K(eps)) <= cap`` at some eps of the interval); False proves nothing.

    Notes
    -----
    Collatz-Wielandt for the PSD cone (``T_K`` maps it into itself): if ``S >= 0``,
    ``S != 0`` and ``T_K(S) - c S > 0`` (positive definite), then ``T_K(S) >= (c + d) S`` for
    some d > 0, so ``tr T_K^j(S) >= (c + d)^j tr S`` and ``r(T_K) >= c + d > c``. Take ``S``
    the PSD part of the Perron eigenmatrix of ``T_{K_c}`` at the interval's midpoint. With
    ``K = K_c + D``, ``A_c = A~ + B~ K_c``,

    ``T_K(S) = T_{K_c}(S) + (1-eps)[B~ D S A_c' + A_c S D' B~' + B~ D S D' B~']``,

    and the last term is PSD. For any invertible ``G`` (here ``S^{-1/2}``, which whitens
    the Perron direction; ``G X G' > 0`` iff ``X > 0``), by Weyl
    ``lambda_min(G (T_K(S) - cS) G') >= lambda_min(G M(eps) G') - 2 (1-eps) |G B~|_2 |h|_F
    |S A_c' G'|_2`` with ``M(eps) = T_{K_c}(S) - cS`` (``|D|_2 <= |D|_F <= |h|_F``). ``M`` is
    affine in eps, so the right side is concave in eps and its minimum over the interval is
    at an end: both ends are checked, each with a margin for the rounding of the products
    and of ``eigvalsh``. ``S`` and ``G`` need not be exact: any PSD ``S != 0`` and any
    invertible ``G`` make the argument hold; the test is made with ``G = S^{-1/2}`` (where
    S is not near-singular) and with ``G = I``, and either suffices.
    """
    a_t = np.asarray(a_tilde, float)
    b_t = np.asarray(b_tilde, float)
    n, m = a_t.shape[0], b_t.shape[1]
    kc = np.asarray(center, float).reshape(-1, m, n)
    h = np.abs(np.asarray(halfwidth, float))
    h = np.broadcast_to(h if h.ndim == 0 else h.reshape(-1, m, n), kc.shape)
    lo, hi = (float(v) for v in losses)
    if not (0.0 <= lo <= hi <= 1.0) or not (np.isfinite(cap) and cap > 0):
        raise InvalidArgumentError(f"losses must satisfy 0 <= eps_lo <= eps_hi <= 1 and cap "
                                   f"> 0, got losses = ({lo}, {hi}), cap = {cap}")
    out = np.zeros(kc.shape[0], dtype=bool)
    good = np.all(np.isfinite(kc), axis=(1, 2)) & np.all(np.isfinite(h), axis=(1, 2))
    if not np.any(good):
        return out
    kc_g, h_g = kc[good], h[good]
    rad = (np.sqrt(np.sum(h_g ** 2, axis=(1, 2))) if radius is None else
           np.broadcast_to(np.abs(np.asarray(radius, float)).reshape(-1), out.shape)[good])
    if s is None:
        s_g = _perron_matrix(a_t, b_t, kc_g, 0.5 * (lo + hi))
    else:
        s_g = np.broadcast_to(np.asarray(s, float).reshape(-1, n, n), (kc.shape[0], n, n))
        s_g = s_g[good]
    nrm = np.abs(s_g).max(axis=(1, 2))
    ok = np.isfinite(nrm) & (nrm > 0)
    s_g = s_g / np.where(ok, nrm, 1.0)[:, None, None]
    s_g = 0.5 * (s_g + np.swapaxes(s_g, 1, 2))
    ev, evec = np.linalg.eigh(s_g)
    ok &= ev[:, 0] >= 0.0  # the argument needs S >= 0
    whiten = ev[:, 0] > 1e-12  # G = S^{-1/2}; G = I for every S
    g = np.einsum("bij,bj,bkj->bik", evec, 1.0 / np.sqrt(np.clip(ev, 1e-12, None)), evec)
    proved = ok & whiten & _proved(a_t, b_t, kc_g, rad, lo, hi, cap, s_g, g)
    eye = np.broadcast_to(np.eye(n), s_g.shape)
    proved |= ok & _proved(a_t, b_t, kc_g, rad, lo, hi, cap, s_g, eye)
    out[np.flatnonzero(good)] = proved
    return out
