"""Solve P1 (``P1``) with Algorithm 1 (``Algorithm of DE``): as printed, improved, or scipy.

P1 is a client of the generic core :func:`~csc_analysis.optimize.de.de_minimize`: the cost is
``J`` (``ControlCost``) and the violation is the scaled sum of positive residuals, both from
:func:`csc_analysis.model.design.evaluate_decisions`, over the box of
:meth:`~csc_analysis.model.design.P1Problem.decision_bounds`.

Optimizers (:data:`OPTIMIZERS`):

``"paper"``     Algorithm 1 with the literal reading of every printed line
                (:data:`~csc_analysis.optimize.de.PAPER`).
``"improved"``  Deb's feasibility rules, binomial crossover with j_rand, bounce-back bounds,
                a stop rule that waits for a feasible best (and gives up on an infeasible
                best that has stalled for 50 generations), and an SLSQP polish of the best
                feasible point (:data:`~csc_analysis.optimize.de.IMPROVED`). The default:
                ``benchmarks/bench_de.py`` shows it better than ``"paper"`` on Table II and
                two further scenarios (``benchmarks/README.md``).
``"scipy"``     :func:`scipy.optimize.differential_evolution` at the same population, F, CR
                and generation budget (:mod:`.baseline`).

Engines (:data:`ENGINES`): ``"compiled"`` scores candidates with the compiled scorer and
runs the DE generations in a compiled loop (:mod:`.compiled`); ``"numpy"`` uses
:func:`~csc_analysis.model.design.evaluate_decisions` and the NumPy core
:func:`~csc_analysis.optimize.de.de_minimize` (the reference, and the only engine for the
``exact`` variant); ``"auto"`` (default) is ``"compiled"`` where the variant allows. Given the
same scores both loops run the same generations (tested); the two scorers agree to rounding
(about 1e-14 relative near feasible designs; up to ~1e-10 in the ``printed`` variant, whose
Theorem 2 form cancels where mu_u ~ mu_d), so a trajectory may differ between engines where a
comparison falls within rounding. Every returned design is re-evaluated with
:func:`~csc_analysis.model.design.evaluate_decisions`, whichever engine found it.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from threadpoolctl import ThreadpoolController

from ..errors import DimensionError, InvalidArgumentError
from ..model.design import P1Problem, evaluate_decisions, split_decision
from ..scenario import DESettings
from . import compiled
from .de import IMPROVED, PAPER, DEOptions, de_minimize
from .polish import polish_batch

OPTIMIZERS: tuple[str, ...] = ("paper", "improved", "scipy")
ENGINES: tuple[str, ...] = ("auto", "compiled", "numpy")
PRESETS: dict[str, DEOptions] = {"paper": PAPER, "improved": IMPROVED}


@dataclass(frozen=True, eq=False)
class DEResult:
    """One solved P1 instance.

    ``cost`` is J of the returned design, evaluated by the model: when ``feasible`` it is an
    upper bound on the optimum of P1 (``kind = "bound"``), never a certified optimum. When
    nothing feasible was found, ``feasible`` is False, ``kind`` is ``"infeasible"``,
    ``violated`` names the binding constraint (:meth:`P1Evaluation.binding`), and the point
    is the least-violating one: it is not a design.

    ``seconds`` is the wall time of the solve alone (the search and the polish; not the
    compilation of the compiled engine, nor the final re-evaluation of the output with the
    NumPy model); in a batch, the batch's wall time divided by the number of instances
    (``batch_size``). ``engine`` says which engine searched (``"compiled"`` or
    ``"numpy"``).
    """

    gain: np.ndarray             # (m, n)
    w_u: float                   # [Hz]
    w_d: float                   # [Hz]
    cost: float
    packet_loss: float
    residuals: dict[str, float]  # <= 0 is met
    feasible: bool
    violated: str | None
    generations: int
    evaluations: int
    stop_reason: str
    seed: int | None
    seconds: float
    optimizer: str
    decision: np.ndarray         # (D,) = [K.ravel(), W_u, W_d]
    violation: float = 0.0       # scaled sum of positive residuals
    rate_bound: float = float("nan")  # Theorem 4's bound at the estimate
    polished: bool = False
    batch_size: int = 1
    engine: str = "numpy"        # which engine searched ("compiled" or "numpy")
    kind: str = "bound"
    options: DEOptions | None = field(default=None, repr=False)


class _BatchObjective:
    """``evaluate(z, active)`` for the DE core, caching the sub-problem of the active set."""

    def __init__(self, problem: P1Problem):
        self.problem = problem
        self._key: bytes | None = None
        self._sub = problem

    def __call__(self, z, active):
        if active.size == self.problem.n_instances:
            sub = self.problem
        else:
            key = active.tobytes()
            if key != self._key:
                self._key, self._sub = key, self.problem.take(active)
            sub = self._sub
        ev = evaluate_decisions(sub, z)
        return ev.cost, ev.violation


def _check_problem(problem) -> None:
    if not isinstance(problem, P1Problem):
        raise InvalidArgumentError(f"problem must be a P1Problem, got {type(problem).__name__}")


def _seeds(seeds, n: int) -> list[int | None]:
    if seeds is None or isinstance(seeds, int | np.integer):
        if seeds is not None and int(seeds) < 0:
            raise InvalidArgumentError(f"seeds must be >= 0, got {seeds}")
        # one independent stream per instance, derived from the single seed
        if seeds is None:
            return [None] * n
        return [int(seeds)] * n if n == 1 else \
            [int(s) for s in np.random.SeedSequence(int(seeds)).generate_state(n)]
    out = [int(s) for s in seeds]
    if len(out) != n:
        raise DimensionError(f"seeds: expected {n} seeds (one per instance) but found {len(out)}")
    if any(s < 0 for s in out):
        raise InvalidArgumentError(f"seeds must be >= 0, got {out}")
    return out


def _results(problem: P1Problem, z: np.ndarray, meta: dict, seeds, seconds: float,
             optimizer: str, options, engine: str = "numpy") -> list[DEResult]:
    """Evaluate the output points (I, D) once more and package them."""
    ev = evaluate_decisions(problem, z[:, None, :])
    binding = ev.binding()
    k, w_u, w_d = split_decision(z, problem.n_inputs, problem.n_states)
    n = problem.n_instances
    out = []
    for i in range(n):
        feas = bool(ev.feasible[i, 0])
        out.append(DEResult(
            gain=k[i].copy(), w_u=float(w_u[i]), w_d=float(w_d[i]), cost=float(ev.cost[i, 0]),
            packet_loss=float(ev.packet_loss[i, 0]),
            residuals={c: float(r[i, 0]) for c, r in ev.residuals.items()}, feasible=feas,
            violated=None if feas else str(binding[i, 0]),
            generations=int(meta["generations"][i]), evaluations=int(meta["evaluations"][i]),
            stop_reason=str(meta["stop_reason"][i]), seed=seeds[i], seconds=seconds / n,
            optimizer=optimizer, decision=z[i].copy(), violation=float(ev.violation[i, 0]),
            rate_bound=float(ev.rate_bound[i, 0]), polished=bool(meta["polished"][i]),
            batch_size=n, kind="bound" if feas else "infeasible", options=options,
            engine=engine))
    return out


def solve_p1_batch(problem: P1Problem, *, optimizer: str = "improved",
                   settings: DESettings | None = None, seeds: int | Sequence[int] | None = 0,
                   initial: np.ndarray | None = None, options: DEOptions | None = None,
                   engine: str = "auto") -> list[DEResult]:
    """Solve the I instances of ``problem`` together.

    Parameters
    ----------
    problem : :class:`~csc_analysis.model.design.P1Problem` with I instances.
    optimizer : ``"paper"``, ``"improved"`` or ``"scipy"`` (:data:`OPTIMIZERS`).
    settings : Algorithm 1's settings (default: Table II, :class:`DESettings`, with the
        problem's gain bound); ``settings.gain_bound`` sets the search box of K.
    seeds : one int per instance, or one int from which I independent seeds are spawned
        (:class:`numpy.random.SeedSequence`; a single instance uses the int itself). The
        result of instance i with seed s equals the one-at-a-time result with seed s.
        ``None``: fresh OS entropy for every instance (not reproducible).
    initial : warm starts (I, D) (``[K.ravel(), W_u, W_d]``), one member of each initial
        population.
    options : overrides the optimizer's reading of Algorithm 1 (:class:`DEOptions`); only for
        ``"paper"`` and ``"improved"``.
    engine : ``"auto"``, ``"compiled"`` or ``"numpy"`` (:data:`ENGINES`, module docstring).

    Returns
    -------
    list of :class:`DEResult`, one per instance.

    Notes
    -----
    The solve runs with the BLAS limited to one thread: a multi-threaded BLAS sums matrix
    products in another order, and a last-bit difference in a cost flips DE's comparisons
    and so changes the whole run. With one thread, a seed gives the same result whatever
    ``OMP_NUM_THREADS``/``OPENBLAS_NUM_THREADS`` or an enclosing ``threadpool_limits`` say
    (another BLAS build or CPU may still differ in the last bits).
    """
    with _blas_single_thread():
        return _solve_p1_batch(problem, optimizer, settings, seeds, initial, options, engine)


@functools.cache
def _threadpool_controller() -> ThreadpoolController:
    # building one reads the process's memory map (~1 ms); the BLAS it finds is NumPy's,
    # loaded with NumPy, before any solve
    return ThreadpoolController()


def _blas_single_thread():
    """``threadpool_limits(1, "blas")`` on a controller built once."""
    return _threadpool_controller().limit(limits=1, user_api="blas")


def _kernel_data(problem: P1Problem, engine: str):
    """The packed problem for the compiled engine, or None for the NumPy engine."""
    if engine not in ENGINES:
        raise InvalidArgumentError(f"engine must be one of {ENGINES}, got {engine!r}")
    if engine == "numpy":
        return None
    data = compiled.pack_cached(problem)
    if data is None and engine == "compiled":
        raise InvalidArgumentError(
            f"engine 'compiled' covers the variants {compiled.SUPPORTED_VARIANTS}, not "
            f"{problem.variant!r}; use engine='numpy' or 'auto'")
    return data


def _solve_p1_batch(problem, optimizer, settings, seeds, initial, options, engine
                    ) -> list[DEResult]:
    _check_problem(problem)
    if optimizer not in OPTIMIZERS:
        raise InvalidArgumentError(f"optimizer must be one of {OPTIMIZERS}, got {optimizer!r}")
    data = _kernel_data(problem, engine)
    if settings is None:
        settings = DESettings(gain_bound=problem.gain_bound)
    if not isinstance(settings, DESettings):
        raise InvalidArgumentError(f"settings must be a DESettings, got "
                                   f"{type(settings).__name__}")
    settings._validate()  # a DESettings built directly is not validated by a Scenario
    if settings.gain_bound != problem.gain_bound:  # the search box follows the settings
        problem = replace(problem, gain_bound=settings.gain_bound)
    n = problem.n_instances
    seed_list = _seeds(seeds, n)
    if initial is not None:
        initial = np.asarray(initial, dtype=float)
        if initial.ndim == 1:
            initial = initial[None, :]
        if initial.shape != (n, problem.n_decision):
            raise DimensionError(f"initial: expected shape ({n}, {problem.n_decision}) but "
                                 f"found {initial.shape}")
    if optimizer == "scipy":
        if options is not None:
            raise InvalidArgumentError("options apply to 'paper' and 'improved' only, "
                                       "not to 'scipy'")
        from .baseline import solve_scipy

        if data is not None:
            compiled.warm_up(data)
        t0 = time.perf_counter()
        z, meta = solve_scipy(problem, settings, seed_list, initial, data=data)
        return _results(problem, z, meta, seed_list, time.perf_counter() - t0, optimizer,
                        None, _engine_name(data))

    opt = PRESETS[optimizer] if options is None else options
    if not isinstance(opt, DEOptions):
        raise InvalidArgumentError(f"options must be a DEOptions, got {type(opt).__name__}")
    if data is not None:
        compiled.warm_up(data, settings, opt)
    t0 = time.perf_counter()
    rngs = [np.random.default_rng(s) for s in seed_list]
    lo, hi = problem.decision_bounds()
    if data is None:
        core = de_minimize(_BatchObjective(problem), lo, hi, settings, rngs, options=opt,
                           initial=initial)
    else:
        core = compiled.de_minimize_p1(data, lo, hi, settings, rngs, options=opt,
                                       initial=initial)
    z = core.x.copy()
    evals = core.evaluations.copy()
    polished = np.zeros(n, dtype=bool)
    if opt.polish:
        which = np.flatnonzero(core.feasible)
        z, extra = polish_batch(problem, z, which, data=data)
        polished = np.any(z != core.x, axis=-1)
        evals += extra
    meta = {"generations": core.generations, "evaluations": evals,
            "stop_reason": core.stop_reason, "polished": polished}
    return _results(problem, z, meta, seed_list, time.perf_counter() - t0, optimizer, opt,
                    _engine_name(data))


def _engine_name(data) -> str:
    return "numpy" if data is None else "compiled"


def solve_p1(problem: P1Problem, *, optimizer: str = "improved",
             settings: DESettings | None = None, seed: int | None = 0,
             initial: np.ndarray | None = None, options: DEOptions | None = None,
             engine: str = "auto") -> DEResult:
    """Solve one P1 instance (``problem`` must hold exactly one); see :func:`solve_p1_batch`.

    ``initial`` is a warm start of shape (D,) or (1, D).
    """
    _check_problem(problem)
    if problem.n_instances != 1:
        raise DimensionError(f"solve_p1 takes a problem with 1 instance but found "
                             f"{problem.n_instances}; use solve_p1_batch")
    if seed is not None and not isinstance(seed, int | np.integer):
        raise InvalidArgumentError(f"seed must be an int or None, got {seed!r}")
    return solve_p1_batch(problem, optimizer=optimizer, settings=settings,
                          seeds=None if seed is None else [int(seed)], initial=initial,
                          options=options, engine=engine)[0]
