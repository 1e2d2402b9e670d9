"""Table 2 (eqn 75 coefficients over seeds) and the Markdown report of a study."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr

from ..errors import ParameterError
from ..io import atomic_write
from ..styles import METHOD_LABELS
from .grid import FOURIER_COEFFICIENTS, PACKING_MEASURES, REFERENCE


def fourier_table(ds: xr.Dataset) -> pd.DataFrame:
    """Table 2: eqn 75 coefficients, mean and standard deviation over seeds.

    One row per (scene, displacement component, method); columns ``C``, ``a2``, ``b2``,
    ``a4``, ``b4`` (means over seeds), ``<coef>_std`` and ``n_seeds``.
    """
    if "fourier" not in ds:
        raise ParameterError("the study dataset has no 'fourier' variable (no fields computed)")
    f = ds["fourier"]
    mean = f.mean("seed", skipna=True)
    std = (
        f.std("seed", ddof=1, skipna=True) if f.sizes["seed"] > 1 else xr.zeros_like(mean) * np.nan
    )
    count = f.notnull().sum("seed")
    rows = []
    for scene in f["scene"].values:
        for comp in f["displacement"].values:
            for method in f["method"].values:
                sel = {"scene": scene, "displacement": comp, "method": method}
                n = int(count.sel(sel).isel(coefficient=0))
                if n == 0:
                    continue
                row: dict[str, Any] = {
                    "scene": str(scene),
                    "displacement": str(comp),
                    "method": str(method),
                }
                for c in FOURIER_COEFFICIENTS:
                    row[c] = float(mean.sel({**sel, "coefficient": c}))
                for c in FOURIER_COEFFICIENTS:
                    row[f"{c}_std"] = float(std.sel({**sel, "coefficient": c}))
                row["n_seeds"] = n
                rows.append(row)
    return pd.DataFrame(rows)


def table_markdown(table: pd.DataFrame, *, length_unit: str = "mm") -> str:
    """Table 2 as a Markdown table (means over seeds, ``± std`` when several seeds).

    ``C`` is shown in a power of ten of the length unit chosen from its largest value.
    """
    # the CSV's columns carry their units (write_table): "C (mm)" is "C"
    table = table.rename(columns=lambda c: str(c).split(" (")[0])
    top = float(np.nanmax(np.abs(table["C"]))) if len(table) else 0.0
    power = int(np.floor(np.log10(top))) if top > 0 else 0
    c_scale = 10.0**-power
    c_unit = f"10{_superscript(power)} {length_unit}" if power else length_unit
    head = (
        f"| scene | displacement | method | C ({c_unit}) | a2 | b2 | a4 | b4 |\n"
        "|---|---|---|---:|---:|---:|---:|---:|\n"
    )
    lines = []
    for _, r in table.iterrows():
        cells = []
        for c in FOURIER_COEFFICIENTS:
            scale = c_scale if c == "C" else 1.0
            v, s = r[c] * scale, r[f"{c}_std"] * scale
            fmt = "{:.3g}" if c == "C" else "{:.3f}"
            text = fmt.format(v)
            if np.isfinite(s) and r["n_seeds"] > 1:
                text += " ± " + ("{:.2g}" if c == "C" else fmt).format(s)
            cells.append(text)
        label = METHOD_LABELS.get(r["method"], r["method"])
        lines.append(
            f"| {r['scene']} | {r['displacement']} | {label} | " + " | ".join(cells) + " |"
        )
    return head + "\n".join(lines) + "\n"


def _superscript(n: int) -> str:
    return str(n).translate(str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹"))


def write_table(
    table: pd.DataFrame,
    csv: str | os.PathLike[str],
    markdown: str | os.PathLike[str],
    *,
    length_unit: str = "mm",
) -> None:
    """Write Table 2 as CSV and Markdown (each atomically).

    The CSV columns carry their units: ``C (<length_unit>)`` and ``C_std (<length_unit>)``
    (the mean relative displacement of eqn 75 is a length), the shape coefficients ``a2``,
    ``b2``, ``a4``, ``b4`` and their ``_std`` are ``(1)``.
    """
    units = {
        c: f"{c} ({length_unit if c.split('_')[0] == 'C' else '1'})"
        for c in table.columns
        if c.split("_")[0] in FOURIER_COEFFICIENTS
    }
    _write_text(csv, table.rename(columns=units).to_csv(index=False, float_format="%.6g"))
    _write_text(
        markdown,
        "Table 2: coefficients of the Fourier approximation (eqn 75) of the relative-"
        "displacement distributions, mean ± standard deviation over seeds.\n\n"
        + table_markdown(table, length_unit=length_unit),
    )


def _write_text(path: str | os.PathLike[str], text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as (tmp,):
        tmp.write_text(text)


def modulus_ratio_summary(ds: xr.Dataset) -> pd.DataFrame:
    """Mean (over seeds) of the primary M per scene, method and Ks/Kn (report table)."""
    m = ds["M"].mean("seed", skipna=True)
    rows = []
    for scene in m["scene"].values:
        for method in m["method"].values:
            if method == REFERENCE:
                continue
            row = {"scene": str(scene), "method": str(method)}
            for k in m["ks_kn"].values:
                row[f"{float(k):g}"] = float(m.sel({"scene": scene, "method": method, "ks_kn": k}))
            rows.append(row)
    return pd.DataFrame(rows)


def cost_text(ds: xr.Dataset) -> str:
    """The report's Cost paragraph: the wall time of every method over the grid.

    For a method that factorises (``time_factorisation`` recorded), the factorisation time
    is given as the factorisation alone; the solver library's start-up
    (``time_solver_startup``: loading PARDISO, paid once by a process's first
    factorisation; not said where none was paid, e.g. SuperLU only) is given apart, never
    counted as factorisation.
    """

    def total(name: str, method: Any) -> float:
        da = ds[name].sel({"method": method})
        return float(da.sum(skipna=True))

    parts = []
    for m in ds["method"].values:
        text = f"{m} {total('wall_time', m):.2f} s"
        inner = []
        has = {
            name: name in ds and bool(np.isfinite(ds[name].sel({"method": m}).values).any())
            for name in ("time_factorisation", "time_solver_startup")
        }
        if has["time_factorisation"]:
            inner.append(f"factorisation {total('time_factorisation', m):.2f} s")
        if has["time_solver_startup"] and total("time_solver_startup", m) > 0:
            inner.append(
                f"solver library start-up {total('time_solver_startup', m):.2f} s "
                "(once per process, not factorisation)"
            )
        parts.append(text + (f" ({'; '.join(inner)})" if inner else ""))
    return "Total wall time of the methods over the grid: " + ", ".join(parts) + "."


def report_markdown(
    ds: xr.Dataset,
    *,
    table: pd.DataFrame | None = None,
    figures: Mapping[str, Sequence[str]] | None = None,
    vtk: Mapping[str, str] | None = None,
    snapshots: Mapping[str, Sequence[str]] | None = None,
    study_file: str = "study.nc",
) -> str:
    """A short Markdown report tying the study dataset, Table 2, figures and VTK together.

    ``figures`` maps a caption to relative paths of PNG files; ``vtk`` a scene to the
    relative path of its ParaView file; ``snapshots`` a scene to its VTK snapshot PNGs.
    """
    lines = [f"# granmod study `{ds.attrs.get('study', '')}`", ""]
    a = ds.attrs
    lines += [
        f"granmod {a.get('granmod_version', '?')}, commit `{a.get('git_commit', '?')}`; "
        f"seeds {a.get('seeds', '')}; stiffness unit {a.get('stiffness_unit', '')}, "
        f"length unit {a.get('length_unit', '')}.",
        "",
        f"Study dataset: [`{study_file}`]({study_file}) (open with `xarray.open_dataset`); "
        f"dims {dict(ds.sizes)}.",
        "",
        "## Packings",
        "",
        "| scene | N | contacts | z | e | rattlers |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for scene in ds["scene"].values:
        m = {k: float(ds[k].sel(scene=scene).mean()) for k in PACKING_MEASURES}
        lines.append(
            f"| {scene} | {m['n_particles']:.0f} | {m['n_contacts']:.0f} | "
            f"{m['coordination']:.3f} | {m['void_ratio']:.3f} | {m['n_rattlers']:.1f} |"
        )
    lines += ["", "(means over seeds)", ""]
    if "M" in ds:
        lines += [
            "## Modulus ratio M = estimate / discrete (Figs 2–3)",
            "",
            "M of C_2222, the modulus under the paper's loading ε_yy (mean over seeds); "
            "`modulus_ratio` in the dataset also holds M for the bulk, shear and Young's moduli.",
            "",
        ]
        summary = modulus_ratio_summary(ds)
        cols = [c for c in summary.columns if c not in ("scene", "method")]
        lines.append("| scene | method | " + " | ".join(f"Ks/Kn={c}" for c in cols) + " |")
        lines.append("|---|---|" + "---:|" * len(cols))
        for _, r in summary.iterrows():
            label = METHOD_LABELS.get(r["method"], r["method"])
            lines.append(
                f"| {r['scene']} | {label} | " + " | ".join(f"{r[c]:.3f}" for c in cols) + " |"
            )
        lines.append("")
    if "wall_time" in ds:
        lines += ["## Cost", "", cost_text(ds), ""]
    if table is not None and len(table):
        lines += [
            "## Table 2: Fourier coefficients of the relative-displacement distributions (eqn 75)",
            "",
            table_markdown(table, length_unit=str(ds.attrs.get("length_unit", ""))),
        ]
    for caption, paths in (figures or {}).items():
        lines += [f"## {caption}", ""]
        lines += [f"![{caption}]({p})" for p in paths]
        lines.append("")
    if vtk:
        lines += ["## VTK files (open in ParaView)", ""]
        lines += [f"- {scene}: [`{p}`]({p})" for scene, p in vtk.items()]
        lines.append("")
    for scene, pngs in (snapshots or {}).items():
        if pngs:
            lines += [f"### Snapshots of scene {scene} (cell stress, contact forces)", ""]
            lines += [f"![{Path(p).stem}]({p})" for p in pngs]
            lines.append("")
    return "\n".join(lines)


def write_report(text: str, path: str | os.PathLike[str]) -> None:
    """Write the Markdown report atomically."""
    _write_text(path, text)
