"""``build_report``: the sensitivity report, the project's main job.

Runs (or resumes) the report's sweeps in ``OUT/sweeps/`` (the main grid, certified at
every point in full mode, the other pairs, and -- where the certificate runs on a
sub-grid, as in fast mode -- the certified sub-grid of :mod:`.certified_grid` in
``OUT/sweeps/certified``, all through the same runner and executor), the paper's reproduction in
``OUT/reproduction/``, the errata derivations and the packet-level queue check, and writes
``OUT/index.html`` (with its images in ``OUT/figures/``) and ``OUT/report.json`` (every
section's findings, availability and timing). Rerunning resumes the sweeps and the
reproduction from their stores.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..jsonutil import to_jsonable
from ..scenario import Scenario, preset
from ..sweep import make_grid, run_sweep
from ..sweep.certified import certify_summary
from ..sweep.compute import ChunkTask, compute_chunk
from .certified_grid import subgrid_axes, subgrid_options
from .certify import certification_section
from .fleet import fleet_section
from .html import Section, render
from .sections import errata_section, queue_section, reproduction_section, scenario_section
from .sensitivity import bounds_section, maps_section
from .summary import headlines


@dataclass(frozen=True)
class ReportGrids:
    """The report's sweeps: the main (rho, D_c,max, r) grid, the other pairs, and the
    certified grid (``certified``: None, the main grid itself is certified at every point,
    :func:`main_options`; or the axes of a separate certified sweep, a sub-grid such as
    :func:`~.certified_grid.subgrid_axes`; ``certify_subgrid`` False: no certificate)."""

    main: dict
    extra: dict[str, dict] = field(default_factory=dict)
    certified: dict | None = None
    certify_subgrid: bool = True


#: certify every point of the full main grid (True), or its sub-grid of
#: :func:`~.certified_grid.subgrid_axes` (False, the default): the whole 20 x 20 x 5 grid
#: to a gap of 1e-3 costs ~45 CPU s per line of rho, ~75 CPU min in all, far beyond the
#: report's 10 minutes on 2 cores (benchmarks/README.md, "Certified maps"); the sub-grid
#: fits. ``csc sweep --certify`` certifies any grid, the whole one included, resumably.
CERTIFY_WHOLE_GRID = False


def default_grids(fast: bool, certify_whole: bool | None = None) -> ReportGrids:
    """The default grids (``fast``: the coarse CI grids, same code path). The certificate
    runs on the sub-grid of :func:`~.certified_grid.subgrid_axes` (fast: 3 points; full:
    125), or, with ``certify_whole`` (default :data:`CERTIFY_WHOLE_GRID`), in full mode on
    every point of the main grid itself."""
    whole = CERTIFY_WHOLE_GRID if certify_whole is None else bool(certify_whole)
    if fast:
        main = {"control.rho": [0.99, 0.999, 0.9999],
                "network.d_max_s": [0.06, 0.08, 0.1], "sensing.bits": [4, 6, 8]}
        return ReportGrids(
            main=main,
            extra={"bandwidth_snr": {"network.total_bandwidth_hz": [0.75e6, 1.5e6, 3e6],
                                     "uplink.snr_db": [20.0, 30.0, 40.0]}},
            certified=subgrid_axes(main))
    # 20 rho x 20 D_c,max x 5 r = 2,000 points; rho log-spaced in 1 - rho from 1e-2 to
    # 1e-4, so the feasibility edge near Theorem 4's floor (~0.998 at X_0) falls inside
    main = {"control.rho": np.round(1.0 - np.logspace(-2, -4, 20), 8).tolist(),
            "network.d_max_s": np.round(np.linspace(0.06, 0.1, 20), 6).tolist(),
            "sensing.bits": [4, 5, 6, 7, 8]}
    return ReportGrids(
        main=main, certified=None if whole else subgrid_axes(main),
        extra={"bandwidth_snr": {"network.total_bandwidth_hz": [0.5e6, 0.75e6, 1e6, 1.5e6,
                                                                2e6, 3e6],
                                 "uplink.snr_db": [20.0, 25.0, 30.0, 35.0, 40.0]},
               "theta": {"uplink.theta": [0.005, 0.01, 0.02, 0.04, 0.08],
                         "downlink.theta": [0.01, 0.02, 0.04, 0.08, 0.16]}})


@dataclass(frozen=True)
class ReportContext:
    """What an extra section builder gets (:func:`build_report`'s ``extra_sections``)."""

    out: Path
    scenario: Scenario
    fast: bool
    progress: bool
    workers: int | None
    scheduler: str | None
    main: object  # the main sweep's xarray Dataset
    certified: object = None  # the certified sub-grid's Dataset (None: not run)


#: an extra section: called with the :class:`ReportContext`, returns a Section
SectionBuilder = Callable[[ReportContext], Section]


def certification(ctx: ReportContext) -> Section:
    """The certified global optimum of P1 at the headline points
    (:mod:`csc_analysis.report.certify`)."""
    with phase("certification (SCIP)", ctx.progress):
        return certification_section(ctx.scenario, ctx.out, ctx.fast, ctx.progress,
                                     certified=ctx.certified, main=ctx.main)


def stability(ctx: ReportContext) -> Section:
    """The three design problems certified, floored and simulated
    (:mod:`csc_analysis.report.stability`)."""
    from .stability import stability_section

    with phase("designs that converge (SCIP, Monte Carlo)", ctx.progress):
        return stability_section(ctx.scenario, ctx.out, ctx.fast, ctx.progress, main=ctx.main,
                                 sweep_kw={"workers": ctx.workers, "scheduler": ctx.scheduler,
                                           "progress": ctx.progress})


def fleet(ctx: ReportContext) -> Section:
    """The bandwidth allocation of a fleet of Table II loops (:mod:`csc_analysis.report.fleet`)."""
    with phase("fleet allocation", ctx.progress):
        return fleet_section(ctx.scenario, ctx.out, ctx.fast, ctx.progress)


#: the sections after the bounds section in the default report
DEFAULT_EXTRA_SECTIONS: tuple[SectionBuilder, ...] = (certification, stability, fleet)
#: boxes of K per point for the sweeps' tighter lower bound (sweep.gain_branch_nodes):
#: full report, --fast
GAIN_BRANCH_FULL = 256
GAIN_BRANCH_FAST = 4


#: the certified main grid (CERTIFY_WHOLE_GRID): gap, limit per certificate [s; SCIP's,
#: after at most 2 CPU s of the package's branch and bound where P1c's ball lies inside the
#: gain box and 0.3 of Gurobi's work units with "auto"], solver. 2 s, not 5 s: at the hard
#: points (high loss, r >= 6) the extra 3 s rarely close the gap, and 2,000 points must fit
#: the report's 10 minutes (benchmarks/README.md)
CERTIFY_GAP = 1e-3
CERTIFY_TIME_LIMIT_S = 2.0
CERTIFY_SOLVER = "auto"


def main_options(fast: bool, certify: bool) -> dict:
    """The main sweep's ``[sweep]`` options: DE, the tighter lower bound (gain branch), and
    with ``certify`` the certified bracket at every point (bounds.grid_certify; the solver
    ``auto``: Gurobi where gurobipy is installed, the package's branch and bound where it
    applies, then SCIP)."""
    opts = {"name": "report-main", "chunk_size": 32,
            "gain_branch_nodes": GAIN_BRANCH_FAST if fast else GAIN_BRANCH_FULL}
    if certify:
        opts |= {"certify": True, "certify_gap": CERTIFY_GAP,
                 "certify_time_limit_s": CERTIFY_TIME_LIMIT_S, "certify_solver": CERTIFY_SOLVER}
    return opts


@contextmanager
def phase(name: str, enabled: bool):
    """A progress bar on stderr named after a one-step phase of the main job (shows the
    elapsed time while it runs; nothing on stdout)."""
    from tqdm.auto import tqdm

    with tqdm(total=1, desc=name, unit="phase", file=sys.stderr, disable=not enabled,
              dynamic_ncols=True, leave=True) as bar:
        yield bar
        bar.update(1)


@dataclass(frozen=True)
class ReportResult:
    """Where the report is, its sections and how long it took."""

    path: Path
    sections: tuple[Section, ...]
    seconds: float
    headlines: tuple = ()


def build_report(out: str | Path, *, scenario: Scenario | None = None, fast: bool = False,
                 grids: ReportGrids | None = None, workers: int | None = None,
                 scheduler: str | None = None, progress: bool = False,
                 thresholds: dict[str, float] | None = None,
                 extra_sections: Sequence[SectionBuilder] = DEFAULT_EXTRA_SECTIONS,
                 ) -> ReportResult:
    """Build the HTML report in ``out`` (see the module docstring).

    Parameters
    ----------
    out : the report folder (created).
    scenario : the base scenario (default: the paper's Table II preset).
    fast : coarse grids and short Monte Carlo (CI); the same code path.
    grids : the sweeps (default :func:`default_grids`).
    workers, scheduler : run the sweeps on Dask (see :func:`~csc_analysis.sweep.run_sweep`).
    progress : progress bars on stderr, one per phase, named after it.
    thresholds : contour levels, keys ``packet_loss`` (default 0.5), ``rate`` (1.0) and
        ``gap`` (0.01).
    extra_sections : builders of further sections, placed after the bounds section; their
        ``data["headlines"]`` (or first findings) feed the summary. Default
        :data:`DEFAULT_EXTRA_SECTIONS`: the certification of P1's global optimum and the
        fleet allocation.
    """
    from ..validation import check_in_range

    t0 = time.perf_counter()
    th = {"packet_loss": 0.5, "rate": 1.0, "gap": 0.01} | (thresholds or {})
    for key, value in th.items():  # before anything is written: a loss and a gap are in
        check_in_range(f"{key} threshold", value, 0.0, 1e3 if key == "rate" else 1.0,
                       low_open=True, high_open=key != "rate")  # (0, 1), a rate in (0, 1e3]
    out = Path(out)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    sc = scenario if scenario is not None else preset("table2")
    grids = grids or default_grids(fast)
    # the maps' lower bound: the free-input relaxation tightened by the McCormick relaxation
    # branched on K (bounds.gain_branch), stopping at a 10 % gap
    tight = {"gain_branch_nodes": GAIN_BRANCH_FAST if fast else GAIN_BRANCH_FULL}
    certify_main = grids.certify_subgrid and grids.certified is None
    options = main_options(fast, certify_main)
    kw = {"workers": workers, "scheduler": scheduler, "progress": progress}
    main = run_sweep(make_grid(grids.main, sc, options), out / "sweeps" / "main", **kw)
    extra = []
    for name, axes in grids.extra.items():
        r = run_sweep(make_grid(axes, sc, {"name": f"report-{name}", "chunk_size": 32} | tight),
                      out / "sweeps" / name, **kw)
        extra.append((name, r.dataset))
    cert = None
    if certify_main:  # the main sweep is the certified grid
        cert = main
    elif grids.certify_subgrid:  # a separate certified sweep, same runner and executor
        cert = run_sweep(make_grid(grids.certified, sc, subgrid_options(fast)),
                         out / "sweeps" / "certified", **kw)
    with phase("base point", progress):
        base_grid = make_grid({"control.rho": [sc.control.rho]}, sc, tight)
        base_point = compute_chunk(ChunkTask(base_grid, 0, np.array([0])))
        base_point = base_point.set_index(point="control.rho").rename(point="control.rho")
        base_point["done"] = ("control.rho", np.array([True]))
        scenario_sec = scenario_section(sc, base_point)
    with phase("errata derivations", progress):
        errata_sec = errata_section()
    reproduction_sec = reproduction_section(sc, out, fast, progress)
    maps_sec = maps_section(main.dataset, extra, sc, out, th, progress=progress,
                            certified=None if cert is None else cert.dataset)
    with phase("bounds against DE", progress):
        bounds_sec = bounds_section(main.dataset, out)
    ctx = ReportContext(out, sc, fast, progress, workers, scheduler, main.dataset,
                        None if cert is None else cert.dataset)
    added = [builder(ctx) for builder in extra_sections]
    with phase("queue-model check", progress):
        queue_sec = queue_section(sc, fast)
    sections = [scenario_sec, errata_sec, reproduction_sec, maps_sec, bounds_sec, *added,
                queue_sec]
    heads = headlines(sections)
    seconds = time.perf_counter() - t0
    meta = {"generated_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "mode": "fast (CI grids)" if fast else "full", "seconds": seconds}
    title = (f"csc_analysis report: {sc.name} scenario (Meng et al., Communication, Sensing "
             f"and Control integrated Closed-loop System)")
    (out / "index.html").write_text(render(title, sections, meta, heads))
    summary = {"title": title, **meta,
               "summary": [{"text": h.text, "evidence": f"#{h.evidence}"} for h in heads],
               "sweeps": {"main": {"points": main.dataset.attrs["n_points"],
                                   "seconds": main.seconds, "executor": main.executor}}
               | {n: {"points": int(d.attrs["n_points"])} for n, d in extra}
               | ({} if cert is None or cert is main else {"certified": {
                   "points": cert.dataset.attrs["n_points"], "seconds": cert.seconds,
                   "executor": cert.executor}}),
               "certified_grid": (None if cert is None else
                                  {"main_grid": cert is main} | certify_summary(cert.dataset)),
               "sections": [{"id": s.id, "title": s.title, "available": s.available,
                             "missing": s.missing, "findings": list(s.findings),
                             "figures": [f.path for f in s.figures],
                             "readings": [f.reading for f in s.figures], "seconds": s.seconds}
                            for s in sections]}
    (out / "report.json").write_text(json.dumps(to_jsonable(summary), indent=2, allow_nan=False))
    return ReportResult(out / "index.html", tuple(sections), seconds, tuple(heads))
