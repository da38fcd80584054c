r"""The design problem with the exact mean-square condition: the least loss stays optimal.

The certificate of :mod:`csc_analysis.bounds.global_opt` rests on ``min P1 = V(eps_min)``
with V nondecreasing in the loss (``derivations/p1_loss_reduction.py``): a design (K, eps)
maps to ``(K (1-eps)/(1-eps'), eps')`` for every eps' <= eps, no dearer and still feasible.
With the exact condition ``r(T_K(eps)) <= rho`` (stability ``mean_square`` or ``both``,
:mod:`csc_analysis.model.stability`) in place of, or beside, ``P1c``, the same map keeps the
condition:

1. (sympy, generic A~ (2 x 2), B~ (2 x 1), L (1 x 2), S symmetric) with ``K = L / k``,
   ``k = 1 - eps``, the second-moment map is

   .. math:: T_K(S) = (\tilde A + \tilde B L) S (\tilde A + \tilde B L)'
             + \frac{1-k}{k}\, \tilde B L S L' \tilde B',

   the mean closed loop ``A~ + B~L`` (which ``P1f``'s predictions follow) plus a variance
   term; its k-derivative is ``-B~LSL'B~'/k^2``, negative semidefinite for ``S >= 0``.
2. So at fixed L, ``T_K(eps')(S) <= T_K(eps)(S)`` for every PSD S when eps' <= eps; for
   maps of the PSD cone into itself this order carries over to the spectral radius
   (Krein-Rutman monotonicity, e.g. Berman and Plemmons, "Nonnegative matrices in the
   mathematical sciences", 1994, ch. 1): ``r`` is nondecreasing in eps at fixed L, and the
   moved design meets ``r <= rho`` whenever the original does. With step 1 of
   ``p1_loss_reduction`` (J nonincreasing in k at fixed L) and its step 2 (P1c likewise),
   V is nondecreasing for every stability condition: the least loss is optimal and the
   certificate works at ``eps_min`` as for P1.
3. (numerics against the package) random gains and loss pairs: the exact rate of the moved
   gain never exceeds the original's; the rate on the symmetric matrices
   (:func:`~csc_analysis.model.stability.mean_square_rates`) equals the spectral radius of
   the full n^2 x n^2 operator (:func:`~csc_analysis.bounds.mean_square.mean_square_rate`).
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from derivations.framework import Check, Erratum

SEED = 20261218


def _check_operator() -> list[Check]:
    k = sp.Symbol("k", positive=True)
    a = sp.Matrix(2, 2, sp.symbols("a11 a12 a21 a22"))
    b = sp.Matrix(2, 1, sp.symbols("b1 b2"))
    lv = sp.Matrix(1, 2, sp.symbols("l1 l2"))
    s11, s12, s22 = sp.symbols("s11 s12 s22")
    s = sp.Matrix([[s11, s12], [s12, s22]])
    gain = lv / k
    eps = 1 - k
    a_c = a + b * gain
    t = eps * a * s * a.T + (1 - eps) * a_c * s * a_c.T
    mean = a + b * lv
    claimed = mean * s * mean.T + (1 - k) / k * (b * lv) * s * (b * lv).T
    same = sp.simplify(t - claimed) == sp.zeros(2, 2)
    deriv = sp.simplify(sp.diff(t, k) + (b * lv) * s * (b * lv).T / k**2)
    return [Check("P1", "sympy: with K = L/k, T_K(S) = (A~+B~L)S(A~+B~L)' + (1-k)/k "
                  "B~LSL'B~' (mean closed loop plus variance; n = 2, m = 1, generic)", same, ""),
            Check("P1", "sympy: dT_K(S)/dk = -B~LSL'B~'/k^2 <= 0 for S >= 0 (the second-moment "
                  "map shrinks as the loss falls at fixed L)", deriv == sp.zeros(2, 2), "")]


def _check_numerics() -> list[Check]:
    from csc_analysis.bounds.loss_reduction import transfer_gain
    from csc_analysis.bounds.mean_square import mean_square_rate
    from csc_analysis.model.stability import mean_square_rates
    from csc_analysis.scenario import table2

    pl = table2().plant
    a_t, b_t = pl.a_tilde, pl.b_tilde
    rng = np.random.default_rng(SEED)
    n = 400
    gains = rng.normal(0.0, 2.0, (n, 1, 3))
    e_hi = rng.uniform(0.05, 0.95, n)
    e_lo = e_hi * rng.uniform(0.0, 1.0, n)
    r_hi = mean_square_rates(a_t, b_t, gains, e_hi)
    moved = transfer_gain(gains, e_hi[:, None, None], e_lo[:, None, None])
    r_lo = mean_square_rates(a_t, b_t, moved, e_lo)
    mono = bool(np.all(r_lo <= r_hi * (1 + 1e-12) + 1e-15))
    full = mean_square_rate(a_t, b_t, gains, e_hi)
    worst = float(np.max(np.abs(full - r_hi) / np.maximum(full, 1e-300)))
    return [Check("P1", "full model: the exact rate of K(1-eps)/(1-eps') at eps' <= eps never "
                  "exceeds that of K at eps (400 random gains and loss pairs, Table II plant)",
                  mono, f"max ratio {float(np.max(r_lo / r_hi)):.6f}"),
            Check("P1", "the rate on the symmetric matrices (n(n+1)/2 square) equals the "
                  "spectral radius of the full n^2 x n^2 operator", worst < 1e-12,
                  f"max relative difference {worst:.2e}")]


def checks() -> list[Check]:
    return [*_check_operator(), *_check_numerics()]


def _effect() -> float:
    """(J_theorem4 - J_mean_square) / J_mean_square of the DE designs at Table II."""
    from csc_analysis.model.design import P1Problem
    from csc_analysis.optimize.p1 import solve_p1
    from csc_analysis.scenario import table2

    costs = {}
    for st in ("theorem4", "mean_square"):
        prob = P1Problem.from_scenario(table2().with_overrides({"control.stability": st}))
        costs[st] = solve_p1(prob, seed=0).cost
    return (costs["theorem4"] - costs["mean_square"]) / costs["mean_square"]


ERRATA = [
    Erratum(
        label="P1",
        printed=r"\text{P1c: } F_\rho(W_u,W_d,\mathbf{K},\hat X_t)\le\rho\|\hat X_t\|_P^2"
                r"\text{ (Theorem 4 at the estimate) as the convergence requirement}",
        derived=r"r\big(T_{\mathbf K}(\epsilon_c)\big)\le\rho,\ T_{\mathbf K}=\epsilon_c"
                r"\tilde A\otimes\tilde A+(1-\epsilon_c)(\tilde A+\tilde B\mathbf K)\otimes"
                r"(\tilde A+\tilde B\mathbf K)",
        verdict="ambiguous",
        note=("P1c stands for 'converges at rate rho', but evaluated once at the estimate it is "
              "a one-step decrease at one state: P1's optimum at Table II has exact mean-square "
              "rate 1.005 (it diverges). The exact condition on the second-moment operator "
              "says what the words mean; with it the least loss stays optimal (this module), "
              "and the design problem (control.stability = 'mean_square') is certified like "
              "P1. The effect is the cost P1c adds over the exact condition at Table II."),
        function="csc_analysis.model.stability.mean_square_rates",
        test="tests/test_stability.py::test_transfer_keeps_the_exact_rate_condition",
        effect=_effect,
        effect_note="relative change of the optimal cost J (DE designs, seed 0): P1c against "
                    "the exact mean-square condition",
    ),
]
