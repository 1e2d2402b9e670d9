"""Fig. 6: polar directional distributions of normal and tangential relative displacements."""

from granmod import figures, io
from granmod.study.jobs import read_job_dataset


def main(input, output, *, scene, seeds, load, style, jobs):
    packings = {int(s): io.read_packing(p) for s, p in zip(seeds, input.packings, strict=True)}
    data = {}
    for path in jobs:
        ds = read_job_dataset(path)
        data.setdefault(ds.attrs["method"], []).append((packings[int(ds.attrs["seed"])], ds))
    ks = next(iter(data.values()))[0][1].attrs["ks_kn"]
    fig = figures.relative_displacement_figure(
        data,
        load=load,
        bins=style["polar_bins"],
        style=style,
        title=f"Packing {scene}, Ks/Kn = {ks:g}: ",
    )
    figures.save_figure(fig, output.png, dpi=style["dpi"])


if "snakemake" in globals():
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
