"""Best mean-square rate over all linear gains, and the largest tolerable loss (LMIs).

Derivation (Boyd et al., "Linear Matrix Inequalities in System and Control Theory", SIAM
1994, Sec. 9.3 for the jump-linear form). With ``V(x) = x'Px``, ``P > 0``, the loop of
``StateFunc`` with gain K and i.i.d. loss eps satisfies ``E[V(x_+) | x] <= rho V(x)`` for all
x iff

.. math::

    \\rho P - \\epsilon \\tilde A' P \\tilde A - (1-\\epsilon) A_c' P A_c \\succeq 0,
    \\qquad A_c = \\tilde A + \\tilde B K .

Multiplying by ``Y = P^{-1}`` on both sides (a congruence) and writing ``L = K Y`` gives
``rho Y - eps (A~Y)' Y^{-1} (A~Y) - (1-eps)(A~Y + B~L)' Y^{-1} (A~Y + B~L) >= 0``, and by
the Schur complement (Y > 0) this is the LMI in (Y, L), linear for fixed rho:

.. math::

    M(Y, L) = \\begin{bmatrix} \\rho Y & \\sqrt{\\epsilon}(\\tilde A Y)' &
      \\sqrt{1-\\epsilon}(\\tilde A Y + \\tilde B L)' \\\\
      \\sqrt{\\epsilon}\\tilde A Y & Y & 0 \\\\
      \\sqrt{1-\\epsilon}(\\tilde A Y + \\tilde B L) & 0 & Y \\end{bmatrix} \\succeq 0 .

The strict LMI is feasible iff some K has ``r(T_K) < rho`` (the spectral radius of the
second-moment operator is the infimum of such rho over P; :mod:`.mean_square`), so the best
rate found here is ``inf_K r(T_K)``, the rate of ``E[x'Px]`` (not its square root).

Each solve is the feasibility problem ``find Y >= I, L with M(Y, L) >= 0`` (M is
homogeneous in (Y, L), so ``Y >= I`` loses nothing and keeps P = Y^{-1} bounded). Clarabel
answers ``optimal`` (a point), ``infeasible`` or trouble, after which
:func:`~csc_analysis.bounds._solver.solve` retries with tighter settings (and SCS if asked)
and finally reports ``unknown``. An infeasibility claim is then checked in numpy against
the solver's dual (:meth:`RateLMI.dual_certificate`): it counts only if the repaired dual
proves that every solution needs ``tr Y >= 1e8`` (or proves infeasibility outright).
This check caught a false claim: SCS reported the AGV's LMI infeasible at eps = 0,
rho = 0.003, where deadbeat gains reach any rho > 0.

(A margin formulation, maximise s with M - sI >= 0 and tr Y = 1, was tried and rejected:
singular Y on an invariant subspace give s* = 0 at every infeasible rho above an open-loop
eigenvalue squared, so its sign carries no information.)

Lower ends of the brackets that do not rest on a solver (:func:`analytic_rate_lower_bound`):
``r(T_K) >= eps r(A~)^2``; ``r(T_K) >= |z|^2`` for every uncontrollable eigenvalue z
(PBH); and, for single-input plants, the mean-square stabilisability condition of Elia
("Remote stabilization over fading channels", Systems & Control Letters 54, 2005):
(A, B) with i.i.d. Bernoulli(1 - eps) input delivery is mean-square stabilisable iff
``eps prod_{|z_i| >= 1} |z_i|^2 < 1``; applied to ``(A~/sqrt(rho), B~/sqrt(rho))``, whose
second-moment operator is ``T_K / rho``, it gives ``rate >= inf{rho : eps prod_{|z_i|^2 >
rho} |z_i|^2 / rho < 1}`` (over the controllable eigenvalues). For the AGV this is
``sqrt(eps)`` (the double eigenvalue 1 of A~) and is attained.

For single-input plants Elia's bound is tight, and the solver's infeasibility claims are
*not* used for the lower end (they only steer the search): near ill-conditioned optima
solvers claim infeasibility falsely (above; before the dual check and the balancing, the
AGV at eps = 0 was also reported infeasible by Clarabel at rho = 0.0026, the true infimum
being 0). For multi-input plants the lower end above the analytic bounds rests on the
solver's claim as filtered by the dual check, and ``lower_source`` says so.

Monotonicity in the loss (for bisection on eps): if gain K works at loss e2 then
``K' = (1-e2)/(1-e1) K`` works at e1 < e2 with the same P, by convexity of
``X -> X'PX`` applied to ``A~ + c B~K = (1-c) A~ + c (A~ + B~K)``, ``c = (1-e2)/(1-e1)``.

Certificates (:class:`Certificate`) are checked outside the solver: for a gain K from the
LMI (K = L Y^{-1}) the LMI matrix ``rho P - eps A~'PA~ - (1-eps) A_c'PA_c`` is recomputed in
numpy with P = Y^{-1}; every gain reported is also re-certified by :func:`gain_certificate`,
which computes the exact ``r(T_K)`` and builds P from the linear equation
``rho' P - L_K^*(P) = I`` at ``rho' = r(T_K)(1 + 1e-6)`` (P > 0 because rho' > r(T_K));
the upper end of every bracket is the exact rate of such a gain. Gains are polished by
Nelder-Mead on ``r(T_K)`` (any gain's exact rate is a valid upper bound, so polishing can
only tighten the bracket).

The problem is compiled once (:class:`RateLMI`, cvxpy Parameters ``rho``, ``sqrt(eps)``,
``sqrt(1 - eps)``, DPP) and re-solved with Clarabel for bisection and sweeps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cvxpy as cp
import numpy as np
import scipy.linalg
import scipy.optimize

from ..validation import (
    check_matrix,
    check_positive,
    check_probability,
    check_square,
    check_tolerance,
)
from ._solver import DEFAULT_SOLVER, SolverOptions, solve
from .mean_square import _operator, _rate

PointStatus = Literal["feasible", "infeasible", "unknown", "unverified"]
Status = Literal["optimal", "infeasible", "unverified", "unknown"]

CERT_TOL = 1e-9
#: an infeasibility claim counts only if the numpy dual check shows that every solution
#: needs tr Y >= DUAL_TRACE_MIN with Y >= I (P = Y^{-1} conditioned worse than ~1e8)
DUAL_TRACE_MIN = 1e8
#: Clarabel with its defaults, then tightened: the attempts of the bisections (each solve
#: that fails both is ``unknown``; pass ``options=DEFAULT_SOLVER`` to add SCS, which costs
#: seconds per failing solve).
CLARABEL_ONLY = SolverOptions(attempts=DEFAULT_SOLVER.attempts[:2])
CERT_MARGIN = 1e-6  # rho' = r(T_K) (1 + CERT_MARGIN) in gain_certificate


@dataclass(frozen=True, eq=False)
class Certificate:
    """A gain and Lyapunov matrix checked in numpy, outside the solver.

    ``rho`` is the rate certified by P, ``exact_rate`` the spectral radius ``r(T_K)`` of
    the gain, ``lmi_min_eig`` the smallest eigenvalue of
    ``rho P - eps A~'PA~ - (1-eps) A_c'PA_c`` with P scaled to ``max eig P = 1``.
    ``verified`` iff P > 0, ``exact_rate <= rho (1 + cert_tol)`` and
    ``lmi_min_eig >= -cert_tol``.
    """

    rho: float
    loss: float
    gain: np.ndarray
    p: np.ndarray
    exact_rate: float
    lmi_min_eig: float
    verified: bool


def verify_certificate(a_tilde, b_tilde, gain, p, rho: float, loss: float,
                       cert_tol: float = CERT_TOL) -> Certificate:
    """Recompute everything a certificate claims, in numpy (public: tests call it too)."""
    a_t = np.asarray(a_tilde, float)
    b_t = np.asarray(b_tilde, float)
    k = np.asarray(gain, float)
    p = np.asarray(p, float)
    p = 0.5 * (p + p.T)
    eig_p = np.linalg.eigvalsh(p)
    if not eig_p[-1] > 0:
        return Certificate(float(rho), float(loss), k, p, float("nan"), float("nan"), False)
    p = p / eig_p[-1]
    a_c = a_t + b_t @ k
    lmi = rho * p - loss * a_t.T @ p @ a_t - (1.0 - loss) * a_c.T @ p @ a_c
    lmi_min = float(np.linalg.eigvalsh(0.5 * (lmi + lmi.T))[0])
    rate = float(_rate(a_t, b_t, k, np.asarray(loss)))
    ok = bool(eig_p[0] > 0 and rate <= rho * (1.0 + cert_tol) and lmi_min >= -cert_tol)
    return Certificate(float(rho), float(loss), k, p, rate, lmi_min, ok)


def gain_certificate(a_tilde, b_tilde, gain, loss: float, rho: float | None = None,
                     cert_tol: float = CERT_TOL) -> Certificate:
    """Certificate for a given gain without any solver.

    P solves ``rho' P - eps A~'PA~ - (1-eps) A_c'PA_c = I`` (a linear equation in P), with
    ``rho' = rho`` if given (must exceed r(T_K)) else ``r(T_K)(1 + 1e-6) + 1e-300``; then
    :func:`verify_certificate` re-checks it.
    """
    a_t = np.asarray(a_tilde, float)
    b_t = np.asarray(b_tilde, float)
    k = np.asarray(gain, float)
    n = a_t.shape[0]
    t_k = _operator(a_t, b_t, k, np.asarray(float(loss)))
    rate = float(np.max(np.abs(np.linalg.eigvals(t_k))))
    rho_c = float(rho) if rho is not None else rate * (1.0 + CERT_MARGIN) + 1e-300
    if not rho_c > rate:
        return Certificate(rho_c, float(loss), k, np.full((n, n), np.nan), rate, float("nan"),
                           False)
    # L_K^*(P) = eps A'PA + (1-eps) A_c'PA_c acts on row-major vec(P) as T_K'
    try:
        vec_p = np.linalg.solve(rho_c * np.eye(n * n) - t_k.T, np.eye(n).ravel())
    except np.linalg.LinAlgError:
        return Certificate(rho_c, float(loss), k, np.full((n, n), np.nan), rate, float("nan"),
                           False)
    return verify_certificate(a_t, b_t, k, vec_p.reshape(n, n), rho_c, float(loss), cert_tol)


def gain_certificates(a_tilde, b_tilde, gains, losses,
                      cert_tol: float = CERT_TOL) -> tuple[np.ndarray, np.ndarray]:
    """:func:`gain_certificate` for a batch: ``gains`` (Q, m, n) at ``losses`` (Q,).

    Returns ``(exact_rate, verified)``, each of shape (Q,): the spectral radius r(T_K) and
    whether the certificate of :func:`gain_certificate` (P solving the same linear equation
    at ``rho' = r(T_K)(1 + CERT_MARGIN)``, re-checked as :func:`verify_certificate` checks
    it) holds. The same arithmetic as the single call, on stacked arrays.
    """
    a_t = np.asarray(a_tilde, float)
    b_t = np.asarray(b_tilde, float)
    k = np.asarray(gains, float)
    eps = np.asarray(losses, float)
    n = a_t.shape[0]
    q = eps.size
    if q == 0:
        return np.empty(0), np.zeros(0, bool)
    t_k = _operator(a_t, b_t, k, eps)
    rate = np.max(np.abs(np.linalg.eigvals(t_k)), axis=-1)
    rho_c = rate * (1.0 + CERT_MARGIN) + 1e-300
    ok = rho_c > rate
    lhs = rho_c[:, None, None] * np.eye(n * n) - np.swapaxes(t_k, -1, -2)
    vec_p = np.full((q, n * n), np.nan)
    rhs = np.eye(n).ravel()
    try:
        vec_p[ok] = np.linalg.solve(lhs[ok], rhs[None, :, None].repeat(int(ok.sum()), 0))[..., 0]
    except np.linalg.LinAlgError:  # one singular system: solve them one by one
        for i in np.flatnonzero(ok):
            try:
                vec_p[i] = np.linalg.solve(lhs[i], rhs)
            except np.linalg.LinAlgError:
                ok[i] = False
    p = vec_p.reshape(q, n, n)
    p = 0.5 * (p + np.swapaxes(p, -1, -2))
    p = np.where(ok[:, None, None], p, 0.0)
    eig_p = np.linalg.eigvalsh(p)
    ok &= eig_p[:, -1] > 0
    p = p / np.where(ok, eig_p[:, -1], 1.0)[:, None, None]
    a_c = a_t + np.einsum("ij,qjk->qik", b_t, k)
    e = eps[:, None, None]
    lmi = (rho_c[:, None, None] * p - e * (a_t.T @ p @ a_t)
           - (1.0 - e) * (np.swapaxes(a_c, -1, -2) @ p @ a_c))
    lmi_min = np.linalg.eigvalsh(0.5 * (lmi + np.swapaxes(lmi, -1, -2)))[:, 0]
    ok &= (eig_p[:, 0] > 0) & (rate <= rho_c * (1.0 + cert_tol)) & (lmi_min >= -cert_tol)
    return rate, ok


def _eigen_split(a_t, b_t, tol=1e-9):
    """Eigenvalues of A~, split into (controllable, uncontrollable) by the PBH test."""
    n = a_t.shape[0]
    ctrl, unctrl = [], []
    for z in np.linalg.eigvals(a_t):
        sv = np.linalg.svd(np.hstack([z * np.eye(n) - a_t, b_t.astype(complex)]),
                           compute_uv=False)
        (unctrl if sv[-1] <= tol * max(1.0, sv[0]) else ctrl).append(abs(z) ** 2)
    return np.array(ctrl), np.array(unctrl)


def analytic_rate_lower_bound(a_tilde, b_tilde, loss: float) -> tuple[float, str]:
    """Solver-free lower bound on ``inf_K r(T_K)`` and the name of the argument that gave it.

    The largest of ``eps r(A~)^2``, ``|z|^2`` for uncontrollable eigenvalues z, and (single
    input only) Elia's bound over the controllable eigenvalues (module docstring).
    """
    a_t = check_square("a_tilde", a_tilde)
    b_t = check_matrix("b_tilde", b_tilde, (a_t.shape[0], None))
    eps = float(check_probability("loss", loss))
    ctrl, unctrl = _eigen_split(a_t, b_t)
    values, names = _analytic_candidates(ctrl, unctrl, b_t.shape[1], np.array([eps]))
    best = int(np.argmax(values[:, 0]))
    return float(values[best, 0]), names[best]


def analytic_rate_lower_bounds(a_tilde, b_tilde, losses) -> np.ndarray:
    """:func:`analytic_rate_lower_bound`'s value at each of ``losses`` (one eigenvalue
    split of A~ for all of them)."""
    a_t = check_square("a_tilde", a_tilde)
    b_t = check_matrix("b_tilde", b_tilde, (a_t.shape[0], None))
    eps = np.asarray(losses, float)
    ctrl, unctrl = _eigen_split(a_t, b_t)
    return _analytic_candidates(ctrl, unctrl, b_t.shape[1], eps.ravel())[0].max(
        axis=0).reshape(eps.shape)


def _elia_root(lam: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """The root r of ``eps prod_{lam_i > r} lam_i / r = 1`` (lam > 0), for each eps in
    (0, 1]: ``g(log r) = log eps + sum_{lam_i > r} (log lam_i - log r)`` is continuous,
    piecewise linear and decreasing; on the piece where the c largest lam_i exceed r the
    root is ``log r = (log eps + sum_{i<=c} log lam_i) / c``, and it is the piece's own when
    it lies in ``[log lam_(c+1), log lam_(c)]``. Closed form, no iteration."""
    ll = np.sort(np.log(lam))[::-1]                      # log lam_(1) >= log lam_(2) ...
    c = np.arange(1, ll.size + 1)
    cand = (np.log(eps)[:, None] + np.cumsum(ll)[None, :]) / c[None, :]   # (Q, c)
    below = np.concatenate([ll[1:], [-np.inf]])
    inside = (cand >= below[None, :]) & (cand <= ll[None, :])
    # eps <= 1 puts the root below lam_(1); ties at a breakpoint: take the first piece
    idx = np.argmax(inside, axis=1)
    root = cand[np.arange(eps.size), idx]
    return np.where(inside.any(axis=1), np.exp(root), np.nan)


def _analytic_candidates(ctrl, unctrl, n_inputs: int, eps: np.ndarray):
    """The candidate lower bounds (rows) at each loss (columns) and their names."""
    sq = np.concatenate([ctrl, unctrl])
    rows = [eps * float(sq.max(initial=0.0))]
    names = ["analytic: eps r(A~)^2"]
    if unctrl.size:
        rows.append(np.full(eps.shape, float(unctrl.max())))
        names.append("analytic: uncontrollable eigenvalue |z|^2")
    if n_inputs == 1 and ctrl.size and ctrl.max() > 0:
        lam = ctrl[ctrl > 0]
        pos = eps > 0
        elia = np.zeros(eps.shape)
        if pos.any():
            elia[pos] = np.nan_to_num(_elia_root(lam, eps[pos]), nan=0.0) * (1.0 - 1e-12)
        rows.append(elia)
        names.append("analytic: Elia (2005) single-input mean-square bound")
    return np.vstack(rows), names


@dataclass(frozen=True, eq=False)
class LMIPoint:
    """One feasibility solve of the rate LMI at (rho, loss)."""

    rho: float
    loss: float
    status: PointStatus
    gain: np.ndarray | None
    certificate: Certificate | None
    reason: str


class RateLMI:
    """The rate LMI of the module docstring, compiled once for a plant (A~, B~).

    ``solve(rho, loss)`` sets the Parameters and re-solves (DPP: no recompilation).
    """

    def __init__(self, a_tilde, b_tilde, options: SolverOptions = CLARABEL_ONLY) -> None:
        a_t = check_square("a_tilde", a_tilde)
        n = a_t.shape[0]
        b_t = check_matrix("b_tilde", b_tilde, (n, None))
        m = b_t.shape[1]
        self.a_tilde, self.b_tilde, self.options = a_t, b_t, options
        # Solve in balanced coordinates x_b = D^{-1} x (the rate is similarity invariant):
        # A_b = D^{-1} A~ D, B_b = D^{-1} B~, K = K_b D^{-1}; certificates are re-checked in
        # the original coordinates.
        _, (scale, _) = scipy.linalg.matrix_balance(a_t, permute=False, separate=True)
        self._scale = np.asarray(scale, float)
        a_b = a_t * (self._scale[None, :] / self._scale[:, None])
        b_t = b_t / self._scale[:, None]
        a_t = a_b
        self._a_b, self._b_b = a_b, b_t
        self._b_null = np.eye(n) - b_t @ np.linalg.pinv(b_t)  # projector onto null(B_b')
        self.y = cp.Variable((n, n), symmetric=True, name="Y")
        self.l = cp.Variable((m, n), name="L")
        self.rho = cp.Parameter(nonneg=True, name="rho")
        self.sqrt_loss = cp.Parameter(nonneg=True, name="sqrt_eps")
        self.sqrt_keep = cp.Parameter(nonneg=True, name="sqrt_1_minus_eps")
        ay = a_t @ self.y
        cl = ay + b_t @ self.l
        z = np.zeros((n, n))
        big = cp.bmat([[self.rho * self.y, self.sqrt_loss * ay.T, self.sqrt_keep * cl.T],
                       [self.sqrt_loss * ay, self.y, z],
                       [self.sqrt_keep * cl, z, self.y]])
        big = 0.5 * (big + big.T)  # symmetric by construction; made explicit for cvxpy
        self._lmi = big >> 0
        self.problem = cp.Problem(cp.Minimize(0), [self._lmi, self.y >> np.eye(n)])
        if not self.problem.is_dcp(dpp=True):  # pragma: no cover - a programming error
            raise RuntimeError("the rate LMI is not DPP")

    def solve(self, rho: float, loss: float) -> LMIPoint:
        """Solve the feasibility LMI at (rho, loss) and verify the answer in numpy."""
        self.rho.value = float(rho)
        self.sqrt_loss.value = float(np.sqrt(loss))
        self.sqrt_keep.value = float(np.sqrt(1.0 - loss))
        out = solve(self.problem, self.options)
        if out.status != "optimal":
            trace_bound = self.dual_certificate(rho, loss)
            if trace_bound == np.inf:
                return LMIPoint(rho, loss, "infeasible", None, None,
                                f"dual certificate verified in numpy (G <= 0); solver: "
                                f"{out.reason}")
            if out.status == "infeasible" and trace_bound >= DUAL_TRACE_MIN:
                return LMIPoint(rho, loss, "infeasible", None, None,
                                f"solver claim; numpy dual check: any solution needs tr Y >= "
                                f"{trace_bound:.3g} with Y >= I; solver: {out.reason}")
            claim = ("infeasibility claim not confirmed by the dual check "
                     f"(tr Y bound {trace_bound:.3g}); ") if out.status == "infeasible" else ""
            return LMIPoint(rho, loss, "unknown", None, None, f"{claim}solver: {out.reason}")
        y = 0.5 * (self.y.value + self.y.value.T)
        try:
            p_b = np.linalg.inv(y)
        except np.linalg.LinAlgError:
            return LMIPoint(rho, loss, "unverified", None, None, "Y returned singular")
        inv_d = 1.0 / self._scale
        k = (self.l.value @ p_b) * inv_d[None, :]
        p = p_b * np.outer(inv_d, inv_d)
        cert = verify_certificate(self.a_tilde, self.b_tilde, k, p, rho, loss)
        if not cert.verified:
            return LMIPoint(rho, loss, "unverified", k, cert,
                            f"certificate failed: r(T_K) = {cert.exact_rate:.6g} vs rho = "
                            f"{rho:.6g}, LMI min eig {cert.lmi_min_eig:.3g}")
        return LMIPoint(rho, loss, "feasible", k, cert, "verified")

    def dual_certificate(self, rho: float, loss: float) -> float:
        """Check the solver's dual of ``M >= 0`` as an infeasibility certificate, in numpy.

        For Z >= 0 with ``M_L^*(Z) = 2 sqrt(1-eps) B'Z_31 = 0``, every feasible (Y, L) has
        ``0 <= <Z, M(Y, L)> = <G, Y>`` with ``G = sym(rho Z_11 + Z_22 + Z_33
        + 2 sqrt(eps) A'Z_21 + 2 sqrt(1-eps) A'Z_31)``. Writing ``G <= G_- + g_+ I`` (g_+ the
        largest positive eigenvalue, 0 if none) and using ``Y >= I``:
        ``<G, Y> <= tr G + g_+ (tr Y - n)``, so every feasible Y needs
        ``tr Y >= n + |tr G| / g_+`` when ``tr G < 0``. The solver's Z is repaired first:
        Z_31 is projected onto null(B') (exactly) and ``Z + delta I``,
        ``delta = max(0, -min eig Z)``, restores Z >= 0 (I has no L part and adds
        ``delta (rho + 2) I`` to G).

        Returns that trace bound T: ``inf`` is a complete proof of infeasibility (G <= 0);
        a finite T proves that any solution has ``tr Y >= T`` (P = Y^{-1} with condition
        number of order T or more); NaN when there is no usable dual (``tr G >= 0``).
        """
        z = self._lmi.dual_value
        if z is None or not np.all(np.isfinite(z)):
            return float("nan")
        n = self._a_b.shape[0]
        z = 0.5 * (np.asarray(z, float) + np.asarray(z, float).T)
        z = z / max(float(np.max(np.abs(z))), 1e-300)
        z31 = self._b_null @ z[2 * n:, :n]
        z[2 * n:, :n] = z31
        z[:n, 2 * n:] = z31.T
        delta = max(0.0, -float(np.linalg.eigvalsh(z)[0]))
        a = self._a_b
        g = (rho * z[:n, :n] + z[n:2 * n, n:2 * n] + z[2 * n:, 2 * n:]
             + 2 * np.sqrt(loss) * a.T @ z[n:2 * n, :n] + 2 * np.sqrt(1 - loss) * a.T @ z31)
        g = 0.5 * (g + g.T) + delta * (rho + 2.0) * np.eye(n)
        w = np.linalg.eigvalsh(g)
        tr = float(np.sum(w))
        if not tr < 0:
            return float("nan")
        g_plus = float(max(w[-1], 0.0))
        return float("inf") if g_plus == 0.0 else n + abs(tr) / g_plus


@dataclass(frozen=True, eq=False)
class BestRate:
    """Best mean-square rate over all static gains at one loss (:func:`best_rate`).

    ``rate_interval = (lower, upper)``: ``upper`` is the exact rate ``r(T_K)`` of ``gain``
    (achieved by it, certified by ``certificate``); ``lower`` is the larger of the analytic
    bounds and the largest rho at which the LMI was reported infeasible (``lower_source``
    says which; the latter rests on the solver's claim, filtered by the numpy dual check).
    ``kind = "bound"``: the interval brackets ``inf_K r(T_K)``.
    """

    loss: float
    rate: float
    rate_interval: tuple[float, float]
    gain: np.ndarray
    p: np.ndarray | None
    certificate: Certificate | None
    certificate_verified: bool
    status: Status
    reason: str
    lower_source: str
    n_solves: int
    kind: str = "bound"


@dataclass(frozen=True, eq=False)
class MaxLoss:
    """Largest i.i.d. loss at which some static gain reaches mean-square rate rho.

    ``loss_interval = (lower, upper)``: ``lower`` is certified (``gain`` reaches rho at that
    loss, ``certificate`` checked in numpy), ``upper`` the smallest loss shown infeasible
    (solver claim + numpy dual check) or the analytic bound. ``status = "infeasible"`` when
    no loss in [0, 1] is tolerable (then ``loss`` is NaN).
    """

    rho: float
    loss: float
    loss_interval: tuple[float, float]
    gain: np.ndarray | None
    certificate: Certificate | None
    certificate_verified: bool
    status: Status
    reason: str
    upper_source: str
    n_solves: int
    kind: str = "bound"


def polish_gain(a_tilde, b_tilde, gain, loss: float, rounds: int = 2,
                target: float = -np.inf) -> np.ndarray:
    """Locally minimise the exact rate ``r(T_K)`` from ``gain`` (Nelder-Mead, restarted);
    stops early once the rate is at most ``target``."""
    a_t = np.asarray(a_tilde, float)
    b_t = np.asarray(b_tilde, float)
    k0 = np.asarray(gain, float)
    shape = k0.shape
    n = a_t.shape[0]
    eps = float(loss)
    base = eps * np.kron(a_t, a_t)
    keep = 1.0 - eps
    eigvals = np.linalg.eigvals

    def f(x):
        a_c = a_t + b_t @ x.reshape(shape)
        t_k = base + keep * (a_c[:, None, :, None] * a_c[None, :, None, :]).reshape(n * n, n * n)
        return float(np.max(np.abs(eigvals(t_k))))

    def stop(intermediate_result):
        if intermediate_result.fun <= target:
            raise StopIteration

    x, fx = k0.ravel(), f(k0.ravel())
    for _ in range(rounds):
        if fx <= target:
            break
        res = scipy.optimize.minimize(f, x, method="Nelder-Mead", callback=stop,
                                      options={"xatol": 1e-9, "fatol": 1e-13,
                                               "maxiter": 250 * x.size})
        if not res.fun < fx - 1e-15:
            break
        x, fx = res.x, float(res.fun)
    return x.reshape(shape)


def _finish_reason(reasons):
    return "; ".join(reasons) if reasons else "bracket converged"


def best_rate(a_tilde, b_tilde, loss: float, *, tol: float = 1e-6, max_iter: int = 40,
              polish: bool = True, initial_gain=None, lmi: RateLMI | None = None,
              options: SolverOptions = CLARABEL_ONLY) -> BestRate:
    """Best mean-square rate ``inf_K r(T_K)`` at loss eps, by bisection on rho.

    Parameters
    ----------
    a_tilde, b_tilde : the discrete plant (A~, B~), shapes (n, n), (n, m).
    loss : eps in [0, 1].
    tol : stop when the certified bracket is narrower than ``tol * max(1, upper)``; in (0, 1).
    max_iter : at most this many LMI solves.
    polish : refine each new best gain by Nelder-Mead on the exact rate.
    initial_gain : a gain to start from (polished first; e.g. the answer at a nearby loss).
    lmi : a compiled :class:`RateLMI` for this plant (the warm path for sweeps).
    options : solver attempts (:class:`~csc_analysis.bounds._solver.SolverOptions`).

    Returns
    -------
    :class:`BestRate`; ``status`` is ``optimal`` when the certified bracket is narrower
    than ``2 tol`` (relative), ``unknown`` when it is wider (``reason`` lists the solver
    trouble), ``unverified`` when no gain could be certified.
    """
    eps = float(check_probability("loss", loss))
    check_tolerance("tol", tol)
    lmi = lmi or RateLMI(a_tilde, b_tilde, options)
    a_t, b_t = lmi.a_tilde, lmi.b_tilde
    lower, lower_source = analytic_rate_lower_bound(a_t, b_t, eps)
    best = gain_certificate(a_t, b_t, np.zeros((b_t.shape[1], a_t.shape[0])), eps)
    if not best.verified and best.exact_rate == 0.0:  # A~ nilpotent: rate 0 at K = 0
        best = Certificate(0.0, eps, best.gain, np.eye(a_t.shape[0]), 0.0, 0.0, True)
    target = lower + 0.5 * tol * max(1.0, lower)
    if initial_gain is not None:
        g0 = np.asarray(initial_gain, float).reshape(best.gain.shape)
        for cand in ((g0, polish_gain(a_t, b_t, g0, eps, target=target)) if polish else (g0,)):
            c = gain_certificate(a_t, b_t, cand, eps)
            if c.verified and c.exact_rate < best.exact_rate:
                best = c
    trust_solver = b_t.shape[1] > 1  # single input: Elia's bound is tight (docstring)
    reasons: list[str] = []
    s_lo, s_hi = lower, best.exact_rate
    n = 0

    def close(c):
        return c.exact_rate - lower <= tol * max(1.0, c.exact_rate)

    while n < max_iter and not close(best) and s_hi - s_lo > tol * max(1.0, s_hi):
        mid = 0.5 * (s_lo + s_hi)
        pt = lmi.solve(mid, eps)
        n += 1
        if pt.gain is not None:
            g = polish_gain(a_t, b_t, pt.gain, eps, target=target) if polish else pt.gain
            for cand in (pt.gain, g):
                c = gain_certificate(a_t, b_t, cand, eps)
                if c.verified and c.exact_rate < best.exact_rate:
                    best = c
            s_hi = min(mid, best.exact_rate)
            if pt.status == "unverified":
                reasons.append(f"rho={mid:.8g}: LMI answer unverified ({pt.reason})")
        elif pt.status == "infeasible":
            s_lo = mid
            if trust_solver and mid > lower:
                lower, lower_source = mid, "LMI infeasible (solver claim + numpy dual check)"
        else:
            reasons.append(f"rho={mid:.8g}: {pt.status}: {pt.reason}")
            s_lo = mid  # not proven either way: search above, keep the proven lower side
    if not best.verified:
        return BestRate(eps, float("inf"), (lower, float("inf")), best.gain, None, best, False,
                        "unverified", _finish_reason(reasons), lower_source, n)
    upper = best.exact_rate
    lower = min(lower, upper)
    ok = upper - lower <= 2 * tol * max(1.0, upper)
    reason = _finish_reason(reasons) if ok or reasons else f"bracket open after {n} solves"
    return BestRate(eps, upper, (lower, upper), best.gain, best.p, best, True,
                    "optimal" if ok else "unknown", reason, lower_source, n)


def _analytic_loss_upper(a_t, b_t, rho):
    """Smallest eps at which the analytic rate lower bound reaches rho (1 if never)."""
    if analytic_rate_lower_bound(a_t, b_t, 1.0)[0] <= rho:
        return 1.0, "eps <= 1"
    if analytic_rate_lower_bound(a_t, b_t, 0.0)[0] > rho:
        return 0.0, "analytic: uncontrollable eigenvalue |z|^2 > rho"
    # the bound is nondecreasing in eps: a 32-way search, 12 rounds = 2^-60 (as 60
    # bisection steps), one vectorised evaluation per round
    lo, hi = 0.0, 1.0
    frac = np.linspace(0.0, 1.0, 33)
    for _ in range(12):
        xs = lo + (hi - lo) * frac
        above = analytic_rate_lower_bounds(a_t, b_t, xs) > rho
        above[0], above[-1] = False, True  # the known ends of the bracket
        j = int(np.argmax(above))
        lo, hi = float(xs[j - 1]), float(xs[j])
    return hi, analytic_rate_lower_bound(a_t, b_t, hi)[1]


def max_tolerable_loss(a_tilde, b_tilde, rho: float, *, tol: float = 1e-6,
                       max_iter: int = 40, polish: bool = True, lmi: RateLMI | None = None,
                       options: SolverOptions = CLARABEL_ONLY) -> MaxLoss:
    """Largest loss eps at which some static gain has ``r(T_K) <= rho``, by bisection on eps.

    Feasibility is monotone in eps (module docstring), so the bisection is valid; the
    analytic bounds of :func:`analytic_rate_lower_bound` cap the search from above (for a
    single input they are tight and solver claims only steer the search).
    """
    rho = float(check_positive("rho", rho))
    check_tolerance("tol", tol)
    lmi = lmi or RateLMI(a_tilde, b_tilde, options)
    a_t, b_t = lmi.a_tilde, lmi.b_tilde
    upper, upper_source = _analytic_loss_upper(a_t, b_t, rho)
    reasons: list[str] = []
    best: Certificate | None = None
    n = 0

    def certify(cands, eps):
        for cand in cands:
            if float(_rate(a_t, b_t, cand, np.asarray(eps))) < rho:
                c = gain_certificate(a_t, b_t, cand, eps, rho=rho)
                if c.verified:
                    return c
        return None

    def attempt(eps):
        nonlocal n
        pt = lmi.solve(rho, eps)
        n += 1
        cands = []
        if pt.gain is not None:
            cands += [pt.gain] + ([polish_gain(a_t, b_t, pt.gain, eps)] if polish else [])
        if polish and best is not None and pt.status != "infeasible":
            cands.append(polish_gain(a_t, b_t, best.gain, eps))  # solver-free fallback
        c = certify(cands, eps)
        if c is not None:
            return "feasible", c, pt.reason
        if pt.gain is not None:
            return "unknown", None, f"gain rate above rho ({pt.reason})"
        return pt.status, None, pt.reason

    if upper > 0:
        # K = 0 tolerates any loss when r(A~)^2 < rho
        c0 = gain_certificate(a_t, b_t, np.zeros((b_t.shape[1], a_t.shape[0])), 1.0, rho=rho)
        if c0.verified:
            return MaxLoss(rho, 1.0, (1.0, 1.0), c0.gain, c0, True, "optimal",
                           "the open loop already has rate <= rho", "eps <= 1", 0)
        st, c, why = attempt(0.0)
        if st == "infeasible":
            return MaxLoss(rho, float("nan"), (float("nan"), 0.0), None, None, False,
                           "infeasible", f"no gain reaches rho = {rho:g} even without loss "
                           f"({why})", "LMI infeasible at eps = 0 (solver claim)", n)
        if c is not None:
            best = c
        else:
            reasons.append(f"eps=0: {st}: {why}")
    else:
        return MaxLoss(rho, float("nan"), (float("nan"), 0.0), None, None, False, "infeasible",
                       f"no gain reaches rho = {rho:g} ({upper_source})", upper_source, 0)
    e_lo, e_hi = 0.0, upper
    while n < max_iter and e_hi - e_lo > tol:
        mid = 0.5 * (e_lo + e_hi)
        st, c, why = attempt(mid)
        if c is not None:
            best, e_lo = c, mid
        elif st == "infeasible":
            e_hi = mid
            if b_t.shape[1] > 1 and mid < upper:  # single input: Elia's bound is tight
                upper, upper_source = mid, "LMI infeasible (solver claim + numpy dual check)"
        else:
            reasons.append(f"eps={mid:.8g}: {st}: {why}")
            e_hi = mid  # not proven either way: search below, keep the proven upper side
    if best is None:
        return MaxLoss(rho, float("nan"), (float("nan"), upper), None, None, False,
                       "unverified", _finish_reason(reasons), upper_source, n)
    lower = best.loss
    ok = upper - lower <= 2 * tol
    reason = _finish_reason(reasons) if ok or reasons else f"bracket open after {n} solves"
    return MaxLoss(rho, lower, (lower, upper), best.gain, best, True,
                   "optimal" if ok else "unknown", reason, upper_source, n)


def best_rate_curve(a_tilde, b_tilde, losses, *, tol: float = 1e-6, polish: bool = True,
                    options: SolverOptions = CLARABEL_ONLY) -> list[BestRate]:
    """:func:`best_rate` at each loss, re-using one compiled :class:`RateLMI` and starting
    from the previous loss's gain (the warm path). Sweeps default to Clarabel-only
    attempts (SCS retries cost seconds); trouble still shows as ``unknown``."""
    lmi = RateLMI(a_tilde, b_tilde, options)
    out: list[BestRate] = []
    prev = None
    for e in np.atleast_1d(np.asarray(losses, dtype=float)):
        r = best_rate(a_tilde, b_tilde, float(e), tol=tol, polish=polish, initial_gain=prev,
                      lmi=lmi)
        prev = r.gain if r.certificate_verified else prev
        out.append(r)
    return out
