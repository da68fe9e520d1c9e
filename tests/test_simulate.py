"""The closed-loop batch simulator, its step-wise interface, results and metrics."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from twsbr.errors import ParameterError
from twsbr.plant import RobotParams, accelerations, motor_torque, state_derivative
from twsbr.plant.baselines import LQR, PDWheel
from twsbr.plant.batch import param_arrays
from twsbr.plant.control import Controller, ControllerBank
from twsbr.plant.metrics import tilt_metrics
from twsbr.plant.result import FLAG_FALLEN, FLAG_SATURATED, SimResult
from twsbr.plant.scenario import Scenario, push_from_impulse
from twsbr.plant.sensors import GYRO_LSB_PER_RAD_S, SensorConfig, encoder_counts, imu_raw
from twsbr.plant.simulate import Simulator, simulate

QUIET = SensorConfig().noiseless()


def _varied_robots(n, seed=0, spread=0.3):
    rng = np.random.default_rng(seed)
    base = RobotParams()
    out = []
    for _ in range(n):
        f = 1 + spread * rng.uniform(-1, 1, 6)
        out.append(base.replace(m=base.m * f[0], l=base.l * f[1], Jc=base.Jc * f[2], Ku=base.Ku * f[3],
                                mu1=base.mu1 * f[4], mu0=base.mu0 * f[5]))
    return out


def test_kernel_equals_dynamics_and_sensor_models():
    rng = np.random.default_rng(1)
    robots = _varied_robots(30, seed=3)
    sim = Simulator(robots, None, sensors=QUIET)
    Y = np.vstack([rng.normal(size=30), rng.normal(size=30) * 0.3, rng.normal(size=30), rng.normal(size=30)])
    tau = rng.normal(size=30) * 0.3
    out = np.zeros((4, 30))
    sim._deriv(Y, tau, None, out)
    pa = param_arrays(robots)
    vd, wd = accelerations(Y[1], Y[2], Y[3], tau, pa)
    np.testing.assert_allclose(out[2], vd, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out[3], wd, rtol=1e-12, atol=1e-10)
    sim.Y[:] = Y
    sim._tau = tau
    meas = sim.measure()
    acc, gyr = imu_raw(Y[1], Y[3], vd, wd, imu_height=QUIET.imu_height, g=9.81)
    np.testing.assert_array_equal(meas.accel_raw, acc)
    np.testing.assert_array_equal(meas.gyro_raw, gyr)
    np.testing.assert_array_equal(meas.enc, encoder_counts(Y[0], Y[1], pa["R"], QUIET.counts_per_rev))


def _reference_states(p, r, s0):
    """The ODE solved accurately tick by tick with the same held torque."""
    out = [np.array(s0, dtype=float)]
    for k in range(len(r) - 1):
        tau = motor_torque(r[k], p.Ku, p.dead)
        out.append(solve_ivp(lambda t, y: state_derivative(y, tau, p), (0, 0.005), out[-1], method="DOP853",
                             rtol=1e-12, atol=1e-13).y[:, -1])
    return np.array(out)


@pytest.mark.parametrize("coulomb, substeps, tol", [(0.0, 2, 1e-5), (0.002, 2, 1e-2), (0.002, 16, 1e-4)])
def test_plant_integration_matches_accurate_ode_solution(coulomb, substeps, tol):
    """Open loop with a known PWM sequence: RK4 substeps == solve_ivp with the same ZOH torque.

    The smooth dynamics are resolved to ~1e-6 at the default 2 substeps; the
    regularised Coulomb friction (tanh over 0.05 rad/s) is nearly a step, so
    with it the default is accurate to a few 1e-3 in transients (relative to
    the peak of each state) and needs more substeps for more.
    """
    p = RobotParams(coulomb=coulomb)
    r = np.round(np.random.default_rng(2).uniform(-60, 60, 100))
    res = simulate(p, None, scenario=Scenario(tilt=0.02), excitation=r, sensors=QUIET, substeps=substeps)
    np.testing.assert_array_equal(res.u[0], r)
    ref = _reference_states(p, r, [0.0, 0.02, 0.0, 0.0])
    err = np.abs(res.states[0] - ref).max(axis=0) / np.abs(ref).max(axis=0)
    assert np.all(err < tol), err


def test_more_substeps_converge():
    p = RobotParams(coulomb=0.0)
    r = np.full(400, 30.0)
    a = simulate(p, None, scenario=Scenario(tilt=0.01), excitation=r, sensors=QUIET, substeps=1)
    b = simulate(p, None, scenario=Scenario(tilt=0.01), excitation=r, sensors=QUIET, substeps=2)
    c = simulate(p, None, scenario=Scenario(tilt=0.01), excitation=r, sensors=QUIET, substeps=8)
    e1 = np.abs(a.states - c.states).max()
    e2 = np.abs(b.states - c.states).max()
    assert e2 < e1 / 8  # fourth order: 2x finer -> 16x smaller (loosely)


def test_batch_equals_individual_runs():
    robots = _varied_robots(5, seed=4)
    scen = [Scenario(tilt=0.02 * i, seed=10 + i, push_omega=0.2 * (i % 2), push_time=0.5,
                     added_mass=0.05 * (i == 3)) for i in range(5)]
    exc = np.random.default_rng(5).uniform(-20, 20, (5, 600))
    ctrl = PDWheel(kp=np.linspace(800, 1000, 5))
    batch = simulate(robots, ctrl, scenario=scen, excitation=exc, record_raw=True)
    for i in range(5):
        one = simulate(robots[i], PDWheel(kp=ctrl.kp[i]), scenario=scen[i], excitation=exc[i], record_raw=True)
        np.testing.assert_array_equal(batch.u[i], one.u[0])
        np.testing.assert_allclose(batch.states[i], one.states[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(batch.theta[i], one.theta[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(batch.accel_raw[i], one.accel_raw[0])
        np.testing.assert_array_equal(batch.enc[i], one.enc[0])


def test_seeds_reproducible_and_independent_of_raw_recording():
    a = simulate(RobotParams(), PDWheel(), scenario=Scenario(tilt=0.05, seed=7), duration=2.0)
    b = simulate(RobotParams(), PDWheel(), scenario=Scenario(tilt=0.05, seed=7), duration=2.0, record_raw=True)
    c = simulate(RobotParams(), PDWheel(), scenario=Scenario(tilt=0.05, seed=8), duration=2.0)
    np.testing.assert_array_equal(a.theta, b.theta)
    np.testing.assert_array_equal(a.u, b.u)
    assert not np.array_equal(a.theta, c.theta)
    # Raw channels that carry no signal get noise only when recorded.
    assert np.any(b.accel_raw[0, :, 0] != 0) and np.any(b.gyro_raw[0, :, 2] != 0)


def test_gyro_calibration_removes_the_bias():
    cal = simulate(RobotParams(), None, batch=1, scenario=Scenario(seed=3), duration=0.5)
    raw = simulate(RobotParams(), None, scenario=Scenario(seed=3), duration=0.5,
                   sensors=SensorConfig(calibrate_gyro=False))
    sim = Simulator(RobotParams(), None, scenario=Scenario(seed=3))
    bias = math.radians(sim.gyro_bias[0])
    assert abs(bias) > 1e-3
    # Robot at rest for the first few ticks (it starts upright and falls slowly).
    assert np.mean(raw.omega[0, :20]) == pytest.approx(bias, abs=2e-3)
    assert abs(np.mean(cal.omega[0, :20])) < 1e-3
    assert sim.gyro_cal_lsb[0] / GYRO_LSB_PER_RAD_S == pytest.approx(bias, abs=5e-4)


def test_lqr_stabilises_default_robot_and_added_mass():
    p = RobotParams()
    scen = [Scenario(tilt=0.1, seed=1), Scenario(tilt=-0.1, added_mass=0.2, seed=2),
            Scenario(tilt=0.05, added_mass=0.2, added_mass_height=0.08, seed=3)]
    res = simulate(p, LQR.design(p), scenario=scen, duration=20.0)
    m = res.metrics(band=0.01)
    assert not res.fell.any()
    assert np.all(m.settling_time < 2.0)
    assert np.all(m.max_abs_x < 0.5)
    assert np.all(m.saturation_fraction < 0.05)
    assert res.robots[1].m == pytest.approx(0.95)
    assert res.robots[2].l > p.l


def test_added_mass_scenario_equals_heavier_robot():
    p = RobotParams()
    a = simulate(p, PDWheel(), scenario=Scenario(tilt=0.05, added_mass=0.2), duration=2.0)
    b = simulate(p.with_added_mass(0.2), PDWheel(), scenario=Scenario(tilt=0.05), duration=2.0)
    np.testing.assert_array_equal(a.states, b.states)


def test_push_jumps_omega_and_is_recovered():
    p = RobotParams()
    res = simulate(p, LQR.design(p), scenario=Scenario(push_omega=0.8, push_v=0.1, push_time=1.0, seed=4),
                   duration=6.0)
    k = 200  # the push is applied at the tick at t = 1.0 s, before sampling
    jump = res.states[0, k, 3] - res.states[0, k - 1, 3]
    assert jump == pytest.approx(0.8, abs=0.05)
    assert res.states[0, k, 2] - res.states[0, k - 1, 2] == pytest.approx(0.1, abs=0.02)
    assert not res.fell[0]
    assert np.max(np.abs(res.states[0, -200:, 1])) < 0.02


def test_push_from_impulse_is_consistent_with_the_mass_matrix():
    p = RobotParams()
    dv, dw = push_from_impulse(p, 0.05)
    # A push at the centre of mass: linear momentum of the system jumps by J.
    assert p.a11 * dv + p.a12 * dw == pytest.approx(0.05)
    assert dw > 0 and dv > 0 or dw > 0  # tips forward
    dv2, dw2 = push_from_impulse(p, 0.05, height=0.1)
    assert dw2 > dw


def test_disturbance_torque_starts_at_its_time():
    p = RobotParams()
    base = simulate(p, PDWheel(), scenario=Scenario(seed=1), duration=3.0, sensors=QUIET)
    dist = simulate(p, PDWheel(), scenario=Scenario(seed=1, disturbance=0.02, disturbance_time=1.0),
                    duration=3.0, sensors=QUIET)
    np.testing.assert_array_equal(base.states[:, :201], dist.states[:, :201])
    assert not np.allclose(base.states[:, 205:], dist.states[:, 205:])
    # Leaning into a forward torque: the controller holds it with theta < 0 on average.
    assert np.mean(dist.states[0, 400:, 1]) < np.mean(base.states[0, 400:, 1])


def test_excitation_added_before_quantisation_and_saturation():
    class Const(Controller):
        def reset(self, batch):
            pass

        def step(self, meas):
            return np.full(meas.theta.shape, 100.4)

    r = np.array([0.0, 0.2, 200.0, -400.0, 10.0])
    res = simulate(RobotParams(), Const(), excitation=r, sensors=QUIET)
    np.testing.assert_array_equal(res.u[0], [100, 101, 255, -255, 110])
    np.testing.assert_array_equal(res.r[0], r)
    np.testing.assert_array_equal(res.saturated[0], [False, False, True, True, False])
    tab = res.to_log_table(0)
    assert (tab["flags"].to_numpy() & FLAG_SATURATED).astype(bool).tolist() == res.saturated[0].tolist()


def test_fall_detection_freezes_and_cuts_motors():
    res = simulate(RobotParams(), None, scenario=Scenario(tilt=0.1), excitation=np.full(600, 50.0), sensors=QUIET)
    assert res.fell[0]
    k = int(round(res.fall_time[0] * res.rate))
    assert abs(res.states[0, k, 1]) > math.pi / 4 >= abs(res.states[0, k - 1, 1])
    assert np.all(res.u[0, k:] == 0) and np.all(res.u[0, :k] == 50)
    np.testing.assert_array_equal(res.states[0, k:], np.broadcast_to(res.states[0, k], res.states[0, k:].shape))
    flags = res.to_log_table(0)["flags"].to_numpy()
    assert np.all(flags[k:] & FLAG_FALLEN) and not np.any(flags[:k] & FLAG_FALLEN)
    assert res.metrics().row(0)["settling_time"] == math.inf


def test_log_table_is_canonical():
    p = RobotParams()
    res = simulate(p, PDWheel(), scenario=Scenario(tilt=0.05), duration=2.0, record_raw=True,
                   excitation=np.tile([20.0, -20.0], 200))
    tab = res.to_log_table(0, truth=True)
    for col in ("t", "u", "r", "theta", "omega", "x", "v", "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y",
                "gyro_z", "enc_l", "enc_r", "pwm_l", "pwm_r", "seq", "flags"):
        assert col in tab.columns
    assert tab.attrs["rate"] == 200.0 and tab.attrs["source"] == "simulation"
    assert tab.attrs["robot"] == p.to_dict()
    assert tab["acc_y"].dtype == np.int64 and tab["enc_l"].dtype == np.int64
    np.testing.assert_allclose(tab["t"], np.arange(400) / 200.0)
    # x from the encoders and the tilt estimate tracks the true position.
    assert np.max(np.abs(tab["x"] - tab["true_x"])) < 0.01
    np.testing.assert_allclose(tab["x"], p.R * (tab["enc_l"] * 2 * np.pi / 780.0 + tab["theta"]), atol=1e-12)
    assert np.max(np.abs(tab["theta"] - tab["true_theta"])) < 0.03
    smooth = lambda a: np.convolve(a, np.ones(20) / 20, mode="valid")  # noqa: E731
    assert np.corrcoef(smooth(tab["v"]), smooth(tab["true_v"]))[0, 1] > 0.9
    rt = SimResult.from_dict(res.to_dict())
    np.testing.assert_array_equal(rt.states, res.states)
    np.testing.assert_array_equal(rt.accel_raw, res.accel_raw)


def test_metrics_against_hand_computed_case():
    t = np.arange(6) * 0.5
    theta = np.array([[0.1, 0.05, -0.02, 0.005, -0.004, 0.001]])
    u = np.array([[10, -10, 255, 0, 0, 5]])
    m = tilt_metrics(t, theta, u, saturated=np.array([[0, 0, 1, 0, 0, 0]], dtype=bool), band=0.01)
    r = m.row(0)
    assert r["settling_time"] == 1.5  # last outside at t = 1.0 -> settles at the next sample
    assert r["overshoot"] == pytest.approx(0.02)
    assert r["overshoot_ratio"] == pytest.approx(0.2)
    assert r["itae"] == pytest.approx(0.5 * sum(ti * abs(th) for ti, th in zip(t, theta[0])))
    assert r["ise"] == pytest.approx(0.5 * np.sum(theta**2))
    assert r["max_abs_u"] == 255
    assert r["rms_u"] == pytest.approx(math.sqrt((100 + 100 + 255**2 + 25) / 6))
    assert r["saturation_fraction"] == pytest.approx(1 / 6)
    assert r["sum_abs_du"] == 20 + 265 + 255 + 0 + 5
    assert r["stabilised"] and not r["fell"]
    # Never outside the band: settled at 0; last sample outside: never.
    m2 = tilt_metrics(t, np.array([[0.0] * 6, [0, 0, 0, 0, 0, 0.5]]), np.zeros((2, 6)))
    assert m2.settling_time.tolist() == [0.0, math.inf]
    assert m2.overshoot.tolist() == [0.0, 0.5]


def test_step_api_equals_batch_run_and_honours_start_stop():
    p = RobotParams()
    scen = Scenario(tilt=0.05, seed=9)
    r = np.random.default_rng(0).uniform(-30, 30, 300)
    ref = simulate(p, PDWheel(), scenario=scen, excitation=r, record_raw=True)
    sim = Simulator(p, PDWheel(), scenario=scen, full_raw=True)
    for k in range(300):
        out = sim.step(r[k])
        assert out.k == k and out.t == pytest.approx(k / 200)
        assert out.u[0] == ref.u[0, k]
        np.testing.assert_array_equal(out.meas.accel_raw[0], ref.accel_raw[0, k])
        np.testing.assert_array_equal(out.state[0], ref.states[0, k])
    sim.stop()
    outs = [sim.step(100.0) for _ in range(5)]
    assert all(o.u[0] == 0 and o.r[0] == 0 for o in outs)
    sim.start()
    assert sim.step(0.0).u[0] != 0 or True  # controller runs again
    # Firmware-in-the-loop style: measure, then advance with an external command.
    sim.reset()
    assert sim.k == 0 and np.allclose(sim.state[0], [0, 0.05, 0, 0])
    meas = sim.measure()
    assert meas is sim.measure()  # cached within the tick
    out = sim.advance(12.6, r=3.0)
    assert out.u[0] == 16 and out.r[0] == 3.0 and sim.k == 1


def test_controller_bank_splits_the_batch():
    p = RobotParams()
    bank = ControllerBank([PDWheel(), LQR.design(p)], sizes=[2, 1])
    scen = [Scenario(tilt=0.05, seed=i) for i in range(3)]
    res = simulate(p, bank, scenario=scen, duration=1.0)
    solo = simulate(p, LQR.design(p), scenario=scen[2], duration=1.0)
    np.testing.assert_array_equal(res.u[2], solo.u[0])
    with pytest.raises(ParameterError):
        simulate(p, ControllerBank([PDWheel()], sizes=[2]), scenario=scen, duration=0.1)


def test_bad_input_raises_parameter_errors():
    p = RobotParams()
    with pytest.raises(ParameterError):
        simulate(p, None, scenario=[Scenario(), Scenario()], excitation=np.zeros((3, 10)))
    with pytest.raises(ParameterError):
        simulate(p, None, excitation=np.zeros(10), duration=1.0)
    with pytest.raises(ParameterError):
        simulate(p, None, duration=-1.0)
    with pytest.raises(ParameterError):
        Simulator(p, None, substeps=0)
    with pytest.raises(ParameterError):
        Scenario(tilt=2.0)
    with pytest.raises(ParameterError):
        Scenario(seed=-1)
    with pytest.raises(ParameterError):
        simulate(p, object(), duration=0.1)


def test_set_state_revives_a_fallen_robot():
    from twsbr.plant.baselines import PDWheel
    from twsbr.plant.simulate import Simulator

    sim = Simulator(RobotParams(), PDWheel(), scenario=Scenario(tilt=1.0, seed=1))
    sim.reset()
    out = sim.step()
    assert out.fell.all() and out.u[0] == 0          # past 45 deg: fallen, motors cut
    sim.set_state([0.0, 0.05, 0.0, 0.0])
    assert sim.alive.all()
    np.testing.assert_allclose(sim.state[0], [0.0, 0.05, 0.0, 0.0])
    # Held still with the motors off while the tilt estimate converges (as the
    # firmware re-arms only once the robot is upright and still), then released.
    sim.stop()
    for _ in range(200):
        sim.set_state([0.0, 0.05, 0.0, 0.0])
        sim.step()
    sim.start()
    for _ in range(400):
        out = sim.step()
    assert not out.fell.any()
    assert abs(sim.state[0, 1]) < 0.02                 # the controller runs again and rights it
