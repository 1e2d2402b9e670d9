"""Table 2: the eqn 75 coefficients of the study dataset as CSV and Markdown, and both
boundaries of the discrete solve against the paper's printed values (table2_paper.csv)."""

import xarray as xr

from granmod.study import report


def main(input, output):
    with xr.open_dataset(input.study) as ds:
        table = report.fourier_table(ds)
        comparison = report.paper_comparison(ds)
        unit = str(ds.attrs.get("length_unit", ""))
    report.write_table(
        table,
        output.csv,
        output.markdown,
        length_unit=unit,
        comparison=comparison,
        comparison_csv=output.paper,
    )


if "snakemake" in globals():
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
