"""Synthetic 2D keypoints from real mocap (``../shared/data/mocap/joints``) for the fit's tests and benchmarks.

The 3D joints are seen by a known pinhole camera (1280x720, focal = diagonal)
from a three-quarter view at 1.3 m height, far enough back that the whole clip
stays in the frame; 2D noise (sigma px) and dropped keypoints are added.
"""
from __future__ import annotations

import math

import numpy as np

from mosculp.body.model import KP
from mosculp.keypoints.skeleton import JOINT
from mosculp.keypoints.temporal import Track
from mosculp.testing.data import SHARED_DATA

DATA = SHARED_DATA / "mocap" / "joints"
CLIPS = ("walk", "run", "dance", "hop")
# AMP humanoid joint -> COCO-23 keypoint of the same name
AMP_TO_COCO = {"left_upper_arm": "left_shoulder", "right_upper_arm": "right_shoulder",
               "left_lower_arm": "left_elbow", "right_lower_arm": "right_elbow",
               "left_hand": "left_wrist", "right_hand": "right_wrist", "left_thigh": "left_hip",
               "right_thigh": "right_hip", "left_shin": "left_knee", "right_shin": "right_knee",
               "left_foot": "left_ankle", "right_foot": "right_ankle"}
W, H = 1280, 720


def load(name: str, fps: float = 30.0) -> tuple[np.ndarray, list[str], float]:
    """(T, 12, 3) world joints (z up, m) resampled to ``fps``, their COCO names, fps."""
    z = np.load(DATA / f"amp_humanoid_{name}_joints.npz")
    names = [str(n) for n in z["names"]]
    J = z["joints"].astype(np.float64)
    step = max(1, int(round(float(z["fps"]) / fps)))
    J = J[::step]
    cols = [names.index(a) for a in AMP_TO_COCO]
    return J[:, cols], list(AMP_TO_COCO.values()), float(z["fps"]) / step


def camera_for(J: np.ndarray, f: float | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """A look-at camera (R world->camera rows, centre C) seeing all of J inside 1280x720."""
    f = f or math.hypot(W, H)
    c = J.reshape(-1, 3).mean(0)
    P = J[:, :, :2].reshape(-1, 2) - c[:2]
    d = np.linalg.svd(P - P.mean(0))[2][0] if len(P) > 2 else np.array([1.0, 0])
    a = math.atan2(d[1], d[0]) + math.radians(55)          # three-quarter view of the main motion
    view = np.array([math.cos(a), math.sin(a), 0.0])
    for dist in np.arange(3.0, 40.0, 0.25):
        C = c - view * dist
        C[2] = 1.3
        fwd = (c - C) / np.linalg.norm(c - C)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        R = np.stack([right, down, fwd])
        X = (J - C) @ R.T
        uv = X[..., :2] / X[..., 2:] * f + [W / 2, H / 2]
        x, y = uv[..., 0], uv[..., 1]
        if (x > 40).all() and (x < W - 40).all() and (y > 30).all() and (y < H - 30).all():
            return R, C, f
    raise RuntimeError("no camera distance fits the clip")


def synthetic_track(J: np.ndarray, names: list[str], fps: float, sigma: float = 3.0, drop: float = 0.05,
                    seed: int = 0) -> tuple[Track, np.ndarray, np.ndarray]:
    """World joints -> (Track of BlazePose-indexed 2D keypoints, (T, 12, 3) camera-frame truth, R)."""
    R, C, f = camera_for(J)
    X = (J - C) @ R.T
    uv = X[..., :2] / X[..., 2:] * f + [W / 2, H / 2]
    rng = np.random.default_rng(seed)
    uv = uv + rng.normal(0, sigma, uv.shape)
    keep = rng.random(uv.shape[:2]) >= drop
    T = len(J)
    kp = np.full((T, 33, 2), np.nan, np.float32)
    conf = np.zeros((T, 33), np.float32)
    for i, n in enumerate(names):
        kp[:, JOINT[n]] = np.where(keep[:, i, None], uv[:, i], np.nan)
        conf[:, JOINT[n]] = keep[:, i]
    trk = Track(kp, conf, np.ones(T, bool), np.zeros((T, 33), bool), np.zeros((T, 3), bool),
                np.full(33, 3.0, np.float32), (W, H), fps)
    return trk, X, R


def exact_track(uv: np.ndarray, image_size: tuple[int, int], fps: float = 30.0) -> Track:
    """(T, 23, 2) px of the body model's COCO-23 keypoints -> a Track of them at BlazePose's
    indices, confidence 1 (joints BlazePose lacks: absent), every frame present: what a perfect
    tracker would give."""
    from mosculp.body.model import BLAZEPOSE_OF_COCO23
    T = len(uv)
    kp = np.full((T, 33, 2), np.nan, np.float32)
    conf = np.zeros((T, 33), np.float32)
    for i, j in enumerate(BLAZEPOSE_OF_COCO23):
        if j >= 0:
            kp[:, j], conf[:, j] = uv[:, i], 1.0
    return Track(kp, conf, np.ones(T, bool), np.zeros((T, 33), bool), np.zeros((T, 3), bool),
                 np.full(33, 3.0, np.float32), tuple(image_size), fps)


def coco_index(names: list[str]) -> np.ndarray:
    """``(J,) int``: the body model's COCO-23 keypoint index of each joint name."""
    return np.array([KP[n] for n in names])
