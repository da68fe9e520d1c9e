"""Unit tests of the identification building blocks: segments, diagnostics, validation statistics,
the black-box subspace method and the model file (fast, no closed-loop identification)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from twsbr.errors import FileFormatError, IdentificationError
from twsbr.plant.linear import c2d_zoh
from twsbr.sysid.blackbox import PBSID, predict_kstep
from twsbr.sysid.diagnostics import check_log, excitation_order, feedback_fraction, orientation
from twsbr.sysid.measurements import accel_tilt_model, estimate_filter_weight
from twsbr.sysid.segments import resample_uniform, sampling_stats, split_segments
from twsbr.sysid.uncertainty import profiled_normal_equations
from twsbr.sysid.validation import cross_correlation, nrmse_fit, whiteness


def _table(n=4000, rate=200.0, seed=0, feedback_only=False):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    theta = 0.02 * np.sin(2 * np.pi * 0.7 * t) + 0.002 * rng.standard_normal(n)
    omega = np.gradient(theta, t) + 0.01 * rng.standard_normal(n)
    r = np.zeros(n) if feedback_only else 40.0 * np.sign(rng.standard_normal(n))
    u = np.clip(np.rint(900 * theta + 45 * omega + r), -255, 255)
    return pd.DataFrame({"t": t, "u": u, "r": r, "theta": theta, "omega": omega, "x": 0.01 * t, "v": 0.01 + 0 * t})


# -- segments -----------------------------------------------------------------------------------------

def test_split_at_falls_gaps_and_nan():
    df = _table(6000)
    df.loc[1000:1100, "theta"] = 1.2        # a fall
    df.loc[3000, "omega"] = np.nan          # a NaN row
    t = df["t"].to_numpy().copy()
    t[4500:] += 0.5                         # a 0.5 s gap in the time column
    df["t"] = t
    split = split_segments(df, min_duration=1.0)
    assert split.falls == 1
    assert split.sampling.gaps == 1
    bounds = [(s.start, s.stop) for s in split.segments]
    # Cut at the fall (with its margin), at the NaN row and at the gap.
    assert len(bounds) == 4
    assert bounds[0][1] <= 1000 and bounds[1][0] > 1100
    assert any(s.stop == 3000 for s in split.segments) and any(s.start == 3001 for s in split.segments)
    assert any(s.start == 4500 for s in split.segments)
    assert any("fall" in m for m in split.messages) and any("gap" in m for m in split.messages)


def test_sampling_stats_and_resampling_fill_short_gaps():
    t = np.arange(0, 10, 0.05)
    keep = np.ones(t.size, dtype=bool)
    keep[[30, 31, 90]] = False
    df = pd.DataFrame({"t": t[keep], "u": np.where(t[keep] > 5, 10.0, 0.0), "theta": np.sin(t[keep])})
    st = sampling_stats(df["t"])
    assert st.gaps == 2 and st.irregular and abs(st.dt - 0.05) < 1e-9
    pieces, info = resample_uniform(df)
    assert len(pieces) == 1 and info["filled"] == 3
    p = pieces[0]
    assert np.allclose(np.diff(p["t"]), 0.05)
    assert np.allclose(p["theta"], np.sin(p["t"]), atol=5e-3)  # linear fill over 0.15 s
    assert set(np.unique(p["u"])) <= {0.0, 10.0}   # the input is held, not interpolated


# -- diagnostics ----------------------------------------------------------------------------------------

def test_pure_feedback_is_refused_with_the_excitation_hint():
    d = check_log(_table(feedback_only=True).drop(columns=["r"]), name="pd.csv")
    assert d.has("pure_feedback")
    with pytest.raises(IdentificationError, match="twsbr log --excite"):
        d.raise_for_errors()
    r2, _ = feedback_fraction(_table(feedback_only=False))
    assert r2 < 0.5


def test_excited_log_passes():
    d = check_log(_table(), name="ok")
    assert not d.errors, d.errors
    assert d.orientation == "upright"


@pytest.mark.parametrize("mutate, code", [
    (lambda df: df.assign(theta=np.degrees(df["theta"]) * 10), "units_theta"),
    (lambda df: df.assign(omega=np.degrees(df["omega"]) * 20), "units_omega"),
    (lambda df: df.assign(u=df["u"] * 10), "units_u"),
    (lambda df: df.iloc[:400], "too_short"),
    (lambda df: df.assign(u=np.where(np.arange(len(df)) % 4, 255.0, -255.0)), "saturation"),
    (lambda df: df.drop(columns=["theta", "omega"]), "columns"),
])
def test_bad_logs_get_clear_errors(mutate, code):
    d = check_log(mutate(_table()), name="bad")
    assert d.has(code), [f.code for f in d.findings]
    assert any(f.level == "error" for f in d.findings if f.code == code)


def test_nan_rows_warn_and_hanging_robot_is_recognized():
    df = _table()
    df.loc[10:20, "theta"] = np.nan
    d = check_log(df)
    assert d.has("nan") and not d.errors
    hang = _table().assign(theta=lambda x: math.pi - 0.3 + x["theta"])
    d = check_log(hang)
    assert d.orientation == "hanging" and d.has("hanging") and not d.errors
    assert orientation(np.full(10, 0.01)) == "upright"


def test_excitation_order():
    rng = np.random.default_rng(1)
    assert excitation_order(rng.standard_normal(5000)) >= 30
    assert excitation_order(np.sin(0.3 * np.arange(5000))) <= 4   # one sine: order 2 (plus edge effects)
    assert excitation_order(np.zeros(100)) == 0


# -- measurement model ----------------------------------------------------------------------------------

def test_accel_tilt_model_matches_the_sensor_model():
    from twsbr.plant.sensors import accel_tilt, imu_raw

    rng = np.random.default_rng(2)
    th, w = rng.uniform(-0.3, 0.3, 200), rng.uniform(-3, 3, 200)
    vd, wd = rng.uniform(-3, 3, 200), rng.uniform(-50, 50, 200)
    acc, _ = imu_raw(th, w, vd, wd, imu_height=0.06, accel_offset=0.004)
    ours = accel_tilt_model(th, w, vd, wd, imu_height=0.06, accel_offset=0.004)
    assert np.max(np.abs(ours - accel_tilt(acc))) < 2e-4   # within the int16 rounding


def test_filter_weight_is_recovered_from_a_filtered_signal():
    rng = np.random.default_rng(3)
    n, dt, a = 3000, 0.005, 0.97
    acc = 0.05 * rng.standard_normal(n)
    w = rng.standard_normal(n)
    th = np.zeros(n)
    for k in range(1, n):
        th[k] = a * (th[k - 1] + (w[k] - 0.02) * dt) + (1 - a) * acc[k]
    a_hat, c = estimate_filter_weight(th, w, acc, dt)
    assert abs(a_hat - a) < 1e-9
    assert abs(c + a * 0.02 * dt) < 1e-9


# -- statistics -----------------------------------------------------------------------------------------

def test_nrmse_whiteness_and_cross_correlation():
    rng = np.random.default_rng(4)
    y = rng.standard_normal(2000)
    assert nrmse_fit(y, y) == pytest.approx(100.0)
    assert nrmse_fit(y, np.full_like(y, y.mean())) == pytest.approx(0.0)
    white = whiteness(rng.standard_normal(4000))
    assert white["white"] and white["outside"] < 0.2
    ar = np.zeros(4000)
    e = rng.standard_normal(4000)
    for k in range(1, 4000):
        ar[k] = 0.8 * ar[k - 1] + e[k]
    assert not whiteness(ar)["white"]
    u = rng.standard_normal(4000)
    res = np.concatenate([[0, 0, 0], u[:-3]]) + 0.1 * rng.standard_normal(4000)
    cc = cross_correlation(u, res, lags=10)
    assert np.argmax(cc["ccf"]) == cc["lags"].index(3)


def test_schur_step_equals_the_full_gauss_newton_step():
    rng = np.random.default_rng(5)
    S, n, P, K = 6, 30, 3, 4
    Jp, Jz, r = rng.standard_normal((S, n, P)), rng.standard_normal((S, n, K)), rng.standard_normal((S, n))
    dp, dz, _, _ = profiled_normal_equations(Jp, Jz, r)
    J = np.zeros((S * n, P + S * K))
    for s in range(S):
        J[s * n:(s + 1) * n, :P] = Jp[s]
        J[s * n:(s + 1) * n, P + s * K:P + (s + 1) * K] = Jz[s]
    full = np.linalg.lstsq(J, r.ravel(), rcond=None)[0]
    assert np.allclose(dp, full[:P]) and np.allclose(dz.ravel(), full[P:])


# -- black box ------------------------------------------------------------------------------------------

def test_pbsid_recovers_an_unstable_plant_in_closed_loop():
    """Closed-loop data of an open-loop unstable plant: the predictor-form estimate finds its poles."""
    rng = np.random.default_rng(6)
    Ac = np.array([[0.0, 1.0], [30.0, -2.0]])     # unstable pole at ~ +4.5 /s
    Bc = np.array([[0.0], [-1.0]])
    dt = 0.01
    A, B = c2d_zoh(Ac, Bc, dt)
    C = np.eye(2)
    n = 20000
    x = np.zeros(2)
    u, y = np.zeros(n), np.zeros((n, 2))
    r = 2.0 * np.sign(rng.standard_normal(n))
    for k in range(n):
        y[k] = C @ x + 0.002 * rng.standard_normal(2)
        u[k] = 60.0 * y[k, 0] + 8.0 * y[k, 1] + r[k]      # stabilizing feedback on the noisy outputs
        x = A @ x + B[:, 0] * u[k] + 0.001 * rng.standard_normal(2)
    models = PBSID(past=15).fit([(u[:15000], y[:15000])], [2], dt=dt, outputs=["a", "b"])
    est = np.sort(np.abs(models[2].poles))
    true = np.sort(np.abs(np.linalg.eigvals(A)))
    assert np.allclose(est, true, atol=0.01)
    pk = predict_kstep(models[2], u[15000:] - u[15000:].mean(), y[15000:] - y[15000:].mean(axis=0), [5])
    idx, yh = pk[5]
    yv = y[15000:] - y[15000:].mean(axis=0)
    assert nrmse_fit(yv[idx, 0], yh[:, 0]) > 55   # process noise on an unstable plant limits it


# -- model file -----------------------------------------------------------------------------------------

def test_model_file_refuses_other_kinds(tmp_path):
    from twsbr.files import write_json
    from twsbr.sysid.model_file import load_model

    write_json(tmp_path / "c.json", "twsbr.controller", {"x": 1})
    with pytest.raises(FileFormatError, match="model file"):
        load_model(tmp_path / "c.json")
    with pytest.raises(FileFormatError):
        load_model(tmp_path / "missing.json")
