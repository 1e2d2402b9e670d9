"""CSV import and export: unbonded overlaps, overlaps without a contacts file, round trips."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from granmod import io as gio
from granmod.cli import main
from granmod.contacts import unbonded_overlaps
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
