"""The Krylov estimate: iteration 0 is uniform strain, every iterate bounds discrete from above,
the bound decreases, the error estimate is honoured, and convergence reaches discrete exactly."""

from __future__ import annotations

import time
import warnings
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from granmod.calculators.discrete import DiscreteCalculator
from granmod.calculators.estimates import UniformStrainCalculator
from granmod.calculators.krylov import (
    ERROR_WINDOW,
    ESTIMATE_SAFETY,
    ErrorTail,
    KrylovCalculator,
    tail_estimate,
)
from granmod.errors import ConvergenceError, MechanismWarning, ParameterError
from granmod.lattices import fcc, hexagonal, square
from granmod.laws import LinearContactLaw
from test_discrete import _with_extras, random_packing


def law(ks_kn: float) -> LinearContactLaw:
    return LinearContactLaw.from_ratio(1.0, ks_kn)


def krylov(packing, ks_kn=0.3, fields=False, **params):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MechanismWarning)
        return KrylovCalculator(law(ks_kn), **params).compute(packing, fields=fields).result


def discrete(packing, ks_kn=0.3, fields=False):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MechanismWarning)
        return DiscreteCalculator(law(ks_kn)).compute(packing, fields=fields).result


def voigt(ds) -> np.ndarray:
    return ds["stiffness_voigt"].values


PACKINGS = {
    "2d": lambda: random_packing(seed=3),
    "2d-extras": lambda: _with_extras(random_packing(seed=7))[0],
    "3d": lambda: random_packing(seed=4, dim=3, n_side=8),
}


@pytest.mark.parametrize("name", sorted(PACKINGS))
@pytest.mark.parametrize("ks_kn", [0.0, 0.3])
def test_iteration_zero_is_uniform_strain(name, ks_kn):
    p = PACKINGS[name]()
    C0 = voigt(krylov(p, ks_kn, iterations=0))
    Cu = voigt(UniformStrainCalculator(law(ks_kn)).compute(p, fields=False).result)
    np.testing.assert_allclose(C0, Cu, rtol=0, atol=1e-12 * np.abs(Cu).max())


@pytest.mark.parametrize("name", sorted(PACKINGS))
@pytest.mark.parametrize("preconditioner", ["jacobi", "two-level", "amg", "none"])
def test_iterates_are_decreasing_upper_bounds(name, preconditioner):
    p = PACKINGS[name]()
    C = voigt(discrete(p))
    scale = np.abs(C).max()
    calc = KrylovCalculator(law(0.3), iterations=12, preconditioner=preconditioner)
    calc.compute(p, fields=False)
    history = calc.history
    assert len(history) >= 4
    for k, Ck in enumerate(history):
        assert np.linalg.eigvalsh(Ck - C).min() >= -1e-11 * scale, k
        if k:
            assert np.linalg.eigvalsh(history[k - 1] - Ck).min() >= -1e-11 * scale, k
    # and the bound improves: well below uniform strain after the iterations
    assert np.linalg.norm(history[-1] - C) < 0.5 * np.linalg.norm(history[0] - C)
    np.testing.assert_allclose(history[-1], voigt(calc.result), rtol=0, atol=1e-12 * scale)


@pytest.mark.parametrize("preconditioner", ["auto", "two-level", "jacobi"])
@pytest.mark.parametrize("name", sorted(PACKINGS))
@pytest.mark.parametrize("ks_kn", [0.0, 1e-6, 0.3])
def test_converges_to_discrete(name, ks_kn, preconditioner):
    p = PACKINGS[name]()
    C = voigt(discrete(p, ks_kn))
    ds = krylov(p, ks_kn, rtol=1e-10, preconditioner=preconditioner)
    np.testing.assert_allclose(voigt(ds), C, rtol=0, atol=1e-8 * np.abs(C).max())
    assert bool(ds["upper_bound"])
    assert int(ds["iterations"]) >= 1


@pytest.mark.parametrize("preconditioner", ["auto", "two-level"])
def test_mechanisms_are_zero_modes_as_in_discrete(preconditioner):
    p = random_packing(seed=16, remove=0.25)  # frictionless and floppy
    calc = KrylovCalculator(law(0.0), rtol=1e-10, preconditioner=preconditioner)
    with pytest.warns(MechanismWarning):
        ds = calc.compute(p, fields=False).result
    ref = discrete(p, 0.0)
    assert int(ds["n_zero_modes"]) == int(ref["n_zero_modes"]) >= 1
    C = voigt(ref)
    np.testing.assert_allclose(voigt(ds), C, rtol=0, atol=1e-8 * np.abs(C).max())


@pytest.mark.parametrize("lattice", [hexagonal(3, 3), square(3, 3), fcc(2)])
def test_lattices_affine_is_exact(lattice):
    ks_kn = 0.5
    C = voigt(discrete(lattice, ks_kn))
    ds = krylov(lattice, ks_kn, rtol=1e-6)
    np.testing.assert_allclose(voigt(ds), C, rtol=0, atol=1e-12 * np.abs(C).max())


@pytest.mark.parametrize("preconditioner", ["auto", "amg", "two-level"])
@pytest.mark.parametrize(("name", "ks_kn"), [("2d", 0.01), ("2d-extras", 0.1), ("3d", 0.3)])
@pytest.mark.parametrize("rtol", [1e-1, 1e-2, 1e-3])
def test_rtol_is_honoured(name, ks_kn, rtol, preconditioner):
    p = PACKINGS[name]()
    C = voigt(discrete(p, ks_kn))
    ds = krylov(p, ks_kn, rtol=rtol, preconditioner=preconditioner)
    err = np.linalg.norm(voigt(ds) - C) / np.linalg.norm(C)
    assert err <= rtol
    assert float(ds["error_estimate"]) <= rtol


def test_fields_converge_to_discrete_fields():
    p, n0 = _with_extras(random_packing(seed=7))
    ref = discrete(p, 0.4, fields=True)
    ds = krylov(p, 0.4, fields=True, rtol=1e-12)
    for name in ("relative_displacement", "contact_force", "cell_stress", "mean_stress"):
        a, b = ds[name].values, ref[name].values
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6 * np.abs(b).max(), err_msg=name)
    # rattlers and the finite cluster carry no force, as in discrete
    assert (
        np.abs(ds["contact_force"].values[:, p.n_contacts - 5 :]).max()
        <= 1e-12 * np.abs(ref["contact_force"].values).max()
    )
    assert n0 < p.n_particles


def test_iteration_zero_fields_are_affine():
    p = random_packing(seed=3)
    ds = krylov(p, 0.3, fields=True, iterations=0)
    uni = UniformStrainCalculator(law(0.3)).compute(p).result
    a, b = ds["relative_displacement"].values, uni["relative_displacement"].values
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max())


@pytest.mark.parametrize("q", [0.9, 0.95])
def test_tail_estimate_of_a_slow_geometric_sequence_is_its_tail(q):
    Cinf = np.eye(3)
    hist = [Cinf + q**k * np.diag([1.0, 2.0, 3.0]) for k in range(12)]
    true = np.linalg.norm(hist[-1] - Cinf)
    assert tail_estimate(hist) == pytest.approx(ESTIMATE_SAFETY * true, rel=1e-10)


def test_tail_estimate_never_below_the_last_window_decrease():
    Cinf = np.eye(3)
    hist = [Cinf + 0.3**k * np.diag([1.0, 2.0, 3.0]) for k in range(12)]
    window = np.linalg.norm(hist[-1 - ERROR_WINDOW] - hist[-1])
    assert tail_estimate(hist) == pytest.approx(ESTIMATE_SAFETY * window, rel=1e-12)
    assert tail_estimate(hist) >= np.linalg.norm(hist[-1] - Cinf)
    assert np.isnan(tail_estimate(hist[: 2 * ERROR_WINDOW]))


def test_tail_estimate_takes_the_slowest_window_so_far():
    """A sequence that contracts slowly and then fast is extrapolated at its slowest
    contraction per window, not its last (a plateau can come back)."""
    Cinf = np.eye(3)
    w = ERROR_WINDOW
    slow, fast = 0.9, 0.3
    errors = [slow**k for k in range(3 * w)] + [
        slow ** (3 * w - 1) * fast**j for j in range(1, 3 * w)
    ]
    hist = [Cinf + e * np.diag([1.0, 2.0, 3.0]) for e in errors]
    window = np.linalg.norm(hist[-1 - w] - hist[-1])
    rho = slow**w
    expected = ESTIMATE_SAFETY * window * max(1.0, rho / (1.0 - rho))
    assert tail_estimate(hist) == pytest.approx(expected, rel=1e-12)
    tail = ErrorTail()
    assert [tail.add(C) for C in hist][-1] == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(("ks_kn", "rtol"), [(0.0, 1e-4), (1e-6, 1e-3)])
def test_rtol_is_honoured_on_a_floppy_network(ks_kn, rtol):
    """On a bond-diluted network near its rigidity threshold (frictionless, or Ks/Kn 1e-6),
    block CG slows down again after a fast start; the error estimate, extrapolated at the
    slowest contraction so far, still holds (the last window's contraction stopped at 4.4x
    and 2.5x rtol here)."""
    from granmod.synthetic import lattice_network

    p = lattice_network(2000, 2, seed=1)
    ref = voigt(discrete(p, ks_kn))
    ds = krylov(p, ks_kn, rtol=rtol, preconditioner="two-level")
    C = voigt(ds)
    assert float(ds["error_estimate"]) <= rtol
    assert np.linalg.norm(C - ref) <= rtol * np.linalg.norm(ref)
    assert np.linalg.eigvalsh(C - ref).min() >= -1e-10 * np.linalg.norm(ref)


def test_max_iter_raises_naming_the_error_reached():
    p = random_packing(seed=3)
    with pytest.raises(ConvergenceError, match=r"estimated relative error .* max_iter=5"):
        krylov(p, 0.01, rtol=1e-9, max_iter=5, preconditioner="jacobi")


@pytest.mark.parametrize(
    ("option", "value"),
    [("rtol", 0.0), ("rtol", 2.0), ("iterations", -1), ("iterations", 1.5),
     ("preconditioner", "ilu"), ("max_iter", 0)],
)  # fmt: skip
def test_bad_options_name_the_option(option, value):
    with pytest.raises(ParameterError, match=option):
        krylov(random_packing(seed=3), **{option: value})


@pytest.mark.parametrize("name", sorted(PACKINGS))
@pytest.mark.parametrize("ks_kn", [0.0, 0.3])
@pytest.mark.parametrize("preconditioner", ["amg", "jacobi", "two-level"])
def test_discrete_iterative_solver_equals_the_factorised_one(name, ks_kn, preconditioner):
    p = PACKINGS[name]()
    ref = discrete(p, ks_kn, fields=True)
    calc = DiscreteCalculator(
        law(ks_kn), solver="iterative", preconditioner=preconditioner, max_iterations=2000
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MechanismWarning)
        ds = calc.compute(p).result
    assert float(ds["max_residual"]) <= 1e-10
    assert str(ds["solver"].values) == "iterative"
    C = voigt(ref)
    np.testing.assert_allclose(voigt(ds), C, rtol=0, atol=1e-9 * np.abs(C).max())
    f, g = ds["contact_force"].values, ref["contact_force"].values
    np.testing.assert_allclose(f, g, rtol=0, atol=1e-8 * np.abs(g).max())


def test_progress_reports_iteration_and_estimate():
    from granmod.progress import reporting

    lines: list[str] = []
    with reporting(lines.append):
        ds = krylov(PACKINGS["2d"](), 0.3, rtol=1e-3)
    assert len(lines) == int(ds["iterations"]) >= 1
    assert lines[-1].startswith(f"iteration {int(ds['iterations'])}, estimated error ")
    assert "(rtol 0.001)" in lines[-1]


def test_two_level_coarse_space_holds_the_aggregates_rigid_motions():
    """Every aggregate's rigid motion costs no energy inside it: only the contacts between
    aggregates (and to the pin) are strained by a coarse column."""
    from granmod.calculators.discrete import assemble_system, reduce_network
    from granmod.iterative import box_aggregates, rigid_body_modes
    from granmod.network import ContactNetwork

    p = PACKINGS["2d"]()
    kn, ks = law(0.3).per_contact(p)
    net = ContactNetwork.from_packing(p, rotations=True)
    system = assemble_system(net, reduce_network(net, ks > 0), kn, ks)
    frac = (p.positions @ np.linalg.inv(p.cell).T) % 1.0
    agg = box_aggregates(frac, 16.0)
    assert 1 < np.unique(agg).size < p.n_particles
    y = frac @ p.cell.T
    labels, counts = np.unique(agg, return_counts=True)
    for label in labels[np.argsort(counts)[::-1][:4]]:  # the four largest aggregates
        inside = agg == label
        dof = np.where(inside[:, None], system.dof, -1)
        if (dof >= 0).sum() == 0:
            continue
        modes = np.zeros((system.ndof, 3))
        modes[: rigid_body_modes(dof, y, p.radii, True).shape[0]] = rigid_body_modes(
            dof, y, p.radii, True
        )
        strained = np.abs(system.energy_operator @ modes).reshape(-1, 2, 3).max(axis=(1, 2))
        core = system.core
        free = (system.dof >= 0).all(axis=1)  # not the pin
        within = inside[core.tail] & inside[core.head] & free[core.tail] & free[core.head]
        assert within.any()
        assert strained[within].max() <= 1e-12 * max(strained.max(), 1.0)


@pytest.mark.parametrize(
    ("rtol", "expected"), [(1e-1, "two-level"), (1e-3, "two-level"), (1e-4, "amg")]
)
def test_auto_preconditioner_by_tolerance(rtol, expected):
    """auto: two-level where its estimate was measured honest (rtol >= 1e-3), multigrid
    below (docs/benchmarks.md, "Krylov error estimate")."""
    ds = krylov(PACKINGS["2d"](), 0.3, rtol=rtol)
    assert str(ds["preconditioner"].values) == expected


@pytest.mark.parametrize("name", sorted(PACKINGS))
@pytest.mark.parametrize("ks_kn", [0.0, 0.3])
def test_two_level_coarse_from_the_strained_rows_is_the_full_coarse(name, ks_kn):
    """Forming P^T K P from the rows a rigid box motion strains (iterative.strained_rows:
    contacts between boxes, to own images, of the pin) gives the same preconditioner as
    from every row of W."""
    from granmod.calculators.discrete import assemble_system, reduce_network
    from granmod.iterative import NetworkOperators, box_aggregates, strained_rows, two_level
    from granmod.network import ContactNetwork

    p = PACKINGS[name]()
    kn, ks = law(ks_kn).per_contact(p)
    net = ContactNetwork.from_packing(p, rotations=bool((ks > 0).any()))
    system = assemble_system(net, reduce_network(net, ks > 0), kn, ks, assemble=False)
    frac = (p.positions @ np.linalg.inv(p.cell).T) % 1.0
    agg = box_aggregates(frac, 16.0)
    rows = strained_rows(system.core, agg, system.dof)
    assert 0 < rows.size < system.energy_operator.shape[0]  # some rows are skipped
    ops = NetworkOperators(system.dof, frac @ p.cell.T, p.radii, net.rotations,
                           W=system.energy_operator, blocks=system.diagonal_blocks(),
                           aggregates=agg)  # fmt: skip
    r = np.random.default_rng(0).standard_normal((system.ndof, 3))
    full, skipped = two_level(ops)(r), two_level(replace(ops, strained_rows=rows))(r)
    np.testing.assert_allclose(skipped, full, rtol=0, atol=1e-9 * np.abs(full).max())


def test_two_level_with_few_large_aggregates_converges_to_discrete(monkeypatch):
    """The cap on the number of 3D aggregates (larger boxes, a small dense coarse problem)
    keeps the preconditioner exact at convergence and the estimate honest."""
    from granmod.calculators import krylov as krylov_module
    from granmod.iterative import box_aggregates
    from granmod.synthetic import lattice_network

    p = lattice_network(2000, 3, seed=1)
    frac = (p.positions @ np.linalg.inv(p.cell).T) % 1.0
    assert np.unique(box_aggregates(frac, krylov_module.AGGREGATE_SIZE[3])).size > 8
    monkeypatch.setitem(krylov_module.MAX_AGGREGATES, 3, 1.0)  # 1 box per side + ends: 8
    C = voigt(discrete(p))
    ds = krylov(p, rtol=1e-10, preconditioner="two-level")
    np.testing.assert_allclose(voigt(ds), C, rtol=0, atol=1e-8 * np.abs(C).max())
    ds = krylov(p, rtol=1e-2, preconditioner="two-level")
    assert np.linalg.norm(voigt(ds) - C) / np.linalg.norm(C) <= 1e-2


def test_discrete_iterative_solver_names_its_iteration_budget():
    """The iterative route's budget: max_iterations when given (a SolverError names the
    residual, the preconditioner and the budget), else its own default, larger than the
    refinement's (a large 3D network needs hundreds of iterations)."""
    from granmod.errors import SolverError

    p = PACKINGS["3d"]()
    calc = DiscreteCalculator(law(0.3), solver="iterative", max_iterations=1)
    with pytest.raises(SolverError, match=r"two-level.*max_iterations=1\)"):
        calc.compute(p, fields=False)
    auto = DiscreteCalculator(law(0.3), solver="iterative")
    assert auto._max_iterations(iterate=True) > auto._max_iterations(iterate=False) == 200
    assert float(auto.compute(p, fields=False).result["max_residual"]) <= 1e-10


def test_discrete_iterative_solver_restarts_from_the_true_residual(monkeypatch):
    """Where the recursively updated residual met its target but the true residual is above
    residual_tol, block CG restarts from the true residual (here: a first run cut short at
    1e-4) and ends at discrete's answer, its iterations counted over all runs; a tighter
    residual_tol tightens the target with it."""
    from granmod.calculators import discrete as dmod

    p = PACKINGS["3d"]()
    ref = discrete(p, 0.3)
    calls: list[float] = []
    original = dmod._iterate_to

    def first_run_cut_short(product, M, rhs, scale, target, max_iter, done):
        calls.append(target)
        return original(product, M, rhs, scale, 1e-4 if len(calls) == 1 else target,
                        max_iter, done)  # fmt: skip

    monkeypatch.setattr(dmod, "_iterate_to", first_run_cut_short)
    ds = DiscreteCalculator(law(0.3), solver="iterative").compute(p, fields=False).result
    assert len(calls) == 2
    assert calls[1] == dmod.ITERATIVE_RTOL
    assert float(ds["max_residual"]) <= 1e-10
    C = voigt(ref)
    np.testing.assert_allclose(voigt(ds), C, rtol=0, atol=1e-9 * np.abs(C).max())
    calls.clear()
    tight = DiscreteCalculator(law(0.3), solver="iterative", residual_tol=1e-13)
    assert float(tight.compute(p, fields=False).result["max_residual"]) <= 1e-13
    assert calls[-1] == pytest.approx(1e-14)


def test_threads_for_sparse_products_puts_openblas_on_one_thread():
    """While MKL's threaded products run, numpy's OpenBLAS is held to one thread (the two
    pools fought for the cores), and given back after; small systems are left alone."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from granmod.iterative import (
        MKL_PRODUCT_MIN_NNZ,
        _mkl_sparse_dense,
        threads_for_sparse_products,
    )

    def openblas_threads():
        pools = threadpoolctl.threadpool_info()
        return [pool["num_threads"] for pool in pools if pool["internal_api"] == "openblas"]

    before = openblas_threads()
    with threads_for_sparse_products(MKL_PRODUCT_MIN_NNZ - 1):
        assert openblas_threads() == before
    with threads_for_sparse_products(MKL_PRODUCT_MIN_NNZ):
        inside = openblas_threads()
    assert openblas_threads() == before
    if _mkl_sparse_dense() is None:
        assert inside == before
    else:
        assert inside == [1] * len(before)


def _faults_of_a_fresh_block(nbytes: int) -> int:
    """Minor page faults of allocating, filling and freeing a block twice (the second)."""
    import resource

    np.ones(nbytes // 8)  # allocated, touched and freed
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    np.ones(nbytes // 8)
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def test_reused_heap_keeps_freed_blocks_for_the_next_and_nests():
    """Inside reused_heap a freed 64 MB block is reused without new pages from the kernel;
    outside (above glibc's largest mmap threshold, also after a nested use) each one is
    mapped afresh."""
    from granmod import iterative

    if iterative._glibc() is None:
        pytest.skip("reused_heap is a no-op without glibc")
    nbytes = 64 << 20
    outside = _faults_of_a_fresh_block(nbytes)
    with iterative.reused_heap():
        with iterative.reused_heap():
            pass
        inner_done = _faults_of_a_fresh_block(nbytes)  # still the outer one's setting
    after = _faults_of_a_fresh_block(nbytes)
    assert iterative._heap_depth == 0
    assert outside >= 16  # 4 KiB or 2 MiB pages: at least 32 faults for 64 MiB
    assert inner_done < outside / 4
    assert after >= outside / 4


def test_built_concurrently_gives_both_results_and_every_error():
    """The background builder runs in another thread; its result and the foreground's come
    back in order, and an error of either is raised after both ended."""
    import threading

    from granmod import iterative

    main = threading.get_ident()
    seen: list[int] = []

    def background() -> str:
        seen.append(threading.get_ident())
        return "products"

    assert iterative.built_concurrently(background, lambda: 7) == ("products", 7)
    assert len(seen) == 1
    assert seen[0] != main

    ended: list[str] = []

    def slow_background() -> None:
        time.sleep(0.05)
        ended.append("background")

    def failing() -> None:
        raise ValueError("foreground failed")

    with pytest.raises(ValueError, match="foreground failed"):
        iterative.built_concurrently(slow_background, failing)
    assert ended == ["background"]

    def failing_background() -> None:
        raise ParameterError("background failed")

    with pytest.raises(ParameterError, match="background failed"):
        iterative.built_concurrently(failing_background, lambda: 1)


def test_iterative_set_up_in_two_threads_equals_the_serial_one(monkeypatch):
    """Products and preconditioner built side by side give the stiffness of the serial
    build to the last bit (krylov, both preconditioners of W, and discrete's iterative
    route)."""
    from granmod import iterative

    p = random_packing(seed=5, n_side=8, dim=3)
    law = LinearContactLaw.from_ratio(1.0, 0.1)

    def compute_all() -> list[np.ndarray]:
        out = [
            KrylovCalculator(law, rtol=1e-4, preconditioner=name).compute(p, fields=False)
            for name in ("jacobi", "two-level")
        ]
        out.append(DiscreteCalculator(law, solver="iterative").compute(p, fields=False))
        return [o.result["stiffness_voigt"].values for o in out]

    together = compute_all()
    monkeypatch.setattr(iterative, "built_concurrently", lambda b, f: (b(), f()))
    serial = compute_all()
    for a, b in zip(together, serial, strict=True):
        assert np.array_equal(a, b)


def test_reused_heap_is_a_no_op_without_glibc(monkeypatch):
    """Where the C library is not glibc the context only runs its body."""
    from granmod import iterative

    monkeypatch.setattr(iterative, "_glibc", lambda: None)
    with iterative.reused_heap():
        assert iterative._heap_depth == 0
    p = random_packing(seed=3, n_side=8, dim=2)
    law = LinearContactLaw.from_ratio(1.0, 0.1)
    ref = KrylovCalculator(law, rtol=1e-3).compute(p, fields=False).result
    monkeypatch.undo()
    again = KrylovCalculator(law, rtol=1e-3).compute(p, fields=False).result
    assert np.array_equal(ref["stiffness_voigt"].values, again["stiffness_voigt"].values)


@pytest.mark.parametrize("dim", [2, 3])
def test_auto_solver_takes_the_iterative_route_from_its_size(dim, monkeypatch):
    """solver="auto" iterates from auto_iterative_min_dof unknowns of the network's
    dimension (here lowered to the test network's size), and factorises below it or where
    the dimension has no limit; both routes give the same stiffness."""
    p = PACKINGS[f"{dim}d"]()
    factor = DiscreteCalculator(law(0.3)).compute(p, fields=False).result
    n_dof = int(factor["n_dof"])
    assert str(factor["solver"].values) != "iterative"
    monkeypatch.setitem(DiscreteCalculator.auto_iterative_min_dof, dim, n_dof)
    it = DiscreteCalculator(law(0.3)).compute(p, fields=False).result
    assert str(it["solver"].values) == "iterative"
    assert float(it["max_residual"]) <= 1e-10
    C = voigt(factor)
    np.testing.assert_allclose(voigt(it), C, rtol=0, atol=1e-9 * np.abs(C).max())
    monkeypatch.setitem(DiscreteCalculator.auto_iterative_min_dof, dim, n_dof + 1)
    assert str(DiscreteCalculator(law(0.3)).compute(p, fields=False).result["solver"].values) != (
        "iterative"
    )
    monkeypatch.setitem(DiscreteCalculator.auto_iterative_min_dof, dim, None)
    assert str(DiscreteCalculator(law(0.3)).compute(p, fields=False).result["solver"].values) != (
        "iterative"
    )


def test_auto_solver_without_rotations_has_its_own_size_limit(monkeypatch):
    """Ks = 0 everywhere (no rotational unknowns): solver="auto" follows
    auto_iterative_min_dof_without_rotations, not the limit of frictional networks; the
    default limits leave the test networks on the factor."""
    p = PACKINGS["3d"]()
    factor = DiscreteCalculator(law(0.0)).compute(p, fields=False).result
    n_dof = int(factor["n_dof"])
    assert str(factor["solver"].values) != "iterative"
    monkeypatch.setitem(DiscreteCalculator.auto_iterative_min_dof, 3, 1)
    assert str(DiscreteCalculator(law(0.0)).compute(p, fields=False).result["solver"].values) != (
        "iterative"
    )
    monkeypatch.setitem(DiscreteCalculator.auto_iterative_min_dof_without_rotations, 3, n_dof)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MechanismWarning)
        it = DiscreteCalculator(law(0.0)).compute(p, fields=False).result
    assert str(it["solver"].values) == "iterative"
    C = voigt(factor)
    np.testing.assert_allclose(voigt(it), C, rtol=0, atol=1e-9 * np.abs(C).max())


@settings(max_examples=30, deadline=None)
@given(st.integers(min_value=0, max_value=2**32 - 1), st.integers(min_value=1, max_value=6))
def test_orthonormal_block_spans_the_columns_above_the_floor(seed, q):
    """Columns of norms 1 ... 1e-12 (load cases converged at different rates): an
    orthonormal basis of their span; a column below the floor and a dependent one dropped."""
    from granmod.iterative import _orthonormal_block

    rng = np.random.default_rng(seed)
    W = rng.normal(size=(200, q)) * 10.0 ** -rng.uniform(0, 12, q)
    P = _orthonormal_block(W, 1e-14)
    assert P.shape == (200, q)
    np.testing.assert_allclose(P.T @ P, np.eye(q), atol=1e-12)
    # every column of W lies in the span of P (relative to its own norm)
    rest = W - P @ (P.T @ W)
    assert np.all(np.linalg.norm(rest, axis=0) <= 1e-10 * np.linalg.norm(W, axis=0))
    # a column below the floor and a copy of another are dropped
    extra = np.column_stack([W, 1e-16 * rng.normal(size=200), W[:, :1] * 3.0])
    Q = _orthonormal_block(extra, 1e-14)
    assert Q.shape == (200, q)
    np.testing.assert_allclose(Q.T @ Q, np.eye(q), atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(
    st.integers(min_value=0, max_value=2**32 - 1),
    st.integers(min_value=2, max_value=6),
    st.floats(min_value=-15.0, max_value=-3.0),
)
def test_orthonormal_block_of_nearly_dependent_columns(seed, q, log_angle):
    """A column at an angle 1e-15 ... 1e-3 to another (a late block-CG search block, which
    the Gram matrix cannot resolve below 1e-8): the basis is orthonormal to round-off, the
    direction kept while its singular value is above the floor and dropped below it, and
    every column lies in the span to within the floor."""
    from granmod.iterative import _orthonormal_block

    rng = np.random.default_rng(seed)
    W = rng.normal(size=(300, q)) * 10.0 ** -rng.uniform(0, 4, q)
    angle = 10.0**log_angle
    u = W[:, 0] / np.linalg.norm(W[:, 0])
    others = np.column_stack([u, W[:, 2:]])
    v = rng.normal(size=300)
    v -= others @ np.linalg.lstsq(others, v, rcond=None)[0]
    W[:, 1] = np.linalg.norm(W[:, 1]) * (u + angle * v / np.linalg.norm(v))
    floor = 1e-13 * np.linalg.norm(W, 2)
    sigma = np.linalg.svd(W, compute_uv=False).min()
    P = _orthonormal_block(W, floor)
    np.testing.assert_allclose(P.T @ P, np.eye(P.shape[1]), atol=1e-12)
    if sigma > 10 * floor:
        assert P.shape[1] == q
    elif sigma < floor / 10:
        assert P.shape[1] == q - 1
    rest = W - P @ (P.T @ W)
    assert np.all(np.linalg.norm(rest, axis=0) <= 1e-10 * np.linalg.norm(W, axis=0) + 10 * floor)


@settings(max_examples=25, deadline=None)
@given(
    st.integers(min_value=0, max_value=2**32 - 1),
    st.integers(min_value=0, max_value=120_000),
    st.integers(min_value=1, max_value=6),
    st.integers(min_value=0, max_value=6),
)
def test_tall_block_products_equal_numpy(seed, n, p, q):
    """The chunked tall products of block CG (Gram matrices, in-place updates, products)
    equal numpy's whole-block ones to round-off, for blocks of one chunk and of many
    (a ragged last chunk included), empty ones too; the operands are left as they were."""
    from granmod.iterative import tall_gram, tall_product, tall_update

    rng = np.random.default_rng(seed)
    A, B, C = rng.normal(size=(n, p)), rng.normal(size=(n, q)), rng.normal(size=(n, p))
    S = rng.normal(size=(p, q))
    A0, B0 = A.copy(), B.copy()
    G_AB, G_AC = tall_gram(A, B, C)
    tol = 1e-12 * max(n, 1)
    np.testing.assert_allclose(G_AB, A.T @ B, rtol=0, atol=tol)
    np.testing.assert_allclose(G_AC, A.T @ C, rtol=0, atol=tol)
    np.testing.assert_allclose(tall_product(A, S), A @ S, rtol=0, atol=1e-12)
    X = B.copy()
    assert tall_update(X, A, S, -2.0) is X
    np.testing.assert_allclose(X, B - 2.0 * (A @ S), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(A, A0)
    np.testing.assert_array_equal(B, B0)


@pytest.mark.parametrize("q", [None, 1, 6])
def test_sparse_product_equals_scipy(q):
    """The products of the iterative solvers (MKL's sparse BLAS where it loads, on matrices
    from MKL_PRODUCT_MIN_NNZ non-zeros) equal scipy's, for a vector and for blocks, and
    leave the matrix as it was."""
    import scipy.sparse as sp

    from granmod.iterative import MKL_PRODUCT_MIN_NNZ, sparse_product

    rng = np.random.default_rng(3)
    A = sp.random(5000, 4000, density=2 * MKL_PRODUCT_MIN_NNZ / 2e7, format="csr", rng=rng)
    assert A.nnz >= MKL_PRODUCT_MIN_NNZ
    before = (A.data.copy(), A.indices.copy(), A.indptr.copy())
    X = rng.normal(size=4000 if q is None else (4000, q))
    expected = A @ X
    got = sparse_product(A, X)
    assert got.shape == expected.shape
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
    np.testing.assert_array_equal(A.data, before[0])
    np.testing.assert_array_equal(A.indices, before[1])
    np.testing.assert_array_equal(A.indptr, before[2])
    wide = A.copy()  # 64-bit indices (MKL's 32-bit interface): scipy, the matrix untouched
    wide.indices, wide.indptr = wide.indices.astype(np.int64), wide.indptr.astype(np.int64)
    np.testing.assert_allclose(sparse_product(wide, X), expected, rtol=1e-12,
                               atol=1e-12 * np.abs(expected).max())  # fmt: skip
    assert wide.indices.dtype == wide.indptr.dtype == np.int64
    if q is not None:  # a Fortran-ordered or strided block too
        np.testing.assert_allclose(sparse_product(A, np.asfortranarray(X)), expected, rtol=1e-12,
                                   atol=1e-12 * np.abs(expected).max())  # fmt: skip


# ------------------------------------------------------------------------- sweeps
SWEEP = [1e-3, 10**-2.5, 1e-2, 10**-1.5, 0.1, 10**-0.5, 1.0]


def sweep(packing, ratios, **params):
    from granmod.calculators.krylov import sweep_krylov

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MechanismWarning)
        return sweep_krylov(packing, [law(r) for r in ratios], **params)


@pytest.mark.parametrize("name", sorted(PACKINGS))
@pytest.mark.parametrize("rtol", [1e-1, 1e-2, 1e-3])
def test_warm_started_sweep_honours_rtol_and_bounds(name, rtol):
    """Every law of a warm-started Ks/Kn sweep is an upper bound within rtol of discrete."""
    p = PACKINGS[name]()
    out = sweep(p, SWEEP, rtol=rtol)
    assert [int(ds["warm_start"]) for ds in out] == [0] + [1] * (len(SWEEP) - 1)
    for ratio, ds in zip(SWEEP, out, strict=True):
        C = voigt(discrete(p, ratio))
        Ck = voigt(ds)
        assert np.linalg.norm(Ck - C) / np.linalg.norm(C) <= rtol, ratio
        assert np.linalg.eigvalsh(Ck - C).min() >= -1e-10 * np.abs(C).max(), ratio
        assert bool(ds["upper_bound"])


@pytest.mark.parametrize("name", sorted(PACKINGS))
def test_warm_starts_save_iterations(name):
    """From the neighbours' solutions the sweep needs fewer iterations than cold solves."""
    p = PACKINGS[name]()
    warm = [int(ds["iterations"]) for ds in sweep(p, SWEEP, rtol=1e-3)]
    cold = [int(krylov(p, r, rtol=1e-3)["iterations"]) for r in SWEEP]
    assert warm[0] == cold[0]
    assert sum(warm[1:]) < sum(cold[1:])


def test_warm_start_at_the_solution_is_exact():
    """Started from the converged field of its own law, krylov needs only the estimate's
    window of iterations and gives the discrete stiffness and fields."""
    p = PACKINGS["3d"]()
    first = KrylovCalculator(law(0.3), rtol=1e-12)
    first.compute(p, fields=False)
    again = KrylovCalculator(law(0.3), rtol=1e-2)
    again.initial = first.solution
    ds = again.compute(p, fields=True).result
    C = voigt(discrete(p))
    assert int(ds["warm_start"]) == 1
    assert int(ds["iterations"]) <= 2 * ERROR_WINDOW + 1
    np.testing.assert_allclose(voigt(ds), C, rtol=0, atol=1e-8 * np.abs(C).max())
    ref = discrete(p, fields=True)
    np.testing.assert_allclose(
        ds["cell_stress"].values, ref["cell_stress"].values, rtol=0,
        atol=1e-6 * np.abs(ref["cell_stress"].values).max(),
    )  # fmt: skip


def test_warm_start_with_nothing_to_do_keeps_its_field(monkeypatch):
    """A warm start at which block CG has nothing to do (no iteration: the Krylov space is
    invariant at once) keeps its own field's stiffness, not the uniform one of iteration 0."""
    from granmod import iterative

    p = PACKINGS["2d"]()
    tight = KrylovCalculator(law(0.3), rtol=1e-12)
    tight.compute(p, fields=False)
    monkeypatch.setattr(iterative, "block_conjugate_gradients", lambda *a, **k: iter(()))
    calc = KrylovCalculator(law(0.3), rtol=1e-2)
    calc.initial = tight.solution
    ds = calc.compute(p, fields=False).result
    assert int(ds["warm_start"]) == 1
    assert int(ds["iterations"]) == 0
    assert float(ds["error_estimate"]) == 0.0
    C = voigt(discrete(p))
    np.testing.assert_allclose(voigt(ds), C, rtol=0, atol=1e-8 * np.abs(C).max())


def test_fixed_iterations_and_other_unknowns_start_cold():
    """A fixed count runs from the affine field (the family's system, equal to a fresh one
    to round-off); Ks = 0 (no rotations) gives no start to Ks > 0, whose unknowns differ."""
    p = PACKINGS["2d"]()
    fixed = sweep(p, [0.1, 0.3], iterations=3)
    assert [int(ds["warm_start"]) for ds in fixed] == [0, 0]
    alone = voigt(krylov(p, 0.3, iterations=3))
    np.testing.assert_allclose(voigt(fixed[1]), alone, rtol=0, atol=1e-13 * np.abs(alone).max())
    mixed = sweep(p, [0.0, 0.3], rtol=1e-2)
    assert [int(ds["warm_start"]) for ds in mixed] == [0, 0]


def test_secant_start_extrapolates_in_the_log_of_the_ratio():
    from granmod.calculators.base import secant_start

    a, b = np.zeros((3, 2)), np.ones((3, 2))
    assert secant_start([], 0.1, log=True) is None
    assert secant_start([(0.1, a)], 0.3, log=True) is a
    np.testing.assert_allclose(secant_start([(0.01, a), (0.1, b)], 1.0, log=True), 2 * b)
    half = secant_start([(0.01, a), (0.1, b)], np.sqrt(0.1), log=True)
    np.testing.assert_allclose(half, 1.5 * b)
    assert secant_start([(0.0, a), (0.1, b)], 0.3, log=True) is b  # no logarithm of 0
    assert secant_start([(0.1, a), (0.1, b)], 0.3, log=True) is b
    other = np.ones(2)
    assert secant_start([(0.1, a), (0.2, other)], 0.3) is other  # shapes differ: the last
    np.testing.assert_allclose(secant_start([(0.1, a), (0.2, b)], 0.4), 3 * b)  # linear


def test_set_up_time_is_not_counted_as_iterations(monkeypatch):
    """Building the preconditioner counts as set-up: a preconditioner that takes 0.3 s to
    build moves 0.3 s into time_setup, none into time_iterations."""
    import time

    from granmod.calculators import krylov as kry

    p = PACKINGS["2d"]()
    fast = krylov(p, rtol=1e-3, preconditioner="jacobi")
    build = kry.system_preconditioner

    def slow_build(*args, **kwargs):
        time.sleep(0.3)
        return build(*args, **kwargs)

    monkeypatch.setattr(kry, "system_preconditioner", slow_build)
    slow = krylov(p, rtol=1e-3, preconditioner="jacobi")
    assert float(slow["time_setup"]) >= 0.3
    assert float(slow["time_iterations"]) < float(fast["time_iterations"]) + 0.25
    assert int(slow["iterations"]) == int(fast["iterations"])


# ------------------------------------------------------------------ law families
def _family_and_fresh(p, beta, ks_ref=0.1):
    """The family's system of Ks/Kn = beta ks_ref, and assemble_system's of that law."""
    from granmod.calculators.discrete import LawFamilySystem, assemble_system, reduce_network
    from granmod.network import ContactNetwork

    R0 = float(p.radii.mean())
    net = ContactNetwork.from_packing(p, rotations=True, length_scale=R0)
    kn = np.ones(p.n_contacts)
    reduction = reduce_network(net, kn > 0)
    family = LawFamilySystem.build(net, reduction, kn, ks_ref * kn)
    fresh = assemble_system(net, reduction, kn, beta * ks_ref * kn, assemble=False)
    return family, fresh


@pytest.mark.parametrize("name", sorted(PACKINGS))
@pytest.mark.parametrize("beta", [1e-3, 1.0, 7.0])
def test_law_family_system_is_the_laws_system(name, beta):
    """K(beta) = K_n + beta K_t: every part of the family's system equals assemble_system's
    of the law, to round-off (the cross terms of n n and I - n n vanish)."""
    p = PACKINGS[name]()
    family, fresh = _family_and_fresh(p, beta)
    got = family.at(beta)
    np.testing.assert_array_equal(got.dof, fresh.dof)
    for field in ("rhs", "force_scale", "fixed_energy_factor", "stiffness", "sqrt_stiffness"):
        a, b = getattr(got, field), getattr(fresh, field)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-13 * np.abs(b).max(), err_msg=field)
    W, W0 = got.matrix_free_operator, fresh.matrix_free_operator
    assert abs(W - W0).max() <= 1e-13 * abs(W0).max()
    np.testing.assert_allclose(got.diagonal_blocks(), fresh.diagonal_blocks(), atol=1e-12)


@pytest.mark.parametrize("name", sorted(PACKINGS))
@pytest.mark.parametrize("preconditioner", ["jacobi", "two-level", "none"])
def test_family_preconditioner_is_the_laws_preconditioner(name, preconditioner):
    from granmod.calculators.discrete import FamilyPreconditioner, system_preconditioner

    p = PACKINGS[name]()
    beta = 0.05
    family, fresh = _family_and_fresh(p, beta)
    R0 = float(p.radii.mean())
    built = FamilyPreconditioner(family, p, preconditioner, R0).at(beta)
    reference = system_preconditioner(fresh, p, preconditioner, R0)
    r = np.random.default_rng(0).standard_normal((fresh.ndof, 3))
    want = reference(r)
    np.testing.assert_allclose(built(r), want, rtol=0, atol=1e-10 * np.abs(want).max())


def test_family_preconditioner_refuses_multigrid():
    from granmod.calculators.discrete import FamilyPreconditioner

    p = PACKINGS["2d"]()
    family, _ = _family_and_fresh(p, 1.0)
    with pytest.raises(ParameterError, match="'amg'"):
        FamilyPreconditioner(family, p, "amg", 1.0)


def test_combined_gram_product_is_the_product_of_the_sum():
    import scipy.sparse as sp

    from granmod.iterative import GramProduct

    p = PACKINGS["3d"]()
    family, _ = _family_and_fresh(p, 1.0)
    Wn = family.normal.matrix_free_operator
    Wt = family.tangential.matrix_free_operator
    assert Wn.indices is Wt.indices  # energy_operators: one pattern, shared
    P = np.random.default_rng(1).standard_normal((Wn.shape[1], 4))
    want = GramProduct(Wn + 0.3 * Wt)(P)
    for normal, tangential in (
        (GramProduct(Wn), GramProduct(Wt)),  # equal index arrays
        GramProduct.of_one_pattern([Wn, Wt]),  # shared ones
    ):
        combined = normal.combined(tangential, 0.3)
        np.testing.assert_allclose(combined(P), want, rtol=0, atol=1e-12 * np.abs(want).max())
    np.testing.assert_array_equal(
        GramProduct.of_one_pattern([Wn])[0].W.toarray(), GramProduct(Wn).W.toarray()
    )
    other = sp.random(Wn.shape[0], Wn.shape[1], density=1e-3, format="csr", random_state=2)
    with pytest.raises(ValueError, match="sparsity pattern"):
        GramProduct(Wn).combined(GramProduct(other), 1.0)
    with pytest.raises(ValueError, match="pattern"):
        GramProduct.of_one_pattern([Wn, other])


def test_gram_products_of_one_pattern_with_own_image_bonds():
    """Bonds to a particle's own image store two entries in one column (summed by every
    product): the permuted values still give W^T W."""
    from granmod.calculators.discrete import LawFamilySystem, reduce_network
    from granmod.iterative import GramProduct
    from granmod.network import ContactNetwork

    p = hexagonal(1, 2)
    net = ContactNetwork.from_packing(p, rotations=True)
    assert (net.tail == net.head).any()
    kn = np.ones(p.n_contacts)
    family = LawFamilySystem.build(net, reduce_network(net, kn > 0), kn, 0.2 * kn)
    W = family.at(1.0).matrix_free_operator
    normal, tangential = GramProduct.of_one_pattern(
        [family.normal.matrix_free_operator, family.tangential.matrix_free_operator]
    )
    P = np.random.default_rng(3).standard_normal((W.shape[1], 3))
    want = (W.T @ W) @ P
    got = normal.combined(tangential, 1.0)(P)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())


def test_law_family_needs_tangential_stiffness():
    from granmod.calculators.discrete import LawFamilySystem, reduce_network
    from granmod.network import ContactNetwork

    p = PACKINGS["2d"]()
    net = ContactNetwork.from_packing(p, rotations=False)
    kn = np.ones(p.n_contacts)
    with pytest.raises(ParameterError, match="Ks = 0"):
        LawFamilySystem.build(net, reduce_network(net, kn < 0), kn, 0 * kn)


def test_krylov_family_takes_only_its_laws():
    """A law of the family (Ks scaled) gets its set-up from the parts; another packing,
    another Kn profile, another preconditioner, Ks = 0 or multigrid is set up afresh."""
    from granmod.calculators.krylov import KrylovFamily

    p, q = PACKINGS["2d"](), PACKINGS["2d"]()
    kn = np.ones(p.n_contacts)
    family = KrylovFamily()
    assert family.law_setup(p, kn, 0.1 * kn, "jacobi", 1.0) is not None
    assert family.law_setup(p, kn, 0.7 * kn, "jacobi", 1.0) is not None
    assert family.law_setup(q, kn, 0.7 * kn, "jacobi", 1.0) is None  # another Packing object
    assert family.law_setup(p, kn, 0.7 * kn, "two-level", 1.0) is None
    assert family.law_setup(p, kn, 0 * kn, "jacobi", 1.0) is None
    assert family.law_setup(p, kn, 0.7 * kn, "amg", 1.0) is None
    uneven = kn.copy()
    uneven[0] = 2.0
    assert family.law_setup(p, uneven, 0.7 * kn, "jacobi", 1.0) is None
    assert family.law_setup(p, kn, 0.7 * uneven, "jacobi", 1.0) is None


@pytest.mark.parametrize("name", sorted(PACKINGS))
def test_family_sweep_equals_fresh_solves(name):
    """With a fixed count (no warm start) the laws of a family equal fresh computations to
    round-off, fields included."""
    from granmod.calculators.krylov import sweep_krylov

    p = PACKINGS[name]()
    ratios = [0.01, 0.1, 1.0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MechanismWarning)
        out = sweep_krylov(p, [law(r) for r in ratios], fields=True, iterations=5)
    for ratio, ds in zip(ratios, out, strict=True):
        alone = krylov(p, ratio, fields=True, iterations=5)
        for var in ("stiffness_voigt", "contact_force", "rotation", "cell_stress"):
            want = alone[var].values
            np.testing.assert_allclose(
                ds[var].values, want, rtol=0, atol=1e-11 * np.abs(want).max(), err_msg=var
            )


# ------------------------------------------------------------------ single precision
@pytest.mark.parametrize("name", sorted(PACKINGS))
@pytest.mark.parametrize("ks_kn", [1e-3, 0.3])
@pytest.mark.parametrize("preconditioner", ["jacobi", "two-level"])
def test_single_precision_iterations_bound_discrete_as_double_does(name, ks_kn, preconditioner):
    """Iterations in single precision (tall blocks and products in float32) give an upper
    bound of discrete within rtol, equal to the double-precision iterations' stiffness far
    below rtol (the same Krylov space to round-off), and say so in ``precision``."""
    p = PACKINGS[name]()
    ref = voigt(discrete(p, ks_kn))
    scale = np.linalg.norm(ref)
    runs = {
        prec: krylov(p, ks_kn, rtol=1e-2, preconditioner=preconditioner, precision=prec)
        for prec in ("single", "double")
    }
    assert str(runs["single"]["precision"].values) == "single"
    assert str(runs["double"]["precision"].values) == "double"
    for ds in runs.values():
        C = voigt(ds)
        assert np.linalg.eigvalsh(C - ref).min() >= -1e-10 * scale
        assert np.linalg.norm(C - ref) <= 1e-2 * scale
        assert np.isfinite(float(ds["error_estimate"]))
    single, double = voigt(runs["single"]), voigt(runs["double"])
    assert np.linalg.norm(single - double) <= 1e-4 * scale


def test_single_precision_goes_on_in_double_below_its_round_off():
    """At an rtol single precision cannot certify, the iteration goes on in double from the
    single-precision iterate and still reaches discrete within rtol."""
    p = PACKINGS["2d"]()
    ref = voigt(discrete(p, 0.3))
    ds = krylov(p, 0.3, rtol=1e-9, preconditioner="two-level", precision="single")
    assert str(ds["precision"].values) == "single+double"
    assert float(ds["error_estimate"]) <= 1e-9
    assert np.linalg.norm(voigt(ds) - ref) <= 1e-9 * np.linalg.norm(ref)


def test_single_precision_drift_joins_the_error_estimate(monkeypatch):
    """The distance between the stiffness the single-precision recurrence tracked and the
    Gram form of its final iterate is added to the tail of the error estimate; where the
    sum exceeds rtol the iteration goes on in double precision from that iterate."""
    from granmod.calculators import krylov as krylov_module

    p = PACKINGS["3d"]()
    ref = voigt(discrete(p, 0.3))
    base = krylov(p, 0.3, rtol=1e-2, precision="single")
    assert str(base["precision"].values) == "single"
    drifts = []

    def large_drift(gram, tracked):
        drifts.append(np.linalg.norm(gram - tracked) / np.linalg.norm(gram))
        return 0.02 * float(np.linalg.norm(gram))  # 2 % of |C|: above rtol on its own

    monkeypatch.setattr(krylov_module, "recurrence_drift", large_drift)
    ds = krylov(p, 0.3, rtol=1e-2, precision="single")
    assert str(ds["precision"].values) == "single+double"
    assert int(ds["iterations"]) > int(base["iterations"])
    assert float(ds["error_estimate"]) <= 1e-2
    assert np.linalg.norm(voigt(ds) - ref) <= 1e-2 * np.linalg.norm(ref)
    assert len(drifts) == 1
    assert drifts[0] < 1e-5  # the true drift: round-off


def test_auto_precision_is_single_only_where_it_is_safe_and_pays(monkeypatch):
    """precision="auto" iterates in single precision in rtol mode from single_min_rtol, from
    single_min_dof unknowns, with every contact frictional at Ks/Kn from single_min_ks_kn,
    and not with multigrid; in double otherwise."""
    p = PACKINGS["2d"]()

    def used(ks_kn=0.3, **params):
        return str(krylov(p, ks_kn, **params)["precision"].values)

    assert used(rtol=1e-2) == "double"  # a small network: below single_min_dof
    monkeypatch.setattr(KrylovCalculator, "single_min_dof", 0)
    assert used(rtol=1e-2) == "single"
    assert used(rtol=1e-2, preconditioner="jacobi") == "single"
    assert used(rtol=1e-4) == "double"  # below single_min_rtol ("auto" is amg there)
    assert used(rtol=1e-4, preconditioner="two-level") == "double"
    assert used(rtol=1e-2, preconditioner="amg") == "double"
    assert used(iterations=3) == "double"
    assert used(1e-5, rtol=1e-2) == "double"  # soft contacts
    assert used(0.0, rtol=1e-2) == "double"  # frictionless
    assert used(rtol=1e-2, precision="double") == "double"


def test_single_precision_tall_products_keep_their_type():
    """The tall block steps run in the blocks' floating-point type and accumulate their
    Gram matrices in double; the sparse products of float32 blocks stay float32."""
    import scipy.sparse as sp

    from granmod.iterative import (
        MKL_PRODUCT_MIN_NNZ,
        GramProduct,
        sparse_product,
        tall_gram,
        tall_product,
        tall_update,
    )

    rng = np.random.default_rng(5)
    A64, B64 = rng.normal(size=(50_000, 3)), rng.normal(size=(50_000, 3))
    A, B = A64.astype(np.float32), B64.astype(np.float32)
    S = rng.normal(size=(3, 3))
    (G,) = tall_gram(A, B)
    assert G.dtype == np.float64
    np.testing.assert_allclose(G, A64.T @ B64, rtol=0, atol=1e-4 * np.abs(A64.T @ B64).max())
    assert tall_product(A, S).dtype == np.float32
    X = B.copy()
    assert tall_update(X, A, S).dtype == np.float32
    np.testing.assert_allclose(X, B64 + A64 @ S, rtol=0, atol=1e-5)
    W = sp.random(40_000, 50_000, density=2 * MKL_PRODUCT_MIN_NNZ / 2e9, format="csr", rng=rng)
    product = GramProduct(W)
    single = product.astype(np.float32)
    assert product.astype(np.float64) is product
    assert single.same_pattern(product)
    got = single(A)
    assert got.dtype == np.float32
    want = product(A64)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5 * np.abs(want).max())
    assert sparse_product(single.W, A).dtype == np.float32
