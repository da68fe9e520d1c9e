"""The whole identification: logs in, physical parameters, linear models and validation out.

:func:`identify` is what ``twsbr identify`` runs:

1. diagnostics of every log (:mod:`twsbr.sysid.diagnostics`); errors stop here;
2. split into continuous segments at falls, gaps and NaN
   (:mod:`twsbr.sysid.segments`); unless a validation log is given, the last
   ``holdout`` fraction is held out for validation;
3. upright robots: the constrained least-squares initial estimate
   (:mod:`twsbr.sysid.initial`), the windowed grey-box prediction-error fit
   with covariances (:mod:`twsbr.sysid.greybox`, :mod:`twsbr.sysid.uncertainty`),
   its linearization; a robot hung upside down skips this (the upright
   model's assumptions do not hold) with a warning;
4. a black-box predictor-form linear model of the order that predicts the
   validation data best (:mod:`twsbr.sysid.blackbox`);
5. k-step-ahead fits, residual whiteness and input-residual correlation on
   the validation data (:mod:`twsbr.sysid.validation`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from twsbr.errors import IdentificationError
from twsbr.plant.linear import LinearModel, linearize
from twsbr.plant.params import PARAM_UNITS, RobotParams
from twsbr.plant.sensors import SensorConfig
from twsbr.sysid.blackbox import PBSID, BlackBoxModel, one_step_residuals, predict_kstep
from twsbr.sysid.diagnostics import check_log
from twsbr.sysid.greybox import NUISANCE, PHYSICAL, GreyBoxEstimator, GreyBoxResult, base_name, refit_nuisance
from twsbr.sysid.initial import EquationErrorLS
from twsbr.sysid.measurements import SensorSetup, observations
from twsbr.sysid.segments import resample_uniform, sampling_stats, split_segments
from twsbr.sysid.validation import (
    FIT_KEYS,
    GreyBoxPredictions,
    cross_correlation,
    disturbance_mask,
    greybox_kstep,
    greybox_residuals,
    nrmse_fit,
    whiteness,
)

__all__ = ["KNOWN", "IdentifyConfig", "IdentificationResult", "identify"]

#: Parameters the data cannot scale: they must be known (measured).
KNOWN = ("m", "M", "R", "Jw")


@dataclass(frozen=True)
class IdentifyConfig:
    """Options of :func:`identify`.

    Attributes
    ----------
    fixed : tuple of str
        Identifiable parameters held at the known robot's values instead of estimated.
    holdout : float
        Fraction of the data held out for validation when no validation log is given.
    horizon : int
        Longest prediction horizon of the fits [samples].
    orders : tuple of int
        Candidate orders of the black-box model.
    growth, window, substeps : see :class:`twsbr.sysid.greybox.GreyBoxEstimator`.
    use_raw : bool
        Use the raw IMU and encoder columns when the log has them.
    fall_angle : float
        Tilt counted as a fall when splitting [rad].
    blackbox : bool
        Also identify the black-box model.
    validation : bool
        Compute the k-step fits and residual tests (the slowest part after the fit).
    """

    fixed: tuple = ()
    holdout: float = 0.2
    horizon: int = 40
    orders: tuple = (2, 3, 4, 5, 6, 8, 10)
    growth: float = 40.0
    window: float | None = None
    substeps: int = 2
    use_raw: bool = True
    fall_angle: float = 0.6
    blackbox: bool = True
    validation: bool = True

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class IdentificationResult:
    """Everything :func:`identify` found.

    Attributes
    ----------
    params : RobotParams
        The full robot: known values plus estimates (the known robot's values
        for what was not estimated).
    known : dict
        The known constants used (m, M, R, Jw, g).
    estimates : dict of ParameterEstimate
        Physical parameters estimated.
    nuisance : dict of ParameterEstimate
        Sensor nuisance parameters estimated.
    greybox : GreyBoxResult or None
    linear : LinearModel or None
        Linearization of ``params`` at the upright equilibrium.
    blackbox : BlackBoxModel or None
    fit : dict
        NRMSE fits [%] (grey-box when available, else black-box), keys of
        :data:`twsbr.sysid.validation.FIT_KEYS`.
    blackbox_fit : dict
    whiteness : dict
        Per channel: autocorrelation test of the validation residuals, and
        ``cross``: input-residual cross-correlation.
    warnings : tuple of str
    diagnostics : tuple of LogDiagnostics
    orientation : str
    sensors : SensorConfig
        Sensor settings with the estimated IMU height and filter weight.
    validation : str
        What the fits were computed on.
    timing : dict
        Seconds per stage.
    plots : dict
        Data for the report (not serialized).
    """

    params: RobotParams
    known: dict
    estimates: dict
    nuisance: dict
    greybox: GreyBoxResult | None
    linear: LinearModel | None
    blackbox: BlackBoxModel | None
    fit: dict
    blackbox_fit: dict
    whiteness: dict
    warnings: tuple
    diagnostics: tuple
    orientation: str
    sensors: SensorConfig
    validation: str
    timing: dict
    config: IdentifyConfig = field(default_factory=IdentifyConfig)
    plots: dict = field(default_factory=dict, repr=False, compare=False)

    def summary(self) -> dict:
        """The ``--json`` document (see the identification issue for its keys)."""
        params = {n: e.to_dict() for n, e in self.estimates.items()}
        for n in PHYSICAL:
            if n not in params and n in self.greybox_fixed:
                v = getattr(self.params, n)
                params[n] = {"value": v, "std": 0.0, "ci95": [v, v], "identifiable": True,
                             "unit": PARAM_UNITS[n], "fixed": True}
        lin = self.linear.to_dict() if self.linear is not None else None
        bb = None
        if self.blackbox is not None:
            bb = self.blackbox.to_dict()
        return {
            "params": params,
            "known": dict(self.known),
            "nuisance": {n: e.value for n, e in self.nuisance.items()},
            "nuisance_std": {n: e.std for n, e in self.nuisance.items()},
            "linear": lin,
            "blackbox": bb,
            "fit": dict(self.fit),
            "blackbox_fit": dict(self.blackbox_fit),
            "whiteness": self.whiteness_summary(),
            "warnings": list(self.warnings),
            "orientation": self.orientation,
            "validation": self.validation,
            "timing": dict(self.timing),
        }

    @property
    def greybox_fixed(self) -> dict:
        return dict(self.greybox.fixed) if self.greybox is not None else {}

    def whiteness_summary(self) -> dict:
        """Whiteness statistics without the long autocorrelation arrays."""
        out = {}
        for ch, w in self.whiteness.items():
            if not isinstance(w, dict):
                out[ch] = w
            elif ch == "cross":
                out["cross"] = {c: {k: v for k, v in d.items() if k not in ("ccf", "lags")}
                                for c, d in w.items()}
            else:
                out[ch] = {k: v for k, v in w.items() if k != "acf"}
        return out


def _drop_empty(df: pd.DataFrame) -> pd.DataFrame:
    """Without the columns that hold no number at all (canonical columns a foreign log lacks)."""
    empty = [c for c in df.columns if not pd.api.types.is_numeric_dtype(df[c]) or df[c].isna().all()]
    keep = {"t", "u"}
    out = df.drop(columns=[c for c in empty if c not in keep])
    out.attrs = dict(df.attrs)
    return out


def _known_dict(p: RobotParams) -> dict:
    return {"m": p.m, "M": p.M, "R": p.R, "Jw": p.Jw, "g": p.g}


def _frames(df, split):
    return [df.iloc[s.start:s.stop].reset_index(drop=True) for s in split.segments]


def _holdout(frames, frac, min_rows):
    """Split the last ``frac`` of the rows off the end of a list of segment frames."""
    total = sum(len(f) for f in frames)
    want = int(round(frac * total))
    if want < min_rows or total - want < min_rows:
        return frames, []
    est, val = list(frames), []
    while want > 0 and est:
        last = est.pop()
        if len(last) <= want or len(last) - want < min_rows:
            val.insert(0, last)
            want -= len(last)
        else:
            cut = len(last) - want
            a, b = last.iloc[:cut].reset_index(drop=True), last.iloc[cut:].reset_index(drop=True)
            a.attrs = dict(last.attrs)
            b.attrs = dict(last.attrs)
            est.append(a)
            val.insert(0, b)
            want = 0
    if not est:
        return frames, []
    return est, val


def _bb_outputs(df) -> list:
    cols = [c for c in ("theta", "omega", "x") if c in df.columns and np.isfinite(df[c].to_numpy(float)).all()]
    if "x" not in cols and "v" in df.columns and np.isfinite(df["v"].to_numpy(float)).all():
        cols.append("v")
    return cols


def _bb_pieces(frames, outputs):
    """Uniform pieces for the black-box fit (irregular frames are resampled)."""
    pieces = []
    for f in frames:
        f = f[["t", "u"] + outputs]
        st = sampling_stats(f["t"].to_numpy(float))
        if st.irregular:
            parts, _ = resample_uniform(f)
        else:
            parts = [f]
        for p in parts:
            pieces.append((p["u"].to_numpy(float), p[outputs].to_numpy(float)))
    return pieces


def _bb_scores(model, pieces, horizon):
    fits = {}
    ys, yh = {}, {}
    for u, y in pieces:
        uc, yc = u - u.mean(), y - y.mean(axis=0)
        if len(u) <= model.past + horizon + 2:
            continue
        pk = predict_kstep(model, uc, yc, sorted({1, 10, horizon}))
        for k, (idx, pred) in pk.items():
            for j, name in enumerate(model.outputs):
                ys.setdefault((name, k), []).append(yc[idx, j])
                yh.setdefault((name, k), []).append(pred[:, j])
    for key, (name, k) in FIT_KEYS.items():
        kk = horizon if k == 40 else k
        if (name, kk) in ys:
            fits[key] = nrmse_fit(np.concatenate(ys[(name, kk)]), np.concatenate(yh[(name, kk)]))
    for name in model.outputs:
        if name not in ("theta", "omega", "x") and (name, 10) in ys:
            fits[f"{name}_k10"] = nrmse_fit(np.concatenate(ys[(name, 10)]), np.concatenate(yh[(name, 10)]))
    return fits


def identify(logs, *, known: RobotParams | None = None, sensors: SensorConfig | None = None,
             imu_height_known: bool = False, filter_weight_known: bool = False, validate=None,
             config: IdentifyConfig | None = None, names=None, progress=None) -> IdentificationResult:
    """Identify the robot from closed-loop logs.

    Parameters
    ----------
    logs : pandas.DataFrame or list of pandas.DataFrame
        Canonical log tables (``t, u, r, theta, omega, x, v`` and raw columns).
    known : RobotParams, optional
        The known constants ``m, M, R, Jw, g`` (and starting/fixed values of the rest).
    sensors : SensorConfig, optional
        Encoder resolution, IMU height and filter weight (the last two are
        estimated unless ``imu_height_known`` / ``filter_weight_known``).
    validate : pandas.DataFrame or list, optional
        Validation logs; default: the last ``config.holdout`` of the data.
    config : IdentifyConfig, optional
    names : list of str, optional
        Names of the logs for messages.
    progress : callable, optional
        Called with one-line progress messages.

    Returns
    -------
    IdentificationResult

    Raises
    ------
    IdentificationError
        When the data cannot support the identification (pure feedback, too
        short, no excitation, implausible units, ...).
    """
    t_all = time.perf_counter()
    say = progress or (lambda msg: None)
    config = config or IdentifyConfig()
    known = known or RobotParams()
    sensors = sensors or SensorConfig()
    logs = [logs] if isinstance(logs, pd.DataFrame) else list(logs)
    if not logs:
        raise IdentificationError("no log given")
    logs = [_drop_empty(df) for df in logs]
    names = list(names) if names else [f"log {i + 1}" for i in range(len(logs))]
    vlogs = [] if validate is None else ([validate] if isinstance(validate, pd.DataFrame) else list(validate))
    vlogs = [_drop_empty(df) for df in vlogs]
    warnings: list[str] = []
    timing: dict = {}
    # 1. Diagnostics.
    diags = []
    for df, name in zip(logs, names):
        d = check_log(df, name=name, dead_zone=known.dead)
        diags.append(d)
    for i, df in enumerate(vlogs):
        diags.append(check_log(df, name=f"validation log {i + 1}", dead_zone=known.dead))
    errors = [f.message for d in diags for f in d.errors]
    if errors:
        raise IdentificationError("; ".join(errors))
    for d in diags:
        warnings.extend(f.message for f in d.warnings)
    orients = {d.orientation for d in diags}
    hanging = "hanging" in orients
    if hanging and orients - {"hanging"}:
        raise IdentificationError("the logs mix a hanging robot and an upright one; identify them separately")
    orient = "hanging" if hanging else ("upright" if "upright" in orients else "unknown")
    # 2. Segments.
    center = math.pi if hanging else 0.0
    est_frames, val_frames = [], []
    for i, (df, name) in enumerate(zip(logs, names)):
        split = split_segments(df, center=center, fall_angle=config.fall_angle, log=i,
                               min_duration=2.0, gap_factor=1.5 if not hanging else 1e9)
        warnings.extend(f"{name}: {m}" for m in split.messages)
        for f in _frames(df, split):
            f.attrs["log_index"] = i
            est_frames.append(f)
    for i, df in enumerate(vlogs):
        split = split_segments(df, center=center, fall_angle=config.fall_angle, log=100 + i,
                               gap_factor=1.5 if not hanging else 1e9)
        for f in _frames(df, split):
            f.attrs["log_index"] = 100 + i
            val_frames.append(f)
    if not est_frames:
        raise IdentificationError("no continuous segment of at least 2 s without falls, gaps or NaN")
    validation = "validation log(s)" if vlogs else ""
    if not vlogs:
        rate = sampling_stats(est_frames[0]["t"].to_numpy(float)).rate
        est_frames, val_frames = _holdout(est_frames, config.holdout, int(max(4 * config.horizon, 5 * rate)))
        if val_frames:
            validation = f"held-out final {100 * config.holdout:.0f} % of the data"
        else:
            val_frames = est_frames
            validation = "the estimation data (too short to hold out a part)"
            warnings.append("the fits are computed on the estimation data: the log is too short to hold out "
                            "a validation part (give --validate LOG)")
    plots: dict = {}
    # 3. Grey-box.
    gb = None
    lin = None
    estimates, nuisance, fit, white = {}, {}, {}, {}
    out_sensors = sensors
    if hanging:
        warnings.append("grey-box parameters not identified: the upright model (theta near 0, balancing) "
                        "does not describe a robot hung upside down")
    else:
        setup = SensorSetup(counts_per_rev=sensors.counts_per_rev,
                            imu_height=sensors.imu_height if imu_height_known else None,
                            imu_height_guess=sensors.imu_height,
                            filter_weight=sensors.filter_weight if filter_weight_known else None,
                            filter_weight_guess=sensors.filter_weight)
        t0 = time.perf_counter()
        obs = [observations(f, known, setup, use_raw=config.use_raw, log=f.attrs.get("log_index", 0))
               for f in est_frames]
        vobs = [observations(f, known, setup, use_raw=config.use_raw, log=f.attrs.get("log_index", 0))
                for f in val_frames]
        chans = obs[0].channels
        if "enc" not in chans:
            warnings.append("no wheel position (encoders or x): the wheel dynamics are weakly determined")
        bias0 = {}
        for o in obs:
            bias0.setdefault(o.log, []).append(o.gyro)
        bias0 = {i: float(np.mean(np.concatenate(v))) for i, v in bias0.items()}
        fixed = tuple(config.fixed)
        say(f"identify: initial estimate (constrained least squares) on {len(obs)} segment(s), "
            f"{sum(o.n for o in obs)} samples")
        init = EquationErrorLS(known, fixed=fixed).fit(obs, imu_height=sensors.imu_height,
                                                       gyro_bias=float(np.mean(list(bias0.values()))),
                                                       filter_weight=sensors.filter_weight)
        timing["initial"] = time.perf_counter() - t0
        say("identify: grey-box prediction-error fit")
        t0 = time.perf_counter()
        est = GreyBoxEstimator(known, setup=setup, fixed=fixed, window=config.window, growth=config.growth,
                               substeps=config.substeps)
        gb = est.fit(obs, init, nuisance={"gyro_bias": bias0})
        timing["greybox"] = time.perf_counter() - t0
        if not gb.converged:
            warnings.append(f"the grey-box fit stopped after {gb.iterations} iterations without converging")
        estimates = {n: e for n, e in gb.estimates.items() if n in PHYSICAL}
        nuisance = {n: e for n, e in gb.estimates.items() if base_name(n) in NUISANCE}
        for n, e in estimates.items():
            if not e.identifiable:
                warnings.append(f"{n} is not identifiable from these data (estimate {e.value:.4g} +/- {e.std:.2g} "
                                f"{e.unit}); its 95 % interval [{e.ci95[0]:.4g}, {e.ci95[1]:.4g}] is what the data "
                                "allow")
        lin = linearize(gb.params, rate=1.0 / obs[0].dt)
        nus = gb.nuisance
        out_sensors = replace(sensors, imu_height=float(nus.get("imu_height", sensors.imu_height)),
                              filter_weight=float(nus.get("filter_weight", sensors.filter_weight)))
        # 5. Validation of the grey-box.
    if gb is not None and config.validation:
        say("identify: validation (k-step-ahead predictions, residuals)")
        t0 = time.perf_counter()
        nval = sum(o.n for o in vobs)
        stride = max(1, nval // 1000)
        groups: dict = {}
        for o in vobs:
            groups.setdefault(o.log, []).append(o)
        preds, vres = None, None
        for li, group in groups.items():
            vnus = None
            if li >= 100:
                # Another power cycle: its own gyro bias and accelerometer offset.
                vnus = refit_nuisance(gb, group)
                plots.setdefault("validation_nuisance", {})[li - 100] = vnus
            p = greybox_kstep(gb, group, known, horizon=config.horizon, stride=stride, nuisance=vnus)
            v = greybox_residuals(gb, group, known, nuisance=vnus)
            keep, events = disturbance_mask(p, v, gb.sigma, history=30)
            if events:
                t_ev = ", ".join(f"{group[sg].t[a]:.2f} s" for sg, a, _ in events[:5])
                warnings.append(f"{len(events)} unmodelled disturbance(s) (a push or bump) in the validation data "
                                f"at {t_ev}; predictions across them are left out of the fits")
                # Their residual windows are left out of the whiteness tests too.
                bad = {(int(sg), int(a)) for sg, a, _ in events}
                ok = [(int(sg), int(a)) not in bad for sg, a in v["start"]]
                v = {"residuals": {c: [r for r, o in zip(rs, ok) if o] for c, rs in v["residuals"].items()},
                     "u": [x for x, o in zip(v["u"], ok) if o], "r": [x for x, o in zip(v["r"], ok) if o],
                     "windows": int(sum(ok)), "start": v["start"][np.asarray(ok)]}
            p = p.excluding(keep)
            if preds is None:
                preds, vres = p, v
            else:
                preds = GreyBoxPredictions(preds.horizon, preds.t0 + p.t0, preds.pred + p.pred, preds.meas + p.meas,
                                           (preds.keep or []) + (p.keep or []))
                vres = {"residuals": {c: vres["residuals"][c] + v["residuals"][c] for c in vres["residuals"]},
                        "u": vres["u"] + v["u"], "r": vres["r"] + v["r"], "windows": vres["windows"] + v["windows"]}
        for key, (ch, k) in FIT_KEYS.items():
            kk = config.horizon if k == 40 else k
            if kk <= config.horizon:
                fit[key] = preds.fit(ch, kk)
        for ch, parts in vres["residuals"].items():
            white[ch] = whiteness(parts)
        src = vres["r"] if all(np.isfinite(r).any() for r in vres["r"]) else vres["u"]
        white["cross"] = {ch: cross_correlation(src, parts) for ch, parts in vres["residuals"].items()}
        white["cross_input"] = "r" if src is vres["r"] else "u"
        timing["validation"] = time.perf_counter() - t0
        plots["greybox_predictions"] = preds
        plots["greybox_residuals"] = vres
        for ch, w in white.items():
            if ch in ("cross", "cross_input"):
                continue
            if w.get("outside", 0) > 0.3:
                warnings.append(f"the {ch} residuals are not white ({100 * w['outside']:.0f} % of the "
                                "autocorrelation lags outside the 95 % band): unmodelled dynamics or coloured noise")
    # 4. Black-box.
    bb, bb_fit = None, {}
    if config.blackbox:
        say("identify: black-box predictor-form model (PBSID)")
        t0 = time.perf_counter()
        outputs = _bb_outputs(est_frames[0])
        if not outputs:
            warnings.append("no output column for the black-box model")
        else:
            pieces = _bb_pieces(est_frames, outputs)
            vpieces = _bb_pieces(val_frames, outputs)
            dt = 1.0 / sampling_stats(est_frames[0]["t"].to_numpy(float)).rate
            past = int(np.clip(round(0.1 / dt), 8, 40))
            try:
                models = PBSID(past=past).fit(pieces, config.orders, dt=dt, outputs=outputs)
            except IdentificationError as exc:
                warnings.append(f"black-box model not identified: {exc}")
                models = {}
            horizon = min(config.horizon, max(1, int(round(2.0 / dt))))
            scores = {}
            for n, m in models.items():
                f = _bb_scores(m, vpieces, horizon)
                vals = [v for v in f.values() if np.isfinite(v)]
                scores[n] = (float(np.mean(vals)) if vals else -np.inf, f)
            if scores:
                best = max(scores, key=lambda n: scores[n][0])
                bb = models[best].with_fit(scores[best][1], {n: s[0] for n, s in scores.items()})
                bb_fit = dict(scores[best][1])
                plots["blackbox_pieces"] = vpieces
        timing["blackbox"] = time.perf_counter() - t0
    if gb is None:
        fit = dict(bb_fit)
        if bb is not None and val_frames:
            pieces = _bb_pieces(val_frames, list(bb.outputs))
            res = [one_step_residuals(bb, u - u.mean(), y - y.mean(axis=0)) for u, y in pieces]
            for j, name in enumerate(bb.outputs):
                white[name] = whiteness([r[:, j] for r in res])
            white["cross"] = {name: cross_correlation([u[bb.past:] for u, _ in pieces], [r[:, j] for r in res])
                              for j, name in enumerate(bb.outputs)}
            white["cross_input"] = "u"
    timing["total"] = time.perf_counter() - t_all
    params = gb.params if gb is not None else known
    return IdentificationResult(
        params=params, known=_known_dict(known), estimates=estimates, nuisance=nuisance, greybox=gb, linear=lin,
        blackbox=bb, fit=fit, blackbox_fit=bb_fit, whiteness=white, warnings=tuple(dict.fromkeys(warnings)),
        diagnostics=tuple(diags), orientation=orient, sensors=out_sensors, validation=validation, timing=timing,
        config=config, plots=plots | {"est_frames": est_frames, "val_frames": val_frames})
