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
    vtk.write_scene_vtk(packing, results, out, scene, load=load)
    for method, ds in results.items():
        for kind in ("cells", "contacts"):
            vtk.snapshot_png(
                packing,
                ds,
                out / f"{scene}_{method}_{kind}.png",
                kind=kind,
                scene=scene,
                load=load,
            )


if "snakemake" in globals():
    smk = snakemake  # noqa: F821 - injected by Snakemake's script directive
    with study.logging_to(smk.log[0] if smk.log else None):
        main(smk.input, smk.output, **study.script_params(smk.params))
