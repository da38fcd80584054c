"""Section III, the design problem P1 (``P1``): cost and constraint residuals, batched.

P1 chooses a static gain K and a bandwidth split (W_u, W_d) to minimise the predicted cost
``J(K, W_u, W_d)`` (``ControlCost``) at the current estimate, subject to

========================  ==========  ====================================================
residual (<= 0 is met)    label       meaning
========================  ==========  ====================================================
``arrival_limit``         ``P1b``     lambda_u - lambda_max [bit/s] (Theorem 3)
``convergence``           ``P1c``     F_rho(W_u, W_d, K, X^) / |X^|_P^2 - rho (Theorem 4)
``bandwidth_budget``      ``P1d``     W_u + W_d - W_0 [Hz]
``loss_range``            ``P1e``     max(-eps_c, eps_c - 1)
``link_domain``           (implicit)  max(1 - theta_i W_i / ln 2, -mu_i, -W_i): the closed
                                      forms of Theorem 1 need theta W / ln 2 > 1, every
                                      queue a positive service rate
``mean_square``           (beyond)    r(T_K(eps_c)) - rho, the exact mean-square rate
                                      (:mod:`csc_analysis.model.stability`), for the
                                      stability conditions ``"mean_square"``, ``"both"``
========================  ==========  ====================================================

Which constraints a problem has depends on :attr:`P1Problem.stability`
(:func:`constraints_for`): ``"theorem4"`` (P1 as printed) has the first five,
``"mean_square"`` replaces ``convergence`` by ``mean_square``, ``"both"`` has all six.

``P1f`` (X^_{t+1} = A_K X^_t) is not a residual: the cost is computed with it, so it holds
by construction.

The batch path is the main path: a :class:`P1Problem` holds I instances (per-instance
rho, D_c,max, r, W_0, link parameters, c_d, box, estimate; one shared plant, weights and
horizon), and :func:`evaluate_designs` scores candidates of shape (I, P) -- I instances
times P candidates each -- in one array program, run over cache-sized blocks of
candidates (``benchmarks/bench_p1.py``: 1e6 candidates in about 0.2 s on one core). A
decision vector is ``z = [K.ravel(), W_u, W_d]`` (:func:`split_decision`).
:func:`predicted_cost` gives J alone for given K, eps_c and estimate (same kernel).

The derived variant drops the 1/2 of ``ControlCost``'s terminal cost (errata row
``ControlCost``, ``derivations/control_cost.py``); F_e and the rate bound follow
``derivations/estimation_error_bound.py`` and ``derivations/theorem4_convergence.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import DimensionError, InvalidArgumentError
from ..validation import as_float_array
from ..variants import check_variant, closed_form
from .control import terminal_weight
from .links import LinkParams, _capacity_closed_form, _capacity_exact, bandwidth_exponent
from .queues import (
    _arrival_limit_from_capacities,
    _arrival_limit_printed,
    _packet_loss_derived,
    _packet_loss_printed,
)
from .sensing import _bound_from_traces, _delay_steps, _quantization_error_power, _quantize
from .stability import THEOREM4, check_stability, mean_square_rates, uses_mean_square

#: the constraints of P1 as printed (stability ``"theorem4"``)
CONSTRAINTS: tuple[str, ...] = ("arrival_limit", "convergence", "bandwidth_budget",
                                "loss_range", "link_domain")
#: every constraint any stability condition uses: P1's and the exact mean-square rate
ALL_CONSTRAINTS: tuple[str, ...] = (*CONSTRAINTS, "mean_square")
CONSTRAINT_LABELS = {"arrival_limit": "P1b", "convergence": "P1c",
                     "bandwidth_budget": "P1d", "loss_range": "P1e", "link_domain": "Theorem 1",
                     "mean_square": "r(T_K)"}


def constraints_for(stability: str) -> tuple[str, ...]:
    """The constraints of the design problem with the given stability condition, in the
    order of :data:`ALL_CONSTRAINTS` (module docstring)."""
    check_stability(stability)
    if stability == THEOREM4:
        return CONSTRAINTS
    if stability == "mean_square":
        return tuple("mean_square" if c == "convergence" else c for c in CONSTRAINTS)
    return ALL_CONSTRAINTS


@dataclass(frozen=True, eq=False)
class P1Problem:
    """I instances of P1 sharing a plant, weights and horizon.

    Per-instance fields have a leading axis of length I. Build with :meth:`from_scenario`
    or :meth:`from_scenarios`; never mutate (use :func:`dataclasses.replace`).
    """

    a_tilde: np.ndarray
    b_tilde: np.ndarray
    b_continuous: np.ndarray
    q: np.ndarray
    r: np.ndarray
    p_lyapunov: np.ndarray
    p_terminal: np.ndarray
    horizon: int
    sample_time_s: float
    estimate: np.ndarray          # (I, n)
    rho: np.ndarray               # (I,)
    d_max_s: np.ndarray           # (I,)
    bits: np.ndarray              # (I,)
    lambda_u: np.ndarray          # (I,) [bit/s]
    total_bandwidth_hz: np.ndarray  # (I,)
    box_lower: np.ndarray         # (I, n)
    box_upper: np.ndarray         # (I, n)
    uplink: LinkParams            # fields (I,)
    downlink: LinkParams          # fields (I,)
    c_d: np.ndarray               # (I,)
    gain_bound: float = 10.0
    variant: str = "derived"
    names: tuple[str, ...] = field(default=())
    stability: str = THEOREM4     # the convergence condition (:mod:`csc_analysis.model.stability`)

    def __post_init__(self) -> None:
        check_stability(self.stability)

    @property
    def constraints(self) -> tuple[str, ...]:
        """The names of this problem's constraints (:func:`constraints_for`)."""
        return constraints_for(self.stability)

    @property
    def n_instances(self) -> int:
        return int(self.rho.shape[0])

    @property
    def n_states(self) -> int:
        return int(self.a_tilde.shape[0])

    @property
    def n_inputs(self) -> int:
        return int(self.b_tilde.shape[1])

    @property
    def n_decision(self) -> int:
        """Length of a decision vector ``[K.ravel(), W_u, W_d]``."""
        return self.n_inputs * self.n_states + 2

    def decision_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Search box (I, D) lower and upper: gains in [-gain_bound, gain_bound],
        W_u, W_d in (0, W_0] (the lower bound is W_0 * 1e-9, a positive floor)."""
        d = self.n_decision
        lo = np.full((self.n_instances, d), -self.gain_bound)
        hi = np.full((self.n_instances, d), self.gain_bound)
        lo[:, -2:] = self.total_bandwidth_hz[:, None] * 1e-9
        hi[:, -2:] = self.total_bandwidth_hz[:, None]
        return lo, hi

    @classmethod
    def from_scenario(cls, scenario, variant: str = "derived", estimate=None) -> P1Problem:
        """One instance from a :class:`~csc_analysis.scenario.Scenario`.

        ``estimate`` defaults to the quantized initial state (MODEL.md section 3: P1 is
        solved once, at the initial estimate).
        """
        return cls.from_scenarios([scenario], variant,
                                  None if estimate is None else [estimate])

    @classmethod
    def from_scenarios(cls, scenarios, variant: str = "derived", estimates=None) -> P1Problem:
        """Stack scenarios into one batch (plant, weights and horizon must agree)."""
        check_variant(variant)
        scenarios = list(scenarios)
        if not scenarios:
            raise InvalidArgumentError("scenarios must be a non-empty list, got []")
        s0 = scenarios[0]
        for i, s in enumerate(scenarios[1:], 1):
            same = (np.array_equal(s.plant.a, s0.plant.a) and np.array_equal(s.plant.b, s0.plant.b)
                    and s.plant.sample_time_s == s0.plant.sample_time_s
                    and np.array_equal(s.weights.q, s0.weights.q)
                    and np.array_equal(s.weights.r, s0.weights.r)
                    and np.array_equal(s.weights.p, s0.weights.p)
                    and s.control.horizon == s0.control.horizon
                    and s.control.stability == s0.control.stability
                    and s.de.gain_bound == s0.de.gain_bound)
            if not same:
                raise InvalidArgumentError(
                    f"scenarios[{i}] differs from scenarios[0] in plant, weights, horizon, "
                    "stability condition or gain bound; a batch must share them (solve "
                    "separate batches instead)")
        pl, w = s0.plant, s0.weights
        n = pl.n_states
        if estimates is None:
            est = np.array([_quantize(s.control.initial_state, s.sensing.box_lower,
                                      s.sensing.box_upper, s.sensing.bits)[0] for s in scenarios])
        else:
            est = np.asarray(estimates, dtype=float)
            if est.shape != (len(scenarios), n):
                raise DimensionError(f"estimates: expected shape ({len(scenarios)}, {n}) but "
                                     f"found {est.shape}")
        arr = lambda f: np.array([f(s) for s in scenarios], dtype=float)  # noqa: E731
        from .sensing import uplink_arrival_rate

        return cls(
            a_tilde=pl.a_tilde, b_tilde=pl.b_tilde, b_continuous=pl.b, q=w.q, r=w.r, p_lyapunov=w.p,
            p_terminal=terminal_weight(pl.a_tilde, pl.b_tilde, w.q, w.r),
            horizon=s0.control.horizon, sample_time_s=pl.sample_time_s, estimate=est,
            rho=arr(lambda s: s.control.rho), d_max_s=arr(lambda s: s.network.d_max_s),
            bits=arr(lambda s: s.sensing.bits),
            lambda_u=arr(lambda s: uplink_arrival_rate(s.sensing.bits, pl.sample_time_s, n,
                                                       s.sensing.bits_per)),
            total_bandwidth_hz=arr(lambda s: s.network.total_bandwidth_hz),
            box_lower=np.array([s.sensing.box_lower for s in scenarios]),
            box_upper=np.array([s.sensing.box_upper for s in scenarios]),
            uplink=LinkParams(theta=arr(lambda s: s.uplink.theta),
                              snr_linear=arr(lambda s: s.uplink.snr_linear),
                              beta=arr(lambda s: s.uplink.beta)),
            downlink=LinkParams(theta=arr(lambda s: s.downlink.theta),
                                snr_linear=arr(lambda s: s.downlink.snr_linear),
                                beta=arr(lambda s: s.downlink.beta)),
            c_d=arr(lambda s: s.network.c_d), gain_bound=s0.de.gain_bound, variant=variant,
            names=tuple(s.name for s in scenarios), stability=s0.control.stability,
        )

    def take(self, idx) -> P1Problem:
        """The instances ``idx`` (a sequence or int array of indices), as a new problem."""
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        link = lambda lp: LinkParams(np.asarray(lp.theta)[idx],  # noqa: E731
                                     np.asarray(lp.snr_linear)[idx], np.asarray(lp.beta)[idx])
        return replace(self, estimate=self.estimate[idx], rho=self.rho[idx],
                       d_max_s=self.d_max_s[idx], bits=self.bits[idx], lambda_u=self.lambda_u[idx],
                       total_bandwidth_hz=self.total_bandwidth_hz[idx],
                       box_lower=self.box_lower[idx], box_upper=self.box_upper[idx],
                       uplink=link(self.uplink), downlink=link(self.downlink), c_d=self.c_d[idx],
                       names=tuple(self.names[i] for i in idx) if self.names else ())

    def instance(self, i: int) -> P1Problem:
        """The single-instance problem number ``i``."""
        return self.take([i])


@dataclass(frozen=True, eq=False)
class P1Evaluation:
    """Every quantity of P1 for a batch of candidates; arrays of shape (I, P).

    ``cost`` [cost units], ``packet_loss`` eps_c (the unclipped closed form), ``mu_u``,
    ``mu_d`` [1/s], ``capacity_u``, ``capacity_d``, ``lambda_max``, ``lambda_u`` [bit/s],
    ``error_bound`` F_e, ``rate_bound`` F_rho / |X^|_P^2 (``rhoTheorem``),
    ``mean_square_rate`` r(T_K(eps_c)) (exact; computed where the problem's stability
    condition uses it, NaN elsewhere), ``residuals`` (one array per constraint of the
    problem, :attr:`P1Problem.constraints`, <= 0 met), ``violation`` (the sum of the
    positive residuals, each divided by its natural scale). ``kind`` is ``"exact"``: each
    number is its closed form evaluated without further approximation (F_e and the rate
    bound are themselves upper bounds, as their names say).
    """

    cost: np.ndarray
    packet_loss: np.ndarray
    mu_u: np.ndarray
    mu_d: np.ndarray
    capacity_u: np.ndarray
    capacity_d: np.ndarray
    lambda_max: np.ndarray
    lambda_u: np.ndarray
    error_bound: np.ndarray
    rate_bound: np.ndarray
    residuals: dict[str, np.ndarray]
    violation: np.ndarray  # sum of positive residuals, each divided by its natural scale
    mean_square_rate: np.ndarray | None = None

    @property
    def feasible(self) -> np.ndarray:
        """All residuals <= 0."""
        return self.violation <= 0.0

    def scaled_residuals(self) -> dict[str, np.ndarray]:
        """Each residual divided by its natural scale (lambda_u, rho, W_0, 1, 1, rho)."""
        if self._scaled:
            return self._scaled
        return {c: self.residuals[c] / self._scales.get(c, 1.0) for c in self.residuals}

    def binding(self) -> np.ndarray:
        """Name of the most violated constraint (by scaled violation), '' where feasible."""
        scaled = self.scaled_residuals()
        used = tuple(self.residuals)
        names = np.array(("", *used), dtype=object)
        with np.errstate(invalid="ignore"):
            stack = np.stack([np.maximum(np.nan_to_num(scaled[c], nan=np.inf), 0.0)
                              for c in used])
        idx = np.where(stack.max(axis=0) > 0, stack.argmax(axis=0) + 1, 0)
        return names[idx]

    kind: str = "exact"
    _scaled: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    _scales: dict[str, np.ndarray] = field(default_factory=dict, repr=False)


def split_decision(z, n_inputs: int, n_states: int):
    """``z = [K.ravel(), W_u, W_d]`` with shape (..., m n + 2) -> (K (..., m, n), W_u, W_d)."""
    z = np.asarray(z, dtype=float)
    d = n_inputs * n_states + 2
    if z.shape[-1] != d:
        raise DimensionError(f"decision vector: expected last axis {d} but found {z.shape}")
    k = z[..., : d - 2].reshape((*z.shape[:-1], n_inputs, n_states))
    return k, z[..., -2], z[..., -1]


def join_decision(gain, w_u, w_d) -> np.ndarray:
    """Inverse of :func:`split_decision`."""
    k = np.asarray(gain, dtype=float)
    lead = k.shape[:-2]
    return np.concatenate([k.reshape((*lead, -1)), np.asarray(w_u, float)[..., None],
                           np.asarray(w_d, float)[..., None]], axis=-1)


def _col(x):
    return np.asarray(x, dtype=float)[:, None]


def _link_col(lp: LinkParams) -> LinkParams:
    return LinkParams(_col(lp.theta), _col(lp.snr_linear), _col(lp.beta))


#: candidates per block of the batch path: the temporaries of one block stay in cache.
CHUNK_ELEMENTS = 16384


def evaluate_designs(problem: P1Problem, gains, w_u, w_d) -> P1Evaluation:
    """Score candidates ``(K, W_u, W_d)`` of shape (I, P, m, n), (I, P), (I, P).

    The main path of the package: the optimisers and the sweeps call it with millions of
    candidates. It evaluates, per candidate, Theorem 1 (both capacities), Theorem 2 (loss),
    Theorem 3 (lambda_max), ``Longeq_1`` (F_e), ``rhoTheorem`` (the rate bound at the
    estimate X^) and ``ControlCost`` (J along the prediction ``P1f``), in blocks of
    :data:`CHUNK_ELEMENTS` candidates with explicit small-dimension arithmetic (no einsum,
    no (P, n, n) temporaries; exact zeros and ones of A~, B~, Q, R, P_f are skipped, which
    changes no bit of the result for finite input).

    Never returns NaN: where a closed form is outside its domain (theta W/ln 2 <= 1, or a
    non-positive service rate), the loss is taken as 1, lambda_max as 0, and the
    ``link_domain`` residual is positive.

    Parameters
    ----------
    problem : the :class:`P1Problem` (I instances).
    gains : K, shape (I, P, m, n).
    w_u, w_d : W_u, W_d [Hz], shape (I, P).

    Returns
    -------
    P1Evaluation with arrays of shape (I, P).
    """
    k = np.asarray(gains, dtype=float)
    w_u = np.asarray(w_u, dtype=float)
    w_d = np.asarray(w_d, dtype=float)
    i_n, m, n = problem.n_instances, problem.n_inputs, problem.n_states
    if k.ndim != 4 or k.shape[0] != i_n or k.shape[2:] != (m, n):
        raise DimensionError(f"gains: expected shape ({i_n}, P, {m}, {n}) but found {k.shape}")
    if w_u.shape != k.shape[:2] or w_d.shape != k.shape[:2]:
        raise DimensionError(f"w_u, w_d: expected shape {k.shape[:2]} but found {w_u.shape}, "
                             f"{w_d.shape}")
    consts = _Constants.build(problem)
    shape = k.shape[:2]
    used = problem.constraints
    names = ("cost", "packet_loss", "mu_u", "mu_d", "capacity_u", "capacity_d", "lambda_max",
             "error_bound", "rate_bound", "ms_rate", "violation", *(f"res_{c}" for c in used))
    out = {name: np.empty(shape) for name in names}
    n_cand = shape[1]
    step = max(1, CHUNK_ELEMENTS // max(i_n, 1))
    for start in range(0, n_cand, step):  # blocks of candidates, not single candidates
        sl = slice(start, min(n_cand, start + step))
        _evaluate_block(problem, consts, k[:, sl], w_u[:, sl], w_d[:, sl],
                        {name: arr[:, sl] for name, arr in out.items()})
    residuals = {c: out[f"res_{c}"] for c in used}
    return P1Evaluation(cost=out["cost"], packet_loss=out["packet_loss"], mu_u=out["mu_u"],
                        mu_d=out["mu_d"], capacity_u=out["capacity_u"],
                        capacity_d=out["capacity_d"], lambda_max=out["lambda_max"],
                        lambda_u=np.broadcast_to(_col(problem.lambda_u), shape),
                        error_bound=out["error_bound"], rate_bound=out["rate_bound"],
                        residuals=residuals, violation=out["violation"],
                        mean_square_rate=out["ms_rate"], _scales=consts.scales)


@dataclass(frozen=True, eq=False)
class _Constants:
    """Per-instance and shared constants of the batch path (small arrays, built once)."""

    variant: str
    x_hat: np.ndarray        # (I, n)
    v_x: np.ndarray          # (I, 1): |X^|_P^2
    v_ax: np.ndarray         # (I, 1): |A~X^|_P^2
    g: np.ndarray            # (I, m): B~'P A~ X^
    gram: np.ndarray         # (m, m): B~'P B~
    gram_m: np.ndarray       # (m, m): M'P M, M = B (printed) or B~ (derived)
    gram_b: np.ndarray       # (m, m): B~'B~
    trace_a: float           # Tr(A~'A~)
    e0: np.ndarray           # (I, 1): E[e0'e0]
    x_m2: np.ndarray         # (I, 1): X_M'X_M
    tau: np.ndarray          # (I, 1): floor(D_c,max / T_d)
    scales: dict

    @classmethod
    def build(cls, problem: P1Problem) -> _Constants:
        cf = closed_form(problem.variant)
        a_t, b_t, p = problem.a_tilde, problem.b_tilde, problem.p_lyapunov
        m_in = problem.b_continuous if cf == "printed" else b_t
        x = problem.estimate
        ax = x @ a_t.T
        lo, hi = problem.box_lower, problem.box_upper
        x_m = np.maximum(np.abs(lo), np.abs(hi))
        scales = {"arrival_limit": _col(problem.lambda_u), "convergence": _col(problem.rho),
                  "bandwidth_budget": _col(problem.total_bandwidth_hz), "loss_range": 1.0,
                  "link_domain": 1.0, "mean_square": _col(problem.rho)}
        return cls(
            variant=cf, x_hat=x, v_x=_col(np.einsum("ij,jk,ik->i", x, p, x)),
            v_ax=_col(np.einsum("ij,jk,ik->i", ax, p, ax)), g=ax @ (p @ b_t),
            gram=b_t.T @ p @ b_t, gram_m=m_in.T @ p @ m_in, gram_b=b_t.T @ b_t,
            trace_a=float(np.sum(a_t * a_t)),
            e0=_col(_quantization_error_power(lo, hi, problem.bits)),
            x_m2=_col(np.sum(x_m * x_m, axis=-1)),
            tau=_col(_delay_steps(problem.d_max_s, problem.sample_time_s)), scales=scales)


def _axpy_terms(terms, out):
    """``out = sum c * a`` over ``terms`` of (c, a); scalar c = 0 is skipped, c = 1 not
    multiplied (both exact for finite a). Returns ``out``."""
    first = True
    for c, a in terms:
        scalar = isinstance(c, float | int)
        if scalar and float(c) == 0.0:
            continue
        if first:
            if scalar and float(c) == 1.0:
                np.copyto(out, a)
            else:
                np.multiply(a, c, out=out)
            first = False
        elif scalar and float(c) == 1.0:
            out += a
        else:
            out += a * c
    if first:
        out.fill(0.0)
    return out


def _quad_terms(mat, vecs, out):
    """``out = v' M v`` for a symmetric (d, d) ``mat`` and a list of d arrays ``vecs``."""
    d = len(vecs)
    terms = []
    for i in range(d):
        if mat[i, i] != 0.0:
            terms.append((float(mat[i, i]), vecs[i] * vecs[i]))
        for j in range(i + 1, d):
            c = float(mat[i, j] + mat[j, i])
            if c != 0.0:
                terms.append((c, vecs[i] * vecs[j]))
    return _axpy_terms(terms, out)


def _evaluate_block(problem: P1Problem, consts: _Constants, k, w_u, w_d, out) -> None:
    """Evaluate one block of candidates (I, c) into the views ``out``."""
    cf = consts.variant
    variant = problem.variant
    up, down = _link_col(problem.uplink), _link_col(problem.downlink)
    m, n = problem.n_inputs, problem.n_states

    # -- links and queues (Theorems 1-3) ----------------------------------------------
    wu_safe = np.where(w_u > 0, w_u, 1.0)
    wd_safe = np.where(w_d > 0, w_d, 1.0)
    a_u = bandwidth_exponent(wu_safe, up.theta)
    a_d = bandwidth_exponent(wd_safe, down.theta)
    if variant == "exact":
        ok_u, ok_d = w_u > 0, w_d > 0
        c_u, c_dn = _capacity_exact(wu_safe, up), _capacity_exact(wd_safe, down)
        domain = np.maximum(-w_u, -w_d)
    else:
        ok_u, ok_d = (w_u > 0) & (a_u > 1.0), (w_d > 0) & (a_d > 1.0)
        c_u = _capacity_closed_form(np.where(ok_u, wu_safe, 1e9), up, variant)
        c_dn = _capacity_closed_form(np.where(ok_d, wd_safe, 1e9), down, variant)
        domain = np.maximum(np.maximum(1.0 - a_u, 1.0 - a_d), np.maximum(-w_u, -w_d))
    mu_u = up.theta * c_u
    mu_d = down.theta * c_dn
    ok = ok_u & ok_d & (mu_u > 0) & (mu_d > 0)
    domain = np.maximum(domain, np.maximum(-mu_u, -mu_d))
    mu_u_s = np.where(ok, mu_u, 1.0)
    mu_d_s = np.where(ok, mu_d, 2.0)
    d_max = _col(problem.d_max_s)
    if cf == "printed":
        eps = _packet_loss_printed(mu_u_s, mu_d_s, d_max)
        eps = np.where(np.isfinite(eps), eps, 2.0)  # 0/0 at mu_u = mu_d: outside [0, 1]
    else:
        eps = _packet_loss_derived(mu_u_s, mu_d_s, d_max)
    eps = np.where(ok, eps, 1.0)
    if cf == "printed":
        lam_max = _arrival_limit_printed(np.where(ok, wu_safe, 1e9), np.where(ok, wd_safe, 1e9),
                                         up, down, _col(problem.c_d))
    else:
        lam_max = _arrival_limit_from_capacities(c_u, c_dn, up.theta, down.theta,
                                                 _col(problem.c_d))
    lam_max = np.where(ok & np.isfinite(lam_max), lam_max, 0.0)
    eps_c = np.clip(eps, 0.0, 1.0)  # the value the control model can use
    keep = 1.0 - eps_c

    # -- K-dependent invariants: u0 = K X^, and the Gram forms of K ----------------------
    x0 = consts.x_hat
    kcol = [[np.ascontiguousarray(k[:, :, i, j]) for j in range(n)] for i in range(m)]
    buf = np.empty(eps.shape)
    u0 = [_axpy_terms([(x0[:, j:j + 1], kcol[i][j]) for j in range(n)], np.empty(eps.shape))
          for i in range(m)]
    # kk[i][j] = sum_l K_il K_jl; Tr(K'GK) = sum_ij G_ij kk_ij
    kk = {}
    for i in range(m):
        for j in range(i, m):
            kk[i, j] = _axpy_terms([(1.0, kcol[i][col] * kcol[j][col]) for col in range(n)],
                                   np.empty(eps.shape))

    def gram_trace(mat):
        terms = []
        for i in range(m):
            for j in range(i, m):
                c = float(mat[i, i]) if i == j else float(mat[i, j] + mat[j, i])
                terms.append((c, kk[i, j]))
        return _axpy_terms(terms, np.empty(eps.shape))

    # -- sensing bound F_e (Longeq_1) ------------------------------------------------------
    c_term = (eps_c - eps_c * eps_c) * gram_trace(consts.gram_b) * consts.x_m2
    f_e = _bound_from_traces(consts.trace_a, consts.e0, c_term, consts.tau, cf)
    out["error_bound"][...] = f_e

    # -- Theorem 4 at X^ (rhoTheorem), cancellation-free ----------------------------------
    cross = _axpy_terms([(2.0 * consts.g[:, i:i + 1], u0[i]) for i in range(m)], buf)
    cross += _quad_terms(consts.gram, u0, np.empty(eps.shape))
    cross += f_e * gram_trace(consts.gram_m)
    f_rho = consts.v_ax + keep * cross
    v_x = consts.v_x
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.where(v_x > 0, f_rho / np.where(v_x > 0, v_x, 1.0), np.inf)
    out["rate_bound"][...] = rate

    # -- cost J (ControlCost) along the prediction P1f -------------------------------------
    out["cost"][...] = _predicted_cost_block(problem, kcol, keep, x0, u0, cf)

    # -- the exact mean-square rate r(T_K(eps_c)) (stability "mean_square", "both") -------
    if uses_mean_square(problem.stability):
        ms = mean_square_rates(problem.a_tilde, problem.b_tilde, k, eps_c)
    else:
        ms = np.full(eps.shape, np.nan)
    out["ms_rate"][...] = ms

    # -- residuals (P1b-P1e, Theorem 1 domain, mean square) and the scaled violation -------
    res = {
        "arrival_limit": _col(problem.lambda_u) - lam_max,
        "convergence": rate - _col(problem.rho),
        "bandwidth_budget": w_u + w_d - _col(problem.total_bandwidth_hz),
        "loss_range": np.maximum(-eps, eps - 1.0),
        "link_domain": domain,
        "mean_square": ms - _col(problem.rho),
    }
    viol = out["violation"]
    viol.fill(0.0)
    with np.errstate(invalid="ignore"):
        for c in problem.constraints:
            out[f"res_{c}"][...] = res[c]
            scale = consts.scales[c]
            scaled = res[c] / scale if not isinstance(scale, float) or scale != 1.0 else res[c]
            viol += np.maximum(scaled, 0.0)  # NaN propagates ...
    viol[np.isnan(viol)] = np.inf  # ... and a NaN residual counts as infinitely violated
    out["packet_loss"][...] = eps
    out["mu_u"][...] = np.where(ok, mu_u, 0.0)
    out["mu_d"][...] = np.where(ok, mu_d, 0.0)
    out["capacity_u"][...] = np.where(ok, c_u, 0.0)
    out["capacity_d"][...] = np.where(ok, c_dn, 0.0)
    out["lambda_max"][...] = lam_max


def _quad_plan(mat) -> list[tuple[int, int, float]]:
    """Non-zero terms (i, j, c) of ``v'Mv = sum c v_i v_j`` over i <= j (M symmetric)."""
    d = mat.shape[0]
    plan = []
    for i in range(d):
        for j in range(i, d):
            c = float(mat[i, i]) if i == j else float(mat[i, j] + mat[j, i])
            if c != 0.0:
                plan.append((i, j, c))
    return plan


def _predicted_cost_block(problem: P1Problem, kcol, keep, x0, u0, variant: str):
    """``J = sum_{t<N} [X^_t'QX^_t + (KX^_t)'R(KX^_t)] + w X^_N'P_f X^_N`` along
    X^_{t+1} = A_K X^_t, A_K = A~ + (1 - eps_c) B~ K (``P1f``); ``w = 1/2`` printed,
    1 derived (errata row ``ControlCost``).

    Component-wise arithmetic on (I, c) blocks with preallocated buffers: u = K X^ and
    X^ <- A~X^ + (1 - eps) B~ u use only the non-zero entries of A~ and B~; the stage cost
    accumulates the moments sum_t x_i x_j (and u_i u_j) for the non-zero entries of Q (R)
    and weights them once at the end."""
    a_t, b_t, q, r = problem.a_tilde, problem.b_tilde, problem.q, problem.r
    m, n = b_t.shape[1], a_t.shape[0]
    shape = keep.shape
    a_plan = [[(j, float(a_t[i, j])) for j in range(n) if a_t[i, j] != 0.0] for i in range(n)]
    kb = [[(j, keep * float(b_t[i, j])) for j in range(m) if b_t[i, j] != 0.0]
          for i in range(n)]
    q_plan, r_plan = _quad_plan(q), _quad_plan(r)
    x = [np.broadcast_to(x0[:, j:j + 1], shape).copy() for j in range(n)]
    x_new = [np.empty(shape) for _ in range(n)]
    u = [np.array(ui, dtype=float, copy=True) for ui in u0]
    tmp = np.empty(shape)
    sx = {(i, j): np.zeros(shape) for i, j, _ in q_plan}
    su = {(i, j): np.zeros(shape) for i, j, _ in r_plan}
    for step in range(problem.horizon):  # N steps (10): the horizon, not a population
        if step > 0:
            for i in range(m):
                np.multiply(kcol[i][0], x[0], out=u[i])
                for j in range(1, n):
                    np.multiply(kcol[i][j], x[j], out=tmp)
                    u[i] += tmp
        for i, j, _ in q_plan:
            np.multiply(x[i], x[j], out=tmp)
            sx[i, j] += tmp
        for i, j, _ in r_plan:
            np.multiply(u[i], u[j], out=tmp)
            su[i, j] += tmp
        for i in range(n):
            out = x_new[i]
            first = True
            for j, c in a_plan[i]:
                if first:
                    if c == 1.0:
                        np.copyto(out, x[j])
                    else:
                        np.multiply(x[j], c, out=out)
                    first = False
                elif c == 1.0:
                    out += x[j]
                else:
                    np.multiply(x[j], c, out=tmp)
                    out += tmp
            for j, kbij in kb[i]:
                if first:
                    np.multiply(kbij, u[j], out=out)
                    first = False
                else:
                    np.multiply(kbij, u[j], out=tmp)
                    out += tmp
            if first:
                out.fill(0.0)
        x, x_new = x_new, x
    cost = np.zeros(shape)
    for i, j, c in q_plan:
        cost += c * sx[i, j]
    for i, j, c in r_plan:
        cost += c * su[i, j]
    w_f = 0.5 if variant == "printed" else 1.0
    cost += w_f * _quad_terms(problem.p_terminal, x, tmp)
    return cost


def predicted_cost(a_tilde, b_tilde, q, r, p_terminal, gain, packet_loss, x_hat,
                   horizon: int, variant: str = "derived") -> np.ndarray:
    """The cost ``J(K, W_u, W_d)`` of ``ControlCost`` for given K, eps_c and estimate X^.

    .. math::

        J = \\sum_{t=0}^{N-1}\\big[\\hat X_t' Q \\hat X_t + (K\\hat X_t)' R (K\\hat X_t)\\big]
            + w\\,\\hat X_N' P_f \\hat X_N,\\qquad
        \\hat X_{t+1} = (\\tilde A + (1-\\epsilon_c)\\tilde B K)\\hat X_t\\ (P1f)

    with ``w = 1/2`` (``printed``) or ``w = 1`` (``derived``: x'P_f x is the cost-to-go of
    the un-halved stage cost; errata row ``ControlCost``). The same kernel as
    :func:`evaluate_designs`.

    Parameters
    ----------
    a_tilde, b_tilde : A~ (n, n), B~ (n, m).
    q, r, p_terminal : Q (n, n), R (m, m), P_f (n, n), symmetric positive semidefinite.
    gain : K, shape (..., m, n) (a length-n vector when m = 1).
    packet_loss : eps_c in [0, 1], broadcasts with the batch axes of ``gain``.
    x_hat : the estimate X^_0, shape (n,).
    horizon : N >= 1.
    variant : ``"derived"`` (default) or ``"printed"``.
    """
    from ..validation import (
        check_matrix,
        check_positive_int,
        check_probability,
        check_square,
        check_symmetric_psd,
        check_vector,
    )

    cf = closed_form(variant)
    a_t = check_square("a_tilde", a_tilde)
    n = a_t.shape[0]
    b_t = check_matrix("b_tilde", b_tilde, (n, None))
    m = b_t.shape[1]
    q = check_symmetric_psd("q", q, n)
    r = check_symmetric_psd("r", np.atleast_2d(r), m)
    p_f = check_symmetric_psd("p_terminal", p_terminal, n)
    x0 = check_vector("x_hat", x_hat, n)
    n_h = check_positive_int("horizon", horizon)
    k = as_float_array("gain", gain)
    if k.ndim == 1 and m == 1 and k.shape[0] == n:
        k = k.reshape(1, n)
    if k.ndim < 2 or k.shape[-2:] != (m, n):
        raise DimensionError(f"gain: expected shape (..., {m}, {n}) but found {k.shape}")
    eps = check_probability("packet_loss", packet_loss)
    lead = np.broadcast_shapes(k.shape[:-2], eps.shape)
    size = int(np.prod(lead)) if lead else 1
    kf = np.broadcast_to(k, (*lead, m, n)).reshape(1, size, m, n)
    keep = (1.0 - np.broadcast_to(eps, lead)).reshape(1, size)
    kcol = [[kf[:, :, i, j] for j in range(n)] for i in range(m)]
    xr = x0.reshape(1, n)
    u0 = [_axpy_terms([(xr[:, j:j + 1], kcol[i][j]) for j in range(n)], np.empty((1, size)))
          for i in range(m)]
    shim = _CostShim(a_t, b_t, q, r, p_f, n_h)
    return _predicted_cost_block(shim, kcol, keep, xr, u0, cf).reshape(lead)


@dataclass(frozen=True, eq=False)
class _CostShim:
    """The fields of :class:`P1Problem` that :func:`_predicted_cost_block` reads."""

    a_tilde: np.ndarray
    b_tilde: np.ndarray
    q: np.ndarray
    r: np.ndarray
    p_terminal: np.ndarray
    horizon: int


def evaluate_design(problem: P1Problem, gain, w_u: float, w_d: float,
                    instance: int = 0) -> P1Evaluation:
    """Evaluate one design on one instance; returns a :class:`P1Evaluation` of shape (1, 1).

    ``gain`` holds the m*n entries of K (any shape with that many entries, row-major);
    ``w_u``, ``w_d`` are W_u, W_d [Hz].
    """
    if not 0 <= int(instance) < problem.n_instances:
        raise InvalidArgumentError(f"instance must lie in [0, {problem.n_instances - 1}], got "
                                   f"{instance!r}")
    prob = problem.instance(instance) if problem.n_instances > 1 else problem
    m, n = prob.n_inputs, prob.n_states
    k = as_float_array("gain", gain)
    if k.size != m * n:
        raise DimensionError(f"gain: expected m*n = {m * n} entries (K of shape ({m}, {n})) but "
                             f"found {k.size} (shape {k.shape})")
    k = k.reshape(1, 1, m, n)
    w = [float(as_float_array(name, v)) for name, v in (("w_u", w_u), ("w_d", w_d))]
    return evaluate_designs(prob, k, np.array([[w[0]]]), np.array([[w[1]]]))


def evaluate_decisions(problem: P1Problem, z) -> P1Evaluation:
    """Evaluate decision vectors ``z`` of shape (I, P, m n + 2)."""
    k, w_u, w_d = split_decision(z, problem.n_inputs, problem.n_states)
    return evaluate_designs(problem, k, w_u, w_d)
