"""System identification of the robot from closed-loop logs (``twsbr identify``).

Public API::

    from twsbr.sysid import identify, IdentifyConfig, IdentificationResult
    from twsbr.sysid import load_model, save_model, model_payload, IdentifiedModel

One module per algorithm: :mod:`~twsbr.sysid.segments` (splitting, sampling),
:mod:`~twsbr.sysid.diagnostics`, :mod:`~twsbr.sysid.measurements` (sensor
channels), :mod:`~twsbr.sysid.initial` (constrained least squares),
:mod:`~twsbr.sysid.greybox` (windowed prediction error),
:mod:`~twsbr.sysid.uncertainty`, :mod:`~twsbr.sysid.blackbox` (PBSID),
:mod:`~twsbr.sysid.validation`, :mod:`~twsbr.sysid.model_file`,
:mod:`~twsbr.sysid.report`, and :mod:`~twsbr.sysid.pipeline` tying them together.
See ``docs/identification.md``.
"""

from twsbr.sysid.model_file import IdentifiedModel, load_model, model_payload, save_model
from twsbr.sysid.pipeline import KNOWN, IdentificationResult, IdentifyConfig, identify

__all__ = [
    "KNOWN",
    "IdentifiedModel",
    "IdentificationResult",
    "IdentifyConfig",
    "identify",
    "load_model",
    "model_payload",
    "save_model",
]
