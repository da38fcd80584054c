r"""Where a converging design ends up: the stationary second moment quantization leaves behind.

The loop of :mod:`.closed_loop` (Fig. ``ControlScheme``) at step t, with the quantization
error ``e_t = X^_t - X_t`` (``estiErrorAtT``), the delivered entry tau of the command
sequence (``estiStateFunc``: ``U = K A_K^tau X^_t``, ``A_K = A~ + (1 - eps_c) B~ K``) and
eta_t = 1 if the command arrives (``epsilon_cResult``), is (``StateFunc``)

.. math::

    X_{t+1} = \tilde A X_t + \eta_t \tilde B G_{\tau_t} (X_t + e_t),
    \qquad G_\tau = K A_K^\tau .

Modelling assumptions (each is what makes the floor exact; where the simulated loop departs
from them is said below):

1. **White quantization noise.** ``e_t`` has zero mean and covariance
   ``Sigma_e = diag(h_i^2 / 12)``, ``h_i = (X_U,i - X_L,i) / 2^r`` (the cell, uniform on it:
   ``varianceE0``, ``Tr Sigma_e = E[e_0'e_0]``), independent across components and steps and
   independent of the state and of the network.
2. **No saturation**: the state stays in the box [X_L, X_U] (otherwise the error is not
   bounded by the cell).
3. **i.i.d. network**: (eta_t, tau_t) are independent across steps and of X_t, with
   ``P(eta = 0) = P(D_c > D_c,max)`` and ``P(eta = 1, tau = j) = P(j T_d <= D_c < (j+1) T_d,
   D_c <= D_c,max)`` (the last entry N-1 taking the rest), ``D_c = D_u + D_d`` with
   ``D_i ~ Exp(mu_i)`` (``singleQueueDelay``). With D_c,max <= T_d (every experiment of the
   paper) the delivered entry is tau = 0 with probability 1 and only the loss eps matters.

Then ``E[X_t e_t'] = 0`` and the cross terms vanish, and ``S_t = E[X_t X_t']`` obeys

.. math::

    S_{t+1} = \mathcal T_K(S_t) + W,\qquad
    \mathcal T_K(S) = \epsilon \tilde A S \tilde A'
        + \sum_\tau p_\tau (\tilde A + \tilde B G_\tau) S (\tilde A + \tilde B G_\tau)',\qquad
    W = \sum_\tau p_\tau \tilde B G_\tau \Sigma_e G_\tau' \tilde B',

with ``eps = 1 - sum_tau p_tau`` (for tau = 0 only this is the operator ``T_K`` of
:mod:`csc_analysis.bounds.mean_square`). When the loop is mean-square stable (spectral
radius r(T_K) < 1) S_t converges, from any X_0, to the unique solution of the Stein
equation ``S = T_K(S) + W`` (solved exactly here as ``vec S = (I - T_K)^{-1} vec W``): the
**floor**. It is reported as ``E[X'QX] = Tr(Q S)`` [state units^2 of X'QX], which is the
stationary mean of the state distance X_t'QX_t that :func:`.closed_loop.simulate_closed_loop`
records, beside ``E[X'X] = Tr S``, the stationary energy per step (delivered:
``sum_tau p_tau Tr(G_tau'RG_tau (S + Sigma_e))``; commanded: ``Tr(K'RK (S + Sigma_e))``,
both on X^ = X + e) and their sum with the state distance, the slope of the accumulated cost.
A gain that is not mean-square stable has no stationary moment: every floor value is +inf
and ``reason`` says why.

What the floor is exact for, and the simulated loop. Assumptions 2 and 3 hold in the
simulator whenever nothing saturates. Assumption 1 holds *exactly* for the simulator's
``dither`` option (subtractive dither, :class:`.closed_loop.SimulationOptions`): its tail
average agrees with the floor within its confidence interval (tested). The paper's loop
quantizes deterministically: e_t is a function of X_t. The floor is then the usual
high-resolution approximation, good when the stationary state spreads over many cells and
biased when it sits within a few: at Table II (r = 6, a symmetric box, so X = 0 is a cell
boundary and the nearest reconstructions are +-h/2) a converged loop lives in the cells next
to 0 (the position's spread is under a tenth of a cell for the loss-aware LQ gain), where
|e_i| is close to h_i/2 rather than uniform (E[e_i^2] = 2.4, 1.1, 1.7 x h_i^2/12) and e is
correlated with X (0.69 for the position), so both W and the cross terms the floor sets to
zero are off, and the simulated tail lies above the floor
(:mod:`csc_analysis.experiments.side_by_side` reports the two beside each other; measured:
the tail 4-35 % above the floor at Table II and at r = 4, ``benchmarks/README.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DimensionError, InvalidArgumentError
from ..model.queues import _packet_loss_derived
from ..model.sensing import check_gain
from ..validation import check_positive, check_positive_int, check_probability

#: what ``kind = "exact"`` of a floor refers to (assumptions 1-3 of the module)
EXACT_FOR = ("the loop with white quantization noise, uniform on the cell and independent of "
             "the state (the simulator's dither option), no saturation, i.i.d. delays; an "
             "approximation for the paper's deterministic quantizer")
#: below this, 1 - r(T_K) is treated as 0: the Stein equation has no PSD solution worth trusting
STABILITY_MARGIN = 1e-12


@dataclass(frozen=True, eq=False)
class QuantizationFloor:
    """The stationary moments of :mod:`.floor` for a batch of designs (``kind = "exact"``
    for the loop ``exact_for`` names: white quantization noise, assumptions 1-3 of the module).

    Arrays carry the batch shape ``...`` of the gains:

    * ``state_distance`` (...): ``E[X'QX] = Tr(Q S)`` [state units^2 of X'QX], the
      stationary mean of the simulator's state distance; +inf where not mean-square stable.
    * ``mean_square`` (...): ``E[X'X] = Tr S`` [state units^2].
    * ``second_moment`` (..., n, n): S, the solution of ``S = T_K(S) + W`` (+inf where
      unstable).
    * ``energy``: ``{"delivered", "commanded"}`` -> (...) stationary ``E[U'RU]`` per step [1].
    * ``cost_rate``: ``{"delivered", "commanded"}`` -> (...) ``E[X'QX + U'RU]`` per step,
      the slope of the accumulated cost [1 per step].
    * ``rate`` (...): r(T_K), the exact mean-square rate of this loop [1 per step].
    * ``stable`` (...): r(T_K) < 1.
    * ``reason`` (...): "" where stable, else why there is no floor (object array of str).
    * ``noise_covariance`` (n, n) (per design, (..., n, n), from :func:`design_floors`):
      Sigma_e [state units^2]; ``forcing`` (..., n, n): W.
    * ``delivery`` (..., N): ``P(eta = 1, tau = j)``; the loss is ``1 - delivery.sum(-1)``.
    """

    state_distance: np.ndarray
    mean_square: np.ndarray
    second_moment: np.ndarray
    energy: dict[str, np.ndarray]
    cost_rate: dict[str, np.ndarray]
    rate: np.ndarray
    stable: np.ndarray
    reason: np.ndarray
    noise_covariance: np.ndarray
    forcing: np.ndarray
    delivery: np.ndarray
    kind: str = "exact"
    exact_for: str = EXACT_FOR


def quantization_noise_covariance(box_lower, box_upper, bits) -> np.ndarray:
    """``Sigma_e = diag(h_i^2 / 12)``, ``h_i = (X_U,i - X_L,i) / 2^r`` [state units^2].

    The covariance of an error uniform on the cell, independent across components
    (``estiErrorAtT``); its trace is ``E[e_0'e_0]`` of ``varianceE0``
    (:func:`csc_analysis.model.sensing.quantization_error_power`).
    """
    from ..model.sensing import check_bits, check_box

    lo, hi = check_box(box_lower, box_upper)
    r = float(check_bits(bits))
    return np.diag(((hi - lo) / 2.0**r) ** 2 / 12.0)


def delivery_probabilities(d_max_s, sample_time_s, horizon: int, mu_u=None, mu_d=None,
                           loss=None, compensate_delay: bool = True) -> np.ndarray:
    """``P(eta = 1, tau = j)`` for j = 0..N-1, shape (..., N) (assumption 3 of the module).

    With ``mu_u``, ``mu_d`` [1/s] (arrays broadcasting with ``d_max_s``) the delays are
    Exp(mu_i) and the entry delivered is ``min(floor(D_c / T_d), N - 1)`` for
    ``D_c <= D_c,max`` (``delay_index`` of the simulator), the loss ``P(D_c > D_c,max)``
    (Theorem 2, ``epsilon_cResult``). Without them, ``loss`` (eps) is the loss and every
    delivered command is entry 0, which is the simulated loop only when D_c,max <= T_d or
    ``compensate_delay`` is False (else :class:`~csc_analysis.errors.InvalidArgumentError`).
    """
    d = check_positive("d_max_s", d_max_s, "s")
    t_d = float(check_positive("sample_time_s", sample_time_s, "s"))
    horizon = check_positive_int("horizon", horizon)
    if mu_u is None or mu_d is None:
        if mu_u is not None or mu_d is not None:
            raise InvalidArgumentError("mu_u and mu_d must be given together, got one of them")
        if loss is None:
            raise InvalidArgumentError("loss is required when mu_u, mu_d are not given")
        if compensate_delay and np.any(d > t_d):
            raise InvalidArgumentError(
                f"with D_c,max = {float(np.max(d)):g} s > T_d = {t_d:g} s delivered commands "
                "use entries tau > 0 whose probabilities depend on the delays: give mu_u and "
                "mu_d [1/s]")
        eps = check_probability("loss", loss)
        out = np.zeros((*np.broadcast_shapes(eps.shape, d.shape), horizon))
        out[..., 0] = 1.0 - eps
        return out
    mu_u = check_positive("mu_u", mu_u, "1/s")
    mu_d = check_positive("mu_d", mu_d, "1/s")
    return _delivery(d, t_d, horizon, mu_u, mu_d, compensate_delay)


def _delivery(d, t_d, horizon, mu_u, mu_d, compensate_delay):
    mu_u, mu_d, d = np.broadcast_arrays(mu_u, mu_d, d)
    out = np.zeros((*mu_u.shape, horizon))
    survival = lambda x: _packet_loss_derived(mu_u, mu_d, x)  # noqa: E731  P(D_c > x)
    if not compensate_delay:
        out[..., 0] = 1.0 - survival(d)
        return out
    for j in range(horizon):  # N (= 10) entries at most
        start = j * t_d
        end = d if j == horizon - 1 else np.minimum((j + 1) * t_d, d)
        out[..., j] = np.where(start < d, survival(np.minimum(start, d)) - survival(end), 0.0)
    return out


def _check_inputs(scenario, gain, loss):
    a_t, b_t = scenario.plant.a_tilde, scenario.plant.b_tilde
    k = check_gain(gain, b_t.shape[1], a_t.shape[0])
    eps = check_probability("loss", loss)
    try:
        batch = np.broadcast_shapes(k.shape[:-2], eps.shape)
    except ValueError as exc:
        raise DimensionError(f"loss: shape {eps.shape} does not broadcast with the batch shape "
                             f"{k.shape[:-2]} of gain") from exc
    return k, eps, batch


def _modes(a_t, b_t, k, eps, p):
    """``G_tau = K A_K^tau`` (..., N, m, n) for the entries with p_tau > 0 anywhere."""
    used = int(np.max(np.nonzero(np.any(p.reshape(-1, p.shape[-1]) > 0, axis=0))[0],
                      initial=0)) + 1
    a_k = a_t + (1.0 - eps)[..., None, None] * np.einsum("ij,...jk->...ik", b_t, k)
    gains, power = [], np.broadcast_to(np.eye(a_t.shape[0]), a_k.shape)
    for _ in range(used):  # at most N matrix products, batched over designs
        gains.append(k @ power)
        power = power @ a_k
    return np.stack(np.broadcast_arrays(*gains), axis=-3), p[..., :used]


def _operator_and_forcing(a_t, b_t, g, p, sigma):
    """T (..., n^2, n^2) on row-major vec(S), and W (..., n, n)."""
    n = a_t.shape[0]
    m_tau = a_t + np.einsum("ij,...tjk->...tik", b_t, g)  # A~ + B~ G_tau
    lost = 1.0 - p.sum(axis=-1)
    kron_m = np.einsum("...tij,...tkl->...tikjl", m_tau, m_tau).reshape(
        (*m_tau.shape[:-2], n * n, n * n))
    t_op = (lost[..., None, None] * np.kron(a_t, a_t)
            + np.einsum("...t,...tij->...ij", p, kron_m))
    bg = np.einsum("ij,...tjk->...tik", b_t, g)
    w = np.einsum("...t,...tij,...jk,...tlk->...il", p, bg, sigma, bg)
    return t_op, w


def quantization_floor(scenario, gain, loss, *, mu_u=None, mu_d=None,
                       compensate_delay: bool = True) -> QuantizationFloor:
    """The floor of the module docstring for a batch of static gains (``kind = "exact"``).

    Parameters
    ----------
    scenario : :class:`~csc_analysis.scenario.Scenario` (A~, B~, Q, R, the box and r, N,
        D_c,max and T_d [s]).
    gain : K, shape (m, n) or (..., m, n) (U = K X).
    loss : eps_c of ``A_K`` (``estiStateFunc``), in [0, 1], broadcasting with the batch of
        ``gain``; without ``mu_u``, ``mu_d`` it is also the loss of the loop (entry 0 only,
        :func:`delivery_probabilities`).
    mu_u, mu_d : delay rates [1/s] (as :class:`.closed_loop.LoopDesign` carries them); then
        the loss and the delivered entries come from the delays, as in the simulator.
    compensate_delay : as :class:`.closed_loop.SimulationOptions` (False: always entry 0).

    Returns
    -------
    :class:`QuantizationFloor` with the batch shape of ``gain`` and ``loss``.
    """
    k, eps, p, sigma = _loop_inputs(scenario, gain, loss, mu_u, mu_d, compensate_delay)
    pl, w = scenario.plant, scenario.weights
    return _floor(pl.a_tilde, pl.b_tilde, w.q, w.r, k, eps, p, sigma)


def _loop_inputs(scenario, gain, loss, mu_u, mu_d, compensate_delay):
    """The checked gains, losses and delivery probabilities broadcast to one batch shape,
    and the quantization noise covariance (shared by :func:`quantization_floor` and
    :func:`noise_model_curves`)."""
    k, eps, batch = _check_inputs(scenario, gain, loss)
    sens, ctrl = scenario.sensing, scenario.control
    p = delivery_probabilities(scenario.network.d_max_s, scenario.plant.sample_time_s,
                               ctrl.horizon, mu_u, mu_d, eps, compensate_delay)
    try:
        batch = np.broadcast_shapes(batch, p.shape[:-1])
    except ValueError as exc:
        raise DimensionError(f"mu_u, mu_d: shape {p.shape[:-1]} does not broadcast with the "
                             f"batch shape {batch} of gain and loss") from exc
    sigma = quantization_noise_covariance(sens.box_lower, sens.box_upper, sens.bits)
    return (np.broadcast_to(k, (*batch, *k.shape[-2:])), np.broadcast_to(eps, batch),
            np.broadcast_to(p, (*batch, p.shape[-1])), sigma)


def _floor(a_t, b_t, q, r, k, eps, p, sigma) -> QuantizationFloor:
    """The kernel: gains k (..., m, n), eps (...), p (..., N), sigma (n, n) or (..., n, n)."""
    n = a_t.shape[0]
    g, p_used = _modes(a_t, b_t, k, eps, p)
    t_op, w = _operator_and_forcing(a_t, b_t, g, p_used, sigma)
    rate = np.max(np.abs(np.linalg.eigvals(t_op)), axis=-1)
    stable = rate < 1.0 - STABILITY_MARGIN
    eye = np.eye(n * n)
    safe = np.where(stable[..., None, None], eye - t_op, eye)  # solve only the stable ones
    s = np.linalg.solve(safe, w.reshape((*w.shape[:-2], n * n, 1))).reshape(w.shape)
    s = 0.5 * (s + np.swapaxes(s, -1, -2))
    s = np.where(stable[..., None, None], s, np.inf)
    x_hat = s + sigma  # E[X^X^'] = S + Sigma_e (assumption 1)
    grg = np.einsum("...tji,jk,...tkl->...til", g, r, g)
    delivered = np.einsum("...t,...tij,...ji->...", p_used, grg, x_hat)
    commanded = np.einsum("...ij,...ji->...", grg[..., 0, :, :], x_hat)
    dist = np.einsum("ij,...ji->...", q, s)
    energy = {"delivered": np.where(stable, delivered, np.inf),
              "commanded": np.where(stable, commanded, np.inf)}
    reason = np.full(stable.shape, "", dtype=object)
    for idx in np.ndindex(stable.shape):
        if not stable[idx]:
            reason[idx] = (f"not mean-square stable: r(T_K) = {float(rate[idx]):.6g} >= 1, "
                           "no stationary second moment")
    return QuantizationFloor(
        state_distance=np.where(stable, dist, np.inf),
        mean_square=np.where(stable, np.trace(s, axis1=-2, axis2=-1), np.inf),
        second_moment=s, energy=energy,
        cost_rate={key: np.where(stable, dist + v, np.inf) for key, v in energy.items()},
        rate=rate, stable=stable, reason=reason, noise_covariance=sigma, forcing=w,
        delivery=p)


def floor_of_loop(scenario, design, compensate_delay: bool = True) -> QuantizationFloor:
    """The floor of a :class:`.closed_loop.LoopDesign` (gain, mu_u, mu_d, eps_c of A_K), the
    loop :func:`.closed_loop.simulate_closed_loop` runs with that design."""
    return quantization_floor(scenario, design.gain, design.packet_loss, mu_u=design.mu_u,
                              mu_d=design.mu_d, compensate_delay=compensate_delay)


def design_floors(problem, gains, w_u, w_d, compensate_delay: bool = True
                  ) -> QuantizationFloor:
    """The floor of every design of a batch of P1 instances (the sweep's layout).

    Parameters
    ----------
    problem : :class:`~csc_analysis.model.design.P1Problem` (I instances: per-instance box,
        r, D_c,max and links; shared plant, Q, R, N, T_d).
    gains : K, shape (I, P, m, n); w_u, w_d : W_u, W_d [Hz], shape (I, P).
    compensate_delay : as :class:`.closed_loop.SimulationOptions`.

    Returns
    -------
    :class:`QuantizationFloor` of shape (I, P). mu_u, mu_d and eps_c come from
    :func:`~csc_analysis.model.design.evaluate_designs` (Theorems 1-2 in the problem's
    variant), as :meth:`.closed_loop.LoopDesign.from_bandwidth` forms them; a design outside
    Theorem 1's domain (no positive service rate) has no floor (+inf, with the reason).
    """
    from ..model.design import evaluate_designs

    ev = evaluate_designs(problem, gains, w_u, w_d)
    k = np.asarray(gains, dtype=float)
    ok = (np.isfinite(ev.mu_u) & np.isfinite(ev.mu_d) & (ev.mu_u > 0) & (ev.mu_d > 0)
          & np.isfinite(ev.packet_loss))
    mu_u = np.where(ok, ev.mu_u, 1.0)
    mu_d = np.where(ok, ev.mu_d, 2.0)
    eps = np.clip(np.where(ok, ev.packet_loss, 1.0), 0.0, 1.0)
    d = np.asarray(problem.d_max_s, dtype=float)[:, None]
    p = _delivery(d, float(problem.sample_time_s), int(problem.horizon), mu_u, mu_d,
                  compensate_delay)
    h = (np.asarray(problem.box_upper, float) - np.asarray(problem.box_lower, float)
         ) / 2.0 ** np.asarray(problem.bits, float)[:, None]
    sigma = (h[:, :, None] * np.eye(problem.n_states) * h[:, None, :] / 12.0)[:, None]
    fl = _floor(problem.a_tilde, problem.b_tilde, problem.q, problem.r, k, eps, p, sigma)
    if ok.all():
        return fl
    bad = ~ok
    fl.reason[bad] = "outside the domain of Theorem 1 (no positive service rate): no loop"
    inf = lambda a: np.where(bad, np.inf, a)  # noqa: E731
    return QuantizationFloor(
        state_distance=inf(fl.state_distance), mean_square=inf(fl.mean_square),
        second_moment=np.where(bad[..., None, None], np.inf, fl.second_moment),
        energy={key: inf(v) for key, v in fl.energy.items()},
        cost_rate={key: inf(v) for key, v in fl.cost_rate.items()}, rate=fl.rate,
        stable=fl.stable & ok, reason=fl.reason, noise_covariance=fl.noise_covariance,
        forcing=fl.forcing, delivery=fl.delivery)


@dataclass(frozen=True, eq=False)
class NoiseModelCurves:
    """Expected curves of the white-noise model from ``S_0 = X_0X_0'`` (``kind = "exact"``
    for the loop with white quantization noise: the dithered loop).

    state_distance (..., steps+1): ``E[X_t'QX_t]``; energy[basis] (..., steps): ``E[U_t'RU_t]``
    (delivered or commanded, as the simulator counts them); accumulated_cost[basis]
    (..., steps): ``sum_{s<=t} E[X_s'QX_s + U_s'RU_s]``. +inf beyond the float64 range.
    """

    state_distance: np.ndarray
    energy: dict[str, np.ndarray]
    accumulated_cost: dict[str, np.ndarray]
    kind: str = "exact"


def noise_model_curves(scenario, gain, loss, steps: int, *, mu_u=None, mu_d=None,
                       compensate_delay: bool = True) -> NoiseModelCurves:
    """The expected curves of the white-noise model step by step, from ``S_0 = X_0X_0'``
    (``S_{t+1} = T_K(S_t) + W``, assumptions 1-3 of the module): how fast a design reaches
    its floor. Arguments as in :func:`quantization_floor`; ``steps`` >= 1.
    """
    k, eps, p, sigma = _loop_inputs(scenario, gain, loss, mu_u, mu_d, compensate_delay)
    a_t, b_t = scenario.plant.a_tilde, scenario.plant.b_tilde
    steps = check_positive_int("steps", steps)
    ctrl, batch = scenario.control, eps.shape
    g, p_used = _modes(a_t, b_t, k, eps, p)
    t_op, w = _operator_and_forcing(a_t, b_t, g, p_used, sigma)
    n = a_t.shape[0]
    grg = np.einsum("...tji,jk,...tkl->...til", g, scenario.weights.r, g)
    weights = {"delivered": np.einsum("...t,...tij->...ij", p_used, grg),
               "commanded": grg[..., 0, :, :]}  # Tr(M (S + Sigma_e)), M symmetric
    x0 = np.asarray(ctrl.initial_state, float)
    v = np.broadcast_to(np.outer(x0, x0).ravel(), (*batch, n * n)).copy()
    wv = w.reshape((*batch, n * n))
    sv = sigma.ravel()
    qv = np.asarray(scenario.weights.q, float).T.ravel()  # Tr(Q S) = vec(Q')'vec(S)
    dist = np.empty((*batch, steps + 1))
    energy = {key: np.empty((*batch, steps)) for key in weights}
    flat = {key: m.reshape((*batch, n * n)) for key, m in weights.items()}
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(steps + 1):  # the recursion is over time; designs are batched
            dist[..., t] = v @ qv
            if t == steps:
                break
            for key, m in flat.items():
                energy[key][..., t] = np.einsum("...i,...i->...", m, v + sv)
            v = np.einsum("...ij,...j->...i", t_op, v) + wv
        acc = {key: np.cumsum(dist[..., :-1] + e, axis=-1) for key, e in energy.items()}
    fix = lambda a: np.where(np.isfinite(a), a, np.inf)  # noqa: E731
    return NoiseModelCurves(state_distance=fix(dist),
                            energy={key: fix(e) for key, e in energy.items()},
                            accumulated_cost={key: fix(a) for key, a in acc.items()})
