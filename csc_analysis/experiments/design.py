"""The controllers a configuration is simulated with: the P1 design and the loss-aware baseline.

The P1 design is solved once, at the initial estimate (the quantized X_0; MODEL.md
section 3), by :func:`csc_analysis.optimize.solve_p1`. When DE finds no feasible point, P1
has no design; the loop is then run with the least-violating point DE returned, and the
result is flagged (``feasible = False`` and ``note``). (Theorem 4's gain-independent floor,
:func:`csc_analysis.model.convergence.gain_independent_rate_floor`, tells whether any gain
could have met P1c at X_0.)

The baseline is the optimal static gain under i.i.d. actuator loss at the same bandwidth split
(and hence the same loss) as the P1 design
(:func:`csc_analysis.bounds.loss_aware.loss_aware_gain`, modified Riccati equation of
Schenato et al. 2007), simulated under the same random draws (common random numbers).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..bounds.loss_aware import loss_aware_gain
from ..bounds.mean_square import mean_square_rate
from ..errors import NotStabilizableError
from ..model.convergence import gain_independent_rate_floor
from ..model.design import P1Problem, evaluate_design
from ..scenario import Scenario
from ..simulate.closed_loop import LoopDesign


@dataclass(frozen=True, eq=False)
class ControllerDesign:
    """One controller of a configuration (``kind``: ``bound`` for a feasible DE design -- its
    cost J is an upper bound on P1's optimum --, ``infeasible``, or ``baseline``).

    gain (m, n); w_u, w_d [Hz]; mu_u, mu_d [1/s]; packet_loss eps_c; cost J (``ControlCost``)
    at the initial estimate; rate_bound (Theorem 4 at the estimate); mean_square_rate (exact,
    of the loss-only loop with this gain and loss: < 1 is mean-square stable); rate_floor
    (Theorem 4's floor over all gains at the estimate).
    """

    name: str
    gain: np.ndarray
    w_u: float
    w_d: float
    mu_u: float
    mu_d: float
    packet_loss: float
    cost: float
    feasible: bool
    violated: str
    rate_bound: float
    mean_square_rate: float
    rate_floor: float
    note: str
    kind: str

    @property
    def loop_loss(self) -> float:
        """eps_c clipped to [0, 1] (the printed closed form can leave it near mu_u = mu_d):
        the loss of A_K in the simulated loop and of the exact loss-only moments."""
        return float(np.clip(self.packet_loss, 0.0, 1.0))

    def loop(self) -> LoopDesign:
        # the simulated loss itself comes from the delay draws
        return LoopDesign(gain=self.gain, mu_u=np.asarray(self.mu_u),
                          mu_d=np.asarray(self.mu_d), packet_loss=np.asarray(self.loop_loss),
                          w_u=self.w_u, w_d=self.w_d)

    def to_dict(self) -> dict:
        return {"name": self.name, "gain": self.gain.tolist(), "w_u": self.w_u,
                "w_d": self.w_d, "mu_u": self.mu_u, "mu_d": self.mu_d,
                "packet_loss": self.packet_loss, "cost": self.cost, "feasible": self.feasible,
                "violated": self.violated, "rate_bound": self.rate_bound,
                "mean_square_rate": self.mean_square_rate, "rate_floor": self.rate_floor,
                "note": self.note, "kind": self.kind}

    @classmethod
    def from_dict(cls, d: dict) -> ControllerDesign:
        d = dict(d)
        d["gain"] = np.asarray(d["gain"], dtype=float)
        return cls(**d)


def _evaluate(scenario: Scenario, problem: P1Problem, name: str, gain, w_u, w_d, note: str,
              kind: str) -> ControllerDesign:
    ev = evaluate_design(problem, gain, w_u, w_d)
    eps = float(ev.packet_loss[0, 0])  # the closed form, unclipped (reported as is)
    eps_loop = float(np.clip(eps, 0.0, 1.0))  # what the rate floor and moments can take
    pl = scenario.plant
    floor = float(gain_independent_rate_floor(problem.estimate[0], eps_loop, pl.a_tilde,
                                              pl.b_tilde, scenario.weights.p))
    feasible = bool(ev.feasible[0, 0])
    return ControllerDesign(
        name=name, gain=np.asarray(gain, float).reshape(pl.n_inputs, pl.n_states),
        w_u=float(w_u), w_d=float(w_d), mu_u=float(ev.mu_u[0, 0]), mu_d=float(ev.mu_d[0, 0]),
        packet_loss=eps, cost=float(ev.cost[0, 0]), feasible=feasible,
        violated=str(ev.binding()[0, 0]), rate_bound=float(ev.rate_bound[0, 0]),
        mean_square_rate=float(mean_square_rate(pl.a_tilde, pl.b_tilde, gain, eps_loop)),
        rate_floor=floor, note=note, kind=kind)


def p1_design(scenario: Scenario, *, optimizer: str = "improved", seed: int = 0,
              variant: str = "derived") -> ControllerDesign:
    """Solve P1 once at the initial estimate; flag and keep the least-violating point if
    nothing feasible is found."""
    from ..optimize import solve_p1

    problem = P1Problem.from_scenario(scenario, variant=variant)
    res = solve_p1(problem, optimizer=optimizer, settings=scenario.de, seed=seed)
    if res.feasible:
        note = f"P1 solved once at the initial estimate ({optimizer} DE, seed {seed})"
        kind = "bound"
    else:
        note = (f"no feasible design (DE, binding constraint {res.violated}): the loop runs "
                "the least-violating point found, flagged")
        kind = "infeasible"
    return _evaluate(scenario, problem, "P1 design", res.gain, res.w_u, res.w_d, note, kind)


def baseline_design(scenario: Scenario, reference: ControllerDesign,
                    variant: str = "derived") -> ControllerDesign | None:
    """The loss-aware LQ gain at the reference's bandwidth split (same loss eps_c).

    :func:`csc_analysis.bounds.loss_aware.loss_aware_gain` (modified Riccati equation,
    Schenato et al. 2007); None when it has no stabilising solution (eps_c at or above the
    plant's critical loss).
    """
    pl, w = scenario.plant, scenario.weights
    try:
        gain = loss_aware_gain(pl.a_tilde, pl.b_tilde, w.q, w.r, reference.loop_loss).gain
    except NotStabilizableError:
        return None
    note = ("optimal static gain under i.i.d. loss (modified Riccati) at the P1 design's "
            "bandwidth split (same loss), same random draws")
    problem = P1Problem.from_scenario(scenario, variant=variant)
    return _evaluate(scenario, problem, "loss-aware LQ", gain, reference.w_u, reference.w_d,
                     note, "baseline")
