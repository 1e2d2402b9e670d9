"""Convergence of the displacement-boundary stiffness to the periodic one (docs/benchmarks.md).

On :func:`granmod.synthetic.lattice_network` packings of growing size, the discrete stiffness
with ``boundary="displacement"`` (eqn 10, layer one mean diameter, rotations free) and with
the periodic boundary. Reported per size and seed: the relative gap ``|C_d - C_p|_F /
|C_p|_F``, the smallest eigenvalue of ``C_d - C_p`` relative to ``max |C_p|`` (>= 0: the
ordering as quadratic forms), the fraction of held particles, and the least-squares exponent
``alpha`` of ``gap ~ N^-alpha`` over the mean gap of the seeds.

Examples
--------
python benchmarks/bench_boundary.py --n 200 800 3200 12800 --seeds 0 1 2 --ks-kn 0.1
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from granmod.calculators.discrete import DiscreteCalculator
from granmod.laws import LinearContactLaw
from granmod.synthetic import lattice_network


def case(n: int, seed: int, ks_kn: float, dim: int, rotation: str) -> dict[str, float]:
    """Gap between the two boundaries on one packing."""
    pk = lattice_network(n, dim=dim, seed=seed)
    law = LinearContactLaw.from_ratio(1.0, ks_kn)
    t0 = time.perf_counter()
    per = DiscreteCalculator(law).compute(pk).result
    t1 = time.perf_counter()
    disp = (
        DiscreteCalculator(law, boundary="displacement", boundary_rotation=rotation)
        .compute(pk)
        .result
    )
    t2 = time.perf_counter()
    Cp, Cd = per["stiffness"].values, disp["stiffness"].values
    return {
        "n": pk.n_particles,
        "seed": seed,
        "held_fraction": int(disp["n_boundary_particles"]) / pk.n_particles,
        "gap": float(np.linalg.norm(Cd - Cp) / np.linalg.norm(Cp)),
        "min_eig": float(np.linalg.eigvalsh(Cd - Cp).min() / np.abs(Cp).max()),
        "time_periodic": t1 - t0,
        "time_displacement": t2 - t1,
    }


def main() -> None:
    """Run the sizes and seeds; print one JSON line per case and the fitted exponent."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[200, 800, 3200])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--ks-kn", type=float, default=0.1)
    ap.add_argument("--dim", type=int, default=2)
    ap.add_argument("--rotation", choices=["free", "affine"], default="free")
    args = ap.parse_args()
    rows = []
    for n in args.n:
        for seed in args.seeds:
            row = case(n, seed, args.ks_kn, args.dim, args.rotation)
            rows.append(row)
            print(json.dumps(row), flush=True)
    ns = np.array(sorted({r["n"] for r in rows}), float)
    gaps = np.array([np.mean([r["gap"] for r in rows if r["n"] == n]) for n in ns])
    if ns.size >= 2:
        alpha = -np.polyfit(np.log(ns), np.log(gaps), 1)[0]
        print(json.dumps({"mean_gap": gaps.tolist(), "n": ns.tolist(), "alpha": float(alpha)}))


if __name__ == "__main__":
    main()
