"""Cell tensors (eqns 18, 28): definition, symmetries, bounds, the singular-cell rule."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import disk_network, sphere_network
from estimates_helpers import reference_cell_tensors
from granmod.cells import (
    batched_inverse,
    batched_pinv_psd,
    cell_tensors,
    cell_volumes,
    contact_relative_displacements,
    particle_fluctuations,
)
from granmod.errors import ParameterError
from granmod.laws import LinearContactLaw
from granmod.network import contact_fields
from granmod.packing import Packing
from granmod.tensors import rotate_stiffness, rotation_matrix, symmetric_projector

RELAX = ("none", "translation", "rotation")


@pytest.fixture(scope="module")
def p2():
    return disk_network(seed=3)


@pytest.fixture(scope="module")
def p3():
    return sphere_network(seed=4)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("relax", RELAX)
@pytest.mark.parametrize("ks", [0.0, 0.35, 1.7])
def test_vectorised_equals_definition(p2, p3, dim, relax, ks):
    """The batched moments equal eqns 18/28 evaluated particle by particle."""
    p = p2 if dim == 2 else p3
    law = LinearContactLaw(2.0, ks)
    ct = cell_tensors(p, law, relax=relax)
    C, G = reference_cell_tensors(p, 2.0, ks, relax)
    scale = np.abs(C).max()
    np.testing.assert_allclose(ct.stiffness, C, atol=1e-13 * scale)
    np.testing.assert_allclose(ct.relaxation, G, atol=1e-12)


@pytest.mark.parametrize("relax", RELAX)
def test_symmetries_and_bounds(p2, p3, relax):
    """Major symmetry (29b), PSD, and 0 <= C^n <= first term (cell by cell). Eqn 29a,
    ``C_ijkl = C_ilkj``, holds for the first term of eqn 28 but not for the second (it
    couples different contacts through Gamma): checked as such."""
    for p in (p2, p3):
        d = p.dim
        ct = cell_tensors(p, LinearContactLaw(1.0, 0.4), relax=relax)
        C = ct.stiffness
        np.testing.assert_allclose(C, np.swapaxes(C, 1, 2), atol=1e-15)
        C4 = ct.affine_stiffness.reshape(-1, d, d, d, d)
        np.testing.assert_allclose(C4, np.swapaxes(C4, 2, 4), atol=1e-14)  # C_ijkl = C_ilkj
        Cf = C.reshape(-1, d, d, d, d)
        if relax != "none":
            assert np.abs(Cf - np.swapaxes(Cf, 2, 4)).max() > 1e-3 * np.abs(Cf).max()
        scale = np.abs(ct.affine_stiffness).max()
        assert np.linalg.eigvalsh(C).min() > -1e-13 * scale
        assert np.linalg.eigvalsh(ct.affine_stiffness - C).min() > -1e-13 * scale


def test_rotation_relaxation_softer(p2, p3):
    """Relaxing rotation too can only lower the cell energy."""
    for p in (p2, p3):
        law = LinearContactLaw(1.0, 0.4)
        Ct = cell_tensors(p, law, relax="translation").stiffness
        Cr = cell_tensors(p, law, relax="rotation").stiffness
        assert np.linalg.eigvalsh(Ct - Cr).min() > -1e-13 * np.abs(Ct).max()


@pytest.mark.parametrize("relax", ["translation", "rotation"])
def test_particle_equilibrium(p2, p3, relax):
    """With its own estimate (neighbours affine) every particle is in force equilibrium
    (eqn 15a); with relax="rotation" also in moment equilibrium (eqn 16)."""
    for p in (p2, p3):
        d = p.dim
        law = LinearContactLaw(1.0, 0.3)
        ct = cell_tensors(p, law, relax=relax)
        eps = np.random.default_rng(1).normal(size=(d, d))
        u, w = particle_fluctuations(ct, eps[None])
        l = p.branch_vectors
        K = law.tensors(p)
        a, b = p.contacts.T
        ra, rb = p.contact_arms

        def cross(x, y, d=d):
            return np.cross(x, y) if d == 3 else x[..., 0] * y[..., 1] - x[..., 1] * y[..., 0]

        def rot_disp(w_, r, d=d):  # w x r
            if d == 2:
                return w_[:, :1] * np.stack([-r[:, 1], r[:, 0]], 1)
            return np.cross(w_, r)

        # own estimate of each end: delta = eps^T l - u - w x r, neighbour affine
        force = np.zeros((p.n_particles, d))
        moment = np.zeros((p.n_particles, 1 if d == 2 else 3))
        for sgn, pi, r in ((1.0, a, ra), (-1.0, b, rb)):
            le = sgn * l
            de = le @ eps - u[0, pi]
            if w is not None:
                de = de - rot_disp(w[0, pi], r)
            f = np.einsum("cij,cj->ci", K, de)  # force on the particle from its neighbour
            np.add.at(force, pi, f)
            np.add.at(moment, pi, cross(r, f).reshape(len(f), -1))
        scale = np.abs(K).max() * np.abs(l).max() * np.abs(eps).max()
        assert np.abs(force).max() < 1e-12 * scale
        if relax == "rotation":
            assert np.abs(moment).max() < 1e-12 * scale * np.abs(l).max()


def test_frictionless_cells_are_symmetric(p2, p3):
    """Ks = 0: C^n vanishes on antisymmetric strains and gives symmetric stress."""
    for p in (p2, p3):
        S = symmetric_projector(p.dim)
        for relax in RELAX:
            C = cell_tensors(p, LinearContactLaw(1.0, 0.0), relax=relax).stiffness
            np.testing.assert_allclose(C, S @ C @ S, atol=1e-14 * np.abs(C).max())


@pytest.mark.parametrize("relax", ["translation", "rotation"])
def test_continuous_as_ks_vanishes(p2, relax):
    """C^n(Ks) -> C^n(0) linearly in Ks/Kn, down to 1e-12."""
    C0 = cell_tensors(p2, LinearContactLaw(1.0, 0.0), relax=relax).stiffness
    errs = []
    for r in (1e-4, 1e-8, 1e-12):
        C = cell_tensors(p2, LinearContactLaw(1.0, r), relax=relax).stiffness
        errs.append(np.abs(C - C0).max() / np.abs(C0).max())
    assert errs[0] < 1e-3
    assert errs[1] < 1e-7
    assert errs[2] < 1e-11


def _two_disks(extra=None):
    """Particle 0 with contacts given by ``extra`` (list of (angle, radius)); others apart."""
    pos, radii, con = [[5.0, 5.0]], [0.5], []
    for k, (ang, r) in enumerate(extra or []):
        dist = 0.5 + r
        pos.append([5 + dist * np.cos(ang), 5 + dist * np.sin(ang)])
        radii.append(r)
        con.append([0, k + 1])
    pos.append([1.0, 1.0])  # an isolated particle
    radii.append(0.5)
    return Packing(pos, radii, [10.0, 10.0], np.array(con).reshape(-1, 2))


@pytest.mark.parametrize("ks", [0.0, 0.3])
def test_singular_rule(ks):
    """Pseudo-inverse rule: no contact -> void cell, one contact -> C^n = 0 (free to
    follow), two parallel contacts with Ks = 0 -> singular but finite, = the Ks -> 0 limit."""
    law = LinearContactLaw(1.0, ks)
    p = _two_disks([(0.3, 0.5)])
    ct = cell_tensors(p, law)
    assert ct.void.tolist() == [False, False, True]
    np.testing.assert_allclose(ct.stiffness[[0, 1, 2]], 0.0, atol=1e-15)
    assert ct.n_void == 1
    p = _two_disks([(0.3, 0.5), (0.3 + np.pi, 0.4)])
    ct = cell_tensors(p, law)
    assert np.all(np.isfinite(ct.stiffness))
    assert bool(ct.singular[0]) == (ks == 0.0)
    if ks == 0.0:
        C_lim = cell_tensors(p, LinearContactLaw(1.0, 1e-13)).stiffness
        np.testing.assert_allclose(ct.stiffness, C_lim, atol=1e-11)
        # the pair carries the stretch along its line: C_nnnn = Kn |l|^2 / (2 V) x 1/2 ...
        n = np.array([np.cos(0.3), np.sin(0.3)])
        N = np.einsum("i,j,k,l->ijkl", n, n, n, n).reshape(4, 4)
        assert np.linalg.matrix_rank(ct.stiffness[0], tol=1e-10) == 1
        assert np.abs(ct.stiffness[0] - ct.stiffness[0][0, 0] / N[0, 0] * N).max() < 1e-12


@pytest.mark.parametrize("dim", [2, 3])
def test_rotating_the_packing_rotates_the_cells(p2, p3, dim):
    p = p2 if dim == 2 else p3
    Q = rotation_matrix(dim, 0.7 if dim == 2 else [0.3, -0.5, 0.8])
    law = LinearContactLaw(1.0, 0.25)
    for relax in RELAX:
        C = cell_tensors(p, law, relax=relax).stiffness
        Cr = cell_tensors(p.rotated(Q), law, relax=relax).stiffness
        expect = np.array([rotate_stiffness(c, Q) for c in C])
        np.testing.assert_allclose(Cr, expect, atol=1e-13 * np.abs(C).max())


def test_cell_volumes(p2, p3):
    for p in (p2, p3):
        v = cell_volumes(p)
        assert v.sum() == pytest.approx(p.volume, rel=1e-13)
        share = p.volume / p.particle_volumes.sum()  # 1 + e, the overlaps counted twice
        np.testing.assert_allclose(v / p.particle_volumes, share, rtol=1e-13)
    with pytest.raises(ParameterError, match="cell_volume"):
        cell_volumes(p2, "voronoi")  # type: ignore[arg-type]


def test_effective_tensor_independent_of_volumes(p2):
    """V^n C^n does not depend on V^n, so neither does eqn 34."""
    law = LinearContactLaw(1.0, 0.2)
    a = cell_tensors(p2, law).effective_stiffness
    v = np.random.default_rng(0).uniform(0.5, 2.0, p2.n_particles)
    b = cell_tensors(p2, law, volumes=v * p2.volume / v.sum()).effective_stiffness
    np.testing.assert_allclose(a, b, rtol=1e-12)


@pytest.mark.parametrize("relax", RELAX)
def test_contact_estimates_reproduce_cell_stress(p2, p3, relax):
    """The mean of the two cell estimates gives (1/V) sum_c l (x) f = <sigma^n> (eqns 27, 30),
    for heterogeneous cell strains too; the normal/tangential split recomposes delta."""
    for p in (p2, p3):
        d, n = p.dim, p.n_particles
        law = LinearContactLaw(1.0, 0.3)
        ct = cell_tensors(p, law, relax=relax)
        eps = np.random.default_rng(2).normal(size=(2, n, d, d))
        delta = contact_relative_displacements(p, ct, eps)
        fields = contact_fields(p.normals, ct.kn, ct.ks, delta)
        f = fields["contact_force"]
        mean_contacts = np.einsum("ci,Lcj->Lij", p.branch_vectors, f) / p.volume
        sig = np.einsum("nab,Lnb->Lna", ct.stiffness, eps.reshape(2, n, d * d))
        mean_cells = np.einsum("n,Lna->La", ct.volumes, sig).reshape(2, d, d) / p.volume
        np.testing.assert_allclose(
            mean_contacts, mean_cells, atol=1e-12 * np.abs(mean_cells).max()
        )
        np.testing.assert_allclose(f, np.einsum("cij,Lcj->Lci", law.tensors(p), delta), atol=1e-13)
        nrm = p.normals
        dn = fields["normal_displacement"]
        if d == 2:
            t = np.stack([-nrm[:, 1], nrm[:, 0]], 1)
            rec = dn[..., None] * nrm + fields["tangential_displacement"][..., None] * t
            np.testing.assert_allclose(rec, delta, atol=1e-13)
        else:
            tang = np.linalg.norm(delta - dn[..., None] * nrm, axis=-1)
            np.testing.assert_allclose(fields["tangential_displacement"], tang, atol=1e-14)


def test_batched_inverses():
    rng = np.random.default_rng(5)
    X = rng.normal(size=(50, 4, 4))
    A = X @ np.swapaxes(X, 1, 2) + 0.1 * np.eye(4)
    np.testing.assert_allclose(
        batched_inverse(A) @ A, np.broadcast_to(np.eye(4), A.shape), atol=1e-10
    )
    B = A.copy()
    v = rng.normal(size=(50, 4, 1))
    B[:10] = (v @ np.swapaxes(v, 1, 2))[:10]  # rank one
    B[10] = 0.0
    pinv, singular = batched_pinv_psd(B)
    np.testing.assert_allclose(pinv, np.linalg.pinv(B, rcond=1e-10, hermitian=True), atol=1e-8)
    assert singular.tolist() == [True] * 11 + [False] * 39


def test_bad_parameters(p2):
    law = LinearContactLaw(1.0, 0.2)
    with pytest.raises(ParameterError, match="relax"):
        cell_tensors(p2, law, relax="all")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="pinv_rtol"):
        cell_tensors(p2, law, pinv_rtol=2.0)
    with pytest.raises(ParameterError, match="volumes"):
        cell_tensors(p2, law, volumes=np.ones(3))
