"""The packing: particles in a periodic cell and their bonded contacts (data only).

A :class:`Packing` holds centres, radii, the cell matrix and the contact edge list; it
validates them on construction and derives the contact geometry (branch vectors, normals,
contact-point arms) and packing measures (void ratio, coordination, rattlers, fabric),
vectorised. Physics lives in the calculators, which take a packing as input.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import GranmodWarning, PackingError
from .periodic import wrap_into_cell

#: Default accepted |gap| of a bonded contact, relative to R_a + R_b.
DEFAULT_GAP_TOLERANCE = 0.25


def _as_float_array(name: str, value: ArrayLike, ndim: int) -> NDArray[np.float64]:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PackingError(f"{name} must be numeric: {exc}") from None
    if arr.ndim != ndim:
        raise PackingError(f"{name} must have {ndim} dimension(s), got shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        where = np.argwhere(bad)[0]
        raise PackingError(
            f"{name} has a non-finite value {arr[tuple(where)]} at index {tuple(where.tolist())}"
        )
    return arr


def _as_int_array(name: str, value: ArrayLike, shape_tail: tuple[int, ...]) -> NDArray[np.int64]:
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise PackingError(f"{name} must be an integer array: {exc}") from None
    if arr.size == 0:
        return np.zeros((0, *shape_tail), dtype=np.int64)
    if arr.dtype.kind == "f":
        if not np.all(np.isfinite(arr)) or np.any(arr != np.round(arr)):
            raise PackingError(f"{name} must hold integers, got {arr.ravel()[:5]} ...")
    elif arr.dtype.kind not in "iu":
        raise PackingError(f"{name} must hold integers, got dtype {arr.dtype}")
    big = (arr > 2**31) | (arr < -(2**31))
    if np.any(big):
        raise PackingError(f"{name} holds a value out of range: {arr[big].ravel()[0]}")
    arr = arr.astype(np.int64)
    if arr.shape[1:] != shape_tail:
        raise PackingError(f"{name} must have shape (n, {shape_tail}), got {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class Packing:
    """Particles (disks in 2D, spheres in 3D) in a periodic cell, with bonded contacts.

    Parameters
    ----------
    positions : (N, d) array_like
        Particle centres, in the length unit of the packing. Centres outside the cell are
        wrapped into it (with a :class:`GranmodWarning`); the contact shifts are adjusted so
        that every branch vector is unchanged.
    radii : (N,) array_like
        Particle radii (> 0).
    cell : (d,) or (d, d) array_like
        Cell lengths of an orthogonal box, or the cell matrix ``H`` whose columns are the
        lattice vectors.
    contacts : (M, 2) array_like of int, optional
        Bonded contacts as pairs ``(a, b)`` of particle indices.
    shifts : (M, d) array_like of int, optional
        Integer image shift ``s`` of particle ``b``: the branch vector from ``a`` to ``b``
        is ``l = x_b + H s - x_a``. Zero if omitted.
    gap_tolerance : float
        Largest accepted ``| |l| - (R_a + R_b) |`` relative to ``R_a + R_b``: bonded
        contacts may bridge small gaps or overlaps, no more.
    length_unit : str
        Unit of lengths (attribute only).
    attrs : dict
        Free metadata (provenance: generator parameters, seed, ...).

    Examples
    --------
    >>> p = Packing([[0.5, 0.5]], [0.5], [1.0, 1.0], contacts=[[0, 0], [0, 0]],
    ...             shifts=[[1, 0], [0, 1]])
    >>> p.coordination
    4.0
    """

    positions: NDArray[np.float64]
    radii: NDArray[np.float64]
    cell: NDArray[np.float64]
    contacts: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    # None in the constructor means no shifts; __post_init__ stores the (M, d) array
    shifts: NDArray[np.int64] = None  # type: ignore[assignment]
    gap_tolerance: float = DEFAULT_GAP_TOLERANCE
    length_unit: str = "mm"
    attrs: dict[str, Any] = field(default_factory=dict)

    # C901, PLR0915: validation of every field, each with its own error
    def __post_init__(self) -> None:  # noqa: C901, PLR0915
        pos = _as_float_array("positions", self.positions, 2)
        n, d = pos.shape
        if d not in (2, 3):
            raise PackingError(f"positions must have 2 or 3 columns, got {d}")
        if n == 0:
            raise PackingError("positions: a packing needs at least one particle")
        radii = _as_float_array("radii", self.radii, 1)
        if radii.shape[0] != n:
            raise PackingError(f"radii has {radii.shape[0]} entries for {n} particles")
        if np.any(radii <= 0):
            i = int(np.flatnonzero(radii <= 0)[0])
            raise PackingError(f"radii must be positive: radius {radii[i]} of particle {i}")
        try:
            cell = np.asarray(self.cell, dtype=float)
        except (TypeError, ValueError) as exc:
            raise PackingError(f"cell must be numeric lengths or a matrix: {exc}") from None
        if cell.ndim == 1:
            cell = _as_float_array("cell", cell, 1)
            if cell.shape != (d,):
                raise PackingError(f"cell must have {d} lengths, got {cell.shape[0]}")
            if np.any(cell <= 0):
                raise PackingError(f"cell lengths must be positive, got {cell.tolist()}")
            cell = np.diag(cell)
        else:
            cell = _as_float_array("cell", cell, 2)
            if cell.shape != (d, d):
                raise PackingError(f"cell matrix must be {d}x{d}, got {cell.shape}")
            with np.errstate(all="ignore"):
                det = np.linalg.det(cell)
            if not (np.isfinite(det) and det > 0):
                raise PackingError(
                    f"cell matrix must have a positive finite determinant, got {det}"
                )
        try:
            tol = float(self.gap_tolerance)
        except (TypeError, ValueError):
            raise PackingError(
                f"gap_tolerance must be a number, got {self.gap_tolerance!r}"
            ) from None
        if not np.isfinite(tol) or tol < 0:
            raise PackingError(f"gap_tolerance must be a non-negative number, got {tol}")

        con = _as_int_array("contacts", self.contacts, (2,))
        m = con.shape[0]
        shifts = (
            np.zeros((m, d), np.int64)
            if self.shifts is None
            else _as_int_array("shifts", self.shifts, (d,))
        )
        if shifts.shape[0] != m:
            raise PackingError(f"shifts has {shifts.shape[0]} rows for {m} contacts")
        if m:
            bad = (con < 0) | (con >= n)
            if bad.any():
                c = int(np.argwhere(bad)[0, 0])
                raise PackingError(
                    f"contact {c} names particle {con[c].tolist()} but there are {n} particles"
                )
            self_c = (con[:, 0] == con[:, 1]) & np.all(shifts == 0, axis=1)
            if self_c.any():
                c = int(np.flatnonzero(self_c)[0])
                raise PackingError(f"contact {c} joins particle {con[c, 0]} to itself")
            # canonical key: (min, max, shift oriented from min to max); a bond to the
            # particle's own image is oriented so that its first non-zero shift is positive
            swap = con[:, 0] > con[:, 1]
            key_s = np.where(swap[:, None], -shifts, shifts)
            first_nz = np.argmax(shifts != 0, axis=1)
            own = (con[:, 0] == con[:, 1]) & (shifts[np.arange(m), first_nz] < 0)
            key_s = np.where(own[:, None], -shifts, key_s)
            keys = np.concatenate([np.sort(con, axis=1), key_s], axis=1)
            _, idx, counts = np.unique(keys, axis=0, return_index=True, return_counts=True)
            if np.any(counts > 1):
                dup = keys[idx[counts > 1][0]]
                raise PackingError(
                    f"duplicate contact between particles {dup[0]} and {dup[1]} "
                    f"(shift {dup[2:].tolist()})"
                )
        # wrap centres into the cell, keeping branch vectors
        with np.errstate(all="ignore"):
            try:
                frac = np.linalg.solve(cell, pos.T).T
            except np.linalg.LinAlgError:
                frac = np.full_like(pos, np.inf)
        far = ~(np.abs(frac) < 2**31)
        if far.any():
            i = int(np.argwhere(far)[0, 0])
            raise PackingError(
                f"positions: particle {i} at {pos[i].tolist()} is too far from the cell "
                f"{cell.tolist()} (or the cell is degenerate)"
            )
        moved = np.flatnonzero(np.any(np.floor(frac) != 0, axis=1))
        if moved.size:
            wrapped, wrap = wrap_into_cell(pos, cell)
            warnings.warn(
                f"{moved.size} particle centre(s) outside the cell were wrapped into it "
                f"(first: particle {moved[0]} at {pos[moved[0]].tolist()})",
                GranmodWarning,
                stacklevel=3,
            )
            pos = wrapped
            if m:
                shifts = shifts + wrap[con[:, 1]] - wrap[con[:, 0]]
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "radii", radii)
        object.__setattr__(self, "cell", cell)
        object.__setattr__(self, "contacts", con)
        object.__setattr__(self, "shifts", shifts)
        object.__setattr__(self, "gap_tolerance", tol)
        object.__setattr__(self, "attrs", dict(self.attrs))
        if m:
            with np.errstate(all="ignore"):
                rel_gap = self.gaps / (radii[con[:, 0]] + radii[con[:, 1]])
            far = ~(np.abs(rel_gap) <= tol * (1 + 1e-12))  # NaN (overflow) counts as far
            if far.any():
                c = int(np.flatnonzero(far)[np.argmax(np.abs(rel_gap[far]))])
                kind = "a gap" if rel_gap[c] > 0 else "an overlap"
                raise PackingError(
                    f"contact {c} (particles {con[c, 0]}-{con[c, 1]}) has {kind} of "
                    f"{abs(rel_gap[c]):.4g} x (R_a + R_b), above gap_tolerance {tol}"
                )
            if np.any(self.distances <= 0):
                c = int(np.flatnonzero(self.distances <= 0)[0])
                raise PackingError(f"contact {c} has a zero-length branch vector")

    # ----------------------------------------------------------------- content key
    def fingerprint(self) -> str:
        """A hash of everything a result computed on this packing depends on.

        Covers the positions, radii, cell, contacts, shifts, gap tolerance, length unit and
        ``attrs`` (by value, not by identity: two equal packings have one fingerprint, and a
        packing whose arrays were changed in place gets a new one). When the content changed
        since the last call, the cached contact geometry (branch vectors, distances, contact
        counts) is dropped, so that it is derived again from the new arrays.

        Returns
        -------
        str
            Hexadecimal BLAKE2b digest (32 characters).

        Examples
        --------
        >>> a = Packing([[0.5, 0.5]], [0.5], [1.0, 1.0])
        >>> b = Packing([[0.5, 0.5]], [0.5], [1.0, 1.0])
        >>> a.fingerprint() == b.fingerprint()
        True
        """
        h = hashlib.blake2b(digest_size=16)
        for arr in (self.positions, self.radii, self.cell, self.contacts, self.shifts):
            a = np.ascontiguousarray(arr)
            h.update(f"{a.dtype.str}{a.shape};".encode())
            h.update(a.tobytes())
        meta = [repr(float(self.gap_tolerance)), self.length_unit, _attrs_key(self.attrs)]
        h.update(json.dumps(meta).encode())
        key = h.hexdigest()
        if self.__dict__.get("_fingerprint") != key:
            for name in _DERIVED:
                self.__dict__.pop(name, None)
            self.__dict__["_fingerprint"] = key
        return key

    # ----------------------------------------------------------------- basic sizes
    @property
    def dim(self) -> int:
        """Spatial dimension (2 or 3)."""
        return int(self.positions.shape[1])

    @property
    def n_particles(self) -> int:
        """Number of particles N."""
        return int(self.positions.shape[0])

    @property
    def n_contacts(self) -> int:
        """Number of bonded contacts M."""
        return int(self.contacts.shape[0])

    @property
    def cell_lengths(self) -> NDArray[np.float64]:
        """Lengths of the lattice vectors (the box lengths of an orthogonal cell)."""
        return np.linalg.norm(self.cell, axis=0)

    @property
    def is_orthogonal(self) -> bool:
        """Whether the cell matrix is diagonal."""
        return bool(np.all(self.cell == np.diag(np.diag(self.cell))))

    # ------------------------------------------------------------ contact geometry
    @cached_property
    def branch_vectors(self) -> NDArray[np.float64]:
        """(M, d) branch vectors ``l = x_b + H s - x_a``."""
        a, b = self.contacts[:, 0], self.contacts[:, 1]
        return self.positions[b] + self.shifts @ self.cell.T - self.positions[a]

    @cached_property
    def distances(self) -> NDArray[np.float64]:
        """(M,) centre distances ``|l|``."""
        return np.linalg.norm(self.branch_vectors, axis=1)

    @property
    def normals(self) -> NDArray[np.float64]:
        """(M, d) unit normals ``n = l / |l|`` (from a to b)."""
        return self.branch_vectors / self.distances[:, None]

    @property
    def gaps(self) -> NDArray[np.float64]:
        """(M,) surface gaps ``|l| - R_a - R_b`` (negative: overlap)."""
        return self.distances - self.radii[self.contacts[:, 0]] - self.radii[self.contacts[:, 1]]

    @property
    def contact_arms(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Vectors from each centre to the contact point, ``(r_a, r_b)``, each (M, d).

        The contact point splits the branch vector in proportion to the radii:
        ``r_a = l R_a / (R_a + R_b)``, ``r_b = -l R_b / (R_a + R_b)``, so that
        ``r_a - r_b = l`` also across a gap or an overlap (docs/theory.md §2.2).
        """
        ra = self.radii[self.contacts[:, 0]]
        rb = self.radii[self.contacts[:, 1]]
        lam = (ra / (ra + rb))[:, None]
        l = self.branch_vectors
        return lam * l, (lam - 1.0) * l

    # ------------------------------------------------------------ packing measures
    @property
    def volume(self) -> float:
        """Cell volume (area in 2D) ``det H``."""
        return float(np.linalg.det(self.cell))

    @property
    def particle_volumes(self) -> NDArray[np.float64]:
        """(N,) solid volumes: ``pi R^2`` in 2D, ``4/3 pi R^3`` in 3D."""
        if self.dim == 2:
            return np.pi * self.radii**2
        return 4.0 / 3.0 * np.pi * self.radii**3

    @cached_property
    def overlap_volume(self) -> float:
        """Volume (area in 2D) that the sum of :attr:`particle_volumes` counts more than once.

        Every pair of overlapping particles (bonded or not, any periodic image, a particle
        and its own image included), found by a neighbour search, adds its lens: the
        intersection of the two disks or spheres, exact for a pair. A particle inside
        another one (a duplicate included: the one of higher index) adds its whole volume
        and takes no part in the other pairs. Volume shared by three or more of the
        remaining particles is subtracted too often, so that :attr:`solid_volume` is then a
        lower bound of the union (too small by the volume common to three): for equal
        sizes this needs one of their pairs to overlap by ``1 - sqrt(3)/2 = 0.134
        (R_a + R_b)`` or more, far beyond the overlaps of contacts.
        """
        return _overlap_volume(self.positions, self.radii, self.cell)

    @property
    def solid_volume(self) -> float:
        """Solid volume (area in 2D): the union of the particles, overlaps counted once.

        ``sum(particle_volumes) - overlap_volume`` (see :attr:`overlap_volume`).
        """
        return float(self.particle_volumes.sum()) - self.overlap_volume

    @property
    def solid_fraction(self) -> float:
        """Solid volume over cell volume (overlaps counted once)."""
        return self.solid_volume / self.volume

    @property
    def void_ratio(self) -> float:
        """Void ratio ``e = (V - V_s) / V_s``, ``V_s`` the :attr:`solid_volume`.

        A volume shared by overlapping particles is counted once (see
        :attr:`overlap_volume`): a duplicated particle leaves the void ratio unchanged.
        """
        return (self.volume - self.solid_volume) / self.solid_volume

    @cached_property
    def contacts_per_particle(self) -> NDArray[np.int64]:
        """(N,) number of contacts of every particle (a bond to its own image counts twice)."""
        return np.bincount(self.contacts.ravel(), minlength=self.n_particles)

    @property
    def coordination(self) -> float:
        """Coordination number ``z = 2 M / N``."""
        return 2.0 * self.n_contacts / self.n_particles

    def rattlers(self, min_contacts: int | None = None) -> NDArray[np.bool_]:
        """(N,) mask of rattlers, found by iterated pruning.

        A particle with fewer than ``min_contacts`` contacts (default ``d + 1``, the
        frictionless stability count) is a rattler; its contacts are removed and the count
        repeated until nothing changes.
        """
        k = self.dim + 1 if min_contacts is None else int(min_contacts)
        a, b = self.contacts[:, 0], self.contacts[:, 1]
        alive_c = np.ones(self.n_contacts, bool)
        rattler = np.zeros(self.n_particles, bool)
        while True:
            cnt = np.bincount(a[alive_c], minlength=self.n_particles) + np.bincount(
                b[alive_c], minlength=self.n_particles
            )
            new = (cnt < k) & ~rattler
            if not new.any():
                return rattler
            rattler |= new
            alive_c &= ~(rattler[a] | rattler[b])

    @property
    def n_rattlers(self) -> int:
        """Number of rattlers (see :meth:`rattlers`)."""
        return int(self.rattlers().sum())

    @property
    def fabric(self) -> NDArray[np.float64]:
        """(d, d) fabric tensor ``phi_ij = (1/M) sum_c n_i n_j`` (trace 1); NaN if no contacts."""
        if self.n_contacts == 0:
            return np.full((self.dim, self.dim), np.nan)
        n = self.normals
        return n.T @ n / self.n_contacts

    # ----------------------------------------------------------------- transforms
    def with_contacts(
        self, contacts: ArrayLike, shifts: ArrayLike | None = None, **changes: Any
    ) -> Packing:
        """A copy with another contact list (and any other field changed)."""
        kw: dict[str, Any] = self._fields() | {"contacts": contacts, "shifts": shifts} | changes
        return Packing(**kw)

    def replace(self, **changes: Any) -> Packing:
        """A copy with some fields changed (validated again)."""
        return Packing(**(self._fields() | changes))

    def _fields(self) -> dict[str, Any]:
        return {
            "positions": self.positions,
            "radii": self.radii,
            "cell": self.cell,
            "contacts": self.contacts,
            "shifts": self.shifts,
            "gap_tolerance": self.gap_tolerance,
            "length_unit": self.length_unit,
            "attrs": self.attrs,
        }

    def rotated(self, Q: ArrayLike) -> Packing:
        """The packing rotated rigidly by the orthogonal matrix ``Q`` (cell included)."""
        Q = np.asarray(Q, dtype=float)
        return self.replace(positions=self.positions @ Q.T, cell=Q @ self.cell)

    def scaled(self, factor: float) -> Packing:
        """All lengths multiplied by ``factor``."""
        return self.replace(
            positions=self.positions * factor, radii=self.radii * factor, cell=self.cell * factor
        )

    def tiled(self, reps: int | ArrayLike = 2) -> Packing:
        """Periodic tiling ``reps`` times along every lattice vector (same material)."""
        d = self.dim
        reps = np.broadcast_to(np.asarray(reps, dtype=np.int64), (d,))
        grids = np.stack(np.meshgrid(*[np.arange(r) for r in reps], indexing="ij"), -1)
        offsets = grids.reshape(-1, d)  # (T, d) tile index
        T, n = offsets.shape[0], self.n_particles
        pos = (self.positions[None] + (offsets @ self.cell.T)[:, None]).reshape(-1, d)
        radii = np.tile(self.radii, T)
        a, b = self.contacts[:, 0], self.contacts[:, 1]
        tgt = offsets[:, None, :] + self.shifts[None]  # (T, M, d) target tile
        tile_shift = np.floor_divide(tgt, reps)
        tgt_tile = tgt - tile_shift * reps
        tile_index = np.ravel_multi_index(tuple(np.moveaxis(tgt_tile, -1, 0)), tuple(reps))
        src_index = np.arange(T)[:, None]
        con = np.stack([src_index * n + a[None], tile_index * n + b[None]], -1).reshape(-1, 2)
        return Packing(
            positions=pos,
            radii=radii,
            cell=self.cell * reps[None, :],
            contacts=con,
            shifts=tile_shift.reshape(-1, d),
            gap_tolerance=self.gap_tolerance,
            length_unit=self.length_unit,
            attrs=self.attrs,
        )

    def summary(self) -> dict[str, Any]:
        """The measures ``granmod info`` prints (JSON-ready).

        ``n_rattlers_geometric`` and, the same count under its older name, ``n_rattlers``:
        particles with fewer than ``d + 1`` contacts, pruned iteratively
        (:meth:`rattlers`), from the contact list alone. The discrete method's
        ``n_rattlers_mechanical`` counts the particles its solve prunes, which depends on
        the contact law (with ``Ks > 0`` two contacts can hold a particle), so the two
        differ on the same packing.
        """
        n_rattlers = self.n_rattlers
        return {
            "n_particles": self.n_particles,
            "n_contacts": self.n_contacts,
            "dim": self.dim,
            "cell": self.cell.tolist() if not self.is_orthogonal else np.diag(self.cell).tolist(),
            "volume": self.volume,
            "void_ratio": self.void_ratio,
            "solid_fraction": self.solid_fraction,
            "coordination": self.coordination,
            "n_rattlers": n_rattlers,
            "n_rattlers_geometric": n_rattlers,
            "coordination_without_rattlers": _z_without_rattlers(self),
            "fabric": self.fabric.tolist(),
            "length_unit": self.length_unit,
        }


#: Cached properties derived from the arrays (dropped by :meth:`Packing.fingerprint` when the
#: arrays were changed in place).
_DERIVED = ("branch_vectors", "distances", "contacts_per_particle", "overlap_volume")


def _attrs_key(attrs: dict[str, Any]) -> str:
    """A stable text form of free metadata (sorted keys; repr of what JSON cannot hold)."""
    return json.dumps(attrs, sort_keys=True, default=repr)


def lens_volumes(
    ra: NDArray[np.float64], rb: NDArray[np.float64], dist: NDArray[np.float64], dim: int
) -> NDArray[np.float64]:
    """Volumes (areas in 2D) of the intersection of two disks or spheres.

    Parameters
    ----------
    ra, rb : (P,) arrays
        Radii (length).
    dist : (P,) array
        Centre distances (length).
    dim : {2, 3}

    Returns
    -------
    (P,) array
        Intersection volume (length**dim): 0 apart, the smaller particle's volume when one
        lies inside the other.

    Examples
    --------
    >>> v = lens_volumes(np.array([1.0, 1.0, 1.0]), np.array([1.0, 0.5, 1.0]),
    ...                  np.array([1.0, 0.2, 3.0]), 2)
    >>> np.round(v / np.pi, 6).tolist()  # two unit disks one radius apart; inside; apart
    [0.391002, 0.25, 0.0]
    """
    ra, rb, d = (np.asarray(v, dtype=float) for v in (ra, rb, dist))
    out = np.zeros(d.shape)
    small = np.minimum(ra, rb)
    inside = d <= np.abs(ra - rb)
    part = ~inside & (d < ra + rb)
    if dim == 2:
        out[inside] = np.pi * small[inside] ** 2
        r1, r2, x = ra[part], rb[part], d[part]
        c1 = np.clip((x**2 + r1**2 - r2**2) / (2 * x * r1), -1.0, 1.0)
        c2 = np.clip((x**2 + r2**2 - r1**2) / (2 * x * r2), -1.0, 1.0)
        kite = (-x + r1 + r2) * (x + r1 - r2) * (x - r1 + r2) * (x + r1 + r2)
        kite = np.maximum(kite, 0.0)  # round-off at tangency
        out[part] = r1**2 * np.arccos(c1) + r2**2 * np.arccos(c2) - 0.5 * np.sqrt(kite)
    else:
        out[inside] = 4.0 / 3.0 * np.pi * small[inside] ** 3
        r1, r2, x = ra[part], rb[part], d[part]
        out[part] = (
            np.pi * (r1 + r2 - x) ** 2 * (x**2 + 2 * x * (r1 + r2) - 3 * (r1 - r2) ** 2) / (12 * x)
        )
    return out


def _overlap_volume(
    positions: NDArray[np.float64], radii: NDArray[np.float64], cell: NDArray[np.float64]
) -> float:
    """Sum of the particle volumes minus the pairwise union (see Packing.overlap_volume)."""
    from .contacts import candidate_pairs  # scipy.spatial: only when a volume is asked for

    n, d = positions.shape
    if n == 0:
        return 0.0
    a, b, s = candidate_pairs(positions, cell, 2.0 * float(radii.max()))
    dist = np.linalg.norm(positions[b] + s @ cell.T - positions[a], axis=1)
    ra, rb = radii[a], radii[b]
    touch = dist < ra + rb
    a, b, dist, ra, rb = a[touch], b[touch], dist[touch], ra[touch], rb[touch]
    # a particle inside another adds nothing to the union: drop it (of equal ones, the
    # later index), with every pair it is part of
    inside = (dist <= np.abs(ra - rb)) & (a != b)
    drop = np.zeros(n, bool)
    equal = inside & (ra == rb)
    drop[np.maximum(a, b)[equal]] = True
    drop[np.where(ra < rb, a, b)[inside & ~equal]] = True
    vol = (np.pi * radii**2) if d == 2 else (4.0 / 3.0 * np.pi * radii**3)
    keep = ~(drop[a] | drop[b])
    lens = lens_volumes(ra[keep], rb[keep], dist[keep], d)
    return float(vol[drop].sum() + lens.sum())


def _z_without_rattlers(p: Packing) -> float:
    r = p.rattlers()
    keep = ~(r[p.contacts[:, 0]] | r[p.contacts[:, 1]])
    n = int((~r).sum())
    return 2.0 * int(keep.sum()) / n if n else 0.0
