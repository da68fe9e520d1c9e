"""Actuator model: integer PWM, saturation and dead zone, to wheel torque."""

from __future__ import annotations

import numpy as np

__all__ = ["PWM_MAX", "quantize_pwm", "effective_pwm", "motor_torque"]

#: Full-scale PWM command [counts].
PWM_MAX = 255


def quantize_pwm(u) -> np.ndarray:
    """The command the firmware writes: rounded to an integer, saturated to +/-255.

    Parameters
    ----------
    u : array_like
        Controller output [counts].

    Returns
    -------
    ndarray of int64
    """
    u = np.nan_to_num(np.asarray(u, dtype=float), nan=0.0)
    return np.clip(np.rint(u), -PWM_MAX, PWM_MAX).astype(np.int64)


def effective_pwm(pwm, dead) -> np.ndarray:
    """The part of an applied PWM command that produces torque.

    ``sign(pwm) * max(|pwm| - dead, 0)``: below ``dead`` counts the motors do
    not turn; above it the torque grows linearly from zero.
    """
    pwm = np.asarray(pwm, dtype=float)
    return np.sign(pwm) * np.maximum(np.abs(pwm) - dead, 0.0)


def motor_torque(pwm, Ku, dead) -> np.ndarray:
    """Total wheel torque [N m] for an applied (integer, saturated) PWM command."""
    return Ku * effective_pwm(pwm, dead)
