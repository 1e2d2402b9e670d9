"""The paper's figures: structure, the data they show, and rendered PNGs that are not blank."""

from __future__ import annotations

import matplotlib.image as mpimg
import numpy as np
import pytest

from granmod import analysis
from granmod import figures as gf
from granmod import study as gs
from granmod.lattices import hexagonal
from workflow_fixtures import SCALE, affine_result


@pytest.fixture(scope="module")
def packing():
    return hexagonal(3, 2, radius=0.05)


@pytest.fixture(scope="module")
def study_ds(packing):
    jobs = []
    for seed in (1, 2, 3):
        for ks in (0.01, 0.1, 1.0):
            for m in gs.METHOD_ORDER:
                # seeds differ by a few per cent, so that the band has a width
                ds = affine_result(
                    packing,
                    m,
                    ks,
                    fields=False,
                    scale=SCALE[m] * (1 + 0.02 * seed * (m != "discrete")),
                )
                ds.attrs.update(scene="A", seed=seed)
                jobs.append(ds)
    return gs.combine(jobs)


@pytest.fixture(scope="module")
def field_results(packing):
    return {m: [affine_result(packing, m, 0.1)] for m in ("discrete", "sc", "uniform")}


def _not_blank(path):
    img = mpimg.imread(path)
    assert img.ndim == 3
    assert img[..., :3].std() > 0.05  # more than a flat background
    return img


def test_modulus_ratio_figure_plots_the_seed_mean_per_estimate(study_ds, tmp_path):
    fig = gf.modulus_ratio_figure(study_ds, "A")
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == len(gs.MODULI)
    ax = axes[0]
    assert ax.get_xscale() == "log"
    assert "K_s/K_n" in axes[-1].get_xlabel()
    assert "M" in ax.get_ylabel()
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    sc = lines["self-consistent (present)"]
    expected = study_ds["M"].sel({"scene": "A", "method": "sc"}).mean("seed").values
    np.testing.assert_allclose(sc.get_ydata(), expected)
    np.testing.assert_allclose(sc.get_xdata(), study_ds["ks_kn"].values)
    assert len(fig.legends[0].get_texts()) == 4  # discrete (M = 1) and three estimates
    assert len(ax.collections) == 3  # seed bands
    _not_blank(gf.save_figure(fig, tmp_path / "m.png", dpi=60))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.png"]


def test_style_colours_reach_the_curves(study_ds):
    fig = gf.modulus_ratio_figure(study_ds, "A", style={"colors": {"sc": "#123456"}})
    sc = next(ln for ln in fig.axes[0].get_lines() if ln.get_label().startswith("self"))
    assert sc.get_color() == "#123456"


@pytest.mark.parametrize("kind", ["stress", "strain"])
def test_cell_field_figure_histograms_are_percentages(field_results, kind, tmp_path):
    fig = gf.cell_field_figure(field_results, kind, bins=12)
    axes = np.array(fig.axes).reshape(3, 3)  # methods x components
    for ax in axes.ravel():
        heights = ax.patches[0].get_data().values
        assert heights.sum() == pytest.approx(100.0)
        assert ax.get_ylabel() == "cells (%)"
    unit = "kN/m" if kind == "stress" else "$10^{-4}$"
    assert all(unit in ax.get_xlabel() for ax in axes[-1])
    _not_blank(gf.save_figure(fig, tmp_path / f"{kind}.png", dpi=60))


def test_cell_stress_figure_marks_the_mean_stress(field_results):
    fig = gf.cell_field_figure(field_results, "stress")
    axes = np.array(fig.axes).reshape(3, 3)
    for i, m in enumerate(("discrete", "uniform", "sc")):
        sig = field_results[m][0]["cell_stress"].sel(load="paper", i="y", j="y").values
        mean_line = axes[i, 1].get_lines()[0].get_xdata()[0]
        assert mean_line == pytest.approx(sig.mean())


def test_relative_displacement_figure_draws_the_eqn75_fit(packing, field_results, tmp_path):
    data = {m: [(packing, r) for r in rs] for m, rs in field_results.items()}
    fig = gf.relative_displacement_figure(data, bins=24)
    assert len(fig.axes) == 2
    assert all(ax.name == "polar" for ax in fig.axes)
    c = analysis.fourier_coefficients(field_results["uniform"][0], packing)
    coef = np.array([c[k] for k in analysis.FOURIER_NAMES])
    fit = next(ln for ln in fig.axes[0].get_lines() if ln.get_label().startswith("uniform"))
    ratio = fit.get_ydata() / analysis.fourier_series(coef, fit.get_xdata())
    np.testing.assert_allclose(ratio, ratio[0])  # the curve, in the unit of the title
    assert np.log10(ratio[0]) == pytest.approx(round(np.log10(ratio[0])))
    assert f"{packing.length_unit}/rad" in fig.axes[0].get_title()
    _not_blank(gf.save_figure(fig, tmp_path / "polar.png", dpi=60))
