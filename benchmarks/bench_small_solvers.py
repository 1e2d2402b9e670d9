"""Crossover of the factorisation backends on small discrete networks (run by hand).

For every size, the tethered stiffness matrix that :class:`granmod.calculators.discrete.
DiscreteCalculator` factorises (captured from :func:`granmod.solvers.factorize`) and its
right-hand sides are factorised and solved (:func:`granmod.solvers.solve_consistent`) by each
backend: ``dense`` (LAPACK Cholesky), ``superlu`` and ``pardiso`` (its library loaded
beforehand, so only the factorisation and solves are timed). The median of ``--repeat`` runs
is reported per backend; the crossover ``solvers.PARDISO_MIN_NNZ`` (stored non-zeros of the
upper triangle) is read from it. The one-off start-up of PARDISO in a fresh process
(import, ``mkl_rt``, first call) is measured separately, in ``--startup`` fresh
interpreters.

Networks: :func:`granmod.synthetic.lattice_network` (2D z = 4.5, 3D z = 6.5) and the
paper's packings A (144 disks) and B (576 disks) at Ks/Kn = 0.1.

Examples
--------
python benchmarks/bench_small_solvers.py --dim 2 --n 50 144 300 576 1000 2000 4000
python benchmarks/bench_small_solvers.py --dim 3 --n 50 100 200 400 800 --json out.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import warnings

import numpy as np

BACKENDS = ("dense", "superlu", "pardiso")


def capture(packing, ks_kn: float):
    """The matrix, upper triangle and right-hand sides of the discrete solve of ``packing``."""
    from granmod import solvers
    from granmod.calculators.discrete import DiscreteCalculator
    from granmod.laws import LinearContactLaw

    got: dict = {}
    orig_f, orig_s = solvers.factorize, solvers.solve_consistent

    def fact(upper, solver="auto", precision="double"):
        got.setdefault("tethered", upper)
        return orig_f(upper, solver, precision)

    def solve(upper, factor, b, **kw):
        got.setdefault("upper", upper)
        got.setdefault("b", b)
        got.setdefault("kw", kw)
        return orig_s(upper, factor, b, **kw)

    solvers.factorize, solvers.solve_consistent = fact, solve
    try:
        DiscreteCalculator(LinearContactLaw.from_ratio(1.0, ks_kn)).compute(packing, fields=False)
    finally:
        solvers.factorize, solvers.solve_consistent = orig_f, orig_s
    return got


def time_backend(got: dict, backend: str, repeat: int) -> dict:
    from granmod import solvers

    fac, sol = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f = solvers.factorize(got["tethered"], backend)
        t1 = time.perf_counter()
        rep = solvers.solve_consistent(got["upper"], f, got["b"], **got["kw"])
        t2 = time.perf_counter()
        f.free()
        fac.append(t1 - t0)
        sol.append(t2 - t1)
    return {
        "factorise": float(np.median(fac)),
        "solve": float(np.median(sol)),
        "total": float(np.median(np.add(fac, sol))),
        "max_residual": float(np.max(rep.residual)),
    }


def startup(runs: int) -> list[float]:
    """PARDISO's one-off start-up in ``runs`` fresh interpreters (s)."""
    code = (
        "from granmod import solvers; solvers.pardiso_available(); print(solvers.startup_time())"
    )
    out = []
    for _ in range(runs):
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        out.append(float(res.stdout.strip()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dim", type=int, default=2, choices=(2, 3))
    ap.add_argument("--n", type=int, nargs="+", default=[50, 144, 300, 576, 1000, 2000])
    ap.add_argument("--ks-kn", type=float, default=0.1)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--startup", type=int, default=5, help="fresh processes for the start-up")
    ap.add_argument("--dense-max-dof", type=int, default=5000, help="skip dense above this")
    ap.add_argument("--presets", action="store_true", help="also the paper's packings A, B")
    ap.add_argument("--json", help="write the rows as JSON")
    args = ap.parse_args()

    from granmod import solvers
    from granmod.synthetic import lattice_network

    warnings.simplefilter("ignore")
    solvers.pardiso_available()  # load PARDISO outside the timings
    cases = [(f"lattice {args.dim}D N={n}", lattice_network(n, args.dim, seed=1)) for n in args.n]
    if args.presets:
        from granmod.generate import preset

        cases = [("packing A", preset("A", seed=1)), ("packing B", preset("B", seed=1)), *cases]
    rows = []
    head = " ".join(f"{b:>10}" for b in BACKENDS)
    print(f"{'network':>22} {'n_dof':>7} {'nnz':>8} {head}  (ms)")
    for label, p in cases:
        got = capture(p, args.ks_kn)
        row = {
            "network": label,
            "n_particles": p.n_particles,
            "n_dof": got["upper"].shape[0],
            "nnz_upper": int(got["tethered"].nnz),
        }
        for backend in BACKENDS:
            if backend == "dense" and row["n_dof"] > args.dense_max_dof:
                row[backend] = {"total": float("nan")}
                continue
            row[backend] = time_backend(got, backend, args.repeat)
        rows.append(row)
        print(
            f"{label:>22} {row['n_dof']:>7} {row['nnz_upper']:>8} "
            + " ".join(f"{1e3 * row[b]['total']:10.2f}" for b in BACKENDS)
        )
    st = startup(args.startup) if args.startup else []
    if st:
        print(f"PARDISO start-up in a fresh process: median {1e3 * np.median(st):.0f} ms "
              f"(min {1e3 * min(st):.0f}, max {1e3 * max(st):.0f})")  # fmt: skip
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "pardiso_startup": st}, f, indent=1)


if __name__ == "__main__":
    main()
