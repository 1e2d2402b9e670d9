"""A packing's batch of solves (granmod.study.jobs.run_batch): same results as one solve at a
time, job files reused by key, failures named, no factorisation without `discrete`."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from granmod import io
from granmod.errors import ConvergenceError
from granmod.study import jobs, sources

KS = [0.05, 0.2, 1.0]
METHODS = ["discrete", "uniform", "local", "sc"]
LAW = {"kn": 1750.0, "stiffness_unit": "kN/m"}


@pytest.fixture(scope="module")
def packing():
    return sources.make_packing({"preset": "A", "overrides": {"n": 72}}, 3)


def items(tmp_path, methods=METHODS, ks=KS, tag="k", field_ks=0.2):
    return [
        jobs.BatchItem(
            ks_kn=k,
            method=m,
            fields=k == field_ks,
            path=str(tmp_path / f"ks{k}" / f"{m}.nc"),
            key=f"{tag}-{k}-{m}",
        )
        for k in ks
        for m in methods
    ]


def batch(packing, its, **kw):
    return jobs.run_batch(packing, scene="s", seed=3, items=its, **LAW, **kw)


def test_batch_equals_one_solve_at_a_time(packing, tmp_path):
    its = items(tmp_path)
    report = batch(packing, its)
    assert len(report.computed) == len(its)
    assert not report.reused
    for it in its:
        got = io.read_result(it.path)
        ref = jobs.run_job(
            packing, scene="s", seed=3, ks_kn=it.ks_kn, method=it.method, fields=it.fields, **LAW
        )
        scale = np.abs(ref["stiffness"].values).max()
        # sc: a warm start changes the iterate, not the fixed point (tol 1e-10)
        atol = 1e-8 * scale if it.method == "sc" else 1e-12 * scale
        np.testing.assert_allclose(got["stiffness"].values, ref["stiffness"].values, atol=atol)
        assert got.attrs["scene"] == "s"
        assert got.attrs["ks_kn"] == it.ks_kn
        assert got.attrs[jobs.KEY_ATTR] == f"{it.key}:{jobs.packing_digest(packing)}"
        assert ("cell_stress" in got) == it.fields
        if it.method == "sc":
            assert int(got["warm_start"]) == int(it.ks_kn != KS[0])
        if it.method == "discrete" and not it.fields and str(got["solver"].values) == "pardiso":
            # one symbolic analysis across the Ks/Kn of the sweep (PARDISO's; SuperLU, which
            # small systems get, has none to keep)
            assert int(got["analysis_reused"]) == int(it.ks_kn != KS[0])


def test_rerun_reuses_matching_job_files_only(packing, tmp_path):
    its = items(tmp_path, methods=["uniform", "sc"])
    batch(packing, its)
    stamps = {it.path: Path(it.path).stat().st_mtime_ns for it in its}
    again = batch(packing, its)
    assert len(again.reused) == len(its)
    assert not again.computed
    # a new Ks/Kn value and a changed key: only those are computed
    new = items(tmp_path, methods=["uniform", "sc"], ks=[0.5])
    changed = [its[0].__class__(**{**its[0].__dict__, "key": "other"})]
    report = batch(packing, its[1:] + changed + new)
    assert sorted((it.ks_kn, it.method) for it in report.computed) == sorted(
        [(its[0].ks_kn, its[0].method)] + [(it.ks_kn, it.method) for it in new]
    )
    for it in its[1:]:
        assert Path(it.path).stat().st_mtime_ns == stamps[it.path]


def test_another_packing_under_the_same_key_is_recomputed(packing, tmp_path):
    its = items(tmp_path, methods=["uniform"], ks=[0.1])
    batch(packing, its)
    other = sources.make_packing({"preset": "A", "overrides": {"n": 72}}, 4)
    report = jobs.run_batch(other, scene="s", seed=3, items=its, **LAW)
    assert report.computed == its
    got = io.read_result(its[0].path)
    assert got.attrs[jobs.KEY_ATTR] == f"{its[0].key}:{jobs.packing_digest(other)}"


def test_truncated_job_file_and_stale_temporary_are_replaced(packing, tmp_path):
    its = items(tmp_path, methods=["uniform"], ks=[0.1])
    target = Path(its[0].path)
    target.parent.mkdir(parents=True)
    target.write_bytes(b"CDF\x01 truncated")
    stale = target.parent / f".{target.name}.abc123.tmp"
    stale.write_bytes(b"partial")
    report = batch(packing, its)
    assert report.computed == its
    assert io.read_result(target).attrs[jobs.KEY_ATTR].startswith(its[0].key + ":")
    assert not stale.exists()


def test_failures_name_the_grid_point_and_the_rest_is_written(packing, tmp_path):
    its = items(tmp_path, methods=["uniform", "sc"], ks=[0.1, 1.0])
    lines = []
    with pytest.raises(jobs.BatchError) as info:
        batch(packing, its, options={"sc": {"max_iter": 1}}, progress=lines.append)
    msg = str(info.value)
    for k in (0.1, 1.0):
        assert f"scene s, seed 3, Ks/Kn {k:g}, method sc: ConvergenceError" in msg
    assert all(isinstance(e, ConvergenceError) for _, e in info.value.failures)
    for it in its:
        assert Path(it.path).is_file() == (it.method == "uniform")
    assert sum(line.startswith("FAILED") for line in lines) == 2


def test_repeated_grid_points_are_refused(packing, tmp_path):
    its = items(tmp_path, methods=["uniform"], ks=[0.1])
    with pytest.raises(ValueError, match=r"repeated \(ks_kn, method\)"):
        batch(packing, its + its)


def test_estimates_only_batch_never_imports_the_solver(tmp_path):
    """uniform and local: no factorisation, not even the sparse solver's import."""
    code = f"""
import sys
from pathlib import Path
from granmod.study import jobs, sources
p = sources.make_packing({{"preset": "A", "overrides": {{"n": 72}}}}, 1)
its = [jobs.BatchItem(k, m, False, {str(tmp_path)!r} + f"/{{k}}{{m}}.nc", "k")
       for k in (0.1, 1.0) for m in ("uniform", "local")]
r = jobs.run_batch(p, scene="s", seed=1, kn=1.0, stiffness_unit="N/m", items=its)
assert len(r.computed) == 4
print(sorted(m for m in sys.modules if m in ("granmod.solvers", "granmod.calculators.discrete")))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_warm_start_extrapolates_the_last_two():
    a, b = np.eye(2), 3 * np.eye(2)
    assert jobs.warm_start([], 0.1) is None
    np.testing.assert_array_equal(jobs.warm_start([(0.1, a)], 0.2), a)
    np.testing.assert_allclose(jobs.warm_start([(0.1, a), (0.2, b)], 0.3), 5 * np.eye(2))


# ----------------------------------------------------------------- Hertz-Mindlin scenes
PRESSED = {"pressure": {"sizes": "uniform:0.4,0.6,40", "pressure": 0.02, "young": 1e3,
                        "poisson": 0.2, "dim": 2}}  # fmt: skip
HERTZ = {"law": "hertz-mindlin", "young": 1e3, "poisson": 0.2, "stiffness_unit": "MPa"}


def test_hertz_scene_batch_equals_compute_moduli(tmp_path):
    """A Hertz-Mindlin batch solves every method with the law of the scene (per-contact Kn,
    Ks from the overlaps; the discrete prestress option passed on), one file per method."""
    from granmod.calculators import compute_moduli

    pressed = sources.make_packing(PRESSED, 1)
    assert pressed.attrs["contact_law"] == "hertz-mindlin"
    ks = 2 * (1 - 0.2) / (2 - 0.2)
    methods = ["discrete", "uniform", "sc", "krylov"]
    its = items(tmp_path, methods=methods, ks=[ks], field_ks=None)
    opts = {"discrete": {"prestress": True}}
    report = batch(pressed, its, law=HERTZ, options=opts)
    assert len(report.computed) == len(methods)
    for it in its:
        got = io.read_result(it.path)
        ref = compute_moduli(pressed, it.method, fields=False, **HERTZ, **opts.get(it.method, {}))
        np.testing.assert_allclose(
            got["stiffness"].values, ref["stiffness"].values, rtol=1e-8,
            atol=1e-8 * np.abs(ref["stiffness"].values).max(),
        )  # fmt: skip
        assert got.attrs["contact_law"] == "hertz-mindlin"
    off = compute_moduli(pressed, "discrete", fields=False, **HERTZ)
    got = io.read_result(its[0].path)
    assert float(got["bulk_modulus"]) < float(off["bulk_modulus"])  # prestress was on


# ------------------------------------------------- one solves file per packing (SolveStore)
def store_batch(packing, its, path, **kw):
    store = jobs.SolveStore(path)
    report = batch(packing, its, store=store, **kw)
    store.write(its, jobs.packing_digest(packing), packing_key="pk")
    return report


def test_solves_file_holds_the_job_files_datasets(packing, tmp_path):
    """The store keeps what the job files hold: same variables, dtypes, values, attributes."""
    import xarray as xr

    its = items(tmp_path / "files", field_ks=None)
    batch(packing, its)
    path = tmp_path / "solves.json"
    report = store_batch(packing, its, path)
    assert len(report.computed) == len(its)
    assert not any(Path(it.path).exists() for it in items(tmp_path / "none", field_ks=None))
    records = jobs.read_solves(path)
    assert [(r.attrs["ks_kn"], r.attrs["method"]) for r in records] == [
        (it.ks_kn, it.method) for it in its
    ]
    timing = [n for n in records[0].data_vars if n == "wall_time" or n.startswith("time_")]
    for it, rec in zip(its, records, strict=True):
        got = rec.to_dataset()
        ref = io.read_result(it.path)
        ref.attrs.pop("granmod_file")
        drop = [n for n in ref.data_vars if n == "wall_time" or n.startswith("time_")]
        assert list(got.variables) == list(ref.variables)
        for name, var in ref.variables.items():
            assert got[name].dtype == var.dtype, name
        xr.testing.assert_allclose(got.drop_vars(drop), ref.drop_vars(drop), rtol=1e-8)
        assert got.attrs.keys() == ref.attrs.keys()
        assert rec["stiffness"].shape == ref["stiffness"].shape
    assert timing


def test_solves_file_reuses_by_key_and_computes_only_what_is_new(packing, tmp_path):
    path = tmp_path / "solves.json"
    its = items(tmp_path, methods=["uniform", "sc"], field_ks=None)
    store_batch(packing, its, path)
    again = store_batch(packing, its, path)
    assert len(again.reused) == len(its)
    assert not again.computed
    assert jobs.SolveStore(path).packing_key == "pk"
    new = items(tmp_path, methods=["uniform", "sc"], ks=[0.5], field_ks=None)
    report = store_batch(packing, its + new, path)
    assert report.computed == new
    assert len(report.reused) == len(its)
    assert len(jobs.read_solves(path)) == len(its) + len(new)
    # another packing under the same keys: recomputed
    other = sources.make_packing({"preset": "A", "overrides": {"n": 72}}, 4)
    store = jobs.SolveStore(path)
    assert jobs.run_batch(other, scene="s", seed=3, items=new, store=store, **LAW).computed == new
    # a dropped grid value leaves the file with the batch's solves only
    store_batch(packing, new, path)
    assert len(jobs.read_solves(path)) == len(new)


def test_unreadable_solves_file_is_recomputed_and_named_by_read_solves(packing, tmp_path):
    from granmod.errors import ReadError

    path = tmp_path / "solves.json"
    path.write_text('{"granmod_file": "solves", "solves": [')  # a truncated write
    its = items(tmp_path, methods=["uniform"], ks=[0.1], field_ks=None)
    assert store_batch(packing, its, path).computed == its
    path.write_text('{"granmod_file": "result"}')
    with pytest.raises(ReadError, match="not a granmod solves file"):
        jobs.read_solves(path)


def test_combine_of_records_equals_combine_of_datasets(packing, tmp_path):
    import xarray as xr

    from granmod.study import dataset

    its = items(tmp_path, field_ks=None)
    path = tmp_path / "solves.json"
    store_batch(packing, its, path)
    records = jobs.read_solves(path)
    a = dataset.combine(records, study="t")
    b = dataset.combine([r.to_dataset() for r in records], study="t")
    xr.testing.assert_identical(a, b)


# ------------------------------------------------------- a batch restarted mid-way
def restarted(packing, its, done, path=None):
    """Run ``its[:done]`` (an interrupted batch), then the whole batch again."""
    if path is None:
        batch(packing, its[:done])
        return batch(packing, its)
    store_batch(packing, its[:done], path)
    return store_batch(packing, its, path)


@pytest.mark.parametrize("store", [False, True], ids=["job files", "solves file"])
def test_restarted_batch_gives_the_uninterrupted_results_to_the_bit(packing, tmp_path, store):
    """The self-consistent chain runs through the solves reused from before the interruption:
    each solve after them starts where it would have in one go (the same iterations, warm
    start and result), where a cold start agreed only to the tolerance."""
    import xarray as xr

    def results(tag):
        its = items(tmp_path / tag, methods=["sc", "uniform"], ks=[0.01, 0.05, 0.2, 1.0])
        path = tmp_path / f"{tag}.json" if store else None
        report = restarted(packing, its, 3, path) if tag == "restart" else None
        if report is None:
            store_batch(packing, its, path) if store else batch(packing, its)
        if store:
            return [r.to_dataset() for r in jobs.read_solves(path)], report
        return [io.read_result(it.path) for it in its], report

    ref, _ = results("once")
    got, report = results("restart")
    assert [(it.ks_kn, it.method) for it in report.reused] == [(0.01, "sc"), (0.01, "uniform"),
                                                               (0.05, "sc")]  # fmt: skip
    for a, b in zip(got, ref, strict=True):
        timing = [n for n in a.data_vars if n == "wall_time" or n.startswith("time_")]
        a, b = a.drop_vars(timing), b.drop_vars(timing)
        for ds in (a, b):
            for k in ("granmod_key", "granmod_file", "created"):
                ds.attrs.pop(k, None)
        xr.testing.assert_identical(a, b)


def test_solves_store_removes_a_killed_writes_temporary(packing, tmp_path):
    path = tmp_path / "solves.json"
    its = items(tmp_path, methods=["uniform"], ks=[0.1], field_ks=None)
    store_batch(packing, its, path)
    stale = tmp_path / ".solves.json.k1ll3d.tmp"
    stale.write_text('{"granmod_file": "solves", "sol')  # SIGKILL mid-write
    assert store_batch(packing, its, path).reused == its
    assert not stale.exists()
    assert len(jobs.read_solves(path)) == 1


def test_job_file_read_as_a_record_is_its_dataset(packing, tmp_path):
    """The aggregate's reader (netCDF4 directly): what read_result gives, attribute types
    and variable order included, and the same combined study dataset."""
    import xarray as xr

    from granmod.errors import ReadError
    from granmod.study import dataset

    its = items(tmp_path)  # fields at Ks/Kn 0.2
    batch(packing, its)
    records = [jobs.read_job_record(it.path) for it in its]
    datasets = [io.read_result(it.path) for it in its]
    for rec, ds in zip(records, datasets, strict=True):
        assert isinstance(rec, jobs.ResultRecord)
        assert list(rec.data_vars) == list(ds.data_vars)
        for name, var in ds.variables.items():
            assert rec[name].values.dtype == var.dtype, name
            assert {k: type(v) for k, v in rec[name].attrs.items()} == {
                k: type(v) for k, v in var.attrs.items()
            }, name
        assert {k: type(v) for k, v in rec.attrs.items()} == {
            k: type(v) for k, v in ds.attrs.items()
        }
        xr.testing.assert_identical(rec.to_dataset(), ds)
    for it, ds in zip(its, datasets, strict=True):
        xr.testing.assert_identical(jobs.read_job_dataset(it.path), ds)
    a = dataset.combine(records, study="t")
    xr.testing.assert_identical(a, dataset.combine(datasets, study="t"))
    bad = tmp_path / "bad.nc"
    bad.write_bytes(b"CDF\x01 truncated")
    with pytest.raises(ReadError, match="not a readable netCDF file"):
        jobs.read_job_record(bad)
    io.write_packing(packing, tmp_path / "p.nc")
    with pytest.raises(ReadError, match="not a granmod result file"):
        jobs.read_job_record(tmp_path / "p.nc")
