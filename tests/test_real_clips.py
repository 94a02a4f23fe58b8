"""The tracking stage on real footage made by others (../shared/data), asserted with numbers."""
import json

import numpy as np
import pytest

from conftest import shared
from mosculp.keypoints.detections import Detections
from mosculp.keypoints.temporal import Track
from mosculp.pipeline import track


def test_coco_pck_on_the_single_full_body_skier():
    folder = shared("images", "coco")
    from mosculp.testing.coco import coco_pck

    rows = coco_pck(folder)
    for r in rows:
        print(f"{r['image']} {r['box']} PCK@0.1 {r['pck']:.2f} (ROI from label {r['pck_label_roi']:.2f})")
    skier = [r for r in rows if r["image"] == "000000000785.jpg"]
    assert len(skier) == 1 and skier[0]["pck"] >= 0.8
    # The landmark model on every labelled person, given its box, is good too.
    tot = sum(r["labelled"] for r in rows)
    assert sum(r["pck_label_roi"] * r["labelled"] for r in rows) / tot >= 0.7


@pytest.fixture(scope="module", params=["dance_studio.mp4", "taiji.mp4"])
def tracked(request, tmp_path_factory):
    clip = shared("clips", request.param)
    out = tmp_path_factory.mktemp(request.param.split(".")[0])
    trk = track(clip, out, progress=False)
    return clip, out, trk


def test_person_tracked_in_most_frames_and_keypoints_inside_the_mask_box(tracked):
    clip, out, trk = tracked
    det = Detections.load(out / "detections.npz")
    frac_present = trk.present.mean()
    inside = []
    for t in np.nonzero(trk.present)[0]:
        m = det.person_mask(t)
        ys, xs = np.nonzero(m)
        if xs.size == 0:
            inside.append(False)
            continue
        x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
        gx, gy = 0.05 * (x1 - x0), 0.05 * (y1 - y0)  # grown by 10% (5% a side)
        k = trk.keypoints[t]
        inside.append(bool(((k[:, 0] >= x0 - gx) & (k[:, 0] <= x1 + gx) & (k[:, 1] >= y0 - gy)
                            & (k[:, 1] <= y1 + gy)).all()))
    frac_inside = np.mean(inside) * trk.present.mean()
    print(f"{clip.name}: person in {frac_present:.3f} of frames, all keypoints in the mask box in {frac_inside:.3f}")
    assert frac_present >= 0.95
    assert frac_inside >= 0.95


def test_artifacts_are_complete(tracked):
    clip, out, trk = tracked
    import av

    z = Track.load(out / "keypoints.npz")
    n = trk.num_frames
    assert z.keypoints.shape == (n, 33, 2) and z.confidence.shape == (n, 33) and z.present.shape == (n,)
    summary = json.loads((out / "track.json").read_text())
    assert summary["frames"] == n and summary["frames_with_person"] == int(trk.present.sum())
    assert summary["width"] == trk.image_size[0] and summary["fps"] > 0
    with av.open(str(out / "overlay.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == n



def test_temporal_model_smooths_without_losing_the_person(tracked):
    clip, out, trk = tracked
    from mosculp.keypoints.temporal import TemporalConfig, refine

    det = Detections.load(out / "detections.npz")
    per_frame = refine(det, TemporalConfig(smoothing="none")).keypoints
    jitter = lambda k: float(np.nanmedian(np.linalg.norm(np.diff(k, 2, axis=0), axis=-1)))  # noqa: E731
    lm = det.landmarks[:, :33, :2]
    dist = float(np.nanmean(np.linalg.norm(trk.keypoints - lm, axis=-1)))
    diag = float(np.hypot(*trk.image_size))
    print(f"{clip.name}: jitter {jitter(trk.keypoints):.2f} px/frame^2 vs per-frame argmax {jitter(per_frame):.2f}; "
          f"mean distance to the detector's landmarks {dist:.1f} px ({dist / diag:.3f} of the diagonal)")
    assert jitter(trk.keypoints) < 0.6 * jitter(per_frame)
    assert dist < 0.03 * diag


def test_heatmap_peaks_sit_on_the_regressed_landmarks_on_average(tracked):
    """BlazePose's heatmap cells stand for their corners (crop point 4 x the cell index): read
    that way, the confident peaks' mean offset from the model's own regressed landmarks is a
    fraction of a crop pixel; read as cell centres it was 1.6-1.9 crop px (5-6 image px at 720p)."""
    clip, out, trk = tracked
    from mosculp.keypoints.temporal import heatmap_peaks

    det = Detections.load(out / "detections.npz")
    xy, prob = heatmap_peaks(det)
    lm = np.asarray(det.landmarks[:, :33, :2], np.float64)
    ok = (prob > 0.5) & np.isfinite(xy).all(-1) & np.isfinite(lm).all(-1)
    crop_px = np.linalg.norm(det.crop_to_image[:, :, 0].astype(np.float64), axis=1)      # image px per crop px
    off = ((xy - lm) / crop_px[:, None, None])[ok].mean(0)
    print(f"{clip.name}: {ok.sum()} confident peaks, mean offset from the landmarks {off.round(2)} crop px")
    assert ok.sum() > 1000
    assert np.abs(off).max() < 0.6


def test_rerun_with_a_clamped_frame_reuses_detections(tracked, tmp_path):
    clip, out, trk = tracked
    before = (out / "detections.npz").stat().st_mtime_ns
    t = 10
    fixed = trk.keypoints[t].copy()
    fixed[15] += (25.0, -10.0)  # the user drags the left wrist
    again = track(clip, out, clamp={t: np.where(np.arange(33)[:, None] == 15, fixed, np.nan)}, progress=False)
    assert (out / "detections.npz").stat().st_mtime_ns == before
    assert np.linalg.norm(again.keypoints[t, 15] - fixed[15]) < 1e-3  # exactly where the user put it
    assert np.linalg.norm(again.keypoints[t + 1, 15] - trk.keypoints[t + 1, 15]) > 0.1  # and it pulls its neighbours


def test_person_leaving_and_coming_back_is_flagged_not_invented(tmp_path):
    """Frames 20-39 of a real clip blanked to the empty studio: flagged absent, the rest tracked."""
    from mosculp.video import VideoWriter, iter_frames

    clip = shared("clips", "dance_studio.mp4")
    src = tmp_path / "leaves.mp4"
    with VideoWriter(src, 30.0) as w:
        for i, img in enumerate(iter_frames(clip, 0, 60)):
            if 20 <= i < 40:
                img = np.broadcast_to(np.median(img[:100, :300].reshape(-1, 3), 0).astype(np.uint8), img.shape)
            w.write(img)
    trk = track(src, tmp_path / "w", progress=False)
    summary = json.loads((tmp_path / "w" / "track.json").read_text())
    print(f"present: {trk.present.astype(int).tolist()}")
    assert not trk.present[20:40].any() and np.isnan(trk.keypoints[20:40]).all()
    assert trk.present[:20].mean() >= 0.95 and trk.present[40:].mean() >= 0.9  # found again after the gap
    assert summary["absent_frames"][:20] == list(range(20, 40))


def test_several_people_person_k_picks_either(tmp_path):
    """Two dancers side by side (the real clip twice, the right one mirrored): --person picks either.

    (BlazePose's detector is for one dominant person: in a frame with two it scores the second
    well only when both are large; "largest by default" is covered in test_tracker.py.)"""
    import cv2

    from mosculp.keypoints.blazepose import DetectorConfig
    from mosculp.config import TrackConfig
    from mosculp.video import VideoWriter, iter_frames

    clip = shared("clips", "dance_studio.mp4")
    src = tmp_path / "two.mp4"
    with VideoWriter(src, 30.0) as w:
        for img in iter_frames(clip, 0, 30):
            bg = np.broadcast_to(np.median(img[:100, :300].reshape(-1, 3), 0).astype(np.uint8), img.shape).copy()
            half = cv2.resize(img, (960, 540), interpolation=cv2.INTER_AREA)
            bg[270:810, 0:960] = half
            bg[270:810, 960:1920] = half[:, ::-1]
            w.write(bg)
    first = track(src, tmp_path / "a", TrackConfig(overlay=False, detector=DetectorConfig(person=1)), progress=False)
    second = track(src, tmp_path / "b", TrackConfig(overlay=False, detector=DetectorConfig(person=2)), progress=False)
    hips_x = lambda trk: np.nanmean(trk.keypoints[:, 23:25, 0], axis=1)  # noqa: E731
    print(f"--person 1 follows x~{np.nanmedian(hips_x(first)):.0f}, --person 2 x~{np.nanmedian(hips_x(second)):.0f}")
    assert np.mean(hips_x(first) < 960) >= 0.9 and first.present.mean() >= 0.9
    assert np.mean(hips_x(second) > 960) >= 0.9 and second.present.mean() >= 0.9


def test_folder_of_images_with_its_frame_rate(tmp_path):
    import cv2

    from mosculp.config import TrackConfig
    from mosculp.video import iter_frames

    clip = shared("clips", "dance_studio.mp4")
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, img in enumerate(iter_frames(clip, 0, 12)):
        cv2.imwrite(str(folder / f"f{i}.jpg"), cv2.cvtColor(img[::2, ::2], cv2.COLOR_RGB2BGR))
    trk = track(folder, tmp_path / "w", TrackConfig(image_fps=12.5), progress=False)
    summary = json.loads((tmp_path / "w" / "track.json").read_text())
    assert summary["fps"] == 12.5 and summary["frames"] == 12 and (summary["width"], summary["height"]) == (960, 540)
    assert trk.present.all()
