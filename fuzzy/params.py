"""A flat parameter vector for tuning a controller description.

:class:`ParameterSpace` maps a :class:`ControllerDescription` to a real
vector and back; every vector within :meth:`ParameterSpace.bounds` maps to a
*valid* description:

- **gains** (``Kp``, ``Kd``, ``Ki``, ``Ku``, ``Kv``, ``Kx``, ``tau``) in
  their natural units (bounds keep them non-negative);
- **membership functions** of a symmetric partition (3/5/7/9 sets on
  ``[-L, L]``, outer peaks at the edges): the ``m = (n - 1) / 2`` positive
  peaks are ``p_k = L * cumsum(w)_k / sum(w)`` with positive increments
  ``w = exp([z_1 .. z_(m-1), 0])``, so any real ``z`` gives strictly
  increasing peaks, i.e. a valid ordered Ruspini partition (``m - 1``
  parameters per variable);
- **rule consequents** (optional): the cells after the centre of the
  ``n_e x n_d`` table (row-major), in centred output-index units (Mamdani)
  or output units (Sugeno). Decoding mirrors them (odd symmetry,
  ``T[-i, -j] = -T[i, j]``, centre 0), makes the table non-decreasing along
  both axes (running maximum along de, then along e), re-symmetrizes, and
  for Mamdani rounds half away from zero to set indices. A table that is
  already monotone and odd is its own image, so ``from_vector(to_vector(d))
  == d`` for such descriptions.

>>> space = ParameterSpace(preset("pd7x7"), mfs=("e", "de", "u"))   # doctest: +SKIP
>>> x = space.to_vector(space.base); desc = space.from_vector(x)      # doctest: +SKIP
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from twsbr.errors import ParameterError
from twsbr.fuzzy.description import ControllerDescription
from twsbr.fuzzy.fis import FIS, SugenoOutput
from twsbr.fuzzy.presets import partition_from_peaks
from twsbr.fuzzy.sets import Variable

__all__ = ["GAIN_NAMES", "ParameterSpace", "partition_peaks", "peaks_to_z", "z_to_peaks",
           "monotone_odd_table"]

#: Tunable scalar fields and their default bounds.
GAIN_NAMES = {"Kp": (0.0, 20000.0), "Kd": (0.0, 500.0), "Ki": (0.0, 2000.0), "Ku": (0.05, 4.0),
              "Kv": (0.0, 2000.0), "Kx": (0.0, 1000.0), "tau": (0.0, 0.5)}
_Z_BOUND = 3.0


def partition_peaks(var: Variable) -> np.ndarray:
    """The positive peaks of a symmetric shoulder/triangle Ruspini partition, or raise."""
    sets = var.sets
    n = len(sets)
    L = var.hi
    if n < 3 or n % 2 == 0 or abs(var.lo + L) > 1e-12 * L:
        raise ParameterError(f"variable {var.name!r}: needs an odd number (>= 3) of sets on a symmetric universe")
    peaks = np.array([s.center for s in sets])
    rebuilt = partition_from_peaks(var.name, peaks, var.universe, [s.name for s in sets])
    if rebuilt.sets != sets:
        raise ParameterError(f"variable {var.name!r}: not a shoulder/triangle partition through its peaks")
    m = (n - 1) // 2
    pos = peaks[m + 1:]
    if not np.allclose(peaks[:m][::-1], -pos, rtol=0, atol=1e-12 * L) or abs(peaks[m]) > 1e-12 * L:
        raise ParameterError(f"variable {var.name!r}: partition is not symmetric about 0")
    if abs(pos[-1] - L) > 1e-12 * L:
        raise ParameterError(f"variable {var.name!r}: outer peaks must sit on the universe edges")
    return pos


def peaks_to_z(pos: np.ndarray) -> np.ndarray:
    """Log-increments ``z`` (length ``m - 1``) of positive peaks ``pos`` (length ``m``)."""
    w = np.diff(np.concatenate([[0.0], pos]))
    return np.log(w[:-1] / w[-1])


def z_to_peaks(z: np.ndarray, half_width: float) -> np.ndarray:
    """Positive peaks from log-increments: always strictly increasing, the last at ``half_width``."""
    w = np.exp(np.concatenate([np.asarray(z, float), [0.0]]))
    pos = half_width * np.cumsum(w) / np.sum(w)
    pos[-1] = half_width
    return pos


def monotone_odd_table(t: np.ndarray) -> np.ndarray:
    """The projection used by the rule parameterisation (non-decreasing, odd)."""
    t = np.maximum.accumulate(np.asarray(t, dtype=float), axis=1)
    t = np.maximum.accumulate(t, axis=0)
    return 0.5 * (t - t[::-1, ::-1])


def _round_away(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


@dataclass(frozen=True)
class ParameterSpace:
    """Which parts of a description are tuned, and their vector encoding.

    Parameters
    ----------
    base : ControllerDescription
        Everything not in the vector comes from here.
    gains : sequence of str
        Scalar fields (keys of :data:`GAIN_NAMES`; ``Kv``, ``Kx``, ``tau`` are
        the speed path's).
    mfs : sequence of str
        Variables whose partitions are tuned: ``"e"``, ``"de"``, ``"u"``
        (the output, Mamdani only); matched by position (inputs 0, 1, output).
    rules : bool
        Tune the rule consequents (monotone, odd).
    """

    base: ControllerDescription
    gains: tuple[str, ...] = ("Kp", "Kd", "Ki", "Ku", "Kv", "Kx")
    mfs: tuple[str, ...] = ()
    rules: bool = False

    def __post_init__(self) -> None:
        gains = tuple(self.gains)
        for g in gains:
            if g not in GAIN_NAMES:
                raise ParameterError(f"unknown tunable gain {g!r} (choose from {', '.join(GAIN_NAMES)})")
        object.__setattr__(self, "gains", gains)
        mfs = tuple(self.mfs)
        for v in mfs:
            if v not in ("e", "de", "u"):
                raise ParameterError(f"tunable partitions are 'e', 'de', 'u', got {v!r}")
            var = self._var(v)
            if var is None:
                raise ParameterError("a Sugeno output has no membership functions to tune")
            partition_peaks(var)
        object.__setattr__(self, "mfs", mfs)
        if self.rules and self.base.fis.rule_table() is None:
            raise ParameterError("rule tuning needs a full rule table (one rule per pair of input sets)")
        if self.rules:
            ne, nd = (len(v.sets) for v in self.base.fis.inputs)
            if ne % 2 == 0 or nd % 2 == 0:
                raise ParameterError("rule tuning needs odd numbers of input sets (a centre cell)")

    def _var(self, role: str, fis: FIS | None = None) -> Variable | None:
        fis = fis or self.base.fis
        if role == "e":
            return fis.inputs[0]
        if role == "de":
            return fis.inputs[1]
        return fis.output if isinstance(fis.output, Variable) else None

    # -- layout -------------------------------------------------------------
    def _n_free_cells(self) -> int:
        ne, nd = (len(v.sets) for v in self.base.fis.inputs)
        return (ne * nd - 1) // 2

    @property
    def names(self) -> list[str]:
        """Name of every vector entry."""
        out = list(self.gains)
        for v in self.mfs:
            n = len(self._var(v).sets)
            out += [f"{v}.z{k}" for k in range(1, (n - 1) // 2)]
        if self.rules:
            ne, nd = (len(v.sets) for v in self.base.fis.inputs)
            c = (ne * nd) // 2
            out += [f"rule[{k // nd},{k % nd}]" for k in range(c + 1, ne * nd)]
        return out

    @property
    def size(self) -> int:
        return len(self.names)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of every entry (all inside map to valid descriptions)."""
        lo, hi = [], []
        for g in self.gains:
            a, b = GAIN_NAMES[g]
            lo.append(a), hi.append(b)
        for v in self.mfs:
            k = (len(self._var(v).sets) - 1) // 2 - 1
            lo += [-_Z_BOUND] * k
            hi += [_Z_BOUND] * k
        if self.rules:
            fis = self.base.fis
            if fis.kind == "mamdani":
                mo = (len(fis.output.sets) - 1) / 2
                span = (-mo - 0.49, mo + 0.49)
            else:
                span = fis.output.universe
            lo += [span[0]] * self._n_free_cells()
            hi += [span[1]] * self._n_free_cells()
        return np.array(lo), np.array(hi)

    def clip(self, x: np.ndarray) -> np.ndarray:
        """``x`` projected into the bounds."""
        lo, hi = self.bounds()
        return np.clip(np.asarray(x, float), lo, hi)

    # -- encode / decode ------------------------------------------------------
    def _gain(self, desc: ControllerDescription, g: str) -> float:
        if g in ("Kv", "Kx", "tau"):
            return float(getattr(desc.speed, g))
        return float(getattr(desc, g))

    def to_vector(self, desc: ControllerDescription | None = None) -> np.ndarray:
        """Encode ``desc`` (default: the base) as a vector."""
        desc = desc or self.base
        x = [self._gain(desc, g) for g in self.gains]
        for v in self.mfs:
            x += list(peaks_to_z(partition_peaks(self._var(v, desc.fis))))
        if self.rules:
            x += list(self._rule_values(desc.fis).ravel()[(desc.fis.rule_table().size // 2) + 1:])
        return np.array(x, dtype=float)

    def _rule_values(self, fis: FIS) -> np.ndarray:
        table = fis.rule_table()
        if table is None:
            raise ParameterError("description has no full rule table")
        if fis.kind == "mamdani":
            return table - (len(fis.output.sets) - 1) / 2
        return np.asarray(fis.output.values)[table]

    def from_vector(self, x: Sequence[float]) -> ControllerDescription:
        """Decode a vector into a validated description."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.size,):
            raise ParameterError(f"parameter vector must have {self.size} entries, got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ParameterError("parameter vector must be finite")
        pos = 0
        top: dict = {}
        speed: dict = {}
        for g in self.gains:
            (speed if g in ("Kv", "Kx", "tau") else top)[g] = float(x[pos])
            pos += 1
        fis = self.base.fis
        new_vars = {}
        for v in self.mfs:
            var = self._var(v)
            k = (len(var.sets) - 1) // 2 - 1
            peaks = z_to_peaks(x[pos:pos + k], var.hi)
            pos += k
            full = np.concatenate([-peaks[::-1], [0.0], peaks])
            new_vars[v] = partition_from_peaks(var.name, full, var.universe, [s.name for s in var.sets])
        inputs = (new_vars.get("e", fis.inputs[0]), new_vars.get("de", fis.inputs[1]))
        output = new_vars.get("u", fis.output)
        rules = fis.rules
        if self.rules:
            ne, nd = (len(v.sets) for v in fis.inputs)
            flat = np.zeros(ne * nd)
            c = (ne * nd) // 2
            flat[c + 1:] = x[pos:pos + self._n_free_cells()]
            flat[:c] = -flat[c + 1:][::-1]
            t = monotone_odd_table(flat.reshape(ne, nd))
            pos += self._n_free_cells()
            if fis.kind == "mamdani":
                mo = (len(fis.output.sets) - 1) // 2
                idx = np.clip(_round_away(t), -mo, mo).astype(int) + mo
                new = FIS.from_table(fis.name, fis.kind, inputs, output, idx, and_method=fis.and_method,
                                     or_method=fis.or_method, implication=fis.implication,
                                     aggregation=fis.aggregation, defuzz=fis.defuzz)
            else:
                lo, hi = fis.output.universe
                t = np.clip(t, lo, hi)
                vals, idx = np.unique(t, return_inverse=True)
                out = SugenoOutput(fis.output.name, fis.output.universe, tuple(f"c{i}" for i in range(len(vals))),
                                   tuple(vals))
                new = FIS.from_table(fis.name, fis.kind, inputs, out, idx.reshape(ne, nd),
                                     and_method=fis.and_method, or_method=fis.or_method, defuzz=fis.defuzz)
        else:
            new = fis.replace(inputs=inputs, output=output, rules=rules) if new_vars else fis
        changes = dict(top)
        changes["fis"] = new
        if speed:
            changes["speed"] = speed
        return self.base.replace(**changes)
