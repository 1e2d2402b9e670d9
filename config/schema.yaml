$schema: "https://json-schema.org/draft/2020-12/schema"
title: granmod workflow configuration
description: >
  Studies (grids over scenes), figure styling and cluster resources. Validated by
  snakemake.utils.validate (defaults filled in) before any job runs; see config/README.md.
type: object
additionalProperties: false
required: [studies]

$defs:
  positive_number: {type: number, exclusiveMinimum: 0}
  method:
    type: string
    description: >
      a registered method, or a variant (granmod.study.grid.METHOD_VARIANTS):
      discrete-displacement (the discrete solve with the paper's displacement boundary,
      eqn 10), discrete-prestress, uniform-prestress, sc-prestress and krylov-prestress (with
      the geometric stiffness of the contact forces of a Hertz-Mindlin scene)
    enum: [discrete, discrete-displacement, discrete-prestress, uniform, uniform-prestress, local, sc, sc-prestress, cluster, krylov, krylov-prestress]
  tradeoff_method:
    type: string
    enum: [discrete, uniform, local, sc, cluster0, cluster1, cluster2, cluster3, sc_cluster1, krylov0.1, krylov0.03, krylov0.01, krylov0.001]
  law:
    type: object
    additionalProperties: false
    description: >
      Contact law. type linear (the paper's, eqn 3; the default): kn and the grid's Ks/Kn.
      type hertz-mindlin: per-contact Kn, Ks from the overlaps and the grains' young,
      poisson (in young_unit, default MPa); the grid's Ks/Kn does not apply (Hertz-Mindlin
      gives Ks/Kn = 2(1-nu)/(2-nu), the one Ks/Kn such a scene is solved at). Unset keys come from the study's defaults, then from
      granmod.study.DEFAULT_SCENE (linear, kn 1750, stiffness_unit kN/m).
    properties:
      type:
        type: string
        enum: [linear, hertz-mindlin]
      young:
        description: Young's modulus E of the grains (hertz-mindlin)
        type: number
        exclusiveMinimum: 0
      poisson:
        description: Poisson's ratio of the grains (hertz-mindlin)
        type: number
        exclusiveMinimum: -1
        exclusiveMaximum: 0.5
      young_unit:
        description: unit of young (attribute; 3D moduli come out in it)
        type: string
        minLength: 1
      kn:
        description: normal contact stiffness Kn (force / length)
        type: number
        exclusiveMinimum: 0
      stiffness_unit:
        description: unit of Kn (attribute; 2D moduli come out in it)
        type: string
        minLength: 1
  outputs:
    type: object
    additionalProperties: false
    properties:
      moduli: {type: boolean, description: "moduli in the study dataset (default true)"}
      fields: {type: boolean, description: "fields in the job files (default false)"}
      figures: {type: boolean, description: "Figs 2-6 and Table 2 rows (default true)"}
      vtk: {type: boolean, description: "VTK files and PNG snapshots (default false)"}
  packing:
    description: the packing source, exactly one of preset, generator, pressure or csv
    type: object
    additionalProperties: false
    minProperties: 1
    properties:
      preset:
        type: string
        minLength: 1
        description: a preset of granmod.generate (the paper's A, B)
      overrides:
        type: object
        description: keyword overrides of the preset (e.g. coordination, void_ratio)
        additionalProperties: false
        properties:
          sizes: {type: string, minLength: 1, description: size spec for parse_radii}
          void_ratio: {$ref: "#/$defs/positive_number"}
          coordination: {type: number, minimum: 0}
          dim: {type: integer, enum: [2, 3]}
          gap_tolerance: {type: number, minimum: 0, exclusiveMaximum: 1}
          n: {type: integer, minimum: 1}
      generator:
        type: object
        description: keyword arguments of granmod.generate.generate_packing
        required: [sizes, void_ratio, coordination]
        additionalProperties: false
        properties:
          sizes: {type: string, minLength: 1, description: size spec for parse_radii}
          void_ratio: {$ref: "#/$defs/positive_number"}
          coordination: {$ref: "#/$defs/positive_number"}
          dim: {type: integer, enum: [2, 3]}
          gap_tolerance: {type: number, minimum: 0, exclusiveMaximum: 1}
          n: {type: integer, minimum: 1}
      pressure:
        type: object
        description: >
          keyword arguments of granmod.pressure.compress_to_pressure: Hertzian grains
          compressed to the mean stress `pressure` (in young_unit; 2D: young_unit*mm); young,
          poisson and young_unit default to the scene's law (type hertz-mindlin)
        required: [sizes, pressure]
        additionalProperties: false
        properties:
          sizes: {type: string, minLength: 1, description: size spec for parse_radii}
          pressure: {$ref: "#/$defs/positive_number"}
          dim: {type: integer, enum: [2, 3]}
          young: {$ref: "#/$defs/positive_number"}
          poisson: {type: number, exclusiveMinimum: -1, exclusiveMaximum: 0.5}
          young_unit: {type: string, minLength: 1}
          n: {type: integer, minimum: 1}
      csv:
        type: object
        description: files for granmod.io.read_csv_packing
        required: [particles]
        properties:
          particles: {type: string, minLength: 1}
          contacts: {type: string, minLength: 1}
          cell:
            type: array
            items: {type: number}
          gap_tolerance: {type: number, minimum: 0}
    oneOf:
      - required: [preset]
      - required: [generator]
      - required: [pressure]
      - required: [csv]
  scene_settings:
    type: object
    additionalProperties: false
    properties:
      packing: {$ref: "#/$defs/packing"}
      law: {$ref: "#/$defs/law"}
      load:
        description: load case of the fields shown (paper = eps_yy 1e-4; or a unit Voigt strain)
        type: string
        enum: [paper, xx, yy, zz, yz, xz, xy]
      methods:
        type: array
        items: {$ref: "#/$defs/method"}
        minItems: 1
        uniqueItems: true
      options:
        description: method -> keyword options of that method's calculator
        type: object
        propertyNames: {$ref: "#/$defs/method"}
        additionalProperties: {type: object}
      outputs: {$ref: "#/$defs/outputs"}
  scene:
    allOf:
      - {$ref: "#/$defs/scene_settings"}
      - required: [packing]
  study:
    type: object
    additionalProperties: false
    required: [scenes, grid]
    properties:
      description: {type: string}
      scenes:
        type: object
        minProperties: 1
        propertyNames: {pattern: "^[A-Za-z0-9][A-Za-z0-9.+-]*$"}
        additionalProperties: {$ref: "#/$defs/scene"}
      defaults:
        description: scene settings shared by every scene of the study
        $ref: "#/$defs/scene_settings"
        default: {}
      grid:
        type: object
        additionalProperties: false
        required: [seeds, ks_kn]
        properties:
          seeds:
            type: array
            items: {type: integer, minimum: 0}
            minItems: 1
          ks_kn:
            description: contact stiffness ratios Ks/Kn (linear-law scenes only)
            type: array
            items: {type: number, minimum: 0}
            minItems: 1
          vary:
            description: packing parameter -> values; every combination is a scene
            type: object
            additionalProperties: false
            default: {}
            properties:
              coordination: {type: array, items: {$ref: "#/$defs/positive_number"}, minItems: 1}
              void_ratio: {type: array, items: {$ref: "#/$defs/positive_number"}, minItems: 1}
              sizes: {type: array, items: {type: string, minLength: 1}, minItems: 1}
              n: {type: array, items: {type: integer, minimum: 1}, minItems: 1}
              pressure:
                description: target pressures of a pressure packing source
                type: array
                items: {$ref: "#/$defs/positive_number"}
                minItems: 1
      field_ks_kn:
        description: the Ks/Kn of the fields (Figs 4-6, Table 2, VTK); one of grid.ks_kn
        type: [number, "null"]
        minimum: 0
        default: null
      batch:
        description: >
          packing: one packing job and one batch of solves per (scene, seed), each solve in
          its own job file; scene: one job per scene builds every seed's packing and solves
          it, each packing's moduli-only solves in one file
          jobs/<scene>/seed<seed>/solves.json and each solve with fields in its job file
          (for studies of many small packings)
        enum: [packing, scene]
        default: packing
      scenes_per_job:
        description: >
          batch: scene only: scenes per job (each job pays one process start-up, numba's
          included, for all their packings)
        type: integer
        minimum: 1
        default: 1

properties:
  results:
    description: output directory, relative to the working directory
    type: string
    minLength: 1
    default: results
  run:
    description: studies built by the default target (default all)
    type: array
    items: {type: string}
    minItems: 1
  studies:
    type: object
    minProperties: 1
    propertyNames: {pattern: "^[A-Za-z0-9][A-Za-z0-9_.+-]*$"}
    additionalProperties: {$ref: "#/$defs/study"}
  figures:
    description: styling of every figure (changing it reruns figures only)
    type: object
    additionalProperties: false
    default: {}
    properties:
      dpi: {type: integer, minimum: 30, default: 150}
      colors:
        type: object
        propertyNames: {$ref: "#/$defs/method"}
        additionalProperties: {type: string}
        default: {}
        description: per-method overrides of the colours of granmod.styles.METHOD_COLORS
      labels:
        type: object
        propertyNames: {$ref: "#/$defs/method"}
        additionalProperties: {type: string}
        default: {}
        description: per-method overrides of the labels of granmod.styles.METHOD_LABELS
      bins: {type: integer, minimum: 2, default: 20, description: histogram bins (Figs 4-5)}
      polar_bins: {type: integer, minimum: 4, default: 36, description: direction bins (Fig. 6)}
      stress_methods:
        description: methods of Fig. 4 (those a scene runs are drawn)
        type: array
        items: {$ref: "#/$defs/method"}
        minItems: 1
        default: [discrete, discrete-displacement, sc]
      strain_methods:
        description: methods of Fig. 5 (those a scene runs are drawn)
        type: array
        items: {$ref: "#/$defs/method"}
        minItems: 1
        default: [discrete, discrete-displacement, sc]
      displacement_methods:
        description: methods of Fig. 6 (those a scene runs are drawn)
        type: array
        items: {$ref: "#/$defs/method"}
        minItems: 1
        default: [discrete, discrete-displacement, sc, uniform]
  tradeoff:
    description: >
      The speed-accuracy trade study (opt-in target `snakemake tradeoff`): every method over
      synthetic packings of growing N and over Ks/Kn, timed, against discrete
      (granmod.tradeoff.main's keywords). Defaults: the study of config/config.yaml.
    type: object
    additionalProperties: false
    default: {}
    properties:
      sizes:
        description: dimension (2 or 3) -> numbers of particles N (lattice_network packings)
        type: object
        minProperties: 1
        propertyNames: {enum: ["2", "3", 2, 3]}  # YAML reads `2:` as an integer
        additionalProperties:
          type: array
          items: {type: integer, minimum: 2}
          minItems: 1
          uniqueItems: true
        default: {"2": [100, 1000, 10000, 100000], "3": [100, 1000]}
      ks_kn:
        description: contact stiffness ratios Ks/Kn
        type: array
        items: {type: number, minimum: 0}
        minItems: 1
        uniqueItems: true
        default: [0.001, 0.01, 0.1, 1.0]
      methods:
        description: method labels (granmod.tradeoff.METHOD_SPECS); discrete always runs
        type: array
        items: {$ref: "#/$defs/tradeoff_method"}
        minItems: 1
        uniqueItems: true
        default: [discrete, uniform, local, sc, cluster0, cluster1, cluster2, cluster3]
      figure_ks_kn:
        description: the Ks/Kn the Pareto and scaling figures show; one of ks_kn
        type: number
        minimum: 0
        default: 0.1
      seed:
        description: seed of the packings
        type: integer
        minimum: 0
        default: 0
      max_n:
        description: >
          largest N per method label (`label`, or `label@dim` for one dimension); the method
          is skipped above it (NaN in the dataset)
        type: object
        propertyNames:
          pattern: "^(discrete|uniform|local|sc|cluster[0-3]|sc_cluster1)(@[23])?$"
        additionalProperties: {type: integer, minimum: 1}
        default: {cluster1@2: 10000, cluster2@2: 10000, cluster3@2: 10000, cluster3@3: 10000}
      memory:
        description: measure the peak traced memory (a second, untimed run of every method)
        type: boolean
        default: true
  resources:
    description: per-job resources (cluster scheduling); scaled with N in common.smk
    type: object
    additionalProperties: false
    default: {}
    properties:
      mem_safety: {type: number, minimum: 1, default: 1.5, description: factor on the fitted peak memory}
      mem_mb_margin: {type: number, minimum: 0, default: 200, description: MB added to every job}
      runtime_safety: {type: number, minimum: 1, default: 3, description: factor on the fitted CPU time}
      runtime_margin: {type: number, minimum: 0, default: 10, description: minutes added to every job}
      cpu_s_per_thread: {type: number, exclusiveMinimum: 0, default: 60, description: "seconds of fitted CPU time per thread of a discrete solve"}
      max_threads: {type: integer, minimum: 1, default: 8}
