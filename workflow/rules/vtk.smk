# VTK files (ParaView) of the cell and contact fields of one seed per scene, for every method
# run, plus PNG snapshots (granmod.vtk).


rule vtk:
    input:
        packing=lambda wc: declared_packings(wc.study, [first_packing_file(wc.study, wc.scene)]),
        batches=lambda wc: field_inputs(wc.study, wc.scene, seed=first_seed(wc.study)),
    output:
        directory(PATHS["vtk"]),
    params:
        granmod_source=rule_fingerprint("vtk.py"),
        scene=lambda wc: wc.scene,
        packing=lambda wc: first_packing_file(wc.study, wc.scene),
        load=lambda wc: scene_of(wc)["load"],
        jobs=lambda wc: field_job_files(wc.study, wc.scene, seed=first_seed(wc.study)),
    resources:
        **rule_resources("vtk"),
    log:
        log_pattern("vtk", "scene"),
    script:
        "../scripts/vtk.py"
