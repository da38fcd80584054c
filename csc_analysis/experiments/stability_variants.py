"""The three design problems at one point: certified, floored and simulated side by side.

For a scenario, :func:`certify_variants` solves each stability condition of
:mod:`csc_analysis.model.stability` (``theorem4`` = P1 as printed, ``mean_square``,
``both``) with Algorithm 1 (the warm start) and certifies it with
:func:`~csc_analysis.bounds.global_opt.certify_p1`; each verified design gets its exact
mean-square rate and its quantization floor
(:func:`~csc_analysis.simulate.floor.quantization_floor`). :func:`theorem4_cost` brackets
what Theorem 4 costs, ``J*(theorem4) / J*(mean_square) - 1``, from the two certified
brackets (both ends are certified:
``lower_t4 / upper_ms - 1 <= J*_t4 / J*_ms - 1 <= upper_t4 / lower_ms - 1``).
:func:`simulate_variants` runs the verified designs side by side
(:func:`~.side_by_side.simulate_side_by_side`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..model.stability import STABILITY_CONDITIONS, check_stability
from ..scenario import Scenario
from ..simulate.closed_loop import SimulationOptions
from .side_by_side import DesignSpec, SideBySide, default_options, simulate_side_by_side

#: the names the designs carry in tables and figures
LABELS = {"theorem4": "P1 (Theorem 4)", "mean_square": "mean square", "both": "both"}


@dataclass(frozen=True, eq=False)
class VariantResult:
    """One design problem at one point (``kind = "bound"``: ``lower <= J* <= upper``).

    ``status``, ``lower``, ``upper``, ``gap``: the certificate's; ``gain`` (m, n),
    ``w_u``, ``w_d`` [Hz], ``packet_loss``: its verified design (None without one);
    ``de_cost``: the DE design's J (None if DE found none); ``mean_square_rate``: the
    verified design's exact rate; ``floor``: its E[X'QX] at the quantization floor of the
    loop it runs (:func:`~csc_analysis.simulate.floor.floor_of_loop`; inf where it does not
    converge); ``seconds``: DE and certificate.
    """

    stability: str
    status: str
    lower: float
    upper: float
    gap: float
    gain: np.ndarray | None
    w_u: float | None
    w_d: float | None
    packet_loss: float | None
    de_cost: float | None
    mean_square_rate: float | None
    floor: float
    reason: str
    seconds: float
    kind: str = "bound"

    @property
    def converges(self) -> bool:
        """The verified design is mean-square stable."""
        return self.mean_square_rate is not None and self.mean_square_rate < 1.0

    def to_dict(self) -> dict:
        return {"stability": self.stability, "status": self.status, "lower": self.lower,
                "upper": self.upper, "gap": self.gap,
                "gain": None if self.gain is None else self.gain.tolist(), "w_u": self.w_u,
                "w_d": self.w_d, "packet_loss": self.packet_loss, "de_cost": self.de_cost,
                "mean_square_rate": self.mean_square_rate, "floor": self.floor,
                "reason": self.reason, "seconds": self.seconds, "kind": self.kind}

    @classmethod
    def from_dict(cls, d: dict) -> VariantResult:
        d = dict(d)
        d["gain"] = None if d.get("gain") is None else np.asarray(d["gain"], float)
        nan = float("nan")
        for key in ("lower", "upper", "gap", "floor"):
            d[key] = nan if d.get(key) is None else float(d[key])
        return cls(**d)


def certify_variant(scenario: Scenario, stability: str, *, gap: float = 1e-4,
                    time_limit_s: float = 30.0, seed: int = 0) -> VariantResult:
    """DE, then the certificate, then the floor, for one stability condition."""
    from ..bounds.global_opt import certify_p1
    from ..model.design import P1Problem
    from ..optimize import solve_p1
    from ..simulate.closed_loop import LoopDesign
    from ..simulate.floor import floor_of_loop

    check_stability(stability)
    t0 = time.perf_counter()
    sc = scenario.with_overrides({"control.stability": stability})
    prob = P1Problem.from_scenario(sc)
    de = solve_p1(prob, settings=sc.de, seed=seed)
    res = certify_p1(prob, gap=gap, time_limit_s=time_limit_s,
                     warm_start=de if de.feasible else None, cross_check=False)
    floor = np.inf
    if res.gain is not None:
        loop = LoopDesign.from_bandwidth(sc, res.gain, res.w_u, res.w_d)
        floor = float(floor_of_loop(sc, loop).state_distance)
    return VariantResult(stability, res.status, res.lower, res.upper, res.gap, res.gain,
                         res.w_u, res.w_d, res.packet_loss,
                         float(de.cost) if de.feasible else None, res.mean_square_rate,
                         floor, res.reason, time.perf_counter() - t0)


def certify_variants(scenario: Scenario, *, gap: float = 1e-4, time_limit_s: float = 30.0,
                     seed: int = 0) -> dict[str, VariantResult]:
    """:func:`certify_variant` for every condition of :data:`STABILITY_CONDITIONS`."""
    return {st: certify_variant(scenario, st, gap=gap, time_limit_s=time_limit_s, seed=seed)
            for st in STABILITY_CONDITIONS}


def theorem4_cost(variants: dict[str, VariantResult]) -> tuple[float, float]:
    """The certified bracket of ``J*(theorem4) / J*(mean_square) - 1`` (module docstring);
    (nan, nan) where either problem has no finite bracket (e.g. infeasible)."""
    t4, ms = variants["theorem4"], variants["mean_square"]
    vals = (t4.lower, t4.upper, ms.lower, ms.upper)
    if not all(np.isfinite(v) and v > 0 for v in vals):
        return float("nan"), float("nan")
    return t4.lower / ms.upper - 1.0, t4.upper / ms.lower - 1.0


def simulate_variants(scenario: Scenario, variants: dict[str, VariantResult],
                      options: SimulationOptions | None = None) -> SideBySide:
    """The verified designs (those that have one) simulated side by side."""
    specs = [DesignSpec(LABELS[st], v.gain, v.w_u, v.w_d, float(np.clip(v.packet_loss, 0, 1)))
             for st, v in variants.items() if v.gain is not None]
    return simulate_side_by_side(scenario, specs, options or default_options())
