"""granmod: micromechanics of bonded granular solids.

Effective elastic stiffness and heterogeneous cell fields of periodic packings of disks and
spheres, computed exactly (discrete network solve) and by the micromechanical estimates of
Misra & Chang (uniform strain, local fluctuation, self-consistent).
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from .errors import GranmodError, GranmodWarning
from .packing import Packing

try:
    __version__ = version("granmod")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

__all__ = ["GranmodError", "GranmodWarning", "Packing", "__version__"]
