"""report.maps on small synthetic sweeps (no solver): the clipped colour scale and its
outlier marks, the outlined cells, the marks of a fully certified map, and readings that
keep only what is particular to each map. References are computed here from the arrays
(quantiles by hand, thresholds by comparison), never from the drawing code."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from csc_analysis.report.maps import (
    MapSpec,
    heatmap,
    marked_cells,
    outlined_cells,
    reading,
    robust_extent,
)

RHO, DMAX, BITS = "control.rho", "network.d_max_s", "sensing.bits"


def _ds(values, feasible=None, marks=None) -> xr.Dataset:
    v = np.asarray(values, float)  # (rho, dmax, bits)
    coords = {RHO: [0.99, 0.999, 0.9999][: v.shape[0]], DMAX: [0.06, 0.08, 0.1][: v.shape[1]],
              BITS: [4, 6][: v.shape[2]]}
    dims = (RHO, DMAX, BITS)
    feas = np.ones_like(v) if feasible is None else np.asarray(feasible, float)
    data = {"z": (dims, v, {"units": "1", "kind": "bound", "long_name": "z"}),
            "feasible": (dims, feas), "done": (dims, np.ones(v.shape, bool))}
    if marks is not None:
        data["mark"] = (dims, np.asarray(marks, float))
    return xr.Dataset(data, coords=coords)


def test_robust_extent_against_quantiles_by_hand():
    vals = np.array([1e6, 2e6, 2.1e6, 2.2e6, 2.5e6, 3e6, 3.7e10])
    t = np.log10(vals)
    q25, q75 = np.quantile(t, [0.25, 0.75])  # independent: the definition, in log10
    lo, hi = robust_extent(vals, log=True)
    assert hi == pytest.approx(10 ** (q75 + 3 * (q75 - q25)))
    assert lo == pytest.approx(vals.min())  # the lower fence lies below the minimum
    assert hi < 3.7e10  # the 3.7e10 cell is outside


def test_clipped_scale_marks_the_outlier_and_says_so():
    v = np.full((3, 3, 2), 2.0e6)
    v += np.arange(v.size).reshape(v.shape) * 1e4
    v[2, 0, 1] = 3.7e10  # the r = 6 cell that stretched the shared scale
    ds = _ds(v)
    spec = MapSpec("z", DMAX, RHO, BITS, log=True, clip_outliers=True)
    fig = heatmap(ds, spec)
    norms = {(im.norm.vmin, im.norm.vmax) for ax in fig.axes for im in ax.images}
    assert len(norms) == 1
    vmax = norms.pop()[1]
    rest = np.delete(v.ravel(), np.argmax(v))
    assert rest.max() <= vmax < 3.7e10  # every other cell is on the scale, the outlier not
    assert marked_cells(fig, "outlier") == [[], [(0.0, 2.0)]]  # (x = dmax 0, y = rho 2)
    text = reading(ds, spec)
    assert "1 cell(s) outside it are marked (largest 3.7e+10)" in text
    assert "feasible design exists" not in text  # no shared preamble


def test_outlined_cells_are_exactly_those_above_the_level_and_marks_filtered():
    g = np.full((3, 3, 1), 1e-4)
    g[1, 2, 0], g[0, 1, 0] = 0.05, 0.011
    feas = np.ones_like(g)
    feas[2, 2, 0] = 0  # masked: never outlined
    g[2, 2, 0] = 0.5
    marks = np.zeros_like(g)
    marks[0, 0, 0] = 2   # time limit: drawn
    marks[1, 1, 0] = 1   # infeasible: not among the codes drawn
    ds = _ds(g, feas, marks)
    spec = MapSpec("z", DMAX, RHO, BITS, log=True, outline_above=0.01, marks="mark",
                   mark_codes=(2, 3), unmarked="unmarked: certified optimal")
    fig = heatmap(ds, spec)
    assert outlined_cells(fig) == [[(1.0, 0.0), (2.0, 1.0)]]
    assert marked_cells(fig, "time_limit") == [[(0.0, 0.0)]]
    assert marked_cells(fig, "infeasible") == [[]]
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert "unmarked: certified optimal" in labels and "outlined: above 0.01" in labels
    assert "2 cells above 0.01 (outlined)" in reading(ds, spec)
