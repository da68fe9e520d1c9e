"""twsbr.fuzzy: the PID-like fuzzy controller, its lookup-table compiler and the bit-exact fixed-point model.

- :mod:`~twsbr.fuzzy.sets`, :mod:`~twsbr.fuzzy.fis` -- membership functions, variables, the FIS;
- :mod:`~twsbr.fuzzy.inference` -- exact, vectorized evaluation;
- :mod:`~twsbr.fuzzy.description` -- the controller description (FIS + gains + paths), controller files;
- :mod:`~twsbr.fuzzy.presets` -- partitions, rule tables, presets (``paper``, ``pd7x7``, ``sugeno7x7``);
- :mod:`~twsbr.fuzzy.fis_format` -- MATLAB ``.fis`` read/write;
- :mod:`~twsbr.fuzzy.skfuzzy_export` -- scikit-fuzzy ``ControlSystem`` export.
"""

from twsbr.fuzzy.description import ControllerDescription, SpeedPath, load_controller, save_controller
from twsbr.fuzzy.fis import FIS, Rule, SugenoOutput
from twsbr.fuzzy.inference import Evaluator
from twsbr.fuzzy.presets import PRESETS, diagonal_table, preset, symmetric_partition
from twsbr.fuzzy.sets import MembershipFunction, Variable

__all__ = [
    "FIS",
    "PRESETS",
    "ControllerDescription",
    "Evaluator",
    "MembershipFunction",
    "Rule",
    "SpeedPath",
    "SugenoOutput",
    "Variable",
    "diagonal_table",
    "load_controller",
    "preset",
    "save_controller",
    "symmetric_partition",
]
