"""Contact laws: the stiffness of every bonded contact.

The linear law ``K_ij = Kn n_i n_j + Ks (delta_ij - n_i n_j)`` (eqn 3) with ``Kn`` and ``Ks``
scalars or one value per contact (radius-dependent or Hertz-Mindlin tangent stiffnesses).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError, PhysicalRangeWarning
from .packing import Packing


def _stiffness(name: str, value: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=float)
    if arr.ndim > 1:
        raise ParameterError(f"{name} must be a scalar or one value per contact")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"{name} must be finite, got {arr.ravel()[:5].tolist()}")
    if np.any(arr < 0):
        raise ParameterError(f"{name} must be non-negative, got {float(arr.min())}")
    return arr


@dataclass(frozen=True, eq=False)
class LinearContactLaw:
    """Linear normal/tangential springs at every contact (eqn 3).

    Parameters
    ----------
    kn : float or (M,) array_like
        Normal stiffness (force / length), > 0.
    ks : float or (M,) array_like
        Tangential stiffness (force / length), >= 0. ``Ks/Kn > 1`` is outside what
        Hertz-Mindlin contacts give and is flagged with a :class:`PhysicalRangeWarning`.
    unit : str
        Unit of the stiffnesses (attribute only). In 2D the moduli come out in this unit; in
        3D in this unit divided by the packing's length unit.

    Examples
    --------
    >>> law = LinearContactLaw.from_ratio(1750.0, 0.1)
    >>> float(law.ks)
    175.0
    """

    kn: NDArray[np.float64]
    ks: NDArray[np.float64]
    unit: str = "N/m"

    def __post_init__(self) -> None:
        kn = _stiffness("kn", self.kn)
        ks = _stiffness("ks", self.ks)
        if np.any(kn <= 0):
            raise ParameterError(f"kn must be positive, got {float(kn.min())}")
        object.__setattr__(self, "kn", kn)
        object.__setattr__(self, "ks", ks)

    @classmethod
    def from_ratio(cls, kn: ArrayLike, ks_kn: ArrayLike, unit: str = "N/m") -> LinearContactLaw:
        """Law from ``Kn`` and the ratio ``Ks/Kn``."""
        ratio = _stiffness("ks_kn", ks_kn)
        return cls(kn=np.asarray(kn, float), ks=np.asarray(kn, float) * ratio, unit=unit)

    @property
    def ks_kn(self) -> NDArray[np.float64]:
        """The ratio ``Ks/Kn`` (scalar or per contact)."""
        return self.ks / self.kn

    @property
    def outside_physical_range(self) -> bool:
        """Whether some ``Ks/Kn > 1`` (Hertz-Mindlin gives ``2(1-nu)/(2-nu) <= 1``)."""
        return bool(np.any(self.ks > self.kn))

    @property
    def frictionless(self) -> bool:
        """Whether ``Ks = 0`` at every contact (the rotational DOFs then carry nothing)."""
        return bool(np.all(self.ks == 0))

    def per_contact(self, packing: Packing) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(kn, ks)`` as (M,) arrays for ``packing``; warns when ``Ks/Kn > 1``."""
        m = packing.n_contacts
        out = []
        for name, v in (("kn", self.kn), ("ks", self.ks)):
            if v.ndim == 1 and v.shape[0] != m:
                raise ParameterError(f"{name} has {v.shape[0]} values for {m} contacts")
            out.append(np.broadcast_to(v, (m,)).astype(float))
        if self.outside_physical_range:
            warnings.warn(
                f"Ks/Kn up to {float(np.max(self.ks_kn)):.3g} > 1 is outside the range of "
                "Hertz-Mindlin contacts; results are flagged",
                PhysicalRangeWarning,
                stacklevel=3,
            )
        return out[0], out[1]

    def tensors(self, packing: Packing) -> NDArray[np.float64]:
        """(M, d, d) contact stiffness tensors ``Kn n n + Ks (I - n n)``."""
        kn, ks = self.per_contact(packing)
        return contact_stiffness_tensors(packing.normals, kn, ks)


def contact_stiffness_tensors(
    normals: NDArray[np.float64], kn: ArrayLike, ks: ArrayLike
) -> NDArray[np.float64]:
    """(M, d, d) tensors ``Kn n n + Ks (I - n n)`` of unit ``normals`` (M, d), eqn 3.

    ``kn``, ``ks`` are (M,) arrays (or scalars), force / length.

    Examples
    --------
    >>> contact_stiffness_tensors(np.array([[1.0, 0.0]]), 2.0, 0.5)[0].tolist()
    [[2.0, 0.0], [0.0, 0.5]]
    """
    n = np.asarray(normals, dtype=float)
    kn = np.broadcast_to(np.asarray(kn, dtype=float), n.shape[:1])
    ks = np.broadcast_to(np.asarray(ks, dtype=float), n.shape[:1])
    nn = n[:, :, None] * n[:, None, :]
    eye = np.eye(n.shape[1])[None]
    return kn[:, None, None] * nn + ks[:, None, None] * (eye - nn)
