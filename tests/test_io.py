"""Files: packing netCDF, CSV import/export, result datasets, atomic writes, clear errors."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest
import xarray as xr

import granmod
from conftest import random_packing
from granmod import io as gio
from granmod.contacts import find_contacts
from granmod.errors import GranmodError, GranmodWarning, PackingError, ReadError
from granmod.lattices import fcc, hexagonal
from granmod.laws import LinearContactLaw
from granmod.packing import Packing
from granmod.results import CalculationOutput, build_result, load_cases


def assert_same_packing(p: Packing, q: Packing, attrs: bool = True) -> None:
    """Bit-for-bit equality of every field of two packings."""
    for name in ("positions", "radii", "cell", "contacts", "shifts"):
        a, b = getattr(p, name), getattr(q, name)
        assert a.dtype == b.dtype, name
        assert a.shape == b.shape, name
        assert np.array_equal(a, b), name
    assert p.gap_tolerance == q.gap_tolerance
    assert p.length_unit == q.length_unit
    if attrs:
        assert p.attrs == q.attrs


def files_in(path):
    return sorted(f.name for f in path.iterdir())


# --------------------------------------------------------------------------- netCDF packing
@pytest.mark.parametrize(
    ("dim", "cell"),
    [
        (2, None),
        (3, None),
        (2, [[3.0, 0.7], [0.0, 2.8]]),  # sheared (general) cell
        (3, [[3.0, 0.4, 0.0], [0.0, 3.1, 0.5], [0.2, 0.0, 2.9]]),
    ],
)
def test_netcdf_round_trip_is_exact(tmp_path, dim, cell):
    attrs = {"seed": 7, "generator": {"void_ratio": 0.202, "radii": [[0.105, 60]]}, "x": 1.5}
    p = random_packing(n=20, dim=dim, seed=dim, cell=cell, attrs=attrs)
    assert p.n_contacts > 0
    path = gio.write_packing(p, tmp_path / "p.nc")
    q = gio.read_packing(path)
    assert_same_packing(p, q)
    # the derived geometry is then the same too
    assert np.array_equal(p.branch_vectors, q.branch_vectors)
    assert files_in(tmp_path) == ["p.nc"]  # no temporary file left


def test_netcdf_round_trip_lattices_and_empty_contacts(tmp_path):
    # single-particle cells with bonds to its own images, and a packing without contacts
    for p in (hexagonal(1, 1), fcc(1), Packing([[0.5, 0.5]], [0.1], [1.0, 1.0])):
        q = gio.read_packing(gio.write_packing(p, tmp_path / "p.nc"))
        assert_same_packing(p, q)
        assert q.coordination == p.coordination


def test_netcdf_layout_dims_units_and_provenance(tmp_path):
    p = random_packing(n=10, dim=3, seed=1, attrs={"seed": 1, "preset": "A"})
    gio.write_packing(p, tmp_path / "p.nc")
    with xr.open_dataset(tmp_path / "p.nc") as ds:
        assert dict(ds.sizes) == {
            "particle": 10,
            "contact": p.n_contacts,
            "axis": 3,
            "lattice_vector": 3,
        }
        assert list(ds["axis"].values) == ["x", "y", "z"]
        assert ds["position"].dims == ("particle", "axis")
        assert ds["cell"].dims == ("axis", "lattice_vector")
        assert ds["shift"].dims == ("contact", "lattice_vector")
        for name in ("position", "radius", "cell"):
            assert ds[name].attrs["units"] == "mm"
        for name in ds.data_vars:
            assert ds[name].attrs["long_name"]
        assert ds.attrs["granmod_file"] == "packing"
        assert ds.attrs["granmod_format_version"] == 1
        assert ds.attrs["granmod_version"] == granmod.__version__
        assert json.loads(ds.attrs["packing_attrs"]) == {"seed": 1, "preset": "A"}
        assert ds.attrs["gap_tolerance"] == p.gap_tolerance
        assert ds.attrs["void_ratio"] == pytest.approx(p.void_ratio, rel=1e-15)


def test_netcdf_numpy_attrs_are_stored_as_json(tmp_path):
    p = random_packing(attrs={"seed": np.int64(3), "radii": np.array([0.1, 0.2])})
    q = gio.read_packing(gio.write_packing(p, tmp_path / "p.nc"))
    assert q.attrs == {"seed": 3, "radii": [0.1, 0.2]}


def _edit(src, dst, fn):
    """Rewrite a packing file with ``fn(ds)`` applied (as a foreign tool would)."""
    with xr.open_dataset(src) as ds:
        ds = fn(ds.load())
    ds.to_netcdf(dst)
    return dst


def _drop_hash(ds):
    ds.attrs.pop("content_sha256")
    return ds


@pytest.fixture
def nc_file(tmp_path):
    return gio.write_packing(random_packing(n=12, seed=3), tmp_path / "good.nc")


def test_foreign_file_without_checksum_reads(tmp_path, nc_file):
    q = gio.read_packing(_edit(nc_file, tmp_path / "foreign.nc", _drop_hash))
    assert_same_packing(gio.read_packing(nc_file), q)


def _set_position(ds, value):
    pos = ds["position"].values.copy()
    pos[4, 1] = value
    ds["position"] = (ds["position"].dims, pos, ds["position"].attrs)
    return ds


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda ds: ds.drop_vars("radius"), "variable 'radius' is missing"),
        (lambda ds: ds.drop_vars("shift"), "variable 'shift' is missing"),
        (
            lambda ds: ds.assign_attrs(granmod_file="result"),
            "not a granmod packing file .*granmod_file = 'result'",
        ),
        (
            lambda ds: ds.drop_attrs() if hasattr(ds, "drop_attrs") else ds.assign_attrs({}),
            "not a granmod packing file",
        ),
        (lambda ds: ds.assign_attrs(granmod_format_version=99), "format version 99"),
        (lambda ds: ds.assign_attrs(gap_tolerance="big"), "'gap_tolerance' must be a number"),
        (lambda ds: ds.assign_attrs(packing_attrs="{nope"), "'packing_attrs' is not JSON"),
        (lambda ds: ds.assign_attrs(packing_attrs="[1]"), "must be a JSON object"),
        (lambda ds: _set_position(ds, 1e-3), "checksum mismatch"),
        (
            lambda ds: _set_position(_drop_hash(ds), np.nan),
            r"'position' has a non-finite value nan at index \(4, 1\)",
        ),
        (
            lambda ds: _drop_hash(ds.assign(particle_b=ds["particle_b"] + 100)),
            "names particle .* but there are 12 particles",
        ),
        (
            lambda ds: _drop_hash(ds.assign(particle_a=ds["particle_a"].astype(float))),
            "'particle_a' must hold integers, got dtype float64",
        ),
        (
            lambda ds: _drop_hash(ds.assign(radius=-ds["radius"])),
            "radii must be positive",
        ),
        (
            lambda ds: ds.assign(radius=(("contact",), np.ones(ds.sizes["contact"]))),
            r"'radius' has dims \('contact',\), expected \('particle',\)",
        ),
        (
            lambda ds: ds.assign(position=ds["position"].astype(str)),
            "'position' must be numeric",
        ),
    ],
)
def test_malformed_netcdf_is_a_read_error_naming_file_and_variable(tmp_path, nc_file, edit, match):
    bad = _edit(nc_file, tmp_path / "bad.nc", edit)
    with pytest.raises(ReadError, match=match) as err:
        gio.read_packing(bad)
    assert str(bad) in str(err.value)


def test_a_gap_beyond_the_stated_tolerance_is_refused_on_read(tmp_path, nc_file):
    def zero_tolerance(ds):
        return _drop_hash(ds.assign_attrs(gap_tolerance=0.0))

    bad = _edit(nc_file, tmp_path / "bad.nc", zero_tolerance)
    with pytest.raises(ReadError, match=r"bad.nc: contact \d+ .* above gap_tolerance 0.0"):
        gio.read_packing(bad)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"x,y,radius\n1,2,3\n", "not a readable netCDF file"),
        (b"", "not a readable netCDF file"),
        (b"\x89HDF\r\n\x1a\n" + bytes(200), "not a readable netCDF file"),
    ],
)
def test_not_a_netcdf_file(tmp_path, content, match):
    path = tmp_path / "p.nc"
    path.write_bytes(content)
    with pytest.raises(ReadError, match=match):
        gio.read_packing(path)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ReadError, match="no such file"):
        gio.read_packing(tmp_path / "missing.nc")
    with pytest.raises(ReadError, match="is a directory"):
        gio.read_packing(tmp_path)


# --------------------------------------------------------------------------- atomic writes
def test_failed_write_leaves_existing_file_untouched_and_no_temp(tmp_path, monkeypatch):
    good = random_packing(seed=1)
    path = gio.write_packing(good, tmp_path / "p.nc")
    before = path.read_bytes()

    def broken(self, target, *args, **kwargs):
        # write part of a file, then fail, as a full disk or a crash would
        with open(target, "wb") as fh:
            fh.write(b"\x89HDF partial")
        raise OSError("disk full")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", broken)
    with pytest.raises(OSError, match="disk full"):
        gio.write_packing(random_packing(seed=2), path)
    assert path.read_bytes() == before
    with pytest.raises(OSError, match="disk full"):
        gio.write_packing(good, tmp_path / "new.nc")
    assert files_in(tmp_path) == ["p.nc"]


def test_unstorable_attrs_are_a_write_error_and_nothing_is_written(tmp_path):
    p = random_packing(attrs={"callback": object()})
    with pytest.raises(gio.WriteError, match=r"packing.attrs cannot be stored as JSON"):
        gio.write_packing(p, tmp_path / "p.nc")
    assert files_in(tmp_path) == []


def test_write_into_missing_directory_or_onto_directory(tmp_path):
    p = random_packing()
    with pytest.raises(gio.WriteError, match=r"cannot write .*missing/p\.nc"):
        gio.write_packing(p, tmp_path / "missing" / "p.nc")
    with pytest.raises(gio.WriteError, match="is a directory"):
        gio.write_packing(p, tmp_path)
    assert files_in(tmp_path) == []


def test_written_file_permissions_follow_the_umask(tmp_path):
    path = gio.write_packing(random_packing(), tmp_path / "p.nc")
    mode = stat.S_IMODE(os.stat(path).st_mode)
    assert mode == 0o666 & ~gio._UMASK


def test_csv_pair_is_written_all_or_nothing(tmp_path, monkeypatch):
    p = random_packing()
    gio.write_csv_packing(p, tmp_path / "a.csv", tmp_path / "b.csv")
    before = {f: (tmp_path / f).read_bytes() for f in ("a.csv", "b.csv")}
    calls = []
    real = np.savetxt

    def second_fails(fname, *args, **kwargs):
        calls.append(fname)
        if len(calls) == 2:
            raise OSError("disk full")
        return real(fname, *args, **kwargs)

    monkeypatch.setattr(np, "savetxt", second_fails)
    with pytest.raises(OSError, match="disk full"):
        gio.write_csv_packing(random_packing(seed=5), tmp_path / "a.csv", tmp_path / "b.csv")
    assert {f: (tmp_path / f).read_bytes() for f in ("a.csv", "b.csv")} == before
    assert files_in(tmp_path) == ["a.csv", "b.csv"]


# --------------------------------------------------------------------------- CSV
@pytest.mark.parametrize("dim", [2, 3])
def test_csv_round_trip_is_exact(tmp_path, dim):
    p = random_packing(n=25, dim=dim, seed=11)
    gio.write_csv_packing(p, tmp_path / "p.csv", tmp_path / "c.csv")
    header = (tmp_path / "p.csv").read_text().splitlines()[0]
    assert header == ("x,y,radius" if dim == 2 else "x,y,z,radius")
    with pytest.warns(GranmodWarning, match="overlap without a bond"):  # a random fixture
        q = gio.read_csv_packing(
            tmp_path / "p.csv",
            tmp_path / "c.csv",
            cell=np.diag(p.cell),
            gap_tolerance=0.25,
            unbonded_overlaps="warn",
        )
    assert_same_packing(p, q, attrs=False)
    assert q.attrs["source_contacts"] == str(tmp_path / "c.csv")


def test_csv_shift_convention_is_x_j_minus_x_i_plus_shift_L(tmp_path):
    # two disks touching across the right boundary of a 4 x 2 box
    (tmp_path / "p.csv").write_text("x,y,radius\n0.25,1,0.25\n3.75,1,0.25\n")
    (tmp_path / "c.csv").write_text("i,j,shift_x,shift_y\n1,0,1,0\n")
    p = gio.read_csv_packing(tmp_path / "p.csv", tmp_path / "c.csv", cell=[4.0, 2.0])
    np.testing.assert_allclose(p.branch_vectors, [[0.25 - 3.75 + 4.0, 0.0]])
    assert p.gaps == pytest.approx([0.0], abs=1e-15)


def test_csv_without_contacts_finds_them_from_geometry(tmp_path):
    lattice = hexagonal(3, 2)
    gio.write_csv_packing(lattice, tmp_path / "p.csv")
    p = gio.read_csv_packing(tmp_path / "p.csv", cell=np.diag(lattice.cell))
    assert p.coordination == 6.0
    con, shifts = find_contacts(lattice.positions, lattice.radii, lattice.cell, 1e-6)
    assert np.array_equal(p.contacts, con)
    assert np.array_equal(p.shifts, shifts)
    assert p.gap_tolerance == gio.GEOMETRY_GAP_TOLERANCE


def test_csv_gap_tolerance_finds_and_accepts_bonds_across_gaps(tmp_path):
    # two disks of radius 0.5 with a gap of 0.1 (relative gap 0.1) in a large box
    (tmp_path / "p.csv").write_text("x,y,radius\n1,1,0.5\n2.1,1,0.5\n")
    (tmp_path / "c.csv").write_text("i,j,shift_x,shift_y\n0,1,0,0\n")
    cell = [5.0, 5.0]
    assert gio.read_csv_packing(tmp_path / "p.csv", cell=cell).n_contacts == 0
    assert gio.read_csv_packing(tmp_path / "p.csv", cell=cell, gap_tolerance=0.11).n_contacts == 1
    given = gio.read_csv_packing(tmp_path / "p.csv", tmp_path / "c.csv", cell=cell)
    assert given.gaps == pytest.approx([0.1])
    with pytest.raises(ReadError, match=r"c.csv: contact 0 .* gap of 0.1 .* gap_tolerance 0.05"):
        gio.read_csv_packing(tmp_path / "p.csv", tmp_path / "c.csv", cell=cell, gap_tolerance=0.05)


def test_csv_accepts_crlf_bom_spaces_and_trailing_blank_lines(tmp_path):
    (tmp_path / "p.csv").write_bytes(
        "\ufeffx, y, radius\r\n 0.5 ,0.5, 0.5\r\n1.5,0.5,0.5\r\n\r\n\n".encode()
    )
    p = gio.read_csv_packing(tmp_path / "p.csv", cell=[2.0, 1.0])
    assert p.n_particles == 2
    assert p.coordination == 4.0  # each disk touches its neighbour twice and its own image


def test_csv_particles_outside_the_cell_are_wrapped_with_a_warning(tmp_path):
    (tmp_path / "p.csv").write_text("x,y,radius\n2.5,0.5,0.5\n")
    with pytest.warns(GranmodWarning, match="wrapped"):
        p = gio.read_csv_packing(tmp_path / "p.csv", cell=[1.0, 1.0])
    np.testing.assert_allclose(p.positions, [[0.5, 0.5]])


P2 = "x,y,radius\n0.5,0.5,0.2\n1.5,0.5,0.2\n1.0,1.5,0.2\n"
C2 = "i,j,shift_x,shift_y\n0,1,0,0\n"


@pytest.mark.parametrize(
    ("particles", "contacts", "match"),
    [
        ("", None, "p.csv: empty particles file, expected the header x,y,radius or x,y,z,radius"),
        ("x,y,r\n1,1,1\n", None, r"p.csv, line 1: header 'x,y,r' is not x,y,radius"),
        ("y,x,radius\n1,1,1\n", None, "header 'y,x,radius'"),
        ("x,y,radius\n", None, "p.csv: no particle rows"),
        ("x,y,radius\n1,1\n", None, r"p.csv, line 2: 2 field\(s\), expected 3 \(x,y,radius\)"),
        ("x,y,radius\n1,1,1,1\n", None, r"line 2: 4 field\(s\)"),
        ("x,y,radius\n1,1,0.1\n1,abc,0.1\n", None, "line 3, column 'y': 'abc' is not a number"),
        ("x,y,radius\n1,nan,0.1\n", None, "line 2, column 'y': 'nan' is not a finite number"),
        ("x,y,radius\n1,1,inf\n", None, "column 'radius': 'inf' is not a finite number"),
        ("x,y,radius\n1,1e999,1\n", None, "column 'y': '1e999' is not a finite number"),
        ("x,y,radius\n1,1,1_0\n", None, "column 'radius': '1_0' is not a number"),
        ("x,y,radius\n1,1,\n", None, "column 'radius': '' is not a number"),
        ("x,y,radius\n1,1,-0.1\n", None, "line 2, column 'radius': radius -0.1 must be positive"),
        ("x,y,radius\n1,1,0\n", None, "radius 0.0 must be positive"),
        ("x,y,radius\n1,1,1\n\n2,2,1\n", None, "line 3: empty line inside the table"),
        ("x,y,radius\n1,1,1\n1,3e142,1\n", None, "line 3: centre .* more than 1000 cell lengths"),
        (P2, "", "c.csv: empty contacts file, expected the header i,j,shift_x,shift_y"),
        (P2, "i,j,sx,sy\n", "c.csv, line 1: header 'i,j,sx,sy'"),
        (P2, "i,j,shift_x,shift_y,shift_z\n0,1,0,0,0\n", "a 3D contacts header for the 2D"),
        (P2, "i,j,shift_x,shift_y\n0,1,0.5,0\n", "column 'shift_x': '0.5' is not an integer"),
        (P2, "i,j,shift_x,shift_y\n0,1,0\n", r"line 2: 3 field\(s\), expected 4"),
        (P2, "i,j,shift_x,shift_y\n0,3,0,0\n", r"line 2, column 'j': particle index 3 is out"),
        (P2, "i,j,shift_x,shift_y\n0,1,0,0\n-1,1,0,0\n", "line 3, column 'i': particle index -1"),
        (P2, "i,j,shift_x,shift_y\n0,1,99999999999999999999,0\n", "is too large"),
        (P2, "i,j,shift_x,shift_y\n1,1,0,0\n", "c.csv: contact 0 joins particle 1 to itself"),
        (P2, C2 + "1,0,0,0\n", "c.csv: duplicate contact between particles 0 and 1"),
        (P2, "i,j,shift_x,shift_y\n0,1,1,0\n", r"c.csv: contact 0 .* gap of .* line k \+ 2"),
    ],
)
def test_malformed_csv_is_a_read_error_naming_file_line_column_value(
    tmp_path, particles, contacts, match
):
    (tmp_path / "p.csv").write_text(particles)
    cpath = None
    if contacts is not None:
        cpath = tmp_path / "c.csv"
        cpath.write_text(contacts)
    with pytest.raises(ReadError, match=match):
        gio.read_csv_packing(tmp_path / "p.csv", cpath, cell=[3.0, 3.0])


def test_csv_not_utf8_and_missing_file(tmp_path):
    (tmp_path / "p.csv").write_bytes(b"x,y,radius\n1,\xff,1\n")
    with pytest.raises(ReadError, match=r"p.csv: not UTF-8 text \(byte 13\)"):
        gio.read_csv_packing(tmp_path / "p.csv", cell=[3.0, 3.0])
    with pytest.raises(ReadError, match="no such particles file"):
        gio.read_csv_packing(tmp_path / "none.csv", cell=[3.0, 3.0])


@pytest.mark.parametrize(
    ("cell", "match"),
    [
        ([3.0], "cell has 1 length.* 2D particles"),
        ([3.0, -1.0], "cell lengths must be positive"),
        ([3.0, np.nan], "cell must be finite"),
        ("ab", "cell must be numbers"),
    ],
)
def test_csv_bad_cell(tmp_path, cell, match):
    (tmp_path / "p.csv").write_text(P2)
    with pytest.raises(PackingError, match=match):
        gio.read_csv_packing(tmp_path / "p.csv", cell=cell)


def test_csv_export_refuses_a_general_cell(tmp_path):
    p = random_packing(cell=[[3.0, 0.5], [0.0, 3.0]])
    with pytest.raises(PackingError, match="CSV export needs an orthogonal cell"):
        gio.write_csv_packing(p, tmp_path / "p.csv", tmp_path / "c.csv")
    assert files_in(tmp_path) == []


# --------------------------------------------------------------------------- results
def _result(packing: Packing) -> xr.Dataset:
    """A result dataset of a made-up (but symmetric positive) stiffness, through build_result."""
    d = packing.dim
    rng = np.random.default_rng(0)
    a = rng.random((d * d, d * d))
    names, strains = load_cases(d)
    out = CalculationOutput(
        stiffness=a @ a.T,
        fields={
            "applied_strain": strains,
            "displacement": rng.random((len(names), packing.n_particles, d)),
            "normal_force": rng.random((len(names), packing.n_contacts)),
        },
        diagnostics={"n_rattlers": 2, "converged": True, "solver": "test", "residual": 1e-14},
    )
    law = LinearContactLaw.from_ratio(1750.0, 0.1)
    return build_result(out, packing, law, "test", names, parameters={"tol": 1e-10, "x": None})


def test_result_round_trip_and_compression(tmp_path):
    p = random_packing(n=30, seed=4)
    ds = _result(p)
    path = gio.write_result(ds, tmp_path / "r.nc")
    back = gio.read_result(path)
    for name in ds.variables:
        np.testing.assert_array_equal(back[name].values, ds[name].values)
        assert back[name].dims == ds[name].dims
        assert back[name].attrs == {
            k: (int(v) if isinstance(v, bool) else v) for k, v in ds[name].attrs.items()
        }
    assert back.attrs["granmod_file"] == "result"
    assert json.loads(back.attrs["parameters"])["tol"] == 1e-10
    assert back["displacement"].encoding["zlib"] is True
    assert back["stiffness"].encoding["complevel"] == 4
    from granmod.results import summary

    assert summary(back) == summary(ds)


def test_result_attrs_netcdf_cannot_hold_become_json(tmp_path):
    ds = _result(random_packing()).assign_attrs(flag=True, extra={"a": [1, 2]}, none=None)
    back = gio.read_result(gio.write_result(ds, tmp_path / "r.nc"))
    assert back.attrs["flag"] == 1
    assert json.loads(back.attrs["extra"]) == {"a": [1, 2]}
    assert back.attrs["none"] == "null"


def test_read_result_refuses_a_packing_and_write_result_is_atomic(tmp_path, monkeypatch):
    pk = gio.write_packing(random_packing(), tmp_path / "p.nc")
    with pytest.raises(ReadError, match=r"not a granmod result file .*'packing'"):
        gio.read_result(pk)
    with pytest.raises(ReadError, match=r"not a granmod packing file .*'result'"):
        gio.read_packing(gio.write_result(_result(random_packing()), tmp_path / "r.nc"))

    def broken(*args, **kwargs):
        raise OSError("x")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", broken)
    before = (tmp_path / "r.nc").read_bytes()
    with pytest.raises(OSError, match="x"):
        gio.write_result(_result(random_packing(seed=9)), tmp_path / "r.nc")
    assert (tmp_path / "r.nc").read_bytes() == before
    assert files_in(tmp_path) == ["p.nc", "r.nc"]


def test_every_reader_error_is_a_granmod_error():
    assert issubclass(ReadError, GranmodError)
    assert issubclass(gio.WriteError, GranmodError)
