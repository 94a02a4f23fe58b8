"""Hand-made body fits for tests: a body standing still while carried along x."""
from __future__ import annotations

import numpy as np


def carried_fit(T: int = 5, metres: float = 1.0, fps: float = 30.0, camera_y: float = 0.0):
    """A :class:`~mosculp.body.fit.BodyFit` of T frames: the mean body upright, translated ``metres``
    along x over the frames, 4 m from the camera; ``camera_y`` (m, camera y down) lifts it
    (-0.869 puts the soles on the floor, world z = 0)."""
    from mosculp.body.fit import BodyFit, Camera
    from mosculp.body.model import FREE_BONES
    tr = np.zeros((T, 3), np.float32)
    tr[:, 0] = np.linspace(0, metres, T)
    tr[:, 1] = camera_y
    tr[:, 2] = 4.0
    pose = np.zeros((T, len(FREE_BONES), 3), np.float32)
    pose[:, 0] = (np.pi / 2, 0, 0)                          # upright in camera axes
    wfc = np.eye(4)
    wfc[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]         # world Z up = camera -y
    return BodyFit(np.full(6, 0.5, np.float32), pose, tr, np.zeros((T, 23, 3), np.float32),
                   np.zeros((T, 33, 2), np.float32), np.ones(T, bool), Camera.default(1280, 720),
                   np.array([0, -1.0, 0, 0]), wfc, fps)
