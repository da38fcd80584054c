"""Run the configurations of Section IV: design, Monte Carlo, exact loss-only curves.

For each configuration (:func:`run_configuration`):

1. the P1 design at the initial estimate (:func:`.design.p1_design`; infeasible -> the
   least-violating point, flagged) and the loss-aware baseline at the same split;
2. both simulated with :func:`csc_analysis.simulate.closed_loop.simulate_closed_loop` under
   the same draws (common random numbers), 500 x 1000 by default;
3. the exact expected curves of the loss-only model (no quantisation, no delay) for the same
   gains and loss (:func:`csc_analysis.simulate.moments.expected_curves`), shown beside the
   Monte Carlo.

:func:`run_experiments` runs every configuration, storing each finished one
(:class:`.store.ResultStore`) so that an interrupted run resumes without recomputing.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InvalidArgumentError
from ..model.design import P1Problem, join_decision
from ..scenario import Scenario
from ..simulate.closed_loop import (
    ClosedLoopSummary,
    Draws,
    LoopDesign,
    SimulationOptions,
    simulate_closed_loop,
    summarize,
)
from ..simulate.moments import expected_curves
from ..validation import check_positive_int
from .configs import EXPERIMENTS, Configuration, configurations
from .design import ControllerDesign, baseline_design, p1_design
from .store import ResultStore, result_key, summary_from_arrays, summary_to_arrays


@dataclass(frozen=True)
class ReproduceOptions:
    """Protocol of ``csc reproduce`` (MODEL.md section 3 defaults).

    trials, steps, seed : Monte Carlo (seed also keys each trial's stream).
    optimizer, design_seed, variant : how P1 is solved (``improved`` DE, seed, closed forms).
    resolve_every : 0 = P1 once at the initial estimate; k > 0 re-solves every k steps,
    batched over trials and warm-started (slow: a DE solve per trial and re-solve).
    baseline : also simulate the loss-aware LQ baseline.
    """

    trials: int = 500
    steps: int = 1000
    seed: int = 20230101
    optimizer: str = "improved"
    design_seed: int = 0
    variant: str = "derived"
    resolve_every: int = 0
    baseline: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "trials", check_positive_int("trials", self.trials))
        if self.trials < 2:
            raise InvalidArgumentError(f"trials must be >= 2 (a confidence band needs two), "
                                       f"got {self.trials}")
        object.__setattr__(self, "steps", check_positive_int("steps", self.steps))

    def simulation(self) -> SimulationOptions:
        return SimulationOptions(trials=self.trials, steps=self.steps, seed=self.seed,
                                 resolve_every=self.resolve_every)


#: ``--fast``: same code path, fewer trials and steps (the claims' windows t = 250, 500 fit).
FAST = ReproduceOptions(trials=50, steps=600)


@dataclass(frozen=True, eq=False)
class ExactCurves:
    """Exact loss-only curves (``kind = "exact"``): state distance (steps+1), delivered
    accumulated energy and cost (steps), and the exact mean-square rate."""

    state_distance: np.ndarray
    accumulated_energy: np.ndarray
    accumulated_cost: np.ndarray
    mean_square_rate: float
    kind: str = "exact"


@dataclass(frozen=True, eq=False)
class ConfigResult:
    """Everything one configuration produced; ``designs``/``summaries``/``exact`` are keyed
    ``"p1"`` and (if available) ``"baseline"``."""

    slug: str
    experiment: str
    value: float
    label: str
    designs: dict[str, ControllerDesign]
    summaries: dict[str, ClosedLoopSummary]
    exact: dict[str, ExactCurves]
    seconds: float
    recomputed: bool = True

    def to_store(self) -> tuple[dict, dict]:
        arrays: dict = {}
        meta: dict = {"slug": self.slug, "experiment": self.experiment, "value": self.value,
                      "label": self.label, "seconds": self.seconds, "designs": {},
                      "summaries": {}, "exact": {}}
        for name, d in self.designs.items():
            meta["designs"][name] = d.to_dict()
        for name, s in self.summaries.items():
            a, sc = summary_to_arrays(name, s)
            arrays.update(a)
            meta["summaries"][name] = sc
        for name, e in self.exact.items():
            arrays[f"{name}.exact.state_distance"] = e.state_distance
            arrays[f"{name}.exact.accumulated_energy"] = e.accumulated_energy
            arrays[f"{name}.exact.accumulated_cost"] = e.accumulated_cost
            meta["exact"][name] = e.mean_square_rate
        return arrays, meta

    @classmethod
    def from_store(cls, arrays: dict, meta: dict) -> ConfigResult:
        exact = {n: ExactCurves(arrays[f"{n}.exact.state_distance"],
                                arrays[f"{n}.exact.accumulated_energy"],
                                arrays[f"{n}.exact.accumulated_cost"], rate)
                 for n, rate in meta["exact"].items()}
        return cls(slug=meta["slug"], experiment=meta["experiment"], value=meta["value"],
                   label=meta["label"],
                   designs={n: ControllerDesign.from_dict(d) for n, d in meta["designs"].items()},
                   summaries={n: summary_from_arrays(n, arrays, sc)
                              for n, sc in meta["summaries"].items()},
                   exact=exact, seconds=meta["seconds"], recomputed=False)


def p1_redesigner(scenario: Scenario, options: ReproduceOptions):
    """The re-solve hook: P1 at every trial's current estimate, batched and warm-started."""
    from ..optimize import solve_p1_batch

    def redesign(step: int, estimates: np.ndarray, current: LoopDesign) -> LoopDesign:
        b = estimates.shape[0]
        problem = P1Problem.from_scenarios([scenario] * b, options.variant, estimates)
        gain = np.broadcast_to(current.gain, (b, *np.shape(current.gain)[-2:]))
        w_u = np.broadcast_to(current.w_u, (b,))
        w_d = np.broadcast_to(current.w_d, (b,))
        res = solve_p1_batch(problem, optimizer=options.optimizer, settings=scenario.de,
                             seeds=options.design_seed + step,
                             initial=join_decision(gain, w_u, w_d))
        return LoopDesign.from_bandwidth(scenario, np.stack([r.gain for r in res]),
                                         np.array([r.w_u for r in res]),
                                         np.array([r.w_d for r in res]), options.variant)

    return redesign


def run_configuration(config: Configuration, options: ReproduceOptions) -> ConfigResult:
    """Design, simulate (common random numbers) and compute the exact loss-only curves."""
    t0 = time.perf_counter()
    sc = config.scenario
    designs = {"p1": p1_design(sc, optimizer=options.optimizer, seed=options.design_seed,
                               variant=options.variant)}
    if options.baseline:
        base = baseline_design(sc, designs["p1"], options.variant)
        if base is not None:
            designs["baseline"] = base
    sim = options.simulation()
    draws = Draws.generate(sim.seed, sim.trials, sim.steps, sim.first_trial)
    hook = p1_redesigner(sc, options) if options.resolve_every else None
    summaries, exact = {}, {}
    pl, w = sc.plant, sc.weights
    for name, d in designs.items():
        run = simulate_closed_loop(sc, d.loop(), sim, draws=draws,
                                   redesign=hook if name == "p1" else None)
        summaries[name] = summarize(run)
        ex = expected_curves(pl.a_tilde, pl.b_tilde, d.gain, d.loop_loss,
                             sc.control.initial_state, sim.steps, w.q, w.r)
        exact[name] = ExactCurves(ex.state_distance, ex.accumulated_energy["delivered"],
                                  ex.accumulated_cost["delivered"], ex.mean_square_rate)
    return ConfigResult(slug=config.slug, experiment=config.experiment.name, value=config.value,
                        label=config.label, designs=designs, summaries=summaries, exact=exact,
                        seconds=time.perf_counter() - t0)


@dataclass(frozen=True, eq=False)
class Reproduction:
    """All configurations' results, and which were computed now or reused from the store."""

    results: list[ConfigResult]
    options: ReproduceOptions
    computed: list[str] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)

    def get(self, experiment: str, value: float) -> ConfigResult | None:
        for r in self.results:
            if r.experiment == experiment and np.isclose(r.value, value):
                return r
        return None


def _progress(items, enabled: bool):
    if not enabled:
        return items
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency; plain lines otherwise
        return items
    return tqdm(items, desc="csc reproduce", unit="config", file=sys.stderr)


def run_experiments(out_dir: str | Path, options: ReproduceOptions | None = None, *,
                    base: Scenario | None = None, configs: list[Configuration] | None = None,
                    progress: bool = False,
                    on_result: Callable[[ConfigResult], None] | None = None) -> Reproduction:
    """Run (or resume) every configuration, persisting each one as it finishes.

    A configuration whose stored key (scenario, options, package version) matches is loaded,
    not recomputed; configurations with the same scenario (the base point D_c,max = 0.1 s,
    rho = 0.999, r = 6 appears in all three experiments) are computed once per run.
    """
    options = ReproduceOptions() if options is None else options
    configs = configurations(base, EXPERIMENTS) if configs is None else configs
    store = ResultStore(Path(out_dir) / "results")
    opt_dict = dataclasses.asdict(options)
    results, computed, reused = [], [], []
    done: dict[str, ConfigResult] = {}  # the three experiments share their base point
    for cfg in _progress(configs, progress):
        key = result_key(cfg.scenario.to_dict(), opt_dict)
        stored = store.load(cfg.slug, key)
        if stored is not None:
            res = ConfigResult.from_store(*stored)
            reused.append(cfg.slug)
        else:
            if key in done:
                res = dataclasses.replace(done[key], slug=cfg.slug,
                                          experiment=cfg.experiment.name, value=cfg.value,
                                          label=cfg.label)
            else:
                res = run_configuration(cfg, options)
            store.save(cfg.slug, key, *res.to_store())
            computed.append(cfg.slug)
        done[key] = res
        results.append(res)
        if on_result is not None:
            on_result(res)
    return Reproduction(results=results, options=options, computed=computed, reused=reused)
