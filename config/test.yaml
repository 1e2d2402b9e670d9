# The CI study: one small packing, two Ks/Kn values, all methods; runs in seconds.
# snakemake --cores 2 --configfile config/test.yaml
results: results

studies:
  ci:
    description: smoke test of every rule on one small packing
    scenes:
      tiny:
        packing: {preset: A}
        # both boundaries of the discrete solve, as the default study's packing A
        methods: [discrete, discrete-displacement, uniform, local, sc]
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

# A tiny trade study (`snakemake tradeoff --configfile config/test.yaml`): seconds.
tradeoff:
  sizes: {2: [100]}
  ks_kn: [0.1, 1.0]
  methods: [discrete, uniform, local, cluster1]
  figure_ks_kn: 0.1
  seed: 0
  max_n: {}
  memory: false
