"""The ``granmod`` command line, in-process (``main(argv)`` returns the exit code) and once
as a subprocess."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import granmod
import granmod.calculators as calculators
from conftest import random_packing
from granmod import generate as gen
from granmod import io as gio
from granmod.calculators.base import Calculator
from granmod.calculators.options import Option
from granmod.cli import ProgressBar, main
from granmod.errors import ConvergenceError, MechanismWarning
from granmod.lattices import hexagonal, square
from granmod.results import CalculationOutput

SRC = Path(__file__).resolve().parents[1] / "src"


def run(capsys, *argv):
    """Run ``granmod argv`` in-process: (exit code, stdout, stderr)."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_error_line(err: str, match: str = "") -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("granmod: error: ")
    assert "Traceback" not in err
    assert match in lines[0]


@pytest.fixture
def packing_file(tmp_path):
    p = random_packing(n=20, seed=2, attrs={"seed": 2, "note": "test"})
    return gio.write_packing(p, tmp_path / "p.nc"), p


# --------------------------------------------------------------------------- basics
def test_version(capsys):
    code, out, _ = run(capsys, "--version")
    assert code == 0
    assert out.strip() == f"granmod {granmod.__version__}"


def test_no_command_prints_help_and_fails(capsys):
    code, out, err = run(capsys)
    assert code == 2
    assert "usage: granmod" in err
    assert out == ""


def test_usage_errors_are_one_line_exit_2(capsys, packing_file):
    path, _ = packing_file
    for argv in (
        ("info",),
        ("frobnicate",),
        ("import", "x.csv", "--cell", "1,abc", "-o", "y.nc"),
        ("import", "x.csv", "--cell", "1,-1", "-o", "y.nc"),
        ("moduli", path, "--kn", "1"),
        ("moduli", path, "--kn", "nan", "--ks-kn", "0.1"),
        ("moduli", path, "--kn", "1", "--ks-kn", "0.1", "--option", "tol"),
        ("moduli", path, "--kn", "1", "--ks-kn", "0.1", "--method", "nope"),
    ):
        code, out, err = run(capsys, *argv)
        assert code == 2, argv
        assert out == ""
        assert_one_error_line(err)


# --------------------------------------------------------------------------- info
def test_info_json_has_the_packing_measures(capsys, packing_file):
    path, p = packing_file
    code, out, err = run(capsys, "info", path, "--json")
    assert code == 0
    assert err == ""
    data = json.loads(out)
    summary = p.summary()
    for key in ("n_particles", "n_contacts", "dim", "cell", "void_ratio", "coordination"):
        assert data[key] == summary[key], key
    assert data["n_rattlers"] == p.n_rattlers
    assert data["attrs"] == {"seed": 2, "note": "test"}


def _braced_by_two():
    """Hexagonal disks in which particle 0 keeps two of its six contacts (at 60 degrees)."""
    p = hexagonal(3, 3)
    a, b = p.contacts[:, 0], p.contacts[:, 1]
    of0 = np.flatnonzero((a == 0) | (b == 0))
    n = p.normals[of0] * np.where(a[of0] == 0, 1.0, -1.0)[:, None]
    first = of0[0]
    second = of0[np.argmin(np.abs(n @ n[0] - 0.5))]  # a neighbour 60 degrees from the first
    keep = np.ones(p.n_contacts, bool)
    keep[of0] = False
    keep[[first, second]] = True
    return p.with_contacts(p.contacts[keep], p.shifts[keep])


def test_the_two_rattler_counts_have_their_own_names(capsys, tmp_path):
    """info's count is geometric (< d + 1 contacts), discrete's depends on the law (Ks)."""
    p = _braced_by_two()
    assert p.contacts_per_particle[0] == 2
    path = gio.write_packing(p, tmp_path / "p.nc")
    code, out, _ = run(capsys, "info", path, "--json")
    info = json.loads(out)
    assert code == 0
    assert info["n_rattlers_geometric"] == info["n_rattlers"] == 1  # two contacts < d + 1
    counts = {}
    for ks_kn in ("0.5", "0"):
        code, out, _ = run(capsys, "moduli", path, "--kn", "1", "--ks-kn", ks_kn, "--json",
                           "--no-fields")  # fmt: skip
        assert code == 0
        diag = json.loads(out)["diagnostics"]
        assert diag["n_rattlers_mechanical"] == diag["n_rattlers"]  # the old key, kept
        counts[ks_kn] = diag["n_rattlers_mechanical"]
    # with Ks > 0 two contacts at 60 degrees hold the particle; frictionless, d = 2 do not
    assert counts == {"0.5": 0, "0": 1}
    # the result file says what its count is
    res = tmp_path / "r.nc"
    assert run(capsys, "moduli", path, "--kn", "1", "--ks-kn", "0.5", "-o", res)[0] == 0
    ds = gio.read_result(res)
    assert "depends on the contact law" in ds["n_rattlers_mechanical"].attrs["long_name"]


def test_info_text(capsys, packing_file):
    path, p = packing_file
    code, out, _ = run(capsys, "info", path)
    assert code == 0
    rows = dict(line.split(None, 1) for line in out.splitlines() if len(line.split(None, 1)) == 2)
    assert int(rows["n_particles"]) == p.n_particles
    assert float(rows["void_ratio"]) == pytest.approx(p.void_ratio, rel=1e-5)


def test_info_errors_are_one_line_exit_1(capsys, tmp_path):
    (tmp_path / "text.nc").write_text("hello")
    for target, match in (
        (tmp_path / "missing.nc", "no such file"),
        (tmp_path / "text.nc", "not a readable netCDF file"),
    ):
        code, out, err = run(capsys, "info", target)
        assert code == 1
        assert out == ""
        assert_one_error_line(err, match)


# --------------------------------------------------------------------------- import/export
def test_import_export_round_trip(capsys, tmp_path):
    p = random_packing(n=30, seed=8)
    gio.write_csv_packing(p, tmp_path / "particles.csv", tmp_path / "contacts.csv")
    code, out, err = run(
        capsys,
        "import", tmp_path / "particles.csv", "--contacts", tmp_path / "contacts.csv",
        "--cell", "3,3", "--gap-tolerance", "0.25", "-o", tmp_path / "p.nc", "--json",
        "--allow-unbonded-overlaps",  # the random fixture overlaps without bonds
    )  # fmt: skip
    assert code == 0, err
    assert "overlap without a bond" in err
    assert json.loads(out)["n_contacts"] == p.n_contacts
    q = gio.read_packing(tmp_path / "p.nc")
    for name in ("positions", "radii", "cell", "contacts", "shifts"):
        assert np.array_equal(getattr(p, name), getattr(q, name)), name
    # export writes the same CSV, and the printed command imports it again
    code, out, err = run(
        capsys,
        "export", tmp_path / "p.nc", "--particles", tmp_path / "out.csv",
        "--contacts", tmp_path / "out_contacts.csv",
    )  # fmt: skip
    assert code == 0, err
    for a, b in (("particles.csv", "out.csv"), ("contacts.csv", "out_contacts.csv")):
        assert (tmp_path / a).read_text() == (tmp_path / b).read_text()
    again = out.splitlines()[-1].split("import again with: granmod ")[1].split()
    code, _, err = run(capsys, *again, "-o", tmp_path / "again.nc")
    assert code == 0, err
    r = gio.read_packing(tmp_path / "again.nc")
    assert np.array_equal(r.shifts, q.shifts)
    assert r.gap_tolerance == q.gap_tolerance


def test_import_finds_contacts_from_geometry(capsys, tmp_path):
    lattice = hexagonal(2, 2)
    gio.write_csv_packing(lattice, tmp_path / "p.csv")
    cell = ",".join(repr(float(v)) for v in np.diag(lattice.cell))
    code, out, err = run(
        capsys, "import", tmp_path / "p.csv", "--cell", cell, "-o", tmp_path / "p.nc", "--json"
    )
    assert code == 0, err
    assert json.loads(out)["coordination"] == 6.0


def test_import_error_leaves_no_file_and_keeps_an_existing_one(capsys, tmp_path):
    (tmp_path / "p.csv").write_text("x,y,radius\n1,1,0.2\n1,oops,0.2\n")
    code, out, err = run(capsys, "import", tmp_path / "p.csv", "--cell", "3,3", "-o", "new.nc")
    assert code == 1
    assert out == ""
    assert_one_error_line(err, "line 3, column 'y': 'oops' is not a number")
    assert sorted(os.listdir(tmp_path)) == ["p.csv"]
    existing = gio.write_packing(random_packing(), tmp_path / "old.nc")
    before = existing.read_bytes()
    code, _, err = run(capsys, "import", tmp_path / "p.csv", "--cell", "3,3", "-o", existing)
    assert code == 1
    assert existing.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["old.nc", "p.csv"]


def test_warnings_are_one_line_on_stderr(capsys, tmp_path):
    (tmp_path / "p.csv").write_text("x,y,radius\n2.5,0.5,0.5\n")
    code, out, err = run(capsys, "import", tmp_path / "p.csv", "--cell", "1,1", "-o", "p.nc")
    assert code == 0
    lines = err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("granmod: warning: 1 particle centre(s) outside the cell")
    assert "wrote" in out


def test_export_refuses_a_general_cell(capsys, tmp_path):
    path = gio.write_packing(random_packing(cell=[[3, 0.5], [0, 3]]), tmp_path / "p.nc")
    code, _, err = run(capsys, "export", path, "--particles", tmp_path / "o.csv")
    assert code == 1
    assert_one_error_line(err, "orthogonal cell")
    assert not (tmp_path / "o.csv").exists()


# --------------------------------------------------------------------------- moduli
class AffineCalculator(Calculator):
    """Test-local method: the uniform-strain stiffness C_ijkl = (1/V) sum_c l_i l_k K_jl.

    Exact for the square lattice (C11 = Kn, C12 = 0, C66 = Ks/2, docs/theory.md §11). ``fail`` and
    ``warn`` options exercise the error and warning paths of the command line.
    """

    name = "affine-test"
    default_parameters = {"tol": 1e-10, "fail": False, "warn": False}  # noqa: RUF012
    option_specs = {  # noqa: RUF012
        "tol": Option.number(low=0.0, high=1.0, low_open=True, high_open=True),
        "fail": Option.boolean(),
        "warn": Option.boolean(),
    }

    def calculate(self, packing, strains):
        if self.parameters["fail"]:
            raise ConvergenceError("did not converge in 3 iterations (residual 0.5 > tol)")
        if self.parameters["warn"]:
            warnings.warn("the network cannot carry shear", MechanismWarning, stacklevel=2)
        d = packing.dim
        l = packing.branch_vectors
        K = self.law.tensors(packing)
        C = np.einsum("ci,ck,cjl->ijkl", l, l, K) / packing.volume
        fields = {}
        if strains is not None:
            fields["mean_stress"] = np.einsum("ijkl,Lkl->Lij", C, strains)
        return CalculationOutput(
            stiffness=C.reshape(d * d, d * d),
            fields=fields,
            diagnostics={"tol": float(self.parameters["tol"]), "n_rattlers": packing.n_rattlers},
        )


@pytest.fixture
def affine(monkeypatch):
    monkeypatch.setitem(calculators.METHODS, "affine-test", f"{__name__}:AffineCalculator")


def test_moduli_json_on_the_square_lattice(capsys, tmp_path, affine):
    path = gio.write_packing(square(2, 2), tmp_path / "sq.nc")
    kn, ks_kn = 1750.0, 0.1
    code, out, err = run(
        capsys, "moduli", path, "--method", "affine-test", "--kn", kn, "--ks-kn", ks_kn, "--json"
    )
    assert code == 0, err
    data = json.loads(out)
    expected = [[kn, 0, 0], [0, kn, 0], [0, 0, ks_kn * kn / 2]]
    np.testing.assert_allclose(data["stiffness_voigt"], expected, rtol=1e-12, atol=1e-9)
    assert data["voigt_order"] == ["xx", "yy", "xy"]
    assert data["method"] == "affine-test"
    assert data["moduli"]["c2222"] == pytest.approx(kn)
    assert data["diagnostics"]["tol"] == 1e-10


def test_moduli_options_output_file_and_no_fields(capsys, tmp_path, affine):
    path = gio.write_packing(square(2, 1), tmp_path / "sq.nc")
    args = ["moduli", path, "--method", "affine-test", "--kn", "2", "--ks-kn", "0.5"]
    code, out, err = run(capsys, *args, "--option", "tol=1e-12", "-o", tmp_path / "r.nc", "--json")
    assert code == 0, err
    data = json.loads(out)
    assert data["diagnostics"]["tol"] == 1e-12
    ds = gio.read_result(tmp_path / "r.nc")
    np.testing.assert_array_equal(ds["stiffness_voigt"].values, data["stiffness_voigt"])
    # the paper's load case eps_yy = 1e-4 gives sig_yy = C2222 * 1e-4
    assert float(ds["mean_stress"].sel(load="paper", i="y", j="y")) == pytest.approx(2e-4)
    code, _, err = run(capsys, *args, "--no-fields", "-o", tmp_path / "r2.nc")
    assert code == 0, err
    assert "mean_stress" not in gio.read_result(tmp_path / "r2.nc")
    code, out, err = run(capsys, *args)  # text output
    assert code == 0, err
    assert "stiffness_voigt:" in out
    assert "c2222" in out


def test_moduli_errors_and_warnings(capsys, tmp_path, affine):
    path = gio.write_packing(square(2, 1), tmp_path / "sq.nc")
    args = ["moduli", path, "--method", "affine-test", "--kn", "1", "--ks-kn", "0.1"]
    out_nc = tmp_path / "r.nc"
    code, out, err = run(capsys, *args, "--option", "fail=true", "-o", out_nc)
    assert code == 1
    assert out == ""
    assert_one_error_line(err, "did not converge in 3 iterations")
    assert not out_nc.exists()
    code, _, err = run(capsys, *args, "--option", "colour=red")
    assert code == 1
    assert_one_error_line(err, "unknown parameter(s) ['colour'] for method 'affine-test'")
    code, out, err = run(capsys, *args, "--option", "warn=true", "--json")
    assert code == 0
    assert err.strip() == "granmod: warning: the network cannot carry shear"
    assert json.loads(out)["method"] == "affine-test"
    # Ks/Kn > 1 is flagged by the contact law: a warning line, still a result
    code, out, err = run(capsys, "moduli", path, "--method", "affine-test", "--kn", "1",
                         "--ks-kn", "2", "--json")  # fmt: skip
    assert code == 0
    assert err.startswith("granmod: warning: Ks/Kn up to 2 > 1")
    assert json.loads(out)["diagnostics"]["outside_physical_range"] == 1


def test_moduli_method_not_installed_is_a_clear_error(capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(calculators.METHODS, "ghost", "granmod.calculators.ghost:Ghost")
    path = gio.write_packing(square(1, 1), tmp_path / "sq.nc")
    code, _, err = run(capsys, "moduli", path, "--method", "ghost", "--kn", "1", "--ks-kn", "1")
    assert code == 1
    assert_one_error_line(err, "method 'ghost' is not available")


def test_info_on_a_result_file(capsys, tmp_path, affine):
    path = gio.write_packing(square(2, 2), tmp_path / "sq.nc")
    run(capsys, "moduli", path, "--method", "affine-test", "--kn", "1", "--ks-kn", "0.2",
        "-o", tmp_path / "r.nc")  # fmt: skip
    code, out, _ = run(capsys, "info", tmp_path / "r.nc", "--json")
    assert code == 0
    assert json.loads(out)["stiffness_voigt"][2][2] == pytest.approx(0.1)


# --------------------------------------------------------------------------- progress
class FakeTTY(io.StringIO):
    def isatty(self):
        return True


def test_progress_bar_draws_on_a_terminal_and_clears():
    stream = FakeTTY()
    with ProgressBar("generating", stream=stream, delay=0.0, interval=0.01) as bar:
        bar(0.5)
        time.sleep(0.1)
    text = stream.getvalue()
    assert "granmod: generating [##############..............]  50%" in text
    assert text.endswith("\r\033[K")  # the line is erased at the end


def test_progress_bar_is_silent_off_a_terminal_when_quiet_or_fast():
    for stream, quiet, delay in ((io.StringIO(), False, 0.0), (FakeTTY(), True, 0.0),
                                 (FakeTTY(), False, 5.0)):  # fmt: skip
        with ProgressBar("x", stream=stream, quiet=quiet, delay=delay, interval=0.01) as bar:
            bar(0.3)
            time.sleep(0.05)
        assert stream.getvalue() == ""


def test_progress_bar_without_fraction_shows_elapsed_time():
    bar = ProgressBar("computing moduli (discrete)", stream=FakeTTY())
    assert bar.render() == "granmod: computing moduli (discrete) ... 0 s"
    bar(7)  # clipped to [0, 1]
    assert "100%" in bar.render()


# --------------------------------------------------------------------------- pack
def test_pack_preset_a(capsys, tmp_path):
    out_nc = tmp_path / "A.nc"
    code, out, err = run(capsys, "pack", "--preset", "A", "--seed", "1", "-o", out_nc, "--json")
    assert code == 0, err
    data = json.loads(out)
    assert data["n_particles"] == 144
    assert data["void_ratio"] == pytest.approx(0.202, rel=0.01)
    assert data["coordination"] == pytest.approx(4.54, rel=0.02)
    assert data["attrs"]["seed"] == 1
    p = gio.read_packing(out_nc)
    assert p.summary()["n_contacts"] == data["n_contacts"]
    assert p.attrs["preset"] == "A"
    # same seed, same packing, bit for bit
    code, _, err = run(capsys, "pack", "--preset", "A", "--seed", "1", "-o", tmp_path / "A2.nc")
    assert code == 0, err
    q = gio.read_packing(tmp_path / "A2.nc")
    assert np.array_equal(p.positions, q.positions)
    assert np.array_equal(p.contacts, q.contacts)


def test_pack_radii_spec_and_text_output(capsys, tmp_path):
    args = ["pack", "--radii", "0.105:60,0.21:84", "--void-ratio", "0.202",
            "--coordination", "4.54", "--dim", "2", "--seed", "1",
            "-o", tmp_path / "p.nc"]  # fmt: skip
    code, out, err = run(capsys, *args)
    assert code == 0, err
    assert "(target 0.202)" in out
    assert "(target 4.54)" in out
    # the command is one call of the API
    api = gen.generate_packing(
        gen.parse_radii("0.105:60,0.21:84"), void_ratio=0.202, coordination=4.54, dim=2, seed=1
    )
    p = gio.read_packing(tmp_path / "p.nc")
    assert np.array_equal(p.positions, api.positions)


def test_pack_errors(capsys, tmp_path):
    out_nc = tmp_path / "p.nc"
    code, _, err = run(capsys, "pack", "--preset", "A", "--radii", "0.1:10", "-o", out_nc)
    assert code == 2
    assert_one_error_line(err, "either --preset or --radii")
    code, _, err = run(capsys, "pack", "--radii", "0.1:10", "-o", out_nc)
    assert code == 2
    assert_one_error_line(err, "missing --void-ratio, --coordination")
    # a coordination above what the geometry allows is refused, and nothing is written
    code, _, err = run(capsys, "pack", "--radii", "0.1:30", "--void-ratio", "0.3",
                       "--coordination", "40", "-o", out_nc)  # fmt: skip
    assert code == 1
    assert_one_error_line(err, "coordination")
    code, _, err = run(capsys, "pack", "--radii", "0.1:x", "--void-ratio", "0.3",
                       "--coordination", "4", "-o", out_nc)  # fmt: skip
    assert code == 1
    assert_one_error_line(err)
    assert not out_nc.exists()


# --------------------------------------------------------------------------- subprocess
def test_subprocess_entry_point(tmp_path):
    """The module entry points run as real processes: exit codes, stdout, one-line stderr."""
    path = gio.write_packing(random_packing(n=10, seed=1), tmp_path / "p.nc")
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    ok = subprocess.run(
        [sys.executable, "-m", "granmod.cli", "info", str(path), "--json"],
        capture_output=True, text=True, env=env, check=False,
    )  # fmt: skip
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["n_particles"] == 10
    bad = subprocess.run(
        [sys.executable, "-m", "granmod", "info", str(tmp_path / "missing.nc")],
        capture_output=True, text=True, env=env, check=False,
    )  # fmt: skip
    assert bad.returncode == 1
    assert bad.stdout == ""
    assert_one_error_line(bad.stderr, "no such file")
    version = subprocess.run(
        [sys.executable, "-m", "granmod", "--version"],
        capture_output=True, text=True, env=env, check=False,
    )  # fmt: skip
    assert version.stdout.startswith("granmod ")


def test_moduli_krylov_with_the_dial_options(capsys, tmp_path):
    path = tmp_path / "p.nc"
    gio.write_packing(random_packing(seed=3), path)
    args = ("moduli", path, "--method", "krylov", "--kn", "1", "--ks-kn", "0.1", "--no-fields")
    code, out, err = run(capsys, *args, "--option", "rtol=1e-3", "--json")
    assert code == 0, err
    res = json.loads(out)
    assert res["diagnostics"]["upper_bound"] is True
    assert 0 <= res["diagnostics"]["error_estimate"] <= 1e-3
    code, out, err = run(capsys, *args, "--option", "iterations=0", "--json")
    assert code == 0, err
    assert json.loads(out)["diagnostics"]["iterations"] == 0
    code, out, err = run(capsys, *args, "--option", "preconditioner=jacobi", "--json")
    assert code == 0, err
    assert json.loads(out)["diagnostics"]["preconditioner"] == "jacobi"
