"""The Snakemake workflow: dry runs, the SLURM profile, config errors, and the CI study end to end.

Every run is a subprocess (``python -m snakemake``) with ``--directory`` in a temporary
folder, so nothing lands in the repository's results/.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import yaml

from granmod import study as gs

ROOT = Path(__file__).resolve().parents[1]
SNAKEFILE = ROOT / "Snakefile"
TEST_CONFIG = ROOT / "config" / "test.yaml"


#: The subprocess runs take minutes: ``pytest -m "not slow"`` is the quick local run.
pytestmark = pytest.mark.slow
#: The rule that computes a packing's solves.
SOLVE = "solve"

slow = pytest.mark.slow  # (the whole module is; kept for the tests that say so)


def snakemake(workdir, *args, check=True, source=ROOT / "src"):
    """Run snakemake on the repository's Snakefile in ``workdir``; returns the process.

    ``source``: the folder granmod is imported from (first on ``PYTHONPATH``).
    """
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(source), os.environ.get("PYTHONPATH", "")]),
    }
    cmd = [
        sys.executable,
        "-m",
        "snakemake",
        "-s",
        str(SNAKEFILE),
        "--directory",
        str(workdir),
        *args,
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    if check and proc.returncode != 0:
        raise AssertionError(
            f"snakemake failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
        )
    return proc


def job_counts(text):
    """The 'Job stats' table of a snakemake (dry) run: rule -> count."""
    block = text.split("Job stats:")[-1]
    counts = {}
    for line in block.splitlines():
        m = re.match(r"^(\w+)\s+(\d+)$", line.strip())
        if m and m.group(1) != "total":
            counts[m.group(1)] = int(m.group(2))
    return counts


def write_config(path, cfg):
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


# --------------------------------------------------------------------------- dry runs
@slow
def test_dry_run_of_the_default_study(tmp_path):
    proc = snakemake(tmp_path, "-n", "--quiet", "rules")
    counts = job_counts(proc.stdout + proc.stderr)
    # scenes A and B: one job each builds its 3 packings and runs their 7 Ks/Kn x 4-5 methods
    assert counts["scene_batch"] == 2
    assert not {"packing", SOLVE} & set(counts)
    assert counts["aggregate"] == counts["table2"] == counts["report"] == counts["vtk"] == 1
    # each scene's 4 figures (Figs 2-6) in one job
    assert counts["scene_figures_paper"] == 2
    assert "figure_modulus_ratio" not in counts
    assert "tradeoff" not in counts  # the trade study is opt-in
    assert not (tmp_path / "results").exists()


def _mem_mb(text):
    return int(re.search(r"mem_mb=(\d+)", text).group(1))


@slow
def test_dry_run_of_the_tradeoff_target(tmp_path):
    """`snakemake tradeoff` schedules the one trade-study job, nothing of the default study;
    its memory scales with the largest N (default sizes up to 1e4 > the test config's 100)."""
    proc = snakemake(tmp_path, "-n", "tradeoff")
    out = proc.stdout + proc.stderr
    assert job_counts(out) == {"tradeoff": 1}
    for name in ("tradeoff.nc", "pareto.png", "scaling.png", "table.md"):
        assert f"results/tradeoff/{name}" in out
    tiny = snakemake(tmp_path, "-n", "tradeoff", "--configfile", str(TEST_CONFIG))
    tiny_out = tiny.stdout + tiny.stderr
    assert job_counts(tiny_out) == {"tradeoff": 1}
    assert _mem_mb(out) > _mem_mb(tiny_out) > 0
    assert not (tmp_path / "results").exists()


@slow
def test_dry_run_with_the_slurm_profile_declares_resources(tmp_path):
    profile = str(ROOT / "workflow" / "profiles" / "slurm")
    out = _stdout_and_err(snakemake(tmp_path, "-n", "--profile", profile))
    assert job_counts(out)["scene_batch"] == 2  # the default study: one job per scene
    for block in out.split("rule scene_batch:")[1:]:
        assert _mem_mb(block) > 0
        assert int(re.search(r"runtime=(\d+)", block).group(1)) > 0
    # batched per packing: resources scale with N, packing B (576 particles) asks more
    # memory than A (144)
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    cfg["studies"]["paper"]["batch"] = "packing"
    per_packing = write_config(tmp_path / "per_packing.yaml", cfg)
    out = _stdout_and_err(
        snakemake(tmp_path, "-n", "--profile", profile, "--configfile", str(per_packing))
    )
    assert job_counts(out)[SOLVE] == 6
    mem = {}
    for block in out.split(f"rule {SOLVE}:")[1:]:
        scene = re.search(r"scene=(\w+)", block).group(1)
        mem[scene] = _mem_mb(block)
    assert mem["B"] > mem["A"] > 0
    assert "runtime=" in out


def _stdout_and_err(proc):
    return proc.stdout + proc.stderr


def test_uniform_only_scene_asks_for_no_solver_resources(tmp_path):
    """A batch without `discrete` gets one thread and the memory of the cell tensors."""
    cfg = yaml.safe_load(TEST_CONFIG.read_text())
    cfg["studies"]["ci"]["defaults"].update(
        methods=["uniform"], outputs={"figures": False, "vtk": False}
    )
    cfg["studies"]["ci"]["scenes"]["tiny"]["outputs"] = {"vtk": False}
    cfg["resources"] = {"cpu_s_per_thread": 60.0, "max_threads": 4}
    proc = snakemake(tmp_path, "-n", "--configfile", str(write_config(tmp_path / "u.yaml", cfg)))
    counts = job_counts(proc.stdout)
    assert counts[SOLVE] == 1
    block = proc.stdout.split(f"rule {SOLVE}:")[1].split("\n\n")[0]
    assert "threads: 1" in block or "threads" not in block, block


@slow
def test_varying_a_packing_parameter_multiplies_the_scenes(tmp_path):
    cfg = yaml.safe_load(TEST_CONFIG.read_text())
    cfg["studies"]["ci"]["grid"]["vary"] = {"coordination": [4.3, 4.5], "n": [72]}
    proc = snakemake(tmp_path, "-n", "--configfile", str(write_config(tmp_path / "v.yaml", cfg)))
    counts = job_counts(proc.stdout)
    assert counts["packing"] == 2
    assert counts[SOLVE] == 2
    assert "tiny_coordination4.3_n72" in proc.stdout


# ----------------------------------------------------------------- config errors
def _bad(cfg_edit):
    cfg = yaml.safe_load(TEST_CONFIG.read_text())
    cfg_edit(cfg)
    return cfg


@slow
@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (lambda c: c["figures"].update(colour="red"), "figures.colour"),
        (lambda c: c["studies"]["ci"]["grid"].update(seeds=["one"]), "studies.ci.grid.seeds.0"),
        (
            lambda c: c["studies"]["ci"]["defaults"]["law"].update(kn=-1750.0),
            "studies.ci.defaults.law.kn",
        ),
        (lambda c: c["studies"]["ci"]["grid"].update(ks_kn=[]), "studies.ci.grid.ks_kn"),
        (lambda c: c["studies"]["ci"].update(field_ks_kn=0.3), "studies.ci.field_ks_kn"),
        (lambda c: c["tradeoff"].update(colour="red"), "tradeoff.colour"),
        (lambda c: c["tradeoff"].update(methods=["cluster9"]), "tradeoff.methods.0"),
        (lambda c: c["tradeoff"]["sizes"].update({4: [100]}), "tradeoff.sizes"),
        (lambda c: c["tradeoff"].update(ks_kn=[]), "tradeoff.ks_kn"),
        (lambda c: c["tradeoff"].update(figure_ks_kn=0.5), "tradeoff.figure_ks_kn"),
    ],
    ids=[
        "unknown-key",
        "wrong-type",
        "negative-stiffness",
        "empty-grid",
        "field-ratio-off-grid",
        "tradeoff-unknown-key",
        "tradeoff-unknown-method",
        "tradeoff-bad-dimension",
        "tradeoff-empty-ratios",
        "tradeoff-figure-ratio-off-grid",
    ],
)
def test_config_errors_fail_before_any_job_naming_the_key(tmp_path, edit, key):
    cfg = write_config(tmp_path / "bad.yaml", _bad(edit))
    proc = snakemake(tmp_path, "--cores", "1", "--configfile", str(cfg), check=False)
    assert proc.returncode != 0
    err = proc.stdout + proc.stderr
    assert f"config error at {key}" in err or f"config error: {key}" in err, err
    assert "rule " not in err  # no job was scheduled
    assert not (tmp_path / "results").exists()


# -------------------------------------------------------------------- end to end
@pytest.fixture(scope="module")
def ci_run(tmp_path_factory):
    work = tmp_path_factory.mktemp("ci")
    cfg = write_config(work / "ci.yaml", yaml.safe_load(TEST_CONFIG.read_text()))
    proc = snakemake(work, "--cores", "2", "--configfile", str(cfg))
    return work, cfg, proc


@slow
def test_ci_study_runs_end_to_end(ci_run):
    work, _, proc = ci_run
    res = work / "results" / "ci"
    assert "steps (100%) done" in proc.stderr
    for name in ("study.nc", "report.md", "table2_fourier.csv", "table2_fourier.md"):
        assert (res / name).stat().st_size > 0, name
    # both boundaries against the paper's Table 2: one row per component and coefficient
    import pandas as pd

    paper = pd.read_csv(res / "table2_paper.csv")
    assert len(paper) == 2 * len(gs.FOURIER_COEFFICIENTS)
    assert set(paper["closer"]) <= {"periodic", "displacement", "equal"}
    pngs = sorted(p.name for p in (res / "figures").glob("*.png"))
    assert pngs == sorted(
        f"{k}_tiny.png"
        for k in ("modulus_ratio", "cell_stress", "cell_strain", "relative_displacement")
    )
    report = (res / "report.md").read_text()
    for png in pngs:
        assert f"figures/{png}" in report
    # VTK: one ParaView file for the scene, snapshots of every method
    assert (res / "vtk" / "tiny" / "tiny.vtm").is_file()
    assert "vtk/tiny/tiny.vtm" in report
    snaps = sorted(p.name for p in (res / "vtk" / "tiny").glob("*.png"))
    methods = [*gs.METHOD_ORDER, "discrete-displacement"]  # config/test.yaml's scene
    assert snaps == sorted(f"tiny_{m}_{k}.png" for m in methods for k in ("cells", "contacts"))


@slow
def test_ci_study_dataset(ci_run):
    work, _, _ = ci_run
    with xr.open_dataset(work / "results" / "ci" / "study.nc") as ds:
        assert ds["stiffness_voigt"].dims == (
            "scene",
            "seed",
            "ks_kn",
            "method",
            "voigt_i",
            "voigt_j",
        )
        assert list(ds["method"].values) == [
            "discrete",
            "discrete-displacement",
            "uniform",
            "local",
            "sc",
        ]
        assert list(ds["boundary"].sel(scene="tiny").values) == [
            "periodic",
            "displacement",
            "",
            "",
            "",
        ]
        # the displacement boundary is a stiffer constraint than the periodic one
        assert np.all(ds["M"].sel({"method": "discrete-displacement"}).values >= 1.0 - 1e-12)
        assert list(ds["ks_kn"].values) == [0.1, 1.0]
        for name, var in ds.variables.items():
            assert "units" in var.attrs, name
            assert "long_name" in var.attrs, name
        np.testing.assert_allclose(ds["M"].sel({"method": "discrete"}), 1.0)
        # the uniform-strain estimate bounds the discrete solution from above
        assert np.all(ds["M"].sel({"method": "uniform"}).values >= 1.0 - 1e-9)
        assert np.all(np.isfinite(ds["fourier"].sel({"method": "discrete"}).values))
        assert ds.attrs["granmod_version"]
        assert ds.attrs["git_commit"]
        assert "ci" in ds.attrs["config"]


@slow
def test_fields_only_in_the_field_jobs(ci_run):
    from granmod import io

    work, _, _ = ci_run
    jobs = work / "results" / "ci" / "jobs" / "tiny" / "seed1"
    assert "cell_stress" in io.read_result(jobs / "ks_kn0.1" / "sc.nc")
    assert "cell_stress" not in io.read_result(jobs / "ks_kn1.0" / "sc.nc")


@slow
def test_rerun_is_a_no_op(ci_run):
    work, cfg, _ = ci_run
    proc = snakemake(work, "--cores", "2", "--configfile", str(cfg))
    assert "Nothing to be done" in proc.stdout + proc.stderr


@slow
def test_figure_setting_reruns_figures_only(ci_run, tmp_path):
    work, cfg, _ = ci_run
    changed = yaml.safe_load(Path(cfg).read_text())
    changed["figures"]["colors"] = {"sc": "tab:purple"}
    proc = snakemake(work, "-n", "--configfile", str(write_config(tmp_path / "c.yaml", changed)))
    counts = job_counts(proc.stdout)
    assert counts, proc.stdout
    assert not {"packing", SOLVE, "aggregate"} & set(counts)
    assert counts == {"scene_figures_ci": 1, "report": 1, "all": 1}, counts


def test_edited_library_reruns_what_its_rules_run(ci_run, tmp_path):
    """Each rule's params carry the fingerprint of the code its script runs."""
    work, cfg, _ = ci_run
    copy = tmp_path / "src"
    shutil.copytree(
        ROOT / "src" / "granmod", copy / "granmod", ignore=shutil.ignore_patterns("__pycache__")
    )
    # a method's module: the solves rerun, the packings do not
    laws = copy / "granmod" / "calculators" / "base.py"
    original = laws.read_text()
    laws.write_text(original + "\n# an edited comment\n")
    proc = snakemake(work, "-n", "--configfile", str(cfg), source=copy)
    assert "Nothing to be done" in proc.stdout + proc.stderr, proc.stdout
    laws.write_text(original + "\n_EDITED = True\n")
    proc = snakemake(work, "-n", "--configfile", str(cfg), source=copy)
    counts = job_counts(proc.stdout)
    assert {SOLVE, "aggregate", "table2", "report", "scene_figures_ci"} <= set(counts), proc.stdout
    assert "packing" not in counts
    laws.write_text(original)
    gen = copy / "granmod" / "generate.py"
    gen.write_text(gen.read_text() + "\n_EDITED = True\n")
    proc = snakemake(work, "-n", "--configfile", str(cfg), source=copy)
    assert "packing" in job_counts(proc.stdout), proc.stdout


def test_new_grid_value_computes_only_that_value(ci_run, tmp_path):
    work, cfg, _ = ci_run
    work = Path(shutil.copytree(work, tmp_path / "work", symlinks=True))
    jobs = work / "results" / "ci" / "jobs" / "tiny" / "seed1"
    before = {p: p.stat().st_mtime_ns for p in jobs.rglob("*.nc")}
    changed = yaml.safe_load(Path(cfg).read_text())
    changed["studies"]["ci"]["grid"]["ks_kn"] = [0.1, 0.5, 1.0]
    new = str(write_config(tmp_path / "g.yaml", changed))
    counts = job_counts(snakemake(work, "-n", "--configfile", new).stdout)
    assert counts[SOLVE] == 1
    assert "packing" not in counts
    snakemake(work, "--cores", "2", "--configfile", new)
    log = (work / "results" / "ci" / "logs" / "solve" / "scenetiny_seed1.log").read_text()
    n_methods = len(changed["studies"]["ci"]["scenes"]["tiny"]["methods"])
    assert log.count("computed") == n_methods, log
    assert log.count("Ks/Kn 0.5") == n_methods, log
    assert log.count("reused") == 2 * n_methods, log
    assert {p: p.stat().st_mtime_ns for p in before} == before  # old job files untouched
    assert len(list(jobs.rglob("*.nc"))) == 3 * n_methods


def test_same_config_gives_the_same_data():
    """The jobs' own calls, twice from scratch: identical values except the wall times.

    (The workflow adds nothing but file round trips, tested in test_study.py, so the jobs
    are run in-process here rather than through a second snakemake run.)
    """
    cfg = yaml.safe_load(TEST_CONFIG.read_text())["studies"]["ci"]
    scene = gs.expand_scenes(cfg)["tiny"]

    def run():
        packing = gs.make_packing(scene["packing"], 1)
        results = [
            gs.run_job(
                packing,
                scene="tiny",
                seed=1,
                ks_kn=j.ks_kn,
                method=j.method,
                kn=scene["law"]["kn"],
                stiffness_unit=scene["law"]["stiffness_unit"],
                fields=j.fields,
                options=scene["options"].get(j.method, {}),
            )
            for j in gs.solve_jobs(cfg)
        ]
        return gs.combine(results, packings={("tiny", 1): packing}, study="ci", config=cfg)

    a, b = run(), run()
    xr.testing.assert_identical(gs.deterministic_part(a), gs.deterministic_part(b))


# ------------------------------------------------------------ the trade study, for real
@pytest.fixture(scope="module")
def tradeoff_run(tmp_path_factory):
    work = tmp_path_factory.mktemp("tradeoff")
    cfg = write_config(work / "ci.yaml", yaml.safe_load(TEST_CONFIG.read_text()))
    proc = snakemake(work, "tradeoff", "--cores", "1", "--configfile", str(cfg))
    return work, cfg, proc


@slow
def test_tiny_tradeoff_target_runs(tradeoff_run):
    work, cfg, proc = tradeoff_run
    res = work / "results" / "tradeoff"
    assert "steps (100%) done" in proc.stderr
    for name in ("pareto.png", "scaling.png", "table.md"):
        assert (res / name).stat().st_size > 0, name
    t = yaml.safe_load(Path(cfg).read_text())["tradeoff"]
    with xr.open_dataset(res / "tradeoff.nc") as ds:
        assert list(ds["method_label"].values) == t["methods"]
        assert list(ds["ks_kn"].values) == t["ks_kn"]
        assert list(ds["dim"].values) == [2]
        np.testing.assert_array_equal(ds["stiffness_error"].sel(method_label="discrete"), 0.0)
        # uniform strain is an upper bound: its error is positive, and cluster k=1 improves
        # on the local estimate (both orderings are tested in test_tradeoff.py too)
        err = ds["stiffness_error"]
        assert np.all(err.sel(method_label="uniform") > 0)
        assert np.all(err.sel(method_label="cluster1") < err.sel(method_label="local"))
    rows = [r for r in (res / "table.md").read_text().splitlines() if r.startswith("| 2 |")]
    assert len(rows) == len(t["methods"]) * len(t["ks_kn"])
    # one progress line per method run in the job's log
    log = (res / "logs" / "tradeoff.log").read_text()
    assert log.count("2D N=") == len(t["methods"]) * len(t["ks_kn"])


@slow
def test_tradeoff_reruns_only_when_its_own_section_changes(tradeoff_run, tmp_path):
    work, cfg, _ = tradeoff_run
    changed = yaml.safe_load(Path(cfg).read_text())
    changed["figures"]["dpi"] = 90
    changed["studies"]["ci"]["grid"]["ks_kn"] = [0.1, 0.5, 1.0]
    proc = snakemake(
        work, "-n", "tradeoff", "--configfile", str(write_config(tmp_path / "a.yaml", changed))
    )
    assert "Nothing to be done" in proc.stdout + proc.stderr
    changed["tradeoff"]["seed"] = 1
    proc = snakemake(
        work, "-n", "tradeoff", "--configfile", str(write_config(tmp_path / "b.yaml", changed))
    )
    assert job_counts(proc.stdout + proc.stderr) == {"tradeoff": 1}


# ------------------------------------------------------- CSV inputs, generator scenes
def _csv_config(tmp_path, particles):
    cfg = yaml.safe_load(TEST_CONFIG.read_text())
    st = cfg["studies"]["ci"]
    st["scenes"] = {"csvscene": {"packing": {"csv": {"particles": str(particles),
                                                     "cell": [3.0, 3.0]}}}}  # fmt: skip
    st["defaults"].update(methods=["uniform"], outputs={"figures": False, "vtk": False})
    st["grid"] = {"seeds": [1], "ks_kn": [0.1]}
    st["field_ks_kn"] = None
    return write_config(tmp_path / "csv.yaml", cfg)


@pytest.mark.slow
def test_replacing_the_csv_files_of_a_scene_reruns_its_packing(tmp_path):
    from granmod import io as gio
    from granmod.lattices import hexagonal, square

    particles = tmp_path / "p.csv"
    gio.write_csv_packing(square(3, 3), particles)
    cfg = _csv_config(tmp_path, particles)
    target = "results/ci/packings/csvscene/seed1.nc"
    snakemake(tmp_path, target, "--cores", "1", "--configfile", str(cfg))
    proc = snakemake(tmp_path, target, "-n", "--configfile", str(cfg))
    assert "packing" not in job_counts(proc.stdout)  # nothing to do
    # replace the particles file: the packing (and what follows) must be rebuilt
    gio.write_csv_packing(hexagonal(3, 2), particles)
    os.utime(particles)
    proc = snakemake(tmp_path, target, "-n", "--configfile", str(cfg))
    assert job_counts(proc.stdout).get("packing") == 1


@pytest.mark.parametrize(
    "sizes", ["uniform:0.4,0.6,100", "lognormal:0.5,0.1,100"], ids=["uniform", "lognormal"]
)
def test_generator_scenes_with_continuous_sizes_build_the_dag(tmp_path, sizes):
    cfg = yaml.safe_load(TEST_CONFIG.read_text())
    cfg["studies"]["ci"]["scenes"] = {
        "gen": {"packing": {"generator": {"sizes": sizes, "void_ratio": 0.18,
                                          "coordination": 4.5}}}}  # fmt: skip
    proc = snakemake(tmp_path, "-n", "--configfile", str(write_config(tmp_path / "g.yaml", cfg)))
    assert job_counts(proc.stdout)["packing"] == 1


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (lambda s: s["scenes"]["tiny"]["packing"].update(preset="C"), "packing.preset"),
        (
            lambda s: s["scenes"]["tiny"]["packing"].update(overrides={"coordnation": 4}),
            "packing.overrides",
        ),
        (lambda s: s["defaults"]["law"].update(kn=float("inf")), "law.kn"),
        (
            lambda s: s["defaults"].update(options={"local": {"relax_rotation": "maybe"}}),
            "options.local",
        ),
    ],
    ids=["preset-C", "overrides-typo", "kn-inf", "bad-option-value"],
)
def test_packing_law_and_option_errors_fail_before_any_job(tmp_path, edit, key):
    cfg = yaml.safe_load(TEST_CONFIG.read_text())
    edit(cfg["studies"]["ci"])
    path = write_config(tmp_path / "bad.yaml", cfg)
    proc = snakemake(tmp_path, "--cores", "1", "--configfile", str(path), check=False)
    err = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert "config error" in err
    assert key in err, err
    assert "Traceback" not in err
    assert not (tmp_path / "results").exists()


PRESSED_2D = {"sizes": "uniform:0.4,0.6,40", "pressure": 0.02, "dim": 2}


@pytest.mark.slow
def test_hertz_scene_with_a_pressure_packing_runs_through_the_solve_batch(tmp_path):
    """A tiny Hertz-Mindlin scene: the packing compressed to its pressure, every method
    solved by the batch at the scene's own Ks/Kn with the law from the scene config."""
    cfg = {
        "results": "results",
        "studies": {
            "hz": {
                "scenes": {
                    "pressed": {
                        "packing": {"pressure": PRESSED_2D},
                        "law": {"type": "hertz-mindlin", "young": 1000.0, "poisson": 0.2},
                        "methods": ["discrete", "uniform", "sc"],
                        "options": {"discrete": {"prestress": True}},
                        "outputs": {"figures": False},
                    }
                },
                "grid": {"seeds": [1], "ks_kn": [0.1]},
            }
        },
    }
    path = write_config(tmp_path / "hz.yaml", cfg)
    snakemake(tmp_path, "--cores", "1", "--configfile", str(path))
    ds = xr.open_dataset(tmp_path / "results" / "hz" / "study.nc")
    assert ds["ks_kn"].values.tolist() == [pytest.approx(2 * 0.8 / 1.8)]
    assert np.all(np.isfinite(ds["bulk_modulus"].values))
    assert float(ds["pressure"].values.squeeze()) == pytest.approx(0.02, rel=2e-3)
    job = xr.open_dataset(next((tmp_path / "results" / "hz" / "jobs").rglob("discrete.nc")))
    assert job.attrs["contact_law"] == "hertz-mindlin"
    assert json.loads(job.attrs["parameters"])["prestress"] is True


@pytest.mark.slow
def test_pressure_study_writes_its_figure_table_and_exponents(tmp_path):
    """A tiny pressure study: pressure packings varied over P, the figure of K(P), G(P),
    G/K, z(P), the table of moduli with Walton's forms and the fitted exponents."""
    scene = {"packing": {"pressure": PRESSED_2D}, "methods": ["discrete", "uniform"]}
    cfg = {
        "results": "results",
        "studies": {
            "p2": {
                "scenes": {"disks": scene},
                "defaults": {
                    "law": {"type": "hertz-mindlin", "young": 1000.0, "poisson": 0.2},
                    "outputs": {"figures": False},
                },
                "grid": {"seeds": [1], "ks_kn": [1.0], "vary": {"pressure": [0.002, 0.02]}},
            }
        },
    }
    path = write_config(tmp_path / "p.yaml", cfg)
    snakemake(tmp_path, "--cores", "1", "--configfile", str(path))
    out = tmp_path / "results" / "p2"
    assert (out / "figures" / "pressure.png").stat().st_size > 0
    table = (out / "pressure_moduli.csv").read_text().splitlines()
    assert table[0].startswith("base,scene,dim,seed,method,pressure")
    assert len(table) == 1 + 2 * 2  # pressures x methods
    assert "K_exponent" in (out / "pressure_exponents.md").read_text()
