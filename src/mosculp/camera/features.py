"""Background corners followed through a clip: KLT on corners outside the person's grown mask.

Frames are analysed at a working size (longest side ``CameraConfig.max_side``); every position
handed out is in continuous image px at ``image_size`` (pixel ``(i, j)`` covers
``[i, i+1) x [j, j+1)``), so the callers never see the working size.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

from ..config import CameraConfig

# pyramidal Lucas-Kanade: 21 px windows, 4 levels (a 16x reach: 30 px a frame of pan at 640 px)
_LK = dict(winSize=(21, 21), maxLevel=4, criteria=(3, 30, 0.01))
_FB_PX = 0.5           # forward-backward disagreement above which a followed corner is dropped, working px
# homography inlier distance, working px: loose, so that the parallax of a travelling camera survives
# a frame pair and shows in the adjustment over the clip (a person or car moving on is still dropped)
_RANSAC_PX = 3.0
_MIN_DISTANCE = 8      # between corners, working px


def working_size(image_size: tuple[int, int], max_side: int) -> tuple[int, int]:
    """(w, h) px the frames of an ``image_size`` (w, h) clip are analysed at: longest side ``max_side``
    (never enlarged)."""
    w, h = image_size
    k = min(1.0, max_side / max(w, h))
    return max(16, int(round(w * k))), max(16, int(round(h * k)))


@dataclass
class FeatureTracks:
    """Background corners over ``T`` frames, ``M`` observations (image px at ``image_size``).

    - ``frame`` (M,) int, ``track`` (M,) int: which frame and which followed corner each observation is;
    - ``xy`` (M, 2) float64 px;
    - ``count`` (T,) corners on the background per frame (followed and new);
    - ``kept`` (T,) share of the previous frame's corners (those not walking into the person) followed
      into this one (KLT there and back agree; 1 at frame 0); ``lost`` (T,) bool: the previous
      frame had at least ``min_features`` such corners and the share fell below ``cut_fraction``;
    - ``shift_px`` (T,) median motion of the background from the previous frame, px (0 at frame 0,
      NaN where nothing was followed);
    - ``drift_px`` (T,) median displacement of frame 0's corners seen in this frame, px (inf once they
      are lost or moved over ``static_drift`` of the image diagonal: the camera is not static);
    - ``background`` (T,) share of the frame outside the grown person mask.
    """

    frame: np.ndarray
    track: np.ndarray
    xy: np.ndarray
    count: np.ndarray
    kept: np.ndarray
    lost: np.ndarray
    shift_px: np.ndarray
    drift_px: np.ndarray
    background: np.ndarray
    image_size: tuple[int, int]

    @property
    def num_frames(self) -> int:
        return len(self.count)


def _gray(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2
    g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else np.asarray(img, np.uint8)
    return g if (g.shape[1], g.shape[0]) == size else cv2.resize(g, size, interpolation=cv2.INTER_AREA)


def background_mask(mask, size: tuple[int, int], grow_px: float) -> np.ndarray:
    """``(h, w) bool`` where corners may be taken: outside the person ``mask`` (any size, bool or
    None: no person) grown by ``grow_px`` working px."""
    import cv2
    w, h = size
    if mask is None:
        return np.ones((h, w), bool)
    m = np.asarray(mask).astype(np.uint8)
    if (m.shape[1], m.shape[0]) != size:
        m = cv2.resize(m, size, interpolation=cv2.INTER_NEAREST)
    r = int(round(grow_px))
    if r > 0:
        m = _dilate_near(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)), r)
    return m == 0


def _dilate_near(m: np.ndarray, kernel: np.ndarray, r: int) -> np.ndarray:
    """``cv2.dilate(m, kernel)`` of a (h, w) uint8 mask, computed only in the box of its set
    pixels grown by ``r`` (the kernel's reach): nothing outside that box can be reached, and
    inside it the dilation sees what it sees in the whole frame (taiji: 7.9 -> 5.3 ms a frame)."""
    import cv2

    from ..render.composite import mask_box
    out = np.zeros_like(m)
    if m.any():
        y0, y1, x0, x1 = mask_box(m, r)
        out[y0:y1, x0:x1] = cv2.dilate(np.ascontiguousarray(m[y0:y1, x0:x1]), kernel)
    return out


def _corners(gray: np.ndarray, allowed: np.ndarray, existing: np.ndarray, n: int, strength: float) -> np.ndarray:
    """Up to ``n`` new corners (k, 2) float32 working px (pixel-index convention) in ``allowed``,
    away from ``existing`` (m, 2) and stronger than ``strength`` (cornerMinEigenVal, 7 px block)."""
    import cv2
    if n <= 0:
        return np.zeros((0, 2), np.float32)
    m = allowed.astype(np.uint8) * 255
    for x, y in np.round(existing).astype(int):
        cv2.circle(m, (int(x), int(y)), _MIN_DISTANCE, 0, -1)
    c = cv2.goodFeaturesToTrack(gray, n, 0.01, _MIN_DISTANCE, mask=m, blockSize=7)
    if c is None:
        return np.zeros((0, 2), np.float32)
    c = c.reshape(-1, 2)
    eig = cv2.cornerMinEigenVal(gray, 7, 3)
    keep = eig[c[:, 1].astype(int), c[:, 0].astype(int)] >= strength
    return c[keep].astype(np.float32)


def _follow(prev: np.ndarray, cur: np.ndarray, pts: np.ndarray, allowed: np.ndarray):
    """KLT from ``prev`` to ``cur`` with a forward-backward check: ``(new (N, 2), ok (N,), walked (N,))``:
    followed and on the background, followed but into the person (or out of the frame)."""
    import cv2
    n = len(pts)
    if n == 0:
        return pts, np.zeros(0, bool), np.zeros(0, bool)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, cur, pts.reshape(-1, 1, 2), None, **_LK)
    p0, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, **_LK)
    p1, p0 = p1.reshape(-1, 2), p0.reshape(-1, 2)
    ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm(p0 - pts, axis=1) < _FB_PX)
    h, w = cur.shape
    xi, yi = np.round(p1[:, 0]).astype(int), np.round(p1[:, 1]).astype(int)
    inside = (xi >= 0) & (yi >= 0) & (xi < w) & (yi < h)
    on_bg = np.zeros(n, bool)
    on_bg[inside] = allowed[yi[inside], xi[inside]]
    return p1, ok & on_bg, ok & ~on_bg


def _consistent(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """(N,) bool: the pairs one RANSAC homography explains (all False with fewer than 8)."""
    import cv2
    if len(p0) < 8:
        return np.zeros(len(p0), bool)
    H, inl = cv2.findHomography(p0, p1, cv2.RANSAC, _RANSAC_PX, maxIters=500, confidence=0.995)
    return np.zeros(len(p0), bool) if H is None else inl.ravel().astype(bool)


class _Follower:
    """The state of :func:`track_features` between frames (corners, their ids, frame 0's corners)."""

    def __init__(self, size: tuple[int, int], image_size: tuple[int, int], cfg: CameraConfig):
        self.size, self.cfg = size, cfg
        self.scale = np.array([image_size[0] / size[0], image_size[1] / size[1]])
        self.diagonal = float(np.hypot(*image_size))
        self.grow = cfg.mask_dilate * float(np.hypot(*size))
        self.prev = self.first = None
        self.pts, self.ids, self.next_id = np.zeros((0, 2), np.float32), np.zeros(0, int), 0
        self.first_pts = np.zeros((0, 2), np.float32)
        self.obs: list[tuple[int, np.ndarray, np.ndarray]] = []
        self.rows: list[tuple] = []            # (count, kept, lost, shift, drift, background) per frame

    def _px(self, pts: np.ndarray) -> np.ndarray:
        """Working pixel-index positions -> continuous image px."""
        return (pts.astype(np.float64) + 0.5) * self.scale

    def median_motion(self, a: np.ndarray, b: np.ndarray) -> float:
        return float(np.median(np.linalg.norm((b - a) * self.scale, axis=1))) if len(a) else float("nan")

    def first_drift(self, gray: np.ndarray, allowed: np.ndarray) -> float:
        """Median displacement of frame 0's corners into this frame, image px (inf once unknowable)."""
        if self.rows and not np.isfinite(self.rows[-1][4]) or len(self.first_pts) < 8:
            return float("inf")
        p1, ok, _ = _follow(self.first, gray, self.first_pts, allowed)
        if ok.sum() < 8:
            return float("inf")
        d = self.median_motion(self.first_pts[ok], p1[ok])
        return d if d < self.cfg.static_drift * self.diagonal else float("inf")

    def step(self, t: int, gray: np.ndarray, allowed: np.ndarray) -> None:
        cfg = self.cfg
        kept, lost, shift, drift = 1.0, False, 0.0, 0.0
        if self.prev is not None:
            p1, ok, walked = _follow(self.prev, gray, self.pts, allowed)
            good = np.zeros(len(p1), bool)
            good[ok] = _consistent(self.pts[ok], p1[ok])
            base = len(p1) - int(walked.sum())
            kept = ok.sum() / base if base else 1.0
            lost = base >= cfg.min_features and kept < cfg.cut_fraction
            shift = self.median_motion(self.pts[good], p1[good])
            self.pts, self.ids = p1[good], self.ids[good]
            drift = self.first_drift(gray, allowed)
        new = _corners(gray, allowed, self.pts, cfg.max_corners - len(self.pts), cfg.corner_strength)
        self.pts = np.concatenate([self.pts, new])
        self.ids = np.concatenate([self.ids, np.arange(self.next_id, self.next_id + len(new))])
        self.next_id += len(new)
        if self.prev is None:
            self.first, self.first_pts = gray, self.pts.copy()
        self.prev = gray
        self.obs.append((t, self.ids.copy(), self._px(self.pts)))
        self.rows.append((len(self.pts), kept, lost, shift, drift, float(allowed.mean())))


def track_features(frames: Iterable[np.ndarray], masks: Iterable | None, image_size: tuple[int, int],
                   cfg: CameraConfig, progress=None) -> FeatureTracks:
    """Follow background corners through ``frames`` ((H, W, 3) RGB or (H, W) uint8, any size of
    ``image_size``'s aspect). ``masks``: per frame the person's ``bool`` mask (any size) or None; None
    for no person at all. ``progress(done)`` is called per frame."""
    size = working_size(image_size, cfg.max_side)
    f = _Follower(size, image_size, cfg)
    masks = iter(masks) if masks is not None else None
    for t, img in enumerate(frames):
        mask = next(masks, None) if masks is not None else None
        f.step(t, _gray(img, size), background_mask(mask, size, f.grow))
        if progress:
            progress(t + 1)
    if not f.obs:
        return FeatureTracks(*(np.zeros(0, int),) * 2, np.zeros((0, 2)), *(np.zeros(0),) * 6, image_size)
    cols = [np.array(c) for c in zip(*f.rows)]
    frame = np.concatenate([np.full(len(ids), t) for t, ids, _ in f.obs])
    return FeatureTracks(frame, np.concatenate([o[1] for o in f.obs]), np.concatenate([o[2] for o in f.obs]),
                         cols[0].astype(int), cols[1].astype(float), cols[2].astype(bool), cols[3].astype(float),
                         cols[4].astype(float), cols[5].astype(float), tuple(image_size))


@dataclass(frozen=True)
class SampledPairs:
    """The background's motion measured on a sample of frame pairs (:func:`sample_pairs`), per frame
    (T,), NaN where not measured: ``shift_px`` the median motion from the previous frame, ``drift_px``
    the median displacement of frame 0's corners (inf once lost or over ``static_drift`` of the
    diagonal), ``count`` the corners found on the background of the pair's first frame,
    ``background`` the share of the frame outside the grown person mask."""

    shift_px: np.ndarray
    drift_px: np.ndarray
    count: np.ndarray
    background: np.ndarray

    @property
    def measured(self) -> np.ndarray:
        """(T,) bool: the frames whose pair was measured."""
        return np.isfinite(self.count)


def sample_pairs(frames: Iterable[np.ndarray], mask_of, image_size: tuple[int, int], cfg: CameraConfig,
                 every: int, progress=None) -> SampledPairs:
    """The background's motion between frames ``t - 1`` and ``t`` for every ``every``-th ``t`` (and
    frame 0's corners followed into each such ``t``), from the same corners, KLT and RANSAC as
    :func:`track_features`, at a fraction of its cost: the other frames are only decoded.
    ``frames`` as there; ``mask_of(t)``: frame ``t``'s person mask (any size, bool) or None;
    ``progress(done)`` is called per frame."""
    size = working_size(image_size, cfg.max_side)
    f = _Follower(size, image_size, cfg)
    if every < 2:
        raise ValueError(f"sample_pairs: every {every}; give 2 or more")
    rows: dict[int, tuple] = {}
    prev, T = None, 0
    for t, img in enumerate(frames):
        T = t + 1
        if progress:
            progress(T)
        if t % every not in (0, every - 1):
            continue
        gray = _gray(img, size)
        allowed = background_mask(mask_of(t), size, f.grow)
        if t == 0:
            f.first, f.first_pts = gray, _corners(gray, allowed, np.zeros((0, 2)), cfg.max_corners,
                                                  cfg.corner_strength)
        if t % every == every - 1:
            prev = (gray, _corners(gray, allowed, np.zeros((0, 2)), cfg.max_corners, cfg.corner_strength),
                    float(allowed.mean()))
        if t % every == 0 and t > 0 and prev is not None:
            p1, ok, _ = _follow(prev[0], gray, prev[1], allowed)
            good = np.zeros(len(p1), bool)
            good[ok] = _consistent(prev[1][ok], p1[ok])
            rows[t] = (f.median_motion(prev[1][good], p1[good]), f.first_drift(gray, allowed), len(prev[1]), prev[2])
            prev = None
    out = np.full((4, T), np.nan)
    for t, r in rows.items():
        out[:, t] = r
    return SampledPairs(*out)
