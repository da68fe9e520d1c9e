"""What the tuner returns: the frozen results of :meth:`twsbr.tuning.FlcTuner.fit` and ``fit_pd``."""

from __future__ import annotations

from dataclasses import dataclass, field

from twsbr.fuzzy.description import ControllerDescription
from twsbr.fuzzy.fixed_point import FixedPointProgram
from twsbr.tuning.cost import CostSpec
from twsbr.tuning.ensemble import Ensemble
from twsbr.tuning.optimizers import Generation
from twsbr.tuning.plan import SearchPlan
from twsbr.tuning.scenarios import Scenario

__all__ = ["StageResult", "TuneResult"]


@dataclass(frozen=True)
class StageResult:
    """Outcome of one search stage (``pd`` or ``flc``).

    Attributes
    ----------
    name : str
    x : tuple of float
        Best point (unit box).
    cost : float
        Its reported cost (:mod:`twsbr.tuning.verify`): the search-horizon
        ensemble cost and the nominal plant's 30 s settle term on held-out
        sensor noise, plus the hard constraints over 30 s runs;
        ``cost = search_cost + verify_constraint + w_band * verify_band``.
    parameters : dict
        Named parameters of the best point.
    evaluations : int
    history : tuple of Generation
    search_cost : float
        The held-out mean of the ensemble cost over the search horizon.
    verify_band : float
        The held-out mean of the nominal plant's settle term over the
        verification horizon, from the 0.1 rad target tilt.
    verify_constraint : float
        The hard constraints' penalties over the verification horizon, on the
        search's noise (0: every robot of the ensemble stays up within the
        saturation bound).
    arithmetic : str
        How ``cost`` was scored: ``"fixed"`` (the firmware's fixed-point table
        arithmetic on the compiled table) or ``"float"`` (the PD's own float
        controller).
    fixed_cost : float
        PD only: the same cost of the PD's exact FLC equivalent
        (:func:`twsbr.tuning.pdequiv.pd_equivalent`), compiled and run in the
        firmware's fixed-point arithmetic like the tuned FLC (NaN if not scored).
    tuning_cost : float
        The search's own score of the point (its noise realisation, search
        horizon; optimistic: the point was chosen on it).
    """

    name: str
    x: tuple
    cost: float
    parameters: dict
    evaluations: int
    history: tuple = ()
    search_cost: float = float("nan")
    verify_band: float = float("nan")
    verify_constraint: float = float("nan")
    arithmetic: str = "float"
    fixed_cost: float = float("nan")
    tuning_cost: float = float("nan")

    def to_dict(self) -> dict:
        return {"name": self.name, "x": list(self.x), "cost": self.cost, "parameters": self.parameters,
                "evaluations": self.evaluations, "history": [g.to_dict() for g in self.history],
                "search_cost": self.search_cost, "verify_band": self.verify_band,
                "verify_constraint": self.verify_constraint, "arithmetic": self.arithmetic,
                "fixed_cost": self.fixed_cost, "tuning_cost": self.tuning_cost}

    @classmethod
    def from_dict(cls, d: dict) -> "StageResult":
        return cls(name=d["name"], x=tuple(d["x"]), cost=float(d["cost"]), parameters=dict(d["parameters"]),
                   evaluations=int(d["evaluations"]),
                   history=tuple(Generation.from_dict(g) for g in d.get("history", ())),
                   search_cost=float(d.get("search_cost", float("nan"))),
                   verify_band=float(d.get("verify_band", float("nan"))),
                   verify_constraint=_float(d.get("verify_constraint")),
                   arithmetic=str(d.get("arithmetic", "float")),
                   fixed_cost=_float(d.get("fixed_cost")), tuning_cost=_float(d.get("tuning_cost")))


@dataclass(frozen=True)
class TuneResult:
    """What :meth:`FlcTuner.fit` found.

    Attributes
    ----------
    controller : ControllerDescription
        The tuned fuzzy controller.
    cost : float
        Its reported cost (:mod:`twsbr.tuning.verify`) in the firmware's fixed-point
        arithmetic with the compiled table (``flc.search_cost + flc.verify_constraint
        + w_band * flc.verify_band``).
    start_cost : float
        The start controller's reported cost (fixed-point, candidate table).
    program : FixedPointProgram
        The firmware program (compiled table and integer constants).
    lut_report : dict
        The table compiler's report.
    pd : StageResult
        The best PD (same optimizer, cost, ensemble, scenarios): the global
        search's, refined for the PD part of the refinement, chosen on held-out
        noise; the FLC part started from it.
    flc : StageResult
    finalists : tuple of dict
        The finalists compiled, in the order tried (the PD equivalent last): their
        search-noise rank key, held-out candidate-table cost, and held-out
        compiled-table cost with its terms.
    ensemble : Ensemble
    scenarios : tuple of Scenario
    cost_spec : CostSpec
    plan : SearchPlan
    options : dict
        The tuner's options (JSON-ready).
    truncated : bool
        The safety deadline ended a search early (not reproducible).
    seconds : float
        Wall time (informative; not part of any output file).
    """

    controller: ControllerDescription
    cost: float
    start_cost: float
    program: FixedPointProgram
    lut_report: dict
    pd: StageResult
    flc: StageResult
    finalists: tuple
    ensemble: Ensemble
    scenarios: tuple
    cost_spec: CostSpec
    plan: SearchPlan
    options: dict
    truncated: bool = False
    seconds: float = field(default=0.0, compare=False)

    @property
    def history(self) -> tuple:
        """Convergence history of both stages (PD first)."""
        return tuple(self.pd.history) + tuple(self.flc.history)

    def to_dict(self) -> dict:
        return {
            "controller": self.controller.to_dict(), "cost": self.cost, "start_cost": self.start_cost,
            "program": self.program.to_dict(), "lut_report": self.lut_report,
            "pd": self.pd.to_dict(), "flc": self.flc.to_dict(),
            "finalists": list(self.finalists), "ensemble": self.ensemble.to_dict(),
            "scenarios": [s.to_dict() for s in self.scenarios], "cost_spec": self.cost_spec.to_dict(),
            "plan": self.plan.to_dict(), "options": self.options, "truncated": self.truncated,
            "seconds": self.seconds,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "TuneResult":
        return cls(
            controller=ControllerDescription.from_dict(d["controller"]), cost=float(d["cost"]),
            start_cost=float(d["start_cost"]), program=FixedPointProgram.from_dict(d["program"]),
            lut_report=dict(d["lut_report"]),
            pd=StageResult.from_dict(d["pd"]), flc=StageResult.from_dict(d["flc"]),
            finalists=tuple(d["finalists"]), ensemble=Ensemble.from_dict(d["ensemble"]),
            scenarios=tuple(Scenario.from_dict(s) for s in d["scenarios"]),
            cost_spec=CostSpec.from_dict(d["cost_spec"]), plan=SearchPlan.from_dict(d["plan"]),
            options=dict(d["options"]), truncated=bool(d.get("truncated", False)),
            seconds=float(d.get("seconds", 0.0)),
        )


def _float(v) -> float:
    """``v`` as a float; None (a non-finite value in JSON) as NaN."""
    return float("nan") if v is None else float(v)

