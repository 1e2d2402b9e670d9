"""Speed of the packing generator against N (run by hand; numbers go to docs/benchmarks.md).

    PYTHONPATH=src python benchmarks/bench_generate.py                 # all cases
    PYTHONPATH=src python benchmarks/bench_generate.py --case A2 --n 1000 10000

Cases: ``A2`` packing-A mixture (radii 0.105/0.21 in the ratio 60:84, e = 0.202, z = 4.54;
below jamming: compress to jamming, then open), ``B2`` packing-B mixture (0.10/0.12/0.15 as
301:150:125, e = 0.153, z = 4.80; compressed), ``U3`` spheres with radii uniform in
[0.4, 0.6] (e = 0.50, z = 6.5). ``--repeat R`` runs per (case, N), seed 1; wall time of
``generate_packing`` (min and median), after one small warm-up run that loads the compiled
kernels (numba's on-disk cache; the first ever call compiles them, ~10 s).
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

from granmod.generate import SizeDistribution, generate_packing


def case(name: str, n: int) -> dict:
    """Keyword arguments of ``generate_packing`` for a benchmark case with ``n`` particles."""
    if name == "A2":
        f = n / 144
        sizes = SizeDistribution.discrete({0.105: round(60 * f), 0.21: n - round(60 * f)})
        return {"sizes": sizes, "void_ratio": 0.202, "coordination": 4.54, "dim": 2}
    if name == "B2":
        k1, k2 = round(301 * n / 576), round(150 * n / 576)
        sizes = SizeDistribution.discrete({0.10: k1, 0.12: k2, 0.15: n - k1 - k2})
        return {"sizes": sizes, "void_ratio": 0.153, "coordination": 4.80, "dim": 2}
    if name == "U3":
        sizes = SizeDistribution.uniform(0.4, 0.6, n)
        return {"sizes": sizes, "void_ratio": 0.50, "coordination": 6.5, "dim": 3}
    raise SystemExit(f"unknown case {name!r}")


DEFAULT_N = {"A2": [1000, 10000, 100000], "B2": [1000, 10000, 100000], "U3": [1000, 20000]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", nargs="*", default=list(DEFAULT_N))
    ap.add_argument("--n", nargs="*", type=int, default=None)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    generate_packing(seed=0, **case("B2", 200))  # warm-up: load the compiled kernels
    generate_packing(seed=0, **case("U3", 200))
    print(
        f"# {platform.node()} {platform.processor() or platform.machine()}, numpy {np.__version__}"
    )
    print(
        "| case | N | time min (s) | time median (s) | FIRE iterations | minimisations "
        "| state | z | rattlers |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name in args.case:
        for n in args.n or DEFAULT_N[name]:
            kw = case(name, n)
            times = []
            for _ in range(args.repeat):
                t = time.perf_counter()
                p = generate_packing(seed=args.seed, **kw)
                times.append(time.perf_counter() - t)
            a = p.attrs
            print(
                f"| {name} | {n} | {min(times):.1f} | {np.median(times):.1f} "
                f"| {a['fire_iterations']} | {a['minimisations']} "
                f"| {a['state']} | {p.coordination:.3f} | {p.n_rattlers} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
