"""Build one packing (preset, generator or CSV) and write it (netCDF)."""

from granmod import io
from granmod.study import sources


def main(input, output, *, packing):
    io.write_packing(sources.make_packing(packing["source"], packing["seed"]), output[0])


if "snakemake" in globals():
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
