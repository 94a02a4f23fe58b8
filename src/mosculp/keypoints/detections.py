"""The detector's per-frame output for a clip, compact and in image coordinates."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Side of the BlazePose heatmap grid (cells) and of the landmark crop (pixels).
HEATMAP_SIZE = 64
CROP_SIZE = 256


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
      heatmap coordinates.
    - ``crop_to_image``: ``(T, 2, 3) float32`` affine taking landmark-crop
      coordinates (0..256, continuous) to image pixels. Heatmap coordinates
      are crop coordinates divided by 4; the mask is on the crop grid.
    - ``mask``: ``(T, 256, 256) uint8`` person segmentation probability x 255
      on the crop grid.
    - ``present``: ``(T,) bool``; ``score``: ``(T,) float32`` pose presence.
    - ``image_size``: ``(width, height)`` pixels; ``fps``; ``start``: index of
      the first frame in the source video.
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

    @property
    def num_frames(self) -> int:
        return int(self.present.shape[0])

    def heatmap_to_image(self) -> np.ndarray:
        """``(T, 2, 3)`` affine from heatmap coordinates (0..64) to image px."""
        a = self.crop_to_image.astype(np.float64).copy()
        a[:, :, :2] *= CROP_SIZE / HEATMAP_SIZE
        return a

    def save(self, path: str | Path) -> None:
        np.savez(
            path, landmarks=self.landmarks, heatmaps=self.heatmaps, crop_to_image=self.crop_to_image,
            mask=self.mask, present=self.present, score=self.score,
            image_size=np.array(self.image_size), fps=self.fps, start=self.start,
        )

    @classmethod
    def load(cls, path: str | Path) -> "Detections":
        with np.load(path) as z:
            return cls(
                landmarks=z["landmarks"], heatmaps=z["heatmaps"], crop_to_image=z["crop_to_image"],
                mask=z["mask"], present=z["present"], score=z["score"],
                image_size=tuple(int(v) for v in z["image_size"]), fps=float(z["fps"]), start=int(z["start"]),
            )

    def person_mask(self, t: int, threshold: float = 0.5) -> np.ndarray:
        """Frame ``t``'s segmentation as an image-sized ``(H, W) bool`` mask (all False if absent)."""
        import cv2

        w, h = self.image_size
        a = self.crop_to_image[t].astype(np.float64)
        if not self.present[t] or not np.isfinite(a).all():
            return np.zeros((h, w), bool)
        m = a.copy()  # continuous -> pixel-index convention on both sides
        m[:, 2] += a[:, :2].sum(1) * 0.5 - 0.5
        img = cv2.warpAffine(self.mask[t], m, (w, h), flags=cv2.INTER_LINEAR, borderValue=0)
        return img >= threshold * 255

