"""The fuzzy controller that *is* a PD: the best PD written as an exact Sugeno FLC.

A zero-order Sugeno FIS with product AND, a full rule grid and Ruspini
triangular partitions is exactly bilinear between the set peaks; with the
consequent of cell ``(i, j)`` equal to ``(p_i + q_j) / 2`` (``p``, ``q`` the
peaks) the bilinear interpolant of the linear function ``(x_e + x_d) / 2`` is
that function, so on the whole universe ``FIS(x_e, x_d) = (x_e + x_d) / 2``.
With the input gains divided by a width ``w`` and ``Ku = 2 w``::

    u_F = Ku S FIS(Kp e / (w S), Kd de / (w S)) = Kp e + Kd de

as long as ``|Kp e| <= w S`` and ``|Kd de| <= w S``: the inputs saturate only
where each PD term alone exceeds ``w`` times the PWM limit (the PD's own
output saturates at 1 x). The speed path is the PD's (the same structure,
:class:`twsbr.tuning.population.PDBank`), ``Ki = 0``. The table compiler
recognises the FIS as exactly bilinear and builds an exact table, so this is
the best PD run in the firmware's fixed-point table arithmetic: the FLC's
space contains it, and the tuner scores it like every other FLC finalist.
"""

from __future__ import annotations

import numpy as np

from twsbr.errors import ParameterError
from twsbr.fuzzy.description import ControllerDescription, SpeedPath
from twsbr.fuzzy.fis import FIS, SugenoOutput
from twsbr.fuzzy.presets import SET_NAMES, partition_from_peaks

__all__ = ["PD_WIDTH", "PD_PEAKS", "pd_equivalent"]

#: Input saturation of the equivalent, in units of the PWM full scale per PD term.
PD_WIDTH = 2.0

#: Set peaks of both inputs [universe units] (multiples of 1/4: integer axis LSBs).
PD_PEAKS = (-1.0, -0.5, 0.0, 0.5, 1.0)


def pd_equivalent(pd: dict, like: ControllerDescription, *, width: float = PD_WIDTH,
                  name: str = "pd-equivalent") -> ControllerDescription:
    """The exact Sugeno FLC equivalent of the PD ``pd``.

    Parameters
    ----------
    pd : dict
        ``Kp`` [counts/rad], ``Kd`` [counts/(rad/s)], ``Kv`` [counts/(m/s)],
        ``Kx`` [counts/m], ``tau`` [s] (as :meth:`twsbr.tuning.space.PdSpace.parameters`).
    like : ControllerDescription
        Supplies the rate, full scale, de source, anti-windup and speed limit.
    width : float
        Each PD term is reproduced up to ``width * full_scale`` counts.

    Returns
    -------
    ControllerDescription
        ``u = clip(Kp theta + Kd omega + u_V, +-255)`` within the universes.
    """
    if not (np.isfinite(width) and width >= 1.0):
        raise ParameterError(f"PD-equivalent width must be >= 1, got {width}")
    p = np.asarray(PD_PEAKS, dtype=float)
    n = p.size
    e = partition_from_peaks("e", p, (-1.0, 1.0), SET_NAMES[n])
    de = partition_from_peaks("de", p, (-1.0, 1.0), SET_NAMES[n])
    # Distinct consequents (p_i + p_j) / 2 on the quarter grid: k / 4, k = -4..4 (index k + 4).
    q = np.rint(p * 2).astype(int)                      # peaks in units of 1/2
    ks = np.arange(q.min() * 2, q.max() * 2 + 1)
    values = tuple(float(k) / 4.0 for k in ks)
    names = tuple(f"C{k:+d}" for k in ks)
    table = (q[:, None] + q[None, :]) - ks[0]
    out = SugenoOutput("u", (-1.0, 1.0), names, values)
    fis = FIS.from_table(name, "sugeno", (e, de), out, table, and_method="prod", defuzz="wtaver")
    w = float(width)
    return like.replace(fis=fis, Kp=float(pd["Kp"]) / w, Kd=float(pd["Kd"]) / w, Ki=0.0, Ku=2.0 * w,
                        speed=SpeedPath(Kv=float(pd["Kv"]), Kx=float(pd["Kx"]), tau=float(pd["tau"]),
                                        limit=like.speed.limit),
                        name=name, notes="the best PD as an exact Sugeno FLC (twsbr.tuning.pdequiv)")

