"""A compiled scorer of P1 for the optimisers: cost, residuals and violation of candidates.

:func:`~csc_analysis.model.design.evaluate_designs` is the reference: a NumPy array program
that returns every quantity of P1 for millions of candidates. An optimiser needs far less --
J, the five residuals and the scaled violation -- for a few candidates at a time (a DE
population of N_p = 15, an SLSQP finite-difference stencil of D + 1 points), where NumPy's
cost per call (about 0.4 ms for the ~300 array operations of one evaluation, whatever the
number of candidates) dominates. This module evaluates the same formulas, with the same
arithmetic in the same order, in Numba-compiled loops: per candidate for Theorems 1-4, and
with the candidates as the inner loop for the N-step cost recursion (so that the serial steps
of different candidates overlap). About 0.3 microseconds per candidate and no per-call
overhead inside compiled callers (``benchmarks/bench_de.py``).

It covers the closed-form variants ``printed`` and ``derived`` (Theorems 1-4 and
``ControlCost``, as :func:`~csc_analysis.model.design.evaluate_designs` evaluates them). The
``exact`` variant needs the special function of the exact effective capacity
(:func:`~csc_analysis.model.special.log_rayleigh_attenuation`) and stays on the NumPy path
(:func:`pack` returns None).

``tests/test_p1_kernel.py`` checks the kernel against :func:`evaluate_designs` on random
candidates of both variants, on the boundaries of Theorem 1's domain and on non-finite
input.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..variants import closed_form
from .design import P1Problem, _Constants, _quad_plan
from .links import LN2
from .sensing import _geometric_sum

SUPPORTED_VARIANTS: tuple[str, ...] = ("printed", "derived")

#: output columns of the kernel, per candidate
COST, VIOLATION, RES0 = 0, 1, 2           # RES0 .. RES0 + 4: the residuals of CONSTRAINTS
LOSS, RATE = 7, 8
N_OUT = 9

# per-instance scalars (columns of KernelData.scalars)
(_TH_U, _SB_U, _TH_D, _SB_D, _DMAX, _CD, _LAM_U, _RHO, _W0, _VX, _VAX, _XM2, _FE_A, _FE_B,
 _FE_FLOOR) = range(15)
_N_SCALARS = 15


@dataclass(frozen=True, eq=False)
class KernelData:
    """The constants of I instances, packed for the compiled kernel (build with :func:`pack`).

    ``scalars`` (I, 15): link parameters, D_c,max, c_d, lambda_u, rho, W_0, |X^|_P^2,
    |A~X^|_P^2, X_M'X_M, and F_e = max(floor, alpha + c * beta) (or ``c / beta``);
    ``x_hat`` (I, n); ``g`` (I, m) = B~'P A~ X^; shared plant and weight plans.
    """

    scalars: np.ndarray
    x_hat: np.ndarray
    g: np.ndarray
    a_tilde: np.ndarray
    b_tilde: np.ndarray
    gram_plan: np.ndarray      # (k, 3) rows (i, j, c) of u'(B~'PB~)u
    gram_b_plan: np.ndarray    # Tr(K'B~'B~K) = sum c kk_ij
    gram_m_plan: np.ndarray    # Tr(K'M'PMK)
    q_plan: np.ndarray
    r_plan: np.ndarray
    pf_plan: np.ndarray
    horizon: int
    printed: bool
    fe_divide: bool            # F_e = alpha + c / beta (the printed T < 1 branch)
    n_instances: int

    def take(self, idx) -> KernelData:
        """The instances ``idx`` (int array)."""
        idx = np.asarray(idx, dtype=np.int64)
        return KernelData(self.scalars[idx], self.x_hat[idx], self.g[idx], self.a_tilde,
                          self.b_tilde, self.gram_plan, self.gram_b_plan, self.gram_m_plan,
                          self.q_plan, self.r_plan, self.pf_plan, self.horizon, self.printed,
                          self.fe_divide, int(idx.size))


def _plan(mat) -> np.ndarray:
    rows = _quad_plan(np.asarray(mat, dtype=float))
    return np.array(rows, dtype=float).reshape(-1, 3)


def pack(problem: P1Problem) -> KernelData | None:
    """Pack ``problem`` for the kernel; None for the ``exact`` variant (NumPy path only)."""
    if problem.variant not in SUPPORTED_VARIANTS:
        return None
    cf = closed_form(problem.variant)
    c = _Constants.build(problem)
    n_i = problem.n_instances
    trace_a, e0, tau = c.trace_a, c.e0[:, 0], c.tau[:, 0]
    fe_floor = np.full(n_i, -np.inf)
    divide = False
    # F_e as _bound_from_traces evaluates it, with the c-independent parts computed here
    if cf == "printed" and abs(trace_a - 1.0) <= 1e-12:
        alpha, beta = e0, tau
    elif cf == "printed" and trace_a < 1.0:
        alpha, beta, divide = e0, np.full(n_i, 1.0 - trace_a), True
    else:
        alpha, beta = trace_a**tau * e0, _geometric_sum(trace_a, tau)
        if cf == "derived":
            fe_floor = e0
    up, dn = problem.uplink, problem.downlink
    col = lambda v: np.broadcast_to(np.asarray(v, dtype=float), (n_i,))  # noqa: E731
    scalars = np.empty((n_i, _N_SCALARS))
    scalars[:, _TH_U] = col(up.theta)
    scalars[:, _SB_U] = col(np.asarray(up.snr_linear, float) * np.asarray(up.beta, float))
    scalars[:, _TH_D] = col(dn.theta)
    scalars[:, _SB_D] = col(np.asarray(dn.snr_linear, float) * np.asarray(dn.beta, float))
    scalars[:, _DMAX] = problem.d_max_s
    scalars[:, _CD] = problem.c_d
    scalars[:, _LAM_U] = problem.lambda_u
    scalars[:, _RHO] = problem.rho
    scalars[:, _W0] = problem.total_bandwidth_hz
    scalars[:, _VX] = c.v_x[:, 0]
    scalars[:, _VAX] = c.v_ax[:, 0]
    scalars[:, _XM2] = c.x_m2[:, 0]
    scalars[:, _FE_A] = alpha
    scalars[:, _FE_B] = beta
    scalars[:, _FE_FLOOR] = fe_floor
    return KernelData(
        scalars=scalars, x_hat=np.ascontiguousarray(c.x_hat, dtype=float),
        g=np.ascontiguousarray(c.g, dtype=float),
        a_tilde=np.ascontiguousarray(problem.a_tilde, dtype=float),
        b_tilde=np.ascontiguousarray(problem.b_tilde, dtype=float),
        gram_plan=_plan(c.gram), gram_b_plan=_plan(c.gram_b), gram_m_plan=_plan(c.gram_m),
        q_plan=_plan(problem.q), r_plan=_plan(problem.r), pf_plan=_plan(problem.p_terminal),
        horizon=int(problem.horizon), printed=cf == "printed", fe_divide=divide,
        n_instances=n_i)


_PACKED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def pack_cached(problem: P1Problem) -> KernelData | None:
    """:func:`pack`, computed once per problem object (problems are immutable)."""
    try:
        return _PACKED[problem]
    except KeyError:
        data = _PACKED[problem] = pack(problem)
        return data


# -- the compiled kernel -----------------------------------------------------------------
@njit(cache=True, nogil=True, error_model="numpy")
def _nanmin(a, b):
    """np.minimum: NaN if either is NaN."""
    if a != a or b != b:
        return np.nan
    return a if a < b else b


@njit(cache=True, nogil=True, error_model="numpy")
def _nanmax(a, b):
    """np.maximum: NaN if either is NaN."""
    if a != a or b != b:
        return np.nan
    return a if a > b else b


@njit(cache=True, nogil=True, error_model="numpy")
def _capacity(w, theta, sb, printed):
    """Theorem 1's closed form (``_capacity_closed_form``)."""
    a = theta * w / LN2
    log_term = np.log(sb) + np.log(a - 1.0)
    if printed:
        return log_term / theta - 1.0 / sb
    return (log_term - 1.0 / sb) / theta


@njit(cache=True, nogil=True, error_model="numpy")
def _gram_entry(kbuf, i, j):
    """(K K')_ij = sum_l K_il K_jl."""
    acc = kbuf[i, 0] * kbuf[j, 0]
    for col in range(1, kbuf.shape[1]):
        acc += kbuf[i, col] * kbuf[j, col]
    return acc


@njit(cache=True, nogil=True, error_model="numpy")
def _gram_trace(kbuf, plan):
    """Tr(K'GK) = sum over the plan rows (i, j, c) of c (KK')_ij."""
    acc = 0.0
    for r in range(plan.shape[0]):
        term = _gram_entry(kbuf, int(plan[r, 0]), int(plan[r, 1])) * plan[r, 2]
        acc = term if r == 0 else acc + term
    return acc


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _score_one(z, s, x0, g, gram_plan, gram_b_plan, gram_m_plan, printed, fe_divide, out,
               kbuf, u0):
    """Everything of one decision vector ``z`` = [K.ravel(), W_u, W_d] but the cost: the
    columns of ``out`` (N_OUT,) other than COST; returns 1 - eps_c, and u0 = K X^ in ``u0``.
    ``kbuf`` (m, n) receives K."""
    m, n = kbuf.shape
    d = m * n + 2
    for i in range(m):
        for j in range(n):
            kbuf[i, j] = z[i * n + j]
    w_u = z[d - 2]
    w_d = z[d - 1]
    th_u, sb_u, th_d, sb_d = s[_TH_U], s[_SB_U], s[_TH_D], s[_SB_D]
    d_max, c_d = s[_DMAX], s[_CD]

    # -- links and queues (Theorems 1-3) ----------------------------------------------
    wu_safe = w_u if w_u > 0 else 1.0
    wd_safe = w_d if w_d > 0 else 1.0
    a_u = th_u * wu_safe / LN2
    a_d = th_d * wd_safe / LN2
    ok_u = (w_u > 0) and (a_u > 1.0)
    ok_d = (w_d > 0) and (a_d > 1.0)
    c_u = _capacity(wu_safe if ok_u else 1e9, th_u, sb_u, printed)
    c_dn = _capacity(wd_safe if ok_d else 1e9, th_d, sb_d, printed)
    domain = _nanmax(_nanmax(1.0 - a_u, 1.0 - a_d), _nanmax(-w_u, -w_d))
    mu_u = th_u * c_u
    mu_d = th_d * c_dn
    ok = ok_u and ok_d and (mu_u > 0) and (mu_d > 0)
    domain = _nanmax(domain, _nanmax(-mu_u, -mu_d))
    mu_u_s = mu_u if ok else 1.0
    mu_d_s = mu_d if ok else 2.0
    if printed:
        eps = (np.exp(-d_max * mu_d_s) * mu_u_s - np.exp(-d_max * mu_u_s) * mu_d_s) \
            / (mu_u_s - mu_d_s) if mu_u_s != mu_d_s else np.nan
        if not np.isfinite(eps):
            eps = 2.0
    else:
        aa = mu_u_s * d_max
        bb = mu_d_s * d_max
        mm = _nanmin(aa, bb)
        h = abs(aa - bb)
        phi1 = 1.0 if h < 1e-300 else -np.expm1(-h) / h
        eps = np.exp(-mm) * (1.0 + mm * phi1)
    if not ok:
        eps = 1.0
    if printed:
        wu2 = wu_safe if ok else 1e9
        wd2 = wd_safe if ok else 1e9
        cu2 = _capacity(wu2, th_u, sb_u, True)
        if th_u < th_d:
            down = (np.log(sb_d * (wd2 * th_d / LN2)) + c_d * np.log(sb_u)
                    + c_d * np.log(wu2 * (th_d - th_u) / LN2)) / (c_d * th_u)
        else:
            down = np.log(sb_d * (wd2 * th_d / LN2 - 1.0)) / (c_d * th_d) - 1.0 / sb_d
        lam_max = _nanmin(cu2, down)
    else:
        if th_d <= th_u:
            down = c_dn / c_d
        else:
            down = (th_d * c_dn / c_d - (th_d - th_u) * c_u) / th_u
        lam_max = _nanmin(c_u, down)
    if not (ok and np.isfinite(lam_max)):
        lam_max = 0.0
    eps_c = eps if eps != eps else min(max(eps, 0.0), 1.0)
    keep = 1.0 - eps_c

    # -- u0 = K X^ and the Gram traces of K ----------------------------------------------
    for i in range(m):
        acc = kbuf[i, 0] * x0[0]
        for j in range(1, n):
            acc += kbuf[i, j] * x0[j]
        u0[i] = acc

    t_b = _gram_trace(kbuf, gram_b_plan)
    t_m = _gram_trace(kbuf, gram_m_plan)

    # -- F_e (Longeq_1) ----------------------------------------------------------------
    c_term = (eps_c - eps_c * eps_c) * t_b * s[_XM2]
    if fe_divide:
        f_e = s[_FE_A] + c_term / s[_FE_B]
    else:
        f_e = s[_FE_A] + c_term * s[_FE_B]
    if s[_FE_FLOOR] > -np.inf:
        f_e = _nanmax(s[_FE_FLOOR], f_e)

    # -- Theorem 4 at X^ (rhoTheorem) ----------------------------------------------------
    cross = u0[0] * (2.0 * g[0])
    for i in range(1, m):
        cross += u0[i] * (2.0 * g[i])
    quad = 0.0
    first = True
    for r in range(gram_plan.shape[0]):
        i, j = int(gram_plan[r, 0]), int(gram_plan[r, 1])
        term = (u0[i] * u0[j]) * gram_plan[r, 2]
        quad = term if first else quad + term
        first = False
    cross += quad
    cross += f_e * t_m
    f_rho = s[_VAX] + keep * cross
    v_x = s[_VX]
    rate = f_rho / v_x if v_x > 0 else np.inf

    # -- residuals and the scaled violation ---------------------------------------------
    res0 = s[_LAM_U] - lam_max
    res1 = rate - s[_RHO]
    res2 = w_u + w_d - s[_W0]
    res3 = _nanmax(-eps, eps - 1.0)
    res4 = domain
    viol = 0.0
    bad = False
    for val in (res0 / s[_LAM_U], res1 / s[_RHO], res2 / s[_W0], res3, res4):
        if val != val:
            bad = True
        elif val > 0.0:
            viol += val
    out[VIOLATION] = np.inf if bad else viol
    out[RES0] = res0
    out[RES0 + 1] = res1
    out[RES0 + 2] = res2
    out[RES0 + 3] = res3
    out[RES0 + 4] = res4
    out[LOSS] = eps
    out[RATE] = rate
    return keep


@njit(cache=True, nogil=True, error_model="numpy")
def _cost_block(ws, p, m, n, x0, a_t, b_t, q_plan, r_plan, pf_plan, horizon, printed, out):
    """``J`` (``ControlCost``) along ``P1f`` for the p candidates whose K, 1 - eps_c and u0
    are in the workspace, into ``out[:, COST]``; the candidates are the inner loop, so the
    N serial steps of the recursion of different candidates overlap (the same arithmetic,
    in the same order, as ``_predicted_cost_block``)."""
    nq, nr = q_plan.shape[0], r_plan.shape[0]
    kr, xr, xnr, ur, sxr, sur, keepr, u0r = _rows(m, n, nq, nr)
    for j in range(n):
        for k in range(p):
            ws[xr + j, k] = x0[j]
    for i in range(m):
        for k in range(p):
            ws[ur + i, k] = ws[u0r + i, k]
    for r in range(nq):
        for k in range(p):
            ws[sxr + r, k] = 0.0
    for r in range(nr):
        for k in range(p):
            ws[sur + r, k] = 0.0
    for step in range(horizon):
        if step > 0:
            for i in range(m):
                for k in range(p):
                    ws[ur + i, k] = ws[kr + i * n, k] * ws[xr, k]
                for j in range(1, n):
                    for k in range(p):
                        ws[ur + i, k] += ws[kr + i * n + j, k] * ws[xr + j, k]
        for r in range(nq):
            a, b = int(q_plan[r, 0]), int(q_plan[r, 1])
            for k in range(p):
                ws[sxr + r, k] += ws[xr + a, k] * ws[xr + b, k]
        for r in range(nr):
            a, b = int(r_plan[r, 0]), int(r_plan[r, 1])
            for k in range(p):
                ws[sur + r, k] += ws[ur + a, k] * ws[ur + b, k]
        for i in range(n):
            first = True
            for j in range(n):
                c = a_t[i, j]
                if c == 0.0:
                    continue
                for k in range(p):
                    term = ws[xr + j, k] if c == 1.0 else ws[xr + j, k] * c
                    ws[xnr + i, k] = term if first else ws[xnr + i, k] + term
                first = False
            for j in range(m):
                c = b_t[i, j]
                if c == 0.0:
                    continue
                for k in range(p):
                    term = (ws[keepr, k] * c) * ws[ur + j, k]
                    ws[xnr + i, k] = term if first else ws[xnr + i, k] + term
                first = False
            if first:
                for k in range(p):
                    ws[xnr + i, k] = 0.0
        for i in range(n):
            for k in range(p):
                ws[xr + i, k] = ws[xnr + i, k]
    w_f = 0.5 if printed else 1.0
    for k in range(p):
        cost = 0.0
        for r in range(nq):
            cost += q_plan[r, 2] * ws[sxr + r, k]
        for r in range(nr):
            cost += r_plan[r, 2] * ws[sur + r, k]
        term_cost = 0.0
        for r in range(pf_plan.shape[0]):
            term = (ws[xr + int(pf_plan[r, 0]), k] * ws[xr + int(pf_plan[r, 1]), k]) \
                * pf_plan[r, 2]
            term_cost = term if r == 0 else term_cost + term
        out[k, COST] = cost + w_f * term_cost


@njit(cache=True, nogil=True)
def _rows(m, n, nq, nr):
    """Row offsets of the workspace: K (m n), X (n), X_next (n), u (m), the stage moments
    of Q (nq) and R (nr), 1 - eps_c (1), u0 (m)."""
    kr = 0
    xr = kr + m * n
    xnr = xr + n
    ur = xnr + n
    sxr = ur + m
    sur = sxr + nq
    keepr = sur + nr
    u0r = keepr + 1
    return kr, xr, xnr, ur, sxr, sur, keepr, u0r


@njit(cache=True, nogil=True)
def workspace(p, m, n, q_plan, r_plan):
    """The scratch array of :func:`score_block` for up to p candidates."""
    return np.empty((m * n + 2 * n + 2 * m + q_plan.shape[0] + r_plan.shape[0] + 1, p))


@njit(cache=True, nogil=True, error_model="numpy")
def score_block(z, s, x0, g, a_t, b_t, gram_plan, gram_b_plan, gram_m_plan, q_plan, r_plan,
                pf_plan, horizon, printed, fe_divide, out, ws, kbuf, u0):
    """Score the candidates ``z`` (P, D) into ``out`` (P, N_OUT) using the workspace ``ws``
    (:func:`workspace`) and the buffers ``kbuf`` (m, n), ``u0`` (m,)."""
    n = a_t.shape[0]
    m = b_t.shape[1]
    p = z.shape[0]
    kr, _, _, _, _, _, keepr, u0r = _rows(m, n, q_plan.shape[0], r_plan.shape[0])
    for k in range(p):
        keep = _score_one(z[k], s, x0, g, gram_plan, gram_b_plan, gram_m_plan, printed,
                          fe_divide, out[k], kbuf, u0)
        ws[keepr, k] = keep
        for i in range(m):
            ws[u0r + i, k] = u0[i]
            for j in range(n):
                ws[kr + i * n + j, k] = kbuf[i, j]
    _cost_block(ws, p, m, n, x0, a_t, b_t, q_plan, r_plan, pf_plan, horizon, printed, out)


@njit(cache=True, nogil=True, error_model="numpy")
def score_instance(z, s, x0, g, a_t, b_t, gram_plan, gram_b_plan, gram_m_plan, q_plan, r_plan,
                   pf_plan, horizon, printed, fe_divide, out):
    """Score the candidates ``z`` (P, D) of one instance into ``out`` (P, N_OUT)."""
    n = a_t.shape[0]
    m = b_t.shape[1]
    ws = workspace(z.shape[0], m, n, q_plan, r_plan)
    score_block(z, s, x0, g, a_t, b_t, gram_plan, gram_b_plan, gram_m_plan, q_plan, r_plan,
                pf_plan, horizon, printed, fe_divide, out, ws, np.empty((m, n)), np.empty(m))


def instance_args(data: KernelData, i: int) -> tuple:
    """The arguments of :func:`score_instance` after ``z`` and before ``out``."""
    return (data.scalars[i], data.x_hat[i], data.g[i], data.a_tilde, data.b_tilde,
            data.gram_plan, data.gram_b_plan, data.gram_m_plan, data.q_plan, data.r_plan,
            data.pf_plan, data.horizon, data.printed, data.fe_divide)


def warm_up(data: KernelData) -> None:
    """Compile (or load from Numba's cache) the scorer for Python callers: one candidate."""
    d = data.b_tilde.shape[1] * data.a_tilde.shape[0] + 2
    score_instance(np.ones((1, d)), *instance_args(data, 0), np.empty((1, N_OUT)))


def score(data: KernelData, z) -> np.ndarray:
    """Score candidates ``z`` (I, P, D) of the I instances of ``data``: (I, P, N_OUT)."""
    z = np.ascontiguousarray(z, dtype=float)
    out = np.empty((*z.shape[:2], N_OUT))
    for i in range(z.shape[0]):
        score_instance(z[i], *instance_args(data, i), out[i])
    return out
