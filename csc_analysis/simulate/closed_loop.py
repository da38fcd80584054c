"""Monte Carlo of the closed loop of Section IV (Fig. ``ControlScheme``), vectorised over trials.

One step t of every trial (MODEL.md section 3, the defaults of the Table II preset):

1. the sensor quantizes the true state X_t with the r-bit saturating quantizer of
   ``quantize`` (Sec. II-C) -> X^_t (saturated samples are counted);
2. uplink and downlink delays are drawn, ``D_u ~ Exp(mu_u)``, ``D_d ~ Exp(mu_d)``
   (``singleQueueDelay``); ``D_c = D_u + D_d``;
3. the control center predicts ``X^_{t+tau} = A_K^tau X^_t`` (``estiStateFunc``,
   A_K = A~ + (1 - eps_c) B~ K) for tau = 0..N-1 and sends ``U_tau = K X^_{t+tau}``;
4. the command is lost when ``D_c > D_c,max`` (``epsilon_cResult``); otherwise the device
   applies entry ``floor(D_c / T_d)`` (clipped to N - 1) of the sequence;
5. ``X_{t+1} = A~ X_t + eta B~ U`` (``StateFunc``), eta = 1 if delivered, 0 if lost.

Note: with D_c,max <= T_d (all of the paper's experiments) every delivered command has
D_c <= T_d, so the applied entry is tau = 0 with probability 1 (tau = 1 only at D_c = T_d
exactly): the delay compensation is inactive there.

Randomness: the only random input is a pair of unit-rate exponentials per trial and step
(:class:`Draws`); delays are ``e / mu``. Trial i always draws from
``SeedSequence(seed, spawn_key=(i,))`` and its row t holds step t, so a trial's stream does
not depend on how trials are batched, and a shorter run is a prefix of a longer one. Draws
can be injected (hand-computed tests, common random numbers across designs).

Option ``dither`` (off by default; not the paper's loop): subtractive dither, step 1 becomes
``X^_t = quantize(X_t + d_t) - d_t`` with d_t uniform on one cell, independent across
components, steps and trials (from its own stream, ``SeedSequence(seed, spawn_key=(i, 1))``,
so the delays are the same with and without it). Inside the box the error X^_t - X_t is then
uniform on the cell and independent of X_t (Schuchman 1964): the loop is exactly the linear
system with white quantization noise of :mod:`csc_analysis.simulate.floor`.

Metrics (Section IV): state distance ``X_t'QX_t``; control energy ``U'RU`` counted either
as ``delivered`` (eta U_applied' R U_applied, what the actuator applies) or ``commanded``
((K X^_t)' R (K X^_t), the command computed for step t whether or not it arrives); the
accumulated energy and the accumulated cost ``sum_{s<=t} [X_s'QX_s + U_s'RU_s]``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from statistics import NormalDist
from typing import Literal

import numpy as np

from ..errors import DimensionError, InvalidArgumentError
from ..model.links import service_rate
from ..model.queues import packet_loss
from ..model.sensing import _quantize, prediction_matrix
from ..validation import (
    as_float_array,
    check_in_range,
    check_nonnegative,
    check_nonnegative_int,
    check_positive,
    check_positive_int,
    check_probability,
)

EnergyBasis = Literal["delivered", "commanded"]
ENERGY_BASES: tuple[str, ...] = ("delivered", "commanded")

#: share of quantizer samples above which a result is flagged (MODEL.md section 3).
SATURATION_FLAG = 0.01


@dataclass(frozen=True)
class SimulationOptions:
    """Monte-Carlo protocol.

    Attributes
    ----------
    trials, steps : Monte-Carlo trials and simulated steps of T_d.
    seed : base seed; trial i uses ``SeedSequence(seed, spawn_key=(i,))``.
    first_trial : index of the first trial (simulate trials first_trial.. in pieces).
    quantize : apply the r-bit quantizer (False: X^_t = X_t, the loss-only model).
    compensate_delay : apply entry floor(D_c/T_d) of the sequence (False: always entry 0).
    resolve_every : 0 solves P1 once (the given design); k > 0 calls the ``redesign`` hook
        every k steps with the current estimates (MODEL.md section 3, the option).
    confidence : level of the confidence band of the mean (normal approximation).
    upper_quantile : the upper quantile reported beside the median.
    dither : subtractive dither before the quantizer (module docstring; needs ``quantize``).
    """

    trials: int = 500
    steps: int = 1000
    seed: int = 20230101
    first_trial: int = 0
    quantize: bool = True
    compensate_delay: bool = True
    resolve_every: int = 0
    confidence: float = 0.95
    upper_quantile: float = 0.9
    dither: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "trials", check_positive_int("trials", self.trials))
        object.__setattr__(self, "steps", check_positive_int("steps", self.steps))
        for name in ("seed", "first_trial", "resolve_every"):
            object.__setattr__(self, name, check_nonnegative_int(name, getattr(self, name)))
        check_in_range("confidence", self.confidence, 0.0, 1.0, low_open=True, high_open=True)
        check_in_range("upper_quantile", self.upper_quantile, 0.5, 1.0, high_open=True)
        if self.dither and not self.quantize:
            raise InvalidArgumentError("dither needs quantize = True (it dithers the quantizer), "
                                       "got dither = True, quantize = False")

    @classmethod
    def from_scenario(cls, scenario, **changes) -> SimulationOptions:
        """Trials, steps and seed from ``scenario.simulation``; other fields from ``changes``."""
        sim = scenario.simulation
        base = {"trials": sim.trials, "steps": sim.steps, "seed": sim.seed}
        base.update(changes)
        return cls(**base)


@dataclass(frozen=True, eq=False)
class Draws:
    """Unit-rate exponentials ``e_u``, ``e_d`` of shape (trials, steps); D_i = e_i / mu_i.

    ``dither`` (trials, steps, n), only for ``SimulationOptions.dither``: uniform on
    [-1/2, 1/2), in cell widths (:meth:`dithered`).
    """

    uplink: np.ndarray
    downlink: np.ndarray
    dither: np.ndarray | None = None

    @classmethod
    def generate(cls, seed: int, trials: int, steps: int, first_trial: int = 0) -> Draws:
        """Draw trial i from ``SeedSequence(seed, spawn_key=(i,))``, row t = step t."""
        rows = np.empty((trials, steps, 2))
        for j in range(trials):  # one Generator per trial: cheap, and batch-independent
            ss = np.random.SeedSequence(seed, spawn_key=(first_trial + j,))
            rows[j] = np.random.default_rng(ss).standard_exponential((steps, 2))
        return cls(uplink=rows[:, :, 0], downlink=rows[:, :, 1])

    def dithered(self, seed: int, n_states: int, first_trial: int = 0) -> Draws:
        """These delays with a dither drawn for trial i from ``SeedSequence(seed,
        spawn_key=(i, 1))`` (a stream of its own), shape (trials, steps, n_states)."""
        trials, steps = self.shape
        dith = np.empty((trials, steps, n_states))
        for j in range(trials):
            ss = np.random.SeedSequence(seed, spawn_key=(first_trial + j, 1))
            dith[j] = np.random.default_rng(ss).random((steps, n_states)) - 0.5
        return Draws(uplink=self.uplink, downlink=self.downlink, dither=dith)

    @classmethod
    def from_delays(cls, uplink_delay_s, downlink_delay_s, mu_u, mu_d) -> Draws:
        """Draws that reproduce given delays [s] at rates mu_u, mu_d [1/s] (for tests)."""
        d_u = check_nonnegative("uplink_delay_s", uplink_delay_s, "s")
        d_d = check_nonnegative("downlink_delay_s", downlink_delay_s, "s")
        mu_u = np.asarray(mu_u, dtype=float)
        mu_d = np.asarray(mu_d, dtype=float)
        mu_u = mu_u[:, None] if mu_u.ndim == 1 else mu_u
        mu_d = mu_d[:, None] if mu_d.ndim == 1 else mu_d
        return cls(uplink=np.atleast_2d(d_u * mu_u), downlink=np.atleast_2d(d_d * mu_d))

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.uplink.shape)  # type: ignore[return-value]


@dataclass(frozen=True, eq=False)
class LoopDesign:
    """What the loop runs with: gain K, delay rates and the loss used in A_K.

    ``gain`` is (m, n) or per trial (trials, m, n); ``mu_u``, ``mu_d`` [1/s] and
    ``packet_loss`` (eps_c of A_K, ``estiStateFunc``) are scalars or (trials,).
    """

    gain: np.ndarray
    mu_u: np.ndarray
    mu_d: np.ndarray
    packet_loss: np.ndarray
    w_u: np.ndarray | float = np.nan
    w_d: np.ndarray | float = np.nan

    def __post_init__(self) -> None:
        object.__setattr__(self, "mu_u", check_positive("mu_u", self.mu_u, "1/s"))
        object.__setattr__(self, "mu_d", check_positive("mu_d", self.mu_d, "1/s"))
        object.__setattr__(self, "packet_loss", check_probability("packet_loss",
                                                                  self.packet_loss))
        object.__setattr__(self, "gain", as_float_array("gain", self.gain))

    @classmethod
    def from_bandwidth(cls, scenario, gain, w_u_hz, w_d_hz,
                       variant: str = "derived") -> LoopDesign:
        """The loop at a bandwidth split ``w_u_hz``, ``w_d_hz`` [Hz] (scalars or (trials,)).

        ``mu_i = theta_i C_i(W_i)`` [1/s] (Theorem 1, ``ECSingleQueue``, in ``variant``) and
        eps_c of A_K from Theorem 2's stable form (``epsilon_cResult``; the printed form
        agrees with it except near mu_u = mu_d, where it is NaN).
        """
        mu_u = service_rate(w_u_hz, scenario.uplink.params, variant)
        mu_d = service_rate(w_d_hz, scenario.downlink.params, variant)
        eps = packet_loss(mu_u, mu_d, scenario.network.d_max_s)
        return cls(gain=np.asarray(gain, dtype=float), mu_u=np.asarray(mu_u, float),
                   mu_d=np.asarray(mu_d, float), packet_loss=np.asarray(eps, float),
                   w_u=np.asarray(w_u_hz, float), w_d=np.asarray(w_d_hz, float))


#: ``redesign(step, estimates (trials, n), current design) -> new design``
Redesign = Callable[[int, np.ndarray, LoopDesign], LoopDesign]


@dataclass(frozen=True, eq=False)
class ClosedLoopRun:
    """Per-trial records of one Monte-Carlo run (``kind = "estimate"``).

    state_distance (trials, steps+1): X_t'QX_t, t = 0..steps.
    energy[basis] (trials, steps): U_t'RU_t per step, basis ``delivered`` or ``commanded``.
    lost (trials, steps): the command of step t was lost (D_c > D_c,max).
    delay_index (trials, steps): the entry of the sequence applied (-1 where lost).
    saturated (trials, steps): some component of X_t was outside the quantizer box.
    saturated_components (n,): number of saturated samples per component.
    final_state (trials, n); states (trials, steps+1, n) only if requested.
    """

    state_distance: np.ndarray
    energy: dict[str, np.ndarray]
    lost: np.ndarray
    delay_index: np.ndarray
    saturated: np.ndarray
    saturated_components: np.ndarray
    final_state: np.ndarray
    options: SimulationOptions
    states: np.ndarray | None = None
    kind: str = "estimate"

    def accumulated_energy(self, basis: EnergyBasis = "delivered") -> np.ndarray:
        """``sum_{s<=t} U_s'RU_s`` (trials, steps)."""
        return np.cumsum(self.energy[_basis(basis)], axis=1)

    def accumulated_cost(self, basis: EnergyBasis = "delivered") -> np.ndarray:
        """``sum_{s<=t} [X_s'QX_s + U_s'RU_s]`` (trials, steps)."""
        return np.cumsum(self.state_distance[:, :-1] + self.energy[_basis(basis)], axis=1)

    @property
    def saturation_share(self) -> float:
        """Share of quantizer samples (trial, step) with a saturated component."""
        return float(self.saturated.mean())


def _basis(basis: str) -> str:
    if basis not in ENERGY_BASES:
        raise InvalidArgumentError(f"basis must be one of {ENERGY_BASES}, got {basis!r}")
    return basis


def _per_trial(value, trials: int, name: str, tail: tuple[int, ...] = ()) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape == tail:
        return np.broadcast_to(arr, (trials, *tail))
    if arr.shape == (trials, *tail):
        return arr
    raise DimensionError(f"{name}: expected shape {tail} or {(trials, *tail)} but found "
                         f"{arr.shape}")


def _command_gains(design: LoopDesign, a_t, b_t, horizon: int, trials: int) -> np.ndarray:
    """``G_tau = K A_K^tau`` for tau < N, shape (trials, N, m, n) (``estiStateFunc``)."""
    m, n = b_t.shape[1], a_t.shape[0]
    k = _per_trial(design.gain, trials, "gain", (m, n))
    eps = _per_trial(design.packet_loss, trials, "packet_loss")
    a_k = prediction_matrix(a_t, b_t, k, eps)  # A~ + (1 - eps_c) B~ K, per trial
    out = np.empty((trials, horizon, m, n))
    power = np.broadcast_to(np.eye(n), (trials, n, n))
    for tau in range(horizon):  # N (= 10) matrix products, batched over trials
        out[:, tau] = k @ power
        power = power @ a_k
    return out


def simulate_closed_loop(scenario, design: LoopDesign, options: SimulationOptions | None = None,
                         *, draws: Draws | None = None, redesign: Redesign | None = None,
                         keep_states: bool = False) -> ClosedLoopRun:
    """Simulate the loop of Fig. ``ControlScheme`` (``StateFunc``) for many trials at once.

    Parameters
    ----------
    scenario : :class:`~csc_analysis.scenario.Scenario` (plant, weights Q and R, horizon N,
        X_0, quantizer box and r, D_c,max [s], T_d [s]).
    design : :class:`LoopDesign` (gain K, mu_u, mu_d [1/s], eps_c of A_K).
    options : :class:`SimulationOptions` (default: trials, steps and seed of the scenario).
    draws : injected unit-rate exponentials (trials, steps); default: generated from the seed.
    redesign : hook called every ``options.resolve_every`` steps (re-solving P1).
    keep_states : also return every state (trials, steps+1, n).

    Returns
    -------
    :class:`ClosedLoopRun` (per-trial records, ``kind = "estimate"``).
    """
    opt = options if options is not None else SimulationOptions.from_scenario(scenario)
    b, steps = opt.trials, opt.steps
    if draws is None:
        draws = Draws.generate(opt.seed, b, steps, opt.first_trial)
    elif draws.uplink.shape != (b, steps) or draws.downlink.shape != (b, steps):
        raise DimensionError(f"draws: expected shape {(b, steps)} but found "
                             f"{draws.uplink.shape}, {draws.downlink.shape}")
    if opt.dither and draws.dither is None:
        draws = draws.dithered(opt.seed, scenario.plant.n_states, opt.first_trial)
    if opt.dither and draws.dither.shape != (b, steps, scenario.plant.n_states):
        raise DimensionError(f"draws.dither: expected shape {(b, steps, scenario.n_states)} "
                             f"but found {draws.dither.shape}")
    if opt.resolve_every and redesign is None:
        raise InvalidArgumentError("resolve_every > 0 needs a redesign hook, got None")
    pl, w = scenario.plant, scenario.weights
    a_t, b_t, q, r = pl.a_tilde, pl.b_tilde, w.q, w.r
    n, horizon, t_d = pl.n_states, scenario.control.horizon, pl.sample_time_s
    lo, hi, bits = scenario.sensing.box_lower, scenario.sensing.box_upper, scenario.sensing.bits
    d_max = scenario.network.d_max_s
    cell = (np.asarray(hi, float) - np.asarray(lo, float)) / 2.0**bits

    def prepare(dsg: LoopDesign):
        g = _command_gains(dsg, a_t, b_t, horizon, b)
        return (g, 1.0 / _per_trial(dsg.mu_u, b, "mu_u"), 1.0 / _per_trial(dsg.mu_d, b, "mu_d"))

    gains, inv_mu_u, inv_mu_d = prepare(design)
    rows = np.arange(b)
    x = np.broadcast_to(np.asarray(scenario.control.initial_state, float), (b, n)).copy()
    dist = np.empty((b, steps + 1))
    e_del = np.empty((b, steps))
    e_cmd = np.empty((b, steps))
    lost_all = np.empty((b, steps), dtype=bool)
    index_all = np.empty((b, steps), dtype=np.int64)
    sat_all = np.empty((b, steps), dtype=bool)
    sat_comp = np.zeros(n, dtype=np.int64)
    states = np.empty((b, steps + 1, n)) if keep_states else None
    for t in range(steps):
        dist[:, t] = np.einsum("bi,ij,bj->b", x, q, x)
        if states is not None:
            states[:, t] = x
        if opt.dither:
            shift = draws.dither[:, t] * cell
            x_hat, sat = _quantize(x + shift, lo, hi, bits)
            x_hat = x_hat - shift
            sat_all[:, t] = sat.any(axis=1)
            sat_comp += sat.sum(axis=0)
        elif opt.quantize:
            x_hat, sat = _quantize(x, lo, hi, bits)
            sat_all[:, t] = sat.any(axis=1)
            sat_comp += sat.sum(axis=0)
        else:
            x_hat = x
            sat_all[:, t] = False
        if opt.resolve_every and t > 0 and t % opt.resolve_every == 0:
            design = redesign(t, x_hat, design)
            gains, inv_mu_u, inv_mu_d = prepare(design)
        d_c = draws.uplink[:, t] * inv_mu_u + draws.downlink[:, t] * inv_mu_d
        lost = d_c > d_max
        if opt.compensate_delay:
            idx = np.minimum(np.floor(d_c / t_d), horizon - 1).astype(np.int64)
        else:
            idx = np.zeros(b, dtype=np.int64)
        u = np.einsum("bmn,bn->bm", gains[rows, idx], x_hat)
        u0 = np.einsum("bmn,bn->bm", gains[:, 0], x_hat)
        kept = ~lost
        e_del[:, t] = np.where(kept, np.einsum("bi,ij,bj->b", u, r, u), 0.0)
        e_cmd[:, t] = np.einsum("bi,ij,bj->b", u0, r, u0)
        x = x @ a_t.T + kept[:, None] * (u @ b_t.T)
        lost_all[:, t] = lost
        index_all[:, t] = np.where(kept, idx, -1)
    dist[:, steps] = np.einsum("bi,ij,bj->b", x, q, x)
    if states is not None:
        states[:, steps] = x
    return ClosedLoopRun(state_distance=dist, energy={"delivered": e_del, "commanded": e_cmd},
                         lost=lost_all, delay_index=index_all, saturated=sat_all,
                         saturated_components=sat_comp, final_state=x, options=opt,
                         states=states)


# ------------------------------------------------------------------------- statistics


@dataclass(frozen=True, eq=False)
class CurveStats:
    """Per-step statistics over trials (``kind = "estimate"``): the mean with its
    confidence band (normal approximation, ``level``), the median and an upper quantile."""

    mean: np.ndarray
    ci_low: np.ndarray
    ci_high: np.ndarray
    median: np.ndarray
    upper: np.ndarray
    std_error: np.ndarray
    level: float = 0.95
    upper_quantile: float = 0.9
    kind: str = "estimate"

    def as_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        """The curves keyed ``{prefix}.{field}`` for each of :data:`CURVE_FIELDS`."""
        return {f"{prefix}.{k}": getattr(self, k) for k in CURVE_FIELDS}


#: the per-step arrays of a :class:`CurveStats` (what a result store keeps)
CURVE_FIELDS: tuple[str, ...] = ("mean", "ci_low", "ci_high", "median", "upper", "std_error")


def curve_stats(samples, level: float = 0.95, upper_quantile: float = 0.9) -> CurveStats:
    """Statistics over axis 0 of ``samples`` (trials, steps)."""
    x = np.asarray(samples, dtype=float)
    if x.ndim != 2 or x.shape[0] < 2:
        raise DimensionError(f"samples: expected shape (trials >= 2, steps) but found {x.shape}")
    mean = x.mean(axis=0)
    se = x.std(axis=0, ddof=1) / np.sqrt(x.shape[0])
    z = NormalDist().inv_cdf(0.5 + level / 2.0)
    med, up = np.quantile(x, [0.5, upper_quantile], axis=0)
    return CurveStats(mean=mean, ci_low=mean - z * se, ci_high=mean + z * se, median=med,
                      upper=up, std_error=se, level=level, upper_quantile=upper_quantile)


@dataclass(frozen=True, eq=False)
class ClosedLoopSummary:
    """What the figures and the claim rules use (``kind = "estimate"``).

    Curves: ``state_distance`` (steps+1), ``accumulated_energy[basis]`` and
    ``accumulated_cost[basis]`` (steps), ``loss_rate`` (steps; the realised share of lost
    commands per step). Scalars: ``loss_rate_overall`` with its standard error,
    ``saturation_share`` and ``saturation_flag`` (share > :data:`SATURATION_FLAG`),
    ``excess_variation`` (mean over trials of sum_t |d_{t+1} - d_t| - |d_T - d_0|, divided by
    d_0: 0 for a monotone state distance; the fluctuation measure of the claims) with its SE.
    """

    state_distance: CurveStats
    accumulated_energy: dict[str, CurveStats]
    accumulated_cost: dict[str, CurveStats]
    loss_rate: CurveStats
    loss_rate_overall: float
    loss_rate_std_error: float
    saturation_share: float
    saturation_flag: bool
    excess_variation: float
    excess_variation_std_error: float
    trials: int
    steps: int
    kind: str = "estimate"


def summarize(run: ClosedLoopRun) -> ClosedLoopSummary:
    """Per-step statistics of a :class:`ClosedLoopRun` (both energy bases)."""
    opt = run.options
    cs = lambda s: curve_stats(s, opt.confidence, opt.upper_quantile)  # noqa: E731
    d = run.state_distance
    d0 = np.where(d[:, :1] > 0, d[:, :1], 1.0)
    tv = np.abs(np.diff(d, axis=1)).sum(axis=1) - np.abs(d[:, -1] - d[:, 0])
    ev = tv / d0[:, 0]
    lost = run.lost.astype(float)
    per_trial_loss = lost.mean(axis=1)
    share = run.saturation_share
    return ClosedLoopSummary(
        state_distance=cs(d),
        accumulated_energy={k: cs(run.accumulated_energy(k)) for k in ENERGY_BASES},
        accumulated_cost={k: cs(run.accumulated_cost(k)) for k in ENERGY_BASES},
        loss_rate=cs(lost),
        loss_rate_overall=float(per_trial_loss.mean()),
        loss_rate_std_error=float(per_trial_loss.std(ddof=1) / np.sqrt(len(per_trial_loss))),
        saturation_share=share, saturation_flag=bool(share > SATURATION_FLAG),
        excess_variation=float(ev.mean()),
        excess_variation_std_error=float(ev.std(ddof=1) / np.sqrt(len(ev))),
        trials=opt.trials, steps=opt.steps)
