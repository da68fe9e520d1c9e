"""Validation: k-step-ahead fits, residual whiteness, input-residual correlation, frequency responses.

Fit values are NRMSE fits in percent, ``100 (1 - ||y - yhat|| / ||y - mean(y)||)``,
of k-step-ahead predictions: the prediction of ``y[t0 + k]`` uses the
measurements up to ``t0`` and the (logged) commands up to ``t0 + k - 1``.

Grey-box predictions start from a state estimated by a short moving-horizon
fit over the ``history`` samples up to ``t0`` (the same windowed fit as the
estimator, with the parameters fixed), then run the nonlinear model and the
sensor model forward. The firmware's tilt estimate (``theta`` column) is
predicted by running its complementary filter on the predicted gyro and
accelerometer readings from the logged value at ``t0``, and ``x`` as
``R (alpha + theta_est)`` as the firmware computes it, so every fit compares
like with like.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal, stats

from twsbr.plant.params import RobotParams
from twsbr.sysid.greybox import GreyBoxEstimator, GreyBoxResult, Windows, simulate_windows
from twsbr.sysid.measurements import estimate_filter_weight, reconstruct_states

__all__ = [
    "nrmse_fit",
    "whiteness",
    "cross_correlation",
    "GreyBoxPredictions",
    "greybox_kstep",
    "empirical_frequency_response",
    "FIT_KEYS",
    "greybox_residuals",
    "disturbance_mask",
]

#: The fit keys of the identification summary: (channel, horizon).
FIT_KEYS = {"theta_k1": ("theta", 1), "theta_k10": ("theta", 10), "theta_k40": ("theta", 40),
            "omega_k10": ("omega", 10), "x_k40": ("x", 40)}


def _window_params(result, obs_list, nuisance) -> dict:
    """Physical and nuisance values the window simulation of these segments uses."""
    params = result.params
    nus = dict(result.nuisance_for(obs_list[0].log if obs_list else 0))
    nus.update(nuisance or {})
    P = {n: getattr(params, n) for n in ("l", "Jc", "Ku", "mu0", "mu1", "dead", "coulomb")}
    P.update({"gyro_bias": nus.get("gyro_bias", 0.0), "accel_offset": nus.get("accel_offset", 0.0),
              "imu_height": nus.get("imu_height", result.setup.imu_height or result.setup.imu_height_guess),
              "filter_weight": nus.get("filter_weight", result.setup.filter_weight or
                                       result.setup.filter_weight_guess)})
    return P


def nrmse_fit(y, yhat) -> float:
    """NRMSE fit [%] of ``yhat`` to ``y`` (both (N,) or (N, m); columns pooled)."""
    y = np.asarray(y, dtype=float)
    yhat = np.asarray(yhat, dtype=float)
    ok = np.isfinite(y) & np.isfinite(yhat)
    if ok.sum() < 3:
        return float("nan")
    y, yhat = y[ok], yhat[ok]
    den = np.linalg.norm(y - np.mean(y))
    if den <= 0:
        return float("nan")
    return float(100.0 * (1.0 - np.linalg.norm(y - yhat) / den))


def _acf(e, lags):
    e = e - np.mean(e)
    d = float(e @ e)
    if d <= 0:
        return np.zeros(lags)
    return np.array([float(e[:-k] @ e[k:]) / d for k in range(1, lags + 1)])


def whiteness(residuals, *, lags: int = 25) -> dict:
    """Autocorrelation test of residuals.

    Parameters
    ----------
    residuals : ndarray (N,) or list of ndarray
        One channel's residuals (segments are concatenated lag-safely when a list).
    lags : int

    Returns
    -------
    dict
        ``acf`` (lags,), ``band`` (95 % band ``1.96 / sqrt(N)``), ``outside``
        (fraction of lags outside the band), ``ljung_box`` statistic and
        ``p_value``, ``white`` (p > 0.01).
    """
    parts = residuals if isinstance(residuals, list) else [residuals]
    parts = [np.asarray(p, dtype=float)[np.isfinite(p)] for p in parts]
    parts = [p for p in parts if p.size > lags + 2]
    if not parts:
        return {"acf": [], "band": float("nan"), "outside": float("nan"), "ljung_box": float("nan"),
                "p_value": float("nan"), "white": False, "n": 0}
    n = sum(p.size for p in parts)
    acf = np.zeros(lags)
    for p in parts:
        acf += _acf(p, lags) * p.size
    acf /= n
    band = 1.959963984540054 / np.sqrt(n)
    q = n * (n + 2) * float(np.sum(acf**2 / (n - np.arange(1, lags + 1))))
    pv = float(stats.chi2.sf(q, lags))
    return {"acf": acf.tolist(), "band": float(band), "outside": float(np.mean(np.abs(acf) > band)),
            "ljung_box": q, "p_value": pv, "white": bool(pv > 0.01), "n": int(n)}


def cross_correlation(u, e, *, lags: int = 25) -> dict:
    """Normalized cross-correlation of input ``u`` and residuals ``e`` at lags ``-lags..lags``.

    A positive lag ``k`` correlates ``u[t]`` with ``e[t + k]`` (past inputs
    that the model should have explained). Lists are treated as segments.
    """
    us = u if isinstance(u, list) else [u]
    es = e if isinstance(e, list) else [e]
    ks = np.arange(-lags, lags + 1)
    acc = np.zeros(ks.size)
    n = 0
    for ui, ei in zip(us, es):
        ui = np.asarray(ui, dtype=float)
        ei = np.asarray(ei, dtype=float)
        ok = np.isfinite(ui) & np.isfinite(ei)
        ui, ei = ui[ok] - ui[ok].mean(), ei[ok] - ei[ok].mean()
        if ui.size <= 2 * lags + 2:
            continue
        d = np.sqrt(float(ui @ ui) * float(ei @ ei))
        if d <= 0:
            continue
        for j, k in enumerate(ks):
            if k >= 0:
                acc[j] += float(ui[:ui.size - k] @ ei[k:]) / d * ui.size
            else:
                acc[j] += float(ui[-k:] @ ei[:ei.size + k]) / d * ui.size
        n += ui.size
    if n == 0:
        return {"lags": ks.tolist(), "ccf": [], "band": float("nan"), "outside": float("nan"), "n": 0}
    ccf = acc / n
    band = 1.959963984540054 / np.sqrt(n)
    return {"lags": ks.tolist(), "ccf": ccf.tolist(), "band": float(band),
            "outside": float(np.mean(np.abs(ccf) > band)), "n": int(n)}


@dataclass(frozen=True)
class GreyBoxPredictions:
    """k-step-ahead predictions of the grey-box model on one or more segments.

    Attributes
    ----------
    horizon : int
        Longest horizon K.
    t0 : list of ndarray (M_i,)
        Row index (in each segment) of each prediction's origin.
    pred : list of dict
        Per segment: channel -> (M_i, K + 1) predictions at horizons 0..K
        (channels ``theta``, ``omega``, ``x`` as logged, and ``gyro``,
        ``accel``, ``enc`` as in the estimator).
    meas : list of dict
        The same shape: the measured values.
    """

    horizon: int
    t0: list
    pred: list
    meas: list
    keep: list | None = None

    def excluding(self, keep: list) -> "GreyBoxPredictions":
        """The same predictions with a boolean mask per segment of the origins to use."""
        return GreyBoxPredictions(self.horizon, self.t0, self.pred, self.meas, list(keep))

    def fit(self, channel: str, k: int) -> float:
        """NRMSE fit [%] of the ``k``-step predictions of ``channel`` (pooled over segments)."""
        ys, yh = [], []
        for j, (p, m) in enumerate(zip(self.pred, self.meas)):
            if channel in p and p[channel].shape[1] > k:
                sel = slice(None) if self.keep is None else self.keep[j]
                ys.append(m[channel][sel, k]), yh.append(p[channel][sel, k])
        if not ys:
            return float("nan")
        return nrmse_fit(np.concatenate(ys), np.concatenate(yh))

    def residuals(self, channel: str, k: int = 1) -> list:
        """Per segment, measured minus ``k``-step prediction (ordered by origin)."""
        return [m[channel][:, k] - p[channel][:, k] for p, m in zip(self.pred, self.meas) if channel in p]


def greybox_kstep(result: GreyBoxResult, obs_list, known: RobotParams, *, horizon: int = 40,
                  history: int = 30, stride: int = 1, nuisance: dict | None = None) -> GreyBoxPredictions:
    """k-step-ahead predictions of the grey-box model on observations.

    Parameters
    ----------
    result : GreyBoxResult
    obs_list : list of Observations
        Segments (e.g. a validation log).
    known : RobotParams
        Supplies m, M, R, Jw, g (the identified parameters come from ``result``).
    horizon : int
        Longest horizon K [samples].
    history : int
        Samples up to the origin used to estimate its state.
    stride : int
        Origins every ``stride`` samples.
    nuisance : dict, optional
        Sensor nuisance values (gyro bias, accelerometer offset) of these
        segments' log; default: the estimate's (for its first log).
    """
    params = result.params
    P = _window_params(result, obs_list, nuisance)
    est = GreyBoxEstimator(params, setup=result.setup, substeps=result.substeps)
    est._sub = result.substeps
    wts = {c: 1.0 / max(s, 1e-12) for c, s in result.sigma.items()}
    H = int(history)
    K = int(horizon)
    preds, meas, origins = [], [], []
    for ob in obs_list:
        chans = ob.channels
        n = ob.n
        t0 = np.arange(H - 1, n - K, stride)
        if t0.size == 0:
            preds.append({}), meas.append({}), origins.append(t0)
            continue
        S = t0.size
        L = H + K
        start = t0 - H + 1
        idx = start[:, None] + np.arange(L)[None, :]
        U = ob.u[idx]
        Up = np.where(idx > 0, ob.u[np.maximum(idx - 1, 0)], ob.u_prev)
        src = {"gyro": ob.gyro, "accel": ob.accel, "cf": ob.theta_cf, "enc": ob.alpha}
        Y, M = {}, {}
        for c in chans:
            Y[c] = src[c][idx]
            M[c] = np.zeros((S, L))
            M[c][:, :H] = 1.0
        cf_prev = ofw = None
        if "cf" in chans:
            cf_prev = np.where(idx > 0, ob.theta_cf[np.maximum(idx - 1, 0)], ob.theta_cf[0])
            ofw = ob.omega_fw[idx]
            M["cf"][idx == 0] = 0.0
        win = Windows(U=U, Uprev=Up, Y=Y, M=M, cf_prev=cf_prev, omega_fw=ofw,
                      start=np.column_stack([np.zeros(S, dtype=np.int64), start]), dt=ob.dt)
        # Initial states from a smooth reconstruction, refined by the windowed fit.
        st = reconstruct_states(ob, params, imu_height=P["imu_height"], gyro_bias=P["gyro_bias"],
                                accel_offset=P["accel_offset"], filter_weight=P["filter_weight"])
        z = np.column_stack([st["x"][start], st["theta"][start], st["v"][start], st["omega"][start]])
        _, z, _, _, _ = est._lm(win, [], np.zeros(0), z, P, dict(wts), max_iter=5, fit_params=False)
        out, traj = simulate_windows(win, P, z[:, None, :], params, accel_lag=result.setup.accel_lag, substeps=result.substeps,
                                     states=True)
        sl = slice(H - 1, H + K)
        p_ch = {c: out[c][:, 0, sl] for c in chans}
        m_ch = {c: Y[c][:, sl] for c in chans}
        # Logged quantities: gyro rate as the firmware gives it, its filter, its x.
        x_m, th_m, v_m, w_m = (traj[:, 0, sl, i] for i in range(4))
        # The logged omega column relative to the true rate (calibrated or raw gyro).
        b_col = P["gyro_bias"] - (float(np.median(ob.gyro - ob.omega_fw)) if ob.gyro_raw and ob.omega_fw is not None
                                  else 0.0)
        if ob.omega_fw is not None:
            p_ch["omega"] = w_m + b_col
            m_ch["omega"] = ob.omega_fw[idx][:, sl]
        if ob.theta_cf is not None and ob.omega_fw is not None:
            a, c0 = P["filter_weight"], 0.0
            if "accel" in chans:
                a_est, c_est = estimate_filter_weight(ob.theta_cf, ob.omega_fw, ob.accel, ob.dt)
                if np.isfinite(a_est) and 0.0 <= a_est < 1.0:
                    a, c0 = a_est, c_est
                tilt = p_ch["accel"]
            else:
                tilt = (p_ch["cf"] - a * (cf_prev[:, sl] + ofw[:, sl] * ob.dt)) / max(1.0 - a, 1e-9)
            th_cf = np.empty_like(w_m)
            th_cf[:, 0] = ob.theta_cf[t0]
            for j in range(1, K + 1):
                th_cf[:, j] = a * (th_cf[:, j - 1] + (w_m[:, j] + b_col) * ob.dt) + (1 - a) * tilt[:, j] + c0
            p_ch["theta"] = th_cf
            m_ch["theta"] = ob.theta_cf[idx][:, sl]
            if ob.x is not None:
                alpha = x_m / params.R - th_m
                if ob.alpha is not None:
                    # The firmware's x uses the quantized encoder: match its mean offset.
                    alpha = alpha + np.mean(ob.alpha[idx][:, :H] - (traj[:, 0, :H, 0] / params.R
                                                                   - traj[:, 0, :H, 1]), axis=1)[:, None]
                p_ch["x"] = params.R * (alpha + th_cf)
                m_ch["x"] = ob.x[idx][:, sl]
        preds.append(p_ch)
        meas.append(m_ch)
        origins.append(t0)
    return GreyBoxPredictions(horizon=K, t0=origins, pred=preds, meas=meas)


def empirical_frequency_response(u, y, r, dt, *, nperseg: int | None = None):
    """Closed-loop-consistent frequency response from the excitation ``r``: ``G = S_yr / S_ur``.

    Parameters
    ----------
    u : ndarray (N,)
        Applied command.
    y : ndarray (N,) or (N, m)
        Outputs.
    r : ndarray (N,)
        Excitation (uncorrelated with the noise, so the ratio is unbiased in closed loop).
    dt : float
    nperseg : int, optional
        Welch segment length (default ~ N / 8, a power of two).

    Returns
    -------
    freqs : ndarray (F,)
        [Hz]
    G : ndarray (F, m), complex
    coherence : ndarray (F,)
        Squared coherence between r and u.
    """
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    n = len(u)
    if nperseg is None:
        nperseg = int(2 ** np.floor(np.log2(max(n // 8, 64))))
    fs = 1.0 / dt
    f, sur = signal.csd(r, u, fs=fs, nperseg=nperseg)
    G = np.empty((f.size, y.shape[1]), dtype=complex)
    for j in range(y.shape[1]):
        _, syr = signal.csd(r, y[:, j], fs=fs, nperseg=nperseg)
        G[:, j] = syr / np.where(np.abs(sur) > 0, sur, np.nan)
    _, coh = signal.coherence(r, u, fs=fs, nperseg=nperseg)
    return f, G, coh


def greybox_residuals(result: GreyBoxResult, obs_list, known: RobotParams, *, nuisance: dict | None = None) -> dict:
    """Output-error residuals of the grey-box model on (validation) segments.

    The segments are tiled into windows of the estimator's length; each
    window's initial state is fitted with the parameters held fixed, as in
    the estimation. With a correct model the residuals are the sensors'
    noise: white, and uncorrelated with past inputs.

    Returns
    -------
    dict
        ``residuals``: channel -> list of (L,) arrays (one per window, NaN where
        masked); ``u`` and ``r``: matching lists of the window's command and
        excitation (``r`` may be all NaN); ``windows``: count.
    """
    from twsbr.sysid.greybox import make_windows

    params = result.params
    P = _window_params(result, obs_list, nuisance)
    dt = obs_list[0].dt
    L = max(int(round(result.window / dt)), 8)
    win = make_windows(obs_list, L)
    est = GreyBoxEstimator(params, setup=result.setup, substeps=result.substeps)
    est._sub = result.substeps
    z = np.empty((win.U.shape[0], 4))
    states = [reconstruct_states(o, params, imu_height=P["imu_height"], gyro_bias=P["gyro_bias"],
                                 accel_offset=P["accel_offset"], filter_weight=P["filter_weight"]) for o in obs_list]
    for k, (i, s) in enumerate(win.start):
        st = states[i]
        z[k] = (st["x"][s], st["theta"][s], st["v"][s], st["omega"][s])
    wts = {c: 1.0 / max(s, 1e-12) for c, s in result.sigma.items()}
    # States: first on each window's short prefix (nearly linear), then over the whole window.
    _, z, _, _, _ = est._lm(est._prefix(win, min(L, 30)), [], np.zeros(0), z, P, wts, max_iter=8, fit_params=False)
    _, z, _, _, _ = est._lm(win, [], np.zeros(0), z, P, wts, max_iter=8, fit_params=False)
    pred = simulate_windows(win, P, z[:, None, :], params, accel_lag=result.setup.accel_lag, substeps=result.substeps)
    res = {c: [np.where(win.M[c][k] > 0, win.Y[c][k] - pred[c][k, 0], np.nan) for k in range(win.U.shape[0])]
           for c in win.channels}
    us, rs = [], []
    Lw = win.U.shape[1]
    for k, (i, s) in enumerate(win.start):
        o = obs_list[i]
        m = int(np.sum(win.M["gyro"][k] > 0))
        u = np.full(Lw, np.nan)
        r = np.full(Lw, np.nan)
        u[:m] = o.u[s:s + m]
        if o.r is not None:
            r[:m] = o.r[s:s + m]
        us.append(u), rs.append(r)
    return {"residuals": res, "u": us, "r": rs, "windows": int(win.U.shape[0]), "start": win.start.copy()}


def disturbance_mask(preds: GreyBoxPredictions, vres: dict, sigma: dict, *, history: int, factor: float = 10.0):
    """Origins whose prediction span meets an unmodelled disturbance (a push, a bump).

    A window of :func:`greybox_residuals` whose gyro residual RMS exceeds
    ``factor`` times the median window's is a disturbance: an external
    impulse no model of the robot can predict. Predictions whose history or
    horizon overlaps one are left out of the fits.

    Returns
    -------
    keep : list of ndarray of bool
        Per segment of ``preds``.
    events : list of (segment, first row, last row)
    """
    ch = "gyro" if "gyro" in vres["residuals"] else next(iter(vres["residuals"]))
    rms = np.array([np.sqrt(np.nanmean(r ** 2)) if np.isfinite(r).any() else 0.0 for r in vres["residuals"][ch]])
    med = float(np.median(rms[rms > 0])) if np.any(rms > 0) else 0.0
    bad = rms > factor * med if med > 0 else np.zeros(rms.size, dtype=bool)
    L = len(vres["residuals"][ch][0]) if vres["residuals"][ch] else 0
    events = [(int(seg), int(row), int(row + L - 1)) for (seg, row), b in zip(vres["start"], bad) if b]
    keep = []
    for j, t0 in enumerate(preds.t0):
        k = np.ones(t0.size, dtype=bool)
        for seg, a, b in events:
            if seg == j:
                k &= ~((t0 + preds.horizon >= a) & (t0 - history + 1 <= b))
        keep.append(k)
    return keep, events
