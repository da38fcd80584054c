"""The capacity variant ``auto`` (issue 21, item 1): Theorem 1's derived closed form where it
is within 1e-3 of the exact capacity, the exact capacity elsewhere, with the closed form's
error reported and warned about.

References are mpmath evaluations of the exact effective capacity
``-(1/theta) ln(x e^x E_a(x))`` and of the closed form written out here, never the
package's own output.
"""

from __future__ import annotations

import json
import math

import mpmath
import numpy as np
import pytest

from csc_analysis.cli import main
from csc_analysis.errors import InvalidArgumentError
from csc_analysis.model.links import (
    CLOSED_FORM_TOLERANCE,
    LinkParams,
    closed_form_error,
    design_capacity_error,
    scenario_variant,
)
from csc_analysis.scenario import table2
from csc_analysis.sweep.grid import make_grid

mpmath.mp.dps = 40


def _exact(w, theta, snr_db, beta=1.0):
    snr = mpmath.mpf(10) ** (mpmath.mpf(snr_db) / 10)
    a, x = mpmath.mpf(theta) * w / mpmath.log(2), 1 / (snr * beta)
    return -mpmath.log(x * mpmath.exp(x) * mpmath.expint(a, x)) / theta


def _derived(w, theta, snr_db, beta=1.0):
    snr = mpmath.mpf(10) ** (mpmath.mpf(snr_db) / 10)
    a, x = mpmath.mpf(theta) * w / mpmath.log(2), 1 / (snr * beta)
    return (mpmath.log(snr * beta * (a - 1)) - x) / theta


def _ref_error(w, theta, snr_db, beta=1.0):
    return float(abs(_derived(w, theta, snr_db, beta) / _exact(w, theta, snr_db, beta) - 1))


@pytest.mark.parametrize("snr_db,w", [(30.0, 7.5e5), (20.0, 1e4), (3.0, 1e6), (-9.0, 3e6)])
def test_closed_form_error_against_mpmath(snr_db, w):
    link = LinkParams(theta=0.02, snr_linear=10 ** (snr_db / 10))
    got = float(closed_form_error(w, link))
    assert math.isclose(got, _ref_error(w, 0.02, snr_db), rel_tol=1e-7)
    assert float(closed_form_error(w, link, "exact")) == 0.0


def test_closed_form_error_is_infinite_outside_the_closed_forms_domain():
    link = LinkParams(theta=0.02, snr_linear=1e3)
    w = 0.5 * math.log(2) / 0.02  # theta W / ln 2 = 0.5 <= 1: no closed form
    assert np.isinf(closed_form_error(w, link))


def test_table2_keeps_the_derived_closed_form():
    c = scenario_variant(table2())
    ref = max(_ref_error(7.5e5, 0.02, 30.0), _ref_error(7.5e5, 0.04, 33.0))
    assert c.variant == "derived" and c.requested == "auto" and c.warning is None
    assert math.isclose(c.closed_form_error, ref, rel_tol=1e-7)


def test_the_issues_far_loop_takes_the_exact_capacity():
    sc = table2(**{"uplink.snr_db": -9.0, "downlink.snr_db": -6.0})
    c = scenario_variant(sc)
    assert c.variant == "exact" and "exact capacity is used" in c.warning
    kept = scenario_variant(sc, "derived")  # asked for: kept, and warned about
    assert kept.variant == "derived" and "as asked" in kept.warning
    assert scenario_variant(sc, "exact").warning is None


def test_the_decision_is_taken_at_the_even_split_against_the_tolerance():
    """At 20 dB the derived form's error at W_0/2 is e (mpmath); a tolerance just above e
    keeps the closed form, one just below switches to exact. (A check at W_0 instead of
    W_0/2 gives a smaller error and fails the second assertion.)"""
    sc = table2(**{"uplink.snr_db": 20.0, "downlink.snr_db": 33.0})
    e = _ref_error(7.5e5, 0.02, 20.0)
    assert 1e-4 < e < 1e-2
    assert scenario_variant(sc, tolerance=e * (1 + 1e-6)).variant == "derived"
    assert scenario_variant(sc, tolerance=e * (1 - 1e-6)).variant == "exact"
    assert CLOSED_FORM_TOLERANCE == 1e-3


def test_design_capacity_error_is_the_worse_link():
    scs = [table2(), table2(**{"downlink.snr_db": 0.0})]
    got = design_capacity_error(scs, [1e6, 1e6], [5e5, 5e5])
    ref0 = max(_ref_error(1e6, 0.02, 30.0), _ref_error(5e5, 0.04, 33.0))
    ref1 = max(_ref_error(1e6, 0.02, 30.0), _ref_error(5e5, 0.04, 0.0))
    np.testing.assert_allclose(got, [ref0, ref1], rtol=1e-7)


def test_an_unknown_variant_is_named():
    with pytest.raises(InvalidArgumentError, match="variant"):
        scenario_variant(table2(), "closed")
    with pytest.raises(InvalidArgumentError, match=r"sweep\.variant"):
        make_grid({"control.rho": [0.99]}, options={"variant": "closed"})


def test_cli_evaluate_at_the_issues_point(capsys):
    """The issue's command: C_u is the exact capacity (465 bit/s, not the closed form's
    68), the warning goes to stderr and stdout stays JSON."""
    rc = main(["evaluate", "--set", "uplink.snr_db=-9", "--set", "downlink.snr_db=-6",
               "--w-u", "3e6", "--w-d", "3e6", "--json"])
    out = capsys.readouterr()
    assert rc == 0
    d = json.loads(out.out)
    assert d["variant"] == "exact" and d["variant_requested"] == "auto"
    assert math.isclose(d["capacity_u"], float(_exact(3e6, 0.02, -9.0)), rel_tol=1e-10)
    assert math.isclose(d["capacity_d"], float(_exact(3e6, 0.04, -6.0)), rel_tol=1e-10)
    assert d["closed_form_error"] > 0.5
    assert "warning" in out.err and "exact capacity is used" in out.err


def test_cli_evaluate_table2_is_the_papers_closed_form(capsys):
    rc = main(["evaluate", "--w-u", "1e6", "--w-d", "5e5", "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["variant"] == "derived"
    assert math.isclose(d["capacity_u"], float(_derived(1e6, 0.02, 30.0)), rel_tol=1e-10)


def test_sweep_over_snr_uses_one_variant_and_reports_the_error(tmp_path, capsys):
    """A grid with a low-SNR point runs on the exact capacity at every point (one model
    per map), and each design's closed-form error is stored; the grid's identity holds
    the resolved variant (so a Table II grid under auto is the same grid as under
    derived, as stores written before the option were)."""
    out = tmp_path / "s"
    rc = main(["sweep", "--axis", "uplink.snr_db=-9,30", "--axis", "control.rho=0.999",
               "--set", "de.max_generations=5", "--no-bounds", "--out", str(out), "--json"])
    cap = capsys.readouterr()
    assert rc == 0
    d = json.loads(cap.out)
    assert d["variant"] == "exact" and "exact capacity is used" in cap.err
    from csc_analysis.sweep.store import open_sweep

    ds = open_sweep(out)
    err = ds["capacity_error"].values.ravel()
    w_u, w_d = ds["w_u"].values.ravel(), ds["w_d"].values.ravel()
    snr = ds["uplink.snr_db"].values
    for i, s in enumerate(np.broadcast_to(snr[:, None], (2, 1)).ravel()):
        ref = max(_ref_error(float(w_u[i]), 0.02, float(s)), _ref_error(float(w_d[i]), 0.04, 33.0))
        assert math.isclose(err[i], ref, rel_tol=1e-6)
    assert d["closed_form_error_at_designs_max"] == pytest.approx(err.max(), rel=1e-12)
    base = {"control.rho": [0.999, 0.9999]}
    auto, derived = make_grid(base), make_grid(base, options={"variant": "derived"})
    exact = make_grid(base, options={"variant": "exact"})
    assert auto.fingerprint() == derived.fingerprint() != exact.fingerprint()


def test_auto_answers_below_the_closed_forms_domain(capsys):
    """W_d = 10 Hz is outside the closed form (theta W / ln 2 < 1): ``--variant derived``
    refuses it (tests/test_cli.py), ``auto`` answers with the exact capacity."""
    rc = main(["evaluate", "--w-d", "10", "--json"])
    out = capsys.readouterr()
    d = json.loads(out.out)
    assert rc == 0 and d["variant"] == "exact" and d["closed_form_error"] is None
    assert math.isclose(d["capacity_d"], float(_exact(10.0, 0.04, 33.0)), rel_tol=1e-10)
