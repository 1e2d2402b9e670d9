"""VTK files (ParaView) and PNG snapshots of one scene's fields, every method (granmod.vtk)."""

from pathlib import Path

from granmod import io, study


def main(input, output, *, scene, load):
    from granmod import vtk

    packing = io.read_packing(input.packing)
    results = {}
    for path in input.jobs:
        ds = io.read_result(path)
        results[ds.attrs["method"]] = ds
    out = Path(output[0])
    out.mkdir(parents=True, exist_ok=True)
    vtk.write_scene_vtk(packing, results, out, scene, load=load)
    for method, ds in results.items():
        vtk.snapshot_png(
            packing,
            ds,
            out / f"{scene}_{method}_cells.png",
            kind="cells",
            title=f"{scene}: {method}, cell stress sig_yy",
        )


if "snakemake" in globals():
    smk = snakemake  # noqa: F821 - injected by Snakemake's script directive
    with study.logging_to(smk.log[0] if smk.log else None):
        main(smk.input, smk.output, **smk.params)
