"""Study grid, job datasets -> study dataset, M, eqn 75 coefficients, Table 2, report.

The job datasets here are built with granmod.results.build_result on regular lattices, with
the uniform-strain stiffness scaled per method (a stand-in of the calculators that keeps the
data structure exact), so the plumbing is tested without the solvers.
"""

from __future__ import annotations

import copy
import json
import re

import jsonschema
import numpy as np
import pytest
import xarray as xr
import yaml

from granmod import study as gs
from granmod.errors import ParameterError
from granmod.lattices import hexagonal
from workflow_fixtures import ROOT, SCALE, affine_result


@pytest.fixture(scope="module")
def packing():
    return hexagonal(3, 2, radius=0.05)


def study_cfg(**over):
    cfg = {
        "scenes": {"A": {"packing": {"preset": "A"}}, "B": {"packing": {"preset": "B"}}},
        "defaults": {"outputs": {"figures": True}},
        "grid": {"seeds": [1, 2], "ks_kn": [0.01, 0.1, 1.0]},
        "field_ks_kn": 0.1,
    }
    cfg.update(over)
    return cfg


# ------------------------------------------------------------------------ the grid
def test_solve_jobs_cover_the_grid_with_fields_only_at_the_field_ratio():
    jobs = gs.solve_jobs(study_cfg())
    assert len(jobs) == 2 * 2 * 3 * 4
    assert len({(j.scene, j.seed, j.ks_kn, j.method) for j in jobs}) == len(jobs)
    assert {j.ks_kn for j in jobs if j.fields} == {0.1}
    assert sum(j.fields for j in jobs) == 2 * 2 * 4


def test_scene_without_field_outputs_computes_moduli_only():
    cfg = study_cfg(defaults={"outputs": {"figures": False, "vtk": False}})
    assert not any(j.fields for j in gs.solve_jobs(cfg))


def test_uniform_only_scene_has_no_discrete_job():
    cfg = study_cfg(defaults={"methods": ["uniform"], "outputs": {"figures": False}})
    assert {j.method for j in gs.solve_jobs(cfg)} == {"uniform"}


def test_scene_settings_override_study_defaults_and_built_in_defaults():
    cfg = study_cfg(defaults={"law": {"kn": 10.0}})
    cfg["scenes"]["B"]["law"] = {"stiffness_unit": "N/m"}
    scenes = gs.expand_scenes(cfg)
    assert scenes["A"]["law"] == {"kn": 10.0, "stiffness_unit": "kN/m"}
    assert scenes["B"]["law"] == {"kn": 10.0, "stiffness_unit": "N/m"}
    assert scenes["A"]["methods"] == list(gs.METHOD_ORDER)


def test_vary_expands_every_combination_into_named_scenes():
    cfg = study_cfg(
        grid={"seeds": [1], "ks_kn": [0.1], "vary": {"coordination": [4.2, 4.6], "n": [50, 100]}}
    )
    scenes = gs.expand_scenes(cfg)
    assert len(scenes) == 2 * 2 * 2
    s = scenes["A_coordination4.2_n100"]
    assert s["packing"]["overrides"] == {"coordination": 4.2, "n": 100}
    assert s["vary"] == {"coordination": 4.2, "n": 100}


def test_vary_refuses_csv_packings():
    cfg = study_cfg(grid={"seeds": [1], "ks_kn": [0.1], "vary": {"n": [5]}})
    cfg["scenes"] = {"C": {"packing": {"csv": {"particles": "p.csv"}}}}
    with pytest.raises(ParameterError, match=r"scenes\.C\.packing"):
        gs.expand_scenes(cfg)


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"field_ks_kn": 0.3}, "studies.s.field_ks_kn"),
        ({"defaults": {"methods": ["discrete", "fem"]}}, "studies.s.scenes.A.methods"),
        ({"defaults": {"methods": ["uniform"], "outputs": {"figures": True}}}, "outputs.figures"),
        ({"grid": {"seeds": [1, 1], "ks_kn": [0.1]}, "field_ks_kn": None}, "studies.s.grid.seeds"),
        (
            {"defaults": {"options": {"sc": {}}, "methods": ["discrete"]}},
            "studies.s.scenes.A.options",
        ),
        # typos and impossible values inside the packing source and the law
        ({"scenes": {"A": {"packing": {"preset": "C"}}}}, "studies.s.scenes.A.packing.preset"),
        (
            {"scenes": {"A": {"packing": {"preset": "A", "overrides": {"coordnation": 4}}}}},
            "studies.s.scenes.A.packing.overrides.coordnation",
        ),
        (
            {
                "scenes": {
                    "G": {
                        "packing": {
                            "generator": {
                                "sizes": "0.1:50",
                                "void_ratio": 0.2,
                                "coordination": 4,
                                "dmi": 3,
                            }
                        }
                    }
                }
            },
            "studies.s.scenes.G.packing.generator.dmi",
        ),
        (
            {
                "scenes": {
                    "G": {
                        "packing": {
                            "generator": {
                                "sizes": "uniform:0.1",
                                "void_ratio": 0.2,
                                "coordination": 4,
                            }
                        }
                    }
                }
            },
            "studies.s.scenes.G.packing.generator.sizes",
        ),
        ({"defaults": {"law": {"kn": float("inf")}}}, "studies.s.scenes.A.law.kn"),
        (
            {
                "defaults": {
                    "methods": ["discrete", "local"],
                    "options": {"local": {"relax_rotation": "maybe"}},
                }
            },
            "studies.s.scenes.A.options.local: option relax_rotation='maybe'",
        ),
    ],
)
def test_check_study_names_the_key(change, key):
    with pytest.raises(ParameterError, match=key.replace(".", r"\.")):
        gs.check_study("s", study_cfg(**change))


def test_format_value_round_trips_floats():
    for x in (0.01, 0.1, 1.0, 1e-5, 0.123456789):
        assert float(gs.format_value(x)) == x
    assert gs.format_value("0.1:60, 0.2:84") == "0.1-60-0.2-84"


# ------------------------------------------------------------------------ one job
def test_run_job_records_the_grid_keys(monkeypatch, packing):
    import granmod.calculators as calc

    seen = {}

    def fake_compute(p, method, **kw):
        seen.update(kw, method=method)
        return affine_result(p, method, kw["ks_kn"], fields=kw["fields"])

    monkeypatch.setattr(calc, "compute_moduli", fake_compute)
    ds = gs.run_job(
        packing,
        scene="A",
        seed=3,
        ks_kn=0.1,
        method="uniform",
        kn=1750.0,
        stiffness_unit="kN/m",
        fields=False,
        options={},
    )
    assert seen == {
        "method": "uniform",
        "kn": 1750.0,
        "ks_kn": 0.1,
        "stiffness_unit": "kN/m",
        "fields": False,
    }
    assert (ds.attrs["scene"], ds.attrs["seed"], ds.attrs["ks_kn"]) == ("A", 3, 0.1)
    assert ds.attrs["packing_coordination"] == pytest.approx(packing.coordination)


# ---------------------------------------------------------------- eqn 75 coefficients
# -------------------------------------------------------------- the study dataset
@pytest.fixture(scope="module")
def jobs(packing):
    out = []
    for scene in ("A", "B"):
        for seed in (1, 2):
            for ks in (0.01, 0.1, 1.0):
                for m in gs.METHOD_ORDER:
                    ds = affine_result(packing, m, ks, fields=ks == 0.1)
                    ds.attrs.update(scene=scene, seed=seed)
                    out.append(ds)
    return out


@pytest.fixture(scope="module")
def combined(jobs, packing):
    packings = {(s, k): packing for s in ("A", "B") for k in (1, 2)}
    return gs.combine(jobs, packings=packings, study="t", config={"studies": {"t": study_cfg()}})


def test_study_dataset_dims_and_metadata(combined):
    ds = combined
    assert ds["stiffness_voigt"].dims == ("scene", "seed", "ks_kn", "method", "voigt_i", "voigt_j")
    assert dict(ds.sizes)["method"] == 4
    assert list(ds["method"].values) == list(gs.METHOD_ORDER)
    for name, var in ds.variables.items():
        assert "units" in var.attrs, name
        assert "long_name" in var.attrs, name
    assert json.loads(ds.attrs["config"])["studies"]["t"]["field_ks_kn"] == 0.1
    assert json.loads(ds.attrs["seeds"]) == [1, 2]
    assert ds.attrs["granmod_version"]
    assert ds.attrs["git_commit"]


def test_modulus_ratio_is_estimate_over_discrete(combined):
    ds = combined
    M = ds["modulus_ratio"]
    np.testing.assert_allclose(M.sel({"method": "discrete"}), 1.0)
    for m in ("uniform", "local", "sc"):
        np.testing.assert_allclose(M.sel({"method": m}), SCALE[m] / SCALE["discrete"], rtol=1e-12)
    ratio = ds["c2222"].sel({"method": "sc"}) / ds["c2222"].sel({"method": "discrete"})
    np.testing.assert_allclose(ds["M"].sel({"method": "sc"}), ratio)


def test_diagnostics_union_with_nan_where_absent(combined):
    it = combined["iterations"]
    assert np.all(it.sel({"method": "sc"}) == 7)
    assert np.all(np.isnan(it.sel({"method": "discrete"})))
    assert combined["wall_time"].attrs["role"] == "timing"
    assert combined["time_solve"].attrs["role"] == "timing"
    assert combined["time_solve"].attrs["units"] == "s"
    solver = combined["solver"]
    assert set(solver.sel({"method": "discrete"}).values.ravel()) == {"pardiso"}
    assert set(solver.sel({"method": "sc"}).values.ravel()) == {""}


def test_varied_packing_parameters_become_scene_coordinates(jobs):
    scenes = {
        "A": {"vary": {"coordination": 4.2, "sizes": "0.1:5"}},
        "B": {"vary": {"coordination": 4.6}},
    }
    ds = gs.combine(jobs, scenes=scenes)
    np.testing.assert_allclose(ds["vary_coordination"], [4.2, 4.6])
    assert list(ds["vary_sizes"].values) == ["0.1:5", ""]
    assert ds["vary_coordination"].dims == ("scene",)


def test_missing_grid_point_is_nan(jobs, packing):
    ds = gs.combine(jobs[1:])
    assert np.isnan(ds["c2222"].isel(scene=0, seed=0, ks_kn=0, method=0))
    assert np.isfinite(ds["c2222"].isel(scene=0, seed=0, ks_kn=0, method=1))


def test_repeated_grid_point_is_refused(jobs):
    with pytest.raises(ParameterError, match="repeated"):
        gs.combine([jobs[0], jobs[0]])


def test_fourier_only_at_the_field_ratio(combined):
    f = combined["fourier"]
    assert f.attrs["ks_kn"] == 0.1
    assert f.dims == ("scene", "seed", "method", "displacement", "coefficient")
    # the stand-in delta scales with the method factor: C does, the shape does not
    C = f.sel(displacement="normal", coefficient="C")
    np.testing.assert_allclose(
        C.sel({"method": "uniform"}) / C.sel({"method": "discrete"}), 1 / 0.7
    )
    np.testing.assert_allclose(f.sel(coefficient="a2").std("method"), 0.0, atol=1e-12)


def test_fourier_variable_holds_the_analysis_coefficients(combined, jobs, packing):
    from granmod.analysis import fourier_coefficients

    job = next(
        j
        for j in jobs
        if (j.attrs["scene"], j.attrs["seed"], j.attrs["method"]) == ("B", 2, "local")
        and "normal_displacement" in j
    )
    f = combined["fourier"].sel({"scene": "B", "seed": 2, "method": "local"})
    for comp, quantity in gs.DISPLACEMENT_QUANTITIES.items():
        expected = fourier_coefficients(job, packing, quantity)
        got = f.sel(displacement=comp)
        np.testing.assert_allclose(
            [float(got.sel(coefficient=c)) for c in expected], list(expected.values())
        )


def test_uniform_strain_on_a_hexagonal_lattice_gives_the_isotropic_a2(combined, packing):
    # eps_yy on branch vectors at 0, 60, 120 degrees: delta_n = l eps sin^2(theta), so
    # C = mean(delta_n) = l eps / 2 and a2 = -1, b2 = 0 exactly (eqn 75)
    f = combined["fourier"].sel({"scene": "A", "seed": 1, "method": "uniform"})
    normal = f.sel(displacement="normal")
    l = float(packing.distances[0])
    assert float(normal.sel(coefficient="C")) == pytest.approx(l * 1e-4 / 2, rel=1e-12)
    assert float(normal.sel(coefficient="a2")) == pytest.approx(-1.0, abs=1e-12)
    assert float(normal.sel(coefficient="b2")) == pytest.approx(0.0, abs=1e-12)


def test_write_study_round_trips_and_leaves_no_temporary(combined, tmp_path):
    p = gs.write_study(combined, tmp_path / "study.nc")
    assert [q.name for q in tmp_path.iterdir()] == ["study.nc"]
    with xr.open_dataset(p) as back:
        xr.testing.assert_identical(
            gs.deterministic_part(back.load()), gs.deterministic_part(combined)
        )


def test_combine_is_deterministic_up_to_timing(jobs, packing):
    packings = {(s, k): packing for s in ("A", "B") for k in (1, 2)}
    a = gs.combine(jobs, packings=packings)
    timed = []
    for ds in jobs:
        ds = ds.copy()
        ds["wall_time"] = ds["wall_time"] * 3.0
        if "time_solve" in ds:
            ds["time_solve"] = ds["time_solve"] + 1.0
        timed.append(ds)
    b = gs.combine(timed, packings=packings)
    xr.testing.assert_identical(gs.deterministic_part(a), gs.deterministic_part(b))
    assert not a["wall_time"].equals(b["wall_time"])
    assert "time_solve" not in gs.deterministic_part(a)


# ----------------------------------------------------------------- Table 2 and report
def test_fourier_table_means_over_seeds(combined):
    table = gs.fourier_table(combined)
    assert len(table) == 2 * 2 * 4
    row = table[
        (table.scene == "A") & (table.displacement == "normal") & (table.method == "sc")
    ].iloc[0]
    expected = (
        combined["fourier"]
        .sel({"scene": "A", "displacement": "normal", "method": "sc"})
        .mean("seed")
    )
    np.testing.assert_allclose([row[c] for c in gs.FOURIER_COEFFICIENTS], expected.values)
    assert row["n_seeds"] == 2


def test_table_markdown_and_csv(combined, tmp_path):
    table = gs.fourier_table(combined)
    gs.write_table(table, tmp_path / "t.csv", tmp_path / "t.md")
    md = (tmp_path / "t.md").read_text()
    assert md.count("\n| A |") + md.count("\n| B |") == len(table)
    assert "self-consistent" in md
    import pandas as pd

    back = pd.read_csv(tmp_path / "t.csv")
    np.testing.assert_allclose(back["a2 (1)"], table["a2"], rtol=1e-5)


def test_report_ties_outputs_together(combined):
    text = gs.report_markdown(
        combined,
        table=gs.fourier_table(combined),
        figures={"Figs 2–3": ["figures/modulus_ratio_A.png"]},
        vtk={"A": "vtk/A"},
    )
    assert "![Figs 2–3](figures/modulus_ratio_A.png)" in text
    assert "[`vtk/A`](vtk/A)" in text
    assert "study.nc" in text
    assert f"{1 / 0.7:.3f}" in text  # M of the uniform-strain estimate


def test_report_cost_gives_the_solver_startup_apart_from_the_factorisation(combined):
    from granmod.study.report import cost_text

    ds = combined.copy()
    disc = {"method": "discrete"}
    n = int(ds["wall_time"].sel(disc).size)
    fact = xr.full_like(ds["wall_time"], np.nan)
    fact.loc[disc] = 0.25
    startup = xr.full_like(ds["wall_time"], np.nan)
    startup.loc[disc] = 0.0
    startup.loc[{**disc, "scene": "A", "seed": 1, "ks_kn": ds["ks_kn"].values[0]}] = 1.5
    ds["time_factorisation"], ds["time_solver_startup"] = fact, startup
    text = cost_text(ds)
    discrete = text.split("discrete ")[1].split("), ")[0]
    assert f"factorisation {0.25 * n:.2f} s" in discrete  # the factorisations only
    assert "solver library start-up 1.50 s (once per process, not factorisation)" in discrete
    for m in ("uniform", "local", "sc"):  # no factorisation, nothing said of it
        part = text.split(f"{m} ")[1].split(",")[0]
        assert "factorisation" not in part
    assert cost_text(ds) in gs.report_markdown(ds)
    ds["time_solver_startup"] = startup.where(startup == 0)  # SuperLU only: nothing paid
    assert "start-up" not in cost_text(ds)
    assert f"factorisation {0.25 * n:.2f} s" in cost_text(ds)


def _config():
    return yaml.safe_load((ROOT / "config" / "config.yaml").read_text())


def test_default_config_is_valid():
    schema = yaml.safe_load((ROOT / "config" / "schema.yaml").read_text())
    jsonschema.validate(_config(), schema, cls=jsonschema.Draft202012Validator)
    for name, st in _config()["studies"].items():
        gs.check_study(name, st)


@pytest.mark.parametrize(
    ("source", "n"),
    [
        ({"preset": "A"}, 144),
        ({"preset": "b"}, 576),
        ({"preset": "A", "overrides": {"n": 500}}, 500),
        ({"generator": {"sizes": "uniform:0.4,0.6,300"}}, 300),
        ({"generator": {"sizes": "lognormal:0.5,0.2,250"}}, 250),
        ({"generator": {"sizes": "0.1:20,0.2:30"}}, 50),
    ],
)
def test_estimated_particles_uses_the_library_parser(source, n):
    assert gs.estimated_particles(source) == n


def test_resize_distribution_keeps_the_mixture_proportions():
    from granmod import generate as gen

    sizes = gen.PRESETS["A"]["sizes"]  # 60 x 0.105 + 84 x 0.21
    half = gs.resize_distribution(sizes, 72)
    assert half.counts == (30, 42)
    assert half.radii == sizes.radii
    odd = gs.resize_distribution(sizes, 101)
    assert sum(odd.counts) == 101
    np.testing.assert_allclose(
        np.array(odd.counts) / 101, np.array(sizes.counts) / 144, atol=1 / 101
    )
    uni = gs.resize_distribution(gen.parse_radii("uniform:0.1,0.2,50"), 500)
    assert uni.as_dict() == {"kind": "uniform", "low": 0.1, "high": 0.2, "n": 500}


def test_source_fingerprint_names_the_package_source():
    fp = gs.source_fingerprint()
    assert re.fullmatch(r"[0-9a-f]{16}", fp)
    assert gs.provenance(study="s", config={}, seeds=[1])["granmod_source_sha256"] == fp


def test_table2_csv_columns_carry_units(tmp_path):
    import pandas as pd

    row = {"scene": "A", "displacement": "normal", "method": "discrete", "n_seeds": 1}
    row |= {c: 0.5 for c in gs.FOURIER_COEFFICIENTS}
    row |= {f"{c}_std": 0.0 for c in gs.FOURIER_COEFFICIENTS}
    gs.write_table(pd.DataFrame([row]), tmp_path / "t.csv", tmp_path / "t.md", length_unit="mm")
    header = (tmp_path / "t.csv").read_text().splitlines()[0].split(",")
    assert "C (mm)" in header
    assert "C_std (mm)" in header
    assert "a2 (1)" in header
    assert "b4_std (1)" in header


def test_table_markdown_reads_back_the_csv_with_its_units(combined, tmp_path):
    """The report reads Table 2 from its CSV, whose columns carry units ("C (mm)")."""
    table = gs.fourier_table(combined)
    gs.write_table(table, tmp_path / "t.csv", tmp_path / "t.md")
    import pandas as pd

    again = pd.read_csv(tmp_path / "t.csv")
    assert "C" not in again.columns
    assert gs.table_markdown(again) == gs.table_markdown(table)


SIZES40 = "uniform:0.4,0.6,40"


def test_hertz_scenes_with_pressure_packings_are_solved_at_their_own_ks_kn():
    """A Hertz-Mindlin scene takes the grains' material into its pressure packing, varies
    the pressure as a packing parameter, and is solved at Ks/Kn = 2(1-nu)/(2-nu) only."""
    study = {
        "scenes": {
            "hm": {
                "packing": {"pressure": {"sizes": SIZES40, "pressure": 0.01, "dim": 2}},
                "law": {"type": "hertz-mindlin", "young": 1e3, "poisson": 0.25},
                "methods": ["discrete", "uniform"],
                "outputs": {"figures": False},
            }
        },
        "grid": {"seeds": [1, 2], "ks_kn": [0.1, 1.0], "vary": {"pressure": [0.01, 0.1]}},
    }
    gs.check_study("s", study)
    scenes = gs.expand_scenes(study)
    assert sorted(scenes) == ["hm_pressure0.01", "hm_pressure0.1"]
    src = scenes["hm_pressure0.1"]["packing"]["pressure"]
    assert src["pressure"] == 0.1
    assert (src["young"], src["poisson"]) == (1e3, 0.25)
    jobs = gs.solve_jobs(study)
    assert {j.ks_kn for j in jobs} == {2 * 0.75 / 1.75}
    assert len(jobs) == 2 * 2 * 2  # scenes x seeds x methods
    bad = copy.deepcopy(study)
    bad["scenes"]["hm"]["law"] = {"type": "hertz-mindlin", "young": 1e3}
    msg = r"scenes\.hm_pressure0\.01\.law: type hertz-mindlin needs poisson"
    with pytest.raises(ParameterError, match=msg):
        gs.check_study("s", bad)
    bad = copy.deepcopy(study)
    bad["scenes"]["hm"]["packing"]["pressure"]["pressur"] = 1.0
    with pytest.raises(ParameterError, match=r"packing.pressure: unknown key\(s\) \['pressur'\]"):
        gs.check_study("s", bad)
