"""Effective medium theory of identical Hertz-Mindlin grains: Walton's closed forms.

The uniform-strain (``uniform``) estimate of identical spheres (disks) of diameter ``D``
with ``z`` contacts per grain, solid fraction ``phi`` and an isotropic fabric, every contact
carrying the same normal force, has closed forms (docs/theory.md §12; Walton 1987, *J.
Mech. Phys. Solids* 35, 213, for rough spheres; Digby 1981):

3D: ``K = z phi Kn / (3 pi D)``, ``G = z phi (2 Kn + 3 Ks) / (10 pi D)``;
2D: ``K = z phi Kn / (2 pi)``, ``G = z phi (Kn + Ks) / (4 pi)`` (area bulk modulus
``lambda + mu``; disks as spheres in a plane, the DEM convention of docs/pressure.md).

With Hertz's ``Kn = 2 E* sqrt(R* delta)``, ``R* = D/4``, and the force of every contact fixed
by the pressure (3D ``F = pi P D^2 / (z phi)``, 2D ``F = pi P D / (z phi)``):

3D: ``K = ((z phi E*)^2 P / (18 pi^2))^(1/3)``; 2D: ``K = (3 (z phi E*)^2 P D^2 /
(16 pi^2))^(1/3)``, and ``G / K = (3/10)(2 + 3 Ks/Kn)`` (3D, = ``3 (5 - 4 nu) / (5 (2 - nu))``
for Mindlin's no-slip ``Ks``) or ``(1 + Ks/Kn) / 2`` (2D). Hence ``K, G ~ P^(1/3)`` at fixed
``z`` and ``phi``.
"""

from __future__ import annotations

import math

from .errors import ParameterError
from .laws import hertz_moduli

__all__ = ["walton_moduli", "walton_moduli_of_stiffness"]


def _check(dim: int, z: float, phi: float) -> None:
    if dim not in (2, 3):
        raise ParameterError(f"dim must be 2 or 3, got {dim!r}")
    if not (math.isfinite(z) and z > 0):
        raise ParameterError(f"z must be a positive coordination number, got {z!r}")
    if not (math.isfinite(phi) and 0 < phi < 1):
        raise ParameterError(f"phi must be a solid fraction in (0, 1), got {phi!r}")


def walton_moduli_of_stiffness(
    dim: int, z: float, phi: float, kn: float, ks: float, diameter: float
) -> tuple[float, float]:
    """``(K, G)`` of the uniform strain over identical contacts ``(Kn, Ks)``, isotropic fabric.

    Parameters
    ----------
    dim : {2, 3}
    z : float
        Contacts per grain ``2 M / N``.
    phi : float
        Solid fraction.
    kn, ks : float
        Normal and tangential contact stiffness (force / length).
    diameter : float
        Grain diameter ``D`` = branch length (length unit).

    Returns
    -------
    (float, float)
        Bulk and shear moduli (3D: force / length^2; 2D: force / length).

    Examples
    --------
    >>> K, G = walton_moduli_of_stiffness(3, 6.0, 0.64, 1.0, 0.0, 1.0)
    >>> round(G / K, 12)
    0.6
    """
    _check(dim, z, phi)
    if dim == 3:
        return z * phi * kn / (3 * math.pi * diameter), z * phi * (2 * kn + 3 * ks) / (
            10 * math.pi * diameter
        )
    return z * phi * kn / (2 * math.pi), z * phi * (kn + ks) / (4 * math.pi)


def walton_moduli(
    dim: int,
    z: float,
    phi: float,
    pressure: float,
    young: float,
    poisson: float,
    diameter: float = 1.0,
    ks_kn: float | None = None,
) -> tuple[float, float]:
    """Walton's ``(K, G)`` of identical Hertz-Mindlin grains at pressure ``P``.

    Parameters
    ----------
    dim : {2, 3}
    z, phi : float
        Coordination number and solid fraction.
    pressure : float
        Mean stress ``P`` (3D: unit of ``young``; 2D: that times the length unit).
    young, poisson : float
        The grains' material (:func:`granmod.laws.hertz_moduli`).
    diameter : float
        Grain diameter (enters in 2D only; in 3D ``D`` cancels).
    ks_kn : float, optional
        ``Ks/Kn`` (default Mindlin's no-slip ``2 (1 - nu) / (2 - nu)``; 0: frictionless).

    Examples
    --------
    >>> K, G = walton_moduli(3, 6.0, 0.64, 1e-3, 1.0, 0.0)
    >>> round(G / K, 12)  # 3 (5 - 4 nu) / (5 (2 - nu)) at nu = 0
    1.5
    """
    _check(dim, z, phi)
    estar, gstar = hertz_moduli(young, poisson)
    if not (math.isfinite(pressure) and pressure > 0):
        raise ParameterError(f"pressure must be positive, got {pressure!r}")
    ratio = 4.0 * gstar / estar if ks_kn is None else float(ks_kn)
    D = float(diameter)
    force = math.pi * pressure * D ** (dim - 1) / (z * phi)
    rstar = D / 4.0
    delta = (3.0 * force / (4.0 * estar * math.sqrt(rstar))) ** (2.0 / 3.0)
    kn = 2.0 * estar * math.sqrt(rstar * delta)
    return walton_moduli_of_stiffness(dim, z, phi, kn, ratio * kn, D)
