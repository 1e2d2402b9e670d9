"""Build one packing (preset, generator or CSV) and write it (netCDF)."""

from granmod import io, study


def main(input, output, *, packing):
    io.write_packing(study.make_packing(packing["source"], packing["seed"]), output[0])


if "snakemake" in globals():
    smk = snakemake  # noqa: F821 - injected by Snakemake's script directive
    with study.logging_to(smk.log[0] if smk.log else None):
        main(smk.input, smk.output, **study.script_params(smk.params))
