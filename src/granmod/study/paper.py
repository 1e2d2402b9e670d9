"""The paper's Table 2 as printed, and the comparison of a study's Table 2 with it.

Misra & Chang's Table 2 gives the eqn 75 coefficients of the directional distributions of
the normal and tangential ("shear") contact relative displacements of packing A under the
load ``eps_yy = 1e-4`` at ``Kn = 1750 kN/m``, ``Kt = 175 kN/m`` (Ks/Kn = 0.1), for three
methods: the computer simulation (the discrete solve with the displacement boundary of
eqns 10-11), the present (self-consistent) method and uniform strain.

Its ``C`` column is headed ``C x 10^-3`` with no unit; :data:`PAPER_TABLE2` keeps the
printed numbers. The shape coefficients ``a2 ... b4`` are dimensionless and compare
directly; ``C`` is compared as its ratio to the uniform-strain ``C`` of the same packing
(``C / C_uniform``, 1.0 in both components of the paper), which needs no unit.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
import xarray as xr

from .grid import FOURIER_COEFFICIENTS, REFERENCE
from .variants import DISPLACEMENT_REFERENCE

#: Table 2 as printed: (displacement component, the paper's method) -> coefficients. ``C``
#: is the printed number of the column ``C x 10^-3`` (no unit given).
PAPER_TABLE2: dict[tuple[str, str], dict[str, float]] = {
    ("normal", "computer simulation"): {"C": 1.6, "a2": -0.924, "b2": 0.05, "a4": 0.02, "b4": 0.0},
    ("normal", "present"): {"C": 1.6, "a2": -0.931, "b2": 0.01, "a4": 0.02, "b4": 0.0},
    ("normal", "uniform strain"): {"C": 1.6, "a2": -1.115, "b2": 0.01, "a4": 0.02, "b4": 0.0},
    ("tangential", "computer simulation"): {
        "C": 1.1, "a2": 0.0, "b2": 0.02, "a4": -0.627, "b4": 0.0,
    },
    ("tangential", "present"): {"C": 1.1, "a2": 0.0, "b2": 0.02, "a4": -0.642, "b4": 0.06},
    ("tangential", "uniform strain"): {
        "C": 1.1, "a2": 0.0, "b2": 0.02, "a4": -0.667, "b4": 0.05,
    },
}  # fmt: skip
#: The printed scale and unit of the paper's ``C`` column.
PAPER_C_UNIT = "x 10^-3 as printed, unit not stated"
#: granmod's study method -> the paper's method of Table 2.
PAPER_METHODS: dict[str, str] = {
    REFERENCE: "computer simulation",
    DISPLACEMENT_REFERENCE: "computer simulation",
    "sc": "present",
    "uniform": "uniform strain",
}
#: What Table 2 was computed for: the preset, Ks/Kn and load case.
PAPER_CONDITIONS: dict[str, Any] = {"preset": "A", "ks_kn": 0.1, "load": "paper"}
#: The two boundary conditions compared, by their study method.
BOUNDARY_METHODS: dict[str, str] = {"periodic": REFERENCE, "displacement": DISPLACEMENT_REFERENCE}


def paper_value(displacement: str, method: str, coefficient: str) -> float:
    """The paper's printed Table 2 value (NaN where the paper has none).

    Examples
    --------
    >>> paper_value("normal", "discrete-displacement", "a2")
    -0.924
    >>> paper_value("tangential", "local", "a4")
    nan
    """
    paper = PAPER_METHODS.get(method)
    if paper is None:
        return float("nan")
    return float(PAPER_TABLE2[(displacement, paper)][coefficient])


def paper_scenes(ds: xr.Dataset) -> list[str]:
    """Scenes of a study dataset whose Table 2 is the paper's set-up (:data:`PAPER_CONDITIONS`).

    The scene's packing is preset ``A`` unchanged (coordinate ``preset``), its eqn 75
    coefficients are at Ks/Kn = 0.1 under the load case ``paper``.
    """
    if "fourier" not in ds or "preset" not in ds.coords:
        return []
    f = ds["fourier"]
    if not np.isclose(float(f.attrs.get("ks_kn", np.nan)), PAPER_CONDITIONS["ks_kn"]):
        return []
    load = str(f.attrs.get("load", "paper"))
    loads: dict[str, str] = {}
    if load.startswith("{"):
        import json

        loads = json.loads(load)
    out = []
    for scene, preset in zip(ds["scene"].values, ds["preset"].values, strict=True):
        scene_load = loads.get(str(scene), "paper") if loads else load
        if str(preset) == PAPER_CONDITIONS["preset"] and scene_load == PAPER_CONDITIONS["load"]:
            out.append(str(scene))
    return out


def paper_comparison(ds: xr.Dataset) -> pd.DataFrame:
    """Both boundaries' Table 2 against the paper's computer simulation, per coefficient.

    For every scene of :func:`paper_scenes` that holds both ``discrete`` (periodic) and
    ``discrete-displacement``, one row per (displacement component, coefficient): the
    paper's printed value, each boundary's mean and standard deviation over the seeds, the
    paired per-seed difference (displacement - periodic), each one's distance from the
    paper and which is closer. ``C`` enters as ``C / C_uniform`` (:data:`PAPER_TABLE2`'s
    ``C`` has no unit), the shape coefficients as they are.

    Returns
    -------
    DataFrame
        Columns ``scene``, ``displacement`` (the component), ``coefficient``, ``paper``,
        ``periodic_mean``, ``periodic_std``, ``displacement_mean``, ``displacement_std``,
        ``difference``,
        ``difference_std``, ``periodic_error``, ``displacement_error`` (absolute distances
        from the paper), ``closer`` (``periodic``, ``displacement`` or ``equal``, to 5e-4),
        ``improvement`` (periodic_error - displacement_error), ``resolved`` (the paired
        difference exceeds twice its standard deviation over the seeds) and ``n_seeds``;
        empty when no scene qualifies. All numbers dimensionless.
    """
    rows: list[dict[str, Any]] = []
    if "fourier" not in ds:
        return pd.DataFrame(rows)
    f = ds["fourier"]
    methods = [str(m) for m in f["method"].values]
    if not set(BOUNDARY_METHODS.values()) <= set(methods):
        return pd.DataFrame(rows)
    for scene in paper_scenes(ds):
        fs = f.sel(scene=scene)
        for comp in [str(c) for c in f["displacement"].values]:
            for coef in FOURIER_COEFFICIENTS:
                values = {}
                for name, method in BOUNDARY_METHODS.items():
                    v = fs.sel({"method": method, "displacement": comp})
                    if coef == "C":
                        if "uniform" not in methods:
                            break
                        u = fs.sel({"method": "uniform", "displacement": comp, "coefficient": "C"})
                        values[name] = (v.sel(coefficient="C") / u).values
                    else:
                        values[name] = v.sel(coefficient=coef).values
                if len(values) < len(BOUNDARY_METHODS):
                    continue
                paper = PAPER_TABLE2[(comp, "computer simulation")]
                target = paper[coef]
                if coef == "C":
                    target = paper["C"] / PAPER_TABLE2[(comp, "uniform strain")]["C"]
                rows.append(_comparison_row(scene, comp, coef, target, values))
    return pd.DataFrame(rows)


def _comparison_row(
    scene: str, comp: str, coef: str, target: float, values: dict[str, np.ndarray]
) -> dict[str, Any]:
    per, dis = values["periodic"], values["displacement"]
    ok = np.isfinite(per) & np.isfinite(dis)
    per, dis = per[ok], dis[ok]
    n = int(ok.sum())

    def std(a: np.ndarray) -> float:
        return float(np.std(a, ddof=1)) if a.size > 1 else float("nan")

    pm, dm = float(np.mean(per)), float(np.mean(dis))
    pe, de = abs(pm - target), abs(dm - target)
    closer = (
        "equal"
        if np.isclose(pe, de, rtol=0, atol=5e-4)
        else ("displacement" if de < pe else "periodic")
    )
    return {
        "scene": scene,
        "displacement": comp,
        "coefficient": "C/C_uniform" if coef == "C" else coef,
        "paper": target,
        "periodic_mean": pm,
        "periodic_std": std(per),
        "displacement_mean": dm,
        "displacement_std": std(dis),
        "difference": float(np.mean(dis - per)),
        "difference_std": std(dis - per),
        "periodic_error": pe,
        "displacement_error": de,
        "closer": closer,
        "improvement": pe - de,
        "resolved": bool(np.isfinite(std(dis - per)) and abs(dm - pm) > 2 * std(dis - per)),
        "n_seeds": n,
    }
