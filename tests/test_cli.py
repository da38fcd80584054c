"""Tests of the ``csc`` command line: ``csc evaluate``, ``csc derivations`` and the error
handling shared by every command (one line on stderr, exit status 2, no traceback)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from csc_analysis.cli import main
from csc_analysis.model import links, queues
from csc_analysis.scenario import save
from csc_analysis.scenario import table2 as preset_table2

REQUIRED = ("mu_u", "mu_d", "capacity_u", "capacity_d", "packet_loss", "mean_delay",
            "lambda_u", "lambda_max")


def run_json(capsys, argv):
    code = main(argv)
    out = capsys.readouterr()
    assert code == 0, out.err
    return json.loads(out.out)


def expected(sc, w_u, w_d, variant="derived"):
    """The communication model at one design, from the package's model functions."""
    up, down = sc.uplink.params, sc.downlink.params
    c_u = float(links.effective_capacity(w_u, up, variant))
    c_d = float(links.effective_capacity(w_d, down, variant))
    mu_u, mu_d = up.theta * c_u, down.theta * c_d
    d = sc.network.d_max_s
    return {"capacity_u": c_u, "capacity_d": c_d, "mu_u": mu_u, "mu_d": mu_d,
            "packet_loss": float(queues.packet_loss(mu_u, mu_d, d, variant)),
            "mean_delay": float(queues.mean_delivered_delay(mu_u, mu_d, d, variant)),
            "lambda_u": sc.sensing.bits / sc.plant.sample_time_s,
            "lambda_max": float(queues.arrival_rate_limit(w_u, w_d, up, down, sc.network.c_d,
                                                          variant))}


@pytest.mark.parametrize("variant", ["printed", "derived", "exact"])
def test_evaluate_json(capsys, variant):
    out = run_json(capsys, ["evaluate", "--json", "--w-u", "1e6", "--w-d", "5e5",
                            "--variant", variant])
    assert set(REQUIRED) <= set(out)
    exp = expected(preset_table2(), 1e6, 5e5, variant)
    for k in REQUIRED:
        assert out[k] == pytest.approx(exp[k], rel=1e-14), k
    # the known magnitudes at Table II (MODEL.md): C ~ 860 / 450 bit/s, mu ~ 17, eps ~ 0.5
    assert 850 < out["capacity_u"] < 870 and 440 < out["capacity_d"] < 455
    assert 0.4 < out["packet_loss"] < 0.6 and out["lambda_u"] == 60.0
    assert out["lambda_max"] == pytest.approx(out["capacity_u"], rel=1e-12)


def test_evaluate_defaults_and_table(capsys):
    out = run_json(capsys, ["evaluate", "--json"])
    assert out["w_u"] == pytest.approx(1e6) and out["w_d"] == pytest.approx(5e5)
    assert out["variant"] == "derived" and out["d_max"] == 0.1
    assert main(["evaluate"]) == 0
    text = capsys.readouterr().out
    for k in REQUIRED:
        assert k in text
    assert "bit/s" in text


def test_evaluate_scenario_file_and_repeated_set(tmp_path, capsys):
    sc = preset_table2().with_overrides({"network.d_max_s": 0.07, "uplink.snr_db": 25.0})
    path = tmp_path / "mine.toml"
    save(sc, path)
    out = run_json(capsys, ["evaluate", "--json", "--scenario", str(path), "--w-u", "9e5",
                            "--w-d", "6e5"])
    exp = expected(sc, 9e5, 6e5)
    for k in REQUIRED:
        assert out[k] == pytest.approx(exp[k], rel=1e-14), k
    out2 = run_json(capsys, ["evaluate", "--json", "--scenario", str(path), "--w-u", "9e5",
                             "--w-d", "6e5", "--set", "network.d_max_s=0.12",
                             "--set", "sensing.bits=5", "--set", "downlink.theta=0.03"])
    sc2 = sc.with_overrides({"network.d_max_s": 0.12, "sensing.bits": 5,
                             "downlink.theta": 0.03})
    exp2 = expected(sc2, 9e5, 6e5)
    for k in REQUIRED:
        assert out2[k] == pytest.approx(exp2[k], rel=1e-14), k
    assert out2["d_max"] == 0.12 and out2["lambda_u"] == 50.0


def test_evaluate_flags_override_scenario(capsys):
    out = run_json(capsys, ["evaluate", "--json", "--d-max", "0.2", "--r", "7"])
    assert out["d_max"] == 0.2 and out["bits"] == 7 and out["lambda_u"] == 70.0
    base = run_json(capsys, ["evaluate", "--json"])
    assert out["packet_loss"] < base["packet_loss"]


def _error(capsys, argv, match):
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith(f"csc {argv[0]}: error: ")
    assert match in lines[0], lines[0]


def test_cli_errors_are_one_line(tmp_path, capsys):
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text("[network\n")
    cases = [
        (["evaluate", "--set", "network.nosuch=1"], "unknown scenario field"),
        (["evaluate", "--set", "network.d_max_s"], "section.key=value"),
        (["evaluate", "--set", "control.rho=2"], "control.rho"),
        (["evaluate", "--set", "network.d_max_s=-0.1"], "network.d_max_s"),
        (["evaluate", "--scenario", str(bad_toml)], "not valid TOML"),
        (["evaluate", "--scenario", str(tmp_path / "nope.toml")], "cannot read"),
        (["evaluate", "--w-u", "-1"], "--w-u must lie in (0, 1e+12] Hz, got -1.0"),
        (["evaluate", "--w-u", "0"], "--w-u"),
        # the closed form asked for below its domain (auto answers there with the exact one)
        (["evaluate", "--w-d", "10", "--variant", "derived"], "theta*W/ln2 > 1"),
        (["evaluate", "--w-u", "nan"], "--w-u"),
        (["evaluate", "--variant", "approx"], "variant"),
        (["evaluate", "--d-max", "0"], "d_max_s"),
        (["evaluate", "--r", "0"], "sensing.bits"),
        (["evaluate", "--gain", "1,2"], "--gain"),
        (["derivations", "--module", "nosuch"], "--module"),
    ]
    for argv, match in cases:
        _error(capsys, argv, match)


def test_argparse_errors_exit_2(capsys):
    """Malformed option values are argparse's: usage plus one error line, exit 2."""
    for argv in (["evaluate", "--w-u", "wide"], ["evaluate", "--gain", "a,b,c"],
                 ["nosuchcommand"], []):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        assert "Traceback" not in capsys.readouterr().err


def test_derivations_command(capsys):
    code = main(["derivations", "--module", "theorem3_arrival_limit", "--json"])
    out = capsys.readouterr().out
    assert code == 0
    rows = json.loads(out)
    labels = {r["label"] for r in rows}
    assert {"lambdaIneq1", "lambdaIneq2", "DepRateUp", "EAleEC"} <= labels
    for r in rows:
        assert {"label", "verdict", "printed", "derived", "effect", "check"} <= set(r)
        assert r["check"] == "passed"
    assert next(r for r in rows if r["label"] == "lambdaIneq2")["verdict"] == "wrong"
    assert main(["derivations", "--module", "theorem3_arrival_limit", "--verbose"]) == 0
    text = capsys.readouterr().out
    assert "lambdaIneq2" in text and "0 failed" in text


def test_derivations_exit_status_on_failure(monkeypatch, capsys):
    import derivations.framework as fw

    real = fw.run_all

    def failing(modules=None):
        rows = real(["theorem3_arrival_limit"])
        rows[0] = {**rows[0], "check": "failed",
                   "checks": [{"name": "forced", "passed": False, "detail": "x"}]}
        return rows

    monkeypatch.setattr(fw, "run_all", failing)
    assert main(["derivations", "--module", "theorem3_arrival_limit"]) == 1
    assert "1 failed" in capsys.readouterr().out
    assert main(["derivations", "--module", "theorem3_arrival_limit", "--json"]) == 1
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["check"] == "failed"


def _csc() -> str:
    exe = Path(sys.executable).with_name("csc")
    if not exe.exists():
        pytest.fail(f"console script not installed next to {sys.executable}")
    return str(exe)


def test_console_script_subprocess(tmp_path):
    res = subprocess.run([_csc(), "evaluate", "--json", "--set", "network.d_max_s=0.08"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["d_max"] == 0.08 and np.isfinite(out["packet_loss"])
    res = subprocess.run([_csc(), "evaluate", "--set", "nosuch.field=1"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
