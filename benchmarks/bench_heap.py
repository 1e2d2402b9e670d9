"""One krylov (or exact iterative discrete) solve with ``reused_heap`` on or off (run by hand).

    python benchmarks/bench_heap.py {on,off} packing.nc [--method krylov|discrete]
        [--preconditioner jacobi] [--ks-kn 0.1]

Prints one JSON row: wall time, user and system CPU time and peak RSS of the solve in this
process. ``off`` replaces :func:`granmod.iterative._glibc` by ``lambda: None``, so that
:func:`granmod.iterative.reused_heap` leaves glibc's defaults. Run each variant in a fresh
process, alternated (docs/benchmarks.md, "2D, 10⁶ disks").
"""

from __future__ import annotations

import argparse
import json
import resource
import time
import warnings


def main() -> None:
    """Parse the arguments, run the solve once, print its row."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variant", choices=["on", "off"])
    ap.add_argument("packing")
    ap.add_argument("--method", choices=["krylov", "discrete"], default="krylov")
    ap.add_argument("--preconditioner", default="jacobi")
    ap.add_argument("--ks-kn", type=float, default=0.1)
    args = ap.parse_args()

    from granmod import iterative
    from granmod.io import read_packing
    from granmod.laws import LinearContactLaw

    if args.variant == "off":
        iterative._glibc = lambda: None  # type: ignore[assignment]
    packing = read_packing(args.packing)
    law = LinearContactLaw.from_ratio(1.0, args.ks_kn)
    if args.method == "krylov":
        from granmod.calculators.krylov import KrylovCalculator

        calc = KrylovCalculator(law, rtol=0.01, preconditioner=args.preconditioner)
    else:
        from granmod.calculators.discrete import DiscreteCalculator

        calc = DiscreteCalculator(law, solver="iterative")
    warnings.simplefilter("ignore")
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    t = time.perf_counter()
    ds = calc.compute(packing, fields=False).result
    wall = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    row = {
        "variant": args.variant,
        "n": packing.n_particles,
        "dim": packing.dim,
        "method": args.method,
        "wall_s": round(wall, 2),
        "user_s": round(r1.ru_utime - r0.ru_utime, 2),
        "system_s": round(r1.ru_stime - r0.ru_stime, 2),
        "peak_rss_GiB": round(r1.ru_maxrss / 2**20, 2),
        "stiffness_voigt": ds["stiffness_voigt"].values.tolist(),
    }
    for name in ("iterations", "time_setup", "time_iterations"):
        if name in ds:
            row[name] = float(ds[name])
    print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
