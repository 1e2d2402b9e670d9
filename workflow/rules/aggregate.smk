# One combined study dataset per study (dims scene, seed, ks_kn, method, ...), with the
# modulus ratio M = estimate / discrete, diagnostics, timings, the eqn 75 coefficients and
# provenance; then Table 2 and the Markdown report.


rule aggregate:
    localrule: True
    # first of the jobs ready with it (e.g. VTK): the figures, Table 2 and the report wait for it
    priority: 1
    input:
        batches=lambda wc: batch_files(wc.study),
        packings=lambda wc: packing_files(wc.study),
    output:
        study=PATHS["study"],
    params:
        granmod_source=rule_fingerprint("aggregate.py"),
        study_name=lambda wc: wc.study,
        jobs=lambda wc: job_files(wc.study),
        config=lambda wc: {"study": wc.study, "config": study_of(wc), "scenes": SCENES[wc.study]},
        packing_keys=lambda wc: aggregate_packing_keys(wc.study),
        packings=lambda wc: aggregate_packing_paths(wc.study),
        solves=lambda wc: solves_files(wc.study),
        loads=lambda wc: {name: sc["load"] for name, sc in SCENES[wc.study].items()},
        scenes=lambda wc: SCENES[wc.study],
    log:
        log_pattern("aggregate"),
    script:
        "../scripts/aggregate.py"


rule table2:
    localrule: True
    input:
        study=PATHS["study"],
    output:
        csv=PATHS["table_csv"],
        markdown=PATHS["table_md"],
        paper=PATHS["table_paper_csv"],
    params:
        granmod_source=rule_fingerprint("table2.py"),
    log:
        log_pattern("table2"),
    script:
        "../scripts/table2.py"


rule report:
    localrule: True
    input:
        study=PATHS["study"],
        table=lambda wc: [path("table_csv", study=wc.study)] if has_table(wc.study) else [],
        figures=lambda wc: [f for files in figure_files(wc.study).values() for f in files],
        vtk=lambda wc: vtk_dirs(wc.study),
    output:
        report=PATHS["report"],
    params:
        granmod_source=rule_fingerprint("report.py"),
        figures=lambda wc: figure_files(wc.study),
        vtk=lambda wc: {s: vtk_file(wc.study, s) for s in vtk_scenes(wc.study)} if vtk_available() else {},
        vtk_dirs=lambda wc: dict(zip(vtk_scenes(wc.study), vtk_dirs(wc.study))),
    log:
        log_pattern("report"),
    script:
        "../scripts/report.py"
