"""The 2-D lookup table of the fuzzy PD term, and its bit-exact integer lookup.

A :class:`Lut` holds, for each input axis, int16 breakpoints in *axis LSB*
(``q = x * scale`` for a universe coordinate ``x``) with per-segment
reciprocals, and an int16 table of ``u_F`` values in units of
``2**-value_shift`` PWM counts. :func:`lookup` is the integer algorithm of
docs/fixed_point.md ("Table lookup"), vectorized; :meth:`Lut.interpolate`
is the same bilinear interpolant in exact real arithmetic (used to fit and
to measure the table itself).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from twsbr.errors import FileFormatError, ParameterError

__all__ = ["FRAC_BITS", "FRAC_ONE", "TABLE_MAX", "AXIS_MAX", "BUCKETS", "Axis", "Lut", "bucket_shift", "reciprocals",
           "lookup", "segment_fraction", "bilinear", "interp_weights", "grid_weights", "interpolate_grid"]

#: Bits of the interpolation fractions (a fraction runs 0..256).
FRAC_BITS = 8
FRAC_ONE = 1 << FRAC_BITS
#: Largest table magnitude: differences of two values then fit in int16.
TABLE_MAX = 16383
#: Largest breakpoint magnitude [axis LSB].
AXIS_MAX = 16384
_RCP_MAX = 65535
_RSH_MAX = 22


#: The firmware's segment search starts from a bucket index of fewer than this many buckets per axis.
BUCKETS = 128


def bucket_shift(lo: int, hi: int) -> int:
    """The firmware's bucket width ``2**shift`` [axis LSB] for an axis from ``lo`` to ``hi``.

    The smallest ``shift`` with ``(hi - lo) >> shift < BUCKETS``. A segment
    search steps forward at most once per bucket when no segment is
    narrower than a bucket.
    """
    shift = 0
    while ((int(hi) - int(lo)) >> shift) >= BUCKETS:
        shift += 1
    return shift


def reciprocals(bp: np.ndarray) -> tuple[np.ndarray, int]:
    """Per-segment reciprocals and the axis shift of the fraction computation.

    ``rcp[i] = round(2**(FRAC_BITS + rsh) / (bp[i+1] - bp[i]))`` (round half
    up), with the largest ``rsh <= 22`` that keeps every ``rcp`` <= 65535 (then
    ``(q - bp[i]) * rcp[i] + 2**(rsh-1) < 2**31``).

    Returns
    -------
    rcp : ndarray of int64, shape (n - 1,)
    rsh : int
    """
    bp = np.asarray(bp, dtype=np.int64)
    w = np.diff(bp)
    if w.size == 0 or np.any(w <= 0):
        raise ParameterError("breakpoints must be strictly increasing (at least 2)")
    wmin = int(w.min())
    rsh = _RSH_MAX
    while rsh > 0 and (((1 << (FRAC_BITS + rsh)) + wmin // 2) // wmin) > _RCP_MAX:
        rsh -= 1
    num = 1 << (FRAC_BITS + rsh)
    rcp = (num + w // 2) // w  # round(num / w), half up
    return rcp.astype(np.int64), rsh


def segment_fraction(q: np.ndarray, bp: np.ndarray, rcp: np.ndarray, rsh: int) -> tuple[np.ndarray, np.ndarray]:
    """Segment index and 8-bit fraction of axis values ``q`` (int64, inside ``[bp[0], bp[-1]]``).

    ``i`` is the largest index in ``[0, n-2]`` with ``bp[i] <= q``;
    ``f = min(((q - bp[i]) * rcp[i] + 2**(rsh-1)) >> rsh, 256)``.
    """
    n = bp.size
    i = np.searchsorted(bp, q, side="right") - 1
    np.clip(i, 0, n - 2, out=i)
    d = q - bp[i]
    rnd = (1 << (rsh - 1)) if rsh > 0 else 0
    f = (d * rcp[i] + rnd) >> rsh
    np.minimum(f, FRAC_ONE, out=f)
    return i, f


def lookup(lut: "Lut", qe: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Bit-exact integer bilinear lookup (docs/fixed_point.md), int64 in, int64 out.

    ``qe``, ``qd`` must already be saturated to the axis ranges. Returns the
    table value in units of ``2**-value_shift`` counts.
    """
    e, d = lut.e, lut.d
    ie, fe = segment_fraction(qe, e.bp_array, e.rcp_array, e.rsh)
    jd, fd = segment_fraction(qd, d.bp_array, d.rcp_array, d.rsh)
    t = lut.table_flat
    nd = d.n
    k = ie * nd + jd
    a, b = t[k], t[k + 1]
    c, dd = t[k + nd], t[k + nd + 1]
    half = FRAC_ONE >> 1
    r0 = a + (((b - a) * fd + half) >> FRAC_BITS)
    r1 = c + (((dd - c) * fd + half) >> FRAC_BITS)
    return r0 + (((r1 - r0) * fe + half) >> FRAC_BITS)


@dataclass(frozen=True)
class Axis:
    """One table axis.

    Parameters
    ----------
    name : str
        Input name (``e`` or ``de``).
    scale : float
        Axis LSB per universe unit: ``q = round(x * scale)``.
    bp : tuple of int
        Strictly increasing breakpoints [axis LSB]; ``bp[0]`` and ``bp[-1]``
        are the universe ends (the saturation limits of ``q``).
    """

    name: str
    scale: float
    bp: tuple[int, ...]
    rcp: tuple[int, ...] = field(init=False)
    rsh: int = field(init=False)

    def __post_init__(self) -> None:
        bp = tuple(int(b) for b in self.bp)
        if len(bp) < 2:
            raise ParameterError(f"axis {self.name!r}: need at least 2 breakpoints")
        if any(b1 <= b0 for b0, b1 in zip(bp[:-1], bp[1:])):
            raise ParameterError(f"axis {self.name!r}: breakpoints not strictly increasing")
        if max(abs(bp[0]), abs(bp[-1])) > AXIS_MAX:
            raise ParameterError(f"axis {self.name!r}: breakpoints beyond +-{AXIS_MAX}")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise ParameterError(f"axis {self.name!r}: scale must be > 0")
        object.__setattr__(self, "bp", bp)
        object.__setattr__(self, "scale", float(self.scale))
        rcp, rsh = reciprocals(np.array(bp))
        object.__setattr__(self, "rcp", tuple(int(r) for r in rcp))
        object.__setattr__(self, "rsh", int(rsh))

    @property
    def n(self) -> int:
        return len(self.bp)

    @property
    def lo(self) -> int:
        return self.bp[0]

    @property
    def hi(self) -> int:
        return self.bp[-1]

    @property
    def bp_array(self) -> np.ndarray:
        return np.array(self.bp, dtype=np.int64)

    @property
    def rcp_array(self) -> np.ndarray:
        return np.array(self.rcp, dtype=np.int64)

    def universe_points(self) -> np.ndarray:
        """Breakpoints in universe units (``bp / scale``)."""
        return np.array(self.bp, dtype=float) / self.scale

    def to_dict(self) -> dict:
        return {"name": self.name, "scale": self.scale, "breakpoints": list(self.bp),
                "reciprocals": list(self.rcp), "rsh": self.rsh}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Axis":
        try:
            ax = cls(name=d["name"], scale=d["scale"], bp=tuple(d["breakpoints"]))
        except (KeyError, TypeError) as exc:
            raise FileFormatError(f"lookup-table axis: malformed ({exc})") from None
        if "reciprocals" in d and (list(d["reciprocals"]) != list(ax.rcp) or d.get("rsh") != ax.rsh):
            raise FileFormatError(f"lookup-table axis {ax.name!r}: stored reciprocals do not match the breakpoints")
        return ax


@dataclass(frozen=True)
class Lut:
    """The compiled table of ``u_F`` over ``(q_e, q_d)``.

    Parameters
    ----------
    e, d : Axis
        The two axes (rows: e, columns: de).
    table : tuple of tuple of int
        ``table[i][j]`` at ``(e.bp[i], d.bp[j])`` [2**-value_shift counts], |v| <= 16383.
    value_shift : int
        Fraction bits of the table values (0..8).
    grid : str
        How the breakpoints were chosen (``uniform``, ``aligned``, ``optimized``, ``exact``).
    stats : dict
        Accuracy figures from the compiler (informative).
    """

    e: Axis
    d: Axis
    table: tuple[tuple[int, ...], ...]
    value_shift: int
    grid: str = "aligned"
    stats: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.table)
        if t.shape != (self.e.n, self.d.n):
            raise ParameterError(f"table shape {t.shape} does not match the axes ({self.e.n}, {self.d.n})")
        if t.dtype.kind not in "iu" and not np.all(t == np.round(t)):
            raise ParameterError("table values must be integers")
        t = t.astype(np.int64)
        if np.any(np.abs(t) > TABLE_MAX):
            raise ParameterError(f"table values beyond +-{TABLE_MAX}")
        if not 0 <= int(self.value_shift) <= 8:
            raise ParameterError("value_shift must be in 0..8")
        object.__setattr__(self, "table", tuple(tuple(int(v) for v in row) for row in t))
        object.__setattr__(self, "value_shift", int(self.value_shift))
        object.__setattr__(self, "_flat", t.ravel())

    @property
    def table_flat(self) -> np.ndarray:
        """Row-major int64 copy of the table (``k = i * n_d + j``)."""
        return self._flat  # type: ignore[attr-defined]

    @property
    def value_lsb(self) -> float:
        """Counts per table LSB."""
        return 2.0 ** -self.value_shift

    @property
    def nbytes(self) -> int:
        """Flash bytes: int16 table and breakpoints, uint16 reciprocals."""
        return 2 * (self.e.n * self.d.n + self.e.n + self.d.n + (self.e.n - 1) + (self.d.n - 1))

    def interpolate(self, xe: Any, xd: Any, values: np.ndarray | None = None) -> np.ndarray:
        """Exact real bilinear interpolation at universe coordinates [counts].

        Parameters
        ----------
        xe, xd : array_like
            Inputs in universe units (clipped to the table range).
        values : ndarray, optional
            Real table values [counts] to use instead of the stored ones.
        """
        xe, xd = np.broadcast_arrays(np.asarray(xe, dtype=float), np.asarray(xd, dtype=float))
        vals = self.table_flat * self.value_lsb if values is None else np.asarray(values, float).ravel()
        out = bilinear(self.e.universe_points(), self.d.universe_points(), vals, xe.ravel(), xd.ravel())
        return out.reshape(xe.shape)

    def to_dict(self) -> dict:
        return {"grid": self.grid, "value_shift": self.value_shift, "axes": [self.e.to_dict(), self.d.to_dict()],
                "table": [list(r) for r in self.table], "bytes": self.nbytes, "stats": self.stats}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Lut":
        try:
            e, dd = (Axis.from_dict(a) for a in d["axes"])
            return cls(e=e, d=dd, table=tuple(tuple(r) for r in d["table"]), value_shift=d["value_shift"],
                       grid=d.get("grid", "aligned"), stats=dict(d.get("stats", {})))
        except (KeyError, TypeError, ValueError) as exc:
            raise FileFormatError(f"lookup table: malformed ({exc})") from None


def interp_weights(bp: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segment index and real fraction of ``x`` on breakpoints ``bp`` (clipped to the range)."""
    x = np.clip(x, bp[0], bp[-1])
    i = np.clip(np.searchsorted(bp, x, side="right") - 1, 0, len(bp) - 2)
    return i, (x - bp[i]) / (bp[i + 1] - bp[i])


def bilinear(be: np.ndarray, bd: np.ndarray, values: np.ndarray, xe: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """Real bilinear interpolation of row-major ``values`` on the grid ``be x bd``."""
    i, te = interp_weights(be, xe)
    j, td = interp_weights(bd, xd)
    nd = len(bd)
    k = i * nd + j
    v = values
    top = v[k] + (v[k + 1] - v[k]) * td
    bot = v[k + nd] + (v[k + nd + 1] - v[k + nd]) * td
    return top + (bot - top) * te


def grid_weights(bp: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Dense 1-D interpolation matrix ``W`` (len(x), len(bp)): ``W @ values`` interpolates linearly."""
    i, t = interp_weights(np.asarray(bp, float), np.asarray(x, float))
    W = np.zeros((len(x), len(bp)))
    rows = np.arange(len(x))
    W[rows, i] = 1.0 - t
    W[rows, i + 1] += t
    return W


def interpolate_grid(be: np.ndarray, bd: np.ndarray, values: np.ndarray, ge: np.ndarray, gd: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of ``values`` (n_e, n_d) on the tensor grid ``ge x gd``: shape (len(ge), len(gd))."""
    return grid_weights(be, ge) @ np.asarray(values, float).reshape(len(be), len(bd)) @ grid_weights(bd, gd).T
