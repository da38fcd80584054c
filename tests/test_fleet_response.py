"""The fleet's response passes (issue 21, item 4: a certified gap <= 1e-4 on small fleets
too): where a loop's dual best response sits off its allocation, a graded grid around the
response, and the allocation again.

References: the exact optima of the two- and three-loop fleets of
``tests/data/fleet_optima.json`` (``tests/known_optima.py``: a simplex grid and a local
search on V_i from the least loss and the modified Riccati equation, independent of
``fleet/``), with the passes forced (``response_gap = 0``) so that they run.
"""

from __future__ import annotations

import pytest
from known_optima import stored_fleets

from csc_analysis.fleet import SolveOptions, random_fleet, solve_fleet
from csc_analysis.report.fleet import FAST_LOOPS, SEED
from csc_analysis.scenario import table2

REF_TOL = 1e-9


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", ["two_loops", "three_loops"])
def test_forced_response_passes_keep_the_exact_optimum_bracketed(name):
    e = stored_fleets()["entries"][name]
    n, seed, per = e["random_fleet"]
    fleet = random_fleet(n, seed, bandwidth_per_loop_hz=per)
    forced = SolveOptions(variant="derived", response_gap=0.0)
    a = solve_fleet(fleet, baselines=False, options=forced).allocation
    j = e["optimum"]
    assert a.lower <= j * (1 + REF_TOL) and a.upper >= j * (1 - REF_TOL)
    assert a.upper <= j * (1 + 1e-4)


@pytest.mark.timeout(120)
def test_the_reports_small_fleet_is_certified_to_1e4():
    """The report's fast fleet (24 loops): one loop's dual response sat off its allocation
    and left the certified gap at 1.17e-4 after the graded pass; the response passes bring
    it under 1e-4 at the same allocation cost or better."""
    sc = table2()
    fleet = random_fleet(FAST_LOOPS, SEED, template=sc,
                         bandwidth_per_loop_hz=sc.network.total_bandwidth_hz)
    without = solve_fleet(fleet, baselines=False,
                          options=SolveOptions(response_passes=0)).allocation
    with_passes = solve_fleet(fleet, baselines=False).allocation
    assert without.gap > 1e-4  # the case the passes are for
    assert with_passes.gap <= 1e-4
    assert with_passes.upper <= without.upper * (1 + 1e-12)
    assert with_passes.lower >= without.lower


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", ["two_loops", "three_loops"])
def test_small_fleets_under_the_closed_form_are_certified_to_1e4(name):
    """With two or three loops one loop's step bound is the whole gap: the graded grid of a
    small fleet (``graded_total``) brings the two-loop fleet under the paper's closed form
    from 1.7e-4 to ~4e-5, the bracket still holding the exact optimum."""
    e = stored_fleets()["entries"][name]
    n, seed, per = e["random_fleet"]
    fleet = random_fleet(n, seed, bandwidth_per_loop_hz=per)
    a = solve_fleet(fleet, baselines=False, options=SolveOptions(variant="derived")).allocation
    j = e["optimum"]
    assert a.lower <= j * (1 + REF_TOL) and a.upper >= j * (1 - REF_TOL)
    assert a.gap <= 1e-4
