"""Video decoding and encoding with PyAV.

Frames are RGB ``uint8`` arrays of shape ``(H, W, 3)``, upright: rotation
metadata (the display matrix phones write) is applied while decoding. A
folder of images is read as a clip too, in file-name order.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Iterator

import numpy as np

from .errors import VideoError

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".webp", ".tif", ".tiff"}


@dataclass(frozen=True)
class VideoInfo:
    """What is known about a clip before decoding it whole.

    ``width``/``height`` are of the upright frames (after rotation), pixels.
    ``rotation`` is the clockwise rotation in degrees (0, 90, 180, 270)
    applied to the stored frames. ``num_frames`` may be an estimate for
    containers that do not store a count (it is exact for image folders).
    """

    path: str
    width: int
    height: int
    fps: float
    num_frames: int
    rotation: int
    codec: str


def _image_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def _read_image(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)  # applies EXIF orientation
    if img is None:
        raise VideoError(f"{path}: not a readable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _open(path: str):
    import av

    try:
        container = av.open(path, metadata_errors="ignore")
    except av.error.FFmpegError as e:  # InvalidDataError, EOF, ...
        raise VideoError(f"{path}: not a readable video ({_reason(e)})") from None
    if not container.streams.video:
        container.close()
        raise VideoError(f"{path}: has no video stream")
    return container


def _reason(e: Exception) -> str:
    msg = getattr(e, "strerror", None) or str(e)
    return msg.split(":")[-1].strip() if ":" in msg and len(msg) > 80 else msg


def _clockwise(frame) -> int:
    """Clockwise degrees that make a decoded frame upright (ffmpeg's autorotate)."""
    rot = getattr(frame, "rotation", 0) or 0  # counter-clockwise, from the display matrix
    return int(round(-rot / 90.0)) % 4 * 90


def _upright(img: np.ndarray, clockwise: int) -> np.ndarray:
    if clockwise == 0:
        return img
    return np.ascontiguousarray(np.rot90(img, -(clockwise // 90)))


def probe_video(path: str | os.PathLike, image_fps: float = 30.0) -> VideoInfo:
    """Open ``path`` (a video file or a folder of images) and read its first frame.

    Raises :class:`VideoError` with a one-line reason when the path does not
    exist, is not a video, is truncated before its first frame, or has no frames.
    """
    p = Path(path)
    if not p.exists():
        raise VideoError(f"{path}: no such file or folder")
    if p.is_dir():
        files = _image_files(p)
        if not files:
            raise VideoError(f"{path}: folder holds no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
        img = _read_image(files[0])
        return VideoInfo(str(p), img.shape[1], img.shape[0], float(image_fps), len(files), 0, "images")
    if p.stat().st_size == 0:
        raise VideoError(f"{path}: empty file")
    container = _open(str(p))
    try:
        stream = container.streams.video[0]
        frame = _first_frame(container, str(p))
        cw = _clockwise(frame)
        w, h = (frame.width, frame.height) if cw in (0, 180) else (frame.height, frame.width)
        fps = _fps(stream, container)
        n = stream.frames or 0
        if n <= 0 and container.duration:
            n = int(round(container.duration / 1e6 * fps))
        return VideoInfo(str(p), w, h, fps, max(int(n), 1), cw, stream.codec_context.name)
    finally:
        container.close()


def _fps(stream, container) -> float:
    for rate in (stream.average_rate, stream.guessed_rate, stream.base_rate):
        if rate and float(rate) > 0 and math.isfinite(float(rate)):
            return float(rate)
    return 30.0


def _first_frame(container, path: str):
    import av

    try:
        for frame in container.decode(video=0):
            return frame
    except av.error.FFmpegError as e:
        raise VideoError(f"{path}: truncated or corrupt before the first frame ({_reason(e)})") from None
    raise VideoError(f"{path}: contains no video frames")


def iter_frames(
    path: str | os.PathLike, start: int = 0, end: int | None = None, warn=None
) -> Iterator[np.ndarray]:
    """Yield upright RGB frames ``(H, W, 3) uint8`` with index in ``[start, end)``.

    A stream that breaks off part-way (a truncated download) ends the
    iteration at the last good frame; ``warn(msg)`` is called once if given.
    """
    p = Path(path)
    if start < 0 or (end is not None and end <= start):
        raise VideoError(f"{path}: empty frame range [{start}, {end})")
    if p.is_dir():
        for f in _image_files(p)[start:end]:
            yield _read_image(f)
        return
    import av

    container = _open(str(p))
    try:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        i = 0
        try:
            for frame in container.decode(stream):
                if end is not None and i >= end:
                    break
                if i >= start:
                    img = frame.to_ndarray(format="rgb24")
                    yield _upright(img, _clockwise(frame))
                i += 1
        except av.error.FFmpegError as e:
            if warn is not None:
                warn(f"{path}: stream breaks off after frame {i} ({_reason(e)}); using the frames before it")
    finally:
        container.close()


class VideoWriter:
    """Encode RGB frames to H.264 mp4 (yuv420p; odd sizes are padded by one pixel)."""

    def __init__(self, path: str | os.PathLike, fps: float, crf: int = 20, preset: str = "veryfast"):
        import av

        self.path = str(path)
        self._av = av
        self._container = av.open(self.path, mode="w")
        rate = Fraction(fps).limit_denominator(1001)
        self._stream = self._container.add_stream("libx264", rate=rate)
        self._stream.pix_fmt = "yuv420p"
        self._stream.options = {"crf": str(crf), "preset": preset}
        self._size = None

    def write(self, img: np.ndarray) -> None:
        """Append one frame, ``(H, W, 3) uint8`` RGB; every frame the same size."""
        h, w = img.shape[:2]
        if self._size is None:
            self._size = (w + w % 2, h + h % 2)
            self._stream.width, self._stream.height = self._size
        if (w + w % 2, h + h % 2) != self._size:
            raise ValueError(f"frame size {w}x{h} differs from the first frame's {self._size}")
        if w % 2 or h % 2:
            img = np.pad(img, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
        frame = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
        for packet in self._stream.encode(frame):
            self._container.mux(packet)

    def close(self) -> None:
        if self._container is None:
            return
        if self._size is not None:
            for packet in self._stream.encode():
                self._container.mux(packet)
        self._container.close()
        self._container = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
