"""The discrete network solve: analytic lattices, bounds, symmetries, null spaces, conditioning."""

from __future__ import annotations

import json
import platform
import warnings

import numpy as np
import pytest

from conftest import network
from granmod import solvers
from granmod.calculators.discrete import DiscreteCalculator
from granmod.errors import GranmodWarning, MechanismWarning, ParameterError, PhysicalRangeWarning
from granmod.lattices import fcc, hexagonal, simple_cubic, square
from granmod.laws import LinearContactLaw
from granmod.packing import Packing
from granmod.results import summary
from granmod.tensors import (
    full_to_voigt_stiffness,
    rotate_stiffness,
    rotation_matrix,
    symmetric_projector,
)

SQ3 = np.sqrt(3.0)


def run(packing, kn=1.0, ks=0.5, fields=True, loads=None, **params):
    law = LinearContactLaw(np.asarray(kn, float), np.asarray(ks, float))
    return DiscreteCalculator(law, **params).compute(packing, fields=fields, loads=loads).result


def uniform_stiffness(packing, kn=1.0, ks=0.5):
    """(1/V) sum_c l_i K_jl l_k on the full strain space, computed directly."""
    law = LinearContactLaw(np.asarray(kn, float), np.asarray(ks, float))
    K = law.tensors(packing)
    l = packing.branch_vectors
    d = packing.dim
    C = np.einsum("ci,cjl,ck->ijkl", l, K, l) / packing.volume
    return C.reshape(d * d, d * d)


def random_packing(seed=0, n_side=8, dim=2, remove=0.0):
    """Jittered polydisperse lattice network (conftest.network) with the settings of these
    tests: jitter 0.15, radii 0.5 (1 - 0.1 u), bonds within gap/overlap 0.25/0.24 (mean
    coordination about 5.4 in 2D, 11 in 3D)."""
    return network(
        dim, n_side, seed=seed, jitter=0.15, poly=0.1, gap=0.25, overlap=0.24, remove=remove
    )


# ------------------------------------------------------------------ analytic lattices
@pytest.mark.parametrize("ks", [0.0, 0.3])
def test_hexagonal_lattice_exact(ks):
    ds = run(hexagonal(3, 2), kn=2.0, ks=ks)
    assert float(ds.bulk_modulus) == pytest.approx(SQ3 / 2 * 2.0, rel=1e-12)
    assert float(ds.shear_modulus) == pytest.approx(SQ3 / 4 * (2.0 + ks), rel=1e-12)
    Cv = ds.stiffness_voigt.values
    assert Cv[0, 0] == pytest.approx(Cv[1, 1], rel=1e-12)
    assert Cv[2, 2] == pytest.approx(SQ3 / 4 * (2.0 + ks), rel=1e-12)  # isotropic
    assert not ds.n_zero_modes
    assert ds.carries_shear
    assert ds.carries_compression


def test_square_lattice_with_rotations_exact():
    ds = run(square(4, 4), kn=3.0, ks=0.4)
    Cv = ds.stiffness_voigt.values
    np.testing.assert_allclose(Cv, np.diag([3.0, 3.0, 0.2]), atol=1e-13)
    # the only floppy mode of an even square lattice with free rotations: counter-rotating
    # neighbours (gears), which move no contact point
    assert ds.n_floppy_modes == 1
    assert ds.floppy_modes_exact


def test_square_lattice_frictionless_has_exactly_zero_shear():
    with pytest.warns(MechanismWarning, match="xy"):
        ds = run(square(3, 3), kn=3.0, ks=0.0)
    Cv = ds.stiffness_voigt.values
    assert Cv[2, 2] == 0.0
    assert Cv[0, 2] == 0.0
    assert Cv[1, 2] == 0.0
    assert Cv[0, 0] == pytest.approx(3.0, rel=1e-14)
    assert Cv[0, 1] == 0.0
    assert ds.n_zero_modes == 1
    assert not ds.carries_shear
    assert ds.carries_compression
    assert ds.n_floppy_modes == 2 * 3 - 2  # rows and columns slide
    assert ds.n_rotational_dof == 0  # Ks = 0: rotations not modelled


@pytest.mark.parametrize("lattice", [simple_cubic, fcc])
def test_cubic_lattices_equal_uniform_strain(lattice):
    p = lattice(2)
    ds = run(p, ks=0.3)
    Cu = full_to_voigt_stiffness(uniform_stiffness(p, ks=0.3))
    np.testing.assert_allclose(ds.stiffness_voigt.values, Cu, atol=1e-13 * np.abs(Cu).max())


# ------------------------------------------------------------- bounds and symmetries
@pytest.mark.parametrize(("dim", "ks"), [(2, 0.5), (2, 0.0), (3, 0.2)])
def test_discrete_below_uniform_strain(dim, ks):
    p = random_packing(seed=dim, dim=dim)
    C = run(p, ks=ks, fields=False).stiffness.values
    Cu = uniform_stiffness(p, ks=ks)
    gap = np.linalg.eigvalsh(Cu - C)
    assert gap.min() >= -1e-12 * np.abs(Cu).max()
    assert np.linalg.eigvalsh(C).min() >= -1e-12 * np.abs(C).max()
    assert gap.max() > 1e-3 * np.abs(Cu).max()  # random: fluctuations matter


@pytest.mark.parametrize("dim", [2, 3])
def test_mean_stress_symmetric_energy_and_stiffness_agree(dim):
    p = random_packing(seed=10 + dim, dim=dim)
    ds = run(p, ks=0.3)
    d = dim
    sig = ds.mean_stress.values
    scale = np.abs(sig).max()
    assert np.abs(sig - sig.transpose(0, 2, 1)).max() <= 1e-13 * scale
    eps = ds.applied_strain.values.reshape(-1, d * d)
    C = ds.stiffness.values
    np.testing.assert_allclose(sig.reshape(-1, d * d), eps @ C.T, atol=1e-12 * scale)
    # 1/2 eps:C:eps V = total spring energy
    energy = 0.5 * np.einsum("Li,ij,Lj->L", eps, C, eps) * p.volume
    np.testing.assert_allclose(ds.energy.values, energy, rtol=1e-12)
    # eqn 30: the volume average of the cell stresses is the mean stress
    V = ds.cell_volume.values
    assert V.sum() == pytest.approx(p.volume, rel=1e-12)
    avg = np.einsum("n,Lnij->Lij", V, ds.cell_stress.values) / p.volume
    np.testing.assert_allclose(avg, sig, atol=1e-13 * scale)
    assert ds.stress_energy_mismatch < 1e-10
    assert ds.antisymmetric_residual < 1e-12


def test_fields_linear_in_strain():
    p = random_packing(seed=4)
    rng = np.random.default_rng(1)
    e1, e2 = rng.normal(size=(2, 2, 2))
    loads = (["a", "b", "c"], np.stack([e1, e2, e1 - 3 * e2]))
    ds = run(p, ks=0.2, loads=loads)
    for name in ("displacement", "rotation", "contact_force", "cell_stress", "mean_stress"):
        v = ds[name].values
        np.testing.assert_allclose(v[2], v[0] - 3 * v[1], atol=1e-12 * np.abs(v).max())
    # forces balance on every particle (eqn 8)
    f = ds.contact_force.values
    a, b = p.contacts.T
    net = np.zeros((3, p.n_particles, 2))
    np.add.at(net, (slice(None), a), f)
    np.add.at(net, (slice(None), b), -f)
    assert np.abs(net).max() <= 1e-12 * np.abs(f).max()


@pytest.mark.parametrize("dim", [2, 3])
def test_stiffness_rotates_with_packing(dim):
    p = random_packing(seed=20 + dim, dim=dim)
    Q = rotation_matrix(dim, 0.37 if dim == 2 else [0.3, -0.5, 0.8])
    C = run(p, ks=0.4, fields=False).stiffness.values
    Cr = run(p.rotated(Q), ks=0.4, fields=False).stiffness.values
    np.testing.assert_allclose(Cr, rotate_stiffness(C, Q), atol=1e-12 * np.abs(C).max())


def test_invariant_to_stored_image_orientation_and_numbering():
    p = random_packing(seed=5)
    ref = run(p, ks=0.3)
    rng = np.random.default_rng(0)
    # store particle 3 one lattice vector away (the packing wraps it back and adjusts the
    # shifts), reverse half of the contacts, renumber the particles
    pos = p.positions.copy()
    pos[3] += p.cell[:, 0]
    sh = p.shifts.copy()
    sh[p.contacts[:, 1] == 3] -= [1, 0]
    sh[p.contacts[:, 0] == 3] += [1, 0]
    con = p.contacts.copy()
    flip = rng.random(len(con)) < 0.5
    con[flip] = con[flip, ::-1]
    sh[flip] = -sh[flip]
    perm = rng.permutation(p.n_particles)  # new index of old particle i is inv[i]
    inv = np.argsort(perm)
    with pytest.warns(GranmodWarning, match="wrapped"):
        q = Packing(pos[perm], p.radii[perm], p.cell, inv[con], sh, length_unit="1")
    np.testing.assert_allclose(q.branch_vectors[~flip], p.branch_vectors[~flip], atol=1e-12)
    ds = run(q, ks=0.3)
    C0 = ref.stiffness.values
    np.testing.assert_allclose(ds.stiffness.values, C0, atol=1e-12 * np.abs(C0).max())
    s0 = ref.cell_stress.values
    np.testing.assert_allclose(ds.cell_stress.values[:, inv], s0, atol=1e-11 * np.abs(s0).max())


def test_same_stiffness_from_tiling():
    p = random_packing(seed=6, n_side=6)
    C = run(p, ks=0.3, fields=False).stiffness.values
    Ct = run(p.tiled(2), ks=0.3, fields=False).stiffness.values
    np.testing.assert_allclose(Ct, C, atol=1e-12 * np.abs(C).max())


# ----------------------------------------------------------------------- null spaces
def _with_extras(p):
    """``p`` plus an isolated particle, a dangling chain, a finite triangle and a pair."""
    r = 0.5 * p.radii.mean()
    c = p.cell
    host = 0
    x0 = p.positions[host]
    n0 = p.n_particles
    d = np.array([1.0, 0.0]) * (p.radii[host] + r)
    extra = [
        c @ [0.5, 0.5],  # n0: isolated
        x0 + d,  # n0+1: single contact on the host
        x0 + d + [2 * r, 0.0],  # n0+2: chain end (single contact on n0+1)
        c @ [0.3, 0.6],  # n0+3..5: a triangle bonded only to itself (finite cluster)
        c @ [0.3, 0.6] + [2 * r, 0],
        c @ [0.3, 0.6] + [r, SQ3 * r],
    ]
    extra = np.array(extra)
    frac = np.linalg.solve(c, extra.T).T
    wrap = np.floor(frac).astype(int)
    extra = extra - wrap @ c.T
    pos = np.vstack([p.positions, extra])
    radii = np.concatenate([p.radii, np.full(len(extra), r)])
    new = [[host, n0 + 1], [n0 + 1, n0 + 2], [n0 + 3, n0 + 4], [n0 + 4, n0 + 5], [n0 + 3, n0 + 5]]
    w = np.vstack([np.zeros((n0, 2), int), wrap])
    new = np.array(new)
    new_sh = w[new[:, 1]] - w[new[:, 0]]  # unwrapped positions were x + H w
    con = np.vstack([p.contacts, new])
    sh = np.vstack([p.shifts, new_sh])
    return Packing(pos, radii, c, con, sh, length_unit="1"), n0


@pytest.mark.parametrize("ks", [0.4, 0.0])
def test_rattlers_chains_and_finite_clusters_carry_nothing(ks):
    p = random_packing(seed=7)
    q, _n0 = _with_extras(p)
    ref = run(p, ks=ks)
    ds = run(q, ks=ks)
    C0 = ref.stiffness.values
    np.testing.assert_allclose(ds.stiffness.values, C0, atol=1e-12 * np.abs(C0).max())
    # frictionless: the triangle's particles (2 contacts each) are pruned one by one already
    assert ds.n_cluster_particles == (3 if ks > 0 else 0)
    assert ds.n_rattlers + ds.n_cluster_particles == ref.n_rattlers + 6
    f = ds.contact_force.values[:, p.n_contacts :]
    assert np.all(f == 0.0)
    # the minimiser is exact there too: extra contacts are not stretched
    dn = ds.normal_displacement.values[:, p.n_contacts :]
    assert np.abs(dn).max() <= 1e-12 * np.abs(ref.normal_displacement.values).max()
    if ks > 0:
        dt = ds.tangential_displacement.values[:, p.n_contacts :]
        assert np.abs(dt).max() <= 1e-12 * np.abs(ref.tangential_displacement.values).max()


def test_disconnected_periodic_networks_add():
    p = random_packing(seed=8)
    q = random_packing(seed=9)
    both = Packing(
        np.vstack([p.positions, q.positions]),
        np.concatenate([p.radii, q.radii]),
        p.cell,
        np.vstack([p.contacts, q.contacts + p.n_particles]),
        np.vstack([p.shifts, q.shifts]),
        length_unit="1",
    )
    C = run(both, ks=0.3, fields=False).stiffness.values
    Cp = run(p, ks=0.3, fields=False).stiffness.values
    Cq = run(q, ks=0.3, fields=False).stiffness.values
    np.testing.assert_allclose(C, Cp + Cq, atol=1e-12 * np.abs(C).max())
    assert run(both, ks=0.3, fields=False).n_periodic_pieces == 2


def test_underconstrained_frictionless_network_warns_and_stays_exact():
    p = random_packing(seed=16, remove=0.25)  # z = 4.06 with rattlers: floppy without Ks
    with pytest.warns(MechanismWarning):
        ds = run(p, ks=0.0)
    C = ds.stiffness_voigt.values
    w, v = np.linalg.eigh(C)
    assert w.min() >= -1e-14 * abs(w).max()
    assert ds.n_zero_modes >= 1
    zero = v[:, np.abs(w) <= 1e-14 * abs(w).max()]
    assert np.abs(C @ zero).max() <= 1e-14 * abs(w).max()
    assert ds.max_residual < 1e-10
    # small Ks makes the mechanisms stiff again, continuously
    C_small = run(p, ks=1e-9, fields=False).stiffness_voigt.values
    assert np.abs(C_small - C).max() <= 1e-3 * np.abs(C).max()


def test_nothing_load_bearing_gives_zero_stiffness():
    p = random_packing(seed=12, remove=0.9)
    with pytest.warns(MechanismWarning):
        ds = run(p, ks=0.3)
    assert np.all(ds.stiffness.values == 0.0)
    assert not ds.carries_compression
    assert not ds.carries_shear
    assert np.all(ds.contact_force.values == 0.0)


# -------------------------------------------------------------------- conditioning
def test_extreme_stiffness_ratios_keep_accuracy():
    sq = run(square(2, 2), kn=1.0, ks=1e-12).stiffness_voigt.values
    assert sq[2, 2] == pytest.approx(0.5e-12, rel=1e-10)
    p = random_packing(seed=13)
    C0 = run(p, ks=0.0, fields=False).stiffness_voigt.values
    for ratio in (1e-12, 1e3):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PhysicalRangeWarning)  # Ks/Kn > 1 is flagged
            ds = run(p, ks=ratio, fields=False)
            Cu = full_to_voigt_stiffness(uniform_stiffness(p, ks=ratio))
        assert ds.max_residual < 1e-10
        C = ds.stiffness_voigt.values
        assert np.linalg.eigvalsh(Cu - C).min() >= -1e-12 * np.abs(Cu).max()
    C12 = run(p, ks=1e-12, fields=False).stiffness_voigt.values
    C8 = run(p, ks=1e-8, fields=False).stiffness_voigt.values
    d12, d8 = np.abs(C12 - C0).max(), np.abs(C8 - C0).max()
    assert d12 <= 1e-4 * np.abs(C0).max()
    assert d12 < d8


def test_per_contact_stiffnesses():
    p = random_packing(seed=14)
    m = p.n_contacts
    C = run(p, kn=np.full(m, 2.0), ks=np.full(m, 0.6), fields=False).stiffness.values
    Cs = run(p, kn=1.0, ks=0.3, fields=False).stiffness.values
    np.testing.assert_allclose(C, 2 * Cs, atol=1e-12 * np.abs(C).max())
    rng = np.random.default_rng(0)
    kn = rng.uniform(0.5, 2.0, m)
    ks = kn * rng.uniform(0.0, 0.5, m)
    ks[::3] = 0.0  # some frictionless contacts among frictional ones
    ds = run(p, kn=kn, ks=ks)
    Cu = uniform_stiffness(p, kn=kn, ks=ks)
    assert np.linalg.eigvalsh(Cu - ds.stiffness.values).min() >= -1e-12 * np.abs(Cu).max()
    sig = ds.mean_stress.values
    assert np.abs(sig - sig.transpose(0, 2, 1)).max() <= 1e-13 * np.abs(sig).max()


def test_backends_agree_and_fallback_warns(monkeypatch):
    p = random_packing(seed=15)
    Cp = run(p, ks=0.2, fields=False, solver="pardiso")
    Cl = run(p, ks=0.2, fields=False, solver="superlu")
    np.testing.assert_allclose(
        Cl.stiffness.values, Cp.stiffness.values, atol=1e-12 * np.abs(Cp.stiffness.values).max()
    )
    Cd = run(p, ks=0.2, fields=False, solver="dense")
    np.testing.assert_allclose(
        Cd.stiffness.values, Cp.stiffness.values, atol=1e-12 * np.abs(Cp.stiffness.values).max()
    )
    assert Cp.solver == "pardiso"
    assert Cl.solver == "superlu"
    assert Cd.solver == "dense"
    # "auto": a small network goes to SuperLU, without PARDISO's start-up and silently
    with warnings.catch_warnings():
        warnings.simplefilter("error", GranmodWarning)
        assert run(p, ks=0.2, fields=False).solver == "superlu"
    # a large one to PARDISO, or to SuperLU with a warning when PARDISO is missing
    monkeypatch.setattr(solvers, "PARDISO_MIN_NNZ", 0)
    if solvers.pardiso_available():
        assert run(p, ks=0.2, fields=False).solver == "pardiso"
    monkeypatch.setattr(solvers, "pardiso_available", lambda: False)
    with pytest.warns(GranmodWarning, match="SuperLU"):
        ds = run(p, ks=0.2, fields=False)
    assert ds.solver == "superlu"


def test_summary_is_json_with_diagnostics():
    ds = run(random_packing(seed=16), ks=0.1)
    s = json.loads(json.dumps(summary(ds)))
    assert np.array(s["stiffness_voigt"]).shape == (3, 3)
    diag = s["diagnostics"]
    for key in ("n_rattlers", "n_floppy_modes", "carries_compression", "carries_shear",
                "max_residual", "solver", "time_factorisation"):  # fmt: skip
        assert key in diag
    P = symmetric_projector(2)
    C = ds.stiffness.values
    np.testing.assert_allclose(P @ C @ P, C, atol=1e-15 * np.abs(C).max())


def test_solver_startup_is_timed_apart_from_the_factorisation():
    """A fresh process: PARDISO's start-up is ``time_solver_startup``, not factorisation.

    The timed stages add up to the wall time of the solve; a second solve in the same
    process pays no start-up.
    """
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import json\n"
        "from conftest import network\n"
        "from granmod.calculators import compute_moduli\n"
        "p = network(2)\n"
        "out = []\n"
        "for _ in range(2):\n"
        "    ds = compute_moduli(p, 'discrete', kn=1.0, ks_kn=0.5, fields=False,\n"
        "                        solver='pardiso')\n"
        "    out.append({k: float(ds[k]) for k in ('time_assembly', 'time_factorisation',\n"
        "                'time_solver_startup', 'time_solve', 'time_fields', 'wall_time')})\n"
        "print(json.dumps(out))\n"
    )
    here = Path(__file__).resolve().parent
    env = {"PYTHONPATH": f"{here.parent / 'src'}:{here}", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**__import__("os").environ, **env}, check=True)  # fmt: skip
    first, second = json.loads(proc.stdout.splitlines()[-1])
    assert first["time_solver_startup"] > 0  # the library was loaded by this solve
    assert second["time_solver_startup"] == 0.0
    # loading MKL (~0.2 s) is neither in the factorisation nor in the solve of 175 DOFs
    assert first["time_factorisation"] < first["time_solver_startup"]
    assert first["time_solve"] < first["time_solver_startup"]
    for t in (first, second):
        names = ("time_assembly", "time_factorisation", "time_solver_startup", "time_solve",
                 "time_fields")  # fmt: skip
        assert min(t.values()) >= 0
        assert sum(t[k] for k in names) <= t["wall_time"]  # disjoint stages of the call


def test_stiffness_sweep_reuses_analysis_and_matches_fresh_solves(monkeypatch):
    """A Ks/Kn sweep on one network refactors only; results equal fresh solves."""
    from granmod.calculators.discrete import sweep_stiffness

    monkeypatch.setattr(solvers, "PARDISO_MIN_NNZ", 0)  # PARDISO keeps the analysis
    p = random_packing(seed=5)
    ratios = (1e-12, 0.1, 1.0, 1e3)
    laws = [LinearContactLaw.from_ratio(1.0, r) for r in ratios]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PhysicalRangeWarning)  # Ks/Kn > 1 is flagged
        out = sweep_stiffness(p, laws, fields=True)
        fresh = [DiscreteCalculator(law).compute(p).result for law in laws]
    if solvers.pardiso_available():
        assert [int(ds.analysis_reused) for ds in out] == [0, 1, 1, 1]
    for ds, ref in zip(out, fresh, strict=True):
        c0 = ref.stiffness.values
        assert np.abs(ds.stiffness.values - c0).max() <= 1e-12 * np.abs(c0).max()
        f0 = ref.contact_force.values
        assert np.abs(ds.contact_force.values - f0).max() <= 1e-10 * np.abs(f0).max()
        assert ds.max_residual <= 1e-10
    # a law that changes the pattern (Ks = 0: no rotations) falls back to a fresh analysis
    out2 = sweep_stiffness(p, [laws[1], LinearContactLaw(1.0, 0.0)])
    assert [int(ds.analysis_reused) for ds in out2] == [0, 0]


def test_sweep_preconditioned_by_the_neighbours_factor_matches_fresh_solves():
    """reuse="factor": the later laws are solved by CG on their own K preconditioned by the
    first law's factor (condition number <= s'/s), to the same residual and stiffness as
    fresh solves, in about sqrt(s'/s) ln(2/1e-13) / 2 iterations at most."""
    from granmod.calculators.discrete import (
        _neighbour_condition,
        _pcg_iterations,
        sweep_stiffness,
    )

    p = random_packing(seed=5)
    ratios = (0.1, 0.3, 1.0)
    laws = [LinearContactLaw.from_ratio(1.0, r) for r in ratios]
    out = sweep_stiffness(p, laws, fields=True, reuse="factor")
    fresh = [DiscreteCalculator(law).compute(p).result for law in laws]
    assert [bool(ds.factor_reused) for ds in out] == [False, True, True]
    for r, ds, ref in zip(ratios, out, fresh, strict=True):
        c0 = ref.stiffness.values
        assert np.abs(ds.stiffness.values - c0).max() <= 1e-12 * np.abs(c0).max()
        f0 = ref.contact_force.values
        assert np.abs(ds.contact_force.values - f0).max() <= 1e-10 * np.abs(f0).max()
        assert ds.max_residual <= 1e-10
        kappa = _neighbour_condition(p, laws[0], LinearContactLaw.from_ratio(1.0, r))
        assert kappa == pytest.approx(r / ratios[0])
        if bool(ds.factor_reused):
            assert int(ds.refinement_iterations) <= _pcg_iterations(kappa) + 2
    refactored = sweep_stiffness(p, laws, reuse="analysis")
    assert not any(bool(ds.factor_reused) for ds in refactored)
    # Ks = 0 on one side changes the unknowns: never preconditioned across it
    assert _neighbour_condition(p, laws[0], LinearContactLaw(1.0, 0.0)) == np.inf
    with pytest.raises(ParameterError, match="reuse"):
        sweep_stiffness(p, laws, reuse="always")


def test_cell_strain_is_the_best_fit_of_the_relative_displacements():
    """Lattice (affine solution): the fitted cell strain is the applied strain in every cell;
    random network: it reproduces delta = eps^T l in the least-squares sense per particle."""
    from granmod.lattices import hexagonal

    ds = DiscreteCalculator(LinearContactLaw.from_ratio(1.0, 0.3)).compute(hexagonal(3, 2)).result
    eps = ds["cell_strain"].values
    applied = ds["applied_strain"].values[:, None]
    assert np.abs(eps - applied).max() < 1e-12 * np.abs(applied).max()
    from granmod.synthetic import lattice_network

    p = lattice_network(300, 2, seed=3)
    ds = DiscreteCalculator(LinearContactLaw.from_ratio(1.0, 0.1)).compute(p).result
    eps = ds["cell_strain"].sel(load="paper").values
    delta = ds["relative_displacement"].sel(load="paper").values
    l = p.branch_vectors
    a = p.contacts[:, 0]
    # normal equations of the fit for particle a of every contact: sum_c l (delta - eps^T l) = 0
    resid = delta - np.einsum("ck,ckj->cj", l, eps[a])
    normal_eq = np.zeros((p.n_particles, 2, 2))
    np.add.at(normal_eq, a, l[:, :, None] * resid[:, None, :])
    b = p.contacts[:, 1]
    resid_b = -delta - np.einsum("ck,ckj->cj", -l, eps[b])
    np.add.at(normal_eq, b, -l[:, :, None] * resid_b[:, None, :])
    assert np.abs(normal_eq).max() < 1e-12 * np.abs(l).max() * np.abs(delta).max() * 10


# ------------------------------------------------------------- factor precision
@pytest.mark.parametrize("solver", ["pardiso", "superlu", "dense"])
@pytest.mark.parametrize(("dim", "ratio"), [(2, 1e-12), (2, 0.1), (3, 0.1), (3, 1e3)])
def test_single_precision_factor_reaches_double_precision_results(solver, dim, ratio):
    """A float32 factor is only the preconditioner: the refined results are the same."""
    if solver == "pardiso" and platform.machine() != "x86_64":
        pytest.skip("pypardiso is a dependency on x86_64 only (pyproject.toml)")
    p = random_packing(seed=21, dim=dim, n_side=8, remove=0.1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PhysicalRangeWarning)  # Ks/Kn > 1 is flagged
        ref = run(p, ks=ratio, solver=solver, precision="double")
        ds = run(p, ks=ratio, solver=solver, precision="single")
    assert str(ref.factor_precision.values) == "double"
    assert str(ds.factor_precision.values) == "single"
    assert float(ds.tether) >= solvers.SINGLE_TETHER
    assert float(ds.max_residual) <= 1e-10
    c0 = ref.stiffness.values
    assert np.abs(ds.stiffness.values - c0).max() <= 1e-11 * np.abs(c0).max()
    f0 = ref.contact_force.values
    assert np.abs(ds.contact_force.values - f0).max() <= 1e-9 * np.abs(f0).max()


def test_auto_precision_is_single_on_large_systems_only(monkeypatch):
    p = random_packing(seed=22, dim=3)
    assert p.n_particles * 6 < DiscreteCalculator.single_precision_min_dof[3]
    assert str(run(p, fields=False).factor_precision.values) == "double"
    monkeypatch.setattr(DiscreteCalculator, "single_precision_min_dof", {2: None, 3: 1})
    assert str(run(p, fields=False).factor_precision.values) == "single"
    assert str(run(random_packing(seed=22), fields=False).factor_precision.values) == "double"
    for ks in (0.0, 1e-6):  # no rotations / soft modes below the single tether: double
        assert str(run(p, ks=ks, fields=False).factor_precision.values) == "double"


@pytest.mark.parametrize("requested", ["auto", "single"])
def test_failed_single_precision_is_redone_in_double(monkeypatch, requested):
    """A single-precision factorisation that fails gives way to double (warning if asked)."""
    from granmod.errors import SolverError

    monkeypatch.setattr(DiscreteCalculator, "single_precision_min_dof", {2: 1, 3: 1})
    real = solvers.factorize

    def no_single(upper, solver="auto", precision="double"):
        if precision == "single":
            raise SolverError("zero pivot")
        return real(upper, solver, precision)

    monkeypatch.setattr(solvers, "factorize", no_single)
    p = random_packing(seed=23)
    ref = run(p, precision="double")
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        ds = run(p, precision=requested)
    redone = [w for w in seen if "double-precision" in str(w.message)]
    assert len(redone) == (1 if requested == "single" else 0)
    assert str(ds.factor_precision.values) == "double"
    np.testing.assert_array_equal(ds.stiffness.values, ref.stiffness.values)


def test_unrefinable_single_precision_is_redone_in_double(monkeypatch):
    """A refinement that stops above residual_tol (here: no CG step allowed) reruns in double."""
    p = random_packing(seed=24, dim=3)
    with pytest.warns(GranmodWarning, match="double-precision"):
        ds = run(p, precision="single", max_iterations=0, residual_tol=1e-9)
    assert str(ds.factor_precision.values) == "double"
    assert float(ds.max_residual) <= 1e-9


def test_bad_precision_names_the_value():
    from granmod.errors import ParameterError

    with pytest.raises(ParameterError, match=r"precision.*'half'"):
        run(random_packing(seed=25), precision="half")
    with pytest.raises(ParameterError, match=r"precision.*'quad'"):
        solvers.factorize(np.eye(2), "superlu", "quad")
