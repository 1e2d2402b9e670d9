"""A study with ``batch: scene`` (many small packings): one job per scene builds its seeds'
packings and solves them, each packing's moduli-only solves in one solves file and each
solve with fields in its job file. Same study dataset, figures, Table 2 and VTK as the
job-per-packing layout; a new Ks/Kn value computes only that value."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import yaml

import granmod.study as gs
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


# ------------------------------------------------------------------ with fields
def field_study(batch):
    cfg = study(batch)
    st = cfg["studies"]["m"]
    st["field_ks_kn"] = 0.1
    st["defaults"]["outputs"] = {"figures": True}
    st["grid"]["vary"] = {"coordination": [4.4]}
    st["scenes"] = {"bi": SCENES["bi"] | {"outputs": {"vtk": True}}}
    cfg["figures"] = {"dpi": 40}
    return cfg


@pytest.fixture(scope="module")
def field_runs(tmp_path_factory):
    """The same study with fields run batched per scene and per packing."""
    tmp = tmp_path_factory.mktemp("scene_fields")
    out = {}
    for batch in ("scene", "packing"):
        cfg = write_config(tmp / f"{batch}.yaml", field_study(batch))
        work = tmp / batch
        work.mkdir()
        counts = job_counts(snakemake(work, "-n", "--configfile", str(cfg)).stdout)
        snakemake(work, "--cores", "2", "--configfile", str(cfg))
        out[batch] = (work / "results" / "m", counts)
    return out


def _files(res, pattern):
    return sorted(str(p.relative_to(res)) for p in res.glob(pattern) if p.is_file())


@pytest.mark.slow
def test_scene_batch_with_fields_gives_the_outputs_of_one_job_per_packing(field_runs):
    (res, counts), (ref, _) = field_runs["scene"], field_runs["packing"]
    scene = next(iter(gs.expand_scenes(field_study("scene")["studies"]["m"])))
    # one job per scene for packings and solves; one for the scene's four figures
    assert counts["scene_batch"] == 1
    assert counts["scene_figures_m"] == 1
    assert not {"packing", "solve", "figure_modulus_ratio"} & set(counts)
    # the solves with fields in their job files (the field Ks/Kn, every method and seed),
    # every other solve in its packing's solves file
    jobs = _files(res, "jobs/**/*.nc")
    assert len(jobs) == 2 * len(METHODS)
    assert all("/ks_kn0.1/" in j for j in jobs), jobs
    held = [gs.jobs.read_solves(p) for p in sorted((res / "jobs").rglob("solves.json"))]
    assert [len(h) for h in held] == [len(METHODS)] * 2  # Ks/Kn 1 only
    assert {float(r.attrs["ks_kn"]) for h in held for r in h} == {1.0}
    # the same figures, Table 2 and VTK files, byte for byte, and the same study dataset
    for pattern in ("figures/*.png", "table2_*", "vtk/**/*"):
        names = _files(ref, pattern)
        assert names, pattern
        assert _files(res, pattern) == names, pattern
        for name in names:
            assert (res / name).read_bytes() == (ref / name).read_bytes(), name
    assert _files(res, "packings/**/*.nc") == _files(ref, "packings/**/*.nc")
    with xr.open_dataset(res / "study.nc") as a, xr.open_dataset(ref / "study.nc") as b:
        a, b = gs.deterministic_part(a.load()), gs.deterministic_part(b.load())
        for key in ("config", "git_commit", "granmod_source_sha256"):
            a.attrs.pop(key), b.attrs.pop(key)
        xr.testing.assert_identical(a, b)
        assert np.isfinite(a["fourier"].sel(scene=scene)).any()
