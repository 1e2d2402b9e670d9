# A many-packing study: 10 void ratios x 10 coordination numbers x 10 seeds = 1000 packings
# of a 200-disk bidisperse mixture (radii 0.105 and 0.21 mm in the proportions of the
# paper's packing A, 83 + 117), each solved at 7 Ks/Kn by the four methods of the paper
# (28 000 solves). `batch: scene`, `scenes_per_job: 10`: each of 10 jobs builds the 10
# packings of 10 scenes (grid points) and computes their 28 solves each
# (granmod.study.jobs.run_batch), each packing's solves in one file
# jobs/<scene>/seed<seed>/solves.json. Moduli only: no fields, no figures.
#   snakemake --cores 2 --configfile config/examples/many_packings.yaml
# Measured in docs/benchmarks.md ("Many-packing study").
results: results

studies:
  many:
    description: >
      M = estimate / discrete against Ks/Kn over a grid of void ratio and coordination
      number, 10 seeds per grid point, 200-disk bidisperse packings.
    scenes:
      bi200:
        packing:
          generator: {sizes: "0.105:83,0.21:117", void_ratio: 0.2, coordination: 4.5, dim: 2}
    defaults:
      law: {kn: 1750.0, stiffness_unit: kN/m}
      load: paper
      methods: [discrete, uniform, local, sc]
      outputs: {moduli: true, figures: false, vtk: false}
    grid:
      seeds: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
      ks_kn: [0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0]
      vary:
        void_ratio: [0.16, 0.17, 0.18, 0.19, 0.2, 0.21, 0.22, 0.23, 0.24, 0.25]
        coordination: [4.1, 4.2, 4.3, 4.4, 4.5, 4.6, 4.7, 4.8, 4.9, 5.0]
    field_ks_kn: null
    batch: scene
    scenes_per_job: 10
