"""The camera's motion from the background (issue 25, points 1 and 4).

Frames are made by warping a generated texture with known rotations and focals
(``H = K_t R_t K_ref^-1``): a pan with a zoom is recovered per frame; a static camera, a
travelling one (two depth planes: parallax), a plain wall, a cut and a person filling the
frame are each named, with the static fallback where the motion cannot be had.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mosculp.camera.adjust import decompose
from mosculp.camera.motion import CameraMotion, estimate_motion
from mosculp.config import CameraConfig
from mosculp.errors import MosculpError

# pixel index <-> continuous px (pixel (i, j) covers [i, i+1) x [j, j+1))
IDX = np.array([[1, 0, -0.5], [0, 1, -0.5], [0, 0, 1.0]])


def texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    """A photo-like grey texture: noise blurred at 1.5 to 40 px, summed. (h, w) uint8."""
    import cv2
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for s, a in ((1.5, 1.0), (4, 1.0), (12, 0.8), (40, 0.6)):
        n = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), s)
        img += a * n / n.std()
    return np.clip(128 + 45 * (img - img.mean()) / img.std(), 0, 255).astype(np.uint8)


def K(f: float, w: int, h: int) -> np.ndarray:
    return np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])


def warp(world: np.ndarray, f_world: float, R: np.ndarray, f: float, size: tuple[int, int]) -> np.ndarray:
    """The frame of a camera turned by ``R`` (camera_from_reference) with focal ``f`` px, of a planar world
    seen by the reference camera (focal ``f_world``, centred on ``world``)."""
    import cv2
    H = K(f, *size) @ R @ np.linalg.inv(K(f_world, world.shape[1], world.shape[0]))
    return cv2.warpPerspective(world, IDX @ H @ np.linalg.inv(IDX), size, flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT)


def pan(T: int, yaw: float, zoom: float, f_ref: float, tilt: float = 3.0, roll: float = 1.0):
    """A pan of ``yaw`` degrees centred on the reference with a tilt and roll wobble and a zoom from
    ``f_ref`` to ``zoom x f_ref`` px: (R (T, 3, 3) camera_from_reference, f (T,))."""
    t = np.arange(T)
    eul = np.column_stack([np.linspace(-yaw / 2, yaw / 2, T), tilt * np.sin(2 * np.pi * t / T),
                           roll * np.cos(2 * np.pi * t / T)])
    R = Rotation.from_euler("YXZ", eul, degrees=True).as_matrix().transpose(0, 2, 1)
    return R, f_ref * np.linspace(1.0, zoom, T)


def pan_frames(R, f, size, seed=0, f_world=None):
    world = texture(1000, 2000, seed)
    scale = size[0] / 640
    if scale != 1:
        import cv2
        world = cv2.resize(world, (int(2000 * scale), int(1000 * scale)), interpolation=cv2.INTER_CUBIC)
    return [warp(world, f_world or f[len(f) // 2], R[t], f[t], size) for t in range(len(f))]


def angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """(T,) angle of ``Ra[t] Rb[t]^T``, degrees."""
    return np.degrees(Rotation.from_matrix(Ra @ np.transpose(Rb, (0, 2, 1))).magnitude())


CFG = CameraConfig()


def test_decompose_inverts_a_turn_and_zoom():
    R = Rotation.from_euler("YXZ", [20, -5, 2], degrees=True).as_matrix()
    H = K(900, 640, 360) @ R @ np.linalg.inv(K(700, 640, 360))
    R2, f2 = decompose(H * 3.7, 700.0, (320.0, 180.0))
    assert f2 == pytest.approx(900, rel=1e-9)
    assert angle_deg(R2[None], R[None])[0] < 1e-6


def test_a_pan_with_a_zoom_is_recovered_per_frame():
    """45 degrees of pan, a 3 degree tilt, a 20% zoom, at 1280x720 (analysed at 640x360): every frame's
    rotation within 0.5 degrees and focal within 2% of the truth; the reference is the middle of the pan."""
    size = (1280, 720)
    R, f = pan(60, 45.0, 1.2, 1200.0)
    cam = estimate_motion(pan_frames(R, f, size), None, size, 30.0, CFG)
    assert cam.kind == "rotating" and cam.notes == ()
    assert abs(cam.reference - 29.5) <= 3
    truth = R @ R[cam.reference].T
    err_rot, err_f = angle_deg(cam.rotation, truth), np.abs(cam.focal / f - 1)
    print(f"pan 45 deg + zoom 20%: rotation error max {err_rot.max():.3f} deg, focal error max "
          f"{100 * err_f.max():.2f}%, residual {np.nanmedian(cam.residual_px):.3f} px")
    assert err_rot.max() < 0.5 and err_f.max() < 0.02
    assert cam.angles_deg().max() == pytest.approx(angle_deg(truth, np.eye(3)[None]).max(), abs=0.5)
    # a reference point seen in frame 5 maps back onto itself
    x_ref = np.array([700.0, 300.0, 1.0])
    x5 = K(f[5], *size) @ truth[5] @ np.linalg.inv(K(f[cam.reference], *size)) @ x_ref
    pts = np.full((60, 1, 2), np.nan)
    pts[5, 0] = x5[:2] / x5[2]
    back = cam.to_reference(pts)
    assert np.linalg.norm(back[5, 0] - x_ref[:2]) < 3.0 and np.isnan(back[0]).all()


def test_a_small_turn_keeps_the_assumed_focal():
    """4 degrees of pan cannot tell the focal: the given one is kept (and said), the rotation still found."""
    size = (640, 360)
    R, f = pan(30, 4.0, 1.0, 600.0, tilt=0.5, roll=0.0)
    cam = estimate_motion(pan_frames(R, f, size, seed=3), None, size, 30.0, CFG, focal_px=600.0)
    assert cam.kind == "rotating" and any("too little to measure its focal" in n for n in cam.notes)
    assert np.abs(cam.focal / 600 - 1).max() < 0.02
    assert angle_deg(cam.rotation, R @ R[cam.reference].T).max() < 0.1


def test_a_static_camera_is_static():
    """The same view with sensor noise: static, identity rotations, the image diagonal as focal."""
    rng = np.random.default_rng(1)
    base = texture(360, 640, 5).astype(np.float32)
    frames = [np.clip(base + rng.normal(0, 1.5, base.shape), 0, 255).astype(np.uint8) for _ in range(30)]
    cam = estimate_motion(frames, None, (1280, 720), 30.0, CFG)
    assert cam.kind == "static" and cam.is_static and cam.notes == ()
    assert np.array_equal(cam.rotation, np.tile(np.eye(3), (30, 1, 1)))
    assert np.allclose(cam.focal, np.hypot(1280, 720)) and cam.principal == (640.0, 360.0)
    assert np.max(cam.residual_px) < 1.0 and np.nanmax(cam.shift_px) < 1.0


def test_a_travelling_camera_is_named_moving():
    """A camera sliding sideways past a far wall (10 m) with a near band across its middle (2.5 m): the
    parallax leaves residuals no turning and zooming camera explains (the band is between two parts of
    the wall, so no roll shears one onto the other)."""
    import cv2
    f, size, T = 600.0, (640, 360), 40
    far, near = texture(360, 1000, 7), texture(360, 1200, 8)
    frames = []
    for t in range(T):
        c = 0.01 * t                                     # metres
        img = np.empty((360, 640), np.uint8)
        for tex, depth, rows in ((far, 10.0, np.r_[0:130, 230:360]), (near, 2.5, np.r_[130:230])):
            M = np.float32([[1, 0, 100 + f * c / depth], [0, 1, 0]])
            img[rows] = cv2.warpAffine(tex, M, size, flags=cv2.WARP_INVERSE_MAP | cv2.INTER_LINEAR)[rows]
        frames.append(img)
    cam = estimate_motion(frames, None, size, 30.0, CFG)
    assert cam.kind == "moving"
    assert cam.notes[0].startswith("camera moves: results approximate")
    assert np.nanmedian(cam.residual_px) > 0.3         # 0.06 px in the pan with a zoom


def test_a_plain_wall_has_too_few_features():
    rng = np.random.default_rng(2)
    wall = 120 + np.linspace(0, 25, 640)[None, :] + np.zeros((360, 1))
    frames = [np.clip(wall + rng.normal(0, 2.0, wall.shape), 0, 255).astype(np.uint8) for _ in range(20)]
    cam = estimate_motion(frames, None, (640, 360), 30.0, CFG)
    assert cam.is_static and len(cam.notes) == 1
    assert cam.notes[0].startswith("too few background features") and "camera assumed static" in cam.notes[0]


def test_a_cut_is_named_with_its_frame():
    size = (640, 360)
    R, f = pan(40, 8.0, 1.0, 600.0)
    a, b = pan_frames(R, f, size, seed=11), pan_frames(R, f, size, seed=12)
    cam = estimate_motion(a[:20] + b[20:], None, size, 30.0, CFG, start=100)
    assert cam.is_static and cam.notes == ("a cut at frame 120: camera motion not used, assumed static",)


def test_a_person_filling_the_frame_is_named():
    size = (640, 360)
    R, f = pan(20, 5.0, 1.0, 600.0)
    mask = np.zeros((360, 640), bool)
    mask[10:350, 15:625] = True
    cam = estimate_motion(pan_frames(R, f, size), [mask] * 20, size, 30.0, CFG)
    assert cam.is_static and len(cam.notes) == 1 and cam.notes[0].startswith("the person fills the frame")


def test_a_person_is_left_out_of_the_background():
    """A blob moving across a static view, masked: still static (its corners are not the background's)."""
    base = texture(360, 640, 4)
    blob = texture(120, 100, 9)
    frames, masks = [], []
    for t in range(20):
        img, m = base.copy(), np.zeros((360, 640), bool)
        x = 100 + 15 * t
        img[120:240, x:x + 100], m[120:240, x:x + 100] = blob, True
        frames.append(img), masks.append(m)
    cam = estimate_motion(frames, masks, (640, 360), 30.0, CFG)
    assert cam.is_static and cam.notes == () and np.max(cam.residual_px) < 0.5


def test_static_mode_and_the_file_round_trip(tmp_path):
    frames = [np.zeros((36, 64), np.uint8)] * 7
    cam = estimate_motion(frames, None, (64, 36), 30.0, CameraConfig(mode="static"), focal_px=50.0)
    assert cam.is_static and cam.num_frames == 7 and np.all(cam.focal == 50.0)
    moved = CameraMotion("rotating", Rotation.from_euler("y", np.linspace(-5, 5, 7)[:, None], degrees=True).as_matrix(),
                         np.linspace(50, 60, 7), (64, 36), (32.0, 18.0), 3, np.full(7, 0.1), np.zeros(7), ("a note",))
    moved.save(tmp_path / "camera.npz", key="abc")
    back = CameraMotion.load(tmp_path / "camera.npz")
    assert back.kind == "rotating" and back.notes == ("a note",) and back.reference == 3
    assert np.array_equal(back.rotation, moved.rotation) and np.array_equal(back.focal, moved.focal)
    assert back.summary(start=10)["reference_frame"] == 13
    assert np.allclose(back.homography(3), np.eye(3))
    assert back.background is None
    bg = (np.array([0, 1, 1]), np.array([4, 4, 5]), np.array([[1.0, 2], [3, 4], [5, 6]]))
    import dataclasses
    dataclasses.replace(moved, kind="moving", background=bg).save(tmp_path / "moving.npz")
    fr, tr, xy = CameraMotion.load(tmp_path / "moving.npz").background     # a travelling camera's corners
    assert np.array_equal(fr, bg[0]) and np.array_equal(tr, bg[1]) and np.allclose(xy, bg[2])
    with pytest.raises(MosculpError, match="camera kind 'panning'"):
        CameraMotion("panning", moved.rotation, moved.focal, (64, 36), (32.0, 18.0), 3, moved.residual_px,
                     moved.shift_px)


def _real_clip(name: str, frames: int):
    import itertools

    from mosculp.testing.data import SHARED_DATA
    from mosculp.video import iter_frames, probe_video
    path = SHARED_DATA / "clips" / name
    if not path.exists():
        pytest.skip(f"{path} absent (shared test data)")
    info = probe_video(path)
    return list(itertools.islice(iter_frames(path), frames)), (info.width, info.height)


def test_taiji_is_static():
    """taiji.mp4's phone drifts a few px (0.3 px a frame): static, as today (no person mask: the man is a
    minority of the corners)."""
    frames, size = _real_clip("taiji.mp4", 40)
    cam = estimate_motion(frames, None, size, 24.0, CFG)
    assert cam.kind == "static" and cam.notes == ()


def test_run_track_panning_travels():
    """run_track_panning.mp4's camera follows the runner along the track: the far wall and the near floor
    part (parallax), so it is named moving, with its focal held at the image diagonal."""
    frames, size = _real_clip("run_track_panning.mp4", 40)
    cam = estimate_motion(frames, None, size, 30.0, CFG)
    assert cam.kind == "moving" and cam.notes[0].startswith("camera moves: results approximate")
    assert np.allclose(cam.focal, np.hypot(*size))
    assert np.nanmedian(cam.shift_px) > 2.0             # about 2.7 px a frame at 1920x1088


def test_the_track_stage_estimates_once_and_keeps_it(tmp_path, monkeypatch):
    """The track stage's hook on a panning mp4 (no person): camera.npz, reused while the detections and the
    camera settings are the same; --camera static writes the static camera without looking."""
    import dataclasses

    from mosculp.config import TrackConfig
    from mosculp.keypoints.detections import Detections
    from mosculp.progress import NullProgress
    from mosculp.stages import track
    from mosculp.video import VideoWriter
    from mosculp.workdir import WorkDir

    size, T = (640, 360), 24
    R, f = pan(T, 12.0, 1.0, 600.0)
    video = tmp_path / "pan.mp4"
    with VideoWriter(video, 30.0, crf=12) as w:
        for img in pan_frames(R, f, size):
            w.write(np.repeat(img[..., None], 3, 2))
    det = Detections(np.full((T, 33, 5), np.nan, np.float32), np.zeros((T, 64, 64, 33), np.float16),
                     np.full((T, 2, 3), np.nan, np.float32), np.zeros((T, 256, 256), np.uint8), np.zeros(T, bool),
                     np.zeros(T, np.float32), size, 30.0)
    wd, cfg = WorkDir(tmp_path / "wd").make(), TrackConfig()
    cam = track.camera_motion(video, wd, cfg, det, "fp", NullProgress())
    assert cam.kind == "rotating" and wd.camera.exists()
    assert angle_deg(cam.rotation, R @ R[cam.reference].T).max() < 0.5
    assert wd.load_camera().summary() == cam.summary()

    def fail(*a, **k):
        raise AssertionError("estimated again")
    monkeypatch.setattr(track, "estimate_motion", fail)
    assert track.camera_motion(video, wd, cfg, det, "fp", NullProgress()).summary() == cam.summary()
    static = dataclasses.replace(cfg, camera=CameraConfig(mode="static"))
    assert track.camera_motion(video, wd, static, det, "fp", NullProgress()).is_static
    assert wd.load_camera().is_static


def test_the_sampled_check_finds_a_static_camera_and_leaves_a_pan_to_the_whole_estimate():
    """The sample of frame pairs (every 8th) calls 72 noisy frames of one view static, as the whole
    estimate does, with each sampled shift under a pixel and NaN where not sampled; a pan of 10 degrees
    over the same 72 frames (about 1.5 px a frame) and a cut leave it in doubt (None), and the whole
    estimate names them."""
    from mosculp.camera.motion import SAMPLE_EVERY, sampled_motion
    rng = np.random.default_rng(4)
    size, T = (640, 360), 72
    base = texture(360, 640, 9).astype(np.float32)
    still = [np.clip(base + rng.normal(0, 1.5, base.shape), 0, 255).astype(np.uint8) for _ in range(T)]
    cam = sampled_motion(iter(still), lambda t: None, T, size, CFG)
    assert cam is not None and cam.kind == "static" and cam.num_frames == T
    assert estimate_motion(still, None, size, 30.0, CFG).kind == "static"
    measured = np.isfinite(cam.shift_px)
    assert measured.sum() == (T - 1) // SAMPLE_EVERY + 1 and np.nanmax(cam.shift_px) < 1.0
    assert np.array_equal(np.flatnonzero(measured)[1:] % SAMPLE_EVERY, np.zeros(measured.sum() - 1, int))
    R, f = pan(T, 10.0, 1.0, 600.0, tilt=0.5, roll=0.0)
    panned = pan_frames(R, f, size, seed=9)
    assert sampled_motion(iter(panned), lambda t: None, T, size, CFG) is None
    assert estimate_motion(panned, None, size, 30.0, CFG).kind == "rotating"
    other = texture(360, 640, 10)
    cut = still[:40] + [other] * (T - 40)
    assert sampled_motion(iter(cut), lambda t: None, T, size, CFG) is None
    assert sampled_motion(iter(still[:40]), lambda t: None, 40, size, CFG) is None     # too short to sample


def test_the_sampled_check_on_real_clips():
    """taiji.mp4's phone held still: static from the sample; run_track_panning.mp4's travelling camera:
    left to the whole estimate."""
    from mosculp.camera.motion import sampled_motion
    for name, static in (("taiji.mp4", True), ("run_track_panning.mp4", False)):
        frames, size = _real_clip(name, 72)
        cam = sampled_motion(iter(frames), lambda t: None, len(frames), size, CFG)
        assert (cam is not None and cam.is_static) == static, name


def test_dilating_only_near_the_mask_equals_dilating_the_whole_frame():
    """The grown person mask is dilated only in the box of its pixels grown by the kernel's
    reach: the same pixels as OpenCV's dilation of the whole frame, for blobs anywhere (at the
    frame's edges too), none, and every reach from 1 to 11 px."""
    import cv2

    from mosculp.camera.features import _dilate_near
    rng = np.random.default_rng(1)
    for _ in range(300):
        m = np.zeros((90, 160), np.uint8)
        for _ in range(int(rng.integers(0, 4))):
            y, x = rng.integers(0, 90), rng.integers(0, 160)
            m[y:y + rng.integers(1, 20), x:x + rng.integers(1, 20)] = 1
        r = int(rng.integers(1, 12))
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        assert np.array_equal(_dilate_near(m, k, r), cv2.dilate(m, k))
