# granmod workflow: `snakemake --cores 2` from the repository root runs the default study
# (config/config.yaml); `--configfile config/test.yaml` runs the CI study instead.
# Rules by stage in workflow/rules, thin scripts in workflow/scripts, science in src/granmod.
import os

from snakemake.utils import min_version

min_version("8.0")

# The default study unless --configfile/--config gave one (relative to this file, so that
# --directory elsewhere works).
if not config:

    configfile: os.path.join(workflow.basedir, "config", "config.yaml")


include: "workflow/rules/common.smk"
include: "workflow/rules/packings.smk"
include: "workflow/rules/solve.smk"
include: "workflow/rules/aggregate.smk"
include: "workflow/rules/figures.smk"
include: "workflow/rules/vtk.smk"
include: "workflow/rules/tradeoff.smk"


rule all:
    default_target: True
    localrule: True
    input:
        all_targets(),
