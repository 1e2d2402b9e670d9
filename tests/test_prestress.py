"""The geometric stiffness of compressed contacts against the Hessian of the Hertz energy."""

from __future__ import annotations

import numpy as np
import pytest

from granmod.laws import HertzMindlinLaw, hertz_energy, hertz_normal_force
from granmod.prestress import pair_hessian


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
