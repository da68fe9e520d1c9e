"""Nonlinear equations of motion of the robot, derived by Lagrange.

Generalised coordinates: the wheel-centre position ``x`` and the chassis tilt
``theta`` (from vertical, > 0 leaning toward +x). The wheels roll without
slipping, so a wheel's absolute angle is ``x / R`` and its angle relative to
the chassis is ``alpha = x / R - theta``; the encoders measure ``alpha``.

Kinetic and potential energy (both wheels, chassis centre of mass at height
``l`` above the axle)::

    T = 1/2 a11 v^2 + a12 v omega cos(theta) + 1/2 a22 omega^2
    V = m g l cos(theta)
    a11 = m + 2 M + 2 Jw / R^2,  a12 = m l,  a22 = m l^2 + Jc

The motor torque ``tau`` acts between wheel and chassis, so its virtual work
is ``tau (dx/R - dtheta)``: it enters *both* equations (generalised forces
``tau/R`` and ``-tau``). Dissipation ``F = mu0 v^2 + mu1 alpha_dot^2``, and a
Coulomb torque ``tau_c = coulomb * tanh(alpha_dot / eps)`` at the axles::

    a11 dv/dt + a12 cos(theta) domega/dt = a12 sin(theta) omega^2 - 2 mu0 v
                                           - 2 mu1 alpha_dot / R + (tau - tau_c) / R
    a12 cos(theta) dv/dt + a22 domega/dt = m g l sin(theta) + 2 mu1 alpha_dot - (tau - tau_c)

See ``docs/model.md`` for the derivation and the differences from the seed
paper. All functions are vectorized: scalars or arrays of any matching shape.
"""

from __future__ import annotations

import numpy as np

from twsbr.plant.params import RobotParams

__all__ = [
    "COULOMB_EPS",
    "accelerations",
    "state_derivative",
    "mechanical_energy",
    "relative_rate",
]

#: Regularisation of the Coulomb friction sign: tanh(alpha_dot / eps) [rad/s].
COULOMB_EPS = 0.05


def relative_rate(v, omega, R):
    """Wheel rate relative to the chassis, ``v / R - omega`` [rad/s]."""
    return v / R - omega


def accelerations(theta, v, omega, tau, p: RobotParams | dict):
    """Accelerations of the wheel centre and of the tilt.

    Parameters
    ----------
    theta, v, omega : array_like
        Tilt [rad], wheel-centre speed [m/s], tilt rate [rad/s].
    tau : array_like
        Total motor torque on the wheels (both) [N m], after the actuator model.
    p : RobotParams or dict of arrays
        Parameters; a dict (e.g. from :func:`twsbr.plant.batch.param_arrays`)
        allows a different robot per batch element.

    Returns
    -------
    vdot, omegadot : ndarray
        Wheel-centre acceleration [m/s^2] and tilt acceleration [rad/s^2].
    """
    get = p.__getitem__ if isinstance(p, dict) else lambda k: getattr(p, k)
    m, l, R, g = get("m"), get("l"), get("R"), get("g")
    a11 = m + 2 * get("M") + 2 * get("Jw") / R**2
    a12 = m * l
    a22 = m * l**2 + get("Jc")
    s, c = np.sin(theta), np.cos(theta)
    alpha_dot = v / R - omega
    tau_net = tau - get("coulomb") * np.tanh(alpha_dot / COULOMB_EPS)
    damp = 2 * get("mu1") * alpha_dot
    f1 = a12 * s * omega * omega - 2 * get("mu0") * v - damp / R + tau_net / R
    f2 = m * g * l * s + damp - tau_net
    k = a12 * c
    det = a11 * a22 - k * k
    vdot = (a22 * f1 - k * f2) / det
    omegadot = (a11 * f2 - k * f1) / det
    return vdot, omegadot


def state_derivative(state, tau, p: RobotParams | dict):
    """Time derivative of the state ``[x, theta, v, omega]``.

    Parameters
    ----------
    state : array_like, shape (..., 4)
    tau : array_like, shape (...)
        Total motor torque [N m].
    p : RobotParams or dict of arrays

    Returns
    -------
    ndarray, shape (..., 4)
    """
    state = np.asarray(state, dtype=float)
    vdot, wdot = accelerations(state[..., 1], state[..., 2], state[..., 3], tau, p)
    return np.stack([state[..., 2], state[..., 3], vdot, wdot], axis=-1)


def mechanical_energy(state, p: RobotParams):
    """Kinetic plus potential energy [J] of states ``(..., 4)``."""
    state = np.asarray(state, dtype=float)
    theta, v, omega = state[..., 1], state[..., 2], state[..., 3]
    kinetic = 0.5 * p.a11 * v**2 + p.a12 * v * omega * np.cos(theta) + 0.5 * p.a22 * omega**2
    return kinetic + p.m * p.g * p.l * np.cos(theta)
