"""Self-consistent estimate (eqns 38-56): exact cases, classical composites, limits."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import fsolve

from conftest import disk_network, sphere_network
from granmod.calculators import compute_moduli, get_calculator
from granmod.calculators.selfconsistent import self_consistent
from granmod.cells import cell_tensors
from granmod.errors import ConvergenceError, ParameterError, PhysicalRangeWarning
from granmod.eshelby import eshelby_tensor
from granmod.lattices import fcc, hexagonal, simple_cubic, square
from granmod.laws import LinearContactLaw
from granmod.tensors import (
    full_to_voigt_stiffness,
    isotropic_moduli,
    isotropic_stiffness,
    rotate_stiffness,
    rotation_matrix,
)


def _random_spd(k: int, rng, n: int = 1) -> np.ndarray:
    X = rng.normal(size=(n, k, k))
    return X @ np.swapaxes(X, 1, 2) + 0.5 * np.eye(k)


@pytest.fixture(scope="module")
def p2():
    return disk_network(seed=1, jitter=0.1, gap=0.2)  # z ~ 5.4


@pytest.fixture(scope="module")
def p3():
    return sphere_network(seed=2)


@pytest.mark.parametrize("dim", [2, 3])
def test_identical_cells_return_the_cell(dim):
    """A medium of identical (anisotropic, full-space) cells is that cell."""
    rng = np.random.default_rng(dim)
    C = _random_spd(dim * dim, rng)[0]
    r = self_consistent(np.repeat(C[None], 5, 0), rng.uniform(1, 2, 5))
    np.testing.assert_allclose(r.stiffness, C, atol=1e-12 * np.abs(C).max())
    assert r.iterations == 0
    assert r.mean_concentration_error < 1e-12


@pytest.mark.parametrize("phi", [0.1, 0.25])
def test_holes_e_is_one_minus_three_phi(phi):
    """Classical 2D self-consistent result for circular holes: E/E0 = 1 - 3 phi."""
    C0 = isotropic_stiffness(2, 2.0, 0.7)
    r = self_consistent([C0, 0 * C0], [1 - phi, phi])
    E = isotropic_moduli(full_to_voigt_stiffness(r.stiffness)).youngs
    E0 = isotropic_moduli(full_to_voigt_stiffness(C0)).youngs
    assert E / E0 == pytest.approx(1 - 3 * phi, abs=1e-9)


def test_two_phase_classical_moduli():
    """Two isotropic phases, circular inclusions: the anisotropic solver on synthetic cells
    reproduces the scalar 2D self-consistent equations
    sum phi_r (K_r - K)/(K_r + G) = 0, sum phi_r (G_r - G)/(G_r + G K/(K + 2G)) = 0."""
    K1, G1, K2, G2, phi = 1.0, 0.6, 12.0, 5.0, 0.35
    cells = [isotropic_stiffness(2, K1, G1), isotropic_stiffness(2, K2, G2)]
    r = self_consistent(cells, [1 - phi, phi])
    m = isotropic_moduli(full_to_voigt_stiffness(r.stiffness))

    def eqs(x):
        K, G = x
        gs = G * K / (K + 2 * G)
        return [
            (1 - phi) * (K1 - K) / (K1 + G) + phi * (K2 - K) / (K2 + G),
            (1 - phi) * (G1 - G) / (G1 + gs) + phi * (G2 - G) / (G2 + gs),
        ]

    (K, G), *_ = fsolve(eqs, [2.0, 1.0], xtol=1e-14, full_output=True)
    assert np.abs(eqs([K, G])).max() < 1e-14
    assert m.bulk == pytest.approx(K, rel=1e-9)
    assert m.shear == pytest.approx(G, rel=1e-9)
    np.testing.assert_allclose(  # still isotropic
        full_to_voigt_stiffness(r.stiffness),
        full_to_voigt_stiffness(isotropic_stiffness(2, K, G)),
        atol=1e-9,
    )


@pytest.mark.parametrize("dim", [2, 3])
def test_mean_concentration_is_identity_and_eqn_41(dim, p2, p3):
    """At convergence <H^n> = I (eqn 39) and <C^n H^n> = C (eqn 41), H^n explicit."""
    p = p2 if dim == 2 else p3
    ct = cell_tensors(p, LinearContactLaw(1.0, 0.2))
    r = self_consistent(ct.stiffness, ct.volumes)
    w = ct.volumes / ct.volumes.sum()
    H = r.concentration()
    np.testing.assert_allclose(np.einsum("n,nab->ab", w, H), np.eye(dim * dim), atol=1e-9)
    CH = np.einsum("n,nab,nbc->ac", w, ct.stiffness, H)
    np.testing.assert_allclose(CH, r.stiffness, atol=1e-9 * np.abs(r.stiffness).max())
    assert r.residual < 1e-10
    assert r.mean_concentration_error < 1e-9
    np.testing.assert_allclose(r.stiffness, r.stiffness.T, atol=1e-14)


@pytest.mark.parametrize("dim", [2, 3])
def test_polarization_form_equals_eqns_54_and_56(dim, p2, p3):
    """H = (C^n + C_*)^-1 (C + C_*) equals eqn 56 [E (C^-1 C^n - I) + I]^-1 and eqn 54
    I + (C - C^n - C E^-1)^-1 (C^n - C) where C and E are invertible (Ks > 0)."""
    p = p2 if dim == 2 else p3
    ct = cell_tensors(p, LinearContactLaw(1.0, 0.3))
    r = self_consistent(ct.stiffness, ct.volumes)
    C = r.stiffness
    E = eshelby_tensor(C)
    I = np.eye(dim * dim)
    H = r.concentration()
    Cinv, Einv = np.linalg.inv(C), np.linalg.inv(E)
    H56 = np.linalg.inv(E @ (Cinv @ ct.stiffness - I) + I)
    H54 = I + np.linalg.solve(C - ct.stiffness - C @ Einv, ct.stiffness - C)
    np.testing.assert_allclose(H, H56, atol=1e-9)
    np.testing.assert_allclose(H, H54, atol=1e-9)


@pytest.mark.parametrize(
    "make", [lambda: hexagonal(2, 2), lambda: square(2, 2), lambda: simple_cubic(2), fcc]
)
def test_lattices_sc_equals_uniform(make):
    p = make()
    law = LinearContactLaw(1.3, 0.4)
    C_sc = get_calculator("sc", law).compute(p, fields=False).stiffness
    C_u = get_calculator("uniform", law).compute(p, fields=False).stiffness
    np.testing.assert_allclose(C_sc, C_u, atol=1e-12)


def test_continuous_as_ks_vanishes(p2):
    """Ks/Kn -> 0 tends continuously to the Ks = 0 (symmetric space) result."""
    C0 = compute_moduli(p2, "sc", kn=1.0, ks_kn=0.0, fields=False, tol=1e-13)
    assert int(C0["symmetric_space"]) == 1
    ref = C0["stiffness"].values
    for ratio in (1e-4, 1e-8, 1e-12):
        C = compute_moduli(p2, "sc", kn=1.0, ks_kn=ratio, fields=False, tol=1e-13)
        err = np.abs(C["stiffness"].values - ref).max() / np.abs(ref).max()
        assert err < 30 * ratio + 1e-11


def test_anderson_fewer_iterations_than_plain(p2):
    ct = cell_tensors(p2, LinearContactLaw(1.0, 0.05))
    a = self_consistent(ct.stiffness, ct.volumes, acceleration="anderson")
    b = self_consistent(ct.stiffness, ct.volumes, acceleration="none", max_iter=2000)
    assert a.iterations < b.iterations / 2
    np.testing.assert_allclose(a.stiffness, b.stiffness, atol=1e-8 * np.abs(a.stiffness).max())


def test_fails_loudly(p2):
    ct = cell_tensors(p2, LinearContactLaw(1.0, 0.05))
    with pytest.raises(ConvergenceError, match="did not reach"):
        self_consistent(ct.stiffness, ct.volumes, acceleration="none", max_iter=3)
    # an under-coordinated frictionless network loses its stiffness: no silent zero
    loose = disk_network(seed=3)  # z ~ 3.1
    ct = cell_tensors(loose, LinearContactLaw(1.0, 0.0))
    for acc in ("anderson", "none"):
        with pytest.raises(ConvergenceError, match=r"lost its stiffness|stagnated|singular"):
            self_consistent(ct.stiffness, ct.volumes, acceleration=acc, max_iter=500)
    with pytest.raises(ParameterError, match="acceleration"):
        self_consistent(ct.stiffness, ct.volumes, acceleration="newton")


def test_out_of_physical_range_is_finite_and_flagged(p2):
    with pytest.warns(PhysicalRangeWarning):
        ds = compute_moduli(p2, "sc", kn=1.0, ks_kn=2.5, fields=False)
    assert np.all(np.isfinite(ds["stiffness"].values))
    assert int(ds["outside_physical_range"]) == 1
    assert float(ds["residual"]) < 1e-10


@pytest.mark.parametrize("dim", [2, 3])
def test_fields(dim, p2, p3):
    """Cell strains eps^n = H^n eps average to eps (eqn 31); cell and contact stresses
    average to C eps (eqn 30)."""
    p = p2 if dim == 2 else p3
    ds = get_calculator("sc", LinearContactLaw(1.0, 0.25)).compute(p).result
    eps = ds["applied_strain"].values
    w = ds["cell_volume"].values / ds["cell_volume"].values.sum()
    np.testing.assert_allclose(
        np.einsum("n,Lnij->Lij", w, ds["cell_strain"].values), eps, atol=1e-9
    )
    C = ds["stiffness"].values
    sig = np.einsum("ab,Lb->La", C, eps.reshape(len(eps), -1)).reshape(eps.shape)
    scale = np.abs(C).max()
    np.testing.assert_allclose(ds["mean_stress"].values, sig, atol=1e-9 * scale)
    f = ds["contact_force"].values
    np.testing.assert_allclose(
        np.einsum("ci,Lcj->Lij", p.branch_vectors, f) / p.volume, sig, atol=1e-9 * scale
    )
    H = ds["concentration"].values
    np.testing.assert_allclose(
        ds["cell_strain"].values.reshape(len(eps), p.n_particles, -1),
        np.einsum("nab,Lb->Lna", H, eps.reshape(len(eps), -1)),
        atol=1e-14,
    )
    assert np.std(ds["cell_strain"].values[0, :, 0, 0]) > 1e-7  # heterogeneous
    for key in ("iterations", "residual", "mean_concentration_error", "symmetric_space"):
        assert key in ds


@pytest.mark.parametrize("dim", [2, 3])
def test_rotating_the_packing_rotates_c(dim, p2, p3):
    p = p2 if dim == 2 else p3
    Q = rotation_matrix(dim, 0.4 if dim == 2 else [0.1, 0.7, -0.3])
    law = LinearContactLaw(1.0, 0.3)
    C = get_calculator("sc", law).compute(p, fields=False).stiffness
    Cr = get_calculator("sc", law).compute(p.rotated(Q), fields=False).stiffness
    np.testing.assert_allclose(Cr, rotate_stiffness(C, Q), atol=1e-9 * np.abs(C).max())


def test_below_local_and_uniform_here(p2):
    """A check on this packing: sc <= local (the volume average of the same cells, its
    Voigt bound) <= uniform on symmetric strains."""
    law = LinearContactLaw(1.0, 0.1)
    Cv = {
        m: full_to_voigt_stiffness(get_calculator(m, law).compute(p2, fields=False).stiffness)
        for m in ("uniform", "local", "sc")
    }
    assert np.linalg.eigvalsh(Cv["uniform"] - Cv["local"]).min() > 0
    assert np.linalg.eigvalsh(Cv["local"] - Cv["sc"]).min() > 0


def test_elliptical_cells_and_rotation_relaxation(p2):
    law = LinearContactLaw(1.0, 0.2)
    C0 = isotropic_stiffness(2, 2.0, 0.7)
    r = self_consistent([C0, 0 * C0], [0.85, 0.15], semi_axes=[3.0, 1.0])
    assert r.stiffness[0, 0] > r.stiffness[3, 3]  # holes along x weaken y more
    ds = get_calculator("sc", law, relax_rotation=True).compute(p2, fields=False).result
    assert float(ds["residual"]) < 1e-10


def test_self_consistent_defaults_have_one_home():
    """The solver's signature and both calculators that run the scheme read SC_DEFAULTS."""
    import inspect

    from granmod.calculators.cluster import ClusterCalculator
    from granmod.calculators.selfconsistent import (
        SC_DEFAULTS,
        SelfConsistentCalculator,
        self_consistent,
    )

    signature = inspect.signature(self_consistent).parameters
    assert {k: signature[k].default for k in SC_DEFAULTS} == dict(SC_DEFAULTS)
    for cls in (SelfConsistentCalculator, ClusterCalculator):
        assert {k: cls.default_parameters[k] for k in SC_DEFAULTS} == dict(SC_DEFAULTS)
    with pytest.raises(TypeError):
        SC_DEFAULTS["tol"] = 1.0  # type: ignore[index]
