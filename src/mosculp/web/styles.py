"""The rendering window: a style checked, and its preview image.

A style is a dict (the JSON the page posts) of the keys of :class:`mosculp.config.Style`:
``parts``, ``materials``, ``lights``, ``specular``, ``shadows``, ``transparency``, ``keyframes``
(here at most :data:`MAX_KEYFRAMES`), ``background`` and ``span``, checked by
:meth:`mosculp.config.Style.parse` against the job's sculpture; its defaults are
:class:`mosculp.config.RenderConfig`'s.

The preview comes from :class:`mosculp.render.preview.Preview` (one per job, kept in memory,
cached depth and part buffers).
"""
from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from ..config import RenderConfig, Style
from ..workdir import as_workdir

# the window's keyframe slider's end: each keyframe person costs the preview a body render
MAX_KEYFRAMES = 30


def _sculpture(workdir) -> tuple[list[str], tuple[int, int]]:
    """The job's sculpted atomic parts and its first and last fit frame."""
    wd = as_workdir(workdir)
    sc = wd.load_json(wd.sculpture_json)
    a, b = (int(round(x)) for x in sc["frames"])
    return list(sc["parts"]), (a, b)


def default_style(workdir: Path) -> dict:
    """The style the job was rendered with: all its parts and frames, the render defaults, as JSON."""
    parts, span = _sculpture(workdir)
    return Style.of(RenderConfig(), parts, span).to_dict()


def check_style(style: dict, workdir: Path) -> dict:
    """A posted style -> the complete, checked style as JSON (defaults filled in); raises
    :class:`MosculpError` with a message for the user when a value is out of range."""
    parts, span = _sculpture(workdir)
    return Style.parse(style, parts, span, max_keyframes=MAX_KEYFRAMES).to_dict()


class Previews:
    """One preview renderer per job, all owned by one thread (an OpenGL context belongs to the
    thread that made it), built on a job's first style change; the ``keep`` jobs viewed last
    keep theirs (each holds ~250 MB of buffers at 1280 px), older ones are released: with the
    default 1 the server's memory stays flat however many jobs are viewed."""

    def __init__(self, size: int = 1280, device: str = "auto", keep: int = 1):
        from collections import OrderedDict
        from concurrent.futures import ThreadPoolExecutor
        self.size, self.device, self.keep = size, device, max(1, keep)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mosculp-preview")
        self._by_job: OrderedDict[str, object] = OrderedDict()
        self._lock = threading.Lock()
        self.engine = None

    def submit(self, job_id: str, workdir: Path, style: dict):
        """-> a Future of the (H, W, 3) uint8 preview of the checked ``style``."""
        return self._pool.submit(self._image, job_id, Path(workdir), style)

    def forget(self, job_id: str) -> None:
        """Drop a job's renderer (its sculpture changed)."""
        self._pool.submit(self._release, job_id)

    def held(self) -> list[str]:
        """The jobs whose renderers are in memory, least recently viewed first."""
        return list(self._by_job)

    def _release(self, job_id: str) -> None:
        p = self._by_job.pop(job_id, None)
        if p is not None:
            p.release()

    def _image(self, job_id: str, workdir: Path, style: dict) -> np.ndarray:
        p = self._by_job.get(job_id)
        if p is None:
            from ..render.preview import Preview
            while len(self._by_job) >= self.keep:
                self._release(next(iter(self._by_job)))
            import gc
            gc.collect()
            p = Preview(workdir, device=self.device, size=self.size, keyframe_counts=(4,))   # others on first use
            self.engine = "preview"
            self._by_job[job_id] = p
        self._by_job.move_to_end(job_id)
        return p.image(style)
