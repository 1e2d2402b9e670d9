"""The factorisation backends of granmod.solvers: agreement, failures, the "auto" choice."""

from __future__ import annotations

import os

import numpy as np
import pytest
import scipy.sparse as sp

from granmod import solvers
from granmod.errors import ParameterError, SolverError

BACKENDS = ["dense", "superlu", "splu_default", "pardiso"]


def spd_upper(n: int, seed: int = 0) -> sp.csr_matrix:
    """Upper triangle of a sparse, diagonally dominant (so definite) symmetric matrix."""
    rng = np.random.default_rng(seed)
    a = sp.random(n, n, density=0.05, random_state=rng)
    a = a + a.T
    a = a + sp.diags(np.asarray(abs(a).sum(axis=1)).ravel() + 1.0)
    return sp.triu(a).tocsr()


def need(backend: str) -> None:
    if backend == "pardiso" and not solvers.pardiso_available():
        pytest.skip("pypardiso not available")


@pytest.mark.parametrize("precision", ["double", "single"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_backends_solve_the_same_system(backend, precision):
    need(backend)
    upper = spd_upper(60)
    full = solvers.full_from_upper(upper).toarray()
    b = np.random.default_rng(1).standard_normal((60, 3))
    f = solvers.factorize(upper, backend, precision)
    assert f.name == backend
    assert f.precision == precision
    assert f.info["time_factorisation"] >= 0
    x = f.solve(b)
    assert x.dtype == np.float64
    tol = 1e-12 if precision == "double" else 1e-5
    assert np.abs(full @ x - b).max() <= tol * np.abs(b).max()
    # refined in double on the original matrix, every precision reaches 1e-13
    rep = solvers.solve_consistent(upper, f, b)
    assert rep.residual.max() <= 1e-13
    f.free()


@pytest.mark.parametrize("backend", ["dense", "superlu", "pardiso"])
def test_refactor_gives_the_new_matrix(backend):
    need(backend)
    upper = spd_upper(40, seed=2)
    f = solvers.factorize(upper, backend)
    new = upper.copy()
    new.data *= 3.0
    f.refactor(new)
    b = np.ones(40)
    np.testing.assert_allclose(solvers.full_from_upper(new) @ f.solve(b), b, rtol=0, atol=1e-12)


def test_dense_indefinite_matrix_is_a_solver_error():
    with pytest.raises(SolverError, match="not positive definite"):
        solvers.factorize(sp.csr_matrix(np.array([[1.0, 2.0], [0.0, 1.0]])), "dense")


def test_auto_takes_superlu_below_the_threshold_and_pardiso_above(monkeypatch):
    upper = spd_upper(50, seed=3)
    assert upper.nnz < solvers.PARDISO_MIN_NNZ
    assert solvers.factorize(upper).name == "superlu"
    need("pardiso")
    monkeypatch.setattr(solvers, "PARDISO_MIN_NNZ", upper.nnz)
    assert solvers.factorize(upper).name == "pardiso"


def test_unknown_solver_names_the_value():
    with pytest.raises(ParameterError, match=r"solver.*'cholmod'"):
        solvers.factorize(spd_upper(5), "cholmod")


def test_pardiso_startup_is_measured_once_and_mkl_rt_found_directly():
    need("pardiso")
    first = solvers.startup_time()
    assert first > 0
    solvers.factorize(spd_upper(30), "pardiso")
    assert solvers.startup_time() == first  # paid once per process
    path = solvers._mkl_rt_path()
    if path is not None:  # the mkl wheel's library, no recursive search needed
        assert os.path.exists(path)
        assert "mkl_rt" in os.path.basename(path)
