"""Tests of the Eshelby tensor and Hill polarisation (granmod.eshelby)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from granmod.errors import ConvergenceError, ParameterError
from granmod.eshelby import (
    _quadrature,
    eshelby_tensor,
    hill_polarization,
    isotropic_coefficients,
    isotropic_eshelby,
    isotropic_hill_polarization,
)
from granmod.tensors import (
    as_matrix,
    isotropic_moduli,
    isotropic_stiffness,
    rotate_stiffness,
    rotation_matrix,
    symmetric_projector,
    voigt_to_full,
)

# (bulk, shear) pairs covering nu from negative to near-incompressible
MODULI_2D = [(1.0, 1.0), (2.0, 1.0), (5.0, 1.0), (0.8, 1.0), (50.0, 1.0)]
MODULI_3D = [(5.0 / 3.0, 1.0), (1.0, 1.0), (10.0, 1.0), (0.7, 1.0)]


def nu_2d(K, G):
    """Plane-strain Poisson ratio of 2D moduli: nu = lam / (2 (lam + mu)), lam = K - G."""
    return (K - G) / (2 * K)


def nu_3d(K, G):
    return (3 * K - 2 * G) / (2 * (3 * K + G))


def symmetrised(E):
    """The classical S: E on symmetric eigenstrains, symmetric part of the interior strain."""
    d = math.isqrt(E.shape[0])
    S = symmetric_projector(d)
    return S @ E @ S


def idx(d, k, l):
    return k * d + l


def random_stiffness(rng, d, cond=10.0, singular=False):
    """Random major-symmetric C: positive definite on the full space, or (singular=True)
    positive definite on symmetric strains and zero on antisymmetric ones (Ks = 0)."""
    U, _ = np.linalg.qr(rng.normal(size=(d * d, d * d)))
    C = (U * np.geomspace(1.0, 1.0 / cond, d * d)) @ U.T
    if singular:
        S = symmetric_projector(d)
        C = S @ C @ S
    return C


def rel(A, B):
    return float(np.max(np.abs(A - B)) / np.max(np.abs(B)))


# ------------------------------------------------------------------ isotropic closed forms
@pytest.mark.parametrize(("K", "G"), MODULI_2D)
def test_circle_quadrature_matches_plane_strain_eshelby(K, G):
    nu = nu_2d(K, G)
    E = eshelby_tensor(isotropic_stiffness(2, K, G), method="quadrature")
    S = symmetrised(E)
    xx, yy, xy = idx(2, 0, 0), idx(2, 1, 1), idx(2, 0, 1)
    np.testing.assert_allclose(S[xx, xx], (5 - 4 * nu) / (8 * (1 - nu)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(S[yy, yy], (5 - 4 * nu) / (8 * (1 - nu)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(S[xx, yy], (4 * nu - 1) / (8 * (1 - nu)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(S[xy, xy], (3 - 4 * nu) / (8 * (1 - nu)), rtol=0, atol=1e-12)


@pytest.mark.parametrize(("K", "G"), MODULI_2D)
@pytest.mark.parametrize("axes", [(1.0, 0.5), (3.0, 2.0), (0.2, 1.0), (1.0, 0.05)])
def test_ellipse_quadrature_matches_mura(K, G, axes):
    """Mura (1987) eqn 11.22, plane strain, a = a1 (x), b = a2 (y)."""
    nu = nu_2d(K, G)
    a, b = axes
    s = a + b
    f = 1 / (2 * (1 - nu))
    mura = {
        (0, 0, 0, 0): f * ((b**2 + 2 * a * b) / s**2 + (1 - 2 * nu) * b / s),
        (1, 1, 1, 1): f * ((a**2 + 2 * a * b) / s**2 + (1 - 2 * nu) * a / s),
        (0, 0, 1, 1): f * (b**2 / s**2 - (1 - 2 * nu) * b / s),
        (1, 1, 0, 0): f * (a**2 / s**2 - (1 - 2 * nu) * a / s),
        (0, 1, 0, 1): f * ((a**2 + b**2) / (2 * s**2) + (1 - 2 * nu) / 2),
    }
    S = symmetrised(eshelby_tensor(isotropic_stiffness(2, K, G), axes, method="quadrature"))
    for (p, q, r, t), value in mura.items():
        assert abs(S[idx(2, p, q), idx(2, r, t)] - value) < 1e-12, (p, q, r, t)


@pytest.mark.parametrize(("K", "G"), MODULI_3D)
def test_sphere_quadrature_matches_mura(K, G):
    """3D product rule at its adaptive order: sphere forms to 1e-12."""
    nu = nu_3d(K, G)
    S = symmetrised(eshelby_tensor(isotropic_stiffness(3, K, G), method="quadrature"))
    d = 3
    for i in range(3):
        j = (i + 1) % 3
        ii, jj, ij = idx(d, i, i), idx(d, j, j), idx(d, i, j)
        assert abs(S[ii, ii] - (7 - 5 * nu) / (15 * (1 - nu))) < 1e-12
        assert abs(S[ii, jj] - (5 * nu - 1) / (15 * (1 - nu))) < 1e-12
        assert abs(S[ij, ij] - (4 - 5 * nu) / (15 * (1 - nu))) < 1e-12


@pytest.mark.parametrize(
    ("dim", "axes"),
    [
        (2, None),
        (2, (1.0, 0.3)),
        (2, (0.1, 1.0)),
        (3, None),
        (3, (1.0, 1.0, 0.3)),  # oblate
        (3, (1.0, 1.0, 4.0)),  # prolate
        (3, (2.0, 1.0, 2.0)),  # symmetry axis y
        (3, (1.0, 1.0, 0.85)),  # near-sphere: series branch of the closed form
    ],
)
@pytest.mark.parametrize("rotational", [False, True])
def test_closed_form_used_automatically_equals_quadrature(dim, axes, rotational):
    """Full space, antisymmetric block included; also for an isotropic C with a rotational
    stiffness (b != c in a d_ij d_kl + b d_ik d_jl + c d_il d_jk)."""
    C = isotropic_stiffness(dim, 2.0, 1.0)
    if rotational:
        e = np.eye(dim)
        C = C + 0.3 * as_matrix(np.einsum("ik,jl->ijkl", e, e) - np.einsum("il,jk->ijkl", e, e))
    P_auto, err_auto = hill_polarization(C, axes, return_error=True)
    P_closed = hill_polarization(C, axes, method="closed")
    P_quad, err_quad = hill_polarization(C, axes, method="quadrature", return_error=True)
    np.testing.assert_array_equal(P_auto, P_closed)  # auto picked the closed form
    assert err_auto < 1e-14 * np.max(np.abs(P_auto))
    assert rel(P_quad, P_closed) < 1e-13
    assert err_quad < 1e-12 * np.max(np.abs(P_quad))
    E_auto = eshelby_tensor(C, axes)
    np.testing.assert_allclose(E_auto, eshelby_tensor(C, axes, method="quadrature"), atol=1e-13)
    np.testing.assert_allclose(E_auto, P_closed @ C, rtol=0, atol=1e-15)


@pytest.mark.parametrize(("dim", "axes"), [(2, (2.0, 1.0)), (3, None), (3, (1.0, 3.0, 1.0))])
def test_isotropic_eshelby_is_the_closed_form_of_the_standard_medium(dim, axes):
    K, G = 3.0, 1.2
    C = isotropic_stiffness(dim, K, G)
    assert isotropic_coefficients(C) == pytest.approx((K - 2 * G / dim, G, G), rel=1e-14)
    np.testing.assert_allclose(
        isotropic_eshelby(dim, K, G, axes), eshelby_tensor(C, axes, method="closed"), atol=1e-15
    )
    np.testing.assert_allclose(
        isotropic_hill_polarization(dim, K, G, axes) @ C,
        isotropic_eshelby(dim, K, G, axes),
        atol=1e-15,
    )


def test_ellipse_rotation_block_nonzero_and_circle_rotation_free():
    """A symmetric eigenstrain rotates an ellipse (off-axis shear) but not a circle."""
    C = isotropic_stiffness(2, 2.0, 1.0)
    eps = np.array([0.0, 1.0, 1.0, 0.0])  # symmetric shear eigenstrain
    for axes, rotates in [(None, False), ((2.0, 1.0), True)]:
        de = eshelby_tensor(C, axes) @ eps
        omega = de[idx(2, 0, 1)] - de[idx(2, 1, 0)]
        assert (abs(omega) > 1e-3) == rotates
        # the same from the quadrature
        de_q = eshelby_tensor(C, axes, method="quadrature") @ eps
        assert abs(de_q[1] - de_q[2] - omega) < 1e-13


# ------------------------------------------------------------------ symmetry of P
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("kind", ["full", "singular", "isotropic"])
@pytest.mark.parametrize("axes", ["sphere", "ellipsoid"])
def test_polarization_symmetric_for_any_major_symmetric_C(dim, kind, axes):
    rng = np.random.default_rng(10 * dim + len(kind))
    if kind == "isotropic":
        C = isotropic_stiffness(dim, 2.0, 1.0)
    else:
        C = random_stiffness(rng, dim, cond=30.0, singular=kind == "singular")
    a = None if axes == "sphere" else (1.0, 0.4, 0.7)[:dim]
    P = hill_polarization(C, a, method="quadrature")
    assert np.max(np.abs(P - P.T)) < 1e-14 * np.max(np.abs(P))
    # positive semi-definite, with the symmetric strains' block definite
    ev = np.linalg.eigvalsh(0.5 * (P + P.T))
    assert ev.min() > -1e-13 * ev.max()
    S = symmetric_projector(dim)
    assert np.linalg.matrix_rank(S @ P @ S, tol=1e-10 * ev.max()) == dim * (dim + 1) // 2


def test_flat_ellipse_tends_to_laminate_and_paper_placement_does_not():
    """Index placement from first principles: a layer normal to n = e_y (a2/a1 -> 0) has a
    compatible strain jump n_k v_l (eps_kl = d phi_l / d x_k) with continuous traction
    n_i sigma_ij, so P_pqij -> n_p [A(n)^-1]_qj n_i with error O(a2/a1). The paper's eqn 65
    placement (B_pr = C_pqrs xi_q xi_s, P_ijpq = <xi_j xi_q B^-1_ip>) is symmetric too but
    does not have this limit for a C with the major symmetry only."""
    rng = np.random.default_rng(5)
    d = 2
    C = random_stiffness(rng, d)
    n = np.array([0.0, 1.0])
    A = np.einsum("ijkl,i,k->jl", C.reshape(d, d, d, d), n, n)
    P_lam = as_matrix(np.einsum("p,i,qj->pqij", n, n, np.linalg.inv(A)))
    dist = []
    for r in (1e-2, 1e-3):
        P = hill_polarization(C, (1.0, r))
        dist.append(rel(P, P_lam))
    print("flat ellipse: distance to the laminate at a2/a1 = 1e-2, 1e-3:", dist)
    assert dist[0] < 0.1
    assert dist[1] < 0.12 * dist[0]  # O(a2/a1)
    t = 2 * np.pi * np.arange(20000) / 20000
    xi = np.stack([np.cos(t), np.sin(t) / 1e-3], axis=1)
    xi /= np.linalg.norm(xi, axis=1, keepdims=True)
    B = np.einsum("pqrs,mq,ms->mpr", C.reshape(d, d, d, d), xi, xi)
    P_paper = as_matrix(np.einsum("mj,mq,mip->ijpq", xi, xi, np.linalg.inv(B)) / len(t))
    assert np.max(np.abs(P_paper - P_paper.T)) < 1e-12 * np.max(np.abs(P_paper))
    assert rel(P_paper, P_lam) > 0.1


# ------------------------------------------------------------------ convergence
def test_trapezoid_rule_converges_exponentially_at_the_predicted_rate():
    """Isotropic ellipse a2/a1 = r: the kernel has poles at Im(theta) = atanh(r), so the
    trapezoid error is ~ n exp(-atanh(r) n)."""
    C = isotropic_stiffness(2, 2.3, 1.0)
    r = 0.25
    a = np.array([1.0, r])
    exact = isotropic_hill_polarization(2, 2.3, 1.0, a)
    ns = np.arange(24, 121, 16)
    err = np.array([rel(_quadrature(C, 2, a, int(n)), exact) for n in ns])
    rates = np.log(err[:-1] * ns[1:] / (err[1:] * ns[:-1])) / np.diff(ns)
    print("2D trapezoid, ellipse r=0.25: errors", err, "rates", rates, "atanh(r)", np.arctanh(r))
    np.testing.assert_allclose(rates, np.arctanh(r), rtol=0.05)
    # doubling n at least doubles the number of correct digits (exponential convergence)
    e = {int(n): rel(_quadrature(C, 2, a, int(n)), exact) for n in (30, 60)}
    assert np.log(e[60]) <= 2 * np.log(e[30])


def test_trapezoid_rule_anisotropic_doubles_digits():
    rng = np.random.default_rng(7)
    C = random_stiffness(rng, 2, cond=100.0)
    ref = _quadrature(C, 2, np.ones(2), 8192)
    ns = [8, 16, 32, 64]
    logs = np.log10([rel(_quadrature(C, 2, np.ones(2), n), ref) for n in ns])
    ratio = logs[1:] / logs[:-1]
    print("2D anisotropic: log10 errors", logs, "ratios", ratio)
    assert np.all(ratio >= 1.9)


def test_product_rule_converges_spectrally_in_3d():
    """Gauss-Legendre x trapezoid: the gain in log10 error per doubling of the order grows
    (exponential/spectral: log error ~ -beta n; an algebraic rule would gain a constant).
    Measured gains per doubling: sphere 2.1, 3.5, 7.3 digits; ellipsoid 1:0.5:0.3 with a
    C singular on rotations 0.65, 1.3, 1.7, 4.1 digits (then the round-off floor ~1e-14)."""
    rng = np.random.default_rng(3)
    cases = [
        (random_stiffness(rng, 3, cond=10.0), np.ones(3)),
        (random_stiffness(rng, 3, cond=10.0, singular=True), np.array([1.0, 0.5, 0.3])),
    ]
    for C, a in cases:
        ref = _quadrature(C, 3, a, 256)
        ns = [4, 8, 16, 32, 64]
        logs = np.log10([rel(_quadrature(C, 3, a, n), ref) for n in ns])
        logs = logs[logs > -13]  # before the round-off floor
        gain = -np.diff(logs)
        print("3D product rule: log10 errors", logs, "gains per doubling", gain)
        assert len(gain) >= 2
        assert np.all(gain[1:] >= 1.3 * gain[:-1])
        assert logs[-1] < -7


@pytest.mark.parametrize(
    ("dim", "axes", "cond", "singular"),
    [
        (2, None, 100.0, False),
        (2, (1.0, 0.1), 10.0, True),
        (3, None, 30.0, False),
        (3, (1.0, 0.6, 0.3), 10.0, True),
    ],
)
def test_error_estimate_bounds_true_error(dim, axes, cond, singular):
    rng = np.random.default_rng(int(cond) + dim)
    C = random_stiffness(rng, dim, cond=cond, singular=singular)
    a = np.ones(dim) if axes is None else np.asarray(axes) / max(axes)
    ref = _quadrature(C, dim, a, 4096 if dim == 2 else 256)
    floor = 2e-14 * np.max(np.abs(ref))
    orders = [8, 16, 32, 64, 128] if dim == 2 else [4, 8, 16, 32]
    for n in orders:
        P, err = hill_polarization(C, axes, n_quad=n, return_error=True)
        true = np.max(np.abs(P - ref))
        assert true <= err + floor, (n, true, err)
        E, err_E = eshelby_tensor(C, axes, n_quad=n, return_error=True)
        assert np.max(np.abs(E - ref @ C)) <= err_E + floor * np.abs(C).sum(0).max()
    # adaptive default: the estimate meets rtol and bounds the true error
    P, err = hill_polarization(C, axes, return_error=True)
    assert np.max(np.abs(P - ref)) <= err + floor
    assert err < 1e-12 * np.max(np.abs(P))


def test_adaptive_rule_handles_elongated_ellipse_and_fails_loudly():
    C = isotropic_stiffness(2, 2.0, 1.0)
    axes = (1.0, 0.01)
    P = hill_polarization(C, axes, method="quadrature")
    assert rel(P, hill_polarization(C, axes)) < 1e-12
    with pytest.raises(ConvergenceError, match="rtol"):
        hill_polarization(C, (1.0, 1e-6), method="quadrature")


# ------------------------------------------------------------------ physics
@pytest.mark.parametrize("dim", [2, 3])
def test_eshelby_finite_and_continuous_for_medium_singular_on_rotations(dim):
    """Ks = 0: C is singular on antisymmetric strains; E on a symmetric eigenstrain is finite
    and is the limit of media with a vanishing rotational stiffness."""
    rng = np.random.default_rng(20 + dim)
    C0 = random_stiffness(rng, dim, singular=True)
    assert np.linalg.matrix_rank(C0) == dim * (dim + 1) // 2
    eps = rng.normal(size=(dim, dim))
    eps = (eps + eps.T).ravel()
    E0 = eshelby_tensor(C0)
    de0 = E0 @ eps
    assert np.all(np.isfinite(de0))
    assert 0.01 < np.linalg.norm(de0) / np.linalg.norm(eps) < 10
    anti = np.eye(dim * dim) - symmetric_projector(dim)
    dist = [np.max(np.abs(eshelby_tensor(C0 + t * anti) @ eps - de0)) for t in (1e-4, 1e-8)]
    print("distance to the Ks = 0 limit at rotational stiffness 1e-4, 1e-8:", dist)
    assert dist[0] < 1e-2
    assert dist[1] < 1e-3 * dist[0]  # O(stiffness): continuous


@pytest.mark.parametrize("dim", [2, 3])
def test_rotating_C_rotates_P(dim):
    rng = np.random.default_rng(30 + dim)
    C = random_stiffness(rng, dim, cond=20.0)
    Q = rotation_matrix(dim, 0.7 if dim == 2 else rng.normal(size=3))
    P_rot = hill_polarization(rotate_stiffness(C, Q))
    np.testing.assert_allclose(P_rot, rotate_stiffness(hill_polarization(C), Q), atol=1e-13)


@pytest.mark.parametrize("dim", [2, 3])
def test_scaling_and_batches(dim):
    """P(s C) = P(C) / s, invariance to the size of the inclusion, and batched C."""
    rng = np.random.default_rng(40 + dim)
    Cs = np.stack([random_stiffness(rng, dim) for _ in range(3)])
    a = (1.0, 0.5, 0.8)[:dim]
    P = hill_polarization(Cs, a, n_quad=64 if dim == 2 else 32)
    for C, Pk in zip(Cs, P, strict=True):
        Pk_single = hill_polarization(C, a, n_quad=64 if dim == 2 else 32)
        np.testing.assert_allclose(Pk, Pk_single, rtol=0, atol=1e-15)
        np.testing.assert_allclose(
            hill_polarization(7.0 * C, 3.0 * np.asarray(a)),
            hill_polarization(C, a) / 7.0,
            atol=1e-14,
        )


@pytest.mark.parametrize(("K", "G"), MODULI_2D)
def test_dilute_holes_in_2d_matrix_give_youngs_slope_minus_3(K, G):
    """Dilute circular holes: C = C0 - phi C0 (I - E)^-1, so dE/dphi = -3 E0 for any nu
    (the classical 2D result, for the self-consistent helper)."""
    C0 = isotropic_stiffness(2, K, G)
    E = eshelby_tensor(C0)
    dC = -C0 @ np.linalg.inv(np.eye(4) - E)  # per unit hole fraction
    V = voigt_to_full(2)
    m0 = isotropic_moduli(V.T @ C0 @ V)
    dm = isotropic_moduli(V.T @ dC @ V)  # linear in C: the derivative of K and G
    dY = 4 * (m0.shear**2 * dm.bulk + m0.bulk**2 * dm.shear) / (m0.bulk + m0.shear) ** 2
    assert dY / m0.youngs == pytest.approx(-3.0, abs=1e-12)


def test_invalid_input_is_rejected():
    C = isotropic_stiffness(2, 2.0, 1.0)
    bad = C.copy()
    bad[0, 1] += 0.1
    with pytest.raises(ParameterError, match="major symmetry"):
        hill_polarization(bad)
    with pytest.raises(ParameterError, match="semi_axes"):
        hill_polarization(C, (1.0, -1.0))
    with pytest.raises(ParameterError, match="shape"):
        hill_polarization(np.eye(5))
    with pytest.raises(ParameterError, match="singular"):
        hill_polarization(np.zeros((4, 4)), method="quadrature")
    with pytest.raises(ParameterError, match="closed"):
        hill_polarization(random_stiffness(np.random.default_rng(0), 2), method="closed")
