"""The one triangle-mesh type of mosculp, shared by the sculpture and the renderer, and the
sculpture's operations on closed triangle meshes: enclosed volumes, shells, manifold3d's boolean
union and simplification, and whether a mesh stays closed once written as positions only (STL),
with touching sheets parted so that it does.

A :class:`Mesh` is vertices (metres, the fit's world frame: Z up, floor at z = 0), triangles,
and per-vertex attributes the renderer reads: the material slot of each vertex's part, an
optional colour (the "original texture" material) and optional normals.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(n, 3) vertices, (m, 3) faces -> (n, 3) unit area-weighted vertex normals."""
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros((len(v), 3))
    idx = f.ravel()
    for c in range(3):
        n[:, c] = np.bincount(idx, weights=np.repeat(fn[:, c], 3), minlength=len(v))
    return (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)).astype(np.float32)


@dataclass
class Mesh:
    """``vertices`` (n, 3) m world; ``faces`` (m, 3); ``part`` (n,) int material slot;
    ``colours`` (n, 3) linear RGB 0-1 for the "original texture" material (or None)."""
    vertices: np.ndarray
    faces: np.ndarray
    part: np.ndarray
    colours: np.ndarray | None = None
    normals: np.ndarray | None = None

    def interleaved(self) -> np.ndarray:
        """(n, 10) float32 per vertex: position, normal, colour, material slot (the renderer's layout)."""
        n = self.normals if self.normals is not None else vertex_normals(self.vertices, self.faces)
        c = self.colours if self.colours is not None else np.full((len(self.vertices), 3), 0.6, np.float32)
        return np.hstack([self.vertices.astype(np.float32), n.astype(np.float32), c.astype(np.float32),
                          self.part.reshape(-1, 1).astype(np.float32)])


def to_manifold(v: np.ndarray, f: np.ndarray):
    """(n, 3) vertices, (m, 3) faces -> a manifold3d Manifold (float32, as it stores them)."""
    import manifold3d as m3d
    return m3d.Manifold(m3d.Mesh(vert_properties=np.ascontiguousarray(v, np.float32),
                                 tri_verts=np.ascontiguousarray(f, np.uint32)))


def from_manifold(m) -> tuple[np.ndarray, np.ndarray]:
    """A manifold3d Manifold -> ((n, 3) float64 vertices, (m, 3) int64 faces)."""
    out = m.to_mesh()
    return np.asarray(out.vert_properties)[:, :3].astype(np.float64), np.asarray(out.tri_verts).astype(np.int64)


def simplify(v: np.ndarray, f: np.ndarray, tol: float, for_files: bool = True,
             gap: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Closed mesh (vertices (n, 3), faces (m, 3)) -> the same volume with fewer triangles:
    manifold3d collapses edges while no point moves more than ``tol`` (vertex units).
    ``for_files``: the result must stay closed once written as positions only, in the input's
    solid pieces (:func:`simplify_closed`, ``gap`` as there); ``for_files=False`` (meshes only
    rendered, never written as STL) takes manifold3d's result as it is."""
    if for_files:
        return simplify_closed(v, f, tol, gap)[:2]
    import manifold3d as m3d
    m = to_manifold(v, f)
    return from_manifold(m.simplify(tol)) if m.status() == m3d.Error.NoError else (v, f)


SIMPLIFY_STEPS = 7      # tolerances tried: tol, tol / sqrt(2), ..., tol / 8
MAX_FILLED = 1e-3       # the sealed voids filled may add at most this share of the volume


def simplify_closed(v: np.ndarray, f: np.ndarray, tol: float,
                    gap: float = 0.0) -> tuple[np.ndarray, np.ndarray, float]:
    """Closed mesh (vertices (n, 3), faces (m, 3)) -> (vertices, faces, the tolerance used):
    simplified by manifold3d within the largest of tol, tol / sqrt(2), ..., tol / 8 (vertex
    units) whose result a positions-only file (STL) keeps closed, in the input's solid pieces;
    (v, f, 0.0) when none does or manifold3d refuses the input.

    Collapsing edges, manifold3d may bring two sheets together so that distinct vertices coincide
    (an STL reader merges them into an edge of four triangles); with ``gap`` > 0 they are parted by
    ``gap`` (:func:`separate_pinches`), as the input's own touching sheets are. Closing a mouth
    narrower than the tolerance (or a pinch), it may seal a pocket into a void: voids beyond the
    input's are filled, as the cleaning fills sealed cavities, while they add at most
    :data:`MAX_FILLED` of the volume. Closing a neck, it may cut a piece off: rejected."""
    import manifold3d as m3d
    m = to_manifold(v, f)
    if m.status() != m3d.Error.NoError:
        return v, f, 0.0
    vol0 = shells(v, f)[1]
    for k in range(SIMPLIFY_STEPS):
        t = tol * 2.0 ** (-k / 2)
        kept = as_file_of(*from_manifold(m.simplify(t)), vol0, gap)
        if kept is not None:
            return kept[0], kept[1], t
    return v, f, 0.0


def as_file_of(sv: np.ndarray, sf: np.ndarray, vol0: np.ndarray, gap: float = 0.0):
    """A simplified closed mesh (vertices (n, 3), faces (m, 3)) of a surface whose shells enclose
    ``vol0`` (:func:`shells`) -> the mesh as :func:`simplify_closed` accepts it (its pinches
    parted by ``gap``, the voids it sealed beyond the original's filled), or None: it lost or
    gained a solid piece, its sealed voids hold more than :data:`MAX_FILLED` of the volume, or a
    positions-only file would not keep it closed."""
    solids, voids = int((vol0 > 0).sum()), int((vol0 < 0).sum())
    if gap > 0:
        sv = separate_pinches(sv, sf, gap)
    lab, vol = shells(sv, sf)
    neg = np.flatnonzero(vol < 0)
    fill = neg[np.argsort(-vol[neg])][:max(len(neg) - voids, 0)]           # the smallest voids beyond the input's
    if int((vol > 0).sum()) != solids or -vol[fill].sum() > MAX_FILLED * vol0.sum():
        return None
    sv, sf = _used_only(sv, sf[~np.isin(lab, fill)])
    return (sv, sf) if closed_by_position(sv, sf) else None


def shells(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closed mesh (vertices (n, 3), faces (m, 3)) -> ((m,) the edge-connected shell of each
    face, (k,) each shell's enclosed signed volume, vertex units^3: > 0 a solid, < 0 a void)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    n = len(v)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]]]).astype(np.int64)
    _, lab = connected_components(coo_matrix((np.ones(len(e), np.int8), (e[:, 0], e[:, 1])), shape=(n, n)),
                                  directed=False)
    _, face_shell = np.unique(lab[f[:, 0]], return_inverse=True)
    face_shell = face_shell.reshape(-1)
    tet = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])) / 6.0
    return face_shell, np.bincount(face_shell, weights=tet)


def count_shells(f: np.ndarray, n: int) -> int:
    """(m, 3) faces over ``n`` vertices -> the number of edge-connected shells (unused vertices
    left out)."""
    return int(shells(np.zeros((n, 3)), f)[0].max(initial=-1)) + 1


def _used_only(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) vertices, (m, 3) faces -> the vertices that the faces use, and the faces renumbered."""
    used, inv = np.unique(f, return_inverse=True)
    return v[used], inv.reshape(f.shape)


def separate_pinches(v: np.ndarray, f: np.ndarray, gap: float) -> np.ndarray:
    """(n, 3) vertices, (m, 3) faces -> the vertices, those that share a float32 position (two
    sheets of the surface touching at a point, which an STL reader would merge into a non-manifold
    vertex) each moved ``gap`` (vertex units) towards the middle of its own faces, so the sheets
    part and every vertex keeps a position of its own in the file."""
    v32 = np.ascontiguousarray(v, np.float32)
    _, inv, cnt = np.unique(v32.view(np.dtype((np.void, 12))).ravel(), return_inverse=True, return_counts=True)
    dup = np.flatnonzero(cnt[inv.ravel()] > 1)
    if not len(dup):
        return v
    fk = f[np.isin(f, dup).any(1)]
    centre, n = np.zeros((len(v), 3)), np.zeros(len(v))
    for j in range(3):
        np.add.at(centre, fk[:, j], v[fk].mean(1))
        np.add.at(n, fk[:, j], 1)
    step = centre[dup] / np.maximum(n[dup], 1)[:, None] - v[dup]
    out = v.copy()
    out[dup] += gap * step / np.maximum(np.linalg.norm(step, axis=1, keepdims=True), 1e-300)
    return out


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
    """Exact boolean union of closed meshes [((n, 3) vertices, (m, 3) faces)] with manifold3d
    -> ((N, 3) float64 vertices, (M, 3) int64 faces)."""
    import manifold3d as m3d
    return from_manifold(m3d.Manifold.batch_boolean([to_manifold(v, f) for v, f in meshes], m3d.OpType.Add))


def enclosed_volume(v: np.ndarray, f: np.ndarray, chunk: int = 1 << 20) -> float:
    """m^3 enclosed by the closed surface (n, 3) m, (m, 3) faces: the sum of signed tetrahedra
    (origin, a, b, c) / 6 in float64, ``chunk`` faces at a time (trimesh's figure, 11x sooner on
    a cartwheel's 6.2 M triangles: it builds its mesh caches first)."""
    v = np.asarray(v, np.float64)
    total = 0.0
    for i in range(0, len(f), chunk):
        g = f[i:i + chunk]
        total += float(np.einsum("ij,ij->", v[g[:, 0]], np.cross(v[g[:, 1]], v[g[:, 2]])))
    return total / 6.0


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
