"""Body parts of the Anny mesh, split by skinning weights and closed by caps.

Each triangle goes to the atomic part whose bones hold most of its three
vertices' skin weight. A selectable part (atomic, or a group such as the
paper's "lower arm with hand") is the set of its triangles, with every cut
boundary loop closed by a fan to the loop's centroid, oriented to continue the
surface, so each part is a closed, consistently oriented surface. Anny's small
inner components (eyeballs, mouth interior) are left out.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# atomic parts: Anny bone label prefixes (".L"/".R" appended for sided parts)
ATOMIC = {
    "torso": ("root", "pelvis", "spine05", "spine04", "spine03", "spine02", "spine01", "clavicle", "shoulder01"),
    "head": ("neck01", "neck02", "neck03", "head", "eye"),
    "upper_arm": ("upperarm01", "upperarm02"),
    "forearm": ("lowerarm01", "lowerarm02"),
    "hand": ("wrist", "finger", "metacarpal"),
    "thigh": ("upperleg01", "upperleg02"),
    "shin": ("lowerleg01", "lowerleg02"),
    "foot": ("foot", "toe"),
}
SIDED = ("upper_arm", "forearm", "hand", "thigh", "shin", "foot")
ATOMIC_NAMES = ("torso", "head") + tuple(f"{p}.{s}" for p in SIDED for s in "LR")
# the nine parts of the paper, and others users ask for
GROUPS = {
    "body": ("torso", "head"),
    "upper_arm.L": ("upper_arm.L",), "upper_arm.R": ("upper_arm.R",),
    "lower_arm.L": ("forearm.L", "hand.L"), "lower_arm.R": ("forearm.R", "hand.R"),
    "upper_leg.L": ("thigh.L",), "upper_leg.R": ("thigh.R",),
    "lower_leg.L": ("shin.L", "foot.L"), "lower_leg.R": ("shin.R", "foot.R"),
    "arms": ("upper_arm.L", "forearm.L", "hand.L", "upper_arm.R", "forearm.R", "hand.R"),
    "legs": ("thigh.L", "shin.L", "foot.L", "thigh.R", "shin.R", "foot.R"),
    "all": ATOMIC_NAMES,
}
NINE = ("body", "upper_arm.L", "upper_arm.R", "lower_arm.L", "lower_arm.R", "upper_leg.L", "upper_leg.R",
        "lower_leg.L", "lower_leg.R")
#: display colours (RGB 0-1) per atomic part
COLOURS = {
    "torso": (0.85, 0.55, 0.45), "head": (0.95, 0.75, 0.6),
    "upper_arm.L": (0.35, 0.6, 0.9), "forearm.L": (0.25, 0.45, 0.8), "hand.L": (0.2, 0.3, 0.7),
    "upper_arm.R": (0.95, 0.6, 0.3), "forearm.R": (0.9, 0.45, 0.2), "hand.R": (0.8, 0.3, 0.15),
    "thigh.L": (0.4, 0.8, 0.5), "shin.L": (0.3, 0.65, 0.4), "foot.L": (0.2, 0.5, 0.3),
    "thigh.R": (0.85, 0.4, 0.6), "shin.R": (0.7, 0.3, 0.5), "foot.R": (0.55, 0.2, 0.4),
}


def atomic_of_bone(label: str) -> str:
    """Anny bone label -> atomic part name."""
    base, _, side = label.partition(".")
    for part, prefixes in ATOMIC.items():
        if any(base.startswith(p) for p in prefixes):
            if part in ("torso", "head"):
                return part
            return f"{part}.{side}"
    raise KeyError(label)


def resolve(names: str | list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Part names or groups (comma separated or a list) -> sorted atomic part names."""
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    out: set[str] = set()
    for n in names:
        if n in GROUPS:
            out.update(GROUPS[n])
        elif n in ATOMIC_NAMES:
            out.add(n)
        else:
            raise KeyError(n)
    return tuple(a for a in ATOMIC_NAMES if a in out)


@dataclass
class PartMesh:
    """A closed part: ``vertices`` (n,) indices into the Anny mesh, ``faces`` (m, 3) into
    ``[those n vertices, then one centroid per cap loop]``, ``loops`` (list of (k,) local
    indices of each cap's boundary vertices), ``part_id`` (m,) atomic part index per face."""
    name: str
    vertices: np.ndarray
    faces: np.ndarray
    loops: list
    part_id: np.ndarray

    def posed(self, V: np.ndarray) -> np.ndarray:
        """(..., 13718, 3) mesh vertices -> (..., n + caps, 3) this part's closed-surface vertices."""
        return self.close(V[..., self.vertices, :])

    def close(self, P: np.ndarray) -> np.ndarray:
        """(..., n, 3) this part's own vertices (in ``vertices`` order) -> (..., n + caps, 3): the cap
        centroids appended."""
        if not self.loops:
            return P
        caps = np.stack([P[..., lp, :].mean(-2) for lp in self.loops], -2)
        return np.concatenate([P, caps], -2)


def face_parts(faces: np.ndarray, bone_idx: np.ndarray, bone_w: np.ndarray, labels: list[str]) -> np.ndarray:
    """(F, 3) triangles, (V, k) skin bone indices/weights -> (F,) atomic part index per triangle."""
    bone_part = np.array([ATOMIC_NAMES.index(atomic_of_bone(lab)) for lab in labels])
    V = bone_idx.shape[0]
    vp = np.zeros((V, len(ATOMIC_NAMES)))
    np.add.at(vp, (np.repeat(np.arange(V), bone_idx.shape[1]), bone_part[bone_idx.ravel()]), bone_w.ravel())
    return (vp[faces[:, 0]] + vp[faces[:, 1]] + vp[faces[:, 2]]).argmax(1)


def main_component(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(F,) bool: triangles of the largest connected component (drops eyeballs, mouth interior)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    _, lab = connected_components(g, directed=False)
    big = np.bincount(lab[faces[:, 0]]).argmax()
    return lab[faces[:, 0]] == big


def make_part(name: str, atomic: tuple[str, ...], faces: np.ndarray, fpart: np.ndarray) -> PartMesh:
    """Triangles of the ``atomic`` parts, boundary loops capped (see module docstring)."""
    ids = [ATOMIC_NAMES.index(a) for a in atomic]
    sel = np.isin(fpart, ids)
    F = faces[sel]
    verts, local = np.unique(F, return_inverse=True)
    F = local.reshape(-1, 3)
    # boundary edges: directed edges whose reverse is absent
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = e[:, 0].astype(np.int64) * len(verts) + e[:, 1]
    rkey = e[:, 1].astype(np.int64) * len(verts) + e[:, 0]
    b = e[~np.isin(key, rkey)]
    loops, caps = [], []
    if len(b):
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components
        n = len(verts)
        g = coo_matrix((np.ones(len(b)), (b[:, 0], b[:, 1])), shape=(n, n))
        _, lab = connected_components(g, directed=False)
        comp = lab[b[:, 0]]
        for k, c in enumerate(np.unique(comp)):
            eb = b[comp == c]
            loops.append(np.unique(eb))
            centre = n + k
            caps.append(np.stack([eb[:, 1], eb[:, 0], np.full(len(eb), centre)], 1))
    allF = np.concatenate([F] + caps) if caps else F
    pid = np.concatenate([fpart[sel]] + [np.full(len(c), _cap_part(c, F, fpart[sel])) for c in caps])
    return PartMesh(name, verts, allF.astype(np.int64), loops, pid.astype(np.int32))


def _cap_part(cap: np.ndarray, F: np.ndarray, fp: np.ndarray) -> int:
    """The atomic part of the triangles along a cap's boundary (the most common one)."""
    touching = np.isin(F, cap[:, :2]).any(1)
    return int(np.bincount(fp[touching]).argmax()) if touching.any() else int(fp[0])


class PartSet:
    """All atomic triangles of Anny's main surface, and closed parts built on demand."""

    def __init__(self, faces: np.ndarray, bone_idx: np.ndarray, bone_w: np.ndarray, labels: list[str]):
        keep = main_component(faces, bone_idx.shape[0])
        self.faces = faces[keep]
        self.fpart = face_parts(self.faces, bone_idx, bone_w, labels)
        self._cache: dict = {}

    @classmethod
    def from_body(cls, body) -> "PartSet":
        m = body.m
        return cls(m.faces.cpu().numpy(), m.vertex_bone_indices.cpu().numpy(),
                   m.vertex_bone_weights.cpu().numpy(), list(m.bone_labels))

    def part(self, names) -> PartMesh:
        """One closed surface for the union of the named parts (e.g. ``"lower_arm.R"``, ``"all"``)."""
        atomic = resolve(names)
        if atomic not in self._cache:
            label = names if isinstance(names, str) else ",".join(names)
            self._cache[atomic] = make_part(label, atomic, self.faces, self.fpart)
        return self._cache[atomic]
