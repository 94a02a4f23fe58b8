"""Synthetic acrobatics with a known floor: Anny doing a cartwheel, filmed by a pitched and
rolled camera, rendered by the project (:func:`mosculp.demo.render_body_clip`).

The motion is authored like :func:`mosculp.demo.demo_motion` (:data:`FREE_BONES` rotations and
a root translation), in a world with the floor at z = 0, Z up, the person facing the camera
(world -Y). A cartwheel: standing, the arms rise overhead and the legs spread (a star), the
body turns a full circle about the axis it faces along, rolling over hands and feet (each
frame pivots on the point that carried the last one, and the lowest point of the body touches
the floor), then stands in the star. About a third of the turn is upside down.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..body.fit import BodyFit, Camera
from ..body.model import FREE_BONES

PHENOTYPE = np.array([0.5, 0.5, 0.5, 0.5, 0.55, 0.5], np.float32)


def camera_pose(eye: np.ndarray, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """(3,) camera centre in the world (m, Z up), pitch (deg, > 0 looking down), roll (deg, about
    the optical axis) -> (4, 4) world_from_camera (OpenCV camera axes), looking along world +Y."""
    p, r = np.radians(pitch_deg), np.radians(roll_deg)
    x = np.array([1.0, 0, 0])
    y = np.array([0, -np.sin(p), -np.cos(p)])
    z = np.array([0, np.cos(p), -np.sin(p)])
    x, y = np.cos(r) * x + np.sin(r) * y, -np.sin(r) * x + np.cos(r) * y
    wfc = np.eye(4)
    wfc[:3, :3] = np.stack([x, y, z], 1)                       # columns: camera axes in world
    wfc[:3, 3] = eye
    return wfc


def floor_of(world_from_camera: np.ndarray) -> np.ndarray:
    """(4, 4) world_from_camera -> (4,) the world's floor z = 0 as a camera-frame plane (n up)."""
    R, t = world_from_camera[:3, :3], world_from_camera[:3, 3]
    n = R.T @ np.array([0, 0, 1.0])
    return np.r_[n, t[2]]                                       # height = (R x + t)_z = n . x + t_z


def _smooth(s: np.ndarray) -> np.ndarray:
    """(...) in [0, 1] -> the smoothstep 3 s^2 - 2 s^3 (clipped)."""
    s = np.clip(s, 0, 1)
    return s * s * (3 - 2 * s)


def cartwheel_pose(frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(T, F, 3) anatomical rotation vectors of :data:`FREE_BONES` except the root (zero) and
    (T,) the turn (rad, 0..2 pi) about the facing axis. The first 20% of the clip raises the arms
    (abduction 0.3 -> 2.2 rad, elbows straight) and spreads the legs (0.6 rad each); 20-75% turns
    (eased); the rest stands in the star."""
    s = np.linspace(0, 1, frames)
    star = _smooth(s / 0.2)
    turn = 2 * np.pi * _smooth((s - 0.2) / 0.55)
    b = {n: i for i, n in enumerate(FREE_BONES)}
    pose = np.zeros((frames, len(FREE_BONES), 3))
    for side in ("L", "R"):
        pose[:, b[f"upperarm01.{side}"], 1] = 0.3 + 1.9 * star
        pose[:, b[f"lowerarm01.{side}"], 0] = -0.73 * star
        pose[:, b[f"upperleg01.{side}"], 1] = 0.6 * star
        pose[:, b[f"foot.{side}"], 0] = 0.3 * star * np.sin(turn / 2) ** 2          # toes pointed in the air
    pose[:, b["head"], 0] = -0.2 * np.sin(turn / 2) ** 2
    return pose, turn


def pivot_offsets(W0: np.ndarray) -> np.ndarray:
    """(T, n, 3) world-oriented vertices of each frame without translation -> (T, 3) world
    offsets o_t: each frame's lowest vertex on the floor (z = 0), and the vertex that was lowest
    in the frame before keeps its x (the body pivots on what carries it; no sliding)."""
    T = len(W0)
    o = np.zeros((T, 3))
    o[:, 2] = -W0[..., 2].min(1)
    for t in range(1, T):
        i = int(np.argmin(W0[t - 1, :, 2]))
        o[t, 0] = o[t - 1, 0] + W0[t - 1, i, 0] - W0[t, i, 0]
    return o


def cartwheel_truth(body, frames: int = 72, fps: float = 24.0, pitch_deg: float = 20.0, roll_deg: float = 6.0,
                    distance: float = 10.0, eye_height: float = 3.8, width: int = 1280,
                    height: int = 720) -> BodyFit:
    """The known body of a cartwheel (:func:`cartwheel_pose`) as a :class:`BodyFit` in the
    camera frame of a camera ``distance`` m in front of the person (world -Y), ``eye_height`` m
    up, pitched and rolled (:func:`camera_pose`), with the default intrinsics that ``mosculp
    fit`` assumes; ``floor`` and ``world_from_camera`` are the true ones, ``keypoints3d`` the
    true COCO-23 keypoints (m, camera frame)."""
    import torch
    from scipy.spatial.transform import Rotation as R

    pose, turn = cartwheel_pose(frames)
    wfc = camera_pose(np.array([0.0, -distance, eye_height]), pitch_deg, roll_deg)
    Rwc = wfc[:3, :3]
    root_world = R.from_rotvec(np.stack([np.zeros(frames), turn, np.zeros(frames)], 1))     # about world Y
    pose[:, 0] = (R.from_matrix(Rwc.T) * root_world).as_rotvec()
    with torch.no_grad():
        p = torch.as_tensor(pose, dtype=body.dtype, device=body.device)
        ph = torch.as_tensor(PHENOTYPE[None], dtype=body.dtype, device=body.device).expand(frames, -1)
        V = body.vertices(p, ph).double().cpu().numpy()                                 # camera axes, no T
        kp = body.forward(p, ph).keypoints.double().cpu().numpy()
    W0 = V @ Rwc.T
    o = pivot_offsets(W0)
    x = W0[..., 0] + o[:, :1]
    o[:, 0] -= (x.min() + x.max()) / 2                                                  # centred on the camera
    trans = (o - wfc[:3, 3]) @ Rwc                                                      # R_cw (o - t)
    cam = Camera.default(width, height)
    return BodyFit(PHENOTYPE.copy(), pose.astype(np.float32), trans.astype(np.float32),
                   (kp + trans[:, None]).astype(np.float32), np.zeros((frames, 33, 2), np.float32),
                   np.ones(frames, bool), cam, floor_of(wfc), wfc, float(fps))


def make_cartwheel_clip(path, body, frames: int = 72, fps: float = 24.0, pitch_deg: float = 20.0,
                        roll_deg: float = 6.0, device: str = "auto", **camera) -> Path:
    """Renders :func:`cartwheel_truth` to ``path`` (mp4) with the project's renderer; the truth is
    saved beside it as ``demo_truth.npz`` (:func:`mosculp.demo.render_body_clip`). ``camera``:
    :func:`cartwheel_truth`'s distance, eye_height, width, height."""
    from ..demo import render_body_clip
    truth = cartwheel_truth(body, frames, fps, pitch_deg, roll_deg, **camera)
    return render_body_clip(truth, path, body, device)


def upside_down(keypoints3d: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """(T, 23, 3) keypoints, (4,) floor -> (T,) bool: the head (nose) lower than the pelvis."""
    from ..body.model import KP
    n, d = floor[:3], floor[3]
    pelvis = (keypoints3d[:, KP["left_hip"]] + keypoints3d[:, KP["right_hip"]]) / 2
    return keypoints3d[:, KP["nose"]] @ n + d < pelvis @ n + d
