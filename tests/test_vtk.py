"""VTK export for ParaView and off-screen PNG snapshots."""

from __future__ import annotations

import numpy as np
import pytest
import pyvista as pv
from matplotlib import colormaps
from matplotlib.image import imread

from conftest import disk_network, perturbed_lattice
from granmod.errors import ParameterError
from granmod.lattices import simple_cubic
from granmod.tessellation import laguerre_cells
from granmod.vtk import (
    base_name,
    cell_fields,
    cells_grid,
    contact_lines,
    snapshot_plotter,
    snapshot_png,
    write_scene_vtk,
)
from vtk_fixtures import synthetic_results


@pytest.fixture(scope="module")
def scene2d():
    p = disk_network(8, 5, seed=1, jitter=0.06, poly=0.3, gap=0.2, attrs={"scene": "test"})
    return p, synthetic_results(p)


@pytest.fixture(scope="module")
def scene3d():
    p = perturbed_lattice(
        simple_cubic(3), seed=2, jitter=0.06, poly=0.3, gap=0.2, attrs={"scene": "test"}
    )
    return p, synthetic_results(p)


def arrays_by_base(ds):
    return {base_name(k): k for k in ds.array_names}


@pytest.mark.parametrize("which", ["scene2d", "scene3d"])
def test_scene_files_read_back_with_matching_arrays(which, request, tmp_path):
    p, res = request.getfixturevalue(which)
    d = p.dim
    path = write_scene_vtk(p, res, tmp_path, "A", load="paper")
    assert path == tmp_path / "A.vtm"
    mb = pv.read(path)
    assert list(mb.keys()) == ["box", "discrete", "uniform", "sc"]
    for method, ds in res.items():
        blk = mb[method]
        assert list(blk.keys()) == ["cells", "contacts", "particles"]
        cells, contacts, particles = blk["cells"], blk["contacts"], blk["particles"]
        assert cells.n_cells == p.n_particles
        assert str(cells.field_data["method"][0]) == method
        assert str(cells.field_data["scene"][0]) == "A"
        names = arrays_by_base(cells)
        unit = ds["cell_stress"].attrs["units"]
        assert names["stress_yy"] == f"stress_yy [{unit}]"
        sig = ds["cell_stress"].sel(load="paper").values
        for a in range(d):
            for b in range(d):
                key = names[f"stress_{'xyz'[a]}{'xyz'[b]}"]
                np.testing.assert_array_equal(cells.cell_data[key], sig[:, a, b])
        eps = ds["cell_strain"].sel(load="paper").values
        np.testing.assert_array_equal(cells.cell_data[names["strain_xy"]], eps[:, 0, 1])
        np.testing.assert_array_equal(cells.cell_data["contact_count"], p.contacts_per_particle)
        np.testing.assert_allclose(
            cells.cell_data[names["mean_stress"]], np.trace(sig, axis1=1, axis2=2) / d
        )
        # errors against discrete only for the estimates
        if method == "discrete":
            assert "stress_relative_error" not in names
        else:
            ref = res["discrete"]["cell_stress"].sel(load="paper").values
            err = np.linalg.norm((sig - ref).reshape(len(sig), -1), axis=1)
            np.testing.assert_allclose(cells.cell_data[names["stress_error_norm"]], err)
            scale = np.linalg.norm(res["discrete"]["mean_stress"].sel(load="paper").values)
            np.testing.assert_allclose(
                cells.cell_data[names["stress_relative_error"]], err / scale
            )
        if method == "sc":
            Hn = ds["concentration"].values
            np.testing.assert_allclose(
                cells.cell_data[names["concentration_norm"]],
                np.linalg.norm(Hn.reshape(len(Hn), -1), axis=1),
            )
        else:
            assert "concentration_norm" not in names
        # contacts: one line per contact, forces and displacements as exported
        cn = arrays_by_base(contacts)
        assert contacts.n_cells == p.n_contacts
        fn = ds["normal_force"].sel(load="paper").values
        np.testing.assert_array_equal(contacts.cell_data[cn["normal_force"]], fn)
        f = ds["contact_force"].sel(load="paper").values
        np.testing.assert_array_equal(contacts.cell_data[cn["contact_force"]][:, :d], f)
        dn = ds["normal_displacement"].sel(load="paper").values
        np.testing.assert_array_equal(contacts.cell_data[cn["normal_displacement"]], dn)
        # particles: displacement fluctuation and rotation per particle
        pn = arrays_by_base(particles)
        u = ds["displacement"].sel(load="paper").values
        w = ds["rotation"].sel(load="paper").values
        if d == 2:
            np.testing.assert_array_equal(particles.cell_data[pn["displacement"]][:, :2], u)
            np.testing.assert_array_equal(particles.cell_data[pn["rotation_z"]], w[:, 0])
        else:
            ids = particles.point_data["particle_id"]
            np.testing.assert_array_equal(particles.point_data[pn["displacement"]], u[ids])
            np.testing.assert_array_equal(particles.point_data[pn["rotation"]], w[ids])
    # the cells of the file have the tessellation's areas / volumes, which tile the box
    tess = laguerre_cells(p)
    sizes = mb["uniform"]["cells"].compute_cell_sizes(length=False, area=d == 2, volume=d == 3)
    got = sizes.cell_data["Area" if d == 2 else "Volume"]
    # VTK's polyhedron volume is approximate for many-sided faces; the polygons are exact
    np.testing.assert_allclose(got, tess.volumes, rtol=1e-12 if d == 2 else 1e-6)
    assert abs(tess.volumes.sum() - p.volume) <= 1e-10 * p.volume


def test_contact_lines_use_the_minimum_image(scene2d):
    p, res = scene2d
    lines = contact_lines(p, res["discrete"])
    pts = lines.points.reshape(-1, 2, 3)
    length = np.linalg.norm(pts[:, 1] - pts[:, 0], axis=1)
    np.testing.assert_allclose(length, p.distances, rtol=1e-12)
    # some contacts cross a face of the cell, and none of their lines spans the box
    assert np.any(np.any(p.shifts != 0, axis=1))
    assert length.max() < 0.5 * p.cell_lengths.min()


def test_principal_values_and_directions_rebuild_the_symmetric_tensor(scene2d, scene3d):
    for p, res in (scene2d, scene3d):
        d = p.dim
        f = cell_fields(p, res["uniform"])
        names = {base_name(k): k for k in f}
        T = res["uniform"]["cell_stress"].sel(load="paper").values
        S = 0.5 * (T + T.transpose(0, 2, 1))
        w = np.stack([f[names[f"stress_principal_{k + 1}"]] for k in range(d)], axis=1)
        V = np.stack([f[names[f"stress_direction_{k + 1}"]][:, :d] for k in range(d)], axis=2)
        assert np.all(np.diff(w, axis=1) <= 0)  # 1 = most tensile
        np.testing.assert_allclose(
            np.einsum("nik,nk,njk->nij", V, w, V), S, atol=1e-12 * np.abs(S).max()
        )
        dev = f[names["stress_deviatoric_norm"]]
        np.testing.assert_allclose(
            dev, np.sqrt(np.sum((w - w.mean(axis=1, keepdims=True)) ** 2, axis=1))
        )


def test_geometry_only_scene_and_bad_names(scene2d, tmp_path):
    p, _ = scene2d
    path = write_scene_vtk(p, {}, tmp_path, "geom")
    mb = pv.read(path)
    assert list(mb.keys()) == ["box", "geometry"]
    assert mb["geometry"]["cells"].n_cells == p.n_particles
    with pytest.raises(ParameterError, match="scene name"):
        write_scene_vtk(p, {}, tmp_path, "a/b")
    with pytest.raises(ParameterError, match="load case"):
        cell_fields(p, synthetic_results(p, ("uniform",))["uniform"], load="nope")


def test_cells_grid_of_a_hexagonal_lattice_has_regular_hexagons():
    from granmod.lattices import hexagonal

    t = laguerre_cells(hexagonal(2, 2, radius=1.0))
    g = cells_grid(t)
    assert np.all(g.celltypes == pv.CellType.POLYGON)
    area = g.compute_cell_sizes(length=False, volume=False).cell_data["Area"]
    np.testing.assert_allclose(area, 2 * np.sqrt(3), rtol=1e-12)


def _image_colours(path):
    img = imread(path)[..., :3]
    return img, np.unique((img * 255).round().astype(np.uint8).reshape(-1, 3), axis=0)


@pytest.mark.parametrize(
    ("which", "kind", "field"),
    [
        ("scene2d", "cells", "stress_yy"),
        ("scene2d", "contacts", "normal_force"),
        ("scene3d", "cells", "mean_stress"),
    ],
)
def test_snapshot_is_not_blank_and_its_colour_range_is_the_data_range(
    which, kind, field, request, tmp_path
):
    p, res = request.getfixturevalue(which)
    ds = res["uniform"]
    pl, values, name = snapshot_plotter(p, ds, field=field, kind=kind, scene="A")
    lo, hi = pl.scalar_bars[name].GetLookupTable().GetRange()
    if kind == "cells":
        data = cell_fields(p, ds)[name]
    else:
        data = ds[field].sel(load="paper").values
    assert base_name(name) == field
    assert (lo, hi) == pytest.approx((data.min(), data.max()), rel=1e-12)
    np.testing.assert_array_equal(np.sort(values), np.sort(data))
    pl.close()
    path = snapshot_png(p, ds, tmp_path / f"{kind}.png", field=field, kind=kind, scene="A")
    img, colours = _image_colours(path)
    assert img.shape[:2] == (1000, 1200)
    assert len(colours) > 200
    # the map's two ends both appear (the colour bar and the extreme cells / contacts)
    cmap = colormaps["viridis" if kind == "cells" else "coolwarm"]
    flat = img.reshape(-1, 3)
    for end in (0.0, 1.0):
        target = np.array(cmap(end)[:3])
        assert np.min(np.linalg.norm(flat - target, axis=1)) < 0.02
    # the picture area (between title and colour bar) is not empty: the data fills it
    mid = img[150:800, 150:1050]
    assert np.mean(np.all(mid > 0.98, axis=2)) < 0.6


def test_snapshot_of_an_error_field_and_unknown_fields(scene2d, tmp_path):
    p, res = scene2d
    path = snapshot_png(
        p,
        res["uniform"],
        tmp_path / "err.png",
        field="stress_relative_error",
        reference=res["discrete"],
        title="A · uniform vs discrete",
    )
    assert path.stat().st_size > 10_000
    # a window of the cell: the data fill the picture
    path = snapshot_png(
        p, res["uniform"], tmp_path / "win.png", kind="contacts", region=(1.0, 4.0, 1.0, 4.0)
    )
    img, colours = _image_colours(path)
    assert len(colours) > 100
    assert np.mean(np.all(img[150:800, 150:1050] > 0.98, axis=2)) < 0.5
    with pytest.raises(ParameterError, match="not available"):
        snapshot_png(p, res["uniform"], tmp_path / "x.png", field="nope")
    with pytest.raises(ParameterError, match="kind"):
        snapshot_png(p, res["uniform"], tmp_path / "x.png", kind="grains")
