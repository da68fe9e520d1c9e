"""Performance metrics of closed-loop runs (tilt regulation and control effort).

Definitions, for a run of ``N`` ticks at period ``dt`` with true tilt
``theta_k`` at ``t_k = k dt`` and applied command ``u_k``:

- ``settling_time``: the time after which ``|theta|`` stays within the band
  (default +/-0.01 rad) to the end of the run: ``t_{j+1}`` for the last
  sample ``j`` outside the band, 0 if no sample is outside, ``inf`` if the
  last sample is outside or the robot fell;
- ``overshoot``: with an initial tilt ``theta_0 != 0``, the largest excursion
  to the opposite side, ``max(0, max_k(-sign(theta_0) theta_k))`` [rad];
  with ``theta_0 = 0`` (a push or a disturbance) the peak ``max_k |theta_k|``.
  ``overshoot_ratio`` is ``overshoot / |theta_0|`` (nan if ``theta_0 = 0``);
- ``itae = sum_k t_k |theta_k| dt`` [rad s^2], ``ise = sum_k theta_k^2 dt`` [rad^2 s];
- ``max_abs_u``, ``rms_u`` [counts] of the applied (integer) command;
- ``saturation_fraction``: fraction of ticks whose applied command is at the +/-255 limit;
- ``sum_abs_du = sum_k |u_k - u_{k-1}|`` [counts] (total variation);
- ``max_abs_x`` [m] (true wheel-centre position) and ``final_speed``, the
  magnitude of the mean speed over the last two seconds [m/s] (a limit cycle
  averages out, driving off does not): a tilt-only controller keeps the
  chassis up but lets the robot drive off, which these show;
- ``stabilised``: did not fall and the tilt settled in the band;
  ``drifting``: ``max_abs_x > drift_limit`` (1 m) or ``final_speed > 0.05`` m/s.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from twsbr.errors import ParameterError

__all__ = ["Metrics", "compute_metrics", "tilt_metrics"]


@dataclass(frozen=True)
class Metrics:
    """Metrics of ``B`` runs; every field is an array of shape (B,) (see the module doc)."""

    settling_time: np.ndarray
    overshoot: np.ndarray
    overshoot_ratio: np.ndarray
    itae: np.ndarray
    ise: np.ndarray
    max_abs_u: np.ndarray
    rms_u: np.ndarray
    saturation_fraction: np.ndarray
    sum_abs_du: np.ndarray
    max_abs_x: np.ndarray
    final_speed: np.ndarray
    fell: np.ndarray
    fall_time: np.ndarray
    stabilised: np.ndarray
    drifting: np.ndarray

    @property
    def batch(self) -> int:
        return self.itae.shape[0]

    def row(self, i: int) -> dict:
        """Metrics of element ``i`` as plain Python scalars (inf/nan kept as floats)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)[i]
            out[f.name] = bool(v) if isinstance(v, (bool, np.bool_)) else float(v)
        return out

    def to_dict(self) -> dict:
        """Field -> list (JSON-ready after :func:`twsbr.cli.common.to_jsonable`)."""
        return {f.name: getattr(self, f.name).tolist() for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> "Metrics":
        kw = {}
        for f in fields(cls):
            dtype = bool if f.name in ("fell", "stabilised", "drifting") else float
            kw[f.name] = np.array([np.nan if v is None else v for v in d[f.name]], dtype=dtype)
        return cls(**kw)


def tilt_metrics(t, theta, u, *, saturated=None, x=None, v=None, fell=None, fall_time=None,
                 band: float = 0.01, drift_limit: float = 1.0) -> Metrics:
    """Metrics from arrays.

    Parameters
    ----------
    t : array_like, shape (N,)
        Time of the ticks [s], uniformly spaced.
    theta : array_like, shape (B, N) or (N,)
        Tilt [rad].
    u : array_like, shape (B, N) or (N,)
        Applied command [counts].
    saturated : array_like of bool, shape (B, N), optional
        Clipped ticks; default ``|u| >= 255``.
    x, v : array_like, shape (B, N), optional
        Position [m] and speed [m/s] for the drift metrics (nan without).
    fell : array_like of bool, shape (B,), optional
        Default: ``|theta| > 45 deg`` anywhere.
    fall_time : array_like, shape (B,), optional
    band : float
        Settling band [rad].
    drift_limit : float
        Position beyond which a run counts as drifting [m].

    Returns
    -------
    Metrics
    """
    t = np.asarray(t, dtype=float)
    theta = np.atleast_2d(np.asarray(theta, dtype=float))
    u = np.atleast_2d(np.asarray(u, dtype=float))
    B, N = theta.shape
    if t.shape != (N,) or u.shape != (B, N):
        raise ParameterError(f"metrics need t (N,), theta and u (B, N); got {t.shape}, {theta.shape}, {u.shape}")
    if not band > 0:
        raise ParameterError(f"settling band must be > 0 rad, got {band}")
    dt = float(t[1] - t[0]) if N > 1 else 1.0
    abs_th = np.abs(theta)
    if fell is None:
        fell = np.any(abs_th > np.pi / 4, axis=1)
    fell = np.asarray(fell, dtype=bool).reshape(B)
    if fall_time is None:
        over = abs_th > np.pi / 4
        fall_time = np.where(over.any(axis=1), t[np.argmax(over, axis=1)], np.nan)
    fall_time = np.asarray(fall_time, dtype=float).reshape(B)
    outside = abs_th > band
    any_out = outside.any(axis=1)
    last_out = N - 1 - np.argmax(outside[:, ::-1], axis=1)
    settle = np.where(any_out, np.where(last_out >= N - 1, np.inf, t[np.minimum(last_out + 1, N - 1)]), 0.0)
    settle = np.where(fell, np.inf, settle)
    th0 = theta[:, 0]
    sgn = np.sign(th0)
    opposite = np.maximum(0.0, np.max(-sgn[:, None] * theta, axis=1))
    overshoot = np.where(sgn != 0, opposite, abs_th.max(axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(sgn != 0, overshoot / np.abs(th0), np.nan)
    itae = np.sum(t[None, :] * abs_th, axis=1) * dt
    ise = np.sum(theta * theta, axis=1) * dt
    abs_u = np.abs(u)
    if saturated is None:
        saturated = abs_u >= 255
    saturated = np.asarray(saturated, dtype=bool).reshape(B, N)
    du = np.abs(np.diff(u, axis=1)).sum(axis=1) if N > 1 else np.zeros(B)
    if x is not None:
        max_x = np.max(np.abs(np.asarray(x, dtype=float)), axis=1)
    else:
        max_x = np.full(B, np.nan)
    if v is not None:
        n_last = max(1, min(N, int(round(2.0 / dt))))
        final_speed = np.abs(np.mean(np.asarray(v, dtype=float)[:, -n_last:], axis=1))
    else:
        final_speed = np.full(B, np.nan)
    drifting = (max_x > drift_limit) | (final_speed > 0.05)
    return Metrics(
        settling_time=settle,
        overshoot=overshoot,
        overshoot_ratio=ratio,
        itae=itae,
        ise=ise,
        max_abs_u=abs_u.max(axis=1),
        rms_u=np.sqrt(np.mean(u * u, axis=1)),
        saturation_fraction=saturated.mean(axis=1),
        sum_abs_du=du,
        max_abs_x=max_x,
        final_speed=final_speed,
        fell=fell,
        fall_time=fall_time,
        stabilised=~fell & np.isfinite(settle),
        drifting=drifting & ~fell,
    )


def compute_metrics(result, *, band: float = 0.01, drift_limit: float = 1.0) -> Metrics:
    """Metrics of a :class:`~twsbr.plant.result.SimResult`, on the *true* tilt.

    Parameters
    ----------
    result : SimResult
    band : float
        Settling band [rad].
    drift_limit : float
        Position beyond which a run counts as drifting [m].
    """
    st = result.states
    return tilt_metrics(result.t, st[:, :, 1], result.u, saturated=result.saturated, x=st[:, :, 0],
                        v=st[:, :, 2], fell=result.fell, fall_time=result.fall_time, band=band,
                        drift_limit=drift_limit)
