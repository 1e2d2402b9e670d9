"""Wall time of one small ``granmod moduli`` job against the import of its dependencies.

Runs, alternately (A B A B ...), the job

    granmod moduli A.nc --method discrete --json --kn 1750 --ks-kn 0.1

on the default study's packing A (144 disks, written once with ``granmod pack --preset A``)
and the yardstick

    python -c "import numpy, scipy.sparse, xarray, netCDF4"

each as a fresh process timed from outside (start to exit), and reports the median wall
time of each and the median of the pairwise ratios job / yardstick (pairing keeps the ratio
meaningful when the machine's speed drifts). ``--profile`` also prints the job's own split:
``python -X importtime`` (the ten largest cumulative imports) and the diagnostics
``time_*``.

Examples
--------
python benchmarks/bench_job_overhead.py --runs 15
python benchmarks/bench_job_overhead.py --runs 15 --method uniform --profile
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

YARDSTICK = "import numpy, scipy.sparse, xarray, netCDF4"


def wall(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def spread(x) -> dict[str, float]:
    return {"min": float(np.min(x)), "median": float(np.median(x)), "max": float(np.max(x))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=11)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--method", default="discrete")
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--json", help="write the figures as JSON")
    args = ap.parse_args()

    granmod = shutil.which("granmod", path=os.path.dirname(sys.executable)) or "granmod"
    tmp = Path(tempfile.mkdtemp())
    packing = tmp / "A.nc"
    subprocess.run(
        [granmod, "pack", "--preset", "A", "--seed", "1", "-o", str(packing), "-q"],
        check=True,
        stdout=subprocess.DEVNULL,
    )
    job = [granmod, "moduli", str(packing), "--method", args.method, "--json"]
    job += ["--kn", "1750", "--ks-kn", "0.1", "--stiffness-unit", "kN/m"]
    base = [sys.executable, "-c", YARDSTICK]
    for _ in range(args.warmup):
        wall(job), wall(base)
    a, b = [], []
    for _ in range(args.runs):
        a.append(wall(job))
        b.append(wall(base))
    out = {
        "job": " ".join(["granmod", *job[1:]]).replace(str(packing), "A.nc"),
        "yardstick": f'python -c "{YARDSTICK}"',
        "runs": args.runs,
        "job_wall_s": spread(a),
        "yardstick_wall_s": spread(b),
        "ratio": spread(np.divide(a, b)),
    }
    print(json.dumps(out, indent=1))
    if args.profile:
        res = subprocess.run(
            [sys.executable, "-X", "importtime", "-m", "granmod", *job[1:]],
            capture_output=True,
            text=True,
            check=True,
        )
        rows = []
        for line in res.stderr.splitlines():
            parts = line.split("|")
            if line.startswith("import time:") and len(parts) == 3 and parts[1].strip().isdigit():
                rows.append((int(parts[1]), parts[2].rstrip()))
        print("largest cumulative imports (ms):")
        for us, name in sorted(rows, reverse=True)[:10]:
            print(f"  {us / 1e3:8.1f} {name}")
        diag = json.loads(res.stdout)["diagnostics"]
        print({k: round(v, 4) for k, v in diag.items() if k.startswith(("time_", "wall"))})
        print("solver:", diag.get("solver"))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
