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
# the keyframe counts a job's preview prepares (others on first use)
PREVIEW_KEYFRAMES = (4,)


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
    thread that made it), made when a job finishes (:meth:`prepare`, from the state its job
    process saved, ``render/preview.npz``) or on its first style change; the ``keep`` jobs viewed
    last keep theirs (each holds ~250 MB of buffers at 1280 px), older ones are released: with the
    default 1 the server's memory stays flat however many jobs are viewed. One Anny body serves
    them all (:meth:`warm` makes it ahead of the first)."""

    def __init__(self, size: int = 1280, device: str = "auto", keep: int = 1):
        from collections import OrderedDict
        from concurrent.futures import ThreadPoolExecutor
        self.size, self.device, self.keep = size, device, max(1, keep)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mosculp-preview")
        self._by_job: OrderedDict[str, object] = OrderedDict()
        self._lock = threading.Lock()
        self._body = None
        self.engine = None

    def warm(self) -> None:
        """Load the shared Anny body in the preview thread now (seconds), not on the first preview."""
        self._pool.submit(self._warm)

    def prepare(self, job_id: str, workdir: Path, style: dict | None = None):
        """A job finished: replace its renderer with one read from its saved state (when the
        job process saved one) and draw ``style`` (default: the job's own) once, so that its
        first style change costs no more than the others; -> a Future (None: no saved state)."""
        from ..workdir import WorkDir
        if not WorkDir(workdir).preview_cache.exists():
            return None
        return self._pool.submit(self._prepare, job_id, Path(workdir), style)

    def _warm(self) -> None:
        try:
            self._shared_body()
        except Exception:                  # the first preview reports it
            pass

    def _shared_body(self):
        if self._body is None:
            from ..body.model import Body
            self._body = Body("cpu")
        return self._body

    def _prepare(self, job_id: str, workdir: Path, style: dict | None) -> None:
        self._release(job_id)
        try:
            self._renderer(job_id, workdir).image(check_style(style or {}, workdir))
        except Exception:                  # the first style change builds it, and reports what fails
            self._release(job_id)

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

    def _renderer(self, job_id: str, workdir: Path):
        """The job's renderer, made (read from its saved state, else built) when it has none."""
        p = self._by_job.get(job_id)
        if p is None:
            from ..render.preview import Preview
            while len(self._by_job) >= self.keep:
                self._release(next(iter(self._by_job)))
            import gc
            gc.collect()
            p = Preview(workdir, device=self.device, size=self.size, keyframe_counts=PREVIEW_KEYFRAMES,
                        body=self._shared_body())
            self.engine = "preview"
            self._by_job[job_id] = p
        self._by_job.move_to_end(job_id)
        return p

    def _image(self, job_id: str, workdir: Path, style: dict) -> np.ndarray:
        return self._renderer(job_id, workdir).image(style)
