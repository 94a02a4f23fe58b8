"""Stage ``fit``: 2D keypoints over time -> the 3D body over time (Anny), a camera and a floor.

Reads ``keypoints.npz``; writes ``body.npz`` (:class:`~mosculp.body.fit.BodyFit`), ``body.glb``
(a skinned, animated glTF, one key per frame), ``body.bvh`` (the motion of the free bones as
BVH, metres, Y up, floor at zero) and ``fit.json`` (iterations, losses, times: the fit's wall-clock
``seconds`` and ``cpu_seconds``, and ``body_seconds`` to build the body model).
"""
from __future__ import annotations

import dataclasses
import json
import time

import numpy as np

from ..config import FitConfig
from ..errors import MosculpError
from ..progress import Progress, as_progress
from ..workdir import WorkDir, as_workdir


def run(workdir: WorkDir, config: FitConfig, progress: Progress | None = None, body=None, cluster=None):
    """Fit the body to ``workdir``'s keypoints; returns the :class:`~mosculp.body.fit.BodyFit`.

    ``body``: an :class:`~mosculp.body.model.Body` already built on the config's device (saves
    building Anny again when one process runs several fits). ``cluster``: a
    :class:`~mosculp.config.ClusterConfig`; when it asks for Ray, the windows of a clip longer
    than ``config.window`` frames after the first are fitted as Ray tasks (:mod:`mosculp.cluster`)."""
    from ..body.bvh import write_bvh
    from ..body.fit import resolve_device
    from ..body.gltf import write_glb
    from ..body.model import shared_body

    cfg = dataclasses.replace(config, device=resolve_device(config.device))
    workdir = as_workdir(workdir)
    trk = workdir.load_track()
    motion = camera_motion(workdir, trk)
    t0 = time.perf_counter()
    body = body if body is not None else shared_body(cfg.device)       # (the later stages reuse it)
    body_seconds = time.perf_counter() - t0      # the first run on a machine builds Anny's cache (1-2 min)
    # CPU seconds beside the wall-clock ones: on a shared machine the wall clock alone cannot tell a slow fit
    # from a busy machine (issue 21: a 94-frame fit took 326 s of wall clock and 20 s of CPU under load)
    c0 = time.process_time()
    lines, lines_note = scene_lines_of(workdir, trk, cfg) if motion is None else (None, "the camera moves")
    result = fit_in_camera(workdir, trk, motion, cfg, progress, body, cluster, lines)
    result.stats["scene_lines"] = lines.summary() if lines is not None else {"skipped": lines_note}
    if motion is not None and motion.kind == "moving" and motion.background is not None:
        # is the estimated turn a turn, or the travel's parallax? fit with the travel alone too, keep the one
        # whose cameras explain the background better
        from ..camera.turns import turn_or_travel
        straight = dataclasses.replace(motion, rotation=np.repeat(np.eye(3)[None], motion.num_frames, 0))
        other = fit_in_camera(workdir, trk, straight, cfg, progress, body, cluster)
        other.stats["scene_lines"] = result.stats["scene_lines"]
        keep, turns = turn_or_travel(motion.background, motion.rotation, result.camera_centre,
                                     other.camera_centre, motion.focal, motion.principal)
        seconds = (float(result.stats["seconds"]), float(other.stats["seconds"]))
        result = result if keep else other
        result.stats["camera"]["turns"] = dict(turns, kept=bool(keep), fit_seconds=list(seconds))
        result.stats["seconds"] = sum(seconds)            # both fits: what `mosculp fit` took
    cpu_seconds = time.process_time() - c0
    result.save(workdir.body, body)
    t0 = time.perf_counter()
    glb = write_glb(workdir.body_glb, body, result)
    glb_seconds = time.perf_counter() - t0
    bvh = write_bvh(workdir.body_bvh, body, result)
    stats = dict(result.stats, cpu_seconds=cpu_seconds, body_seconds=body_seconds, glb=glb,
                 glb_seconds=glb_seconds, bvh=bvh, device=cfg.device)
    workdir.fit_json.write_text(json.dumps(stats, indent=2, default=float))
    return result


def fit_in_camera(workdir: WorkDir, track, motion, cfg: FitConfig, progress, body, cluster, lines=None):
    """:func:`~mosculp.body.fit.fit_body` of ``track`` seen by ``motion``'s cameras (None: the
    one camera): a camera that turns is fitted in the reference camera's frame, its keypoints
    moved there, then each frame's camera is recorded (:func:`with_camera_motion`). ``lines``:
    the scene's straight lines for the floor (:func:`scene_lines_of`)."""
    from ..body.fit import fit_body
    from ..cluster import task_mapper
    if motion is not None:                   # a camera that turns: fit in the reference camera's frame
        from ..body.moving import track_in_reference
        f_ref = float(motion.focal[motion.reference])
        track = track_in_reference(track, motion.rotation, motion.focal, f_ref)
        cfg = dataclasses.replace(cfg, focal_px=f_ref)
    prog = as_progress(progress)
    mapper = task_mapper(cluster) if track.num_frames > cfg.window else None
    try:
        result = fit_body(track, cfg, progress=prog, body=body, visibility=limb_visibility(workdir, track, cfg),
                          map_windows=mapper, lines=lines)
    finally:
        prog.close()
        if mapper is not None:
            mapper.close()
    return result if motion is None else with_camera_motion(result, motion)


#: frames read for the scene's lines: this many, spread over at most LINE_SPAN frames of the track
LINE_FRAMES, LINE_SPAN = 9, 600


def scene_lines_of(workdir: WorkDir, track, cfg: FitConfig):
    """The scene's straight lines (:func:`mosculp.camera.lines.scene_lines`) from the video of a
    camera that stands still: the median of :data:`LINE_FRAMES` of the track's frames, the
    person's boxes left out, seen by the camera the fit assumes -> (SceneLines or None, why none)."""
    from ..body.fit import Camera
    from ..camera.lines import person_boxes, scene_lines
    from ..video import iter_frames
    if not cfg.scene_lines:
        return None, "off"
    meta = workdir.load_json(workdir.track_json) if workdir.track_json.exists() else {}
    video = meta.get("video")
    if not video:
        return None, "no video recorded in track.json"
    T = min(track.num_frames, LINE_SPAN)
    pick = set(np.unique(np.linspace(0, T - 1, min(T, LINE_FRAMES)).round().astype(int)).tolist())
    frames = []
    try:
        for i, img in enumerate(iter_frames(video, int(track.start), int(track.start) + T)):
            if i in pick:
                frames.append(img)
    except Exception as e:                     # a moved or damaged video: the body alone decides the floor
        return None, f"the video could not be read ({type(e).__name__})"
    W, H = (int(v) for v in track.image_size)
    frames = [f for f in frames if f.shape[:2] == (H, W)]
    if not frames:
        return None, "the video's frames are not the track's size"
    idx = sorted(pick)[:len(frames)]
    person = person_masks_of(workdir, track, idx)
    if person is None:
        person = person_boxes(np.where(track.present[idx, None, None], track.keypoints[idx], np.nan), (W, H))
    return scene_lines(np.stack(frames), person, Camera.default(W, H, cfg.focal_px).K), ""


def person_masks_of(workdir: WorkDir, track, frames: list[int]):
    """(F, H, W) bool: the detections' person masks of the track's ``frames``, grown by 2 % of the
    image's diagonal (hair, loose clothes, the mask's soft edge); None without detections of the
    track's frames."""
    import cv2

    from ..keypoints.detections import Detections
    if not workdir.detections.exists():
        return None
    det = Detections.load(workdir.detections)
    if len(det.present) != track.num_frames or tuple(det.image_size) != tuple(int(v) for v in track.image_size):
        return None
    grow = 2 * int(0.01 * np.hypot(*det.image_size)) + 1
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (grow, grow))
    return np.stack([cv2.dilate(det.person_mask(t).astype(np.uint8), k).astype(bool) for t in frames])


def limb_visibility(workdir: WorkDir, track, cfg: FitConfig):
    """(T, 33) BlazePose's landmark visibility under the track's labels, for the limb depth
    choice's occlusion cues (:mod:`mosculp.body.limbdepth`); None when it is off or the
    detections are not there (or not the track's frames)."""
    from ..body import limbdepth
    if not limbdepth.parse_cues(cfg.limb_depth) or not workdir.detections.exists():
        return None
    with np.load(workdir.detections) as z:
        vis = z["landmarks"][:, :, 3]
    return limbdepth.track_visibility(vis, track.swapped) if len(vis) == track.num_frames else None


def camera_motion(workdir: WorkDir, track):
    """The track stage's :class:`~mosculp.camera.motion.CameraMotion` when the camera turns
    (None when it is static or was not estimated), at the track's image size."""
    if not workdir.camera.exists():
        return None
    motion = workdir.load_camera()
    if motion.is_static:
        return None
    if tuple(motion.image_size) != tuple(track.image_size):
        raise MosculpError(f"{workdir.camera}: camera motion is for {motion.image_size} px frames, the keypoints "
                           f"for {track.image_size}: run `mosculp track` again")
    return motion


def with_camera_motion(result, motion):
    """``result`` (fitted in the reference camera) with each frame's camera recorded and its
    reprojected keypoints back in each frame's own pixels."""
    from ..body.moving import reference_to_frames
    f_ref = float(motion.focal[motion.reference])
    result.reprojected = reference_to_frames(result.reprojected, motion.rotation, motion.focal,
                                             (result.camera.width, result.camera.height), f_ref)
    result.camera_rotation = np.asarray(motion.rotation, np.float32)
    result.camera_focal = np.asarray(motion.focal, np.float32)
    result.stats["camera"] = {"kind": motion.kind, "reference": int(motion.reference), "focal_px": f_ref}
    if motion.kind == "moving":
        result = with_camera_travel(result, int(motion.reference))
    return result


def with_camera_travel(result, reference: int):
    """``result`` (fitted in the reference camera's frame under a camera that travels) moved into
    the world: the camera's path from the resting feet (:func:`~mosculp.body.odometry.camera_travel`)
    is added to the body's translation and keypoints and recorded as ``camera_centre``; what each
    frame's camera sees (``reprojected``) is unchanged."""
    from ..body.odometry import camera_travel, to_camera_axes
    wfc = result.world_from_camera
    W = result.keypoints3d.astype(np.float64) @ wfc[:3, :3].T + wfc[:3, 3]
    travel = camera_travel(W, result.fps, reference)
    c = to_camera_axes(travel.centre, wfc)
    result.translation = (result.translation + c).astype(result.translation.dtype)
    result.keypoints3d = (result.keypoints3d + c[:, None]).astype(result.keypoints3d.dtype)
    result.camera_centre = c.astype(np.float32)
    result.stats["camera"].update(travel_m=travel.length_m, travel_displacement_m=travel.displacement_m,
                                  travel_steps=travel.steps)
    return result
