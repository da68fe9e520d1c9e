"""Log quality checks: problems in a log are reported, not hidden.

:func:`check_log` looks at a canonical log table (see
:func:`twsbr.datasets.load_log`) and returns a :class:`LogQuality`:
irregular sampling, gaps, duplicate or backward timestamps, NaN values,
segments where the robot fell (|theta| > 45 deg or a fall flag), saturation,
device resets, and values whose size suggests wrong units. ``load_log`` puts
its ``to_dict()`` into ``df.attrs["quality"]``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd

__all__ = ["FALL_ANGLE", "FLAG_FALLEN", "FLAG_SATURATED", "LogQuality", "check_log", "contiguous_segments"]

#: Tilt beyond which the robot counts as fallen [rad] (45 deg).
FALL_ANGLE = math.pi / 4
#: TELEMETRY flag bits used here (docs/protocol.md 3.3).
FLAG_FALLEN = 0x04
FLAG_SATURATED = 0x10

_CANONICAL = ("t", "u", "r", "theta", "omega", "x", "v")


@dataclass(frozen=True)
class LogQuality:
    """What :func:`check_log` found in a log.

    Attributes
    ----------
    samples : int
        Rows.
    duration : float
        Last minus first time [s].
    rate : float
        Sample rate from the median interval [Hz] (nan with fewer than 2 rows).
    nominal_rate : float
        Rate the source claims (HELLO loop rate, ``--rate``), nan if unknown.
    jitter : float
        Standard deviation of the intervals over their median (0 = perfectly regular).
    irregular : bool
        Whether more than 1 % of the intervals are off the median by more than 20 %.
    gaps : tuple of (float, float, int)
        (time [s], length [s], samples missing) where an interval exceeds 1.5 median intervals.
    missing_samples : int
        Total samples missing in the gaps (from ``seq`` when present, else from time).
    duplicate_times : int
        Intervals equal to zero.
    backward_times : int
        Intervals below zero.
    nan_counts : dict
        Column -> number of NaN values, for columns that are present but have NaNs.
    missing_columns : tuple of str
        Canonical columns the source does not provide (NaN throughout).
    falls : tuple of (float, float)
        (start, end) [s] of segments with |theta| > 45 deg or the fall flag.
    fallen_fraction : float
        Fraction of rows in fall segments.
    posture : str
        ``"upright"`` or ``"hanging"`` (|theta| near pi for most rows: a robot
        hung as a pendulum; the fall check is skipped then).
    saturation : float
        Fraction of rows with |u| >= 255 or the saturation flag.
    resets : tuple of float
        Times [s] of device resets (from the logger's events).
    segments : tuple of (float, float)
        Contiguous stretches (split at gaps, resets and backward time) [s].
    unit_warnings : tuple of str
        Values that look like the wrong unit.
    notes : tuple of str
        What the reader assumed (unit auto-detection, ...).
    problems : tuple of str
        One line per problem found; empty for a clean log.
    """

    samples: int
    duration: float
    rate: float
    nominal_rate: float
    jitter: float
    irregular: bool
    gaps: tuple = ()
    missing_samples: int = 0
    duplicate_times: int = 0
    backward_times: int = 0
    nan_counts: dict = field(default_factory=dict)
    missing_columns: tuple = ()
    falls: tuple = ()
    fallen_fraction: float = 0.0
    posture: str = "upright"
    saturation: float = 0.0
    resets: tuple = ()
    segments: tuple = ()
    unit_warnings: tuple = ()
    notes: tuple = ()
    problems: tuple = ()

    @property
    def ok(self) -> bool:
        """Whether no problem was found."""
        return not self.problems

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("gaps", "falls", "segments"):
            d[k] = [list(x) for x in getattr(self, k)]
        for k in ("missing_columns", "resets", "unit_warnings", "notes", "problems"):
            d[k] = list(getattr(self, k))
        d["ok"] = self.ok
        return d

    @classmethod
    def from_dict(cls, data: dict) -> "LogQuality":
        data = {k: v for k, v in data.items() if k != "ok"}
        for k in ("gaps", "falls", "segments"):
            data[k] = tuple(tuple(x) for x in data.get(k, ()))
        for k in ("missing_columns", "resets", "unit_warnings", "notes", "problems"):
            data[k] = tuple(data.get(k, ()))
        return cls(**data)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index pairs of the True runs of a boolean array (stop exclusive)."""
    if mask.size == 0:
        return []
    m = np.concatenate(([False], mask.astype(bool), [False]))
    d = np.diff(m.astype(np.int8))
    starts = np.flatnonzero(d == 1)
    stops = np.flatnonzero(d == -1)
    return list(zip(starts.tolist(), stops.tolist()))


def contiguous_segments(t: np.ndarray, *, breaks: np.ndarray | None = None, factor: float = 1.5):
    """Index ranges of the contiguous stretches of a time vector.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Times [s].
    breaks : ndarray of bool, shape (N,), optional
        Rows that start a new segment regardless of time (e.g. after a reset).
    factor : float
        An interval above ``factor`` median intervals, or <= 0, splits.

    Returns
    -------
    list of (int, int)
        (start, stop) row indices, stop exclusive.
    """
    n = len(t)
    if n == 0:
        return []
    split = np.zeros(n, dtype=bool)
    if n > 1:
        dt = np.diff(t)
        good = dt[np.isfinite(dt) & (dt > 0)]
        med = float(np.median(good)) if good.size else 0.0
        split[1:] = ~np.isfinite(dt) | (dt <= 0) | (dt > factor * med if med > 0 else False)
    if breaks is not None:
        split |= np.asarray(breaks, dtype=bool)
    split[0] = False
    starts = np.concatenate(([0], np.flatnonzero(split)))
    stops = np.concatenate((starts[1:], [n]))
    return list(zip(starts.tolist(), stops.tolist()))


def _smoothed(x: np.ndarray, w: int) -> np.ndarray:
    """Moving average over ``2 w + 1`` samples (NaN as 0)."""
    x = np.nan_to_num(np.asarray(x, dtype=float))
    if w < 1 or x.size < 2 * w + 2:
        return x
    k = np.ones(2 * w + 1) / (2 * w + 1)
    return np.convolve(x, k, mode="same")[w:-w]


def _rate_ratio(y: np.ndarray, x: np.ndarray, t: np.ndarray, med: float) -> float:
    """Scale of ``y`` over the scale of dx/dt, both averaged over ~50 ms (noise-robust)."""
    w = max(1, int(round(0.025 / med)))
    d = (x[2 * w:] - x[:-2 * w]) / (t[2 * w:] - t[:-2 * w])
    ys = _smoothed(y, w)
    n = min(len(d), len(ys))
    d, ys = _smoothed(d[:n], 0), ys[:n]
    good = np.isfinite(d) & np.isfinite(ys)
    sd = _scale(d[good])
    return _scale(ys[good]) / sd if sd > 0 else float("nan")


def _scale(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    if x.size < 10:
        return float("nan")
    return float(np.percentile(np.abs(x - np.median(x)), 90))


def check_log(df: pd.DataFrame, *, nominal_rate: float | None = None) -> LogQuality:
    """Check a canonical log table and report what is wrong with it.

    Parameters
    ----------
    df : pandas.DataFrame
        Canonical log table (columns ``t``, ``theta``, ... ; see :func:`twsbr.datasets.load_log`).
        ``df.attrs`` may carry ``rate`` (nominal), ``resets`` (times), ``breaks``
        (times where concatenated runs join), ``missing``
        (absent canonical columns) and ``notes``.
    nominal_rate : float, optional
        Rate the source claims [Hz]; default ``df.attrs.get("rate")``.

    Returns
    -------
    LogQuality
    """
    attrs = df.attrs or {}
    n = len(df)
    problems: list[str] = []
    t = df["t"].to_numpy(dtype=float) if "t" in df else np.arange(n, dtype=float)
    nominal = float(nominal_rate if nominal_rate is not None else attrs.get("rate", float("nan")) or float("nan"))
    dt = np.diff(t) if n > 1 else np.zeros(0)
    fin = dt[np.isfinite(dt)]
    pos = fin[fin > 0]
    med = float(np.median(pos)) if pos.size else float("nan")
    rate = 1.0 / med if med > 0 else float("nan")
    duration = float(np.nanmax(t) - np.nanmin(t)) if n > 1 and np.isfinite(t).any() else 0.0
    jitter = float(np.std(pos) / med) if pos.size > 1 and med > 0 else 0.0
    off = np.abs(pos - med) > 0.2 * med if med > 0 else np.zeros(0, bool)
    irregular = bool(off.size and off.mean() > 0.01)
    duplicate = int(np.sum(fin == 0))
    backward = int(np.sum(fin < 0))

    # Gaps: from seq when present (exact), else from the time intervals.
    gaps = []
    missing = 0
    if med > 0:
        big = np.flatnonzero(np.isfinite(dt) & (dt > 1.5 * med))
        seq = df["seq"].to_numpy() if "seq" in df else None
        for i in big.tolist():
            if seq is not None:
                lost = int((int(seq[i + 1]) - int(seq[i]) - 1) % 65536)
            else:
                lost = int(round(dt[i] / med)) - 1
            gaps.append((float(t[i]), float(dt[i]), lost))
            missing += lost
    if seq_gaps := attrs.get("seq_gaps"):
        # Gaps the reader saw in seq without a time gap (should not happen, but report them).
        missing = max(missing, int(seq_gaps))

    # NaN / missing columns.
    absent = tuple(c for c in attrs.get("missing", ()) if c in _CANONICAL)
    nan_counts = {}
    for c in df.columns:
        if c in absent:
            continue
        col = df[c]
        if col.dtype.kind in "fc":
            k = int(col.isna().sum())
            if k:
                nan_counts[c] = k

    # Posture and falls.
    theta = df["theta"].to_numpy(dtype=float) if "theta" in df and "theta" not in absent else None
    posture = "upright"
    falls: list[tuple[float, float]] = []
    fallen_rows = 0
    fallen_mask = np.zeros(n, dtype=bool)
    if theta is not None and n:
        wrapped = np.abs(np.angle(np.exp(1j * theta[np.isfinite(theta)])))
        if wrapped.size and np.mean(wrapped > 3 * math.pi / 4) > 0.5:
            posture = "hanging"
        else:
            fallen_mask |= np.abs(np.nan_to_num(theta)) > FALL_ANGLE
    if "fall" in df and posture == "upright":
        fallen_mask |= df["fall"].to_numpy(dtype=float) > 0
    if "flags" in df:
        fallen_mask |= (df["flags"].to_numpy().astype(np.int64) & FLAG_FALLEN) != 0
    for a, b in _runs(fallen_mask):
        falls.append((float(t[a]), float(t[b - 1])))
        fallen_rows += b - a
    fallen_fraction = fallen_rows / n if n else 0.0

    # Saturation.
    sat = 0.0
    if "u" in df and "u" not in absent and n:
        smask = np.abs(df["u"].to_numpy(dtype=float)) >= 254.5
        if "flags" in df:
            smask |= (df["flags"].to_numpy().astype(np.int64) & FLAG_SATURATED) != 0
        sat = float(np.mean(smask))

    # Units.
    warnings: list[str] = []
    if theta is not None and np.isfinite(theta).any():
        tmax = float(np.nanmax(np.abs(theta)))
        if tmax > 2 * math.pi + 0.5:
            warnings.append(f"|theta| reaches {tmax:.3g} rad: not radians? (pass --units theta=deg)")
    if "omega" in df and "omega" not in absent:
        om = df["omega"].to_numpy(dtype=float)
        if np.isfinite(om).any() and np.nanmax(np.abs(om)) > 40:
            warnings.append(f"|omega| reaches {np.nanmax(np.abs(om)):.3g} rad/s, beyond a 2000 deg/s gyro: "
                            "not rad/s? (pass --units omega=deg/s)")
        if theta is not None and med > 0 and n > 20:
            ratio = _rate_ratio(om, np.unwrap(np.nan_to_num(theta)), t, med)
            if np.isfinite(ratio) and (ratio > 8 or ratio < 1 / 8):
                warnings.append(f"omega is {ratio:.3g} x the rate of change of theta: units disagree "
                                "(deg vs rad?)")
    if "u" in df and "u" not in absent:
        u = df["u"].to_numpy(dtype=float)
        if np.isfinite(u).any() and np.nanmax(np.abs(u)) > 255.5:
            warnings.append(f"|u| reaches {np.nanmax(np.abs(u)):.4g}, beyond the PWM range +-255")
    if "x" in df and "v" in df and "x" not in absent and "v" not in absent and med > 0 and n > 20:
        x = df["x"].to_numpy(dtype=float)
        v = df["v"].to_numpy(dtype=float)
        if _scale(np.diff(np.nan_to_num(x))) > 0:
            ratio = _rate_ratio(v, np.nan_to_num(x), t, med)
            if np.isfinite(ratio) and (ratio > 8 or ratio < 1 / 8):
                warnings.append(f"v is {ratio:.3g} x the rate of change of x: units disagree")
        if np.isfinite(x).any() and np.nanmax(np.abs(x)) > 1000:
            warnings.append(f"|x| reaches {np.nanmax(np.abs(x)):.4g} m: not metres?")

    resets = tuple(float(r) for r in attrs.get("resets", ()))
    joins = tuple(float(r) for r in attrs.get("breaks", ()))
    breaks = None
    if resets or joins:
        breaks = np.zeros(n, dtype=bool)
        for r in resets + joins:
            k = int(np.searchsorted(t, r))
            if 0 < k < n:
                breaks[k] = True
    segs = tuple((float(t[a]), float(t[b - 1])) for a, b in contiguous_segments(t, breaks=breaks)) if n else ()

    # Problems, one line each.
    if n < 2:
        problems.append(f"only {n} sample(s)")
    if irregular:
        problems.append(f"irregular sampling: {100 * off.mean():.1f} % of intervals off the median "
                        f"{1e3 * med:.3g} ms by > 20 % (jitter {jitter:.2f})")
    if gaps:
        problems.append(f"{len(gaps)} gap(s), {missing} sample(s) missing, longest {max(g[1] for g in gaps):.3g} s")
    if duplicate:
        problems.append(f"{duplicate} duplicate timestamp(s)")
    if backward:
        problems.append(f"time goes backwards {backward} time(s)")
    if nan_counts:
        problems.append("NaN values: " + ", ".join(f"{k} ({v})" for k, v in nan_counts.items()))
    if falls:
        problems.append(f"robot fallen in {len(falls)} segment(s), {100 * fallen_fraction:.1f} % of rows "
                        f"(|theta| > 45 deg or fall flag)")
    if resets:
        problems.append(f"{len(resets)} device reset(s)")
    if joins:
        problems.append(f"{len(joins) + 1} concatenated runs: discontinuous at {len(joins)} boundary(ies)")
    problems.extend(warnings)
    if np.isfinite(nominal) and np.isfinite(rate) and abs(rate - nominal) > 0.05 * nominal:
        problems.append(f"sample rate {rate:.4g} Hz differs from the nominal {nominal:.4g} Hz")
    notes = list(attrs.get("notes", ()))
    if posture == "hanging":
        notes.append("theta stays near pi: a hanging (pendulum) experiment; fall check skipped")
    if absent:
        notes.append("absent columns (NaN): " + ", ".join(absent))

    return LogQuality(samples=int(n), duration=duration, rate=rate, nominal_rate=nominal, jitter=jitter,
                      irregular=irregular, gaps=tuple(gaps), missing_samples=int(missing),
                      duplicate_times=duplicate, backward_times=backward, nan_counts=nan_counts,
                      missing_columns=absent, falls=tuple(falls), fallen_fraction=float(fallen_fraction),
                      posture=posture, saturation=sat, resets=resets, segments=segs,
                      unit_warnings=tuple(warnings), notes=tuple(notes), problems=tuple(problems))
