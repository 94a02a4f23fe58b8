"""The render stage (``mosculp render``): the sculpture back in the video, in a synthetic scene
and on a turntable.

Reads the work folder (``body.npz``, ``detections.npz``, ``track.json`` for the video,
``sculpture/display.npz`` and ``sculpture.json``) through a :class:`~mosculp.render.scene.Scene`;
writes ``WORKDIR/render/``: the requested outputs of :mod:`mosculp.render.outputs` and :mod:`~mosculp.render.views` (``still.png``
with ``still_layers.npz``, ``growing.mp4``, ``scene.png``, ``turntable.mp4``) and ``render.json``
(:class:`RenderResult`: size, style, each output's figures, timings, settings).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from ..config import RenderConfig
from ..errors import MosculpError
from ..progress import Progress, as_progress
from ..render.framing import int_box, pixel_box
from ..render.outputs import OUTPUT_FUNCTIONS
from ..render.views import VIEW_FUNCTIONS
from ..render.scene import Scene
from ..workdir import WorkDir, as_workdir

# render.json's keys besides the outputs' own
_META = ("size", "materials", "lights", "seconds", "config")


@dataclass(frozen=True)
class RenderResult:
    """What the stage made, as ``render.json`` holds it (JSON values), and the files written.

    ``size``: (W, H) px of the still, scene and growing video; ``materials``: {atomic part:
    material}; ``lights``: the lights on; ``outputs``: per output made (still, video, scene,
    turntable) its figures, e.g. ``outputs["video"]["person_iou_refined"]``; the still, the
    scene and the turntable give the sculpture's box in their pixels, ``sculpture_box``
    ``[x0, y0, x1, y1]`` (x1, y1 exclusive; the turntable's: the union over its frames, each
    frame's in ``sculpture_boxes``), the scene its ``camera`` (K, world_from_camera); ``seconds``: the
    steps' timings, s; ``config``: the :class:`RenderConfig` as a dict; ``files``: {output name:
    path} of the outputs recorded (those made, and earlier ones still current: :func:`kept_outputs`)."""
    size: tuple[int, int]
    materials: dict[str, str]
    lights: tuple[str, ...]
    outputs: dict[str, dict]
    seconds: dict[str, float]
    config: dict
    files: dict[str, Path] = field(default_factory=dict)

    def to_json(self) -> dict:
        """``render.json``'s content: size, materials, lights, each output's figures by its name, seconds, config."""
        return {"size": list(self.size), "materials": self.materials, "lights": list(self.lights), **self.outputs,
                "seconds": self.seconds, "config": self.config}

    def save(self, path: Path) -> None:
        """Write :meth:`to_json` to ``path`` (``render.json``)."""
        Path(path).write_text(json.dumps(self.to_json(), indent=2, default=float))

    @classmethod
    def from_json(cls, st: dict, workdir) -> "RenderResult":
        """A result from ``render.json``'s content (made JSON-plain, so it equals what :meth:`load` reads)."""
        wd = as_workdir(workdir)
        st = json.loads(json.dumps(st, default=float))
        if not isinstance(st, dict) or not all(k in st for k in _META):
            raise MosculpError(f"{wd.render_json}: not a render summary from `mosculp render`")
        outputs = {k: v for k, v in st.items() if k not in _META}
        return cls(tuple(st["size"]), st["materials"], tuple(st["lights"]), outputs, st["seconds"], st["config"],
                   {k: wd.output(k) for k in outputs})

    @classmethod
    def load(cls, workdir) -> "RenderResult":
        """A work folder's ``render/render.json``; a one-line :class:`MosculpError` when it is missing or unreadable."""
        wd = as_workdir(workdir)
        return cls.from_json(wd.load_json(wd.require("render")), wd)


def run(workdir: WorkDir, config: RenderConfig = RenderConfig(), progress: Progress | None = None,
        body=None, cluster=None) -> RenderResult:
    """Render ``config.outputs`` of ``workdir``'s sculpture into ``workdir/render/`` and write
    ``render.json``. ``body``: the Anny :class:`~mosculp.body.model.Body` to use (else one is
    made on CPU); ``cluster``: a :class:`~mosculp.config.ClusterConfig`; when it asks for Ray, a
    long growing video is made as ranges of frames, one Ray task each (the same frames). One-line
    :class:`MosculpError` for a missing fit or sculpture, a bad style or no video."""
    wd, prog = as_workdir(workdir), as_progress(progress)
    sc = Scene(wd, config, body, cluster)
    wd.render_dir.mkdir(exist_ok=True)
    times: dict = {}
    outputs: dict = {}
    try:
        for name, fn in {**OUTPUT_FUNCTIONS, **VIEW_FUNCTIONS}.items():
            if name in config.outputs:
                n = sc.frames_span[1] - sc.frames_span[0] + 1 if name == "video" else 0
                prog.phase(f"render: {name}", n or None)
                outputs[name] = fn(sc, times, prog if n else None)
                prog.close()
                wd.mark_ready(name, wd.output(name))
                prog.ready(name, wd.output(name))
        if "still" in outputs:                                  # the views record their own
            outputs["still"]["sculpture_box"] = int_box(pixel_box(sc.sculpture_hull(), sc.K, sc.wfc), sc.W, sc.H)
            if sc.pano is not None:                             # a turning camera's still is a panorama
                outputs["still"]["panorama"] = sc.pano.to_json()
        if "video" in outputs:
            outputs["video"]["size"] = list(sc.video_size)
    finally:
        sc.renderer.release()
    kept, kept_times = kept_outputs(wd, config)
    made = dict(kept, **outputs)
    record = replace(config, outputs=tuple(n for n in config.outputs + tuple(kept) if n in made))
    result = RenderResult.from_json({"size": [sc.W, sc.H], "materials": sc.style.material_of,
                                     "lights": list(sc.style.lights), **made, "seconds": {**kept_times, **times},
                                     "config": asdict(record)}, wd)
    result.save(wd.render_json)
    return result


def kept_outputs(wd: WorkDir, config: RenderConfig) -> tuple[dict, dict]:
    """The earlier ``render.json``'s outputs that a run of ``config`` does not make and that still
    hold: made with the same settings but for ``outputs``, their files there and newer than the
    fit and the display mesh -> ({name: figures}, the earlier seconds). So ``mosculp render WD
    --outputs video`` after a whole render keeps the still's record (the gallery and the web app
    read it); a restyle, a new fit or a new sculpture drops them."""
    if not wd.render_json.exists():
        return {}, {}
    try:
        old = RenderResult.load(wd)
    except MosculpError:
        return {}, {}
    now = json.loads(json.dumps(asdict(config), default=float))
    if {k: v for k, v in old.config.items() if k != "outputs"} != {k: v for k, v in now.items() if k != "outputs"}:
        return {}, {}
    since = max(p.stat().st_mtime_ns for p in (wd.body, wd.display) if p.exists())
    keep = {k: v for k, v in old.outputs.items() if k not in config.outputs and wd.output(k).exists()
            and wd.output(k).stat().st_mtime_ns >= since}
    return keep, (old.seconds if keep else {})

