"""Certify P1's global optimum: a bracket [lower, upper] on min ``P1`` from SCIP, verified.

How (:func:`certify_p1`):

1. **Bandwidth part, exactly** (:mod:`.loss_reduction`): P1 = V(eps_min), V nondecreasing,
   and :func:`~.loss_reduction.reachable_loss` gives ``eps_lower <= eps_min`` and a split
   (W_u, W_d) verified by :func:`~csc_analysis.model.design.evaluate_designs` with loss
   ``eps_split`` (they differ by ~1e-11).
2. **Infeasibility, analytically** where it can be: if Theorem 4's gain-independent floor
   (:func:`~.global_model.rate_floor`) at ``eps_lower`` exceeds rho, no gain meets P1c at
   any reachable loss (status :data:`INFEASIBLE`, ``lower = inf``, no solver involved).
3. **Spatial branch and bound** (SCIP through PySCIPOpt, :mod:`.global_model`; or, with
   ``solver="bnb"``, the package's own on the gain, :mod:`.poly_bnb`) on V at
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
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InvalidArgumentError
from ..model.design import P1Problem, evaluate_designs
from ..model.stability import (
    lyapunov_certificate,
    mean_square_rates,
    uses_mean_square,
    uses_theorem4,
)
from ..validation import check_in_range, check_positive
from .global_model import DEFAULT_FORMULATION, Formulation, build_model, rate_floor, reduced_data
from .loss_reduction import REACHABLE, UNREACHABLE, ReachableLoss, reachable_loss, transfer_gain

OPTIMAL = "optimal"          # verified bracket within the requested gap
INFEASIBLE = "infeasible"    # P1 certified infeasible
TIME_LIMIT = "time_limit"    # stopped on the time limit: the bracket reached so far
ERROR = "error"              # something failed; ``reason`` says what
STATUSES: tuple[str, ...] = (OPTIMAL, INFEASIBLE, TIME_LIMIT, ERROR)

LOWER_MARGIN = 1e-9     # relative margin taken off SCIP's dual bound
PULL_VIOLATION = 1e-6   # scaled violation below which verify_design pulls a point inside
SOLVER_NAME = "SCIP"


@dataclass(frozen=True, eq=False)
class CertifyResult:
    """Result of :func:`certify_p1` for one instance (``kind = "bound"``: a bracket).

    ``lower <= min P1 <= upper``: ``lower`` from the solver's dual bound (or ``inf`` when
    P1 is certified infeasible), ``upper`` the recomputed cost of the best verified design
    (``inf`` when none). ``gap = (upper - lower) / upper``. ``gain`` (m, n), ``w_u``,
    ``w_d`` [Hz] and ``packet_loss`` describe that verified design (None when there is
    none); ``verified`` says whether a design passed :func:`evaluate_designs` (and, for the
    stability conditions with the exact rate, the Lyapunov certificate). ``stability`` is
    the problem's condition (:mod:`csc_analysis.model.stability`); ``mean_square_rate`` the
    exact rate r(T_K(eps_c)) of the verified design, whatever the condition (None without
    one).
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
    stability: str = "theorem4"
    mean_square_rate: float | None = None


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
    if uses_mean_square(prob.stability):
        out.extend(_mean_square_anchors(prob, eps, w_u, w_d))
    return out


def _mean_square_anchors(prob: P1Problem, eps: float, w_u: float, w_d: float
                         ) -> list[np.ndarray]:
    """Gains of small exact mean-square rate at loss ``eps``: the loss-aware LQ gain
    (modified Riccati, :mod:`.loss_aware`) and, only where that one does not pass
    :func:`_verified`, the rate-minimising gain of the LMI bisection (:func:`~.lmi.best_rate`)
    and its projection on the gain box; a failed solve gives no anchor."""
    from .lmi import best_rate
    from .loss_aware import loss_aware_gain

    out = []
    try:
        out.append(np.asarray(loss_aware_gain(prob.a_tilde, prob.b_tilde, prob.q, prob.r,
                                              eps).gain, float))
    except (ValueError, np.linalg.LinAlgError):
        pass
    if out and _verified(prob, out[0], w_u, w_d)[1]:
        return out
    try:
        br = best_rate(prob.a_tilde, prob.b_tilde, eps, tol=1e-4)
        if br.gain is not None:  # and its projection on the gain box
            g = np.asarray(br.gain, float)
            out += [g, np.clip(g, -prob.gain_bound, prob.gain_bound)]
    except (ValueError, np.linalg.LinAlgError):
        pass
    return out


def _verified(prob: P1Problem, gain, w_u: float, w_d: float):
    """The evaluation of ``gain`` at the split, and whether the design passes: every
    residual <= 0 (:func:`evaluate_designs`), the gain in the box, and, for the stability
    conditions with the exact rate, ``r(T_K(eps_c)) < rho`` proved by a Lyapunov matrix
    checked by Cholesky (:func:`~csc_analysis.model.stability.lyapunov_certificate`)."""
    ev = _evaluate(prob, gain, w_u, w_d)
    ok = bool(ev.feasible[0, 0]) and _in_box(prob, gain)
    if ok and uses_mean_square(prob.stability):
        eps = float(np.clip(ev.packet_loss[0, 0], 0.0, 1.0))
        ok = lyapunov_certificate(prob.a_tilde, prob.b_tilde, gain, eps,
                                  float(prob.rho[0])).certified
    return ev, ok


def _verified_batch(prob: P1Problem, gains, w_u: float, w_d: float):
    """:func:`_verified` for gains (P, m, n) in one evaluation: (evaluation, ok (P,))."""
    gains = np.asarray(gains, float)
    ev = _evaluate(prob, gains, w_u, w_d)
    ok = ev.feasible[0] & np.all(np.abs(gains) <= prob.gain_bound, axis=(1, 2))
    if uses_mean_square(prob.stability):
        eps = np.clip(ev.packet_loss[0], 0.0, 1.0)
        for j in np.flatnonzero(ok):
            ok[j] = lyapunov_certificate(prob.a_tilde, prob.b_tilde, gains[j], float(eps[j]),
                                         float(prob.rho[0])).certified
    return ev, ok


def verify_design(prob: P1Problem, gain, w_u: float, w_d: float, anchors=(),
                  iterations: int = 60):
    """Re-evaluate ``gain`` at the split (w_u, w_d) with :func:`evaluate_designs`; if it
    misses a constraint, bisect along the segment to the first feasible anchor.

    Returns ``(gain, cost, packet_loss, how)`` of a design whose every residual is <= 0,
    whose gain is in the box and (stability ``mean_square``, ``both``) whose mean-square
    rate below rho is certified by a Lyapunov matrix (:func:`_verified`), or None. Where no
    anchor passes, a point pulled inside from ``gain`` itself (:func:`_pull_inside`) serves
    as one (tried first: it is the nearest). ``how``
    is ``"as given"`` or ``"repaired (...)"``.
    """
    k = np.clip(np.asarray(gain, float).reshape(prob.n_inputs, prob.n_states),
                -prob.gain_bound, prob.gain_bound)
    ev, ok = _verified(prob, k, w_u, w_d)
    if ok:
        return k, float(ev.cost[0, 0]), float(ev.packet_loss[0, 0]), "as given"
    # a point a feasibility tolerance outside (or failing only the Lyapunov check) is
    # pulled inside first: the nearest feasible anchor there is
    near = float(np.nan_to_num(ev.violation[0, 0], nan=np.inf)) < PULL_VIOLATION
    pulled = _pull_inside(prob, k, w_u, w_d) if near else None
    for a in [*([] if pulled is None else [pulled]), *anchors]:
        a = np.asarray(a, float).reshape(k.shape)
        if not _verified(prob, a, w_u, w_d)[1]:
            continue
        lo, hi = 0.0, 1.0  # lo: feasible fraction towards k
        # bisection, 31 fractions per batched evaluation: each round divides the bracket
        # by 32 (as 5 halvings), so ceil(iterations / 5) rounds match ``iterations`` halvings
        for _ in range(-(-iterations // 5)):
            fr = lo + (hi - lo) * np.arange(1, 32) / 32.0
            _, ok_fr = _verified_batch(prob, a[None] + fr[:, None, None] * (k - a)[None],
                                       w_u, w_d)
            bad = np.flatnonzero(~ok_fr)
            if bad.size:
                lo, hi = (float(fr[bad[0] - 1]) if bad[0] > 0 else lo), float(fr[bad[0]])
            else:
                lo = float(fr[-1])
        kk = a + lo * (k - a)
        e, ok = _verified(prob, kk, w_u, w_d)
        if ok:
            return kk, float(e.cost[0, 0]), float(e.packet_loss[0, 0]), \
                f"repaired (segment fraction {lo:.12g} towards the solver's point)"
    return None


def _pull_inside(prob: P1Problem, gain, w_u: float, w_d: float, max_evaluations: int = 400):
    """A gain near ``gain`` that passes :func:`_verified`, or None: Nelder-Mead on the
    largest scaled residual (each residual over its scale, as in the violation) from
    ``gain``, stopped at the first point that passes. For a solver's point a feasibility
    tolerance (~1e-9) outside a constraint, where no anchor meets every constraint of the
    problem (P1c and the exact rate of ``both`` at once)."""
    import scipy.optimize

    k0 = np.asarray(gain, float).reshape(prob.n_inputs, prob.n_states)
    found: list[np.ndarray] = []

    def worst(v):
        if found:
            return -1.0
        kk = v.reshape(k0.shape)
        ev, ok = _verified(prob, kk, w_u, w_d)
        if ok:
            found.append(kk.copy())
            return -1.0
        scaled = ev.scaled_residuals()
        return float(max(np.nan_to_num(r[0, 0], nan=1e300) for r in scaled.values()))

    step = 1e-6 * max(1.0, float(np.abs(k0).max()))
    simplex = np.vstack([k0.ravel(), k0.ravel() + step * np.eye(k0.size)])
    scipy.optimize.minimize(worst, k0.ravel(), method="Nelder-Mead",
                            options={"initial_simplex": simplex, "maxfev": max_evaluations,
                                     "xatol": 1e-15, "fatol": 0.0})
    return found[0] if found else None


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
    time_limit_s : limit of the whole certificate [s], finite and > 0: the bandwidth
        preprocessing's refinement stops at half of it, SCIP gets what is left, and the
        convex cross-check is skipped once it is spent. Only the fixed parts (the first
        budget-line grid and split, about 0.3 s, and the verification) can overrun it.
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
        the same reduced model on Gurobi; ``both`` requires the two brackets to overlap),
        or ``"bnb"`` (:func:`~.poly_bnb.certify_bnb`: the package's own branch and bound on
        K, no external solver; one input and stability ``theorem4`` or ``both``; its time limit
        is CPU time of the calling thread).

    Raises
    ------
    InvalidArgumentError
        For gap outside (0, 1), time_limit_s <= 0, or the printed variant at an instance
        where its Theorem 2 form is undefined (see the module docstring).
    """
    gap, time_limit_s = _check_args(gap, time_limit_s)
    if not isinstance(problem, P1Problem):
        raise InvalidArgumentError(f"problem must be a P1Problem, got {type(problem).__name__}")
    if solver == "bnb":
        from .poly_bnb import certify_bnb
        return certify_bnb(problem, gap=gap, time_limit_s=time_limit_s, warm_start=warm_start,
                           instance=instance, cross_check=cross_check, loss=loss)
    if solver != "scip":
        if problem.stability != "theorem4":
            raise InvalidArgumentError(f"solver {solver!r} covers the stability condition "
                                       f"'theorem4' only (its model has no mean-square block); "
                                       f"got {problem.stability!r}: use solver 'scip'")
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
    deadline = t0 + time_limit_s
    loss = (reachable_loss(prob, deadline=t0 + 0.5 * time_limit_s) if loss is None
            else loss)
    if loss.status == UNREACHABLE:
        return _result(INFEASIBLE, prob, t0, tol, loss, lower=np.inf, solver=solver,
                       solver_status="not run", reason=f"no feasible bandwidth split: "
                       f"{loss.reason}")
    if loss.status != REACHABLE:
        return _result(ERROR, prob, t0, tol, loss, solver=solver, solver_status="not run",
                       reason=f"bandwidth part: {loss.reason}")
    checks: dict[str, object] = {}
    if not np.any(prob.estimate[0]):  # the reduced model divides by |X^_0|_P^2
        if uses_theorem4(prob.stability):
            return _result(INFEASIBLE, prob, t0, tol, loss, lower=np.inf, solver=solver,
                           solver_status="not run", reason="X^_0 = 0: Theorem 4's bound divides "
                           "by |X^_0|_P^2 = 0, which evaluate_designs counts as +inf for "
                           "every gain: no gain meets P1c")
        return _result(ERROR, prob, t0, tol, loss, solver=solver, solver_status="not run",
                       reason="X^_0 = 0: the reduced model is not defined (J = 0 for every "
                       "gain)")
    why_not = _infeasible_by_floor(prob, loss, checks)
    if why_not:
        return _result(INFEASIBLE, prob, t0, tol, loss, lower=np.inf, solver=solver,
                       solver_status="not run", checks=checks, reason=why_not)
    # -- the verified warm start at the split
    anchors_up = _anchors(prob, loss.eps_min, None if warm is None else
                          transfer_gain(warm, _warm_loss(warm_eps, loss), loss.eps_min),
                          loss.w_u, loss.w_d)
    best = None
    if warm is not None:
        best = verify_design(prob, anchors_up[0], loss.w_u, loss.w_d, anchors_up[1:])
    # -- SCIP on V(eps_lower): without the mean-square block first (a relaxation of the
    #    variants that have it); the block only where that relaxation's designs miss it
    stages = [False, True] if uses_mean_square(prob.stability) else [False]
    lower, st, nodes = -np.inf, "not run", 0
    for with_block in stages:
        remaining = deadline - time.perf_counter()
        if with_block and (remaining <= 0 or _bracket_gap(best, lower) <= gap):
            break
        stage = _scip_stage(prob, loss, formulation, with_block, best, gap,
                            max(remaining, 1e-3), anchors_up)
        if stage.crashed:
            return _result(ERROR, prob, t0, tol, loss, solver=solver, solver_status="crashed",
                           design=best, checks=checks, reason=stage.reason)
        tol["feastol"] = stage.feastol
        st, nodes = stage.status, nodes + stage.nodes
        checks[f"scip_{'mean_square_block' if with_block else 'relaxation'}"] = {
            "status": stage.status, "lower": stage.lower, "nodes": stage.nodes}
        if stage.status == "infeasible":
            if best is not None:  # a verified design exists: the solver's claim is wrong
                return _result(ERROR, prob, t0, tol, loss, solver=solver, solver_status=st,
                               nodes=nodes, design=best, checks=checks,
                               reason="SCIP reports the reduced problem infeasible, but a "
                               "design passed the verification: the solver is not trusted")
            return _result(INFEASIBLE, prob, t0, tol, loss, lower=np.inf, solver=solver,
                           solver_status=st, nodes=nodes, checks=checks,
                           reason="SCIP proved the reduced problem infeasible at the least "
                           "loss (this rests on the solver's claim)")
        lower = max(lower, stage.lower)
        for cand in stage.candidates:
            if cand is not None and (best is None or cand[1] < best[1]):
                best = cand
    upper = best[1] if best is not None else np.inf
    # mean_square decided by the relaxation alone: the bound is of the problem without any
    # stability condition, in which rho does not enter; it bounds J* at every rho
    checks["lower_independent_of_rho"] = bool(
        not uses_theorem4(prob.stability) and "scip_mean_square_block" not in checks)
    if np.isfinite(upper) and lower > upper:
        return _result(ERROR, prob, t0, tol, loss, lower=lower, upper=upper, solver=solver,
                       solver_status=st, nodes=nodes, design=best, checks=checks,
                       reason="the dual bound exceeds a verified design's cost: the solver's "
                       "bound is not trusted")
    if cross_check and time.perf_counter() < deadline:
        checks.update(_convex_check(prob, lower))
    elif cross_check:
        checks["convex_check"] = "skipped: the time limit was spent"
    rel = _bracket_gap(best, lower)
    if best is not None and rel <= gap:  # the verified bracket decides, whatever SCIP says
        status, why = OPTIMAL, ("" if st != "timelimit" else "the verified bracket met the "
                                "gap when SCIP's time limit struck")
    elif st == "timelimit" or time.perf_counter() >= deadline:
        status, why = TIME_LIMIT, f"time limit of {time_limit_s:g} s reached"
    elif best is None:
        status, why = ERROR, f"SCIP status {st!r} but no candidate passed the verification"
    else:
        status, why = ERROR, (f"SCIP stopped with status {st!r} but the verified bracket has "
                              f"gap {rel:.3g} > {gap:g}")
    return _result(status, prob, t0, tol, loss, lower=lower, upper=upper, solver=solver,
                   solver_status=st, nodes=nodes, design=best, checks=checks, reason=why)


def _bracket_gap(best, lower: float) -> float:
    """(upper - lower) / upper of a verified design ``best`` (None: inf)."""
    if best is None or not np.isfinite(lower) or not best[1] > 0:
        return np.inf
    return (best[1] - lower) / best[1]


def _infeasible_by_floor(prob: P1Problem, loss: ReachableLoss, checks: dict) -> str:
    """The reason why no gain meets the stability condition at any reachable loss, from a
    floor valid for every gain evaluated at ``eps_lower`` (each floor grows with the loss),
    or "" when the floors do not exclude every gain. Theorem 4: :func:`rate_floor`; the
    exact rate: :func:`~.lmi.analytic_rate_lower_bound` (``eps r(A~)^2``, uncontrollable
    modes, Elia's bound for one input)."""
    rho = float(prob.rho[0])
    if uses_theorem4(prob.stability):
        floor = rate_floor(reduced_data(prob, loss.eps_lower))
        checks["rate_floor"] = floor
        if floor > rho * (1 + 1e-12):
            return (f"Theorem 4's gain-independent floor at the least loss ({floor:.9g}) "
                    f"exceeds rho = {rho:g}: no gain meets P1c")
    if uses_mean_square(prob.stability):
        from .lmi import analytic_rate_lower_bound

        ms_floor, source = analytic_rate_lower_bound(prob.a_tilde, prob.b_tilde,
                                                     loss.eps_lower)
        checks["mean_square_floor"] = ms_floor
        if ms_floor > rho * (1 + 1e-12):
            return (f"no gain has an exact mean-square rate below {ms_floor:.9g} at the "
                    f"least loss ({source}), above rho = {rho:g}: no gain meets the "
                    f"mean-square condition at any reachable loss")
    return ""


@dataclass
class _Stage:
    status: str
    lower: float
    nodes: int
    candidates: list
    feastol: float
    crashed: bool = False
    reason: str = ""


def _scip_stage(prob: P1Problem, loss: ReachableLoss, formulation: Formulation,
                with_block: bool, best, gap: float, time_limit_s: float, anchors) -> _Stage:
    """One SCIP solve of V(eps_lower): the model without (``with_block`` False) or with the
    mean-square block; its dual bound (with :data:`LOWER_MARGIN`) and its best solutions,
    each moved to the verified split and verified (:func:`verify_design`)."""
    cap = best[1] if best is not None and uses_mean_square(prob.stability) else np.inf
    sm = build_model(prob, loss.eps_lower, formulation, mean_square=with_block, cost_cap=cap)
    mdl = sm.model
    mdl.setParam("limits/gap", gap / 2)
    mdl.setParam("limits/time", time_limit_s)
    mdl.setParam("parallel/maxnthreads", 1)
    feastol = float(mdl.getParam("numerics/feastol"))
    if best is not None:
        _add_start(mdl, sm, prob, transfer_gain(best[0], best[2], loss.eps_lower))
    try:
        with _quiet_stderr():  # SoPlex prints on fds 1 and 2 despite hideOutput
            mdl.optimize()
    except Exception as exc:  # a crashing solver yields no bound
        return _Stage("crashed", -np.inf, 0, [], feastol, True,
                      f"SCIP failed: {type(exc).__name__}: {exc}")
    st = mdl.getStatus()
    nodes = int(mdl.getNNodes())
    if st == "infeasible":
        return _Stage(st, np.inf, nodes, [], feastol)
    dual = float(mdl.getDualbound())
    if mdl.isInfinity(-dual):  # stopped before any bound: none
        dual = -np.inf
    lower = dual * sm.data.scale**2 * (1 - LOWER_MARGIN) if np.isfinite(dual) else dual
    cands = []
    if best is not None:  # the best verified design so far is a feasible anchor too
        anchors = [best[0], *anchors]
    for sol in mdl.getSols()[:10]:
        k = np.array([mdl.getSolVal(sol, v) for v in sm.gain]).reshape(prob.n_inputs,
                                                                       prob.n_states)
        cands.append(verify_design(prob, transfer_gain(k, loss.eps_lower, loss.eps_min),
                                   loss.w_u, loss.w_d, anchors))
    return _Stage(st, lower, nodes, cands, feastol)


@contextlib.contextmanager
def _quiet_stderr():
    """Send the C-level stdout and stderr (file descriptors 1 and 2) to /dev/null for the
    duration (C stdio buffers flushed before they are restored)."""
    from ..fdio import quiet_c_output

    with quiet_c_output():
        yield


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
           and lower <= upper else (np.nan if status in (INFEASIBLE, ERROR) else np.inf))
    ms_rate = None
    if design is not None:
        ms_rate = float(mean_square_rates(prob.a_tilde, prob.b_tilde, gain,
                                          float(np.clip(eps, 0.0, 1.0))))
    return CertifyResult(status=status, lower=float(lower), upper=float(upper), gap=float(rel),
                         gain=gain, w_u=w_u, w_d=w_d, packet_loss=eps,
                         verified=design is not None, nodes=int(nodes),
                         seconds=time.perf_counter() - t0, solver=solver,
                         solver_status=solver_status, tolerances=dict(tol), loss=loss,
                         checks=dict(checks or {}), reason=reason, stability=prob.stability,
                         mean_square_rate=ms_rate)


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
