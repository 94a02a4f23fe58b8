"""People upside down and spinning stay tracked (issue 21): the detector tries the frame turned,
the crop turns ahead with a fast spin, and everything comes back in the frame's own px.

The clips are rendered by the project (no shared data): the demo dancer, and a body held in a
star turning in the picture's plane as in a cartwheel seen from the front."""
import numpy as np
import pytest

W, H = 384, 216


def _turn_180(frames):
    """Frames turned 180 degrees; a continuous point (x, y) goes to (W - x, H - y)."""
    return [np.ascontiguousarray(f[::-1, ::-1]) for f in frames]


def _turn_points_180(p):
    return np.array([W, H]) - p


def cartwheel_fit(frames: int, degrees_per_frame: float, fps: float = 30.0):
    """A BodyFit of the mean body, arms up and legs apart (a star), 4.2 m in front of the camera
    and turning clockwise in the picture by ``degrees_per_frame`` about its root."""
    from scipy.spatial.transform import Rotation as R

    from mosculp.body.fit import BodyFit, Camera
    from mosculp.body.model import FREE_BONES
    b = {n: i for i, n in enumerate(FREE_BONES)}
    th = np.radians(degrees_per_frame * np.arange(frames))
    pose = np.zeros((frames, len(FREE_BONES), 3))
    spin = R.from_rotvec(np.stack([np.zeros_like(th), np.zeros_like(th), th], 1))   # about the camera's z
    pose[:, b["root"]] = (spin * R.from_rotvec([np.pi / 2, 0, 0])).as_rotvec()      # upright, then turned
    for side in ("L", "R"):
        pose[:, b[f"upperarm01.{side}"], 1] = 2.5
        pose[:, b[f"upperleg01.{side}"], 1] = 0.5
    wfc = np.eye(4)
    wfc[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    wfc[2, 3] = 3.0                                          # the floor well below the turning body
    return BodyFit(np.full(6, 0.5, np.float32), pose.astype(np.float32),
                   np.tile(np.float32([0, 0, 4.2]), (frames, 1)), np.zeros((frames, 23, 3), np.float32),
                   np.zeros((frames, 33, 2), np.float32), np.ones(frames, bool), Camera.default(W, H),
                   np.array([0, -1.0, 0, 0]), wfc, fps)


@pytest.fixture(scope="module")
def dance(body, tmp_path_factory):
    """6 frames of the demo dance at 384x216, RGB."""
    from mosculp.demo import make_demo_clip
    from mosculp.video import iter_frames
    return list(iter_frames(make_demo_clip(tmp_path_factory.mktemp("dance") / "dance.mp4", frames=6, width=W,
                                           height=H, device="cpu", body=body)))


@pytest.fixture(scope="module")
def cartwheel(body, tmp_path_factory):
    """10 frames of the star turning 24 degrees a frame (a fast cartwheel), RGB."""
    from mosculp.demo import render_body_clip
    from mosculp.video import iter_frames
    path = render_body_clip(cartwheel_fit(10, 24.0), tmp_path_factory.mktemp("wheel") / "wheel.mp4", body, "cpu")
    return list(iter_frames(path))


def test_detector_turned_with_the_frame_finds_the_same_keypoints(blazepose, dance):
    up = blazepose.detect_people(dance[0])[0].keypoints
    down = blazepose.detect_people(_turn_180(dance[:1])[0], 180.0)[0].keypoints
    assert np.abs(_turn_points_180(down) - up).max() < 0.1                       # px: the same input pixels
    quarter = np.ascontiguousarray(np.rot90(dance[0], -1))                         # (x, y) -> (H - y, x)
    side = blazepose.detect_people(quarter, 90.0)[0].keypoints
    assert np.abs(np.stack([side[:, 1], H - side[:, 0]], 1) - up).max() < 0.1


def test_upside_down_clip_is_tracked_as_the_upright_one(blazepose, dance):
    from mosculp.config import TemporalConfig
    from mosculp.keypoints.temporal import refine
    from mosculp.keypoints.tracker import detect_clip
    up = detect_clip(dance, (W, H), 30.0, model=blazepose)
    down = detect_clip(_turn_180(dance), (W, H), 30.0, model=blazepose)
    assert up.present.all() and down.present.all()
    err = np.linalg.norm(_turn_points_180(down.landmarks[..., :2]) - up.landmarks[..., :2], axis=-1)
    assert np.median(err) < 1.0 and err.max() < 6.0, (np.median(err), err.max())            # px
    assert np.all(np.abs(np.abs(down.crop_rotation()) - 180) < 30)                # the crop is turned over
    k_up, k_down = (refine(d, TemporalConfig(workers=1)).keypoints for d in (up, down))
    err = np.linalg.norm(_turn_points_180(k_down) - k_up, axis=-1)
    assert np.median(err) < 1.5 and np.percentile(err, 95) < 6.0, (np.median(err), np.percentile(err, 95))


def test_person_found_only_turned_is_recorded_and_mapped_back(blazepose, dance):
    """A detector that finds nobody upright (as on a real cartwheel's inverted frames) still
    gives the track, through the frame turned 180 degrees; the turn is in the detections
    and in track.json's summary."""
    from mosculp.keypoints.blazepose import BlazePose
    from mosculp.keypoints.tracker import detect_clip
    from mosculp.stages.track import turn_summary

    class BlindUpright(BlazePose):
        def detect_people(self, image, turn=0.0, window=None):
            return [] if turn == 0 else super().detect_people(image, turn, window)

    frames = _turn_180(dance)
    plain = detect_clip(frames, (W, H), 30.0, model=blazepose)
    det = detect_clip(frames, (W, H), 30.0, model=BlindUpright())
    assert det.present.all() and det.turn[0] == 180 and np.isnan(det.turn[1:]).all()
    assert np.isnan(plain.turn[1:]).all() and plain.turn[0] == 0
    err = np.linalg.norm(det.landmarks[..., :2] - plain.landmarks[..., :2], axis=-1)
    assert np.median(err) < 1.0, np.median(err)                                              # px
    summary = turn_summary(det)
    assert summary == {"turned_detections": {"0": 180}, "upside_down_frames": list(range(len(frames)))}


def test_fast_spin_keeps_the_crop_turning_with_the_body(blazepose, cartwheel):
    """At 24 degrees a frame a crop that only follows the landmarks falls behind until the pose
    is read wrong with a high flag; turned ahead by the spin it stays on the body."""
    from mosculp.config import DetectorConfig
    from mosculp.keypoints.tracker import detect_clip, detect_image
    first = detect_image(cartwheel[0], blazepose, refine_steps=2)[0]["landmarks"][:33, :2]
    th = np.radians(24.0 * np.arange(len(cartwheel)))
    rot = np.stack([np.stack([np.cos(th), -np.sin(th)], -1), np.stack([np.sin(th), np.cos(th)], -1)], -2)
    centre = np.array([W / 2, H / 2])                         # the root, turned about, is on the optical axis
    truth = np.einsum("tij,kj->tki", rot, first - centre) + centre

    def frame_error(cfg):
        det = detect_clip(cartwheel, (W, H), 30.0, cfg, model=blazepose)
        assert det.present.all()
        return np.median(np.linalg.norm(det.landmarks[..., :2] - truth, axis=-1), axis=1)      # (T,) px
    # figures when written: led 1.0 2.7 6.0 3.4 2.2 .. 0.6 px (the lead starts at frame 3, after two
    # frames of spin); behind 1.0 2.7 6.0 16.8 16.5 48 52 54 55 68 px
    led, behind = frame_error(DetectorConfig()), frame_error(DetectorConfig(spin_ahead=None))
    assert led.max() < 8.0 and led[3:].max() < 5.0, led
    assert behind.max() > 40 and np.median(behind[3:]) > 5 * np.median(led[3:]), behind


def test_detections_keep_the_turns_and_older_files_load(tmp_path):
    from mosculp.keypoints.detections import Detections
    T = 3
    det = Detections(np.zeros((T, 33, 5), np.float32), np.zeros((T, 64, 64, 33), np.float16),
                     np.tile(np.float32([[0, -1, 10], [1, 0, 20]]), (T, 1, 1)), np.zeros((T, 256, 256), np.uint8),
                     np.ones(T, bool), np.ones(T, np.float32), (64, 48), 30.0, 0, np.float32([90, np.nan, np.nan]))
    assert np.allclose(det.crop_rotation(), 90.0)                    # x along image y: turned a quarter clockwise
    det.save(tmp_path / "d.npz")
    back = Detections.load(tmp_path / "d.npz")
    assert back.turn[0] == 90 and np.isnan(back.turn[1:]).all()
    with np.load(tmp_path / "d.npz") as z:                            # a file from before turns were kept
        np.savez(tmp_path / "old.npz", **{k: z[k] for k in z.files if k != "turn"})
    assert np.isnan(Detections.load(tmp_path / "old.npz").turn).all()
