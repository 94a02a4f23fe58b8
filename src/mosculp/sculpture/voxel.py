"""Union of many closed meshes by voxel occupancy, and its surface.

Each closed mesh is filled by ray parity along z: for every voxel column whose
centre lies inside a triangle's xy-projection, the crossing height is
recorded; sorted per (mesh, column), crossings pair up as entering/leaving,
and each pair adds +1 / -1 to a difference array along z. The union of all
meshes is where the running sum is positive, so samples are never stored as
separate grids. The surface is marching cubes (scikit-image) on the padded
occupancy: closed and consistently oriented by construction.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Grid:
    """Voxel grid: ``origin`` (3,) m of voxel (0, 0, 0)'s centre, ``h`` m, ``shape`` (nx, ny, nz)."""
    origin: np.ndarray
    h: float
    shape: tuple[int, int, int]

    @classmethod
    def around(cls, lo: np.ndarray, hi: np.ndarray, h: float, pad: int = 2) -> "Grid":
        """A grid covering the box [lo, hi] (m) with ``pad`` empty voxels on each side."""
        lo = np.asarray(lo, np.float64) - pad * h
        n = np.ceil((np.asarray(hi, np.float64) + pad * h - lo) / h).astype(int) + 1
        return cls(lo, float(h), tuple(int(v) for v in n))


def column_crossings(V: np.ndarray, F: np.ndarray, grid: Grid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(S, n, 3) vertices of S closed meshes sharing faces F (m, 3) -> crossings of the
    z-rays through voxel column centres: (sample (N,), column (N,) = i * ny + j, z (N,) m)."""
    S = V.shape[0]
    h, o = grid.h, grid.origin
    nx, ny, _ = grid.shape
    # a tiny irrational shift of the ray positions: no ray passes exactly through an edge
    ex, ey = 1.234567e-4 * h, 7.654321e-5 * h
    A, B, C = (V[:, F[:, k]].reshape(-1, 3).astype(np.float64) for k in range(3))
    sid = np.repeat(np.arange(S), len(F))
    gx = lambda x: (x - o[0] - ex) / h  # noqa: E731
    gy = lambda y: (y - o[1] - ey) / h  # noqa: E731
    xs = np.stack([A[:, 0], B[:, 0], C[:, 0]], 1)
    ys = np.stack([A[:, 1], B[:, 1], C[:, 1]], 1)
    i0 = np.ceil(gx(xs.min(1))).astype(np.int64)
    i1 = np.floor(gx(xs.max(1))).astype(np.int64)
    j0 = np.ceil(gy(ys.min(1))).astype(np.int64)
    j1 = np.floor(gy(ys.max(1))).astype(np.int64)
    ni, nj = np.maximum(i1 - i0 + 1, 0), np.maximum(j1 - j0 + 1, 0)
    cnt = ni * nj
    tri = np.repeat(np.arange(len(A)), cnt)
    if len(tri) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    start = np.cumsum(cnt) - cnt
    r = np.arange(len(tri)) - np.repeat(start, cnt)
    ci = i0[tri] + r // nj[tri]
    cj = j0[tri] + r % nj[tri]
    px = o[0] + ex + ci * h
    py = o[1] + ey + cj * h
    a, b, c = A[tri], B[tri], C[tri]
    # barycentric coordinates in the xy-projection
    d = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    ok = np.abs(d) > 1e-18
    d = np.where(ok, d, 1.0)
    l1 = ((b[:, 1] - c[:, 1]) * (px - c[:, 0]) + (c[:, 0] - b[:, 0]) * (py - c[:, 1])) / d
    l2 = ((c[:, 1] - a[:, 1]) * (px - c[:, 0]) + (a[:, 0] - c[:, 0]) * (py - c[:, 1])) / d
    l3 = 1 - l1 - l2
    inside = ok & (l1 >= 0) & (l2 >= 0) & (l3 >= 0) & (ci >= 0) & (ci < nx) & (cj >= 0) & (cj < ny)
    z = l1 * a[:, 2] + l2 * b[:, 2] + l3 * c[:, 2]
    return sid[tri][inside], (ci * ny + cj)[inside], z[inside]


class Union:
    """Accumulates closed meshes into one occupancy (see module docstring)."""

    def __init__(self, grid: Grid):
        self.grid = grid
        nx, ny, nz = grid.shape
        self.diff = np.zeros(nx * ny * (nz + 1), np.int32)
        self.odd_columns = 0

    def add(self, V: np.ndarray, F: np.ndarray) -> None:
        """Add S closed meshes: (S, n, 3) vertices sharing (m, 3) faces (world m)."""
        g = self.grid
        nz = g.shape[2]
        s, col, z = column_crossings(V, F, g)
        if len(z) == 0:
            return
        order = np.lexsort((z, col, s))
        s, col, z = s[order], col[order], z[order]
        key = s * (g.shape[0] * g.shape[1]) + col
        new = np.r_[True, key[1:] != key[:-1]]
        gid = np.cumsum(new) - 1
        first = np.nonzero(new)[0]
        rank = np.arange(len(z)) - first[gid]
        size = np.diff(np.r_[first, len(z)])[gid]
        good = size % 2 == 0                                   # a closed mesh crosses a ray an even number of times
        self.odd_columns += int((~good & new).sum())
        enter = good & (rank % 2 == 0)
        zi, zo, c = z[enter], z[np.nonzero(enter)[0] + 1], col[enter]
        k0 = np.ceil((zi - g.origin[2]) / g.h).astype(np.int64).clip(0, nz)
        k1 = (np.floor((zo - g.origin[2]) / g.h).astype(np.int64) + 1).clip(0, nz)
        m = k1 > k0
        n = len(self.diff)
        self.diff += np.bincount(c[m] * (nz + 1) + k0[m], minlength=n).astype(np.int32)
        self.diff -= np.bincount(c[m] * (nz + 1) + k1[m], minlength=n).astype(np.int32)

    def occupancy(self) -> np.ndarray:
        """(nx, ny, nz) bool: inside at least one mesh."""
        nx, ny, nz = self.grid.shape
        return np.cumsum(self.diff.reshape(nx, ny, nz + 1), axis=2)[..., :nz] > 0


def surface(occ: np.ndarray, grid: Grid, smooth: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Occupancy -> (vertices (n, 3) m, faces (m, 3)) closed, outward-oriented surface
    (marching cubes at 0.5; ``smooth`` > 0: Gaussian blur of the occupancy, in voxels, first)."""
    from skimage.measure import marching_cubes
    vol = np.pad(occ.astype(np.float32), 1)
    if smooth > 0:
        from scipy.ndimage import gaussian_filter
        vol = gaussian_filter(vol, smooth)
    if vol.max() <= 0.5:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    v, f, _, _ = marching_cubes(vol, 0.5, gradient_direction="ascent", allow_degenerate=False)
    v = (v - 1) * grid.h + grid.origin
    return v, f.astype(np.int64)


def thin_spots(occ: np.ndarray, grid: Grid, min_wall: float) -> tuple[int, np.ndarray | None]:
    """Voxels on the medial ridge of the solid whose local thickness (2 x distance to the
    outside) is below ``min_wall`` m: (count, (3,) world position of the thinnest, or None)."""
    from scipy.ndimage import distance_transform_edt, maximum_filter
    if not occ.any():
        return 0, None
    dist = distance_transform_edt(np.pad(occ, 1))[1:-1, 1:-1, 1:-1] * grid.h
    ridge = occ & (dist >= maximum_filter(dist, size=3))
    thick = 2 * dist
    bad = ridge & (thick < min_wall)
    if not bad.any():
        return 0, None
    idx = np.argwhere(bad)
    worst = idx[np.argmin(thick[bad])]
    return int(bad.sum()), grid.origin + worst * grid.h
