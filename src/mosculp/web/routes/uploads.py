"""A new job: ``POST /api/jobs?name=&start=&end=`` with the video as the request body, or as the
file of a multipart form (``curl -F video=@clip.mp4``, an HTML form), streamed to disk either way,
refused past the size limit, checked by its content -> the job, 201."""
from __future__ import annotations

import asyncio
import os
import shutil
from pathlib import Path

from fastapi import APIRouter, Request
from starlette.requests import ClientDisconnect

from ...config import HEIGHT_RANGE_M
from ...errors import MosculpError
from ..api_errors import ApiError
from ..config import ServeConfig
from ..services import ServicesDep

#: container format (PyAV's name) -> the stored upload's suffix
SUFFIX = {"mov,mp4,m4a,3gp,3g2,mj2": ".mp4", "avi": ".avi", "matroska,webm": ".mkv", "gif": ".gif",
          "mpeg": ".mpg", "mpegts": ".ts", "flv": ".flv", "ogg": ".ogv"}

router = APIRouter(prefix="/api/jobs")
#: the shortest span a job takes, frames
MIN_FRAMES = 2
MIN_HEIGHT_CM, MAX_HEIGHT_CM = (round(v * 100) for v in HEIGHT_RANGE_M)   # the fit's bounds on a given height


@router.post("", status_code=201)
async def upload(request: Request, services: ServicesDep, name: str | None = None, start: int = 0,
                 end: int | None = None, height_cm: float | None = None):
    """Store the upload as the job's ``input<suffix>``, record the job and queue it. ``height_cm``:
    the person's standing height when known (the fit's ``height_m``; absent: an adult's, loosely)."""
    cfg, store = services.config, services.store
    _check_announced_size(request, cfg)
    if start < 0 or (end is not None and end < start + MIN_FRAMES):
        raise ApiError(400, f"frame span [{start}, {end}) is too short: a motion sculpture needs at least "
                            f"{MIN_FRAMES} frames")
    if height_cm is not None and not MIN_HEIGHT_CM <= height_cm <= MAX_HEIGHT_CM:
        raise ApiError(400, f"height {height_cm:g} cm: give the person's standing height, "
                            f"{MIN_HEIGHT_CM}-{MAX_HEIGHT_CM} cm, or leave it out")
    job_id = store.new_id()
    folder = store.folder(job_id)
    folder.mkdir(parents=True)
    shown = display_name(name)
    try:
        stored, info = await _store_video(request, folder, shown, start, cfg)
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)     # a refused upload leaves no job folder
        raise
    frames = min(end or info.num_frames, info.num_frames) - start
    if frames < MIN_FRAMES:
        shutil.rmtree(folder, ignore_errors=True)
        raise ApiError(400, f"{shown}: frames {start}-{start + frames - 1} are {frames}: a motion sculpture "
                            f"needs at least {MIN_FRAMES}")
    job = store.add(job_id, shown, stored.name, {"start": start, "end": end, "frames": frames,
                                                  "width": info.width, "height": info.height, "fps": info.fps,
                                                  "person_height_cm": height_cm})
    services.worker.submit(job_id)
    return services.view(job)


def display_name(name: str | None) -> str:
    """The client's file name, for display only: its last path part, printable, at most 80 chars."""
    base = (name or "").replace("\\", "/").rsplit("/", 1)[-1]
    base = "".join(c for c in base if c.isprintable()).strip() or "video"
    return base[:80] if base not in (".", "..") else "video"


def _check_announced_size(request: Request, cfg: ServeConfig) -> None:
    """413 before reading anything when the Content-Length is over the limit."""
    length = request.headers.get("content-length")
    if length is not None and length.isdigit() and int(length) > cfg.max_upload_bytes:
        raise ApiError(413, f"the upload is {int(length) / 2**20:.1f} MB; the limit is {cfg.max_upload_mb:g} MB")


async def _store_video(request: Request, folder: Path, shown: str, start: int, cfg: ServeConfig):
    """Stream the body to ``folder``, check it is a video reaching frame ``start`` -> (stored path, VideoInfo)."""
    part = folder / "upload.part"
    try:
        if request.headers.get("content-type", "").lower().startswith("multipart/form-data"):
            await _receive_form(request, part, cfg)
        else:
            await _receive(request, part, cfg)
    except ClientDisconnect:
        raise ApiError(408, "the upload stalled or was cut off: send it again") from None
    info, suffix = await asyncio.to_thread(probe_upload, part, shown)
    if start >= info.num_frames:
        raise ApiError(400, f"{shown}: has {info.num_frames} frames; start {start} is past the end")
    stored = folder / f"input{suffix}"
    os.replace(part, stored)
    return stored, info


async def _receive(request: Request, part: Path, cfg: ServeConfig) -> None:
    """The request body -> ``part``; 413 as soon as it passes the limit, 400 when empty."""
    size = 0
    with open(part, "wb") as f:
        async for chunk in request.stream():
            size += len(chunk)
            if size > cfg.max_upload_bytes:
                raise ApiError(413, f"the upload is over the limit of {cfg.max_upload_mb:g} MB")
            f.write(chunk)
    if size == 0:
        raise ApiError(400, "the upload is empty: send the video file as the request body")


async def _receive_form(request: Request, part: Path, cfg: ServeConfig) -> None:
    """A multipart form's first file -> ``part``, streamed as it comes (the other fields are
    ignored: name and span come in the query); 413 past the limit, 400 without a file."""
    from python_multipart.multipart import MultipartParser, parse_options_header
    _, params = parse_options_header(request.headers["content-type"])
    if not params.get(b"boundary"):
        raise ApiError(400, "the multipart upload has no boundary")
    form = _FormFile(part)
    parser = MultipartParser(params[b"boundary"], form.callbacks())
    size = 0
    try:
        async for chunk in request.stream():
            size += len(chunk)
            if size > cfg.max_upload_bytes:
                raise ApiError(413, f"the upload is over the limit of {cfg.max_upload_mb:g} MB")
            parser.write(chunk)
        parser.finalize()
    except ValueError as e:        # python_multipart's parse errors
        raise ApiError(400, f"the multipart upload is malformed: {str(e).splitlines()[0][:120]}") from None
    finally:
        form.close()
    if not form.size:
        raise ApiError(400, "the form has no video file: send it as a file field (curl -F video=@clip.mp4)")


class _FormFile:
    """The multipart parser's callbacks writing the first part that has a file name to ``path``."""

    def __init__(self, path: Path):
        self.path, self.f, self.size = path, None, 0
        self.header, self.headers, self.taking, self.done = b"", {}, False, False

    def callbacks(self) -> dict:
        return {"on_part_begin": self._begin, "on_header_field": self._field, "on_header_value": self._value,
                "on_headers_finished": self._headers_done, "on_part_data": self._data, "on_part_end": self._end}

    def _begin(self):
        self.headers, self.header = {}, b""

    def _field(self, data, start, end):
        self.header = data[start:end].lower()

    def _value(self, data, start, end):
        self.headers[self.header] = self.headers.get(self.header, b"") + data[start:end]

    def _headers_done(self):
        self.taking = not self.done and b"filename=" in self.headers.get(b"content-disposition", b"")
        if self.taking:
            self.f = open(self.path, "wb")

    def _data(self, data, start, end):
        if self.taking:
            self.f.write(data[start:end])
            self.size += end - start

    def _end(self):
        if self.taking:
            self.taking, self.done = False, True
            self.close()

    def close(self):
        if self.f is not None:
            self.f.close()
            self.f = None


def probe_upload(path: Path, shown: str):
    """Check an uploaded file by its content (PyAV): -> (VideoInfo, suffix for the stored name).
    Raises :class:`ApiError` 400 with the reason for anything that is not a usable video."""
    import av

    from ...video import probe_video
    try:
        info = probe_video(path)
    except MosculpError as e:
        hint = " (upload a video: mp4, mov, avi, mkv, webm, gif)"
        raise ApiError(400, str(e).replace(str(path), shown) + hint) from None
    if info.num_frames < 2:
        raise ApiError(400, f"{shown}: a single image, not a video: a motion sculpture needs frames over time")
    with av.open(str(path)) as c:
        fmt = c.format.name
    return info, SUFFIX.get(fmt, ".video")
