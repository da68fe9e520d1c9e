"""The bundled datasets: loader API, ground truth, informative excitation, byte-for-byte reproducibility."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from twsbr import datasets
from twsbr.datasets import bundled, make_datasets
from twsbr.errors import ParameterError
from twsbr.plant.params import RobotParams, load_robot


def test_names_and_default():
    assert datasets.names() == ["prbs", "multisine", "added_mass", "validation"]
    assert datasets.DEFAULT_DATASET == "prbs" == datasets.names()[0]
    with pytest.raises(ParameterError, match="unknown dataset"):
        datasets.load("nope")


def test_total_size_under_2_mb():
    total = sum(p.stat().st_size for p in bundled.DATA_DIR.iterdir() if p.is_file())
    assert total <= 2 * 1024 * 1024


@pytest.mark.parametrize("name", ["prbs", "multisine", "added_mass", "validation"])
def test_load_returns_table_and_truth(name):
    df, meta = datasets.load(name)
    entry = bundled.describe(name)
    assert len(df) == int(entry["duration"] * entry["rate"])
    assert list(df.columns[:7]) == ["t", "u", "r", "theta", "omega", "x", "v"]
    q = df.attrs["quality"]
    assert q["ok"], q["problems"]
    assert q["rate"] == pytest.approx(200.0)
    robot = meta["robot"]
    assert isinstance(robot, RobotParams)
    defaults = RobotParams()
    assert all(getattr(robot, k) != getattr(defaults, k) for k in ("m", "R", "l", "Jc", "Ku", "mu0", "mu1", "dead"))
    # The robot file says the same.
    params, extra = load_robot(meta["robot_file"])
    assert params == robot and extra["sensors"]["counts_per_rev"] == 780.0
    assert meta["sensors"].counts_per_rev == 780.0
    # Realistic sensors: a per-robot gyro bias, noise, quantised encoders.
    assert abs(meta["truth"]["gyro_bias_dps"]) > 0.01
    assert np.all(df["enc_l"] == np.round(df["enc_l"]))
    # The excitation applied is the spec's, bit for bit.
    spec = datasets.parse_excitation(meta["excitation"]["spec"])
    assert np.array_equal(df["r"].to_numpy(), spec.generate(len(df), 200).astype(float))
    # Informative and safe: +-40-ish counts, the robot never fell, did not drive off, rarely saturated.
    assert df["r"].abs().max() >= 35
    assert np.abs(df["theta"]).max() < 0.2 and np.abs(df["x"]).max() < 0.3
    assert meta["truth"]["fell_at"] is None and q["saturation"] < 0.01 and not q["falls"]
    # x is R (wheel angle + theta): the canonical convention.
    cpr = meta["calibration"]["counts_per_rev"]
    assert meta["calibration"]["wheel_radius"] == pytest.approx(robot.R)
    assert np.allclose(df["x"], robot.R * (2 * np.pi * df["enc_l"] / cpr + df["theta"]))


def test_added_mass_truth():
    _, meta = datasets.load("added_mass")
    base = RobotParams.from_dict(meta["truth"]["base_robot"])
    assert meta["robot"] == base.with_added_mass(0.2, height=0.08)
    _, prbs = datasets.load("prbs")
    assert base == prbs["robot"]


def test_multisine_and_prbs_excite_the_band():
    for name, lo, hi in (("prbs", 0.1, 20.0), ("multisine", 0.1, 15.0)):
        df, _ = datasets.load(name)
        r = df["r"].to_numpy()
        f = np.fft.rfftfreq(len(r), 1 / 200)
        p = np.abs(np.fft.rfft(r)) ** 2
        band = (f >= lo) & (f <= hi)
        assert p[band].sum() / p[1:].sum() > 0.6


def test_index_hashes_match_files():
    index = json.loads((bundled.DATA_DIR / "index.json").read_text())
    for name, entry in index["datasets"].items():
        data = (bundled.DATA_DIR / entry["file"]).read_bytes()
        assert hashlib.sha256(data).hexdigest() == entry["sha256"]
        toml = (bundled.DATA_DIR / entry["robot_file"]).read_bytes()
        assert hashlib.sha256(toml).hexdigest() == entry["robot_sha256"]


def _same_stack():
    import zlib

    import numpy

    made = json.loads((bundled.DATA_DIR / "index.json").read_text())["made_with"]
    return made == {"numpy": numpy.__version__, "zlib": zlib.ZLIB_RUNTIME_VERSION}


def test_validation_dataset_regenerates_byte_for_byte(tmp_path):
    spec = make_datasets.DATASETS["validation"]
    col, meta, _ = make_datasets.simulate_dataset(spec)
    stored, _ = datasets.load("validation")
    # The content is identical on any stack ...
    from twsbr.datasets.logs import save_raw_telemetry

    out = tmp_path / "validation.csv.gz"
    save_raw_telemetry(out, col, meta)
    again = datasets.load_log(out)
    for c in stored.columns:
        assert np.array_equal(stored[c].to_numpy(), again[c].to_numpy(), equal_nan=True), c
    # The same table as Parquet and as plain CSV reads back identically.
    for name in ("v.parquet", "v.csv"):
        save_raw_telemetry(tmp_path / name, col, meta)
        other = datasets.load_log(tmp_path / name)
        for c in stored.columns:
            assert np.array_equal(stored[c].to_numpy(), other[c].to_numpy(), equal_nan=True), (name, c)
        assert other.attrs["truth"] == again.attrs["truth"]
    # ... and the bytes too on the stack the files were made with.
    if not _same_stack():
        pytest.skip("bundled files were made with another numpy/zlib: bytes may differ, content checked")
    assert out.read_bytes() == bundled.data_file("validation").read_bytes()


@pytest.mark.slow
def test_every_dataset_regenerates_byte_for_byte():
    if not _same_stack():
        pytest.skip("bundled files were made with another numpy/zlib")
    assert make_datasets.check() == []


def test_readable_without_twsbr():
    """The bundled tables are plain gzipped CSV with a JSON comment line: any tool reads them."""
    import gzip

    import pandas as pd

    path = bundled.data_file("prbs")
    with gzip.open(path, "rt") as fh:
        head = fh.readline()
    assert head.startswith("# twsbr.raw-telemetry {")
    meta = json.loads(head.split(" ", 2)[2])
    assert meta["truth"]["robot"]["m"] == 0.82
    table = pd.read_csv(path, comment="#")
    assert len(table) == 12000 and "theta_e4" in table
