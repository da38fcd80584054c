"""Many loops, one band: certified allocation of W_0 across a fleet of closed loops.

* :mod:`.scenario` -- fleets (TOML load/save, validation, :func:`random_fleet`).
* :mod:`.costs` -- the loss-aware cost P*(eps) of a plant, bracketed on a loss grid.
* :mod:`.curves` -- V_i(W), the least cost over the split of a total W (certified), with
  Theorem 1's exact capacity by default (:mod:`.fastcap`: its kernel, compiled).
* :mod:`.allocate` -- dual decomposition with the certified bracket; the exact knapsack
  where convexity fails.
* :mod:`.solve` -- the pipeline; :mod:`.distributed` -- in-process or Dask.
* :mod:`.p1cost` -- the ``p1`` cost option (P1's J at DE designs).
* :mod:`.baselines`, :mod:`.figures`.

Sits beside :mod:`csc_analysis.sweep`: it uses model/, bounds/ and optimize/ (and the
sweep's Dask connection helper); report/ and cli/ use it.
"""

from .scenario import Fleet, PathLoss, load_fleet, random_fleet, save_fleet
from .solve import FleetResult, SolveOptions, solve_fleet

__all__ = ["Fleet", "FleetResult", "PathLoss", "SolveOptions", "load_fleet", "random_fleet",
           "save_fleet", "solve_fleet"]
