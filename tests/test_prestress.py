"""The geometric stiffness of compressed contacts against the Hessian of the Hertz energy."""

from __future__ import annotations

import numpy as np
import pytest

from granmod.calculators.discrete import DiscreteCalculator
from granmod.calculators.estimates import UniformStrainCalculator
from granmod.errors import ConvergenceError, ParameterError
from granmod.generate import SizeDistribution
from granmod.laws import HertzMindlinLaw, LinearContactLaw, hertz_energy, hertz_normal_force
from granmod.pressure import compress_to_pressure
from granmod.prestress import pair_hessian
from granmod.tensors import voigt_to_full


@pytest.mark.parametrize("dim", [2, 3])
def test_pair_hessian_is_the_hessian_of_the_hertz_pair_energy(dim):
    """At Ks = 0 the contact stiffness with the prestress term is the Hessian of
    V(|l|) = (8/15) E* sqrt(R*) (R_a + R_b - |l|)^(5/2): checked against central
    differences of the energy itself (4th-order stencil), for random pairs."""
    rng = np.random.default_rng(dim)
    law = HertzMindlinLaw(70.0, 0.3)
    for _ in range(5):
        ra, rb = rng.uniform(0.4, 0.6, 2)
        rstar = ra * rb / (ra + rb)
        direction = rng.normal(size=dim)
        direction /= np.linalg.norm(direction)
        delta = rng.uniform(1e-3, 5e-2) * rstar
        l0 = direction * (ra + rb - delta)

        def energy(l, ra=ra, rb=rb, rstar=rstar):
            return hertz_energy(ra + rb - np.linalg.norm(l), rstar, law.estar)

        h = 1e-3 * delta
        fd = np.empty((dim, dim))
        eye = np.eye(dim)
        for i in range(dim):
            for j in range(dim):
                s = 0.0
                for (a, b), w in {(1, 1): 1, (1, -1): -1, (-1, 1): -1, (-1, -1): 1}.items():
                    s += w * energy(l0 + h * (a * eye[i] + b * eye[j]))
                fd[i, j] = s / (4 * h * h)
        kn, _ = law.contact_stiffnesses(delta, rstar)
        force = hertz_normal_force(delta, rstar, law.estar)
        H = pair_hessian(l0[None], kn, force)[0]
        np.testing.assert_allclose(H, fd, rtol=1e-5, atol=1e-7 * abs(kn))
        # the softening is there: transverse eigenvalues are -f/|l| < 0
        t = np.linalg.eigvalsh(H)
        np.testing.assert_allclose(np.sort(t)[: dim - 1], -force / np.linalg.norm(l0))


# ------------------------------------------------------------------ the discrete assembly
def _frictionless_hertz(packing, law):
    """The Hertzian contacts of ``packing`` with Ks = 0 and their Hertz forces recorded."""
    contacts, linear = law.apply(packing)
    return contacts, LinearContactLaw(kn=linear.kn, ks=0.0, unit=linear.unit, force=linear.force)


def _fd_athermal_moduli(packing, law, step=0.1):
    """C = (1/V)(H_ee - H_eu H_uu^+ H_ue) in Voigt form, and the unrelaxed H_ee / V, from
    central differences of the
    total Hertz energy U(eps, u) = sum_c V(R_a + R_b - |(I + eps) l_c + u_b - u_a|) over the
    packing's contacts (symmetric strain eps from its Voigt vector, engineering shears):
    the athermal moduli of jax-md's ``elasticity.athermal_moduli``, independently of
    granmod's kinematics and assembly."""
    d, n = packing.dim, packing.n_particles
    a, b = packing.contacts[:, 0], packing.contacts[:, 1]
    l0 = packing.branch_vectors
    rsum = packing.radii[a] + packing.radii[b]
    rstar = law.rstar(packing)
    P = voigt_to_full(d)
    nv = P.shape[1]

    def energies(z):  # (k, m) states -> (k, M) contact energies
        eps = (z[:, :nv] @ P.T).reshape(-1, d, d)  # eps_kl = d u_l / d x_k
        u = z[:, nv:].reshape(-1, n, d)
        l_ = l0 + np.einsum("ck,zkl->zcl", l0, eps) + u[:, b] - u[:, a]
        return hertz_energy(rsum - np.linalg.norm(l_, axis=2), rstar, law.estar)

    def hessian(h):
        # second differences contact by contact (then summed), which keeps the round-off of
        # each at the size of its own energy
        m = nv + n * d
        eye = np.eye(m)
        i, j = np.tril_indices(m)
        e0 = energies(np.zeros((1, m)))
        s = np.zeros(i.size)
        for lo in range(0, i.size, 2000):
            ii, jj = i[lo : lo + 2000], j[lo : lo + 2000]
            ei, ej = eye[ii], eye[jj]
            pp, pm = energies(h * (ei + ej)), energies(h * (ei - ej))
            mp, mm = energies(h * (ej - ei)), energies(-h * (ei + ej))
            s[lo : lo + 2000] = np.sum((pp - pm) - (mp - mm), axis=1)
        H = np.zeros((m, m))
        H[i, j] = s / (4 * h * h)
        diag = i == j  # (e(2h) - 2 e(0) + e(-2h)) / (2h)^2 there: the same stencil
        H[i[diag], j[diag]] = np.sum(
            energies(2 * h * eye) - 2 * e0 + energies(-2 * h * eye), axis=1
        ) / (4 * h * h)
        return H + np.tril(H, -1).T

    # steps well inside the smallest overlap (V is smooth there); Richardson extrapolation
    # of the two removes the O(h^2) error of the stencils
    h = step * float(np.min(rsum - packing.distances))
    H = (4.0 * hessian(h / 2) - hessian(h)) / 3.0
    Hee, Heu, Huu = H[:nv, :nv], H[:nv, nv:], H[nv:, nv:]
    relaxed = Hee - Heu @ np.linalg.pinv(Huu, rcond=1e-10, hermitian=True) @ Heu.T
    return relaxed / packing.volume, Hee / packing.volume


@pytest.fixture(scope="module", params=[2, 3])
def small_pressed(request):
    dim = request.param
    sizes = SizeDistribution.uniform(0.4, 0.6, 40 if dim == 2 else 24)
    p = compress_to_pressure(sizes, pressure=0.1, young=1e3, poisson=0.2, dim=dim, seed=3)
    return p, HertzMindlinLaw(1e3, 0.2)


def test_prestressed_discrete_stiffness_is_the_relaxed_hessian_of_the_hertz_energy(small_pressed):
    """With Ks = 0 and prestress the discrete stiffness is the Schur complement of the
    finite-difference Hessian of the Hertz energy (affine part H_ee relaxed by the
    centres); without prestress it is not (the geometric softening is measurable)."""
    packing, law = small_pressed
    contacts, linear = _frictionless_hertz(packing, law)
    ref, _ = _fd_athermal_moduli(contacts, law)
    on = DiscreteCalculator(linear, prestress=True).compute(contacts, fields=False)
    off = DiscreteCalculator(linear).compute(contacts, fields=False)
    scale = np.abs(ref).max()
    gap_on = np.abs(on.stiffness_voigt - ref).max() / scale
    gap_off = np.abs(off.stiffness_voigt - ref).max() / scale
    assert gap_on < 1e-6, gap_on
    assert gap_off > 100 * gap_on  # the test sees the prestress term
    assert on.result["stress_energy_mismatch"] < 1e-8


def test_prestress_off_is_the_default_and_zero_forces_change_nothing(small_pressed):
    packing, law = small_pressed
    contacts, linear = law.apply(packing)
    default = DiscreteCalculator(linear).compute(contacts, fields=False).stiffness
    off = DiscreteCalculator(linear, prestress=False).compute(contacts, fields=False).stiffness
    np.testing.assert_array_equal(default, off)
    unloaded = LinearContactLaw(kn=linear.kn, ks=linear.ks, force=np.zeros(contacts.n_contacts))
    zero = DiscreteCalculator(unloaded, prestress=True).compute(contacts, fields=False).stiffness
    np.testing.assert_allclose(zero, default, rtol=1e-12, atol=1e-12 * np.abs(default).max())


def test_prestress_with_friction_softens_and_stays_in_equilibrium(small_pressed):
    """With Ks > 0 and rotations, prestress lowers the moduli by the order of the force
    over the stiffness (f / (Kn |l|) ~ delta / D) and the stress and energy forms agree."""
    packing, law = small_pressed
    contacts, linear = law.apply(packing)
    on = DiscreteCalculator(linear, prestress=True).compute(contacts, fields=False)
    off = DiscreteCalculator(linear).compute(contacts, fields=False)
    rel = (off.result["bulk_modulus"] - on.result["bulk_modulus"]) / off.result["bulk_modulus"]
    strain_scale = float(np.mean(-contacts.gaps / contacts.distances))
    assert 0 < float(rel) < 10 * strain_scale
    assert on.result["stress_energy_mismatch"] < 1e-8
    # the fields carry the geometric forces: the mean stress of a load case is C eps on
    # symmetric strains, its energy 1/2 eps:C:eps V, and the cells average to it
    ds = DiscreteCalculator(linear, prestress=True).compute(contacts).result
    d = contacts.dim
    eps = ds.applied_strain.values.reshape(-1, d * d)
    C = ds.stiffness.values
    sig = ds.mean_stress.values
    sym = 0.5 * (sig + sig.transpose(0, 2, 1))
    scale = np.abs(sig).max()
    np.testing.assert_allclose(sym.reshape(-1, d * d), eps @ C.T, atol=1e-8 * scale)
    energy = 0.5 * np.einsum("Li,ij,Lj->L", eps, C, eps) * contacts.volume
    np.testing.assert_allclose(ds.energy.values, energy, rtol=1e-8)
    avg = np.einsum("n,Lnij->Lij", ds.cell_volume.values, ds.cell_stress.values)
    np.testing.assert_allclose(avg / contacts.volume, sig, atol=1e-12 * scale)
    fn = np.einsum("Lci,ci->Lc", ds.contact_force.values, contacts.normals)
    np.testing.assert_allclose(ds.normal_force.values, fn, atol=1e-12 * scale)


# ------------------------------------------------------------ the uniform-strain estimate
def test_prestressed_uniform_strain_is_the_unrelaxed_hessian_of_the_hertz_energy(small_pressed):
    """With Ks = 0 and prestress, uniform strain is H_ee / V of the finite-difference
    Hessian of the Hertz energy (the effective medium theory with its geometric term); it
    bounds the prestressed discrete stiffness from above, with and without friction."""
    packing, law = small_pressed
    contacts, linear = _frictionless_hertz(packing, law)
    relaxed, affine = _fd_athermal_moduli(contacts, law)
    on = UniformStrainCalculator(linear, prestress=True).compute(contacts, fields=False)
    off = UniformStrainCalculator(linear).compute(contacts, fields=False)
    scale = np.abs(affine).max()
    gap_on = np.abs(on.stiffness_voigt - affine).max() / scale
    gap_off = np.abs(off.stiffness_voigt - affine).max() / scale
    assert gap_on < 1e-6, gap_on
    assert gap_off > 100 * gap_on  # the test sees the prestress term
    assert np.linalg.eigvalsh(on.stiffness_voigt - relaxed).min() > -1e-8 * scale
    contacts, linear = law.apply(packing)
    uniform = UniformStrainCalculator(linear, prestress=True).compute(contacts, fields=False)
    exact = DiscreteCalculator(linear, prestress=True).compute(contacts, fields=False)
    gap = uniform.stiffness_voigt - exact.stiffness_voigt
    assert np.linalg.eigvalsh(gap).min() > -1e-10 * np.abs(exact.stiffness_voigt).max()


def test_prestressed_uniform_fields_carry_the_geometric_forces(small_pressed):
    """Mean stress C eps (symmetric parts), cells averaging to it, normal force along n;
    zero recorded forces change nothing."""
    packing, law = small_pressed
    contacts, linear = law.apply(packing)
    ds = UniformStrainCalculator(linear, prestress=True).compute(contacts).result
    d = contacts.dim
    eps = ds.applied_strain.values.reshape(-1, d * d)
    sig = ds.mean_stress.values
    scale = np.abs(sig).max()
    # uniform strain's mean stress need not be symmetric (unrelaxed rotations): compare the
    # symmetric parts (the reported C carries the geometric term on symmetric strains)
    sym = 0.5 * (sig + sig.transpose(0, 2, 1))
    C_eps = (eps @ ds.stiffness.values.T).reshape(-1, d, d)
    np.testing.assert_allclose(sym, 0.5 * (C_eps + C_eps.transpose(0, 2, 1)), atol=1e-10 * scale)
    avg = np.einsum("n,Lnij->Lij", ds.cell_volume.values, ds.cell_stress.values)
    np.testing.assert_allclose(avg / contacts.volume, sig, atol=1e-12 * scale)
    fn = np.einsum("Lci,ci->Lc", ds.contact_force.values, contacts.normals)
    np.testing.assert_allclose(ds.normal_force.values, fn, atol=1e-12 * scale)
    unloaded = LinearContactLaw(kn=linear.kn, ks=linear.ks, force=np.zeros(contacts.n_contacts))
    zero = UniformStrainCalculator(unloaded, prestress=True).compute(contacts, fields=False)
    plain = UniformStrainCalculator(linear).compute(contacts, fields=False)
    np.testing.assert_allclose(zero.stiffness, plain.stiffness, rtol=1e-12, atol=1e-15)


def test_prestress_needs_recorded_forces():
    from granmod.lattices import hexagonal

    calc = DiscreteCalculator(LinearContactLaw(1.0, 0.5), prestress=True)
    with pytest.raises(ParameterError, match="prestress needs the contact forces"):
        calc.compute(hexagonal(2, 2))
    with pytest.raises(ParameterError, match="prestress"):
        DiscreteCalculator(LinearContactLaw(1.0, 0.5), prestress="maybe")


@pytest.mark.parametrize("preconditioner", ["jacobi", "amg"])
def test_prestressed_iterative_solve_equals_the_factorised_one(small_pressed, preconditioner):
    """With prestress the system is more than W^T W (the geometric stiffness): the iterative
    route multiplies by the assembled matrix and reaches the factor's stiffness."""
    packing, law = small_pressed
    contacts, linear = law.apply(packing)
    direct = DiscreteCalculator(linear, prestress=True).compute(contacts, fields=False)
    it = DiscreteCalculator(
        linear, prestress=True, solver="iterative", preconditioner=preconditioner,
        max_iterations=2000,
    ).compute(contacts, fields=False)  # fmt: skip
    C = direct.stiffness_voigt
    np.testing.assert_allclose(it.stiffness_voigt, C, rtol=0, atol=1e-9 * np.abs(C).max())
    assert float(it.result["max_residual"]) <= 1e-10


def _krylov(law, packing, fields=False, **params):
    from granmod.calculators.krylov import KrylovCalculator

    return KrylovCalculator(law, prestress=True, **params).compute(packing, fields=fields)


def test_prestressed_krylov_starts_at_uniform_and_bounds_discrete_from_above(small_pressed):
    """krylov with prestress: iteration 0 is uniform with prestress (stiffness and fields),
    every iterate bounds the prestressed discrete stiffness from above as a quadratic form
    and does not increase, and convergence reaches it."""
    packing, law = small_pressed
    contacts, linear = law.apply(packing)
    uni = UniformStrainCalculator(linear, prestress=True).compute(contacts)
    k0 = _krylov(linear, contacts, fields=True, iterations=0)
    scale = np.abs(uni.stiffness_voigt).max()
    np.testing.assert_allclose(k0.stiffness_voigt, uni.stiffness_voigt, atol=1e-12 * scale)
    for var in ("contact_force", "cell_stress", "mean_stress"):
        ref = uni.result[var].values
        np.testing.assert_allclose(k0.result[var].values, ref, atol=1e-10 * np.abs(ref).max())
    C = DiscreteCalculator(linear, prestress=True).compute(contacts, fields=False).stiffness_voigt
    previous = None
    for k in (1, 2, 4, 8):
        Ck = _krylov(linear, contacts, iterations=k, preconditioner="jacobi").stiffness_voigt
        assert np.linalg.eigvalsh(Ck - C).min() >= -1e-10 * np.abs(C).max()
        if previous is not None:
            assert np.linalg.eigvalsh(previous - Ck).min() >= -1e-10 * np.abs(C).max()
        previous = Ck
    done = _krylov(linear, contacts, fields=True, rtol=1e-10)
    np.testing.assert_allclose(done.stiffness_voigt, C, atol=1e-8 * np.abs(C).max())
    ref = DiscreteCalculator(linear, prestress=True).compute(contacts).result["contact_force"]
    np.testing.assert_allclose(
        done.result["contact_force"].values, ref.values, atol=1e-6 * np.abs(ref.values).max()
    )


# ------------------------------------------------------------------ self-consistent
def test_prestressed_cells_average_to_the_prestressed_uniform_estimate(small_pressed):
    """K + G = Kn n n + (Ks - f/|l|)(I - n n): the unrelaxed cell tensors with the lowered
    Ks average (volume-weighted, on symmetric strains) to uniform with prestress."""
    from granmod.cells import cell_tensors
    from granmod.tensors import symmetric_projector

    packing, law = small_pressed
    contacts, linear = law.apply(packing)
    cells = cell_tensors(contacts, linear, relax="none", contact_forces=linear.force)
    avg = np.einsum("n,nab->ab", cells.volumes, cells.stiffness) / contacts.volume
    S = symmetric_projector(contacts.dim)
    uniform = UniformStrainCalculator(linear, prestress=True).compute(contacts, fields=False)
    np.testing.assert_allclose(
        S @ avg @ S, S @ uniform.stiffness @ S, rtol=0, atol=1e-12 * np.abs(avg).max()
    )


def test_prestressed_self_consistent_estimate(small_pressed):
    """sc with prestress: zero forces change nothing; the recorded forces soften it (the
    geometric term is negative semi-definite: smaller cells, smaller effective medium);
    its fields' mean stress is C eps; relax_rotation and a law without forces are refused."""
    from granmod.calculators.selfconsistent import SelfConsistentCalculator

    packing, law = small_pressed
    contacts, linear = law.apply(packing)
    plain = SelfConsistentCalculator(linear).compute(contacts, fields=False)
    unloaded = LinearContactLaw(kn=linear.kn, ks=linear.ks, force=np.zeros(contacts.n_contacts))
    zero = SelfConsistentCalculator(unloaded, prestress=True).compute(contacts, fields=False)
    scale = np.abs(plain.stiffness_voigt).max()
    np.testing.assert_allclose(zero.stiffness_voigt, plain.stiffness_voigt, atol=1e-10 * scale)
    on = SelfConsistentCalculator(linear, prestress=True).compute(contacts)
    softening = plain.stiffness_voigt - on.stiffness_voigt
    assert np.linalg.eigvalsh(softening).min() > -1e-10 * scale
    assert np.abs(softening).max() > 1e-6 * scale  # the test sees the prestress term
    ds = on.result
    d = contacts.dim
    eps = ds.applied_strain.values.reshape(-1, d * d)
    sig = ds.mean_stress.values
    C_eps = (eps @ ds.stiffness.values.T).reshape(-1, d, d)
    sym = 0.5 * (sig + sig.transpose(0, 2, 1))
    np.testing.assert_allclose(
        sym, 0.5 * (C_eps + C_eps.transpose(0, 2, 1)), atol=1e-8 * np.abs(sig).max()
    )
    # Ks = 0: the lowered Ks is negative and the cells' floppy modes turn unstable: in 3D
    # the fixed point (on symmetric strains) still has a positive definite solution, softer;
    # on the 2D packing the medium loses its stiffness, a ConvergenceError that says so
    frictionless, law0 = _frictionless_hertz(packing, law)
    hard = SelfConsistentCalculator(law0).compute(frictionless, fields=False)
    prestressed = SelfConsistentCalculator(law0, prestress=True)
    if contacts.dim == 2:
        with pytest.raises(ConvergenceError, match="lost its stiffness on symmetric strains"):
            prestressed.compute(frictionless, fields=False)
    else:
        soft = prestressed.compute(frictionless, fields=False)
        gap = hard.stiffness_voigt - soft.stiffness_voigt
        assert int(soft.result["symmetric_space"]) == 1
        assert np.linalg.eigvalsh(gap).min() > -1e-10 * np.abs(hard.stiffness_voigt).max()
        assert np.linalg.eigvalsh(soft.stiffness_voigt).min() > 0
    with pytest.raises(ParameterError, match="relax_rotation"):
        SelfConsistentCalculator(linear, prestress=True, relax_rotation=True).compute(contacts)
    with pytest.raises(ParameterError, match="prestress needs the contact forces"):
        SelfConsistentCalculator(LinearContactLaw(1.0, 0.5), prestress=True).compute(contacts)


def test_prestressed_tangential_stiffness_makes_the_pair_hessian():
    from granmod.laws import contact_stiffness_tensors
    from granmod.prestress import prestressed_tangential_stiffness

    rng = np.random.default_rng(0)
    branch = rng.normal(size=(20, 3))
    kn, ks, f = rng.uniform(1, 2, 20), rng.uniform(0, 1, 20), rng.uniform(0, 0.1, 20)
    normals = branch / np.linalg.norm(branch, axis=1)[:, None]
    lowered = prestressed_tangential_stiffness(ks, f, branch)
    K_plus_G = contact_stiffness_tensors(normals, kn, ks) + pair_hessian(branch, 0.0, f)
    np.testing.assert_allclose(
        contact_stiffness_tensors(normals, kn, lowered), K_plus_G, atol=1e-14
    )


def test_prestressed_krylov_refuses_single_precision(small_pressed):
    """Prestressed products go through the assembled matrix (geometric stiffness included):
    single-precision iterations are refused, naming the option; "auto" iterates in double."""
    from granmod.errors import ParameterError

    packing, law = small_pressed
    contacts, linear = law.apply(packing)
    with pytest.raises(ParameterError, match="precision"):
        _krylov(linear, contacts, rtol=1e-2, precision="single")
    auto = _krylov(linear, contacts, rtol=1e-2)
    assert str(auto.result["precision"].values) == "double"
