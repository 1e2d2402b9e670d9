"""Smaller usability points of the command line and the docs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from granmod import io as gio
from granmod.calculators import METHODS
from granmod.calculators.base import TINY_KS_KN, Calculator
from granmod.cli import main
from granmod.errors import SolverError
from granmod.lattices import square
from granmod.laws import LinearContactLaw

ROOT = Path(__file__).resolve().parents[1]


class _SingularCalculator(Calculator):
    """Fails as a sparse direct solver does on a matrix singular to round-off."""

    name = "singular-test"

    def calculate(self, packing, strains):
        raise SolverError("PARDISO phase 12 failed: error code -4")


@pytest.mark.parametrize("ratio", [1e-20, 1e-14])
def test_tiny_ks_kn_solver_failure_says_what_to_do(ratio):
    calc = _SingularCalculator(LinearContactLaw.from_ratio(1.0, ratio))
    with pytest.raises(SolverError) as info:
        calc.compute(square(2, 2))
    msg = str(info.value)
    assert f"singular to round-off at Ks/Kn = {ratio:.3g}" in msg
    assert "use Ks/Kn = 0 for frictionless contacts" in msg
    assert ratio < TINY_KS_KN


def test_other_solver_failures_pass_unchanged():
    calc = _SingularCalculator(LinearContactLaw.from_ratio(1.0, 0.1))
    with pytest.raises(SolverError, match=r"^PARDISO phase 12 failed"):
        calc.compute(square(2, 2))


def test_the_contact_law_and_its_unit_are_printed(capsys, tmp_path):
    src = gio.write_packing(square(2, 2), tmp_path / "p.nc")
    args = ["moduli", str(src), "--method", "uniform", "--kn", "1750", "--ks-kn", "0.1"]
    assert main([*args, "--stiffness-unit", "kN/m"]) == 0
    out = capsys.readouterr().out
    assert "contact law: Kn 1750 kN/m, Ks 175 kN/m" in out
    assert main([*args, "--json"]) == 0
    law = json.loads(capsys.readouterr().out)["contact_law"]
    assert law["unit"] == "N/m"
    np.testing.assert_allclose([law["kn"], law["ks"]], [1750.0, 175.0])


def test_cli_docs_are_final_and_name_every_method():
    text = (ROOT / "docs" / "cli.md").read_text()
    assert "draft" not in text.splitlines()[0].lower()
    for method in METHODS:
        assert f"`{method}`" in text, method
