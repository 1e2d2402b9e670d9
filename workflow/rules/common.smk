# Configuration (validated against config/schema.yaml), output paths, config slices for the
# rules' params, resources scaled with N, and the final targets.
import json
from pathlib import Path

from snakemake.exceptions import WorkflowError
from snakemake.logging import logger
from snakemake.utils import validate

from granmod import study as gs
from granmod.errors import ParameterError

SCHEMA = Path(workflow.basedir) / "config" / "schema.yaml"


def _validate(cfg):
    """validate() with defaults filled; re-raise with the key path in the first line."""
    try:
        validate(cfg, str(SCHEMA))
    except WorkflowError as exc:
        raise WorkflowError(gs.config_error_message(exc)) from None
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
# every rule's params carry it: an edited or upgraded granmod reruns what it computed
GRANMOD_SOURCE = gs.source_fingerprint()
STUDIES = {name: config["studies"][name] for name in config.get("run", config["studies"])}
SCENES = {name: gs.expand_scenes(st) for name, st in config["studies"].items()}
JOBS = {name: gs.solve_jobs(st) for name, st in config["studies"].items()}

# Output paths: the one place they are spelled. Rules use these patterns; targets use path().
PATHS = {
    "packing": RESULTS + "/{study}/packings/{scene}/seed{seed}.nc",
    "job": RESULTS + "/{study}/jobs/{scene}/seed{seed}/ks_kn{ks_kn}/{method}.nc",
    "study": RESULTS + "/{study}/study.nc",
    "table_csv": RESULTS + "/{study}/table2_fourier.csv",
    "table_md": RESULTS + "/{study}/table2_fourier.md",
    "report": RESULTS + "/{study}/report.md",
    "fig_modulus_ratio": RESULTS + "/{study}/figures/modulus_ratio_{scene}.png",
    "fig_cell_stress": RESULTS + "/{study}/figures/cell_stress_{scene}.png",
    "fig_cell_strain": RESULTS + "/{study}/figures/cell_strain_{scene}.png",
    "fig_displacement": RESULTS + "/{study}/figures/relative_displacement_{scene}.png",
    "vtk": RESULTS + "/{study}/vtk/{scene}",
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
    method="[a-z]+",


# ---------------------------------------------------------------- config slices (params)
def scene_of(wildcards):
    return SCENES[wildcards.study][wildcards.scene]


def study_of(wildcards):
    return config["studies"][wildcards.study]


def packing_params(wildcards):
    """The packing rule's slice: the scene's packing source only."""
    return {"source": scene_of(wildcards)["packing"], "seed": int(wildcards.seed)}


def solve_params(wildcards, method=None):
    """A solve's slice: law, Ks/Kn, method options and whether fields are needed."""
    method = method or wildcards.method
    sc = scene_of(wildcards)
    ks = float(wildcards.ks_kn)
    fks = gs.field_ks_kn(study_of(wildcards))
    return {
        "scene": wildcards.scene,
        "seed": int(wildcards.seed),
        "ks_kn": ks,
        "method": method,
        "kn": float(sc["law"]["kn"]),
        "stiffness_unit": sc["law"]["stiffness_unit"],
        "law": gs.law_parameters(sc["law"]),
        "fields": bool(gs.needs_fields(sc) and fks is not None and ks == fks),
        "options": sc["options"].get(method, {}),
    }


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
def packing_keys(study):
    """(scene, seed) of every packing of a study, in grid order."""
    return list(dict.fromkeys((j.scene, j.seed) for j in JOBS[study]))


def packing_files(study):
    return [path("packing", study=study, scene=sc, seed=seed) for sc, seed in packing_keys(study)]


def job_files(study):
    return [path("job", study=study, scene=j.scene, seed=j.seed, ks_kn=j.ks_kn, method=j.method)
            for j in JOBS[study]]


def field_job_files(study, scene, methods=None, seed=None):
    """Job files with fields of ``scene`` (optionally only ``methods``, one ``seed``)."""
    return [path("job", study=study, scene=j.scene, seed=j.seed, ks_kn=j.ks_kn, method=j.method)
            for j in JOBS[study]
            if j.fields and j.scene == scene and (methods is None or j.method in methods)
            and (seed is None or j.seed == seed)]


def scene_packing_files(study, scene):
    seeds = config["studies"][study]["grid"]["seeds"]
    return [path("packing", study=study, scene=scene, seed=s) for s in seeds]


def first_seed(study):
    return config["studies"][study]["grid"]["seeds"][0]


# ---------------------------------------------------------------- resources scaled with N
PRESET_SIZES = {"A": 144, "B": 576}  # Table 1: 60 + 84, 301 + 150 + 125 particles


def estimated_n(wildcards):
    """Number of particles of a scene, without building its packing (for resources)."""
    src = scene_of(wildcards)["packing"]
    if "overrides" in src and "n" in src["overrides"]:
        return int(src["overrides"]["n"])
    if "preset" in src:
        return PRESET_SIZES.get(src["preset"], 1000)
    if "generator" in src:
        gen = src["generator"]
        if "n" in gen:
            return int(gen["n"])
        counts = [int(p.split(":")[1]) for p in str(gen["sizes"]).split(",") if ":" in p]
        return sum(counts) or 1000
    try:
        with open(src["csv"]["particles"]) as f:
            return max(sum(1 for _ in f) - 1, 1)
    except OSError:
        return 1000


def _res():
    return config["resources"]


def mem_mb(wildcards, attempt=1, factor=1.0):
    r = _res()
    return int((r["mem_mb_base"] + factor * r["mem_mb_per_particle"] * estimated_n(wildcards)) * attempt)


def runtime_min(wildcards, attempt=1, factor=1.0):
    r = _res()
    return int((r["runtime_base"] + factor * r["runtime_per_particle"] * estimated_n(wildcards)) * attempt)


def solver_threads(wildcards):
    r = _res()
    return max(1, min(r["max_threads"], int(r["threads_per_particle"] * estimated_n(wildcards))))


# ---------------------------------------------------------------- the trade study
def tradeoff_params():
    """The trade study's slice: the `tradeoff:` section only (granmod.tradeoff.main's keywords)."""
    return dict(config["tradeoff"])


def tradeoff_largest_n():
    """Largest N of the trade study, a 3D particle counted as 8 2D ones (denser factor)."""
    sizes = config["tradeoff"]["sizes"]
    return max((8 if str(d) == "3" else 1) * int(n) for d, ns in sizes.items() for n in ns)


def tradeoff_threads():
    """All the cores the study may use (it is timed): max_threads, at most --cores locally."""
    return _res()["max_threads"]


def tradeoff_mem_mb(wildcards, attempt=1):
    """One packing and one method run in memory at a time, as a discrete solve of N_max
    (measured: 0.86 GB peak RSS of the default section, N_max = 1e5 in 2D; asks 5 GB)."""
    r = _res()
    return int((r["mem_mb_base"] + 2 * r["mem_mb_per_particle"] * tradeoff_largest_n()) * attempt)


def tradeoff_runtime_min(wildcards, attempt=1):
    """As a discrete solve of N_max (measured: 4.8 min for the default section; asks 50 min)."""
    r = _res()
    return int((r["runtime_base"] + 2 * r["runtime_per_particle"] * tradeoff_largest_n()) * attempt)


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


def vtk_dirs(study):
    if not vtk_available():
        return []
    return [path("vtk", study=study, scene=s) for s in vtk_scenes(study)]


def vtk_file(study, scene):
    """The ParaView file of a scene (granmod.vtk.write_scene_vtk names it <scene>.vtm)."""
    return str(Path(path("vtk", study=study, scene=scene)) / f"{scene}.vtm")


def has_table(study):
    return bool(field_figure_scenes(study))


def study_targets(study):
    targets = [path("study", study=study), path("report", study=study)]
    if has_table(study):
        targets += [path("table_csv", study=study), path("table_md", study=study)]
    for files in figure_files(study).values():
        targets += files
    targets += vtk_dirs(study)
    return targets


def all_targets():
    if any(vtk_scenes(s) for s in STUDIES) and not vtk_available():
        logger.warning("granmod.vtk is not installed: VTK outputs are skipped")
    return [t for s in STUDIES for t in study_targets(s)]
