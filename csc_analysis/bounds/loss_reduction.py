"""P1 reduced to the gain at the least loss: the bandwidth part of ``P1`` solved exactly.

The reduction (proved in ``derivations/p1_loss_reduction.py``, checked there against the full
model):

1. **P1 sees (W_u, W_d) only through eps_c and P1b.** In
   :func:`~csc_analysis.model.design.evaluate_designs` the cost (``ControlCost`` along
   ``P1f``), F_e (``Longeq_1``) and Theorem 4 (``rhoTheorem``) take the bandwidths only
   through ``keep = 1 - eps_c``; ``P1b`` (Theorem 3), ``P1d`` and Theorem 1's domain do not
   involve K. So P1 = min over eps in E of V(eps), with E the losses of the splits that meet
   P1b, P1d and the domain, and ``V(eps) = min_K {J(K, eps) : P1c(K, eps), K in the box}``.
2. **V is nondecreasing.** Write L = (1 - eps) K (the gain the prediction actually applies).
   For fixed L the predicted states do not depend on eps, ``J = sum x'Qx + sum (Lx)'R(Lx) /
   (1-eps)^2 + w x_N'P_f x_N``, and ``F_rho = |A~X|^2_P + 2 (LX)'B~'PA~X + [(LX)'B~'PB~(LX)
   + F_e Tr(L'M'PML)] / (1-eps)`` with ``F_e`` nondecreasing in ``eps/(1-eps)``: every
   eps-dependent term grows with eps. A design (K, eps) therefore maps to
   (K (1-eps)/(1-eps'), eps') for any eps' <= eps with a cost no larger, Theorem 4 still met
   and the gain still in its box (:func:`transfer_gain`). Hence **P1 = V(eps_min)**, the
   value at the least reachable loss.
3. **The least loss lies on the budget line.** eps_c decreases in each service rate, and
   the downlink branch of P1b (derived and printed, both branches) grows with W_d, so from a
   split with slack raising W_d stays feasible and lowers the loss
   (:mod:`~csc_analysis.bounds.bandwidth`). E itself is the interval [eps_min, eps_max]:
   the feasible splits form a connected set (for each W_u a segment of W_d, over an interval
   of W_u), and for the derived (and exact) Theorem 3 the largest loss sits at the corner
   ``C_u = lambda_u``, ``C_d = c_d lambda_u``, so
   ``eps_max = eps_c(theta_u lambda_u, theta_d c_d lambda_u)`` in closed form.

:func:`reachable_loss` brackets eps_min rigorously: ``eps_min`` is the loss of a split
verified by :func:`evaluate_designs` (from :func:`~csc_analysis.bounds.bandwidth.optimal_split`
or a grid node, whichever is lower) and ``eps_lower <= min E`` comes from cells of the budget
line: on a cell [a, b] of W_u, mu_u <= mu_u(b) and mu_d <= mu_d(W_0 - a) (both rates
increase with their bandwidth), so ``eps_c >= eps_c(mu_u(b), mu_d(W_0 - a))``; cells where an
upper bound of the P1b limits (the same monotonicity) stays below lambda_u, or a rate
stays <= 0, hold no feasible split. Cells below eps_min are refined. The cell bound uses
the stable form of Theorem 2 in floating point; ``eps_lower`` is lowered by
:data:`ROUNDING_MARGIN` (relative) for its rounding.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..model.design import P1Problem, evaluate_designs
from ..model.links import LinkParams, _capacity_closed_form, _capacity_exact, bandwidth_exponent
from ..model.queues import _packet_loss_derived, _packet_loss_printed
from ..validation import check_positive_int
from .bandwidth import optimal_split

ROUNDING_MARGIN = 1e-12  # relative margin for the floating-point cell bound
PRINTED_AGREEMENT = 1e-9  # printed Theorem 2 must agree with the stable form this closely
PRINTED_MIN_SEPARATION = 1e-6  # ... and D |mu_u - mu_d| at the least-loss split must exceed it
REACHABLE = "reachable"
UNREACHABLE = "infeasible"


@dataclass(frozen=True)
class ReachableLoss:
    """The losses E that P1b, P1d and Theorem 1's domain allow (one instance).

    ``eps_lower <= min E <= eps_min``; ``eps_min`` is the loss of the verified split
    (``w_u``, ``w_d``) [Hz]; ``eps_max`` the upper end of E (closed form, derived and exact
    variants; NaN for printed, where it is not derived). ``status`` is :data:`REACHABLE`
    or :data:`UNREACHABLE` (no split meets the constraints: P1 is infeasible).
    """

    status: str
    eps_lower: float
    eps_min: float
    w_u: float
    w_d: float
    eps_max: float
    cells: int
    source: str          # which method found the split
    reason: str = ""
    kind: str = "bound"

    @property
    def width(self) -> float:
        """``eps_min - eps_lower``: how far the least loss is known."""
        return self.eps_min - self.eps_lower


def transfer_gain(gain, eps_from: float, eps_to: float) -> np.ndarray:
    """The gain that applies the same L = (1 - eps) K at loss ``eps_to``:
    ``K (1 - eps_from) / (1 - eps_to)``.

    For ``eps_to <= eps_from`` the result is no larger entrywise (it stays in the gain box),
    costs no more and still meets Theorem 4 (module docstring, step 2). At ``eps_to = 1``
    (tiny D_c,max: every command late) no gain acts, and the gain is returned unchanged.
    """
    e_from = np.asarray(eps_from, dtype=float)
    e_to = np.asarray(eps_to, dtype=float)
    lost = e_to >= 1.0  # every command lost: L = 0 for any gain, all are equivalent
    factor = np.where(lost, 1.0, (1.0 - e_from) / np.where(lost, 1.0, 1.0 - e_to))
    return np.asarray(gain, dtype=float) * factor


def _rates(prob: P1Problem, link: LinkParams, w) -> tuple[np.ndarray, np.ndarray]:
    """(mu, C) of one link at bandwidths ``w`` [Hz]; -inf where out of the closed forms'
    domain (theta W / ln 2 <= 1) or W <= 0."""
    w = np.asarray(w, dtype=float)
    ws = np.where(w > 0, w, 1.0)
    lp = LinkParams(float(link.theta[0]), float(link.snr_linear[0]), float(link.beta[0]))
    if prob.variant == "exact":
        cap = _capacity_exact(ws, lp)
        ok = w > 0
    else:
        a = bandwidth_exponent(ws, lp.theta)
        ok = (w > 0) & (a > 1.0)
        cap = _capacity_closed_form(np.where(ok, ws, 1e9), lp, prob.variant)
    cap = np.where(ok, cap, -np.inf)
    return lp.theta * cap, cap


def _downlink_limit_upper(prob: P1Problem, w_d_hi, c_u_lo):
    """An upper bound of the derived downlink branch of P1b over a cell (W_d <= w_d_hi,
    C_u >= c_u_lo): it decreases in C_u and increases in W_d."""
    up, dn = prob.uplink, prob.downlink
    tu, td, cd = float(up.theta[0]), float(dn.theta[0]), float(prob.c_d[0])
    _, c_dn = _rates(prob, dn, w_d_hi)
    if td <= tu:
        return c_dn / cd
    return (td * c_dn / cd - (td - tu) * c_u_lo) / tu


def _printed_downlink_upper(prob: P1Problem, w_u_hi, w_d_hi):
    """Upper bound of the printed ``lambdaIneq1``/``lambdaIneq2`` over a cell: both grow
    with W_d, and lambdaIneq2 also with W_u."""
    from ..model.links import LN2

    up, dn = prob.uplink, prob.downlink
    tu, td, cd = float(up.theta[0]), float(dn.theta[0]), float(prob.c_d[0])
    su = float(up.snr_linear[0] * up.beta[0])
    sd = float(dn.snr_linear[0] * dn.beta[0])
    with np.errstate(invalid="ignore", divide="ignore"):
        if tu < td:
            val = (np.log(sd * (w_d_hi * td / LN2)) + cd * np.log(su)
                   + cd * np.log(w_u_hi * (td - tu) / LN2)) / (cd * tu)
        else:
            val = np.log(sd * (w_d_hi * td / LN2 - 1.0)) / (cd * td) - 1.0 / sd
    return np.where(np.isfinite(val), val, -np.inf)


def _cell_bounds(prob: P1Problem, edges: np.ndarray) -> np.ndarray:
    """Lower bound of the loss of any feasible split on each budget-line cell
    [edges[i], edges[i+1]] of W_u (+inf where the cell holds no feasible split)."""
    w0 = float(prob.total_bandwidth_hz[0])
    a, b = edges[:-1], edges[1:]
    mu_u_hi, c_u_hi = _rates(prob, prob.uplink, b)
    mu_d_hi, _ = _rates(prob, prob.downlink, w0 - a)
    _, c_u_lo = _rates(prob, prob.uplink, a)
    lam = float(prob.lambda_u[0])
    if prob.variant == "printed":
        down = _printed_downlink_upper(prob, b, w0 - a)
    else:
        # a feasible split has C_u >= lambda_u, so max(C_u(a), lambda_u) bounds C_u below
        down = _downlink_limit_upper(prob, w0 - a, np.maximum(c_u_lo, lam))
    possible = (mu_u_hi > 0) & (mu_d_hi > 0) & (c_u_hi >= lam) & (down >= lam)
    d = float(prob.d_max_s[0])
    with np.errstate(invalid="ignore", over="ignore"):
        lb = _packet_loss_derived(np.where(possible, mu_u_hi, 1.0),
                                  np.where(possible, mu_d_hi, 1.0), d)
    return np.where(possible, lb * (1.0 - ROUNDING_MARGIN), np.inf)


def _verified_split(prob: P1Problem, w_u: float):
    """(eps, w_u, w_d) of the split (w_u, W_0 - w_u) if evaluate_designs finds it feasible
    (P1b, P1d, P1e, domain), else None."""
    w0 = float(prob.total_bandwidth_hz[0])
    w_d = w0 - w_u
    if w_u + w_d > w0:  # rounding: step W_d down to meet P1d exactly
        w_d = float(np.nextafter(w_d, 0.0))
    k = np.zeros((1, 1, prob.n_inputs, prob.n_states))
    ev = evaluate_designs(prob, k, np.array([[w_u]]), np.array([[w_d]]))
    res = ev.residuals
    ok = (res["arrival_limit"][0, 0] <= 0 and res["bandwidth_budget"][0, 0] <= 0
          and res["loss_range"][0, 0] <= 0 and res["link_domain"][0, 0] < 0)
    return (float(ev.packet_loss[0, 0]), float(w_u), float(w_d), ev) if ok else None


def _printed_defined(prob: P1Problem, ev) -> tuple[bool, str]:
    """Is the printed Theorem 2 form defined (finite, accurate) at the split of ``ev``?"""
    mu_u, mu_d = float(ev.mu_u[0, 0]), float(ev.mu_d[0, 0])
    d = float(prob.d_max_s[0])
    with np.errstate(invalid="ignore", divide="ignore"):
        pr = float(_packet_loss_printed(mu_u, mu_d, d))
    st = float(_packet_loss_derived(mu_u, mu_d, d))
    h = d * abs(mu_u - mu_d)  # the printed form divides by this: rounding ~ 1e-16 / h
    if np.isfinite(pr) and abs(pr - st) <= PRINTED_AGREEMENT * st and h >= PRINTED_MIN_SEPARATION:
        return True, ""
    return False, (f"the printed Theorem 2 form (epsilon_cResult) is 0/0 at mu_u = mu_d and "
                   f"loses its accuracy near it (relative rounding ~1e-16 / (D |mu_u - mu_d|)); "
                   f"the least-loss split has mu_u = {mu_u:.12g}, mu_d = {mu_d:.12g} 1/s, "
                   f"D |mu_u - mu_d| = {h:.3g} < {PRINTED_MIN_SEPARATION:g} or a printed value "
                   f"{pr!r} off the stable {st!r}")


MAX_REFINED_CELLS = 4096  # at most this many cells are refined per round (memory bound)


def reachable_loss(problem: P1Problem, *, instance: int = 0, cells: int = 4096,
                   refine: int = 64, rounds: int = 3, split=None,
                   deadline: float | None = None) -> ReachableLoss:
    """The least loss P1's bandwidth constraints allow, bracketed (module docstring).

    Parameters
    ----------
    problem : a :class:`~csc_analysis.model.design.P1Problem` (any variant).
    instance : which instance of a batched problem.
    cells : cells of the first budget-line grid.
    refine : sub-cells per cell in each refinement round (only cells whose bound lies
        below the verified loss are refined).
    rounds : refinement rounds.
    split : a precomputed :class:`~csc_analysis.bounds.bandwidth.SplitResult` for the
        instance (e.g. the solver-free :func:`~csc_analysis.bounds.bandwidth.least_loss_split`)
        used instead of :func:`~csc_analysis.bounds.bandwidth.optimal_split`; its split is
        re-verified like any other candidate; ``eps_lower`` stays a valid lower end
        whatever split is given (the split only decides which cells are refined).
    deadline : a ``time.perf_counter()`` value after which no further refinement round
        starts (``eps_lower`` stays valid, only wider). Each round refines at most
        :data:`MAX_REFINED_CELLS` cells (those of lowest bound), so time and memory stay
        bounded where the loss is flat along the budget line (tiny D_c,max: eps ~ 1
        everywhere, every cell below the verified loss by rounding).

    Raises
    ------
    InvalidArgumentError
        For the printed variant where its Theorem 2 form is undefined at the least-loss
        split (0/0 at mu_u = mu_d, or off the stable form by more than 1e-9 relative).
    """
    from ..errors import InvalidArgumentError

    cells = check_positive_int("cells", cells)
    refine = check_positive_int("refine", refine)
    prob = problem.instance(instance) if problem.n_instances > 1 else problem
    w0 = float(prob.total_bandwidth_hz[0])
    nan = float("nan")
    edges = np.linspace(0.0, w0, cells + 1)
    lb = _cell_bounds(prob, edges)
    candidates = []
    given = split is not None
    split = split if given else optimal_split(prob, confirm=False, chernoff_points=0)
    if split.status == "optimal" and np.isfinite(split.w_u):
        got = _verified_split(prob, split.w_u)
        if got is not None:
            candidates.append((*got, "the given split" if given
                               else "bounds.bandwidth.optimal_split"))
    finite = np.isfinite(lb)
    if finite.any():  # the best grid node next to the best cell, as a second candidate
        i = int(np.argmin(lb))
        for w in (edges[i], edges[i + 1], 0.5 * (edges[i] + edges[i + 1])):
            if 0 < w < w0:
                got = _verified_split(prob, float(w))
                if got is not None:
                    candidates.append((*got, "budget-line grid"))
    if not candidates:
        why = ("no cell of the budget line can hold a split meeting P1b and Theorem 1's "
               "domain" if not finite.any() else
               f"no verified split found (bandwidth subproblem: {split.status}: "
               f"{split.reason})")
        status = UNREACHABLE if not finite.any() else "unknown"
        return ReachableLoss(status, float(np.min(lb)) if finite.any() else np.inf, nan, nan,
                             nan, nan, cells, "", why)
    eps_min, w_u, w_d, ev, source = min(candidates, key=lambda c: c[0])
    if prob.variant == "printed":
        ok, why = _printed_defined(prob, ev)
        if not ok:
            raise InvalidArgumentError(f"variant='printed' is undefined for this instance: "
                                       f"{why}; use variant='derived'")
    n_cells = cells
    for _ in range(rounds):  # refine the cells that could still hold a lower loss
        low = np.flatnonzero(lb < eps_min)
        if low.size == 0 or (deadline is not None and time.perf_counter() > deadline):
            break
        if low.size > MAX_REFINED_CELLS:  # the lowest bounds first; the rest keep theirs
            low = low[np.argsort(lb[low], kind="stable")[:MAX_REFINED_CELLS]]
        sub = [np.linspace(edges[i], edges[i + 1], refine + 1) for i in low]
        edges = np.unique(np.concatenate([edges, *sub]))
        lb = _cell_bounds(prob, edges)
        n_cells += low.size * refine
    eps_lower = float(min(np.min(lb), eps_min))
    eps_max = nan
    if prob.variant != "printed":
        lam = float(prob.lambda_u[0])
        eps_max = float(_packet_loss_derived(float(prob.uplink.theta[0]) * lam,
                                             float(prob.downlink.theta[0])
                                             * float(prob.c_d[0]) * lam,
                                             float(prob.d_max_s[0])))
    return ReachableLoss(REACHABLE, eps_lower, eps_min, w_u, w_d, eps_max, n_cells, source)
