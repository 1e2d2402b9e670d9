"""Preconditioned block conjugate gradients for the network's fluctuation problem.

The iterative counterpart of :mod:`granmod.solvers`: breakdown-free block conjugate
gradients (Ji & Li 2017) for ``K X = B`` with all load cases as the columns of one block,
and its preconditioners: the inverse of every particle's diagonal block (``"jacobi"``) and
smoothed-aggregation algebraic multigrid (``"amg"``, pyamg) with the rigid-body motions of
the particles as near-null space. Used by the ``krylov`` estimate (an energy upper bound at
every iteration) and by ``discrete`` with ``solver="iterative"`` (to discrete's residual).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .cells import batched_pinv_psd
from .errors import ParameterError

#: Preconditioners by name.
PRECONDITIONERS = ("jacobi", "two-level", "amg", "none")

Operator = Callable[[NDArray[np.float64]], NDArray[np.float64]]
#: Offset of the aggregation grid, in boxes (the golden section: irrational).
GRID_SHIFT = (np.sqrt(5.0) - 1.0) / 2.0
#: A search block of at most this condition number is orthonormalised by one Cholesky-QR
#: pass (loss of orthogonality ~ 1e-16 x 1e2² = 1e-12); a worse one by the SVD.
ONE_PASS_CONDITION = 1e2


# -------------------------------------------------------------------- preconditioners
def block_jacobi(blocks: NDArray[np.float64], dof: NDArray[np.int64]) -> Operator:
    """The inverse of every particle's diagonal block (pseudo-inverse if singular).

    Parameters
    ----------
    blocks : (N, p, p) array
        Every particle's diagonal block of the symmetric stiffness, held components
        included (their rows and columns are left out).
    dof : (N, p) int array
        Unknown of every particle component (-1: held, not an unknown).
    """
    n, p = dof.shape
    ndof = int(dof.max()) + 1 if dof.size else 0
    held = dof < 0  # decoupled with a unit diagonal: inverted as such, then dropped
    blocks = np.where(held[:, :, None] | held[:, None, :], 0.0, blocks)
    blocks[:, np.arange(p), np.arange(p)] += held
    inv, _ = batched_pinv_psd(blocks)
    rows = np.broadcast_to(dof[:, :, None], (n, p, p))
    cols = np.broadcast_to(dof[:, None, :], (n, p, p))
    ok = (rows >= 0) & (cols >= 0)
    M = sp.csr_matrix((inv[ok], (rows[ok], cols[ok])), shape=(ndof, ndof))
    return lambda r: M @ r


def diagonal_blocks_of(K: sp.csr_matrix, dof: NDArray[np.int64]) -> NDArray[np.float64]:
    """(N, p, p) every particle's diagonal block of the assembled ``K`` (0 where held)."""
    n, p = dof.shape
    rows = np.broadcast_to(dof[:, :, None], (n, p, p))
    cols = np.broadcast_to(dof[:, None, :], (n, p, p))
    ok = (rows >= 0) & (cols >= 0)
    blocks = np.zeros((n, p, p))
    blocks[ok] = np.asarray(K[rows[ok], cols[ok]]).ravel()
    return blocks


def rigid_body_modes(
    dof: NDArray[np.int64],
    positions: NDArray[np.float64],
    radii: NDArray[np.float64],
    rotations: bool,
) -> NDArray[np.float64]:
    """(ndof, 3 or 6) translations and rotations of the particles, as unknown vectors.

    A rigid rotation ``w`` moves a particle at ``positions`` by ``w x y`` and turns it by the
    radius-scaled ``theta = R w`` (``radii`` in the unit of ``positions``).
    """
    n, d = positions.shape
    r = 1 if d == 2 else 3
    modes = np.zeros((n, dof.shape[1], d + r))
    modes[:, np.arange(d), np.arange(d)] = 1.0
    if d == 2:
        modes[:, 0, 2], modes[:, 1, 2] = -positions[:, 1], positions[:, 0]
    else:
        y = positions
        modes[:, 0, 4], modes[:, 0, 5] = y[:, 2], -y[:, 1]
        modes[:, 1, 3], modes[:, 1, 5] = -y[:, 2], y[:, 0]
        modes[:, 2, 3], modes[:, 2, 4] = y[:, 1], -y[:, 0]
    if rotations:
        modes[:, d:, d:] = radii[:, None, None] * np.eye(r)
    valid = dof >= 0
    B = np.zeros((int(dof.max()) + 1 if dof.size else 0, d + r))
    B[dof[valid]] = modes[valid]
    return B


def smoothed_aggregation(K: sp.csr_matrix, near_null: NDArray[np.float64]) -> Operator:
    """One V-cycle of pyamg's smoothed aggregation on ``K + 1e-10 diag(K)``."""
    try:
        import pyamg
    except ImportError as exc:  # pragma: no cover - pyamg is a dependency
        raise ParameterError(f"preconditioner='amg' needs pyamg: {exc}") from None
    A = (K + sp.diags(1e-10 * K.diagonal())).tocsr()
    ml = pyamg.smoothed_aggregation_solver(
        A, B=near_null, symmetry="symmetric", max_coarse=500, coarse_solver="splu"
    )
    M = ml.aspreconditioner(cycle="V")
    return lambda r: np.column_stack([M @ r[:, j] for j in range(r.shape[1])])


def box_aggregates(fractional: NDArray[np.float64], per_box: float) -> NDArray[np.int64]:
    """Aggregate of every particle: the box of a regular grid of the cell that holds it.

    ``fractional`` (N, d) are positions in cell coordinates (wrapped into [0, 1)); the grid
    has about ``N / per_box`` boxes, the same number along every cell vector. Boxes do not
    wrap, so the positions of an aggregate's particles are consistent (no image jump). The
    grid is shifted by an irrational fraction of a box (:data:`GRID_SHIFT`), so that the
    sites of a lattice (rational cell coordinates, e.g. a particle at the origin) never lie
    on a grid line, where round-off (a rotated copy of the packing) would decide the box.
    """
    n, d = fractional.shape
    g = max(1, round((n / per_box) ** (1.0 / d)))
    cell = (fractional % 1.0) * g + GRID_SHIFT  # in [GRID_SHIFT, g + GRID_SHIFT)
    box = np.clip(np.floor(cell).astype(np.int64), 0, g)  # g + 1 boxes: two partial ends
    return np.ravel_multi_index(box.T, (g + 1,) * d)


def two_level(
    blocks: NDArray[np.float64],
    dof: NDArray[np.int64],
    W: sp.csr_matrix,
    positions: NDArray[np.float64],
    radii: NDArray[np.float64],
    rotations: bool,
    aggregates: NDArray[np.int64],
) -> Operator:
    """Block Jacobi plus an exact coarse correction on the rigid motions of aggregates.

    ``M r = J r + P (P^T K P)^-1 P^T r`` (additive two-level, symmetric positive definite):
    ``J`` the block-Jacobi inverse (:func:`block_jacobi`), ``P`` the rigid-body motions
    (:func:`rigid_body_modes`) of every aggregate of particles, about its own centre, and
    ``P^T K P = (W P)^T (W P)`` factorised once. The coarse space carries the long waves
    that block Jacobi alone resolves only over many iterations (plateaus of the energy).

    Parameters
    ----------
    blocks, dof
        As for :func:`block_jacobi`.
    W : (m, ndof) sparse matrix
        Energy operator: ``K = W^T W``.
    positions : (N, d) array
        Particle positions, consistent within every aggregate (length unit of ``radii``).
    radii : (N,) array
    rotations : bool
    aggregates : (N,) int array
        Aggregate of every particle (e.g. :func:`box_aggregates`).
    """
    from . import solvers

    jacobi = block_jacobi(blocks, dof)
    labels, agg = np.unique(aggregates, return_inverse=True)
    centre = np.zeros((labels.size, positions.shape[1]))
    np.add.at(centre, agg, positions)
    centre /= np.bincount(agg, minlength=labels.size)[:, None]
    local = rigid_body_modes(dof, positions - centre[agg], radii, rotations)  # (ndof, nm)
    nm = local.shape[1]
    owner = np.full(local.shape[0], -1, np.int64)
    valid = dof >= 0
    owner[dof[valid]] = np.broadcast_to(agg[:, None], dof.shape)[valid]
    rows = np.repeat(np.arange(local.shape[0]), nm)
    cols = (owner[:, None] * nm + np.arange(nm)).ravel()
    P = sp.csr_matrix((local.ravel(), (rows, cols)), shape=(local.shape[0], labels.size * nm))
    P = P[:, np.flatnonzero(np.asarray(abs(P).sum(axis=0)).ravel() > 0)].tocsr()
    WP = (W @ P).tocsr()
    coarse = (WP.T @ WP).tocsr()
    coarse = coarse + sp.diags(1e-10 * coarse.diagonal() + np.finfo(float).tiny)
    # SuperLU while small, PARDISO above (a 3D coarse problem fills in: measured,
    # docs/benchmarks.md "Krylov estimate")
    factor = solvers.factorize(sp.triu(coarse, format="csr"))
    PT = P.T.tocsr()
    return lambda r: jacobi(r) + P @ factor.solve(PT @ r)


@dataclass(frozen=True)
class NetworkOperators:
    """What the preconditioners are built from.

    Attributes
    ----------
    dof : (N, p) int array
        Unknown of every particle component (-1: held).
    positions : (N, d) array
        Particle positions (unwrapped for ``"amg"``; consistent within every aggregate for
        ``"two-level"``), in the length unit of ``radii``.
    radii : (N,) array
    rotations : bool
        Whether the unknowns hold rotations.
    K : (ndof, ndof) sparse matrix, optional
        The full symmetric stiffness (``"amg"``).
    W : (m, ndof) sparse matrix, optional
        Energy operator, ``K = W^T W`` (``"two-level"``).
    blocks : (N, p, p) array, optional
        Every particle's diagonal block (``"jacobi"``, ``"two-level"``; from ``K`` if absent).
    aggregates : (N,) int array, optional
        Aggregate of every particle (``"two-level"``).
    """

    dof: NDArray[np.int64]
    positions: NDArray[np.float64]
    radii: NDArray[np.float64]
    rotations: bool
    K: sp.csr_matrix | None = None
    W: sp.csr_matrix | None = None
    blocks: NDArray[np.float64] | None = None
    aggregates: NDArray[np.int64] | None = None

    def diagonal_blocks(self) -> NDArray[np.float64]:
        """The diagonal blocks, given or taken from ``K``."""
        if self.blocks is not None:
            return self.blocks
        if self.K is None:
            raise ParameterError("block preconditioners need K or its diagonal blocks")
        return diagonal_blocks_of(self.K, self.dof)


def preconditioner(name: str, ops: NetworkOperators) -> Operator:
    """The preconditioner ``name`` (:data:`PRECONDITIONERS`) built from ``ops``."""
    if name == "jacobi":
        return block_jacobi(ops.diagonal_blocks(), ops.dof)
    if name == "two-level":
        if ops.W is None or ops.aggregates is None:
            raise ParameterError("preconditioner='two-level' needs W and the aggregates")
        return two_level(
            ops.diagonal_blocks(), ops.dof, ops.W, ops.positions, ops.radii, ops.rotations,
            ops.aggregates,
        )  # fmt: skip
    if name == "amg":
        if ops.K is None:
            raise ParameterError("preconditioner='amg' needs the assembled matrix K")
        modes = rigid_body_modes(ops.dof, ops.positions, ops.radii, ops.rotations)
        return smoothed_aggregation(ops.K, modes)
    if name == "none":
        return lambda r: r
    raise ParameterError(f"preconditioner must be one of {PRECONDITIONERS}, got {name!r}")


# -------------------------------------------------------------------------- block CG
def _orthonormal_block(W: NDArray[np.float64], floor: float) -> NDArray[np.float64]:
    """Orthonormal basis of the columns of ``W`` whose singular values exceed ``floor``.

    A well-conditioned block (singular values within a factor :data:`ONE_PASS_CONDITION`,
    all above ``floor``) takes one Cholesky-QR pass through the Gram matrix ``W^T W`` (``n
    q²`` flops, orthonormal to about ``1e-16 x`` the condition squared); any other goes
    through the SVD, which resolves the small singular values that decide which directions
    are dependent (a load case nearly converged keeps its direction until it is).
    """
    if W.shape[1] == 0:
        return W
    s2, V = np.linalg.eigh(W.T @ W)
    s = np.sqrt(np.maximum(s2, 0.0))
    if s.min() > floor and s.max() <= ONE_PASS_CONDITION * s.min():
        return W @ (V / s)
    U, sv, _ = np.linalg.svd(W, full_matrices=False)
    return U[:, sv > floor]


def block_conjugate_gradients(
    K: Operator | None,
    M: Operator,
    B: NDArray[np.float64],
    max_iter: int,
    deflation_rtol: float = 1e-13,
    energy_rtol: float = 1e-14,
    factor: sp.csr_matrix | None = None,
) -> Iterator[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]]:
    """Iterates ``(X_k, R_k, W X_k)`` (k = 1, 2, ...) of preconditioned block CG for ``K X = B``.

    A generator: yields the iterate, its residual ``B - K X_k`` and, when ``K = W^T W`` is
    given by its ``factor`` ``W`` (then ``K`` may be None), ``W X_k`` (else None), after
    every iteration (``X_0 = 0`` is not yielded). Products with ``K = W^T W`` go through
    ``W``, whose image of the search block also updates ``W X`` (the energy factor of the
    iterate) at no further cost. Search directions are ``P_{k+1} = orth(Z_{k+1} + P_k
    beta_k)``, ``Z = M R`` (breakdown-free: directions with singular values at most
    ``deflation_rtol`` times the norm of the first block are dropped, and so are directions
    of the block whose energy ``p^T K p`` is at most ``energy_rtol`` times the largest: zero
    modes of a singular consistent ``K``); it ends when none is left (the Krylov space is
    invariant: ``X`` solves the system) or after ``max_iter``. The yielded arrays are
    updated in place by the next iteration (copy what is to be kept).
    """
    if K is None and factor is None:
        raise ParameterError("block_conjugate_gradients needs K or its factor W")
    WT = factor.T.tocsr() if factor is not None else None
    X = np.zeros_like(B)
    WX = np.zeros((factor.shape[0], B.shape[1])) if factor is not None else None
    R = B.copy()
    Z = M(R)
    floor = deflation_rtol * max(float(np.linalg.norm(Z, 2)), np.finfo(float).tiny)
    P = _orthonormal_block(Z, floor)
    for _ in range(max_iter):
        if P.shape[1] == 0:
            return
        if factor is not None and WT is not None:
            WP = factor @ P
            Q = WT @ WP
        else:
            assert K is not None
            WP, Q = None, K(P)
        # K-conjugate basis of the block; directions of zero energy (floppy modes of a
        # consistent semi-definite system) are dropped: they do not change the energy
        w, V = np.linalg.eigh(P.T @ Q)
        keep = w > energy_rtol * max(float(w.max()), 0.0)
        if not keep.any():
            return
        V, w = V[:, keep], w[keep]
        P, Q = P @ V, Q @ V
        alpha = (P.T @ R) / w[:, None]
        X += P @ alpha
        R -= Q @ alpha
        if WX is not None and WP is not None:
            WX += WP @ (V @ alpha)
        yield X, R, WX
        Z = M(R)
        P = _orthonormal_block(Z - P @ ((Q.T @ Z) / w[:, None]), floor)


__all__ = [
    "ONE_PASS_CONDITION",
    "PRECONDITIONERS",
    "NetworkOperators",
    "block_conjugate_gradients",
    "block_jacobi",
    "box_aggregates",
    "diagonal_blocks_of",
    "preconditioner",
    "rigid_body_modes",
    "smoothed_aggregation",
    "two_level",
]
