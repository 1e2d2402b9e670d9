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
from .grid import (
    FOURIER_COEFFICIENTS,
    PACKING_MEASURES,
    REFERENCE,
)
from .paper import PAPER_C_UNIT, PAPER_CONDITIONS, paper_comparison, paper_scenes, paper_value
from .variants import DISPLACEMENT_REFERENCE


def fourier_table(ds: xr.Dataset) -> pd.DataFrame:
    """Table 2: eqn 75 coefficients, mean and standard deviation over seeds.

    One row per (scene, displacement component, method); columns ``C``, ``a2``, ``b2``,
    ``a4``, ``b4`` (means over seeds), ``<coef>_std``, ``n_seeds``, ``boundary`` (the
    discrete solve's boundary condition, empty for the estimates) and ``<coef>_paper``:
    the paper's printed Table 2 value of that method (:mod:`granmod.study.paper`; both
    boundaries of the discrete solve against its computer simulation) in the scenes of the
    paper's set-up (:func:`granmod.study.paper.paper_scenes`), NaN elsewhere. ``C_paper``
    is the printed number of the paper's column ``C x 10^-3`` (no unit given).
    """
    if "fourier" not in ds:
        raise ParameterError("the study dataset has no 'fourier' variable (no fields computed)")
    f = ds["fourier"]
    mean = f.mean("seed", skipna=True)
    std = (
        f.std("seed", ddof=1, skipna=True) if f.sizes["seed"] > 1 else xr.zeros_like(mean) * np.nan
    )
    count = f.notnull().sum("seed")
    at_paper = set(paper_scenes(ds))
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
                row["boundary"] = (
                    str(ds["boundary"].sel({"scene": scene, "method": method}).values)
                    if "boundary" in ds.coords
                    else ""
                )
                for c in FOURIER_COEFFICIENTS:
                    row[f"{c}_paper"] = (
                        paper_value(str(comp), str(method), c)
                        if str(scene) in at_paper
                        else float("nan")
                    )
                rows.append(row)
    return pd.DataFrame(rows)


_PAPER_NOTE = (
    " `[paper …]`: the paper's printed Table 2 value of the method (both boundaries of the "
    "discrete solve against its computer simulation; the paper's C column is `C × 10⁻³`, "
    "unit not stated)."
)


def table_markdown(table: pd.DataFrame, *, length_unit: str = "mm") -> str:
    """Table 2 as a Markdown table (means over seeds, ``± std`` when several seeds).

    ``C`` is shown in a power of ten of the length unit chosen from its largest value.
    Where the table has the paper's values (``<coef>_paper``), each cell ends with
    ``[paper <value>]``; the paper's ``C`` is its printed number (column ``C x 10^-3``).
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
            paper = r.get(f"{c}_paper", np.nan)
            if pd.notna(paper):
                printed = " (column C × 10⁻³, no unit)" if c == "C" else ""
                text += f" [paper {paper:g}{printed}]"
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
    comparison: pd.DataFrame | None = None,
    comparison_csv: str | os.PathLike[str] | None = None,
) -> None:
    """Write Table 2 as CSV and Markdown (each atomically).

    ``comparison`` (:func:`granmod.study.paper_comparison`) is appended to the Markdown
    (:func:`comparison_markdown`) and written to ``comparison_csv`` (dimensionless columns;
    an empty file when the study has no scene of the paper's set-up).

    The CSV columns carry their units: ``C (<length_unit>)`` and ``C_std (<length_unit>)``
    (the mean relative displacement of eqn 75 is a length), the shape coefficients ``a2``,
    ``b2``, ``a4``, ``b4`` and their ``_std`` are ``(1)``. The paper's values
    (``<coef>_paper``): ``C_paper`` is the printed number of its ``C x 10^-3`` column, whose
    unit the paper does not state; the others are ``(1)``.
    """

    def unit(c: str) -> str:
        if c == "C_paper":
            return PAPER_C_UNIT
        return length_unit if c.split("_")[0] == "C" else "1"

    units = {
        c: f"{c} ({unit(c)})" for c in table.columns if c.split("_")[0] in FOURIER_COEFFICIENTS
    }
    _write_text(csv, table.rename(columns=units).to_csv(index=False, float_format="%.6g"))
    _write_text(
        markdown,
        "Table 2: coefficients of the Fourier approximation (eqn 75) of the relative-"
        "displacement distributions, mean ± standard deviation over seeds."
        + (_PAPER_NOTE if any(c.endswith("_paper") for c in table.columns) else "")
        + "\n\n"
        + table_markdown(table, length_unit=length_unit)
        + ("\n" + comparison_markdown(comparison) if comparison is not None else ""),
    )
    if comparison_csv is not None:
        comp = comparison if comparison is not None else pd.DataFrame()
        dimensionless = {  # every number of the comparison is a ratio or a shape coefficient
            c: f"{c} (1)" for c in comp.columns if c != "n_seeds" and comp[c].dtype.kind == "f"
        }
        _write_text(
            comparison_csv,
            comp.rename(columns=dimensionless).to_csv(index=False, float_format="%.6g"),
        )


def comparison_markdown(comparison: pd.DataFrame) -> str:
    """Both boundaries' Table 2 against the paper (:func:`granmod.study.paper_comparison`).

    One Markdown table per scene and a sentence per coefficient: which set-up is closer to
    the paper's computer simulation and by how much, against the seeds' spread.
    """
    if comparison is None or not len(comparison):
        return ""
    out = [
        "Table 2 against the paper: the discrete solve with the periodic boundary and with "
        "the displacement boundary (eqn 10, the paper's computer simulation), mean ± standard "
        "deviation over the seeds; `C` as C / C(uniform strain) of the same seed (the paper's "
        "C column has no unit; its C / C(uniform) is 1.0); Δ = displacement − periodic, paired "
        f"per seed. Paper: packing A, Ks/Kn = {PAPER_CONDITIONS['ks_kn']:g}, load "
        f"'{PAPER_CONDITIONS['load']}'.",
        "",
        "| scene | displacement | coefficient | paper | periodic | displacement | Δ (paired) "
        "| closer to the paper | by |",
        "|---|---|---|---:|---:|---:|---:|---|---:|",
    ]

    def pm(mean: float, std: float, sign: str = "") -> str:
        return f"{mean:{sign}.3f}" + (f" ± {std:.3f}" if np.isfinite(std) else "")

    for _, r in comparison.iterrows():
        by = f"{abs(r['improvement']):.3f}" if r["closer"] != "equal" else "—"
        out.append(
            f"| {r['scene']} | {r['displacement']} | {r['coefficient']} | {r['paper']:g} | "
            f"{pm(r['periodic_mean'], r['periodic_std'])} | "
            f"{pm(r['displacement_mean'], r['displacement_std'])} | "
            f"{pm(r['difference'], r['difference_std'], '+')} | {r['closer']} | {by} |"
        )
    out.append("")
    for _, r in comparison.iterrows():
        out.append("- " + _verdict(r))
    return "\n".join(out) + "\n"


def _verdict(r: pd.Series) -> str:
    """One sentence: which boundary is closer to the paper, by how much, against the spread.

    The shift between the set-ups is *resolved* when the paired per-seed difference is
    more than twice its standard deviation over the seeds (the seeds are the same packings
    for both boundaries, so their packing-to-packing scatter cancels in the pair).
    """
    name = f"{r['scene']} {r['displacement']} {r['coefficient']}"
    errs = (
        f"|periodic − paper| = {r['periodic_error']:.3f}, "
        f"|displacement − paper| = {r['displacement_error']:.3f}"
    )
    if r["closer"] == "equal":
        head = f"{name}: both set-ups are equally close to the paper's {r['paper']:g} ({errs})"
    else:
        head = (
            f"{name}: {r['closer']} is closer to the paper's {r['paper']:g}, by "
            f"{abs(r['improvement']):.3f} ({errs})"
        )
    parts = [head]
    d, ds_ = float(r["difference"]), float(r["difference_std"])
    if np.isfinite(ds_) and ds_ > 0:
        resolved = bool(r.get("resolved", abs(d) > 2 * ds_))
        parts.append(
            f"the shift displacement − periodic, {d:+.3f} ± {ds_:.3f} paired over "
            f"{int(r['n_seeds'])} seeds, is {abs(d) / ds_:.1f} × its spread: "
            + ("resolved" if resolved else "within the seeds' spread")
        )
    spread = max(float(r["periodic_std"]), float(r["displacement_std"]))
    nearest = min(float(r["periodic_error"]), float(r["displacement_error"]))
    if np.isfinite(spread) and spread > 0:
        parts.append(
            f"the paper's value is {nearest / spread:.1f} × the seeds' standard deviation "
            f"({spread:.3f}) from the nearer mean"
        )
    return "; ".join(parts) + "."


def _write_text(path: str | os.PathLike[str], text: str) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as (tmp,):
        tmp.write_text(text)


def modulus_ratio_summary(ds: xr.Dataset, variable: str = "M") -> pd.DataFrame:
    """Mean (over seeds) of the primary M per scene, method and Ks/Kn (report table).

    ``variable``: ``M`` (against the periodic discrete solve) or ``M_displacement``
    (against the displacement boundary); the reference itself and methods a scene does not
    run (all NaN) are left out.
    """
    reference = DISPLACEMENT_REFERENCE if variable.endswith("_displacement") else REFERENCE
    m = ds[variable].mean("seed", skipna=True)
    rows = []
    for scene in m["scene"].values:
        for method in m["method"].values:
            if method == reference:
                continue
            values = m.sel({"scene": scene, "method": method})
            if not bool(values.notnull().any()):
                continue
            row: dict[str, str | float] = {"scene": str(scene), "method": str(method)}
            for k in m["ks_kn"].values:
                row[f"{float(k):g}"] = float(values.sel(ks_kn=k))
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
        lines += _summary_lines(modulus_ratio_summary(ds))
    if "M_displacement" in ds:
        lines += [
            "M against the discrete solve with the displacement boundary (eqn 10, the "
            "paper's set-up): `M_displacement` = estimate / discrete-displacement, in the "
            "scenes that run it; the row of the periodic discrete solve is "
            "C_2222(periodic) / C_2222(displacement), below 1 (a stiffer constraint).",
            "",
        ]
        lines += _summary_lines(modulus_ratio_summary(ds, "M_displacement"))
    if "wall_time" in ds:
        lines += ["## Cost", "", cost_text(ds), ""]
    if table is not None and len(table):
        lines += [
            "## Table 2: Fourier coefficients of the relative-displacement distributions (eqn 75)",
            "",
            "Mean ± standard deviation over the seeds." + _PAPER_NOTE,
            "",
            table_markdown(table, length_unit=str(ds.attrs.get("length_unit", ""))),
        ]
    comparison = paper_comparison(ds) if "fourier" in ds else pd.DataFrame()
    if len(comparison):
        lines += [
            "## Table 2 against the paper: periodic and displacement boundaries",
            "",
            comparison_markdown(comparison),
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


def _summary_lines(summary: pd.DataFrame) -> list[str]:
    """A :func:`modulus_ratio_summary` as Markdown table lines."""
    cols = [c for c in summary.columns if c not in ("scene", "method")]
    lines = ["| scene | method | " + " | ".join(f"Ks/Kn={c}" for c in cols) + " |"]
    lines.append("|---|---|" + "---:|" * len(cols))
    for _, r in summary.iterrows():
        label = METHOD_LABELS.get(r["method"], r["method"])
        lines.append(
            f"| {r['scene']} | {label} | " + " | ".join(f"{r[c]:.3f}" for c in cols) + " |"
        )
    lines.append("")
    return lines


def write_report(text: str, path: str | os.PathLike[str]) -> None:
    """Write the Markdown report atomically."""
    _write_text(path, text)
