# Snakemake profile for SLURM clusters (snakemake-executor-plugin-slurm):
#   snakemake --profile workflow/profiles/slurm
# Every solve and packing job is submitted with sbatch; the light aggregation, table, report
# and figure rules are `localrule`s and run where snakemake runs. Memory (mem_mb), runtime
# (minutes) and threads of each job come from the rules' resources, scaled with the number of
# particles N in workflow/rules/common.smk (coefficients under `resources:` in
# config/config.yaml); override them here per rule. See config/README.md.
executor: slurm
jobs: 200
latency-wait: 60
retries: 1                 # a retry doubles mem_mb and runtime (resources scale with attempt)
rerun-incomplete: true
printshellcmds: false
default-resources:
  # slurm_account: "<your account>"     # usually required by the cluster
  # slurm_partition: "<partition>"
  mem_mb: 2000
  runtime: 30
set-resources:
  # Per-rule overrides. solve_discrete (the sparse Cholesky factorisation) takes its threads
  # (-> --cpus-per-task), mem_mb and runtime from functions of N; pin a partition here, e.g.
  # solve_discrete:
  #   slurm_partition: "<bigmem partition>"
  vtk:
    runtime: 60
