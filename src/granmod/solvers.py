"""Sparse symmetric positive (semi-)definite systems: factorise once, solve many right-hand sides.

Generic and method-agnostic: a matrix is passed as its **upper triangle** in CSR form
(diagonal included, every diagonal entry stored); :func:`factorize` returns a
:class:`Factorization` whose :meth:`~Factorization.solve` takes a block of right-hand sides,
and :func:`solve_consistent` solves a possibly singular but consistent system ``A x = b`` to a
relative residual, using a factorisation of a regularised ``A + tau diag(A)`` as
preconditioner of conjugate gradients (the residual of every column is checked and reported).

Backends, chosen by measurement (docs/benchmarks.md "Discrete solver"):

``"dense"``
    LAPACK dense Cholesky (``potrf``/``potrs``) of the full matrix. Measured against the
    others on small networks (docs/benchmarks.md "Small systems"), it is not faster than
    SuperLU even at a few hundred unknowns, so ``"auto"`` never picks it.
``"pardiso"``
    Intel MKL PARDISO through pypardiso: real symmetric positive definite (``mtype = 2``),
    upper triangle only, METIS nested-dissection ordering, **iterative refinement off**
    (``iparm(8) = 0``; pypardiso's defaults refine twice and make every solve 2.6-4x slower
    for the same residual). The symbolic analysis is kept: :meth:`Factorization.refactor`
    redoes only the numerical factorisation for new values on the same pattern.
``"superlu"``
    scipy SuperLU with ``permc_spec="MMD_AT_PLUS_A"``, ``diag_pivot_thresh=0`` and
    ``SymmetricMode``: small systems (see ``"auto"``), and the fallback when pypardiso is
    missing (a :class:`GranmodWarning` is emitted). About 3-20x slower than PARDISO on large
    networks.
``"splu_default"``
    scipy ``splu`` with its default (COLAMD) ordering: the benchmark reference only.
``"auto"``
    ``"superlu"`` for a matrix with fewer than :data:`PARDISO_MIN_NNZ` stored non-zeros in
    its upper triangle (no library start-up, and no threads to oversubscribe when several
    small jobs run side by side); above, ``"pardiso"`` if importable, else ``"superlu"``
    with a warning.

Precision: every backend factorises in ``"double"`` or ``"single"`` precision (PARDISO
``iparm(28) = 1``; SuperLU ``sgstrf``). A single-precision factor takes about half the memory
and, measured on 2 cores, 1.6-2x less time for large 3D networks (docs/benchmarks.md); its
solves are accurate to ~1e-7 only, so it is meant as the preconditioner of
:func:`solve_consistent`, which refines every right-hand side in double precision on the
original matrix to the same residual as a double-precision factor would. Its round-off
(~6e-8 relative) needs a tether of at least :data:`SINGLE_TETHER` on a singular matrix.
"""

from __future__ import annotations

import copy
import functools
import glob
import os
import site
import sys
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray
from scipy.linalg import lapack

from .errors import GranmodWarning, ParameterError, SolverError

SOLVERS = ("auto", "dense", "pardiso", "superlu", "splu_default")
#: ``solver="auto"`` uses PARDISO from this many stored non-zeros of the upper triangle on,
#: SuperLU below. Measured (benchmarks/bench_small_solvers.py, docs/benchmarks.md "Small
#: systems"): SuperLU is faster than PARDISO plus PARDISO's one-off start-up in a process
#: (:func:`startup_time`) below about this size, in 2D and 3D.
PARDISO_MIN_NNZ = 25_000
#: Precision of a factorisation (:func:`factorize`).
PRECISIONS = ("double", "single")
#: Smallest relative tether ``tau`` of a single-precision factorisation of a singular matrix.
SINGLE_TETHER = 1e-6
_DTYPES = {"double": np.float64, "single": np.float32}
_POTRF = {"double": lapack.dpotrf, "single": lapack.spotrf}
_POTRS = {"double": lapack.dpotrs, "single": lapack.spotrs}
#: Largest conjugate-gradient step of :func:`solve_consistent` (null-space breakdown guard).
MAX_STEP = 1e8


def _mkl_rt_path() -> str | None:
    """``libmkl_rt`` where the ``mkl`` wheel puts it (``<prefix>/lib``), or None.

    pypardiso looks for it with ``ctypes.util.find_library`` and then a recursive glob over
    every file under ``sys.prefix``, once on import and once per solver created: about 1 s
    each in a virtual environment with granmod's dependencies. It takes the path from
    ``PYPARDISO_MKL_RT`` instead, which :func:`prepare_mkl_environment` sets to this when
    unset.
    """
    for base in dict.fromkeys((sys.prefix, sys.base_prefix, site.USER_BASE or "")):
        if base:
            found = sorted(glob.glob(os.path.join(base, "lib", "libmkl_rt.so*")), key=len)
            found += sorted(glob.glob(os.path.join(base, "Library", "bin", "mkl_rt*.dll")))
            if found:
                return found[0]
    return None


#: Milliseconds an idle thread of MKL's OpenMP runtime spins before it sleeps
#: (``KMP_BLOCKTIME``, default 200), set where the user has not: between MKL's short
#: parallel products of the iterative solvers numpy's own BLAS runs, and spinning MKL
#: threads took its core (the exact 3D 10^5-sphere solve 1.08x faster with 0,
#: docs/benchmarks.md, "The exact iterative route and krylov with MKL's products").
MKL_BLOCKTIME_MS = 0


def prepare_mkl_environment() -> str | None:
    """Before MKL is loaded: ``libmkl_rt``'s path and the OpenMP block time, where unset.

    Sets ``PYPARDISO_MKL_RT`` and ``MKL_RT`` (how pypardiso and sparse_dot_mkl find
    ``libmkl_rt``) to :func:`_mkl_rt_path` and ``KMP_BLOCKTIME`` to
    :data:`MKL_BLOCKTIME_MS`; a value the user set is kept. Returns the path (None: not found).
    """
    path = _mkl_rt_path()
    if path is not None:
        os.environ.setdefault("PYPARDISO_MKL_RT", path)
        os.environ.setdefault("MKL_RT", path)
    os.environ.setdefault("KMP_BLOCKTIME", str(MKL_BLOCKTIME_MS))
    return path


@functools.lru_cache(maxsize=1)
def _pardiso_prototype() -> Any:
    """A PyPardisoSolver, created once, with MKL's start-up paid (see :func:`startup_time`)."""
    global _STARTUP_TIME
    t0 = time.perf_counter()
    try:
        prepare_mkl_environment()
        import pypardiso

        ps = pypardiso.PyPardisoSolver(mtype=2)
        # the first call loads MKL's kernels and threads: pay it here, on a 2x2 matrix
        probe = _fresh_handle(ps, "double")
        two = sp.csr_matrix(np.array([[2.0, -1.0], [0.0, 2.0]]))
        _pardiso_call(probe, two, 12, np.zeros((2, 1)))
        _pardiso_call(probe, two, -1, np.zeros((2, 1)))
    except Exception:  # ImportError, OSError, missing mkl_rt, a failing first call
        ps = None
    _STARTUP_TIME = time.perf_counter() - t0
    return ps


_STARTUP_TIME = 0.0


def startup_time() -> float:
    """Wall time (s) this process spent loading PARDISO (import, ``mkl_rt``, first call).

    Paid once per process by the first :func:`factorize` that uses PARDISO (or by
    :func:`pardiso_available`); it is not part of any factorisation's
    ``info["time_factorisation"]``.
    """
    return _STARTUP_TIME


def pardiso_available() -> bool:
    """Whether MKL PARDISO (pypardiso and its ``mkl_rt`` library) can be loaded."""
    return _pardiso_prototype() is not None


def _fresh_handle(prototype: Any, precision: str) -> Any:
    """A fresh PARDISO handle sharing the loaded library of ``prototype``, with our iparm."""
    ps = copy.copy(prototype)
    ps.pt = np.zeros(64, dtype=ps._pt_type[1])
    ps.iparm = np.zeros(64, dtype=np.int32)
    ps.perm = np.zeros(0, dtype=np.int32)
    ps.set_matrix_type(2)
    for i, v in PARDISO_IPARM.items():
        ps.iparm[i - 1] = v
    ps.iparm[27] = int(precision == "single")  # iparm(28): a, b, x are float32
    return ps


def sym_matvec(upper: sp.csr_matrix, x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``A @ x`` for the symmetric ``A`` stored as its upper triangle ``upper``."""
    return upper @ x + upper.T @ x - upper.diagonal().reshape((-1,) + (1,) * (x.ndim - 1)) * x


def full_from_upper(upper: sp.csr_matrix) -> sp.csr_matrix:
    """The full symmetric matrix from its upper triangle."""
    return (upper + upper.T - sp.diags(upper.diagonal())).tocsr()


@dataclass
class Factorization:
    """A factorised symmetric positive definite matrix (backend-specific internals).

    Attributes
    ----------
    name : str
        Backend name (``"dense"``, ``"pardiso"``, ``"superlu"``, ``"splu_default"``).
    n : int
        Matrix size.
    info : dict
        Backend statistics (e.g. ``factor_nnz``, ``factor_memory_mib``) and
        ``time_factorisation``, the wall time (s) of the factorisation itself (PARDISO's
        library start-up excluded: :func:`startup_time`).
    precision : {"double", "single"}
        Arithmetic of the factor; solves take and return float64 arrays either way.
    """

    name: str
    n: int
    info: dict[str, Any] = field(default_factory=dict)
    precision: str = "double"
    _impl: Any = None
    _upper: sp.csr_matrix | None = None

    def solve(self, b: NDArray[np.float64]) -> NDArray[np.float64]:
        """Solve ``A x = b`` for one (n,) or several (n, k) right-hand sides."""
        b = np.asarray(b, dtype=float)
        if b.shape[0] != self.n:
            raise ParameterError(f"right-hand side has {b.shape[0]} rows for a {self.n} matrix")
        dtype = _DTYPES[self.precision]
        if self.name == "pardiso":
            x = _pardiso_call(self._impl, self._upper, 33, b.astype(dtype, copy=False))
        elif self.name == "dense":
            x, status = _POTRS[self.precision](self._impl, b.astype(dtype, copy=False), lower=0)
            if status != 0:  # pragma: no cover - only for invalid arguments
                raise SolverError(f"dense Cholesky solve failed (LAPACK potrs info = {status})")
        else:
            x = self._impl.solve(np.asfortranarray(b, dtype=dtype))
        return np.ascontiguousarray(x, dtype=np.float64)

    def refactor(self, upper: sp.csr_matrix) -> None:
        """New numerical values on the same sparsity pattern (PARDISO keeps its analysis)."""
        upper = _check_upper(upper, self.precision)
        if upper.shape[0] != self.n:
            raise ParameterError(f"refactor: matrix size {upper.shape[0]} != {self.n}")
        if self.name == "pardiso":
            old = self._upper
            if old is None or not (
                np.array_equal(old.indptr, upper.indptr)
                and np.array_equal(old.indices, upper.indices)
            ):
                raise ParameterError("refactor: the sparsity pattern changed")
            self._upper = upper
            _pardiso_call(self._impl, upper, 22, np.zeros((self.n, 1), upper.dtype))
        else:
            new = factorize(upper, self.name, self.precision)
            self._impl, self.info = new._impl, new.info

    def free(self) -> None:
        """Release the factor (PARDISO's internal memory)."""
        upper = self._upper
        if self.name == "pardiso" and self._impl is not None and upper is not None:
            try:
                _pardiso_call(self._impl, upper, -1, np.zeros((self.n, 1), upper.dtype))
            except Exception:  # pragma: no cover - best effort on teardown
                pass
        self._impl = None

    def __del__(self) -> None:  # pragma: no cover - garbage collection
        try:
            self.free()
        except Exception:
            pass


def _check_upper(upper: sp.spmatrix, precision: str = "double") -> sp.csr_matrix:
    upper = sp.csr_matrix(upper, dtype=float)
    if upper.shape[0] != upper.shape[1]:
        raise ParameterError(f"matrix must be square, got {upper.shape}")
    upper.sum_duplicates()
    upper.sort_indices()
    return upper.astype(_DTYPES[precision], copy=False)


#: PARDISO control parameters (1-based index -> value); everything not listed is 0.
PARDISO_IPARM: dict[int, int] = {
    1: 1,  # use the values below, not the defaults
    2: 3,  # METIS nested-dissection ordering, OpenMP-parallel version
    8: 0,  # no iterative refinement (done by solve_consistent, only when needed)
    24: 1,  # two-level parallel factorisation
    10: 13,  # pivot perturbation 1e-13 (only used for indefinite types)
    18: -1,  # report the number of non-zeros of the factor in iparm(18)
}


def _pardiso_call(solver: Any, A: sp.csr_matrix, phase: int, b: NDArray[np.float64]):
    solver.set_phase(phase)
    try:
        x = solver._call_pardiso(A, np.asfortranarray(b))
    except Exception as exc:  # PyPardisoError: -4 zero pivot = not positive definite
        raise SolverError(f"PARDISO phase {phase} failed: {exc}") from None
    return x


# C901: waived: one branch per backend and its fallbacks
def factorize(  # noqa: C901
    upper: sp.spmatrix, solver: str = "auto", precision: str = "double"
) -> Factorization:
    """Factorise the symmetric positive definite matrix whose upper triangle is ``upper``.

    Parameters
    ----------
    upper : (n, n) sparse matrix
        Upper triangle (diagonal included) of the matrix.
    solver : str
        One of :data:`SOLVERS`.
    precision : {"double", "single"}
        Arithmetic of the factor (see the module notes: single is a preconditioner).

    Returns
    -------
    Factorization

    Raises
    ------
    SolverError
        If the factorisation fails (e.g. the matrix is not positive definite for PARDISO).

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> f = factorize(sp.csr_matrix([[2.0, 1.0], [0.0, 2.0]]), "superlu")
    >>> f.solve(np.array([3.0, 3.0])).round(12).tolist()
    [1.0, 1.0]
    """
    if solver not in SOLVERS:
        raise ParameterError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if precision not in PRECISIONS:
        raise ParameterError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    upper = _check_upper(upper, precision)
    n = upper.shape[0]
    if solver == "auto":
        if upper.nnz < PARDISO_MIN_NNZ:
            solver = "superlu"
        elif pardiso_available():
            solver = "pardiso"
        else:
            warnings.warn(
                "pypardiso (MKL PARDISO) is not available: falling back to scipy SuperLU, "
                "which is several times slower on large networks (pip install pypardiso)",
                GranmodWarning,
                stacklevel=2,
            )
            solver = "superlu"
    if solver == "pardiso":
        prototype = _pardiso_prototype()
        if prototype is None:
            raise SolverError("PARDISO is not available (pypardiso or its mkl_rt is missing)")
        t0 = time.perf_counter()
        ps = _fresh_handle(prototype, precision)
        if np.any(np.diff(upper.indptr) == 0):
            raise SolverError("PARDISO: the matrix has an empty row (a DOF without stiffness)")
        # ia/ja are converted by pypardiso on every call; analysis + factorisation here
        _pardiso_call(ps, upper, 12, np.zeros((n, 1), upper.dtype))
        it = ps.iparm
        info = {
            "factor_nnz": int(it[17]),
            "factor_memory_mib": max(int(it[14]), int(it[15]) + int(it[16])) / 1024.0,
            "time_factorisation": time.perf_counter() - t0,
        }
        return Factorization("pardiso", n, info, precision, ps, upper)
    t0 = time.perf_counter()
    if solver == "dense":
        full = full_from_upper(upper).toarray()
        # potrf reads the upper triangle only; info > 0: leading minor not positive definite
        c, status = _POTRF[precision](full, lower=0, overwrite_a=1, clean=1)
        if status != 0:
            raise SolverError(
                f"dense Cholesky failed (LAPACK potrf info = {status}): the matrix is not "
                "positive definite"
            )
        info = {
            "factor_nnz": n * (n + 1) // 2,
            "factor_memory_mib": c.nbytes / 2**20,
            "time_factorisation": time.perf_counter() - t0,
        }
        return Factorization("dense", n, info, precision, c, None)
    full = full_from_upper(upper).tocsc()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", sp.SparseEfficiencyWarning)
            if solver == "superlu":
                lu = spla.splu(
                    full,
                    permc_spec="MMD_AT_PLUS_A",
                    diag_pivot_thresh=0.0,
                    options={"SymmetricMode": True},
                )
            else:
                lu = spla.splu(full)
    except RuntimeError as exc:
        raise SolverError(f"SuperLU factorisation failed: {exc}") from None
    info = {
        "factor_nnz": int(lu.L.nnz + lu.U.nnz),
        "time_factorisation": time.perf_counter() - t0,
    }
    return Factorization(solver, n, info, precision, lu, None)


@dataclass
class SolveReport:
    """Outcome of :func:`solve_consistent`.

    Attributes
    ----------
    x : (n, k) array
        Solutions.
    residual : (k,) array
        Relative residual ``|b - A x| / scale`` of every column (recomputed at the end).
    iterations : int
        Conjugate-gradient iterations after the first preconditioned solve (0: the factor
        alone reached the tolerance).
    n_solves : int
        Block solves with the factorisation.
    time : float
        Wall time (s).
    """

    x: NDArray[np.float64]
    residual: NDArray[np.float64]
    iterations: int
    n_solves: int
    time: float


def solve_consistent(
    upper: sp.csr_matrix,
    factor: Factorization,
    b: NDArray[np.float64],
    *,
    scale: NDArray[np.float64] | None = None,
    rtol: float = 1e-13,
    maxiter: int = 200,
) -> SolveReport:
    """Solve the symmetric positive semi-definite, consistent system ``A x = b``.

    ``factor`` factorises a nearby positive definite matrix (``A`` itself, or ``A`` plus a
    tiny tether ``tau diag(A)`` when ``A`` is singular). The first solve ``x = M^-1 b`` is
    refined by preconditioned conjugate gradients on ``A`` itself (``M^-1`` as the fixed
    preconditioner), column by column but vectorised, until the relative residual of every
    column is below ``rtol`` or stagnates. On a consistent semi-definite system CG never
    excites the null space (beyond round-off), and converges to a solution; eigenvalues of
    ``M^-1 A`` are ``lambda / (lambda + tau)``, clustered at 1 except for the few soft modes
    with ``lambda <~ tau``, which CG removes in a few iterations each.

    Parameters
    ----------
    upper : (n, n) sparse CSR
        Upper triangle of ``A``.
    factor : Factorization
        Factorisation of the preconditioner ``M``.
    b : (n,) or (n, k) array
        Right-hand sides.
    scale : (k,) array, optional
        Residual scale of every column (default ``|b|``); a column whose scale is 0 has
        residual 0 when ``b`` is 0.
    rtol : float
        Target relative residual.
    maxiter : int
        Largest number of CG iterations.

    Returns
    -------
    SolveReport
        The caller decides what residual is acceptable (see ``SolveReport.residual``).
    """
    t0 = time.perf_counter()
    b = np.asarray(b, dtype=float)
    one = b.ndim == 1
    B = b[:, None] if one else b
    k = B.shape[1]
    sc = np.linalg.norm(B, axis=0) if scale is None else np.asarray(scale, float).copy()
    sc = np.where(sc > 0, sc, 1.0)  # b = 0: absolute residual (0 for x = 0)
    x = factor.solve(B)
    n_solves = 1
    r = B - sym_matvec(upper, x)
    res = np.linalg.norm(r, axis=0) / sc
    it = 0
    active = res > rtol
    if np.any(active):
        z = factor.solve(r)
        n_solves += 1
        p = z.copy()
        rz = np.einsum("ij,ij->j", r, z)
        best = res.copy()
        stall = np.zeros(k, int)
        while np.any(active) and it < maxiter:
            it += 1
            q = sym_matvec(upper, p)
            pq = np.einsum("ij,ij->j", p, q)
            # M^-1 A has its range eigenvalues lambda / (lambda + tau) in (0, 1]: CG steps
            # alpha >> 1 / that mean a search direction in the (numerical) null space, from
            # round-off; such a column has reached its floor and stops
            ok = active & (pq > 0) & (rz > 0) & (rz < MAX_STEP * np.abs(pq))
            alpha = np.where(ok, rz / np.where(ok, pq, 1.0), 0.0)
            x += alpha * p
            r -= alpha * q
            res = np.linalg.norm(r, axis=0) / sc
            improved = res < 0.5 * best
            stall = np.where(improved, 0, stall + 1)
            best = np.minimum(best, res)
            active = ok & (res > rtol) & (stall < 25)
            if not np.any(active):
                break
            z = factor.solve(r)
            n_solves += 1
            rz_new = np.einsum("ij,ij->j", r, z)
            beta = np.where(active, rz_new / np.where(rz > 0, rz, 1.0), 0.0)
            p = z + beta * p
            rz = rz_new
        r = B - sym_matvec(upper, x)
        res = np.linalg.norm(r, axis=0) / sc
    return SolveReport(x[:, 0] if one else x, res, it, n_solves, time.perf_counter() - t0)
