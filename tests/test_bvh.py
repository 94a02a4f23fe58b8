"""body.bvh read back by a BVH reader nobody here wrote (bvhio, PyPI): its forward kinematics
must give the fit's own joints (Body's posed transforms of the free bones) within 1 mm."""
import warnings

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from mosculp.body import bvh as B
from mosculp.body.fit import BodyFit, Camera
from mosculp.body.gltf import Z_UP_TO_Y_UP
from mosculp.body.model import FREE_BONES
from mosculp.errors import MosculpError

with warnings.catch_warnings():   # bvhio imports PyGLM by its old name, which PyGLM now flags
    warnings.simplefilter("ignore", PendingDeprecationWarning)
    import bvhio
    import glm


def fit_joints(body, fit):
    """The fit's own joints in the file's axes (m): (T, 18, 3) free bones' heads and
    {leaf joint name: (T, 3) End Site point}, from Body's posed transforms."""
    with torch.no_grad():
        out = body.forward(torch.as_tensor(fit.pose, dtype=body.dtype),
                           torch.as_tensor(fit.phenotype[None], dtype=body.dtype))
    N = out.free.numpy().astype(np.float64)                                # (T, F, 3, 4) model axes
    heads = out.heads[:, body.free].numpy().astype(np.float64)
    _, ends = B.rest_skeleton(body, fit.phenotype)
    A = Z_UP_TO_Y_UP @ fit.world_from_camera

    def to_file(x):                                                        # model (camera) frame -> file
        return (x + fit.translation[:, None]) @ A[:3, :3].T + A[:3, 3]
    tips = {FREE_BONES[k]: to_file((N[:, k, :, :3] @ e + N[:, k, :, 3])[:, None])[:, 0] for k, e in ends.items()}
    return to_file(heads), tips


def reader_joints(path, frames):
    """bvhio's forward kinematics: (T, 18, 3) joint positions in FREE_BONES order and {leaf: (T, 3)
    End Site point}. bvhio turns each joint's local axes so its bone runs along +Y (its rest
    rotation from the tip), so an End Site is that rotation's inverse applied to the file's offset."""
    root = bvhio.readAsHierarchy(str(path))
    joints = {j.Name: j for j, _, _ in root.layout()}
    leaves = {j.Name: glm.inverse(j.getRotation()) * j.EndSite
              for j, _, _ in bvhio.readAsBvh(str(path), loadKeyFrames=False).Root.layout() if not j.Children}
    pos = np.empty((frames, len(FREE_BONES), 3))
    tips = {n: np.empty((frames, 3)) for n in leaves}
    for t in range(frames):
        root.loadPose(t, recursive=True)
        pos[t] = [tuple(joints[n].PositionWorld) for n in FREE_BONES]
        for n, e in leaves.items():
            tips[n][t] = tuple(joints[n].pointToWorld(e))
    return pos, tips


def random_fit(T=24, seed=0):
    """A BodyFit with random shape, poses, root orientations, translations and camera (no fitting)."""
    rng = np.random.default_rng(seed)
    pose = rng.normal(0, 0.6, (T, len(FREE_BONES), 3))
    pose[:, 0] = Rotation.random(T, random_state=seed).as_rotvec()
    wfc = np.eye(4)
    wfc[:3, :3] = Rotation.random(random_state=seed + 1).as_matrix()
    wfc[:3, 3] = rng.normal(0, 2, 3)
    trans = rng.normal(0, 1, (T, 3)) + [0, 0, 4]
    nan = np.full((T, 33, 2), np.nan)
    return BodyFit(rng.uniform(0, 1, 6), pose, trans, np.zeros((T, 23, 3)), nan, np.ones(T, bool),
                   Camera.default(640, 480), np.array([0, -1.0, 0, 1]), wfc, 25.0)


def round_trip(body, fit, path):
    """Max distance (m) between the reader's joints and End Sites and the fit's, every frame."""
    summary = B.write_bvh(path, body, fit)
    assert summary["frames"] == fit.num_frames and summary["joints"] == 18
    ref, ref_tips = fit_joints(body, fit)
    got, got_tips = reader_joints(path, fit.num_frames)
    assert set(got_tips) == set(ref_tips) == {"head", "lowerarm01.L", "lowerarm01.R", "foot.L", "foot.R"}
    tip_err = max(np.linalg.norm(got_tips[n] - ref_tips[n], axis=-1).max() for n in ref_tips)
    return float(np.linalg.norm(got - ref, axis=-1).max()), float(tip_err), got


def test_random_poses_round_trip_through_bvhio_within_a_millimetre(body, tmp_path):
    fit = random_fit()
    err, tip_err, _ = round_trip(body, fit, tmp_path / "body.bvh")
    assert err < 1e-3 and tip_err < 1e-3, (err, tip_err)


def test_hierarchy_offsets_channels_and_frame_time(body, tmp_path):
    fit = random_fit(T=3, seed=4)
    B.write_bvh(tmp_path / "body.bvh", body, fit)
    c = bvhio.readAsBvh(str(tmp_path / "body.bvh"))
    assert c.FrameCount == 3 and abs(c.FrameTime - 1 / 25) < 1e-7
    layout = c.Root.layout()
    assert sorted(j.Name for j, _, _ in layout) == sorted(FREE_BONES) and c.Root.Name == "root"
    assert tuple(c.Root.Offset) == (0, 0, 0) and len(c.Root.Channels) == 6
    assert all(j.Channels == ["Zrotation", "Xrotation", "Yrotation"] for j, _, _ in layout[1:])
    # offsets: Anny's rest heads at the fit's phenotype, Y up (the left thigh hangs down, the head is up)
    heads, _ = B.rest_skeleton(body, fit.phenotype)
    by_name = {j.Name: j for j, _, _ in layout}
    thigh = heads[FREE_BONES.index("lowerleg01.L")] - heads[FREE_BONES.index("upperleg01.L")]
    assert np.allclose(tuple(by_name["lowerleg01.L"].Offset), [thigh[0], thigh[2], -thigh[1]], atol=1e-6)
    assert by_name["spine01"].Offset.y > 0.1 and by_name["lowerleg01.L"].Offset.y < -0.1


def test_a_non_rigid_camera_or_no_frame_rate_is_a_one_line_error(body, tmp_path):
    fit = random_fit(T=2)
    fit.world_from_camera = np.diag([2.0, 2, 2, 1])
    with pytest.raises(MosculpError, match="not a rigid transform"):
        B.write_bvh(tmp_path / "body.bvh", body, fit)
    fit = random_fit(T=2)
    fit.fps = 0.0
    with pytest.raises(MosculpError, match="frame rate"):
        B.write_bvh(tmp_path / "body.bvh", body, fit)


def test_dance_fit_round_trips_every_frame_with_the_floor_at_zero(dance_fit, body, tmp_path):
    wd, _ = dance_fit
    fit = BodyFit.load(wd / "body.npz")
    assert fit.num_frames == 300
    err, tip_err, got = round_trip(body, fit, tmp_path / "body.bvh")
    assert err < 1e-3 and tip_err < 1e-3, (err, tip_err)
    # height above the fit's floor plane (camera frame) is the file's Y
    with torch.no_grad():
        out = body.forward(torch.as_tensor(fit.pose), torch.as_tensor(fit.phenotype[None]))
    pelvis = out.heads[:, body.free[0]].numpy() + fit.translation
    height = pelvis @ fit.floor[:3] + fit.floor[3]
    assert np.abs(got[:, 0, 1] - height).max() < 1e-3
