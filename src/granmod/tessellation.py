"""Periodic Laguerre (radical Voronoi, power) tessellation of a packing.

The Laguerre cell of particle ``n`` is the set of points ``x`` whose power distance
``|x - X^n|**2 - (R^n)**2`` to it is smaller than to every other particle and every periodic
image; with the radii as weights the cells of non-overlapping disks and spheres contain their
particles, also when the sizes differ (unlike the plain Voronoi cells).

Construction
------------
The power diagram is the dual of the regular (weighted Delaunay) triangulation, which is the
lower convex hull of the lifted points ``(x, |x|**2 - R**2)`` in ``d + 1`` dimensions
(scipy.spatial.ConvexHull, i.e. Qhull). The particles are copied with their periodic images,
but only those within a margin of the cell faces; the margin is then *proven* large enough:
every Laguerre vertex ``v`` of a particle of the cell, with power ``p``, must satisfy
``dist(v, outside of the padded region)**2 > p + max(R)**2``, so that no image left out can
cut the cell. If a vertex fails, the margin grows and the hull is recomputed.

Every cell is kept whole around its own particle (unwrapped): a cell of a particle near a
cell face pokes out of the periodic cell on that side, and the images of the cells on the
other side fill the gap. The ``N`` cells are a fundamental domain of the periodic tiling:
their areas (volumes) sum to ``det H``, each particle is exactly one VTK cell, and the cells
match the particles and the (minimum image) contact lines drawn around the same centres.

Why not a library: pyvista/VTK have no power diagrams; ``pyvoro`` (voro++) has no wheel on
PyPI for current Pythons and its fork ``pyvoro-mmalahe`` returns one Python dict per cell
(slow at 10⁵ cells) and supports only orthogonal periodic boxes; ``tess`` has no wheel.
Qhull through scipy is well kept, vectorised and handles general (triclinic) cells.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, cKDTree

from .errors import PackingError
from .packing import Packing
from .periodic import wrap_into_cell

__all__ = ["Tessellation", "laguerre_cells", "laguerre_tessellation", "laguerre_volumes"]

#: Vertices closer than this (relative to the mean particle spacing) are merged.
MERGE_TOLERANCE = 1e-9


@dataclass(frozen=True, eq=False)
class Tessellation:
    """Laguerre cells of the particles of a periodic packing.

    Every cell is kept whole around its particle (unwrapped coordinates, same frame as the
    packing's positions); the ``N`` cells tile the periodic cell (one fundamental domain).

    Attributes
    ----------
    volumes : (N,) array
        Cell areas (2D) or volumes (3D), in the length unit of the packing squared / cubed.
        Zero for a particle without a cell (a small particle deep inside an overlap).
    vertices : (V, d) array
        Cell vertices (unwrapped: may lie outside the periodic cell).
    faces : (K,) int array
        Flat vertex indices of all faces; face ``f`` is
        ``faces[face_offsets[f]:face_offsets[f + 1]]``. In 2D every cell is one face (its
        polygon, counter-clockwise); in 3D a face is a polygon of a cell's boundary, ordered
        counter-clockwise seen from outside (outward normal by the right-hand rule); a face
        between two cells is listed once for each.
    face_offsets : (F + 1,) int array
        Start of every face in ``faces``.
    cell_face_offsets : (N + 1,) int array
        Faces of cell ``n`` are ``cell_face_offsets[n]:cell_face_offsets[n + 1]`` (in 2D
        ``arange(N + 1)``: one face per cell).
    cell : (d, d) array
        Cell matrix ``H`` of the packing.
    margin : float
        Width of the layer of periodic images used, in length units.
    """

    volumes: NDArray[np.float64]
    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    face_offsets: NDArray[np.int64]
    cell_face_offsets: NDArray[np.int64]
    cell: NDArray[np.float64]
    margin: float

    @property
    def dim(self) -> int:
        """Spatial dimension (2 or 3)."""
        return int(self.vertices.shape[1])

    @property
    def n_cells(self) -> int:
        """Number of cells (= particles)."""
        return int(self.volumes.shape[0])

    @property
    def n_faces(self) -> NDArray[np.int64]:
        """(N,) number of faces of every cell (2D: 1 polygon; 3D: its faces)."""
        return np.diff(self.cell_face_offsets)

    @property
    def face_sizes(self) -> NDArray[np.int64]:
        """(F,) number of vertices of every face."""
        return np.diff(self.face_offsets)

    @property
    def face_cells(self) -> NDArray[np.int64]:
        """(F,) the cell every face belongs to."""
        return np.repeat(np.arange(self.n_cells), self.n_faces)

    def face(self, f: int) -> NDArray[np.float64]:
        """Vertex coordinates of face ``f`` (in order)."""
        return self.vertices[self.faces[self.face_offsets[f] : self.face_offsets[f + 1]]]

    def polygon(self, n: int) -> NDArray[np.float64]:
        """Vertex coordinates of the polygon of cell ``n`` (2D only), counter-clockwise."""
        if self.dim != 2:
            raise ValueError("polygon() is for 2D tessellations; use face() in 3D")
        return self.face(n)

    def cell_vertex_ids(self, n: int) -> NDArray[np.int64]:
        """Distinct vertex indices of cell ``n``."""
        f0, f1 = self.cell_face_offsets[n], self.cell_face_offsets[n + 1]
        return np.unique(self.faces[self.face_offsets[f0] : self.face_offsets[f1]])

    def _face_rings(self) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
        """Face id of every entry of ``faces`` and the index of the next entry in its ring."""
        size = self.face_sizes
        fid = np.repeat(np.arange(size.size), size)
        pos = np.arange(self.faces.size)
        nxt = np.where(pos == self.face_offsets[1:][fid] - 1, self.face_offsets[:-1][fid], pos + 1)
        return fid, pos, nxt

    @property
    def face_normals(self) -> NDArray[np.float64]:
        """(F, 3) outward normals of the faces, of length the face area (3D only, Newell)."""
        if self.dim != 3:
            raise ValueError("face_normals is for 3D tessellations")
        fid, pos, nxt = self._face_rings()
        p, q = self.vertices[self.faces[pos]], self.vertices[self.faces[nxt]]
        cr = np.cross(p, q)
        out = np.zeros((self.face_sizes.size, 3))
        np.add.at(out, fid, 0.5 * cr)
        return out

    def contains(self, points: ArrayLike, tol: float = 1e-12) -> NDArray[np.bool_]:
        """(N,) whether ``points[n]`` lies inside cell ``n`` (closed, up to ``tol``).

        ``tol`` is relative to the cell's size (``volume ** (1/d)``).
        """
        x = np.asarray(points, dtype=float)
        fid, pos, nxt = self._face_rings()
        cell_of = self.face_cells[fid]
        size = np.maximum(self.volumes, 0.0) ** (1.0 / self.dim)
        p = self.vertices[self.faces[pos]] - x[cell_of]
        if self.dim == 2:
            q = self.vertices[self.faces[nxt]] - x[cell_of]
            # CCW polygon: the point is left of every edge, (q - p) x (0 - p) >= 0
            side = (q[:, 0] - p[:, 0]) * (-p[:, 1]) - (q[:, 1] - p[:, 1]) * (-p[:, 0])
            side = side / np.linalg.norm(q - p, axis=1).clip(1e-300)
        else:
            nrm = self.face_normals
            nrm = nrm / np.linalg.norm(nrm, axis=1).clip(1e-300)[:, None]
            side = np.einsum("ij,ij->i", p, nrm[fid])  # >= 0: point behind the face
        bad = side < -tol * size[cell_of]
        out = np.ones(self.n_cells, bool)
        out[cell_of[bad]] = False
        out[self.volumes <= 0] = False
        return out

    @property
    def total_volume(self) -> float:
        """Sum of the cell volumes (equals ``det H``)."""
        return float(self.volumes.sum())


def laguerre_cells(packing: Packing) -> Tessellation:
    """Periodic Laguerre tessellation of a packing (radii as weights).

    Parameters
    ----------
    packing : Packing
        Particles in a periodic cell (contacts are not used).

    Returns
    -------
    Tessellation
        Cells kept whole around their particles; areas (volumes) sum to ``det H``.

    Examples
    --------
    >>> from granmod.lattices import hexagonal
    >>> t = laguerre_cells(hexagonal(2, 2, radius=0.5))
    >>> bool(np.allclose(t.volumes, 2 * np.sqrt(3) * 0.5**2))
    True
    """
    return laguerre_tessellation(packing.positions, packing.radii, packing.cell)


def laguerre_volumes(packing: Packing) -> NDArray[np.float64]:
    """(N,) Laguerre cell areas (2D) or volumes (3D) of a packing; they sum to ``det H``."""
    return laguerre_cells(packing).volumes


def laguerre_tessellation(positions: ArrayLike, radii: ArrayLike, cell: ArrayLike) -> Tessellation:
    """Periodic Laguerre tessellation of weighted points.

    Parameters
    ----------
    positions : (N, d) array_like
        Centres (wrapped into the cell if outside; the cells are built around the wrapped
        centres).
    radii : (N,) array_like
        Radii; the power distance to particle ``n`` is ``|x - X^n|**2 - (R^n)**2``.
    cell : (d,) or (d, d) array_like
        Box lengths or cell matrix ``H`` (lattice vectors as columns).
    """
    x = np.asarray(positions, dtype=float)
    r = np.asarray(radii, dtype=float)
    H = np.asarray(cell, dtype=float)
    if H.ndim == 1:
        H = np.diag(H)
    n, d = x.shape
    if d not in (2, 3) or H.shape != (d, d) or r.shape != (n,):
        raise PackingError(
            f"positions (N, 2|3), radii (N,) and cell (d, d) expected, got {x.shape}, "
            f"{r.shape}, {H.shape}"
        )
    x, _ = wrap_into_cell(x, H)
    frac = np.linalg.solve(H, x.T).T
    volume = float(np.linalg.det(H))
    spacing = (volume / n) ** (1.0 / d)
    widths = 1.0 / np.linalg.norm(np.linalg.inv(H), axis=1)  # lattice-plane distances
    margin = 2.5 * spacing + 2.0 * float(r.max())
    largest = 4.0 * float(widths.max()) + 4.0 * float(r.max())
    while True:
        res = _attempt(x, frac, r, H, widths, margin, spacing)
        if res is not None:
            return res
        if margin > largest:  # pragma: no cover - a cell this large is not a packing
            raise PackingError(
                f"Laguerre cells reach beyond {margin:.4g} (cell widths {widths.tolist()}): "
                "radii too large for the cell"
            )
        margin *= 1.7


def _images(
    frac: NDArray[np.float64], fmargin: NDArray[np.float64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Indices and shifts of the periodic images with ``-m <= frac + s <= 1 + m``."""
    d = frac.shape[1]
    reach = np.ceil(fmargin).astype(int)
    idx, shift = [np.arange(frac.shape[0])], [np.zeros((frac.shape[0], d), np.int64)]
    for image_shift in itertools.product(*[range(-k, k + 1) for k in reach]):
        s = np.array(image_shift, dtype=np.int64)
        if not s.any():
            continue
        f = frac + s
        keep = np.all((f >= -fmargin) & (f <= 1.0 + fmargin), axis=1)
        k = np.flatnonzero(keep)
        idx.append(k)
        shift.append(np.broadcast_to(s, (k.size, d)))
    return np.concatenate(idx), np.concatenate(shift)


def _attempt(
    x: NDArray[np.float64],
    frac: NDArray[np.float64],
    r: NDArray[np.float64],
    H: NDArray[np.float64],
    widths: NDArray[np.float64],
    margin: float,
    spacing: float,
) -> Tessellation | None:
    """One tessellation with a given margin; ``None`` if the margin is proven too small."""
    n, d = x.shape
    fmargin = margin / widths
    src, shift = _images(frac, fmargin)
    centre = H @ np.full(d, 0.5)
    y = x[src] + shift @ H.T - centre  # centred coordinates of all images
    w = r[src] ** 2
    lifted = np.concatenate([y, (np.einsum("ij,ij->i", y, y) - w)[:, None]], axis=1)
    hull = ConvexHull(lifted)
    eq = hull.equations
    lower = eq[:, d] < -1e-12 * np.linalg.norm(eq[:, :d], axis=1).clip(1e-300)
    simp = hull.simplices[lower]
    simp = simp[np.any(simp < n, axis=1)]  # simplices touching a particle of the cell
    # power centres: 2 (y_k - y_0) . c = (|y_k|^2 - w_k) - (|y_0|^2 - w_0)
    z = lifted[:, d]
    A = 2.0 * (y[simp[:, 1:]] - y[simp[:, :1]])
    b = z[simp[:, 1:]] - z[simp[:, :1]]
    # flat simplices (Qhull's triangulation of co-spherical facets, e.g. lattices) have no
    # unique centre: take the one of their facet's hyperplane z = 2 c . y + const
    scale = np.prod(np.linalg.norm(A, axis=2), axis=1)
    flat = np.abs(np.linalg.det(A)) <= 1e-9 * scale
    A[flat] = np.eye(d)
    c = np.linalg.solve(A, b[..., None])[..., 0]  # (T, d)
    eq_simp = eq[lower][np.any(hull.simplices[lower] < n, axis=1)]
    c[flat] = -eq_simp[flat, :d] / (2.0 * eq_simp[flat, d : d + 1])
    dy = c - y[simp[:, 0]]
    power = np.einsum("ij,ij->i", dy, dy) - w[simp[:, 0]]
    # proof that no image left out can cut a cell: distance to the padded region's faces
    fc = np.linalg.solve(H, (c + centre).T).T
    dist = np.min(np.minimum(fc + fmargin, 1.0 + fmargin - fc) * widths, axis=1)
    need = power + float(r.max()) ** 2
    if np.any((dist <= 0) | (dist**2 <= need * (1 + 1e-9))):
        return None
    # merge coincident vertices (degenerate, co-spherical configurations: lattices)
    tol = MERGE_TOLERANCE * spacing
    used = np.arange(len(c))
    pairs = cKDTree(c).query_pairs(tol, output_type="ndarray")
    if len(pairs):
        g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(c),) * 2)
        _, lab = connected_components(g, directed=False)
        first = np.full(lab.max() + 1, len(c))
        np.minimum.at(first, lab, used)
        used = first[lab]
    verts_of = used  # simplex -> vertex representative (index into c)
    if d == 2:
        faces, face_off, cell_face_off, face_cell = _cells_2d(simp, c, verts_of, n)
    else:
        faces, face_off, cell_face_off, face_cell = _cells_3d(simp, c, y, verts_of, n)
    # compact the vertex array
    keep_v, faces = np.unique(faces, return_inverse=True)
    vertices = c[keep_v] + centre
    volumes = _volumes(vertices, faces, face_off, face_cell, x, n, d)
    return Tessellation(
        volumes=volumes,
        vertices=vertices,
        faces=faces.astype(np.int64),
        face_offsets=face_off,
        cell_face_offsets=cell_face_off,
        cell=H.copy(),
        margin=float(margin),
    )


def _group_offsets(keys: NDArray[np.int64], n_groups: int) -> NDArray[np.int64]:
    """Offsets (n_groups + 1) of sorted ``keys`` in ``0..n_groups-1``."""
    return np.concatenate([[0], np.cumsum(np.bincount(keys, minlength=n_groups))]).astype(np.int64)


def _dedupe_rings(
    ids: NDArray[np.int64], group: NDArray[np.int64], n_groups: int
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    """Drop cyclically consecutive duplicates in rings grouped by sorted ``group``."""
    off = _group_offsets(group, n_groups)
    pos = np.arange(ids.size)
    last = off[1:][group] - 1
    nxt = np.where(pos == last, off[:-1][group], pos + 1)
    keep = ids != ids[nxt]
    ids, group = ids[keep], group[keep]
    return ids, group, _group_offsets(group, n_groups)


def _cells_2d(
    simp: NDArray[np.int64], c: NDArray[np.float64], verts_of: NDArray[np.int64], n: int
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    t_idx, k_idx = np.nonzero(simp < n)
    site = simp[t_idx, k_idx]
    # sort the triangles around each site by angle about the mean of its vertices
    cnt = np.bincount(site, minlength=n)
    mean = np.zeros((n, 2))
    np.add.at(mean, site, c[t_idx])
    mean /= np.maximum(cnt, 1)[:, None]
    v = c[t_idx] - mean[site]
    ang = np.arctan2(v[:, 1], v[:, 0])
    order = np.lexsort((ang, site))
    ids, _group, off = _dedupe_rings(verts_of[t_idx[order]], site[order], n)
    return ids, off, np.arange(n + 1, dtype=np.int64), np.arange(n)


def _cells_3d(
    simp: NDArray[np.int64],
    c: NDArray[np.float64],
    y: NDArray[np.float64],
    verts_of: NDArray[np.int64],
    n: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
    pairs = np.array(list(itertools.combinations(range(4), 2)))
    e = np.sort(simp[:, pairs], axis=2).reshape(-1, 2)  # (6T, 2) edges, a < b
    tet = np.repeat(np.arange(len(simp)), len(pairs))
    keep = e[:, 0] < n  # a < b, so an original endpoint means a < n
    e, tet = e[keep], tet[keep]
    uniq, edge_id = np.unique(e, axis=0, return_inverse=True)
    edge_id = edge_id.ravel()
    ne = len(uniq)
    # frame about every edge: normal from a to b, e1, e2 with e1 x e2 = normal
    nrm = y[uniq[:, 1]] - y[uniq[:, 0]]
    nrm /= np.linalg.norm(nrm, axis=1)[:, None]
    helper = np.where(
        (np.abs(nrm[:, 0]) < 0.9)[:, None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    )
    e1 = np.cross(nrm, helper)
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    e2 = np.cross(nrm, e1)
    cnt = np.bincount(edge_id, minlength=ne)
    mean = np.zeros((ne, 3))
    np.add.at(mean, edge_id, c[tet])
    mean /= cnt[:, None]
    v = c[tet] - mean[edge_id]
    ang = np.arctan2(np.einsum("ij,ij->i", v, e2[edge_id]), np.einsum("ij,ij->i", v, e1[edge_id]))
    order = np.lexsort((ang, edge_id))
    ring, _ring_edge, ring_off = _dedupe_rings(verts_of[tet[order]], edge_id[order], ne)
    ring_len = np.diff(ring_off)
    # faces: edge (a, b) gives a face of cell a (as is) and, if b < n, of cell b (reversed)
    fa = np.flatnonzero(ring_len >= 3)
    fb = fa[uniq[fa, 1] < n]
    f_edge = np.concatenate([fa, fb])
    f_cell = np.concatenate([uniq[fa, 0], uniq[fb, 1]])
    f_rev = np.concatenate([np.zeros(fa.size, bool), np.ones(fb.size, bool)])
    o = np.argsort(f_cell, kind="stable")
    f_edge, f_cell, f_rev = f_edge[o], f_cell[o], f_rev[o]
    size = ring_len[f_edge]
    face_off = np.concatenate([[0], np.cumsum(size)]).astype(np.int64)
    k = np.arange(face_off[-1]) - np.repeat(face_off[:-1], size)  # position within face
    start = np.repeat(ring_off[:-1][f_edge], size)
    ln = np.repeat(size, size)
    rev = np.repeat(f_rev, size)
    faces = ring[start + np.where(rev, ln - 1 - k, k)]
    cell_face_off = _group_offsets(f_cell, n)
    return faces, face_off, cell_face_off, f_cell


def _volumes(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    face_off: NDArray[np.int64],
    face_cell: NDArray[np.int64],
    x: NDArray[np.float64],
    n: int,
    d: int,
) -> NDArray[np.float64]:
    """Areas (shoelace) or volumes (fans of tetrahedra) about each cell's centre."""
    size = np.diff(face_off)
    fid = np.repeat(np.arange(size.size), size)
    pos = np.arange(faces.size)
    first = face_off[:-1][fid]
    last = face_off[1:][fid] - 1
    nxt = np.where(pos == last, first, pos + 1)
    ref = x[face_cell[fid]]
    if d == 2:
        p, q = vertices[faces] - ref, vertices[faces[nxt]] - ref
        cross = p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0]
        return 0.5 * np.bincount(face_cell[fid], weights=cross, minlength=n).astype(float)
    # triangles (v0, v_k, v_k+1) for 1 <= k <= size - 2
    tri = (pos > first) & (pos < last)
    p0 = vertices[faces[first[tri]]] - ref[tri]
    p1 = vertices[faces[pos[tri]]] - ref[tri]
    p2 = vertices[faces[nxt[tri]]] - ref[tri]
    vol = np.einsum("ij,ij->i", p0, np.cross(p1, p2)) / 6.0
    return np.bincount(face_cell[fid[tri]], weights=vol, minlength=n).astype(float)
