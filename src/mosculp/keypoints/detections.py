"""The detector's per-frame output for a clip, compact and in image coordinates."""
from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Side of the BlazePose heatmap grid (cells) and of the landmark crop (pixels).
HEATMAP_SIZE = 64
CROP_SIZE = 256


def heatmap_to_image(crop_to_image: np.ndarray) -> np.ndarray:
    """``(T, 2, 3)`` crop-to-image affines -> ``(T, 2, 3)`` affines from heatmap coordinates
    (0..64, cell ``(r, c)`` centred at ``(c + 0.5, r + 0.5)``) to image px.

    BlazePose's heatmap cell ``(r, c)`` stands for the crop point ``(c, r) * 256 / 64``, the
    cell's corner, not its centre: that is how MediaPipe reads it (its landmark refinement
    takes ``x = col / 64`` of the crop), and on clips rendered from a known body the peaks
    read as centres sit 2 crop px (about 5.5 image px at 720p) right of and below the true
    joints on average, and within 0.6 px of them read as corners."""
    a = np.asarray(crop_to_image, np.float64).copy()
    a[..., :2] *= CROP_SIZE / HEATMAP_SIZE
    a[..., 2] -= 0.5 * (a[..., 0] + a[..., 1])          # cell centre (c + 0.5) -> crop 4 c
    return a


@dataclass
class Detections:
    """BlazePose outputs for ``T`` frames of one person.

    Coordinates are continuous image pixels: pixel ``(i, j)`` covers
    ``[i, i+1) x [j, j+1)``, so its centre is ``(i + 0.5, j + 0.5)``.

    - ``landmarks``: ``(T, 33, 5) float32`` x, y (image px), z (crop-scaled
      px, relative to the hips), visibility and presence (probabilities).
      NaN in frames where the person is absent.
    - ``heatmaps``: ``(T, 64, 64, 33) float16`` per-joint heatmap logits on
      the crop grid; cell ``(r, c)`` has centre ``(c + 0.5, r + 0.5)`` in
      heatmap coordinates, and that centre lies at crop coordinates
      ``(4 c, 4 r)`` (:func:`heatmap_to_image`).
    - ``crop_to_image``: ``(T, 2, 3) float32`` affine taking landmark-crop
      coordinates (0..256, continuous) to image pixels. Heatmap coordinates
      are crop coordinates divided by 4, plus 0.5; the mask is on the crop grid.
    - ``mask``: ``(T, 256, 256) uint8`` person segmentation probability x 255
      on the crop grid.
    - ``present``: ``(T,) bool``; ``score``: ``(T,) float32`` pose presence.
    - ``image_size``: ``(width, height)`` pixels; ``fps``; ``start``: index of
      the first frame in the source video.
    - ``turn``: ``(T,) float32`` degrees (clockwise) the frame was turned for the person
      detector to find the person there (0: found upright; 90, 180, 270: found only turned, as
      in a cartwheel); NaN where the detector did not find them (followed from the frame
      before, or absent). Everything else is in the frame's own coordinates either way: a
      turned find only changes the crop's rotation (``crop_to_image``).

    ``heatmaps`` and ``mask`` (270 KB and 64 KB a frame: 6 GB for 10 minutes) may be
    :class:`numpy.memmap` views of a file (:meth:`load`, :func:`detect_clip` with a spool
    folder). Code that scans them reads them ``block`` by block (:meth:`frames`), with plain
    file reads, so the whole clip is never mapped into the process at once.
    """

    landmarks: np.ndarray
    heatmaps: np.ndarray
    crop_to_image: np.ndarray
    mask: np.ndarray
    present: np.ndarray
    score: np.ndarray
    image_size: tuple[int, int]
    fps: float
    start: int = 0
    turn: np.ndarray | None = None

    def __post_init__(self):
        if self.turn is None:                            # made before turns were recorded
            self.turn = np.full(len(self.present), np.nan, np.float32)

    @property
    def num_frames(self) -> int:
        return int(self.present.shape[0])

    def heatmap_to_image(self) -> np.ndarray:
        """``(T, 2, 3)`` affine from heatmap coordinates (0..64) to image px."""
        return heatmap_to_image(self.crop_to_image)

    def crop_rotation(self) -> np.ndarray:
        """``(T,)`` degrees (clockwise, -180..180) the landmark crop is turned in the image: the
        person's up, 0 upright and +-180 upside down; NaN where absent."""
        a = np.asarray(self.crop_to_image, np.float64)
        return np.degrees(np.arctan2(a[:, 1, 0], a[:, 0, 0]))

    def frames(self, name: str, a: int, b: int) -> np.ndarray:
        """Frames [a, b) of ``heatmaps`` or ``mask``, read into memory (a file read for memmaps)."""
        return read_frames(getattr(self, name), a, b)

    def joint_heatmaps(self, channel: np.ndarray, start: int = 0, block: int = 256) -> np.ndarray:
        """``(n,)`` heatmap channel for frames ``start .. start + n`` -> ``(n, 64, 64) float16``
        logits, read in blocks."""
        n = len(channel)
        out = np.empty((n, HEATMAP_SIZE, HEATMAP_SIZE), np.float16)
        for a in range(0, n, block):
            h = self.frames("heatmaps", start + a, start + min(a + block, n))
            out[a:a + len(h)] = h[np.arange(len(h)), :, :, channel[a:a + len(h)]]
        return out

    def save(self, path: str | Path) -> None:
        """Write ``path`` (an uncompressed npz, so :meth:`load` can map the big arrays), through
        a temporary file renamed at the end; large arrays are copied block by block."""
        path = Path(path)
        tmp = path.with_name(path.name + ".part")
        arrays = {"landmarks": self.landmarks, "heatmaps": self.heatmaps, "crop_to_image": self.crop_to_image,
                  "mask": self.mask, "present": self.present, "score": self.score,
                  "image_size": np.array(self.image_size), "fps": np.array(self.fps), "start": np.array(self.start),
                  "turn": np.asarray(self.turn, np.float32)}
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED, allowZip64=True) as z:
            for name, arr in arrays.items():
                with z.open(name + ".npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array_header_1_0(f, np.lib.format.header_data_from_array_1_0(
                        _header_source(arr)))
                    if arr.ndim == 0:
                        f.write(np.ascontiguousarray(arr).tobytes())
                        continue
                    for a in range(0, len(arr), 256):
                        f.write(np.ascontiguousarray(read_frames(arr, a, min(a + 256, len(arr)))).tobytes())
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: str | Path, mmap: bool = True) -> "Detections":
        """Read ``path``; ``heatmaps`` and ``mask`` are mapped from the file (not read) when
        ``mmap`` and the file stores them uncompressed (as :meth:`save` does)."""
        with np.load(path) as z:
            big = {k: (member_memmap(path, k) if mmap else None) for k in ("heatmaps", "mask")}
            big = {k: (v if v is not None else z[k]) for k, v in big.items()}
            return cls(
                landmarks=z["landmarks"], heatmaps=big["heatmaps"], crop_to_image=z["crop_to_image"],
                mask=big["mask"], present=z["present"], score=z["score"],
                image_size=tuple(int(v) for v in z["image_size"]), fps=float(z["fps"]), start=int(z["start"]),
                turn=z["turn"] if "turn" in z.files else None,
            )

    def person_mask(self, t: int, threshold: float = 0.5, size: tuple[int, int] | None = None) -> np.ndarray:
        """Frame ``t``'s segmentation as an image-sized ``(H, W) bool`` mask (all False if absent);
        ``size``: (W, H) px to draw it at instead (the image scaled: the soft mask is warped, then thresholded)."""
        import cv2

        w, h = size or self.image_size
        a = self.crop_to_image[t].astype(np.float64) * [[w / self.image_size[0]], [h / self.image_size[1]]]
        if not self.present[t] or not np.isfinite(a).all():
            return np.zeros((h, w), bool)
        m = a.copy()  # continuous -> pixel-index convention on both sides
        m[:, 2] += a[:, :2].sum(1) * 0.5 - 0.5
        img = cv2.warpAffine(read_frames(self.mask, t, t + 1)[0], m, (w, h), flags=cv2.INTER_LINEAR, borderValue=0)
        return img >= threshold * 255


def _header_source(arr: np.ndarray) -> np.ndarray:
    """An array with ``arr``'s header data (dtype, C order, shape) without touching its data."""
    return np.lib.stride_tricks.as_strided(np.zeros(1, arr.dtype), arr.shape, (0,) * arr.ndim)


def read_frames(arr: np.ndarray, a: int, b: int) -> np.ndarray:
    """``arr[a:b]`` as an in-memory array. For a C-ordered :class:`numpy.memmap` this is a
    positioned file read, which goes through the page cache without mapping the pages into
    this process (a memmap slice would stay resident once touched)."""
    if isinstance(arr, np.memmap) and arr.filename and arr.flags.c_contiguous:
        per = int(np.prod(arr.shape[1:], dtype=np.int64)) * arr.dtype.itemsize
        with open(arr.filename, "rb") as f:
            f.seek(arr.offset + a * per)
            out = np.fromfile(f, arr.dtype, (b - a) * per // arr.dtype.itemsize)
        return out.reshape((b - a,) + arr.shape[1:])
    return np.asarray(arr[a:b])


def member_memmap(path: str | Path, name: str) -> np.memmap | None:
    """Read-only memmap of the array ``name`` in an uncompressed npz (None if it is compressed,
    missing or not C-ordered)."""
    with zipfile.ZipFile(path) as z:
        try:
            info = z.getinfo(name + ".npy")
        except KeyError:
            return None
        if info.compress_type != zipfile.ZIP_STORED:
            return None
    with open(path, "rb") as f:
        f.seek(info.header_offset)
        local = f.read(30)
        n, m = int.from_bytes(local[26:28], "little"), int.from_bytes(local[28:30], "little")
        f.seek(info.header_offset + 30 + n + m)
        version = np.lib.format.read_magic(f)
        shape, fortran, dtype = (np.lib.format.read_array_header_1_0(f) if version == (1, 0)
                                 else np.lib.format.read_array_header_2_0(f))
        offset = f.tell()
    if fortran or 0 in shape:
        return None
    return np.memmap(path, dtype, "r", offset, shape)


class FrameSpool:
    """Per-frame arrays appended to raw files in a folder, as :func:`detect_clip` produces them,
    so a long clip's heatmaps never sit in memory. :meth:`arrays` maps what was written."""

    def __init__(self, folder: str | Path, specs: dict[str, tuple[tuple[int, ...], np.dtype]]):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.specs = specs
        self.files = {k: open(self.folder / f"{k}.raw", "wb") for k in specs}
        self.count = 0

    def append(self, **frames: np.ndarray) -> None:
        for k, (shape, dtype) in self.specs.items():
            self.files[k].write(np.ascontiguousarray(frames[k], dtype).reshape(shape).tobytes())
        self.count += 1

    def arrays(self) -> dict[str, np.ndarray]:
        """Stop writing; everything appended, as read-only memmaps (T, *shape) (empty arrays
        if nothing was)."""
        out = {}
        for k, (shape, dtype) in self.specs.items():
            self.files[k].close()
            out[k] = (np.memmap(self.folder / f"{k}.raw", dtype, "r", 0, (self.count,) + shape) if self.count
                      else np.zeros((0,) + shape, dtype))
        return out

    def close(self, remove: bool = True) -> None:
        for k, f in self.files.items():
            f.close()                                   # (a no-op after :meth:`arrays`)
            if remove:
                (self.folder / f"{k}.raw").unlink(missing_ok=True)
