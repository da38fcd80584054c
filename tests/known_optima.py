"""A catalogue of P1 instances whose optimum J* is known, each with the reason and the precision.

Every certificate of the package (``bounds.global_opt.certify_p1``, ``bounds.lower_bound.
p1_lower_bound``, ``bounds.gain_branch.gain_relaxation_bound``) must bracket these values:
``lower <= J* <= upper``. A test of the form "lower <= the cost of some feasible design"
passes for any bound between J* and that cost; a test against J* does not.

Nothing here calls the package's bounds. The references use the scenario's numbers, the
model's public Theorem 1-3 functions (service rate, arrival limit, loss) for the least loss,
and their own arithmetic for the rest:

* :func:`least_loss`: the least packet loss over the splits of W_0, by a dense grid and a
  bounded Brent search along the budget line (the least loss lies on it, reduction step 3 of
  ``bounds/loss_reduction.py``). The point found is a feasible split, so its loss is >= the
  least loss; it is below it by at most the slope of the loss times Brent's tolerance
  (reported as ``eps_tol``).
* :func:`scalar_reference`: one state, one input, horizon 1 (closed forms, below).
* :class:`PolyModel`: the reduced P1 at a fixed loss as exact polynomials in the entries of K
  (J of degree 2N, Theorem 4's bound of degree 4), built by polynomial arithmetic on the
  prediction ``P1f``; :func:`poly_branch_and_bound` proves J* on it to a stated tolerance
  with second-order Taylor bounds (``benchmarks/reference_optima.py`` runs it offline and
  stores the results in ``tests/data/known_optima.json``).

**Why J* = V(eps*).** P1 sees (W_u, W_d) only through the loss, and the value V(eps) of the
gain problem at a fixed loss is non-decreasing in eps (``derivations/p1_loss_reduction.py``,
tested on dense grids of the full model in ``tests/test_bounds_global_opt.py``), so
J* = V(eps*) at the least reachable loss eps*. With ``eps* in [eps_ref - eps_tol, eps_ref]``,
``V(eps_ref - eps_tol) <= J* <= V(eps_ref)``: every entry carries that bracket.

**The formulas** (derived variant, MODEL.md section 2; ``keep = 1 - eps``, ``M = B~``,
``x`` the quantized estimate, ``P`` the Lyapunov weight, ``P_f`` the DARE solution):

* ``rate(K) = [|A~x|_P^2 + keep (2 (B~'PA~x)'Kx + (Kx)'B~'PB~(Kx) + F_e Tr(K'M'PMK))] /
  |x|_P^2`` (``rhoTheorem``);
* ``F_e = max(E_0, T^tau E_0 + eps (1 - eps) Tr(K'B~'B~K) X_M'X_M S)`` with ``T =
  Tr(A~'A~)``, ``tau = floor(D_c,max / T_d)``, ``S = sum_{j<tau} T^j``, ``E_0 =
  |X_U - X_L|^2 / (12 4^r)`` (``Longeq_1``, ``varianceE0``);
* ``J(K) = sum_{t<N} x_t'Qx_t + (Kx_t)'R(Kx_t) + x_N'P_f x_N``, ``x_{t+1} = (A~ + keep B~K)
  x_t`` (``ControlCost`` along ``P1f``; the derived variant drops the 1/2 of the terminal
  term).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.optimize
import scipy.signal

from csc_analysis.model.links import LN2, service_rate
from csc_analysis.model.queues import arrival_rate_limit, packet_loss
from csc_analysis.scenario import preset

DATA = Path(__file__).parent / "data" / "known_optima.json"

# the test plants (shared with tests/test_bounds_global_opt.py's SCALAR and TWO_STATE)
SCALAR = {"plant.a": [[0.5]], "plant.b": [[1.0]], "weights.q": [[1.0]], "weights.r": [[1.0]],
          "weights.p": [[1.0]], "control.horizon": 1, "control.initial_state": [-50.0],
          "sensing.box_lower": [-100.0], "sensing.box_upper": [100.0]}
#: a stable one-state plant: the unconstrained minimiser of J meets P1c at rho = 0.999
SCALAR_STABLE = {**SCALAR, "plant.a": [[-0.5]]}
TWO_STATE = {"plant.a": [[0.0, 1.0], [0.0, -0.5]], "plant.b": [[0.0], [1.0]],
             "weights.q": [[1.0, 0.0], [0.0, 1.0]], "weights.r": [[0.1]],
             "weights.p": [[1.0, 0.0], [0.0, 1.0]], "control.horizon": 3,
             "control.initial_state": [-20.0, 1.0], "sensing.box_lower": [-50.0, -50.0],
             "sensing.box_upper": [50.0, 50.0], "control.rho": 0.999}
#: the AGV plant of Table II at horizon 2 (three gain entries)
THREE_STATE = {"control.horizon": 2}


def full_operator_rate(a, b, k, eps) -> np.ndarray:
    """Exact mean-square rate r(T_K(eps)) from the full n^2 x n^2 operator
    ``eps A(x)A + (1-eps) A_c(x)A_c`` (``A_c = A + B K``), built here with Kronecker products
    (not the package's symmetric restriction); gains k (..., m, n), eps broadcasting."""
    ac = a + np.einsum("ij,...jk->...ik", b, np.asarray(k, float))
    n = a.shape[0]

    def kron(x):
        return np.einsum("...ij,...kl->...ikjl", x, x).reshape((*x.shape[:-2], n * n, n * n))

    e = np.asarray(eps, float)[..., None, None]
    return np.abs(np.linalg.eigvals(e * kron(a) + (1 - e) * kron(ac))).max(axis=-1)


def scenario(over: dict | None = None):
    """The Table II preset with ``over`` applied."""
    return preset("table2").with_overrides(over) if over else preset("table2")


# ------------------------------------------------------------------ the least loss


@dataclass(frozen=True)
class LeastLoss:
    """``eps* in [eps_ref - eps_tol, eps_ref]``; ``w_u`` [Hz] the split of ``eps_ref``."""

    eps_ref: float
    eps_tol: float
    w_u: float


def least_loss(sc, grid: int = 20001, xatol_rel: float = 1e-13,
               w0: float | None = None) -> LeastLoss:
    """The least loss over the splits W_u + W_d = W_0 that meet P1b and Theorem 1's domain
    (module docstring), from the public Theorem 1-3 functions; ``w0`` [Hz] replaces the
    scenario's W_0."""
    up, dn = sc.uplink.params, sc.downlink.params
    w0 = sc.network.total_bandwidth_hz if w0 is None else float(w0)
    lo_u, lo_d = LN2 / up.theta, LN2 / dn.theta  # Theorem 1's domain: theta W / ln 2 > 1
    lam = sc.sensing.bits / sc.plant.sample_time_s  # arrivUplink (r bits per sample)
    if sc.sensing.bits_per != "sample":
        lam *= sc.n_states

    def loss(wu):
        wu = np.atleast_1d(np.asarray(wu, float))
        wd = w0 - wu
        ok = (wu > lo_u) & (wd > lo_d)
        wu_s, wd_s = np.where(ok, wu, 2 * lo_u), np.where(ok, wd, 2 * lo_d)
        mu_u, mu_d = service_rate(wu_s, up), service_rate(wd_s, dn)
        ok &= (mu_u > 0) & (mu_d > 0)
        ok &= arrival_rate_limit(wu_s, wd_s, up, dn, sc.network.c_d) >= lam
        e = packet_loss(np.where(ok, mu_u, 1.0), np.where(ok, mu_d, 2.0), sc.network.d_max_s)
        return np.where(ok, e, np.inf)

    if w0 <= lo_u + lo_d:
        return LeastLoss(np.inf, 0.0, np.nan)
    g = np.linspace(lo_u, w0 - lo_d, grid)
    e = loss(g)
    i = int(np.argmin(e))
    if not np.isfinite(e[i]):
        return LeastLoss(np.inf, 0.0, np.nan)
    a, b = g[max(i - 1, 0)], g[min(i + 1, g.size - 1)]
    xatol = xatol_rel * w0
    with np.errstate(invalid="ignore"):
        r = scipy.optimize.minimize_scalar(lambda x: float(loss(x)[0]), bounds=(a, b),
                                           method="bounded", options={"xatol": xatol})
    w_best, e_best = (float(r.x), float(r.fun)) if r.fun < e[i] else (float(g[i]), float(e[i]))
    # scipy's bounded Brent stops with the minimiser within 2 (xatol/3 + sqrt(eps_mach)|x|)
    # of the point it returns, so the loss is within |slope| times that of its least value;
    # the slope is bounded (a factor 10 of margin) by finite differences over a wider cell
    delta = 2.0 * (xatol / 3.0 + 1.5e-8 * abs(w_best))
    h = max(1e3 * delta, 1e-6 * w0)
    near = loss(np.array([w_best - h, w_best + h]))
    fin = near[np.isfinite(near)]
    slope = float(np.max(np.abs(fin - e_best))) / h if fin.size else 1.0
    return LeastLoss(e_best, 10.0 * max(slope, 1e-30) * delta + 1e-15 * e_best, w_best)


# ------------------------------------------------------------------ shared constants


@dataclass(frozen=True)
class Consts:
    """The numbers of the formulas in the module docstring, from the scenario alone."""

    a: np.ndarray   # A~ (n, n)
    b: np.ndarray   # B~ (n, m)
    q: np.ndarray
    r: np.ndarray
    p: np.ndarray   # Lyapunov weight of Theorem 4
    pf: np.ndarray  # terminal weight (DARE)
    x: np.ndarray   # quantized estimate
    e0: float
    alpha: float    # T^tau E_0
    s_geo: float    # S
    xm2: float      # X_M'X_M
    horizon: int
    rho: float
    gain_bound: float


def _dare(a, b, q, r):
    """The stabilising DARE solution by iteration of the Riccati map from Q (own code)."""
    p = q.copy()
    for _ in range(100000):
        s = r + b.T @ p @ b
        p_new = q + a.T @ p @ a - a.T @ p @ b @ np.linalg.solve(s, b.T @ p @ a)
        if np.max(np.abs(p_new - p)) <= 1e-15 * np.max(np.abs(p_new)):
            return 0.5 * (p_new + p_new.T)
        p = p_new
    raise RuntimeError("DARE iteration did not converge")


def consts(sc) -> Consts:
    """Every constant of the formulas, computed from the scenario's fields."""
    t = sc.plant.sample_time_s
    n = sc.n_states
    a = np.eye(n) + t * np.asarray(sc.plant.a, float)        # EulerMethod
    b = t * np.asarray(sc.plant.b, float)
    q, r = np.asarray(sc.weights.q, float), np.atleast_2d(np.asarray(sc.weights.r, float))
    lo, hi = np.asarray(sc.sensing.box_lower, float), np.asarray(sc.sensing.box_upper, float)
    bits = sc.sensing.bits
    cells = 2**bits
    x0 = np.asarray(sc.control.initial_state, float)
    idx = np.clip(np.floor((x0 - lo) / (hi - lo) * cells), 0, cells - 1)
    x = lo + (idx + 0.5) * (hi - lo) / cells                 # midpoint reconstruction
    e0 = float(np.sum((hi - lo) ** 2) / (12.0 * 4.0**bits))
    trace_a = float(np.sum(a * a))
    q_ratio = sc.network.d_max_s / t
    tau = math.floor(q_ratio + 1e-9)                         # 0.3/0.1 = 2.999... counts as 3
    s_geo = float(sum(trace_a**j for j in range(tau)))
    xm = np.maximum(np.abs(lo), np.abs(hi))
    return Consts(a, b, q, r, np.asarray(sc.weights.p, float), _dare(a, b, q, r), x, e0,
                  trace_a**tau * e0, s_geo, float(xm @ xm), sc.control.horizon,
                  sc.control.rho, sc.de.gain_bound)


# ------------------------------------------------------------------ one state, horizon 1


@dataclass(frozen=True)
class ScalarOptimum:
    """The closed-form answer for n = m = N = 1 at loss ``eps``."""

    eps: float
    j_star: float          # inf when infeasible
    gain: float            # the minimiser (nan when infeasible)
    interval: tuple[float, float]  # {K : rate(K) <= rho} within the gain box
    j_free: float          # min of J without P1c (its vertex)
    p1c_active: bool
    floor: float           # the gain-independent floor of the rate (F_e at its least value)
    threshold: float       # min over the box of the rate: P1 is feasible iff rho >= it


def scalar_optimum(sc, eps: float, rho: float | None = None) -> ScalarOptimum:
    """J* of the one-state, horizon-1 P1 at loss ``eps`` in closed form.

    rate(K) = a^2 + keep (2abK + b^2K^2 + F_e(K) m^2 K^2 / x^2) is convex in K (each term is:
    F_e K^2 = max(E_0 K^2, alpha K^2 + beta K^4)), so {rate <= rho} is an interval, found
    from the roots of the two polynomial branches; J(K) = x^2 (q + r K^2 + p_f (a + keep b
    K)^2) is a convex quadratic with vertex K_v = -p_f a keep b / (r + p_f keep^2 b^2), so
    J* = J(clip(K_v, interval)). The floor replaces F_e by its least value max(E_0, alpha):
    a^2 - keep (ab)^2 / (b^2 + f_0 m^2 / x^2). The threshold is the minimum of the convex
    rate over the box (bounded Brent to 1e-13 in K).
    """
    c = consts(sc)
    rho = c.rho if rho is None else float(rho)
    a, b, x = float(c.a[0, 0]), float(c.b[0, 0]), float(c.x[0])
    m = b  # M = B~ (derived)
    keep = 1.0 - eps
    q, r, pf = float(c.q[0, 0]), float(c.r[0, 0]), float(c.pf[0, 0])
    beta = eps * (1.0 - eps) * b * b * c.xm2 * c.s_geo       # F_e = alpha + beta K^2
    w = m * m / (x * x)
    g = c.gain_bound

    # the two branches of F_e, as polynomials in K (highest power first)
    br_e0 = np.array([0.0, 0.0, keep * (b * b + c.e0 * w), 2 * keep * a * b, a * a])
    br_al = np.array([keep * beta * w, 0.0, keep * (b * b + c.alpha * w), 2 * keep * a * b,
                      a * a])

    def rate(k):
        return max(np.polyval(br_e0, k), np.polyval(br_al, k))

    def interval(poly):
        p = poly - np.array([0, 0, 0, 0, rho])
        p = np.trim_zeros(p, "f")
        roots = np.roots(p)
        real = np.sort(roots[np.abs(roots.imag) <= 1e-9 * (1 + np.abs(roots.real))].real)
        if real.size < 2:
            return None
        lo, hi = float(real[0]), float(real[-1])
        for _ in range(3):  # polish each root by Newton on the polynomial
            d = np.polyder(p)
            lo -= np.polyval(p, lo) / np.polyval(d, lo)
            hi -= np.polyval(p, hi) / np.polyval(d, hi)
        return lo, hi

    f0 = max(c.e0, c.alpha)
    floor = a * a - keep * (a * b) ** 2 / (b * b + f0 * w)
    res = scipy.optimize.minimize_scalar(rate, bounds=(-g, g), method="bounded",
                                         options={"xatol": 1e-13})
    threshold = min(float(res.fun), rate(-g), rate(g))

    def j_of(k):
        return x * x * (q + r * k * k + pf * (a + keep * b * k) ** 2)

    k_v = -pf * a * keep * b / (r + pf * keep * keep * b * b)
    iv = [interval(br_e0), interval(br_al)]
    nan = float("nan")
    if any(v is None for v in iv):
        return ScalarOptimum(eps, np.inf, nan, (nan, nan), j_of(k_v), True, floor, threshold)
    lo = max(iv[0][0], iv[1][0], -g)
    hi = min(iv[0][1], iv[1][1], g)
    if lo > hi:
        return ScalarOptimum(eps, np.inf, nan, (lo, hi), j_of(k_v), True, floor, threshold)
    k = min(max(k_v, lo), hi)
    return ScalarOptimum(eps, j_of(k), k, (lo, hi), j_of(k_v), bool(k != k_v), floor,
                         threshold)


# ------------------------------------------------------------------ the stability variants


@dataclass(frozen=True)
class ScalarStabilityOptimum:
    """The closed-form answer of the design problem with the exact mean-square condition
    (stability ``mean_square`` or ``both``) for n = m = N = 1 at loss ``eps``.

    ``interval`` is {K in the gain box : the condition holds} (empty: ``lo > hi`` or nan),
    ``binds`` which condition clips the vertex of J (``"mean_square"``, ``"theorem4"`` or
    ``"none"``), ``floor`` the gain-independent bound of the package's analytic test
    (``eps a~^2``; for ``both`` also Theorem 4's floor), ``threshold`` the least rho at
    which some gain of the box meets the condition (feasible iff rho >= it, up to the
    strictness of the Lyapunov certificate at the threshold itself).
    """

    eps: float
    stability: str
    rho: float
    j_star: float
    gain: float
    interval: tuple[float, float]
    binds: str
    floor: float
    threshold: float


def scalar_stability_optimum(sc, eps: float, stability: str,
                             rho: float | None = None) -> ScalarStabilityOptimum:
    """J* of the one-state, horizon-1 design problem with the exact mean-square rate.

    The second-moment map of the scalar lossy loop is multiplication by r(K) = eps a~^2 +
    keep (a~ + b~K)^2 (MODEL.md section 5, ``T_K(eps)`` for n = 1), so r(K) <= rho is the
    interval |a~ + b~K| <= sqrt((rho - eps a~^2) / keep) (empty for rho < eps a~^2), cut by
    the gain box; ``both`` intersects it with Theorem 4's interval (:func:`scalar_optimum`).
    J is the convex quadratic of :func:`scalar_optimum`, so J* = J(clip(K_v, interval)).
    The box threshold of ``mean_square`` is eps a~^2 + keep (max(0, |a~| - |b~| g))^2 in
    closed form; that of ``both``, min over the box of max(Theorem 4's rate, r), by bounded
    Brent to 1e-13 in K on the two convex functions.
    """
    if stability not in ("mean_square", "both"):
        raise ValueError(f"stability must be 'mean_square' or 'both', got {stability!r}")
    c = consts(sc)
    rho = c.rho if rho is None else float(rho)
    a, b, x = float(c.a[0, 0]), float(c.b[0, 0]), float(c.x[0])
    keep = 1.0 - eps
    q, r, pf, g = float(c.q[0, 0]), float(c.r[0, 0]), float(c.pf[0, 0]), c.gain_bound
    nan = float("nan")

    def j_of(k):
        return x * x * (q + r * k * k + pf * (a + keep * b * k) ** 2)

    def ms_rate(k):
        return eps * a * a + keep * (a + b * k) ** 2

    k_v = -pf * a * keep * b / (r + pf * keep * keep * b * b)
    floor = eps * a * a
    threshold = floor + keep * max(0.0, abs(a) - abs(b) * g) ** 2
    room = (rho - floor) / keep if keep > 0 else (np.inf if rho >= floor else -1.0)
    if room < 0:
        lo, hi = nan, nan
    else:
        ends = sorted(((-a - math.sqrt(room)) / b, (-a + math.sqrt(room)) / b))
        lo, hi = max(ends[0], -g), min(ends[1], g)
    t4 = None
    if stability == "both":
        t4 = scalar_optimum(sc, eps, rho)
        floor = max(floor, t4.floor)
        # Theorem 4's rate as scalar_optimum writes it (its two branches of F_e)
        beta = eps * (1.0 - eps) * b * b * c.xm2 * c.s_geo
        w = b * b / (x * x)

        def t4_rate(k):
            return max(a * a + keep * (2 * a * b * k + (b * b + c.e0 * w) * k * k),
                       a * a + keep * (2 * a * b * k + (b * b + c.alpha * w) * k * k
                                       + beta * w * k**4))

        def both_rate(k):
            return max(t4_rate(k), ms_rate(k))

        res = scipy.optimize.minimize_scalar(both_rate, bounds=(-g, g), method="bounded",
                                             options={"xatol": 1e-13})
        threshold = min(float(res.fun), both_rate(-g), both_rate(g))
        if np.isfinite(t4.j_star) and not (lo > hi):
            lo, hi = max(lo, t4.interval[0]), min(hi, t4.interval[1])
        else:
            lo, hi = nan, nan
    if not (lo <= hi):
        return ScalarStabilityOptimum(eps, stability, rho, np.inf, nan, (lo, hi), "none",
                                      floor, threshold)
    k = min(max(k_v, lo), hi)
    binds = "none"
    if k != k_v:
        binds = "mean_square" if ms_rate(k) >= rho * (1 - 1e-12) else "theorem4"
    return ScalarStabilityOptimum(eps, stability, rho, j_of(k), k, (lo, hi), binds, floor,
                                  threshold)


# ------------------------------------------------------------------ polynomial model


class Poly:
    """A polynomial in d variables as a dense coefficient array, ``c[i, j, ...]`` the
    coefficient of ``k_0^i k_1^j ...``."""

    def __init__(self, coef: np.ndarray):
        self.c = np.asarray(coef, float)

    @classmethod
    def const(cls, v: float, d: int) -> Poly:
        return cls(np.full((1,) * d, float(v)))

    @classmethod
    def var(cls, j: int, d: int) -> Poly:
        shape = [1] * d
        shape[j] = 2
        c = np.zeros(shape)
        c[tuple(1 if i == j else 0 for i in range(d))] = 1.0
        return cls(c)

    def _pad(self, shape):
        out = np.zeros(shape)
        out[tuple(slice(0, s) for s in self.c.shape)] = self.c
        return out

    def __add__(self, other):
        if not isinstance(other, Poly):
            other = Poly.const(other, self.c.ndim)
        shape = tuple(max(a, b) for a, b in zip(self.c.shape, other.c.shape, strict=True))
        return Poly(self._pad(shape) + other._pad(shape))

    __radd__ = __add__

    def __mul__(self, other):
        if not isinstance(other, Poly):
            return Poly(self.c * float(other))
        return Poly(scipy.signal.convolve(self.c, other.c, method="direct"))

    __rmul__ = __mul__

    def deriv(self, j: int) -> Poly:
        if self.c.shape[j] == 1:
            return Poly(np.zeros(self.c.shape))
        n = np.arange(1, self.c.shape[j])
        shape = [1] * self.c.ndim
        shape[j] = n.size
        sl = [slice(None)] * self.c.ndim
        sl[j] = slice(1, None)
        return Poly(self.c[tuple(sl)] * n.reshape(shape))

    def abs(self) -> Poly:
        return Poly(np.abs(self.c))

    def __call__(self, pts: np.ndarray) -> np.ndarray:
        """Values at points (P, d), by Horner in each variable (last first)."""
        pts = np.asarray(pts, float)
        c = np.broadcast_to(self.c, (pts.shape[0], *self.c.shape))
        for j in range(self.c.ndim - 1, -1, -1):
            v = pts[:, j].reshape((-1,) + (1,) * j)
            acc = c[(slice(None),) + (slice(None),) * j + (-1,)]
            for i in range(c.shape[j + 1] - 2, -1, -1):
                acc = acc * v + c[(slice(None),) + (slice(None),) * j + (i,)]
            c = acc
        return np.asarray(c, float).reshape(-1)


@dataclass
class PolyModel:
    """J(K) and Theorem 4's two rate branches at loss ``eps`` as polynomials in K (d = m n
    variables, row-major), from :func:`consts` (module docstring)."""

    j: Poly
    rate_e0: Poly        # F_e = E_0
    rate_al: Poly        # F_e = alpha + beta Tr(K'B~'B~K)
    rho: float
    gain_bound: float
    d: int
    radius: float = np.inf   # every K meeting P1c has |K|_F <= radius

    @classmethod
    def build(cls, sc, eps: float) -> PolyModel:
        c = consts(sc)
        n, m = c.a.shape[0], c.b.shape[1]
        d = n * m
        keep = 1.0 - eps
        kv = [[Poly.var(i * n + j, d) for j in range(n)] for i in range(m)]
        zero = Poly.const(0.0, d)

        def quad(mat, vec):
            out = zero
            for i in range(len(vec)):
                for j in range(len(vec)):
                    if mat[i, j] != 0.0:
                        out = out + float(mat[i, j]) * (vec[i] * vec[j])
            return out

        x = [Poly.const(v, d) for v in c.x]
        j_poly = zero
        u0 = None
        for t in range(c.horizon):
            u = [sum((kv[i][j] * x[j] for j in range(n)), zero) for i in range(m)]
            if t == 0:
                u0 = u
            j_poly = j_poly + quad(c.q, x) + quad(c.r, u)
            x = [sum((float(c.a[i, j]) * x[j] for j in range(n) if c.a[i, j] != 0.0), zero)
                 + sum((keep * float(c.b[i, l]) * u[l] for l in range(m) if c.b[i, l] != 0.0),
                       zero) for i in range(n)]
        j_poly = j_poly + quad(c.pf, x)
        xp = float(c.x @ c.p @ c.x)
        ax = c.a @ c.x
        gvec = c.b.T @ c.p @ ax
        gram = c.b.T @ c.p @ c.b
        gram_m = c.b.T @ c.p @ c.b  # M = B~ (derived)
        gram_b = c.b.T @ c.b

        def trace(mat):  # Tr(K' mat K) = sum_ij mat_ij sum_l K_il K_jl
            out = zero
            for i in range(m):
                for j in range(m):
                    if mat[i, j] != 0.0:
                        for col in range(n):
                            out = out + float(mat[i, j]) * (kv[i][col] * kv[j][col])
            return out

        cross = sum((2.0 * float(gvec[i]) * u0[i] for i in range(m)), zero) + quad(gram, u0)
        t_m = trace(gram_m)
        beta = eps * (1.0 - eps) * c.xm2 * c.s_geo
        va = float(ax @ c.p @ ax)
        r_e0 = (Poly.const(va, d) + keep * (cross + c.e0 * t_m)) * (1.0 / xp)
        r_al = (Poly.const(va, d) + keep * (cross + c.alpha * t_m
                                            + beta * (trace(gram_b) * t_m))) * (1.0 / xp)
        # the ball P1c implies: with s = |K|_F^2, t_m >= lmin(M'PM) s, Tr(K'B~'B~K) >=
        # lmin(B~'B~) s and 2g'u + u'Gu >= -g'G^+g (G psd, g in its range), rate_al <= rho
        # needs keep (alpha l_m s + beta l_b l_m s^2) <= rho |x|_P^2 - va + keep g'G^+g
        l_m = float(np.linalg.eigvalsh(gram_m)[0])
        l_b = float(np.linalg.eigvalsh(gram_b)[0])
        rhs = c.rho * xp - va + keep * float(gvec @ np.linalg.pinv(gram) @ gvec)
        a2, a1 = keep * beta * l_b * l_m, keep * c.alpha * l_m
        if rhs < 0:
            radius = 0.0
        elif a2 > 0:
            radius = math.sqrt((-a1 + math.sqrt(a1 * a1 + 4 * a2 * rhs)) / (2 * a2))
        elif a1 > 0:
            radius = math.sqrt(rhs / a1)
        else:
            radius = np.inf
        return cls(j_poly, r_e0, r_al, c.rho, c.gain_bound, d, radius * (1 + 1e-9) + 1e-300)

    def rate(self, pts):
        return np.maximum(self.rate_e0(pts), self.rate_al(pts))


class _Taylor:
    """Value, gradient and a bound of |Hessian| for a polynomial on boxes (centre, half
    width): |d^2 p / dk_i dk_j (xi)| <= |p_ij|(|c| + h) with |p_ij| the polynomial of
    absolute coefficients (triangle inequality), so on the box (Taylor with the Lagrange
    remainder) p(c + delta) >= p(c) - sum_i |p_i(c)| h_i - 1/2 sum_ij |p_ij|(|c| + h) h_i
    h_j, less a rounding allowance."""

    def __init__(self, p: Poly):
        d = p.c.ndim
        self.p = p
        self.grad = [p.deriv(i) for i in range(d)]
        self.hess_abs = {(i, j): p.deriv(i).deriv(j).abs() for i in range(d)
                         for j in range(i, d)}
        self.p_abs = p.abs()

    def bounds(self, c, h):
        v = self.p(c)
        g = np.stack([gi(c) for gi in self.grad], axis=1)
        top = np.abs(c) + h
        rem = np.zeros(c.shape[0])
        for (i, j), hp in self.hess_abs.items():
            f = 0.5 if i == j else 1.0
            rem += f * hp(top) * h[:, i] * h[:, j]
        lin = np.sum(np.abs(g) * h, axis=1)
        # rounding of the coefficients and of Horner's scheme: a few ulps (1e-13 >> 20 x
        # 2.2e-16 for degree 20) of the sum of the absolute terms
        rem += 1e-13 * self.p_abs(top)
        return v, g, v - lin - rem, v + lin + rem


@dataclass(frozen=True)
class PolyOptimum:
    """Result of :func:`poly_branch_and_bound`: ``lower <= V(eps) <= upper``."""

    lower: float
    upper: float
    gain: np.ndarray
    boxes: int
    multiplier: float
    theorem4_binds: bool


def _local(model: PolyModel, k0: np.ndarray, g: float):
    """A local minimiser of J subject to rate <= rho and the box (SLSQP on the
    polynomials), pulled back inside P1c by bisection towards the feasible ``k0``; returns
    (gain, J, multiplier estimate)."""
    jt = _Taylor(model.j)
    rt = [_Taylor(model.rate_e0), _Taylor(model.rate_al)]

    scale = 1.0 / max(float(model.j(k0[None])[0]), 1e-300)  # SLSQP wants O(1) values

    def fun(k):
        return float(model.j(k[None])[0]) * scale

    def jac(k):
        return np.array([float(gi(k[None])[0]) for gi in jt.grad]) * scale

    cons = [{"type": "ineq", "fun": (lambda k, t=t: model.rho - float(t.p(k[None])[0])),
             "jac": (lambda k, t=t: -np.array([float(gi(k[None])[0]) for gi in t.grad]))}
            for t in rt]
    res = scipy.optimize.minimize(fun, k0, jac=jac, constraints=cons, method="SLSQP",
                                  bounds=[(-g, g)] * model.d,
                                  options={"ftol": 1e-16, "maxiter": 500})
    k = np.clip(res.x, -g, g)
    if model.rate(k[None])[0] > model.rho:
        lo, hi = 0.0, 1.0  # lo: fraction towards k that is feasible
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if model.rate((k0 + mid * (k - k0))[None])[0] <= model.rho:
                lo = mid
            else:
                hi = mid
        k = k0 + lo * (k - k0)
    # multiplier from stationarity: grad J + mu grad rate = 0 (least squares, mu >= 0)
    active = rt[int(np.argmax([float(t.p(k[None])[0]) for t in rt]))]
    gr = np.array([float(gi(k[None])[0]) for gi in active.grad])
    mu = max(0.0, -float(jac(k) @ gr) / max(float(gr @ gr), 1e-300)) / scale
    binds = model.rate(k[None])[0] >= model.rho - 1e-7
    return k, fun(k) / scale, (mu if binds else 0.0), bool(binds)


def poly_branch_and_bound(model: PolyModel, *, rtol: float = 1e-9, start: int = 8,
                          max_boxes: int = 20_000_000, batch: int = 200_000,
                          k_start: np.ndarray | None = None) -> PolyOptimum:
    """Prove min {J(K) : rate(K) <= rho, |K_ij| <= g} to the relative gap ``rtol``.

    Boxes of the gain box are discarded when a Taylor lower bound of a rate branch exceeds
    rho (no feasible point in the box) or when the lower bound of J, or of the Lagrangian
    J + mu (rate_al - rho) with the multiplier mu >= 0 of the local solution (on feasible
    points the Lagrangian is <= J, so its lower bound is one of J), is above the incumbent.
    The incumbent is the local solution, verified feasible by direct evaluation, and
    feasible box centres. The returned lower bound is the least bound of the boxes left
    (each bound already covers the rounding of the polynomial arithmetic, :class:`_Taylor`).
    """
    g = min(model.gain_bound, model.radius)  # the search box: the gain box within the ball
    d = model.d
    jt = _Taylor(model.j)
    rts = [_Taylor(model.rate_e0), _Taylor(model.rate_al)]
    k_anchor = np.zeros(d) if k_start is None else np.asarray(k_start, float)
    if model.rate(k_anchor[None])[0] > model.rho:  # search a feasible anchor on a grid
        axes = np.meshgrid(*[np.linspace(-g, g, 41)] * d, indexing="ij")
        pts = np.stack([a.ravel() for a in axes], axis=1)
        ok = model.rate(pts) <= model.rho
        if not ok.any():
            k_anchor = None
        else:
            jv = np.where(ok, model.j(pts), np.inf)
            k_anchor = pts[int(np.argmin(jv))]
    if k_anchor is None:
        best_k, best, mu, binds = np.full(d, np.nan), np.inf, 0.0, True
    else:
        best_k, best, mu, binds = _local(model, k_anchor, g)
    lag = _Taylor(model.j + mu * (model.rate_al + (-model.rho))) if mu > 0 else None
    axes = np.meshgrid(*[np.linspace(-g, g, 2 * start + 1)[1::2]] * d, indexing="ij")
    centres = np.stack([a.ravel() for a in axes], axis=1)
    halves = np.full_like(centres, g / start)
    boxes = 0
    lower_left = np.inf
    pending = [(centres, halves)]
    while pending:
        c, h = pending.pop()
        if c.shape[0] > batch:
            pending.extend((c[i:i + batch], h[i:i + batch]) for i in range(0, c.shape[0],
                                                                               batch))
            continue
        boxes += c.shape[0]
        if boxes > max_boxes:
            raise RuntimeError(f"more than {max_boxes} boxes")
        jv, _, j_lo, _ = jt.bounds(c, h)
        j_lo = np.maximum(j_lo, 0.0)
        feas_possible = np.ones(c.shape[0], bool)
        rate_c = np.full(c.shape[0], -np.inf)
        for t in rts:
            rv, _, r_lo, _ = t.bounds(c, h)
            feas_possible &= r_lo <= model.rho
            rate_c = np.maximum(rate_c, rv)
        if lag is not None:
            _, _, l_lo, _ = lag.bounds(c, h)
            j_lo = np.maximum(j_lo, l_lo)
        ok_c = rate_c <= model.rho
        if ok_c.any():
            i = int(np.argmin(np.where(ok_c, jv, np.inf)))
            if ok_c[i] and jv[i] < best:
                best, best_k = float(jv[i]), c[i].copy()
        alive = feas_possible & (j_lo < best)
        # a box whose bound is within the tolerance of the incumbent is closed: its bound
        # is kept as a candidate for the final lower bound
        close = alive & (j_lo >= best * (1 - rtol))
        if close.any():
            lower_left = min(lower_left, float(np.min(j_lo[close])))
        split = alive & ~close
        if split.any():
            cs, hs = c[split], h[split]
            j = np.argmax(hs * (np.abs(cs) + hs), axis=1)  # widest scaled side
            off = np.zeros_like(hs)
            off[np.arange(hs.shape[0]), j] = hs[np.arange(hs.shape[0]), j] / 2
            h2 = hs.copy()
            h2[np.arange(hs.shape[0]), j] /= 2
            pending.append((np.concatenate([cs - off, cs + off]), np.concatenate([h2, h2])))
    lower = min(lower_left, best)
    return PolyOptimum(float(lower), float(best), best_k, boxes, mu, binds)


# ------------------------------------------------------------------ the stored catalogue


def stored() -> dict:
    """The stored references (``benchmarks/reference_optima.py`` writes them)."""
    return json.loads(DATA.read_text())


# ------------------------------------------------------------------ fleets


def loss_aware_cost(sc, eps: float, tol: float = 1e-14) -> float:
    """``x0' P*(eps) x0`` of the optimal static gain under i.i.d. actuator loss eps, P* the
    fixed point of the modified Riccati map (Schenato et al. 2007) g(P) = Q + A'PA - (1-eps)
    A'PB (R + B'PB)^-1 B'PA (own code): value iteration from P = Q, then policy iteration
    (Hewer) from its gain, each step an exact linear solve of P_K = Q + (1-eps)K'RK + eps
    A'P_K A + (1-eps)(A+BK)'P_K(A+BK); the result is accepted when |g(P) - P| <= tol |P|.
    +inf when no fixed point is reached (above the critical loss)."""
    t = sc.plant.sample_time_s
    n = sc.n_states
    a = np.eye(n) + t * np.asarray(sc.plant.a, float)
    b = t * np.asarray(sc.plant.b, float)
    q, r = np.asarray(sc.weights.q, float), np.atleast_2d(np.asarray(sc.weights.r, float))
    x0 = np.asarray(sc.control.initial_state, float)
    if not np.isfinite(eps):
        return np.inf

    def g(p):
        s = r + b.T @ p @ b
        return q + a.T @ p @ a - (1 - eps) * a.T @ p @ b @ np.linalg.solve(s, b.T @ p @ a)

    def gain(p):
        return -np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)

    p = q.copy()
    for _ in range(300):
        p = g(p)
        if not np.all(np.isfinite(p)) or np.max(np.abs(p)) > 1e200:
            return np.inf
    eye = np.eye(n * n)
    for _ in range(100):
        k = gain(p)
        ac = a + b @ k
        lhs = eye - eps * np.kron(a.T, a.T) - (1 - eps) * np.kron(ac.T, ac.T)
        rhs = (q + (1 - eps) * k.T @ r @ k).reshape(-1)
        try:
            p_new = np.linalg.solve(lhs, rhs).reshape(n, n)
        except np.linalg.LinAlgError:
            return np.inf
        p_new = 0.5 * (p_new + p_new.T)
        if np.min(np.linalg.eigvalsh(p_new)) < 0:  # the gain does not stabilise
            return np.inf
        done = np.max(np.abs(p_new - p)) <= 1e-15 * np.max(np.abs(p_new))
        p = p_new
        if done:
            break
    if np.max(np.abs(g(p) - p)) > tol * np.max(np.abs(p)):
        return np.inf
    return float(x0 @ p @ x0)


def loop_value(sc, w: float, grid: int = 2001) -> float:
    """V(W) = c(eps*(W)) of one loop of a fleet (loss-aware cost at the least loss)."""
    ll = least_loss(sc, grid=grid, w0=w)
    return loss_aware_cost(sc, ll.eps_ref) if np.isfinite(ll.eps_ref) else np.inf


FLEET_DATA = Path(__file__).parent / "data" / "fleet_optima.json"


def stored_fleets() -> dict:
    """The stored fleet references (``benchmarks/reference_optima.py --fleets``)."""
    return json.loads(FLEET_DATA.read_text())


def enumerate_grid(curves, w0: float) -> float:
    """Least sum of the upper curves over every choice of one grid point per loop whose
    bandwidths fit in ``w0`` (exhaustive; the discretised problem's exact optimum)."""
    import itertools

    n, g = curves.w.shape
    best = np.inf
    for ks in itertools.product(range(g), repeat=n):
        idx = (np.arange(n), np.array(ks))
        if curves.w[idx].sum() <= w0:
            best = min(best, float(curves.hi[idx].sum()))
    return best


def fleet_optimum(scs, w0: float, start=None, grid: int = 24):
    """min sum_i V_i(W_i) over sum W_i = W_0 for 2 or 3 loops: a grid over the simplex,
    then a local search (bounded Brent for two loops, Nelder-Mead on (W_1, W_2) for three)
    from the best grid point and from ``start``. Returns (value, allocation); the value is
    that of a feasible allocation (each V_i at a feasible split), so it is >= the optimum."""
    n = len(scs)

    def total(ws):
        if np.any(ws <= 0):
            return np.inf
        return float(sum(loop_value(s, w) for s, w in zip(scs, ws, strict=True)))

    frac = np.linspace(0, 1, grid + 1)[1:-1]
    if n == 2:
        cands = [np.array([f * w0, (1 - f) * w0]) for f in frac]
    else:
        cands = [np.array([a * w0, b * w0, (1 - a - b) * w0]) for a in frac for b in frac
                 if a + b < 1 - 1e-12]
    if start is not None:
        cands.append(np.asarray(start, float))
    vals = [total(c) for c in cands]
    best = cands[int(np.argmin(vals))]
    starts = [best] + ([np.asarray(start, float)] if start is not None else [])
    out = (float(np.min(vals)), best)
    for s0 in starts:
        if n == 2:
            h = 0.05 * s0[0]
            r = scipy.optimize.minimize_scalar(
                lambda a: total(np.array([a, w0 - a])), bounds=(s0[0] - h, s0[0] + h),
                method="bounded", options={"xatol": 1e-10 * w0})
            x = np.array([r.x, w0 - r.x])
        else:
            r = scipy.optimize.minimize(
                lambda z: total(np.array([z[0], z[1], w0 - z[0] - z[1]])), s0[:2],
                method="Nelder-Mead", options={"xatol": 1e-9 * w0, "fatol": 1e-12,
                                               "maxiter": 4000,
                                               "initial_simplex": None})
            x = np.array([r.x[0], r.x[1], w0 - r.x[0] - r.x[1]])
        v = total(x)
        if v < out[0]:
            out = (v, x)
    return out


def p1b_need(sc, with_loss: bool = False):
    """The least W_u + W_d at which some split meets P1b and Theorem 1's domain: the uplink
    needs C_u >= lambda_u and the downlink branch of Theorem 3 is easiest to meet at the
    least C_u (it does not depend on C_u for theta_d <= theta_u and falls with it
    otherwise), so the need is W_u* + W_d* with C_u(W_u*) = lambda_u and lambda_max(W_u*,
    W_d*) = lambda_u, each found by Brent's root finder on the public Theorem 1 and 3
    functions. ``with_loss``: also the loss of that (only) split."""
    from csc_analysis.model.links import effective_capacity

    up, dn = sc.uplink.params, sc.downlink.params
    lam = sc.sensing.bits / sc.plant.sample_time_s
    if sc.sensing.bits_per != "sample":
        lam *= sc.n_states
    lo_u, lo_d = LN2 / up.theta * (1 + 1e-9), LN2 / dn.theta * (1 + 1e-9)
    big = 1e10
    wu = scipy.optimize.brentq(lambda w: float(effective_capacity(w, up)) - lam, lo_u, big,
                               xtol=1e-9, rtol=1e-14, maxiter=500)
    wu *= 1 + 1e-12  # C_u(wu) >= lambda_u despite the root's rounding
    wd = scipy.optimize.brentq(
        lambda w: float(arrival_rate_limit(wu, w, up, dn, sc.network.c_d)) - lam, lo_d, big,
        xtol=1e-9, rtol=1e-14, maxiter=500)
    return (wu + wd, float(packet_loss(service_rate(wu, up), service_rate(wd, dn),
                                       sc.network.d_max_s))) if with_loss else wu + wd


def least_need(sc, w_hi: float, crit: float = 1.0, iters: int = 60) -> float:
    """The least total W at which a split meets P1b and Theorem 1's domain with a loss below
    the critical loss ``crit``: max(:func:`p1b_need`, the least W with eps*(W) < crit), the
    latter by bisection (eps* is non-increasing in W) on [p1b_need, w_hi]."""
    floor, eps_floor = p1b_need(sc, with_loss=True)
    if eps_floor < crit:  # the least loss at W > floor is below the floor's own loss
        return floor

    def ok(w):
        e = least_loss(sc, grid=20001, w0=w).eps_ref
        return bool(np.isfinite(e) and e < crit)

    lo, hi = floor, float(w_hi)
    if not ok(hi):
        return np.inf
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi


INFEASIBLE_FLEET_DATA = Path(__file__).parent / "data" / "fleet_infeasible_optima.json"


def stored_infeasible_fleet() -> dict:
    """The servable loops' optimum of an infeasible fleet (``tests/test_invariants_fleet.py``;
    its own file, with the command that computed it: ``benchmarks/reference_optima.py
    --fleets`` rewrites ``fleet_optima.json``)."""
    return json.loads(INFEASIBLE_FLEET_DATA.read_text())["entries"]["infeasible_fleet"]
