"""Baseline controllers: the robust PD of the identification experiments, LQR, the paper's controllers."""

import numpy as np
import pytest

from twsbr.errors import ParameterError
from twsbr.plant import RobotParams, linearize
from twsbr.plant.baselines import PID, LQR, LeadLag, PDWheel, lqr_gain, make_baseline, tustin
from twsbr.plant.control import ControllerBank, Measurements
from twsbr.plant.scenario import Scenario
from twsbr.plant.simulate import simulate


def _prbs(n, amplitude, seed, hold=4):
    """A +/-amplitude random binary sequence, each level held ``hold`` ticks."""
    rng = np.random.default_rng(seed)
    levels = rng.integers(0, 2, n // hold + 1) * 2 - 1
    return amplitude * np.repeat(levels, hold)[:n].astype(float)


def _corner_robots():
    """Robots whose parameters differ by +/-30 % from the defaults (corners and random mixes)."""
    base = RobotParams()
    names = ("m", "l", "Jc", "Ku", "mu1", "dead", "coulomb", "mu0")
    rng = np.random.default_rng(11)
    robots = [base]
    for sign in (-1, 1):
        robots.append(base.replace(**{n: getattr(base, n) * (1 + 0.3 * sign) for n in names}))
    for n in ("l", "Ku", "Jc"):
        for sign in (-1, 1):
            robots.append(base.replace(**{n: getattr(base, n) * (1 + 0.3 * sign)}))
    for _ in range(5):
        robots.append(base.replace(**{n: getattr(base, n) * (1 + 0.3 * rng.choice([-1, 1])) for n in names}))
    return robots


@pytest.mark.slow
def test_pd_is_robust_for_identification_experiments():
    robots = _corner_robots()
    B = len(robots)
    n = 60 * 200
    exc = np.stack([_prbs(n, 40.0, seed=i) for i in range(B)])
    scen = [Scenario(tilt=0.05, seed=100 + i) for i in range(B)]
    res = simulate(robots, PDWheel(), scenario=scen, excitation=exc)
    assert not res.fell.any(), [r for r, f in zip(robots, res.fell) if f]
    x = res.states[:, :, 0]
    assert np.max(np.abs(x)) < 1.0  # does not drive away
    assert np.max(np.abs(np.mean(x[:, -2000:], axis=1))) < 0.5
    assert np.max(np.abs(res.states[:, :, 1])) < 0.3


def test_lqr_gain_signs_follow_the_conventions():
    K = lqr_gain(RobotParams())
    # u = -K x: positive feedback gains on all of x, theta, v, omega (see the conventions).
    assert np.all(-K > 0)
    lm = linearize(RobotParams())
    assert np.all(np.abs(np.linalg.eigvals(lm.A - lm.B @ K[None, :])) < 1)


def test_pid_and_leadlag_discretization():
    meas = lambda th, w: Measurements(theta=np.array([th]), omega=np.array([w]), speed=np.zeros(1),  # noqa: E731
                                      x=np.zeros(1), accel_raw=np.zeros((1, 3), int),
                                      gyro_raw=np.zeros((1, 3), int), enc=np.zeros(1, int), dt=0.005)
    pid = PID(10, 0.005, 0.015)
    pid.reset(1)
    u = pid.step(meas(np.radians(2.0), np.radians(10.0)))
    assert u[0] == pytest.approx(10 * 2 + 0.005 * 2 * 0.005 + 0.015 * 10)
    # Tustin keeps the DC gain: a constant error settles to Kc * Gc(0) * e.
    ll = LeadLag()
    ll.reset(1)
    for _ in range(20000):
        y = ll.step(meas(np.radians(1.0), 0.0))
    assert y[0] == pytest.approx(3.25 * 1.1381 / 2.53227, rel=1e-3)
    b, a = tustin([1.0], [1.0, 1.0], 0.01)
    assert np.sum(b) / np.sum(a) == pytest.approx(1.0)


def test_papers_controllers_do_not_stabilise_the_default_model():
    """Reported honestly: tilt-only feedback with the paper's gains (our unit reading) falls."""
    res = simulate(RobotParams(), ControllerBank([make_baseline("pid"), make_baseline("leadlag")]),
                   scenario=Scenario(tilt=0.1), batch=2, duration=10.0)
    assert res.fell.all()


def test_per_element_gains_and_validation():
    p = RobotParams()
    res = simulate(p, PDWheel(kp=np.array([1300.0, 0.0]), kd=np.array([45.0, 0.0]), kv=np.array([800.0, 0.0])), scenario=Scenario(tilt=0.05), batch=2, duration=3.0)
    assert res.fell.tolist() == [False, True]
    with pytest.raises(ParameterError):
        simulate(p, PDWheel(kp=np.ones(3)), batch=2, duration=0.1)
    with pytest.raises(ParameterError):
        LQR(np.ones(3))
    with pytest.raises(ParameterError):
        make_baseline("fuzzy")
    with pytest.raises(ParameterError):
        PID(unit="grad")
