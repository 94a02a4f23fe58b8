"""Video decoding and encoding with PyAV.

Frames are RGB ``uint8`` arrays of shape ``(H, W, 3)``, upright: rotation
metadata (the display matrix phones write) is applied while decoding. A
folder of images is read as a clip too, in natural file-name order
(``f2.png`` before ``f10.png``).
"""
from __future__ import annotations

import math
import os
import re
import struct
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


def _natural_key(p: Path) -> list:
    """Sort key: digit runs compare as numbers, so ``f2.png`` comes before ``f10.png``."""
    return [(0, int(t), t) if t.isdigit() else (1, 0, t.lower()) for t in re.split(r"(\d+)", p.name)]


def _image_files(folder: Path) -> list[Path]:
    """The images in ``folder`` in natural file-name order; hidden files (``.*``) are skipped."""
    files = (p for p in folder.iterdir()
             if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") and p.is_file())
    return sorted(files, key=_natural_key)


def _folder_images(folder: Path, path) -> list[Path]:
    files = _image_files(folder)
    if not files:
        raise VideoError(f"{path}: folder holds no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
    return files


def read_image(path: Path) -> np.ndarray:
    """An image file as RGB ``(H, W, 3) uint8``, EXIF orientation applied (gray and RGBA become RGB)."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)  # applies EXIF orientation
    if img is None:
        raise VideoError(f"{path}: not a readable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _open(path: str):
    """Open a container for its video; one-line :class:`VideoError` when that is impossible."""
    import av

    try:
        container = av.open(path, metadata_errors="ignore")
    except av.error.EOFError:  # e.g. a Matroska/WebM header with no clusters after it
        raise VideoError(f"{path}: contains no video frames (the file ends before any video data; "
                         f"empty or truncated)") from None
    except av.error.FFmpegError as e:  # InvalidDataError, ...
        problem = _mp4_problem(path)
        if problem:
            raise VideoError(f"{path}: {problem}") from None
        raise VideoError(f"{path}: not a readable video ({_reason(e)})") from None
    if not container.streams.video:
        container.close()
        raise VideoError(f"{path}: has no video stream")
    return container


def _video_stream(container):
    """The clip's video stream: FFmpeg's pick (the one ``ffmpeg`` would use), never a cover picture.

    A still (an attached cover, a one-frame thumbnail track) loses to a
    stream with several frames.
    """
    import av

    pic = av.stream.Disposition.attached_pic
    best = container.streams.best("video")
    if best is not None and not (best.disposition & pic):
        return best
    moving = [s for s in container.streams.video if not (s.disposition & pic)]
    return (moving or list(container.streams.video))[0]


_ISO_TYPES = {b"ftyp", b"moov", b"mdat", b"free", b"skip", b"wide", b"pnot", b"uuid", b"meta"}


def _mp4_problem(path: str) -> str | None:
    """Why an MP4/MOV (ISO boxes) that FFmpeg cannot open is broken, or None if it is not one.

    Walks the top-level boxes only (a few reads): the common failure is a
    file cut short (a download or recording that stopped) whose index, the
    ``moov`` box, was to be written at the end.
    """
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            head = f.read(8)
            if len(head) < 8 or head[4:8] not in _ISO_TYPES:
                return None
            pos, seen = 0, set()
            while pos + 8 <= size:
                f.seek(pos)
                h = f.read(16)
                n, typ = struct.unpack(">I4s", h[:8])
                if n == 1 and len(h) == 16:
                    n = struct.unpack(">Q", h[8:16])[0]
                elif n == 0:
                    n = size - pos
                if n < 8:
                    return "damaged MP4/MOV (a box with an impossible size)"
                seen.add(typ)
                name = typ.decode("latin-1")
                if pos + n > size:
                    if typ == b"moov":
                        return (f"truncated MP4/MOV: the file ends inside its index (moov box), "
                                f"{size} of {pos + n} bytes")
                    if b"moov" not in seen:
                        return (f"truncated MP4/MOV: the file ends inside its '{name}' box ({size} of {pos + n} "
                                f"bytes) and has no index (moov box); it was cut short")
                    return None
                pos += n
    except OSError:
        return None
    if b"moov" not in seen:
        return "MP4/MOV without an index (moov box): truncated, or the recording was never finished"
    return None


def _reason(e: Exception) -> str:
    """FFmpeg's short reason for ``e`` ("Invalid data found when processing input")."""
    msg = getattr(e, "strerror", None) or str(e)
    return msg.split(":")[-1].strip() if ":" in msg and len(msg) > 80 else msg


class _Decoder:
    """Decoded frames of ``stream`` in order, stopping cleanly where the data breaks off.

    A packet the demuxer flags as cut short is not decoded, a read or decode
    error ends the stream, and what the decoder still holds is then flushed:
    every frame yielded comes from complete data. ``broken`` is then the
    reason (else None). A GIF without its trailer byte was cut inside its
    last image, which is dropped. Frame-threaded decoders may drop a bad
    frame without an error; :meth:`short_of` catches that from the header's
    frame count or duration.
    """

    def __init__(self, container, stream, path: str):
        self.container, self.stream = container, stream
        self.broken: str | None = None
        self.last_end = None  # seconds: end of the last frame yielded
        self._gif_cut = container.format.name == "gif" and not _ends_with(path, b";")

    def __iter__(self):
        import av

        packets = self.container.demux(self.stream)
        held = None  # a cut GIF's newest frame, yielded once another follows
        while True:
            try:
                packet = next(packets)
            except StopIteration:
                break
            except av.error.FFmpegError as e:  # read error in the container
                self.broken = _reason(e)
                break
            if packet.is_corrupt:
                self.broken = "a packet is cut short by the end of the file"
                break
            try:
                frames = packet.decode()  # the final empty packet flushes the decoder
            except av.error.FFmpegError as e:
                self.broken = _reason(e)
                break
            if self._gif_cut:
                for frame in frames:
                    if held is not None:
                        yield from self._track([held])
                    held = frame
                continue
            yield from self._track(frames)
        if self._gif_cut and self.broken is None:
            self.broken = "the GIF has no trailer; its last image is incomplete"
        if self.broken is not None and not self._gif_cut:
            try:
                frames = self.stream.codec_context.decode(None)  # drain the frames of good packets
            except av.error.FFmpegError:
                frames = []
            yield from self._track(frames)

    def _track(self, frames):
        for frame in frames:
            if frame.time is not None:
                dur = float(frame.duration * self.stream.time_base) if frame.duration else 0.0
                self.last_end = frame.time + dur
            yield frame

    def short_of(self, n: int, fps: float) -> str | None:
        """After decoding ``n`` frames to the end: why that is fewer than the header promises, or None.

        The header's frame count (mp4, mov, avi) must be met within 2 frames
        or 2 %; else the container's duration (mkv, webm) within 4 frames,
        10 % or 0.25 s, whichever is larger (an audio track may run on).
        """
        expected = self.stream.frames or 0
        if expected > 0:
            if expected - n > max(2, 0.02 * expected):
                return f"the header lists {expected} frames"
            return None
        c = self.container
        if c.duration and self.last_end is not None:
            total = c.duration / 1e6
            done = self.last_end - (c.start_time or 0) / 1e6
            if total - done > max(0.25, 4.0 / fps, 0.1 * total):
                return f"the header says {total:.2f} s, the video data ends at {done:.2f} s"
        return None


def _ends_with(path: str, tail: bytes) -> bool:
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < len(tail):
                return False
            f.seek(-len(tail), os.SEEK_END)
            return f.read() == tail
    except OSError:
        return True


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
        files = _folder_images(p, path)
        img = read_image(files[0])
        return VideoInfo(str(p), img.shape[1], img.shape[0], float(image_fps), len(files), 0, "images")
    if p.stat().st_size == 0:
        raise VideoError(f"{path}: empty file")
    container = _open(str(p))
    try:
        stream = _video_stream(container)
        frame = _first_frame(container, stream, str(p))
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


def _first_frame(container, stream, path: str):
    dec = _Decoder(container, stream, path)
    for frame in dec:
        return frame
    if dec.broken is not None:
        raise VideoError(f"{path}: truncated or corrupt before the first frame ({dec.broken})")
    raise VideoError(f"{path}: contains no video frames")


def check_range(path, start: int, end: int | None, num_frames: int | None = None) -> None:
    """Raise :class:`VideoError` for a negative ``start``, an empty ``[start, end)``, or (given the
    clip's ``num_frames``) a ``start`` past the last frame."""
    if start < 0:
        raise VideoError(f"{path}: frame range starts at {start}; the first frame is 0")
    if end is not None and end <= start:
        raise VideoError(f"{path}: empty frame range [{start}, {end})")
    if num_frames is not None and start >= num_frames:
        raise VideoError(f"{path}: has {num_frames} frames; --start {start} is past the end")


def iter_frames(
    path: str | os.PathLike, start: int = 0, end: int | None = None, warn=None
) -> Iterator[np.ndarray]:
    """Yield upright RGB frames ``(H, W, 3) uint8`` with index in ``[start, end)``.

    A stream that breaks off part-way (a truncated download) ends the
    iteration at the last good frame; ``warn(msg)`` is called once if given.
    Raises :class:`VideoError` (when iterated) for a negative ``start``, an
    empty range, a ``start`` past the last frame, or, in an image folder, an
    image of another size than the first.
    """
    p = Path(path)
    check_range(path, start, end)
    if p.is_dir():
        files = _folder_images(p, path)
        if start >= len(files):
            raise VideoError(f"{path}: has {len(files)} frames (images); start {start} is past the end")
        size = None
        for f in files[start:end]:
            img = read_image(f)
            if size is None:
                size = img.shape[:2]
            elif img.shape[:2] != size:
                raise VideoError(f"{f}: is {img.shape[1]}x{img.shape[0]}, but the folder's frames before it "
                                 f"are {size[1]}x{size[0]}")
            yield img
        return

    container = _open(str(p))
    try:
        stream = _video_stream(container)
        stream.thread_type = "AUTO"
        dec = _Decoder(container, stream, str(p))
        i = 0
        for frame in dec:
            if end is not None and i >= end:
                return
            if i >= start:
                img = frame.to_ndarray(format="rgb24")
                yield _upright(img, _clockwise(frame))
            i += 1
        short = dec.broken or dec.short_of(i, _fps(stream, container))
        if short and warn is not None and (end is None or i < end):
            warn(f"{path}: truncated or damaged: the video breaks off after {i} frames ({short}); "
                 f"using the frames before that")
        if i == 0:
            raise VideoError(f"{path}: truncated or corrupt before the first frame ({short})" if short
                             else f"{path}: contains no video frames")
        if start >= i:
            raise VideoError(f"{path}: has {i} frames{' (truncated)' if short else ''}; "
                             f"start {start} is past the end")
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
        import cv2

        # OpenCV's RGB -> I420 is several times faster than the encoder's own conversion.
        # (BT.601, limited range: what the encoder assumes for yuv420p.)
        yuv = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2YUV_I420)
        frame = self._av.VideoFrame.from_ndarray(yuv, format="yuv420p")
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


def join_videos(parts: list, path: str | os.PathLike) -> int:
    """The videos ``parts`` (paths, as :class:`VideoWriter` writes them: one H.264 stream of the
    same size, rate and settings each) one after the other in ``path``, their packets copied
    (no re-encoding), each part's timestamps shifted to follow the last's -> the frames written.
    A one-line :class:`VideoError` when a part is missing or unlike the first (and no ``path``)."""
    import av

    if not parts:
        raise VideoError(f"{path}: no videos to join")
    out = None
    shift = frames = 0
    try:
        for p in parts:
            try:
                src = av.open(str(p))
            except (av.error.FileNotFoundError, FileNotFoundError):
                raise VideoError(f"{p}: not found (a part of {path})") from None
            with src:
                st = src.streams.video[0]
                if out is None:
                    out = av.open(str(path), mode="w")
                    dst = out.add_stream_from_template(st)
                    first = (st.codec_context.width, st.codec_context.height, st.average_rate)
                elif (st.codec_context.width, st.codec_context.height, st.average_rate) != first:
                    raise VideoError(f"{p}: {st.codec_context.width}x{st.codec_context.height} at "
                                     f"{st.average_rate} fps, unlike the first part's {first[0]}x{first[1]} at {first[2]}")
                last = shift
                for pkt in src.demux(st):
                    if pkt.dts is None:                          # the demuxer's end-of-stream packet
                        continue
                    pkt.pts += shift
                    pkt.dts += shift
                    last = max(last, pkt.pts + (pkt.duration or 0))
                    frames += 1
                    pkt.stream = dst
                    out.mux(pkt)
                shift = last
    except BaseException:
        if out is not None:
            out.close()
            Path(path).unlink(missing_ok=True)              # no half-joined file left behind
        raise
    out.close()
    return frames


def prefetch(frames: Iterator[np.ndarray], depth: int = 8) -> Iterator[np.ndarray]:
    """Decode ahead in a background thread (PyAV releases the GIL), ``depth`` frames at most.

    Errors raised by ``frames`` are re-raised in the consumer, at the point they happened.
    """
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=depth)
    done = object()
    stop = threading.Event()

    def run():
        try:
            for f in frames:
                if stop.is_set():
                    break
                q.put(f)
            q.put(done)
        except BaseException as e:  # noqa: BLE001 - handed to the consumer
            q.put(e)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        while th.is_alive():  # let the producer see the stop flag
            try:
                q.get_nowait()
            except queue.Empty:
                th.join(0.01)

