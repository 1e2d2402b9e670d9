"""Reference cell tensors of the estimates tests (eqns 18/28 particle by particle)."""

from __future__ import annotations

import numpy as np

from granmod.packing import Packing


def reference_cell_tensors(packing: Packing, kn: float, ks: float, relax: str):
    """Cell tensors by the direct definition, one particle at a time (slow, obvious).

    For each particle: list its ends (l to the neighbour, arm r = l R_p/(R_p+R_q)); the
    relative displacement is ``delta = eps^T l - J q``; ``C = (F - T A^+ T^T)/(2V)``.
    Returns (C (N, d², d²), G (N, nq, d²)).
    """
    d = packing.dim
    l_all = packing.branch_vectors
    R = packing.radii
    vol = packing.particle_volumes * packing.volume / packing.particle_volumes.sum()
    Cs, Gs = [], []
    for p in range(packing.n_particles):
        ends = []
        for c, (a, b) in enumerate(packing.contacts):
            if a == p:
                ends.append((l_all[c], R[a] / (R[a] + R[b]), R[a]))
            if b == p:
                ends.append((-l_all[c], R[b] / (R[a] + R[b]), R[b]))
        nq = d if relax != "rotation" else (d + (1 if d == 2 else 3))
        F = np.zeros((d * d, d * d))
        A = np.zeros((nq, nq))
        T = np.zeros((d * d, nq))
        for l, lam, Rp in ends:
            nvec = l / np.linalg.norm(l)
            K = kn * np.outer(nvec, nvec) + ks * (np.eye(d) - np.outer(nvec, nvec))
            # L: (d, d²) with (L eps)_j = eps_kj l_k
            L = np.zeros((d, d * d))
            for k in range(d):
                for j in range(d):
                    L[j, k * d + j] = l[k]
            J = np.zeros((d, nq))
            J[:, :d] = np.eye(d)
            if relax == "rotation":
                r = lam * l
                if d == 2:
                    J[:, 2] = np.array([-r[1], r[0]]) / Rp  # w x r for w = R w / R
                else:
                    for s in range(3):
                        e = np.zeros(3)
                        e[s] = 1.0
                        J[:, 3 + s] = np.cross(e, r) / Rp
            F += L.T @ K @ L
            A += J.T @ K @ J
            T += L.T @ K @ J
        if relax == "none":
            G = np.zeros((nq, d * d))
        else:
            G = np.linalg.pinv(A, rcond=1e-10, hermitian=True) @ T.T
        C = (F - T @ G) / (2 * vol[p])
        Cs.append(C)
        Gs.append(G)
    return np.array(Cs), np.array(Gs)
