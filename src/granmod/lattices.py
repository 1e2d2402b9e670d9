"""Regular periodic lattices of equal disks and spheres: the analytic test cases.

With linear springs and free rotations (docs/theory.md §11): hexagonal ``K = (sqrt 3 / 2) Kn``,
``G = (sqrt 3 / 4)(Kn + Ks)``; square ``C11 = Kn``, ``C12 = 0``, ``C66 = Ks / 2``; in both
the uniform-strain estimate is exact.
"""

from __future__ import annotations

import numpy as np

from .contacts import find_contacts
from .packing import Packing


def _lattice(basis: np.ndarray, cell: np.ndarray, reps: tuple[int, ...], radius: float) -> Packing:
    d = cell.shape[0]
    grid = np.stack(np.meshgrid(*[np.arange(r) for r in reps], indexing="ij"), -1).reshape(-1, d)
    pos = (grid[:, None, :] @ cell.T + basis[None]).reshape(-1, d)
    H = cell * np.asarray(reps)[None, :]
    con, shifts = find_contacts(pos, np.full(len(pos), radius), H, gap_tolerance=1e-9)
    return Packing(pos, np.full(len(pos), radius), H, con, shifts, length_unit="1")


def hexagonal(nx: int = 2, ny: int = 1, radius: float = 0.5) -> Packing:
    """Hexagonal (triangular) lattice of touching disks, ``2 nx * ny`` disks, z = 6."""
    a = 2.0 * radius
    cell = np.array([[a, 0.0], [0.0, np.sqrt(3.0) * a]])
    basis = np.array([[0.25 * a, 0.25 * np.sqrt(3) * a], [0.75 * a, 0.75 * np.sqrt(3) * a]])
    return _lattice(basis, cell, (nx, ny), radius)


def square(nx: int = 1, ny: int = 1, radius: float = 0.5) -> Packing:
    """Square lattice of touching disks, ``nx * ny`` disks, z = 4."""
    a = 2.0 * radius
    return _lattice(np.array([[0.5 * a, 0.5 * a]]), np.eye(2) * a, (nx, ny), radius)


def simple_cubic(n: int = 1, radius: float = 0.5) -> Packing:
    """Simple cubic lattice of touching spheres, ``n**3`` spheres, z = 6."""
    a = 2.0 * radius
    return _lattice(np.array([[0.5 * a] * 3]), np.eye(3) * a, (n, n, n), radius)


def fcc(n: int = 1, radius: float = 0.5) -> Packing:
    """Face-centred cubic lattice of touching spheres, ``4 n**3`` spheres, z = 12."""
    a = 2.0 * np.sqrt(2.0) * radius
    basis = (np.array([[0, 0, 0], [0, 0.5, 0.5], [0.5, 0, 0.5], [0.5, 0.5, 0]]) + 0.25) * a
    return _lattice(basis, np.eye(3) * a, (n, n, n), radius)
