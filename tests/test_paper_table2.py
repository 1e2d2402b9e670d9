"""Both boundaries of the discrete solve in a study, and Table 2 against the paper's values.

The ``discrete-displacement`` variant (the discrete solve with the paper's displacement
boundary, eqn 10) runs beside ``discrete`` (periodic) on real packings of preset A's mixture
(72 particles, so that the solves are cheap); the study dataset carries each solve's
boundary, Table 2 the paper's printed values, and the comparison says per coefficient which
boundary is closer to the paper.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import yaml

from granmod import study as gs
from granmod.calculators import compute_moduli
from granmod.errors import ParameterError
from granmod.study import jobs, sources
from granmod.study.paper import PAPER_METHODS, PAPER_TABLE2
from workflow_fixtures import ROOT

METHODS = ["discrete", "discrete-displacement", "uniform", "local", "sc"]
KS = [0.01, 0.1]
SEEDS = (1, 2)
LAW = {"kn": 1750.0, "stiffness_unit": "kN/m"}
#: the scene of the paper's set-up (preset A unchanged, load 'paper'); the packings below are
#: preset A's mixture at N = 72 for speed: the plumbing, not the numbers, is under test
PAPER_SCENES = {"A": {"packing": {"preset": "A"}, "load": "paper"}}


@pytest.fixture(scope="module")
def packings():
    return {s: sources.make_packing({"preset": "A", "overrides": {"n": 72}}, s) for s in SEEDS}


@pytest.fixture(scope="module")
def results(packings):
    return [
        gs.run_job(p, scene="A", seed=s, ks_kn=k, method=m, fields=k == 0.1, **LAW)
        for s, p in packings.items()
        for k in KS
        for m in METHODS
    ]


def combined(results, packings, scenes=PAPER_SCENES):
    return gs.combine(
        results, packings={("A", s): p for s, p in packings.items()}, scenes=scenes, study="t"
    )


@pytest.fixture(scope="module")
def ds(results, packings):
    return combined(results, packings)


# ------------------------------------------------------------------ the variant
def test_variant_is_the_discrete_solve_with_the_displacement_boundary(packings):
    p = packings[1]
    got = gs.run_job(
        p, scene="A", seed=1, ks_kn=0.1, method="discrete-displacement", fields=False, **LAW
    )
    ref = compute_moduli(p, "discrete", ks_kn=0.1, fields=False, boundary="displacement", **LAW)
    np.testing.assert_array_equal(got["stiffness"].values, ref["stiffness"].values)
    assert got.attrs["method"] == "discrete-displacement"
    assert got.attrs["calculator"] == "discrete"
    assert got.attrs["boundary"] == "displacement"
    assert int(got["n_boundary_particles"]) > 0
    periodic = gs.run_job(p, scene="A", seed=1, ks_kn=0.1, method="discrete", fields=False, **LAW)
    assert periodic.attrs["boundary"] == "periodic"
    assert "calculator" not in periodic.attrs
    assert not np.allclose(periodic["stiffness"].values, got["stiffness"].values)


def test_variant_options_merge_and_refuse_a_contradiction():
    assert gs.method_options("discrete-displacement", {"boundary_rotation": "affine"}) == {
        "boundary": "displacement",
        "boundary_rotation": "affine",
    }
    assert gs.method_options("sc", {"tol": 1e-9}) == {"tol": 1e-9}
    with pytest.raises(ParameterError, match=r"boundary: 'periodic' contradicts"):
        gs.method_options("discrete-displacement", {"boundary": "periodic"})


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"boundary": "periodic"}, r"options\.discrete-displacement: boundary: 'periodic'"),
        ({"boundary_rotation": "locked"}, r"options\.discrete-displacement: .*boundary_rotation"),
    ],
)
def test_check_study_names_a_bad_variant_option(options, message):
    study = {
        "scenes": {"A": {"packing": {"preset": "A"}}},
        "defaults": {"methods": ["discrete", "discrete-displacement"]},
        "grid": {"seeds": [1], "ks_kn": [0.1]},
    }
    gs.check_study("s", study)
    study["defaults"]["options"] = {"discrete-displacement": options}
    with pytest.raises(ParameterError, match=r"studies\.s\.scenes\.A\." + message):
        gs.check_study("s", study)


def test_batch_runs_the_variant_in_its_own_sweep(packings, tmp_path):
    p = packings[2]
    its = [
        jobs.BatchItem(k, m, k == 0.1, str(tmp_path / f"{k}-{m}.nc"), f"key-{k}-{m}")
        for k in (0.05, 0.1, 0.5)
        for m in ("discrete", "discrete-displacement")
    ]
    report = jobs.run_batch(p, scene="A", seed=2, items=its, **LAW)
    assert len(report.computed) == len(its)
    from granmod import io

    for it in its:
        got = io.read_result(it.path)
        assert got.attrs["method"] == it.method
        ref = gs.run_job(
            p, scene="A", seed=2, ks_kn=it.ks_kn, method=it.method, fields=False, **LAW
        )
        scale = np.abs(ref["stiffness"].values).max()
        np.testing.assert_allclose(
            got["stiffness"].values, ref["stiffness"].values, atol=1e-12 * scale
        )
    again = jobs.run_batch(p, scene="A", seed=2, items=its, **LAW)
    assert len(again.reused) == len(its)


# -------------------------------------------------------------- the study dataset
def test_dataset_carries_each_solves_boundary(ds, tmp_path):
    assert list(ds["method"].values) == METHODS
    assert ds["boundary"].dims == ("scene", "method")
    assert list(ds["boundary"].sel(scene="A").values) == ["periodic", "displacement", "", "", ""]
    assert ds["boundary"].attrs["units"] == "1"
    assert list(ds["preset"].values) == ["A"]
    path = gs.write_study(ds, tmp_path / "s.nc")
    import xarray as xr

    with xr.open_dataset(path) as back:
        assert list(back["boundary"].sel(scene="A").values) == list(ds["boundary"].values[0])


def test_displacement_boundary_is_stiffer_as_quadratic_forms(ds):
    def by(name, method):  # sel({...}): sel's own keyword `method` is the fill method
        return ds[name].sel({"method": method})

    per = by("stiffness_voigt", "discrete").values.reshape(-1, 3, 3)
    dis = by("stiffness_voigt", "discrete-displacement").values.reshape(-1, 3, 3)
    assert len(per) == len(SEEDS) * len(KS)
    for cp, cd in zip(per, dis, strict=True):
        gap = np.linalg.eigvalsh(0.5 * (cd - cp + (cd - cp).T))
        assert gap.min() >= -1e-10 * np.abs(cp).max()
    m = by("M_displacement", "discrete").values
    assert m.shape == (1, len(SEEDS), len(KS))
    assert np.all(m <= 1 + 1e-12)
    # M against either reference: estimate / disp = (estimate / periodic) / (disp / periodic)
    ratio = ds["modulus_ratio"] / by("modulus_ratio", "discrete-displacement")
    np.testing.assert_allclose(ds["modulus_ratio_displacement"].values, ratio.values, rtol=1e-12)


# ------------------------------------------------------------------------ Table 2
def test_table2_has_both_boundaries_and_the_papers_values(ds):
    table = gs.fourier_table(ds)
    assert set(table["method"]) == set(METHODS)
    for _, r in table.iterrows():
        paper = PAPER_METHODS.get(r["method"])
        for c in gs.FOURIER_COEFFICIENTS:
            if paper is None:
                assert np.isnan(r[f"{c}_paper"])
            else:
                assert r[f"{c}_paper"] == PAPER_TABLE2[(r["displacement"], paper)][c]
    bc = table.set_index(["displacement", "method"])["boundary"]
    assert bc[("normal", "discrete")] == "periodic"
    assert bc[("tangential", "discrete-displacement")] == "displacement"


@pytest.mark.parametrize(
    "scene",
    [
        {"packing": {"preset": "A", "overrides": {"n": 72}}, "load": "paper"},  # not Table 1's
        {"packing": {"preset": "B"}, "load": "paper"},
        {"packing": {"preset": "A"}, "load": "xx"},
    ],
)
def test_no_paper_values_outside_the_papers_setup(results, packings, scene):
    ds = combined(results, packings, scenes={"A": scene})
    if scene["load"] != "paper":
        ds["fourier"].attrs["load"] = '{"A": "xx"}'
    table = gs.fourier_table(ds)
    assert table[[f"{c}_paper" for c in gs.FOURIER_COEFFICIENTS]].isna().all().all()
    assert gs.paper_comparison(ds).empty


def test_comparison_with_the_paper_per_coefficient(ds):
    comp = gs.paper_comparison(ds)
    assert len(comp) == 2 * len(gs.FOURIER_COEFFICIENTS)
    table = gs.fourier_table(ds).set_index(["displacement", "method"])
    f = ds["fourier"].sel(scene="A")
    for _, r in comp.iterrows():
        comp_name = r["displacement"]
        if r["coefficient"] == "C/C_uniform":
            c = f.sel(displacement=comp_name, coefficient="C")
            u = c.sel({"method": "uniform"})
            per = c.sel({"method": "discrete"}) / u
            dis = c.sel({"method": "discrete-displacement"}) / u
            assert per.shape == (len(SEEDS),)
            key = "C"
            assert r["paper"] == (
                PAPER_TABLE2[(comp_name, "computer simulation")]["C"]
                / PAPER_TABLE2[(comp_name, "uniform strain")]["C"]
            )
            np.testing.assert_allclose(r["periodic_mean"], float(per.mean()))
            np.testing.assert_allclose(r["displacement_mean"], float(dis.mean()))
        else:
            key = r["coefficient"]
            assert r["paper"] == PAPER_TABLE2[(comp_name, "computer simulation")][key]
            np.testing.assert_allclose(
                r["periodic_mean"], table.loc[(comp_name, "discrete"), key], rtol=1e-12
            )
            np.testing.assert_allclose(
                r["displacement_std"],
                table.loc[(comp_name, "discrete-displacement"), f"{key}_std"],
                rtol=1e-12,
            )
        np.testing.assert_allclose(
            r["difference"], r["displacement_mean"] - r["periodic_mean"], atol=1e-12
        )
        pe, de = abs(r["periodic_mean"] - r["paper"]), abs(r["displacement_mean"] - r["paper"])
        np.testing.assert_allclose([r["periodic_error"], r["displacement_error"]], [pe, de])
        if abs(pe - de) > 5e-4:
            assert r["closer"] == ("displacement" if de < pe else "periodic")
        assert r["resolved"] == (abs(r["difference"]) > 2 * r["difference_std"])
        assert r["n_seeds"] == len(SEEDS)


def test_table2_files_carry_the_paper_and_units(ds, tmp_path):
    table, comp = gs.fourier_table(ds), gs.paper_comparison(ds)
    gs.write_table(
        table,
        tmp_path / "t.csv",
        tmp_path / "t.md",
        comparison=comp,
        comparison_csv=tmp_path / "p.csv",
    )
    header = (tmp_path / "t.csv").read_text().splitlines()[0]
    assert "a2_paper (1)" in header
    assert "C_paper (x 10^-3 as printed, unit not stated)" in header
    back = pd.read_csv(tmp_path / "p.csv")
    assert {"paper (1)", "periodic_mean (1)", "displacement_mean (1)", "closer"} <= set(back)
    np.testing.assert_allclose(back["paper (1)"], comp["paper"])
    md = (tmp_path / "t.md").read_text()
    a2 = PAPER_TABLE2[("normal", "computer simulation")]["a2"]
    assert f"[paper {a2:g}]" in md
    assert md.count("\n- A normal ") + md.count("\n- A tangential ") == len(comp)
    assert gs.table_markdown(pd.read_csv(tmp_path / "t.csv")) == gs.table_markdown(table)


def test_report_shows_both_boundaries_against_the_paper(ds):
    text = gs.report_markdown(ds, table=gs.fourier_table(ds))
    assert "## Table 2 against the paper: periodic and displacement boundaries" in text
    assert "M_displacement" in text
    assert gs.METHOD_LABELS["discrete-displacement"] in text
    for coef in ("C/C_uniform", "a2", "b2", "a4", "b4"):
        assert f"- A tangential {coef}: " in text


# ------------------------------------------------------------------------ figures
def test_figures_show_both_boundaries_with_distinct_styles(ds, results, packings):
    from granmod import figures
    from granmod.styles import method_color, method_linestyle

    assert method_color("discrete-displacement") != method_color("discrete")
    assert method_linestyle("discrete-displacement") != method_linestyle("discrete")
    fig = figures.modulus_ratio_figure(ds, "A")
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    for m in ("uniform", "local", "sc"):
        assert f"{gs.METHOD_LABELS[m]}, against the displacement boundary" in labels
    assert "discrete: displacement / periodic boundary" in labels
    field = [r for r in results if r.attrs["ks_kn"] == 0.1]
    by_method = {}
    for r in field:
        by_method.setdefault(r.attrs["method"], []).append((packings[r.attrs["seed"]], r))
    fig6 = figures.relative_displacement_figure(by_method)
    lines = {ln.get_label(): ln for ln in fig6.axes[0].get_lines() if ln.get_label()[0] != "_"}
    dis = lines[f"{gs.METHOD_LABELS['discrete-displacement']} (eqn 75 fit)"]
    per = lines[f"{gs.METHOD_LABELS['discrete']} (eqn 75 fit)"]
    assert dis.get_linestyle() != per.get_linestyle()
    fig4 = figures.cell_field_figure({m: [r for _, r in v] for m, v in by_method.items()})
    titles = [ax.get_title(loc="left") for ax in fig4.axes]
    assert gs.METHOD_LABELS["discrete-displacement"] in titles
    assert all("(" in ax.get_xlabel() for ax in fig4.axes[-3:])


# ---------------------------------------------------------------- the default study
def test_default_study_runs_both_boundaries_on_packing_a():
    cfg = yaml.safe_load((ROOT / "config" / "config.yaml").read_text())
    study = cfg["studies"]["paper"]
    jobs_ = gs.solve_jobs(study)
    disp = [j for j in jobs_ if j.method == "discrete-displacement"]
    assert {j.scene for j in disp} == {"A"}
    assert {j.seed for j in disp} == set(study["grid"]["seeds"])
    assert {j.ks_kn for j in disp} == {float(k) for k in study["grid"]["ks_kn"]}
    fields = {(j.seed, j.ks_kn) for j in disp if j.fields}
    assert fields == {(s, study["field_ks_kn"]) for s in study["grid"]["seeds"]}
    periodic = {(j.scene, j.seed, j.ks_kn) for j in jobs_ if j.method == "discrete"}
    assert {(j.scene, j.seed, j.ks_kn) for j in disp} <= periodic
