"""Peak memory and wall time of the workflow's jobs against N (the SLURM resources' fits).

Each case runs what one workflow job runs, in a fresh Python process (imports included), so
that its peak resident memory (``ru_maxrss`` of the child), wall time and CPU time (user +
system: on a loaded machine, what the job needs alone) are those of one job: ``packing``
builds a generator packing of N particles (``study.make_packing``, the packing rule) and
writes it; ``discrete`` and ``sc`` read it and run ``study.run_job`` with
fields (the solve_discrete and estimate rules at ``field_ks_kn``, their largest case) and
write the result. The fits (``mem_mb = a + b N^p``, ``runtime = c + d N^q``) are printed
with ``--fit``; the coefficients used by workflow/rules/common.smk come from such a run
(docs/benchmarks.md, *Per-job resources of the workflow*).

Examples
--------
python benchmarks/bench_job_resources.py --dim 2 --n 1000 10000 100000 --fit
python benchmarks/bench_job_resources.py --dim 3 --n 1000 4000 16000 --fit
python benchmarks/bench_job_resources.py --dim 2 --n 100000 --threads 1 2 --kinds discrete
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

GENERATOR = {  # bidisperse mixtures as in the paper's packings, coordination of bonded solids
    2: {"sizes": "0.5:{a},0.35:{b}", "void_ratio": 0.25, "coordination": 4.5, "dim": 2},
    3: {"sizes": "0.5:{a},0.35:{b}", "void_ratio": 0.6, "coordination": 6.5, "dim": 3},
}
KINDS = ("packing", "discrete", "sc")


def child(kind: str, dim: int, n: int, folder: str) -> None:
    """One job in this process (the parent measures it)."""
    import warnings

    from granmod import io, study

    warnings.simplefilter("ignore")
    packing_file = Path(folder) / f"packing_{dim}d_{n}.nc"
    if kind == "packing":
        gen = dict(GENERATOR[dim])
        gen["sizes"] = gen["sizes"].format(a=n // 2, b=n - n // 2)
        io.write_packing(study.make_packing({"generator": gen}, 1), packing_file)
        return
    result = study.run_job(
        io.read_packing(packing_file),
        scene="bench",
        seed=1,
        ks_kn=0.1,
        method=kind,
        kn=1750.0,
        stiffness_unit="kN/m",
        fields=True,
    )
    io.write_result(result, Path(folder) / f"{kind}_{dim}d_{n}.nc")


def measure(kind: str, dim: int, n: int, folder: str, threads: int) -> dict:
    """Run ``child`` in a fresh process: wall and CPU (user + system) time (s), peak RSS (MiB).

    On a loaded machine the CPU time is the better measure of what the job needs alone.
    """
    env = {**os.environ}
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[var] = str(threads)
    here = str(Path(__file__).parent)
    code = (
        f"import resource, sys, json; sys.path.insert(0, {here!r}); "
        f"import bench_job_resources as b; b.child({kind!r}, {dim}, {n}, {folder!r}); "
        "u = resource.getrusage(resource.RUSAGE_SELF); "
        "print(json.dumps([u.ru_maxrss, u.ru_utime + u.ru_stime]))"
    )
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{kind} {dim}D N={n} failed:\n{proc.stderr}")
    rss_kib, cpu = json.loads(proc.stdout.strip().splitlines()[-1])
    n_real = n
    if kind == "packing":
        from granmod import io

        n_real = io.read_packing(Path(folder) / f"packing_{dim}d_{n}.nc").n_particles
    return {
        "kind": kind,
        "dim": dim,
        "n": n_real,
        "threads": threads,
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "peak_mib": round(rss_kib / 1024, 1),
    }


def fit_power(n: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Least-squares fit ``y = a + b n^p`` (p on a grid, a and b linear; a, b ≥ 0)."""
    best = None
    for p in np.arange(0.8, 2.21, 0.01):
        a_mat = np.column_stack([np.ones_like(n), n**p])
        coef, *_ = np.linalg.lstsq(a_mat, y, rcond=None)
        coef = np.maximum(coef, 0.0)
        err = np.sum(((a_mat @ coef - y) / y) ** 2)  # relative: small and large N alike
        if best is None or err < best[0]:
            best = (err, coef[0], coef[1], p)
    return float(best[1]), float(best[2]), float(best[3])


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dim", type=int, choices=(2, 3), default=2)
    ap.add_argument("--n", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS))
    ap.add_argument("--threads", type=int, nargs="+", default=[1])
    ap.add_argument("--fit", action="store_true", help="fit a + b N^p to memory and time")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for n in args.n:
            # every solve needs the file; this first run also fills numba's cache, so the
            # packing row below is a job on a machine that has run one before
            measure("packing", args.dim, n, folder, 1)
            for kind in args.kinds:
                for threads in args.threads if kind == "discrete" else [1]:
                    row = measure(kind, args.dim, n, folder, threads)
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    if args.fit:
        for kind in args.kinds:
            sel = [r for r in rows if r["kind"] == kind and r["threads"] == args.threads[0]]
            if len(sel) < 3:
                continue
            n = np.array([r["n"] for r in sel], float)
            for key in ("peak_mib", "cpu_s", "wall_s"):
                a, b, p = fit_power(n, np.array([r[key] for r in sel], float))
                print(f"fit {kind} {args.dim}D {key}: {a:.4g} + {b:.4g} N^{p:.2f}")


if __name__ == "__main__":
    main()
