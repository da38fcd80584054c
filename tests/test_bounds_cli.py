"""``csc bound``: keys, values checked against analytic answers, and error exit status."""

from __future__ import annotations

import json

import numpy as np
import pytest

from csc_analysis.cli import main


def test_bound_json(capsys):
    assert main(["bound", "--loss", "0.48", "--rho", "0.999", "--gain", "2.11,3.36,0.45",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("best_rate", "best_gain", "rate_interval", "certificate_verified", "max_loss",
                "max_loss_interval", "gain_rate", "theorem4_bound", "theorem4_bound_printed"):
        assert key in out
    lo, hi = out["rate_interval"]
    assert lo <= np.sqrt(0.48) * (1 + 1e-9) <= hi * (1 + 1e-9)  # Elia (2005), single input
    lo, hi = out["max_loss_interval"]
    assert lo <= 0.999**2 <= hi * (1 + 1e-12)
    assert out["certificate_verified"] is True
    assert out["theorem4_bound_printed"] > out["theorem4_bound"] > out["gain_rate"]
    # the exact rate of the given gain: second-moment operator written out with np.kron
    from csc_analysis.scenario import table2

    pl = table2().plant
    a, ac = pl.a_tilde, pl.a_tilde + pl.b_tilde @ np.array([[2.11, 3.36, 0.45]])
    t = 0.48 * np.kron(a, a) + 0.52 * np.kron(ac, ac)
    assert out["gain_rate"] == pytest.approx(np.max(np.abs(np.linalg.eigvals(t))), rel=1e-9)


def test_bound_without_rho_or_gain_has_only_the_rate_keys(capsys):
    assert main(["bound", "--loss", "0.3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"best_rate", "best_gain", "rate_interval", "certificate_verified"} <= set(out)
    assert not {"max_loss", "gain_rate", "theorem4_bound"} & set(out)


def test_bound_table_and_errors(capsys):
    assert main(["bound", "--loss", "0.2"]) == 0
    assert "best_rate" in capsys.readouterr().out
    assert main(["bound", "--loss", "1.5"]) == 2
    assert "--loss must lie in [0, 1]" in capsys.readouterr().err
    assert main(["bound", "--loss", "0.2", "--gain", "1,2"]) == 2
    assert "--gain: expected m*n = 3 entries for this plant but found 2" in \
        capsys.readouterr().err


def test_bad_rho(capsys):
    assert main(["bound", "--loss", "0.2", "--rho", "-1"]) == 2
    assert "--rho must lie in (0, 1000], got -1.0" in capsys.readouterr().err


@pytest.mark.parametrize("tol", ["3", "1e308", "1", "0", "-1", "nan", "inf"])
def test_tolerance_outside_the_open_unit_interval_is_refused(capsys, tol):
    """A bisection tolerance of 1 or more is met before any work; 0 never: both refused."""
    assert main(["bound", "--loss", "0.2", "--tol", tol, "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("csc bound: error: --tol must ")
    assert ("lie in (0, 1)" in err[0]) or ("finite" in err[0])
