"""The one result structure every method returns: an :class:`xarray.Dataset`.

Dimension names, variable names, long names and units are fixed here, once, so that the
command line, the workflow, the comparison code and the VTK export never branch on the
method. A calculator fills a :class:`CalculationOutput` with plain arrays; :func:`build_result`
turns it into the dataset.

Dimensions
----------
``strain_ij``, ``strain_kl``
    Non-symmetric strain space, ``d**2`` components named ``xx, xy, yx, yy`` (``k * d + l``).
``voigt_i``, ``voigt_j``
    Voigt components (2D ``xx, yy, xy``; 3D ``xx, yy, zz, yz, xz, xy``).
``load``
    Load cases: ``paper`` (``eps_yy = 1e-4``, the paper's loading) and the unit Voigt strains
    ``xx``, ``yy``, ``xy`` (``gamma_xy = 1``), ...
``particle``, ``contact``
    Particles and contacts of the packing.
``i``, ``j``
    Tensor component directions (``x, y[, z]``): a stress ``sig[i, j]`` or a strain
    ``eps[i, j]`` (first index: derivative / branch direction).
``rotation_axis``
    Rotation components: ``z`` in 2D, ``x, y, z`` in 3D.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import xarray as xr
from numpy.typing import NDArray

from .laws import LinearContactLaw
from .packing import Packing
from .tensors import (
    AXES,
    VOIGT_NAMES,
    VOIGT_PAIRS,
    full_names,
    full_to_voigt_stiffness,
    isotropic_moduli,
)

#: Strain magnitude of the paper's load case (``eps_yy = 0.01 %``).
PAPER_STRAIN = 1e-4

# name -> (dims, long_name, unit kind); unit kinds: stiffness, stress, length, strain, force,
# volume, 1 (dimensionless), rad, s
VARIABLES: dict[str, tuple[tuple[str, ...], str, str]] = {
    "stiffness": (
        ("strain_ij", "strain_kl"),
        "effective stiffness C_ijkl on non-symmetric strains",
        "stiffness",
    ),
    "stiffness_voigt": (
        ("voigt_i", "voigt_j"),
        "effective stiffness in Voigt form (engineering shear strain)",
        "stiffness",
    ),
    "bulk_modulus": ((), "bulk modulus of the isotropic part", "stiffness"),
    "shear_modulus": ((), "shear modulus of the isotropic part", "stiffness"),
    "youngs_modulus": ((), "Young's modulus of the isotropic part", "stiffness"),
    "poisson_ratio": ((), "Poisson's ratio of the isotropic part", "1"),
    "c2222": ((), "modulus C_yyyy (stress sig_yy under eps_yy only)", "stiffness"),
    "applied_strain": (
        ("load", "i", "j"),
        "imposed mean strain eps_ij = d phi_j / d x_i",
        "strain",
    ),
    "mean_stress": (("load", "i", "j"), "mean stress (eqn 30)", "stress"),
    "cell_volume": (("particle",), "cell volume V^n", "volume"),
    "cell_stress": (
        ("load", "particle", "i", "j"),
        "cell stress sig^n_ij (eqn 27 / 26)",
        "stress",
    ),
    "cell_strain": (
        ("load", "particle", "i", "j"),
        "cell strain eps^n_ij (eqn 38; discrete: least-squares fit delta = eps^T l)",
        "strain",
    ),
    "displacement": (("load", "particle", "i"), "particle displacement fluctuation", "length"),
    "rotation": (("load", "particle", "rotation_axis"), "particle rotation", "rad"),
    "relative_displacement": (
        ("load", "contact", "i"),
        "contact relative displacement delta (b relative to a)",
        "length",
    ),
    "normal_displacement": (
        ("load", "contact"),
        "normal relative displacement delta . n (opening positive)",
        "length",
    ),
    "tangential_displacement": (
        ("load", "contact"),
        "tangential relative displacement (2D: delta . t, t = (-n_y, n_x); 3D: |delta_t|)",
        "length",
    ),
    "contact_force": (
        ("load", "contact", "i"),
        "contact force f = K delta (on b by a, tension positive)",
        "force",
    ),
    "normal_force": (
        ("load", "contact"),
        "normal contact force f . n (tension positive)",
        "force",
    ),
    "tangential_force": (
        ("load", "contact"),
        "tangential contact force (2D: f . t; 3D: |f_t|)",
        "force",
    ),
    "cell_stiffness": (
        ("particle", "strain_ij", "strain_kl"),
        "cell stiffness C^n (eqn 28)",
        "stiffness",
    ),
    "concentration": (
        ("particle", "strain_ij", "strain_kl"),
        "concentration tensor H^n (eqn 54)",
        "1",
    ),
    "energy": (("load",), "total spring energy 1/2 sum_c delta K delta", "energy"),
}


def unit_of(kind: str, law_unit: str, length_unit: str, dim: int) -> str:
    """The unit string of a variable of unit kind ``kind``.

    A law unit ``"<u>*<length_unit>"`` (a Hertz-Mindlin law, stiffness = modulus x length)
    gives 3D stresses in ``<u>``.
    """
    suffix = f"*{length_unit}"
    if dim == 3 and law_unit.endswith(suffix):
        stress = law_unit[: -len(suffix)]
    else:
        stress = law_unit if dim == 2 else f"{law_unit}/{length_unit}"
    return {
        "stiffness": stress,
        "stress": stress,
        "strain": "1",
        "length": length_unit,
        "volume": f"{length_unit}^{dim}",
        "force": f"{law_unit}*{length_unit}",
        "energy": f"{law_unit}*{length_unit}^2",
        "1": "1",
        "rad": "rad",
        "s": "s",
    }[kind]


def load_cases(dim: int) -> tuple[list[str], NDArray[np.float64]]:
    """The standard load cases: names and (L, d, d) mean strains.

    ``paper``: ``eps_yy = 1e-4`` only. Then one unit symmetric strain per Voigt component
    (``eps_kk = 1``; shear ``eps_kl = eps_lk = 1/2``, i.e. ``gamma = 1``).
    """
    names = ["paper", *VOIGT_NAMES[dim]]
    eps = np.zeros((len(names), dim, dim))
    eps[0, 1, 1] = PAPER_STRAIN
    for v, (k, l) in enumerate(VOIGT_PAIRS[dim]):
        if k == l:
            eps[v + 1, k, l] = 1.0
        else:
            eps[v + 1, k, l] = eps[v + 1, l, k] = 0.5
    return names, eps


@dataclass
class CalculationOutput:
    """What a calculator computes, as plain arrays.

    Attributes
    ----------
    stiffness : (d², d²) array
        Effective stiffness on the non-symmetric strain space.
    fields : dict
        Arrays keyed by names of :data:`VARIABLES`, with the dims given there (a ``load``
        axis in the order of the load cases).
    diagnostics : dict
        Scalars (int, float, bool, str) describing the solve: rattlers, floppy modes,
        residuals, iterations, ...
    stiffness_voigt : (nv, nv) array, optional
        Voigt matrix when it is not ``P.T C P`` of ``stiffness`` (never, so far).
    """

    stiffness: NDArray[np.float64]
    fields: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    diagnostics: dict[str, Any] = field(default_factory=dict)


#: Long names (``long_name`` attributes) of diagnostics whose name alone could mislead; the
#: others take their name with spaces.
DIAGNOSTIC_LONG_NAMES: dict[str, str] = {
    "n_rattlers": (
        "particles the discrete solve prunes as carrying no load (the same count as "
        "n_rattlers_mechanical)"
    ),
    "n_rattlers_mechanical": (
        "particles the discrete solve prunes as carrying no load: without contacts, with one "
        "contact, or (Ks = 0) with at most d independent normals, iteratively; depends on "
        "the contact law, unlike the packing's n_rattlers_geometric"
    ),
}


def build_result(
    out: CalculationOutput,
    packing: Packing,
    law: LinearContactLaw,
    method: str,
    load_names: list[str] | None = None,
    parameters: dict[str, Any] | None = None,
) -> xr.Dataset:
    """Assemble the result dataset of one method on one packing."""
    from . import __version__

    d = packing.dim
    C = np.asarray(out.stiffness, dtype=float)
    Cv = full_to_voigt_stiffness(C)
    mod = isotropic_moduli(Cv)
    coords: dict[str, Any] = {
        "strain_ij": list(full_names(d)),
        "strain_kl": list(full_names(d)),
        "voigt_i": list(VOIGT_NAMES[d]),
        "voigt_j": list(VOIGT_NAMES[d]),
        "i": list(AXES[:d]),
        "j": list(AXES[:d]),
        "rotation_axis": ["z"] if d == 2 else list(AXES),
    }
    if load_names is not None:
        coords["load"] = list(load_names)
    data: dict[str, Any] = {"stiffness": C, "stiffness_voigt": Cv, **mod.as_dict(), **out.fields}
    # every variable as a (dims, values, attrs) tuple, and the dataset in one constructor:
    # assigning them one by one aligns the whole dataset at each step (10x slower)
    variables: dict[str, Any] = {}
    for name, value in data.items():
        dims, long_name, kind = VARIABLES[name]
        value = np.asarray(value)
        if value.ndim != len(dims):
            raise ValueError(f"result variable {name!r}: {value.ndim} dims, expected {dims}")
        units = unit_of(kind, law.unit, packing.length_unit, d)
        variables[name] = (dims, value, {"long_name": long_name, "units": units})
    for name, value in out.diagnostics.items():
        long_name = DIAGNOSTIC_LONG_NAMES.get(name, name.replace("_", " "))
        attrs: dict[str, Any] = {"long_name": long_name, "role": "diagnostic"}
        if isinstance(value, bool):  # netCDF has no booleans: 0/1, marked as a flag
            value, attrs["flag"] = int(value), 1
        variables[name] = ((), np.asarray(value), attrs)
    ds = xr.Dataset(variables, coords=coords)
    params = {
        "kn": _scalar_or_summary(law.kn),
        "ks": _scalar_or_summary(law.ks),
        "stiffness_unit": law.unit,
        **(parameters or {}),
    }
    ds.attrs.update(
        {
            "method": method,
            "dim": d,
            "granmod_version": __version__,
            "parameters": json.dumps(params, sort_keys=True),
            "n_particles": packing.n_particles,
            "n_contacts": packing.n_contacts,
            "length_unit": packing.length_unit,
            "stiffness_unit": law.unit,
        }
    )
    return ds


def _scalar_or_summary(v: NDArray[np.float64]) -> float | str:
    if v.ndim == 0:
        return float(v)
    return f"per contact: min {float(v.min()):.6g}, max {float(v.max()):.6g}"


def diagnostics(ds: xr.Dataset) -> dict[str, Any]:
    """The diagnostic scalars of a result dataset, as a plain dict."""
    out = {}
    for name, var in ds.variables.items():  # Variables: no DataArray built for each
        if var.attrs.get("role") == "diagnostic" and name not in ds.coords:
            v = var.values.item()
            if var.attrs.get("flag"):
                v = bool(v)
            out[str(name)] = v.decode() if isinstance(v, bytes) else v
    return out


def _contact_law(ds: xr.Dataset) -> dict[str, Any]:
    """``kn``, ``ks`` and their ``unit`` as recorded in the result's parameters."""
    try:
        params = json.loads(ds.attrs.get("parameters", "{}"))
    except (TypeError, ValueError):
        params = {}
    unit = params.get("stiffness_unit", ds.attrs.get("stiffness_unit"))
    return {"kn": params.get("kn"), "ks": params.get("ks"), "unit": unit}


def summary(ds: xr.Dataset) -> dict[str, Any]:
    """JSON-ready summary: ``stiffness_voigt`` (nested lists), moduli, diagnostics."""
    moduli = ["bulk_modulus", "shear_modulus", "youngs_modulus", "poisson_ratio", "c2222"]
    return {
        "method": ds.attrs["method"],
        "dim": int(ds.attrs["dim"]),
        "stiffness_unit": ds["stiffness_voigt"].attrs["units"],
        "contact_law": _contact_law(ds),
        "voigt_order": [str(v) for v in ds["voigt_i"].values],
        "stiffness_voigt": ds.variables["stiffness_voigt"].values.tolist(),
        "stiffness": ds.variables["stiffness"].values.tolist(),
        "moduli": {m: float(ds.variables[m].values) for m in moduli},
        "diagnostics": diagnostics(ds),
        **(
            {"contact_law": {k: ds.attrs[k] for k in LAW_ATTRS if k in ds.attrs}}
            if "contact_law" in ds.attrs
            else {}
        ),
    }


#: Result attributes of a non-default contact law (Hertz-Mindlin), shown by :func:`summary`.
LAW_ATTRS = (
    "contact_law",
    "young",
    "poisson",
    "young_unit",
    "hertz_removed_contacts",
    "hertz_mean_stress",
)
