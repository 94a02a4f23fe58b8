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

import functools
from dataclasses import dataclass

import numpy as np


@dataclass
class VoxelGrid:
    """Voxel grid: ``origin`` (3,) m of voxel (0, 0, 0)'s centre, ``h`` m, ``shape`` (nx, ny, nz)."""
    origin: np.ndarray
    h: float
    shape: tuple[int, int, int]

    @classmethod
    def around(cls, lo: np.ndarray, hi: np.ndarray, h: float, pad: int = 2) -> "VoxelGrid":
        """A grid covering the box [lo, hi] (m) with ``pad`` empty voxels on each side."""
        lo = np.asarray(lo, np.float64) - pad * h
        n = np.ceil((np.asarray(hi, np.float64) + pad * h - lo) / h).astype(int) + 1
        return cls(lo, float(h), tuple(int(v) for v in n))


def column_crossings(V: np.ndarray, F: np.ndarray, grid: VoxelGrid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(S, n, 3) vertices of S closed meshes sharing faces F (m, 3) -> crossings of the
    z-rays through voxel column centres: (sample (N,), column (N,) = i * ny + j, z (N,) m)."""
    h, o = grid.h, grid.origin
    nx, ny, _ = grid.shape
    # a tiny irrational shift of the ray positions: no ray passes exactly through an edge
    ex, ey = 1.234567e-4 * h, 7.654321e-5 * h
    # cull first, in float32: most small triangles contain no column centre at all
    xy = V[..., :2].astype(np.float32)
    tx = xy[:, F, 0].reshape(-1, 3)
    ty = xy[:, F, 1].reshape(-1, 3)
    m = 1e-3                         # a margin for float32 rounding; the float64 test below decides
    i0 = np.ceil((tx.min(1) - (o[0] + ex)) / h - m).astype(np.int64)
    i1 = np.floor((tx.max(1) - (o[0] + ex)) / h + m).astype(np.int64)
    j0 = np.ceil((ty.min(1) - (o[1] + ey)) / h - m).astype(np.int64)
    j1 = np.floor((ty.max(1) - (o[1] + ey)) / h + m).astype(np.int64)
    ni, nj = np.maximum(i1 - i0 + 1, 0), np.maximum(j1 - j0 + 1, 0)
    live = np.nonzero(ni * nj)[0]
    i0, j0, ni, nj = i0[live], j0[live], ni[live], nj[live]
    cnt = ni * nj
    sid = live // len(F)
    fl = F[live % len(F)]
    A, B, C = (V[sid, fl[:, k]].astype(np.float64) for k in range(3))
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


class VoxelUnion:
    """Accumulates closed meshes into one occupancy (see module docstring)."""

    def __init__(self, grid: VoxelGrid):
        self.grid = grid
        nx, ny, nz = grid.shape
        self.diff = np.zeros(nx * ny * (nz + 1), np.int32)
        self.odd_columns = 0

    def add(self, V: np.ndarray, F: np.ndarray) -> None:
        """Add S closed meshes: (S, n, 3) vertices sharing (m, 3) faces (world m).
        Uses the numba kernel when numba is installed (7x faster, identical result)."""
        try:
            import numba  # noqa: F401
        except ImportError:
            return self.add_numpy(V, F)
        add_compiled(self, V, F)

    def add_numpy(self, V: np.ndarray, F: np.ndarray) -> None:
        """:meth:`add` in vectorised numpy."""
        g = self.grid
        nz = g.shape[2]
        s, col, z = column_crossings(V, F, g)
        if len(z) == 0:
            return
        key = s * (g.shape[0] * g.shape[1]) + col
        order = np.lexsort((z, key))
        key, col, z = key[order], col[order], z[order]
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
        """(nx, ny, nz) bool: inside at least one mesh (each column's running sum of the
        difference array; compiled when numba is installed: numpy's cumsum of a hand's 431 MB
        box took 3.4 s, the compiled lines 0.1 s, docs/experiments.md)."""
        nx, ny, nz = self.grid.shape
        diff = self.diff.reshape(nx * ny, nz + 1)
        try:
            kernel = _running_kernel()
        except ImportError:
            return (np.cumsum(diff, axis=1)[:, :nz] > 0).reshape(nx, ny, nz)
        out = np.empty((nx * ny, nz), bool)
        kernel(diff, out)
        return out.reshape(nx, ny, nz)


def surface(occ: np.ndarray, grid: VoxelGrid, smooth: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Occupancy -> (vertices (n, 3) m, faces (m, 3)) closed, outward-oriented surface
    (marching cubes at 0.5; ``smooth`` > 0: Gaussian blur of the occupancy, in voxels, first).

    Blurring can seal a narrow channel to the outside and leave an enclosed void; such voids
    are filled before marching cubes, so the surface is one outer shell per solid piece."""
    from skimage.measure import marching_cubes
    vol = np.zeros(tuple(n + 2 for n in occ.shape), np.float32)     # padded by one empty voxel, one allocation
    vol[1:-1, 1:-1, 1:-1] = occ
    if smooth > 0:
        vol = blur(vol, smooth)
        inside = vol > 0.5
        vol[fill_voids(inside) & ~inside] = 1.0
    if vol.max() <= 0.5:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    v, f, _, _ = marching_cubes(vol, 0.5, gradient_direction="ascent", allow_degenerate=False)
    v = (v - 1) * grid.h + grid.origin
    return v, f.astype(np.int64)


def blur(vol: np.ndarray, sigma: float, workers: int = 2) -> np.ndarray:
    """Gaussian blur (scipy's, truncated at 4 sigma) of a 3D array, computed in ``workers`` slabs
    along the first axis on threads (scipy releases the GIL); identical to one call."""
    from concurrent.futures import ThreadPoolExecutor

    from scipy.ndimage import gaussian_filter
    halo = int(4.0 * sigma + 0.5) + 1
    cuts = np.linspace(0, vol.shape[0], workers + 1).astype(int)
    out = np.empty_like(vol)

    def slab(k):
        a, b = cuts[k], cuts[k + 1]
        lo, hi = max(a - halo, 0), min(b + halo, vol.shape[0])
        out[a:b] = gaussian_filter(vol[lo:hi], sigma)[a - lo:a - lo + b - a]

    with ThreadPoolExecutor(workers) as ex:
        list(ex.map(slab, range(workers)))
    return out


def fill_voids(occ: np.ndarray) -> np.ndarray:
    """(nx, ny, nz) bool -> the same with every enclosed empty region filled: empty voxels not
    face-connected to the grid's border become solid (scipy's ``binary_fill_holes``). Compiled
    when numba is installed (:func:`outside_compiled`), else by one labelling of the empty space
    (:func:`fill_voids_labelled`); the same voxels either way."""
    try:
        kernels = _outside_kernels()
    except ImportError:
        return fill_voids_labelled(occ)
    return occ | ~outside_compiled(occ, kernels)


def fill_voids_labelled(occ: np.ndarray) -> np.ndarray:
    """:func:`fill_voids` by one labelling of the empty space instead of repeated dilations (~3x
    faster than ``binary_fill_holes``; its int32 labels are 4 bytes a voxel)."""
    from scipy.ndimage import label
    lab, n = label(~occ)
    outside = np.zeros(n + 1, bool)
    for face in (lab[0], lab[-1], lab[:, 0], lab[:, -1], lab[:, :, 0], lab[:, :, -1]):
        outside[np.unique(face)] = True
    outside[0] = True                                     # label 0: the solid itself
    return occ | ~outside[lab]


def outside_compiled(occ: np.ndarray, kernels=None) -> np.ndarray:
    """(nx, ny, nz) bool -> (nx, ny, nz) bool: the empty voxels face-connected to the grid's
    border. First every empty voxel that sees the border along an axis, both ways, through empty
    voxels (one pass per axis, lines in parallel); then a flood from those through the few empty
    voxels left (pockets, loops' insides), one byte a voxel instead of a labelling's four
    (the cartwheel's 200 M voxel grid: the labelling 1.4-4 s with its first-touch page faults,
    docs/experiments.md)."""
    rays, flood = kernels or _outside_kernels()
    occ = np.ascontiguousarray(occ, bool)
    out = np.zeros(occ.shape, np.uint8)
    rays(occ, out)
    flood(occ, out)
    return out.view(bool)


@functools.cache
def _outside_kernels():
    """The two compiled passes of :func:`outside_compiled` (ImportError without numba)."""
    import numba

    @numba.njit(cache=True, nogil=True)
    def across(o, f):                                       # pragma: no cover - compiled
        free = np.ones(o.shape[1], np.bool_)                # (a, b) plane: along its first axis, both ways
        for start, stop, step in ((0, o.shape[0], 1), (o.shape[0] - 1, -1, -1)):
            free[:] = True
            for a in range(start, stop, step):
                for b in range(o.shape[1]):
                    if o[a, b]:
                        free[b] = False
                    elif free[b]:
                        f[a, b] = 1

    @numba.njit(parallel=True, cache=True, nogil=True)
    def rays(occ, out):                                     # pragma: no cover - compiled
        nx, ny, nz = occ.shape
        for ij in numba.prange(nx * ny):                    # along z
            i, j = ij // ny, ij % ny
            k = 0
            while k < nz and not occ[i, j, k]:
                out[i, j, k] = 1
                k += 1
            k = nz - 1
            while k >= 0 and not occ[i, j, k]:
                out[i, j, k] = 1
                k -= 1
        for i in numba.prange(nx):                          # along y
            across(occ[i], out[i])
        for j in numba.prange(ny):                          # along x
            across(occ[:, j, :], out[:, j, :])

    @numba.njit(cache=True, nogil=True)
    def flood(occ, out):                                    # pragma: no cover - compiled
        nx, ny, nz = occ.shape
        o, f = occ.ravel(), out.ravel()
        sy, sx = nz, ny * nz
        left = 0
        for q in range(o.size):
            if not o[q] and f[q] == 0:
                left += 1
        if left == 0:
            return
        stack = np.empty(left, np.int64)
        top = 0
        for q in range(o.size):                             # the unknown empty voxels beside an outside one
            if o[q] or f[q] != 0:
                continue
            i, j, k = q // sx, (q // sy) % ny, q % nz
            if ((k > 0 and f[q - 1] == 1) or (k < nz - 1 and f[q + 1] == 1)
                    or (j > 0 and f[q - sy] == 1) or (j < ny - 1 and f[q + sy] == 1)
                    or (i > 0 and f[q - sx] == 1) or (i < nx - 1 and f[q + sx] == 1)):
                f[q] = 2                                    # queued (outside, not yet spread)
                stack[top] = q
                top += 1
        while top > 0:
            top -= 1
            q = stack[top]
            f[q] = 1
            i, j, k = q // sx, (q // sy) % ny, q % nz
            for d in range(6):
                if d == 0:
                    if k == 0:
                        continue
                    r = q - 1
                elif d == 1:
                    if k == nz - 1:
                        continue
                    r = q + 1
                elif d == 2:
                    if j == 0:
                        continue
                    r = q - sy
                elif d == 3:
                    if j == ny - 1:
                        continue
                    r = q + sy
                elif d == 4:
                    if i == 0:
                        continue
                    r = q - sx
                else:
                    if i == nx - 1:
                        continue
                    r = q + sx
                if not o[r] and f[r] == 0:
                    f[r] = 2
                    stack[top] = r
                    top += 1

    return rays, flood


def merge_box(old: tuple[np.ndarray, np.ndarray] | None, i0: np.ndarray,
              o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OR the occupancy ``o`` (nx, ny, nz) bool, whose first voxel has lattice index ``i0`` (3,),
    into ``old`` = (lattice index (3,), occupancy) or None, growing the box when needed.
    Returns (lattice index (3,), occupancy)."""
    if old is None:
        return i0, o
    j0, p = old
    lo = np.minimum(i0, j0)
    hi = np.maximum(i0 + np.array(o.shape), j0 + np.array(p.shape))
    if (lo == j0).all() and (hi == j0 + np.array(p.shape)).all():
        out = p
    else:
        out = np.zeros(tuple(int(x) for x in hi - lo), bool)
        d = j0 - lo
        out[d[0]:d[0] + p.shape[0], d[1]:d[1] + p.shape[1], d[2]:d[2] + p.shape[2]] = p
    d = i0 - lo
    out[d[0]:d[0] + o.shape[0], d[1]:d[1] + o.shape[1], d[2]:d[2] + o.shape[2]] |= o
    return lo, out


def clean_occupancy(occ: np.ndarray, keep_fraction: float = 0.01) -> tuple[np.ndarray, int, int]:
    """(nx, ny, nz) bool -> (the same with sealed cavities filled and islands smaller than
    ``keep_fraction`` of the largest piece dropped, islands dropped, face-connected pieces kept).
    The islands are voxel crumbs of fingers thinner than a voxel."""
    occ = fill_voids(occ)
    lab, n = pieces_of(occ)
    if n <= 1:
        return occ, 0, int(n)
    size = label_sizes(lab, n)
    size[0] = 0
    small = size < keep_fraction * size.max()
    small[0] = True
    dropped = int(small[1:].sum())
    return ~small[lab], dropped, int(n) - dropped


def label_sizes(lab: np.ndarray, n: int) -> np.ndarray:
    """(...) integer labels 0..n -> (n + 1,) int64 voxels of each: ``np.bincount``, compiled when
    numba is installed (bincount casts two-byte labels to eight: 1.6 GB on the cartwheel's grid,
    up to 5 s)."""
    try:
        kernel = _count_kernel()
    except ImportError:
        return np.bincount(lab.ravel(), minlength=n + 1)
    out = np.zeros(n + 1, np.int64)
    kernel(lab.ravel(), out)
    return out


@functools.cache
def _count_kernel():
    """The compiled counter of :func:`label_sizes` (ImportError without numba)."""
    import numba

    @numba.njit(cache=True, nogil=True)
    def count(lab, out):                                    # pragma: no cover - compiled
        for q in range(lab.size):
            out[lab[q]] += 1
    return count


def pieces_of(occ: np.ndarray) -> tuple[np.ndarray, int]:
    """(nx, ny, nz) bool -> (labels of its face-connected pieces, 1..n, 0 outside; n): scipy's
    ``label``, into two bytes a voxel where n allows (a fresh 4-byte array of the cartwheel's
    200 M voxels cost up to 3 s of first-touch page faults)."""
    from scipy.ndimage import label
    lab = np.empty(occ.shape, np.uint16)
    try:
        return lab, int(label(occ, output=lab))
    except RuntimeError:                                    # more than 65,535 pieces
        del lab
        lab, n = label(occ)
        return lab, int(n)


def thin_spots(occ: np.ndarray, grid: VoxelGrid, min_wall: float) -> tuple[int, np.ndarray | None]:
    """Voxels on the medial ridge of the solid whose local thickness (2 x distance to the
    outside) is below ``min_wall`` m: (count, (3,) world position of the thinnest, or None).

    Only the surface band matters: such a voxel lies within ``min_wall / 2`` of the outside, and
    so do its neighbours but for one voxel diagonal, so only the band's voxels are tested as
    ridges. The distances come from :func:`outside_distance` (compiled, the whole grid) or,
    without numba, tile by tile (:func:`band_distance`, exact up to that depth, on the tiles that
    hold solid; where solid fills more than ``1 / 4`` of the tiles the whole grid's check runs
    instead: the halos would cost more than they save). The result equals
    :func:`thin_spots_whole`'s either way."""
    if not occ.any() or min_wall <= 2 * grid.h:
        return 0, None            # every solid voxel is >= 1 voxel from the outside: >= 2 h thick
    depth = int(np.ceil(min_wall / 2 / grid.h)) + 2                     # voxels: r + a diagonal
    if _compiled():
        dist = np.minimum(outside_distance(occ), depth)                 # the whole grid, compiled: faster
    elif solid_tiles(occ) > 0.25:
        return thin_spots_whole(occ, grid, min_wall)
    else:
        dist = band_distance(occ, depth)
    cand = np.flatnonzero((dist < depth) & occ)
    ijk = np.stack(np.unravel_index(cand, occ.shape), 1)
    d = dist.ravel()[cand] * grid.h
    best = np.full(len(cand), -np.inf)
    for off in np.ndindex(3, 3, 3):                   # maximum_filter(size=3), reflect: clipped neighbours
        nb = np.clip(ijk + np.array(off) - 1, 0, np.array(occ.shape) - 1)
        best = np.maximum(best, dist[nb[:, 0], nb[:, 1], nb[:, 2]] * grid.h)
    thick = 2 * d
    bad = (d >= best) & (thick < min_wall)
    if not bad.any():
        return 0, None
    worst = ijk[bad][np.argmin(thick[bad])]
    return int(bad.sum()), grid.origin + worst * grid.h


def solid_tiles(occ: np.ndarray, tile: int = 48) -> float:
    """(nx, ny, nz) bool -> the share of its ``tile``-voxel tiles that hold solid."""
    n = [int(np.ceil(x / tile)) for x in occ.shape]
    pad = np.pad(occ, [(0, k * tile - x) for k, x in zip(n, occ.shape)])
    return float(pad.reshape(n[0], tile, n[1], tile, n[2], tile).any((1, 3, 5)).mean())


def outside_distance(occ: np.ndarray) -> np.ndarray:
    """(nx, ny, nz) bool -> (nx, ny, nz) float64 exact Euclidean distance (voxels) of each solid
    voxel to the nearest empty one, the grid's outside counting as empty (0 for empty voxels):
    ``distance_transform_edt(np.pad(occ, 1))[1:-1, 1:-1, 1:-1]``. Compiled (Felzenszwalb and
    Huttenlocher's lower envelope of parabolas, one axis at a time, lines in parallel) when numba
    is installed: the same values (integer squared distances, then their square roots)."""
    try:
        kernels = _edt_kernels()
    except ImportError:
        from scipy.ndimage import distance_transform_edt
        return distance_transform_edt(np.pad(occ, 1))[1:-1, 1:-1, 1:-1]
    first, envelope = kernels
    occ = np.ascontiguousarray(occ, bool)
    sq = np.empty(occ.shape, np.int32)                     # (squares below 2^31 up to 26,000 voxels a side)
    first(occ, sq)                                           # along z (contiguous): 1D distances squared
    for axis in (1, 0):                                      # then y and x, each line's lower envelope
        moved = np.ascontiguousarray(np.moveaxis(sq, axis, -1))
        envelope(moved)
        sq = np.moveaxis(moved, -1, axis)
    return np.sqrt(sq)


_EDT = None


def _compiled() -> bool:
    """Whether numba is there for :func:`outside_distance`."""
    try:
        _edt_kernels()
        return True
    except ImportError:
        return False


def _edt_kernels():
    """The two compiled passes of :func:`outside_distance` (ImportError without numba)."""
    global _EDT
    if _EDT is not None:
        return _EDT
    import numba

    @numba.njit(parallel=True, cache=True)
    def first(occ, sq):                                     # pragma: no cover - compiled
        nx, ny, nz = occ.shape
        for ij in numba.prange(nx * ny):
            i, j = ij // ny, ij % ny
            last = -1                                        # the outside before the line
            for k in range(nz):
                if not occ[i, j, k]:
                    last = k
                sq[i, j, k] = (k - last) ** 2
            nxt = nz                                         # the outside after it
            for k in range(nz - 1, -1, -1):
                if not occ[i, j, k]:
                    nxt = k
                d = (nxt - k) ** 2
                if d < sq[i, j, k]:
                    sq[i, j, k] = d

    @numba.njit(parallel=True, cache=True)
    def envelope(sq):                                       # pragma: no cover - compiled
        a, b, n = sq.shape
        for ab in numba.prange(a * b):
            i, j = ab // b, ab % b
            f = np.empty(n + 2, np.int64)                    # the line with an empty voxel at each end
            f[0] = 0
            f[n + 1] = 0
            for q in range(n):
                f[q + 1] = sq[i, j, q]
            v = np.empty(n + 2, np.int64)
            z = np.empty(n + 3, np.float64)
            k = 0
            v[0] = 0
            z[0] = -np.inf
            z[1] = np.inf
            for q in range(1, n + 2):
                p = v[k]
                s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
                while s <= z[k]:                             # (z[0] = -inf ends it)
                    k -= 1
                    p = v[k]
                    s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
                k += 1
                v[k] = q
                z[k] = s
                z[k + 1] = np.inf
            k = 0
            for q in range(1, n + 1):
                while z[k + 1] < q:
                    k += 1
                p = v[k]
                sq[i, j, q - 1] = (q - p) ** 2 + f[p]

    _EDT = (first, envelope)
    return _EDT


def band_distance(occ: np.ndarray, depth: int, tile: int = 48) -> np.ndarray:
    """(nx, ny, nz) bool -> (nx, ny, nz) float64 distance (voxels) of each solid voxel to the
    nearest empty one, the grid's outside counting as empty (scipy's exact Euclidean distance
    transform), exact where it is below ``depth`` and ``depth`` elsewhere (empty voxels: 0).
    Computed on ``tile``-voxel tiles that hold solid, each with a ``depth``-voxel halo."""
    from scipy.ndimage import distance_transform_edt
    out = np.zeros(occ.shape)
    pad = np.pad(occ, 1)
    n = np.array(occ.shape)
    for t in np.ndindex(*(int(x) for x in np.ceil(n / tile))):
        a = np.array(t) * tile
        b = np.minimum(a + tile, n)
        if not occ[a[0]:b[0], a[1]:b[1], a[2]:b[2]].any():
            continue
        lo, hi = np.maximum(a - depth, -1), np.minimum(b + depth, n + 1)      # in grid voxels
        win = pad[lo[0] + 1:hi[0] + 1, lo[1] + 1:hi[1] + 1, lo[2] + 1:hi[2] + 1]
        d = distance_transform_edt(win) if not win.all() else np.full(win.shape, float(depth))
        c = a - lo
        out[a[0]:b[0], a[1]:b[1], a[2]:b[2]] = np.minimum(
            d[c[0]:c[0] + b[0] - a[0], c[1]:c[1] + b[1] - a[1], c[2]:c[2] + b[2] - a[2]], depth)
    return out


def thin_spots_whole(occ: np.ndarray, grid: VoxelGrid, min_wall: float) -> tuple[int, np.ndarray | None]:
    """:func:`thin_spots` by the distance transform of the whole grid (the reference it equals)."""
    from scipy.ndimage import distance_transform_edt, maximum_filter
    if not occ.any() or min_wall <= 2 * grid.h:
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


def _parity_kernel():
    """The union's inner loop, compiled with numba (same rule as :func:`column_crossings`).

    Per sample, each column's crossing heights go into a fixed slot array (``K`` per column);
    afterwards only the touched columns are sorted and turned into spans. A column crossed more
    than ``K`` times by one sample counts as odd (dropped for that sample), like an odd count."""
    import numba

    @numba.njit(cache=True, nogil=True)
    def kernel(V, F, ox, oy, oz, h, nx, ny, nz, ex, ey, diff):      # pragma: no cover - compiled
        S = V.shape[0]
        m = F.shape[0]
        n = V.shape[1]
        K = 16
        cnt = np.zeros(nx * ny, np.int32)
        zb = np.empty(nx * ny * K, np.float32)
        touched = np.empty(nx * ny, np.int64)
        buf = np.empty(K, np.float32)
        U = np.empty(n)
        W = np.empty(n)
        ih = 1.0 / h
        odd = 0
        for s in range(S):
            for q in range(n):                     # column coordinates of the vertices, once per sample
                U[q] = (np.float64(V[s, q, 0]) - ox - ex) * ih
                W[q] = (np.float64(V[s, q, 1]) - oy - ey) * ih
            ntouch = 0
            for t in range(m):
                fa, fb, fc = F[t, 0], F[t, 1], F[t, 2]
                a0, b0, c0 = U[fa], U[fb], U[fc]
                i0 = int(np.ceil(min(a0, b0, c0)))
                i1 = int(np.floor(max(a0, b0, c0)))
                if i1 < i0:
                    continue
                a1, b1, c1 = W[fa], W[fb], W[fc]
                j0 = int(np.ceil(min(a1, b1, c1)))
                j1 = int(np.floor(max(a1, b1, c1)))
                if j1 < j0:
                    continue
                d = (b1 - c1) * (a0 - c0) + (c0 - b0) * (a1 - c1)
                if abs(d) <= 1e-12:
                    continue
                inv = 1.0 / d
                a2, b2, c2 = V[s, fa, 2], V[s, fb, 2], V[s, fc, 2]
                for i in range(max(i0, 0), min(i1, nx - 1) + 1):
                    for j in range(max(j0, 0), min(j1, ny - 1) + 1):
                        l1 = ((b1 - c1) * (i - c0) + (c0 - b0) * (j - c1)) * inv
                        l2 = ((c1 - a1) * (i - c0) + (a0 - c0) * (j - c1)) * inv
                        l3 = 1.0 - l1 - l2
                        if l1 >= 0 and l2 >= 0 and l3 >= 0:
                            c = i * ny + j
                            k = cnt[c]
                            if k == 0:
                                touched[ntouch] = c
                                ntouch += 1
                            if k < K:
                                zb[c * K + k] = l1 * a2 + l2 * b2 + l3 * c2
                            cnt[c] = k + 1
            for r in range(ntouch):
                c = touched[r]
                k = cnt[c]
                cnt[c] = 0
                if k % 2 == 1 or k > K:
                    odd += 1
                    continue
                for x in range(k):
                    buf[x] = zb[c * K + x]
                for x in range(1, k):                          # insertion sort: a handful of values
                    v = buf[x]
                    y = x - 1
                    while y >= 0 and buf[y] > v:
                        buf[y + 1] = buf[y]
                        y -= 1
                    buf[y + 1] = v
                for x in range(0, k, 2):
                    k0 = min(max(int(np.ceil((buf[x] - oz) * ih)), 0), nz)
                    k1 = min(max(int(np.floor((buf[x + 1] - oz) * ih)) + 1, 0), nz)
                    if k1 > k0:
                        diff[c * (nz + 1) + k0] += 1
                        diff[c * (nz + 1) + k1] -= 1
        return odd

    return kernel


_KERNEL = None


@functools.cache
def _running_kernel():
    """The compiled running sum of :meth:`VoxelUnion.occupancy` (ImportError without numba):
    (columns, nz + 1) int32 differences -> (columns, nz) bool, lines in parallel."""
    import numba

    @numba.njit(parallel=True, cache=True, nogil=True)
    def running(diff, out):                                         # pragma: no cover - compiled
        for c in numba.prange(out.shape[0]):
            acc = 0
            for k in range(out.shape[1]):
                acc += diff[c, k]
                out[c, k] = acc > 0
    return running


def add_compiled(u: "VoxelUnion", V: np.ndarray, F: np.ndarray) -> None:
    """:meth:`VoxelUnion.add` through the numba kernel (tens of times faster); same result."""
    global _KERNEL
    if _KERNEL is None:
        _KERNEL = _parity_kernel()
    g = u.grid
    nx, ny, nz = g.shape
    u.odd_columns += int(_KERNEL(np.ascontiguousarray(V, np.float32), np.ascontiguousarray(F, np.int64),
                                 float(g.origin[0]), float(g.origin[1]), float(g.origin[2]), float(g.h),
                                 nx, ny, nz, 1.234567e-4 * g.h, 7.654321e-5 * g.h, u.diff))
