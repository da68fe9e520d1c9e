"""Per-batch-element robot parameters as arrays, for the vectorized plant.

:func:`param_arrays` turns one :class:`~twsbr.plant.params.RobotParams` (or a
list of them, one per batch element) into a dict of ``(B,)`` arrays that
:func:`twsbr.plant.dynamics.accelerations` and the simulator accept in place
of a single parameter set.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from twsbr.errors import ParameterError
from twsbr.plant.params import RobotParams

__all__ = ["broadcast_params", "param_arrays"]


def broadcast_params(params: RobotParams | Sequence[RobotParams], batch: int | None = None) -> list[RobotParams]:
    """One :class:`RobotParams` per batch element.

    Parameters
    ----------
    params : RobotParams or sequence of RobotParams
        One parameter set (broadcast) or one per element.
    batch : int, optional
        Batch size; required to broadcast a single set, checked against a list.

    Returns
    -------
    list of RobotParams, length ``batch``
    """
    if isinstance(params, RobotParams):
        return [params] * (1 if batch is None else int(batch))
    items = list(params)
    if not items:
        raise ParameterError("need at least one robot parameter set")
    for p in items:
        if not isinstance(p, RobotParams):
            raise ParameterError(f"expected RobotParams, got {type(p).__name__}")
    if batch is not None and len(items) != batch:
        if len(items) == 1:
            return items * int(batch)
        raise ParameterError(f"{len(items)} robot parameter sets for a batch of {batch}")
    return items


def param_arrays(params: RobotParams | Sequence[RobotParams], batch: int | None = None) -> dict[str, np.ndarray]:
    """Parameters as a dict of ``(B,)`` float arrays, keyed by parameter name.

    Parameters
    ----------
    params : RobotParams or sequence of RobotParams
    batch : int, optional
        See :func:`broadcast_params`.

    Returns
    -------
    dict of str -> ndarray, shape (B,)
    """
    items = broadcast_params(params, batch)
    return {name: np.array([getattr(p, name) for p in items], dtype=float) for name in RobotParams.names()}
