"""The display sculpture from one labelled voxel grid: the union's surface, made lighter by
vertex clustering, each triangle given the part whose voxels it bounds.

The renderer draws the sculpture opaque, so what it shows of the parts' overlapping surfaces is
their union's outer surface. That surface exists already (the union's marching cubes); here it is
made lighter for the renderer by clustering its vertices on a lattice of :data:`DISPLAY_CELL`
voxels, each cluster's vertex placed where its triangles' planes meet best
(:func:`cluster_surface`: about 3x fewer triangles, 99.9 % of the vertices within half a
millimetre, in a second where a mesh simplification took 26 s), and each triangle is labelled by one lookup in a
grid that holds, per voxel, a part that fills it, instead of a blur, marching cubes and a
simplification per part. The print mesh is simplified on its own, once, at print scale.
Each part's triangles get their own copies of their vertices (the renderer gives each vertex
its part's material slot), with the normals of the shared surface, so no seam shows between parts.
Coordinates: the fit's world frame (floor at z = 0, Z up, metres).
"""
from __future__ import annotations

import functools

import numpy as np

from .mesh import vertex_normals
from .parts import ATOMIC_NAMES
from .smoothing import NORMAL_ROUNDS, smooth_normals
from .voxel import VoxelGrid

#: the display's clustering cell, voxels: at 1.5 (7.5 mm at the default 5 mm voxels) the rendered
#: cartwheel's 5.1 M marching-cubes triangles become 1.79 M in 1.0 s, 99.9 % of the vertices within
#: 0.5 mm of the surface, and taiji's still moves 0.85/255 from the manifold3d simplification within
#: 1 mm it replaces (at 2 voxels: 1.07 M, 1.12/255; docs/experiments.md, "The display by vertex
#: clustering")
DISPLAY_CELL = 1.5


def cluster_surface(v: np.ndarray, f: np.ndarray, grid: VoxelGrid, cells: float = DISPLAY_CELL,
                    normal_rounds: int = NORMAL_ROUNDS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A closed surface on ``grid`` ((n, 3) m vertices, (m, 3) faces, outward; marching cubes of
    its occupancy) -> a lighter one for display ((k, 3) m, (l, 3) faces, the same orientation,
    (k, 3) float32 unit normals: the area-weighted mean of the full surface's normals in each
    cluster, so that it shades as the full surface does):
    vertices clustered on cubes of ``cells`` voxels (offset a quarter voxel from the voxel
    centres, so that no marching-cubes vertex lies on a cube's side), each cluster one vertex at
    the point that minimises the area-weighted squared distances to its triangles' planes (their
    quadric, regularised towards the cluster's mean by 1e-3 of its trace, kept within 0.75 cube
    of that mean); triangles whose corners fall in fewer than three clusters are dropped, and
    repeated ones kept once; then ``normal_rounds`` of
    :func:`~mosculp.sculpture.smoothing.smooth_normals` on the result (the terraces' longest
    ripples out of the shading). The result need not be closed or manifold (a sheet thinner than a
    cube folds onto itself): it is for drawing, not for printing."""
    if len(f) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 3), np.float32)
    f = np.asarray(f, np.int64)
    ijk = np.floor(((v - grid.origin) / grid.h - 0.25) / cells).astype(np.int64)
    ijk -= ijk.min(0)
    dims = ijk.max(0) + 1
    uniq, cid = np.unique((ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2], return_inverse=True)
    k, cid = len(uniq), cid.reshape(-1)
    q, count, total = cluster_quadrics(v, f, cid, k)
    mean = total / count[:, None]
    A = np.empty((k, 3, 3))
    for r, (i, j) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        A[:, i, j] = A[:, j, i] = q[:, r]
    eps = 1e-3 * (q[:, 0] + q[:, 3] + q[:, 5]) + 1e-30
    A += eps[:, None, None] * np.eye(3)
    x = np.linalg.solve(A, (eps[:, None] * mean - q[:, 6:9])[..., None])[..., 0]
    reach = 0.75 * cells * grid.h
    x = mean + np.clip(x - mean, -reach, reach)
    fc = cid[f]                                                          # (m, 3) the corners' clusters
    fc = fc[(fc[:, 0] != fc[:, 1]) & (fc[:, 1] != fc[:, 2]) & (fc[:, 0] != fc[:, 2])]
    lo = fc.argmin(1)                                                    # each triangle from its lowest corner:
    fc = np.take_along_axis(fc, (lo[:, None] + np.arange(3)) % 3, 1)     # one key per orientation
    order = np.lexsort((fc[:, 2], fc[:, 0] * k + fc[:, 1]))
    s = fc[order]
    first = order[np.r_[True, (s[1:] != s[:-1]).any(1)]]
    fc = fc[np.sort(first)]
    used = np.zeros(k, bool)
    used[fc.ravel()] = True
    new = np.cumsum(used) - 1
    normals = q[used, 9:12]
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    return x[used], new[fc], smooth_normals(normals, new[fc], normal_rounds)


def cluster_quadrics(v: np.ndarray, f: np.ndarray, cid: np.ndarray, k: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, 3) m vertices, (m, 3) faces, (n,) each vertex's cluster 0..k-1 -> ((k, 12) per cluster
    the sums over its triangle corners of the area-weighted plane quadric (n n^T as xx, xy, xz,
    yy, yz, zz; n d as x, y, z; d = -n.a) and of the area-weighted unit normal; (k,) vertices;
    (k, 3) their coordinates summed). Compiled when numba is installed (no per-triangle arrays:
    numpy's twelve weights of 5 M triangles cost seconds of fresh memory), else numpy."""
    try:
        kernel = _quadric_kernel()
    except ImportError:
        return _quadrics_numpy(v, f, cid, k)
    q, count, total = np.zeros((k, 12)), np.zeros(k), np.zeros((k, 3))
    kernel(np.ascontiguousarray(v, np.float64), f, cid, q, count, total)
    return q, count, total


def _quadrics_numpy(v, f, cid, k):
    """:func:`cluster_quadrics` in vectorised numpy."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    area = np.linalg.norm(n, axis=1)
    n /= np.maximum(area, 1e-300)[:, None]
    d = -(n * a).sum(1)
    w = 0.5 * area
    rows = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
    terms = [w * n[:, i] * n[:, j] for i, j in rows] + [w * n[:, i] * d for i in range(3)] + [w * n[:, i] for i in range(3)]
    fc = cid[f]
    q = np.stack([sum(np.bincount(fc[:, corner], t, minlength=k) for corner in range(3)) for t in terms], 1)
    count = np.bincount(cid, minlength=k).astype(np.float64)
    total = np.stack([np.bincount(cid, v[:, j], minlength=k) for j in range(3)], 1)
    return q, count, total


@functools.cache
def _quadric_kernel():
    """The compiled pass of :func:`cluster_quadrics` (ImportError without numba)."""
    import numba

    @numba.njit(cache=True, nogil=True)
    def kernel(v, f, cid, q, count, total):                     # pragma: no cover - compiled
        row = np.empty(12)
        for t in range(f.shape[0]):
            a, b, c = f[t, 0], f[t, 1], f[t, 2]
            e0, e1, e2 = v[b, 0] - v[a, 0], v[b, 1] - v[a, 1], v[b, 2] - v[a, 2]
            g0, g1, g2 = v[c, 0] - v[a, 0], v[c, 1] - v[a, 1], v[c, 2] - v[a, 2]
            n0, n1, n2 = e1 * g2 - e2 * g1, e2 * g0 - e0 * g2, e0 * g1 - e1 * g0
            area = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            s = 1.0 / max(area, 1e-300)
            n0, n1, n2 = n0 * s, n1 * s, n2 * s
            d = -(n0 * v[a, 0] + n1 * v[a, 1] + n2 * v[a, 2])
            w = 0.5 * area
            row[0], row[1], row[2] = w * n0 * n0, w * n0 * n1, w * n0 * n2
            row[3], row[4], row[5] = w * n1 * n1, w * n1 * n2, w * n2 * n2
            row[6], row[7], row[8] = w * n0 * d, w * n1 * d, w * n2 * d
            row[9], row[10], row[11] = w * n0, w * n1, w * n2
            for corner in range(3):
                cc = cid[f[t, corner]]
                for r in range(12):
                    q[cc, r] += row[r]
        for i in range(v.shape[0]):
            cc = cid[i]
            count[cc] += 1.0
            for j in range(3):
                total[cc, j] += v[i, j]
    return kernel


def label_grid(placed: dict, grid: VoxelGrid) -> np.ndarray:
    """Part boxes placed on ``grid`` ({name: ((3,) first voxel in the grid, (a, b, c) bool)}, as
    :func:`~.union.merge_parts` returns them) -> (nx, ny, nz) int8: per voxel the index in
    ``ATOMIC_NAMES`` of a part that fills it (the last in that order: hands and feet over the
    arms, legs and torso they touch), -1 where none does."""
    lab = np.full(grid.shape, -1, np.int8)
    for name in sorted(placed, key=ATOMIC_NAMES.index):
        i0, o = placed[name]
        box = lab[tuple(slice(int(i0[k]), int(i0[k]) + o.shape[k]) for k in range(3))]
        box[o] = ATOMIC_NAMES.index(name)
    return lab


def face_labels(v: np.ndarray, f: np.ndarray, lab: np.ndarray, grid: VoxelGrid, reach: int = 3) -> np.ndarray:
    """(n, 3) m vertices, (m, 3) faces of an outward surface of the labelled solid ``lab`` (as
    :func:`label_grid`) -> (m,) int: per triangle the part that holds most of the 3 x 3 x 3
    voxels around the point half a voxel inside its centre, each voxel weighted by a Gaussian of
    one voxel (a part's crumb thinner than a voxel, which the blurred surfaces do not show, loses
    to the part around it); where none of them is labelled, the nearest labelled voxel within
    ``reach`` voxels; else -1 (a triangle of no part: a base plate)."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    x = ((a + b + c) / 3 - 0.5 * grid.h * n - grid.origin) / grid.h       # grid voxel units
    base = np.rint(x).astype(np.int64)
    votes = np.zeros((len(f), len(ATOMIC_NAMES)), np.float32)
    shape = np.array(lab.shape)
    if len(base) and (base >= 0).all() and (base < shape).all():       # as always for the union's surface:
        padded = np.pad(lab, 1, constant_values=-1).ravel()             # flat lookups, no bounds to check
        stride = np.array([(shape[1] + 2) * (shape[2] + 2), shape[2] + 2, 1])
        flat = (base + 1) @ stride
        lookup = lambda o: padded[flat + o @ stride]                    # noqa: E731
    else:
        lookup = lambda o: _lookup(lab, base + o)                       # noqa: E731
    for off in np.ndindex(3, 3, 3):
        o = np.array(off) - 1
        lq = lookup(o)
        ok = np.flatnonzero(lq >= 0)
        votes[ok, lq[ok]] += np.float32(np.exp(-0.5 * float(o @ o)))     # one voxel per triangle and offset
    out = np.where(votes.max(1) > 0, votes.argmax(1), -1)
    todo = np.flatnonzero(out < 0)
    if len(todo):
        best = np.full(len(todo), np.inf)
        r = np.arange(-reach, reach + 1)
        for off in np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3):
            q = base[todo] + off
            lq = _lookup(lab, q)
            d = ((q - x[todo]) ** 2).sum(1)
            take = (lq >= 0) & (d < best)
            out[todo[take]], best[take] = lq[take], d[take]
    return out


def _lookup(lab: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(k, 3) int voxel indices -> (k,) labels, -1 outside the grid."""
    inside = (q >= 0).all(1) & (q < np.array(lab.shape)).all(1)
    out = np.full(len(q), -1, np.int64)
    qi = q[inside]
    out[inside] = lab[qi[:, 0], qi[:, 1], qi[:, 2]]
    return out


def labelled_display(v: np.ndarray, f: np.ndarray, lab: np.ndarray, grid: VoxelGrid,
                     normals: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """The union's surface ((n, 3) m, (m, 3) faces, outward) and the parts' labels on ``grid``
    (:func:`label_grid`) ->
    the display meshes ((k, 3) m vertices, each part's its own; (l, 3) faces; (l,) index of each
    triangle's part in ``ATOMIC_NAMES``; (k, 3) float32 unit normals of the shared surface:
    ``normals`` (n, 3) when given, as :func:`cluster_surface` gives them, else the surface's own).
    Triangles of no part (a base plate) are left out."""
    if len(f) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int64), np.zeros((0, 3), np.float32)
    pid = face_labels(v, f, lab, grid)
    normals = vertex_normals(v, f) if normals is None else normals
    keep = pid >= 0
    f, pid = f[keep], pid[keep]
    order = np.argsort(pid, kind="stable")
    f, pid = f[order], pid[order]
    key = pid[:, None] * np.int64(len(v)) + f                            # a vertex per (part, vertex)
    uniq, inv = np.unique(key.ravel(), return_inverse=True)
    src = uniq % len(v)
    return v[src], inv.reshape(-1, 3).astype(np.int64), pid, normals[src]
