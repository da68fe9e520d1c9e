"""The tuned controller as the firmware will run it: compiled table, fixed-point arithmetic.

:func:`compile_program` compiles a description's lookup table with the
compiler ``twsbr lut`` uses (:func:`twsbr.fuzzy.lut.compile_lut`, default
options: 1 % of full scale within 8 KB) and wraps it in the firmware's
integer constants (:class:`twsbr.fuzzy.fixed_point.FixedPointProgram`).
:func:`firmware_controller` runs programs in the closed loop with
:class:`twsbr.tuning.fixedbank.FixedFLCBank`, which is bit-exact with
:class:`twsbr.fuzzy.fixed_point.FixedPointCore`, the reference of the C code.
"""

from __future__ import annotations

from twsbr.fuzzy.fixed_point import FixedPointProgram
from twsbr.fuzzy.lut import compile_lut
from twsbr.tuning.fixedbank import FixedFLCBank

__all__ = ["compile_program", "firmware_controller", "LUT_OPTIONS"]

#: Options of the final table compile (those of ``twsbr lut``'s defaults).
LUT_OPTIONS = {"max_error": 0.01, "budget": 8192, "grid": "optimized"}


def compile_program(desc, **options) -> tuple[FixedPointProgram, dict]:
    """The firmware program of ``desc`` with the compiled table.

    Returns
    -------
    program : FixedPointProgram
    report : dict
        The compiler's report (:class:`twsbr.fuzzy.lut.LutReport` as a dict).
    """
    opts = {**LUT_OPTIONS, **options}
    lut, report = compile_lut(desc, **opts)
    return FixedPointProgram.from_description(desc, lut), report.to_dict()


def firmware_controller(programs) -> FixedFLCBank:
    """The bit-exact fixed-point controllers of ``programs`` on contiguous blocks of a batch."""
    return FixedFLCBank(list(programs))
