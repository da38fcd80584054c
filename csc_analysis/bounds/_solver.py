"""Solving cvxpy problems with Clarabel, retries, and an honest status.

Clarabel is a hard requirement of :mod:`csc_analysis.bounds`: importing this module fails
loudly when it is missing (a silently skipped solver is how a green CI hides a broken
bound). :func:`solve` tries the attempts of a :class:`SolverOptions` in order -- Clarabel
with its defaults, Clarabel with tightened settings, then SCS -- and returns a
:class:`SolveOutcome` whose ``status`` is ``"optimal"``, ``"infeasible"`` or ``"unknown"``.
Only the statuses ``OPTIMAL`` and ``INFEASIBLE`` count; ``optimal_inaccurate``,
``infeasible_inaccurate``, iteration limits and :class:`cvxpy.error.SolverError` move on to
the next attempt, and when every attempt fails the outcome is ``"unknown"`` with the reason
of each attempt. Never a silent pass.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

try:
    import clarabel  # noqa: F401
    import cvxpy as cp
except ImportError as exc:  # pragma: no cover - exercised only on a broken install
    raise ImportError("csc_analysis.bounds needs cvxpy and Clarabel: "
                      "pip install 'cvxpy>=1.5' 'clarabel>=0.7'") from exc

if cp.CLARABEL not in cp.installed_solvers():  # pragma: no cover
    raise ImportError("cvxpy does not see the Clarabel solver (cp.CLARABEL is not installed); "
                      "csc_analysis.bounds requires it: pip install 'clarabel>=0.7'")

Status = Literal["optimal", "infeasible", "unknown"]

#: Clarabel settings used on the second attempt (tighter tolerances, more iterations).
TIGHT_CLARABEL: dict[str, Any] = {"max_iter": 400, "tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10,
                                  "tol_feas": 1e-10, "tol_ktratio": 1e-8,
                                  "static_regularization_constant": 1e-9}
#: SCS settings of the last attempt.
TIGHT_SCS: dict[str, Any] = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 20_000}


@dataclass(frozen=True)
class SolverOptions:
    """The sequence of (solver, settings) attempts of :func:`solve`.

    The default: Clarabel as configured by cvxpy, Clarabel tightened, SCS tightened.
    Pass e.g. ``SolverOptions(attempts=(("CLARABEL", {"max_iter": 1}),))`` to see the
    ``unknown`` path.
    """

    attempts: tuple[tuple[str, dict[str, Any]], ...] = (
        (cp.CLARABEL, {}), (cp.CLARABEL, TIGHT_CLARABEL), (cp.SCS, TIGHT_SCS))


DEFAULT_SOLVER = SolverOptions()


@dataclass(frozen=True)
class SolveOutcome:
    """What one :func:`solve` call established.

    ``status``: ``optimal`` (a solver reported OPTIMAL), ``infeasible`` (a solver reported
    INFEASIBLE: this rests on the solver's infeasibility certificate) or ``unknown``.
    ``value`` is the optimal value (NaN unless optimal); ``log`` has one entry per attempt.
    """

    status: Status
    value: float
    solver: str
    log: tuple[str, ...] = field(default=())

    @property
    def reason(self) -> str:
        return "; ".join(self.log)


def solve(problem: cp.Problem, options: SolverOptions = DEFAULT_SOLVER,
          direct: Callable[[str, dict[str, Any]], bool] | None = None) -> SolveOutcome:
    """Solve ``problem`` trying each attempt of ``options`` until one gives a clean status.

    ``direct(solver, settings)``, when given, may run an attempt itself (returning True
    once it has left ``problem``'s status, value and variables set exactly as
    ``problem.solve`` would, raising :class:`cvxpy.error.SolverError` where it would);
    returning False runs ``problem.solve``. The statuses are judged the same either way.
    """
    log: list[str] = []
    for solver, settings in options.attempts:
        try:
            with warnings.catch_warnings():
                # cvxpy warns "Solution may be inaccurate"; the status below says so.
                warnings.simplefilter("ignore", UserWarning)
                warnings.simplefilter("ignore", RuntimeWarning)  # cvxpy evaluating log(<0)
                if direct is None or not direct(solver, settings):
                    problem.solve(solver=solver, **settings)
        except cp.error.SolverError as exc:
            log.append(f"{solver}{' (tight)' if settings else ''}: SolverError: "
                       f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}")
            continue
        except (ArithmeticError, ValueError) as exc:  # numerical failure inside a solver
            log.append(f"{solver}: {type(exc).__name__}: {exc}")
            continue
        st = problem.status
        log.append(f"{solver}{' (tight)' if settings else ''}: {st}")
        if st == cp.OPTIMAL:
            return SolveOutcome("optimal", float(problem.value), solver, tuple(log))
        if st == cp.INFEASIBLE:
            return SolveOutcome("infeasible", float("nan"), solver, tuple(log))
    return SolveOutcome("unknown", float("nan"), "", tuple(log))
