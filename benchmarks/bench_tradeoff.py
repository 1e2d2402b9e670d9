"""Speed against accuracy, by hand at the large sizes (granmod.tradeoff).

Runs every method over packings of growing N (granmod.synthetic.lattice_network) at one
Ks/Kn, and over Ks/Kn at one N, and writes the dataset, the Pareto and scaling figures and the
Markdown table. Example (what docs/benchmarks.md reports):

    PYTHONPATH=src python benchmarks/bench_tradeoff.py --out results/tradeoff \\
        --sizes-2d 100 1000 10000 100000 --sizes-3d 100 1000 10000 20000 \\
        --max-n cluster2=100000 cluster3=100000 sc_cluster1=100000 cluster3@3=10000
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from granmod import tradeoff


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/tradeoff"))
    ap.add_argument("--sizes-2d", type=int, nargs="*", default=[100, 1000, 10000, 100000])
    ap.add_argument("--sizes-3d", type=int, nargs="*", default=[100, 1000, 10000, 20000])
    ap.add_argument("--ks-kn", type=float, default=0.1, help="ratio of the N sweep")
    ap.add_argument("--ratios", type=float, nargs="*", default=[1e-3, 1e-2, 1e-1, 1.0])
    ap.add_argument("--ratio-n-2d", type=int, default=10000, help="N of the 2D Ks/Kn sweep")
    ap.add_argument("--ratio-n-3d", type=int, default=1000, help="N of the 3D Ks/Kn sweep")
    ap.add_argument(
        "--methods", nargs="*", default=[*tradeoff.DEFAULT_METHODS, "cluster0", "sc_cluster1"]
    )
    ap.add_argument(
        "--max-n", nargs="*", default=[], help="label=N or label@dim=N: skip a method above N"
    )
    ap.add_argument("--no-memory", action="store_true", help="skip the traced memory runs")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    max_n = {k: int(float(v)) for k, v in (s.split("=") for s in args.max_n)}
    args.out.mkdir(parents=True, exist_ok=True)

    def log(msg: str) -> None:
        print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)

    kw = dict(methods=args.methods, seed=args.seed, max_n=max_n, memory=not args.no_memory)
    sizes = {d: s for d, s in ((2, args.sizes_2d), (3, args.sizes_3d)) if s}
    ds = tradeoff.run_study(sizes, [args.ks_kn], progress=log, **kw)
    rn = {d: [n] for d, n in ((2, args.ratio_n_2d), (3, args.ratio_n_3d)) if d in sizes and n}
    if rn:
        rs = tradeoff.run_study(rn, args.ratios, progress=log, **kw)
        # the sweep's (N, ks_kn) points fill the NaN holes of the N sweep; where both ran
        # (N and ks_kn of the N sweep) the N sweep's measurement is kept
        ds = ds.combine_first(rs)
    tradeoff.write_dataset(ds, args.out / "tradeoff.nc")
    tradeoff.pareto_figure(ds, args.out / "pareto.png", ks_kn=args.ks_kn)
    for err in ("cell_stress_error",):
        tradeoff.pareto_figure(ds, args.out / f"pareto_{err}.png", ks_kn=args.ks_kn, error=err)
    tradeoff.scaling_figure(ds, args.out / "scaling.png", ks_kn=args.ks_kn)
    (args.out / "table.md").write_text(tradeoff.markdown_table(ds))
    for d in sizes:
        log(f"{d}D exponents: {tradeoff.fit_exponents(ds, d, args.ks_kn)}")
    log(f"wrote {args.out}")


if __name__ == "__main__":
    main()
