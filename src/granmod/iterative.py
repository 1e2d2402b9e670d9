"""Preconditioned block conjugate gradients for the network's fluctuation problem.

The iterative counterpart of :mod:`granmod.solvers`: breakdown-free block conjugate
gradients (Ji & Li 2017) for ``K X = B`` with all load cases as the columns of one block,
and its preconditioners: the inverse of every particle's diagonal block (``"jacobi"``) and
smoothed-aggregation algebraic multigrid (``"amg"``, pyamg) with the rigid-body motions of
the particles as near-null space. Used by the ``krylov`` estimate (an energy upper bound at
every iteration) and by ``discrete`` with ``solver="iterative"`` (to discrete's residual).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import ctypes
import functools
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .cells import batched_pinv_psd
from .errors import ParameterError
from .network import ContactNetwork

#: Preconditioners by name.
PRECONDITIONERS = ("jacobi", "two-level", "amg", "none")

Operator = Callable[[NDArray[np.float64]], NDArray[np.float64]]
#: Floating-point types of the iterations' blocks: double, or single for the tall blocks and
#: sparse products of a krylov estimate (:func:`block_conjugate_gradients`).
FLOAT_TYPES = (np.float64, np.float32)
#: Offset of the aggregation grid, in boxes (the golden section: irrational).
GRID_SHIFT = (np.sqrt(5.0) - 1.0) / 2.0
#: A search block of at most this condition number is orthonormalised by one Cholesky-QR
#: pass (loss of orthogonality ~ 1e-16 x 1e2² = 1e-12); a worse one by the SVD.
ONE_PASS_CONDITION = 1e2
#: Coarse problems of ``"two-level"`` up to this many unknowns are factorised dense.
DENSE_COARSE = 4000


#: Particles per aggregate of the ``"two-level"`` coarse space, by dimension.
AGGREGATE_SIZE: dict[int, float] = {2: 32.0, 3: 64.0}
#: Most aggregates of ``"two-level"``, by dimension (larger packings get larger aggregates):
#: in 3D every aggregate couples to its 26 neighbours and the coarse problem is nearly
#: dense, so it is kept small enough for a dense factor (docs/benchmarks.md, "Krylov
#: estimate").
MAX_AGGREGATES: dict[int, float] = {2: float("inf"), 3: 216.0}


# ---------------------------------------------------------------------- products
#: Sparse matrices from this many non-zeros are multiplied into dense blocks by MKL's sparse
#: BLAS (:func:`sparse_product`); below, scipy's kernel takes well under a millisecond and
#: the process does not load the wrapper (0.2 s).
MKL_PRODUCT_MIN_NNZ = 100_000


@functools.lru_cache(maxsize=1)
def _mkl_sparse_dense() -> Any:
    """sparse_dot_mkl's ``dot_product_mkl``, or None where MKL cannot be loaded.

    The ``mkl_rt`` library is the one the ``mkl`` wheel installs for PARDISO, passed to the
    wrapper through ``MKL_RT`` (:func:`granmod.solvers.prepare_mkl_environment`).
    """
    from .solvers import prepare_mkl_environment

    prepare_mkl_environment()
    try:
        from sparse_dot_mkl import dot_product_mkl

        probe = dot_product_mkl(sp.identity(2, format="csr"), np.ones((2, 1)))
        if not np.array_equal(probe, np.ones((2, 1))):  # pragma: no cover - a broken MKL
            return None
    except Exception:  # ImportError, OSError: no MKL on this platform
        return None
    return dot_product_mkl


def sparse_product(A: sp.csr_matrix, X: NDArray[np.float64]) -> NDArray[np.float64]:
    """``A @ X`` of a CSR matrix and a dense (n,) or (n, q) block.

    Through MKL's sparse BLAS (``mkl_sparse_d_mm``, and ``mkl_sparse_s_mm`` where both are
    float32, via sparse_dot_mkl) for matrices of at least :data:`MKL_PRODUCT_MIN_NNZ`
    non-zeros where MKL is available: 1.9x scipy's kernel on one thread and 2.5x on two
    (docs/benchmarks.md, "The exact iterative route and krylov with MKL's products"), the
    same sums in the same order; scipy otherwise (and for 64-bit indices, which MKL's 32-bit
    interface does not take, or for mixed floating-point types).
    """
    mkl_ready = (
        A.format == "csr"
        and A.indices.dtype == np.int32
        and X.dtype == A.dtype
        and X.dtype in FLOAT_TYPES
    )
    if A.nnz >= MKL_PRODUCT_MIN_NNZ and mkl_ready:
        dot = _mkl_sparse_dense()
        if dot is not None:
            return np.asarray(dot(A, np.ascontiguousarray(X)))
    return np.asarray(A @ X)


@contextlib.contextmanager
def threads_for_sparse_products(nnz: int) -> Iterator[None]:
    """One thread for numpy's OpenBLAS while MKL's threaded sparse products run.

    Between MKL's parallel products the block steps of block CG (tall (n, q) products in
    numpy's OpenBLAS) run on threads of their own: the two pools' threads then fight for
    the cores, and every BLAS call waits for them. With OpenBLAS on one thread (its tall
    products are bound by memory, no slower on one) the exact 3D 10^5-sphere solve took
    0.71x the wall time and half the CPU time (docs/benchmarks.md, "The exact iterative
    route and krylov with MKL's products"). Acts only where :func:`sparse_product` takes
    MKL for a matrix of ``nnz`` non-zeros, through threadpoolctl; a no-op without either.
    """
    if nnz < MKL_PRODUCT_MIN_NNZ or _mkl_sparse_dense() is None:
        yield
        return
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        yield
        return
    with ThreadpoolController().select(internal_api="openblas").limit(limits=1):
        yield


#: glibc's ``mallopt`` parameters (malloc.h).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
#: Left by :func:`reused_heap`: the thresholds glibc's own adjustment reaches once a
#: large block has been freed (its most, 32 MiB on 64-bit, and twice that for the trim).
_GLIBC_MMAP_THRESHOLD = 32 << 20
_GLIBC_TRIM_THRESHOLD = 64 << 20
#: Within :func:`reused_heap`: blocks up to this size come from the heap.
HEAP_BLOCK_LIMIT = 1 << 30
_heap_lock = threading.Lock()
_heap_depth = 0


@functools.lru_cache(maxsize=1)
def _glibc() -> Any:
    """The C library where it is glibc (``mallopt``, ``malloc_trim``), else None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
        libc.malloc_trim.argtypes = [ctypes.c_size_t]
    except (OSError, AttributeError):  # musl, or no libc.so.6
        return None
    return libc


@contextlib.contextmanager
def reused_heap() -> Iterator[None]:
    """Large temporaries reuse freed heap memory instead of fresh pages from the kernel.

    glibc maps every block from its mmap threshold (at most 32 MiB) afresh and unmaps it on
    free, so each new (n, q) block of an iteration (tens of MB) costs its page faults and
    the kernel's zeroing of every page: on the 2D 10^6-disk network, 4.8-7.5 s of system
    time of a 16-19 s krylov solve, 2.8-4.4 s inside (docs/benchmarks.md, "2D, 10⁶
    disks"). Inside, blocks up to
    :data:`HEAP_BLOCK_LIMIT` come from the heap and freed memory is kept for the next
    iteration's blocks. On leaving the outermost one the freed memory is returned
    (``malloc_trim``) and the thresholds are those glibc's dynamic adjustment would have
    reached after the large blocks of the solve were freed (32 MiB, and 64 MiB for the
    trim; glibc has no call to read the previous ones, and any ``mallopt`` ends that
    adjustment). A no-op without glibc.
    """
    global _heap_depth
    libc = _glibc()
    if libc is None:
        yield
        return
    with _heap_lock:
        _heap_depth += 1
        if _heap_depth == 1:
            libc.mallopt(_M_MMAP_THRESHOLD, HEAP_BLOCK_LIMIT)
            libc.mallopt(_M_TRIM_THRESHOLD, HEAP_BLOCK_LIMIT)
    try:
        yield
    finally:
        with _heap_lock:
            _heap_depth -= 1
            if _heap_depth == 0:
                libc.mallopt(_M_MMAP_THRESHOLD, _GLIBC_MMAP_THRESHOLD)
                libc.mallopt(_M_TRIM_THRESHOLD, _GLIBC_TRIM_THRESHOLD)
                libc.malloc_trim(0)


class GramProduct:
    """``P -> W^T (W P)``: products with ``K = W^T W`` through the energy operator ``W``.

    ``W^T`` is kept as CSR (one transpose), so that both products run row by row, and the
    rows of ``W`` are sorted by their first column (which leaves ``W^T W`` unchanged): with
    unknowns numbered in locality order (:meth:`granmod.network.ContactNetwork.locality_order`)
    neighbouring rows then read neighbouring entries of ``P``, which keeps the products in
    cache (docs/benchmarks.md, "Krylov estimate"). Both products go through
    :func:`sparse_product` (MKL's threaded kernel where available).

    Parameters
    ----------
    W : (m, n) sparse matrix
    """

    def __init__(self, W: sp.csr_matrix) -> None:
        W = sp.csr_matrix(W)
        self.shape = (W.shape[1], W.shape[1])
        self.W = W[rows_by_first_column(W)]
        self.WT = self.W.T.tocsr()

    def __call__(self, P: NDArray[np.float64]) -> NDArray[np.float64]:
        """``W^T (W P)`` of the (n, q) block ``P``."""
        return sparse_product(self.WT, sparse_product(self.W, P))

    @classmethod
    def of_one_pattern(cls, Ws: Sequence[sp.csr_matrix]) -> list[GramProduct]:
        """The products of matrices of one sparsity pattern, sharing their index arrays.

        Each is sorted and transposed as by the constructor (scipy's sort and transpose of
        one pattern order the values alike; applying one permutation of the values to all
        instead gathers them at random, 4x slower at 10^7 entries), the first two side by
        side (:func:`built_concurrently`); then its index arrays
        are replaced by the first's, so that :meth:`combined` recognises them at no cost.
        """
        if len(Ws) >= 2:  # the first two side by side (a family's normal and tangential parts)
            first_two = list(built_concurrently(lambda: cls(Ws[0]), lambda: cls(Ws[1])))
        else:
            first_two = [cls(W) for W in Ws]
        out = first_two + [cls(W) for W in Ws[2:]]
        first = out[0]
        for other in out[1:]:
            if not first.same_pattern(other):
                raise ValueError("GramProduct.of_one_pattern: the W differ in their pattern")
            for a, b in ((first.W, other.W), (first.WT, other.WT)):
                b.indices, b.indptr = a.indices, a.indptr
        return out

    def astype(self, dtype: type) -> GramProduct:
        """These products with ``W`` and ``W^T`` in the floating-point type ``dtype``.

        The index arrays are shared; itself where it already has that type.
        """
        if self.W.dtype == dtype:
            return self
        out = object.__new__(GramProduct)
        out.shape = self.shape
        out.W, out.WT = (as_type(a, dtype) for a in (self.W, self.WT))
        return out

    def same_pattern(self, other: GramProduct) -> bool:
        """Whether ``other``'s ``W`` and ``W^T`` hold this one's sparsity pattern.

        At no cost where they share the index arrays (:meth:`of_one_pattern`).
        """
        return all(
            a.shape == b.shape
            and _same_array(a.indptr, b.indptr)
            and _same_array(a.indices, b.indices)
            for a, b in ((self.W, other.W), (self.WT, other.WT))
        )

    def combined(self, other: GramProduct, weight: float) -> GramProduct:
        """The products of ``W + weight W'``, ``W'`` the matrix of ``other``.

        Both must hold one sparsity pattern (e.g. :meth:`of_one_pattern` of the normal and
        tangential parts of a network's ``W``, :class:`~granmod.calculators.discrete.
        LawFamilySystem`), so that the sum is one of their stored values, without a sort or
        a transpose; the index arrays are shared, not copied (compared only where they are
        not the same arrays).
        """
        if not self.same_pattern(other):
            raise ValueError("GramProduct.combined: the two W differ in their sparsity pattern")
        out = object.__new__(GramProduct)
        out.shape = self.shape
        out.W, out.WT = (
            with_pattern(a.data + weight * b.data, a)
            for a, b in ((self.W, other.W), (self.WT, other.WT))
        )
        return out


def as_type(A: sp.csr_matrix, dtype: type) -> sp.csr_matrix:
    """``A`` with values of the floating-point type ``dtype`` (itself if it has it)."""
    return A if A.dtype == dtype else with_pattern(A.data.astype(dtype), A)


def _same_array(a: NDArray[Any], b: NDArray[Any]) -> bool:
    """Whether ``a`` and ``b`` are one array, or equal (compared only when not the same)."""
    return a is b or (a.shape == b.shape and bool(np.array_equal(a, b)))


def with_pattern(data: NDArray[np.float64], pattern: sp.csr_matrix) -> sp.csr_matrix:
    """A CSR matrix of values ``data`` holding the very index arrays of ``pattern``.

    (scipy's constructor may wrap given index arrays anew: they are set afterwards.)
    """
    out = sp.csr_matrix((data, pattern.indices, pattern.indptr), shape=pattern.shape)
    out.indices, out.indptr = pattern.indices, pattern.indptr
    return out


def rows_by_first_column(W: sp.csr_matrix) -> NDArray[np.int64]:
    """The rows of the CSR matrix ``W`` sorted by their smallest column (empty rows last)."""
    counts = np.diff(W.indptr)
    first = np.full(W.shape[0], W.shape[1], np.int64)
    filled = counts > 0
    if filled.any():
        first[filled] = np.minimum.reduceat(W.indices, W.indptr[:-1][filled])
    return np.argsort(first, kind="stable")


_Built = TypeVar("_Built")
_Other = TypeVar("_Other")


def built_concurrently(
    background: Callable[[], _Built], foreground: Callable[[], _Other]
) -> tuple[_Built, _Other]:
    """``(background(), foreground())``, the first run in a thread of its own meanwhile.

    For the two independent halves of an iterative solver's set-up, the products
    (:class:`GramProduct`: the sort and the transpose of ``W``) and the preconditioner (the
    diagonal blocks and their inverses): both spend their time in numpy's and scipy's
    compiled loops, which release the GIL, so that on two cores the pair takes about the
    time of the longer (docs/benchmarks.md, "Set-up on both cores"). Each builds objects
    of its own from read-only inputs; the results are those of running them one after the
    other. An exception of either is raised once both have ended.
    """
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        started = pool.submit(background)
        other = foreground()
        return started.result(), other


# -------------------------------------------------------------------- preconditioners
class BlockJacobi:
    """The block-Jacobi preconditioner's sparsity pattern, for the blocks of any law.

    Which entries a particle's inverse block fills depends on the unknowns only, so a sweep
    over contact laws builds the pattern once and only inverts each law's blocks.

    Parameters
    ----------
    dof : (N, p) int array
        Unknown of every particle component (-1: held, not an unknown).
    """

    def __init__(self, dof: NDArray[np.int64]) -> None:
        n, p = dof.shape
        self.dof = dof
        self.ndof = int(dof.max()) + 1 if dof.size else 0
        self.held = dof < 0  # decoupled with a unit diagonal: inverted as such, then dropped
        # a particle's unknowns are consecutive: in the order of their first, the entries
        # are in CSR order
        self.sequence = ContactNetwork.numbering_order(dof)
        seq_dof = dof[self.sequence]
        valid = seq_dof >= 0
        #: (N p p,) the entries of the blocks (in sequence) that are kept; None: all
        self.filled: NDArray[np.bool_] | None = (valid[:, :, None] & valid[:, None, :]).ravel()
        self.indices = np.broadcast_to(seq_dof[:, None, :], (n, p, p)).reshape(-1)
        if self.filled.all():
            self.filled = None
        else:
            self.indices = self.indices[self.filled]
        per_row = valid.sum(axis=1)  # a particle's unknowns: its rows and its columns
        self.indptr = np.concatenate([[0], np.cumsum(np.repeat(per_row, per_row))])

    def inverse(self, blocks: NDArray[np.float64], dtype: type = np.float64) -> sp.csr_matrix:
        """The block-diagonal inverse of the (N, p, p) ``blocks`` (pseudo-inverse if singular).

        Held components' rows and columns are left out; inverted in double precision, stored
        as ``dtype``.
        """
        p = self.dof.shape[1]
        held = self.held
        blocks = np.where(held[:, :, None] | held[:, None, :], 0.0, blocks)
        blocks[:, np.arange(p), np.arange(p)] += held
        inv, _ = batched_pinv_psd(blocks)
        data = inv[self.sequence].reshape(-1)
        if self.filled is not None:
            data = data[self.filled]
        shape = (self.ndof, self.ndof)
        return sp.csr_matrix(
            (data.astype(dtype, copy=False), self.indices, self.indptr), shape=shape
        )

    def operator(self, blocks: NDArray[np.float64], dtype: type = np.float64) -> Operator:
        """``r -> J r`` with ``J`` the :meth:`inverse` of ``blocks`` (stored as ``dtype``)."""
        M = self.inverse(blocks, dtype)
        return lambda v: sparse_product(M, v)


def block_jacobi(
    blocks: NDArray[np.float64], dof: NDArray[np.int64], dtype: type = np.float64
) -> Operator:
    """The inverse of every particle's diagonal block (pseudo-inverse if singular).

    Parameters
    ----------
    blocks : (N, p, p) array
        Every particle's diagonal block of the symmetric stiffness, held components
        included (their rows and columns are left out).
    dof : (N, p) int array
        Unknown of every particle component (-1: held, not an unknown).
    dtype : type
        Floating-point type of the stored inverse (and of the blocks it is applied to).
    """
    return BlockJacobi(dof).operator(blocks, dtype)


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


def strained_rows(
    net: ContactNetwork, aggregates: NDArray[np.int64], dof: NDArray[np.int64]
) -> NDArray[np.int64]:
    """Rows of ``net``'s energy operator that a rigid motion of an aggregate can strain.

    A rigid motion of a box of particles strains only the contacts that leave it, those to
    a particle's own image (``shifts != 0``) and those of particles with held components
    (``dof < 0``: the pin of a periodic piece, whose rigid motion is not a motion of the
    unknowns); every contact has ``d`` rows, in contact order.
    """
    held: NDArray[np.bool_] = np.asarray((dof < 0).any(axis=1))
    cross = (aggregates[net.tail] != aggregates[net.head]) | (net.shifts != 0).any(axis=1)
    cross |= held[net.tail] | held[net.head]
    return (np.flatnonzero(cross)[:, None] * net.dim + np.arange(net.dim)).ravel()


def two_level(ops: NetworkOperators) -> Operator:
    """Block Jacobi plus an exact coarse correction on the rigid motions of aggregates.

    ``M r = J r + P (P^T K P)^-1 P^T r`` (additive two-level, symmetric positive definite):
    ``J`` the block-Jacobi inverse (:func:`block_jacobi`), ``P`` the rigid-body motions
    (:func:`rigid_body_modes`) of every aggregate of particles, about its own centre, and
    ``P^T K P = (W P)^T (W P)`` factorised once: dense Cholesky up to
    :data:`DENSE_COARSE` coarse unknowns, else the sparse factor of
    :func:`granmod.solvers.factorize`. The coarse space carries the long waves that block
    Jacobi alone resolves only over many iterations (plateaus of the energy).

    The coarse space, its matrix and factor are built beside the block-Jacobi inverse
    (:func:`built_concurrently`; a function for ``ops.blocks`` is called then).

    Parameters
    ----------
    ops : NetworkOperators
        With ``W`` (``K = W^T W``), the ``aggregates`` (e.g. :func:`box_aggregates`),
        positions consistent within every aggregate and, optionally, the ``strained_rows``
        of ``W`` (:func:`strained_rows`; the others, inside one aggregate, are zero in ``W
        P`` and are skipped in forming ``P^T K P``). ``J`` and ``P`` are stored in
        ``ops.dtype``, the coarse factor stays in double precision.
    """
    W, aggregates = ops.W, ops.aggregates
    if W is None or aggregates is None:
        raise ParameterError("preconditioner='two-level' needs W and the aggregates")

    def coarse_correction() -> Operator:
        space = CoarseSpace(ops.dof, ops.positions, ops.radii, ops.rotations, aggregates)
        return space.correction(space.matrix(W, ops.strained_rows), ops.dtype)

    def jacobi() -> Operator:
        return block_jacobi(ops.diagonal_blocks(), ops.dof, ops.dtype)

    return additive_two_level(coarse_correction, jacobi)


def additive_two_level(
    coarse_correction: Callable[[], Operator], smoother: Callable[[], Operator]
) -> Operator:
    """``r -> J r + P coarse^-1 P^T r`` from the builders of its two terms, run side by side.

    ``coarse_correction`` builds ``r -> P coarse^-1 P^T r`` (:meth:`CoarseSpace.correction`)
    in a thread of its own while ``smoother`` builds ``J`` (:func:`built_concurrently`).
    """
    correction, jacobi = built_concurrently(coarse_correction, smoother)
    return lambda r: jacobi(r) + correction(r)


class CoarseSpace:
    """The rigid motions of aggregates of particles: the coarse space of ``"two-level"``.

    ``P`` (ndof, n_coarse) holds the rigid-body motions (:func:`rigid_body_modes`) of every
    aggregate about its own centre; it depends on the unknowns and positions only, so a
    sweep over contact laws builds it once. Arguments as for :func:`two_level`.
    """

    def __init__(
        self,
        dof: NDArray[np.int64],
        positions: NDArray[np.float64],
        radii: NDArray[np.float64],
        rotations: bool,
        aggregates: NDArray[np.int64],
    ) -> None:
        labels, agg = np.unique(aggregates, return_inverse=True)
        counts = np.bincount(agg, minlength=labels.size)
        centre = (
            np.column_stack(
                [np.bincount(agg, weights=y, minlength=labels.size) for y in positions.T]
            )
            / counts[:, None]
        )
        local = rigid_body_modes(dof, positions - centre[agg], radii, rotations)  # (ndof, nm)
        ndof, nm = local.shape
        owner = np.full(ndof, -1, np.int64)
        valid = dof >= 0
        owner[dof[valid]] = np.broadcast_to(agg[:, None], dof.shape)[valid]
        # the nonzero entries, row by row (columns ascending within a row); a mode that
        # moves no unknown of its aggregate is no column
        values = local.ravel()
        filled = values != 0.0
        cols = (owner[:, None] * nm + np.arange(nm)).ravel()[filled]
        used = np.zeros(labels.size * nm, bool)
        used[cols] = True
        column = np.cumsum(used) - 1
        per_row = np.count_nonzero(filled.reshape(ndof, nm), axis=1)
        indptr = np.concatenate([[0], np.cumsum(per_row)])
        shape = (ndof, int(used.sum()))
        self.P = sp.csr_matrix((values[filled], column[cols], indptr), shape=shape)
        self.PT = self.P.T.tocsr()

    def matrix(
        self, W: sp.csr_matrix, strained_rows: NDArray[np.int64] | None = None
    ) -> sp.csr_matrix:
        """``P^T K P = (W P)^T (W P)`` for ``K = W^T W`` (only ``strained_rows`` of ``W``)."""
        Ws = W if strained_rows is None else W[strained_rows]
        WP = (Ws @ self.P).tocsr()
        return (WP.T @ WP).tocsr()

    def correction(self, coarse: sp.csr_matrix, dtype: type = np.float64) -> Operator:
        """``r -> P coarse^-1 P^T r``: the coarse matrix factorised once.

        Dense Cholesky up to :data:`DENSE_COARSE` unknowns, else
        :func:`granmod.solvers.factorize`; both of ``coarse`` plus ``1e-10`` of its diagonal,
        in double precision. ``P`` is applied in ``dtype``, the type of the ``r`` it takes and
        of what it returns.
        """
        from . import solvers

        P, PT = as_type(self.P, dtype), as_type(self.PT, dtype)
        shift = 1e-10 * coarse.diagonal() + np.finfo(float).tiny
        if coarse.shape[0] <= DENSE_COARSE:
            # small: dense Cholesky (a 3D coarse problem is nearly dense: every aggregate
            # touches its 26 neighbours), no fill-in analysis
            import scipy.linalg as sla

            dense = coarse.toarray()
            dense[np.diag_indices_from(dense)] += shift
            cho = sla.cho_factor(dense, lower=True, check_finite=False)

            def solve(b: NDArray[np.float64]) -> NDArray[np.float64]:
                return np.asarray(sla.cho_solve(cho, b, check_finite=False))

        else:  # SuperLU while small, PARDISO above (docs/benchmarks.md "Krylov estimate")
            solve = solvers.factorize(sp.triu(coarse + sp.diags(shift), format="csr")).solve

        def apply(r: NDArray[np.float64]) -> NDArray[np.float64]:
            coarse_r = sparse_product(PT, r).astype(np.float64, copy=False)
            return sparse_product(P, solve(coarse_r).astype(dtype, copy=False))

        return apply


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
    blocks : (N, p, p) array, or a function returning it, optional
        Every particle's diagonal block (``"jacobi"``, ``"two-level"``; from ``K`` if absent);
        a function is called when the preconditioner is built (for ``"two-level"``, beside
        its coarse space).
    aggregates : (N,) int array, optional
        Aggregate of every particle (``"two-level"``).
    strained_rows : int array, optional
        Rows of ``W`` that can strain an aggregate's rigid motion (``"two-level"``,
        :func:`two_level`).
    dtype : type
        Floating-point type of the blocks the preconditioner takes and returns
        (:data:`FLOAT_TYPES`).
    """

    dof: NDArray[np.int64]
    positions: NDArray[np.float64]
    radii: NDArray[np.float64]
    rotations: bool
    K: sp.csr_matrix | None = None
    W: sp.csr_matrix | None = None
    blocks: NDArray[np.float64] | Callable[[], NDArray[np.float64]] | None = None
    aggregates: NDArray[np.int64] | None = None
    strained_rows: NDArray[np.int64] | None = None
    dtype: type = np.float64

    def diagonal_blocks(self) -> NDArray[np.float64]:
        """The diagonal blocks, given (or computed by the given function) or from ``K``."""
        if callable(self.blocks):
            return self.blocks()
        if self.blocks is not None:
            return self.blocks
        if self.K is None:
            raise ParameterError("block preconditioners need K or its diagonal blocks")
        return diagonal_blocks_of(self.K, self.dof)


def preconditioner(name: str, ops: NetworkOperators) -> Operator:
    """The preconditioner ``name`` (:data:`PRECONDITIONERS`) built from ``ops``.

    It takes and returns blocks of ``ops.dtype`` (``"amg"`` runs in double precision and
    casts).
    """
    if name == "jacobi":
        return block_jacobi(ops.diagonal_blocks(), ops.dof, ops.dtype)
    if name == "two-level":
        return two_level(ops)
    if name == "amg":
        if ops.K is None:
            raise ParameterError("preconditioner='amg' needs the assembled matrix K")
        modes = rigid_body_modes(ops.dof, ops.positions, ops.radii, ops.rotations)
        cycle = smoothed_aggregation(ops.K, modes)
        if ops.dtype == np.float64:
            return cycle
        dtype = ops.dtype
        return lambda r: cycle(r.astype(np.float64)).astype(dtype)
    if name == "none":
        return lambda r: r
    raise ParameterError(f"preconditioner must be one of {PRECONDITIONERS}, got {name!r}")


# -------------------------------------------------------------------------- block CG
#: Bytes of one row chunk of a tall block in :func:`tall_gram` and :func:`tall_update`: a
#: chunk and its partner stay in the core's L2 cache between the two reads.
TALL_CHUNK_BYTES = 1 << 18


def _row_chunks(n: int, q: int) -> list[slice]:
    """The row chunks of an (n, q) block, as slices (one chunk for a small block)."""
    rows = max(1024, TALL_CHUNK_BYTES // (8 * max(q, 1)))
    step = rows if n > 4 * rows else max(n, 1)
    return [slice(i, min(i + step, n)) for i in range(0, n, step)]


def tall_gram(A: NDArray[np.float64], *Bs: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """``[A^T B for B in Bs]`` of tall (n, p) and (n, q) blocks, summed over row chunks.

    BLAS's ``dgemm`` on a whole tall block of a few columns runs at a fraction of the
    memory bandwidth; on chunks of :data:`TALL_CHUNK_BYTES` it was 2.2-2.7x faster at the
    (3e6, 3), (6e5, 6) and (6e6, 6) blocks of the iterative solvers on one machine and
    0.8-0.9x on another, whose ``dgemm`` is slow on these shapes even in cache
    (docs/benchmarks.md, "Tall block products by row chunks"); every ``B`` reads the chunk
    of ``A`` from cache. The sums run in another order than ``A.T @ B``: equal to round-off.
    Each chunk's product is in the blocks' type, their sum in double precision.
    """
    n, p = A.shape
    out = [np.zeros((p, B.shape[1])) for B in Bs]
    for rows in _row_chunks(n, max([p, *(B.shape[1] for B in Bs)])):
        Ai = A[rows].T
        for G, B in zip(out, Bs, strict=True):
            G += Ai @ B[rows]
    return out


def tall_update(
    X: NDArray[np.float64], A: NDArray[np.float64], S: NDArray[np.float64], sign: float = 1.0
) -> NDArray[np.float64]:
    """``X += sign * A @ S`` in place for the tall (n, p) ``A`` and small (p, q) ``S``.

    By row chunks (:data:`TALL_CHUNK_BYTES`), each product into one small buffer: no (n, q)
    temporary (a new 72 MB array costs its page faults: 11 ms of a 15 ms fill), and
    1.1-2.0x faster than ``X += A @ S`` on two machines (docs/benchmarks.md, "Tall block
    products by row chunks"). Returns ``X``.
    """
    n, q = X.shape
    chunks = _row_chunks(n, max(q, A.shape[1]))
    S = (sign * S).astype(X.dtype, copy=False)
    buffer = np.empty((chunks[0].stop if chunks else 0, q), X.dtype)
    for rows in chunks:
        b = buffer[: rows.stop - rows.start]
        np.matmul(A[rows], S, out=b)
        X[rows] += b
    return X


def tall_product(A: NDArray[np.float64], S: NDArray[np.float64]) -> NDArray[np.float64]:
    """``A @ S`` for the tall (n, p) ``A`` and small (p, q) ``S``, by row chunks (``A``'s type)."""
    S = S.astype(A.dtype, copy=False)
    out = np.empty((A.shape[0], S.shape[1]), A.dtype)
    for rows in _row_chunks(A.shape[0], max(A.shape[1], S.shape[1])):
        np.matmul(A[rows], S, out=out[rows])
    return out


def column_norms(A: NDArray[np.float64]) -> NDArray[np.float64]:
    """The 2-norm of every column of the (n, q) block ``A``.

    A third of the time of ``np.linalg.norm(A, axis=0)`` on a C-ordered block.
    """
    return np.sqrt(np.einsum("ij,ij->j", A, A))


def tall_norm(A: NDArray[np.float64]) -> float:
    """The spectral norm ``|A|_2`` of a tall (n, q) block, from its (q, q) Gram matrix.

    Accurate to about ``1e-16 |A|_2`` (what a floor or a reference scale needs), at the cost
    of one product: the SVD of the tall block costs 20-25 times as much.
    """
    return norm_of_gram(tall_gram(A, A)[0])


def norm_of_gram(gram: NDArray[np.float64]) -> float:
    """``|A|_2`` from the (q, q) Gram matrix ``A^T A``: the root of its largest eigenvalue."""
    return float(np.sqrt(max(np.linalg.eigvalsh(gram).max(initial=0.0), 0.0)))


def _orthonormal_block(W: NDArray[np.float64], floor: float) -> NDArray[np.float64]:
    """Orthonormal basis of the columns of ``W`` whose singular values exceed ``floor``.

    The columns are first scaled to unit norm (those of norm at most ``floor`` dropped):
    load cases converge at different rates, so the columns' norms part by orders of
    magnitude while their directions mostly stay well apart. A scaled block of condition
    number at most :data:`ONE_PASS_CONDITION` then takes one Cholesky-QR pass through its
    Gram matrix (``n q²`` flops, orthonormal to about ``1e-16 x`` the condition squared).
    A block whose directions are nearly dependent goes through the SVD of ``W``, computed
    as the Householder QR of the tall block and the SVD of its (q, q) triangle (one pass of
    LAPACK's blocked QR and one product: 40 ms against 116 ms for ``np.linalg.svd`` of a
    (596 265, 6) block on one thread, docs/benchmarks.md), which resolves the small
    singular values that decide which directions are dependent. (Dropping the directions
    the Gram matrix cannot resolve, below 1e-6 of the largest, instead took 681 iterations
    against 258 on the synthetic 3D network of 10^5 spheres: a load case whose residual
    stays nearly parallel to another's loses the direction in every iteration.)
    """
    if W.shape[1] == 0:
        return W
    gram = tall_gram(W, W)[0]  # entrywise accurate: D gram D is the scaled block's Gram
    norms = np.sqrt(np.maximum(np.diag(gram), 0.0))
    keep = np.flatnonzero(norms > floor)
    if keep.size:
        scale = 1.0 / norms[keep]
        s2, V = np.linalg.eigh(scale[:, None] * gram[np.ix_(keep, keep)] * scale[None, :])
        s = np.sqrt(np.maximum(s2, 0.0))
        if s.min() * ONE_PASS_CONDITION >= s.max():
            basis = np.zeros((W.shape[1], keep.size))
            basis[keep] = scale[:, None] * V / s
            return tall_product(W, basis)
    return _svd_basis(W, floor)


def _svd_basis(W: NDArray[np.float64], floor: float) -> NDArray[np.float64]:
    """The left singular vectors of the tall ``W`` whose singular values exceed ``floor``.

    ``W = Q R`` (Householder, on a Fortran-ordered copy) and ``R = U S V^T``: ``Q U``.
    """
    import scipy.linalg as sla

    Q, R = sla.qr(np.asfortranarray(W), mode="economic", check_finite=False)
    U, sv, _ = np.linalg.svd(R)
    return tall_product(np.ascontiguousarray(Q), U[:, sv > floor])


#: Smallest relative tolerance of a direction's norm and energy in single precision (about
#: ten units of float32 round-off).
SINGLE_RTOL_FLOOR = 1e-6


def _preconditioned(M: Operator, R: NDArray[np.float64]) -> NDArray[np.float64]:
    """``M R`` in the type of ``R``."""
    Z = M(R)
    return Z if Z.dtype == R.dtype else Z.astype(R.dtype)


def block_conjugate_gradients(
    K: Operator | None,
    M: Operator,
    B: NDArray[np.float64],
    max_iter: int,
    deflation_rtol: float = 1e-13,
    energy_rtol: float = 1e-14,
    factor: sp.csr_matrix | None = None,
) -> Iterator[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]:
    """Iterates ``(X_k, R_k, D_k)`` (k = 1, 2, ...) of preconditioned block CG for ``K X = B``.

    A generator: yields the iterate, its (recursively updated) residual ``B - K X_k`` and
    the decrease ``D_k = E_{k-1} - E_k`` (q, q) of the energy form ``E(X) = X^T K X - X^T B
    - B^T X`` over the step, positive semi-definite by construction (``D_k = Y^T Y``), after
    every iteration (``X_0 = 0`` is not yielded). With ``K = W^T W`` given by its ``factor``
    ``W`` (then ``K`` may be None), products with ``K`` go through ``W``
    (:class:`GramProduct`). Search directions are ``P_{k+1} = orth(Z_{k+1} - P_k A_k^+ Q_k^T
    Z_{k+1})``, ``Z = M R``, ``Q = K P``, ``A = P^T Q`` (breakdown-free: columns of norm
    at most ``deflation_rtol`` times the norm of the first block are dropped, so are the
    directions of singular value at most that (:func:`_orthonormal_block`), and so are the
    eigen-directions of ``A`` whose energy is at most ``energy_rtol`` times the largest: zero
    modes of a singular consistent ``K``, by the pseudo-inverse ``A^+`` on the others); it
    ends when none is left (the Krylov space is invariant: ``X`` solves the
    system) or after ``max_iter``. The step is ``alpha = A^+ P^T R`` and ``D_k = (P^T R)^T
    A^+ (P^T R)``, all in ``q x q`` matrices: no rotation of the block. The yielded ``X`` and
    ``R`` are updated in place by the next iteration (copy what is to be kept).

    The tall blocks are of ``B``'s type (:data:`FLOAT_TYPES`; ``K`` and ``M`` take and
    return it), the ``q x q`` matrices and ``D_k`` are double. In single precision neither
    tolerance is taken below :data:`SINGLE_RTOL_FLOOR`: the round-off of a product.
    """
    if factor is not None:
        K = GramProduct(factor)
    if K is None:
        raise ParameterError("block_conjugate_gradients needs K or its factor W")
    if B.dtype not in FLOAT_TYPES:
        raise ParameterError(
            f"block_conjugate_gradients: B must be float64 or float32, got {B.dtype}"
        )
    if B.dtype == np.float32:
        deflation_rtol = max(deflation_rtol, SINGLE_RTOL_FLOOR)
        energy_rtol = max(energy_rtol, SINGLE_RTOL_FLOOR)
    X = np.zeros_like(B)
    R = B.copy()
    Z = _preconditioned(M, R)
    floor = deflation_rtol * max(tall_norm(Z), np.finfo(float).tiny)
    P = _orthonormal_block(Z, floor)
    for _ in range(max_iter):
        if P.shape[1] == 0:
            return
        Q = K(P)
        A, PR = tall_gram(P, Q, R)
        w, V = np.linalg.eigh(0.5 * (A + A.T))
        keep = w > energy_rtol * max(float(w.max()), 0.0)
        if not keep.any():
            return
        # A^+ on the directions of positive energy: V_k diag(1/w) V_k^T = S S^T
        S = V[:, keep] / np.sqrt(w[keep])
        Y = S.T @ PR
        alpha = S @ Y
        tall_update(X, P, alpha)
        tall_update(R, Q, alpha, -1.0)
        yield X, R, Y.T @ Y
        Z = _preconditioned(M, R)
        if Z is R:  # the identity preconditioner: R is updated in place
            Z = R.copy()
        tall_update(Z, P, S @ (S.T @ tall_gram(Q, Z)[0]), -1.0)
        P = _orthonormal_block(Z, floor)


__all__ = [
    "AGGREGATE_SIZE",
    "DENSE_COARSE",
    "FLOAT_TYPES",
    "HEAP_BLOCK_LIMIT",
    "MAX_AGGREGATES",
    "MKL_PRODUCT_MIN_NNZ",
    "ONE_PASS_CONDITION",
    "PRECONDITIONERS",
    "SINGLE_RTOL_FLOOR",
    "TALL_CHUNK_BYTES",
    "BlockJacobi",
    "CoarseSpace",
    "GramProduct",
    "NetworkOperators",
    "additive_two_level",
    "as_type",
    "block_conjugate_gradients",
    "block_jacobi",
    "box_aggregates",
    "built_concurrently",
    "column_norms",
    "diagonal_blocks_of",
    "norm_of_gram",
    "preconditioner",
    "reused_heap",
    "rigid_body_modes",
    "rows_by_first_column",
    "smoothed_aggregation",
    "sparse_product",
    "strained_rows",
    "tall_gram",
    "tall_norm",
    "tall_product",
    "tall_update",
    "threads_for_sparse_products",
    "two_level",
    "with_pattern",
]
