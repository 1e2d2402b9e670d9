"""Walton's closed forms of the effective medium theory against the uniform-strain method."""

from __future__ import annotations

import numpy as np
import pytest

from granmod.calculators import compute_moduli
from granmod.errors import ParameterError
from granmod.generate import SizeDistribution, generate_packing
from granmod.lattices import fcc
from granmod.packing import Packing
from granmod.tensors import isotropic_stiffness, voigt_to_full
from granmod.walton import walton_moduli, walton_moduli_of_stiffness


def _compressed_fcc(strain):
    """FCC of unit spheres pressed affinely: every one of the 12 contacts overlaps by
    ``strain * D``."""
    p = fcc(3, radius=0.5)
    s = 1.0 - strain
    return Packing(p.positions * s, p.radii, p.cell * s, p.contacts, p.shifts,
                   gap_tolerance=0.01)  # fmt: skip


@pytest.mark.parametrize(("young", "poisson"), [(70e3, 0.2), (1e3, 0.0), (200e3, 0.45)])
def test_uniform_strain_of_compressed_fcc_meets_walton(young, poisson):
    """Identical contacts, every force equal: the isotropic part of the uniform-strain
    stiffness (the orientation average of its fabric, i.e. an isotropic fabric) is
    Walton's closed form at the packing's own pressure, to the O(delta/D) of |l| = D - delta
    that the closed form neglects."""
    strain = 1e-4
    p = _compressed_fcc(strain)
    ds = compute_moduli(p, "uniform", law="hertz-mindlin", young=young, poisson=poisson)
    P = ds.attrs["hertz_mean_stress"]
    phi = 1.0 / (1.0 + p.void_ratio)
    K, G = walton_moduli(3, p.coordination, phi, P, young, poisson)
    assert p.coordination == 12
    assert float(ds["bulk_modulus"]) == pytest.approx(K, rel=3 * strain)
    assert float(ds["shear_modulus"]) == pytest.approx(G, rel=3 * strain)
    # and G/K = 3 (5 - 4 nu) / (5 (2 - nu)) (Walton's rough spheres)
    ratio = 3 * (5 - 4 * poisson) / (5 * (2 - poisson))
    assert G / K == pytest.approx(ratio, rel=1e-12)


def test_walton_pressure_scaling_and_frictionless_ratio():
    K1, G1 = walton_moduli(3, 6.0, 0.64, 1e-4, 1.0, 0.3)
    K2, G2 = walton_moduli(3, 6.0, 0.64, 8e-4, 1.0, 0.3)
    assert K2 / K1 == pytest.approx(2.0, rel=1e-12)  # K ~ P^(1/3)
    assert G2 / G1 == pytest.approx(2.0, rel=1e-12)
    K0, G0 = walton_moduli(3, 6.0, 0.64, 1e-4, 1.0, 0.3, ks_kn=0.0)
    assert G0 / K0 == pytest.approx(0.6, rel=1e-12)
    assert K0 == pytest.approx(K1, rel=1e-12)
    K2d, G2d = walton_moduli(2, 4.0, 0.84, 1e-4, 1.0, 0.3, diameter=2.0, ks_kn=0.0)
    assert G2d / K2d == pytest.approx(0.5, rel=1e-12)
    with pytest.raises(ParameterError, match="phi must be a solid fraction"):
        walton_moduli(3, 6.0, 1.5, 1e-4, 1.0, 0.3)
    with pytest.raises(ParameterError, match="pressure must be positive"):
        walton_moduli(3, 6.0, 0.6, -1.0, 1.0, 0.3)


@pytest.mark.parametrize("dim", [2, 3])
def test_uniform_on_a_large_isotropic_packing_meets_walton_within_its_fabric(dim):
    """A large random packing of identical grains and one linear law: the isotropic part of
    the uniform-strain stiffness is the closed form (with the mean squared branch length as
    D^2), and the full tensor departs from the isotropic one by no more than the fabric's
    own anisotropy, measured as |<nnnn> - iso<nnnn>| / |iso<nnnn>| (+ the same of <nn>)."""
    n = 2000 if dim == 2 else 1500
    p = generate_packing(
        SizeDistribution.discrete({0.5: n}), void_ratio=0.25 if dim == 2 else 0.6,
        coordination=4.5 if dim == 2 else 6.5, dim=dim, seed=4,
    )  # fmt: skip
    kn, ks = 1.0, 0.5
    ds = compute_moduli(p, "uniform", kn=kn, ks_kn=ks, fields=False)
    l2 = float(np.mean(p.distances**2))
    D = np.sqrt(l2)
    # the solid fraction of the closed form counts grains of diameter D: N vol(D) / V
    vol = np.pi * D**2 / 4 if dim == 2 else np.pi * D**3 / 6
    phi = p.n_particles * vol / p.volume
    K, G = walton_moduli_of_stiffness(dim, p.coordination, phi, kn, ks, D)
    assert float(ds["bulk_modulus"]) == pytest.approx(K, rel=1e-10)
    assert float(ds["shear_modulus"]) == pytest.approx(G, rel=1e-10)
    # the anisotropic remainder, against the fabric's
    n_ = p.normals
    w = p.distances**2 / l2
    F4 = np.einsum("c,ci,cj,ck,cl->ijkl", w, n_, n_, n_, n_) / len(w)
    eye = np.eye(dim)
    iso4 = (np.einsum("ij,kl->ijkl", eye, eye) + np.einsum("ik,jl->ijkl", eye, eye)
            + np.einsum("il,jk->ijkl", eye, eye)) / (dim * (dim + 2))  # fmt: skip
    F2 = np.einsum("c,ci,cj->ij", w, n_, n_) / len(w)
    aniso = np.linalg.norm(F4 - iso4) / np.linalg.norm(iso4) + np.linalg.norm(
        F2 - eye / dim
    ) / np.linalg.norm(eye / dim)
    P = voigt_to_full(dim)
    C = ds["stiffness"].values
    Ciso = isotropic_stiffness(dim, K, G)
    gap = np.linalg.norm(P.T @ (C - Ciso) @ P) / np.linalg.norm(P.T @ Ciso @ P)
    assert aniso < 0.15  # a large packing is nearly isotropic ...
    assert gap <= aniso  # ... and the uniform strain is as isotropic as its fabric
