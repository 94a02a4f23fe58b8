"""Ground-plane odometry (``mosculp.camera.travel``) on a textured floor seen by a camera that
travels and turns along known poses: the poses come back."""
from __future__ import annotations

import numpy as np
import pytest

from mosculp.camera import travel
from mosculp.errors import MosculpError

W, H = 640, 360
K = np.array([[520.0, 0, W / 2], [0, 520.0, H / 2], [0, 0, 1]])
HEIGHT = 1.2                              # m: the camera over the floor
PITCH = np.radians(12.0)                  # looking down
TEX_M, TEX_PX = 24.0, 2400                # the floor texture: 24 m square, 1 cm a pixel


def _rot(axis: int, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def _poses(T: int, travel_m: float, yaw_deg: float):
    """Camera_t_from_world poses (frame 0's camera is the world): sliding along +x by ``travel_m``
    in all and turning about the up axis by up to ``yaw_deg``, at the same height and pitch."""
    R, t = [], []
    for k in range(T):
        s = k / (T - 1)
        Rk = _rot(1, np.radians(yaw_deg) * np.sin(np.pi * s))       # about the camera's (level) y axis
        Rw = _rot(0, PITCH)                                          # level camera -> pitched
        Rt = Rw @ Rk @ Rw.T                                          # the yaw turns about the world's up
        c = np.array([travel_m * s, 0.0, 0.0])                       # centre, in frame 0's camera
        R.append(Rt)
        t.append(-Rt @ c)
    return np.stack(R), np.stack(t)


def _floor() -> np.ndarray:
    """The floor in frame 0's camera: up is the level camera's -y, pitched with it."""
    n = _rot(0, PITCH) @ np.array([0.0, -1.0, 0.0])
    return np.concatenate([n, [HEIGHT]])


def _render(R: np.ndarray, t: np.ndarray, floor: np.ndarray, seed: int = 0):
    """(T, H, W) uint8 frames of a textured floor (blurred noise) and (T, H, W) bool floor regions."""
    import cv2
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (TEX_PX, TEX_PX)).astype(np.float32), (0, 0), 2.0)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    n = floor[:3]
    e1 = np.array([1.0, 0, 0]) - n[0] * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    o = -floor[3] * n - TEX_M / 2 * (e1 + e2)                       # the texture's corner on the floor
    k = TEX_M / TEX_PX
    frames, regions = [], []
    for Rk, tk in zip(R, t):
        A = K @ np.stack([Rk @ e1 * k, Rk @ e2 * k, Rk @ o + tk], 1)  # texture px -> image px
        S = np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1.0]])      # continuous -> pixel-index
        Hm = S @ A @ np.linalg.inv(S)
        frames.append(cv2.warpPerspective(tex, Hm, (W, H), flags=cv2.INTER_LINEAR))
        reg = cv2.warpPerspective(np.full_like(tex, 255), Hm, (W, H), flags=cv2.INTER_NEAREST) > 0
        reg[: int(H * 0.35)] = False                                  # far floor: too foreshortened
        regions.append(cv2.erode(reg.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool))
    return np.stack(frames), np.stack(regions)


def _angle_deg(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    c = (np.trace(np.transpose(A, (0, 2, 1)) @ B, axis1=1, axis2=2) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def test_intersect_and_project_are_inverse():
    floor = _floor()
    R, t = _poses(5, 1.0, 3.0)
    xy = np.array([[100.0, 300.0], [320.0, 250.0], [600.0, 340.0]])
    X = travel.intersect_floor(xy, K, R[3], t[3], floor)
    assert np.allclose(X @ floor[:3] + floor[3], 0, atol=1e-9)
    assert np.allclose(travel.project(X, K, R[3], t[3]), xy, atol=1e-9)
    assert np.isnan(travel.intersect_floor(np.array([[320.0, 10.0]]), K, R[0], t[0], floor)).all()  # sky


@pytest.mark.parametrize("yaw", [0.0, 6.0])
def test_travel_recovered_on_a_textured_floor(yaw):
    T, dist = 30, 2.0
    floor = _floor()
    R, t = _poses(T, dist, yaw)
    frames, regions = _render(R, t, floor)
    tracks = travel.track_floor(frames, regions, max_corners=300)
    R0, t0, inl, lost = travel.chain_poses(tracks, K, floor)
    assert not lost.any()
    tilted = np.concatenate([_rot(2, np.radians(2.0)) @ floor[:3], floor[3:]])   # start from a floor 2 degrees off
    Rr, tr, fl, res, lens = travel.refine_poses(tracks, K, R0, t0, tilted, inl)
    C, Ct = travel.camera_centres(Rr, tr), travel.camera_centres(R, t)
    err = np.linalg.norm(C - Ct, axis=1)
    assert err.max() < 0.03 * dist                                    # within 3% of the travel
    assert abs(np.linalg.norm(C[-1] - C[0]) - dist) < 0.02 * dist
    assert _angle_deg(Rr, R).max() < 0.5
    assert np.degrees(np.arccos(np.clip(fl[:3] @ floor[:3], -1, 1))) < 0.5   # the 2-degree tilt undone
    assert np.nanmedian(res) < 1.0                                    # KLT on a resampled, foreshortened texture


def test_static_camera_gives_no_travel():
    floor = _floor()
    R, t = _poses(15, 0.0, 0.0)
    frames, regions = _render(R, t, floor, seed=1)
    tracks = travel.track_floor(frames, regions, max_corners=200)
    R0, t0, inl, _ = travel.chain_poses(tracks, K, floor)
    Rr, tr, _, _, _ = travel.refine_poses(tracks, K, R0, t0, floor, inl)
    assert np.linalg.norm(travel.camera_centres(Rr, tr), axis=1).max() < 0.01
    assert _angle_deg(Rr, R).max() < 0.1


def test_in_reference_and_feet_scale():
    floor = _floor()
    R, t = _poses(6, 1.5, 4.0)
    R2, t2 = travel.in_reference(R, t, 3)
    assert np.allclose(R2[3], np.eye(3)) and np.allclose(t2[3], 0)
    X = np.array([[0.3, 0.2, 5.0]])                                  # a world point, frame 0's camera
    x_ref = X @ R[3].T + t[3]
    assert np.allclose(x_ref @ R2[1].T + t2[1], X @ R[1].T + t[1])
    f3 = travel.floor_in_reference(floor, R, t, 3)
    assert np.allclose(x_ref @ f3[:3] + f3[3], X @ floor[:3] + floor[3])
    # feet resting on the floor, seen from a camera whose odometry is at half scale
    feet = np.stack([travel.intersect_floor(np.array([[300.0, 330.0]]), K, R[k], t[k], floor) @ R[k].T + t[k]
                     for k in range(6)])                             # (T, 1, 3) in each camera
    assert travel.feet_scale(feet, np.zeros(1), R, t / 2, np.concatenate([floor[:3], [floor[3] / 2]])) == pytest.approx(2.0)


def test_track_floor_rejects_mismatched_regions():
    with pytest.raises(MosculpError, match="region"):
        travel.track_floor([np.zeros((10, 12), np.uint8)], [np.zeros((12, 10), bool)])


def test_lens_distortion_round_trip():
    Ks = travel.scaled_focal(K[None], 1.1)[0]
    assert Ks[0, 0] == pytest.approx(572.0) and Ks[0, 2] == pytest.approx(W / 2)
    xy = np.array([[10.0, 20.0], [320.0, 180.0], [630.0, 350.0]])
    k1 = -0.08
    u = (xy - Ks[:2, 2]) / Ks[0, 0]
    seen = u * (1 + k1 * (u ** 2).sum(1, keepdims=True)) * Ks[0, 0] + Ks[:2, 2]   # through the lens
    assert np.allclose(travel.undistort_px(seen, Ks, k1), xy, atol=1e-3)
    assert np.array_equal(travel.undistort_px(xy, Ks, 0.0), xy)
