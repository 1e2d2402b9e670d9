"""``python -m granmod``: the command line (:mod:`granmod.cli`)."""

import sys

from .cli import main

sys.exit(main())
