"""Certify P1's global optimum: a bracket [lower, upper] on min ``P1`` from SCIP, verified.

How (:func:`certify_p1`):

1. **Bandwidth part, exactly** (:mod:`.loss_reduction`): P1 = V(eps_min), V nondecreasing,
   and :func:`~.loss_reduction.reachable_loss` gives ``eps_lower <= eps_min`` and a split
   (W_u, W_d) verified by :func:`~csc_analysis.model.design.evaluate_designs` with loss
   ``eps_split`` (they differ by ~1e-11).
2. **Infeasibility, analytically** where it can be: if Theorem 4's gain-independent floor
   (:func:`~.global_model.rate_floor`) at ``eps_lower`` exceeds rho, no gain meets P1c at
   any reachable loss (status :data:`INFEASIBLE`, ``lower = inf``, no solver involved).
3. **Spatial branch and bound** (SCIP through PySCIPOpt, :mod:`.global_model`) on V at
   ``eps_lower``: its dual bound is a lower bound on V(eps_lower) <= V(eps_min) = min P1.
   An optional warm start (a DE design) is moved to ``eps_lower`` with
   :func:`~.loss_reduction.transfer_gain` (cheaper, still feasible) and handed to SCIP.
4. **Nothing the solver says is taken on faith.** SCIP's best gains, and the warm start,
   are moved to ``eps_split`` and re-evaluated with ``evaluate_designs`` at the verified
   split; a candidate that misses a constraint (SCIP's feasibility tolerance lets it step
   ~1e-9 outside P1c, and eps_split > eps_lower) is pulled back along the segment to a
   strictly feasible anchor (the warm start, K = 0, or the rate-minimising gain) by
   bisection until every residual is <= 0. ``upper`` is the recomputed cost of the best
   verified design; ``lower <= upper`` is checked (else :data:`ERROR`).

Tolerances and what they do to the bound (reported in :attr:`CertifyResult.tolerances`):

* ``limits/gap`` (relative gap at which SCIP stops) is half the requested gap, so that the
  verified bracket still meets ``gap`` after the incumbent's repair;
* ``numerics/feastol`` (SCIP's default, 1e-6, reported): SCIP treats points within it of
  a constraint as feasible (P1c is scaled so that this is 1e-6 of the room rho leaves);
  this only *enlarges* the set its dual bound covers, so the dual bound stays a lower
  bound of P1 (whose feasible set is smaller);
* the dual bound is computed from floating-point LP relaxations; to cover their rounding,
  ``lower`` is the dual bound times ``1 - LOWER_MARGIN`` (relative, :data:`LOWER_MARGIN`).
  That is the residual trust placed in the solver, and what the cross-checks test: the
  convex bound of :func:`~csc_analysis.bounds.lower_bound.p1_lower_bound` (flag
  ``below_convex_bound`` if lower is below it), DE designs over many seeds, and brute force
  on reduced problems (``tests/test_bounds_global_opt.py``).

The ``printed`` variant is certified where its forms are defined: Theorem 2's printed loss
is 0/0 at mu_u = mu_d; where the least-loss split is there (or within its cancellation),
:func:`certify_p1` raises :class:`~csc_analysis.errors.InvalidArgumentError`. Every other
printed form (Theorem 1, lambdaIneq1/2, Longeq_1 branches, rhoTheorem with B, the halved
terminal cost) enters as in :func:`evaluate_designs`.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InvalidArgumentError
from ..model.design import P1Problem, evaluate_designs
from ..validation import check_in_range, check_positive
from .global_model import DEFAULT_FORMULATION, Formulation, build_model, rate_floor, reduced_data
from .loss_reduction import REACHABLE, UNREACHABLE, ReachableLoss, reachable_loss, transfer_gain

OPTIMAL = "optimal"          # verified bracket within the requested gap
INFEASIBLE = "infeasible"    # P1 certified infeasible
TIME_LIMIT = "time_limit"    # stopped on the time limit: the bracket reached so far
ERROR = "error"              # something failed; ``reason`` says what
STATUSES: tuple[str, ...] = (OPTIMAL, INFEASIBLE, TIME_LIMIT, ERROR)

LOWER_MARGIN = 1e-9     # relative margin taken off SCIP's dual bound
SOLVER_NAME = "SCIP"


@dataclass(frozen=True, eq=False)
class CertifyResult:
    """Result of :func:`certify_p1` for one instance (``kind = "bound"``: a bracket).

    ``lower <= min P1 <= upper``: ``lower`` from the solver's dual bound (or ``inf`` when
    P1 is certified infeasible), ``upper`` the recomputed cost of the best verified design
    (``inf`` when none). ``gap = (upper - lower) / upper``. ``gain`` (m, n), ``w_u``,
    ``w_d`` [Hz] and ``packet_loss`` describe that verified design (None when there is
    none); ``verified`` says whether a design passed :func:`evaluate_designs`.
    """

    status: str
    lower: float
    upper: float
    gap: float
    gain: np.ndarray | None
    w_u: float | None
    w_d: float | None
    packet_loss: float | None
    verified: bool
    nodes: int
    seconds: float
    solver: str
    solver_status: str
    tolerances: dict[str, float]
    loss: ReachableLoss | None
    checks: dict[str, object] = field(default_factory=dict)
    reason: str = ""
    kind: str = "bound"


def solver_version() -> str:
    """``"SCIP <version> (PySCIPOpt <version>)"``; raises ImportError without PySCIPOpt."""
    import pyscipopt

    return f"SCIP {pyscipopt.Model().version()} (PySCIPOpt {pyscipopt.__version__})"


def _evaluate(prob: P1Problem, gains, w_u: float, w_d: float):
    k = np.asarray(gains, dtype=float).reshape(1, -1, prob.n_inputs, prob.n_states)
    p = k.shape[1]
    return evaluate_designs(prob, k, np.full((1, p), w_u), np.full((1, p), w_d))


def _in_box(prob: P1Problem, gain) -> bool:
    return bool(np.all(np.abs(gain) <= prob.gain_bound))


def _anchors(prob: P1Problem, eps: float, warm, w_u: float, w_d: float) -> list[np.ndarray]:
    """Candidate strictly feasible points: the warm start, K = 0, and the gain of least
    Theorem 4 bound along the direction K = u X'/|X|^2 of the gain-independent floor (a
    bounded 1-D search on the rate computed by :func:`evaluate_designs`)."""
    import scipy.optimize

    from .global_model import fe_floor

    m, n = prob.n_inputs, prob.n_states
    out = [] if warm is None else [np.asarray(warm, float).reshape(m, n)]
    out.append(np.zeros((m, n)))
    d = reduced_data(prob, eps)
    u0 = -np.linalg.pinv(d.gram + fe_floor(d) * d.gram_m) @ d.g  # scaled input at X^
    x = prob.estimate[0]
    direction = np.outer(u0 * d.scale, x) / float(x @ x)
    big = float(np.max(np.abs(direction)))
    if big > 0:
        s_max = prob.gain_bound / big

        def rate(s):
            return float(_evaluate(prob, s * direction, w_u, w_d).rate_bound[0, 0])

        res = scipy.optimize.minimize_scalar(rate, bounds=(0.0, s_max), method="bounded",
                                             options={"xatol": 1e-10 * s_max})
        out.append(res.x * direction)
    return out


def verify_design(prob: P1Problem, gain, w_u: float, w_d: float, anchors=(),
                  iterations: int = 60):
    """Re-evaluate ``gain`` at the split (w_u, w_d) with :func:`evaluate_designs`; if it
    misses a constraint, bisect along the segment to the first feasible anchor.

    Returns ``(gain, cost, packet_loss, how)`` of a design whose every residual is <= 0 and
    whose gain is in the box, or None. ``how`` is ``"as given"`` or ``"repaired (...)"``.
    """
    k = np.clip(np.asarray(gain, float).reshape(prob.n_inputs, prob.n_states),
                -prob.gain_bound, prob.gain_bound)
    ev = _evaluate(prob, k, w_u, w_d)
    if ev.feasible[0, 0] and _in_box(prob, k):
        return k, float(ev.cost[0, 0]), float(ev.packet_loss[0, 0]), "as given"
    for a in anchors:
        a = np.asarray(a, float).reshape(k.shape)
        ea = _evaluate(prob, a, w_u, w_d)
        if not (ea.feasible[0, 0] and _in_box(prob, a)):
            continue
        lo, hi = 0.0, 1.0  # lo: feasible fraction towards k
        # bisection, 31 fractions per batched evaluation: each round divides the bracket
        # by 32 (as 5 halvings), so ceil(iterations / 5) rounds match ``iterations`` halvings
        for _ in range(-(-iterations // 5)):
            fr = lo + (hi - lo) * np.arange(1, 32) / 32.0
            e = _evaluate(prob, a[None] + fr[:, None, None] * (k - a)[None], w_u, w_d)
            bad = np.flatnonzero(~e.feasible[0])
            if bad.size:
                lo, hi = (float(fr[bad[0] - 1]) if bad[0] > 0 else lo), float(fr[bad[0]])
            else:
                lo = float(fr[-1])
        kk = a + lo * (k - a)
        e = _evaluate(prob, kk, w_u, w_d)
        if e.feasible[0, 0] and _in_box(prob, kk):
            return kk, float(e.cost[0, 0]), float(e.packet_loss[0, 0]), \
                f"repaired (segment fraction {lo:.12g} towards the solver's point)"
    return None


def _check_args(gap, time_limit_s):
    gap = float(check_in_range("gap", gap, 0.0, 1.0, low_open=True, high_open=True))
    time_limit_s = float(check_positive("time_limit_s", time_limit_s, "s"))
    return gap, time_limit_s


def certify_p1(problem: P1Problem, *, gap: float = 1e-4, time_limit_s: float = 60.0,
               warm_start=None, instance: int = 0, cross_check: bool = True,
               formulation: Formulation = DEFAULT_FORMULATION,
               loss: ReachableLoss | None = None, solver: str = "scip") -> CertifyResult:
    """Bracket the global optimum of P1 for one instance (module docstring).

    Parameters
    ----------
    problem : a :class:`~csc_analysis.model.design.P1Problem`.
    gap : relative gap ``(upper - lower) / upper`` to reach, in (0, 1).
    time_limit_s : limit of SCIP's branch and bound [s], > 0 (the bandwidth preprocessing,
        about 0.3 s, and the verification come on top).
    warm_start : a feasible design's gain K (m, n) or an object with a ``gain`` attribute
        (e.g. :class:`~csc_analysis.optimize.p1.DEResult`); it is verified like any other
        candidate and bounds the result from above.
    instance : which instance of a batched problem.
    cross_check : compare ``lower`` with the convex bound of
        :func:`~csc_analysis.bounds.lower_bound.p1_lower_bound` (``checks``).
    formulation : which formulation tricks to use (benchmarks).
    loss : :func:`~.loss_reduction.reachable_loss` of this instance, when the caller has
        it (it does not depend on rho: :mod:`.grid_certify` shares it along a line of rho).
    solver : ``"scip"`` (default), ``"gurobi"`` or ``"both"`` (:mod:`.global_gurobi`:
        the same reduced model on Gurobi; ``both`` requires the two brackets to overlap).

    Raises
    ------
    InvalidArgumentError
        For gap outside (0, 1), time_limit_s <= 0, or the printed variant at an instance
        where its Theorem 2 form is undefined (see the module docstring).
    """
    gap, time_limit_s = _check_args(gap, time_limit_s)
    if not isinstance(problem, P1Problem):
        raise InvalidArgumentError(f"problem must be a P1Problem, got {type(problem).__name__}")
    if solver != "scip":
        from .global_gurobi import certify_other
        return certify_other(solver, problem, gap=gap, time_limit_s=time_limit_s,
                             warm_start=warm_start, instance=instance, cross_check=cross_check,
                             loss=loss)
    prob = problem.instance(instance) if problem.n_instances > 1 else problem
    t0 = time.perf_counter()
    tol = {"gap": gap, "solver_gap": gap / 2, "lower_margin": LOWER_MARGIN,
           "loss_rounding_margin": 1e-12}
    warm = getattr(warm_start, "gain", warm_start)
    warm_eps = getattr(warm_start, "packet_loss", None)  # a DEResult carries its loss
    try:
        solver = solver_version()
    except ImportError as exc:
        return _result(ERROR, prob, t0, tol, None, solver="unavailable", solver_status="",
                       reason=f"PySCIPOpt is not installed ({exc})")
    loss = reachable_loss(prob) if loss is None else loss
    if loss.status == UNREACHABLE:
        return _result(INFEASIBLE, prob, t0, tol, loss, lower=np.inf, solver=solver,
                       solver_status="not run", reason=f"no feasible bandwidth split: "
                       f"{loss.reason}")
    if loss.status != REACHABLE:
        return _result(ERROR, prob, t0, tol, loss, solver=solver, solver_status="not run",
                       reason=f"bandwidth part: {loss.reason}")
    d_lo = reduced_data(prob, loss.eps_lower)
    floor = rate_floor(d_lo)
    checks: dict[str, object] = {"rate_floor": floor}
    if floor > d_lo.rho * (1 + 1e-12):
        return _result(INFEASIBLE, prob, t0, tol, loss, lower=np.inf, solver=solver,
                       solver_status="not run", checks=checks,
                       reason=f"Theorem 4's gain-independent floor at the least loss "
                       f"({floor:.9g}) exceeds rho = {d_lo.rho:g}: no gain meets P1c")
    # -- the verified warm start at the split
    anchors_up = _anchors(prob, loss.eps_min, None if warm is None else
                          transfer_gain(warm, _warm_loss(warm_eps, loss), loss.eps_min),
                          loss.w_u, loss.w_d)
    best = None
    if warm is not None:
        best = verify_design(prob, anchors_up[0], loss.w_u, loss.w_d, anchors_up[1:])
    # -- SCIP on V(eps_lower)
    sm = build_model(prob, loss.eps_lower, formulation)
    mdl = sm.model
    mdl.setParam("limits/gap", gap / 2)
    mdl.setParam("limits/time", time_limit_s)
    mdl.setParam("parallel/maxnthreads", 1)
    tol["feastol"] = float(mdl.getParam("numerics/feastol"))
    if best is not None:
        _add_start(mdl, sm, prob, transfer_gain(best[0], best[2], loss.eps_lower))
    try:
        with _quiet_stderr():  # SoPlex prints tolerance notes on fd 2 despite hideOutput
            mdl.optimize()
    except Exception as exc:  # a crashing solver yields no bound
        return _result(ERROR, prob, t0, tol, loss, solver=solver, solver_status="crashed",
                       design=best, checks=checks, reason=f"SCIP failed: "
                       f"{type(exc).__name__}: {exc}")
    st = mdl.getStatus()
    nodes = int(mdl.getNNodes())
    scale2 = sm.data.scale**2
    dual = float(mdl.getDualbound()) if st != "infeasible" else np.inf
    if st != "infeasible" and mdl.isInfinity(-dual):  # stopped before any bound: none
        dual = -np.inf
    lower = dual * scale2 * (1 - LOWER_MARGIN) if np.isfinite(dual) else dual
    if st == "infeasible":
        return _result(INFEASIBLE, prob, t0, tol, loss, lower=np.inf, solver=solver,
                       solver_status=st, nodes=nodes, checks=checks,
                       reason="SCIP proved the reduced problem infeasible at the least loss "
                       "(this rests on the solver's claim)")
    for sol in mdl.getSols()[:10]:
        k = np.array([mdl.getSolVal(sol, v) for v in sm.gain]).reshape(prob.n_inputs,
                                                                       prob.n_states)
        cand = verify_design(prob, transfer_gain(k, loss.eps_lower, loss.eps_min), loss.w_u,
                             loss.w_d, anchors_up)
        if cand is not None and (best is None or cand[1] < best[1]):
            best = cand
    upper = best[1] if best is not None else np.inf
    if np.isfinite(upper) and lower > upper:
        return _result(ERROR, prob, t0, tol, loss, lower=lower, upper=upper, solver=solver,
                       solver_status=st, nodes=nodes, design=best, checks=checks,
                       reason="the dual bound exceeds a verified design's cost: the solver's "
                       "bound is not trusted")
    if cross_check:
        checks.update(_convex_check(prob, lower))
    rel = (upper - lower) / upper if np.isfinite(upper) and upper > 0 else np.inf
    if st == "timelimit":
        status, why = TIME_LIMIT, f"time limit of {time_limit_s:g} s reached"
    elif best is None:
        status, why = ERROR, f"SCIP status {st!r} but no candidate passed the verification"
    elif rel <= gap:
        status, why = OPTIMAL, ""
    else:
        status, why = ERROR, (f"SCIP stopped with status {st!r} but the verified bracket has "
                              f"gap {rel:.3g} > {gap:g}")
    return _result(status, prob, t0, tol, loss, lower=lower, upper=upper, solver=solver,
                   solver_status=st, nodes=nodes, design=best, checks=checks, reason=why)


@contextlib.contextmanager
def _quiet_stderr():
    """Send the C-level stderr (file descriptor 2) to /dev/null for the duration."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # no real stderr (e.g. captured)
        yield
        return
    sys.stderr.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
            yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


def _warm_loss(warm_eps, loss: ReachableLoss) -> float:
    """The loss a warm start was designed at: a DE result's own loss when it is a loss no
    smaller than the least one (then :func:`transfer_gain` makes it cheaper and keeps it
    feasible), else the least loss (a bare gain: no transfer)."""
    if warm_eps is not None and np.isfinite(warm_eps) and loss.eps_min <= warm_eps < 1.0:
        return float(warm_eps)
    return loss.eps_min


def _add_start(mdl, sm, prob: P1Problem, gain) -> None:
    """Hand a gain to SCIP as a (partial) start: it completes the states itself."""
    sol = mdl.createPartialSol()
    for v, val in zip(sm.gain, np.asarray(gain, float).ravel(), strict=True):
        mdl.setSolVal(sol, v, float(np.clip(val, v.getLbOriginal(), v.getUbOriginal())))
    mdl.addSol(sol)


def _convex_check(prob: P1Problem, lower: float) -> dict[str, object]:
    from .lower_bound import p1_lower_bound

    lb = p1_lower_bound(prob)
    below = bool(np.isfinite(lb.value) and lower < lb.value * (1 - 1e-9))
    return {"convex_lower_bound": float(lb.value), "convex_status": lb.status,
            "below_convex_bound": below}


def _result(status, prob, t0, tol, loss, *, lower=-np.inf, upper=np.inf, solver="",
            solver_status="", nodes=0, design=None, checks=None, reason="") -> CertifyResult:
    if status == INFEASIBLE:
        lower, upper, design = np.inf, np.inf, None
    gain = w_u = w_d = eps = None
    if design is not None:
        gain, upper, eps = design[0], float(design[1]), float(design[2])
        w_u, w_d = float(loss.w_u), float(loss.w_d)
    rel = ((upper - lower) / upper if np.isfinite(upper) and upper > 0 and np.isfinite(lower)
           else (0.0 if status == INFEASIBLE else np.inf))
    return CertifyResult(status=status, lower=float(lower), upper=float(upper), gap=float(rel),
                         gain=gain, w_u=w_u, w_d=w_d, packet_loss=eps,
                         verified=design is not None, nodes=int(nodes),
                         seconds=time.perf_counter() - t0, solver=solver,
                         solver_status=solver_status, tolerances=dict(tol), loss=loss,
                         checks=dict(checks or {}), reason=reason)


def certify_batch(problem: P1Problem, *, gap: float = 1e-4, time_limit_s: float = 60.0,
                  warm_starts=None, cross_check: bool = True) -> list[CertifyResult]:
    """:func:`certify_p1` for every instance of ``problem`` (sequentially; one core each).

    ``warm_starts``: None or a sequence of length I (entries None, gains or DE results).
    An instance that raises (e.g. the printed variant where it is undefined) gets status
    :data:`ERROR` with the message as ``reason``; the others are unaffected.
    """
    gap, time_limit_s = _check_args(gap, time_limit_s)
    i_n = problem.n_instances
    if warm_starts is not None and len(warm_starts) != i_n:
        raise InvalidArgumentError(f"warm_starts must have one entry per instance ({i_n}), "
                                   f"got {len(warm_starts)}")
    out = []
    for i in range(i_n):
        t0 = time.perf_counter()
        try:
            out.append(certify_p1(problem, gap=gap, time_limit_s=time_limit_s, instance=i,
                                  warm_start=None if warm_starts is None else warm_starts[i],
                                  cross_check=cross_check))
        except InvalidArgumentError as exc:
            out.append(_result(ERROR, problem.instance(i), t0, {"gap": gap}, None,
                               reason=str(exc)))
    return out
