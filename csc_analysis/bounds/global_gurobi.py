"""The same certificate on Gurobi: the reduced P1 of :mod:`.global_model` as a gurobipy model.

:func:`certify_gurobi` is :func:`~.global_opt.certify_p1` with Gurobi in place of SCIP:
the same reduction to the gain at the least loss (:mod:`.loss_reduction`), the same
analytic infeasibility test, the same model (:func:`build_gurobi_model` mirrors
:func:`~.global_model.build_model` term by term: states and inputs as variables with the
same interval bounds, ``u_t = K x_t`` bilinear, the convex cost epigraph, P1c with the
m = 1 trace link, divided by its room; Gurobi's spatial branch and bound, ``NonConvex = 2``,
one thread), and the same verification of every incumbent in numpy
(:func:`~.global_opt.verify_design`). Only the dual bound (Gurobi's ``ObjBound``, less
:data:`~.global_opt.LOWER_MARGIN`) and the candidates come from the other solver.

:func:`certify_other` is the ``solver`` switch of ``certify_p1``: ``"gurobi"`` runs this
module; ``"both"`` runs SCIP and Gurobi on the same instance and requires their verified
brackets to overlap (``max(lower) <= min(upper)``, with the 1e-9 margin); if they do not,
the status is ``error``. Otherwise the combined bracket ``[max lower, min upper]`` is
valid (each end is valid on its own) and its status is ``optimal`` when it meets the gap.

gurobipy is an optional dependency (``pip install csc_analysis[gurobi]``; its bundled
licence limits models to 2,000 variables and constraints, and P1's reduced model has
about 110 variables at Table II's horizon). Without it, the result is status ``error``
with the reason, as for SCIP without PySCIPOpt.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import InvalidArgumentError
from ..model.design import P1Problem
from .global_model import (
    DEFAULT_FORMULATION,
    Formulation,
    gain_radius,
    rate_floor,
    reduced_data,
    state_intervals,
)
from .loss_reduction import REACHABLE, UNREACHABLE, ReachableLoss, reachable_loss, transfer_gain

SOLVERS: tuple[str, ...] = ("scip", "gurobi", "both")
GUROBI_NAME = "Gurobi"


def gurobi_version() -> str:
    """``"Gurobi <version> (gurobipy)"``; raises ImportError without gurobipy."""
    import gurobipy

    return "Gurobi " + ".".join(str(v) for v in gurobipy.gurobi.version()) + " (gurobipy)"


def build_gurobi_model(prob: P1Problem, eps: float,
                       formulation: Formulation = DEFAULT_FORMULATION, env=None):
    """The gurobipy model of V(eps) for instance 0 of ``prob``: the formulation of
    :func:`~.global_model.build_model` (see its module docstring). Returns
    ``(model, gain_vars, data)``."""
    import gurobipy as gp
    from gurobipy import GRB

    d = reduced_data(prob, eps)
    a_t, b_t, n, m, hor = (prob.a_tilde, prob.b_tilde, prob.n_states, prob.n_inputs,
                           prob.horizon)
    gb = float(prob.gain_bound)
    rad = gain_radius(d) if formulation.theorem4_gain_bounds else float("inf")
    k_hi = np.full((m, n), min(gb, rad))
    k_lo = -k_hi
    mdl = gp.Model("P1_reduced", env=env)
    kv = [[mdl.addVar(lb=k_lo[i, j], ub=k_hi[i, j], name=f"K_{i}_{j}") for j in range(n)]
          for i in range(m)]
    if formulation.state_bounds:
        xl, xh, ul, uh = state_intervals(a_t, b_t, d.keep, d.x0, k_lo, k_hi, hor)
    else:
        xl = xh = ul = uh = None

    def bounded(name, lo_arr, hi_arr, idx):
        if lo_arr is None:
            return mdl.addVar(lb=-GRB.INFINITY, ub=GRB.INFINITY, name=name)
        return mdl.addVar(lb=float(lo_arr[idx]), ub=float(hi_arr[idx]), name=name)

    x = [[float(v) for v in d.x0]]
    u = []
    for t in range(hor):
        ut = [bounded(f"u_{t}_{i}", ul, uh, (t, i)) for i in range(m)]
        for i in range(m):
            mdl.addQConstr(ut[i] == gp.quicksum(kv[i][j] * x[t][j] for j in range(n)))
        u.append(ut)
        xt = [bounded(f"x_{t + 1}_{i}", xl, xh, (t + 1, i)) for i in range(n)]
        for i in range(n):
            mdl.addConstr(xt[i] == gp.quicksum(float(a_t[i, j]) * x[t][j] for j in range(n)
                                               if a_t[i, j] != 0.0)
                          + gp.quicksum(d.keep * float(b_t[i, j]) * ut[j] for j in range(m)
                                        if b_t[i, j] != 0.0))
        x.append(xt)

    def quad(mat, vec):
        return gp.quicksum(float(mat[i, j]) * vec[i] * vec[j] for i in range(len(vec))
                           for j in range(len(vec)) if mat[i, j] != 0.0)

    cost = (gp.quicksum(quad(prob.q, x[t]) for t in range(1, hor)) + quad(prob.q, x[0])
            + gp.quicksum(quad(prob.r, u[t]) for t in range(hor))
            + d.w_terminal * quad(prob.p_terminal, x[hor]))
    z = mdl.addVar(lb=0.0, name="J")
    mdl.addQConstr(cost <= z)
    t1 = mdl.addVar(lb=0.0, name="t1")
    mdl.addQConstr(gp.quicksum(float(d.gram_b[i, k]) * kv[i][j] * kv[k][j] for i in range(m)
                               for k in range(m) for j in range(n) if d.gram_b[i, k] != 0.0)
                   <= t1)
    if m == 1 and formulation.link_traces and d.gram_b[0, 0] > 0:
        t2 = (float(d.gram_m[0, 0]) / float(d.gram_b[0, 0])) * t1
    else:
        t2 = mdl.addVar(lb=0.0, name="t2")
        mdl.addQConstr(gp.quicksum(float(d.gram_m[i, k]) * kv[i][j] * kv[k][j]
                                   for i in range(m) for k in range(m) for j in range(n)
                                   if d.gram_m[i, k] != 0.0) <= t2)
    if d.derived and d.alpha < d.e0:
        fe = mdl.addVar(lb=d.e0, name="F_e")
        mdl.addConstr(fe >= d.alpha + d.beta * t1)
    else:
        fe = d.alpha + d.beta * t1
    u0 = u[0]
    lin = gp.quicksum(2.0 * float(d.g[i]) * u0[i] for i in range(m))
    room = d.rho - d.va
    sc = abs(room) if abs(room) > 1e-12 and formulation.scale_theorem4 else 1.0
    mdl.addQConstr((d.keep / sc) * (lin + quad(d.gram, u0) + fe * t2) <= room / sc)
    mdl.setObjective(z, GRB.MINIMIZE)
    mdl.update()
    return mdl, [kv[i][j] for i in range(m) for j in range(n)], d


def certify_gurobi(problem: P1Problem, *, gap: float = 1e-4, time_limit_s: float = 60.0,
                   warm_start=None, instance: int = 0, cross_check: bool = True,
                   loss: ReachableLoss | None = None,
                   formulation: Formulation = DEFAULT_FORMULATION):
    """:func:`~.global_opt.certify_p1` on Gurobi (module docstring); same arguments, same
    :class:`~.global_opt.CertifyResult` (``solver`` names Gurobi)."""
    from . import global_opt as go

    gap, time_limit_s = go._check_args(gap, time_limit_s)
    prob = problem.instance(instance) if problem.n_instances > 1 else problem
    t0 = time.perf_counter()
    tol = {"gap": gap, "solver_gap": gap / 2, "lower_margin": go.LOWER_MARGIN,
           "loss_rounding_margin": 1e-12}
    warm = getattr(warm_start, "gain", warm_start)
    warm_eps = getattr(warm_start, "packet_loss", None)
    try:
        import gurobipy as gp

        solver = gurobi_version()
    except ImportError as exc:
        return go._result(go.ERROR, prob, t0, tol, None, solver="unavailable",
                          solver_status="", reason=f"gurobipy is not installed ({exc})")
    loss = reachable_loss(prob) if loss is None else loss
    if loss.status == UNREACHABLE:
        return go._result(go.INFEASIBLE, prob, t0, tol, loss, lower=np.inf, solver=solver,
                          solver_status="not run",
                          reason=f"no feasible bandwidth split: {loss.reason}")
    if loss.status != REACHABLE:
        return go._result(go.ERROR, prob, t0, tol, loss, solver=solver,
                          solver_status="not run", reason=f"bandwidth part: {loss.reason}")
    d_lo = reduced_data(prob, loss.eps_lower)
    floor = rate_floor(d_lo)
    checks: dict[str, object] = {"rate_floor": floor}
    if floor > d_lo.rho * (1 + 1e-12):
        return go._result(go.INFEASIBLE, prob, t0, tol, loss, lower=np.inf, solver=solver,
                          solver_status="not run", checks=checks,
                          reason=f"Theorem 4's gain-independent floor at the least loss "
                          f"({floor:.9g}) exceeds rho = {d_lo.rho:g}: no gain meets P1c")
    anchors_up = go._anchors(prob, loss.eps_min, None if warm is None else
                             transfer_gain(warm, go._warm_loss(warm_eps, loss), loss.eps_min),
                             loss.w_u, loss.w_d)
    best = None
    if warm is not None:
        best = go.verify_design(prob, anchors_up[0], loss.w_u, loss.w_d, anchors_up[1:])
    try:
        env = gp.Env(empty=True)
        env.setParam("OutputFlag", 0)
        env.start()
        mdl, gain_vars, data = build_gurobi_model(prob, loss.eps_lower, formulation, env)
        mdl.Params.MIPGap = gap / 2
        # the limit in Gurobi's deterministic work units (about a second each), as SCIP's
        # is in CPU seconds: the outcome does not depend on the machine's load; the wall
        # clock only as a backstop
        mdl.Params.WorkLimit = time_limit_s
        mdl.Params.TimeLimit = 20.0 * time_limit_s
        mdl.Params.Threads = 1
        mdl.Params.NonConvex = 2
        tol["feastol"] = float(mdl.Params.FeasibilityTol)
        if best is not None:
            start = transfer_gain(best[0], best[2], loss.eps_lower).ravel()
            for v, val in zip(gain_vars, start, strict=True):
                v.Start = float(np.clip(val, v.LB, v.UB))
        mdl.optimize()
    except Exception as exc:  # a failing solver (licence, size limit, crash) yields no bound
        return go._result(go.ERROR, prob, t0, tol, loss, solver=solver,
                          solver_status="crashed", design=best, checks=checks,
                          reason=f"Gurobi failed: {type(exc).__name__}: {exc}")
    from gurobipy import GRB

    st_code = int(mdl.Status)
    st = {GRB.OPTIMAL: "optimal", GRB.INFEASIBLE: "infeasible", GRB.TIME_LIMIT: "timelimit",
          GRB.WORK_LIMIT: "timelimit", GRB.INF_OR_UNBD: "inf_or_unbd"}.get(
        st_code, f"status {st_code}")
    nodes = int(mdl.NodeCount)
    scale2 = data.scale**2
    if st == "infeasible":
        return go._result(go.INFEASIBLE, prob, t0, tol, loss, lower=np.inf, solver=solver,
                          solver_status=st, nodes=nodes, checks=checks,
                          reason="Gurobi proved the reduced problem infeasible at the least "
                          "loss (this rests on the solver's claim)")
    try:
        dual = float(mdl.ObjBound)
    except Exception:  # no bound available
        dual = -np.inf
    lower = dual * scale2 * (1 - go.LOWER_MARGIN) if np.isfinite(dual) else -np.inf
    for s in range(min(int(mdl.SolCount), 10)):
        mdl.Params.SolutionNumber = s
        k = np.array([v.Xn for v in gain_vars]).reshape(prob.n_inputs, prob.n_states)
        cand = go.verify_design(prob, transfer_gain(k, loss.eps_lower, loss.eps_min),
                                loss.w_u, loss.w_d, anchors_up)
        if cand is not None and (best is None or cand[1] < best[1]):
            best = cand
    env.dispose()
    upper = best[1] if best is not None else np.inf
    if np.isfinite(upper) and lower > upper:
        return go._result(go.ERROR, prob, t0, tol, loss, lower=lower, upper=upper,
                          solver=solver, solver_status=st, nodes=nodes, design=best,
                          checks=checks, reason="the dual bound exceeds a verified design's "
                          "cost: the solver's bound is not trusted")
    if cross_check:
        checks.update(go._convex_check(prob, lower))
    rel = (upper - lower) / upper if np.isfinite(upper) and upper > 0 else np.inf
    if st == "timelimit":
        status, why = go.TIME_LIMIT, f"time limit of {time_limit_s:g} s reached"
    elif best is None:
        status, why = go.ERROR, f"Gurobi status {st!r} but no candidate passed the verification"
    elif rel <= gap:
        status, why = go.OPTIMAL, ""
    else:
        status, why = go.ERROR, (f"Gurobi stopped with status {st!r} but the verified "
                                 f"bracket has gap {rel:.3g} > {gap:g}")
    return go._result(status, prob, t0, tol, loss, lower=lower, upper=upper, solver=solver,
                      solver_status=st, nodes=nodes, design=best, checks=checks, reason=why)


def certify_other(solver: str, problem: P1Problem, **kw):
    """The ``solver`` switch of :func:`~.global_opt.certify_p1` for ``"gurobi"`` and
    ``"both"`` (module docstring)."""
    from . import global_opt as go

    if solver == "gurobi":
        return certify_gurobi(problem, **kw)
    if solver != "both":
        raise InvalidArgumentError(f"solver must be one of {', '.join(SOLVERS)}, got "
                                   f"{solver!r}")
    t0 = time.perf_counter()
    a = go.certify_p1(problem, solver="scip", **kw)
    b = certify_gurobi(problem, **kw)
    return combine(a, b, time.perf_counter() - t0)


def combine(a, b, seconds: float):
    """Cross-check two certificates of one instance (``both``): overlapping brackets give
    ``[max lower, min upper]`` with the better verified design; otherwise status error."""
    from dataclasses import replace

    from . import global_opt as go

    name = f"{a.solver} + {b.solver}"
    checks = {"scip": _summary(a), "gurobi": _summary(b)}
    if go.ERROR in (a.status, b.status):
        bad = a if a.status == go.ERROR else b
        return replace(bad, solver=name, seconds=seconds, checks=checks,
                       reason=f"{bad.solver}: {bad.reason}")
    if (a.status == go.INFEASIBLE) != (b.status == go.INFEASIBLE):
        inf, other = (a, b) if a.status == go.INFEASIBLE else (b, a)
        if other.verified:  # a verified design refutes the infeasibility claim
            return replace(other, status=go.ERROR, lower=np.nan, solver=name,
                           seconds=seconds, checks=checks, gap=np.inf,
                           reason=f"the solvers disagree on feasibility ({inf.solver}: "
                           f"infeasible, {other.solver} verified a design)")
        return replace(inf, solver=name, seconds=seconds, checks=checks)
    if a.status == go.INFEASIBLE:
        return replace(a, solver=name, seconds=seconds, checks=checks)
    lo = max(a.lower, b.lower)
    best = a if a.upper <= b.upper else b
    up = best.upper
    if np.isfinite(up) and lo > up * (1 + 1e-9):
        return replace(best, status=go.ERROR, lower=lo, solver=name, seconds=seconds,
                       checks=checks, gap=np.inf,
                       reason=f"the brackets do not overlap: [{a.lower:.9g}, {a.upper:.9g}] "
                       f"({a.solver}) and [{b.lower:.9g}, {b.upper:.9g}] ({b.solver})")
    rel = (up - lo) / up if np.isfinite(up) and up > 0 and np.isfinite(lo) else np.inf
    gap = float(a.tolerances.get("gap", np.inf))
    status = go.OPTIMAL if rel <= gap and best.verified else go.TIME_LIMIT
    return replace(best, status=status, lower=float(lo), gap=float(rel), solver=name,
                   seconds=seconds, nodes=a.nodes + b.nodes, checks=checks,
                   reason="" if status == go.OPTIMAL else "the combined bracket is wider than "
                   "the gap")


def _summary(r) -> dict:
    return {"status": r.status, "lower": r.lower, "upper": r.upper, "gap": r.gap,
            "seconds": r.seconds, "nodes": r.nodes}
