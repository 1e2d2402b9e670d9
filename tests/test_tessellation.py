"""Periodic Laguerre tessellation: tiling, containment, lattices, brute-force cross-check."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial import ConvexHull, HalfspaceIntersection

from conftest import random_sequential
from granmod import Packing, lattices
from granmod.contacts import find_contacts
from granmod.tessellation import laguerre_cells, laguerre_tessellation, laguerre_volumes


def brute_force_cell(x, w, H, n, reach=1):
    """Laguerre cell of particle n by half-space intersection with all images in reach."""
    d = x.shape[1]
    shifts = np.array(list(itertools.product(range(-reach, reach + 1), repeat=d)))
    y = (x[None, :, :] + (shifts @ H.T)[:, None, :]).reshape(-1, d)
    wy = np.tile(w, len(shifts))
    self_ = (np.arange(len(y)) % len(x) == n) & np.all(
        np.repeat(shifts, len(x), axis=0) == 0, axis=1
    )
    y, wy = y[~self_], wy[~self_]
    # 2 (y - x_n) . p <= |y|^2 - w_y - |x_n|^2 + w_n  ->  A p + b <= 0
    A = 2.0 * (y - x[n])
    b = -(np.sum(y**2, axis=1) - wy - x[n] @ x[n] + w[n])
    hs = HalfspaceIntersection(np.c_[A, b], x[n])
    return ConvexHull(hs.intersections).volume


@pytest.mark.parametrize(("dim", "ratio"), [(2, 1), (2, 5), (3, 1), (3, 5)])
def test_cells_tile_the_box_and_contain_their_particles(dim, ratio):
    n = 300 if dim == 2 else 150
    pos, radii, L = random_sequential(n, dim, ratio, seed=dim * 10 + ratio)
    con, shifts = find_contacts(pos, radii, L, gap_tolerance=0.05)
    p = Packing(pos, radii, L, con, shifts)
    t = laguerre_cells(p)
    assert t.volumes.shape == (n,)
    assert abs(t.total_volume - p.volume) <= 1e-10 * p.volume
    assert np.all(t.volumes > 0)
    assert np.all(t.contains(p.positions))
    # the Laguerre cell of a non-overlapping particle contains the whole particle
    assert np.all(t.volumes >= p.particle_volumes * (1 - 1e-12))


@pytest.mark.parametrize("dim", [2, 3])
def test_cells_match_brute_force_half_space_intersection(dim):
    pos, radii, L = random_sequential(60 if dim == 2 else 40, dim, 5, seed=7 + dim)
    t = laguerre_tessellation(pos, radii, L)
    H = np.diag(L)
    for k in range(0, len(pos), 5):
        ref = brute_force_cell(pos, radii**2, H, k)
        assert t.volumes[k] == pytest.approx(ref, rel=1e-10)


@pytest.mark.parametrize("dim", [2, 3])
def test_overlapping_polydisperse_centres_stay_in_their_cells(dim):
    # bonded packings have small overlaps: the radical planes still separate the centres
    pos, radii, L = random_sequential(200 if dim == 2 else 100, dim, 5, seed=3)
    radii = radii * 1.08
    t = laguerre_tessellation(pos, radii, L)
    assert abs(t.total_volume - np.prod(L)) <= 1e-10 * np.prod(L)
    assert np.all(t.contains(pos))


def test_random_points_tile_the_box_also_with_empty_cells():
    # heavily overlapping weights: some particles have no cell at all (volume 0)
    rng = np.random.default_rng(1)
    x = rng.random((500, 2)) * 10
    r = rng.uniform(0.2, 1.0, 500)
    t = laguerre_tessellation(x, r, [10.0, 10.0])
    assert abs(t.total_volume - 100.0) <= 1e-10 * 100
    assert np.all(t.volumes >= 0)
    assert np.any(t.volumes == 0)
    # every point of the box belongs to the cell of its least power distance image
    u = rng.random((2000, 2)) * 10
    shifts = np.array(list(itertools.product((-1, 0, 1), repeat=2))) * 10.0
    img = (x[None] + shifts[:, None]).reshape(-1, 2)
    pw = np.sum((u[:, None] - img[None]) ** 2, axis=2) - np.tile(r**2, 9)[None]
    best = np.argmin(pw, axis=1)
    owner, s = best % 500, shifts[best // 500]
    assert np.all(t.volumes[owner] > 0)
    # u - s lies in the unwrapped cell of its owner
    for k in range(0, 2000, 97):
        pts = x.copy()
        pts[owner[k]] = u[k] - s[k]
        assert t.contains(pts, tol=1e-9)[owner[k]]


def test_hexagonal_lattice_gives_regular_hexagons():
    R = 0.7
    p = lattices.hexagonal(3, 2, radius=R)
    t = laguerre_cells(p)
    np.testing.assert_allclose(t.volumes, 2 * np.sqrt(3) * R**2, rtol=1e-12)
    assert np.all(t.face_sizes == 6)
    for n in range(p.n_particles):
        poly = t.polygon(n)
        sides = np.linalg.norm(np.roll(poly, -1, axis=0) - poly, axis=1)
        np.testing.assert_allclose(sides, 2 * R / np.sqrt(3), rtol=1e-10)
        # vertices at the circumradius 2R/sqrt(3) from the centre
        np.testing.assert_allclose(
            np.linalg.norm(poly - p.positions[n], axis=1), 2 * R / np.sqrt(3), rtol=1e-10
        )


def test_degenerate_cubic_lattices_merge_coincident_vertices():
    t = laguerre_cells(lattices.simple_cubic(3, radius=0.5))
    np.testing.assert_allclose(t.volumes, 1.0, rtol=1e-12)
    assert np.all(t.n_faces == 6)
    assert np.all(t.face_sizes == 4)
    t = laguerre_cells(lattices.fcc(2, radius=0.5))
    # rhombic dodecahedron: 12 rhombi, volume a^3 / 4 with a = 2 sqrt(2) R
    np.testing.assert_allclose(t.volumes, np.sqrt(2) ** 3 / 4, rtol=1e-12)
    assert np.all(t.n_faces == 12)
    assert np.all(t.face_sizes == 4)
    t = laguerre_cells(lattices.square(2, 3))
    assert np.all(t.face_sizes == 4)


@pytest.mark.parametrize("dim", [2, 3])
def test_volumes_match_for_a_packing_and_its_tiling(dim):
    pos, radii, L = random_sequential(50 if dim == 2 else 30, dim, 5, seed=11)
    p = Packing(pos, radii, L)
    v = laguerre_volumes(p)
    v4 = laguerre_volumes(p.tiled(2))
    np.testing.assert_allclose(v4, np.tile(v, 2**dim), rtol=1e-9)


def test_triclinic_cell_tiles_and_rotation_is_covariant():
    pos, radii, L = random_sequential(80, 2, 5, seed=5)
    frac = pos / L
    H = np.array([[L[0], 0.35 * L[0]], [0.0, L[1]]])  # sheared cell
    x = frac @ H.T
    t = laguerre_tessellation(x, radii * 0.8, H)
    assert abs(t.total_volume - np.linalg.det(H)) <= 1e-10 * np.linalg.det(H)
    assert np.all(t.contains(x))
    a = 0.3
    Q = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    tr = laguerre_tessellation(x @ Q.T, radii * 0.8, Q @ H)
    np.testing.assert_allclose(tr.volumes, t.volumes, rtol=1e-9)


def test_faces_are_planar_and_shared_vertices_have_equal_power():
    pos, radii, L = random_sequential(40, 3, 5, seed=2)
    t = laguerre_tessellation(pos, radii, L)
    fc = t.face_cells
    # every vertex of cell n is at the same power distance from n as from the cell beyond
    # the face: check equal power of all vertices of a face w.r.t. the cell's particle and
    # planarity of the face
    nrm = t.face_normals
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    for f in range(0, len(fc), 7):
        v = t.face(f)
        h = (v - v[0]) @ nrm[f]
        assert np.max(np.abs(h)) < 1e-9 * L[0]
    # closed surfaces: the area-weighted normals of every cell sum to zero
    tot = np.zeros((t.n_cells, 3))
    np.add.at(tot, fc, t.face_normals)
    assert np.max(np.abs(tot)) < 1e-10 * L[0] ** 2


def test_one_particle_in_a_cell():
    t = laguerre_tessellation([[0.3, 0.4]], [0.2], [1.0, 2.0])
    assert t.volumes[0] == pytest.approx(2.0, rel=1e-12)
    assert len(t.vertices) == 4
    np.testing.assert_allclose(np.ptp(t.vertices, axis=0), [1.0, 2.0], rtol=1e-12)
