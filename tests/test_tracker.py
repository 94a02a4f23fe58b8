"""Choosing and following one person among several."""
import numpy as np
import pytest

from mosculp.errors import NoPersonError
from mosculp.keypoints.blazepose import PersonDetection, PersonROI, roi_from_alignment
from mosculp.keypoints.tracker import _nearest, _pick, expected, reach

from conftest import shared


def _person(x, size):
    box = np.array([x - size / 2, 100, x + size / 2, 100 + size], float)
    kps = np.array([[x, 100 + size], [x, 100 + size - size / 1.25], [x, 150], [x, 120]], float)
    return PersonDetection(box, kps, 0.9)


def test_largest_by_default_and_kth_from_the_left():
    people = sorted([_person(300, 80), _person(100, 200), _person(600, 120)], key=lambda p: p.box[0])
    assert _pick(people, None).box[0] == pytest.approx(0.0)  # the 200-px one (largest body circle), leftmost
    assert _pick(people, 2).box[0] == pytest.approx(260.0)
    assert _pick(people, 3).box[0] == pytest.approx(540.0)
    with pytest.raises(NoPersonError, match="asked for person 4.*shows 3"):
        _pick(people, 4)


def test_redetection_continues_the_same_person():
    last = PersonROI(610, 180, 150, 0.0)
    people = [_person(100, 200), _person(620, 120)]
    assert _nearest(people, last) is people[1]
    assert _nearest([_person(100, 200)], last) is None  # someone else, far away: not our person


def test_a_lost_person_is_looked_for_where_they_were_heading_and_only_as_far_as_they_could_go():
    fps = 10.0
    assert reach(0.0) == pytest.approx(0.25) and reach(1 / fps) == pytest.approx(0.40)
    assert reach(10.0) == pytest.approx(1.0)                          # never wider than before
    before, last = PersonROI(500, 180, 100, 0.0), PersonROI(530, 180, 100, 0.0)   # 30 px in 3 frames
    ahead = expected(last, before, 3, 2)
    assert (ahead.cx, ahead.cy, ahead.size) == pytest.approx((550, 180, 100))
    assert expected(last, None, 0, 5) is last
    other = [_person(600, 80)]                                        # 0.5 of a size off where they stood
    assert _nearest(other, last, reach(1 / fps)) is None              # one frame lost: not them
    assert _nearest(other, last, reach(0.5)) is other[0]              # half a second: could be


def test_a_walker_lost_in_a_group_is_not_continued_by_someone_else(blazepose):
    """crowd_many_people: the walker stands in a group and is lost for a frame (60-61); the
    wide search finds a man 120 px off (0.999 of the walker's ROI), who was taken as the
    walker (a 4-torso jump in one frame at 10 fps) and followed for the rest of the clip."""
    from mosculp.keypoints.tracker import detect_clip
    from mosculp.video import iter_frames
    clip = shared("clips", "crowd_many_people.avi")
    frames = list(iter_frames(clip, 0, 70))
    det = detect_clip(frames, (frames[0].shape[1], frames[0].shape[0]), 10.0, model=blazepose)
    lm = np.asarray(det.landmarks, np.float64)
    hip, shoulders = (lm[:, 23, :2] + lm[:, 24, :2]) / 2, (lm[:, 11, :2] + lm[:, 12, :2]) / 2
    jump = np.linalg.norm(np.diff(hip, axis=0), axis=1) / np.linalg.norm(hip - shoulders, axis=1)[:-1]
    assert det.present[:60].all()
    assert np.nanmax(jump) < 2.0, f"the track jumps {np.nanmax(jump):.2f} torso lengths at frame {np.nanargmax(jump)}"


def test_roi_is_upright_for_a_standing_person():
    roi = roi_from_alignment(np.array([500.0, 600.0]), np.array([500.0, 300.0]), 1.25)
    assert roi.rotation == pytest.approx(0.0) and roi.size == pytest.approx(750.0)
    a = roi.crop_to_image()
    assert np.allclose(a[:, :2] @ [128, 128] + a[:, 2], [500, 600])  # crop centre -> hips


def _random_detections(T, seed=0):
    from mosculp.keypoints.detections import Detections
    rng = np.random.default_rng(seed)
    return Detections(rng.normal(size=(T, 33, 5)).astype(np.float32),
                      rng.normal(size=(T, 64, 64, 33)).astype(np.float16),
                      rng.normal(size=(T, 2, 3)).astype(np.float32), rng.integers(0, 255, (T, 256, 256), np.uint8),
                      rng.random(T) > 0.2, rng.random(T).astype(np.float32), (640, 480), 25.0, 7)


def test_detections_file_maps_the_heatmaps_and_reads_them_in_blocks(tmp_path):
    from mosculp.keypoints.detections import Detections
    d = _random_detections(300)
    d.save(tmp_path / "d.npz")
    e = Detections.load(tmp_path / "d.npz")
    assert isinstance(e.heatmaps, np.memmap) and isinstance(e.mask, np.memmap)       # mapped, not read
    for k in ("landmarks", "heatmaps", "crop_to_image", "mask", "present", "score"):
        assert np.array_equal(np.asarray(getattr(e, k)), getattr(d, k)), k
    assert (e.image_size, e.fps, e.start) == ((640, 480), 25.0, 7)
    with np.load(tmp_path / "d.npz") as z:                                              # a plain npz too
        assert np.array_equal(z["heatmaps"], d.heatmaps)
    ch = np.random.default_rng(1).integers(0, 33, 300)
    assert np.array_equal(e.joint_heatmaps(ch, block=64), d.heatmaps[np.arange(300), :, :, ch])
    assert np.array_equal(e.frames("mask", 250, 300), d.mask[250:300])
    e.save(tmp_path / "again.npz")                                                      # memmap -> file, in blocks
    assert np.array_equal(np.asarray(Detections.load(tmp_path / "again.npz").heatmaps), d.heatmaps)


def test_spooled_frames_are_mapped_and_removed(tmp_path):
    from mosculp.keypoints.detections import FrameSpool
    sp = FrameSpool(tmp_path / "spool", {"a": ((4, 3), np.float16), "b": ((2,), np.uint8)})
    for i in range(10):
        sp.append(a=np.full((4, 3), i), b=np.array([i, 2 * i]))
    arr = sp.arrays()
    assert arr["a"].shape == (10, 4, 3) and arr["a"][7].max() == 7 and arr["b"][9, 1] == 18
    del arr
    sp.close()
    assert not list((tmp_path / "spool").iterdir())


def test_detecting_nobody_leaves_no_spool_behind(tmp_path):
    from mosculp.keypoints.tracker import detect_clip
    frames = [np.full((96, 128, 3), 40, np.uint8) for _ in range(3)]
    with pytest.raises(NoPersonError):
        detect_clip(frames, (128, 96), 30.0, spool=tmp_path / "spool")
    assert not (tmp_path / "spool").exists()
