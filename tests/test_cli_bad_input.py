"""The command line under bad and extreme input (issue 21, items 9-14).

Whatever ``csc`` accepts is answered correctly or refused with one line on stderr naming the
flag (or the file and the loop), the allowed range and the value, exit status 2: never a
traceback, a hang, unbounded memory, non-JSON stdout under ``--json`` or a half-written
store. Each refusal below happens before any expensive work, so each case costs
milliseconds; the few answered cases use small time limits or stubs of the solvers.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from solver_doubles import misreporting_scip

from csc_analysis.cli import main

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Fleet files with one defect each, an existing plain file, and a binary file."""
    d = tmp_path_factory.mktemp("bad-input")
    (d / "binary.toml").write_bytes(b"\x00\xff\xfe\x00 not text")
    (d / "plain_file").write_text("x")
    (d / "w0.toml").write_text('[fleet]\ntotal_bandwidth_hz = 1e308\n[[loop]]\nname = "a"\n')
    (d / "near.toml").write_text(
        '[fleet]\ntotal_bandwidth_hz = 3e6\n[fleet.path_loss]\nexponent = 3.0\n'
        '[[loop]]\nname = "near"\ndistance_m = 1e-300\n[[loop]]\nname = "b"\n')
    (d / "loop_rho.toml").write_text(
        '[fleet]\ntotal_bandwidth_hz = 3e6\n[[loop]]\nname = "ok"\n'
        '[[loop]]\nname = "bad-rho"\ncontrol.rho = 2.0\n')
    return d


def _case(argv, *needles):
    return pytest.param(argv, needles, id=" ".join(argv)[:60])


# (argv with {d} for the fixture folder, substrings the one-line message must hold)
CASES = [
    # item 14: messages name what the user typed
    _case(["certify", "--time-limit", "inf"], "--time-limit", "finite", "inf"),
    _case(["certify", "--seed", "-1"], "--seed", ">= 0", "-1"),
    _case(["design", "--seed", "-1"], "--seed", ">= 0", "-1"),
    _case(["design", "--gain-branch", "-1"], "--gain-branch", ">= 0", "-1"),
    _case(["fleet", "--random", "3", "--seed", "-1"], "--seed", ">= 0", "-1"),
    _case(["report", "--out", "{d}/r1", "--loss-threshold", "1e308"], "--loss-threshold",
          "(0, 1)", "1e+308"),
    _case(["report", "--out", "{d}/r2", "--gap-threshold", "0"], "--gap-threshold", "(0, 1)"),
    _case(["sweep", "--axis", "control.rho=0.999", "--scheduler", "tcp://127.0.0.1:99999",
           "--out", "{d}/s1"], "--scheduler", "[1, 65535]", "99999"),
    _case(["fleet", "--random", "2", "--scheduler", "tcp://127.0.0.1:99999"], "--scheduler",
          "[1, 65535]", "99999"),
    _case(["sweep", "--axis", "control.rho=0.999", "--certify", "--certify-time-limit", "inf",
           "--out", "{d}/s2"], "--certify-time-limit", "inf"),
    # item 11: overflow and memory
    _case(["certify", "--d-max", "100", "--json"], "--d-max 100", "network.d_max_s",
          "(0, 63.8] s"),
    _case(["certify", "--d-max", "1000", "--json"], "--d-max 1000", "(0, 63.8] s"),
    _case(["certify", "--r", "1024", "--json"], "--r 1024", "[1, 511]"),
    _case(["certify", "--r", "99999999999999999999"], "--r", "[1, 511]",
          "99999999999999999999"),
    _case(["sweep", "--axis", "sensing.bits=1024", "--out", "{d}/s3"], "sensing.bits",
          "[1, 511]", "1024"),
    _case(["sweep", "--axis", "control.rho=0.9:0.99:100000000000", "--out", "{d}/s4"],
          "control.rho", "[1, 1,000,000]", "100,000,000,000"),
    _case(["sweep", "--axis", "control.rho=0.9:0.99:1000", "--axis",
           "network.d_max_s=0.05:0.1:1000", "--axis", "sensing.bits=4,5,6", "--out",
           "{d}/s5"], "at most 1,000,000 points", "3,000,000"),
    _case(["fleet", "--random", "100000000000"], "--random", "[1, 500,000]",
          "100,000,000,000"),
    _case(["report", "--out", "{d}/plain_file"], "--out", "plain_file", "not a directory"),
    _case(["report", "--out", "{d}/plain_file/sub"], "--out", "cannot be created"),
    _case(["sweep", "--axis", "control.rho=0.999", "--out", "{d}/plain_file"], "--out",
          "not a directory"),
    # items 10 and 12: extremes outside the model's float64 range are refused with it
    _case(["certify", "--d-max", "1e308"], "--d-max", "(0, 63.8] s", "1e+308"),
    _case(["certify", "--set", "network.total_bandwidth_hz=1e308", "--json"],
          "network.total_bandwidth_hz", "(0, 1e+12] Hz", "1e+308"),
    _case(["sweep", "--axis", "network.total_bandwidth_hz=1e308", "--certify", "--out",
           "{d}/s6"], "network.total_bandwidth_hz", "(0, 1e+12] Hz"),
    _case(["evaluate", "--set", "uplink.snr_db=9000"], "uplink.snr_db", "[-100, 200]"),
    _case(["evaluate", "--w-u", "1e308"], "--w-u", "(0, 1e+12] Hz", "1e+308"),
    _case(["evaluate", "--gain", "1e308,0,0"], "--gain", "[-1e+50, 1e+50]", "1e+308"),
    _case(["bound", "--loss", "0.5", "--rho", "1e308"], "--rho", "(0, 1000]", "1e+308"),
    _case(["fleet", "--fleet", "{d}/w0.toml"], "w0.toml", "fleet.total_bandwidth_hz",
          "(0, 1e+12] Hz", "1e+308"),
    _case(["fleet", "--fleet", "{d}/near.toml"], "near.toml", "loop 'near'", "distance_m",
          "1e-300"),
    # item 13: sweeps
    _case(["sweep", "--axis", "control.rho=0.999", "--axis", "control.rho=0.99", "--out",
           "{d}/s7"], "--axis control.rho", "twice"),
    _case(["sweep", "--axis", "network.d_max_s=0.1,1000", "--out", "{d}/s8"],
          "network.d_max_s", "(0, 63.8] s", "1000"),
    _case(["sweep", "--axis", "network.d_max_s=0.1,30", "--axis",
           "plant.sample_time_s=0.1,0.01", "--out", "{d}/s9"],  # a corner of two axes
          "network.d_max_s = 30.0, plant.sample_time_s = 0.01", "(0, 4.41] s"),
    _case(["sweep", "--axis", "control.rho=0.999", "--gain-branch", "4", "--no-bounds",
           "--out", "{d}/s10"], "--gain-branch 4", "--no-bounds"),
    # item 14: files
    _case(["fleet", "--fleet", "{d}/binary.toml"], "binary.toml", "UTF-8"),
    _case(["fleet", "--fleet", "{d}/loop_rho.toml"], "loop_rho.toml", "loop 'bad-rho'",
          "control.rho", "(0, 1]", "2.0"),
    _case(["certify", "--scenario", "{d}/binary.toml"], "binary.toml", "UTF-8"),
]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("argv, needles", CASES)
def test_refused_in_one_line_with_flag_range_and_value(argv, needles, files, capsys):
    argv = [a.replace("{d}", str(files)) for a in argv]
    rc = main(argv)
    out = capsys.readouterr()
    assert rc == 2, out.err
    assert out.out == ""
    assert out.err.count("\n") == 1 and out.err.startswith(f"csc {argv[0]}: error: ")
    for needle in needles:
        assert needle in out.err, (needle, out.err)
    # refused before anything was written: no store, no report folder
    for flag in ("--out",):
        if flag in argv:
            target = Path(argv[argv.index(flag) + 1])
            if target.name != "plain_file":
                assert not target.exists(), target


def test_overflow_or_memory_error_is_one_line(monkeypatch, capsys):
    """A value beyond what the checks foresaw still ends in one line and exit 2."""
    from csc_analysis.cli.commands import evaluate

    for exc in (OverflowError(34, "Numerical result out of range"), MemoryError()):
        def boom(args, exc=exc):
            raise exc

        monkeypatch.setattr(evaluate, "evaluate", boom)
        rc = main(["evaluate", "--json"])
        out = capsys.readouterr()
        assert rc == 2 and out.out == "" and out.err.count("\n") == 1
        assert type(exc).__name__ in out.err


def _noisy_evaluate(monkeypatch):
    """``csc evaluate`` made to print as a C solver does: printf (C stdio, buffered) and a
    raw write to file descriptor 1."""
    import ctypes
    import os

    from csc_analysis.cli.commands import evaluate

    real = evaluate.evaluate

    def noisy(args):
        ctypes.CDLL(None).printf(b"ERROR: could not determine problem status.\n")
        os.write(1, b"raw fd 1 write\n")
        return real(args)

    monkeypatch.setattr(evaluate, "evaluate", noisy)


def test_c_level_output_never_reaches_stdout(monkeypatch, capfd):
    """Item 10: C-level prints on file descriptor 1 during a command go to stderr; stdout
    is exactly the JSON (in-process, captured at the file-descriptor level)."""
    _noisy_evaluate(monkeypatch)
    assert main(["evaluate", "--json"]) == 0
    out, err = capfd.readouterr()
    assert json.loads(out)["variant"] == "derived"  # nothing but the JSON
    assert "could not determine problem status" in err and "raw fd 1 write" in err


@pytest.mark.timeout(30)
def test_stdout_guard_in_a_real_process(tmp_path):
    """The same where Python's sys.stdout is the process's descriptor 1 (a console run):
    a subprocess with nothing but the guard, so that it costs no package import."""
    script = ("import ctypes, os, sys\n"
              "from csc_analysis.fdio import stdout_for_python_only\n"
              "with stdout_for_python_only():\n"
              "    ctypes.CDLL(None).printf(b'C noise\\n')\n"
              "    os.write(1, b'fd noise\\n')\n"
              "    print('{\"ok\": true}')\n"
              "print('after')\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=25, cwd=ROOT, env={"PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == '{"ok": true}\nafter\n'
    assert "C noise" in proc.stderr and "fd noise" in proc.stderr


def test_quiet_c_output_silences_and_restores(capfd):
    import ctypes
    import os

    from csc_analysis.fdio import quiet_c_output

    with quiet_c_output():
        ctypes.CDLL(None).printf(b"inside\n")
        os.write(2, b"inside too\n")
    os.write(1, b"after\n")
    out, err = capfd.readouterr()
    assert "inside" not in out and "inside" not in err and "after" in out


# -- the certificate: the time limit, memory and its statuses ----------------------------

@pytest.mark.timeout(60)
def test_least_loss_bracket_at_tiny_d_max_is_bounded_and_valid():
    """Item 9: at D_c,max = 1e-6 s the loss is ~1 on the whole budget line; the
    refinement stays bounded (it allocated 353 million cells) and the bracket still holds
    against a brute force over 20,001 splits with the closed forms written out here."""
    from csc_analysis.bounds.bandwidth import least_loss_split
    from csc_analysis.bounds.loss_reduction import reachable_loss
    from csc_analysis.model.design import P1Problem
    from csc_analysis.scenario import table2

    sc = table2(network__d_max_s=1e-6)
    prob = P1Problem.from_scenario(sc)
    t0 = time.process_time()
    loss = reachable_loss(prob, split=least_loss_split(prob))
    cpu = time.process_time() - t0
    assert loss.status == "reachable"
    # memory is a few arrays of the cells: at most the first grid and 3 rounds of 4,096
    # refined cells x 64 (790,528 cells, ~6 MB per array; it was 353 million)
    assert loss.cells <= 4096 + 3 * 4096 * 64
    assert cpu < 20
    # brute force: derived Theorem 1 and the hypoexponential tail of Theorem 2
    w0, lam = sc.network.total_bandwidth_hz, sc.sensing.bits / sc.plant.sample_time_s
    w_u = np.linspace(0, w0, 20_001)[1:-1]

    def cap(w, link):
        sb, th = link.snr_linear * link.beta, link.theta
        a = th * w / np.log(2)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(a > 1, (np.log(sb) + np.log(a - 1)) / th - 1 / sb, -np.inf)

    c_u, c_d = cap(w_u, sc.uplink), cap(w0 - w_u, sc.downlink)
    mu_u, mu_d = sc.uplink.theta * c_u, sc.downlink.theta * c_d
    ok = (c_u >= lam) & (mu_u > 0) & (mu_d > 0)
    d = sc.network.d_max_s
    a, b = mu_u[ok] * d, mu_d[ok] * d
    # P(D_u + D_d > d) = (b e^-a - a e^-b) / (b - a), which cancels here (a, b ~ 1e-5);
    # its Taylor series 1 - ab/2 + ab(a + b)/6 - ab(a^2 + ab + b^2)/24 + ... is exact to
    # far below float64's resolution at these a, b
    assert a.max() < 1e-3 and b.max() < 1e-3
    eps = 1 - a * b / 2 + a * b * (a + b) / 6 - a * b * (a * a + a * b + b * b) / 24
    assert loss.eps_lower <= eps.min() + 1e-15
    assert loss.eps_lower <= loss.eps_min <= 1.0


def _open_loop_cost(sc):
    """J at K = 0 (every command lost, or no command): the prediction runs open loop,
    J = sum_{t<N} x_t'Q x_t + x_N' P_f x_N, P_f from scipy's DARE (independent of the
    package's control module)."""
    import scipy.linalg as sl

    from csc_analysis.model.design import P1Problem

    x = P1Problem.from_scenario(sc).estimate[0]
    a, b = sc.plant.a_tilde, sc.plant.b_tilde
    p_f = sl.solve_discrete_are(a, b, sc.weights.q, sc.weights.r)
    j = 0.0
    for _ in range(sc.control.horizon):
        j += x @ sc.weights.q @ x
        x = a @ x
    return j + x @ p_f @ x


@pytest.mark.timeout(60)
def test_time_limit_bounds_the_whole_certificate_at_tiny_d_max():
    """Item 9: --d-max 1e-300 --time-limit 1 ends in about 1 s (it hung), with a valid
    answer: at eps = 1 no command arrives and J* is the open-loop cost."""
    from csc_analysis.bounds.global_opt import certify_p1
    from csc_analysis.model.design import P1Problem
    from csc_analysis.scenario import table2

    sc = table2(network__d_max_s=1e-300)
    t0 = time.process_time()  # CPU time: wall time on a shared 2-core host is noise
    res = certify_p1(P1Problem.from_scenario(sc), time_limit_s=1.0, cross_check=False)
    cpu = time.process_time() - t0
    assert res.status in ("optimal", "time_limit")
    assert cpu < 1.0 + 3.0  # the limit, plus the fixed first grid and split (~1 s CPU)
    j_star = _open_loop_cost(sc)
    if res.verified:
        assert res.upper == pytest.approx(j_star, rel=1e-9)
    assert not res.lower > j_star * (1 + 1e-9)


def _patched_scip(monkeypatch, *, status=None, dual_factor=None):
    misreporting_scip(monkeypatch, status=status, dual_factor=dual_factor or 1.0)


@pytest.mark.timeout(90)
def test_certificate_status_follows_the_verified_bracket(monkeypatch):
    """Item 14: SCIP's time limit striking after the verified bracket met the gap is
    'optimal' (it said time_limit after 60 s); item 10: a dual bound above a verified
    design's cost is 'error' with no gap (it was a negative gap)."""
    from csc_analysis.bounds.global_opt import certify_p1
    from csc_analysis.model.design import P1Problem
    from csc_analysis.scenario import table2

    prob = P1Problem.from_scenario(table2())
    _patched_scip(monkeypatch, status="timelimit")
    res = certify_p1(prob, gap=0.05, time_limit_s=30, cross_check=False)
    assert res.status == "optimal" and res.gap <= 0.05 and res.lower <= res.upper
    assert "time limit" in res.reason
    _patched_scip(monkeypatch, dual_factor=10.0)
    res = certify_p1(prob, gap=0.05, time_limit_s=30, cross_check=False)
    assert res.status == "error" and res.lower > res.upper and np.isnan(res.gap)


# -- sweeps: the gap, and no store left by a failure -------------------------------------

@pytest.mark.timeout(90)
def test_sweep_gap_is_not_stored_for_infeasible_designs(monkeypatch):
    """Item 13: 'gap' only where the design is feasible (it was -0.278 at feasible = 0).
    The bounds are stubbed by a finite lower bound at every point; the DE is real."""
    from csc_analysis.scenario import table2
    from csc_analysis.sweep import compute, make_grid

    n = 2
    monkeypatch.setattr(compute, "_lower_bound", lambda prob, scs: np.full(len(scs), 1.0))
    monkeypatch.setattr(compute, "_certified", lambda prob, loss, rho: (
        np.full((len(rho), 2), np.nan), np.full((len(rho), 2), np.nan)))
    monkeypatch.setattr(compute, "_theorem4", lambda prob, g, loss, s: (
        np.full(len(s), np.nan), np.full(len(s), np.nan)))
    grid = make_grid({"control.rho": [0.99, 0.999]}, table2(de__max_generations=40),
                     {"chunk_size": n})
    ds = compute.compute_chunk(compute.ChunkTask(grid, 0, np.arange(n)))
    feasible = ds["feasible"].values > 0
    assert not feasible[0]  # rho = 0.99 admits no gain at Table II
    assert np.isnan(ds["gap"].values[~feasible]).all()
    cost = ds["cost"].values[feasible]
    np.testing.assert_allclose(ds["gap"].values[feasible], (cost - 1.0) / cost)


def test_failed_first_chunk_leaves_no_store(monkeypatch, tmp_path):
    """Item 13: a sweep that fails before its first chunk is written leaves nothing that a
    corrected rerun would refuse as 'a different grid'."""
    from csc_analysis.scenario import table2
    from csc_analysis.sweep import make_grid, runner
    from csc_analysis.sweep.store import SweepStore

    def fails(task):
        raise RuntimeError("a point failed")

    monkeypatch.setattr(runner, "compute_chunk", fails)
    store = tmp_path / "store"
    bad = make_grid({"control.rho": [0.99, 0.999]}, table2())
    with pytest.raises(RuntimeError):
        runner.run_sweep(bad, store)
    assert not store.exists()
    fixed = make_grid({"control.rho": [0.995, 0.999]}, table2())
    assert SweepStore.check(store, fixed) is None  # a new store: the rerun may start
