"""Table 2: the eqn 75 coefficients of the study dataset as CSV and Markdown."""

import xarray as xr

from granmod import study


def main(input, output):
    with xr.open_dataset(input.study) as ds:
        table = study.fourier_table(ds)
        unit = str(ds.attrs.get("length_unit", ""))
    study.write_table(table, output.csv, output.markdown, length_unit=unit)


if "snakemake" in globals():
    smk = snakemake  # noqa: F821 - injected by Snakemake's script directive
    with study.logging_to(smk.log[0] if smk.log else None):
        main(smk.input, smk.output, **study.script_params(smk.params))
