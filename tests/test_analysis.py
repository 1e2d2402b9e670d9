"""Field analysis: cell histograms (Figs 4-5) and directional Fourier coefficients (eqn 75)."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from conftest import disk_network, sphere_network
from granmod.analysis import (
    cell_histograms,
    component,
    contact_angles,
    directional_distribution,
    fourier_coefficients,
    fourier_series,
)
from granmod.calculators import compute_moduli
from granmod.errors import ParameterError
from granmod.packing import Packing


def _star(k: int, offset: float = 0.1) -> Packing:
    """A central disk bonded to ``k`` small disks at equally spaced angles."""
    R, r = 1.0, 0.5 * np.pi / k
    ang = offset + 2 * np.pi * np.arange(k) / k
    pos = np.vstack([[5.0, 5.0], 5.0 + (R + r) * np.stack([np.cos(ang), np.sin(ang)], 1)])
    radii = np.r_[R, np.full(k, r)]
    con = np.stack([np.zeros(k, int), np.arange(1, k + 1)], 1)
    return Packing(pos, radii, [10.0, 10.0], con)


def _fake(packing: Packing, qn, qt) -> xr.Dataset:
    return xr.Dataset(
        {
            "normal_displacement": (("load", "contact"), qn[None]),
            "tangential_displacement": (("load", "contact"), qt[None]),
        },
        coords={"load": ["paper"]},
    )


COEF = {"C": 0.7, "a2": -0.8, "b2": 0.15, "a4": 0.2, "b4": -0.05}


def _eqn75(theta, c):
    return (
        c["C"]
        / (2 * np.pi)
        * (
            1
            + c["a2"] * np.cos(2 * theta)
            + c["b2"] * np.sin(2 * theta)
            + c["a4"] * np.cos(4 * theta)
            + c["b4"] * np.sin(4 * theta)
        )
    )


def test_projection_recovers_known_coefficients():
    """Density weighting: with equally spaced contacts, values q = 2pi delta(theta) give the
    coefficients of delta back exactly (C = mean q); a contact flipped a<->b changes
    nothing."""
    p = _star(40)
    th = contact_angles(p)
    q = 2 * np.pi * _eqn75(th, COEF)
    got = fourier_coefficients(_fake(p, q, q), p)
    for k, v in COEF.items():
        assert got[k] == pytest.approx(v, abs=1e-13)
    assert got["C"] == pytest.approx(q.mean(), rel=1e-14)
    flipped = p.with_contacts(p.contacts[:, ::-1])
    got2 = fourier_coefficients(_fake(flipped, q, q), flipped)
    for k in COEF:
        assert got2[k] == pytest.approx(got[k], abs=1e-13)


def test_fourier_series_is_eqn75():
    """The one evaluation of eqn 75: the written-out series, from a mapping or a sequence;
    its mean over a period times 2 pi is C (the harmonics integrate to zero)."""
    theta = np.linspace(0, 2 * np.pi, 97, endpoint=False)
    np.testing.assert_allclose(fourier_series(COEF, theta), _eqn75(theta, COEF), rtol=1e-14)
    seq = [COEF[k] for k in ("C", "a2", "b2", "a4", "b4")]
    np.testing.assert_array_equal(fourier_series(seq, theta), fourier_series(COEF, theta))
    assert fourier_series(COEF, theta).mean() * 2 * np.pi == pytest.approx(COEF["C"], rel=1e-14)
    with pytest.raises(ParameterError, match="coefficients"):
        fourier_series(seq[:4], theta)


@pytest.mark.parametrize("weighting", ["density", "average"])
def test_binned_fits_agree_with_projection(weighting):
    p = _star(720, offset=0.003)
    q = 2 * np.pi * _eqn75(contact_angles(p), COEF)
    got = fourier_coefficients(_fake(p, q, q), p, weighting=weighting, method="lstsq", bins=36)
    for k, v in COEF.items():
        assert got[k] == pytest.approx(v, abs=2e-2)
    dd = directional_distribution(_fake(p, q, q), p, weighting=weighting, bins=36)
    # the distribution integrates to C (isotropic fabric: both weightings)
    total = dd["distribution"].sum() * (2 * np.pi / 36)
    assert float(total) == pytest.approx(COEF["C"], rel=2e-2)
    assert np.abs(dd["fit"] - dd["distribution"]).max() < 0.02 * COEF["C"]


def test_uniform_strain_isotropic_limits():
    """Uniform strain eps_yy on an isotropic set of equal branches: normal a2 = -1,
    shear magnitude a4 = -2/3 (the paper's uniform-strain row of Table 2, ideal fabric)."""
    p = _star(720)
    ds = compute_moduli(p, "uniform", kn=1.0, ks_kn=0.5)
    cn = fourier_coefficients(ds, p, "normal_displacement")
    ct = fourier_coefficients(ds, p, "tangential_displacement")
    assert cn["a2"] == pytest.approx(-1.0, abs=1e-12)
    assert abs(cn["b2"]) < 1e-12
    assert abs(cn["a4"]) < 1e-12
    assert ct["a4"] == pytest.approx(-2 / 3, abs=1e-3)
    assert abs(ct["a2"]) < 1e-12
    l = p.distances[0]
    assert cn["C"] == pytest.approx(1e-4 * l / 2, rel=1e-12)  # mean eps l sin^2


@pytest.mark.parametrize("method", ["uniform", "local", "sc"])
def test_on_results(method):
    """Real results: C is the contact mean, coefficients finite, distribution consistent."""
    p = disk_network(seed=1, jitter=0.1, gap=0.2)
    ds = compute_moduli(p, method, kn=1.0, ks_kn=0.1)
    c = fourier_coefficients(ds, p)
    assert c["C"] == pytest.approx(float(ds["normal_displacement"].sel(load="paper").mean()))
    assert all(np.isfinite(v) for v in c.values())
    assert c["a2"] < 0  # extension along y opens the vertical contacts most


def test_histograms():
    p = disk_network(seed=2, jitter=0.1, gap=0.2)
    ds = compute_moduli(p, "sc", kn=1.0, ks_kn=0.1)
    h = cell_histograms(ds, "cell_stress")
    assert list(h["component"].values) == ["xx", "yy", "xy_sym"]
    np.testing.assert_allclose(h["percent"].sum("bin"), 100.0)
    hv = cell_histograms(ds, "cell_stress", weights="volume")
    sig = ds["mean_stress"].sel(load="paper").values
    np.testing.assert_allclose(hv["mean"].values[:2], np.diag(sig), rtol=1e-9, atol=1e-15)
    hs = cell_histograms(ds, "cell_strain", bins=np.linspace(-3e-4, 3e-4, 25))
    assert list(hs["component"].values) == ["xx", "yy", "gamma_xy"]
    np.testing.assert_allclose(hs["bin_edges"].values[0], np.linspace(-3e-4, 3e-4, 25))
    # uniform strain: every cell has the applied strain -> one bin holds 100 %
    hu = cell_histograms(
        compute_moduli(p, "uniform", kn=1.0, ks_kn=0.1),
        "cell_strain",
        bins=np.linspace(-3e-4, 3e-4, 25),
    )
    np.testing.assert_allclose(hu["percent"].max("bin").values, 100.0, rtol=1e-13)


def test_3d_histograms_and_2d_only_fourier():
    p = sphere_network(seed=3)
    ds = compute_moduli(p, "local", kn=1.0, ks_kn=0.2)
    h = cell_histograms(ds, "cell_stress")
    assert list(h["component"].values) == ["xx", "yy", "zz", "yz_sym", "xz_sym", "xy_sym"]
    with pytest.raises(ParameterError, match="2D"):
        fourier_coefficients(ds, p)


def test_components():
    t = np.arange(4.0).reshape(2, 2)
    assert component(t, "xy") == 1.0
    assert component(t, "xy_sym") == 1.5
    assert component(t, "gamma_xy") == 3.0
    with pytest.raises(ParameterError, match="component"):
        component(t, "xz")


def test_discrete_results_analysed_alike():
    """The discrete dataset has the same variables: histograms and eqn 75 work on it."""
    p = disk_network(seed=4, jitter=0.1, gap=0.2)
    ds = compute_moduli(p, "discrete", kn=1.0, ks_kn=0.1)
    c = fourier_coefficients(ds, p)
    assert c["C"] == pytest.approx(float(ds["normal_displacement"].sel(load="paper").mean()))
    h = cell_histograms(ds, "cell_stress")
    np.testing.assert_allclose(h["percent"].sum("bin"), 100.0)
