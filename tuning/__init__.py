"""twsbr.tuning: auto-tuning of the PID-like fuzzy controller on the identified models.

Public API::

    FlcTuner(...).fit(model) -> TuneResult      the estimator (tuning/tuner.py)
    load_model(path), TuningModel               the identified model as the tuner needs it
    compare(result, model) -> Comparison        baselines vs the tuned FLC, 30 s runs
    write_report(path, result, comparison, model)
    parse_scenarios, parse_robust, build_ensemble, CostSpec, SearchPlan

See docs/tuning.md.
"""

from twsbr.tuning.compare import Comparison, compare
from twsbr.tuning.cost import CostSpec
from twsbr.tuning.ensemble import Ensemble, RobustSpec, build_ensemble, parse_robust
from twsbr.tuning.modelfile import TuningModel, load_model, save_model
from twsbr.tuning.report import write_report
from twsbr.tuning.scenarios import Scenario, parse_scenarios
from twsbr.tuning.results import StageResult, TuneResult
from twsbr.tuning.tuner import FlcTuner, SearchPlan

__all__ = [
    "Comparison",
    "CostSpec",
    "Ensemble",
    "FlcTuner",
    "RobustSpec",
    "Scenario",
    "SearchPlan",
    "StageResult",
    "TuneResult",
    "TuningModel",
    "build_ensemble",
    "compare",
    "load_model",
    "parse_robust",
    "parse_scenarios",
    "save_model",
    "write_report",
]
