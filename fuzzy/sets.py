"""Piecewise-linear membership functions and fuzzy variables.

Every membership function (MF) used by :mod:`twsbr.fuzzy` is piecewise
linear: a triangle, a trapezoid, or a shoulder (a half-trapezoid that stays at
1 to minus or plus infinity). All of them are represented internally as a
trapezoid ``(a, b, c, d)`` with ``a <= b <= c <= d``::

    mu(x) = 0                 x < a  (or x > d)
            (x - a)/(b - a)   a <= x < b
            1                 b <= x <= c
            (d - x)/(d - c)   c < x <= d

(MATLAB ``trimf``/``trapmf`` semantics, including vertical edges when
``a == b`` or ``c == d``: the MF is 1 on the closed top ``[b, c]``). A left
shoulder has ``a = b = -inf``, a right shoulder ``c = d = +inf``.

A :class:`Variable` is a name, a universe ``[lo, hi]`` and a tuple of MFs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from twsbr.errors import ParameterError

__all__ = ["MF_KINDS", "MembershipFunction", "Variable", "min_segments"]

#: MF kinds and their number of parameters.
MF_KINDS = {"tri": 3, "trap": 4, "lshoulder": 2, "rshoulder": 2}


def _finite_tuple(values: Sequence[float], what: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise ParameterError(f"{what}: parameters must be numbers, got {values!r}") from None
    if not all(math.isfinite(v) for v in out):
        raise ParameterError(f"{what}: parameters must be finite, got {list(out)}")
    return out


@dataclass(frozen=True)
class MembershipFunction:
    """One piecewise-linear membership function.

    Parameters
    ----------
    name : str
        Linguistic label (``"NB"``, ``"ZE"``, ...).
    kind : {"tri", "trap", "lshoulder", "rshoulder"}
        ``tri`` has params ``(a, b, c)`` (feet ``a``, ``c``, peak ``b``);
        ``trap`` has ``(a, b, c, d)``; ``lshoulder`` has ``(c, d)`` (1 for
        ``x <= c``, 0 for ``x >= d``); ``rshoulder`` has ``(a, b)`` (0 for
        ``x <= a``, 1 for ``x >= b``).
    params : tuple of float
        Breakpoints, in the variable's units, non-decreasing.
    """

    name: str
    kind: str
    params: tuple[float, ...]

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError(f"membership function name must be a non-empty string, got {self.name!r}")
        if self.kind not in MF_KINDS:
            raise ParameterError(f"membership function {self.name!r}: unknown kind {self.kind!r} "
                                 f"(expected one of {', '.join(MF_KINDS)})")
        params = _finite_tuple(self.params, f"membership function {self.name!r}")
        if len(params) != MF_KINDS[self.kind]:
            raise ParameterError(f"membership function {self.name!r}: {self.kind} needs "
                                 f"{MF_KINDS[self.kind]} parameters, got {len(params)}")
        if any(params[i] > params[i + 1] for i in range(len(params) - 1)):
            raise ParameterError(f"membership function {self.name!r}: breakpoints not in order "
                                 f"{list(params)} (need non-decreasing)")
        if params[0] == params[-1] and self.kind in ("tri", "trap"):
            raise ParameterError(f"membership function {self.name!r}: zero-width support {list(params)}")
        if self.kind in ("lshoulder", "rshoulder") and params[0] == params[1]:
            raise ParameterError(f"membership function {self.name!r}: shoulder with a vertical edge "
                                 f"{list(params)}; use distinct breakpoints")
        object.__setattr__(self, "params", params)

    # -- representation -------------------------------------------------
    @property
    def trapezoid(self) -> tuple[float, float, float, float]:
        """The ``(a, b, c, d)`` trapezoid, with infinities for shoulders."""
        p = self.params
        if self.kind == "tri":
            return (p[0], p[1], p[1], p[2])
        if self.kind == "trap":
            return (p[0], p[1], p[2], p[3])
        if self.kind == "lshoulder":
            return (-math.inf, -math.inf, p[0], p[1])
        return (p[0], p[1], math.inf, math.inf)

    @property
    def core(self) -> tuple[float, float]:
        """The interval where the MF is 1 (may be infinite)."""
        a, b, c, d = self.trapezoid
        return (b, c)

    @property
    def support(self) -> tuple[float, float]:
        """The closure of the interval where the MF is positive (may be infinite)."""
        a, b, c, d = self.trapezoid
        return (a, d)

    @property
    def center(self) -> float:
        """Middle of the core (a finite point for shoulders: the core's finite end)."""
        b, c = self.core
        if math.isinf(b):
            return c
        if math.isinf(c):
            return b
        return 0.5 * (b + c)

    def __call__(self, x: Any) -> np.ndarray:
        """Membership degree of ``x`` (any shape), in [0, 1]."""
        x = np.asarray(x, dtype=float)
        a, b, c, d = self.trapezoid
        left = np.ones_like(x) if math.isinf(a) else _edge_up(x, a, b)
        right = np.ones_like(x) if math.isinf(d) else _edge_down(x, c, d)
        return np.minimum(left, right)

    def _value_side(self, x: float, side: int) -> float:
        """Limit of the MF at ``x`` from the left (side=-1) or right (side=+1)."""
        a, b, c, d = self.trapezoid
        if side < 0:
            if x <= a:
                return 0.0
            if x <= b:
                return (x - a) / (b - a)
            if x <= c:
                return 1.0
            if x <= d:
                return (d - x) / (d - c)
            return 0.0
        if x < a:
            return 0.0
        if x < b:
            return (x - a) / (b - a)
        if x < c:
            return 1.0
        if x < d:
            return (d - x) / (d - c)
        return 0.0

    def to_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "params": list(self.params)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "MembershipFunction":
        if not isinstance(d, Mapping):
            raise ParameterError(f"membership function must be an object, got {d!r}")
        try:
            return cls(name=d["name"], kind=d["kind"], params=tuple(d["params"]))
        except KeyError as exc:
            raise ParameterError(f"membership function is missing the key {exc.args[0]!r}") from None


def _edge_up(x: np.ndarray, a: float, b: float) -> np.ndarray:
    if b == a:
        return (x >= a).astype(float)
    return np.clip((x - a) / (b - a), 0.0, 1.0)


def _edge_down(x: np.ndarray, c: float, d: float) -> np.ndarray:
    if d == c:
        return (x <= c).astype(float)
    return np.clip((d - x) / (d - c), 0.0, 1.0)


@dataclass(frozen=True)
class Variable:
    """A fuzzy variable: a universe of discourse and its membership functions.

    Parameters
    ----------
    name : str
        Variable name (``"e"``, ``"de"``, ``"u"``).
    universe : tuple of float
        ``(lo, hi)`` with ``lo < hi``.
    sets : tuple of MembershipFunction
        The linguistic terms, usually ordered from most negative to most positive.
    """

    name: str
    universe: tuple[float, float]
    sets: tuple[MembershipFunction, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError(f"variable name must be a non-empty string, got {self.name!r}")
        uni = _finite_tuple(self.universe, f"variable {self.name!r} universe")
        if len(uni) != 2 or not uni[0] < uni[1]:
            raise ParameterError(f"variable {self.name!r}: universe must be [lo, hi] with lo < hi, got {list(uni)}")
        object.__setattr__(self, "universe", uni)
        sets = tuple(self.sets)
        if not sets:
            raise ParameterError(f"variable {self.name!r} has no membership functions")
        for s in sets:
            if not isinstance(s, MembershipFunction):
                raise ParameterError(f"variable {self.name!r}: sets must be MembershipFunction objects")
        names = [s.name for s in sets]
        if len(set(names)) != len(names):
            raise ParameterError(f"variable {self.name!r}: duplicate set names {names}")
        object.__setattr__(self, "sets", sets)

    @property
    def lo(self) -> float:
        return self.universe[0]

    @property
    def hi(self) -> float:
        return self.universe[1]

    def index(self, name: str) -> int:
        """Index of the set called ``name``."""
        for i, s in enumerate(self.sets):
            if s.name == name:
                return i
        raise ParameterError(f"variable {self.name!r} has no set {name!r}")

    def memberships(self, x: Any) -> np.ndarray:
        """Membership degrees of ``x`` (shape ``S``) in every set: shape ``S + (K,)``."""
        x = np.asarray(x, dtype=float)
        return np.stack([s(x) for s in self.sets], axis=-1)

    def vertices(self) -> np.ndarray:
        """Sorted distinct MF breakpoints inside the universe, with its ends."""
        pts = {self.lo, self.hi}
        for s in self.sets:
            for p in s.trapezoid:
                if self.lo < p < self.hi:
                    pts.add(p)
        return np.array(sorted(pts))

    def uncovered_point(self) -> float | None:
        """A point of the universe where every MF is 0, or None if it is covered."""
        v = self.vertices()
        cand = np.concatenate([v, 0.5 * (v[1:] + v[:-1])])
        mu = self.memberships(cand).max(axis=-1)
        bad = cand[mu <= 0.0]
        return float(bad.min()) if bad.size else None

    def is_ruspini(self, tol: float = 1e-12) -> bool:
        """True if the memberships sum to 1 everywhere on the universe."""
        v = self.vertices()
        cand = np.concatenate([v, 0.5 * (v[1:] + v[:-1])])
        # Between consecutive vertices every MF is linear, so checking the
        # vertices (both one-sided limits) and midpoints is exhaustive.
        total = self.memberships(cand).sum(axis=-1)
        if not np.all(np.abs(total - 1.0) <= tol):
            return False
        for x in v:
            for side in (-1, 1):
                if (side < 0 and x == self.lo) or (side > 0 and x == self.hi):
                    continue
                if abs(sum(s._value_side(float(x), side) for s in self.sets) - 1.0) > tol:
                    return False
        return True

    def to_dict(self) -> dict:
        return {"name": self.name, "universe": list(self.universe), "sets": [s.to_dict() for s in self.sets]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Variable":
        if not isinstance(d, Mapping):
            raise ParameterError(f"variable must be an object, got {d!r}")
        try:
            return cls(name=d["name"], universe=tuple(d["universe"]),
                       sets=tuple(MembershipFunction.from_dict(s) for s in d["sets"]))
        except KeyError as exc:
            raise ParameterError(f"variable is missing the key {exc.args[0]!r}") from None
        except TypeError as exc:
            raise ParameterError(f"variable: {exc}") from None


def min_segments(mfs: Sequence[MembershipFunction], lo: float, hi: float) -> np.ndarray:
    """The pointwise minimum of MFs on ``[lo, hi]`` as linear segments.

    Parameters
    ----------
    mfs : sequence of MembershipFunction
        One or more MFs (one MF gives the MF itself).
    lo, hi : float
        The interval.

    Returns
    -------
    ndarray, shape (S, 4)
        Rows ``(x0, x1, h0, h1)`` with ``x0 < x1``: on the open interval
        ``(x0, x1)`` the minimum is linear from ``h0`` to ``h1`` (one-sided
        limits). The rows tile ``[lo, hi]``; vertical edges fall on row ends.
    """
    pts = {float(lo), float(hi)}
    for m in mfs:
        for p in m.trapezoid:
            if lo < p < hi:
                pts.add(float(p))
    xs = sorted(pts)
    out: list[tuple[float, float, float, float]] = []
    for x0, x1 in zip(xs[:-1], xs[1:]):
        f0 = [m._value_side(x0, +1) for m in mfs]
        f1 = [m._value_side(x1, -1) for m in mfs]
        # Inside (x0, x1) every MF is linear; the minimum can only kink where
        # two of them cross.
        cuts = {x0, x1}
        for i in range(len(mfs)):
            for j in range(i + 1, len(mfs)):
                d0 = f0[i] - f0[j]
                d1 = f1[i] - f1[j]
                if d0 * d1 < 0.0:
                    cuts.add(x0 + (x1 - x0) * d0 / (d0 - d1))
        cs = sorted(cuts)
        for c0, c1 in zip(cs[:-1], cs[1:]):
            if c1 <= c0:
                continue
            t0 = (c0 - x0) / (x1 - x0)
            t1 = (c1 - x0) / (x1 - x0)
            h0 = min(a + t0 * (b - a) for a, b in zip(f0, f1))
            h1 = min(a + t1 * (b - a) for a, b in zip(f0, f1))
            out.append((c0, c1, max(h0, 0.0), max(h1, 0.0)))
    return np.array(out, dtype=float).reshape(-1, 4)
