r"""Cluster estimate of order ``k``: an accuracy dial between the local estimate and discrete.

The local estimate (eqn 28) relaxes one particle with its neighbours held affine; what it
drops is the remainder ``R`` of eqns 21-22, the fluctuations of the neighbours. The cluster
estimate keeps part of it: the cell tensor of particle ``n`` comes from the exact relaxation
of the **cluster** ``S_k(n)``, the particles within ``k`` contact hops of ``n``, with every
particle outside it held affine (only the shell at ``k + 1`` hops matters).

Definition
----------
Unknowns of the cluster: the translation fluctuation ``u`` and (``relax_rotation=True``) the
radius-scaled rotation ``theta = R omega`` of every member. For a mean (cell) strain ``eps``
the relative displacement at a contact ``c = (a, b)`` is (eqn 1, docs/theory.md §2)

    ``delta_c = eps^T l + S_b x_b - S_a x_a``,   ``S_p x = u + omega x r_p``,

with ``x = 0`` outside the cluster. The members minimise the spring energy of every contact
touching the cluster; the matrix of that problem is the principal sub-matrix ``K[S, S]`` of
the periodic network's stiffness matrix and its right-hand side the affine forces on ``S``.
Clusters are sets of **particle indices** of the periodic cell: a cluster that wraps around
the cell meets a particle's periodic image as the particle itself (the fluctuation is
periodic, as in the discrete method), so once ``S_k(n)`` is the whole connected network the
cluster problem *is* the discrete problem and the estimate is exact.

With ``D_c^n`` the relative displacement of ``n``'s contact ``c`` per unit strain at the
cluster's minimum, the cell tensor is

* ``form="stress"`` (default): ``C^n = (1/2V^n) sum_{c in n} l_c (x) K_c D_c^n``, the cell
  stress of eqn 27 at the relaxed cluster per unit cell strain (eqn 26 holds by
  construction). For ``k -> infinity`` it is the discrete cell stress of every cell. Not
  major-symmetric for ``k >= 1`` (the cell's contacts are loaded by a field relaxed for the
  whole cluster).
* ``form="energy"``: ``C^n = (1/2V^n) sum_{c in n} D_c^{nT} K_c D_c^n``, the spring energy of
  the cell's contacts: major-symmetric and positive semi-definite (what the self-consistent
  scheme needs). Equal in the eqn 34 average to the discrete Gram form for ``k -> infinity``.

For ``k = 0`` the cluster is ``{n}`` and both forms are the Schur complement
``(F - T A^+ T^T)/(2V^n)`` of :func:`granmod.cells.cell_tensors`: the cluster estimate of
order 0 **is** the local estimate, ``relax="rotation"`` (``LocalFluctuationCalculator`` with
``relax_rotation=True``) for ``relax_rotation=True`` and the paper's ``relax="translation"``
for ``relax_rotation=False`` (tested to round-off).

Solving the clusters
--------------------
All clusters are solved in batches of dense systems, sorted by size so that padding is
small, chunked to bound the memory (``chunk_bytes``): no Python loop over particles. Every
system is Jacobi-scaled and tethered, ``D^-1/2 K D^-1/2 + tau I`` (``tau = tether``,
default 1e-10), factorised by Cholesky and refined against the untethered matrix until the
relative residual is below 1e-13 (at most ``max_refine`` steps). Null directions of a
cluster (a member with one contact, rotations with ``Ks = 0``, a member without contacts)
carry no force, so forces and both forms of ``C^n`` are exact there. ``Ks = 0`` at every
contact: no rotation unknowns are modelled (they carry nothing).

Cost: a cluster of ``s`` particles has ``s (d + r)`` unknowns; on z = 4.5 disk networks
``s`` is about 1, 5, 14, 28 for ``k = 0 .. 3`` (3D, z = 6.5: 1, 7, 33, 100), so the work
grows like ``N s^3``.
"""

from __future__ import annotations

import ctypes
import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from ..cells import CellAverage, checked_cell_volumes
from ..errors import ParameterError, SolverError
from ..laws import LinearContactLaw, contact_stiffness_tensors
from ..network import ContactNetwork, contact_fields
from ..packing import Packing
from ..results import CalculationOutput
from .base import Calculator
from .options import CELL_OPTIONS, SELF_CONSISTENT_OPTIONS, Option
from .selfconsistent import SC_DEFAULTS

Form = Literal["stress", "energy"]
#: Relative residual of every cluster solve after refinement.
REFINE_RTOL = 1e-13


# ------------------------------------------------------------------------ BLAS threads
@contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Run the block with the OpenBLAS libraries of numpy and scipy on one thread.

    Batched LAPACK calls on small matrices (one call per cluster) lose badly to thread
    start-up when several threads are allowed: measured 0.2 s single-threaded against 11 s
    with two threads for 2000 triangular solves of 111 x 111 on this (shared) 2-core
    machine. Best effort: a library whose thread setter is not found is left alone.
    """
    handles = []
    try:
        with open("/proc/self/maps") as fh:
            libs = sorted(set(re.findall(r"(/\S*openblas\S*\.so\S*)", fh.read())))
    except OSError:  # pragma: no cover - not Linux
        libs = []
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:  # pragma: no cover
            continue
        for pre, suf in (("scipy_", "64_"), ("scipy_", ""), ("", "64_"), ("", "")):
            get = getattr(lib, f"{pre}openblas_get_num_threads{suf}", None)
            put = getattr(lib, f"{pre}openblas_set_num_threads{suf}", None)
            if get is not None and put is not None:
                handles.append((put, int(get())))
                put(1)
                break
    try:
        yield
    finally:
        for put, n in handles:
            put(n)


# --------------------------------------------------------------------------- geometry
def cluster_members(packing: Packing, k: int) -> sp.csr_matrix:
    """(N, N) boolean matrix: row ``n`` marks the particles within ``k`` contact hops of ``n``.

    Hops follow the contacts of the periodic network (a particle's periodic images are the
    particle itself). Column indices of every row are sorted.
    """
    if int(k) != k or k < 0:
        raise ParameterError(f"k must be a non-negative integer, got {k!r}")
    n = packing.n_particles
    a, b = packing.contacts[:, 0], packing.contacts[:, 1]
    off = a != b
    adj = sp.coo_matrix(
        (np.ones(2 * off.sum(), np.int32), (np.r_[a[off], b[off]], np.r_[b[off], a[off]])),
        shape=(n, n),
    ).tocsr()
    step = (adj + sp.identity(n, dtype=np.int32, format="csr")).tocsr()
    step.data[:] = 1
    reach = sp.identity(n, dtype=np.int32, format="csr")
    for _ in range(int(k)):
        new = (reach @ step).tocsr()
        new.data[:] = 1
        if new.nnz == reach.nnz:  # every cluster is a whole connected piece
            reach = new
            break
        reach = new
    reach.sort_indices()
    return reach


@dataclass(frozen=True, eq=False)
class ClusterCells(CellAverage):
    """Cell tensors of the cluster estimate of order ``k``, one per particle.

    Attributes
    ----------
    stiffness : (N, d², d²) array
        ``C^n`` on the non-symmetric strain space (``form`` of the module docstring), in the
        law's unit over ``length**(d-2)``.
    volumes : (N,) array
        Cell volumes ``V^n``.
    relaxation : (N, p, d²) array
        The particle's own fluctuation per unit cell strain, ``(u, R omega)`` (``p = d``
        without rotation unknowns, else ``d`` + 1 (2D) or + 3 (3D)).
    end_displacements : (2M, d, d²) array or None
        ``D_c^n`` per contact end (``2c``: from the cluster of ``a``, ``2c+1``: of ``b``),
        relative displacement of ``b`` with respect to ``a`` per unit strain.
    order, form, relax_rotation
        The parameters.
    cluster_sizes : (N,) int array
        Members of every cluster.
    max_residual : float
        Largest relative residual of the cluster solves.
    kn, ks : (M,) arrays
        Contact stiffnesses.
    radii : (N,) array
    void : (N,) bool array
        Particles without contacts (``C^n = 0``).
    """

    stiffness: NDArray[np.float64]
    volumes: NDArray[np.float64]
    relaxation: NDArray[np.float64]
    end_displacements: NDArray[np.float64] | None
    order: int
    form: str
    relax_rotation: bool
    cluster_sizes: NDArray[np.int64]
    max_residual: float
    kn: NDArray[np.float64]
    ks: NDArray[np.float64]
    radii: NDArray[np.float64]
    void: NDArray[np.bool_]

    @property
    def n_void(self) -> int:
        """Number of cells without contacts."""
        return int(self.void.sum())


@dataclass(frozen=True)
class _ScaledNetwork:
    """The network's blocks, Jacobi-scaled once (a cluster's diagonal is the network's).

    ``K`` (M, d, d) contact stiffnesses, ``Sa``/``Sb`` (M, d, p) arm maps and ``aff``
    (M, d, d²) the affine map (unscaled: they act on the unscaled solution); ``Kd``
    (N, p, p) diagonal blocks, ``P`` (P, p, p) pair blocks ``lo < hi`` with CSR pointers
    ``pptr`` over ``lo``, ``rhs`` (N, p, d²) affine forces, all scaled by ``sdof``.
    """

    K: NDArray[np.float64]
    Sa: NDArray[np.float64]
    Sb: NDArray[np.float64]
    aff: NDArray[np.float64]
    Kd: NDArray[np.float64]
    rhs: NDArray[np.float64]
    P: NDArray[np.float64]
    phi: NDArray[np.int64]
    pptr: NDArray[np.int64]
    sdof: NDArray[np.float64]

    @classmethod
    def build(
        cls, packing: Packing, kn: NDArray[np.float64], ks: NDArray[np.float64], p: int
    ) -> _ScaledNetwork:
        """The blocks of ``packing`` with ``p`` unknowns per particle."""
        net = ContactNetwork.from_packing(packing, rotations=p > packing.dim)
        K = contact_stiffness_tensors(net.normals, kn, ks)
        Sa, Sb = net.arm_maps()
        blocks = net.particle_blocks(K)
        pptr = np.searchsorted(blocks.pair_lo, np.arange(packing.n_particles + 1))
        dg = np.einsum("nii->ni", blocks.diag)
        sdof = np.where(dg > 0, 1.0 / np.sqrt(np.where(dg > 0, dg, 1.0)), 1.0)  # (N, p)
        lo, hi = blocks.pair_lo, blocks.pair_hi
        return cls(
            K=K,
            Sa=Sa,
            Sb=Sb,
            aff=net.affine_map(),
            Kd=blocks.diag * sdof[:, :, None] * sdof[:, None, :],
            rhs=blocks.rhs * sdof[:, :, None],
            P=blocks.pair * sdof[lo][:, :, None] * sdof[hi][:, None, :],
            phi=hi,
            pptr=pptr,
            sdof=sdof,
        )


def _expand(ptr: NDArray[np.int64], rows: NDArray[np.int64]):
    """For CSR pointers ``ptr``: (owner position, flat index, offset in row) of ``rows``."""
    lens = ptr[rows + 1] - ptr[rows]
    owner = np.repeat(np.arange(rows.size), lens)
    first = np.repeat(np.cumsum(lens) - lens, lens)
    off = np.arange(owner.size) - first
    return owner, ptr[rows][owner] + off, off


def _chunks(sizes_sorted: NDArray[np.int64], p: int, chunk_bytes: int) -> Iterator[slice]:
    """Consecutive slices of the size-sorted clusters whose padded systems fit in memory.

    A chunk of ``c`` clusters padded to ``m`` unknowns holds two ``(c, m, m)`` arrays (the
    tethered matrix and its Cholesky factor).
    """
    n, i = sizes_sorted.size, 0

    def fits(j: int) -> bool:  # clusters i .. j-1, the largest last
        mm = int(sizes_sorted[j - 1]) * p
        return (j - i) * mm * mm * 16 <= chunk_bytes

    while i < n:
        lo, step = i + 1, 1  # lo always fits (one cluster per chunk at least)
        while lo + step <= n and fits(lo + step):
            lo += step
            step *= 2
        while step > 1:
            step //= 2
            if lo + step <= n and fits(lo + step):
                lo += step
        yield slice(i, lo)
        i = lo


# PLR0913: the estimate's options as keywords
def cluster_cell_tensors(  # noqa: PLR0913
    packing: Packing,
    law: LinearContactLaw,
    k: int = 1,
    *,
    relax_rotation: bool = True,
    form: Form = "stress",
    cell_volume: Literal["paper", "laguerre"] = "paper",
    volumes: ArrayLike | None = None,
    tether: float = 1e-10,
    max_refine: int = 8,
    keep_contact_estimates: bool = False,
    chunk_bytes: int = 1 << 28,
) -> ClusterCells:
    """Cell tensors of the cluster estimate of order ``k`` (module docstring).

    Parameters
    ----------
    packing : Packing
    law : LinearContactLaw
    k : int
        Cluster order: contact hops around every particle (0 is the local estimate).
    relax_rotation : bool
        Relax the rotations of the members as well as their translations.
    form : {"stress", "energy"}
        Cell tensor from the cell stress (eqn 27) or from the cell's spring energy.
    cell_volume : {"paper", "laguerre"}
        Cell volumes (:func:`granmod.cells.cell_volumes`); ``volumes`` overrides.
    volumes : (N,) array_like, optional
    tether : float
        Relative tether of the Jacobi-scaled cluster matrices, in (0, 1e-4].
    max_refine : int
        Largest number of refinement steps of every cluster solve.
    keep_contact_estimates : bool
        Keep ``D_c^n`` of every contact end (for the contact fields).
    chunk_bytes : int
        Memory bound of one batch of padded cluster systems.

    Returns
    -------
    ClusterCells

    Examples
    --------
    >>> from granmod.lattices import hexagonal
    >>> cc = cluster_cell_tensors(hexagonal(3, 2), LinearContactLaw(1.0, 0.3), k=1)
    >>> C11 = 3**0.5 / 2 + 3**0.5 / 4 * 1.3  # K + G of the lattice: uniform strain is exact
    >>> abs(float(cc.effective_stiffness[0, 0]) - C11) < 1e-12
    True
    """
    if form not in ("stress", "energy"):
        raise ParameterError(f"form must be 'stress' or 'energy', got {form!r}")
    if not (np.isfinite(tether) and 0 < tether <= 1e-4):
        raise ParameterError(f"tether must be in (0, 1e-4], got {tether!r}")
    d, n, m_c = packing.dim, packing.n_particles, packing.n_contacts
    d2 = d * d
    kn, ks = law.per_contact(packing)
    vol = checked_cell_volumes(packing, cell_volume, volumes)
    rot = bool(relax_rotation) and bool(np.any(ks > 0))
    p = d + ((1 if d == 2 else 3) if rot else 0)
    reach = cluster_members(packing, k)
    sizes = np.diff(reach.indptr)
    net = _ScaledNetwork.build(packing, kn, ks, p)
    con = packing.contacts
    # contact ends grouped by particle: end e = 2 c + (0 at a, 1 at b)
    ends = np.argsort(con.ravel(), kind="stable")
    eptr = np.searchsorted(con.ravel()[ends], np.arange(n + 1))
    C = np.zeros((n, d2, d2))
    G = np.zeros((n, p, d2))
    Dend = np.zeros((2 * m_c, d, d2)) if keep_contact_estimates else None
    order = np.argsort(sizes, kind="stable")
    max_res = 0.0
    with single_threaded_blas():
        for sl in _chunks(sizes[order], p, chunk_bytes):
            chunk = _Chunk.of(reach, order[sl], n)
            A, B = chunk.padded_systems(net)
            X, res = _solve_batch(A, B, tether, max_refine)
            max_res = max(max_res, res)
            X = X.reshape(chunk.n_clusters, chunk.smax, p, d2)
            X[chunk.owner, chunk.loc] *= net.sdof[chunk.member][:, :, None]  # unscaled
            G[chunk.rows] = chunk.own_fluctuation(X)
            o3, fl3, _ = _expand(eptr, chunk.rows)
            if o3.size == 0:
                continue
            e = ends[fl3]
            D = chunk.contact_displacements(X, net, con, o3, e // 2)  # (E, d, d²)
            KD = net.K[e // 2] @ D
            if form == "stress":
                l = packing.branch_vectors[e // 2]
                W = (l[:, :, None, None] * KD[:, None, :, :]).reshape(-1, d2, d2)
            else:
                W = np.einsum("eja,ejb->eab", D, KD, optimize=True)
            Cs = np.zeros((chunk.n_clusters, d2, d2))
            np.add.at(Cs, o3, W)
            C[chunk.rows] = Cs / (2.0 * vol[chunk.rows, None, None])
            if Dend is not None:
                Dend[e] = D
    if form == "energy":
        C = 0.5 * (C + np.swapaxes(C, 1, 2))
    return ClusterCells(
        stiffness=C,
        volumes=vol,
        relaxation=G,
        end_displacements=Dend,
        order=int(k),
        form=form,
        relax_rotation=rot,
        cluster_sizes=sizes.astype(np.int64),
        max_residual=max_res,
        kn=kn,
        ks=ks,
        radii=packing.radii.copy(),
        void=np.diff(eptr) == 0,
    )


@dataclass(frozen=True)
class _Chunk:
    """A batch of clusters solved together: their members, padded to ``smax`` particles.

    ``rows`` (c,) the cells whose clusters these are; per member entry: ``owner`` (its
    cluster's position in the chunk), ``loc`` (its place in the cluster), ``member`` (the
    particle) and ``keys = owner * N + member`` (sorted: clusters, then members).
    """

    rows: NDArray[np.int64]
    owner: NDArray[np.int64]
    loc: NDArray[np.int64]
    member: NDArray[np.int64]
    keys: NDArray[np.int64]
    smax: int
    n_particles: int

    @classmethod
    def of(cls, reach: sp.csr_matrix, rows: NDArray[np.int64], n: int) -> _Chunk:
        """The chunk of the clusters ``reach[rows]`` of a network of ``n`` particles."""
        owner, flat, loc = _expand(reach.indptr, rows)
        member = reach.indices[flat]
        smax = int(np.diff(reach.indptr)[rows].max())
        keys = owner.astype(np.int64) * n + member
        return cls(rows, owner, loc, member, keys, smax, n)

    @property
    def n_clusters(self) -> int:
        """Number of clusters in the chunk."""
        return int(self.rows.size)

    def find(self, owner: NDArray[np.int64], particle: NDArray[np.int64]):
        """(position, found) of the member entries ``(owner, particle)``."""
        kq = owner.astype(np.int64) * self.n_particles + particle
        hit = np.minimum(np.searchsorted(self.keys, kq), self.keys.size - 1)
        return hit, self.keys[hit] == kq

    def padded_systems(
        self, net: _ScaledNetwork
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(c, m, m) matrices and (c, m, d²) affine forces of the clusters, ``m = smax p``.

        One scatter of the scaled blocks: the diagonal blocks of the members and the pair
        blocks with both ends in the cluster, each position written once.
        """
        c, smax, p = self.n_clusters, self.smax, net.Kd.shape[1]
        mdof = smax * p
        o2, fl2, _ = _expand(net.pptr, self.member)
        hit, found = self.find(self.owner[o2], net.phi[fl2])
        own2, la, pb, lb = (
            self.owner[o2][found],
            self.loc[o2[found]],
            fl2[found],
            self.loc[hit[found]],
        )
        blk_o = np.concatenate([self.owner, own2, own2])
        blk_r = np.concatenate([self.loc, la, lb])
        blk_c = np.concatenate([self.loc, lb, la])
        vals = np.concatenate([net.Kd[self.member], net.P[pb], np.swapaxes(net.P[pb], 1, 2)])
        base = (blk_o * smax + blk_r) * (p * mdof) + blk_c * p  # entry (0, 0) of a block
        ip = np.broadcast_to(np.arange(p)[:, None], (p, p))  # row offsets inside a block
        flat = np.zeros(c * mdof * mdof)
        flat[base[:, None, None] + ip[None] * mdof + ip.T[None]] = vals
        B = np.zeros((c, smax, p, net.rhs.shape[2]))
        B[self.owner, self.loc] = net.rhs[self.member]
        return flat.reshape(c, mdof, mdof), B.reshape(c, mdof, -1)

    def own_fluctuation(self, X: NDArray[np.float64]) -> NDArray[np.float64]:
        """(c, p, d²) each cell's own unknowns at its cluster's minimum."""
        cl, _ = self.find(np.arange(self.n_clusters), self.rows)
        return X[self.owner[cl], self.loc[cl]]

    def contact_displacements(
        self,
        X: NDArray[np.float64],
        net: _ScaledNetwork,
        con: NDArray[np.int64],
        o3: NDArray[np.int64],
        cc: NDArray[np.int64],
    ) -> NDArray[np.float64]:
        """(E, d, d²) relative displacements of the cells' own contacts ``cc`` (cluster ``o3``).

        Ends outside the cluster (none, for a cell's own contacts) would stay affine.
        """
        Xe = []
        for end in (0, 1):
            h, f = self.find(o3, con[cc, end])
            x = np.zeros((cc.size, *X.shape[2:]))
            x[f] = X[o3[f], self.loc[h[f]]]
            Xe.append(x)
        return net.aff[cc] + net.Sb[cc] @ Xe[1] - net.Sa[cc] @ Xe[0]


def _lower_inverse(L: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverses of a batch of lower-triangular matrices (c, m, m) by recursive halving.

    ``[[A, 0], [C, B]]^-1 = [[A^-1, 0], [-B^-1 C A^-1, B^-1]]``: batched products only.
    """
    m = L.shape[1]
    if m <= 8:  # row-by-row substitution of L X = I
        X = np.zeros_like(L)
        for i in range(m):
            X[:, i, i] = 1.0
            if i:
                X[:, i, :i] -= np.einsum("ck,ckj->cj", L[:, i, :i], X[:, :i, :i])
            X[:, i, : i + 1] /= L[:, i, i, None]
        return X
    h = m // 2
    Ai = _lower_inverse(L[:, :h, :h])
    Bi = _lower_inverse(L[:, h:, h:])
    out = np.zeros_like(L)
    out[:, :h, :h] = Ai
    out[:, h:, h:] = Bi
    out[:, h:, :h] = -Bi @ (L[:, h:, :h] @ Ai)
    return out


class _CholeskySolver:
    """Solves ``L L^T x = r`` for a batch of lower Cholesky factors ``L`` (c, m, m).

    Blocked substitution: the inverses of the diagonal blocks (``block`` x ``block``) are
    formed once; every solve is then a sequence of batched matrix products, with no loop
    over the batch (``scipy.linalg.solve_triangular`` loops over it in Python).
    """

    def __init__(self, L: NDArray[np.float64], block: int = 32) -> None:
        self.L = L
        m = L.shape[1]
        self.bounds = [(j, min(m, j + block)) for j in range(0, m, block)]
        self.dinv = [_lower_inverse(L[:, j0:j1, j0:j1]) for j0, j1 in self.bounds]

    def __call__(self, r: NDArray[np.float64]) -> NDArray[np.float64]:
        L = self.L
        y = np.empty_like(r)
        for (j0, j1), dinv in zip(self.bounds, self.dinv, strict=True):
            rhs = r[:, j0:j1]
            if j0:
                rhs = rhs - L[:, j0:j1, :j0] @ y[:, :j0]
            y[:, j0:j1] = dinv @ rhs
        x = np.empty_like(r)
        for (j0, j1), dinv in reversed(list(zip(self.bounds, self.dinv, strict=True))):
            rhs = y[:, j0:j1]
            if j1 < L.shape[1]:
                rhs = rhs - np.swapaxes(L[:, j1:, j0:j1], 1, 2) @ x[:, j1:]
            x[:, j0:j1] = np.swapaxes(dinv, 1, 2) @ rhs
        return x


def _solve_batch(
    A: NDArray[np.float64], B: NDArray[np.float64], tether: float, max_refine: int
) -> tuple[NDArray[np.float64], float]:
    """Minimum-energy solutions of the PSD systems ``A x = B`` (c, m, m), (c, m, r).

    ``A`` is Jacobi-scaled (unit or zero diagonal) and is overwritten: tether ``tau I``,
    Cholesky, refinement against the untethered matrix. Returns the solutions and the
    largest relative residual ``|B - A x| / |B|``.
    """
    y = B
    idx = np.arange(A.shape[1])
    tau = tether
    A[:, idx, idx] += tau
    while True:
        try:
            L = np.asarray(np.linalg.cholesky(A), dtype=np.float64)
            break
        except np.linalg.LinAlgError:
            if tau >= 1e-4:
                raise SolverError(
                    "cluster estimate: a cluster matrix is not positive semi-definite"
                ) from None
            A[:, idx, idx] += 99.0 * tau
            tau *= 100.0

    solve = _CholeskySolver(L)

    ynorm = np.linalg.norm(y, axis=(1, 2))
    ynorm = np.where(ynorm > 0, ynorm, 1.0)
    x = solve(y)
    res = 0.0
    for _ in range(max_refine + 1):
        r = y - (A @ x - tau * x)  # residual of the untethered system
        res = float((np.linalg.norm(r, axis=(1, 2)) / ynorm).max()) if r.size else 0.0
        if res <= REFINE_RTOL:
            break
        x = x + solve(r)
    return x, res


# ------------------------------------------------------------------------- calculator
class ClusterCalculator(Calculator):
    """Cluster estimate of order ``k`` (beyond the paper): eqn 34 or eqn 56 over its cells.

    Parameters
    ----------
    law : LinearContactLaw
    k : int
        Cluster order (contact hops); ``k = 0`` is the local estimate.
    relax_rotation : bool
        Members relax their rotations too (default; ``k = 0`` is then ``local`` with
        ``relax_rotation=True``; ``False`` gives the paper's local estimate at ``k = 0``).
    form : {"stress", "energy"}, optional
        Cell tensor from the cell stress or from the cell's spring energy; default
        ``"stress"`` with the volume average, ``"energy"`` (the only major-symmetric one)
        with the self-consistent average.
    average : {"volume", "self_consistent"}
        Eqn 34 (volume average) or the self-consistent scheme (eqn 56,
        :func:`granmod.calculators.selfconsistent.self_consistent`) over the cluster cells.
        Measured: for ``k >= 1`` the self-consistent average of cluster cells is *softer*
        than discrete and worse than ``sc`` (the medium's relaxation is counted twice, once
        in the cluster and once in the Eshelby problem); ``k = 0`` is ``sc`` with
        ``relax_rotation=True``.
    cell_volume : {"paper", "laguerre"}
    tether : float
        Relative tether of the cluster solves.
    semi_axes, tol, max_iter, acceleration, n_quad
        Options of the self-consistent scheme (``average="self_consistent"``).

    Diagnostics: ``cluster_order``, ``mean_cluster_size``, ``max_cluster_size``,
    ``cluster_residual``, ``n_void_cells``; with the self-consistent average also
    ``iterations``, ``residual``, ``mean_concentration_error``, ``symmetric_space``.

    Examples
    --------
    >>> from granmod.lattices import square
    >>> calc = ClusterCalculator(LinearContactLaw(1.0, 0.5), k=1).compute(square(3, 3))
    >>> round(float(calc.stiffness_voigt[2, 2]), 12)  # C66 = Ks / 2
    0.25
    """

    name: ClassVar[str] = "cluster"
    default_parameters: ClassVar[dict[str, Any]] = {
        "k": 1,
        "relax_rotation": True,
        "form": None,
        "average": "volume",
        "cell_volume": "paper",
        "tether": 1e-10,
        **SC_DEFAULTS,
    }
    option_specs: ClassVar[dict[str, Option]] = {
        "k": Option.integer(low=0),
        "form": Option.choice("stress", "energy", nullable=True),
        "average": Option.choice("volume", "self_consistent"),
        "tether": Option.number(low=0.0, high=1e-4, low_open=True),
        "relax_rotation": CELL_OPTIONS["relax_rotation"],
        "cell_volume": CELL_OPTIONS["cell_volume"],
        **SELF_CONSISTENT_OPTIONS,
    }

    # D102: the docstring of Calculator.calculate applies
    def calculate(  # noqa: D102
        self, packing: Packing, strains: NDArray[np.float64] | None
    ) -> CalculationOutput:
        prm = self.parameters
        if prm["average"] not in ("volume", "self_consistent"):
            raise ParameterError(
                f"average must be 'volume' or 'self_consistent', got {prm['average']!r}"
            )
        form: Form = prm["form"] or ("stress" if prm["average"] == "volume" else "energy")
        if prm["average"] == "self_consistent" and form != "energy":
            raise ParameterError(
                "average='self_consistent' needs major-symmetric cell tensors: form='energy' "
                f"(got form={form!r}, not major-symmetric for k >= 1)"
            )
        if packing.n_contacts == 0:
            raise ParameterError("the packing has no contacts: no stiffness to estimate")
        cells = cluster_cell_tensors(
            packing,
            self.law,
            prm["k"],
            relax_rotation=prm["relax_rotation"],
            form=form,
            cell_volume=prm["cell_volume"],
            tether=prm["tether"],
            keep_contact_estimates=strains is not None,
        )
        diag: dict[str, Any] = {
            "cluster_order": int(prm["k"]),
            "mean_cluster_size": float(cells.cluster_sizes.mean()),
            "max_cluster_size": int(cells.cluster_sizes.max()),
            "cluster_residual": cells.max_residual,
            "n_void_cells": cells.n_void,
        }
        d, n = packing.dim, packing.n_particles
        H = None
        if prm["average"] == "volume":
            C = cells.effective_stiffness
        else:
            from .selfconsistent import self_consistent_with

            sc = self_consistent_with(cells.stiffness, cells.volumes, prm, self.law)
            C = sc.stiffness
            H = sc.concentration()
            diag.update(
                iterations=sc.iterations,
                residual=sc.residual,
                mean_concentration_error=sc.mean_concentration_error,
                symmetric_space=sc.symmetric_space,
            )
        fields: dict[str, NDArray[np.float64]] = {}
        if strains is not None:
            L = strains.shape[0]
            e = np.broadcast_to(strains.reshape(L, 1, d * d), (L, n, d * d))
            if H is not None:
                e = np.einsum("nab,Lb->Lna", H, strains.reshape(L, d * d), optimize=True)
            fields = cluster_fields(packing, cells, e.reshape(L, n, d, d))
            if H is not None:
                fields["concentration"] = H
        return CalculationOutput(C, fields, diag)


def cluster_fields(
    packing: Packing, cells: ClusterCells, cell_strains: NDArray[np.float64]
) -> dict[str, NDArray[np.float64]]:
    """Result fields for (L, N, d, d) cell strains ``eps^n``.

    Cell stress ``C^n eps^n`` (eqn 26), its volume average (eqn 30), the particle's own
    fluctuation, and at every contact the mean of the two cluster estimates
    ``delta = 1/2 (D^a eps^a + D^b eps^b)`` (``b`` relative to ``a``) with its forces.
    """
    d, n = packing.dim, packing.n_particles
    L = cell_strains.shape[0]
    e = cell_strains.reshape(L, n, d * d)
    q = np.einsum("nqa,Lna->Lnq", cells.relaxation, e, optimize=True)
    out = {**cells.cell_fields(cell_strains), "displacement": q[..., :d]}
    if cells.relax_rotation:
        out["rotation"] = q[..., d:] / cells.radii[None, :, None]
    if cells.end_displacements is not None and packing.n_contacts:
        De = cells.end_displacements
        a, b = packing.contacts[:, 0], packing.contacts[:, 1]
        delta = 0.5 * (
            np.einsum("cja,Lca->Lcj", De[0::2], e[:, a], optimize=True)
            + np.einsum("cja,Lca->Lcj", De[1::2], e[:, b], optimize=True)
        )
        out.update(contact_fields(packing.normals, cells.kn, cells.ks, delta))
    return out


__all__ = [
    "ClusterCalculator",
    "ClusterCells",
    "cluster_cell_tensors",
    "cluster_fields",
    "cluster_members",
    "single_threaded_blas",
]
