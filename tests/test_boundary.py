"""The displacement boundary of the discrete method (eqn 10) against the periodic one."""

from __future__ import annotations

import json

import numpy as np
import pytest

from granmod import io as gio
from granmod.calculators.discrete import (
    DiscreteCalculator,
    boundary_particles,
    wall_distances,
)
from granmod.cli import main
from granmod.errors import ParameterError
from granmod.lattices import fcc, hexagonal, square
from granmod.laws import LinearContactLaw
from granmod.packing import Packing
from granmod.synthetic import lattice_network
from granmod.tensors import symmetric_projector

DISP = {"boundary": "displacement"}


def run(packing, ks_kn=0.5, fields=False, **params):
    law = LinearContactLaw.from_ratio(1.0, ks_kn)
    return DiscreteCalculator(law, **params).compute(packing, fields=fields).result


def stiffness(ds):
    return np.asarray(ds["stiffness"].values, float)


def uniform_stiffness(packing, ks_kn):
    """(1/V) sum_c l K l on symmetric strains: the all-affine (uniform strain) stiffness."""
    K = LinearContactLaw.from_ratio(1.0, ks_kn).tensors(packing)
    l = packing.branch_vectors
    d = packing.dim
    C = np.einsum("ci,cjl,ck->ijkl", l, K, l).reshape(d * d, d * d) / packing.volume
    P = symmetric_projector(d)
    return P @ C @ P


@pytest.mark.parametrize("rotation", ["free", "affine"])
@pytest.mark.parametrize(
    ("packing", "ks_kn"),
    [(hexagonal(6, 4), 0.0), (hexagonal(6, 4), 0.5), (square(6, 6), 0.3), (fcc(3), 0.2)],
)
def test_lattices_both_boundaries_agree(packing, ks_kn, rotation):
    """Affine motion is the exact solution of these lattices: the boundary cannot matter."""
    per = stiffness(run(packing, ks_kn))
    disp = run(packing, ks_kn, boundary_rotation=rotation, **DISP)
    assert int(disp["n_boundary_particles"]) > 0
    assert np.abs(stiffness(disp) - per).max() <= 1e-10 * np.abs(per).max()


@pytest.mark.parametrize("rotation", ["free", "affine"])
@pytest.mark.parametrize(
    ("dim", "n", "seed"), [(2, 300, 0), (2, 300, 1), (2, 600, 2), (3, 250, 3)]
)
def test_displacement_boundary_is_stiffer_as_a_quadratic_form(dim, n, seed, rotation):
    """Held boundary translations are a constraint on the periodic fluctuation: C_disp >= C_per."""
    pk = lattice_network(n, dim=dim, seed=seed)
    per = stiffness(run(pk, 0.1))
    disp = run(pk, 0.1, boundary_rotation=rotation, **DISP)
    gap = np.linalg.eigvalsh(stiffness(disp) - per)
    scale = np.abs(per).max()
    assert gap.min() >= -1e-10 * scale
    assert gap.max() > 1e-6 * scale  # a random packing is not affine: a real difference
    # and the uniform-strain stiffness stays above both
    assert np.linalg.eigvalsh(uniform_stiffness(pk, 0.1) - stiffness(disp)).min() >= -1e-10 * scale


def test_held_rotations_are_stiffer_than_free_ones():
    pk = lattice_network(300, seed=4)
    free = stiffness(run(pk, 0.1, **DISP))
    held = stiffness(run(pk, 0.1, boundary_rotation="affine", **DISP))
    assert np.linalg.eigvalsh(held - free).min() >= -1e-10 * np.abs(free).max()


def test_layer_holding_every_particle_gives_the_uniform_strain_stiffness():
    pk = lattice_network(200, seed=5)
    thick = float(np.ptp(pk.positions, axis=0).max())
    ds = run(pk, 0.1, boundary_layer=thick, boundary_rotation="affine", **DISP)
    assert int(ds["n_boundary_particles"]) == pk.n_particles
    C_u = uniform_stiffness(pk, 0.1)
    assert np.abs(stiffness(ds) - C_u).max() <= 1e-10 * np.abs(C_u).max()


def test_converges_toward_periodic_as_the_assembly_grows():
    gaps = []
    for n in (200, 800, 3200):
        pk = lattice_network(n, seed=0)
        per = stiffness(run(pk, 0.1))
        disp = stiffness(run(pk, 0.1, **DISP))
        gaps.append(np.linalg.norm(disp - per) / np.linalg.norm(per))
    assert gaps[0] > gaps[1] > gaps[2] > 0


def test_same_fields_for_both_boundaries_and_boundary_held_affine():
    pk = lattice_network(300, seed=6)
    per = run(pk, 0.2, fields=True)
    disp = run(pk, 0.2, fields=True, boundary_rotation="affine", **DISP)
    assert set(per.data_vars) == set(disp.data_vars)
    for name in per.data_vars:
        assert per[name].dims == disp[name].dims, name
        assert per[name].shape == disp[name].shape, name
    held = boundary_particles(pk, 2.0 * float(pk.radii.mean()))
    assert int(held.sum()) == int(disp["n_boundary_particles"])
    # the fluctuation of a held particle is zero: translations affine, rotations the mean spin
    # (0 for the symmetric load cases)
    assert np.abs(disp["displacement"].values[:, held]).max() == 0.0
    assert np.abs(disp["rotation"].values[:, held]).max() == 0.0
    # the interior is in equilibrium: no net contact force on an interior particle
    f = disp["contact_force"].transpose("load", "contact", ...).values  # on b by a
    net = np.zeros((f.shape[0], pk.n_particles, pk.dim))
    for load, fl in enumerate(f):
        np.add.at(net[load], pk.contacts[:, 1], fl)
        np.add.at(net[load], pk.contacts[:, 0], -fl)
    interior = ~held & (pk.contacts_per_particle > 0)
    assert np.abs(net[:, interior]).max() <= 1e-9 * np.abs(f).max()
    assert np.abs(net[:, held]).max() > 1e-6 * np.abs(f).max()  # the boundary is loaded
    # mean stress of a load case is C : strain (the stress and energy forms agree)
    assert float(disp["stress_energy_mismatch"]) <= 1e-9


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ({"boundary": "fixed"}, "option boundary='fixed' is not accepted"),
        ({"boundary": "displacement", "boundary_layer": -1.0}, "option boundary_layer=-1.0"),
        ({"boundary": "displacement", "boundary_layer": "thick"}, "boundary_layer='thick'"),
        ({"boundary": "displacement", "boundary_rotation": "locked"}, "rotation='locked'"),
    ],
)
def test_bad_boundary_options_name_the_value(params, match):
    with pytest.raises(ParameterError, match=match):
        run(hexagonal(2, 2), **params)


def test_wall_distances_of_a_sheared_cell():
    """Distances are perpendicular to the faces, whatever the cell's shape."""
    cell = np.array([[4.0, 1.0], [0.0, 3.0]])  # lattice vectors a1 = (4, 0), a2 = (1, 3)
    rng = np.random.default_rng(0)
    pos = rng.uniform(0.05, 0.95, (20, 2)) @ cell.T
    pk = Packing(pos, np.full(20, 0.01), cell, np.zeros((0, 2), int), np.zeros((0, 2), int))
    a1, a2 = cell[:, 0], cell[:, 1]

    def line(x, v):  # distance of x from the line through 0 along v
        return np.abs(x[:, 0] * v[1] - x[:, 1] * v[0]) / np.linalg.norm(v)

    expect = np.min([line(pos, a2), line(pos - a1, a2), line(pos, a1), line(pos - a2, a1)], axis=0)
    np.testing.assert_allclose(wall_distances(pk), expect, rtol=0, atol=1e-12)
    assert np.array_equal(boundary_particles(pk, 0.5), expect <= 0.5)


def test_cli_option_boundary_displacement(capsys, tmp_path):
    pk = lattice_network(300, seed=7)
    path = tmp_path / "p.nc"
    gio.write_packing(pk, path)
    args = ["moduli", str(path), "--kn", "1", "--ks-kn", "0.1", "--no-fields", "--json"]
    assert main([*args, "--option", "boundary=displacement"]) == 0
    disp = json.loads(capsys.readouterr().out)
    assert main(args) == 0
    per = json.loads(capsys.readouterr().out)
    assert disp["diagnostics"]["n_boundary_particles"] > 0
    assert per["diagnostics"]["n_boundary_particles"] == 0
    assert disp["diagnostics"] != per["diagnostics"]


@pytest.mark.parametrize("rotation", ["free", "affine"])
@pytest.mark.parametrize("preconditioner", ["amg", "two-level"])
def test_factorised_and_iterative_solves_agree(rotation, preconditioner):
    """The held layer (its prescribed rotations on the right-hand side, its particles out of
    the unknowns) is the same problem for the factor and for either iterative route."""
    pk = lattice_network(400, seed=3)
    direct = stiffness(run(pk, 0.1, boundary_rotation=rotation, **DISP))
    iterative = stiffness(
        run(pk, 0.1, boundary_rotation=rotation, solver="iterative",
            preconditioner=preconditioner, max_iterations=2000, **DISP)
    )  # fmt: skip
    assert np.abs(direct - iterative).max() <= 1e-9 * np.abs(direct).max()
