"""The small hierarchy of errors and warnings granmod raises.

Every error names the field (or file) and the offending value, so that the command line can
print it as one readable line.
"""

from __future__ import annotations


class GranmodError(Exception):
    """Base class of every error granmod raises on purpose."""


class PackingError(GranmodError, ValueError):
    """A packing (particles, cell or contacts) is invalid."""


class GenerationError(GranmodError, ValueError):
    """The packing generator cannot reach what was asked."""


class ReadError(GranmodError, ValueError):
    """A file (CSV or netCDF) is malformed or is not what granmod expects."""


class ParameterError(GranmodError, ValueError):
    """A parameter of a calculator or of the contact law is out of range."""


class ConvergenceError(GranmodError, RuntimeError):
    """An iterative solver did not reach its tolerance."""


class SolverError(GranmodError, RuntimeError):
    """A linear solve failed its residual check."""


class GranmodWarning(UserWarning):
    """Something was fixed or is doubtful; the result is still defined."""


class PhysicalRangeWarning(GranmodWarning):
    """A parameter is outside the physical range of the contact law (e.g. Ks/Kn > 1)."""


class MechanismWarning(GranmodWarning):
    """The contact network cannot carry a load case (floppy modes, zero modulus)."""
