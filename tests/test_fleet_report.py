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
    # the summary's fleet headline: a result against the best baseline, and the unstable
    # loops of each baseline (the P1 design's count is the one in the section's findings)
    (head, anchor), = s.data["headlines"]
    assert anchor == "fleet-table" and "fleet-table" in s.body
    assert "less than the best baseline" in head and "(of 24)" in head
    p1 = next(f for f in s.findings if "The paper's P1 design" in f)
    p1 = p1[p1.index("The paper's P1 design"):]
    assert f"at an equal share {p1.split(' leaves ')[1].split(' of ')[0]} (of 24)" in head
    assert any("--variant derived" in f and "% more than this allocation" in f
               for f in s.findings)
