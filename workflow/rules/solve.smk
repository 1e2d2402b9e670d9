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


# A study with `batch: scene` (many small packings): one job per group of `scenes_per_job`
# scenes builds each seed's packing (reused while its key matches) and runs its batch of
# solves, all in one process (one start-up, numba's included, for all those packings); each
# packing's solves go to one solves file, reused solve by solve by key as above. The job's
# output is the group's manifest.


rule scene_batch:
    input:
        group_packing_inputs,
    output:
        batch=PATHS["scene_batch"],
    params:
        granmod_source=rule_fingerprint("scene_batch.py"),
        batch=group_batch_params,
    threads: group_threads
    resources:
        **rule_resources("scene_batch"),
    log:
        log_pattern("scene_batch", "group"),
    script:
        "../scripts/scene_batch.py"
