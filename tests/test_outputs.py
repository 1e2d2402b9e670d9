"""Output paths are checked before any work; an interrupt never hangs or loses a file."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from granmod import io as gio
from granmod.cli import main
from granmod.errors import GranmodError
from granmod.lattices import square


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def one_error(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("granmod: error: ")
    return lines[0]


# ------------------------------------------------------------------ item: output paths
def test_output_equal_to_the_input_is_refused(capsys, tmp_path):
    src = gio.write_packing(square(2, 2), tmp_path / "p.nc")
    before = src.read_bytes()
    code, _, err = run(capsys, "moduli", src, "--method", "uniform", "--kn", "1",
                       "--ks-kn", "0.5", "-o", src)  # fmt: skip
    assert code == 1
    assert "it is the input file" in one_error(err)
    assert src.read_bytes() == before
    # the same file through another spelling of the path
    other = tmp_path / "." / "p.nc"
    code, _, err = run(capsys, "moduli", src, "--method", "uniform", "--kn", "1",
                       "--ks-kn", "0.5", "-o", other)  # fmt: skip
    assert code == 1
    assert src.read_bytes() == before


def test_export_onto_its_input_is_refused(capsys, tmp_path):
    src = gio.write_packing(square(2, 2), tmp_path / "p.nc")
    before = src.read_bytes()
    code, _, err = run(capsys, "export", src, "--particles", src)
    assert code == 1
    assert "it is the input file" in one_error(err)
    code, _, err = run(capsys, "export", src, "--particles", tmp_path / "a.csv",
                       "--contacts", tmp_path / "a.csv")  # fmt: skip
    assert code == 1
    assert "it is the input file" in one_error(err)
    assert src.read_bytes() == before


@pytest.mark.parametrize("command", ["moduli", "pack"])
def test_missing_directory_is_found_before_any_work(capsys, tmp_path, monkeypatch, command):
    import granmod.calculators as calculators
    import granmod.generate as generate

    def no_work(*args, **kwargs):
        raise AssertionError("the computation ran before the output path was checked")

    monkeypatch.setattr(calculators, "compute_moduli", no_work)
    monkeypatch.setattr(generate, "preset", no_work)
    src = gio.write_packing(square(2, 2), tmp_path / "p.nc")
    out = tmp_path / "missing" / "r.nc"
    if command == "moduli":
        args = ["moduli", src, "--kn", "1", "--ks-kn", "0.5", "-o", out]
    else:
        args = ["pack", "--preset", "A", "-o", out]
    code, _, err = run(capsys, *args)
    assert code == 1
    assert f"the directory {out.parent} does not exist" in one_error(err)


def test_non_regular_outputs_are_refused(capsys, tmp_path):
    src = gio.write_packing(square(2, 2), tmp_path / "p.nc")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for target, kind in ((fifo, "a FIFO"), (tmp_path, "a directory"), ("/dev/null", "a device")):
        code, _, err = run(capsys, "moduli", src, "--method", "uniform", "--kn", "1",
                           "--ks-kn", "0.5", "-o", target)  # fmt: skip
        assert code == 1
        assert f"it is {kind}" in one_error(err)
    assert Path("/dev/null").is_char_device()
    assert fifo.is_fifo()


def test_atomic_write_never_replaces_a_device_or_fifo(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(GranmodError, match="not a regular file"):
        gio.write_packing(square(1, 1), fifo)
    assert fifo.is_fifo()
