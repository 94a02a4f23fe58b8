"""The motion sculpture: display meshes and a print-ready volume (``mosculp sculpt``).

Input: the fitted body (``body.npz``). Steps: the chosen parts as closed
surfaces (:mod:`.parts`); the span densified so no vertex of those parts steps
more than ``tol`` (:mod:`.sweep`); the union over all samples by voxel
occupancy (:mod:`.voxel`, ``method="voxel"``) or by manifold3d's exact boolean
union (``method="manifold"``); marching cubes; scaled to the print size,
optionally on a base plate; checked and written.

World frame: the fit's (floor z = 0, Z up, metres). Print files are in
millimetres, Z up; viewing files (GLB) in glTF axes (Y up, metres).
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..errors import MosculpError
from .parts import ATOMIC_NAMES, COLOURS, PartSet, resolve
from .sweep import densify, max_steps
from .voxel import Grid, Union, fill_voids, surface, thin_spots

PRINT_FORMATS = ("stl", "3mf")
VIEW_FORMATS = ("obj", "ply", "glb")


@dataclass
class SculptConfig:
    """What to sweep and how to build it.

    - ``parts``: part names or groups (``all``, ``body``, ``lower_arm.R``, ``arms``, ...);
    - ``start``/``end``: span in fit frames (inclusive; None = the whole clip);
    - ``tol``: largest vertex step between samples (m); ``detail``: voxel size (m, body scale);
    - ``method``: ``voxel`` or ``manifold``; ``smooth``: blur of the occupancy (voxels);
    - ``simplify_mm``: the print mesh is simplified (manifold3d, stays a closed manifold) as long
      as no point moves more than this at print size (0 = keep every marching-cubes triangle);
    - ``print_size``: longest side of the print (m); ``base``: add a base plate
      (``base_mm`` thick) joined to the sculpture; ``min_wall_mm``: thinnest printable wall;
    - ``formats``: files to write; ``collection``: bodies in the "collection of humans";
    - ``chunk_frames``: the sweep is built this many frames at a time, so its memory does not
      grow with the clip's length (the result does not depend on it).
    """
    parts: str = "all"
    start: float | None = None
    end: float | None = None
    tol: float = 0.01
    detail: float = 0.005
    method: str = "voxel"
    smooth: float = 0.0
    simplify_mm: float = 0.1
    print_size: float = 0.30
    base: bool = False
    base_mm: float = 4.0
    min_wall_mm: float = 1.5
    formats: tuple[str, ...] = ("stl", "3mf", "glb")
    collection: int = 8
    chunk_frames: int = 150
    stats: dict = field(default_factory=dict)


def _to_gltf(v: np.ndarray) -> np.ndarray:
    """World (Z up) -> glTF (Y up)."""
    return np.stack([v[:, 0], v[:, 2], -v[:, 1]], 1)


def _manifold(v: np.ndarray, f: np.ndarray):
    """(n, 3) vertices, (m, 3) faces -> a manifold3d Manifold (float32, as it stores them)."""
    import manifold3d as m3d
    return m3d.Manifold(m3d.Mesh(vert_properties=np.ascontiguousarray(v, np.float32),
                                 tri_verts=np.ascontiguousarray(f, np.uint32)))


def simplify(v: np.ndarray, f: np.ndarray, tol: float, for_files: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Closed mesh (vertices (n, 3), faces (m, 3)) -> the same volume with fewer triangles:
    manifold3d collapses edges while no point moves more than ``tol`` (vertex units).

    manifold3d may bring two sheets together so that distinct vertices coincide; a file format
    that stores positions only (STL) then merges them into an edge of four triangles. Such a
    result is rejected and the tolerance halved (down to tol / 8, then the input is kept).
    ``for_files=False`` (meshes only rendered, never written as STL) skips that check."""
    import manifold3d as m3d
    m = _manifold(v, f)
    if m.status() != m3d.Error.NoError:
        return v, f
    for t in (tol, tol / 2, tol / 4, tol / 8):
        out = m.simplify(t).to_mesh()
        sv = np.asarray(out.vert_properties)[:, :3].astype(np.float64)
        sf = np.asarray(out.tri_verts).astype(np.int64)
        if not for_files or closed_by_position(sv, sf):
            return sv, sf
    return v, f


def closed_by_position(v: np.ndarray, f: np.ndarray) -> bool:
    """Whether the mesh stays closed and manifold once vertices at equal float32 positions are
    merged (as an STL reader does): every edge in exactly two triangles, in opposite directions."""
    v32 = np.ascontiguousarray(v, np.float32)
    _, inv = np.unique(v32.view(np.dtype((np.void, 12))).ravel(), return_inverse=True)
    g = inv.reshape(-1)[f]
    if (g[:, 0] == g[:, 1]).any() or (g[:, 1] == g[:, 2]).any() or (g[:, 0] == g[:, 2]).any():
        return False
    n = np.int64(g.max()) + 1
    a, b = g.ravel(), g[:, [1, 2, 0]].ravel()
    directed = np.sort(a * n + b)
    if (np.diff(directed) == 0).any():
        return False                                   # a directed edge twice: four triangles or a flip
    rev = b * n + a
    i = np.minimum(np.searchsorted(directed, rev), len(directed) - 1)
    return bool((directed[i] == rev).all())


def union_manifold(meshes: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Exact boolean union of closed meshes [(vertices, faces)] with manifold3d."""
    import manifold3d as m3d
    ms = [_manifold(v, f) for v, f in meshes]
    out = m3d.Manifold.batch_boolean(ms, m3d.OpType.Add).to_mesh()
    return np.asarray(out.vert_properties)[:, :3].astype(np.float64), np.asarray(out.tri_verts).astype(np.int64)


def sculpt(workdir, config: SculptConfig | None = None, progress=None, body=None) -> dict:
    """Build and write the sculpture files into ``workdir/sculpture/``; returns the summary
    (also written as ``sculpture.json``)."""
    import trimesh

    from ..body.fit import BodyFit
    from ..body.model import Body

    from ..pipeline import Progress

    cfg = config or SculptConfig()
    prog = Progress(progress)
    wd = Path(workdir)
    bp = wd / "body.npz"
    if not bp.exists():
        raise MosculpError(f"{bp} not found: run `mosculp fit {workdir}` first")
    fit = BodyFit.load(bp)
    try:
        atomic = resolve(cfg.parts)
    except KeyError as e:
        raise MosculpError(f"unknown body part {e}; parts: {', '.join(ATOMIC_NAMES)}; groups: all, body, "
                           "arms, legs, upper_arm.L/R, lower_arm.L/R, upper_leg.L/R, lower_leg.L/R") from None
    for f in cfg.formats:
        if f not in PRINT_FORMATS + VIEW_FORMATS:
            raise MosculpError(f"unknown format {f!r}; choose from {', '.join(PRINT_FORMATS + VIEW_FORMATS)}")
    if cfg.method not in ("voxel", "manifold"):
        raise MosculpError(f"unknown union method {cfg.method!r} (voxel or manifold)")
    body = body or Body("cpu")
    ps = PartSet.from_body(body)
    whole = ps.part(list(atomic))
    out = wd / "sculpture"
    out.mkdir(exist_ok=True)
    st: dict = {"parts": list(atomic), "method": cfg.method, "tol_m": cfg.tol, "detail_m": cfg.detail}
    times: dict = {}

    t0 = time.perf_counter()
    start = 0 if cfg.start is None else cfg.start
    end = fit.num_frames - 1 if cfg.end is None else cfg.end
    if not (0 <= start <= end <= fit.num_frames - 1):
        raise MosculpError(f"span [{start}, {end}] is outside the clip's frames 0..{fit.num_frames - 1}")
    st.update(frames=[float(start), float(end)])
    lookup = np.full(body.m.template_vertices.shape[0], -1)
    lookup[whole.vertices] = np.arange(len(whole.vertices))

    def posed(part, V):             # (S, |index|, 3) sweep vertices -> (S, n + caps, 3) of a part
        return part.close(V[:, lookup[part.vertices]])

    # ---- one occupancy per atomic part, on a lattice of voxels at multiples of ``detail`` from the
    # world origin, built chunk by chunk in time: only one chunk's sweep is ever in memory
    h = cfg.detail
    acc: dict = {}                  # part -> (i0 (3,) lattice index of its box, (nx, ny, nz) bool)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    used, n_samples, max_step, vols = 0, 0, 0.0, []
    times.update(densify_s=0.0, union_parts_s=0.0)
    chunks = time_chunks(start, end, cfg.chunk_frames)
    prog.phase("sculpt: union", len(chunks) * len(atomic))

    def one_part(a, V, keep):       # the numba kernel releases the GIL: two parts at a time
        pm = ps.part(a)
        P = pm.close(V[np.ix_(keep, lookup[pm.vertices])])               # (kept, n + caps, 3)
        plo, phi = P.reshape(-1, 3).min(0), P.reshape(-1, 3).max(0)
        i0 = np.floor(plo / h).astype(int) - 2
        g = Grid(i0 * h, h, tuple(int(x) for x in np.ceil(phi / h).astype(int) + 2 - i0 + 1))
        u = Union(g)
        if cfg.method == "voxel":
            for s0 in range(0, len(P), 64):
                u.add(P[s0:s0 + 64], pm.faces)
        else:
            vm, fm = union_manifold([(Q, pm.faces) for Q in P])
            u.add(vm[None], fm)
        return a, i0, u.occupancy(), len(P) * len(pm.faces)

    from concurrent.futures import ThreadPoolExecutor
    n_done = 0
    with ThreadPoolExecutor(max_workers=2 if cfg.method == "voxel" else 1) as ex:
        for k, (a0, b0) in enumerate(chunks):
            t1 = time.perf_counter()
            sw = densify(fit, body, whole.vertices, a0, b0, cfg.tol)
            V = sw.vertices
            times["densify_s"] += time.perf_counter() - t1
            t1 = time.perf_counter()
            first = 1 if k else 0                       # a chunk's first sample ends the previous chunk
            n_samples += len(V) - first
            max_step = max(max_step, sw.max_step)
            clo, chi = _bounds(V)                       # caps lie inside their boundary loops
            lo, hi = np.minimum(lo, clo), np.maximum(hi, chi)
            vols += [closed_volumes(posed(whole, V[s0:s0 + 256]), whole.faces) for s0 in range(first, len(V), 256)]
            # each part's own samples (no vertex of the part steps more than tol between them),
            # chosen here: numba's parallel kernels must not run on two threads at once
            keeps = {a: thin_steps(max_steps(V, lookup[ps.part(a).vertices]), cfg.tol) for a in atomic}
            # largest first, so the two workers finish together
            order = sorted(atomic, key=lambda a: -len(ps.part(a).faces) * len(keeps[a]))
            for a, i0, o, ntri in ex.map(lambda a, V=V: one_part(a, V, keeps[a]), order):
                acc[a] = _merge_box(acc.get(a), i0, o)
                used += ntri
                n_done += 1
                prog(n_done)
            del sw, V
            times["union_parts_s"] += time.perf_counter() - t1
    prog.close()
    st.update(samples=int(n_samples), max_step_m=float(max_step), chunks=len(chunks))
    t0 = time.perf_counter()
    base_m = 0.0
    if cfg.base:
        base_m = cfg.base_mm / 1000 * float((hi - lo).max()) / cfg.print_size   # world m of base_mm printed
        lo = lo.copy()
        lo[2] = min(lo[2], 0.0) - base_m
    g0 = np.floor(lo / h).astype(int) - 2                       # the whole grid, on the same lattice
    for i0, o in acc.values():
        g0 = np.minimum(g0, i0)
    g1 = np.ceil(hi / h).astype(int) + 2
    for i0, o in acc.values():
        g1 = np.maximum(g1, i0 + np.array(o.shape) - 1)
    grid = Grid(g0 * h, h, tuple(int(x) for x in g1 - g0 + 1))
    part_occ = {a: (i0 - g0, o) for a, (i0, o) in acc.items()}
    occ = np.zeros(grid.shape, bool)
    for i0, o in part_occ.values():
        sl = tuple(slice(int(i0[k]), int(i0[k]) + o.shape[k]) for k in range(3))
        occ[sl] |= o
    occ, st["islands_dropped"] = _clean(occ)
    times["union_clean_s"] = time.perf_counter() - t0
    if cfg.base:
        occ = _add_base(occ, grid, base_m)
    v, f = surface(occ, grid, max(cfg.smooth, 0.8))
    times["union_s"] = time.perf_counter() - t0 + times["union_parts_s"]
    st["triangles_swept"] = int(used)
    mesh = trimesh.Trimesh(v, f, process=False)
    ext = float(mesh.extents.max())
    scale = cfg.print_size / ext if ext > 0 else 1.0
    printed = mesh.copy()
    printed.apply_translation(-printed.bounds[0])
    printed.apply_scale(scale * 1000.0)                                    # millimetres
    t0 = time.perf_counter()
    st["triangles_marching_cubes"] = int(len(printed.faces))
    if cfg.simplify_mm > 0:
        printed = trimesh.Trimesh(*simplify(printed.vertices, printed.faces, cfg.simplify_mm), process=False)
    times["simplify_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    written = {}
    for fmt in PRINT_FORMATS:
        if fmt in cfg.formats:
            p = out / f"sculpture.{fmt}"
            t1 = time.perf_counter()
            printed.export(p)
            written[fmt] = str(p)
            times[f"write_{fmt}_s"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    # checks on what was written (read back)
    back = trimesh.load(written.get("stl") or written.get("3mf"), force="mesh") if written else printed
    times["read_back_s"] = time.perf_counter() - t1
    from scipy.ndimage import label
    n_pieces = int(label(occ)[1])                                          # solid pieces (face-connected voxels)
    st["print"] = {"longest_side_mm": float(back.extents.max()), "watertight": bool(back.is_watertight),
                   "winding_consistent": bool(back.is_winding_consistent), "volume_mm3": float(back.volume),
                   "pieces": n_pieces, "shells": int(back.body_count), "triangles": int(len(back.faces)),
                   "scale": scale}
    st["volume_m3"] = float(mesh.volume)
    t1 = time.perf_counter()
    n_thin, where = thin_spots(occ, grid, cfg.min_wall_mm / 1000 / scale)
    times["thin_spots_s"] = time.perf_counter() - t1
    st["print"]["thin_spots"] = n_thin
    st["print"]["thinnest_at_m"] = None if where is None else [float(x) for x in where]
    warnings = []
    if n_pieces > 1:
        warnings.append(f"the printable sculpture has {n_pieces} separate pieces")
    if n_thin:
        warnings.append(f"{n_thin} spots thinner than {cfg.min_wall_mm} mm at print size, the thinnest near "
                        f"({where[0]:.2f}, {where[1]:.2f}, {where[2]:.2f}) m in the world frame")
    if not back.is_watertight or back.volume <= 0:
        warnings.append("the printable mesh is not a closed volume")
    st["warnings"] = warnings
    vols = np.concatenate(vols)
    st["sample_volume_max_m3"], st["sample_volume_sum_m3"] = float(vols.max()), float(vols.sum())
    times["print_files_and_checks_s"] = time.perf_counter() - t0

    # ---- display: per atomic part surfaces with a part id per triangle, and the collection of humans
    t0 = time.perf_counter()
    parts_v, parts_f, parts_id = [], [], []
    off = 0
    prog.phase("sculpt: display", len(part_occ))

    def display_part(item):
        a, (i0, o) = item
        va, fa = surface(o, Grid(grid.origin + i0 * grid.h, grid.h, o.shape), max(cfg.smooth, 0.6))
        if cfg.simplify_mm > 0 and len(fa):
            va, fa = simplify(va, fa, cfg.detail / 2, for_files=False)   # 2.5 mm: under a pixel at 720p
        return a, va, fa

    with ThreadPoolExecutor(max_workers=2) as ex:
        for n_done, (a, va, fa) in enumerate(ex.map(display_part, part_occ.items())):
            parts_v.append(va), parts_f.append(fa + off), parts_id.append(np.full(len(fa), ATOMIC_NAMES.index(a)))
            off += len(va)
            prog(n_done + 1)
    prog.close()
    dv, df, dpid = np.concatenate(parts_v), np.concatenate(parts_f), np.concatenate(parts_id)
    from ..render.gl import vertex_normals
    np.savez(out / "display.npz", vertices=dv.astype(np.float32), faces=df.astype(np.int32),
             normals=vertex_normals(dv.astype(np.float32), df),
                        part_id=dpid.astype(np.int16), part_names=np.array(ATOMIC_NAMES))
    times["display_s"] = time.perf_counter() - t0
    for fmt in VIEW_FORMATS:
        if fmt in cfg.formats:
            scene = trimesh.Scene()
            for a in atomic:
                k = ATOMIC_NAMES.index(a)
                sel = dpid == k
                if not sel.any():
                    continue
                fk = df[sel]
                used, inv = np.unique(fk, return_inverse=True)
                col = np.round(np.array(COLOURS[a] + (1.0,)) * 255).astype(np.uint8)
                mk = trimesh.Trimesh(_to_gltf(dv[used]), inv.reshape(-1, 3), process=False,
                                     face_colors=np.tile(col, (len(fk), 1)))
                if fmt == "glb":
                    mk.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
                        name=a, baseColorFactor=col, metallicFactor=0.0, roughnessFactor=0.6))
                scene.add_geometry(mk, node_name=a, geom_name=a)
            p = out / f"sculpture.{fmt}"
            if fmt == "glb":
                scene.export(p)
            else:
                trimesh.util.concatenate(list(scene.geometry.values())).export(p)
            written[fmt] = str(p)
    # collection of humans: the whole body at K evenly spaced frames
    if cfg.collection > 0 and "glb" in cfg.formats:
        from .sweep import interpolate, world_vertices
        K = min(cfg.collection, fit.num_frames)
        ts = np.linspace(start, end, K)
        allp = ps.part("all")
        Vc = world_vertices(fit, body, *interpolate(fit, body, ts), allp.vertices)
        scene = trimesh.Scene()
        for i, t in enumerate(ts):
            scene.add_geometry(trimesh.Trimesh(_to_gltf(allp.close(Vc[i])), allp.faces, process=False),
                               node_name=f"frame {t:.1f}")
        scene.export(out / "collection.glb")
        written["collection"] = str(out / "collection.glb")
    st["files"] = written
    st["seconds"] = times
    (out / "sculpture.json").write_text(json.dumps({**st, "config": {k: v for k, v in asdict(cfg).items()
                                                                      if k != "stats"}}, indent=2, default=float))
    return st


def time_chunks(start: float, end: float, frames: int) -> list[tuple[float, float]]:
    """The span [start, end] (frames) cut into consecutive pieces of about ``frames`` frames
    that share their ends: [(start, b1), (b1, b2), ..., (bk, end)]; one piece if it is short."""
    n = max(1, int(math.ceil((end - start) / max(frames, 1))))
    cuts = np.linspace(start, end, n + 1)
    if n > 1:                                    # cut at whole frames, where the fit has its samples
        cuts[1:-1] = np.round(cuts[1:-1])
    return [(float(a), float(b)) for a, b in zip(cuts[:-1], cuts[1:]) if b > a or n == 1]


def _merge_box(old, i0: np.ndarray, o: np.ndarray):
    """OR the occupancy ``o`` with lattice corner ``i0`` into ``old`` = (corner, occupancy) or None,
    growing the box when needed. Returns (corner, occupancy)."""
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


def thin_steps(step: np.ndarray, tol: float) -> np.ndarray:
    """(S-1,) largest vertex steps between consecutive samples -> indices of a subset of the S
    samples, first and last kept, such that no vertex moves more than ``tol`` between kept
    samples: a sample is dropped while the summed largest steps since the last kept one stay
    within ``tol`` (the triangle inequality bounds the true move)."""
    if len(step) < 2:
        return np.arange(len(step) + 1)
    keep, acc = [0], 0.0
    for i, d in enumerate(step.tolist()):
        if acc + d > tol:
            if keep[-1] != i:
                keep.append(i)
            acc = d
        else:
            acc += d
    keep.append(len(step))
    return np.unique(np.array(keep))


def _bounds(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(S, n, 3) -> ((3,) min, (3,) max) over all samples and vertices (compiled: numpy's
    reduction over the middle axis of a 1 GB array takes seconds)."""
    global _BOUNDS_KERNEL
    if _BOUNDS_KERNEL is None:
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
        _BOUNDS_KERNEL = kernel
    return _BOUNDS_KERNEL(np.ascontiguousarray(V, np.float32))


_BOUNDS_KERNEL = None


def closed_volumes(P: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(S, n, 3) vertices of closed meshes with faces F (m, 3) -> (S,) enclosed volumes (m^3):
    the sum of signed tetrahedra (origin, a, b, c) / 6, accumulated in float64 (compiled)."""
    return _volume_kernel()(np.ascontiguousarray(P, np.float32), np.ascontiguousarray(F, np.int64))


_VOLUME_KERNEL = None


def _volume_kernel():
    global _VOLUME_KERNEL
    if _VOLUME_KERNEL is None:
        import numba

        @numba.njit(cache=True, nogil=True)
        def kernel(P, F):                                                  # pragma: no cover - compiled
            out = np.zeros(P.shape[0])
            for s in range(P.shape[0]):
                acc = 0.0
                for t in range(F.shape[0]):
                    a, b, c = P[s, F[t, 0]], P[s, F[t, 1]], P[s, F[t, 2]]
                    acc += (float(a[0]) * (float(b[1]) * c[2] - float(b[2]) * c[1])
                            + float(a[1]) * (float(b[2]) * c[0] - float(b[0]) * c[2])
                            + float(a[2]) * (float(b[0]) * c[1] - float(b[1]) * c[0]))
                out[s] = acc / 6.0
            return out
        _VOLUME_KERNEL = kernel
    return _VOLUME_KERNEL


def _clean(occ: np.ndarray, keep_fraction: float = 0.01) -> tuple[np.ndarray, int]:
    """Fill sealed cavities, drop islands smaller than ``keep_fraction`` of the largest piece
    (voxel crumbs of fingers thinner than a voxel). Returns (occupancy, islands dropped)."""
    from scipy.ndimage import label
    occ = fill_voids(occ)
    lab, n = label(occ)
    if n <= 1:
        return occ, 0
    size = np.bincount(lab.ravel())
    size[0] = 0
    small = size < keep_fraction * size.max()
    small[0] = True
    return ~small[lab], int(small[1:].sum())


def _add_base(occ: np.ndarray, grid: Grid, thickness: float) -> np.ndarray:
    """A plate under the sculpture's footprint (+1 cm margin), ``thickness`` m below the floor
    (z = 0), joined by a post to the lowest point when the sculpture does not reach the floor."""
    occ = occ.copy()
    z = grid.origin[2] + np.arange(grid.shape[2]) * grid.h
    plate = (z >= -thickness) & (z <= 0)
    if not plate.any():
        plate[np.argmin(np.abs(z))] = True
    foot = occ.any(2)
    ii, jj = np.nonzero(foot)
    m = max(1, int(round(0.01 / grid.h)))
    i0, i1 = max(ii.min() - m, 0), min(ii.max() + m, grid.shape[0] - 1)
    j0, j1 = max(jj.min() - m, 0), min(jj.max() + m, grid.shape[1] - 1)
    occ[i0:i1 + 1, j0:j1 + 1][:, :, plate] = True
    kp = np.nonzero(plate)[0].max()
    lowest = np.argwhere(occ[..., kp + 1:])
    if len(lowest) and lowest[:, 2].min() > 0:      # floating: a post from the lowest point down
        i, j, k = lowest[np.argmin(lowest[:, 2])]
        r = max(1, int(round(0.015 / grid.h)))
        occ[max(i - r, 0):i + r + 1, max(j - r, 0):j + r + 1, kp:kp + 1 + k + 1] = True
    return occ
