"""The work folder: where every artifact of a job lives, how each is loaded, and the run record.

One :class:`WorkDir` names every file the stages write, so no other module spells a file name.
The run record (``run.json``) keeps, per finished stage, a short hash of everything its
artifact was made from (the earlier stage's hash and the stage's settings); a stage whose
hash matches and whose artifact exists is up to date. Changing a stage's settings makes it
and every later stage stale (:meth:`WorkDir.invalidate`).

A record from an older mosculp (no ``version``) is not trusted: its stages count as not done
and run again (the detections are still reused when the video and detector are the same).
"""
from __future__ import annotations

import hashlib
import json
from contextlib import contextmanager
from dataclasses import asdict, is_dataclass
from pathlib import Path

from .errors import MosculpError

#: the stages in the order a run makes them: the still and the videos before the print files
STAGES = ("track", "fit", "sculpt", "render", "print")
#: the stage each one is made from (render and print both from the sculpture, so a restyle keeps the print)
MADE_FROM = {"track": None, "fit": "track", "sculpt": "fit", "render": "sculpt", "print": "sculpt"}
RECORD_VERSION = 2
# what to run to make each stage's artifact (for the "not found" message)
_MAKE = {"track": "mosculp track VIDEO -o {wd}", "fit": "mosculp fit {wd}", "sculpt": "mosculp sculpt {wd}",
         "render": "mosculp render {wd}", "print": "mosculp sculpt {wd}"}


def upstream(stage: str) -> tuple[str, ...]:
    """``stage`` and every stage it is made from, first to last (render: track, fit, sculpt, render)."""
    chain = [stage]
    while MADE_FROM[chain[-1]] is not None:
        chain.append(MADE_FROM[chain[-1]])
    return tuple(reversed(chain))


def downstream(stage: str) -> tuple[str, ...]:
    """The stages made, directly or not, from ``stage`` (not itself), in :data:`STAGES` order."""
    return tuple(s for s in STAGES if s != stage and stage in upstream(s))


def content_key(obj) -> str:
    """A short, stable hash (12 hex digits) of ``obj``: dataclasses as dicts, paths with their
    size and modification time, anything else JSON or its repr."""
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
    return hashlib.sha1(json.dumps(norm(obj), sort_keys=True).encode()).hexdigest()[:12]


class WorkDir:
    """A job's folder and the path of each artifact in it (nothing is created until asked)."""

    def __init__(self, root):
        self.root = Path(root)

    def __repr__(self) -> str:
        return f"WorkDir({str(self.root)!r})"

    def __fspath__(self) -> str:
        return str(self.root)

    def make(self) -> "WorkDir":
        """Create the folder (and its parents); returns self."""
        self.root.mkdir(parents=True, exist_ok=True)
        return self

    # --- track: video -> detections -> keypoints
    @property
    def detections(self) -> Path:
        """BlazePose's outputs per frame (:class:`~mosculp.keypoints.detections.Detections`)."""
        return self.root / "detections.npz"

    @property
    def detections_meta(self) -> Path:
        """The detections' fingerprint: which video, range and detector settings they come from."""
        return self.root / "detections.json"

    @property
    def detections_spool(self) -> Path:
        """Heatmaps and masks on their way to ``detections.npz`` (removed after)."""
        return self.root / "detections.spool"

    @property
    def camera(self) -> Path:
        """The camera's rotation and focal per frame (:class:`~mosculp.camera.motion.CameraMotion`)."""
        return self.root / "camera.npz"

    @property
    def keypoints(self) -> Path:
        """The temporally refined keypoints (:class:`~mosculp.keypoints.temporal.Track`)."""
        return self.root / "keypoints.npz"

    @property
    def keypoints_json(self) -> Path:
        """The keypoints as JSON for the web app's correction window."""
        return self.root / "keypoints.json"

    @property
    def track_json(self) -> Path:
        """The track's summary: clip facts, frames with a person, swap repairs, timings."""
        return self.root / "track.json"

    @property
    def overlay(self) -> Path:
        """The keypoints drawn on the video."""
        return self.root / "overlay.mp4"

    # --- fit: keypoints -> body over time
    @property
    def body(self) -> Path:
        """The fitted body over time (:class:`~mosculp.body.fit.BodyFit`)."""
        return self.root / "body.npz"

    @property
    def body_glb(self) -> Path:
        """The fitted body as a skinned, animated glTF."""
        return self.root / "body.glb"

    @property
    def body_bvh(self) -> Path:
        """The fitted motion as BVH (free bones, metres, Y up, floor at zero)."""
        return self.root / "body.bvh"

    @property
    def fit_json(self) -> Path:
        """The fit's statistics: iterations, losses, times, device."""
        return self.root / "fit.json"

    # --- sculpt: body -> sculpture
    @property
    def sculpture_dir(self) -> Path:
        return self.root / "sculpture"

    @property
    def sculpture_json(self) -> Path:
        """The sculpture's summary: parts, span, samples, print checks, files."""
        return self.sculpture_dir / "sculpture.json"

    @property
    def display(self) -> Path:
        """The per-part display meshes the renderer draws."""
        return self.sculpture_dir / "display.npz"

    def sculpture_file(self, fmt: str) -> Path:
        """The sculpture as ``fmt`` (stl, 3mf, obj, ply, glb)."""
        return self.sculpture_dir / f"sculpture.{fmt}"

    @property
    def solid(self) -> Path:
        """The sculpture's solid (voxel occupancy, its grid and surface): what the print stage reads."""
        return self.sculpture_dir / "solid.npz"

    @property
    def print_json(self) -> Path:
        """The print stage's summary: checks of the written print files, bed, orientation, files."""
        return self.sculpture_dir / "print.json"

    @property
    def collection_glb(self) -> Path:
        """The "collection of humans": bodies along the sweep."""
        return self.sculpture_dir / "collection.glb"

    # --- render: sculpture -> images and videos
    @property
    def render_dir(self) -> Path:
        return self.root / "render"

    @property
    def render_json(self) -> Path:
        """The render's settings, timings and checks."""
        return self.render_dir / "render.json"

    def output(self, name: str) -> Path:
        """A render output by its name: still, video, scene, turntable."""
        files = {"still": "still.png", "video": "growing.mp4", "scene": "scene.png", "turntable": "turntable.mp4"}
        return self.render_dir / files[name]

    def video_part(self, k: int) -> Path:
        """The growing video's ``k``-th range of frames, made by a Ray task and joined into
        :meth:`output` ("video") (removed once joined)."""
        return self.render_dir / f"growing.part{k:03d}.mp4"

    @property
    def still_layers(self) -> Path:
        """The still's depth, part and person layers (for checks and the preview)."""
        return self.render_dir / "still_layers.npz"

    @property
    def still_inputs(self) -> Path:
        """What the still needs that the sculpture does not change (plate, keyframe people, time
        tags: :class:`~mosculp.render.outputs.StillInputs`), made beside the sculpt stage in a run."""
        return self.render_dir / "still_inputs.npz"

    @property
    def keyframes_cache(self) -> tuple[Path, Path]:
        """The background plate and keyframe people (npz) and the key they were made from (json)."""
        return self.render_dir / "keyframes.npz", self.render_dir / "keyframes.json"

    @property
    def preview_cache(self) -> Path:
        """The rendering window's prepared state (:meth:`mosculp.render.preview.Preview.save`)."""
        return self.render_dir / "preview.npz"

    @property
    def plate_cache(self) -> tuple[Path, Path]:
        """The still's clean background plate (png) and the key it was made from (json)."""
        return self.render_dir / "plate.png", self.render_dir / "plate.json"

    # --- the stages
    @property
    def record_path(self) -> Path:
        return self.root / "run.json"

    def artifact(self, stage: str) -> Path:
        """The file whose presence marks ``stage`` finished."""
        return {"track": self.keypoints, "fit": self.body, "sculpt": self.solid,
                "render": self.render_json, "print": self.print_json}[stage]

    def require(self, stage: str) -> Path:
        """``stage``'s artifact, or a one-line :class:`MosculpError` saying what to run first."""
        p = self.artifact(stage)
        if not p.exists():
            raise MosculpError(f"{p} not found: run `{_MAKE[stage].format(wd=self.root)}` first")
        return p

    def load_track(self):
        """The keypoints (:class:`~mosculp.keypoints.temporal.Track`); one-line errors for a missing or foreign file."""
        from .keypoints.temporal import Track
        p = self.require("track")
        try:
            return Track.load(p)
        except Exception as e:  # a truncated or foreign file
            raise MosculpError(f"{p}: not a keypoints file from `mosculp track` ({e})") from None

    def load_camera(self):
        """The camera's motion (:class:`~mosculp.camera.motion.CameraMotion`); one-line errors for a missing or
        foreign file."""
        from .camera.motion import CameraMotion
        p = self.camera
        if not p.exists():
            raise MosculpError(f"{p} not found: run `{_MAKE['track'].format(wd=self.root)}` first")
        try:
            return CameraMotion.load(p)
        except Exception as e:
            raise MosculpError(f"{p}: not a camera file from `mosculp track` ({e})") from None

    def load_body(self):
        """The fitted body (:class:`~mosculp.body.fit.BodyFit`); one-line errors for a missing or foreign file."""
        from .body.fit import BodyFit
        p = self.require("fit")
        try:
            return BodyFit.load(p)
        except Exception as e:
            raise MosculpError(f"{p}: not a body file from `mosculp fit` ({e})") from None

    def load_json(self, path: Path) -> dict:
        """A JSON artifact; a one-line error when it is missing or unreadable."""
        try:
            return json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise MosculpError(f"{path} not found") from None
        except ValueError as e:
            raise MosculpError(f"{path}: not readable JSON ({e})") from None

    # --- the run record
    def record(self) -> dict[str, str]:
        """``{stage: key}`` of the finished stages ({} when none, or the record is from an older mosculp)."""
        p = self.record_path
        try:
            rec = json.loads(p.read_text()) if p.exists() else {}
        except ValueError:
            return {}
        if not isinstance(rec, dict) or rec.get("version") != RECORD_VERSION:
            return {}
        return dict(rec.get("stages", {}))

    def is_legacy(self) -> bool:
        """Whether ``run.json`` was written by an older mosculp (its stages then run again)."""
        p = self.record_path
        try:
            rec = json.loads(p.read_text()) if p.exists() else None
        except ValueError:
            return True
        return rec is not None and (not isinstance(rec, dict) or rec.get("version") != RECORD_VERSION)

    def ready(self) -> dict[str, str]:
        """``{output name: file relative to the folder}`` of the results a run has finished so far,
        in the order they were made (a stage's results are listed as each is written, before the
        stage ends: the still before the growing video)."""
        p = self.record_path
        try:
            rec = json.loads(p.read_text()) if p.exists() else {}
        except ValueError:
            return {}
        return dict(rec.get("ready", {})) if isinstance(rec, dict) and rec.get("version") == RECORD_VERSION else {}

    @contextmanager
    def _record_lock(self):
        """The run record's read-modify-write held against other processes (the print stage runs
        in one beside the render, :func:`mosculp.pipeline.stage_events`): an exclusive lock on
        ``run.json.lock`` where the OS has ``flock``."""
        self.make()
        try:
            import fcntl
        except ImportError:                                   # (no flock: one writer at a time is assumed)
            yield
            return
        with open(self.root / "run.json.lock", "a") as f:
            fcntl.flock(f, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    def mark_ready(self, name: str, path: Path) -> None:
        """Record the result ``name`` (a file in the folder) as finished (:meth:`ready`)."""
        with self._record_lock():
            ready = self.ready()
            ready.pop(name, None)
            ready[name] = Path(path).relative_to(self.root).as_posix()
            self._write_record(self.record(), ready)

    def _write_record(self, stages: dict[str, str], ready: dict[str, str] | None = None) -> None:
        self.make()
        ready = self.ready() if ready is None else ready
        tmp = self.record_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps({"version": RECORD_VERSION, "stages": stages, "ready": ready}, indent=1))
        tmp.replace(self.record_path)

    def up_to_date(self, stage: str, key: str) -> bool:
        """Whether ``stage``'s artifact exists and was made from inputs with this key."""
        return self.record().get(stage) == key and self.artifact(stage).exists()

    def mark_started(self, stage: str) -> None:
        """``stage`` runs again: it and the stages made from it are no longer done, and their
        results no longer ready."""
        gone = {stage, *downstream(stage)}
        with self._record_lock():
            stages = {s: k for s, k in self.record().items() if s not in gone}
            ready = {n: p for n, p in self.ready().items() if _stage_of_output(n) not in gone}
            self._write_record(stages, ready)

    def mark_done(self, stage: str, key: str) -> None:
        """Record ``stage`` as made from ``key``; the stages made from it become stale."""
        gone = downstream(stage)
        with self._record_lock():
            rec = {s: k for s, k in self.record().items() if s not in gone}
            rec[stage] = key
            self._write_record(rec, {n: p for n, p in self.ready().items() if _stage_of_output(n) not in gone})

    def invalidate(self, after: str | None = None) -> None:
        """Forget the stages made from ``after`` (all of them when None); their files stay until remade."""
        keep = upstream(after) if after else ()
        with self._record_lock():
            self._write_record({s: k for s, k in self.record().items() if s in keep},
                               {n: p for n, p in self.ready().items() if _stage_of_output(n) in keep})


#: the results :meth:`WorkDir.mark_ready` lists, by the stage that makes them
OUTPUT_STAGES = {"still": "render", "video": "render", "scene": "render", "turntable": "render",
                 "print": "print", "view": "print"}


def _stage_of_output(name: str) -> str:
    return OUTPUT_STAGES.get(name, "render")


def as_workdir(workdir) -> WorkDir:
    """A :class:`WorkDir` from a path or a WorkDir."""
    return workdir if isinstance(workdir, WorkDir) else WorkDir(workdir)
