"""A pressure study: the table of moduli and Walton's forms, the exponents, K(P) figures."""

from pathlib import Path

import xarray as xr

from granmod import figures
from granmod.study import pressure as sp


def main(input, output, *, pressure, style):
    with xr.open_dataset(input.study) as ds:
        table = sp.pressure_table(ds, pressure["materials"], pressure["dims"])
    Path(output.table).parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(output.table, index=False)
    exps = sp.pressure_exponents(table)
    Path(output.exponents).write_text(
        "# Exponents of the moduli against the pressure\n\n"
        "Least-squares slopes of log K and log G against log P per base scene and method, "
        "the same of Walton's forms at each packing's own z and phi, and the ratios to "
        "Walton at the lowest and highest pressure (granmod.study.pressure).\n\n"
        + exps.to_markdown(index=False, floatfmt=".4g")
        + "\n"
    )
    unit = next(iter(pressure["units"].values()), "MPa")
    dim = int(table["dim"].iloc[0])
    u = unit if dim == 3 else f"{unit}*mm"
    fig = sp.pressure_figure(table, dim, unit=u, style=style)
    figures.save_figure(fig, output.png, dpi=style["dpi"])


if "snakemake" in globals():
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
