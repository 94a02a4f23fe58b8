"""People too small for the detector in the whole frame are found by looking closer (issue 21):
the detector's zoomed squares, then the square about where the person was last seen.

The clip is the demo dancer rendered by the project (no shared data), shrunk and placed off
centre in a wide frame, as a person far away in a surveillance or broadcast shot."""
import numpy as np
import pytest

W, H = 384, 216          # the rendered clip
SCALE = 0.4              # the person's size in the wide frame against the rendered clip
CW, CH = 1152, 648       # the wide frame
X0, Y0 = 700, 150        # where the shrunk clip's corner lies in it, px


def _wide(frames):
    """Each frame shrunk by SCALE and placed at (X0, Y0) in a plain grey CW x CH frame."""
    import cv2
    out = []
    for f in frames:
        canvas = np.full((CH, CW, 3), 118, np.uint8)
        small = cv2.resize(f, (round(W * SCALE), round(H * SCALE)), interpolation=cv2.INTER_AREA)
        canvas[Y0:Y0 + small.shape[0], X0:X0 + small.shape[1]] = small
        out.append(canvas)
    return out


@pytest.fixture(scope="module")
def dance(body, tmp_path_factory):
    """8 frames of the demo dance at 384x216, RGB."""
    from mosculp.demo import make_demo_clip
    from mosculp.video import iter_frames
    return list(iter_frames(make_demo_clip(tmp_path_factory.mktemp("dance") / "dance.mp4", frames=8, width=W,
                                           height=H, device="cpu", body=body)))


@pytest.fixture(scope="module")
def blazepose():
    from mosculp.keypoints.blazepose import BlazePose
    return BlazePose()


def test_zoom_windows_cover_the_frame():
    """The squares of each zoom cover every pixel and overlap by half."""
    from mosculp.keypoints.tracker import zoom_windows
    for zoom in (2.0, 4.0):
        wins = zoom_windows(CW, CH, zoom)
        side = wins[0][2]
        assert side == pytest.approx(max(CW, CH) / zoom)
        covered = np.zeros((CH, CW), bool)
        for cx, cy, s in wins:
            covered[max(int(cy - s / 2), 0):int(np.ceil(cy + s / 2)), max(int(cx - s / 2), 0):int(np.ceil(cx + s / 2))] = True
        assert covered.all()
        xs = sorted({c[0] for c in wins})
        assert np.all(np.diff(xs) <= side / 2 + 1e-6)
    assert zoom_windows(128, 96, 2.0) == []        # squares of 64 px: too few px for a person, texture looks like one


def test_a_small_person_is_found_zoomed(blazepose, dance):
    """In the wide frame the whole-frame detector finds nobody; the zoomed search finds the
    dancer in every frame, and the landmarks land where the full-size clip's do, shrunk."""
    from mosculp.config import DetectorConfig
    from mosculp.errors import NoPersonError
    from mosculp.keypoints.tracker import detect_clip
    wide = _wide(dance)
    assert blazepose.detect_people(wide[0]) == []                        # too small in the whole frame
    with pytest.raises(NoPersonError):
        detect_clip(wide, (CW, CH), 30.0, DetectorConfig(zooms=(), turns=()), model=blazepose)
    plain = detect_clip(dance, (W, H), 30.0, model=blazepose)
    det = detect_clip(wide, (CW, CH), 30.0, model=blazepose)
    assert det.present.all() and plain.present.all()
    assert det.turn[0] == 0 and np.isnan(det.turn[1:]).all()             # found once, then followed
    truth = plain.landmarks[:, :33, :2] * SCALE + np.array([X0, Y0])
    err = np.linalg.norm(det.landmarks[:, :33, :2] - truth, axis=-1)
    print("median px", np.median(err), "95%", np.percentile(err, 95))
    assert np.median(err) < 1.5 and np.percentile(err, 95) < 5.0, (np.median(err), np.percentile(err, 95))


def test_a_lost_small_person_is_found_again_about_their_last_place(blazepose, dance):
    """When the followed person is lost (here: a blank frame), the square about their last
    crop finds them again on the next frame, without the frame-wide zoomed search."""
    from mosculp.config import DetectorConfig
    from mosculp.keypoints.tracker import detect_clip
    wide = _wide(dance)
    wide[3] = np.full_like(wide[3], 118)
    det = detect_clip(wide, (CW, CH), 30.0, DetectorConfig(zoom_every=1000), model=blazepose)
    assert list(np.nonzero(~det.present)[0]) == [3]
    assert det.turn[4] == 0                                               # found again by the detector
