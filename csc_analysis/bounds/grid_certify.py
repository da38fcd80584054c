"""Certify P1 at every point of a grid, using the grid's structure (issue: certified maps).

:func:`certify_grid` brackets J* = min P1 at every instance of a batched
:class:`~csc_analysis.model.design.P1Problem`; it spends the global solver
(:func:`~csc_analysis.bounds.global_opt.certify_p1`, whichever variant
``problem.stability`` names and whichever ``solver``) only where what the grid already
knows leaves the bracket wider than ``gap``. The instances are split into **lines**
(:func:`rho_lines`): instances equal in everything but rho. Along a line, with
rho_1 < rho_2 < ... (validity of each step):

1. **Monotonicity in rho.** rho enters P1 only through P1c, ``F_rho <= rho |X^|_P^2``
   (and, in the stability variants, through ``rate <= rho``): every condition loosens as
   rho grows, the cost J does not involve rho. So the feasible set at rho_i lies inside
   the one at rho_j >= rho_i and **J*(rho) is non-increasing**. Hence

   * a lower bound on J*(rho_j) bounds J*(rho_i) for every rho_i <= rho_j (``lower``
     propagates down the line: ``lower_i = max_{j >= i} lower_j``);
   * a design feasible at rho_i is feasible at every rho_j >= rho_i with the same cost
     (``upper`` propagates up) -- every such design is nonetheless re-evaluated at the
     point by :func:`~csc_analysis.model.design.evaluate_designs` (all candidates of a line
     at all its points in one batched call) and kept only where every residual is <= 0;
   * P1 certified infeasible at rho_j is infeasible at every rho_i <= rho_j.

2. **The least loss is shared.** P1 = V(eps_min) and the reachable losses come from P1b,
   P1d and Theorem 1's domain only (:mod:`.loss_reduction`), none of which involves rho:
   :func:`~.loss_reduction.reachable_loss` runs once per line and is handed to every
   certificate of the line (it was half of a point's certificate time, measured in
   ``benchmarks/README.md``).

3. **Infeasibility analytically, once per line** (:func:`_gain_independent_floor`, the one
   place this module reaches into the reduced model): Theorem 4's gain-independent floor at
   the least loss's lower end does not depend on rho; every point of the line with rho
   below it is certified infeasible without a solver (the same test, with the same margin,
   as :func:`certify_p1`'s step 2).

4. **Bisection on the line.** The largest rho is certified first (its lower bound
   covers the whole line), then the smallest rho not yet settled, then, between two
   directly certified points, the middle of the points whose propagated bracket is still
   wider than ``gap`` -- until none is. A point between two certified ones is settled
   without a solver when the upper end's lower bound and the lower end's design are
   within ``gap`` of each other: where J* is flat in rho (P1c not binding, or neighbouring
   rho close together). On the report's default grid P1c binds almost everywhere and J*
   falls by 0.1-3 % from one rho to the next, so most feasible points still need their
   own certificate there (``benchmarks/README.md``). Each certificate is warm-started from the best
   verified design known at that point (the neighbours' and the DE designs'), and its
   own verified design joins the line's candidates.

5. **Other valid bounds** (``lower_bounds``, e.g. the sweep's convex or gain-branch bound,
   each a certified lower bound on J* at its point) enter ``lower_i`` by the larger; a
   bound is a pre-filter: where it already meets the gap against a verified design, no
   certificate runs.

Every point ends ``optimal`` (verified bracket within ``gap``), ``infeasible``,
``time_limit`` (a direct certificate at the point stopped on its limit: the bracket,
still valid, is wider) or ``error`` (a certificate failed at the point: no bound from it).
What was measured and what did not pay (one SCIP model per line with rho changed in place)
is in ``benchmarks/README.md``.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from ..errors import InvalidArgumentError
from ..model.design import P1Problem, evaluate_designs
from ..validation import check_in_range, check_positive
from .global_opt import ERROR, INFEASIBLE, OPTIMAL, TIME_LIMIT, certify_p1
from .loss_reduction import REACHABLE, UNREACHABLE, ReachableLoss, reachable_loss

#: how a point's bracket was obtained
DIRECT = "direct"            # a certificate ran at the point
PROPAGATED = "propagated"    # from the line's other points (and the given bounds)
ANALYTIC = "analytic"        # infeasible without a solver (bandwidth part or Theorem 4 floor)
SOURCES: tuple[str, ...] = (DIRECT, PROPAGATED, ANALYTIC)

#: same relative margin as certify_p1's floor test
_FLOOR_MARGIN = 1e-12
#: solver="auto": Gurobi's limit before SCIP takes over [work units, about 1-3 CPU s each]
AUTO_FIRST_S = 0.3
#: solver="auto": the package's own branch and bound (bounds.poly_bnb) runs, after Gurobi
#: where installed and before SCIP, with this limit [s] (of CPU time and of wall time, whichever
#: comes first: bounds.poly_bnb.certify_bnb), at points whose search cube
#: (the gain box within the ball P1c implies) has a half width of at most AUTO_BNB_MAX_CUBE:
#: there it closed 1e-3 in 0.1-0.3 CPU s at every sample point, 2-5x less than SCIP (Gurobi,
#: where installed, closes them in ~0.1 s); on larger cubes it closes some points in 1-9 s
#: where SCIP stops above the gap but stalls at others (on the line D_c,max = 0.08 s, r = 6:
#: 2 of 11 within 2 s, 40 % more CPU than SCIP alone), and where the gain box itself bounds
#: the search it stalls at most (benchmarks/README.md)
AUTO_BNB_S = 2.0
AUTO_BNB_MAX_CUBE = 3.0


@dataclass(frozen=True)
class Design:
    """A candidate design: gain K (m, n) and split (w_u, w_d) [Hz]."""

    gain: np.ndarray
    w_u: float
    w_d: float
    origin: str = "given"


@dataclass(frozen=True, eq=False)
class PointCertificate:
    """The bracket at one instance (``kind = "bound"``): ``lower <= J* <= upper``.

    ``upper`` is the cost of ``design`` re-evaluated at this instance with every residual
    <= 0 (inf without one); ``lower`` the largest valid lower bound (inf: certified
    infeasible; nan: none). ``source`` is one of :data:`SOURCES`; ``seconds`` the wall time
    of the certificate run at this point (0 when none ran); ``lower_from`` the instance
    whose certificate gave ``lower`` (-1: a given bound or none).
    """

    status: str
    lower: float
    upper: float
    gap: float
    design: Design | None
    packet_loss: float
    source: str
    seconds: float
    lower_from: int
    nodes: int = 0
    reason: str = ""
    kind: str = "bound"


@dataclass(frozen=True, eq=False)
class GridCertificate:
    """:func:`certify_grid`'s result: one :class:`PointCertificate` per instance, and the
    work it took (``direct``: certificates run; ``lines``; ``seconds``: wall time)."""

    points: tuple[PointCertificate, ...]
    direct: int
    lines: int
    seconds: float
    stats: dict = field(default_factory=dict)


def rho_lines(problem: P1Problem) -> list[np.ndarray]:
    """Instances of ``problem`` grouped into lines that differ only in rho, each sorted by
    rho (ascending); instances equal in rho too form separate lines of one."""
    i_n = problem.n_instances
    per = [problem.estimate, problem.d_max_s, problem.bits, problem.lambda_u,
           problem.total_bandwidth_hz, problem.box_lower, problem.box_upper, problem.c_d,
           *(np.asarray(getattr(lp, f), float) for lp in (problem.uplink, problem.downlink)
             for f in ("theta", "snr_linear", "beta"))]
    keys: dict[bytes, list[int]] = {}
    for i in range(i_n):
        k = b"|".join(np.ascontiguousarray(np.asarray(a, float)[i]).tobytes() for a in per)
        keys.setdefault(k, []).append(i)
    out = []
    for members in keys.values():
        members = sorted(members, key=lambda j: float(problem.rho[j]))
        line: list[int] = []
        for j in members:  # equal rho: a new line (no propagation between equal points)
            if line and float(problem.rho[line[-1]]) == float(problem.rho[j]):
                out.append(np.array(line))
                line = []
            line.append(j)
        out.append(np.array(line))
    return sorted(out, key=lambda a: int(a[0]))


def _gain_independent_floor(prob: P1Problem, loss: ReachableLoss) -> float:
    """A floor, over every gain, of the stability condition's left side at the least loss's
    lower end for instance 0 (it does not depend on rho; below it no gain meets the
    condition at any reachable loss): Theorem 4's (:func:`~.global_model.rate_floor`) where
    the problem has P1c, the exact rate's (:func:`~.lmi.analytic_rate_lower_bound`) where it
    has the mean-square condition, the larger of the two for ``both`` (the same tests as
    :func:`~.global_opt.certify_p1`'s)."""
    from ..model.stability import uses_mean_square, uses_theorem4
    from .global_model import rate_floor, reduced_data
    from .lmi import analytic_rate_lower_bound

    floor = -np.inf
    if uses_theorem4(prob.stability):
        floor = float(rate_floor(reduced_data(prob, loss.eps_lower)))
    if uses_mean_square(prob.stability):
        floor = max(floor, analytic_rate_lower_bound(prob.a_tilde, prob.b_tilde,
                                                     loss.eps_lower)[0])
    return floor


def _check(gap, time_limit_s):
    gap = float(check_in_range("gap", gap, 0.0, 1.0, low_open=True, high_open=True))
    return gap, float(check_positive("time_limit_s", time_limit_s, "s"))


def _as_design(entry, origin: str) -> Design | None:
    if entry is None:
        return None
    if isinstance(entry, Design):
        return entry
    gain = getattr(entry, "gain", None)
    w_u, w_d = getattr(entry, "w_u", None), getattr(entry, "w_d", None)
    if gain is None or w_u is None or w_d is None:
        raise InvalidArgumentError(f"a design needs gain, w_u and w_d; got {entry!r}")
    return Design(np.asarray(gain, float), float(w_u), float(w_d), origin)


class _Line:
    """The state of one line during :func:`certify_grid`."""

    def __init__(self, prob: P1Problem, idx: np.ndarray, gap: float, hints: np.ndarray):
        self.prob, self.idx, self.gap = prob, idx, gap
        self.n = idx.size
        self.rho = prob.rho.astype(float)
        self.hint = hints
        self.direct: dict[int, object] = {}   # local index -> CertifyResult
        self.infeasible_below = -1            # local indices <= this are infeasible
        self.reason_infeasible: dict[int, tuple[str, str]] = {}
        self.candidates: list[Design] = []
        self.cost = np.full((self.n, 0), np.inf)  # candidates' verified cost at each point
        self.eps = np.full((self.n, 0), np.nan)

    def add(self, designs: list[Design]) -> None:
        """Evaluate new candidates at every point of the line (one batched call)."""
        designs = [d for d in designs if d is not None]
        if not designs:
            return
        m, n = self.prob.n_inputs, self.prob.n_states
        k = np.stack([np.asarray(d.gain, float).reshape(m, n) for d in designs])
        kk = np.broadcast_to(k, (self.n, *k.shape))
        wu = np.broadcast_to([d.w_u for d in designs], (self.n, len(designs)))
        wd = np.broadcast_to([d.w_d for d in designs], (self.n, len(designs)))
        in_box = np.all(np.abs(k) <= self.prob.gain_bound, axis=(1, 2))
        ev = evaluate_designs(self.prob, kk, np.array(wu), np.array(wd))
        ok = ev.feasible & in_box[None, :] & np.isfinite(ev.cost)
        self.candidates += designs
        self.cost = np.concatenate([self.cost, np.where(ok, ev.cost, np.inf)], axis=1)
        self.eps = np.concatenate([self.eps, ev.packet_loss], axis=1)

    def upper(self, i: int) -> tuple[float, int]:
        if not self.candidates:
            return np.inf, -1
        j = int(np.argmin(self.cost[i]))
        return float(self.cost[i, j]), j

    def lower(self, i: int) -> tuple[float, int]:
        """The largest lower bound at local point i: its hint, and the certificates at
        rho_j >= rho_i (monotonicity, module docstring)."""
        if i <= self.infeasible_below:
            return np.inf, -2
        best, src = (float(self.hint[i]) if np.isfinite(self.hint[i]) else -np.inf), -1
        for j, res in self.direct.items():
            # a bound of the problem without any stability condition (mean_square settled
            # by the relaxation) holds at every rho of the line, not only below rho_j
            anywhere = bool(res.checks.get("lower_independent_of_rho", False))
            if (j >= i or anywhere) and res.status != ERROR and np.isfinite(res.lower) \
                    and res.lower >= 0 and res.lower > best:
                best, src = float(res.lower), j
        return best, src

    def bracket_gap(self, i: int) -> float:
        lo, _ = self.lower(i)
        up, _ = self.upper(i)
        if np.isinf(lo) and lo > 0:
            return 0.0
        if not np.isfinite(up) or not np.isfinite(lo) or up <= 0:
            return np.inf
        return (up - lo) / up

    def settled(self, i: int) -> bool:
        return i <= self.infeasible_below or self.bracket_gap(i) <= self.gap


def certify_grid(problem: P1Problem, *, gap: float = 1e-3, time_limit_s: float = 5.0,
                 designs=None, lower_bounds=None, solver: str = "scip",
                 propagate: bool = True, progress=None) -> GridCertificate:
    """Bracket J* at every instance of ``problem`` (module docstring).

    Parameters
    ----------
    problem : a :class:`~csc_analysis.model.design.P1Problem` (any variant).
    gap : relative gap (upper - lower)/upper to reach at every point, in (0, 1).
    time_limit_s : limit of each certificate's branch and bound [s], > 0.
    designs : None or one entry per instance: None, or an object with ``gain``, ``w_u``,
        ``w_d`` (e.g. a DE result); each is re-evaluated at every point of its line.
    lower_bounds : None or one valid lower bound on J* per instance (NaN: none), e.g. the
        sweep's convex or gain-branch bound.
    solver : passed to :func:`~.global_opt.certify_p1` (``"scip"``, ``"gurobi"``,
        ``"both"``, ``"bnb"``), or ``"auto"`` (:func:`_certify_point`: Gurobi where installed,
        the package's branch and bound where its search cube is small, then SCIP).
    propagate : False certifies every point directly (the reference the tests and the
        benchmark compare with); the least loss is still shared.
    progress : None or a callable ``f(done_points)`` called after each line.
    """
    gap, time_limit_s = _check(gap, time_limit_s)
    if not isinstance(problem, P1Problem):
        raise InvalidArgumentError(f"problem must be a P1Problem, got {type(problem).__name__}")
    i_n = problem.n_instances
    if designs is not None and len(designs) != i_n:
        raise InvalidArgumentError(f"designs must have one entry per instance ({i_n}), got "
                                   f"{len(designs)}")
    hints = np.full(i_n, np.nan) if lower_bounds is None else \
        np.asarray(lower_bounds, float).reshape(-1)
    if hints.size != i_n:
        raise InvalidArgumentError(f"lower_bounds must have one entry per instance ({i_n}), "
                                   f"got {hints.size}")
    if solver == "bnb":  # before any work: the branch and bound covers one input, P1c
        from .poly_bnb import applicable

        why = applicable(problem)
        if why:
            raise InvalidArgumentError(f"solver 'bnb': {why}; use solver 'scip' or 'auto'")
    t0 = time.perf_counter()
    lines = rho_lines(problem) if propagate else [np.array([i]) for i in range(i_n)]
    out: list[PointCertificate | None] = [None] * i_n
    n_direct = 0
    losses: dict[bytes, ReachableLoss] = {}
    for idx in lines:
        line_prob = problem.take(idx)
        line_designs = [] if designs is None else [_as_design(designs[i], "given") for i in idx]
        # the least loss is shared by the points that differ only in rho (step 2); without
        # propagation, by the single-point lines of one (D_c,max, ...) alike
        key = _loss_key(line_prob)
        if key not in losses:
            losses[key] = reachable_loss(line_prob.instance(0))
        res, nd = _certify_line(line_prob, gap, time_limit_s, line_designs, hints[idx],
                                solver, losses[key])
        n_direct += nd
        for k, i in enumerate(idx):
            out[int(i)] = _reindex(res[k], idx)
        if progress is not None:
            progress(int(idx.size))
    pts = tuple(out)  # type: ignore[arg-type]
    return GridCertificate(pts, n_direct, len(lines), time.perf_counter() - t0,
                           _stats(pts))


def _loss_key(prob: P1Problem) -> bytes:
    """Everything of instance 0 that the reachable losses depend on (not rho)."""
    parts = [prob.d_max_s[:1], prob.bits[:1], prob.lambda_u[:1], prob.total_bandwidth_hz[:1],
             prob.c_d[:1], *(np.asarray(getattr(lp, f), float)[:1]
                             for lp in (prob.uplink, prob.downlink)
                             for f in ("theta", "snr_linear", "beta"))]
    return prob.variant.encode() + b"|" + b"|".join(np.asarray(p, float).tobytes()
                                                   for p in parts)


def _reindex(pc: PointCertificate, idx: np.ndarray) -> PointCertificate:
    """``lower_from`` from the line's local index to the problem's instance number."""
    lf = pc.lower_from
    new = int(idx[lf]) if lf >= 0 else lf
    return PointCertificate(pc.status, pc.lower, pc.upper, pc.gap, pc.design, pc.packet_loss,
                            pc.source, pc.seconds, new, pc.nodes, pc.reason)


def _certify_line(prob: P1Problem, gap: float, time_limit_s: float, designs, hints,
                  solver: str, loss: ReachableLoss):
    """The points of one line (sorted by rho), module docstring steps 1-5; returns the
    :class:`PointCertificate` of each (``lower_from`` local) and the number of
    certificates run."""
    n = prob.n_instances
    line = _Line(prob, np.arange(n), gap, np.asarray(hints, float))
    if loss.status == UNREACHABLE:
        return [_infeasible(f"no feasible bandwidth split: {loss.reason}")] * n, 0
    if loss.status != REACHABLE:
        return [_error(f"bandwidth part: {loss.reason}")] * n, 0
    line.add(designs)
    floor = _gain_independent_floor(prob, loss)
    below = np.flatnonzero(floor > line.rho * (1 + _FLOOR_MARGIN))
    if below.size:
        line.infeasible_below = int(below.max())
        why = (f"the gain-independent floor of the stability condition at the least loss "
               f"({floor:.9g}) exceeds rho: no gain meets it")
        for i in range(line.infeasible_below + 1):
            line.reason_infeasible[i] = (ANALYTIC, why)
    n_direct = 0

    def run(i: int) -> None:
        nonlocal n_direct
        up, j = line.upper(i)
        warm = None
        if j >= 0 and np.isfinite(up):
            d = line.candidates[j]
            warm = SimpleNamespace(gain=d.gain, packet_loss=float(line.eps[i, j]))
        res = _certify_point(prob, i, gap, time_limit_s, warm, loss, solver)
        n_direct += 1
        line.direct[i] = res
        if res.status == INFEASIBLE:
            line.infeasible_below = max(line.infeasible_below, i)
            for k in range(i + 1):
                line.reason_infeasible.setdefault(k, (DIRECT if k == i else PROPAGATED,
                                                      res.reason))
        elif res.verified:
            line.add([Design(res.gain, float(res.w_u), float(res.w_d), f"certificate {i}")])

    top = n - 1
    if top > line.infeasible_below and not line.settled(top):
        run(top)
    # the smallest rho not settled (walking up while certificates say infeasible)
    while True:
        open_ = [i for i in range(line.infeasible_below + 1, n) if not line.settled(i)
                 and i not in line.direct]
        if not open_:
            break
        lo = open_[0]
        run(lo)
        if line.direct[lo].status != INFEASIBLE:
            break
    ends = sorted(set(line.direct) | {top})
    stack = list(itertools.pairwise(ends))
    while stack:
        a, b = stack.pop()
        inner = [i for i in range(max(a, line.infeasible_below) + 1, b)
                 if not line.settled(i) and i not in line.direct]
        if not inner:
            continue
        mid = 0.5 * (a + b)
        # the middle; on a tie the upper one (its lower bound then covers the points below
        # it, whose designs come from the certified end a)
        m = min(inner, key=lambda i: (abs(i - mid), -i))
        run(m)
        stack += [(a, m), (m, b)]
    # every point that is still open has had its own certificate (the bisection visits
    # each unsettled interior point); collect the brackets
    return [_point(line, i) for i in range(n)], n_direct


def gurobi_available() -> bool:
    """Whether gurobipy imports (for ``solver="auto"``)."""
    try:
        import gurobipy  # noqa: F401
    except ImportError:
        return False
    return True


def _bnb_first(prob, i, loss) -> bool:
    """Whether ``"auto"`` runs :mod:`.poly_bnb` first at local point i: a problem it covers
    whose search cube (the gain box within P1c's ball) has a half width of at most
    :data:`AUTO_BNB_MAX_CUBE`."""
    from .poly_bnb import applicable, gain_problem

    one = prob.instance(i)
    return not applicable(one) and gain_problem(one, loss.eps_lower).box <= AUTO_BNB_MAX_CUBE


def _certify_point(prob, i, gap, time_limit_s, warm, loss, solver):
    """One certificate at local point i. ``"auto"`` runs stages until one settles the point
    (optimal or infeasible): Gurobi with a work limit of :data:`AUTO_FIRST_S` where gurobipy
    is installed (it closes easy points in ~0.1 CPU s), then, where :func:`_bnb_first`, the
    package's branch and bound (``solver="bnb"``) with a limit of :data:`AUTO_BNB_S`,
    then SCIP with ``time_limit_s``; each stage is warm-started from the verified design of
    the stage before, and the brackets are combined by :func:`~.global_gurobi.combine`
    (each end valid on its own; brackets that do not overlap are an error). Without
    gurobipy the branch and bound comes first (where it runs); Gurobi's model and the
    branch and bound are Theorem 4's only, so other stability conditions go to SCIP."""
    kw = {"gap": gap, "instance": i, "cross_check": False, "loss": loss}
    if solver != "auto":
        return certify_p1(prob, time_limit_s=time_limit_s, warm_start=warm, solver=solver,
                          **kw)
    stages = []
    if prob.stability == "theorem4" and gurobi_available():
        stages.append(("gurobi", min(AUTO_FIRST_S, time_limit_s)))
    if _bnb_first(prob, i, loss):
        stages.append(("bnb", AUTO_BNB_S))
    stages.append(("scip", time_limit_s))
    from .global_gurobi import combine

    t0 = time.perf_counter()
    acc = None
    for name, limit in stages:
        res = certify_p1(prob, time_limit_s=limit, warm_start=warm, solver=name, **kw)
        if res.verified:
            warm = SimpleNamespace(gain=res.gain, packet_loss=res.packet_loss)
        if acc is None or acc.status == ERROR:  # an earlier stage's error is passed over
            acc = res
        else:  # a later stage's error, or brackets that do not overlap, is an error
            acc = combine(res, acc, time.perf_counter() - t0)
            if acc.status == ERROR:
                return acc
        if acc.status in (OPTIMAL, INFEASIBLE):
            return acc
    return acc


def _infeasible(reason: str, source: str = ANALYTIC, seconds: float = 0.0) -> PointCertificate:
    return PointCertificate(INFEASIBLE, np.inf, np.inf, 0.0, None, np.nan, source, seconds,
                            -1, 0, reason)


def _error(reason: str) -> PointCertificate:
    return PointCertificate(ERROR, np.nan, np.inf, np.inf, None, np.nan, DIRECT, 0.0, -1, 0,
                            reason)


def _point(line: _Line, i: int) -> PointCertificate:
    res = line.direct.get(i)
    seconds = float(res.seconds) if res is not None else 0.0
    nodes = int(res.nodes) if res is not None else 0
    if i <= line.infeasible_below:
        src, why = line.reason_infeasible.get(i, (PROPAGATED, "infeasible at a larger rho"))
        return _infeasible(why, src, seconds)
    lo, lf = line.lower(i)
    up, j = line.upper(i)
    design = line.candidates[j] if j >= 0 and np.isfinite(up) else None
    eps = float(line.eps[i, j]) if design is not None else np.nan
    lo_v = lo if np.isfinite(lo) else np.nan
    g = line.bracket_gap(i)
    source = DIRECT if res is not None else PROPAGATED
    if np.isfinite(up) and np.isfinite(lo) and lo > up * (1 + 1e-9):
        return PointCertificate(ERROR, lo_v, up, np.inf, design, eps, source, seconds, lf,
                                nodes, "a lower bound exceeds a verified design's cost")
    if g <= line.gap and design is not None:
        return PointCertificate(OPTIMAL, lo_v, up, g, design, eps, source, seconds, lf, nodes)
    if res is not None and res.status == ERROR and not np.isfinite(lo):
        return PointCertificate(ERROR, lo_v, up, g, design, eps, source, seconds, lf, nodes,
                                res.reason)
    why = (res.reason if res is not None and res.reason else
           "the propagated bracket is wider than the gap")
    return PointCertificate(TIME_LIMIT, lo_v, up, g, design, eps, source, seconds, lf, nodes,
                            why)


def _stats(points) -> dict:
    sec = np.array([p.seconds for p in points if p.source == DIRECT], float)
    st = [p.status for p in points]
    return {"counts": {s: st.count(s) for s in (OPTIMAL, INFEASIBLE, TIME_LIMIT, ERROR)},
            "sources": {s: sum(p.source == s for p in points) for s in SOURCES},
            "direct_seconds": {"sum": float(sec.sum()) if sec.size else 0.0,
                               "median": float(np.median(sec)) if sec.size else np.nan,
                               "max": float(sec.max()) if sec.size else np.nan,
                               "p90": float(np.quantile(sec, 0.9)) if sec.size else np.nan}}
