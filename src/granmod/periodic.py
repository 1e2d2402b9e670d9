"""The periodic cell: wrapping positions into it (the one place that does).

A cell matrix ``H`` (``d x d``) holds the cell vectors as columns; a point ``x`` has the
fractional coordinates ``f = H^-1 x`` and lies in the cell when ``0 <= f < 1`` in every
component. Packings, the contact search, the generator and the tessellation all wrap
through :func:`wrap_into_cell`, so that "inside the cell" means the same everywhere.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["wrap_into_cell"]

#: Rounds of the round-off repair in :func:`wrap_into_cell` (one suffices in practice).
_REPAIR_ROUNDS = 3


def _floor_fractional(x: NDArray[np.float64], H: NDArray[np.float64]) -> NDArray[np.int64]:
    return np.floor(np.linalg.solve(H, x.T).T).astype(np.int64)


def wrap_into_cell(
    positions: ArrayLike, cell: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Positions wrapped into the periodic cell, and the cell image each came from.

    Parameters
    ----------
    positions : (N, d) array_like
        Points, in the length unit of ``cell``; finite, and within ``2**31`` cells of it.
    cell : (d, d) array_like
        Cell matrix, cell vectors as columns (non-singular).

    Returns
    -------
    wrapped : (N, d) ndarray of float
        ``positions - image @ cell.T``; the fractional coordinates of every row lie in
        ``[0, 1)`` *as computed* (``floor(solve(cell, wrapped)) == 0``), so wrapping again
        changes nothing. Rows already inside the cell are returned bit for bit. A coordinate
        that round-off leaves at the far face is put on the near face instead.
    image : (N, d) ndarray of int64
        The integer cell image of every point: ``positions = wrapped + image @ cell.T`` up to
        round-off. A branch vector ``x_b + H s - x_a`` of the unwrapped positions is
        ``y_b + H (s + image_b - image_a) - y_a`` of the wrapped ones.

    Examples
    --------
    >>> import numpy as np
    >>> y, image = wrap_into_cell([[1.25, -0.5]], np.eye(2))
    >>> y.tolist(), image.tolist()
    ([[0.25, 0.5]], [[1, -1]])
    """
    x = np.array(positions, dtype=float, copy=True)
    H = np.asarray(cell, dtype=float)
    image = _floor_fractional(x, H)
    rows = np.flatnonzero(np.any(image != 0, axis=1))
    if rows.size == 0:
        return x, image
    frac = np.linalg.solve(H, x[rows].T).T - image[rows]
    img = image[rows]
    for _ in range(_REPAIR_ROUNDS):
        edge = frac >= 1.0
        frac[edge] = 0.0
        img[edge] += 1
        y = frac @ H.T
        check = _floor_fractional(y, H)
        if not np.any(check != 0):
            break
        img[check > 0] += 1
        frac[check != 0] = 0.0
    x[rows] = y
    image[rows] = img
    return x, image
