"""Speed-accuracy trade study: run the methods over N and Ks/Kn, write dataset, figures, table."""

import sys
import time

from granmod import tradeoff


def progress(msg):
    """One line per method run, to stderr (the job's log file)."""
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def main(input, output, **params):
    """``output``: dataset (.nc), pareto (.png), scaling (.png), table (.md)."""
    tradeoff.main(output, progress=progress, **params)


if "snakemake" in globals():
    from workflow_support import run_script

    run_script(snakemake, main)  # noqa: F821 - injected by Snakemake's script directive
