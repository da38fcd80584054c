"""Running a sweep: in-process, on a local Dask cluster, or on an existing scheduler.

Chunks run wherever the scheduler puts them; their results come back to this process,
which writes each to the store as soon as it arrives (one writer, so the store needs no
locking and works with remote workers that share no file system). Interrupt it any way
(Ctrl-C, a killed worker -- Dask reruns the task --, a killed process): rerunning the same
command computes only the chunks that have no file yet.
"""

from __future__ import annotations

import logging
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import xarray as xr

from ..errors import InvalidArgumentError, SchedulerUnreachableError
from .compute import ChunkTask, compute_chunk
from .grid import Grid
from .store import SweepStore

_ADDRESS = re.compile(r"^(tcp|tls|inproc|ucx|ws|wss)://[^\s/]+(:\d+)?$|^[\w.\-]+:\d+$")


@dataclass(frozen=True)
class SweepRun:
    """Outcome of :func:`run_sweep`."""

    dataset: xr.Dataset
    store: Path
    computed_chunks: int
    skipped_chunks: int
    total_chunks: int
    seconds: float
    executor: str


def _progress(total: int, initial: int, enabled: bool, desc: str):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, file=sys.stderr,
                desc=desc, unit="chunk", dynamic_ncols=True, leave=True)


def check_address(scheduler) -> None:
    """A Dask scheduler address: ``proto://host[:port]`` or ``host:port``, port in
    [1, 65535] (refused at once, before any connection attempt)."""
    if not isinstance(scheduler, str) or not _ADDRESS.match(scheduler.strip()):
        raise SchedulerUnreachableError(
            f"--scheduler must be an address such as tcp://127.0.0.1:8786, got {scheduler!r}")
    port = re.search(r":(\d+)$", scheduler.strip())
    if port and not 1 <= int(port.group(1)) <= 65535:
        raise SchedulerUnreachableError(f"--scheduler {scheduler!r}: the port must be an "
                                        f"integer in [1, 65535], got {int(port.group(1))}")


def _connect(scheduler: str, timeout_s: float):
    from distributed import Client

    check_address(scheduler)
    try:
        return Client(scheduler.strip(), timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise SchedulerUnreachableError(
            f"cannot reach the Dask scheduler at {scheduler!r} within {timeout_s:g} s "
            f"({type(exc).__name__}); start one with 'dask scheduler' or drop --scheduler "
            f"to run in-process") from exc


def _remove_empty_store(path: Path, existed: bool) -> None:
    """Remove what :meth:`SweepStore.open` created for a new store (meta.json, an empty
    chunks/ folder, the folder itself unless it existed before): only when no chunk was
    written."""
    import contextlib

    chunks = path / "chunks"
    if chunks.is_dir() and not any(chunks.iterdir()):
        chunks.rmdir()
    (path / "meta.json").unlink(missing_ok=True)
    if not existed:
        with contextlib.suppress(OSError):
            path.rmdir()


def check_executor_choice(workers: int | None, scheduler: str | None) -> None:
    """Either a local cluster of ``workers`` processes or a ``scheduler`` address, not both;
    ``workers`` a positive integer. Shared by every command that can run on Dask."""
    if workers is not None and scheduler is not None:
        raise InvalidArgumentError(f"give either workers or scheduler, not both; got "
                                   f"workers = {workers!r}, scheduler = {scheduler!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise InvalidArgumentError(f"workers must be a positive integer, got {workers!r}")
    if scheduler is not None:
        check_address(scheduler)


def run_sweep(grid: Grid, store: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, progress: bool | None = None,
              max_chunks: int | None = None, connect_timeout_s: float = 10.0) -> SweepRun:
    """Compute every unfinished chunk of ``grid`` into ``store`` and return the Dataset.

    Parameters
    ----------
    grid : the grid (:func:`~csc_analysis.sweep.grid.load_grid`).
    store : the store directory; created when absent, resumed when it holds this grid.
    workers : run on a local Dask cluster of this many single-threaded processes.
    scheduler : address of an existing Dask scheduler (``tcp://host:port``).
    progress : a progress bar on stderr (default: when stderr is a terminal).
    max_chunks : stop after computing this many chunks (tests, benchmarks).

    Raises
    ------
    StoreError
        The store belongs to another scenario, grid or package version (nothing written).
    SchedulerUnreachableError
        The scheduler cannot be reached (nothing written).
    """
    check_executor_choice(workers, scheduler)
    t0 = time.perf_counter()
    new_store = SweepStore.check(store, grid) is None   # refuse before touching anything
    existed = Path(store).exists()
    client = cluster = None
    if scheduler is not None:
        client = _connect(scheduler, connect_timeout_s)
    st = SweepStore.open(store, grid)
    written = 0
    chunks = grid.chunks()
    done = st.finished()
    todo = [ChunkTask(grid, cid, pts) for cid, pts in enumerate(chunks) if cid not in done]
    if max_chunks is not None:
        todo = todo[:max_chunks]
    show = sys.stderr.isatty() if progress is None else progress
    executor = "in-process"
    try:
        if workers is not None and todo:
            from distributed import Client, LocalCluster

            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=logging.ERROR)
            client = Client(cluster, set_as_default=False)
            executor = f"local Dask cluster, {workers} workers"
        elif client is not None:
            executor = f"Dask scheduler {scheduler}"
        with _progress(len(chunks), len(done), show, f"sweep {grid.options.name}") as bar:
            if client is None:
                for task in todo:
                    st.write_chunk(task.chunk_id, compute_chunk(task))
                    written += 1
                    bar.update(1)
            elif todo:
                from distributed import as_completed

                futures = [client.submit(compute_chunk, t, pure=False,
                                         key=f"csc-sweep-{grid.fingerprint()[:12]}-"
                                             f"{t.chunk_id}-{time.time_ns()}")
                           for t in todo]
                ids = {f.key: t.chunk_id for f, t in zip(futures, todo, strict=True)}
                for fut in as_completed(futures, loop=client.loop):
                    st.write_chunk(ids[fut.key], fut.result())
                    written += 1
                    fut.release()
                    bar.update(1)
    except BaseException:
        if new_store and written == 0:  # nothing computed: leave no store behind that a
            _remove_empty_store(Path(store), existed)  # corrected rerun would refuse
        raise
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    return SweepRun(st.load(), Path(store), len(todo), len(done), len(chunks),
                    time.perf_counter() - t0, executor)
