"""Speed-accuracy trade study: run the methods over N and Ks/Kn, write dataset, figures, table."""

from granmod import tradeoff


def main(input, output, **params):
    """``output``: dataset (.nc), pareto (.png), scaling (.png), table (.md)."""
    tradeoff.main(output, **params)


if "snakemake" in globals():
    smk = snakemake  # noqa: F821 - injected by Snakemake's script directive
    main(smk.input, smk.output, **smk.params)
