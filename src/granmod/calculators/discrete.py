"""The discrete ("computer simulation") method: exact static solve of the bonded network.

A mean displacement gradient ``eps_kl = d phi_l / d x_k`` is imposed on the periodic cell;
the unknowns are the periodic fluctuation of every particle translation ``u`` (``d`` per
particle) and every rotation ``omega`` (1 in 2D, 3 in 3D); the spring energy
``1/2 sum_c delta . K . delta`` with (eqn 1, DESIGN.md conventions)

    delta_j = eps_kj l_k + u^b_j - u^a_j + (omega^b x r^b - omega^a x r^a)_j,

``l = x_b + H s - x_a`` and the arms ``r^a = l R_a/(R_a+R_b)``, ``r^b = -l R_b/(R_a+R_b)``,
is minimised (eqns 8-9 with periodic boundary conditions instead of eqns 10-11). One sparse
Cholesky factorisation serves all ``d**2`` unit load cases of the non-symmetric strain space.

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

Null spaces (DESIGN.md), each handled exactly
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

Diagnostics: ``n_rattlers`` (pruned particles, including those without contacts),
``n_cluster_particles`` (in finite clusters), ``n_floppy_modes`` (zero-energy modes of the
fluctuation system beyond the global translation: exact, from the rank of a pivoted
Cholesky factorisation (LAPACK ``dpstrf``, tolerance 1e-12) of the Jacobi-scaled dense
stiffness, when the system has at most 1500 DOFs, else the lower bound ``max(0, maxwell_count)``;
``floppy_modes_exact`` tells which), ``maxwell_count`` (``d N_eff + n_rot - sum_c rank K_c -
d``: floppy modes minus states of self-stress), ``n_zero_modes`` (strain modes not carried),
``carries_compression``, ``carries_shear``, ``max_residual``, ``solver``, timings.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp
import xarray as xr
from numpy.typing import NDArray
from scipy.linalg.lapack import dpstrf
from scipy.sparse.csgraph import breadth_first_order, connected_components

from .. import solvers
from ..errors import GranmodWarning, MechanismWarning, ParameterError, SolverError
from ..laws import LinearContactLaw, contact_stiffness_tensors
from ..packing import Packing
from ..results import CalculationOutput
from ..tensors import VOIGT_NAMES, voigt_to_full
from .base import Calculator
from .options import FRACTION, Option

#: Largest number of DOFs for which the floppy modes are counted exactly (dense eigenvalues).
DENSE_FLOPPY_LIMIT = 1500


# --------------------------------------------------------------------------- kinematics
def _arm_matrices(r: NDArray[np.float64], radius: NDArray[np.float64], rdim: int):
    """(M, d, d + rdim) map ``[u, theta] -> u + omega x r`` with ``theta = R omega``."""
    m, d = r.shape
    S = np.zeros((m, d, d + rdim))
    S[:, np.arange(d), np.arange(d)] = 1.0
    if rdim:
        q = r / radius[:, None]
        if d == 2:  # omega x r = omega (-r_y, r_x)
            S[:, 0, 2] = -q[:, 1]
            S[:, 1, 2] = q[:, 0]
        else:  # (omega x r)_i = e_ijk omega_j r_k
            S[:, 0, 4], S[:, 0, 5] = q[:, 2], -q[:, 1]
            S[:, 1, 3], S[:, 1, 5] = -q[:, 2], q[:, 0]
            S[:, 2, 3], S[:, 2, 4] = q[:, 1], -q[:, 0]
    return S


def _affine(l: NDArray[np.float64]) -> NDArray[np.float64]:
    """(M, d, d*d) relative displacement of the unit strains: ``delta_j = eps_kj l_k``."""
    m, d = l.shape
    out = np.zeros((m, d, d, d))  # [c, j, k, m'] = l_k delta_jm'
    for j in range(d):
        out[:, j, :, j] = l
    return out.reshape(m, d, d * d)


# ------------------------------------------------------------------------------ pruning
def _prune(n_particles: int, a, b, tangential, normals, dim: int):
    """Iterated removal of particles whose own DOFs can relax all their contacts.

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
        alive_p = stage_p < 0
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
    _, pred = breadth_first_order(g2, N, directed=False, return_predecessors=True)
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
    w = step.copy()
    par = parent.copy()
    while np.any(par != par[par]):
        w = w + w[par]
        par = par[par]
    w = w[:N]
    z = shifts - w[b] + w[a]
    hasz = keep_c & np.any(z != 0, axis=1)
    periodic = np.bincount(labels[a[hasz]], minlength=n_comp) > 0
    return labels, w, z, periodic


# ----------------------------------------------------------------------------- assembly
def _assemble(N, a, b, Kc, Sa, Sb, has_t, has_r, d, rdim):
    """Upper triangle (CSR) of the stiffness on the listed DOFs, particle-major numbering."""
    p = d + rdim
    nt = np.where(has_t, d, 0)
    nr = np.where(has_r, rdim, 0)
    off = np.concatenate([[0], np.cumsum(nt + nr)])
    ndof = int(off[-1])
    dof = np.full((N, p), -1, np.int64)
    tmask = np.broadcast_to(has_t[:, None], (N, d))
    dof[:, :d] = np.where(tmask, off[:-1, None] + np.arange(d), -1)
    if rdim:
        rmask = np.broadcast_to(has_r[:, None], (N, rdim))
        dof[:, d:] = np.where(rmask, off[:-1, None] + nt[:, None] + np.arange(rdim), -1)
    idx_t = np.int32 if ndof < 2**31 - 1 else np.int64
    dof = dof.astype(idx_t)
    KSb = Kc @ Sb
    Kaa = Sa.transpose(0, 2, 1) @ (Kc @ Sa)
    Kbb = Sb.transpose(0, 2, 1) @ KSb
    Kab = -(Sa.transpose(0, 2, 1) @ KSb)
    selfc = a == b
    iu, ju = np.triu_indices(p)
    diag = np.empty((N, iu.size))
    for e, (i, j) in enumerate(zip(iu, ju, strict=True)):
        v = np.bincount(a, Kaa[:, i, j], minlength=N) + np.bincount(b, Kbb[:, i, j], minlength=N)
        if selfc.any():
            v += np.bincount(a[selfc], Kab[selfc, i, j] + Kab[selfc, j, i], minlength=N)
        diag[:, e] = v
    ns = np.flatnonzero(~selfc)
    fwd = (a[ns] < b[ns])[:, None, None]
    da = dof[a[ns]][:, :, None]  # row index of entry (i, j) of K_ab when a < b
    db = dof[b[ns]][:, None, :]
    # a > b: the upper-triangle block is K_ab^T, i.e. entry (i, j) goes to (dof_b j, dof_a i)
    r = np.concatenate([dof[:, iu].ravel(), np.where(fwd, da, db).ravel()])
    c = np.concatenate([dof[:, ju].ravel(), np.where(fwd, db, da).ravel()])
    v = np.concatenate([diag.ravel(), Kab[ns].ravel()])
    ok = (r >= 0) & (c >= 0)
    upper = sp.coo_matrix((v[ok], (r[ok], c[ok])), shape=(ndof, ndof)).tocsr()
    upper.sum_duplicates()
    upper.sort_indices()
    return upper, dof


def _scatter(dof_a, dof_b, va, vb, ndof):
    """Sum per-contact DOF vectors ``va`` (Mc, p, q) at ``dof_a`` and ``vb`` at ``dof_b``."""
    idx = np.concatenate([dof_a, dof_b]).ravel()
    val = np.concatenate([va, vb]).reshape(idx.size, va.shape[-1])
    ok = idx >= 0
    idx, val = idx[ok], val[ok]
    return np.stack(
        [np.bincount(idx, val[:, q], minlength=ndof) for q in range(val.shape[1])], axis=1
    )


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
    Psym = P @ np.linalg.pinv(P)  # projector onto symmetric strains (full space)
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


# --------------------------------------------------------------------------- calculator
class DiscreteCalculator(Calculator):
    """Exact effective stiffness and fields of the bonded contact network (eqns 8-11).

    Parameters
    ----------
    law : LinearContactLaw
        Contact stiffnesses (scalars or one value per contact).
    solver : {"auto", "pardiso", "superlu", "splu_default"}
        Sparse factorisation (:mod:`granmod.solvers`); ``"auto"``: PARDISO if available.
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
    max_iterations : int
        Largest number of conjugate-gradient refinement iterations.
    zero_modulus_rtol : float
        Eigenvalues of C below this fraction of the largest are mechanisms (exactly 0).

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
    #: CG iterations a single-precision attempt may take before it is redone in double.
    single_precision_max_iterations: ClassVar[int] = 30
    default_parameters: ClassVar[dict[str, Any]] = {
        "solver": "auto",
        "precision": "auto",
        "tether": 1e-10,
        "residual_tol": 1e-10,
        "max_iterations": 200,
        "zero_modulus_rtol": 1e-18,
    }
    option_specs: ClassVar[dict[str, Option]] = {
        "solver": Option.choice(*solvers.SOLVERS),
        "precision": Option.choice("auto", *solvers.PRECISIONS),
        "tether": FRACTION,
        "residual_tol": FRACTION,
        "max_iterations": Option.integer(low=0),
        "zero_modulus_rtol": FRACTION,
    }

    def calculate(
        self, packing: Packing, strains: NDArray[np.float64] | None
    ) -> CalculationOutput:
        """Stiffness, and the fields of the (L, d, d) mean ``strains`` if given."""
        prm = self.parameters
        if prm["solver"] not in solvers.SOLVERS:
            raise ParameterError(f"solver must be one of {solvers.SOLVERS}, got {prm['solver']!r}")
        if prm["precision"] not in ("auto", *solvers.PRECISIONS):
            raise ParameterError(
                f"precision must be one of {('auto', *solvers.PRECISIONS)}, "
                f"got {prm['precision']!r}"
            )
        for key in ("tether", "residual_tol", "zero_modulus_rtol"):
            if not (np.isfinite(prm[key]) and 0 < prm[key] < 1):
                raise ParameterError(f"{key} must be in (0, 1), got {prm[key]!r}")
        t0 = time.perf_counter()
        d = packing.dim
        N, M = packing.n_particles, packing.n_contacts
        kn, ks = self.law.per_contact(packing)
        R0 = float(packing.radii.mean())
        k0 = float(kn.mean()) if M else 1.0
        kn_s, ks_s = kn / k0, ks / k0
        a, b = packing.contacts[:, 0], packing.contacts[:, 1]
        l = packing.branch_vectors / R0
        nrm = packing.normals
        ra, rb = packing.contact_arms
        rad = packing.radii / R0
        rot = bool(np.any(ks > 0))
        rdim = (1 if d == 2 else 3) if rot else 0
        tang = ks > 0

        # ---- null spaces: pruning, finite clusters, pinning
        stage_p, stage_c, n_stages = _prune(N, a, b, tang, nrm, d)
        keep_p, keep_c = stage_p < 0, stage_c < 0
        labels, w, _z, periodic = _periodic_components(N, a, b, packing.shifts, keep_c, keep_p)
        finite_p = keep_p & ~periodic[np.maximum(labels, 0)] if periodic.size else keep_p & False
        core_p = keep_p & ~finite_p
        core_c = keep_c & core_p[a]
        ci = np.flatnonzero(core_c)
        ac, bc = a[ci], b[ci]
        has_r = np.zeros(N, bool)
        if rot:
            has_r[ac[tang[ci]]] = True
            has_r[bc[tang[ci]]] = True
        has_t = core_p.copy()
        comps = labels[core_p]
        if comps.size:
            pins = np.flatnonzero(core_p)[np.unique(comps, return_index=True)[1]]
            has_t[pins] = False
        Kc = contact_stiffness_tensors(nrm[ci], kn_s[ci], ks_s[ci])
        Sa = _arm_matrices(ra[ci] / R0, rad[ac], rdim)
        Sb = _arm_matrices(rb[ci] / R0, rad[bc], rdim)
        upper, dof = _assemble(N, ac, bc, Kc, Sa, Sb, has_t, has_r, d, rdim)
        ndof = upper.shape[0]
        daff = _affine(l[ci])
        faff = Kc @ daff  # (Mc, d, d*d)
        rhs = _scatter(
            dof[ac], dof[bc],
            np.einsum("cip,ciq->cpq", Sa, faff), -np.einsum("cip,ciq->cpq", Sb, faff), ndof,
        )  # fmt: skip
        fscale = np.sqrt(np.einsum("ciq,ciq->q", faff, faff))
        t1 = time.perf_counter()

        # ---- factorise once (tether), solve all d*d unit load cases
        X = np.zeros((ndof, d * d))
        res = np.zeros(d * d)
        iters, tau, name, info = 0, prm["tether"], "none", {}
        t2 = t1
        reused = False
        factor_precision = "none"
        if ndof:
            diagK = upper.diagonal()
            first = upper.indptr[:-1]  # sorted upper triangle: the diagonal comes first
            if not np.array_equal(upper.indices[first], np.arange(ndof)):
                raise SolverError("discrete: assembled matrix lacks a stored diagonal")

            def tethered(tau: float) -> sp.csr_matrix:
                # same pattern as K whatever the values (no zero is dropped): refactorable
                m = upper.copy()
                m.data[first] += tau * diagK
                return m

            kept, self._kept_factor = self._kept_factor, None
            if kept is not None:  # the analysis to reuse fixes the precision
                first_try = kept.precision
            elif prm["precision"] == "auto":
                n_single = self.single_precision_min_dof.get(d)
                softest = float(np.min(ks_s[tang] / kn_s[tang])) if rdim else 0.0
                large = n_single is not None and ndof >= n_single
                first_try = (
                    "single" if large and softest >= self.single_precision_min_ks_kn else "double"
                )
            else:
                first_try = prm["precision"]
            attempts = ["single", "double"] if first_try == "single" else ["double"]
            # tether of the first factorisation, growth factor after a failure, last tether
            tethers = {
                "double": (prm["tether"], 1e3, 1e-6),
                "single": (max(prm["tether"], solvers.SINGLE_TETHER), 10.0, 1e-4),
            }
            for precision in attempts:
                tau, grow, last_tau = tethers[precision]
                factor = None
                if kept is not None:  # same network, new stiffnesses: keep the analysis
                    try:
                        kept.refactor(tethered(tau))
                        factor, reused = kept, kept.name == "pardiso"  # SuperLU: fresh
                    except (ParameterError, SolverError):  # other pattern / not definite
                        kept.free()
                    kept = None
                last = precision == attempts[-1]
                while factor is None:
                    try:
                        factor = solvers.factorize(tethered(tau), prm["solver"], precision)
                    except SolverError:
                        if tau >= last_tau:
                            if last:
                                raise
                            break
                        tau *= grow
                if factor is None:
                    continue  # single precision could not factorise: double
                name, info = factor.name, factor.info
                t2 = time.perf_counter()
                maxiter = int(prm["max_iterations"])
                if not last:
                    maxiter = min(maxiter, self.single_precision_max_iterations)
                rep = solvers.solve_consistent(upper, factor, rhs, scale=fscale, maxiter=maxiter)
                X, res, iters = rep.x, rep.residual, rep.iterations
                if np.max(res) <= prm["residual_tol"] or last:
                    break
                factor.free()  # single precision did not refine to the tolerance: double
            if prm["precision"] == "single" and factor.precision == "double":
                warnings.warn(
                    "discrete: the single-precision factorisation failed or did not refine "
                    "to residual_tol; solved with a double-precision factorisation",
                    GranmodWarning,
                    stacklevel=3,
                )
            factor_precision = factor.precision
            if self._keep_analysis:
                self._kept_factor = factor
            else:
                factor.free()
            if np.max(res) > prm["residual_tol"]:
                raise SolverError(
                    f"discrete solve: relative residual {np.max(res):.3g} above residual_tol "
                    f"{prm['residual_tol']:.3g} after {iters} refinement iterations"
                )
        t3 = time.perf_counter()

        # ---- stiffness from the equilibrium relative displacements (Gram form)
        p = d + rdim
        Xp = np.zeros((N, p, d * d))
        valid = dof >= 0
        Xp[valid] = X[dof[valid]]
        Dc = daff - Sa @ Xp[ac] + Sb @ Xp[bc]  # (Mc, d, d*d)
        sqK = contact_stiffness_tensors(nrm[ci], np.sqrt(kn_s[ci]), np.sqrt(ks_s[ci]))
        G = (sqK @ Dc).reshape(-1, d * d)
        R = np.linalg.qr(G, mode="r") if G.shape[0] else np.zeros((0, d * d))
        scale = k0 * R0**2 / packing.volume
        C_raw = scale * (R.T @ R)
        G_aff = (sqK @ daff).reshape(-1, d * d) @ voigt_to_full(d)
        s_ref = float(np.sqrt(max(np.linalg.eigvalsh(G_aff.T @ G_aff).max(), 0.0)))
        C, mech = _clean_stiffness(R, d, prm["zero_modulus_rtol"], s_ref)
        C = scale * C
        cnorm = np.abs(C_raw).max() if C_raw.size else 0.0
        stress_form = scale * np.einsum("ck,cjq->kjq", l[ci], Kc @ Dc).reshape(d * d, d * d)
        mismatch = float(np.abs(stress_form - C_raw).max() / cnorm) if cnorm > 0 else 0.0
        Psym = voigt_to_full(d) @ np.linalg.pinv(voigt_to_full(d))
        anti = float(np.abs(C_raw - Psym @ C_raw @ Psym).max() / cnorm) if cnorm > 0 else 0.0

        # ---- fields
        fields: dict[str, NDArray[np.float64]] = {}
        if strains is not None:
            Xp = self._reconstruct(
                packing, Xp, stage_p, stage_c, n_stages, finite_p, w, l, nrm, ra, rb, rad,
                rdim, R0,
            )  # fmt: skip
            fields = self._fields(
                packing, np.asarray(strains, float), Xp, kn, ks, core_c, l, nrm, ra, rb, rad,
                rdim, R0,
            )  # fmt: skip
        t4 = time.perf_counter()

        if mech.n_zero:
            names = VOIGT_NAMES[d]
            modes = [
                " + ".join(f"{v:.3g} {names[i]}" for i, v in enumerate(col) if v != 0)
                for col in mech.null_voigt.T
            ]
            warnings.warn(
                f"the contact network cannot carry {mech.n_zero} symmetric strain mode(s) "
                f"(Voigt: {'; '.join(modes)}): modulus set to 0 on them "
                f"(eigenvalue <= {prm['zero_modulus_rtol']:.0e} x the uniform-strain scale)",
                MechanismWarning,
                stacklevel=3,
            )
        n_rot_all = int(has_r.sum()) if rot else 0
        ranks = np.where(tang, d, 1)
        active = packing.contacts_per_particle > 0
        has_r_all = np.zeros(N, bool)
        if rot:
            has_r_all[a[tang]] = True
            has_r_all[b[tang]] = True
        ndof_all = d * int(active.sum()) + rdim * int(has_r_all.sum())
        maxwell = ndof_all - int(ranks.sum()) - d
        floppy, exact = self._floppy_modes(
            N,
            a,
            b,
            nrm,
            kn_s,
            ks_s,
            ra,
            rb,
            packing.radii,
            active,
            has_r_all,
            d,
            rdim,
            ndof_all,
            maxwell,
        )
        diag = {
            "n_rattlers": int((stage_p >= 0).sum()),
            "n_cluster_particles": int(finite_p.sum()),
            "n_load_bearing_contacts": int(ci.size),
            "n_periodic_pieces": int(periodic.sum()),
            "n_floppy_modes": floppy,
            "floppy_modes_exact": exact,
            "maxwell_count": maxwell,
            "n_zero_modes": mech.n_zero,
            "carries_compression": mech.carries_compression,
            "carries_shear": mech.carries_shear,
            "n_dof": ndof,
            "n_rotational_dof": n_rot_all * rdim,
            "max_residual": float(np.max(res)) if res.size else 0.0,
            "refinement_iterations": int(iters),
            "tether": float(tau),
            "stress_energy_mismatch": mismatch,
            "antisymmetric_residual": anti,
            "solver": name,
            "factor_precision": factor_precision,
            "factor_nnz": int(info.get("factor_nnz", 0)),
            "analysis_reused": reused,
            "time_assembly": t1 - t0,
            "time_factorisation": t2 - t1,
            "time_solve": t3 - t2,
            "time_fields": t4 - t3,
        }
        return CalculationOutput(stiffness=C, fields=fields, diagnostics=diag)

    # ----------------------------------------------------------------------- helpers
    @staticmethod
    def _reconstruct(packing, Xp, stage_p, stage_c, n_stages, finite_p, w, l, nrm, ra, rb, rad,
                     rdim, R0):  # fmt: skip
        """DOFs of finite clusters and pruned particles that make their contacts force-free."""
        d = packing.dim
        a, b = packing.contacts[:, 0], packing.contacts[:, 1]
        if finite_p.any():
            y = (packing.positions + w @ packing.cell.T) / R0
            f = np.flatnonzero(finite_p)
            U = np.zeros((f.size, d, d, d))  # [n, j, k, m] = -y_k delta_jm
            for j in range(d):
                U[:, j, :, j] = -y[f]
            Xp[f, :d] = U.reshape(f.size, d, d * d)
        for s in reversed(range(n_stages)):
            cs = np.flatnonzero(stage_c == s)
            if cs.size == 0:
                continue
            ca, cb = a[cs], b[cs]
            own_b = stage_p[cb] == s
            owner = np.where(own_b, cb, ca)
            sgn = np.where(own_b, 1.0, -1.0)
            Sa = _arm_matrices(ra[cs] / R0, rad[ca], rdim)
            Sb = _arm_matrices(rb[cs] / R0, rad[cb], rdim)
            rest = _affine(l[cs]) - Sa @ Xp[ca] + Sb @ Xp[cb]  # owner's DOFs are still 0
            cnt = np.bincount(owner, minlength=packing.n_particles)
            single = cnt[owner] == 1
            Xp[owner[single], :d] = -sgn[single, None, None] * rest[single]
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
                A[slot, row] = sgn[cm, None] * nrm[cs[cm]]
                rhs[slot, row] = -np.einsum("ci,ciq->cq", nrm[cs[cm]], rest[cm])
                Xp[uo, :d] = np.linalg.pinv(A) @ rhs
        return Xp

    def _fields(self, packing, strains, Xp, kn, ks, core_c, l, nrm, ra, rb, rad, rdim, R0):
        d = packing.dim
        N, M = packing.n_particles, packing.n_contacts
        if strains.ndim != 3 or strains.shape[1:] != (d, d):
            raise ParameterError(f"strains must have shape (L, {d}, {d}), got {strains.shape}")
        L = strains.shape[0]
        E = strains.reshape(L, d * d)
        a, b = packing.contacts[:, 0], packing.contacts[:, 1]
        Sa = _arm_matrices(ra / R0, rad[a], rdim)
        Sb = _arm_matrices(rb / R0, rad[b], rdim)
        D = _affine(l) - Sa @ Xp[a] + Sb @ Xp[b]  # (M, d, d*d), lengths / R0
        delta = R0 * np.einsum("cjq,Lq->Lcj", D, E, optimize=True)
        K = contact_stiffness_tensors(nrm, np.where(core_c, kn, 0.0), np.where(core_c, ks, 0.0))
        f = np.einsum("cij,Lcj->Lci", K, delta, optimize=True)
        lp = packing.branch_vectors
        lf = lp[None, :, :, None] * f[:, :, None, :]  # (L, M, d, d)
        inc = sp.coo_matrix(
            (np.ones(2 * M), (np.concatenate([a, b]), np.tile(np.arange(M), 2))), shape=(N, M)
        ).tocsr()
        vcell = packing.particle_volumes * (1.0 + packing.void_ratio)
        cell = (inc @ lf.transpose(1, 0, 2, 3).reshape(M, -1)).reshape(N, L, d, d)
        cell = cell.transpose(1, 0, 2, 3) / (2.0 * vcell[None, :, None, None])
        # cell strain: least-squares fit delta_j = eps_kj l_k over the particle's contacts,
        # eps^n = pinv(sum l l) sum l delta (exact under a uniform strain; pseudo-inverse in
        # the directions its contacts do not span, zero for a particle without contacts)
        ll = (inc @ (lp[:, :, None] * lp[:, None, :]).reshape(M, -1)).reshape(N, d, d)
        ld = (lp[None, :, :, None] * delta[:, :, None, :]).transpose(1, 0, 2, 3)
        ld = (inc @ ld.reshape(M, -1)).reshape(N, L, d, d)
        scale2 = np.maximum(np.einsum("nii->n", ll), np.finfo(float).tiny)
        fit = np.linalg.pinv(ll / scale2[:, None, None], rcond=1e-10) / scale2[:, None, None]
        cell_strain = np.einsum("nki,nLij->Lnkj", fit, ld, optimize=True)
        if d == 2:
            t = np.stack([-nrm[:, 1], nrm[:, 0]], axis=1)
            tan_d = np.einsum("Lci,ci->Lc", delta, t)
            tan_f = np.einsum("Lci,ci->Lc", f, t)
        else:
            dn = np.einsum("Lci,ci->Lc", delta, nrm)
            fn = np.einsum("Lci,ci->Lc", f, nrm)
            tan_d = np.linalg.norm(delta - dn[..., None] * nrm, axis=-1)
            tan_f = np.linalg.norm(f - fn[..., None] * nrm, axis=-1)
        nax = 1 if d == 2 else 3
        rotation = np.zeros((L, N, nax))
        if rdim:
            theta = np.einsum("nrq,Lq->Lnr", Xp[:, d:], E, optimize=True)
            rotation = theta * R0 / packing.radii[None, :, None]
        return {
            "displacement": R0 * np.einsum("njq,Lq->Lnj", Xp[:, :d], E, optimize=True),
            "rotation": rotation,
            "relative_displacement": delta,
            "normal_displacement": np.einsum("Lci,ci->Lc", delta, nrm),
            "tangential_displacement": tan_d,
            "contact_force": f,
            "normal_force": np.einsum("Lci,ci->Lc", f, nrm),
            "tangential_force": tan_f,
            "cell_volume": vcell,
            "cell_stress": cell,
            "cell_strain": cell_strain,
            "mean_stress": lf.sum(axis=1) / packing.volume,
            "energy": 0.5 * np.einsum("Lci,Lci->L", delta, f),
        }

    @staticmethod
    def _floppy_modes(N, a, b, nrm, kn_s, ks_s, ra, rb, radii, active, has_r, d, rdim, ndof_all,
                      maxwell):  # fmt: skip
        """Zero-energy modes beyond the global translation: exact if small, else a bound."""
        if ndof_all > DENSE_FLOPPY_LIMIT or a.size == 0:
            return max(0, maxwell), False
        Kc = contact_stiffness_tensors(nrm, kn_s, ks_s)
        Sa = _arm_matrices(ra, radii[a], rdim)  # only r / R enters: any length unit
        Sb = _arm_matrices(rb, radii[b], rdim)
        upper, _ = _assemble(N, a, b, Kc, Sa, Sb, active, has_r, d, rdim)
        K = solvers.full_from_upper(upper).toarray()
        dg = np.diag(K)
        s = np.zeros_like(dg)
        s[dg > 0] = 1.0 / np.sqrt(dg[dg > 0])  # a zero row is a floppy mode by itself
        # rank-revealing (pivoted) Cholesky of the Jacobi-scaled matrix, n^3/3 flops
        _, _, rank, _ = dpstrf(K * s[:, None] * s[None, :], tol=1e-12)
        return K.shape[0] - int(rank) - d, True


def sweep_stiffness(
    packing: Packing,
    laws: Sequence[LinearContactLaw],
    fields: bool = False,
    loads: tuple[list[str], NDArray[np.float64]] | None = None,
    **parameters: Any,
) -> list[xr.Dataset]:
    """Discrete results of one network for several contact laws (e.g. a Ks/Kn sweep).

    The sparsity pattern of the stiffness depends only on the network and on which contacts
    have ``Ks > 0``; when consecutive laws keep it, the symbolic analysis (ordering,
    elimination tree) of the factorisation is reused and only the numerical factorisation is
    redone (PARDISO ``phase 22``; diagnostic ``analysis_reused``). Every result is the same,
    to round-off, as a fresh :class:`DiscreteCalculator` computation, with the same residual
    checks.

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
    **parameters
        :class:`DiscreteCalculator` parameters.

    Returns
    -------
    list of xarray.Dataset
        One result per law.

    Examples
    --------
    >>> from granmod.lattices import hexagonal
    >>> out = sweep_stiffness(
    ...     hexagonal(3, 3), [LinearContactLaw.from_ratio(1.0, r) for r in (0.1, 0.5)]
    ... )
    >>> [int(ds["analysis_reused"]) for ds in out]
    [0, 1]
    """
    results = []
    kept = None
    try:
        for law in laws:
            calc = DiscreteCalculator(law, **parameters)
            calc._keep_analysis, calc._kept_factor = True, kept
            results.append(calc.compute(packing, fields=fields, loads=loads).result)
            kept, calc._kept_factor = calc._kept_factor, None
    finally:
        if kept is not None:
            kept.free()
    return results
