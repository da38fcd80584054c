"""The report: built end to end on small grids, checked in headless Chromium.

The findings are held against numbers recomputed here from the sweep store; the browser
check is held against a page with a known broken image and a known console error, so it
can fail.
"""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import numpy as np
import pytest

from csc_analysis.report import ReportGrids, build_report, caption
from csc_analysis.report.browser import check_in_browser, find_chromium
from csc_analysis.report.build import DEFAULT_EXTRA_SECTIONS
from csc_analysis.report.html import Section, esc, render
from csc_analysis.scenario import table2
from csc_analysis.sweep import open_sweep

# the module's ``report`` fixture builds the whole report (~35 s of CPU, 2-3 x that in wall
# time on a loaded machine) inside the setup of the first test that asks for it
pytestmark = pytest.mark.timeout(300)

GRIDS = ReportGrids(main={"control.rho": [0.99, 0.999], "network.d_max_s": [0.08, 0.1],
                          "sensing.bits": [5, 6]},
                    extra={"bandwidth_snr": {"network.total_bandwidth_hz": [1e6, 1.5e6],
                                             "uplink.snr_db": [25.0, 30.0]}},
                    # the certified sub-grid: rho = 0.99 certified infeasible, 0.999 optimal
                    certified={"control.rho": [0.99, 0.999], "network.d_max_s": [0.1],
                               "sensing.bits": [5, 6]})


@pytest.fixture(scope="module")
def report(tmp_path_factory, derivation_rows):
    out = tmp_path_factory.mktemp("report")
    sc = table2().with_overrides({"de.max_generations": 40})
    import derivations.framework as fw

    def run_all(modules=None):  # the session's run_all() rows (conftest), not a second run
        assert modules is None
        return copy.deepcopy(derivation_rows)

    from figure_doubles import stand_in

    from csc_analysis.experiments import outputs
    from csc_analysis.report import certified_grid

    drawn: list = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(fw, "run_all", run_all)
        # the rate experiment's 4-panel figure drawn for real, the other five by a stand-in
        # (a small valid PNG): ~9 s of CPU; notebook 01 (docs step) draws all six
        real = (("experiment_figure", "rate"),)  # test_experiments draws its baseline one
        mp.setattr(outputs, "experiment_figure", stand_in(outputs.experiment_figure, drawn, real))
        mp.setattr(outputs, "baseline_figure", stand_in(outputs.baseline_figure, drawn, real))
        # SCIP's limit is wall time: the fast mode's 2 s per sub-grid point (~0.5 s on a quiet
        # machine) ran out on a loaded one (status time_limit instead of optimal)
        mp.setattr(certified_grid, "TIME_LIMIT_FAST_S", 20.0)
        return build_report(out, scenario=sc, fast=True, grids=GRIDS,
                            extra_sections=[*DEFAULT_EXTRA_SECTIONS, _extra])


def _extra(ctx) -> Section:
    """An extra section through build_report's hook (as certification and fleets use it):
    it sees the main sweep and feeds the summary."""
    n = int(ctx.main["done"].sum())
    return Section("extra", "Extra section", (f"The hook saw {n} main-sweep points.",),
                   data={"headlines": [(f"The hook saw {n} main-sweep points.", "extra")]})


def test_certification_and_fleet_sections_hold_their_own_numbers(report):
    """The default extra sections: every bracket is ordered, every incumbent verified, the
    DE gap is (J_DE - lower) / J_DE of the recorded numbers, the fleet's dual bound is below
    its allocation's cost, and their figures are on disk."""
    sec = {s.id: s for s in report.sections}
    assert sec["certify"].available and sec["fleet"].available
    cert = json.loads((report.path.parent / "certify.json").read_text())
    assert cert
    for label, r in cert.items():
        if r["status"] == "infeasible":
            continue
        assert r["verified"] is True, label
        assert r["lower"] <= r["upper"] * (1 + 1e-9), label
        if r["de_gap"] is not None:
            assert r["de_gap"] == pytest.approx((r["de_cost"] - r["lower"]) / r["de_cost"])
            assert r["de_cost"] >= r["lower"] * (1 - 1e-9), label
        if r["gain_branch_lower_bound"] is not None:  # the maps' bound, below a verified J
            assert r["gain_branch_lower_bound"] <= r["upper"] * (1 + 1e-9), label
            assert r["gain_branch_gap"] == pytest.approx(
                (r["de_cost"] - r["gain_branch_lower_bound"]) / r["de_cost"])
    data = sec["fleet"].data
    assert data["lower_bound"] <= data["total_cost"] * (1 + 1e-12)
    for f in sec["fleet"].figures:
        assert (report.path.parent / f.path).stat().st_size > 0, f.path


def test_every_section_is_built_with_computed_findings(report):
    ids = [s.id for s in report.sections]
    assert ids == ["scenario", "errata", "reproduction", "maps", "bounds", "certify",
                   "stability", "fleet", "extra", "queues"]
    assert "<section id='extra'>" in report.path.read_text()
    for s in report.sections:
        if s.id == "extra":
            continue
        if s.available:
            assert 2 <= len(s.findings) <= 4, s.id
            assert all(re.search(r"\d", f) for f in s.findings), s.id  # numbers, not prose
        else:
            assert s.missing, s.id  # says why there is nothing to show
    page = report.path.read_text()
    for s in report.sections:
        if not s.available:
            assert f"Section not available: {s.missing}" in page


def test_report_json_is_standard_json(report):
    """report.json parses with a strict reader: no Infinity/NaN tokens (non-finite -> null)."""
    def refuse(token):
        raise AssertionError(f"non-standard JSON constant {token} in report.json")

    summary = json.loads((report.path.parent / "report.json").read_text(), parse_constant=refuse)
    assert [s["id"] for s in summary["sections"]] == [s.id for s in report.sections]


def test_map_findings_match_the_store(report):
    ds = open_sweep(report.path.parent / "sweeps" / "main")
    feas = ds["feasible"].values > 0.5
    unstable = int((feas & (ds["ms_rate"].values >= 1)).sum())
    maps = next(s for s in report.sections if s.id == "maps")
    assert f"DE found a feasible design at {int(feas.sum())} of {feas.size} grid points" \
        in maps.findings[0]
    assert maps.findings[2].startswith(f"{unstable} of {int(feas.sum())} feasible designs")
    # rho = 0.99 is below Theorem 4's gain-independent floor (~0.998) at X_0: never feasible
    assert not feas[0].any() and "rho = 0.99 no point is feasible" in maps.findings[0]


def test_every_figure_exists_and_has_a_kind_in_its_caption(report):
    out = report.path.parent
    page = report.path.read_text()
    srcs = re.findall(r"<img src='([^']+)'", page)
    figs = [f for s in report.sections for f in s.figures]
    assert len(srcs) == len(figs) >= 8
    for f in figs:
        assert (out / f.path).stat().st_size > 1000
        assert re.search(r"\b(exact|bound|estimate)s?\b", f.caption), f.caption


def test_caption_says_exact_bound_or_estimate(report):
    ds = open_sweep(report.path.parent / "sweeps" / "main")
    assert "exact" in caption(ds, "packet_loss")
    assert "a bound" in caption(ds, "cost")
    assert "crosses 0.5" in caption(ds, "packet_loss", 0.5)


def test_bounds_section_without_certified_rates_says_so(tmp_path):
    """No data is reported as such (here: a sweep run with bounds off), not drawn."""
    import xarray as xr

    from csc_analysis.report.sensitivity import bounds_section

    nan = np.full(3, np.nan)
    ds = xr.Dataset({"ms_rate": ("p", [0.9, 1.1, 0.99]), "best_rate_upper": ("p", nan),
                     "best_rate_lower": ("p", nan), "packet_loss": ("p", [0.1, 0.2, 0.3]),
                     "feasible": ("p", [1.0, 0.0, 1.0])})
    s = bounds_section(ds, tmp_path)
    assert not s.available and "no certified best rate" in s.missing
    assert f"Section not available: {esc(s.missing)}." in render("t", [s], {})


def test_report_opens_in_headless_chromium(report, tmp_path):
    assert find_chromium(), "chromium missing: scripts/test.sh installs it (apt-get)"
    shot = tmp_path / "report.png"
    res = check_in_browser(report.path, shot)
    assert res.console_errors == ()
    assert len(res.images) == len(re.findall(r"<img ", report.path.read_text()))
    assert res.broken_images == ()
    assert all(i["naturalWidth"] > 100 and i["naturalHeight"] > 100 for i in res.images)
    assert res.dom_check["broken"] == "0"
    data = shot.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert res.title.startswith("csc_analysis report")


def test_browser_check_catches_broken_images_and_console_errors(tmp_path):
    """Negative control: the same checker must see a missing image and a console error."""
    page = tmp_path / "bad.html"
    ok = Path(__file__)  # any existing non-image file: present but not decodable
    page.write_text(render("bad", [Section("x", "x", ("1 finding.",), "<p>x</p>")], {})
                    .replace("</body>", f"<img src='missing.png'><img src='{ok}'>"
                             "<script>console.error('boom 42')</script></body>"))
    res = check_in_browser(page, tmp_path / "bad.png")
    assert any("boom 42" in e for e in res.console_errors)
    assert len(res.broken_images) == 2
    assert res.dom_check["broken"] == "2"


def test_cli_report_bad_scheduler_is_exit_2(tmp_path, capsys):
    from csc_analysis.cli import main

    assert main(["report", "--out", str(tmp_path / "r"), "--fast", "--scheduler",
                 "nonsense"]) == 2
    assert "must be an address" in capsys.readouterr().err
    assert not np.any([p.suffix == ".html" for p in tmp_path.rglob("*")])


def test_summary_opens_the_page_with_linked_numbered_headlines(report):
    page = report.path.read_text()
    assert page.index("id='summary'") < page.index("<section id='scenario'")
    block = page[page.index("id='summary'"):page.index("</section>", page.index("id='summary'"))]
    items = re.findall(r"<li>(.*?)</li>", block)
    assert 5 <= len(items) <= 8 and len(items) == len(report.headlines)
    ids = set(re.findall(r"id='([^']+)'", page))
    for h, item in zip(report.headlines, items, strict=True):
        assert re.search(r"\d", h.text), h.text          # each carries its number
        assert h.evidence in ids, h.evidence             # ... and a link that resolves
        assert f"href='#{h.evidence}'" in item
    # the headline on feasibility is the store's count, not prose
    ds = open_sweep(report.path.parent / "sweeps" / "main")
    feas = ds["feasible"].values > 0.5
    assert any(f"at {int(feas.sum())} of {feas.size} points" in h.text for h in report.headlines)
    # the sections added through build_report's hook feed it too (the test's own "extra"
    # section comes ninth of nine and falls past the eighth headline)
    assert {"certify", "fleet"} <= {h.evidence.split("-")[0] for h in report.headlines}


def test_errata_table_is_collapsible_and_page_is_offline(report):
    page = report.path.read_text()
    start = page.index("<details id='errata-table'>")
    assert "<table" in page[start:page.index("</details>", start)]
    # offline: no resource is fetched from the network
    assert not re.search(r"(src|href)=['\"](https?:)?//", page)


def test_every_map_has_a_reading_computed_from_its_data(report):
    ds = open_sweep(report.path.parent / "sweeps" / "main")
    maps = next(s for s in report.sections if s.id == "maps")
    heat = list(maps.figures)
    assert all(f.reading for f in heat)
    page = report.path.read_text()
    assert page.count("<p class='reading'>") >= len(heat)
    feas = ds["feasible"].values > 0.5
    first = next(f for f in heat if f.path.endswith("feasible_rho_dmax.png"))
    assert first.reading.startswith(f"A feasible design exists at {int(feas.sum())} of "
                                    f"{feas.size} cells")
    ms = next(f for f in heat if f.path.endswith("msrate_rho_dmax.png"))
    vals = ds["ms_rate"].values[feas]
    if vals.size:
        assert f"ranges from {vals.min():.4g} to {vals.max():.4g}" in ms.reading
        assert f"below 1 at {int(np.sum(vals < 1))} of {vals.size} cells" in ms.reading


def test_infeasible_cells_are_masked_and_panels_share_one_scale(report):
    """The plotted arrays themselves: masked exactly at the infeasible cells, one norm."""
    from csc_analysis.report.maps import NO_FEASIBLE, MapSpec, heatmap

    ds = open_sweep(report.path.parent / "sweeps" / "main")
    spec = MapSpec("cost", "network.d_max_s", "control.rho", "sensing.bits", log=True)
    fig = heatmap(ds, spec)
    images = [ax.images[0] for ax in fig.axes if ax.images]
    assert len(images) == ds.sizes["sensing.bits"]
    for k, im in enumerate(images):
        arr = im.get_array()
        panel = ds.isel({"sensing.bits": k})
        infeasible = panel["feasible"].transpose("control.rho", "network.d_max_s").values < 0.5
        assert np.array_equal(np.ma.getmaskarray(arr) & infeasible, infeasible)
        cost = panel["cost"].transpose("control.rho", "network.d_max_s").values
        assert np.array_equal(np.ma.getmaskarray(arr), infeasible | ~np.isfinite(cost))
    norms = {(im.norm.vmin, im.norm.vmax) for im in images}
    assert len(norms) == 1                                    # one shared colour scale
    if (ds["feasible"].values < 0.5).any():
        labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
        assert NO_FEASIBLE in labels
    own = heatmap(ds, MapSpec("cost", "network.d_max_s", "control.rho", "sensing.bits",
                              shared_scale=False))
    assert "colour scale per panel" in own._suptitle.get_text()


def test_a_sections_own_headlines_come_with_their_anchors_and_priority():
    """data["headlines"] are taken as given (sentence, anchor); other sections give their
    first sentence, linked to the section; PRIORITY orders them; unavailable ones give none."""
    from csc_analysis.report.summary import headlines

    secs = [Section("scenario", "Scenario", ("Table II has 3 states. More text.",)),
            Section("hooked", "Hooked", ("ignored 1.",),
                    data={"headlines": [("Own headline 7.", "hooked-table")]}),
            Section("maps", "Maps", ("The maps show 3 cells.",)),
            Section("gone", "Gone", ("Never 9.",), available=False, missing="no data")]
    got = [(h.text, h.evidence) for h in headlines(secs)]
    assert got == [("The maps show 3 cells.", "maps"), ("Table II has 3 states.", "scenario"),
                   ("Own headline 7.", "hooked-table")]


def test_certified_subgrid_bracket_and_the_gap_maps_marks(report):
    """The certified sub-grid: ordered, verified brackets below every DE cost, statuses as
    the point is (rho = 0.99 lies below Theorem 4's floor), its reading and table on the
    page; the gap map marks exactly the sub-grid's certified cells (plotted marker data
    against the certified store, cell by cell), with a legend entry per kind of mark."""
    from csc_analysis.report.certified_grid import certified_marks
    from csc_analysis.report.maps import MARKS, UNMARKED, MapSpec, heatmap, marked_cells

    out = report.path.parent
    sec = next(s for s in report.sections if s.id == "certify")
    sub = sec.data["subgrid"]
    rec = json.loads((out / "certified_subgrid.json").read_text())["points"]
    assert len(rec) == sub["points"] == 4
    for r in rec:
        if r["coords"]["control.rho"] == 0.99:
            assert r["status"] == "infeasible" and r["de_cost"] is None
            continue
        assert r["status"] == "optimal" and r["lower"] <= r["upper"] * (1 + 1e-12)
        assert (r["upper"] - r["lower"]) / r["upper"] <= sub["gap"] == 1e-3
        assert r["lower"] <= r["de_cost"]
        assert r["de_gap"] == pytest.approx((r["de_cost"] - r["lower"]) / r["de_cost"])
        assert r["convex_gap"] >= r["de_gap"]  # never looser than the convex bound
    worst = max(r["de_gap"] for r in rec if r["de_gap"] is not None)
    assert f"at most {worst:.2e}" in sub["reading"] and sub["reading"] in sec.findings
    assert any(f"at most {worst:.2e} at every feasible point" in h.text
               for h in report.headlines)  # the summary's headline carries the worst gap
    page = report.path.read_text()
    assert "<details id='certify-subgrid-table'>" in page and "fig-certified_subgrid" in page
    summary = json.loads((out / "report.json").read_text())
    assert summary["sweeps"]["certified"]["points"] == 4

    main, cert = open_sweep(out / "sweeps" / "main"), open_sweep(out / "sweeps" / "certified")
    ds = main.assign(certified_mark=certified_marks(main, cert))
    fig = heatmap(ds, MapSpec("gap", "network.d_max_s", "control.rho", "sensing.bits",
                              marks="certified_mark"))
    rhos, dmaxs = list(main["control.rho"].values), list(main["network.d_max_s"].values)
    for status in ("optimal", "infeasible"):
        want = [sorted((float(dmaxs.index(r["coords"]["network.d_max_s"])),
                        float(rhos.index(r["coords"]["control.rho"])))
                       for r in rec if r["status"] == status
                       and r["coords"]["sensing.bits"] == b)
                for b in main["sensing.bits"].values]
        assert marked_cells(fig, status) == want, status
        assert any(want)
    labels = [t.get_text() for leg in fig.legends for t in leg.get_texts()]
    assert MARKS[0][4] in labels and MARKS[1][4] in labels and UNMARKED in labels
    gap_fig = next(f for s in report.sections for f in s.figures
                   if f.path.endswith("gap_rho_dmax.png"))
    assert "Of the 8 cells, 2 certified by the global solver" in gap_fig.reading
    assert "2 certified infeasible; the other 4 rest on the convex bound only" in \
        gap_fig.reading
    assert UNMARKED in gap_fig.caption


def test_certified_subgrid_axes_of_the_default_grids():
    """Every 4th rho and D_c,max counted back from the last (so the corner at the largest
    rho and D_c,max is in), every r: 5 x 5 x 5 of the full 20 x 20 x 5 grid."""
    from csc_analysis.report.build import default_grids
    from csc_analysis.report.certified_grid import subgrid_axes

    full = default_grids(False).main
    sub = subgrid_axes(full)
    assert [len(v) for v in sub.values()] == [5, 5, 5]
    for name in ("control.rho", "network.d_max_s"):
        assert sub[name] == [full[name][k] for k in (3, 7, 11, 15, 19)]
    assert sub["sensing.bits"] == full["sensing.bits"]
    assert [len(v) for v in subgrid_axes(default_grids(True).main).values()] == [1, 1, 3]


def test_stability_section_certifies_the_three_design_problems(report):
    """The section's verified designs, re-checked here: their exact rates recomputed from
    the gains (the 9 x 9 Kronecker operator), the mean-square design below rho, P1's
    optimum above 1 at Table II, and the bracket of what Theorem 4 costs from the two
    certified brackets."""
    from csc_analysis.bounds.mean_square import mean_square_rate
    from csc_analysis.model.design import P1Problem, evaluate_designs

    sec = {s.id: s for s in report.sections}["stability"]
    assert sec.available and sec.figures
    label = next(k for k in sec.data if k != "headlines")
    variants = sec.data[label]["variants"]
    assert set(variants) == {"theorem4", "mean_square", "both"}
    sc = table2()
    for st, v in variants.items():
        assert v["lower"] <= v["upper"]
        if v["gain"] is None:
            continue
        prob = P1Problem.from_scenario(sc.with_overrides({"control.stability": st}))
        k = np.asarray(v["gain"], float).reshape(1, 1, 1, 3)
        ev = evaluate_designs(prob, k, np.array([[v["w_u"]]]), np.array([[v["w_d"]]]))
        assert ev.feasible[0, 0] and ev.cost[0, 0] == pytest.approx(v["upper"], rel=1e-12)
        rate = mean_square_rate(prob.a_tilde, prob.b_tilde, k[0, 0], v["packet_loss"])
        assert rate == pytest.approx(v["mean_square_rate"], rel=1e-10)
    assert variants["theorem4"]["mean_square_rate"] > 1.0
    assert variants["mean_square"]["mean_square_rate"] <= sc.control.rho
    lo, hi = sec.data[label]["theorem4_cost"]
    t4, ms = variants["theorem4"], variants["mean_square"]
    assert lo == pytest.approx(t4["lower"] / ms["upper"] - 1) and lo <= hi and lo > 0
    assert (report.path.parent / sec.figures[0].path).stat().st_size > 10_000
