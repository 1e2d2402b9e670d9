"""The Markdown report of a study: dataset, packings, M, Table 2, figures, VTK files."""

import os
from pathlib import Path

import pandas as pd
import xarray as xr

from granmod.study import report as study_report

CAPTIONS = {
    "fig_modulus_ratio": "Figs 2–3: modulus ratio M against Ks/Kn",
    "fig_cell_stress": "Fig. 4: frequency distributions of cell stresses",
    "fig_cell_strain": "Fig. 5: frequency distributions of cell strains",
    "fig_displacement": "Fig. 6: directional distributions of relative displacements",
}


def main(input, output, *, figures, vtk, vtk_dirs):
    here = os.path.dirname(output.report)
    rel = lambda p: os.path.relpath(p, here)  # noqa: E731
    table = pd.read_csv(input.table[0]) if input.table else None
    with xr.open_dataset(input.study) as ds:
        text = study_report.report_markdown(
            ds,
            table=table,
            figures={CAPTIONS[k]: [rel(p) for p in v] for k, v in figures.items() if v},
            vtk={scene: rel(p) for scene, p in vtk.items()},
            snapshots={
                scene: [rel(p) for p in sorted(Path(d).glob("*.png"))]
                for scene, d in vtk_dirs.items()
            },
            study_file=rel(input.study),
        )
    study_report.write_report(text, output.report)


if "snakemake" in globals():
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
