"""Figs 4-5: frequency distributions of cell stresses or strains for one scene."""

from granmod import figures
from granmod.study.jobs import read_job_dataset


def main(input, output, *, kind, scene, load, style, jobs):
    results = {}
    for path in jobs:
        ds = read_job_dataset(path)
        results.setdefault(ds.attrs["method"], []).append(ds)
    ks = next(iter(results.values()))[0].attrs["ks_kn"]
    fig = figures.cell_field_figure(
        results,
        kind,
        load=load,
        bins=style["bins"],
        style=style,
        title=f"Packing {scene}, Ks/Kn = {ks:g}: ",
    )
    figures.save_figure(fig, output.png, dpi=style["dpi"])


if "snakemake" in globals():
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
