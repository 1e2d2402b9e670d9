"""Output paths are checked before any work; an interrupt never hangs or loses a file."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from granmod import io as gio
from granmod.cli import main
from granmod.errors import GranmodError
from granmod.lattices import hexagonal, square

SRC = Path(__file__).resolve().parents[1] / "src"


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


# ------------------------------------------------------------------ item: interrupts
def test_interrupt_while_writing_removes_the_temporary_and_keeps_the_old_file(
    tmp_path, monkeypatch
):
    """SIGINT arriving inside to_netcdf: held back, then raised once the file is closed."""
    import xarray as xr

    target = tmp_path / "p.nc"
    gio.write_packing(square(1, 1), target)
    before = target.read_bytes()
    handler = signal.getsignal(signal.SIGINT)  # SIG_IGN in a job started in the background
    real = xr.Dataset.to_netcdf
    reached = []

    def interrupted(self, path, *args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # the user presses Ctrl-C mid-write
        reached.append(Path(path))
        return real(self, path, *args, **kwargs)  # the write still completes

    monkeypatch.setattr(xr.Dataset, "to_netcdf", interrupted)
    with pytest.raises(KeyboardInterrupt):
        gio.write_packing(hexagonal(3, 3), target)
    assert reached, "the interrupt was not raised inside the write"
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.nc"]
    assert signal.getsignal(signal.SIGINT) is handler  # the caller's handler is back


def test_interrupt_through_exec_of_a_string_still_exits_130(tmp_path):
    """``python -m`` exits 130, not by the signal, after an interrupt that left an ``exec``.

    CPython marks the process for an exit by SIGINT once a KeyboardInterrupt propagates out
    of ``exec``/``eval`` of a string (scipy's ``exec("from numpy import *")`` during an
    import, hit by a real Ctrl-C at one moment of the run), although granmod catches it.
    """
    pkg = tmp_path / "interrupted_in_exec"
    pkg.mkdir()
    (pkg / "__main__.py").write_text(
        "import granmod.cli as cli\n"
        "def parser():\n"
        "    exec('raise KeyboardInterrupt')  # the user's Ctrl-C, inside an exec'd string\n"
        "cli.build_parser = parser\n"
        "cli.run()\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), str(tmp_path)])}
    proc = subprocess.run([sys.executable, "-m", pkg.name], env=env, capture_output=True)
    assert proc.returncode == 130, (proc.returncode, proc.stderr)
    assert proc.stderr.decode().strip() == "granmod: error: interrupted"


def _big_packing(tmp_path):
    """A packing whose discrete result file takes a measurable time to write."""
    from granmod.generate import SizeDistribution, generate_packing

    p = generate_packing(
        SizeDistribution.uniform(0.4, 0.6, 3000), void_ratio=0.18, coordination=4.5, seed=3
    )
    return gio.write_packing(p, tmp_path / "big.nc")


@pytest.mark.slow
def test_interrupt_at_several_moments_exits_130_and_leaves_no_file(tmp_path):
    src = _big_packing(tmp_path)
    out = tmp_path / "r.nc"
    out.write_bytes(b"previous result")
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    cmd = [sys.executable, "-m", "granmod", "moduli", str(src), "--kn", "1", "--ks-kn", "0.5",
           "-o", str(out), "-q"]  # fmt: skip
    # how long a whole run takes here: interrupt at fractions of it, writing included (timed
    # on a second run: the first one of a fresh clone also compiles the bytecode)
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, capture_output=True)
    total = time.perf_counter() - t0
    out.write_bytes(b"previous result")
    for frac in (0.3, 0.6, 0.8, 0.9, 0.95, 0.98):
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        time.sleep(frac * total)
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:  # the hang this test is about
            proc.kill()
            pytest.fail(f"granmod hung after an interrupt at {frac:.0%} of the run")
        leftovers = [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
        assert leftovers == [], f"temporary files left at {frac:.0%}: {leftovers}"
        if proc.returncode == 130:
            assert b"interrupted" in err
            if out.read_bytes() != b"previous result":  # interrupted after the rename
                gio.read_result(out)  # then the new file is complete
                out.write_bytes(b"previous result")
        else:  # the interrupt came after the run ended: a complete new file
            assert proc.returncode == 0, err
            gio.read_result(out)
            out.write_bytes(b"previous result")
