"""Numerical soundness where users push: every test asserts a property of the result.

Packings: synthetic lattice networks (:mod:`granmod.synthetic`), regular lattices, hand-built
:class:`~granmod.packing.Packing` objects, and small jammed polydisperse packings made here
by minimising a soft-sphere overlap energy (the generator is not on main yet).
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest

from conftest import jammed_disks
from granmod.calculators import get_calculator
from granmod.errors import (
    ConvergenceError,
    MechanismWarning,
    PackingError,
    PhysicalRangeWarning,
)
from granmod.lattices import hexagonal, simple_cubic, square
from granmod.laws import LinearContactLaw
from granmod.packing import Packing
from granmod.synthetic import lattice_network

METHODS = ("discrete", "uniform", "local", "sc", "cluster")
ESTIMATES = ("uniform", "local", "sc", "cluster")


def run(method, packing, law, fields=False, **kw):
    return get_calculator(method, law, **kw).compute(packing, fields=fields).result


def voigt(method, packing, law, **kw):
    return run(method, packing, law, **kw)["stiffness_voigt"].values


def psd_gap(A, B):
    """Smallest eigenvalue of A - B relative to |B| (>= -tol means A >= B)."""
    return float(np.linalg.eigvalsh(0.5 * (A - B + (A - B).T)).min() / np.abs(B).max())


@pytest.fixture(scope="module")
def net():
    return lattice_network(120, 2, z=4.6, seed=3)


# ------------------------------------------------------------------------------ Ks / Kn
RATIOS = (0.0, 1e-12, 1e-8, 1e-4, 1e-2, 1.0, 10.0, 1e3)


@pytest.fixture(scope="module")
def ratio_sweep(net):
    out = {}
    for r in RATIOS:
        law = LinearContactLaw.from_ratio(1.0, r)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for m in METHODS:
                try:
                    out[m, r] = voigt(m, net, law)
                except ConvergenceError as exc:
                    out[m, r] = exc
        out["warned", r] = any(issubclass(w.category, PhysicalRangeWarning) for w in caught)
    return out


@pytest.mark.parametrize("method", METHODS)
def test_every_ratio_finite_and_flagged(ratio_sweep, method):
    for r in RATIOS:
        v = ratio_sweep[method, r]
        if isinstance(v, ConvergenceError):  # the only accepted failure: a clear one (sc)
            assert method == "sc", (method, r)
            assert "self-consistent" in str(v)
            continue
        assert np.all(np.isfinite(v)), (method, r)
        assert v[0, 0] > 0, (method, r)
        assert ratio_sweep["warned", r] == (r > 1)


@pytest.mark.parametrize("method", METHODS)
def test_continuous_towards_zero(ratio_sweep, method):
    """C(Ks/Kn) -> C(0): 1e-12 within 1e-8 relative, 1e-8 within 1e-5 (a linear O(Ks) effect)."""
    c0 = ratio_sweep[method, 0.0]
    for r, tol in ((1e-12, 1e-8), (1e-8, 1e-5)):
        assert np.abs(ratio_sweep[method, r] - c0).max() < tol * np.abs(c0).max(), r


def test_discrete_below_uniform_at_every_ratio(ratio_sweep):
    for r in RATIOS:
        u, d = ratio_sweep["uniform", r], ratio_sweep["discrete", r]
        assert psd_gap(u, d) > -1e-12, r
        loc = ratio_sweep["local", r]
        assert psd_gap(u, loc) > -1e-12, r  # local <= uniform (cell by cell Schur complement)


def test_sc_converged_or_clear_error(net):
    for r in (0.0, 1e-8, 1.0, 1e3):
        law = LinearContactLaw.from_ratio(1.0, r)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PhysicalRangeWarning)
            try:
                ds = run("sc", net, law)
            except ConvergenceError as exc:
                msg = str(exc)
                ds = None
        if ds is None:  # a clear error: says what did not converge
            assert "self-consistent" in msg
            continue
        assert float(ds["residual"]) < float(ds["tolerance"])
        assert float(ds["mean_concentration_error"]) < 1e-6
        assert bool(ds["symmetric_space"]) == (r == 0.0)


# ---------------------------------------------------------------------- coordination
def test_frictionless_moduli_fall_with_z_and_vanish_below_isostatic():
    """Nested networks (same seed: removing bonds from the same lattice): C(z) is monotone
    as a quadratic form; below z = 4 (2D, Ks = 0) no rigid backbone remains."""
    law = LinearContactLaw(1.0, 0.0)
    Cs, diags = [], []
    for z in (5.5, 5.0, 4.6):
        ds = run("discrete", lattice_network(150, 2, z=z, seed=5), law)
        Cs.append(ds["stiffness_voigt"].values)
        diags.append(ds)
    for hi, lo in itertools.pairwise(Cs):
        assert psd_gap(hi, lo) > -1e-12
    assert float(diags[-1]["bulk_modulus"]) < float(diags[0]["bulk_modulus"])
    floppy = lattice_network(150, 2, z=3.3, seed=5)
    with pytest.warns(MechanismWarning, match="cannot carry"):
        ds = run("discrete", floppy, law)
    assert float(ds["bulk_modulus"]) == 0.0
    assert float(ds["shear_modulus"]) == 0.0
    assert int(ds["n_floppy_modes"]) > 0
    assert int(ds["n_zero_modes"]) == 3
    # the estimates do not see the mechanism (they are not bounds from below): finite > 0
    for m in ("uniform", "local"):
        assert float(run(m, floppy, law)["bulk_modulus"]) > 0


def test_frictional_isostatic_point_is_three():
    """With Ks > 0 (rotations free) 2D networks stay rigid down to z ~ 3, not below."""
    law = LinearContactLaw(1.0, 0.5)
    k = {}
    for z in (3.9, 3.0):
        p = lattice_network(150, 2, z=z, seed=5)
        k[z] = float(run("discrete", p, law)["bulk_modulus"])
        assert abs(p.coordination - z) < 0.2
    assert k[3.0] > 0.05 * k[3.9]
    with pytest.warns(MechanismWarning):  # no rigid backbone: exactly zero, and said so
        assert (
            float(run("discrete", lattice_network(150, 2, z=2.6, seed=5), law)["bulk_modulus"])
            == 0.0
        )
    with pytest.warns(MechanismWarning):
        ds = run("discrete", lattice_network(150, 2, z=1.8, seed=5), law)
    assert float(ds["bulk_modulus"]) == 0.0
    assert int(ds["maxwell_count"]) > 0
    assert int(ds["n_floppy_modes"]) >= int(ds["maxwell_count"])


def test_collapsed_network_flagged():
    p = lattice_network(150, 2, z=2.6, seed=5)
    with pytest.warns(MechanismWarning):
        ds = run("discrete", p, LinearContactLaw(1.0, 0.5))
    assert int(ds["n_zero_modes"]) == 3


# ------------------------------------------------- rattlers, danglers, finite clusters
def _append(p: Packing, pos, radii, contacts=(), shifts=None) -> Packing:
    n0 = p.n_particles
    con = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    con = np.where(con < 0, n0 - 1 - con, con)  # negative: new particles (-1 the first)
    sh = np.zeros((len(con), p.dim), np.int64) if shifts is None else np.asarray(shifts)
    return Packing(
        np.vstack([p.positions, pos]),
        np.r_[p.radii, radii],
        p.cell,
        np.vstack([p.contacts, con]),
        np.vstack([p.shifts, sh]),
        length_unit=p.length_unit,
    )


def test_rattlers_danglers_and_a_disconnected_cluster(net):
    law = LinearContactLaw.from_ratio(1.0, 0.2)
    rng = np.random.default_rng(0)
    n_r = net.n_particles // 10  # 10 % rattlers: no contacts
    p = _append(net, rng.uniform(0, 1, (n_r, 2)) * np.diag(net.cell), np.full(n_r, 0.05))
    # a dangler: bonded to particle 0 only
    x0, r0 = net.positions[0], net.radii[0]
    p = _append(p, [x0 + np.array([r0 + 0.05, 0.0])], [0.05], [[0, -1]])
    # a disconnected triangle of three small disks
    c = np.array([0.3, 0.3]) * np.diag(net.cell)
    tri = c + 0.1 * np.array([[0, 0], [1, 0], [0.5, np.sqrt(3) / 2]])
    m = p.n_particles
    p = _append(p, tri, [0.05] * 3, [[m, m + 1], [m + 1, m + 2], [m, m + 2]])
    ref = run("discrete", net, law)
    ds = run("discrete", p, law)
    Cd = ref["stiffness_voigt"].values
    assert np.abs(ds["stiffness_voigt"].values - Cd).max() < 1e-12 * np.abs(Cd).max()
    assert int(ds["n_rattlers"]) >= n_r + 1
    assert int(ds["n_cluster_particles"]) == 3
    for m_ in ESTIMATES:
        assert np.all(np.isfinite(voigt(m_, p, law))), m_
    assert psd_gap(voigt("uniform", p, law), ds["stiffness_voigt"].values) > -1e-12
    # void cells add nothing to the volume average (eqn 34 carries 1/V, not 1/V^n)
    u0, u1 = voigt("uniform", net, law), voigt("uniform", _append(net, [[0.1, 0.1]], [0.05]), law)
    assert np.abs(u0 - u1).max() < 1e-13 * np.abs(u0).max()


# -------------------------------------------------------------------- polydispersity
POLY = {
    "mono 1:1": np.full(80, 0.5),
    "bidisperse 1:1.4": np.r_[np.full(40, 0.5), np.full(40, 0.7)],
    "bidisperse 1:20": np.r_[np.full(60, 1.0), np.full(60, 0.05)],
    "lognormal 1:20": np.clip(np.random.default_rng(1).lognormal(0.0, 0.6, 100), 0.15, 3.0),
}


@pytest.mark.parametrize("name", list(POLY))
def test_polydispersity(name):
    radii = POLY[name]
    assert radii.max() / radii.min() <= 20.0 + 1e-9
    p = jammed_disks(radii, 0.90, seed=2)
    law = LinearContactLaw.from_ratio(1.0, 0.3)
    ds = run("discrete", p, law, fields=True)
    Cd = ds["stiffness_voigt"].values
    assert float(ds["bulk_modulus"]) > 0  # over-compressed: a rigid backbone
    sig = ds["mean_stress"].sel(load="yy").values
    assert abs(sig[0, 1] - sig[1, 0]) < 1e-12 * np.abs(sig).max()  # eqn 30 symmetric
    if name == "bidisperse 1:20":  # the small disks rattle in the voids of the large ones
        assert int(ds["n_rattlers"]) >= 30
    for m in ESTIMATES:
        try:
            c = voigt(m, p, law)
        except ConvergenceError:
            assert m == "sc"
            continue
        assert np.all(np.isfinite(c))
        assert psd_gap(voigt("uniform", p, law), Cd) > -1e-12


# ----------------------------------------------------------------- tiny and degenerate
def test_single_particle_and_tiny_lattices_exact():
    """One disk bonded to its own images (square), two disks (hexagonal): all methods exact."""
    kn, ks = 3.0, 1.2
    law = LinearContactLaw(kn, ks)
    one = Packing([[0.5, 0.5]], [0.5], [1.0, 1.0], [[0, 0], [0, 0]], [[1, 0], [0, 1]])
    assert one.n_particles == 1
    hexa = hexagonal(1, 1)
    assert hexa.n_particles == 2
    for m in METHODS:
        assert voigt(m, one, law) == pytest.approx(np.diag([kn, kn, ks / 2]), abs=1e-12)
        ds = run(m, hexa, law)
        assert float(ds["bulk_modulus"]) == pytest.approx(np.sqrt(3) / 2 * kn, rel=1e-10)
        assert float(ds["shear_modulus"]) == pytest.approx(np.sqrt(3) / 4 * (kn + ks), rel=1e-10)
    sc1 = simple_cubic(1)
    for m in METHODS:  # 3D: C11 = Kn/a, C44 = Ks/(2a) with a = 1
        c = voigt(m, sc1, law)
        assert np.diag(c) == pytest.approx([kn] * 3 + [ks / 2] * 3, rel=1e-10)


def test_tiny_random_network():
    """Eight disks: a perturbed, polydisperse hexagonal cell with the lattice's bonds."""
    h = hexagonal(2, 2)
    rng = np.random.default_rng(1)
    p = h.replace(
        positions=h.positions + 0.03 * rng.normal(size=h.positions.shape),
        radii=h.radii * (1 + 0.05 * rng.uniform(-1, 1, h.n_particles)),
    )
    assert p.n_particles <= 10
    law = LinearContactLaw.from_ratio(1.0, 0.3)
    cd = voigt("discrete", p, law)
    assert np.linalg.eigvalsh(cd).min() > 0
    for m in ESTIMATES:
        assert np.all(np.isfinite(voigt(m, p, law)))
    assert psd_gap(voigt("uniform", p, law), cd) > -1e-12
    assert psd_gap(cd, voigt("uniform", h, law)) < 0  # disorder softens: discrete < lattice


@pytest.mark.parametrize("method", ["discrete", "uniform", "local", "sc", "cluster"])
def test_no_contacts_is_a_clear_error(method):
    """Nothing is defined without contacts: every method says so, naming the contacts."""
    lone = Packing([[0.2, 0.2], [0.7, 0.7]], [0.1, 0.1], [1.0, 1.0])
    with pytest.raises(PackingError, match="contacts: the packing of 2 particle"):
        run(method, lone, LinearContactLaw(1.0, 0.5))


# -------------------------------------------------------------------- scale invariance
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("method", METHODS)
def test_scale_invariance(dim, method):
    """Lengths x 1e+-6, stiffnesses x 1e+-9: 2D moduli ~ Kn (no length), 3D ~ Kn / L."""
    p = lattice_network(60 if dim == 2 else 40, dim, seed=4)
    law = LinearContactLaw.from_ratio(1.0, 0.3)
    ref = run(method, p, law, fields=True)
    C0, s0 = ref["stiffness_voigt"].values, ref["cell_stress"].sel(load="paper").values
    for length, stiff in ((1e6, 1.0), (1e-6, 1.0), (1.0, 1e9), (1.0, 1e-9), (1e-6, 1e9)):
        ds = run(method, p.scaled(length), LinearContactLaw.from_ratio(stiff, 0.3), fields=True)
        expect = stiff / length ** (dim - 2)
        C = ds["stiffness_voigt"].values / expect
        assert np.abs(C - C0).max() < 1e-10 * np.abs(C0).max(), (length, stiff)
        s = ds["cell_stress"].sel(load="paper").values / expect  # strain is dimensionless
        assert np.abs(s - s0).max() < 1e-10 * np.abs(s0).max(), (length, stiff)


# ----------------------------------------------------------------- contact geometry
def _bridge(net: Packing, angle: float) -> tuple[Packing, Packing]:
    """``net`` and ``net`` plus a bridge particle with two contacts, to particle 0 and to
    (the image of) its first neighbour j, whose branch vectors make the angle
    ``pi - angle`` (0: exactly collinear, the bridge sits at the contact point of 0 and j).
    """
    first = np.flatnonzero(net.contacts[:, 0] == 0)[0]
    j, s_j = int(net.contacts[first, 1]), net.shifts[first]
    x0 = net.positions[0]
    xj = net.positions[j] + net.cell @ s_j
    half = 0.5 * np.linalg.norm(xj - x0)
    u = (xj - x0) / (2 * half)
    mid = x0 + half * u + half * np.tan(angle / 2) * np.array([-u[1], u[0]])
    n0 = net.n_particles
    p = Packing(
        np.vstack([net.positions, mid]),
        np.r_[net.radii, 0.02],  # a small bridge: only its arms r = l R / (R_a + R_b) matter
        net.cell,
        np.vstack([net.contacts, [[0, n0], [j, n0]]]),
        np.vstack([net.shifts, [np.zeros(2, np.int64), -s_j]]),
        gap_tolerance=10.0,
        length_unit=net.length_unit,
    )
    return net, p


def test_two_contacts_and_near_parallel_contacts(net):
    """A particle with two contacts: frictionless it carries nothing (discrete unchanged);
    with Ks > 0 it stiffens the network and every method is continuous as the two contacts
    become parallel (angle 1e-9 against exactly collinear)."""
    base, p = _bridge(net, 0.3)
    law0 = LinearContactLaw(1.0, 0.0)
    C0 = voigt("discrete", base, law0)
    assert np.abs(voigt("discrete", p, law0) - C0).max() < 1e-12 * np.abs(C0).max()
    law = LinearContactLaw(1.0, 0.2)
    assert psd_gap(voigt("discrete", p, law), voigt("discrete", base, law)) > -1e-12
    _, straight = _bridge(net, 0.0)
    _, nearly = _bridge(net, 1e-9)
    for m in METHODS:
        a, b = voigt(m, straight, law), voigt(m, nearly, law)
        assert np.all(np.isfinite(a))
        assert np.abs(a - b).max() < 1e-7 * np.abs(a).max(), m
    assert psd_gap(voigt("uniform", nearly, law), voigt("discrete", nearly, law)) > -1e-12


@pytest.mark.parametrize("method", METHODS)
def test_own_image_contacts_and_tiling(net, method):
    """A periodic cell and its 2 x 2 tiling are the same material (contacts across the
    boundary, to the particle's own image in the one-particle cell)."""
    law = LinearContactLaw.from_ratio(1.0, 0.3)
    one = square(1, 1)
    assert np.all(one.contacts[:, 0] == one.contacts[:, 1])
    a, b = voigt(method, one, law), voigt(method, one.tiled(2), law)
    assert np.abs(a - b).max() < 1e-12 * np.abs(a).max()
    kw = {"k": 1} if method == "cluster" else {}
    a, b = voigt(method, net, law, **kw), voigt(method, net.tiled(2), law, **kw)
    assert np.abs(a - b).max() < 1e-9 * np.abs(a).max()
