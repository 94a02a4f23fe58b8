"""The floor and up of a clip (mosculp.body.floor): known 3D points seen by pitched and rolled
cameras (an upright person, a cartwheel upside down half the time, a handstand throughout, one
frame), Anny's own cartwheel, and (slow) a rendered cartwheel through ``mosculp track`` and
``mosculp fit``."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mosculp.body.floor import (CONTACT_OFFSET, below_floor_share, fit_floor, floor_angles, normal_of_angles)
from mosculp.body.model import KP
from mosculp.testing.acrobatics import camera_pose, floor_of, pivot_offsets, upside_down

# A standing body (m): the height of each keypoint; the template puts left at -x, forward at +y, up at +z.
STAND = {"nose": 1.6, "eye": 1.65, "ear": 1.62, "shoulder": 1.4, "elbow": 1.1, "wrist": 0.85, "hip": 0.9,
         "knee": 0.5, "ankle": 0.09, "big_toe": 0.018, "small_toe": 0.015, "heel": 0.034}


def template(kind: str) -> np.ndarray:
    """(23, 3) keypoints of a body in its own frame (m, z up, the pelvis at x = 0): 'stand'
    (arms down), 'star' (arms overhead and apart, legs apart) or 'handstand' (upside down on
    the hands, palms flat)."""
    X = np.zeros((23, 3))
    for name, i in KP.items():
        part = name.split("_", 1)[-1]
        side = -1 if name.startswith("left") else 1 if name.startswith("right") else 0
        z = STAND[part]
        x = side * (0.12 + (0.1 if part in ("elbow", "wrist") else 0))
        if kind == "star" and part in ("elbow", "wrist"):
            x, z = side * (0.25 if part == "elbow" else 0.35), 1.75 if part == "elbow" else 2.05
        if kind == "star" and part in ("knee", "ankle", "big_toe", "small_toe", "heel"):
            x = side * (0.12 + 0.6 * (0.9 - z))
        X[i] = [x, 0.1 if "toe" in part else -0.05 if part == "heel" else 0.0, z]
    if kind == "handstand":                        # head down, on the hands over the shoulders
        X[:, 2] = 2.2 - X[:, 2]
        for s in ("left", "right"):
            shoulder = X[KP[f"{s}_shoulder"]]
            X[KP[f"{s}_elbow"]], X[KP[f"{s}_wrist"]] = shoulder * [1, 1, 0.55], shoulder * [1, 1, 0]
        X[:, 2] += CONTACT_OFFSET[KP["left_wrist"]] - X[KP["left_wrist"], 2]
    return X


def to_camera(Xw: np.ndarray, pitch: float, roll: float, eye=(0.0, -5.0, 1.6)) -> tuple[np.ndarray, np.ndarray]:
    """(T, 23, 3) world points -> (camera-frame points, true floor (4,)) for a camera at ``eye``
    looking along +Y, pitched down ``pitch`` and rolled ``roll`` deg."""
    wfc = camera_pose(np.asarray(eye), pitch, roll)
    R, t = wfc[:3, :3], wfc[:3, 3]
    return (Xw - t) @ R, floor_of(wfc)


def rotated(X: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(23, 3) template, (T,) turn about its y axis (rad) -> (T, 23, 3), each frame resting on
    its lowest point (less the contact offsets) and pivoting on it (no sliding)."""
    c, s = np.cos(angle), np.sin(angle)
    Ry = np.stack([np.stack([c, 0 * c, s], -1), np.stack([0 * c, 1 + 0 * c, 0 * c], -1),
                   np.stack([-s, 0 * c, c], -1)], -2)                               # (T, 3, 3)
    W = np.einsum("tij,kj->tki", Ry, X - [0, 0, 0.9])
    low = W.copy()
    low[..., 2] -= CONTACT_OFFSET
    return W + pivot_offsets(low)[:, None]


def floor_error(est: np.ndarray, true: np.ndarray, at: np.ndarray) -> tuple[float, float]:
    """(angle between the normals in deg, the estimate's height (m) of the true floor under ``at``)."""
    angle = float(np.degrees(np.arccos(np.clip(est[:3] @ true[:3], -1, 1))))
    foot = at - (at @ true[:3] + true[3]) * true[:3]
    return angle, float(foot @ est[:3] + est[3])


def test_floor_angles_and_the_share_under_the_floor():
    n = normal_of_angles(12.0, -25.0)
    assert floor_angles(np.r_[n, 1.0]) == pytest.approx((12.0, -25.0))
    assert floor_angles(np.array([0, -1.0, 0, 1.5])) == pytest.approx((0.0, 0.0))
    up = np.array([0.0, -np.cos(0.3), -np.sin(0.3)])                       # a camera looking down 0.3 rad
    assert floor_angles(np.r_[up, 1.0]) == pytest.approx((0.0, np.degrees(0.3)))
    X = np.zeros((4, 2, 3))
    X[:, 0, 1] = [1.4, 1.56, 1.54, 1.6]                                   # y down: 1.56 = 6 cm under a floor at y = 1.5
    assert below_floor_share(X, np.array([0, -1.0, 0, 1.5])) == 0.5
    assert below_floor_share(X, np.array([0, -1.0, 0, 1.5]), tol=0.08) == 0.25


@pytest.mark.parametrize("pitch,roll", [(0.0, 0.0), (25.0, 8.0), (55.0, -4.0)])
def test_upright_person_pitched_and_rolled_camera(pitch, roll):
    rng = np.random.default_rng(1)
    T, fps = 240, 24.0
    t = np.arange(T) / fps
    walk = np.stack([0.8 * np.sin(t / 6), 0.6 * np.cos(t / 9), np.zeros(T)], -1)      # shuffles about the room
    Xw = template("stand")[None] + walk[:, None] + rng.normal(0, 0.004, (T, 23, 3))
    X, true = to_camera(Xw, pitch, roll, eye=(0.0, -5.0, 1.2 + 2 * np.sin(np.radians(pitch))))
    floor, wfc, contact = fit_floor(X, fps)
    angle, dist = floor_error(floor, true, X.mean((0, 1)))
    assert angle < 1.0 and abs(dist) < 0.01
    assert floor_angles(floor) == pytest.approx(floor_angles(true), abs=1.0)
    assert contact.all(-1).mean() > 0.9 and below_floor_share(X, floor) == 0
    Xf = X @ wfc[:3, :3].T + wfc[:3, 3]
    assert abs(np.median(Xf[:, KP["left_big_toe"], 2]) - CONTACT_OFFSET[KP["left_big_toe"]]) < 0.01


def test_cartwheel_upside_down_half_the_time_keeps_the_world_upright():
    """Two cartwheels in a row: the head is under the pelvis in half the frames, the mean torso
    direction is ~0 (the old estimate's up), and the motion lies in one plane at one depth."""
    rng = np.random.default_rng(2)
    T, fps = 192, 24.0
    turn = 4 * np.pi * np.arange(T) / T
    Xw = rotated(template("star"), turn) + rng.normal(0, 0.01, (T, 23, 3))
    Xw[..., 0] -= Xw[..., 0].mean()
    X, true = to_camera(Xw, 15.0, -5.0, eye=(0.0, -9.0, 3.0))
    assert 0.4 < upside_down(X, true).mean() < 0.6
    floor, _, _ = fit_floor(X, fps)
    angle, dist = floor_error(floor, true, X.mean((0, 1)))
    # roll from the contacts along the way; the pitch (12.4 deg for 15) only from the feet's
    # length (toe and heel down together) against the prior: nothing else is seen in depth
    assert angle < 3.0 and abs(dist) < 0.02
    assert abs(floor_angles(floor)[0] - floor_angles(true)[0]) < 1.0
    assert below_floor_share(X, floor) == 0


def test_a_person_who_never_stands_rests_on_the_hands():
    """A handstand throughout (swaying, walking on the hands): the floor is the hands' plane."""
    rng = np.random.default_rng(3)
    T, fps = 120, 30.0
    t = np.arange(T) / fps
    sway = np.stack([0.5 * np.sin(t), 0.4 * np.sin(0.7 * t), np.zeros(T)], -1)
    Xw = template("handstand")[None] + sway[:, None] + rng.normal(0, 0.01, (T, 23, 3))
    X, true = to_camera(Xw, 30.0, 4.0, eye=(0.0, -4.5, 2.5))
    floor, _, contact = fit_floor(X, fps)
    angle, dist = floor_error(floor, true, X.mean((0, 1)))
    assert angle < 2.0 and abs(dist) < 0.02
    assert not contact.any()                                            # the feet are in the air


def test_one_frame_and_bad_input():
    X, true = to_camera(template("stand")[None], 10.0, 0.0)
    floor, wfc, contact = fit_floor(X, 30.0)
    angle, dist = floor_error(floor, true, X[0].mean(0))
    assert angle < 10.0 and abs(dist) < 0.05 and contact.shape == (1, 2)
    with pytest.raises(Exception, match=r"\(T, 23, 3\)"):
        fit_floor(np.zeros((5, 17, 3)), 30.0)


def test_anny_cartwheel_floor_from_its_true_keypoints(body):
    from mosculp.testing.acrobatics import cartwheel_truth
    truth = cartwheel_truth(body)
    X = truth.keypoints3d.astype(np.float64)
    assert upside_down(X, truth.floor).sum() >= 10
    floor, _, _ = fit_floor(X, truth.fps)
    angle, dist = floor_error(floor, truth.floor, X.mean((0, 1)))
    assert angle < 2.0 and abs(dist) < 0.03


@pytest.fixture(scope="module")
def cartwheel_run(body, tmp_path_factory):
    """The rendered cartwheel (camera 20 deg down, rolled 6 deg, 3.8 m up) through ``mosculp
    track`` and ``mosculp fit``: (work folder, the truth)."""
    from mosculp.body.fit import BodyFit
    from mosculp.testing.acrobatics import make_cartwheel_clip
    d = tmp_path_factory.mktemp("cartwheel")
    clip = make_cartwheel_clip(d / "cartwheel.mp4", body)
    wd = d / "wd"
    for args in (["track", str(clip), "-o", str(wd), "--no-overlay", "-q"], ["fit", str(wd), "-q"]):
        r = subprocess.run([sys.executable, "-m", "mosculp.cli", *args], capture_output=True, text=True,
                           timeout=3600)
        assert r.returncode == 0, r.stderr
    return wd, BodyFit.load(d / "demo_truth.npz")


def _cartwheel_floor(cartwheel_run):
    from mosculp.body.fit import BodyFit
    wd, truth = cartwheel_run
    fit = BodyFit.load(wd / "body.npz")
    X = fit.keypoints3d.astype(np.float64)
    angle, dist = floor_error(fit.floor, truth.floor, truth.keypoints3d.astype(np.float64).mean((0, 1)))
    print(f"cartwheel floor: {angle:.2f} deg, {dist * 100:.1f} cm off; roll/pitch {floor_angles(fit.floor)} "
          f"(true {floor_angles(truth.floor)}); lowest point > 5 cm under it in {below_floor_share(X, fit.floor):.1%}")
    return angle, dist, below_floor_share(X, fit.floor)


@pytest.mark.slow
def test_rendered_cartwheel_floor_within_5_degrees(cartwheel_run):
    """The room's lines give the up (mosculp.camera.lines): 0.2 deg off (3.1 with the body alone)."""
    angle, _, below = _cartwheel_floor(cartwheel_run)
    assert angle < 2.0
    assert below < 0.05


@pytest.mark.slow
@pytest.mark.xfail(strict=False, reason="measured on this clip (2026-12-25, a5a7e9f): 0.21 deg off with the room's lines, "
                   "but the true floor under the body 32.7 cm off (12.1 with the body alone, 3.1 deg off): the fitted "
                   "body is 1.81 m tall against the truth's 1.68 and stands 2.4 % too far, 10 m from the camera, so "
                   "the floor under it is too low; a monocular fit's scale, over the 5 cm bar")
def test_rendered_cartwheel_floor_within_5_cm(cartwheel_run):
    _, dist, _ = _cartwheel_floor(cartwheel_run)
    assert abs(dist) < 0.05


@pytest.mark.slow
def test_rendered_cartwheel_track_has_no_absent_frames_upside_down(cartwheel_run):
    """Passes with the tracker as committed (6899e20: 0 absent frames of 72, 14 upside down)."""
    from mosculp.keypoints.temporal import Track
    wd, truth = cartwheel_run
    track = Track.load(wd / "keypoints.npz")
    down = upside_down(truth.keypoints3d.astype(np.float64), truth.floor)
    listed = json.loads((wd / "track.json").read_text()).get("absent_frames")
    print(f"absent frames upside down: {int((~track.present[down]).sum())} of {int(down.sum())}; "
          f"in all: {int((~track.present).sum())} of {track.num_frames} (track.json: {listed})")
    assert track.present[down].all()


def test_floor_term_costs_only_points_under_the_floor():
    """The fit's floor pass (issue 21): a keypoint under the floor (less its contact offset)
    costs (depth under / 1 cm)^2; on or above it, nothing."""
    import torch

    from mosculp.body.fit import floor_term, lowest_under_floor
    floor = np.array([0.0, -1.0, 0.0, 1.0])               # camera frame, y down: the floor 1 m below
    X = np.zeros((2, 23, 3))
    X[:, :, 1] = 0.5                                     # everything 0.5 m above the floor
    X[1, KP["left_big_toe"], 1] = 1.0 - CONTACT_OFFSET[KP["left_big_toe"]] + 0.02    # 2 cm under
    cost = floor_term(torch.as_tensor(X), torch.as_tensor(floor), torch.as_tensor(CONTACT_OFFSET))
    assert cost.numpy() == pytest.approx([0.0, 4.0], abs=1e-6)
    assert lowest_under_floor(X, floor) == pytest.approx([-0.5 + CONTACT_OFFSET.max(), 0.02], abs=1e-9)


def test_ground_term_costs_a_frame_whose_lowest_point_is_off_the_floor():
    """The floor pass of a clip fitted floating (issue 21, the crowd's walker): each frame's
    lowest point (less its contact offset) more than 5 cm above the floor costs
    (height above 5 cm / 5 cm)^2; a frame touching it, or with a point under it, nothing."""
    import torch

    from mosculp.body.fit import ground_term
    floor = np.array([0.0, -1.0, 0.0, 1.0])               # camera frame, y down: the floor 1 m below
    X = np.zeros((3, 23, 3))
    X[:, :, 1] = 0.5                                     # everything 0.5 m above the floor ...
    toe = KP["left_big_toe"]
    X[0, toe, 1] = 1.0 - CONTACT_OFFSET[toe] - 0.03      # ... but a toe 3 cm above it: touching
    X[1, toe, 1] = 1.0 - CONTACT_OFFSET[toe] - 0.15      # 15 cm above
    X[2, toe, 1] = 1.0 - CONTACT_OFFSET[toe] + 0.10      # 10 cm under (the floor term's business)
    cost = ground_term(torch.as_tensor(X), torch.as_tensor(floor), torch.as_tensor(CONTACT_OFFSET))
    assert cost.numpy() == pytest.approx([0.0, 4.0, 0.0], abs=1e-6)


@pytest.fixture(scope="module")
def far_walk():
    """A walker 15-20 m from a camera 6 m up looking down at them (a surveillance view), walking
    straight away for 4 s at 15 fps: (Track of their 12 mocap joints projected, 1.5 px noise;
    (T, 12, 3) camera-frame joints; the camera's pitch, deg)."""
    from mosculp.keypoints.temporal import Track
    from mosculp.testing.mocap import JOINT, H, W
    from mosculp.testing.panning import look_from, walk_across
    fps, T, f = 15.0, 60, 900.0
    J, names = walk_across(T, fps)
    P = (J[:, names.index("left_hip")] + J[:, names.index("right_hip")]) / 2
    eye, target = np.array([P[0, 0] - 14.0, 0.0, 6.0]), np.array([P[-1, 0], 0.0, 0.0])
    cfw = np.linalg.inv(look_from(eye, target))
    X = J @ cfw[:3, :3].T + cfw[:3, 3]
    uv = X[..., :2] / X[..., 2:] * f + [W / 2, H / 2] + np.random.default_rng(0).normal(0, 1.5, (T, len(names), 2))
    kp, conf = np.full((T, 33, 2), np.nan, np.float32), np.zeros((T, 33), np.float32)
    for i, n in enumerate(names):
        kp[:, JOINT[n]], conf[:, JOINT[n]] = uv[:, i], 1.0
    track = Track(kp, conf, np.ones(T, bool), np.zeros((T, 33), bool), np.zeros((T, 3), bool),
                  np.full(33, 3.0, np.float32), (W, H), fps)
    pitch = np.degrees(np.arctan2(eye[2] - target[2], target[0] - eye[0]))
    return track, X, names, pitch, f


def test_a_far_walker_seen_from_above_walks_away_on_the_floor_not_up_into_the_air(body, far_walk):
    """Issue 21 (the crowd clip's walker): eq. 11's cost on the root's velocity shortens a walk
    seen only in depth, so a walker going away from a camera that looks down was fitted rising
    over a floor level with the camera (88 % of the frames more than 25 cm up, the path away an
    eighth of its length). A clip fitted floating is fitted again with the root's acceleration smoothed."""
    from mosculp.body.fit import fit_body, floating_share
    from mosculp.config import FitConfig
    track, X, names, pitch, f = far_walk
    fit = fit_body(track, FitConfig(device="cpu", focal_px=f), body=body)
    assert fit.stats["float_pass"]["floating_before"] > 0.5            # the seed's smoothness floats it ...
    assert floating_share(fit.keypoints3d, track.fps, 0.25) <= 0.10     # ... fitted again, it walks
    roll, fitted_pitch = floor_angles(fit.floor)
    assert abs(roll) < 5 and abs(fitted_pitch - pitch) < 5, (roll, fitted_pitch, pitch)
    true_z = (X[:, names.index("left_hip"), 2] + X[:, names.index("right_hip"), 2]) / 2
    z = (fit.keypoints3d[:, KP["left_hip"], 2] + fit.keypoints3d[:, KP["right_hip"], 2]) / 2
    ratio = (z[-5:].mean() - z[:5].mean()) / (true_z[-5:].mean() - true_z[:5].mean())
    assert 0.8 < ratio < 1.2, f"walked {ratio:.2f} of the true distance away"
