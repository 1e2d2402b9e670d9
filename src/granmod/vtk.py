"""VTK export of the cell, contact and particle fields for ParaView, and PNG snapshots.

One scene (a packing with the results of every method that was run on it) becomes one
``<scene>.vtm`` file (a VTK multiblock) that ParaView opens at once; it points to plain XML
files in ``<scene>/``::

    <scene>.vtm
    <scene>/box.vtp                  outline of the periodic cell
    <scene>/<method>_cells.vtu       Laguerre cells (polygons / polyhedra), cell data
    <scene>/<method>_contacts.vtp    contact lines (minimum image), cell data
    <scene>/<method>_particles.vtp   disks (polygons) / spheres (glyphs), cell / point data

Blocks are named ``box`` and ``<method>/{cells, contacts, particles}``; the methods lie on
top of each other (toggle them in ParaView's multiblock inspector). Every array name carries
its unit in brackets, ``"stress_yy [kN/m]"`` (``[1]`` dimensionless); the field data of each
block holds ``scene``, ``method``, ``load``, ``applied_strain`` and ``descriptions`` (one
``"name: long name"`` string per array).

Cells are kept whole around their particles (see :mod:`granmod.tessellation`), so each
particle is exactly one VTK cell, the cells near a face of the periodic cell poke out of it
on that side, and the disks and the contact lines (drawn from each contact's first particle
along its branch vector) sit on the same centres: nothing spans the box.
"""

from __future__ import annotations

import ctypes.util
import os
import re
from collections.abc import Mapping
from functools import lru_cache
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np
import pyvista as pv
import xarray as xr
from numpy.typing import NDArray

from .errors import ParameterError
from .packing import Packing
from .tessellation import Tessellation, laguerre_cells

__all__ = [
    "array_name",
    "base_name",
    "box_outline",
    "cell_fields",
    "cells_grid",
    "contact_lines",
    "particle_glyphs",
    "scene_blocks",
    "snapshot_plotter",
    "snapshot_png",
    "write_scene_vtk",
]

AXES = "xyz"
#: Block names of one method.
PARTS = ("cells", "contacts", "particles")
_SCENE_RE = re.compile(r"^[A-Za-z0-9_.+-]+$")


# --------------------------------------------------------------------------- names
def array_name(base: str, unit: str | None) -> str:
    """``"stress_yy [kN/m]"`` from ``("stress_yy", "kN/m")``; no brackets if ``unit`` is None."""
    return base if unit is None else f"{base} [{unit}]"


def base_name(name: str) -> str:
    """The array name without its unit: ``"stress_yy [kN/m]"`` -> ``"stress_yy"``."""
    return name.split(" [", 1)[0]


def _pad3(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """(n, d) vectors as (n, 3) (z = 0 in 2D)."""
    v = np.asarray(v, dtype=float)
    if v.shape[1] == 3:
        return v
    return np.concatenate([v, np.zeros((v.shape[0], 3 - v.shape[1]))], axis=1)


@lru_cache(maxsize=2)
def _rattler_mask(packing: Packing) -> NDArray[np.int8]:
    """Rattlers of a packing (cached: the same mask goes to every block of a scene)."""
    return packing.rattlers().astype(np.int8)


def _at_load(result: xr.Dataset, var: str, load: str) -> NDArray[np.float64]:
    da = result[var]
    if "load" in da.dims:
        if load not in result["load"].values:
            raise ParameterError(
                f"load case {load!r} not in the result (has {list(result['load'].values)})"
            )
        da = da.sel(load=load)
    return np.asarray(da.values, dtype=float)


def _units(result: xr.Dataset, var: str) -> str:
    return str(result[var].attrs.get("units", "1"))


# --------------------------------------------------------------------------- geometry
def cells_grid(tess: Tessellation) -> pv.UnstructuredGrid:
    """The Laguerre cells as an unstructured grid: polygons (2D, z = 0) or polyhedra (3D).

    Cell ``n`` of the grid is the cell of particle ``n``; cells of particles without a cell
    (volume 0) are degenerate empty polygons / polyhedra kept for the one-to-one numbering.
    """
    pts = _pad3(tess.vertices)
    n = tess.n_cells
    if tess.dim == 2:
        size = tess.face_sizes
        cells = np.empty(size.sum() + n, dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(size + 1)[:-1]])
        cells[starts] = size
        mask = np.ones(cells.size, bool)
        mask[starts] = False
        cells[mask] = tess.faces
        types = np.where(size > 0, pv.CellType.POLYGON, pv.CellType.EMPTY_CELL)
        return pv.UnstructuredGrid(cells, types.astype(np.uint8), pts)
    # polyhedron stream per cell: [length, n_faces, (n_v, v...) per face]; empty cell: [0]
    fsize = tess.face_sizes
    nf = tess.n_faces
    per_face = fsize + 1
    cum = np.concatenate([[0], np.cumsum(per_face)])  # (F + 1,)
    body = cum[tess.cell_face_offsets[1:]] - cum[tess.cell_face_offsets[:-1]]
    entry = np.where(nf > 0, body + 2, 1)
    total = int(entry.sum())
    cells = np.empty(total, dtype=np.int64)
    cell_start = np.concatenate([[0], np.cumsum(entry)[:-1]])
    cells[cell_start] = np.where(nf > 0, body + 1, 0)
    full = nf > 0
    cells[cell_start[full] + 1] = nf[full]
    face_cell = tess.face_cells
    within = cum[:-1] - cum[tess.cell_face_offsets[:-1]][face_cell]
    head = cell_start[face_cell] + 2 + within
    cells[head] = fsize
    mask = np.ones(total, bool)
    mask[cell_start] = False
    mask[cell_start[full] + 1] = False
    mask[head] = False
    cells[mask] = tess.faces
    types = np.where(full, pv.CellType.POLYHEDRON, pv.CellType.EMPTY_CELL)
    return pv.UnstructuredGrid(cells, types.astype(np.uint8), pts)


def box_outline(packing: Packing) -> pv.PolyData:
    """The edges of the periodic cell (parallelogram / parallelepiped) as lines."""
    d = packing.dim
    corners = np.array(np.meshgrid(*[[0, 1]] * d, indexing="ij")).reshape(d, -1).T
    pts = _pad3(corners @ packing.cell.T)
    a, b = np.nonzero(np.abs(corners[:, None, :] - corners[None, :, :]).sum(axis=2) == 1)
    keep = a < b
    lines = np.stack([np.full(keep.sum(), 2), a[keep], b[keep]], axis=1).ravel()
    return pv.PolyData(pts, lines=lines)


# --------------------------------------------------------------------------- fields
def _principal(S: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Principal values (descending: 1 = most tensile) and unit directions of sym tensors."""
    w, V = np.linalg.eigh(S)
    w, V = w[:, ::-1], V[:, :, ::-1]
    # a direction is an axis: fix the sign so that it points into x >= 0 (then y, z)
    probe = np.array([1.0, 1e-3, 1e-6][: S.shape[1]])
    sign = np.where(np.einsum("nik,i->nk", V, probe) < 0, -1.0, 1.0)
    return w, V * sign[:, None, :]


def _tensor_fields(
    T: NDArray[np.float64], base: str, unit: str, out: dict[str, NDArray[Any]]
) -> None:
    d = T.shape[1]
    for a in range(d):
        for b in range(d):
            out[array_name(f"{base}_{AXES[a]}{AXES[b]}", unit)] = T[:, a, b]
    S = 0.5 * (T + T.transpose(0, 2, 1))
    tr = np.trace(S, axis1=1, axis2=2)
    if base == "stress":
        out[array_name("mean_stress", unit)] = tr / d
    else:
        out[array_name("volumetric_strain", unit)] = tr
    dev = S - (tr / d)[:, None, None] * np.eye(d)
    out[array_name(f"{base}_deviatoric_norm", unit)] = np.sqrt(np.sum(dev**2, axis=(1, 2)))
    w, V = _principal(S)
    for k in range(d):
        out[array_name(f"{base}_principal_{k + 1}", unit)] = w[:, k]
    for k in range(d):
        out[array_name(f"{base}_direction_{k + 1}", "1")] = _pad3(V[:, :, k])


#: Long names of the derived arrays (descriptions in the field data).
_DESCRIPTIONS = {
    "particle_id": "particle index in the packing",
    "radius": "particle radius",
    "contact_count": "number of bonded contacts of the particle",
    "rattler": "1 if the particle is a rattler (fewer than d + 1 contacts after pruning)",
    "laguerre_volume": "area / volume of the Laguerre (radical Voronoi) cell",
    "cell_volume": "cell volume V^n used by the method",
    "mean_stress": "mean (isotropic) stress tr(sig)/d of the cell",
    "stress_deviatoric_norm": "Frobenius norm of the deviator of the symmetric cell stress",
    "volumetric_strain": "volumetric cell strain tr(eps)",
    "strain_deviatoric_norm": "Frobenius norm of the deviator of the symmetric cell strain",
    "concentration_norm": "Frobenius norm of the concentration tensor H^n (eqn 54)",
    "stress_error_norm": "|sig^n - sig^n_discrete| (Frobenius) per cell",
    "stress_relative_error": "|sig^n - sig^n_discrete| / |mean stress of discrete|",
    "strain_relative_error": "|eps^n - eps^n_discrete| / |applied strain|",
    "branch_length": "contact branch vector length |l|",
    "gap": "surface gap |l| - R_a - R_b (negative: overlap)",
    "particle_a": "first particle of the contact (line start)",
    "particle_b": "second particle (line end at x_a + l: minimum image)",
    "contact_id": "contact index in the packing",
    "displacement": "particle displacement fluctuation",
    "displacement_magnitude": "length of the displacement fluctuation",
    "rotation": "particle rotation",
}


def cell_fields(
    packing: Packing,
    result: xr.Dataset | None = None,
    load: str = "paper",
    reference: xr.Dataset | None = None,
    tessellation: Tessellation | None = None,
) -> dict[str, NDArray[Any]]:
    """Per-cell arrays (names with units) of one method at one load case.

    Parameters
    ----------
    packing : Packing
    result : xarray.Dataset, optional
        Result of one method (:func:`granmod.results.build_result`); only the variables it
        has are exported (cell stress and strain, concentration tensor, cell volume).
    load : str
        Load case (default the paper's ``eps_yy = 1e-4``).
    reference : xarray.Dataset, optional
        The discrete result: adds the errors of ``result`` against it.
    tessellation : Tessellation, optional
        Adds the Laguerre cell volume.

    Returns
    -------
    dict
        ``{"stress_xx [kN/m]": (N,) array, ..., "stress_direction_1 [1]": (N, 3), ...}``:
        all ``d**2`` components of the (non-symmetric) stress and strain, mean stress,
        deviatoric norms, volumetric strain, principal values (descending) and directions of
        the symmetric parts, contact count, ``concentration_norm`` (self-consistent) and, with
        a reference, ``stress_error_norm``, ``stress_relative_error`` and
        ``strain_relative_error``.
    """
    L = packing.length_unit
    d = packing.dim
    out: dict[str, NDArray[Any]] = {
        "particle_id": np.arange(packing.n_particles),
        array_name("radius", L): packing.radii,
        "contact_count": packing.contacts_per_particle,
        "rattler": _rattler_mask(packing),
    }
    if tessellation is not None:
        out[array_name("laguerre_volume", f"{L}^{d}")] = tessellation.volumes
    if result is None:
        return out
    if "cell_volume" in result:
        out[array_name("cell_volume", _units(result, "cell_volume"))] = result[
            "cell_volume"
        ].values
    for var, base in (("cell_stress", "stress"), ("cell_strain", "strain")):
        if var in result:
            _tensor_fields(_at_load(result, var, load), base, _units(result, var), out)
    if "concentration" in result:
        Hn = result["concentration"].transpose("particle", ...).values
        out[array_name("concentration_norm", "1")] = np.sqrt(np.sum(Hn**2, axis=(1, 2)))
    if reference is not None and reference is not result:
        if "cell_stress" in result and "cell_stress" in reference:
            diff = _at_load(result, "cell_stress", load) - _at_load(reference, "cell_stress", load)
            err = np.sqrt(np.sum(diff**2, axis=(1, 2)))
            out[array_name("stress_error_norm", _units(result, "cell_stress"))] = err
            if "mean_stress" in reference:
                scale = float(np.linalg.norm(_at_load(reference, "mean_stress", load)))
            else:
                scale = float(
                    np.sqrt(np.mean(np.sum(_at_load(reference, "cell_stress", load) ** 2)))
                )
            out[array_name("stress_relative_error", "1")] = err / scale if scale > 0 else err
        if "cell_strain" in result and "cell_strain" in reference:
            diff = _at_load(result, "cell_strain", load) - _at_load(reference, "cell_strain", load)
            err = np.sqrt(np.sum(diff**2, axis=(1, 2)))
            src = reference if "applied_strain" in reference else result
            scale = (
                float(np.linalg.norm(_at_load(src, "applied_strain", load)))
                if "applied_strain" in src
                else 1.0
            )
            out[array_name("strain_relative_error", "1")] = err / scale if scale > 0 else err
    return out


def _contact_and_particle_fields(
    packing: Packing, result: xr.Dataset | None, load: str
) -> tuple[dict[str, NDArray[Any]], dict[str, NDArray[Any]]]:
    L = packing.length_unit
    con: dict[str, NDArray[Any]] = {
        "contact_id": np.arange(packing.n_contacts),
        "particle_a": packing.contacts[:, 0],
        "particle_b": packing.contacts[:, 1],
        array_name("branch_length", L): packing.distances,
        array_name("gap", L): packing.gaps,
    }
    par: dict[str, NDArray[Any]] = {
        "particle_id": np.arange(packing.n_particles),
        array_name("radius", L): packing.radii,
        "contact_count": packing.contacts_per_particle,
        "rattler": _rattler_mask(packing),
    }
    if result is None:
        return con, par
    for var in (
        "normal_force",
        "tangential_force",
        "normal_displacement",
        "tangential_displacement",
    ):
        if var in result:
            con[array_name(var, _units(result, var))] = _at_load(result, var, load)
    for var in ("contact_force", "relative_displacement"):
        if var in result:
            con[array_name(var, _units(result, var))] = _pad3(_at_load(result, var, load))
    if "displacement" in result:
        u = _at_load(result, "displacement", load)
        par[array_name("displacement", _units(result, "displacement"))] = _pad3(u)
        par[array_name("displacement_magnitude", _units(result, "displacement"))] = np.linalg.norm(
            u, axis=1
        )
    if "rotation" in result:
        w = _at_load(result, "rotation", load)
        unit = _units(result, "rotation")
        if packing.dim == 2:
            par[array_name("rotation_z", unit)] = w[:, 0]
        else:
            par[array_name("rotation", unit)] = w
            par[array_name("rotation_magnitude", unit)] = np.linalg.norm(w, axis=1)
    return con, par


def contact_lines(
    packing: Packing, result: xr.Dataset | None = None, load: str = "paper"
) -> pv.PolyData:
    """Contacts as lines from ``x_a`` to ``x_a + l`` (minimum image), with cell data.

    Each line has its own two points, so a line of a contact through a face of the periodic
    cell ends at the image of particle ``b`` (outside the cell) instead of spanning the box.
    """
    m = packing.n_contacts
    xa = packing.positions[packing.contacts[:, 0]]
    pts = _pad3(np.stack([xa, xa + packing.branch_vectors], axis=1).reshape(-1, packing.dim))
    lines = np.stack([np.full(m, 2), 2 * np.arange(m), 2 * np.arange(m) + 1], axis=1).ravel()
    poly = pv.PolyData(pts, lines=lines) if m else pv.PolyData()
    con, _ = _contact_and_particle_fields(packing, result, load)
    if m:
        for k, v in con.items():
            poly.cell_data[k] = v
    return poly


def particle_glyphs(
    packing: Packing,
    result: xr.Dataset | None = None,
    load: str = "paper",
    resolution: int = 16,
) -> pv.PolyData:
    """Particles as disks (2D: one polygon per particle, cell data) or spheres (3D glyphs).

    In 2D cell ``n`` of the poly data is particle ``n``. In 3D every sphere is a small
    triangulated surface carrying its particle's arrays as point data (``particle_id``).
    """
    _, par = _contact_and_particle_fields(packing, result, load)
    x, r, n = packing.positions, packing.radii, packing.n_particles
    if packing.dim == 2:
        t = 2.0 * np.pi * np.arange(resolution) / resolution
        ring = np.stack([np.cos(t), np.sin(t)], axis=1)
        pts = (x[:, None, :] + r[:, None, None] * ring[None]).reshape(-1, 2)
        ids = np.arange(n * resolution).reshape(n, resolution)
        faces = np.concatenate([np.full((n, 1), resolution), ids], axis=1).ravel()
        # float32 points: the disks are for the eye, and this halves the largest block
        poly = pv.PolyData(_pad3(pts).astype(np.float32), faces=faces)
        for k, v in par.items():
            poly.cell_data[k] = v
        return poly
    cloud = pv.PolyData(x)
    for k, v in par.items():
        cloud.point_data[k] = v
    cloud.point_data["_radius"] = r
    sphere = pv.Sphere(radius=1.0, theta_resolution=resolution, phi_resolution=resolution // 2)
    glyphs = cloud.glyph(geom=sphere, scale="_radius", orient=False)
    for name in ("_radius", "Normals"):
        if name in glyphs.point_data:
            del glyphs.point_data[name]
    return glyphs


# --------------------------------------------------------------------------- scenes
def _field_data(
    block: pv.DataSet,
    arrays: Mapping[str, Any] | pv.DataSetAttributes,
    scene: str,
    method: str,
    load: str,
    result: xr.Dataset | None,
) -> None:
    block.field_data["scene"] = [scene]
    block.field_data["method"] = [method]
    block.field_data["load"] = [load]
    if result is not None and "applied_strain" in result:
        block.field_data["applied_strain"] = _at_load(result, "applied_strain", load).ravel()
    desc = []
    for name in arrays:
        key = base_name(name)
        text = _DESCRIPTIONS.get(key)
        if text is None:
            root = re.sub(r"_(principal|direction)_\d$", "", key)
            root = re.sub(r"_[xyz]{2}$", "", root)
            text = {
                "stress": "cell stress component / principal value / direction (symmetric part)",
                "strain": "cell strain component / principal value / direction (symmetric part)",
            }.get(root)
        if text is None and result is not None and key in result:
            text = str(result[key].attrs.get("long_name", key))
        if text is None and key.replace("rotation_z", "rotation") in _DESCRIPTIONS:
            text = _DESCRIPTIONS[key.replace("rotation_z", "rotation")]
        desc.append(f"{name}: {text or key}")
    block.field_data["descriptions"] = desc


def scene_blocks(
    packing: Packing,
    results: Mapping[str, xr.Dataset],
    scene: str,
    load: str = "paper",
    tessellation: Tessellation | None = None,
    glyph_resolution: int = 16,
) -> dict[str, Any]:
    """The datasets of one scene: ``{"box": PolyData, method: {part: dataset}}``.

    With an empty ``results`` one block ``"geometry"`` holds the packing alone.
    """
    tess = laguerre_cells(packing) if tessellation is None else tessellation
    grid = cells_grid(tess)
    reference = results.get("discrete")
    blocks: dict[str, Any] = {"box": box_outline(packing)}
    methods: dict[str, xr.Dataset | None] = dict(results) if results else {"geometry": None}
    for method, ds in methods.items():
        cf = cell_fields(packing, ds, load, reference=reference, tessellation=tess)
        cells = grid.copy(deep=False)
        cells.clear_data()
        for k, v in cf.items():
            cells.cell_data[k] = v
        _field_data(cells, cf, scene, method, load, ds)
        contacts = contact_lines(packing, ds, load)
        _field_data(contacts, contacts.cell_data, scene, method, load, ds)
        particles = particle_glyphs(packing, ds, load, resolution=glyph_resolution)
        arrays = particles.cell_data if packing.dim == 2 else particles.point_data
        _field_data(particles, arrays, scene, method, load, ds)
        blocks[method] = {"cells": cells, "contacts": contacts, "particles": particles}
    return blocks


def write_scene_vtk(
    packing: Packing,
    results: Mapping[str, xr.Dataset],
    directory: str | os.PathLike[str],
    scene: str,
    load: str = "paper",
    tessellation: Tessellation | None = None,
    glyph_resolution: int = 16,
    compression: str | None = "lz4",
) -> Path:
    """Write ``<directory>/<scene>.vtm`` and its ``.vtu``/``.vtp`` files; return the ``.vtm``.

    Parameters
    ----------
    packing : Packing
    results : dict
        ``{method_name: result dataset}`` (any subset of the methods; may be empty).
    directory : path
        Output directory (created).
    scene : str
        Scene name, used as the file stem (letters, digits, ``_.+-``).
    load : str
        Load case to export (default ``"paper"``, ``eps_yy = 1e-4``).
    tessellation : Tessellation, optional
        Reuse a tessellation of ``packing``.
    glyph_resolution : int
        Sides of the disk polygons / sphere resolution.
    compression : str or None
        XML compression (``"lz4"``, ``"zlib"``, ``"lzma"`` or None).

    Examples
    --------
    >>> from granmod.lattices import hexagonal
    >>> import tempfile
    >>> path = write_scene_vtk(hexagonal(2, 2), {}, tempfile.mkdtemp(), "hex")
    >>> path.name
    'hex.vtm'
    """
    if not _SCENE_RE.match(scene):
        raise ParameterError(f"scene name {scene!r} must match {_SCENE_RE.pattern}")
    directory = Path(directory)
    sub = directory / scene
    sub.mkdir(parents=True, exist_ok=True)
    blocks = scene_blocks(packing, results, scene, load, tessellation, glyph_resolution)
    lines = [
        '<?xml version="1.0"?>',
        '<VTKFile type="vtkMultiBlockDataSet" version="1.0" byte_order="LittleEndian">',
        "  <vtkMultiBlockDataSet>",
    ]
    box = sub / "box.vtp"
    blocks["box"].save(box, compression=compression)
    lines.append(f'    <DataSet index="0" name="box" file={quoteattr(f"{scene}/box.vtp")}/>')
    for b, (method, parts) in enumerate((k, v) for k, v in blocks.items() if isinstance(v, dict)):
        lines.append(f"    <Block index={quoteattr(str(b + 1))} name={quoteattr(method)}>")
        for p, part in enumerate(PARTS):
            ext = "vtu" if part == "cells" else "vtp"
            fname = f"{method}_{part}.{ext}"
            parts[part].save(sub / fname, compression=compression)
            lines.append(
                f"      <DataSet index={quoteattr(str(p))} name={quoteattr(part)} "
                f"file={quoteattr(f'{scene}/{fname}')}/>"
            )
        lines.append("    </Block>")
    lines += ["  </vtkMultiBlockDataSet>", "</VTKFile>", ""]
    path = directory / f"{scene}.vtm"
    path.write_text("\n".join(lines))
    return path


# --------------------------------------------------------------------------- pictures
def _headless() -> None:
    """Prefer EGL off-screen rendering when there is no display (no X warning)."""
    if (
        not os.environ.get("DISPLAY")
        and "VTK_DEFAULT_OPENGL_WINDOW" not in os.environ
        and ctypes.util.find_library("EGL")
    ):
        os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"


def _force_bands(
    packing: Packing,
    values: NDArray[np.float64],
    width: NDArray[np.float64],
    sel: NDArray[np.int64],
) -> pv.PolyData:
    """2D contacts ``sel`` as rectangles of half-width ``width`` (force-chain picture)."""
    xa = packing.positions[packing.contacts[sel, 0]]
    l = packing.branch_vectors[sel]
    t = l / packing.distances[sel, None]
    nrm = np.stack([-t[:, 1], t[:, 0]], axis=1) * width[sel, None]
    quad = np.stack([xa - nrm, xa + l - nrm, xa + l + nrm, xa + nrm], axis=1).reshape(-1, 2)
    m = sel.size
    values = values[sel]
    faces = np.concatenate([np.full((m, 1), 4), np.arange(4 * m).reshape(m, 4)], axis=1)
    poly = pv.PolyData(_pad3(quad), faces=faces.ravel())
    poly.cell_data["values"] = values
    return poly


# C901, PLR0913, PLR0915: one scene with every drawing option as a keyword
def snapshot_plotter(  # noqa: C901, PLR0913, PLR0915
    packing: Packing,
    result: xr.Dataset,
    field: str | None = None,
    kind: str = "cells",
    title: str | None = None,
    scene: str | None = None,
    load: str = "paper",
    tessellation: Tessellation | None = None,
    reference: xr.Dataset | None = None,
    window_size: tuple[int, int] = (1200, 1000),
    cmap: str | None = None,
    region: tuple[float, float, float, float] | None = None,
) -> tuple[pv.Plotter, NDArray[np.float64], str]:
    """The off-screen plotter of :func:`snapshot_png`, with the plotted values and name.

    Returns
    -------
    plotter, values, name
        The plotter (not yet rendered), the (finite) values shown and the array name with
        units, which is also the colour bar title.
    """
    _headless()
    if kind not in ("cells", "contacts"):
        raise ParameterError(f"kind must be 'cells' or 'contacts', got {kind!r}")
    field = field or ("stress_yy" if kind == "cells" else "normal_force")
    method = str(result.attrs.get("method", "result"))
    scene = scene or str(packing.attrs.get("scene", packing.attrs.get("name", "packing")))
    if kind == "cells":
        tess = laguerre_cells(packing) if tessellation is None else tessellation
        arrays = cell_fields(packing, result, load, reference=reference, tessellation=tess)
    else:
        arrays, _ = _contact_and_particle_fields(packing, result, load)
    names = {base_name(k): k for k, v in arrays.items() if np.ndim(v) == 1}
    if field not in names:
        raise ParameterError(f"field {field!r} not available for {kind}; have {sorted(names)}")
    name = names[field]
    values = np.asarray(arrays[name], dtype=float)
    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    clim = (lo, hi) if hi > lo else (lo - max(abs(lo), 1.0) * 1e-9, hi + max(abs(hi), 1.0) * 1e-9)
    in_p = in_c = None  # particles / contacts drawn in a 2D window
    if region is not None:
        if packing.dim != 2:
            raise ParameterError("region is for 2D snapshots")
        x0, x1, y0, y1 = (float(v) for v in region)

        def inside(x: NDArray[np.float64]) -> NDArray[np.int64]:
            ok = (x[:, 0] >= x0) & (x[:, 0] <= x1) & (x[:, 1] >= y0) & (x[:, 1] <= y1)
            return np.flatnonzero(ok)

        in_p = inside(packing.positions)
        mid = packing.positions[packing.contacts[:, 0]] + 0.5 * packing.branch_vectors
        in_c = inside(mid)
        if in_p.size == 0:
            raise ParameterError(f"region {region} holds no particle centre")
    pl = pv.Plotter(off_screen=True, window_size=list(window_size))
    pl.set_background("white")
    bar = {
        "title": name,
        "color": "black",
        "vertical": False,
        "position_x": 0.2,
        "position_y": 0.03,
        "width": 0.6,
        "height": 0.075,
        "fmt": "%.3g",
        "n_labels": 5,
        "title_font_size": 20,
        "label_font_size": 16,
    }
    if kind == "cells":
        grid = cells_grid(tess)
        grid.cell_data[name] = values
        if in_p is not None:
            grid = grid.extract_cells(in_p)  # type: ignore[arg-type]
        few = (packing.n_particles if in_p is None else in_p.size) <= 3000
        pl.add_mesh(
            grid,
            scalars=name,
            cmap=cmap or "viridis",  # type: ignore[arg-type]
            clim=clim,
            show_edges=few,
            edge_color="black",
            line_width=0.5,
            scalar_bar_args=bar,  # type: ignore[arg-type]
            lighting=packing.dim == 3,
            ambient=0.35,
            diffuse=0.65,
        )
    elif packing.dim == 2:
        disks = particle_glyphs(packing, None, load)
        if in_p is not None:
            disks = disks.extract_cells(in_p)  # type: ignore[arg-type]
        pl.add_mesh(disks, color="#d9d9d9", show_edges=False, lighting=False)
        mag = np.abs(values)
        top = float(mag.max()) if mag.size and mag.max() > 0 else 1.0
        width = 0.45 * packing.radii.mean() * (0.1 + 0.9 * mag / top)
        sel = np.arange(packing.n_contacts) if in_c is None else in_c
        bands = _force_bands(packing, values, width, sel)
        bar["title"] = name
        bands.cell_data[name] = bands.cell_data.pop("values")
        pl.add_mesh(
            bands,
            scalars=name,
            cmap=cmap or "coolwarm",  # type: ignore[arg-type]
            clim=clim,
            scalar_bar_args=bar,  # type: ignore[arg-type]
            lighting=False,
        )
    else:
        lines = contact_lines(packing, result, load)
        lines.cell_data[name] = values
        pl.add_mesh(
            lines,
            scalars=name,
            cmap=cmap or "coolwarm",  # type: ignore[arg-type]
            clim=clim,
            line_width=3,
            scalar_bar_args=bar,  # type: ignore[arg-type]
        )
    if region is None:
        pl.add_mesh(box_outline(packing), color="black", line_width=1.5)
    # VTK draws a horizontal bar's title over its middle label: draw the title apart, above
    sb = pl.scalar_bars[name]
    sb.SetTitle("")
    label = pl.add_text(name, position=(0.5, 0.105), viewport=True, font_size=12, color="black")
    label.GetTextProperty().SetJustificationToCentered()
    pl.add_text(
        title or f"{scene} · {method} · load {load}",
        position="upper_edge",
        font_size=14,
        color="black",
    )
    _frame_camera(pl, packing, region)
    return pl, finite, name


def _frame_camera(
    pl: pv.Plotter, packing: Packing, region: tuple[float, float, float, float] | None
) -> None:
    """Fit the scene (or ``region``, 2D) between the title and the colour bar."""
    b = np.array(pl.bounds).reshape(3, 2)
    if packing.dim == 2:
        if region is not None:
            b[:2] = np.asarray(region, dtype=float).reshape(2, 2)
        pl.view_xy()
        pl.enable_parallel_projection()
        w, h = b[0, 1] - b[0, 0], b[1, 1] - b[1, 0]
        aspect = pl.window_size[0] / pl.window_size[1]
        scale = 0.5 * max(h / 0.76, w / (0.94 * aspect))
        cx, cy = b[0].mean(), b[1].mean()
        fy = cy - (0.535 - 0.5) * 2.0 * scale  # data centred at 53.5 % of the height
        cam = pl.camera
        cam.focal_point = (cx, fy, 0.0)
        cam.position = (cx, fy, 10.0 * max(w, h))
        cam.up = (0.0, 1.0, 0.0)
        cam.parallel_scale = scale
    else:
        pl.view_isometric()
        pl.reset_camera()
        cam = pl.camera
        cam.zoom(0.72)
        # move the scene up a little, clear of the colour bar
        up = np.asarray(cam.up, dtype=float)
        shift = -0.07 * float(np.linalg.norm(b[:, 1] - b[:, 0])) * up / np.linalg.norm(up)
        cam.focal_point = tuple(np.asarray(cam.focal_point) + shift)
        cam.position = tuple(np.asarray(cam.position) + shift)


# PLR0913: the options of snapshot_plotter passed through
def snapshot_png(  # noqa: PLR0913
    packing: Packing,
    result: xr.Dataset,
    path: str | os.PathLike[str],
    field: str | None = None,
    kind: str = "cells",
    title: str | None = None,
    scene: str | None = None,
    load: str = "paper",
    tessellation: Tessellation | None = None,
    reference: xr.Dataset | None = None,
    window_size: tuple[int, int] = (1200, 1000),
    cmap: str | None = None,
    region: tuple[float, float, float, float] | None = None,
) -> Path:
    """Render a PNG of a cell field or of the contact network, off-screen.

    Parameters
    ----------
    packing : Packing
    result : xarray.Dataset
        Result of one method (its ``method`` attribute names it in the title).
    path : path
        Output PNG.
    field : str, optional
        Base array name (no unit): for ``kind="cells"`` any scalar of :func:`cell_fields`
        (default ``"stress_yy"``; ``"mean_stress"``, ``"concentration_norm"``,
        ``"stress_relative_error"`` with ``reference``, ...); for ``kind="contacts"``
        ``"normal_force"`` (default), ``"tangential_force"``, ``"normal_displacement"``, ...
    kind : {"cells", "contacts"}
        Laguerre cells coloured by the field, or the contacts (2D: bands of width growing
        with ``|field|`` over grey disks; 3D: lines).
    title : str, optional
        Default ``"<scene> · <method> · load <load>"``.
    scene : str, optional
        Scene name for the title (default ``packing.attrs["scene"]`` or ``"packing"``).
    load : str
        Load case (default ``"paper"``).
    tessellation, reference, window_size, cmap
        Reused tessellation, discrete result (for error fields), pixels, colour map.
    region : (xmin, xmax, ymin, ymax), optional
        2D only: frame this window instead of the whole cell (beyond ~10⁴ particles the
        contacts of the whole cell are thinner than a pixel). The colour range stays the
        range of all the data.

    The colour range is the data's ``[min, max]``; the colour bar title is the array name
    with its unit.
    """
    pl, _, _ = snapshot_plotter(
        packing,
        result,
        field,
        kind,
        title,
        scene,
        load,
        tessellation,
        reference,
        window_size,
        cmap,
        region,
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pl.screenshot(str(path))
    pl.close()
    return path
