"""Cell tensors of the micromechanical estimates (eqns 17-28), for every particle at once.

Every particle ``n`` is a cell. Each contact ``c = (a, b)`` is counted from both of its
particles ("ends"), with the branch vector ``l`` pointing from the particle to its
neighbour: ``l`` for ``a`` and ``-l`` for ``b`` (a bond to a particle's own periodic image
contributes both ends to that particle).

The local model of a cell
-------------------------
The neighbours of ``n`` follow the mean strain (affine); ``n`` itself relaxes a fluctuation
``q`` so that its spring energy is least. At an end of ``n`` the relative displacement of the
neighbour with respect to ``n`` is (eqns 12b, 23, with ``eps_kl = d phi_l / d x_k``)

    ``delta_j = eps_kj l_k - (J q)_j``,

with ``J q = u~`` (the paper: translation only, force equilibrium eqn 15a) or
``J q = u~ + w~ x r`` (``relax="rotation"``: translation and rotation, force and moment
equilibrium eqns 15a and 16), ``r = l R_n / (R_n + R_m)`` the arm to the contact point. The
rotation unknown is scaled by the particle radius (``q = (u~, R_n w~)``) so that every block
of the local system has the units of a stiffness. Minimising
``1/2 sum_m delta K delta`` over ``q`` gives ``A q = T^T eps`` with

    ``A = sum_m J^T K J``,  ``T_(ij),r = sum_m l_i (K J)_jr``,
    ``F_(ij),(kl) = sum_m l_i K_jl l_k``,

so ``q = G eps``, ``G = A^+ T^T`` (translation rows: ``Gamma_jkl`` of eqn 18) and the cell
stiffness (eqn 28 with eqn 27, ``sigma^n = (1/2V^n) sum_m l f``)

    ``C^n = (F - T A^+ T^T) / (2 V^n)``.

The first term alone (``relax="none"``) is the uniform-strain cell tensor. ``C^n`` is the
Schur complement of the cell's energy: major-symmetric (eqn 29b), positive semi-definite,
and never above its first term (uniform >= local, cell by cell). Eqn 29a
(``C_ijkl = C_ilkj``) holds for the first term only: the second couples different contacts
through ``Gamma`` and breaks it (tested).

Rule for a singular ``A`` (``sum_m K^{nm}`` of eqn 18)
-------------------------------------------------------
A particle with no contacts, one contact, only parallel contacts with ``Ks = 0``, or (with
``relax="rotation"``) ``Ks = 0`` has a singular ``A``. The rule is the **pseudo-inverse**:
eigen-directions of ``A`` with eigenvalue ``<= pinv_rtol * lambda_max(A)`` (default
``1e-10``) carry no force and are left free. Because ``T^T eps`` always lies in the range of
``A`` (each ``K`` is positive semi-definite), this is the exact least-energy relaxation when
those eigenvalues are exactly zero, and it is continuous in ``Ks -> 0`` (a dropped eigenvalue
``lambda`` changes ``C^n`` by ``O(lambda)``). A particle without contacts is a void cell,
``C^n = 0``; a particle with a single contact can translate freely along it: ``C^n = 0`` too.
The counts are reported (``n_singular_cells``, ``n_void_cells``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError
from .laws import LinearContactLaw
from .network import ContactNetwork, affine_relative_displacements, end_incidence
from .packing import Packing
from .prestress import prestressed_tangential_stiffness

Relax = Literal["none", "translation", "rotation"]
#: Default relative eigenvalue cut of the pseudo-inverse of ``sum_m K``.
PINV_RTOL = 1e-10


# ------------------------------------------------------------------ small batched algebra
# Stacks of small matrices are kept "batch last", (k, k, N): every elementary step is then a
# long vector operation (numpy's batched LAPACK/matmul on (N, k, k) pays a per-matrix
# overhead that dominates for k <= 9: 0.5-1 s per operation at N = 10**6).
def bl_inverse(a: NDArray[np.float64], overwrite: bool = False) -> NDArray[np.float64]:
    """Inverse of a batch-last stack ``(k, k, N)`` of symmetric positive definite matrices.

    Gauss-Jordan elimination without pivoting (stable for SPD matrices), in place on a copy
    (or on ``a`` itself with ``overwrite``). A non-positive pivot gives ``inf``/``nan``: the
    caller checks.
    """
    if not overwrite:  # a C-ordered copy: the batch axis contiguous (5x faster than a view's)
        a = np.array(a, dtype=float, order="C")
    k = a.shape[0]
    for p in range(k):
        piv = a[p, p].copy()
        a[p, p] = 1.0
        a[p] /= piv
        f = a[:, p].copy()
        f[p] = 0.0
        a[:, p] = 0.0
        a[p, p] = 1.0 / piv
        a -= f[:, None, :] * a[p][None, :, :]
    return a


def bl_matmul(x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
    """Batch-last product ``(a, r, N) @ (r, b, N) -> (a, b, N)``."""
    out = x[:, 0, None, :] * y[None, 0, :, :]
    for r in range(1, x.shape[1]):
        out += x[:, r, None, :] * y[None, r, :, :]
    return out


def batched_inverse(A: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of a stack ``(N, k, k)`` of SPD matrices (see :func:`bl_inverse`)."""
    return np.moveaxis(bl_inverse(np.moveaxis(A, 0, -1)), -1, 0)


def bl_pinv_psd(
    a: NDArray[np.float64], rtol: float = PINV_RTOL
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Pseudo-inverse of a batch-last stack ``(k, k, N)`` of symmetric PSD matrices.

    Eigenvalues ``<= rtol * lambda_max`` count as zero. Matrices certainly well conditioned
    (``tr(A) tr(A^-1) < 1 / rtol``, which bounds the condition number) are inverted by
    :func:`bl_inverse`; only the others go through ``numpy.linalg.eigh``.

    Returns
    -------
    pinv : (k, k, N) array
    singular : (N,) bool array
        Whether the matrix was rank deficient at ``rtol``.
    """
    tr = np.einsum("iin->n", a)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        out = bl_inverse(a)
        bound = tr * np.einsum("iin->n", out)
    good = np.isfinite(bound) & (bound > 0) & (bound * rtol < 1.0) & (tr > 0)
    if not good.all():
        out[..., ~good] = 0.0
    rest = np.flatnonzero(~good & (tr > 0))
    singular = ~good
    if rest.size:
        w, v = np.linalg.eigh(np.moveaxis(a[..., rest], -1, 0))
        cut = rtol * np.maximum(w[:, -1:], 0.0)
        keep = w > cut
        winv = np.where(keep, 1.0 / np.where(keep, w, 1.0), 0.0)
        out[..., rest] = np.einsum("nik,nk,njk->ijn", v, winv, v, optimize=True)
        singular[rest] = ~keep.all(axis=1)
    return out, singular


def batched_pinv_psd(
    A: NDArray[np.float64], rtol: float = PINV_RTOL
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Pseudo-inverse of a stack ``(N, k, k)`` of symmetric PSD matrices (:func:`bl_pinv_psd`)."""
    out, singular = bl_pinv_psd(np.moveaxis(A, 0, -1), rtol)
    return np.moveaxis(out, -1, 0), singular


# ------------------------------------------------------------------------- cell volumes
def cell_volumes(
    packing: Packing, method: Literal["paper", "laguerre"] = "paper"
) -> NDArray[np.float64]:
    """Volume ``V^n`` of every cell (area in 2D).

    Parameters
    ----------
    packing : Packing
    method : {"paper", "laguerre"}
        ``"paper"``: ``V^n = V_s^n (1 + e)`` with ``e`` the void ratio of the packing, so
        that ``sum V^n = V`` (the paper's choice, default); with overlapping particles
        ``1 + e`` is taken as ``V / sum V_s^n``, so that the cells still fill the cell.
        ``"laguerre"``: the volume of the particle's Laguerre (radical Voronoi) cell
        (:func:`granmod.tessellation.laguerre_volumes`).

    Returns
    -------
    (N,) array
        Cell volumes in ``length_unit**d``.
    """
    if method == "paper":
        return packing.particle_volumes * (packing.volume / packing.particle_volumes.sum())
    if method == "laguerre":
        try:
            from .tessellation import laguerre_volumes
        except ImportError as exc:  # pragma: no cover - depends on the vtk branch
            raise ParameterError(
                f"cell_volume='laguerre' needs granmod.tessellation.laguerre_volumes: {exc}"
            ) from None
        vol = np.asarray(laguerre_volumes(packing), dtype=float)
        if vol.shape != (packing.n_particles,) or np.any(vol <= 0):
            raise ParameterError("laguerre_volumes returned non-positive or misshaped volumes")
        return vol
    raise ParameterError(f"cell_volume must be 'paper' or 'laguerre', got {method!r}")


# ------------------------------------------------------------------------- cell tensors
class CellAverage:
    """Shared by the cell-tensor sets: ``stiffness`` (N, d², d²) and ``volumes`` (N,)."""

    stiffness: NDArray[np.float64]
    volumes: NDArray[np.float64]

    @property
    def dim(self) -> int:
        """Spatial dimension."""
        return math.isqrt(self.stiffness.shape[-1])

    @property
    def effective_stiffness(self) -> NDArray[np.float64]:
        """Eqn 34: ``(1/V) sum_n V^n C^n`` (d² x d²), ``V = sum_n V^n``."""
        w = self.volumes / self.volumes.sum()
        return np.einsum("n,nab->ab", w, self.stiffness)

    def cell_fields(self, cell_strains: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
        """The cell fields of (L, N, d, d) cell strains ``eps^n``.

        ``cell_volume``, ``cell_stiffness``, ``cell_strain``, the cell stress
        ``sigma^n = C^n eps^n`` (eqn 26; ``cell_stress``, (L, N, d, d)) and its volume
        average (eqn 30; ``mean_stress``, (L, d, d)).
        """
        d = self.dim
        L, n = cell_strains.shape[:2]
        e = cell_strains.reshape(L, n, d * d)
        sig = np.einsum("nab,Lnb->Lna", self.stiffness, e, optimize=True).reshape(L, n, d, d)
        w = self.volumes / self.volumes.sum()
        return {
            "cell_volume": self.volumes,
            "cell_stiffness": self.stiffness,
            "cell_strain": np.array(cell_strains),
            "cell_stress": sig,
            "mean_stress": np.einsum("n,Lnij->Lij", w, sig),
        }


@dataclass(frozen=True, eq=False)
class CellTensors(CellAverage):
    """The cell tensors of a packing (eqns 18, 28), one per particle.

    Attributes
    ----------
    stiffness : (N, d², d²) array
        ``C^n`` on the non-symmetric strain space (index ``k * d + l``): eqn 28 in full for
        ``relax="translation"``, its first term for ``relax="none"``, the rotation-relaxed
        tensor for ``relax="rotation"``. Units of the law over ``length**(d-2)``.
    affine_stiffness : (N, d², d²) array
        First term of eqn 28, ``sum_m l_i K_jl l_k / (2 V^n)``.
    volumes : (N,) array
        Cell volumes ``V^n``.
    relaxation : (N, nq, d²) array
        ``G`` with ``q = G eps``: ``q = (u~, R w~)`` the particle's own fluctuation for a
        cell strain ``eps`` (``nq = d``, or ``d`` plus the rotation components).
    relax : str
        ``"none"``, ``"translation"`` or ``"rotation"``.
    singular : (N,) bool array
        Cells whose ``A = sum_m J^T K J`` was rank deficient (pseudo-inverse rule).
    void : (N,) bool array
        Cells without contacts (``C^n = 0``).
    kn, ks : (M,) arrays
        Normal and tangential stiffness of every contact (kept for the contact forces).
    radii : (N,) array
        Particle radii (scale of the rotation unknown).
    """

    stiffness: NDArray[np.float64]
    affine_stiffness: NDArray[np.float64]
    volumes: NDArray[np.float64]
    relaxation: NDArray[np.float64]
    relax: str
    singular: NDArray[np.bool_]
    void: NDArray[np.bool_]
    kn: NDArray[np.float64]
    ks: NDArray[np.float64]
    radii: NDArray[np.float64]

    @property
    def gamma(self) -> NDArray[np.float64]:
        """(N, d, d, d) ``Gamma^n_jkl`` of eqn 18 (translation: ``u~_j = Gamma_jkl eps_kl``).

        For ``relax="rotation"`` this is the translation part of the joint relaxation.
        """
        n, d = self.relaxation.shape[0], self.dim
        return self.relaxation[:, :d].reshape(n, d, d, d)

    @property
    def rotation_gamma(self) -> NDArray[np.float64] | None:
        """(N, r, d, d) rotation fluctuation per unit strain (rad), ``w~ = . eps``; or None."""
        if self.relax != "rotation":
            return None
        n, d = self.relaxation.shape[0], self.dim
        rot = self.relaxation[:, d:] / self.radii[:, None, None]
        return rot.reshape(n, rot.shape[1], d, d)

    @property
    def n_singular(self) -> int:
        """Number of cells handled by the pseudo-inverse rule (void cells included)."""
        return int(self.singular.sum())

    @property
    def n_void(self) -> int:
        """Number of cells without contacts."""
        return int(self.void.sum())


def _incidence(packing: Packing, signed: bool) -> sp.csc_matrix:
    """(N, M) matrix summing a per-contact quantity over both ends (sign -1 at ``b``)."""
    a, b = packing.contacts[:, 0], packing.contacts[:, 1]
    return end_incidence(a, b, packing.n_particles, signed)


def _rotation_arms(packing: Packing) -> NDArray[np.float64]:
    """(M, d, r) rotation arm ``j`` of every contact (:attr:`ContactNetwork.rotation_arm`).

    At end ``e`` of particle ``p`` (sign ``s_e = +1`` at ``a``, ``-1`` at ``b``), the radius-
    scaled rotation ``R w`` moves the contact point by ``s_e j (R w)``.
    """
    return ContactNetwork.from_packing(packing, rotations=True).rotation_arm


def _sym_moments(n: NDArray[np.float64], order: int) -> tuple[list, dict]:
    """Unique components of ``n^{(x) order}`` per contact and the map index tuple -> column."""
    d = n.shape[1]
    combos = list(itertools.combinations_with_replacement(range(d), order))
    cols = []
    for c in combos:
        v = n[:, c[0]].copy()
        for i in c[1:]:
            v *= n[:, i]
        cols.append(v)
    return cols, {c: i for i, c in enumerate(combos)}


#: Contacts per block when building the per-contact columns (keeps temporaries in cache).
_BLOCK = 1 << 15


def _per_particle(inc: sp.csc_matrix, columns, ncol: int) -> NDArray[np.float64]:
    """Sum per-contact columns over the contact ends: (ncol, N), batch last.

    ``columns(sl)`` returns the list of ``ncol`` column values for the contacts ``sl``;
    they are written block by block into one (M, ncol) array, then summed by one sparse
    product with the incidence matrix ``inc``.
    """
    m = inc.shape[1]
    X = np.empty((m, ncol))
    for s in range(0, m, _BLOCK):
        sl = slice(s, min(s + _BLOCK, m))
        cols = columns(sl)
        for c, v in enumerate(cols):
            X[sl, c] = v
    return np.ascontiguousarray((inc @ X).T)


def _moment_columns(
    l: NDArray[np.float64], kn: NDArray[np.float64], ks: NDArray[np.float64], order: int
) -> list:
    """Per-contact columns of the moments of eqn 28 (see :func:`cell_tensors`, Notes).

    ``order="even"``-type lists are built by the caller; this returns, for a block of
    contacts, ``Ks l_i l_k`` (i <= k), ``(Kn - Ks)|l|^2 n^4`` (distinct components) for
    ``order == 4``; ``Ks``, ``(Kn - Ks) n^2`` for ``order == 2``; ``Ks l_i``,
    ``(Kn - Ks)|l| n^3`` for ``order == 3``.
    """
    dist = np.sqrt(np.einsum("ci,ci->c", l, l))
    nrm = l / dist[:, None]
    dk = kn - ks
    if order == 4:
        l2, _ = _sym_moments(l, 2)
        n4, _ = _sym_moments(nrm, 4)
        w = dk * dist**2
        return [ks * c for c in l2] + [w * c for c in n4]
    if order == 2:
        n2, _ = _sym_moments(nrm, 2)
        return [ks] + [dk * c for c in n2]
    n3, _ = _sym_moments(nrm, 3)
    w = dk * dist
    return [ks * l[:, i] for i in range(l.shape[1])] + [w * c for c in n3]


def cell_tensors(
    packing: Packing,
    law: LinearContactLaw,
    *,
    relax: Relax = "translation",
    cell_volume: Literal["paper", "laguerre"] = "paper",
    volumes: ArrayLike | None = None,
    pinv_rtol: float = PINV_RTOL,
    contact_forces: ArrayLike | None = None,
) -> CellTensors:
    """Cell stiffness ``C^n`` (eqn 28), ``Gamma^n`` (eqn 18) and volumes of every particle.

    Parameters
    ----------
    packing : Packing
    law : LinearContactLaw
        Contact stiffnesses; ``Ks/Kn > 1`` warns (:class:`~granmod.errors.PhysicalRangeWarning`).
    relax : {"none", "translation", "rotation"}
        What the particle relaxes with its neighbours held affine: nothing (first term of
        eqn 28, uniform strain), its translation (eqn 28 in full, the paper), or its
        translation and rotation (force and moment equilibrium, eqns 15a and 16).
    cell_volume : {"paper", "laguerre"}
        See :func:`cell_volumes`.
    volumes : (N,) array_like, optional
        Explicit cell volumes (override ``cell_volume``).
    pinv_rtol : float
        Relative eigenvalue cut of the pseudo-inverse of ``A`` (module docstring).
    contact_forces : (M,) array_like, optional
        Compressive normal forces of the contacts (prestress): their geometric stiffness
        joins each contact's, ``Ks -> Ks - f/|l|``
        (:func:`granmod.prestress.prestressed_tangential_stiffness`; exact where the
        contact point moves with the centres, so only with ``relax`` ``"none"`` or
        ``"translation"``; docs/theory.md §4.6). ``kn``, ``ks`` of the result are then the
        prestressed ones.

    Returns
    -------
    CellTensors

    Notes
    -----
    With ``K = Ks I + (Kn - Ks) n n`` the sums reduce to moments over the contacts of each
    particle: ``F_ijkl = d_jl sum Ks l_i l_k + sum (Kn - Ks) |l|^2 n_i n_j n_k n_l``,
    ``A = I sum Ks + sum (Kn - Ks) n n``, ``T_(ij)r = d_jr sum s Ks l_i +
    sum s (Kn - Ks) |l| n_i n_j n_r``, and ``K j = Ks j`` for the rotation arms. Only the
    distinct components of the symmetric moments are summed (one sparse product), and the
    per-particle algebra runs batch-last (see :func:`bl_inverse`).

    Examples
    --------
    >>> from granmod.lattices import square
    >>> from granmod.laws import LinearContactLaw
    >>> ct = cell_tensors(square(), LinearContactLaw(1.0, 0.5))
    >>> float(ct.effective_stiffness[0, 0])  # C_xxxx = Kn
    1.0
    """
    if relax not in ("none", "translation", "rotation"):
        raise ParameterError(f"relax must be 'none', 'translation' or 'rotation', got {relax!r}")
    if not (np.isfinite(pinv_rtol) and 0 <= pinv_rtol < 1):
        raise ParameterError(f"pinv_rtol must be in [0, 1), got {pinv_rtol}")
    n = packing.n_particles
    kn, ks = law.per_contact(packing)  # warns on Ks/Kn > 1
    if contact_forces is not None:
        if relax == "rotation":
            raise ParameterError(
                "prestress acts on the centres' motion: cell tensors with relax='rotation' "
                "(relax_rotation=true) do not take it"
            )
        ks = prestressed_tangential_stiffness(ks, contact_forces, packing.branch_vectors)
    vol = checked_cell_volumes(packing, cell_volume, volumes)
    void = np.bincount(packing.contacts.ravel(), minlength=n) == 0
    half_v = 0.5 / vol
    moments = _ParticleMoments(packing, kn, ks, relax)
    F = moments.affine_tensor()
    affine = np.ascontiguousarray(np.moveaxis(F * half_v, -1, 0))
    if relax == "none":
        zero = np.zeros((n, packing.dim, packing.dim**2))
        return CellTensors(
            affine, affine, vol, zero, relax, void.copy(), void, kn, ks, packing.radii.copy()
        )
    A, T = moments.relaxation_blocks()
    Ainv, singular = bl_pinv_psd(A, pinv_rtol)
    G = bl_matmul(Ainv, np.swapaxes(T, 0, 1))  # (nq, d², N)
    C = (F - bl_matmul(T, G)) * half_v
    C = 0.5 * (C + np.swapaxes(C, 0, 1))
    return CellTensors(
        np.ascontiguousarray(np.moveaxis(C, -1, 0)),
        affine,
        vol,
        np.ascontiguousarray(np.moveaxis(G, -1, 0)),
        relax,
        singular | void,
        void,
        kn,
        ks,
        packing.radii.copy(),
    )


def checked_cell_volumes(
    packing: Packing, cell_volume: Literal["paper", "laguerre"], volumes: ArrayLike | None
) -> NDArray[np.float64]:
    """(N,) cell volumes: the explicit ``volumes`` (checked), else :func:`cell_volumes`."""
    if volumes is None:
        return cell_volumes(packing, cell_volume)
    n = packing.n_particles
    vol = np.asarray(volumes, dtype=float)
    if vol.shape != (n,) or np.any(~np.isfinite(vol)) or np.any(vol <= 0):
        raise ParameterError(f"volumes must be {n} positive numbers, got shape {vol.shape}")
    return vol


class _ParticleMoments:
    """The contact moments of eqn 28 summed per particle, and the blocks built from them.

    The even moments (``sum Ks l l``, ``sum (Kn - Ks) |l|^2 nnnn``, ``sum Ks``, ``sum (Kn -
    Ks) n n`` and the rotation-arm terms) go through the unsigned incidence, the odd ones
    (``sum s Ks l``, ``sum s (Kn - Ks) |l| nnn``, ``sum s Ks j``) through the signed one, each
    in one sparse product over the distinct components of the symmetric moments.
    """

    def __init__(
        self,
        packing: Packing,
        kn: NDArray[np.float64],
        ks: NDArray[np.float64],
        relax: str,
    ) -> None:
        d = packing.dim
        self.packing, self.kn, self.ks, self.relax, self.d = packing, kn, ks, relax, d
        self.l = packing.branch_vectors
        self.maps = {k: _sym_moments(np.zeros((0, d)), k)[1] for k in (2, 3, 4)}
        self.r = 0 if relax != "rotation" else (1 if d == 2 else 3)
        self.arms = _rotation_arms(packing) if relax == "rotation" else None
        n2s, n4s, r = len(self.maps[2]), len(self.maps[4]), self.r
        n_even = n2s + n4s + (0 if relax == "none" else 1 + n2s) + r * r + d * d * r
        self.even = _per_particle(_incidence(packing, signed=False), self._even_columns, n_even)

    def _even_columns(self, sl: slice) -> list[NDArray[np.float64]]:
        l, kn, ks, d, r = self.l[sl], self.kn[sl], self.ks[sl], self.d, self.r
        cols = _moment_columns(l, kn, ks, 4)
        if self.relax != "none":
            cols += _moment_columns(l, kn, ks, 2)
        if self.arms is not None:
            jr = self.arms[sl]
            cols += list(np.einsum("c,cjs,cjr->src", ks, jr, jr).reshape(r * r, -1))
            cols += list(np.einsum("c,ci,cjr->ijrc", ks, l, jr).reshape(d * d * r, -1))
        return cols

    def _odd_columns(self, sl: slice) -> list[NDArray[np.float64]]:
        cols = _moment_columns(self.l[sl], self.kn[sl], self.ks[sl], 3)
        if self.arms is not None:
            arm_k = self.ks[sl, None, None] * self.arms[sl]
            cols += list(np.moveaxis(arm_k, 0, -1).reshape(self.d * self.r, -1))
        return cols

    def affine_tensor(self) -> NDArray[np.float64]:
        """(d², d², N) ``F_ijkl = d_jl sum Ks l_i l_k + sum (Kn - Ks) |l|^2 n_i n_j n_k n_l``."""
        d, n = self.d, self.packing.n_particles
        n2s, n4s = len(self.maps[2]), len(self.maps[4])
        S2, Q4 = self.even[:n2s], self.even[n2s : n2s + n4s]
        F = np.zeros((d * d, d * d, n))
        for i, j, k, m_ in itertools.product(range(d), repeat=4):
            v = Q4[self.maps[4][tuple(sorted((i, j, k, m_)))]]
            if j == m_:
                v = v + S2[self.maps[2][tuple(sorted((i, k)))]]
            F[i * d + j, k * d + m_] = v
        return F

    def relaxation_blocks(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``A`` (nq, nq, N), each particle's own stiffness, and ``T`` (d², nq, N), its coupling.

        Over the particle's translation (and rotation) unknowns, ``nq = d + r``; ``T`` couples
        them to the strain.
        """
        d, r, n = self.d, self.r, self.packing.n_particles
        n2s, n3s, n4s = len(self.maps[2]), len(self.maps[3]), len(self.maps[4])
        ie = n2s + n4s
        s0, N2 = self.even[ie], self.even[ie + 1 : ie + 1 + n2s]
        ie += 1 + n2s
        nq = d + r
        A = np.zeros((nq, nq, n))
        for j, r_ in itertools.product(range(d), repeat=2):
            A[j, r_] = N2[self.maps[2][tuple(sorted((j, r_)))]] + (s0 if j == r_ else 0.0)
        signed = _incidence(self.packing, signed=True)
        O = _per_particle(signed, self._odd_columns, d + n3s + d * r)
        m1, O3 = O[:d], O[d : d + n3s]
        T = np.zeros((d * d, nq, n))
        for i, j, r_ in itertools.product(range(d), repeat=3):
            v = O3[self.maps[3][tuple(sorted((i, j, r_)))]]
            T[i * d + j, r_] = v + m1[i] if j == r_ else v
        if self.arms is not None:
            Auw = O[d + n3s :].reshape(d, r, n)
            A[:d, d:] = Auw
            A[d:, :d] = np.swapaxes(Auw, 0, 1)
            A[d:, d:] = self.even[ie : ie + r * r].reshape(r, r, n)
            ie += r * r
            T[:, d:] = self.even[ie : ie + d * d * r].reshape(d * d, r, n)
        return A, T


# ------------------------------------------------------------------------ contact fields
def _as_cell_strains(strains: ArrayLike, n: int, d: int) -> NDArray[np.float64]:
    e = np.asarray(strains, dtype=float)
    if e.ndim == 3 and e.shape[1:] == (d, d):
        return np.broadcast_to(e[:, None], (e.shape[0], n, d, d))
    if e.ndim == 4 and e.shape[1:] == (n, d, d):
        return e
    raise ParameterError(
        f"strains must have shape (L, {d}, {d}) or (L, {n}, {d}, {d}), got {e.shape}"
    )


def particle_fluctuations(
    cells: CellTensors, strains: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Each particle's own fluctuation ``q = G eps^n`` for (L, N, d, d) or (L, d, d) strains.

    Returns ``(u~ (L, N, d), w~ (L, N, r) in rad or None)``.
    """
    n, d = cells.stiffness.shape[0], cells.dim
    e = _as_cell_strains(strains, n, d).reshape(-1, n, d * d)
    q = np.einsum("nqa,Lna->Lnq", cells.relaxation, e, optimize=True)
    u = q[..., :d]
    w = q[..., d:] / cells.radii[None, :, None] if cells.relax == "rotation" else None
    return u, w


def contact_relative_displacements(
    packing: Packing, cells: CellTensors, strains: ArrayLike
) -> NDArray[np.float64]:
    """Contact relative displacements (eqn 23), the mean of the two cell estimates.

    Cell ``n`` estimates the displacement of its neighbour relative to itself as
    ``delta_j = eps^n_kj l_k - (J q^n)_j`` with ``l`` pointing to the neighbour (eqn 23;
    ``q^n = G eps^n``). For contact ``c = (a, b)`` the estimate of ``a`` is taken as is and
    that of ``b`` with its sign reversed, so both give ``b`` relative to ``a``; the result is
    their mean:

        ``delta = 1/2 [(eps^a + eps^b)^T l - u~^a + u~^b - j (R_a w~^a + R_b w~^b)]``.

    With it the mean stress ``(1/V) sum_c l (K delta)`` equals the volume average of the
    cell stresses of eqn 27.

    Parameters
    ----------
    packing : Packing
    cells : CellTensors
    strains : (L, d, d) or (L, N, d, d) array_like
        Mean strain (the same in every cell) or cell strains ``eps^n``.

    Returns
    -------
    (L, M, d) array
    """
    d, n = packing.dim, packing.n_particles
    e = _as_cell_strains(strains, n, d)
    a, b = packing.contacts[:, 0], packing.contacts[:, 1]
    l = packing.branch_vectors
    q = np.einsum("nqa,Lna->Lnq", cells.relaxation, e.reshape(-1, n, d * d), optimize=True)
    ea, eb = e[:, a], e[:, b]
    delta = 0.5 * affine_relative_displacements(l, ea + eb)
    delta += 0.5 * (q[:, b, :d] - q[:, a, :d])
    if cells.relax == "rotation":
        jr = _rotation_arms(packing)
        delta -= 0.5 * np.einsum("cjr,Lcr->Lcj", jr, q[:, a, d:] + q[:, b, d:])
    return delta
