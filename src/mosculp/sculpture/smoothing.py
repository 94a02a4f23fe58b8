"""Smoothing the union's surface: the voxel terraces taken out (docs/sculpture.md, "Terraces").

Marching cubes of a blurred binary occupancy leaves terraces on every broad face that is not
aligned with the grid: a plane at a slope of 1 in 8 is a staircase of one-voxel steps 8 voxels
apart, and a 0.8-voxel blur barely touches a ripple that long (its fundamental falls by
exp(-2 pi^2 sigma^2 / P^2) = 0.82 at P = 8). The shading shows them as contour lines across
the sweep. Two passes take them out:

- :func:`taubin`: the surface's vertices smoothed by Taubin's lambda|mu filter (a shrinking
  step, then an inflating one: no shrinkage of a smooth shape, so an arm of 3 voxels' radius
  keeps it), each vertex kept within ``clamp`` voxels of where marching cubes put it, so the
  surface stays within half a voxel of the union's, and the two sides of the thinnest sheet
  marching cubes leaves (about a voxel thick after the blur) can at most meet, not cross.
- :func:`smooth_normals`: the display's normals averaged over their neighbours (the
  geometry unchanged), which takes the longest ripples out of the shading.

The neighbour sums are one compiled pass over the triangles (numba; scipy's sparse product
without it, the same sums). Uniform weights: every vertex's mean of its neighbours, a
neighbour counted once per triangle the two share (twice on a closed surface, so the mean is
the plain one there).
"""
from __future__ import annotations

import functools

import numpy as np

#: Taubin's two steps (lambda > 0 shrinks, mu < -lambda inflates; pass band k < 1/l + 1/m = 0.08)
TAUBIN_LAMBDA, TAUBIN_MU = 0.6, -0.63
#: lambda|mu rounds of the union's surface (:func:`taubin`)
SURFACE_ROUNDS = 10
#: the farthest a vertex of the union's surface moves, in voxels
SURFACE_CLAMP = 0.5
#: rounds of the display's normal averaging (:func:`smooth_normals`)
NORMAL_ROUNDS = 10


def normal_rounds(smooth_rounds: int) -> int:
    """The display's rounds of :func:`smooth_normals` for a sculpture made with ``smooth_rounds``
    of :func:`taubin` (``SculptConfig.smooth_rounds``): none when its surface was left unsmoothed."""
    return NORMAL_ROUNDS if smooth_rounds > 0 else 0


#: the most accumulators the compiled passes fill at once (one per thread, each (n, 3) float64)
MAX_PARTS = 4


def neighbour_sums(x: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(n, 3) per-vertex values, (m, 3) faces -> (n, 3) float64: per vertex, the sum of its
    neighbours' values over the triangles it is in (each triangle adds its other two corners)."""
    x = np.ascontiguousarray(x, np.float64)
    f = np.ascontiguousarray(f, np.int64)
    try:
        kernels = _kernels()
    except ImportError:
        return adjacency(f, len(x)) @ x
    buf = _buffers(len(x), kernels)
    kernels.accumulate(x, f, buf)
    return buf.sum(0)


def neighbour_counts(f: np.ndarray, n: int) -> np.ndarray:
    """(m, 3) faces, n vertices -> (n,) how many neighbours :func:`neighbour_sums` adds per vertex
    (twice the triangles it is in; at least 1, so a lone vertex divides by 1)."""
    return np.maximum(2 * np.bincount(np.asarray(f).ravel(), minlength=n), 1).astype(np.float64)


def adjacency(f: np.ndarray, n: int):
    """The (n, n) sparse matrix of :func:`neighbour_sums` (scipy; duplicates summed)."""
    import scipy.sparse as sp
    a, b, c = f[:, 0], f[:, 1], f[:, 2]
    rows = np.concatenate([a, a, b, b, c, c])
    cols = np.concatenate([b, c, a, c, a, b])
    return sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))


def taubin(v: np.ndarray, f: np.ndarray, h: float, rounds: int = SURFACE_ROUNDS,
           lam: float = TAUBIN_LAMBDA, mu: float = TAUBIN_MU, clamp: float = SURFACE_CLAMP) -> np.ndarray:
    """(n, 3) m vertices of a surface with (m, 3) faces on a grid of ``h`` m voxels -> (n, 3) the
    vertices after ``rounds`` of Taubin's lambda|mu smoothing (x += w (mean of neighbours - x),
    w = lam then mu), each kept within ``clamp`` voxels of its start after every round. The
    faces are unchanged, so a closed surface stays closed. Compiled when numba is installed
    (the triangles shared among threads, one accumulator each), else scipy's sparse product."""
    v0 = np.ascontiguousarray(v, np.float64)
    if rounds <= 0 or len(f) == 0:
        return v0
    f = np.ascontiguousarray(f, np.int64)
    inv = 1.0 / neighbour_counts(f, len(v0))
    far = clamp * h
    try:
        kernels = _kernels()
    except ImportError:
        return taubin_sparse(v0, f, inv, rounds, lam, mu, far)
    x = v0.copy()
    kernels.taubin(x, v0, f, inv, rounds, lam, mu, far, _buffers(len(x), kernels))
    return x


def taubin_sparse(v0: np.ndarray, f: np.ndarray, inv: np.ndarray, rounds: int, lam: float, mu: float,
                  far: float) -> np.ndarray:
    """:func:`taubin` with scipy's sparse product (the reference of the compiled rounds): ``v0``
    (n, 3) m, ``inv`` (n,) 1 / :func:`neighbour_counts`, ``far`` m the farthest move."""
    A = adjacency(f, len(v0))
    x = v0.copy()
    for _ in range(rounds):
        for w in (lam, mu):
            x += w * ((A @ x) * inv[:, None] - x)
        d = x - v0
        r = np.sqrt((d * d).sum(1))
        over = r > far
        x[over] = v0[over] + d[over] * (far / r[over])[:, None]
    return x


def smooth_normals(n: np.ndarray, f: np.ndarray, rounds: int = NORMAL_ROUNDS) -> np.ndarray:
    """(k, 3) unit vertex normals of a mesh with (l, 3) faces -> (k, 3) float32 unit normals
    after ``rounds`` of averaging each with its neighbours (n <- unit(n + sum of neighbours));
    a vertex in no triangle keeps its own. Compiled when numba is installed."""
    x = np.array(n, np.float64)
    if rounds <= 0 or len(f) == 0:
        return x.astype(np.float32)
    f = np.ascontiguousarray(f, np.int64)
    try:
        kernels = _kernels()
    except ImportError:
        A = adjacency(f, len(x))
        for _ in range(rounds):
            x = x + A @ x
            x /= np.maximum(np.sqrt((x * x).sum(1)), 1e-12)[:, None]
        return x.astype(np.float32)
    kernels.normals(x, f, rounds, _buffers(len(x), kernels))
    return x.astype(np.float32)


def _buffers(n: int, kernels) -> np.ndarray:
    """(parts, n, 3) float64 accumulators, one per thread up to :data:`MAX_PARTS`."""
    return np.empty((max(1, min(MAX_PARTS, kernels.threads())), n, 3))


@functools.cache
def _kernels():
    """The compiled passes (ImportError without numba): ``accumulate`` the neighbour sums into one
    buffer per share of the triangles, ``taubin`` and ``normals`` the whole rounds."""
    import types

    import numba

    @numba.njit(parallel=True, cache=True, nogil=True)
    def accumulate(x, f, buf):                                         # pragma: no cover - compiled
        parts, m = buf.shape[0], f.shape[0]
        for p in numba.prange(parts):
            o = buf[p]
            o[:, :] = 0.0
            for t in range(p * m // parts, (p + 1) * m // parts):
                a, b, c = f[t, 0], f[t, 1], f[t, 2]
                for k in range(3):
                    xa, xb, xc = x[a, k], x[b, k], x[c, k]
                    o[a, k] += xb + xc
                    o[b, k] += xa + xc
                    o[c, k] += xa + xb

    @numba.njit(parallel=True, cache=True, nogil=True)
    def taubin_rounds(x, v0, f, inv, rounds, lam, mu, far, buf):      # pragma: no cover - compiled
        parts, n = buf.shape[0], x.shape[0]
        for _ in range(rounds):
            for step in range(2):
                w = lam if step == 0 else mu
                accumulate(x, f, buf)
                for i in numba.prange(n):
                    for k in range(3):
                        s = 0.0
                        for p in range(parts):
                            s += buf[p, i, k]
                        x[i, k] += w * (s * inv[i] - x[i, k])
            for i in numba.prange(n):
                d0, d1, d2 = x[i, 0] - v0[i, 0], x[i, 1] - v0[i, 1], x[i, 2] - v0[i, 2]
                r = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                if r > far:
                    g = far / r
                    x[i, 0], x[i, 1], x[i, 2] = v0[i, 0] + g * d0, v0[i, 1] + g * d1, v0[i, 2] + g * d2

    @numba.njit(parallel=True, cache=True, nogil=True)
    def normal_rounds(x, f, rounds, buf):                              # pragma: no cover - compiled
        parts, n = buf.shape[0], x.shape[0]
        for _ in range(rounds):
            accumulate(x, f, buf)
            for i in numba.prange(n):
                s0, s1, s2 = x[i, 0], x[i, 1], x[i, 2]
                for p in range(parts):
                    s0 += buf[p, i, 0]
                    s1 += buf[p, i, 1]
                    s2 += buf[p, i, 2]
                r = max(np.sqrt(s0 * s0 + s1 * s1 + s2 * s2), 1e-12)
                x[i, 0], x[i, 1], x[i, 2] = s0 / r, s1 / r, s2 / r

    return types.SimpleNamespace(accumulate=accumulate, taubin=taubin_rounds, normals=normal_rounds,
                                 threads=numba.get_num_threads)
