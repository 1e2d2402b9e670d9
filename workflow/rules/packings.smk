# One job per (scene, seed): the packing, from a preset, the generator or CSV files.


rule packing:
    input:
        unpack(packing_inputs),
    output:
        PATHS["packing"],
    params:
        granmod_source=GRANMOD_SOURCE,
        packing=packing_params,
    resources:
        mem_mb=mem_mb,
        runtime=runtime_min,
    log:
        log_pattern("packing", "scene", "seed"),
    script:
        "../scripts/packing.py"
