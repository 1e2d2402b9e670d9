"""What only the Snakemake workflow uses: config messages, rule fingerprints, script logs.

The rules (``workflow/rules/common.smk``) and the scripts (``workflow/scripts``) import this
module by name: Snakemake puts a script's folder on ``sys.path``, and ``common.smk`` puts
this folder there for the rules.
"""

from __future__ import annotations

import contextlib
import os
import sys
import traceback
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

#: Name of the rules' parameter that carries the code fingerprint of the rule's script.
SOURCE_PARAM = "granmod_source"
#: This folder: the workflow scripts.
SCRIPTS = Path(__file__).resolve().parent


_FINGERPRINTS: dict[str, str] = {}


def rule_fingerprint(script: str) -> str:
    """Fingerprint of the granmod code that workflow script ``script`` runs.

    :func:`granmod.study.provenance.code_fingerprint` of ``workflow/scripts/<script>``:
    the modules the script imports, transitively. A rule passes it as the parameter
    :data:`SOURCE_PARAM`, so Snakemake (whose default rerun triggers include ``params``)
    reruns the rule's jobs when granmod code they execute changes, and only then: an
    edited comment reruns nothing, an edited contact law reruns the solves but not the
    packings. (Snakemake's own ``code`` trigger covers the script file itself.)
    """
    if script not in _FINGERPRINTS:
        from granmod.study.provenance import code_fingerprint

        _FINGERPRINTS[script] = code_fingerprint(SCRIPTS / script)
    return _FINGERPRINTS[script]


def script_params(params: Mapping[str, Any]) -> dict[str, Any]:
    """A rule's ``params`` without the fingerprint (what a script's ``main`` takes)."""
    return {k: v for k, v in params.items() if k != SOURCE_PARAM}


def config_error_message(exc: BaseException) -> str:
    """One readable line naming the config key of a schema validation error.

    ``exc`` is the error :func:`snakemake.utils.validate` raised (a ``WorkflowError``
    wrapping a ``jsonschema.ValidationError``) or the ``ValidationError`` itself.
    """
    import jsonschema

    err = None
    seen: BaseException | None = exc
    while seen is not None and err is None:  # the error itself, its args, cause or context
        if isinstance(seen, jsonschema.ValidationError):
            err = seen
        for arg in getattr(seen, "args", ()):
            if err is None and isinstance(arg, jsonschema.ValidationError):
                err = arg
        seen = seen.__cause__ or seen.__context__
    if err is None:
        return f"config error: {exc}"
    best = jsonschema.exceptions.best_match([err, *err.context]) if err.context else err
    where = ".".join(str(p) for p in best.absolute_path) or "<top level>"
    if best.validator == "additionalProperties":
        extra = sorted(set(best.instance) - set(best.schema.get("properties", {})))
        allowed = sorted(best.schema.get("properties", {}))
        keys = ", ".join(f"{where}.{k}" if best.absolute_path else k for k in extra)
        msg = f"unknown key(s) {keys}" + (f"; allowed: {allowed}" if allowed else "")
        return f"config error at {keys}: {msg}"
    return f"config error at {where}: {best.message}"


class logging_to:
    """Send stderr (warnings, tracebacks) of a workflow script to its log file."""

    def __init__(self, path: str | os.PathLike[str] | None) -> None:
        self.path = path
        self._stack = contextlib.ExitStack()
        self._file: Any = None

    def __enter__(self) -> logging_to:
        if self.path:
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
            self._file = self._stack.enter_context(open(self.path, "w"))
            self._stack.enter_context(contextlib.redirect_stderr(self._file))
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc is not None and self._file is not None:
            traceback.print_exception(exc_type, exc, tb, file=self._file)
        self._stack.close()
        return False


def run_script(smk: Any, main: Callable[..., Any]) -> None:
    """Run a script's ``main(input, output, **params)`` with its log as stderr.

    ``smk`` is the ``snakemake`` object Snakemake injects. On failure, the error line on
    the terminal names the log file (the traceback is in the log).
    """
    log = smk.log[0] if smk.log else None
    try:
        with logging_to(log):
            main(smk.input, smk.output, **script_params(smk.params))
    except Exception as exc:
        where = f" (log: {log})" if log else ""
        print(f"granmod: {type(exc).__name__}: {exc}{where}", file=sys.stderr)
        raise
