"""The habits the tools enforce: ruff (style, complexity, argument counts, numpydoc
docstrings) on src/ and tests/, and mypy on src/ (the package ships ``py.typed``).

Both tools are in the ``test`` extras, so a missing tool fails here rather than skipping.
The configuration is pyproject.toml's ``[tool.ruff]`` and ``[tool.mypy]``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=cwd, capture_output=True, text=True, check=False
    )


def test_package_ships_py_typed():
    assert (ROOT / "src" / "granmod" / "py.typed").is_file()


def test_ruff_is_clean():
    proc = _run("ruff", "check", "src", "tests")
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_ruff_format_is_clean():
    proc = _run("ruff", "format", "--check", "src", "tests")
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.slow
def test_mypy_is_clean(tmp_path):
    proc = _run("mypy", "--cache-dir", str(tmp_path / "mypy_cache"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Success" in proc.stdout
