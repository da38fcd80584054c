"""``csc certify``: exactly the issue's JSON keys, a bracket that holds against the model, and
one-line errors with exit 2."""

from __future__ import annotations

import json

import pytest

from csc_analysis.cli import main
from csc_analysis.model.design import P1Problem, evaluate_design
from csc_analysis.scenario import preset

KEYS = {"status", "lower_bound", "upper_bound", "gap", "gain", "w_u", "w_d", "packet_loss",
        "seconds", "nodes", "solver", "verified", "de_cost", "de_gap"}


def _run(capsys, *argv):
    rc = main(["certify", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


@pytest.fixture(scope="module")
def table2_json():
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["certify", "--json", "--gap", "1e-4", "--time-limit", "30"])
    return rc, json.loads(buf.getvalue())


def test_certify_json_keys_and_bracket(table2_json):
    rc, out = table2_json
    assert rc == 0
    assert KEYS <= set(out)
    assert out["status"] == "optimal" and out["verified"] is True
    assert out["lower_bound"] <= out["upper_bound"] <= out["de_cost"] * (1 + 1e-9)
    assert out["gap"] == pytest.approx((out["upper_bound"] - out["lower_bound"])
                                       / out["upper_bound"])
    assert out["de_gap"] == pytest.approx((out["de_cost"] - out["lower_bound"])
                                          / out["de_cost"])
    assert 0 <= out["de_gap"] <= 1e-4
    # the reported design, re-evaluated by the model, is feasible and costs upper_bound
    prob = P1Problem.from_scenario(preset("table2"))
    ev = evaluate_design(prob, out["gain"], out["w_u"], out["w_d"])
    assert ev.feasible[0, 0]
    assert float(ev.cost[0, 0]) == pytest.approx(out["upper_bound"], rel=1e-12)
    assert float(ev.packet_loss[0, 0]) == pytest.approx(out["packet_loss"], rel=1e-12)
    assert out["solver"].startswith("SCIP") and out["nodes"] >= 0


def test_certify_infeasible_point(capsys):
    rc, text, _ = _run(capsys, "--rho", "0.99", "--json")
    out = json.loads(text)
    assert rc == 0 and out["status"] == "infeasible"
    assert out["gain"] is None and out["verified"] is False and out["de_cost"] is None
    # no bracket, so no gap (issue 21 item 14: it said 0.0)
    assert out["lower_bound"] is None and out["upper_bound"] is None and out["gap"] is None


def test_certify_table_output(capsys):
    rc, text, _ = _run(capsys, "--rho", "0.99")
    assert rc == 0 and "infeasible" in text and "tolerances" in text


@pytest.mark.parametrize("argv, name", [(["--gap", "0"], "--gap"), (["--gap", "1"], "--gap"),
                                        (["--time-limit", "0"], "--time-limit"),
                                        (["--variant", "bogus"], "variant")])
def test_certify_bad_input_one_line_exit_2(capsys, argv, name):
    rc, text, err = _run(capsys, *argv)
    assert rc == 2 and text == ""
    assert err.count("\n") == 1 and name in err


def test_gap_zero_rejected_before_any_work(capsys, monkeypatch):
    import csc_analysis.cli.commands.certify as cmd

    monkeypatch.setattr(cmd, "solve_p1", lambda *a, **k: (_ for _ in ()).throw(
        AssertionError("DE must not run on bad input")))
    rc, _, err = _run(capsys, "--gap", "-0.5")
    assert rc == 2 and "--gap" in err
