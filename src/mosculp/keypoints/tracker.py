"""Follow one person through a clip with BlazePose: ROI tracking, re-detection, identity."""
from __future__ import annotations

from typing import Callable, Iterable

import numpy as np

from ..errors import NoPersonError
from .blazepose import BlazePose, DetectorConfig, PersonDetection, PersonROI
from .detections import CROP_SIZE, HEATMAP_SIZE, Detections
from .skeleton import NUM_JOINTS


def _pick(people: list[PersonDetection], person: int | None) -> PersonDetection:
    if person is None:
        return max(people, key=lambda p: p.area)
    if not 1 <= person <= len(people):
        raise NoPersonError(f"asked for person {person} (left to right), but the first frame with people "
                            f"shows {len(people)}")
    return people[person - 1]


def _nearest(people: list[PersonDetection], last: PersonROI) -> PersonDetection | None:
    """The detection that continues the tracked person: near its last centre, of similar size."""
    best, best_d = None, np.inf
    for p in people:
        c = p.keypoints[0]
        radius = 2 * np.hypot(*(p.keypoints[1] - p.keypoints[0]))
        d = np.hypot(c[0] - last.cx, c[1] - last.cy) / max(last.size, 1.0)
        if d < best_d and 0.33 < radius * 1.25 / max(last.size, 1.0) < 3.0:
            best, best_d = p, d
    return best if best_d < 1.0 else None


def detect_clip(
    frames: Iterable[np.ndarray], image_size: tuple[int, int], fps: float, config: DetectorConfig | None = None,
    start: int = 0, progress: Callable[[int], None] | None = None, model: BlazePose | None = None,
) -> Detections:
    """Run BlazePose over ``frames`` (RGB ``(H, W, 3) uint8``) and follow one person.

    The detector runs on frames until it finds people; the person is the
    largest, or ``config.person`` (1-based, left to right). The ROI then
    follows the landmarks; when the pose flag drops, the detector runs again
    on the same frame and the detection nearest the last position continues
    the track. Frames where the person is not found are flagged absent.
    Raises :class:`NoPersonError` when nobody is found in any frame.
    """
    cfg = config or DetectorConfig()
    bp = model or BlazePose(cfg)
    lm, hm, aff, mk, present, score = [], [], [], [], [], []
    roi: PersonROI | None = None
    last: PersonROI | None = None
    chosen = False
    empty_heat = np.full((HEATMAP_SIZE, HEATMAP_SIZE, NUM_JOINTS), -60000, np.float16)
    empty_mask = np.zeros((CROP_SIZE, CROP_SIZE), np.uint8)
    for i, frame in enumerate(frames):
        out = None
        if roi is not None:
            out = bp.landmarks(frame, roi)
            if out["score"] < cfg.min_tracking_score:
                out = None
        if out is None:
            people = bp.detect_people(frame)
            pick = None
            if people and not chosen:
                pick = _pick(people, cfg.person)
            elif people:
                pick = _nearest(people, last)
            if pick is not None:
                out = bp.landmarks(frame, bp.roi_from_detection(pick))
                if out["score"] < cfg.min_tracking_score:
                    out = None
                else:
                    chosen = True
        if out is None:
            roi = None
            lm.append(np.full((NUM_JOINTS, 5), np.nan, np.float32)); hm.append(empty_heat)
            aff.append(np.full((2, 3), np.nan, np.float32)); mk.append(empty_mask)
            present.append(False); score.append(0.0)
        else:
            roi = bp.roi_from_landmarks(out["landmarks"])
            last = roi
            lm.append(out["landmarks"][:NUM_JOINTS]); hm.append(out["heatmaps"]); aff.append(out["crop_to_image"])
            mk.append(out["mask"]); present.append(True); score.append(out["score"])
        if progress:
            progress(i + 1)
    if not any(present):
        raise NoPersonError("no person found in any frame" if present else "no frames to look at")
    return Detections(np.stack(lm), np.stack(hm), np.stack(aff), np.stack(mk), np.array(present),
                      np.array(score, np.float32), image_size, fps, start)


def detect_image(image: np.ndarray, model: BlazePose, refine_steps: int = 1) -> list[dict]:
    """Every person in one RGB image: the landmark model's output per detection, left to right.

    Each ROI is refined ``refine_steps`` times from the landmarks (as tracking
    would on the next frame of a still video). Entries are
    :meth:`BlazePose.landmarks` dicts plus ``detection``.
    """
    out = []
    for person in model.detect_people(image):
        res = model.landmarks(image, model.roi_from_detection(person))
        for _ in range(refine_steps):
            if res["score"] < model.config.min_tracking_score:
                break
            res = model.landmarks(image, model.roi_from_landmarks(res["landmarks"]))
        res["detection"] = person
        out.append(res)
    return out

