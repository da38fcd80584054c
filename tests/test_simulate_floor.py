"""simulate.floor: the stationary second moment left by quantization noise.

References, each independent of the module's vec/Kronecker solve:

* a scalar plant in closed form, s = sum_j p_j (b g_j)^2 sigma^2 / (1 - eps a^2 -
  sum_j p_j (a + b g_j)^2), with the entry probabilities p_j integrated by quadrature from
  the hypoexponential density of D_u + D_d (scipy.integrate.quad);
* the matrix recursion S <- eps A S A' + (1 - eps) A_c S A_c' + (1 - eps) B K Sigma K'B'
  iterated to convergence (brute force, written out in matrices here);
* the package's Monte Carlo with subtractive dither (the loop for which the white-noise model
  is exact): the tail average within 4 standard errors of the floor (trials are independent,
  so the SE of the per-trial tail averages is the right one).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from csc_analysis.bounds.loss_aware import loss_aware_gain
from csc_analysis.bounds.mean_square import mean_square_rate
from csc_analysis.errors import DimensionError, InvalidArgumentError
from csc_analysis.model.design import P1Problem
from csc_analysis.scenario import from_dict
from csc_analysis.simulate.closed_loop import (
    Draws,
    LoopDesign,
    SimulationOptions,
    simulate_closed_loop,
)
from csc_analysis.simulate.floor import (
    delivery_probabilities,
    design_floors,
    floor_of_loop,
    noise_model_curves,
    quantization_floor,
)

SPLIT = (792_938.16, 707_061.84)  # a budget-line split at Table II [Hz]
N_SE = 4.0  # Monte-Carlo agreement: within this many standard errors


def _scalar(d_max_s=0.1, bits=4):
    """dX/dt = 0.5 X + U, T_d = 0.1 s: A~ = 1.05 (unstable), B~ = 0.1; box [-10, 10]."""
    return from_dict({
        "plant": {"a": [[0.5]], "b": [[1.0]], "sample_time_s": 0.1},
        "weights": {"q": [[2.0]], "r": [[0.5]], "p": [[1.0]]},
        "control": {"horizon": 10, "initial_state": [5.0], "rho": 0.99},
        "sensing": {"box_lower": [-10.0], "box_upper": [10.0], "bits": bits},
        "uplink": {"snr_db": 30.0, "beta": 1.0, "theta": 0.02},
        "downlink": {"snr_db": 33.0, "beta": 1.0, "theta": 0.04},
        "network": {"c_d": 0.1, "total_bandwidth_hz": 1.5e6, "d_max_s": d_max_s}})


def _hypoexp_mass(lo, hi, mu_u, mu_d):
    dens = lambda x: mu_u * mu_d / (mu_d - mu_u) * (np.exp(-mu_u * x) - np.exp(-mu_d * x))  # noqa: E731
    return quad(dens, lo, hi, epsabs=1e-14, epsrel=1e-13)[0]


def _scalar_closed_form(a, b, k, eps_pred, p, sigma2):
    """Stationary E[x^2] and the delivered energy per step, by hand (module docstring)."""
    a_k = a + (1.0 - eps_pred) * b * k
    g = np.array([k * a_k**j for j in range(len(p))])
    lost = 1.0 - np.sum(p)
    s = np.sum(p * (b * g) ** 2) * sigma2 / (1.0 - lost * a * a - np.sum(p * (a + b * g) ** 2))
    return s, g


def test_scalar_closed_form_entry_zero():
    sc = _scalar()
    a, b, k, eps = 1.05, 0.1, -5.0, 0.3
    sigma2 = (20.0 / 16) ** 2 / 12.0
    s, _ = _scalar_closed_form(a, b, k, eps, np.array([1.0 - eps]), sigma2)
    fl = quantization_floor(sc, [[k]], eps)
    assert fl.state_distance == pytest.approx(2.0 * s, rel=1e-12)
    assert fl.mean_square == pytest.approx(s, rel=1e-12)
    assert fl.energy["delivered"] == pytest.approx((1 - eps) * 0.5 * k * k * (s + sigma2),
                                                   rel=1e-12)
    assert fl.energy["commanded"] == pytest.approx(0.5 * k * k * (s + sigma2), rel=1e-12)
    assert fl.cost_rate["delivered"] == pytest.approx(2 * s + fl.energy["delivered"],
                                                      rel=1e-12)
    assert fl.rate == pytest.approx(eps * a * a + (1 - eps) * (a + b * k) ** 2, rel=1e-12)
    assert fl.stable and fl.reason == "" and fl.kind == "exact"


@pytest.fixture(scope="module")
def delayed():
    """D_c,max = 0.25 s > T_d: entries 0, 1, 2 are delivered (mu_u = 20, mu_d = 30 1/s)."""
    sc = _scalar(d_max_s=0.25)
    mu_u, mu_d = 20.0, 30.0
    p = np.array([_hypoexp_mass(0.0, 0.1, mu_u, mu_d), _hypoexp_mass(0.1, 0.2, mu_u, mu_d),
                  _hypoexp_mass(0.2, 0.25, mu_u, mu_d)])
    return sc, mu_u, mu_d, p


def test_delivery_probabilities_by_quadrature(delayed):
    _, mu_u, mu_d, p = delayed
    got = delivery_probabilities(0.25, 0.1, 10, mu_u, mu_d)
    assert got.shape == (10,)
    np.testing.assert_allclose(got[:3], p, rtol=1e-10, atol=1e-14)
    assert np.all(got[3:] == 0.0)
    # the last entry takes the rest: N = 2 keeps entry 0 and lumps 1 and 2 together
    np.testing.assert_allclose(delivery_probabilities(0.25, 0.1, 2, mu_u, mu_d),
                               [p[0], p[1] + p[2]], rtol=1e-10)
    np.testing.assert_allclose(delivery_probabilities(0.25, 0.1, 10, mu_u, mu_d,
                                                      compensate_delay=False)[0], p.sum(),
                               rtol=1e-10)


def test_scalar_closed_form_with_delay_compensation(delayed):
    sc, mu_u, mu_d, p = delayed
    k, eps_pred = -5.0, 1.0 - p.sum()
    sigma2 = (20.0 / 16) ** 2 / 12.0
    s, g = _scalar_closed_form(1.05, 0.1, k, eps_pred, p, sigma2)
    fl = quantization_floor(sc, [[k]], eps_pred, mu_u=mu_u, mu_d=mu_d)
    assert fl.mean_square == pytest.approx(s, rel=1e-9)
    assert fl.energy["delivered"] == pytest.approx(np.sum(p * 0.5 * g * g) * (s + sigma2),
                                                   rel=1e-9)
    assert fl.energy["commanded"] == pytest.approx(0.5 * k * k * (s + sigma2), rel=1e-9)


@pytest.fixture(scope="module")
def agv(table2):
    """Table II at a budget-line split, with the loss-aware LQ gain (mean-square stable)."""
    design = LoopDesign.from_bandwidth(table2, np.zeros((1, 3)), *SPLIT)
    eps = float(design.packet_loss)
    pl, w = table2.plant, table2.weights
    gain = loss_aware_gain(pl.a_tilde, pl.b_tilde, w.q, w.r, eps).gain
    loop = LoopDesign(gain=gain, mu_u=design.mu_u, mu_d=design.mu_d, packet_loss=eps)
    return table2, loop, eps


def _brute_force(sc, k, eps, iterations=4000):
    a, b = sc.plant.a_tilde, sc.plant.b_tilde
    h = (sc.sensing.box_upper - sc.sensing.box_lower) / 2.0**sc.sensing.bits
    sigma = np.diag(h * h / 12.0)
    ac = a + b @ k
    forcing = (1 - eps) * b @ k @ sigma @ k.T @ b.T
    s = np.zeros_like(a)
    for _ in range(iterations):
        s = eps * a @ s @ a.T + (1 - eps) * ac @ s @ ac.T + forcing
    return s


def test_brute_force_iteration_and_batch(agv):
    sc, loop, eps = agv
    k = np.asarray(loop.gain)
    gains = np.stack([k, 0.5 * k, 0.8 * k])
    fl = quantization_floor(sc, gains, eps)
    for j in range(3):
        s = _brute_force(sc, gains[j], eps)
        np.testing.assert_allclose(fl.second_moment[j], s, rtol=1e-9, atol=1e-12)
        assert fl.state_distance[j] == pytest.approx(np.trace(sc.weights.q @ s), rel=1e-9)
        one = quantization_floor(sc, gains[j], eps)
        assert one.state_distance == pytest.approx(fl.state_distance[j], rel=1e-12)
    np.testing.assert_allclose(fl.rate, mean_square_rate(sc.plant.a_tilde, sc.plant.b_tilde,
                                                         gains, eps), rtol=1e-10)
    # the LoopDesign path (loss from the delays, D_c,max = T_d: entry 0) is the same loop
    assert floor_of_loop(sc, loop).state_distance == pytest.approx(fl.state_distance[0],
                                                                   rel=1e-9)


def test_unstable_gain_is_inf_with_reason(agv):
    sc, loop, eps = agv
    gains = np.stack([np.asarray(loop.gain), np.zeros((1, 3))])  # K = 0: A~ has eigenvalue 1
    fl = quantization_floor(sc, gains, eps)
    assert np.isfinite(fl.state_distance[0]) and fl.stable[0]
    assert fl.state_distance[1] == np.inf and not fl.stable[1]
    assert fl.energy["delivered"][1] == np.inf and fl.cost_rate["commanded"][1] == np.inf
    assert np.all(np.isinf(fl.second_moment[1]))
    assert "not mean-square stable" in fl.reason[1] and fl.reason[0] == ""
    assert not np.isnan(fl.state_distance).any()


def test_model_curves_follow_the_recursion_and_reach_the_floor(agv):
    sc, loop, eps = agv
    k = np.asarray(loop.gain)
    steps = 400
    cur = noise_model_curves(sc, k, eps, steps)
    a, b = sc.plant.a_tilde, sc.plant.b_tilde
    x0 = np.asarray(sc.control.initial_state)
    s = np.outer(x0, x0)
    forcing_s = _brute_force(sc, k, eps, iterations=1)  # one step from S = 0 is W
    for t in range(6):
        assert cur.state_distance[t] == pytest.approx(np.trace(sc.weights.q @ s), rel=1e-12)
        s = eps * a @ s @ a.T + (1 - eps) * (a + b @ k) @ s @ (a + b @ k).T + forcing_s
    fl = quantization_floor(sc, k, eps)
    assert cur.state_distance[-1] == pytest.approx(fl.state_distance, rel=1e-9)
    assert cur.energy["delivered"][-1] == pytest.approx(fl.energy["delivered"], rel=1e-9)
    assert cur.state_distance.shape == (steps + 1,)
    assert cur.accumulated_cost["delivered"].shape == (steps,)


@pytest.fixture(scope="module")
def agv_runs(agv):
    """The Table II loop, 120 trials x 400 steps, with and without dither (same delays)."""
    sc, loop, _ = agv
    out = {}
    for dither in (True, False):
        opt = SimulationOptions(trials=120, steps=400, seed=7, dither=dither)
        out[dither] = simulate_closed_loop(sc, loop, opt)
    return out


def _tail(run, start):
    tail = run.state_distance[:, start:].mean(axis=1)
    return tail.mean(), tail.std(ddof=1) / np.sqrt(tail.size)


@pytest.mark.timeout(60)
def test_floor_against_dithered_monte_carlo(agv, agv_runs):
    sc, loop, _ = agv
    floor = floor_of_loop(sc, loop).state_distance
    mean, se = _tail(agv_runs[True], 200)
    assert abs(mean - floor) <= N_SE * se, (mean, se, floor)
    assert agv_runs[True].saturated[:, 200:].mean() == 0.0
    # the model's transient too: at t = 40 the Monte-Carlo mean is within 4 SE of it
    cur = noise_model_curves(sc, loop.gain, loop.packet_loss, 60).state_distance
    d = agv_runs[True].state_distance[:, 40]
    assert abs(d.mean() - cur[40]) <= N_SE * d.std(ddof=1) / np.sqrt(d.size)
    # dither has its own stream: the network draws are the same
    np.testing.assert_array_equal(agv_runs[True].lost, agv_runs[False].lost)


@pytest.mark.timeout(60)
def test_deterministic_quantizer_sits_above_the_floor(agv, agv_runs):
    """The documented departure: at r = 6 the converged AGV sits in the cells next to 0, where
    |e| is near h/2 rather than uniform, so the paper's loop ends above the floor."""
    sc, loop, _ = agv
    floor = floor_of_loop(sc, loop).state_distance
    mean, se = _tail(agv_runs[False], 200)
    assert mean > floor + 10 * se
    assert mean < 3.0 * floor  # |e_i| <= h_i/2 is at most 3x the uniform error power


@pytest.mark.timeout(60)
def test_delay_compensated_floor_against_dithered_monte_carlo(delayed):
    sc, mu_u, mu_d, p = delayed
    eps = 1.0 - p.sum()
    loop = LoopDesign(gain=[[-5.0]], mu_u=mu_u, mu_d=mu_d, packet_loss=eps)
    opt = SimulationOptions(trials=200, steps=300, seed=3, dither=True)
    run = simulate_closed_loop(sc, loop, opt)
    assert (run.delay_index[:, 100:] > 0).mean() > 0.1  # entries tau > 0 are in play
    mean, se = _tail(run, 100)
    floor = floor_of_loop(sc, loop).state_distance
    assert abs(mean - floor) <= N_SE * se, (mean, se, floor)
    # ignoring the delay (entry 0 only) would be a different loop: outside the band
    wrong = quantization_floor(sc, [[-5.0]], eps, mu_u=mu_u, mu_d=mu_d,
                               compensate_delay=False).state_distance
    assert abs(mean - wrong) > N_SE * se


def test_design_floors_per_instance(agv):
    """The sweep's layout (I instances x P designs, per-instance r and D_c,max) against the
    scenario-level floor of each loop, which the closed forms above hold."""
    sc, loop, _ = agv
    scs = [sc, sc.with_overrides({"sensing.bits": 4, "network.d_max_s": 0.25})]
    prob = P1Problem.from_scenarios(scs)
    k = np.asarray(loop.gain)
    gains = np.broadcast_to(np.stack([k, 0.5 * k, np.zeros((1, 3)), k]), (2, 4, 1, 3))
    w_u = np.array([[SPLIT[0], 6e5, SPLIT[0], 1.0]] * 2)  # 1 Hz: outside Theorem 1's domain
    w_d = np.array([[SPLIT[1], 8e5, SPLIT[1], 1.0]] * 2)
    fl = design_floors(prob, gains, w_u, w_d)
    assert fl.state_distance.shape == (2, 4)
    for i in range(2):
        for j in range(3):
            one = floor_of_loop(scs[i], LoopDesign.from_bandwidth(scs[i], gains[i, j],
                                                                  w_u[i, j], w_d[i, j]))
            assert fl.state_distance[i, j] == pytest.approx(float(one.state_distance),
                                                            rel=1e-9), (i, j)
        assert fl.state_distance[i, 2] == np.inf and "not mean-square" in fl.reason[i, 2]
        assert fl.state_distance[i, 3] == np.inf and "domain of Theorem 1" in fl.reason[i, 3]
    assert fl.delivery[1, 0, 1] > 0.1 and fl.delivery[0, 0, 1] == 0.0  # tau = 1 at 0.25 s


def test_bad_input(agv, delayed):
    sc, loop, eps = agv
    k = np.asarray(loop.gain)
    with pytest.raises(InvalidArgumentError, match="loss must lie in"):
        quantization_floor(sc, k, 1.5)
    with pytest.raises(DimensionError, match="gain"):
        quantization_floor(sc, np.zeros((2, 2)), eps)
    with pytest.raises(DimensionError, match="loss"):
        quantization_floor(sc, np.stack([k, k]), [0.1, 0.2, 0.3])
    with pytest.raises(InvalidArgumentError, match="mu_u and mu_d"):
        quantization_floor(sc, k, eps, mu_u=10.0)
    with pytest.raises(InvalidArgumentError, match="mu_u"):
        quantization_floor(sc, k, eps, mu_u=-1.0, mu_d=1.0)
    with pytest.raises(InvalidArgumentError, match="give mu_u and mu_d"):
        quantization_floor(delayed[0], [[-5.0]], 0.1)
    with pytest.raises(InvalidArgumentError, match="steps"):
        noise_model_curves(sc, k, eps, 0)
    with pytest.raises(InvalidArgumentError, match="dither needs quantize"):
        SimulationOptions(dither=True, quantize=False)
    with pytest.raises(DimensionError, match="dither"):
        d = Draws.generate(0, 2, 5)
        bad = Draws(uplink=d.uplink, downlink=d.downlink, dither=np.zeros((2, 5, 1)))
        simulate_closed_loop(sc, loop, SimulationOptions(trials=2, steps=5, dither=True),
                             draws=bad)
