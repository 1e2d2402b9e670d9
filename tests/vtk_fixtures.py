"""Packings and synthetic result datasets for the VTK tests and the benchmark.

The results are built with :func:`granmod.results.build_result` from fields of the right
shapes: contact forces and cell stresses of the affine (uniform-strain) displacement field,
so that the pictures look like stress fields, plus per-method perturbations so that the
estimates differ from the "discrete" one. They are NOT the calculators' results.
"""

from __future__ import annotations

import numpy as np

from granmod import Packing
from granmod.laws import LinearContactLaw
from granmod.results import CalculationOutput, build_result, load_cases


def synthetic_result(packing: Packing, method: str, seed: int = 0, noise: float = 0.2):
    """A result dataset with every field the VTK export reads (synthetic values)."""
    rng = np.random.default_rng(seed)
    law = LinearContactLaw(kn=1.0e5, ks=0.5e5, unit="N/m")
    d, n, m = packing.dim, packing.n_particles, packing.n_contacts
    names, eps = load_cases(d)
    L = len(names)
    l = packing.branch_vectors
    K = law.tensors(packing)
    delta = np.einsum("lij,ci->lcj", eps, l)
    delta = delta * (1.0 + noise * rng.standard_normal((L, m, 1)))
    f = np.einsum("cjk,lck->lcj", K, delta)
    nrm = packing.normals
    V = packing.volume
    vcell = packing.particle_volumes * (packing.volume / packing.particle_volumes.sum())
    a, b = packing.contacts[:, 0], packing.contacts[:, 1]
    lf = 0.5 * np.einsum("ci,lcj->lcij", l, f)
    sig = np.zeros((L, n, d, d))
    np.add.at(sig, (slice(None), a), lf)
    np.add.at(sig, (slice(None), b), lf)
    sig /= vcell[None, :, None, None]
    C = np.einsum("ci,cjl,ck->ijkl", l, K, l).reshape(d * d, d * d) / V
    fields = {
        "applied_strain": eps,
        "mean_stress": np.einsum("ci,lcj->lij", l, f) / V,
        "cell_volume": vcell,
        "cell_stress": sig,
        "cell_strain": eps[:, None] * (1.0 + noise * rng.standard_normal((L, n, 1, 1))),
        "displacement": 1e-3 * rng.standard_normal((L, n, d)),
        "rotation": 1e-3 * rng.standard_normal((L, n, 1 if d == 2 else 3)),
        "relative_displacement": delta,
        "normal_displacement": np.einsum("lcj,cj->lc", delta, nrm),
        "contact_force": f,
        "normal_force": np.einsum("lcj,cj->lc", f, nrm),
        "energy": 0.5 * np.einsum("lcj,lcj->l", delta, f),
    }
    if d == 2:
        t = np.stack([-nrm[:, 1], nrm[:, 0]], axis=1)
        fields["tangential_displacement"] = np.einsum("lcj,cj->lc", delta, t)
        fields["tangential_force"] = np.einsum("lcj,cj->lc", f, t)
    else:
        fields["tangential_displacement"] = np.linalg.norm(
            delta - fields["normal_displacement"][..., None] * nrm, axis=2
        )
        fields["tangential_force"] = np.linalg.norm(
            f - fields["normal_force"][..., None] * nrm, axis=2
        )
    if method == "sc":
        fields["concentration"] = np.eye(d * d)[None] + 0.1 * rng.standard_normal(
            (n, d * d, d * d)
        )
    out = CalculationOutput(stiffness=C, fields=fields, diagnostics={"synthetic": True})
    return build_result(out, packing, law, method, load_names=names)


def synthetic_results(packing: Packing, methods=("discrete", "uniform", "sc")):
    """``{method: dataset}``; "discrete" is the noise-free affine field."""
    return {
        m: synthetic_result(packing, m, seed=k, noise=0.0 if m == "discrete" else 0.2)
        for k, m in enumerate(methods)
    }
