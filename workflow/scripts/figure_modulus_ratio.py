"""Figs 2-3: M = estimate / discrete against Ks/Kn for one scene."""

import xarray as xr

from granmod import figures


def main(input, output, *, scene, style):
    with xr.open_dataset(input.study) as ds:
        fig = figures.modulus_ratio_figure(ds, scene, style=style)
    figures.save_figure(fig, output.png, dpi=style["dpi"])


if "snakemake" in globals():
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
