"""Decision vectors in the unit box <-> controllers.

Every optimizer works in ``[0, 1]^n``; a :class:`SearchSpace` maps a point
to a controller and back. By construction every point is a valid
controller: the optimizer cannot produce unordered sets, a partition with a
gap, or a non-monotone rule table.

:class:`FlcSpace` (the fuzzy controller, around a start description):

- **gains** (log-uniform unless noted): the PD slopes ``Gp = Ku Kp``
  [counts/rad] and ``Gd = Ku Kd`` [counts/(rad/s)], the output gain ``Ku``
  (with the slopes fixed, it sets the input ranges ``S / Kp`` and the FLC's
  output range), ``Ki`` [counts/(rad s)] (quadratic from 0), and the
  wheel-speed path ``Kv`` [counts/(m/s)], ``Kx`` [counts/m] and its filter
  constant ``tau`` [s]. Tuning the slopes rather than ``Kp``, ``Kd`` and
  ``Ku`` removes the redundancy of the three (the same small-signal PD
  for many ``(Kp, Ku)``), which the search would otherwise waste effort on.
- **mfs**: for each input and the output, the positive peaks of a symmetric
  Ruspini partition (shoulders at the ends, triangles inside) as the
  normalised cumulative sum of positive increments ``d_i = 100^(x_i - 1/2)``,
  plus a slack increment that lets the last peak sit inside the universe.
  Increments are positive and the partition is mirrored, so the sets are
  always ordered, symmetric and cover the universe; for a Sugeno FIS the
  same increments place the output constants.
- **rules** (optional): the consequent index ``k(i, j) = clip(rint(f(i) + g(j)))``
  with ``f``, ``g`` odd and increasing (cumulative positive increments in
  [0.25, 2]): every such table is monotone in both inputs and odd-symmetric
  (``k(-i, -j) = -k(i, j)``); increments of 1 give the classic diagonal table.

:class:`PdSpace` is the best-PD baseline: ``Kp``, ``Kd`` and the same
speed-path gains with the same bounds as the FLC's slopes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twsbr.errors import ParameterError
from twsbr.fuzzy.description import ControllerDescription, SpeedPath
from twsbr.fuzzy.fis import Rule, SugenoOutput
from twsbr.fuzzy.presets import SET_NAMES, partition_from_peaks
from twsbr.tuning.fastfis import surface
from twsbr.tuning.population import FloatFLCBank, PDBank

__all__ = ["Bound", "SearchSpace", "FlcSpace", "PdSpace", "GAIN_BOUNDS", "TUNE_GROUPS"]

#: What ``--tune`` may list.
TUNE_GROUPS = ("gains", "mfs", "rules")

_RATIO = 100.0         # largest ratio of two MF increments
_SLACK = 1.0           # largest slack increment (in units of the mean increment)
_RULE_INC = (0.25, 2.0)


@dataclass(frozen=True)
class Bound:
    """Map of one unit-box coordinate to a parameter.

    Attributes
    ----------
    name : str
    lo, hi : float
    scale : {"log", "lin", "quad"}
        ``log``: ``lo (hi/lo)^x``; ``lin``: ``lo + (hi - lo) x``; ``quad``: ``lo + (hi - lo) x^2``.
    """

    name: str
    lo: float
    hi: float
    scale: str = "log"

    def value(self, x):
        x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
        if self.scale == "log":
            return self.lo * (self.hi / self.lo) ** x
        if self.scale == "quad":
            return self.lo + (self.hi - self.lo) * x * x
        return self.lo + (self.hi - self.lo) * x

    def unit(self, v) -> float:
        v = float(np.clip(v, self.lo, self.hi))
        if self.scale == "log":
            return math.log(v / self.lo) / math.log(self.hi / self.lo)
        if self.scale == "quad":
            return math.sqrt((v - self.lo) / (self.hi - self.lo))
        return (v - self.lo) / (self.hi - self.lo)

    def to_dict(self) -> dict:
        return {"name": self.name, "lo": self.lo, "hi": self.hi, "scale": self.scale}


#: Bounds of the gains (shared by the FLC and the PD so that the comparison is fair).
GAIN_BOUNDS = {
    "Gp": Bound("Gp", 100.0, 12000.0),
    "Gd": Bound("Gd", 3.0, 600.0),
    "Ku": Bound("Ku", 0.25, 4.0),
    "Ki": Bound("Ki", 0.0, 300.0, "quad"),
    "Kv": Bound("Kv", 5.0, 4000.0),
    "Kx": Bound("Kx", 1.0, 3000.0),
    "tau": Bound("tau", 0.004, 0.25),
}


class SearchSpace:
    """Base class: ``n`` unit-box coordinates <-> a population controller.

    Attributes
    ----------
    names : tuple of str
        Coordinate names.
    """

    names: tuple = ()
    kind = "base"

    @property
    def n(self) -> int:
        return len(self.names)

    def x0(self) -> np.ndarray:
        """The start point (the start controller's coordinates)."""
        raise NotImplementedError

    def bank(self, X: np.ndarray):
        """A population controller for candidates ``X`` (P, n)."""
        raise NotImplementedError

    def parameters(self, x: np.ndarray) -> dict:
        """Named parameter values of one point (JSON-ready)."""
        raise NotImplementedError


def _peaks(x, m: int) -> np.ndarray:
    """``m`` increasing positive peaks in (0, 1] from ``m + 1`` unit coordinates (last: slack)."""
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    d = _RATIO ** (x[:m] - 0.5)
    slack = _SLACK * x[m] * d.mean()
    return np.cumsum(d) / (d.sum() + slack)


def _peaks_unit(peaks) -> np.ndarray:
    """Inverse of :func:`_peaks` (increments normalised to a geometric mean of 1)."""
    p = np.asarray(peaks, dtype=float)
    d = np.diff(np.concatenate([[0.0], p]))
    total = 1.0 / p[-1] if p[-1] > 0 else 1.0
    slack = total * d.sum() - d.sum()          # in units of the increments' scale
    g = math.exp(np.mean(np.log(d)))
    x = np.log(d / g) / math.log(_RATIO) + 0.5
    xs = slack / (_SLACK * d.mean()) if d.mean() > 0 else 0.0
    return np.clip(np.concatenate([x, [xs]]), 0.0, 1.0)


def _odd_increasing(x, m: int) -> np.ndarray:
    """``f(-m..m)``: odd, increasing, increments in _RULE_INC."""
    lo, hi = _RULE_INC
    inc = lo * (hi / lo) ** np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    pos = np.cumsum(inc[:m])
    return np.concatenate([-pos[::-1], [0.0], pos])


def _sym_positive_peaks(var) -> np.ndarray | None:
    """The positive peaks of a symmetric Ruspini partition, or None."""
    n = len(var.sets)
    if n % 2 == 0 or n < 3 or not var.is_ruspini():
        return None
    centers = np.array([s.center for s in var.sets])
    if not np.allclose(centers, -centers[::-1], atol=1e-12):
        return None
    pos = centers[n // 2 + 1:] / var.hi
    if np.any(np.diff(np.concatenate([[0.0], pos])) <= 0) or pos[-1] > 1 + 1e-12:
        return None
    return pos


class FlcSpace(SearchSpace):
    """The fuzzy controller's search space around a start description.

    Parameters
    ----------
    start : ControllerDescription
        Structure (FIS kind, number of sets, methods) and start point.
    tune : sequence of str
        Any of :data:`TUNE_GROUPS` (``gains`` is always included).
    subdiv : int
        Table refinement of the population controller (see
        :func:`twsbr.tuning.population.flc_tables`).
    arithmetic : {"float", "fixed"}
        Population controller of :meth:`bank`: the floating-point structure
        on exact tables, or the firmware's fixed-point arithmetic on
        candidate tables (:class:`twsbr.tuning.fixedbank.FixedFLCBank`).
    """

    kind = "flc"

    def __init__(self, start: ControllerDescription, *, tune=("gains", "mfs"), subdiv: int = 3,
                 arithmetic: str = "float"):
        bad = set(tune) - set(TUNE_GROUPS)
        if bad:
            raise ParameterError(f"--tune: unknown group(s) {', '.join(sorted(bad))} (gains, mfs, rules)")
        if start.de_source != "gyro" or start.anti_windup != "conditional":
            raise ParameterError("tuning needs a controller with de from the gyro and conditional anti-windup")
        if arithmetic not in ("float", "fixed"):
            raise ParameterError(f"arithmetic must be 'float' or 'fixed', got {arithmetic!r}")
        self.start = start
        self.tune = tuple(g for g in TUNE_GROUPS if g in set(tune) | {"gains"})
        self.subdiv = int(subdiv)
        self.arithmetic = arithmetic
        fis = start.fis
        self.sizes = [len(v.sets) for v in fis.inputs]
        self.n_out = fis.n_outputs
        names = ["Gp", "Gd", "Ku", "Ki", "Kv", "Kx", "tau"]
        self._mf_vars = []
        if "mfs" in self.tune:
            for label, var in (("e", fis.inputs[0]), ("de", fis.inputs[1])):
                if _sym_positive_peaks(var) is None:
                    raise ParameterError(f"--tune mfs needs symmetric Ruspini partitions; input {var.name!r} "
                                         "is not one (start from a preset)")
                m = len(var.sets) // 2
                self._mf_vars.append((label, m))
                names += [f"{label}.d{i + 1}" for i in range(m)] + [f"{label}.slack"]
            m = self.n_out // 2
            if self.n_out % 2 == 0 or (fis.kind == "mamdani" and _sym_positive_peaks(fis.output) is None):
                raise ParameterError("--tune mfs needs a symmetric output partition with an odd number of sets")
            self._mf_vars.append(("out", m))
            names += [f"out.d{i + 1}" for i in range(m)] + ["out.slack"]
        if "rules" in self.tune:
            if fis.rule_table() is None:
                raise ParameterError("--tune rules needs a full rule table (one AND rule per cell)")
            names += [f"rule.f{i + 1}" for i in range(self.sizes[0] // 2)]
            names += [f"rule.g{i + 1}" for i in range(self.sizes[1] // 2)]
        self.names = tuple(names)

    # -- the map ----------------------------------------------------------------
    def _gains(self, x) -> dict:
        return {k: float(GAIN_BOUNDS[k].value(x[i])) for i, k in enumerate(("Gp", "Gd", "Ku", "Ki", "Kv", "Kx",
                                                                            "tau"))}

    def describe(self, x: np.ndarray) -> ControllerDescription:
        """The controller description of one point."""
        x = np.clip(np.asarray(x, dtype=float).reshape(self.n), 0.0, 1.0)
        g = self._gains(x)
        fis = self.start.fis
        k = 7
        e_var, d_var, out = fis.inputs[0], fis.inputs[1], fis.output
        if "mfs" in self.tune:
            parts = {}
            for label, m in self._mf_vars:
                parts[label] = _peaks(x[k:k + m + 1], m)
                k += m + 1
            e_var = _partition(e_var, parts["e"])
            d_var = _partition(d_var, parts["de"])
            if fis.kind == "mamdani":
                out = _partition(out, parts["out"])
            else:
                pk = parts["out"]
                hi = max(abs(v) for v in out.values) or 1.0
                vals = np.concatenate([-pk[::-1], [0.0], pk]) * hi
                out = SugenoOutput(out.name, out.universe, out.names, tuple(float(v) for v in vals))
        rules = fis.rules
        if "rules" in self.tune:
            me, md = self.sizes[0] // 2, self.sizes[1] // 2
            f = _odd_increasing(x[k:k + me], me)
            k += me
            gj = _odd_increasing(x[k:k + md], md)
            mo = self.n_out // 2
            table = np.clip(np.rint(f[:, None] + gj[None, :]), -mo, mo).astype(int) + mo
            rules = tuple(Rule(inputs=(i, j), output=int(table[i, j]))
                          for i in range(table.shape[0]) for j in range(table.shape[1]))
        new_fis = fis.replace(inputs=(e_var, d_var), output=out, rules=rules)
        Ku = g["Ku"]
        return self.start.replace(
            fis=new_fis, Kp=g["Gp"] / Ku, Kd=g["Gd"] / Ku, Ki=g["Ki"], Ku=Ku,
            speed=SpeedPath(Kv=g["Kv"], Kx=g["Kx"], tau=g["tau"], limit=self.start.speed.limit),
        )

    def x0(self) -> np.ndarray:
        d = self.start
        vals = {"Gp": d.Ku * d.Kp, "Gd": d.Ku * d.Kd, "Ku": d.Ku, "Ki": d.Ki, "Kv": d.speed.Kv,
                "Kx": d.speed.Kx, "tau": d.speed.tau}
        x = [GAIN_BOUNDS[k].unit(vals[k]) for k in ("Gp", "Gd", "Ku", "Ki", "Kv", "Kx", "tau")]
        fis = d.fis
        if "mfs" in self.tune:
            x += list(_peaks_unit(_sym_positive_peaks(fis.inputs[0])))
            x += list(_peaks_unit(_sym_positive_peaks(fis.inputs[1])))
            if fis.kind == "mamdani":
                x += list(_peaks_unit(_sym_positive_peaks(fis.output)))
            else:
                v = np.asarray(fis.output.values)
                m = len(v) // 2
                pos = v[m + 1:] / (np.max(np.abs(v)) or 1.0)
                ok = np.all(np.diff(np.concatenate([[0.0], pos])) > 0)
                x += list(_peaks_unit(pos)) if ok else [0.5] * m + [0.0]
        if "rules" in self.tune:
            lo, hi = _RULE_INC
            one = math.log(1.0 / lo) / math.log(hi / lo)
            x += [one] * (self.sizes[0] // 2 + self.sizes[1] // 2)
        return np.clip(np.array(x, dtype=float), 0.0, 1.0)

    def from_pd(self, pd: dict, *, width: float = 2.0) -> np.ndarray:
        """The point whose small-signal behaviour is the PD ``pd`` (``Kp, Kd, Kv, Kx, tau``).

        The start's sets and rules are kept; the input gains are the PD's
        divided by ``width`` and by the FIS's slopes at the origin, and
        ``Ku = width`` (the slopes ``Gp``, ``Gd`` are the PD's over the FIS's),
        so that ``u`` matches the PD near upright and each
        input saturates only where its PD term alone exceeds ``width`` x the
        PWM limit. With the default 2 (as :func:`twsbr.tuning.pdequiv.pd_equivalent`),
        the ``sugeno7x7`` start (table ``clip(p_i + p_j)``, exactly bilinear)
        *is* the PD up to the output saturation while each term is within
        2 x 255 counts; with 1, two large terms of opposite sign were each
        clipped at 255 first (measured on the added_mass model: 0.214 against
        the PD's 0.192, docs/tuning.md).
        """
        if not (np.isfinite(width) and 1.0 <= width <= GAIN_BOUNDS["Ku"].hi):
            raise ParameterError(f"from_pd width must be in [1, {GAIN_BOUNDS['Ku'].hi}], got {width}")
        x = self.x0().copy()
        fis = self.describe(x).fis
        h = 1e-3
        sx = float(surface(fis, np.array([h]), np.array([0.0]))[0] - surface(fis, np.array([-h]),
                                                                              np.array([0.0]))[0]) / (2 * h)
        sy = float(surface(fis, np.array([0.0]), np.array([h]))[0] - surface(fis, np.array([0.0]),
                                                                             np.array([-h]))[0]) / (2 * h)
        sx = sx if sx > 1e-6 else 1.0
        sy = sy if sy > 1e-6 else 1.0
        # Gp, Gd are the small-signal slopes Ku Kp, Ku Kd (the description's Kp is Gp / Ku).
        vals = {"Gp": pd["Kp"] / sx, "Gd": pd["Kd"] / sy, "Ku": float(width), "Ki": 0.0, "Kv": pd["Kv"],
                "Kx": pd["Kx"], "tau": pd["tau"]}
        for i, k in enumerate(("Gp", "Gd", "Ku", "Ki", "Kv", "Kx", "tau")):
            x[i] = GAIN_BOUNDS[k].unit(vals[k])
        return x

    def with_arithmetic(self, arithmetic: str) -> "FlcSpace":
        """The same space with another population arithmetic."""
        return FlcSpace(self.start, tune=self.tune, subdiv=self.subdiv, arithmetic=arithmetic)

    def from_pd_deadzone(self, pd: dict, dead: float, *, inner: float = 0.02) -> np.ndarray:
        """The point that acts like the PD ``pd`` plus a dead-zone compensation of ``dead`` counts.

        Only for a Sugeno FIS with tuned sets: the inner input sets are made
        narrow (peak at ``inner`` of the universe) and the output constants
        ``c_k = (D / S + a_k) / Ku`` with ``Ku = 1 + D / S`` so that along
        each axis ``u_F ~ D sign + Kp theta`` (a PD with the firmware's dead
        zone compensated, as the LQR baseline does, drawn as a fuzzy
        surface). Otherwise the plain :meth:`from_pd` point.
        """
        fis = self.start.fis
        if fis.kind != "sugeno" or "mfs" not in self.tune or dead <= 0:
            return self.from_pd(pd)
        S = self.start.full_scale
        Dn = float(dead) / S
        Ku = 1.0 + Dn
        vals = {"Gp": Ku * pd["Kp"], "Gd": Ku * pd["Kd"], "Ku": Ku, "Ki": 0.0, "Kv": pd["Kv"], "Kx": pd["Kx"],
                "tau": pd["tau"]}
        x = [GAIN_BOUNDS[k].unit(vals[k]) for k in ("Gp", "Gd", "Ku", "Ki", "Kv", "Kx", "tau")]
        for label, m in self._mf_vars:
            pos = np.linspace(0.0, 1.0, m + 1)[1:]
            pos[0] = inner
            if label == "out":
                pos = (Dn + pos) / (Dn + 1.0)
            x += list(_peaks_unit(pos))
        if "rules" in self.tune:
            lo, hi = _RULE_INC
            one = math.log(1.0 / lo) / math.log(hi / lo)
            x += [one] * (self.sizes[0] // 2 + self.sizes[1] // 2)
        return np.clip(np.array(x, dtype=float), 0.0, 1.0)

    def bank(self, X: np.ndarray):
        descs = [self.describe(x) for x in np.atleast_2d(X)]
        if self.arithmetic == "fixed":
            from twsbr.tuning.fixedbank import FixedFLCBank

            return FixedFLCBank.from_descriptions(descs)
        return FloatFLCBank.from_descriptions(descs, subdiv=self.subdiv)

    def parameters(self, x: np.ndarray) -> dict:
        d = self.describe(x)
        out = {"Kp": d.Kp, "Kd": d.Kd, "Ki": d.Ki, "Ku": d.Ku, "Kv": d.speed.Kv, "Kx": d.speed.Kx,
               "tau": d.speed.tau}
        fis = d.fis
        if "mfs" in self.tune:
            out["e_peaks"] = [s.center for s in fis.inputs[0].sets]
            out["de_peaks"] = [s.center for s in fis.inputs[1].sets]
            if fis.kind == "mamdani":
                out["out_peaks"] = [s.center for s in fis.output.sets]
            else:
                out["out_values"] = list(fis.output.values)
        if "rules" in self.tune:
            out["rule_table"] = fis.rule_table().tolist()
        return out


#: Peaks are rounded to multiples of ``hi / _PEAK_GRID``: the table compiler's axis scale then puts
#: every vertex on an integer axis LSB, and a Sugeno FLC compiles to its exact table.
_PEAK_GRID = 16384


def _partition(var, pos_peaks: np.ndarray):
    n = len(var.sets)
    q = np.round(np.asarray(pos_peaks) * _PEAK_GRID)
    q = np.cumsum(np.maximum(np.diff(np.concatenate([[0.0], q])), 1.0))   # strictly increasing, > 0
    full = np.concatenate([-q[::-1], [0.0], q]) / _PEAK_GRID * var.hi
    names = tuple(s.name for s in var.sets) if len(var.sets) == n else SET_NAMES[n]
    return partition_from_peaks(var.name, full, (var.lo, var.hi), names)


class PdSpace(SearchSpace):
    """The best-PD baseline: ``u = Kp theta + Kd omega`` plus the FLC's wheel-speed path."""

    kind = "pd"
    names = ("Gp", "Gd", "Kv", "Kx", "tau")

    def __init__(self, start: dict | None = None):
        self.start = dict(start or {"Gp": 900.0, "Gd": 45.0, "Kv": 400.0, "Kx": 60.0, "tau": 0.02})

    def values(self, X: np.ndarray) -> dict:
        X = np.atleast_2d(X)
        return {k: GAIN_BOUNDS[k].value(X[:, i]) for i, k in enumerate(self.names)}

    def x0(self) -> np.ndarray:
        return np.array([GAIN_BOUNDS[k].unit(self.start[k]) for k in self.names])

    def bank(self, X: np.ndarray) -> PDBank:
        v = self.values(X)
        return PDBank(Kp=v["Gp"], Kd=v["Gd"], Kv=v["Kv"], Kx=v["Kx"], tau=v["tau"])

    def parameters(self, x: np.ndarray) -> dict:
        v = self.values(x)
        return {"Kp": float(v["Gp"][0]), "Kd": float(v["Gd"][0]), "Kv": float(v["Kv"][0]),
                "Kx": float(v["Kx"][0]), "tau": float(v["tau"][0])}
