"""Algorithm 1 (``Algorithm of DE``) for P1: as printed, improved, and the scipy baseline.

- :mod:`.de` -- the generic batched DE core :func:`de_minimize` and the options
  :class:`DEOptions` that spell out each reading of the printed algorithm.
- :mod:`.de_compiled` -- the same generations for P1 in one Numba-compiled loop per instance
  around the compiled scorer :mod:`csc_analysis.model.p1_kernel` (the default engine).
- :mod:`.p1` -- :func:`solve_p1`, :func:`solve_p1_batch`, the result :class:`DEResult` and the
  engines (:data:`ENGINES`).
- :mod:`.polish` -- the SLSQP polish of the improved variant.
- :mod:`.baseline` -- :func:`scipy.optimize.differential_evolution` at the same settings.
"""

from .de import IMPROVED, PAPER, CoreResult, DEOptions, de_minimize
from .p1 import ENGINES, OPTIMIZERS, PRESETS, DEResult, solve_p1, solve_p1_batch

__all__ = ["ENGINES", "IMPROVED", "OPTIMIZERS", "PAPER", "PRESETS", "CoreResult", "DEOptions",
           "DEResult", "de_minimize", "solve_p1", "solve_p1_batch"]
