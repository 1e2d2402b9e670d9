"""Synthetic periodic contact networks for benchmarks: fast to build at 10^6 particles.

Not packings from a physical protocol (that is :mod:`granmod.generate`): a perturbed
triangular (2D) or face-centred cubic (3D) lattice of slightly polydisperse particles, with
bonds removed at random down to a target coordination number ``z``. Removing bonds leaves a
few particles with no or a single contact, so the null-space handling of the discrete solver
is exercised at scale too.
"""

from __future__ import annotations

import numpy as np

from .errors import ParameterError
from .packing import Packing


def _triangular(n: int) -> tuple[np.ndarray, np.ndarray, float]:
    nx = max(2, round(np.sqrt(n / (np.sqrt(3) / 2))))
    ny = max(2, round(n / nx))
    ny += ny % 2
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    x = (i + 0.5 * (j % 2) + 0.25).ravel()
    y = ((j + 0.5) * np.sqrt(3) / 2).ravel()
    return np.stack([x, y], 1), np.array([nx, ny * np.sqrt(3) / 2]), 1.0


def _fcc(n: int) -> tuple[np.ndarray, np.ndarray, float]:
    m = max(1, round((n / 4) ** (1 / 3)))
    basis = np.array([[0, 0, 0], [0, 0.5, 0.5], [0.5, 0, 0.5], [0.5, 0.5, 0]]) + 0.25
    g = np.stack(np.meshgrid(*[np.arange(m)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pos = (g[:, None, :] + basis[None]).reshape(-1, 3)
    return pos, np.full(3, float(m)), 1.0 / np.sqrt(2)


def lattice_network(
    n: int,
    dim: int = 2,
    z: float | None = None,
    perturbation: float = 0.05,
    polydispersity: float = 0.05,
    seed: int = 0,
) -> Packing:
    """A perturbed lattice network with about ``n`` particles and coordination ``z``.

    Parameters
    ----------
    n : int
        Target number of particles (the lattice is rounded to whole cells).
    dim : int
        2 (triangular lattice, z = 6 before removal) or 3 (fcc, z = 12).
    z : float, optional
        Target coordination number after random bond removal (default 4.5 in 2D, 6.5 in 3D).
    perturbation : float
        Random displacement of every centre, relative to the nearest-neighbour distance.
    polydispersity : float
        Relative spread of the radii (uniform).
    seed : int
        Random seed.

    Examples
    --------
    >>> p = lattice_network(1000, 2, z=4.5, seed=1)
    >>> abs(p.coordination - 4.5) < 0.05
    True
    """
    rng = np.random.default_rng(seed)
    if dim == 2:
        pos, box, a = _triangular(n)
        z0, zt = 6, 4.5 if z is None else z
        offsets = np.array([[1, 0], [0.5, np.sqrt(3) / 2], [-0.5, np.sqrt(3) / 2]])
    elif dim == 3:
        pos, box, a = _fcc(n)
        z0, zt = 12, 6.5 if z is None else z
        h = 0.5
        offsets = np.array([[h, h, 0], [h, -h, 0], [h, 0, h], [h, 0, -h], [0, h, h], [0, h, -h]])
    else:
        raise ParameterError(f"dim must be 2 or 3, got {dim}")
    if not 0 < zt <= z0:
        raise ParameterError(f"z must be in (0, {z0}], got {zt}")
    N = pos.shape[0]
    # bonds of the ideal lattice, each once, from exact integer lattice coordinates
    a_list, b_list, s_list = [], [], []
    if dim == 2:
        nx, ny = round(box[0]), round(box[1] / (np.sqrt(3) / 2))
        gi, gj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        i, j = gi.ravel(), gj.ravel()
        for di_even, di_odd, dj in ((1, 1, 0), (0, 1, 1), (-1, 0, 1)):
            di = np.where(j % 2 == 0, di_even, di_odd)
            ti, tj = i + di, j + dj
            sx, sy = np.floor_divide(ti, nx), np.floor_divide(tj, ny)
            a_list.append(i * ny + j)
            b_list.append((ti - sx * nx) * ny + (tj - sy * ny))
            s_list.append(np.stack([sx, sy], 1))
    else:
        scale = 4  # fcc sites at multiples of 1/4 of the cubic cell
        ipos = np.round(pos * scale).astype(np.int64)
        ibox = np.round(box * scale).astype(np.int64)
        key = ipos[:, 0] * (ibox[1] * ibox[2]) + ipos[:, 1] * ibox[2] + ipos[:, 2]
        order = np.argsort(key)
        for off in offsets:
            t = ipos + np.round(off * scale).astype(np.int64)
            s = np.floor_divide(t, ibox)
            t = t - s * ibox
            k = t[:, 0] * (ibox[1] * ibox[2]) + t[:, 1] * ibox[2] + t[:, 2]
            a_list.append(np.arange(N))
            b_list.append(order[np.searchsorted(key[order], k)])
            s_list.append(s)
    a_ = np.concatenate(a_list)
    b_ = np.concatenate(b_list)
    s_ = np.concatenate(s_list)
    keep = rng.random(a_.size) < zt / z0
    con = np.stack([a_[keep], b_[keep]], 1)
    shifts = s_[keep]
    pos = pos + perturbation * a * rng.uniform(-1, 1, pos.shape)
    radii = 0.5 * a * (1 + polydispersity * rng.uniform(-1, 1, N)) * np.ones(N)
    return Packing(
        pos,
        radii,
        np.diag(box),
        con,
        shifts,
        length_unit="1",
        attrs={"generator": "lattice_network", "seed": seed, "z_target": zt},
    )
