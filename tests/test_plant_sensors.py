"""Actuator and sensor models."""

import math

import numpy as np
import pytest

from twsbr.errors import ParameterError
from twsbr.plant import RobotParams, effective_pwm, motor_torque, quantize_pwm
from twsbr.plant.sensors import (
    ACCEL_LSB_PER_G,
    GYRO_LSB_PER_DPS,
    ComplementaryFilter,
    SensorConfig,
    accel_tilt,
    encoder_counts,
    gyro_rate,
    imu_raw,
)


def test_quantize_pwm_rounds_and_saturates():
    np.testing.assert_array_equal(quantize_pwm([0.4, 0.6, -1.5, 300, -1e9, np.nan]), [0, 1, -2, 255, -255, 0])
    assert quantize_pwm([1.0]).dtype == np.int64


def test_dead_zone():
    np.testing.assert_array_equal(effective_pwm([-20, -8, -3, 0, 5, 8, 9, 255], 8), [-12, 0, 0, 0, 0, 0, 1, 247])
    assert motor_torque(255, 2.5e-3, 8.0) == pytest.approx(2.5e-3 * 247)


@pytest.mark.parametrize("theta", [-0.6, -0.1, 0.0, 0.02, 0.3, 0.7])
def test_accelerometer_tilt_at_rest_equals_theta(theta):
    acc, gyr = imu_raw(theta, 0.0, 0.0, 0.0, imu_height=0.06)
    # One LSB of rounding is at most 1/16384 rad-ish.
    assert accel_tilt(acc)[0] == pytest.approx(theta, abs=2e-4)
    # Magnitude is 1 g in LSB.
    assert math.hypot(acc[0, 1], acc[0, 2]) == pytest.approx(ACCEL_LSB_PER_G * 9.81 / 9.80665, rel=1e-4)
    assert gyr[0, 0] == 0


def test_linear_acceleration_effect_sign():
    """Accelerating toward +x makes the accelerometer read a tilt toward -x (specific force)."""
    acc0, _ = imu_raw(0.0, 0.0, 0.0, 0.0, imu_height=0.06)
    acc_fwd, _ = imu_raw(0.0, 0.0, 1.0, 0.0, imu_height=0.06)
    assert accel_tilt(acc_fwd)[0] < accel_tilt(acc0)[0] - 0.05
    assert accel_tilt(acc_fwd)[0] == pytest.approx(-math.atan(1.0 / 9.81), abs=2e-4)
    # Angular acceleration at the IMU height acts like a forward acceleration h * omegadot.
    acc_rot, _ = imu_raw(0.0, 0.0, 0.0, 10.0, imu_height=0.06)
    assert accel_tilt(acc_rot)[0] == pytest.approx(-math.atan(0.6 / 9.81), abs=2e-4)
    # Centripetal: omega^2 h toward the axle reduces the apparent gravity.
    acc_c, _ = imu_raw(0.0, 5.0, 0.0, 0.0, imu_height=0.06)
    assert acc_c[0, 2] == pytest.approx((9.81 - 25 * 0.06) * ACCEL_LSB_PER_G / 9.80665, abs=1)


def test_gyro_scale_bias_and_noise():
    _, gyr = imu_raw(0.0, math.radians(10.0), 0.0, 0.0, imu_height=0.06, gyro_bias=0.5)
    assert gyr[0, 0] == round(10.5 * GYRO_LSB_PER_DPS)
    assert gyro_rate(gyr, 0.5 * GYRO_LSB_PER_DPS)[0] == pytest.approx(math.radians(10.0), abs=1e-4)
    rng = np.random.default_rng(0)
    _, g = imu_raw(np.zeros(20000), 0.0, 0.0, 0.0, imu_height=0.06, gyro_noise=0.05, rng=rng)
    assert np.std(g[:, 0]) == pytest.approx(0.05 * GYRO_LSB_PER_DPS, rel=0.05)
    # Saturation at int16.
    _, g = imu_raw(0.0, 10.0, 0.0, 0.0, imu_height=0.06)
    assert g[0, 0] == 32767


def test_encoder_relative_to_chassis_and_position():
    p = RobotParams()
    cpr = 780.0
    # Chassis tilts with the wheels held on the ground: the encoder sees -theta.
    assert encoder_counts(0.0, 0.1, p.R, cpr)[()] == math.floor(-0.1 * cpr / (2 * math.pi))
    # Robot rolls without tilting: one wheel turn is cpr counts.
    assert encoder_counts(2 * math.pi * p.R, 0.0, p.R, cpr)[()] == pytest.approx(cpr, abs=1)
    # x = R * (wheel angle relative to the chassis + theta).
    x, theta = 0.123, 0.2
    alpha = encoder_counts(x, theta, p.R, cpr) * 2 * math.pi / cpr
    assert p.R * (alpha + theta) == pytest.approx(x, abs=p.R * 2 * math.pi / cpr)


def test_complementary_filter():
    cf = ComplementaryFilter(0.98, 0.005)
    cf.reset(np.array([0.0]))
    for _ in range(2000):
        th = cf.update(np.array([0.0]), np.array([0.1]))
    assert th[0] == pytest.approx(0.1, abs=1e-9)
    cf.reset(np.array([0.0]))
    th = cf.update(np.array([1.0]), np.array([0.0]))
    assert th[0] == pytest.approx(0.98 * 0.005)


def test_sensor_config_validation():
    with pytest.raises(ParameterError):
        SensorConfig(filter_weight=1.0)
    with pytest.raises(ParameterError):
        SensorConfig(counts_per_rev=0)
    c = SensorConfig().noiseless()
    assert c.gyro_noise == 0 and c.accel_offset_std == 0
    assert SensorConfig.from_dict(c.to_dict()) == c
