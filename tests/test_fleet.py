"""Fleet scenarios, the cost tables, infeasible fleets, identical loops, Dask and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from csc_analysis.bounds.bandwidth import optimal_split
from csc_analysis.bounds.loss_aware import loss_aware_gain
from csc_analysis.cli import main
from csc_analysis.fleet import load_fleet, random_fleet, save_fleet, solve_fleet
from csc_analysis.fleet.curves import LinkArrays, split_bracket
from csc_analysis.fleet.scenario import fleet_from_scenarios
from csc_analysis.fleet.solve import tables_for
from csc_analysis.model.design import P1Problem
from csc_analysis.scenario import table2

FLEET_TOML = """
name = "cell"
[fleet]
total_bandwidth_hz = 3e6
template = "table2"
[fleet.path_loss]
exponent = 3.0
reference_distance_m = 10.0
uplink_snr_db = 30.0
downlink_snr_db = 33.0
[[loop]]
name = "near"
distance_m = 20.0
[[loop]]
name = "far"
uplink.snr_db = 5.0
downlink.snr_db = 8.0
control.initial_state = [-50.0, 0.0, 0.0]
"""


def test_fleet_file_round_trip(tmp_path):
    p = tmp_path / "f.toml"
    p.write_text(FLEET_TOML + '[[loop]]\nname = "heavy"\nweights.r = [[2.0]]\n')
    f = load_fleet(p)
    assert len(f.templates) == 2 and list(f.group) == [0, 0, 1]   # own weights: own group
    assert f.names == ("near", "far", "heavy") and f.total_bandwidth_hz == 3e6
    assert f.snr_u_db[0] == pytest.approx(30.0 - 30.0 * np.log10(2.0))
    assert f.initial_state[1, 0] == -50.0
    save_fleet(f, tmp_path / "g.toml")
    g = load_fleet(tmp_path / "g.toml")
    for name in ("snr_u_db", "snr_d_db", "initial_state", "lambda_u", "d_max_s"):
        assert np.allclose(getattr(f, name), getattr(g, name))
    assert g.names == f.names and list(g.group) == [0, 0, 1]
    assert g.templates[1].weights.r[0, 0] == 2.0


@pytest.mark.parametrize("text, match", [
    ("[fleet]\ntotal_bandwidth_hz = 1e6\n", "at least one"),
    ("[fleet]\ntotal_bandwidth_hz = -1\n[[loop]]\n", "total_bandwidth_hz"),
    ("[fleet]\ntotal_bandwidth_hz = 1e6\n[fleet.path_loss]\nexponent = 3\n[[loop]]\n"
     "distance_m = -5\n", "distance_m must be > 0"),
    ("[fleet]\ntotal_bandwidth_hz = 1e6\n[[loop]]\nuplink.snr = 3\n", "unknown scenario field"),
    ("[fleet\n", "not valid TOML"),
])
def test_malformed_fleet_files(tmp_path, text, match):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ValueError, match=match):   # ScenarioError or InvalidArgumentError
        load_fleet(p)


def test_random_fleet_is_reproducible_and_checked():
    a, b = random_fleet(20, 7), random_fleet(20, 7)
    assert np.array_equal(a.distance_m, b.distance_m)
    assert not np.array_equal(a.distance_m, random_fleet(20, 8).distance_m)
    assert np.all((a.distance_m >= 5.0) & (a.distance_m <= 200.0))
    with pytest.raises(ValueError, match="positive integer"):
        random_fleet(0, 1)


def test_cost_table_brackets_the_riccati_iteration():
    sc = table2()
    tab = tables_for(random_fleet(1, 0), 512)[0]
    x0 = sc.control.initial_state
    for eps in (0.0, 0.2, 0.476, 0.8, 0.95):
        ref = loss_aware_gain(sc.plant.a_tilde, sc.plant.b_tilde, sc.weights.q, sc.weights.r,
                              eps)
        c = float(x0 @ ref.p @ x0)
        lo, hi = tab.bracket(x0[None], [eps], [eps])
        assert lo[0] <= c * (1 + 1e-9) and c <= hi[0] * (1 + 1e-9)
        elo, ehi, _ = tab.exact(x0[None], np.array([eps]))
        assert elo[0] <= c * (1 + 1e-9) and c <= ehi[0] * (1 + 1e-9)
        assert (ehi[0] - elo[0]) / c < 1e-6


def test_split_bracket_against_bounds_bandwidth():
    f = random_fleet(3, 4)
    la = LinkArrays.from_fleet(f)
    for i in range(3):
        sc = f.loop_scenario(i).with_overrides({"network.total_bandwidth_hz": 2e6})
        ref = optimal_split(P1Problem.from_scenario(sc), confirm=False, chernoff_points=0)
        sp = split_bracket(la.take([i]), np.array([2e6]))
        assert sp.eps_lo[0] <= ref.packet_loss * (1 + 1e-9)
        assert sp.eps_hi[0] <= ref.packet_loss * (1 + 1e-6)   # as good as the exact optimum


def test_identical_loops_get_equal_shares():
    sc = table2()
    f = fleet_from_scenarios([sc] * 4, 4e6)
    res = solve_fleet(f, baselines=False)
    assert np.allclose(res.w, 1e6, rtol=1e-9)
    assert np.allclose(res.cost, res.cost[0], rtol=1e-9)


def test_infeasible_fleet_names_the_loops_and_the_shortfall():
    f = random_fleet(5, 2, bandwidth_per_loop_hz=100.0)  # one loop needs >= 514 Hz alone
    res = solve_fleet(f, baselines=False)
    assert res.status == "infeasible"
    assert res.shortfall_hz == pytest.approx(np.sum(res.w_need) - f.total_bandwidth_hz)
    assert res.shortfall_hz > 0 and res.unserved
    # the unserved are the loops with the largest needs
    need = dict(zip(f.names, res.w_need, strict=True))
    served = [n for n in f.names if n not in res.unserved]
    assert min(need[n] for n in res.unserved) >= max(need[n] for n in served)
    # the served loops still share W_0, each at least its need, all stable
    ok = np.array([n in served for n in f.names])
    assert np.sum(res.w) <= f.total_bandwidth_hz * (1 + 1e-12)
    assert np.all(res.w[ok] >= res.w_need[ok] * (1 - 1e-12)) and np.all(res.stable[ok])
    assert np.all(res.w[~ok] == 0) and not res.stable[~ok].any()
    assert res.allocation.lower <= res.allocation.upper


def test_unstabilisable_loop_is_named():
    # A~ with eigenvalue 1.2: the critical loss is 1/1.2^2 = 0.694 (Elia's bound, exact for
    # one input); a loop at -10 dB cannot get its loss below that with the whole band
    sc = table2().with_overrides({"plant.a": [[2.0, 1.0, 0.0], [0.0, 0.0, 1.0],
                                              [0.0, 0.0, -8.0]]})
    far = sc.with_overrides({"uplink.snr_db": -10.0, "downlink.snr_db": -10.0})
    f = fleet_from_scenarios([sc, far], 3e6, names=["ok", "far"])
    res = solve_fleet(f, baselines=False)
    assert res.status == "infeasible" and res.unserved == ("far",)
    assert res.w_need[1] > f.total_bandwidth_hz and res.w_need[0] < f.total_bandwidth_hz


def test_local_dask_cluster_gives_the_in_process_result():
    from csc_analysis.fleet import SolveOptions

    f = random_fleet(4, 9)
    a = solve_fleet(f, baselines=False)                       # one chunk of 4
    two = SolveOptions(chunk=2)
    c = solve_fleet(f, baselines=False, options=two)           # two chunks: same numbers
    b = solve_fleet(f, baselines=False, workers=1, options=two)  # one worker process, 2 tasks
    assert b.executor.startswith("local Dask cluster")
    for r in (b, c):
        assert np.array_equal(a.w, r.w) and np.array_equal(a.cost, r.cost)
        assert a.allocation.lower == r.allocation.lower


def test_curves_do_not_depend_on_the_chunking():
    from csc_analysis.fleet.solve import curves_chunk

    f = random_fleet(130, 4)             # 130 loops: the grid's share cap binds
    tab = tables_for(f, 512)
    whole = curves_chunk(f, tab, 16, f.n_loops)
    parts = [curves_chunk(f.take(c), tab, 16, f.n_loops) for c in (range(0, 50), range(50, 130))]
    for name in ("w", "lo", "hi", "w_need"):
        assert np.array_equal(getattr(whole, name),
                              np.concatenate([getattr(p, name) for p in parts]))


def test_cli_json_keys(capsys):
    assert main(["fleet", "--random", "3", "--seed", "1", "--json", "--no-baselines"]) == 0
    out = json.loads(capsys.readouterr().out)
    for k in ("loops", "total_cost", "lower_bound", "gap", "status", "marginal_price",
              "marginal_price_bracket", "dual_price", "variant", "warnings", "allocation",
              "baselines", "seconds"):
        assert k in out
    assert out["loops"] == 3 and len(out["allocation"]) == 3
    assert set(out["allocation"][0]) == {"w_u", "w_d", "loss", "cost", "stable",
                                         "capacity_error"}
    assert out["lower_bound"] <= out["total_cost"]


def test_cli_infeasible_is_an_answer(tmp_path, capsys):
    p = tmp_path / "f.toml"
    p.write_text(FLEET_TOML.replace("3e6", "40"))   # floors (exact): near 11 Hz, far 48 Hz
    assert main(["fleet", "--fleet", str(p), "--json", "--no-baselines"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "infeasible" and out["shortfall_hz"] > 0 and "far" in out["unserved"]


@pytest.mark.parametrize("argv", [["fleet", "--random", "0"], ["fleet", "--random", "-2"],
                                  ["fleet", "--random", "2", "--cost", "nope"],
                                  ["fleet", "--random", "2", "--scheduler", "not an address"]])
def test_cli_bad_input_exits_2(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("csc fleet: error:")
