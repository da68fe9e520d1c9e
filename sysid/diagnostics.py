"""Checks of a log before identification: is there anything to identify, and in what units?

Each check returns :class:`Finding` s (errors stop the identification with a
clear message, warnings are reported). The checks:

- required columns, NaN rows, length;
- units plausibility (``|theta|`` beyond pi on an upright robot suggests
  degrees, rates beyond 35 rad/s suggest deg/s, |u| beyond 255 counts);
- orientation: a robot hung upside down swings about theta = pi (the upright
  grey-box model does not apply);
- saturation of the command;
- pure feedback: a robot balancing with no excitation makes ``u`` a fixed
  function of the measured outputs, which no open-loop model can be
  identified from;
- persistence of excitation of the excitation signal (or of the part of
  ``u`` not explained by feedback).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from twsbr.errors import IdentificationError

__all__ = [
    "Finding",
    "LogDiagnostics",
    "EXCITE_HINT",
    "orientation",
    "feedback_fraction",
    "excitation_order",
    "check_log",
]

#: What to tell a user whose log has no usable excitation.
EXCITE_HINT = "inject excitation while balancing, e.g. `twsbr log --excite prbs:amp=40,hold=4`"

_OUTPUTS = ("theta", "omega", "x", "v")


@dataclass(frozen=True)
class Finding:
    """One diagnostic result.

    Attributes
    ----------
    level : str
        ``"error"`` (identification refused), ``"warning"`` or ``"info"``.
    code : str
        Stable identifier (``pure_feedback``, ``units_theta``, ``hanging``, ...).
    message : str
        One line for the user.
    """

    level: str
    code: str
    message: str

    def to_dict(self) -> dict:
        return {"level": self.level, "code": self.code, "message": self.message}

    @classmethod
    def from_dict(cls, d: dict) -> "Finding":
        return cls(d["level"], d["code"], d["message"])


@dataclass(frozen=True)
class LogDiagnostics:
    """All findings for one log, plus the statistics they were based on.

    Attributes
    ----------
    findings : tuple of Finding
    orientation : str
        ``"upright"``, ``"hanging"`` (theta about pi) or ``"unknown"``.
    stats : dict
        ``duration``, ``rate``, ``saturation``, ``feedback_r2``, ``excitation_std``,
        ``excitation_order``, ``nan_rows``, ...
    """

    findings: tuple = ()
    orientation: str = "unknown"
    stats: dict = field(default_factory=dict)

    @property
    def errors(self) -> list:
        return [f for f in self.findings if f.level == "error"]

    @property
    def warnings(self) -> list:
        return [f for f in self.findings if f.level == "warning"]

    def has(self, code: str) -> bool:
        return any(f.code == code for f in self.findings)

    def raise_for_errors(self, name: str = "log") -> None:
        """Raise :class:`IdentificationError` with every error message, if any."""
        errs = self.errors
        if errs:
            raise IdentificationError(f"{name}: " + "; ".join(f.message for f in errs))

    def to_dict(self) -> dict:
        return {"findings": [f.to_dict() for f in self.findings], "orientation": self.orientation,
                "stats": dict(self.stats)}

    @classmethod
    def from_dict(cls, d: dict) -> "LogDiagnostics":
        return cls(tuple(Finding.from_dict(f) for f in d.get("findings", [])), d.get("orientation", "unknown"),
                   dict(d.get("stats", {})))


def orientation(theta) -> str:
    """``"hanging"`` if the tilt stays near +/-pi (robot hung upside down), ``"upright"`` if near 0."""
    th = np.asarray(theta, dtype=float)
    th = th[np.isfinite(th)]
    if th.size == 0:
        return "unknown"
    if np.max(np.abs(th)) > 2 * math.pi + 0.5:
        return "unknown"  # not radians
    c = float(np.median(np.cos(th)))
    if c < -0.5:
        return "hanging"
    if c > 0.5:
        return "upright"
    return "unknown"


def _lagged(X, lags):
    """Columns X[k - j] for j in 0..lags (rows k >= lags)."""
    N = X.shape[0]
    return np.hstack([X[lags - j:N - j] for j in range(lags + 1)])


def feedback_fraction(df: pd.DataFrame, *, lags: int = 3) -> tuple[float, np.ndarray]:
    """How much of ``u`` a linear function of the current and recent outputs explains.

    ``u_k`` is regressed on ``[theta, omega, x, v]`` at lags ``0..lags`` (those
    present) and a constant, over unsaturated rows.

    Returns
    -------
    r2 : float
        Fraction of the variance of ``u`` explained (1 = pure feedback).
    residual : ndarray
        The unexplained part of ``u`` (rows k >= lags), the effective excitation.
    """
    cols = [c for c in _OUTPUTS if c in df.columns
            and np.isfinite(pd.to_numeric(df[c], errors="coerce").to_numpy(dtype=float)).mean() > 0.5]
    u = pd.to_numeric(df["u"], errors="coerce").to_numpy(dtype=float)
    if not cols:
        return 0.0, u - np.nanmean(u)
    Y = np.column_stack([pd.to_numeric(df[c], errors="coerce").to_numpy(dtype=float) for c in cols])
    ok = np.isfinite(u) & np.all(np.isfinite(Y), axis=1)
    u, Y = u[ok], Y[ok]
    if u.size < 10 * (lags + 1) * Y.shape[1]:
        return 0.0, u - np.mean(u) if u.size else u
    Yc = (Y - Y.mean(axis=0)) / np.maximum(Y.std(axis=0), 1e-12)
    X = np.column_stack([_lagged(Yc, lags), np.ones(u.size - lags)])
    uu = u[lags:]
    unsat = np.abs(uu) < 254.5
    if unsat.sum() < X.shape[1] * 5:
        return 0.0, uu - uu.mean()
    coef = np.linalg.lstsq(X[unsat], uu[unsat], rcond=None)[0]
    res = uu - X @ coef
    var = float(np.var(uu[unsat]))
    if var <= 0:
        return 1.0, res
    return float(1.0 - np.var(res[unsat]) / var), res


def excitation_order(r, *, max_order: int = 40, tol: float = 1e-3) -> int:
    """Order of persistence of excitation: numerical rank of the lagged covariance of ``r``."""
    r = np.asarray(r, dtype=float)
    r = r[np.isfinite(r)]
    if r.size < 4 * max_order:
        max_order = max(r.size // 4, 1)
    r = r - r.mean()
    if not np.any(r):
        return 0
    n = r.size
    acf = np.array([float(r[:n - k] @ r[k:]) / n for k in range(max_order)])
    T = acf[np.abs(np.subtract.outer(np.arange(max_order), np.arange(max_order)))]
    ev = np.linalg.eigvalsh(T)
    return int(np.sum(ev > tol * ev.max()))


def check_log(df: pd.DataFrame, *, name: str = "log", min_duration: float = 5.0, short_duration: float = 20.0,
              dead_zone: float = 8.0) -> LogDiagnostics:
    """Run every check on a canonical log table.

    Parameters
    ----------
    df : pandas.DataFrame
        Canonical log (``t, u, theta, omega``; ``r, x, v`` and raw columns optional).
    name : str
        Used in the messages.
    min_duration : float
        Shorter logs are refused [s].
    short_duration : float
        Shorter logs get a warning [s].
    dead_zone : float
        Expected dead zone [counts] (excitation far below it is a warning).
    """
    F = []
    stats: dict = {}

    def add(level, code, msg):
        F.append(Finding(level, code, f"{name}: {msg}"))

    missing = [c for c in ("t", "u") if c not in df.columns]
    if "theta" not in df.columns and "omega" not in df.columns:
        missing.append("theta/omega")
    if missing:
        add("error", "columns", f"missing column(s) {', '.join(missing)}; map foreign names with --columns "
            "(e.g. --columns t=time,u=pwm,theta=angle)")
        return LogDiagnostics(tuple(F), "unknown", stats)
    n = len(df)
    stats["rows"] = int(n)
    num = {c: pd.to_numeric(df[c], errors="coerce").to_numpy(dtype=float) for c in df.columns
           if c in ("t", "u", "r", *_OUTPUTS)}
    bad = np.zeros(n, dtype=bool)
    for c in ("t", "u", "theta", "omega"):
        if c in num:
            bad |= ~np.isfinite(num[c])
    stats["nan_rows"] = int(bad.sum())
    if n == 0 or bad.all():
        add("error", "nan", "no row has finite t, u, theta and omega")
        return LogDiagnostics(tuple(F), "unknown", stats)
    if bad.any():
        level = "error" if bad.mean() > 0.5 else "warning"
        add(level, "nan", f"{int(bad.sum())} of {n} rows have NaN in t, u, theta or omega; they are dropped "
            "(the log is split there)")
    t = num["t"][np.isfinite(num["t"])]
    duration = float(t.max() - t.min()) if t.size > 1 else 0.0
    stats["duration"] = duration
    dts = np.diff(t)
    dts = dts[dts > 0]
    if dts.size:
        stats["rate"] = float(1.0 / np.median(dts))
    if duration < min_duration:
        add("error", "too_short", f"only {duration:.3g} s of data; identification needs at least "
            f"{min_duration:g} s (60 s recommended)")
    elif duration < short_duration:
        add("warning", "short", f"only {duration:.3g} s of data; 60 s of excitation is recommended")
    # Units and orientation.
    orient = "unknown"
    if "theta" in num:
        th = num["theta"][np.isfinite(num["theta"])]
        amax = float(np.max(np.abs(th))) if th.size else 0.0
        stats["theta_max_abs"] = amax
        orient = orientation(th)
        if amax > 2 * math.pi + 0.5 or (orient != "hanging" and amax > math.pi + 1e-6):
            add("error", "units_theta", f"|theta| reaches {amax:.4g}, beyond pi: the tilt looks like degrees; "
                "convert with --units theta=deg")
            orient = "unknown"
        if orient == "hanging":
            add("warning", "hanging", "the tilt stays near pi: the robot hangs upside down (a stable pendulum); "
                "the upright grey-box model does not apply, so only the black-box linear model is identified")
    stats["orientation"] = orient
    if "omega" in num:
        w = num["omega"][np.isfinite(num["omega"])]
        wmax = float(np.percentile(np.abs(w), 99.9)) if w.size else 0.0
        stats["omega_p999"] = wmax
        if wmax > 35.0:
            add("error", "units_omega", f"|omega| reaches {wmax:.4g} rad/s, implausible for a balancing robot: "
                "the rate looks like deg/s; convert with --units omega=deg/s")
    if "x" in num:
        x = num["x"][np.isfinite(num["x"])]
        if x.size and float(np.max(np.abs(x))) > 1000.0:
            add("warning", "units_x", f"|x| reaches {float(np.max(np.abs(x))):.4g} m; is x in mm or counts? "
                "convert with --units x=mm")
    u = num["u"]
    uf = u[np.isfinite(u)]
    if uf.size:
        umax = float(np.max(np.abs(uf)))
        stats["u_max_abs"] = umax
        if umax > 255.5:
            add("error", "units_u", f"|u| reaches {umax:.4g}, beyond the PWM range of 255 counts; convert with "
                "--units u=... (e.g. u=percent for a duty cycle in %)")
        sat = float(np.mean(np.abs(uf) >= 254.5))
        stats["saturation"] = sat
        if sat > 0.5:
            add("error", "saturation", f"the command is saturated at +/-255 in {100 * sat:.0f} % of the rows; "
                "the log carries almost no information (lower the excitation or the gains)")
        elif sat > 0.05:
            add("warning", "saturation", f"the command is saturated in {100 * sat:.0f} % of the rows; those "
                "rows carry little information (consider a smaller excitation amplitude)")
    # Excitation: recorded r, or what feedback does not explain.
    frame = df.loc[~bad] if bad.any() else df
    r2, resid = feedback_fraction(frame)
    stats["feedback_r2"] = r2
    r = num.get("r")
    has_r = r is not None and np.isfinite(r).any() and float(np.nanstd(r)) > 0.5
    if has_r:
        rr = r[np.isfinite(r)]
        stats["excitation_std"] = float(np.std(rr))
        stats["excitation_order"] = excitation_order(rr)
        if stats["excitation_order"] < 8:
            add("warning", "excitation_order", f"the excitation is persistently exciting of order "
                f"{stats['excitation_order']} only; a PRBS or multisine excites all modes")
        if stats["excitation_std"] < 0.5 * dead_zone:
            add("warning", "excitation_small", f"the excitation ({stats['excitation_std']:.3g} counts rms) is "
                f"small against a dead zone of ~{dead_zone:g} counts")
    else:
        stats["excitation_std"] = float(np.std(resid)) if resid.size else 0.0
        stats["excitation_order"] = excitation_order(resid) if resid.size else 0
        if orient != "hanging" and r2 > 0.95:
            add("error", "pure_feedback", f"u is a fixed function of the measured outputs ({100 * r2:.1f} % of "
                "its variance is explained by feedback on theta/omega/x/v): this is closed-loop data without "
                f"excitation, from which no open-loop model can be identified; {EXCITE_HINT}")
        elif orient != "hanging" and r2 > 0.85:
            add("warning", "weak_excitation", f"{100 * r2:.1f} % of u is explained by feedback; the excitation "
                f"is weak and the estimates will be uncertain ({EXCITE_HINT})")
        if stats["excitation_std"] < 1.0:
            add("error", "no_excitation", f"the command hardly varies beyond feedback ({stats['excitation_std']:.3g}"
                f" counts rms); {EXCITE_HINT}")
        elif stats["excitation_order"] < 4:
            add("warning", "excitation_order", "the input is persistently exciting of order "
                f"{stats['excitation_order']} only; {EXCITE_HINT}")
    return LogDiagnostics(tuple(F), orient, stats)
