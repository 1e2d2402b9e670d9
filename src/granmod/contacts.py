"""Contact detection from geometry in a periodic cell.

Pairs whose surface gap ``|l| - R_a - R_b`` is at most ``gap_tolerance * (R_a + R_b)``
become bonded contacts, with the integer image shift of ``b`` that gives the shortest branch
vector (and every other image within reach, for cells small against the particles).
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import PackingError
from .periodic import wrap_into_cell

#: Largest number of periodic images searched along a lattice vector.
MAX_IMAGE_REACH = 64


def candidate_pairs(
    positions: ArrayLike, cell: ArrayLike, cutoff: float
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """All pairs ``(a, b, shift)`` with ``|x_b + H s - x_a| <= cutoff``, each once.

    Parameters
    ----------
    positions : (N, d) array_like
        Centres inside the cell.
    cell : (d, d) array_like
        Cell matrix ``H`` (lattice vectors as columns).
    cutoff : float
        Largest centre distance.

    Returns
    -------
    a, b : (P,) int arrays
        Particle indices, ``a <= b``.
    shifts : (P, d) int array
        Image shift of ``b``; for ``a == b`` only one of ``s`` and ``-s`` is kept.
    """
    # imported here: scipy.spatial (KD-trees, Qhull, distances) is a large import that a
    # packing read with its stored contacts (every `granmod moduli` run) never needs
    from scipy.spatial import cKDTree

    x = np.asarray(positions, dtype=float)
    H = np.asarray(cell, dtype=float)
    n, d = x.shape
    y, image = wrap_into_cell(x, H)  # positions = y + image @ H.T
    orth = np.allclose(H, np.diag(np.diag(H)))
    L = np.diag(H)
    # fast path: orthogonal box larger than twice the cutoff -> periodic KD-tree
    if orth and np.all(L > 2.0 * cutoff) and n > 1:
        tree = cKDTree(y, boxsize=L)
        pairs = tree.query_pairs(cutoff, output_type="ndarray")
        a, b = pairs[:, 0], pairs[:, 1]
        dl = y[b] - y[a]
        img = -np.round(dl / L).astype(np.int64)
        shifts = img - image[b] + image[a]  # relative to the stored (unwrapped) positions
        lo = np.minimum(a, b)
        hi = np.maximum(a, b)
        shifts = np.where((a > b)[:, None], -shifts, shifts)
        return lo.astype(np.int64), hi.astype(np.int64), shifts
    # general path: enumerate images within reach
    widths = 1.0 / np.linalg.norm(np.linalg.inv(H), axis=1)  # distances between lattice planes
    with np.errstate(all="ignore"):
        reach_f = np.ceil(cutoff / widths) + 1
    if not np.all(reach_f <= MAX_IMAGE_REACH):
        raise PackingError(
            f"contact search reach {cutoff:.6g} spans more than {MAX_IMAGE_REACH} periodic "
            f"images of the cell (plane spacings {widths.tolist()}): particles too large for it"
        )
    reach = reach_f.astype(int)
    tree = cKDTree(y)
    A, B, S = [], [], []
    for image_shift in itertools.product(*[range(-r, r + 1) for r in reach]):
        s = np.array(image_shift, dtype=np.int64)
        t = cKDTree(y + H @ s)
        pairs = tree.sparse_distance_matrix(t, cutoff, output_type="ndarray")
        if pairs.size == 0:
            continue
        a, b = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
        if not np.any(s):
            keep = a < b
        else:
            first = s[np.flatnonzero(s)[0]]
            keep = (a < b) | ((a == b) & (first > 0))
        A.append(a[keep])
        B.append(b[keep])
        S.append(np.broadcast_to(s, (int(keep.sum()), d)))
    if not A:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, d), np.int64)
    a, b, shift = np.concatenate(A), np.concatenate(B), np.concatenate(S)
    return a, b, shift - image[b] + image[a]


def find_contacts(
    positions: ArrayLike, radii: ArrayLike, cell: ArrayLike, gap_tolerance: float = 0.0
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Bonded contacts from geometry: pairs with gap ``<= gap_tolerance * (R_a + R_b)``.

    Parameters
    ----------
    positions : (N, d) array_like
        Particle centres.
    radii : (N,) array_like
        Radii.
    cell : (d,) or (d, d) array_like
        Box lengths or cell matrix.
    gap_tolerance : float
        Largest accepted gap relative to ``R_a + R_b`` (0: touching or overlapping only).

    Returns
    -------
    contacts : (M, 2) int array
    shifts : (M, d) int array

    Examples
    --------
    >>> c, s = find_contacts([[0.5, 0.5]], [0.5], [1.0, 1.0])
    >>> c.tolist(), s.tolist()
    ([[0, 0], [0, 0]], [[0, 1], [1, 0]])
    """
    x = np.asarray(positions, dtype=float)
    r = np.asarray(radii, dtype=float)
    H = np.asarray(cell, dtype=float)
    if H.ndim == 1:
        H = np.diag(H)
    if gap_tolerance < 0 or not np.isfinite(gap_tolerance):
        raise PackingError(f"gap_tolerance must be a non-negative number, got {gap_tolerance}")
    cutoff = 2.0 * r.max() * (1.0 + gap_tolerance) * (1 + 1e-12)
    a, b, s = candidate_pairs(x, H, cutoff)
    dist = np.linalg.norm(x[b] + s @ H.T - x[a], axis=1)
    keep = dist <= (r[a] + r[b]) * (1.0 + gap_tolerance) * (1 + 1e-12)
    con = np.stack([a[keep], b[keep]], axis=1)
    s = s[keep]
    order = np.lexsort((*s.T[::-1], con[:, 1], con[:, 0]))
    return con[order], s[order]


#: Overlap (relative to ``R_a + R_b``) from which two particles without a bond count as
#: overlapping: round-off of touching pairs stays far below it.
OVERLAP_TOLERANCE = 1e-6


def _canonical_keys(
    a: NDArray[np.int64], b: NDArray[np.int64], shifts: NDArray[np.int64]
) -> NDArray[np.int64]:
    """(P, 2 + d) keys ``(min, max, shift from min to max)`` of bonds.

    A bond to a particle's own image is oriented so that its first non-zero shift is positive.
    """
    swap = a > b
    s = np.where(swap[:, None], -shifts, shifts)
    if s.shape[0]:
        first = s[np.arange(s.shape[0]), np.argmax(s != 0, axis=1)]
        s = np.where(((a == b) & (first < 0))[:, None], -s, s)
    return np.column_stack([np.minimum(a, b), np.maximum(a, b), s]).astype(np.int64)


def unbonded_overlaps(
    positions: ArrayLike,
    radii: ArrayLike,
    cell: ArrayLike,
    contacts: ArrayLike,
    shifts: ArrayLike,
    tolerance: float = OVERLAP_TOLERANCE,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]:
    """Pairs of particles that overlap by more than ``tolerance * (R_a + R_b)`` without a bond.

    Parameters
    ----------
    positions, radii, cell
        The particles and the cell (box lengths or cell matrix).
    contacts : (M, 2) array_like of int
        The bonded contacts.
    shifts : (M, d) array_like of int
        Their image shifts.
    tolerance : float
        Smallest relative overlap counted.

    Returns
    -------
    pairs : (P, 2) int array
        Particle indices ``a <= b`` of each overlapping pair without a bond.
    shifts : (P, d) int array
        Image shift of ``b``.
    overlap : (P,) float array
        Overlap ``R_a + R_b - |l|`` relative to ``R_a + R_b`` (1 for coincident centres).

    Examples
    --------
    >>> pairs, _, ov = unbonded_overlaps([[0.2, 0.5], [0.2, 0.5]], [0.1, 0.1], [1.0, 1.0],
    ...                                  np.zeros((0, 2), int), np.zeros((0, 2), int))
    >>> pairs.tolist(), ov.tolist()
    ([[0, 1]], [1.0])
    """
    x = np.asarray(positions, dtype=float)
    r = np.asarray(radii, dtype=float)
    H = np.asarray(cell, dtype=float)
    if H.ndim == 1:
        H = np.diag(H)
    con = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    sh = np.asarray(shifts, dtype=np.int64).reshape(con.shape[0], x.shape[1])
    a, b, s = candidate_pairs(x, H, 2.0 * r.max())
    dist = np.linalg.norm(x[b] + s @ H.T - x[a], axis=1)
    rel = 1.0 - dist / (r[a] + r[b])
    keep = rel > tolerance
    a, b, s, rel = a[keep], b[keep], s[keep], rel[keep]
    if a.size == 0:
        return np.zeros((0, 2), np.int64), s, rel
    found = _canonical_keys(a, b, s)
    bonded = _canonical_keys(con[:, 0], con[:, 1], sh)
    _, inv = np.unique(np.concatenate([bonded, found]), axis=0, return_inverse=True)
    inv = inv.ravel()
    is_bonded = np.isin(inv[bonded.shape[0] :], inv[: bonded.shape[0]])
    new = ~is_bonded
    order = np.argsort(-rel[new], kind="stable")
    return np.column_stack([a[new], b[new]])[order], s[new][order], rel[new][order]


def same_contacts(
    contacts: ArrayLike, shifts: ArrayLike, other: ArrayLike, other_shifts: ArrayLike
) -> bool:
    """Whether two contact lists hold the same bonds (in any order and orientation).

    Examples
    --------
    >>> same_contacts([[0, 1]], [[1, 0]], [[1, 0]], [[-1, 0]])
    True
    """
    keys = []
    for c, s in ((contacts, shifts), (other, other_shifts)):
        c = np.asarray(c, dtype=np.int64).reshape(-1, 2)
        s = np.asarray(s, dtype=np.int64).reshape(c.shape[0], -1)
        k = _canonical_keys(c[:, 0], c[:, 1], s)
        keys.append(k[np.lexsort(k.T[::-1])] if k.shape[0] else k)
    return keys[0].shape == keys[1].shape and bool(np.array_equal(keys[0], keys[1]))
