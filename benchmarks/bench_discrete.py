"""Benchmark of the discrete network solve (run by hand; numbers go to docs/benchmarks.md).

Synthetic periodic networks (:func:`granmod.synthetic.lattice_network`: perturbed triangular
lattice with bonds removed to z = 4.5 in 2D, perturbed fcc with bonds removed to z = 6.5 in
3D). Every size runs in a fresh subprocess so that the peak resident memory
(``resource.getrusage``) is that of one case. Reported: time split of the calculator
(assembly incl. null-space handling, factorisation, solves of all load cases, field recovery),
wall time, peak memory, residual; optionally the same matrix factorised by scipy ``splu``
with its default ordering in the same process (``--compare``); the growth exponent of the
total time with N.

Examples
--------
python benchmarks/bench_discrete.py --dim 2 --n 10000 100000 1000000 --compare 100000
python benchmarks/bench_discrete.py --dim 2 --n 1000000 --sweep 1000000
python benchmarks/bench_discrete.py --dim 3 --n 10000 100000
python benchmarks/bench_discrete.py --dim 3 --n 10000 30000 --precision double single
python benchmarks/bench_discrete.py --dim 3 --n 10000 30000 --solver iterative \
    --preconditioner two-level
python benchmarks/bench_discrete.py --packing p.nc --sweep 0 --sweep-reuse auto   # a saved packing
python benchmarks/bench_discrete.py --packing p.nc --solver iterative --progress  # iterations
python benchmarks/bench_discrete.py --packing p.nc --tile 2 2 3 --solver iterative  # 12 copies

``--packing`` reads the network from a packing file (e.g. one saved by ``bench_krylov.py
--save``) instead of the synthetic one (``--n`` is then ignored: the sizes are the file's;
``--sweep 0`` selects it for the sweep); ``--sweep-reuse`` picks which reuses of the sweep
are timed (default all three).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
import warnings

import numpy as np


def one_case(
    n: int,
    dim: int,
    ks_kn: float,
    compare: bool,
    solver: str,
    sweep: bool,
    precision: str,
    preconditioner: str = "auto",
    packing: str | None = None,
    sweep_reuse: tuple[str, ...] = ("analysis", "auto", "factor"),
    report_progress: bool = False,
    tile: tuple[int, ...] = (),
) -> dict:
    import contextlib

    from granmod import progress, solvers
    from granmod.calculators.discrete import DiscreteCalculator
    from granmod.laws import LinearContactLaw
    from granmod.synthetic import lattice_network

    warnings.simplefilter("ignore")
    solvers.pardiso_available()  # load mkl_rt once, outside the timings
    t0 = time.perf_counter()
    if packing is not None:
        from granmod.io import read_packing

        p = read_packing(packing)
        dim = p.dim
    else:
        p = lattice_network(n, dim, seed=1)
    if tile:  # a periodic tiling: the same stiffness, more unknowns and longer wavelengths
        p = p.tiled(tile)
    t_build = time.perf_counter() - t0
    law = LinearContactLaw.from_ratio(1.0, ks_kn)
    captured = {}
    orig = solvers.solve_consistent

    def grab(upper, factor, b, **kw):
        captured["upper"], captured["b"] = upper, b
        return orig(upper, factor, b, **kw)

    solvers.solve_consistent = grab
    t0, cpu0 = time.perf_counter(), time.process_time()
    calc = DiscreteCalculator(
        law, solver=solver, precision=precision, preconditioner=preconditioner
    )
    listening = (
        progress.reporting(
            lambda status: print(
                f"{time.perf_counter() - t0:8.1f} s  {status}", file=sys.stderr, flush=True
            )
        )
        if report_progress
        else contextlib.nullcontext()
    )
    with listening:
        ds = calc.compute(p, fields=False).result
    wall, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    solvers.solve_consistent = orig
    out = {
        "n_particles": p.n_particles,
        "tile": list(tile),
        "dim": dim,
        "z": p.coordination,
        "ks_kn": ks_kn,
        "n_dof": int(ds["n_dof"]),
        "build": t_build,
        "assembly": float(ds["time_assembly"]),
        "factorisation": float(ds["time_factorisation"]),
        "solve": float(ds["time_solve"]),
        "fields": float(ds["time_fields"]),
        "total": wall,
        "cpu": cpu,
        "refinement_iterations": int(ds["refinement_iterations"]),
        "max_residual": float(ds["max_residual"]),
        "factor_nnz": int(ds["factor_nnz"]),
        "solver": str(ds["solver"].values),
        "precision": str(ds["factor_precision"].values),
        "n_rattlers": int(ds["n_rattlers"]),
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "stiffness_voigt": np.asarray(ds["stiffness_voigt"]).tolist(),
    }
    if sweep:  # 7 Ks/Kn values 1e-3 ... 1 on the same network, by each reuse of sweep_stiffness
        from granmod.calculators.discrete import sweep_stiffness

        del ds
        laws = [LinearContactLaw.from_ratio(1.0, 10.0 ** (-3 + 0.5 * i)) for i in range(7)]
        out["sweep"] = {"ks_kn": [10.0 ** (-3 + 0.5 * i) for i in range(7)]}
        for reuse in sweep_reuse:
            t0 = time.perf_counter()
            res = sweep_stiffness(p, laws, reuse=reuse)
            out["sweep"][reuse] = {
                "wall": time.perf_counter() - t0,
                "factorisation": [float(r["time_factorisation"]) for r in res],
                "solve": [float(r["time_solve"]) for r in res],
                "factor_reused": [int(r["factor_reused"]) for r in res],
                "iterations": [int(r["refinement_iterations"]) for r in res],
                "max_residual": max(float(r["max_residual"]) for r in res),
            }
            del res
    if compare:
        import scipy.sparse as sp

        U = captured["upper"]
        M = U + sp.diags(float(ds["tether"]) * U.diagonal(), format="csr")
        for name in ("pardiso", "superlu", "splu_default"):
            t0 = time.perf_counter()
            f = solvers.factorize(M, name)
            t1 = time.perf_counter()
            x = f.solve(captured["b"])
            t2 = time.perf_counter()
            r = np.linalg.norm(solvers.sym_matvec(U, x) - captured["b"]) / np.linalg.norm(
                captured["b"]
            )
            f.free()
            out[f"cmp_{name}"] = {"factorise": t1 - t0, "solve": t2 - t1, "residual": r}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--dim", type=int, default=2, choices=(2, 3))
    ap.add_argument("--ks-kn", type=float, default=0.1)
    ap.add_argument("--solver", default="auto")
    ap.add_argument(
        "--precision",
        nargs="+",
        default=["auto"],
        choices=("auto", "double", "single"),
        help="factor precision(s); several: each size is run with each, in turn",
    )
    ap.add_argument(
        "--compare",
        type=int,
        nargs="*",
        default=[],
        help="sizes at which PARDISO, SuperLU (MMD) and splu default are compared",
    )
    ap.add_argument(
        "--sweep",
        type=int,
        nargs="*",
        default=[],
        help="sizes at which a 7-law Ks/Kn sweep (sweep_stiffness) is timed, by each reuse",
    )
    ap.add_argument("--preconditioner", default="auto", help="of --solver iterative")
    ap.add_argument("--packing", help="a packing file instead of the synthetic network")
    ap.add_argument(
        "--sweep-reuse",
        nargs="+",
        default=["analysis", "auto", "factor"],
        choices=("analysis", "auto", "factor"),
    )
    ap.add_argument(
        "--progress", action="store_true", help="the solver's progress reports on stderr"
    )
    ap.add_argument(
        "--tile",
        type=int,
        nargs="+",
        default=[],
        help="tile the network periodically (one count, or one per axis) before solving",
    )
    ap.add_argument("--single", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.single:
        res = one_case(
            args.n[0],
            args.dim,
            args.ks_kn,
            bool(args.compare),
            args.solver,
            bool(args.sweep),
            args.precision[0],
            args.preconditioner,
            args.packing,
            tuple(args.sweep_reuse),
            args.progress,
            tuple(args.tile),
        )
        print("RESULT " + json.dumps(res))
        return
    rows = []
    sizes = [0] if args.packing else args.n
    for n, precision in ((n, q) for n in sizes for q in args.precision):
        cmd = [
            sys.executable,
            __file__,
            "--single",
            "--n",
            str(n),
            "--dim",
            str(args.dim),
            "--ks-kn",
            str(args.ks_kn),
            "--solver",
            args.solver,
            "--precision",
            precision,
            "--preconditioner",
            args.preconditioner,
            "--sweep-reuse",
            *args.sweep_reuse,
        ]
        if args.packing:
            cmd += ["--packing", args.packing]
        if n in args.compare:
            cmd += ["--compare", str(n)]
        if n in args.sweep:
            cmd += ["--sweep", str(n)]
        if args.progress:
            cmd += ["--progress"]
        if args.tile:
            cmd += ["--tile", *map(str, args.tile)]
        proc = subprocess.run(
            cmd, stdout=subprocess.PIPE, stderr=None if args.progress else subprocess.PIPE,
            text=True, check=False,
        )  # fmt: skip
        line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
        if not line:
            print(proc.stdout, proc.stderr, file=sys.stderr)
            continue
        r = json.loads(line[0][7:])
        rows.append(r)
        print(
            f"{r['dim']}D N={r['n_particles']:>8d} dof={r['n_dof']:>8d} z={r['z']:.2f} "
            f"assembly {r['assembly']:6.2f}  factor {r['factorisation']:6.2f}  "
            f"solve {r['solve']:6.2f}  fields {r['fields']:6.2f}  total {r['total']:7.2f} s "
            f"(CPU {r['cpu']:7.1f} s)  "
            f"peak {r['peak_rss_mib']:7.0f} MiB  res {r['max_residual']:.1e} "
            f"({r['refinement_iterations']} CG, {r['precision']})",
            flush=True,
        )
        if "sweep" in r:
            for reuse in args.sweep_reuse:
                w = r["sweep"][reuse]
                print(
                    f"    Ks/Kn sweep (7 laws), reuse={reuse}: wall {w['wall']:.1f} s, "
                    "factorisation "
                    + ", ".join(f"{t:.2f}" for t in w["factorisation"])
                    + " s, solve "
                    + ", ".join(f"{t:.2f}" for t in w["solve"])
                    + f" s, factor reused {w['factor_reused']}, CG {w['iterations']}, "
                    f"max residual {w['max_residual']:.1e}",
                    flush=True,
                )
        for name in ("pardiso", "superlu", "splu_default"):
            c = r.get(f"cmp_{name}")
            if c:
                print(
                    f"    same matrix, {name:13s}: factorise {c['factorise']:7.2f} s, "
                    f"solve {c['solve']:6.2f} s, residual {c['residual']:.1e}"
                )
        if "cmp_splu_default" in r:
            a = r["cmp_pardiso"]["factorise"] + r["cmp_pardiso"]["solve"]
            b = r["cmp_splu_default"]["factorise"] + r["cmp_splu_default"]["solve"]
            print(f"    splu default / PARDISO (factorise + solve): {b / a:.1f}x")
    for q in sorted({r["precision"] for r in rows}):
        sel = [r for r in rows if r["precision"] == q]
        if len({r["n_particles"] for r in sel}) >= 2:
            n = np.log([r["n_particles"] for r in sel])
            t = np.log([r["total"] for r in sel])
            print(f"growth exponent of the total time ({q}): {np.polyfit(n, t, 1)[0]:.2f}")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
