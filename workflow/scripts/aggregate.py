"""Combine the job datasets of a study into the study dataset (atomic write)."""

from granmod import io, study


def main(input, output, *, study_name, config, packing_keys, loads, scenes):
    packings = {
        (scene, int(seed)): io.read_packing(p)
        for (scene, seed), p in zip(packing_keys, input.packings, strict=True)
    }
    results = [io.read_result(p) for p in input.jobs]
    ds = study.combine(
        results, packings=packings, loads=loads, study=study_name, config=config, scenes=scenes
    )
    study.write_study(ds, output.study)


if "snakemake" in globals():
    smk = snakemake  # noqa: F821 - injected by Snakemake's script directive
    with study.logging_to(smk.log[0] if smk.log else None):
        main(smk.input, smk.output, **study.script_params(smk.params))
