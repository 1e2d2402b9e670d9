"""Cluster estimate of order k: k = 0 is the local estimate, full clusters are discrete."""

from __future__ import annotations

import numpy as np
import pytest

from granmod.calculators import get_calculator
from granmod.calculators.cluster import (
    ClusterCalculator,
    cluster_cell_tensors,
    cluster_members,
)
from granmod.cells import cell_tensors
from granmod.errors import PackingError, ParameterError
from granmod.lattices import fcc, hexagonal, square
from granmod.laws import LinearContactLaw
from granmod.packing import Packing
from granmod.synthetic import lattice_network
from granmod.tensors import full_to_voigt_stiffness, rotate_stiffness, rotation_matrix

LAW = LinearContactLaw.from_ratio(1.0, 0.3)


@pytest.fixture(scope="module")
def net2():
    return lattice_network(200, 2, z=4.5, seed=1)


@pytest.fixture(scope="module")
def net3():
    return lattice_network(108, 3, z=6.5, seed=2)


@pytest.fixture(scope="module")
def discrete2(net2):
    return get_calculator("discrete", LAW).compute(net2).result


def rel(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("rotation", [True, False])
def test_order_zero_is_the_local_estimate(net2, net3, dim, rotation):
    """k = 0: the cluster is the particle itself; relax_rotation picks the local variant."""
    p = net2 if dim == 2 else net3
    cc = cluster_cell_tensors(p, LAW, 0, relax_rotation=rotation)
    ct = cell_tensors(p, LAW, relax="rotation" if rotation else "translation")
    scale = np.abs(ct.stiffness).max()
    assert np.abs(cc.stiffness - ct.stiffness).max() < 1e-13 * scale
    assert np.all(cc.cluster_sizes == 1)
    # the particle's own fluctuation is eqn 18's Gamma (and the rotation part) wherever it is
    # unique (singular cells: any null-space component is force-free)
    ok = ~ct.singular
    assert ok.sum() > 0.5 * p.n_particles
    dq = np.abs(cc.relaxation[ok] - ct.relaxation[ok]).max()
    assert dq < 1e-10 * np.abs(ct.relaxation).max()


def test_order_zero_matches_local_with_singular_cells():
    """Particles with one contact or none (z = 3.2): pseudo-inverse and tether agree."""
    p = lattice_network(300, 2, z=3.2, seed=4)
    counts = p.contacts_per_particle
    assert (counts <= 1).sum() > 5
    for rot in (True, False):
        cc = cluster_cell_tensors(p, LAW, 0, relax_rotation=rot)
        ct = cell_tensors(p, LAW, relax="rotation" if rot else "translation")
        assert np.abs(cc.stiffness - ct.stiffness).max() < 1e-9 * np.abs(ct.stiffness).max()
        assert np.all(cc.stiffness[counts <= 1] == pytest.approx(0.0, abs=1e-9))


@pytest.mark.parametrize("form", ["stress", "energy"])
def test_whole_network_cluster_is_discrete(net2, discrete2, form):
    """Once every cluster is the whole (connected) network, the estimate is exact."""
    cc = cluster_cell_tensors(net2, LAW, 40, form=form)
    assert cc.cluster_sizes.min() == net2.n_particles
    C = cc.effective_stiffness
    assert rel(C, discrete2["stiffness"].values) < 1e-12
    if form == "stress":  # and so is every cell stress (eqn 27 of the discrete solution)
        e = np.zeros(4)
        e[3] = 1.0
        sig = np.einsum("nab,b->na", cc.stiffness, e).reshape(-1, 2, 2)
        sd = discrete2["cell_stress"].sel(load="yy").values
        assert np.abs(sig - sd).max() < 1e-12 * np.abs(sd).max()


def test_whole_network_cluster_is_discrete_3d(net3):
    d = get_calculator("discrete", LAW).compute(net3, fields=False).result
    cc = cluster_cell_tensors(net3, LAW, 40)
    assert cc.cluster_sizes.min() == net3.n_particles
    assert rel(cc.effective_stiffness, d["stiffness"].values) < 1e-11


@pytest.mark.parametrize("form", ["stress", "energy"])
def test_error_decreases_monotonically_with_k(net2, discrete2, form):
    Cd = discrete2["stiffness_voigt"].values
    uni = get_calculator("uniform", LAW).compute(net2, fields=False).result
    errs = [rel(full_to_voigt_stiffness(cluster_cell_tensors(net2, LAW, k, form=form)
                                        .effective_stiffness), Cd) for k in range(6)]  # fmt: skip
    assert rel(uni["stiffness_voigt"].values, Cd) > errs[0]
    assert np.all(np.diff(errs) < 0), errs
    assert errs[3] < 0.5 * errs[0]


@pytest.mark.parametrize("k", [1, 2])
def test_lattices_exact(k):
    """Hexagonal and square lattices: every method equals the analytic moduli."""
    kn, ks = 2.0, 0.7
    law = LinearContactLaw(kn, ks)
    C = ClusterCalculator(law, k=k).compute(hexagonal(3, 2), fields=False).result
    assert float(C["bulk_modulus"]) == pytest.approx(np.sqrt(3) / 2 * kn, rel=1e-12)
    assert float(C["shear_modulus"]) == pytest.approx(np.sqrt(3) / 4 * (kn + ks), rel=1e-12)
    Cs = ClusterCalculator(law, k=k).compute(square(3, 3), fields=False).stiffness_voigt
    assert Cs == pytest.approx(np.diag([kn, kn, ks / 2]), abs=1e-12)


def test_fcc_exact():
    law = LinearContactLaw(1.0, 0.4)
    u = get_calculator("uniform", law).compute(fcc(1), fields=False).stiffness_voigt
    c = ClusterCalculator(law, k=1).compute(fcc(1), fields=False).stiffness_voigt
    assert c == pytest.approx(u, abs=1e-12)


def test_energy_form_is_symmetric_psd_stress_form_is_not(net2):
    ce = cluster_cell_tensors(net2, LAW, 2, form="energy").stiffness
    assert np.abs(ce - np.swapaxes(ce, 1, 2)).max() < 1e-14 * np.abs(ce).max()
    assert np.linalg.eigvalsh(ce).min() > -1e-12 * np.abs(ce).max()
    cs = cluster_cell_tensors(net2, LAW, 2, form="stress").stiffness
    assert np.abs(cs - np.swapaxes(cs, 1, 2)).max() > 1e-3 * np.abs(cs).max()


def test_chunking_does_not_change_the_result(net2):
    a = cluster_cell_tensors(net2, LAW, 2)
    b = cluster_cell_tensors(net2, LAW, 2, chunk_bytes=1)  # one cluster per chunk
    assert np.abs(a.stiffness - b.stiffness).max() < 1e-13 * np.abs(a.stiffness).max()


def test_rotating_the_packing_rotates_c(net2):
    Q = rotation_matrix(2, 0.37)
    C = cluster_cell_tensors(net2, LAW, 1).effective_stiffness
    Cr = cluster_cell_tensors(net2.rotated(Q), LAW, 1).effective_stiffness
    assert np.abs(Cr - rotate_stiffness(C, Q)).max() < 1e-12 * np.abs(C).max()


def test_cluster_members_hops():
    p = square(5, 5)  # each particle: 4 neighbours; k hops = a diamond of 2k(k+1)+1
    for k, size in ((0, 1), (1, 5), (2, 13)):
        assert np.all(np.diff(cluster_members(p, k).indptr) == size)
    with pytest.raises(ParameterError, match="k must be"):
        cluster_members(p, -1)


def test_own_image_contacts_single_particle_cell():
    """One disk bonded to its own images: the cluster is the particle; square result."""
    p = Packing([[0.5, 0.5]], [0.5], [1.0, 1.0], [[0, 0], [0, 0]], [[1, 0], [0, 1]])
    law = LinearContactLaw(1.0, 0.5)
    for k in (0, 3):
        Cv = ClusterCalculator(law, k=k).compute(p, fields=False).stiffness_voigt
        assert Cv == pytest.approx(np.diag([1.0, 1.0, 0.25]), abs=1e-12)


def test_calculator_fields_consistent(net2):
    calc = ClusterCalculator(LAW, k=2).compute(net2)
    ds = calc.result
    C = ds["stiffness"].values
    eps = ds["applied_strain"].values.reshape(-1, 4)
    # eqn 30: the volume average of the cell stresses is C eps
    assert ds["mean_stress"].values.reshape(-1, 4) == pytest.approx(
        eps @ C.T, abs=1e-12 * np.abs(C).max()
    )
    assert int(ds["cluster_order"]) == 2
    assert float(ds["cluster_residual"]) < 1e-12
    # contact forces K delta with delta the mean of the two cluster estimates: their
    # stress (1/V) sum l f is close to the mean stress, not equal (different estimates)
    f = ds["contact_force"].sel(load="yy").values
    sig = np.einsum("ci,cj->ij", net2.branch_vectors, f) / net2.volume
    assert sig == pytest.approx(ds["mean_stress"].sel(load="yy").values, abs=0.2)


def test_self_consistent_over_cluster_cells(net2, discrete2):
    """Eqn 56 over the cluster cells converges; <H> = I; between discrete and uniform."""
    ds = ClusterCalculator(LAW, k=1, average="self_consistent").compute(net2).result
    assert float(ds["residual"]) < 1e-10
    assert float(ds["mean_concentration_error"]) < 1e-8
    H = ds["concentration"].values
    w = ds["cell_volume"].values / ds["cell_volume"].values.sum()
    assert np.einsum("n,nab->ab", w, H) == pytest.approx(np.eye(4), abs=1e-8)
    b = float(ds["bulk_modulus"])
    bd = float(discrete2["bulk_modulus"])
    bu = float(get_calculator("uniform", LAW).compute(net2, fields=False).result["bulk_modulus"])
    assert 0.5 * bd < b < bu


def test_bad_parameters(net2):
    with pytest.raises(ParameterError, match="form"):
        cluster_cell_tensors(net2, LAW, 1, form="gram")
    with pytest.raises(ParameterError, match="tether"):
        cluster_cell_tensors(net2, LAW, 1, tether=0.0)
    with pytest.raises(ParameterError, match="average"):
        ClusterCalculator(LAW, average="median").compute(net2)
    with pytest.raises(ParameterError, match="unknown parameter"):
        ClusterCalculator(LAW, order=2)
    lone = Packing([[0.5, 0.5]], [0.2], [1.0, 1.0])
    with pytest.raises(PackingError, match="no contacts"):
        ClusterCalculator(LAW).compute(lone)


def test_self_consistent_order_zero_is_sc_with_rotations(net2):
    law = LinearContactLaw.from_ratio(1.0, 0.1)
    a = ClusterCalculator(law, k=0, average="self_consistent").compute(net2, fields=False)
    b = get_calculator("sc", law, relax_rotation=True).compute(net2, fields=False)
    assert rel(a.stiffness, b.stiffness) < 1e-9


def test_self_consistent_needs_the_energy_form(net2):
    with pytest.raises(ParameterError, match="form='energy'"):
        ClusterCalculator(LAW, average="self_consistent", form="stress").compute(net2)
