"""A ``batch: scene`` study interrupted and restarted, and one with a failing solve.

SIGKILL of a ``scene_batch`` job, or Ctrl-C (SIGINT) of Snakemake, mid-way; the restart
gives the study dataset of an uninterrupted run, every solve once in its packing's solves
file, no truncated file and no temporary left. A failing solve is named by scene, seed,
Ks/Kn, method and log, and ``--keep-going`` finishes the other batches. Snakemake
subprocess runs (``slow``) of tiny generated packings (60 disks) whose batches take a few
seconds, so that the signal lands while packings are being solved.
"""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest
import xarray as xr
import yaml

import granmod.study as gs
from granmod.study import jobs
from test_workflow_robustness import KS, batch_script_pids, run, start, wait_for

pytestmark = pytest.mark.slow

GENERATOR = {"sizes": "0.105:25,0.21:35", "void_ratio": 0.2, "coordination": 4.5, "dim": 2}
SCENES = {"bi": {"packing": {"generator": GENERATOR}}}
METHODS = ["uniform", "sc"]
SEEDS = tuple(range(1, 9))
COORDINATIONS = [4.4, 4.6]  # two scenes, one scene_batch job each


def study_config(tmp_path, scenes=SCENES, seeds=SEEDS, vary=True, name="sb.yaml"):
    grid = {"seeds": list(seeds), "ks_kn": KS}
    if vary:
        grid["vary"] = {"coordination": COORDINATIONS}
    cfg = {
        "results": "results",
        "studies": {
            "r": {
                "scenes": scenes,
                "defaults": {"methods": METHODS, "outputs": {"figures": False}},
                "grid": grid,
                "field_ks_kn": None,
                "batch": "scene",
                "scenes_per_job": 1,
            }
        },
    }
    path = tmp_path / name
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def results(work):
    return work / "results" / "r"


def solves_files(work):
    return sorted((results(work) / "jobs").rglob("solves.json"))


def group_pids(work):
    return batch_script_pids(work, "scene_batch.py")


def study_dataset(work):
    with xr.open_dataset(results(work) / "study.nc") as ds:
        return gs.deterministic_part(ds.load())


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The study dataset of the same study run in one go."""
    tmp = tmp_path_factory.mktemp("scene_batch_ref")
    work = tmp / "w"
    done = run(work, study_config(tmp))
    assert done.returncode == 0, done.stderr
    return study_dataset(work)


def check_complete(work, reference):
    """The uninterrupted run's dataset; every solve once; no truncated file, no temporary."""
    xr.testing.assert_identical(study_dataset(work), reference)
    files = solves_files(work)
    assert len(files) == len(COORDINATIONS) * len(SEEDS)
    for f in files:
        records = jobs.read_solves(f)  # parses: not truncated
        points = [(float(r.attrs["ks_kn"]), str(r.attrs["method"])) for r in records]
        assert sorted(points) == sorted((k, m) for k in KS for m in METHODS), f
        keys = [r.attrs[jobs.KEY_ATTR] for r in records]
        assert len(set(keys)) == len(keys), f  # no solve twice
        assert all(np.isfinite(r["c2222"].values) for r in records)
    assert len(list((results(work) / "jobs").glob("scenes*.json"))) == len(COORDINATIONS)
    assert not list(results(work).rglob("*.tmp"))


def records_held(files):
    """Solves held by the files before the restart: (file, Ks/Kn, method)."""
    return {(f, r.attrs["ks_kn"], r.attrs["method"]) for f in files for r in jobs.read_solves(f)}


def reused_count(work):
    logs = (results(work) / "logs" / "scene_batch").glob("*.log")
    return sum(p.read_text().count("reused scene") for p in logs)


def test_sigkill_of_a_scene_batch_job_then_restart_completes(tmp_path, uninterrupted):
    work = tmp_path / "w"
    cfg = study_config(tmp_path)
    proc = start(work, cfg)
    wait_for(lambda: solves_files(work) and group_pids(work))
    for pid in group_pids(work):
        os.kill(pid, signal.SIGKILL)
    assert proc.wait(timeout=300) != 0  # the killed job failed the run
    assert not (results(work) / "jobs" / "scenes1.json").exists()  # no manifest: it reruns
    written = solves_files(work)
    assert 0 < len(written) < len(COORDINATIONS) * len(SEEDS)  # killed mid-way
    held = records_held(written)  # each parses: written whole or not at all
    # what a SIGKILL inside the rename window leaves beside a solves file
    stale = written[0].parent / f".{written[0].name}.k1ll3d.tmp"
    stale.write_text('{"granmod_file": "solves", "sol')
    done = run(work, cfg)
    assert done.returncode == 0, done.stderr
    check_complete(work, uninterrupted)
    assert held <= records_held(written)
    assert reused_count(work) == len(held)  # what was written was reused, not recomputed


def test_sigint_of_snakemake_then_restart_completes(tmp_path, uninterrupted):
    work = tmp_path / "w"
    cfg = study_config(tmp_path)
    proc = start(work, cfg)
    wait_for(lambda: solves_files(work) and group_pids(work))
    os.killpg(proc.pid, signal.SIGINT)
    proc.wait(timeout=300)
    written = solves_files(work)
    held = records_held(written)  # the interrupted packing's solves so far included
    assert held
    done = run(work, cfg)
    assert done.returncode == 0, done.stderr
    check_complete(work, uninterrupted)
    assert reused_count(work) == len(held)


def test_failing_solve_names_its_grid_point_and_keep_going_finishes(tmp_path):
    work = tmp_path / "w"
    bad = {"packing": {"generator": GENERATOR}, "options": {"sc": {"max_iter": 1}}}
    scenes = {"good": {"packing": {"generator": GENERATOR}}, "bad": bad}
    cfg = study_config(tmp_path, scenes, seeds=(1, 2), vary=False)
    proc = run(work, cfg, "--keep-going")
    assert proc.returncode != 0
    err = proc.stdout + proc.stderr
    log = "results/r/logs/scene_batch/group2.log"
    for seed in (1, 2):
        for k in KS:
            assert f"scene bad, seed {seed}, Ks/Kn {k:g}, method sc: ConvergenceError" in err
    assert f"(log: {log})" in err, err
    text = (work / log).read_text()
    assert "ConvergenceError" in text
    # --keep-going: the good scene's batch finished; the bad one kept what it computed
    assert (results(work) / "jobs" / "scenes1.json").is_file()
    assert not (results(work) / "jobs" / "scenes2.json").exists()
    for seed in (1, 2):
        kept = jobs.read_solves(results(work) / "jobs" / "bad" / f"seed{seed}" / "solves.json")
        assert sorted(r.attrs["ks_kn"] for r in kept) == KS
        assert {r.attrs["method"] for r in kept} == {"uniform"}
    # the scene fixed: only its self-consistent solves are computed
    good_log = results(work) / "logs" / "scene_batch" / "group1.log"
    stamp = good_log.stat().st_mtime_ns
    fixed = study_config(tmp_path, scenes | {"bad": {"packing": {"generator": GENERATOR}}},
                         seeds=(1, 2), vary=False, name="fixed.yaml")  # fmt: skip
    done = run(work, fixed)
    assert done.returncode == 0, done.stderr
    text = (work / log).read_text()
    assert text.count("reused scene bad") == 2 * len(KS), text
    assert text.count("computed scene bad") == 2 * len(KS), text
    assert good_log.stat().st_mtime_ns == stamp  # the good scene's batch did not rerun
    with xr.open_dataset(results(work) / "study.nc") as ds:
        assert np.all(np.isfinite(ds["c2222"].values))
