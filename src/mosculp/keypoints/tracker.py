"""Follow one person through a clip with BlazePose: ROI tracking, re-detection, identity."""
from __future__ import annotations

import shutil
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ..errors import NoPersonError
from .blazepose import BlazePose, DetectorConfig, PersonDetection, PersonROI
from .detections import CROP_SIZE, HEATMAP_SIZE, Detections, FrameSpool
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
    spool: str | Path | None = None,
) -> Detections:
    """Run BlazePose over ``frames`` (RGB ``(H, W, 3) uint8``) and follow one person.

    The detector runs on frames until it finds people; the person is the
    largest, or ``config.person`` (1-based, left to right). The ROI then
    follows the landmarks; when the pose flag drops, the detector runs again
    on the same frame and the detection nearest the last position continues
    the track. Frames where the person is not found are flagged absent.
    Raises :class:`NoPersonError` when nobody is found in any frame.

    ``spool``: a folder for the heatmaps and masks as they are made (raw files); the result
    then maps them instead of holding them (a long clip's heatmaps are 270 KB a frame). The
    caller saves the result and removes the folder; on an error it is removed here.
    """
    cfg = config or DetectorConfig()
    bp = model or BlazePose(cfg)
    store = None if spool is None else FrameSpool(spool, {
        "heatmaps": ((HEATMAP_SIZE, HEATMAP_SIZE, NUM_JOINTS), np.float16), "mask": ((CROP_SIZE, CROP_SIZE), np.uint8)})
    try:
        return _detect(frames, image_size, fps, cfg, bp, start, progress, store)
    except BaseException:
        if store is not None:
            store.close(remove=True)
            shutil.rmtree(spool, ignore_errors=True)
        raise


def _detect(frames, image_size, fps, cfg, bp, start, progress, store) -> Detections:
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
            lm.append(np.full((NUM_JOINTS, 5), np.nan, np.float32)); heat, mask = empty_heat, empty_mask
            aff.append(np.full((2, 3), np.nan, np.float32))
            present.append(False); score.append(0.0)
        else:
            roi = bp.roi_from_landmarks(out["landmarks"])
            last = roi
            lm.append(out["landmarks"][:NUM_JOINTS]); heat, mask = out["heatmaps"], out["mask"]
            aff.append(out["crop_to_image"]); present.append(True); score.append(out["score"])
        if store is None:
            hm.append(heat); mk.append(mask)
        else:
            store.append(heatmaps=heat, mask=mask)
        if progress:
            progress(i + 1)
    if not any(present):
        raise NoPersonError("no person found in any frame" if present else "no frames to look at")
    if store is None:
        heatmaps, masks = np.stack(hm), np.stack(mk)
    else:
        spooled = store.arrays()
        heatmaps, masks = spooled["heatmaps"], spooled["mask"]
    return Detections(np.stack(lm), heatmaps, np.stack(aff), masks, np.array(present),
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

