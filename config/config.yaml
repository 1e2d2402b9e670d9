# The default study: Misra & Chang's, packings A and B (Table 1), three seeds each,
# Ks/Kn from 0.01 to 1, all four methods, Kn = 1750 kN/m; fields (Figs 4-6, Table 2, VTK)
# at Ks/Kn = 0.1 (Kt = 175 kN/m, the paper's). On packing A the discrete solve runs with
# both boundaries: periodic (`discrete`) and the paper's displacement boundary, eqn 10
# (`discrete-displacement`), side by side in Table 2 (with the paper's values) and Figs 2-6. Schema: config/schema.yaml; guide:
# config/README.md. Run with `snakemake --cores 2` from the repository root.
results: results

studies:
  paper:
    description: >
      Misra & Chang, effective elastic moduli of heterogeneous granular solids:
      M = estimate / discrete against Ks/Kn (Figs 2-3), cell stress and strain
      distributions (Figs 4-5), relative-displacement distributions (Fig. 6, Table 2).
    scenes:
      A:
        packing: {preset: A}
        methods: [discrete, discrete-displacement, uniform, local, sc]
        outputs: {vtk: true}
      B:
        packing: {preset: B}
    defaults:
      law: {kn: 1750.0, stiffness_unit: kN/m}
      load: paper
      methods: [discrete, uniform, local, sc]
      outputs: {moduli: true, figures: true}
    grid:
      seeds: [1, 2, 3]
      ks_kn: [0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0]
    field_ks_kn: 0.1
    # one job per scene builds its three packings and runs every solve they ask for (small
    # packings: one process start-up per scene, not two per packing; config/README.md)
    batch: scene

figures:
  dpi: 150
  # colors: {sc: "tab:purple"}   # per-method overrides of granmod.styles.METHOD_COLORS
  bins: 20
  polar_bins: 36

# The speed-accuracy trade study, an opt-in target: `snakemake tradeoff --cores 2` writes
# results/tradeoff/{tradeoff.nc, pareto.png, scaling.png, table.md}; not part of `all`.
# Synthetic lattice networks (granmod.synthetic) of N particles per dimension; cluster<k>
# is the cluster estimate of order k. See config/README.md and docs/choosing.md.
tradeoff:
  sizes: {2: [100, 1000, 10000, 100000], 3: [100, 1000]}
  ks_kn: [0.001, 0.01, 0.1, 1.0]
  methods: [discrete, uniform, local, sc, cluster0, cluster1, cluster2, cluster3, krylov0.1, krylov0.03, krylov0.01, krylov0.001]
  figure_ks_kn: 0.1
  seed: 0
  max_n: {cluster1@2: 10000, cluster2@2: 10000, cluster3@2: 10000, cluster3@3: 10000}
  memory: true
