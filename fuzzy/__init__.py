"""twsbr.fuzzy: the PID-like fuzzy controller, its lookup-table compiler and the bit-exact fixed-point model.

- :mod:`~twsbr.fuzzy.sets`, :mod:`~twsbr.fuzzy.fis` -- membership functions, variables, the FIS;
- :mod:`~twsbr.fuzzy.inference` -- exact, vectorized evaluation;
- :mod:`~twsbr.fuzzy.description` -- the controller description (FIS + gains + paths), controller files;
- :mod:`~twsbr.fuzzy.presets` -- partitions, rule tables, presets (``paper``, ``pd7x7``, ``sugeno7x7``);
- :mod:`~twsbr.fuzzy.params` -- the parameter vector for tuning;
- :mod:`~twsbr.fuzzy.fis_format` -- MATLAB ``.fis`` read/write;
- :mod:`~twsbr.fuzzy.skfuzzy_export` -- scikit-fuzzy ``ControlSystem`` export;
- :mod:`~twsbr.fuzzy.lut_table`, :mod:`~twsbr.fuzzy.lut_grid`, :mod:`~twsbr.fuzzy.lut` -- the lookup table and its compiler;
- :mod:`~twsbr.fuzzy.fixed_point` -- LSBs, ``lut.json``, the bit-exact core (docs/fixed_point.md);
- :mod:`~twsbr.fuzzy.controllers` -- :class:`FuzzyController` and :class:`LutController` for the simulator;
- :mod:`~twsbr.fuzzy.plot` -- figures.

See docs/fuzzy.md.
"""

from twsbr.fuzzy.controllers import FuzzyController, LutController
from twsbr.fuzzy.description import ControllerDescription, SpeedPath, load_controller, save_controller
from twsbr.fuzzy.fis import FIS, Rule, SugenoOutput
from twsbr.fuzzy.fis_format import read_fis, write_fis
from twsbr.fuzzy.fixed_point import (
    OMEGA_LSB_RAD_S,
    SPEED_LSB_M_S,
    THETA_LSB_RAD,
    FixedPointCore,
    FixedPointProgram,
    load_program,
    reference_vectors,
    save_program,
)
from twsbr.fuzzy.inference import Evaluator
from twsbr.fuzzy.lut import LutReport, compile_lut
from twsbr.fuzzy.lut_table import Lut
from twsbr.fuzzy.params import ParameterSpace
from twsbr.fuzzy.presets import PRESETS, diagonal_table, preset, symmetric_partition
from twsbr.fuzzy.sets import MembershipFunction, Variable

__all__ = [
    "FIS",
    "OMEGA_LSB_RAD_S",
    "PRESETS",
    "SPEED_LSB_M_S",
    "THETA_LSB_RAD",
    "ControllerDescription",
    "Evaluator",
    "FixedPointCore",
    "FixedPointProgram",
    "FuzzyController",
    "Lut",
    "LutController",
    "LutReport",
    "MembershipFunction",
    "ParameterSpace",
    "Rule",
    "SpeedPath",
    "SugenoOutput",
    "Variable",
    "compile_lut",
    "diagonal_table",
    "load_controller",
    "load_program",
    "preset",
    "read_fis",
    "reference_vectors",
    "save_controller",
    "save_program",
    "symmetric_partition",
    "write_fis",
]
