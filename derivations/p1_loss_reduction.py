r"""P1 (``P1``) reduced to the gain at the least loss: the bandwidth part, exactly.

Claim (used by :mod:`csc_analysis.bounds.global_opt`): with ``E`` the set of losses
eps_c(W_u, W_d) over the splits that meet ``P1b``, ``P1d`` and Theorem 1's domain, and
``V(eps) = min_K {J(K, eps) : P1c(K, eps), K in the box}``,

.. math:: \min \mathrm{P1} = V(\min E),\qquad V \text{ nondecreasing},

and ``E = [eps_min, eps_max]`` with ``eps_max = eps_c(theta_u lambda_u, theta_d c_d lambda_u)``
for the derived Theorem 3.

Derivation:

1. (sympy, generic A~, B~, Q, R, P_f, n = 2, m = 1, N = 2) With ``K = L / k`` (k = 1 - eps)
   the predicted states of ``P1f`` do not depend on k, and ``J = J_x(L) + J_u(L) / k^2``
   with ``J_u = sum (L x_t)'R(L x_t) >= 0``: dJ/dk = -2 J_u / k^3 <= 0.
2. (sympy) Theorem 4 (``rhoTheorem``) with ``F_e = alpha + S eps(1-eps) Tr(K'B~'B~K) X_M'X_M``
   (``Longeq_1``, every branch is alpha + S c with S >= 0) becomes
   ``va + 2 g'(LX) + [G (LX)^2 + alpha T_M] / k + S X_M'X_M |B~L|^2 T_M (1-k)/k^2`` with
   ``T_M = Tr(L'M'PML) >= 0``; its k-derivative is minus a sum of non-negative terms. So a
   design (K, eps) maps to (K (1-eps)/(1-eps'), eps') for eps' <= eps, no dearer, still
   feasible, |entries| no larger: V is nondecreasing.
3. (numerics against the full model, :func:`evaluate_designs`) random feasible designs at
   random splits, so mapped to the least-loss split, are feasible and no dearer; the cell
   lower bound of :func:`~csc_analysis.bounds.loss_reduction.reachable_loss` lies below the
   loss computed at 50 digits (mpmath, Theorems 1-2) at every one of 400 budget-line points;
   the closed-form ``eps_max`` equals the full model's loss at the corner
   C_u = lambda_u, C_d = c_d lambda_u.

The printed variant: steps 1-2 hold for its forms too (halved terminal weight, M = B, the
printed Longeq_1 branches are alpha + S c); the least loss is then taken where the printed
Theorem 2 form is defined (it is 0/0 at mu_u = mu_d, see ``epsilon_cResult``).
"""

from __future__ import annotations

import mpmath
import numpy as np
import sympy as sp

from derivations.framework import Check, Erratum
from derivations.theorem1_effective_capacity import mp_capacity_closed
from derivations.theorem2_tandem_queue import mp_packet_loss

SEED = 20241217
MP_DPS = 50


def _sym_states():
    k = sp.Symbol("k", positive=True)
    a = sp.Matrix(2, 2, sp.symbols("a11 a12 a21 a22"))
    b = sp.Matrix(2, 1, sp.symbols("b1 b2"))
    lv = sp.Matrix(1, 2, sp.symbols("l1 l2"))
    x0 = sp.Matrix(2, 1, sp.symbols("x1 x2"))
    gain = lv / k
    xs = [x0]
    for _ in range(2):  # N = 2
        xs.append((a + k * b * gain) * xs[-1])
    return k, a, b, lv, x0, gain, xs


def _check_cost() -> list[Check]:
    k, _, _, lv, _, gain, xs = _sym_states()
    indep = all(sp.simplify(sp.diff(x, k)) == sp.zeros(2, 1) for x in xs)
    q = sp.Matrix(2, 2, sp.symbols("q11 q12 q12 q22"))
    pf = sp.Matrix(2, 2, sp.symbols("p11 p12 p12 p22"))
    r = sp.Symbol("r", positive=True)
    j = sum(((x.T * q * x)[0] + r * ((gain * x)[0]) ** 2) for x in xs[:2]) + (
        xs[2].T * pf * xs[2])[0]
    j_u = sum(r * ((lv * x)[0]) ** 2 for x in xs[:2])
    deriv = sp.simplify(sp.diff(j, k) + 2 * j_u / k**3)
    return [Check("P1", "sympy: with K = L/k the predicted states of P1f do not depend on "
                  "k = 1 - eps (n = 2, m = 1, N = 2, generic matrices)", indep, ""),
            Check("P1", "sympy: dJ/dk = -2 J_u(L)/k^3 <= 0 at fixed L (cost nonincreasing "
                  "in 1 - eps)", deriv == 0, f"residual {deriv}")]


def _check_theorem4() -> list[Check]:
    k = sp.Symbol("k", positive=True)
    va, g, gg, alpha, s, xm2, tb, tm, lx = sp.symbols("v_a g G alpha S X_M2 T_B T_M u",
                                                      real=True)
    # u0 = K X = (L X)/k; Tr(K'B'BK) = T_B/k^2; Tr(K'M'PMK) = T_M/k^2 (T_B, T_M of L)
    eps = 1 - k
    f_e = alpha + s * eps * (1 - eps) * (tb / k**2) * xm2
    f_rho = va + k * (2 * g * lx / k + gg * (lx / k) ** 2 + f_e * tm / k**2)
    target = va + 2 * g * lx + (gg * lx**2 + alpha * tm) / k + s * xm2 * tb * tm * (1 - k) / k**2
    same = sp.simplify(f_rho - target) == 0
    d = sp.diff(target, k)
    claimed = -(gg * lx**2 + alpha * tm) / k**2 - s * xm2 * tb * tm * (2 - k) / k**3
    deriv_ok = sp.simplify(d - claimed) == 0
    return [Check("P1", "sympy: Theorem 4 in (L, k) is va + 2g'LX + [G(LX)^2 + alpha T_M]/k "
                  "+ S X_M'X_M T_B T_M (1-k)/k^2", same, ""),
            Check("P1", "sympy: its k-derivative is -[G(LX)^2 + alpha T_M]/k^2 - S X_M'X_M "
                  "T_B T_M (2-k)/k^3 <= 0 for k in (0, 1] (all factors >= 0)", deriv_ok, "")]


def _check_full_model() -> list[Check]:
    from csc_analysis.bounds.loss_reduction import reachable_loss, transfer_gain
    from csc_analysis.model.design import P1Problem, evaluate_designs
    from csc_analysis.scenario import table2

    sc = table2()
    prob = P1Problem.from_scenario(sc)
    loss = reachable_loss(prob)
    rng = np.random.default_rng(SEED)
    w0 = float(prob.total_bandwidth_hz[0])
    n = 3000
    wu = rng.uniform(2e5, 1.3e6, n)
    wd = (w0 - wu) * rng.uniform(0.3, 1.0, n)
    kk = rng.normal(0, 1, (n, 1, 3)) * np.array([0.3, 0.1, 0.1])
    ev = evaluate_designs(prob, kk[None], wu[None], wd[None])
    f = ev.feasible[0]
    moved = transfer_gain(kk[f], ev.packet_loss[0][f][:, None, None], loss.eps_min)
    ev2 = evaluate_designs(prob, moved[None], np.full((1, f.sum()), loss.w_u),
                           np.full((1, f.sum()), loss.w_d))
    ok_map = bool(f.sum() > 20 and ev2.feasible.all()
                  and np.all(ev2.cost[0] <= ev.cost[0][f] * (1 + 1e-12)))
    out = [Check("P1", "full model: feasible designs at random splits, moved to the "
                 "least-loss split by K(1-eps)/(1-eps_min), stay feasible and no dearer",
                 ok_map, f"{int(f.sum())} feasible designs of {n}")]
    # mpmath losses on the budget line never fall below the certified eps_lower
    up, dn, d = sc.uplink, sc.downlink, sc.network.d_max_s
    worst = mpmath.inf
    with mpmath.workdps(MP_DPS):
        for w in rng.uniform(0.3 * w0, 0.7 * w0, 400):
            mu_u = mpmath.mpf(up.theta) * mp_capacity_closed(w, up.theta, up.snr_linear,
                                                             up.beta, "derived")
            mu_d = mpmath.mpf(dn.theta) * mp_capacity_closed(w0 - w, dn.theta, dn.snr_linear,
                                                             dn.beta, "derived")
            worst = min(worst, mp_packet_loss(mu_u, mu_d, d))
    out.append(Check("P1", "mpmath (50 digits): the loss at 400 budget-line splits is >= the "
                     "certified eps_lower, and the best of them is within 1e-6 of eps_min",
                     bool(worst >= loss.eps_lower and worst - loss.eps_min < 1e-6),
                     f"min mpmath loss {mpmath.nstr(worst, 15)}, eps_lower {loss.eps_lower!r}"))
    lam, cd = float(prob.lambda_u[0]), float(prob.c_d[0])
    with mpmath.workdps(MP_DPS):
        corner = mp_packet_loss(mpmath.mpf(up.theta) * lam, mpmath.mpf(dn.theta) * cd * lam, d)
    out.append(Check("P1", "eps_max = eps_c(theta_u lambda_u, theta_d c_d lambda_u) (the corner "
                     "C_u = lambda_u, C_d = c_d lambda_u), against mpmath",
                     abs(float(corner) - loss.eps_max) < 1e-14 * float(corner),
                     f"{loss.eps_max!r} vs {mpmath.nstr(corner, 17)}"))
    return out


def checks() -> list[Check]:
    return [*_check_cost(), *_check_theorem4(), *_check_full_model()]


ERRATA = [
    Erratum(
        label="P1",
        printed=r"\min_{\mathbf{K},W_u,W_d} J(\mathbf{K},W_u,W_d)\ \text{s.t. P1b--P1f}",
        derived=r"\min \mathrm{P1}=\min_{\mathbf{K}}\{J(\mathbf{K},\epsilon_{\min}):\ "
                r"\text{P1c at }\epsilon_{\min}\},\ \epsilon_{\min}=\min E,\ "
                r"E=[\epsilon_{\min},\epsilon_c(\theta_u\lambda_u,\theta_dc_d\lambda_u)]",
        verdict="correct",
        note=("P1 as stated is right; what the derivation adds is its structure: (W_u, W_d) enter "
              "only through eps_c and P1b, and with L = (1-eps)K every eps-dependent term of J "
              "and of Theorem 4 grows with eps, so the optimum sits at the least reachable loss "
              "(the bandwidth subproblem's) and P1 is a problem in K alone. "
              "bounds.global_opt certifies it with SCIP on that reduced problem."),
        function="csc_analysis.bounds.loss_reduction.reachable_loss",
        test="tests/test_bounds_global_opt.py::test_transfer_gain_maps_full_model_designs_to_"
             "cheaper_feasible_ones",
        effect=lambda: 0.0,
        effect_note="no numerical change (a reformulation of P1, exact)",
    ),
]
