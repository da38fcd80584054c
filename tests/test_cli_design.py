"""``csc design``: the command line is thin; its JSON must agree with the model."""

from __future__ import annotations

import json

import numpy as np
import pytest

from csc_analysis.cli import main
from csc_analysis.model.design import CONSTRAINTS, P1Problem, evaluate_design

KEYS = {"gain", "w_u", "w_d", "cost", "packet_loss", "feasible", "violated", "residuals",
        "generations", "evaluations", "stop_reason", "seconds",  # issue 4
        "lower_bound", "gap", "mean_square_rate"}  # issue 5


def _rate_by_kron(a, b, k, eps):
    """Spectral radius of eps A(x)A + (1-eps) Ac(x)Ac with np.kron (the second-moment
    recursion written out, independently of bounds.mean_square's einsum form)."""
    ac = a + b @ k
    t = eps * np.kron(a, a) + (1 - eps) * np.kron(ac, ac)
    return float(np.max(np.abs(np.linalg.eigvals(t))))


def _run(capsys, *argv):
    rc = main(["design", *argv])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_design_json_keys_and_consistency(capsys, table2):
    rc, out, _ = _run(capsys, "--json", "--set", "de.max_generations=30", "--seed", "2")
    assert rc == 0
    d = json.loads(out)
    assert KEYS <= set(d)
    assert d["generations"] <= 30 and d["seconds"] >= 0
    # the reported design, evaluated independently by the model
    ev = evaluate_design(P1Problem.from_scenario(table2), np.array(d["gain"]).reshape(1, 3),
                         d["w_u"], d["w_d"])
    assert d["feasible"] == bool(ev.feasible[0, 0])
    assert d["feasible"] == all(d["residuals"][c] <= 0 for c in CONSTRAINTS)
    assert np.isclose(d["cost"], ev.cost[0, 0], rtol=1e-12)
    assert (d["violated"] is None) == d["feasible"]
    k = np.array(d["gain"]).reshape(1, 3)
    rate = _rate_by_kron(table2.plant.a_tilde, table2.plant.b_tilde, k, d["packet_loss"])
    assert np.isclose(d["mean_square_rate"], rate, rtol=1e-9)
    assert d["stable"] == (d["mean_square_rate"] < 1)


#: J* at Table II, certified by SCIP (README: the DE design's J = 2.256e6 is within 4.6e-5
#: of it; csc certify --gap 1e-4): every valid lower bound is at most its upper end
J_STAR_TABLE2 = (2.2559985e6, 2.2561024e6)


def test_design_lower_bound_and_gap(capsys):
    # a feasible design (improved DE at Table II): the tightest bound computed is reported
    # and named (issue 21 item 5: the gain-branch bound by default, not the free-input one)
    rc, out, _ = _run(capsys, "--json", "--all-bounds", "--set", "de.max_generations=60",
                      "--seed", "1")
    assert rc == 0
    d = json.loads(out)
    assert d["feasible"] is True
    b = d["bounds"]
    assert set(b) == {"free_input", "gain_branch"}
    assert d["lower_bound_source"] == "gain_branch"
    assert d["lower_bound"] == max(v["value"] for v in b.values())
    assert d["lower_bound_status"] == b["gain_branch"]["status"]
    # both are lower bounds on the certified J*, the McCormick one within 5 % of it, the
    # free-input one 20-25 % below (README: 22.8 %)
    for v in b.values():
        assert 0.0 < v["value"] <= J_STAR_TABLE2[1]
        assert v["gap"] == pytest.approx((d["cost"] - v["value"]) / d["cost"], rel=1e-12)
    assert b["gain_branch"]["value"] >= 0.95 * J_STAR_TABLE2[0]
    assert 0.75 * J_STAR_TABLE2[0] <= b["free_input"]["value"] <= 0.8 * J_STAR_TABLE2[1]
    assert np.isclose(d["gap"], (d["cost"] - d["lower_bound"]) / d["cost"], rtol=1e-12)
    assert 0.0 <= d["gap"] < 0.05
    # without the gain branch the free-input bound is the tightest computed
    rc, out, _ = _run(capsys, "--json", "--gain-branch", "0", "--set",
                      "de.max_generations=60", "--seed", "1")
    d0 = json.loads(out)
    assert d0["lower_bound_source"] == "free_input" and "bounds" not in d0
    assert d0["lower_bound"] == pytest.approx(b["free_input"]["value"], rel=1e-9)


def test_design_infeasible_has_no_gap(capsys):
    # rho = 0.99 admits no gain (test_optimize): no gap is reported, and the relaxation
    # says so too (its value is +inf, printed as null) or is at most any cost
    rc, out, _ = _run(capsys, "--json", "--set", "de.max_generations=20", "--rho", "0.99")
    assert rc == 0
    d = json.loads(out)
    assert d["feasible"] is False and d["gap"] is None
    assert d["lower_bound_status"] in ("infeasible", "optimal")
    if d["lower_bound_status"] == "infeasible":
        assert d["lower_bound"] is None


def test_design_options_override_scenario(capsys):
    rc, out, _ = _run(capsys, "--json", "--set", "de.max_generations=20", "--rho", "0.99",
                      "--d-max", "0.08", "--r", "5", "--optimizer", "paper")
    assert rc == 0
    d = json.loads(out)
    assert (d["rho"], d["d_max"], d["bits"], d["optimizer"]) == (0.99, 0.08, 5, "paper")
    assert d["feasible"] is False and d["violated"] in CONSTRAINTS  # rho = 0.99: no gain works


def test_design_table_output_flags_infeasible(capsys):
    rc, out, _ = _run(capsys, "--set", "de.max_generations=20", "--rho", "0.99")
    assert rc == 0 and "NO FEASIBLE DESIGN" in out


def test_design_bad_input_exits_2(capsys):
    rc, _, err = _run(capsys, "--rho", "1.5")
    assert rc == 2 and "rho" in err


def test_design_engines(capsys):
    # both engines reach the same polished design; the reported numbers are the NumPy model's
    out = {}
    for engine in ("compiled", "numpy"):
        rc, text, _ = _run(capsys, "--json", "--engine", engine, "--seed", "3")
        assert rc == 0
        out[engine] = json.loads(text)
        assert out[engine]["engine"] == engine
    a, b = out["compiled"], out["numpy"]
    assert a["feasible"] and b["feasible"]
    assert abs(a["cost"] - b["cost"]) <= 1e-7 * b["cost"]
    # 'auto' takes the NumPy engine for the exact variant; 'compiled' refuses it in one line
    rc, text, _ = _run(capsys, "--json", "--variant", "exact", "--set", "de.max_generations=5")
    assert rc == 0 and json.loads(text)["engine"] == "numpy"
    rc, _, err = _run(capsys, "--engine", "compiled", "--variant", "exact")
    assert rc == 2 and "engine 'compiled'" in err and "'exact'" in err
    assert len(err.strip().splitlines()) == 1


def test_design_certify_adds_the_bracket(capsys):
    from tests.test_cli_certify import KEYS as CERT_KEYS

    rc, text, _ = _run(capsys, "--json", "--certify", "--certify-time-limit", "30")
    out = json.loads(text)
    assert rc == 0
    cert = out["certificate"]
    assert CERT_KEYS <= set(cert)
    assert cert["de_cost"] == out["cost"]
    assert cert["lower_bound"] <= out["cost"] and cert["status"] == "optimal"
    # the certified bound is the tightest computed, and reported as such (issue 21 item 5)
    assert out["lower_bound_source"] == "certified"
    assert out["lower_bound"] == cert["lower_bound"]
    assert out["gap"] == pytest.approx(cert["de_gap"], rel=1e-12)
    assert out["gap"] <= 1e-4


def test_design_certify_bad_gap_exit_2(capsys):
    rc, text, err = _run(capsys, "--certify", "--certify-gap", "2")
    assert rc == 2 and text == "" and "--certify-gap" in err and err.count("\n") == 1
