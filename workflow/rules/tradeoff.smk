# The speed-accuracy trade study (granmod.tradeoff): every method over growing N and Ks/Kn
# against discrete, one job that writes the dataset, the Pareto and scaling figures and the
# table. Opt-in: `snakemake tradeoff --cores 2` (not part of the default target `all`).
# The job is timed, so it asks for the cores it may use (the discrete solve is threaded) and
# should run alone; its memory and runtime scale with the largest N of the `tradeoff:` section.


rule tradeoff:
    output:
        dataset=path("tradeoff_dataset"),
        pareto=path("tradeoff_pareto"),
        scaling=path("tradeoff_scaling"),
        table=path("tradeoff_table"),
    params:
        granmod_source=rule_fingerprint("tradeoff.py"),
        **tradeoff_params(),
    threads: tradeoff_threads()
    resources:
        mem_mb=tradeoff_mem_mb,
        runtime=tradeoff_runtime_min,
    log:
        path("tradeoff_log"),
    script:
        "../scripts/tradeoff.py"
