# One job per (scene, seed): the packing, from a preset, the generator or CSV files.


rule packing:
    input:
        unpack(packing_inputs),
    output:
        PATHS["packing"],
    params:
        granmod_source=rule_fingerprint("packing.py"),
        packing=packing_params,
    resources:
        **rule_resources("packing"),
    log:
        log_pattern("packing", "scene", "seed"),
    script:
        "../scripts/packing.py"
