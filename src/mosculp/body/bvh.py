"""The fitted motion as a Biovision Hierarchy file (``body.bvh``).

The hierarchy is the fit's 18 free bones (:data:`~mosculp.body.model.FREE_BONES`, Anny's
labels as joint names), each joint at its bone's head; every other Anny bone keeps its rest
pose relative to its nearest free ancestor, so the free bones carry the whole motion.

- **Axes**: those of ``body.glb`` (:data:`~mosculp.body.gltf.Z_UP_TO_Y_UP`): X = world X,
  Y = world Z (up), Z = -world Y, the world being the fit's (floor z = 0, Z up). BVH readers
  (Blender, MotionBuilder, bvhio) take Y as up, and the floor is the plane Y = 0.
- **Units**: metres; one frame per video frame, ``Frame Time`` = 1 / the clip's fps.
- **Rest pose**: Anny's reference pose at the fitted phenotype, joint axes aligned with the
  file's axes (BVH offsets carry no rotation), so each OFFSET is the rest head minus the
  parent's rest head and each local rotation is the parent's posed orientation inverted times
  the joint's (``R_parent^T R_joint``).
- **Channels**: ROOT ``Xposition Yposition Zposition Zrotation Xrotation Yrotation``, every
  other joint ``Zrotation Xrotation Yrotation``: Euler angles in degrees, intrinsic, the
  local rotation being ``Rz(z) Rx(x) Ry(y)``. The ROOT OFFSET is zero, so readers that add the
  offset to the position channels and readers that replace it agree.
- **End Sites**: the wrist (forearms), the mean of the five toe bones' heads (feet) and the top
  of the rest mesh above the head joint (head).
"""
from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from ..errors import MosculpError
from .fit import BodyFit
from .gltf import Z_UP_TO_Y_UP
from .model import FREE_BONES, Body

ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
JOINT_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")
EULER_ORDER = "ZXY"          # scipy's upper case: intrinsic, R = Rz Rx Ry, as the channels read


def rest_skeleton(body: Body, phenotype: np.ndarray) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """(6,) phenotype -> ((F, 3) rest heads of the free bones, {free index: (3,) End Site point}
    for the leaf joints), Anny model axes (Z up), metres, float64."""
    with torch.no_grad():
        ph = torch.as_tensor(np.asarray(phenotype, dtype=np.float64)[None], dtype=body.dtype, device=body.device)
        _, W0 = body.rest_transforms(body.coefficients(ph))
        heads = W0[0, :, :3, 3].cpu().numpy().astype(np.float64)                      # (104, 3)
        top = float(body.rest_vertices(ph)[0, :, 2].max())
    L = body.labels

    def h(label):
        return heads[L.index(label)]
    ends = {FREE_BONES.index("head"): np.array([*h("head")[:2], top])}
    for s in ("L", "R"):
        ends[FREE_BONES.index(f"lowerarm01.{s}")] = h(f"wrist.{s}")
        ends[FREE_BONES.index(f"foot.{s}")] = np.mean([h(f"toe{i}-1.{s}") for i in range(1, 6)], 0)
    return heads[body.free.cpu().numpy()], ends


def free_parents(body: Body) -> list[int]:
    """(F,) each free bone's nearest free ancestor as an index into FREE_BONES (-1: the root)."""
    free = body.free.tolist()
    out = []
    for f in free:
        j = body.parents[f]
        while j >= 0 and j not in free:   # bones between two free ones keep their rest pose
            j = body.parents[j]
        out.append(free.index(j) if j >= 0 else -1)
    return out


def bvh_from_camera(world_from_camera: np.ndarray) -> np.ndarray:
    """(4, 4) rigid world_from_camera -> (4, 4) the file's frame from the camera frame (Y up)."""
    A = Z_UP_TO_Y_UP @ np.asarray(world_from_camera, dtype=np.float64)
    R = A[:3, :3]
    if not (np.allclose(R @ R.T, np.eye(3), atol=1e-5) and np.linalg.det(R) > 0 and np.allclose(A[3], [0, 0, 0, 1])):
        raise MosculpError("body.bvh: the fit's world_from_camera is not a rigid transform; fit the clip again")
    return A


def posed_frames(body: Body, fit: BodyFit, chunk: int = 1024) -> tuple[np.ndarray, np.ndarray]:
    """The free joints' posed frames in the file's axes: ((T, F, 3, 3) orientations relative to
    the rest axes, (T, F, 3) head positions in metres), ``chunk`` frames of Anny at a time."""
    A = bvh_from_camera(fit.world_from_camera)
    S = Z_UP_TO_Y_UP[:3, :3]
    with torch.no_grad():
        ph = torch.as_tensor(fit.phenotype[None], dtype=body.dtype, device=body.device)
        _, W0 = body.rest_transforms(body.coefficients(ph))
    rots, pos = [], []
    for a in range(0, fit.num_frames, chunk):
        with torch.no_grad():
            pose = torch.as_tensor(fit.pose[a:a + chunk], dtype=body.dtype, device=body.device)
            N, heads = body.posed_transforms(pose, W0)
        R = N[..., :3].cpu().numpy().astype(np.float64)                                # model rest -> camera
        x = heads[:, body.free].cpu().numpy().astype(np.float64) + fit.translation[a:a + chunk, None]
        rots.append(np.einsum("ij,tfjk,lk->tfil", A[:3, :3], R, S))                   # file rest -> file posed
        pos.append(x @ A[:3, :3].T + A[:3, 3])
    return np.concatenate(rots), np.concatenate(pos)


def local_euler(rots: np.ndarray, parents: list[int]) -> np.ndarray:
    """(T, F, 3, 3) posed orientations, (F,) parent indices (-1: root) -> (T, F, 3) local
    rotations ``R_parent^T R_joint`` (the root's: global) as ZXY Euler angles in degrees."""
    local = rots.copy()
    for k, p in enumerate(parents):
        if p >= 0:
            local[:, k] = np.swapaxes(rots[:, p], -1, -2) @ rots[:, k]
    with warnings.catch_warnings():   # at gimbal lock scipy sets the last angle to 0: still exact
        warnings.simplefilter("ignore", UserWarning)
        e = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_euler(EULER_ORDER, degrees=True)
    return e.reshape(*rots.shape[:2], 3)


def hierarchy_text(names: list[str], parents: list[int], offsets: np.ndarray, ends: dict[int, np.ndarray]) -> str:
    """The HIERARCHY section: (F,) joint names and parents (parents before children, root first),
    (F, 3) offsets from the parent (m), {joint: (3,) End Site offset} for the leaves."""
    children = {k: [c for c, p in enumerate(parents) if p == k] for k in range(len(names))}
    out = ["HIERARCHY"]

    def joint(k: int, depth: int) -> None:
        pad = "  " * depth
        chans = ROOT_CHANNELS if parents[k] < 0 else JOINT_CHANNELS
        out.append(f"{pad}{'ROOT' if parents[k] < 0 else 'JOINT'} {names[k]}")
        out.append(f"{pad}{{")
        out.append(f"{pad}  OFFSET {' '.join(f'{v:.6f}' for v in offsets[k])}")
        out.append(f"{pad}  CHANNELS {len(chans)} {' '.join(chans)}")
        for c in children[k]:
            joint(c, depth + 1)
        if not children[k]:
            end = ends.get(k, np.zeros(3))
            out.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {' '.join(f'{v:.6f}' for v in end)}",
                        f"{pad}  }}"])
        out.append(f"{pad}}}")
    joint(parents.index(-1), 0)
    return "\n".join(out) + "\n"


def motion_text(root_position: np.ndarray, euler: np.ndarray, order: list[int], fps: float) -> str:
    """The MOTION section: (T, 3) root positions (m), (T, F, 3) ZXY Euler angles (degrees) whose
    joints are written in ``order`` (the hierarchy's depth-first order), at ``fps`` frames/s."""
    rows = np.concatenate([root_position, euler[:, order].reshape(len(euler), -1)], 1)
    buf = io.StringIO()
    np.savetxt(buf, rows, fmt="%.6f")
    return f"MOTION\nFrames: {len(rows)}\nFrame Time: {1.0 / fps:.8f}\n" + buf.getvalue()


def depth_first(parents: list[int]) -> list[int]:
    """(F,) parents -> the joints in the order a BVH file lists them (depth first from the root)."""
    order, stack = [], [parents.index(-1)]
    while stack:
        k = stack.pop()
        order.append(k)
        stack += [c for c, p in reversed(list(enumerate(parents))) if p == k]
    return order


def write_bvh(path: str | Path, body: Body, fit: BodyFit) -> dict:
    """Write ``body.bvh`` (module docstring: axes, units, channels) for ``fit``'s T frames;
    returns a small summary (frames, joints, fps, axes, units, channel order)."""
    if fit.num_frames < 1 or not fit.fps > 0:
        raise MosculpError(f"body.bvh needs a frame and a positive frame rate, got {fit.num_frames} at {fit.fps} fps")
    parents = free_parents(body)
    S = Z_UP_TO_Y_UP[:3, :3]
    heads, ends = rest_skeleton(body, fit.phenotype)
    offsets = np.array([S @ (heads[k] - heads[p]) if p >= 0 else np.zeros(3) for k, p in enumerate(parents)])
    end_offsets = {k: S @ (e - heads[k]) for k, e in ends.items()}
    rots, pos = posed_frames(body, fit)
    euler = local_euler(rots, parents)
    root = parents.index(-1)
    text = hierarchy_text(list(FREE_BONES), parents, offsets, end_offsets)
    text += motion_text(pos[:, root], euler, depth_first(parents), float(fit.fps))
    Path(path).write_text(text)
    return {"frames": fit.num_frames, "joints": len(FREE_BONES), "fps": float(fit.fps), "units": "m",
            "axes": "X = world X, Y = world Z (up, floor at 0), Z = -world Y", "rotation": "ZXY Euler, degrees"}
