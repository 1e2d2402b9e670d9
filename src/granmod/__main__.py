"""``python -m granmod``: the command line (:mod:`granmod.cli`)."""

import os
import sys

try:
    from .cli import run
except KeyboardInterrupt:  # pragma: no cover - an interrupt within the first milliseconds
    # os._exit, not sys.exit: see granmod.cli.exit_interrupted (not importable here)
    print("granmod: error: interrupted", file=sys.stderr, flush=True)
    os._exit(130)

run()
