"""Speed of the pressure packings against N and P (run by hand; numbers go to docs/benchmarks.md).

    PYTHONPATH=src python benchmarks/bench_pressure.py --dim 3 --n 500 1000 2000 --pressure 0.01 1
    PYTHONPATH=src python benchmarks/bench_pressure.py --dim 2 --n 2000 --pressure 0.01 0.1 1 10

Radii uniform in [0.4, 0.6] mm, E = 70 GPa, nu = 0.2 (the pressure study's grains,
config/examples/pressure.yaml), seed 1: wall and CPU time of ``compress_to_pressure`` (the
soft-sphere start included), the achieved pressure, void ratio, coordination without
rattlers and the rattler count, per (N, P). The machine load is printed with each row.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from granmod.generate import SizeDistribution
from granmod.pressure import compress_to_pressure

YOUNG, POISSON = 70e3, 0.2  # MPa


def main() -> None:
    """Time the compression for every (N, P) asked for and print a Markdown table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dim", type=int, choices=(2, 3), default=3)
    ap.add_argument("--n", nargs="+", type=int, default=[500, 1000, 2000])
    ap.add_argument("--pressure", nargs="+", type=float, default=[0.01, 1.0])
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    unit = "MPa" if args.dim == 3 else "MPa·mm"
    print(f"# {platform.node()}, numpy {np.__version__}, dim {args.dim}")
    print(
        f"| N | P ({unit}) | wall (s) | CPU (s) | achieved P | void ratio | z (no rattlers) "
        "| rattlers | minimiser iterations | load average |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for n in args.n:
        for pressure in args.pressure:
            sizes = SizeDistribution.uniform(0.4, 0.6, n)
            t0, c0 = time.perf_counter(), time.process_time()
            p = compress_to_pressure(
                sizes, pressure=pressure, young=YOUNG, poisson=POISSON, dim=args.dim,
                seed=args.seed,
            )  # fmt: skip
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            a = p.attrs
            print(
                f"| {n} | {pressure:g} | {wall:.1f} | {cpu:.1f} | "
                f"{a['pressure']:.4g} | {p.void_ratio:.4f} | "
                f"{a['coordination_without_rattlers']:.3f} | "
                f"{a['n_rattlers']} | {a['minimiser_iterations']} | {os.getloadavg()[0]:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
