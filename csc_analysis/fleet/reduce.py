"""Curves that stay where they were computed, and the price update as a reduction over them.

:class:`ChunkedCurves` holds one handle per chunk of loops: on Dask a future of the chunk's
:class:`~.curves.Curves` (kept on its worker), in-process the Curves themselves (the
trivial executor :data:`LOCAL`, or :class:`~.distributed.Executor` without a cluster). The
allocation (:mod:`.allocate`) only ever asks a chunk for

* a **partial sum** (:func:`chunk_dual`: ``sum_i min_k [lo_ik + lambda w_{i,k-1}]`` and the
  used bandwidth ``sum_i w_{i,k_i-1}`` over the chunk's loops; :func:`chunk_use`: the
  bandwidth of the best responses on the upper curve) -- the caller adds the partials of
  all chunks (the reduction), or
* a **per-loop vector** of length N (best responses, the dual segment, the need, the
  convexity check, a typical slope),

so a price iteration moves O(number of chunks) numbers, not the (N, G) curves.

**Exact partial sums (identical results whatever the chunking or the executor).** A chunk
returns its partial sum exactly: each value is ``m 2^e`` with an integer mantissa ``m``
(|m| < 2^53, :func:`numpy.frexp`); per exponent the mantissas are summed in int64 (split
into 26-bit halves, so no overflow below 2^36 loops) -- :func:`exact_partial`. The caller
adds the integers of all chunks (Python integers, exact) and rounds once
(:func:`exact_total`): the result is the correctly rounded sum of all N values, so it is
the same bit for bit for any chunking, in-process or on Dask. Non-finite values (+inf, nan)
are summed separately and dominate.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..errors import InvalidArgumentError
from .curves import Curves, convexity_report

_HALF = 26
_LOW = (1 << _HALF) - 1


def exact_partial(x) -> tuple:
    """The exact sum of ``x`` as ``(special, exponents, high, low)``: the finite values sum
    exactly to ``sum_j ((high_j << 26) + low_j) 2^{exponents_j}``; ``special`` is the
    (float) sum of the non-finite ones (0.0 if none)."""
    x = np.asarray(x, dtype=float).ravel()
    bad = ~np.isfinite(x)
    special = float(np.sum(x[bad])) if bad.any() else 0.0
    x = x[~bad & (x != 0.0)]
    if x.size == 0:
        return special, (), (), ()
    m, e = np.frexp(x)
    mi = (m * 2.0 ** 53).astype(np.int64)          # exact: |m| in [0.5, 1)
    e = e.astype(np.int64) - 53
    order = np.argsort(e, kind="stable")
    e, mi = e[order], mi[order]
    starts = np.flatnonzero(np.concatenate([[True], e[1:] != e[:-1]]))
    high = np.add.reduceat(mi >> _HALF, starts)
    low = np.add.reduceat(mi & _LOW, starts)
    return special, tuple(e[starts].tolist()), tuple(high.tolist()), tuple(low.tolist())


def exact_total(parts: list[tuple]) -> float:
    """The correctly rounded sum of the values behind the partials of :func:`exact_partial`
    (in any order: the result does not depend on it)."""
    special = 0.0
    for p in parts:
        special += p[0]
    if special != 0.0 or np.isnan(special):
        return float(special)
    exps = [e for p in parts for e in p[1]]
    if not exps:
        return 0.0
    emin = min(exps)
    total = 0
    for _, es, hs, ls in parts:
        for e, h, lo in zip(es, hs, ls, strict=True):
            total += ((h << _HALF) + lo) << (e - emin)
    return float(total << emin) if emin >= 0 else total / (1 << -emin)


def prev_grid(w: np.ndarray) -> np.ndarray:
    """``w_{k-1}`` per grid point (``w_{-1} = 0``), (N, G)."""
    return np.concatenate([np.zeros((w.shape[0], 1)), w[:, :-1]], axis=1)


# ---- what runs on a chunk (module-level: they are the Dask tasks) ----------------------

def chunk_dual(c: Curves, lam: float) -> tuple:
    """The chunk's partials of the dual value and of the used bandwidth at price ``lam``
    (the best response on the step lower curve, :mod:`.allocate`)."""
    wp = prev_grid(c.w)
    val = c.lo + lam * wp
    k = np.argmin(val, axis=1)
    rows = np.arange(c.w.shape[0])
    return exact_partial(val[rows, k]), exact_partial(wp[rows, k])


def chunk_duals(c: Curves, lams: tuple[float, ...]) -> tuple:
    """:func:`chunk_dual` at several prices at once (one task): the two partials of each
    price in turn, ``(value_1, used_1, value_2, used_2, ...)``."""
    return tuple(part for lam in lams for part in chunk_dual(c, lam))


def _upper_k(c: Curves, lam: float) -> np.ndarray:
    return np.argmin(c.hi + lam * c.w, axis=1)


def chunk_use(c: Curves, lam: float) -> tuple:
    """Partial of the bandwidth the best responses on the upper curve use at ``lam``."""
    return exact_partial(c.w[np.arange(c.w.shape[0]), _upper_k(c, lam)])


def chunk_uses(c: Curves, lams: tuple[float, ...]) -> tuple:
    """:func:`chunk_use` at several prices at once (one task, one partial per price)."""
    return tuple(chunk_use(c, lam) for lam in lams)


def chunk_responses(c: Curves, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Per loop: the best response on the upper curve at ``lam``, ``(w, hi)``."""
    rows, k = np.arange(c.w.shape[0]), _upper_k(c, lam)
    return c.w[rows, k], c.hi[rows, k]


def chunk_segment(c: Curves, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Per loop: the grid segment ``(w_{k-1}, w_k]`` of the dual best response at ``lam``."""
    wp = prev_grid(c.w)
    k = np.argmin(c.lo + lam * wp, axis=1)
    rows = np.arange(c.w.shape[0])
    return wp[rows, k], c.w[rows, k]


def chunk_slope(c: Curves) -> np.ndarray:
    """Per loop: the median |dV/dW| of the upper curve over its finite positive slopes
    (nan if none) [cost/Hz]."""
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.abs(np.diff(c.hi, axis=1) / np.diff(c.w, axis=1))
    s = np.where(np.isfinite(s) & (s > 0), s, np.nan)
    out = np.full(c.w.shape[0], np.nan)
    ok = ~np.all(np.isnan(s), axis=1)
    if ok.any():
        out[ok] = np.nanmedian(s[ok], axis=1)
    return out


def chunk_facts(c: Curves) -> tuple:
    """Per loop: ``(w_need, w_floor, monotone or None, convex)`` and the grid size."""
    return c.w_need, c.w_floor, c.monotone, convexity_report(c), c.w.shape[1]


def chunk_whole(c: Curves) -> Curves:
    """The chunk's curves themselves (only where a step needs whole curves)."""
    return c


class _Local:
    """The trivial executor: runs each task at once, in the calling process."""

    name = "in-process"

    def map_on(self, fn: Callable, handles: list, *extra) -> list:
        return [fn(h, *extra) for h in handles]

    def release(self, handles: list) -> None:
        return None


LOCAL = _Local()


class ChunkedCurves:
    """The curves of N loops as chunks (handles of ``executor``), in loop order."""

    def __init__(self, executor, handles: list, sizes: list[int]) -> None:
        self.executor, self.handles, self.sizes = executor, list(handles), list(sizes)
        self.n = int(sum(self.sizes))

    @classmethod
    def local(cls, curves: Curves) -> ChunkedCurves:
        return cls(LOCAL, [curves], [curves.w.shape[0]])

    def map(self, fn: Callable, *extra) -> list:
        """``fn(chunk, *extra)`` for every chunk, where the chunk lives; results in order."""
        return self.executor.map_on(fn, self.handles, *extra)

    def total(self, fn: Callable, *extra) -> tuple[float, ...]:
        """The reduction: the exact sums over chunks of the partials ``fn`` returns."""
        parts = self.map(fn, *extra)
        if isinstance(parts[0][0], tuple):
            return tuple(exact_total([p[j] for p in parts]) for j in range(len(parts[0])))
        return (exact_total(parts),)

    def vector(self, fn: Callable, *extra):
        """Per-loop results of ``fn`` (an array or a tuple of arrays per chunk), joined."""
        parts = self.map(fn, *extra)
        if isinstance(parts[0], tuple):
            return tuple(np.concatenate(col) for col in zip(*parts, strict=True))
        return np.concatenate(parts)

    def gather(self) -> Curves:
        """The whole (N, G) curves in the calling process."""
        return concat_curves(self.map(chunk_whole))

    def release(self) -> None:
        self.executor.release(self.handles)


def concat_curves(parts: list[Curves]) -> Curves:
    """Join the curves of consecutive chunks."""
    g = parts[0].w.shape[1]
    if any(p.w.shape[1] != g for p in parts):  # pragma: no cover - same options per chunk
        raise InvalidArgumentError("chunks returned curves of different grid sizes")
    mono = (None if any(p.monotone is None for p in parts)
            else np.concatenate([p.monotone for p in parts]))
    return Curves(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                    ("w", "lo", "hi", "w_need", "w_floor")), parts[0].kind, mono)
