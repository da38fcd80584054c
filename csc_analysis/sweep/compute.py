"""What the sweep computes at each point, one chunk (one batched P1 call) at a time.

At each point: the P1 design (batched DE, Algorithm 1, or the ``lq_split`` reference: the
LQ gain with the loss-minimising split found by a 97-point search along the budget line),
its cost J, split, loss eps_c, residuals, feasibility and binding constraint (``P1``),
Theorem 4's bound at the estimate (``rhoTheorem``), the exact mean-square rate of the
design's gain, the certified best mean-square rate over all linear gains at that loss and
the largest loss tolerable at rate rho (LMIs, bisected once per plant on a loss grid and
bracketed per point: :mod:`csc_analysis.bounds.loss_table`), the lower bound on P1 (one
compiled relaxation per plant, one least-loss split per scenario up to rho) and the DE's
certified gap, optionally the global solver's certified bracket on J* (``sweep.certify``:
:func:`_certified_bound`, along the chunk's whole lines of rho), and optionally a short
Monte-Carlo summary. Every variable carries its units and its ``kind`` (``exact``,
``bound`` or ``estimate``) in :data:`VARIABLES`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import xarray as xr

from ..model.control import lqr_gain
from ..model.design import ALL_CONSTRAINTS, P1Problem, evaluate_designs
from ..model.links import design_capacity_error
from ..model.stability import uses_theorem4
from .grid import Grid

#: name -> (units, kind, description)
VARIABLES: dict[str, tuple[str, str, str]] = {
    "cost": ("1", "bound", "J at the design (ControlCost); an upper bound on J* of P1"),
    "w_u": ("Hz", "exact", "uplink bandwidth W_u of the design"),
    "w_d": ("Hz", "exact", "downlink bandwidth W_d of the design"),
    "split": ("1", "exact", "W_u / W_0 of the design"),
    "packet_loss": ("1", "exact", "eps_c at the design (Theorem 2, epsiloncAndDc)"),
    "mu_u": ("1/s", "exact", "uplink service rate theta_u C_u"),
    "mu_d": ("1/s", "exact", "downlink service rate theta_d C_d"),
    "lambda_max": ("bit/s", "exact", "arrival-rate limit (Theorem 3)"),
    "rate_bound": ("1", "bound", "Theorem 4's bound F_rho/|X^|_P^2 at the estimate"),
    "violation": ("1", "exact", "sum of scaled positive residuals of P1 at the design"),
    "feasible": ("1", "exact", "1 where every constraint of P1 holds at the design"),
    "binding": ("1", "exact", "index into ALL_CONSTRAINTS of the tightest (largest scaled) "
                "residual: the violated one where infeasible, the nearest to active where "
                "feasible"),
    "gain": ("1", "exact", "the design's gain K (row-major)"),
    "capacity_error": ("1", "exact", "relative error of Theorem 1's closed form (derived, or "
                       "the printed one the sweep uses) against the exact capacity at the "
                       "design's bandwidths, the larger of the two links"),
    "ms_rate": ("1", "exact", "exact mean-square rate (spectral radius of T_K) of the "
                "design's gain at its loss"),
    "conservatism": ("1", "exact", "Theorem 4's bound divided by the exact mean-square "
                     "rate of the same gain (> 1: Theorem 4 is pessimistic)"),
    "theorem4_worst_direction": ("1", "bound", "Theorem 4's bound (derived) at the worst of "
                                 "256 random directions with |X|_P = |X^|_P"),
    "theorem4_printed": ("1", "bound", "Theorem 4's bound as printed (B instead of B~) at the "
                         "estimate"),
    "best_rate_lower": ("1", "bound", "certified best mean-square rate over all linear "
                        "gains at the design's loss (loss-table bracket), lower end"),
    "best_rate_upper": ("1", "bound", "certified best mean-square rate over all linear gains "
                        "at the design's loss, upper end (an upper bound on the best rate, "
                        "reached by a gain whose certificate was re-checked)"),
    "max_loss_lower": ("1", "bound", "largest loss at which some gain has mean-square "
                       "rate <= rho (loss-table bracket), lower end"),
    "max_loss_upper": ("1", "bound", "largest loss at which some gain has mean-square rate "
                       "<= rho, upper end (no gain reaches rho above it)"),
    "lower_bound": ("1", "bound", "lower bound on J* of P1: the free-input convex "
                    "relaxation (bounds.lower_bound), or with sweep.gain_branch_nodes > 0 the "
                    "larger of it and the McCormick relaxation branched on K "
                    "(bounds.gain_branch)"),
    "lower_bound_free_input": ("1", "bound", "the free-input convex relaxation's bound on J* "
                               "alone (bounds.lower_bound); only with "
                               "sweep.gain_branch_nodes > 0"),
    "gain_bound_boxes": ("1", "exact", "boxes of K the gain branch solved at the point "
                         "(0: certified infeasible without a solve); only with "
                         "sweep.gain_branch_nodes > 0"),
    "gap": ("1", "bound", "(J - lower bound) / J: an upper bound on the design's relative "
            "optimality gap (blank where the design is infeasible or the lower bound is "
            "+inf: P1 certified infeasible)"),
    "certified_lower_bound": ("1", "bound", "certified lower bound on J* of P1 at the point: "
                              "the largest of the global solver's dual bounds at the point "
                              "and at larger rho on its line (J* is non-increasing in rho; "
                              "bounds.grid_certify) and the sweep's convex bound "
                              "(bounds.global_opt.certify_p1, less 1e-9 relative; "
                              "+inf where P1 is certified infeasible, NaN where the solver "
                              "gave no bound: status error, or a time limit before any "
                              "bound above J >= 0); only with sweep.certify"),
    "certified_upper_bound": ("1", "bound", "cost J of the best design verified at the point "
                              "with evaluate_designs: the better of the DE designs of its "
                              "line of rho and the certificates' incumbents (an upper bound "
                              "on J*, the certified optimum's verified design; +inf where P1 "
                              "is certified infeasible, NaN without a verified design); only "
                              "with sweep.certify"),
    "certified_gap": ("1", "bound", "the design's certified gap (J - certified lower bound) / "
                      "J: an upper bound on its relative optimality gap (NaN where the design "
                      "is infeasible or there is no finite certified lower bound)"),
    "certified_status": ("1", "exact", "the certificate's status, an index into "
                         "bounds.global_opt.STATUSES: 0 optimal (verified bracket within "
                         "sweep.certify_gap), 1 infeasible (P1 certified infeasible), 2 "
                         "time_limit (stopped on sweep.certify_time_limit_s: the bracket "
                         "reached so far, still valid), 3 error (no bound: solver missing, "
                         "crashed or untrusted)"),
    "certified_source": ("1", "exact", "how the point's bracket was obtained, an index into "
                         "bounds.grid_certify.SOURCES: 0 direct (the global solver ran at the "
                         "point), 1 propagated (from the points of its line of rho: lower "
                         "bounds from larger rho, designs from smaller rho, re-verified here), "
                         "2 analytic (infeasible without a solver); only with sweep.certify"),
    "certify_seconds": ("s", "timing", "wall time of the certificate run at the point "
                        "(branch and bound, verification; 0 where the bracket was "
                        "propagated; not the design's DE)"),
    "de_generations": ("1", "exact", "DE generations run"),
    "de_evaluations": ("1", "exact", "DE candidate evaluations"),
    "mc_cost": ("1", "estimate", "Monte-Carlo mean accumulated cost over the simulated steps"),
    "mc_cost_se": ("1", "estimate", "its standard error"),
    "mc_final_distance": ("1", "estimate", "Monte-Carlo mean X_T'QX_T at the last step"),
    "mc_final_distance_se": ("1", "estimate", "its standard error"),
    "mc_loss": ("1", "estimate", "Monte-Carlo share of lost commands"),
    "mc_loss_se": ("1", "estimate", "its standard error"),
    "compute_seconds": ("s", "timing", "wall time of the point's chunk divided by its size "
                        "(diagnostic; not part of the result identity)"),
}


@dataclass(frozen=True)
class ChunkTask:
    """One unit of work: a chunk of point numbers of a grid (picklable, for Dask)."""

    grid: Grid
    chunk_id: int
    points: np.ndarray


@dataclass(frozen=True)
class _Design:
    gain: np.ndarray   # (I, m, n)
    w_u: np.ndarray
    w_d: np.ndarray
    generations: np.ndarray
    evaluations: np.ndarray


def _lq_split(problem: P1Problem) -> _Design:
    k = lqr_gain(problem.a_tilde, problem.b_tilde, problem.q, problem.r)
    frac = np.linspace(0.01, 0.99, 97)
    i_n = problem.n_instances
    w0 = problem.total_bandwidth_hz[:, None]
    w_u, w_d = frac[None] * w0, (1 - frac[None]) * w0
    kk = np.broadcast_to(k, (i_n, frac.size, *k.shape))
    ev = evaluate_designs(problem, kk, w_u, w_d)
    score = np.where(ev.feasible, ev.cost, np.inf)
    best = np.where(np.isfinite(score).any(axis=1), np.argmin(score, axis=1),
                    np.argmin(ev.violation + ev.packet_loss, axis=1))
    rows = np.arange(i_n)
    return _Design(np.broadcast_to(k, (i_n, *k.shape)).copy(), w_u[rows, best],
                   w_d[rows, best], np.zeros(i_n), np.full(i_n, float(frac.size)))


def _de(problem: P1Problem, grid: Grid, seeds: np.ndarray, settings) -> _Design:
    from ..optimize import solve_p1_batch

    res = solve_p1_batch(problem, optimizer=grid.options.optimizer, settings=settings,
                         seeds=[int(s) for s in seeds])
    gain = np.stack([np.asarray(r.gain, float).reshape(problem.n_inputs, problem.n_states)
                     for r in res])
    return _Design(gain, np.array([float(r.w_u) for r in res]),
                   np.array([float(r.w_d) for r in res]),
                   np.array([float(r.generations) for r in res]),
                   np.array([float(r.evaluations) for r in res]))


def _ms_rate(problem, gain, loss):
    from ..bounds.mean_square import mean_square_rate

    return np.asarray(mean_square_rate(problem.a_tilde, problem.b_tilde, gain, loss),
                      dtype=float)


_TABLES: dict[bytes, object] = {}
_SPLITS: dict[str, object] = {}
_MAX_LOSS: dict[tuple[int, float], tuple[float, float]] = {}


def loss_table_for(problem: P1Problem):
    """The :func:`~csc_analysis.bounds.loss_table.loss_table` of this plant, built once per
    process (keyed by the bytes of A~ and B~) and reused by every chunk that runs here."""
    from ..bounds.loss_table import loss_table

    key = np.ascontiguousarray(problem.a_tilde).tobytes() + b"|" + \
        np.ascontiguousarray(problem.b_tilde).tobytes()
    if key not in _TABLES:
        if len(_TABLES) > 8:
            _TABLES.clear()
            _MAX_LOSS.clear()
        _TABLES[key] = loss_table(problem.a_tilde, problem.b_tilde)
    return _TABLES[key]


def _certified(problem, loss, rho):
    """Certified best rate at each loss and largest loss at each rho, from the plant's
    loss table (:mod:`csc_analysis.bounds.loss_table`): brackets that rest on the LMI
    bisection at the table's nodes, monotonicity in the loss, and gains re-certified at
    the point. An end that rests on no verified gain is NaN."""
    from ..bounds.loss_table import best_rate_bracket, max_loss_bracket

    table = loss_table_for(problem)
    b_lo, b_hi = best_rate_bracket(table, loss)
    rho = np.asarray(rho, float)
    new = sorted({float(r) for r in rho if (id(table), float(r)) not in _MAX_LOSS})
    if new:  # once per (plant, rho) per process
        for r, lo, hi in zip(new, *max_loss_bracket(table, new), strict=True):
            _MAX_LOSS[(id(table), r)] = (float(lo), float(hi))
    t_lo = np.array([_MAX_LOSS[(id(table), float(r))][0] for r in rho])
    t_hi = np.array([_MAX_LOSS[(id(table), float(r))][1] for r in rho])
    best = np.stack([b_lo, np.where(np.isfinite(b_hi), b_hi, np.nan)], axis=1)
    return best, np.stack([t_lo, t_hi], axis=1)


def _theorem4(problem, gain, loss, seeds):
    """Theorem 4's bound over 256 random directions (bounds.theorem4.direction_scan, the
    batched form of bounds.theorem4.conservatism): the worst direction (derived) and the
    printed bound at the estimate."""
    from ..bounds.theorem4 import direction_scan

    scan = direction_scan(problem, gain, loss, seeds)
    return scan.worst["derived"], scan.at_state["printed"]


def _split_key(sc) -> str:
    """The least-loss split does not depend on rho (P1c is not among its constraints):
    points that differ only in rho share it."""
    d = sc.to_dict()
    d.get("control", {}).pop("rho", None)
    return repr(d)


def _lower_bound(problem, scenarios):
    """The relaxation's bound per point (compiled once per plant; the least loss is
    computed once per distinct scenario up to rho by the solver-free 1-D search of
    :func:`~csc_analysis.bounds.bandwidth.least_loss_split`: the bound uses the least loss
    only, not the split's cone-program brackets)."""
    from ..bounds.bandwidth import least_loss_split
    from ..bounds.lower_bound import p1_lower_bound_values

    splits = []
    for i, sc in enumerate(scenarios):
        key = f"{problem.variant}|{_split_key(sc)}"
        if key not in _SPLITS:
            if len(_SPLITS) > 4096:
                _SPLITS.clear()
            _SPLITS[key] = least_loss_split(problem.instance(i))
        splits.append(_SPLITS[key])
    return p1_lower_bound_values(problem, splits)


_MC = ("mc_cost", "mc_cost_se", "mc_final_distance", "mc_final_distance_se", "mc_loss",
       "mc_loss_se")


def _monte_carlo(grid, scenarios, design, seeds):
    nan = np.full(len(scenarios), np.nan)
    out = {k: nan.copy() for k in _MC}
    if grid.options.monte_carlo_trials <= 0:
        return out
    from ..simulate.closed_loop import LoopDesign, SimulationOptions, simulate_closed_loop

    se = lambda x: float(np.std(x, ddof=1) / np.sqrt(x.size)) if x.size > 1 else np.nan  # noqa: E731
    for i, sc in enumerate(scenarios):
        loop = LoopDesign.from_bandwidth(sc, design.gain[i], design.w_u[i], design.w_d[i])
        opts = SimulationOptions(trials=grid.options.monte_carlo_trials,
                                 steps=grid.options.monte_carlo_steps, seed=int(seeds[i]))
        run = simulate_closed_loop(sc, loop, opts)
        cost = run.accumulated_cost()[:, -1]
        dist = run.state_distance[:, -1]
        loss = run.lost.mean(axis=1)
        out["mc_cost"][i], out["mc_cost_se"][i] = float(cost.mean()), se(cost)
        out["mc_final_distance"][i], out["mc_final_distance_se"][i] = float(dist.mean()), se(dist)
        out["mc_loss"][i], out["mc_loss_se"][i] = float(loss.mean()), se(loss)
    return out


def _gain_bound(problem, grid, cost, feasible) -> tuple[np.ndarray, np.ndarray]:
    """The McCormick relaxation branched on K at each point of the chunk
    (:func:`~csc_analysis.bounds.gain_branch.gain_relaxation_batch`): the chunk's design
    cost as upper bound where the design is feasible (root only, without cutoff,
    elsewhere), at most ``sweep.gain_branch_nodes`` boxes, stopping at
    ``sweep.gain_branch_gap``. Returns (bound, boxes); the bound is NaN where the root
    was not solved."""
    from ..bounds.gain_branch import gain_relaxation_batch

    upper = np.where(feasible, cost, np.nan)
    res = gain_relaxation_batch(problem, upper=upper, target_gap=grid.options.gain_branch_gap,
                                max_nodes=grid.options.gain_branch_nodes)
    return (np.array([r.value for r in res], float),
            np.array([r.nodes for r in res], float))


#: the variables of :func:`_certified_bound` (only with ``sweep.certify``)
CERTIFY_VARIABLES = ("certified_lower_bound", "certified_upper_bound", "certified_gap",
                     "certified_status", "certified_source", "certify_seconds")


def _certified_bound(problem, grid, design, cost, feasible, lower) -> dict[str, np.ndarray]:
    """The certified bracket on J* at each point of the chunk
    (:func:`~csc_analysis.bounds.grid_certify.certify_grid`: the chunk holds whole lines of
    rho, :meth:`~.grid.Grid.chunks`, along which brackets propagate; the global solver runs
    only where the propagated bracket is wider than ``sweep.certify_gap``, warm-started
    from the best verified design known there; time limit per certificate and solver from
    the grid's options). The chunk's DE designs are candidates for the upper end (each
    re-evaluated at every point of its line) and ``lower`` (the sweep's convex bound, or
    NaN) a pre-filter for the lower end.

    ``certified_lower_bound`` is the largest valid lower bound at the point (optimal or
    time_limit: a dual bound is valid whenever the search stops), +inf where P1 is
    certified infeasible, and NaN on error or where nothing above the trivial J >= 0 was
    proved (never a bound no solver proved); ``certified_upper_bound`` the cost of the best
    design verified at the point (the better of DE and the certificates' incumbents; NaN
    without one). ``certified_gap`` is the chunk's DE design's gap (J - lower)/J, at
    feasible designs; ``certified_source`` an index into
    :data:`~csc_analysis.bounds.grid_certify.SOURCES`.
    """
    from ..bounds.global_opt import INFEASIBLE, STATUSES
    from ..bounds.grid_certify import SOURCES, Design, certify_grid

    designs = [Design(design.gain[i], float(design.w_u[i]), float(design.w_d[i]), "DE")
               if feasible[i] else None for i in range(problem.n_instances)]
    res = certify_grid(problem, gap=grid.options.certify_gap,
                       time_limit_s=grid.options.certify_time_limit_s, designs=designs,
                       lower_bounds=lower, solver=grid.options.certify_solver)
    pts = res.points
    # J >= 0 (sums of weighted squares): a negative dual bound proves nothing
    lower = np.array([p.lower if (p.lower >= 0) else np.nan for p in pts], float)
    upper = np.array([p.upper if np.isfinite(p.upper) else
                      (np.inf if p.status == INFEASIBLE else np.nan) for p in pts], float)
    with np.errstate(divide="ignore", invalid="ignore"):
        gap = np.where(feasible & np.isfinite(lower), (cost - lower) / cost, np.nan)
    return {"certified_lower_bound": lower, "certified_upper_bound": upper,
            "certified_gap": gap,
            "certified_status": np.array([STATUSES.index(p.status) for p in pts],
                                         dtype=np.int8),
            "certified_source": np.array([SOURCES.index(p.source) for p in pts],
                                         dtype=np.int8),
            "certify_seconds": np.array([p.seconds for p in pts])}


def compute_chunk(task: ChunkTask) -> xr.Dataset:
    """Every quantity of :data:`VARIABLES` at the points of one chunk, as a Dataset over
    the dimension ``point`` (with each axis value as a coordinate along it).

    BLAS runs single-threaded here: a multi-threaded BLAS sums in another order, which
    changes the last bits of the cost and, through DE's comparisons, whole trajectories;
    pinning it makes a chunk's result independent of where it runs (in-process, a local
    cluster, a remote worker).
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _compute_chunk(task)


def _compute_chunk(task: ChunkTask) -> xr.Dataset:
    t0 = time.perf_counter()
    grid, pts = task.grid, np.asarray(task.points, dtype=np.int64)
    scenarios = [grid.scenario(int(i)) for i in pts]
    problem = P1Problem.from_scenarios(scenarios, grid.variant_choice.variant)
    if grid.options.design == "de":
        design = _de(problem, grid, grid.point_seeds(pts, 0), scenarios[0].de)
    else:
        design = _lq_split(problem)
    ev = evaluate_designs(problem, design.gain[:, None], design.w_u[:, None],
                          design.w_d[:, None])
    col = lambda a: np.asarray(a, float)[:, 0]  # noqa: E731
    loss = np.clip(col(ev.packet_loss), 0.0, 1.0)
    sc_res = ev.scaled_residuals()
    # every constraint any stability condition has, in ALL_CONSTRAINTS' order (-inf where
    # the problem does not have it: never binding)
    scaled = np.stack([col(sc_res[c]) if c in sc_res else np.full(pts.size, -np.inf)
                       for c in ALL_CONSTRAINTS])
    data = {
        "cost": col(ev.cost), "w_u": design.w_u, "w_d": design.w_d,
        "split": design.w_u / problem.total_bandwidth_hz, "packet_loss": loss,
        "mu_u": col(ev.mu_u), "mu_d": col(ev.mu_d), "lambda_max": col(ev.lambda_max),
        "rate_bound": col(ev.rate_bound), "violation": col(ev.violation),
        "feasible": col(ev.feasible).astype(np.int8),
        "binding": np.argmax(np.nan_to_num(scaled, nan=np.inf), axis=0).astype(np.int8),
        "de_generations": design.generations, "de_evaluations": design.evaluations,
    }
    data["capacity_error"] = design_capacity_error(scenarios, design.w_u, design.w_d,
                                                   problem.variant)
    data["ms_rate"] = _ms_rate(problem, design.gain, loss)
    with np.errstate(divide="ignore", invalid="ignore"):
        data["conservatism"] = data["rate_bound"] / data["ms_rate"]
    nan = np.full(pts.size, np.nan)
    if grid.options.bounds:
        best, tol = _certified(problem, loss, problem.rho)
        lb = _lower_bound(problem, scenarios)
        worst, printed = _theorem4(problem, design.gain, loss, grid.point_seeds(pts, 2))
    else:
        best, tol, lb = np.full((pts.size, 2), np.nan), np.full((pts.size, 2), np.nan), nan
        worst, printed = nan, nan
    data.update(theorem4_worst_direction=worst, theorem4_printed=printed)
    if grid.options.bounds and grid.options.gain_branch_nodes:
        if uses_theorem4(problem.stability):  # the McCormick relaxation keeps P1c
            tight, boxes = _gain_bound(problem, grid, data["cost"], data["feasible"] > 0)
        else:
            tight, boxes = np.full_like(lb, np.nan), np.zeros_like(lb)
        data.update(lower_bound_free_input=lb, gain_bound_boxes=boxes)
        lb = np.fmax(lb, tight)  # both are lower bounds on J*: so is the larger
    data.update(best_rate_lower=best[:, 0], best_rate_upper=best[:, 1],
                max_loss_lower=tol[:, 0], max_loss_upper=tol[:, 1], lower_bound=lb)
    with np.errstate(divide="ignore", invalid="ignore"):
        data["gap"] = np.where(np.isfinite(lb) & (data["feasible"] > 0),  # a design's gap
                               (data["cost"] - lb) / data["cost"], np.nan)  # only if feasible
    data.update(_monte_carlo(grid, scenarios, design, grid.point_seeds(pts, 1)))
    if grid.options.certify:
        data.update(_certified_bound(problem, grid, design, data["cost"], data["feasible"] > 0,
                                     lb if grid.options.bounds else None))
    data["compute_seconds"] = np.full(pts.size, (time.perf_counter() - t0) / pts.size)
    coords = {"point": pts}
    for name, vals in grid.coordinates(pts).items():
        coords[name] = ("point", vals)
    variables = {k: ("point", np.asarray(v)) for k, v in data.items()}
    variables["computed"] = ("point", np.ones(pts.size, dtype=np.int8))
    variables["gain"] = (("point", "gain_entry"),
                         design.gain.reshape(pts.size, -1))
    ds = xr.Dataset(variables, coords=coords)
    ds.attrs["chunk_id"] = int(task.chunk_id)
    return ds
