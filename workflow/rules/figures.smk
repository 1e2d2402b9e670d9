# The paper's figures as PNG. Each rule gets the figure style slice only: changing a colour
# reruns figures, never a solve. The field figures read the job files of the field Ks/Kn
# (a param) behind their packings' batch manifests (the inputs).


rule figure_modulus_ratio:
    localrule: True
    input:
        study=PATHS["study"],
    output:
        png=PATHS["fig_modulus_ratio"],
    params:
        granmod_source=rule_fingerprint("figure_modulus_ratio.py"),
        scene=lambda wc: wc.scene,
        style=lambda wc: figure_style(),
    log:
        log_pattern("figure_modulus_ratio", "scene"),
    script:
        "../scripts/figure_modulus_ratio.py"


rule figure_cell_stress:
    localrule: True
    input:
        batches=lambda wc: field_inputs(wc.study, wc.scene, field_methods(wc.study, wc.scene, "fig_cell_stress")),
    output:
        png=PATHS["fig_cell_stress"],
    params:
        granmod_source=rule_fingerprint("figure_cell_fields.py"),
        kind="stress",
        scene=lambda wc: wc.scene,
        load=lambda wc: scene_of(wc)["load"],
        style=lambda wc: figure_style(),
        jobs=lambda wc: field_job_files(wc.study, wc.scene, field_methods(wc.study, wc.scene, "fig_cell_stress")),
    log:
        log_pattern("figure_cell_stress", "scene"),
    script:
        "../scripts/figure_cell_fields.py"


rule figure_cell_strain:
    localrule: True
    input:
        batches=lambda wc: field_inputs(wc.study, wc.scene, field_methods(wc.study, wc.scene, "fig_cell_strain")),
    output:
        png=PATHS["fig_cell_strain"],
    params:
        granmod_source=rule_fingerprint("figure_cell_fields.py"),
        kind="strain",
        scene=lambda wc: wc.scene,
        load=lambda wc: scene_of(wc)["load"],
        style=lambda wc: figure_style(),
        jobs=lambda wc: field_job_files(wc.study, wc.scene, field_methods(wc.study, wc.scene, "fig_cell_strain")),
    log:
        log_pattern("figure_cell_strain", "scene"),
    script:
        "../scripts/figure_cell_fields.py"


rule figure_relative_displacement:
    localrule: True
    input:
        batches=lambda wc: field_inputs(wc.study, wc.scene, field_methods(wc.study, wc.scene, "fig_displacement")),
        packings=lambda wc: scene_packing_files(wc.study, wc.scene),
    output:
        png=PATHS["fig_displacement"],
    params:
        granmod_source=rule_fingerprint("figure_relative_displacement.py"),
        scene=lambda wc: wc.scene,
        seeds=lambda wc: study_of(wc)["grid"]["seeds"],
        load=lambda wc: scene_of(wc)["load"],
        style=lambda wc: figure_style(),
        jobs=lambda wc: field_job_files(wc.study, wc.scene, field_methods(wc.study, wc.scene, "fig_displacement")),
    log:
        log_pattern("figure_relative_displacement", "scene"),
    script:
        "../scripts/figure_relative_displacement.py"


# A pressure study (scenes of pressure packings): the moduli against P with Walton's closed
# forms (a study dataset holds one dimension), and the table of fitted exponents (granmod.study.pressure).
rule figure_pressure:
    localrule: True
    input:
        study=PATHS["study"],
    output:
        table=PATHS["pressure_table"],
        exponents=PATHS["pressure_exponents"],
        png=PATHS["fig_pressure"],
    params:
        granmod_source=rule_fingerprint("figure_pressure.py"),
        pressure=pressure_params,
        style=lambda wc: figure_style(),
    log:
        log_pattern("figure_pressure"),
    script:
        "../scripts/figure_pressure.py"
