"""Benchmark of the krylov estimate against the exact discrete solve (run by hand).

For synthetic periodic networks (:func:`granmod.synthetic.lattice_network`, z = 4.5 in 2D,
6.5 in 3D) and each Ks/Kn: the discrete solve (time, stiffness C), then the krylov estimate
for every preconditioner and ``rtol``: wall time, iterations, the estimated relative error
and the true one ``|C_k - C|_F / |C|_F`` (Voigt), and whether ``C_k - C`` is positive
semi-definite. Every case runs in one process, one after the other, so that the ratios
of one line were measured under the same load.

Examples
--------
python benchmarks/bench_krylov.py --dim 2 --n 10000 100000
python benchmarks/bench_krylov.py --dim 3 --n 10000 --ks-kn 0.01 0.1
python benchmarks/bench_krylov.py --dim 3 --n 10000 --generated   # a generated jammed packing
python benchmarks/bench_krylov.py --dim 3 --n 100000 --generated --save p.nc --ks-kn 0.1
python benchmarks/bench_krylov.py --dim 3 --packing p.nc --ks-kn 0.01 1   # the same packing
python benchmarks/bench_krylov.py --honesty    # the error estimate against the true error
python benchmarks/bench_krylov.py --packing p.nc --stages --preconditioner jacobi   # CPU by stage
python benchmarks/bench_krylov.py --packing p.nc --pairs 3 --ks-kn 0.1 --rtol 0.01 \
    --preconditioner two-level jacobi --precision double single   # A/B, fresh processes

``--honesty`` runs every preconditioner for 1000 iterations (or to convergence) on 2D and 3D
networks (two seeds each) over Ks/Kn = 0, 1e-6, 1e-4, 1e-3 ... 1, keeps the iterates
``C_k`` and replays the stopping rule for ``rtol`` = 1e-1 ... 1e-6: how often the iterate it
stops at is further than ``rtol`` from discrete, by how much at worst, and how many
iterations it takes against the first iterate that is within ``rtol``; every such stop is
printed, and the summary is split at Ks/Kn = 1e-3.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
import warnings

import numpy as np


def make_packing(n: int, dim: int, generated: bool, path: str | None = None):
    """A synthetic network, a generated jammed packing (``--generated``) or a file.

    ``path`` (``--packing``): a packing file, e.g. a generated packing saved once with
    ``--save``.
    """
    if path is not None:
        from granmod.io import read_packing

        return read_packing(path)
    if not generated:
        from granmod.synthetic import lattice_network

        return lattice_network(n, dim, seed=0)
    from granmod.generate import SizeDistribution, generate_packing

    sizes = SizeDistribution.discrete({1.0: n // 2, 1.4: n - n // 2})  # bidisperse, 1 : 1.4
    z = 4.5 if dim == 2 else 6.5
    return generate_packing(sizes, void_ratio=0.25 if dim == 2 else 0.6, coordination=z,
                            dim=dim, seed=0)  # fmt: skip


def run(
    n: int,
    dim: int,
    ks_kn: float,
    rtols: list[float],
    preconditioners: list[str],
    generated: bool = False,
    reference: str = "discrete",
    path: str | None = None,
    save: str | None = None,
) -> list:
    from granmod.calculators.discrete import DiscreteCalculator
    from granmod.calculators.krylov import KrylovCalculator
    from granmod.calculators.selfconsistent import SelfConsistentCalculator
    from granmod.laws import LinearContactLaw

    t = time.perf_counter()
    packing = make_packing(n, dim, generated, path)
    print(json.dumps({"packing": packing.n_particles, "generated": generated, "file": path,
                      "time": time.perf_counter() - t}), flush=True)  # fmt: skip
    if save is not None:
        from granmod.io import write_packing

        write_packing(packing, save)
    law = LinearContactLaw.from_ratio(1.0, ks_kn)
    rows = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = time.perf_counter()
        if reference == "discrete":
            ref = DiscreteCalculator(law).compute(packing, fields=False).result
        else:  # a tight krylov solve (estimated error <= 1e-4) as the reference
            ref = KrylovCalculator(law, rtol=1e-4, preconditioner="two-level", max_iter=20000)
            ref = ref.compute(packing, fields=False).result
        t_discrete = time.perf_counter() - t
        C = ref["stiffness_voigt"].values
        t = time.perf_counter()
        sc = SelfConsistentCalculator(law).compute(packing, fields=False).result
        t_sc = time.perf_counter() - t
        sc_error = float(np.linalg.norm(sc["stiffness_voigt"].values - C) / np.linalg.norm(C))
        for pc in preconditioners:
            for rtol in rtols:
                t = time.perf_counter()
                ds = KrylovCalculator(law, rtol=rtol, preconditioner=pc, max_iter=20000)
                ds = ds.compute(packing, fields=False).result
                wall = time.perf_counter() - t
                Ck = ds["stiffness_voigt"].values
                rows.append(
                    {
                        "dim": packing.dim,
                        "n": packing.n_particles,
                        "ks_kn": ks_kn,
                        "preconditioner": pc,
                        "rtol": rtol,
                        "iterations": int(ds["iterations"]),
                        "error_estimate": float(ds["error_estimate"]),
                        "true_error": float(np.linalg.norm(Ck - C) / np.linalg.norm(C)),
                        "upper_bound_holds": bool(
                            np.linalg.eigvalsh(Ck - C).min() >= -1e-10 * np.abs(C).max()
                        ),
                        "time_krylov": wall,
                        "time_iterations": float(ds["time_iterations"]),
                        "time_discrete": t_discrete,
                        "speedup": t_discrete / wall,
                        "time_sc": t_sc,
                        "sc_error": sc_error,
                        "generated": generated or path is not None,
                        "reference": reference,
                        "load_average": os.getloadavg()[0],
                    }
                )
                print(json.dumps(rows[-1]), flush=True)
    return rows


def _last_window_tail(history: list, window: int = 4) -> float:
    """The earlier estimate: the geometric tail at the last window's contraction (x3)."""
    from granmod.calculators.krylov import ESTIMATE_SAFETY, MAX_CONTRACTION

    k = len(history) - 1
    if k < 2 * window:
        return float("nan")
    recent = float(np.linalg.norm(history[k - window] - history[k]))
    if recent == 0.0:
        return 0.0
    before = float(np.linalg.norm(history[k - 2 * window] - history[k - window]))
    rho = min(recent / before, MAX_CONTRACTION) if before > 0 else 0.0
    return ESTIMATE_SAFETY * recent * max(1.0, rho / (1.0 - rho))


def honesty(sizes: dict[int, list[int]], preconditioners: list[str], cap: int = 1000) -> None:
    """Replay of the stopping rule on the iterates of ``cap`` iterations (or to convergence).

    Networks of every size, two seeds, Ks/Kn from 0 (frictionless) to 1; stops whose rtol
    the true error does not reach within the iterates are not counted. Two rules on the same
    iterates: krylov's (:class:`~granmod.calculators.krylov.ErrorTail`, the slowest window
    so far) and, for comparison, the earlier one that extrapolated at the last window's
    contraction (:func:`_last_window_tail`).
    """
    from granmod.calculators.discrete import DiscreteCalculator
    from granmod.calculators.krylov import ErrorTail, KrylovCalculator, relative_error_estimate
    from granmod.laws import LinearContactLaw
    from granmod.synthetic import lattice_network

    rtols = [1e-1, 1e-2, 1e-3, 1e-4, 1e-6]
    rules = ("slowest window", "last window")
    stats = {
        (pc, regime, rule): {"stops": 0, "above": 0, "worst": 1.0, "overhead": [], "by_rtol": {}}
        for pc in preconditioners
        for regime in ("Ks/Kn >= 1e-3", "Ks/Kn < 1e-3")
        for rule in rules
    }
    for dim, ns in sizes.items():
        for n, seed in ((n, seed) for n in ns for seed in (1, 2)):
            packing = lattice_network(n, dim, seed=seed)
            for ks_kn in (0.0, 1e-6, 1e-4, 1e-3, 1e-2, 1e-1, 1.0):
                law = LinearContactLaw.from_ratio(1.0, ks_kn)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    C = DiscreteCalculator(law).compute(packing, fields=False).result
                    C = C["stiffness_voigt"].values
                    for pc in preconditioners:
                        calc = KrylovCalculator(law, iterations=cap, preconditioner=pc)
                        calc.compute(packing, fields=False)
                        core = calc.history[1:]
                        true = [np.linalg.norm(c - C) / np.linalg.norm(C) for c in core]
                        tail = ErrorTail()
                        estimates = {
                            "slowest window": [
                                relative_error_estimate(c, tail.add(c)) for c in core
                            ],
                            "last window": [
                                relative_error_estimate(c, _last_window_tail(core[: k + 1]))
                                for k, c in enumerate(core)
                            ],
                        }
                        regime = "Ks/Kn >= 1e-3" if ks_kn >= 1e-3 else "Ks/Kn < 1e-3"
                        for rule, rtol in ((rule, rtol) for rule in rules for rtol in rtols):
                            est, s = estimates[rule], stats[(pc, regime, rule)]
                            stop = next((k for k, e in enumerate(est) if e <= rtol), None)
                            need = next((k for k, e in enumerate(true) if e <= rtol), None)
                            if stop is None or need is None:
                                continue
                            s["stops"] += 1
                            per = s["by_rtol"].setdefault(str(rtol), [0, 0, 1.0])
                            per[0] += 1
                            if true[stop] > rtol:
                                print(json.dumps({"above_rtol": {
                                    "rule": rule, "dim": dim, "n": n, "seed": seed, "ks_kn": ks_kn,
                                    "preconditioner": pc, "rtol": rtol, "stop": stop,
                                    "needed": need, "true_over_rtol": true[stop] / rtol,
                                }}), flush=True)  # fmt: skip
                                s["above"] += 1
                                s["worst"] = max(s["worst"], true[stop] / rtol)
                                per[1] += 1
                                per[2] = max(per[2], round(true[stop] / rtol, 2))
                            s["overhead"].append(stop / max(need, 1))
    for (pc, regime, rule), s in stats.items():
        if not s["stops"]:
            continue
        print(
            json.dumps(
                {
                    "preconditioner": pc,
                    "regime": regime,
                    "rule": rule,
                    "stops": s["stops"],
                    "true_error_above_rtol": s["above"],
                    "worst_true_over_rtol": round(s["worst"], 2),
                    "mean_iterations_over_needed": round(float(np.mean(s["overhead"])), 2),
                    "max_iterations_over_needed": round(float(np.max(s["overhead"])), 2),
                    "by_rtol (stops, above, worst ratio)": s["by_rtol"],
                }
            )
        )


def stages(packing, ks_kn: float, preconditioner: str, iterations: int = 10) -> None:
    """CPU time (one thread) of every set-up stage and of ``iterations`` block-CG steps."""
    from collections import defaultdict

    from granmod import iterative
    from granmod.calculators.discrete import (
        assemble_system,
        reduce_network,
        system_preconditioner,
    )
    from granmod.laws import LinearContactLaw
    from granmod.network import ContactNetwork
    from granmod.tensors import voigt_to_full

    kn, ks = LinearContactLaw.from_ratio(1.0, ks_kn).per_contact(packing)
    R0 = float(packing.radii.mean())
    T: dict[str, float] = defaultdict(float)
    clock = time.process_time

    def timed(name, f, *args):
        t = clock()
        out = f(*args)
        T[name] += clock() - t
        return out

    net = timed("network", lambda: ContactNetwork.from_packing(packing, rotations=True,
                                                               length_scale=R0))  # fmt: skip
    red = timed("reduce", reduce_network, net, ks > 0)
    sys_ = timed("assemble W", lambda: assemble_system(net, red, kn / kn.mean(), ks / kn.mean(),
                                                        assemble=False))  # fmt: skip
    M = timed("preconditioner", system_preconditioner, sys_, packing, preconditioner, R0)
    W = sys_.energy_operator
    WT = timed("W^T (CSR)", lambda: W.T.tocsr())
    B = sys_.rhs @ voigt_to_full(packing.dim)
    X, R = np.zeros_like(B), B.copy()
    P = iterative._orthonormal_block(M(R), 1e-13)
    step = np.empty_like(B)
    for _ in range(iterations):
        WP = timed("W P", lambda: W @ P)
        Q = timed("W^T (W P)", lambda: WT @ WP)
        t = clock()
        A = P.T @ Q
        w, V = np.linalg.eigh(0.5 * (A + A.T))
        S = V[:, w > 0] / np.sqrt(w[w > 0])
        alpha = S @ (S.T @ (P.T @ R))
        T["P^T Q, P^T R, alpha"] += clock() - t
        t = clock()
        X += np.matmul(P, alpha, out=step)
        R -= np.matmul(Q, alpha, out=step)
        T["X, R updates"] += clock() - t
        Z = timed("M R", M, R)
        t = clock()
        Z -= P @ (S @ (S.T @ (Q.T @ Z)))
        T["projection"] += clock() - t
        P = timed("orthonormalisation", iterative._orthonormal_block, Z, 1e-13)
    print(json.dumps({"stages_cpu_s": {k: round(v, 3) for k, v in T.items()},
                      "iterations": iterations, "n": packing.n_particles, "ndof": sys_.ndof,
                      "load_average": os.getloadavg()[0]}))  # fmt: skip


def overlap(packing, ks_kn: float, preconditioner: str, repeats: int = 3) -> None:
    """Wall time of the two halves of krylov's set-up, one after the other and side by side.

    The products (:class:`granmod.iterative.GramProduct`) and the preconditioner of one
    fresh set-up, built ``repeats`` times each way, alternated.
    """
    from granmod import iterative
    from granmod.calculators.krylov import _fresh_setup
    from granmod.laws import LinearContactLaw

    kn, ks = LinearContactLaw.from_ratio(1.0, ks_kn).per_contact(packing)
    k0, R0 = float(kn.mean()), float(packing.radii.mean())
    setup = _fresh_setup(packing, kn / k0, ks / k0, preconditioner, R0, False)

    def build_preconditioner():
        return setup.preconditioner(setup.system, None)

    for _ in range(repeats):
        t = time.perf_counter()
        M = build_preconditioner()
        t1 = time.perf_counter()
        gram = setup.gram_product()
        serial = (t1 - t, time.perf_counter() - t1)
        del M, gram
        t = time.perf_counter()
        gram, M = iterative.built_concurrently(setup.gram_product, build_preconditioner)
        together = time.perf_counter() - t
        del M, gram
        print(json.dumps({"n": packing.n_particles, "dim": packing.dim,
                          "preconditioner": preconditioner,
                          "serial_preconditioner_s": round(serial[0], 3),
                          "serial_products_s": round(serial[1], 3),
                          "serial_s": round(sum(serial), 3), "together_s": round(together, 3),
                          "load_average": os.getloadavg()[0]}), flush=True)  # fmt: skip


def sweep(packing, ratios: list[float], rtol: float, preconditioner: str) -> None:
    """A Ks/Kn sweep: cold solves and :func:`sweep_krylov` alternated, then one error check.

    Prints, per mode, the wall time of the sweep and each law's iterations and seconds; the
    true error of every sweep result against a cold solve at rtol 1e-4 of the same law.
    """
    from granmod.calculators.krylov import KrylovCalculator, sweep_krylov
    from granmod.laws import LinearContactLaw

    laws = [LinearContactLaw.from_ratio(1.0, r) for r in ratios]
    params = {"rtol": rtol, "preconditioner": preconditioner}
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for mode in ("cold", "sweep", "cold", "sweep"):
            t = time.perf_counter()
            if mode == "cold":
                res = [KrylovCalculator(law, **params).compute(packing, fields=False).result
                       for law in laws]  # fmt: skip
            else:
                res = sweep_krylov(packing, laws, **params)
            wall = time.perf_counter() - t
            out[mode] = res
            print(json.dumps({"mode": mode, "n": packing.n_particles, "dim": packing.dim,
                              "preconditioner": preconditioner, "rtol": rtol, "wall": wall,
                              "iterations": [int(ds["iterations"]) for ds in res],
                              "seconds": [round(float(ds["time_setup"]) +
                                                float(ds["time_iterations"]) +
                                                float(ds["time_fields"]), 3) for ds in res],
                              "load_average": os.getloadavg()[0]}), flush=True)  # fmt: skip
        errors = []
        for law, ds in zip(laws, out["sweep"], strict=True):
            ref = KrylovCalculator(law, rtol=1e-4, preconditioner="two-level")
            C = ref.compute(packing, fields=False).result["stiffness_voigt"].values
            Ck = ds["stiffness_voigt"].values
            errors.append(float(np.linalg.norm(Ck - C) / np.linalg.norm(C)))
        print(json.dumps({"sweep_true_errors_vs_rtol_1e-4": errors}), flush=True)


def solve_once(packing, ks_kn: float, rtol: float, preconditioner: str, precision: str) -> None:
    """Two krylov solves in this process (the second in steady state), as one JSON line."""
    from granmod.calculators.krylov import KrylovCalculator
    from granmod.laws import LinearContactLaw

    law = LinearContactLaw.from_ratio(1.0, ks_kn)
    runs = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(2):
            calc = KrylovCalculator(law, rtol=rtol, preconditioner=preconditioner,
                                    precision=precision)  # fmt: skip
            t = time.perf_counter()
            ds = calc.compute(packing, fields=False).result
            runs.append({
                "wall": round(time.perf_counter() - t, 3),
                **{k: round(float(ds[k]), 3)
                   for k in ("time_setup", "time_iterations", "time_fields")},
                "iterations": int(ds["iterations"]),
                "precision": str(ds["precision"].values),
                "error_estimate": float(ds["error_estimate"]),
                "C11": float(ds["stiffness_voigt"].values[0, 0]),
            })  # fmt: skip
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(json.dumps({"n": packing.n_particles, "dim": packing.dim, "ks_kn": ks_kn,
                      "preconditioner": preconditioner, "precision": precision, "runs": runs,
                      "peak_rss_gib": round(rss, 2), "load_average": os.getloadavg()[0]}),
          flush=True)  # fmt: skip


def precision_pairs(args: argparse.Namespace) -> None:
    """``--precision`` values alternated, one :func:`solve_once` per fresh process."""
    if args.packing is None:
        raise SystemExit("--pairs needs --packing (one packing for every process)")
    for _ in range(args.pairs):
        for pc in args.preconditioner:
            for precision in args.precision:
                subprocess.run(
                    [sys.executable, __file__, "--solve-once", "--packing", args.packing,
                     "--ks-kn", str(args.ks_kn[0]), "--rtol", str(args.rtol[0]),
                     "--preconditioner", pc, "--precision", precision],
                    check=True,
                )  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dim", type=int, default=2)
    ap.add_argument("--n", type=int, nargs="+", default=[10000])
    ap.add_argument("--ks-kn", type=float, nargs="+", default=[0.01, 0.1])
    ap.add_argument("--rtol", type=float, nargs="+", default=[1e-1, 1e-2, 1e-3])
    ap.add_argument("--preconditioner", nargs="+", default=["amg", "two-level", "jacobi"])
    ap.add_argument("--generated", action="store_true", help="generated jammed packings")
    ap.add_argument(
        "--reference", choices=["discrete", "krylov"], default="discrete",
        help="the exact solve, or krylov at rtol 1e-4 where the exact solve is too costly",
    )  # fmt: skip
    ap.add_argument("--packing", help="read the packing from this file (ignores --n, --dim)")
    ap.add_argument("--save", help="write the (generated) packing to this file, for --packing")
    ap.add_argument("--honesty", action="store_true", help="replay the stopping rule")
    ap.add_argument("--stages", action="store_true", help="CPU time of the stages, one run")
    ap.add_argument(
        "--sweep", action="store_true",
        help="the --ks-kn values as one sweep: cold solves against sweep_krylov",
    )  # fmt: skip
    ap.add_argument(
        "--overlap", action="store_true",
        help="the set-up's products and preconditioner built serially and side by side",
    )  # fmt: skip
    ap.add_argument(
        "--precision", nargs="+", default=["double", "single"],
        help="krylov's precision option, for --pairs",
    )  # fmt: skip
    ap.add_argument(
        "--pairs", type=int, default=0,
        help="alternate the --precision values in fresh processes, this many rounds "
        "(one --ks-kn and --rtol, --packing)",
    )  # fmt: skip
    ap.add_argument("--solve-once", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.solve_once:
        packing = make_packing(args.n[0], args.dim, args.generated, args.packing)
        solve_once(packing, args.ks_kn[0], args.rtol[0], args.preconditioner[0],
                   args.precision[0])  # fmt: skip
        return
    if args.pairs:
        precision_pairs(args)
        return
    if args.overlap:
        packing = make_packing(args.n[0], args.dim, args.generated, args.packing)
        for pc in args.preconditioner:
            overlap(packing, args.ks_kn[0], pc)
        return
    if args.sweep:
        packing = make_packing(args.n[0], args.dim, args.generated, args.packing)
        for pc in args.preconditioner:
            sweep(packing, args.ks_kn, args.rtol[0], pc)
        return
    if args.honesty:
        honesty({2: [500, 2000, 8000], 3: [500, 2000]}, args.preconditioner)
        return
    if args.stages:
        for pc in args.preconditioner:
            stages(make_packing(args.n[0], args.dim, args.generated, args.packing),
                   args.ks_kn[0], pc)  # fmt: skip
        return
    for n in args.n:
        for r in args.ks_kn:
            run(n, args.dim, r, args.rtol, args.preconditioner, args.generated, args.reference,
                args.packing, args.save)  # fmt: skip


if __name__ == "__main__":
    main()
