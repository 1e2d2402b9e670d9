"""A group of scenes' packings and their solves in one process (``batch: scene``).

For each seed: the packing (read back when the packing file and the solves file carry its
current key, else built and written), then its batch of solves
(granmod.study.jobs.run_batch): the moduli-only ones kept in one solves file per packing,
written atomically once the packing's batch is done, each one with fields in its job file.
A solve whose key matches is reused; the scene's manifest (the rule's output) is written
last, so an interrupted job has none and reruns, reusing what was written.
"""

import json
import sys
import time
from pathlib import Path

from granmod import io
from granmod.errors import GranmodError
from granmod.study import jobs, sources


def progress(msg):
    """One line per packing and solve, to stderr (the job's log file)."""
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def packing_of(source, pk, store):
    """The packing of one seed: its file when current, else built and written."""
    path = Path(pk["packing"])
    if store.packing_key == pk["packing_key"] and path.is_file():
        try:
            packing = io.read_packing(path)
        except GranmodError as exc:
            progress(f"rebuilding seed {pk['seed']}: {exc}")
        else:
            progress(f"reused packing seed {pk['seed']} <- {path}")
            return packing
    packing = sources.make_packing(source, pk["seed"])
    path.parent.mkdir(parents=True, exist_ok=True)
    io.remove_stale_temporaries(path)  # a killed write's leftover
    io.write_packing(packing, path)
    progress(f"built packing seed {pk['seed']} -> {path}")
    return packing


def run_scene(scene, counts, failures):
    """Every seed of one scene: packing, batch of solves, solves file."""
    for pk in scene["packings"]:
        store = jobs.SolveStore(pk["solves"])
        packing = packing_of(scene["source"], pk, store)
        try:
            report = jobs.run_batch(
                packing,
                scene=scene["scene"],
                seed=pk["seed"],
                kn=scene["kn"],
                stiffness_unit=scene["stiffness_unit"],
                items=pk["items"],
                options=scene["options"],
                law=scene["law"],
                progress=progress,
                store=store,
            )
        except jobs.BatchError as exc:  # the others still run; reported at the end
            failures.append(exc)
        else:
            counts["computed"] += len(report.computed)
            counts["reused"] += len(report.reused)
        finally:
            store.write(pk["items"], jobs.packing_digest(packing), pk["packing_key"])


def main(input, output, *, batch):
    """Every scene of the group, then the manifest (a failure: after all the others ran)."""
    counts = {"computed": 0, "reused": 0}
    failures = []
    for scene in batch["scenes"]:
        run_scene(scene, counts, failures)
    if failures:
        failed = [f for exc in failures for f in exc.failures]
        raise jobs.BatchError("\n".join(str(exc) for exc in failures), failed)
    manifest = {
        "scenes": [scene["scene"] for scene in batch["scenes"]],
        "solves": {
            pk["solves"]: {it["path"]: it["key"] for it in pk["items"] if not it["fields"]}
            for scene in batch["scenes"]
            for pk in scene["packings"]
        },
        "jobs": {
            it["path"]: it["key"]
            for scene in batch["scenes"]
            for pk in scene["packings"]
            for it in pk["items"]
            if it["fields"]
        },
        **counts,
    }
    with io.atomic_write(output.batch) as (tmp,):
        tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))


if "snakemake" in globals():
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
