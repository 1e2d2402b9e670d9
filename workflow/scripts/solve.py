"""One solve of the grid: read the packing, run one method, write the job dataset."""

from granmod import io, study


def main(input, output, *, solve):
    result = study.run_job(io.read_packing(input.packing), **solve)
    io.write_result(result, output.job)


if "snakemake" in globals():
    smk = snakemake  # noqa: F821 - injected by Snakemake's script directive
    with study.logging_to(smk.log[0] if smk.log else None):
        main(smk.input, smk.output, **study.script_params(smk.params))
