"""Solve a fleet: curves (chunked over loops), feasibility, the allocation, the final designs.

Pipeline (each step's facts are derived in its module):

1. one :class:`~.costs.CostTable` per distinct plant (P*(eps) bracketed on a loss grid);
2. the curves V_i on a geometric grid per loop (:func:`~.curves.build_curves`), computed
   per chunk of loops -- in-process or on Dask (:mod:`.distributed`), and kept there
   (:class:`~.reduce.ChunkedCurves`): the price iterations are reductions over the chunks,
   the refinement passes run on them too; the caller gathers per-loop vectors, and the
   whole curves only for the knapsack fallback and, after the allocation, for the result;
3. feasibility: loop i needs at least ``w_need_i`` (the least total with an achievable
   split whose loss is below the critical loss and a certified cost); if ``sum w_need >
   W_0`` the fleet is ``infeasible``: the shortfall is ``sum w_need - W_0`` [Hz], and the
   loops left unserved are those that the largest servable set (loops by increasing need)
   leaves out, plus every loop with ``w_need > W_0`` (no share stabilises it); the served
   ones share W_0 by steps 4-5;
4. :func:`~.allocate.allocate` on the coarse curves, then once more on the curves refined
   around each loop's allocation (local grid, costs evaluated at the split's own loss),
   and a last time on a grid graded around it (:func:`graded_offsets`: spacing ``s0 +
   u^2/2`` in u = ln W, so no segment's step loses more than about lambda W s0): the
   dual's lower bound is loose by the price times the width of each loop's best-response
   segment plus the lower ends' own slack, and both are small there (issue 21: certified
   gaps of ~1e-4 where three uniform passes left 2e-3; the split's second-order bound,
   :func:`~.curves.split_bracket`, keeps the slack near 1e-6 at every point);
5. each loop's design at its W_i: the split of least loss (certified bracket), the
   loss-aware gain at that loss, its exact cost and mean-square stability.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..validation import check_choice
from .allocate import Allocation, allocate
from .baselines import run_baselines
from .costs import CostTable, cost_table
from .curves import (
    CAPACITY_WARN,
    DEFAULT_VARIANT,
    FLEET_VARIANTS,
    PRICE_STEP,
    Curves,
    LinkArrays,
    build_curves,
    design_chunk,
    loop_costs,
    marginal_chunk,
)
from .reduce import ChunkedCurves, chunk_facts, concat_curves
from .scenario import Fleet

COSTS = ("loss_aware", "p1")
STATUSES = ("optimal", "bound", "infeasible")


@dataclass(frozen=True)
class SolveOptions:
    """Grid sizes and tolerances (defaults for the CLI; tests use the same)."""

    points: int = 24            # coarse curve grid per loop
    #: (points, f) per refinement pass: a local grid on [W/f, W f] around the previous
    #: allocation and the dual best response
    refine: tuple[tuple[int, float], ...] = ((16, 1.25),)
    #: (points, half-width in ln W) of the last pass: a grid graded around each loop's
    #: allocation (:func:`graded_offsets`); None: no such pass
    graded: tuple[int, float] | None = (120, 1.0)
    #: (loops, points): a fleet of fewer loops gets this many graded points instead (its
    #: certified gap is not averaged over many loops: the step bound's loss at the price's
    #: marginal loops is a larger share of the total; the cost per loop is the same)
    graded_small: tuple[int, int] | None = (100, 240)
    #: (total, most): a fleet of n loops gets at least total / n graded points per loop, at
    #: most ``most`` (n < 20 at the default): with two or three loops one loop's step bound
    #: is the gap (two loops under the paper's closed form: 1.7e-4 at 240 points, 4.2e-5 at
    #: 960), and so few loops cost little
    graded_total: tuple[int, int] | None = (4800, 960)
    loss_points: int = 512      # loss grid of the cost tables
    #: after the last pass, fleets of at most ``response_loops`` loops whose certified gap
    #: is above ``response_gap`` get up to ``response_passes`` passes of a graded grid
    #: ``response_grid`` = (points, half-width in ln W) around each dual best response
    #: that sits off its loop's allocation
    response_passes: int = 3
    response_gap: float = 8e-5
    response_loops: int = 200
    response_grid: tuple[int, float] = (40, 0.25)
    gap_tol: float = 1e-2       # status "optimal" when the certified relative gap is below
    chunk: int = 2000           # loops per chunk (at most; smaller on Dask for balance)
    #: Theorem 1's capacity: "exact" (default; a fleet goes beyond the closed form's
    #: accuracy) or "derived" (the paper's closed form), :mod:`.curves`
    variant: str = DEFAULT_VARIANT

    def __post_init__(self) -> None:
        check_choice("variant", self.variant, FLEET_VARIANTS)


@dataclass(frozen=True, eq=False)
class FleetResult:
    """Everything ``csc fleet`` reports (see the README's JSON table)."""

    fleet: Fleet
    status: str
    allocation: Allocation | None
    w: np.ndarray               # (N,) total per loop [Hz] (0 for unserved loops)
    w_u: np.ndarray
    w_d: np.ndarray
    loss: np.ndarray
    cost: np.ndarray            # exact cost of the loop's design (inf if unserved)
    cost_lower: np.ndarray
    stable: np.ndarray
    w_need: np.ndarray
    convex: np.ndarray
    unserved: tuple[str, ...]
    shortfall_hz: float
    curves: Curves
    cost_kind: str
    seconds: float
    executor: str
    baselines: dict = field(default_factory=dict)
    variant: str = DEFAULT_VARIANT
    #: (N,) the derived closed form's relative capacity error against the exact capacity
    #: at each loop's split (max of the two links; NaN for unserved loops)
    capacity_error: np.ndarray | None = None
    warnings: tuple[str, ...] = ()
    #: the marginal (shadow) price at the allocation [cost/Hz]: the median over the loops
    #: strictly above their need of -dV_i/dW_i (central secants of the designs' costs,
    #: :func:`~.curves.marginal_chunk`); None with the ``p1`` cost or no such loop
    marginal_price: float | None = None
    #: (lower, upper) [cost/Hz]: the least right secant and the largest left secant over
    #: those loops -- every loop's marginal cost lies in it (for V_i convex near W_i), and
    #: at an optimum so does the shadow price
    marginal_price_bracket: tuple[float, float] | None = None
    #: (N,) each loop's central marginal cost [cost/Hz] (NaN where not defined)
    marginal: np.ndarray | None = None

    @property
    def total_cost(self) -> float:
        return float(np.sum(self.cost)) if self.status != "infeasible" else float("inf")


_TABLES: dict[bytes, CostTable] = {}


def tables_for(fleet: Fleet, loss_points: int) -> list[CostTable]:
    """One cost table per plant group (kept for the process: a table depends only on the
    plant, the weights and the grid size)."""
    out = []
    for t in fleet.templates:
        mats = (t.plant.a_tilde, t.plant.b_tilde, t.weights.q, np.atleast_2d(t.weights.r))
        key = b"|".join(np.ascontiguousarray(m).tobytes() + str(m.shape).encode()
                        for m in mats) + str(loss_points).encode()
        if key not in _TABLES:
            _TABLES[key] = cost_table(*mats, points=loss_points)
        out.append(_TABLES[key])
    return out


def _chunks(n: int, size: int) -> list[np.ndarray]:
    return [np.arange(i, min(n, i + size)) for i in range(0, n, size)]


def curves_chunk(fleet: Fleet, tables: list[CostTable], points: int, n_fleet: int,
                 variant: str = DEFAULT_VARIANT) -> Curves:
    """Curves of one chunk of loops of a fleet of ``n_fleet`` loops (the unit of work on
    Dask; the result does not depend on the chunking)."""
    return build_curves(fleet, tables, points=points, n_fleet=n_fleet, variant=variant)


def graded_offsets(points: int, half_width: float) -> np.ndarray:
    """``points`` offsets u = ln(W / W_i) on [-half_width, half_width], spaced ``s(u) = s0 +
    u^2 / 2`` (s0 the least that fits): the dual's step bound loses about lambda times the
    segment's width, and away from the optimum the cost rises by about ``V e (1+e) u^2 / 2``
    (V ~ W^-e), so this spacing keeps every segment's loss near ``lambda W s0`` while the
    points thin out where the allocation cannot be."""
    def grid(s0):
        d = [0.0]
        while d[-1] < half_width:
            d.append(d[-1] + s0 + 0.5 * d[-1] ** 2)
        return np.array(d[1:])
    lo, hi = 1e-9, half_width
    for _ in range(60):
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if 2 * grid(mid).size + 1 > points else (lo, mid)
    d = np.minimum(grid(hi), half_width)
    u = np.concatenate([-d[::-1], [0.0], d])
    return np.pad(u, (0, points - u.size), mode="edge")


def refine_chunk(fleet: Fleet, tables: list[CostTable], curves: Curves, w_alloc: np.ndarray,
                 seg_lo: np.ndarray, seg_hi: np.ndarray, points: int, factor: float,
                 variant: str = DEFAULT_VARIANT, graded: bool = False) -> Curves:
    """Merge a local grid into each loop's curve, with the costs evaluated at the split's
    own loss (:meth:`~.costs.CostTable.exact`). The grid spans ``[w/f, w f]`` around the
    allocation ``w`` and the segment ``[seg_lo, seg_hi]`` of the dual best response (the
    lower bound is loose by the price times the width of that segment)."""
    n = fleet.n_loops
    w0 = fleet.total_bandwidth_hz
    base = np.where(w_alloc > 0, w_alloc, curves.w[:, 0])
    if graded:   # ``factor`` is the half-width in ln W of the graded grid
        u = graded_offsets(points, factor)
        w = np.clip(base[:, None] * np.exp(u)[None, :], curves.w[:, :1], w0)
    else:
        lo_w = np.maximum(np.minimum(base / factor, np.where(seg_lo > 0, seg_lo, base)),
                          curves.w[:, 0])
        hi_w = np.minimum(np.maximum(base * factor, seg_hi), w0)
        t = np.linspace(0.0, 1.0, points)[None, :]
        w = lo_w[:, None] * (hi_w / lo_w)[:, None] ** t
    la = LinkArrays.from_fleet(fleet, variant)
    idx = np.repeat(np.arange(n), points)
    lo, hi, _ = loop_costs(fleet, tables, la, idx, w.ravel(), exact=True)
    ww = np.concatenate([curves.w, w], axis=1)
    ll = np.concatenate([curves.lo, lo.reshape(n, points)], axis=1)
    hh = np.concatenate([curves.hi, hi.reshape(n, points)], axis=1)
    order = np.argsort(ww, axis=1, kind="stable")
    ww = np.take_along_axis(ww, order, 1)
    ll = np.maximum.accumulate(np.take_along_axis(ll, order, 1)[:, ::-1], axis=1)[:, ::-1]
    hh = np.minimum.accumulate(np.take_along_axis(hh, order, 1), axis=1)
    return Curves(ww, np.minimum(ll, hh), hh, curves.w_need, curves.w_floor, curves.kind,
                  curves.monotone)


def _concat(parts: list[Curves]) -> Curves:
    return concat_curves(parts)


def _serve_set(w_need: np.ndarray, w0: float) -> np.ndarray:
    order = np.argsort(w_need, kind="stable")
    fits = np.cumsum(w_need[order]) <= w0
    served = np.zeros(w_need.size, bool)
    served[order[fits]] = True
    return served & (w_need <= w0)


def solve_fleet(fleet: Fleet, *, cost: str = "loss_aware", options: SolveOptions | None = None,
                workers: int | None = None, scheduler: str | None = None,
                baselines: bool = True, _executor=None) -> FleetResult:
    """Allocate W_0 across the fleet (module docstring); ``workers``/``scheduler`` run the
    per-chunk work on Dask (:mod:`.distributed`).

    An infeasible fleet (status ``infeasible``) still gets an allocation of W_0 among the
    loops that can be served (the largest servable set), by the same method; the others
    get nothing and are named in ``unserved``."""
    import contextlib

    from .distributed import Executor

    check_choice("cost", cost, COSTS)
    opt = options or SolveOptions()
    t0 = time.perf_counter()
    w0 = fleet.total_bandwidth_hz
    ctx = (contextlib.nullcontext(_executor) if _executor is not None
           else Executor(workers=workers, scheduler=scheduler))
    with ctx as ex:
        chunk = ex.chunk_size(fleet.n_loops, opt.chunk)
        idx = _chunks(fleet.n_loops, chunk)
        sizes = [c.size for c in idx]
        tables = tables_for(fleet, opt.loss_points)
        if cost == "p1":
            from .p1cost import p1_curves

            whole = p1_curves(fleet, points=min(opt.points, 8), variant=opt.variant)
            cc = ChunkedCurves(ex, ex.put([whole.take(c) for c in idx]), sizes)
        else:  # the chunks' curves stay where they are computed
            cc = ChunkedCurves(ex, ex.keep(curves_chunk, [
                (fleet.take(c), tables, opt.points, fleet.n_loops, opt.variant) for c in idx]),
                sizes)
        facts = cc.map(chunk_facts)
        w_need = np.concatenate([f[0] for f in facts])
        convex = np.concatenate([f[3] for f in facts])
        served = _serve_set(w_need, w0)
        need_all = float(np.sum(w_need)) if np.all(np.isfinite(w_need)) else float("inf")
        n = fleet.n_loops
        nan = np.full(n, np.nan)
        if not served.all():
            curves = cc.gather()
            cc.release()
            unserved = tuple(fleet.names[i] for i in np.flatnonzero(~served))
            short = need_all - w0   # +inf when some loop is out of reach (NEED_CAP)
            w, w_u, loss = np.zeros(n), nan.copy(), nan.copy()
            c_lo, c_hi, stable = np.full(n, np.inf), np.full(n, np.inf), np.zeros(n, bool)
            cap_err, marg = nan.copy(), nan.copy()
            sub = None
            if served.any():  # the servable loops share W_0 at least cost (same method)
                keep = np.flatnonzero(served)
                sub = solve_fleet(fleet.take(keep), cost=cost, options=opt, baselines=False,
                                  _executor=ex)
                w[keep], w_u[keep], loss[keep] = sub.w, sub.w_u, sub.loss
                c_lo[keep], c_hi[keep], stable[keep] = sub.cost_lower, sub.cost, sub.stable
                cap_err[keep] = sub.capacity_error
                marg[keep] = sub.marginal
            return FleetResult(fleet, "infeasible", None if sub is None else sub.allocation,
                               w, w_u, w - w_u, loss, c_hi, c_lo, stable,
                               w_need, convex, unserved, short, curves,
                               curves.kind, time.perf_counter() - t0, ex.name,
                               variant=opt.variant, capacity_error=cap_err,
                               warnings=capacity_warnings(fleet, cap_err, opt.variant),
                               marginal_price=None if sub is None else sub.marginal_price,
                               marginal_price_bracket=(None if sub is None
                                                       else sub.marginal_price_bracket),
                               marginal=marg)
        evaluate = None
        if cost == "loss_aware":
            def evaluate(w):
                parts = ex.map(design_chunk, [(fleet.take(c), tables, w[c], opt.variant)
                                              for c in idx])
                return None, np.concatenate([p[3] for p in parts])

        graded = opt.graded
        if graded and opt.graded_small and fleet.n_loops < opt.graded_small[0]:
            graded = (max(graded[0], opt.graded_small[1]), graded[1])
        if graded and opt.graded_total:
            total, most = opt.graded_total
            graded = (max(graded[0], min(most, total // max(fleet.n_loops, 1))), graded[1])
        passes = [(p, f, False) for p, f in opt.refine] + (
            [(*graded, True)] if graded else [])
        passes = passes if cost == "loss_aware" else []
        alloc = first = allocate(cc, w0, evaluate=evaluate, gap_tol=opt.gap_tol,
                                 convex=convex, fallback=not passes)
        for j, (pts, fac, graded) in enumerate(passes):
            s_lo, s_hi = alloc.extra["dual_segment"]
            refined = ChunkedCurves(ex, ex.keep(refine_chunk, [
                (fleet.take(c), tables, h, alloc.w[c], s_lo[c], s_hi[c], pts, fac, opt.variant,
                 graded) for c, h in zip(idx, cc.handles, strict=True)]), sizes)
            cc.release()
            cc = refined
            alloc = allocate(cc, w0, evaluate=evaluate, gap_tol=opt.gap_tol, convex=convex,
                             fallback=j == len(passes) - 1)
        # where a loop's dual best response sits off its allocation, the step bound loses
        # the price times the width of the response's segment, far from the graded grid:
        # small fleets (where one loop's share of the gap is not averaged away) grade a
        # grid around each such response and allocate again
        responses = 0
        for _ in range(opt.response_passes if cost == "loss_aware" and passes else 0):
            if alloc.gap <= opt.response_gap or fleet.n_loops > opt.response_loops:
                break
            s_lo, s_hi = alloc.extra["dual_segment"]
            off = ~((s_lo < alloc.w) & (alloc.w <= s_hi))
            if not off.any():
                break
            mid = np.where(s_lo > 0, np.sqrt(np.maximum(s_lo, 1e-300) * s_hi), s_hi)
            centre = np.where(off, mid, alloc.w)
            refined = ChunkedCurves(ex, ex.keep(refine_chunk, [
                (fleet.take(c), tables, h, centre[c], s_lo[c], s_hi[c],
                 opt.response_grid[0], opt.response_grid[1], opt.variant, True)
                for c, h in zip(idx, cc.handles, strict=True)]), sizes)
            cc.release()
            cc = refined
            again = allocate(cc, w0, evaluate=evaluate, gap_tol=opt.gap_tol, convex=convex,
                             fallback=True)
            responses += 1
            if again.upper <= alloc.upper or again.lower > alloc.lower:
                # the curves only gained points: the new lower bound is valid, and the
                # better of the two allocations is kept (with the larger lower bound)
                keep = again if again.upper <= alloc.upper else alloc
                alloc = Allocation(keep.w, keep.cost, keep.upper,
                                   min(max(again.lower, alloc.lower), keep.upper),
                                   0.0, again.dual_price, again.history, keep.method,
                                   again.extra)
                alloc = replace(alloc, gap=(alloc.upper - alloc.lower) / alloc.upper
                                if alloc.upper > 0 else 0.0)
        alloc.extra["response_passes"] = responses
        curves = cc.gather()   # for the result only (after the allocation)
        cc.release()
        if cost == "loss_aware":
            parts = ex.map(design_chunk, [(fleet.take(c), tables, alloc.w[c], opt.variant)
                                          for c in idx])
            w_u = np.concatenate([p[0] for p in parts])
            loss = np.concatenate([p[1] for p in parts])
            c_lo = np.concatenate([p[2] for p in parts])
            c_hi = np.concatenate([p[3] for p in parts])
            cap_err = np.concatenate([p[4] for p in parts])
            marg = ex.map(marginal_chunk, [(fleet.take(c), tables, alloc.w[c], c_hi[c],
                                            opt.variant) for c in idx])
            m_right, m_left, m_mid = (np.concatenate([p[j] for p in marg]) for j in range(3))
        else:
            from .curves import capacity_error
            from .p1cost import p1_designs

            w_u, loss, c_lo, c_hi, p1_stable = p1_designs(fleet, alloc.w, variant=opt.variant)
            cap_err = capacity_error(LinkArrays.from_fleet(fleet, opt.variant), w_u,
                                     alloc.w - w_u)
            m_right = m_left = m_mid = np.full(fleet.n_loops, np.nan)
        executor = ex.name
    upper = float(np.sum(c_hi))
    lower = min(alloc.lower, upper)
    gap = (upper - lower) / upper if upper > 0 else 0.0
    extra = {k: v for k, v in alloc.extra.items() if k != "dual_segment"}
    alloc = Allocation(alloc.w, c_hi, upper, lower, gap, alloc.dual_price, alloc.history,
                       alloc.method, extra | {"first_pass_gap": first.gap})
    status = "optimal" if gap <= opt.gap_tol else "bound"
    stable = np.isfinite(c_hi) if cost == "loss_aware" else p1_stable
    # the loops strictly inside (their need, W_0): there -dV_i/dW_i equals the shadow price
    inner = (alloc.w * (1 - PRICE_STEP) > w_need) & np.isfinite(m_mid)
    m_price = float(np.median(m_mid[inner])) if inner.any() else None
    m_bracket = ((float(np.min(m_right[inner])), float(np.max(m_left[inner])))
                 if inner.any() else None)
    res = FleetResult(fleet, status, alloc, alloc.w, w_u, alloc.w - w_u, loss, c_hi, c_lo,
                      stable, w_need, convex, (), 0.0, curves, curves.kind,
                      time.perf_counter() - t0, executor, variant=opt.variant,
                      capacity_error=cap_err,
                      warnings=capacity_warnings(fleet, cap_err, opt.variant),
                      marginal_price=m_price, marginal_price_bracket=m_bracket,
                      marginal=np.where(inner, m_mid, np.nan))
    if baselines:
        res = _with(res, baselines=run_baselines(res, tables))
        res = _with(res, seconds=time.perf_counter() - t0)
    return res


def capacity_warnings(fleet: Fleet, cap_err: np.ndarray, variant: str) -> tuple[str, ...]:
    """One line per fleet (not per loop) when Theorem 1's closed form is off by more than
    :data:`~.curves.CAPACITY_WARN` (relative) at some loop's split."""
    bad = np.flatnonzero(~(np.nan_to_num(cap_err, nan=0.0) <= CAPACITY_WARN))
    if not bad.size:
        return ()
    worst = int(bad[np.argmax(np.where(np.isfinite(cap_err[bad]), cap_err[bad], np.inf))])
    names = ", ".join(fleet.names[i] for i in bad[:5]) + (" ..." if bad.size > 5 else "")
    used = ("the design uses the exact capacity" if variant == "exact" else
            "the design uses this closed form (--variant derived): its capacities, losses "
            "and costs are off accordingly; --variant exact avoids it")
    return (f"Theorem 1's closed-form capacity is off by more than {CAPACITY_WARN:g} "
            f"(relative) against the exact capacity at {bad.size} of {fleet.n_loops} loops' "
            f"splits (worst: {fleet.names[worst]}, {cap_err[worst]:.3g}; {names}); {used}",)


def _with(res: FleetResult, **kw) -> FleetResult:
    from dataclasses import replace

    return replace(res, **kw)
