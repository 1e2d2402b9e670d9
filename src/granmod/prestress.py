"""Geometric (prestress) stiffness of compressed contacts: the pair Hessian.

A central pair energy ``V(r)`` of the centre distance ``r = |l|`` has the Hessian, with
respect to the relative centre position ``l = x_b - x_a``,

``d^2 V / dl dl = V''(r) n n + (V'(r) / r) (I - n n)``,  ``n = l / r``.

For a compressive contact force ``f = -V'(r) > 0`` (the Hertz force ``F`` of
:func:`granmod.laws.hertz_normal_force`) the first term is the normal tangent stiffness
``Kn = V''`` and the second the softening ``-(f / r)(I - n n)``: a compressed pair loses
transverse stiffness in proportion to its force over its length. :func:`pair_hessian` gives
these blocks; they act on the relative displacement of the *centres* (``u_b - u_a`` plus
the affine part), not on the contact-point displacement that carries ``Ks`` and the
rotations. The discrete method adds them with ``prestress=true``
(:func:`granmod.calculators.discrete.add_prestress`; docs/theory.md §4.6), and so does the
uniform-strain estimate, on the affine motion of the centres (:func:`geometric_energy`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .network import affine_map, contact_cell_stresses, normal_tangential
from .tensors import symmetric_projector

if TYPE_CHECKING:
    from .packing import Packing

__all__ = [
    "add_geometric_forces",
    "add_uniform_geometric_forces",
    "geometric_energy",
    "pair_hessian",
    "prestressed_tangential_stiffness",
    "uniform_geometric_energy",
]


def pair_hessian(branch: ArrayLike, kn: ArrayLike, force: ArrayLike) -> NDArray[np.float64]:
    """(M, d, d) pair Hessians ``Kn n n - (f / |l|)(I - n n)`` of central compressed pairs.

    Parameters
    ----------
    branch : (M, d) array_like
        Branch vectors ``l`` (length unit).
    kn : float or (M,) array_like
        Normal tangent stiffness ``V''(|l|)`` (force / length).
    force : float or (M,) array_like
        Compressive pair force ``f = -V'(|l|)`` (> 0 in compression; force).

    Examples
    --------
    >>> pair_hessian([[2.0, 0.0]], 3.0, 1.0)[0].tolist()
    [[3.0, 0.0], [0.0, -0.5]]
    """
    l_ = np.asarray(branch, dtype=float)
    r = np.linalg.norm(l_, axis=1)
    n = l_ / r[:, None]
    m = l_.shape[0]
    kn = np.broadcast_to(np.asarray(kn, dtype=float), (m,))
    f = np.broadcast_to(np.asarray(force, dtype=float), (m,))
    nn = n[:, :, None] * n[:, None, :]
    eye = np.eye(l_.shape[1])[None]
    return kn[:, None, None] * nn - (f / r)[:, None, None] * (eye - nn)


def prestressed_tangential_stiffness(
    ks: ArrayLike, force: ArrayLike, branch: ArrayLike
) -> NDArray[np.float64]:
    """(M,) ``Ks - f/|l|``: the tangential stiffness of ``K + G`` where both act alike.

    ``K + G = Kn n n + (Ks - f/|l|)(I - n n)`` (:func:`pair_hessian` with ``kn = 0``) has
    the form of a contact stiffness (eqn 3) with the tangential ``Ks`` lowered by the force
    over the branch length. It is the prestressed contact stiffness wherever the contact
    point moves with the centres (no rotation terms): the cell tensors with the particle's
    translation relaxed (docs/theory.md §4.6).

    Parameters
    ----------
    ks : float or (M,) array_like
        Tangential stiffness (force / length).
    force : float or (M,) array_like
        Compressive normal force ``f`` (> 0 in compression; force).
    branch : (M, d) array_like
        Branch vectors ``l`` (length).

    Examples
    --------
    >>> prestressed_tangential_stiffness(1.0, 0.5, [[2.0, 0.0]]).tolist()
    [0.75]
    """
    r = np.linalg.norm(np.asarray(branch, dtype=float), axis=1)
    m = r.shape[0]
    ks = np.broadcast_to(np.asarray(ks, dtype=float), (m,))
    f = np.broadcast_to(np.asarray(force, dtype=float), (m,))
    return np.asarray(ks - f / r, dtype=float)


def geometric_energy(
    centre_displacements: NDArray[np.float64], geometric: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The geometric part ``D_c^T G D_c`` (q, q) of an energy form, and its forces ``G D_c``.

    Parameters
    ----------
    centre_displacements : (M, d, q) array
        Relative displacements of the contacts' centres in ``q`` load cases (for the
        uniform strain, the affine ``eps^T l`` of the ``d²`` unit strains).
    geometric : (M, d, d) array
        :func:`pair_hessian` with ``kn = 0``.

    Returns
    -------
    energy : (q, q) array
        Symmetrised ``sum_c D_c^T G_c D_c`` (twice the energy of the load cases' pairs).
    forces : (M, d, q) array
        The geometric forces ``G_c D_c`` (normal to ``n``: the turn of the force ``f``).
    """
    forces = geometric @ centre_displacements
    energy = np.einsum("cjq,cjp->qp", centre_displacements, forces)
    return 0.5 * (energy + energy.T), forces


def uniform_geometric_energy(
    branch: NDArray[np.float64], geometric: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(d², d²) geometric part of the uniform strain's energy form, on symmetric strains.

    ``P_s (sum_c A_c^T G_c A_c) P_s`` with ``A_c`` the affine map of the branch vector
    (:func:`granmod.network.affine_map`: the centres move affinely) and ``P_s`` the
    projector onto symmetric strains; divided by the volume it is what prestress adds to
    the uniform-strain stiffness (docs/theory.md §4.6). In the units of ``geometric`` times
    those of ``branch`` squared.

    Parameters
    ----------
    branch : (M, d) array
        Branch vectors of the contacts.
    geometric : (M, d, d) array
        :func:`pair_hessian` with ``kn = 0``.
    """
    ps = symmetric_projector(branch.shape[1])
    return ps @ geometric_energy(affine_map(branch), geometric)[0] @ ps


def add_uniform_geometric_forces(
    fields: dict[str, NDArray[np.float64]],
    packing: Packing,
    geometric: NDArray[np.float64],
    strains: NDArray[np.float64],
    scale: float = 1.0,
) -> None:
    """Add the geometric forces of the uniform strain to a method's fields, in place.

    The centres move affinely, ``delta_c = eps l`` (:func:`granmod.network.affine_map`),
    and each pair adds ``scale G delta_c`` (:func:`add_geometric_forces`).

    Parameters
    ----------
    fields : dict
        As for :func:`add_geometric_forces`.
    packing : Packing
    geometric : (M, d, d) array
        :func:`pair_hessian` with ``kn = 0``, in units that ``scale`` turns into force per
        length.
    strains : (L, d, d) array
        The mean strains of the ``L`` load cases.
    scale : float
    """
    d = packing.dim
    affine = affine_map(packing.branch_vectors)
    dc = np.einsum("cjq,Lq->Lcj", affine, strains.reshape(-1, d * d), optimize=True)
    forces = scale * np.einsum("cij,Lcj->Lci", geometric, dc)
    add_geometric_forces(fields, packing, forces, dc)


def add_geometric_forces(
    fields: dict[str, NDArray[np.float64]],
    packing: Packing,
    forces: NDArray[np.float64],
    centre_displacements: NDArray[np.float64],
) -> None:
    """Add geometric forces to a method's fields, in place.

    The increment of a compressed contact's force is its stiffness's ``K delta`` plus the
    turn of the force it carries, ``G delta_c`` (tangential): the contact force, its
    tangential part, the cell stresses (half of each contact's ``l (x) f`` to either end,
    over the cell volume, eqn 27), the mean stress and, where the fields hold it, the
    energy follow.

    Parameters
    ----------
    fields : dict
        The method's fields (``contact_force``, ``tangential_force``, ``cell_stress``,
        ``cell_volume``, ``mean_stress``, and optionally ``energy``).
    packing : Packing
    forces : (L, M, d) array
        Geometric forces of the ``L`` load cases (force unit).
    centre_displacements : (L, M, d) array
        The centres' relative displacements they come from (length unit).
    """
    f = fields["contact_force"] + forces
    fields["contact_force"] = f
    fields["tangential_force"] = normal_tangential(f, packing.normals)[1]
    a, b = packing.contacts[:, 0], packing.contacts[:, 1]
    l = packing.branch_vectors
    extra = contact_cell_stresses(a, b, l, forces, fields["cell_volume"])
    fields["cell_stress"] = fields["cell_stress"] + extra
    mean = np.einsum("ci,Lcj->Lij", l, forces) / packing.volume
    fields["mean_stress"] = fields["mean_stress"] + mean
    if "energy" in fields:
        fields["energy"] = fields["energy"] + 0.5 * np.einsum(
            "Lci,Lci->L", centre_displacements, forces
        )
