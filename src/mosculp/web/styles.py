"""The rendering window: a style checked, and its preview image.

A style is a dict (the JSON the page posts):

- ``parts``: atomic part names (:data:`mosculp.sculpture.parts.ATOMIC_NAMES`), at least one;
- ``materials``: part -> material name (:data:`mosculp.render.materials.MATERIALS`), default marble;
- ``lights``: a non-empty subset of left, right, top;
- ``specular`` (bool), ``transparency`` (0-0.8), ``keyframes`` (copies of the person, 0-30);
- ``background``: ``"video"`` (the still over the clean plate) or ``"scene"`` (synthetic);
- ``span``: ``[start, end]`` fit frames, inclusive.

The preview comes from :class:`mosculp.render.preview.Preview` (one per job, kept in memory,
cached depth and part buffers) when that module is there; otherwise from the render stage
itself on a view-only copy of the work folder whose display mesh holds only the chosen parts
(correct but seconds per image; the span then moves the keyframes, not the sculpture).
"""
from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import numpy as np

from ..errors import MosculpError

MAX_KEYFRAMES = 30


def default_style(workdir: Path) -> dict:
    """The style the job was rendered with: all its parts in marble, three lights, 4 keyframes."""
    sc = json.loads((Path(workdir) / "sculpture" / "sculpture.json").read_text())
    a, b = (int(round(x)) for x in sc["frames"])
    return {"parts": list(sc["parts"]), "materials": {p: "marble" for p in sc["parts"]},
            "lights": ["left", "right", "top"], "specular": True, "transparency": 0.0, "keyframes": 4,
            "background": "video", "span": [a, b]}


def check_style(style: dict, workdir: Path) -> dict:
    """A posted style -> the complete, checked style (defaults filled in); raises
    :class:`MosculpError` with a message for the user when a value is out of range."""
    from ..render.materials import LIGHTS, MATERIALS
    if not isinstance(style, dict):
        raise MosculpError("a style is a JSON object")
    base = default_style(workdir)
    unknown = sorted(set(style) - set(base))
    if unknown:
        raise MosculpError(f"unknown style keys {unknown}: use {sorted(base)}")
    out = dict(base, **style)
    avail = base["parts"]
    parts = out["parts"]
    if not isinstance(parts, list) or not parts:
        raise MosculpError("keep at least one body part: the last part cannot be deselected")
    bad = [p for p in parts if p not in avail]
    if bad:
        raise MosculpError(f"unknown body parts {bad}: this sculpture has {', '.join(avail)}")
    out["parts"] = [p for p in avail if p in parts]
    mats = dict(base["materials"], **(out["materials"] or {}))
    bad = {p: m for p, m in mats.items() if p not in avail or m not in MATERIALS}
    if bad:
        raise MosculpError(f"materials {bad}: parts are {', '.join(avail)}; materials {', '.join(MATERIALS)}")
    out["materials"] = mats
    lights = out["lights"]
    if not isinstance(lights, list) or not lights:
        raise MosculpError("keep at least one light: the last light cannot be deselected")
    if any(x not in LIGHTS for x in lights):
        raise MosculpError(f"lights {lights}: choose from {', '.join(LIGHTS)}")
    out["lights"] = [x for x in LIGHTS if x in lights]
    out["specular"] = bool(out["specular"])
    try:
        tr, kf = float(out["transparency"]), int(out["keyframes"])
        span = [int(out["span"][0]), int(out["span"][1])]
    except (TypeError, ValueError, IndexError, KeyError):
        raise MosculpError("transparency is a number, keyframes an integer, span [start, end] frames") from None
    if not 0 <= tr <= 0.8:
        raise MosculpError(f"transparency {tr} is outside 0-0.8")
    if not 0 <= kf <= MAX_KEYFRAMES:
        raise MosculpError(f"keyframes {kf} is outside 0-{MAX_KEYFRAMES}")
    a, b = base["span"]
    if not a <= span[0] <= span[1] <= b:
        raise MosculpError(f"span {span} is outside the sculpture's frames [{a}, {b}]")
    if out["background"] not in ("video", "scene"):
        raise MosculpError(f"background {out['background']!r}: choose video or scene")
    out.update(transparency=tr, keyframes=kf, span=span)
    return out


def material_spec(materials: dict[str, str]) -> str:
    """{part: material} -> the render stage's ``"marble,torso=wood"`` form."""
    return ",".join(["marble"] + [f"{p}={m}" for p, m in materials.items() if m != "marble"])


class StagePreview:
    """The preview through the render stage (used while :mod:`mosculp.render.preview` is missing).

    ``view``: a folder beside the work folder whose inputs link to the work folder's, with a
    display mesh cut down to the style's parts; the render stage writes its still there, so
    the job's own renders are never touched. Seconds per image on CPU.
    """

    def __init__(self, workdir: Path, view: Path, size: int = 1280, device: str = "auto"):
        self.wd, self.view, self.size, self.device = Path(workdir), Path(view), size, device
        self._body = None
        self._parts: tuple | None = None
        self._span: list | None = None

    def _prepare(self, parts: tuple[str, ...], span: list[int]) -> None:
        v = self.view
        (v / "sculpture").mkdir(parents=True, exist_ok=True)
        for f in ("body.npz", "detections.npz", "detections.json", "keypoints.npz", "track.json"):
            link = v / f
            if not link.exists():
                os.symlink(self.wd / f, link)
        if parts != self._parts:
            d = np.load(self.wd / "sculpture" / "display.npz")
            names = [str(n) for n in d["part_names"]]
            keep = np.isin(d["part_id"], [names.index(p) for p in parts])
            np.savez(v / "sculpture" / "display.npz", vertices=d["vertices"], normals=d["normals"],
                     faces=d["faces"][keep], part_id=d["part_id"][keep], part_names=d["part_names"])
            self._parts = parts
        if span != self._span:
            sc = json.loads((self.wd / "sculpture" / "sculpture.json").read_text())
            sc["frames"] = [float(span[0]), float(span[1])]
            (v / "sculpture" / "sculpture.json").write_text(json.dumps(sc))
            self._span = span

    def image(self, style: dict) -> np.ndarray:
        """Checked style -> (H, W, 3) uint8 RGB."""
        import cv2

        from ..body.model import Body
        from ..render.stage import RenderConfig, render
        self._prepare(tuple(style["parts"]), list(style["span"]))
        if self._body is None:
            self._body = Body("cpu")
        out = "scene" if style["background"] == "scene" else "still"
        cfg = RenderConfig(materials=material_spec(style["materials"]), lights=",".join(style["lights"]),
                           specular=style["specular"], transparency=style["transparency"],
                           keyframes=style["keyframes"], size=self.size, outputs=(out,), device=self.device)
        render(self.view, cfg, progress=False, body=self._body)
        img = cv2.imread(str(self.view / "render" / f"{out}.png"))
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


class Previews:
    """One preview renderer per job, all owned by one thread (an OpenGL context belongs to the
    thread that made it), built on a job's first style change and kept in memory."""

    def __init__(self, size: int = 1280, device: str = "auto"):
        from concurrent.futures import ThreadPoolExecutor
        self.size, self.device = size, device
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mosculp-preview")
        self._by_job: dict[str, object] = {}
        self._lock = threading.Lock()
        self.engine = None

    def submit(self, job_id: str, workdir: Path, style: dict):
        """-> a Future of the (H, W, 3) uint8 preview of the checked ``style``."""
        return self._pool.submit(self._image, job_id, Path(workdir), style)

    def forget(self, job_id: str) -> None:
        """Drop a job's renderer (its sculpture changed)."""
        self._pool.submit(self._by_job.pop, job_id, None)

    def _image(self, job_id: str, workdir: Path, style: dict) -> np.ndarray:
        p = self._by_job.get(job_id)
        if p is None:
            try:
                from ..render.preview import Preview
                p = Preview(workdir, device=self.device, size=self.size, keyframe_counts=(4,))   # others on first use
                self.engine = "preview"
            except ImportError:
                p = StagePreview(workdir, workdir.parent / "preview", self.size, self.device)
                self.engine = "render-stage"
            self._by_job[job_id] = p
        return p.image(style)
