"""A packing's batch of solves: read the packing, run every method and Ks/Kn, write the manifest.

The job files are written one by one as they are solved (granmod.study.jobs.run_batch);
the manifest (the rule's output) is written last, atomically, so an interrupted batch has
none and reruns, reusing the job files already written.
"""

import json
import sys
import time

from granmod import io
from granmod.study import jobs


def progress(msg):
    """One line per solve, to stderr (the job's log file)."""
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def main(input, output, *, batch):
    packing = io.read_packing(input.packing)
    report = jobs.run_batch(packing, progress=progress, **batch)
    manifest = {
        "scene": batch["scene"],
        "seed": batch["seed"],
        "jobs": {it["path"]: it["key"] for it in batch["items"]},
        "computed": len(report.computed),
        "reused": len(report.reused),
    }
    with io.atomic_write(output.batch) as (tmp,):
        tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))


if "snakemake" in globals():
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
