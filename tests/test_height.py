"""The fit's height prior: one camera cannot see a person's size, so the fit holds the height
the user gives (``--height``), else an adult's, loosely (``mosculp.body.fit.height_term``)."""
import numpy as np
import torch

from mosculp.body import fit as F
from mosculp.body.model import FREE_BONES, height_of
from mosculp.keypoints.temporal import Track
from mosculp.testing.mocap import exact_track

TALL = torch.tensor([[0.5, 0.7, 0.5, 0.5, 0.6, 0.5]])      # Anny at 1.94 m


def test_height_term_by_hand():
    h = torch.tensor([1.65, 1.74, 1.80])
    assert torch.allclose(F.height_term(h, None), ((h - 1.65) / 0.09) ** 2)
    assert torch.allclose(F.height_term(h, 1.80), ((h - 1.80) / 0.01) ** 2)
    assert float(F.height_term(h, None)[1]) == float(F.height_term(h, None)[1]) > 0.99


def _track(body, frames: int = 6, depth: float = 4.0) -> tuple[Track, float]:
    """The tall body walking on the spot ``depth`` m in front of a 1280x720 camera, its keypoints
    exact, and its hips' median depth (m)."""
    cam = F.Camera.default(1280, 720)
    pose = torch.zeros(frames, len(FREE_BONES), 3)
    pose[:, 0] = torch.tensor(F.FACING, dtype=torch.float32)
    for t in range(frames):
        pose[t, FREE_BONES.index("upperleg01.L"), 0] = 0.3 * np.sin(t / 2)
        pose[t, FREE_BONES.index("lowerarm01.R"), 0] = 0.5
    with torch.no_grad():
        X = body.forward(pose, TALL).keypoints + torch.tensor([0.0, 0.1, depth])
        uv = cam.project(X).numpy()
    return exact_track(uv, (1280, 720)), float(np.median(X[:, 11:13, 2].numpy()))


def test_a_given_height_is_held_and_sets_the_true_distance(body):
    true_h = float(height_of(body, TALL))
    assert 1.9 < true_h < 2.0
    trk, hips_z = _track(body)
    cfg = dict(stage1_iters=40, stage2_iters=60, floor_iters=0, device="cpu")
    known = F.fit_body(trk, F.FitConfig(height_m=round(true_h, 3), **cfg), body=body)
    loose = F.fit_body(trk, F.FitConfig(**cfg), body=body)
    h_known = float(height_of(body, torch.as_tensor(known.phenotype[None])))
    h_loose = float(height_of(body, torch.as_tensor(loose.phenotype[None])))
    assert abs(h_known - true_h) < 0.03                   # 1.925 m measured
    assert h_loose < h_known - 0.15                       # unknown: an adult's 1.65 m, loosely (1.69)
    # the size sets the distance: with the true height the hips are at their true depth (within 3 %)
    z_known, z_loose = (float(np.median(f.keypoints3d[:, 11:13, 2])) for f in (known, loose))
    assert abs(z_known - hips_z) < 0.03 * hips_z
    assert z_loose < z_known - 0.3                        # 3.46 m against 3.95
