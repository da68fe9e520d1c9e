"""The identified model as the tuner needs it: nominal robot, uncertainty, linear model.

``twsbr tune`` takes the model file written by ``twsbr identify``
(kind ``"twsbr.model"``). This module reads it into a
:class:`TuningModel` and is the only place in :mod:`twsbr.tuning` that knows
the file's layout. A :class:`TuningModel` can also be built directly from a
known :class:`~twsbr.plant.RobotParams` (a simulated robot, or a robot file)
with an assumed relative uncertainty.

The payload keys read (those of :mod:`twsbr.sysid.model_file`, which carries
the identification's ``--json`` document): ``robot`` or ``params``+``known``
for the parameter values, ``params[name].std`` for standard errors, the
optional ``covariance = {"names": [...], "matrix": [[...]]}``, optional
``sensors`` (a :class:`~twsbr.plant.sensors.SensorConfig` dict, with the
estimated IMU height and filter weight). The linear model is rebuilt from
the parameters (the grey-box linearization the file also carries).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twsbr.errors import FileFormatError, ParameterError
from twsbr.files import read_json, write_json
from twsbr.plant.linear import LinearModel, linearize
from twsbr.plant.params import RobotParams
from twsbr.plant.sensors import SensorConfig

__all__ = ["TuningModel", "load_model", "save_model", "UNCERTAIN_PARAMS"]

#: Parameters the identification estimates (and the ensemble may perturb).
UNCERTAIN_PARAMS = ("l", "Jc", "Ku", "mu0", "mu1", "dead", "coulomb")


@dataclass(frozen=True)
class TuningModel:
    """Nominal robot, parameter uncertainty and sensors of the robot to tune for.

    Attributes
    ----------
    params : RobotParams
        Nominal (identified) parameters.
    names : tuple of str
        Parameters with an uncertainty, in the order of ``cov``.
    cov : ndarray, shape (k, k)
        Covariance of those parameters (SI units squared).
    sensors : SensorConfig
        Sensor and filter settings of the robot.
    source : str
        Where it came from (file name or ``"params"``).
    """

    params: RobotParams
    names: tuple = ()
    cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    sensors: SensorConfig = field(default_factory=SensorConfig)
    source: str = "params"

    def __post_init__(self):
        cov = np.asarray(self.cov, dtype=float).reshape(len(self.names), len(self.names))
        if not np.all(np.isfinite(cov)):
            raise ParameterError("parameter covariance must be finite")
        if cov.size and np.min(np.linalg.eigvalsh(0.5 * (cov + cov.T))) < -1e-12 * max(1.0, np.max(np.abs(cov))):
            raise ParameterError("parameter covariance is not positive semidefinite")
        object.__setattr__(self, "cov", 0.5 * (cov + cov.T))
        object.__setattr__(self, "names", tuple(self.names))

    @property
    def std(self) -> dict:
        """Standard error of each uncertain parameter."""
        return {n: float(np.sqrt(max(self.cov[i, i], 0.0))) for i, n in enumerate(self.names)}

    def linear(self, rate: float = 200.0) -> LinearModel:
        """Linearization of the nominal robot."""
        return linearize(self.params, rate=rate)

    @classmethod
    def from_params(cls, params: RobotParams, *, rel_std: float = 0.03, sensors: SensorConfig | None = None,
                    names=UNCERTAIN_PARAMS) -> "TuningModel":
        """A model from known parameters with an independent relative uncertainty.

        Parameters
        ----------
        params : RobotParams
        rel_std : float
            Relative standard deviation of every parameter in ``names``.
        sensors : SensorConfig, optional
        names : sequence of str
        """
        if rel_std < 0:
            raise ParameterError("rel_std must be >= 0")
        values = np.array([getattr(params, n) for n in names])
        cov = np.diag((rel_std * np.abs(values)) ** 2)
        return cls(params=params, names=tuple(names), cov=cov, sensors=sensors or SensorConfig())

    @classmethod
    def from_identification(cls, result, *, source: str = "identify") -> "TuningModel":
        """From a :class:`twsbr.sysid.pipeline.IdentificationResult` (its params, estimates and sensors).

        Parameters not estimated (fixed or known) get no uncertainty.
        """
        names, var = [], []
        for name in UNCERTAIN_PARAMS:
            est = result.estimates.get(name)
            if est is not None and est.std is not None and np.isfinite(est.std):
                names.append(name)
                var.append(float(est.std) ** 2)
        return cls(params=result.params, names=tuple(names), cov=np.diag(var), sensors=result.sensors,
                   source=source)

    def to_dict(self) -> dict:
        """The model-file payload (the subset of the identification file the tuner reads)."""
        std = self.std
        params = {}
        for name, value in self.params.to_dict().items():
            entry = {"value": value}
            if name in std:
                s = std[name]
                entry.update(std=s, ci95=[value - 1.96 * s, value + 1.96 * s], identifiable=True)
            params[name] = entry
        return {
            "robot": self.params.to_dict(),
            "params": params,
            "covariance": {"names": list(self.names), "matrix": self.cov.tolist()},
            "sensors": self.sensors.to_dict(),
            "linear": self.linear().to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "dict") -> "TuningModel":
        """Read a model-file payload (see the module docstring for the keys)."""
        if not isinstance(data, dict):
            raise FileFormatError(f"{source}: model payload must be an object")
        orientation = data.get("orientation", "upright")
        if orientation != "upright":
            raise ParameterError(
                f"{source}: this model was identified from a robot {orientation} (not balancing upright); "
                "the upright balancing model needed for tuning could not be identified from it")
        values: dict = {}
        raw = data.get("params", {}) or {}
        if not isinstance(raw, dict):
            raise FileFormatError(f"{source}: 'params' must be an object")
        for key in ("known",):
            if isinstance(data.get(key), dict):
                values.update({k: float(v) for k, v in data[key].items() if not isinstance(v, dict)})
        stds: dict = {}
        for name, entry in raw.items():
            if isinstance(entry, dict):
                if "value" in entry:
                    values[name] = float(entry["value"])
                if entry.get("std") is not None:
                    stds[name] = float(entry["std"])
            else:
                values[name] = float(entry)
        robot = data.get("robot")
        if isinstance(robot, dict):
            # An explicit full parameter set wins over the per-parameter entries.
            values.update({k: float(v) for k, v in robot.items()})
        known = set(RobotParams.names())
        values = {k: v for k, v in values.items() if k in known}
        try:
            params = RobotParams.from_dict(values)
        except ParameterError as exc:
            raise FileFormatError(f"{source}: {exc}") from None
        cov_doc = data.get("covariance")
        if isinstance(cov_doc, dict) and cov_doc.get("names"):
            names = tuple(str(n) for n in cov_doc["names"])
            try:
                cov = np.array([[np.nan if v is None else float(v) for v in row] for row in cov_doc["matrix"]])
            except (TypeError, ValueError):
                raise FileFormatError(f"{source}: covariance matrix is not numeric") from None
            if cov.shape != (len(names), len(names)):
                raise FileFormatError(f"{source}: covariance matrix does not match its {len(names)} names")
            if not np.all(np.isfinite(cov)):
                # Unknown correlations are taken as 0; a parameter without a variance is treated as known.
                diag = np.diag(cov).copy()
                cov = np.where(np.isfinite(cov), cov, 0.0)
                keep = [i for i in range(len(names)) if np.isfinite(diag[i])]
                names = tuple(names[i] for i in keep)
                cov = cov[np.ix_(keep, keep)]
        else:
            names = tuple(n for n in UNCERTAIN_PARAMS if n in stds)
            cov = np.diag([stds[n] ** 2 for n in names])
        bad = [n for n in names if n not in known]
        if bad:
            raise FileFormatError(f"{source}: covariance names unknown parameter(s) {', '.join(bad)}")
        sensors = data.get("sensors")
        try:
            sensors = SensorConfig.from_dict(sensors) if isinstance(sensors, dict) else SensorConfig()
            return cls(params=params, names=names, cov=cov, sensors=sensors, source=source)
        except (ParameterError, ValueError) as exc:
            raise FileFormatError(f"{source}: {exc}") from None


def load_model(path: str | Path) -> TuningModel:
    """Read a ``twsbr.model`` file (from ``twsbr identify``) for tuning."""
    payload = read_json(path, "twsbr.model")
    return TuningModel.from_dict(payload, source=str(path))


def save_model(path: str | Path, model: TuningModel) -> None:
    """Write a ``twsbr.model`` file with the payload of :meth:`TuningModel.to_dict` (test fixtures)."""
    write_json(path, "twsbr.model", model.to_dict())
