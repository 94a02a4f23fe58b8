"""Anny driven by real mocap: a known body to render clips of, for the end-to-end benchmark.

The AMP mocap joints (``../shared/data/mocap/joints``, 12 body joints, z up) are seen by the
known camera of :mod:`mosculp.testing.mocap` (three-quarter view, 1280x720, focal = diagonal).
Anny is retargeted to them: pose and translation per frame fitted to the 12 joints in the
camera frame (least squares, the body's pose prior, a small temporal smoothness term; mean
phenotype), and that body is the known truth the pipeline is compared against.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from mosculp.body.fit import BodyFit, Camera
from mosculp.body.model import FREE_BONES, KP
from mosculp.testing import mocap


def retarget(X: np.ndarray, names: list[str], body, iters: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """(T, 12, 3) camera-frame joints -> ((T, F, 3) pose, (T, 3) translation) of Anny."""
    from scipy.spatial.transform import Rotation as R
    T = len(X)
    idx = torch.as_tensor([KP[n] for n in names])
    Xt = torch.as_tensor(X, dtype=torch.float32)
    li, ri = names.index("left_hip"), names.index("right_hip")
    # root: upright (model Z up -> camera -y), turned about the vertical so the hips line up
    up = R.from_rotvec([math.pi / 2, 0, 0])
    ph = torch.full((1, 6), 0.5)
    with torch.no_grad():
        kp0 = body.forward(torch.as_tensor(np.r_[up.as_rotvec()[None], np.zeros((len(FREE_BONES) - 1, 3))][None],
                                           dtype=torch.float32), ph).keypoints[0].numpy()
    h0 = kp0[KP["left_hip"]] - kp0[KP["right_hip"]]
    vert = np.array([0, -1.0, 0])
    root = np.zeros((T, 3))
    for t in range(T):
        h = X[t, li] - X[t, ri]
        a0, a1 = math.atan2(h0[2], h0[0]), math.atan2(h[2], h[0])
        root[t] = (R.from_rotvec(vert * -(a1 - a0)) * up).as_rotvec()
    pose = torch.zeros(T, len(FREE_BONES), 3)
    pose[:, 0] = torch.as_tensor(root, dtype=torch.float32)
    pelvis = (Xt[:, li] + Xt[:, ri]) / 2
    with torch.no_grad():
        kp = body.forward(pose, ph.expand(T, -1)).keypoints
    trans = pelvis - (kp[:, KP["left_hip"]] + kp[:, KP["right_hip"]]) / 2
    x = torch.cat([pose.reshape(T, -1), trans], 1).requires_grad_(True)
    opt = torch.optim.LBFGS([x], lr=1, max_iter=iters, history_size=50, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        p, tr = x[:, :-3].reshape(T, -1, 3), x[:, -3:]
        kp = body.forward(p, ph.expand(T, -1)).keypoints[:, idx] + tr[:, None]
        data = ((kp - Xt) ** 2).sum() / 0.02 ** 2
        prior = body.pose_prior(p).sum() * 0.5
        smooth = ((p[2:] - 2 * p[1:-1] + p[:-2]) ** 2).sum() * 50
        loss = data + prior + smooth
        loss.backward()
        return loss
    opt.step(closure)
    x = x.detach()
    return x[:, :-3].reshape(T, -1, 3).numpy(), x[:, -3:].numpy()


def mocap_truth(name: str, body, frames: int | None = None, fps: float = 30.0) -> tuple[BodyFit, float]:
    """A BodyFit of Anny retargeted to mocap clip ``name`` (first ``frames``), seen by the known
    camera; and the retargeting's joint error (mm)."""
    J, names, fps = mocap.load(name, fps)
    J = J[:frames] if frames else J
    Rm, C, f = mocap.camera_for(J)
    X = (J - C) @ Rm.T
    pose, trans = retarget(X, names, body)
    with torch.no_grad():
        kp = body.forward(torch.as_tensor(pose), torch.full((len(pose), 6), 0.5)).keypoints.numpy()
    err = np.linalg.norm(kp[:, [KP[n] for n in names]] + trans[:, None] - X, axis=-1).mean() * 1000
    wfc = np.eye(4)
    wfc[:3, :3], wfc[:3, 3] = Rm.T, C
    cam = Camera.default(mocap.W, mocap.H, f)
    n_up = Rm @ np.array([0, 0, 1.0])
    T = len(pose)
    truth = BodyFit(np.full(6, 0.5, np.float32), pose.astype(np.float32), trans.astype(np.float32),
                    np.zeros((T, 23, 3), np.float32), np.zeros((T, 33, 2), np.float32), np.ones(T, bool), cam,
                    np.r_[n_up, -(n_up @ (-Rm @ C))], wfc, fps)
    return truth, float(err)
