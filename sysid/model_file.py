"""The model file ``model.json`` (kind ``"twsbr.model"``) that ``twsbr identify`` writes.

The payload is the ``--json`` summary plus what the tuner needs to rebuild
the robot and its uncertainty::

    {"format": "twsbr.model", "version": 1,
     "robot":      {m, M, R, Jw, l, Jc, Ku, mu0, mu1, dead, coulomb, g},   # full RobotParams (SI)
     "params":     {"l": {"value", "std", "ci95", "identifiable", "unit"}, ...},
     "known":      {"m", "M", "R", "Jw", "g"},
     "covariance": {"names": [...], "matrix": [[...]]},   # estimated physical parameters only
     "nuisance":   {"gyro_bias": rad/s, "accel_offset": g, "imu_height": m, ...},
     "nuisance_std": {...},
     "sensors":    SensorConfig dict (imu_height, filter_weight as estimated),
     "linear":     LinearModel dict (dt, state, A, B, Ac, Bc, poles),       # grey-box linearization
     "blackbox":   {order, dt, outputs, A, B, C, D, K, u_mean, y_mean, poles, fit, orders} or null,
     "fit": {...}, "blackbox_fit": {...}, "whiteness": {...}, "warnings": [...],
     "orientation": "upright" | "hanging", "validation": str,
     "source": {"logs": [...], "validate": [...], "twsbr": version}}

:func:`load_model` reads it back into an :class:`IdentifiedModel` (the file
round-trips: ``save_model(path, load_model(path))`` writes the same
payload).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twsbr.errors import FileFormatError, ParameterError
from twsbr.files import read_json, write_json
from twsbr.plant.linear import LinearModel
from twsbr.plant.params import RobotParams
from twsbr.plant.sensors import SensorConfig
from twsbr.sysid.blackbox import BlackBoxModel
from twsbr.sysid.uncertainty import ParameterEstimate

__all__ = ["KIND", "IdentifiedModel", "model_payload", "save_model", "load_model"]

KIND = "twsbr.model"


def _clean(obj):
    """JSON-safe: numpy to Python, tuples to lists, non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if np.isfinite(v) else None
    if isinstance(obj, complex):
        return [obj.real, obj.imag]
    return obj


@dataclass(frozen=True)
class IdentifiedModel:
    """What a model file holds.

    Attributes
    ----------
    robot : RobotParams
        Full identified robot (known values plus estimates).
    params : dict of ParameterEstimate
        Estimated physical parameters.
    known : dict
        The known constants.
    names : tuple of str
        Parameters of ``cov``.
    cov : ndarray (k, k)
        Covariance of the estimated physical parameters.
    nuisance : dict
    sensors : SensorConfig
    linear : LinearModel or None
    blackbox : BlackBoxModel or None
    fit, blackbox_fit, whiteness : dict
    warnings : tuple of str
    orientation : str
    extra : dict
        Other payload keys (validation, timing, source, nuisance_std), kept for the round trip.
    """

    robot: RobotParams
    params: dict
    known: dict
    names: tuple = ()
    cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    nuisance: dict = field(default_factory=dict)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    linear: LinearModel | None = None
    blackbox: BlackBoxModel | None = None
    fit: dict = field(default_factory=dict)
    blackbox_fit: dict = field(default_factory=dict)
    whiteness: dict = field(default_factory=dict)
    warnings: tuple = ()
    orientation: str = "upright"
    extra: dict = field(default_factory=dict)

    def std(self) -> dict:
        """Standard error of each estimated parameter."""
        return {n: e.std for n, e in self.params.items()}

    def sample(self, n: int, *, seed: int = 0) -> list:
        """``n`` robots drawn from the estimate's Gaussian uncertainty (clipped to the physical bounds).

        Parameters
        ----------
        n : int
        seed : int

        Returns
        -------
        list of RobotParams
        """
        rng = np.random.default_rng(seed)
        if not self.names:
            return [self.robot] * n
        mean = np.array([getattr(self.robot, k) for k in self.names])
        draws = rng.multivariate_normal(mean, self.cov, size=n, method="eigh")
        out = []
        for d in draws:
            vals = {k: max(float(v), 0.0) for k, v in zip(self.names, d)}
            if "Ku" in vals:
                vals["Ku"] = max(vals["Ku"], 1e-7)
            out.append(self.robot.replace(**vals))
        return out

    def to_dict(self) -> dict:
        doc = dict(self.extra)
        doc.update({
            "robot": self.robot.to_dict(),
            "params": {k: e.to_dict() for k, e in self.params.items()},
            "known": dict(self.known),
            "covariance": {"names": list(self.names), "matrix": np.asarray(self.cov).tolist()},
            "nuisance": dict(self.nuisance),
            "sensors": self.sensors.to_dict(),
            "linear": self.linear.to_dict() if self.linear is not None else None,
            "blackbox": self.blackbox.to_dict() if self.blackbox is not None else None,
            "fit": dict(self.fit),
            "blackbox_fit": dict(self.blackbox_fit),
            "whiteness": self.whiteness,
            "warnings": list(self.warnings),
            "orientation": self.orientation,
        })
        return _clean(doc)

    @classmethod
    def from_dict(cls, d: dict, *, source: str = "model") -> "IdentifiedModel":
        try:
            robot = RobotParams.from_dict(d["robot"])
            params = {k: ParameterEstimate.from_dict(v) for k, v in (d.get("params") or {}).items()}
            cov_doc = d.get("covariance") or {}
            names = tuple(cov_doc.get("names", ()))
            cov = np.asarray(cov_doc.get("matrix", []), dtype=float).reshape(len(names), len(names))
            lin = LinearModel.from_dict(d["linear"]) if d.get("linear") else None
            bb = BlackBoxModel.from_dict(d["blackbox"]) if d.get("blackbox") else None
            sensors = SensorConfig.from_dict(d["sensors"]) if d.get("sensors") else SensorConfig()
        except (KeyError, TypeError, ValueError, ParameterError) as exc:
            raise FileFormatError(f"{source}: not a valid model file ({exc})") from None
        keys = {"robot", "params", "known", "covariance", "nuisance", "sensors", "linear", "blackbox", "fit",
                "blackbox_fit", "whiteness", "warnings", "orientation"}
        return cls(robot=robot, params=params, known=dict(d.get("known") or {}), names=names, cov=cov,
                   nuisance=dict(d.get("nuisance") or {}), sensors=sensors, linear=lin, blackbox=bb,
                   fit=dict(d.get("fit") or {}), blackbox_fit=dict(d.get("blackbox_fit") or {}),
                   whiteness=d.get("whiteness") or {}, warnings=tuple(d.get("warnings") or ()),
                   orientation=str(d.get("orientation", "upright")),
                   extra={k: v for k, v in d.items() if k not in keys})


def model_payload(result, *, logs=(), validate=(), version: str = "") -> dict:
    """The model-file payload of an :class:`~twsbr.sysid.pipeline.IdentificationResult`."""
    doc = result.summary()
    # Wall-clock timings are in the --json summary, not in the model file:
    # the same logs must give the same file.
    doc.pop("timing", None)
    gb = result.greybox
    names, cov = (), np.zeros((0, 0))
    if gb is not None:
        idx = [i for i, n in enumerate(gb.covariance.names) if n in result.estimates]
        names = tuple(gb.covariance.names[i] for i in idx)
        cov = gb.covariance.cov[np.ix_(idx, idx)]
    doc.update({
        "robot": result.params.to_dict(),
        "covariance": {"names": list(names), "matrix": cov.tolist()},
        "sensors": result.sensors.to_dict(),
        "source": {"logs": [str(p) for p in logs], "validate": [str(p) for p in validate], "twsbr": version},
    })
    return _clean(doc)


def save_model(path, model) -> None:
    """Write a model file atomically.

    Parameters
    ----------
    path : path-like
    model : IdentifiedModel, IdentificationResult or dict
        A payload dict is written as is.
    """
    if isinstance(model, IdentifiedModel):
        payload = model.to_dict()
    elif isinstance(model, dict):
        payload = _clean(model)
    else:
        payload = model_payload(model)
    write_json(path, KIND, payload)


def load_model(path) -> IdentifiedModel:
    """Read a model file written by :func:`save_model` (or ``twsbr identify -o``)."""
    payload = read_json(path, KIND)
    return IdentifiedModel.from_dict(payload, source=str(Path(path)))
