"""The stages of mosculp, their artifacts on disk, and caching.

Stage ``track``: video -> ``detections.npz`` (BlazePose per frame) ->
``keypoints.npz`` (temporally refined) + ``track.json`` (summary) +
``overlay.mp4``. A re-run with the same video and frame range reuses
``detections.npz``, so a keypoint correction re-runs from the HMM on.
"""
from __future__ import annotations

import copy
import hashlib
import json
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import NoPersonError
from .keypoints.blazepose import DetectorConfig
from .keypoints.detections import Detections
from .keypoints.skeleton import JOINT_NAMES
from .keypoints.temporal import TemporalConfig, Track, refine
from .keypoints.tracker import detect_clip
from .overlay import draw_skeleton
from .video import VideoInfo, VideoWriter, check_range, iter_frames, prefetch, probe_video


@dataclass
class TrackConfig:
    """Settings of ``mosculp track``: frame range, detector, temporal model, overlay."""

    start: int = 0
    end: int | None = None  # exclusive; None: to the end
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    temporal: TemporalConfig = field(default_factory=TemporalConfig)
    overlay: bool = True
    image_fps: float = 30.0  # frame rate given to a folder of images
    max_side: int = 3840  # larger frames (8K) are processed scaled down to this longest side, px


class Progress:
    """A tqdm bar per phase on stderr, or a callback ``fn(phase, done, total)``."""

    def __init__(self, fn: Callable[[str, int, int], None] | bool | None = True):
        self.fn = fn
        self._bar = None

    def phase(self, name: str, total: int):
        self.close()
        self._name, self._total = name, total
        if self.fn is True:
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=name, unit={"hmm": "joint"}.get(name, "iter" if name.startswith("fit") else
                                                       "part" if name.startswith("sculpt") else "frame"),
                             file=sys.stderr, dynamic_ncols=True, leave=True, mininterval=0.5)
        return self

    def __call__(self, done: int):
        if self._bar is not None:
            self._bar.update(min(done, self._total) - self._bar.n)
        elif callable(self.fn):
            self.fn(self._name, done, self._total)

    def close(self):
        if self._bar is not None:
            self._bar.close()
            self._bar = None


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


def _fingerprint(info: VideoInfo, cfg: TrackConfig) -> str:
    """Identifies the input of the detection stage: the file(s), the range and the detector settings."""
    p = Path(info.path)
    files = sorted(p.iterdir()) if p.is_dir() else [p]
    stamp = [(f.name, f.stat().st_size, f.stat().st_mtime_ns) for f in files if f.is_file()]
    key = dict(path=os.path.abspath(info.path), files=stamp, start=cfg.start, end=cfg.end,
               detector=asdict(cfg.detector))
    return hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()


def _warn(msg: str) -> None:
    print(f"mosculp: warning: {msg}", file=sys.stderr)


def track(video: str | os.PathLike, workdir: str | os.PathLike, config: TrackConfig | None = None,
          clamp: dict[int, np.ndarray] | None = None, progress=True) -> Track:
    """Video in, temporally clean 2D keypoints out (the ``mosculp track`` command).

    Writes into ``workdir``: ``detections.npz``, ``keypoints.npz`` (see
    :class:`~mosculp.keypoints.temporal.Track`), ``track.json`` and
    ``overlay.mp4``. ``clamp``: frame (0-based within the range) ->
    ``(33, 2)`` px of joints known correct (NaN elsewhere). Raises
    :class:`~mosculp.errors.MosculpError` subclasses for bad input.
    """
    cfg = config or TrackConfig()
    prog = Progress(progress)
    info = probe_video(video, image_fps=cfg.image_fps)
    check_range(video, cfg.start, cfg.end)
    if cfg.start >= info.num_frames:  # before loading models or making folders; a header's count may be low
        exact = info.num_frames if Path(video).is_dir() else sum(1 for _ in iter_frames(video))
        check_range(video, cfg.start, cfg.end, exact)
    out = Path(workdir)
    out.mkdir(parents=True, exist_ok=True)
    times = {}
    fp = _fingerprint(info, cfg)
    det_path = out / "detections.npz"
    meta_path = out / "detections.json"
    det = None
    if det_path.exists() and meta_path.exists():
        if json.loads(meta_path.read_text()).get("fingerprint") == fp:
            det = Detections.load(det_path)
    if det is None:
        t0 = time.perf_counter()
        total = (min(cfg.end, info.num_frames) if cfg.end else info.num_frames) - cfg.start
        frames = iter_frames(video, cfg.start, cfg.end, warn=_warn)
        size = processing_size(info.width, info.height, cfg.max_side)
        if size != (info.width, info.height):
            _warn(f"{video}: frames are {info.width}x{info.height}; processing them at {size[0]}x{size[1]} "
                  f"(longest side {cfg.max_side} px)")
            frames = _scaled(frames, size)
        spool = out / "detections.spool"        # heatmaps and masks go to disk as they are made
        try:
            det = detect_clip(prefetch(frames), size, info.fps, cfg.detector, cfg.start,
                              prog.phase("detect", max(total, 1)), spool=spool)
        except NoPersonError as e:
            raise NoPersonError(f"{video}: {e}") from None
        finally:
            prog.close()
        det.save(det_path)
        det = Detections.load(det_path)
        shutil.rmtree(spool, ignore_errors=True)
        meta_path.write_text(json.dumps({"fingerprint": fp, "video": str(video)}))
        times["detect_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    trk = refine(det, cfg.temporal, clamp=clamp, progress=prog.phase("hmm", len(JOINT_NAMES)))
    prog.close()
    times["hmm_s"] = time.perf_counter() - t0
    trk.save(out / "keypoints.npz")

    if cfg.overlay:
        t0 = time.perf_counter()
        write_overlay(video, trk, out / "overlay.mp4", prog.phase("overlay", trk.num_frames))
        prog.close()
        times["overlay_s"] = time.perf_counter() - t0

    summary = track_summary(info, trk, times)
    (out / "track.json").write_text(json.dumps(summary, indent=2))
    return trk


def write_overlay(video, trk: Track, path: Path, progress=None, max_side: int = 1280) -> None:
    """Re-decode the tracked range and draw the keypoints on it (H.264 mp4).

    Frames larger than ``max_side`` px are scaled down first: the overlay is
    for checking by eye, and encoding 1080p would cost more than tracking.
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


def track_summary(info: VideoInfo, trk: Track, times: dict) -> dict:
    """The JSON summary of a track: clip facts, how many frames have a person, per-joint confidence."""
    present = trk.present
    return {
        "video": str(Path(info.path).resolve()) if Path(info.path).exists() else info.path,
        "width": trk.image_size[0], "height": trk.image_size[1], "fps": trk.fps, "rotation": info.rotation,
        "start": trk.start, "frames": trk.num_frames,
        "frames_with_person": int(present.sum()),
        "absent_frames": [int(i) + trk.start for i in np.nonzero(~present)[0]],
        "swap_fixes": {g: int(n) for g, n in zip(("face", "arms", "legs"), trk.swapped.sum(0))},
        "interpolated_joint_frames": int(trk.interpolated.sum()),
        "mean_confidence": {n: round(float(trk.confidence[present, j].mean()), 3) if present.any() else 0.0
                            for j, n in enumerate(JOINT_NAMES)},
        "seconds": {k: round(v, 2) for k, v in times.items()},
        "temporal": trk.config,
    }


def fit(workdir: str | os.PathLike, config=None, progress=True):
    """2D keypoints in, 3D body over time out (the ``mosculp fit`` command).

    Reads ``workdir/keypoints.npz`` (from :func:`track`); writes ``body.npz``
    (:class:`~mosculp.body.fit.BodyFit`), ``body.glb`` (skinned, animated glTF,
    one key per frame) and ``fit.json`` (iterations, losses, times).
    """
    from .body.fit import FitConfig, fit_body, resolve_device
    from .body.gltf import write_glb
    from .body.model import Body
    from .errors import MosculpError

    cfg = config or FitConfig()
    cfg.device = resolve_device(cfg.device)
    out = Path(workdir)
    kp = out / "keypoints.npz"
    if not kp.exists():
        raise MosculpError(f"{kp} not found: run `mosculp track VIDEO -o {workdir}` first")
    try:
        trk = Track.load(kp)
    except Exception as e:  # a truncated or foreign file
        raise MosculpError(f"{kp}: not a keypoints file from `mosculp track` ({e})") from None
    prog = Progress(progress)
    body = Body(cfg.device)
    try:
        result = fit_body(trk, cfg, progress=prog, body=body)
    finally:
        prog.close()
    result.save(out / "body.npz", body)
    t0 = time.perf_counter()
    glb = write_glb(out / "body.glb", body, result)
    stats = dict(result.stats, glb=glb, glb_seconds=time.perf_counter() - t0, device=cfg.device)
    (out / "fit.json").write_text(json.dumps(stats, indent=2, default=float))
    return result


def _key(obj) -> str:
    """A stable text key of a stage's inputs (configs as dicts, paths with size and mtime)."""
    from dataclasses import asdict, is_dataclass

    def norm(o):
        if is_dataclass(o):
            return norm(asdict(o))
        if isinstance(o, dict):
            return {str(k): norm(v) for k, v in sorted(o.items(), key=lambda kv: str(kv[0]))}
        if isinstance(o, (list, tuple)):
            return [norm(v) for v in o]
        if isinstance(o, Path):
            st = o.stat() if o.exists() else None
            return [str(o.resolve()), st.st_size if st else None, st.st_mtime_ns if st else None]
        return o if isinstance(o, (int, float, str, bool, type(None))) else repr(o)
    return json.dumps(norm(obj), sort_keys=True)


STAGES = ("track", "fit", "sculpt", "render")


def stage_keys(video, tc: TrackConfig, fc, sc, rc) -> dict[str, str]:
    """Per stage, a key of everything its artifact depends on (its inputs' keys and its settings)."""
    keys = {"track": _key([Path(video), tc])}
    keys["fit"] = _key([keys["track"], fc])
    keys["sculpt"] = _key([keys["fit"], {k: v for k, v in asdict(sc).items() if k != "stats"}])
    keys["render"] = _key([keys["sculpt"], rc])
    return keys


def stage_artifact(workdir, stage: str) -> Path:
    """The file whose presence marks ``stage`` finished in ``workdir``."""
    wd = Path(workdir)
    return {"track": wd / "keypoints.npz", "fit": wd / "body.npz", "sculpt": wd / "sculpture" / "sculpture.json",
            "render": wd / "render" / "render.json"}[stage]


def _configs(track_config=None, fit_config=None, sculpt_config=None, render_config=None):
    from .body.fit import FitConfig
    from .render.stage import RenderConfig
    from .sculpture.build import SculptConfig
    tc = track_config or TrackConfig()
    tc.overlay = False
    return tc, fit_config or FitConfig(), sculpt_config or SculptConfig(), render_config or RenderConfig()


def _record(workdir) -> dict:
    p = Path(workdir) / "run.json"
    try:
        return json.loads(p.read_text()) if p.exists() else {}
    except ValueError:
        return {}


def up_to_date(video, workdir, stage: str, track_config=None, fit_config=None, sculpt_config=None,
               render_config=None) -> bool:
    """Whether ``stage`` and every stage before it have artifacts made from these inputs and settings."""
    keys = stage_keys(video, *_configs(track_config, fit_config, sculpt_config, render_config))
    rec = _record(workdir)
    for st in STAGES[:STAGES.index(stage) + 1]:
        if rec.get(st) != keys[st] or not stage_artifact(workdir, st).exists():
            return False
    return True


def run_stage(stage: str, video, workdir, track_config=None, fit_config=None, sculpt_config=None,
              render_config=None, progress=True) -> float | None:
    """Run one stage of :func:`run` in ``workdir`` unless it is up to date (then None); returns
    its seconds and records its key in ``workdir/run.json``. The earlier stages must be done."""
    from .render.stage import render
    from .sculpture.build import sculpt
    tc, fc, sc, rc = _configs(track_config, fit_config, sculpt_config, render_config)
    if up_to_date(video, workdir, stage, tc, fc, sc, rc):
        return None
    keys = stage_keys(video, tc, fc, sc, rc)           # before the stage: stages may fill in settings
    tc, fc, sc, rc = (copy.deepcopy(c) for c in (tc, fc, sc, rc))
    wd = Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if stage == "track":
        track(video, wd, tc, progress=progress)
    elif stage == "fit":
        fit(wd, fc, progress=progress)
    elif stage == "sculpt":
        sculpt(wd, sc, progress=progress)
    else:
        render(wd, rc, progress=progress)
    seconds = time.perf_counter() - t0
    rec = _record(wd)
    rec[stage] = keys[stage]
    for later in STAGES[STAGES.index(stage) + 1:]:
        rec.pop(later, None)                      # made from the old artifact: stale now
    (wd / "run.json").write_text(json.dumps(rec, indent=1))
    return seconds


def run(video, workdir, track_config=None, fit_config=None, sculpt_config=None, render_config=None,
        progress=True, log=print) -> dict:
    """The whole job (``mosculp run``): track, fit, sculpt and render, each stage skipped when
    its artifact is there and its inputs and settings are those it was made from (recorded in
    ``workdir/run.json``), so a re-run with another style only re-renders. A stage that fails
    leaves the earlier stages' artifacts in place. Returns {stage: seconds} of the stages run."""
    cfgs = _configs(track_config, fit_config, sculpt_config, render_config)
    times = {}
    for stage in STAGES:
        seconds = run_stage(stage, video, workdir, *cfgs, progress=progress)
        if seconds is None:
            log(f"mosculp: {stage}: up to date ({stage_artifact(workdir, stage).name})")
        else:
            times[stage] = seconds
    return times
