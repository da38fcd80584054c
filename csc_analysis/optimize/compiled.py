"""The compiled engine of P1: a scorer of candidates and Algorithm 1's generation loop (Numba).

**Scorer.** :func:`~csc_analysis.model.design.evaluate_designs` is the reference: a NumPy
array program that returns every quantity of P1 for millions of candidates. An optimiser
needs far less -- J, the five residuals and the scaled violation -- for a few candidates at a
time (a DE population of N_p = 15, an SLSQP finite-difference stencil of D + 1 points), where
NumPy's cost per call (about 0.4 ms for the ~300 array operations of one evaluation, whatever
the number of candidates) dominates. :func:`score_block` evaluates the same formulas, with the
same arithmetic in the same order, in compiled loops: per candidate for Theorems 1-4, and with
the candidates as the inner loop for the N-step cost recursion (so that the serial steps of
different candidates overlap). About 0.3 microseconds a candidate, no per-call overhead inside
compiled callers (``benchmarks/bench_de.py``). It covers the closed-form variants ``printed``
and ``derived``; the ``exact`` variant needs the special function of the exact effective
capacity (:func:`~csc_analysis.model.special.log_rayleigh_attenuation`) and stays on the NumPy
path (:func:`pack` returns None).

**Loop.** :func:`~csc_analysis.optimize.de.de_minimize` is the reference loop: generic (any
``evaluate`` callback), NumPy, one array program per generation for a whole batch. With the
scorer compiled, its ~0.1 ms of array calls per generation would dominate; :func:`de_minimize_p1`
runs the same generations -- the same random draws in the same order, the same mutation,
crossover, bound handling, selection, archive and stop rules for every :class:`.de.DEOptions`
-- in one compiled loop per instance that calls the scorer directly. It draws from each
instance's own :class:`numpy.random.Generator` (Numba draws from the generator's bit
generator: the stream NumPy would give) in the reference's order: the initial population
(N_p x D), then per generation N_p x (2 D + 4) uniforms (3 donors, D crossover, 1 j_rand,
D bound handling). It draws only what it uses, where the reference draws 32 generations ahead,
so the generators end in other states; the results do not depend on that.

Both live in this one module on purpose: Numba's cache of a function is keyed on the file that
defines it, and the loop compiles the scorer into itself, so a scorer in another file could
be edited without the cached loop noticing.

``tests/test_compiled.py`` checks the scorer against :func:`evaluate_designs` (random
candidates of both variants and two plants, exact points of Theorem 1's domain boundary,
non-finite input) and the loop against :func:`de_minimize` given the same scores (identical
populations, outputs, counts and stop reasons for every option value).
"""

from __future__ import annotations

import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..errors import DimensionError
from ..model.design import CONSTRAINTS, P1Problem, _Constants, _quad_plan, constraints_for
from ..model.links import LN2
from ..model.sensing import _geometric_sum
from ..model.stability import BOTH, MEAN_SQUARE, THEOREM4
from ..scenario import DESettings
from ..variants import closed_form
from .de import PAPER, CoreResult, DEOptions, _check_inputs

SUPPORTED_VARIANTS: tuple[str, ...] = ("printed", "derived")

#: output columns of the kernel, per candidate
COST, VIOLATION, RES0 = 0, 1, 2           # RES0 .. RES0 + 4: the residuals of CONSTRAINTS
LOSS, RATE = 7, 8
MS_RATE, RES_MS = 9, 10                   # exact mean-square rate and its residual (NaN
N_OUT = 11                                # where the stability condition does not use it)

#: stability condition -> code of the kernel (theorem4 0, mean_square 1, both 2)
STABILITY_CODES = {THEOREM4: 0, MEAN_SQUARE: 1, BOTH: 2}


def residual_columns(stability: str) -> np.ndarray:
    """Output columns of the residuals of ``constraints_for(stability)``, in that order."""
    col = {c: RES0 + i for i, c in enumerate(CONSTRAINTS)} | {"mean_square": RES_MS}
    return np.array([col[c] for c in constraints_for(stability)], dtype=np.int64)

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
    stability: int = 0         # STABILITY_CODES of the problem's stability condition

    def take(self, idx) -> KernelData:
        """The instances ``idx`` (int array)."""
        idx = np.asarray(idx, dtype=np.int64)
        return KernelData(self.scalars[idx], self.x_hat[idx], self.g[idx], self.a_tilde,
                          self.b_tilde, self.gram_plan, self.gram_b_plan, self.gram_m_plan,
                          self.q_plan, self.r_plan, self.pf_plan, self.horizon, self.printed,
                          self.fe_divide, int(idx.size), self.stability)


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
        n_instances=n_i, stability=STABILITY_CODES[problem.stability])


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


@njit(cache=True, nogil=True, error_model="numpy")
def _ms_rate(a_t, b_t, kbuf, eps):
    """r(T_K(eps)) on the symmetric matrices (``model.stability.second_moment_sym``, the
    same matrix entry by entry); inf for non-finite input."""
    n, m = a_t.shape[0], b_t.shape[1]
    if not eps == eps:
        return np.inf
    a_c = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            acc = a_t[i, j]
            for k in range(m):
                acc += b_t[i, k] * kbuf[k, j]
            if not np.isfinite(acc):
                return np.inf
            a_c[i, j] = acc
    ns = n * (n + 1) // 2
    iu = np.empty(ns, dtype=np.int64)
    ju = np.empty(ns, dtype=np.int64)
    r = 0
    for i in range(n):
        for j in range(i, n):
            iu[r] = i
            ju[r] = j
            r += 1
    t = np.empty((ns, ns), dtype=np.complex128)
    for r in range(ns):
        c, d = iu[r], ju[r]
        for q in range(ns):
            a, b = iu[q], ju[q]
            if a == b:
                va = a_t[c, a] * a_t[d, a]
                vc = a_c[c, a] * a_c[d, a]
            else:
                va = a_t[c, a] * a_t[d, b] + a_t[c, b] * a_t[d, a]
                vc = a_c[c, a] * a_c[d, b] + a_c[c, b] * a_c[d, a]
            t[r, q] = eps * va + (1.0 - eps) * vc
    ev = np.linalg.eigvals(t)
    best = 0.0
    for v in ev:
        best = max(best, abs(v))
    return best


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _score_one(z, s, x0, g, gram_plan, gram_b_plan, gram_m_plan, printed, fe_divide, out,
               kbuf, u0, a_t, b_t, stab):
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

    # -- the exact mean-square rate (stability "mean_square", "both") --------------------
    ms = _ms_rate(a_t, b_t, kbuf, eps_c) if stab > 0 else np.nan
    res_ms = ms - s[_RHO]

    # -- residuals and the scaled violation ---------------------------------------------
    res0 = s[_LAM_U] - lam_max
    res1 = rate - s[_RHO]
    res2 = w_u + w_d - s[_W0]
    res3 = _nanmax(-eps, eps - 1.0)
    res4 = domain
    viol = 0.0
    bad = False
    # the order of evaluate_designs' sum: CONSTRAINTS, then mean_square ("both");
    # "mean_square" puts its residual where P1c's stands
    v1 = res_ms / s[_RHO] if stab == 1 else res1 / s[_RHO]
    v5 = res_ms / s[_RHO] if stab == 2 else 0.0
    for val in (res0 / s[_LAM_U], v1, res2 / s[_W0], res3, res4, v5):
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
    out[MS_RATE] = ms
    out[RES_MS] = res_ms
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
def score_block(z, inst, out, ws, kbuf, u0):
    """Score the candidates ``z`` (P, D) of one instance into ``out`` (P, N_OUT).

    ``inst`` is the instance's tuple of constants (:func:`instance_args`); ``ws`` the
    workspace (:func:`workspace`), ``kbuf`` (m, n) and ``u0`` (m,) scratch buffers."""
    (s, x0, g, a_t, b_t, gram_plan, gram_b_plan, gram_m_plan, q_plan, r_plan, pf_plan, horizon,
     printed, fe_divide, stab) = inst
    n = a_t.shape[0]
    m = b_t.shape[1]
    p = z.shape[0]
    kr, _, _, _, _, _, keepr, u0r = _rows(m, n, q_plan.shape[0], r_plan.shape[0])
    for k in range(p):
        keep = _score_one(z[k], s, x0, g, gram_plan, gram_b_plan, gram_m_plan, printed,
                          fe_divide, out[k], kbuf, u0, a_t, b_t, stab)
        ws[keepr, k] = keep
        for i in range(m):
            ws[u0r + i, k] = u0[i]
            for j in range(n):
                ws[kr + i * n + j, k] = kbuf[i, j]
    _cost_block(ws, p, m, n, x0, a_t, b_t, q_plan, r_plan, pf_plan, horizon, printed, out)


@njit(cache=True, nogil=True, error_model="numpy")
def score_instance(z, inst, out):
    """Score the candidates ``z`` (P, D) of one instance into ``out`` (P, N_OUT)."""
    a_t, b_t, q_plan, r_plan = inst[3], inst[4], inst[8], inst[9]
    n = a_t.shape[0]
    m = b_t.shape[1]
    ws = workspace(z.shape[0], m, n, q_plan, r_plan)
    score_block(z, inst, out, ws, np.empty((m, n)), np.empty(m))


def instance_args(data: KernelData, i: int) -> tuple:
    """The constants of instance ``i`` as the tuple ``inst`` of :func:`score_block`."""
    return (data.scalars[i], data.x_hat[i], data.g[i], data.a_tilde, data.b_tilde,
            data.gram_plan, data.gram_b_plan, data.gram_m_plan, data.q_plan, data.r_plan,
            data.pf_plan, data.horizon, data.printed, data.fe_divide, data.stability)


def n_decision(data: KernelData) -> int:
    """D = m n + 2, the length of a decision vector."""
    return data.b_tilde.shape[1] * data.a_tilde.shape[0] + 2


def score(data: KernelData, z) -> np.ndarray:
    """Score candidates ``z`` (I, P, D) of the I instances of ``data``: (I, P, N_OUT)."""
    z = np.ascontiguousarray(z, dtype=float)
    d = n_decision(data)
    if z.ndim != 3 or z.shape[0] != data.n_instances or z.shape[2] != d:
        raise DimensionError(f"z: expected shape ({data.n_instances}, P, {d}) but found "
                             f"{z.shape}")
    out = np.empty((*z.shape[:2], N_OUT))
    for i in range(z.shape[0]):
        score_instance(z[i], instance_args(data, i), out[i])
    return out


# -- Algorithm 1, compiled ------------------------------------------------------------
_DONORS = {"distinct": 0, "any": 1}
_CROSSOVER = {"vector": 0, "component": 1, "binomial": 2}
_SELECTION = {"paper": 0, "deb": 1}
_BOUNDS = {"clip": 0, "bounce": 1, "reinit": 2, "none": 3}
_STOP = {"printed": 0, "best": 1}
_OUTPUT = {"population": 0, "archive": 1}
_TOL_SCALE = {"absolute": 0, "relative": 1}
REASONS = ("max_generations", "stalled", "infeasible_stalled")


def option_codes(opt: DEOptions) -> np.ndarray:
    """The options as the integer codes of the compiled loop."""
    return np.array([_DONORS[opt.donors], _CROSSOVER[opt.crossover], _SELECTION[opt.selection],
                     _BOUNDS[opt.bounds], _STOP[opt.stop], _OUTPUT[opt.output],
                     _TOL_SCALE[opt.tol_scale], opt.infeasible_patience], dtype=np.int64)


@njit(cache=True, nogil=True, error_model="numpy")
def _better(c1, v1, c2, v2):
    """Deb's order: is (c1, v1) strictly better than (c2, v2)?"""
    f1 = v1 <= 0
    f2 = v2 <= 0
    return (f1 and f2 and c1 < c2) or (f1 and not f2) or (not f1 and not f2 and v1 < v2)


@njit(cache=True, nogil=True, error_model="numpy")
def _best_index(cost, viol):
    """Best member by Deb's order, as :func:`.de._best_index`: the first feasible member of
    least cost (a NaN cost counting as +inf), else the first of least violation (NaN as
    +inf)."""
    best = -1
    best_c = np.inf
    for k in range(cost.shape[0]):
        if viol[k] <= 0:
            c = cost[k] if cost[k] == cost[k] else np.inf
            if best < 0 or c < best_c:
                best, best_c = k, c
    if best >= 0:
        return best
    best = 0
    best_v = np.inf
    for k in range(viol.shape[0]):
        v = viol[k] if viol[k] == viol[k] else np.inf
        if k == 0 or v < best_v:
            best, best_v = k, v
    return best


@njit(cache=True, nogil=True, error_model="numpy")
def _tol(tol, ref, relative):
    return tol * max(1.0, abs(ref)) if relative else tol


@njit(cache=True, nogil=True, error_model="numpy")
def _draw_donors(u0, u1, u2, k, p, distinct):
    if not distinct:
        return min(int(u0 * p), p - 1), min(int(u1 * p), p - 1), min(int(u2 * p), p - 1)
    r1 = min(int(u0 * (p - 1)), p - 2)
    r1 += 1 if r1 >= k else 0
    e0, e1 = min(k, r1), max(k, r1)
    r2 = min(int(u1 * (p - 2)), p - 3)
    r2 += 1 if r2 >= e0 else 0
    r2 += 1 if r2 >= e1 else 0
    # sorted (k, r1, r2)
    a, b, c = e0, e1, r2
    if c < b:
        b, c = c, b
    if b < a:
        a, b = b, a
    r3 = min(int(u2 * (p - 3)), p - 4)
    r3 += 1 if r3 >= a else 0
    r3 += 1 if r3 >= b else 0
    r3 += 1 if r3 >= c else 0
    return r1, r2, r3


@njit(cache=True, nogil=True, error_model="numpy")
def _run(rng, lower, upper, initial, has_initial, p, f_w, p_cr, max_gen, patience, tol, codes,
         inst, pop, x_out, summary):
    """One instance of Algorithm 1; writes ``pop`` (P, D), ``x_out`` (D,) and ``summary``
    [cost, violation, generations, evaluations, reason code]."""
    d = lower.shape[0]
    distinct = codes[0] == 0
    crossover, selection, bounds, stop = codes[1], codes[2], codes[3], codes[4]
    archive_out = codes[5] == 1
    relative = codes[6] == 1
    inf_patience = codes[7]
    ncol = 2 * d + 4
    span = upper - lower
    for k in range(p):
        for j in range(d):
            pop[k, j] = lower[j] + rng.random() * span[j]
    if has_initial:
        for j in range(d):
            pop[0, j] = min(max(initial[j], lower[j]), upper[j])
    out = np.empty((p, N_OUT))
    a_t, b_t = inst[3], inst[4]
    m, n = b_t.shape[1], a_t.shape[0]
    ws = workspace(p, m, n, inst[8], inst[9])
    kbuf, u0 = np.empty((m, n)), np.empty(m)
    score_block(pop, inst, out, ws, kbuf, u0)
    cost = out[:, COST].copy()
    viol = out[:, VIOLATION].copy()
    evals = p
    gens = 0
    counter = 0
    reason = 0

    b = _best_index(cost, viol)
    arch_x = pop[b].copy()
    arch_c, arch_v = cost[b], viol[b]
    prev_c, prev_v = arch_c, arch_v
    v_ref = arch_v
    since = 0

    u = np.empty((p, ncol))
    trial = np.empty((p, d))
    tc = np.empty(p)
    tv = np.empty(p)
    for _gen in range(max_gen):
        for k in range(p):
            for c in range(ncol):
                u[k, c] = rng.random()
        for k in range(p):
            r1, r2, r3 = _draw_donors(u[k, 0], u[k, 1], u[k, 2], k, p, distinct)
            jr = min(int(u[k, 3 + d] * d), d - 1)
            whole = u[k, 3] < p_cr
            for j in range(d):
                v = pop[r1, j] + f_w * (pop[r2, j] - pop[r3, j])
                if crossover == 0:
                    take = whole
                else:
                    take = u[k, 3 + j] < p_cr or (crossover == 2 and j == jr)
                t = v if take else pop[k, j]
                if bounds != 3 and (t < lower[j] or t > upper[j]):
                    ub = u[k, 4 + d + j]
                    if bounds == 0:
                        t = min(max(t, lower[j]), upper[j])
                    elif bounds == 1:
                        bound = lower[j] if t < lower[j] else upper[j]
                        t = pop[k, j] + ub * (bound - pop[k, j])
                    else:
                        t = lower[j] + ub * (upper[j] - lower[j])
                trial[k, j] = t
        score_block(trial, inst, out, ws, kbuf, u0)
        for k in range(p):
            tc[k] = out[k, COST]
            tv[k] = out[k, VIOLATION]
        evals += p
        gens += 1

        # -- archive (best trial of this generation against the best ever) ---------------
        bt = _best_index(tc, tv)
        if _better(tc[bt], tv[bt], arch_c, arch_v):
            arch_x[:] = trial[bt]
            arch_c, arch_v = tc[bt], tv[bt]
        # -- selection (deferred: every trial was built from the old population) ----------
        for k in range(p):
            if selection == 0:
                repl = (tv[k] <= 0 and tc[k] < cost[k]) or viol[k] > 0
            else:
                repl = not _better(cost[k], viol[k], tc[k], tv[k])
            if repl:
                pop[k] = trial[k]
                cost[k], viol[k] = tc[k], tv[k]
        # -- stop rule ----------------------------------------------------------------
        if stop == 0:
            ref = np.min(cost)
            small = abs(np.min(tc) - ref) < _tol(tol, ref, relative)
        else:
            bp = _best_index(cost, viol)
            cc, cv = cost[bp], viol[bp]
            small = cv <= 0 and prev_v <= 0 and abs(cc - prev_c) < _tol(tol, cc, relative)
            prev_c, prev_v = cc, cv
        counter = counter + 1 if small else 0
        done = counter >= patience
        if done:
            reason = 1
        if inf_patience > 0:
            fell = arch_v < v_ref * (1.0 - tol) or arch_v <= 0
            if fell:
                v_ref = arch_v
                since = 0
            else:
                since += 1
            if arch_v > 0 and since >= inf_patience and not done:
                reason = 2
                done = True
        if done:
            break

    if archive_out:
        x_out[:] = arch_x
        summary[0], summary[1] = arch_c, arch_v
    else:
        bp = _best_index(cost, viol)
        x_out[:] = pop[bp]
        summary[0], summary[1] = cost[bp], viol[bp]
    summary[2] = gens
    summary[3] = evals
    summary[4] = reason


def warm_up(data: KernelData, settings: DESettings | None = None,
            options: DEOptions = PAPER) -> None:
    """Compile (or load from Numba's cache) the scorer and the loop for these argument types
    -- one candidate, and a run of no generations on instance 0 -- so that a timed solve
    measures the solve, not the compiler."""
    settings = DESettings() if settings is None else settings
    d = n_decision(data)
    inst = instance_args(data, 0)
    score_instance(np.ones((1, d)), inst, np.empty((1, N_OUT)))
    p = settings.population
    _run(np.random.default_rng(0), np.zeros(d), np.ones(d), np.zeros(d), False, p,
         float(settings.weight), float(settings.crossover), 0, int(settings.patience),
         float(settings.tol), option_codes(options), inst, np.empty((p, d)), np.empty(d),
         np.empty(5))


def de_minimize_p1(data: KernelData, lower, upper, settings: DESettings,
                   rngs: Sequence[np.random.Generator], *, options: DEOptions = PAPER,
                   initial: np.ndarray | None = None) -> CoreResult:
    """:func:`.de.de_minimize` for P1 with the compiled scorer, one compiled loop per
    instance: the same arguments (``data`` from :func:`pack` in place of ``evaluate``) and
    the same result."""
    lower, upper, initial = _check_inputs(lower, upper, settings, rngs, initial)
    n_i, d = lower.shape
    if (n_i, d) != (data.n_instances, n_decision(data)):
        raise DimensionError(f"lower, upper: expected shape ({data.n_instances}, "
                             f"{n_decision(data)}) (the packed problem) but found {lower.shape}")
    p = settings.population
    codes = option_codes(options)
    pop = np.empty((n_i, p, d))
    x = np.empty((n_i, d))
    summary = np.empty((n_i, 5))
    no_init = np.zeros(d)
    for i in range(n_i):
        init = no_init if initial is None else np.ascontiguousarray(initial[i])
        _run(rngs[i], np.ascontiguousarray(lower[i]), np.ascontiguousarray(upper[i]), init,
             initial is not None, p, float(settings.weight), float(settings.crossover),
             int(settings.max_generations), int(settings.patience), float(settings.tol), codes,
             instance_args(data, i), pop[i], x[i], summary[i])
    return CoreResult(x=x, cost=summary[:, 0].copy(), violation=summary[:, 1].copy(),
                      generations=summary[:, 2].astype(np.int64),
                      evaluations=summary[:, 3].astype(np.int64),
                      stop_reason=tuple(REASONS[int(c)] for c in summary[:, 4]),
                      population=pop)
