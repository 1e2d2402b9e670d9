"""The trade study at tiny N: structure, outputs, and the orderings that are guaranteed."""

from __future__ import annotations

import math

import numpy as np
import pytest
import xarray as xr

from granmod import tradeoff as T

METHODS = ("uniform", "local", "cluster0", "cluster1", "sc")


@pytest.fixture(scope="module")
def study():
    return T.run_study(
        {2: [40, 120], 3: [40]},
        (0.01, 1.0),
        METHODS,
        max_n={"cluster1@3": 10},
        warmup=False,
        memory=False,
    )


def test_structure(study):
    assert dict(study.sizes) == {"dim": 2, "n_target": 2, "ks_kn": 2, "method_label": 6}
    assert list(study["method_label"].values) == ["discrete", *METHODS]
    assert np.isnan(study["peak_memory"]).all()  # memory=False
    for k in ("time", "peak_memory", *T.ERRORS):
        assert study[k].dims == ("dim", "n_target", "ks_kn", "method_label")
        assert "units" in study[k].attrs
        assert "long_name" in study[k].attrs
    assert study["time"].attrs["units"] == "s"
    assert study["peak_memory"].attrs["units"] == "MiB"
    # 3D was run at N = 60 only; cluster1 capped in 3D
    assert np.isnan(study["n_particles"].sel(dim=3, n_target=120))
    assert np.isnan(study["time"].sel(dim=3, method_label="cluster1")).all()
    assert np.isfinite(study["time"].sel(dim=2, method_label="cluster1")).all()
    assert study.attrs["failures"] == "[]"


def _ran(study):
    """Grid points where the reference ran; never empty (a check over none passes vacuously)."""
    ok = np.isfinite(study["time"].sel(method_label="discrete").values)
    assert ok.any()
    return ok


def test_discrete_error_is_zero(study):
    ok = _ran(study)
    for k in T.ERRORS:
        v = study[k].sel(method_label="discrete").values[ok]
        assert np.all(v == 0.0), k
    timed = np.isfinite(study["time"].values)
    assert timed.any()
    assert np.all(study["time"].values[timed] > 0)


def test_peak_memory_traced():
    """The traced peak covers at least the result arrays the method returns."""
    from granmod.laws import LinearContactLaw

    p = T.make_packing(300, 2)
    ds, t, mem, nw = T.measure(p, LinearContactLaw.from_ratio(1.0, 0.1), "cluster1")
    assert t > 0
    assert nw == 0
    assert mem * 2**20 > ds["cell_stiffness"].nbytes + ds["contact_force"].nbytes
    _, _, mem_off, _ = T.measure(p, LinearContactLaw.from_ratio(1.0, 0.1), "uniform", memory=False)
    assert math.isnan(mem_off)


def test_guaranteed_orderings(study):
    """uniform >= discrete (quadratic forms: every modulus error >= 0); local <= uniform and
    rotation-relaxed local (cluster k=0) <= translation-relaxed local, cell by cell."""
    ok = _ran(study)
    for k in ("bulk_modulus_error", "shear_modulus_error", "c2222_error"):
        u = study[k].sel(method_label="uniform").values[ok]
        loc = study[k].sel(method_label="local").values[ok]
        c0 = study[k].sel(method_label="cluster0").values[ok]
        assert np.all(u >= -1e-12), k
        assert np.all(loc <= u + 1e-12), k
        assert np.all(c0 <= loc + 1e-12), k
    su = study["stiffness_error"].sel(method_label="uniform").values[ok]
    sl = study["stiffness_error"].sel(method_label="local").values[ok]
    assert np.all(sl < su)


def test_cluster_improves_on_local(study):
    ok = _ran(study)
    c1 = study["stiffness_error"].sel(method_label="cluster1").values
    c0 = study["stiffness_error"].sel(method_label="cluster0").values
    both = ok & np.isfinite(c1)
    assert both.sum() >= 4
    assert np.all(c1[both] < c0[both])


def test_outputs(study, tmp_path):
    nc = T.write_dataset(study, tmp_path / "s.nc")
    with xr.open_dataset(nc) as back:
        xr.testing.assert_allclose(back["stiffness_error"], study["stiffness_error"])
    for f in (
        T.pareto_figure(study, tmp_path / "p.png", ks_kn=1.0),
        T.pareto_figure(study, tmp_path / "c.png", ks_kn=0.01, error="cell_stress_error"),
        T.scaling_figure(study, tmp_path / "s.png", ks_kn=1.0, n_min=10),
    ):
        assert f.stat().st_size > 10_000
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = T.markdown_table(study)
    n_points = int(np.isfinite(study["time"].values).sum())
    assert len(table.strip().splitlines()) == n_points + 2
    assert "| 2 | " in table
    assert "cluster k=1" in table


def test_fit_exponents(study):
    ex = T.fit_exponents(study, 2, 1.0, n_min=10)
    assert set(ex) == {"discrete", *METHODS}
    assert all(math.isfinite(v) for v in ex.values())
    assert all(math.isnan(v) for v in T.fit_exponents(study, 3, 1.0, n_min=10).values())


def test_main_writes_everything(tmp_path):
    ext = {"dataset": "nc", "pareto": "png", "scaling": "png", "table": "md"}
    out = {k: str(tmp_path / f"{k}.{e}") for k, e in ext.items()}
    ds = T.main(
        out, sizes={"2": [30]}, ks_kn=[0.5], methods=["uniform"], figure_ks_kn=0.5, memory=False
    )
    assert all((tmp_path / p).exists() for p in out.values())
    assert float(ds["stiffness_error"].sel(method_label="uniform").max()) > 0


def test_bad_method_label():
    with pytest.raises(T.ParameterError, match="unknown method label"):
        T.run_study({2: [40]}, [0.1], ["cluster9"], warmup=False)
