"""The contract every registered method meets (granmod.calculators.METHODS).

Parametrised over the registry, so a new method is held to it without a line here: the
result layout and units, a symmetric (and, where the tensor is an energy, positive
semi-definite) Voigt stiffness, invariance under rotation of the packing, under a rigid
translation (every particle replaced by a periodic image of itself), under relabelling of
the particles and under a change of the length scale, and the exact lattice values
(docs/theory.md §11), where uniform strain is the exact solution.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import disk_network, sphere_network
from granmod.calculators import METHODS, get_calculator
from granmod.lattices import fcc, hexagonal, simple_cubic, square
from granmod.laws import LinearContactLaw
from granmod.packing import Packing
from granmod.periodic import wrap_into_cell
from granmod.results import unit_of
from granmod.tensors import VOIGT_NAMES, rotate_stiffness, rotation_matrix

ALL = sorted(METHODS)
#: Methods whose effective tensor is not an energy of a trial field and so need not be
#: positive semi-definite or major-symmetric: the cluster estimate's default ``form="stress"``
#: (docs/theory.md §6). Every other method must be both.
NOT_AN_ENERGY = {"cluster"}
#: Methods whose tensor minimises the spring energy over a space of trial fields that
#: contains the affine one, hence bounded above by uniform strain (docs/theory.md §9).
BOUNDED = [m for m in ("discrete", "krylov") if m in METHODS]
LAW = LinearContactLaw(2.0, 0.6)
RTOL = 1e-9
#: Options under which a method's tensor is a property of the packing alone: an iterative
#: estimate stopped at ``rtol`` depends on its preconditioner (whose aggregates, for
#: ``krylov``, are boxes of the cell) within that ``rtol``; converged, it is discrete's.
CONVERGED = {"krylov": {"rtol": 1e-11}}


def voigt(method, packing, law=LAW, **kw):
    calc = get_calculator(method, law, **kw).compute(packing, fields=False)
    return calc.result["stiffness_voigt"].values


def _scale(C):
    return np.abs(C).max()


@pytest.fixture(scope="module")
def net2():
    return disk_network(5, 3, seed=31, gap=0.2)  # z about 5: rigid, irregular


@pytest.fixture(scope="module")
def net3():
    return sphere_network(2, seed=32, gap=0.15)


def _net(request, dim):
    return request.getfixturevalue("net2" if dim == 2 else "net3")


# ----------------------------------------------------------------------------- layout
@pytest.mark.parametrize("method", ALL)
def test_result_layout_and_units(method):
    p = disk_network(4, 2, seed=3, gap=0.2, length_unit="mm")
    law = LinearContactLaw(1750.0, 175.0, unit="kN/m")
    ds = get_calculator(method, law).compute(p, fields=True).result
    d, nv = 2, len(VOIGT_NAMES[2])
    assert ds.attrs["method"] == method
    assert ds["stiffness"].shape == (d * d, d * d)
    assert ds["stiffness_voigt"].dims == ("voigt_i", "voigt_j")
    assert ds["stiffness_voigt"].shape == (nv, nv)
    assert list(ds["voigt_i"].values) == list(VOIGT_NAMES[2])
    stiff = unit_of("stiffness", "kN/m", "mm", d)
    for name in ("stiffness", "stiffness_voigt", "bulk_modulus", "shear_modulus", "c2222"):
        assert ds[name].attrs["units"] == stiff, name
        assert np.all(np.isfinite(ds[name].values)), name
    # the fields of every load case, on the packing's particles and contacts
    n_load = ds.sizes["load"]
    assert ds["mean_stress"].shape == (n_load, d, d)
    assert ds["mean_stress"].attrs["units"] == unit_of("stress", "kN/m", "mm", d)
    assert ds["cell_stress"].sizes["particle"] == p.n_particles
    assert ds["contact_force"].sizes["contact"] == p.n_contacts
    assert ds["relative_displacement"].attrs["units"] == "mm"
    # the mean stress of each load case is the stiffness applied to its strain
    eps = ds["applied_strain"].values.reshape(n_load, d * d)
    sig = eps @ ds["stiffness"].values.T
    sym = 0.5 * (sig.reshape(n_load, d, d) + sig.reshape(n_load, d, d).transpose(0, 2, 1))
    ms = ds["mean_stress"].values
    ms_sym = 0.5 * (ms + ms.transpose(0, 2, 1))
    np.testing.assert_allclose(ms_sym, sym, atol=1e-8 * np.abs(sym).max())


# ------------------------------------------------------------------------ symmetry, PSD
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("method", ALL)
def test_symmetric_and_positive_semidefinite(request, method, dim):
    Cv = voigt(method, _net(request, dim))
    assert np.all(np.isfinite(Cv))
    if method in NOT_AN_ENERGY:
        return
    np.testing.assert_allclose(Cv, Cv.T, atol=RTOL * _scale(Cv))
    assert np.linalg.eigvalsh(0.5 * (Cv + Cv.T)).min() > -RTOL * _scale(Cv)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("method", BOUNDED)
def test_never_stiffer_than_uniform_strain(request, method, dim):
    """Uniform strain is the energy of the trial field zero: an upper bound of every method
    whose tensor is the minimum energy over a space of trial fields (docs/theory.md §9)."""
    p = _net(request, dim)
    upper = voigt("uniform", p)
    gap = upper - voigt(method, p)
    assert np.linalg.eigvalsh(0.5 * (gap + gap.T)).min() > -RTOL * _scale(upper)


# ------------------------------------------------------------------------ invariances
def _rotated(p: Packing, Q):
    return Packing(
        p.positions @ Q.T,
        p.radii,
        Q @ p.cell,
        p.contacts,
        p.shifts,
        gap_tolerance=p.gap_tolerance,
        length_unit=p.length_unit,
    )


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("method", ALL)
def test_rotating_the_packing_rotates_the_stiffness(request, method, dim):
    p = _net(request, dim)
    Q = rotation_matrix(dim, 0.7 if dim == 2 else [0.3, -0.5, 0.9])
    opts = CONVERGED.get(method, {})
    calc = get_calculator(method, LAW, **opts)
    C = calc.compute(p, fields=False).stiffness
    C_rot = get_calculator(method, LAW, **opts).compute(_rotated(p, Q), fields=False).stiffness
    np.testing.assert_allclose(C_rot, rotate_stiffness(C, Q), atol=RTOL * _scale(C))


@pytest.mark.parametrize("method", ALL)
def test_own_images_and_relabelling_change_nothing(net2, method):
    """A rigid translation moves particles across the cell faces: each is then replaced by
    its own periodic image (shifts adjusted). Neither that nor a relabelling of particles
    and contacts changes the stiffness."""
    p = net2
    moved, image = wrap_into_cell(p.positions + p.cell @ [0.37, 0.61], p.cell)
    assert np.any(image)  # some particles really were replaced by an image
    con = p.contacts
    shifts = p.shifts + image[con[:, 1]] - image[con[:, 0]]
    rng = np.random.default_rng(5)
    perm = rng.permutation(p.n_particles)
    inv = np.argsort(perm)
    order = rng.permutation(p.n_contacts)
    q = Packing(
        moved[perm],
        p.radii[perm],
        p.cell,
        inv[con][order],
        shifts[order],
        gap_tolerance=p.gap_tolerance,
        length_unit=p.length_unit,
    )
    opts = CONVERGED.get(method, {})
    C = voigt(method, p, **opts)
    np.testing.assert_allclose(voigt(method, q, **opts), C, atol=RTOL * _scale(C))
    if opts:  # stopped early, the moved copy's tensor is within the estimate's error
        ds = get_calculator(method, LAW).compute(q, fields=False).result
        err = np.linalg.norm(ds["stiffness_voigt"].values - C) / np.linalg.norm(C)
        assert err <= float(ds["error_estimate"]) <= 1e-2  # the default rtol


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("method", ALL)
def test_length_and_stiffness_scales(request, method, dim):
    """Lengths times s: C times s**(2 - d) (a 2D stress is a force per length); stiffnesses
    times k: C times k."""
    p = _net(request, dim)
    s, k = 3.7, 0.25
    big = Packing(
        p.positions * s,
        p.radii * s,
        p.cell * s,
        p.contacts,
        p.shifts,
        gap_tolerance=p.gap_tolerance,
        length_unit=p.length_unit,
    )
    C = voigt(method, p)
    np.testing.assert_allclose(voigt(method, big), C * s ** (2 - dim), atol=RTOL * _scale(C))
    soft = LinearContactLaw(LAW.kn * k, LAW.ks * k)
    np.testing.assert_allclose(voigt(method, p, soft), k * C, atol=RTOL * k * _scale(C))


# --------------------------------------------------------------------------- lattices
def _affine_voigt(p: Packing, law: LinearContactLaw):
    """Independent oracle: C_ijkl = (1/V) sum_c l_i K_jl l_k in Voigt form."""
    from granmod.tensors import full_to_voigt_stiffness

    l = p.branch_vectors
    n = l / np.linalg.norm(l, axis=1)[:, None]
    d = p.dim
    K = law.kn * n[:, :, None] * n[:, None, :] + law.ks * (
        np.eye(d) - n[:, :, None] * n[:, None, :]
    )
    C = np.einsum("ci,cjl,ck->ijkl", l, K, l) / p.volume
    return full_to_voigt_stiffness(C.reshape(d * d, d * d))


@pytest.mark.parametrize("method", ALL)
def test_exact_on_the_lattices(method):
    """Hexagonal K = (sqrt 3/2) Kn, G = (sqrt 3/4)(Kn + Ks); square C11 = Kn, C12 = 0,
    C66 = Ks/2; in 3D every method equals the affine value on simple cubic and fcc."""
    kn, ks = float(LAW.kn), float(LAW.ks)
    hexa = get_calculator(method, LAW).compute(hexagonal(3, 2), fields=False).result
    assert float(hexa["bulk_modulus"]) == pytest.approx(np.sqrt(3) / 2 * kn, rel=1e-9)
    assert float(hexa["shear_modulus"]) == pytest.approx(np.sqrt(3) / 4 * (kn + ks), rel=1e-9)
    Cv = voigt(method, square(3, 3))
    np.testing.assert_allclose(Cv, np.diag([kn, kn, ks / 2]), atol=1e-9 * kn)
    for lattice in (simple_cubic(2), fcc(1)):
        expected = _affine_voigt(lattice, LAW)
        np.testing.assert_allclose(voigt(method, lattice), expected, atol=1e-9 * kn)
