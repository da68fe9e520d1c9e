"""The two-input fuzzy inference system (FIS): variables, rules, methods.

A :class:`FIS` is the pure fuzzy part of the controller: two inputs (tilt
error ``e`` and change of error ``de``) on their universes, one output, a
rule base and the inference methods. Mamdani systems have output MFs;
zero-order Sugeno systems have output constants (:class:`SugenoOutput`).

>>> from twsbr.fuzzy.presets import pd7x7_fis
>>> fis = pd7x7_fis()
>>> fis.evaluate([0.0, 0.5], [0.0, 0.0])    # doctest: +SKIP
array([0. , 0.5])

Inference (see :mod:`twsbr.fuzzy.inference` for the exact evaluation):

- firing strength of a rule = AND (``min`` or ``prod``) of its antecedent
  degrees (or OR: ``max``/``probor``), times the rule weight;
- Mamdani: each output set is cut (``min``) or scaled (``prod``) by the
  largest firing strength of the rules that point at it, the cut sets are
  aggregated by ``max``, and the aggregate is defuzzified over the output
  universe (``centroid``, ``bisector`` or ``mom``);
- Sugeno: weighted average (``wtaver``) or weighted sum (``wtsum``) of the
  rule constants.

When no rule fires the output is the middle of the output universe (the
MATLAB convention).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, Mapping, Sequence

import numpy as np

from twsbr.errors import ParameterError
from twsbr.fuzzy.sets import Variable, min_segments

__all__ = ["Rule", "SugenoOutput", "FIS", "MAMDANI_DEFUZZ", "SUGENO_DEFUZZ"]

MAMDANI_DEFUZZ = ("centroid", "bisector", "mom")
SUGENO_DEFUZZ = ("wtaver", "wtsum")


@dataclass(frozen=True)
class Rule:
    """One rule ``IF e is E[i] AND de is D[j] THEN out is O[k]``.

    Parameters
    ----------
    inputs : tuple of (int or None)
        0-based set index for each input; ``None`` means "don't care".
    output : int
        0-based index of the output set (Mamdani) or constant (Sugeno).
    weight : float
        Rule weight in [0, 1], multiplies the firing strength.
    connective : {"and", "or"}
        How the antecedent degrees combine.
    negate : tuple of bool
        ``NOT`` on each antecedent (degree ``1 - mu``).
    """

    inputs: tuple[int | None, int | None]
    output: int
    weight: float = 1.0
    connective: str = "and"
    negate: tuple[bool, bool] = (False, False)

    def __post_init__(self) -> None:
        ins = tuple(self.inputs)
        if len(ins) != 2:
            raise ParameterError(f"rule needs 2 antecedents, got {len(ins)}")
        ins = tuple(None if i is None else _int(i, "rule antecedent index") for i in ins)
        if ins[0] is None and ins[1] is None:
            raise ParameterError("rule has no antecedent (both inputs are 'don't care')")
        object.__setattr__(self, "inputs", ins)
        object.__setattr__(self, "output", _int(self.output, "rule consequent index"))
        w = float(self.weight)
        if not 0.0 <= w <= 1.0:
            raise ParameterError(f"rule weight must be in [0, 1], got {w}")
        object.__setattr__(self, "weight", w)
        if self.connective not in ("and", "or"):
            raise ParameterError(f"rule connective must be 'and' or 'or', got {self.connective!r}")
        neg = tuple(bool(n) for n in self.negate)
        if len(neg) != 2:
            raise ParameterError("rule negate must have 2 entries")
        object.__setattr__(self, "negate", neg)

    def to_dict(self) -> dict:
        d: dict[str, Any] = {"if": list(self.inputs), "then": self.output}
        if self.weight != 1.0:
            d["weight"] = self.weight
        if self.connective != "and":
            d["connective"] = self.connective
        if any(self.negate):
            d["negate"] = list(self.negate)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Rule":
        if not isinstance(d, Mapping) or "if" not in d or "then" not in d:
            raise ParameterError(f"rule must be an object with 'if' and 'then', got {d!r}")
        return cls(inputs=tuple(d["if"]), output=d["then"], weight=d.get("weight", 1.0),
                   connective=d.get("connective", "and"), negate=tuple(d.get("negate", (False, False))))


def _int(v: Any, what: str) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) and not (isinstance(v, float) and v.is_integer()):
        raise ParameterError(f"{what} must be an integer, got {v!r}")
    return int(v)


@dataclass(frozen=True)
class SugenoOutput:
    """Output of a zero-order Sugeno FIS: named constants on a universe.

    Parameters
    ----------
    name : str
        Output variable name.
    universe : tuple of float
        ``(lo, hi)``; informative (the constants may lie anywhere), and the
        value returned when no rule fires is its middle.
    names : tuple of str
        Names of the constants.
    values : tuple of float
        The constants.
    """

    name: str
    universe: tuple[float, float]
    names: tuple[str, ...]
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        uni = tuple(float(u) for u in self.universe)
        if len(uni) != 2 or not np.all(np.isfinite(uni)) or not uni[0] < uni[1]:
            raise ParameterError(f"output {self.name!r}: universe must be [lo, hi] with lo < hi, got {list(uni)}")
        object.__setattr__(self, "universe", uni)
        vals = tuple(float(v) for v in self.values)
        names = tuple(str(n) for n in self.names)
        if not vals or len(vals) != len(names):
            raise ParameterError(f"output {self.name!r}: need as many constant names as values")
        if not np.all(np.isfinite(vals)):
            raise ParameterError(f"output {self.name!r}: constants must be finite")
        if len(set(names)) != len(names):
            raise ParameterError(f"output {self.name!r}: duplicate constant names")
        object.__setattr__(self, "values", vals)
        object.__setattr__(self, "names", names)

    @property
    def lo(self) -> float:
        return self.universe[0]

    @property
    def hi(self) -> float:
        return self.universe[1]

    def to_dict(self) -> dict:
        return {"name": self.name, "universe": list(self.universe),
                "constants": [{"name": n, "value": v} for n, v in zip(self.names, self.values)]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "SugenoOutput":
        try:
            consts = d["constants"]
            return cls(name=d["name"], universe=tuple(d["universe"]),
                       names=tuple(c["name"] for c in consts), values=tuple(c["value"] for c in consts))
        except (KeyError, TypeError) as exc:
            raise ParameterError(f"Sugeno output: malformed ({exc})") from None


@dataclass(frozen=True)
class FIS:
    """A two-input, one-output fuzzy inference system.

    Parameters
    ----------
    name : str
        System name.
    kind : {"mamdani", "sugeno"}
        Inference type.
    inputs : tuple of Variable
        ``(e, de)``.
    output : Variable or SugenoOutput
        Output MFs (Mamdani) or constants (Sugeno).
    rules : tuple of Rule
        The rule base.
    and_method : {"min", "prod"}
    or_method : {"max", "probor"}
    implication : {"min", "prod"}
        Mamdani only (ignored by Sugeno).
    aggregation : {"max"}
        Mamdani only.
    defuzz : str
        ``centroid``/``bisector``/``mom`` (Mamdani) or ``wtaver``/``wtsum`` (Sugeno).
    """

    name: str
    kind: str
    inputs: tuple[Variable, Variable]
    output: Variable | SugenoOutput
    rules: tuple[Rule, ...]
    and_method: str = "min"
    or_method: str = "max"
    implication: str = "min"
    aggregation: str = "max"
    defuzz: str = "centroid"

    def __post_init__(self) -> None:
        if self.kind not in ("mamdani", "sugeno"):
            raise ParameterError(f"FIS type must be 'mamdani' or 'sugeno', got {self.kind!r}")
        ins = tuple(self.inputs)
        if len(ins) != 2 or not all(isinstance(v, Variable) for v in ins):
            raise ParameterError("FIS needs exactly 2 input variables")
        object.__setattr__(self, "inputs", ins)
        if self.kind == "mamdani" and not isinstance(self.output, Variable):
            raise ParameterError("a Mamdani FIS needs an output variable with membership functions")
        if self.kind == "sugeno" and not isinstance(self.output, SugenoOutput):
            raise ParameterError("a Sugeno FIS needs an output of constants")
        for opt, allowed in (("and_method", ("min", "prod")), ("or_method", ("max", "probor")),
                             ("implication", ("min", "prod")), ("aggregation", ("max",))):
            if getattr(self, opt) not in allowed:
                raise ParameterError(f"{opt} must be one of {', '.join(allowed)}, got {getattr(self, opt)!r}")
        allowed = MAMDANI_DEFUZZ if self.kind == "mamdani" else SUGENO_DEFUZZ
        if self.defuzz not in allowed:
            raise ParameterError(f"defuzzification for {self.kind} must be one of {', '.join(allowed)}, "
                                 f"got {self.defuzz!r}")
        rules = tuple(self.rules)
        if not rules:
            raise ParameterError("FIS has no rules")
        n_out = len(self.output.sets) if isinstance(self.output, Variable) else len(self.output.values)
        for r_i, r in enumerate(rules):
            if not isinstance(r, Rule):
                raise ParameterError("rules must be Rule objects")
            for v, idx in zip(ins, r.inputs):
                if idx is not None and not 0 <= idx < len(v.sets):
                    raise ParameterError(f"rule {r_i + 1}: index {idx} out of range for input {v.name!r} "
                                         f"({len(v.sets)} sets, 0-based)")
            if not 0 <= r.output < n_out:
                raise ParameterError(f"rule {r_i + 1}: consequent index {r.output} out of range "
                                     f"({n_out} output {'sets' if self.kind == 'mamdani' else 'constants'})")
        object.__setattr__(self, "rules", rules)
        for v in ins:
            bad = v.uncovered_point()
            if bad is not None:
                raise ParameterError(f"input {v.name!r}: universe [{v.lo:g}, {v.hi:g}] not covered by its sets "
                                     f"(no membership at {bad:g})")
        if isinstance(self.output, Variable):
            for s in self.output.sets:
                seg = min_segments([s], self.output.lo, self.output.hi)
                area = float(np.sum((seg[:, 1] - seg[:, 0]) * (seg[:, 2] + seg[:, 3]) / 2))
                if area <= 0.0:
                    raise ParameterError(f"output set {s.name!r} has no area inside the output universe "
                                         f"[{self.output.lo:g}, {self.output.hi:g}]")

    # -- convenience ------------------------------------------------------
    @property
    def n_outputs(self) -> int:
        """Number of output sets (Mamdani) or constants (Sugeno)."""
        return len(self.output.sets) if isinstance(self.output, Variable) else len(self.output.values)

    @property
    def output_range(self) -> tuple[float, float]:
        """The output universe ``(lo, hi)``."""
        return tuple(self.output.universe)

    def rule_table(self) -> np.ndarray | None:
        """The consequent-index table ``(n_e, n_de)`` if the rules form a full grid.

        A full grid has exactly one plain AND rule of weight 1 for every pair
        of input sets. Returns None otherwise.
        """
        ne, nd = (len(v.sets) for v in self.inputs)
        table = -np.ones((ne, nd), dtype=int)
        for r in self.rules:
            i, j = r.inputs
            if i is None or j is None or r.weight != 1.0 or r.connective != "and" or any(r.negate):
                return None
            if table[i, j] >= 0:
                return None
            table[i, j] = r.output
        return table if np.all(table >= 0) else None

    @classmethod
    def from_table(cls, name: str, kind: str, inputs: Sequence[Variable], output: Variable | SugenoOutput,
                   table: Any, **methods: str) -> "FIS":
        """Build a FIS with one AND rule per cell of ``table[i, j]`` (consequent index)."""
        table = np.asarray(table)
        if table.ndim != 2:
            raise ParameterError("rule table must be 2-D")
        ne, nd = (len(v.sets) for v in inputs)
        if table.shape != (ne, nd):
            raise ParameterError(f"rule table shape {table.shape} does not match the inputs ({ne}, {nd})")
        rules = tuple(Rule(inputs=(i, j), output=int(table[i, j])) for i in range(ne) for j in range(nd))
        return cls(name=name, kind=kind, inputs=tuple(inputs), output=output, rules=rules, **methods)

    def replace(self, **changes: Any) -> "FIS":
        """A copy with some fields changed (validated)."""
        kw = {k: getattr(self, k) for k in ("name", "kind", "inputs", "output", "rules", "and_method",
                                            "or_method", "implication", "aggregation", "defuzz")}
        kw.update(changes)
        return FIS(**kw)

    # -- evaluation -------------------------------------------------------
    @cached_property
    def evaluator(self):
        """The compiled exact evaluator (:class:`twsbr.fuzzy.inference.Evaluator`)."""
        from twsbr.fuzzy.inference import Evaluator

        return Evaluator(self)

    def evaluate(self, e: Any, de: Any, **options: Any) -> np.ndarray:
        """Exact crisp output for inputs of any matching (broadcastable) shape.

        Parameters
        ----------
        e, de : array_like
            Inputs in the units of their universes (not clipped to them).
        **options
            Passed to :meth:`twsbr.fuzzy.inference.Evaluator.evaluate`
            (``workers``, ``chunk``).

        Returns
        -------
        ndarray
            Output, in the output universe's units, shape ``broadcast(e, de)``.
        """
        return self.evaluator.evaluate(e, de, **options)

    # -- serialisation ----------------------------------------------------
    def to_dict(self) -> dict:
        d = {"name": self.name, "type": self.kind,
             "inputs": [v.to_dict() for v in self.inputs],
             "output": self.output.to_dict(),
             "and_method": self.and_method, "or_method": self.or_method}
        if self.kind == "mamdani":
            d["implication"] = self.implication
            d["aggregation"] = self.aggregation
        d["defuzz"] = self.defuzz
        table = self.rule_table()
        if table is not None:
            d["rule_table"] = table.tolist()
        else:
            d["rules"] = [r.to_dict() for r in self.rules]
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "FIS":
        if not isinstance(d, Mapping):
            raise ParameterError("FIS must be an object")
        try:
            kind = d["type"]
            inputs = tuple(Variable.from_dict(v) for v in d["inputs"])
            out = Variable.from_dict(d["output"]) if kind == "mamdani" else SugenoOutput.from_dict(d["output"])
            methods = {k: d[k] for k in ("and_method", "or_method", "implication", "aggregation", "defuzz")
                       if k in d}
            if "rule_table" in d:
                table = np.asarray(d["rule_table"])
                if table.dtype.kind not in "iu":
                    raise ParameterError("rule_table must hold integer consequent indices")
                return cls.from_table(d.get("name", "fis"), kind, inputs, out, table, **methods)
            rules = tuple(Rule.from_dict(r) for r in d["rules"])
        except KeyError as exc:
            raise ParameterError(f"FIS is missing the key {exc.args[0]!r}") from None
        except TypeError as exc:
            raise ParameterError(f"FIS: malformed ({exc})") from None
        return cls(name=d.get("name", "fis"), kind=kind, inputs=inputs, output=out, rules=rules, **methods)

