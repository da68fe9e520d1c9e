"""twsbr: a toolkit for two-wheeled self-balancing robots.

The workflow is ``log -> identify -> tune -> firmware``; each step is a
subpackage and a ``twsbr`` command:

- :mod:`twsbr.plant`    -- the one robot model (parameters, equations of
  motion, sensors, actuator) and the batch closed-loop simulator;
- :mod:`twsbr.datasets` -- the serial protocol, the logger, log tables and
  the bundled example logs;
- :mod:`twsbr.sysid`    -- identification from closed-loop logs;
- :mod:`twsbr.fuzzy`    -- the fuzzy controller, its lookup-table compiler and
  the bit-exact fixed-point reference;
- :mod:`twsbr.tuning`   -- auto-tuning of the fuzzy controller;
- :mod:`twsbr.firmware` -- Arduino UNO firmware generation and verification;
- :mod:`twsbr.cli`      -- the ``twsbr`` command.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
