"""Combine the job datasets of a study into the study dataset (atomic write)."""

from granmod import io
from granmod.study import dataset


def main(input, output, *, study_name, jobs, config, packing_keys, loads, scenes):
    packings = {
        (scene, int(seed)): io.read_packing(p)
        for (scene, seed), p in zip(packing_keys, input.packings, strict=True)
    }
    results = [io.read_result(p) for p in jobs]
    ds = dataset.combine(
        results, packings=packings, loads=loads, study=study_name, config=config, scenes=scenes
    )
    dataset.write_study(ds, output.study)


if "snakemake" in globals():
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
