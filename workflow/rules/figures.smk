# The paper's figures as PNG. Each rule gets the figure style slice only: changing a colour
# reruns figures, never a solve. The field figures read the job files of the field Ks/Kn
# (a param) behind their packings' batch manifests (the inputs).
import re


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


# The figures of a scene with fields in one job: one process draws Figs 2-3 from the study
# dataset and, reading the scene's field job files once, each field figure (Figs 4-6) that
# has methods. The scenes of a study that draw the same figures share one rule,
# `scene_figures_<study>` (suffixed by the field figures where a study's scenes differ), its
# scene wildcard limited to them; it takes Figs 2-3 of those scenes from
# `figure_modulus_ratio`, which draws them for every other scene.
for (_study, _kinds), _scenes in field_figure_groups().items():

    rule:
        name:
            scene_figures_rule(_study, _kinds)
        localrule: True
        input:
            study=PATHS["study"],
            batches=lambda wc: field_inputs(wc.study, wc.scene, all_field_methods(wc.study, wc.scene)),
            packings=lambda wc: declared_packings(wc.study, scene_packing_files(wc.study, wc.scene)),
        output:
            **{kind: PATHS[kind] for kind in FIGURE_KINDS[:1] + _kinds},
        wildcard_constraints:
            study=re.escape(_study),
            scene="|".join(re.escape(s) for s in _scenes),
        params:
            granmod_source=rule_fingerprint("scene_figures.py"),
            scene=lambda wc: wc.scene,
            seeds=lambda wc: study_of(wc)["grid"]["seeds"],
            packings=lambda wc: scene_packing_files(wc.study, wc.scene),
            load=lambda wc: scene_of(wc)["load"],
            style=lambda wc: figure_style(),
            figures=lambda wc, output: {
                kind: {"png": output[kind], "methods": field_methods(wc.study, wc.scene, kind)}
                for kind in output.keys()
                if kind != "fig_modulus_ratio"
            },
            jobs=lambda wc: field_job_files(wc.study, wc.scene, all_field_methods(wc.study, wc.scene)),
        log:
            log_pattern("scene_figures", "scene"),
        script:
            "../scripts/scene_figures.py"

    workflow.ruleorder(scene_figures_rule(_study, _kinds), "figure_modulus_ratio")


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
