"""The study dataset: the job datasets of a study combined on the grid, with ``M``.

:func:`combine` lays the job datasets out on ``(scene, seed, ks_kn, method)``, adds the
modulus ratio ``M = estimate / discrete`` (the paper's Figs 2-3), the diagnostics, the
packing measures, the eqn 75 coefficients (Table 2) and the provenance attributes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from ..errors import ParameterError
from ..io import atomic_write
from ..packing import Packing
from .grid import (
    DISPLACEMENT_QUANTITIES,
    FOURIER_COEFFICIENTS,
    GRID_DIMS,
    MODULI,
    PACKING_MEASURES,
    PRIMARY_MODULUS,
    REFERENCE,
    ordered_methods,
)
from .jobs import ResultRecord
from .provenance import provenance
from .variants import DISPLACEMENT_REFERENCE


def fourier_dataarray(packing: Packing, result: xr.Dataset, load: str = "paper") -> xr.DataArray:
    """Eqn 75 coefficients of one result (:func:`granmod.analysis.fourier_coefficients`).

    Dims ``(displacement, coefficient)``: normal ``delta . n`` and tangential
    ``|delta . t|``; ``C`` is the mean over the contacts (length unit), ``a2 ... b4`` the
    exact Fourier projections of the contact-direction density (see :mod:`granmod.analysis`).
    """
    from ..analysis import fourier_coefficients

    data = [
        [fourier_coefficients(result, packing, q, load=load)[c] for c in FOURIER_COEFFICIENTS]
        for q in DISPLACEMENT_QUANTITIES.values()
    ]
    return xr.DataArray(
        np.array(data, dtype=float),
        dims=("displacement", "coefficient"),
        coords={
            "displacement": list(DISPLACEMENT_QUANTITIES),
            "coefficient": list(FOURIER_COEFFICIENTS),
        },
    )


# ---------------------------------------------------------------- the study dataset
def _scalar(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.generic):
        return value.item()
    return value


#: A job result: the dataset, or its record read from a packing's solves file.
Result = xr.Dataset | ResultRecord


def combine(
    results: Iterable[Result],
    *,
    packings: Mapping[tuple[str, int], Packing] | None = None,
    loads: str | Mapping[str, str] = "paper",
    study: str = "study",
    config: Mapping[str, Any] | None = None,
    scenes: Mapping[str, Mapping[str, Any]] | None = None,
) -> xr.Dataset:
    """The combined study dataset of the job datasets of one study.

    Parameters
    ----------
    results : iterable of Dataset or ResultRecord
        Job datasets from :func:`run_job` (attributes ``scene``, ``seed``, ``ks_kn``,
        ``method``), or their records from solves files
        (:func:`granmod.study.jobs.read_solves`). Grid points missing from the jobs are NaN.
    packings : mapping, optional
        ``(scene, seed) -> Packing``, needed for the eqn 75 coefficients of the jobs that
        carry fields (2D only).
    loads : str or mapping
        Load case of the Fourier coefficients, or scene -> load case.
    study : str
        Study name (attribute).
    config : mapping, optional
        The study's configuration, stored as JSON in the attributes (provenance).
    scenes : mapping, optional
        The expanded scenes (:func:`expand_scenes`): the packing parameters a study varies
        become coordinates along ``scene`` (``vary_coordination``, ``vary_n``, ...).

    Returns
    -------
    Dataset
        Dims ``(scene, seed, ks_kn, method, ...)``: ``stiffness``, ``stiffness_voigt``,
        the moduli, ``modulus_ratio`` (``M = estimate / discrete``, with a ``modulus``
        dim) and ``M`` (its ``c2222`` slice, the paper's), diagnostics (NaN where a method
        has none), ``wall_time`` (attribute ``role = "timing"``), the packing measures
        per ``(scene, seed)`` and ``fourier`` (eqn 75) at the field Ks/Kn. Coordinate
        ``boundary`` ``(scene, method)``: the boundary condition of each discrete solve
        (``periodic`` or ``displacement``; empty for the estimates). Where the jobs hold
        the ``discrete-displacement`` variant, ``modulus_ratio_displacement`` and
        ``M_displacement`` are the ratios against it (estimate / discrete with the
        paper's displacement boundary). With ``scenes``, coordinate ``preset`` along
        ``scene``: the preset of a scene's packing when it is used unchanged (no
        ``overrides``), else empty (the paper's Table 2 is of preset ``A``).
    """
    results = list(results)
    if not results:
        raise ParameterError("combine: no job datasets to combine")
    g = _Grid.of(results)
    out = _skeleton(g, results[0])
    _add_tensors(out, g, results)
    _add_diagnostics(out, g, results)
    if REFERENCE in g.methods:
        _add_modulus_ratio(out)
    if DISPLACEMENT_REFERENCE in g.methods:
        _add_modulus_ratio(out, DISPLACEMENT_REFERENCE, "_displacement")
    _add_packing_measures(out, g, results)
    if packings is not None:
        _add_fourier(out, g, results, packings, loads)
    _label_coordinates(out)
    _add_boundary(out, g, results)
    _add_vary_coordinates(out, g, scenes or {})
    _add_presets(out, g, scenes or {})
    out.attrs.update(provenance(study=study, config=config, seeds=g.seeds, first=results[0]))
    return out


@dataclass(frozen=True)
class _Grid:
    """The grid points of the job datasets: ``keys[i]`` = (scene, seed, ks_kn, method)."""

    keys: list[tuple[str, int, float, str]]
    scenes: list[str]
    seeds: list[int]
    ks: list[float]
    methods: list[str]
    index: dict[tuple[str, int, float, str], tuple[int, int, int, int]]

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return (len(self.scenes), len(self.seeds), len(self.ks), len(self.methods))

    @classmethod
    def of(cls, results: list[Result]) -> _Grid:
        keys = [
            (
                str(r.attrs["scene"]),
                int(r.attrs["seed"]),
                float(r.attrs["ks_kn"]),
                str(r.attrs["method"]),
            )
            for r in results
        ]
        if len(set(keys)) != len(keys):
            dup = sorted({k for k in keys if keys.count(k) > 1})
            raise ParameterError(f"combine: repeated grid points {dup[:3]}")
        scenes = list(dict.fromkeys(k[0] for k in keys))
        seeds = sorted({k[1] for k in keys})
        ks = sorted({k[2] for k in keys})
        methods = ordered_methods(k[3] for k in keys)
        pos = [{v: i for i, v in enumerate(axis)} for axis in (scenes, seeds, ks, methods)]
        index = {k: (pos[0][k[0]], pos[1][k[1]], pos[2][k[2]], pos[3][k[3]]) for k in keys}
        return cls(keys, scenes, seeds, ks, methods, index)


def _skeleton(g: _Grid, first: Result) -> xr.Dataset:
    """The empty study dataset: grid coordinates and the tensor index coordinates."""
    coords: dict[str, Any] = {
        "scene": g.scenes,
        "seed": g.seeds,
        "ks_kn": g.ks,
        "method": g.methods,
    }
    for c in ("voigt_i", "voigt_j", "strain_ij", "strain_kl"):
        coords[c] = first[c].values
    out = xr.Dataset(coords=coords)
    out["ks_kn"].attrs.update(long_name="contact stiffness ratio Ks/Kn", units="1")
    out["seed"].attrs.update(long_name="random seed of the packing generator", units="1")
    return out


def _add_tensors(out: xr.Dataset, g: _Grid, results: list[Result]) -> None:
    """Stiffness tensors and moduli on the grid (NaN at missing grid points)."""
    first, shape, index, keys = results[0], g.shape, g.index, g.keys
    tensor_vars = ["stiffness", "stiffness_voigt", *MODULI, "poisson_ratio"]
    for name in tensor_vars:
        var = first[name]
        arr = np.full(shape + var.shape, np.nan)
        for r, k in zip(results, keys, strict=True):
            arr[index[k]] = r[name].values
        out[name] = xr.DataArray(arr, dims=GRID_DIMS + var.dims, attrs=dict(var.attrs))


def _add_diagnostics(out: xr.Dataset, g: _Grid, results: list[Result]) -> None:
    """Diagnostics: the union over methods; numbers as float (NaN where absent)."""
    shape, index, keys = g.shape, g.index, g.keys
    diag_names: dict[str, str] = {}
    for r in results:
        for name, var in r.data_vars.items():
            if var.attrs.get("role") == "diagnostic":
                diag_names.setdefault(str(name), var.attrs.get("long_name", str(name)))
    for name, long_name in diag_names.items():
        values = {
            k: _scalar(r[name].values.item())
            for r, k in zip(results, keys, strict=True)
            if name in r
        }
        is_text = any(isinstance(v, str) for v in values.values())
        arr = np.full(shape, "" if is_text else np.nan, dtype=object if is_text else float)
        for k, v in values.items():
            arr[index[k]] = str(v) if is_text else float(v)
        timing = is_timing(name)
        attrs = {"long_name": long_name, "role": "timing" if timing else "diagnostic"}
        if name == "wall_time":
            attrs.update(units="s", long_name="wall time of the method's compute()")
        elif timing:
            attrs["units"] = "s"
        else:
            attrs["units"] = "" if is_text else "1"
        out[name] = xr.DataArray(arr.astype(str) if is_text else arr, dims=GRID_DIMS, attrs=attrs)


def _add_modulus_ratio(out: xr.Dataset, reference: str = REFERENCE, suffix: str = "") -> None:
    """``modulus_ratio<suffix>`` = estimate / ``reference``, and ``M<suffix>`` (C_2222)."""
    mods = out[list(MODULI)].to_array("modulus")
    ref = mods.sel({"method": reference})
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = mods / ref
    out["modulus_ratio" + suffix] = ratio.transpose(*GRID_DIMS, "modulus").assign_attrs(
        long_name=f"modulus ratio M = estimate / {reference}", units="1"
    )
    out["M" + suffix] = (
        out["modulus_ratio" + suffix]
        .sel(modulus=PRIMARY_MODULUS, drop=True)
        .assign_attrs(
            long_name=(
                f"modulus ratio M of C_2222 (the modulus under the paper's loading eps_yy), "
                f"estimate / {reference} (paper Figs 2-3)"
            ),
            units="1",
        )
    )


def _add_boundary(out: xr.Dataset, g: _Grid, results: list[Result]) -> None:
    """Coordinate ``boundary`` (scene, method): each discrete solve's boundary condition."""
    arr = np.full((len(g.scenes), len(g.methods)), "", dtype=object)
    for r, k in zip(results, g.keys, strict=True):
        if "boundary" in r.attrs:
            i, _, _, m = g.index[k]
            arr[i, m] = str(r.attrs["boundary"])
    out.coords["boundary"] = xr.DataArray(
        arr.astype(str),
        dims=("scene", "method"),
        attrs={
            "long_name": (
                "boundary condition of the discrete solve: periodic, or displacement (the "
                "boundary layer held at the mean strain, eqn 10); empty for the estimates"
            ),
            "units": "1",
        },
    )


def _add_presets(out: xr.Dataset, g: _Grid, scenes: Mapping[str, Mapping[str, Any]]) -> None:
    """Coordinate ``preset`` along ``scene``: the unchanged preset of each scene's packing."""
    if not scenes:
        return
    values = []
    for name in g.scenes:
        src = scenes.get(name, {}).get("packing", {})
        unchanged = "preset" in src and not src.get("overrides")
        values.append(str(src["preset"]).upper() if unchanged else "")
    out.coords["preset"] = xr.DataArray(
        np.array(values, dtype=str),
        dims="scene",
        attrs={
            "long_name": "preset of the scene's packing, used unchanged (empty otherwise)",
            "units": "1",
        },
    )


def _add_packing_measures(out: xr.Dataset, g: _Grid, results: list[Result]) -> None:
    """Packing measures per (scene, seed), from the job attributes."""
    shape, index, keys = g.shape, g.index, g.keys
    measures = PACKING_MEASURES
    for name, (attr, long_name, units) in measures.items():
        arr = np.full(shape[:2], np.nan)
        for r, k in zip(results, keys, strict=True):
            if attr in r.attrs:
                arr[index[k][:2]] = float(r.attrs[attr])
        out[name] = xr.DataArray(
            arr, dims=("scene", "seed"), attrs={"long_name": long_name, "units": units}
        )


def _add_fourier(
    out: xr.Dataset,
    g: _Grid,
    results: list[Result],
    packings: Mapping[tuple[str, int], Packing],
    loads: str | Mapping[str, str],
) -> None:
    """Eqn 75 coefficients where fields were computed, at one Ks/Kn (2D packings)."""
    first, index, keys = results[0], g.index, g.keys
    scenes_list, seeds, methods = g.scenes, g.seeds, g.methods
    field_jobs = [
        (r, k)
        for r, k in zip(results, keys, strict=True)
        if "normal_displacement" in r and (k[0], k[1]) in packings
    ]
    field_ks = sorted({k[2] for _, k in field_jobs})
    if (
        field_jobs
        and len(field_ks) == 1
        and packings[(field_jobs[0][1][0], field_jobs[0][1][1])].dim == 2
    ):
        arr = np.full(
            (
                len(scenes_list),
                len(seeds),
                len(methods),
                len(DISPLACEMENT_QUANTITIES),
                len(FOURIER_COEFFICIENTS),
            ),
            np.nan,
        )
        for r, k in field_jobs:
            i, s, _, m = index[k]
            load = loads if isinstance(loads, str) else loads.get(k[0], "paper")
            ds = r.to_dataset() if isinstance(r, ResultRecord) else r
            arr[i, s, m] = fourier_dataarray(packings[(k[0], k[1])], ds, load).values
        length = first.attrs.get("length_unit", "")
        out["fourier"] = xr.DataArray(
            arr,
            dims=("scene", "seed", "method", "displacement", "coefficient"),
            coords={
                "displacement": list(DISPLACEMENT_QUANTITIES),
                "coefficient": list(FOURIER_COEFFICIENTS),
            },
            attrs={
                "long_name": (
                    "eqn 75 Fourier coefficients of the contact-direction distribution of the "
                    "relative displacements (normal: delta.n, tangential: |delta.t|); C (mean "
                    f"over the contacts) in {length}, a2, b2, a4, b4 dimensionless"
                ),
                "units": f"C: {length}; others: 1",
                "ks_kn": field_ks[0],
                "load": loads if isinstance(loads, str) else json.dumps(dict(loads)),
            },
        )


def _label_coordinates(out: xr.Dataset) -> None:
    """Long names and units of the coordinates."""
    for c, long_name in (
        ("voigt_i", "Voigt component (stress)"),
        ("voigt_j", "Voigt component (strain, engineering shear)"),
        ("strain_ij", "non-symmetric strain component ij"),
        ("strain_kl", "non-symmetric strain component kl"),
        ("scene", "scene name"),
        ("method", "method name"),
        ("modulus", "modulus compared by M"),
        (
            "displacement",
            "relative-displacement component (normal: delta.n, tangential: |delta.t|)",
        ),
        ("coefficient", "eqn 75 Fourier coefficient"),
    ):
        if c in out.coords:
            out[c].attrs.update(long_name=long_name, units="1")


def _add_vary_coordinates(
    out: xr.Dataset, g: _Grid, scenes: Mapping[str, Mapping[str, Any]]
) -> None:
    """``vary_<key>`` coordinates along ``scene``: the packing parameters a study varies."""
    scenes_list = g.scenes
    vary_keys = sorted({k for sc in scenes.values() for k in sc.get("vary", {})})
    for key in vary_keys:
        values = [scenes.get(name, {}).get("vary", {}).get(key) for name in scenes_list]
        numeric = all(isinstance(v, (int, float)) for v in values)
        out.coords[f"vary_{key}"] = xr.DataArray(
            np.array([np.nan if v is None else v for v in values], float)
            if numeric
            else np.array(["" if v is None else str(v) for v in values]),
            dims="scene",
            attrs={"long_name": f"packing parameter {key} varied by the study", "units": "1"},
        )


def is_timing(name: str) -> bool:
    """Whether a diagnostic is a time measurement (``wall_time``, ``time_*``, ``*_time``)."""
    return name.startswith("time_") or name.endswith("_time")


def write_study(ds: xr.Dataset, path: str | os.PathLike[str]) -> Path:
    """Write the study dataset atomically (a temporary file, then ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    encoding = {
        name: {"zlib": True, "complevel": 4}
        for name, var in ds.data_vars.items()
        if var.dtype.kind == "f" and var.ndim > 0
    }
    with atomic_write(path) as (tmp,):
        ds.to_netcdf(tmp, encoding=encoding)
    return path


def deterministic_part(ds: xr.Dataset) -> xr.Dataset:
    """The study dataset without its timing variables (what a rerun must reproduce)."""
    timing = [n for n, v in ds.data_vars.items() if v.attrs.get("role") == "timing"]
    return ds.drop_vars(timing)
