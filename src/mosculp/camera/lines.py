"""The camera's up from the scene's straight lines (issue 21: the floor's roll near zero "unless
the evidence says otherwise").

Rooms and streets are full of straight edges along three directions at right angles: verticals
(door frames, cupboards, the corners of walls, poles) and two horizontal families (the foot of a
wall, floor boards and tiles, windows). A camera with intrinsics K sees a 3D direction d vanish
at K d: every image segment along d lies on a line through that point. So for a candidate up n
(the floor's unit normal in the camera frame):

- a **vertical** segment points at n's vanishing point K n;
- a **horizontal** segment's 3D direction is the one horizontal direction in the plane through
  the camera centre and the segment, ``n x l`` (``l = K^T (a x b)``, that plane's normal); for
  the true up, the segments of one family agree on it, and the two families are 90 degrees
  apart (so the directions are compared modulo 90 degrees, :func:`support`).

The body's contacts (:mod:`mosculp.body.floor`) say where the floor is and roughly which way is
up; a camera rolled 13 degrees in a room of leaning cupboards shows its roll in the lines far
better than in a dancer's feet. :class:`SceneLines` turns the support into a cost over roll and
pitch that the floor's search adds to its own: 0 at the best-supported up, up to ``weight`` per
frame where none of the segments agree. A scene with few lines (a plain studio, a sports field
with one family of lane lines) gives a weak or a one-dimensional cost, and the body decides the
rest. Only a camera that stands still is read (the segments come from a median of its frames).

Camera frame throughout (OpenCV: x right, y down, z forward); px in the track's image.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

#: angular spread (deg) of a segment's direction about the line to its vanishing point, at least
SIGMA_DEG = 1.0
#: the shortest segment kept, as a share of the image diagonal
MIN_LENGTH = 0.03
#: ups supported within this share of the best are alike (another axis of the same box)
TIE = 0.97
#: a scene whose agreeing segments add up to this many image diagonals counts fully
FULL_SUPPORT = 3.0
#: the per-frame cost of an up that no segment supports, in the floor's cost units (a contact
#: point off the floor costs up to 4; the roll prior 1 at 10 degrees)
WEIGHT = 6.0


def detect_segments(gray: np.ndarray, free: np.ndarray, min_length: float = MIN_LENGTH) -> np.ndarray:
    """(H, W) uint8 image, (H, W) bool where the scene shows (not the person) -> (N, 4) float64
    segments ``x1, y1, x2, y2`` px (OpenCV's line segment detector), each at least ``min_length``
    of the diagonal long and with its ends and five points between them on ``free`` pixels."""
    import cv2
    H, W = gray.shape
    found = cv2.createLineSegmentDetector().detect(np.ascontiguousarray(gray))[0]
    if found is None:
        return np.zeros((0, 4))
    S = found.reshape(-1, 4).astype(np.float64)
    S = S[np.hypot(S[:, 2] - S[:, 0], S[:, 3] - S[:, 1]) >= min_length * math.hypot(W, H)]
    s = np.linspace(0.0, 1.0, 7)
    x = np.clip(np.rint(S[:, None, 0] + s * (S[:, None, 2] - S[:, None, 0])), 0, W - 1).astype(int)
    y = np.clip(np.rint(S[:, None, 1] + s * (S[:, None, 3] - S[:, None, 1])), 0, H - 1).astype(int)
    return S[free[y, x].all(1)]


def _alignment(vp: np.ndarray, mid: np.ndarray, seg_dir: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """(..., 3) homogeneous vanishing points, (N, 2) segment midpoints, (N, 2) unit directions,
    (N,) rad -> (..., N) Gaussian agreement of each segment with the line from its midpoint to
    the vanishing point (1: along it; on the sine of the angle, the same for small angles)."""
    tx = vp[..., None, 0] - mid[:, 0] * vp[..., None, 2]
    ty = vp[..., None, 1] - mid[:, 1] * vp[..., None, 2]
    sin = np.abs(tx * seg_dir[:, 1] - ty * seg_dir[:, 0]) / np.maximum(np.hypot(tx, ty), 1e-12)
    return np.exp(-0.5 * (sin / sigma) ** 2)


def support(segments: np.ndarray, K: np.ndarray, normals: np.ndarray, chunk: int = 256,
            families: int = 3) -> np.ndarray:
    """(N, 4) segments px, (3, 3) intrinsics, (M, 3) candidate unit ups (camera frame) -> (M,)
    the length (px) of the segments that agree with each up: each segment counts its length
    times its best agreement (:func:`_alignment`, Gaussian in :data:`SIGMA_DEG`, widened for a
    short segment) with the vanishing points of the up and of two horizontal directions at right
    angles. The pair is the best of a few: each segment's line meets the up's horizon at the
    point where it would vanish if it were horizontal, and the ``families`` most common azimuths
    of those points (modulo 90 degrees, 2 degree bins) are tried, each +-1 degree."""
    S = np.asarray(segments, np.float64)
    n_all = np.asarray(normals, np.float64).reshape(-1, 3)
    out = np.zeros(len(n_all))
    if len(S) == 0:
        return out
    K = np.asarray(K, np.float64)
    Kinv = np.linalg.inv(K)
    length = np.linalg.norm(S[:, 2:] - S[:, :2], axis=1)
    seg_dir = (S[:, 2:] - S[:, :2]) / np.maximum(length, 1e-9)[:, None]
    mid = (S[:, :2] + S[:, 2:]) / 2
    sigma = np.radians(np.maximum(SIGMA_DEG, np.degrees(np.arctan2(1.5, length))))
    line = np.cross(np.c_[S[:, :2], np.ones(len(S))], np.c_[S[:, 2:], np.ones(len(S))])      # (N, 3)
    bins = 45
    for lo in range(0, len(n_all), chunk):
        n = n_all[lo:lo + chunk]                                  # (m, 3)
        m = len(n)
        e1 = np.array([1.0, 0.0, 0.0]) - n[:, :1] * n             # the camera's x laid on the floor
        e1 /= np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-12)
        e2 = np.cross(n, e1)
        horizon = n @ Kinv                                        # (m, 3): K^-T n, the horizon line
        d = np.cross(line[None], horizon[:, None]) @ Kinv.T       # (m, N, 3): where each would vanish
        phi = np.mod(np.arctan2(np.einsum("mnc,mc->mn", d, e2), np.einsum("mnc,mc->mn", d, e1)), np.pi / 2)
        b = np.minimum((phi / (np.pi / 2) * bins).astype(int), bins - 1)
        hist = np.zeros((m, bins))
        np.add.at(hist, (np.repeat(np.arange(m), len(S)), b.ravel()), np.broadcast_to(length, b.shape).ravel())
        hist += np.roll(hist, 1, 1) + np.roll(hist, -1, 1)
        top = np.argsort(-hist, 1)[:, :families]                  # (m, F)
        az = ((top[..., None] + 0.5) * (np.pi / 2) / bins + np.radians([-1.0, 0.0, 1.0])).reshape(m, -1)
        d1 = np.cos(az)[..., None] * e1[:, None] + np.sin(az)[..., None] * e2[:, None]       # (m, A, 3)
        d2 = np.cross(n[:, None], d1)
        vert = _alignment(n @ K.T, mid, seg_dir, sigma)                                      # (m, N)
        hor = np.maximum(_alignment(d1 @ K.T, mid, seg_dir, sigma), _alignment(d2 @ K.T, mid, seg_dir, sigma))
        out[lo:lo + m] = (np.maximum(vert[:, None], hor) * length).sum(-1).max(-1)
    return out


@dataclass(frozen=True)
class SceneLines:
    """A scene's straight segments seen by a camera ``K``, as evidence for the up direction.

    ``segments`` (N, 4) px; ``K`` (3, 3); ``diagonal`` px of the image. :meth:`cost` is what the
    floor's search adds per frame (:func:`mosculp.body.floor.floor_cost`)."""
    segments: np.ndarray
    K: np.ndarray
    diagonal: float

    @cached_property
    def _best(self) -> tuple[float, float | None, float | None]:
        """(the most support px, roll, pitch deg): the support of the best-supported up a camera
        may have (roll +-44, pitch -76..88 deg: a 2 deg grid, then 0.5 and 0.1 deg around it), and
        the up of those within :data:`TIE` of it nearest a level camera; (0, None, None) with no
        segments."""
        from ..body.floor import normal_of_angles
        if len(self.segments) == 0:
            return 0.0, None, None
        r, p = np.meshgrid(np.arange(-44.0, 44.01, 2.0), np.arange(-76.0, 88.01, 2.0), indexing="ij")
        r, p = r.ravel(), p.ravel()
        s = support(self.segments, self.K, normal_of_angles(r, p))
        # the three directions of a box are alike to its lines: of the ups nearly as well supported
        # as the best (another of its axes), the one nearest a level camera
        near = np.nonzero(s >= TIE * s.max())[0]
        k = int(near[np.argmin((r[near] / 10.0) ** 2 + (p[near] / 40.0) ** 2)])
        at, best, top = (float(r[k]), float(p[k])), float(s[k]), float(s.max())
        for step in (0.5, 0.1):
            off = np.arange(-4, 5) * step
            dr, dp = np.meshgrid(off, off, indexing="ij")
            rr, pp = at[0] + dr.ravel(), at[1] + dp.ravel()
            s = support(self.segments, self.K, normal_of_angles(rr, pp))
            k = int(np.argmax(s))
            if s[k] > best:
                at, best = (float(rr[k]), float(pp[k])), float(s[k])
        return max(best, top), at[0], at[1]

    @property
    def best(self) -> float:
        """The largest support (px) over the ups a camera may have."""
        return self._best[0]

    @property
    def strength(self) -> float:
        """0-1: the best support in :data:`FULL_SUPPORT` image diagonals (a plain wall: 0)."""
        return float(min(1.0, self.best / (FULL_SUPPORT * self.diagonal))) if self.diagonal > 0 else 0.0

    @cached_property
    def _seen(self) -> dict:
        return {}

    def cost(self, normals: np.ndarray) -> np.ndarray:
        """(M, 3) unit ups -> (M,) per-frame cost: ``WEIGHT * strength * (1 - support / best)``
        (each up's support computed once: the floor's search asks for the same grid again)."""
        normals = np.asarray(normals, np.float64).reshape(-1, 3)
        if self.best <= 0:
            return np.zeros(len(normals))
        keys = [tuple(k) for k in np.round(normals, 9)]
        new = sorted({k for k in keys if k not in self._seen})
        if new:
            for k, v in zip(new, support(self.segments, self.K, np.array(new))):
                self._seen[k] = float(v)
        s = np.array([self._seen[k] for k in keys])
        return WEIGHT * self.strength * np.clip(1.0 - s / self.best, 0.0, 1.0)

    def summary(self) -> dict:
        """What fit.json records: the segments, the strength, the best-supported roll and pitch (deg)."""
        best, roll, pitch = self._best
        return {"segments": int(len(self.segments)), "strength": round(self.strength, 3),
                "support_diagonals": round(best / max(self.diagonal, 1e-9), 2),
                "roll_deg": None if roll is None else round(roll, 2),
                "pitch_deg": None if pitch is None else round(pitch, 2)}


def person_boxes(keypoints: np.ndarray, size: tuple[int, int], pad: float = 0.15) -> np.ndarray:
    """(F, K, 2) px keypoints (NaN: none), (W, H) -> (F, H, W) bool: each frame's box around its
    keypoints, grown by ``pad`` of its size on every side (and by more than a keypoint's
    distance from the skin: hair, hands, loose clothes); all False in a frame without any."""
    W, H = size
    out = np.zeros((len(keypoints), H, W), bool)
    for i, k in enumerate(np.asarray(keypoints, np.float64)):
        k = k[np.isfinite(k).all(1)]
        if len(k) == 0:
            continue
        lo, hi = k.min(0), k.max(0)
        g = pad * (hi - lo).max() + 0.02 * math.hypot(W, H)
        x0, y0 = np.clip(np.floor(lo - g), 0, [W, H]).astype(int)
        x1, y1 = np.clip(np.ceil(hi + g), 0, [W, H]).astype(int)
        out[i, y0:y1, x0:x1] = True
    return out


def scene_lines(frames: np.ndarray, person: np.ndarray, K: np.ndarray) -> SceneLines:
    """(F, H, W, 3) uint8 frames of a camera that stands still, (F, H, W) bool the person's pixels
    (or boxes, :func:`person_boxes`), (3, 3) intrinsics -> :class:`SceneLines` of the frames'
    median where the person is absent (:func:`~mosculp.render.composite.masked_median`, as the
    still's clean plate), less the pixels the person never leaves and 3 px around them."""
    import cv2

    from ..render.composite import masked_median
    frames = np.asarray(frames)
    F, H, W = frames.shape[:3]
    free = ~np.asarray(person, bool).reshape(F, H, W)
    plate = np.nan_to_num(masked_median(frames.reshape(F, H, W, -1), free)).astype(np.uint8)
    gray = cv2.cvtColor(plate, cv2.COLOR_RGB2GRAY) if plate.shape[-1] == 3 else plate[..., 0]
    # (the never-free pixels are black in the plate: no segment along their edge either)
    seen = cv2.erode(free.any(0).astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    return SceneLines(detect_segments(gray, seen), np.asarray(K, np.float64), float(math.hypot(W, H)))


__all__ = ["SceneLines", "detect_segments", "support", "person_boxes", "scene_lines"]
