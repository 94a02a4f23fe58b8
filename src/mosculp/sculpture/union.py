"""The sweep's union: one occupancy per atomic part, built chunk by chunk in time, then merged.

Every part's occupancy lies on one lattice: voxels of ``h`` m whose centres are at multiples
of ``h`` from the world origin, so boxes built from different time chunks, and different
parts, line up voxel for voxel and merge by OR. Only one chunk's sweep is ever in memory.
Each chunk's samples are unioned per part by ray parity (:class:`~.voxel.VoxelUnion`,
``method="voxel"``) or by manifold3d's exact boolean union first (``method="manifold"``).
Coordinates: the fit's world frame (floor at z = 0, Z up, metres).
"""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..progress import Progress, as_progress
from .mesh import closed_volumes, simplify, union_manifold
from .parts import ATOMIC_NAMES, PartMesh, PartSet
from .smoothing import taubin
from .sweep import densify, max_steps, thin_steps, time_chunks
from .voxel import VoxelGrid, VoxelUnion, merge_box, surface


@dataclass(frozen=True)
class SweptParts:
    """Each part's swept volume, on its own box of the lattice of ``h`` m voxels.

    ``boxes``: part name -> ((3,) int lattice index of the box's first voxel, (nx, ny, nz) bool
    occupancy), in the order the parts were first built; ``lo``, ``hi`` (3,) m: bounds of every
    swept vertex; ``samples``: poses swept; ``max_step`` m: the largest vertex step between
    consecutive samples; ``chunks``: time pieces; ``triangles``: triangles filled (each part's
    kept samples x its faces, summed); ``sample_volumes`` (samples,) m^3: the volume of the whole
    selection at each sample; ``seconds``: ``densify_s`` and ``union_parts_s``."""
    boxes: dict
    lo: np.ndarray
    hi: np.ndarray
    h: float
    samples: int
    max_step: float
    chunks: int
    triangles: int
    sample_volumes: np.ndarray
    seconds: dict


def sweep_parts(fit, body, parts: PartSet, names: tuple[str, ...], start: float, end: float, tol: float,
                h: float, method: str = "voxel", chunk_frames: int = 150,
                progress: Progress | None = None, map_chunks=None) -> SweptParts:
    """The atomic parts ``names`` swept over fit frames [start, end] (no vertex of a part steps
    more than ``tol`` m between its samples), each unioned onto voxels of ``h`` m. ``fit``: a
    :class:`~mosculp.body.fit.BodyFit`; ``body``: the Anny :class:`~mosculp.body.model.Body`.
    The time chunks are independent (:func:`sweep_chunk`): one after the other here, or through
    ``map_chunks(fn, [args, ...]) -> [fn(*args), ...]`` in order (Ray tasks,
    :mod:`mosculp.cluster`), and their boxes are merged by OR in chunk order either way.
    Reports phase ``sculpt: union``, one step per part and chunk."""
    prog = as_progress(progress)
    chunks = time_chunks(start, end, chunk_frames)
    prog.phase("sculpt: union", len(chunks) * len(names))
    if map_chunks is None:
        done = [0]

        def step():
            done[0] += 1
            prog(done[0])
        results = (sweep_chunk(fit, names, a, b, 1 if k else 0, tol, h, method, body, parts, step)
                   for k, (a, b) in enumerate(chunks))
    else:
        results = map_chunks(sweep_chunk, [(fit, names, a, b, 1 if k else 0, tol, h, method)
                                           for k, (a, b) in enumerate(chunks)])
    boxes: dict = {}
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    samples, max_step, triangles, vols = 0, 0.0, 0, []
    seconds = {"densify_s": 0.0, "union_parts_s": 0.0}
    for r in results:
        for n, (i0, occ) in r.boxes.items():
            boxes[n] = merge_box(boxes.get(n), i0, occ)
        lo, hi = np.minimum(lo, r.lo), np.maximum(hi, r.hi)
        samples += r.samples
        max_step = max(max_step, r.max_step)
        triangles += r.triangles
        vols.append(r.volumes)
        for k in seconds:
            seconds[k] += r.seconds[k]
    if map_chunks is not None:
        prog(len(chunks) * len(names))
    prog.close()
    return SweptParts(boxes, lo, hi, h, int(samples), float(max_step), len(chunks), int(triangles),
                      np.concatenate(vols), seconds)


@dataclass(frozen=True)
class ChunkSweep:
    """One time chunk of :func:`sweep_parts`: ``boxes`` {part: ((3,) lattice index, occupancy)}
    in the order built (largest first), ``lo``/``hi`` (3,) m bounds of its samples, ``samples``
    new poses, ``max_step`` m, ``triangles`` filled, ``volumes`` (samples,) m^3, ``seconds``."""
    boxes: dict
    lo: np.ndarray
    hi: np.ndarray
    samples: int
    max_step: float
    triangles: int
    volumes: np.ndarray
    seconds: dict

    def __reduce__(self):                   # occupancy packed 8 to a byte between processes
        packed = {n: (i0, occ.shape, np.packbits(occ)) for n, (i0, occ) in self.boxes.items()}
        return _unpack_chunk, (packed, self.lo, self.hi, self.samples, self.max_step, self.triangles,
                               self.volumes, self.seconds)


def _unpack_chunk(packed, *rest) -> ChunkSweep:
    boxes = {n: (i0, np.unpackbits(p, count=int(np.prod(shape))).reshape(shape).astype(bool))
             for n, (i0, shape, p) in packed.items()}
    return ChunkSweep(boxes, *rest)


def sweep_chunk(fit, names: tuple[str, ...], a: float, b: float, first: int, tol: float, h: float,
                method: str = "voxel", body=None, parts: PartSet | None = None, step=None) -> ChunkSweep:
    """Fit frames [a, b] of :func:`sweep_parts`: densified (no vertex steps more than ``tol`` m),
    each part's kept samples unioned onto the lattice of ``h`` m, two parts at a time (the numba
    kernel releases the GIL). ``first``: 1 when the chunk's first sample ended the previous chunk
    (not counted again). ``body``/``parts``: None in a Ray task (this process's shared Body);
    ``step()`` is called after each part."""
    if body is None:
        from ..body.model import shared_body
        body = shared_body("cpu")
    parts = parts or PartSet.from_body(body)
    whole = parts.part(list(names))
    lookup = np.full(body.m.template_vertices.shape[0], -1)     # Anny vertex -> its column in the sweep
    lookup[whole.vertices] = np.arange(len(whole.vertices))
    t0 = time.perf_counter()
    sw = densify(fit, body, whole.vertices, a, b, tol)
    V = sw.vertices
    densify_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    lo, hi = sample_bounds(V)                                   # caps lie inside their boundary loops
    vols = [closed_volumes(whole.close(V[s:s + 256][:, lookup[whole.vertices]]), whole.faces)
            for s in range(first, len(V), 256)]
    # chosen here, not in the threads: numba's parallel kernels must not run on two threads at once
    keeps = {n: thin_steps(max_steps(V, lookup[parts.part(n).vertices]), tol) for n in names}
    order = sorted(names, key=lambda n: -len(parts.part(n).faces) * len(keeps[n]))   # largest first
    boxes, triangles = {}, 0
    with ThreadPoolExecutor(max_workers=2 if method == "voxel" else 1) as ex:
        for n, (i0, occ, ntri) in zip(order, ex.map(
                lambda n: _part_chunk(parts.part(n), V, keeps[n], lookup, h, method), order)):
            boxes[n] = (i0, occ)
            triangles += ntri
            if step is not None:
                step()
    return ChunkSweep(boxes, lo, hi, len(V) - first, float(sw.max_step), int(triangles),
                      np.concatenate(vols) if vols else np.zeros(0),
                      {"densify_s": densify_s, "union_parts_s": time.perf_counter() - t0})


def _part_chunk(part: PartMesh, V: np.ndarray, keep: np.ndarray, lookup: np.ndarray, h: float,
                method: str) -> tuple[np.ndarray, np.ndarray, int]:
    """One part over one chunk: (S, n, 3) sweep vertices, the samples to keep -> (lattice index (3,),
    occupancy, triangles filled)."""
    P = part.close(V[np.ix_(keep, lookup[part.vertices])])               # (kept, n + caps, 3)
    i0, occ = part_occupancy(P, part.faces, h, method)
    return i0, occ, len(P) * len(part.faces)


def part_occupancy(P: np.ndarray, faces: np.ndarray, h: float, method: str = "voxel") -> tuple[np.ndarray, np.ndarray]:
    """(S, n, 3) m vertices of S closed meshes sharing ``faces`` (m, 3) -> ((3,) int lattice index
    of the box's first voxel, (nx, ny, nz) bool occupancy of their union) on the lattice of
    ``h`` m voxels, with two empty voxels around."""
    plo, phi = P.reshape(-1, 3).min(0), P.reshape(-1, 3).max(0)
    i0 = np.floor(plo / h).astype(int) - 2
    u = VoxelUnion(VoxelGrid(i0 * h, h, tuple(int(x) for x in np.ceil(phi / h).astype(int) + 2 - i0 + 1)))
    if method == "voxel":
        for s in range(0, len(P), 64):
            u.add(P[s:s + 64], faces)
    else:
        vm, fm = union_manifold([(Q, faces) for Q in P])
        u.add(vm[None], fm)
    return i0, u.occupancy()


def merge_parts(boxes: dict, lo: np.ndarray, hi: np.ndarray, h: float) -> tuple[VoxelGrid, dict, np.ndarray]:
    """Part boxes on the lattice of ``h`` m voxels (as :attr:`SweptParts.boxes`) -> (the grid that
    holds them all and the box [lo, hi] m with two voxels' margin; each part's (index of its box's
    first voxel in that grid (3,), occupancy); the union (nx, ny, nz) bool)."""
    g0 = np.floor(lo / h).astype(int) - 2
    for i0, o in boxes.values():
        g0 = np.minimum(g0, i0)
    g1 = np.ceil(hi / h).astype(int) + 2
    for i0, o in boxes.values():
        g1 = np.maximum(g1, i0 + np.array(o.shape) - 1)
    grid = VoxelGrid(g0 * h, h, tuple(int(x) for x in g1 - g0 + 1))
    placed = {a: (i0 - g0, o) for a, (i0, o) in boxes.items()}
    occ = np.zeros(grid.shape, bool)
    for i0, o in placed.values():
        occ[tuple(slice(int(i0[k]), int(i0[k]) + o.shape[k]) for k in range(3))] |= o
    return grid, placed, occ


def part_surfaces(placed: dict, grid: VoxelGrid, smooth: float, simplify_tol: float = 0.0,
                  progress: Progress | None = None, rounds: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each part's surface (as :func:`merge_parts` places them on ``grid``; ``smooth`` voxels of blur;
    ``rounds`` of :func:`~mosculp.sculpture.smoothing.taubin`; simplified within ``simplify_tol`` m
    when > 0) -> ((n, 3) m vertices, (m, 3) faces, (m,) index of each triangle's part in
    ``ATOMIC_NAMES``). Reports phase ``sculpt: display``, a step per part."""
    prog = as_progress(progress)
    prog.phase("sculpt: display", len(placed))

    def one(item):
        a, (i0, o) = item
        v, f = surface(o, VoxelGrid(grid.origin + i0 * grid.h, grid.h, o.shape), smooth)
        v = taubin(v, f, grid.h, rounds)
        if simplify_tol > 0 and len(f):
            v, f = simplify(v, f, simplify_tol, for_files=False)
        return a, v, f

    vs, fs, ids, off = [], [], [], 0
    with ThreadPoolExecutor(max_workers=2) as ex:
        for done, (a, v, f) in enumerate(ex.map(one, placed.items())):
            vs.append(v), fs.append(f + off), ids.append(np.full(len(f), ATOMIC_NAMES.index(a)))
            off += len(v)
            prog(done + 1)
    prog.close()
    return np.concatenate(vs), np.concatenate(fs), np.concatenate(ids)


def sample_bounds(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(S, n, 3) -> ((3,) min, (3,) max) over all samples and vertices (compiled: numpy's
    reduction over the middle axis of a 1 GB array takes seconds)."""
    global _BOUNDS_KERNEL
    if _BOUNDS_KERNEL is None:
        _BOUNDS_KERNEL = _bounds_kernel()
    return _BOUNDS_KERNEL(np.ascontiguousarray(V, np.float32))


_BOUNDS_KERNEL = None


def _bounds_kernel():
    import numba

    @numba.njit(parallel=True, cache=True, nogil=True)
    def kernel(V):                                                     # pragma: no cover - compiled
        S = V.shape[0]
        lo = np.full((S, 3), np.inf)
        hi = np.full((S, 3), -np.inf)
        for s in numba.prange(S):
            for q in range(V.shape[1]):
                for k in range(3):
                    x = V[s, q, k]
                    if x < lo[s, k]:
                        lo[s, k] = x
                    if x > hi[s, k]:
                        hi[s, k] = x
        out_lo = np.empty(3)
        out_hi = np.empty(3)
        for k in range(3):
            out_lo[k] = lo[:, k].min()
            out_hi[k] = hi[:, k].max()
        return out_lo, out_hi
    return kernel
