"""Linearization of the robot at the upright equilibrium and its discretization."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from twsbr.plant.params import RobotParams

__all__ = ["STATE_NAMES", "LinearModel", "linearize", "c2d_zoh"]

#: State order of every linear model.
STATE_NAMES = ("x", "theta", "v", "omega")


@dataclass(frozen=True)
class LinearModel:
    """A continuous linear model and its zero-order-hold discretization.

    Attributes
    ----------
    Ac : ndarray, shape (4, 4)
        Continuous state matrix, state ``[x, theta, v, omega]``.
    Bc : ndarray, shape (4, 1)
        Continuous input matrix, input u in PWM counts.
    A, B : ndarray, shapes (4, 4), (4, 1)
        Zero-order-hold discretization at period ``dt``.
    dt : float
        Sample period [s].
    """

    Ac: np.ndarray
    Bc: np.ndarray
    A: np.ndarray
    B: np.ndarray
    dt: float

    @property
    def poles(self) -> np.ndarray:
        """Continuous-time poles (eigenvalues of Ac) [1/s]."""
        return np.linalg.eigvals(self.Ac)

    @property
    def discrete_poles(self) -> np.ndarray:
        """Discrete-time poles (eigenvalues of A)."""
        return np.linalg.eigvals(self.A)

    def to_dict(self) -> dict:
        """JSON-ready dict: matrices as nested lists, poles as [re, im] pairs."""
        return {
            "dt": self.dt,
            "state": list(STATE_NAMES),
            "input": "u [PWM counts]",
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "Ac": self.Ac.tolist(),
            "Bc": self.Bc.tolist(),
            "poles": [[float(z.real), float(z.imag)] for z in sorted(self.poles, key=lambda z: (z.real, z.imag))],
        }

    @classmethod
    def from_dict(cls, data: dict) -> "LinearModel":
        """Inverse of :meth:`to_dict`."""
        return cls(
            Ac=np.asarray(data["Ac"], dtype=float),
            Bc=np.asarray(data["Bc"], dtype=float).reshape(4, 1),
            A=np.asarray(data["A"], dtype=float),
            B=np.asarray(data["B"], dtype=float).reshape(4, 1),
            dt=float(data["dt"]),
        )


def c2d_zoh(Ac: np.ndarray, Bc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization by the matrix exponential of ``[[A, B], [0, 0]]``."""
    n, k = Bc.shape
    aug = np.zeros((n + k, n + k))
    aug[:n, :n] = Ac
    aug[:n, n:] = Bc
    e = expm(aug * dt)
    return e[:n, :n], e[:n, n:]


def linearize(p: RobotParams, *, rate: float = 200.0) -> LinearModel:
    """Analytic linearization at the upright equilibrium (theta = 0, at rest).

    The dead zone and the Coulomb friction are nonsmooth and left out; u is
    the PWM command in counts, so ``Bc`` carries ``Ku``.

    Parameters
    ----------
    p : RobotParams
    rate : float
        Loop rate for the discretization [Hz].

    Returns
    -------
    LinearModel
    """
    mass = np.array([[p.a11, p.a12], [p.a12, p.a22]])
    minv = np.linalg.inv(mass)
    # Right-hand sides in (theta, v, omega) and u.
    rhs = np.array(
        [
            [0.0, -2 * p.mu0 - 2 * p.mu1 / p.R**2, 2 * p.mu1 / p.R],
            [p.m * p.g * p.l, 2 * p.mu1 / p.R, -2 * p.mu1],
        ]
    )
    gain = np.array([p.Ku / p.R, -p.Ku])
    Ac = np.zeros((4, 4))
    Ac[0, 2] = 1.0
    Ac[1, 3] = 1.0
    Ac[2:, 1:] = minv @ rhs
    Bc = np.zeros((4, 1))
    Bc[2:, 0] = minv @ gain
    dt = 1.0 / rate
    A, B = c2d_zoh(Ac, Bc, dt)
    return LinearModel(Ac=Ac, Bc=Bc, A=A, B=B, dt=dt)
