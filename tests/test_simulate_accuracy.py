"""Numerics of the simulator: RK4 accuracy on closed-loop states against an accurate ODE solution, noise blocks."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from twsbr.plant import RobotParams, motor_torque, state_derivative
from twsbr.plant.baselines import PDWheel
from twsbr.plant.scenario import Scenario
from twsbr.plant.sensors import ACCEL_LSB_PER_G, GYRO_LSB_PER_DPS, SensorConfig
from twsbr.plant.simulate import Simulator, simulate


def _prbs(n, amplitude, seed, hold=4):
    rng = np.random.default_rng(seed)
    levels = rng.integers(0, 2, n // hold + 1) * 2 - 1
    return amplitude * np.repeat(levels, hold)[:n].astype(float)


@pytest.fixture(scope="module")
def closed_loop_samples():
    """States and applied commands of typical closed-loop runs (PD, noisy sensors): tilt, push, PRBS."""
    base = RobotParams()
    robots = [base, base.replace(m=base.m * 1.2, l=base.l * 0.8, Ku=base.Ku * 1.1),
              base.replace(coulomb=base.coulomb * 1.3, mu1=base.mu1 * 0.7)]
    n = 600
    scen = [Scenario(tilt=0.05, seed=1), Scenario(push_omega=1.0, push_time=0.5, seed=2), Scenario(seed=3)]
    exc = np.stack([np.zeros(n), np.zeros(n), _prbs(n, 40, 3)])
    res = simulate(robots, PDWheel(), scenario=scen, excitation=exc)
    assert not res.fell.any()
    ks = np.sort(np.random.default_rng(0).choice(np.arange(1, n - 1), 40, replace=False))
    idx = [(i, k) for i in range(3) for k in ks]
    states = np.array([res.states[i, k] for i, k in idx])
    u = np.array([res.u[i, k] for i, k in idx])
    ps = [robots[i] for i, _ in idx]
    ref = np.array([solve_ivp(lambda t, y, tau=motor_torque(uu, p.Ku, p.dead), p=p: state_derivative(y, tau, p),
                              (0.0, 0.005), y0, method="DOP853", rtol=1e-13, atol=1e-14).y[:, -1]
                    for y0, uu, p in zip(states, u, ps)])
    return ps, states, u, ref


# Documented in docs/model.md ("Simulator numerics"): one-tick error relative to the RMS
# one-tick change of each state (median, 99th percentile) and the largest tilt error [rad].
@pytest.mark.parametrize("substeps, median_tol, p99_tol, theta_tol", [(2, 2e-5, 2e-2, 4e-5), (1, 3e-4, 5e-2, 6e-5)])
def test_one_tick_error_on_closed_loop_states(closed_loop_samples, substeps, median_tol, p99_tol, theta_tol):
    ps, states, u, ref = closed_loop_samples
    sim = Simulator(ps, None, sensors=SensorConfig().noiseless(), substeps=substeps)
    sim.Y[:] = states.T
    sim.advance(u.astype(float))  # one tick from each sampled state with its held command
    err = np.abs(sim.Y.T - ref)
    scale = np.sqrt(((ref - states) ** 2).mean(axis=0))
    rel = err / scale
    assert np.all(np.median(rel, axis=0) < median_tol), np.median(rel, axis=0)
    assert np.all(np.percentile(rel, 99, axis=0) < p99_tol), np.percentile(rel, 99, axis=0)
    # Below one accelerometer LSB of tilt (1/16384 rad): far below the sensor noise.
    assert err[:, 1].max() < theta_tol < 1.0 / 16384 + 1e-9


def test_default_is_fourth_order_without_coulomb(closed_loop_samples):
    ps, states, u, _ = closed_loop_samples
    ps = [p.replace(coulomb=0.0) for p in ps]
    ref = np.array([solve_ivp(lambda t, y, tau=motor_torque(uu, p.Ku, p.dead), p=p: state_derivative(y, tau, p),
                              (0.0, 0.005), y0, method="DOP853", rtol=1e-13, atol=1e-14).y[:, -1]
                    for y0, uu, p in zip(states, u, ps)])
    errs = []
    for substeps in (1, 2):
        sim = Simulator(ps, None, sensors=SensorConfig().noiseless(), substeps=substeps)
        sim.Y[:] = states.T
        sim.advance(u.astype(float))
        errs.append(np.abs(sim.Y.T - ref).max(axis=0))
    assert np.all(errs[1] < errs[0] / 12)  # local error O(h^5): 2x finer -> ~32x smaller
    assert errs[1][1] < 5e-7  # rad (measured 1.1e-7; with Coulomb friction ~2e-5)


def test_noise_blocks_are_each_robots_stream_in_order():
    """The chunked transposition gives robot j's stream (tick-major, then channel), scaled."""
    B = 70  # more than one chunk of robots
    cfg = SensorConfig()
    sim = Simulator(RobotParams(), None, scenario=[Scenario(seed=100 + j) for j in range(B)])
    sim._refill_noise()
    first = sim._noise_main.copy()
    sim._refill_noise()
    second = sim._noise_main
    scale = np.array([cfg.accel_noise * ACCEL_LSB_PER_G] * 2 + [cfg.gyro_noise * GYRO_LSB_PER_DPS])
    for j in (0, 63, 64, 69):
        kids = np.random.SeedSequence(100 + j).spawn(3)
        rng = np.random.Generator(np.random.PCG64(kids[1]))
        stream = rng.standard_normal(2 * 256 * 3).reshape(2, 256, 3) * scale
        np.testing.assert_array_equal(first[:, :, j], stream[0])
        np.testing.assert_array_equal(second[:, :, j], stream[1])


def test_batch_run_equals_step_wise_over_several_noise_blocks():
    """simulate() (measurements written into the recorded rows) == the step-wise interface, bit for bit."""
    B, n = 70, 600
    rng = np.random.default_rng(4)
    base = RobotParams()
    robots = [base.replace(m=base.m * f) for f in rng.uniform(0.9, 1.1, B)]
    scen = [Scenario(tilt=float(t), seed=j % 66, push_omega=0.3 * (j % 5 == 0), push_time=0.8)
            for j, t in enumerate(rng.uniform(-0.05, 0.05, B))]
    exc = rng.uniform(-30, 30, (B, n))
    res = simulate(robots, PDWheel(), scenario=scen, excitation=exc, record_raw=True)
    sim = Simulator(robots, PDWheel(), scenario=scen, full_raw=True)
    for k in range(n):
        out = sim.step(r=exc[:, k])
        np.testing.assert_array_equal(out.state, res.states[:, k])
        np.testing.assert_array_equal(out.u, res.u[:, k])
        np.testing.assert_array_equal(out.meas.theta, res.theta[:, k])
        np.testing.assert_array_equal(out.meas.speed, res.speed[:, k])
        np.testing.assert_array_equal(out.meas.accel_raw, res.accel_raw[:, k])
        np.testing.assert_array_equal(out.meas.enc, res.enc[:, k])


def test_noise_follows_the_seed_whatever_the_order_of_the_batch():
    """An element's noise depends only on its seed, not on where it sits in the batch."""
    from twsbr.plant import RobotParams, Scenario, simulate
    from twsbr.plant.baselines import PDWheel

    seeds = [7, 3, 11]
    batch = simulate(RobotParams(), PDWheel(), scenario=[Scenario(tilt=0.05, seed=s) for s in seeds], duration=2.0)
    for i, s in enumerate(seeds):
        alone = simulate(RobotParams(), PDWheel(), scenario=Scenario(tilt=0.05, seed=s), duration=2.0)
        np.testing.assert_array_equal(batch.theta[i], alone.theta[0])
        np.testing.assert_array_equal(batch.u[i], alone.u[0])
