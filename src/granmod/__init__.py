"""granmod: micromechanics of bonded granular solids.

Effective elastic stiffness and heterogeneous cell fields of periodic packings of disks and
spheres, computed exactly (discrete network solve) and by the micromechanical estimates of
Misra & Chang (uniform strain, local fluctuation, self-consistent).
"""

from __future__ import annotations

from typing import Any

from ._version import __version__
from .errors import GranmodError, GranmodWarning


def __getattr__(name: str) -> Any:
    """Import ``granmod.Packing`` on first use.

    ``import granmod`` (and the command line's start-up) stays free of numpy, so that an
    interrupt during it is handled by the CLI.
    """
    if name == "Packing":
        from .packing import Packing

        return Packing
    raise AttributeError(f"module 'granmod' has no attribute {name!r}")


__all__ = ["GranmodError", "GranmodWarning", "Packing", "__version__"]
