"""load_log: our MCAP and raw tables, foreign CSV/Parquet (incl. real logs of other robots), quality report."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from twsbr.datasets.logs import CANONICAL, load_log, save_log
from twsbr.datasets.quality import LogQuality, check_log
from twsbr.errors import LogFormatError, ParameterError

REAL = Path(__file__).resolve().parents[2] / "shared" / "real-logs"
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason=f"real logs not present at {REAL}")


def _write(path, text):
    path.write_text(text)
    return path


def _synthetic(n=2000, rate=200.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    theta = 0.05 * np.sin(2 * np.pi * 0.7 * t) + 0.001 * rng.standard_normal(n)
    omega = 0.05 * 2 * np.pi * 0.7 * np.cos(2 * np.pi * 0.7 * t)
    x = 0.1 * np.sin(2 * np.pi * 0.2 * t)
    v = 0.1 * 2 * np.pi * 0.2 * np.cos(2 * np.pi * 0.2 * t)
    u = np.clip(900 * theta + 45 * omega, -255, 255).round()
    return pd.DataFrame({"t": t, "u": u, "r": np.zeros(n), "theta": theta, "omega": omega, "x": x, "v": v})


# ---------------------------------------------------------------------------
# Foreign CSV: mapping, units, rate
# ---------------------------------------------------------------------------


def test_csv_columns_units_rate_mapping(tmp_path):
    df0 = _synthetic()
    foreign = pd.DataFrame({
        "timestamp_ms": (df0.t * 1000).round().astype(int), "angle": np.degrees(df0.theta),
        "angle_dt": np.degrees(df0.omega), "pwm": df0.u / 2.55, "pos": df0.x * 100, "pos_dt": df0.v * 100,
    })
    path = tmp_path / "f.csv"
    foreign.to_csv(path, index=False)
    df = load_log(path, columns={"t": "timestamp_ms", "theta": "angle", "omega": "angle_dt", "u": "pwm",
                                 "x": "pos", "v": "pos_dt"},
                  units={"t": "ms", "theta": "deg", "omega": "deg/s", "u": "percent", "x": "cm", "v": "cm/s"})
    assert list(df.columns[:7]) == list(CANONICAL)
    for c in ("t", "theta", "omega", "u", "x", "v"):
        assert np.allclose(df[c], df0[c], atol=1e-9), c
    assert df.attrs["missing"] == ["r"] and df["r"].isna().all()
    q = df.attrs["quality"]
    assert q["rate"] == pytest.approx(200) and not q["unit_warnings"] and q["ok"], q["problems"]
    # Positional columns and --rate for a file without a time column.
    nohead = tmp_path / "n.csv"
    nohead.write_text("\n".join(f"{a:.5f};{b:.5f};{c:.1f}" for a, b, c in zip(df0.theta, df0.omega, df0.u)) + "\n")
    df = load_log(nohead, columns={"theta": "0", "omega": "1", "u": "2"}, rate=200)
    assert np.allclose(df["t"], df0["t"]) and np.allclose(df["theta"], df0["theta"], atol=1e-5)
    with pytest.raises(LogFormatError, match="--rate"):
        load_log(nohead, columns={"theta": "0", "omega": "1", "u": "2"})
    with pytest.raises(LogFormatError, match="not in the log"):
        load_log(path, columns={"theta": "nope"})
    with pytest.raises(ParameterError, match="unknown unit"):
        load_log(path, units={"theta": "furlong"})
    with pytest.raises(ParameterError, match="unknown target"):
        load_log(path, columns={"speed_of_light": "pwm"})


def test_cli_log_options_reach_load_log(tmp_path):
    from twsbr.cli.common import add_log_options, log_options

    p = argparse.ArgumentParser()
    add_log_options(p)
    opts = log_options(p.parse_args(["--columns", "theta=angle,u=pwm", "--units", "theta=deg,u=percent",
                                     "--rate", "50"]))
    path = _write(tmp_path / "a.csv", "angle,pwm\n1.0,10\n2.0,-10\n3.0,0\n")
    df = load_log(path, **opts)
    assert np.allclose(df["theta"], np.radians([1, 2, 3])) and np.allclose(df["u"], [25.5, -25.5, 0])
    assert np.allclose(df["t"], [0, 0.02, 0.04])


def test_quality_finds_every_problem():
    df = _synthetic(n=4000)
    assert check_log(df).ok
    bad = df.copy()
    bad = bad.drop(index=range(1000, 1010)).reset_index(drop=True)        # a gap of 10 samples
    bad.loc[2000, "t"] = bad.loc[1999, "t"]                                 # a duplicate time
    bad.loc[2500:2540, "theta"] = 1.0                                       # a fall (57 deg)
    bad.loc[3000, "omega"] = np.nan
    q = check_log(bad)
    assert not q.ok
    assert q.gaps and q.gaps[0][2] == 10 and q.missing_samples >= 10
    assert q.duplicate_times == 1
    assert len(q.falls) == 1 and q.falls[0][0] == pytest.approx(bad.t[2500])
    assert q.nan_counts == {"omega": 1}
    text = " ".join(q.problems)
    for word in ("gap", "duplicate", "fallen", "NaN"):
        assert word in text
    # Irregular sampling and implausible units.
    jit = df.copy()
    jit["t"] = jit["t"] + np.random.default_rng(1).uniform(-0.002, 0.002, len(jit))
    jit = jit.sort_values("t").reset_index(drop=True)
    assert check_log(jit).irregular
    deg = df.copy()
    deg["omega"] = np.degrees(deg["omega"])
    q = check_log(deg)
    assert any("units disagree" in w for w in q.unit_warnings)
    big = df.copy()
    big["u"] = big["u"] * 10
    assert any("PWM range" in w for w in check_log(big).unit_warnings)
    # Round trip of the report.
    back = LogQuality.from_dict(json.loads(json.dumps(q.to_dict())))
    assert json.dumps(back.to_dict()) == json.dumps(q.to_dict())


def test_fall_flag_column_and_words(tmp_path):
    path = _write(tmp_path / "f.csv", "angle,gyro,pwm,state\n" + "".join(
        f"{0.5 * math.sin(i / 10):.2f},{5 * math.cos(i / 10):.2f},{i % 50 - 25},"
        f"{'Done' if 100 <= i < 120 else 'Not Done'}\n" for i in range(400)))
    df = load_log(path, rate=100, units={"theta": "deg", "omega": "deg/s"})
    assert df["fall"].sum() == 20
    q = df.attrs["quality"]
    assert len(q["falls"]) == 1 and q["falls"][0] == pytest.approx([1.0, 1.19])


def test_unknown_formats(tmp_path):
    with pytest.raises(LogFormatError, match="no such file"):
        load_log(tmp_path / "missing.csv")
    p = tmp_path / "x.bin"
    p.write_bytes(b"\x01\x02garbage")
    with pytest.raises(LogFormatError, match="unknown log format"):
        load_log(p)
    p = tmp_path / "x.mcap"
    p.write_bytes(b"not mcap at all")
    with pytest.raises(LogFormatError, match="not an MCAP"):
        load_log(p)
    p = tmp_path / "x.parquet"
    p.write_bytes(b"PAR1 broken")
    with pytest.raises(LogFormatError):
        load_log(p)
    with pytest.raises(LogFormatError, match="no known column"):
        load_log(_write(tmp_path / "y.csv", "a,b\n1,2\n3,4\n"), rate=10)


def test_convert_and_parquet_roundtrip(tmp_path, capsys):
    from twsbr.cli import convert
    from twsbr.datasets.bundled import data_file

    p = argparse.ArgumentParser()
    convert.add_arguments(p)
    src = data_file("validation")
    for ext in ("csv", "parquet"):
        out = tmp_path / f"v.{ext}"
        assert convert.run(p.parse_args([str(src), "-o", str(out), "--json"])) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["rows"] == 6000 and doc["format"] == ext
        a = load_log(src)
        b = load_log(out)
        for c in CANONICAL:
            assert np.allclose(a[c], b[c], rtol=1e-8, atol=1e-12, equal_nan=True), c
        assert b.attrs["quality"]["ok"], b.attrs["quality"]["problems"]
    with pytest.raises(LogFormatError, match="unknown output format"):
        convert.run(p.parse_args([str(src), "-o", str(tmp_path / "v.xlsx")]))
    with pytest.raises(LogFormatError, match="unknown output format"):
        save_log(load_log(src), tmp_path / "v.json")


# ---------------------------------------------------------------------------
# Real logs from other robots (../shared/real-logs)
# ---------------------------------------------------------------------------


@needs_real
def test_real_hanging_robot_20hz_with_dropped_samples():
    path = REAL / "k0nradg-hanging" / "data_pack_1" / "ident_20250910_060300.csv"
    df = load_log(path, units={"u": "percent"})
    raw = pd.read_csv(path)
    assert len(df) == len(raw)
    # Columns recognised without a mapping: timestamp, angle, angle_dt, pwm, pos, pos_dt.
    assert np.allclose(df["t"], raw["timestamp"] - raw["timestamp"][0])
    assert np.allclose(df["theta"], raw["angle"]) and np.allclose(df["u"], raw["pwm"] * 2.55)
    assert np.allclose(df["x"], raw["pos"]) and np.allclose(df["v"], raw["pos_dt"])
    q = df.attrs["quality"]
    assert q["posture"] == "hanging"           # theta near pi: a pendulum, not 1000 rows of "fallen"
    assert not q["falls"]
    assert 18 < q["rate"] < 22                # ~20 Hz
    assert q["gaps"] and q["missing_samples"] > 10  # dropped samples, reported
    assert max(g[1] for g in q["gaps"]) == pytest.approx(np.diff(raw["timestamp"]).max())
    assert q["irregular"]
    assert not q["unit_warnings"]
    assert "r" in q["missing_columns"]
    # Every file of both packs loads.
    for f in sorted((REAL / "k0nradg-hanging").glob("data_pack_*/ident_*.csv")):
        d = load_log(f, units={"u": "percent"})
        assert d.attrs["quality"]["posture"] == "hanging" and np.abs(d["u"]).max() <= 255


@needs_real
def test_real_hanging_merged_without_timestamps():
    path = REAL / "k0nradg-hanging" / "data_pack_2" / "merged.csv"
    df = load_log(path, units={"u": "percent"})
    raw = pd.read_csv(path)
    assert len(df) == len(raw) and raw["source_file"].nunique() == 4
    assert np.allclose(np.diff(df["t"]), raw["dt"][:-1])   # time from the dt column
    q = df.attrs["quality"]
    assert len(q["segments"]) == 4                         # four runs joined end to end
    assert any("concatenated" in p for p in q["problems"])
    assert any("dt" in n for n in q["notes"])
    # --rate overrides dt.
    df = load_log(path, units={"u": "percent"}, rate=19.6)
    assert df["t"].iloc[-1] == pytest.approx((len(raw) - 1) / 19.6)


@needs_real
def test_real_tumbller_quoted_one_field_lines():
    path = REAL / "elegoo-tumbller" / "log.csv"
    opts = dict(columns={"theta": "0", "omega": "1", "u": "2", "fall": "3"}, units={"theta": "deg", "omega": "deg/s"},
                rate=200)
    df = load_log(path, **opts)
    assert len(df) == 53704  # the one-field header "Data" is not a data row
    first = path.read_text().splitlines()[1].strip('"').split(",")
    assert df["theta"][0] == pytest.approx(math.radians(float(first[0])))
    assert df["omega"][0] == pytest.approx(math.radians(float(first[1])))
    assert df["u"][0] == float(first[2])
    notes = " ".join(df.attrs["notes"])
    assert "quoted" in notes and "header" in notes
    q = df.attrs["quality"]
    assert q["falls"] and 0 < q["fallen_fraction"] < 0.1   # "Done" rows and |theta| > 45 deg
    assert q["saturation"] == pytest.approx(0.036, abs=0.005)  # README: 3.6 % saturated
    assert q["rate"] == pytest.approx(200) and not q["unit_warnings"]
    assert set(q["missing_columns"]) == {"r", "x", "v"}
    # Same numbers as the unquoted copy, which is recognised with no options but the rate.
    un = load_log(REAL / "elegoo-tumbller" / "log_unquoted_first16000.csv", rate=200)
    assert np.allclose(un["theta"], df["theta"][:16000]) and np.allclose(un["omega"], df["omega"][:16000])
    assert np.array_equal(un["fall"], df["fall"][:16000])
    assert any("degrees" in n for n in un.attrs["notes"])   # auto-detected, and said so
    # A file with no header line at all.
    t = load_log(REAL / "elegoo-tumbller" / "test_log.csv", **opts)
    assert len(t) == 5333 and t["theta"][0] == pytest.approx(math.radians(20.8))


@needs_real
def test_real_tumbller_without_options_is_a_clear_error():
    with pytest.raises(LogFormatError, match="--columns"):
        load_log(REAL / "elegoo-tumbller" / "test_log.csv", rate=200)
