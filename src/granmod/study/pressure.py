"""The pressure study: moduli of Hertz-Mindlin packings against the pressure, and EMT.

A study whose scenes are ``pressure`` packings varied over ``grid.vary.pressure`` (e.g.
config/examples/pressure.yaml) gives, per base scene (the scene name without its
``_pressure<P>`` suffix) and method, the bulk and shear moduli at every achieved pressure.
:func:`pressure_table` collects them with Walton's closed forms (:mod:`granmod.walton`) at
each packing's own ``z``, ``phi`` and ``P``; :func:`pressure_exponents` fits the power laws
``K ~ P^a``, ``G ~ P^b``; :func:`pressure_figure` draws K(P), G(P), G/K and z(P).
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr
from matplotlib.figure import Figure
from matplotlib.ticker import (
    FixedLocator,
    FormatStrFormatter,
    LogLocator,
    MaxNLocator,
    NullFormatter,
)

from ..styles import METHOD_COLORS, METHOD_LABELS, method_linestyle, method_marker
from ..walton import walton_moduli

__all__ = ["base_scene", "pressure_exponents", "pressure_figure", "pressure_table"]


def base_scene(scene: str) -> str:
    """The scene name without its ``_pressure<value>`` suffix.

    Examples
    --------
    >>> base_scene("spheres-prestress_pressure0.1")
    'spheres-prestress'
    """
    return re.sub(r"_pressure[^_]*$", "", scene)


def pressure_table(
    ds: xr.Dataset, materials: Mapping[str, Mapping[str, Any]], dims: Mapping[str, int]
) -> pd.DataFrame:
    """One row per (scene, seed, method): P, z, phi, K, G and Walton's K, G at that state.

    Parameters
    ----------
    ds : xarray.Dataset
        The study dataset (``bulk_modulus``, ``shear_modulus``, ``pressure``,
        ``coordination``, ``coordination_without_rattlers``, ``void_ratio``).
    materials : mapping
        Scene -> ``{"young": E, "poisson": nu}``.
    dims : mapping
        Scene -> dimension.

    Notes
    -----
    Walton's forms take ``z = 2 M / N`` over all grains and ``phi = 1 / (1 + e)``, with the
    mean diameter ``D = 1 mm`` of the pressure packings (2D only; in 3D ``D`` cancels).
    """
    rows = []
    for scene in ds["scene"].values:
        mat, dim = materials[str(scene)], int(dims[str(scene)])
        for seed in ds["seed"].values:
            sel = {"scene": scene, "seed": seed}
            P = float(ds["pressure"].sel(sel))
            z = float(ds["coordination"].sel(sel))
            phi = 1.0 / (1.0 + float(ds["void_ratio"].sel(sel)))
            if not np.isfinite(P):
                continue
            K_w, G_w = walton_moduli(dim, z, phi, P, mat["young"], mat["poisson"])
            for method in ds["method"].values:
                K = ds["bulk_modulus"].sel({**sel, "method": method}).values.ravel()
                G = ds["shear_modulus"].sel({**sel, "method": method}).values.ravel()
                K, G = K[np.isfinite(K)], G[np.isfinite(G)]
                if not K.size:
                    continue
                rows.append(
                    {
                        "base": base_scene(str(scene)),
                        "scene": str(scene),
                        "dim": dim,
                        "seed": int(seed),
                        "method": str(method),
                        "pressure": P,
                        "z": z,
                        "z_without_rattlers": float(ds["coordination_without_rattlers"].sel(sel)),
                        "phi": phi,
                        "K": float(K[0]),
                        "G": float(G[0]),
                        "K_walton": K_w,
                        "G_walton": G_w,
                    }
                )
    return pd.DataFrame(rows)


def pressure_exponents(table: pd.DataFrame) -> pd.DataFrame:
    """Least-squares slopes of ``log K``, ``log G`` and ``log z - z_iso`` against ``log P``.

    One row per (base scene, method): the exponents ``a`` (``K ~ P^a``) and ``b``
    (``G ~ P^b``), the same of Walton's forms at the packings' own ``z``, ``phi`` (``1/3``
    at fixed ``z`` and ``phi``), and the ratios ``K / K_walton`` and ``G / G_walton`` at the
    lowest and the highest pressure.
    """
    out = []
    for (base, method), g in table.groupby(["base", "method"], sort=False):
        g = g.groupby("pressure", as_index=False).mean(numeric_only=True).sort_values("pressure")
        lp = np.log(g["pressure"].to_numpy())
        if lp.size < 2:
            continue

        def slope(col: str, g: pd.DataFrame = g, lp: np.ndarray = lp) -> float:
            return float(np.polyfit(lp, np.log(g[col].to_numpy()), 1)[0])

        lo, hi = g.iloc[0], g.iloc[-1]
        out.append(
            {
                "base": base,
                "method": method,
                "P_min": float(lo["pressure"]),
                "P_max": float(hi["pressure"]),
                "K_exponent": slope("K"),
                "G_exponent": slope("G"),
                "K_walton_exponent": slope("K_walton"),
                "G_walton_exponent": slope("G_walton"),
                "K_over_walton_at_P_min": float(lo["K"] / lo["K_walton"]),
                "G_over_walton_at_P_min": float(lo["G"] / lo["G_walton"]),
                "K_over_walton_at_P_max": float(hi["K"] / hi["K_walton"]),
                "G_over_walton_at_P_max": float(hi["G"] / hi["G_walton"]),
                "G_over_K_at_P_min": float(lo["G"] / lo["K"]),
                "z_at_P_min": float(lo["z_without_rattlers"]),
                "z_at_P_max": float(hi["z_without_rattlers"]),
            }
        )
    return pd.DataFrame(out)


_LINESTYLES = ("-", "--", ":", "-.")


def pressure_figure(
    table: pd.DataFrame, dim: int, *, unit: str, style: Mapping[str, Any]
) -> Figure:
    """K(P), G(P), G/K(P) on log axes with Walton's forms, and z(P), for one dimension.

    Colours by method; line styles by method variant (dashed: with prestress) and, for the
    other methods, by base scene; black for Walton's closed forms (at each packing's ``z``
    and ``phi``, drawn once, from the first base scene).
    """
    colors = {**METHOD_COLORS, **dict(style.get("colors", {}))}
    labels = {**METHOD_LABELS, **dict(style.get("labels", {}))}
    t = table[table["dim"] == dim]
    fig = Figure(figsize=(11.0, 8.5), layout="constrained")
    axK, axG, axR, axZ = fig.subplots(2, 2).ravel()
    bases = list(dict.fromkeys(t["base"]))
    for j, base in enumerate(bases):
        ls = _LINESTYLES[j % len(_LINESTYLES)]
        tb = t[t["base"] == base]
        for i, method in enumerate(dict.fromkeys(tb["method"])):
            g = (
                tb[tb["method"] == method]
                .groupby("pressure", as_index=False)
                .mean(numeric_only=True)
            )
            label = f"{labels.get(method, method)} ({base})"
            own = method_linestyle(method)
            kw = {"color": colors.get(method, f"C{i}"), "marker": method_marker(method),
                  "ls": own if own != "-" else ls, "ms": 5, "label": label}  # fmt: skip
            axK.plot(g["pressure"], g["K"], **kw)
            axG.plot(g["pressure"], g["G"], **kw)
            axR.plot(g["pressure"], g["G"] / g["K"], **kw)
        g = tb.groupby("pressure", as_index=False).mean(numeric_only=True)
        if j == 0:
            wk = {"color": "k", "lw": 2.0, "alpha": 0.6, "label": "EMT (Walton), own z, φ"}
            axK.plot(g["pressure"], g["K_walton"], **wk)
            axG.plot(g["pressure"], g["G_walton"], **wk)
            axR.plot(g["pressure"], g["G_walton"] / g["K_walton"], **wk)
            axZ.plot(g["pressure"], g["z_without_rattlers"], "ko-", label="z (rattlers excluded)")
            axZ.plot(g["pressure"], g["z"], "s--", color="0.5", label="z = 2M/N (all grains)")
    axZ.axhline(2 * dim, color="C3", lw=1.0, ls=":", label=f"isostatic 2d = {2 * dim}")
    mod_unit = unit
    for ax, name in ((axK, "bulk modulus K"), (axG, "shear modulus G")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylabel(f"{name} ({mod_unit})")
    axR.set_xscale("log")
    axR.set_yscale("log")
    axR.set_ylabel("G / K")
    axZ.set_xscale("log")
    axZ.set_ylabel("coordination number z")
    for ax in (axK, axG, axR, axZ):
        ax.set_xlabel(f"pressure P ({unit})")
        ax.grid(True, which="both", alpha=0.3)
        ax.xaxis.set_minor_formatter(NullFormatter())  # decades only: no crowded labels
    for ax in (axK, axG):
        ax.yaxis.set_minor_formatter(NullFormatter())
    # G/K often spans less than a decade, with no power of ten inside: where it spans less
    # than a factor 6, label about six round values of its range (0.70, 0.75, ...)
    lo, hi = axR.get_ylim()
    if lo > 0 and hi / lo < 6.0:
        values = MaxNLocator(nbins=6).tick_values(lo, hi)
        axR.yaxis.set_minor_locator(FixedLocator(values[(values >= lo) & (values <= hi)]))
    else:
        axR.yaxis.set_minor_locator(LogLocator(subs=tuple(float(k) for k in range(1, 10))))
    axR.yaxis.set_minor_formatter(FormatStrFormatter("%.3g"))
    axK.legend(fontsize=7, loc="upper left")
    axZ.legend(fontsize=8, loc="lower right")
    fig.suptitle(f"{'spheres' if dim == 3 else 'disks'} ({dim}D): moduli against pressure")
    return fig
