"""Algorithm 1 (``Algorithm of DE``) for P1: as printed, improved, and the scipy baseline.

- :mod:`.de` -- the generic batched DE core :func:`de_minimize` and the options
  :class:`DEOptions` that spell out each reading of the printed algorithm.
- :mod:`.compiled` -- the compiled engine (the default): a Numba scorer of P1 and the same
  generations as :mod:`.de` in one compiled loop per instance.
- :mod:`.p1` -- :func:`solve_p1`, :func:`solve_p1_batch`, the result :class:`DEResult` and the
  engines (:data:`ENGINES`).
- :mod:`.polish` -- the SLSQP polish of the improved variant.
- :mod:`.baseline` -- :func:`scipy.optimize.differential_evolution` at the same settings.
"""

from .de import IMPROVED, PAPER, CoreResult, DEOptions, de_minimize
from .p1 import ENGINES, OPTIMIZERS, PRESETS, DEResult, solve_p1, solve_p1_batch

__all__ = ["ENGINES", "IMPROVED", "OPTIMIZERS", "PAPER", "PRESETS", "CoreResult", "DEOptions",
           "DEResult", "de_minimize", "solve_p1", "solve_p1_batch"]
