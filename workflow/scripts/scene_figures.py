"""The figures of one scene with fields: Figs 2-3, and each of Figs 4-6 that has methods.

Figs 2-3: the modulus ratio; Figs 4-6: cell stresses, cell strains, relative
displacements. The scene's field job files are read once; each field figure shows its
configured methods.
"""

import xarray as xr

from granmod import figures as gfig
from granmod import io
from granmod.study.jobs import read_job_dataset

#: The field of each cell-field figure (the relative displacements are Fig. 6's own).
CELL_FIELD = {"fig_cell_stress": "stress", "fig_cell_strain": "strain"}


# PLR0913: waived: the rule's params as keywords
def main(input, output, *, scene, seeds, packings, load, style, figures, jobs):  # noqa: PLR0913
    """Figs 2-3 from the study dataset, then each of ``figures`` (kind -> png, methods)."""
    with xr.open_dataset(input.study) as ds:
        fig = gfig.modulus_ratio_figure(ds, scene, style=style)
    gfig.save_figure(fig, output.fig_modulus_ratio, dpi=style["dpi"])
    results = {}
    for path in jobs:
        ds = read_job_dataset(path)
        results.setdefault(ds.attrs["method"], []).append(ds)
    ks = next(iter(results.values()))[0].attrs["ks_kn"]
    title = f"Packing {scene}, Ks/Kn = {ks:g}: "
    read = {}
    for kind, spec in figures.items():
        shown = {m: dss for m, dss in results.items() if m in spec["methods"]}
        if kind in CELL_FIELD:
            fig = gfig.cell_field_figure(
                shown, CELL_FIELD[kind], load=load, bins=style["bins"], style=style, title=title
            )
        else:
            if not read:
                read = {int(s): io.read_packing(p) for s, p in zip(seeds, packings, strict=True)}
            data = {m: [(read[int(d.attrs["seed"])], d) for d in dss] for m, dss in shown.items()}
            fig = gfig.relative_displacement_figure(
                data, load=load, bins=style["polar_bins"], style=style, title=title
            )
        gfig.save_figure(fig, spec["png"], dpi=style["dpi"])


if "snakemake" in globals():
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
