"""Sums along the paths of a rooted spanning tree (compiled where numba is installed).

The reduction of a periodic network (:func:`granmod.calculators.discrete.reduce_network`)
unwraps every piece along a breadth-first spanning tree: a particle's image is the sum of
the lattice steps of the tree edges from the root to it. Compiled, one pass over the nodes
in breadth-first order (every parent before its children); the numpy twin doubles the
pointers instead (``log2`` of the tree's depth rounds of gathers over every node: on a
packing of 10^6 disks, 10 rounds, 0.8 s against 0.03 s). Both sum integers: the same
result to the bit. The compiled pass serves trees from :data:`COMPILED_MIN_NODES` nodes, so
that a small job neither imports numba nor compiles; ``GRANMOD_NO_NUMBA=1`` forces the numpy
twin everywhere (:mod:`granmod._fire`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["COMPILED_MIN_NODES", "path_sums"]

#: Nodes from which :func:`path_sums` takes the compiled pass (below, the doubling takes
#: milliseconds).
COMPILED_MIN_NODES = 100_000


def _path_sums_np(
    order: NDArray[np.int64], parent: NDArray[np.int64], step: NDArray[np.int64]
) -> NDArray[np.int64]:
    """Pointer doubling: ``w <- w + w[parent]``, ``parent <- parent[parent]`` to the roots."""
    del order  # the doubling needs no order
    w = step.copy()
    par = parent.copy()
    while np.any(par != par[par]):
        w = w + w[par]
        par = par[par]
    return w


def _path_sums_nb(
    order: NDArray[np.int64], parent: NDArray[np.int64], step: NDArray[np.int64]
) -> NDArray[np.int64]:  # pragma: no cover - compiled (the numpy twin is tested against it)
    """One pass in ``order``: ``w[v] = w[parent[v]] + step[v]``."""
    w = step.copy()
    for v in order:
        p = parent[v]
        if p != v:
            for k in range(step.shape[1]):
                w[v, k] = w[p, k] + step[v, k]
    return w


@functools.lru_cache(maxsize=1)
def _compiled() -> Callable[..., Any] | None:
    """The compiled pass (numba imported on first use), or None without numba."""
    from ._fire import HAVE_NUMBA, numba

    return numba.njit(cache=True, nogil=True)(_path_sums_nb) if HAVE_NUMBA else None


def path_sums(
    order: NDArray[np.int64], parent: NDArray[np.int64], step: NDArray[np.int64]
) -> NDArray[np.int64]:
    """(n, d) the sum of ``step`` over the path from its root to every node of a forest.

    Parameters
    ----------
    order : (m,) int array
        The nodes reached from the roots, every parent before its children (e.g.
        :func:`scipy.sparse.csgraph.breadth_first_order`); the others are roots.
    parent : (n,) int array
        Every node's parent, a root its own.
    step : (n, d) int array
        The step of the edge from a node's parent to it (0 at a root).
    """
    kernel = _compiled() if parent.shape[0] >= COMPILED_MIN_NODES else None
    if kernel is None:
        return _path_sums_np(order, parent, step)
    return np.asarray(kernel(np.asarray(order, np.int64), parent, step))
