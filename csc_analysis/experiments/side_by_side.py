"""Several designs of one scenario simulated side by side, each beside its floor.

:func:`simulate_side_by_side` runs every design (name, gain, W_u, W_d, loss) with the
package's Monte Carlo (:func:`csc_analysis.simulate.closed_loop.simulate_closed_loop`,
500 trials x 1000 steps by default, fewer with ``CSC_FAST``), all under the same random
draws (common random numbers), and puts beside each:

* the floor of :mod:`csc_analysis.simulate.floor` (``kind = "exact"`` for the loop with
  white quantization noise) and the expected state distance of that model step by step;
* the Monte-Carlo tail level: the state distance averaged over the last ``tail_fraction``
  of the steps in each trial, its mean over trials and standard error (trials are
  independent, so the SE accounts for the correlation within a trial);
* how fast it converges: ``settle_step``, the first step at which the Monte-Carlo mean state
  distance is within ``tolerance`` (10 %) of the tail level, and ``model_settle_step``, the
  first step at which the model's expected state distance is within ``tolerance`` of the
  floor; ``fitted_rate``, the per-step rate of a least-squares fit of log(mean state
  distance - tail level) over the transient (:func:`fitted_rate`; log(mean) over every step
  for a loop that does not converge), against the exact mean-square rate r(T_K) of the
  loop, and the same fit on the model's curve (``model_fitted_rate``, excess over the floor).

The figure is :func:`csc_analysis.report.convergence.side_by_side_figure`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import DimensionError, InvalidArgumentError
from ..model.sensing import check_gain
from ..simulate.closed_loop import (
    CurveStats,
    Draws,
    LoopDesign,
    SimulationOptions,
    curve_stats,
    simulate_closed_loop,
)
from ..simulate.floor import floor_of_loop, noise_model_curves
from ..validation import check_in_range, check_positive, check_probability, check_tolerance

#: the protocol of issue 19 (500 trials x 1000 steps) and its CSC_FAST version
FULL = SimulationOptions(trials=500, steps=1000)
FAST = SimulationOptions(trials=60, steps=400)
#: |given loss - loss at (W_u, W_d)| above which a design is refused
LOSS_ATOL = 1e-6
#: the window of the rate fit: the excess over the level above this multiple of the level
FIT_ABOVE = 1.0


def default_options(fast: bool | None = None) -> SimulationOptions:
    """:data:`FULL`, or :data:`FAST` when ``fast`` (None: the environment variable
    ``CSC_FAST`` set and not ``0``)."""
    if fast is None:
        fast = os.environ.get("CSC_FAST", "") not in ("", "0")
    return FAST if fast else FULL


@dataclass(frozen=True, eq=False)
class DesignSpec:
    """One design to simulate: gain K (m, n), W_u, W_d [Hz] and its loss eps_c [1]."""

    name: str
    gain: np.ndarray
    w_u: float
    w_d: float
    loss: float

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InvalidArgumentError(f"design name must be a non-empty string, got "
                                       f"{self.name!r}")
        object.__setattr__(self, "w_u", float(check_positive("w_u", self.w_u, "Hz")))
        object.__setattr__(self, "w_d", float(check_positive("w_d", self.w_d, "Hz")))
        object.__setattr__(self, "loss", float(check_probability("loss", self.loss)))
        object.__setattr__(self, "gain", np.asarray(self.gain, dtype=float))

    @classmethod
    def from_result(cls, name: str, result) -> DesignSpec:
        """The design of a solver result that carries ``gain``, ``w_u``, ``w_d`` and
        ``packet_loss`` (:class:`~csc_analysis.bounds.global_opt.CertifyResult`,
        :class:`~csc_analysis.optimize.p1.DEResult`); a result without a design (gain None:
        infeasible, or no verified incumbent) is refused, naming its status and reason."""
        if getattr(result, "gain", None) is None:
            status = getattr(result, "status", "unknown")
            why = getattr(result, "reason", "") or "no design"
            raise InvalidArgumentError(f"design {name!r}: the result has no design to simulate "
                                       f"(status {status!r}: {why})")
        return cls(name, result.gain, result.w_u, result.w_d, result.packet_loss)


@dataclass(frozen=True, eq=False)
class DesignRun:
    """One design simulated (``kind = "estimate"`` for the Monte Carlo fields).

    state_distance (steps+1) and accumulated_cost (steps, delivered energy): Monte-Carlo
    :class:`~csc_analysis.simulate.closed_loop.CurveStats`. model_state_distance (steps+1),
    model_accumulated_cost (steps): the white-noise model's expected curves (exact for the
    dithered loop), model_fitted_rate: :func:`fitted_rate` of the former (the same fit on the
    model, so that a fitted rate off the exact one is seen to be the fit's window). floor,
    floor_cost_rate: E[X'QX] and E[X'QX + U'RU] per step at the floor (+inf without one,
    ``floor_reason`` says why). tail_mean, tail_std_error: the Monte-Carlo tail level.
    rate: r(T_K), exact. fitted_rate, settle_step, model_settle_step: module docstring
    (None / NaN where undefined). saturation_share: share of quantizer samples saturated.
    """

    spec: DesignSpec
    loop: LoopDesign
    state_distance: CurveStats
    accumulated_cost: CurveStats
    model_state_distance: np.ndarray
    model_accumulated_cost: np.ndarray
    floor: float
    floor_cost_rate: float
    floor_reason: str
    tail_mean: float
    tail_std_error: float
    rate: float
    fitted_rate: float
    model_fitted_rate: float
    settle_step: int | None
    model_settle_step: int | None
    saturation_share: float
    kind: str = "estimate"

    @property
    def converges(self) -> bool:
        """The loop is mean-square stable (it has a floor)."""
        return bool(np.isfinite(self.floor))

    @property
    def tail_over_floor(self) -> float:
        """Monte-Carlo tail level / floor (NaN without a floor)."""
        return self.tail_mean / self.floor if self.converges else float("nan")

    def to_dict(self) -> dict:
        """The scalars (JSON-ready through :mod:`csc_analysis.jsonutil`)."""
        return {"name": self.spec.name, "gain": self.spec.gain.tolist(), "w_u": self.spec.w_u,
                "w_d": self.spec.w_d, "loss": self.spec.loss, "rate": self.rate,
                "floor": self.floor, "floor_cost_rate": self.floor_cost_rate,
                "floor_reason": self.floor_reason, "tail_mean": self.tail_mean,
                "tail_std_error": self.tail_std_error, "fitted_rate": self.fitted_rate,
                "model_fitted_rate": self.model_fitted_rate,
                "settle_step": self.settle_step, "model_settle_step": self.model_settle_step,
                "saturation_share": self.saturation_share}


@dataclass(frozen=True, eq=False)
class SideBySide:
    """Every design's :class:`DesignRun`, with the protocol (``kind = "estimate"``);
    ``point`` names the scenario's rho, D_c,max and r."""

    runs: list[DesignRun]
    options: SimulationOptions
    tail_start: int
    tolerance: float
    scenario_name: str
    point: str = ""
    kind: str = "estimate"

    def __getitem__(self, name: str) -> DesignRun:
        for r in self.runs:
            if r.spec.name == name:
                return r
        raise KeyError(name)


def _as_spec(d) -> DesignSpec:
    if isinstance(d, DesignSpec):
        return d
    if isinstance(d, dict):
        return DesignSpec(**d)
    if isinstance(d, tuple | list) and len(d) == 5:
        return DesignSpec(*d)
    raise InvalidArgumentError(f"designs: each design must be a DesignSpec, a dict or a tuple "
                               f"(name, gain, w_u, w_d, loss), got {d!r}")


def first_within(curve, level: float, tolerance: float) -> int | None:
    """First index t with ``|curve_t - level| <= tolerance * level`` (None if none, or if the
    level is not a positive finite number)."""
    c = np.asarray(curve, dtype=float)
    if not (np.isfinite(level) and level > 0):
        return None
    hit = np.flatnonzero(np.abs(c - level) <= tolerance * level)
    return int(hit[0]) if hit.size else None


def fitted_rate(mean_curve, level: float, above: float = FIT_ABOVE) -> float:
    """The per-step rate of the transient: ``exp(slope)`` of a least-squares line through
    ``log(mean_t - level)`` from the curve's peak to the last step before the excess
    ``mean_t - level`` first drops to ``above * level`` or below (where the Monte-Carlo
    noise of the level is still negligible). Where the level is not a positive finite number
    (a loop without a floor), through ``log(mean_t)`` over every step. NaN with fewer than
    three steps in the window."""
    m = np.asarray(mean_curve, dtype=float)
    t = np.arange(m.shape[0])
    if np.isfinite(level) and level > 0:
        start = int(np.nanargmax(np.where(np.isfinite(m), m, -np.inf)))
        excess = m - level
        below = np.flatnonzero((t >= start) & ~(excess > above * level))
        stop = int(below[0]) if below.size else m.shape[0]
        window, y = t[start:stop], excess[start:stop]
    else:
        ok = np.isfinite(m) & (m > 0)
        window, y = t[ok], m[ok]
    if window.size < 3:
        return float("nan")
    return float(np.exp(np.polyfit(window, np.log(y), 1)[0]))


def simulate_side_by_side(scenario, designs: Sequence, options: SimulationOptions | None = None,
                          *, tail_fraction: float = 0.2, tolerance: float = 0.1,
                          variant: str = "derived") -> SideBySide:
    """Simulate several designs of one scenario side by side (module docstring).

    Parameters
    ----------
    scenario : :class:`~csc_analysis.scenario.Scenario`.
    designs : sequence of :class:`DesignSpec` (or dicts, or tuples of name, gain, W_u, W_d
        and loss), names distinct; the loss must be the loss at (W_u, W_d) within
        :data:`LOSS_ATOL` (Theorems 1-2 in ``variant``), the one the simulated loop runs at.
    options : Monte-Carlo protocol (default :func:`default_options`); the same draws serve
        every design.
    tail_fraction : share of the last steps averaged for the tail level, in (0, 1).
    tolerance : relative distance of ``settle_step`` and ``model_settle_step``, in (0, 1).
    variant : closed forms of Theorem 1 for the delay rates (as the design used).
    """
    specs = [_as_spec(d) for d in designs]
    if not specs:
        raise InvalidArgumentError("designs must hold at least one design, got none")
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise InvalidArgumentError(f"designs: names must be distinct, got {names}")
    tail_fraction = float(check_in_range("tail_fraction", tail_fraction, 0.0, 1.0,
                                         low_open=True, high_open=True))
    tolerance = check_tolerance("tolerance", tolerance)
    opt = default_options() if options is None else options
    if not opt.quantize:
        raise InvalidArgumentError("options.quantize must be True: the floor is what the "
                                   "quantizer leaves (without it every stable loop goes to 0), "
                                   "got quantize = False")
    if opt.trials < 2:
        raise InvalidArgumentError(f"options.trials must be >= 2 (a standard error needs two), "
                                   f"got {opt.trials}")
    m, n = scenario.plant.n_inputs, scenario.plant.n_states
    loops = []
    for s in specs:
        try:
            k = check_gain(s.gain, m, n)
        except DimensionError as exc:
            raise DimensionError(f"design {s.name!r}: {exc}") from exc
        if k.shape != (m, n):
            raise DimensionError(f"design {s.name!r}: gain: expected shape {(m, n)} but found "
                                 f"{k.shape}")
        loop = LoopDesign.from_bandwidth(scenario, k, s.w_u, s.w_d, variant)
        eps = float(loop.packet_loss)
        if abs(eps - s.loss) > LOSS_ATOL:
            raise InvalidArgumentError(
                f"design {s.name!r}: loss must be the loss at W_u = {s.w_u:g} Hz, W_d = "
                f"{s.w_d:g} Hz ({eps:.9g}, Theorems 1-2, variant {variant!r}) within "
                f"{LOSS_ATOL:g}, got {s.loss:.9g}")
        loops.append(loop)
    draws = Draws.generate(opt.seed, opt.trials, opt.steps, opt.first_trial)
    if opt.dither:
        draws = draws.dithered(opt.seed, n, opt.first_trial)
    steps = opt.steps
    tail_start = min(int(np.floor((1.0 - tail_fraction) * (steps + 1))), steps)
    runs = []
    for s, loop in zip(specs, loops, strict=True):
        run = simulate_closed_loop(scenario, loop, opt, draws=draws)
        fl = floor_of_loop(scenario, loop, opt.compensate_delay)
        floor = float(fl.state_distance)
        model = noise_model_curves(scenario, loop.gain, loop.packet_loss, steps,
                                   mu_u=loop.mu_u, mu_d=loop.mu_d,
                                   compensate_delay=opt.compensate_delay)
        dist = curve_stats(run.state_distance, opt.confidence, opt.upper_quantile)
        tail = run.state_distance[:, tail_start:].mean(axis=1)
        tail_mean = float(tail.mean())
        runs.append(DesignRun(
            spec=s, loop=loop, state_distance=dist,
            accumulated_cost=curve_stats(run.accumulated_cost("delivered"), opt.confidence,
                                         opt.upper_quantile),
            model_state_distance=model.state_distance,
            model_accumulated_cost=model.accumulated_cost["delivered"], floor=floor,
            floor_cost_rate=float(fl.cost_rate["delivered"]),
            floor_reason=str(fl.reason[()]),
            tail_mean=tail_mean, tail_std_error=float(tail.std(ddof=1) / np.sqrt(tail.size)),
            rate=float(fl.rate),
            fitted_rate=fitted_rate(dist.mean, tail_mean if np.isfinite(floor) else np.inf),
            model_fitted_rate=fitted_rate(model.state_distance, floor),
            settle_step=(first_within(dist.mean, tail_mean, tolerance)
                         if np.isfinite(floor) else None),
            model_settle_step=first_within(model.state_distance, floor, tolerance),
            saturation_share=run.saturation_share))
    point = (f"rho = {scenario.control.rho:g}, D_c,max = {scenario.network.d_max_s:g} s, "
             f"r = {scenario.sensing.bits}")
    return SideBySide(runs=runs, options=opt, tail_start=tail_start, tolerance=tolerance,
                      scenario_name=scenario.name, point=point)
