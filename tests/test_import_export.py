"""CSV import and export: unbonded overlaps, overlaps without a contacts file, round trips."""

from __future__ import annotations

import re
import shlex
import warnings

import numpy as np
import pytest

from granmod import io as gio
from granmod.calculators import compute_moduli
from granmod.cli import main
from granmod.contacts import same_contacts, unbonded_overlaps
from granmod.errors import GranmodWarning, ReadError
from granmod.generate import preset
from granmod.lattices import hexagonal


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def packing_b():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GranmodWarning)
        return preset("B", seed=1)


def _with_duplicate(tmp_path, packing, row=0):
    """CSV files of ``packing`` with particle ``row`` repeated as a last, unbonded row."""
    parts, cons = tmp_path / "p.csv", tmp_path / "c.csv"
    gio.write_csv_packing(packing, parts, cons)
    lines = parts.read_text().splitlines()
    parts.write_text("\n".join([*lines, lines[row + 1]]) + "\n")
    return parts, cons


def test_unbonded_duplicate_is_refused(tmp_path):
    p = hexagonal(3, 3)
    parts, cons = _with_duplicate(tmp_path, p)
    cell = np.diag(p.cell)
    with pytest.raises(ReadError) as info:
        gio.read_csv_packing(parts, cons, cell=cell)
    msg = str(info.value)
    assert "1 pair(s) of particles overlap without a bond" in msg
    assert f"particles 0 and {p.n_particles}" in msg
    assert "coincident centres" in msg
    assert "--allow-unbonded-overlaps" in msg


def test_unbonded_overlap_warns_with_count_where_asked(tmp_path):
    p = hexagonal(3, 3)
    parts, cons = _with_duplicate(tmp_path, p)
    with pytest.warns(GranmodWarning, match=r"1 pair\(s\) of particles overlap without a bond"):
        q = gio.read_csv_packing(parts, cons, cell=np.diag(p.cell), unbonded_overlaps="warn")
    assert q.attrs["n_unbonded_overlaps"] == 1
    assert q.n_particles == p.n_particles + 1


def test_allowed_duplicate_leaves_the_void_ratio_of_the_packing_without_it(tmp_path, packing_b):
    """Preset B (bonded overlaps of ~5e-4) with a duplicated row: its void ratio, not 0.0186."""
    p = packing_b
    parts, cons = _with_duplicate(tmp_path, p, row=5)
    with pytest.warns(GranmodWarning, match="counted once in the void ratio"):
        q = gio.read_csv_packing(parts, cons, cell=np.diag(p.cell), unbonded_overlaps="warn")
    assert q.n_particles == p.n_particles + 1
    assert q.void_ratio == pytest.approx(p.void_ratio, rel=1e-12)
    assert q.summary()["void_ratio"] == pytest.approx(p.void_ratio, rel=1e-12)
    # the sum of the particle volumes would count the copy (and the bonded overlaps) twice
    naive = q.volume / q.particle_volumes.sum() - 1.0
    assert naive < p.void_ratio - 0.5 * (1.0 + p.void_ratio) / q.n_particles
    assert p.overlap_volume > 0  # preset B's bonded contacts overlap by up to 4 %


def test_unbonded_overlap_on_the_command_line(capsys, tmp_path):
    p = hexagonal(3, 3)
    parts, cons = _with_duplicate(tmp_path, p)
    cell = ",".join(repr(float(v)) for v in np.diag(p.cell))
    args = ["import", parts, "--contacts", cons, "--cell", cell, "-o", tmp_path / "q.nc"]
    code, _, err = run(capsys, *args)
    assert code == 1
    assert err.count("\n") == 1
    assert "overlap without a bond" in err
    assert not (tmp_path / "q.nc").exists()
    code, _, err = run(capsys, *args, "--allow-unbonded-overlaps")
    assert code == 0
    assert err.startswith("granmod: warning: ")
    assert "1 pair(s)" in err


def test_unbonded_overlaps_finds_the_pair_not_the_bonds(packing_b):
    p = packing_b
    pairs, _, _ = unbonded_overlaps(p.positions, p.radii, p.cell, p.contacts, p.shifts)
    # dropping one bonded, overlapping contact makes it an unbonded overlap
    overlapping = np.flatnonzero(p.gaps < -1e-6 * (p.radii[p.contacts].sum(axis=1)))
    assert overlapping.size
    c = int(overlapping[0])
    keep = np.arange(p.n_contacts) != c
    pairs2, _, _ov = unbonded_overlaps(
        p.positions, p.radii, p.cell, p.contacts[keep], p.shifts[keep]
    )
    assert pairs2.shape[0] == pairs.shape[0] + 1
    assert sorted(p.contacts[c].tolist()) in pairs2.tolist()


def test_import_without_contacts_accepts_small_overlaps(tmp_path, packing_b):
    p = packing_b
    assert p.attrs["max_overlap"] > 1e-6  # the preset overlaps a little
    parts = tmp_path / "p.csv"
    gio.write_csv_packing(p, parts)
    q = gio.read_csv_packing(parts, cell=np.diag(p.cell))
    rel = p.gaps / (p.radii[p.contacts].sum(axis=1))
    touching = int(np.count_nonzero(rel <= gio.GEOMETRY_GAP_TOLERANCE))
    assert q.n_contacts >= touching + p.attrs["n_unbonded_overlaps"]
    assert -np.min(q.gaps / q.radii[q.contacts].sum(axis=1)) == pytest.approx(
        p.attrs["max_overlap"], rel=1e-9
    )
    assert q.gap_tolerance >= p.attrs["max_overlap"]


def test_large_overlap_without_contacts_names_the_option(tmp_path):
    parts = tmp_path / "p.csv"
    parts.write_text("x,y,radius\n0.5,0.5,0.5\n1.0,0.5,0.5\n")
    with pytest.raises(ReadError, match=r"overlap by 0\.5 x .*--gap-tolerance 0\.5"):
        gio.read_csv_packing(parts, cell=[4.0, 4.0])
    q = gio.read_csv_packing(parts, cell=[4.0, 4.0], gap_tolerance=0.5)
    assert q.n_contacts == 1


@pytest.mark.parametrize("with_contacts", [True, False])
@pytest.mark.parametrize("which", ["A", "B", "hexagonal"])
def test_export_then_the_printed_import_gives_the_same_packing(
    capsys, tmp_path, which, with_contacts
):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GranmodWarning)
        p = hexagonal(3, 2) if which == "hexagonal" else preset(which, seed=1)
    src = gio.write_packing(p, tmp_path / "p.nc")
    args = ["export", src, "--particles", tmp_path / "p.csv"]
    if with_contacts:
        args += ["--contacts", tmp_path / "c.csv"]
    code, out, err = run(capsys, *args)
    assert code == 0, err
    match = re.search(r"^import again with: granmod (.*)$", out, re.M)
    if match is None:  # bonds across gaps that the geometry cannot give back: said so
        assert not with_contacts
        assert "export them with --contacts" in out
        assert p.attrs["max_bonded_gap"] > 0
        return
    command = [*shlex.split(match.group(1)), "-o", str(tmp_path / "q.nc")]
    code, _, err = run(capsys, *command)
    assert code == 0, err
    q = gio.read_packing(tmp_path / "q.nc")
    np.testing.assert_array_equal(q.positions, p.positions)
    np.testing.assert_array_equal(q.radii, p.radii)
    np.testing.assert_array_equal(q.cell, p.cell)
    assert same_contacts(q.contacts, q.shifts, p.contacts, p.shifts)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GranmodWarning)
        a = compute_moduli(p, "uniform", fields=False)["stiffness"].values
        b = compute_moduli(q, "uniform", fields=False)["stiffness"].values
    np.testing.assert_allclose(a, b, rtol=1e-12)
