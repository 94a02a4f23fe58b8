"""The moving-camera clip of issue 25 (mosculp.testing.panning), shorter than its benchmark
(benchmarks/moving_camera.py): its known truth, and the camera and the world path recovered
from its pixels."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mosculp.testing import panning as pn

from conftest import shared

FRAMES, W, H = 40, 640, 360


def test_rotation_errors_of_known_copies():
    R = Rotation.from_rotvec(np.random.default_rng(0).normal(0, 0.3, (12, 3))).as_matrix()
    assert pn.rotation_errors(R, R).max() < 1e-5
    turn = Rotation.from_rotvec([0, np.radians(0.3), 0]).as_matrix()
    assert np.allclose(pn.rotation_errors(turn @ R, R), 0.3, atol=1e-5)
    ref = pn.rereferenced(R, 5)
    assert pn.rotation_errors(ref[5:6], np.eye(3)[None])[0] < 1e-5
    assert np.allclose(pn.rotation_errors(ref, pn.rereferenced(R @ turn, 5)), 0, atol=1e-5)   # another reference cancels
    assert np.allclose(pn.focal_errors([101.0, 98.0], [100.0, 100.0]), [1.0, 2.0])


def test_path_length_and_straightness_of_known_paths():
    t = np.linspace(0, 1, 61)[:, None]
    line = np.hstack([4 * t, 1 + 0 * t])
    assert abs(pn.path_length(line) - 4) < 1e-9 and pn.straightness(line) < 1e-9
    wavy = line + np.hstack([0 * t, 0.1 * np.sin(2 * np.pi * 3 * t)])
    assert abs(pn.straightness(wavy) - 0.1 / np.sqrt(2) / 4) < 2e-3          # rms of the sine over the extent
    assert np.allclose(pn.smoothed(line, 15), line)                           # a moving average keeps a line
    assert pn.path_length(pn.smoothed(wavy, 21)) < pn.path_length(wavy)


def test_extend_cycle_repeats_the_gait_and_its_advance():
    t = np.arange(50)
    pelvis = np.stack([0.05 * t, 0 * t, 0.9 + 0.02 * np.sin(2 * np.pi * t / 25)], 1)
    J = pelvis[:, None] + np.stack([np.sin(2 * np.pi * t / 25), np.cos(2 * np.pi * t / 25), 0 * t], 1)[:, None] * 0.3
    X = pn.extend_cycle(J, 90, pelvis)
    full = np.arange(90)
    truth = np.stack([0.05 * full, 0 * full, 0.9 + 0.02 * np.sin(2 * np.pi * full / 25)], 1)[:, None] + \
        np.stack([np.sin(2 * np.pi * full / 25), np.cos(2 * np.pi * full / 25), 0 * full], 1)[:, None] * 0.3
    assert X.shape == (90, 1, 3) and np.abs(X - truth).max() < 1e-9


@pytest.fixture(scope="module")
def panning_clip(tmp_path_factory, body):
    """The 40-frame panning clip at 640x360 (the truth beside it) and its scene."""
    shared("mocap", "joints", "amp_humanoid_walk_joints.npz")
    scene = pn.panning_scenes(body, FRAMES, W, H)["panning"]
    clip = pn.make_panning_clip(tmp_path_factory.mktemp("panning") / "clip.mp4", *scene, body)
    return clip, scene


@pytest.mark.slow
def test_panning_clip_follows_the_walker(panning_clip, body):
    from mosculp.body.fit import BodyFit
    from mosculp.body.model import KP
    clip, (truth, K, wfc) = panning_clip
    ct = np.load(clip.with_name("camera_truth.npz"))
    saved = BodyFit.load(clip.with_name("demo_truth.npz"))
    assert str(ct["kind"]) == "rotating" and int(ct["reference"]) == FRAMES // 2
    assert np.allclose(ct["rotation"][FRAMES // 2], np.eye(3)) and saved.camera.f == pytest.approx(ct["focal"][FRAMES // 2])
    assert 25 < pn.rotation_errors(ct["rotation"][:1], ct["rotation"][-1:])[0] < 40                 # it pans
    f = ct["focal"]
    assert 0.12 < (f.max() - f.min()) / f[FRAMES // 2] < 0.25                                        # and zooms
    pelvis = (saved.keypoints3d[:, KP["left_hip"]] + saved.keypoints3d[:, KP["right_hip"]]) / 2     # reference frame
    x = np.einsum("tij,tj->ti", ct["rotation"], pelvis)                                              # each frame's
    u = x[:, :2] / x[:, 2:] * f[:, None] + [W / 2, H / 2]
    assert np.abs(u[:, 0] - W / 2).max() < 0.08 * W and np.abs(u[:, 1] - H / 2).max() < 0.15 * H     # kept central
    world = pn.pelvis_of(saved, body)
    assert 1.8 < pn.path_length(pn.smoothed(world[:, :2], 15)) < 2.3 and pn.straightness(world[:, :2]) < 0.01
    masks = pn.person_masks(saved, K, wfc, body)
    assert 0.01 < masks.mean() < 0.05 and masks[:, :, W // 2 - 20: W // 2 + 20].any(axis=(1, 2)).all()


@pytest.mark.slow
def test_camera_recovered_from_the_background(panning_clip, body):
    """The estimator on the clip's pixels (person masks: the known body's) within 0.5 deg and 2%."""
    motion = pytest.importorskip("mosculp.camera.motion", reason="mosculp.camera (the camera-motion estimate) is not here yet")
    from mosculp.config import CameraConfig
    from mosculp.video import iter_frames
    clip, (truth, K, wfc) = panning_clip
    masks = pn.person_masks(truth, K, wfc, body)
    cm = motion.estimate_motion(list(iter_frames(clip)), list(masks), (W, H), truth.fps, CameraConfig())
    ct = np.load(clip.with_name("camera_truth.npz"))
    rot = pn.rotation_errors(cm.rotation, pn.rereferenced(ct["rotation"], cm.reference))
    foc = pn.focal_errors(cm.focal, ct["focal"])
    assert cm.kind == "rotating"
    assert rot.max() < 0.5, f"rotation error {rot.max():.3f} deg at frame {rot.argmax()}"
    assert foc.max() < 2.0, f"focal error {foc.max():.2f}% at frame {foc.argmax()}"


@pytest.fixture(scope="module")
def fitted(panning_clip, tmp_path_factory):
    """`mosculp track` and `mosculp fit` on the clip: the work folder."""
    clip, _ = panning_clip
    wd = tmp_path_factory.mktemp("panning_run")
    for cmd in (["track", str(clip), "-o", str(wd)], ["fit", str(wd)]):
        r = subprocess.run([sys.executable, "-m", "mosculp.cli", *cmd, "-q"], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr[-800:]
    return wd


@pytest.mark.slow
def test_track_stage_records_the_camera(panning_clip, fitted):
    """The track stage's camera.npz within 0.5 deg and 2% of the truth in every frame."""
    clip, _ = panning_clip
    if not (fitted / "camera.npz").exists():
        pytest.skip("the track stage writes no camera.npz yet")
    from mosculp.camera.motion import CameraMotion
    cm = CameraMotion.load(fitted / "camera.npz")
    ct = np.load(clip.with_name("camera_truth.npz"))
    rot = pn.rotation_errors(cm.rotation, pn.rereferenced(ct["rotation"], cm.reference))
    foc = pn.focal_errors(cm.focal, ct["focal"] * cm.image_size[0] / W)
    assert cm.kind == "rotating"
    assert rot.max() < 0.5, f"rotation error {rot.max():.3f} deg at frame {rot.argmax()}"
    assert foc.max() < 2.0, f"focal error {foc.max():.2f}% at frame {foc.argmax()}"


@pytest.mark.slow
def test_world_path_of_the_fit(panning_clip, fitted, body):
    """The fitted pelvis's world path (floor plane, 15-frame average) as long as the truth's
    (10%) and as straight (+0.02)."""
    from mosculp.body.fit import BodyFit
    clip, (truth, K, wfc) = panning_clip
    fit = BodyFit.load(fitted / "body.npz")
    if fit.camera_rotation is None:
        pytest.skip("body.npz has no camera_rotation: the fit is not in the world yet")
    P = pn.smoothed(pn.pelvis_of(fit, body)[:, :2], 15)
    G = pn.smoothed(pn.pelvis_of(truth, body)[:, :2], 15)
    ratio = pn.path_length(P) / pn.path_length(G)
    assert abs(ratio - 1) < 0.10, f"path length {pn.path_length(P):.2f} m, truth {pn.path_length(G):.2f} m"
    assert pn.straightness(P) < pn.straightness(G) + 0.02


@pytest.fixture(scope="module")
def travelling_run(tmp_path_factory, body):
    """The walk filmed by a camera on a dolly beside it (40 frames, 640x360), through `mosculp
    track` and `mosculp fit`: (work folder, clip, scene)."""
    shared("mocap", "joints", "amp_humanoid_walk_joints.npz")
    scene = pn.panning_scenes(body, FRAMES, W, H)["travelling"]
    clip = pn.make_panning_clip(tmp_path_factory.mktemp("travelling") / "clip.mp4", *scene, body)
    wd = tmp_path_factory.mktemp("travelling_run")
    for cmd in (["track", str(clip), "-o", str(wd)], ["fit", str(wd)]):
        r = subprocess.run([sys.executable, "-m", "mosculp.cli", *cmd, "-q"], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr[-800:]
    return wd, clip, scene


@pytest.mark.slow
def test_travelling_camera_puts_the_walk_in_the_world(travelling_run, body):
    """A camera that travels with the walker (2 m): named moving, a camera path from the resting
    feet, and the body's world path within 30% of the truth's and as straight (+0.02), where the
    rotation-only fit walked 0.9 m. (The bar is looser than the turning camera's 10%: at 640x360
    the fit's feet are noisy and the travel comes out 20-25% short, docs/experiments.md.)"""
    from mosculp.body.fit import BodyFit
    wd, clip, (truth, K, wfc) = travelling_run
    ct = np.load(clip.with_name("camera_truth.npz"))
    assert str(ct["kind"]) == "travelling"
    assert pn.path_length(ct["centre"][:, [0, 2]]) > 1.5                     # the camera went along
    fit = BodyFit.load(wd / "body.npz")
    cam = fit.stats["camera"]
    assert cam["kind"] == "moving" and fit.camera_centre is not None and cam["travel_steps"] > 10
    assert "kept" in cam["turns"] and cam["turns"]["corners"] > 50            # the background weighed the turn
    assert len(cam["turns"]["fit_seconds"]) == 2                              # both fits' time is the stage's
    assert fit.stats["seconds"] == pytest.approx(sum(cam["turns"]["fit_seconds"]))
    P = pn.smoothed(pn.pelvis_of(fit, body)[:, :2], 15)
    G = pn.smoothed(pn.pelvis_of(truth, body)[:, :2], 15)
    ratio = pn.path_length(P) / pn.path_length(G)
    assert abs(ratio - 1) < 0.30, f"path length {pn.path_length(P):.2f} m, truth {pn.path_length(G):.2f} m"
    assert pn.straightness(P) < pn.straightness(G) + 0.02
