"""The robot model: energy conservation, linearization, structure, parameters and files."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from twsbr.errors import ParameterError
from twsbr.plant import (
    RobotParams,
    accelerations,
    linearize,
    load_robot,
    mechanical_energy,
    save_robot,
    state_derivative,
)
from twsbr.plant.batch import broadcast_params, param_arrays
from twsbr.plant.linear import c2d_zoh

LOSSLESS = dict(mu0=0.0, mu1=0.0, coulomb=0.0, dead=0.0)


@pytest.mark.parametrize("state0", [[0.0, 0.3, 0.0, 0.0], [0.1, -0.2, 0.5, 1.0], [0.0, 2.5, -0.3, 2.0]])
def test_energy_conserved_without_friction_and_input(state0):
    p = RobotParams(**LOSSLESS)
    sol = solve_ivp(lambda t, s: state_derivative(s, 0.0, p), (0.0, 10.0), state0, method="DOP853",
                    rtol=1e-12, atol=1e-12, dense_output=True)
    assert sol.success
    states = sol.sol(np.linspace(0, 10, 2001)).T
    e = mechanical_energy(states, p)
    scale = max(abs(e[0]), p.m * p.g * p.l)
    assert np.max(np.abs(e - e[0])) / scale < 1e-6
    # The robot really moved (not a trivial equilibrium).
    assert np.ptp(states[:, 1]) > 0.2


def test_energy_decreases_with_friction():
    p = RobotParams(coulomb=0.0)
    sol = solve_ivp(lambda t, s: state_derivative(s, 0.0, p), (0.0, 3.0), [0, 2.5, 0.5, 0.0],
                    method="DOP853", rtol=1e-10, atol=1e-10, t_eval=np.linspace(0, 3, 301))
    e = mechanical_energy(sol.y.T, p)
    assert np.all(np.diff(e) <= 1e-9)
    assert e[-1] < e[0] - 1e-3


def test_motor_torque_is_internal():
    """The motor torque acts between wheel and chassis: from rest a positive torque accelerates
    the wheels toward +x and tips the chassis backward (theta decreasing)."""
    p = RobotParams(**LOSSLESS)
    vd, wd = accelerations(0.0, 0.0, 0.0, 0.1, p)
    assert vd > 0 and wd < 0
    # It enters both equations: generalised forces tau/R (x) and -tau (theta).
    M = np.array([[p.a11, p.a12], [p.a12, p.a22]])
    np.testing.assert_allclose(M @ [vd, wd], [0.1 / p.R, -0.1], rtol=1e-12)


def _numerical_jacobian(p, eps=1e-6):
    f = lambda s, u: state_derivative(s, p.Ku * u, p)  # noqa: E731
    s0 = np.zeros(4)
    A = np.zeros((4, 4))
    for j in range(4):
        d = np.zeros(4)
        d[j] = eps
        A[:, j] = (f(s0 + d, 0.0) - f(s0 - d, 0.0)) / (2 * eps)
    B = ((f(s0, eps) - f(s0, -eps)) / (2 * eps)).reshape(4, 1)
    return A, B


@pytest.mark.parametrize("changes", [{}, {"mu1": 0.0}, {"m": 1.1, "l": 0.035, "Jc": 1.2e-3, "mu0": 0.3}])
def test_linearization_equals_numerical_jacobian(changes):
    p = RobotParams(coulomb=0.0, dead=0.0, **changes)
    lm = linearize(p)
    A, B = _numerical_jacobian(p)
    np.testing.assert_allclose(A, lm.Ac, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(B, lm.Bc, rtol=1e-6, atol=1e-9)


def test_linear_model_has_the_papers_structure():
    for p in (RobotParams(), RobotParams(mu1=0.0)):
        lm = linearize(p)
        # Zeros where the paper's A and B have zeros.
        np.testing.assert_array_equal(lm.Ac[0], [0, 0, 1, 0])
        np.testing.assert_array_equal(lm.Ac[1], [0, 0, 0, 1])
        np.testing.assert_array_equal(lm.Ac[2:, 0], [0, 0])
        np.testing.assert_array_equal(lm.Bc[:2, 0], [0, 0])
        # And nonzeros where the paper's are (theta, v columns always; omega with mu1 > 0).
        assert np.all(lm.Ac[2:, 1:3] != 0)
        assert np.all(lm.Bc[2:, 0] != 0)
        assert np.all(lm.Ac[2:, 3] != 0) == (p.mu1 > 0)
        # Position does not feed back: the discrete A keeps the first column e0.
        np.testing.assert_allclose(lm.A[:, 0], [1, 0, 0, 0], atol=1e-15)


def test_linear_model_matches_papers_entries_where_the_paper_is_right():
    """With mu1 = 0 the gravity and wheel-friction entries equal the paper's A (its den)."""
    p = RobotParams(mu1=0.0)
    lm = linearize(p)
    num = p.a11
    den = p.a11 * p.a22 - p.a12**2
    ml = p.m * p.l
    assert lm.Ac[2, 1] == pytest.approx(-(ml**2) * p.g / den, rel=1e-12)
    assert lm.Ac[2, 2] == pytest.approx(-2 * p.mu0 * p.a22 / den, rel=1e-12)
    assert lm.Ac[3, 2] == pytest.approx(2 * p.mu0 * ml / den, rel=1e-12)
    assert lm.Ac[3, 1] == pytest.approx(num * ml * p.g / den, rel=1e-12)


def test_open_loop_unstable_with_one_rhp_pole():
    poles = linearize(RobotParams()).poles
    assert np.sum(poles.real > 1e-9) == 1
    assert np.sum(np.abs(poles) < 1e-9) == 1  # the position integrator


def test_zoh_matches_fine_integration():
    lm = linearize(RobotParams())
    x0 = np.array([0.0, 0.01, 0.0, 0.0])
    sol = solve_ivp(lambda t, x: lm.Ac @ x + lm.Bc[:, 0] * 20.0, (0, lm.dt), x0, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(sol.y[:, -1], lm.A @ x0 + lm.B[:, 0] * 20.0, rtol=1e-8, atol=1e-12)
    A, B = c2d_zoh(lm.Ac, lm.Bc, lm.dt)
    np.testing.assert_allclose(A, lm.A)


def test_toml_round_trip(tmp_path):
    p = RobotParams(m=0.8, Ku=3e-3, dead=5.0)
    path = tmp_path / "robot.toml"
    save_robot(path, p, {"sensors": {"imu_height": 0.07, "calibrate_gyro": True}})
    q, extra = load_robot(path)
    assert q == p
    assert extra == {"sensors": {"imu_height": 0.07, "calibrate_gyro": True}}


def test_toml_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot]\nm = -1\n")
    with pytest.raises(ParameterError):
        load_robot(bad)
    bad.write_text("[robot]\nwheels = 3\n")
    with pytest.raises(ParameterError, match="unknown"):
        load_robot(bad)
    bad.write_text("not toml [")
    with pytest.raises(ParameterError):
        load_robot(bad)
    with pytest.raises(ParameterError):
        load_robot(tmp_path / "missing.toml")


def test_added_mass_parallel_axis():
    p = RobotParams()
    q = p.with_added_mass(0.2)
    assert q.m == pytest.approx(0.95)
    assert q.l == pytest.approx(p.l) and q.Jc == pytest.approx(p.Jc)
    r = p.with_added_mass(0.2, height=0.1)
    assert r.l == pytest.approx((0.75 * 0.02 + 0.2 * 0.1) / 0.95)
    # Inertia about the axle adds up: (Jc + m l^2) + added h^2.
    assert r.Jc + r.m * r.l**2 == pytest.approx(p.Jc + p.m * p.l**2 + 0.2 * 0.1**2)


def test_param_arrays_and_dict_params():
    ps = [RobotParams(), RobotParams(m=1.0)]
    arr = param_arrays(ps)
    assert arr["m"].tolist() == [0.75, 1.0]
    vd, wd = accelerations(np.array([0.1, 0.1]), 0.0, 0.0, 0.0, arr)
    for i, p in enumerate(ps):
        a, b = accelerations(0.1, 0.0, 0.0, 0.0, p)
        assert vd[i] == pytest.approx(a) and wd[i] == pytest.approx(b)
    assert len(broadcast_params(RobotParams(), 3)) == 3
    with pytest.raises(ParameterError):
        broadcast_params(ps, 3)


def test_gravity_sign():
    """Leaning toward +x accelerates the tilt toward +x (the inverted pendulum)."""
    vd, wd = accelerations(0.05, 0.0, 0.0, 0.0, RobotParams())
    assert wd > 0
    assert math.isfinite(vd)
