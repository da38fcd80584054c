"""Issue 21's fleet items: the exact capacity (against quadrature), the closed form's error
and its warning, a fleet at the edge of service (certified critical loss), the marginal
price against the shadow price of W_0 (re-solving at W_0 +- dW), the CLI's variant and the
one-way imports of fleet/."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import mpmath
import numpy as np
import pytest

from csc_analysis.bounds.mean_square import mean_square_rate
from csc_analysis.cli import main
from csc_analysis.fleet import SolveOptions, solve_fleet
from csc_analysis.fleet.costs import critical_loss
from csc_analysis.fleet.curves import (
    LinkArrays,
    _mu_exact,
    build_curves,
    capacity_error,
    min_total_bandwidth,
    split_loss,
)
from csc_analysis.fleet.scenario import fleet_from_scenarios
from csc_analysis.fleet.solve import tables_for
from csc_analysis.model.links import LinkParams, effective_capacity, snr_db_to_linear
from csc_analysis.model.queues import arrival_rate_limit, packet_loss
from csc_analysis.scenario import table2

#: small grids (the tests' cost; the facts tested do not depend on the grid sizes)
SMALL = dict(points=16, refine=((16, 1.25),), graded=(40, 1.0), loss_points=256)


def quad_capacity(w_hz, theta, snr_db, beta=1.0):
    """C = -ln E[(1 + SNR gamma^2)^(-a)] / theta, gamma^2 ~ Exp(mean beta), by mpmath
    quadrature at 30 digits (no special function of the package)."""
    mpmath.mp.dps = 30
    s = mpmath.mpf(10) ** (mpmath.mpf(snr_db) / 10) * beta
    a = mpmath.mpf(theta) * w_hz / mpmath.log(2)
    scale = 1 / (a * s)                     # where (1 + s g)^-a falls off

    def f(g):
        return mpmath.exp(-g - a * mpmath.log1p(s * g))

    pts = [0] + [scale * 10 ** k for k in range(0, 8)] + [mpmath.inf]
    return float(-mpmath.log(mpmath.quad(f, pts)) / theta)


def test_exact_fleet_capacity_against_quadrature_and_the_issue_numbers():
    # the issue's loop: -9 dB uplink, 3 MHz; derived C_u about 68 bit/s, exact about 465
    la = LinkArrays(np.array([0.02]), np.array([0.04]), snr_db_to_linear(np.array([-9.0])),
                    snr_db_to_linear(np.array([-6.0])), np.array([60.0]), np.array([0.1]),
                    np.array([0.1]), "exact")
    for w in (3e6, 2e4, 300.0):
        ref = quad_capacity(w, 0.02, -9.0)
        mu = _mu_exact(np.array([w]), la.theta_u, la.sb_u)[0]
        assert mu / 0.02 == pytest.approx(ref, rel=1e-9)
    c_exact = _mu_exact(np.array([3e6]), la.theta_u, la.sb_u)[0] / 0.02
    c_derived = float(effective_capacity(3e6, LinkParams(0.02, snr_db_to_linear(-9.0))))
    assert 460 < c_exact < 470 and 60 < c_derived < 75
    # the closed form's error at that split, as the fleet reports it
    err = capacity_error(la, np.array([3e6]), np.array([3e6]))[0]
    c_d_ex = quad_capacity(3e6, 0.04, -6.0)
    c_d_de = float(effective_capacity(3e6, LinkParams(0.04, snr_db_to_linear(-6.0))))
    ref_err = max(abs(c_derived - quad_capacity(3e6, 0.02, -9.0)) / quad_capacity(
        3e6, 0.02, -9.0), abs(c_d_de - c_d_ex) / c_d_ex)
    assert err == pytest.approx(ref_err, rel=1e-8)
    # the exact loss of a split is Theorem 2 at the exact rates (the model's public API)
    w, x = np.array([6e6]), np.array([2.5e6])
    up = LinkParams(0.02, snr_db_to_linear(-9.0))
    dn = LinkParams(0.04, snr_db_to_linear(-6.0))
    mu_u = 0.02 * float(effective_capacity(2.5e6, up, "exact"))
    mu_d = 0.04 * float(effective_capacity(3.5e6, dn, "exact"))
    assert float(arrival_rate_limit(2.5e6, 3.5e6, up, dn, 0.1, "exact")) >= 60.0
    assert split_loss(la, w, x)[0] == pytest.approx(float(packet_loss(mu_u, mu_d, 0.1)),
                                                    rel=1e-12)


def test_exact_least_need_is_a_certified_floor():
    """Just below the floor the exact capacity misses P1b's need; just above it meets it
    (quadrature). The downlink's need is made negligible (c_d = 1e-9) so the floor is the
    uplink's alone."""
    snr = np.array([-9.0, 10.0, 30.0])
    la = LinkArrays(np.full(3, 0.02), np.full(3, 0.04), snr_db_to_linear(snr),
                    snr_db_to_linear(snr + 3), np.full(3, 60.0), np.full(3, 1e-9),
                    np.full(3, 0.1), "exact")
    floor = min_total_bandwidth(la)
    for i, s in enumerate(snr):
        assert quad_capacity(floor[i] * (1 - 1e-7), 0.02, s) < 60.0
        assert quad_capacity(floor[i] * (1 + 1e-7), 0.02, s) >= 60.0


@pytest.fixture(scope="module")
def edge_fleet():
    """Issue 21 item 2: Table II loops at 10/13 dB and at 0/3 dB with D_c,max = 0.05 s and
    r = 8 bits (AGV: A~ has eigenvalues 1, 1, 0.2, so the critical loss is 1)."""
    sc = table2()
    near = sc.with_overrides({"uplink.snr_db": 10.0, "downlink.snr_db": 13.0})
    edge = sc.with_overrides({"uplink.snr_db": 0.0, "downlink.snr_db": 3.0,
                              "network.d_max_s": 0.05, "sensing.bits": 8})
    probe = fleet_from_scenarios([near, edge], 1e7, names=["near", "edge"])
    curves = build_curves(probe, tables_for(probe, SMALL["loss_points"]), points=2)
    return near, edge, curves


def reference_need(sc, lo, hi, top=1.0 - 1e-6):
    """Least W in [lo, hi] at which some split has an exact loss below ``top`` (public model
    API: a 2001-point grid of W_u, geometric bisection on W; the bracket's ends are
    checked, so the answer does not lean on the fleet's need)."""
    up, dn = sc.uplink.params, sc.downlink.params
    lam = sc.sensing.bits / sc.plant.sample_time_s

    def least(w):
        wu = np.linspace(0.0, w, 2003)[1:-1]
        wd = w - wu
        mu_u = service_rate_exact(wu, up)
        mu_d = service_rate_exact(wd, dn)
        ok = arrival_rate_limit(wu, wd, up, dn, sc.network.c_d, "exact") >= lam
        e = packet_loss(mu_u, mu_d, sc.network.d_max_s)
        return float(np.min(np.where(ok, e, np.inf)))

    assert least(lo) >= top > least(hi)
    for _ in range(24):
        mid = np.sqrt(lo * hi)
        lo, hi = (lo, mid) if least(mid) < top else (mid, hi)
    return hi


def service_rate_exact(w, link):
    return np.asarray(link.theta) * effective_capacity(w, link, "exact")


def test_critical_loss_is_analytic_for_one_input():
    sc = table2()
    eig = np.abs(np.linalg.eigvals(sc.plant.a_tilde)) ** 2
    ref = 1.0 / float(np.prod(eig[eig >= 1.0 - 1e-9]))      # Elia: 1 / prod |z|^2
    (lo, hi), src = critical_loss(sc.plant.a_tilde, sc.plant.b_tilde)
    assert lo == hi == pytest.approx(ref, rel=1e-9) and ref == pytest.approx(1.0, rel=1e-9)
    assert "analytic" in src
    a2 = np.diag([1.2, 0.5, -1.5])
    (lo, hi), _ = critical_loss(a2, np.ones((3, 1)))
    assert lo == hi == pytest.approx(1.0 / (1.44 * 2.25))


@pytest.mark.timeout(60)
def test_fleet_at_the_edge_of_service_is_served(edge_fleet):
    near, edge, curves = edge_fleet
    need = curves.w_need
    ref = reference_need(edge, 0.9 * need[1], 1.1 * need[1])
    # the least need is where the least loss falls below the critical loss 1 (not 0.99915)
    assert need[1] == pytest.approx(ref, rel=1e-3)
    w0 = float(np.sum(need)) + 2.0
    f = fleet_from_scenarios([near, edge], w0, names=["near", "edge"])
    res = solve_fleet(f, baselines=False, options=SolveOptions(**SMALL))
    assert res.status != "infeasible" and res.unserved == ()
    assert np.all(res.w >= need * (1 - 1e-6)) and np.sum(res.w) <= w0 * (1 + 1e-12)
    assert np.all(res.stable) and np.all(np.isfinite(res.cost))
    # the edge loop's design is mean-square stable at the loss its split gives
    t = f.templates[int(f.group[1])]
    x = np.array(res.w_u[1])
    la = LinkArrays.from_fleet(f, "exact").take([1])
    eps = split_loss(la, np.array([res.w[1]]), np.array([x]))[0]
    assert eps == pytest.approx(res.loss[1], rel=1e-9) and eps > 0.99
    # the design's gain (cost table's policy iteration), its rate computed independently
    tab = tables_for(f, SMALL["loss_points"])[int(f.group[1])]
    _, hi, k = tab.exact(f.initial_state[1:2], np.array([eps]))
    assert hi[0] == pytest.approx(res.cost[1], rel=1e-9)
    assert float(mean_square_rate(t.plant.a_tilde, t.plant.b_tilde, k[0], eps)) < 1.0


@pytest.mark.timeout(90)
def test_marginal_price_is_the_shadow_price():
    sc = table2()
    f = fleet_from_scenarios([sc.with_overrides({"uplink.snr_db": s, "downlink.snr_db": s + 3})
                              for s in (25.0, 8.0)], 2e6, names=["a", "b"])
    opt = SolveOptions(**SMALL)
    res = solve_fleet(f, baselines=False, options=opt)
    d = 2e-3 * f.total_bandwidth_hz
    tot = []
    for w0 in (f.total_bandwidth_hz - d, f.total_bandwidth_hz + d):
        g = fleet_from_scenarios([f.loop_scenario(i) for i in range(2)], w0, names=["a", "b"])
        tot.append(solve_fleet(g, baselines=False, options=opt).total_cost)
    shadow = (tot[0] - tot[1]) / (2 * d)      # -dV*/dW_0, by the envelope theorem
    assert res.marginal_price == pytest.approx(shadow, rel=1e-2)
    lo, hi = res.marginal_price_bracket
    assert lo <= hi and lo * (1 - 1e-2) <= shadow <= hi * (1 + 1e-2)
    # each loop's marginal cost is the shadow price (equal across served loops)
    assert np.allclose(res.marginal, shadow, rtol=2e-2)
    assert res.allocation.dual_price > 0    # the dual maximiser, under its own name


def test_warning_and_variant_on_the_command_line(tmp_path, capsys):
    p = tmp_path / "f.toml"
    p.write_text('[fleet]\ntotal_bandwidth_hz = 6e6\ntemplate = "table2"\n'
                 '[[loop]]\nname = "far"\nuplink.snr_db = -9.0\ndownlink.snr_db = -6.0\n'
                 '[[loop]]\nname = "near"\n')
    assert main(["fleet", "--fleet", str(p), "--json", "--no-baselines"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["variant"] == "exact" and len(out["warnings"]) == 1
    assert "far" in out["warnings"][0]
    errs = [a["capacity_error"] for a in out["allocation"]]
    assert errs[0] > 1e-3 > errs[1]           # 30 dB: the closed form is off by ~6e-5
    for k in ("marginal_price", "marginal_price_bracket", "dual_price"):
        assert k in out
    assert "price" not in out
    assert main(["fleet", "--random", "1", "--seed", "3", "--json", "--no-baselines",
                 "--variant", "derived"]) == 0     # one loop at 7 dB
    der = json.loads(capsys.readouterr().out)
    assert der["variant"] == "derived" and "--variant derived" in der["warnings"][0]
    assert main(["fleet", "--fleet", str(p), "--variant", "printed"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "variant" in err[0] and "printed" in err[0]


def test_fleet_imports_flow_one_way():
    """No circle among fleet/'s modules, counting imports inside functions too."""
    root = Path(__file__).resolve().parents[1] / "csc_analysis" / "fleet"
    graph = {}
    for p in root.glob("*.py"):
        deps = set()
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
                deps.add(node.module.split(".")[0])
        graph[p.stem] = deps & {q.stem for q in root.glob("*.py")}

    def reach(a, seen):
        for b in graph.get(a, ()):
            if b not in seen:
                seen.add(b)
                reach(b, seen)
        return seen

    circles = sorted(m for m in graph if m in reach(m, set()))
    assert circles == []


def test_compiled_capacity_equals_the_reference_bit_for_bit():
    """fleet.fastcap against model.special on its three regions (large order, continued
    fraction, power series; near-integer orders too). The sample holds an x = 1 point, so
    the reference's series uses the same number of terms as fastcap's (its companion)."""
    from csc_analysis.fleet.fastcap import log_attenuation
    from csc_analysis.model.special import log_rayleigh_attenuation

    rng = np.random.default_rng(5)
    a = 10 ** rng.uniform(-3, 6, 20000)
    x = 10 ** rng.uniform(-4, 1.5, 20000)
    a[:500] = np.rint(a[:500]) + 1.0
    x[0] = 1.0
    assert np.array_equal(log_attenuation(a, x), log_rayleigh_attenuation(a, x))
