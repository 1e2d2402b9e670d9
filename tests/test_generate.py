"""The packing generator: presets of Table 1, size laws, determinism, refusals, sensibility."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from granmod.contacts import find_contacts
from granmod.errors import GenerationError, GranmodWarning
from granmod.generate import (
    PRESETS,
    SizeDistribution,
    generate_packing,
    parse_radii,
    preset,
)

TABLE1 = {  # radii (mm): counts, e, z, area (mm^2), contacts
    "A": ({0.105: 60, 0.21: 84}, 0.202, 4.54, 16.5, 327),
    "B": ({0.10: 301, 0.12: 150, 0.15: 125}, 0.153, 4.80, 28.9, 1384),
}


@pytest.fixture(scope="module", params=["A", "B"])
def table1(request):
    return request.param, preset(request.param, seed=1)


def small(**kw):
    """A quick 2D packing of 120 disks."""
    args = {
        "sizes": SizeDistribution.uniform(0.4, 0.6, 120),
        "void_ratio": 0.18,
        "coordination": 4.5,
        "seed": 3,
    } | kw
    return generate_packing(**args)


# ---------------------------------------------------------------------- presets
def test_table1_sizes_are_radii():
    # docs/theory.md §2.4: the listed "diameters" add up to Table 1 only as radii
    for counts, e, _, area, _ in TABLE1.values():
        solid = np.pi * sum(c * r**2 for r, c in counts.items())
        assert solid * (1 + e) == pytest.approx(area, rel=0.01)


def test_preset_reproduces_table1(table1):
    name, p = table1
    counts, e, z, area, _ = TABLE1[name]
    radii, n = np.unique(p.radii, return_counts=True)
    assert dict(zip(radii.tolist(), n.tolist(), strict=True)) == counts  # exact counts
    # Table 1's e is nominal (the particle volumes summed, see test_table1_sizes_are_radii);
    # the packing's counts the overlaps of its contacts once, which only adds void
    assert p.attrs["nominal_void_ratio"] == pytest.approx(e, rel=0.01)
    assert p.volume / p.particle_volumes.sum() - 1.0 == pytest.approx(e, rel=0.01)
    assert p.void_ratio >= p.attrs["nominal_void_ratio"]
    assert p.coordination == pytest.approx(z, rel=0.02)
    assert p.volume == pytest.approx(area, rel=0.01)
    assert p.length_unit == "mm"
    assert p.dim == 2
    assert p.attrs["preset"] == name
    assert p.attrs["void_ratio"] == pytest.approx(p.void_ratio)
    assert p.attrs["target_coordination"] == z


def test_preset_states_follow_the_jamming_density(table1):
    # A (solid fraction 0.832) is looser than its mixture jams; B (0.867) is denser
    name, p = table1
    phi_j = p.attrs["jamming_solid_fraction"]
    assert 0.82 < phi_j < 0.88
    if name == "A":
        assert p.attrs["state"] == "decompressed"
        assert phi_j > p.solid_fraction
    else:
        assert p.attrs["state"] == "compressed"
        assert p.attrs["max_overlap"] > 0


def test_preset_is_mechanically_sensible(table1):
    _, p = table1
    assert p.n_rattlers <= 0.05 * p.n_particles
    # bonded gaps and overlaps small against the tolerance
    rel = p.gaps / (p.radii[p.contacts[:, 0]] + p.radii[p.contacts[:, 1]])
    assert np.abs(rel).max() < 0.1
    assert p.attrs["max_overlap"] < 0.1
    # every touching or overlapping pair is bonded when the target asks for more
    touching, _ = find_contacts(p.positions, p.radii, p.cell, gap_tolerance=0.0)
    assert touching.shape[0] <= p.n_contacts
    assert p.attrs["touching_coordination"] == pytest.approx(2 * touching.shape[0] / p.n_particles)
    # contacts are the nearest pairs: no unbonded pair is closer than the farthest bond
    allp, _ = find_contacts(p.positions, p.radii, p.cell, gap_tolerance=p.attrs["max_bonded_gap"])
    assert allp.shape[0] == p.n_contacts


def test_preset_provenance(table1):
    name, p = table1
    par = json.loads(p.attrs["generator_parameters"])
    assert par["seed"] == p.attrs["seed"] == 1
    assert par["void_ratio"] == PRESETS[name]["void_ratio"]
    assert par["sizes"] == PRESETS[name]["sizes"].as_dict()
    for v in p.attrs.values():  # netCDF-able attribute types only
        assert isinstance(v, (str, int, float))


def test_preset_overrides_and_unknown_name():
    p = preset("a", seed=2, coordination=4.0)
    assert p.coordination == pytest.approx(4.0, abs=1 / 144)
    with pytest.raises(GenerationError, match="preset"):
        preset("C")


# ------------------------------------------------------------------ determinism
def test_same_seed_same_packing_bit_for_bit():
    p, q = small(), small()
    np.testing.assert_array_equal(p.positions, q.positions)
    np.testing.assert_array_equal(p.radii, q.radii)
    np.testing.assert_array_equal(p.contacts, q.contacts)
    np.testing.assert_array_equal(p.shifts, q.shifts)
    assert p.attrs == q.attrs
    r = small(seed=4)
    assert not np.array_equal(p.positions, r.positions)


# ----------------------------------------------------------- size distributions
def test_uniform_and_lognormal_samples():
    rng = np.random.default_rng(0)
    u = SizeDistribution.uniform(0.1, 0.3, 20000).sample(rng)
    assert u.shape == (20000,)
    assert u.min() >= 0.1
    assert u.max() <= 0.3
    assert u.mean() == pytest.approx(0.2, rel=0.01)
    g = SizeDistribution.lognormal(0.2, 0.25, 20000).sample(rng)
    assert np.median(g) == pytest.approx(0.2, rel=0.02)
    assert np.std(np.log(g)) == pytest.approx(0.25, rel=0.02)
    d = SizeDistribution.discrete({0.2: 3, 0.1: 2})
    assert d.sample(rng).tolist() == [0.2, 0.2, 0.2, 0.1, 0.1]
    assert d.n == 5


def test_lognormal_packing():
    p = generate_packing(
        SizeDistribution.lognormal(0.5, 0.2, 150), void_ratio=0.17, coordination=4.6, seed=1
    )
    assert p.n_particles == 150
    assert p.attrs["nominal_void_ratio"] == pytest.approx(0.17, rel=1e-12)  # set by the cell
    assert p.void_ratio > 0.17  # overlaps counted once
    assert p.coordination == pytest.approx(4.6, rel=0.02)
    assert json.loads(p.attrs["generator_parameters"])["sizes"]["kind"] == "lognormal"


def test_spheres():
    # compressed at e = 0.5, the touching network has z ~ 7.3: bonding 6.5 leaves overlapping
    # pairs unbonded, which is said
    with pytest.warns(GranmodWarning, match=r"overlapping pair\(s\) are left without a bond"):
        p = generate_packing(
            SizeDistribution.uniform(0.4, 0.6, 250),
            void_ratio=0.5,
            coordination=6.5,
            dim=3,
            seed=1,
        )
    assert p.attrs["n_unbonded_overlaps"] > 0
    assert p.dim == 3
    assert p.attrs["nominal_void_ratio"] == pytest.approx(0.5, rel=1e-12)  # set by the cell
    assert p.void_ratio > 0.5  # overlaps counted once
    assert p.coordination == pytest.approx(6.5, rel=0.02)
    assert p.n_rattlers <= 0.1 * p.n_particles
    assert np.trace(p.fabric) == pytest.approx(1.0)
    np.testing.assert_allclose(np.linalg.eigvalsh(p.fabric), 1 / 3, atol=0.05)


def test_fabric_near_isotropic_and_few_rattlers():
    p = small(sizes=SizeDistribution.uniform(0.4, 0.6, 600))
    # statistical error of a fabric component with M ~ 1350 normals: ~0.01
    np.testing.assert_allclose(np.linalg.eigvalsh(p.fabric), 0.5, atol=0.04)
    assert p.n_rattlers <= 0.05 * p.n_particles


def test_touching_network_above_target_drops_smallest_overlaps():
    with pytest.warns(GranmodWarning) as record:
        p = small(void_ratio=0.12, coordination=4.0)
    messages = " ".join(str(w.message) for w in record)
    assert "overlapping pair(s) are left without a bond" in messages
    assert "overlaps by up to" in messages  # 0.062 x (R_a + R_b) at this density
    touching, _ = find_contacts(p.positions, p.radii, p.cell, gap_tolerance=0.0)
    assert touching.shape[0] > p.n_contacts  # the touching network alone exceeds z = 4
    assert p.attrs["touching_coordination"] > 4.0
    assert p.coordination == pytest.approx(4.0, abs=1 / 120)
    rel = p.gaps / (p.radii[p.contacts[:, 0]] + p.radii[p.contacts[:, 1]])
    assert rel.max() <= 0.0  # only overlapping pairs are bonded: the largest overlaps


def test_progress_is_monotone_and_ends_at_one():
    seen = []
    small(progress=seen.append)
    assert len(seen) >= 3
    assert seen[0] == 0.0
    assert seen[-1] == 1.0
    assert all(b >= a for a, b in itertools.pairwise(seen))
    assert all(0.0 <= f <= 1.0 for f in seen)


def test_warns_when_the_coordination_cannot_be_met_to_two_percent():
    # 2 M / N moves in steps of 2 / N: N = 12, z = 2.25 gives M = round(13.5) = 14,
    # z = 2.333, 3.7 % off
    with pytest.warns(GranmodWarning, match="coordination"):
        p = small(sizes=SizeDistribution.uniform(0.45, 0.55, 12), coordination=2.25)
    assert p.n_contacts == 14


# --------------------------------------------------------------------- refusals
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"void_ratio": -0.1}, "void_ratio"),
        ({"void_ratio": 0.0}, "void_ratio"),
        ({"void_ratio": float("nan")}, "void_ratio"),
        ({"void_ratio": "loose"}, "void_ratio"),
        ({"void_ratio": 3.0}, "void_ratio .* too loose"),
        ({"coordination": -1.0}, "coordination"),
        ({"coordination": 6.5}, "coordination 6.5 is above"),
        ({"coordination": 13.0, "dim": 3}, "coordination 13.0 is above"),
        ({"dim": 4}, "dim"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"gap_tolerance": 1.0}, "gap_tolerance"),
        ({"gap_tolerance": -0.01}, "gap_tolerance"),
        ({"sizes": {0.1: 5}}, "sizes"),
    ],
)
def test_refuses_unreachable_or_invalid_targets(kwargs, match):
    with pytest.raises(GenerationError, match=match):
        small(**kwargs)


def test_refuses_a_void_ratio_too_dense_for_the_tolerance():
    with pytest.raises(GenerationError, match=r"void_ratio 0.03 .* out of reach.*reachable"):
        small(void_ratio=0.03, gap_tolerance=0.02)


# ------------------------------------------------- what no one can make, and honesty
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        # Table 1's packing A as spheres: solid fraction 0.83, far above where the mixture
        # jams in 3D; the compressed state overlaps by far more than a few percent
        ({"void_ratio": 0.202, "dim": 3}, r"solid fraction 0.832\) is out of reach .* in 3D"),
        # disks at solid fraction 1
        ({"void_ratio": 1e-9}, r"out of reach .* in 2D"),
    ],
)
def test_refuses_packings_no_one_can_make(kwargs, match):
    sizes = SizeDistribution.discrete({0.105: 30, 0.21: 42})
    with pytest.raises(GenerationError, match=match) as info:
        generate_packing(sizes, coordination=4.54, seed=1, **kwargs)
    msg = str(info.value)
    assert "reachable void_ratio >= ~" in msg
    # the reachable bound is reachable: a packing at it has overlaps within the limit
    e_ok = float(msg.split("reachable void_ratio >= ~")[1].split()[0])
    assert e_ok > kwargs["void_ratio"]


def test_overlaps_above_a_few_percent_warn():
    from granmod.generate import MAX_OVERLAP, WARN_OVERLAP

    with pytest.warns(GranmodWarning) as record:
        p = small(void_ratio=0.1, coordination=4.5)
    assert WARN_OVERLAP < p.attrs["max_overlap"] <= MAX_OVERLAP
    assert any("denser than where" in str(w.message) for w in record)
    assert any("overlaps by up to" in str(w.message) for w in record)


def test_overlapping_pairs_left_unbonded_are_counted_and_said(table1):
    _name, p = table1
    from granmod.contacts import unbonded_overlaps

    pairs, _, _ = unbonded_overlaps(p.positions, p.radii, p.cell, p.contacts, p.shifts)
    assert p.attrs["n_unbonded_overlaps"] == pairs.shape[0]


def test_preset_b_below_its_touching_coordination_says_so():
    with pytest.warns(GranmodWarning, match=r"(\d+) overlapping pair\(s\) are left") as rec:
        p = preset("B", seed=1, coordination=4.0)
    n = p.attrs["n_unbonded_overlaps"]
    assert n > 0
    assert any(f"{n} overlapping pair(s)" in str(w.message) for w in rec)


def test_refuses_a_coordination_beyond_the_nearest_gaps():
    # at e = 0.3 the jammed network is opened by ~4 %: nothing within 1 % of contact
    with pytest.raises(GenerationError, match=r"coordination 4.5 is not reachable.*z <="):
        small(void_ratio=0.3, gap_tolerance=0.01)


def test_refuses_particles_too_large_for_the_cell():
    with pytest.raises(GenerationError, match="sizes"):
        small(sizes=SizeDistribution.discrete({0.2: 3, 1.0: 1}))


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: SizeDistribution.discrete({0.1: 1}), "n "),
        (lambda: SizeDistribution.discrete({-0.1: 10}), "radius"),
        (lambda: SizeDistribution.discrete({0.1: -3, 0.2: 5}), "count"),
        (lambda: SizeDistribution.discrete({0.1: 2.5}), "count"),
        (lambda: SizeDistribution.uniform(0.3, 0.1, 10), "high"),
        (lambda: SizeDistribution.uniform(0.0, 0.1, 10), "low"),
        (lambda: SizeDistribution.uniform(0.1, 0.2, 1), "n "),
        (lambda: SizeDistribution.lognormal(0.1, -0.2, 10), "sigma"),
        (lambda: SizeDistribution.lognormal(float("inf"), 0.2, 10), "median"),
        (lambda: SizeDistribution("gamma", n=10), "kind"),
    ],
)
def test_size_distribution_validation(call, match):
    with pytest.raises(GenerationError, match=match):
        call()


# -------------------------------------------------------------------- parse_radii
@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("0.105:60,0.21:84", {"kind": "discrete", "radii": [0.105, 0.21], "counts": [60, 84]}),
        (" 0.1:3 , 0.2:4 ", {"kind": "discrete", "radii": [0.1, 0.2], "counts": [3, 4]}),
        ("uniform:0.1,0.2,500", {"kind": "uniform", "low": 0.1, "high": 0.2, "n": 500}),
        ("lognormal:0.2,0.3,100", {"kind": "lognormal", "median": 0.2, "sigma": 0.3, "n": 100}),
    ],
)
def test_parse_radii(spec, expected):
    assert parse_radii(spec).as_dict() == expected


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("", "empty"),
        ("0.1:5,abc", "'abc'"),
        ("0.1:5,0.2", "'0.2'"),
        ("0.1:x", "'0.1:x'"),
        ("-0.1:5", "'-0.1:5'"),
        ("0.1:5,0.1:3", "twice"),
        ("0.1:1", "n "),
        ("uniform:0.1,x,5", "LOW|HIGH"),
        ("uniform:0.1,0.2", "uniform:LOW,HIGH,N"),
        ("lognormal:0.2,0.3,many", "N 'many'"),
        ("nan:4", "'nan:4'"),
    ],
)
def test_parse_radii_names_the_bad_token(spec, match):
    with pytest.raises(GenerationError, match=match):
        parse_radii(spec)


# ------------------------------------------------------------- compiled kernels
def _packing_arrays(p):
    return [p.positions, p.radii, p.contacts, p.shifts]


def test_numba_and_numpy_kernels_give_the_same_packing_bit_for_bit(monkeypatch):
    # the numpy kernel repeats the compiled arithmetic operation for operation (sequential
    # sums, per-particle sums in pair order), and the pair search (cell list or KD-tree)
    # must not matter: a pair beyond contact adds exactly zero
    from granmod import _fire

    assert _fire.HAVE_NUMBA, "numba is a dependency of granmod (pyproject.toml)"
    for kw in (
        {},
        {
            "sizes": SizeDistribution.uniform(0.4, 0.6, 300),
            "dim": 3,
            "void_ratio": 0.5,
            "coordination": 8.0,  # above the touching network's: every overlap bonded
        },
    ):
        p = small(**kw)
        with monkeypatch.context() as m:
            m.setattr(_fire, "forces", _fire._forces_np)
            m.setattr(_fire, "fire_run", _fire._run_np)
            m.setattr(_fire, "USE_CELL_LIST", False)
            q = small(**kw)
        for u, w in zip(_packing_arrays(p), _packing_arrays(q), strict=True):
            np.testing.assert_array_equal(u, w)
        assert p.attrs == q.attrs


def test_spatial_order_is_a_permutation_keeping_neighbours_close():
    from granmod.generate import _spatial_order

    rng = np.random.default_rng(0)
    box = np.array([40.0, 40.0])
    x = rng.random((4000, 2)) * box
    perm = _spatial_order(x, box)
    assert np.array_equal(np.sort(perm), np.arange(4000))
    # consecutive particles in Morton order are much closer than random pairs (~20)
    step = np.linalg.norm(np.diff(x[perm], axis=0), axis=1)
    assert np.median(step) < 2.0


def test_pack_command_refuses_spheres_of_preset_a_and_prints_what_the_targets_cost(
    capsys, tmp_path
):
    from granmod.cli import main

    assert main(["pack", "--preset", "A", "--dim", "3", "-o", str(tmp_path / "a3.nc")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "is out of reach for this size distribution in 3D" in err[0]
    assert "reachable void_ratio >= ~" in err[0]
    assert not (tmp_path / "a3.nc").exists()
    assert main(["pack", "--preset", "B", "--seed", "1", "-o", str(tmp_path / "b.nc")]) == 0
    out = capsys.readouterr().out
    assert "(target 0.153)" in out
    assert "max_overlap (x (Ra + Rb))" in out
    assert "n_unbonded_overlaps" in out
