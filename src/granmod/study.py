"""Parameter studies: scenes, the study grid, job datasets and the combined study dataset.

A **scene** names what a user wants to know about one kind of packing: the packing source
(a preset, generator parameters or CSV files), the contact law (``kn``, ``stiffness_unit``),
the load case, the methods and the outputs (moduli, fields, figures, VTK). A **study** is a
grid over scene parameters: Ks/Kn, seeds and methods (dimensions of the study dataset) and,
through ``vary``, packing parameters (coordination, void ratio, size distribution, N), each
combination of which becomes its own scene.

The Snakemake workflow (``workflow/rules``) runs one job per (scene, seed) packing and one per
(scene, seed, Ks/Kn, method) solve; this module holds everything those jobs do besides the
method itself: expanding the grid, building a packing from its source, running one job,
combining the job datasets into the study dataset with the modulus ratio
``M = estimate / discrete`` (the paper's Figs 2-3; ``C_2222``, the modulus under the paper's
loading ``eps_yy``, is the primary one), the Fourier coefficients of eqn 75 (Table 2), the
tables and the Markdown report.

Examples
--------
>>> study = {"scenes": {"A": {"packing": {"preset": "A"}}},
...          "grid": {"seeds": [1, 2], "ks_kn": [0.1, 1.0]}, "field_ks_kn": 0.1}
>>> scenes = expand_scenes(study)
>>> [(j.scene, j.seed, j.ks_kn, j.method) for j in solve_jobs(study)][:2]
[('A', 1, 0.1, 'discrete'), ('A', 1, 0.1, 'uniform')]
"""

from __future__ import annotations

import copy
import functools
import hashlib
import itertools
import json
import os
import re
import subprocess
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import xarray as xr

from .errors import ParameterError
from .io import atomic_write
from .packing import Packing

#: Dimensions of the study grid, in the order of the study dataset.
GRID_DIMS = ("scene", "seed", "ks_kn", "method")
#: Method names, in the order of the paper's figures (the reference first).
METHOD_ORDER = ("discrete", "uniform", "local", "sc")
#: Reference method of the modulus ratio M.
REFERENCE = "discrete"
#: Moduli compared by M; the first is the paper's (Figs 2-3: the modulus under eps_yy).
MODULI = ("c2222", "bulk_modulus", "shear_modulus", "youngs_modulus")
PRIMARY_MODULUS = "c2222"
#: Coefficients of eqn 75 and the two relative-displacement components of Table 2.
FOURIER_COEFFICIENTS = ("C", "a2", "b2", "a4", "b4")
#: Packing parameters a study may vary (each combination is a scene).
VARY_KEYS = ("coordination", "void_ratio", "sizes", "n")
#: Scene keys that may be set per study in ``defaults``.
SCENE_KEYS = ("packing", "law", "load", "methods", "options", "outputs")
#: Outputs that need the cell and contact fields.
FIELD_OUTPUTS = ("fields", "figures", "vtk")

#: Packing measures per (scene, seed): name -> (job attribute, long name, units).
PACKING_MEASURES: dict[str, tuple[str, str, str]] = {
    "n_particles": ("n_particles", "number of particles", "1"),
    "n_contacts": ("n_contacts", "number of bonded contacts", "1"),
    "void_ratio": ("packing_void_ratio", "void ratio e of the packing", "1"),
    "coordination": ("packing_coordination", "coordination number z = 2 M / N", "1"),
    "n_rattlers": ("packing_n_rattlers", "number of rattlers", "1"),
}

DEFAULT_SCENE: dict[str, Any] = {
    "law": {"kn": 1750.0, "stiffness_unit": "kN/m"},
    "load": "paper",
    "methods": list(METHOD_ORDER),
    "options": {},
    "outputs": {"moduli": True, "fields": False, "figures": True, "vtk": False},
}


# --------------------------------------------------------------------------- the grid
@dataclass(frozen=True)
class SolveJob:
    """One solve of the study grid: a method on one packing at one Ks/Kn."""

    scene: str
    seed: int
    ks_kn: float
    method: str
    fields: bool


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Recursive dict merge (``over`` wins); lists are replaced, not merged."""
    out = copy.deepcopy(dict(base))
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def format_value(value: Any) -> str:
    """A value as it appears in paths and scene names: floats round-trip (``repr``)."""
    if isinstance(value, float):
        return repr(value)
    return re.sub(r"[^A-Za-z0-9.+-]+", "-", str(value)).strip("-")


def expand_scenes(study: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """The scenes of a study, with the study ``defaults`` applied and ``vary`` expanded.

    Each base scene is crossed with every combination of the ``grid.vary`` packing
    parameters; a varied scene is named ``<scene>_<key><value>...`` and records the values
    in ``scene["vary"]``.

    Parameters
    ----------
    study : mapping
        One study of the configuration (``studies.<name>``).

    Returns
    -------
    dict
        Scene name -> scene (``packing``, ``law``, ``load``, ``methods``, ``options``,
        ``outputs``, ``vary``), in configuration order.
    """
    defaults = _merge(DEFAULT_SCENE, study.get("defaults", {}))
    vary = dict(study.get("grid", {}).get("vary", {}) or {})
    keys = [k for k in VARY_KEYS if k in vary] + sorted(set(vary) - set(VARY_KEYS))
    combos = list(itertools.product(*(vary[k] for k in keys))) if keys else [()]
    scenes: dict[str, dict[str, Any]] = {}
    for base_name, base in study["scenes"].items():
        scene = _merge(defaults, base)
        for combo in combos:
            values = dict(zip(keys, combo, strict=True))
            name = base_name + "".join(f"_{k}{format_value(v)}" for k, v in values.items())
            s = copy.deepcopy(scene)
            s["vary"] = values
            src = s["packing"]
            if values:
                if "preset" in src:
                    src["overrides"] = {**src.get("overrides", {}), **values}
                elif "generator" in src:
                    src["generator"] = {**src["generator"], **values}
                else:
                    raise ParameterError(
                        f"scenes.{base_name}.packing: grid.vary {sorted(values)} needs a "
                        "preset or generator packing, not CSV files"
                    )
            scenes[name] = s
    return scenes


def needs_fields(scene: Mapping[str, Any]) -> bool:
    """Whether any requested output of ``scene`` needs the cell and contact fields."""
    outputs = scene.get("outputs", {})
    return any(bool(outputs.get(k, False)) for k in FIELD_OUTPUTS)


def ordered_methods(methods: Iterable[str]) -> list[str]:
    """Methods in the order of :data:`METHOD_ORDER` (unknown names last, as given)."""
    methods = list(dict.fromkeys(methods))
    known = [m for m in METHOD_ORDER if m in methods]
    return known + [m for m in methods if m not in METHOD_ORDER]


def field_ks_kn(study: Mapping[str, Any]) -> float | None:
    """The Ks/Kn at which fields are computed (the figures' and VTK files' value)."""
    value = study.get("field_ks_kn")
    return None if value is None else float(value)


def solve_jobs(study: Mapping[str, Any]) -> list[SolveJob]:
    """Every solve of a study: scenes x seeds x Ks/Kn x the scene's methods.

    ``fields`` is set only where the scene asks for fields (figures, VTK or field output)
    and Ks/Kn is the study's ``field_ks_kn``: every other job computes moduli only.
    """
    grid = study["grid"]
    fks = field_ks_kn(study)
    jobs = []
    for name, scene in expand_scenes(study).items():
        for seed in grid["seeds"]:
            for ks in grid["ks_kn"]:
                ks = float(ks)
                f = needs_fields(scene) and fks is not None and ks == fks
                for m in ordered_methods(scene["methods"]):
                    jobs.append(SolveJob(name, int(seed), ks, m, bool(f)))
    return jobs


def check_study(name: str, study: Mapping[str, Any]) -> None:
    """Checks the schema cannot express; raises :class:`ParameterError` naming the key."""
    from .calculators import METHODS

    where = f"studies.{name}"
    grid = study["grid"]
    for key in ("seeds", "ks_kn"):
        values = list(grid[key])
        if len(set(values)) != len(values):
            raise ParameterError(f"{where}.grid.{key}: repeated values in {values}")
    fks = field_ks_kn(study)
    if fks is not None and fks not in [float(v) for v in grid["ks_kn"]]:
        raise ParameterError(
            f"{where}.field_ks_kn: {fks!r} is not one of grid.ks_kn {list(grid['ks_kn'])}"
        )
    for scene_name, scene in expand_scenes(study).items():
        unknown = [m for m in scene["methods"] if m not in METHODS]
        if unknown:
            raise ParameterError(
                f"{where}.scenes.{scene_name}.methods: unknown method(s) {unknown}; "
                f"known: {sorted(METHODS)}"
            )
        extra = set(scene.get("options", {})) - set(scene["methods"])
        if extra:
            raise ParameterError(
                f"{where}.scenes.{scene_name}.options: options for method(s) {sorted(extra)} "
                f"that the scene does not run ({scene['methods']})"
            )
        if scene["outputs"].get("figures") and REFERENCE not in scene["methods"]:
            raise ParameterError(
                f"{where}.scenes.{scene_name}.outputs.figures: the figures compare every "
                f"method with {REFERENCE!r}, which is not in methods {scene['methods']}"
            )


# ------------------------------------------------------------------------ the jobs
def make_packing(source: Mapping[str, Any], seed: int) -> Packing:
    """The packing of a scene's ``packing`` source for one ``seed``.

    Parameters
    ----------
    source : mapping
        One of ``{"preset": name, "overrides": {...}}``,
        ``{"generator": {"sizes": spec, "void_ratio": e, "coordination": z, "dim": d, ...}}``
        or ``{"csv": {"particles": path, "contacts": path, "cell": [...], ...}}``. A size
        ``spec`` is a string of :func:`granmod.generate.parse_radii`; ``n`` (the ``vary``
        key for N) resizes the size distribution to ``n`` particles, keeping its shape
        (the proportions of a discrete mixture).
    seed : int
        Random seed of the generator (CSV packings ignore it).
    """
    if "preset" in source or "generator" in source:
        from . import generate

        if "preset" in source:
            name = str(source["preset"])
            params = dict(source.get("overrides", {}))
            base = generate.PRESETS.get(name.upper(), {}).get("sizes")
        else:
            name = None
            params = dict(source["generator"])
            base = None
        if isinstance(params.get("sizes"), str):
            params["sizes"] = generate.parse_radii(params["sizes"])
        n = params.pop("n", None)
        if n is not None:
            params["sizes"] = resize_distribution(params.get("sizes", base), int(n))
        if name is not None:
            return generate.preset(name, seed=int(seed), **params)
        sizes = params.pop("sizes")
        return generate.generate_packing(sizes, seed=int(seed), **params)
    if "csv" in source:
        from .io import read_csv_packing

        params = dict(source["csv"])
        return read_csv_packing(params.pop("particles"), params.pop("contacts", None), **params)
    raise ParameterError(f"packing: needs one of preset, generator, csv; got {sorted(source)}")


def resize_distribution(sizes: Any, n: int) -> Any:
    """The size distribution ``sizes`` with ``n`` particles, same shape.

    A discrete mixture keeps its radii and the proportions of its counts (largest
    remainders, so the counts sum to ``n``); uniform and lognormal keep their parameters.
    """
    from .generate import SizeDistribution

    if sizes is None:
        raise ParameterError("n: a size distribution to resize is needed (sizes or a preset)")
    if n < 1:
        raise ParameterError(f"n must be a positive number of particles, got {n}")
    spec = sizes.as_dict()
    kind = spec["kind"]
    if kind == "uniform":
        return SizeDistribution.uniform(spec["low"], spec["high"], n)
    if kind == "lognormal":
        return SizeDistribution.lognormal(spec["median"], spec["sigma"], n)
    counts = np.asarray(spec["counts"], float)
    exact = counts / counts.sum() * n
    new = np.floor(exact).astype(int)
    order = np.argsort(-(exact - new), kind="stable")
    new[order[: n - int(new.sum())]] += 1
    return SizeDistribution.discrete(dict(zip(spec["radii"], new.tolist(), strict=True)))


def run_job(
    packing: Packing,
    *,
    scene: str,
    seed: int,
    ks_kn: float,
    method: str,
    kn: float,
    stiffness_unit: str,
    fields: bool,
    options: Mapping[str, Any] | None = None,
    law: Mapping[str, Any] | None = None,
) -> xr.Dataset:
    """One solve of the grid: :func:`granmod.calculators.compute_moduli` plus its grid keys.

    The dataset is the method's result with attributes ``scene``, ``seed``, ``ks_kn`` and
    the packing measures (``void_ratio``, ``coordination``, ``n_rattlers``) that the study
    dataset collects. ``law`` (from :func:`law_parameters`) selects the Hertz-Mindlin law:
    then ``kn``, ``ks_kn`` and ``stiffness_unit`` do not apply.
    """
    from .calculators import compute_moduli

    law_kw = dict(law or {})
    if law_kw.get("law", "linear") == "linear":
        law_kw = {"kn": kn, "ks_kn": ks_kn, "stiffness_unit": stiffness_unit}
    ds = compute_moduli(packing, method, fields=fields, **law_kw, **dict(options or {}))
    ds.attrs.update(
        {
            "scene": scene,
            "seed": int(seed),
            "ks_kn": float(ks_kn),
            "kn": float(kn),
            "packing_void_ratio": float(packing.void_ratio),
            "packing_coordination": float(packing.coordination),
            "packing_n_rattlers": int(packing.n_rattlers),
            "has_fields": int(bool(fields)),
        }
    )
    return ds


def law_parameters(law: Mapping[str, Any]) -> dict[str, Any]:
    """The :func:`~granmod.calculators.compute_moduli` keywords of a scene's ``law``.

    ``{}`` for the linear law (its ``kn`` and the grid's Ks/Kn are passed on their own);
    for ``type: hertz-mindlin``: ``law``, ``young``, ``poisson`` and ``stiffness_unit`` (the
    scene's ``young_unit``, default MPa).

    Examples
    --------
    >>> law_parameters({"type": "hertz-mindlin", "young": 70e3, "poisson": 0.2})
    {'law': 'hertz-mindlin', 'young': 70000.0, 'poisson': 0.2, 'stiffness_unit': 'MPa'}
    """
    kind = law.get("type", "linear")
    if kind == "linear":
        extra = sorted(set(law) & {"young", "poisson", "young_unit"})
        if extra:
            raise ParameterError(f"law: {extra} need type hertz-mindlin, got type {kind!r}")
        return {}
    if kind != "hertz-mindlin":
        raise ParameterError(f"law.type must be 'linear' or 'hertz-mindlin', got {kind!r}")
    missing = [k for k in ("young", "poisson") if k not in law]
    if missing:
        raise ParameterError(f"law: type hertz-mindlin needs {' and '.join(missing)}")
    return {
        "law": "hertz-mindlin",
        "young": float(law["young"]),
        "poisson": float(law["poisson"]),
        "stiffness_unit": str(law.get("young_unit", "MPa")),
    }


# ------------------------------------------------------------------ eqn 75 (Table 2)
#: Contact quantity of each relative-displacement component (granmod.analysis takes the
#: magnitude of the tangential one, as the paper does).
DISPLACEMENT_QUANTITIES = {
    "normal": "normal_displacement",
    "tangential": "tangential_displacement",
}


def fourier_dataarray(packing: Packing, result: xr.Dataset, load: str = "paper") -> xr.DataArray:
    """Eqn 75 coefficients of one result (:func:`granmod.analysis.fourier_coefficients`).

    Dims ``(displacement, coefficient)``: normal ``delta . n`` and tangential
    ``|delta . t|``; ``C`` is the mean over the contacts (length unit), ``a2 ... b4`` the
    exact Fourier projections of the contact-direction density (see :mod:`granmod.analysis`).
    """
    from .analysis import fourier_coefficients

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


def combine(
    results: Iterable[xr.Dataset],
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
    results : iterable of Dataset
        Job datasets from :func:`run_job` (attributes ``scene``, ``seed``, ``ks_kn``,
        ``method``). Grid points missing from the jobs are NaN.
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
        per ``(scene, seed)`` and ``fourier`` (eqn 75) at the field Ks/Kn.
    """
    results = list(results)
    if not results:
        raise ParameterError("combine: no job datasets to combine")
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
    scenes_list = list(dict.fromkeys(k[0] for k in keys))
    seeds = sorted({k[1] for k in keys})
    ks = sorted({k[2] for k in keys})
    methods = ordered_methods(k[3] for k in keys)
    shape = (len(scenes_list), len(seeds), len(ks), len(methods))
    index = {
        k: (scenes_list.index(k[0]), seeds.index(k[1]), ks.index(k[2]), methods.index(k[3]))
        for k in keys
    }
    first = results[0]
    coords: dict[str, Any] = {"scene": scenes_list, "seed": seeds, "ks_kn": ks, "method": methods}
    for c in ("voigt_i", "voigt_j", "strain_ij", "strain_kl"):
        coords[c] = first[c].values
    out = xr.Dataset(coords=coords)
    out["ks_kn"].attrs.update(long_name="contact stiffness ratio Ks/Kn", units="1")
    out["seed"].attrs.update(long_name="random seed of the packing generator", units="1")

    # tensors and moduli
    tensor_vars = ["stiffness", "stiffness_voigt", *MODULI, "poisson_ratio"]
    for name in tensor_vars:
        var = first[name]
        arr = np.full(shape + var.shape, np.nan)
        for r, k in zip(results, keys, strict=True):
            arr[index[k]] = r[name].values
        out[name] = xr.DataArray(arr, dims=GRID_DIMS + var.dims, attrs=dict(var.attrs))

    # diagnostics: the union over methods; numbers as float (NaN where absent)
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

    # modulus ratio M = estimate / reference
    if REFERENCE in methods:
        mods = out[list(MODULI)].to_array("modulus")
        ref = mods.sel({"method": REFERENCE})
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = mods / ref
        out["modulus_ratio"] = ratio.transpose(*GRID_DIMS, "modulus").assign_attrs(
            long_name=f"modulus ratio M = estimate / {REFERENCE}", units="1"
        )
        out["M"] = (
            out["modulus_ratio"]
            .sel(modulus=PRIMARY_MODULUS, drop=True)
            .assign_attrs(
                long_name=(
                    f"modulus ratio M of C_2222 (the modulus under the paper's loading eps_yy), "
                    f"estimate / {REFERENCE} (paper Figs 2-3)"
                ),
                units="1",
            )
        )

    # packing measures per (scene, seed)
    measures = PACKING_MEASURES
    for name, (attr, long_name, units) in measures.items():
        arr = np.full(shape[:2], np.nan)
        for r, k in zip(results, keys, strict=True):
            if attr in r.attrs:
                arr[index[k][:2]] = float(r.attrs[attr])
        out[name] = xr.DataArray(
            arr, dims=("scene", "seed"), attrs={"long_name": long_name, "units": units}
        )

    # eqn 75 coefficients where fields were computed (2D)
    field_jobs = [
        (r, k)
        for r, k in zip(results, keys, strict=True)
        if "normal_displacement" in r and packings is not None and (k[0], k[1]) in packings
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
            arr[i, s, m] = fourier_dataarray(packings[(k[0], k[1])], r, load).values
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
    vary_keys = sorted({k for sc in (scenes or {}).values() for k in sc.get("vary", {})})
    for key in vary_keys:
        values = [(scenes or {}).get(name, {}).get("vary", {}).get(key) for name in scenes_list]
        numeric = all(isinstance(v, (int, float)) for v in values)
        out.coords[f"vary_{key}"] = xr.DataArray(
            np.array([np.nan if v is None else v for v in values], float)
            if numeric
            else np.array(["" if v is None else str(v) for v in values]),
            dims="scene",
            attrs={"long_name": f"packing parameter {key} varied by the study", "units": "1"},
        )
    out.attrs.update(provenance(study=study, config=config, seeds=seeds, first=first))
    return out


def is_timing(name: str) -> bool:
    """Whether a diagnostic is a time measurement (``wall_time``, ``time_*``, ``*_time``)."""
    return name.startswith("time_") or name.endswith("_time")


def git_commit(path: str | Path | None = None) -> str:
    """The git commit of the granmod source tree (``-dirty`` if modified), or ``unknown``."""
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=where,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return sha + ("-dirty" if dirty else "")


#: Name of the workflow rules' parameter that carries :func:`source_fingerprint`.
SOURCE_PARAM = "granmod_source"


@functools.lru_cache(maxsize=1)
def source_fingerprint() -> str:
    """SHA-256 (16 hex digits) of the granmod package's Python source, with its version.

    The workflow passes it to every rule as the parameter :data:`SOURCE_PARAM`, so that
    Snakemake (whose default rerun triggers include ``params``) reruns the jobs whose
    results an upgraded or edited granmod could change; scripts drop it with
    :func:`script_params`.
    """
    from . import __version__

    root = Path(__file__).resolve().parent
    h = hashlib.sha256(__version__.encode())
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


def script_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """A rule's ``params`` without the source fingerprint (what a script's ``main`` takes)."""
    return {k: v for k, v in params.items() if k != SOURCE_PARAM}


def provenance(
    *,
    study: str,
    config: Mapping[str, Any] | None,
    seeds: Sequence[int],
    first: xr.Dataset | None = None,
) -> dict[str, Any]:
    """Global attributes of the study dataset: who computed it, from what."""
    from . import __version__

    attrs: dict[str, Any] = {
        "title": f"granmod study {study!r}",
        "study": study,
        "granmod_version": __version__,
        "git_commit": git_commit(),
        "granmod_source_sha256": source_fingerprint(),
        "config": json.dumps(config or {}, sort_keys=True, default=str),
        "seeds": json.dumps([int(s) for s in seeds]),
        "reference_method": REFERENCE,
        "primary_modulus": PRIMARY_MODULUS,
        "Conventions": "CF-1.8 (units, long_name)",
        "source": "Misra & Chang, effective elastic moduli of heterogeneous granular solids",
    }
    if first is not None:
        for key in ("dim", "length_unit", "stiffness_unit"):
            if key in first.attrs:
                attrs[key] = first.attrs[key]
    return attrs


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


# ------------------------------------------------------------------- Table 2, report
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


METHOD_LABELS = {
    "discrete": "discrete (computer simulation)",
    "uniform": "uniform strain",
    "local": "local fluctuation",
    "sc": "self-consistent (present)",
    "cluster": "cluster estimate",
    "krylov": "krylov (energy upper bound)",
}


def table_markdown(table: pd.DataFrame, *, length_unit: str = "mm") -> str:
    """Table 2 as a Markdown table (means over seeds, ``± std`` when several seeds).

    ``C`` is shown in a power of ten of the length unit chosen from its largest value.
    """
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
    """Write Table 2 as CSV and Markdown (each atomically)."""
    _write_text(csv, table.to_csv(index=False, float_format="%.6g"))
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
        wt = ds["wall_time"].sum(["scene", "seed", "ks_kn"], skipna=True)
        lines += [
            "## Cost",
            "",
            "Total wall time of the methods over the grid: "
            + ", ".join(f"{m} {float(wt.sel({'method': m})):.2f} s" for m in ds["method"].values)
            + ".",
            "",
        ]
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


# ------------------------------------------------------------------ workflow helpers
def config_error_message(exc: BaseException) -> str:
    """One readable line naming the config key of a schema validation error.

    ``exc`` is the error :func:`snakemake.utils.validate` raised (a ``WorkflowError``
    wrapping a ``jsonschema.ValidationError``) or the ``ValidationError`` itself.
    """
    import jsonschema

    err = None
    seen: BaseException | None = exc
    while seen is not None and err is None:  # the error itself, its args, cause or context
        if isinstance(seen, jsonschema.ValidationError):
            err = seen
        for arg in getattr(seen, "args", ()):
            if err is None and isinstance(arg, jsonschema.ValidationError):
                err = arg
        seen = seen.__cause__ or seen.__context__
    if err is None:
        return f"config error: {exc}"
    best = jsonschema.exceptions.best_match([err, *err.context]) if err.context else err
    where = ".".join(str(p) for p in best.absolute_path) or "<top level>"
    if best.validator == "additionalProperties":
        extra = sorted(set(best.instance) - set(best.schema.get("properties", {})))
        allowed = sorted(best.schema.get("properties", {}))
        keys = ", ".join(f"{where}.{k}" if best.absolute_path else k for k in extra)
        msg = f"unknown key(s) {keys}" + (f"; allowed: {allowed}" if allowed else "")
        return f"config error at {keys}: {msg}"
    return f"config error at {where}: {best.message}"


class logging_to:
    """Send stderr (warnings, tracebacks) of a workflow script to its log file."""

    def __init__(self, path: str | os.PathLike[str] | None) -> None:
        self.path = path

    def __enter__(self) -> logging_to:
        import contextlib
        import sys

        self._stack = contextlib.ExitStack()
        if self.path:
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
            f = self._stack.enter_context(open(self.path, "w"))
            self._file = f
            self._stack.enter_context(contextlib.redirect_stderr(f))
            self._old = sys.stderr
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        import traceback

        if exc is not None and self.path:
            traceback.print_exception(exc_type, exc, tb, file=self._file)
        self._stack.close()
        return False
