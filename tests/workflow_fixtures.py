"""Shared helpers of the workflow tests: result datasets without the solvers."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from granmod.laws import LinearContactLaw
from granmod.results import CalculationOutput, build_result, load_cases

ROOT = Path(__file__).resolve().parents[1]
SCALE = {"discrete": 0.7, "uniform": 1.0, "local": 0.85, "sc": 0.75}


def affine_result(packing, method, ks_kn, *, fields=True, kn=1750.0, scale=None):
    """A result dataset with the uniform-strain stiffness scaled by SCALE[method]."""
    law = LinearContactLaw.from_ratio(kn, ks_kn, unit="kN/m")
    d = packing.dim
    l = packing.branch_vectors
    K = law.tensors(packing)
    f = SCALE[method] if scale is None else scale
    C = f * np.einsum("ci,cjm,ck->ijkm", l, K, l).reshape(d * d, d * d) / packing.volume
    out = CalculationOutput(stiffness=C, diagnostics={"wall_time": 0.01 * f})
    if method == "sc":
        out.diagnostics["iterations"] = 7
    if method == "discrete":
        out.diagnostics.update(time_solve=0.002 * ks_kn, solver="pardiso")
    names = None
    if fields:
        names, eps = load_cases(d)
        delta = f * np.einsum("ck,Lkm->Lcm", l, eps)
        n = packing.normals
        t = np.stack([-n[:, 1], n[:, 0]], 1)
        vol = packing.particle_volumes * (packing.volume / packing.particle_volumes.sum())
        sig = (eps.reshape(len(names), d * d) @ C.T).reshape(len(names), d, d)
        wobble = 1.0 + 0.1 * np.sin(np.arange(packing.n_particles))
        cs = sig[:, None] * wobble[None, :, None, None]
        out.fields = {
            "applied_strain": eps,
            "cell_volume": vol,
            "cell_stress": cs,
            "cell_strain": np.broadcast_to(eps[:, None], cs.shape).copy(),
            "normal_displacement": np.einsum("Lcm,cm->Lc", delta, n),
            "tangential_displacement": np.einsum("Lcm,cm->Lc", delta, t),
        }
    ds = build_result(out, packing, law, method, names)
    ds.attrs.update(
        scene="A",
        seed=1,
        ks_kn=float(ks_kn),
        packing_void_ratio=packing.void_ratio,
        packing_coordination=packing.coordination,
        packing_n_rattlers=0,
    )
    return ds
