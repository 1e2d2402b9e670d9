# Snakemake profile for SLURM clusters (snakemake-executor-plugin-slurm, `pip install -e
# '.[slurm]'`):   snakemake --profile workflow/profiles/slurm
# Every packing, solve, scene batch and VTK job is submitted with sbatch; the light
# aggregation, table, report and figure rules are `localrule`s and run where snakemake
# runs. Memory (mem_mb -> --mem), runtime (minutes -> --time) and threads (->
# --cpus-per-task) of each job come from fits of measured peak memory and CPU time against
# the scene's N and dimension (workflow/rules/common.smk, margins under `resources:` in
# the config); override them here per rule. Set your account and partition below:
# config/README.md, *Clusters*. Tested on a single-node cluster by tests/test_slurm.py
# (tests/slurm/start.sh).
executor: slurm
jobs: 200
latency-wait: 60
retries: 1                 # a retry doubles mem_mb and runtime (resources scale with attempt)
rerun-incomplete: true
printshellcmds: false
default-resources:
  # slurm_account: "<your account>"     # default: your default account (sacctmgr)
  # slurm_partition: "<partition>"      # default: the cluster's default partition
  # slurm_extra: "'--qos=<qos>'"        # any other sbatch options
  mem_mb: 2000
  runtime: 30
set-resources:
  # Per-rule overrides of the fitted resources, or a partition per rule, e.g.
  # solve:
  #   slurm_partition: "<bigmem partition>"
  vtk:
    runtime: 60
