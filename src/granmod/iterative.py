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

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .cells import batched_pinv_psd
from .errors import ParameterError

#: Preconditioners by name.
PRECONDITIONERS = ("jacobi", "amg", "none")

Operator = Callable[[NDArray[np.float64]], NDArray[np.float64]]


# -------------------------------------------------------------------- preconditioners
def block_jacobi(K: sp.csr_matrix, dof: NDArray[np.int64]) -> Operator:
    """The inverse of every particle's diagonal block of ``K`` (pseudo-inverse if singular).

    Parameters
    ----------
    K : (ndof, ndof) sparse matrix
        The full symmetric stiffness.
    dof : (N, p) int array
        Unknown of every particle component (-1: held, not an unknown).
    """
    n, p = dof.shape
    rows = np.broadcast_to(dof[:, :, None], (n, p, p))
    cols = np.broadcast_to(dof[:, None, :], (n, p, p))
    ok = (rows >= 0) & (cols >= 0)
    blocks = np.zeros((n, p, p))
    blocks[ok] = np.asarray(K[rows[ok], cols[ok]]).ravel()
    held = dof < 0  # decoupled with a unit diagonal: inverted as such, then dropped
    blocks[:, np.arange(p), np.arange(p)] += held
    inv, _ = batched_pinv_psd(blocks)
    M = sp.csr_matrix((inv[ok], (rows[ok], cols[ok])), shape=K.shape)
    return lambda r: M @ r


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


def preconditioner(
    name: str,
    K: sp.csr_matrix,
    dof: NDArray[np.int64],
    positions: NDArray[np.float64],
    radii: NDArray[np.float64],
    rotations: bool,
) -> Operator:
    """The preconditioner ``name`` (:data:`PRECONDITIONERS`) of ``K``."""
    if name == "jacobi":
        return block_jacobi(K, dof)
    if name == "amg":
        return smoothed_aggregation(K, rigid_body_modes(dof, positions, radii, rotations))
    if name == "none":
        return lambda r: r
    raise ParameterError(f"preconditioner must be one of {PRECONDITIONERS}, got {name!r}")


# -------------------------------------------------------------------------- block CG
def _orthonormal_block(W: NDArray[np.float64], floor: float) -> NDArray[np.float64]:
    """Orthonormal basis of the columns of ``W`` whose singular values exceed ``floor``."""
    if W.shape[1] == 0:
        return W
    U, s, _ = np.linalg.svd(W, full_matrices=False)
    return U[:, s > floor]


def block_conjugate_gradients(
    K: Operator,
    M: Operator,
    B: NDArray[np.float64],
    max_iter: int,
    deflation_rtol: float = 1e-13,
    energy_rtol: float = 1e-14,
) -> Iterator[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Iterates ``(X_k, R_k)`` (k = 1, 2, ...) of preconditioned block CG for ``K X = B``.

    A generator: yields the iterate and its residual ``B - K X_k`` after every iteration
    (``X_0 = 0`` is not yielded). Search directions are ``P_{k+1} = orth(Z_{k+1} + P_k
    beta_k)``, ``Z = M R`` (breakdown-free: directions with singular values at most
    ``deflation_rtol`` times the norm of the first block are dropped, and so are directions
    of the block whose energy ``p^T K p`` is at most ``energy_rtol`` times the largest: zero
    modes of a singular consistent ``K``); it ends when none is left (the Krylov space is
    invariant: ``X`` solves the system) or after ``max_iter``.
    """
    X = np.zeros_like(B)
    R = B.copy()
    Z = M(R)
    floor = deflation_rtol * max(float(np.linalg.norm(Z, 2)), np.finfo(float).tiny)
    P = _orthonormal_block(Z, floor)
    for _ in range(max_iter):
        if P.shape[1] == 0:
            return
        Q = K(P)
        # K-conjugate basis of the block; directions of zero energy (floppy modes of a
        # consistent semi-definite system) are dropped: they do not change the energy
        w, V = np.linalg.eigh(P.T @ Q)
        keep = w > energy_rtol * max(float(w.max()), 0.0)
        if not keep.any():
            return
        P, Q, w = P @ V[:, keep], Q @ V[:, keep], w[keep]
        alpha = (P.T @ R) / w[:, None]
        X = X + P @ alpha
        R = R - Q @ alpha
        yield X, R
        Z = M(R)
        P = _orthonormal_block(Z - P @ ((Q.T @ Z) / w[:, None]), floor)


__all__ = [
    "PRECONDITIONERS",
    "block_conjugate_gradients",
    "block_jacobi",
    "preconditioner",
    "rigid_body_modes",
    "smoothed_aggregation",
]
