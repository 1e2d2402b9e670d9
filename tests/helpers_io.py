"""Small packings shared by the io, CLI and fuzz tests (imported, not a conftest plugin)."""

from __future__ import annotations

import numpy as np

from granmod.contacts import find_contacts
from granmod.packing import Packing


def random_packing(
    n: int = 12,
    dim: int = 2,
    seed: int = 0,
    tol: float = 0.25,
    cell: np.ndarray | None = None,
    attrs: dict | None = None,
) -> Packing:
    """A small random periodic packing with contacts at gaps up to ``tol`` (R_a + R_b).

    Radii are chosen so that the solid fraction is about 0.6 and each particle has a few
    neighbours within the tolerance: a valid, irregular packing to round-trip.
    """
    rng = np.random.default_rng(seed)
    H = np.eye(dim) * 3.0 if cell is None else np.asarray(cell, float)
    frac = rng.random((n, dim))
    pos = frac @ H.T
    vol = abs(np.linalg.det(H))
    r0 = (0.6 * vol / n / (np.pi if dim == 2 else 4.0 / 3.0 * np.pi)) ** (1.0 / dim)
    radii = r0 * rng.uniform(0.8, 1.2, n)
    con, shifts = find_contacts(pos, radii, H, tol)
    # keep only contacts within the tolerance in both directions (overlaps too)
    p = Packing(pos, radii, H, gap_tolerance=10.0)
    p = p.with_contacts(con, shifts)
    keep = np.abs(p.gaps) <= tol * (radii[con[:, 0]] + radii[con[:, 1]])
    return Packing(
        pos,
        radii,
        H,
        con[keep],
        shifts[keep],
        gap_tolerance=tol,
        length_unit="mm",
        attrs=attrs or {},
    )
