"""The default study (`snakemake --cores 2`) from fresh clones of two git revisions, A/B.

    python benchmarks/bench_default_study.py main HEAD --rounds 2

Each revision is cloned into a temporary directory and its default study run from scratch
(no results, no .snakemake), alternating the revisions for ``--rounds`` rounds so that a
change of the machine's load hits both; each run imports granmod from its own clone's
``src`` (``PYTHONPATH``), with the snakemake of the running interpreter's environment.
Prints one line per run (wall time, the CPU time of snakemake and every job it ran,
snakemake's job count, the load average) and the medians per revision. On a machine shared
with other work the wall time is stretched by the load; the CPU time much less so.
Numbers go to docs/benchmarks.md ("Default study").
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def clone(rev: str, where: Path) -> Path:
    """A fresh clone of this repository at ``rev`` in ``where``."""
    sha = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", rev], check=True, capture_output=True, text=True
    ).stdout.strip()
    dest = where / re.sub(r"[^A-Za-z0-9._-]+", "_", rev)
    subprocess.run(["git", "clone", "-q", str(ROOT), str(dest)], check=True)
    subprocess.run(["git", "-C", str(dest), "checkout", "-q", sha], check=True)
    return dest


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_study(repo: Path, cores: int) -> tuple[float, float, int, str]:
    """Wall and CPU time (s) of ``snakemake --cores`` in ``repo`` from scratch, jobs, load."""
    for stale in ("results/paper", ".snakemake"):
        shutil.rmtree(repo / stale, ignore_errors=True)
    env = {**os.environ, "PYTHONPATH": str(repo / "src"), "OMP_NUM_THREADS": "1"}
    snakemake = Path(sys.executable).with_name("snakemake")
    t0, c0 = time.perf_counter(), _children_cpu()
    out = subprocess.run(
        [str(snakemake), "--cores", str(cores)],
        cwd=repo,
        env=env,
        capture_output=True,
        text=True,
    )
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    if out.returncode:
        raise SystemExit(f"snakemake failed in {repo}:\n{out.stderr[-3000:]}")
    done = re.findall(r"(\d+) of (\d+) steps \(100%\) done", out.stderr)
    jobs = int(done[-1][1]) if done else -1
    load = " ".join(Path("/proc/loadavg").read_text().split()[:3])
    return wall, cpu, jobs, load


def main(argv: list[str] | None = None) -> None:
    """Clone every revision, run the default study in each, alternating, and print times."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("revisions", nargs="+", help="git revisions, e.g. main HEAD")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--cores", type=int, default=2)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="granmod-study-ab-") as tmp:
        repos = {rev: clone(rev, Path(tmp)) for rev in args.revisions}
        times: dict[str, list[tuple[float, float]]] = {rev: [] for rev in args.revisions}
        for k in range(args.rounds):
            for rev, repo in repos.items():
                wall, cpu, jobs, load = run_study(repo, args.cores)
                times[rev].append((wall, cpu))
                print(
                    f"round {k + 1} {rev:>12}: wall {wall:7.1f} s, CPU {cpu:7.1f} s, "
                    f"{jobs} jobs, load {load}"
                )
                sys.stdout.flush()
        for rev, t in times.items():
            wall = statistics.median(w for w, _ in t)
            cpu = statistics.median(c for _, c in t)
            print(f"{rev:>12}: median wall {wall:.1f} s, CPU {cpu:.1f} s of {len(t)} runs")


if __name__ == "__main__":
    main()
