"""The downloadable files of a job: a fixed list of names, each a file of the work folder.

No name from the client is ever joined to a path: ``/api/jobs/{id}/files/{name}`` looks
``name`` up here and serves the mapped file or answers 404. The files' paths come from
:class:`mosculp.workdir.WorkDir`, the one place that names them.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..workdir import WorkDir

#: file suffix -> the media type a download is served with
MEDIA_TYPES = {".bvh": "application/octet-stream", ".png": "image/png", ".mp4": "video/mp4", ".stl": "model/stl", ".3mf": "model/3mf",
               ".glb": "model/gltf-binary", ".npz": "application/octet-stream", ".json": "application/json"}
_W = WorkDir("")      # paths relative to the work folder


@dataclass(frozen=True)
class Artifact:
    """One download: its name, its file (relative to the work folder), the stage that writes it, what it is."""
    name: str
    path: str
    stage: str
    what: str

    @property
    def media_type(self) -> str:
        """The media type it is served with, by the download name's suffix."""
        return MEDIA_TYPES[Path(self.name).suffix]


def _made_by(stage: str, *rows: tuple[Path, str], name: str | None = None) -> dict[str, Artifact]:
    """The downloads of one stage from ``(file, what)`` rows, each named as its file (or ``name``:
    another view of the file, such as the keypoints as JSON)."""
    return {(name or f.name): Artifact(name or f.name, f.as_posix(), stage, what) for f, what in rows}


#: download name -> its :class:`Artifact`
ARTIFACTS: dict[str, Artifact] = {
    **_made_by("render", (_W.output("still"), "the sculpture in the video (still)"),
               (_W.output("video"), "the video with the sculpture growing"),
               (_W.output("scene"), "the sculpture in a synthetic scene"),
               (_W.output("turntable"), "the sculpture on a turntable")),
    **_made_by("print", (_W.sculpture_file("stl"), "printable mesh (mm)"),
               (_W.sculpture_file("3mf"), "printable mesh (3MF)"),
               (_W.sculpture_file("glb"), "the sculpture, a mesh per part"),
               (_W.collection_glb, "the collection of humans")),
    **_made_by("fit", (_W.body_glb, "the fitted body, animated"),
               (_W.body_bvh, "the fitted motion (BVH, metres, Y up)"), (_W.body, "body parameters per frame")),
    **_made_by("track", (_W.keypoints, "2D keypoints per frame")),
    **_made_by("track", (_W.keypoints, "2D keypoints per frame (JSON)"), name="keypoints.json"),
}


def artifact_path(workdir: Path, name: str) -> Path | None:
    """Download name -> its file in ``workdir`` when listed and present, else None."""
    entry = ARTIFACTS.get(name)
    if entry is None:
        return None
    p = Path(workdir) / entry.path
    return p if p.is_file() else None


def stage_of(name: str) -> str:
    """The stage that writes a download (track, fit, sculpt, render, print)."""
    return ARTIFACTS[name].stage


def available(workdir: Path, finished: set[str] | None = None) -> list[dict]:
    """The listed artifacts present in ``workdir`` (and, given ``finished`` stages, made by one
    of them or listed ready in the run record, as the still is while the video renders: a file
    being rewritten is not offered): name, bytes, media type, description."""
    out = []
    ready = set(WorkDir(workdir).ready().values())
    for name, a in ARTIFACTS.items():
        p = Path(workdir) / a.path
        if p.is_file() and (finished is None or a.stage in finished or a.path in ready):
            out.append({"name": name, "bytes": p.stat().st_size, "type": a.media_type, "what": a.what})
    return out


def _nan_to_none(a: np.ndarray) -> list:
    """Float array -> nested lists rounded to 0.01, None where NaN (JSON has no NaN)."""
    a = np.asarray(a, float)
    if a.ndim > 1:
        return [_nan_to_none(x) for x in a]
    return [round(float(x), 2) if np.isfinite(x) else None for x in a]


def keypoints_json(workdir: Path, frame: int | None = None) -> dict:
    """``keypoints.npz`` -> JSON-ready dict: ``keypoints`` (T x 33 x 2 px, None when absent),
    ``confidence`` (T x 33), ``present`` (T), ``joints`` (33 names), ``edges`` (skeleton lines), ``image_size`` [W, H],
    ``fps``, ``start`` (first frame of the range in the video). ``frame``: only that frame
    (0-based within the range), with lists of one."""
    from ..keypoints.skeleton import EDGES, JOINT_NAMES
    from ..keypoints.temporal import Track
    trk = Track.load(WorkDir(workdir).keypoints)
    sl = slice(None) if frame is None else slice(frame, frame + 1)
    return {"frames": int(trk.num_frames), "start": int(trk.start), "fps": float(trk.fps),
            "image_size": [int(x) for x in trk.image_size], "joints": list(JOINT_NAMES),
            "edges": [[int(a), int(b)] for a, b in EDGES],
            "keypoints": _nan_to_none(trk.keypoints[sl]), "confidence": _nan_to_none(trk.confidence[sl]),
            "present": [bool(x) for x in trk.present[sl]]}
