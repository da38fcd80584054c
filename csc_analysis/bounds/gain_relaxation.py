"""The McCormick relaxation of P1 on a box of gains: u_t = K x_t kept through envelopes.

The bound of :mod:`.lower_bound` frees the input sequence and loses 22.8 % against the DE
design at Table II (median 7.8 %, up to 31 % over the report's grid). This relaxation keeps
the static gain through McCormick envelopes on a box of gains; :mod:`.gain_branch` branches
on K with it.

**What is relaxed.** :mod:`.loss_reduction` shows ``P1 = V(eps_min)`` with
``V(eps) = min_K {J(K, eps) : P1c(K, eps), K in the box}`` nondecreasing in eps (the
bandwidths enter only through the loss, ``P1b``/``P1d``/Theorem 1's domain do not involve
K). :func:`~.loss_reduction.reachable_loss` gives ``eps_lower <= eps_min``, so
``V(eps_lower) <= V(eps_min) = J*``: every quantity below is at ``eps = eps_lower``
(``keep = 1 - eps``), and a lower bound of V(eps_lower) is one of J*. In the scaled units
of :func:`~.global_model.reduced_data` (states divided by s = |X^_0|, cost by s^2), for
every gain K of a box B = [k_lo, k_hi] with trajectory ``x_{t+1} = A~x_t + keep B~u_t``,
``u_t = K x_t`` (``P1f``), the point (K, x, u, W = K_ij x_{t,j}, t_1 = Tr(K'B~'B~K), ...)
satisfies every constraint of the relaxation:

* ``P1f`` exactly (linear in x, u), ``u_0 = K x_0`` exactly (x_0 = X^_0/s is data);
* ``u_t = sum_j W_{t,ij}`` with the four McCormick inequalities of each product
  ``W = K_ij x_{t,j}`` over ``K_ij in [k_lo, k_hi]``, ``x_{t,j} in [xl, xh]`` (t >= 1):
  they hold for any product of two numbers in their intervals;
* state and input intervals [xl, xh], [ul, uh] that contain the trajectory of every K in
  B: interval arithmetic through ``x_{t+1} = A~x_t + keep B~(K x_t)`` (as
  :func:`~.global_model.state_intervals`), intersected at every step with the caps that
  the cutoff implies (next item), so that they do not blow up over the horizon;
* with an upper bound U (a feasible design's cost, e.g. DE's: U >= J* since P1 =
  V(eps_min) <= J_DE), the cutoff ``J <= U``: ``x_0'Qx_0`` is fixed and every other term of
  ``ControlCost`` is >= 0, so ``x_t'Qx_t <= U/s^2 - x_0'Qx_0 =: c`` and hence
  ``|x_{t,j}| <= sqrt(c (Q^-1)_jj)`` (Cauchy-Schwarz; Q > 0), likewise for u with R and x_N
  with w P_f. A box whose relaxation exceeds U, or is infeasible under the cutoff, holds
  no design cheaper than U and is pruned; the bound reported is the minimum of U and the
  open boxes' bounds, which is <= J* whenever U >= J* (the optimum lies in an open box, or
  every box has bound >= U >= J*, so J* = U) and <= U < J* otherwise: valid for any U;
* the cost ``sum_{t<N} x_t'Qx_t + u_t'Ru_t + w x_N'P_f x_N`` (``ControlCost``; w = 1/2
  printed, 1 derived) exactly (convex quadratic);
* ``P1c`` (``rhoTheorem`` at X^_0): ``va + keep (2 g'u_0 + u_0'Gu_0 + F_e t_2) <= rho`` with
  ``t_2 = Tr(K'M'PMK)`` (M = B printed, B~ derived), ``F_e = alpha + beta t_1`` (``Longeq_1``,
  alpha, beta >= 0) and, derived, ``F_e >= E_0``. The left side grows in t_1 and t_2, so
  epigraph variables ``t_1 >= Tr(K'B~'B~K)``, ``t_2 >= Tr(K'M'PMK)`` are exact. For one
  input (m = 1) both traces are multiples of |K|^2 (the "trace link" of
  :mod:`.global_model`), ``t_2 = (M'PM/B~'B~) t_1``, and ``F_e t_2`` becomes
  ``max(alpha r t_1 + beta r t_1^2, E_0 r t_1)``: P1c is a convex constraint in (u_0, t_1),
  kept exactly. For m > 1 the product ``t_1 t_2`` is replaced by a variable w above its two
  McCormick under-estimators on [t_1lo, t_1hi] x [t_2lo, t_2hi] (bounds of the traces over
  the box and the ball: ``lambda_min/max`` of the Gram matrix times the least/largest
  |K|_F^2): valid because the true (t_1, t_2) lie in that rectangle and beta >= 0;
* the gain box intersected with the ball ``|K|_F <= R`` that P1c itself implies
  (:func:`~.global_model.gain_radius`, ``rhoTheorem``).

So the relaxation's minimum over B is <= min {J : K in B, P1c} and the minimum over the
boxes of a partition is <= V(eps_lower) <= J*. It is a convex QCQP (second-order cones),
compiled once per plant, weights, horizon, variant and cutoff with cvxpy Parameters (DPP,
:class:`GainRelaxationProgram`), and re-solved by Clarabel on the compiled parameter-to-data
map of :class:`~.lower_bound._DirectClarabel` for every box. Each node value is the
solver's optimum less :data:`VALUE_MARGIN` relative (its tolerance); a pruned-as-infeasible
box rests on Clarabel's infeasibility certificate, as in :mod:`.lower_bound`.

**Bound tightening** (valid for the same reasons): ``u_0 = K X^_0/s`` is confined by P1c
itself to an interval (:func:`p1c_input_interval`), which enters the propagation of x_1 and
so of every later state; this alone took the root gap at Table II from 3.8 % to 3.2 % and
at (rho, D_c,max, r) = (0.99945, 0.085 s, 6) from 10.7 % to 8.1 %. Optionally (``obbt``)
each gain entry is minimised and maximised over the root relaxation with the cutoff and
the box shrunk to those values (less a margin); measured at the hard points of
:mod:`.gain_branch` it buys nothing (same gap, a few more solves), so it is off by default.
The intervals handed to the program are widened by :data:`WIDEN` of their width (u_0's
is tangent to P1c, a degenerate pair of active constraints), and a box the solver does not
finish is retried with wider intervals and other Clarabel settings (:data:`NODE_SOLVER`);
if it still fails it keeps its parent's bound.

The branch and bound that uses it, and the measured gaps: :mod:`.gain_branch`.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np

from ..model.design import P1Problem
from ..variants import closed_form
from ._solver import SolverOptions, solve
from .global_model import (  # noqa: F401 (capped_intervals, cost_caps: re-exported)
    INTERVAL_PAD,
    ReducedData,
    capped_intervals,
    cost_caps,
)
from .lower_bound import _DirectClarabel, _sqrt_psd

KEPT_CONSTRAINTS: tuple[str, ...] = (
    "reduction: P1 = V(eps_min) >= V(eps_lower), V nondecreasing (loss_reduction)",
    "P1f: x_{t+1} = A~x_t + keep B~u_t, u_0 = K X^_0 exactly",
    "u_t = K x_t (t >= 1) through McCormick envelopes of K_ij x_{t,j} on the gain box and "
    "interval bounds of the states",
    "ControlCost exactly (convex quadratic); with an upper bound U: J <= U and the state and "
    "input caps it implies",
    "P1c at X^_0: exact convex form for m = 1 (trace link); m > 1: McCormick under-estimator "
    "of Tr(K'B~'B~K) Tr(K'M'PMK)",
    "gain box intersected with the Theorem 4 ball |K|_F <= R (gain_radius)",
)
VALUE_MARGIN = 1e-6      # relative margin taken off each relaxation value (solver tolerance)
CUTOFF_SLACK = 1e-5      # the cutoff J <= U (1 + CUTOFF_SLACK): robust to rounding, and
                         # keeps an interior when U is within ~1e-7 of J* (DE optimal, the
                         # relaxation tight), where Clarabel otherwise leaves boxes unsolved
WIDEN = 1e-2             # intervals handed to the program are widened by this (relative)
OBBT_MARGIN = 1e-7       # relative (to the box width) margin on tightened gain bounds
#: Clarabel with its defaults, then with a shorter step and then a larger static
#: regularisation: on the boxes the first attempt leaves "AlmostSolved", these finish about
#: two in three (measured on the failures of two grid points). No SCS: an unsolved box keeps
#: its parent's bound.
NODE_SOLVER = SolverOptions(attempts=((cp.CLARABEL, {}),
                                      (cp.CLARABEL, {"max_step_fraction": 0.9}),
                                      (cp.CLARABEL, {"static_regularization_constant": 1e-7})))

def p1c_input_interval(d: ReducedData) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on the scaled first input ``u_0 = K X^_0/s`` that ``P1c`` implies for every
    gain: with ``F_e >= f_0`` (:func:`~.global_model.fe_floor`) and ``Tr(K'M'PMK) >=
    u_0'M'PMu_0/|X^_0|^2`` (``KK' >= KXX'K'/|X|^2``), P1c gives ``keep (2 g'u + u'Hu) <=
    rho - va`` with ``H = G + f_0 M'PM/|X|^2_P`` (scaled as :func:`reduced_data`), an
    ellipsoid ``(u - c)'H(u - c) <= e`` (c = -H^-1 g), hence ``|u_i - c_i| <= sqrt(e
    (H^-1)_ii)``. Infinite where H is singular; an empty interval (lo > hi) where P1c
    cannot hold."""
    from .global_model import fe_floor

    m = d.g.size
    h = d.gram + fe_floor(d) * d.gram_m
    w = np.linalg.eigvalsh(0.5 * (h + h.T))
    if not d.keep > 0 or w[0] <= 1e-12 * max(1.0, float(w[-1])):
        return np.full(m, -np.inf), np.full(m, np.inf)
    h_inv = np.linalg.inv(h)
    c = -h_inv @ d.g
    e = (d.rho - d.va) / d.keep + float(d.g @ h_inv @ d.g)
    if e < 0:
        return np.full(m, 1.0), np.full(m, -1.0)
    r = np.sqrt(e * np.diag(h_inv))
    pad = 1e-9 * (np.abs(c) + r) + 1e-15
    return c - r - pad, c + r + pad


class GainRelaxationProgram:
    """The relaxation of the module docstring for one box, compiled once (cvxpy Parameters,
    DPP) per plant, weights, horizon, variant and ``cutoff``; :meth:`solve` sets the data of
    a box and re-solves. Build it with :func:`gain_relaxation_program` (cached)."""

    def __init__(self, prob: P1Problem, cutoff: bool) -> None:
        cf = closed_form(prob.variant)
        a_t, b_t, n, m, hor = (prob.a_tilde, prob.b_tilde, prob.n_states, prob.n_inputs,
                               prob.horizon)
        self.n, self.m, self.hor, self.cutoff = n, m, hor, cutoff
        mn, h1 = m * n, hor - 1
        m_in = prob.b_continuous if cf == "printed" else b_t
        self._gram_b = b_t.T @ b_t
        self._gram_mp = m_in.T @ prob.p_lyapunov @ m_in  # M'PM (divided by |X|^2_P later)
        self._gram_g = b_t.T @ prob.p_lyapunov @ b_t
        self.link = m == 1 and float(self._gram_b[0, 0]) > 0
        w_f = 0.5 if cf == "printed" else 1.0
        P = cp.Parameter
        self.K = cp.Variable((m, n), name="K")
        self.x = cp.Variable((hor + 1, n), name="x")
        self.u = cp.Variable((hor, m), name="u")
        self.t1 = cp.Variable(nonneg=True, name="t1")
        self.f = cp.Variable(nonneg=True, name="FeT2")
        p = {"x0": P(n), "keep": P(nonneg=True), "klo": P((m, n)), "khi": P((m, n)),
             "xlb": P((hor, n)), "xhb": P((hor, n)), "ulb": P((hor, m)), "uhb": P((hor, m)),
             "rad2": P(nonneg=True), "c_cost": P(nonneg=True), "d": P(mn),
             "c_lin": P(m), "c_quad": P(nonneg=True), "a1": P(nonneg=True),
             "a2": P(nonneg=True), "a3": P(nonneg=True), "rhs": P()}
        if h1 > 0:
            p.update({f"mc{i}": P((h1, mn)) for i in range(4)})
        if cutoff:
            p["ub"] = P(nonneg=True)
        if not self.link:
            p.update({"c_m": P(nonneg=True), "t1lo": P(nonneg=True), "t1hi": P(nonneg=True),
                      "t2lo": P(nonneg=True), "t2hi": P(nonneg=True), "t12lo": P(nonneg=True),
                      "t12hi": P(nonneg=True)})
        self.p = p
        q_h, r_h, pf_h = _sqrt_psd(prob.q), _sqrt_psd(prob.r), _sqrt_psd(prob.p_terminal)
        cost = (cp.sum_squares(self.x[:hor] @ q_h.T) + cp.sum_squares(self.u @ r_h.T)
                + w_f * cp.sum_squares(pf_h @ self.x[hor]))
        k_vec = cp.reshape(self.K, (1, mn), order="C")
        cons = [self.x[0] == p["x0"],
                self.x[1:] == self.x[:hor] @ a_t.T + p["keep"] * (self.u @ b_t.T),
                self.u[0] == self.K @ p["x0"],
                self.K >= p["klo"], self.K <= p["khi"], cp.sum_squares(self.K) <= p["rad2"],
                self.x[1:] >= p["xlb"], self.x[1:] <= p["xhb"],
                self.u >= p["ulb"], self.u <= p["uhb"]]
        if h1 > 0:
            self.w = cp.Variable((h1, mn), name="W")
            ones = np.ones((h1, 1))
            x_rep = cp.hstack([self.x[1:hor]] * m) if m > 1 else self.x[1:hor]
            k_rep = ones @ k_vec
            klo_rep = ones @ cp.reshape(p["klo"], (1, mn), order="C")
            khi_rep = ones @ cp.reshape(p["khi"], (1, mn), order="C")
            xl_rep = cp.hstack([p["xlb"][:h1]] * m) if m > 1 else p["xlb"][:h1]
            xh_rep = cp.hstack([p["xhb"][:h1]] * m) if m > 1 else p["xhb"][:h1]
            mul = cp.multiply
            cons += [self.w >= mul(klo_rep, x_rep) + mul(xl_rep, k_rep) - p["mc0"],
                     self.w >= mul(khi_rep, x_rep) + mul(xh_rep, k_rep) - p["mc1"],
                     self.w <= mul(khi_rep, x_rep) + mul(xl_rep, k_rep) - p["mc2"],
                     self.w <= mul(klo_rep, x_rep) + mul(xh_rep, k_rep) - p["mc3"]]
            for i in range(m):
                cons.append(self.u[1:, i] == cp.sum(self.w[:, i * n:(i + 1) * n], axis=1))
        # P1c, divided by |room| (the solver's tolerances then act on an O(1) right side)
        g_h = _sqrt_psd(self._gram_g)
        u0 = self.u[0]
        cons.append(p["c_lin"] @ u0 + p["c_quad"] * cp.sum_squares(g_h @ u0) + self.f
                    <= p["rhs"])
        cons.append(self.t1 >= cp.sum_squares(_sqrt_psd(self._gram_b) @ self.K))
        if self.link:  # F_e t_2 = max(alpha r t1 + beta r t1^2, E_0 r t1) (scaled)
            cons += [self.f >= p["a1"] * self.t1 + p["a2"] * cp.square(self.t1),
                     self.f >= p["a3"] * self.t1]
        else:  # F_e t_2 >= alpha t2 + beta w12, w12 >= McCormick(t1 t2); F_e t_2 >= E_0 t2
            self.t2 = cp.Variable(nonneg=True, name="t2")
            self.w12 = cp.Variable(nonneg=True, name="t1t2")
            cons += [self.t2 >= p["c_m"] * cp.sum_squares(_sqrt_psd(self._gram_mp) @ self.K),
                     self.t1 <= p["t1hi"], self.t2 <= p["t2hi"],
                     self.w12 >= p["t1lo"] * self.t2 + p["t2lo"] * self.t1 - p["t12lo"],
                     self.w12 >= p["t1hi"] * self.t2 + p["t2hi"] * self.t1 - p["t12hi"],
                     self.f >= p["a1"] * self.t2 + p["a2"] * self.w12,
                     self.f >= p["a3"] * self.t2]
        if cutoff:
            cons.append(cost <= p["ub"])
        self.cost = cost
        objective = p["c_cost"] * cost + p["d"] @ cp.reshape(self.K, (mn,), order="C")
        self.problem = cp.Problem(cp.Minimize(objective), cons)
        if not self.problem.is_dcp(dpp=True):  # pragma: no cover - a programming error
            raise RuntimeError("the gain relaxation is not DPP")
        self._names = tuple(p)
        self._params = tuple(p.values())
        self.vals: dict[str, object] = {}
        self._direct: _DirectClarabel | None = None
        self._direct_tried = False

    def set_box(self, d: ReducedData, k_lo, k_hi, radius: float, xl, xh, ul, uh,
                ub_scaled: float = np.inf) -> None:
        """Set the Parameters for one box (scaled units of :func:`reduced_data`)."""
        v, m, hor = self.vals, self.m, self.hor
        v["x0"] = d.x0
        v["keep"] = d.keep
        v["klo"], v["khi"] = k_lo, k_hi
        v["xlb"], v["xhb"] = xl[1:], xh[1:]
        v["ulb"], v["uhb"] = ul, uh
        big = float(np.sum(np.maximum(k_lo**2, k_hi**2)))
        v["rad2"] = min(radius**2, big) if np.isfinite(radius) else big
        if hor > 1:
            klo_v, khi_v = np.ravel(k_lo), np.ravel(k_hi)
            xl_r, xh_r = np.tile(xl[1:hor], (1, m)), np.tile(xh[1:hor], (1, m))
            v["mc0"] = klo_v * xl_r
            v["mc1"] = khi_v * xh_r
            v["mc2"] = khi_v * xl_r
            v["mc3"] = klo_v * xh_r
        if self.cutoff:
            v["ub"] = max(0.0, float(ub_scaled)) * (1 + CUTOFF_SLACK)
        room = d.rho - d.va
        sc = abs(room) if abs(room) > 1e-12 else 1.0
        tg = float(np.trace(self._gram_g))
        vx_fac = float(np.trace(d.gram)) / tg if tg > 0 else 0.0  # s^2/|X|^2_P
        v["c_lin"] = 2.0 * d.keep * d.g / sc
        v["c_quad"] = d.keep * vx_fac / sc  # gram = B~'PB~ s^2/|X|^2_P
        v["rhs"] = room / sc
        e0 = d.e0 if (d.derived and d.alpha < d.e0) else 0.0
        if self.link:
            r = float(d.gram_m[0, 0] / d.gram_b[0, 0])
            v["a1"] = d.keep * d.alpha * r / sc
            v["a2"] = d.keep * d.beta * r / sc
            v["a3"] = d.keep * e0 * r / sc
        else:
            c_m = float(np.trace(d.gram_m) / np.trace(self._gram_mp)) if np.trace(
                self._gram_mp) > 0 else 0.0  # 1/|X|^2_P
            v["c_m"] = c_m
            v["a1"] = d.keep * d.alpha / sc
            v["a2"] = d.keep * d.beta / sc
            v["a3"] = d.keep * e0 / sc
            near = np.where((k_lo <= 0) & (k_hi >= 0), 0.0, np.minimum(k_lo**2, k_hi**2))
            lo2, hi2 = float(near.sum()), v["rad2"]
            eb, em = np.linalg.eigvalsh(self._gram_b), np.linalg.eigvalsh(self._gram_mp) * c_m
            t1lo, t1hi = max(eb[0], 0.0) * lo2, eb[-1] * hi2 * (1 + 1e-9)
            t2lo, t2hi = max(em[0], 0.0) * lo2, em[-1] * hi2 * (1 + 1e-9)
            v["t1lo"], v["t1hi"] = t1lo, t1hi
            v["t2lo"], v["t2hi"] = t2lo, t2hi
            v["t12lo"], v["t12hi"] = t1lo * t2lo, t1hi * t2hi

    def solve(self, objective=None, options: SolverOptions = NODE_SOLVER,
              want_gain: bool = False):
        """Solve with the box set by :meth:`set_box`. ``objective``: None (the cost) or
        ``(j, sign)`` (minimise ``sign * vec(K)_j``). Returns (status, value, K); K (the
        relaxation's gain) only with ``want_gain`` (through cvxpy's unpacking), else None."""
        mn = self.m * self.n
        if objective is None:
            self.vals["c_cost"], self.vals["d"] = 1.0, np.zeros(mn)
        else:
            j, sign = objective
            self.vals["c_cost"] = 0.0
            self.vals["d"] = float(sign) * np.eye(mn)[j]
        if not self._direct_tried:
            self._direct_tried = True
            self._set_values()
            self._direct = _RawClarabel.build(self.problem, self._params)
        if self._direct is not None and not want_gain:
            pvec = np.concatenate([np.ravel(self.vals[k]) for k in self._names])
            return (*self._direct.status_value(pvec, options), None)
        self._set_values()
        direct = self._direct
        pvec = np.concatenate([np.ravel(q.value) for q in self._params])
        run = None if direct is None else (lambda solver, settings:
                                           direct.run(pvec, solver, settings))
        out = solve(self.problem, options, run)
        gain = np.asarray(self.K.value) if out.status == "optimal" else None
        return out.status, (float(out.value) if out.status == "optimal" else np.nan), gain

    def _set_values(self) -> None:
        for k in self._names:
            self.p[k].value = self.vals[k]


class _RawClarabel(_DirectClarabel):
    """:class:`~.lower_bound._DirectClarabel` that returns only the status and the optimal
    value (no cvxpy unpacking of the variables: a branch-and-bound node needs neither)."""

    def status_value(self, vec, options: SolverOptions) -> tuple[str, float]:
        """Status (``optimal``, ``infeasible``, ``unknown``) and value over the Clarabel
        attempts of ``options``, judged as :func:`~._solver.solve` judges them."""
        solver = self.chain.solver
        data = offset = None
        for name, settings in options.attempts:
            if name != cp.CLARABEL:
                continue
            fast = self.solve_fast(vec, settings, want_values=False)
            if fast is not None:
                if fast[0] != "unknown":
                    return fast[0], fast[1]
                continue
            if data is None:
                data, offset = self._data(np.asarray(vec, float))
            try:
                sol = solver.solve_via_data(data, False, False, dict(settings))
            except (cp.error.SolverError, ArithmeticError, ValueError):
                continue
            st = solver.STATUS_MAP.get(str(sol.status))
            if st == cp.OPTIMAL:
                return "optimal", float(sol.obj_val) + offset
            if st == cp.INFEASIBLE:
                return "infeasible", float("nan")
        return "unknown", float("nan")


_PROGRAMS: dict[tuple, GainRelaxationProgram] = {}


def gain_relaxation_program(prob: P1Problem, cutoff: bool = True) -> GainRelaxationProgram:
    """The compiled :class:`GainRelaxationProgram` for this plant, weights, horizon, variant
    and cutoff (cached per process; the key holds every array the program is built on)."""
    arrays = (prob.a_tilde, prob.b_tilde, prob.b_continuous, prob.q, prob.r, prob.p_terminal,
              prob.p_lyapunov)
    key = (closed_form(prob.variant), int(prob.horizon), bool(cutoff),
           *(np.ascontiguousarray(a, float).tobytes() for a in arrays),
           *(a.shape for a in arrays))
    if key not in _PROGRAMS:
        if len(_PROGRAMS) > 16:
            _PROGRAMS.clear()
        _PROGRAMS[key] = GainRelaxationProgram(prob, cutoff)
    return _PROGRAMS[key]
