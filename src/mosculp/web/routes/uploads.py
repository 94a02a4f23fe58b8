"""A new job: ``POST /api/jobs?name=&start=&end=`` with the video as the request body (streamed
to disk, refused past the size limit, checked by its content) -> the job, 201."""
from __future__ import annotations

import asyncio
import os
import shutil
from pathlib import Path

from fastapi import APIRouter, Request

from ...errors import MosculpError
from ..api_errors import ApiError
from ..config import ServeConfig
from ..services import ServicesDep

#: container format (PyAV's name) -> the stored upload's suffix
SUFFIX = {"mov,mp4,m4a,3gp,3g2,mj2": ".mp4", "avi": ".avi", "matroska,webm": ".mkv", "gif": ".gif",
          "mpeg": ".mpg", "mpegts": ".ts", "flv": ".flv", "ogg": ".ogv"}

router = APIRouter(prefix="/api/jobs")


@router.post("", status_code=201)
async def upload(request: Request, services: ServicesDep, name: str | None = None, start: int = 0,
                 end: int | None = None):
    """Store the upload as the job's ``input<suffix>``, record the job and queue it."""
    cfg, store = services.config, services.store
    _check_announced_size(request, cfg)
    if start < 0 or (end is not None and end <= start):
        raise ApiError(400, f"frame span [{start}, {end}) is empty or negative")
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
    job = store.add(job_id, shown, stored.name, {"start": start, "end": end, "frames": frames,
                                                  "width": info.width, "height": info.height, "fps": info.fps})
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
    await _receive(request, part, cfg)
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
