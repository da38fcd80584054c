"""Sweeps: grids, seeds, the resumable store (killed with SIGKILL and resumed), Dask.

References are independent of the sweep code: the hypoexponential tail in closed form for
the loss at each coordinate, the one-at-a-time computation of the same chunk, and an
uninterrupted run for every interrupted one.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from csc_analysis.errors import (
    InvalidArgumentError,
    ScenarioError,
    SchedulerUnreachableError,
    StoreError,
)
from csc_analysis.scenario import table2
from csc_analysis.sweep import ChunkTask, compute_chunk, load_grid, make_grid, run_sweep
from csc_analysis.sweep.store import SweepStore

# A cheap DE (Algorithm 1 with few generations) keeps the chunks fast but real.
BASE = table2().with_overrides({"de.max_generations": 25})
PY = sys.executable


def _identical(a: xr.Dataset, b: xr.Dataset) -> None:
    drop = ["compute_seconds"]
    xr.testing.assert_identical(a.drop_vars(drop), b.drop_vars(drop))


def _snapshot(path: Path) -> dict[str, bytes]:
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*"))
            if p.is_file()}


# -- grids --------------------------------------------------------------------------------
@pytest.mark.parametrize("axes, match", [
    ({"control.rhoo": [0.99]}, "unknown scenario field 'control.rhoo'"),
    ({"control.rho": []}, "axis 'control.rho' is empty"),
    ({"control.rho": [0.99, 0.9999, 0.999]}, "strictly increasing or strictly decreasing"),
    ({"control.rho": [0.99, 0.99]}, "strictly increasing"),
    ({"control.rho": [0.99, 1.5]}, r"control.rho must lie in \(0, 1\]"),
    ({"sensing.box_upper": [1.0, 2.0]}, "vector field"),
    ({"control.rho": {"scale": [1.0]}}, "scalar field"),
    ({"control.rho": ["a"]}, "numbers only"),
    ({"sensing.bits_per": [1, 2]}, "not a numeric field"),
])
def test_bad_grid_is_one_clear_error(axes, match):
    with pytest.raises(ScenarioError, match=match):
        make_grid(axes, BASE)


@pytest.mark.parametrize("options, match", [
    ({"seed": -1}, r"sweep\.seed must be a non-negative integer, got -1"),
    ({"seed": 1.5}, r"sweep\.seed must be a non-negative integer, got 1\.5"),
    ({"monte_carlo_trials": True}, r"sweep\.monte_carlo_trials must be a non-negative"),
    ({"bounds": "false"}, r"sweep\.bounds must be true or false, got 'false'"),
    ({"optimizer": "fast"}, r"sweep\.optimizer must be one of 'paper', 'improved', 'scipy', "
                            r"got 'fast'"),
])
def test_bad_sweep_options_are_one_clear_error(options, match):
    with pytest.raises(InvalidArgumentError, match=match):
        make_grid({"control.rho": [0.99]}, BASE, options)


def test_grid_toml_and_coordinates(tmp_path):
    f = tmp_path / "g.toml"
    f.write_text('[sweep]\nchunk_size = 3\nseed = 7\n[scenario.set]\n"de.max_generations" = 5\n'
                 '[axes]\n"control.rho" = [0.999, 0.9999]\n'
                 '"network.d_max_s" = {start = 0.1, stop = 0.06, num = 3}\n'
                 '"sensing.box_upper" = {scale = [1.0, 2.0]}\n')
    g = load_grid(f)
    assert g.shape == (2, 3, 2) and g.options.chunk_size == 3 and g.base.de.max_generations == 5
    # C order: point 7 = (rho[1], dmax[0], scale[1])
    sc = g.scenario(7)
    assert sc.control.rho == 0.9999 and sc.network.d_max_s == 0.1
    np.testing.assert_array_equal(sc.sensing.box_upper, 2 * BASE.sensing.box_upper)
    assert sorted(np.concatenate(g.chunks()).tolist()) == list(range(12))
    assert max(c.size for c in g.chunks()) == 3


def test_chunks_never_mix_plant_or_de_settings():
    g = make_grid({"de.population": [8, 10], "control.rho": [0.999, 0.9999, 0.99999]}, BASE,
                  {"chunk_size": 100})
    for c in g.chunks():
        pops = {g.scenario(int(i)).de.population for i in c}
        assert len(pops) == 1
    assert len(g.chunks()) == 2


def test_point_seeds_depend_on_index_not_chunking():
    a = make_grid({"control.rho": [0.99, 0.999, 0.9999]}, BASE, {"chunk_size": 1})
    b = make_grid({"control.rho": [0.99, 0.999, 0.9999]}, BASE, {"chunk_size": 3})
    np.testing.assert_array_equal(a.point_seeds(np.arange(3)), b.point_seeds(np.arange(3)))
    assert len(set(a.point_seeds(np.arange(3)).tolist())) == 3


def test_chunk_results_do_not_depend_on_chunk_composition():
    """A point computed in a chunk of 3 equals the same point computed alone."""
    g = make_grid({"network.d_max_s": [0.07, 0.085, 0.1]}, BASE, {"bounds": False})
    together = compute_chunk(ChunkTask(g, 0, np.arange(3)))
    alone = compute_chunk(ChunkTask(g, 0, np.array([2])))
    for v in ("cost", "w_u", "packet_loss", "gain"):
        np.testing.assert_array_equal(together[v].isel(point=2).values,
                                      alone[v].isel(point=0).values)


def test_loss_matches_hypoexponential_tail_at_each_coordinate(tmp_path):
    """eps_c = P(D_u + D_d > D_c,max), D_i ~ Exp(mu_i): closed form of the convolution."""
    g = make_grid({"network.d_max_s": [0.06, 0.08, 0.1], "sensing.bits": [5, 7]}, BASE,
                  {"design": "lq_split", "bounds": False})
    ds = run_sweep(g, tmp_path / "s", progress=False).dataset
    mu_u, mu_d = ds.mu_u.values, ds.mu_d.values
    d = ds["network.d_max_s"].values[:, None]
    tail = (mu_d * np.exp(-mu_u * d) - mu_u * np.exp(-mu_d * d)) / (mu_d - mu_u)
    np.testing.assert_allclose(ds.packet_loss.values, tail, rtol=1e-9)
    assert ds.attrs["package_version"] and "table2" in ds.attrs["scenario_toml"]
    assert ds.packet_loss.attrs["kind"] == "exact" and ds.cost.attrs["kind"] == "bound"
    assert ds["network.d_max_s"].attrs["units"] == "s"
    assert bool(ds.done.all())


# -- the store: resume, kill, refuse to mix ----------------------------------------------
def test_resume_after_partial_run_recomputes_nothing(tmp_path):
    g = make_grid({"control.rho": [0.999, 0.9999], "network.d_max_s": [0.08, 0.1]}, BASE,
                  {"chunk_size": 1, "bounds": False})
    part = run_sweep(g, tmp_path / "a", progress=False, max_chunks=2)
    assert part.computed_chunks == 2 and int(part.dataset.done.sum()) == 2
    before = {p: p.stat().st_mtime_ns for p in (tmp_path / "a" / "chunks").iterdir()}
    rest = run_sweep(g, tmp_path / "a", progress=False)
    assert (rest.computed_chunks, rest.skipped_chunks) == (2, 2)
    assert all(p.stat().st_mtime_ns == t for p, t in before.items())  # untouched
    full = run_sweep(g, tmp_path / "b", progress=False)
    _identical(rest.dataset, full.dataset)
    again = run_sweep(g, tmp_path / "a", progress=False)
    assert again.computed_chunks == 0


def test_ctrl_c_during_a_chunk_write_waits_for_the_file(tmp_path, monkeypatch):
    # Ctrl-C arriving inside the NetCDF write would leave xarray's file lock held (the
    # process then hangs in the close): the store holds the signal until the chunk is in
    # place, then raises KeyboardInterrupt
    g = make_grid({"control.rho": [0.999]}, BASE, {"chunk_size": 1, "bounds": False})
    st = SweepStore.open(tmp_path / "s", g)
    ds = compute_chunk(ChunkTask(g, 0, g.chunks()[0]))
    real = xr.Dataset.to_netcdf

    def interrupted_write(self, *args, **kwargs):
        signal.raise_signal(signal.SIGINT)  # Ctrl-C in the middle of the write
        time.sleep(0.01)                     # ... delivered while the write runs
        return real(self, *args, **kwargs)

    monkeypatch.setattr(xr.Dataset, "to_netcdf", interrupted_write)
    with pytest.raises(KeyboardInterrupt):
        st.write_chunk(0, ds)
    assert st.finished() == {0}
    assert not list((tmp_path / "s" / "chunks").glob(".tmp-*"))
    monkeypatch.undo()
    with xr.open_dataset(st.chunk_path(0)) as written:
        _identical(written.load(), ds)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def _start_and_interrupt(cmd, chunks: Path, at_least: int, sig: int, log: Path) -> int:
    """Start the sweep, wait until ``at_least`` chunk files exist, send ``sig``; return the
    exit status."""
    with open(log, "ab") as err:
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if chunks.exists() and len(list(chunks.glob("c*.nc"))) >= at_least:
            break
        assert proc.poll() is None, log.read_text()
        time.sleep(0.02)
    os.kill(proc.pid, sig)
    return proc.wait(timeout=60)


def test_ctrl_c_then_sigkill_midway_then_resume_gives_identical_results(tmp_path, capsys):
    """Ctrl-C and SIGKILL of a real ``csc sweep`` process (the signals are what is tested),
    then the resume in-process through ``main`` (its JSON, not its process, is checked)."""
    from csc_analysis.cli import main

    grid = tmp_path / "g.toml"
    grid.write_text('[sweep]\nchunk_size = 1\nbounds = false\n'
                    '[scenario.set]\n"de.max_generations" = 60\n'
                    '[axes]\n"control.rho" = [0.999, 0.9999]\n'
                    '"network.d_max_s" = {start = 0.06, stop = 0.1, num = 6}\n')
    store = tmp_path / "killed"
    chunks = store / "chunks"
    log = tmp_path / "stderr.txt"
    cmd = [PY, "-c", "import sys; from csc_analysis.cli import main; sys.exit(main())",
           "sweep", "--grid", str(grid), "--out", str(store), "--no-progress"]
    # Ctrl-C: the CLI stops cleanly (exit 130) with the finished chunks on disk
    assert _start_and_interrupt(cmd, chunks, 2, signal.SIGINT, log) == 130
    assert "interrupted" in log.read_text()
    n_int = len(list(chunks.glob("c*.nc")))
    # SIGKILL: no chance to clean up
    status = _start_and_interrupt(cmd, chunks, n_int + 2, signal.SIGKILL, log)
    assert status == -signal.SIGKILL
    n_done = len(list(chunks.glob("c*.nc")))
    assert 2 <= n_int < n_done < 12, f"interrupts landed after {n_int}, {n_done} of 12 chunks"
    capsys.readouterr()
    assert main([*cmd[3:], "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["chunks_resumed"] == n_done and info["chunks_computed"] == 12 - n_done
    assert not list(chunks.glob(".tmp-*"))
    from csc_analysis.sweep import open_sweep

    ref = run_sweep(load_grid(grid), tmp_path / "ref", progress=False).dataset
    _identical(open_sweep(store), ref)


def test_store_of_another_scenario_or_version_is_refused_and_untouched(tmp_path):
    axes = {"control.rho": [0.999, 0.9999]}
    g = make_grid(axes, BASE, {"bounds": False, "design": "lq_split"})
    path = tmp_path / "s"
    run_sweep(g, path, progress=False)
    snap = _snapshot(path)
    other = make_grid(axes, BASE.with_overrides({"uplink.snr_db": 25.0}),
                      {"bounds": False, "design": "lq_split"})
    with pytest.raises(StoreError, match=r"different base scenario.*new --out directory"):
        run_sweep(other, path, progress=False)
    with pytest.raises(StoreError, match="different grid"):
        run_sweep(make_grid({"control.rho": [0.999]}, BASE, {"design": "lq_split"}), path,
                  progress=False)
    assert _snapshot(path) == snap
    meta = json.loads((path / "meta.json").read_text())
    meta["package_version"] = "0.0.1"
    (path / "meta.json").write_text(json.dumps(meta))
    snap = _snapshot(path)
    with pytest.raises(StoreError, match=r"written by csc_analysis 0\.0\.1"):
        run_sweep(g, path, progress=False)
    assert _snapshot(path) == snap
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "x.txt").write_text("mine")
    with pytest.raises(StoreError, match="not a sweep store"):
        SweepStore.open(junk, g)
    assert _snapshot(junk) == {"x.txt": b"mine"}


def test_unreachable_scheduler_is_a_clear_error_and_creates_nothing(tmp_path):
    g = make_grid({"control.rho": [0.999]}, BASE, {"design": "lq_split"})
    with pytest.raises(SchedulerUnreachableError, match="cannot reach the Dask scheduler"):
        run_sweep(g, tmp_path / "s", scheduler="tcp://127.0.0.1:9", connect_timeout_s=1.0)
    with pytest.raises(SchedulerUnreachableError, match="must be an address"):
        run_sweep(g, tmp_path / "s", scheduler="not an address")
    assert not (tmp_path / "s").exists()


# -- Dask ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def loopback_cluster(tmp_path_factory):
    """A real ``dask scheduler`` and ``dask worker`` (2 processes) on 127.0.0.1, started as
    subprocesses in their own process groups (so teardown ends exactly them)."""
    dask = str(Path(PY).with_name("dask"))
    sched_file = tmp_path_factory.mktemp("dask") / "scheduler.json"
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    popen = lambda args: subprocess.Popen(  # noqa: E731
        [dask, *args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
        start_new_session=True)
    procs = [popen(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                    "--scheduler-file", str(sched_file)])]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        procs.append(popen(["worker", address, "--nworkers", "2", "--nthreads", "1",
                            "--no-dashboard", "--memory-limit", "0"]))
        from distributed import Client

        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield address
    finally:
        for p in reversed(procs):
            os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def test_sweep_on_a_loopback_dask_scheduler_equals_in_process(tmp_path, loopback_cluster):
    assert loopback_cluster.startswith("tcp://127.0.0.1:")
    g = make_grid({"control.rho": [0.999, 0.9999], "sensing.bits": [5, 6, 7]}, BASE,
                  {"chunk_size": 2, "bounds": False})
    dist = run_sweep(g, tmp_path / "d", scheduler=loopback_cluster, progress=False)
    assert dist.executor.startswith("Dask scheduler") and dist.computed_chunks == 3
    local = run_sweep(g, tmp_path / "l", progress=False)
    _identical(dist.dataset, local.dataset)


def test_killed_dask_worker_loses_nothing(tmp_path, loopback_cluster):
    """SIGKILL one worker process mid-sweep: Dask reruns its chunk elsewhere (the nanny
    restarts the worker) and the store ends complete and equal to an in-process run."""
    import threading

    from distributed import Client

    g = make_grid({"control.rho": [0.999, 0.9999], "network.d_max_s": [0.06, 0.07, 0.08, 0.09,
                                                                       0.1]},
                  BASE.with_overrides({"de.max_generations": 60}), {"chunk_size": 1,
                                                                    "bounds": False})
    with Client(loopback_cluster, timeout="30s") as c:
        c.wait_for_workers(2, timeout=60)
        pids = sorted(c.run(os.getpid).values())
    assert len(pids) == 2
    result = {}
    t = threading.Thread(target=lambda: result.update(run=run_sweep(
        g, tmp_path / "k", scheduler=loopback_cluster, progress=False)))
    t.start()
    chunks = tmp_path / "k" / "chunks"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (chunks.exists() and list(chunks.glob("c*.nc"))):
        time.sleep(0.02)
    n_before = len(list(chunks.glob("c*.nc")))
    os.kill(pids[0], signal.SIGKILL)
    t.join(timeout=300)
    assert not t.is_alive() and 1 <= n_before < 10
    run = result["run"]
    assert int(run.dataset.done.sum()) == 10 and run.computed_chunks == 10
    _identical(run.dataset, run_sweep(g, tmp_path / "ref", progress=False).dataset)


def test_cli_sweep_local_workers_and_exit_codes(tmp_path):
    from csc_analysis.cli import main

    out = tmp_path / "w"
    args = ["sweep", "--axis", "control.rho=0.999,0.9999", "--axis",
            "network.d_max_s=0.08:0.1:2", "--set", "de.max_generations=10", "--design",
            "lq_split", "--no-bounds", "--chunk-size", "2", "--out", str(out), "--json"]
    assert main([*args, "--workers", "2"]) == 0
    assert len(list((out / "chunks").glob("c*.nc"))) == 2
    bad = tmp_path / "bad"
    assert main(["sweep", "--axis", "control.nope=1", "--out", str(bad)]) == 2
    assert main(["sweep", "--axis", "control.rho=0.9,0.8,0.95", "--out", str(bad)]) == 2
    assert not bad.exists()
    snap = _snapshot(out)
    assert main(["sweep", "--axis", "control.rho=0.99", "--out", str(out)]) == 2
    assert _snapshot(out) == snap


def test_monte_carlo_summary_agrees_with_the_closed_form_loss(tmp_path):
    """The realised share of lost commands (Monte Carlo) against eps_c (Theorem 2), within
    4 standard errors."""
    g = make_grid({"network.d_max_s": [0.07, 0.1]}, BASE,
                  {"design": "lq_split", "bounds": False, "monte_carlo_trials": 60,
                   "monte_carlo_steps": 100})
    ds = run_sweep(g, tmp_path / "mc", progress=False).dataset
    se = ds["mc_loss_se"].values
    assert np.all(se > 0) and ds["mc_loss"].attrs["kind"] == "estimate"
    assert np.all(np.abs(ds["mc_loss"].values - ds["packet_loss"].values) < 4 * se)
    assert np.all(np.isfinite(ds["mc_cost"].values))


@pytest.mark.parametrize("axes_toml, axis", [
    ('"control.rhoo" = [0.99]', "control.rhoo"),
    ('"control.rho" = []', "control.rho"),
    ('"network.d_max_s" = [0.1, 0.06, 0.08]', "network.d_max_s"),
    ('"network.d_max_s" = {start = 0.06, stop = 0.1, num = 0}', "network.d_max_s"),
    ('"control.rho" = [0.999, 1.5]', "control.rho"),
    ('"sensing.bits" = [4, 0]', "sensing.bits"),
])
def test_cli_bad_grid_file_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, axes_toml,
                                                                  axis):
    """A grid file with an unknown, empty or non-monotone axis or a value outside its
    validated range: one line on stderr naming the axis, exit 2, no store created, and an
    existing store left byte for byte as it was."""
    from csc_analysis.cli import main

    grid = tmp_path / "grid.toml"
    grid.write_text(f'[sweep]\ndesign = "lq_split"\nbounds = false\n[axes]\n'
                    f'"sensing.bits" = [5]\n{axes_toml}\n'.replace(
                        '"sensing.bits" = [5]\n"sensing.bits"', '"sensing.bits"'))
    store = tmp_path / "store"
    assert main(["sweep", "--grid", str(grid), "--out", str(store)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and repr(axis) in err, err
    assert not store.exists()


def test_lower_bound_with_shared_splits_equals_the_per_point_bound():
    """The sweep computes the least-loss split once per scenario up to rho and re-solves
    one compiled relaxation; the per-point path (full optimal_split with its 1-D
    confirmation, p1_lower_bound on its own) must give the same bound at every point."""
    from csc_analysis.bounds.lower_bound import p1_lower_bound
    from csc_analysis.model.design import P1Problem
    from csc_analysis.sweep import compute

    scs = [BASE.with_overrides({"control.rho": rho, "sensing.bits": r})
           for rho, r in [(0.9999, 6), (0.999, 6), (0.9995, 6), (0.9999, 5), (0.99, 6)]]
    prob = P1Problem.from_scenarios(scs)
    compute._SPLITS.clear()
    shared = compute._lower_bound(prob, scs)
    assert len(compute._SPLITS) == 2  # r = 6 shared by four rho values, r = 5 alone
    assert shared[4] == np.inf  # rho = 0.99 is below Theorem 4's floor: certified infeasible
    for i in range(len(scs)):
        ref = p1_lower_bound(prob.instance(i))
        assert ref.split.confirmation.agrees
        if np.isfinite(ref.value):
            assert shared[i] == pytest.approx(ref.value, rel=1e-6)
        else:
            assert shared[i] == ref.value
