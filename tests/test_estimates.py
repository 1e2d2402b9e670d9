"""Uniform-strain and local-fluctuation estimates (eqn 34): exact cases, bounds, fields."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from conftest import disk_network, sphere_network
from granmod.calculators import compute_moduli, get_calculator
from granmod.errors import ParameterError, PhysicalRangeWarning
from granmod.lattices import fcc, hexagonal, simple_cubic, square
from granmod.laws import LinearContactLaw
from granmod.results import VARIABLES, load_cases, summary
from granmod.tensors import (
    full_to_voigt_stiffness,
    rotate_stiffness,
    rotation_matrix,
    symmetric_projector,
)

KN, KS = 1.7, 0.45
METHODS = [("uniform", {}), ("local", {}), ("local", {"relax_rotation": True})]


def _voigt_expected(name: str):
    """Closed forms of the regular lattices (equal radii 1/2, touching, Kn = KN, Ks = KS)."""
    if name == "hexagonal":  # K = sqrt3/2 Kn, G = sqrt3/4 (Kn + Ks)
        K, G = np.sqrt(3) / 2 * KN, np.sqrt(3) / 4 * (KN + KS)
        return np.array([[K + G, K - G, 0], [K - G, K + G, 0], [0, 0, G]])
    if name == "square":  # C11 = Kn, C12 = 0, C66 = Ks/2
        return np.diag([KN, KN, KS / 2])
    if name == "simple_cubic":  # unit spacing: C11 = Kn, C44 = Ks/2
        return np.diag([KN] * 3 + [KS / 2] * 3)
    # fcc, 12 neighbours at unit distance, particle volume 1/sqrt2:
    # C11 = sqrt2 (Kn + Ks), C12 = sqrt2 (Kn - Ks)/2, C44 = sqrt2 (Kn + Ks)/2
    c11, c12, c44 = np.sqrt(2) * (KN + KS), np.sqrt(2) * (KN - KS) / 2, np.sqrt(2) * (KN + KS) / 2
    C = np.zeros((6, 6))
    C[:3, :3] = c12
    C[np.arange(3), np.arange(3)] = c11
    C[np.arange(3, 6), np.arange(3, 6)] = c44
    return C


LATTICES = {
    "hexagonal": lambda: hexagonal(2, 2),
    "square": lambda: square(2, 3),
    "simple_cubic": lambda: simple_cubic(2),
    "fcc": lambda: fcc(1),
}


@pytest.mark.parametrize("lattice", sorted(LATTICES))
@pytest.mark.parametrize(("method", "params"), METHODS)
def test_exact_on_regular_lattices(lattice, method, params):
    """Uniform strain is exact on the lattices; local = uniform there by symmetry."""
    p = LATTICES[lattice]()
    law = LinearContactLaw(KN, KS)
    calc = get_calculator(method, law, **params).compute(p)
    np.testing.assert_allclose(calc.stiffness_voigt, _voigt_expected(lattice), atol=1e-13)
    uni = get_calculator("uniform", law).compute(p, fields=False)
    if not params:  # translation only: the full tensors agree, antisymmetric part included
        np.testing.assert_allclose(calc.stiffness, uni.stiffness, atol=1e-13)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("ks", [0.0, 0.1, 1.0])
def test_uniform_above_local(dim, ks):
    """uniform >= local >= local with rotation >= 0, as quadratic forms (full space)."""
    p = disk_network(seed=7) if dim == 2 else sphere_network(seed=8)
    law = LinearContactLaw(1.0, ks)
    C = [get_calculator(m, law, **kw).compute(p, fields=False).stiffness for m, kw in METHODS]
    scale = np.abs(C[0]).max()
    for hi, lo in zip(C, [*C[1:], 0 * C[0]], strict=True):
        assert np.linalg.eigvalsh(hi - lo).min() > -1e-13 * scale
    Cv = [full_to_voigt_stiffness(c) for c in C]
    assert np.linalg.eigvalsh(Cv[0] - Cv[1]).min() > 1e-4 * scale  # strictly softer here


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize(("method", "params"), METHODS)
def test_rotating_the_packing_rotates_c(dim, method, params):
    p = disk_network(seed=9) if dim == 2 else sphere_network(seed=10)
    Q = rotation_matrix(dim, 1.1 if dim == 2 else [0.5, 0.2, -0.9])
    law = LinearContactLaw(1.0, 0.3)
    C = get_calculator(method, law, **params).compute(p, fields=False).stiffness
    Cr = get_calculator(method, law, **params).compute(p.rotated(Q), fields=False).stiffness
    np.testing.assert_allclose(Cr, rotate_stiffness(C, Q), atol=1e-13 * np.abs(C).max())


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize(("method", "params"), METHODS)
def test_fields(dim, method, params):
    """Dataset: cell strain = applied, mean stress = C eps = contact-sum stress, dims of
    VARIABLES, summary keys."""
    p = disk_network(seed=11) if dim == 2 else sphere_network(seed=12)
    ds = get_calculator(method, LinearContactLaw(1.0, 0.2), **params).compute(p).result
    names, eps = load_cases(dim)
    assert list(ds["load"].values) == names
    for v in ds.data_vars:
        if v in VARIABLES:
            assert ds[v].dims == VARIABLES[v][0]
    np.testing.assert_allclose(
        ds["cell_strain"].values, np.broadcast_to(eps[:, None], ds["cell_strain"].shape)
    )
    C = ds["stiffness"].values
    sig = np.einsum("ab,Lb->La", C, eps.reshape(len(names), -1)).reshape(eps.shape)
    np.testing.assert_allclose(ds["mean_stress"].values, sig, atol=1e-13 * np.abs(C).max())
    f = ds["contact_force"].values
    contact_mean = np.einsum("ci,Lcj->Lij", p.branch_vectors, f) / p.volume
    np.testing.assert_allclose(contact_mean, sig, atol=1e-13 * np.abs(C).max())
    assert ("rotation" in ds) == bool(params)
    s = summary(ds)
    assert s["method"] == method
    assert s["diagnostics"]["n_void_cells"] == int((p.contacts_per_particle == 0).sum())
    assert len(s["stiffness_voigt"]) == (3 if dim == 2 else 6)


def test_uniform_contacts_are_affine():
    """Uniform strain: every contact displacement is eps^T l."""
    p = disk_network(seed=13)
    ds = compute_moduli(p, "uniform", kn=1.0, ks_kn=0.5)
    eps = ds["applied_strain"].values
    np.testing.assert_allclose(
        ds["relative_displacement"].values,
        np.einsum("Lkj,ck->Lcj", eps, p.branch_vectors),
        atol=1e-15,
    )


@pytest.mark.parametrize("method", ["uniform", "local"])
def test_frictionless_and_out_of_range(method):
    """Ks = 0: finite, C = S C S; Ks/Kn > 1: finite and flagged."""
    p = disk_network(seed=14)
    C = compute_moduli(p, method, kn=1.0, ks_kn=0.0, fields=False)["stiffness"].values
    S = symmetric_projector(2)
    np.testing.assert_allclose(C, S @ C @ S, atol=1e-14)
    assert np.linalg.eigvalsh(full_to_voigt_stiffness(C)).min() > 0
    with pytest.warns(PhysicalRangeWarning):
        ds = compute_moduli(p, method, kn=1.0, ks_kn=3.0, fields=False)
    assert np.all(np.isfinite(ds["stiffness"].values))
    assert int(ds["outside_physical_range"]) == 1


def test_bad_parameters():
    with pytest.raises(ParameterError, match="cell_volume"):
        get_calculator("uniform", LinearContactLaw(1.0, 0.1), cell_volume="voronoi").compute(
            square()
        )
    with pytest.raises(ParameterError, match="unknown parameter"):
        get_calculator("uniform", LinearContactLaw(1.0, 0.1), relax_rotation=True)


def test_no_warning_in_physical_range():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        compute_moduli(hexagonal(), "local", kn=1.0, ks_kn=1.0)


@pytest.mark.parametrize("dim", [2, 3])
def test_laguerre_cell_volumes(dim):
    """Laguerre volumes sum to V; eqn 34 does not depend on them, the cell stresses and the
    self-consistent estimate do."""
    p = disk_network(seed=15, jitter=0.1, gap=0.2) if dim == 2 else sphere_network(seed=16)
    law = LinearContactLaw(1.0, 0.2)
    res = {}
    for cv in ("paper", "laguerre"):
        for m in ("local", "sc"):
            res[m, cv] = get_calculator(m, law, cell_volume=cv).compute(p).result
    v = res["local", "laguerre"]["cell_volume"].values
    assert v.sum() == pytest.approx(p.volume, rel=1e-12)
    assert not np.allclose(v, res["local", "paper"]["cell_volume"].values, rtol=1e-3)
    np.testing.assert_allclose(
        res["local", "laguerre"]["stiffness"].values,
        res["local", "paper"]["stiffness"].values,
        atol=1e-13,
    )
    assert float(res["sc", "laguerre"]["residual"]) < 1e-10
    diff = res["sc", "laguerre"]["stiffness"].values - res["sc", "paper"]["stiffness"].values
    assert np.abs(diff).max() > 1e-4 * np.abs(res["sc", "paper"]["stiffness"].values).max()


@pytest.mark.parametrize("lattice", sorted(LATTICES))
def test_every_method_equals_discrete_on_lattices(lattice):
    p = LATTICES[lattice]()
    law = LinearContactLaw(KN, KS)
    ref = get_calculator("discrete", law).compute(p, fields=False).stiffness_voigt
    for method in ("uniform", "local", "sc"):
        Cv = get_calculator(method, law).compute(p, fields=False).stiffness_voigt
        np.testing.assert_allclose(Cv, ref, atol=1e-10)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("ks", [0.0, 0.1])
def test_uniform_above_discrete(dim, ks):
    """The uniform-strain estimate bounds the exact (discrete) stiffness from above."""
    p = disk_network(seed=17, jitter=0.1, gap=0.2) if dim == 2 else sphere_network(seed=18)
    law = LinearContactLaw(1.0, ks)
    Cd = get_calculator("discrete", law).compute(p, fields=False).stiffness_voigt
    Cu = get_calculator("uniform", law).compute(p, fields=False).stiffness_voigt
    assert np.linalg.eigvalsh(Cu - Cd).min() > -1e-10 * np.abs(Cu).max()
