"""Where the per-chunk work of :mod:`.solve` runs: in-process, a local Dask cluster, or a
scheduler given by address -- the same choices (and the same address check and error) as
``csc sweep`` (:mod:`csc_analysis.sweep.runner`).

Each loop's curve, refinement and design are independent, so a chunk of loops is one task.
The chunks' curves stay on the workers (:meth:`Executor.keep` returns futures; in-process
the values themselves): the price iterations run as reductions over them
(:class:`~.reduce.ChunkedCurves`: each task returns its chunk's exact partial sums, the
calling process adds them), and the primal steps gather per-loop vectors of length N only.
``gathered`` records the name of every task function whose results came back, so a test
can check that no whole curves are gathered for the price iterations.
"""

from __future__ import annotations

import logging


class Executor:
    """Context manager with ``map(fn, list_of_arg_tuples) -> list`` and a ``name``."""

    def __init__(self, *, workers: int | None = None, scheduler: str | None = None,
                 processes: bool = True, connect_timeout_s: float = 10.0) -> None:
        from ..sweep.runner import check_executor_choice  # the sweep's check and message

        check_executor_choice(workers, scheduler)
        self.workers, self.scheduler, self.processes = workers, scheduler, processes
        self.timeout = connect_timeout_s
        self.client = self.cluster = None
        self.name = "in-process"
        self.n_workers = 1
        self.gathered: list[str] = []

    def __enter__(self) -> Executor:
        if self.scheduler is not None:
            from ..sweep.runner import _connect  # the sweep's address check and error

            self.client = _connect(self.scheduler, self.timeout)
            self.name = f"Dask scheduler {self.scheduler}"
            self.n_workers = max(1, len(self.client.nthreads()))
        elif self.workers is not None:
            from distributed import Client, LocalCluster

            self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                        processes=self.processes, dashboard_address=":0",
                                        silence_logs=logging.ERROR)
            self.client = Client(self.cluster, set_as_default=False)
            kind = "processes" if self.processes else "threads"
            self.name = f"local Dask cluster, {self.workers} workers ({kind})"
            self.n_workers = self.workers
        return self

    def __exit__(self, *exc) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()

    def chunk_size(self, n_loops: int, largest: int) -> int:
        """Loops per task: at most ``largest``, and small enough for about four tasks per
        worker (load balance) when the work runs on Dask."""
        if self.client is None:
            return largest
        return int(min(largest, max(100, -(-n_loops // (4 * self.n_workers)))))

    def map(self, fn, args: list[tuple]) -> list:
        """``fn(*a)`` for every ``a``; the results come back to the caller."""
        self.gathered.append(fn.__name__)
        if self.client is None:
            return [fn(*a) for a in args]
        futures = self.client.map(fn, *zip(*args, strict=True), pure=False) if args else []
        out = self.client.gather(futures)
        for f in futures:
            f.release()
        return out

    def keep(self, fn, args: list[tuple]) -> list:
        """``fn(*a)`` for every ``a``, left where it ran: futures on Dask (the values
        in-process), to be used by :meth:`map_on` and freed by :meth:`release`."""
        if self.client is None:
            return [fn(*a) for a in args]
        return self.client.map(fn, *zip(*args, strict=True), pure=False) if args else []

    def put(self, values: list) -> list:
        """Values made in the calling process, sent to the workers (handles as ``keep``)."""
        if self.client is None:
            return list(values)
        return self.client.scatter(list(values))

    def map_on(self, fn, handles: list, *extra) -> list:
        """``fn(value, *extra)`` for every kept value, where it lives; results in order."""
        self.gathered.append(fn.__name__)
        if self.client is None:
            return [fn(h, *extra) for h in handles]
        # one client.map, not a submit per chunk: ~25 % less latency per round trip
        futures = self.client.map(fn, handles, *([e] * len(handles) for e in extra),
                                  pure=False)
        out = self.client.gather(futures)
        for f in futures:
            f.release()
        return out

    def release(self, handles: list) -> None:
        if self.client is not None:
            for h in handles:
                h.release()
