"""The display sculpture from one labelled voxel grid: the union's surface, each triangle given the
part whose voxels it bounds.

The renderer draws the sculpture opaque, so what it shows of the parts' overlapping surfaces is
their union's outer surface. That surface exists already (the print mesh, simplified once, at
print scale); here each of its triangles is labelled by one lookup in a grid that holds, per
voxel, a part that fills it, instead of a blur, marching cubes and a simplification per part.
Each part's triangles get their own copies of their vertices (the renderer gives each vertex
its part's material slot), with the normals of the shared surface, so no seam shows between parts.
Coordinates: the fit's world frame (floor at z = 0, Z up, metres).
"""
from __future__ import annotations

import numpy as np

from .mesh import vertex_normals
from .parts import ATOMIC_NAMES
from .voxel import VoxelGrid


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


def labelled_display(v: np.ndarray, f: np.ndarray, lab: np.ndarray, grid: VoxelGrid) -> tuple[np.ndarray, ...]:
    """The union's surface ((n, 3) m, (m, 3) faces, outward) and the parts' labels on ``grid``
    (:func:`label_grid`) ->
    the display meshes ((k, 3) m vertices, each part's its own; (l, 3) faces; (l,) index of each
    triangle's part in ``ATOMIC_NAMES``; (k, 3) float32 unit normals of the shared surface).
    Triangles of no part (a base plate) are left out."""
    if len(f) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int64), np.zeros((0, 3), np.float32)
    pid = face_labels(v, f, lab, grid)
    normals = vertex_normals(v, f)
    keep = pid >= 0
    f, pid = f[keep], pid[keep]
    order = np.argsort(pid, kind="stable")
    f, pid = f[order], pid[order]
    key = pid[:, None] * np.int64(len(v)) + f                            # a vertex per (part, vertex)
    uniq, inv = np.unique(key.ravel(), return_inverse=True)
    src = uniq % len(v)
    return v[src], inv.reshape(-1, 3).astype(np.int64), pid, normals[src]
