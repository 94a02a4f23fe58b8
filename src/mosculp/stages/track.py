"""Stage ``track``: video -> BlazePose per frame -> temporally clean 2D keypoints.

Writes ``detections.npz`` (BlazePose's heatmaps, landmarks and masks per frame),
``camera.npz`` (the camera's rotation and zoom per frame, from the background outside the
person: :class:`~mosculp.camera.motion.CameraMotion`), ``keypoints.npz``
(:class:`~mosculp.keypoints.temporal.Track`), ``track.json`` (summary) and, when asked,
``overlay.mp4``. The detections are the expensive part; they are reused when the video, the
frame range and the detector settings are the ones they were made from (their fingerprint in
``detections.json``), and so is the camera (its key: that fingerprint and the camera settings),
so a keypoint correction re-runs from the HMM on.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import os
import shutil
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..camera.features import working_size
from ..camera.motion import CameraMotion, estimate_motion, sampled_motion, saved_key
from ..config import TrackConfig
from ..errors import NoPersonError
from ..keypoints.detections import Detections
from ..keypoints.skeleton import JOINT_NAMES
from ..keypoints.temporal import Track, refine
from ..keypoints.tracker import detect_clip
from ..overlay import draw_skeleton
from ..progress import Progress, as_progress
from ..video import VideoInfo, VideoWriter, check_range, iter_frames, prefetch, probe_video
from ..workdir import WorkDir, as_workdir


def warn(msg: str) -> None:
    """A one-line warning on stderr."""
    print(f"mosculp: warning: {msg}", file=sys.stderr)


def processing_size(width: int, height: int, max_side: int) -> tuple[int, int]:
    """(width, height) px the frames are processed at: the same, or scaled so the longest side is
    ``max_side`` (even sizes)."""
    k = max_side / max(width, height)
    if k >= 1.0:
        return width, height
    return max(2, int(round(width * k / 2)) * 2), max(2, int(round(height * k / 2)) * 2)


def _scaled(frames, size: tuple[int, int]):
    """Frames resized to ``size`` (width, height) px, area-averaged."""
    import cv2
    for img in frames:
        yield cv2.resize(img, size, interpolation=cv2.INTER_AREA)


def fingerprint(info: VideoInfo, cfg: TrackConfig) -> str:
    """Identifies the input of the detection stage: the file(s), the range and the detector settings."""
    p = Path(info.path)
    files = sorted(p.iterdir()) if p.is_dir() else [p]
    stamp = [(f.name, f.stat().st_size, f.stat().st_mtime_ns) for f in files if f.is_file()]
    key = dict(path=os.path.abspath(info.path), files=stamp, start=cfg.start, end=cfg.end,
               detector=asdict(cfg.detector))
    return hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()


def probe_and_check(video, cfg: TrackConfig) -> VideoInfo:
    """The clip's facts, after checking the frame range (before any model is loaded or folder made)."""
    info = probe_video(video, image_fps=cfg.image_fps)
    check_range(video, cfg.start, cfg.end)
    if cfg.start >= info.num_frames:  # a header's count may be low: count the frames
        exact = info.num_frames if Path(video).is_dir() else sum(1 for _ in iter_frames(video))
        check_range(video, cfg.start, cfg.end, exact)
    return info


def cached_detections(wd: WorkDir, fp: str) -> Detections | None:
    """The detections in ``wd`` when they were made from the input ``fp`` identifies, else None."""
    if wd.detections.exists() and wd.detections_meta.exists():
        if json.loads(wd.detections_meta.read_text()).get("fingerprint") == fp:
            return Detections.load(wd.detections)
    return None


def detect(video, info: VideoInfo, wd: WorkDir, cfg: TrackConfig, progress: Progress) -> Detections:
    """BlazePose on every frame of the range; saved to ``wd.detections`` as it goes (spooled)."""
    total = (min(cfg.end, info.num_frames) if cfg.end else info.num_frames) - cfg.start
    frames = iter_frames(video, cfg.start, cfg.end, warn=warn)
    size = processing_size(info.width, info.height, cfg.max_side)
    if size != (info.width, info.height):
        warn(f"{video}: frames are {info.width}x{info.height}; processing them at {size[0]}x{size[1]} "
             f"(longest side {cfg.max_side} px)")
        frames = _scaled(frames, size)
    try:
        det = detect_clip(prefetch(frames), size, info.fps, cfg.detector, cfg.start,
                          progress.phase("detect", max(total, 1)), spool=wd.detections_spool)
    except NoPersonError as e:
        raise NoPersonError(f"{video}: {e}") from None
    finally:
        progress.close()
    det.save(wd.detections)
    shutil.rmtree(wd.detections_spool, ignore_errors=True)
    return Detections.load(wd.detections)


#: what a camera.npz holds: 2 adds a travelling camera's background corners (the fit weighs its turn with them)
CAMERA_FORMAT = 2


def camera_key(fp: str, cfg: TrackConfig) -> str:
    """Identifies the input of the camera estimate: the detections' fingerprint, the camera settings and
    :data:`CAMERA_FORMAT` (an older file is made again)."""
    key = dict(detections=fp, camera=asdict(cfg.camera), format=CAMERA_FORMAT)
    return hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()


def camera_motion(video, wd: WorkDir, cfg: TrackConfig, det: Detections, fp: str, progress: Progress) -> CameraMotion:
    """The camera's motion over the range (``wd.camera``): reused when made from the same detections and
    camera settings, else estimated from the frames (decoded again, as ``detect`` did) outside the person's
    masks; ``--camera static`` writes the static camera without looking. A sample of frame pairs comes
    first (:func:`~mosculp.camera.motion.sampled_motion`): when it shows a static camera beyond doubt,
    the whole estimate is not made."""
    key = camera_key(fp, cfg)
    if saved_key(wd.camera) == key:
        return wd.load_camera()
    T = len(det.present)
    if cfg.camera.mode == "static":
        cam = CameraMotion.static(T, det.image_size)
    else:
        size = working_size(det.image_size, cfg.camera.max_side)
        def frames():
            return prefetch(itertools.islice(iter_frames(video, cfg.start, cfg.end), T))
        try:
            cam = sampled_motion(frames(), lambda t: det.person_mask(t, size=size), T, det.image_size, cfg.camera,
                                 progress.phase("camera", max(T, 1)))
            if cam is None:
                masks = (det.person_mask(t, size=size) for t in range(T))
                cam = estimate_motion(frames(), masks, det.image_size, det.fps, cfg.camera,
                                      progress.phase("camera", max(T, 1)), start=cfg.start)
        finally:
            progress.close()
    cam.save(wd.camera, key=key)
    return cam


def run(workdir: WorkDir, config: TrackConfig, progress: Progress | None = None, *, video,
        clamp: dict[int, np.ndarray] | None = None) -> Track:
    """Video in, temporally clean 2D keypoints out (``mosculp track``).

    ``clamp``: frame (0-based within the range) -> ``(33, 2)`` px of joints known correct (NaN
    elsewhere). Raises :class:`~mosculp.errors.MosculpError` subclasses for bad input.
    """
    prog = as_progress(progress)
    info = probe_and_check(video, config)
    wd = as_workdir(workdir).make()
    times = {}
    fp = fingerprint(info, config)
    det = cached_detections(wd, fp)
    if det is None:
        t0 = time.perf_counter()
        det = detect(video, info, wd, config, prog)
        wd.detections_meta.write_text(json.dumps({"fingerprint": fp, "video": str(video)}))
        times["detect_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    cam = camera_motion(video, wd, config, det, fp, prog)
    times["camera_s"] = time.perf_counter() - t0
    for note in cam.notes:
        warn(note)
    t0 = time.perf_counter()
    trk = refine(det, config.temporal, clamp=clamp, progress=prog.phase("hmm", len(JOINT_NAMES)))
    prog.close()
    times["hmm_s"] = time.perf_counter() - t0
    trk.save(wd.keypoints)
    if config.overlay:
        t0 = time.perf_counter()
        write_overlay(video, trk, wd.overlay, prog.phase("overlay", trk.num_frames))
        prog.close()
        times["overlay_s"] = time.perf_counter() - t0
    wd.track_json.write_text(json.dumps(track_summary(info, trk, times, det, cam), indent=2))
    return trk


def write_overlay(video, trk: Track, path: Path, progress=None, max_side: int = 1280) -> None:
    """Re-decode the tracked range and draw the keypoints on it (H.264 mp4).

    Frames larger than ``max_side`` px are scaled down first: the overlay is for checking by
    eye, and encoding 1080p would cost more than tracking.
    """
    import cv2

    k = min(1.0, max_side / max(trk.image_size))
    size = (int(round(trk.image_size[0] * k)), int(round(trk.image_size[1] * k)))
    with VideoWriter(path, trk.fps, preset="ultrafast", crf=23) as w:
        for i, img in enumerate(prefetch(iter_frames(video, trk.start, trk.start + trk.num_frames))):
            if (img.shape[1], img.shape[0]) != size:
                img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
            if trk.present[i]:
                img = draw_skeleton(img, trk.keypoints[i] * k, trk.confidence[i])
            w.write(img)
            if progress:
                progress(i + 1)


def turn_summary(det: Detections) -> dict:
    """Where the person was upside down or on a side: ``turned_detections`` (frame -> degrees
    the detector needed the frame turned to find them, only frames found turned) and
    ``upside_down_frames`` (frames whose landmark crop is turned more than 90 degrees)."""
    turned = {str(int(t) + det.start): int(round(float(d))) for t, d in enumerate(det.turn) if np.isfinite(d) and d}
    rot = det.crop_rotation()
    upside = np.nonzero(det.present & (np.abs(np.nan_to_num(rot)) > 90))[0]
    return {"turned_detections": turned, "upside_down_frames": [int(i) + det.start for i in upside]}


def track_summary(info: VideoInfo, trk: Track, times: dict, det: Detections | None = None,
                  camera: CameraMotion | None = None) -> dict:
    """The JSON summary of a track: clip facts, how many frames have a person, per-joint confidence,
    (given the detections) the frames where the person was found turned (:func:`turn_summary`) and
    (given it) the camera's motion (:meth:`~mosculp.camera.motion.CameraMotion.summary`)."""
    present = trk.present
    return {
        "video": str(Path(info.path).resolve()) if Path(info.path).exists() else info.path,
        "width": trk.image_size[0], "height": trk.image_size[1], "fps": trk.fps, "rotation": info.rotation,
        "start": trk.start, "frames": trk.num_frames,
        "frames_with_person": int(present.sum()),
        "absent_frames": [int(i) + trk.start for i in np.nonzero(~present)[0]],
        **(turn_summary(det) if det is not None else {}),
        "swap_fixes": {g: int(n) for g, n in zip(("face", "arms", "legs"), trk.swapped.sum(0))},
        "interpolated_joint_frames": int(trk.interpolated.sum()),
        "mean_confidence": {n: round(float(trk.confidence[present, j].mean()), 3) if present.any() else 0.0
                            for j, n in enumerate(JOINT_NAMES)},
        "seconds": {k: round(v, 2) for k, v in times.items()},
        "temporal": trk.config,
        **({"camera": camera.summary(trk.start)} if camera is not None else {}),
    }
