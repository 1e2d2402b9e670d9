# The pressure study (issue 15): moduli of Hertz-Mindlin packings against the pressure over
# three decades, by the discrete method and the uniform strain (= the effective medium
# theory), each with and without the prestress of the contact forces, and by the
# self-consistent and Krylov estimates (the latter also with prestress); figures K(P), G(P), G/K with Walton's closed forms,
# and z(P).
#   snakemake --cores 2 --configfile config/examples/pressure.yaml
# Outputs per study: results/<study>/figures/pressure.png, pressure_moduli.csv,
# pressure_exponents.md (docs/pressure.md, "Moduli against pressure").
results: results

studies:
  pressure3d:
    description: 2000 glass-like spheres (E = 70 GPa, nu = 0.2) at P = 0.01 ... 10 MPa
    scenes:
      spheres:
        packing: {pressure: {sizes: "uniform:0.4,0.6,2000", pressure: 1.0, dim: 3}}
        methods: [discrete, discrete-prestress, uniform, uniform-prestress, sc, sc-prestress, krylov, krylov-prestress]
    defaults:
      law: {type: hertz-mindlin, young: 70000.0, poisson: 0.2, young_unit: MPa}
      outputs: {figures: false}
    grid:
      seeds: [1]
      ks_kn: [1.0]  # not used: a Hertz-Mindlin scene is solved at Ks/Kn = 2(1-nu)/(2-nu)
      vary: {pressure: [0.01, 0.1, 1.0, 10.0]}
  pressure2d:
    description: 2000 disks (the DEM convention, docs/pressure.md) at P = 0.01 ... 10 MPa*mm
    scenes:
      disks:
        packing: {pressure: {sizes: "uniform:0.4,0.6,2000", pressure: 1.0, dim: 2}}
        methods: [discrete, discrete-prestress, uniform, uniform-prestress, sc, sc-prestress, krylov, krylov-prestress]
    defaults:
      law: {type: hertz-mindlin, young: 70000.0, poisson: 0.2, young_unit: MPa}
      outputs: {figures: false}
    grid:
      seeds: [1]
      ks_kn: [1.0]
      vary: {pressure: [0.01, 0.1, 1.0, 10.0]}

figures:
  dpi: 120
