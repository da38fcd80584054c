"""The report's fleet section, rendered on its own (the lead wires it into build.py)."""

from __future__ import annotations

from csc_analysis.report.fleet import fleet_section
from csc_analysis.report.html import render
from csc_analysis.scenario import table2


def test_fleet_section_fast(tmp_path):
    s = fleet_section(table2(), tmp_path, fast=True, progress=False)
    assert s.available, s.missing
    assert len(s.figures) == 3
    for f in s.figures:
        assert (tmp_path / f.path).stat().st_size > 1000
    assert 0 <= s.data["gap"] < 0.05 and s.data["lower_bound"] <= s.data["total_cost"]
    page = render("t", [s], {"seconds": 0})
    assert "fleet" in page and "certified" in page
