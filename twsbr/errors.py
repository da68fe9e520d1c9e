"""Domain exceptions shared by every part of twsbr.

Each subclasses a built-in exception so that generic handlers keep working,
and the command line turns each into a one-line message and a non-zero exit.
"""

__all__ = [
    "TwsbrError",
    "FileFormatError",
    "LogFormatError",
    "ParameterError",
    "IdentificationError",
    "ToolchainError",
]


class TwsbrError(Exception):
    """Base class of the errors twsbr raises on bad input or a failed step."""


class FileFormatError(TwsbrError, ValueError):
    """A file is not of the kind expected, is corrupt, or is from a newer version."""


class LogFormatError(FileFormatError):
    """A log cannot be read or mapped to the canonical log table."""


class ParameterError(TwsbrError, ValueError):
    """A parameter, option or description is invalid."""


class IdentificationError(TwsbrError, ValueError):
    """The data cannot support the identification asked for."""


class ToolchainError(TwsbrError, RuntimeError):
    """An external tool (avr-gcc, simavr, ...) is missing or failed."""
