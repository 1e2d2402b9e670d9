"""The many-packing example study through Snakemake (numbers for docs/benchmarks.md).

Run by hand; the results go to docs/benchmarks.md, "Many-packing study".

    python benchmarks/bench_study.py dry                  # `snakemake -n` on the full study
    python benchmarks/bench_study.py run --seeds 1 --void-ratios 2 --coordinations 2
    python benchmarks/bench_study.py run --seeds 1 --batch packing   # a job per packing

``dry`` times a dry run of config/examples/many_packings.yaml (1000 packings; 10
``scene_batch`` jobs, or 2003 jobs with ``--batch packing``) in a fresh directory: wall time
and the CPU time of the snakemake process (on a machine shared with other work the wall time
is the CPU time stretched by the load; both are printed). ``run`` runs the study on a subset
of its grid (the first seeds, void ratios and coordination numbers) with ``--cores 2`` and
prints the wall time, per packing, and the ``computed``/``reused`` counts of the batches;
``--full`` runs the whole grid. ``--batch`` and ``--scenes-per-job`` override the study's
``batch`` and ``scenes_per_job``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "config" / "examples" / "many_packings.yaml"


def snakemake(work: Path, cfg: Path, *args: str) -> tuple[float, float]:
    """Run snakemake; (wall time, CPU time of it and its children) in seconds."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile")]
    cmd += ["--directory", str(work), "--configfile", str(cfg), *args]
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def subset(args: argparse.Namespace, work: Path) -> Path:
    """The example config, cut to the subset (and batching) of ``args``, in ``work``."""
    cfg = yaml.safe_load(EXAMPLE.read_text())
    st = cfg["studies"]["many"]
    if args.batch:
        st["batch"] = args.batch
    if args.scenes_per_job:
        st["scenes_per_job"] = args.scenes_per_job
    if st.get("batch") != "scene":
        st.pop("scenes_per_job", None)
    if args.what == "run" and not args.full:  # a dry run is of the whole grid
        st["grid"]["seeds"] = st["grid"]["seeds"][: args.seeds]
        vary = st["grid"]["vary"]
        vary["void_ratio"] = vary["void_ratio"][: args.void_ratios]
        vary["coordination"] = vary["coordination"][: args.coordinations]
    path = work / "study.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def main() -> None:
    """Parse the arguments, run the dry run or the study, print JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["dry", "run"])
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--void-ratios", type=int, default=2)
    ap.add_argument("--coordinations", type=int, default=2)
    ap.add_argument("--full", action="store_true", help="run the whole grid")
    ap.add_argument("--batch", choices=["packing", "scene"], help="override the study's batch")
    ap.add_argument("--scenes-per-job", type=int, help="override scenes_per_job")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if args.what == "dry":
            wall, cpu = snakemake(work, subset(args, work), "-n", "--quiet", "rules")
            print(json.dumps({"dry_run_wall_s": round(wall, 1), "dry_run_cpu_s": round(cpu, 1)}))
            return
        cfg = subset(args, work)
        st = yaml.safe_load(cfg.read_text())["studies"]["many"]
        n = len(st["grid"]["seeds"]) * len(st["grid"]["vary"]["void_ratio"])
        n *= len(st["grid"]["vary"]["coordination"])
        wall, cpu = snakemake(work, cfg, "--cores", "2")
        counts = {"computed": 0, "reused": 0}
        jobs = work / "results" / "many" / "jobs"
        for f in [*jobs.rglob("batch.json"), *jobs.glob("scenes*.json")]:
            m = json.loads(f.read_text())
            counts = {k: counts[k] + m[k] for k in counts}
        print(
            json.dumps(
                {
                    "packings": n,
                    "wall_s": round(wall, 1),
                    "cpu_s": round(cpu, 1),
                    "wall_per_packing_s": round(wall / n, 2),
                    "cpu_per_packing_s": round(cpu / n, 2),
                    **counts,
                }
            )
        )


if __name__ == "__main__":
    main()
