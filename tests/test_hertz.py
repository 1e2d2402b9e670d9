"""The Hertz-Mindlin contact law and per-contact stiffness arrays in every method."""

from __future__ import annotations

import json

import numpy as np
import pytest

from granmod import io as gio
from granmod.calculators import METHODS, compute_moduli
from granmod.cli import main
from granmod.errors import GranmodWarning, ParameterError
from granmod.generate import SizeDistribution, generate_packing
from granmod.lattices import simple_cubic, square
from granmod.laws import (
    HertzMindlinLaw,
    hertz_energy,
    hertz_moduli,
    hertz_normal_force,
    law_from_attrs,
)


def swollen(p, factor):
    """``p`` with every radius multiplied by ``factor`` (the touching contacts now overlap)."""
    return p.replace(radii=p.radii * factor)


# ------------------------------------------------------------------ the law itself
@pytest.mark.parametrize("nu", [-0.5, 0.0, 0.25, 0.49])
def test_contact_moduli_and_the_stiffness_ratio(nu):
    e = 70e3
    estar, gstar = hertz_moduli(e, nu)
    # Johnson: 1/E* = 2 (1 - nu^2)/E and 1/G* = 2 (2 - nu)(1 + nu)/E... with G = E/(2(1+nu)):
    g = e / (2 * (1 + nu))
    assert estar == pytest.approx(g / (1 - nu))
    assert gstar == pytest.approx(g / (2 * (2 - nu)))
    law = HertzMindlinLaw(e, nu)
    kn, ks = law.contact_stiffnesses(np.array([1e-4, 4e-3]), np.array([0.5, 0.25]))
    np.testing.assert_allclose(ks / kn, 2 * (1 - nu) / (2 - nu), rtol=1e-14)
    np.testing.assert_allclose(kn, 2 * estar * np.sqrt([0.5e-4, 1e-3]), rtol=1e-14)


def test_force_is_the_energy_derivative_and_kn_the_force_derivative():
    estar, rstar = 3.0, 0.37
    delta = np.linspace(1e-4, 2e-2, 7)
    h = 1e-5 * delta
    dV = (hertz_energy(delta + h, rstar, estar) - hertz_energy(delta - h, rstar, estar)) / (2 * h)
    F = hertz_normal_force(delta, rstar, estar)
    np.testing.assert_allclose(dV, F, rtol=1e-7)
    dF = hertz_normal_force(delta + h, rstar, estar) - hertz_normal_force(delta - h, rstar, estar)
    kn, _ = HertzMindlinLaw(2 * estar * (1 - 0.09), 0.3).contact_stiffnesses(delta, rstar)
    np.testing.assert_allclose(kn, 2 * estar * np.sqrt(rstar * delta), rtol=1e-14)
    np.testing.assert_allclose(dF / (2 * h), kn, rtol=1e-6)
    assert hertz_normal_force(-1e-3, rstar, estar) == 0.0
    assert hertz_energy(-1e-3, rstar, estar) == 0.0


@pytest.mark.parametrize(
    ("young", "poisson", "match"),
    [
        (0.0, 0.3, "young must be a positive finite modulus, got 0.0"),
        (-1.0, 0.3, "young must be a positive finite modulus, got -1.0"),
        (np.inf, 0.3, "young must be a positive finite modulus"),
        (1.0, 0.5, r"poisson must lie in \(-1, 0.5\), got 0.5"),
        (1.0, -1.0, r"poisson must lie in \(-1, 0.5\), got -1.0"),
        (1.0, "x", "young and poisson must be numbers"),
    ],
)
def test_bad_material_is_refused(young, poisson, match):
    with pytest.raises(ParameterError, match=match):
        HertzMindlinLaw(young, poisson)


def test_absurd_or_negative_overlaps_are_refused_naming_the_contact():
    law = HertzMindlinLaw(1.0, 0.2)
    with pytest.raises(ParameterError, match=r"overlap of contact 1 is .* = 0.2 R\*, above 0.1"):
        law.contact_stiffnesses([1e-3, 0.1], [1.0, 0.5])
    with pytest.raises(ParameterError, match=r"overlap of contact 0 is -0\.001"):
        law.contact_stiffnesses([-1e-3], [1.0])
    with pytest.raises(ParameterError, match="overlap of contact 0 is nan"):
        law.contact_stiffnesses([np.nan], [1.0])
    p = swollen(square(2, 2), 1.06)  # delta / R* = 0.12 / 0.265 > 0.1
    with pytest.raises(ParameterError, match=r"above 0.1 R\*"):
        compute_moduli(p, "uniform", law="hertz-mindlin", young=1.0, poisson=0.2)


def test_law_round_trips_through_packing_attrs():
    law = HertzMindlinLaw(2.5, 0.3, unit="GPa")
    again = law_from_attrs(law.as_attrs())
    assert (again.young, again.poisson, again.unit) == (2.5, 0.3, "GPa")
    assert law_from_attrs({}) is None
    with pytest.raises(ParameterError, match="without 'poisson'"):
        law_from_attrs({"contact_law": "hertz-mindlin", "young": 1.0})


# ------------------------------------------------------------------ lattices: closed forms
@pytest.mark.parametrize("method", ["discrete", "uniform"])
def test_square_lattice_of_pressed_disks(method):
    """Square lattice, spacing a = 1: C11 = Kn, C12 = 0, C66 = Ks/2 with the Hertz Kn, Ks."""
    E, nu, factor = 10.0, 0.3, 1.01
    p = swollen(square(2, 2), factor)
    ds = compute_moduli(p, method, law="hertz-mindlin", young=E, poisson=nu)
    r = 0.5 * factor
    delta, rstar = 2 * r - 1.0, r / 2
    estar, gstar = hertz_moduli(E, nu)
    kn, ks = 2 * estar * np.sqrt(rstar * delta), 8 * gstar * np.sqrt(rstar * delta)
    C = ds["stiffness_voigt"].values
    np.testing.assert_allclose(C, np.diag([kn, kn, ks / 2]), rtol=1e-9, atol=1e-12 * kn)
    # mean stress P = (1 / (d V)) sum F |l| = F for a = 1, two contacts per disk
    force = 4 / 3 * estar * np.sqrt(rstar) * delta**1.5
    assert ds.attrs["hertz_mean_stress"] == pytest.approx(force, rel=1e-12)
    assert ds.attrs["contact_law"] == "hertz-mindlin"
    np.testing.assert_allclose(ds["contact_kn"], kn, rtol=1e-12)
    np.testing.assert_allclose(ds["overlap"], delta, rtol=1e-9)


def test_simple_cubic_lattice_of_pressed_spheres_and_units():
    """Simple cubic, spacing a = 1: C11 = Kn / a, C44 = Ks / (2 a); 3D moduli in E's unit."""
    E, nu, factor = 5.0, 0.2, 1.004
    p = swollen(simple_cubic(2), factor).replace(length_unit="mm")
    ds = compute_moduli(p, "discrete", law="hertz-mindlin", young=E, poisson=nu,
                        stiffness_unit="GPa")  # fmt: skip
    r = 0.5 * factor
    a_c = np.sqrt(r / 2 * (2 * r - 1))
    estar, gstar = hertz_moduli(E, nu)
    C = ds["stiffness_voigt"].values
    np.testing.assert_allclose(np.diag(C)[:3], 2 * estar * a_c, rtol=1e-9)
    np.testing.assert_allclose(np.diag(C)[3:], 4 * gstar * a_c, rtol=1e-9)
    assert ds["stiffness_voigt"].attrs["units"] == "GPa"


def test_non_overlapping_contacts_are_dropped_with_a_warning():
    p = swollen(square(2, 2), 1.01)
    # open the gap of one contact: move particle 0 away from its neighbour along x
    gaps = p.gaps.copy()
    assert np.all(gaps < 0)
    apart = p.replace(radii=np.where(np.arange(4) == 0, 0.49, p.radii))
    n_gap = int(np.count_nonzero(apart.gaps >= 0))
    assert n_gap == 4
    with pytest.warns(GranmodWarning, match="4 of 8 bonded contacts do not overlap"):
        ds = compute_moduli(apart, "uniform", law="hertz-mindlin", young=1.0, poisson=0.25)
    assert ds.attrs["hertz_removed_contacts"] == 4
    assert ds.attrs["n_contacts"] == 4
    touching = square(2, 2)  # every pair just touches: none carries a Hertz stiffness
    with pytest.raises(ParameterError, match="none of the 8 contacts overlaps"):
        compute_moduli(touching, "uniform", law="hertz-mindlin", young=1.0, poisson=0.25)


def test_linear_law_is_unchanged_and_refuses_material():
    p = square(2, 2)
    ds = compute_moduli(p, "uniform", kn=3.0, ks_kn=0.5)
    np.testing.assert_allclose(ds["stiffness_voigt"].values, np.diag([3.0, 3.0, 0.75]))
    assert "contact_law" not in ds.attrs
    with pytest.raises(ParameterError, match="young and poisson are for law 'hertz-mindlin'"):
        compute_moduli(p, "uniform", kn=1.0, young=1.0)
    with pytest.raises(ParameterError, match="law must be 'linear' or 'hertz-mindlin'"):
        compute_moduli(p, "uniform", law="hooke")
    with pytest.raises(ParameterError, match="needs young and poisson"):
        compute_moduli(swollen(p, 1.01), "uniform", law="hertz-mindlin")


def test_material_recorded_in_the_packing_is_reused():
    p = swollen(square(2, 2), 1.01)
    p.attrs.update(HertzMindlinLaw(4.0, 0.1, unit="GPa").as_attrs())
    a = compute_moduli(p, "uniform", law="hertz-mindlin")
    b = compute_moduli(p, "uniform", law="hertz-mindlin", young=4.0, poisson=0.1)
    np.testing.assert_array_equal(a["stiffness_voigt"].values, b["stiffness_voigt"].values)
    assert a.attrs["young_unit"] == "GPa"
    c = compute_moduli(p, "uniform", law="hertz-mindlin", young=8.0)  # poisson from the file
    np.testing.assert_allclose(c["stiffness_voigt"].values, 2 * a["stiffness_voigt"].values)


# ------------------------------------------------------------------ per-contact arrays
@pytest.fixture(scope="module")
def small_packing():
    return generate_packing(
        SizeDistribution.uniform(0.4, 0.6, 40), void_ratio=0.2, coordination=4.4, seed=3
    )


@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_method_takes_per_contact_stiffness_in_contact_order(method, small_packing):
    """Per-contact Kn, Ks follow their contacts: permuting both leaves C unchanged, while
    a mismatched order (the arrays reversed) changes it."""
    p = small_packing
    rng = np.random.default_rng(0)
    kn = rng.uniform(0.3, 3.0, p.n_contacts)
    ratio = rng.uniform(0.2, 0.9, p.n_contacts)
    a = compute_moduli(p, method, kn=kn, ks_kn=ratio, fields=False)
    perm = rng.permutation(p.n_contacts)
    q = p.with_contacts(p.contacts[perm], p.shifts[perm])
    b = compute_moduli(q, method, kn=kn[perm], ks_kn=ratio[perm], fields=False)
    Ca, Cb = a["stiffness_voigt"].values, b["stiffness_voigt"].values
    np.testing.assert_allclose(Cb, Ca, rtol=1e-9, atol=1e-12 * np.abs(Ca).max())
    c = compute_moduli(p, method, kn=kn[::-1], ks_kn=ratio[::-1], fields=False)
    assert np.abs(c["stiffness_voigt"].values - Ca).max() > 1e-3 * np.abs(Ca).max()
    with pytest.raises(ParameterError, match=f"kn has 3 values for {p.n_contacts} contacts"):
        compute_moduli(p, method, kn=kn[:3], ks_kn=0.5, fields=False)


def test_uniform_with_per_contact_stiffness_is_the_contact_sum(small_packing):
    """Uniform strain: C_ijkl = (1/V) sum_c l_i K_jl l_k with each contact's own K (eqn 34)."""
    p = small_packing
    rng = np.random.default_rng(1)
    kn, ks = rng.uniform(0.5, 2.0, p.n_contacts), rng.uniform(0.1, 0.5, p.n_contacts)
    ds = compute_moduli(p, "uniform", kn=kn, ks_kn=ks / kn)
    n, l = p.normals, p.branch_vectors
    K = kn[:, None, None] * n[:, :, None] * n[:, None, :] + ks[:, None, None] * (
        np.eye(2) - n[:, :, None] * n[:, None, :]
    )
    C = np.einsum("ci,cjl,ck->ijkl", l, K, l) / p.volume
    # the non-symmetric-strain tensor stored as (k*d + l) rows: C[i, j, k, l] -> [(i j), (k l)]
    np.testing.assert_allclose(ds["stiffness"].values, C.reshape(4, 4), rtol=1e-12)


def test_hertz_methods_agree_on_a_pressed_random_packing():
    """On a compressed random packing (every bonded pair overlaps) the Hertz stiffnesses go
    through the methods; discrete is below uniform strain as a quadratic form."""
    with pytest.warns(GranmodWarning, match="left without a bond"):  # z below touching
        pressed = generate_packing(
            SizeDistribution.uniform(0.4, 0.6, 40), void_ratio=0.18, coordination=4.0, seed=3
        )
    assert np.all(pressed.gaps < 0)
    hz = {"law": "hertz-mindlin", "young": 1e3, "poisson": 0.25}
    out = {m: compute_moduli(pressed, m, fields=False, **hz) for m in ("uniform", "discrete")}
    diff = out["uniform"]["stiffness_voigt"].values - out["discrete"]["stiffness_voigt"].values
    assert np.linalg.eigvalsh(0.5 * (diff + diff.T)).min() > -1e-9 * np.abs(diff).max()
    assert float(out["discrete"]["bulk_modulus"]) < float(out["uniform"]["bulk_modulus"])


# ------------------------------------------------------------------ command line
def test_cli_moduli_with_hertz_mindlin(capsys, tmp_path):
    path = gio.write_packing(swollen(square(2, 2), 1.01), tmp_path / "p.nc")
    argv = ["moduli", str(path), "--law", "hertz-mindlin", "--young", "10", "--poisson", "0.3",
            "--method", "uniform", "--json"]  # fmt: skip
    assert main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    api = compute_moduli(swollen(square(2, 2), 1.01), "uniform", law="hertz-mindlin",
                         young=10.0, poisson=0.3)  # fmt: skip
    np.testing.assert_allclose(data["stiffness_voigt"], api["stiffness_voigt"].values)
    assert data["contact_law"]["contact_law"] == "hertz-mindlin"
    assert data["contact_law"]["young"] == 10.0
    assert data["stiffness_unit"] == "MPa*1"
    for bad, msg in [
        (["--law", "hertz-mindlin", "--kn", "1"], "--kn: law hertz-mindlin takes"),
        (["--kn", "1"], "law linear needs --ks-kn"),
        (["--kn", "1", "--ks-kn", "1", "--young", "2"], "--young and --poisson are for"),
        (
            ["--law", "hertz-mindlin", "--young", "0", "--poisson", "0.3"],
            "young must be a positive finite modulus, got 0.0",
        ),
        (
            ["--law", "hertz-mindlin", "--young", "1", "--poisson", "0.6"],
            "poisson must lie in (-1, 0.5), got 0.6",
        ),
    ]:
        code = main(["moduli", str(path), "--method", "uniform", *bad])
        err = capsys.readouterr().err
        assert code in (1, 2), bad
        assert msg in err, (bad, err)


# ------------------------------------------------------------------ workflow scene config
def test_scene_law_hertz_mindlin_runs_through_run_job():
    from granmod import study as gs

    law = gs.law_parameters({"type": "hertz-mindlin", "young": 10.0, "poisson": 0.3,
                             "young_unit": "GPa", "kn": 1750.0})  # fmt: skip
    p = swollen(square(2, 2), 1.01)
    ds = gs.run_job(p, scene="s", seed=0, ks_kn=0.1, method="uniform", kn=1750.0,
                    stiffness_unit="kN/m", fields=False, law=law)  # fmt: skip
    api = compute_moduli(p, "uniform", law="hertz-mindlin", young=10.0, poisson=0.3)
    np.testing.assert_array_equal(ds["stiffness_voigt"].values, api["stiffness_voigt"].values)
    assert ds.attrs["young_unit"] == "GPa"
    assert gs.law_parameters({"kn": 2.0}) == {}
    with pytest.raises(ParameterError, match="law: type hertz-mindlin needs poisson"):
        gs.law_parameters({"type": "hertz-mindlin", "young": 1.0})
    with pytest.raises(ParameterError, match=r"law: \['young'\] need type hertz-mindlin"):
        gs.law_parameters({"young": 1.0})
    with pytest.raises(ParameterError, match=r"law\.type must be 'linear' or 'hertz-mindlin'"):
        gs.law_parameters({"type": "hooke"})
