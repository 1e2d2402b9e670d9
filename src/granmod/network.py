"""The contact network: kinematics of every bonded contact, in one place.

Every method that moves particles uses the same three maps (docs/theory.md, "Kinematics"):

* the **arm map** of a contact end, ``[u, theta] -> u + omega x r`` with the radius-scaled
  rotation ``theta = R omega`` (so that all entries are O(1) whatever the radii). Because the
  contact point splits the branch vector in proportion to the radii, ``r_a / R_a = l / (R_a +
  R_b)`` and ``r_b / R_b = -l / (R_a + R_b)``: both ends share one **rotation arm**
  ``j theta = theta x l / (R_a + R_b)``, with the sign ``+`` at ``a`` and ``-`` at ``b``;
* the **affine map** ``delta_j = eps_kj l_k`` of a mean strain (eqn 1 with a uniform strain);
* the relative displacement of a contact (eqn 1), ``delta = eps^T l + S_b x_b - S_a x_a``
  for the particle unknowns ``x = [u, theta]``,

and the same **element blocks** ``S_e^T K S_f`` of a contact stiffness ``K`` (eqn 3), summed
into the network's stiffness matrix (:meth:`ContactNetwork.assemble_upper`, the discrete and
Krylov solves) or into per-particle and per-pair blocks (:meth:`ContactNetwork.particle_blocks`,
the cluster estimate and block preconditioners).

A :class:`ContactNetwork` is data derived from a :class:`~granmod.packing.Packing` (freely
rescaled lengths, a subset of the contacts), built once per calculation; stiffnesses enter
its methods as arguments, so one network serves every contact law of a sweep.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from .packing import Packing


def rotation_components(dim: int) -> int:
    """Rotational unknowns of a particle: 1 in 2D, 3 in 3D."""
    return 1 if dim == 2 else 3


@dataclass(frozen=True, eq=False)
class ContactNetwork:
    """Kinematics of the bonded contacts of a packing.

    Parameters
    ----------
    n_particles : int
        Number of particles ``N`` (unknowns are numbered by particle).
    tail, head : (M,) int arrays
        The contact ``c`` joins particle ``tail[c]`` (``a``) to ``head[c]`` (``b``).
    branch : (M, d) array
        Branch vectors ``l = x_b + H s - x_a``, in the network's length unit.
    radius_sum : (M,) array
        ``R_a + R_b`` in the same unit.
    shifts : (M, d) int array
        Lattice image ``s`` of ``b`` the contact reaches (``l = x_b + H s - x_a``).
    rotations : bool
        Whether particles carry rotational unknowns (``p = d + 1`` in 2D, ``d + 3`` in 3D
        unknowns per particle, else ``p = d``).

    Examples
    --------
    >>> from granmod.lattices import square
    >>> net = ContactNetwork.from_packing(square(), rotations=True)
    >>> net.dofs_per_particle, net.affine_map().shape
    (3, (2, 2, 4))
    """

    n_particles: int
    tail: NDArray[np.int64]
    head: NDArray[np.int64]
    branch: NDArray[np.float64]
    radius_sum: NDArray[np.float64]
    shifts: NDArray[np.int64]
    rotations: bool

    @classmethod
    def from_packing(
        cls,
        packing: Packing,
        *,
        rotations: bool,
        length_scale: float = 1.0,
        contacts: ArrayLike | None = None,
    ) -> ContactNetwork:
        """The network of ``packing`` with lengths divided by ``length_scale``.

        Parameters
        ----------
        packing : Packing
        rotations : bool
            Model the particle rotations.
        length_scale : float
            Unit of the network's lengths, in the packing's length unit (e.g. the mean
            radius, for conditioning).
        contacts : (M',) int or (M,) bool array_like, optional
            The contacts to keep (default: all), in the packing's numbering.
        """
        sel = slice(None) if contacts is None else np.asarray(contacts)
        a, b = packing.contacts[sel, 0], packing.contacts[sel, 1]
        return cls(
            n_particles=packing.n_particles,
            tail=a,
            head=b,
            branch=packing.branch_vectors[sel] / length_scale,
            radius_sum=(packing.radii[a] + packing.radii[b]) / length_scale,
            shifts=np.asarray(packing.shifts)[sel],
            rotations=bool(rotations),
        )

    def subset(self, contacts: ArrayLike) -> ContactNetwork:
        """The network of the selected ``contacts`` (indices or mask), same particles."""
        sel = np.asarray(contacts)
        return ContactNetwork(
            self.n_particles,
            self.tail[sel],
            self.head[sel],
            self.branch[sel],
            self.radius_sum[sel],
            self.shifts[sel],
            self.rotations,
        )

    # ------------------------------------------------------------------- sizes
    @property
    def dim(self) -> int:
        """Spatial dimension ``d``."""
        return int(self.branch.shape[1])

    @property
    def n_contacts(self) -> int:
        """Number of contacts ``M``."""
        return int(self.tail.shape[0])

    @property
    def rotation_dim(self) -> int:
        """Rotational unknowns per particle (0 without rotations)."""
        return rotation_components(self.dim) if self.rotations else 0

    @property
    def dofs_per_particle(self) -> int:
        """Unknowns per particle ``p = d + rotation_dim``."""
        return self.dim + self.rotation_dim

    # ----------------------------------------------------------------- geometry
    @cached_property
    def distances(self) -> NDArray[np.float64]:
        """(M,) ``|l|``."""
        return np.sqrt(np.einsum("ci,ci->c", self.branch, self.branch))

    @cached_property
    def normals(self) -> NDArray[np.float64]:
        """(M, d) unit normals ``n = l / |l|`` (from ``a`` to ``b``)."""
        return self.branch / self.distances[:, None]

    @cached_property
    def rotation_arm(self) -> NDArray[np.float64]:
        """(M, d, r) ``j`` with ``j theta = theta x l / (R_a + R_b)`` (``theta = R omega``).

        The displacement of the contact point by the rotation of end ``a`` is ``+j theta_a``,
        by that of end ``b`` is ``-j theta_b``. ``j`` is normal to ``l``.
        """
        return rotation_arm(self.branch / self.radius_sum[:, None])

    def arm_maps(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(M, d, p) maps ``S_a``, ``S_b``: ``[u, theta] -> u + omega x r`` at each end."""
        m, d = self.n_contacts, self.dim
        Sa = np.zeros((m, d, self.dofs_per_particle))
        Sa[:, np.arange(d), np.arange(d)] = 1.0
        Sb = Sa.copy()
        if self.rotations:
            Sa[:, :, d:] = self.rotation_arm
            Sb[:, :, d:] = -self.rotation_arm
        return Sa, Sb

    def affine_map(self) -> NDArray[np.float64]:
        """(M, d, d²) relative displacement of the unit strains: ``delta_j = eps_kj l_k``.

        Column ``k * d + m`` is the strain ``eps_km = 1``.
        """
        return affine_map(self.branch)

    def relative_displacements(
        self, x: NDArray[np.float64], affine: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """(M, d, q) ``delta = affine + S_b x_b - S_a x_a`` of particle unknowns ``x``.

        Parameters
        ----------
        x : (N, p, q) array
            Unknowns ``[u, theta]`` of every particle, ``q`` load cases.
        affine : (M, d, q) array, optional
            The affine part (default: :meth:`affine_map`, ``q = d²``).
        """
        Sa, Sb = self.arm_maps()
        aff = self.affine_map() if affine is None else affine
        return aff + Sb @ x[self.head] - Sa @ x[self.tail]

    # ---------------------------------------------------------------- stiffness
    def element_blocks(
        self, K: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(M, p, p) blocks ``K_aa = S_a^T K S_a``, ``K_bb``, ``K_ab = -S_a^T K S_b``.

        ``K`` is the (M, d, d) contact stiffness (:func:`granmod.laws.contact_stiffness_tensors`).
        The energy of a contact is ``1/2 [x_a; x_b]^T [[K_aa, K_ab], [K_ab^T, K_bb]] [x_a; x_b]``
        for its fluctuation part.
        """
        Kaa, Kbb = self.end_blocks(K)
        return Kaa, Kbb, self._cross_blocks(Kaa)

    def end_blocks(
        self, K: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(M, p, p) ``K_aa = S_a^T K S_a`` and ``K_bb = S_b^T K S_b`` of the (M, d, d) ``K``.

        With ``S_a = [I, j]``, ``S_b = [I, -j]`` (:meth:`arm_maps`): ``K_aa = [[K, K j], [j^T
        K, j^T K j]]``, and ``K_bb`` is ``K_aa`` with its translation-rotation blocks negated;
        only the (M, d, r) product ``K j`` and ``j^T (K j)`` are formed.
        """
        d, p = self.dim, self.dofs_per_particle
        Kaa = np.empty((self.n_contacts, p, p))
        Kaa[:, :d, :d] = K
        if self.rotations:
            j = self.rotation_arm
            Kj = K @ j
            Kaa[:, :d, d:] = Kj
            Kaa[:, d:, :d] = np.swapaxes(Kj, 1, 2)
            np.matmul(np.swapaxes(j, 1, 2), Kj, out=Kaa[:, d:, d:])
        Kbb = Kaa.copy()
        Kbb[:, :d, d:] *= -1.0
        Kbb[:, d:, :d] *= -1.0
        return Kaa, Kbb

    def _cross_blocks(self, Kaa: NDArray[np.float64]) -> NDArray[np.float64]:
        """``K_ab = -S_a^T K S_b = -[[K, -K j], [j^T K, -j^T K j]]`` from :meth:`end_blocks`."""
        d = self.dim
        Kab = -Kaa
        Kab[:, :, d:] *= -1.0
        return Kab

    def affine_forces(self, K: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """Right-hand sides of the fluctuation problem per contact end, each (M, p, d²).

        ``K x = f`` with ``f`` the sum of ``S_a^T K (eps^T l)`` at ``a`` and of ``-S_b^T K
        (eps^T l)`` at ``b``: minus the gradient of the affine energy (so ``x`` is the
        fluctuation itself).
        """
        Sa, Sb = self.arm_maps()
        faff = K @ self.affine_map()
        return np.swapaxes(Sa, 1, 2) @ faff, -(np.swapaxes(Sb, 1, 2) @ faff)

    def particle_blocks(self, K: NDArray[np.float64]) -> ParticleBlocks:
        """Stiffness and affine forces summed per particle and per particle pair."""
        n, p = self.n_particles, self.dofs_per_particle
        a, b = self.tail, self.head
        Kaa, Kbb, Kab = self.element_blocks(K)
        fa, fb = self.affine_forces(K)
        rhs = np.zeros((n, p, fa.shape[-1]))
        np.add.at(rhs, a, fa)
        np.add.at(rhs, b, fb)
        own = a == b  # a bond to the particle's own image
        diag = self.summed_diagonal(Kaa, Kbb, Kab[own])
        o = np.flatnonzero(~own)
        lo, hi = np.minimum(a[o], b[o]), np.maximum(a[o], b[o])
        blk = np.where((a[o] < b[o])[:, None, None], Kab[o], np.swapaxes(Kab[o], 1, 2))
        ukey, inv = np.unique(lo * n + hi, return_inverse=True)
        pair = np.zeros((ukey.size, p, p))
        np.add.at(pair, inv, blk)
        return ParticleBlocks(diag=diag, pair=pair, pair_lo=ukey // n, pair_hi=ukey % n, rhs=rhs)

    def summed_diagonal(
        self,
        Kaa: NDArray[np.float64],
        Kbb: NDArray[np.float64],
        own_cross: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """(N, p, p) every particle's diagonal block of the stiffness, from the contacts' blocks.

        The one place the contact blocks are summed per particle: ``K_aa`` of the contacts
        at their tail, ``K_bb`` at their head, and ``K_ab + K_ab^T`` of each bond to the
        particle's own image (both ends are the same unknowns).

        Parameters
        ----------
        Kaa, Kbb : (M, p, p) arrays
            Each contact's end blocks (:meth:`element_blocks`; equally ``W_a^T W_a``,
            ``W_b^T W_b`` of :meth:`end_maps`).
        own_cross : (M_own, p, p) array
            ``K_ab`` of the contacts with ``tail == head``, in their order.
        """
        n, p = self.n_particles, self.dofs_per_particle
        own = np.flatnonzero(self.tail == self.head)
        if own_cross.shape[0] != own.size:
            raise ValueError(
                f"own_cross: {own_cross.shape[0]} blocks for {own.size} bonds to an own image"
            )
        m = self.n_contacts
        # one sparse product per end over all p² entries (a per-entry bincount reads each
        # entry's strided column: 0.33 s against 0.09 s at 3·10^5 contacts)
        sums = _one_end_incidence(self.tail, n) @ Kaa.reshape(m, p * p)
        sums += _one_end_incidence(self.head, n) @ Kbb.reshape(m, p * p)
        if own.size:
            both = own_cross + np.swapaxes(own_cross, 1, 2)
            sums += _one_end_incidence(self.tail[own], n) @ both.reshape(own.size, p * p)
        out = np.asarray(sums).reshape(n, p, p)
        iu, ju = np.triu_indices(p, 1)
        out[:, ju, iu] = out[:, iu, ju]  # exactly symmetric: the upper triangle mirrored
        return out

    def dof_numbering(
        self,
        has_translation: NDArray[np.bool_],
        has_rotation: NDArray[np.bool_],
        order: NDArray[np.int64] | None = None,
    ) -> NDArray[np.int64]:
        """(N, p) global unknown of every particle component, particle-major; -1: not an unknown.

        A particle's translations come first, then its rotations. The particles are taken
        in ``order`` (a permutation of them, e.g. :meth:`locality_order`; default: their
        index).
        """
        n, d, r = self.n_particles, self.dim, self.rotation_dim
        nt = np.where(has_translation, d, 0)
        nr = np.where(has_rotation, r, 0) if r else np.zeros(n, np.int64)
        start = np.empty(n, np.int64)
        seq = np.arange(n) if order is None else np.asarray(order, np.int64)
        start[seq] = np.concatenate([[0], np.cumsum((nt + nr)[seq])[:-1]])
        dof = np.full((n, d + r), -1, np.int64)
        dof[:, :d] = np.where(has_translation[:, None], start[:, None] + np.arange(d), -1)
        if r:
            dof[:, d:] = np.where(
                has_rotation[:, None], start[:, None] + nt[:, None] + np.arange(r), -1
            )
        return dof

    @staticmethod
    def numbering_order(dof: NDArray[np.int64]) -> NDArray[np.int64]:
        """(N,) the particles in the order of their first unknown in ``dof`` (none: last).

        The ``order`` that gives ``dof`` back through :meth:`dof_numbering`, and in which
        the particle blocks of a matrix on these unknowns are in CSR order.
        """
        ndof = int(dof.max()) + 1 if dof.size else 0
        return np.argsort(np.where(dof < 0, ndof, dof).min(axis=1, initial=ndof), kind="stable")

    def locality_order(self) -> NDArray[np.int64]:
        """(N,) the particles in reverse Cuthill–McKee order of the contact graph.

        Particles in contact get nearby places in this order (the bandwidth of the graph is
        reduced), so that unknowns numbered in it (:meth:`dof_numbering`) keep the sparse
        products of the matrix-free solves in cache (:class:`granmod.iterative.GramProduct`).
        """
        from scipy.sparse.csgraph import reverse_cuthill_mckee

        n = self.n_particles
        ones = np.ones(self.tail.size, np.int8)
        graph = sp.coo_matrix((ones, (self.tail, self.head)), shape=(n, n)).tocsr()
        return np.asarray(
            reverse_cuthill_mckee((graph + graph.T).tocsr(), symmetric_mode=True), np.int64
        )

    def assemble_upper(
        self,
        K: NDArray[np.float64],
        has_translation: NDArray[np.bool_],
        has_rotation: NDArray[np.bool_],
        order: NDArray[np.int64] | None = None,
    ) -> tuple[sp.csr_matrix, NDArray[np.int64]]:
        """Upper triangle (CSR, sorted, diagonal stored) of the stiffness on the listed unknowns.

        Parameters
        ----------
        K : (M, d, d) array
            Contact stiffnesses.
        has_translation, has_rotation : (N,) bool arrays
            Which particles carry translation and rotation unknowns (the others are held
            at zero: pinned, or without rotations).
        order : (N,) int array, optional
            Order in which the particles' unknowns are numbered (:meth:`dof_numbering`).

        Returns
        -------
        upper : scipy.sparse.csr_matrix
            ``ndof x ndof`` upper triangle, indices int32 where they fit.
        dof : (N, p) int array
            :meth:`dof_numbering`.
        """
        dof = self.dof_numbering(has_translation, has_rotation, order)
        ndof = int(dof.max()) + 1 if dof.size else 0
        dof = dof.astype(np.int32 if ndof < 2**31 - 1 else np.int64)
        pb = self.particle_blocks_upper(K)
        iu, ju = np.triu_indices(self.dofs_per_particle)
        ns = np.flatnonzero(self.tail != self.head)
        a, b = self.tail[ns], self.head[ns]
        fwd = (a < b)[:, None, None]
        da, db = dof[a][:, :, None], dof[b][:, None, :]
        # a > b: the upper-triangle block is K_ab^T: entry (i, j) goes to (dof_b j, dof_a i)
        rows = np.concatenate([dof[:, iu].ravel(), np.where(fwd, da, db).ravel()])
        cols = np.concatenate([dof[:, ju].ravel(), np.where(fwd, db, da).ravel()])
        vals = np.concatenate([pb[0].ravel(), pb[1][ns].ravel()])
        ok = (rows >= 0) & (cols >= 0)
        upper = sp.coo_matrix((vals[ok], (rows[ok], cols[ok])), shape=(ndof, ndof)).tocsr()
        upper.sum_duplicates()
        upper.sort_indices()
        return upper, dof

    def end_maps(
        self, sqrt_stiffness: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(M, d, p) ``W_a = -K^1/2 S_a``, ``W_b = K^1/2 S_b``: each end's part of ``W``.

        With ``S_a = [I, j]`` and ``S_b = [I, -j]`` (:meth:`arm_maps`): ``W_a = -[K^1/2,
        K^1/2 j]``, ``W_b = [K^1/2, -K^1/2 j]`` (one product for both ends): the two
        halves of :meth:`_energy_operator_values`.
        """
        vals = self._energy_operator_values(sqrt_stiffness)
        p = self.dofs_per_particle
        return vals[:, :, :p], vals[:, :, p:]

    def energy_operator(
        self, sqrt_stiffness: NDArray[np.float64], dof: NDArray[np.int64]
    ) -> sp.csr_matrix:
        """(M d, ndof) ``W``: ``W x = K^1/2 (S_b x_b - S_a x_a)`` of the unknowns ``x``.

        The energy factor of a fluctuation field: ``G = G_aff + W x`` with ``G^T G / 2`` its
        energy, ``W^T W`` the stiffness and ``-W^T G_aff`` the affine forces. Built row by row
        in CSR order (each contact component touches the ``2 p`` unknowns of its two ends;
        a held component, ``dof < 0``, is an explicit zero in column 0, so that every row
        has ``2 p`` entries and nothing is cut out of the arrays; a bond to a particle's own
        image keeps both entries of a column, which every product sums).

        Parameters
        ----------
        sqrt_stiffness : (M, d, d) array
            Square roots of the contact stiffnesses.
        dof : (N, p) int array
            :meth:`dof_numbering`.
        """
        return self.energy_operators([sqrt_stiffness], dof)[0]

    def energy_operators(
        self, sqrt_stiffnesses: Sequence[NDArray[np.float64]], dof: NDArray[np.int64]
    ) -> list[sp.csr_matrix]:
        """:meth:`energy_operator` of each of ``sqrt_stiffnesses``, sharing one pattern.

        ``W`` is linear in the square-root stiffness and its pattern is that of the unknowns:
        the matrices share their ``indices`` and ``indptr`` arrays (the same objects), built
        once.
        """
        m, d, p = self.n_contacts, self.dim, self.dofs_per_particle
        ndof = int(dof.max()) + 1 if dof.size else 0
        # (M, 2p); take: 3x faster than indexing the rows of the narrow (N, p) array
        cols = np.concatenate([dof.take(self.tail, axis=0), dof.take(self.head, axis=0)], axis=1)
        held_c, held_e = np.nonzero(cols < 0)  # few: the pinned particles' components
        rows = m * d
        itype = np.int32 if max(ndof, rows * 2 * p) < 2**31 - 1 else np.int64
        indptr = np.arange(0, rows * 2 * p + 1, 2 * p, dtype=itype)
        cols = cols.astype(itype)
        cols[held_c, held_e] = 0  # an explicit zero in column 0: nothing is cut out
        indices = np.broadcast_to(cols[:, None, :], (m, d, 2 * p)).ravel()
        out = []
        for sqrt_stiffness in sqrt_stiffnesses:
            vals = self._energy_operator_values(sqrt_stiffness)
            vals[held_c, :, held_e] = 0.0
            W = sp.csr_matrix((vals.ravel(), indices, indptr), shape=(rows, ndof))
            W.indices, W.indptr = indices, indptr  # the very arrays: one pattern, shared
            out.append(W)
        return out

    def _energy_operator_values(self, sqrt_stiffness: NDArray[np.float64]) -> NDArray[np.float64]:
        """(M, d, 2p) ``[W_a, W_b]`` (:meth:`end_maps`), written in place."""
        d, p = self.dim, self.dofs_per_particle
        vals = np.empty((self.n_contacts, d, 2 * p))
        np.negative(sqrt_stiffness, out=vals[:, :, :d])  # W_a = -[K^1/2, K^1/2 j]
        vals[:, :, p : p + d] = sqrt_stiffness  # W_b = [K^1/2, -K^1/2 j]
        if self.rotations:  # both ends' rotation part is -K^1/2 j
            np.matmul(vals[:, :, :d], self.rotation_arm, out=vals[:, :, d:p])
            vals[:, :, p + d :] = vals[:, :, d:p]
        return vals

    def diagonal_blocks(self, K: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, p, p) diagonal blocks of the stiffness from the (M, d, d) contact stiffnesses.

        The contacts' :meth:`end_blocks` summed by :meth:`summed_diagonal` (a bond to the
        particle's own image adds its cross terms); no full element blocks are formed.
        """
        Kaa, Kbb = self.end_blocks(K)
        own = np.flatnonzero(self.tail == self.head)
        return self.summed_diagonal(Kaa, Kbb, self._cross_blocks(Kaa[own]))

    def particle_blocks_upper(
        self, K: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Upper-triangle entries (N, p(p+1)/2) of the particle diagonal blocks, and ``K_ab``."""
        Kaa, Kbb, Kab = self.element_blocks(K)
        diag = self.summed_diagonal(Kaa, Kbb, Kab[self.tail == self.head])
        iu, ju = np.triu_indices(self.dofs_per_particle)
        return diag[:, iu, ju], Kab

    def scatter(
        self, dof: NDArray[np.int64], va: NDArray[np.float64], vb: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """(ndof, q) sum of per-end vectors ``va``, ``vb`` (M, p, q) into the unknowns ``dof``."""
        ndof = int(dof.max()) + 1 if dof.size else 0
        idx = np.concatenate([dof[self.tail], dof[self.head]]).ravel()
        val = np.concatenate([va, vb]).reshape(idx.size, va.shape[-1])
        ok = idx >= 0
        idx, val = idx[ok], val[ok]
        sums = [np.bincount(idx, val[:, q], minlength=ndof) for q in range(val.shape[1])]
        return np.asarray(np.stack(sums, axis=1), dtype=np.float64).reshape(ndof, va.shape[-1])

    @staticmethod
    def gather(
        dof: NDArray[np.int64], x: NDArray[np.float64], shape_tail: tuple[int, ...]
    ) -> NDArray[np.float64]:
        """(N, p, q) particle unknowns from the (ndof, q) vector ``x`` (0 where ``dof < 0``)."""
        out = np.zeros((*dof.shape, *shape_tail))
        valid = dof >= 0
        out[valid] = x[dof[valid]]
        return out


def _one_end_incidence(ends: NDArray[np.int64], n_particles: int) -> sp.csr_matrix:
    """(N, M) CSR matrix with a 1 at (``ends[c]``, c): sums per-contact rows per particle."""
    m = ends.size
    return sp.csr_matrix((np.ones(m), (ends, np.arange(m))), shape=(n_particles, m))


@dataclass(frozen=True)
class ParticleBlocks:
    """The network's stiffness summed per particle and per particle pair.

    Attributes
    ----------
    diag : (N, p, p) array
        Diagonal block of every particle (bonds to its own image included).
    pair : (P, p, p) array
        Off-diagonal block ``K_lo,hi`` of every pair of distinct particles in contact
        (several contacts of one pair merged), ``pair_lo < pair_hi``, sorted.
    pair_lo, pair_hi : (P,) int arrays
    rhs : (N, p, d²) array
        Affine forces of the unit strains (:meth:`ContactNetwork.affine_forces`) per particle.
    """

    diag: NDArray[np.float64]
    pair: NDArray[np.float64]
    pair_lo: NDArray[np.int64]
    pair_hi: NDArray[np.int64]
    rhs: NDArray[np.float64]


def rotation_arm(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """(M, d, r) matrices of ``theta -> theta x q`` for (M, d) vectors ``q``.

    2D (scalar ``theta``): ``theta (-q_y, q_x)``; 3D: ``-[q]_x``.

    Examples
    --------
    >>> rotation_arm(np.array([[1.0, 0.0]]))[0, :, 0].tolist()
    [-0.0, 1.0]
    """
    m, d = q.shape
    if d == 2:
        return np.stack([-q[:, 1], q[:, 0]], axis=1)[:, :, None]
    j = np.zeros((m, 3, 3))
    j[:, 0, 1], j[:, 0, 2] = q[:, 2], -q[:, 1]
    j[:, 1, 0], j[:, 1, 2] = -q[:, 2], q[:, 0]
    j[:, 2, 0], j[:, 2, 1] = q[:, 1], -q[:, 0]
    return j


def affine_map(branch: NDArray[np.float64]) -> NDArray[np.float64]:
    """(M, d, d²) relative displacement of the unit strains, ``delta_j = eps_kj l_k``."""
    m, d = branch.shape
    out = np.zeros((m, d, d, d))  # [c, j, k, m'] = l_k delta_jm'
    for j in range(d):  # d assignments, not a loop over contacts
        out[:, j, :, j] = branch
    return out.reshape(m, d, d * d)


def affine_relative_displacements(
    branch: NDArray[np.float64], strains: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(L, M, d) ``delta_j = eps_kj l_k`` of (L, d, d) or (L, M, d, d) strains."""
    if strains.ndim == 3:
        return np.einsum("Lkj,ck->Lcj", strains, branch, optimize=True)
    return np.einsum("Lckj,ck->Lcj", strains, branch, optimize=True)


def contact_fields(
    normals: NDArray[np.float64],
    kn: NDArray[np.float64],
    ks: NDArray[np.float64],
    delta: NDArray[np.float64],
) -> dict[str, NDArray[np.float64]]:
    """Forces and normal/tangential parts of (L, M, d) relative displacements ``delta``.

    Returns a dict of result fields: ``relative_displacement``, ``normal_displacement``
    (opening positive), ``tangential_displacement`` (2D: along ``t = (-n_y, n_x)``; 3D: the
    magnitude), ``contact_force`` ``f = K delta = Ks delta + (Kn - Ks)(delta . n) n`` (on
    ``b`` by ``a``, tension positive; eqn 3), ``normal_force``, ``tangential_force``.
    """
    dn = np.einsum("Lci,ci->Lc", delta, normals)
    f = ks[None, :, None] * delta + ((kn - ks)[None, :] * dn)[..., None] * normals[None]
    out = {"relative_displacement": delta, "contact_force": f}
    for name, v in (("displacement", delta), ("force", f)):
        out[f"normal_{name}"], out[f"tangential_{name}"] = normal_tangential(v, normals)
    return out


def normal_tangential(
    v: NDArray[np.float64], normals: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(L, M) normal and tangential parts of (L, M, d) contact vectors ``v``.

    The normal part is ``v . n``; the tangential part is, in 2D, the component along ``t =
    (-n_y, n_x)`` (signed) and, in 3D, the magnitude of ``v - (v . n) n``.
    """
    vn = np.einsum("Lci,ci->Lc", v, normals)
    if normals.shape[1] == 2:
        t = np.stack([-normals[:, 1], normals[:, 0]], axis=1)
        return vn, np.einsum("Lci,ci->Lc", v, t)
    return vn, np.linalg.norm(v - vn[..., None] * normals, axis=-1)


def end_incidence(
    tail: NDArray[np.int64], head: NDArray[np.int64], n_particles: int, signed: bool = False
) -> sp.csc_matrix:
    """(N, M) matrix summing a per-contact quantity over both ends (sign -1 at ``head``).

    Stored column-wise (two entries per contact), which needs no sorting to build.
    """
    m = tail.size
    data = np.ones(2 * m)
    if signed:
        data[1::2] = -1.0
    ends = np.stack([tail, head], axis=1).ravel()
    return sp.csc_matrix((data, ends, np.arange(0, 2 * m + 1, 2)), shape=(n_particles, m))


def contact_cell_stresses(
    tail: NDArray[np.int64],
    head: NDArray[np.int64],
    branch: NDArray[np.float64],
    forces: NDArray[np.float64],
    volumes: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(L, N, d, d) cell stresses of contact forces: ``sigma^n = (1/2V^n) sum l (x) f``.

    Half of every contact's ``l (x) f`` goes to either end (eqn 27; a bond to a particle's
    own image gives both halves to it).

    Parameters
    ----------
    tail, head : (M,) int arrays
        The two ends of every contact.
    branch : (M, d) array
        Branch vectors (length unit).
    forces : (L, M, d) array
        Contact forces of ``L`` load cases (force unit).
    volumes : (N,) array
        Cell volumes (length unit**d).
    """
    m, n = tail.size, volumes.size
    L, d = forces.shape[0], branch.shape[1]
    lf = (branch[None, :, :, None] * forces[:, :, None, :]).transpose(1, 0, 2, 3)
    cell = np.asarray(end_incidence(tail, head, n) @ lf.reshape(m, -1)).reshape(n, L, d, d)
    return cell.transpose(1, 0, 2, 3) / (2.0 * volumes[None, :, None, None])


__all__ = [
    "ContactNetwork",
    "ParticleBlocks",
    "affine_map",
    "affine_relative_displacements",
    "contact_cell_stresses",
    "contact_fields",
    "end_incidence",
    "normal_tangential",
    "rotation_arm",
    "rotation_components",
]
