"""VTK files (ParaView) and PNG snapshots of one scene's fields, every method (granmod.vtk)."""

from pathlib import Path

from granmod import io
from granmod.study.jobs import read_job_dataset


def main(input, output, *, scene, packing, load, jobs):
    """The scene's VTK files and a snapshot per method and kind (cells, contacts)."""
    from granmod import vtk

    packing = io.read_packing(packing)
    results = {}
    for path in jobs:
        ds = read_job_dataset(path)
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
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
