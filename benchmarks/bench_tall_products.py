"""Benchmark of the tall block products of block CG, chunked against whole-block (run by hand).

For tall (n, q) blocks of the iterative solvers' shapes (2D 10^6 disks: (3e6, 3); 3D 10^5
spheres: (6e5, 6); 3D 10^6: (6e6, 6)): the Gram matrix ``A^T B`` by numpy (``A.T @ B``)
and by :func:`granmod.iterative.tall_gram`, and the update ``X += A @ S`` by numpy and by
:func:`granmod.iterative.tall_update`. Median of ``--repeat`` calls each, the two variants
alternated call by call so that both see the same load; numpy's BLAS on one thread (as in
the iterations, :func:`granmod.iterative.threads_for_sparse_products`).

Example
-------
python benchmarks/bench_tall_products.py --repeat 15
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def timed(f) -> float:
    t = time.perf_counter()
    f()
    return time.perf_counter() - t


def run(n: int, q: int, repeat: int) -> dict:
    from granmod.iterative import tall_gram, tall_update

    rng = np.random.default_rng(0)
    A, B, X = rng.normal(size=(n, q)), rng.normal(size=(n, q)), np.zeros((n, q))
    S = rng.normal(size=(q, q))

    def numpy_update() -> None:
        X.__iadd__(A @ S)

    pairs = {
        "gram": (lambda: A.T @ B, lambda: tall_gram(A, B)),
        "update": (numpy_update, lambda: tall_update(X, A, S)),
    }
    out: dict = {"n": n, "q": q}
    for name, (whole, chunked) in pairs.items():
        whole(), chunked()  # first touch
        t_whole, t_chunked = [], []
        for _ in range(repeat):
            t_whole.append(timed(whole))
            t_chunked.append(timed(chunked))
        out[f"{name}_numpy_ms"] = round(1e3 * float(np.median(t_whole)), 2)
        out[f"{name}_chunked_ms"] = round(1e3 * float(np.median(t_chunked)), 2)
        out[f"{name}_speedup"] = round(float(np.median(t_whole) / np.median(t_chunked)), 2)
    out["load_average"] = os.getloadavg()[0]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15)
    args = ap.parse_args()
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        for n, q in [(3_000_000, 3), (600_000, 6), (6_000_000, 6)]:
            print(json.dumps(run(n, q, args.repeat)), flush=True)


if __name__ == "__main__":
    main()
