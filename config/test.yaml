# The CI study: one small packing, two Ks/Kn values, all methods; runs in seconds.
# snakemake --cores 2 --configfile config/test.yaml
results: results

studies:
  ci:
    description: smoke test of every rule on one small packing
    scenes:
      tiny:
        packing: {preset: A}
        outputs: {vtk: true}
    defaults:
      law: {kn: 1750.0, stiffness_unit: kN/m}
      methods: [discrete, uniform, local, sc]
      outputs: {moduli: true, figures: true}
    grid:
      seeds: [1]
      ks_kn: [0.1, 1.0]
    field_ks_kn: 0.1

figures:
  dpi: 60
