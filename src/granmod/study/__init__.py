"""Parameter studies: scenes, the study grid, job datasets and the combined study dataset.

A **scene** names what a user wants to know about one kind of packing: the packing source
(a preset, generator parameters or CSV files), the contact law (``kn``, ``stiffness_unit``),
the load case, the methods and the outputs (moduli, fields, figures, VTK). A **study** is a
grid over scene parameters: Ks/Kn, seeds and methods (dimensions of the study dataset) and,
through ``vary``, packing parameters (coordination, void ratio, size distribution, N), each
combination of which becomes its own scene.

The parts, one module each:

- :mod:`~granmod.study.grid`: the study's vocabulary, scenes and solves
  (:func:`expand_scenes`, :func:`solve_jobs`, :func:`check_study`);
- :mod:`~granmod.study.sources`: the packing of a scene's source (:func:`make_packing`,
  :func:`estimated_n`);
- :mod:`~granmod.study.jobs`: one solve (:func:`run_job`) and a packing's batch of solves
  (:func:`run_batch`: one analysis or factorisation across Ks/Kn, warm starts);
- :mod:`~granmod.study.dataset`: the study dataset (:func:`combine`, with the modulus ratio
  ``M = estimate / discrete`` of the paper's Figs 2-3 and the eqn 75 coefficients);
- :mod:`~granmod.study.provenance`: git commit, code fingerprints, dataset attributes;
- :mod:`~granmod.study.report`: Table 2 and the Markdown report;
- :mod:`~granmod.study.variants`: method variants (:data:`METHOD_VARIANTS`);
- :mod:`~granmod.study.paper`: the paper's Table 2 as printed and the comparison of both
  boundaries of the discrete solve with it (:func:`paper_comparison`).

A study's methods are the registered ones and the variants of :data:`METHOD_VARIANTS`
(``discrete-displacement``: the discrete solve with the paper's displacement boundary).

The Snakemake workflow (``workflow/rules``, its helpers in ``workflow/scripts``) runs one
job per (scene, seed) packing and one batch of solves per packing.

Examples
--------
>>> study = {"scenes": {"A": {"packing": {"preset": "A"}}},
...          "grid": {"seeds": [1, 2], "ks_kn": [0.1, 1.0]}, "field_ks_kn": 0.1}
>>> scenes = expand_scenes(study)
>>> [(j.scene, j.seed, j.ks_kn, j.method) for j in solve_jobs(study)][:2]
[('A', 1, 0.1, 'discrete'), ('A', 1, 0.1, 'uniform')]
"""

from __future__ import annotations

from .dataset import combine, deterministic_part, fourier_dataarray, is_timing, write_study
from .grid import (
    DEFAULT_SCENE,
    DISPLACEMENT_QUANTITIES,
    FIELD_OUTPUTS,
    FOURIER_COEFFICIENTS,
    GENERATOR_KEYS,
    GRID_DIMS,
    METHOD_ORDER,
    MODULI,
    PACKING_MEASURES,
    PRIMARY_MODULUS,
    REFERENCE,
    SCENE_KEYS,
    VARY_KEYS,
    SolveJob,
    check_method_options,
    check_packing_source,
    check_study,
    estimated_particles,
    expand_scenes,
    field_ks_kn,
    format_value,
    law_parameters,
    needs_fields,
    ordered_methods,
    packing_source_files,
    solve_jobs,
    study_methods,
)
from .jobs import (
    BatchError,
    BatchItem,
    BatchReport,
    label_result,
    run_batch,
    run_job,
    solve_key,
    warm_start,
)
from .paper import PAPER_TABLE2, paper_comparison, paper_scenes, paper_value
from .provenance import (
    code_fingerprint,
    git_commit,
    module_closure,
    provenance,
    source_fingerprint,
)
from .report import (
    METHOD_LABELS,
    comparison_markdown,
    fourier_table,
    modulus_ratio_summary,
    report_markdown,
    table_markdown,
    write_report,
    write_table,
)
from .sources import estimated_n, make_packing, resize_distribution
from .variants import DISPLACEMENT_REFERENCE, METHOD_VARIANTS, base_method, method_options

__all__ = [
    "DEFAULT_SCENE",
    "DISPLACEMENT_QUANTITIES",
    "DISPLACEMENT_REFERENCE",
    "FIELD_OUTPUTS",
    "FOURIER_COEFFICIENTS",
    "GENERATOR_KEYS",
    "GRID_DIMS",
    "METHOD_LABELS",
    "METHOD_ORDER",
    "METHOD_VARIANTS",
    "MODULI",
    "PACKING_MEASURES",
    "PAPER_TABLE2",
    "PRIMARY_MODULUS",
    "REFERENCE",
    "SCENE_KEYS",
    "VARY_KEYS",
    "BatchError",
    "BatchItem",
    "BatchReport",
    "SolveJob",
    "base_method",
    "check_method_options",
    "check_packing_source",
    "check_study",
    "code_fingerprint",
    "combine",
    "comparison_markdown",
    "deterministic_part",
    "estimated_n",
    "estimated_particles",
    "expand_scenes",
    "field_ks_kn",
    "format_value",
    "fourier_dataarray",
    "fourier_table",
    "git_commit",
    "is_timing",
    "label_result",
    "law_parameters",
    "make_packing",
    "method_options",
    "module_closure",
    "modulus_ratio_summary",
    "needs_fields",
    "ordered_methods",
    "packing_source_files",
    "paper_comparison",
    "paper_scenes",
    "paper_value",
    "provenance",
    "report_markdown",
    "resize_distribution",
    "run_batch",
    "run_job",
    "solve_jobs",
    "solve_key",
    "source_fingerprint",
    "study_methods",
    "table_markdown",
    "warm_start",
    "write_report",
    "write_study",
    "write_table",
]
