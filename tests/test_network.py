"""The contact network: kinematics against their definitions, rigid motions, assembly."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from granmod import solvers
from granmod.lattices import hexagonal, square
from granmod.laws import contact_stiffness_tensors
from granmod.network import ContactNetwork, affine_relative_displacements
from test_discrete import random_packing


def network(dim: int, seed: int = 0, rotations: bool = True) -> ContactNetwork:
    n_side = 6 if dim == 2 else 8
    return ContactNetwork.from_packing(
        random_packing(seed=seed, dim=dim, n_side=n_side), rotations=rotations
    )


def cross(w: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``w x v`` for 2D (scalar w, in-plane v) or 3D vectors, batched over rows."""
    if v.shape[-1] == 2:
        return w[..., 0:1] * np.stack([-v[..., 1], v[..., 0]], axis=-1)
    return np.cross(w, v)


@pytest.mark.parametrize("dim", [2, 3])
def test_arm_maps_are_translation_plus_rotation_at_the_contact_point(dim):
    packing = random_packing(seed=1, dim=dim, n_side=6 if dim == 2 else 8)
    net = ContactNetwork.from_packing(packing, rotations=True)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(net.n_particles, net.dofs_per_particle))
    a, b = net.tail, net.head
    omega = x[:, dim:] / packing.radii[:, None]  # theta = R omega
    ra, rb = packing.contact_arms
    expected_a = x[a, :dim] + cross(omega[a], ra)
    expected_b = x[b, :dim] + cross(omega[b], rb)
    Sa, Sb = net.arm_maps()
    np.testing.assert_allclose(np.einsum("cip,cp->ci", Sa, x[a]), expected_a, atol=1e-12)
    np.testing.assert_allclose(np.einsum("cip,cp->ci", Sb, x[b]), expected_b, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
@settings(max_examples=20, deadline=None)
@given(data=st.data())
def test_rigid_motions_do_not_stretch_any_contact(dim, data):
    net = network(dim, seed=2)
    r = net.rotation_dim
    t = np.array(data.draw(st.lists(st.floats(-1, 1), min_size=dim, max_size=dim)))
    w = np.array(data.draw(st.lists(st.floats(-1, 1), min_size=r, max_size=r)))
    radius_sum = net.radius_sum
    # a rigid rotation: mean gradient eps_kj l_k = (w x l)_j, every particle turned by w
    W = np.stack([cross(w[None], e[None])[0] for e in np.eye(dim)])  # W[k] = w x e_k
    affine = affine_relative_displacements(net.branch, W[None])[0]
    # theta = R w: with unit radii sums split evenly it is enough that theta_a + theta_b
    # = (R_a + R_b) w; take theta_n = w R_n by giving each end half the radius sum
    x = np.zeros((net.n_particles, net.dofs_per_particle))
    x[:, :dim] = t  # plus a uniform translation
    radii = np.zeros(net.n_particles)
    np.add.at(radii, net.tail, 0.5 * radius_sum)
    np.add.at(radii, net.head, 0.5 * radius_sum)
    count = np.bincount(np.concatenate([net.tail, net.head]), minlength=net.n_particles)
    radii = radii / np.maximum(count, 1)
    x[:, dim:] = radii[:, None] * w
    net_r = ContactNetwork(
        net.n_particles, net.tail, net.head, net.branch,
        radii[net.tail] + radii[net.head], net.shifts, True,
    )  # fmt: skip
    delta = net_r.relative_displacements(x[:, :, None], affine[:, :, None])[:, :, 0]
    assert np.abs(delta).max() <= 1e-12 * max(1.0, np.abs(affine).max())


@pytest.mark.parametrize("dim", [2, 3])
def test_affine_map_is_the_transposed_gradient_times_the_branch(dim):
    net = network(dim)
    rng = np.random.default_rng(1)
    eps = rng.normal(size=(dim, dim))
    got = net.affine_map() @ eps.ravel()
    np.testing.assert_allclose(got, net.branch @ eps, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("rotations", [True, False])
def test_assembled_energy_is_the_sum_of_contact_energies(dim, rotations):
    net = network(dim, rotations=rotations)
    rng = np.random.default_rng(2)
    kn = rng.uniform(0.5, 2, net.n_contacts)
    K = contact_stiffness_tensors(net.normals, kn, 0.3)
    x = rng.normal(size=(net.n_particles, net.dofs_per_particle, 1))
    zero = np.zeros((net.n_contacts, dim, 1))
    delta = net.relative_displacements(x, zero)[:, :, 0]
    energy = 0.5 * np.einsum("ci,cij,cj->", delta, K, delta)
    every = np.ones(net.n_particles, bool)
    upper, dof = net.assemble_upper(K, every, every)
    full = solvers.full_from_upper(upper)
    v = np.zeros(upper.shape[0])
    v[dof.ravel()] = x[:, :, 0].ravel()
    assert 0.5 * v @ (full @ v) == pytest.approx(energy, rel=1e-12)
    # the per-particle blocks hold the same matrix
    pb = net.particle_blocks(K)
    n, p = net.n_particles, net.dofs_per_particle
    dense = np.zeros((n * p, n * p))
    for i in range(n):
        dense[i * p : (i + 1) * p, i * p : (i + 1) * p] = pb.diag[i]
    for blk, lo, hi in zip(pb.pair, pb.pair_lo, pb.pair_hi, strict=True):
        dense[lo * p : (lo + 1) * p, hi * p : (hi + 1) * p] += blk
        dense[hi * p : (hi + 1) * p, lo * p : (lo + 1) * p] += blk.T
    perm = dof.ravel()
    np.testing.assert_allclose(dense, full.toarray()[np.ix_(perm, perm)], atol=1e-12)
    # and so do the diagonal blocks summed from the contacts' end blocks alone
    np.testing.assert_allclose(net.diagonal_blocks(K), pb.diag, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "net",
    [
        network(2),
        network(3),
        network(3, rotations=False),
        # one disk bonded to its own images, and a two-disk hexagonal cell (both kinds of bond)
        ContactNetwork.from_packing(square(1, 1), rotations=True),
        ContactNetwork.from_packing(hexagonal(1, 1), rotations=True),
    ],
    ids=["2d", "3d", "3d-no-rotations", "own-image", "hexagonal"],
)
def test_every_route_to_the_diagonal_blocks_gives_the_assembled_ones(net):
    """From the element blocks (cluster, assembly), from the end blocks alone (krylov) and
    as W^T W of the energy operator: the diagonal blocks of the matrix."""
    rng = np.random.default_rng(3)
    kn, ks = rng.uniform(0.5, 2, net.n_contacts), rng.uniform(0.1, 1, net.n_contacts)
    K = contact_stiffness_tensors(net.normals, kn, ks)
    root = contact_stiffness_tensors(net.normals, np.sqrt(kn), np.sqrt(ks))
    every = np.ones(net.n_particles, bool)
    upper, dof = net.assemble_upper(K, every, every)
    full = solvers.full_from_upper(upper).toarray()
    assembled = np.stack([full[np.ix_(d, d)] for d in dof])
    np.testing.assert_allclose(net.particle_blocks(K).diag, assembled, atol=1e-12)
    np.testing.assert_allclose(net.diagonal_blocks(K), assembled, atol=1e-12)
    W = net.energy_operator(root, dof)
    gram = (W.T @ W).toarray()
    np.testing.assert_allclose(np.stack([gram[np.ix_(d, d)] for d in dof]), assembled, atol=1e-12)
    iu, ju = np.triu_indices(net.dofs_per_particle)
    np.testing.assert_allclose(net.particle_blocks_upper(K)[0], assembled[:, iu, ju], atol=1e-12)


def test_summed_diagonal_names_a_mismatched_own_image_count():
    net = ContactNetwork.from_packing(square(1, 1), rotations=True)
    p = net.dofs_per_particle
    blocks = np.zeros((net.n_contacts, p, p))
    with pytest.raises(ValueError, match="own_cross: 0 blocks for 2 bonds"):
        net.summed_diagonal(blocks, blocks, np.zeros((0, p, p)))


def test_affine_forces_are_minus_the_gradient_of_the_affine_energy():
    net = network(2)
    K = contact_stiffness_tensors(net.normals, 1.0, 0.4)
    every = np.ones(net.n_particles, bool)
    upper, dof = net.assemble_upper(K, every, every)
    rhs = net.scatter(dof, *net.affine_forces(K))
    # energy(x) = 1/2 |affine + S x|_K: its gradient at x = 0 is -rhs
    A = net.affine_map()
    rng = np.random.default_rng(3)
    h = 1e-6 * rng.normal(size=(net.n_particles, net.dofs_per_particle))
    hv = np.zeros(upper.shape[0])
    hv[dof.ravel()] = h.ravel()
    for q in range(A.shape[-1]):
        aff = A[:, :, q : q + 1]
        e = [
            0.5 * np.einsum("ci,cij,cj->", d, K, d)
            for d in (net.relative_displacements(s * h[:, :, None], aff)[:, :, 0] for s in (1, -1))
        ]
        assert (e[0] - e[1]) / 2 == pytest.approx(-rhs[:, q] @ hv, rel=1e-6, abs=1e-16)


def test_dof_numbering_skips_held_components_and_gather_inverts_it():
    net = network(2)
    has_t = np.ones(net.n_particles, bool)
    has_t[0] = False
    has_r = np.zeros(net.n_particles, bool)
    has_r[::2] = True
    dof = net.dof_numbering(has_t, has_r)
    valid = dof[dof >= 0]
    assert np.array_equal(np.sort(valid), np.arange(valid.size))
    assert np.all(dof[0, :2] == -1)
    assert np.all(dof[1::2, 2] == -1)
    x = np.arange(valid.size, dtype=float)[:, None]
    back = net.gather(dof, x, (1,))
    assert np.array_equal(back[dof >= 0][:, 0], x[dof[dof >= 0], 0])
    assert np.all(back[dof < 0] == 0)


@settings(max_examples=40, deadline=None)
@given(
    st.integers(min_value=1, max_value=30),
    st.sampled_from([2, 3]),
    st.integers(min_value=0, max_value=2**32 - 1),
)
def test_any_particle_order_numbers_each_particle_consecutively(n, dim, seed):
    """dof_numbering in any order: unknowns 0..ndof-1, each particle's consecutive
    (translations, then rotations), particles in the order given; numbering_order gives
    that order back (up to particles without unknowns) and the same numbering."""
    rng = np.random.default_rng(seed)
    net = ContactNetwork(
        n, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, dim)), np.zeros(0),
        np.zeros((0, dim), np.int64), True,
    )  # fmt: skip
    has_t, has_r = rng.random(n) < 0.8, rng.random(n) < 0.6
    order = rng.permutation(n)
    dof = net.dof_numbering(has_t, has_r, order)
    valid = dof[dof >= 0]
    assert np.array_equal(np.sort(valid), np.arange(valid.size))
    per = [row[row >= 0] for row in dof[order]]
    assert np.array_equal(np.concatenate(per), np.arange(valid.size))  # in order, consecutive
    again = net.numbering_order(dof)
    assert np.array_equal(net.dof_numbering(has_t, has_r, again), dof)
    carrying = order[(dof[order] >= 0).any(axis=1)]
    assert np.array_equal(again[: carrying.size], carrying)
    by_index = net.dof_numbering(has_t, has_r)
    assert np.array_equal(by_index, net.dof_numbering(has_t, has_r, np.arange(n)))


@pytest.mark.parametrize("dim", [2, 3])
def test_locality_order_is_a_permutation_that_narrows_the_matrix(dim):
    """Reverse Cuthill-McKee of the contact graph: every particle once, and the stiffness
    on the unknowns numbered in it has a smaller bandwidth than in index order (the particles
    of random_packing are numbered in random order)."""
    net = network(dim)
    order = net.locality_order()
    assert np.array_equal(np.sort(order), np.arange(net.n_particles))
    K = contact_stiffness_tensors(net.normals, 1.0, 0.5)
    every = np.ones(net.n_particles, bool)

    def bandwidth(upper: sp.csr_matrix) -> int:
        coo = upper.tocoo()
        return int(np.abs(coo.col - coo.row).max())

    by_index, _ = net.assemble_upper(K, every, every)
    by_locality, dof = net.assemble_upper(K, every, every, order)
    assert bandwidth(by_locality) < bandwidth(by_index)
    # the same matrix, renumbered
    ref, dof0 = net.assemble_upper(K, every, every)
    full, full0 = solvers.full_from_upper(by_locality), solvers.full_from_upper(ref)
    perm = np.empty(dof.size, np.int64)
    perm[dof0.ravel()] = dof.ravel()
    np.testing.assert_allclose(full.toarray()[np.ix_(perm, perm)], full0.toarray(), atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_gram_product_with_sorted_rows_is_w_transpose_w(dim):
    from granmod.iterative import GramProduct, rows_by_first_column

    net = network(dim)
    rng = np.random.default_rng(5)
    every = np.ones(net.n_particles, bool)
    held = every.copy()
    held[0] = False  # one particle's translations held: rows with fewer entries
    dof = net.dof_numbering(held, every, net.locality_order())
    root = contact_stiffness_tensors(net.normals, rng.uniform(0.5, 2, net.n_contacts), 0.7)
    W = net.energy_operator(root, dof)
    order = rows_by_first_column(W)
    assert np.array_equal(np.sort(order), np.arange(W.shape[0]))
    smallest = np.array([W.indices[W.indptr[r] : W.indptr[r + 1]].min() for r in order])
    assert np.all(np.diff(smallest) >= 0)
    P = rng.normal(size=(W.shape[1], 4))
    np.testing.assert_allclose(GramProduct(W)(P), W.T @ (W @ P), rtol=1e-13, atol=1e-12)


def test_subset_keeps_the_selected_contacts():
    net = network(3)
    sel = np.arange(0, net.n_contacts, 3)
    sub = net.subset(sel)
    assert sub.n_contacts == sel.size
    np.testing.assert_array_equal(sub.branch, net.branch[sel])
    np.testing.assert_array_equal(sub.arm_maps()[0], net.arm_maps()[0][sel])
    assert sp.issparse(sub.assemble_upper(
        contact_stiffness_tensors(sub.normals, 1.0, 0.5),
        np.ones(sub.n_particles, bool), np.ones(sub.n_particles, bool),
    )[0])  # fmt: skip


@pytest.mark.parametrize("shape", [(1, 1), (1, 3)])
def test_diagonal_blocks_with_bonds_to_own_images(shape):
    """A one-particle-wide lattice bonds particles to their own images: the diagonal blocks
    hold the cross terms of those bonds, as the assembled matrix does."""
    from granmod.iterative import diagonal_blocks_of
    from granmod.lattices import hexagonal

    net = ContactNetwork.from_packing(hexagonal(*shape), rotations=True)
    assert (net.tail == net.head).any()
    kn, ks = np.linspace(0.5, 2.0, net.n_contacts), 0.4
    every = np.ones(net.n_particles, bool)
    upper, dof = net.assemble_upper(contact_stiffness_tensors(net.normals, kn, ks), every, every)
    expected = diagonal_blocks_of(solvers.full_from_upper(upper), dof)
    K = contact_stiffness_tensors(net.normals, kn, ks)
    np.testing.assert_allclose(net.diagonal_blocks(K), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_energy_operator_with_held_components_is_the_end_maps(dim):
    """W equals the contacts' end maps (from the arm maps) placed on the unknowns; a held
    component (translations of one particle, rotations of another) is an explicit zero in
    column 0, and every part of energy_operators shares one pattern."""
    net = network(dim)
    rng = np.random.default_rng(8)
    every = np.ones(net.n_particles, bool)
    has_t, has_r = every.copy(), every.copy()
    has_t[0], has_r[1] = False, False
    dof = net.dof_numbering(has_t, has_r, net.locality_order())
    root = contact_stiffness_tensors(net.normals, rng.uniform(0.5, 2, net.n_contacts), 0.3)
    W = net.energy_operator(root, dof)
    Sa, Sb = net.arm_maps()
    Wa, Wb = -(root @ Sa), root @ Sb  # W x = K^1/2 (S_b x_b - S_a x_a)
    np.testing.assert_allclose(np.concatenate(net.end_maps(root), axis=2),
                               np.concatenate([Wa, Wb], axis=2), rtol=0, atol=1e-14)  # fmt: skip
    d = net.dim
    expected = np.zeros(W.shape)
    for c in range(net.n_contacts):  # a reference, contact by contact
        for end, block in ((net.tail[c], Wa[c]), (net.head[c], Wb[c])):
            for k, col in enumerate(dof[end]):
                if col >= 0:
                    expected[c * d : (c + 1) * d, col] += block[:, k]
    np.testing.assert_allclose(W.toarray(), expected, rtol=0, atol=1e-14)
    assert np.all(np.diff(W.indptr) == 2 * dof.shape[1])
    held = (np.concatenate([dof[net.tail], dof[net.head]], axis=1) < 0).any()
    assert held
    other = net.energy_operators([root, 2.0 * root], dof)
    assert other[0].indices is other[1].indices
    np.testing.assert_allclose(other[1].toarray(), 2.0 * expected, rtol=0, atol=1e-14)


@settings(max_examples=60, deadline=None)
@given(st.integers(min_value=1, max_value=400), st.integers(min_value=0, max_value=2**31 - 1))
def test_path_sums_compiled_equal_the_pointer_doubling(n, seed):
    """The image of every node of a random forest (steps summed from its root): the
    compiled pass in breadth-first order (here from any size) equals the numpy twin's
    pointer doubling to the bit, and both equal the sums taken by walking up each path."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order

    from granmod import _trees
    from granmod._trees import _path_sums_np, path_sums

    rng = np.random.default_rng(seed)
    # a random forest: node v > 0 hangs from a random earlier node, or is a root
    parent = np.array(
        [v if v == 0 or rng.random() < 0.1 else rng.integers(0, v) for v in range(n)]
    )
    perm = rng.permutation(n)  # relabelled, so that parents are not always the smaller index
    inv = np.argsort(perm)
    parent = inv[parent[perm]]
    step = rng.integers(-2, 3, size=(n, 2))
    step[parent == np.arange(n)] = 0
    # breadth-first order from a virtual root joined to every root, as the reduction does
    roots = np.flatnonzero(parent == np.arange(n))
    child = np.flatnonzero(parent != np.arange(n))
    rows = np.concatenate([parent[child], np.full(roots.size, n)])
    cols = np.concatenate([child, roots])
    graph = coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n + 1, n + 1)).tocsr()
    order, _ = breadth_first_order(graph, n, directed=True, return_predecessors=True)
    order = order[order < n]
    minimum = _trees.COMPILED_MIN_NODES
    try:
        _trees.COMPILED_MIN_NODES = 0
        got = path_sums(order, parent, step)
    finally:
        _trees.COMPILED_MIN_NODES = minimum
    np.testing.assert_array_equal(got, _path_sums_np(order, parent, step))
    for v in rng.choice(n, size=min(n, 10), replace=False):
        total, u = np.zeros(2, np.int64), v
        while parent[u] != u:
            total, u = total + step[u], parent[u]
        np.testing.assert_array_equal(got[v], total)
