"""The sweep store: a directory of NetCDF chunk files that survives any interruption.

Layout::

    STORE/meta.json              identity: package version, scenario TOML, grid, fingerprint
    STORE/chunks/c000012.nc      one finished chunk (dimension ``point``)

A chunk file is written to a temporary name in the same directory and renamed into place
(``os.replace``, atomic on POSIX), so a killed process leaves either a complete chunk or
none; a resumed sweep computes exactly the chunks whose files are missing. A store records
the scenario (as TOML), the grid and the package version that wrote it and refuses to be
mixed with any other (:class:`~csc_analysis.errors.StoreError`).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import threading
import time
from pathlib import Path

import numpy as np
import tomli_w
import xarray as xr

from .. import __version__
from ..errors import StoreError
from ..model.design import CONSTRAINTS
from .compute import VARIABLES
from .grid import Grid

FORMAT = "csc-sweep/1"
_CHUNK = re.compile(r"^c(\d{6})\.nc$")


def scenario_toml(grid: Grid) -> str:
    """The base scenario as TOML text (the provenance a store is checked against)."""
    return tomli_w.dumps(grid.base.to_dict())


class SweepStore:
    """A store directory bound to one grid. Use :meth:`open` (creates when absent)."""

    def __init__(self, path: Path, grid: Grid, meta: dict) -> None:
        self.path = Path(path)
        self.grid = grid
        self.meta = meta

    # -- opening --------------------------------------------------------------------
    @classmethod
    def identity(cls, grid: Grid) -> dict:
        return {"format": FORMAT, "package_version": __version__,
                "scenario_toml": scenario_toml(grid), "grid": grid.to_dict(),
                "grid_fingerprint": grid.fingerprint(), "dims": list(grid.dims),
                "shape": list(grid.shape), "n_points": grid.n_points,
                "n_chunks": len(grid.chunks())}

    @classmethod
    def check(cls, path: str | Path, grid: Grid) -> dict | None:
        """Validate an existing store against ``grid`` without touching it; ``None`` if the
        path does not exist or is an empty directory (a new store)."""
        path = Path(path)
        hint = (f"use a new --out directory, or delete {str(path)!r} to start over")
        if not path.exists():
            return None
        if not path.is_dir():
            raise StoreError(f"sweep store {str(path)!r} exists and is not a directory; {hint}")
        meta_path = path / "meta.json"
        if not meta_path.exists():
            if any(path.iterdir()):
                raise StoreError(f"{str(path)!r} is a non-empty directory but not a sweep "
                                 f"store (no meta.json); {hint}")
            return None
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise StoreError(f"sweep store {str(path)!r} has an unreadable meta.json "
                             f"({exc}); {hint}") from exc
        want = cls.identity(grid)
        if meta.get("format") != FORMAT:
            raise StoreError(f"sweep store {str(path)!r} has format {meta.get('format')!r}, "
                             f"expected {FORMAT!r}; {hint}")
        if meta.get("package_version") != want["package_version"]:
            raise StoreError(f"sweep store {str(path)!r} was written by csc_analysis "
                             f"{meta.get('package_version')}, this is {__version__}; results "
                             f"are not mixed across versions: {hint}")
        if meta.get("scenario_toml") != want["scenario_toml"]:
            raise StoreError(f"sweep store {str(path)!r} was written for a different base "
                             f"scenario; results are not mixed across scenarios: {hint}")
        if meta.get("grid_fingerprint") != want["grid_fingerprint"]:
            raise StoreError(f"sweep store {str(path)!r} was written for a different grid "
                             f"(axes or [sweep] options); {hint}")
        return meta

    @classmethod
    def open(cls, path: str | Path, grid: Grid) -> SweepStore:
        """Open the store at ``path`` for ``grid``, creating it when absent.

        Raises :class:`StoreError` (and changes nothing) when the store belongs to another
        scenario, grid or package version.
        """
        path = Path(path)
        meta = cls.check(path, grid)
        if meta is None:
            meta = dict(cls.identity(grid), created_utc=time.strftime(
                "%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
            (path / "chunks").mkdir(parents=True, exist_ok=True)
            _atomic_write_text(path / "meta.json", json.dumps(meta, indent=1))
        else:
            (path / "chunks").mkdir(exist_ok=True)
            for stale in (path / "chunks").glob(".tmp-*"):  # from a killed writer
                stale.unlink(missing_ok=True)
        return cls(path, grid, meta)

    # -- chunks -----------------------------------------------------------------------
    def chunk_path(self, chunk_id: int) -> Path:
        return self.path / "chunks" / f"c{chunk_id:06d}.nc"

    def finished(self) -> set[int]:
        """Chunk numbers whose files are complete."""
        out = set()
        for p in (self.path / "chunks").iterdir():
            m = _CHUNK.match(p.name)
            if m:
                out.add(int(m.group(1)))
        return out

    def write_chunk(self, chunk_id: int, ds: xr.Dataset) -> Path:
        """Persist one finished chunk atomically; Ctrl-C waits until the file is in place."""
        final = self.chunk_path(chunk_id)
        tmp = final.with_name(f".tmp-{final.name}-{os.getpid()}")
        with _interrupts_deferred():
            ds.to_netcdf(tmp, engine="netcdf4")
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, final)
        return final

    # -- reading ----------------------------------------------------------------------
    def load(self) -> xr.Dataset:
        """Every finished point, on the grid's dimensions (unfinished points are NaN)."""
        return assemble(self.path, self.grid, self.meta)


@contextlib.contextmanager
def _interrupts_deferred():
    """Hold SIGINT (Ctrl-C) until the block ends, then deliver it to the previous handler.

    A KeyboardInterrupt raised inside xarray's NetCDF write leaves xarray's (non-reentrant)
    file lock held, and the close that follows waits on that lock forever: the process hangs
    instead of stopping. Only the main thread can set signal handlers; elsewhere the block
    runs as it is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: received.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if received:
            signal.raise_signal(signal.SIGINT)


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".tmp-{path.name}-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def assemble(path: Path, grid: Grid, meta: dict) -> xr.Dataset:
    """Combine the chunk files into one Dataset over the grid's axes, with units, kinds
    and provenance in the attributes."""
    files = sorted((Path(path) / "chunks").glob("c*.nc"))
    n = grid.n_points
    parts = []
    for f in files:
        with xr.open_dataset(f, engine="netcdf4") as d:
            d = d.load()
        parts.append(d)
    if parts:
        flat = xr.concat(parts, dim="point", combine_attrs="drop").sortby("point")
        flat = flat.drop_vars(list(grid.dims))
        flat = flat.reindex(point=np.arange(n))
    else:
        flat = xr.Dataset(coords={"point": np.arange(n)})
    idx = np.unravel_index(np.arange(n), grid.shape)
    out = {}
    for name, var in flat.data_vars.items():
        vals = var.values
        if vals.dtype.kind in "iub":
            vals = vals.astype(float)
        shape = grid.shape + vals.shape[1:]
        dims = grid.dims + var.dims[1:]
        grid_vals = np.full(shape, np.nan)
        grid_vals[idx] = vals
        out[name] = (dims, grid_vals, {"units": VARIABLES.get(name, ("", "", ""))[0],
                                       "kind": VARIABLES.get(name, ("", "", ""))[1],
                                       "long_name": VARIABLES.get(name, ("", "", ""))[2]})
    done = (np.nan_to_num(flat["computed"].values) > 0) if "computed" in flat else \
        np.zeros(n, dtype=bool)
    out.pop("computed", None)
    out["done"] = (grid.dims, done.reshape(grid.shape),
                   {"units": "1", "kind": "exact", "long_name": "point computed"})
    coords = {a.name: (a.name, np.asarray(a.values), {"units": a.units}) for a in grid.axes}
    ds = xr.Dataset(out, coords=coords)
    if "binding" in ds:
        ds["binding"].attrs.update(flag_values=list(range(len(CONSTRAINTS))),
                                   flag_meanings=" ".join(CONSTRAINTS))
    if "certified_status" in ds:
        from ..bounds.global_opt import STATUSES

        ds["certified_status"].attrs.update(flag_values=list(range(len(STATUSES))),
                                            flag_meanings=" ".join(STATUSES))
    ds.attrs.update(
        title=f"csc_analysis sweep {grid.options.name!r}",
        package_version=meta.get("package_version", ""),
        scenario_toml=meta.get("scenario_toml", ""),
        grid=json.dumps(meta.get("grid", {})),
        grid_fingerprint=meta.get("grid_fingerprint", ""),
        seed=grid.options.seed,
        seeds=("point seed = SeedSequence([seed, stream, point number]).generate_state(1)[0];"
               " stream 0: DE, stream 1: Monte Carlo; point number = C-order index"),
        design=grid.options.design, optimizer=grid.options.optimizer,
        n_done=int(done.sum()), n_points=n,
    )
    return ds


def open_sweep(path: str | Path) -> xr.Dataset:
    """Read a store written by :func:`~csc_analysis.sweep.run_sweep` (grid from meta.json)."""
    from .grid import grid_from_meta

    path = Path(path)
    meta_path = path / "meta.json"
    if not meta_path.exists():
        raise StoreError(f"{str(path)!r} is not a sweep store (no meta.json)")
    meta = json.loads(meta_path.read_text())
    grid = grid_from_meta(meta)
    return assemble(path, grid, meta)
