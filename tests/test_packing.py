"""The Packing object: validation, derived geometry, wrapping, tiling and rotation."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from granmod.contacts import find_contacts
from granmod.errors import GranmodWarning, PackingError
from granmod.lattices import hexagonal, simple_cubic, square
from granmod.packing import Packing


def two_disks(gap: float = 0.0, **kw) -> Packing:
    """Disks of radii 0.3 and 0.5 along x, surface gap ``gap``, in a 4 x 3 box."""
    return Packing([[1.0, 1.5], [1.8 + gap, 1.5]], [0.3, 0.5], [4.0, 3.0], contacts=[[0, 1]], **kw)


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"positions": [[np.nan, 1.0], [2.0, 1.0]]}, "positions"),
        ({"positions": [[1.0, 1.0, 1.0], [2.0, 1.0, 1.0]]}, "cell"),
        ({"positions": [[1.0], [2.0]]}, "positions"),
        ({"positions": [[1.0, 1.0], [2.0]]}, "positions"),
        ({"positions": "abc"}, "positions"),
        ({"radii": [0.3, np.inf]}, "radii"),
        ({"radii": [0.3, -0.5]}, "radii"),
        ({"radii": [0.3, 0.0]}, "radii"),
        ({"radii": [0.3]}, "radii"),
        ({"cell": [4.0, -3.0]}, "cell"),
        ({"cell": [4.0, 3.0, 1.0]}, "cell"),
        ({"cell": [[4.0, 0.0], [0.0, -3.0]]}, "cell"),
        ({"cell": [[4.0, 0.0], [0.0]]}, "cell"),
        ({"cell": "big"}, "cell"),
        ({"contacts": [[0, 2]]}, "contact 0 names particle"),
        ({"contacts": [[0, -1]]}, "contact 0 names particle"),
        ({"contacts": [[0, 0.5]]}, "contacts"),
        ({"contacts": [[0, 1, 1]]}, "contacts"),
        ({"contacts": [[0, 1], [1]]}, "contacts"),
        ({"contacts": [[1, 1]]}, "itself"),
        ({"contacts": [[0, 1], [0, 1]]}, "duplicate"),
        ({"contacts": [[0, 1], [1, 0]]}, "duplicate"),
        ({"shifts": [[0, 0], [1, 0]]}, "shifts"),
        ({"shifts": [[0.5, 0]]}, "shifts"),
        ({"positions": [[1.0, 1.5], [2.5, 1.5]]}, "gap"),
        ({"positions": [[1.0, 1.5], [1.2, 1.5]]}, "overlap"),
        ({"positions": [[1.0, 1.5], [1.0, 1.5]], "gap_tolerance": 1.0}, "zero-length"),
        ({"radii": [1e308, 1e308]}, "contact 0"),
        ({"gap_tolerance": -0.1}, "gap_tolerance"),
        ({"gap_tolerance": "wide"}, "gap_tolerance"),
        ({"gap_tolerance": np.nan}, "gap_tolerance"),
    ],
)
def test_invalid_input_raises_packing_error_naming_it(kwargs, match):
    base = {
        "positions": [[1.0, 1.5], [1.8, 1.5]],
        "radii": [0.3, 0.5],
        "cell": [4.0, 3.0],
        "contacts": [[0, 1]],
    }
    with pytest.raises(PackingError, match=match):
        Packing(**(base | kwargs))


def test_duplicate_through_reversed_image_is_detected():
    # (0 -> 1, shift +x) and (1 -> 0, shift -x) are the same bond
    with pytest.raises(PackingError, match="duplicate"):
        Packing(
            [[0.3, 0.5], [1.7, 0.5]],
            [0.5, 0.5],
            [2.0, 1.0],
            contacts=[[0, 1], [1, 0], [0, 1]],
            shifts=[[-1, 0], [1, 0], [0, 0]],
            gap_tolerance=0.5,
        )


def test_own_image_bond_and_its_reverse_are_duplicates():
    with pytest.raises(PackingError, match="duplicate"):
        Packing(
            [[0.5, 0.5]], [0.5], [1.0, 1.0], contacts=[[0, 0], [0, 0]], shifts=[[1, 0], [-1, 0]]
        )


def test_gap_within_tolerance_is_accepted_and_measured():
    p = two_disks(gap=0.08, gap_tolerance=0.1)  # 0.08 / 0.8 = 0.1 of R_a + R_b
    assert p.gaps[0] == pytest.approx(0.08)
    with pytest.raises(PackingError, match=r"gap of 0\.1"):
        two_disks(gap=0.0801, gap_tolerance=0.1)


# ------------------------------------------------------------ derived quantities
# ---------------------------------------------------- union volume of overlapping particles
def _lens_by_quadrature(r1: float, r2: float, d: float, dim: int) -> float:
    """Intersection of two disks/spheres by 1D quadrature of its chords (2D) or slices (3D)."""
    from scipy.integrate import quad

    def width(x: float) -> float:  # squared half-width of the intersection at abscissa x
        return max(0.0, min(r1**2 - x**2, r2**2 - (x - d) ** 2))

    f = (lambda x: 2.0 * np.sqrt(width(x))) if dim == 2 else (lambda x: np.pi * width(x))
    lo, hi = max(-r1, d - r2), min(r1, d + r2)
    kink = (d**2 + r1**2 - r2**2) / (2 * d)  # where the two circles cross
    return quad(f, lo, hi, points=[kink] if lo < kink < hi else None, limit=200, epsabs=0)[0]


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize(("r1", "r2", "d"), [(1.0, 1.0, 1.9), (1.0, 0.7, 1.2), (0.5, 1.0, 0.6)])
def test_lens_volumes_against_quadrature(dim, r1, r2, d):
    from granmod.packing import lens_volumes

    got = lens_volumes(np.array([r1]), np.array([r2]), np.array([d]), dim)[0]
    assert got == pytest.approx(_lens_by_quadrature(r1, r2, d, dim), rel=1e-10)
    # apart: nothing; one inside the other: the smaller one's volume
    far, inside = lens_volumes(np.array([r1, r1]), np.array([r2, r2 / 4]),
                               np.array([r1 + r2, 0.5 * r1]), dim)  # fmt: skip
    assert far == 0.0
    assert inside == pytest.approx((np.pi if dim == 2 else 4 / 3 * np.pi) * (r2 / 4) ** dim)


def test_void_ratio_counts_the_lens_of_two_overlapping_disks_once():
    """Two unit disks 1.5 apart in a 10 x 10 cell: V_s = 2 pi - lens(1.5)."""
    p = Packing([[2.0, 5.0], [3.5, 5.0]], [1.0, 1.0], [10.0, 10.0], [[0, 1]], [[0, 0]])
    lens = 2.0 * np.arccos(0.75) - 0.75 * np.sqrt(4.0 - 1.5**2)  # equal disks, closed form
    assert p.overlap_volume == pytest.approx(lens, rel=1e-12)
    assert p.solid_volume == pytest.approx(2.0 * np.pi - lens, rel=1e-12)
    assert p.void_ratio == pytest.approx(100.0 / (2.0 * np.pi - lens) - 1.0, rel=1e-12)


def test_void_ratio_of_a_sphere_overlapping_its_own_periodic_images():
    """One sphere of radius 1 in a cube of side 1.8: six caps shared with its images."""
    p = Packing([[0.9, 0.9, 0.9]], [1.0], [1.8, 1.8, 1.8], np.zeros((0, 2), int))
    d = 1.8  # three pairs (+-e_x, +-e_y, +-e_z each once); the diagonal images are 2.55 away
    lens = np.pi * (4.0 + d) * (2.0 - d) ** 2 / 12.0  # equal spheres, closed form
    assert p.solid_volume == pytest.approx(4 / 3 * np.pi - 3 * lens, rel=1e-12)
    # the union on the torus by counting a grid (a cross-check of the image bookkeeping)
    g = (np.arange(90) + 0.5) * (1.8 / 90)
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    dx = np.abs(x - 0.9)
    covered = np.linalg.norm(np.minimum(dx, 1.8 - dx), axis=1) < 1.0
    assert covered.mean() * 1.8**3 == pytest.approx(p.solid_volume, rel=2e-3)


@pytest.mark.parametrize("dim", [2, 3])
def test_a_duplicated_particle_leaves_the_void_ratio_unchanged(dim):
    """A copy of a particle (same centre and radius, no bond) adds no solid volume."""
    base = hexagonal(3, 3) if dim == 2 else simple_cubic(2)
    dup = base.replace(positions=np.vstack([base.positions, base.positions[:1]]),
                       radii=np.append(base.radii, base.radii[0]))  # fmt: skip
    assert dup.void_ratio == pytest.approx(base.void_ratio, rel=1e-12)
    # the sum of the particle volumes counts it: e would drop by (1 + e) / (N + 1)
    naive = dup.volume / dup.particle_volumes.sum() - 1.0
    assert base.void_ratio - naive == pytest.approx((1 + base.void_ratio) / dup.n_particles)


def test_two_disk_geometry():
    p = two_disks(gap=0.04, gap_tolerance=0.1)
    l = np.array([0.84, 0.0])
    np.testing.assert_allclose(p.branch_vectors, [l])
    np.testing.assert_allclose(p.normals, [[1.0, 0.0]])
    ra, rb = p.contact_arms
    np.testing.assert_allclose(ra - rb, [l])  # r_a - r_b = l across the gap
    np.testing.assert_allclose(ra, [l * 0.3 / 0.8])
    np.testing.assert_allclose(rb, [-l * 0.5 / 0.8])
    assert p.solid_volume == pytest.approx(np.pi * (0.09 + 0.25))
    assert p.void_ratio == pytest.approx(12.0 / (np.pi * 0.34) - 1.0)
    assert p.coordination == 1.0
    assert p.contacts_per_particle.tolist() == [1, 1]
    np.testing.assert_allclose(p.fabric, [[1.0, 0.0], [0.0, 0.0]])
    assert p.rattlers().all()  # one bond each: fewer than d + 1


def test_lattice_measures():
    hx = hexagonal(3, 2)
    assert hx.coordination == pytest.approx(6.0)
    np.testing.assert_allclose(hx.fabric, np.eye(2) / 2, atol=1e-12)
    assert hx.void_ratio == pytest.approx(2 * np.sqrt(3) / np.pi - 1.0)
    assert hx.n_rattlers == 0
    sq = square(2, 2)
    assert sq.coordination == 4.0
    assert sq.void_ratio == pytest.approx(4.0 / np.pi - 1.0)
    np.testing.assert_allclose(np.abs(sq.gaps), 0.0, atol=1e-12)


def test_rattler_pruning_is_iterated():
    # a square ring of four disks: 2 contacts each, all rattlers in 2D (needs 3)
    pos = [[1.0, 1.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0]]
    p = Packing(pos, [0.5] * 4, [10.0, 10.0], contacts=[[0, 1], [1, 2], [2, 3], [0, 3]])
    assert p.rattlers().all()
    assert not p.rattlers(min_contacts=2).any()


# --------------------------------------------------------------------- wrapping
def test_centres_outside_the_cell_are_wrapped_with_a_warning_keeping_branches():
    inside = two_disks()
    with pytest.warns(GranmodWarning, match="wrapped"):
        p = Packing(
            [[1.0 + 8.0, 1.5 - 3.0], [1.8 - 4.0, 1.5]],
            [0.3, 0.5],
            [4.0, 3.0],
            contacts=[[0, 1]],
            shifts=[[3, -1]],  # branch (0.8, 0) between the given (unwrapped) centres
        )
    frac = p.positions / np.array([4.0, 3.0])
    assert np.all((frac >= 0) & (frac < 1))
    np.testing.assert_allclose(p.branch_vectors, inside.branch_vectors, atol=1e-12)
    np.testing.assert_allclose(p.positions, inside.positions, atol=1e-12)


def test_wrapped_packing_does_not_wrap_again():
    # a centre a hair below 0 wraps to the far side; rebuilding must not warn again
    with pytest.warns(GranmodWarning, match="wrapped"):
        p = Packing([[-1e-17, 0.5], [0.9, 0.5]], [0.45, 0.45], [2.0, 1.0], [[0, 1]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        q = p.replace()
    np.testing.assert_array_equal(q.positions, p.positions)
    assert np.all(q.positions < np.array([2.0, 1.0]))


def test_find_contacts_with_centres_outside_the_cell():
    rng = np.random.default_rng(3)
    L = np.array([5.0, 4.0])
    x = rng.random((40, 2)) * L
    r = rng.uniform(0.3, 0.6, 40)
    c0, s0 = find_contacts(x, r, L, gap_tolerance=0.1)
    x_out = x + rng.integers(-3, 4, (40, 2)) * L
    c1, s1 = find_contacts(x_out, r, L, gap_tolerance=0.1)
    np.testing.assert_array_equal(c0, c1)
    l0 = x[c0[:, 1]] + s0 * L - x[c0[:, 0]]
    l1 = x_out[c1[:, 1]] + s1 * L - x_out[c1[:, 0]]
    np.testing.assert_allclose(l0, l1, atol=1e-12)


# ------------------------------------------------------------ own-image contacts
def test_own_image_contacts():
    p = Packing(
        [[0.5, 0.5]], [0.5], [1.0, 1.0], contacts=[[0, 0], [0, 0]], shifts=[[1, 0], [0, 1]]
    )
    assert p.coordination == 4.0
    assert p.contacts_per_particle.tolist() == [4]  # each own-image bond counts twice
    np.testing.assert_allclose(p.distances, 1.0)
    np.testing.assert_allclose(p.fabric, np.eye(2) / 2)
    t = p.tiled(2)
    assert t.n_particles == 4
    assert t.n_contacts == 8
    assert not np.any(t.contacts[:, 0] == t.contacts[:, 1])
    assert t.coordination == 4.0


# ------------------------------------------------------- random valid packings
@st.composite
def packings(draw):
    d = draw(st.sampled_from([2, 3]))
    n = draw(st.integers(1, 6 if d == 2 else 4))
    lengths = np.array(draw(st.lists(st.floats(1.0, 3.0), min_size=d, max_size=d)))
    H = np.diag(lengths)
    if draw(st.booleans()):  # a sheared cell
        H[0, 1] = draw(st.floats(-0.5, 0.5))
    frac = np.array(draw(st.lists(st.floats(0.001, 0.999), min_size=n * d, max_size=n * d)))
    pos = frac.reshape(n, d) @ H.T
    radii = np.array(draw(st.lists(st.floats(0.2, 0.6), min_size=n, max_size=n)))
    con, shifts = find_contacts(pos, radii, H, gap_tolerance=0.5)
    ok = np.linalg.norm(pos[con[:, 1]] + shifts @ H.T - pos[con[:, 0]], axis=1) > 1e-3
    assume(ok.all())
    return Packing(pos, radii, H, con, shifts, gap_tolerance=1.0, length_unit="1")


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(p=packings(), data=st.data())
def test_tiling_keeps_void_ratio_coordination_and_fabric(p, data):
    reps = np.array(data.draw(st.lists(st.integers(1, 2), min_size=p.dim, max_size=p.dim)))
    t = p.tiled(reps)
    k = int(np.prod(reps))
    assert t.n_particles == k * p.n_particles
    assert t.n_contacts == k * p.n_contacts
    assert t.void_ratio == pytest.approx(p.void_ratio, rel=1e-12)
    assert t.coordination == pytest.approx(p.coordination)
    if p.n_contacts:
        np.testing.assert_allclose(t.fabric, p.fabric, atol=1e-12)
    np.testing.assert_array_equal(t.contacts_per_particle, np.tile(p.contacts_per_particle, k))
    np.testing.assert_allclose(np.sort(t.gaps), np.sort(np.tile(p.gaps, k)), atol=1e-10)
    # the tiled contacts are exactly those found from the tiled geometry
    c, _ = find_contacts(t.positions, t.radii, t.cell, gap_tolerance=0.5)
    assert c.shape[0] == t.n_contacts


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(p=packings(), angle=st.floats(-np.pi, np.pi), axis=st.integers(0, 2))
def test_rotation_keeps_distances_and_rotates_normals(p, angle, axis):
    c, s = np.cos(angle), np.sin(angle)
    R2 = np.array([[c, -s], [s, c]])
    if p.dim == 2:
        Q = R2
    else:
        Q = np.eye(3)
        idx = [i for i in range(3) if i != axis]
        Q[np.ix_(idx, idx)] = R2
    q = p.rotated(Q)
    np.testing.assert_allclose(q.distances, p.distances, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(q.gaps, p.gaps, atol=1e-12)
    assert q.void_ratio == pytest.approx(p.void_ratio, rel=1e-12)
    assert q.coordination == p.coordination
    np.testing.assert_allclose(q.normals, p.normals @ Q.T, atol=1e-12)
    if p.n_contacts:
        np.testing.assert_allclose(q.fabric, Q @ p.fabric @ Q.T, atol=1e-12)


# ------------------------------------------------------------ malformed inputs
_junk_scalar = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**70), 2**70),
    st.text(max_size=3),
    st.none(),
    st.booleans(),
)
_junk = st.recursive(_junk_scalar, lambda c: st.lists(c, max_size=4), max_leaves=12)
_float = st.floats(allow_nan=True, allow_infinity=True)
_rows = st.lists(st.lists(_float, min_size=2, max_size=2), min_size=1, max_size=3)
_irows = st.lists(st.lists(st.integers(-5, 5), min_size=2, max_size=2), min_size=0, max_size=3)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    positions=st.one_of(_junk, _rows, st.just([[0.5, 0.5], [1.5, 0.5]])),
    radii=st.one_of(_junk, st.lists(_float, min_size=2, max_size=2), st.just([0.5, 0.5])),
    cell=st.one_of(_junk, st.lists(_float, min_size=2, max_size=2), _rows, st.just([2.0, 1.0])),
    contacts=st.one_of(_junk, _irows, st.just([[0, 1]])),
    shifts=st.one_of(_junk, _irows, st.none()),
    gap_tolerance=st.one_of(_junk_scalar, st.just(0.25)),
)
def test_malformed_input_raises_packing_error_only(
    positions, radii, cell, contacts, shifts, gap_tolerance
):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GranmodWarning)
        warnings.simplefilter("error")  # numpy overflow warnings must not escape either
        warnings.simplefilter("ignore", GranmodWarning)
        try:
            p = Packing(positions, radii, cell, contacts, shifts, gap_tolerance=gap_tolerance)
        except PackingError:
            return
    # accepted: then it is a consistent packing
    assert p.positions.shape == (p.n_particles, p.dim)
    assert np.all(np.isfinite(p.positions))
    assert np.all(p.radii > 0)
    assert p.contacts.shape == (p.n_contacts, 2)
    assert p.shifts.shape == (p.n_contacts, p.dim)
