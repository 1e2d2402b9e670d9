"""Long studies: interrupted (SIGINT, SIGKILL of a job) and restarted, failing jobs, --keep-going.

Snakemake subprocess runs (``slow``) of a small study whose batches take a few seconds, so
that a signal lands while solves are being written.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import yaml

from granmod import io
from workflow_fixtures import ROOT

pytestmark = pytest.mark.slow

KS = [0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0]


def study_config(tmp_path, scenes, seeds=(1, 2)):
    cfg = {
        "results": "results",
        "studies": {
            "r": {
                "scenes": scenes,
                "defaults": {"methods": ["uniform", "sc"], "outputs": {"figures": False}},
                "grid": {"seeds": list(seeds), "ks_kn": KS},
                "field_ks_kn": None,
            }
        },
    }
    path = tmp_path / "r.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    return path


def command(work, cfg, *args):
    return [
        sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"),
        "--directory", str(work), "--configfile", str(cfg), "--cores", "1", *args,
    ]  # fmt: skip


def env():
    path = os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])
    path = os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])
    return {**os.environ, "PYTHONPATH": path}


def run(work, cfg, *args):
    return subprocess.run(
        command(work, cfg, *args), capture_output=True, text=True, env=env(), timeout=900
    )


def _default_sigint():
    # a job started in the background inherits SIGINT ignored (SIG_IGN), and so would the
    # study: give it the handling of a study run from a terminal
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start(work, cfg, *args):
    return subprocess.Popen(
        command(work, cfg, *args),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env(),
        start_new_session=True,
        preexec_fn=_default_sigint,
    )


def wait_for(predicate, timeout=600.0):
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout:
            raise AssertionError("timed out waiting for the study to get going")
        time.sleep(0.05)


def job_files(work):
    return sorted((work / "results" / "r" / "jobs").rglob("*.nc"))


def batch_script_pids(work, script="solve.py"):
    """Processes running a batch of this study (Snakemake's copy of ``script``)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
                cwd = os.readlink(d / "cwd")
            except OSError:
                continue
            if script in cmd and cwd == str(work):
                out.append(int(d.name))
    return out


def check_complete(work, n_scenes, seeds=(1, 2)):
    """Every grid point once in the study dataset, finite; no leftover temporary file."""
    res = work / "results" / "r"
    with xr.open_dataset(res / "study.nc") as ds:
        assert ds.sizes["scene"] == n_scenes
        assert ds.sizes["seed"] == len(seeds)
        assert ds.sizes["ks_kn"] == len(KS)
        assert ds.sizes["method"] == 2
        assert np.all(np.isfinite(ds["c2222"].values))
    files = job_files(work)
    assert len(files) == n_scenes * len(seeds) * len(KS) * 2
    for f in files:
        io.read_result(f)  # opens: not truncated
    assert not list(res.rglob("*.tmp"))


def reused_count(work):
    logs = (work / "results" / "r" / "logs" / "solve").glob("*.log")
    return sum(p.read_text().count("reused") for p in logs)


def test_sigint_mid_study_then_restart_completes(tmp_path):
    work = tmp_path / "w"
    cfg = study_config(tmp_path, {"A": {"packing": {"preset": "A"}}})
    proc = start(work, cfg)
    wait_for(lambda: len(job_files(work)) >= 3)
    os.killpg(proc.pid, signal.SIGINT)
    proc.wait(timeout=300)
    written = {f: f.stat().st_mtime_ns for f in job_files(work)}
    done = run(work, cfg)
    assert done.returncode == 0, done.stderr
    check_complete(work, 1)
    # what was written before the interruption was reused, not recomputed
    assert {f: f.stat().st_mtime_ns for f in written} == written
    assert reused_count(work) >= len(written)


def test_sigkill_of_a_job_then_restart_completes(tmp_path):
    work = tmp_path / "w"
    cfg = study_config(tmp_path, {"A": {"packing": {"preset": "A"}}}, seeds=(1,))
    proc = start(work, cfg)
    wait_for(lambda: len(job_files(work)) >= 3 and batch_script_pids(work))
    for pid in batch_script_pids(work):
        os.kill(pid, signal.SIGKILL)
    assert proc.wait(timeout=300) != 0  # the killed job failed the run
    assert not (work / "results" / "r" / "jobs" / "A" / "seed1" / "batch.json").exists()
    written = {f: f.stat().st_mtime_ns for f in job_files(work)}
    done = run(work, cfg)
    assert done.returncode == 0, done.stderr
    check_complete(work, 1, seeds=(1,))
    assert {f: f.stat().st_mtime_ns for f in written} == written


def test_failing_solve_names_its_grid_point_and_keep_going_finishes(tmp_path):
    work = tmp_path / "w"
    scenes = {
        "good": {"packing": {"preset": "A"}, "methods": ["uniform"]},
        "bad": {"packing": {"preset": "A"}, "methods": ["sc"], "options": {"sc": {"max_iter": 1}}},
    }
    cfg = study_config(tmp_path, scenes, seeds=(1,))
    proc = run(work, cfg, "--keep-going")
    assert proc.returncode != 0
    err = proc.stdout + proc.stderr
    log = "results/r/logs/solve/scenebad_seed1.log"
    assert "scene bad, seed 1, Ks/Kn 0.01, method sc" in err, err
    assert f"(log: {log})" in err
    assert "ConvergenceError" in (work / log).read_text()
    # --keep-going: the good scene's batch finished
    assert (work / "results" / "r" / "jobs" / "good" / "seed1" / "batch.json").is_file()
