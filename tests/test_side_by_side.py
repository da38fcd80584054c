"""experiments.side_by_side (designs simulated together, against their floors) and its figure,
report.convergence.

References: the floor of each design is held against the scalar closed form of
``tests/test_simulate_floor.py`` only through simulate.floor (tested there); here the run's own
pieces are checked against independent computations: the loss at the split from Theorems 1-2
(LoopDesign.from_bandwidth), a direct simulation of one design under the same draws (common
random numbers), the per-trial tail averages recomputed from it, and the convergence measures
on curves whose answer is known in closed form.
"""

from __future__ import annotations

import numpy as np
import pytest

from csc_analysis.bounds.loss_aware import loss_aware_gain
from csc_analysis.errors import DimensionError, InvalidArgumentError
from csc_analysis.experiments.side_by_side import (
    FAST,
    FULL,
    DesignSpec,
    default_options,
    first_within,
    fitted_rate,
    simulate_side_by_side,
)
from csc_analysis.report.convergence import side_by_side_caption, side_by_side_figure
from csc_analysis.simulate.closed_loop import (
    Draws,
    LoopDesign,
    SimulationOptions,
    simulate_closed_loop,
)
from csc_analysis.simulate.floor import floor_of_loop

SPLIT = (792_938.16, 707_061.84)  # a budget-line split at Table II [Hz]
OPT = SimulationOptions(trials=40, steps=250, seed=5)


@pytest.fixture(scope="module")
def designs(table2):
    loop = LoopDesign.from_bandwidth(table2, np.zeros((1, 3)), *SPLIT)
    eps = float(loop.packet_loss)
    pl, w = table2.plant, table2.weights
    k = loss_aware_gain(pl.a_tilde, pl.b_tilde, w.q, w.r, eps).gain
    unstable = np.array([[0.15, -0.05, -0.10]])  # a small gain: r(T_K) > 1 at this loss
    return [DesignSpec("loss_aware", k, *SPLIT, eps), ("half", 0.5 * k, *SPLIT, eps),
            {"name": "small", "gain": unstable, "w_u": SPLIT[0], "w_d": SPLIT[1],
             "loss": eps}]


@pytest.fixture(scope="module")
def result(table2, designs):
    return simulate_side_by_side(table2, designs, OPT)


@pytest.mark.timeout(60)
def test_runs_match_a_direct_simulation(table2, designs, result):
    assert [r.spec.name for r in result.runs] == ["loss_aware", "half", "small"]
    r = result["half"]
    loop = LoopDesign.from_bandwidth(table2, 0.5 * designs[0].gain, *SPLIT)
    draws = Draws.generate(OPT.seed, OPT.trials, OPT.steps)
    run = simulate_closed_loop(table2, loop, OPT, draws=draws)
    np.testing.assert_allclose(r.state_distance.mean, run.state_distance.mean(axis=0),
                               rtol=1e-12)
    np.testing.assert_allclose(r.accumulated_cost.mean,
                               run.accumulated_cost("delivered").mean(axis=0), rtol=1e-12)
    tail = run.state_distance[:, result.tail_start:].mean(axis=1)
    assert r.tail_mean == pytest.approx(tail.mean(), rel=1e-12)
    assert r.tail_std_error == pytest.approx(tail.std(ddof=1) / np.sqrt(OPT.trials), rel=1e-12)
    assert result.tail_start == int(0.8 * (OPT.steps + 1))
    assert r.floor == pytest.approx(float(floor_of_loop(table2, loop).state_distance), rel=1e-12)
    assert r.model_state_distance.shape == (OPT.steps + 1,)
    assert r.model_accumulated_cost.shape == (OPT.steps,)
    assert r.kind == "estimate" and result.kind == "estimate"


def test_convergence_fields(result):
    for name in ("loss_aware", "half"):
        r = result[name]
        assert r.converges and r.rate < 1.0 and np.isfinite(r.floor)
        assert r.settle_step is not None and 0 < r.settle_step < OPT.steps
        assert r.model_settle_step is not None
        assert abs(r.state_distance.mean[r.settle_step] - r.tail_mean) <= 0.1 * r.tail_mean
        assert 0.5 < r.fitted_rate < 1.0 and 0.5 < r.model_fitted_rate < 1.0
    bad = result["small"]
    assert not bad.converges and bad.rate > 1.0 and bad.floor == np.inf
    assert "not mean-square stable" in bad.floor_reason
    assert bad.settle_step is None and bad.model_settle_step is None
    assert np.isnan(bad.tail_over_floor)
    d = bad.to_dict()
    assert d["name"] == "small" and d["floor"] == np.inf and d["settle_step"] is None


def test_measures_on_known_curves():
    t = np.arange(300)
    curve = 1e6 * 0.9**t + 1.0
    # first t with |curve - 1| <= 0.1: 1e6 0.9^t <= 0.1, t >= log(1e-7)/log(0.9)
    assert first_within(curve, 1.0, 0.1) == int(np.ceil(np.log(1e-7) / np.log(0.9)))
    assert first_within(curve, 1e-3, 0.1) is None
    assert first_within(curve, np.inf, 0.1) is None
    # the excess over the level is exactly geometric: the fit returns its ratio
    assert fitted_rate(curve, 1.0) == pytest.approx(0.9, rel=1e-12)
    # an initial rise (the AGV's first steps) is left out: the window starts at the peak
    rise = np.where(t < 5, 1e6 * 1.2**t, 1e6 * 1.2**5 * 0.8 ** (t - 5)) + 2.0
    assert fitted_rate(rise, 2.0) == pytest.approx(0.8, rel=1e-12)
    assert fitted_rate(2.0 * 1.01**t, np.inf) == pytest.approx(1.01, rel=1e-12)
    assert np.isnan(fitted_rate(np.ones(5), 1.0))


def test_figure_and_caption(result, tmp_path):
    path = tmp_path / "side_by_side.png"
    fig = side_by_side_figure(result, path)
    assert path.is_file() and path.stat().st_size > 10_000
    assert len(fig.axes) == 2
    # per design a mean and a model curve, and a floor line per converging design
    assert len(fig.axes[0].lines) == 3 * 2 + 2
    cap = side_by_side_caption(result)
    for name in ("loss_aware", "half", "small"):
        assert f"{name}:" in cap
    assert "small: does not converge" in cap
    assert f"{OPT.trials} trials x {OPT.steps} steps" in cap
    assert "table2 (rho = 0.999, D_c,max = 0.1 s, r = 6)" in cap
    assert "fitted rate" in cap and "floor" in cap


def test_default_options(monkeypatch):
    monkeypatch.setenv("CSC_FAST", "1")
    assert default_options() is FAST
    monkeypatch.setenv("CSC_FAST", "0")
    assert default_options() is FULL
    assert (FULL.trials, FULL.steps) == (500, 1000)
    assert default_options(fast=True) is FAST


def test_bad_input(table2, designs):
    one = designs[:1]
    small = SimulationOptions(trials=2, steps=5)
    with pytest.raises(InvalidArgumentError, match="at least one design"):
        simulate_side_by_side(table2, [], small)
    with pytest.raises(InvalidArgumentError, match="distinct"):
        simulate_side_by_side(table2, [designs[0], designs[0]], small)
    with pytest.raises(InvalidArgumentError, match="loss must be the loss at"):
        simulate_side_by_side(table2, [("x", designs[0].gain, *SPLIT, 0.2)], small)
    with pytest.raises(DimensionError, match="design 'x': gain"):
        simulate_side_by_side(table2, [("x", np.zeros((2, 3)), *SPLIT, 0.2)], small)
    with pytest.raises(InvalidArgumentError, match="w_u must be > 0"):
        DesignSpec("x", designs[0].gain, -1.0, 1.0, 0.1)
    with pytest.raises(InvalidArgumentError, match="name"):
        DesignSpec("", designs[0].gain, 1.0, 1.0, 0.1)
    with pytest.raises(InvalidArgumentError, match="tail_fraction"):
        simulate_side_by_side(table2, one, small, tail_fraction=1.0)
    with pytest.raises(InvalidArgumentError, match="tolerance"):
        simulate_side_by_side(table2, one, small, tolerance=0.0)
    with pytest.raises(InvalidArgumentError, match="trials must be >= 2"):
        simulate_side_by_side(table2, one, SimulationOptions(trials=1, steps=5))
    with pytest.raises(InvalidArgumentError, match="each design"):
        simulate_side_by_side(table2, ["x"], small)
    with pytest.raises(InvalidArgumentError, match="quantize must be True"):
        simulate_side_by_side(table2, one, SimulationOptions(trials=2, steps=5, quantize=False))


def test_design_from_a_solver_result(designs):
    from types import SimpleNamespace

    d = designs[0]
    res = SimpleNamespace(gain=d.gain, w_u=d.w_u, w_d=d.w_d, packet_loss=d.loss,
                          status="optimal")
    spec = DesignSpec.from_result("mean_square", res)
    assert spec.name == "mean_square" and spec.loss == d.loss
    np.testing.assert_array_equal(spec.gain, d.gain)
    none = SimpleNamespace(gain=None, w_u=None, w_d=None, packet_loss=None,
                           status="infeasible", reason="rho unreachable")
    with pytest.raises(InvalidArgumentError, match=r"infeasible.*rho unreachable"):
        DesignSpec.from_result("both", none)
