"""Speed-accuracy trade study: run the methods over N and Ks/Kn, write dataset, figures, table."""

import sys
import time

from granmod import study, tradeoff


def progress(msg):
    """One line per method run, to stderr (the job's log file)."""
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def main(input, output, **params):
    """``output``: dataset (.nc), pareto (.png), scaling (.png), table (.md)."""
    tradeoff.main(output, progress=progress, **params)


if "snakemake" in globals():
    smk = snakemake  # noqa: F821 - injected by Snakemake's script directive
    with study.logging_to(smk.log[0] if smk.log else None):
        main(smk.input, smk.output, **study.script_params(smk.params))
