# The discrete network solve (the reference): one job per (scene, seed, Ks/Kn). The only
# rule that factorises a stiffness matrix; threads and memory scale with N.


rule solve_discrete:
    input:
        packing=PATHS["packing"],
    output:
        job=PATHS["job"].format(
            study="{study}", scene="{scene}", seed="{seed}", ks_kn="{ks_kn}", method="discrete"
        ),
    params:
        granmod_source=GRANMOD_SOURCE,
        solve=lambda wc: solve_params(wc, "discrete"),
    threads: solver_threads
    resources:
        **rule_resources("solve_discrete"),
    log:
        log_pattern("solve_discrete", "scene", "seed", "ks_kn"),
    script:
        "../scripts/solve.py"
