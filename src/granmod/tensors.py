"""Index conventions of granmod: non-symmetric strain space, Voigt form, isotropic moduli.

Conventions (docs/theory.md §2)
-------------------------------
* Strain is the non-symmetric tensor ``eps[k, l] = d phi_l / d x_k`` (first index: the
  derivative direction). Stress ``sig[i, j] = (1/V) sum_c l_i f_j`` (first index: branch
  direction, second: force direction). Stiffness ``sig_ij = C_ijkl eps_kl``.
* A second-order tensor ``t[k, l]`` is flattened to ``t[k * d + l]`` ("full" or
  non-symmetric strain space, ``d**2`` components: 2D ``xx, xy, yx, yy``; 3D
  ``xx, xy, xz, yx, ...``). A fourth-order tensor ``C[i, j, k, l]`` is the matrix
  ``C[i * d + j, k * d + l]``.
* Voigt order: 2D ``(xx, yy, xy)``, 3D ``(xx, yy, zz, yz, xz, xy)`` with engineering shear
  strain ``gamma = 2 eps_xy``. The Voigt matrix of a full-space tensor is ``P.T @ C @ P``
  where ``P = voigt_to_full(d)`` maps a Voigt strain to the full strain (1/2 on the shear
  entries) and ``P.T`` maps a full stress to its symmetric part in Voigt order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError

#: Voigt index pairs (k, l) per dimension.
VOIGT_PAIRS: dict[int, tuple[tuple[int, int], ...]] = {
    2: ((0, 0), (1, 1), (0, 1)),
    3: ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)),
}
#: Names of the Voigt components.
VOIGT_NAMES: dict[int, tuple[str, ...]] = {
    2: ("xx", "yy", "xy"),
    3: ("xx", "yy", "zz", "yz", "xz", "xy"),
}
AXES = "xyz"


def check_dim(dim: int) -> int:
    """Return ``dim`` if it is 2 or 3, else raise :class:`ParameterError`."""
    if dim not in (2, 3):
        raise ParameterError(f"dim must be 2 or 3, got {dim!r}")
    return int(dim)


def full_names(dim: int) -> tuple[str, ...]:
    """Names of the non-symmetric strain components, ``k * d + l`` order (e.g. ``'xy'``)."""
    d = check_dim(dim)
    return tuple(AXES[k] + AXES[l] for k in range(d) for l in range(d))


def n_voigt(dim: int) -> int:
    """Number of Voigt components: 3 in 2D, 6 in 3D."""
    return len(VOIGT_PAIRS[check_dim(dim)])


def voigt_to_full(dim: int) -> NDArray[np.float64]:
    """Matrix ``P`` (``d**2 x n_voigt``) mapping a Voigt strain to the full strain.

    Shear columns carry 1/2 on both ``(k, l)`` and ``(l, k)`` because the Voigt shear strain
    is the engineering strain ``gamma = 2 eps_kl``. ``P.T`` maps a full stress to the Voigt
    vector of its symmetric part.

    Examples
    --------
    >>> voigt_to_full(2) @ [0.0, 0.0, 2.0]
    array([0., 1., 1., 0.])
    """
    d = check_dim(dim)
    pairs = VOIGT_PAIRS[d]
    P = np.zeros((d * d, len(pairs)))
    for v, (k, l) in enumerate(pairs):
        if k == l:
            P[k * d + l, v] = 1.0
        else:
            P[k * d + l, v] = 0.5
            P[l * d + k, v] = 0.5
    return P


def full_to_voigt_stiffness(C: ArrayLike) -> NDArray[np.float64]:
    """Voigt matrix ``P.T C P`` of full-space stiffness matrices (``(..., d², d²)``)."""
    C = np.asarray(C, dtype=float)
    d = math.isqrt(C.shape[-1])
    P = voigt_to_full(d)
    return np.einsum("ai,...ab,bj->...ij", P, C, P)


def as_matrix(C4: ArrayLike) -> NDArray[np.float64]:
    """Fourth-order ``(..., d, d, d, d)`` tensor as a ``(..., d², d²)`` matrix."""
    C4 = np.asarray(C4)
    d = C4.shape[-1]
    return C4.reshape(*C4.shape[:-4], d * d, d * d)


def as_tensor4(C: ArrayLike) -> NDArray[np.float64]:
    """``(..., d², d²)`` matrix as a ``(..., d, d, d, d)`` tensor."""
    C = np.asarray(C)
    d = math.isqrt(C.shape[-1])
    return C.reshape(*C.shape[:-2], d, d, d, d)


def symmetric_projector(dim: int) -> NDArray[np.float64]:
    """Projector (``d² x d²``) onto symmetric tensors: ``t -> (t + t.T) / 2``."""
    d = check_dim(dim)
    eye = np.eye(d)
    I4 = 0.5 * (np.einsum("ik,jl->ijkl", eye, eye) + np.einsum("il,jk->ijkl", eye, eye))
    return as_matrix(I4)


def rotation_matrix(dim: int, angle: float | ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix: 2D by ``angle`` (rad); 3D from a rotation vector ``angle`` (rad)."""
    d = check_dim(dim)
    if d == 2:
        c, s = np.cos(angle), np.sin(angle)
        return np.array([[c, -s], [s, c]])
    w = np.asarray(angle, dtype=float)
    th = np.linalg.norm(w)
    if th == 0:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def rotate_stiffness(C: ArrayLike, Q: ArrayLike) -> NDArray[np.float64]:
    """Rotate a full-space stiffness matrix: ``C'_ijkl = Q_ia Q_jb Q_kc Q_ld C_abcd``."""
    C4 = as_tensor4(C)
    Q = np.asarray(Q, dtype=float)
    out = np.einsum("ia,jb,kc,ld,abcd->ijkl", Q, Q, Q, Q, C4, optimize=True)
    return as_matrix(out)


def isotropic_stiffness(dim: int, bulk: float, shear: float) -> NDArray[np.float64]:
    """Full-space matrix of the isotropic tensor ``lam d_ij d_kl + mu (d_ik d_jl + d_il d_jk)``.

    ``bulk`` is the ``dim``-dimensional bulk modulus (2D: area modulus ``lam + mu``; 3D:
    ``lam + 2 mu / 3``), ``shear`` the shear modulus ``mu``.
    """
    d = check_dim(dim)
    lam = bulk - 2.0 * shear / d
    eye = np.eye(d)
    C4 = lam * np.einsum("ij,kl->ijkl", eye, eye) + shear * (
        np.einsum("ik,jl->ijkl", eye, eye) + np.einsum("il,jk->ijkl", eye, eye)
    )
    return as_matrix(C4)


@dataclass(frozen=True)
class IsotropicModuli:
    """Moduli of the isotropic part of a stiffness tensor (units of the stiffness).

    Attributes
    ----------
    bulk : float
        Bulk modulus (2D: mean in-plane stress over area strain; 3D: over volume strain).
    shear : float
        Shear modulus.
    youngs : float
        Young's modulus (2D: in-plane).
    poisson : float
        Poisson's ratio (2D: in-plane).
    c2222 : float
        ``C_yyyy`` of the Voigt matrix: stress ``sig_yy`` under the paper's loading
        (``eps_yy`` only).
    """

    bulk: float
    shear: float
    youngs: float
    poisson: float
    c2222: float

    def as_dict(self) -> dict[str, float]:
        """The moduli as a plain dict (for JSON)."""
        return {
            "bulk_modulus": self.bulk,
            "shear_modulus": self.shear,
            "youngs_modulus": self.youngs,
            "poisson_ratio": self.poisson,
            "c2222": self.c2222,
        }


def isotropic_moduli(C_voigt: ArrayLike) -> IsotropicModuli:
    """Isotropic projection of a Voigt stiffness (3x3 in 2D, 6x6 in 3D).

    2D: ``K = (C11 + C22 + 2 C12) / 4``, ``G = (C11 + C22 - 2 C12 + 4 C66) / 8``,
    ``E = 4 K G / (K + G)``, ``nu = (K - G) / (K + G)``. 3D: the Voigt averages
    ``K = (C11 + C22 + C33 + 2 (C12 + C13 + C23)) / 9``,
    ``G = (C11 + C22 + C33 - C12 - C13 - C23 + 3 (C44 + C55 + C66)) / 15``,
    ``E = 9 K G / (3 K + G)``, ``nu = (3 K - 2 G) / (2 (3 K + G))``. These are exact for an
    isotropic tensor and the orthogonal projection onto isotropic tensors otherwise.
    A zero modulus gives ``E = 0`` and ``nu = nan`` where undefined (``K = G = 0``).

    Examples
    --------
    >>> m = isotropic_moduli([[3.0, 1.0, 0.0], [1.0, 3.0, 0.0], [0.0, 0.0, 1.0]])
    >>> m.bulk, m.shear
    (2.0, 1.0)
    """
    Cv = np.asarray(C_voigt, dtype=float)
    if Cv.shape == (3, 3):
        K = (Cv[0, 0] + Cv[1, 1] + 2 * Cv[0, 1]) / 4
        G = (Cv[0, 0] + Cv[1, 1] - 2 * Cv[0, 1] + 4 * Cv[2, 2]) / 8
        with np.errstate(invalid="ignore", divide="ignore"):
            E = 4 * K * G / (K + G) if K + G != 0 else 0.0
            nu = (K - G) / (K + G) if K + G != 0 else float("nan")
    elif Cv.shape == (6, 6):
        K = (np.trace(Cv[:3, :3]) + 2 * (Cv[0, 1] + Cv[0, 2] + Cv[1, 2])) / 9
        G = (
            np.trace(Cv[:3, :3]) - (Cv[0, 1] + Cv[0, 2] + Cv[1, 2]) + 3 * np.trace(Cv[3:, 3:])
        ) / 15
        den = 3 * K + G
        E = 9 * K * G / den if den != 0 else 0.0
        nu = (3 * K - 2 * G) / (2 * den) if den != 0 else float("nan")
    else:
        raise ParameterError(f"C_voigt must be 3x3 or 6x6, got shape {Cv.shape}")
    return IsotropicModuli(float(K), float(G), float(E), float(nu), float(Cv[1, 1]))
