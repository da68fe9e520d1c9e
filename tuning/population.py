"""Population controllers: many candidate controllers driving one lockstep batch.

A generation of the search is one batched simulation: ``P`` candidates x
``m`` runs each (``m`` = plants x scenarios), batch element ``b = p m + j``.
The controllers here hold one parameter set per candidate as ``(P, 1)``
arrays and keep their state as ``(P, m)`` arrays, so one tick of the whole
generation is a few dozen numpy operations, whatever ``P`` is.

- :class:`FloatFLCBank`: the fuzzy controller structure of
  :class:`twsbr.fuzzy.description.ControllerDescription` in floating point,
  with each candidate's FIS sampled once on a grid through its set vertices
  (refined ``subdiv`` times) and interpolated bilinearly. For a zero-order
  Sugeno FIS with product AND on triangular partitions the table is exact;
  for Mamdani systems the grid error is measured by :func:`table_error`.
- :class:`PDBank`: PD on tilt and tilt rate plus the same wheel-speed path,
  the best-PD baseline's structure (a linear surface instead of the FIS).
"""

from __future__ import annotations

import numpy as np

from twsbr.errors import ParameterError
from twsbr.plant.control import Controller, Measurements
from twsbr.tuning.fastfis import surface

__all__ = ["FlcTables", "FloatFLCBank", "PDBank", "flc_tables", "table_error", "grid_points"]

_LIMIT = 255.0


def grid_points(var, subdiv: int) -> np.ndarray:
    """Breakpoints of a variable's table axis: universe ends and set vertices, each cell split ``subdiv`` times.

    Returns
    -------
    ndarray, shape (K,)
        Non-decreasing (duplicates possible when a vertex sits on an end).
    """
    lo, hi = var.lo, var.hi
    v = np.asarray(var.vertices(), dtype=float)
    v = v[np.isfinite(v) & (v > lo) & (v < hi)]
    knots = np.concatenate([[lo], np.unique(v), [hi]])
    if subdiv <= 1:
        return knots
    f = np.arange(subdiv) / subdiv
    inner = (knots[:-1, None] + f[None, :] * np.diff(knots)[:, None]).ravel()
    return np.concatenate([inner, [hi]])


class FlcTables:
    """Sampled FIS surfaces of ``P`` candidates on their own grids.

    Attributes
    ----------
    be : ndarray, shape (P, Ke)
        e-axis breakpoints [universe units], non-decreasing per row.
    bd : ndarray, shape (P, Kd)
        de-axis breakpoints.
    values : ndarray, shape (P, Ke * Kd)
        FIS output at the grid points, row-major (e index major) [output universe units].
    """

    def __init__(self, be: np.ndarray, bd: np.ndarray, values: np.ndarray):
        self.be = np.asarray(be, dtype=float)
        self.bd = np.asarray(bd, dtype=float)
        self.values = np.asarray(values, dtype=float)
        P, ke = self.be.shape
        kd = self.bd.shape[1]
        if self.values.shape != (P, ke * kd):
            raise ParameterError(f"table values {self.values.shape} do not match the grids ({P}, {ke}x{kd})")

    def __len__(self) -> int:
        return self.be.shape[0]


def _pad(rows):
    n = max(len(r) for r in rows)
    return np.stack([np.concatenate([r, np.full(n - len(r), r[-1])]) for r in rows])


def flc_tables(fises, *, subdiv: int = 3) -> FlcTables:
    """Sample each FIS on its vertex grid (``subdiv`` points per cell).

    Parameters
    ----------
    fises : sequence of twsbr.fuzzy.fis.FIS
    subdiv : int
        Cells per interval between consecutive vertices.
    """
    be_rows, bd_rows, vals = [], [], []
    for fis in fises:
        ge = grid_points(fis.inputs[0], subdiv)
        gd = grid_points(fis.inputs[1], subdiv)
        be_rows.append(ge)
        bd_rows.append(gd)
    be, bd = _pad(be_rows), _pad(bd_rows)
    for fis, ge, gd in zip(fises, be, bd):
        E, D = np.meshgrid(ge, gd, indexing="ij")
        vals.append(surface(fis, E, D).ravel())
    return FlcTables(be, bd, np.stack(vals))


def _locate(bp: np.ndarray, x: np.ndarray):
    """Cell index and fraction of ``x`` (P, m) on per-row breakpoints ``bp`` (P, K).

    One ``searchsorted`` over all rows: row ``r`` is offset by ``r * span``,
    which keeps the concatenation sorted (inputs are clipped to the rows' ranges).
    """
    P, K = bp.shape
    span = 4.0 * (float(np.max(np.abs(bp))) + 1.0)
    off = (np.arange(P) * span)[:, None]
    flat = bp.ravel()
    i = np.searchsorted((bp + off).ravel(), x + off, side="right") - 1 - (np.arange(P) * K)[:, None]
    np.clip(i, 0, K - 2, out=i)
    k = i + (np.arange(P) * K)[:, None]
    lo = flat[k]
    w = flat[k + 1] - lo
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(w > 0, (x - lo) / w, 0.0)
    np.clip(f, 0.0, 1.0, out=f)
    return i, f


def interpolate(tables: FlcTables, xe: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of each candidate's table at its runs' inputs, (P, m) -> (P, m)."""
    kd = tables.bd.shape[1]
    i, fe = _locate(tables.be, xe)
    j, fd = _locate(tables.bd, xd)
    v = tables.values
    base = i * kd + j + (np.arange(v.shape[0]) * v.shape[1])[:, None]
    flat = v.ravel()
    v00 = flat[base]
    v01 = flat[base + 1]
    v10 = flat[base + kd]
    v11 = flat[base + kd + 1]
    a = v00 + fd * (v01 - v00)
    b = v10 + fd * (v11 - v10)
    return a + fe * (b - a)


def table_error(fis, *, subdiv: int = 3, n: int = 201) -> float:
    """Largest |table - exact FIS| on an independent ``n`` x ``n`` grid, as a fraction of the output range."""
    t = flc_tables([fis], subdiv=subdiv)
    e = np.linspace(fis.inputs[0].lo, fis.inputs[0].hi, n)
    d = np.linspace(fis.inputs[1].lo, fis.inputs[1].hi, n)
    E, D = np.meshgrid(e, d, indexing="ij")
    approx = interpolate(t, E.reshape(1, -1), D.reshape(1, -1)).reshape(E.shape)
    exact = fis.evaluate(E, D)
    lo, hi = fis.output_range
    return float(np.max(np.abs(approx - exact)) / (hi - lo))


def _col(values, P: int, name: str) -> np.ndarray:
    a = np.asarray(values, dtype=float).reshape(-1)
    if a.size == 1:
        a = np.full(P, a[0])
    if a.shape != (P,) or not np.all(np.isfinite(a)):
        raise ParameterError(f"{name}: need {P} finite values, got shape {a.shape}")
    return a.reshape(P, 1)


class _SpeedPathMixin:
    """The description's wheel-speed path on (P, m) state arrays."""

    def _speed_reset(self, P, m):
        self._vf = np.zeros((P, m))
        self._p = np.zeros((P, m))

    def _speed_term(self, v, dt):
        alpha = dt / (self.tau + dt)
        self._vf += alpha * (v - self._vf)
        self._p += v * dt
        with np.errstate(divide="ignore", invalid="ignore"):
            plim = np.where(self.Kx > 0, self.speed_limit / self.Kx, np.inf)
        np.clip(self._p, -plim, plim, out=self._p)
        return np.clip(self.Kv * self._vf + self.Kx * self._p, -self.speed_limit, self.speed_limit)


class FloatFLCBank(Controller, _SpeedPathMixin):
    """``P`` fuzzy controllers (floating point, tabulated FIS) on ``P x m`` runs.

    The structure is :class:`~twsbr.fuzzy.description.ControllerDescription`'s
    (``de`` from the gyro, conditional anti-windup, speed path added to u).

    Parameters
    ----------
    tables : FlcTables
        The candidates' FIS surfaces.
    e_range, d_range : ndarray, shape (P, 2)
        Input universes ``(lo, hi)``.
    Kp, Kd, Ki, Ku : array_like, shape (P,)
        Gains (see the description).
    Kv, Kx, tau : array_like, shape (P,)
        Speed path.
    full_scale : float
        Counts per universe unit.
    integral_limit, speed_limit : float
        Clamps [counts].
    """

    def __init__(self, tables: FlcTables, e_range, d_range, *, Kp, Kd, Ki, Ku, Kv, Kx, tau,
                 full_scale: float = _LIMIT, integral_limit: float = _LIMIT, speed_limit: float = _LIMIT):
        P = len(tables)
        self.tables = tables
        self.P = P
        er = np.asarray(e_range, dtype=float).reshape(P, 2)
        dr = np.asarray(d_range, dtype=float).reshape(P, 2)
        self.e_lo, self.e_hi = er[:, :1], er[:, 1:]
        self.d_lo, self.d_hi = dr[:, :1], dr[:, 1:]
        self.S = float(full_scale)
        self.kp_s = _col(Kp, P, "Kp") / self.S
        self.kd_s = _col(Kd, P, "Kd") / self.S
        self.Ki = _col(Ki, P, "Ki")
        self.out_gain = _col(Ku, P, "Ku") * self.S
        self.Kv, self.Kx, self.tau = _col(Kv, P, "Kv"), _col(Kx, P, "Kx"), _col(tau, P, "tau")
        self.integral_limit = float(integral_limit)
        self.speed_limit = float(speed_limit)

    @classmethod
    def from_descriptions(cls, descs, *, subdiv: int = 3) -> "FloatFLCBank":
        """A bank of :class:`~twsbr.fuzzy.description.ControllerDescription` (gyro ``de`` only)."""
        descs = list(descs)
        for d in descs:
            if d.de_source != "gyro":
                raise ParameterError("the population FLC supports de_source='gyro' only")
            if d.anti_windup != "conditional":
                raise ParameterError("the population FLC supports conditional anti-windup only")
        first = descs[0]
        if any(d.full_scale != first.full_scale or d.integral_limit != first.integral_limit
               or d.speed.limit != first.speed.limit for d in descs):
            raise ParameterError("the population FLC needs a common full scale and clamps")
        tables = flc_tables([d.fis for d in descs], subdiv=subdiv)
        g = lambda f: [f(d) for d in descs]  # noqa: E731
        return cls(tables, g(lambda d: (d.fis.inputs[0].lo, d.fis.inputs[0].hi)),
                   g(lambda d: (d.fis.inputs[1].lo, d.fis.inputs[1].hi)),
                   Kp=g(lambda d: d.Kp), Kd=g(lambda d: d.Kd), Ki=g(lambda d: d.Ki), Ku=g(lambda d: d.Ku),
                   Kv=g(lambda d: d.speed.Kv), Kx=g(lambda d: d.speed.Kx), tau=g(lambda d: d.speed.tau),
                   full_scale=first.full_scale, integral_limit=first.integral_limit,
                   speed_limit=first.speed.limit)

    def reset(self, batch: int) -> None:
        if batch % self.P:
            raise ParameterError(f"batch of {batch} is not a multiple of {self.P} candidates")
        m = batch // self.P
        self.m = m
        self._I = np.zeros((self.P, m))
        self._s_prev = np.zeros((self.P, m))
        self._speed_reset(self.P, m)

    def step(self, meas: Measurements) -> np.ndarray:
        P, m = self.P, self.m
        e = meas.theta.reshape(P, m)
        de = meas.omega.reshape(P, m)
        xe = np.clip(self.kp_s * e, self.e_lo, self.e_hi)
        xd = np.clip(self.kd_s * de, self.d_lo, self.d_hi)
        uf = self.out_gain * interpolate(self.tables, xe, xd)
        # Integral with conditional anti-windup (the previous unclipped sum) and clamp.
        blocked = ((self._s_prev > _LIMIT) & (e > 0)) | ((self._s_prev < -_LIMIT) & (e < 0))
        self._I += np.where(blocked, 0.0, e * meas.dt)
        with np.errstate(divide="ignore", invalid="ignore"):
            ilim = np.where(self.Ki > 0, self.integral_limit / self.Ki, np.inf)
        np.clip(self._I, -ilim, ilim, out=self._I)
        u = uf + self.Ki * self._I + self._speed_term(meas.speed.reshape(P, m), meas.dt)
        self._s_prev = u.copy()
        np.clip(u, -_LIMIT, _LIMIT, out=u)
        return u.reshape(-1)


class PDBank(Controller, _SpeedPathMixin):
    """``P`` PD controllers with the FLC's wheel-speed path on ``P x m`` runs.

    ``u = clip(Kp theta + Kd omega + clip(Kv v_f + Kx p), +-255)`` with the
    speed path of the fuzzy controller description (low-passed speed
    ``v_f``, position ``p`` the integral of the speed).

    Parameters
    ----------
    Kp, Kd, Kv, Kx, tau : array_like, shape (P,)
    speed_limit : float
    """

    def __init__(self, *, Kp, Kd, Kv, Kx, tau, speed_limit: float = _LIMIT):
        P = np.asarray(Kp).size
        self.P = P
        self.Kp, self.Kd = _col(Kp, P, "Kp"), _col(Kd, P, "Kd")
        self.Kv, self.Kx, self.tau = _col(Kv, P, "Kv"), _col(Kx, P, "Kx"), _col(tau, P, "tau")
        self.speed_limit = float(speed_limit)

    def reset(self, batch: int) -> None:
        if batch % self.P:
            raise ParameterError(f"batch of {batch} is not a multiple of {self.P} candidates")
        self.m = batch // self.P
        self._speed_reset(self.P, self.m)

    def step(self, meas: Measurements) -> np.ndarray:
        P, m = self.P, self.m
        u = self.Kp * meas.theta.reshape(P, m) + self.Kd * meas.omega.reshape(P, m)
        u += self._speed_term(meas.speed.reshape(P, m), meas.dt)
        np.clip(u, -_LIMIT, _LIMIT, out=u)
        return u.reshape(-1)
