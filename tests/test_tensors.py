"""Index conventions, Voigt maps and isotropic moduli."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from granmod.errors import ParameterError
from granmod.lattices import hexagonal
from granmod.laws import LinearContactLaw
from granmod.tensors import (
    full_names,
    full_to_voigt_stiffness,
    isotropic_moduli,
    isotropic_stiffness,
    rotate_stiffness,
    rotation_matrix,
    symmetric_projector,
    voigt_to_full,
)


@pytest.mark.parametrize("dim", [2, 3])
def test_voigt_energy_equals_full_energy(dim):
    rng = np.random.default_rng(dim)
    A = rng.normal(size=(dim * dim, dim * dim))
    C = A @ A.T
    eps_v = rng.normal(size=len(voigt_to_full(dim).T))
    eps = voigt_to_full(dim) @ eps_v
    assert eps.reshape(dim, dim) == pytest.approx(eps.reshape(dim, dim).T)
    Cv = full_to_voigt_stiffness(C)
    assert eps_v @ Cv @ eps_v == pytest.approx(eps @ C @ eps)


@pytest.mark.parametrize("dim", [2, 3])
def test_isotropic_round_trip(dim):
    C = isotropic_stiffness(dim, bulk=2.5, shear=0.7)
    m = isotropic_moduli(full_to_voigt_stiffness(C))
    assert (m.bulk, m.shear) == pytest.approx((2.5, 0.7), rel=1e-14)
    if dim == 2:
        assert m.youngs == pytest.approx(4 * 2.5 * 0.7 / (2.5 + 0.7))
        assert m.poisson == pytest.approx((2.5 - 0.7) / (2.5 + 0.7))
    else:
        assert m.youngs == pytest.approx(9 * 2.5 * 0.7 / (3 * 2.5 + 0.7))
    # isotropic tensors are invariant under rotation
    Q = rotation_matrix(dim, 0.3 if dim == 2 else [0.1, -0.4, 0.7])
    assert rotate_stiffness(C, Q) == pytest.approx(C, abs=1e-13)


@settings(max_examples=25, deadline=None)
@given(st.floats(-np.pi, np.pi), st.integers(0, 2**31))
def test_isotropic_part_is_rotation_invariant_2d(angle, seed):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(4, 4))
    C = A @ A.T
    m0 = isotropic_moduli(full_to_voigt_stiffness(C))
    m1 = isotropic_moduli(full_to_voigt_stiffness(rotate_stiffness(C, rotation_matrix(2, angle))))
    assert (m1.bulk, m1.shear) == pytest.approx((m0.bulk, m0.shear), rel=1e-10, abs=1e-12)


def test_symmetric_projector_is_idempotent():
    for d in (2, 3):
        S = symmetric_projector(d)
        assert S @ S == pytest.approx(S)
        assert np.trace(S) == d * (d + 1) / 2


def test_names_and_bad_dim():
    assert full_names(2) == ("xx", "xy", "yx", "yy")
    with pytest.raises(ParameterError, match="dim"):
        full_names(4)
    with pytest.raises(ParameterError, match="3x3 or 6x6"):
        isotropic_moduli(np.eye(4))


def test_contact_law_validation_and_flags():
    with pytest.raises(ParameterError, match="kn must be positive"):
        LinearContactLaw(kn=0.0, ks=1.0)
    with pytest.raises(ParameterError, match="ks must be non-negative"):
        LinearContactLaw(kn=1.0, ks=-1.0)
    with pytest.raises(ParameterError, match="ks_kn must be finite"):
        LinearContactLaw.from_ratio(1.0, float("nan"))
    p = hexagonal()
    with pytest.raises(ParameterError, match="kn has 3 values for 12 contacts"):
        LinearContactLaw(kn=np.ones(3), ks=0.0).per_contact(p)
    law = LinearContactLaw.from_ratio(2.0, 10.0)
    assert law.outside_physical_range
    with pytest.warns(UserWarning, match="outside the range"):
        K = law.tensors(p)
    n = p.normals
    assert np.einsum("ci,cij,cj->c", n, K, n) == pytest.approx(2.0)
    assert np.trace(K, axis1=1, axis2=2) == pytest.approx(2.0 + 20.0)
