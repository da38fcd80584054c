"""The price update as a reduction over chunks kept on the workers (fleet/reduce.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from csc_analysis.fleet import SolveOptions, random_fleet, solve_fleet
from csc_analysis.fleet.allocate import dual_value, maximise_dual
from csc_analysis.fleet.distributed import Executor
from csc_analysis.fleet.reduce import (
    ChunkedCurves,
    chunk_dual,
    exact_partial,
    exact_total,
    prev_grid,
)
from csc_analysis.fleet.solve import _chunks, curves_chunk, tables_for


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exact_sum_is_fsum_whatever_the_chunking(seed):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(3000) * 10.0 ** rng.integers(-12, 12, 3000)
    x[:5] = [1e16, 1.0, -1e16, 3.0, 0.0]          # cancellation that np.sum gets wrong
    ref = math.fsum(x.tolist())                  # correctly rounded (Shewchuk)
    for cuts in ([], [1], [7, 1000, 1001, 2999], list(range(100, 3000, 100))):
        parts = [exact_partial(p) for p in np.split(x, cuts)]
        assert exact_total(parts) == ref
        assert exact_total(parts[::-1]) == ref
    assert exact_total([exact_partial([1.0, np.inf]), exact_partial([2.0])]) == np.inf
    assert exact_total([exact_partial(np.zeros(3))]) == 0.0


def _fleet_chunks(ex, fleet, tables, size):
    idx = _chunks(fleet.n_loops, size)
    handles = ex.keep(curves_chunk, [(fleet.take(c), tables, 12, fleet.n_loops) for c in idx])
    return ChunkedCurves(ex, handles, [c.size for c in idx])


def test_price_iterations_on_dask_are_reductions_equal_to_in_process():
    f = random_fleet(7, 3)
    tab = tables_for(f, 128)
    whole = curves_chunk(f, tab, 12, f.n_loops)
    lam = 0.9 * maximise_dual(whole, f.total_bandwidth_hz)[0]   # a price near the optimum
    assert lam > 0
    # independent reference: the per-loop minima of the step lower curve, summed by fsum
    val = whole.lo + lam * prev_grid(whole.w)
    k = np.argmin(val, axis=1)
    used = prev_grid(whole.w)[np.arange(7), k]
    ref = (math.fsum(val[np.arange(7), k].tolist()) - lam * f.total_bandwidth_hz,
           math.fsum(used.tolist()) - f.total_bandwidth_hz)
    local = ChunkedCurves.local(whole)
    assert dual_value(local, f.total_bandwidth_hz, lam) == ref
    with Executor(workers=2, processes=False) as ex:
        cc = _fleet_chunks(ex, f, tab, 3)           # chunks of 3, 3, 1 on the workers
        assert all(type(h).__name__ == "Future" for h in cc.handles)
        ex.gathered.clear()
        parts = cc.map(chunk_dual, lam)             # one price iteration, on the workers
        assert [len(p) for p in parts] == [2, 2, 2]  # two partials per chunk, no arrays
        assert dual_value(cc, f.total_bandwidth_hz, lam) == ref
        sent = ChunkedCurves(ex, ex.put([whole.take(c) for c in _chunks(7, 2)]), [2, 2, 2, 1])
        assert dual_value(sent, f.total_bandwidth_hz, lam) == ref   # curves made here, sent
        sent.release()
        ex.gathered.clear()
        res_dask = maximise_dual(cc, f.total_bandwidth_hz)
        # only the reductions (and the per-loop start slope) came back, never curves
        assert set(ex.gathered) == {"chunk_duals", "chunk_slope"}
        cc.release()
    res_local = maximise_dual(whole, f.total_bandwidth_hz)
    assert res_dask[0] == res_local[0] and res_dask[1] == res_local[1]
    assert np.array_equal(res_dask[2], res_local[2])


def test_solve_on_dask_gathers_the_curves_only_for_the_result():
    f = random_fleet(5, 11)
    opt = SolveOptions(chunk=2, points=16, loss_points=128, refine=((8, 1.25),))
    a = solve_fleet(f, baselines=False, options=opt)
    with Executor(workers=2, processes=False) as ex:
        b = solve_fleet(f, baselines=False, options=opt, _executor=ex)
        log = list(ex.gathered)
    assert np.array_equal(a.w, b.w) and np.array_equal(a.cost, b.cost)
    assert a.allocation.lower == b.allocation.lower
    assert np.array_equal(a.allocation.history, b.allocation.history)
    assert np.array_equal(a.curves.hi, b.curves.hi)
    # the curves and their refinements stay on the workers; whole curves come back once,
    # after the allocation (for the result), and once more only if the knapsack ran
    assert "curves_chunk" not in log and "refine_chunk" not in log
    assert log.count("chunk_whole") == 1 + ("knapsack" in b.allocation.extra)
    assert log[-3:] == ["chunk_whole", "design_chunk", "marginal_chunk"]
    assert log.count("chunk_duals") > 0 and len(b.allocation.history) > 0


def test_k_section_reaches_the_dual_maximum_of_a_dense_price_grid():
    """The dual g(lambda) = sum_i min_k [lo_ik + lambda w_{i,k-1}] - lambda W_0, evaluated
    directly on 4,001 prices around the answer: the k-section's best value is never below
    the grid's maximum (up to rounding), and equals plain bisection's (``probes=1``)."""
    f = random_fleet(7, 3)
    w0 = f.total_bandwidth_hz
    whole = curves_chunk(f, tables_for(f, 128), 12, f.n_loops)
    lam_k, g_k, hist_k = maximise_dual(whole, w0)
    lam_b, g_b, _ = maximise_dual(whole, w0, probes=1)
    wp = prev_grid(whole.w)
    lams = np.geomspace(lam_k / 4.0, lam_k * 4.0, 4001)
    grid = np.array([math.fsum(np.min(whole.lo + lam * wp, axis=1).tolist()) - lam * w0
                     for lam in lams])
    assert g_k >= grid.max() - 1e-9 * abs(grid.max())
    assert g_k == pytest.approx(g_b, rel=1e-9) and lam_k == pytest.approx(lam_b, rel=1e-6)
    assert np.all(hist_k[:, 1] <= g_k) and g_k in hist_k[:, 1]
