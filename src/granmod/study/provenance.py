"""Provenance of study results: the git commit, the code fingerprints, the attributes.

:func:`code_fingerprint` hashes the granmod modules a piece of code imports (transitively,
lazy imports inside functions included), normalised through the syntax tree: comments,
docstrings and formatting do not change it. The workflow gives each rule the fingerprint of
its own script, so that an edit reruns exactly the rules whose code it can change.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import os
import re
import subprocess
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from .grid import PRIMARY_MODULUS, REFERENCE


def git_commit(path: str | Path | None = None) -> str:
    """The git commit of the granmod source tree (``-dirty`` if modified), or ``unknown``."""
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=where,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return sha + ("-dirty" if dirty else "")


#: The granmod package directory (the root of the module names of :func:`module_closure`).
PACKAGE_ROOT = Path(__file__).resolve().parents[1]


_MODULE_REF = re.compile(r"(granmod(?:\.\w+)+)(?::\w+)?")


def _module_file(name: str, root: Path) -> Path | None:
    """The source file of granmod module ``name`` (``granmod.x.y``), or None."""
    parts = name.split(".")[1:]
    base = root.joinpath(*parts)
    for f in (base.with_suffix(".py"), base / "__init__.py"):
        if f.is_file():
            return f
    return None


def _imported(tree: ast.AST, name: str, is_package: bool, root: Path) -> set[str]:
    """The granmod modules imported anywhere in ``tree`` (module ``name``), lazy imports too.

    ``from granmod.pkg import sub`` counts the submodule ``sub`` only (not ``pkg``'s own
    ``__init__``) when ``sub`` is a module; otherwise ``pkg`` itself. String constants that
    name a granmod module (``"granmod.calculators.discrete:DiscreteCalculator"``, the
    registries imported on demand through :func:`importlib.import_module`) count too.
    """
    package = name if is_package else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            m = _MODULE_REF.fullmatch(node.value)
            if m and _module_file(m.group(1), root) is not None:
                out.add(m.group(1))
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split(".")[0] == "granmod")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "granmod":
                continue
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.add(sub if _module_file(sub, root) is not None else mod)
    return out


def _normalised(tree: ast.Module) -> str:
    """The syntax tree without docstrings, dumped: comments and layout do not show."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
            body = node.body
            if (
                body
                and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)
            ):
                node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, annotate_fields=False)


def _cache_file() -> Path:
    """The on-disk cache of :func:`_parsed` (``$XDG_CACHE_HOME/granmod``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "granmod" / "module_digests.json"


@functools.lru_cache(maxsize=1)
def _disk_cache() -> dict[str, list[Any]]:
    try:
        return dict(json.loads(_cache_file().read_text()))
    except (OSError, ValueError):
        return {}


def _save_disk_cache() -> None:
    """Write the cache (best effort: an unwritable cache only costs time)."""
    f = _cache_file()
    try:
        f.parent.mkdir(parents=True, exist_ok=True)
        tmp = f.with_name(f"{f.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(_disk_cache()))
        os.replace(tmp, f)
    except OSError:
        pass


def _parsed(f: Path, name: str, root: Path) -> tuple[set[str], str]:
    """(imported granmod modules, digest of the normalised syntax tree) of file ``f``.

    Cached on disk under the SHA-256 of the file's bytes, its module name and the Python
    version (the syntax tree's form), so a cached entry cannot belong to other source.
    """
    raw = f.read_bytes()
    key = hashlib.sha256(
        raw + b"\0" + name.encode() + b"\0" + sys.version.encode() + str(root).encode()
    ).hexdigest()
    cache = _disk_cache()
    if key not in cache:
        tree = ast.parse(raw, filename=str(f))
        deps = _imported(tree, name, f.name == "__init__.py", root)
        digest = hashlib.sha256(_normalised(tree).encode()).hexdigest()
        cache[key] = [sorted(deps), digest]
        _save_disk_cache()
    deps, digest = cache[key]
    return set(deps), str(digest)


def module_closure(entry: str | Path | Iterable[str], root: Path | None = None) -> dict[str, str]:
    """The granmod modules a script or module needs, each with its normalised source.

    Parameters
    ----------
    entry : path or module names
        A Python file (a workflow script) or granmod module names (``granmod.study.jobs``).
    root : Path, optional
        The granmod package directory (default: the imported package's).

    Returns
    -------
    dict
        Module name -> SHA-256 of its syntax tree (without docstrings), for every granmod
        module reached through imports, ``granmod`` itself always included.
    """
    root = PACKAGE_ROOT if root is None else Path(root)
    todo: list[str] = ["granmod"]
    if isinstance(entry, Path) or (isinstance(entry, str) and entry.endswith(".py")):
        path = Path(entry)
        todo += sorted(_imported(ast.parse(path.read_text()), "__main__", False, root))
    elif isinstance(entry, str):
        todo.append(entry)
    else:
        todo += list(entry)
    seen: dict[str, str] = {}
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        f = _module_file(name, root)
        if f is None:
            raise ValueError(f"module_closure: no granmod module {name!r} under {root}")
        deps, seen[name] = _parsed(f, name, root)
        todo += sorted(deps - set(seen))
    return dict(sorted(seen.items()))


@functools.lru_cache(maxsize=64)
def code_fingerprint(entry: str | Path | tuple[str, ...], root: Path | None = None) -> str:
    """SHA-256 (16 hex digits) of the granmod code that ``entry`` runs, with the version.

    ``entry`` is a workflow script or granmod module names (see :func:`module_closure`).
    The hash covers the syntax trees of the modules reached through imports, so an edited
    comment or docstring leaves it unchanged, while a changed expression in any module the
    entry can execute changes it.

    Examples
    --------
    >>> fp = code_fingerprint(("granmod.study.sources",))
    >>> len(fp), fp == code_fingerprint(("granmod.study.sources",))
    (16, True)
    """
    from .. import __version__

    h = hashlib.sha256(__version__.encode())
    for name, dump in module_closure(entry, root).items():
        h.update(name.encode() + b"\0" + dump.encode() + b"\0")
    return h.hexdigest()[:16]


def source_fingerprint() -> str:
    """:func:`code_fingerprint` of the whole granmod package (the study's provenance)."""
    names = (
        ".".join(("granmod", *f.relative_to(PACKAGE_ROOT).with_suffix("").parts))
        for f in sorted(PACKAGE_ROOT.rglob("*.py"))
    )
    return code_fingerprint(tuple(n.removesuffix(".__init__") for n in names))


def provenance(
    *,
    study: str,
    config: Mapping[str, Any] | None,
    seeds: Sequence[int],
    first: Any = None,
) -> dict[str, Any]:
    """Global attributes of the study dataset: who computed it, from what."""
    from .. import __version__

    attrs: dict[str, Any] = {
        "title": f"granmod study {study!r}",
        "study": study,
        "granmod_version": __version__,
        "git_commit": git_commit(),
        "granmod_source_sha256": source_fingerprint(),
        "config": json.dumps(config or {}, sort_keys=True, default=str),
        "seeds": json.dumps([int(s) for s in seeds]),
        "reference_method": REFERENCE,
        "primary_modulus": PRIMARY_MODULUS,
        "Conventions": "CF-1.8 (units, long_name)",
        "source": "Misra & Chang, effective elastic moduli of heterogeneous granular solids",
    }
    if first is not None:
        for key in ("dim", "length_unit", "stiffness_unit"):
            if key in first.attrs:
                attrs[key] = first.attrs[key]
    return attrs
