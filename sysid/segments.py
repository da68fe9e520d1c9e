"""Splitting logs into continuous segments, and sampling checks.

A log is cut wherever the data stop describing one continuous run of the
balancing robot: at falls (tilt beyond ``fall_angle``, or the firmware's
``fallen``/``motor_cut`` flags), at rows with NaN in a needed column, and at
gaps in the time column (an interval longer than ``gap_factor`` times the
median). The time column is trusted over the nominal rate. Every
identification step works on the resulting segments.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from twsbr.errors import IdentificationError

__all__ = [
    "FALL_FLAGS",
    "Segment",
    "SamplingStats",
    "SegmentSplit",
    "sampling_stats",
    "split_segments",
    "resample_uniform",
    "segment_frames",
]

#: TELEMETRY flag bits that mark rows where the robot is not balancing (fallen, motor_cut).
FALL_FLAGS = 0x04 | 0x08


@dataclass(frozen=True)
class Segment:
    """One continuous stretch of a log.

    Attributes
    ----------
    start, stop : int
        Row positions ``[start, stop)`` in the log table.
    t0, t1 : float
        Times of the first and last row [s].
    log : int
        Index of the log the segment came from (several logs may be given).
    """

    start: int
    stop: int
    t0: float
    t1: float
    log: int = 0

    @property
    def n(self) -> int:
        """Number of rows."""
        return self.stop - self.start

    @property
    def duration(self) -> float:
        """Duration [s]."""
        return self.t1 - self.t0

    def to_dict(self) -> dict:
        return {"start": self.start, "stop": self.stop, "t0": self.t0, "t1": self.t1, "log": self.log}

    @classmethod
    def from_dict(cls, d: dict) -> "Segment":
        return cls(int(d["start"]), int(d["stop"]), float(d["t0"]), float(d["t1"]), int(d.get("log", 0)))


@dataclass(frozen=True)
class SamplingStats:
    """Statistics of a time column.

    Attributes
    ----------
    dt : float
        Median sample interval [s].
    rate : float
        ``1 / dt`` [Hz].
    jitter : float
        Relative spread of the intervals (median absolute deviation / dt).
    gaps : int
        Intervals longer than ``gap_factor * dt``.
    max_gap : float
        Longest interval [s].
    backwards : int
        Intervals that are zero or negative (non-monotonic time).
    """

    dt: float
    rate: float
    jitter: float
    gaps: int
    max_gap: float
    backwards: int

    @property
    def irregular(self) -> bool:
        """Sampling is not uniform enough to treat as a fixed-rate series."""
        return self.gaps > 0 or self.jitter > 0.05 or self.backwards > 0

    def to_dict(self) -> dict:
        return {"dt": self.dt, "rate": self.rate, "jitter": self.jitter, "gaps": self.gaps,
                "max_gap": self.max_gap, "backwards": self.backwards, "irregular": self.irregular}


@dataclass(frozen=True)
class SegmentSplit:
    """The result of :func:`split_segments`.

    Attributes
    ----------
    segments : tuple of Segment
        The usable segments, each at least ``min_duration`` long.
    sampling : SamplingStats
    falls : int
        Number of falls (stretches of fallen rows) found.
    dropped : int
        Rows not in any segment.
    short : int
        Segments discarded for being shorter than ``min_duration``.
    """

    segments: tuple
    sampling: SamplingStats
    falls: int
    dropped: int
    short: int
    messages: tuple = field(default_factory=tuple)

    @property
    def total_duration(self) -> float:
        return float(sum(s.duration for s in self.segments))

    def to_dict(self) -> dict:
        return {"segments": [s.to_dict() for s in self.segments], "sampling": self.sampling.to_dict(),
                "falls": self.falls, "dropped": self.dropped, "short": self.short, "messages": list(self.messages)}


def sampling_stats(t, *, gap_factor: float = 1.5) -> SamplingStats:
    """Sampling statistics of a time column ``t`` (N,) [s]."""
    t = np.asarray(t, dtype=float)
    if t.size < 3:
        raise IdentificationError(f"the log has {t.size} rows; too short to identify anything")
    d = np.diff(t)
    fin = np.isfinite(d)
    pos = d[fin & (d > 0)]
    if pos.size == 0:
        raise IdentificationError("the time column does not increase; check the t column or give --rate")
    dt = float(np.median(pos))
    jitter = float(np.median(np.abs(pos - dt)) / dt)
    gaps = int(np.sum(d[fin] > gap_factor * dt))
    return SamplingStats(dt=dt, rate=1.0 / dt, jitter=jitter, gaps=gaps, max_gap=float(np.max(pos)),
                         backwards=int(np.sum(~fin) + np.sum(d[fin] <= 0)))


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of the runs of True in a boolean array."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def split_segments(df: pd.DataFrame, *, columns=("t", "u", "theta", "omega"), fall_angle: float = 0.6,
                   center: float = 0.0, margin: float = 0.1, min_duration: float = 2.0,
                   gap_factor: float = 1.5, log: int = 0) -> SegmentSplit:
    """Split a canonical log into continuous segments.

    Parameters
    ----------
    df : pandas.DataFrame
        Canonical log table (columns ``t, u, theta, omega, ...``).
    columns : sequence of str
        Columns that must be finite in every used row (those missing from the
        table are ignored).
    fall_angle : float
        Tilt beyond which the robot has fallen, measured from ``center`` [rad].
    center : float
        Equilibrium tilt (0 upright, pi for a robot hung upside down) [rad].
    margin : float
        Time dropped on each side of a fall [s].
    min_duration : float
        Shorter segments are discarded [s].
    gap_factor : float
        A time step longer than this many median steps is a gap.
    log : int
        Log index stored in the segments.

    Returns
    -------
    SegmentSplit
    """
    if "t" not in df.columns:
        raise IdentificationError("the log has no time column t; give the sample rate with --rate")
    t = df["t"].to_numpy(dtype=float)
    stats = sampling_stats(t, gap_factor=gap_factor)
    n = len(t)
    good = np.isfinite(t)
    for name in columns:
        if name in df.columns:
            good &= np.isfinite(df[name].to_numpy(dtype=float))
    fallen = np.zeros(n, dtype=bool)
    if "theta" in df.columns:
        th = df["theta"].to_numpy(dtype=float)
        dev = np.angle(np.exp(1j * (th - center)))
        fallen |= np.abs(np.nan_to_num(dev, nan=0.0)) > fall_angle
    if "flags" in df.columns:
        fl = pd.to_numeric(df["flags"], errors="coerce").fillna(0).to_numpy().astype(np.int64)
        fallen |= (fl & FALL_FLAGS) != 0
    if "fall" in df.columns:
        fallen |= pd.to_numeric(df["fall"], errors="coerce").fillna(0).to_numpy() != 0
    falls = len(_runs(fallen))
    if falls and margin > 0:
        k = max(int(round(margin / stats.dt)), 1)
        widened = fallen.copy()
        for a, b in _runs(fallen):
            widened[max(a - k, 0):min(b + k, n)] = True
        fallen = widened
    good &= ~fallen
    # Cut at gaps and at non-increasing time: mark the row after the break as a new start.
    d = np.diff(t)
    brk = np.zeros(n, dtype=bool)
    brk[1:] = ~np.isfinite(d) | (d <= 0) | (d > gap_factor * stats.dt)
    segments, short = [], 0
    for a, b in _runs(good):
        cuts = [a] + [i for i in np.flatnonzero(brk[a + 1:b]) + a + 1] + [b]
        for s0, s1 in zip(cuts[:-1], cuts[1:]):
            if s1 - s0 < 2:
                short += 1
                continue
            seg = Segment(int(s0), int(s1), float(t[s0]), float(t[s1 - 1]), log)
            if seg.duration + stats.dt < min_duration:
                short += 1
                continue
            segments.append(seg)
    used = sum(s.n for s in segments)
    msgs = []
    if falls:
        msgs.append(f"{falls} fall(s) found; the log was split into segments at them")
    if stats.gaps:
        msgs.append(f"{stats.gaps} gap(s) in the time column (longest {stats.max_gap:.3g} s, median step "
                    f"{stats.dt:.3g} s); the log was split at them")
    if stats.backwards:
        msgs.append(f"{stats.backwards} non-increasing time step(s); the log was split at them")
    return SegmentSplit(tuple(segments), stats, falls, n - used, short, tuple(msgs))


def segment_frames(df: pd.DataFrame, split: SegmentSplit) -> list[pd.DataFrame]:
    """The segments of ``split`` as separate tables (index reset)."""
    return [df.iloc[s.start:s.stop].reset_index(drop=True) for s in split.segments]


def resample_uniform(df: pd.DataFrame, *, rate: float | None = None, max_fill: int = 4,
                     hold_columns=("u", "r")) -> tuple[list[pd.DataFrame], dict]:
    """Resample an irregular log onto a uniform time grid.

    Short gaps (up to ``max_fill`` missing samples) are filled: linearly for the
    outputs, by the previous value (zero-order hold) for the input columns
    ``hold_columns``. Longer gaps split the log.

    Parameters
    ----------
    df : pandas.DataFrame
        Canonical table with a ``t`` column; numeric columns are resampled.
    rate : float, optional
        Grid rate [Hz]; default: the median rate of the time column.
    max_fill : int
        Longest run of missing samples that is interpolated.

    Returns
    -------
    pieces : list of pandas.DataFrame
        Uniformly sampled tables.
    info : dict
        ``rate``, ``filled`` (samples interpolated) and ``pieces``.
    """
    t = df["t"].to_numpy(dtype=float)
    order = np.argsort(t, kind="stable")
    d = df.iloc[order]
    t = t[order]
    keep = np.concatenate([[True], np.diff(t) > 0]) & np.isfinite(t)
    d, t = d[keep], t[keep]
    stats = sampling_stats(t)
    dt = 1.0 / rate if rate else stats.dt
    cols = [c for c in d.columns if c != "t" and pd.api.types.is_numeric_dtype(d[c])]
    # Split at gaps too long to fill.
    brk = np.flatnonzero(np.diff(t) > (max_fill + 1.5) * dt) + 1
    bounds = [0, *brk.tolist(), len(t)]
    pieces, filled = [], 0
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b - a < 3:
            continue
        tt = t[a:b]
        grid = tt[0] + dt * np.arange(int(np.floor((tt[-1] - tt[0]) / dt + 1e-9)) + 1)
        out = {"t": grid}
        for c in cols:
            y = d[c].to_numpy(dtype=float)[a:b]
            if c in hold_columns:
                idx = np.clip(np.searchsorted(tt, grid + 1e-9 * dt, side="right") - 1, 0, len(tt) - 1)
                out[c] = y[idx]
            else:
                out[c] = np.interp(grid, tt, y)
        filled += max(len(grid) - (b - a), 0)
        piece = pd.DataFrame(out)
        piece.attrs = dict(df.attrs)
        piece.attrs["rate"] = 1.0 / dt
        pieces.append(piece)
    return pieces, {"rate": 1.0 / dt, "filled": int(filled), "pieces": len(pieces)}
