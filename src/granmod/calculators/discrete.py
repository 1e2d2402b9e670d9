"""The discrete ("computer simulation") method: exact static solve of the bonded network.

A mean displacement gradient ``eps_kl = d phi_l / d x_k`` is imposed on the periodic cell;
the unknowns are the periodic fluctuation of every particle translation ``u`` (``d`` per
particle) and every rotation ``omega`` (1 in 2D, 3 in 3D); the spring energy
``1/2 sum_c delta . K . delta`` with (eqn 1, docs/theory.md §2)

    delta_j = eps_kj l_k + u^b_j - u^a_j + (omega^b x r^b - omega^a x r^a)_j,

``l = x_b + H s - x_a`` and the arms ``r^a = l R_a/(R_a+R_b)``, ``r^b = -l R_b/(R_a+R_b)``,
is minimised (eqns 8-9, with periodic boundary conditions by default). One sparse Cholesky
factorisation serves all ``d**2`` unit load cases of the non-symmetric strain space.

Boundary conditions (``boundary``; docs/theory.md §4.1, §4.5)
    ``"periodic"`` (default): the fluctuation is periodic, every contact across the cell's
    walls is kept. ``"displacement"``: the paper's computer simulation, eqn 10 (``u = X eps``
    at the centroid of every boundary particle). Reading taken: the boundary particles are
    those whose centres lie within ``boundary_layer`` of a cell wall (default one mean
    diameter ``2 R0``, the particles touching the walls; :func:`boundary_particles`), not the
    convex-hull particles (in a dense packing the hull leaves particles just inside it free).
    Their translations are held at the affine motion (no translation unknowns); their
    rotations are free (``boundary_rotation="free"``, default: eqn 10 prescribes none, and
    their moments are zero) or held at the spin of the mean displacement gradient
    (``"affine"``). The interior is solved exactly by the same stages; held particles are
    never pruned and pin their piece. No fluctuation crosses a wall (the layer moves
    affinely); a contact across a wall joins two held particles and is kept as their contact
    with the affinely moving material beyond the wall, so that ``C`` is the mean stress over
    the cell's volume ``V`` and a lattice whose affine motion is exact reproduces its
    stiffness (cutting those contacts would bias ``C`` by a surface term no volume cancels).
    Holding translations constrains the periodic fluctuation: ``C_displacement -
    C_periodic`` is positive semi-definite.

Effective stiffness
    ``C = (1/V) D^T K D`` where ``D`` (``M d x d**2``) holds the relative displacements of the
    ``d**2`` unit load cases at equilibrium: the Gram (energy) form, which is symmetric and
    positive semi-definite by construction, its error is quadratic in the solver error, and it
    keeps full relative accuracy on soft modes (``Ks/Kn = 1e-12``) where ``A^T K A - F^T X``
    would cancel catastrophically. The stress form ``(1/V) sum_c l (x) f`` equals it at
    equilibrium; their difference is reported (``stress_energy_mismatch``). An antisymmetric
    strain is a rigid rotation that a uniform ``omega`` cancels exactly (``delta = 0``), so C
    is projected onto symmetric strains; the size of what that removes is reported
    (``antisymmetric_residual``), a check of the solve.

Scaling (conditioning)
    Lengths are divided by the mean radius ``R0`` and stiffnesses by the mean ``Kn``; the
    rotation unknown is ``theta = R_n omega / R0`` (a rotation times the particle's own
    radius), so that every entry of the kinematic matrix ``[I, T(r/R)]`` is O(1) whatever the
    radii and the length unit. The factorised matrix is ``K + tau diag(K)`` (``tau`` =
    ``tether``, default 1e-10): the tether is relative to every unknown's own stiffness, i.e.
    Jacobi-scaled, so that rotations stiffened only by ``Ks = 1e-12 Kn`` are as well resolved
    as translations. Every solve is then refined by conjugate gradients on ``K`` itself, with
    the factorisation as preconditioner (:func:`granmod.solvers.solve_consistent`), to a
    relative residual ``|K x - b| / |f_affine|`` of ``1e-13`` (``f_affine``: the contact
    forces of the affine field of that load case); above ``residual_tol`` (1e-10) a
    :class:`SolverError` is raised. Large 3D systems are factorised in single precision
    (``precision``; ``tau >= 1e-6`` there), which halves the factorisation's time and memory;
    the refinement in double precision reaches the same residual in a few more iterations.

Null spaces (docs/theory.md §4.3), each handled exactly
    * particles without contacts, with one contact, or (frictionless contacts only) with
      ``k <= d`` contacts of independent normals are pruned, iteratively (dangling chains):
      their own DOFs can bring the stiff part of every one of their contacts to zero, so their
      contacts carry no force in the minimum-energy state. Their displacements are
      reconstructed afterwards (back-substitution, stage by stage), so that the reported
      relative displacements are those of an exact minimiser;
    * connected pieces that do not wrap around the periodic cell (finite clusters) deform
      affinely at zero energy and are removed (and reconstructed: ``u = -eps^T y``);
    * the rigid translation of every remaining piece is removed by pinning one particle;
    * ``Ks = 0`` everywhere: no rotational DOF is modelled; a particle whose contacts all have
      ``Ks = 0`` has no rotational DOF;
    * what remains (floppy mechanisms of the core network) is a consistent singular system:
      the tether makes it definite, and conjugate gradients converge to a solution (the null
      space is not excited), with the residual checked.

    A strain mode the network cannot carry has a zero eigenvalue of C: modes with
    ``lambda <= zero_modulus_rtol * lambda_ref`` (default 1e-18; ``lambda_ref`` the largest
    eigenvalue of the uniform-strain stiffness, the scale of the springs, so that a network
    whose whole stiffness collapsed is recognised too; resolved from the singular values
    of ``K^1/2 D``, which are accurate to ``eps * s_max``) are projected out, entries of C
    below that threshold are set to exactly 0, and a :class:`MechanismWarning` names them.

Diagnostics: ``n_rattlers_mechanical`` and, the same count under its older name,
``n_rattlers`` (pruned particles, including those without contacts: they depend on the
contact law, and differ from the packing's ``n_rattlers_geometric``, which counts particles
with fewer than d + 1 contacts),
``n_cluster_particles`` (in finite clusters), ``n_floppy_modes`` (zero-energy modes of the
fluctuation system beyond the global translation: exact, from the rank of a pivoted
Cholesky factorisation (LAPACK ``dpstrf``, tolerance 1e-12) of the Jacobi-scaled dense
stiffness, when the system has at most 1500 DOFs, else the lower bound ``max(0, maxwell_count)``;
``floppy_modes_exact`` tells which), ``maxwell_count`` (``d N_eff + n_rot - sum_c rank K_c -
d``: floppy modes minus states of self-stress), ``n_zero_modes`` (strain modes not carried),
``carries_compression``, ``carries_shear``, ``max_residual``, ``solver``, timings (s):
``time_assembly``, ``time_factorisation`` (the factorisation itself), ``time_solver_startup``
(loading the PARDISO library, paid by the first factorisation of a process; 0 after),
``time_solve`` (refinement and back-substitution), ``time_fields``.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp
import xarray as xr
from numpy.typing import NDArray
from scipy.linalg.lapack import dpstrf
from scipy.sparse.csgraph import breadth_first_order, connected_components

from .. import iterative, progress, solvers
from .._trees import path_sums
from ..cells import cell_volumes
from ..errors import GranmodWarning, MechanismWarning, ParameterError, SolverError
from ..laws import LinearContactLaw, contact_stiffness_tensors
from ..network import (
    ContactNetwork,
    affine_map,
    contact_cell_stresses,
    contact_fields,
    end_incidence,
    rotation_components,
)
from ..packing import Packing
from ..prestress import add_geometric_forces, geometric_energy, pair_hessian
from ..results import CalculationOutput
from ..tensors import VOIGT_NAMES, symmetric_projector, voigt_to_full
from .base import Calculator
from .options import FRACTION, Option

#: Boundary conditions of the discrete method (``boundary``).
BOUNDARIES = ("periodic", "displacement")
#: Rotations of the boundary layer under ``boundary="displacement"`` (``boundary_rotation``).
BOUNDARY_ROTATIONS = ("free", "affine")
#: Largest number of DOFs for which the floppy modes are counted exactly (dense eigenvalues).
DENSE_FLOPPY_LIMIT = 1500
#: Relative residual ``|K x - f| / |f_affine|`` to which ``solver="iterative"`` iterates its
#: recursively updated residual: a tenth of the default ``residual_tol`` (the true residual
#: is checked against that).
ITERATIVE_RTOL = 1e-11
#: Restarts of block CG from the true residual where it stayed above ``residual_tol``.
ITERATIVE_RESTARTS = 2


def _iterate_to(
    product: iterative.Operator,
    M: iterative.Operator,
    rhs: NDArray[np.float64],
    scale: NDArray[np.float64],
    target: float,
    max_iter: int,
    done: int,
) -> tuple[NDArray[np.float64], int]:
    """Block CG on ``K dx = rhs`` until every column's residual over ``scale`` is ``target``.

    Returns ``dx`` and the iterations taken (at most ``max_iter``); ``done`` iterations
    before this run only number the progress reports.
    """
    dx = np.zeros_like(rhs)
    steps = 0
    for steps, (x, r, _) in enumerate(
        iterative.block_conjugate_gradients(product, M, rhs, max_iter), start=1
    ):
        dx = x
        residual = iterative.column_norms(r) / scale
        if (done + steps) % 10 == 0:
            progress.report(f"iteration {done + steps}, residual {residual.max():.2g}")
        if residual.max() <= target:
            break
    return dx, steps


# ------------------------------------------------------------------------------ pruning
def _prune(n_particles: int, a, b, tangential, normals, dim: int, fixed=None):
    """Iterated removal of particles whose own DOFs can relax all their contacts.

    ``fixed`` (N,) bool: particles whose translations are prescribed (never pruned).

    Returns ``stage_p`` (N,) and ``stage_c`` (M,): the pruning stage of every particle and
    contact (-1: kept), and the number of stages. Candidates adjacent to a candidate of
    smaller index wait for the next stage, so that no contact joins two particles of the same
    stage (back-substitution then needs no ordering inside a stage).
    """
    N, M = n_particles, a.shape[0]
    alive_c = np.ones(M, bool)
    stage_p = np.full(N, -1)
    stage_c = np.full(M, -1)
    self_c = a == b
    s = 0
    while True:
        ac = alive_c
        cnt = np.bincount(a[ac], minlength=N) + np.bincount(b[ac], minlength=N)
        act = ac & tangential
        nst = np.bincount(a[act], minlength=N) + np.bincount(b[act], minlength=N)
        nself = np.bincount(a[ac & self_c], minlength=N)
        alive_p = stage_p < 0 if fixed is None else (stage_p < 0) & ~fixed
        cand = alive_p & ((cnt <= 1) | ((nst == 0) & (nself == 0) & (cnt <= dim)))
        few = cand & (cnt >= 2)
        if few.any():
            cid = np.flatnonzero(ac)
            ends = np.concatenate([a[cid], b[cid]])
            cc = np.concatenate([cid, cid])
            sel = few[ends]
            pid, cc = ends[sel], cc[sel]
            order = np.argsort(pid, kind="stable")
            pid, cc = pid[order], cc[order]
            idx = np.flatnonzero(few)
            slot = np.searchsorted(idx, pid)
            first = np.searchsorted(pid, idx)
            row = np.arange(pid.size) - first[slot]
            mats = np.zeros((idx.size, dim, dim))
            mats[slot, row] = normals[cc]
            rank = np.linalg.matrix_rank(mats, tol=1e-8)
            cand[idx[rank < cnt[idx]]] = False
        if not cand.any():
            break
        both = ac & ~self_c & cand[a] & cand[b]
        cand[np.maximum(a[both], b[both])] = False
        stage_p[cand] = s
        kill = ac & (cand[a] | cand[b])
        stage_c[kill] = s
        alive_c &= ~kill
        s += 1
    return stage_p, stage_c, s


def _periodic_components(N: int, a, b, shifts, keep_c, keep_p):
    """Connected pieces of the kept network and whether each wraps around the cell.

    Returns ``labels`` (N,; -1 for particles not kept), ``w`` (N, d) integer image of every
    particle in an unwrapped spanning tree (``y = x + H w``), ``z`` (M, d) the lattice
    vector a contact closes (0 inside a finite cluster), and ``periodic`` (n_comp,) bool.
    """
    d = shifts.shape[1]
    ne = keep_c & (a != b)
    ea, eb = a[ne], b[ne]
    graph = sp.coo_matrix((np.ones(ea.size), (ea, eb)), shape=(N, N)).tocsr()
    _, lab = connected_components(graph, directed=False)
    labels = np.where(keep_p, lab, -1)
    kept = np.flatnonzero(keep_p)
    _, comp_idx = np.unique(labels[kept], return_inverse=True)
    labels[kept] = comp_idx
    n_comp = int(comp_idx.max()) + 1 if kept.size else 0
    reps = kept[np.unique(comp_idx, return_index=True)[1]] if kept.size else kept
    # BFS from a virtual root joined to one particle of every piece
    ra = np.concatenate([ea, np.full(reps.size, N)])
    rb = np.concatenate([eb, reps])
    g2 = sp.coo_matrix((np.ones(ra.size), (ra, rb)), shape=(N + 1, N + 1)).tocsr()
    order, pred = breadth_first_order(g2, N, directed=False, return_predecessors=True)
    parent = np.where(pred >= 0, pred, np.arange(N + 1))
    step = np.zeros((N + 1, d), np.int64)
    tree = np.flatnonzero((pred >= 0) & (pred < N))
    if tree.size:
        lo, hi = np.minimum(ea, eb), np.maximum(ea, eb)
        keys = lo * N + hi
        ukeys, first = np.unique(keys, return_index=True)
        eid = np.flatnonzero(ne)[first]
        p = pred[tree]
        kk = np.minimum(p, tree) * N + np.maximum(p, tree)
        c = eid[np.searchsorted(ukeys, kk)]
        step[tree] = np.where((a[c] == p)[:, None], shifts[c], -shifts[c])
    w = path_sums(order, parent, step)[:N]
    z = shifts - w[b] + w[a]
    hasz = keep_c & np.any(z != 0, axis=1)
    periodic = np.bincount(labels[a[hasz]], minlength=n_comp) > 0
    return labels, w, z, periodic


@dataclass
class _Mechanisms:
    n_zero: int
    null_voigt: NDArray[np.float64]
    carries_compression: bool
    carries_shear: bool


def _clean_stiffness(R: NDArray[np.float64], d: int, rtol: float, s_ref: float):
    """Stiffness ``R^T R`` on symmetric strains with its zero modes made exactly zero.

    A symmetric strain mode is a zero mode when its singular value in the square-root form
    ``R P`` is at most ``sqrt(rtol) * s_ref``, ``s_ref`` the largest singular value of the
    uniform-strain (affine) square-root form: the scale of the network's springs, which stays
    meaningful when the relaxed stiffness itself has collapsed (no rigid backbone).
    """
    P = voigt_to_full(d)
    nv = P.shape[1]
    C = R.T @ R
    Psym = symmetric_projector(d)  # onto symmetric strains (full space)
    RP = R @ P
    s = np.linalg.svd(RP, compute_uv=False) if RP.size else np.zeros(0)
    smax = float(s.max()) if s.size else 0.0
    _, sv, vt = (
        np.linalg.svd(RP)
        if RP.shape[0] >= nv
        else np.linalg.svd(np.vstack([RP, np.zeros((nv - RP.shape[0], nv))]))
    )
    thr = np.sqrt(rtol) * max(s_ref, smax)
    null = sv <= thr if smax > 0 else np.ones(nv, bool)
    W0 = vt[null].T.copy()
    W0[np.abs(W0) < 1e-10] = 0.0
    Q = Psym.copy()
    if W0.shape[1]:
        E0 = np.linalg.qr(P @ W0)[0]
        Q = Psym - E0 @ E0.T
    C = Q @ C @ Q
    cmax = max(np.abs(C).max() if C.size else 0.0, s_ref**2)
    C[np.abs(C) <= rtol * cmax] = 0.0
    # what the network carries (from the accurate square-root form)
    iso = np.zeros(nv)
    iso[:d] = 1.0
    e_iso = np.linalg.norm(RP @ iso) / np.linalg.norm(iso)
    dev = np.linalg.svd(iso[None, :])[2][1:].T  # orthonormal basis of traceless strains
    s_dev = np.linalg.svd(RP @ dev, compute_uv=False).min() if smax > 0 else 0.0
    mech = _Mechanisms(
        n_zero=int(null.sum()),
        null_voigt=W0,
        carries_compression=bool(smax > 0 and e_iso > thr),
        carries_shear=bool(smax > 0 and s_dev > thr),
    )
    return C, mech


# ------------------------------------------------------------------ boundary layer
def wall_distances(packing: Packing) -> NDArray[np.float64]:
    """(N,) distance of every particle centre from the nearest wall of the periodic cell.

    The walls are the faces of the cell's parallelepiped ``{H s : 0 <= s < 1}``; a centre
    at fractional coordinates ``s`` (wrapped into the cell) is ``min(s_i, 1 - s_i) /
    |row i of H^-1|`` from the pair of faces ``i`` (packing length unit).
    """
    Hinv = np.linalg.inv(packing.cell)
    frac = np.mod(packing.positions @ Hinv.T, 1.0)
    gap = np.minimum(frac, 1.0 - frac) / np.linalg.norm(Hinv, axis=1)[None, :]
    return gap.min(axis=1)


def boundary_particles(packing: Packing, thickness: float) -> NDArray[np.bool_]:
    """(N,) particles whose centres lie within ``thickness`` of a cell wall (eqn 10's layer).

    Parameters
    ----------
    packing : Packing
    thickness : float
        Layer thickness, in the packing's length unit (> 0).

    Examples
    --------
    >>> from granmod.lattices import square
    >>> int(boundary_particles(square(4, 4), 1.0).sum())  # centres 0.5 and 1.5 from a wall
    12
    """
    if not (np.isfinite(thickness) and thickness > 0):
        raise ParameterError(f"boundary_layer must be a positive length, got {thickness!r}")
    return wall_distances(packing) <= thickness


def spin_rotations(radii: NDArray[np.float64], dim: int) -> NDArray[np.float64]:
    """(N, r, d²) scaled rotations ``theta = R omega / R0`` of the unit displacement gradients.

    ``omega`` is the spin of the mean displacement gradient ``eps_kl = d u_l / d x_k``: in 2D
    ``(eps_xy - eps_yx) / 2``, in 3D ``omega_i = e_ijk eps_jk / 2`` (0 for a symmetric
    strain). ``radii`` are in units of ``R0``.
    """
    r = rotation_components(dim)
    spin = np.zeros((r, dim * dim))
    if dim == 2:
        spin[0, 1], spin[0, 2] = 0.5, -0.5
    else:
        for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
            spin[i, j * 3 + k], spin[i, k * 3 + j] = 0.5, -0.5
    return radii[:, None, None] * spin[None]


# ------------------------------------------------------------------- reduced problem
@dataclass(frozen=True)
class NetworkReduction:
    """The exact reductions of the fluctuation problem (docs/theory.md, "Null spaces").

    Attributes
    ----------
    stage_p, stage_c : (N,) and (M,) int arrays
        Pruning stage of every particle and contact (-1: kept).
    n_stages : int
    finite_p : (N,) bool array
        Particles of the kept pieces that do not wrap around the cell (finite clusters).
    images : (N, d) int array
        Image of every particle in an unwrapped spanning tree of its piece.
    periodic : (n_pieces,) bool array
        Whether each kept piece wraps around the cell.
    core_c : (M,) bool array
        The load-bearing contacts (the core network).
    has_translation, has_rotation : (N,) bool arrays
        Particles with translation unknowns (the core minus one pin per piece) and rotation
        unknowns (an end of a frictional core contact).
    """

    stage_p: NDArray[np.int64]
    stage_c: NDArray[np.int64]
    n_stages: int
    finite_p: NDArray[np.bool_]
    images: NDArray[np.int64]
    periodic: NDArray[np.bool_]
    core_c: NDArray[np.bool_]
    has_translation: NDArray[np.bool_]
    has_rotation: NDArray[np.bool_]

    @property
    def n_rattlers(self) -> int:
        """Pruned particles (without contacts, dangling, or frictionless and under-braced)."""
        return int((self.stage_p >= 0).sum())


def reduce_network(
    net: ContactNetwork,
    tangential: NDArray[np.bool_],
    fixed: NDArray[np.bool_] | None = None,
    fixed_rotation: bool = False,
) -> NetworkReduction:
    """Prune danglers, find finite clusters and pin one particle of every periodic piece.

    Parameters
    ----------
    net : ContactNetwork
        All the bonded contacts.
    tangential : (M,) bool array
        Contacts with ``Ks > 0``.
    fixed : (N,) bool array, optional
        Particles whose translations are prescribed (the boundary layer of the displacement
        boundary): never pruned, without translation unknowns; a piece holding one is
        anchored (neither a finite cluster nor pinned).
    fixed_rotation : bool
        The ``fixed`` particles' rotations are prescribed too (no rotation unknowns).
    """
    n, a, b = net.n_particles, net.tail, net.head
    stage_p, stage_c, n_stages = _prune(n, a, b, tangential, net.normals, net.dim, fixed)
    keep_p, keep_c = stage_p < 0, stage_c < 0
    labels, images, _z, periodic = _periodic_components(n, a, b, net.shifts, keep_c, keep_p)
    anchored = periodic.copy()
    if fixed is not None and periodic.size:
        anchored |= np.bincount(labels[keep_p & fixed], minlength=periodic.size) > 0
    if periodic.size:
        finite_p = keep_p & ~anchored[np.maximum(labels, 0)]
    else:
        finite_p = np.zeros(n, bool)
    core_p = keep_p & ~finite_p
    core_c = keep_c & core_p[a]
    has_r = np.zeros(n, bool)
    if net.rotations:
        rc = core_c & tangential
        has_r[a[rc]] = True
        has_r[b[rc]] = True
    has_t = core_p.copy()
    free_piece = core_p
    if fixed is not None:
        # a piece anchored by a held particle needs no pin; one wrapping the cell without
        # touching the layer keeps one
        held = np.bincount(labels[keep_p & fixed], minlength=periodic.size) > 0
        free_piece = core_p & ~held[np.maximum(labels, 0)]
        has_t &= ~fixed
        if fixed_rotation:
            has_r &= ~fixed
    pieces = labels[free_piece]
    if pieces.size:
        has_t[np.flatnonzero(free_piece)[np.unique(pieces, return_index=True)[1]]] = False
    return NetworkReduction(
        stage_p, stage_c, n_stages, finite_p, images, periodic, core_c, has_t, has_r
    )


@dataclass(frozen=True)
class FluctuationSystem:
    """The reduced fluctuation problem ``K x = f`` of the unit strains (lengths / ``R0``).

    Attributes
    ----------
    network : ContactNetwork
        Every bonded contact, lengths divided by ``R0``.
    reduction : NetworkReduction
    core : ContactNetwork
        The load-bearing contacts.
    stiffness, sqrt_stiffness : (Mc, d, d) arrays
        Contact stiffnesses of the core contacts (divided by the mean ``Kn``) and their
        square roots.
    upper : scipy.sparse.csr_matrix or None
        Upper triangle of ``K`` (sorted, diagonal stored); None when the system was
        assembled for matrix-free products only (:attr:`energy_operator`).
    dof : (N, p) int array
        Unknown of every particle component (-1: none).
    rhs : (ndof, d²) array
        Affine forces ``f`` of the unit strains.
    force_scale : (d²,) array
        Norm of the contact forces of the affine field of each load case (residual scale).
    energy_operator : scipy.sparse.csr_matrix or None
        (Mc d, ndof) ``W`` of the core (:meth:`ContactNetwork.energy_operator`): ``K = W^T
        W``, and ``G_0 + W x`` is the energy factor of the unknowns ``x``. None where only
        the factorised matrix is used (the direct discrete solve: not kept through the
        factorisation, whose peak memory it would raise).
    fixed_energy_factor : (Mc d, d²) array
        ``G_0 = K^1/2 D_0`` of the affine (plus prescribed) part of the field; ``f = -W^T
        G_0``.
    prescribed : (N, p, d²) array or None
        Prescribed part of the particle unknowns (nonzero only on components that are not
        unknowns: the boundary rotations held at the mean spin), added to every solution.
    geometric : (Mc, d, d) array or None
        Geometric (prestress) stiffness ``-(f/|l|)(I - n n)`` of the core contacts, acting on
        the relative displacement of the centres, already in ``upper`` and ``rhs``
        (:func:`add_prestress`); None without prestress.
    """

    network: ContactNetwork
    reduction: NetworkReduction
    core: ContactNetwork
    stiffness: NDArray[np.float64]
    sqrt_stiffness: NDArray[np.float64]
    upper: sp.csr_matrix | None
    dof: NDArray[np.int64]
    rhs: NDArray[np.float64]
    force_scale: NDArray[np.float64]
    energy_operator: sp.csr_matrix | None
    fixed_energy_factor: NDArray[np.float64]
    prescribed: NDArray[np.float64] | None = None
    geometric: NDArray[np.float64] | None = None

    @property
    def matrix_free_operator(self) -> sp.csr_matrix:
        """:attr:`energy_operator`, or a :class:`~granmod.errors.SolverError` if not kept."""
        if self.energy_operator is None:
            raise SolverError("discrete: the fluctuation system was built without its W")
        return self.energy_operator

    @property
    def assembled_upper(self) -> sp.csr_matrix:
        """:attr:`upper`, or a :class:`~granmod.errors.SolverError` if it was not assembled."""
        if self.upper is None:
            raise SolverError("discrete: the fluctuation system was built without its matrix")
        return self.upper

    @property
    def ndof(self) -> int:
        """Number of unknowns."""
        return int(self.dof.max()) + 1 if self.dof.size else 0

    def particle_field(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """(N, p, q) particle unknowns of the (ndof, q) solution ``x`` (plus the prescribed)."""
        xp = self.network.gather(self.dof, x, x.shape[1:])
        return xp if self.prescribed is None else xp + self.prescribed

    def core_relative_displacements(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """(Mc, d, q) relative displacements of the core contacts under ``x`` (eqn 1)."""
        return self.core.relative_displacements(self.particle_field(x))

    def energy_factor(
        self, x: NDArray[np.float64], load: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """``G = K^1/2 D = G_0 B + W x`` (Mc d, q): the energy of the trial field is ``G^T G / 2``.

        ``x`` (ndof, q) holds the unknowns of the ``q`` load cases ``load`` (d², q): the unit
        strains each is made of (default: the ``d²`` unit strains themselves).
        """
        g0 = self.fixed_energy_factor if load is None else self.fixed_energy_factor @ load
        return g0 + iterative.sparse_product(self.matrix_free_operator, x)

    def stiffness_matrix(self) -> sp.csr_matrix:
        """The full symmetric ``K`` (from :attr:`upper`, or ``W^T W`` if not assembled)."""
        if self.upper is not None:
            return solvers.full_from_upper(self.upper)
        W = self.matrix_free_operator
        return (W.T @ W).tocsr()

    def diagonal_blocks(self) -> NDArray[np.float64]:
        """(N, p, p) every particle's diagonal block of ``K`` (held components included)."""
        return self.core.diagonal_blocks(self.stiffness)

    def centre_relative_displacements(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """(Mc, d, q) relative displacements of the core contacts' centres (no rotations)."""
        return centre_kinematics(self.core).relative_displacements(self.particle_field(x))


def _preconditioner_geometry(
    system: FluctuationSystem,
    packing: Packing,
    name: str,
    length_scale: float,
    max_aggregates: float | None,
) -> tuple[NDArray[np.float64], NDArray[np.int64] | None, NDArray[np.int64] | None]:
    """Positions (system units), aggregates and strained rows of ``W`` for ``name``.

    ``"two-level"``: box aggregates of the cell (:func:`granmod.iterative.box_aggregates`,
    about :data:`~granmod.iterative.AGGREGATE_SIZE` particles each and at most
    ``max_aggregates``, by default :data:`~granmod.iterative.MAX_AGGREGATES`) and positions
    wrapped into the cell (consistent within a box); else the unwrapped positions of the
    pieces and no aggregates.
    """
    d = packing.dim
    if name != "two-level":
        y = (packing.positions + system.reduction.images @ packing.cell.T) / length_scale
        return y, None, None
    frac = (packing.positions @ np.linalg.inv(packing.cell).T) % 1.0
    y = frac @ packing.cell.T / length_scale  # wrapped: consistent within a box
    most = iterative.MAX_AGGREGATES[d] if max_aggregates is None else max_aggregates
    per_box = max(iterative.AGGREGATE_SIZE[d], packing.n_particles / most)
    aggregates = iterative.box_aggregates(frac, per_box)
    return y, aggregates, iterative.strained_rows(system.core, aggregates, system.dof)


def system_preconditioner(
    system: FluctuationSystem,
    packing: Packing,
    name: str,
    length_scale: float,
    K: sp.csr_matrix | None = None,
    max_aggregates: float | None = None,
    dtype: type = np.float64,
) -> iterative.Operator:
    """The preconditioner ``name`` (:data:`granmod.iterative.PRECONDITIONERS`) of ``system``.

    ``"jacobi"`` and ``"two-level"`` take the diagonal blocks of the contacts (from ``K``,
    the full symmetric matrix, where it is given: it may hold more than ``W^T W``, e.g. the
    geometric stiffness of prestress) and, for ``"two-level"``, box aggregates of the cell
    (:func:`_preconditioner_geometry`); ``"amg"`` needs ``K``. Positions are divided by
    ``length_scale`` (the system's length unit). It takes and returns blocks of ``dtype``
    (:data:`granmod.iterative.FLOAT_TYPES`).
    """
    y, aggregates, strained = _preconditioner_geometry(
        system, packing, name, length_scale, max_aggregates
    )

    def blocks() -> NDArray[np.float64]:  # computed where the preconditioner needs them
        if K is not None:
            return iterative.diagonal_blocks_of(K, system.dof)
        return system.diagonal_blocks()

    ops = iterative.NetworkOperators(
        dof=system.dof,
        positions=y,
        radii=packing.radii / length_scale,
        rotations=system.network.rotations,
        K=K,
        W=system.energy_operator,
        blocks=blocks if name in ("jacobi", "two-level") else None,
        aggregates=aggregates,
        strained_rows=strained,
        dtype=dtype,
    )
    return iterative.preconditioner(name, ops)


class FamilyPreconditioner:
    """The preconditioner ``name`` of every law of a :class:`LawFamilySystem`.

    Built once: the block-Jacobi pattern, both parts of the diagonal blocks and, for
    ``"two-level"``, the coarse space and both parts of its matrix; a law's preconditioner
    then inverts ``B_n + beta B_t`` and factorises ``P^T K_n P + beta P^T K_t P``. The same
    operator as :func:`system_preconditioner` of the law's system, to round-off.

    Parameters
    ----------
    family : LawFamilySystem
    packing : Packing
    name : {"jacobi", "two-level", "none"}
    length_scale : float
        The systems' length unit.
    max_aggregates : float, optional
        As for :func:`system_preconditioner`.
    """

    #: The preconditioners a family builds from its parts (``"amg"`` needs each law's K).
    NAMES: ClassVar[tuple[str, ...]] = ("jacobi", "two-level", "none")

    def __init__(
        self,
        family: LawFamilySystem,
        packing: Packing,
        name: str,
        length_scale: float,
        max_aggregates: float | None = None,
    ) -> None:
        if name not in self.NAMES:
            raise ParameterError(f"a law family's preconditioner is one of {self.NAMES}: {name!r}")
        self.name = name
        normal, tangential = family.normal, family.tangential
        if name == "none":
            return

        def smoother_parts() -> tuple[iterative.BlockJacobi, tuple[NDArray[np.float64], ...]]:
            blocks = iterative.built_concurrently(
                normal.diagonal_blocks, tangential.diagonal_blocks
            )
            return iterative.BlockJacobi(normal.dof), blocks

        # the coarse space and both parts of its matrix beside the block pattern and both
        # parts of the blocks
        coarse, smoother = iterative.built_concurrently(
            lambda: self._coarse_parts(family, packing, length_scale, max_aggregates),
            smoother_parts,
        )
        self.coarse = coarse
        self.jacobi, self.blocks = smoother

    def _coarse_parts(
        self,
        family: LawFamilySystem,
        packing: Packing,
        length_scale: float,
        max_aggregates: float | None,
    ) -> tuple[iterative.CoarseSpace, tuple[sp.csr_matrix, sp.csr_matrix]] | None:
        """``"two-level"``'s coarse space and both parts of its matrix (else None)."""
        if self.name != "two-level":
            return None
        normal, tangential = family.normal, family.tangential
        y, aggregates, rows = _preconditioner_geometry(
            normal, packing, self.name, length_scale, max_aggregates
        )
        assert aggregates is not None
        space = iterative.CoarseSpace(
            normal.dof, y, packing.radii / length_scale, normal.network.rotations, aggregates
        )
        parts = (
            space.matrix(normal.matrix_free_operator, rows),
            space.matrix(tangential.matrix_free_operator, rows),
        )
        return space, parts

    def at(self, beta: float, dtype: type = np.float64) -> iterative.Operator:
        """The preconditioner of the law ``beta`` (its coarse factor beside its blocks).

        It takes and returns blocks of ``dtype`` (:data:`granmod.iterative.FLOAT_TYPES`).
        """
        if self.name == "none":
            return lambda r: r

        def smoother() -> iterative.Operator:
            return self.jacobi.operator(self.blocks[0] + beta * self.blocks[1], dtype)

        if self.coarse is None:
            return smoother()
        space, (normal, tangential) = self.coarse
        return iterative.additive_two_level(
            lambda: space.correction((normal + beta * tangential).tocsr(), dtype), smoother
        )


def assemble_system(
    net: ContactNetwork,
    reduction: NetworkReduction,
    kn: NDArray[np.float64],
    ks: NDArray[np.float64],
    prescribed: NDArray[np.float64] | None = None,
    *,
    assemble: bool = True,
    keep_energy_operator: bool = True,
) -> FluctuationSystem:
    """Stiffness and affine forces of the core network for (M,) scaled ``kn``, ``ks``.

    ``prescribed`` (N, p, d²): values of the components that are not unknowns (zero where
    they are); its contact forces join the affine ones on the right-hand side. With
    ``assemble=False`` the sparse matrix is not built (matrix-free products through
    :attr:`FluctuationSystem.energy_operator`); with ``keep_energy_operator=False`` (the
    discrete solve) ``W`` serves the right-hand side only and is not kept. A system that
    keeps ``W`` numbers its unknowns in the core's
    :meth:`~granmod.network.ContactNetwork.locality_order`, for the cache of its products
    (a factorisation orders the unknowns itself).
    """
    if not (assemble or keep_energy_operator):
        raise ValueError("assemble_system: a system without its matrix needs its W")
    ci = np.flatnonzero(reduction.core_c)
    core = net.subset(ci)
    K = contact_stiffness_tensors(core.normals, kn[ci], ks[ci])
    has_t, has_r = reduction.has_translation, reduction.has_rotation
    order = core.locality_order() if keep_energy_operator else None
    if assemble:
        upper, dof = core.assemble_upper(K, has_t, has_r, order)
    else:
        upper = None
        dof = core.dof_numbering(has_t, has_r, order)
    sqrt_k = contact_stiffness_tensors(core.normals, np.sqrt(kn[ci]), np.sqrt(ks[ci]))
    W = core.energy_operator(sqrt_k, dof)
    system = _system_of(net, reduction, core, dof, K, sqrt_k, W, prescribed)
    return replace(system, upper=upper, energy_operator=W if keep_energy_operator else None)


def _system_of(
    net: ContactNetwork,
    reduction: NetworkReduction,
    core: ContactNetwork,
    dof: NDArray[np.int64],
    K: NDArray[np.float64],
    sqrt_k: NDArray[np.float64],
    W: sp.csr_matrix,
    prescribed: NDArray[np.float64] | None = None,
) -> FluctuationSystem:
    """The matrix-free system of the ``core`` contacts' stiffnesses ``K`` (roots, their ``W``)."""
    # the forces of the affine (plus prescribed) field: f = -S^T K D_0 = -W^T G_0
    affine = core.affine_map()
    fixed = affine if prescribed is None else core.relative_displacements(prescribed)
    G0 = (sqrt_k @ fixed).reshape(-1, fixed.shape[-1])
    faff = K @ affine
    return FluctuationSystem(
        network=net,
        reduction=reduction,
        core=core,
        stiffness=K,
        sqrt_stiffness=sqrt_k,
        upper=None,
        dof=dof,
        rhs=np.asarray(-(W.T @ G0)),
        force_scale=np.sqrt(np.einsum("ciq,ciq->q", faff, faff)),
        energy_operator=W,
        fixed_energy_factor=G0,
        prescribed=prescribed,
    )


@dataclass(frozen=True)
class LawFamilySystem:
    """The fluctuation systems of one network under the laws ``(Kn, beta Ks)``, ``beta > 0``.

    A contact's square-root stiffness is ``sqrt(Kn) n n + sqrt(beta Ks) (I - n n)``, linear
    in its two parts, and so is the energy operator: ``W(beta) = W_n + sqrt(beta) W_t``, both
    of one sparsity pattern (that of the unknowns). Since ``n n (I - n n) = 0`` the cross
    terms of every product of the parts vanish: ``K(beta) = K_n + beta K_t``, and the same
    holds for the affine forces, the diagonal blocks and the coarse matrices of the
    preconditioners (:class:`FamilyPreconditioner`; docs/theory.md §8, "Sweeps of Ks/Kn"). The
    reduction, the numbering and both parts are built once; a law's system is then a few
    sums of arrays, equal to :func:`assemble_system` of that law to round-off.

    Attributes
    ----------
    normal, tangential : FluctuationSystem
        Matrix-free systems of the reference law's ``Kn`` alone and of its ``Ks`` alone,
        with its reduction and numbering (rotation unknowns wherever it has ``Ks > 0``).
    """

    normal: FluctuationSystem
    tangential: FluctuationSystem

    @classmethod
    def build(
        cls,
        net: ContactNetwork,
        reduction: NetworkReduction,
        kn: NDArray[np.float64],
        ks: NDArray[np.float64],
    ) -> LawFamilySystem:
        """Both parts for the reference law of scaled ``kn``, ``ks`` (M,), ``ks`` not all 0."""
        if not np.any(ks > 0):
            raise ParameterError("a law family scales Ks: the reference law has Ks = 0")
        ci = np.flatnonzero(reduction.core_c)
        core = net.subset(ci)
        has_t, has_r = reduction.has_translation, reduction.has_rotation
        dof = core.dof_numbering(has_t, has_r, core.locality_order())
        zero = np.zeros(ci.size)
        parts = ((kn[ci], zero), (zero, ks[ci]))
        tensors = [contact_stiffness_tensors(core.normals, *k) for k in parts]
        roots = [contact_stiffness_tensors(core.normals, *np.sqrt(k)) for k in parts]
        W = core.energy_operators(roots, dof)  # one pattern, shared
        normal, tangential = iterative.built_concurrently(
            lambda: _system_of(net, reduction, core, dof, tensors[0], roots[0], W[0]),
            lambda: _system_of(net, reduction, core, dof, tensors[1], roots[1], W[1]),
        )
        return cls(normal, tangential)

    def at(self, beta: float) -> FluctuationSystem:
        """The system of the law ``(Kn, beta Ks)``."""
        n, t = self.normal, self.tangential
        root = float(np.sqrt(beta))
        Wn, Wt = n.matrix_free_operator, t.matrix_free_operator
        W = iterative.with_pattern(Wn.data + root * Wt.data, Wn)
        return replace(
            n,
            stiffness=n.stiffness + beta * t.stiffness,
            sqrt_stiffness=n.sqrt_stiffness + root * t.sqrt_stiffness,
            rhs=n.rhs + beta * t.rhs,
            force_scale=np.hypot(n.force_scale, beta * t.force_scale),
            energy_operator=W,
            fixed_energy_factor=n.fixed_energy_factor + root * t.fixed_energy_factor,
        )


# --------------------------------------------------------------------------- prestress
def centre_kinematics(net: ContactNetwork) -> ContactNetwork:
    """``net`` with the rotation arms removed: its maps give the centres' relative motion.

    Same particles, unknowns and numbering (rotation columns present but zero), so that its
    element blocks assemble onto the pattern of ``net``'s.
    """
    return ContactNetwork(
        net.n_particles,
        net.tail,
        net.head,
        net.branch,
        np.full(net.n_contacts, np.inf),  # rotation arm l / (R_a + R_b) = 0
        net.shifts,
        net.rotations,
    )


def add_prestress(system: FluctuationSystem, force: NDArray[np.float64]) -> FluctuationSystem:
    """The fluctuation system with the geometric stiffness of the contact forces added.

    For a compressive force ``f`` along ``n`` at distance ``|l|`` the pair Hessian of a
    central energy adds ``-(f/|l|)(I - n n)`` (:func:`granmod.prestress.pair_hessian` with
    ``Kn = 0``) on the relative displacement of the centres, ``eps^T l + u_b - u_a``; with it
    the system is the full Hessian of the energy in the fluctuation and the affine forces
    are its strain coupling (docs/theory.md §4.6).

    Parameters
    ----------
    system : FluctuationSystem
        Assembled without prestress.
    force : (M,) array
        Compressive normal force of every bonded contact, in the system's units (divided by
        the mean ``Kn`` times ``R0``).
    """
    core = centre_kinematics(system.core)
    ci = np.flatnonzero(system.reduction.core_c)
    G = pair_hessian(core.branch, 0.0, force[ci])
    red = system.reduction
    order = core.numbering_order(system.dof)  # the system's numbering
    g_upper, _ = core.assemble_upper(G, red.has_translation, red.has_rotation, order)
    K = system.assembled_upper
    if np.array_equal(g_upper.indptr, K.indptr) and np.array_equal(g_upper.indices, K.indices):
        upper = K.copy()  # same pattern: the analysis of a sweep stays reusable
        upper.data = K.data + g_upper.data
    else:  # pragma: no cover - the element blocks of one network share their pattern
        upper = (K + g_upper).tocsr()
        upper.sort_indices()
    fa, fb = core.affine_forces(G)
    rhs = system.rhs + core.scatter(system.dof, fa, fb)
    return replace(system, upper=upper, rhs=rhs, geometric=G)


# --------------------------------------------------------------------- Gram stiffness
@dataclass(frozen=True)
class GramStiffness:
    """Effective stiffness in the energy (Gram) form of a trial fluctuation field.

    Attributes
    ----------
    stiffness : (d², d²) array
        On symmetric strains, zero modes exactly 0 (in the law's stiffness unit / length^(d-2)).
    raw : (d², d²) array
        ``(1/V) D^T K D`` before projection and cleaning.
    mechanisms : _Mechanisms
    stress_energy_mismatch : float
        ``max |stress form - energy form| / max |C|`` (0 at equilibrium).
    antisymmetric_residual : float
        Relative size of what the projection onto symmetric strains removes.
    """

    stiffness: NDArray[np.float64]
    raw: NDArray[np.float64]
    mechanisms: _Mechanisms
    stress_energy_mismatch: float
    antisymmetric_residual: float


def gram_stiffness(
    system: FluctuationSystem, x: NDArray[np.float64], unit: float, zero_modulus_rtol: float
) -> GramStiffness:
    """``C = (unit) D^T K D`` of the trial field ``x`` (ndof, d²), cleaned of zero modes.

    ``unit`` converts the scaled ``D^T K D`` to a stiffness: ``k0 R0² / V``.
    """
    core, d = system.core, system.network.dim
    q = d * d
    delta = system.core_relative_displacements(x)
    G = (system.sqrt_stiffness @ delta).reshape(-1, q)
    R: NDArray[np.float64] = (
        np.asarray(np.linalg.qr(G, mode="r")) if G.shape[0] else np.zeros((0, q))
    )
    raw = unit * (R.T @ R)
    G_aff = (system.sqrt_stiffness @ core.affine_map()).reshape(-1, q) @ voigt_to_full(d)
    s_ref = float(np.sqrt(max(np.linalg.eigvalsh(G_aff.T @ G_aff).max(), 0.0)))
    C, mech = _clean_stiffness(R, d, zero_modulus_rtol, s_ref)
    Psym = symmetric_projector(d)
    # antisymmetric strains are rigid rotations of the contact-stiffness energy: its part of
    # the energy form checks the solve (the prestress energy of a rotation is real)
    cnorm = np.abs(raw).max() if raw.size else 0.0
    antisymmetric = float(np.abs(raw - Psym @ raw @ Psym).max() / cnorm) if cnorm else 0.0
    force = system.stiffness @ delta
    if system.geometric is not None:
        raw_g, C_g, f_g = _prestress_energy(system, x, mech, d)
        C = C + C_g
        raw = raw + unit * raw_g
        force = force + f_g
        cnorm = np.abs(raw).max() if raw.size else 0.0
    stress_form = unit * np.einsum("ck,cjq->kjq", core.branch, force).reshape(q, q)
    if system.prescribed is not None:
        # held boundary rotations carry moments: the mean stress l (x) f is not symmetric and
        # its work equals the energy on symmetric strains only (the spin does no work there)
        stress_form, raw_cmp = Psym @ stress_form @ Psym, Psym @ raw @ Psym
    else:
        raw_cmp = raw
    return GramStiffness(
        stiffness=unit * C,
        raw=raw,
        mechanisms=mech,
        stress_energy_mismatch=(
            float(np.abs(stress_form - raw_cmp).max() / cnorm) if cnorm else 0.0
        ),
        antisymmetric_residual=antisymmetric,
    )


def _prestress_energy(
    system: FluctuationSystem, x: NDArray[np.float64], mech: _Mechanisms, d: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Geometric part ``D_c^T G D_c`` (d², d²) of the energy form, raw and cleaned; its forces.

    The forces are ``G D_c`` (Mc, d, q); ``D_c``: the centres' relative displacements of
    the solution ``x``. Cleaned: on symmetric strains, without the strain modes the contact
    network cannot carry (they stay exactly 0: a mechanism the prestress would soften is an
    instability, not a modulus).
    """
    assert system.geometric is not None
    raw_g, f_g = geometric_energy(system.centre_relative_displacements(x), system.geometric)
    Q = symmetric_projector(d)
    if mech.null_voigt.shape[1]:
        E0 = np.linalg.qr(voigt_to_full(d) @ mech.null_voigt)[0]
        Q = Q - E0 @ E0.T
    return raw_g, Q @ raw_g @ Q, f_g


def warn_mechanisms(mech: _Mechanisms, dim: int, zero_modulus_rtol: float) -> None:
    """A :class:`MechanismWarning` naming the strain modes the network cannot carry."""
    if not mech.n_zero:
        return
    names = VOIGT_NAMES[dim]
    modes = [
        " + ".join(f"{v:.3g} {names[i]}" for i, v in enumerate(col) if v != 0)
        for col in mech.null_voigt.T
    ]
    warnings.warn(
        f"the contact network cannot carry {mech.n_zero} symmetric strain mode(s) "
        f"(Voigt: {'; '.join(modes)}): modulus set to 0 on them "
        f"(eigenvalue <= {zero_modulus_rtol:.0e} x the uniform-strain scale)",
        MechanismWarning,
        stacklevel=4,
    )


# ------------------------------------------------------------------------ fields
def reconstruct(
    packing: Packing,
    system: FluctuationSystem,
    xp: NDArray[np.float64],
    length_scale: float,
) -> NDArray[np.float64]:
    """Unknowns of finite clusters and pruned particles that make their contacts force-free.

    ``xp`` (N, p, q) holds the core solution; the returned copy adds the affine-cancelling
    motion ``u = -eps^T y`` of every finite cluster and, stage by stage in reverse, the
    displacement of every pruned particle that relaxes its contacts (back-substitution).
    """
    net, red = system.network, system.reduction
    d = net.dim
    xp = xp.copy()
    if red.finite_p.any():
        y = (packing.positions + red.images @ packing.cell.T) / length_scale
        f = np.flatnonzero(red.finite_p)
        xp[f, :d] = -affine_map(y[f])
    Sa, Sb = net.arm_maps()
    affine = net.affine_map()
    a, b = net.tail, net.head
    for s in reversed(range(red.n_stages)):
        cs = np.flatnonzero(red.stage_c == s)
        if cs.size == 0:
            continue
        ca, cb = a[cs], b[cs]
        own_b = red.stage_p[cb] == s
        owner = np.where(own_b, cb, ca)
        sgn = np.where(own_b, 1.0, -1.0)
        rest = affine[cs] - Sa[cs] @ xp[ca] + Sb[cs] @ xp[cb]  # owner's unknowns are still 0
        cnt = np.bincount(owner, minlength=net.n_particles)
        single = cnt[owner] == 1
        xp[owner[single], :d] = -sgn[single, None, None] * rest[single]
        multi = ~single
        if multi.any():
            om, cm = owner[multi], np.flatnonzero(multi)
            order = np.argsort(om, kind="stable")
            om, cm = om[order], cm[order]
            uo, first = np.unique(om, return_index=True)
            slot = np.searchsorted(uo, om)
            row = np.arange(om.size) - first[slot]
            A = np.zeros((uo.size, d, d))
            rhs = np.zeros((uo.size, d, d * d))
            A[slot, row] = sgn[cm, None] * net.normals[cs[cm]]
            rhs[slot, row] = -np.einsum("ci,ciq->cq", net.normals[cs[cm]], rest[cm])
            xp[uo, :d] = np.linalg.pinv(A) @ rhs
    return xp


def network_fields(
    packing: Packing,
    system: FluctuationSystem,
    xp: NDArray[np.float64],
    kn: NDArray[np.float64],
    ks: NDArray[np.float64],
    strains: NDArray[np.float64],
    length_scale: float,
    loaded: NDArray[np.bool_] | None = None,
) -> dict[str, NDArray[np.float64]]:
    """Particle, contact and cell fields of the (L, d, d) ``strains`` (physical units).

    ``xp`` (N, p, d²) is the field of the unit strains (:func:`reconstruct`), ``kn``, ``ks``
    the (M,) contact stiffnesses in the law's unit; only the ``loaded`` contacts (default: the
    core; the others are force-free by the reconstruction) carry force.
    """
    net, d = system.network, packing.dim
    n, m = packing.n_particles, packing.n_contacts
    if strains.ndim != 3 or strains.shape[1:] != (d, d):
        raise ParameterError(f"strains must have shape (L, {d}, {d}), got {strains.shape}")
    L = strains.shape[0]
    E = strains.reshape(L, d * d)
    D = net.relative_displacements(xp)  # (M, d, d²), lengths / R0
    delta = length_scale * np.einsum("cjq,Lq->Lcj", D, E, optimize=True)
    on = system.reduction.core_c if loaded is None else loaded
    out = contact_fields(net.normals, np.where(on, kn, 0.0), np.where(on, ks, 0.0), delta)
    f = out["contact_force"]
    lp = packing.branch_vectors
    vcell = cell_volumes(packing)
    cell = contact_cell_stresses(net.tail, net.head, lp, f, vcell)
    inc = end_incidence(net.tail, net.head, n)
    # cell strain: least-squares fit delta_j = eps_kj l_k over the particle's contacts,
    # eps^n = pinv(sum l l) sum l delta (exact under a uniform strain; pseudo-inverse in
    # the directions its contacts do not span, zero for a particle without contacts)
    ll = (inc @ (lp[:, :, None] * lp[:, None, :]).reshape(m, -1)).reshape(n, d, d)
    ld = (lp[None, :, :, None] * delta[:, :, None, :]).transpose(1, 0, 2, 3)
    ld = (inc @ ld.reshape(m, -1)).reshape(n, L, d, d)
    scale2 = np.maximum(np.einsum("nii->n", ll), np.finfo(float).tiny)
    fit = np.linalg.pinv(ll / scale2[:, None, None], rcond=1e-10) / scale2[:, None, None]
    rotation = np.zeros((L, n, rotation_components(d)))
    if net.rotations:
        theta = np.einsum("nrq,Lq->Lnr", xp[:, d:], E, optimize=True)
        rotation = theta * length_scale / packing.radii[None, :, None]
    out.update(
        {
            "displacement": length_scale * np.einsum("njq,Lq->Lnj", xp[:, :d], E, optimize=True),
            "rotation": rotation,
            "cell_volume": vcell,
            "cell_stress": cell,
            "cell_strain": np.einsum("nki,nLij->Lnkj", fit, ld, optimize=True),
            "mean_stress": np.einsum("ci,Lcj->Lij", lp, f) / packing.volume,
            "energy": 0.5 * np.einsum("Lci,Lci->L", delta, f),
        }
    )
    return out


def prestress_fields(
    fields: dict[str, NDArray[np.float64]],
    packing: Packing,
    system: FluctuationSystem,
    xp: NDArray[np.float64],
    strains: NDArray[np.float64],
    force_scale: float,
    length_scale: float,
) -> None:
    """Add the geometric force ``G D_c`` of the prestress to the fields (in place).

    The increment of a compressed contact's force is its stiffness's ``K delta`` plus the
    turn of the force it already carries, ``-(f/|l|)(I - n n) D_c`` (normal to ``n``: a
    tangential force); the cell stresses, the mean stress and the energy follow.
    ``force_scale`` is the mean ``Kn`` the system's stiffnesses are divided by.
    """
    assert system.geometric is not None
    net, d = system.network, packing.dim
    L = strains.shape[0]
    dc = centre_kinematics(net).relative_displacements(xp)  # (M, d, d²) / R0
    dc = length_scale * np.einsum("cjq,Lq->Lcj", dc, strains.reshape(L, d * d), optimize=True)
    ci = np.flatnonzero(system.reduction.core_c)
    f_g = np.zeros((L, packing.n_contacts, d))
    f_g[:, ci] = force_scale * np.einsum("cij,Lcj->Lci", system.geometric, dc[:, ci])
    add_geometric_forces(fields, packing, f_g, dc)


# ------------------------------------------------------------------- diagnostics
def network_diagnostics(
    packing: Packing,
    net: ContactNetwork,
    reduction: NetworkReduction,
    kn: NDArray[np.float64],
    ks: NDArray[np.float64],
    mech: _Mechanisms,
) -> dict[str, Any]:
    """Null-space counts of the network (scaled ``kn``, ``ks``; see the module docstring)."""
    d, r = net.dim, net.rotation_dim
    tang = ks > 0
    ranks = np.where(tang, d, 1)
    active = packing.contacts_per_particle > 0
    has_r_all = np.zeros(net.n_particles, bool)
    if r:
        has_r_all[net.tail[tang]] = True
        has_r_all[net.head[tang]] = True
    ndof_all = d * int(active.sum()) + r * int(has_r_all.sum())
    maxwell = ndof_all - int(ranks.sum()) - d
    floppy, exact = _floppy_modes(net, kn, ks, active, has_r_all, ndof_all, maxwell)
    return {
        "n_rattlers": reduction.n_rattlers,
        "n_rattlers_mechanical": reduction.n_rattlers,
        "n_cluster_particles": int(reduction.finite_p.sum()),
        "n_load_bearing_contacts": int(reduction.core_c.sum()),
        "n_periodic_pieces": int(reduction.periodic.sum()),
        "n_floppy_modes": floppy,
        "floppy_modes_exact": exact,
        "maxwell_count": maxwell,
        "n_zero_modes": mech.n_zero,
        "carries_compression": mech.carries_compression,
        "carries_shear": mech.carries_shear,
        "n_rotational_dof": int(reduction.has_rotation.sum()) * r,
    }


def _floppy_modes(
    net: ContactNetwork,
    kn: NDArray[np.float64],
    ks: NDArray[np.float64],
    active: NDArray[np.bool_],
    has_rotation: NDArray[np.bool_],
    ndof_all: int,
    maxwell: int,
) -> tuple[int, bool]:
    """Zero-energy modes beyond the global translation: exact if small, else a bound."""
    if ndof_all > DENSE_FLOPPY_LIMIT or net.n_contacts == 0:
        return max(0, maxwell), False
    K_c = contact_stiffness_tensors(net.normals, kn, ks)
    upper, _ = net.assemble_upper(K_c, active, has_rotation)
    K = solvers.full_from_upper(upper).toarray()
    dg = np.diag(K)
    s = np.zeros_like(dg)
    s[dg > 0] = 1.0 / np.sqrt(dg[dg > 0])  # a zero row is a floppy mode by itself
    # rank-revealing (pivoted) Cholesky of the Jacobi-scaled matrix, n^3/3 flops
    _, _, rank, _ = dpstrf(K * s[:, None] * s[None, :], tol=1e-12)
    return K.shape[0] - int(rank) - net.dim, True


# ---------------------------------------------------------------------- the solve
@dataclass
class _Solution:
    x: NDArray[np.float64]
    residual: NDArray[np.float64]
    iterations: int
    tether: float
    solver: str
    factor_nnz: int
    precision: str
    reused: bool
    time_factorisation: float
    factor_reused: bool = False


# --------------------------------------------------------------------------- calculator
class DiscreteCalculator(Calculator):
    """Exact effective stiffness and fields of the bonded contact network (eqns 8-11).

    Parameters
    ----------
    law : LinearContactLaw
        Contact stiffnesses (scalars or one value per contact).
    solver : {"auto", "dense", "pardiso", "superlu", "splu_default", "iterative"}
        Factorisation (:mod:`granmod.solvers`); ``"auto"``: SuperLU for small matrices
        (:data:`granmod.solvers.PARDISO_MIN_NNZ`), else PARDISO if available.
        ``"iterative"``: no factor; block conjugate gradients (:mod:`granmod.iterative`)
        with the ``preconditioner`` to the same residual check, at most ``max_iterations``
        iterations (memory linear in the network's size). ``"auto"`` takes the iterative
        route for networks of at least :attr:`auto_iterative_min_dof` unknowns
        (:attr:`auto_iterative_min_dof_without_rotations` where Ks = 0 everywhere).
    tether : float
        Relative regularisation ``tau`` of the factorised ``K + tau diag(K)`` (at least
        :data:`granmod.solvers.SINGLE_TETHER` for a single-precision factor).
    precision : {"auto", "double", "single"}
        Arithmetic of the factorisation. ``"single"`` halves the factor's memory and, for
        large 3D networks, takes 1.6-2x less time; the CG refinement in double precision
        reaches the same residual (a few more iterations). ``"auto"``: single in 3D from
        :attr:`single_precision_min_dof` unknowns on, with rotations and every frictional
        Ks/Kn at least :attr:`single_precision_min_ks_kn`; double otherwise. A single-precision
        attempt whose factorisation or refinement fails is redone in double precision
        (diagnostic ``factor_precision`` says which was used).
    residual_tol : float
        Largest accepted relative residual of a load case (else :class:`SolverError`).
    max_iterations : int or None
        Largest number of conjugate-gradient iterations: of the refinement of a factor, or
        of ``solver="iterative"``; None: :attr:`default_max_iterations` of the route.
    zero_modulus_rtol : float
        Eigenvalues of C below this fraction of the largest are mechanisms (exactly 0).
    boundary : {"periodic", "displacement"}
        Periodic fluctuation (default), or eqn 10: the translations of the particles within
        ``boundary_layer`` of a cell wall held at the affine motion (module docstring).
        Diagnostic ``n_boundary_particles`` counts the held particles.
    boundary_layer : float or None
        Thickness of the held layer, in the packing's length unit (default: one mean
        diameter).
    boundary_rotation : {"free", "affine"}
        Rotations of the held particles: free (default; zero moments) or held at the spin of
        the mean displacement gradient (the mean stress is then not symmetric: the boundary
        moments; C is its symmetric part).
    prestress : bool
        Add the geometric stiffness ``-(f/|l|)(I - n n)`` of the contact forces the law
        records (:attr:`LinearContactLaw.force`; law ``hertz-mindlin``) on the centres'
        relative displacements (default False: the paper's unstressed springs). C is then
        the Schur complement of the full Hessian, ``(1/V)(D^T K D + D_c^T G D_c)``
        (docs/theory.md §4.6); with ``Ks = 0`` it is the Hessian of the Hertz energy.
    preconditioner : {"auto", "jacobi", "two-level", "amg"}
        Of ``solver="iterative"``: the inverse of every particle's diagonal block, that plus
        an exact coarse solve on the rigid motions of box aggregates (both matrix-free,
        through the energy operator ``W``), or smoothed-aggregation multigrid on the
        assembled matrix; ``"auto"``: :attr:`auto_preconditioner`.

    Examples
    --------
    >>> from granmod.lattices import hexagonal
    >>> from granmod.laws import LinearContactLaw
    >>> calc = DiscreteCalculator(LinearContactLaw(1.0, 0.0)).compute(hexagonal(2, 2))
    >>> round(float(calc.result["bulk_modulus"]), 12) == round(3**0.5 / 2, 12)
    True
    """

    name: ClassVar[str] = "discrete"
    #: Keep the factorisation after a solve, so that the next :meth:`calculate` on the same
    #: network refactors numerically only (set by :func:`sweep_stiffness`).
    _keep_analysis: bool = False
    _kept_factor: solvers.Factorization | None = None
    #: Solve with the kept factor (of a neighbouring law) as the conjugate-gradient
    #: preconditioner instead of refactorising (set by :func:`sweep_stiffness`).
    _precondition_with_kept: bool = False
    #: Unknowns from which ``precision="auto"`` factorises in single precision, by dimension
    #: (None: never). Measured (docs/benchmarks.md): in 3D single is faster from 6.6e4
    #: unknowns on (1.4x there, 1.7x at 5.8e5); in 2D the factorisation is the smaller part
    #: of the time and the extra CG iterations make single slower (10^6 disks: 93 s vs 53 s).
    single_precision_min_dof: ClassVar[dict[int, int | None]] = {2: None, 3: 50_000}
    #: ``precision="auto"`` picks single only with rotations modelled and every Ks/Kn of a
    #: frictional contact at least this (measured at 3D 1.1e4: 4-5 CG iterations for Ks/Kn
    #: 1e-4 to 1; at 1e-12 the soft modes below the 1e-6 tether defeat the refinement, and
    #: with Ks = 0 (3 DOF per sphere) the factorisation is too cheap to gain).
    single_precision_min_ks_kn: ClassVar[float] = 1e-4
    #: ``preconditioner="auto"`` of ``solver="iterative"``: on a 3D network of 3.2e4 spheres
    #: (Ks/Kn 0.1, to 1e-11) two-level took 174 iterations and 79 s, amg 68 iterations and
    #: 212 s (its V-cycle column by column), jacobi 388 iterations and 288 s
    #: (docs/benchmarks.md, "The exact iterative route").
    auto_preconditioner: ClassVar[str] = "two-level"
    #: Most aggregates of ``"two-level"`` on the iterative route, by dimension (the coarse
    #: problem factorised sparse above :data:`granmod.iterative.DENSE_COARSE` unknowns).
    #: Against krylov's cap (:data:`granmod.iterative.MAX_AGGREGATES`, 216 in 3D, a dense
    #: coarse factor), 1600 (1524 aggregates of 64 spheres) took 210 iterations and 70 s
    #: against 258 and 85 s on the synthetic 3D network of 97 556 spheres, 146 and 51 s
    #: against 184 and 52 s on the generated 10^5 packing; at 10^6 spheres no cap (15 600
    #: aggregates) made every iteration 1.7x dearer (docs/benchmarks.md, "The exact
    #: iterative route and krylov with MKL's products"). krylov's dozen iterations do not
    #: repay the larger coarse factor.
    exact_max_aggregates: ClassVar[dict[int, float]] = {2: float("inf"), 3: 1600.0}
    #: Unknowns from which ``solver="auto"`` takes the iterative route, by dimension (None:
    #: never), for networks with rotational unknowns (some Ks > 0). Measured back to back on
    #: the synthetic 3D networks, Ks/Kn 0.1, two threads (docs/benchmarks.md, "The exact
    #: iterative route and krylov with MKL's products"): at 6.6e4 unknowns (1.1e4 spheres)
    #: the single-precision factor 5.6 s, the iterative solve 5.8 s; at 1.9e5 unknowns 62.8 s
    #: and 1.8 GiB against 22.4 s and 0.6 GiB; at 5.8e5 363 s and 7.0 GiB against 75 s and
    #: 1.5 GiB. On an earlier machine, whose factorisation was faster, the factor still won
    #: at 1.9e5 (29 s; the iterative solve of that code 73 s on one thread); 2e5 leaves the
    #: factor where it was measured to win or to tie on both. In 2D the factor stays cheap
    #: (10^6 disks: 51 s, 6.2 GiB).
    auto_iterative_min_dof: ClassVar[dict[int, int | None]] = {2: None, 3: 200_000}
    #: The same without rotational unknowns (Ks = 0 everywhere: 3 unknowns per sphere, a
    #: cheaper factor and a floppier network for CG), where the iterative route was not
    #: measured against the factor below the size at which the factor's memory, growing as
    #: about N^(4/3), takes half of a 24 GiB machine.
    auto_iterative_min_dof_without_rotations: ClassVar[dict[int, int | None]] = {
        2: None,
        3: 1_000_000,
    }
    #: ``max_iterations=None`` by route: the CG refinement of a factor (1-6 iterations
    #: measured, docs/benchmarks.md), and ``solver="iterative"`` (the generated 3D packing
    #: of 10^5 spheres took 146 two-level iterations to 1e-11, the synthetic 9.8e4-sphere
    #: network 210).
    default_max_iterations: ClassVar[dict[str, int]] = {"refinement": 200, "iterative": 5000}
    #: CG iterations a single-precision attempt may take before it is redone in double.
    single_precision_max_iterations: ClassVar[int] = 30
    default_parameters: ClassVar[dict[str, Any]] = {
        "solver": "auto",
        "precision": "auto",
        "tether": 1e-10,
        "residual_tol": 1e-10,
        "max_iterations": None,
        "zero_modulus_rtol": 1e-18,
        "boundary": "periodic",
        "boundary_layer": None,
        "boundary_rotation": "free",
        "prestress": False,
        "preconditioner": "auto",
    }
    option_specs: ClassVar[dict[str, Option]] = {
        "solver": Option.choice(*solvers.SOLVERS, "iterative"),
        "precision": Option.choice("auto", *solvers.PRECISIONS),
        "tether": FRACTION,
        "residual_tol": FRACTION,
        "max_iterations": Option.integer(low=0, nullable=True),
        "zero_modulus_rtol": FRACTION,
        "boundary": Option.choice(*BOUNDARIES),
        "boundary_layer": Option.number(low=0.0, low_open=True, nullable=True),
        "boundary_rotation": Option.choice(*BOUNDARY_ROTATIONS),
        "prestress": Option.boolean(),
        "preconditioner": Option.choice("auto", "jacobi", "two-level", "amg"),
    }

    def calculate(
        self, packing: Packing, strains: NDArray[np.float64] | None
    ) -> CalculationOutput:
        """Stiffness, and the fields of the (L, d, d) mean ``strains`` if given.

        Stages: reduce the network (exact null-space reductions), assemble, factorise with
        the tether ladder and solve, Gram stiffness, fields, diagnostics.
        """
        prm = self.parameters
        t0 = time.perf_counter()
        kn, ks = self.law.per_contact(packing)
        R0 = float(packing.radii.mean())
        k0 = float(kn.mean()) if packing.n_contacts else 1.0
        kn_s, ks_s = kn / k0, ks / k0
        tang = ks > 0
        net = ContactNetwork.from_packing(packing, rotations=bool(tang.any()), length_scale=R0)
        fixed, prescribed = None, None
        if prm["boundary"] == "displacement":
            layer = prm["boundary_layer"]
            fixed = boundary_particles(packing, 2.0 * R0 if layer is None else float(layer))
            hold_rot = prm["boundary_rotation"] == "affine" and net.rotations
            if hold_rot:
                prescribed = np.zeros((net.n_particles, net.dofs_per_particle, packing.dim**2))
                prescribed[fixed, packing.dim :] = spin_rotations(
                    packing.radii[fixed] / R0, packing.dim
                )
            reduction = reduce_network(net, tang, fixed, fixed_rotation=hold_rot)
        else:
            reduction = reduce_network(net, tang)
        system = self._assemble(net, reduction, kn_s, ks_s, prescribed)
        if prm["prestress"]:
            system = add_prestress(system, self.law.contact_forces(packing) / (k0 * R0))
        t1 = time.perf_counter()
        startup0 = solvers.startup_time()  # PARDISO's library start-up, if paid in this call

        if self._iterates(reduction, packing.dim):
            sol = self._iterate(system, packing, R0)
        else:
            softest = float(np.min(ks_s[tang] / kn_s[tang])) if net.rotations else 0.0
            sol = self._solve_directly(system, softest)
        t3 = time.perf_counter()
        startup = solvers.startup_time() - startup0

        gram = gram_stiffness(system, sol.x, k0 * R0**2 / packing.volume, prm["zero_modulus_rtol"])
        fields: dict[str, NDArray[np.float64]] = {}
        if strains is not None:
            xp = reconstruct(packing, system, system.particle_field(sol.x), R0)
            fields = network_fields(packing, system, xp, kn, ks, np.asarray(strains, float), R0)
            if system.geometric is not None:
                prestress_fields(fields, packing, system, xp, np.asarray(strains, float), k0, R0)
        t4 = time.perf_counter()

        warn_mechanisms(gram.mechanisms, packing.dim, prm["zero_modulus_rtol"])
        diag = network_diagnostics(packing, net, system.reduction, kn_s, ks_s, gram.mechanisms)
        diag.update(
            {
                "n_boundary_particles": 0 if fixed is None else int(fixed.sum()),
                "n_dof": system.ndof,
                "max_residual": float(np.max(sol.residual)) if sol.residual.size else 0.0,
                "refinement_iterations": sol.iterations,
                "tether": sol.tether,
                "stress_energy_mismatch": gram.stress_energy_mismatch,
                "antisymmetric_residual": gram.antisymmetric_residual,
                "solver": sol.solver,
                "factor_precision": sol.precision,
                "factor_nnz": sol.factor_nnz,
                "analysis_reused": sol.reused,
                "factor_reused": sol.factor_reused,
                "time_assembly": t1 - t0,
                "time_factorisation": sol.time_factorisation,
                "time_solver_startup": startup,
                "time_solve": t3 - t1 - sol.time_factorisation - startup,
                "time_fields": t4 - t3,
            }
        )
        return CalculationOutput(stiffness=gram.stiffness, fields=fields, diagnostics=diag)

    def _assemble(
        self,
        net: ContactNetwork,
        reduction: NetworkReduction,
        kn: NDArray[np.float64],
        ks: NDArray[np.float64],
        prescribed: NDArray[np.float64] | None,
    ) -> FluctuationSystem:
        """The fluctuation system, with what its solve needs.

        The matrix for a factor, multigrid or prestress; ``W`` for the matrix-free iterative
        route (the direct solve does not keep it: peak memory).
        """
        prm = self.parameters
        iterate = self._iterates(reduction, net.dim)
        matrix = not iterate or prm["prestress"] or self._iterative_preconditioner() == "amg"
        return assemble_system(
            net, reduction, kn, ks, prescribed, assemble=matrix, keep_energy_operator=iterate
        )

    def _iterates(self, reduction: NetworkReduction, dim: int) -> bool:
        """Whether the solve takes the iterative route (``solver="auto"`` by size and dim)."""
        solver = self.parameters["solver"]
        if solver != "auto":
            return bool(solver == "iterative")
        rotations = int(reduction.has_rotation.sum())
        limit = (
            self.auto_iterative_min_dof if rotations
            else self.auto_iterative_min_dof_without_rotations
        )[dim]  # fmt: skip
        ndof = dim * int(reduction.has_translation.sum()) + rotation_components(dim) * rotations
        return limit is not None and ndof >= limit

    def _solve_directly(self, system: FluctuationSystem, softest: float) -> _Solution:
        """The neighbouring law's factor as a preconditioner where it serves, else a factor."""
        kept = self._kept_factor
        sol = None
        if self._precondition_with_kept and kept is not None:
            sol = self._solve_with_neighbour(system, kept)
        return sol if sol is not None else self._factorise_and_solve(system, softest)

    @iterative.reused_heap()
    def _iterate(self, system: FluctuationSystem, packing: Packing, R0: float) -> _Solution:
        """Block conjugate gradients to the solver residual (``solver="iterative"``).

        Products go through the energy operator ``W`` (:class:`granmod.iterative.GramProduct`)
        where the system has it and ``K = W^T W`` (no prestress), else through the assembled
        matrix; the preconditioner is :func:`system_preconditioner` of the ``preconditioner``
        option. The recursively updated residual is iterated to :data:`ITERATIVE_RTOL` (or a
        tenth of ``residual_tol`` if smaller) and the true residual checked against
        ``residual_tol``; where the two parted, block CG restarts from the true residual (at
        most :data:`ITERATIVE_RESTARTS` times). Its large temporaries reuse freed heap memory
        (:func:`granmod.iterative.reused_heap`).
        """
        prm = self.parameters
        ndof, q = system.ndof, system.rhs.shape[1]
        x, residual, k = np.zeros((ndof, q)), np.zeros(q), 0
        if not ndof:
            return _Solution(x, residual, 0, 0.0, "iterative", 0, "double", False, 0.0)
        t0 = time.perf_counter()
        name = self._iterative_preconditioner()
        K = system.stiffness_matrix() if system.upper is not None else None
        matrix_free = system.energy_operator is not None and system.geometric is None

        def build_preconditioner() -> iterative.Operator:
            most = self.exact_max_aggregates[packing.dim]
            return system_preconditioner(system, packing, name, R0, K, max_aggregates=most)

        if matrix_free:  # the products built beside the preconditioner
            W = system.matrix_free_operator
            gram, M = iterative.built_concurrently(
                lambda: iterative.GramProduct(W), build_preconditioner
            )
            product: iterative.Operator = gram
            nnz = W.nnz
        else:
            matrix = K if K is not None else system.stiffness_matrix()
            product, nnz = matrix.dot, matrix.nnz
            M = build_preconditioner()
        t_setup = time.perf_counter() - t0
        scale = np.where(system.force_scale > 0, system.force_scale, 1.0)
        limit = self._max_iterations(iterate=True)
        target = min(ITERATIVE_RTOL, 0.1 * prm["residual_tol"])
        r_true = system.rhs
        with iterative.threads_for_sparse_products(nnz):
            for _restart in range(ITERATIVE_RESTARTS + 1):
                dx, steps = _iterate_to(product, M, r_true, scale, target, limit - k, k)
                x += dx
                k += steps
                r_true = system.rhs - product(x)
                residual = iterative.column_norms(r_true) / scale  # the true residual
                if residual.max() <= prm["residual_tol"] or k >= limit:
                    break
        if residual.max() > prm["residual_tol"]:
            raise SolverError(
                f"discrete solve (iterative, {name}): relative residual {residual.max():.3g} "
                f"above residual_tol {prm['residual_tol']:.3g} after {k} iterations "
                f"(max_iterations={limit})"
            )
        return _Solution(x, residual, k, 0.0, "iterative", 0, "double", False, t_setup)

    def _max_iterations(self, iterate: bool) -> int:
        """The ``max_iterations`` option, ``None`` by route (:attr:`default_max_iterations`)."""
        value = self.parameters["max_iterations"]
        if value is not None:
            return int(value)
        return self.default_max_iterations["iterative" if iterate else "refinement"]

    def _iterative_preconditioner(self) -> str:
        """The ``preconditioner`` option, ``"auto"`` resolved (:attr:`auto_preconditioner`)."""
        name = str(self.parameters["preconditioner"])
        return self.auto_preconditioner if name == "auto" else name

    def _solve_with_neighbour(
        self, system: FluctuationSystem, kept: solvers.Factorization
    ) -> _Solution | None:
        """Conjugate gradients on ``K`` preconditioned by the ``kept`` factor of another law.

        None (and the factor left to be refactorised) if the residual does not reach
        ``residual_tol`` within ``max_iterations``.
        """
        prm = self.parameters
        if kept.n != system.ndof or system.upper is None:
            return None
        rep = solvers.solve_consistent(
            system.upper, kept, system.rhs, scale=system.force_scale,
            maxiter=self._max_iterations(iterate=False),
        )  # fmt: skip
        if rep.residual.size and np.max(rep.residual) > prm["residual_tol"]:
            return None
        self._kept_factor = kept
        return _Solution(rep.x, rep.residual, int(rep.iterations), float(prm["tether"]),
                         kept.name, int(kept.info.get("factor_nnz", 0)), kept.precision,
                         True, 0.0, factor_reused=True)  # fmt: skip

    def _first_precision(self, system: FluctuationSystem, softest: float) -> str:
        """The precision of the first factorisation (``precision="auto"``: by size and Ks/Kn)."""
        prm = self.parameters
        if prm["precision"] != "auto":
            return str(prm["precision"])
        n_single = self.single_precision_min_dof.get(system.network.dim)
        large = n_single is not None and system.ndof >= n_single
        soft_ok = system.network.rotations and softest >= self.single_precision_min_ks_kn
        return "single" if large and soft_ok else "double"

    def _factorize_on_ladder(
        self,
        tethered: Callable[[float], sp.csr_matrix],
        precision: str,
        ladder: tuple[float, float, float],
        kept: solvers.Factorization | None,
        last: bool,
    ) -> tuple[solvers.Factorization | None, float, bool]:
        """Factorise at ``precision``, raising the tether along ``ladder`` after failures.

        ``ladder`` is (first tether, growth factor, last tether). A ``kept`` factor of the same
        network is refactorised first (its analysis reused). Returns the factor (None if the
        ladder ran out and this is not the ``last`` precision to try), its tether, and whether
        the analysis was reused; the last precision re-raises the failure.
        """
        tau, grow, last_tau = ladder
        if kept is not None:  # same network, new stiffnesses: keep the analysis
            try:
                kept.refactor(tethered(tau))
                return kept, tau, kept.name == "pardiso"  # SuperLU: a fresh factor
            except (ParameterError, SolverError):  # other pattern / not definite
                kept.free()
        while True:
            try:
                return (
                    solvers.factorize(tethered(tau), self.parameters["solver"], precision),
                    tau,
                    False,
                )
            except SolverError:
                if tau >= last_tau:
                    if last:
                        raise
                    return None, tau, False
                tau *= grow

    def _factorise_and_solve(self, system: FluctuationSystem, softest: float) -> _Solution:
        """Factorise ``K + tau diag(K)`` with the tether ladder; solve all unit load cases.

        A single-precision attempt whose factorisation fails or whose refinement does not
        reach ``residual_tol`` is redone in double precision; a factorisation that fails
        raises the tether by the precision's growth factor up to its last tether.
        """
        prm = self.parameters
        upper, ndof, q = system.assembled_upper, system.ndof, system.rhs.shape[1]
        kept, self._kept_factor = self._kept_factor, None
        empty = _Solution(np.zeros((ndof, q)), np.zeros(q), 0, prm["tether"], "none", 0,
                          "none", False, 0.0)  # fmt: skip
        if not ndof:
            return empty
        diagK = upper.diagonal()
        first = upper.indptr[:-1]  # sorted upper triangle: the diagonal comes first
        if not np.array_equal(upper.indices[first], np.arange(ndof)):
            raise SolverError("discrete: assembled matrix lacks a stored diagonal")

        def tethered(tau: float) -> sp.csr_matrix:
            # same pattern as K whatever the values (no zero is dropped): refactorable
            m = upper.copy()
            m.data[first] += tau * diagK
            return m

        # the analysis to reuse fixes the precision
        first_try = kept.precision if kept is not None else self._first_precision(system, softest)
        attempts = ["single", "double"] if first_try == "single" else ["double"]
        # tether of the first factorisation, growth factor after a failure, last tether
        ladder = {
            "double": (prm["tether"], 1e3, 1e-6),
            "single": (max(prm["tether"], solvers.SINGLE_TETHER), 10.0, 1e-4),
        }
        t_start = time.perf_counter()
        startup0 = solvers.startup_time()  # a first PARDISO call loads its library
        for precision in attempts:
            last = precision == attempts[-1]
            factor, tau, reused = self._factorize_on_ladder(
                tethered, precision, ladder[precision], kept, last
            )
            kept = None
            if factor is None:
                continue  # single precision could not factorise: double
            # the factorisation only, not the solver library's start-up
            t_factor = time.perf_counter() - t_start - (solvers.startup_time() - startup0)
            maxiter = self._max_iterations(iterate=False)
            if not last:
                maxiter = min(maxiter, self.single_precision_max_iterations)
            rep = solvers.solve_consistent(
                upper, factor, system.rhs, scale=system.force_scale, maxiter=maxiter
            )
            if np.max(rep.residual) <= prm["residual_tol"] or last:
                break
            factor.free()  # single precision did not refine to the tolerance: double
        assert factor is not None
        if prm["precision"] == "single" and factor.precision == "double":
            warnings.warn(
                "discrete: the single-precision factorisation failed or did not refine "
                "to residual_tol; solved with a double-precision factorisation",
                GranmodWarning,
                stacklevel=4,
            )
        sol = _Solution(rep.x, rep.residual, int(rep.iterations), float(tau), factor.name,
                        int(factor.info.get("factor_nnz", 0)), factor.precision, reused,
                        t_factor)  # fmt: skip
        if self._keep_analysis:
            self._kept_factor = factor
        else:
            factor.free()
        if np.max(sol.residual) > prm["residual_tol"]:
            raise SolverError(
                f"discrete solve: relative residual {np.max(sol.residual):.3g} above "
                f"residual_tol {prm['residual_tol']:.3g} after {sol.iterations} refinement "
                "iterations"
            )
        return sol


#: ``reuse`` choices of :func:`sweep_stiffness`.
SWEEP_REUSE = ("auto", "analysis", "factor")


def _neighbour_condition(
    packing: Packing, law_a: LinearContactLaw, law_b: LinearContactLaw
) -> float:
    """Bound of the condition number of ``K_a^-1 K_b`` from the contact stiffness ratios.

    With every contact's ``Kn`` and ``Ks`` scaled by ratios in ``[r_min, r_max]``,
    ``r_min K_a <= K_b <= r_max K_a`` as quadratic forms; ``inf`` where the pattern of the
    tangential stiffness changes (a ``Ks = 0`` on one side only).
    """
    kn_a, ks_a = law_a.per_contact(packing)
    kn_b, ks_b = law_b.per_contact(packing)
    if np.any((ks_a > 0) != (ks_b > 0)) or np.any(kn_a <= 0) or np.any(kn_b <= 0):
        return float("inf")
    t = ks_a > 0
    ratios = np.concatenate([kn_b / kn_a, ks_b[t] / ks_a[t]])
    return float(ratios.max() / ratios.min()) if ratios.size else 1.0


def _pcg_iterations(condition: float, rtol: float = 1e-13) -> float:
    """Conjugate-gradient iterations to ``rtol`` at a condition number ``condition``."""
    return 0.5 * np.sqrt(condition) * np.log(2.0 / rtol)


def sweep_stiffness(
    packing: Packing,
    laws: Sequence[LinearContactLaw],
    fields: bool = False,
    loads: tuple[list[str], NDArray[np.float64]] | None = None,
    reuse: str = "auto",
    **parameters: Any,
) -> list[xr.Dataset]:
    """Discrete results of one network for several contact laws (e.g. a Ks/Kn sweep).

    Two reuses across laws, each with the same residual checks as a fresh
    :class:`DiscreteCalculator` computation (so every result is the same to round-off):

    * the **analysis**: the sparsity pattern of the stiffness depends only on the network and
      on which contacts have ``Ks > 0``; when consecutive laws keep it, the ordering and
      elimination tree are reused and only the numerical factorisation is redone (PARDISO
      ``phase 22``; diagnostic ``analysis_reused``);
    * the **factor**: with every contact's stiffnesses scaled by ratios in ``[r, r']``,
      ``r K <= K' <= r' K``, so the factor of ``K`` preconditions conjugate gradients on
      ``K'`` at a condition number of at most ``r'/r`` (``s'/s`` for Ks/Kn ratios ``s <=
      s'``); the solve then takes about ``sqrt(r'/r) ln(2/1e-13) / 2`` block solves
      (diagnostic ``factor_reused``, ``refinement_iterations``) instead of a factorisation.

    Parameters
    ----------
    packing : Packing
        The network.
    laws : sequence of LinearContactLaw
        Contact laws, in the order computed.
    fields : bool
        Also compute the fields of ``loads`` (default: stiffness and diagnostics only).
    loads : (names, (L, d, d) array), optional
        Load cases of the fields (default: the standard load cases).
    reuse : {"auto", "analysis", "factor"}
        ``"analysis"``: refactorise every law (analysis reused); ``"factor"``: precondition
        by the last factor whenever the pattern allows; ``"auto"``: the factor where the
        predicted iterations, at the block-solve time measured on the first law, cost less
        than the factorisation measured there.
    **parameters
        :class:`DiscreteCalculator` parameters.

    Returns
    -------
    list of xarray.Dataset
        One result per law.

    Examples
    --------
    >>> from granmod.lattices import hexagonal
    >>> out = sweep_stiffness(  # PARDISO keeps its analysis (SuperLU, "auto" here, does not)
    ...     hexagonal(3, 3), [LinearContactLaw.from_ratio(1.0, r) for r in (0.1, 0.5)],
    ...     solver="pardiso", reuse="analysis",
    ... )
    >>> [int(ds["analysis_reused"]) for ds in out]
    [0, 1]
    """
    if reuse not in SWEEP_REUSE:
        raise ParameterError(f"reuse must be one of {SWEEP_REUSE}, got {reuse!r}")
    results: list[xr.Dataset] = []
    kept, factor_law = None, None
    t_factor, t_iteration = 0.0, float("inf")
    try:
        for law in laws:
            calc = DiscreteCalculator(law, **parameters)
            calc._keep_analysis, calc._kept_factor = True, kept
            if kept is not None and factor_law is not None and reuse != "analysis":
                kappa = _neighbour_condition(packing, factor_law, law)
                cheaper = _pcg_iterations(kappa) * t_iteration < t_factor
                calc._precondition_with_kept = np.isfinite(kappa) and (
                    reuse == "factor" or cheaper
                )
            ds = calc.compute(packing, fields=fields, loads=loads).result
            results.append(ds)
            if not bool(ds["factor_reused"]):
                factor_law = law
                t_factor = float(ds["time_factorisation"])
                t_iteration = float(ds["time_solve"]) / (int(ds["refinement_iterations"]) + 1)
            kept, calc._kept_factor = calc._kept_factor, None
    finally:
        if kept is not None:
            kept.free()
    return results
