"""The CI study on a real single-node SLURM cluster, through the project's SLURM profile.

``tests/slurm/start.sh`` installs (Debian packages, as root) and starts the cluster; where it
cannot (no root, no apt-get, the install failed) the test is skipped with its reason. The
study runs through ``snakemake --profile workflow/profiles/slurm``; the test then checks with
``sacct`` that every packing, solve and VTK job ran as a SLURM job with the CPUs, memory and
time limit that the dry run declares, and that the results equal those of a local run.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import xarray as xr
import yaml

from granmod import io
from granmod import study as gs

ROOT = Path(__file__).resolve().parents[1]
START = ROOT / "tests" / "slurm" / "start.sh"
PROFILE = ROOT / "workflow" / "profiles" / "slurm"
TEST_CONFIG = ROOT / "config" / "test.yaml"
# the rules that the profile submits with sbatch (the others are localrules)
SUBMITTED = {"packing", "solve", "vtk"}


def _snakemake(workdir: Path, *args: str) -> subprocess.CompletedProcess:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]),
    }
    cmd = [
        sys.executable,
        "-m",
        "snakemake",
        "-s",
        str(ROOT / "Snakefile"),
        "--directory",
        str(workdir),
        *args,
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    if proc.returncode != 0:
        raise AssertionError(
            f"snakemake failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
        )
    return proc


def _dry_run_resources(tmp_path: Path, scenes: dict) -> dict[str, dict[str, dict[str, int]]]:
    """rule -> scene -> declared mem_mb/runtime of a dry run with the profile (a dry run
    does not print threads)."""
    cfg = yaml.safe_load(TEST_CONFIG.read_text())
    study = cfg["studies"]["ci"]
    study["scenes"] = scenes
    study["defaults"]["outputs"] = {"moduli": True, "figures": False}
    study["grid"]["ks_kn"] = [0.1]
    (tmp_path / "big.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    out = _snakemake(
        tmp_path, "-n", "--profile", str(PROFILE), "--configfile", str(tmp_path / "big.yaml")
    )
    text = out.stdout + out.stderr
    res: dict[str, dict[str, dict[str, int]]] = {}
    for block in re.split(r"\n(?=(?:local)?rule \w+:)", text):
        m = re.match(r"(?:local)?rule (\w+):", block.strip())
        scene = re.search(r"scene=([\w.+-]+)", block)
        if not m or not scene or m.group(1) not in SUBMITTED:
            continue
        got = {k: int(v) for k, v in re.findall(r"\b(mem_mb|runtime)=(\d+)", block)}
        res.setdefault(m.group(1), {})[scene.group(1)] = got
    return res


def test_resources_scale_with_the_scene_size_and_dimension(tmp_path):
    """A 10^6-disk scene asks for what a 10^6-disk solve needs, not what 144 disks need:
    docs/benchmarks.md (*Discrete solver*) measured a 2D 10^6 discrete solve at 6.2 GiB
    peak and 51-76 s."""
    gen = {"sizes": "0.5:500000,0.35:500000", "void_ratio": 0.25, "coordination": 4.5}
    res = _dry_run_resources(
        tmp_path,
        {
            "small": {"packing": {"preset": "A"}},
            "big": {"packing": {"generator": {**gen, "dim": 2}}},
            "big3d": {
                "packing": {
                    "generator": {
                        **gen,
                        "sizes": "0.5:50000,0.35:50000",
                        "dim": 3,
                        "coordination": 6.5,
                    }
                }
            },
        },
    )
    solve = res["solve"]
    assert solve["big"]["mem_mb"] >= 6.2 * 1024**3 / 1e6
    assert solve["small"]["mem_mb"] < solve["big"]["mem_mb"] / 10
    assert solve["big"]["runtime"] * 60 >= 76
    # a 3D sphere costs more than a 2D disk (denser factor): 10^5 spheres vs 10^6 disks
    assert solve["big3d"]["runtime"] > solve["big"]["runtime"]
    assert res["packing"]["small"]["mem_mb"] < res["packing"]["big"]["mem_mb"]


@pytest.fixture(scope="module")
def cluster():
    """Start (or find) the cluster; skip, naming the reason, where it cannot be installed."""
    if importlib.util.find_spec("snakemake_executor_plugin_slurm") is None:
        pytest.skip("snakemake-executor-plugin-slurm is not installed (pip install -e '.[test]')")
    if shutil.which("bash") is None or not sys.platform.startswith("linux"):
        pytest.skip(f"tests/slurm/start.sh needs Linux and bash (platform {sys.platform})")
    proc = subprocess.run(["bash", str(START)], capture_output=True, text=True, timeout=900)
    if proc.returncode == 3:
        pytest.skip(f"no SLURM cluster: {proc.stderr.strip().splitlines()[-1]}")
    assert proc.returncode == 0, f"tests/slurm/start.sh failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stderr


def _sacct(ids: list[str]) -> dict[str, dict[str, str]]:
    """SLURM job id -> its sacct allocation line (state, CPUs, memory, time limit)."""
    out = subprocess.run(
        [
            "sacct",
            "-X",
            "-n",
            "-P",
            "-j",
            ",".join(ids),
            "--format=JobIDRaw,State,AllocCPUS,ReqMem,TimelimitRaw,ExitCode",
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    keys = ["state", "cpus", "req_mem", "timelimit_min", "exit"]
    rows = [line.split("|") for line in out.splitlines() if line]
    return {r[0]: dict(zip(keys, r[1:], strict=True)) for r in rows}


def _declared(text: str) -> dict[str, dict[str, int]]:
    """rule -> declared threads/mem_mb/runtime of a dry run (every job of a rule alike here)."""
    out: dict[str, dict[str, int]] = {}
    for block in re.split(r"\n(?=(?:local)?rule \w+:)", text):
        m = re.match(r"(?:local)?rule (\w+):", block.strip())
        if not m or m.group(1) not in SUBMITTED:
            continue
        res = {k: int(v) for k, v in re.findall(r"\b(mem_mb|runtime)=(\d+)", block)}
        threads = re.search(r"threads: (\d+)", block)
        res["threads"] = int(threads.group(1)) if threads else 1
        out.setdefault(m.group(1), res)
    return out


@pytest.fixture(scope="module")
def runs(cluster, tmp_path_factory):
    """The CI study run locally and through the SLURM profile, in two folders."""
    cfg = yaml.safe_load(TEST_CONFIG.read_text())
    local = tmp_path_factory.mktemp("local")
    slurm = tmp_path_factory.mktemp("slurm")
    for work in (local, slurm):
        (work / "ci.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    _snakemake(local, "--cores", "2", "--configfile", str(local / "ci.yaml"))
    dry = _snakemake(
        slurm, "-n", "-p", "--profile", str(PROFILE), "--configfile", str(slurm / "ci.yaml")
    )
    proc = _snakemake(
        slurm,
        "--profile",
        str(PROFILE),
        "--configfile",
        str(slurm / "ci.yaml"),
        # a quiet one-node cluster: poll often (the profile's defaults suit a busy cluster)
        "--slurm-init-seconds-before-status-checks",
        "1",
        "--seconds-between-status-checks",
        "2",
    )
    return local, slurm, dry.stdout + dry.stderr, proc.stdout + proc.stderr


@pytest.mark.slow
def test_jobs_ran_as_slurm_jobs_with_the_declared_resources(runs):
    _, _, dry, log = runs
    # "Job 3 has been submitted with SLURM jobid 3 (log: .../slurm_logs/rule_packing/...)"
    submitted = dict(re.findall(r"with SLURM jobid (\d+) \(log: \S*/slurm_logs/rule_(\w+)/", log))
    rows = _sacct(sorted(submitted))
    assert set(rows) == set(submitted), (rows, submitted)
    # one SLURM job per submitted job: 1 packing, its 1 batch of solves, 1 VTK
    counts = {rule: list(submitted.values()).count(rule) for rule in set(submitted.values())}
    assert counts == {"packing": 1, "solve": 1, "vtk": 1}, log
    declared = _declared(dry)
    assert set(declared) == SUBMITTED, dry
    for job, rule in submitted.items():
        got, want = rows[job], declared[rule]
        assert got["state"] == "COMPLETED", (rule, got)
        assert int(got["cpus"]) == want["threads"], (rule, got, want)
        assert got["req_mem"] == f"{want['mem_mb']}M", (rule, got, want)
        assert int(got["timelimit_min"]) == want["runtime"], (rule, got, want)
    # the aggregation, tables, figures and report ran where snakemake runs
    for rule in ("aggregate", "table2", "report", "scene_figures_ci"):
        assert f"localrule {rule}:" in log, rule


@pytest.mark.slow
def test_slurm_outputs_equal_the_local_ones(runs):
    local, slurm, _, _ = runs
    a_dir, b_dir = local / "results" / "ci", slurm / "results" / "ci"
    names = sorted(
        str(p.relative_to(a_dir))
        for p in a_dir.rglob("*")
        if p.is_file() and "logs" not in p.parts
    )
    assert names == sorted(
        str(p.relative_to(b_dir))
        for p in b_dir.rglob("*")
        if p.is_file() and "logs" not in p.parts
    )
    with xr.open_dataset(a_dir / "study.nc") as a, xr.open_dataset(b_dir / "study.nc") as b:
        a, b = a.load(), b.load()
        xr.testing.assert_identical(gs.deterministic_part(a), gs.deterministic_part(b))
        # the timing variables (wall time, time_*) are the only ones that may differ
        timing = set(a.data_vars) - set(gs.deterministic_part(a).data_vars)
    assert "wall_time" in timing
    jobs = sorted(a_dir.glob("jobs/**/*.nc"))
    ci = yaml.safe_load(TEST_CONFIG.read_text())["studies"]["ci"]
    assert len(jobs) == len(ci["grid"]["ks_kn"]) * len(ci["scenes"]["tiny"]["methods"])
    for job in jobs:
        rel = job.relative_to(a_dir)
        a, b = io.read_result(job), io.read_result(b_dir / rel)
        xr.testing.assert_identical(
            a.drop_vars(timing & set(a.data_vars)), b.drop_vars(timing & set(b.data_vars))
        )
    assert (a_dir / "table2_fourier.csv").read_text() == (b_dir / "table2_fourier.csv").read_text()
