"""Files: packings in netCDF and CSV, result datasets in netCDF.

This module is the one place where the netCDF layout of a *packing* file is decided (its
dimension names, variable names, units and encoding); the layout of a *result* dataset is
decided in :mod:`granmod.results`, and written here by :func:`write_result`.

Every writer is atomic: it writes a temporary file in the target directory and renames it
over the target (:func:`os.replace`) only once everything is written, so that an error never
leaves a partial file and never touches an existing one. Every reader checks what it reads
and raises :class:`~granmod.errors.ReadError` naming the file, the line or variable, and the
offending value; a reader never returns a packing other than the one the file describes.

Packing netCDF layout (``granmod_file = "packing"``, ``granmod_format_version = 1``)
--------------------------------------------------------------------------------------
Dimensions ``particle`` (N), ``contact`` (M), ``axis`` (d; coordinate ``x, y[, z]``) and
``lattice_vector`` (d; coordinate ``a, b[, c]``).

============  ==========================  =============================================
variable      dims                        meaning
============  ==========================  =============================================
position      (particle, axis)            particle centre (length unit)
radius        (particle,)                 particle radius (length unit)
cell          (axis, lattice_vector)      cell matrix H, lattice vectors as columns
particle_a    (contact,)                  first particle of the bonded contact
particle_b    (contact,)                  second particle of the bonded contact
shift         (contact, lattice_vector)   integer image shift s of particle_b
============  ==========================  =============================================

The branch vector of a contact is ``l = x_b + H s - x_a``. Global attributes:
``gap_tolerance``, ``length_unit``, ``granmod_version`` (of the writer), ``packing_attrs``
(the packing's free metadata, e.g. the generator parameters and seed, as a JSON string),
informational ``dim``, ``n_particles``, ``n_contacts``, ``void_ratio``, ``coordination``,
and ``content_sha256``, a checksum of the packing's content verified on read (files made
elsewhere may omit it).

CSV layout
----------
A particles file with the header ``x,y,radius`` (2D) or ``x,y,z,radius`` (3D), one particle
per line; an optional contacts file with the header ``i,j,shift_x,shift_y`` (2D) or
``i,j,shift_x,shift_y,shift_z`` (3D): ``i`` and ``j`` are 0-based data rows of the particles
file and the branch vector from ``i`` to ``j`` is ``x_j - x_i + shift * L`` (orthogonal box of
lengths ``L``). The cell is not part of the CSV files; it is given on import.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import signal
import stat
import tempfile
import threading
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
from numpy.typing import ArrayLike, NDArray

from .contacts import find_contacts, unbonded_overlaps
from .errors import GranmodError, GranmodWarning, PackingError, ReadError
from .packing import DEFAULT_GAP_TOLERANCE, Packing

#: Format marker and version of packing files written by this module.
PACKING_FORMAT = "packing"
PACKING_FORMAT_VERSION = 1
#: Format marker of result files written by :func:`write_result`.
RESULT_FORMAT = "result"

#: Dimension names of a packing file (fixed here, once).
PARTICLE_DIM = "particle"
CONTACT_DIM = "contact"
AXIS_DIM = "axis"
LATTICE_DIM = "lattice_vector"
AXIS_NAMES = ("x", "y", "z")
LATTICE_NAMES = ("a", "b", "c")

#: Gap tolerance (relative to R_a + R_b) used to find contacts from the geometry of a CSV
#: import when none is given: touching pairs, up to the round-off of a text export.
GEOMETRY_GAP_TOLERANCE = 1e-6

#: Compression of result datasets (the one encoding decision for results).
RESULT_COMPRESSION = {"zlib": True, "complevel": 4, "shuffle": True}

_PACKING_VARIABLES: dict[str, tuple[tuple[str, ...], str, str]] = {
    # name -> (dims, long_name, kind) with kind "float" (length unit), "cell", "int"
    "position": ((PARTICLE_DIM, AXIS_DIM), "particle centre", "float"),
    "radius": ((PARTICLE_DIM,), "particle radius", "float"),
    "cell": ((AXIS_DIM, LATTICE_DIM), "cell matrix H (lattice vectors as columns)", "float"),
    "particle_a": ((CONTACT_DIM,), "first particle of the bonded contact", "int"),
    "particle_b": ((CONTACT_DIM,), "second particle of the bonded contact", "int"),
    "shift": (
        (CONTACT_DIM, LATTICE_DIM),
        "integer image shift s of particle_b: branch vector l = x_b + H s - x_a",
        "int",
    ),
}


class WriteError(GranmodError, OSError):
    """A file cannot be written (missing directory, permissions, unsupported content)."""


# --------------------------------------------------------------------------- output paths
def check_output_path(
    path: str | os.PathLike[str],
    *,
    inputs: tuple[str | os.PathLike[str] | None, ...] = (),
    what: str = "output",
) -> Path:
    """Refuse an output path that cannot or must not be written, before any work is done.

    Parameters
    ----------
    path : path
        The file to write.
    inputs : tuple of path
        Files the command reads: the output must not be one of them (``None`` entries are
        skipped).
    what : str
        Name of the option in the messages (``-o``, ``--particles``, ...).

    Returns
    -------
    Path

    Raises
    ------
    WriteError
        When ``path`` names an input file, exists and is not a regular file (a directory, a
        device such as ``/dev/null``, a FIFO or a socket), or lies in a directory that does
        not exist or cannot be written.

    Examples
    --------
    >>> check_output_path("/no/such/dir/p.nc")
    Traceback (most recent call last):
    ...
    granmod.io.WriteError: output /no/such/dir/p.nc: the directory /no/such/dir does not exist
    """
    target = Path(path)
    for source in inputs:
        if source is None:
            continue
        src = Path(source)
        same = src.exists() and target.exists() and os.path.samefile(src, target)
        if same or target.resolve() == src.resolve():
            raise WriteError(f"{what} {target}: it is the input file {src}; choose another path")
    if target.exists() or target.is_symlink():
        try:
            mode = target.stat().st_mode
        except OSError as exc:
            raise WriteError(f"{what} {target}: {exc.strerror or exc}") from None
        if not stat.S_ISREG(mode):
            kind = (
                "a directory" if stat.S_ISDIR(mode)
                else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
                else "a FIFO" if stat.S_ISFIFO(mode)
                else "a socket" if stat.S_ISSOCK(mode)
                else "not a regular file"
            )  # fmt: skip
            raise WriteError(
                f"{what} {target}: it is {kind}; granmod writes only regular files (a new "
                "file, or one it replaces)"
            )
    parent = target.parent
    if not parent.is_dir():
        raise WriteError(f"{what} {target}: the directory {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise WriteError(f"{what} {target}: the directory {parent} is not writable")
    return target


@contextlib.contextmanager
def deferred_interrupt() -> Iterator[None]:
    """Hold back Ctrl-C (SIGINT) while the block runs, then raise it.

    A KeyboardInterrupt raised inside the netCDF library (xarray's ``to_netcdf`` holds
    locks) can leave the process hung; inside this block the interrupt is recorded and
    raised as :class:`KeyboardInterrupt` when the block ends, so that :func:`atomic_write`
    removes its temporary file and leaves the target untouched. Outside the main thread (no
    signal handler can be set there) the block runs unchanged.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []

    def hold(signum: int, frame: Any) -> None:
        caught.append(signum)

    previous = signal.signal(signal.SIGINT, hold)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


# --------------------------------------------------------------------------- atomic writes
def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()


@contextlib.contextmanager
def atomic_write(*paths: str | os.PathLike[str]) -> Iterator[list[Path]]:
    """Temporary paths that replace ``paths`` only if the block completes.

    Each temporary file is created in the directory of its target, so that the final
    :func:`os.replace` is an atomic rename. On any error every temporary file is removed and
    the targets are left untouched.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> target = pathlib.Path(tempfile.mkdtemp()) / "out.txt"
    >>> with atomic_write(target) as (tmp,):
    ...     _ = tmp.write_text("done")
    >>> target.read_text()
    'done'
    """
    targets = [Path(p) for p in paths]
    temps: list[Path] = []
    try:
        for target in targets:
            if target.is_dir():
                raise WriteError(f"cannot write {target}: it is a directory")
            if target.exists() and not target.is_file():
                # os.replace would put a regular file in place of a device or FIFO
                raise WriteError(f"cannot write {target}: it is not a regular file")
            try:
                fd, name = tempfile.mkstemp(
                    dir=target.parent, prefix=f".{target.name}.", suffix=".tmp"
                )
            except OSError as exc:
                raise WriteError(f"cannot write {target}: {exc.strerror or exc}") from None
            os.close(fd)
            temps.append(Path(name))
        yield list(temps)
        mode = 0o666 & ~_UMASK
        for tmp, target in zip(temps, targets, strict=True):
            os.chmod(tmp, mode)
            os.replace(tmp, target)
    finally:
        for tmp in temps:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)


def remove_stale_temporaries(path: str | os.PathLike[str]) -> None:
    """Remove the temporary files an interrupted :func:`atomic_write` of ``path`` left.

    A process killed outright (SIGKILL, a node lost) between the temporary file's creation
    and its rename leaves ``.<name>.<random>.tmp`` beside the target; the next writer of
    the target calls this first.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> target = pathlib.Path(tempfile.mkdtemp()) / "out.txt"
    >>> _ = (target.parent / ".out.txt.k1ll3d.tmp").write_text("half")
    >>> remove_stale_temporaries(target)
    >>> sorted(p.name for p in target.parent.iterdir())
    []
    """
    target = Path(path)
    for stale in target.parent.glob(f".{target.name}.*.tmp"):
        stale.unlink(missing_ok=True)


# --------------------------------------------------------------------------- attributes
def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _to_json(value: Any, what: str) -> str:
    try:
        return json.dumps(value, default=_json_default, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise WriteError(f"{what} cannot be stored as JSON: {exc}") from None


def _netcdf_attrs(attrs: dict[str, Any], what: str) -> dict[str, Any]:
    """Attributes netCDF can store: numbers and strings as is, the rest as JSON strings."""
    out: dict[str, Any] = {}
    for key, value in attrs.items():
        if isinstance(value, (bool, np.bool_)):
            out[str(key)] = int(value)
        elif isinstance(value, (str, int, float, np.integer, np.floating)):
            out[str(key)] = value
        else:
            out[str(key)] = _to_json(value, f"{what} attribute {key!r}")
    return out


# --------------------------------------------------------------------------- packing netCDF
#: What the content hash covers, in order: variable name and storage dtype.
_HASHED = (
    ("position", "<f8"),
    ("radius", "<f8"),
    ("cell", "<f8"),
    ("particle_a", "<i8"),
    ("particle_b", "<i8"),
    ("shift", "<i8"),
)


def _content_hash(
    arrays: Sequence[NDArray[Any]], gap_tolerance: float, length_unit: str, attrs_json: str
) -> str:
    """SHA-256 of the packing arrays (in the order of ``_HASHED``) and its scalar fields."""
    if len(arrays) != len(_HASHED):
        raise ValueError(f"{len(_HASHED)} arrays expected, got {len(arrays)}")
    h = hashlib.sha256()
    for (name, dtype), arr in zip(_HASHED, arrays, strict=True):
        a = np.ascontiguousarray(arr, dtype=dtype)
        h.update(f"{name}{a.shape}".encode())
        h.update(a.tobytes())
    h.update(json.dumps([float(gap_tolerance), str(length_unit), attrs_json]).encode())
    return h.hexdigest()


def packing_to_dataset(packing: Packing) -> xr.Dataset:
    """The packing as an :class:`xarray.Dataset` in the layout of a packing file."""
    from . import __version__

    d = packing.dim
    unit = packing.length_unit
    attrs_json = _to_json(packing.attrs, "packing.attrs")
    data = {
        "position": packing.positions,
        "radius": packing.radii,
        "cell": packing.cell,
        "particle_a": packing.contacts[:, 0],
        "particle_b": packing.contacts[:, 1],
        "shift": packing.shifts,
    }
    ds = xr.Dataset(coords={AXIS_DIM: list(AXIS_NAMES[:d]), LATTICE_DIM: list(LATTICE_NAMES[:d])})
    ds[AXIS_DIM].attrs["long_name"] = "Cartesian axis"
    ds[LATTICE_DIM].attrs["long_name"] = "lattice vector (column of the cell matrix)"
    for name, (dims, long_name, kind) in _PACKING_VARIABLES.items():
        dtype = np.int64 if kind == "int" else np.float64
        ds[name] = xr.DataArray(
            np.asarray(data[name], dtype=dtype),
            dims=dims,
            attrs={"long_name": long_name, "units": unit if kind != "int" else "1"},
        )
    ds.attrs = {
        "title": "granmod periodic packing",
        "granmod_file": PACKING_FORMAT,
        "granmod_format_version": PACKING_FORMAT_VERSION,
        "granmod_version": __version__,
        "dim": d,
        "n_particles": packing.n_particles,
        "n_contacts": packing.n_contacts,
        "void_ratio": packing.void_ratio,
        "coordination": packing.coordination,
        "gap_tolerance": packing.gap_tolerance,
        "length_unit": unit,
        "packing_attrs": attrs_json,
        "content_sha256": _content_hash(
            [np.asarray(data[name]) for name in _PACKING_VARIABLES],
            packing.gap_tolerance,
            unit,
            attrs_json,
        ),
    }
    return ds


def write_packing(packing: Packing, path: str | os.PathLike[str]) -> Path:
    """Write ``packing`` to a netCDF file (atomically); returns the path.

    The file holds the exact float64 positions, radii and cell matrix, the contact edge list
    with its image shifts, the gap tolerance, the length unit and the free metadata
    ``packing.attrs`` (as JSON: tuples come back as lists, numpy arrays as lists).

    Examples
    --------
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "p.nc"
    >>> p = Packing([[0.5, 0.5]], [0.5], [1.0, 1.0], contacts=[[0, 0], [0, 0]],
    ...             shifts=[[1, 0], [0, 1]])
    >>> read_packing(write_packing(p, path)).coordination
    4.0
    """
    ds = packing_to_dataset(packing)
    path = Path(path)
    with atomic_write(path) as (tmp,), deferred_interrupt():
        encoding = {name: {"_FillValue": None} for name in _PACKING_VARIABLES}
        ds.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=encoding)
    return path


def _netcdf4_backend() -> type:
    """Xarray's netCDF4 backend entry point class."""
    from xarray.backends import NetCDF4BackendEntrypoint

    return NetCDF4BackendEntrypoint


def _open_netcdf(path: Path) -> xr.Dataset:
    """Open, load fully and close a netCDF file; any failure is a ReadError."""
    if not path.exists():
        raise ReadError(f"{path}: no such file")
    if path.is_dir():
        raise ReadError(f"{path}: is a directory, not a netCDF file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # the backend class, not its name: a name makes xarray scan every installed
            # package's entry points for backends first (about as long as the read here)
            with xr.open_dataset(path, engine=_netcdf4_backend(), decode_times=False) as ds:
                return ds.load()
    except Exception as exc:  # the netCDF/HDF5 stack raises many types on a corrupt file
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise ReadError(f"{path}: not a readable netCDF file ({msg[:200]})") from None


# C901: one reader of an attribute with one error per malformed kind
def _attr(ds: xr.Dataset, path: Path, name: str, kind: type, default: Any = None) -> Any:  # noqa: C901
    if name not in ds.attrs:
        if default is not None:
            return default
        raise ReadError(f"{path}: global attribute {name!r} is missing")
    value = ds.attrs[name]
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(()).item()
    if isinstance(value, np.generic):
        value = value.item()
    if kind is str:
        if isinstance(value, bytes):
            try:
                value = value.decode()
            except UnicodeDecodeError:
                raise ReadError(f"{path}: global attribute {name!r} is not text") from None
        if not isinstance(value, str):
            raise ReadError(f"{path}: global attribute {name!r} must be text, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ReadError(f"{path}: global attribute {name!r} must be an integer, got {value!r}")
        return int(value)
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ReadError(f"{path}: global attribute {name!r} must be a number, got {value!r}")
        return float(value)
    raise TypeError(kind)  # pragma: no cover


def _variable(ds: xr.Dataset, path: Path, name: str) -> NDArray[Any]:
    dims, _, kind = _PACKING_VARIABLES[name]
    if name not in ds.variables:
        raise ReadError(f"{path}: variable {name!r} is missing")
    var = ds.variables[name]
    if tuple(var.dims) != dims:
        raise ReadError(f"{path}: variable {name!r} has dims {tuple(var.dims)}, expected {dims}")
    arr = np.asarray(var.values)
    if kind == "int":
        if arr.dtype.kind not in "iu":
            raise ReadError(f"{path}: variable {name!r} must hold integers, got dtype {arr.dtype}")
        return arr.astype(np.int64)
    if arr.dtype.kind not in "fiu":
        raise ReadError(f"{path}: variable {name!r} must be numeric, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        where = tuple(np.argwhere(bad)[0].tolist())
        raise ReadError(
            f"{path}: variable {name!r} has a non-finite value {arr[where]} at index {where}"
        )
    return arr


# C901: one error per malformed field of the file
def read_packing(path: str | os.PathLike[str]) -> Packing:  # noqa: C901
    """Read a packing written by :func:`write_packing` (or following its layout).

    Raises
    ------
    ReadError
        The file is missing, not netCDF, not a granmod packing, of a newer format version,
        lacks a variable or attribute, has wrong dims or shapes, fails the checksum, or
        describes an invalid packing (the message names the file and what is wrong).
    """
    path = Path(path)
    ds = _open_netcdf(path)
    marker = ds.attrs.get("granmod_file")
    if isinstance(marker, bytes):
        marker = marker.decode(errors="replace")
    if marker != PACKING_FORMAT:
        what = "no granmod_file attribute" if marker is None else f"granmod_file = {marker!r}"
        raise ReadError(f"{path}: not a granmod packing file ({what}, expected 'packing')")
    version = _attr(ds, path, "granmod_format_version", int)
    if version < 1 or version > PACKING_FORMAT_VERSION:
        raise ReadError(
            f"{path}: packing format version {version} is not supported "
            f"(this granmod reads version {PACKING_FORMAT_VERSION})"
        )
    arrays = {name: _variable(ds, path, name) for name in _PACKING_VARIABLES}
    pos, radii, cell = arrays["position"], arrays["radius"], arrays["cell"]
    d = pos.shape[1]
    if d not in (2, 3):
        raise ReadError(f"{path}: dimension {AXIS_DIM!r} has length {d}, expected 2 or 3")
    if cell.shape != (d, d):
        raise ReadError(f"{path}: variable 'cell' has shape {cell.shape}, expected {(d, d)}")
    m = arrays["particle_a"].shape[0]
    if arrays["shift"].shape != (m, d):
        raise ReadError(
            f"{path}: variable 'shift' has shape {arrays['shift'].shape}, expected {(m, d)}"
        )
    tol = _attr(ds, path, "gap_tolerance", float)
    unit = _attr(ds, path, "length_unit", str)
    attrs_json = _attr(ds, path, "packing_attrs", str, default="{}")
    try:
        attrs = json.loads(attrs_json)
    except ValueError as exc:
        raise ReadError(f"{path}: global attribute 'packing_attrs' is not JSON ({exc})") from None
    if not isinstance(attrs, dict):
        raise ReadError(f"{path}: global attribute 'packing_attrs' must be a JSON object")
    if "content_sha256" in ds.attrs:
        expected = _attr(ds, path, "content_sha256", str)
        found = _content_hash(list(arrays.values()), tol, unit, attrs_json)
        if found != expected:
            raise ReadError(
                f"{path}: content checksum mismatch (content_sha256 {expected[:16]}..., "
                f"computed {found[:16]}...): the file is corrupt or was edited outside granmod"
            )
    if np.linalg.det(cell) <= 0:
        raise ReadError(f"{path}: cell matrix {cell.tolist()} must have a positive determinant")
    _check_centres(pos, cell, lambda k: f"{path}: variable 'position', particle {k}")
    contacts = np.stack([arrays["particle_a"], arrays["particle_b"]], axis=1)
    try:
        return Packing(
            positions=pos,
            radii=radii,
            cell=cell,
            contacts=contacts,
            shifts=arrays["shift"],
            gap_tolerance=tol,
            length_unit=unit,
            attrs=attrs,
        )
    except PackingError as exc:
        raise ReadError(f"{path}: {exc}") from None


# --------------------------------------------------------------------------- CSV
_FLOAT = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"
_INT = r"[+-]?\d+"
_FLOAT_RE = re.compile(_FLOAT, re.ASCII)
_INT_RE = re.compile(_INT, re.ASCII)

PARTICLE_HEADERS = {2: ("x", "y", "radius"), 3: ("x", "y", "z", "radius")}
CONTACT_HEADERS = {
    2: ("i", "j", "shift_x", "shift_y"),
    3: ("i", "j", "shift_x", "shift_y", "shift_z"),
}


def _read_lines(path: Path, what: str) -> list[str]:
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ReadError(f"{path}: no such {what} file") from None
    except IsADirectoryError:
        raise ReadError(f"{path}: is a directory, not a {what} file") from None
    except OSError as exc:
        raise ReadError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ReadError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    lines = [line.rstrip("\r") for line in text.split("\n")]
    while lines and not lines[-1].strip():
        lines.pop()
    return lines


def _parse_table(
    path: Path, headers: dict[int, tuple[str, ...]], what: str, integer: bool
) -> tuple[int, NDArray[Any]]:
    """Parse a CSV table with one of ``headers`` (by dimension); returns (dim, values)."""
    lines = _read_lines(path, what)
    expected = " or ".join(",".join(h) for h in headers.values())
    if not lines:
        raise ReadError(f"{path}: empty {what} file, expected the header {expected}")
    names = tuple(c.strip() for c in lines[0].split(","))
    dims = [d for d, h in headers.items() if h == names]
    if not dims:
        raise ReadError(f"{path}, line 1: header {lines[0]!r} is not {expected}")
    dim = dims[0]
    ncol = len(names)
    rows = lines[1:]
    number = _INT if integer else _FLOAT
    row_re = re.compile(r"\s*" + r"\s*,\s*".join([number] * ncol) + r"\s*", re.ASCII)
    bad = [k for k, line in enumerate(rows) if row_re.fullmatch(line) is None]
    if bad:
        _diagnose_row(path, rows[bad[0]], bad[0], names, integer)
    if not rows:
        return dim, np.zeros((0, ncol), np.int64 if integer else np.float64)
    cells = np.array([line.split(",") for line in rows])
    try:
        values = cells.astype(np.int64 if integer else np.float64)
    except OverflowError:
        flat = np.char.strip(cells)
        k, c = next(
            (k, c)
            for k in range(flat.shape[0])
            for c in range(ncol)
            if abs(int(flat[k, c])) >= 2**63
        )
        raise ReadError(
            f"{path}, line {k + 2}, column {names[c]!r}: integer {flat[k, c]!r} is too large"
        ) from None
    if not integer:
        bad_v = ~np.isfinite(values)  # overflow of a huge exponent, e.g. 1e999
        if bad_v.any():
            k, c = np.argwhere(bad_v)[0]
            raise ReadError(
                f"{path}, line {k + 2}, column {names[c]!r}: {cells[k, c].strip()!r} "
                "is not a finite number"
            )
    return dim, values


def _diagnose_row(path: Path, line: str, k: int, names: tuple[str, ...], integer: bool) -> None:
    """Raise the ReadError describing why data row ``k`` does not parse."""
    where = f"{path}, line {k + 2}"
    if not line.strip():
        raise ReadError(f"{where}: empty line inside the table")
    fields = line.split(",")
    if len(fields) != len(names):
        raise ReadError(
            f"{where}: {len(fields)} field(s), expected {len(names)} ({','.join(names)})"
        )
    pattern = _INT_RE if integer else _FLOAT_RE
    for name, value in zip(names, fields, strict=True):
        v = value.strip()
        if pattern.fullmatch(v) is None:
            if not integer and _is_non_finite(v):
                raise ReadError(f"{where}, column {name!r}: {v!r} is not a finite number")
            kind = "an integer" if integer else "a number"
            raise ReadError(f"{where}, column {name!r}: {v!r} is not {kind}")
    raise ReadError(f"{where}: cannot parse {line!r}")  # pragma: no cover


def _is_non_finite(text: str) -> bool:
    try:
        return not np.isfinite(float(text))
    except ValueError:
        return False


#: Centres farther than this many cell lengths outside the cell are refused on read: they
#: point to a wrong cell or unit, and wrapping them would lose their precision.
MAX_CELL_OFFSET = 1000


def _check_centres(
    pos: NDArray[np.float64], H: NDArray[np.float64], where: Callable[[int], str]
) -> None:
    """ReadError if a centre lies more than MAX_CELL_OFFSET cell lengths outside the cell."""
    with np.errstate(all="ignore"):
        frac = np.linalg.solve(H, pos.T).T
    far = ~(np.abs(frac - 0.5) <= MAX_CELL_OFFSET)
    if far.any():
        k = int(np.flatnonzero(far.any(axis=1))[0])
        shown = np.diag(H).tolist() if np.all(H == np.diag(np.diag(H))) else H.tolist()
        raise ReadError(
            f"{where(k)}: centre {pos[k].tolist()} is more than {MAX_CELL_OFFSET} cell lengths "
            f"outside the cell {shown} (wrong cell or unit?)"
        )


def _cell_matrix(cell: ArrayLike, dim: int, path: Path) -> NDArray[np.float64]:
    try:
        H = np.array(cell, dtype=float)
    except (TypeError, ValueError):
        raise PackingError(f"cell must be numbers, got {cell!r}") from None
    if H.ndim == 1 and H.shape != (dim,):
        raise PackingError(
            f"cell has {H.shape[0]} length(s) but {path} holds {dim}D particles "
            f"(give {dim} lengths)"
        )
    if H.ndim == 2 and H.shape != (dim, dim):
        raise PackingError(f"cell matrix has shape {H.shape}, expected {(dim, dim)}")
    if H.ndim not in (1, 2):
        raise PackingError(f"cell must be {dim} lengths or a {dim}x{dim} matrix")
    if not np.all(np.isfinite(H)):
        raise PackingError(f"cell must be finite, got {H.tolist()}")
    if H.ndim == 1:
        if np.any(H <= 0):
            raise PackingError(f"cell lengths must be positive, got {H.tolist()}")
        H = np.diag(H)
    return H


def read_csv_packing(
    particles_path: str | os.PathLike[str],
    contacts_path: str | os.PathLike[str] | None = None,
    *,
    cell: ArrayLike,
    gap_tolerance: float | None = None,
    length_unit: str = "mm",
    attrs: dict[str, Any] | None = None,
    unbonded_overlaps: str = "error",
) -> Packing:
    """Import a packing made elsewhere (YADE, LIGGGHTS, LAMMPS exports) from CSV files.

    Parameters
    ----------
    particles_path : path
        Particles file with the header ``x,y,radius`` or ``x,y,z,radius``.
    contacts_path : path, optional
        Contacts file with the header ``i,j,shift_x,shift_y`` (``,shift_z`` in 3D); ``i``
        and ``j`` are 0-based data rows of the particles file and the branch vector from
        ``i`` to ``j`` is ``x_j - x_i + shift * L``. Without it, the contacts are the pairs
        with a gap of at most ``gap_tolerance * (R_i + R_j)``
        (:func:`granmod.contacts.find_contacts`).
    cell : (d,) or (d, d) array_like
        Cell lengths ``L`` of the orthogonal box (or the cell matrix, lattice vectors as
        columns), in the length unit.
    gap_tolerance : float, optional
        Largest gap (or overlap) of a bonded contact relative to ``R_i + R_j``: used to find
        contacts from the geometry and to accept given contacts across small gaps. Default:
        :data:`GEOMETRY_GAP_TOLERANCE` (1e-6) without a contacts file,
        :data:`~granmod.packing.DEFAULT_GAP_TOLERANCE` (0.25) with one.
    length_unit : str
        Unit of the lengths in the files.
    attrs : dict, optional
        Metadata stored with the packing (the source files are added).
    unbonded_overlaps : {"error", "warn"}
        What to do with particles that overlap by more than
        :data:`~granmod.contacts.OVERLAP_TOLERANCE` x (R_i + R_j) without a bond in the
        contacts file (a duplicated row, or a contact missing from the list): a
        :class:`~granmod.errors.ReadError` (default), or a :class:`GranmodWarning` with their
        count (``granmod import --allow-unbonded-overlaps``). Without a contacts file every
        overlapping pair becomes a contact.

    Returns
    -------
    Packing

    Raises
    ------
    ReadError
        A malformed file: the message names the file, the line, the column and the value;
        or particles that overlap without a bond.
    PackingError
        An invalid cell.
    """
    if unbonded_overlaps not in ("error", "warn"):
        raise PackingError(
            f"unbonded_overlaps must be 'error' or 'warn', got {unbonded_overlaps!r}"
        )
    ppath = Path(particles_path)
    dim, table = _parse_table(ppath, PARTICLE_HEADERS, "particles", integer=False)
    if table.shape[0] == 0:
        raise ReadError(f"{ppath}: no particle rows after the header")
    positions, radii = table[:, :dim], table[:, dim]
    if np.any(radii <= 0):
        k = int(np.flatnonzero(radii <= 0)[0])
        raise ReadError(
            f"{ppath}, line {k + 2}, column 'radius': radius {float(radii[k])} must be positive"
        )
    H = _cell_matrix(cell, dim, ppath)
    _check_centres(positions, H, lambda k: f"{ppath}, line {k + 2}")
    meta = {"source_particles": str(ppath)}
    if contacts_path is None:
        tol = GEOMETRY_GAP_TOLERANCE if gap_tolerance is None else float(gap_tolerance)
        con, shifts = find_contacts(positions, radii, H, tol)
        source = ppath
        # every overlapping pair is a contact (DEM dumps and generated packings overlap a
        # little): accept overlaps up to the usual bonded tolerance, or --gap-tolerance
        tol = _accept_overlaps(positions, radii, H, con, shifts, tol, ppath)
    else:
        tol = DEFAULT_GAP_TOLERANCE if gap_tolerance is None else float(gap_tolerance)
        cpath = Path(contacts_path)
        con, shifts = read_contact_table(cpath, dim, len(radii), f"particles file {ppath}")
        meta["source_contacts"] = str(cpath)
        source = cpath
    try:
        packing = Packing(
            positions=positions,
            radii=radii,
            cell=H,
            contacts=con,
            shifts=shifts,
            gap_tolerance=tol,
            length_unit=length_unit,
            attrs={**meta, **(attrs or {})},
        )
    except PackingError as exc:
        hint = " (contact k is on line k + 2)" if contacts_path is not None else ""
        if "above gap_tolerance" in str(exc):
            hint += "; accept it with --gap-tolerance (gap_tolerance=)"
        raise ReadError(f"{source}: {exc}{hint}") from None
    if contacts_path is not None:
        _check_unbonded_overlaps(packing, ppath, Path(contacts_path), unbonded_overlaps)
    return packing


def read_contact_table(
    path: Path, dim: int, n_particles: int, particles: str
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(M, 2) particle indices and (M, d) shifts of a contacts CSV, checked against its particles.

    Parameters
    ----------
    path : Path
        The contacts file (``i,j,shift_x,shift_y[,shift_z]``, 0-based indices).
    dim : int
        Dimension of the particles it refers to.
    n_particles : int
        How many particles there are.
    particles : str
        How an error names their source (``"particles file p.csv"``, ``"packing d.dump"``).

    Raises
    ------
    ReadError
        A header of the other dimension, or an index out of range (file, line and column).
    """
    cdim, table = _parse_table(path, CONTACT_HEADERS, "contacts", integer=True)
    if cdim != dim:
        raise ReadError(
            f"{path}, line 1: a {cdim}D contacts header for the {dim}D {particles}; "
            f"expected {','.join(CONTACT_HEADERS[dim])}"
        )
    con, shifts = table[:, :2], table[:, 2:]
    out = (con < 0) | (con >= n_particles)
    if out.any():
        k, c = (int(v) for v in np.argwhere(out)[0])
        raise ReadError(
            f"{path}, line {k + 2}, column {'ij'[c]!r}: particle index {con[k, c]} is out "
            f"of range (the {particles} has {n_particles} particles, 0-based)"
        )
    return con, shifts


def _accept_overlaps(
    positions: NDArray[np.float64],
    radii: NDArray[np.float64],
    H: NDArray[np.float64],
    con: NDArray[np.int64],
    shifts: NDArray[np.int64],
    tol: float,
    ppath: Path,
) -> float:
    """The gap tolerance of a packing whose contacts were found from the geometry.

    Found contacts have gaps up to ``tol`` and any overlap; overlaps up to
    ``max(tol, DEFAULT_GAP_TOLERANCE)`` are accepted (the packing keeps the largest of
    ``tol`` and its largest overlap as its tolerance), larger ones are a ReadError naming
    ``--gap-tolerance``.
    """
    if con.shape[0] == 0:
        return tol
    a, b = con[:, 0], con[:, 1]
    l = positions[b] + shifts @ H.T - positions[a]
    overlap = 1.0 - np.linalg.norm(l, axis=1) / (radii[a] + radii[b])
    worst = int(np.argmax(overlap))
    limit = max(tol, DEFAULT_GAP_TOLERANCE)
    if overlap[worst] > limit * (1 + 1e-12):
        i, j = int(a[worst]), int(b[worst])
        raise ReadError(
            f"{ppath}: particles {i} and {j} (lines {i + 2} and {j + 2}) overlap by "
            f"{overlap[worst]:.4g} x (R_i + R_j), above the {limit:g} accepted for a contact "
            f"found from the geometry; accept it with --gap-tolerance {overlap[worst]:.4g} "
            "(gap_tolerance=), or give the contacts file"
        )
    return max(tol, float(overlap[worst]) * (1 + 1e-9))


def _check_unbonded_overlaps(packing: Packing, ppath: Path, cpath: Path, mode: str) -> None:
    """ReadError (or, in ``mode="warn"``, a warning) for particles overlapping without a bond."""
    p = packing
    pairs, _, overlap = unbonded_overlaps(p.positions, p.radii, p.cell, p.contacts, p.shifts)
    if pairs.shape[0] == 0:
        return
    i, j = (int(v) for v in pairs[0])
    if overlap[0] >= 1.0 - 1e-12:
        what = "coincident centres"
    else:
        what = f"overlap {overlap[0]:.3g} x (R_i + R_j)"
    text = (
        f"{cpath}: {pairs.shape[0]} pair(s) of particles overlap without a bond in this "
        f"contacts file (largest: particles {i} and {j}, lines {i + 2} and {j + 2} of "
        f"{ppath}, {what})"
    )
    if mode == "error":
        raise ReadError(
            f"{text}; remove duplicated particles or list the pairs as contacts, or accept "
            "them with --allow-unbonded-overlaps (unbonded_overlaps='warn')"
        )
    p.attrs["n_unbonded_overlaps"] = int(pairs.shape[0])
    warnings.warn(
        f"{text}; they are kept without a bond (their shared volume is counted once in the "
        "void ratio)",
        GranmodWarning,
        stacklevel=3,
    )


def write_csv_packing(
    packing: Packing,
    particles_path: str | os.PathLike[str],
    contacts_path: str | os.PathLike[str] | None = None,
) -> list[Path]:
    """Export ``packing`` to the CSV files :func:`read_csv_packing` reads (atomically).

    Positions and radii are written with 17 significant digits, so that reading the files
    back with the same cell gives the same float64 values. Only orthogonal cells can be
    exported (the CSV shift convention ``x_j - x_i + shift * L`` needs box lengths).

    Returns
    -------
    list of Path
        The files written.
    """
    if not packing.is_orthogonal:
        raise PackingError(
            "CSV export needs an orthogonal cell (shift * L); this cell matrix is "
            f"{packing.cell.tolist()}: use the netCDF format (write_packing)"
        )
    d = packing.dim
    targets = [Path(particles_path)] + ([Path(contacts_path)] if contacts_path else [])
    particles = np.column_stack([packing.positions, packing.radii])
    tables: list[tuple[NDArray[Any], str, tuple[str, ...]]] = [
        (particles, "%.17g", PARTICLE_HEADERS[d])
    ]
    if contacts_path:
        contacts = np.column_stack([packing.contacts, packing.shifts]).astype(np.int64)
        tables.append((contacts, "%d", CONTACT_HEADERS[d]))
    with atomic_write(*targets) as temps:
        for temp, (table, fmt, header) in zip(temps, tables, strict=True):
            np.savetxt(temp, table, fmt=fmt, delimiter=",", header=",".join(header), comments="")
    return targets


# --------------------------------------------------------------------------- results
def result_encoding(ds: xr.Dataset) -> dict[str, dict[str, Any]]:
    """Encoding of a result dataset in netCDF: zlib for every numeric array (the one place)."""
    enc: dict[str, dict[str, Any]] = {}
    for name, var in ds.variables.items():
        if var.ndim > 0 and var.dtype.kind in "fiuc":
            enc[str(name)] = dict(RESULT_COMPRESSION)
        if var.dtype.kind == "f":
            enc.setdefault(str(name), {})["_FillValue"] = None
    return enc


def write_result(ds: xr.Dataset, path: str | os.PathLike[str]) -> Path:
    """Write a result dataset (:func:`granmod.results.build_result`) to netCDF, atomically.

    Numeric arrays are compressed (:func:`result_encoding`); attributes netCDF cannot hold
    (booleans, dicts, lists, None) are stored as integers or JSON strings.
    """
    out = ds.copy(deep=False)
    out.attrs = _netcdf_attrs({**ds.attrs, "granmod_file": RESULT_FORMAT}, "result")
    for name in out.variables:
        out[name].attrs = _netcdf_attrs(dict(ds[name].attrs), f"variable {name!r}")
    path = Path(path)
    with atomic_write(path) as (tmp,), deferred_interrupt():
        try:
            out.to_netcdf(tmp, engine="netcdf4", format="NETCDF4", encoding=result_encoding(out))
        except (TypeError, ValueError) as exc:
            raise WriteError(f"cannot write the result dataset to {path}: {exc}") from None
    return path


def read_result(path: str | os.PathLike[str]) -> xr.Dataset:
    """Read a result dataset written by :func:`write_result` (loaded into memory)."""
    path = Path(path)
    ds = _open_netcdf(path)
    marker = ds.attrs.get("granmod_file")
    if marker != RESULT_FORMAT and not ("stiffness" in ds and "method" in ds.attrs):
        what = "no granmod_file attribute" if marker is None else f"granmod_file = {marker!r}"
        raise ReadError(f"{path}: not a granmod result file ({what}, expected 'result')")
    for name in ("stiffness", "stiffness_voigt"):
        if name not in ds:
            raise ReadError(f"{path}: variable {name!r} is missing")
    return ds


__all__ = [
    "AXIS_DIM",
    "CONTACT_DIM",
    "GEOMETRY_GAP_TOLERANCE",
    "LATTICE_DIM",
    "PARTICLE_DIM",
    "WriteError",
    "atomic_write",
    "check_output_path",
    "deferred_interrupt",
    "packing_to_dataset",
    "read_csv_packing",
    "read_packing",
    "read_result",
    "remove_stale_temporaries",
    "result_encoding",
    "write_csv_packing",
    "write_packing",
    "write_result",
]
