"""Follow one person through a clip with BlazePose: ROI tracking, re-detection, identity."""
from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ..errors import NoPersonError
from .blazepose import BlazePose, DetectorConfig, PersonDetection, PersonROI
from .detections import CROP_SIZE, HEATMAP_SIZE, Detections, FrameSpool
from .skeleton import NUM_JOINTS

#: Degrees a frame above which a turn of the landmarks is a misread (a cartwheel filmed at 12 fps
#: turns about 40 a frame), not a spin for :func:`lead_spin` to follow.
MAX_SPIN = 60.0


def _pick(people: list[PersonDetection], person: int | None) -> PersonDetection:
    if person is None:
        return max(people, key=lambda p: p.area)
    if not 1 <= person <= len(people):
        raise NoPersonError(f"asked for person {person} (left to right), but the first frame with people "
                            f"shows {len(people)}")
    return people[person - 1]


#: ROI sizes a lost person's centre may be found off where they were heading: the detector's
#: hip centre against the landmarks' (REACH_BASE), and how far a person moves while lost
#: (REACH_SPEED sizes a second, about 2 body heights: a brisk run), at most REACH_MAX. Seen: a
#: walker standing in a group, lost for one frame at 10 fps, was continued by another man
#: 0.999 of a size away (the gate was a size whatever the time), and the track stayed on him.
REACH_BASE, REACH_SPEED, REACH_MAX = 0.25, 1.5, 1.0
PACE_S = 0.3            # s: a lost person's pace is taken over their last this long (not one frame's jitter)


def reach(lost_s: float) -> float:
    """Seconds since the person was last seen -> the ROI sizes :func:`_nearest` accepts."""
    return min(REACH_MAX, REACH_BASE + REACH_SPEED * max(lost_s, 0.0))


def _nearest(people: list[PersonDetection], last: PersonROI, within: float = REACH_MAX) -> PersonDetection | None:
    """The detection that continues the tracked person: within ``within`` ROI sizes of ``last``
    (the ROI where they are expected: :func:`expected`), of similar size."""
    best, best_d = None, np.inf
    for p in people:
        c = p.keypoints[0]
        radius = 2 * np.hypot(*(p.keypoints[1] - p.keypoints[0]))
        d = np.hypot(c[0] - last.cx, c[1] - last.cy) / max(last.size, 1.0)
        if d < best_d and 0.33 < radius * 1.25 / max(last.size, 1.0) < 3.0:
            best, best_d = p, d
    return best if best_d < within else None


def expected(last: PersonROI, before: PersonROI | None, frames_between: int, frames_lost: int) -> PersonROI:
    """Where a lost person is expected: ``last`` (their last ROI) moved on at the pace from
    ``before`` (the ROI seen ``frames_between`` frames earlier; None: not moving) for
    ``frames_lost`` frames."""
    if before is None or frames_between <= 0:
        return last
    k = frames_lost / frames_between
    return dataclasses.replace(last, cx=last.cx + k * (last.cx - before.cx), cy=last.cy + k * (last.cy - before.cy))


def tracked_landmarks(bp: BlazePose, frame: np.ndarray, roi: PersonROI, cfg: DetectorConfig,
                      min_score: float | None = None) -> dict | None:
    """The landmark model on ``roi`` (:meth:`BlazePose.landmarks`); None below ``min_score``
    (default: the tracking score)."""
    out = bp.landmarks(frame, roi)
    return out if out["score"] >= (cfg.min_tracking_score if min_score is None else min_score) else None


def frame_spin(roi: PersonROI, before: PersonROI) -> float:
    """Radians (clockwise, -pi..pi) ``roi`` is turned from ``before``."""
    return float((roi.rotation - before.rotation + np.pi) % (2 * np.pi) - np.pi)


def lead_spin(roi: PersonROI, spin: float, spin_before: float, min_deg: float | None) -> PersonROI:
    """The next frame's ROI: ``roi`` (from this frame's landmarks) turned on by ``spin`` (radians,
    :func:`frame_spin` from the frame before's ROI) when it and ``spin_before`` (the frame
    before's; NaN if none) are both over ``min_deg`` degrees the same way round.

    The landmark model reads a body tilted in its crop as if nearer the crop's up (24 degrees
    of spin a frame, a fast cartwheel, gave landmarks turned 12), so a crop that only follows
    the landmarks falls behind a spin until the pose is read upside down with a high flag;
    turning it ahead at the spin's rate keeps the body upright in it. A single turn over
    ``min_deg`` is a standing person's jitter (taiji has two in 120 frames), and one over
    :data:`MAX_SPIN` a misread: the crop then stays as MediaPipe has it. None: never.
    """
    lo, hi = np.radians(min_deg if min_deg is not None else np.inf), np.radians(MAX_SPIN)
    if not (lo < abs(spin) <= hi and lo < abs(spin_before) <= hi and spin * spin_before > 0):
        return roi
    return dataclasses.replace(roi, rotation=float((roi.rotation + spin + np.pi) % (2 * np.pi) - np.pi))


#: px: the smallest square of the frame the detector is shown enlarged (a person in less has too
#: few pixels for the landmark model, and enlarged texture starts to look like one)
MIN_WINDOW = 160.0


def zoom_windows(width: int, height: int, zoom: float) -> list[tuple[float, float, float]]:
    """Squares ``(cx, cy, side)`` px of side ``max(width, height) / zoom`` that cover the frame,
    each overlapping the next by half (a frame side shorter than the square gets one, centred);
    none when the side is under :data:`MIN_WINDOW`."""
    side = max(width, height) / zoom
    if side < MIN_WINDOW:
        return []

    def centres(extent: float) -> list[float]:
        if extent <= side:
            return [extent / 2]
        n = math.ceil((extent - side) / (side / 2)) + 1
        return [float(c) for c in np.linspace(side / 2, extent - side / 2, n)]

    return [(x, y, side) for y in centres(height) for x in centres(width)]


def around(last: PersonROI, times: float = 3.0) -> tuple[float, float, float]:
    """A square the detector looks at to find a lost person again: ``times`` their last crop,
    about it (at least :data:`MIN_WINDOW`). The tracker looks at 1.5x, then 3x: a small person
    in a group is found in the closer square, and the wider one finds someone who moved."""
    return (last.cx, last.cy, max(times * last.size, MIN_WINDOW))


def merge_people(people: list[PersonDetection]) -> list[PersonDetection]:
    """Detections from overlapping windows -> one per person (hips within half the body radius of
    a higher-scoring one are the same person), sorted left to right."""
    kept: list[PersonDetection] = []
    for p in sorted(people, key=lambda p: -p.score):
        r = np.hypot(*(p.keypoints[1] - p.keypoints[0]))
        if all(np.hypot(*(p.keypoints[0] - q.keypoints[0])) > 0.5 * r for q in kept):
            kept.append(p)
    return sorted(kept, key=lambda p: p.keypoints[0, 0])


def find_person(bp: BlazePose, frame: np.ndarray, cfg: DetectorConfig, last: PersonROI | None,
                tiles: bool = True, within: float = REACH_MAX) -> tuple[dict | None, float]:
    """The person detector's pick and its landmarks: (:meth:`BlazePose.landmarks` dict, turn).

    The frame is tried upright and then turned by each of ``cfg.turns`` (degrees clockwise)
    until the pick's landmarks pass the tracking score: a person upside down is found by the
    detector turned 180 degrees, and the ROI its keypoints give (in the frame's own px) turns
    the crop so the landmark model sees them upright. When that finds nobody, the detector
    looks closer (upright): at squares about ``last`` (:func:`around`), then, with
    ``tiles``, at the frame's squares for each of ``cfg.zooms`` (:func:`zoom_windows`), so that
    a person a few dozen px tall in a wide shot is found; a zoomed find's landmark flag must reach
    ``cfg.zoom_score``. The pick is ``cfg.person`` (or the
    largest) while ``last`` is None, else the detection that continues ``last`` (where the
    person is expected), within ``within`` of its sizes (:func:`reach`) at any of those; only
    when none is, the nearest within :data:`REACH_MAX` (the same detections again: a camera that
    pans moves a person across the image faster than they can run).
    Returns (None, NaN) when nothing finds them; the turn is 0 for a zoomed find.
    """
    h, w = frame.shape[:2]
    levels: list[tuple[float, Callable[[], list[PersonDetection]], float | None]] = [
        (float(turn), lambda turn=turn: bp.detect_people(frame, turn), None) for turn in (0.0, *cfg.turns)]
    if cfg.zooms:
        squares = [[around(last, 1.5)], [around(last)]] if last is not None else []
        if tiles:
            squares += [zoom_windows(w, h, z) for z in cfg.zooms]
        levels += [(0.0, lambda ws=ws: merge_people([p for win in ws for p in bp.detect_people(frame, 0.0, window=win)]),
                    max(cfg.zoom_score, cfg.min_tracking_score)) for ws in squares]
    found: dict[int, list[PersonDetection]] = {}                 # each level's detections, made once
    tried: set[tuple[int, int]] = set()                          # (level, pick) whose landmarks failed
    gates = (within, REACH_MAX) if last is not None and within < REACH_MAX else (within,)
    for gate in gates:
        for k, (turn, detect, min_score) in enumerate(levels):
            if k not in found:
                found[k] = detect()
            if not found[k]:
                continue
            pick = _pick(found[k], cfg.person) if last is None else _nearest(found[k], last, gate)
            if pick is None or (k, id(pick)) in tried:
                continue
            out = tracked_landmarks(bp, frame, bp.roi_from_detection(pick), cfg, min_score)
            if out is not None:
                return out, turn
            tried.add((k, id(pick)))
    return None, float("nan")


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
    the track. When the detector finds nobody upright it tries the frame turned
    (:func:`find_person`; ``Detections.turn`` records the turn), and a crop
    followed through a fast spin turns ahead with it (:func:`lead_spin`); when it finds nobody
    at all it looks closer, at zoomed squares (:func:`find_person`, at most once in
    ``config.zoom_every`` frames while that finds nobody). Frames where
    the person is not found are flagged absent.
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
    lm, hm, aff, mk, present, score, turns = [], [], [], [], [], [], []
    roi: PersonROI | None = None
    last: PersonROI | None = None
    seen: list[tuple[int, PersonROI]] = []               # (frame, ROI) of the person's last frames, over ~PACE_S
    keep = max(2, int(round(PACE_S * fps)) + 1)
    spun = np.nan                                        # radians the crop turned into this frame
    tiled = -cfg.zoom_every                              # frame of the last zoomed search that found nobody
    empty_heat = np.full((HEATMAP_SIZE, HEATMAP_SIZE, NUM_JOINTS), -60000, np.float16)
    empty_mask = np.zeros((CROP_SIZE, CROP_SIZE), np.uint8)
    for i, frame in enumerate(frames):
        out, turn = None, float("nan")
        if roi is not None:
            out = tracked_landmarks(bp, frame, roi, cfg)
        if out is None:
            tiles = i - tiled >= cfg.zoom_every
            lost = i - seen[-1][0] if seen else 0
            towards = None if not seen else expected(last, seen[0][1] if len(seen) > 1 else None,
                                                     seen[-1][0] - seen[0][0], lost)
            out, turn = find_person(bp, frame, cfg, towards, tiles, reach(lost / max(fps, 1e-6)))
            if out is None and tiles:
                tiled = i
        turns.append(turn)
        if out is None:
            roi, spun = None, np.nan
            lm.append(np.full((NUM_JOINTS, 5), np.nan, np.float32)); heat, mask = empty_heat, empty_mask
            aff.append(np.full((2, 3), np.nan, np.float32))
            present.append(False); score.append(0.0)
        else:
            now = bp.roi_from_landmarks(out["landmarks"])
            # followed from the frame before (not found by the detector): lead a spin
            spin = frame_spin(now, last) if np.isnan(turn) else np.nan
            roi, last, spun = lead_spin(now, spin, spun, cfg.spin_ahead), now, spin
            seen = [*seen[-(keep - 1):], (i, now)]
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
                      np.array(score, np.float32), image_size, fps, start, np.array(turns, np.float32))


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

