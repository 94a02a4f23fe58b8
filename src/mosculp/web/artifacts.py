"""The downloadable files of a job: a fixed list of names, each a path in the work folder.

No name from the client is ever joined to a path: ``/api/jobs/{id}/files/{name}`` looks
``name`` up here and serves the mapped file or answers 404.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

#: download name -> (path in the work folder, media type, what it is)
ARTIFACTS: dict[str, tuple[str, str, str]] = {
    "still.png": ("render/still.png", "image/png", "the sculpture in the video (still)"),
    "growing.mp4": ("render/growing.mp4", "video/mp4", "the video with the sculpture growing"),
    "scene.png": ("render/scene.png", "image/png", "the sculpture in a synthetic scene"),
    "turntable.mp4": ("render/turntable.mp4", "video/mp4", "the sculpture on a turntable"),
    "sculpture.stl": ("sculpture/sculpture.stl", "model/stl", "printable mesh (mm)"),
    "sculpture.3mf": ("sculpture/sculpture.3mf", "model/3mf", "printable mesh (3MF)"),
    "sculpture.glb": ("sculpture/sculpture.glb", "model/gltf-binary", "the sculpture, a mesh per part"),
    "collection.glb": ("sculpture/collection.glb", "model/gltf-binary", "the collection of humans"),
    "body.glb": ("body.glb", "model/gltf-binary", "the fitted body, animated"),
    "body.npz": ("body.npz", "application/octet-stream", "body parameters per frame"),
    "keypoints.npz": ("keypoints.npz", "application/octet-stream", "2D keypoints per frame"),
    "keypoints.json": ("keypoints.npz", "application/json", "2D keypoints per frame (JSON)"),
}


def artifact_path(workdir: Path, name: str) -> Path | None:
    """Download name -> its file in ``workdir`` when listed and present, else None."""
    entry = ARTIFACTS.get(name)
    if entry is None:
        return None
    p = Path(workdir) / entry[0]
    return p if p.is_file() else None


def stage_of(name: str) -> str:
    """The stage that writes a download (track, fit, sculpt, render)."""
    rel = ARTIFACTS[name][0]
    return "render" if rel.startswith("render/") else "sculpt" if rel.startswith("sculpture/") else \
        "fit" if rel.startswith("body") else "track"


def available(workdir: Path, finished: set[str] | None = None) -> list[dict]:
    """The listed artifacts present in ``workdir`` (and, given ``finished`` stages, made by one
    of them: a file being rewritten is not offered): name, bytes, media type, description."""
    out = []
    for name, (rel, media, what) in ARTIFACTS.items():
        p = Path(workdir) / rel
        if p.is_file() and (finished is None or stage_of(name) in finished):
            out.append({"name": name, "bytes": p.stat().st_size, "type": media, "what": what})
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
    trk = Track.load(Path(workdir) / "keypoints.npz")
    sl = slice(None) if frame is None else slice(frame, frame + 1)
    return {"frames": int(trk.num_frames), "start": int(trk.start), "fps": float(trk.fps),
            "image_size": [int(x) for x in trk.image_size], "joints": list(JOINT_NAMES),
            "edges": [[int(a), int(b)] for a, b in EDGES],
            "keypoints": _nan_to_none(trk.keypoints[sl]), "confidence": _nan_to_none(trk.confidence[sl]),
            "present": [bool(x) for x in trk.present[sl]]}
