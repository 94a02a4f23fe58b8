"""Small synthetic clips in any container, rotation and EXIF patches, truncated copies.

Frames carry their index as their mean brightness (:func:`level_frames`,
:func:`frame_index`), which survives lossy codecs, palettes and rotation.
"""
from __future__ import annotations

import os
import struct
from fractions import Fraction
from pathlib import Path

import numpy as np

#: Default (codec, pixel format) per container suffix. x264 needs even sizes
#: in 4:2:0, so odd-sized mp4/mov/mkv use 4:4:4 (see :func:`write_clip`).
CODECS = {
    ".mp4": ("libx264", "yuv420p"),
    ".mov": ("libx264", "yuv420p"),
    ".mkv": ("libx264", "yuv420p"),
    ".avi": ("mpeg4", "yuv420p"),
    ".webm": ("libvpx-vp9", "yuv420p"),
    ".gif": ("gif", "rgb8"),
}

LEVEL0, LEVEL_STEP = 40, 6  # frame i has mean brightness LEVEL0 + LEVEL_STEP * i (i < 30)


def level_frames(n: int, width: int, height: int, noise: int = 0, seed: int = 0,
                 gray: bool = False) -> list[np.ndarray]:
    """``n`` frames ``(height, width, 3)`` (or ``(height, width)`` if ``gray``) ``uint8``.

    Frame ``i`` is flat at ``LEVEL0 + LEVEL_STEP * i`` plus zero-mean uniform
    noise of amplitude ``noise`` (fresh each frame, so every frame costs
    about the same bytes: truncating the file keeps a predictable share).
    """
    assert n <= 30, "levels run out of range past 30 frames"
    rng = np.random.default_rng(seed)
    shape = (height, width) if gray else (height, width, 3)
    out = []
    for i in range(n):
        img = np.full(shape, LEVEL0 + LEVEL_STEP * i, np.int16)
        if noise:
            img += rng.integers(-noise, noise + 1, shape, dtype=np.int16)
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return out


def frame_index(img: np.ndarray) -> int:
    """The index a :func:`level_frames` frame was written with."""
    return int(round((float(img.mean()) - LEVEL0) / LEVEL_STEP))


def write_clip(path: str | os.PathLike, frames: list[np.ndarray], fps: float = 25, codec: str | None = None,
               pix_fmt: str | None = None, options: dict | None = None,
               container_options: dict | None = None) -> Path:
    """Encode RGB ``(H, W, 3)`` or gray ``(H, W)`` uint8 ``frames`` with PyAV; the container from the suffix.

    ``options`` go to the encoder, ``container_options`` to the muxer (e.g.
    ``{"movflags": "faststart"}``). Odd sizes switch x264 to ``yuv444p``.
    """
    import av

    path = Path(path)
    dcodec, dfmt = CODECS[path.suffix.lower()]
    codec = codec or dcodec
    h, w = frames[0].shape[:2]
    if pix_fmt is None:
        pix_fmt = dfmt
        if codec == "libx264" and (w % 2 or h % 2):
            pix_fmt = "yuv444p"
    if options is None and codec == "mpeg4":
        options = {"qmax": "4"}  # the default quality drifts a flat frame's level by up to 4
    c = av.open(str(path), "w", options=container_options or {})
    try:
        s = c.add_stream(codec, rate=Fraction(fps).limit_denominator(1001))
        s.width, s.height, s.pix_fmt = w, h, pix_fmt
        if options:
            s.options = options
        for img in frames:
            fmt = "gray" if img.ndim == 2 else "rgb24"
            for p in s.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format=fmt)):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    finally:
        c.close()
    return path


def write_empty_clip(path: str | os.PathLike, codec: str = "libx264", width: int = 64, height: int = 48) -> Path:
    """A container that has a video stream but no frames.

    A plain mp4 with no samples drops the track, so mp4 is written
    fragmented with an empty ``moov`` up front (the stream is declared, no
    fragment follows); other containers just get their header.
    """
    import av

    path = Path(path)
    opts = {"movflags": "frag_keyframe+empty_moov"} if path.suffix.lower() in (".mp4", ".mov") else {}
    c = av.open(str(path), "w", options=opts)
    s = c.add_stream(codec, rate=25)
    s.width, s.height = width, height
    if codec == "libx264":
        s.pix_fmt = "yuv420p"
    c.start_encoding()
    c.close()
    return path


_ROTATION_MATRIX = {90: (0, 1), 180: (-1, 0), 270: (0, -1)}  # clockwise degrees -> (cos, sin)


def patch_rotation(path: str | os.PathLike, clockwise: int) -> None:
    """Rewrite the display matrix of the first ``tkhd`` box of an mp4/mov in place.

    The player then shows the stored frames turned ``clockwise`` degrees
    (90, 180, 270), as a phone held upright does. PyAV 18 ignores a
    ``rotate`` metadata tag when writing, hence the patch.
    """
    c, s = _ROTATION_MATRIX[clockwise]
    b = bytearray(Path(path).read_bytes())
    i = b.find(b"tkhd")
    assert i > 0, "no tkhd box"
    version = b[i + 4]
    # version/flags, creation/modification time, track id, reserved, duration,
    # reserved[2], layer, alternate group, volume, reserved: then the matrix.
    off = i + 4 + 4 + ((8 + 8 + 4 + 4 + 8) if version == 1 else (4 + 4 + 4 + 4 + 4)) + 8 + 2 + 2 + 2 + 2
    b[off:off + 36] = struct.pack(">9i", c * 65536, s * 65536, 0, -s * 65536, c * 65536, 0, 0, 0, 1 << 30)
    Path(path).write_bytes(bytes(b))


def orientation_frame(width: int = 64, height: int = 48) -> np.ndarray:
    """A landscape RGB frame that shows how it was turned.

    Black, with a white stripe on the left (8 px) and a mid-gray stripe
    along the top (8 px, right of the white one).
    """
    img = np.zeros((height, width, 3), np.uint8)
    img[:, :8] = 255
    img[:8, 8:] = 128
    return img


def stripe_sides(img: np.ndarray) -> dict[str, float]:
    """Mean brightness of the outer 4 px on each side: top, bottom, left, right."""
    return {"top": float(img[:4].mean()), "bottom": float(img[-4:].mean()),
            "left": float(img[:, :4].mean()), "right": float(img[:, -4:].mean())}


def truncate(path: str | os.PathLike, fraction: float = 0.5, suffix: str = "cut") -> Path:
    """A copy of ``path`` cut to ``fraction`` of its bytes, next to it (``NAME.cut.EXT``)."""
    path = Path(path)
    data = path.read_bytes()
    out = path.with_name(f"{path.stem}.{suffix}{path.suffix}")
    out.write_bytes(data[: int(len(data) * fraction)])
    return out


def add_exif_orientation(jpeg: bytes, orientation: int) -> bytes:
    """``jpeg`` with an APP1 Exif segment holding only the Orientation tag (1..8; 6 = turn 90 clockwise)."""
    assert jpeg[:2] == b"\xff\xd8"
    ifd = struct.pack(">H", 1) + struct.pack(">HHIHH", 0x0112, 3, 1, orientation, 0) + struct.pack(">I", 0)
    tiff = b"MM\x00\x2a" + struct.pack(">I", 8) + ifd
    payload = b"Exif\x00\x00" + tiff
    return jpeg[:2] + b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload + jpeg[2:]


def write_images(folder: str | os.PathLike, frames: list[np.ndarray], pattern: str = "frame_{:04d}.png") -> Path:
    """Write ``frames`` (RGB or gray) as image files ``pattern.format(i)`` into ``folder``."""
    import cv2

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(frames):
        bgr = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        assert cv2.imwrite(str(folder / pattern.format(i)), bgr)
    return folder
