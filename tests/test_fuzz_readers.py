"""Fuzzing the readers: any malformed CSV or netCDF gives a GranmodError, never a traceback of
another type and never a wrong packing.

Properties
----------
* CSV (text and byte mutations of valid files): the reader either raises a GranmodError, or
  returns a valid packing whose radii, centres (modulo the cell) and contacts are exactly what
  an independent, plain-Python parse of the same files says, and which round-trips through
  CSV export and import.
* netCDF (byte mutations, truncation): the reader either raises a GranmodError or returns the
  original packing bit for bit (the content checksum catches silent corruption).
* netCDF (structural edits of a file without checksum, as a foreign tool could write): a
  GranmodError or a packing equal to the file's arrays.
"""

from __future__ import annotations

import math
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.control import current_build_context, event

from conftest import random_packing
from granmod import io as gio
from granmod.errors import GranmodError, GranmodWarning
from granmod.packing import Packing

FUZZ = settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
CELL = [3.0, 3.0]
ALPHABET = "0123456789,.-+eE \n\r\tnaifx_\x00é"

_DIR = Path(tempfile.mkdtemp(prefix="granmod-fuzz-"))
_PACKING = random_packing(n=8, dim=2, seed=5)
_PCSV, _CCSV = _DIR / "p.csv", _DIR / "c.csv"
gio.write_csv_packing(_PACKING, _PCSV, _CCSV)
_PTEXT, _CTEXT = _PCSV.read_text(), _CCSV.read_text()
_NC = gio.write_packing(_PACKING, _DIR / "p.nc")
_NCBYTES = _NC.read_bytes()


def _event(name: str) -> None:
    """Record a hypothesis event (shown with --hypothesis-show-statistics), inside a test."""
    try:
        current_build_context()
    except Exception:
        return
    event(name)


def _check_message(exc: Exception) -> None:
    """An error message is one non-empty line."""
    msg = str(exc)
    assert msg.strip()
    assert "\n" not in msg


def _reference_parse(text: str, ncol: int, integer: bool) -> np.ndarray | None:
    """Independent strict parse: header line, then ncol ASCII numbers per non-blank line."""
    lines = text.split("\n")
    lines = [ln.rstrip("\r") for ln in lines]
    while lines and not lines[-1].strip():
        lines.pop()
    rows = []
    for line in lines[1:]:
        fields = [f.strip() for f in line.split(",")]
        if len(fields) != ncol:
            return None
        row = []
        for f in fields:
            if not f or not f.isascii() or "_" in f or f.lower().strip("+-") in ("nan", "inf"):
                return None
            try:
                v = int(f) if integer else float(f)
            except ValueError:
                return None
            if not integer and not math.isfinite(v):
                return None
            row.append(v)
        rows.append(row)
    return np.array(rows, dtype=np.int64 if integer else float).reshape(-1, ncol)


def _check_csv(ptext: str | bytes, ctext: str | bytes | None, tmp: Path) -> None:
    ppath, cpath = tmp / "p.csv", tmp / "c.csv"
    for path, text in ((ppath, ptext), (cpath, ctext)):
        if text is not None:
            path.write_bytes(
                text.encode("utf-8", "surrogatepass") if isinstance(text, str) else text
            )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", GranmodWarning)
            p = gio.read_csv_packing(ppath, cpath if ctext is not None else None, cell=CELL)
    except GranmodError as exc:
        _check_message(exc)
        _event(f"error: {type(exc).__name__}")
        return
    _event("accepted")
    # accepted: it must be exactly what the files say
    assert isinstance(p, Packing)
    text = ptext.decode("utf-8") if isinstance(ptext, bytes) else ptext
    ref = _reference_parse(text.removeprefix("\ufeff"), 3, integer=False)
    assert ref is not None, "the reader accepted a particles file the reference rejects"
    assert np.array_equal(p.radii, ref[:, 2])
    frac = (ref[:, :2] - p.positions) / np.asarray(CELL)
    assert np.allclose(frac, np.round(frac), atol=1e-9)
    if ctext is not None:
        ctext_s = ctext.decode("utf-8") if isinstance(ctext, bytes) else ctext
        cref = _reference_parse(ctext_s.removeprefix("\ufeff"), 4, integer=True)
        assert cref is not None, "the reader accepted a contacts file the reference rejects"
        assert np.array_equal(p.contacts, cref[:, :2])
        # branch vectors as the file defines them: x_j - x_i + shift * L
        l_ref = ref[cref[:, 1], :2] - ref[cref[:, 0], :2] + cref[:, 2:] * np.asarray(CELL)
        np.testing.assert_allclose(p.branch_vectors, l_ref, rtol=0, atol=1e-9)
    # and it round-trips
    gio.write_csv_packing(p, tmp / "p2.csv", tmp / "c2.csv")
    q = gio.read_csv_packing(
        tmp / "p2.csv", tmp / "c2.csv", cell=CELL, gap_tolerance=p.gap_tolerance
    )
    for name in ("positions", "radii", "contacts", "shifts"):
        assert np.array_equal(getattr(p, name), getattr(q, name)), name


def _mutate_text(text: str, edits: list[tuple[int, int, str]]) -> str:
    for pos, op, ch in edits:
        i = pos % (len(text) + 1)
        if op == 0:
            text = text[:i] + ch + text[i:]
        elif op == 1:
            text = text[:i] + text[i + 1 :]
        else:
            text = text[:i] + ch + text[i + 1 :]
    return text


EDITS = st.lists(
    st.tuples(st.integers(0, 10_000), st.integers(0, 2), st.sampled_from(ALPHABET)),
    min_size=1,
    max_size=6,
)


@FUZZ
@given(edits=EDITS, which=st.sampled_from(["particles", "contacts", "both", "no-contacts"]))
def test_fuzz_csv_text_mutations(tmp_path, edits, which):
    ptext, ctext = _PTEXT, _CTEXT
    if which in ("particles", "both", "no-contacts"):
        ptext = _mutate_text(ptext, edits)
    if which in ("contacts", "both"):
        ctext = _mutate_text(ctext, edits[::-1])
    _check_csv(ptext, None if which == "no-contacts" else ctext, tmp_path)


@FUZZ
@given(
    data=st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), min_size=1, max_size=4),
    cut=st.none() | st.integers(0, 2000),
)
def test_fuzz_csv_byte_mutations(tmp_path, data, cut):
    raw = bytearray(_PTEXT.encode())
    for pos, byte in data:
        raw[pos % len(raw)] = byte
    if cut is not None:
        raw = raw[:cut]
    _check_csv(bytes(raw), _CTEXT.encode(), tmp_path)


def _read_nc(path: Path) -> Packing | None:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", GranmodWarning)
            return gio.read_packing(path)
    except GranmodError as exc:
        _check_message(exc)
        _event(f"error: {str(exc).split(':')[1].strip()[:30]}")
        return None


@FUZZ
@given(
    data=st.lists(
        st.tuples(st.integers(0, len(_NCBYTES) - 1), st.integers(0, 255)),
        min_size=1,
        max_size=8,
    ),
    cut=st.none() | st.integers(0, len(_NCBYTES)),
)
def test_fuzz_netcdf_byte_mutations_give_the_original_or_an_error(tmp_path, data, cut):
    raw = bytearray(_NCBYTES)
    for pos, byte in data:
        raw[pos] = byte
    if cut is not None:
        raw = raw[:cut]
    path = tmp_path / "m.nc"
    path.write_bytes(bytes(raw))
    p = _read_nc(path)
    if p is not None:
        for name in ("positions", "radii", "cell", "contacts", "shifts"):
            assert np.array_equal(getattr(p, name), getattr(_PACKING, name)), name
        assert p.attrs == _PACKING.attrs
        assert p.gap_tolerance == _PACKING.gap_tolerance


def _structural_edits():
    def scale(name, f):
        return lambda ds: ds.assign({name: ds[name] * f})

    return {
        "drop_var": lambda ds, v: ds.drop_vars(v),
        "float_indices": lambda ds, v: (
            ds.assign({v: ds[v].astype(float) + 0.5})
            if v in ("particle_a", "particle_b", "shift")
            else ds
        ),
        "negate": lambda ds, v: ds.assign({v: -ds[v]}),
        "huge": lambda ds, v: ds.assign({v: ds[v] * 10**6}),
        "transpose": lambda ds, v: ds.assign({v: ds[v].T}) if ds[v].ndim == 2 else ds,
        "drop_attr": lambda ds, v: ds.drop_attrs() if v == "radius" else ds,
        "str": lambda ds, v: ds.assign({v: ds[v].astype(str)}),
        "zero": lambda ds, v: ds.assign({v: ds[v] * 0}),
        "nan": lambda ds, v: (
            ds.assign({v: ds[v].where(ds[v] != ds[v].values.flat[0])}) if ds[v].size else ds
        ),
    }


_EDITS = _structural_edits()
_VARS = ["position", "radius", "cell", "particle_a", "particle_b", "shift"]


@FUZZ
@given(
    edits=st.lists(
        st.tuples(st.sampled_from(sorted(_EDITS)), st.sampled_from(_VARS)),
        min_size=1,
        max_size=3,
    ),
    attrs=st.dictionaries(
        st.sampled_from(
            ["gap_tolerance", "length_unit", "granmod_format_version", "packing_attrs"]
        ),
        st.one_of(st.integers(-2, 3), st.floats(allow_nan=True), st.text(max_size=5)),
        max_size=2,
    ),
)
def test_fuzz_netcdf_structural_edits(tmp_path, edits, attrs):
    with xr.open_dataset(_NC) as ds:
        ds = ds.load()
    ds.attrs.pop("content_sha256")
    try:
        for name, var in edits:
            if var in ds.variables:
                ds = _EDITS[name](ds, var)
    except (ValueError, TypeError):
        return  # the edit itself is impossible (e.g. a string times a number)
    ds.attrs.update(attrs)
    path = tmp_path / "s.nc"
    try:
        ds.to_netcdf(path)
    except (ValueError, TypeError, RuntimeError):
        return  # xarray refuses to write it; nothing to read
    p = _read_nc(path)
    if p is not None:
        # accepted: the packing is what the file holds
        with xr.open_dataset(path) as back:
            np.testing.assert_array_equal(p.radii, back["radius"].values)
            np.testing.assert_array_equal(p.contacts[:, 0], back["particle_a"].values)
            assert p.gap_tolerance == float(back.attrs["gap_tolerance"])


def test_fuzz_sanity_the_unmutated_files_read_back():
    _check_csv(_PTEXT, _CTEXT, Path(tempfile.mkdtemp(dir=_DIR)))
    assert _read_nc(_NC) is not None


@pytest.mark.parametrize("n", [0, 8, 64, 512, 4096])
def test_truncated_netcdf_files(tmp_path, n):
    path = tmp_path / "t.nc"
    path.write_bytes(_NCBYTES[:n])
    assert _read_nc(path) is None
