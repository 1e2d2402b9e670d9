"""The paper's figures from granmod datasets (matplotlib, no display needed).

Every function takes datasets and returns a :class:`matplotlib.figure.Figure` built without
pyplot (so it renders with the Agg canvas, headless and thread-safe); :func:`save_figure`
writes it atomically.

=================================  ===============================================
:func:`modulus_ratio_figure`       Figs 2-3: M = estimate / discrete against Ks/Kn
:func:`cell_field_figure`          Fig. 4 (cell stresses), Fig. 5 (cell strains)
:func:`relative_displacement_figure`  Fig. 6: polar distributions of delta_n, |delta_t|
=================================  ===============================================

Examples
--------
>>> import xarray as xr  # doctest: +SKIP
>>> ds = xr.open_dataset("results/paper/study.nc")  # doctest: +SKIP
>>> save_figure(modulus_ratio_figure(ds, "A"), "M_A.png")  # doctest: +SKIP
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import matplotlib
import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import MaxNLocator
from numpy.typing import NDArray

from . import analysis
from .io import atomic_write
from .packing import Packing
from .study.grid import (
    DISPLACEMENT_QUANTITIES,
    MODULI,
    REFERENCE,
    ordered_methods,
)
from .study.variants import DISPLACEMENT_REFERENCE
from .styles import METHOD_COLORS, METHOD_LABELS, method_linestyle, method_marker

MODULUS_LABELS = {
    "c2222": "$C_{2222}$ (loading $\\varepsilon_{yy}$; the paper's M)",
    "bulk_modulus": "bulk modulus $K$",
    "shear_modulus": "shear modulus $G$",
    "youngs_modulus": "Young's modulus $E$",
}


def _style(style: Mapping[str, Any] | None) -> tuple[dict[str, str], dict[str, str]]:
    style = style or {}
    colors = {**METHOD_COLORS, **dict(style.get("colors", {}))}
    labels = {**METHOD_LABELS, **dict(style.get("labels", {}))}
    return colors, labels


def _color(colors: Mapping[str, str], method: str, i: int) -> str:
    return colors.get(method, f"C{i % 10}")


# --------------------------------------------------------------------- Figs 2-3
def modulus_ratio_figure(
    ds: xr.Dataset,
    scene: str,
    *,
    moduli: Sequence[str] = MODULI,
    style: Mapping[str, Any] | None = None,
) -> Figure:
    """M = estimate / discrete against Ks/Kn for one scene (the paper's Figs 2-3).

    One panel per modulus (the first, ``C_2222``, is the paper's), one curve per estimate:
    the mean over seeds with markers, the band spanning the seeds' minimum to maximum.
    Where the scene also runs the discrete solve with the displacement boundary
    (``discrete-displacement``), its ratio to the periodic one is a curve of its own and
    every estimate is drawn a second time against it (dotted, open markers:
    ``modulus_ratio_displacement``).

    Parameters
    ----------
    ds : Dataset
        The study dataset (:func:`granmod.study.combine`), with ``modulus_ratio``.
    scene : str
        Scene to plot.
    moduli : sequence of str
        Moduli of the panels (names of the ``modulus`` coordinate).
    style : mapping, optional
        ``colors`` and ``labels`` per method (the config's ``figures`` slice).
    """
    colors, labels = _style(style)
    ratio = ds["modulus_ratio"].sel(scene=scene)
    ks = ratio["ks_kn"].values
    methods = [
        m
        for m in ordered_methods(ratio["method"].values)
        if m != REFERENCE and bool(ratio.sel({"method": m}).notnull().any())
    ]
    against_disp = (
        ds["modulus_ratio_displacement"].sel(scene=scene)
        if "modulus_ratio_displacement" in ds and DISPLACEMENT_REFERENCE in methods
        else None
    )
    n = len(moduli)
    ncols = 2 if n > 1 else 1
    nrows = int(np.ceil(n / ncols))
    fig = Figure(figsize=(5.2 * ncols, 3.9 * nrows + 0.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, ncols, sharex=True, squeeze=False)).ravel()
    n_seeds = int(ratio.sizes["seed"])
    ref_label = labels.get(REFERENCE, REFERENCE) + " (M = 1)"
    if against_disp is not None:
        ref_label = "discrete, either boundary (M = 1)"
    for ax, mod, letter in zip(axes, moduli, "abcdefgh", strict=False):
        r = ratio.sel(modulus=mod)
        ax.axhline(1.0, color=_color(colors, REFERENCE, 0), ls="--", lw=1.0, label=ref_label)
        for i, m in enumerate(methods):
            rm = r.sel({"method": m})
            c = _color(colors, m, i)
            label = labels.get(m, m)
            if m == DISPLACEMENT_REFERENCE:
                label = "discrete: displacement / periodic boundary"
            ax.plot(
                ks,
                rm.mean("seed", skipna=True).values,
                marker=method_marker(m),
                ms=4,
                color=c,
                ls=method_linestyle(m),
                label=label,
            )
            if n_seeds > 1:
                lo, hi = rm.min("seed", skipna=True).values, rm.max("seed", skipna=True).values
                ax.fill_between(ks, lo, hi, color=c, alpha=0.18, lw=0)
            if against_disp is not None and m != DISPLACEMENT_REFERENCE:
                rd = against_disp.sel({"modulus": mod, "method": m}).mean("seed", skipna=True)
                ax.plot(
                    ks,
                    rd.values,
                    marker=method_marker(m),
                    ms=4,
                    mfc="none",
                    ls=":",
                    color=c,
                    label=f"{labels.get(m, m)}, against the displacement boundary",
                )
        ax.set_xscale("log")
        ax.set_title(f"({letter}) {MODULUS_LABELS.get(mod, mod)}", fontsize=10)
        ax.set_ylabel("M = estimate / discrete")
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes[n:]:
        ax.set_visible(False)
    for ax in axes[max(0, n - ncols) : n]:
        ax.set_xlabel("contact stiffness ratio $K_s/K_n$")
    handles, lbls = axes[0].get_legend_handles_labels()
    legend_cols = min(len(lbls), 4)
    if against_disp is not None:
        # two columns, filled column-first: against the periodic solve on the left, the
        # displacement boundary (and its ratio to the periodic solve) on the right
        left = [k for k, h in enumerate(handles) if h.get_linestyle() not in (":", "--")]
        left = [0, *(k for k in left if k != 0)]
        right = [k for k in range(len(handles)) if k not in left]
        order = left + right
        handles, lbls = [handles[k] for k in order], [lbls[k] for k in order]
        legend_cols = 2
    fig.legend(
        handles,
        lbls,
        loc="outside lower center",
        ncols=legend_cols,
        fontsize=9,
        frameon=False,
    )
    spread = f"mean and min-max over {n_seeds} seeds" if n_seeds > 1 else "one seed"
    both = (
        "\nsolid: estimate / discrete (periodic); dotted, open markers: estimate / discrete "
        "with the displacement boundary"
        if against_disp is not None
        else ""
    )
    fig.suptitle(
        f"Packing {scene}: modulus ratio M against $K_s/K_n$ ({spread}){both}", fontsize=11
    )
    return fig


# --------------------------------------------------------------------- Figs 4-5
def _components(kind: str) -> list[tuple[str, str]]:
    """(granmod.analysis component name, axis label) of the three in-plane components."""
    if kind == "stress":
        return [("xx", "$\\sigma_{xx}$"), ("yy", "$\\sigma_{yy}$"), ("xy_sym", "$\\sigma_{(xy)}$")]
    return [
        ("xx", "$\\varepsilon_{xx}$"),
        ("yy", "$\\varepsilon_{yy}$"),
        ("gamma_xy", "$\\gamma_{xy}$"),
    ]


def cell_field_figure(
    results: Mapping[str, Sequence[xr.Dataset]],
    kind: str = "stress",
    *,
    load: str = "paper",
    bins: int = 20,
    style: Mapping[str, Any] | None = None,
    title: str = "",
) -> Figure:
    """Frequency distributions of cell stresses (Fig. 4) or strains (Fig. 5).

    Parameters
    ----------
    results : mapping
        Method -> result datasets with fields (one per seed; the cells are pooled).
    kind : {"stress", "strain"}
        ``cell_stress`` or ``cell_strain``.
    load : str
        Load case (``paper``: ``eps_yy = 1e-4``).
    bins : int
        Number of bins, shared by every method of a component.
    style : mapping, optional
        ``colors`` and ``labels`` per method.
    title : str
        Figure title prefix (scene, Ks/Kn).
    """
    if kind not in ("stress", "strain"):
        raise ValueError(f"kind must be 'stress' or 'strain', got {kind!r}")
    var: Literal["cell_stress", "cell_strain"] = (
        "cell_stress" if kind == "stress" else "cell_strain"
    )
    colors, labels = _style(style)
    methods = [m for m in ordered_methods(results) if any(var in r for r in results[m])]
    if not methods:
        raise ValueError(f"no result carries {var!r}")
    comps = _components(kind)
    fields = {m: [r for r in results[m] if var in r] for m in methods}
    unit = fields[methods[0]][0][var].attrs.get("units", "")
    scale, scale_label = (1e4, "$10^{-4}$") if kind == "strain" else (1.0, unit)
    fig = Figure(figsize=(11, 2.6 * len(methods) + 0.9), layout="constrained")
    axes = fig.subplots(len(methods), len(comps), squeeze=False, sharex="col")
    n_cells = {m: sum(r.sizes["particle"] for r in fields[m]) for m in methods}
    for j, (c, label) in enumerate(comps):
        # shared bins for every method of a component
        allv = np.concatenate(
            [
                analysis.component(r[var].sel(load=load).values, c)
                for m in methods
                for r in fields[m]
            ]
        )
        lo, hi = float(np.nanmin(allv)), float(np.nanmax(allv))
        if not hi > lo:
            lo, hi = lo - 0.5 / scale, hi + 0.5 / scale
        edges = np.linspace(lo, hi, bins + 1)
        for i, m in enumerate(methods):
            ax = axes[i, j]
            hists = [
                analysis.cell_histograms(r, var, load=load, components=(c,), bins=edges)
                for r in fields[m]
            ]
            w = np.array([r.sizes["particle"] for r in fields[m]], float)
            w /= w.sum()  # seeds pooled: percent of all their cells
            pct = sum(wk * h["percent"].values[0] for wk, h in zip(w, hists, strict=True))
            mean = scale * sum(wk * float(h["mean"][0]) for wk, h in zip(w, hists, strict=True))
            ax.stairs(pct, edges * scale, fill=True, color=_color(colors, m, i), alpha=0.75)
            ax.axvline(mean, color="0.2", ls="--", lw=1, label=f"mean {mean:.3g}")
            ax.legend(fontsize=8, loc="upper right", frameon=False)
            ax.set_ylabel("cells (%)")
            if j == 0:
                ax.set_title(labels.get(m, m), loc="left", fontsize=10, fontweight="bold")
            ax.grid(True, alpha=0.3)
        axes[-1, j].set_xlabel(f"{label} ({scale_label})")
    what = (
        "cell stress (eqn 27 / 26)" if kind == "stress" else "cell strain (eqn 38; discrete: fit)"
    )
    fig.suptitle(
        f"{title}frequency distribution of {what}, load '{load}' "
        f"({', '.join(f'{n_cells[m]} cells' for m in methods[:1])} per method, seeds pooled)",
        fontsize=11,
    )
    return fig


# --------------------------------------------------------------------- Fig. 6
def relative_displacement_figure(
    data: Mapping[str, Sequence[tuple[Packing, xr.Dataset]]],
    *,
    load: str = "paper",
    bins: int = 36,
    style: Mapping[str, Any] | None = None,
    title: str = "",
) -> Figure:
    """Polar plots of the directional distributions of ``delta_n`` and ``|delta_t|`` (Fig. 6).

    Markers: the binned contact-direction density of :func:`granmod.analysis.
    directional_distribution` (mean over seeds); lines: eqn 75 with the mean coefficients
    over seeds (those of Table 2).

    Parameters
    ----------
    data : mapping
        Method -> (packing, result with fields) pairs, one per seed.
    load, bins, style, title
        Load case, direction bins, ``colors``/``labels``, title prefix.
    """
    colors, labels = _style(style)
    methods = ordered_methods(data)
    # fixed margins: constrained layout ignores the polar tick labels
    fig = Figure(figsize=(10, 6.4))
    axes = fig.subplots(1, 2, subplot_kw={"projection": "polar"})
    fig.subplots_adjust(left=0.05, right=0.95, top=0.78, bottom=0.17, wspace=0.3)
    fine = np.linspace(0, 2 * np.pi, 361)
    comps = ("normal", "tangential")
    length = ""
    curves: dict[str, list[Any]] = {c: [] for c in comps}
    for m in methods:
        dens: dict[str, list[NDArray[np.float64]]] = {c: [] for c in comps}
        coefs: dict[str, list[list[float]]] = {c: [] for c in comps}
        for packing, result in data[m]:
            length = packing.length_unit
            for comp in comps:
                dist = analysis.directional_distribution(
                    result, packing, DISPLACEMENT_QUANTITIES[comp], load=load, bins=bins
                )
                centres = dist["theta"].values
                dens[comp].append(dist["distribution"].values)
                coefs[comp].append([dist.attrs[c] for c in analysis.FOURIER_NAMES])
        for comp in comps:
            curve = analysis.fourier_series(np.mean(coefs[comp], axis=0), fine)
            curves[comp].append((m, np.mean(dens[comp], axis=0), curve, centres))
    names = ("normal $\\delta_n$", "tangential $|\\delta_t|$")
    for ax, comp, name in zip(axes, comps, names, strict=True):
        top = max(max(np.max(np.abs(d)), np.max(np.abs(c))) for _, d, c, _ in curves[comp])
        power = int(np.floor(np.log10(top))) if top > 0 else 0
        scale = 10.0**power
        rmin = 0.0
        for i, (m, d, curve, centres) in enumerate(curves[comp]):
            c = _color(colors, m, i)
            label = f"{labels.get(m, m)} (eqn 75 fit)"
            ax.plot(fine, curve / scale, color=c, lw=1.6, ls=method_linestyle(m), label=label)
            ax.plot(centres, d / scale, ls="none", marker=method_marker(m), ms=3.5, color=c)
            rmin = min(rmin, float(np.min(d)) / scale, float(np.min(curve)) / scale)
        unit = f"$10^{{{power}}}$ {length}/rad" if power else f"{length}/rad"
        ax.set_title(f"{name} ({unit})", fontsize=10, pad=30)
        ax.set_rlim(bottom=rmin)
        ax.set_rlabel_position(100)
        ax.yaxis.set_major_locator(MaxNLocator(4))
        ax.tick_params(labelsize=8)
    handles, lbls = axes[0].get_legend_handles_labels()
    handles.append(Line2D([], [], ls="none", marker="o", ms=4, color="0.4"))
    lbls.append("binned, mean over seeds (markers)")
    fig.legend(
        handles,
        lbls,
        loc="lower center",
        bbox_to_anchor=(0.5, 0.0),
        ncols=2,
        fontsize=9,
        frameon=False,
    )
    fig.suptitle(
        f"{title}directional distribution of contact relative displacements\n"
        f"against the contact direction θ, load '{load}'",
        fontsize=11,
    )
    return fig


# --------------------------------------------------------------------- output
def save_figure(fig: Figure, path: str | os.PathLike[str], *, dpi: int = 150) -> Path:
    """Save ``fig`` atomically (temporary file in the same directory, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # the format from the target's suffix (the temporary file ends in .tmp)
    fmt = path.suffix.lstrip(".") or matplotlib.rcParams["savefig.format"]
    with atomic_write(path) as (tmp,):
        fig.savefig(tmp, dpi=dpi, format=fmt)
    return path
