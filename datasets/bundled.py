"""The bundled example logs, in the style of scikit-learn's datasets.

>>> from twsbr import datasets
>>> datasets.names()
['prbs', 'multisine', 'added_mass', 'validation']
>>> df, meta = datasets.load("prbs")
>>> meta["robot"]            # the true RobotParams of the simulated robot

Every dataset is a closed-loop run of the simulated robot (see
``datasets/make_datasets.py``, which reproduces the files byte for byte from
their seeds) with its ground truth: the robot's parameters (also as a robot
TOML file, :func:`robot_file`), its sensor model, gyro bias and accelerometer
offset, the controller and the excitation.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import pandas as pd

from twsbr.errors import ParameterError

__all__ = ["DEFAULT_DATASET", "DATA_DIR", "names", "load", "describe", "data_file", "robot_file"]

DATA_DIR = Path(__file__).resolve().parent / "data"
#: The dataset the demo uses.
DEFAULT_DATASET = "prbs"


@lru_cache(maxsize=1)
def _index() -> dict:
    path = DATA_DIR / "index.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ParameterError(f"bundled datasets missing ({path}); run python -m twsbr.datasets.make_datasets") from None


def names() -> list[str]:
    """Names of the bundled datasets, the default first."""
    index = _index()
    return list(index.get("names", index["datasets"]))


def _entry(name: str) -> dict:
    index = _index()["datasets"]
    if name not in index:
        raise ParameterError(f"unknown dataset {name!r}; available: {', '.join(index)}")
    return index[name]


def describe(name: str) -> dict:
    """The index entry of a dataset: description, excitation, duration, rate, seed, file, sha256."""
    return dict(_entry(name))


def data_file(name: str) -> Path:
    """Path of the dataset's log file (a raw telemetry table that :func:`twsbr.datasets.load_log` reads)."""
    return DATA_DIR / _entry(name)["file"]


def robot_file(name: str) -> Path:
    """Path of the robot TOML file with the dataset's true parameters."""
    return DATA_DIR / _entry(name)["robot_file"]


def load(name: str = DEFAULT_DATASET) -> tuple[pd.DataFrame, dict]:
    """Load a bundled dataset.

    Parameters
    ----------
    name : str
        One of :func:`names`.

    Returns
    -------
    table : pandas.DataFrame
        The canonical log table (as :func:`twsbr.datasets.load_log` returns it).
    metadata : dict
        ``name``, ``description``, ``robot`` (the true :class:`~twsbr.plant.params.RobotParams`),
        ``sensors`` (:class:`~twsbr.plant.sensors.SensorConfig`), ``truth`` (everything as plain
        data: robot, base robot, gyro bias [deg/s], accelerometer offset [g], controller,
        scenario), ``excitation``, ``calibration``, ``rate``, ``robot_file``, ``file``.
    """
    from twsbr.datasets.logs import load_log
    from twsbr.plant.params import RobotParams
    from twsbr.plant.sensors import SensorConfig

    entry = _entry(name)
    df = load_log(DATA_DIR / entry["file"])
    truth = df.attrs.get("truth", {})
    meta = {
        "name": name,
        "description": entry["description"],
        "robot": RobotParams.from_dict(truth["robot"]),
        "sensors": SensorConfig.from_dict(truth["sensors"]),
        "truth": truth,
        "excitation": df.attrs.get("excitation", {}),
        "calibration": df.attrs.get("calibration", {}),
        "rate": float(entry["rate"]),
        "duration": float(entry["duration"]),
        "seed": int(entry["seed"]),
        "file": str(DATA_DIR / entry["file"]),
        "robot_file": str(DATA_DIR / entry["robot_file"]),
    }
    return df, meta
