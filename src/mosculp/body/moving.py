"""The fit under a camera that turns and zooms about its centre (issue 25).

A camera that only rotates (and zooms) sees the same rays as one fixed camera, the reference
camera, whose image is unbounded: frame t's pixel x maps to the reference's pixel
``H_t x`` with ``H_t = K_ref R_t^T K_t^-1`` exactly, whatever the depth. So the fit runs unchanged on
keypoints moved into the reference camera's pixels, with the reference camera as its camera: the
body, its translation, the floor and the sculpture are all in the reference camera's frame, which
stays fixed in the world while the real camera pans. The temporal terms then act on world motion.

Pure functions; ``R`` is camera_t_from_reference (x_t = R_t x_ref), OpenCV axes; focal lengths in px.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..keypoints.temporal import Track


def intrinsics(focal: float, principal: tuple[float, float]) -> np.ndarray:
    """(3, 3) K of a pinhole with square pixels, ``focal`` px, principal point ``principal`` px."""
    return np.array([[focal, 0, principal[0]], [0, focal, principal[1]], [0, 0, 1.0]])


def frame_to_reference(K_ref: np.ndarray, K_frames: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """(T, 3, 3) homographies frame t px -> reference px, ``K_ref R_t^T K_t^-1``, for any intrinsics
    (the reference's ``K_ref`` (3, 3), each frame's ``K_frames`` (T, 3, 3))."""
    return np.stack([K_ref @ R.T @ np.linalg.inv(K) for K, R in zip(K_frames, np.asarray(rotation, np.float64))])


def to_reference(rotation: np.ndarray, focal: np.ndarray, principal: tuple[float, float],
                 reference_focal: float) -> np.ndarray:
    """(T, 3, 3) homographies frame t px -> reference px for square-pixel cameras sharing ``principal``."""
    return frame_to_reference(intrinsics(reference_focal, principal),
                              np.stack([intrinsics(f, principal) for f in focal]), rotation)


def apply_homographies(H: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(T, 3, 3) homographies, (T, J, 2) px -> (T, J, 2) px (NaN stays NaN; points behind the
    new camera, which a rotation under 90 degrees from the reference cannot give, become NaN)."""
    p = np.concatenate([points, np.ones(points.shape[:-1] + (1,))], -1) @ np.transpose(H, (0, 2, 1))
    w = p[..., 2:3]
    with np.errstate(all="ignore"):
        out = p[..., :2] / w
    return np.where(w > 1e-9, out, np.nan).astype(points.dtype)


def track_in_reference(track: Track, rotation: np.ndarray, focal: np.ndarray, reference_focal: float) -> Track:
    """``track`` with its keypoints in the reference camera's pixels (principal point at the
    image centre, ``reference_focal`` px). BlazePose's landmark depth is in each frame's pixels,
    so it is scaled by the focal ratio."""
    w, h = track.image_size
    H = to_reference(rotation, focal, (w / 2.0, h / 2.0), reference_focal)
    kp = apply_homographies(H, track.keypoints.astype(np.float64)).astype(track.keypoints.dtype)
    depth = None if track.depth is None else (track.depth * (reference_focal / focal)[:, None]).astype(track.depth.dtype)
    return dataclasses.replace(track, keypoints=kp, depth=depth)


def reference_to_frames(points: np.ndarray, rotation: np.ndarray, focal: np.ndarray,
                        image_size: tuple[int, int], reference_focal: float) -> np.ndarray:
    """(T, J, 2) reference px -> each frame's own px (the inverse of :func:`track_in_reference`'s map)."""
    w, h = image_size
    H = to_reference(rotation, focal, (w / 2.0, h / 2.0), reference_focal)
    return apply_homographies(np.linalg.inv(H), points.astype(np.float64)).astype(points.dtype)
