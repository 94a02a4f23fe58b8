"""The camera's up from the scene's straight lines (mosculp.camera.lines; issue 21: the floor's roll
"near zero unless the evidence says otherwise")."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mosculp.body.fit import Camera
from mosculp.body.floor import fit_floor, floor_angles, normal_of_angles
from mosculp.camera.lines import SceneLines, detect_segments, person_boxes, scene_lines, support
from mosculp.testing.acrobatics import camera_pose, floor_of

W, H = 1280, 720


def room_edges(yaw_deg: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """The straight edges (world m, z up) of a room 6 x 8 x 2.8 m turned ``yaw_deg`` about the
    vertical: its floor's and ceiling's outline, the walls' corners, a door, a window, and floor
    boards every 0.4 m."""
    e = []
    x0, x1, y0, y1, top = -3.0, 3.0, -1.0, 7.0, 2.8
    for z in (0.0, top):
        e += [((x0, y1, z), (x1, y1, z)), ((x0, y0, z), (x0, y1, z)), ((x1, y0, z), (x1, y1, z))]
    e += [((x, y1, 0.0), (x, y1, top)) for x in (x0, x1)]
    e += [((-0.9, y1, 0.0), (-0.9, y1, 2.0)), ((-0.1, y1, 0.0), (-0.1, y1, 2.0)), ((-0.9, y1, 2.0), (-0.1, y1, 2.0))]
    e += [((1.0, y1, 1.0), (2.2, y1, 1.0)), ((1.0, y1, 2.0), (2.2, y1, 2.0)), ((1.0, y1, 1.0), (1.0, y1, 2.0)),
          ((2.2, y1, 1.0), (2.2, y1, 2.0))]
    e += [((x, y0, 0.0), (x, y1, 0.0)) for x in np.arange(-2.8, 2.81, 0.4)]
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return [(Rz @ np.array(a), Rz @ np.array(b)) for a, b in e]


def draw_room(pitch: float, roll: float, yaw: float = 15.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A grey image of :func:`room_edges` seen from 1.6 m up -> (image (H, W) uint8, K, true floor)."""
    import cv2
    wfc = camera_pose(np.array([0.0, -0.5, 1.6]), pitch, roll)
    K = Camera.default(W, H).K
    R, t = wfc[:3, :3], wfc[:3, 3]
    img = np.full((H, W), 120, np.uint8)
    for a, b in room_edges(yaw):
        P = (np.linspace(a, b, 200) - t) @ R                    # camera frame
        for p, q in zip(P[:-1], P[1:]):
            if p[2] > 0.2 and q[2] > 0.2:
                u, v = (K @ p)[:2] / p[2], (K @ q)[:2] / q[2]
                if np.all(np.abs(np.r_[u, v]) < 1e5):
                    cv2.line(img, tuple(np.round(u * 16).astype(int)), tuple(np.round(v * 16).astype(int)), 230, 2,
                             cv2.LINE_AA, shift=4)
    return img, K, floor_of(wfc)


@pytest.mark.parametrize("pitch,roll", [(18.0, 12.0), (5.0, -3.0), (35.0, 0.0)])
def test_a_rooms_lines_give_the_cameras_roll_and_pitch(pitch, roll):
    """Looking down 35 deg the view holds the floor boards alone: one family of parallel lines only
    says the up is at right angles to them, so the true up is as well supported as the best and a
    roll 5 deg off costs little; the other views hold walls too and give both angles."""
    img, K, true = draw_room(pitch, roll)
    lines = SceneLines(detect_segments(img, np.ones(img.shape, bool)), K, math.hypot(W, H))
    best = lines.summary()
    r0, p0 = floor_angles(true)                        # (the camera's roll is the floor's, the other way)
    assert best["segments"] >= 15 and lines.strength > 0.5
    c_true, c_off = lines.cost(np.stack([true[:3], normal_of_angles(r0 + 5.0, p0)]))
    assert c_true < 0.3                                # within 5 % of the best support
    if pitch < 30:
        assert best["roll_deg"] == pytest.approx(r0, abs=0.5) and best["pitch_deg"] == pytest.approx(p0, abs=0.5)
        assert c_off > 2.0


def test_a_plain_wall_says_nothing():
    img = np.full((H, W), 128, np.uint8)
    lines = scene_lines(img[None].repeat(3, 0)[..., None].repeat(3, -1), np.zeros((3, H, W), bool), Camera.default(W, H).K)
    assert len(lines.segments) == 0 and lines.strength == 0.0
    assert np.all(lines.cost(normal_of_angles(np.array([0.0, 20.0]), np.array([0.0, 10.0]))) == 0.0)
    assert lines.summary()["roll_deg"] is None


def test_segments_on_the_person_are_left_out():
    img, K, _ = draw_room(18.0, 12.0)
    keypoints = np.full((1, 33, 2), np.nan)
    keypoints[0, :2] = [[500, 200], [700, 600]]
    box = person_boxes(keypoints, (W, H))
    assert box[0, 400, 600] and not box[0, 100, 100]
    S = detect_segments(img, ~box[0])
    s = np.linspace(0, 1, 7)[:, None]
    pts = (S[:, None, :2] * (1 - s) + S[:, None, 2:] * s).round().astype(int)
    assert len(S) > 0 and not box[0][pts[..., 1].clip(0, H - 1), pts[..., 0].clip(0, W - 1)].any()


def test_the_support_is_greatest_at_the_true_up():
    img, K, true = draw_room(18.0, 12.0)
    S = detect_segments(img, np.ones(img.shape, bool))
    r0, p0 = floor_angles(true)
    r, p = np.meshgrid(r0 + np.arange(-20.0, 21.0, 2.0), p0 + np.arange(-18.0, 19.0, 2.0), indexing="ij")
    s = support(S, K, normal_of_angles(r.ravel(), p.ravel()))
    k = int(np.argmax(s))
    assert (r.ravel()[k], p.ravel()[k]) == pytest.approx((r0, p0))
    assert support(S, K, true[None, :3])[0] == pytest.approx(s[k])


def test_the_floor_of_a_standing_person_under_a_rolled_camera_follows_the_lines():
    """Two feet on the floor hardly show the roll; the roll prior pulls it towards level. The
    room's lines give it."""
    pitch, roll = 18.0, 12.0
    img, K, true = draw_room(pitch, roll)
    lines = SceneLines(detect_segments(img, np.ones(img.shape, bool)), K, math.hypot(W, H))
    rng = np.random.default_rng(0)
    T = 60
    Xw = np.zeros((T, 23, 3))
    from test_floor import template
    Xw[:] = template("stand") + [0.2, 3.0, 0.0]
    Xw += rng.normal(0, 0.01, Xw.shape)
    wfc = camera_pose(np.array([0.0, -0.5, 1.6]), pitch, roll)
    X = (Xw - wfc[:3, 3]) @ wfc[:3, :3]
    alone, _, _ = fit_floor(X, 30.0)
    seen, _, _ = fit_floor(X, 30.0, lines=lines)
    err = [math.degrees(math.acos(np.clip(f[:3] @ true[:3], -1, 1))) for f in (alone, seen)]
    print(f"floor: body alone {floor_angles(alone)} ({err[0]:.1f} deg off), with the lines {floor_angles(seen)} "
          f"({err[1]:.1f} deg off); true {floor_angles(true)}")
    assert err[1] < 1.0 and err[1] < err[0]
