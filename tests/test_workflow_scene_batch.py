"""A study with ``batch: scene`` (many small packings): one job per scene builds its seeds'
packings and solves them, each packing's solves in one solves file. Same study dataset as
the job-per-packing layout; a new Ks/Kn value computes only that value."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import xarray as xr
import yaml

import granmod.study as gs
from granmod.errors import ParameterError
from test_workflow import job_counts, snakemake, write_config

SCENES = {"bi": {"packing": {"generator": {
    "sizes": "0.105:25,0.21:35", "void_ratio": 0.2, "coordination": 4.5, "dim": 2}}}}  # fmt: skip
METHODS = ["discrete", "uniform", "sc"]


def study(batch, ks=(0.1, 1.0), per_job=1):
    return {
        "results": "results",
        "studies": {
            "m": {
                "scenes": SCENES,
                "defaults": {"methods": METHODS, "outputs": {"figures": False}},
                "grid": {"seeds": [1, 2], "ks_kn": list(ks), "vary": {"coordination": [4.4, 4.6]}},
                "field_ks_kn": None,
                "batch": batch,
                **({"scenes_per_job": per_job} if batch == "scene" else {}),
            }
        },
    }


def test_scene_batch_keeps_moduli_only():
    cfg = study("scene")["studies"]["m"] | {"field_ks_kn": 0.1}
    with pytest.raises(ParameterError, match=r"studies\.m\.batch: 'scene' keeps moduli only"):
        gs.check_study("m", cfg)


@pytest.fixture(scope="module")
def scene_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("scene_batch")
    cfg = write_config(tmp / "scene.yaml", study("scene"))
    work = tmp / "work"
    work.mkdir()
    counts = job_counts(snakemake(work, "-n", "--configfile", str(cfg)).stdout)
    snakemake(work, "--cores", "2", "--configfile", str(cfg))
    return work, cfg, counts


@pytest.mark.slow
def test_one_job_per_scene_and_the_same_study_as_one_per_packing(scene_run, tmp_path):
    work, _, counts = scene_run
    assert counts["scene_batch"] == 2
    assert not {"packing", "solve"} & set(counts)
    res = work / "results" / "m"
    assert len(list((res / "packings").rglob("*.nc"))) == 4
    assert len(list((res / "jobs").rglob("solves.json"))) == 4
    assert not list((res / "jobs").rglob("*.nc"))
    assert (res / "report.md").is_file()
    ref = tmp_path / "ref"
    ref.mkdir()
    snakemake(
        ref,
        "--cores",
        "2",
        "--configfile",
        str(write_config(tmp_path / "p.yaml", study("packing"))),
    )
    with (
        xr.open_dataset(res / "study.nc") as a,
        xr.open_dataset(ref / "results" / "m" / "study.nc") as b,
    ):
        a, b = gs.deterministic_part(a.load()), gs.deterministic_part(b.load())
        for key in ("config", "git_commit", "granmod_source_sha256"):
            a.attrs.pop(key), b.attrs.pop(key)
        xr.testing.assert_identical(a, b)


@pytest.mark.slow
def test_new_grid_value_computes_only_that_value(scene_run, tmp_path):
    work, _, _ = scene_run
    work = Path(shutil.copytree(work, tmp_path / "work", symlinks=True))
    packings = {
        p: p.stat().st_mtime_ns for p in (work / "results" / "m" / "packings").rglob("*.nc")
    }
    # and the two scenes in one job: one process for both
    new = write_config(tmp_path / "new.yaml", study("scene", ks=(0.1, 0.5, 1.0), per_job=2))
    counts = job_counts(snakemake(work, "-n", "--configfile", str(new)).stdout)
    assert counts["scene_batch"] == 1
    snakemake(work, "--cores", "2", "--configfile", str(new))
    text = (work / "results" / "m" / "logs" / "scene_batch" / "group1.log").read_text()
    assert text.count("computed") == 2 * 2 * len(METHODS), text
    assert text.count("Ks/Kn 0.5") == 2 * 2 * len(METHODS), text
    assert text.count("reused scene") == 2 * 2 * 2 * len(METHODS), text
    assert text.count("reused packing") == 4, text
    assert {p: p.stat().st_mtime_ns for p in packings} == packings  # packings not rebuilt
    with xr.open_dataset(work / "results" / "m" / "study.nc") as ds:
        assert list(ds["ks_kn"].values) == [0.1, 0.5, 1.0]
    # and a rerun of the same config does nothing
    again = snakemake(work, "--cores", "2", "--configfile", str(new))
    assert "Nothing to be done" in again.stdout + again.stderr
    assert yaml.safe_load(new.read_text())["studies"]["m"]["batch"] == "scene"
