"""Contact laws: the stiffness of every bonded contact.

The linear law ``K_ij = Kn n_i n_j + Ks (delta_ij - n_i n_j)`` (eqn 3) with ``Kn`` and ``Ks``
scalars or one value per contact (radius-dependent or Hertz-Mindlin tangent stiffnesses), and
the Hertz-Mindlin law, which builds such per-contact arrays from the grains' material and the
packing's overlaps.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import GranmodWarning, ParameterError, PhysicalRangeWarning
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
    force : (M,) array_like, optional
        Compressive normal force of every contact in the reference state (> 0 in
        compression; ``unit`` times the length unit), the prestress that the discrete
        method's ``prestress`` option turns into geometric stiffness (docs/theory.md §4.6).
        None (default): no force recorded, the paper's unstressed springs.
        :meth:`HertzMindlinLaw.apply` records the Hertz forces.

    Examples
    --------
    >>> law = LinearContactLaw.from_ratio(1750.0, 0.1)
    >>> float(law.ks)
    175.0
    """

    kn: NDArray[np.float64]
    ks: NDArray[np.float64]
    unit: str = "N/m"
    force: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        kn = _stiffness("kn", self.kn)
        ks = _stiffness("ks", self.ks)
        if np.any(kn <= 0):
            raise ParameterError(f"kn must be positive, got {float(kn.min())}")
        object.__setattr__(self, "kn", kn)
        object.__setattr__(self, "ks", ks)
        if self.force is not None:
            f = np.asarray(self.force, dtype=float)
            if f.ndim != 1:
                raise ParameterError(f"force must be one value per contact, got shape {f.shape}")
            if not np.all(np.isfinite(f)):
                bad = int(np.flatnonzero(~np.isfinite(f))[0])
                raise ParameterError(f"force of contact {bad} is {f[bad]!r}: must be finite")
            object.__setattr__(self, "force", f)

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

    def contact_forces(self, packing: Packing) -> NDArray[np.float64]:
        """(M,) compressive normal forces of ``packing``'s contacts (the prestress).

        Raises
        ------
        ParameterError
            When the law records no force, or not one per contact.
        """
        if self.force is None:
            raise ParameterError(
                "prestress needs the contact forces: law 'hertz-mindlin' records them "
                "(compute_moduli(..., law='hertz-mindlin') or LinearContactLaw(..., force=...))"
            )
        if self.force.shape[0] != packing.n_contacts:
            raise ParameterError(
                f"force has {self.force.shape[0]} values for {packing.n_contacts} contacts"
            )
        return self.force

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
    # Ks I + (Kn - Ks) n n: one (M, d, d) temporary
    out = n[:, :, None] * ((kn - ks)[:, None] * n)[:, None, :]
    idx = np.arange(n.shape[1])
    out[:, idx, idx] += ks[:, None]
    return out


# ------------------------------------------------------------------ Hertz-Mindlin
#: Largest accepted overlap relative to the reduced radius, ``delta / R*``: Hertz's theory
#: assumes contact radii small against the grains (``a / R* = sqrt(delta / R*)``).
MAX_HERTZ_OVERLAP = 0.1


def hertz_moduli(young: float, poisson: float) -> tuple[float, float]:
    """Effective moduli ``(E*, G*)`` of a contact between two grains of one material.

    ``E* = E / (2 (1 - nu^2))`` and ``G* = E / (4 (2 - nu) (1 + nu))`` (Johnson, *Contact
    Mechanics*, eqns 4.22 and 7.23 with equal materials).

    Parameters
    ----------
    young : float
        Young's modulus ``E`` of the grains (> 0), stress unit.
    poisson : float
        Poisson's ratio ``nu`` in (-1, 0.5).

    Examples
    --------
    >>> hertz_moduli(2.0, 0.0)
    (1.0, 0.25)
    """
    try:
        e, nu = float(young), float(poisson)
    except (TypeError, ValueError):
        raise ParameterError(
            f"young and poisson must be numbers, got {young!r}, {poisson!r}"
        ) from None
    if not (np.isfinite(e) and e > 0):
        raise ParameterError(f"young must be a positive finite modulus, got {young!r}")
    if not (np.isfinite(nu) and -1.0 < nu < 0.5):
        raise ParameterError(f"poisson must lie in (-1, 0.5), got {poisson!r}")
    return e / (2.0 * (1.0 - nu * nu)), e / (4.0 * (2.0 - nu) * (1.0 + nu))


def reduced_radii(radii_a: ArrayLike, radii_b: ArrayLike) -> NDArray[np.float64]:
    """``R* = R_a R_b / (R_a + R_b)`` per contact."""
    ra, rb = np.asarray(radii_a, dtype=float), np.asarray(radii_b, dtype=float)
    return ra * rb / (ra + rb)


def hertz_normal_force(overlap: ArrayLike, rstar: ArrayLike, estar: float) -> NDArray[np.float64]:
    """Hertz normal force ``F = (4/3) E* sqrt(R*) delta^(3/2)`` (zero where ``delta <= 0``).

    Its energy is :func:`hertz_energy`, its tangent ``dF/d delta = 2 E* sqrt(R* delta)``.
    Units: ``estar`` times length squared.
    """
    dl = np.maximum(np.asarray(overlap, dtype=float), 0.0)
    return 4.0 / 3.0 * estar * np.sqrt(np.asarray(rstar, dtype=float)) * dl * np.sqrt(dl)


def hertz_energy(overlap: ArrayLike, rstar: ArrayLike, estar: float) -> NDArray[np.float64]:
    """Hertz pair energy ``V = (8/15) E* sqrt(R*) delta^(5/2)`` (zero where ``delta <= 0``)."""
    dl = np.maximum(np.asarray(overlap, dtype=float), 0.0)
    return 8.0 / 15.0 * estar * np.sqrt(np.asarray(rstar, dtype=float)) * dl**2 * np.sqrt(dl)


@dataclass(frozen=True, eq=False)
class HertzMindlinLaw:
    """Hertz-Mindlin tangent stiffnesses from the grains' material and the overlaps.

    For a contact of overlap ``delta = R_a + R_b - |l| > 0`` and reduced radius
    ``R* = R_a R_b / (R_a + R_b)``, the contact radius is ``a = sqrt(R* delta)`` and

    ``Kn = 2 E* a`` (the tangent ``dF/d delta`` of the Hertz force), ``Ks = 8 G* a``
    (Mindlin, no slip), so ``Ks/Kn = 2 (1 - nu) / (2 - nu)`` at every contact.

    Only overlapping pairs are Hertzian contacts: a bonded pair with ``delta <= 0`` (a gap,
    or just touching) carries no Hertz stiffness, and :meth:`apply` removes it from the
    contact list (with a :class:`GranmodWarning` giving the count), so that its particles may
    become rattlers. Disks (2D) take the same formulas by the usual DEM convention (LAMMPS
    and LIGGGHTS granular pair styles with ``dimension 2``): they are spheres whose centres
    lie in a plane, so ``Kn`` is a force per length and 2D moduli are in ``E`` times length
    (the 2D stress is a force per length).

    Parameters
    ----------
    young : float
        Young's modulus ``E`` of the grains (> 0).
    poisson : float
        Poisson's ratio ``nu`` in (-1, 0.5).
    unit : str
        Unit of ``young`` (attribute only); stiffnesses are in ``unit*length_unit``.

    Examples
    --------
    >>> law = HertzMindlinLaw(70e3, 0.2, unit="MPa")
    >>> round(law.ks_kn, 4)
    0.8889
    """

    young: float
    poisson: float
    unit: str = "MPa"

    def __post_init__(self) -> None:
        hertz_moduli(self.young, self.poisson)  # validates
        object.__setattr__(self, "young", float(self.young))
        object.__setattr__(self, "poisson", float(self.poisson))

    @property
    def estar(self) -> float:
        """Contact modulus ``E* = E / (2 (1 - nu^2))``."""
        return hertz_moduli(self.young, self.poisson)[0]

    @property
    def gstar(self) -> float:
        """Contact shear modulus ``G* = E / (4 (2 - nu) (1 + nu))``."""
        return hertz_moduli(self.young, self.poisson)[1]

    @property
    def ks_kn(self) -> float:
        """``Ks/Kn = 4 G* / E* = 2 (1 - nu) / (2 - nu)``."""
        return 4.0 * self.gstar / self.estar

    def overlaps(self, packing: Packing) -> NDArray[np.float64]:
        """(M,) overlaps ``delta = R_a + R_b - |l|`` (negative: a gap) of ``packing``."""
        return -packing.gaps

    @staticmethod
    def rstar(packing: Packing) -> NDArray[np.float64]:
        """(M,) reduced radii ``R*`` of the contacts."""
        r = packing.radii
        return reduced_radii(r[packing.contacts[:, 0]], r[packing.contacts[:, 1]])

    def contact_stiffnesses(
        self, overlap: ArrayLike, rstar: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(Kn, Ks) = (2 E* a, 8 G* a)``, ``a = sqrt(R* delta)``, of given overlaps.

        Raises
        ------
        ParameterError
            Naming the contact and the value, for an overlap that is negative, not finite or
            above ``0.1 R*`` (outside Hertz's small-contact theory).
        """
        delta = np.asarray(overlap, dtype=float)
        rs = np.broadcast_to(np.asarray(rstar, dtype=float), delta.shape)
        with np.errstate(invalid="ignore", divide="ignore"):
            rel = delta / rs
        bad = ~(delta >= 0) | ~(rs > 0)
        if bad.any():
            c = int(np.flatnonzero(bad)[0])
            raise ParameterError(
                f"overlap of contact {c} is {float(delta[c])!r} (R* = {float(rs[c])!r}): "
                "Hertz-Mindlin needs "
                "non-negative overlaps and positive radii"
            )
        if np.any(rel > MAX_HERTZ_OVERLAP):
            c = int(np.argmax(rel))
            raise ParameterError(
                f"overlap of contact {c} is {delta[c]:.6g} = {rel[c]:.4g} R*, above "
                f"{MAX_HERTZ_OVERLAP} R*: outside Hertz's small-contact theory (lengths in the "
                "wrong unit, or not a packing of elastic grains?)"
            )
        a = np.sqrt(rs * delta)
        return 2.0 * self.estar * a, 8.0 * self.gstar * a

    def stiffnesses(self, packing: Packing) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(M,) ``(Kn, Ks)`` of every contact of ``packing``; zero where ``delta <= 0``."""
        delta = self.overlaps(packing)
        return self.contact_stiffnesses(np.maximum(delta, 0.0), self.rstar(packing))

    def normal_forces(self, packing: Packing) -> NDArray[np.float64]:
        """(M,) compressive Hertz normal forces (> 0 in compression)."""
        self.stiffnesses(packing)  # validates the overlaps
        return hertz_normal_force(self.overlaps(packing), self.rstar(packing), self.estar)

    def mean_stress(self, packing: Packing) -> float:
        """Mean stress ``P = (1/(d V)) sum_c F_c |l_c|`` of the Hertz forces (compression > 0).

        In ``unit`` (3D) or ``unit*length_unit`` (2D, force per length).
        """
        return float(
            np.sum(self.normal_forces(packing) * packing.distances)
            / (packing.dim * packing.volume)
        )

    def apply(self, packing: Packing) -> tuple[Packing, LinearContactLaw]:
        """The Hertzian contacts of ``packing`` and their linear law.

        Returns the packing restricted to its overlapping contacts (``delta > 0``) and a
        :class:`LinearContactLaw` with one ``(Kn, Ks)`` per remaining contact, in
        ``unit*length_unit``, and its Hertz normal force (``force``, the prestress of the
        discrete method's ``prestress`` option). Non-overlapping bonded pairs are dropped with a
        :class:`GranmodWarning`.

        Raises
        ------
        ParameterError
            When an overlap exceeds ``0.1 R*`` or no contact overlaps.
        """
        kn, ks = self.stiffnesses(packing)
        keep = kn > 0
        n_drop = int(np.count_nonzero(~keep))
        if not keep.any():
            raise ParameterError(
                f"contacts: none of the {packing.n_contacts} contacts overlaps, so none has a "
                "Hertz-Mindlin stiffness (law hertz-mindlin needs a packing of grains pressed "
                "together, e.g. 'granmod pack --pressure')"
            )
        if n_drop:
            warnings.warn(
                f"{n_drop} of {packing.n_contacts} bonded contacts do not overlap and carry no "
                "Hertz-Mindlin stiffness; they are removed from the contact network",
                GranmodWarning,
                stacklevel=2,
            )
            attrs = dict(packing.attrs) | {"hertz_removed_contacts": n_drop}
            packing = packing.with_contacts(
                packing.contacts[keep], packing.shifts[keep], attrs=attrs
            )
        force = hertz_normal_force(self.overlaps(packing), self.rstar(packing), self.estar)
        law = LinearContactLaw(
            kn=kn[keep], ks=ks[keep], unit=f"{self.unit}*{packing.length_unit}", force=force
        )
        return packing, law

    def as_attrs(self) -> dict[str, Any]:
        """The law and material as packing/result attributes (see :func:`law_from_attrs`)."""
        return {
            "contact_law": "hertz-mindlin",
            "young": self.young,
            "poisson": self.poisson,
            "young_unit": self.unit,
        }


def law_from_attrs(attrs: Mapping[str, Any]) -> HertzMindlinLaw | None:
    """The Hertz-Mindlin law a packing file records (``contact_law`` attrs), else None."""
    if attrs.get("contact_law") != "hertz-mindlin":
        return None
    try:
        return HertzMindlinLaw(
            float(attrs["young"]), float(attrs["poisson"]), str(attrs.get("young_unit", "MPa"))
        )
    except KeyError as exc:
        raise ParameterError(
            f"packing attrs: contact_law 'hertz-mindlin' without {exc.args[0]!r}"
        ) from None
