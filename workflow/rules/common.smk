# Configuration (validated against config/schema.yaml), output paths, config slices for the
# rules' params, resources scaled with N, and the final targets.
import json
import math
import re
import sys
from pathlib import Path

from snakemake.exceptions import WorkflowError
from snakemake.logging import logger
from snakemake.utils import validate

from granmod import study as gs
from granmod.errors import ParameterError
from granmod.study.sources import estimated_n as _source_n

sys.path.insert(0, str(Path(workflow.basedir) / "workflow" / "scripts"))
from workflow_support import config_error_message, rule_fingerprint

SCHEMA = Path(workflow.basedir) / "config" / "schema.yaml"


def _validate(cfg):
    """validate() with defaults filled; re-raise with the key path in the first line."""
    try:
        validate(cfg, str(SCHEMA))
    except WorkflowError as exc:
        raise WorkflowError(config_error_message(exc)) from None
    try:
        for name, st in cfg["studies"].items():
            gs.check_study(name, st)
    except ParameterError as exc:
        raise WorkflowError(f"config error: {exc}") from None
    t = cfg.get("tradeoff", {})
    if t and float(t["figure_ks_kn"]) not in [float(r) for r in t["ks_kn"]]:
        raise WorkflowError(
            f"config error at tradeoff.figure_ks_kn: {t['figure_ks_kn']} is not one of "
            f"tradeoff.ks_kn {t['ks_kn']}"
        )
    unknown = set(cfg.get("run", [])) - set(cfg["studies"])
    if unknown:
        raise WorkflowError(
            f"config error at 'run': unknown studie(s) {sorted(unknown)}; "
            f"defined: {sorted(cfg['studies'])}"
        )


def _normalise(cfg):
    """YAML reads ``tradeoff.sizes: {2: [...]}`` with integer keys; JSON schema needs strings."""
    sizes = (cfg.get("tradeoff") or {}).get("sizes")
    if isinstance(sizes, dict):
        cfg["tradeoff"]["sizes"] = {str(k): v for k, v in sizes.items()}


_normalise(config)
_validate(config)

RESULTS = config["results"]
# Every rule's params carry the fingerprint of the granmod code its script runs
# (rule_fingerprint("<script>.py")): an edit reruns exactly the rules it can change.
STUDIES = {name: config["studies"][name] for name in config.get("run", config["studies"])}
SCENES = {name: gs.expand_scenes(st) for name, st in config["studies"].items()}
JOBS = {name: gs.solve_jobs(st) for name, st in config["studies"].items()}
JOBS_BY_PACKING = {}
for _name, _jobs in JOBS.items():
    JOBS_BY_PACKING[_name] = {}
    for _j in _jobs:
        JOBS_BY_PACKING[_name].setdefault((_j.scene, _j.seed), []).append(_j)

# Output paths: the one place they are spelled. Rules use these patterns; targets use path().
PATHS = {
    "packing": RESULTS + "/{study}/packings/{scene}/seed{seed}.nc",
    "job": RESULTS + "/{study}/jobs/{scene}/seed{seed}/ks_kn{ks_kn}/{method}.nc",
    "batch": RESULTS + "/{study}/jobs/{scene}/seed{seed}/batch.json",
    # a study with `batch: scene`: one job per group of `scenes_per_job` scenes (its
    # manifest), one solves file per packing
    "scene_batch": RESULTS + "/{study}/jobs/scenes{group}.json",
    "solves": RESULTS + "/{study}/jobs/{scene}/seed{seed}/solves.json",
    "study": RESULTS + "/{study}/study.nc",
    "table_csv": RESULTS + "/{study}/table2_fourier.csv",
    "table_md": RESULTS + "/{study}/table2_fourier.md",
    "table_paper_csv": RESULTS + "/{study}/table2_paper.csv",
    "report": RESULTS + "/{study}/report.md",
    "fig_modulus_ratio": RESULTS + "/{study}/figures/modulus_ratio_{scene}.png",
    "fig_cell_stress": RESULTS + "/{study}/figures/cell_stress_{scene}.png",
    "fig_cell_strain": RESULTS + "/{study}/figures/cell_strain_{scene}.png",
    "fig_displacement": RESULTS + "/{study}/figures/relative_displacement_{scene}.png",
    "vtk": RESULTS + "/{study}/vtk/{scene}",
    # a pressure study (scenes of pressure packings, one dimension): K(P), G(P), G/K, z(P)
    "fig_pressure": RESULTS + "/{study}/figures/pressure.png",
    "pressure_table": RESULTS + "/{study}/pressure_moduli.csv",
    "pressure_exponents": RESULTS + "/{study}/pressure_exponents.md",
    # the trade study (workflow/rules/tradeoff.smk): one job, no wildcards
    "tradeoff_dataset": RESULTS + "/tradeoff/tradeoff.nc",
    "tradeoff_pareto": RESULTS + "/tradeoff/pareto.png",
    "tradeoff_scaling": RESULTS + "/tradeoff/scaling.png",
    "tradeoff_table": RESULTS + "/tradeoff/table.md",
    "tradeoff_log": RESULTS + "/tradeoff/logs/tradeoff.log",
}
FIGURE_KINDS = ("fig_modulus_ratio", "fig_cell_stress", "fig_cell_strain", "fig_displacement")


def path(kind, **wildcards):
    """The output path of ``kind`` for the given wildcard values."""
    values = {k: gs.format_value(v) if k == "ks_kn" else v for k, v in wildcards.items()}
    return PATHS[kind].format(**values)


def log_pattern(rule, *names):
    """Log file pattern of ``rule``, keyed by the wildcards ``names``."""
    stem = "_".join(f"{n}{{{n}}}" for n in names) or "all"
    return RESULTS + "/{study}/logs/" + rule + "/" + stem + ".log"


wildcard_constraints:
    study="[A-Za-z0-9][A-Za-z0-9_.+-]*",
    scene="[A-Za-z0-9][A-Za-z0-9_.+-]*",
    seed=r"\d+",
    ks_kn=r"[0-9.e+-]+",
    method="[a-z][a-z-]*",
    group=r"\d+",


# ---------------------------------------------------------------- config slices (params)
def scene_of(wildcards):
    return SCENES[wildcards.study][wildcards.scene]


def study_of(wildcards):
    return config["studies"][wildcards.study]


def packing_inputs(wildcards):
    """Files the packing rule reads: a CSV scene's particles and contacts files (so that
    replacing them reruns the packing and everything after it); none for generated ones."""
    return gs.packing_source_files(scene_of(wildcards)["packing"])


def packing_params(wildcards):
    """The packing rule's slice: the scene's packing source only."""
    return {"source": scene_of(wildcards)["packing"], "seed": int(wildcards.seed)}


_PACKING_KEYS = {}


def packing_key(study, scene, seed):
    """Key of what a packing file depends on: its source, seed and the packing rule's code."""
    k = (study, scene, int(seed))
    if k not in _PACKING_KEYS:
        _PACKING_KEYS[k] = gs.jobs.solve_key(
            source=SCENES[study][scene]["packing"], seed=int(seed),
            code=rule_fingerprint("packing.py"),
        )
    return _PACKING_KEYS[k]


_KEYS = {}


def job_key(study, job):
    """The key of a job file (granmod.study.jobs.solve_key): everything its result depends on."""
    if (study, job) not in _KEYS:
        sc = SCENES[study][job.scene]
        _KEYS[study, job] = gs.jobs.solve_key(
            packing=packing_key(study, job.scene, job.seed),
            kn=float(sc["law"]["kn"]), stiffness_unit=sc["law"]["stiffness_unit"],
            **_hertz_key(sc), ks_kn=job.ks_kn, method=job.method, fields=job.fields,
            options=sc["options"].get(job.method, {}), code=rule_fingerprint("solve.py"),
        )
    return _KEYS[study, job]


def _hertz_key(sc):
    """A Hertz-Mindlin scene's law in its job keys (a linear scene's keys are unchanged)."""
    law = gs.law_parameters(sc["law"])
    return {"law": law} if law else {}


def job_path(study, job):
    return path("job", study=study, scene=job.scene, seed=job.seed, ks_kn=job.ks_kn, method=job.method)


def packing_jobs(study, scene, seed):
    """The solves of one packing, in grid order."""
    return JOBS_BY_PACKING[study].get((scene, int(seed)), [])


def batch_params(wildcards):
    """A batch's slice: the law, the method options and the packing's solves with their keys."""
    sc = scene_of(wildcards)
    jobs = packing_jobs(wildcards.study, wildcards.scene, wildcards.seed)
    return {
        "scene": wildcards.scene,
        "seed": int(wildcards.seed),
        "kn": float(sc["law"]["kn"]),
        "stiffness_unit": sc["law"]["stiffness_unit"],
        "options": {m: sc["options"].get(m, {}) for m in sc["methods"]},
        "law": gs.law_parameters(sc["law"]),
        "items": [{"ks_kn": j.ks_kn, "method": j.method, "fields": j.fields,
                   "path": job_path(wildcards.study, j), "key": job_key(wildcards.study, j)}
                  for j in jobs],
    }


def batch_by(study):
    """How a study's solves are batched: ``packing`` (a job per packing) or ``scene``."""
    return config["studies"][study].get("batch", "packing")


def scene_groups(study):
    """A `batch: scene` study's scenes in groups of ``scenes_per_job``, in grid order."""
    scenes = list(dict.fromkeys(sc for sc, _ in packing_keys(study)))
    k = int(config["studies"][study].get("scenes_per_job", 1))
    return [scenes[i:i + k] for i in range(0, len(scenes), k)]


def group_scenes(wildcards):
    """The scenes of the `scene_batch` job ``wildcards.group`` (1-based)."""
    return scene_groups(wildcards.study)[int(wildcards.group) - 1]


class _SceneWildcards:
    """Wildcards of one scene of a group (what the scene-keyed helpers read)."""

    def __init__(self, study, scene):
        self.study, self.scene = study, scene


def group_packing_inputs(wildcards):
    """The CSV files of the group's scenes (none for generated packings)."""
    return [f for sc in group_scenes(wildcards)
            for f in packing_inputs(_SceneWildcards(wildcards.study, sc))]


def group_threads(wildcards):
    return max(batch_threads(_SceneWildcards(wildcards.study, sc)) for sc in group_scenes(wildcards))


def group_batch_params(wildcards):
    """A `scene_batch` job's slice: each scene of the group (:func:`scene_batch_params`)."""
    return {"scenes": [scene_batch_params(_SceneWildcards(wildcards.study, sc))
                       for sc in group_scenes(wildcards)]}


def scene_batch_params(wildcards):
    """One scene's slice: the packing source, the law, the options, and per seed its
    packing file, packing key, solves file and solves (with their keys)."""
    study, scene = wildcards.study, wildcards.scene
    sc = SCENES[study][scene]
    seeds = scene_seeds(study, scene)
    return {
        "scene": scene,
        "source": sc["packing"],
        "kn": float(sc["law"]["kn"]),
        "stiffness_unit": sc["law"]["stiffness_unit"],
        "options": {m: sc["options"].get(m, {}) for m in sc["methods"]},
        "law": gs.law_parameters(sc["law"]),
        "packings": [
            {
                "seed": int(seed),
                "packing": path("packing", study=study, scene=scene, seed=seed),
                "packing_key": packing_key(study, scene, seed),
                "solves": path("solves", study=study, scene=scene, seed=seed),
                "items": [{"ks_kn": j.ks_kn, "method": j.method, "fields": j.fields,
                           "path": job_path(study, j), "key": job_key(study, j)}
                          for j in packing_jobs(study, scene, seed)],
            }
            for seed in seeds
        ],
    }


def solves_files(study):
    """A `batch: scene` study's solves files and the (Ks/Kn, method) each holds, in grid order
    (its moduli-only solves: those with fields are in their job files)."""
    if batch_by(study) != "scene":
        return []
    return [[path("solves", study=study, scene=sc, seed=seed),
             [[j.ks_kn, j.method] for j in packing_jobs(study, sc, seed) if not j.fields]]
            for sc, seed in packing_keys(study)]


def figure_style():
    """The figures' slice of the config (colours, labels, bins, dpi)."""
    return config["figures"]


def field_methods(study, scene, kind):
    """Methods whose fields figure ``kind`` shows: configured ones the scene runs."""
    key = {"fig_cell_stress": "stress_methods", "fig_cell_strain": "strain_methods",
           "fig_displacement": "displacement_methods"}[kind]
    run = SCENES[study][scene]["methods"]
    return [m for m in config["figures"][key] if m in run]


# ---------------------------------------------------------------- inputs
_PACKINGS = {}


def packing_keys(study):
    """(scene, seed) of every packing of a study, in grid order."""
    if study not in _PACKINGS:
        _PACKINGS[study] = list(dict.fromkeys((j.scene, j.seed) for j in JOBS[study]))
    return _PACKINGS[study]


def scene_seeds(study, scene):
    """The seeds of ``scene``'s packings, in grid order."""
    return [seed for s, seed in packing_keys(study) if s == scene]


def aggregate_packing_keys(study):
    """The packings the aggregate reads: every one of a `batch: packing` study; those with
    fields (their eqn 75 coefficients) of a `batch: scene` study."""
    if batch_by(study) == "scene":
        return [k for k in packing_keys(study) if any(j.fields for j in JOBS_BY_PACKING[study][k])]
    return packing_keys(study)


def aggregate_packing_paths(study):
    return [path("packing", study=study, scene=sc, seed=seed)
            for sc, seed in aggregate_packing_keys(study)]


def declared_packings(study, files):
    """``files`` as inputs: packing files are a rule's outputs in a `batch: packing` study
    only; a `scene_batch` job writes them itself (its manifest is the input instead)."""
    return [] if batch_by(study) == "scene" else list(files)


def packing_files(study):
    return declared_packings(study, aggregate_packing_paths(study))


def batch_files(study):
    if batch_by(study) == "scene":
        groups = range(1, len(scene_groups(study)) + 1)
        return [path("scene_batch", study=study, group=g) for g in groups]
    return [path("batch", study=study, scene=sc, seed=seed) for sc, seed in packing_keys(study)]


def job_files(study):
    """The job files the aggregate reads (a `batch: scene` study: those with fields)."""
    scene = batch_by(study) == "scene"
    return [job_path(study, j) for j in JOBS[study] if j.fields or not scene]


def field_jobs(study, scene, methods=None, seed=None):
    """Solves with fields of ``scene`` (optionally only ``methods``, one ``seed``)."""
    return [j for j in JOBS[study]
            if j.fields and j.scene == scene and (methods is None or j.method in methods)
            and (seed is None or j.seed == seed)]


def field_job_files(study, scene, methods=None, seed=None):
    return [job_path(study, j) for j in field_jobs(study, scene, methods, seed)]


def field_inputs(study, scene, methods=None, seed=None):
    """The batch manifests behind the field jobs (a figure is redrawn when a batch of its
    packings reruns: the job files themselves are written by the batch, not declared)."""
    seeds = sorted({j.seed for j in field_jobs(study, scene, methods, seed)})
    if batch_by(study) == "scene":  # the manifest of the scene's group
        groups = [g for g, scenes in enumerate(scene_groups(study), 1) if scene in scenes]
        return [path("scene_batch", study=study, group=g) for g in groups] if seeds else []
    return [path("batch", study=study, scene=scene, seed=s) for s in seeds]


def scene_packing_files(study, scene):
    seeds = config["studies"][study]["grid"]["seeds"]
    return [path("packing", study=study, scene=scene, seed=s) for s in seeds]


def first_packing_file(study, scene):
    return path("packing", study=study, scene=scene, seed=first_seed(study))


def first_seed(study):
    return config["studies"][study]["grid"]["seeds"][0]


# ---------------------------------------------------------------- resources scaled with N
# Peak memory (MiB) and CPU time (s) of one job, fitted as a + b N^p to measurements of the
# jobs' own code in fresh processes (benchmarks/bench_job_resources.py; docs/benchmarks.md,
# *Per-job resources of the workflow*). "packing": the generator (packing rule);
# "discrete": a discrete solve with fields (solve rule); "sc": the self-consistent
# estimate with fields, the heaviest of the estimates (estimate rule).
JOB_SCALING = {
    # (kind, dim): ((peak MiB: a, b, p), (CPU s: a, b, p)); fitted on N = 1e3-1e6 (2D
    # discrete), 1e3-1e5 (3D discrete), 1e3-1e4 (packing, sc: linear through two sizes)
    ("packing", 2): ((225.6, 1.044e-3, 1.0), (3.66, 6.233e-4, 1.0)),
    ("packing", 3): ((224.8, 2.133e-3, 1.0), (1.61, 5.6e-3, 1.0)),
    ("discrete", 2): ((150.6, 4.703e-3, 1.02), (3.86, 1.477e-4, 0.97)),
    ("discrete", 3): ((158.9, 2.324e-3, 1.35), (4.68, 1.543e-7, 1.94)),
    ("sc", 2): ((129.3, 3.056e-3, 1.0), (2.47, 3.667e-5, 1.0)),
    ("sc", 3): ((130.3, 1.137e-2, 1.0), (2.19, 4.267e-4, 1.0)),
}
# the job kind whose fit gives each rule's resources (vtk: tessellation, fields and pyvista
# were not measured; the discrete solve's fit, the larger, stands for it; solve: a batch
# of one packing's solves, by the heaviest method it runs)
RULE_KIND = {"packing": "packing", "vtk": "discrete"}


def estimated_n(wildcards):
    """Number of particles of a scene, without building its packing (for resources)."""
    return _source_n(scene_of(wildcards)["packing"])


def batch_threads(wildcards):
    """The discrete solve is threaded; a batch without it gets one thread."""
    return solver_threads(wildcards) if "discrete" in scene_of(wildcards)["methods"] else 1


def _n_solves(wildcards):
    return max(1, len(packing_jobs(wildcards.study, wildcards.scene, wildcards.seed)))


def estimated_dim(wildcards):
    """Dimension of a scene's packing (2 or 3), without building it."""
    src = scene_of(wildcards)["packing"]
    if "generator" in src:
        return int(src["generator"].get("dim", 2))
    if "preset" in src:
        return int(src.get("overrides", {}).get("dim", 2))
    if "pressure" in src:
        return int(src["pressure"].get("dim", 3))
    return len(src["csv"].get("cell", [0, 0]))


def _res():
    return config["resources"]


def job_peak_mib(kind, dim, n):
    """Fitted peak resident memory (MiB) of one ``kind`` job on ``n`` particles."""
    a, b, p = JOB_SCALING[(kind, 3 if int(dim) == 3 else 2)][0]
    return a + b * float(n) ** p


def job_cpu_s(kind, dim, n):
    """Fitted CPU time (s) of one ``kind`` job on ``n`` particles."""
    a, b, p = JOB_SCALING[(kind, 3 if int(dim) == 3 else 2)][1]
    return a + b * float(n) ** p


def _kind(rule, wildcards):
    if rule in ("solve", "scene_batch"):
        return "discrete" if "discrete" in scene_of(wildcards)["methods"] else "sc"
    return RULE_KIND[rule]


def mem_mb(wildcards, attempt=1, rule="packing"):
    """``(mem_mb_margin + mem_safety · fitted peak) · attempt``, MB (fit in MiB: 1 MiB < 1.05 MB)."""
    r = _res()
    peak = job_peak_mib(_kind(rule, wildcards), estimated_dim(wildcards), estimated_n(wildcards))
    if rule == "scene_batch":  # the generator and the solves, one after the other
        peak = max(peak, job_peak_mib("packing", estimated_dim(wildcards), estimated_n(wildcards)))
    return int(math.ceil((r["mem_mb_margin"] + r["mem_safety"] * peak * 1.048576) * attempt))


def solver_threads(wildcards):
    """Threads of a discrete solve (PARDISO, the only threaded job): one per
    ``cpu_s_per_thread`` of its fitted CPU time, 1 … ``max_threads``."""
    r = _res()
    cpu = job_cpu_s("discrete", estimated_dim(wildcards), estimated_n(wildcards))
    return max(1, min(r["max_threads"], int(cpu // r["cpu_s_per_thread"]) + 1))


def runtime_min(wildcards, attempt=1, rule="packing", threads=1):
    """``(runtime_margin + runtime_safety · fitted CPU time / threads) · attempt``, minutes."""
    r = _res()
    cpu = job_cpu_s(_kind(rule, wildcards), estimated_dim(wildcards), estimated_n(wildcards))
    if rule == "solve":  # one batch runs every solve of its packing, one after the other
        cpu *= _n_solves(wildcards)
    elif rule == "scene_batch":  # every seed's packing and solves, one after the other
        seeds = scene_seeds(wildcards.study, wildcards.scene)
        n_solves = sum(len(packing_jobs(wildcards.study, wildcards.scene, s)) for s in seeds)
        dim, n = estimated_dim(wildcards), estimated_n(wildcards)
        cpu = len(seeds) * job_cpu_s("packing", dim, n) + max(1, n_solves) * cpu
    return int(math.ceil((r["runtime_margin"] + r["runtime_safety"] * cpu / 60 / threads) * attempt))


def rule_resources(rule):
    """``resources:`` keywords (mem_mb, runtime) of ``rule``, scaled with its scene's N
    (``scene_batch``: the largest memory of its scenes, the sum of their runtimes)."""
    def mem(wildcards, attempt):
        if rule == "scene_batch":
            return max(mem_mb(_SceneWildcards(wildcards.study, sc), attempt, rule)
                       for sc in group_scenes(wildcards))
        return mem_mb(wildcards, attempt, rule)

    def runtime(wildcards, attempt):
        if rule == "scene_batch":
            each = [_SceneWildcards(wildcards.study, sc) for sc in group_scenes(wildcards)]
            return sum(runtime_min(w, attempt, rule, batch_threads(w)) for w in each)
        threads = batch_threads(wildcards) if rule == "solve" else 1
        return runtime_min(wildcards, attempt, rule, threads)

    return {"mem_mb": mem, "runtime": runtime}


# ---------------------------------------------------------------- the trade study
def tradeoff_params():
    """The trade study's slice: the `tradeoff:` section only (granmod.tradeoff.main's keywords)."""
    return dict(config["tradeoff"])


def tradeoff_sizes():
    """(dim, N) of every packing of the trade study."""
    return [(int(d), int(n)) for d, ns in config["tradeoff"]["sizes"].items() for n in ns]


def tradeoff_threads():
    """All the cores the study may use (it is timed): max_threads, at most --cores locally."""
    return _res()["max_threads"]


def tradeoff_mem_mb(wildcards, attempt=1):
    """One packing and one method run in memory at a time: as the largest discrete solve
    (measured: 0.86 GB peak RSS of the default section, N_max = 1e5 in 2D)."""
    r = _res()
    peak = max(job_peak_mib("discrete", d, n) for d, n in tradeoff_sizes())
    return int(math.ceil((r["mem_mb_margin"] + r["mem_safety"] * peak * 1.048576) * attempt))


def tradeoff_runtime_min(wildcards, attempt=1):
    """Every method on every packing, every Ks/Kn, twice with ``memory`` (the traced run):
    ``2 · len(ks_kn) · len(methods)`` discrete solves of each size, an upper bound
    (measured: 4.8 min for the default section)."""
    r = _res()
    t = config["tradeoff"]
    runs = 2 * len(t["ks_kn"]) * len(t["methods"])
    start = JOB_SCALING[("discrete", 2)][1][0]  # the imports, paid once by the one process
    cpu = start + runs * sum(job_cpu_s("discrete", d, n) - start for d, n in tradeoff_sizes())
    return int(math.ceil((r["runtime_margin"] + r["runtime_safety"] * cpu / 60) * attempt))


# ---------------------------------------------------------------- targets
def vtk_available():
    import importlib.util

    return importlib.util.find_spec("granmod.vtk") is not None


def vtk_scenes(study):
    scenes = SCENES[study]
    return [s for s, sc in scenes.items() if sc["outputs"].get("vtk") and gs.field_ks_kn(config["studies"][study]) is not None]


def figure_scenes(study):
    return [s for s, sc in SCENES[study].items() if sc["outputs"].get("figures")]


def field_figure_scenes(study):
    st = config["studies"][study]
    if gs.field_ks_kn(st) is None:
        return []
    return [s for s in figure_scenes(study) if SCENES[study][s]["packing"].get("generator", {}).get("dim", 2) == 2]


def figure_files(study):
    """Figure name -> list of PNG paths of the study."""
    out = {"fig_modulus_ratio": [path("fig_modulus_ratio", study=study, scene=s) for s in figure_scenes(study)]}
    for kind in FIGURE_KINDS[1:]:
        out[kind] = [path(kind, study=study, scene=s) for s in field_figure_scenes(study)
                     if field_methods(study, s, kind)]
    return out


def field_figure_groups():
    """(study, field figure kinds) -> the scenes that draw exactly those field figures.

    One rule per group draws them with Figs 2-3 (workflow/rules/figures.smk), a job per scene.
    """
    groups = {}
    for study in config["studies"]:
        for scene in field_figure_scenes(study):
            kinds = tuple(k for k in FIGURE_KINDS[1:] if field_methods(study, scene, k))
            if kinds:
                groups.setdefault((study, kinds), []).append(scene)
    return groups


def scene_figures_rule(study, kinds):
    """The name of the rule drawing the figures of ``study``'s scenes with field figures
    ``kinds`` (workflow/rules/figures.smk)."""
    name = "scene_figures_" + re.sub(r"\W", "_", study)
    if sum(st == study for st, _ in field_figure_groups()) > 1:
        name += "_" + "_".join(k.removeprefix("fig_") for k in kinds)
    return name


def all_field_methods(study, scene):
    """The methods any field figure of ``scene`` shows (its job files are read once)."""
    return list(dict.fromkeys(m for k in FIGURE_KINDS[1:] for m in field_methods(study, scene, k)))


def vtk_dirs(study):
    if not vtk_available():
        return []
    return [path("vtk", study=study, scene=s) for s in vtk_scenes(study)]


def vtk_file(study, scene):
    """The ParaView file of a scene (granmod.vtk.write_scene_vtk names it <scene>.vtm)."""
    return str(Path(path("vtk", study=study, scene=scene)) / f"{scene}.vtm")


def has_table(study):
    return bool(field_figure_scenes(study))


def pressure_scenes(study):
    """Scene -> dimension of the scenes made of pressure packings (the pressure study's)."""
    return {s: int(sc["packing"]["pressure"].get("dim", 3))
            for s, sc in SCENES[study].items() if "pressure" in sc["packing"]}


def pressure_params(wildcards):
    """The pressure study's slice: each pressure scene's material and dimension."""
    scenes = pressure_scenes(wildcards.study)
    return {
        "materials": {s: {k: SCENES[wildcards.study][s]["packing"]["pressure"][k]
                          for k in ("young", "poisson")} for s in scenes},
        "dims": scenes,
        "units": {s: SCENES[wildcards.study][s]["packing"]["pressure"].get("young_unit", "MPa")
                  for s in scenes},
    }


def pressure_targets(study):
    scenes = pressure_scenes(study)
    if not scenes:
        return []
    return [path(k, study=study) for k in ("pressure_table", "pressure_exponents", "fig_pressure")]


def study_targets(study):
    targets = [path("study", study=study), path("report", study=study)]
    targets += pressure_targets(study)
    if has_table(study):
        targets += [path("table_csv", study=study), path("table_md", study=study),
                    path("table_paper_csv", study=study)]
    for files in figure_files(study).values():
        targets += files
    targets += vtk_dirs(study)
    return targets


def all_targets():
    if any(vtk_scenes(s) for s in STUDIES) and not vtk_available():
        logger.warning("granmod.vtk is not installed: VTK outputs are skipped")
    return [t for s in STUDIES for t in study_targets(s)]
