"""The version of granmod, the one place it is written (pyproject.toml reads it from here).

Kept out of :mod:`importlib.metadata`, whose import (45 ms) every small job would pay.
"""

__version__ = "0.1.0"
