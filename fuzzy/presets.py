"""Standard partitions, rule tables and the controller presets.

- :func:`symmetric_partition` -- a Ruspini partition of 3/5/7/9 triangular
  sets with shoulders at the ends, symmetric about 0;
- :func:`diagonal_table` -- the classic PD-like rule table
  ``out = clip(i + j)`` in centred indices;
- :func:`pd7x7_fis` / :func:`sugeno7x7_fis` -- the default 7x7 Mamdani
  (min, min, max, centroid) and zero-order Sugeno (product AND, weighted
  average) systems on normalized universes [-1, 1];
- :func:`preset` -- the controller descriptions ``paper``, ``pd7x7`` and
  ``sugeno7x7``.

Unit interpretation of the paper preset (the paper does not state units):
the paper's gains act on the tilt in **degrees** and the gyro rate in
**deg/s** (the reading the plant's paper-PID baseline uses too), and the
FLC's universes are [-1, 1] in units of the full scale ``S = 255`` PWM
counts, with ``Ku`` dimensionless. Descriptions store SI gains, so the
preset holds Kp = 150 counts/deg = 8594 counts/rad, Kd = 1 count/(deg/s) =
57.3 counts/(rad/s), Ki = 1.5 counts/(deg s) = 85.9 counts/(rad s), Ku = 1.
The tilt input saturates at 255/150 = 1.7 deg, so the paper's FLC is a
smooth, damped relay of about +-226 counts (the centroid of the outer set):
on the default robot it holds the tilt (0.6-0.8 deg rms) but, like every
tilt-only controller, drives off (metres in 30 s). Reading the gains per
radian instead (150 counts/rad, 1 count/(rad/s)) leaves almost no damping
and falls within 1 s. See docs/fuzzy.md.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from twsbr.errors import ParameterError
from twsbr.fuzzy.fis import FIS, SugenoOutput
from twsbr.fuzzy.sets import MembershipFunction, Variable

__all__ = [
    "SET_NAMES",
    "PRESETS",
    "symmetric_partition",
    "partition_from_peaks",
    "diagonal_table",
    "pd7x7_fis",
    "sugeno7x7_fis",
    "preset",
]

#: Linguistic labels for 3, 5, 7 and 9 sets.
SET_NAMES = {
    3: ("N", "ZE", "P"),
    5: ("NB", "NS", "ZE", "PS", "PB"),
    7: ("NB", "NM", "NS", "ZE", "PS", "PM", "PB"),
    9: ("NVB", "NB", "NM", "NS", "ZE", "PS", "PM", "PB", "PVB"),
}

#: Preset names accepted by :func:`preset` (and ``twsbr fuzzy new --preset``).
PRESETS = ("paper", "pd7x7", "sugeno7x7")


def partition_from_peaks(name: str, peaks: Sequence[float], universe: tuple[float, float],
                         names: Sequence[str] | None = None) -> Variable:
    """A Ruspini partition with the given increasing peaks.

    Inner sets are triangles between neighbouring peaks; the first and the
    last set are shoulders (1 beyond their peak), so the memberships sum to
    1 everywhere.

    Parameters
    ----------
    name : str
        Variable name.
    peaks : sequence of float
        Strictly increasing peak positions (at least 2).
    universe : (lo, hi)
    names : sequence of str, optional
        Set labels (default :data:`SET_NAMES` for the size).
    """
    p = np.asarray(peaks, dtype=float)
    n = p.size
    if n < 2 or not np.all(np.isfinite(p)) or np.any(np.diff(p) <= 0):
        raise ParameterError(f"partition {name!r}: peaks must be at least 2 strictly increasing numbers, got {p}")
    if names is None:
        names = SET_NAMES.get(n) or tuple(f"S{i}" for i in range(n))
    if len(names) != n:
        raise ParameterError(f"partition {name!r}: {len(names)} names for {n} sets")
    sets = [MembershipFunction(names[0], "lshoulder", (p[0], p[1]))]
    for i in range(1, n - 1):
        sets.append(MembershipFunction(names[i], "tri", (p[i - 1], p[i], p[i + 1])))
    sets.append(MembershipFunction(names[-1], "rshoulder", (p[-2], p[-1])))
    return Variable(name, tuple(universe), tuple(sets))


def symmetric_partition(name: str, n: int = 7, *, half_width: float = 1.0,
                        peaks: Sequence[float] | None = None) -> Variable:
    """Symmetric Ruspini partition of ``n`` (odd) sets on ``[-half_width, half_width]``.

    Parameters
    ----------
    name : str
    n : {3, 5, 7, 9}
        Number of sets.
    half_width : float
        Universe is ``[-half_width, half_width]``.
    peaks : sequence of float, optional
        The ``(n - 1) / 2`` positive peaks, increasing, the last one at
        most ``half_width`` (default: uniform, the last at the edge).
    """
    if n not in SET_NAMES:
        raise ParameterError(f"number of sets must be 3, 5, 7 or 9, got {n}")
    m = (n - 1) // 2
    if peaks is None:
        pos = half_width * np.arange(1, m + 1) / m
    else:
        pos = np.asarray(peaks, dtype=float)
        if pos.shape != (m,) or np.any(np.diff(np.concatenate([[0.0], pos])) <= 0) or pos[-1] > half_width:
            raise ParameterError(f"partition {name!r}: need {m} increasing positive peaks within the universe")
    full = np.concatenate([-pos[::-1], [0.0], pos])
    return partition_from_peaks(name, full, (-half_width, half_width))


def diagonal_table(n_e: int = 7, n_de: int = 7, n_out: int = 7) -> np.ndarray:
    """The classic PD-like rule table: consequent = clip(i + j) in centred indices.

    For unequal sizes each centred index is scaled to [-1, 1] first:
    ``k = round((i' / m_e + j' / m_de) * m_out)`` clipped to ``[-m_out, m_out]``.

    Returns
    -------
    ndarray of int, shape (n_e, n_de)
        0-based output set indices.
    """
    me, md, mo = (n_e - 1) / 2, (n_de - 1) / 2, (n_out - 1) / 2
    i = np.arange(n_e)[:, None] - me
    j = np.arange(n_de)[None, :] - md
    if n_e == n_de == n_out:
        k = i + j
    else:
        k = np.sign(i / me + j / md) * np.floor(np.abs(i / me + j / md) * mo + 0.5)
    return (np.clip(k, -mo, mo) + mo).astype(int)


def pd7x7_fis(n: int = 7, *, and_method: str = "min", implication: str = "min",
              defuzz: str = "centroid") -> FIS:
    """The default Mamdani FLC: ``n`` x ``n`` diagonal table, partitions on [-1, 1]."""
    e = symmetric_partition("e", n)
    de = symmetric_partition("de", n)
    u = symmetric_partition("u", n)
    return FIS.from_table(f"pd{n}x{n}", "mamdani", (e, de), u, diagonal_table(n, n, n),
                          and_method=and_method, implication=implication, defuzz=defuzz)


def sugeno7x7_fis(n: int = 7, *, and_method: str = "prod") -> FIS:
    """Zero-order Sugeno FLC: product AND, output constants at the Mamdani peaks."""
    e = symmetric_partition("e", n)
    de = symmetric_partition("de", n)
    m = (n - 1) // 2
    out = SugenoOutput("u", (-1.0, 1.0), SET_NAMES[n], tuple(np.arange(-m, m + 1) / m))
    return FIS.from_table(f"sugeno{n}x{n}", "sugeno", (e, de), out, diagonal_table(n, n, n),
                          and_method=and_method, defuzz="wtaver")


def preset(name: str):
    """A controller description by preset name.

    ``paper``
        The paper's hand-tuned PID-like FLC: 7x7 Mamdani, Kp = 150,
        Ki = 1.5, Kd = 1 (per degree, stored per radian), Ku = 1,
        wheel-speed path off (the paper's structure exactly).
    ``pd7x7``
        PD-FLC (Ki = 0) on the same FIS with the wheel-speed path on; the
        gains make it act near the origin like the plant's stabilising
        ``PDWheel`` baseline (Kp = 900, Kd = 45, Kv = 400, Kx = 60).
    ``sugeno7x7``
        The same gains on the zero-order Sugeno FIS (exactly bilinear between
        the set peaks, so it compiles into an exact 7x7 lookup table).
    """
    from twsbr.fuzzy.description import ControllerDescription, SpeedPath

    if name == "paper":
        deg = 180.0 / math.pi
        return ControllerDescription(fis=pd7x7_fis(), Kp=150.0 * deg, Kd=1.0 * deg, Ki=1.5 * deg, Ku=1.0,
                                     name="paper",
                                     notes="seed paper, hand-tuned: Kp=150 counts/deg, Ki=1.5 counts/(deg s), "
                                           "Kd=1 count/(deg/s), Ku=1; de = gyro; universes in units of 255 counts")
    if name == "pd7x7":
        return ControllerDescription(fis=pd7x7_fis(), Kp=900.0, Kd=45.0, Ki=0.0, Ku=1.0, name="pd7x7",
                                     speed=SpeedPath(Kv=400.0, Kx=60.0, tau=0.02),
                                     notes="PD-FLC with wheel-speed path")
    if name == "sugeno7x7":
        return ControllerDescription(fis=sugeno7x7_fis(), Kp=900.0, Kd=45.0, Ki=0.0, Ku=1.0, name="sugeno7x7",
                                     speed=SpeedPath(Kv=400.0, Kx=60.0, tau=0.02),
                                     notes="Sugeno PD-FLC with wheel-speed path")
    raise ParameterError(f"unknown preset {name!r} (choose from {', '.join(PRESETS)})")
