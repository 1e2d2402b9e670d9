"""Shared packing builders of the test suite (the one place tests build packings).

Regular lattices come from :mod:`granmod.lattices`, random jammed packings from
:mod:`granmod.generate`, bond-diluted lattice networks from :mod:`granmod.synthetic`. The
builders here add what the tests need beyond those:

* :func:`perturbed_lattice`: a library lattice with jittered centres, polydisperse radii and
  bonds from geometry (optionally diluted): irregular, fully connected, cheap. The named
  forms :func:`disk_network` (hexagonal base) and :func:`sphere_network` (fcc base) are what
  most method tests use.
* :func:`random_packing`: random positions with the contacts that happen to fall within a
  gap tolerance: an irregular packing with rattlers and few contacts (file round trips).
* :func:`jammed_disks`: disks of given radii compressed to a solid fraction (polydispersity).
* :func:`random_sequential`: non-overlapping periodic centres and radii (tessellation).

Test modules import them (``from conftest import disk_network``).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize
from scipy.spatial import cKDTree

from granmod import lattices
from granmod.contacts import find_contacts
from granmod.packing import Packing
from granmod.periodic import wrap_into_cell


def perturbed_lattice(
    base: Packing,
    *,
    seed: int = 0,
    jitter: float = 0.1,
    poly: float = 0.15,
    gap: float = 0.2,
    overlap: float | None = None,
    remove: float = 0.0,
    **packing_options: Any,
) -> Packing:
    """A lattice of equal particles made irregular.

    Parameters
    ----------
    base : Packing
        A lattice of :mod:`granmod.lattices` (equal radii ``R0``, spacing ``a = 2 R0``).
    seed : int
        Seed of :func:`numpy.random.default_rng`.
    jitter : float
        Every centre moves by up to ``jitter * a`` along each axis (uniform).
    poly : float
        Radii ``R0 (1 - poly u)``, ``u`` uniform in ``[0, 1)``.
    gap : float
        Bonds between the pairs whose surface gap is at most ``gap (R_a + R_b)``.
    overlap : float, optional
        Pairs overlapping by more than ``overlap (R_a + R_b)`` are not bonded (default: any
        overlap is bonded).
    remove : float
        Fraction of those bonds removed at random (dilution towards isostaticity).
    **packing_options
        Keyword arguments of :class:`~granmod.packing.Packing`; by default
        ``gap_tolerance=0.5`` (above every bonded gap and overlap) and ``length_unit="1"``.

    Returns
    -------
    Packing
    """
    rng = np.random.default_rng(seed)
    a = 2.0 * float(base.radii[0])
    pos = base.positions + jitter * a * rng.uniform(-1.0, 1.0, base.positions.shape)
    pos, _ = wrap_into_cell(pos, base.cell)
    radii = base.radii * (1.0 - poly * rng.random(base.n_particles))
    con, shifts = find_contacts(pos, radii, base.cell, gap_tolerance=gap)
    l = pos[con[:, 1]] + shifts @ base.cell.T - pos[con[:, 0]]
    rel = np.linalg.norm(l, axis=1) / (radii[con[:, 0]] + radii[con[:, 1]]) - 1.0
    keep = rng.random(len(con)) >= remove
    if overlap is not None:
        keep &= rel >= -overlap
    options = {"gap_tolerance": 0.5, "length_unit": "1", **packing_options}
    return Packing(pos, radii, base.cell, con[keep], shifts[keep], **options)


def disk_network(nx: int = 6, ny: int = 2, **kw: Any) -> Packing:
    """:func:`perturbed_lattice` of ``lattices.hexagonal(nx, ny)`` (``2 nx ny`` disks).

    Defaults jitter 0.12, poly 0.16, gap 0.12: coordination about 4-6, some particles with
    few contacts."""
    kw = {"jitter": 0.12, "poly": 0.16, "gap": 0.12, **kw}
    return perturbed_lattice(lattices.hexagonal(nx, ny), **kw)


def sphere_network(n: int = 2, **kw: Any) -> Packing:
    """:func:`perturbed_lattice` of ``lattices.fcc(n)`` (``4 n**3`` spheres); defaults
    jitter 0.08, poly 0.12, gap 0.1."""
    kw = {"jitter": 0.08, "poly": 0.12, "gap": 0.1, **kw}
    return perturbed_lattice(lattices.fcc(n), **kw)


def network(dim: int, n_side: int = 8, **kw: Any) -> Packing:
    """:func:`disk_network` ``(n_side, n_side // 2)`` in 2D (``n_side**2`` disks), else
    :func:`sphere_network` ``(n_side // 4 + 1)``; ``kw`` as :func:`perturbed_lattice`."""
    if dim == 2:
        return disk_network(n_side, n_side // 2, **kw)
    return sphere_network(n_side // 4 + 1, **kw)


def random_packing(
    n: int = 12,
    dim: int = 2,
    seed: int = 0,
    tol: float = 0.25,
    cell: NDArray[np.float64] | None = None,
    attrs: Mapping[str, Any] | None = None,
) -> Packing:
    """Random centres at solid fraction ~0.6, bonded within ``tol (R_a + R_b)`` (mm).

    Irregular, with rattlers and few contacts: a valid packing to round-trip.
    """
    rng = np.random.default_rng(seed)
    H = np.eye(dim) * 3.0 if cell is None else np.asarray(cell, float)
    pos = rng.random((n, dim)) @ H.T
    vol = abs(np.linalg.det(H))
    r0 = (0.6 * vol / n / (np.pi if dim == 2 else 4.0 / 3.0 * np.pi)) ** (1.0 / dim)
    radii = r0 * rng.uniform(0.8, 1.2, n)
    con, shifts = find_contacts(pos, radii, H, tol)
    p = Packing(pos, radii, H, gap_tolerance=10.0).with_contacts(con, shifts)
    keep = np.abs(p.gaps) <= tol * (radii[con[:, 0]] + radii[con[:, 1]])
    return Packing(
        pos,
        radii,
        H,
        con[keep],
        shifts[keep],
        gap_tolerance=tol,
        length_unit="mm",
        attrs=dict(attrs or {}),
    )


def jammed_disks(radii: NDArray[np.float64], phi: float, seed: int) -> Packing:
    """Periodic 2D packing of ``radii`` at solid fraction ``phi``: overlap energy minimised
    (L-BFGS) from random centres, bonds at the contacts found."""
    rng = np.random.default_rng(seed)
    n = radii.size
    L = np.sqrt(np.pi * np.sum(radii**2) / phi)
    cut = 2 * radii.max()

    def energy(xf: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        x = np.mod(xf.reshape(n, 2), L)
        pairs = cKDTree(x, boxsize=L).query_pairs(cut, output_type="ndarray")
        if pairs.size == 0:
            return 0.0, np.zeros_like(xf)
        i, j = pairs.T
        dx = x[j] - x[i]
        dx -= L * np.round(dx / L)
        r = np.linalg.norm(dx, axis=1)
        ov = np.maximum(radii[i] + radii[j] - r, 0.0)
        g = np.zeros((n, 2))
        f = (ov / np.maximum(r, 1e-300))[:, None] * dx
        np.add.at(g, i, f)
        np.add.at(g, j, -f)
        return 0.5 * float(np.sum(ov**2)), g.ravel()

    x0 = rng.uniform(0, L, 2 * n)
    x = minimize(energy, x0, jac=True, method="L-BFGS-B", options={"maxiter": 3000}).x
    x, _ = wrap_into_cell(x.reshape(n, 2), np.diag([L, L]))
    con, sh = find_contacts(x, radii, [L, L])
    return Packing(x, radii, [L, L], con, sh, length_unit="1")


def random_sequential(
    n: int,
    dim: int,
    ratio: float,
    seed: int,
    box: float | None = None,
    fill: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Non-overlapping periodic disks/spheres, radii uniform in ``[1/ratio, 1]`` (random
    sequential addition): ``(positions, radii, box lengths)``."""
    rng = np.random.default_rng(seed)
    fill = (0.35 if dim == 2 else 0.22) if fill is None else fill
    radii = np.sort(rng.uniform(1.0 / ratio, 1.0, n))[::-1]
    unit = np.pi if dim == 2 else 4.0 / 3.0 * np.pi
    vol = unit * np.sum(radii**dim) / fill
    L = vol ** (1.0 / dim) if box is None else box
    pos = np.zeros((n, dim))
    for k in range(n):
        for _ in range(10000):
            p = rng.random(dim) * L
            dx = pos[:k] - p
            dx -= L * np.round(dx / L)
            if k == 0 or np.all(np.linalg.norm(dx, axis=1) > radii[:k] + radii[k]):
                pos[k] = p
                break
        else:  # pragma: no cover - fill chosen low enough
            raise RuntimeError("RSA did not place a particle")
    return pos, radii, np.full(dim, L)
