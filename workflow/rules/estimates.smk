# The micromechanical estimates (uniform strain, local fluctuation, self-consistent): one job
# per (scene, seed, Ks/Kn, method). They never factorise a network matrix (the uniform
# calculator does not even import the discrete one), so one thread and little memory.


rule estimate:
    input:
        packing=PATHS["packing"],
    output:
        job=PATHS["job"],
    wildcard_constraints:
        method="uniform|local|sc",
    params:
        granmod_source=GRANMOD_SOURCE,
        solve=solve_params,
    threads: 1
    resources:
        **rule_resources("estimate"),
    log:
        log_pattern("estimate", "scene", "seed", "ks_kn", "method"),
    script:
        "../scripts/solve.py"
