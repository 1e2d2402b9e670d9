"""Readers of DEM-code packings: LAMMPS/LIGGGHTS text dumps and YADE text exports."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from granmod.cli import main
from granmod.dem import read_lammps_dump, read_yade_text
from granmod.errors import GranmodError, ReadError
from granmod.io import read_packing
from granmod.lattices import simple_cubic

PROPS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
_DIR = Path(tempfile.mkdtemp(prefix="granmod-dem-"))


# PLR0913: waived: the dump builder takes every column as a keyword
def lammps_text(pos, radii, lo, hi, *, columns=("id", "type", "x", "y", "z", "radius"),  # noqa: PLR0913
                flags="pp pp pp", ids=None, timestep=100, tilt=None):  # fmt: skip
    """A LAMMPS dump snapshot of spheres, written by a plain formatter."""
    n = len(radii)
    ids = np.arange(1, n + 1) if ids is None else ids
    box = "ITEM: BOX BOUNDS " + ("xy xz yz " if tilt is not None else "") + flags
    lines = ["ITEM: TIMESTEP", str(timestep), "ITEM: NUMBER OF ATOMS", str(n), box]
    for k in range(3):
        extra = f" {float(tilt[k])!r}" if tilt is not None else ""
        lines.append(f"{float(lo[k])!r} {float(hi[k])!r}{extra}")
    lines.append("ITEM: ATOMS " + " ".join(columns))
    for i in range(n):
        vals = {"id": ids[i], "type": 1, "x": pos[i, 0], "y": pos[i, 1], "z": pos[i, 2],
                "radius": radii[i], "diameter": 2 * radii[i]}  # fmt: skip
        lines.append(" ".join(repr(float(vals[c])) if c not in ("id", "type") else
                              str(int(vals[c])) for c in columns))  # fmt: skip
    return "\n".join(lines) + "\n"


def write(name, text):
    path = _DIR / name
    path.write_text(text)
    return path


# ------------------------------------------------------------------ properties
@st.composite
def sphere_sets(draw):
    n = draw(st.integers(2, 12))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    L = rng.uniform(3.0, 6.0, 3)
    lo = rng.uniform(-5.0, 5.0, 3)
    pos = lo + rng.random((n, 3)) * L
    radii = rng.uniform(0.3, 0.7, n)
    return pos, radii, lo, lo + L, rng


@PROPS
@given(sphere_sets(), st.booleans(), st.booleans(), st.booleans())
def test_lammps_round_trip(spheres, diameter, shuffle, xs):
    """Any column order, ids in any order, radius or diameter, scaled or absolute positions:
    the packing has the file's radii, cell and (shifted by the box corner) centres, and
    contacts exactly where the spheres touch or overlap."""
    pos, radii, lo, hi, rng = spheres
    cols = ["id", "type", "x", "y", "z", "diameter" if diameter else "radius"]
    ids = np.arange(1, len(radii) + 1)
    if shuffle:
        ids = rng.permutation(ids) * 3
        rng.shuffle(cols)
    text = lammps_text(pos, radii, lo, hi, columns=cols, ids=ids)
    if xs:
        L = hi - lo
        frac = (pos - lo) / L
        text = text.replace(" x y z", " xs ys zs").replace(" y x z", " ys xs zs")
        # rewrite the rows with scaled positions (same column order)
        head, rows = text.split("ITEM: ATOMS ")
        cols_line, *atom_rows = rows.strip().split("\n")
        names = cols_line.split()
        new = []
        for i, row in enumerate(atom_rows):
            f = row.split()
            for k, c in enumerate("xyz"):
                if f"{c}s" in names:
                    f[names.index(f"{c}s")] = repr(float(frac[i, k]))
            new.append(" ".join(f))
        text = head + "ITEM: ATOMS " + cols_line + "\n" + "\n".join(new) + "\n"
    p = read_lammps_dump(write("rt.dump", text))
    order = np.argsort(ids)
    np.testing.assert_allclose(p.radii, radii[order], rtol=1e-15)
    np.testing.assert_allclose(np.diag(p.cell), hi - lo, rtol=1e-15)
    d = (p.positions - (pos[order] - lo)) / (hi - lo)
    np.testing.assert_allclose(d - np.round(d), 0.0, atol=1e-12)
    assert np.all(p.gaps <= 1e-6 * (p.radii[p.contacts[:, 0]] + p.radii[p.contacts[:, 1]]))
    assert p.attrs["timestep"] == 100


@PROPS
@given(sphere_sets(), st.integers(0, 10**6), st.sampled_from("x@é,;"))
def test_lammps_corrupted_value_is_named(spheres, where, junk):
    """A value replaced by junk anywhere in a dump: a ReadError naming the file and line, or
    (a harmless position, e.g. the type column) a valid packing; never another exception."""
    pos, radii, lo, hi, _ = spheres
    lines = lammps_text(pos, radii, lo, hi).split("\n")
    k = 1 + where % (len(lines) - 2)
    fields = lines[k].split(" ")
    c = where % len(fields)
    fields[c] = fields[c][: len(fields[c]) // 2] + junk
    lines[k] = " ".join(fields)
    path = write("bad.dump", "\n".join(lines))
    msg = None
    try:
        read_lammps_dump(path)
    except GranmodError as exc:
        msg = str(exc)
    if msg is not None:
        assert str(path) in msg
        assert "\n" not in msg
        if not lines[k].startswith("ITEM:"):
            assert f"line {k + 1}" in msg, (msg, k)


# ------------------------------------------------------------------ examples
def test_lammps_dump_of_a_pressed_lattice_gives_the_overlapping_contacts():
    lat = simple_cubic(3)
    r = np.full(27, 0.505)
    text = lammps_text(lat.positions, r, [0, 0, 0], [3.0, 3.0, 3.0])
    p = read_lammps_dump(write("sc.dump", text))
    assert p.n_contacts == 81
    np.testing.assert_allclose(p.gaps, -0.01, atol=1e-12)


def test_lammps_last_snapshot_triclinic_and_2d():
    pos = np.array([[1.0, 1.0, 0.0], [2.0, 1.0, 0.0]])
    r = np.array([0.5, 0.5])
    two = lammps_text(pos, r, [0, 0, -0.5], [4, 4, 0.5], timestep=1) + lammps_text(
        pos + np.array([0.1, 0, 0]), r, [0, 0, -0.5], [4, 4, 0.5], timestep=2
    )
    p = read_lammps_dump(write("two.dump", two), dim=2)
    assert p.dim == 2
    assert p.attrs["timestep"] == 2
    np.testing.assert_allclose(p.positions[0], [1.1, 1.0])
    assert read_lammps_dump(write("two.dump", two), dim=2, snapshot=0).attrs["timestep"] == 1
    # triclinic: bounding box of a sheared cell a = (4,0,0), b = (1,4,0), c = (0,0,4)
    tri = lammps_text(np.array([[1.0, 1.0, 1.0], [2.0, 1.0, 1.0]]), r, [0, 0, 0], [5, 4, 4],
                      tilt=[1.0, 0.0, 0.0])  # fmt: skip
    p = read_lammps_dump(write("tri.dump", tri))
    np.testing.assert_allclose(p.cell, [[4, 1, 0], [0, 4, 0], [0, 0, 4]])


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda t: t.replace("pp pp pp", "pp fm pp"), r"line 5: boundary 'fm' along y is not"),
        (lambda t: t.replace(" radius", " mass"), "no 'radius' or 'diameter' column"),
        (lambda t: t.replace("ITEM: TIMESTEP", "ITEM: TIME"), "not a LAMMPS text dump"),
        (lambda t: t.replace("NUMBER OF ATOMS\n2", "NUMBER OF ATOMS\n3"), "ends after 2 of 3"),
        (lambda t: t.replace(" 0.5\n2", " -0.5\n2"), "line 10: radius -0.5 must be positive"),
        (lambda t: t.replace("\n2 1 2.0", "\n1 1 2.0"), "line 11: atom id 1 appears twice"),
        (lambda t: t.replace("2 1 2.0", "2 1 nan"), r"line 11: column 'x': 'nan' is not a"),
        (lambda t: t.replace("0.0 4.0\n", "4.0 4.0\n", 1), "box length 0.0 along x"),
    ],
)
def test_lammps_bad_input_is_a_clear_error(edit, match, tmp_path):
    text = lammps_text(np.array([[1.0, 1.0, 1.0], [2.0, 1.0, 1.0]]), [0.5, 0.5],
                       [0.0, 0.0, 0.0], [4.0, 4.0, 4.0])  # fmt: skip
    path = tmp_path / "p.dump"
    path.write_text(edit(text))
    with pytest.raises(ReadError, match=match) as info:
        read_lammps_dump(path)
    assert str(path) in str(info.value)


def test_yade_text_export(tmp_path):
    lat = simple_cubic(2)
    rows = "\n".join(f"{x:g}\t{y:g}\t{z:g}\t{0.505:g}" for x, y, z in lat.positions)
    path = tmp_path / "y.txt"
    path.write_text("#format x_y_z_r\n# a comment\n" + rows + "\n")
    p = read_yade_text(path, cell=[2.0, 2.0, 2.0])
    assert p.n_contacts == 24
    np.testing.assert_allclose(p.gaps, -0.01, atol=1e-12)
    path.write_text("#format x_y_z_r_matId\n" + rows.replace("0.505", "0.505\t0") + "\n")
    assert read_yade_text(path, cell=[2.0, 2.0, 2.0]).n_contacts == 24
    path.write_text("#format xyz\n1 1 1 0.5\n")
    with pytest.raises(ReadError, match=r"line 1: format 'xyz' is not one of"):
        read_yade_text(path, cell=[2.0, 2.0, 2.0])
    path.write_text("#format x_y_z_r\n1 1 1 0.5\n1 1 x 0.5\n")
    with pytest.raises(ReadError, match=r"y.txt, line 3: column 'z': 'x' is not a number"):
        read_yade_text(path, cell=[2.0, 2.0, 2.0])
    path.write_text("#format x_y_z_r\n1 1 1\n")
    with pytest.raises(ReadError, match=r"line 2: 3 value\(s\), expected 4"):
        read_yade_text(path, cell=[2.0, 2.0, 2.0])


def test_cli_import_of_a_dump_writes_nothing_on_error(tmp_path, capsys):
    lat = simple_cubic(2)
    good = tmp_path / "p.dump"
    good.write_text(lammps_text(lat.positions, np.full(8, 0.505), [0, 0, 0], [2.0, 2.0, 2.0]))
    out = tmp_path / "p.nc"
    assert main(["import", str(good), "--format", "lammps", "-o", str(out), "--json"]) == 0
    assert read_packing(out).n_contacts == 24
    bad = tmp_path / "bad.dump"
    bad.write_text(good.read_text().replace("pp pp pp", "pp pp ff"))
    out2 = tmp_path / "q.nc"
    capsys.readouterr()
    assert main(["import", str(bad), "--format", "lammps", "-o", str(out2)]) == 1
    assert "boundary 'ff' along z is not periodic" in capsys.readouterr().err
    assert not out2.exists()
    assert main(["import", str(good), "--format", "yade", "-o", str(out2)]) == 2
    assert "--format yade needs --cell" in capsys.readouterr().err
