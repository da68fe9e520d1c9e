"""The experiments' tuning model of a bundled dataset, identified as ``tests/test_tuning_targets.py`` does it."""

from __future__ import annotations

from twsbr.datasets import bundled
from twsbr.plant.params import load_robot
from twsbr.sysid.pipeline import identify
from twsbr.tuning import TuningModel

__all__ = ["identified_model"]


def identified_model(name: str) -> TuningModel:
    """Identify dataset ``name`` from its log; the user knows the masses and the wheel, the rest starts
    from the defaults."""
    df, _ = bundled.load(name)
    truth, _ = load_robot(bundled.robot_file(name))
    known = truth.replace(l=0.02, Jc=7.8e-4, Ku=2.5e-3, mu0=0.1, mu1=0.0107, dead=8.0, coulomb=0.002)
    return TuningModel.from_identification(identify(df, known=known), source=name)
