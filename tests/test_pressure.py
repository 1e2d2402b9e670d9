"""Packings of Hertzian grains compressed to a target pressure."""

from __future__ import annotations

import json

import numpy as np
import pytest

from granmod import io as gio
from granmod.calculators import compute_moduli
from granmod.cli import main
from granmod.errors import GenerationError, ParameterError
from granmod.generate import SizeDistribution
from granmod.laws import HertzMindlinLaw
from granmod.pressure import PRESSURE_RTOL, compress_to_pressure

SIZES = SizeDistribution.uniform(0.4, 0.6, 40)


@pytest.fixture(scope="module")
def pressed():
    return compress_to_pressure(SIZES, pressure=0.01, young=1e3, poisson=0.2, dim=2, seed=1)


def test_the_target_pressure_is_met_in_mechanical_equilibrium(pressed):
    p = pressed
    law = HertzMindlinLaw(1e3, 0.2)
    # the recorded pressure is the virial of the Hertz forces of the stored contacts
    assert law.mean_stress(p) == pytest.approx(p.attrs["pressure"], rel=1e-12)
    assert abs(p.attrs["pressure"] / 0.01 - 1) <= PRESSURE_RTOL
    assert np.all(p.gaps < 0)  # the contacts are the overlapping pairs
    # force balance on every particle: the residual is small against the mean force
    F = law.normal_forces(p)
    fvec = -F[:, None] * p.normals  # force on b by a (compressive)
    net = np.zeros((p.n_particles, 2))
    np.add.at(net, p.contacts[:, 1], fvec)
    np.add.at(net, p.contacts[:, 0], -fvec)
    assert np.abs(net).max() < 1e-4 * F.mean()
    for key in ("void_ratio", "coordination", "n_rattlers"):
        assert p.attrs[key] == pytest.approx(p.summary()[key])
    assert p.attrs["contact_law"] == "hertz-mindlin"


def test_moduli_reuse_the_recorded_material(pressed, tmp_path):
    path = gio.write_packing(pressed, tmp_path / "p.nc")
    again = gio.read_packing(path)
    a = compute_moduli(again, "uniform", law="hertz-mindlin")
    b = compute_moduli(pressed, "uniform", law="hertz-mindlin", young=1e3, poisson=0.2)
    np.testing.assert_array_equal(a["stiffness_voigt"].values, b["stiffness_voigt"].values)


def test_pressure_scaling_of_the_overlaps():
    """Eight times the pressure: overlaps ~ P^(2/3) grow about four times."""
    lo = compress_to_pressure(SIZES, pressure=1e-3, young=1e3, poisson=0.2, dim=2, seed=2)
    hi = compress_to_pressure(SIZES, pressure=8e-3, young=1e3, poisson=0.2, dim=2, seed=2)
    ratio = np.median(-hi.gaps) / np.median(-lo.gaps)
    assert 3.0 < ratio < 5.0
    assert hi.void_ratio < lo.void_ratio


@pytest.mark.parametrize(
    ("kw", "exc", "match"),
    [
        ({"pressure": -1.0}, GenerationError, "pressure must be positive and finite, got -1.0"),
        ({"pressure": 1e-12}, GenerationError, "below 1e-09: overlaps"),
        ({"pressure": 50.0}, GenerationError, r"out of reach: P/E\* = .* above 0.1 R\*"),
        ({"pressure": 1e-2, "young": 0.0}, ParameterError, "young must be a positive"),
        ({"pressure": 1e-2, "poisson": 0.7}, ParameterError, r"poisson must lie in \(-1, 0.5\)"),
    ],
)
def test_unreachable_or_bad_input_is_refused(kw, exc, match):
    args = {"young": 1e3, "poisson": 0.2, "dim": 2} | kw
    with pytest.raises(exc, match=match):
        compress_to_pressure(SIZES, **args)


def test_cli_pack_at_pressure(tmp_path, capsys):
    out = tmp_path / "p.nc"
    argv = ["pack", "--radii", "uniform:0.4,0.6,40", "--pressure", "0.01", "--young", "1000",
            "--poisson", "0.2", "--seed", "1", "-o", str(out), "--json"]  # fmt: skip
    assert main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    assert abs(data["attrs"]["pressure"] / 0.01 - 1) <= PRESSURE_RTOL
    assert data["attrs"]["young"] == 1000.0
    bad = tmp_path / "q.nc"
    assert main([*argv[:-3], "--pressure", "500", "-o", str(bad)]) == 1
    assert "out of reach" in capsys.readouterr().err
    assert not bad.exists()
    assert main(["pack", "--radii", "uniform:0.4,0.6,40", "--pressure", "1", "-o", str(bad)]) == 2
    assert "pack --pressure needs --young, --poisson" in capsys.readouterr().err


def test_cli_moduli_with_prestress(pressed, tmp_path, capsys):
    """`--option prestress=true` reaches the discrete assembly through the CLI and the API
    alike; prestress off (the default) is the unprestressed result."""
    path = gio.write_packing(pressed, tmp_path / "p.nc")
    base = ["moduli", str(path), "--law", "hertz-mindlin", "--method", "discrete", "--json"]
    results = {}
    for flag in ("false", "true"):
        assert main([*base, "--option", f"prestress={flag}"]) == 0
        results[flag] = json.loads(capsys.readouterr().out)
    api = compute_moduli(pressed, "discrete", law="hertz-mindlin", prestress=True, fields=False)
    off = compute_moduli(pressed, "discrete", law="hertz-mindlin", fields=False)
    for flag, ds in (("true", api), ("false", off)):
        got = results[flag]["moduli"]["bulk_modulus"]
        assert got == pytest.approx(float(ds["bulk_modulus"]), rel=1e-9)
    assert float(api["bulk_modulus"]) < float(off["bulk_modulus"])


def _net_forces(p, law):
    """Net Hertz force on every grain of ``p`` and the mean contact force."""
    F = law.normal_forces(p)
    fvec = -F[:, None] * p.normals  # force on b by a (compressive)
    net = np.zeros((p.n_particles, p.dim))
    np.add.at(net, p.contacts[:, 1], fvec)
    np.add.at(net, p.contacts[:, 0], -fvec)
    return net, float(F.mean())


@pytest.mark.parametrize(
    ("dim", "n", "pressure"),
    [(2, 64, 1e-4), (2, 64, 0.3), (3, 120, 1e-4), (3, 120, 0.3)],
)
def test_fire_barostat_meets_the_pressure_in_force_balance(dim, n, pressure):
    """Near jamming (P/E* ~ 2e-7) and far above it (P/E* ~ 6e-4), disks and spheres: the
    packing's virial pressure is the target and every grain is in equilibrium."""
    sizes = SizeDistribution.uniform(0.4, 0.6, n)
    p = compress_to_pressure(sizes, pressure=pressure, young=1e3, poisson=0.2, dim=dim, seed=3)
    law = HertzMindlinLaw(1e3, 0.2)
    assert abs(p.attrs["pressure"] / pressure - 1) <= PRESSURE_RTOL
    assert law.mean_stress(p) == pytest.approx(p.attrs["pressure"], rel=1e-12)
    net, mean_f = _net_forces(p, law)
    assert np.abs(net).max() < 1e-5 * mean_f
    assert p.attrs["minimiser_iterations"] > 0
    assert p.attrs["max_relative_overlap"] <= 0.1


def test_the_fire_stage_alone_reaches_the_enthalpy_minimum():
    """FIRE on the centres and the cell's scale stops at the force tolerance it is given and
    the pressure of its result is the target (the L-BFGS stage after it has nothing left)."""
    from granmod.pressure import _FORCE_RTOL, _fire_enthalpy, _Hertz, _soft_start

    rng = np.random.default_rng(5)
    r = SizeDistribution.uniform(0.4, 0.6, 80).sample(rng)
    r = r / (2 * r.mean())
    x, box0 = _soft_start(r, 3, rng)
    p_red, ftol = 1e-6, 1e-13
    x_min, lam, steps = _fire_enthalpy(r, x, box0, 1.0, p_red, ftol)
    assert steps > 0
    hertz = _Hertz(r, box0 * lam)
    hertz.build(x_min)
    _, grad = hertz.energy_and_gradient(x_min.ravel())
    p_got, mean_f = hertz.pressure(x_min)
    assert np.abs(grad).max() * lam < ftol
    assert ftol < _FORCE_RTOL * mean_f
    assert abs(p_got / p_red - 1) < 1e-6


def test_pressure_packings_are_deterministic():
    kw = {"pressure": 1e-3, "young": 1e3, "poisson": 0.2, "dim": 3, "seed": 4}
    a = compress_to_pressure(SizeDistribution.uniform(0.4, 0.6, 100), **kw)
    b = compress_to_pressure(SizeDistribution.uniform(0.4, 0.6, 100), **kw)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.contacts, b.contacts)
    assert a.attrs == b.attrs


def test_fire_barostat_kernel_is_the_same_compiled_and_interpreted():
    """The numba kernel and its Python source take the same steps, bit for bit."""
    from granmod import _fire

    if not _fire.HAVE_NUMBA:
        pytest.skip("numba missing: only the interpreted kernel runs")
    rng = np.random.default_rng(6)
    n, d = 40, 2
    box0 = np.full(d, 5.0)
    u0 = rng.random((n, d)) * box0
    a, b = np.triu_indices(n, 1)
    off0 = np.zeros((a.size, d))
    rsum = np.full(a.size, 0.9)
    kq = np.full(a.size, 2.0 / 3.0)
    out = []
    for run in (_fire.hertz_run, _fire._hertz_run):
        u, v, G = u0.copy(), np.zeros((n, d)), np.zeros((n, d))
        _, vir, fmean = _fire.hertz_forces(u, 1.0, a, b, off0, rsum, kq, G)
        gt = (vir - d * 1e-3 * 25.0) / np.sqrt(n)
        fs = np.array([0.01, 0.1, 0.0, gt, fmean, 0.0, 1.0])
        ist = np.zeros(2, dtype=np.int64)
        prm = np.array([0.5, 1e-3, 0.1, 0.99, 1e-14, 1e-3, 25.0, np.sqrt(n), 0.02, 1e9, 7.1, 300])
        code = run(u, v, G, fs, ist, a, b, off0, rsum, kq, u0.copy(), prm, 10**6)
        out.append((code, u, v, G, fs, ist))
    for x, y in zip(*out, strict=True):
        np.testing.assert_array_equal(x, y)


def test_lbfgs_finishes_where_fire_stops_at_its_step_limit(monkeypatch):
    """FIRE cut off after 200 steps: the L-BFGS stage reaches the same acceptance checks."""
    import granmod.pressure as gp

    monkeypatch.setattr(gp, "_FIRE_MAX_ITER", 200)
    sizes = SizeDistribution.uniform(0.4, 0.6, 64)
    p = compress_to_pressure(sizes, pressure=1e-3, young=1e3, poisson=0.2, dim=2, seed=3)
    law = HertzMindlinLaw(1e3, 0.2)
    assert abs(p.attrs["pressure"] / 1e-3 - 1) <= PRESSURE_RTOL
    net, mean_f = _net_forces(p, law)
    assert np.abs(net).max() < 1e-5 * mean_f
    assert p.attrs["minimiser_iterations"] > 200  # FIRE's 200 steps, then L-BFGS's
