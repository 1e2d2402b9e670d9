# The solves: one job per (scene, seed) packing computes every method and Ks/Kn its scene
# asks for (granmod.study.jobs.run_batch): one symbolic analysis of the discrete factor
# across Ks/Kn, the self-consistent iteration warm-started from the neighbouring Ks/Kn.
# Each solve lands in its own job file tagged with the key of what it depends on; the
# job's output is the batch manifest. A rerun batch reuses every job file whose key still
# matches: a new Ks/Kn value computes only that value, a restarted study only what is
# missing. A scene without `discrete` never factorises, and asks for one thread.


rule solve:
    input:
        packing=PATHS["packing"],
    output:
        batch=PATHS["batch"],
    params:
        granmod_source=rule_fingerprint("solve.py"),
        batch=batch_params,
    threads: batch_threads
    resources:
        **rule_resources("solve"),
    log:
        log_pattern("solve", "scene", "seed"),
    script:
        "../scripts/solve.py"
