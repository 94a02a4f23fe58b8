"""Issue 21, point 7: a small video (356x200) must not make every frame "ambiguous".

The seed's pose-flip heuristic fits a frame twice (facing the camera and turned around) where
the shoulders or hips are less than ``flip_px`` apart in the image. That threshold was raw px,
so at 356x200 (a 408 px diagonal) a person facing the camera square on, shoulders 40 px apart,
was called ambiguous in every frame: stage 1 fitted twice the bodies, and the facing of frontal
frames was left to the flip choice. ``flip_px`` is now px at the 1469 px reference diagonal,
like the residuals, so the same scene filmed at two resolutions has the same ambiguous frames
and stage 1 fits the same number of bodies.
"""
import math

import numpy as np
import torch

from mosculp.body import fit as F
from mosculp.body.model import FREE_BONES
from mosculp.keypoints.temporal import Track
from mosculp.testing.mocap import exact_track


def _turning_track(body, width: int, height: int, frames: int = 8) -> Track:
    """An Anny body 3.2 m from the camera turning from facing it (yaw 0) to a side view (90 deg),
    the same scene at any resolution of the 16:9 frame (the default focal is the diagonal)."""
    from scipy.spatial.transform import Rotation
    cam = F.Camera.default(width, height)
    pose = torch.zeros(frames, len(FREE_BONES), 3)
    for t, yaw in enumerate(np.linspace(0, math.pi / 2, frames)):
        root = Rotation.from_rotvec([0, yaw, 0]) * Rotation.from_rotvec(F.FACING)
        pose[t, 0] = torch.tensor(root.as_rotvec(), dtype=torch.float32)
        for s in (".L", ".R"):
            pose[t, FREE_BONES.index("lowerarm01" + s), 0] = 0.6
    with torch.no_grad():
        X = body.forward(pose, torch.full((1, 6), 0.5)).keypoints + torch.tensor([0.0, 0.2, 3.2])
        uv = cam.project(X).numpy()
    return exact_track(uv, (width, height))


def test_a_small_video_has_the_ambiguous_frames_of_the_same_scene_at_720p(body):
    cfg = F.FitConfig(stage1_iters=2, stage2=False, device="cpu")
    big, small = _turning_track(body, 1280, 720), _turning_track(body, 356, 200)
    sh = [np.linalg.norm(t.keypoints[0, 11] - t.keypoints[0, 12]) for t in (big, small)]
    assert sh[0] > 135 and 35 < sh[1] < 100         # frame 0 faces the camera: ~40 px apart at 356x200
    fb, fs = F.fit_body(big, cfg, body=body), F.fit_body(small, cfg, body=body)
    assert fb.flips["frames"].tolist() == [4, 5, 6, 7]                  # sep < 100 px from yaw ~45 deg: 51-90 deg
    assert fs.flips["frames"].tolist() == fb.flips["frames"].tolist()  # raw px called all 8 ambiguous
    assert fs.stats["stage1"]["bodies"] == fb.stats["stage1"]["bodies"] == 8 + 4   # not 16
    old = F.FitConfig(stage1_iters=2, stage2=False, device="cpu", flip_px=100 * 1469 / math.hypot(356, 200))
    assert F.fit_body(small, old, body=body).stats["stage1"]["bodies"] == 16      # the old rule, for the record
