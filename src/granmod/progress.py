"""Progress of long computations, reported to whoever listens (the CLI's progress bar).

A calculator that iterates calls :func:`report` with a short status line (e.g. the
iteration and the estimated error); nothing happens unless a listener was installed with
:func:`reporting`, so library users pay nothing and see nothing.

Examples
--------
>>> lines = []
>>> with reporting(lines.append):
...     report("iteration 1")
>>> lines
['iteration 1']
>>> report("unheard")  # no listener: a no-op
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

_LISTENERS: list[Callable[[str], None]] = []


@contextmanager
def reporting(listener: Callable[[str], None]) -> Iterator[None]:
    """Send the status lines of :func:`report` to ``listener`` within the block."""
    _LISTENERS.append(listener)
    try:
        yield
    finally:
        _LISTENERS.remove(listener)


def report(status: str) -> None:
    """Pass ``status`` (one short line) to the innermost listener, if any."""
    if _LISTENERS:
        _LISTENERS[-1](status)


__all__ = ["report", "reporting"]
