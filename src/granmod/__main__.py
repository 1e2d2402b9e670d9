"""``python -m granmod``: the command line (:mod:`granmod.cli`)."""

import sys

try:
    from .cli import run
except KeyboardInterrupt:  # pragma: no cover - an interrupt within the first milliseconds
    print("granmod: error: interrupted", file=sys.stderr)
    sys.exit(130)

run()
