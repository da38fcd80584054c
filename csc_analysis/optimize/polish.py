"""Local polish of DE points for P1: SLSQP on the constrained problem, checked afterwards.

The improved variant of Algorithm 1 ends with a local, gradient-based refinement of each
instance's best feasible point: :func:`scipy.optimize.minimize` (SLSQP) on the decision
vector scaled to the unit box, the cost divided by its starting value, and every P1 residual
as an inequality (each divided by a natural scale, for conditioning only, and asked to hold
with a margin of 1e-9 because SLSQP meets constraints only to about 1e-10). Gradients are
forward differences: the D + 1 points of one step are evaluated in one call of
:func:`~csc_analysis.model.design.evaluate_decisions`. The polished point replaces the DE
point only if the model itself (not SLSQP) says it is feasible and cheaper.

Batches: SLSQP has no batch interface, so each instance's SLSQP runs in a worker thread whose
evaluations are collected by a broker and scored together, one array call per round for all
instances being polished. Each instance's iterates depend only on its own evaluations, so a
batch gives the same points as one-at-a-time polishing. (SLSQP is re-entrant from scipy
1.16; with an older scipy the instances are polished one after another.)
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
from scipy.optimize import minimize

from ..model.design import P1Problem, evaluate_decisions
from . import compiled
from .compiled import KernelData

_STEP = 1e-7    # forward-difference step in the unit box
_MARGIN = 1e-9  # SLSQP meets constraints only to ~1e-10: aim this far inside
_WORKERS = 64   # polishing threads in a batch


def _scipy_version() -> tuple[int, int]:
    import scipy

    major, minor = scipy.__version__.split(".")[:2]
    return int(major), int("".join(ch for ch in minor if ch.isdigit()) or 0)


# SLSQP keeps its state per call (a state dict and buffer) from scipy 1.16, where it was
# ported to C; the older Fortran code kept it in SAVE variables, so threads would share it
_THREAD_SAFE = _scipy_version() >= (1, 16)

# request(points (k, D)) -> (cost (k,), residuals (k, C), violation (k,))
Request = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def _scales(problem: P1Problem, i: int = 0) -> np.ndarray:
    """Residual scales (conditioning only): lambda_u, rho, W_0, 1, 1 (and rho for the
    mean-square rate), in the order of ``problem.constraints``."""
    s = {"arrival_limit": problem.lambda_u[i], "convergence": problem.rho[i],
         "bandwidth_budget": problem.total_bandwidth_hz[i], "loss_range": 1.0,
         "link_domain": 1.0, "mean_square": problem.rho[i]}
    return np.array([s[c] for c in problem.constraints], dtype=float)


def _unpack(ev, rows=slice(None)):
    res = np.stack([ev.residuals[c][rows] for c in ev.residuals], axis=-1)
    return ev.cost[rows], res, ev.violation[rows]


def _slsqp(request: Request, lo, hi, scales, z0, max_iter: int) -> tuple[np.ndarray, int]:
    """SLSQP from ``z0`` using ``request`` for every evaluation; (point, evaluations)."""
    span = hi - lo
    d = z0.size
    c0 = float(request(z0[None])[0][0])
    count = [1]
    if not np.isfinite(c0) or c0 == 0:
        return z0, 1
    cache: dict[bytes, tuple] = {}

    def block(y):
        key = y.tobytes()
        if key in cache:
            return cache[key]
        pts = np.vstack([y, y + _STEP * np.eye(d)])          # (D+1, D)
        cost, res, _ = request(lo + np.clip(pts, 0.0, 1.0 + _STEP) * span)
        count[0] += d + 1
        f = cost / abs(c0)
        g = np.nan_to_num(-res / scales, nan=-1e6, posinf=1e6, neginf=-1e6)
        out = (float(f[0]), (f[1:] - f[0]) / _STEP, g[0] - _MARGIN, ((g[1:] - g[0]) / _STEP).T)
        if len(cache) > 64:
            cache.clear()
        cache[key] = out
        return out

    y0 = np.clip((z0 - lo) / span, 0.0, 1.0)
    res = minimize(lambda y: block(y)[0], y0, jac=lambda y: block(y)[1], method="SLSQP",
                   bounds=[(0.0, 1.0)] * d,
                   constraints=[{"type": "ineq", "fun": lambda y: block(y)[2],
                                 "jac": lambda y: block(y)[3]}],
                   options={"maxiter": max_iter, "ftol": 1e-10})
    z1 = lo + np.clip(res.x, 0.0, 1.0) * span
    cost, _, viol = request(np.stack([z0, z1]))
    count[0] += 2
    better = viol[1] <= 0 and (cost[1] < cost[0] or viol[0] > 0)
    return (z1 if better else z0), count[0]


def compiled_request(data: KernelData, i: int = 0) -> Request:
    """A :data:`Request` for instance ``i`` through the compiled scorer
    (:mod:`.compiled`)."""
    args = compiled.instance_args(data, i)
    stability = {v: k for k, v in compiled.STABILITY_CODES.items()}[data.stability]
    cols = compiled.residual_columns(stability)

    def request(pts):
        pts = np.ascontiguousarray(pts, dtype=float)
        out = np.empty((pts.shape[0], compiled.N_OUT))
        compiled.score_instance(pts, args, out)
        return (out[:, compiled.COST], out[:, cols],
                out[:, compiled.VIOLATION])

    return request


def polish_point(problem: P1Problem, z0: np.ndarray, max_iter: int = 50,
                 data: KernelData | None = None) -> tuple[np.ndarray, int]:
    """Refine a feasible decision vector ``z0`` (D,) of the single-instance ``problem``.

    ``data``: the problem packed for the compiled scorer (:func:`compiled.pack`); without
    it every evaluation goes through :func:`evaluate_decisions`.

    Returns
    -------
    (z, evaluations) : the refined point (``z0`` itself when SLSQP does not find a feasible
        point that is strictly cheaper by the model's own evaluation) and the number of
        points evaluated.
    """
    lo, hi = (b[0] for b in problem.decision_bounds())

    def request(pts):
        return _unpack(evaluate_decisions(problem, pts[None]), 0)

    if data is not None:
        request = compiled_request(data)
    return _slsqp(request, lo, hi, _scales(problem), np.asarray(z0, float), max_iter)


class _Broker:
    """Collects the evaluation requests of the worker threads and scores them together.

    Only the serving thread waits on the condition; each worker waits on its own event, so a
    round wakes each thread once.
    """

    def __init__(self, problem: P1Problem, n_workers: int):
        self.problem = problem
        self.cond = threading.Condition()
        self.pending: dict[int, tuple[int, np.ndarray]] = {}
        self.results: dict[int, tuple] = {}
        self.ready = [threading.Event() for _ in range(n_workers)]
        self.live = set(range(n_workers))
        self.failed: BaseException | None = None

    def request(self, worker: int, instance: int, pts: np.ndarray):
        with self.cond:
            self.pending[worker] = (instance, pts)
            self.cond.notify()
        self.ready[worker].wait()
        self.ready[worker].clear()
        if self.failed is not None:
            raise RuntimeError("polish broker failed") from self.failed
        return self.results.pop(worker)

    def leave(self, worker: int) -> None:
        with self.cond:
            self.live.discard(worker)
            self.cond.notify()

    def serve(self) -> None:
        try:
            self._serve()
        except BaseException as exc:
            self.failed = exc
            for e in self.ready:
                e.set()
            raise

    def _serve(self) -> None:
        while True:
            with self.cond:
                self.cond.wait_for(lambda: len(self.pending) == len(self.live))
                if not self.live:
                    return
                batch = sorted(self.pending.items())
                self.pending.clear()
            inst = np.array([i for _, (i, _) in batch])
            k = max(p.shape[0] for _, (_, p) in batch)
            z = np.stack([np.vstack([p, np.repeat(p[-1:], k - p.shape[0], axis=0)])
                          for _, (_, p) in batch])
            ev = evaluate_decisions(self.problem.take(inst), z)
            parts = _unpack(ev)
            for j, (w, (_, p)) in enumerate(batch):
                self.results[w] = tuple(a[j, :p.shape[0]] for a in parts)
                self.ready[w].set()


def polish_batch(problem: P1Problem, z: np.ndarray, which, max_iter: int = 50,
                 data: KernelData | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Polish the points ``z[i]`` (I, D) for the instances ``which``; returns the new points
    and the evaluations spent per instance.

    With ``data`` (the compiled scorer, a few microseconds per call) the instances are
    polished one after another; without it, by worker threads whose NumPy evaluations a
    broker gathers into one array call per round."""
    z = np.array(z, dtype=float)
    evals = np.zeros(problem.n_instances, dtype=np.int64)
    todo = [int(i) for i in which]
    if not todo:
        return z, evals
    lo_all, hi_all = problem.decision_bounds()
    if data is not None:
        for i in todo:
            z[i], evals[i] = _slsqp(compiled_request(data, i), lo_all[i], hi_all[i],
                                    _scales(problem, i), z[i], max_iter)
        return z, evals
    if len(todo) == 1 or problem.n_instances == 1 or not _THREAD_SAFE:
        for i in todo:
            sub = problem if problem.n_instances == 1 else problem.take([i])
            z[i], evals[i] = polish_point(sub, z[i], max_iter)
        return z, evals
    n_workers = min(_WORKERS, len(todo))
    broker = _Broker(problem, n_workers)
    queue = list(reversed(todo))
    lock = threading.Lock()
    errors: list[BaseException] = []

    def work(w: int) -> None:
        try:
            while True:
                with lock:
                    if not queue or errors:
                        return
                    i = queue.pop()
                req = lambda pts, i=i: broker.request(w, i, pts)  # noqa: E731
                z[i], evals[i] = _slsqp(req, lo_all[i], hi_all[i], _scales(problem, i), z[i],
                                        max_iter)
        except BaseException as exc:  # re-raised in the calling thread
            errors.append(exc)
        finally:
            broker.leave(w)

    threads = [threading.Thread(target=work, args=(w,), daemon=True) for w in range(n_workers)]
    for t in threads:
        t.start()
    try:
        broker.serve()
    finally:
        for t in threads:
            t.join()
    if errors:
        raise errors[0]
    return z, evals
