"""The sweep's optional certified bracket (``sweep.certify``): a valid bound at every point,
statuses that agree with what the point is, no bound where the solver gave none, the grid
options' bad input, and the same numbers on a local Dask cluster and after a resume.

References are independent of the certificate: the DE designs of the same chunk and of
other seeds (every verified design's cost is >= J*, so >= any lower bound), the model's
own re-evaluation of the certified upper end's design, and Theorem 4's gain-independent
floor for the point certified infeasible.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import xarray as xr
from conftest import crash_scip

from csc_analysis.bounds.global_opt import STATUSES
from csc_analysis.bounds.grid_certify import SOURCES
from csc_analysis.errors import InvalidArgumentError
from csc_analysis.model.design import P1Problem
from csc_analysis.scenario import table2
from csc_analysis.sweep import ChunkTask, compute_chunk, make_grid, run_sweep
from csc_analysis.sweep.compute import CERTIFY_VARIABLES, VARIABLES

BASE = table2().with_overrides({"de.max_generations": 25})
# rho = 0.995 at r = 6: Theorem 4's floor (~0.998) is above rho, P1 infeasible; the others
# feasible (r = 4 at rho = 0.995: Theorem 4 binds)
AXES = {"control.rho": [0.995, 0.999], "sensing.bits": [4, 6]}
CERT = {"bounds": False, "certify": True, "certify_gap": 1e-3, "certify_time_limit_s": 20.0}
OPTIMAL, INFEASIBLE, TIME_LIMIT, ERROR = (STATUSES.index(s) for s in
                                          ("optimal", "infeasible", "time_limit", "error"))


@pytest.fixture(scope="module")
def chunk():
    g = make_grid(AXES, BASE, CERT | {"chunk_size": 4})
    return g, compute_chunk(ChunkTask(g, 0, np.arange(4)))


def test_certified_lower_bound_is_a_valid_bound_with_consistent_statuses(chunk):
    from csc_analysis.model.convergence import gain_independent_rate_floor
    from csc_analysis.model.design import evaluate_designs
    from csc_analysis.optimize import solve_p1

    g, ds = chunk
    for v in CERTIFY_VARIABLES:
        assert v in VARIABLES and v in ds
    assert VARIABLES["certified_lower_bound"][1] == "bound"
    lo, up = ds["certified_lower_bound"].values, ds["certified_upper_bound"].values
    st, cost = ds["certified_status"].values, ds["cost"].values
    feas = ds["feasible"].values > 0
    for i in range(4):
        sc = g.scenario(i)
        if st[i] == INFEASIBLE:
            # independent: the floor at the least loss any split reaches exceeds rho, and DE
            # found nothing
            assert not feas[i] and lo[i] == np.inf and up[i] == np.inf
            assert np.isnan(ds["certified_gap"].values[i])
            prob = P1Problem.from_scenario(sc)
            floor = gain_independent_rate_floor(prob.estimate[0], _least_loss(sc),
                                                sc.plant.a_tilde, sc.plant.b_tilde,
                                                sc.weights.p)
            assert float(floor) > sc.control.rho
            continue
        assert st[i] == OPTIMAL, (i, st[i])
        assert np.isfinite(lo[i]) and lo[i] <= up[i] and (up[i] - lo[i]) / up[i] <= 1e-3
        assert lo[i] <= cost[i] * (1 + 1e-12) and feas[i]
        assert ds["certified_gap"].values[i] == pytest.approx((cost[i] - lo[i]) / cost[i])
        # every design DE finds with other seeds costs at least the certified lower bound
        prob = P1Problem.from_scenario(sc)
        for seed in (11, 12):
            de = solve_p1(prob, settings=sc.de, seed=seed)
            if de.feasible:
                ev = evaluate_designs(prob, np.asarray(de.gain)[None, None],
                                      np.array([[de.w_u]]), np.array([[de.w_d]]))
                assert bool(ev.feasible[0, 0]) and lo[i] <= float(ev.cost[0, 0])
    assert {int(s) for s in st} == {OPTIMAL, INFEASIBLE}
    # a certificate ran exactly where the source says so (the infeasible point: Theorem 4's
    # floor, once per line, no solver)
    direct = ds["certified_source"].values == SOURCES.index("direct")
    assert np.all(ds["certify_seconds"].values[direct] > 0)
    assert np.all(ds["certify_seconds"].values[~direct] == 0)
    assert ds["certified_source"].values[1] == SOURCES.index("analytic")


def _least_loss(sc) -> float:
    from csc_analysis.bounds.bandwidth import least_loss_split

    return float(least_loss_split(P1Problem.from_scenario(sc)).packet_loss)


def test_time_limit_keeps_a_valid_dual_bound():
    """At the Theorem 4-binding point with a gap no solver reaches (1e-9) in 2 s (the root
    takes ~0.3 s on a quiet machine; the margin is for a loaded one): the status says
    time_limit and the bound kept is still below the DE design's cost."""
    g = make_grid({"control.rho": [0.995], "sensing.bits": [4]}, BASE,
                  {"bounds": False, "certify": True, "certify_gap": 1e-9,
                   "certify_time_limit_s": 2.0})
    ds = compute_chunk(ChunkTask(g, 0, np.array([0])))
    assert int(ds["certified_status"].values[0]) == TIME_LIMIT
    lo, cost = float(ds["certified_lower_bound"].values[0]), float(ds["cost"].values[0])
    assert np.isfinite(lo) and 0 < lo <= cost
    assert lo <= float(ds["certified_upper_bound"].values[0])
    # a limit that strikes before the first relaxation: time_limit and no bound (SCIP's
    # -infinity is not passed on as a number)
    g = make_grid({"control.rho": [0.995], "sensing.bits": [4]}, BASE,
                  {"bounds": False, "certify": True, "certify_gap": 1e-9,
                   "certify_time_limit_s": 1e-6})
    ds = compute_chunk(ChunkTask(g, 0, np.array([0])))
    assert int(ds["certified_status"].values[0]) == TIME_LIMIT
    assert np.isnan(ds["certified_lower_bound"].values[0])
    assert np.isnan(ds["certified_gap"].values[0])


def test_missing_or_crashing_solver_gives_nan_and_the_error_status(monkeypatch):
    import csc_analysis.bounds.global_opt as go

    g = make_grid({"control.rho": [0.999]}, BASE, CERT)

    def missing():
        raise ImportError("No module named 'pyscipopt'")

    monkeypatch.setattr(go, "solver_version", missing)
    ds = compute_chunk(ChunkTask(g, 0, np.array([0])))
    assert int(ds["certified_status"].values[0]) == ERROR
    for v in ("certified_lower_bound", "certified_gap"):
        assert np.isnan(ds[v].values[0]), v
    assert np.isfinite(ds["cost"].values[0])  # the rest of the point is computed
    # the upper end needs no solver: the DE design, re-evaluated by the model
    assert ds["certified_upper_bound"].values[0] == pytest.approx(ds["cost"].values[0],
                                                                   rel=1e-12)
    monkeypatch.undo()

    crash_scip(monkeypatch)
    ds = compute_chunk(ChunkTask(g, 0, np.array([0])))
    assert int(ds["certified_status"].values[0]) == ERROR
    assert np.isnan(ds["certified_lower_bound"].values[0])
    assert np.isnan(ds["certified_gap"].values[0])
    # the warm start was verified before the crash: its cost is a valid upper end
    assert ds["certified_upper_bound"].values[0] <= ds["cost"].values[0] * (1 + 1e-12)


@pytest.mark.parametrize("options, match", [
    ({"certify": "yes"}, r"sweep\.certify must be true or false, got 'yes'"),
    ({"certify": True, "certify_gap": 0}, r"sweep\.certify_gap must lie in \(0, 1\), got 0"),
    ({"certify": True, "certify_gap": 1.0}, r"sweep\.certify_gap must lie in \(0, 1\), got 1"),
    ({"certify": True, "certify_gap": "1e-3"}, r"sweep\.certify_gap must be a number, got "
                                               r"'1e-3'"),
    ({"certify": True, "certify_time_limit_s": 0}, r"sweep\.certify_time_limit_s must be > 0 "
                                                   r"s, got 0"),
    ({"certify": True, "certify_time_limit_s": float("inf")},
     r"sweep\.certify_time_limit_s must be finite, got inf"),
    ({"certify_time_limit_s": True}, r"sweep\.certify_time_limit_s must be a number, got True"),
])
def test_bad_certify_options_are_one_clear_error(options, match):
    with pytest.raises(InvalidArgumentError, match=match):
        make_grid({"control.rho": [0.999]}, BASE, options)


def test_certify_options_from_toml_and_cli(tmp_path, capsys):
    from csc_analysis.cli import main
    from csc_analysis.cli.commands.sweep import add_arguments, build_grid
    from csc_analysis.sweep import load_grid

    f = tmp_path / "g.toml"
    f.write_text('[sweep]\ncertify = true\ncertify_gap = 0.01\ncertify_time_limit_s = 2\n'
                 '[axes]\n"control.rho" = [0.999]\n')
    g = load_grid(f)
    assert (g.options.certify, g.options.certify_gap, g.options.certify_time_limit_s) == \
        (True, 0.01, 2.0)
    import argparse

    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(["--axis", "control.rho=0.999", "--out", "x", "--certify",
                         "--certify-gap", "0.02", "--certify-time-limit", "3"])
    o = build_grid(args).options
    assert (o.certify, o.certify_gap, o.certify_time_limit_s) == (True, 0.02, 3.0)
    store = tmp_path / "ok"  # rho = 0.99 certified infeasible, 0.999 certified optimal
    assert main(["sweep", "--axis", "control.rho=0.99,0.999", "--out", str(store),
                 "--set", "de.max_generations=25", "--no-bounds", "--certify",
                 "--certify-gap", "0.01", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["certified"] == {"optimal": 1, "infeasible": 1, "time_limit": 0, "error": 0}
    for bad in (["--certify", "--certify-gap", "2"], ["--certify-gap", "0.1"],
                ["--solver", "gurobi"],
                ["--certify", "--certify-time-limit", "-1"]):
        out = tmp_path / "bad"
        assert main(["sweep", "--axis", "control.rho=0.999", "--out", str(out), *bad]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "certify" in err, err
        assert not out.exists()


def test_certify_off_keeps_the_grid_identity_and_on_changes_it():
    """Stores written before the option existed keep their fingerprint (the identity of a
    grid without certification is the old option set), and certification changes it."""
    off = make_grid(AXES, BASE)
    old = {k: getattr(off.options, k) for k in ("name", "chunk_size", "seed", "design",
                                                "optimizer", "bounds", "monte_carlo_trials",
                                                "monte_carlo_steps")}
    assert off.to_dict()["options"] == old
    assert make_grid(AXES, BASE, {"certify_gap": 0.5}).fingerprint() == off.fingerprint()
    on = make_grid(AXES, BASE, {"certify": True})
    assert on.fingerprint() != off.fingerprint()
    assert make_grid(AXES, BASE, {"certify": True, "certify_gap": 0.5}).fingerprint() != \
        on.fingerprint()


def test_on_a_local_dask_cluster_and_resumed_equals_in_process(tmp_path, chunk):
    """The certified variables from 2 local Dask workers (one chunk each), from a scheduler
    address, and from a store that was stopped after one chunk and resumed equal the
    in-process chunk.

    The scheduler's workers are 2 threads of this process behind a TCP scheduler: tasks and
    results still cross the wire serialised, as with any address, while the fresh worker
    processes (imports, per-process caches, SCIP in a new process) are the ``workers=2``
    run's; a second process cluster cost ~10 s of CPU for nothing more (test_sweep's
    loopback cluster covers an address with worker processes)."""
    import logging

    from distributed import LocalCluster

    g_ref, ref = chunk
    g = make_grid(AXES, BASE, CERT | {"chunk_size": 2})
    dist = run_sweep(g, tmp_path / "d", workers=2, progress=False)
    assert dist.executor == "local Dask cluster, 2 workers" and dist.computed_chunks == 2
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp://",
                      dashboard_address=":0", silence_logs=logging.ERROR) as cluster:
        assert cluster.scheduler_address.startswith("tcp://")
        sched = run_sweep(g, tmp_path / "s", scheduler=cluster.scheduler_address,
                          progress=False)
    assert sched.executor.startswith("Dask scheduler") and sched.computed_chunks == 2
    first = run_sweep(g, tmp_path / "r", progress=False, max_chunks=1)
    assert first.computed_chunks == 1 and int(first.dataset["done"].sum()) == 2
    resumed = run_sweep(g, tmp_path / "r", progress=False)
    assert resumed.computed_chunks == 1 and resumed.skipped_chunks == 1
    flat_ref = ref.drop_vars(list(g_ref.dims))
    for ds in (dist.dataset, sched.dataset, resumed.dataset):
        assert ds["certified_lower_bound"].attrs["kind"] == "bound"
        assert ds["certified_status"].attrs["flag_meanings"] == " ".join(STATUSES)
        for v in (*CERTIFY_VARIABLES, "cost"):
            if v != "certify_seconds":  # C order over the axes = point order
                np.testing.assert_allclose(ds[v].values.ravel(), flat_ref[v].values,
                                           rtol=1e-9, err_msg=v)
    xr.testing.assert_identical(dist.dataset.drop_vars(["compute_seconds", "certify_seconds"]),
                                resumed.dataset.drop_vars(["compute_seconds",
                                                           "certify_seconds"]))
