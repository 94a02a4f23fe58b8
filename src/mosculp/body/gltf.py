"""The fitted body as a skinned, animated glTF 2.0 binary (``body.glb``).

One mesh (Anny's rest mesh for the fitted phenotype, 4 skin influences per
vertex as three.js reads them), a skin over Anny's 104 bones as a node tree,
one animation (rotation + translation of every bone, one key per video frame)
and the video's camera. Axes: glTF's (Y up, metres); the floor recovered by the
fit is the plane y = 0.
"""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from ..sculpture.mesh import vertex_normals
from .fit import BodyFit
from .model import Body

# world (Z up) -> glTF (Y up)
Z_UP_TO_Y_UP = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1.0]])
OPENCV_TO_GLTF_CAMERA = np.diag([1.0, -1, -1, 1])


def _local_motion(body: Body, fit: BodyFit, chunk: int = 256) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each bone's pose relative to its parent, every frame, in glTF scene axes: ((T, J, 4)
    quaternions xyzw, kept continuous in time, (T, J, 3) translations, (J, 4, 4) rest poses (bind
    pose, Anny model axes), (1, n, 3) rest vertices). The posed bones are computed ``chunk`` frames
    at a time, so a long clip's (T, J, 4, 4) matrices are never all held."""
    T, parents = len(fit.pose), body.parents
    dt, dev = body.dtype, body.device
    scene = Z_UP_TO_Y_UP @ fit.world_from_camera
    with torch.no_grad():
        ph = torch.as_tensor(fit.phenotype[None], dtype=dt, device=dev)
        rest = body.rest_bones(body.coefficients(ph))
        verts = body.rest_vertices(ph)[0].cpu().numpy()
    quat, trans = [], []
    for a in range(0, T, chunk):
        b = min(a + chunk, T)
        with torch.no_grad():
            _, W = body.m.get_bone_transforms(body.deltas(torch.as_tensor(fit.pose[a:b], dtype=dt, device=dev)), rest)
        W = W.cpu().numpy().astype(np.float64)
        W[:, :, :3, 3] += fit.translation[a:b, None].astype(np.float64)   # camera frame
        G = np.einsum("ij,tbjk->tbik", scene, W)                          # posed bones, scene axes
        local = np.empty_like(G)
        for j, p in enumerate(parents):
            local[:, j] = G[:, j] if p < 0 else np.linalg.inv(G[:, p]) @ G[:, j]
        q, t = _rigid_parts(local)
        quat.append(q)
        trans.append(t)
    quat, trans = np.concatenate(quat), np.concatenate(trans)
    for t in range(1, T):               # keep rotations continuous for interpolation
        flip = (quat[t] * quat[t - 1]).sum(-1) < 0
        quat[t, flip] *= -1
    return quat, trans, rest[0].cpu().numpy().astype(np.float64), verts


def _rigid_parts(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 4, 4) rigid transforms -> ((..., 4) quaternions xyzw, (..., 3) translations)."""
    q = Rotation.from_matrix(M[..., :3, :3].reshape(-1, 3, 3)).as_quat().reshape(*M.shape[:-2], 4)
    return q, M[..., :3, 3]


# glTF component types and buffer view targets
F32, U16, U32 = 5126, 5123, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963
_WIDTH = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}


class _Buffer:
    """A glTF binary chunk being written: its bytes, buffer views and accessors."""

    def __init__(self):
        self.blob = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, arr: np.ndarray, comp: int, typ: str, target: int | None = None, minmax: bool = False) -> int:
        """Append ``arr`` (4-byte aligned) as a buffer view and an accessor of component type
        ``comp`` and type ``typ`` (with its min/max when ``minmax``); returns the accessor's index."""
        while len(self.blob) % 4:
            self.blob.append(0)
        data = np.ascontiguousarray(arr).tobytes()
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": len(data)}
        if target:
            view["target"] = target
        self.views.append(view)
        self.blob.extend(data)
        n = _WIDTH[typ]
        acc = {"bufferView": len(self.views) - 1, "componentType": comp, "count": int(arr.size // n), "type": typ}
        if minmax:
            a = arr.reshape(-1, n)
            acc["min"], acc["max"] = a.min(0).tolist(), a.max(0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _skin_influences(body: Body) -> tuple[np.ndarray, np.ndarray, float]:
    """The 4 largest skin weights of each vertex (three.js reads JOINTS_0/WEIGHTS_0 only): ((V, 4)
    uint16 bones, (V, 4) float32 weights scaled to sum to 1, the largest weight a vertex lost)."""
    wi = body.m.vertex_bone_indices.cpu().numpy()
    ww = body.m.vertex_bone_weights.cpu().numpy().astype(np.float64)
    order = np.argsort(-ww, axis=1)[:, :4]
    j4 = np.take_along_axis(wi, order, 1).astype(np.uint16)
    w4 = np.take_along_axis(ww, order, 1)
    lost = 1 - w4.sum(1)
    w4 = (w4 / w4.sum(1, keepdims=True)).astype(np.float32)
    return j4, w4, float(lost.max())


def _nodes(body: Body, quat: np.ndarray, trans: np.ndarray, world_from_camera: np.ndarray) -> list[dict]:
    """The scene's nodes: Anny's J bones as a tree at the first frame's pose ((T, J, 4) ``quat``,
    (T, J, 3) ``trans``), then the skinned mesh (node J), then the video's camera (node J + 1)."""
    nodes = [{"name": lab} for lab in body.labels]
    for j, p in enumerate(body.parents):
        if p >= 0:
            nodes[p].setdefault("children", []).append(j)
        q, t = quat[0, j], trans[0, j]
        nodes[j]["rotation"], nodes[j]["translation"] = q.tolist(), t.tolist()
    nodes.append({"name": "body", "mesh": 0, "skin": 0})
    cam_world = np.linalg.inv(world_from_camera)
    cq, ct = _rigid_parts(Z_UP_TO_Y_UP @ cam_world @ OPENCV_TO_GLTF_CAMERA)
    nodes.append({"name": "video camera", "camera": 0, "rotation": cq.tolist(), "translation": ct.tolist()})
    return nodes


def _animation(buf: _Buffer, quat: np.ndarray, trans: np.ndarray, times: int) -> dict:
    """One animation, every bone's rotation and translation keyed at accessor ``times`` (linear)."""
    channels, samplers = [], []
    for j in range(quat.shape[1]):
        for path_, arr, typ in (("rotation", quat[:, j], "VEC4"), ("translation", trans[:, j], "VEC3")):
            out = buf.add(arr.astype(np.float32), F32, typ)
            samplers.append({"input": times, "output": out, "interpolation": "LINEAR"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": j, "path": path_}})
    return {"name": "fit", "channels": channels, "samplers": samplers}


def camera_poses(fit: BodyFit) -> np.ndarray:
    """(T, 4, 4) each frame's world_from_camera (the fit's world, Z up, OpenCV camera axes): the
    reference camera turned by the frame's rotation (:attr:`BodyFit.camera_rotation`) and, when it
    travels, moved to the frame's centre (:attr:`BodyFit.camera_centre`)."""
    ref_from_t = np.stack([fit.reference_from_frame(t) for t in range(fit.num_frames)])
    return fit.world_from_camera[None] @ ref_from_t


def _animate_camera(buf: "_Buffer", animation: dict, fit: BodyFit, times: int, node: int) -> None:
    """Adds the camera node's rotation (and, when it travels, its translation) per frame to ``animation`` (glTF cannot animate the field of
    view without an extension: each frame's focal, px, goes in the animation's extras)."""
    cq, ct = _rigid_parts(Z_UP_TO_Y_UP @ camera_poses(fit) @ OPENCV_TO_GLTF_CAMERA)
    paths = [("rotation", cq, "VEC4")] + ([("translation", ct, "VEC3")] if fit.camera_centre is not None else [])
    for path_, arr, typ in paths:
        out = buf.add(arr.astype(np.float32), F32, typ)
        animation["samplers"].append({"input": times, "output": out, "interpolation": "LINEAR"})
        animation["channels"].append({"sampler": len(animation["samplers"]) - 1, "target": {"node": node, "path": path_}})
    animation["extras"] = {"camera_focal_px": [float(f) for f in fit.camera_focal],
                           "image_size": [fit.camera.width, fit.camera.height]}


def _camera(cam) -> dict:
    """The video's pinhole camera (:class:`~mosculp.body.fit.Camera`) as a glTF perspective camera."""
    return {"type": "perspective", "perspective": {
        "yfov": float(2 * np.arctan(cam.height / (2 * cam.f))), "aspectRatio": cam.width / cam.height,
        "znear": 0.05, "zfar": 200.0}}


def _glb_bytes(gltf: dict, blob: bytearray) -> bytes:
    """A GLB file: the header, the JSON chunk (space padded) and the binary chunk (zero padded)."""
    js = json.dumps(gltf, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    blob = bytes(blob) + b"\0" * (-len(blob) % 4)
    out = struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(js) + 8 + len(blob))
    return out + struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(blob), 0x004E4942) + blob


def write_glb(path: str | Path, body: Body, fit: BodyFit) -> dict:
    """Write ``body.glb``; returns a small summary (frames, vertices, bones, influences error)."""
    quat, trans, rest, verts = _local_motion(body, fit)
    T, J = quat.shape[:2]
    j4, w4, lost = _skin_influences(body)
    buf = _Buffer()
    attributes = {"POSITION": buf.add(verts.astype(np.float32), F32, "VEC3", ARRAY_BUFFER, minmax=True),
                  "JOINTS_0": buf.add(j4, U16, "VEC4", ARRAY_BUFFER),
                  "WEIGHTS_0": buf.add(w4, F32, "VEC4", ARRAY_BUFFER)}
    faces = body.m.faces.cpu().numpy().astype(np.uint32)
    # the rest mesh's normals, skinned with it by the viewer: without them three.js shades each triangle flat
    attributes["NORMAL"] = buf.add(vertex_normals(verts.astype(np.float64), faces.astype(np.int64)), F32, "VEC3",
                                   ARRAY_BUFFER)
    indices = buf.add(faces.reshape(-1), U32, "SCALAR", ELEMENT_ARRAY_BUFFER)
    ibm = buf.add(np.transpose(np.linalg.inv(rest), (0, 2, 1)).astype(np.float32), F32, "MAT4")   # column-major
    times = buf.add((np.arange(T) / fit.fps).astype(np.float32), F32, "SCALAR", minmax=True)
    animation = _animation(buf, quat, trans, times)
    if fit.moving_camera:                     # a turning camera (issue 25): its node turns frame by frame
        _animate_camera(buf, animation, fit, times, J + 1)
    gltf = {
        "asset": {"version": "2.0", "generator": "mosculp"},
        "scene": 0,
        "scenes": [{"nodes": [0, J, J + 1]}],
        "nodes": _nodes(body, quat, trans, fit.world_from_camera),
        "meshes": [{"name": "anny", "primitives": [{"attributes": attributes, "indices": indices, "material": 0}]}],
        "materials": [{"name": "skin", "pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.62, 0.5, 1.0],
                                                                 "metallicFactor": 0.0, "roughnessFactor": 0.7},
                       "doubleSided": False}],
        "skins": [{"joints": list(range(J)), "inverseBindMatrices": ibm, "skeleton": 0}],
        "animations": [animation],
        "cameras": [_camera(fit.camera)],
        "accessors": buf.accessors,
        "bufferViews": buf.views,
        "buffers": [{"byteLength": len(buf.blob)}],
    }
    Path(path).write_bytes(_glb_bytes(gltf, buf.blob))
    return {"frames": T, "vertices": int(len(verts)), "bones": J, "max_dropped_skin_weight": lost}


def skin_from_glb(path: str | Path, frame: int) -> np.ndarray:
    """Read ``body.glb`` back and skin its mesh at animation key ``frame`` (numpy only):
    (V, 3) vertices in glTF scene axes. For checking the file, not for speed."""
    raw = Path(path).read_bytes()
    jl = struct.unpack_from("<I", raw, 12)[0]
    g = json.loads(raw[20:20 + jl])
    bin_ = raw[20 + jl + 8:]

    def acc(i):
        a = g["accessors"][i]
        v = g["bufferViews"][a["bufferView"]]
        dt = {5126: np.float32, 5123: np.uint16, 5125: np.uint32}[a["componentType"]]
        n = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[a["type"]]
        return np.frombuffer(bin_, dt, a["count"] * n, v["byteOffset"]).reshape(a["count"], n)

    nodes = g["nodes"]
    anim = g["animations"][0]
    local = {}
    for ch in anim["channels"]:
        out = acc(anim["samplers"][ch["sampler"]]["output"])[frame]
        local.setdefault(ch["target"]["node"], {})[ch["target"]["path"]] = out
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    skin = g["skins"][0]
    joints = skin["joints"]
    glob: dict[int, np.ndarray] = {}

    def world(j):
        if j in glob:
            return glob[j]
        M = np.eye(4)
        M[:3, :3] = Rotation.from_quat(local[j]["rotation"]).as_matrix()
        M[:3, 3] = local[j]["translation"]
        glob[j] = (world(parent[j]) @ M) if j in parent else M
        return glob[j]

    ibm = acc(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
    Jm = np.stack([world(j) @ ibm[k] for k, j in enumerate(joints)])
    prim = g["meshes"][0]["primitives"][0]["attributes"]
    v = acc(prim["POSITION"]).astype(np.float64)
    jt, wt = acc(prim["JOINTS_0"]).astype(int), acc(prim["WEIGHTS_0"]).astype(np.float64)
    vh = np.concatenate([v, np.ones((len(v), 1))], 1)
    M = (Jm[jt] * wt[..., None, None]).sum(1)                              # (V, 4, 4)
    return np.einsum("vij,vj->vi", M, vh)[:, :3]
