"""Benchmark of the estimates (run by hand): cell tensors and the self-consistent solver.

    PYTHONPATH=src python benchmarks/bench_estimates.py [--quick]

Synthetic networks: a perturbed triangular (2D) / fcc (3D) lattice of equal particles with a
random 25 % of the bonds removed (z ~ 4.5 in 2D). Times are wall-clock, best of ``--repeat``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from granmod.calculators.selfconsistent import self_consistent
from granmod.cells import cell_tensors
from granmod.laws import LinearContactLaw
from granmod.packing import Packing


def triangular_network(n_side: int, keep: float = 0.75, jitter: float = 0.02, seed: int = 0):
    """Perturbed triangular lattice, ``n_side**2`` disks (n_side even), bonds kept at random."""
    rng = np.random.default_rng(seed)
    nx = ny = n_side
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    x = i + 0.5 * (j % 2) + 0.25
    y = j * np.sqrt(3) / 2 + 0.25
    pos = np.stack([x.ravel(), y.ravel()], 1).astype(float)
    cell = np.diag([nx, ny * np.sqrt(3) / 2])
    pos += rng.uniform(-jitter, jitter, pos.shape)
    idx = (i * ny + j).ravel()
    ii, jj = i.ravel(), j.ravel()
    odd = jj % 2
    # neighbours of (i, j): (i+1, j), (i + odd, j+1), (i + odd - 1, j+1)
    nb = [(ii + 1, jj), (ii + odd, jj + 1), (ii + odd - 1, jj + 1)]
    a_list, b_list, s_list = [], [], []
    for bi, bj in nb:
        si, sj = np.floor_divide(bi, nx), np.floor_divide(bj, ny)
        b = (bi - si * nx) * ny + (bj - sj * ny)
        a_list.append(idx)
        b_list.append(b)
        s_list.append(np.stack([si, sj], 1))
    a = np.concatenate(a_list)
    b = np.concatenate(b_list)
    s = np.concatenate(s_list)
    k = rng.random(a.size) < keep
    return Packing(
        pos, np.full(len(pos), 0.5), cell, np.stack([a[k], b[k]], 1), s[k], length_unit="1"
    )


def fcc_network(n: int, keep: float = 0.75, jitter: float = 0.02, seed: int = 0):
    """Perturbed fcc lattice, ``4 n**3`` spheres of radius 0.5, bonds kept at random."""
    from granmod.contacts import find_contacts

    rng = np.random.default_rng(seed)
    a0 = np.sqrt(2.0)
    basis = (np.array([[0, 0, 0], [0, 0.5, 0.5], [0.5, 0, 0.5], [0.5, 0.5, 0]]) + 0.25) * a0
    g = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3) * a0
    pos = (g[:, None] + basis[None]).reshape(-1, 3)
    cell = np.eye(3) * n * a0
    con, sh = find_contacts(pos, np.full(len(pos), 0.5), cell, gap_tolerance=1e-6)
    pos = pos + rng.uniform(-jitter, jitter, pos.shape)
    k = rng.random(len(con)) < keep
    return Packing(
        pos, np.full(len(pos), 0.5), cell, con[k], sh[k], gap_tolerance=0.25, length_unit="1"
    )


def best(f, repeat):
    """Best wall and CPU time of ``repeat`` runs, and the last result."""
    ts, cs = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        out = f()
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    return min(ts), min(cs), out


def bench_sc(label, cells, repeat):
    for acc in ("anderson", "none"):
        t, c, r = best(
            lambda acc=acc: self_consistent(
                cells.stiffness, cells.volumes, acceleration=acc, max_iter=2000
            ),
            repeat,
        )
        print(
            f"  sc {label:10s} {acc:9s} {t:7.3f} s wall {c:7.3f} s cpu  iterations "
            f"{r.iterations:4d}  residual {r.residual:.1e}  |<H>-I| "
            f"{r.mean_concentration_error:.1e}"
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    n2 = 100 if args.quick else 1000
    n3 = 10 if args.quick else 30  # 4 n^3 spheres: 30 -> 108 000
    law = LinearContactLaw.from_ratio(1.0, 0.1)
    for label, p in (("2D", triangular_network(n2)), ("3D", fcc_network(n3))):
        print(f"{label} network: N = {p.n_particles}, z = {p.coordination:.2f}")
        cells = {}
        for relax in ("none", "translation", "rotation"):
            t, c, ct = best(
                lambda relax=relax, p=p: cell_tensors(p, law, relax=relax), args.repeat
            )
            cells[relax] = ct
            print(
                f"  cell tensors relax={relax:12s} {t:7.3f} s wall {c:7.3f} s cpu  "
                f"singular {ct.n_singular}"
            )
        for ratio in (0.1, 0.0):
            ct = (
                cells["translation"]
                if ratio
                else cell_tensors(p, LinearContactLaw.from_ratio(1.0, 0.0))
            )
            bench_sc(f"Ks/Kn={ratio:g}", ct, args.repeat)


if __name__ == "__main__":
    main()
