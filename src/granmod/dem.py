"""Packings from DEM codes: LAMMPS/LIGGGHTS text dumps and YADE's text export.

Both readers return a :class:`~granmod.packing.Packing` whose contacts are the overlapping
(or touching) pairs of the geometry, or the pairs of a contacts CSV (the format of
:func:`granmod.io.read_csv_packing`; ``i``, ``j`` are 0-based particle rows, in the order
the reader returns the particles).

Own readers rather than ASE's (``ase.io.lammpsrun``) or MDAnalysis: ASE's dump reader builds
an ``Atoms`` object of chemical species, maps the radius/diameter columns only as free
per-atom arrays, and reports a malformed line as a bare ``ValueError`` without file or line;
MDAnalysis needs a topology and does not read YADE. The formats are small (a few ``ITEM:``
sections, whitespace-separated numbers), so a strict reader that names the file, the line and
the value of every error is shorter than the glue around either library, and adds no
dependency.

LAMMPS/LIGGGHTS dump (``dump ... custom``, text)::

    ITEM: TIMESTEP
    1000
    ITEM: NUMBER OF ATOMS
    2
    ITEM: BOX BOUNDS pp pp pp
    0.0 10.0
    0.0 10.0
    0.0 10.0
    ITEM: ATOMS id type x y z radius
    1 1 1.0 1.0 1.0 0.5
    2 1 2.0 1.0 1.0 0.5

Positions from ``x y z`` (or unwrapped ``xu yu zu``, scaled ``xs ys zs``, ``xsu ysu zsu``);
the size from ``radius`` or ``diameter``; rows sorted by ``id`` when there is one. A triclinic
box (``ITEM: BOX BOUNDS xy xz yz pp pp pp``, three numbers per line) is converted with the
bounding-box rule of the LAMMPS documentation (Howto triclinic). Every used direction must be
periodic (``pp``); 2D dumps (``dim=2``) keep ``x, y`` and need one ``z`` for all atoms. The
last snapshot of a multi-snapshot dump is read unless ``snapshot`` says otherwise.

YADE (``yade.export.text`` / ``textExt``): a first line ``#format x_y_z_r`` (or
``x_y_z_r_matId``, ``id_x_y_z_r_matId``), further ``#`` comment lines, then one sphere per
line; the periodic cell (``O.cell.hSize``) is not in the file and is given as ``cell``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .contacts import find_contacts
from .errors import PackingError, ReadError
from .io import (
    DEFAULT_GAP_TOLERANCE,
    GEOMETRY_GAP_TOLERANCE,
    _cell_matrix,
    _read_lines,
    read_contact_table,
)
from .packing import Packing

__all__ = ["read_lammps_dump", "read_yade_text"]

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)
#: Position column sets of a LAMMPS dump, in order of preference, and whether scaled.
_POSITION_COLUMNS = (
    (("x", "y", "z"), False),
    (("xu", "yu", "zu"), False),
    (("xs", "ys", "zs"), True),
    (("xsu", "ysu", "zsu"), True),
)
#: YADE textExt formats: column names.
YADE_FORMATS = {
    "x_y_z_r": ("x", "y", "z", "r"),
    "x_y_z_r_matId": ("x", "y", "z", "r", "matId"),
    "id_x_y_z_r_matId": ("id", "x", "y", "z", "r", "matId"),
}


def _float(path: Path, line_no: int, text: str, what: str) -> float:
    """``text`` as a finite float, else a ReadError naming file, line and value."""
    if _NUMBER.fullmatch(text) is None:
        raise ReadError(f"{path}, line {line_no}: {what} {text!r} is not a number")
    value = float(text)
    if not np.isfinite(value):
        raise ReadError(f"{path}, line {line_no}: {what} {text!r} is not a finite number")
    return value


def _int(path: Path, line_no: int, text: str, what: str) -> int:
    if re.fullmatch(r"[+-]?\d+", text, re.ASCII) is None:
        raise ReadError(f"{path}, line {line_no}: {what} {text!r} is not an integer")
    return int(text)


def _rows(
    path: Path, lines: list[str], start: int, n: int, ncol: int, names: tuple[str, ...]
) -> NDArray[np.float64]:
    """Parse ``n`` lines from index ``start`` as ``ncol`` whitespace-separated numbers."""
    if start + n > len(lines):
        raise ReadError(
            f"{path}, line {len(lines) + 1}: the file ends after {len(lines) - start} of "
            f"{n} atom rows"
        )
    out = np.empty((n, ncol))
    for k in range(n):
        line_no = start + k + 1
        fields = lines[start + k].split()
        if len(fields) != ncol:
            raise ReadError(
                f"{path}, line {line_no}: {len(fields)} value(s), expected {ncol} "
                f"({' '.join(names)})"
            )
        for c, text in enumerate(fields):
            out[k, c] = _float(path, line_no, text, f"column {names[c]!r}:")
    return out


def _lammps_cell(
    path: Path, header: str, bound_lines: list[str], first_line: int, dim: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Cell matrix ``H`` and origin of a ``BOX BOUNDS`` section."""
    words = header.split()[3:]  # after "ITEM: BOX BOUNDS"
    triclinic = words[:3] == ["xy", "xz", "yz"]
    flags = words[3:] if triclinic else words
    if len(flags) != 3:
        raise ReadError(
            f"{path}, line {first_line}: {header.strip()!r} needs three boundary flags "
            "(e.g. 'pp pp pp')"
        )
    for k in range(dim):
        if flags[k] != "pp":
            raise ReadError(
                f"{path}, line {first_line}: boundary {flags[k]!r} along {'xyz'[k]} is not "
                "periodic ('pp'): granmod needs a periodic cell"
            )
    ncol = 3 if triclinic else 2
    b = np.empty((3, ncol))
    for k in range(3):
        line_no = first_line + 1 + k
        if k >= len(bound_lines):
            raise ReadError(f"{path}, line {line_no}: missing box bound line {k + 1} of 3")
        fields = bound_lines[k].split()
        if len(fields) != ncol:
            raise ReadError(
                f"{path}, line {line_no}: {len(fields)} value(s), expected {ncol} "
                f"({'lo hi tilt' if triclinic else 'lo hi'})"
            )
        for c, text in enumerate(fields):
            b[k, c] = _float(path, line_no, text, "box bound")
    if triclinic:
        xy, xz, yz = b[0, 2], b[1, 2], b[2, 2]
        xlo = b[0, 0] - min(0.0, xy, xz, xy + xz)
        xhi = b[0, 1] - max(0.0, xy, xz, xy + xz)
        ylo, yhi = b[1, 0] - min(0.0, yz), b[1, 1] - max(0.0, yz)
        zlo, zhi = b[2, 0], b[2, 1]
        H = np.array([[xhi - xlo, xy, xz], [0.0, yhi - ylo, yz], [0.0, 0.0, zhi - zlo]])
        origin = np.array([xlo, ylo, zlo])
    else:
        H = np.diag(b[:, 1] - b[:, 0])
        origin = b[:, 0].copy()
    lengths = np.diag(H)[:dim]
    if np.any(lengths <= 0):
        k = int(np.flatnonzero(lengths <= 0)[0])
        raise ReadError(
            f"{path}, line {first_line + 1 + k}: box length {float(lengths[k])!r} along "
            f"{'xyz'[k]} is not positive"
        )
    if dim == 2:
        if triclinic and (xz != 0 or yz != 0):
            raise ReadError(f"{path}, line {first_line}: a 2D box cannot tilt out of plane")
        return H[:2, :2], origin[:2]
    return H, origin


def _wrap(
    pos: NDArray[np.float64],
    H: NDArray[np.float64],
    contacts: NDArray[np.int64] | None,
    shifts: NDArray[np.int64] | None,
) -> tuple[NDArray[np.float64], NDArray[np.int64] | None]:
    """Centres wrapped into the cell, and the contact shifts that keep every branch vector."""
    frac = np.linalg.solve(H, pos.T).T
    w = np.floor(frac)
    frac = frac - w
    frac[frac >= 1.0] = 0.0
    if contacts is not None and shifts is not None and len(contacts):
        wi = w.astype(np.int64)
        shifts = shifts + wi[contacts[:, 1]] - wi[contacts[:, 0]]
    return frac @ H.T, shifts


# PLR0913: waived: the reader options as keywords
def _packing(  # noqa: PLR0913
    path: Path,
    pos: NDArray[np.float64],
    radii: NDArray[np.float64],
    H: NDArray[np.float64],
    contacts_path: str | os.PathLike[str] | None,
    gap_tolerance: float | None,
    length_unit: str,
    attrs: dict[str, Any],
    line_of: Any,
) -> Packing:
    """The packing of read particles: contacts from geometry or from a contacts CSV."""
    bad = ~(radii > 0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise ReadError(f"{path}, line {line_of(k)}: radius {float(radii[k])!r} must be positive")
    dim = pos.shape[1]
    frac = np.linalg.solve(H, pos.T).T
    far = ~(np.abs(frac - 0.5) <= 1000)
    if far.any():
        k = int(np.flatnonzero(far.any(axis=1))[0])
        raise ReadError(
            f"{path}, line {line_of(k)}: centre {pos[k].tolist()} is more than 1000 cell "
            "lengths outside the box (wrong box or unit?)"
        )
    meta = {"source_particles": str(path), **attrs}
    if contacts_path is None:
        tol = GEOMETRY_GAP_TOLERANCE if gap_tolerance is None else float(gap_tolerance)
        pos, _ = _wrap(pos, H, None, None)
        con, shifts = find_contacts(pos, radii, H, tol)
        if len(con):  # every overlap is a contact: the packing's tolerance covers them all
            a, b = con[:, 0], con[:, 1]
            dist = np.linalg.norm(pos[b] + shifts @ H.T - pos[a], axis=1)
            rel = np.abs(dist / (radii[a] + radii[b]) - 1.0)
            tol = max(tol, float(rel.max()) * (1.0 + 1e-9))
        source = path
        meta["contacts_from"] = "geometry"
    else:
        tol = DEFAULT_GAP_TOLERANCE if gap_tolerance is None else float(gap_tolerance)
        cpath = Path(contacts_path)
        con, shifts = read_contact_table(cpath, dim, len(radii), f"packing {path}")
        pos, wrapped = _wrap(pos, H, con, shifts)
        shifts = shifts if wrapped is None else wrapped
        source = cpath
        meta["source_contacts"] = str(cpath)
    try:
        return Packing(pos, radii, H, con, shifts, gap_tolerance=tol, length_unit=length_unit,
                       attrs=meta)  # fmt: skip
    except PackingError as exc:
        raise ReadError(f"{source}: {exc}") from None


# C901, PLR0915: waived: the dump sections parsed in file order, each with its checks
def read_lammps_dump(  # noqa: C901, PLR0915
    path: str | os.PathLike[str],
    contacts_path: str | os.PathLike[str] | None = None,
    *,
    dim: int = 3,
    snapshot: int = -1,
    gap_tolerance: float | None = None,
    length_unit: str = "mm",
) -> Packing:
    """A packing from a LAMMPS/LIGGGHTS text dump (``dump custom``) of spheres or disks.

    Parameters
    ----------
    path : path
        The dump file (see the module docstring for the format).
    contacts_path : path, optional
        Contacts CSV (``i,j,shift_x,shift_y[,shift_z]``; ``i``, ``j`` 0-based rows in ``id``
        order). Without it the contacts are the pairs with a gap of at most
        ``gap_tolerance * (R_a + R_b)``: the overlapping (and touching) pairs by default.
    dim : {2, 3}
        3: spheres; 2: disks (LAMMPS ``dimension 2``), ``x, y`` kept.
    snapshot : int
        Which snapshot of a multi-snapshot dump (Python index; default the last).
    gap_tolerance : float, optional
        As in :func:`granmod.io.read_csv_packing` (default 1e-6 from the geometry, 0.25
        with a contacts file).
    length_unit : str
        Unit of the lengths in the file.

    Returns
    -------
    Packing
        Attributes ``source_particles``, ``source_format`` ("lammps-dump"), ``timestep``,
        ``box_origin`` and ``contacts_from``/``source_contacts``.

    Raises
    ------
    ReadError
        A malformed or unsupported dump: no ``ATOMS`` section, no radius or diameter column,
        a non-periodic boundary, a bad number; the message names the file, the line and the
        value.
    """
    if isinstance(dim, bool) or dim not in (2, 3):
        raise ReadError(f"dim must be 2 or 3, got {dim!r}")
    p = Path(path)
    lines = _read_lines(p, "LAMMPS dump")
    starts = [k for k, line in enumerate(lines) if line.strip() == "ITEM: TIMESTEP"]
    if not starts:
        first = lines[0] if lines else ""
        raise ReadError(f"{p}, line 1: {first!r} is not 'ITEM: TIMESTEP' (not a LAMMPS text dump)")
    if starts[0] != 0 and any(line.strip() for line in lines[: starts[0]]):
        raise ReadError(f"{p}, line 1: {lines[0]!r} before the first 'ITEM: TIMESTEP'")
    try:
        begin = starts[snapshot]
    except (IndexError, TypeError):
        raise ReadError(f"{p}: snapshot {snapshot!r} of {len(starts)} snapshot(s)") from None
    end = next((s for s in starts if s > begin), len(lines))
    sections: dict[str, int] = {}
    # walk the snapshot: every line is an 'ITEM:' line or the content of the last one
    content = {"TIMESTEP": 1, "NUMBER": 1, "BOX": 3}
    k, n_atoms = begin, None
    while k < end:
        line = lines[k]
        if not line.startswith("ITEM:"):
            raise ReadError(f"{p}, line {k + 1}: expected an 'ITEM:' line, got {line!r}")
        key = line.split()[1] if len(line.split()) > 1 else ""
        if key in sections:
            raise ReadError(f"{p}, line {k + 1}: a second {line.strip()!r} in one snapshot")
        sections[key] = k
        if key == "NUMBER" and k + 1 < end:
            n_atoms = _int(p, k + 2, lines[k + 1].strip(), "number of atoms")
        if key == "ATOMS" and n_atoms is not None:
            size = n_atoms
        elif key in content:
            size = content[key]
        else:  # an item granmod does not use (UNITS, TIME, ...): up to the next item
            size = next((j for j in range(k + 1, end) if lines[j].startswith("ITEM:")), end)
            size -= k + 1
        k += 1 + max(size, 0)
    for need in ("TIMESTEP", "NUMBER", "BOX", "ATOMS"):
        if need not in sections:
            label = {"NUMBER": "NUMBER OF ATOMS", "BOX": "BOX BOUNDS"}.get(need, need)
            raise ReadError(f"{p}, line {begin + 1}: snapshot without 'ITEM: {label}'")
    k_ts = sections["TIMESTEP"] + 1
    timestep = _int(p, k_ts + 1, lines[k_ts].strip() if k_ts < end else "", "timestep")
    k_n = sections["NUMBER"] + 1
    n = _int(p, k_n + 1, lines[k_n].strip() if k_n < end else "", "number of atoms")
    if n <= 0:
        raise ReadError(f"{p}, line {k_n + 1}: number of atoms {n} must be positive")
    k_box = sections["BOX"]
    H, origin = _lammps_cell(p, lines[k_box], lines[k_box + 1 : k_box + 4], k_box + 1, dim)
    k_at = sections["ATOMS"]
    names = tuple(lines[k_at].split()[2:])
    if len(set(names)) != len(names):
        raise ReadError(f"{p}, line {k_at + 1}: repeated column in {lines[k_at]!r}")
    pos_cols, scaled = next(
        ((c, s) for c, s in _POSITION_COLUMNS if all(x in names for x in c[:dim])), (None, False)
    )
    if pos_cols is None:
        raise ReadError(
            f"{p}, line {k_at + 1}: no position columns (x y z, xu yu zu, xs ys zs) in "
            f"{lines[k_at]!r}"
        )
    size_col = "radius" if "radius" in names else "diameter" if "diameter" in names else None
    if size_col is None:
        raise ReadError(
            f"{p}, line {k_at + 1}: no 'radius' or 'diameter' column in {lines[k_at]!r}"
        )
    data = _rows(p, lines[:end], k_at + 1, n, len(names), names)
    order = np.arange(n)
    if "id" in names:
        ids = data[:, names.index("id")]
        order = np.argsort(ids, kind="stable")
        dup = np.flatnonzero(np.diff(ids[order]) == 0)
        if dup.size:
            k = int(order[dup[0] + 1])
            raise ReadError(f"{p}, line {k_at + 2 + k}: atom id {ids[k]:g} appears twice")
    cols = [names.index(c) for c in pos_cols[:dim]]
    pos = data[order][:, cols]
    if dim == 2 and len(pos_cols) == 3 and pos_cols[2] in names:
        z = data[:, names.index(pos_cols[2])]
        off = np.flatnonzero(z != z[0])
        if off.size:
            k = int(off[0])
            raise ReadError(
                f"{p}, line {k_at + 2 + k}: z = {float(z[k])!r} differs from "
                f"{float(z[0])!r}: not a 2D dump"
            )
    if scaled:
        pos = pos @ H.T
    else:
        pos = pos - origin
    radii = data[order, names.index(size_col)] * (0.5 if size_col == "diameter" else 1.0)
    attrs = {
        "source_format": "lammps-dump",
        "timestep": timestep,
        "box_origin": origin.tolist(),
        "size_column": size_col,
    }
    return _packing(p, pos, radii, H, contacts_path, gap_tolerance, length_unit, attrs,
                    lambda k: k_at + 2 + int(order[k]))  # fmt: skip


def read_yade_text(
    path: str | os.PathLike[str],
    contacts_path: str | os.PathLike[str] | None = None,
    *,
    cell: ArrayLike,
    origin: ArrayLike | None = None,
    gap_tolerance: float | None = None,
    length_unit: str = "mm",
) -> Packing:
    """A packing from YADE's text export (``yade.export.text`` / ``textExt``) of spheres.

    Parameters
    ----------
    path : path
        The file: ``#format x_y_z_r`` (or ``x_y_z_r_matId``, ``id_x_y_z_r_matId``), ``#``
        comment lines, then one sphere per line (whitespace-separated).
    contacts_path : path, optional
        Contacts CSV (0-based rows of the file; with ``id``, in ``id`` order).
    cell : (3,) or (3, 3) array_like
        The periodic cell (``O.cell.hSize``; lengths or the matrix, lattice vectors as
        columns): YADE does not write it to this file.
    origin : (3,) array_like, optional
        Corner of the cell (default the origin, as in YADE's periodic cell).
    gap_tolerance : float, optional
        As in :func:`read_lammps_dump`.
    length_unit : str
        Unit of the lengths (YADE works in SI: m).

    Raises
    ------
    ReadError
        A malformed file, naming the file, the line and the value.
    """
    p = Path(path)
    lines = _read_lines(p, "YADE text")
    if not lines or not lines[0].startswith("#format"):
        first = lines[0] if lines else ""
        raise ReadError(
            f"{p}, line 1: {first!r} is not a YADE '#format ...' line "
            f"(one of {', '.join(YADE_FORMATS)})"
        )
    fmt = lines[0][len("#format") :].strip()
    if fmt not in YADE_FORMATS:
        raise ReadError(f"{p}, line 1: format {fmt!r} is not one of {', '.join(YADE_FORMATS)}")
    names = YADE_FORMATS[fmt]
    start = 1
    while start < len(lines) and lines[start].startswith("#"):
        start += 1
    n = len(lines) - start
    if n == 0:
        raise ReadError(f"{p}: no sphere rows after the header")
    data = _rows(p, lines, start, n, len(names), names)
    H = _cell_matrix(cell, 3, p)
    o = np.zeros(3) if origin is None else np.asarray(origin, dtype=float).reshape(3)
    order = np.arange(n)
    if "id" in names:
        order = np.argsort(data[:, 0], kind="stable")
    pos = data[order][:, [names.index(c) for c in "xyz"]] - o
    radii = data[order, names.index("r")]
    attrs = {"source_format": f"yade-text {fmt}", "box_origin": o.tolist()}
    return _packing(p, pos, radii, H, contacts_path, gap_tolerance, length_unit, attrs,
                    lambda k: start + 1 + int(order[k]))  # fmt: skip
