"""Identification on simulated closed-loop logs with known truth: accuracy, fits, variants, report, files.

The logs come from the batch simulator (realistic sensor model: MPU-6050
noise, gyro bias, accelerometer offset, complementary filter, accelerometer
disturbed by the robot's acceleration, encoder quantization) under a
stabilising controller with 60 s of excitation at +/-40 counts; the robots'
parameters are drawn away from the defaults.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from test_sysid_helpers import draw_params, simulate_logs
from twsbr.plant import RobotParams
from twsbr.sysid.pipeline import IdentifyConfig, identify

TARGET_5PCT = ("l", "Jc", "Ku", "mu1")


def _known(truth: RobotParams) -> RobotParams:
    """What a user measures: masses and radius; everything else at the defaults."""
    return RobotParams(m=truth.m, M=truth.M, R=truth.R, Jw=truth.Jw)


def _check_targets(res, truth: RobotParams):
    report = []
    for name in TARGET_5PCT:
        e = res.estimates[name]
        rel = e.value / getattr(truth, name) - 1
        report.append(f"{name}: {e.value:.5g} vs {getattr(truth, name):.5g} ({100 * rel:+.2f} %)")
        assert abs(rel) < 0.05, report
    d = res.estimates["dead"]
    assert abs(d.value - truth.dead) <= 2.0, (d, truth.dead)
    m0 = res.estimates["mu0"]
    assert abs(m0.value / truth.mu0 - 1) < 0.25 or (not m0.identifiable and m0.ci95[0] <= truth.mu0 <= m0.ci95[1])
    return report


@pytest.fixture(scope="module")
def pd_case():
    """Two robots under the PD + wheel-speed controller with PRBS; validation logs with a multisine."""
    rng = np.random.default_rng(11)
    robots = [draw_params(rng) for _ in range(2)]
    est = simulate_logs(robots, kind="prbs", controller="pd", seed=300)
    val = simulate_logs(robots, kind="multisine", controller="pd", seed=400, duration=30.0)
    results = [identify(e, known=_known(p), validate=v) for e, p, v in zip(est, robots, val)]
    return robots, results


def test_targets_on_prbs_with_pd_controller(pd_case):
    robots, results = pd_case
    for truth, res in zip(robots, results):
        print(_check_targets(res, truth))
        print("fit on the validation log:", res.fit)
        assert res.fit["theta_k10"] >= 90.0
        assert res.fit["omega_k10"] >= 90.0
        assert res.validation == "validation log(s)"
        # The grey-box linearization has the true robot's unstable pole.
        from twsbr.plant.linear import linearize

        lam_true = max(np.real(linearize(truth).poles))
        lam = max(np.real(res.linear.poles))
        assert abs(lam / lam_true - 1) < 0.05


def test_nuisance_is_estimated(pd_case):
    robots, results = pd_case
    for res in results:
        nus = {k: e.value for k, e in res.nuisance.items()}
        assert abs(nus["imu_height"] - 0.06) < 0.003          # SensorConfig().imu_height
        assert set(nus) >= {"gyro_bias", "accel_offset", "imu_height"}
        assert res.blackbox is not None and res.blackbox.order in IdentifyConfig().orders


def test_other_excitation_controller_and_no_dead_zone():
    """An LQR instead of the PD, a multisine instead of PRBS, and robots without a dead zone."""
    rng = np.random.default_rng(12)
    robots = [draw_params(rng, dead=False), draw_params(rng, dead=True)]
    logs = simulate_logs(robots, kind="multisine", controller="lqr", seed=500)
    for truth, df in zip(robots, logs):
        res = identify(df, known=_known(truth), config=IdentifyConfig(blackbox=False))
        print(_check_targets(res, truth))
        d = res.estimates["dead"]
        if truth.dead == 0:
            assert d.value < 1.0 and d.ci95[0] == 0.0
        assert res.fit["theta_k10"] >= 90.0, res.fit


def test_bundled_datasets():
    from twsbr import datasets

    df, meta = datasets.load("prbs")
    vdf, vmeta = datasets.load("validation")
    truth = meta["robot"]
    assert vmeta["robot"] == truth
    res = identify(df, known=_known(truth), validate=vdf)
    print(_check_targets(res, truth))
    print(res.fit)
    assert res.fit["theta_k10"] >= 90.0
    # The validation run has a push: found, and left out of the fits.
    assert any("disturbance" in w for w in res.warnings)
    # Multisine dataset, the fits on its own held-out part.
    df2, meta2 = datasets.load("multisine")
    res2 = identify(df2, known=_known(meta2["robot"]), config=IdentifyConfig(blackbox=False))
    _check_targets(res2, meta2["robot"])
    assert res2.fit["theta_k10"] >= 90.0


def test_added_mass_dataset_with_the_new_total_mass():
    from twsbr import datasets

    df, meta = datasets.load("added_mass")
    truth = meta["robot"]          # chassis with the added mass: m, l and Jc all changed
    res = identify(df, known=_known(truth), config=IdentifyConfig(blackbox=False))
    print(_check_targets(res, truth))


def test_summary_json_keys_model_file_and_report(pd_case, tmp_path):
    from twsbr.sysid.model_file import load_model, model_payload, save_model
    from twsbr.sysid.report import write_report
    from twsbr.tuning.modelfile import TuningModel

    robots, results = pd_case
    res = results[0]
    doc = json.loads(json.dumps(res.summary()))
    for key in ("params", "known", "nuisance", "linear", "blackbox", "fit", "whiteness", "warnings"):
        assert key in doc
    for name in ("l", "Jc", "Ku", "mu0", "mu1", "dead", "coulomb"):
        assert set(doc["params"][name]) >= {"value", "std", "ci95", "identifiable"}
    assert set(doc["known"]) >= {"m", "M", "R", "Jw"}
    assert doc["linear"]["state"] == ["x", "theta", "v", "omega"] and doc["linear"]["dt"] == pytest.approx(0.005)
    assert set(doc["blackbox"]) >= {"order", "A", "B", "C", "D"}
    assert set(doc["fit"]) == {"theta_k1", "theta_k10", "theta_k40", "omega_k10", "x_k40"}
    # Model file: round trip, and the tuner reads it.
    path = tmp_path / "model.json"
    save_model(path, model_payload(res, logs=["a.mcap"]))
    m = load_model(path)
    assert m.robot == res.params
    save_model(tmp_path / "again.json", m)
    assert json.loads((tmp_path / "again.json").read_text()) == json.loads(path.read_text())
    tm = TuningModel.from_dict(json.loads(path.read_text()))
    assert tm.params == res.params and set(tm.names) == set(res.estimates)
    sample = m.sample(5, seed=1)
    assert len(sample) == 5 and all(isinstance(p, RobotParams) for p in sample)
    # Report: renders, with its plots embedded.
    html_path = tmp_path / "report.html"
    write_report(html_path, res)
    text = html_path.read_text()
    assert text.count("data:image/png;base64,") >= 3 and "95 % interval" in text
    from browser import chromium_path, image_status

    if chromium_path():
        status = image_status(html_path)
        assert status["images"] and all(i["ok"] for i in status["images"]), status
        assert not status.get("external")


@pytest.mark.slow
def test_firmware_columns_only_and_several_logs():
    """No raw IMU/encoder columns: the firmware's tilt is used through its filter; two logs of one robot
    get their own gyro bias and accelerometer offset."""
    rng = np.random.default_rng(13)
    truth = draw_params(rng)
    logs = simulate_logs([truth, truth], kind="prbs", controller="pd", seed=600, truth=False)
    canon = logs[0][["t", "u", "r", "theta", "omega", "x", "v"]]
    res = identify(canon, known=_known(truth), config=IdentifyConfig(blackbox=False))
    assert set(res.greybox.sigma) == {"gyro", "cf", "enc"}
    assert abs(res.nuisance["filter_weight"].value - 0.98) < 0.002
    print(_check_targets(res, truth), res.fit)
    assert res.fit["theta_k10"] >= 90.0
    both = identify(logs, known=_known(truth), config=IdentifyConfig(blackbox=False, validation=False))
    assert {"gyro_bias#0", "gyro_bias#1", "accel_offset#0", "accel_offset#1"} <= set(both.nuisance)
    print(_check_targets(both, truth))
