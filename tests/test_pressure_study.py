"""The pressure study's table, exponents and figure (granmod.study.pressure)."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr

from granmod.study import pressure as sp
from granmod.walton import walton_moduli

E, NU = 70e3, 0.2
PRESSURES = [0.01, 0.1, 1.0, 10.0]


def _study(z_of_p, factor_g=1.0):
    """A study dataset whose moduli are Walton's (``uniform``) and ``factor_g`` times
    Walton's shear modulus (``discrete``) at coordination ``z_of_p(P)``."""
    scenes = [f"spheres_pressure{p!r}" for p in PRESSURES]
    phi = 0.64
    K = np.zeros((4, 1, 1, 2))
    G = np.zeros_like(K)
    for i, p in enumerate(PRESSURES):
        k, g = walton_moduli(3, z_of_p(p), phi, p, E, NU)
        K[i, 0, 0] = k
        G[i, 0, 0] = [g * factor_g, g]
    dims = ("scene", "seed", "ks_kn", "method")
    coords = {"scene": scenes, "seed": [1], "ks_kn": [0.9], "method": ["discrete", "uniform"]}
    z = np.array([[z_of_p(p)] for p in PRESSURES])
    return (
        xr.Dataset(
            {
                "bulk_modulus": (dims, K),
                "shear_modulus": (dims, G),
                "pressure": (("scene", "seed"), np.array([[p] for p in PRESSURES])),
                "coordination": (("scene", "seed"), z),
                "coordination_without_rattlers": (("scene", "seed"), z + 0.1),
                "void_ratio": (("scene", "seed"), np.full((4, 1), 1 / phi - 1)),
            },
            coords=coords,
        ),
        {s: {"young": E, "poisson": NU} for s in scenes},
        {s: 3 for s in scenes},
    )


def test_exponents_of_walton_moduli_are_one_third_at_fixed_z():
    ds, mats, dims = _study(lambda p: 6.0, factor_g=0.5)
    table = sp.pressure_table(ds, mats, dims)
    assert set(table["base"]) == {"spheres"}
    exps = sp.pressure_exponents(table).set_index("method")
    for m in ("discrete", "uniform"):
        assert exps.loc[m, "K_exponent"] == pytest.approx(1 / 3, rel=1e-10)
        assert exps.loc[m, "G_exponent"] == pytest.approx(1 / 3, rel=1e-10)
    assert exps.loc["uniform", "G_over_walton_at_P_min"] == pytest.approx(1.0, rel=1e-12)
    assert exps.loc["discrete", "G_over_walton_at_P_min"] == pytest.approx(0.5, rel=1e-12)
    assert exps.loc["discrete", "z_at_P_min"] == pytest.approx(6.1)


def test_exponents_follow_the_coordination():
    """With z ~ P^0.05 the EMT exponent of K is 1/3 + (2/3) d ln z / d ln P."""
    ds, mats, dims = _study(lambda p: 6.0 * p**0.05)
    exps = sp.pressure_exponents(sp.pressure_table(ds, mats, dims)).set_index("method")
    assert exps.loc["uniform", "K_exponent"] == pytest.approx(1 / 3 + 2 / 3 * 0.05, rel=1e-10)


def test_pressure_figure_has_log_axes_units_and_walton():
    ds, mats, dims = _study(lambda p: 6.0, factor_g=0.5)
    fig = sp.pressure_figure(sp.pressure_table(ds, mats, dims), 3, unit="MPa", style={})
    axK, axG, axR, axZ = fig.axes
    assert axK.get_xscale() == axK.get_yscale() == "log"
    assert axG.get_yscale() == axR.get_yscale() == "log"
    assert axR.get_ylabel() == "G / K"
    assert axK.get_ylabel() == "bulk modulus K (MPa)"
    assert axZ.get_xlabel() == "pressure P (MPa)"
    labels = [t.get_text() for t in axK.get_legend().get_texts()]
    assert any("Walton" in t for t in labels)


def test_prestress_variants_are_their_methods_with_prestress():
    """``discrete-prestress``, ``uniform-prestress``, ``sc-prestress`` and ``krylov-prestress``
    run on the
    scene's own packing: the
    registered method with ``prestress=true``, labelled, and drawn dashed."""
    from granmod.calculators import compute_moduli
    from granmod.generate import SizeDistribution
    from granmod.pressure import compress_to_pressure
    from granmod.study import run_job
    from granmod.styles import method_linestyle

    p = compress_to_pressure(
        SizeDistribution.uniform(0.4, 0.6, 40), pressure=0.02, young=1e3, poisson=0.2, seed=1
    )
    law = {"law": "hertz-mindlin", "young": 1e3, "poisson": 0.2}
    variants = (("discrete-prestress", "discrete"), ("uniform-prestress", "uniform"),
                ("sc-prestress", "sc"), ("krylov-prestress", "krylov"))  # fmt: skip
    for method, base in variants:
        got = run_job(p, scene="s", seed=1, ks_kn=1.0, method=method, kn=1.0,
                      stiffness_unit="N/m", fields=False, law=law)  # fmt: skip
        ref = compute_moduli(p, base, fields=False, prestress=True, **law)
        plain = compute_moduli(p, base, fields=False, **law)
        np.testing.assert_array_equal(got["stiffness"].values, ref["stiffness"].values)
        assert not np.array_equal(got["stiffness"].values, plain["stiffness"].values)
        assert got.attrs["method"] == method
        assert got.attrs["calculator"] == base
        assert method_linestyle(method) == "--"
