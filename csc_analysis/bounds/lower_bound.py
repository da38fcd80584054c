"""A certified lower bound on the optimal cost J* of P1, and the DE design's gap.

Relaxation. For any P1-feasible design (K, W_u, W_d) with loss eps = eps_c(W_u, W_d), the
predicted trajectory of ``P1f`` is ``X^_{t+1} = A~ X^_t + (1-eps) B~ u_t`` with
``u_t = K X^_t``. Write ``v_t = (1-eps) u_t``; then ``X^_{t+1} = A~ X^_t + B~ v_t`` no longer
depends on eps and the cost (``ControlCost``) is

.. math::

    J = \\sum_{t<N} \\big[X_t'QX_t + v_t'Rv_t/(1-\\epsilon)^2\\big] + w X_N'P_fX_N
      \\;\\ge\\; \\sum_{t<N} \\big[X_t'QX_t + v_t'Rv_t/(1-\\epsilon_{\\min})^2\\big]
      + w X_N'P_fX_N ,

since ``eps >= eps_min`` (the least loss any split satisfying P1b, P1d and Theorem 1's
domain allows, from :func:`~csc_analysis.bounds.bandwidth.optimal_split`) and R >= 0
(``w = 1/2`` printed, 1 derived). Dropping ``v_t = (1-eps) K X^_t`` (a free input sequence)
only lowers the minimum.

Kept part of the Theorem 4 constraint ``P1c`` at X = X^_0: with ``u_0 = v_0/(1-eps)`` and
``x_1 = A~X + B~v_0``,

.. math::

    F_\\rho = \\epsilon|\\tilde AX|_P^2 + (1-\\epsilon)|\\tilde AX + \\tilde Bu_0|_P^2
      + (1-\\epsilon)F_e\\,\\mathrm{Tr}[K'M'PMK]
      \\ge \\epsilon|\\tilde AX|_P^2 + \\frac{|x_1 - \\epsilon\\tilde AX|_P^2}{1-\\epsilon}
      + \\frac{E_0}{|X|^2}\\,\\frac{|P^{1/2}Mv_0|^2}{1-\\epsilon},

using ``F_e >= E_0 = E[e_0'e_0]`` (every branch of ``Longeq_1``, both variants) and
``Tr[K'M'PMK] >= |P^{1/2}MKX|^2/|X|^2`` (M = B printed, B~ derived). Both fractions are
quadratic-over-linear in (x_1, v_0, eps): jointly convex. The compiled program states it
with ``x_1 = A~X + B~v_0`` substituted and ``|A~X|_P^2`` moved to the right, the same set:
``2 v_0'B~'PA~X + (|B~v_0|_P^2 + (E_0/|X|^2)|P^{1/2}Mv_0|^2)/(1-eps) <= rho|X|_P^2 -
|A~X|_P^2``; near the feasibility edge that room is ~1e-6 of ``|X|_P^2``, and in the
unsubstituted form (two numbers of size ``|X|_P^2`` cancelling) Clarabel stopped "almost
solved" on ~1 point in 6 of the default grid's feasible edge, where SCS took over at ~10x
the time. So eps is kept as a *variable*
in [eps_min, 1] -- which is what makes the relaxation valid for every design's own loss
(in these variables the constraint need not be monotone in eps: for a fixed input the last
term grows with eps while the first two may not, so fixing eps at eps_min would not be a
relaxation). The relaxation keeps (``kept_constraints``):

* ``P1f`` dynamics with a free input sequence;
* ``P1c`` at X^_0 in the convex form above;
* ``P1b``, ``P1d``, ``P1e`` and Theorem 1's domain only through ``eps >= eps_min``.

It is a convex QCQP (second-order cones), compiled once per plant, weights, horizon and
variant with cvxpy Parameters (DPP; :class:`RelaxationProgram`) and re-solved by Clarabel
for each instance; the value reported is the
solver's optimum minus ``VALUE_MARGIN`` = 1e-7 relative (its duality-gap tolerance), in the
cost's units.
If the relaxation is infeasible, so is P1 (this rests on the solver's infeasibility claim;
``floor_at_eps_min`` is the analytic check of
:func:`~csc_analysis.model.convergence.gain_independent_rate_floor`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cvxpy as cp
import numpy as np
from cvxpy.reductions.solvers.solver_inverse_data import SolverInverseData

from ..errors import InvalidArgumentError
from ..model.convergence import gain_independent_rate_floor
from ..model.design import P1Problem
from ..model.sensing import _quantization_error_power
from ..model.stability import uses_theorem4
from ..variants import closed_form
from ._solver import DEFAULT_SOLVER, SolverOptions, solve
from .bandwidth import SplitResult, optimal_split

KEPT_CONSTRAINTS: tuple[str, ...] = (
    "P1f: predicted dynamics X_{t+1} = A~X_t + B~v_t with a free input sequence v_t = (1-eps)u_t",
    "P1c at X^_0: eps|A~X|_P^2 + |x_1 - eps A~X|_P^2/(1-eps) + (E_0/|X|^2)|P^(1/2)Mv_0|^2/(1-eps)"
    " <= rho |X|_P^2 (F_e >= E_0, Tr[K'M'PMK] >= |P^(1/2)MKX|^2/|X|^2)",
    "P1b, P1d, P1e, Theorem 1 domain: only through eps in [eps_min, 1]",
)
EPS_MARGIN = 1e-6  # eps_min is lowered by this much (the 1-D search's tolerance)
VALUE_MARGIN = 1e-7  # the optimum is lowered by this much, relative (the solver's gap tolerance)


@dataclass(frozen=True, eq=False)
class LowerBound:
    """Result of :func:`p1_lower_bound`: ``value <= J*`` (``kind = "bound"``)."""

    value: float
    status: str                   # "optimal" | "infeasible" (P1 infeasible) | "unknown"
    kept_constraints: tuple[str, ...]
    eps_min: float                # the least loss used (already lowered by EPS_MARGIN)
    eps_relaxed: float            # the relaxation's own eps at its optimum
    inputs: np.ndarray | None     # v_t, shape (N, m)
    states: np.ndarray | None     # X_t, shape (N+1, n)
    floor_at_eps_min: float       # gain-independent Theorem 4 floor at eps_min
    split: SplitResult | None
    reason: str = ""
    kind: str = "bound"


def _sqrt_psd(a):
    w, v = np.linalg.eigh(0.5 * (a + a.T))
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def p1_lower_bound(problem: P1Problem, *, instance: int = 0, split: SplitResult | None = None,
                   keep_convergence: bool | None = None,
                   options: SolverOptions = DEFAULT_SOLVER,
                   program: RelaxationProgram | None = None) -> LowerBound:
    """A convex relaxation of P1 whose value is at most J* (module docstring).

    Parameters
    ----------
    problem : the :class:`~csc_analysis.model.design.P1Problem` (one instance is used).
    instance : which instance of a batched problem.
    split : a precomputed :func:`~csc_analysis.bounds.bandwidth.optimal_split` for it.
    keep_convergence : keep the convex part of ``P1c`` (True) or drop it; default: keep it
        where the problem's stability condition has ``P1c`` (``theorem4``, ``both``), drop
        it for ``mean_square`` (where P1c is no constraint: keeping it would not bound).
    options : solver attempts.
    program : a compiled :class:`RelaxationProgram` for this plant (default: the cached
        one of :func:`relaxation_program`; the relaxation is never rebuilt per instance).
    """
    prob = problem.instance(instance) if problem.n_instances > 1 else problem
    keep_convergence = _keep_convergence(prob, keep_convergence)
    split = split or optimal_split(prob)
    nan = float("nan")
    kept = KEPT_CONSTRAINTS if keep_convergence else (KEPT_CONSTRAINTS[0], KEPT_CONSTRAINTS[2])
    if split.status == "infeasible":
        return LowerBound(float("inf"), "infeasible", kept, nan, nan, None, None, nan, split,
                          f"P1 has no feasible bandwidth split: {split.reason}")
    if split.status != "optimal" or not np.isfinite(split.packet_loss):
        return LowerBound(nan, "unknown", kept, nan, nan, None, None, nan, split,
                          f"bandwidth subproblem: {split.status}: {split.reason}")
    eps_min = max(0.0, float(split.packet_loss) - EPS_MARGIN)
    if not eps_min < 1.0:
        raise InvalidArgumentError(f"the least achievable loss must be < 1 for this bound, "
                                   f"got eps_min = {eps_min:g}")
    x0 = prob.estimate[0]
    rho = float(prob.rho[0])
    scale = float(np.linalg.norm(x0))
    floor = (float(gain_independent_rate_floor(x0, eps_min, prob.a_tilde, prob.b_tilde,
                                               prob.p_lyapunov)) if scale > 0 else nan)
    if scale == 0:
        return LowerBound(0.0, "optimal", kept, eps_min, eps_min,
                          np.zeros((prob.horizon, prob.n_inputs)),
                          np.zeros((prob.horizon + 1, prob.n_states)), nan, split,
                          "X^_0 = 0: J = 0")
    program = program or relaxation_program(prob, keep_convergence)
    e0 = float(_quantization_error_power(prob.box_lower[0], prob.box_upper[0], prob.bits[0]))
    status, value, reason = program.solve(x0 / scale, rho, eps_min, e0 / scale**2, options)
    if status == "infeasible":
        return LowerBound(float("inf"), "infeasible", kept, eps_min, nan, None, None, floor,
                          split, f"the relaxation is infeasible, hence P1 is ({reason}); "
                          f"gain-independent floor at eps_min: {floor:.6g} vs rho = {rho:g}")
    if status != "optimal":
        return LowerBound(nan, "unknown", kept, eps_min, nan, None, None, floor, split, reason)
    return LowerBound(float(scale**2 * value * (1.0 - VALUE_MARGIN)), "optimal", kept, eps_min,
                      program.solution["eps"], scale * program.solution["v"],
                      scale * program.solution["x"], floor, split, reason)


def _keep_convergence(prob: P1Problem, keep: bool | None) -> bool:
    """Whether the relaxation may keep P1c: only where the stability condition has it."""
    has_p1c = uses_theorem4(prob.stability)
    if keep is None:
        return has_p1c
    if keep and not has_p1c:
        raise InvalidArgumentError(f"keep_convergence=True bounds only problems with P1c; "
                                   f"this one has stability {prob.stability!r}")
    return bool(keep)


def p1_lower_bound_values(problem: P1Problem, splits, *,
                          options: SolverOptions = DEFAULT_SOLVER) -> np.ndarray:
    """``p1_lower_bound(problem.instance(i), split=splits[i]).value`` for every instance
    ``i`` (the sweep's path): the per-instance numbers (least loss, scale, ``E_0``, rho) in
    one array program, then one re-solve of the plant's compiled relaxation per instance.
    ``+inf`` where P1 is certified infeasible, NaN where a status is unknown.

    ``splits``: one :class:`~csc_analysis.bounds.bandwidth.SplitResult` per instance (e.g.
    :func:`~csc_analysis.bounds.bandwidth.least_loss_split`; only its status and least
    loss are used).
    """
    n_i = problem.n_instances
    splits = list(splits)
    if len(splits) != n_i:
        raise InvalidArgumentError(f"splits: expected one per instance ({n_i}), got "
                                   f"{len(splits)}")
    out = np.full(n_i, np.nan)
    loss = np.array([float(sp.packet_loss) if sp.status == "optimal" else np.nan
                     for sp in splits])
    infeasible = np.array([sp.status == "infeasible" for sp in splits])
    out[infeasible] = np.inf
    ok = ~infeasible & np.isfinite(loss)
    eps_min = np.maximum(0.0, loss - EPS_MARGIN)
    if np.any(ok & ~(eps_min < 1.0)):
        bad = float(eps_min[ok & ~(eps_min < 1.0)][0])
        raise InvalidArgumentError(f"the least achievable loss must be < 1 for this bound, "
                                   f"got eps_min = {bad:g}")
    x0 = np.asarray(problem.estimate, float)
    scale = np.linalg.norm(x0, axis=1)
    out[ok & (scale == 0)] = 0.0
    e0 = np.asarray(_quantization_error_power(problem.box_lower, problem.box_upper,
                                              problem.bits), float)
    rho = np.asarray(problem.rho, float)
    program = None
    for i in np.flatnonzero(ok & (scale > 0)):
        program = program or relaxation_program(problem.instance(int(i)),
                                                _keep_convergence(problem, None))
        status, value, _ = program.solve(x0[i] / scale[i], float(rho[i]), float(eps_min[i]),
                                         float(e0[i]) / scale[i] ** 2, options)
        if status == "infeasible":
            out[i] = np.inf
        elif status == "optimal":
            out[i] = float(scale[i] ** 2 * value * (1.0 - VALUE_MARGIN))
    return out


class RelaxationProgram:
    """The relaxation of the module docstring, compiled once (cvxpy Parameters, DPP) for
    a plant, weights, horizon and variant; :meth:`solve` sets the per-instance data
    (the normalised estimate ``X^_0/|X^_0|``, rho, eps_min and ``E_0/|X^_0|^2``) and
    re-solves without recompiling. Build it with :func:`relaxation_program` (cached)."""

    def __init__(self, prob: P1Problem, keep_convergence: bool = True) -> None:
        cf = closed_form(prob.variant)
        a_t, b_t, n, m, hor = (prob.a_tilde, prob.b_tilde, prob.n_states, prob.n_inputs,
                               prob.horizon)
        p = prob.p_lyapunov
        self._a, self._b, self._p = a_t, b_t, p
        q_h, r_h, pf_h, p_h = (_sqrt_psd(prob.q), _sqrt_psd(prob.r),
                               _sqrt_psd(prob.p_terminal), _sqrt_psd(p))
        w_f = 0.5 if cf == "printed" else 1.0
        self.x = cp.Variable((hor + 1, n), name="X")
        self.v = cp.Variable((hor, m), name="v")
        self.e = cp.Variable(name="eps")
        self.xn = cp.Parameter(n, name="x0_normalised")
        self.eps_min = cp.Parameter(name="eps_min")
        self.c_r = cp.Parameter(nonneg=True, name="one_over_one_minus_eps_min_squared")
        self.g = cp.Parameter(m, name="B_P_A_x0")
        self.room = cp.Parameter(name="rho_x0_P_norm_squared_minus_A_x0_P_norm_squared")
        self.e0s = cp.Parameter(nonneg=True, name="E0_over_x0_norm_squared")
        cost = (cp.sum_squares(self.x[:hor] @ q_h.T) + self.c_r * cp.sum_squares(self.v @ r_h.T)
                + w_f * cp.sum_squares(pf_h @ self.x[hor]))
        cons = [self.x[0] == self.xn, self.x[1:] == self.x[:hor] @ a_t.T + self.v @ b_t.T,
                self.e >= self.eps_min, self.e <= 1.0]
        if keep_convergence:
            m_in = prob.b_continuous if cf == "printed" else b_t
            # the form of the module docstring with x_1 = A~X + B~v_0 substituted and
            # |A~X|_P^2 moved to the right: the same set, without the cancellation of two
            # numbers of size |X|_P^2 whose difference (the room) is ~1e-6 of them near the
            # feasibility edge, where Clarabel otherwise stops "almost solved"
            cons.append(2.0 * (self.g @ self.v[0])
                        + cp.quad_over_lin(p_h @ b_t @ self.v[0], 1.0 - self.e)
                        + self.e0s * cp.quad_over_lin(p_h @ m_in @ self.v[0], 1.0 - self.e)
                        <= self.room)
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        if not self.problem.is_dcp(dpp=True):  # pragma: no cover - a programming error
            raise RuntimeError("the P1 relaxation is not DPP")
        self._params = (self.xn, self.eps_min, self.c_r, self.g, self.room, self.e0s)
        self._direct: _DirectClarabel | None = None
        self._direct_tried = False
        self.solution: dict | None = None

    def parameter_vector(self, xn, rho: float, eps_min: float,
                         e0_scaled: float) -> np.ndarray:
        """The values of the program's Parameters (in their order, flattened) for one
        instance: ``x = X^_0/|X^_0|``, eps_min, ``1/(1-eps_min)^2``, ``B~'PA~x``,
        ``rho |x|_P^2 - |A~x|_P^2`` and ``E_0/|X^_0|^2``."""
        xn = np.asarray(xn, float)
        ax = self._a @ xn
        room = float(rho) * float(xn @ self._p @ xn) - float(ax @ self._p @ ax)
        return np.concatenate([xn, [float(eps_min), 1.0 / (1.0 - float(eps_min)) ** 2],
                               self._b.T @ self._p @ ax, [room, float(e0_scaled)]])

    def set_parameters(self, pvec) -> None:
        """Set the cvxpy Parameters from :meth:`parameter_vector` (the path through cvxpy)."""
        k = 0
        for p in self._params:
            size = int(np.prod(p.shape)) if p.shape else 1
            p.value = pvec[k:k + size].reshape(p.shape) if p.shape else float(pvec[k])
            k += size

    def solve(self, xn, rho: float, eps_min: float, e0_scaled: float,
              options: SolverOptions = DEFAULT_SOLVER) -> tuple[str, float, str]:
        """Solve for one instance; returns (status, value, solver reason) and leaves the
        optimal ``X``, ``v`` and ``eps`` in :attr:`solution` (None unless optimal).

        The first attempt, when it is Clarabel, runs on the compiled parameter-to-data map
        (:meth:`_DirectClarabel.solve_fast`); any status but solved or infeasible, or
        another solver, goes through cvxpy with every attempt of ``options``."""
        pvec = self.parameter_vector(xn, rho, eps_min, e0_scaled)
        self.solution = None
        if not self._direct_tried:
            self._direct_tried = True
            self.set_parameters(pvec)
            self._direct = _DirectClarabel.build(self.problem, self._params)
        direct = self._direct
        if direct is not None and options.attempts and options.attempts[0][0] == cp.CLARABEL:
            # the first attempt straight through Clarabel; a status other than solved or
            # infeasible falls through to every attempt of ``options`` (the same judgement)
            fast = direct.solve_fast(pvec, options.attempts[0][1])
            if fast is not None and fast[0] != "unknown":
                status, value, reason, sol = fast
                if status == "optimal":
                    self.solution = {"x": sol[self.x], "v": sol[self.v],
                                     "eps": float(sol[self.e])}
                return status, value, reason
        self.set_parameters(pvec)
        run = None if direct is None else (lambda solver, settings:
                                           direct.run(pvec, solver, settings))
        out = solve(self.problem, options, run)
        if out.status == "optimal":
            self.solution = {"x": np.asarray(self.x.value), "v": np.asarray(self.v.value),
                             "eps": float(self.e.value)}
        return out.status, float(out.value) if out.status == "optimal" else float("nan"), \
            out.reason


class _DirectClarabel:
    """Clarabel called on the canonical data of a DPP problem without cvxpy's per-solve
    parameter application.

    For a DPP problem the data cvxpy hands to Clarabel (``P``, ``q``, ``A``, ``b`` and the
    objective offset) is an affine function of the parameter values (cvxpy's parametric
    cone program). :meth:`build` samples it at zero and at each unit parameter entry once
    (``problem.get_problem_data``), stores the affine map on the union sparsity pattern,
    and checks it against cvxpy's own data at a random parameter point (to 1e-12
    relative; otherwise the direct path is not used). :meth:`run` evaluates the map, solves
    with cvxpy's own Clarabel interface (same settings, cones, status map) and unpacks
    through cvxpy's inverse data, so the problem's status, value and variables are set as
    ``problem.solve`` sets them. Attempts with another solver return False (run by cvxpy).
    """

    def __init__(self, problem, chain, inverse, data, pattern, values, offset) -> None:
        self.problem, self.chain, self.inverse, self.data = problem, chain, inverse, data
        self.pattern, self.values, self.offset = pattern, values, offset

    @staticmethod
    def _sample(problem, params, vec):
        k = 0
        for p in params:
            size = int(np.prod(p.shape)) if p.shape else 1
            p.value = vec[k:k + size].reshape(p.shape) if p.shape else float(vec[k])
            k += size
        data, chain, inverse = problem.get_problem_data(cp.CLARABEL)
        arrays = {key: (data[key].toarray() if hasattr(data[key], "toarray")
                        else np.asarray(data[key], float))
                  for key in ("P", "c", "A", "b")}
        return arrays, float(inverse[-1]["offset"]), data, chain, inverse

    @classmethod
    def build(cls, problem, params) -> _DirectClarabel | None:
        import scipy.sparse as sp

        saved = [p.value for p in params]
        try:
            n = sum(int(np.prod(p.shape)) if p.shape else 1 for p in params)
            base, off0, data, chain, inverse = cls._sample(problem, params, np.zeros(n))
            if "P" not in data or chain.solver.name() != cp.CLARABEL:
                return None
            cols = [base]
            offs = [off0]
            for j in range(n):
                arr, off = cls._sample(problem, params, np.eye(n)[j])[:2]
                cols.append({k: arr[k] - base[k] for k in base})
                offs.append(off - off0)
            pattern, values = {}, {}
            for key in ("P", "A"):
                mask = np.zeros(base[key].shape, bool)
                for c in cols:
                    mask |= c[key] != 0
                m = sp.csc_array(mask.astype(float))
                rows = m.indices
                colidx = np.repeat(np.arange(mask.shape[1]), np.diff(m.indptr))
                pattern[key] = (m.indices, m.indptr, mask.shape)
                values[key] = np.stack([c[key][rows, colidx] for c in cols], axis=1)
            for key in ("c", "b"):
                values[key] = np.stack([np.ravel(c[key]) for c in cols], axis=1)
            self = cls(problem, chain, inverse, data, pattern, values, np.array(offs))
            # check the affine map against cvxpy's own data at a random parameter point
            rng = np.random.default_rng(0)
            vec = np.abs(rng.normal(size=n)) + 0.1
            ref, ref_off = cls._sample(problem, params, vec)[:2]
            mine, mine_off = self._data(vec)
            for key, ref_arr in ref.items():
                got = mine[key].toarray() if hasattr(mine[key], "toarray") else mine[key]
                scale = max(1.0, float(np.max(np.abs(ref_arr), initial=0.0)))
                if not np.max(np.abs(got - ref_arr), initial=0.0) <= 1e-12 * scale:
                    return None
            if not abs(mine_off - ref_off) <= 1e-12 * max(1.0, abs(ref_off)):
                return None
            return self
        finally:
            for p, v in zip(params, saved, strict=True):
                p.value = v

    def _fast_setup(self) -> bool:
        """Cones, the upper-triangle part of P's pattern and the variables' offsets in
        Clarabel's x (from the last cone-stuffing inverse data), once."""
        if getattr(self, "_fast", None) is not None:
            return self._fast is not False
        from cvxpy.reductions.inverse_data import InverseData
        from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import dims_to_solver_cones

        try:
            maps = [inv for inv in self.inverse if isinstance(inv, InverseData)
                    and isinstance(getattr(inv, "var_offsets", None), dict)
                    and all(v.id in inv.var_offsets for v in self.problem.variables())]
            indices, indptr, shape = self.pattern["P"]
            cols = np.repeat(np.arange(shape[1]), np.diff(indptr))
            upper = indices <= cols  # Clarabel takes the upper triangle of P
            counts = np.bincount(cols[upper], minlength=shape[1])
            self._fast = {
                "cones": dims_to_solver_cones(self.data["dims"]),
                "status": self.chain.solver.STATUS_MAP,
                "upper": upper,
                "p_pattern": (indices[upper], np.concatenate([[0], np.cumsum(counts)]),
                              shape),
                "offsets": {v: (maps[-1].var_offsets[v.id], v.shape)
                            for v in self.problem.variables()},
                "settings": {},
            }
        except (AttributeError, IndexError, KeyError, TypeError, ValueError):
            self._fast = False
        return self._fast is not False

    def solve_fast(self, vec, settings: dict,
                   want_values: bool = True) -> tuple[str, float, str, dict] | None:
        """One Clarabel solve on the mapped data, without cvxpy's solve path.

        Returns ``(status, value, reason, values)``: ``"optimal"`` when Clarabel reports
        *solved* (``value`` = Clarabel's primal objective + cvxpy's offset, as cvxpy reports
        it; ``values``: each variable's value, from Clarabel's x through the cone-stuffing
        offsets, when ``want_values``), ``"infeasible"`` when it reports *primal
        infeasible*, else ``"unknown"`` (the caller moves on to its next attempt, as
        :func:`~._solver.solve` does). None when this path is not available. Equality with
        ``problem.solve`` is tested.
        """
        import clarabel
        import scipy.sparse as sp

        if not self._fast_setup():
            return None
        f = self._fast
        key = repr(sorted(settings.items()))
        if key not in f["settings"]:
            f["settings"][key] = self.chain.solver.parse_solver_opts(False, dict(settings))
        w = np.concatenate([[1.0], np.asarray(vec, float)])
        p_idx, p_ptr, shape = f["p_pattern"]
        p_mat = sp.csc_matrix((self.values["P"][f["upper"]] @ w, p_idx, p_ptr), shape=shape)
        a_idx, a_ptr, a_shape = self.pattern["A"]
        a_mat = sp.csc_matrix((self.values["A"] @ w, a_idx, a_ptr), shape=a_shape)
        q, b = self.values["c"] @ w, self.values["b"] @ w
        try:
            sol = clarabel.DefaultSolver(p_mat, q, a_mat, b, f["cones"],
                                         f["settings"][key]).solve()
        except (ArithmeticError, ValueError) as exc:  # numerical failure inside the solver
            return "unknown", float("nan"), f"CLARABEL: {type(exc).__name__}: {exc}", {}
        status = f["status"].get(str(sol.status))
        tag = "CLARABEL" + (" (tight)" if settings else "")
        if status == cp.OPTIMAL:
            values = {}
            if want_values:
                x = np.asarray(sol.x)
                for var, (off, shp) in f["offsets"].items():
                    size = int(np.prod(shp)) if shp else 1
                    val = x[off:off + size]
                    values[var] = val.reshape(shp, order="F") if shp else float(val[0])
            return ("optimal", float(sol.obj_val) + float(self.offset @ w),
                    f"{tag}: optimal", values)
        if status == cp.INFEASIBLE:
            return "infeasible", float("nan"), f"{tag}: infeasible", {}
        return "unknown", float("nan"), f"{tag}: {status}", {}

    def _data(self, vec):
        import scipy.sparse as sp

        w = np.concatenate([[1.0], vec])
        data = dict(self.data)
        for key in ("P", "A"):
            indices, indptr, shape = self.pattern[key]
            data[key] = sp.csc_array((self.values[key] @ w, indices, indptr), shape=shape)
        data["c"] = self.values["c"] @ w
        data["b"] = self.values["b"] @ w
        return data, float(self.offset @ w)

    def run(self, vec, solver: str, settings: dict) -> bool:
        if solver != cp.CLARABEL:
            return False
        data, offset = self._data(np.asarray(vec, float))
        last = self.inverse[-1]
        if isinstance(last, SolverInverseData):
            last = SolverInverseData({**last.inverse_data, "offset": offset},
                                     last.solver_instance, dict(settings))
        else:
            last = {**last, "offset": offset}
        inverse = [*self.inverse[:-1], last]
        solution = self.chain.solver.solve_via_data(data, False, False, dict(settings))
        self.problem.unpack_results(solution, self.chain, inverse)
        return True


_PROGRAMS: dict[tuple, RelaxationProgram] = {}


def relaxation_program(prob: P1Problem, keep_convergence: bool = True) -> RelaxationProgram:
    """The compiled :class:`RelaxationProgram` for this instance's plant, weights, horizon
    and variant (cached per process: the key holds every array the program is built on)."""
    cf = closed_form(prob.variant)
    arrays = (prob.a_tilde, prob.b_tilde, prob.b_continuous, prob.q, prob.r, prob.p_terminal,
              prob.p_lyapunov)
    key = (cf, int(prob.horizon), bool(keep_convergence),
           *(np.ascontiguousarray(a, float).tobytes() for a in arrays))
    if key not in _PROGRAMS:
        if len(_PROGRAMS) > 16:
            _PROGRAMS.clear()
        _PROGRAMS[key] = RelaxationProgram(prob, keep_convergence)
    return _PROGRAMS[key]


def optimality_gap(cost: float, lower_bound: LowerBound | float) -> float:
    """Certified relative gap ``(J - LB) / J`` of a feasible design with cost J.

    ``lower_bound`` is a :class:`LowerBound` or its value. NaN when the bound is not
    finite; J must be positive.
    """
    lb = lower_bound.value if isinstance(lower_bound, LowerBound) else float(lower_bound)
    j = float(cost)
    if not j > 0 or not np.isfinite(j):
        raise InvalidArgumentError(f"cost must be a positive finite number, got {cost!r}")
    if not np.isfinite(lb):
        return float("nan")
    return (j - lb) / j
